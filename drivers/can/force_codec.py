"""Pure, DBC-driven codec of a CAN force/torque sensor (default: Robotous RFT series).

The frame layout and scaling live in a DBC file (``config/can/robotous_rft.dbc``) decoded
with cantools, so another sensor is a new DBC plus a :class:`ForceDbcSpec` in the profile,
not new code. Bytes in, dataclasses out; no bus, no clock.

Conventions the codec relies on (documented in ``config/can/README.md``):

* One reading is spread over the ``data_messages`` of the spec, which must arrive in that
  order (RFT: ``RFT_FT_DATA1`` at 0x001 then ``RFT_FT_DATA2`` at 0x002).
* A wrench component (``Fx``, ``Fy``, ``Fz`` in N, ``Tx``, ``Ty``, ``Tz`` in N·m) is the sum
  of the physical values of every signal named ``<component>`` or ``<component>_<part>``.
  That is how the RFT's Tx, whose two bytes straddle the two frames, is described: a signed
  high byte ``Tx_hi`` (factor 256/2000) plus an unsigned low byte ``Tx_lo`` (1/2000).
* Requests (start / stop / bias) are the spec's ``command_message`` with its
  ``command_signal`` set to the command code.

RFT facts used (Robotous RFT series manual rev 1.8, and Robotous' sample code): CAN 2.0A
1 Mbit/s, receiver (command) ID 0x64, transmitter IDs 0x01 and 0x02, the 16-byte response
data field split over the two frames, byte 0 = response ID 0x0B for F/T data, then Fx, Fy,
Fz, Tx, Ty, Tz as big-endian int16 counts (force = counts / 50 N, torque = counts / 2000 N·m),
byte 13 overload status; commands 0x0B start F/T output, 0x0C stop, 0x11 set bias.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cantools
import cantools.database

from companion.drivers.base import DriverConfigError
from companion.drivers.can.codec_errors import CanCodecError

__all__ = [
    "DEFAULT_RFT_DBC",
    "WRENCH_COMPONENTS",
    "ForceDbcSpec",
    "ForceFrameAssembler",
    "ForceFrameCodec",
    "Wrench",
]

#: Wrench components in order: forces (N) then torques (N·m), sensor frame.
WRENCH_COMPONENTS = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")

#: The shipped RFT DBC, relative to the repository root.
DEFAULT_RFT_DBC = Path("config/can/robotous_rft.dbc")


@dataclass(frozen=True, slots=True)
class ForceDbcSpec:
    """Which DBC messages/signals play which role, and the command codes (RFT defaults)."""

    command_message: str = "RFT_COMMAND"
    data_messages: tuple[str, ...] = ("RFT_FT_DATA1", "RFT_FT_DATA2")
    command_signal: str = "CommandId"
    start_command: int = 0x0B
    stop_command: int = 0x0C
    bias_command: int = 0x11
    bias_param_signal: str | None = "Param1"
    response_id_signal: str | None = "ResponseId"
    response_id_value: int = 0x0B
    status_signal: str | None = "OverloadStatus"


@dataclass(frozen=True, slots=True)
class Wrench:
    """One untared reading in the sensor frame: force N, torque N·m, device status bits."""

    force_n: tuple[float, float, float]
    torque_nm: tuple[float, float, float]
    status: int = 0


@dataclass(frozen=True, slots=True)
class _Part:
    name: str
    scale: float
    offset: float
    raw_min: int
    raw_max: int


class ForceFrameCodec:
    """Loaded and validated DBC + spec: decode frame pairs, build request frames.

    Raises :class:`DriverConfigError` (``<field_prefix>.dbc_path`` for the file,
    ``<field_prefix>.dbc_spec.<field>`` for a message or signal the DBC lacks).
    """

    def __init__(
        self, dbc_path: str | Path, field_prefix: str, spec: ForceDbcSpec | None = None
    ) -> None:
        self.spec = spec or ForceDbcSpec()
        self.field_prefix = field_prefix
        path = Path(dbc_path)
        if not path.is_file():
            raise DriverConfigError(f"{field_prefix}.dbc_path", f"no such DBC file: {path}")
        try:
            db = cantools.database.load_file(str(path), strict=True)
        except Exception as exc:  # cantools raises several parse error types
            raise DriverConfigError(
                f"{field_prefix}.dbc_path", f"cannot parse DBC {path}: {exc}"
            ) from exc
        if not isinstance(db, cantools.database.can.Database):
            raise DriverConfigError(f"{field_prefix}.dbc_path", f"{path} is not a CAN database")
        self.db = db
        self._command = self._message(self.spec.command_message, "command_message")
        self._require_signal(self._command, self.spec.command_signal, "command_signal")
        if self.spec.bias_param_signal is not None:
            self._require_signal(self._command, self.spec.bias_param_signal, "bias_param_signal")
        if not self.spec.data_messages:
            raise DriverConfigError(f"{field_prefix}.dbc_spec.data_messages", "must not be empty")
        self.data_messages = [
            self._message(name, "data_messages") for name in self.spec.data_messages
        ]
        ids = [m.frame_id for m in self.data_messages]
        if len(set(ids)) != len(ids):
            raise DriverConfigError(
                f"{field_prefix}.dbc_spec.data_messages", "data messages must have distinct IDs"
            )
        #: frame ID -> position of that frame within one reading
        self.data_index: dict[int, int] = {fid: i for i, fid in enumerate(ids)}
        self.command_frame_id: int = self._command.frame_id
        if self.spec.response_id_signal is not None:
            self._require_signal(
                self.data_messages[0], self.spec.response_id_signal, "response_id_signal"
            )
        self._status_msg: int | None = None
        if self.spec.status_signal is not None:
            for i, m in enumerate(self.data_messages):
                if any(s.name == self.spec.status_signal for s in m.signals):
                    self._status_msg = i
            if self._status_msg is None:
                raise DriverConfigError(
                    f"{field_prefix}.dbc_spec.status_signal",
                    f"signal {self.spec.status_signal!r} not in any data message",
                )
        # component -> list of (message index, part) in decreasing scale
        self._parts: dict[str, list[tuple[int, _Part]]] = {c: [] for c in WRENCH_COMPONENTS}
        for i, m in enumerate(self.data_messages):
            for s in m.signals:
                comp = s.name.split("_", 1)[0]
                if comp in self._parts:
                    raw_min = -(1 << (s.length - 1)) if s.is_signed else 0
                    raw_max = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
                    part = _Part(s.name, float(s.scale), float(s.offset), raw_min, raw_max)
                    self._parts[comp].append((i, part))
        for comp, parts in self._parts.items():
            if not parts:
                raise DriverConfigError(
                    f"{field_prefix}.dbc_path",
                    f"{path}: no signal for wrench component {comp!r} in "
                    f"{', '.join(self.spec.data_messages)}",
                )
            parts.sort(key=lambda ip: -abs(ip[1].scale))
        self._decoders = [m.decode for m in self.data_messages]
        self._lengths = [m.length for m in self.data_messages]

    def count_n(self, component: int) -> float:
        """One count of wrench component ``component`` (0..5: Fx..Tz) in N or N·m: the
        finest scale among its signals (RFT: 0.02 N, 0.0005 N·m)."""
        return abs(self._parts[WRENCH_COMPONENTS[component]][-1][1].scale)

    def _message(self, name: str, spec_field: str) -> Any:
        try:
            return self.db.get_message_by_name(name)
        except KeyError:
            raise DriverConfigError(
                f"{self.field_prefix}.dbc_spec.{spec_field}",
                f"message {name!r} not in DBC (has: "
                f"{', '.join(m.name for m in self.db.messages)})",
            ) from None

    def _require_signal(self, message: Any, name: str, spec_field: str) -> None:
        if not any(s.name == name for s in message.signals):
            raise DriverConfigError(
                f"{self.field_prefix}.dbc_spec.{spec_field}",
                f"signal {name!r} not in message {message.name!r}",
            )

    # -- requests --------------------------------------------------------------------

    def _command_frame(self, code: int, param: int = 0) -> tuple[int, bytes]:
        values = {s.name: 0 for s in self._command.signals}
        values[self.spec.command_signal] = code
        if self.spec.bias_param_signal is not None:
            values[self.spec.bias_param_signal] = param
        data = self._command.encode(values, scaling=False, strict=False)
        return self.command_frame_id, bytes(data)

    def start_request(self) -> tuple[int, bytes]:
        """(frame ID, data) of "start F/T data output"."""
        return self._command_frame(self.spec.start_command)

    def stop_request(self) -> tuple[int, bytes]:
        """(frame ID, data) of "stop F/T data output"."""
        return self._command_frame(self.spec.stop_command)

    def bias_request(self, set_bias: bool = True) -> tuple[int, bytes]:
        """(frame ID, data) of the sensor's own bias command (set or clear)."""
        return self._command_frame(self.spec.bias_command, 1 if set_bias else 0)

    def parse_command(self, data: bytes | bytearray) -> tuple[int, int]:
        """Decode a command frame (sensor side): (command code, bias parameter)."""
        if len(data) != self._command.length:
            raise CanCodecError(f"command frame must be {self._command.length} bytes")
        values = self._command.decode(bytes(data), scaling=False, decode_choices=False)
        param = 0
        if self.spec.bias_param_signal is not None:
            param = int(values[self.spec.bias_param_signal])
        return int(values[self.spec.command_signal]), param

    # -- readings --------------------------------------------------------------------

    def decode_frame(self, index: int, data: bytes | bytearray) -> dict[str, float]:
        """Decode data frame number ``index`` of a reading into physical signal values."""
        if len(data) != self._lengths[index]:
            raise CanCodecError(
                f"{self.spec.data_messages[index]}: expected {self._lengths[index]} bytes, "
                f"got {len(data)}"
            )
        values: dict[str, float] = self._decoders[index](bytes(data), decode_choices=False)
        if index == 0 and self.spec.response_id_signal is not None:
            rid = int(values[self.spec.response_id_signal])
            if rid != self.spec.response_id_value:
                raise CanCodecError(
                    f"response ID 0x{rid:02X} is not F/T data (0x{self.spec.response_id_value:02X})",
                    kind="unexpected_response",
                )
        return values

    def wrench_from(self, frames: Sequence[dict[str, float]]) -> Wrench:
        """Assemble a wrench from the decoded values of every data frame of one reading."""
        comps: list[float] = []
        for comp in WRENCH_COMPONENTS:
            total = 0.0
            for i, part in self._parts[comp]:
                total += frames[i][part.name]
            comps.append(total)
        status = 0
        if self._status_msg is not None and self.spec.status_signal is not None:
            status = int(frames[self._status_msg][self.spec.status_signal])
        return Wrench((comps[0], comps[1], comps[2]), (comps[3], comps[4], comps[5]), status)

    def encode_reading(self, wrench: Wrench) -> list[tuple[int, bytes]]:
        """Frames (ID, data) of one reading, in order (sensor side; used by the emulator).

        Values are quantised to the DBC's counts and saturate at the int range.
        """
        raw: list[dict[str, int]] = [
            {s.name: 0 for s in m.signals} for m in self.data_messages
        ]
        if self.spec.response_id_signal is not None:
            raw[0][self.spec.response_id_signal] = self.spec.response_id_value
        if self._status_msg is not None and self.spec.status_signal is not None:
            raw[self._status_msg][self.spec.status_signal] = wrench.status & 0xFF
        values = (*wrench.force_n, *wrench.torque_nm)
        for comp, value in zip(WRENCH_COMPONENTS, values, strict=True):
            parts = self._parts[comp]
            lo = sum(p.raw_min * p.scale + p.offset for _, p in parts)
            hi = sum(p.raw_max * p.scale + p.offset for _, p in parts)
            value = min(max(value, lo), hi) if math.isfinite(value) else 0.0
            # quantise once to the finest part's counts, then split with integer maths
            # (all but the finest part take floor divisions, like hi/lo bytes of an int16)
            finest = parts[-1][1].scale
            counts = round((value - sum(p.offset for _, p in parts)) / finest)
            for k, (i, part) in enumerate(parts):
                ratio = max(1, round(part.scale / finest))
                c = counts // ratio if k < len(parts) - 1 else counts
                c = min(max(c, part.raw_min), part.raw_max)
                raw[i][part.name] = c
                counts -= c * ratio
        return [
            (m.frame_id, bytes(m.encode(raw[i], scaling=False, strict=False)))
            for i, m in enumerate(self.data_messages)
        ]


class ForceFrameAssembler:
    """Sequence/assembly state machine: feeds frames in, hands out complete readings.

    :meth:`feed` returns a :class:`Wrench` when the last frame of a reading arrived after
    all the earlier ones, None while a reading is incomplete or for a frame ID it does not
    know, and raises :class:`CanCodecError` (kind ``"decode"``, ``"sequence"`` or
    ``"unexpected_response"``) for a bad frame, after updating its state (a first frame
    that interrupts an incomplete reading starts the next reading and raises ``sequence``
    for the lost one).
    """

    __slots__ = ("_codec", "_expect", "_frames", "_n")

    def __init__(self, codec: ForceFrameCodec) -> None:
        self._codec = codec
        self._n = len(codec.data_messages)
        self._frames: list[dict[str, float]] = [{} for _ in range(self._n)]
        self._expect = 0

    def reset(self) -> None:
        self._expect = 0

    def feed(self, frame_id: int, data: bytes | bytearray) -> Wrench | None:
        index = self._codec.data_index.get(frame_id)
        if index is None:
            return None
        if index != self._expect:
            lost = self._expect
            if index == 0:
                # a new reading interrupts an incomplete one: keep the new start
                self._expect = 0
                self._take(0, data)
                raise CanCodecError(
                    f"reading incomplete: frame {lost} missing before a new reading",
                    kind="sequence",
                )
            self._expect = 0
            raise CanCodecError(
                f"frame {index} of a reading arrived while frame {lost} was expected",
                kind="sequence",
            )
        self._take(index, data)
        if self._expect == self._n:
            self._expect = 0
            return self._codec.wrench_from(self._frames)
        return None

    def _take(self, index: int, data: bytes | bytearray) -> None:
        try:
            self._frames[index] = self._codec.decode_frame(index, data)
        except CanCodecError:
            self._expect = 0
            raise
        self._expect = index + 1
