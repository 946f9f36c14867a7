"""The app started as systemd starts it: READY once the loops run, WATCHDOG at half the
watchdog period, and SIGTERM in the middle of a contact: force ramped down, log complete,
exit 0. Runs in real time (about 25 s). The SIGTERM is sent when the log shows the hold, not
after a wall-clock wait: on a loaded machine the simulated time runs slower than the wall's."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from companion.flightlog.recorder import read_log

DATA = Path(__file__).parent / "data"
WATCHDOG_USEC = 400_000  # the app must kick every 0.2 s


def _holding(log_path: Path, force_n: float = 2.9, for_s: float = 0.5) -> bool:
    """The flight log (read up to its unflushed tail) shows the 3 N hold for ``for_s`` of
    mission time: the stop then comes in the middle of the contact, however slow the machine."""
    arm = read_log(log_path).get("/arm", {})
    if "force_sp_n" not in arm:
        return False
    t = arm["t_s"][arm["force_sp_n"] > force_n]
    return bool(t.size) and float(t[-1] - t[0]) >= for_s


# real time: the watchdog cadence is a wall-clock property of the running app, which a
# loaded machine cannot keep (CI runs it with -m realtime)
@pytest.mark.realtime
def test_notify_watchdog_and_sigterm_mid_contact(tmp_path: Path) -> None:
    sock_path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(sock_path))
    sock.settimeout(0.1)
    out = tmp_path / "flight"
    env = dict(os.environ, NOTIFY_SOCKET=str(sock_path), WATCHDOG_USEC=str(WATCHDOG_USEC))
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "--sim", "--mission", str(DATA / "short-contact.yaml"),
         "--set", "sensors.enabled=false", "--set", "estimation.enabled=false", "--out", str(out)],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )
    messages: list[tuple[float, str]] = []
    lines: list[str] = []
    done = threading.Event()

    def listen() -> None:  # stamp every notification when it arrives, as systemd would
        while not done.is_set():
            try:
                messages.append((time.monotonic(), sock.recv(4096).decode()))
            except TimeoutError:
                continue

    listener = threading.Thread(target=listen, daemon=True)
    listener.start()
    pressing = False
    try:
        os.set_blocking(proc.stdout.fileno(), False)  # type: ignore[union-attr]
        deadline = time.monotonic() + 180.0  # a bound only: the condition below is the log's
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.3)
            chunk = proc.stdout.read()  # type: ignore[union-attr]
            if chunk:
                lines.extend(chunk.decode(errors="replace").splitlines())
            if any("contact started" in line for line in lines) and _holding(out / "flight.mcap"):
                pressing = True
                proc.send_signal(signal.SIGTERM)
                break
        assert pressing, "\n".join(lines[-30:])
        rc = proc.wait(timeout=60)
        time.sleep(0.3)
    finally:
        done.set()
        listener.join(timeout=2)
        if proc.poll() is None:
            proc.kill()
        sock.close()
    assert rc == 0, "\n".join(lines[-30:])
    kinds = [m for _, m in messages]
    assert kinds.count("READY=1\nSTATUS=loops running") == 1 or any(k.startswith("READY=1") for k in kinds)
    ready_at = next(t for t, m in messages if m.startswith("READY=1"))
    stopping_at = next(t for t, m in messages if m.startswith("STOPPING=1"))
    kicks = [t for t, m in messages if m == "WATCHDOG=1" and ready_at < t < stopping_at]
    assert len(kicks) > 20
    gaps = np.diff(kicks)
    assert np.median(gaps) < WATCHDOG_USEC / 1e6 * 0.6  # about half the period
    assert gaps.max() < WATCHDOG_USEC / 1e6  # never a whole period without a kick

    log = read_log(out / "flight.mcap")
    events = list(log["/events"]["text"])
    signal_index = next(i for i, e in enumerate(events) if "SIGTERM" in e)
    assert any("force to zero" in e for e in events[signal_index:])
    t_sig = float(log["/events"]["t_s"][signal_index])
    arm = log["/arm"]
    before = arm["force_sp_n"][(arm["t_s"] > t_sig - 0.5) & (arm["t_s"] < t_sig)]
    assert before.min() > 2.9  # it was pressing with 3 N
    after = arm["force_n"][arm["t_s"] > t_sig + 1.5]
    assert after.size > 0 and abs(float(after[0])) < 0.2  # released within the stop ramp
    assert arm["t_s"][-1] > t_sig + 1.5  # the log runs through the shutdown sequence
    summary = (out / "summary.json").read_text()
    assert '"aborted_reason": "stopped"' in summary
