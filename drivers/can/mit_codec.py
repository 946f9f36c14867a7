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

Reply frame (servo -> host, CubeMars MIT mode, 8 bytes)::

    byte 0    motor (driver) CAN ID
    byte 1-2  p   [15:0]           position, 16 bit, rad
    byte 3    v   [11:4]           velocity, 12 bit, rad/s
    byte 4    v   [3:0] | t[11:8]
    byte 5    t   [7:0]            torque (current scaled to N·m with the T range), 12 bit
    byte 6    temperature          raw = °C + 40 (so -40..215 °C), see ``TEMPERATURE_OFFSET_C``
    byte 7    error code           0 = no fault, see ``ERROR_CODE_NAMES``

Scaling (both directions) maps ``[x_min, x_max]`` linearly onto ``0 .. 2^bits - 1``:
``u = int((x - x_min) * (2^bits - 1) / (x_max - x_min))`` with truncation towards zero as
in the MIT reference firmware/host code (C cast), and ``x = u * span / (2^bits - 1) + x_min``.
Because ``2^bits - 1`` is odd, 0 is not exactly representable in a symmetric range: a zero
torque command decodes to ``-span / (2 * 4095)`` (-4.4 mN·m for ±18 N·m).

Temperature byte: the CubeMars driver manual gives the MIT-mode temperature as an 8-bit
field covering -40..215 °C, which the public host implementations read as
``raw - 40``. That is the reading taken here (``TEMPERATURE_OFFSET_C``).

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
    "MIT_PRESETS",
    "TEMPERATURE_OFFSET_C",
    "ZERO_POSITION",
    "MitCommand",
    "MitJointConfig",
    "MitLimits",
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
    """One decoded CubeMars reply. Units: rad, rad/s, N·m, °C; ``error_code`` 0 = ok."""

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
) -> bytes:
    """Encode a CubeMars reply (servo side; used by the emulator). Values are clamped
    (temperature °C to -40..215, NaN to -40); units rad, rad/s, N·m, °C."""
    p_i = float_to_uint(position_rad, -limits.p_max_rad, limits.p_max_rad, 16)
    v_i = float_to_uint(velocity_rad_s, -limits.v_max_rad_s, limits.v_max_rad_s, 12)
    t_i = float_to_uint(torque_nm, -limits.t_max_nm, limits.t_max_nm, 12)
    if temperature_c != temperature_c:  # NaN: the lowest code
        temp_raw = 0
    else:  # clamp first: round() of an infinite temperature would raise
        temp_raw = round(min(max(temperature_c + TEMPERATURE_OFFSET_C, 0.0), 255.0))
    return bytes(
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


def decode_reply(data: bytes | bytearray, limits: MitLimits) -> MitReply:
    """Decode an 8-byte CubeMars MIT reply. Raises CanCodecError on a wrong length.

    Units of the result: rad, rad/s, N·m, °C (``raw - TEMPERATURE_OFFSET_C``).
    """
    if len(data) != 8:
        raise CanCodecError(f"MIT reply must be 8 bytes, got {len(data)}")
    p_i = (data[1] << 8) | data[2]
    v_i = (data[3] << 4) | (data[4] >> 4)
    t_i = ((data[4] & 0xF) << 8) | data[5]
    return MitReply(
        motor_id=data[0],
        position_rad=uint_to_float(p_i, -limits.p_max_rad, limits.p_max_rad, 16),
        velocity_rad_s=uint_to_float(v_i, -limits.v_max_rad_s, limits.v_max_rad_s, 12),
        torque_nm=uint_to_float(t_i, -limits.t_max_nm, limits.t_max_nm, 12),
        temperature_c=float(data[6] - TEMPERATURE_OFFSET_C),
        error_code=data[7],
    )


@dataclass(frozen=True, slots=True)
class MitJointConfig:
    """One arm joint driven by one MIT servo.

    * ``can_id``: the servo's CAN ID (1..0x7FF; CubeMars IDs are 1..254 in practice).
    * ``limits``: the model's encoding ranges (e.g. :data:`AK80_9`).
    * ``direction``: +1 or -1, sign from motor to joint (``q = direction * p_motor + ...``).
    * ``zero_offset_rad``: the joint angle (rad) at which the motor encoder reads 0, so
      ``q = direction * p_motor + zero_offset_rad`` and ``tau_motor = direction * tau_joint``.
    * ``max_temperature_c``: replies above this temperature (°C) are counted as
      ``over_temperature`` and shown in ``health().detail``.
    """

    can_id: int
    limits: MitLimits = AK80_9
    direction: int = 1
    zero_offset_rad: float = 0.0
    max_temperature_c: float = 80.0

    def validate(self, field_path: str) -> None:
        """Raise DriverConfigError naming the offending ``field_path.<field>``."""
        if not isinstance(self.can_id, int) or not 0 < self.can_id <= 0x7FF:
            raise DriverConfigError(f"{field_path}.can_id", f"must be 1..0x7FF, got {self.can_id!r}")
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
