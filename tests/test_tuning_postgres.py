"""companion tune on a real PostgreSQL server: two worker processes on one study, and a
worker killed with SIGKILL mid-trial.

The fixture starts its own server (initdb + pg_ctl from Debian's postgresql package) on a
free loopback port with its data in a temporary folder, as the ``postgres`` user when the
tests run as root (postgres refuses to run as root).
"""

from __future__ import annotations

import glob
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

optuna = pytest.importorskip("optuna", reason="the tune extra is not installed")
pytest.importorskip("psycopg", reason="psycopg (the tune extra) is not installed")


def _pg_bin() -> Path | None:
    found = shutil.which("pg_ctl")
    if found:
        return Path(found).resolve().parent
    dirs = sorted(glob.glob("/usr/lib/postgresql/*/bin"))
    return Path(dirs[-1]) if dirs else None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def pg_url() -> Iterator[str]:
    bindir = _pg_bin()
    if bindir is None or not (bindir / "initdb").exists():
        pytest.skip("PostgreSQL server binaries (initdb, pg_ctl) not installed: apt-get install postgresql")
    as_user: list[str] = []
    tmp = Path(tempfile.mkdtemp(prefix="companion-pg-"))
    if os.geteuid() == 0:
        if shutil.which("runuser") is None:
            pytest.skip("running as root without runuser: cannot start postgres as another user")
        import pwd

        try:
            user = pwd.getpwnam("postgres")
        except KeyError:
            pytest.skip("running as root and there is no postgres user")
        os.chown(tmp, user.pw_uid, user.pw_gid)
        as_user = ["runuser", "-u", "postgres", "--"]
    data = tmp / "data"
    port = _free_port()
    env = {**os.environ, "LC_ALL": "C"}
    subprocess.run(
        [*as_user, str(bindir / "initdb"), "-D", str(data), "-U", "postgres", "--auth=trust", "-E", "UTF8"],
        check=True,
        capture_output=True,
        env=env,
        timeout=120,
    )
    opts = f"-p {port} -k {tmp} -c listen_addresses=127.0.0.1 -c fsync=off"
    subprocess.run(
        [
            *as_user,
            str(bindir / "pg_ctl"),
            "-D",
            str(data),
            "-o",
            opts,
            "-l",
            str(tmp / "log"),
            "-w",
            "-t",
            "60",
            "start",
        ],
        check=True,
        capture_output=True,
        env=env,
        timeout=90,
    )
    try:
        subprocess.run(
            [str(bindir / "createdb"), "-h", "127.0.0.1", "-p", str(port), "-U", "postgres", "tune"],
            check=True,
            capture_output=True,
            timeout=60,
        )
        yield f"postgresql://postgres@127.0.0.1:{port}/tune"
    finally:
        subprocess.run(
            [*as_user, str(bindir / "pg_ctl"), "-D", str(data), "-m", "fast", "-w", "stop"],
            capture_output=True,
            env=env,
            timeout=60,
        )
        shutil.rmtree(tmp, ignore_errors=True)


def _short(duration_s: float) -> list[str]:
    """A paper-arm flight of ``duration_s``: a third approach, a third ramp, a third hold."""
    third = duration_s / 3.0
    return [
        f"scenario.duration_s={duration_s}",
        f"scenario.approach.end_s={third}",
        f"scenario.contact.ramp_start_s={third}",
        f"scenario.contact.ramp_end_s={2 * third}",
        f"scenario.contact.hold_end_s={duration_s}",
    ]


SPACE = """
parameters:
  arm.impedance.damping_n_s_m: {low: 100.0, high: 1500.0, log: true}
  arm.task_x.reaching.alpha2: {low: 2.0, high: 30.0}
"""


def _worker(
    tmp: Path, url: str, study: str, trials: int, name: str, heartbeat: int = 10,
    duration_s: float = 0.6,
) -> subprocess.Popen[str]:
    space = tmp / "space.yaml"
    space.write_text(SPACE)
    cmd = [
        sys.executable,
        "-m",
        "companion.cli",
        "tune",
        "paper-arm",
        "--trials",
        str(trials),
        "--space",
        str(space),
        "--storage",
        url,
        "--study",
        study,
        "--out",
        str(tmp / name),
        "--startup-trials",
        "2",
        "--heartbeat",
        str(heartbeat),
    ]
    for kv in _short(duration_s):
        cmd += ["--set", kv]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _trials(url: str, study: str) -> list[Any]:
    return optuna.load_study(study_name=study, storage=url).get_trials()


@pytest.mark.slow  # two processes of real runs: 91 s on the loaded two-core machine
@pytest.mark.timeout(900)
def test_two_workers_share_one_postgres_study(tmp_path, pg_url):
    a = _worker(tmp_path, pg_url, "shared", 4, "a")
    b = _worker(tmp_path, pg_url, "shared", 4, "b")
    # worker a is held (SIGSTOP) from its first trial on until b has finished one, so that
    # trials from both are in the study however the machine schedules their start: left
    # alone, a finished all four trials before b had started once (CI, 2026-12-17)
    _hold_until_the_other_finished_a_trial(a, b, pg_url, "shared")
    outs = [p.communicate(timeout=600) for p in (a, b)]
    assert a.returncode == 0, outs[0][1][-2000:]
    assert b.returncode == 0, outs[1][1][-2000:]
    trials = _trials(pg_url, "shared")
    states = [t.state.name for t in trials]
    assert "RUNNING" not in states and "FAIL" not in states, states
    assert sum(s in ("COMPLETE", "PRUNED") for s in states) >= 4
    assert [t.number for t in trials] == list(range(len(trials)))  # none lost
    workers = {t.user_attrs["worker"].split(":")[1] for t in trials}
    assert workers == {str(a.pid), str(b.pid)}  # trials from both


def _hold_until_the_other_finished_a_trial(held: subprocess.Popen[str], other: subprocess.Popen[str],
                                           url: str, study: str) -> None:
    deadline = time.monotonic() + 300
    mine = f":{held.pid}"
    while not any(t.user_attrs.get("worker", "").endswith(mine) for t in _trials_or_none(url, study)):
        assert time.monotonic() < deadline and held.poll() is None, "the first worker never started a trial"
        time.sleep(0.05)
    held.send_signal(signal.SIGSTOP)
    try:
        while not any(t.user_attrs.get("worker", "").endswith(f":{other.pid}")
                      and t.state.name in ("COMPLETE", "PRUNED") for t in _trials_or_none(url, study)):
            assert time.monotonic() < deadline and other.poll() is None, "the second worker finished no trial"
            time.sleep(0.2)
    finally:
        held.send_signal(signal.SIGCONT)


def _trials_or_none(url: str, study: str) -> list[Any]:
    try:
        return _trials(url, study)
    except Exception:  # the study (or its tables) not created yet: KeyError, a database error
        return []


def _freeze_mid_trial(worker: subprocess.Popen[str], url: str, study: str) -> int | None:
    """Stop ``worker`` (SIGSTOP) while one of its trials is RUNNING and return that trial's
    number, the worker left stopped. A trial seen RUNNING by a poll can finish before a kill
    that follows the poll; a stopped worker cannot, so the trial is read after the stop.
    """
    mine = f":{worker.pid}"
    deadline = time.monotonic() + 300
    # first the worker's first trial, left alone: stopped every 0.2 s it would start slowly
    while not any(t.user_attrs.get("worker", "").endswith(mine) for t in _trials_or_none(url, study)):
        assert time.monotonic() < deadline and worker.poll() is None, "the worker never started a trial"
        time.sleep(0.2)
    while time.monotonic() < deadline:
        time.sleep(0.2)
        if worker.poll() is not None:
            assert worker.stderr is not None
            raise AssertionError(f"the worker ended (exit {worker.returncode}) before it was caught "
                                 f"mid-trial: {worker.stderr.read()[-2000:]}")
        worker.send_signal(signal.SIGSTOP)
        os.waitpid(worker.pid, os.WUNTRACED)  # returns once the worker is stopped
        for t in _trials_or_none(url, study):
            if t.state.name == "RUNNING" and t.user_attrs.get("worker", "").endswith(mine):
                return int(t.number)
        worker.send_signal(signal.SIGCONT)
    return None


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_a_worker_killed_mid_trial_leaves_the_study_consistent(tmp_path, pg_url):
    study = "killed"
    # 3 s flights (about a second of wall time each): a worker is mostly mid-trial
    a = _worker(tmp_path, pg_url, study, 12, "a", heartbeat=1, duration_s=3.0)
    b = _worker(tmp_path, pg_url, study, 12, "b", heartbeat=1, duration_s=3.0)
    killed_trial = _freeze_mid_trial(a, pg_url, study)
    assert killed_trial is not None, "worker a was never caught mid-trial"
    a.send_signal(signal.SIGKILL)
    a.wait(timeout=30)
    killed_at = time.monotonic()
    _, err = b.communicate(timeout=900)
    assert b.returncode == 0, err[-2000:]
    # trials finished by b after the kill: the study went on
    after = [
        t
        for t in _trials(pg_url, study)
        if t.user_attrs.get("worker", "").endswith(f":{b.pid}") and t.state.name in ("COMPLETE", "PRUNED")
    ]
    assert after
    # one more worker after the grace period (3 heartbeats): a stale trial is failed at the
    # start of its next trial at the latest, and its parameters flown again
    time.sleep(max(0.0, killed_at + 4.0 - time.monotonic()))
    c = _worker(tmp_path, pg_url, study, 13, "c", heartbeat=1, duration_s=3.0)
    _, err_c = c.communicate(timeout=600)
    assert c.returncode == 0, err_c[-2000:]
    trials = _trials(pg_url, study)
    by_number = {t.number: t for t in trials}
    assert by_number[killed_trial].state.name == "FAIL"
    assert "RUNNING" not in [t.state.name for t in trials]
    retried = [
        t
        for t in trials
        if optuna.storages.RetryHeartbeatStaleTrialCallback.retried_trial_number(t) == killed_trial
    ]
    assert len(retried) == 1
    assert retried[0].params == by_number[killed_trial].params
    assert retried[0].state.name in ("COMPLETE", "PRUNED")
