"""The platform loop behind real autopilots' attitude loops, in closed loop: the hover
mission (config/missions/hover.yaml) flown in-process against the ArduCopter and PX4
models (config/app/sim-ardupilot.yaml, sim-px4.yaml) across attitude time constants and in
wind, judged from the flight log (companion.study.flight_metrics); and the metrics themselves on a
log with known figures."""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from companion.cli import main
from companion.control.variants import ControllerVariant
from companion.control.vehicle_controller import Pose
from companion.drivers.base import FlightMode
from companion.flightlog.recorder import EVENTS_TOPIC, Recorder, read_log
from companion.mission.phases import load_mission
from companion.profiles.app_profile import APP_DIR, load_app_profile
from companion.profiles.profile import ProfileError
from companion.runtime.app import App, AppOptions, run_app
from companion.runtime.devices import WIND_SEED_OFFSET
from companion.runtime.profile_checks import check_app_profile
from companion.sim.disturbance import Wind
from companion.study.builders import build_vehicle_controller
from companion.study.flight_metrics import FlightMetrics, flight_metrics


def _fly(tmp_path: Path, profile_name: str, overrides: list[str]) -> tuple[dict, FlightMetrics]:
    profile = load_app_profile(APP_DIR / profile_name, overrides)
    options = AppOptions(speed=float("inf"), out_dir=tmp_path, status=False)
    summary = run_app(profile, load_mission("hover"), options)
    return summary, flight_metrics(tmp_path / "flight.mcap", max_tilt_rad=profile.platform.max_tilt_rad)


def _assert_clean(summary: dict, m: FlightMetrics, hold_rms_m: float = 0.05) -> None:
    assert summary["mission_complete"] is True, summary["aborted_reason"]
    assert m.hold_duration_s >= 9.5
    assert m.hold_rms_m <= hold_rms_m
    assert m.max_tilt_deg <= 12.0
    assert m.touchdown_m_s <= 1.0
    assert m.landed_distance_m <= 0.2
    # no limit cycle: the tilt setpoint never at its limit, the hold's pitch setpoint quiet
    assert m.tilt_saturated_fraction == 0.0
    assert m.hold_pitch_sp_p2p_deg < 4.0


@pytest.mark.slow
def test_ardupilot_model_flies_the_hover_mission(tmp_path: Path) -> None:
    summary, m = _fly(tmp_path, "sim-ardupilot.yaml", [])
    _assert_clean(summary, m)
    assert m.pitch_rms_deg <= 3.0


# ArduCopter: the time constant is ATC_INPUT_TC; PX4: about 1 / MC_PITCH_P plus the rate loop
CASES = [
    ("sim-ardupilot.yaml", "{ATC_INPUT_TC: 0.05}", 0.05),
    ("sim-ardupilot.yaml", "{ATC_INPUT_TC: 0.3}", 0.3),
    ("sim-px4.yaml", "{MC_ROLL_P: 12.0, MC_PITCH_P: 12.0, MPC_THR_HOVER: 0.49}", 0.1),
    ("sim-px4.yaml", "{MC_ROLL_P: 4.0, MC_PITCH_P: 4.0, MPC_THR_HOVER: 0.49}", 0.25),
    # diverged (geofence after take-off) while the stowed arm was held vertical in the world
    # (arm.hold_frame: level): its joint-1 torque against the tilt ate the attitude loop's
    # stiffness; flies with the body-frame hold of config/autopilot-attitude.yaml
    ("sim-px4.yaml", "{MC_ROLL_P: 3.33, MC_PITCH_P: 3.33, MPC_THR_HOVER: 0.49}", 0.3),
]


@pytest.mark.slow
@pytest.mark.parametrize(("profile", "params", "tc"), CASES)
def test_no_limit_cycle_across_attitude_time_constants(tmp_path: Path, profile: str, params: str,
                                                       tc: float) -> None:
    summary, m = _fly(tmp_path, profile, [f"sim.autopilot_params={params}",
                                          f"estimation.autopilot_attitude_tc_s={tc}"])
    _assert_clean(summary, m)
    assert m.pitch_rms_deg <= 3.0


# In wind the hold's pitch setpoint must move: it balances the gusts' drag. The calm-air
# rule (< 4 deg peak to peak) is applied to what is left once that need is taken out.
# 3 m/s of mean wind with 1 m/s RMS gusts along x: the drag k |w| w (k = 0.06 N s^2/m^2,
# companion.sim.disturbance Eq. W1) swings by 2 k 3 m/s x 1 m/s = 0.36 N per m/s of gust,
# on a 2.32 kg vehicle (22.8 N weight) ~0.9 deg of tilt per m/s; over a 10 s hold the
# gusts span ~3.5 m/s and the tilt that balances them 3.2-3.6 deg peak to peak, most of
# the calm-air limit by themselves. The wind's own pitch need, -atan(F_x / (m g)) at the
# vehicle at rest, is computed from the flight's wind model (same seed); the part of the
# hold's pitch setpoint that no linear (causal, <= 1 s) response to it explains must stay
# within the calm-air 4 deg peak to peak (_own_pitch_sp_p2p_deg); and the tilt setpoint
# never reaches its limit (where issue 11's limit cycles lived).
#
# sim.yaml's wall (x = 1.748 m, the paper mission's) stands 0.25 m ahead of the hover
# mission's hold point, and the stowed tool hangs 0.9 m below the body: leaning into the
# wind with the hold swinging +-0.2 m, the PX4 model's tool touched it at 24.1 s
# (body x = 1.67 m) and the contact's moment (10 kN/m at 0.9 m below the body, beyond the
# autopilot's 6 N m) pitched the vehicle to 50 deg and out of the geofence: that was the
# "divergence in wind". The hover mission has no contact; the wind flights move the wall
# out of reach.
WIND = ["plant.wind_m_s=[3.0, 0.0, 0.0]", "plant.turbulence_m_s=1.0", "sim.wall_x_m=10.0"]


def _hold_pitch_sp(log_path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Times [s] and pitch setpoints [rad] of the hold (the goto phase once its setpoint
    is constant, as companion.study.flight_metrics defines it)."""
    log = read_log(log_path)
    plat, events = log["/platform"], log[EVENTS_TOPIC]
    t = np.asarray(plat["t_s"], dtype=float)
    sp = np.column_stack([np.asarray(plat[k], dtype=float) for k in ("x_sp", "y_sp", "z_sp")])
    marks = list(zip(events["t_s"], events["text"], strict=True))
    starts = [float(a) for a, b in marks if str(b).endswith("goto started")]
    ends = [float(a) for a, b in marks if str(b).endswith("goto done")]
    in_goto = (t >= starts[0]) & (t < ends[0])
    held = in_goto & np.all(np.abs(sp - sp[in_goto][-1]) < 1e-9, axis=1)
    return t[held], np.asarray(plat["pitch_sp"], dtype=float)[held]


def _wind(profile_name: str, overrides: list[str]) -> tuple[Wind, float]:
    """The flight's wind model (same parameters and seed as companion.runtime.devices) and
    the vehicle's weight [N]."""
    profile = load_app_profile(APP_DIR / profile_name, overrides)
    p = profile.plant
    assert profile.sim is not None
    wind = Wind(p.wind_m_s, p.turbulence_m_s, correlation_time_s=p.turbulence_time_s,
                drag_coefficient_n_s2_m2=p.wind_drag_n_s2_m2, seed=profile.sim.seed + WIND_SEED_OFFSET)
    return wind, profile.vehicle.platform.mass_kg * 9.81


def _pitch_need(wind: Wind, weight_n: float, t: np.ndarray) -> np.ndarray:
    """Pitch [rad] that balances the wind's drag on the vehicle at rest at times ``t`` [s]:
    -atan(F_x / (m g)) (F: Eq. W1 of companion.sim.disturbance)."""
    return np.array([-math.atan(float(wind.force(ti, (0.0, 0.0, 0.0))[0]) / weight_n) for ti in t])


def _own_p2p_deg(t: np.ndarray, pitch_sp: np.ndarray, wind: Wind, weight_n: float) -> tuple[float, float]:
    """(peak to peak of the wind's pitch need, of the pitch setpoint less the part a linear
    response to that need explains) [deg]. The response: least squares of the setpoint on
    the need delayed 0, 0.1, ..., 1.0 s plus a constant (a causal FIR filter, the closed
    loop's gust response); a limit cycle is not a linear response to the gusts and stays in
    the remainder (test_the_wind_criterion_catches_a_limit_cycle)."""
    # the delayed copies share most of their times: each distinct time (to 1 ns) computed once
    times = np.round(np.concatenate([t - 0.1 * k for k in range(11)]), 9)
    distinct, where = np.unique(times, return_inverse=True)
    need = list(_pitch_need(wind, weight_n, distinct)[where].reshape(11, len(t)))
    basis = np.column_stack([*need, np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(basis, pitch_sp, rcond=None)
    return math.degrees(float(np.ptp(need[0]))), math.degrees(float(np.ptp(pitch_sp - basis @ coef)))


def _own_pitch_sp_p2p_deg(profile_name: str, overrides: list[str], log_path: Path) -> tuple[float, float]:
    """_own_p2p_deg of the hold's pitch setpoint in the flight log at ``log_path``."""
    t, pitch_sp = _hold_pitch_sp(log_path)
    return _own_p2p_deg(t, pitch_sp, *_wind(profile_name, overrides))


def test_the_wind_criterion_catches_a_limit_cycle() -> None:
    """A setpoint that is a delayed, amplified response to the gusts' need passes; the same
    with a 5 deg peak-to-peak 0.7 Hz oscillation added (as on flights: 6.7-8.6 deg) fails."""
    wind, weight = _wind("sim-ardupilot.yaml", [*WIND, "sim.seed=1"])
    t = np.arange(20.0, 30.0, 0.02)
    response = 1.5 * _pitch_need(wind, weight, t - 0.3) + 0.01
    need_p2p, own = _own_p2p_deg(t, response, wind, weight)
    assert need_p2p > 1.0
    assert own < 0.5
    cycle = response + math.radians(2.5) * np.sin(2.0 * math.pi * 0.7 * t)
    assert _own_p2p_deg(t, cycle, wind, weight)[1] > 4.0


def _fly_in_wind(tmp_path: Path, profile: str, seed: int) -> None:
    overrides = [*WIND, f"sim.seed={seed}"]
    summary, m = _fly(tmp_path, profile, overrides)
    assert summary["mission_complete"] is True, summary["aborted_reason"]
    assert m.hold_duration_s >= 9.5
    assert m.hold_rms_m <= 0.15
    assert m.max_tilt_deg <= 12.0
    assert m.touchdown_m_s <= 1.0
    assert m.landed_distance_m <= 0.2
    assert m.tilt_saturated_fraction == 0.0
    need_p2p, own_p2p = _own_pitch_sp_p2p_deg(profile, overrides, tmp_path / "flight.mcap")
    assert need_p2p > 1.0  # the gusts are there (1.9-3.6 deg over seeds 1-3)
    assert own_p2p < 4.0


# Known failures (issue 11), hover mission, seed 1, the wall out of reach, the stowed arm's
# free-base hold in attitude mode (ArmLoop._attitude_body_hold; measured again with it:
# the same figures, joint torque step RMS <= 0.05 N m in every phase):
# ArduCopter model hold RMS 0.109 m, max tilt 7.0 deg,
# touchdown 0.48 m/s, the pitch setpoint's own part 2.8 deg p-p (whole 5.7, gust need 3.2),
# tilt never at its limit, but landed 0.2003 m from home (limit 0.2); PX4 model hold RMS
# 0.150 m (limit 0.15), own part 3.3 deg p-p (whole 7.2, need 3.6), landed 0.197 m. Both
# from the x/y loop's weak stiffness at 5-20 cm of error (config/autopilot-attitude.yaml:
# the wider boundary layer that fixes them breaks the calm 0.3 s case). Other seeds:
# seed 2 passes on both (ArduCopter hold 0.055 m, own 2.0 deg, landed 0.011 m; PX4 0.057 m,
# 2.2 deg, 0.022 m); seed 3 (the strongest gusts, need 4.9 deg) fails on ArduCopter (hold
# 0.186 m, own 4.6 deg) and on PX4 (hold 0.188 m, own 5.4 deg). strict: the marker goes
# when they fly.
@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="in wind: landed 0.2003 m (ArduCopter), hold 0.150 m (PX4) (issue 11)")
@pytest.mark.parametrize("profile", ["sim-ardupilot.yaml", "sim-px4.yaml"])
def test_hover_in_wind_and_gusts(tmp_path: Path, profile: str) -> None:
    """3 m/s of mean wind and 1 m/s RMS of gusts: hold RMS within 0.15 m, the clean
    flight's figures, no limit cycle (the pitch setpoint's own motion as in calm air)."""
    _fly_in_wind(tmp_path, profile, 1)


def test_free_flight_gains_are_refused_behind_a_slow_attitude_loop(tmp_path: Path) -> None:
    """The free-flight x/y gains (20 /s) with a declared 0.15 s attitude response: refused
    with the file, the field and the margin, before anything flies (the app's own check)."""
    profile = load_app_profile(APP_DIR / "sim-wire.yaml", ["estimation.autopilot_attitude_tc_s=0.15"])
    with pytest.raises(ProfileError, match=r"sim-wire\.yaml: platform\.x: .*autopilot_attitude_tc_s = 0\.15"):
        check_app_profile(profile, "sim-wire.yaml")
    with pytest.raises(ProfileError, match=r"platform\.x: .*margin"):  # the app checks it too
        run_app(profile, load_mission("hover"),
                AppOptions(speed=float("inf"), out_dir=tmp_path / "run", status=False))
    assert not (tmp_path / "run").exists()  # refused before the log folder
    check_app_profile(load_app_profile(APP_DIR / "sim-ardupilot.yaml"), "sim-ardupilot.yaml")  # shipped: ok


def test_the_command_line_refuses_them_with_one_line_and_exit_2(tmp_path: Path, capsys) -> None:
    code = main(["--sim", "--speed", "inf", "--quiet", "--profile", str(APP_DIR / "sim-ardupilot.yaml"),
                 "--set", "sim.autopilot_params={MC_ROLL_P: 4.0}", "--out", str(tmp_path / "run")])
    assert code == 2
    err = capsys.readouterr().err
    assert "sim-ardupilot.yaml: sim.autopilot_params.MC_ROLL_P: not a parameter of the ardupilot model" in err
    assert not (tmp_path / "run").exists()


def test_unknown_autopilot_parameter_is_refused() -> None:
    wrong = load_app_profile(APP_DIR / "sim-ardupilot.yaml", ["sim.autopilot_params={MC_ROLL_P: 4.0}"])
    with pytest.raises(ProfileError,
                       match=r"x\.yaml: sim\.autopilot_params\.MC_ROLL_P: not a parameter of the ardupilot"):
        check_app_profile(wrong, "x.yaml")
    high = load_app_profile(APP_DIR / "sim-ardupilot.yaml", ["sim.autopilot_params={ATC_INPUT_TC: 5.0}"])
    with pytest.raises(ProfileError, match=r"ATC_INPUT_TC: 5.0 out of range \(allowed: 0.0 .. 1.0\)"):
        check_app_profile(high, "x.yaml")


def _synthetic_log(path: Path) -> None:
    """A flight with known figures: up 1.5 m, a hold at x = 1.5 with a 1 cm x offset and a
    0.02 rad pitch, down at 0.5 m/s to the ground 0.1 m from the start."""
    fields = ["t_s", "x", "y", "z", "x_sp", "y_sp", "z_sp", "roll", "pitch", "yaw", "roll_sp", "pitch_sp",
              "yaw_sp", "thrust_n", "torque_x", "torque_y", "torque_z"]
    with Recorder(path) as rec:
        plat = rec.channel("/platform", fields)
        truth = rec.channel("/sim/truth", ["t_s", "force_n", "x", "y", "z", "pitch"])
        rec.event(0.0, "phase", "0: takeoff started")
        dt = 0.01
        t = 0.0
        state = "up"
        z = 0.0
        x = 0.0
        x_sp = 0.0
        while t < 40.0:
            if state == "up":
                z = min(1.5, z + 0.5 * dt)
                if z >= 1.5:
                    state = "goto"
                    rec.event(t, "phase", "0: takeoff done")
                    rec.event(t, "phase", "1: goto started")
                    t_goto = t
            elif state == "goto":
                x_sp = min(1.5, 0.5 * (t - t_goto))
                x = x_sp + (0.01 if x_sp >= 1.5 else 0.0)
                if t - t_goto >= 13.0:
                    state = "land"
                    rec.event(t, "phase", "1: goto done")
                    rec.event(t, "phase", "2: land started")
            elif state == "land":
                z = max(0.0, z - 0.5 * dt)
            holding = state == "goto" and x_sp >= 1.5
            pitch = 0.02 if holding else 0.0
            x_true = 0.1 if state == "land" else x  # returned, lands 0.1 m from the start
            plat.append(t, x, 0.0, z, x_sp, 0.0, 1.5, 0.0, pitch, 0.0, 0.0, pitch, 0.0, 22.0, 0.0, 0.0, 0.0)
            truth.append(t, 0.0, x_true, 0.0, z, pitch)
            t += dt


def test_flight_metrics_on_a_known_log(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    _synthetic_log(path)
    m = flight_metrics(path)
    assert m.hold_rms_m == pytest.approx(0.01, rel=0.01)  # one sample of the ramp ends on the goal
    assert m.hold_duration_s == pytest.approx(10.0, abs=0.05)
    assert m.hold_pitch_sp_p2p_deg <= math.degrees(0.02) + 1e-9
    assert m.max_tilt_deg == pytest.approx(math.degrees(0.02), rel=1e-6)
    assert m.touchdown_m_s == pytest.approx(0.5, rel=0.05)
    assert m.landed_distance_m == pytest.approx(0.1, abs=1e-6)
    assert m.tilt_saturated_fraction == 0.0
    assert 0.0 < m.pitch_rms_deg < math.degrees(0.02)


def _hold_torque(hold_frame: str, pitch_rad: float) -> tuple[float, float, float]:
    """Joint torques [N m] of the stowed hold with the arm along the body axis (q = 0)
    while the body is pitched ``pitch_rad`` (as when it tilts to accelerate)."""
    profile = load_app_profile(APP_DIR / "sim-ardupilot.yaml", [f"arm.hold_frame={hold_frame}"])
    vc = build_vehicle_controller(profile, ControllerVariant(profile.app.controller))
    pose = Pose((0.0, 0.0, 1.5), (0.0, 0.0, 0.0), (0.0, pitch_rad, 0.0), (0.0, 0.0, 0.0))
    zero = (0.0, 0.0, 0.0)
    return vc.arm_joint_step(0.001, pose, zero, zero, 0.0, zero, zero, zero).torque_nm


def test_a_body_frame_hold_puts_no_tilt_torque_on_the_body() -> None:
    """Held vertical in the world (level frame), the stowed arm answers a 0.05 rad tilt with
    a joint-1 torque whose reaction tilts the body further; held along the body axis, the
    torque does not depend on the tilt. The hover flights above against both autopilot
    models limit-cycled in x without it (ArduCopter hold RMS 22.5 mm, pitch setpoint
    5.1 deg peak to peak)."""
    level = _hold_torque("level", 0.05)[0] - _hold_torque("level", 0.0)[0]
    body = _hold_torque("body", 0.05)[0] - _hold_torque("body", 0.0)[0]
    assert abs(level) > 0.05  # N m (10.6: the law pulls link 1 back to the true vertical)
    assert body == pytest.approx(0.0, abs=1e-9)
    assert load_app_profile(APP_DIR / "sim-wire.yaml").arm.hold_frame == "level"  # others unchanged
    assert load_app_profile(APP_DIR / "sim-px4.yaml").arm.hold_frame == "body"


def test_the_stowed_arm_holds_quietly_behind_the_autopilot(tmp_path: Path) -> None:
    """Take off to 0.3 m and land against the PX4 model (attitude mode, the stowed arm held
    along the body axis): every flying phase's joint torques change by < 0.5 N m RMS per
    1 kHz step and none reaches the servos' 18 N m. With the full arm inertia in that hold
    (main before issue 11's fix) joint 1 buzzed at ~190 Hz at its limit from the take-off
    on: step RMS 7.4 N m in the take-off (ArmLoop._attitude_body_hold)."""
    profile = load_app_profile(APP_DIR / "sim-px4.yaml", ["sim.wall_x_m=10.0"])
    hover = load_mission("hover")
    phases = [p if p.type != "takeoff" else p.model_copy(update={"altitude_m": 0.3})
              for p in hover.phases if p.type in ("preflight", "arm", "takeoff", "land")]
    options = AppOptions(speed=float("inf"), out_dir=tmp_path, status=False)
    summary = run_app(profile, hover.model_copy(update={"phases": phases}), options)
    assert summary["mission_complete"] is True, summary["aborted_reason"]
    log = read_log(tmp_path / "flight.mcap")
    arm = log["/arm"]
    t = np.asarray(arm["t_s"])
    events = log[EVENTS_TOPIC]
    starts = {text.split(": ")[1].split()[0]: float(ts) for ts, kind, text
              in zip(events["t_s"], events["kind"], events["text"], strict=True)
              if kind == "phase" and text.endswith("started")}
    assert {"takeoff", "land"} <= starts.keys()
    for name, t0, t1 in (("takeoff", starts["takeoff"], starts["land"]), ("land", starts["land"], t[-1])):
        flying = (t >= t0) & (t < t1)
        assert flying.sum() > 1000, name  # over a second of arm ticks
        for j in (1, 2, 3):
            tau = np.asarray(arm[f"tau{j}"])[flying]
            assert np.sqrt(np.mean(np.diff(tau) ** 2)) < 0.5, (name, j)
            assert np.abs(tau).max() < 18.0 * 0.999, (name, j)


def _sigterm_in_the_hold(tmp_path: Path, profile_name: str) -> tuple[dict, App, float]:
    """Fly the hover mission with ``app.on_stop: hold`` and send this process SIGTERM 5 s into
    the goto (the vehicle at its hold point); returns the summary, the app (its simulated
    world still in hand) and the simulated time of the signal [s]."""
    profile = load_app_profile(APP_DIR / profile_name, ["app.on_stop=hold", "sim.wall_x_m=10.0"])
    app = App(profile, load_mission("hover"), AppOptions(speed=float("inf"), out_dir=tmp_path, status=False))
    sent: list[float] = []

    def signal_in_the_hold(t: float) -> None:
        start = app.runner.phase_started_s.get("goto")
        if not sent and start is not None and t - start >= 5.0:
            sent.append(t)
            os.kill(os.getpid(), signal.SIGTERM)  # the app's own handler (as systemd's stop)

    app.after_physics_tick.append(signal_in_the_hold)
    loop = asyncio.new_event_loop()
    try:
        summary = loop.run_until_complete(app.run())
    finally:
        loop.close()
    assert sent, "the goto never lasted 5 s"
    return summary, app, sent[0]


@pytest.mark.slow
@pytest.mark.parametrize("profile_name", ["sim-ardupilot.yaml", "sim-px4.yaml"])
def test_sigterm_with_on_stop_hold_leaves_the_autopilot_holding_altitude(
        tmp_path: Path, profile_name: str) -> None:
    """Issue 11's safe reaction to a stop: SIGTERM with ``on_stop: hold`` retracts the arm,
    asks for the autopilot's stick-free hold (ArduCopter BRAKE, PX4 AUTO.LOITER) and exits;
    the autopilot model then flies on alone. From the signal to 10 s after the app exited,
    the altitude stays within 0.3 m of the signal's and the vehicle within 0.5 m of where it
    was (ArduCopter's LOITER with no RC descended at up to 2.5 m/s into the ground)."""
    summary, app, t_signal = _sigterm_in_the_hold(tmp_path, profile_name)
    assert summary["aborted_reason"] == "stopped"
    log = read_log(tmp_path / "flight.mcap")
    texts = [str(x) for x in log[EVENTS_TOPIC]["text"]]
    assert "SIGTERM: stopping" in texts and "hold position" in texts
    truth = log["/sim/truth"]
    t = np.asarray(truth["t_s"], dtype=float)
    after = t >= t_signal
    xyz = np.column_stack([np.asarray(truth[k], dtype=float)[after] for k in ("x", "y", "z")])
    world = app.devices.world
    assert world is not None
    fc = world.flight_controller
    assert fc.armed and fc.mode.flight_mode is FlightMode.HOLD
    dt = 1.0 / app.profile.sim.physics_rate_hz  # type: ignore[union-attr]
    alone = []
    for _ in range(round(10.0 / dt)):  # the app has exited: the autopilot model alone
        world.step(dt)
        alone.append(tuple(float(v) for v in world.plant.position_m))
    path = np.vstack([xyz, np.asarray(alone)])
    assert np.abs(path[:, 2] - xyz[0, 2]).max() <= 0.3
    assert np.linalg.norm(path - xyz[0], axis=1).max() <= 0.5
    assert fc.armed and fc.mode.flight_mode is FlightMode.HOLD  # still holding, not landed


# ArduCopter flies the last attitude setpoint for GUID_TIMEOUT (3 s); PX4 takes its own
# offboard-loss failsafe after COM_OF_LOSS_T (1 s; no RC: Return), which the companion finds
# on waking and never countermands.
STALL_REACTIONS = {"sim-ardupilot.yaml": ["loop_overrun"], "sim-px4.yaml": ["pilot_takeover", "loop_overrun"]}


@pytest.mark.slow
@pytest.mark.parametrize("profile_name", list(STALL_REACTIONS))
@pytest.mark.parametrize("into_goto_s", [0.5, 5.0])  # accelerating towards the goal / holding at it
def test_a_three_second_stall_of_the_companion_moves_the_vehicle_less_than_1_5_m(
        tmp_path: Path, profile_name: str, into_goto_s: float) -> None:
    """Issue 11: the whole companion stopped 3 s (``companion_stall``: no loop, no mission
    step, no log drain) while the autopilot model flies on. The vehicle moves <= 1.5 m while
    the companion is frozen; on waking the companion sees the periods it missed (a
    loop_overrun, not a link loss: every queued sample is there) and hands the platform over;
    the log holds the stall with no gap in the world's truth."""
    main_args = ["--sim", "--speed", "inf", "--quiet", "--profile", str(APP_DIR / profile_name),
                 "--mission", "hover", "--set", "sim.wall_x_m=10.0",
                 "--fault", f"companion_stall@goto+{into_goto_s}:3", "--out", str(tmp_path / "run")]
    assert main(main_args) == 1  # the mission did not complete: the safe reaction ended it
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    (stall,) = summary["faults_injected"]
    t0, t1 = stall["t_s"], stall["t_s"] + 3.0
    assert [r["fault"] for r in summary["reactions"]] == STALL_REACTIONS[profile_name]
    assert all(t1 <= r["t_s"] <= t1 + 0.01 for r in summary["reactions"])  # seen on waking
    assert summary["loops"]["arm"]["overruns"] >= 3000 and summary["loops"]["platform"]["overruns"] >= 750
    log = read_log(tmp_path / "run" / "flight.mcap")
    truth = log["/sim/truth"]
    t = np.asarray(truth["t_s"], dtype=float)
    during = (t >= t0) & (t <= t1)
    assert np.diff(t[during]).max() < 0.02  # the world went on, and the log has it
    xyz = np.column_stack([np.asarray(truth[k], dtype=float)[during] for k in ("x", "y", "z")])
    assert np.linalg.norm(xyz - xyz[0], axis=1).max() <= 1.5
    arm_t = np.asarray(log["/arm"]["t_s"], dtype=float)
    assert not ((arm_t > t0 + 0.002) & (arm_t < t1)).any()  # no arm tick ran inside the stall
