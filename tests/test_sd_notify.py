"""companion.runtime.sd_notify against a real AF_UNIX datagram socket, as systemd would bind it."""

from __future__ import annotations

import os
import socket
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from companion.runtime.sd_notify import Notifier


@pytest.fixture
def notify_socket(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    """A datagram socket bound in tmp_path, like /run/systemd/notify; yields (sock, path)."""
    path = tmp_path / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(2.0)
    try:
        yield sock, str(path)
    finally:
        sock.close()


def _recv(sock: socket.socket) -> str:
    return sock.recv(4096).decode("utf-8")


def _nothing_waiting(sock: socket.socket) -> bool:
    sock.setblocking(False)
    try:
        sock.recv(4096)
    except BlockingIOError:
        return True
    finally:
        sock.settimeout(2.0)
    return False


def test_messages_arrive_as_systemd_expects(notify_socket: tuple[socket.socket, str]) -> None:
    sock, path = notify_socket
    env = {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"}
    with Notifier.from_environment(env) as notifier:
        assert notifier.enabled and notifier.watchdog_enabled
        assert notifier.watchdog_usec == 2_000_000
        assert notifier.watchdog_interval_s == pytest.approx(1.0)
        assert notifier.ready()
        assert _recv(sock) == "READY=1"
        assert notifier.watchdog()
        assert _recv(sock) == "WATCHDOG=1"
        assert notifier.status("arm loop 500 Hz, platform loop 250 Hz")
        assert _recv(sock) == "STATUS=arm loop 500 Hz, platform loop 250 Hz"
        assert notifier.stopping()
        assert _recv(sock) == "STOPPING=1"
        assert notifier.ready(status="flying")
        assert _recv(sock) == "READY=1\nSTATUS=flying"
        assert notifier.extend_timeout(5.5)
        assert _recv(sock) == "EXTEND_TIMEOUT_USEC=5500000"
        assert notifier.messages_sent == 6 and notifier.send_errors == 0


def test_status_text_cannot_inject_fields(notify_socket: tuple[socket.socket, str]) -> None:
    sock, path = notify_socket
    notifier = Notifier.from_environment({"NOTIFY_SOCKET": path})
    notifier.status("line one\nREADY=1")
    assert _recv(sock) == "STATUS=line one READY=1"
    notifier.close()


def test_abstract_namespace_socket() -> None:
    name = f"companion-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(2.0)
    try:
        notifier = Notifier.from_environment({"NOTIFY_SOCKET": "@" + name})
        assert notifier.enabled
        assert notifier.ready()
        assert _recv(sock) == "READY=1"
        notifier.close()
    finally:
        sock.close()


def test_missing_environment_is_a_no_op() -> None:
    notifier = Notifier.from_environment({})
    assert not notifier.enabled and not notifier.watchdog_enabled
    assert notifier.watchdog_interval_s is None
    assert notifier.ready() is False
    assert notifier.watchdog() is False
    assert notifier.stopping() is False
    assert notifier.status("x") is False
    assert notifier.send_errors == 0 and notifier.messages_sent == 0


def test_watchdog_usec_without_socket_is_ignored() -> None:
    notifier = Notifier.from_environment({"WATCHDOG_USEC": "2000000"})
    assert not notifier.watchdog_enabled and notifier.watchdog_interval_s is None


@pytest.mark.parametrize("value", ["", "relative/path", "@", "vsock:2:1234"])
def test_unusable_socket_addresses_disable(value: str) -> None:
    assert not Notifier.from_environment({"NOTIFY_SOCKET": value}).enabled


def test_watchdog_pid_mismatch_means_no_watchdog(notify_socket: tuple[socket.socket, str]) -> None:
    sock, path = notify_socket
    env = {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid() + 1)}
    notifier = Notifier.from_environment(env)
    assert notifier.enabled and not notifier.watchdog_enabled
    assert notifier.watchdog_interval_s is None
    assert notifier.watchdog() is False
    assert _nothing_waiting(sock)
    # Other messages still go out: only the watchdog is tied to WATCHDOG_PID.
    assert notifier.ready()
    assert _recv(sock) == "READY=1"
    notifier.close()


def test_watchdog_pid_match(notify_socket: tuple[socket.socket, str]) -> None:
    sock, path = notify_socket
    env = {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "500000", "WATCHDOG_PID": "4242"}
    notifier = Notifier.from_environment(env, pid=4242)
    assert notifier.watchdog_interval_s == pytest.approx(0.25)
    assert notifier.watchdog()
    assert _recv(sock) == "WATCHDOG=1"
    notifier.close()


@pytest.mark.parametrize("value", ["0", "-5", "two seconds"])
def test_bad_watchdog_usec_means_no_watchdog(value: str, notify_socket: tuple[socket.socket, str]) -> None:
    _, path = notify_socket
    notifier = Notifier.from_environment({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": value})
    assert notifier.enabled and not notifier.watchdog_enabled


def test_send_errors_are_counted_not_raised(tmp_path: Path) -> None:
    notifier = Notifier.from_environment({"NOTIFY_SOCKET": str(tmp_path / "gone"), "WATCHDOG_USEC": "1000"})
    assert notifier.ready() is False
    assert notifier.watchdog() is False
    assert notifier.send_errors == 2
    assert notifier.last_error is not None and "FileNotFoundError" in notifier.last_error
    assert notifier.messages_sent == 0
    notifier.close()


def test_full_socket_does_not_block(notify_socket: tuple[socket.socket, str]) -> None:
    """A receiver that stops reading must cost failed sends, never a blocked control loop."""
    sock, path = notify_socket
    notifier = Notifier.from_environment({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000"})
    for _ in range(5000):  # far beyond the default queue length of an AF_UNIX datagram socket
        notifier.watchdog()
    assert notifier.send_errors > 0
    assert notifier.last_error is not None and "BlockingIOError" in notifier.last_error
    assert notifier.messages_sent + notifier.send_errors == 5000
    assert _recv(sock) == "WATCHDOG=1"
    notifier.close()


def test_unset_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "notify"))
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    notifier = Notifier.from_environment(unset_environment=True)
    assert notifier.enabled and notifier.watchdog_enabled
    for key in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
        assert key not in os.environ
