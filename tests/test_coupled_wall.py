"""Issue 12, the coupled case: an unknown stiff wall under platform + arm, smooth hand-overs.

Closed loop: the controllers (companion.control) against the simulated plant (companion.sim),
which never shares their model. The full 24 s coupled runs are marked slow; the default run
flies a 6.5 s version of the coupled scenario and the platform's gain hand-over alone.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.control.platform_controller import PlatformReference, PlatformState
from companion.control.variants import ControllerVariant
from companion.profiles.profile import CONFIG_DIR, load_study_profile
from companion.sim.quadrotor import QuadrotorParams, QuadrotorPlant
from companion.study import builders
from companion.study.runner import run_study

ASSUMED_WALL_N_M = 10_000.0  # config/gains.yaml arm.impedance.target_stiffness_n_m (Table 1 k_t)
STIFF_WALL = f"plant.wall_stiffness_n_m={10 * ASSUMED_WALL_N_M:g}"
# At the contact posture the arm has ~26 mm of reach left (wrist 0.497 m from the base at
# full stretch 0.5 m once the base is 48 mm back): the old controller let the 10x wall push
# the platform 25 mm back and the arm went singular (diverged at 16.3 s). 5 mm keeps it clear.
ARM_REACH_MARGIN_M = 0.005


def _short_coupled(tmp_path: Path) -> Path:
    """The coupled scenario in 6.5 s: hover at the wall, approach 0.5-2 s, ramp to 5 N by
    3.5 s, hold to 5 s, release by 6 s."""
    path = tmp_path / "short-coupled.yaml"
    path.write_text(f"""
include: [{CONFIG_DIR}/scenarios/coupled.yaml]
scenario:
  name: short-coupled
  duration_s: 6.5
  flight: {{start_position_m: [1.0, 0.0, 2.0], target_position_m: [1.0, 0.0, 2.0], start_s: 0.0, end_s: 0.5}}
  approach: {{start_s: 0.5, end_s: 2.0, start_joints_rad: [0.0, 0.0, 0.0], target: [0.7479, -0.3072, 1.56]}}
  contact: {{force_n: 5.0, ramp_start_s: 2.0, ramp_end_s: 3.5, hold_end_s: 5.0, release_end_s: 6.0}}
""")
    return path


def _hold_end_scenario(tmp_path: Path) -> Path:
    """The short coupled run with no release: the tool still presses 5 N when the hold ends
    at 5 s and the platform's x gains hand over from ``contact_x`` to ``x``."""
    path = tmp_path / "short-hold-end.yaml"
    path.write_text(_short_coupled(tmp_path).read_text().replace("release_end_s: 6.0", "release_end_s: null")
                    .replace("name: short-coupled", "name: short-hold-end"))
    return path


def _assert_stiff_wall_run(m: dict[str, object], hold_bound_n: float) -> None:
    assert m["diverged"] is False, m["diverged_at_s"]
    assert m["force_peak_n"] <= 10.0  # type: ignore[operator]  # the issue: no spike above 10 N
    assert m["position_error_peak_m"] <= 0.1  # type: ignore[operator]  # and within 0.1 m
    assert m["position_error_peak_m"] <= ARM_REACH_MARGIN_M  # type: ignore[operator]
    assert m["force_error_rms_n"] <= hold_bound_n  # type: ignore[operator]


# ---------------------------------------------------------------- the platform's hand-over
def _handover_run(handover_s: float, switch_s: float = 3.0, end_s: float = 4.5) -> dict[str, float]:
    """Platform alone, pressing 5 N with the contact gains while the wall pushes back 0.5 N
    more than asked (what the proportional impedance loop did on the 10x wall), then the
    free-flight gains from ``switch_s`` with the wall still pushing (the old coupled study's
    hold end). Returns the largest pitch setpoint step before / after the switch [rad], the
    platform's x error at the switch [m] and the largest pitch setpoint after it [rad]."""
    prof = load_study_profile("coupled", [f"platform.gain_handover_s={handover_s}"])
    v = prof.vehicle.platform
    ctl = builders.build_platform_controller(prof, ControllerVariant.NGFTSMC)
    plant = QuadrotorPlant(
        QuadrotorParams(mass_kg=v.mass_kg, inertia_kg_m2=v.inertia_kg_m2, gravity_m_s2=v.gravity_m_s2,
                        max_thrust_n=v.max_thrust_n, max_torque_nm=v.max_torque_nm),
        position_m=(1.0, 0.0, 2.0), ground=False,
    )
    force_n, excess_n = 5.0, 0.5
    thrust, torque = v.mass_kg * v.gravity_m_s2, (0.0, 0.0, 0.0)
    ts, pitch_d, x_err = [], [], []
    for k in range(round(end_s * 1000)):
        t = k * 1e-3
        if k % 2 == 0:  # platform at 500 Hz, plant at 1 kHz
            p, vel = plant.position_m, plant.velocity_m_s
            att, rate = plant.attitude_rad, plant.euler_rate_rad_s
            state = PlatformState((float(p[0]), float(p[1]), float(p[2])),
                                  (float(vel[0]), float(vel[1]), float(vel[2])),
                                  (float(att[0]), float(att[1]), float(att[2])),
                                  (float(rate[0]), float(rate[1]), float(rate[2])))
            ref = PlatformReference((1.0, 0.0, 2.0), contact_force_n=force_n, in_contact=t < switch_s)
            cmd = ctl.step(2e-3, ref, state)
            thrust, torque = cmd.thrust_n, cmd.torque_nm
            ts.append(t)
            pitch_d.append(cmd.attitude_rad[1])
            x_err.append(float(p[0]) - 1.0)
        plant.step(1e-3, thrust, torque, (-(force_n + excess_n), 0.0, 0.0))
    t_arr, pd_arr = np.asarray(ts), np.asarray(pitch_d)
    steps = np.abs(np.diff(pd_arr))
    after = t_arr >= switch_s
    return {
        "step_before": float(steps[(t_arr[1:] > 1.0) & (t_arr[1:] < switch_s)].max()),
        "step_after": float(steps[after[1:]].max()),
        "x_error_at_switch": x_err[int(np.searchsorted(t_arr, switch_s))],
        "pitch_d_after": float(pd_arr[after].max()),
        "max_tilt": prof.platform.max_tilt_rad,
    }


def test_gain_handover_has_no_pitch_setpoint_jump() -> None:
    blended = _handover_run(1.0)
    at_once = _handover_run(0.0)
    # the contact gains let the push build up an error the free-flight gains then see
    assert blended["x_error_at_switch"] < -0.02 and at_once["x_error_at_switch"] < -0.02
    # switched at once: a step of a tenth of a radian and the pitch setpoint at its limit
    assert at_once["step_after"] > 0.05
    assert at_once["pitch_d_after"] >= at_once["max_tilt"] - 1e-9
    # blended: no step larger than a few of the hold's own, and well inside the tilt limit
    assert blended["step_after"] < 0.002
    assert blended["pitch_d_after"] < blended["max_tilt"] - 0.05


# ---------------------------------------------------------------- coupled, 10x the assumed wall
@pytest.mark.slow  # the default run keeps the stiff wall's hold-end hand-over below
def test_short_coupled_run_on_a_ten_times_stiffer_wall(tmp_path: Path) -> None:
    profile = load_study_profile(str(_short_coupled(tmp_path)), [STIFF_WALL])
    m = run_study(profile, "ngftsmc").metrics
    # the old proportional loop held 0.45 N over and let the platform drift 25 mm
    _assert_stiff_wall_run(m, hold_bound_n=0.01)
    # no step of the pitch setpoint at the approach's end, the contact's start or its end
    assert m["attitude_setpoint_step_peak_rad"]["pitch"] < 0.01


def _hold_end_run(tmp_path: Path, handover_s: float) -> tuple[dict[str, object], float]:
    """The hold ends while pressing on the 10x wall with the tracker off (the old loop: the
    platform pushed ~24 mm back by 0.45 N of static error); returns the metrics and the
    largest pitch setpoint step over the second after the hold's end, the hand-over [rad]
    (after it the free-flight x gains pressing on the stiff wall step the pitch setpoint by
    up to 10 mrad: neither the study nor the app keeps them while the tool is on the wall)."""
    sets = [STIFF_WALL, "arm.wall_tracker.enabled=false", f"platform.gain_handover_s={handover_s}"]
    profile = load_study_profile(str(_hold_end_scenario(tmp_path)), sets)
    result = run_study(profile, "ngftsmc")
    t, pitch_d = result.columns["platform.t"], result.columns["platform.pitch_d"]
    hold_end = profile.scenario.contact.hold_end_s
    near = (t[1:] >= hold_end - 0.01) & (t[1:] <= hold_end + 1.0)
    return result.metrics, float(np.nanmax(np.abs(np.diff(pitch_d))[near]))


def test_hold_end_hand_over_while_pressing_on_a_stiff_wall(tmp_path: Path) -> None:
    m, step = _hold_end_run(tmp_path, 1.0)
    assert m["position_error_peak_m"] > 0.015  # type: ignore[operator]  # the platform was pushed back
    assert m["diverged"] is False
    assert m["force_peak_n"] <= 10.0  # type: ignore[operator]
    assert step < 0.005  # measured 2.4 mrad; switched at once: 0.66 rad, 7.3 kN, diverged (slow test below)


@pytest.mark.slow
def test_hold_end_hand_over_at_once_is_what_diverged(tmp_path: Path) -> None:
    m, step = _hold_end_run(tmp_path, 0.0)
    assert step > 0.1
    assert m["diverged"] is True


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["ngftsmc", "rbfnn"])
@pytest.mark.parametrize("seed", [1, 2])
def test_coupled_ten_times_stiffer_wall(controller: str, seed: int) -> None:
    m = run_study(load_study_profile("coupled", [STIFF_WALL, f"scenario.seed={seed}"]), controller).metrics
    _assert_stiff_wall_run(m, hold_bound_n=0.01)
    assert m["attitude_setpoint_step_peak_rad"]["pitch"] < 0.01


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["ngftsmc", "rbfnn"])
def test_coupled_nominal_hold_not_worse_with_the_wall_found_online(controller: str) -> None:
    m = run_study(load_study_profile("coupled"), controller).metrics
    assert m["diverged"] is False
    assert m["force_error_rms_n"] <= 0.005  # before the tracker: 0.0050 N (ngftsmc), 0.0065 N (rbfnn)
    assert m["force_peak_n"] <= 5.5
