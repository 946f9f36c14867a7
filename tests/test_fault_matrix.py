"""The fault matrix end to end: every fault kind in simulation reaches its safe state in
time, the force after the fault stays within the matrix mission's ``max_force_n``, nothing
raises, the log is intact (``companion scenario faults``: the whole matrix is ``slow``,
about 60 s on two processes; the default run flies the rows of the stale pose and the
link loss, whose reactions fold the arm away from the wall). Plus one ``--fault`` flight
through the command line and a signal during the safe sequence; the flights showing that
the force rule, the deadline and a failing arm law each fail a row are ``slow`` too."""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import signal
from pathlib import Path
from typing import Any

import pytest

from companion.cli import main
from companion.flightlog.recorder import read_log
from companion.mission.phases import load_mission
from companion.profiles.app_profile import load_app_profile
from companion.runtime.app import App, AppOptions
from companion.study.fault_matrix import (
    FOLLOW_UP,
    MATRIX,
    MATRIX_MISSION,
    MAX_TILT_RAD,
    _log_problems,
    force_bound,
    run_matrix,
    run_row,
)

ROW_FIELDS = {"fault", "reaction", "time_to_safe_s", "deadline_s", "force_peak_n", "log_intact", "ok",
              "force_bound_n", "force_bound_from", "force_checked_peak_n"}
# the row the default run flies: the link lost outright, whose reaction folds the arm away
# from the wall at once (telemetry_loss, a stale pose and then the link loss, folds it the
# same way: it flies with the whole matrix in the slow run)
QUICK_ROWS = ("link_loss",)
MISSION_MAX_FORCE_N = next(p.max_force_n for p in load_mission(MATRIX_MISSION).phases if p.type == "contact")


@pytest.fixture(scope="module")
def quick_rows(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[dict[str, Any]], Path]:
    out = tmp_path_factory.mktemp("quick")
    # in child processes, as the whole matrix runs: a flight in the test process would
    # raise its peak RSS, which Linux reports as the peak of every child it starts later
    # (test_hostile_files.py measures its children's ru_maxrss)
    run_matrix(out, kinds=QUICK_ROWS, jobs=2)  # jobs > 1: in a child process
    return json.loads((out / "faults.json").read_text()), out


@pytest.fixture(scope="module")
def matrix(tmp_path_factory: pytest.TempPathFactory) -> tuple[int, str, list[dict[str, Any]], Path]:
    out = tmp_path_factory.mktemp("faults")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main(["scenario", "faults", "--out", str(out), "--jobs", "2", "--quiet"])
    rows = json.loads((out / "faults.json").read_text())
    return code, printed.getvalue(), rows, out


Matrix = tuple[int, str, list[dict[str, Any]], Path]


@pytest.mark.slow
# the whole matrix flies in this test's setup (the module fixture): 18 flights took 11 min (19 now)
# with --jobs 2 on this two-core machine shared with other test runs, above the default 300 s
@pytest.mark.timeout(1800)
def test_the_matrix_command_prints_the_table_and_exits_0(matrix: Matrix) -> None:
    code, printed, rows, _ = matrix
    assert code == 0, printed
    header = printed.splitlines()[0].split()
    assert header[:2] == ["fault", "reaction"] and "deadline" in header and "ok" in header
    assert "bound" in header
    assert f"{len(MATRIX)} of {len(MATRIX)} faults ok" in printed
    assert f"max_force_n of the {MATRIX_MISSION} mission ({MISSION_MAX_FORCE_N:g} N)" in printed
    assert [r["fault"] for r in rows] == list(MATRIX)


def _check_row(row: dict[str, Any], out: Path) -> None:
    kind = row["fault"]
    assert set(row) >= ROW_FIELDS
    assert row["ok"], row["problems"]
    assert row["detected"] == MATRIX[kind][1].value
    assert 0.0 <= row["time_to_safe_s"] <= row["deadline_s"]
    assert row["log_intact"] is True and row["force_peak_n"] > 0.0
    # the force after the fault within the mission's contact limit (contact_force: from
    # its deadline on, the excess force being the injected fault)
    assert row["force_bound_n"] == MISSION_MAX_FORCE_N
    assert row["force_bound_from"] == ("deadline" if kind == "contact_force" else "injection")
    assert row["force_checked_peak_n"] <= row["force_bound_n"]
    if kind != "contact_force":
        assert row["force_checked_peak_n"] == row["force_peak_n"]
    summary = json.loads((out / kind / "summary.json").read_text())
    # a row named after the supervisor's fault injects the kind that provokes it
    assert summary["faults_injected"][0]["kind"] == MATRIX[kind][0].get("kind", kind)
    assert row["tilt_peak_rad"] <= MAX_TILT_RAD and 0.0 <= row["detected_after_s"] <= row["deadline_s"]
    assert summary["reactions"][0]["fault"] == row["detected"]
    assert summary["aborted_reason"].startswith(row["detected"])
    if kind in FOLLOW_UP:
        assert FOLLOW_UP[kind].value in [r["fault"] for r in summary["reactions"][1:]]


@pytest.mark.slow
@pytest.mark.parametrize("kind", list(MATRIX))
def test_every_fault_reaches_its_safe_state_in_time(kind: str, matrix: Matrix) -> None:
    _, _, rows, out = matrix
    _check_row(next(r for r in rows if r["fault"] == kind), out)


@pytest.mark.parametrize("kind", QUICK_ROWS)
def test_the_arm_folds_off_the_wall_within_the_force_bound(
    kind: str, quick_rows: tuple[list[dict[str, Any]], Path]
) -> None:
    rows, out = quick_rows
    _check_fold(next(r for r in rows if r["fault"] == kind), out, kind)


@pytest.mark.slow
def test_a_stale_pose_folds_the_arm_off_the_wall_as_well(matrix: Matrix) -> None:
    _, _, rows, out = matrix
    _check_fold(next(r for r in rows if r["fault"] == "telemetry_loss"), out, "telemetry_loss")


def _check_fold(row: dict[str, Any], out: Path, kind: str) -> None:
    """A row whose reaction pulls the tool straight back, then folds the arm."""
    _check_row(row, out)
    assert row["force_peak_n"] < 3.5  # 3 N held: no rebound into the wall on the way out
    events = read_log(out / kind / "flight.mcap")["/events"]
    assert any("quick retract" in str(t) and "mm back first" in str(t) for t in events["text"])
    assert not any("step failed" in str(t) for t in events["text"])
    if kind == "link_loss":
        # the autopilot took its own failsafe (HOLD) while the link was down: the LAND the
        # reaction planned is not sent, and nobody waits for a landing that is not coming
        # (the safe sequence waited 30 s, then reported "platform step failed")
        assert any(str(t).startswith("land not sent: ") for t in events["text"])
        summary = json.loads((out / kind / "summary.json").read_text())
        assert summary["duration_s"] - summary["reactions"][-1]["t_s"] < 1.0


def test_the_force_bound_is_the_missions_contact_limit() -> None:
    mission = load_mission(MATRIX_MISSION)
    assert force_bound("link_loss", mission) == (MISSION_MAX_FORCE_N, "injection")
    assert force_bound("contact_force", mission) == (MISSION_MAX_FORCE_N, "deadline")
    with pytest.raises(ValueError, match="no contact phase"):
        force_bound("link_loss", load_mission("paper").model_copy(
            update={"phases": [p for p in load_mission("paper").phases if p.type != "contact"]}))


@pytest.mark.slow
def test_a_force_above_the_bound_after_the_fault_fails_the_row(tmp_path: Path) -> None:
    # a quick retract that takes the tool only 20 mm straight back before folding: the body,
    # nobody's to command after the link loss, pitches it back into the wall (measured
    # 21.8 N; 2.95 N with the shipped 80 mm): in time and intact, so only the force rule fails it
    (row,) = run_matrix(tmp_path / "short", ["safety.retract_clear_m=0.02"],
                        kinds=["link_loss"], jobs=2)  # one child process (see quick_rows)
    assert row.time_to_safe_s is not None and row.time_to_safe_s <= row.deadline_s and row.log_intact
    assert row.force_checked_peak_n > MISSION_MAX_FORCE_N
    assert not row.ok and row.problems.startswith(
        f"force {row.force_checked_peak_n:.2f} N after the fault, "
        f"above {MISSION_MAX_FORCE_N:g} N (the contact phase's max_force_n")


@pytest.mark.slow
def test_the_matrix_reports_a_missed_deadline(tmp_path: Path) -> None:
    row = run_row("contact_force", tmp_path / "tight",
                  ["safety.force_to_zero_s=0.003", "safety.force_ramp_s=0.003"])
    assert not row.ok and "deadline 5.0 ms" in row.problems and row.log_intact
    assert row.force_bound_from == "deadline" and row.force_peak_n > MISSION_MAX_FORCE_N


def test_the_matrix_reports_a_broken_log(
    quick_rows: tuple[list[dict[str, Any]], Path], tmp_path: Path
) -> None:
    out = quick_rows[1]
    reaction_t = json.loads((out / "link_loss" / "summary.json").read_text())["reactions"][0]["t_s"]
    cut = tmp_path / "cut.mcap"
    data = (out / "link_loss" / "flight.mcap").read_bytes()
    cut.write_bytes(data[: len(data) // 3])  # a writer killed early in the flight
    problems = _log_problems(cut, {"log_health": {}}, reaction_t, "link_loss")
    assert "log: no summary section (not closed cleanly)" in problems
    assert "log: no arm records after the reaction" in problems


def test_a_fault_from_the_command_line_ends_in_the_safe_sequence(tmp_path: Path) -> None:
    out = tmp_path / "flight"
    code = main(["--sim", "--speed", "inf", "--quiet", "--mission", "fault-matrix", "--out", str(out),
                 "--set", "app.on_stop=hold", "--fault", "servo_over_temperature@takeoff+0.5,joint=2"])
    assert code == 1  # the mission did not complete: it was aborted into its safe sequence
    summary = json.loads((out / "summary.json").read_text())
    injected = summary["faults_injected"][0]["text"]
    assert injected == "servo_over_temperature joint=2 temperature_c=95.0 to the end"
    (reaction,) = summary["reactions"]
    assert reaction["fault"] == "servo" and reaction["joint"] == 2
    assert "joint 2 at 95 °C" in reaction["reason"]
    events = read_log(out / "flight.mcap")["/events"]
    kinds = list(events["kind"])
    assert kinds.index("fault_injected") < kinds.index("fault") < kinds.index("reaction")
    assert any("retract the arm" in str(t) for t in events["text"])
    arm = read_log(out / "flight.mcap")["/arm"]
    after = arm["t_s"] > reaction["t_s"]
    assert after.any() and (arm["tau3"][after] == 0.0).all()  # joint 2 torque off from then on


@pytest.mark.slow
def test_an_arm_law_that_keeps_failing_leaves_the_arm_limp_and_the_vehicle_to_the_autopilot(
    tmp_path: Path,
) -> None:
    out = tmp_path / "flight"
    code = main(["--sim", "--speed", "inf", "--quiet", "--mission", "fault-matrix", "--out", str(out),
                 "--set", "app.on_stop=hold", "--fault", "controller_nan@contact+1.5:0.2"])
    assert code == 1
    first, limp = json.loads((out / "summary.json").read_text())["reactions"]
    assert first["fault"] == limp["fault"] == "controller"
    assert limp["reaction"] == "torque off on every joint; stop commanding the platform; hold"
    assert 0.010 < limp["t_s"] - first["t_s"] <= 0.012  # safety.controller_fault_hold_s, one tick late
    log = read_log(out / "flight.mcap")
    arm, truth = log["/arm"], log["/sim/truth"]
    off = arm["t_s"] > limp["t_s"]
    assert off.any() and all((arm[f"tau{i}"][off] == 0.0).all() for i in (1, 2, 3))
    after = truth["t_s"] > limp["t_s"] + 0.05
    assert truth["force_n"][after].max() < 0.5  # a limp arm does not press
    assert abs(truth["pitch"][after]).max() < 0.3  # the autopilot's hold keeps the vehicle upright


def test_a_signal_during_the_safe_sequence_does_not_cancel_it(tmp_path: Path) -> None:
    profile = load_app_profile(None)
    options = AppOptions(speed=float("inf"), out_dir=tmp_path, status=False)
    app = App(profile, load_mission("fault-matrix"), options)

    loop = asyncio.new_event_loop()
    try:
        mission: asyncio.Future[None] = loop.create_future()
        app.runner.in_safe_sequence = True
        app._on_signal(mission, signal.SIGTERM)
        assert not mission.cancelled()
        app.runner.in_safe_sequence = False
        app._on_signal(mission, signal.SIGTERM)
        assert mission.cancelled()
    finally:
        loop.close()
        app.recorder.close()
    texts = list(read_log(tmp_path / "flight.mcap")["/events"]["text"])
    assert texts == ["SIGTERM: the safe sequence is running; carrying on", "SIGTERM: stopping"]
