"""An independent MAVLink client against our vehicle emulator: MAVSDK (the `mavsdk` package,
which since 4.0 ships the native MAVSDK library, libcmavsdk, inside its wheel) connects over
loopback UDP, reads telemetry, arms, takes off and lands through its Action plugin. This
proves the emulator speaks MAVLink as real clients expect (heartbeat and autopilot type,
COMMAND_LONG/ACK, the parameter protocol, GLOBAL_POSITION_INT, EXTENDED_SYS_STATE), not only
as our own driver reads it. Skipped, with the reason, where the library cannot load.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any, TypeVar

import pytest

from companion.sim.quadrotor import QuadrotorParams, QuadrotorPlant
from companion.sim.vehicle_emulator import VehicleEmulator

_T = TypeVar("_T")


def _load_problem() -> str | None:
    try:
        import mavsdk.asyncio  # noqa: F401  (loads libcmavsdk)
    except ImportError as err:
        return f"mavsdk not installed or its native library cannot load: {err}"
    except OSError as err:
        return f"mavsdk's native library cannot load here: {err}"
    return None


_PROBLEM = _load_problem()
pytestmark = pytest.mark.skipif(_PROBLEM is not None, reason=_PROBLEM or "")


async def _first(stream: AsyncIterator[_T], pred: Callable[[_T], bool], timeout_s: float, what: str) -> _T:
    async def go() -> _T:
        async for item in stream:
            if pred(item):
                return item
        raise AssertionError(f"{what}: stream ended")
    try:
        return await asyncio.wait_for(go(), timeout_s)
    except TimeoutError:
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}") from None
    finally:
        aclose = getattr(stream, "aclose", None)
        if aclose is not None:
            await aclose()


async def _within(coro: Awaitable[_T], timeout_s: float, what: str) -> _T:
    try:
        return await asyncio.wait_for(coro, timeout_s)
    except TimeoutError:
        raise AssertionError(f"{what}: no answer within {timeout_s} s") from None


@pytest.mark.parametrize("flavour", ["px4", pytest.param("ardupilot", marks=pytest.mark.slow)])
def test_mavsdk_flies_the_emulator(flavour: str) -> None:
    from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    async def go() -> dict[str, Any]:
        emu = VehicleEmulator(QuadrotorPlant(QuadrotorParams()), flavour=flavour, realtime=True)
        await emu.start()
        out: dict[str, Any] = {}
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        try:
            async with Mavsdk(config) as sdk:
                await sdk.add_any_connection(f"udpout://127.0.0.1:{emu.address[1]}")
                system = await _within(sdk.first_autopilot(timeout_s=20.0), 25.0, "an autopilot")
                assert system is not None, "MAVSDK found no autopilot"
                out["autopilot"] = await system.autopilot_type()
                telemetry, action = TelemetryAsync(system), ActionAsync(system)
                att = await _first(telemetry.subscribe_attitude_euler(), lambda a: True, 10.0, "attitude")
                out["level"] = abs(att.roll_deg) < 1.0 and abs(att.pitch_deg) < 1.0
                pos = await _first(telemetry.subscribe_position(), lambda p: True, 10.0, "position")
                out["ground"] = abs(pos.relative_altitude_m) < 0.2
                out["lat"] = pos.latitude_deg
                await _within(action.set_takeoff_altitude(1.0), 10.0, "set_takeoff_altitude")
                out["takeoff_alt_param"] = emu.params["MIS_TAKEOFF_ALT"][0] if flavour == "px4" else None
                await _within(action.arm(), 10.0, "arm")
                await _first(telemetry.subscribe_armed(), lambda a: bool(a), 5.0, "armed")
                out["armed_emulator"] = emu.fc.armed
                await _within(action.takeoff(), 10.0, "takeoff")
                t0 = time.monotonic()
                await _first(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 0.8, 20.0,
                             "climbed to 0.8 m")
                out["in_air"] = await _first(telemetry.subscribe_in_air(), lambda a: bool(a), 5.0, "in air")
                out["climb_s"] = time.monotonic() - t0
                out["height_m"] = float(emu.plant.position_m[2])
                await _within(action.land(), 10.0, "land")
                await _first(telemetry.subscribe_armed(), lambda a: not a, 30.0, "disarmed after landing")
                out["landed_height_m"] = float(emu.plant.position_m[2])
                out["mode_after"] = emu.fc.mode.name
        finally:
            await emu.stop()
        out["Autopilot"] = Autopilot
        return out

    out = asyncio.run(asyncio.wait_for(go(), 120.0))
    expected = out["Autopilot"].PX4 if flavour == "px4" else out["Autopilot"].ARDUPILOT
    assert out["autopilot"] == expected
    assert out["level"] and out["ground"] and out["lat"] == pytest.approx(47.3977419, abs=1e-5)
    assert out["armed_emulator"] is True
    if flavour == "px4":
        assert out["takeoff_alt_param"] == pytest.approx(1.0)
    assert out["in_air"] is True and 0.8 < out["height_m"] < 1.6
    assert out["landed_height_m"] < 0.1 and out["mode_after"] == "LAND"


def test_the_autopilots_flight_log_is_downloaded_with_mavsdk(tmp_path: Any) -> None:
    """The non-real-time job after landing: MAVSDK's LogFiles plugin lists the emulator's
    logs and downloads the newest, byte for byte (companion.runtime.autopilot_log)."""
    from companion.runtime.autopilot_log import download_newest_log

    async def go() -> tuple[Any, bytes, int]:
        emu = VehicleEmulator(QuadrotorPlant(QuadrotorParams()), flavour="px4", realtime=True)
        await emu.start()
        try:
            for _ in range(2):  # two armings: two logs, the second is the newest
                emu.fc.arm()
                await asyncio.sleep(0.6)
                emu.fc.disarm()
                await asyncio.sleep(0.2)
            path = await download_newest_log(f"udpout://127.0.0.1:{emu.address[1]}", tmp_path, 30.0)
            return path, bytes(emu.flight_logs[-1]), len(emu.flight_logs)
        finally:
            await emu.stop()

    path, expected, logs = asyncio.run(asyncio.wait_for(go(), 90.0))
    assert logs == 2 and path.name == "autopilot-2.log"
    lines = expected.decode().splitlines()
    assert lines[0].startswith("t_s,mode,armed") and len(lines) >= 4 and lines[-1].split(",")[2] == "0"
    assert path.read_bytes() == expected
