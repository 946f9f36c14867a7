"""Run folders: one per flight or study, a `latest` link, a lock on --out, atomic summary.json."""

from __future__ import annotations

import datetime as dt
import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from companion.cli import main
from companion.flightlog.recorder import read_log
from companion.flightlog.run_dirs import RunDirError, claim_run_dir, new_run_dir, utc_stamp, write_json_atomic

REPO = Path(__file__).resolve().parents[1]
NOON = dt.datetime(2026, 12, 16, 12, 0, 5, tzinfo=dt.UTC)


def test_each_run_gets_its_own_utc_folder_and_latest_points_to_the_newest(tmp_path: Path) -> None:
    base = tmp_path / "runs" / "app"
    first = new_run_dir(base, NOON)
    second = new_run_dir(base, NOON)  # the same second: a suffix, not the same folder
    third = new_run_dir(base, NOON + dt.timedelta(seconds=1))
    assert first.name == "2026-12-16T12-00-05Z" and second.name == "2026-12-16T12-00-05Z-2"
    assert third.name == "2026-12-16T12-00-06Z"
    assert (base / "latest").is_symlink() and (base / "latest").resolve() == third.resolve()
    assert utc_stamp(NOON) < utc_stamp(NOON + dt.timedelta(hours=1))  # names sort by time


def test_a_folder_in_use_or_finished_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with claim_run_dir(out, tmp_path / "unused", ("summary.json",)) as path:
        assert path == out
        with pytest.raises(RunDirError, match="in use by another run"), claim_run_dir(out, tmp_path, ()):
            pass
        (path / "summary.json").write_text("{}")
    with pytest.raises(RunDirError, match=r"holds a finished run \(summary.json\)"), claim_run_dir(
        out, tmp_path, ("summary.json",)
    ):
        pass
    a_file = tmp_path / "file"
    a_file.write_text("x")
    with pytest.raises(RunDirError, match="exists and is not a folder"), claim_run_dir(a_file, tmp_path):
        pass
    assert not (tmp_path / "unused").exists()  # an explicit --out makes no timestamped folder


def test_summary_json_is_replaced_whole_or_not_at_all(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "summary.json"
    write_json_atomic(path, {"a": 1})
    assert json.loads(path.read_text()) == {"a": 1}

    def full_disk(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full_disk)
    with pytest.raises(OSError, match="No space"):
        write_json_atomic(path, {"a": 2, "b": "x" * 10_000})
    assert json.loads(path.read_text()) == {"a": 1}  # the old one intact
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]  # no temporary left behind


def _flying(log: Path) -> bool:
    """The log (read up to its unflushed tail) has the mission's first event: the mission
    runs, so its SIGTERM handler is installed."""
    if not log.exists():
        return False
    events: Any = read_log(log).get("/events", {}).get("text", [])
    return any("preflight started" in str(t) for t in events)


def test_a_flight_gets_its_own_folder_that_no_second_flight_can_take(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A flight without --out (another process, paced at real time on the simulated clock:
    ``--speed 1``, so a loaded machine slows it but cannot abort it with a loop overrun)
    gets runs/app/<UTC>/ and `latest`; a second flight given that folder as --out refuses
    in one line, exit 2; the first,
    stopped by SIGTERM, leaves an intact log with real UTC log times (the mission time in
    t_s); then the folder holds a finished flight and is refused too."""
    base = tmp_path / "runs" / "app"
    before_ns = time.time_ns()
    first = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "--sim", "--speed", "1", "--quiet",
         "--mission", str(REPO / "tests/data/hop.yaml"), "--set", f"app.log_dir={base}",
         "--set", "sensors.enabled=false", "--set", "estimation.enabled=false"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        deadline = time.monotonic() + 120
        while not _flying(base / "latest" / "flight.mcap"):
            assert first.poll() is None, first.communicate()
            assert time.monotonic() < deadline, "the first flight never started its mission"
            time.sleep(0.2)
        out = (base / "latest").resolve()
        assert out.parent == base.resolve() and out.name.startswith(utc_stamp()[:10])  # today, UTC
        assert main(["--sim", "--speed", "inf", "--quiet", "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "in use by another run" in err[0] and str(out) in err[0], err
        first.send_signal(signal.SIGTERM)
        _, stderr = first.communicate(timeout=120)
    finally:
        if first.poll() is None:
            first.kill()
    assert first.returncode == 0, stderr[-2000:]
    assert [p.name for p in base.iterdir() if p.name != "latest"] == [out.name]
    summary = json.loads((out / "summary.json").read_text())
    # (once under load, two test runs at once, one of these failed; the message was lost)
    assert summary["aborted_reason"] == "stopped", (summary["aborted_reason"], summary.get("reactions"))
    assert summary["log"] == str(out / "flight.mcap"), summary["log"]
    log = read_log(out / "flight.mcap")
    assert len(log["/arm"]["t_s"]) > 100, len(log["/arm"]["t_s"])
    assert any("stop requested" in t for t in log["/events"]["text"]), list(log["/events"]["text"])[-20:]
    from mcap.reader import make_reader

    with open(out / "flight.mcap", "rb") as f:
        stats = make_reader(f).get_summary()
    assert stats is not None and stats.statistics is not None
    assert before_ns <= stats.statistics.message_start_time <= time.time_ns()  # 2026, not 1970
    assert float(log["/arm"]["t_s"][0]) < 1.0  # the mission time starts at 0
    assert main(["--sim", "--speed", "inf", "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "holds a finished run" in err[0], err
