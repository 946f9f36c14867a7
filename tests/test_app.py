"""The onboard app end to end on the simulated vehicle: mission, log, summary, bad input."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.cli import main
from companion.flightlog.recorder import read_log
from companion.mission.phases import load_mission
from companion.profiles.app_profile import load_app_profile
from companion.profiles.profile import CONFIG_DIR
from companion.runtime.app import AppOptions, run_app

DATA = Path(__file__).parent / "data"


#: The app flights the tests below look at: every phase of the paper mission, shortened
#: (2 s ramp, 2 s hold), in the default run; the paper mission itself in the slow run.
#: (mission, hold [s])
FLIGHTS = [
    pytest.param((str(DATA / "every-phase.yaml"), 2.0), id="every-phase"),
    pytest.param(("paper", 5.0), id="paper", marks=pytest.mark.slow),
]


@pytest.fixture(scope="module", params=FLIGHTS)
def app_flight(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
               ) -> tuple[dict, Path, float]:
    mission, hold_s = request.param
    out = tmp_path_factory.mktemp("flight")
    profile = load_app_profile(None)  # the default: realistic sensors
    summary = run_app(
        profile, load_mission(mission), AppOptions(speed=float("inf"), out_dir=out, status=False)
    )
    return summary, out, hold_s


@pytest.fixture(scope="module")
def app_log(app_flight: tuple[dict, Path, float]) -> dict[str, dict[str, Any]]:
    """The flight's log, read once for the tests below."""
    return read_log(app_flight[1] / "flight.mcap")


def test_the_mission_flies_every_phase(app_flight: tuple[dict, Path, float]) -> None:
    summary, out, hold_s = app_flight
    assert summary["mission_complete"] is True
    assert summary["phases_completed"] == [
        "preflight",
        "arm",
        "takeoff",
        "goto",
        "approach",
        "contact",
        "release",
        "retract",
        "return",
        "land",
    ]
    assert summary["hold_samples"] > 0.8 * hold_s * 1000  # the hold at 1 kHz
    assert summary["force_error_rms_n"] <= 0.05
    assert 4.5 <= summary["force_peak_n"] <= 5.5
    assert json.loads((out / "summary.json").read_text())["mission_complete"] is True


def test_the_log_holds_every_loop_and_the_phase_events(
    app_flight: tuple[dict, Path, float], app_log: dict[str, dict[str, Any]]
) -> None:
    summary, _, _ = app_flight
    log = app_log
    assert {"/platform", "/arm", "/events", "/timing", "/sim/truth"} <= set(log)
    # every arm tick (1 kHz) from preflight to landing
    assert len(log["/arm"]["t_s"]) >= round(0.99 * summary["duration_s"] * 1000)
    texts = list(log["/events"]["text"])
    assert any("contact started" in t for t in texts) and any("land done" in t for t in texts)
    force = log["/arm"]["force_n"]
    assert float(force.max()) > 4.5 and abs(float(force[-1])) < 0.05  # pressed, then released


def test_no_joint_nears_its_torque_limit_in_any_phase(app_log: dict[str, dict[str, Any]]) -> None:
    """Landing and takeoff, where the autopilot flies on its own, included: there the arm's
    reaction is not cancelled and a law tuned for a held base limit-cycled at +-18 N m."""
    log = app_log
    arm, events = log["/arm"], log["/events"]
    limits = load_app_profile(None).vehicle.arm.torque_limit_nm
    t = np.asarray(arm["t_s"])
    starts = [(float(ts), str(text)) for ts, kind, text in zip(events["t_s"], events["kind"], events["text"],
                                                              strict=True)
              if kind == "phase" and str(text).endswith("started")]
    assert len(starts) == 10
    bounds = [*(ts for ts, _ in starts[1:]), float(t[-1]) + 1.0]
    for (t0, name), t1 in zip(starts, bounds, strict=True):
        window = (t >= t0) & (t < t1)
        for j, limit in enumerate(limits):
            tau = np.asarray(arm[f"tau{j + 1}"])[window]
            assert np.abs(tau).max() < 0.5 * limit, (name, j + 1, float(np.abs(tau).max()))
            step_rms = float(np.sqrt(np.mean(np.diff(tau) ** 2)))
            if "land" in name:  # the stowed arm, still: no step-to-step buzz
                assert step_rms < 0.1, (name, j + 1)
            # on the ground before take-off the arm held link 1 level against a pitch the
            # pose estimate predicted for a free body: 3.4 N m of step RMS at 250 Hz
            assert step_rms < 0.5, (name, j + 1, step_rms)


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["--set", "app.controller=pid"], "app.controller"),
        (["--set", "sim.wall_x_m=500"], "sim.wall_x_m: Input should be less than or equal to 100"),
        (["--set", "arm.rate_hz=fast"], "arm.rate_hz"),
        (["--set", "devices.autopilot.backend=mavlink"], "devices.autopilot"),
        (["--mission", "no-such-mission"], "unknown mission 'no-such-mission'"),
    ],
)
def test_a_bad_profile_refuses_to_start_and_writes_nothing(
    argv: list[str], fragment: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "never"
    assert main(["--sim", "--speed", "100", "--quiet", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err
    assert fragment in err and err.startswith("companion: error:")
    assert not out.exists()


def test_an_impossible_mission_order_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nphases:\n  - {type: takeoff, altitude_m: 1, timeout_s: 5}\n")
    assert (
        main(["--sim", "--speed", "100", "--quiet", "--mission", str(bad), "--out", str(tmp_path / "o")]) == 2
    )
    assert "phases[0] (takeoff): needs an arm phase first" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--wire"], "platform.output_mode"),  # MAVLink takes attitude + thrust only
        (["--speed", "inf", "--out", "FILE"], "is not a folder"),
        (["--speed", "inf", "--out", "/proc/no-such-dir/run"], "cannot create the run folder"),
    ],
)
def test_a_flight_that_cannot_run_is_refused_before_anything_opens(
    argv: list[str], message: str, tmp_path: Path, capsys
) -> None:
    a_file = tmp_path / "a-file"
    a_file.write_text("")
    argv = [str(a_file) if a == "FILE" else a for a in argv]
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "run")]
    assert main(["--sim", "--quiet", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "run").exists()


def test_the_preflight_check_passes_on_the_simulated_devices(capsys: pytest.CaptureFixture[str]) -> None:
    """`companion check` on the sim profile: the world runs while the devices are checked
    (the tare needs force samples), every row ok, exit 0."""
    assert main(["check", "--profile", str(CONFIG_DIR / "app" / "sim.yaml")]) == 0
    out = capsys.readouterr().out
    assert out.count("[ok]") == 4 and "[FAIL]" not in out  # link, servos, force sensor, tare
    assert "tared" in out
