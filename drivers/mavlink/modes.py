"""FlightMode <-> autopilot custom modes, per flavour. Pure; checked against the sources.

PX4 (src/modules/commander/px4_custom_mode.h): HEARTBEAT.custom_mode is a union
``{uint16 reserved; uint8 main_mode; uint8 sub_mode}``, i.e.
``custom_mode = main_mode << 16 | sub_mode << 24``. Main modes: MANUAL 1, ALTCTL 2,
POSCTL 3, AUTO 4, ACRO 5, OFFBOARD 6, STABILIZED 7 (RATTITUDE 8 in old releases); AUTO
sub modes: READY 1, TAKEOFF 2, LOITER 3, MISSION 4, RTL 5, LAND 6. A mode is requested
with MAV_CMD_DO_SET_MODE, param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1),
param2 = main mode, param3 = sub mode.

ArduCopter (ArduCopter/mode.h ``Mode::Number``): STABILIZE 0, ACRO 1, ALT_HOLD 2, AUTO 3,
GUIDED 4, LOITER 5, RTL 6, CIRCLE 7, LAND 9, DRIFT 11, SPORT 13, FLIP 14, AUTOTUNE 15,
POSHOLD 16, BRAKE 17, THROW 18, AVOID_ADSB 19, GUIDED_NOGPS 20, SMART_RTL 21. custom_mode is
the number itself; DO_SET_MODE param1 = 1, param2 = number.

FlightMode.HOLD is a hold that does not depend on the pilot's sticks: PX4 AUTO.LOITER (a
position hold), ArduCopter BRAKE (17: stops and holds position with no pilot input,
ArduCopter/mode_brake.cpp). Not ArduCopter LOITER: its climb rate is the throttle stick,
so without RC (throttle at its 1000 us minimum) it descends at up to PILOT_SPEED_DN.
BRAKE needs a position estimate (as LOITER does); without one only LAND is stick-free.
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.drivers.base import Flavour, FlightMode

__all__ = [
    "ARDUCOPTER_MODES",
    "PX4_AUTO_SUB",
    "PX4_MAIN",
    "ModeRequest",
    "decode_mode",
    "encode_mode",
    "mode_name",
    "px4_custom_mode",
]

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1

PX4_MAIN = {
    "MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6,
    "STABILIZED": 7, "RATTITUDE": 8,
}
PX4_AUTO_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}

ARDUCOPTER_MODES = {
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
    "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14, "AUTOTUNE": 15,
    "POSHOLD": 16, "BRAKE": 17, "THROW": 18, "AVOID_ADSB": 19, "GUIDED_NOGPS": 20,
    "SMART_RTL": 21,
}
_ARDU_BY_NUMBER = {v: k for k, v in ARDUCOPTER_MODES.items()}
_PX4_MAIN_BY_NUMBER = {v: k for k, v in PX4_MAIN.items()}
_PX4_SUB_BY_NUMBER = {v: k for k, v in PX4_AUTO_SUB.items()}


@dataclass(frozen=True, slots=True)
class ModeRequest:
    """Parameters of MAV_CMD_DO_SET_MODE and the custom_mode the heartbeat should show."""

    param1: float
    param2: float
    param3: float
    custom_mode: int


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 HEARTBEAT.custom_mode of a main/sub mode pair."""
    return (main & 0xFF) << 16 | (sub & 0xFF) << 24


_PX4_ENCODE = {
    FlightMode.MANUAL: (PX4_MAIN["MANUAL"], 0),
    FlightMode.HOLD: (PX4_MAIN["AUTO"], PX4_AUTO_SUB["LOITER"]),
    FlightMode.OFFBOARD: (PX4_MAIN["OFFBOARD"], 0),
    FlightMode.LAND: (PX4_MAIN["AUTO"], PX4_AUTO_SUB["LAND"]),
    FlightMode.RETURN: (PX4_MAIN["AUTO"], PX4_AUTO_SUB["RTL"]),
}


def encode_mode(flavour: Flavour, mode: FlightMode, *, guided_nogps: bool = False) -> ModeRequest:
    """DO_SET_MODE parameters for ``mode``; ValueError for UNKNOWN or the SIM flavour.

    ``guided_nogps`` picks ArduCopter GUIDED_NOGPS (20) instead of GUIDED (4) for OFFBOARD.
    """
    if flavour is Flavour.PX4:
        if mode not in _PX4_ENCODE:
            raise ValueError(f"no PX4 mode for {mode}")
        main, sub = _PX4_ENCODE[mode]
        return ModeRequest(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub, px4_custom_mode(main, sub))
    if flavour is Flavour.ARDUPILOT:
        table = {
            FlightMode.MANUAL: ARDUCOPTER_MODES["STABILIZE"],
            FlightMode.HOLD: ARDUCOPTER_MODES["BRAKE"],
            FlightMode.OFFBOARD: ARDUCOPTER_MODES["GUIDED_NOGPS" if guided_nogps else "GUIDED"],
            FlightMode.LAND: ARDUCOPTER_MODES["LAND"],
            FlightMode.RETURN: ARDUCOPTER_MODES["RTL"],
        }
        if mode not in table:
            raise ValueError(f"no ArduCopter mode for {mode}")
        n = table[mode]
        return ModeRequest(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, n, 0, n)
    raise ValueError(f"flavour {flavour} has no MAVLink modes")


def decode_mode(flavour: Flavour, custom_mode: int) -> FlightMode:
    """FlightMode shown by a HEARTBEAT.custom_mode; UNKNOWN where nothing fits.

    Pilot-in-the-loop modes (PX4 ALTCTL/POSCTL/STABILIZED/ACRO, ArduCopter ALT_HOLD/ACRO/
    SPORT/DRIFT) read as MANUAL; position holds (PX4 AUTO.LOITER, ArduCopter LOITER/POSHOLD/
    BRAKE) as HOLD. PX4 AUTO.TAKEOFF reads UNKNOWN (``mode_name`` tells it apart).
    """
    if flavour is Flavour.PX4:
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        if main in (1, 2, 3, 5, 7, 8):
            return FlightMode.MANUAL
        if main == 6:
            return FlightMode.OFFBOARD
        if main == 4:
            return {3: FlightMode.HOLD, 6: FlightMode.LAND, 5: FlightMode.RETURN}.get(
                sub, FlightMode.UNKNOWN
            )
        return FlightMode.UNKNOWN
    if flavour is Flavour.ARDUPILOT:
        return {
            0: FlightMode.MANUAL, 1: FlightMode.MANUAL, 2: FlightMode.MANUAL,
            11: FlightMode.MANUAL, 13: FlightMode.MANUAL,
            5: FlightMode.HOLD, 16: FlightMode.HOLD, 17: FlightMode.HOLD,
            4: FlightMode.OFFBOARD, 20: FlightMode.OFFBOARD,
            9: FlightMode.LAND, 6: FlightMode.RETURN, 21: FlightMode.RETURN,
        }.get(custom_mode, FlightMode.UNKNOWN)
    return FlightMode.UNKNOWN


def mode_name(flavour: Flavour, custom_mode: int) -> str:
    """Human-readable autopilot mode, e.g. ``AUTO.LOITER`` (PX4) or ``GUIDED`` (ArduCopter)."""
    if flavour is Flavour.PX4:
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        name = _PX4_MAIN_BY_NUMBER.get(main, f"MAIN{main}")
        if main == 4:
            name += "." + _PX4_SUB_BY_NUMBER.get(sub, f"SUB{sub}")
        return name
    if flavour is Flavour.ARDUPILOT:
        return _ARDU_BY_NUMBER.get(custom_mode, f"MODE{custom_mode}")
    return f"MODE{custom_mode}"
