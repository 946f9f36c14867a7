"""MIT servo codec: byte vectors worked out by hand, round trips, special frames.

Hand vectors use the AK80-9 ranges (p ±12.5 rad, v ±50 rad/s, kp 0..500, kd 0..5,
t ±18 N·m) and ``u = int((x - min) * (2^bits - 1) / (max - min))``:

* zero command: p (12.5 * 65535 / 25 = 32767.5 -> 0x7FFF), v (50 * 4095 / 100 = 2047.5
  -> 0x7FF), kp 0, kd 0, t (18 * 4095 / 36 = 2047.5 -> 0x7FF)
  -> 7F FF | 7F | F0 | 00 | 00 | 07 | FF
* mid-scale p = 6.25 (18.75 * 65535 / 25 = 49151.25 -> 0xBFFF), v = -25 (1023.75 -> 0x3FF),
  kp = 250 (2047.5 -> 0x7FF), kd = 2.5 (0x7FF), t = 9 (27 * 4095 / 36 = 3071.25 -> 0xBFF)
  -> BF FF | 3F | F7 | FF | 7F | FB | FF
* pure torque 1 N·m: t = 19 * 4095 / 36 = 2161.25 -> 0x871 -> 7F FF 7F F0 00 00 08 71
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.drivers.base import DriverConfigError
from companion.drivers.can.codec_errors import CanCodecError
from companion.drivers.can.mit_codec import (
    AK60_6,
    AK70_10,
    AK80_9,
    ENTER_MOTOR_MODE,
    EXIT_MOTOR_MODE,
    MIT_PRESETS,
    ZERO_POSITION,
    MitJointConfig,
    MitLimits,
    SpecialFrame,
    decode_command,
    decode_reply,
    encode_command,
    encode_command_clamped,
    encode_reply,
    float_to_uint,
    special_frame,
    uint_to_float,
)


def test_presets_match_interfaces_sheet() -> None:
    assert (AK80_9.v_max_rad_s, AK80_9.t_max_nm) == (50.0, 18.0)
    assert (AK60_6.v_max_rad_s, AK60_6.t_max_nm) == (50.0, 15.0)
    assert AK70_10.t_max_nm == 25.0
    for lim in MIT_PRESETS.values():
        assert (lim.p_max_rad, lim.kp_max, lim.kd_max) == (12.5, 500.0, 5.0)


def test_float_to_uint_by_hand() -> None:
    assert float_to_uint(0.0, -12.5, 12.5, 16) == 0x7FFF
    assert float_to_uint(-12.5, -12.5, 12.5, 16) == 0
    assert float_to_uint(12.5, -12.5, 12.5, 16) == 0xFFFF
    assert float_to_uint(99.0, -12.5, 12.5, 16) == 0xFFFF
    assert float_to_uint(-99.0, -12.5, 12.5, 16) == 0
    assert float_to_uint(0.0, -18.0, 18.0, 12) == 0x7FF
    assert uint_to_float(0xFFF, -18.0, 18.0, 12) == 18.0
    assert uint_to_float(0, -18.0, 18.0, 12) == -18.0


def test_zero_command_bytes() -> None:
    assert encode_command(0, 0, 0, 0, 0, AK80_9) == bytes.fromhex("7FFF7FF0000007FF")


def test_mid_scale_command_bytes() -> None:
    data = encode_command(6.25, -25.0, 250.0, 2.5, 9.0, AK80_9)
    assert data == bytes.fromhex("BFFF3FF7FF7FFBFF")


def test_pure_torque_command_bytes() -> None:
    assert encode_command(0, 0, 0, 0, 1.0, AK80_9) == bytes.fromhex("7FFF7FF000000871")


def test_extreme_commands_bytes() -> None:
    assert encode_command(12.5, 50, 500, 5, 18, AK80_9) == b"\xff" * 8
    assert encode_command(-12.5, -50, 0, 0, -18, AK80_9) == b"\x00" * 8


def test_clamping_is_reported() -> None:
    data, clamped = encode_command_clamped(0, 0, 0, 0, 100.0, AK80_9)
    assert data == encode_command(0, 0, 0, 0, 18.0, AK80_9)
    assert clamped == ("t",)
    data, clamped = encode_command_clamped(-20, 60, -1, 6, float("nan"), AK80_9)
    assert set(clamped) == {"p", "v", "kp", "kd", "t"}
    assert data == bytes.fromhex("0000FFF000FFF7FF")  # nan torque -> 0 N·m (0x7FF)
    _, clamped = encode_command_clamped(1, 1, 1, 1, 1, AK80_9)
    assert clamped == ()


def test_torque_range_is_per_model() -> None:
    # 15 N·m is full scale on an AK60-6 but not on an AK70-10 (25 N·m)
    assert encode_command(0, 0, 0, 0, 15.0, AK60_6)[6:] == bytes.fromhex("0FFF")
    # AK70-10: (15 + 25) * 4095 / 50 = 3276 -> 0xCCC
    assert encode_command(0, 0, 0, 0, 15.0, AK70_10)[6:] == bytes.fromhex("0CCC")


def test_reply_by_hand() -> None:
    r = decode_reply(bytes.fromhex("2180008008004600"), AK80_9)
    assert r.motor_id == 0x21
    assert r.position_rad == pytest.approx(-12.5 + 32768 * 25 / 65535)
    assert r.velocity_rad_s == pytest.approx(-50 + 2048 * 100 / 4095)
    assert r.torque_nm == pytest.approx(-18 + 2048 * 36 / 4095)
    assert r.temperature_c == 30.0  # 0x46 = 70, minus the 40 °C offset
    assert r.error_code == 0
    r = decode_reply(bytes.fromhex("01FFFFFFF0000007"), AK80_9)
    assert (r.position_rad, r.velocity_rad_s, r.torque_nm) == (12.5, 50.0, -18.0)
    assert r.temperature_c == -40.0
    assert r.error_code == 7


@pytest.mark.parametrize("length", [0, 1, 5, 9])  # 6 and 7: shorter firmware replies (test_can_details)
def test_reply_wrong_length_raises_codec_error(length: int) -> None:
    with pytest.raises(CanCodecError) as info:
        decode_reply(bytes(length), AK80_9)
    assert info.value.kind == "decode"


def test_special_frames() -> None:
    assert bytes.fromhex("FFFFFFFFFFFFFFFC") == ENTER_MOTOR_MODE
    assert bytes.fromhex("FFFFFFFFFFFFFFFD") == EXIT_MOTOR_MODE
    assert bytes.fromhex("FFFFFFFFFFFFFFFE") == ZERO_POSITION
    assert special_frame(ENTER_MOTOR_MODE) is SpecialFrame.ENTER
    assert special_frame(EXIT_MOTOR_MODE) is SpecialFrame.EXIT
    assert special_frame(ZERO_POSITION) is SpecialFrame.ZERO
    assert special_frame(b"\xff" * 8) is None  # all-max command, not special
    assert special_frame(b"\xff" * 7) is None
    assert special_frame(encode_command(0, 0, 0, 0, 0, AK80_9)) is None


def _step(span: float, bits: int) -> float:
    return span / ((1 << bits) - 1)


limits_st = st.sampled_from([AK80_9, AK60_6, AK70_10])


@given(
    lim=limits_st,
    fp=st.floats(-1, 1),
    fv=st.floats(-1, 1),
    fkp=st.floats(0, 1),
    fkd=st.floats(0, 1),
    ft=st.floats(-1, 1),
)
def test_command_round_trip_within_one_step(
    lim: MitLimits, fp: float, fv: float, fkp: float, fkd: float, ft: float
) -> None:
    p, v = fp * lim.p_max_rad, fv * lim.v_max_rad_s
    kp, kd, t = fkp * lim.kp_max, fkd * lim.kd_max, ft * lim.t_max_nm
    data, clamped = encode_command_clamped(p, v, kp, kd, t, lim)
    assert clamped == ()
    c = decode_command(data, lim)
    eps = 1e-9
    assert -eps <= p - c.position_rad <= _step(2 * lim.p_max_rad, 16) + eps
    assert -eps <= v - c.velocity_rad_s <= _step(2 * lim.v_max_rad_s, 12) + eps
    assert -eps <= kp - c.kp <= _step(lim.kp_max, 12) + eps
    assert -eps <= kd - c.kd <= _step(lim.kd_max, 12) + eps
    assert -eps <= t - c.torque_ff_nm <= _step(2 * lim.t_max_nm, 12) + eps


@given(
    lim=limits_st,
    motor_id=st.integers(0, 255),
    fp=st.floats(-1, 1),
    fv=st.floats(-1, 1),
    ft=st.floats(-1, 1),
    temp=st.integers(-40, 215),
    code=st.integers(0, 255),
)
def test_reply_round_trip_within_one_step(
    lim: MitLimits, motor_id: int, fp: float, fv: float, ft: float, temp: int, code: int
) -> None:
    p, v, t = fp * lim.p_max_rad, fv * lim.v_max_rad_s, ft * lim.t_max_nm
    r = decode_reply(encode_reply(motor_id, p, v, t, temp, code, lim), lim)
    assert r.motor_id == motor_id and r.error_code == code
    assert r.temperature_c == temp
    assert abs(p - r.position_rad) <= _step(2 * lim.p_max_rad, 16) + 1e-9
    assert abs(v - r.velocity_rad_s) <= _step(2 * lim.v_max_rad_s, 12) + 1e-9
    assert abs(t - r.torque_nm) <= _step(2 * lim.t_max_nm, 12) + 1e-9


@given(data=st.binary(min_size=8, max_size=8))
def test_any_8_bytes_decode_to_in_range_values(data: bytes) -> None:
    r = decode_reply(data, AK80_9)
    assert -12.5 <= r.position_rad <= 12.5 and math.isfinite(r.position_rad)
    assert -50 <= r.velocity_rad_s <= 50
    assert -18 <= r.torque_nm <= 18
    c = decode_command(data, AK80_9)
    assert 0 <= c.kp <= 500 and 0 <= c.kd <= 5


@pytest.mark.parametrize(
    ("joint", "field"),
    [
        (MitJointConfig(can_id=0), "can_id"),
        (MitJointConfig(can_id=0x800), "can_id"),
        (MitJointConfig(can_id=1, direction=2), "direction"),
        (MitJointConfig(can_id=1, zero_offset_rad=math.inf), "zero_offset_rad"),
        (MitJointConfig(can_id=1, max_temperature_c=500), "max_temperature_c"),
        (MitJointConfig(can_id=1, limits=MitLimits(t_max_nm=-1)), "limits.t_max_nm"),
    ],
)
def test_joint_config_errors_name_the_field(joint: MitJointConfig, field: str) -> None:
    with pytest.raises(DriverConfigError) as info:
        joint.validate("arm.can.joints[2]")
    assert info.value.field_path == f"arm.can.joints[2].{field}"
