"""Byte transports for MAVLink on asyncio: UDP (in/out), TCP client, serial (stdlib termios).

pymavlink has no asyncio API, so the driver owns the sockets: a transport hands every
received chunk to a callback (``on_bytes(data)``) and sends with a non-blocking
``send(data) -> bool``. Datagram transports (UDP) deliver whole datagrams, so the parser
may drop a truncated frame at the end of one; stream transports (TCP, serial) may split a
frame across chunks.

URLs follow mavutil's spelling:

* ``udpin:HOST:PORT`` (or ``udp:``): bind and listen (PX4 SITL's offboard port 14540,
  mavlink-router's normal endpoint). Nothing is sent until the driver *binds* the link to
  the sender of the autopilot's first valid heartbeat (``bind_peer``); from then on
  replies go to that address only, and datagrams from any other address are dropped
  before parsing and counted (``stranger_datagrams``): one garbage datagram from another
  local process can no longer move the setpoint destination. ``unbind_peer`` lets a new
  heartbeat bind again (the driver calls it on link loss on a signed link only, where a
  heartbeat proves who sent it: an autopilot or router restarted on another port);
* ``udpout:HOST:PORT``: send to HOST:PORT from an ephemeral port, receive its replies;
* ``tcp:HOST:PORT``: TCP client, reconnects every ``reconnect_s`` while open;
* ``serial:/dev/ttyAMA0:921600`` (or ``serial:/dev/ttyACM0`` for 57600 baud): raw 8N1
  through termios, no pyserial needed.

Setup faults (unparsable URL, port in use, missing device) raise DriverConfigError naming
the profile field; per-chunk faults are reported through ``on_error(kind, message)``.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import termios
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from companion.drivers.base import DriverConfigError

__all__ = [
    "Endpoint",
    "SerialTransport",
    "TcpClientTransport",
    "Transport",
    "UdpTransport",
    "make_transport",
    "parse_url",
]

BytesCallback = Callable[[bytes], None]
ErrorCallback = Callable[[str, str], None]

_BAUDS = {
    9600: termios.B9600, 19200: termios.B19200, 38400: termios.B38400,
    57600: termios.B57600, 115200: termios.B115200, 230400: termios.B230400,
    460800: getattr(termios, "B460800", termios.B230400),
    500000: getattr(termios, "B500000", termios.B230400),
    921600: getattr(termios, "B921600", termios.B230400),
    1000000: getattr(termios, "B1000000", termios.B230400),
    1500000: getattr(termios, "B1500000", termios.B230400),
}


@dataclass(frozen=True, slots=True)
class Endpoint:
    """A parsed MAVLink URL. kind: 'udpin' | 'udpout' | 'tcp' | 'serial'."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 57600


def parse_url(url: str, field_path: str) -> Endpoint:
    """Parse a MAVLink URL; DriverConfigError(field_path, ...) if it cannot be used."""
    if not isinstance(url, str) or ":" not in url:
        raise DriverConfigError(field_path, f"cannot parse {url!r} (expected e.g. udpin:0.0.0.0:14540)")
    scheme, rest = url.split(":", 1)
    scheme = scheme.lower()
    if scheme in ("udp", "udpin", "udpout", "tcp"):
        host, sep, port_s = rest.rpartition(":")
        if not sep or not host:
            raise DriverConfigError(field_path, f"cannot parse {url!r}: expected {scheme}:HOST:PORT")
        try:
            port = int(port_s)
        except ValueError:
            raise DriverConfigError(
                field_path, f"cannot parse {url!r}: port {port_s!r} is not a number"
            ) from None
        if not 0 <= port <= 65535 or (port == 0 and scheme != "udpin" and scheme != "udp"):
            raise DriverConfigError(field_path, f"port out of range in {url!r}")
        kind = "udpin" if scheme == "udp" else scheme
        return Endpoint(kind=kind, host=host, port=port)
    if scheme == "serial":
        device, sep, baud_s = rest.rpartition(":")
        if not sep:
            device, baud_s = rest, "57600"
        if not device:
            raise DriverConfigError(field_path, f"cannot parse {url!r}: expected serial:DEVICE:BAUD")
        try:
            baud = int(baud_s)
        except ValueError:
            raise DriverConfigError(
                field_path, f"cannot parse {url!r}: baud {baud_s!r} is not a number"
            ) from None
        if baud not in _BAUDS:
            raise DriverConfigError(field_path, f"unsupported baud rate {baud} (use one of {sorted(_BAUDS)})")
        return Endpoint(kind="serial", device=device, baud=baud)
    raise DriverConfigError(field_path, f"cannot parse {url!r}: unknown scheme {scheme!r} "
                            "(udpin, udpout, udp, tcp, serial)")


class Transport(Protocol):
    """What the driver needs from a byte link."""

    datagram: bool

    async def open(self, on_bytes: BytesCallback, on_error: ErrorCallback) -> None: ...

    def send(self, data: bytes) -> bool: ...

    async def close(self) -> None: ...

    @property
    def connected(self) -> bool: ...


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpTransport) -> None:
        self._owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        self._owner._received(data, addr)

    def error_received(self, exc: Exception) -> None:
        self._owner._error("transport", str(exc))


class UdpTransport:
    """UDP transport: ``udpin`` binds and answers the bound peer only, ``udpout`` connects.

    ``sender``: the address of the datagram being delivered (set during ``on_bytes``), so
    the driver can bind to it. ``stranger_datagrams``: datagrams dropped because they came
    from another address than the bound peer (``udpout``: the kernel drops those, the
    socket is connected).
    """

    datagram = True

    def __init__(self, endpoint: Endpoint, field_path: str) -> None:
        self._ep = endpoint
        self._field_path = field_path
        self._transport: asyncio.DatagramTransport | None = None
        self._peer: tuple[str, int] | None = None
        self.sender: tuple[str, int] | None = None
        self.stranger_datagrams = 0
        self.last_stranger: tuple[str, int] | None = None
        self._on_bytes: BytesCallback | None = None
        self._on_error: ErrorCallback | None = None
        self._reader: socket.socket | None = None

    @property
    def connected(self) -> bool:
        """True once there is somewhere to send to."""
        return self._transport is not None and (self._ep.kind == "udpout" or self._peer is not None)

    @property
    def bindable(self) -> bool:
        """True for a listening link, which must be bound to its peer (``udpin``)."""
        return self._ep.kind == "udpin"

    @property
    def peer(self) -> tuple[str, int] | None:
        """Where replies go: the bound peer (``udpin``) or the remote address (``udpout``)."""
        if self._ep.kind == "udpout":
            return (self._ep.host, self._ep.port)
        return self._peer

    def bind_peer(self, addr: tuple[str, int] | None = None) -> None:
        """Answer ``addr`` (default: the sender of the datagram being delivered) only."""
        if self._ep.kind != "udpin":
            return
        addr = addr if addr is not None else self.sender
        if addr is not None:
            self._peer = (str(addr[0]), int(addr[1]))

    def unbind_peer(self) -> None:
        """Forget the bound peer: the next ``bind_peer`` may take another address."""
        if self._ep.kind == "udpin":
            self._peer = None

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The bound (host, port), e.g. to learn an ephemeral port."""
        if self._transport is None:
            return None
        addr = self._transport.get_extra_info("sockname")
        return (str(addr[0]), int(addr[1]))

    async def open(self, on_bytes: BytesCallback, on_error: ErrorCallback) -> None:
        self._on_bytes, self._on_error = on_bytes, on_error
        loop = asyncio.get_running_loop()
        try:
            if self._ep.kind == "udpin":
                transport, _ = await loop.create_datagram_endpoint(
                    lambda: _UdpProtocol(self), local_addr=(self._ep.host, self._ep.port),
                    family=socket.AF_INET,
                )
            else:
                transport, _ = await loop.create_datagram_endpoint(
                    lambda: _UdpProtocol(self), remote_addr=(self._ep.host, self._ep.port),
                    family=socket.AF_INET,
                )
        except OSError as e:
            raise DriverConfigError(self._field_path, f"cannot open UDP {self._ep.kind} "
                                    f"{self._ep.host}:{self._ep.port}: {e}") from e
        self._transport = transport
        # a second handle on the same kernel socket for poll() (asyncio's wrapper cannot read)
        sock = transport.get_extra_info("socket")
        self._reader = socket.socket(fileno=os.dup(sock.fileno()))
        self._reader.setblocking(False)

    def poll(self) -> int:
        """Deliver every datagram waiting on the socket now, instead of when the event loop
        next looks (a lockstep simulation decides when bytes arrive). Returns how many."""
        reader = self._reader
        n = 0
        while reader is not None:
            try:
                data, addr = reader.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:
                self._error("transport", str(e))
                break
            self._received(data, addr)
            n += 1
        return n

    def _received(self, data: bytes, addr: tuple[Any, int]) -> None:
        sender = (str(addr[0]), int(addr[1]))
        if self._peer is not None and sender != self._peer:
            self.stranger_datagrams += 1  # never parsed: it cannot reach the state or the peer
            self.last_stranger = sender
            return
        self.sender = sender
        try:
            if self._on_bytes is not None:
                self._on_bytes(data)
        finally:
            self.sender = None

    def _error(self, kind: str, message: str) -> None:
        if self._on_error is not None:
            self._on_error(kind, message)

    def send(self, data: bytes) -> bool:
        t = self._transport
        if t is None or t.is_closing():
            return False
        try:
            if self._ep.kind == "udpout":
                t.sendto(data)
            elif self._peer is not None:
                t.sendto(data, self._peer)
            else:
                return False
        except OSError as e:
            self._error("send", str(e))
            return False
        return True

    async def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None


class TcpClientTransport:
    """TCP client that reconnects every ``reconnect_s`` while open."""

    datagram = False

    def __init__(self, endpoint: Endpoint, field_path: str, reconnect_s: float = 1.0) -> None:
        self._ep = endpoint
        self._field_path = field_path
        self._reconnect_s = reconnect_s
        self._writer: asyncio.StreamWriter | None = None
        self._task: asyncio.Task[None] | None = None

    @property
    def connected(self) -> bool:
        return self._writer is not None and not self._writer.is_closing()

    async def open(self, on_bytes: BytesCallback, on_error: ErrorCallback) -> None:
        try:
            socket.getaddrinfo(self._ep.host, self._ep.port)
        except OSError as e:
            raise DriverConfigError(self._field_path, f"cannot resolve {self._ep.host!r}: {e}") from e
        self._task = asyncio.create_task(self._run(on_bytes, on_error), name="mavlink-tcp")

    async def _run(self, on_bytes: BytesCallback, on_error: ErrorCallback) -> None:
        while True:
            try:
                reader, writer = await asyncio.open_connection(self._ep.host, self._ep.port)
            except OSError as e:
                on_error("transport", f"tcp connect: {e}")
                await asyncio.sleep(self._reconnect_s)
                continue
            self._writer = writer
            try:
                while True:
                    data = await reader.read(4096)
                    if not data:
                        break
                    on_bytes(data)
            except OSError as e:
                on_error("transport", f"tcp read: {e}")
            finally:
                self._writer = None
                writer.close()
            await asyncio.sleep(self._reconnect_s)

    def send(self, data: bytes) -> bool:
        w = self._writer
        if w is None or w.is_closing():
            return False
        w.write(data)
        return True

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        if self._writer is not None:
            self._writer.close()
            self._writer = None


class SerialTransport:
    """Raw 8N1 serial port through termios and the event loop's reader (no pyserial)."""

    datagram = False

    def __init__(self, endpoint: Endpoint, field_path: str) -> None:
        self._ep = endpoint
        self._field_path = field_path
        self._fd: int | None = None
        self._on_error: ErrorCallback | None = None

    @property
    def connected(self) -> bool:
        return self._fd is not None

    async def open(self, on_bytes: BytesCallback, on_error: ErrorCallback) -> None:
        self._on_error = on_error
        try:
            fd = os.open(self._ep.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as e:
            raise DriverConfigError(self._field_path, f"cannot open serial device "
                                    f"{self._ep.device!r}: {e}") from e
        try:
            attrs = termios.tcgetattr(fd)
            speed = _BAUDS[self._ep.baud]
            attrs[0] = 0  # iflag: no translation, no flow control
            attrs[1] = 0  # oflag: raw output
            attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL  # cflag: 8N1
            attrs[3] = 0  # lflag: no echo, non-canonical
            attrs[4] = speed
            attrs[5] = speed
            attrs[6][termios.VMIN] = 0
            attrs[6][termios.VTIME] = 0
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except (termios.error, OSError) as e:
            os.close(fd)
            raise DriverConfigError(self._field_path, f"cannot configure {self._ep.device!r} "
                                    f"at {self._ep.baud} baud: {e}") from e
        self._fd = fd

        def readable() -> None:
            try:
                data = os.read(fd, 4096)
            except BlockingIOError:
                return
            except OSError as e:
                on_error("transport", f"serial read: {e}")
                return
            if data:
                on_bytes(data)

        asyncio.get_running_loop().add_reader(fd, readable)

    def send(self, data: bytes) -> bool:
        if self._fd is None:
            return False
        try:
            n = os.write(self._fd, data)
        except OSError as e:
            if self._on_error is not None:
                self._on_error("send", f"serial write: {e}")
            return False
        return n == len(data)

    async def close(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self._fd)
            os.close(self._fd)
            self._fd = None


def make_transport(
    endpoint: Endpoint, field_path: str
) -> UdpTransport | TcpClientTransport | SerialTransport:
    """The transport for a parsed endpoint."""
    if endpoint.kind in ("udpin", "udpout"):
        return UdpTransport(endpoint, field_path)
    if endpoint.kind == "tcp":
        return TcpClientTransport(endpoint, field_path)
    return SerialTransport(endpoint, field_path)
