"""CAN bus construction and sharing (python-can).

* :class:`CanBusConfig` is the frozen profile value (``interface``, ``channel``, ``bitrate``).
* :func:`open_bus` validates it against python-can's known interfaces and opens the bus,
  turning every python-can setup error into :class:`DriverConfigError` naming the field.
* :class:`CanLink` owns one bus and the one :class:`can.Notifier` it may have (python-can
  allows one Notifier per bus), delivers every received frame to the subscribed callbacks
  **on the asyncio loop thread** (``Notifier(..., loop=loop)``), and lets several drivers
  (servos and force sensor on one ``can0``) share it, reference counted.

Sending never blocks: :meth:`CanLink.send_nowait` calls ``bus.send(msg, timeout=0)`` and
returns False on a python-can error (full transmit queue, bus-off), which the caller counts.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import can

from companion.drivers.base import DriverConfigError, DriverError

__all__ = ["CanBusConfig", "CanLink", "FrameCallback", "open_bus"]

log = logging.getLogger(__name__)

FrameCallback = Callable[[can.Message], None]


@dataclass(frozen=True, slots=True)
class CanBusConfig:
    """One CAN bus: python-can ``interface`` name, ``channel`` (``can0``, a virtual
    channel name, ...) and nominal ``bitrate`` in bit/s (ignored by ``virtual``; set with
    ``ip link`` for ``socketcan``).

    ``polled``: no Notifier; received frames are dispatched when a driver reads
    (:meth:`CanLink.poll`). For buses without a file descriptor (python-can's ``virtual``),
    whose Notifier is a thread that delivers a frame whenever it next gets the GIL: on a
    loaded desk computer that is milliseconds, and the 1 kHz arm loop goes unstable on
    stale joint replies. ``socketcan`` has a descriptor, and its Notifier reads on the
    loop itself (``loop.add_reader``) as frames arrive."""

    interface: str
    channel: str
    bitrate: int = 1_000_000
    polled: bool = False

    def validate(self, field_prefix: str) -> None:
        """Raise DriverConfigError naming ``field_prefix.<field>`` for an unusable value."""
        if not isinstance(self.interface, str) or self.interface not in can.VALID_INTERFACES:
            known = ", ".join(sorted(can.VALID_INTERFACES))
            raise DriverConfigError(
                f"{field_prefix}.interface",
                f"unknown python-can interface {self.interface!r} (known: {known})",
            )
        if not isinstance(self.channel, str) or not self.channel.strip():
            raise DriverConfigError(f"{field_prefix}.channel", "must be a non-empty string")
        if not isinstance(self.bitrate, int) or not 10_000 <= self.bitrate <= 1_000_000:
            raise DriverConfigError(
                f"{field_prefix}.bitrate",
                f"must be a classic CAN bitrate 10000..1000000 bit/s, got {self.bitrate!r}",
            )


def open_bus(config: CanBusConfig, field_prefix: str) -> can.BusABC:
    """Validate ``config`` and open the bus; python-can errors become DriverConfigError."""
    config.validate(field_prefix)
    try:
        if config.interface == "socketcan":
            # socketcan takes its bitrate from `ip link`, not from python-can
            return can.Bus(interface=config.interface, channel=config.channel)
        return can.Bus(
            interface=config.interface, channel=config.channel, bitrate=config.bitrate
        )
    except (can.CanError, OSError, ValueError, ImportError, TypeError) as exc:
        raise DriverConfigError(
            f"{field_prefix}.channel",
            f"cannot open {config.interface} channel {config.channel!r}: {exc}",
        ) from exc


class CanLink:
    """One opened bus + its Notifier, shared by the drivers subscribed to it.

    ``await open()`` (reference counted) opens the bus and starts the Notifier on the
    running loop; ``await close()`` stops it when the last user closes. Callbacks run on
    the loop thread and must not raise (a raising callback is logged and counted in
    :attr:`callback_errors`, the others still get the frame).
    """

    def __init__(self, config: CanBusConfig, field_prefix: str) -> None:
        config.validate(field_prefix)
        self.config = config
        self.field_prefix = field_prefix
        self._bus: can.BusABC | None = None
        self._notifier: can.Notifier | None = None
        self._callbacks: list[FrameCallback] = []
        self._users = 0
        self._claims: dict[int, str] = {}
        self.callback_errors = 0
        self.send_errors = 0

    def claim(self, ids: Iterable[int], owner: str, field_path: str) -> None:
        """Reserve standard frame IDs for one driver on this link.

        Raises DriverConfigError naming ``field_path`` if another driver on the same bus
        already uses one of them (e.g. a servo with CAN ID 1 and an RFT sending on 0x001:
        the servo would take the sensor's frames as torque commands).
        """
        ids = list(ids)
        for fid in ids:
            other = self._claims.get(fid)
            if other is not None and other != owner:
                raise DriverConfigError(
                    field_path, f"frame ID 0x{fid:03X} is already used on this bus by {other}"
                )
        for fid in ids:
            self._claims[fid] = owner

    @property
    def bus(self) -> can.BusABC:
        """The open bus; raises DriverError when the link is not open."""
        if self._bus is None:
            raise DriverError(f"{self.field_prefix}: CAN link is not open")
        return self._bus

    @property
    def is_open(self) -> bool:
        return self._bus is not None

    def subscribe(self, callback: FrameCallback) -> None:
        """Deliver every received frame to ``callback`` (on the loop thread)."""
        if callback not in self._callbacks:
            self._callbacks.append(callback)

    def unsubscribe(self, callback: FrameCallback) -> None:
        if callback in self._callbacks:
            self._callbacks.remove(callback)

    def _dispatch(self, msg: can.Message) -> None:
        for callback in self._callbacks:
            try:
                callback(msg)
            except Exception:  # a receive path must never raise out of the notifier
                self.callback_errors += 1
                log.exception("%s: CAN frame callback failed", self.field_prefix)

    def _on_error(self, exc: Exception) -> None:
        log.error("%s: CAN receive error: %s", self.field_prefix, exc)

    async def open(self) -> None:
        """Open the bus and start the Notifier on the running loop (reference counted)."""
        self._users += 1
        if self._bus is not None:
            return
        try:
            self._bus = open_bus(self.config, self.field_prefix)
        except DriverConfigError:
            self._users -= 1
            raise
        if self.config.polled:
            return
        listener = _CallbackListener(self._dispatch, self._on_error)
        self._notifier = can.Notifier(
            self._bus, [listener], timeout=0.05, loop=asyncio.get_running_loop()
        )

    def poll(self) -> int:
        """Polled links: dispatch every frame waiting on the bus now; returns how many.
        A no-op (0) for a link with a Notifier."""
        bus = self._bus
        if bus is None or self._notifier is not None:
            return 0
        n = 0
        while True:
            try:
                msg = bus.recv(timeout=0.0)
            except can.CanError as exc:
                self._on_error(exc)
                return n
            if msg is None:
                return n
            self._dispatch(msg)
            n += 1

    async def close(self) -> None:
        """Drop one user; stop the Notifier and shut the bus down after the last one."""
        if self._users > 0:
            self._users -= 1
        if self._users > 0 or self._bus is None:
            return
        notifier, bus = self._notifier, self._bus
        self._notifier, self._bus = None, None
        if notifier is not None:
            notifier.stop(timeout=1.0)
        bus.shutdown()

    def send_nowait(self, arbitration_id: int, data: bytes) -> bool:
        """Send one standard-ID data frame without blocking; False (and log) on failure."""
        bus = self._bus
        if bus is None:
            self.send_errors += 1
            return False
        msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
        try:
            bus.send(msg, timeout=0)
        except can.CanError as exc:
            self.send_errors += 1
            log.debug("%s: send 0x%03X failed: %s", self.field_prefix, arbitration_id, exc)
            return False
        return True


class _CallbackListener(can.Listener):
    """python-can Listener forwarding frames and errors to plain callables."""

    def __init__(self, on_frame: FrameCallback, on_error: Callable[[Exception], None]) -> None:
        self._on_frame = on_frame
        self._on_err = on_error

    def on_message_received(self, msg: can.Message) -> None:
        self._on_frame(msg)

    def on_error(self, exc: Exception) -> None:
        self._on_err(exc)

    def stop(self) -> None:
        return None
