"""The systemd notification protocol (``sd_notify(3)``), in pure stdlib.

Under a ``Type=notify`` unit systemd passes the path of a datagram socket in
``NOTIFY_SOCKET``; the service sends newline-separated ``KEY=VALUE`` assignments to it:

* ``READY=1`` once start-up is finished (here: once the control loops run),
* ``WATCHDOG=1`` at least every ``WatchdogSec`` (``WATCHDOG_USEC`` in the environment;
  systemd recommends half of it), or systemd kills and, with ``Restart=on-failure``,
  restarts the service,
* ``STOPPING=1`` when the service begins its shutdown,
* ``STATUS=...`` a free-form line shown by ``systemctl status``,
* ``EXTEND_TIMEOUT_USEC=...`` to ask for more time for a start-up or shutdown step.

``NOTIFY_SOCKET`` is a file-system path (``/run/systemd/notify``) or, when it starts with
``@``, a name in the abstract namespace (the ``@`` stands for the leading NUL byte).
``WATCHDOG_PID``, when set, names the process the watchdog is meant for; any other process
(a child that inherited the environment) must not send ``WATCHDOG=1``.

Outside systemd (no ``NOTIFY_SOCKET``) every method is a no-op. No method raises into the
caller: the app calls these from its control loop, where a full or vanished socket must
not become a crash. Send failures are counted in :attr:`Notifier.send_errors` instead, with
the last one kept in :attr:`Notifier.last_error`; every method returns whether the message
was handed to the kernel.

The socket is non-blocking, so a congested notification socket costs one failed send, not
a stalled control loop. With ``NotifyAccess=main`` systemd accepts messages only from the
service's main process; threads of that process are fine.
"""

from __future__ import annotations

import contextlib
import os
import socket
from collections.abc import Mapping

__all__ = ["Notifier"]


def _parse_address(value: str) -> str | None:
    """NOTIFY_SOCKET -> address for ``socket.sendto``, or None if unusable.

    Only AF_UNIX addresses are supported (systemd >= 254 also knows ``vsock:``, used for
    virtual machines, not for a service on a Raspberry Pi).
    """
    if value.startswith("/"):
        return value
    if value.startswith("@") and len(value) > 1:
        return "\0" + value[1:]
    return None


def _parse_usec(value: str | None) -> int | None:
    if value is None:
        return None
    try:
        usec = int(value)
    except ValueError:
        return None
    return usec if usec > 0 else None


def _parse_pid(value: str | None) -> int | None:
    if value is None:
        return None
    try:
        pid = int(value)
    except ValueError:
        return None
    return pid if pid > 0 else None


class Notifier:
    """Sends sd_notify messages to systemd; a silent no-op when not under systemd.

    Build it with :meth:`from_environment`; the constructor is for tests and for callers
    that parsed the environment themselves.

    Args:
        address: the AF_UNIX address to send to (a path, or ``"\\0name"`` for the abstract
            namespace), or None to disable all notifications.
        watchdog_usec: the service's watchdog period in microseconds (``WATCHDOG_USEC``),
            or None when the watchdog is off or not meant for this process.
    """

    def __init__(self, address: str | None, watchdog_usec: int | None = None) -> None:
        self._address = address
        self._watchdog_usec = watchdog_usec if address is not None else None
        self._sock: socket.socket | None = None
        self.send_errors = 0
        """Number of messages that could not be sent (socket missing, full, refused, ...)."""
        self.last_error: str | None = None
        """The last send failure, as text, for a status line or a log record."""
        self.messages_sent = 0
        """Number of messages handed to the kernel."""

    @classmethod
    def from_environment(
        cls,
        environ: Mapping[str, str] | None = None,
        *,
        pid: int | None = None,
        unset_environment: bool = False,
    ) -> Notifier:
        """Read ``NOTIFY_SOCKET``, ``WATCHDOG_USEC`` and ``WATCHDOG_PID``.

        Args:
            environ: the environment to read (default ``os.environ``).
            pid: our process id (default ``os.getpid()``), compared with ``WATCHDOG_PID``.
            unset_environment: remove the three variables from ``os.environ`` afterwards,
                so that child processes do not inherit them (like ``sd_notify(1, ...)``).
                Only applies when ``environ`` is ``os.environ`` (the default).
        """
        env = os.environ if environ is None else environ
        address = _parse_address(env.get("NOTIFY_SOCKET", ""))
        watchdog_usec = _parse_usec(env.get("WATCHDOG_USEC"))
        watchdog_pid = _parse_pid(env.get("WATCHDOG_PID"))
        if watchdog_pid is not None and watchdog_pid != (os.getpid() if pid is None else pid):
            watchdog_usec = None  # the watchdog belongs to another process (sd_watchdog_enabled)
        if unset_environment and environ is None:
            for key in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
                os.environ.pop(key, None)
        return cls(address, watchdog_usec)

    # --- state -------------------------------------------------------------------------

    @property
    def enabled(self) -> bool:
        """True when running under systemd with a notification socket."""
        return self._address is not None

    @property
    def watchdog_enabled(self) -> bool:
        """True when systemd expects ``WATCHDOG=1`` from this process."""
        return self._watchdog_usec is not None

    @property
    def watchdog_usec(self) -> int | None:
        """The watchdog timeout (``WatchdogSec``) in microseconds, or None."""
        return self._watchdog_usec

    @property
    def watchdog_interval_s(self) -> float | None:
        """How often to send ``WATCHDOG=1``: half the watchdog timeout, or None if off."""
        if self._watchdog_usec is None:
            return None
        return self._watchdog_usec / 2e6

    # --- messages ----------------------------------------------------------------------

    def ready(self, status: str | None = None) -> bool:
        """``READY=1`` (optionally with a status line in the same datagram)."""
        return self.notify("READY=1", *self._status_field(status))

    def watchdog(self) -> bool:
        """``WATCHDOG=1``; a no-op (returns False) when the watchdog is not ours."""
        if not self.watchdog_enabled:
            return False
        return self.notify("WATCHDOG=1")

    def stopping(self, status: str | None = None) -> bool:
        """``STOPPING=1``: the service has begun its orderly shutdown."""
        return self.notify("STOPPING=1", *self._status_field(status))

    def status(self, text: str) -> bool:
        """``STATUS=text``, shown by ``systemctl status``. Newlines become spaces."""
        return self.notify(*self._status_field(text))

    def extend_timeout(self, seconds: float) -> bool:
        """``EXTEND_TIMEOUT_USEC``: ask for ``seconds`` more for the current start/stop step."""
        return self.notify(f"EXTEND_TIMEOUT_USEC={max(0, round(seconds * 1e6))}")

    def notify(self, *fields: str) -> bool:
        """Send raw ``KEY=VALUE`` fields in one datagram. Never raises."""
        if self._address is None or not fields:
            return False
        data = "\n".join(fields).encode("utf-8", errors="replace")
        try:
            if self._sock is None:
                sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                sock.setblocking(False)
                self._sock = sock
            self._sock.sendto(data, self._address)
        except OSError as exc:
            self.send_errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            return False
        self.messages_sent += 1
        return True

    def close(self) -> None:
        """Close the socket (a later message opens a new one)."""
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
            self._sock = None

    def __enter__(self) -> Notifier:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return (
            f"Notifier(enabled={self.enabled}, watchdog_usec={self._watchdog_usec}, "
            f"sent={self.messages_sent}, send_errors={self.send_errors})"
        )

    @staticmethod
    def _status_field(text: str | None) -> tuple[str, ...]:
        if text is None:
            return ()
        # One assignment per line: a newline in the text would start another field.
        return ("STATUS=" + " ".join(text.splitlines()),)
