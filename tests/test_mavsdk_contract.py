"""An independent MAVLink client against our vehicle emulator: MAVSDK (the `mavsdk` package
and the mavsdk_server binary its wheel ships) connects over loopback UDP, reads telemetry,
arms, takes off and lands through its Action plugin. This proves the emulator speaks
MAVLink as real clients expect (heartbeat and autopilot type, COMMAND_LONG/ACK, the
parameter protocol, GLOBAL_POSITION_INT, EXTENDED_SYS_STATE), not only as our own driver
reads it. Skipped, with the reason, where mavsdk is not installed or its binary cannot run.
"""

from __future__ import annotations

import asyncio
import socket
import subprocess
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path
from typing import Any, TypeVar

import pytest

from companion.sim.quadrotor import QuadrotorParams, QuadrotorPlant
from companion.sim.vehicle_emulator import VehicleEmulator

mavsdk = pytest.importorskip("mavsdk", reason="mavsdk not installed (pip install -e '.[test]')")

_T = TypeVar("_T")


def _server_binary() -> Path:
    return Path(mavsdk.__file__).parent / "bin" / "mavsdk_server"


def _binary_problem() -> str | None:
    binary = _server_binary()
    if not binary.exists():
        return f"mavsdk_server not shipped at {binary}"
    try:
        subprocess.run([str(binary), "--help"], capture_output=True, timeout=20, check=False)
    except (OSError, subprocess.TimeoutExpired) as err:
        return f"mavsdk_server cannot run here: {err}"
    return None


_PROBLEM = _binary_problem()
pytestmark = pytest.mark.skipif(_PROBLEM is not None, reason=_PROBLEM or "")


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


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


async def _within(coro: Awaitable[_T], timeout_s: float, what: str) -> _T:
    try:
        return await asyncio.wait_for(coro, timeout_s)
    except TimeoutError:
        raise AssertionError(f"{what}: no answer within {timeout_s} s") from None


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_mavsdk_flies_the_emulator(flavour: str) -> None:
    from mavsdk import System

    async def go() -> dict[str, Any]:
        emu = VehicleEmulator(QuadrotorPlant(QuadrotorParams()), flavour=flavour, realtime=True)
        await emu.start()
        drone = System(port=_free_tcp_port())
        out: dict[str, Any] = {}
        try:
            await _within(drone.connect(system_address=f"udpout://127.0.0.1:{emu.address[1]}"), 30.0,
                          "connect")
            await _first(drone.core.connection_state(), lambda s: s.is_connected, 30.0, "connected")
            att = await _first(drone.telemetry.attitude_euler(), lambda a: True, 10.0, "attitude")
            out["level"] = abs(att.roll_deg) < 1.0 and abs(att.pitch_deg) < 1.0
            pos = await _first(drone.telemetry.position(), lambda p: True, 10.0, "position")
            out["ground"] = abs(pos.relative_altitude_m) < 0.2
            await _within(drone.action.set_takeoff_altitude(1.0), 10.0, "set_takeoff_altitude")
            out["takeoff_alt_param"] = (emu.params["MIS_TAKEOFF_ALT"][0] if flavour == "px4" else None)
            await _within(drone.action.arm(), 10.0, "arm")
            await _first(drone.telemetry.armed(), lambda a: a, 5.0, "armed")
            out["armed_emulator"] = emu.fc.armed
            await _within(drone.action.takeoff(), 10.0, "takeoff")
            t0 = time.monotonic()
            await _first(drone.telemetry.position(), lambda p: p.relative_altitude_m > 0.8, 20.0,
                         "climbed to 0.8 m")
            out["in_air"] = await _first(drone.telemetry.in_air(), lambda a: a, 5.0, "in air")
            out["climb_s"] = time.monotonic() - t0
            out["height_m"] = float(emu.plant.position_m[2])
            await _within(drone.action.land(), 10.0, "land")
            await _first(drone.telemetry.armed(), lambda a: not a, 30.0, "disarmed after landing")
            out["landed_height_m"] = float(emu.plant.position_m[2])
            out["mode_after"] = emu.fc.mode.name
        finally:
            stop = getattr(drone, "_stop_mavsdk_server", None)
            if stop is not None:
                stop()
            await emu.stop()
        return out

    out = asyncio.run(asyncio.wait_for(go(), 120.0))
    assert out["level"] and out["ground"]
    assert out["armed_emulator"] is True
    if flavour == "px4":
        assert out["takeoff_alt_param"] == pytest.approx(1.0)
    assert out["in_air"] is True and 0.8 < out["height_m"] < 1.6
    assert out["landed_height_m"] < 0.1 and out["mode_after"] == "LAND"
