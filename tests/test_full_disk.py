"""A full disk under the flight log (issue 5, item 5): a warning and a safe flight, not a crash.

The disk is really full here: a small tmpfs mounted in a private mount namespace
(``unshare -m``, root only; it vanishes with the process), so ``write`` fails with the
kernel's own ``ENOSPC`` at whatever byte the filesystem runs out. Where that cannot be
mounted, the per-process file size limit (``RLIMIT_FSIZE``: ``EFBIG`` from the kernel at
a fixed size) stands in for it. The log written before the disk filled must stay readable
with ``read_log``, every record must be either in the file or counted as dropped, and the
writer must warn once, not once per drain.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from companion.flightlog.recorder import EVENTS_TOPIC, read_log

REPO = Path(__file__).resolve().parents[1]


def _can_mount_tmpfs() -> bool:
    if os.geteuid() != 0 or shutil.which("unshare") is None or shutil.which("mount") is None:
        return False
    probe = subprocess.run(
        ["unshare", "-m", "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt && test -w /mnt"],
        capture_output=True, timeout=20,
    )
    return probe.returncode == 0


TMPFS = _can_mount_tmpfs()
needs_tmpfs = pytest.mark.skipif(not TMPFS, reason="needs root and unshare -m to mount a small tmpfs")


def run_on_full_disk(script: str, mount: Path, size_kb: int, *args: str) -> subprocess.CompletedProcess[str]:
    """Run ``script`` (python) with a ``size_kb`` tmpfs mounted at ``mount``, privately."""
    mount.mkdir(parents=True, exist_ok=True)
    cmd = f'mount -t tmpfs -o size={size_kb}k tmpfs "$1" && shift && exec "$@"'
    return subprocess.run(
        ["unshare", "-m", "sh", "-c", cmd, "sh", str(mount), sys.executable, "-c", script, *args],
        capture_output=True, text=True, timeout=240, cwd=REPO,
    )


RECORDER_SCRIPT = textwrap.dedent("""
    import json, logging, os, shutil, sys, time
    from pathlib import Path
    from companion.flightlog.recorder import Recorder
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(message)s")
    disk, out, filler_kb, free_at_s, limit = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3]), \\
        float(sys.argv[4]), int(sys.argv[5])
    if limit:  # no tmpfs: the kernel's file size limit instead (EFBIG, SIGXFSZ ignored)
        import resource, signal
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
    filler = disk / "filler"
    if filler_kb:
        filler.write_bytes(b"\\0" * filler_kb * 1024)

    class Clock:
        t = 0.0
        def __call__(self):
            return self.t

    clock = Clock()
    rec = Recorder(disk / "flight.mcap", clock=clock, max_buffered_records=2000)
    ch = rec.channel("/x", {"i": int, "v": float})
    i, worst, full_at, health = 0, 0.0, None, []
    for k in range(1500):  # 30 s: 1 kHz records, drained at 50 Hz as the log loop does
        for _ in range(20):
            ch.append(i * 1e-3, i, i * 0.5)
            i += 1
        clock.t = k * 0.02
        t0 = time.perf_counter()
        rec.drain()
        worst = max(worst, time.perf_counter() - t0)
        h = rec.health()
        if h.failing and full_at is None:
            full_at = clock.t
        if free_at_s and clock.t >= free_at_s and filler.exists():
            filler.unlink()  # the operator frees space: the log must pick up again
            health.append(("freed", clock.t))
    rec.close()
    shutil.copy(disk / "flight.mcap", out / "flight.mcap")
    print(json.dumps({"appended": i, "full_at_s": full_at, "worst_drain_s": worst,
                      "health": rec.health().__dict__, "summary": rec.summary()}))
""")


def _check_recording(result: subprocess.CompletedProcess[str], out: Path, recovers: bool) -> dict:
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr, result.stderr
    report = json.loads(result.stdout.strip().splitlines()[-1])
    h = report["health"]
    assert report["full_at_s"] is not None and report["full_at_s"] > 1.0, report  # it did fill up
    assert h["write_errors"] > 0 and h["fault_episodes"] == 1, h
    assert h["records_dropped"] > 0 and h["records_buffered"] == 0, h
    warned = [ln for ln in result.stderr.splitlines() if "failed (" in ln and "the flight goes on" in ln]
    assert len(warned) == 1, result.stderr  # once, not once per drain
    assert report["worst_drain_s"] < 0.5, report  # the log loop is never stalled
    log = read_log(out / "flight.mcap")
    i = log["/x"]["i"]
    np.testing.assert_array_equal(log["/x"]["v"], i * 0.5)
    assert np.all(np.diff(i) > 0)
    # what was written before the disk filled is there, from the first record on, no gap
    first_gap = int(np.argmax(np.diff(i) > 1)) if np.any(np.diff(i) > 1) else len(i) - 1
    assert i[0] == 0 and first_gap + 1 >= 1000, (i[:3], first_gap)  # at least the first second
    np.testing.assert_array_equal(i[: first_gap + 1], np.arange(first_gap + 1))
    # every record is in the file or counted as dropped; the recorder's own warning events
    # (one when the disk filled, one when it took data again) count the same way
    emitted = 2 if recovers else 1
    in_file = len(log.get(EVENTS_TOPIC, {}).get("t_s", []))
    assert h["records_dropped"] == (report["appended"] - len(i)) + (emitted - in_file), (len(i), in_file, h)
    return {"log": log, "report": report}


@needs_tmpfs
def test_a_full_disk_is_warned_once_and_the_log_recovers_when_space_returns(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    res = run_on_full_disk(RECORDER_SCRIPT, tmp_path / "disk", 1024, str(tmp_path / "disk"), str(out),
                           "928", "20.0", "0")
    checked = _check_recording(res, out, recovers=True)
    h = checked["report"]["health"]
    assert not h["failing"]
    assert sum("works again" in ln for ln in res.stderr.splitlines()) == 1, res.stderr
    i = checked["log"]["/x"]["i"]
    assert i[-1] == checked["report"]["appended"] - 1  # recording went on to the end
    texts = list(checked["log"][EVENTS_TOPIC]["text"])
    assert any("No space left on device" in t for t in texts) and any("works again" in t for t in texts)
    with open(out / "flight.mcap", "rb") as f:
        assert make_reader(f).get_summary() is not None  # closed cleanly: indexed again


@needs_tmpfs
def test_a_disk_that_stays_full_leaves_a_readable_log_and_counts_what_is_lost(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    res = run_on_full_disk(RECORDER_SCRIPT, tmp_path / "disk", 128, str(tmp_path / "disk"), str(out),
                           "0", "0", "0")
    checked = _check_recording(res, out, recovers=False)
    assert checked["report"]["health"]["failing"]
    assert checked["report"]["summary"]["log_write_errors"] == checked["report"]["health"]["write_errors"]
    assert "closed with" in res.stderr and "records not written" in res.stderr


def test_a_file_size_limit_is_handled_like_a_full_disk(tmp_path: Path) -> None:
    """Without root: the kernel refuses writes past RLIMIT_FSIZE (EFBIG) the same way."""
    out = tmp_path / "out"
    out.mkdir()
    disk = tmp_path / "disk"
    disk.mkdir()
    res = subprocess.run(
        [sys.executable, "-c", RECORDER_SCRIPT, str(disk), str(out), "0", "0", str(96 * 1024)],
        capture_output=True, text=True, timeout=240, cwd=REPO,
    )
    checked = _check_recording(res, out, recovers=False)
    assert "File too large" in checked["report"]["health"]["last_error"]


APP_SCRIPT = textwrap.dedent("""
    import json, pathlib, sys
    from companion.runtime.app import AppOptions, run_app
    from companion.profiles.app_profile import load_app_profile
    from companion.mission.phases import load_mission
    disk, out = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
    summary_path = disk / "run" / "summary.json"
    import companion.runtime.app as app_module
    real_write = app_module.write_json_atomic

    def write_json_atomic(path, data):
        # summary.json is the one file the app writes besides the log: keep a copy outside
        # the full disk so the flight can be judged (app.py itself then tries the full disk)
        if path == summary_path:
            real_write(out / "summary.json", data)
        return real_write(path, data)

    app_module.write_json_atomic = write_json_atomic
    profile = load_app_profile(None)
    mission = load_mission(sys.argv[3])
    try:
        run_app(profile, mission, AppOptions(speed=float("inf"), out_dir=disk / "run", status=False))
    except OSError as err:
        print(f"after the flight: {err!r}", file=sys.stderr)
""")

HOP = """name: hop
phases:
  - {type: preflight, timeout_s: 5}
  - {type: arm, timeout_s: 5}
  - {type: takeoff, altitude_m: 1.0, tolerance_m: 0.05, timeout_s: 10}
  - {type: land, timeout_s: 20}
"""


@pytest.mark.slow  # a whole app flight in a child process (the writer's own tests above: default run)
@needs_tmpfs
def test_the_app_flies_its_mission_with_the_log_on_a_full_disk(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    mission = tmp_path / "hop.yaml"
    mission.write_text(HOP)
    res = run_on_full_disk(APP_SCRIPT, tmp_path / "disk", 64, str(tmp_path / "disk"), str(out), str(mission))
    assert res.returncode == 0, res.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mission_complete"], summary
    assert summary["phases_completed"] == ["preflight", "arm", "takeoff", "land"], summary
    log = summary["log_health"]
    assert log["write_errors"] > 0 and log["records_dropped"] > 0 and log["fault_episodes"] == 1, log
    warned = [ln for ln in res.stderr.splitlines() if "the flight goes on" in ln]
    assert len(warned) == 1, res.stderr


@pytest.mark.slow
@needs_tmpfs
def test_the_cli_exits_cleanly_when_the_disk_is_full(tmp_path: Path) -> None:
    mission = tmp_path / "hop.yaml"
    mission.write_text(HOP)
    disk = tmp_path / "disk"
    script = ("import sys; from companion.cli import main; "
              f"sys.exit(main(['--sim', '--speed', 'inf', '--quiet', '--mission', {str(mission)!r}, "
              f"'--out', {str(disk / 'run')!r}]))")
    res = run_on_full_disk(script, disk, 64)
    assert "Traceback" not in res.stderr, res.stderr[-2000:]
    assert res.returncode == 0, res.stderr[-2000:]
