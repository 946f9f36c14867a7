"""``ForceSensor`` over CAN: a streaming F/T sensor described by a DBC (default Robotous RFT).

``open()`` subscribes to the shared :class:`~companion.drivers.can.bus.CanLink` and sends
the DBC's "start output" request; every complete frame pair becomes one reading. ``tare``
averages N readings and subtracts them from then on (software bias; the sensor's own bias
command is available as :meth:`CanForceSensor.request_device_bias`).

Axes: the sample's x must be the contact normal (``drivers.base``). ``axes`` maps output
axes to sensor axes, e.g. ``("+z", "+y", "-x")`` for an RFT whose z axis is the tool axis.
It must be a proper rotation (det +1) so that forces and torques map the same way.

Counted ``ErrorCounter`` kinds (never raised from the receive path): ``decode`` (wrong
DLC), ``sequence`` (second frame without first, first frame interrupting an incomplete
reading), ``unexpected_response`` (a response ID that is no F/T data), ``overload``
(status bits set; counted on change), ``bus_error``, ``send``, ``implausible`` (below).

Plausibility before belief: the RFT's frames carry no counter and no checksum beyond the
CAN CRC, so any participant on the bus can send a frame on 0x001/0x002 and the assembler
cannot tell it from the sensor's. A complete reading is not used (counted
``implausible``, the sample keeps the last believed reading, its ``seq`` and stamp do not
move) when

* it arrives sooner than half a period after the last believed one (``rate_hz``, the
  sensor's configured output rate): the sensor cannot send that fast, someone else does.
  Measured with the frames' receive timestamps (socketcan: the kernel's, so a stall of the
  event loop that delivers queued frames together is no "too fast"); on a ``virtual`` bus,
  whose stamps are the sender's wall clock, with the driver's clock (the simulated
  world's in lockstep);
* a force component changed by more than ``max_force_rate_n_s * (dt + timing_allowance_s)``
  plus two counts since the last believed reading, or a torque component by more than
  ``max_torque_rate_nm_s * (...)``: faster than the sensor's output can change.

The rules are :class:`~companion.drivers.can.plausibility.ForceReadingGate`'s (shared with
the in-process simulated sensor). ``health().implausible`` counts those with the frames
that are no proper reading (``sequence``: a torn or out-of-order frame pair,
``unexpected_response``, ``decode``), which is what a stranger on the sensor's IDs
produces; the safety supervisor turns a run of them into ``force_implausible``.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import can

from companion.drivers.base import (
    AsyncDevice,
    CommandTimeoutError,
    DeviceHealth,
    DriverConfigError,
    ErrorCounter,
    ForceSample,
)
from companion.drivers.can.bus import CanBusConfig, CanLink
from companion.drivers.can.codec_errors import CanCodecError
from companion.drivers.can.force_codec import (
    ForceDbcSpec,
    ForceFrameAssembler,
    ForceFrameCodec,
    Wrench,
)
from companion.drivers.can.plausibility import MAX_FORCE_RATE_N_S, MAX_TORQUE_RATE_NM_S, ForceReadingGate

__all__ = ["CanForceSensor", "parse_axes"]

log = logging.getLogger(__name__)

_AXIS = {"x": 0, "y": 1, "z": 2}


def parse_axes(axes: Sequence[str], field_path: str) -> tuple[tuple[int, float], ...]:
    """Parse ``("+z", "+y", "-x")`` into (sensor index, sign) per output axis.

    Raises DriverConfigError unless it is a signed permutation with determinant +1.
    """
    if len(axes) != 3:
        raise DriverConfigError(field_path, f"need 3 axes, got {len(axes)}")
    out: list[tuple[int, float]] = []
    for a in axes:
        s = a.strip().lower() if isinstance(a, str) else ""
        sign = -1.0 if s.startswith("-") else 1.0
        name = s.lstrip("+-")
        if name not in _AXIS:
            raise DriverConfigError(field_path, f"axis {a!r} is not one of ±x, ±y, ±z")
        out.append((_AXIS[name], sign))
    if sorted(i for i, _ in out) != [0, 1, 2]:
        raise DriverConfigError(field_path, f"{tuple(axes)!r} is not a permutation of x, y, z")
    m = [[0.0] * 3 for _ in range(3)]
    for row, (col, sign) in enumerate(out):
        m[row][col] = sign
    det = (
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    )
    if det < 0:
        raise DriverConfigError(field_path, f"{tuple(axes)!r} is a mirror, not a rotation")
    return tuple(out)


class CanForceSensor(AsyncDevice):
    """Force/torque sensor on CAN, implementing ``ForceSensor``.

    Parameters (units in brackets):

    * ``bus``: :class:`CanBusConfig` (own link) or a shared :class:`CanLink`.
    * ``dbc_path``: the sensor's DBC (``config/can/robotous_rft.dbc``).
    * ``field_prefix``: profile path (e.g. ``"arm.force"``) used in DriverConfigError.
    * ``spec``: roles of the DBC's messages/signals (RFT defaults).
    * ``axes``: output x, y, z as signed sensor axes (see module doc).
    * ``stale_timeout_s`` [s]: ``health().connected`` is False once the newest reading is
      older than this (RFT default output rate 200 Hz: 5 ms per reading).
    * ``start_on_open``: send the start-output request on ``open()`` (stop on ``close()``).
    * ``rate_hz`` [Hz]: the sensor's configured output rate (RFT default 200 Hz); readings
      arriving faster than twice that are not believed. None: no rate check.
    * ``max_force_rate_n_s`` [N/s], ``max_torque_rate_nm_s`` [N·m/s]: the fastest the
      sensor's output can change. 2000 N/s is four times a tool meeting the paper's wall
      (Table 1 k_t = 10^4 N/m) at 0.05 m/s: with ``timing_allowance_s`` [s] (receive
      jitter, 2 ms) a 1 kHz reading may change by 6 N, a 200 Hz one by 14 N.
    * ``clock``: monotonic clock [s].
    """

    def __init__(
        self,
        bus: CanBusConfig | CanLink,
        dbc_path: str | Path,
        field_prefix: str,
        *,
        spec: ForceDbcSpec | None = None,
        axes: Sequence[str] = ("+x", "+y", "+z"),
        stale_timeout_s: float = 0.05,
        start_on_open: bool = True,
        rate_hz: float | None = None,
        max_force_rate_n_s: float = MAX_FORCE_RATE_N_S,
        max_torque_rate_nm_s: float = MAX_TORQUE_RATE_NM_S,
        timing_allowance_s: float = 0.002,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.field_prefix = field_prefix
        if isinstance(bus, CanLink):
            self._link = bus
        elif isinstance(bus, CanBusConfig):
            self._link = CanLink(bus, field_prefix)
        else:
            raise DriverConfigError(f"{field_prefix}.bus", "must be a CanBusConfig or CanLink")
        self.codec = ForceFrameCodec(dbc_path, field_prefix, spec)
        self._link.claim(
            (*self.codec.data_index, self.codec.command_frame_id),
            field_prefix,
            f"{field_prefix}.dbc_path",
        )
        self._assembler = ForceFrameAssembler(self.codec)
        self._axes = parse_axes(axes, f"{field_prefix}.axes")
        if not (math.isfinite(stale_timeout_s) and stale_timeout_s > 0):
            raise DriverConfigError(f"{field_prefix}.stale_timeout_s", "must be > 0")
        self._stale_timeout_s = stale_timeout_s
        for name, value in (
            ("max_force_rate_n_s", max_force_rate_n_s),
            ("max_torque_rate_nm_s", max_torque_rate_nm_s),
            ("timing_allowance_s", timing_allowance_s),
            *((("rate_hz", rate_hz),) if rate_hz is not None else ()),
        ):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise DriverConfigError(f"{field_prefix}.{name}", f"must be > 0, got {value!r}")
        # the rate and rate-of-change bounds (plausibility.py), with two counts of each
        # component (RFT: 0.02 N, 0.0005 N m per count)
        self._gate = ForceReadingGate(
            rate_hz, (max_force_rate_n_s,) * 3 + (max_torque_rate_nm_s,) * 3,
            tuple(2.0 * self.codec.count_n(k) for k in range(6)), timing_allowance_s)
        self._rx_timestamps = self._link.config.interface != "virtual"
        self._start_on_open = start_on_open
        self._clock = clock
        self._errors = ErrorCounter()
        self._raw: tuple[float, ...] | None = None  # output frame, untared, 6 values
        self._status = 0
        self._stamp = -math.inf
        self._count = 0
        self._bias: tuple[float, ...] = (0.0,) * 6
        self._sample: ForceSample | None = None
        self._collectors: list[list[tuple[float, ...]]] = []
        self._frame_ids = frozenset(self.codec.data_index)

    # -- lifecycle -------------------------------------------------------------------

    async def _open(self) -> None:
        await self._link.open()
        self._link.subscribe(self._on_frame)
        self._assembler.reset()
        if self._start_on_open:
            self._send(*self.codec.start_request())

    async def _close(self) -> None:
        if self._start_on_open:
            self._send(*self.codec.stop_request())
        self._link.unsubscribe(self._on_frame)
        await self._link.close()

    def _send(self, frame_id: int, data: bytes) -> bool:
        ok = self._link.send_nowait(frame_id, data)
        if not ok:
            self._errors.count("send", f"request 0x{frame_id:03X} failed")
        return ok

    def start_output(self) -> bool:
        """Send the start-output request (done by ``open()``); False if it failed."""
        self._require_open()
        return self._send(*self.codec.start_request())

    def stop_output(self) -> bool:
        """Send the stop-output request; False if it failed."""
        self._require_open()
        return self._send(*self.codec.stop_request())

    def request_device_bias(self, set_bias: bool = True) -> bool:
        """Ask the sensor itself to bias (or clear its bias); software tare is separate."""
        self._require_open()
        self._gate.forget_rate_reference()  # the output steps by the bias: no rate bound across it
        return self._send(*self.codec.bias_request(set_bias))

    # -- receive path ----------------------------------------------------------------

    def _on_frame(self, msg: can.Message) -> None:
        """Receive path (loop thread): assemble readings, count anything wrong, never raise."""
        if msg.is_error_frame:
            self._errors.count("bus_error", "CAN error frame")
            return
        if msg.arbitration_id not in self._frame_ids or msg.is_extended_id or msg.is_remote_frame:
            return
        try:
            wrench = self._assembler.feed(msg.arbitration_id, msg.data)
        except CanCodecError as exc:
            self._errors.count(exc.kind, str(exc))
            log.debug("%s: %s", self.field_prefix, exc)
            return
        if wrench is not None:
            self._accept(wrench, msg.timestamp)

    def _accept(self, wrench: Wrench, rx_s: float = math.nan) -> None:
        sensor = (*wrench.force_n, *wrench.torque_nm)
        (i0, s0), (i1, s1), (i2, s2) = self._axes
        raw = (
            s0 * sensor[i0],
            s1 * sensor[i1],
            s2 * sensor[i2],
            s0 * sensor[3 + i0],
            s1 * sensor[3 + i1],
            s2 * sensor[3 + i2],
        )
        now = self._clock()
        rx = rx_s if self._rx_timestamps and rx_s == rx_s and rx_s > 0 else now
        why = self._gate.reason(raw, now, rx)
        if why:
            self._errors.count("implausible", why)
            log.debug("%s: reading not believed: %s", self.field_prefix, why)
            return
        self._gate.believe(raw, now, rx)
        if wrench.status != self._status and wrench.status:
            self._errors.count("overload", f"status 0x{wrench.status:02X}")
            log.warning("%s: sensor overload status 0x%02X", self.field_prefix, wrench.status)
        self._status = wrench.status
        self._raw = raw
        self._stamp = now
        self._count += 1
        self._sample = None
        for collector in self._collectors:
            collector.append(raw)

    # -- protocol --------------------------------------------------------------------

    async def tare(self, samples: int = 50, timeout_s: float | None = None) -> None:
        """Average ``samples`` new readings and subtract them from then on.

        ``timeout_s`` defaults to 0.5 s + 20 ms per sample (>= 50 Hz output); raises
        CommandTimeoutError if the readings do not arrive in time (bias unchanged).
        """
        self._require_open()
        if samples < 1:
            raise ValueError("samples must be >= 1")
        timeout = 0.5 + 0.02 * samples if timeout_s is None else timeout_s
        collector: list[tuple[float, ...]] = []
        self._collectors.append(collector)
        deadline = self._clock() + timeout
        try:
            while len(collector) < samples:
                if self._clock() >= deadline:
                    self._errors.count("timeout", "tare")
                    raise CommandTimeoutError(
                        f"{self.field_prefix}: tare got {len(collector)}/{samples} readings "
                        f"in {timeout:.2f} s"
                    )
                await asyncio.sleep(0.001)
                self._link.poll()  # a polled link delivers the readings here
        finally:
            self._collectors.remove(collector)
        n = float(samples)
        self._bias = tuple(sum(r[k] for r in collector[:samples]) / n for k in range(6))
        self._sample = None

    @property
    def bias(self) -> tuple[float, ...]:
        """Current software bias (Fx, Fy, Fz N, Tx, Ty, Tz N·m; output frame)."""
        return self._bias

    def latest(self) -> ForceSample | None:
        """Newest tared reading (None before the first). Never blocks."""
        self._link.poll()  # polled links deliver the frames now
        raw = self._raw
        if raw is None:
            return None
        if self._sample is None:
            b = self._bias
            self._sample = ForceSample(
                stamp_s=self._stamp,
                seq=self._count - 1,
                force_n=(raw[0] - b[0], raw[1] - b[1], raw[2] - b[2]),
                torque_nm=(raw[3] - b[3], raw[4] - b[4], raw[5] - b[5]),
                status=self._status,
            )
        return self._sample

    def health(self) -> DeviceHealth:
        """Connected = open and the newest reading is younger than ``stale_timeout_s``."""
        age = self._clock() - self._stamp
        detail = self._errors.last_error
        if self._status:
            detail = f"overload status 0x{self._status:02X}; {detail}"
        e = self._errors
        return DeviceHealth(
            connected=self._is_open and self._link.is_open and age <= self._stale_timeout_s,
            last_sample_age_s=age,
            samples=self._count,
            error_counts=e.snapshot(),
            detail=detail,
            implausible=self.implausible_total(),
        )

    def implausible_total(self) -> int:
        """Readings not believed so far: implausible, torn or unexpected frames."""
        e = self._errors
        return e["implausible"] + e["sequence"] + e["unexpected_response"] + e["decode"]
