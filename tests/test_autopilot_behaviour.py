"""Onboard behaviour with a real autopilot (issue 11, item 3), against the vehicle emulator
over loopback UDP: the flavour from HEARTBEAT, a stick-free hold, a stall of the companion
that is no link loss, the autopilot's own mode change reported (and never countermanded),
the autopilot's reason for a refusal, and the preflight (`companion check` and `run`)
waiting for the EKF and checking GUID_OPTIONS, the offboard-loss timeout and the battery."""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import math
import threading
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any, cast

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.cli import EXIT_ABORTED_BEFORE_TAKEOFF, main
from companion.drivers.base import (
    AttitudeSetpoint,
    CommandRejectedError,
    Flavour,
    FlavourMismatchError,
    FlightMode,
)
from companion.drivers.mavlink import MavlinkAutopilot, MavlinkConfig
from companion.drivers.mavlink.modes import decode_mode, encode_mode
from companion.mission.phases import load_mission
from companion.mission.runner import MissionRunner
from companion.profiles.app_profile import CONFIG_DIR
from companion.runtime.scheduler import RealClock
from companion.safety.supervisor import Fault, HealthSample, PlatformAction, SafetySupervisor
from companion.sim.quadrotor import QuadrotorParams, QuadrotorPlant
from companion.sim.vehicle_emulator import VehicleEmulator

QP = QuadrotorParams()
WEIGHT_N = QP.mass_kg * QP.gravity_m_s2


async def wait_for(pred: Callable[[], bool], timeout_s: float, what: str) -> None:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.01)


@asynccontextmanager
async def rig(emu_flavour: str = "px4", driver_flavour: str | None = None,
              **emu_kw: Any) -> AsyncIterator[tuple[VehicleEmulator, MavlinkAutopilot]]:
    emu = VehicleEmulator(QuadrotorPlant(QP), flavour=emu_flavour, **emu_kw)
    await emu.start()
    ap = MavlinkAutopilot(MavlinkConfig(url=f"udpout:127.0.0.1:{emu.address[1]}",
                                        flavour=driver_flavour or emu_flavour, mass_kg=QP.mass_kg))
    await ap.open()
    try:
        yield emu, ap
    finally:
        await ap.close()
        await emu.stop()


def run(coro: Any, timeout_s: float = 30.0) -> Any:
    async def go() -> Any:
        return await asyncio.wait_for(coro, timeout_s)
    return asyncio.run(go())


class EmulatorThread:
    """A VehicleEmulator in real time on its own thread and event loop: it keeps sending
    while the test's process stalls its own loop (or runs `companion` in it)."""

    def __init__(self, **kw: Any) -> None:
        self.kw = kw
        self.emu: VehicleEmulator | None = None
        self._ready = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        self.emu = VehicleEmulator(QuadrotorPlant(QP), realtime=True, **self.kw)
        await self.emu.start()
        self._ready.set()
        await self._stop.wait()
        await self.emu.stop()

    @property
    def port(self) -> int:
        assert self.emu is not None
        return self.emu.address[1]

    def call(self, fn: Callable[[], Any]) -> Any:
        """Run ``fn`` on the emulator's loop and return its result."""
        assert self._loop is not None
        fut: concurrent.futures.Future[Any] = concurrent.futures.Future()

        def go() -> None:
            try:
                fut.set_result(fn())
            except Exception as e:
                fut.set_exception(e)
        self._loop.call_soon_threadsafe(go)
        return fut.result(5.0)

    def __enter__(self) -> EmulatorThread:
        self._thread.start()
        assert self._ready.wait(10.0), "emulator thread did not start"
        return self

    def __exit__(self, *exc: object) -> None:
        assert self._loop is not None and self._stop is not None
        self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(10.0)


# ---- modes ---------------------------------------------------------------------------------


def test_hold_does_not_depend_on_the_sticks() -> None:
    # ArduCopter LOITER's climb rate is the throttle stick: hold is BRAKE there, AUTO.LOITER on PX4
    assert encode_mode(Flavour.ARDUPILOT, FlightMode.HOLD).custom_mode == 17
    assert decode_mode(Flavour.ARDUPILOT, 17) is FlightMode.HOLD
    px4 = encode_mode(Flavour.PX4, FlightMode.HOLD)
    assert (px4.param2, px4.param3) == (4, 3)


def test_ardupilot_hold_is_brake_on_the_wire() -> None:
    async def go() -> None:
        async with rig("ardupilot") as (emu, ap):
            await wait_for(lambda: ap.status().link_ok, 5.0, "link")
            await ap.set_mode(FlightMode.HOLD)
            assert emu.custom_mode() == 17 and emu.fc.mode.name == "HOLD"
            assert ap.mode_name() == "BRAKE" and ap.status().mode is FlightMode.HOLD
    run(go())


# ---- flavour ---------------------------------------------------------------------------------


def test_a_flavour_mismatch_refuses_every_command_naming_both() -> None:
    async def go() -> None:
        async with rig("ardupilot", driver_flavour="px4") as (emu, ap):
            await wait_for(lambda: ap.status().link_ok, 5.0, "link")
            assert ap.detected_flavour is Flavour.ARDUPILOT
            # the driver's own set-up (4 SET_MESSAGE_INTERVAL) first
            await wait_for(lambda: emu.received.get("COMMAND_LONG", 0) >= 4, 5.0, "set-up")
            await asyncio.sleep(0.2)
            long_cmds = emu.received.get("COMMAND_LONG", 0)
            for command in (ap.arm(), ap.set_mode(FlightMode.OFFBOARD)):
                with pytest.raises(FlavourMismatchError,
                                   match=r"'px4'.*ArduPilot \(MAV_AUTOPILOT_ARDUPILOTMEGA\)"):
                    await command
            await asyncio.sleep(0.2)
            assert not emu.fc.armed and emu.fc.mode.name == "MANUAL"
            assert emu.received.get("COMMAND_LONG", 0) == long_cmds
            assert ap.status().mode is FlightMode.MANUAL  # decoded with ArduCopter's numbers
    run(go())


# ---- a stall of the companion is not a link loss -------------------------------------------


def test_a_stall_of_the_companion_is_not_a_link_loss() -> None:
    async def go() -> None:
        with EmulatorThread(flavour="px4") as et:
            ap = MavlinkAutopilot(MavlinkConfig(url=f"udpout:127.0.0.1:{et.port}", flavour="px4"))
            await ap.open()
            try:
                await wait_for(lambda: ap.status().link_ok and ap.latest_state() is not None, 5.0, "link")
                time.sleep(2.5)  # this process stalls; the autopilot's datagrams queue up
                assert not ap._heartbeat_fresh()  # judged on the age alone, the link looks lost
                assert ap.status().link_ok  # but what is queued is read first
                state = ap.latest_state()
                assert state is not None and time.monotonic() - state.stamp_s < 0.1
                await asyncio.sleep(0.2)
                assert ap.health().error_counts.get("link_loss", 0) == 0
            finally:
                await ap.close()
    run(go())


# ---- the autopilot's own decisions -----------------------------------------------------------


async def _stream(ap: MavlinkAutopilot, stop: asyncio.Event, thrust_n: float) -> None:
    while not stop.is_set():
        ap.send_attitude_target(AttitudeSetpoint(0.0, thrust_n, (0.0, 0.0, 0.0)))
        await asyncio.sleep(0.02)


def test_the_autopilots_own_mode_change_is_reported_and_never_countermanded() -> None:
    async def go() -> None:
        async with rig("px4") as (emu, ap):
            await wait_for(lambda: ap.status().link_ok and ap.latest_state() is not None, 5.0, "link")
            stop = asyncio.Event()
            task = asyncio.create_task(_stream(ap, stop, 0.3 * WEIGHT_N))
            await asyncio.sleep(1.3)
            await ap.set_mode(FlightMode.OFFBOARD)  # armed in the offboard mode itself
            await ap.arm()
            await asyncio.sleep(1.1)  # a heartbeat after arming
            assert ap.status().armed and ap.status().autopilot_decision == ""
            stop.set()
            await task
            # COM_OF_LOSS_T 1 s: PX4's failsafe takes AUTO.LOITER on its own
            await wait_for(lambda: ap.status().autopilot_decision != "", 5.0, "the failsafe seen")
            st = ap.status()
            assert st.mode is FlightMode.HOLD and "AUTO.LOITER" in st.autopilot_decision
            assert "left OFFBOARD by itself" in st.autopilot_decision
            sup = SafetySupervisor(_safety_cfg(), (80.0,) * 3)
            reactions = sup.check(_health(st.armed, st.mode, st.autopilot_decision, commanding=False))
            assert [r.fault for r in reactions] == [Fault.PILOT_TAKEOVER]
            assert reactions[0].platform is PlatformAction.PILOT and reactions[0].stop_platform
            # the mission's safe sequence (on_stop: land, no reaction yet) sends nothing over it
            events: list[tuple[str, str]] = []
            runner = MissionRunner(load_mission("fault-matrix"), ap, cast(Any, None), cast(Any, None),
                                   RealClock(), cast(Any, None), lambda k, t: events.append((k, t)),
                                   (0.0, 0.0, 0.0), on_stop="land")
            mode_commands = (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_NAV_LAND)
            before = [emu.commands_received.get(c, 0) for c in mode_commands]
            await runner._safe_platform()
            assert await runner._command_mode(FlightMode.LAND, time.monotonic() + 1.0)
            await asyncio.sleep(0.3)
            assert [emu.commands_received.get(c, 0) for c in mode_commands] == before
            assert emu.fc.mode.name == "HOLD" and emu.fc.armed
            assert ("safe", f"platform left to the autopilot: {st.autopilot_decision}") in events
    run(go())


def _safety_cfg() -> Any:
    from companion.profiles.app_profile import SafetyCfg

    return SafetyCfg()


def _health(armed: bool, mode: FlightMode, decision: str, commanding: bool) -> HealthSample:
    return HealthSample(
        t_s=10.0, link_ok=True, telemetry_seq=1, armed=armed, mode=mode,
        commanding_platform=commanding, battery_v=16.0, position_m=(0.0, 0.0, 1.0), force_seq=None,
        force_n=math.nan, arm_active=False, joint_reply_age_s=(0.0,) * 3, joint_error_code=(0,) * 3,
        joint_temperature_c=(30.0,) * 3, arm_missed_periods=0, autopilot_decision=decision)


def test_no_decision_no_takeover_reaction() -> None:
    sup = SafetySupervisor(_safety_cfg(), (80.0,) * 3)
    assert sup.check(_health(True, FlightMode.HOLD, "", commanding=False)) == []


@pytest.mark.parametrize(("flavour", "reason"), [
    ("px4", r"autopilot says: PX4 event 0x01[0-9a-f]{6}"),
    ("ardupilot", r"autopilot says: PreArm: Need Position Estimate"),
])
def test_a_refused_arming_carries_the_autopilots_reason(flavour: str, reason: str) -> None:
    async def go() -> None:
        async with rig(flavour, ekf_origin_delay_s=1e6) as (emu, ap):
            await wait_for(lambda: ap.status().link_ok, 5.0, "link")
            with pytest.raises(CommandRejectedError, match=reason):
                await ap.arm()
            assert not emu.fc.armed
            if flavour == "px4":  # an EVENT, as PX4's arming checks report, and no STATUSTEXT
                assert emu.sent_events and ap.recent_texts()[-1].text.startswith("PX4 event")
    run(go())


# ---- preflight: companion check and run --------------------------------------------------------


def _profile(tmp_path: Path, port: int, flavour: str, preflight_timeout_s: float = 5.0,
             **autopilot: Any) -> Path:
    ap = {"backend": "mavlink", "url": f"udpout:127.0.0.1:{port}", "flavour": flavour, **autopilot}
    base = (CONFIG_DIR / "missions" / "fault-matrix.yaml").read_text()
    assert "{type: preflight, timeout_s: 5}" in base
    mission = tmp_path / "mission.yaml"
    mission.write_text(base.replace("{type: preflight, timeout_s: 5}",
                                    f"{{type: preflight, timeout_s: {preflight_timeout_s}}}"))
    text = (f"include: [{CONFIG_DIR / 'app' / 'sim-wire.yaml'}]\n"
            f"app: {{mission: {mission}, log_dir: {tmp_path / 'runs'}, stop_retract_s: 0.2}}\n"
            f"devices: {{autopilot: {json.dumps(ap)}}}\n")
    path = tmp_path / "profile.yaml"
    path.write_text(text)
    return path


def test_check_waits_for_the_ekf_and_refuses_a_long_offboard_loss_timeout(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with EmulatorThread(flavour="ardupilot", ekf_origin_delay_s=6.0) as et:
        code = main(["check", "--profile", str(_profile(tmp_path, et.port, "ardupilot", 20.0))])
    out = capsys.readouterr().out
    assert code == 1
    # the heartbeat and attitude came, the local position only once the EKF had its origin
    assert "... waiting for local position (LOCAL_POSITION_NED; ArduPilot sends it once its EKF" in out
    assert "[ok] autopilot link" in out and "[ok] GUID_OPTIONS" in out
    assert ("[FAIL] offboard-loss time  GUID_TIMEOUT=3 s exceeds "
            "devices.autopilot.offboard_loss_timeout_s=1 s") in out


def test_check_sets_the_parameters_where_the_profile_allows(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with EmulatorThread(flavour="ardupilot", guid_options=0) as et:
        profile = _profile(tmp_path, et.port, "ardupilot", set_parameters=True, offboard_loss_timeout_s=0.5,
                           battery_cells=4)
        code = main(["check", "--profile", str(profile)])
        params = et.call(lambda: dict(et.emu.params) if et.emu else {})
    out = capsys.readouterr().out
    assert code == 0, out
    assert "[ok] GUID_OPTIONS" in out and "set to 8 (was 0)" in out
    assert "GUID_TIMEOUT set to 0.5 s (was 3 s)" in out
    assert "[ok] battery voltage" in out and "4.10 V per cell for 4 cells" in out
    assert params["GUID_OPTIONS"][0] == 8.0 and params["GUID_TIMEOUT"][0] == 0.5


def test_check_refuses_guid_options_without_thrust_and_a_wrong_cell_count(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with EmulatorThread(flavour="ardupilot", guid_options=0, battery_cells=6) as et:
        code = main(["check", "--profile", str(_profile(tmp_path, et.port, "ardupilot", battery_cells=4))])
    captured = capsys.readouterr()
    assert code == 1
    assert "[FAIL] GUID_OPTIONS" in captured.out and "lacks bit 3 (value 8" in captured.out
    assert "[FAIL] battery voltage" in captured.out and "not a 4-cell pack" in captured.out
    assert "checks failed: nothing would be armed" in captured.err


def test_run_with_the_wrong_flavour_aborts_before_takeoff(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with EmulatorThread(flavour="ardupilot") as et:
        code = main(["run", "--profile", str(_profile(tmp_path, et.port, "px4"))])
        armed = et.call(lambda: et.emu.fc.armed if et.emu else None)
    assert code == EXIT_ABORTED_BEFORE_TAKEOFF
    assert armed is False
    summary = json.loads((tmp_path / "runs" / "latest" / "summary.json").read_text())
    assert summary["aborted_before_takeoff"] is True
    assert summary["aborted_reason"].startswith(
        "preflight: autopilot flavour: the profile's flavour is 'px4'")
    assert "ArduPilot (MAV_AUTOPILOT_ARDUPILOTMEGA)" in summary["aborted_reason"]
    assert "aborted before takeoff" in capsys.readouterr().err
