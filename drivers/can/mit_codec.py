"""Pure codec of the MIT "mini-cheetah" servo protocol as spoken by CubeMars AK-series.

Bytes in, dataclasses out; no bus, no clock. Used by :mod:`companion.drivers.can.servos`
(host side) and by the device emulator in ``companion.sim.can_devices`` (servo side).

Command frame (host -> servo, arbitration ID = the servo's CAN ID, 8 bytes, big-endian bit
packing)::

    byte 0-1  p   [15:0]           position setpoint, 16 bit, rad
    byte 2    v   [11:4]           velocity setpoint, 12 bit, rad/s
    byte 3    v   [3:0] | kp[11:8]
    byte 4    kp  [7:0]            stiffness, 12 bit, N·m/rad
    byte 5    kd  [11:4]           damping, 12 bit, N·m·s/rad
    byte 6    kd  [3:0] | t [11:8]
    byte 7    t   [7:0]            feed-forward torque, 12 bit, N·m

Reply frame (servo -> host, CubeMars MIT mode, 6, 7 or 8 bytes)::

    byte 0    motor (driver) CAN ID    (8 bit: servo CAN IDs above 0xFF cannot be told apart)
    byte 1-2  p   [15:0]           position, 16 bit, rad
    byte 3    v   [11:4]           velocity, 12 bit, rad/s
    byte 4    v   [3:0] | t[11:8]
    byte 5    t   [7:0]            torque (current scaled to N·m with the T range), 12 bit
    byte 6    temperature          raw = °C + offset (per model, ``MIT_TEMPERATURE_OFFSET_C``)
    byte 7    error code           0 = no fault, see ``ERROR_CODE_NAMES``

Reply lengths (``REPLY_LENGTHS``): the 8-byte reply is CubeMars' MIT mode (AK driver
manual). The original mini-cheetah motor-controller firmware and the AK servos that run
it answer with the first 6 bytes only (no temperature, no error code): public host code
reads both, e.g. TMotorCANControl's ``parse_MIT_message`` (neurobionics, accepts 6 or 8
bytes) and AKROS_bridge (``RX_DATA_LENGTH 6`` for an AK80-6). A 7-byte reply (temperature,
no error code) is taken the same way for firmware that drops the last byte; no public
source for it was found, it is accepted because its first 7 bytes mean what they mean in
the 8-byte reply. A missing temperature decodes as NaN, a missing error code as 0.

Position wrap-around: the 16-bit position covers ``±p_max_rad`` (±12.5 rad, about two
turns). Firmware that keeps counting past the end wraps the field to the other end (the
host sees a jump of one span, 25 rad); :class:`MitPositionUnwrapper` turns the readings
back into a continuous multi-turn position.

Scaling (both directions) maps ``[x_min, x_max]`` linearly onto ``0 .. 2^bits - 1``:
``u = int((x - x_min) * (2^bits - 1) / (x_max - x_min))`` with truncation towards zero as
in the MIT reference firmware/host code (C cast), and ``x = u * span / (2^bits - 1) + x_min``.
Because ``2^bits - 1`` is odd, 0 is not exactly representable in a symmetric range: a zero
torque command decodes to ``-span / (2 * 4095)`` (-4.4 mN·m for ±18 N·m).

Temperature byte: the CubeMars driver manual gives the MIT-mode temperature as an 8-bit
field covering -40..215 °C, read as ``raw - 40`` (``TEMPERATURE_OFFSET_C``). Not every
firmware does: TMotorCANControl reads the byte of an AK80-9 as °C with no offset, and a
user of an AK60-6 V1.1 found ``raw - 40`` unrealistically low at room temperature
(TMotorCANControl pull request 4). So the offset is a per-model setting
(``MIT_TEMPERATURE_OFFSET_C``, overridable per servo in the profile): check a cold servo's
reading against the room temperature.

Special frames (host -> servo, arbitration ID = servo ID): ``FF FF FF FF FF FF FF FC``
enter motor mode, ``... FD`` exit motor mode, ``... FE`` set the current position as zero.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from companion.drivers.base import DriverConfigError
from companion.drivers.can.codec_errors import CanCodecError

__all__ = [
    "AK60_6",
    "AK70_10",
    "AK80_9",
    "ENTER_MOTOR_MODE",
    "ERROR_CODE_NAMES",
    "EXIT_MOTOR_MODE",
    "MAX_MOTOR_ID",
    "MIT_PRESETS",
    "MIT_TEMPERATURE_OFFSET_C",
    "REPLY_LENGTHS",
    "TEMPERATURE_OFFSET_C",
    "ZERO_POSITION",
    "MitCommand",
    "MitJointConfig",
    "MitLimits",
    "MitPositionUnwrapper",
    "MitReply",
    "SpecialFrame",
    "decode_command",
    "decode_reply",
    "encode_command",
    "encode_command_clamped",
    "encode_reply",
    "float_to_uint",
    "special_frame",
    "uint_to_float",
]

#: Reply byte 6 holds ``temperature_c + TEMPERATURE_OFFSET_C`` (CubeMars MIT mode).
TEMPERATURE_OFFSET_C = 40

#: Reply lengths accepted (bytes): 6 (mini-cheetah firmware), 7, 8 (CubeMars MIT mode).
REPLY_LENGTHS = (6, 7, 8)

#: The reply names its servo in one byte: CAN IDs above this cannot answer distinguishably.
MAX_MOTOR_ID = 0xFF

#: CubeMars MIT-mode error codes (reply byte 7).
ERROR_CODE_NAMES: dict[int, str] = {
    0: "no fault",
    1: "motor over-temperature",
    2: "over-current",
    3: "over-voltage",
    4: "under-voltage",
    5: "encoder fault",
    6: "MOSFET over-temperature",
    7: "motor stall (lock-up)",
}

_SPECIAL_PREFIX = b"\xff" * 7
ENTER_MOTOR_MODE = _SPECIAL_PREFIX + b"\xfc"
EXIT_MOTOR_MODE = _SPECIAL_PREFIX + b"\xfd"
ZERO_POSITION = _SPECIAL_PREFIX + b"\xfe"


class SpecialFrame(enum.Enum):
    """The three special command frames of the MIT protocol."""

    ENTER = ENTER_MOTOR_MODE
    EXIT = EXIT_MOTOR_MODE
    ZERO = ZERO_POSITION


def special_frame(data: bytes | bytearray) -> SpecialFrame | None:
    """Return which special frame ``data`` is, or None for an ordinary command."""
    if len(data) == 8 and data[:7] == _SPECIAL_PREFIX:
        last = data[7]
        if last == 0xFC:
            return SpecialFrame.ENTER
        if last == 0xFD:
            return SpecialFrame.EXIT
        if last == 0xFE:
            return SpecialFrame.ZERO
    return None


@dataclass(frozen=True, slots=True)
class MitLimits:
    """Encoding ranges of one servo model (symmetric ±max except kp, kd in 0..max).

    Units: position rad, velocity rad/s, torque N·m, kp N·m/rad, kd N·m·s/rad.
    """

    p_max_rad: float = 12.5
    v_max_rad_s: float = 50.0
    t_max_nm: float = 18.0
    kp_max: float = 500.0
    kd_max: float = 5.0

    def validate(self, field_path: str) -> None:
        """Raise DriverConfigError naming ``field_path`` unless every range is finite > 0."""
        for name in ("p_max_rad", "v_max_rad_s", "t_max_nm", "kp_max", "kd_max"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise DriverConfigError(f"{field_path}.{name}", f"must be finite > 0, got {value!r}")


#: CubeMars AK80-9: V ±50 rad/s, T ±18 N·m.
AK80_9 = MitLimits(p_max_rad=12.5, v_max_rad_s=50.0, t_max_nm=18.0)
#: CubeMars AK60-6: V ±50 rad/s, T ±15 N·m (interfaces.md). Public host code disagrees
#: (±45 rad/s in one ROS 2 driver; ±60 rad/s and ±12 N·m for newer firmware in another):
#: the MIT ranges depend on the servo's firmware version, so check them in CubeMars'
#: upper-computer tool and override per joint in the profile.
AK60_6 = MitLimits(p_max_rad=12.5, v_max_rad_s=50.0, t_max_nm=15.0)
#: CubeMars AK70-10: V ±50 rad/s, T ±25 N·m.
AK70_10 = MitLimits(p_max_rad=12.5, v_max_rad_s=50.0, t_max_nm=25.0)

#: Presets by model name, as a profile names them.
MIT_PRESETS: dict[str, MitLimits] = {"AK80-9": AK80_9, "AK60-6": AK60_6, "AK70-10": AK70_10}

#: Temperature offset [°C] of reply byte 6 per model (°C = raw - offset). 40 for each
#: shipped model, as in the CubeMars AK driver manual's MIT-mode table; firmware that
#: reports plain °C (see the module doc) needs 0 in the profile
#: (``devices.joints.servos[].temperature_offset_c``).
MIT_TEMPERATURE_OFFSET_C: dict[str, float] = {"AK80-9": 40.0, "AK60-6": 40.0, "AK70-10": 40.0}


def float_to_uint(x: float, x_min: float, x_max: float, bits: int) -> int:
    """Map ``x`` in ``[x_min, x_max]`` onto ``0 .. 2^bits - 1`` (clamped, truncated).

    NaN maps to the code nearest to 0.0 inside the range (callers should not send NaN;
    :func:`encode_command_clamped` reports it).
    """
    top = (1 << bits) - 1
    if x != x:  # NaN
        x = min(max(0.0, x_min), x_max)
    if x <= x_min:
        return 0
    if x >= x_max:
        return top
    return int((x - x_min) * top / (x_max - x_min))


def uint_to_float(u: float, x_min: float, x_max: float, bits: int) -> float:
    """Inverse of :func:`float_to_uint`: ``u * span / (2^bits - 1) + x_min``."""
    return u * (x_max - x_min) / ((1 << bits) - 1) + x_min


@dataclass(frozen=True, slots=True)
class MitCommand:
    """One decoded MIT command (servo side). Units: rad, rad/s, N·m/rad, N·m·s/rad, N·m."""

    position_rad: float
    velocity_rad_s: float
    kp: float
    kd: float
    torque_ff_nm: float


@dataclass(frozen=True, slots=True)
class MitReply:
    """One decoded CubeMars reply. Units: rad, rad/s, N·m, °C; ``error_code`` 0 = ok.

    ``temperature_c`` is NaN and ``error_code`` 0 when the reply (6 bytes) does not carry them.
    """

    motor_id: int
    position_rad: float
    velocity_rad_s: float
    torque_nm: float
    temperature_c: float
    error_code: int


def _clamp_field(name: str, x: float, lo: float, hi: float, clamped: list[str]) -> float:
    if x != x:
        clamped.append(name)
        return min(max(0.0, lo), hi)
    if x < lo:
        clamped.append(name)
        return lo
    if x > hi:
        clamped.append(name)
        return hi
    return x


def encode_command_clamped(
    p: float, v: float, kp: float, kd: float, t_ff: float, limits: MitLimits
) -> tuple[bytes, tuple[str, ...]]:
    """Encode one MIT command; also return the names of the fields that were clamped.

    Out-of-range values are clamped to the model's range, NaN is replaced by 0 (by the
    range's lower end for kp/kd, i.e. 0). Names are ``"p"``, ``"v"``, ``"kp"``, ``"kd"``,
    ``"t"``; an empty tuple means the command went out as asked.
    """
    clamped: list[str] = []
    p = _clamp_field("p", p, -limits.p_max_rad, limits.p_max_rad, clamped)
    v = _clamp_field("v", v, -limits.v_max_rad_s, limits.v_max_rad_s, clamped)
    kp = _clamp_field("kp", kp, 0.0, limits.kp_max, clamped)
    kd = _clamp_field("kd", kd, 0.0, limits.kd_max, clamped)
    t_ff = _clamp_field("t", t_ff, -limits.t_max_nm, limits.t_max_nm, clamped)
    p_i = float_to_uint(p, -limits.p_max_rad, limits.p_max_rad, 16)
    v_i = float_to_uint(v, -limits.v_max_rad_s, limits.v_max_rad_s, 12)
    kp_i = float_to_uint(kp, 0.0, limits.kp_max, 12)
    kd_i = float_to_uint(kd, 0.0, limits.kd_max, 12)
    t_i = float_to_uint(t_ff, -limits.t_max_nm, limits.t_max_nm, 12)
    data = bytes(
        (
            p_i >> 8,
            p_i & 0xFF,
            v_i >> 4,
            ((v_i & 0xF) << 4) | (kp_i >> 8),
            kp_i & 0xFF,
            kd_i >> 4,
            ((kd_i & 0xF) << 4) | (t_i >> 8),
            t_i & 0xFF,
        )
    )
    return data, tuple(clamped)


def encode_command(
    p: float, v: float, kp: float, kd: float, t_ff: float, limits: MitLimits
) -> bytes:
    """Encode one MIT command into its 8 bytes (clamping; see :func:`encode_command_clamped`).

    Units: ``p`` rad, ``v`` rad/s, ``kp`` N·m/rad, ``kd`` N·m·s/rad, ``t_ff`` N·m. With
    ``kp = kd = 0`` this is a pure torque command.
    """
    return encode_command_clamped(p, v, kp, kd, t_ff, limits)[0]


def decode_command(data: bytes | bytearray, limits: MitLimits) -> MitCommand:
    """Decode an 8-byte MIT command (servo side). Raises CanCodecError on wrong length."""
    if len(data) != 8:
        raise CanCodecError(f"MIT command must be 8 bytes, got {len(data)}")
    p_i = (data[0] << 8) | data[1]
    v_i = (data[2] << 4) | (data[3] >> 4)
    kp_i = ((data[3] & 0xF) << 8) | data[4]
    kd_i = (data[5] << 4) | (data[6] >> 4)
    t_i = ((data[6] & 0xF) << 8) | data[7]
    return MitCommand(
        position_rad=uint_to_float(p_i, -limits.p_max_rad, limits.p_max_rad, 16),
        velocity_rad_s=uint_to_float(v_i, -limits.v_max_rad_s, limits.v_max_rad_s, 12),
        kp=uint_to_float(kp_i, 0.0, limits.kp_max, 12),
        kd=uint_to_float(kd_i, 0.0, limits.kd_max, 12),
        torque_ff_nm=uint_to_float(t_i, -limits.t_max_nm, limits.t_max_nm, 12),
    )


def encode_reply(
    motor_id: int,
    position_rad: float,
    velocity_rad_s: float,
    torque_nm: float,
    temperature_c: float,
    error_code: int,
    limits: MitLimits,
    *,
    length: int = 8,
    temperature_offset_c: float = TEMPERATURE_OFFSET_C,
) -> bytes:
    """Encode a CubeMars reply (servo side; used by the emulator) of ``length`` bytes (6, 7
    or 8). Values are clamped (temperature °C to the byte's range, NaN to its lowest
    code); units rad, rad/s, N·m, °C."""
    if length not in REPLY_LENGTHS:
        raise ValueError(f"MIT reply length must be one of {REPLY_LENGTHS}, got {length}")
    p_i = float_to_uint(position_rad, -limits.p_max_rad, limits.p_max_rad, 16)
    v_i = float_to_uint(velocity_rad_s, -limits.v_max_rad_s, limits.v_max_rad_s, 12)
    t_i = float_to_uint(torque_nm, -limits.t_max_nm, limits.t_max_nm, 12)
    if temperature_c != temperature_c:  # NaN: the lowest code
        temp_raw = 0
    else:  # clamp first: round() of an infinite temperature would raise
        temp_raw = round(min(max(temperature_c + temperature_offset_c, 0.0), 255.0))
    data = bytes(
        (
            motor_id & 0xFF,
            p_i >> 8,
            p_i & 0xFF,
            v_i >> 4,
            ((v_i & 0xF) << 4) | (t_i >> 8),
            t_i & 0xFF,
            temp_raw,
            error_code & 0xFF,
        )
    )
    return data[:length]


def decode_reply(
    data: bytes | bytearray,
    limits: MitLimits,
    temperature_offset_c: float = TEMPERATURE_OFFSET_C,
) -> MitReply:
    """Decode a 6, 7 or 8-byte MIT reply. Raises CanCodecError on another length.

    Units of the result: rad, rad/s, N·m, °C (``raw - temperature_offset_c``; NaN when the
    reply has no temperature byte), error code 0 when it has no error byte.
    """
    if len(data) not in REPLY_LENGTHS:
        raise CanCodecError(f"MIT reply must be 6, 7 or 8 bytes, got {len(data)}")
    p_i = (data[1] << 8) | data[2]
    v_i = (data[3] << 4) | (data[4] >> 4)
    t_i = ((data[4] & 0xF) << 8) | data[5]
    return MitReply(
        motor_id=data[0],
        position_rad=uint_to_float(p_i, -limits.p_max_rad, limits.p_max_rad, 16),
        velocity_rad_s=uint_to_float(v_i, -limits.v_max_rad_s, limits.v_max_rad_s, 12),
        torque_nm=uint_to_float(t_i, -limits.t_max_nm, limits.t_max_nm, 12),
        temperature_c=float(data[6] - temperature_offset_c) if len(data) > 6 else math.nan,
        error_code=data[7] if len(data) > 7 else 0,
    )


class MitPositionUnwrapper:
    """Multi-turn position from the wrapping 16-bit MIT position field [rad].

    The field covers ``[-p_max, p_max]``; firmware that wraps it jumps by one span
    (``2 p_max``) when the motor crosses an end. :meth:`unwrap` adds the whole spans that
    bring a reading nearest the previous accepted one (a real joint moves far less than
    half a span, 12.5 rad, between two replies); :meth:`accept` makes a reading the
    reference (callers accept only the readings they believe). Before the first accepted
    reading a reading is taken as it is (the encoder powers up inside its range).
    """

    __slots__ = ("_last", "_span")

    def __init__(self, p_max_rad: float) -> None:
        self._span = 2.0 * p_max_rad
        self._last = math.nan

    def unwrap(self, p_rad: float) -> float:
        """The multi-turn position [rad] of one reading (not yet the reference)."""
        last = self._last
        if last != last:  # NaN: no reference yet
            return p_rad
        return p_rad + self._span * round((last - p_rad) / self._span)

    def accept(self, p_unwrapped_rad: float) -> None:
        """Make ``p_unwrapped_rad`` (from :meth:`unwrap`) the reference for the next reading."""
        self._last = p_unwrapped_rad

    def reset(self) -> None:
        self._last = math.nan


@dataclass(frozen=True, slots=True)
class MitJointConfig:
    """One arm joint driven by one MIT servo.

    * ``can_id``: the servo's CAN ID, 1..255 (:data:`MAX_MOTOR_ID`: the reply names its servo
      in byte 0, so a larger 11-bit ID could not be told apart from ``can_id & 0xFF``).
    * ``limits``: the model's encoding ranges (e.g. :data:`AK80_9`).
    * ``direction``: +1 or -1, sign from motor to joint (``q = direction * p_motor + ...``).
    * ``zero_offset_rad``: the joint angle (rad) at which the motor encoder reads 0, so
      ``q = direction * p_motor + zero_offset_rad`` and ``tau_motor = direction * tau_joint``.
    * ``max_temperature_c``: replies above this temperature (°C) are counted as
      ``over_temperature`` and shown in ``health().detail``.
    * ``temperature_offset_c``: reply byte 6 = °C + this (per model,
      :data:`MIT_TEMPERATURE_OFFSET_C`).
    * ``max_speed_rad_s``: the fastest the joint can really turn [rad/s] (None: the
      model's velocity range); a reply the joint cannot have reached since the last
      believed one is implausible (:mod:`companion.drivers.can.servos`).
    * ``max_temperature_rate_c_s``: the fastest the reported temperature can really
      change [°C/s] (a winding heats over seconds to minutes).
    """

    can_id: int
    limits: MitLimits = AK80_9
    direction: int = 1
    zero_offset_rad: float = 0.0
    max_temperature_c: float = 80.0
    temperature_offset_c: float = TEMPERATURE_OFFSET_C
    max_speed_rad_s: float | None = None
    max_temperature_rate_c_s: float = 10.0

    @property
    def speed_limit_rad_s(self) -> float:
        """``max_speed_rad_s``, or the model's velocity range when it is None [rad/s]."""
        return self.limits.v_max_rad_s if self.max_speed_rad_s is None else self.max_speed_rad_s

    def validate(self, field_path: str) -> None:
        """Raise DriverConfigError naming the offending ``field_path.<field>``."""
        if not isinstance(self.can_id, int) or not 0 < self.can_id <= MAX_MOTOR_ID:
            raise DriverConfigError(
                f"{field_path}.can_id",
                f"must be 1..{MAX_MOTOR_ID} (the reply carries the ID in one byte), "
                f"got {self.can_id!r}",
            )
        if not isinstance(self.limits, MitLimits):
            raise DriverConfigError(f"{field_path}.limits", "must be a MitLimits")
        self.limits.validate(f"{field_path}.limits")
        if self.direction not in (1, -1):
            raise DriverConfigError(
                f"{field_path}.direction", f"must be +1 or -1, got {self.direction!r}"
            )
        if not math.isfinite(self.zero_offset_rad):
            raise DriverConfigError(f"{field_path}.zero_offset_rad", "must be finite")
        if not (math.isfinite(self.max_temperature_c) and -40 < self.max_temperature_c <= 215):
            raise DriverConfigError(
                f"{field_path}.max_temperature_c",
                f"must be within -40..215 °C, got {self.max_temperature_c!r}",
            )
        if not (math.isfinite(self.temperature_offset_c) and 0 <= self.temperature_offset_c <= 100):
            raise DriverConfigError(
                f"{field_path}.temperature_offset_c",
                f"must be within 0..100 °C, got {self.temperature_offset_c!r}",
            )
        v = self.max_speed_rad_s
        if v is not None and not (math.isfinite(v) and 0 < v <= self.limits.v_max_rad_s):
            raise DriverConfigError(
                f"{field_path}.max_speed_rad_s",
                f"must be within 0..{self.limits.v_max_rad_s:g} rad/s (the model's velocity "
                f"range), got {v!r}",
            )
        rate = self.max_temperature_rate_c_s
        if not (math.isfinite(rate) and 0 < rate <= 1000):
            raise DriverConfigError(
                f"{field_path}.max_temperature_rate_c_s",
                f"must be within 0..1000 °C/s, got {rate!r}",
            )
