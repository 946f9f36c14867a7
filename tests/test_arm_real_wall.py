"""Issue 12: the arm loop's discrete-time margin, the wall found online, honest metrics.

The closed-loop runs put the controllers (companion.control) against the simulated plant
(companion.sim); the long ones are marked slow.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.control.wall_estimator import ContactWallTracker, WallTrackerConfig
from companion.profiles.profile import ProfileError, load_study_profile
from companion.sim.contact import WallContact
from companion.study.metrics import compute_metrics
from companion.study.runner import run_study
from companion.study.stability import arm_loop_margin


def _paper_arm(*overrides: str) -> object:
    return load_study_profile("paper-arm", list(overrides))


# ---------------------------------------------------------------- discrete-time margin
@pytest.mark.parametrize("contact", [False, True])
def test_arm_loop_is_stable_with_no_alternating_mode_at_1khz(contact: bool) -> None:
    m = arm_loop_margin(load_study_profile("paper-arm", ["plant.parameter_error=0"]), contact)
    assert m.spectral_radius < 0.99
    assert m.alternation < 0.3  # no eigenvalue near -1: nothing flips sign every step


def test_margin_analysis_sees_a_loop_past_its_limit() -> None:
    # kappa T = 2 (reaching gains x10) breaks (lambda + kappa) T < 2: an eigenvalue below -1
    sets = ["plant.parameter_error=0"]
    for axis in ("joint1", "joint2", "joint3"):
        sets += [f"arm.{axis}.reaching.alpha2=100", f"arm.{axis}.reaching.robust=10"]
    m = arm_loop_margin(load_study_profile("paper-arm", sets), contact=False)
    assert m.spectral_radius > 1.0
    assert m.alternation > 1.0


@pytest.mark.slow
@pytest.mark.parametrize("rate", [500, 2000])
def test_arm_loop_margin_at_other_rates(rate: int) -> None:
    physics = max(1000, rate)
    for contact in (False, True):
        sets = ["plant.parameter_error=0", f"arm.rate_hz={rate}", f"scenario.physics_rate_hz={physics}"]
        m = arm_loop_margin(load_study_profile("paper-arm", sets), contact)
        assert m.spectral_radius < 1.0 and m.alternation < 0.3


# ---------------------------------------------------------------- the wall tracker alone
def test_wall_tracker_finds_position_and_stiffness_of_a_spring_wall() -> None:
    true_k, true_x = 1000.0, 0.7529  # 0.1x the assumed stiffness, 5 mm beyond the assumed wall
    tracker = ContactWallTracker(WallTrackerConfig(), impedance_stiffness_n_m=1000.0)
    tracker.reset(0.7479)
    dt, x = 1e-3, 0.7479
    est = None
    for k in range(6000):
        t = k * dt
        f_d = 5.0 * min(1.0, t / 3.0)
        rate = 5.0 / 3.0 if t < 3.0 else 0.0
        force = max(0.0, true_k * (x - true_x))
        est = tracker.update(dt, force, f_d, rate, x)
        x += 0.2 * (est.wall_x_m + f_d / est.stiffness_n_m - x)  # a tool that tracks the reference
    assert est is not None and est.touched
    assert est.stiffness_n_m == pytest.approx(true_k, rel=0.01)
    assert est.wall_x_m == pytest.approx(true_x, abs=2e-5)


def test_wall_tracker_searches_forward_while_nothing_is_touched() -> None:
    tracker = ContactWallTracker(WallTrackerConfig(search_speed_m_s=0.005), 1000.0)
    tracker.reset(0.5)
    for _ in range(1000):
        est = tracker.update(1e-3, 0.0, 1.0, 0.0, 0.49)
    assert not est.touched
    assert est.wall_x_m == pytest.approx(0.505, abs=1e-6)


def test_moving_wall_force_uses_the_surface_and_its_velocity() -> None:
    wall = WallContact(0.5, 10_000.0, 10.0, motion_amplitude_m=0.001, motion_hz=1.0)
    at_quarter = wall.at(0.25)  # surface at its furthest, at rest
    assert at_quarter.surface_m == pytest.approx(0.501)
    assert at_quarter.normal_force(0.5015, 0.0) == pytest.approx(5.0, abs=1e-6)
    at_zero = wall.at(0.0)  # moving away at A w: the damper sees the relative velocity
    assert at_zero.normal_force(0.5005, 0.0) == pytest.approx(5.0 - 10.0 * 0.001 * 2 * math.pi, abs=1e-6)


def test_wall_keys_out_of_range_name_the_field() -> None:
    with pytest.raises(ProfileError) as err:
        load_study_profile("paper-arm", ["plant.wall_offset_m=0.05"])
    assert "plant.wall_offset_m" in str(err.value)
    with pytest.raises(ProfileError) as err:
        load_study_profile("paper-arm", ["plant.wall_stiffness_n_m=10"])
    assert "plant.wall_stiffness_n_m" in str(err.value)


# ---------------------------------------------------------------- honest metrics
def test_metrics_report_a_diverged_run_with_its_time() -> None:
    profile = load_study_profile("paper-arm")
    t = np.arange(0.0, 15.0, 0.001)
    cols = {name: np.zeros_like(t) for name in (
        "q1", "q2", "q3", "q1_d", "q2_d", "q3_d", "ee_x", "ee_z", "ee_x_d", "ee_z_d",
        "force", "force_d", "tau1", "tau2", "tau3")}
    cols["t"] = t
    cols["tau2"][t >= 7.0] = np.nan
    m = compute_metrics(profile, cols)
    assert m["diverged"] is True
    assert m["diverged_at_s"] == pytest.approx(7.0, abs=1e-3)
    cols["tau2"][:] = 0.0
    m = compute_metrics(profile, cols)
    assert m["diverged"] is False and m["diverged_at_s"] is None


# ---------------------------------------------------------------- closed loop (slow)
def _hold(profile: object, controller: str = "ngftsmc") -> dict:
    return run_study(profile, controller).metrics  # type: ignore[arg-type]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_paper_arm_nominal_precision_and_no_torque_buzz(seed: int) -> None:
    m = _hold(_paper_arm(f"scenario.seed={seed}"))
    assert m["force_error_rms_n"] <= 0.005
    assert max(m["torque_step_rms_nm"]["hold"]) <= 0.03
    assert not m["diverged"]


@pytest.mark.slow
@pytest.mark.parametrize("wall", [
    "plant.wall_stiffness_n_m=1000", "plant.wall_stiffness_n_m=100000",
    "plant.wall_offset_m=0.005", "plant.wall_offset_m=-0.005",
])
def test_paper_arm_unknown_wall(wall: str) -> None:
    m = _hold(_paper_arm(wall))
    assert m["force_error_rms_n"] <= 0.01
    assert max(m["torque_step_rms_nm"]["hold"]) <= 0.03


@pytest.mark.slow
def test_paper_arm_moving_wall() -> None:
    m = _hold(_paper_arm("plant.wall_motion_amplitude_m=0.0005", "plant.wall_motion_hz=2"))
    assert m["force_error_rms_n"] <= 0.2


@pytest.mark.slow
def test_adaptation_is_not_worse_under_a_joint_disturbance() -> None:
    sets = ("plant.arm_torque_disturbance_nm=0.025", "plant.disturbance_bandwidth_hz=10")
    plain = _hold(_paper_arm(*sets))["force_error_rms_n"]
    adaptive = _hold(_paper_arm(*sets), "rbfnn")["force_error_rms_n"]
    assert adaptive <= 1.1 * plain


@pytest.mark.slow
def test_adaptation_still_pays_under_the_tool_stress() -> None:
    sets = ("plant.tool_mass_kg=0.2", "plant.parameter_error=0.2")
    plain = _hold(_paper_arm(*sets))["force_error_rms_n"]
    adaptive = _hold(_paper_arm(*sets), "rbfnn")["force_error_rms_n"]
    assert adaptive <= 0.7 * plain
