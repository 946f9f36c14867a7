"""Trust no input on the MAVLink link (issue 13): a link bound to the autopilot, signing
refusals by reason, telemetry plausibility before belief, and the supervisor rules that
turn refusals and unasked-for disarms / mode changes into faults.

Short tests (a few seconds in all); the long attack runs are in tests/test_mavlink_attack.py
(marker ``attack``)."""

from __future__ import annotations

import asyncio
import dataclasses
import math
import os
import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.drivers.base import DriverConfigError, FlightMode
from companion.drivers.mavlink import MavlinkAutopilot, MavlinkConfig
from companion.drivers.mavlink.plausibility import PlausibilityGate, PlausibilityLimits
from companion.profiles.app_profile import SafetyCfg, load_app_profile
from companion.profiles.profile import CONFIG_DIR
from companion.runtime.devices import build_devices
from companion.safety.supervisor import Fault, HealthSample, PlatformAction, SafetySupervisor
from companion.sim.quadrotor import QuadrotorParams, QuadrotorPlant
from companion.sim.vehicle_emulator import VehicleEmulator

QP = QuadrotorParams()


class _Sink:
    def write(self, _b: bytes) -> None:
        pass


def packer(system: int = 1, component: int = 1, key: bytes | None = None,
           link_id: int = 1) -> mavlink.MAVLink:
    """A MAVLink 2 encoder with the given ids (the forger's, or the autopilot's own)."""
    p = mavlink.MAVLink(_Sink(), srcSystem=system, srcComponent=component)
    if key is not None:
        p.signing.secret_key = key
        p.signing.sign_outgoing = True
        p.signing.link_id = link_id
        p.signing.timestamp = int((time.time() - 1420070400) * 100_000)
    return p


def run(coro: Any, timeout_s: float = 30.0) -> Any:
    async def main() -> Any:
        return await asyncio.wait_for(coro, timeout_s)
    return asyncio.run(main())


async def wait_for(pred: Callable[[], bool], timeout_s: float, what: str) -> None:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.005)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ---------------------------------------------------------------- the bound link
def test_udpin_binds_to_the_autopilot_and_a_stranger_cannot_redirect_the_setpoints() -> None:
    """Garbage and forged frames from another local socket, before and after the autopilot's
    first heartbeat: the setpoints go to the autopilot only, the stranger's datagrams are
    counted, its forged ATTITUDE (roll 3 rad, the autopilot's ids) never reaches the state."""

    async def main() -> None:
        port = free_port()
        ap = MavlinkAutopilot(MavlinkConfig(url=f"udpin:127.0.0.1:{port}", heartbeat_rate_hz=20.0))
        await ap.open()
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        stranger.bind(("127.0.0.1", 0))
        stranger.setblocking(False)
        forged = bytes(packer().attitude_encode(0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(packer()))
        try:
            # before the autopilot: the stranger's garbage binds nothing, nothing is answered
            for _ in range(20):
                stranger.sendto(os.urandom(40), ("127.0.0.1", port))
            stranger.sendto(forged, ("127.0.0.1", port))
            await asyncio.sleep(0.2)
            assert ap.link_status().bound_peer is None and ap.latest_state() is None
            assert ap.link_status().unbound_frames >= 1  # the forged ATTITUDE, dropped
            emu = VehicleEmulator(QuadrotorPlant(QP), targets=[("127.0.0.1", port)], heartbeat_hz=4.0)
            await emu.start()
            try:
                await wait_for(lambda: ap.status().link_ok and ap.latest_state() is not None, 3.0, "link")
                assert ap.link_status().bound_peer == emu.address
                for k in range(200):
                    stranger.sendto(os.urandom(30), ("127.0.0.1", port))
                    stranger.sendto(forged, ("127.0.0.1", port))
                    if k % 10 == 9:
                        await asyncio.sleep(0.002)  # paced: the kernel's receive buffer keeps all
                await wait_for(lambda: ap.link_status().stranger_datagrams == 400, 3.0, "400 counted")
                assert ap.link_status().bound_peer == emu.address
                assert abs(ap.latest_state().attitude_rad[0]) < 0.1  # never the forged 3 rad
                await ap.set_mode(FlightMode.HOLD)  # commands still reach the autopilot
                assert emu.fc.mode.name == "HOLD"
                with pytest.raises(BlockingIOError):
                    stranger.recvfrom(2048)  # the companion never answered the stranger
            finally:
                await emu.stop()
        finally:
            stranger.close()
            await ap.close()

    run(main())


def test_an_unsigned_udpin_link_stays_bound_through_a_link_loss() -> None:
    """During an outage a stranger's forged heartbeat (the autopilot's ids) must not take the
    link: unsigned, the address is the autopilot's only credential."""

    async def main() -> None:
        port = free_port()
        ap = MavlinkAutopilot(MavlinkConfig(url=f"udpin:127.0.0.1:{port}"))
        await ap.open()
        emu = VehicleEmulator(QuadrotorPlant(QP), targets=[("127.0.0.1", port)], heartbeat_hz=10.0)
        await emu.start()
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        hb = packer()
        try:
            await wait_for(lambda: ap.status().link_ok, 3.0, "link")
            emu.go_silent(2.0)
            await wait_for(lambda: not ap.status().link_ok, 3.0, "link loss")
            for _ in range(10):
                forged = bytes(hb.heartbeat_encode(2, 12, 0, 1 << 16, 3).pack(hb))
                stranger.sendto(forged, ("127.0.0.1", port))
                await asyncio.sleep(0.01)
            await wait_for(lambda: ap.link_status().stranger_datagrams == 10, 2.0, "strangers counted")
            assert ap.link_status().bound_peer == emu.address and not ap.status().link_ok
            await wait_for(lambda: ap.status().link_ok, 3.0, "the autopilot back")
            assert ap.link_status().bound_peer == emu.address
        finally:
            stranger.close()
            await ap.close()
            await emu.stop()

    run(main())


# ---------------------------------------------------------------- plausibility
class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def offline(clock: Clock, **cfg: Any) -> MavlinkAutopilot:
    return MavlinkAutopilot(MavlinkConfig(url="udpout:127.0.0.1:9", **cfg), clock=clock)


def feed(ap: MavlinkAutopilot, *msgs: Any) -> None:
    p = packer()
    for m in msgs:
        ap.receive_bytes(bytes(m.pack(p)))


def test_a_physically_consistent_flight_passes_the_gate_untouched() -> None:
    """250 Hz samples of a vigorous manoeuvre (2 rad/s roll swings, 3 m/s, 8 m/s^2)."""
    clock = Clock()
    ap = offline(clock)
    p = packer()
    for k in range(1000):
        t = k * 0.004
        clock.t = 100.0 + t
        roll = 0.5 * math.sin(4.0 * t)
        x = 3.0 * t + 0.125 * math.sin(8.0 * t)  # accel up to 8 m/s^2
        vx = 3.0 + math.cos(8.0 * t)
        feed(ap, p.attitude_encode(4 * k, roll, 0.0, 0.0, 2.0 * math.cos(4.0 * t), 0.0, 0.0),
             p.local_position_ned_encode(4 * k, x, 0.0, -2.0, vx, 0.0, 0.0))
    st = ap.link_status()
    assert st.implausible == 0, st.last_implausible
    s = ap.latest_state()
    assert s is not None and s.position_m[0] == pytest.approx(x, abs=1e-4)


def test_forged_roll_and_position_offset_are_refused_and_counted() -> None:
    clock = Clock()
    ap = offline(clock)
    p = packer()
    feed(ap, p.attitude_encode(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
         p.local_position_ned_encode(0, 1.0, 0.0, -2.0, 0.0, 0.0, 0.0))
    good = ap.latest_state()
    for k in range(1, 6):
        clock.t += 0.004
        feed(ap, p.attitude_encode(k, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0))  # roll 3 rad, from the autopilot's ids
    assert ap.latest_state() == good
    st = ap.link_status()
    assert st.implausible == 5 and st.implausible_attitude == 5 and st.implausible_run == 5
    assert "roll" in st.last_implausible
    clock.t += 0.004
    feed(ap, p.local_position_ned_encode(6, 1.5, 0.0, -2.0, 0.0, 0.0, 0.0))  # +0.5 m
    assert ap.latest_state() == good and ap.link_status().implausible_position == 1
    clock.t += 0.004
    feed(ap, p.attitude_encode(7, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0))  # the genuine stream goes on
    s = ap.latest_state()
    assert s is not None and s.attitude_rad[0] == pytest.approx(0.01, abs=1e-6)
    assert ap.link_status().implausible_run == 0 and ap.link_status().implausible == 6
    assert ap.health().error_counts["implausible"] == 6
    # rates beyond what the vehicle can do, a velocity jump, a speed no multirotor reaches
    clock.t += 0.004
    feed(ap, p.attitude_encode(8, 0.01, 0.0, 0.0, 20.0, 0.0, 0.0),
         p.local_position_ned_encode(8, 1.0, 0.0, -2.0, 5.0, 0.0, 0.0),
         p.local_position_ned_encode(9, 1.0, 0.0, -2.0, 0.0, 40.0, 0.0))
    assert ap.link_status().implausible == 9
    # after a real outage the resumed stream is believed again (the bounds grow with dt)
    clock.t += 2.0
    feed(ap, p.local_position_ned_encode(2050, 2.0, 0.5, -2.5, 0.5, 0.0, 0.0))  # stamped 2 s on
    s = ap.latest_state()
    assert s is not None and s.position_m == pytest.approx((2.0, -0.5, 2.5), abs=1e-6)


def test_odometry_and_quaternion_samples_pass_the_same_gate() -> None:
    clock = Clock()
    ap = offline(clock)
    p = packer()
    nan = float("nan")
    cov = [nan] + [0.0] * 20
    feed(ap, p.attitude_quaternion_encode(0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
         p.odometry_encode(0, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED, 1.0, 0.0, -2.0,
                           [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, cov, cov))
    good = ap.latest_state()
    clock.t += 0.004
    c, s_ = math.cos(1.5), math.sin(1.5)  # roll 3 rad as a quaternion
    feed(ap, p.attitude_quaternion_encode(1, c, s_, 0.0, 0.0, 0.0, 0.0, 0.0),
         p.odometry_encode(1, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED, 1.5, 0.0, -2.0,
                           [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, cov, cov))
    assert ap.latest_state() == good and ap.link_status().implausible == 2


def test_the_gate_limits_come_from_the_profile_and_are_checked() -> None:
    profile = load_app_profile(CONFIG_DIR / "app" / "sim-wire.yaml",
                               ["safety.telemetry.max_rate_rad_s=3.0",
                                "safety.telemetry.position_margin_m=0.02"])
    devices = build_devices(profile, wire=True)
    ap = devices.autopilot
    assert isinstance(ap, MavlinkAutopilot)
    assert ap.config.plausibility.max_rate_rad_s == 3.0 and ap.config.plausibility.position_margin_m == 0.02
    with pytest.raises(DriverConfigError, match=r"autopilot\.plausibility\.max_speed_m_s"):
        MavlinkAutopilot(MavlinkConfig(url="udpout:127.0.0.1:9",
                                       plausibility=PlausibilityLimits(max_speed_m_s=-1.0)))
    from companion.profiles.profile import ProfileError
    with pytest.raises(ProfileError, match=r"safety\.telemetry\.max_rate_rad_s"):
        load_app_profile(CONFIG_DIR / "app" / "sim-wire.yaml", ["safety.telemetry.max_rate_rad_s=0"])


def test_the_gate_alone_counts_runs_and_recovers() -> None:
    g = PlausibilityGate(PlausibilityLimits())
    assert g.check_attitude(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) == ""
    assert g.check_attitude(0.004, (0.0, 0.0, math.pi - 0.001), (0.0, 0.0, 0.0)) != ""
    assert g.run == 1
    # yaw across +-pi is a small step, not a jump
    assert g.check_attitude(0.004, (0.0, 0.0, 0.01), (0.0, 0.0, 0.0)) == "" and g.run == 0
    g2 = PlausibilityGate(PlausibilityLimits())
    g2.check_attitude(0.0, (0.0, 0.0, math.pi - 0.01), (0.0, 0.0, 0.0))
    assert g2.check_attitude(0.004, (0.0, 0.0, -math.pi + 0.01), (0.0, 0.0, 0.0)) == ""


def test_the_arm_reaction_on_the_body_is_a_plausible_angular_acceleration() -> None:
    """A quick retract from the wall (the arm folding at joint 1's torque limit) pitches the
    body at ~480 rad/s^2: body rate 1 up 1.9 rad/s between two 250 Hz samples, measured in
    the forged-telemetry --wire flight, where the old bound (300 rad/s^2, the rotors' torque
    alone) refused three genuine samples. Believed; 3.9 rad/s in 4 ms (~980 rad/s^2) not."""
    g = PlausibilityGate(PlausibilityLimits())
    assert g.check_attitude(0.0, (0.0, 0.05, 0.0), (0.0, 0.2, 0.0)) == ""
    assert g.check_attitude(0.004, (0.0, 0.058, 0.0), (0.0, 2.1, 0.0)) == ""
    assert g.check_attitude(0.008, (0.0, 0.07, 0.0), (0.0, 6.0, 0.0)).startswith("body rate 1 jumped")
    assert g.rejected == 1


# ---------------------------------------------------------------- signing, both ends
def _key_file(tmp_path: Path, key: bytes, name: str = "mavlink.key") -> str:
    p = tmp_path / name
    p.write_bytes(key.hex().encode())
    return str(p)


def test_signing_end_to_end_refuses_unsigned_wrong_key_and_replayed_frames(tmp_path: Path) -> None:
    """Driver and emulator share a key over real loopback UDP. A stranger sends the
    emulator an unsigned arm, a wrong-key arm and a replay of a genuine signed frame; the
    emulator's own socket carries the same three kinds of forged ATTITUDE to the driver.
    Every one is refused and counted by reason; the genuine link works throughout."""
    key = os.urandom(32)
    wrong = os.urandom(32)

    async def main() -> None:
        emu = VehicleEmulator(QuadrotorPlant(QP), signing_key=key, signing_required=True, heartbeat_hz=4.0)
        await emu.start()
        captured: list[bytes] = []
        writer = emu._mav.file
        write = writer.write

        def tap(buf: bytes | bytearray) -> None:  # what an eavesdropper on the link records
            captured.append(bytes(buf))
            write(buf)

        writer.write = tap
        ap = MavlinkAutopilot(MavlinkConfig(url=f"udpout:127.0.0.1:{emu.address[1]}",
                                            signing_key_file=_key_file(tmp_path, key)))
        await ap.open()
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            await wait_for(lambda: ap.status().link_ok and ap.latest_state() is not None, 3.0, "link")
            # to the emulator: an unsigned arm, a wrong-key arm, a replayed genuine frame
            arm = (1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            gcs = packer(255, 190)
            stranger.sendto(bytes(gcs.command_long_encode(*arm).pack(gcs)), emu.address)
            bad = packer(255, 190, key=wrong)
            stranger.sendto(bytes(bad.command_long_encode(*arm).pack(bad)), emu.address)
            good = packer(255, 190, key=key, link_id=7)
            genuine = bytes(good.param_request_read_encode(1, 1, b"MPC_THR_HOVER", -1).pack(good))
            stranger.sendto(genuine, emu.address)
            await asyncio.sleep(0.1)
            for _ in range(3):
                stranger.sendto(genuine, emu.address)  # replayed
            await asyncio.sleep(0.2)
            assert emu.signing_refused == {"unsigned": 1, "bad_signature": 1, "replayed": 3}
            assert not emu.fc.armed and emu.received.get("PARAM_REQUEST_READ", 0) == 1
            # to the driver, from the autopilot's own address and ids
            base = ap.link_status()
            emu.send_raw(bytes(packer().attitude_encode(0, 3.0, 0, 0, 0, 0, 0).pack(packer())))
            forger = packer(key=wrong)
            emu.send_raw(bytes(forger.attitude_encode(0, 3.0, 0, 0, 0, 0, 0).pack(forger)))
            atts = [b for b in captured if b[7:10] == mavlink.MAVLINK_MSG_ID_ATTITUDE.to_bytes(3, "little")]
            assert atts, "the emulator streams ATTITUDE"
            for _ in range(2):
                emu.send_raw(atts[0])  # an old genuine ATTITUDE, replayed
            await asyncio.sleep(0.2)
            st = ap.link_status()
            assert st.unsigned - base.unsigned == 1
            assert st.bad_signature - base.bad_signature == 1
            assert st.replayed - base.replayed == 2
            assert abs(ap.latest_state().attitude_rad[0]) < 0.1
            await ap.arm()  # the genuine, signed link still commands the autopilot
            assert emu.fc.armed
        finally:
            stranger.close()
            await ap.close()
            await emu.stop()

    run(main())


def test_wire_mode_signs_both_ends_with_the_profile_key(tmp_path: Path) -> None:
    key = os.urandom(32)
    path = _key_file(tmp_path, key)
    profile = load_app_profile(CONFIG_DIR / "app" / "sim-wire.yaml",
                               [f"devices.autopilot.signing_key_file={path}"])
    devices = build_devices(profile, wire=True)
    emu = devices.emulators["autopilot"]
    assert emu._mav.signing.secret_key == key and emu._mav.required
    assert isinstance(devices.autopilot, MavlinkAutopilot)
    assert devices.autopilot._mav.signing.secret_key == key
    assert "signed" in devices.description["autopilot"]
    bad = load_app_profile(CONFIG_DIR / "app" / "sim-wire.yaml",
                           [f"devices.autopilot.signing_key_file={tmp_path / 'missing.key'}"])
    with pytest.raises(DriverConfigError, match=r"devices\.autopilot\.signing_key_file"):
        build_devices(bad, wire=True)


def test_a_signed_wire_link_flies_in_lockstep_and_refuses_a_forged_frame(tmp_path: Path) -> None:
    """--wire with a key, stepped on the world's clock (no wall-clock timing): the driver
    hears the signed emulator, arms it over the signed link, and an unsigned forged
    ATTITUDE sent from the emulator's socket in between is refused."""
    key = os.urandom(32)
    profile = load_app_profile(CONFIG_DIR / "app" / "sim-wire.yaml",
                               [f"devices.autopilot.signing_key_file={_key_file(tmp_path, key)}"])
    devices = build_devices(profile, wire=True)
    ap, emu, step = devices.autopilot, devices.emulators["autopilot"], devices.physics_step
    assert isinstance(ap, MavlinkAutopilot) and step is not None
    # heartbeats at 10 Hz of simulated time: the driver waits for the armed bit on the wall
    # clock (mode_confirm_timeout_s), and a loaded machine steps the world slower than that
    emu.heartbeat_period_s = 0.1

    async def main() -> None:
        for start in devices.start:
            await start()
        await ap.open()
        try:
            for _ in range(3000):  # 3 s of simulated time at most
                step(0.001)
                await asyncio.sleep(0)
                if ap.status().link_ok and ap.latest_state() is not None:
                    break
            assert ap.status().link_ok and ap.latest_state() is not None
            forged = packer()
            emu.send_raw(bytes(forged.attitude_encode(0, 3.0, 0, 0, 0, 0, 0).pack(forged)))
            arming = asyncio.ensure_future(ap.arm())
            for _ in range(3000):
                step(0.001)
                await asyncio.sleep(0)
                if arming.done():
                    break
            await arming
            assert emu.fc.armed and ap.status().armed
            st = ap.link_status()
            assert st.unsigned == 1 and st.bad_signature == 0 and st.replayed == 0
            assert st.implausible == 0, st.last_implausible  # the genuine stream, all believed
            assert emu.signing_refused == {"unsigned": 0, "bad_signature": 0, "replayed": 0}
            assert emu._mav.signing.goodsig_count > 0 and ap._mav.signing.goodsig_count > 0
            assert abs(ap.latest_state().attitude_rad[0]) < 0.1
        finally:
            await ap.close()
            for stop in devices.stop:
                await stop()

    run(main())


# ---------------------------------------------------------------- last commanded
def test_the_driver_records_what_it_last_asked_for() -> None:
    async def main() -> None:
        emu = VehicleEmulator(QuadrotorPlant(QP), heartbeat_hz=10.0)
        await emu.start()
        ap = MavlinkAutopilot(MavlinkConfig(url=f"udpout:127.0.0.1:{emu.address[1]}"))
        await ap.open()
        try:
            await wait_for(lambda: ap.status().link_ok, 3.0, "link")
            assert ap.last_commanded().armed is None and ap.last_commanded().mode is None
            await ap.arm()
            c = ap.last_commanded()
            assert c.armed is True and c.mode is None
            await ap.set_mode(FlightMode.HOLD)
            c2 = ap.last_commanded()
            assert c2.mode is FlightMode.HOLD and c2.modes_ok == {FlightMode.HOLD} and c2.seq > c.seq
            emu.pilot_takeover(FlightMode.MANUAL)  # the pilot's switch: the record stays
            await wait_for(lambda: ap.status().mode is FlightMode.MANUAL, 2.0, "manual")
            assert ap.last_commanded().mode is FlightMode.HOLD
            await ap.disarm()
            assert ap.last_commanded().armed is False
        finally:
            await ap.close()
            await emu.stop()

    run(main())


# ---------------------------------------------------------------- supervisor rules
def sample(t: float, **changes: Any) -> HealthSample:
    k = round(t * 1000)
    h = HealthSample(
        t_s=t, link_ok=True, telemetry_seq=k, armed=True, mode=FlightMode.OFFBOARD,
        commanding_platform=True, battery_v=16.0, position_m=(1.0, 0.0, 2.0), force_seq=k,
        force_n=3.0, arm_active=False, joint_reply_age_s=(0.001,) * 3, joint_error_code=(0, 0, 0),
        joint_temperature_c=(40.0,) * 3, arm_missed_periods=0,
        telemetry_implausible=0, telemetry_implausible_run=0, commanded_armed=True,
        commanded_modes=frozenset({FlightMode.OFFBOARD}), commanded_seq=3,
    )
    return dataclasses.replace(h, **changes)


def supervisor(**cfg: Any) -> SafetySupervisor:
    return SafetySupervisor(SafetyCfg(**cfg), (80.0,) * 3, on_stop="land")


def test_a_run_of_implausible_states_is_a_fault_that_stops_the_platform() -> None:
    sup = supervisor()
    assert sup.check(sample(0.0, telemetry_implausible=3, telemetry_implausible_run=3)) == []
    (r,) = sup.check(sample(0.001, telemetry_implausible=5, telemetry_implausible_run=5))
    assert r.fault is Fault.TELEMETRY_IMPLAUSIBLE and r.stop_platform and r.platform is PlatformAction.HOLD
    assert "5 implausible" in r.reason


def test_interleaved_implausible_states_are_a_fault_by_their_count_in_a_window() -> None:
    sup = supervisor()
    out = []
    for k in range(100):  # every other sample forged: never a run of 2
        out += sup.check(sample(k * 0.004, telemetry_implausible=k // 2, telemetry_implausible_run=k % 2))
    assert [r.fault for r in out] == [Fault.TELEMETRY_IMPLAUSIBLE]
    assert out[0].t_s < 0.5 and "within 0.5 s" in out[0].reason
    quiet = supervisor()  # a few isolated refusals (noise) are no fault
    assert [r for k in range(1000)
            for r in quiet.check(sample(k * 0.004, telemetry_implausible=k // 100))] == []


def test_a_disarm_in_flight_the_companion_did_not_ask_for_is_unexpected_disarm() -> None:
    sup = supervisor()
    seq = [sample(0.0, position_m=(0.0, 0.0, 0.0)), sample(1.0, position_m=(0.0, 0.0, 2.0))]
    assert [r for h in seq for r in sup.check(h)] == []
    (r,) = sup.check(sample(1.5, armed=False, mode=FlightMode.OFFBOARD, position_m=(0.0, 0.0, 1.0)))
    assert r.fault is Fault.UNEXPECTED_DISARM and r.platform is PlatformAction.PILOT and r.stop_platform


def test_an_expected_disarm_is_no_fault() -> None:
    # a landing the companion asked for, then the auto-disarm on the ground
    sup = supervisor()
    land = frozenset({FlightMode.LAND})
    hs = [sample(0.0, position_m=(0, 0, 0)), sample(1.0, position_m=(0, 0, 2)),
          sample(2.0, mode=FlightMode.LAND, commanded_modes=land, commanded_seq=4, position_m=(0, 0, 0)),
          sample(3.0, armed=False, mode=FlightMode.LAND, commanded_modes=land, commanded_seq=4)]
    assert [r for h in hs for r in sup.check(h)] == []
    # the autopilot's auto-disarm before take-off (never airborne)
    sup2 = supervisor()
    hs2 = [sample(0.0, position_m=(0, 0, 0), mode=FlightMode.HOLD),
           sample(5.0, armed=False, position_m=(0, 0, 0))]
    assert [r for h in hs2 for r in sup2.check(h)] == []
    # the companion disarmed
    sup3 = supervisor()
    hs3 = [sample(0.0, position_m=(0, 0, 0)), sample(1.0, position_m=(0, 0, 2)),
           sample(2.0, armed=False, commanded_armed=False)]
    assert [r for h in hs3 for r in sup3.check(h)] == []


def test_a_mode_the_companion_did_not_ask_for_is_a_takeover_even_when_not_flying_it() -> None:
    hold = frozenset({FlightMode.HOLD})
    sup = supervisor()
    hs = [sample(0.0, mode=FlightMode.OFFBOARD, commanded_modes=hold, commanded_seq=5,
                 commanding_platform=False),  # asked, not shown yet: no fault
          sample(0.5, mode=FlightMode.HOLD, commanded_modes=hold, commanded_seq=5, commanding_platform=False)]
    assert [r for h in hs for r in sup.check(h)] == []
    (r,) = sup.check(sample(1.0, mode=FlightMode.MANUAL, commanded_modes=hold, commanded_seq=5,
                            commanding_platform=False))
    assert r.fault is Fault.PILOT_TAKEOVER and r.platform is PlatformAction.PILOT
    assert "manual" in r.reason and "hold" in r.reason
    # PX4 take-off: AUTO.TAKEOFF (UNKNOWN) then AUTO.LOITER (HOLD), both as asked
    sup2 = supervisor()
    ok = frozenset({FlightMode.UNKNOWN, FlightMode.HOLD})
    hs2 = [sample(t, mode=m, commanded_modes=ok, commanded_seq=2, commanding_platform=False)
           for t, m in ((0.0, FlightMode.MANUAL), (1.0, FlightMode.UNKNOWN), (4.0, FlightMode.HOLD))]
    assert [r for h in hs2 for r in sup2.check(h)] == []


def test_without_the_optional_fields_the_new_rules_stay_off() -> None:
    sup = supervisor()
    bare = dict(telemetry_implausible=None, telemetry_implausible_run=None, commanded_armed=None,
                commanded_modes=None, commanded_seq=None)
    hs = [sample(0.0, position_m=(0, 0, 0), **bare), sample(1.0, position_m=(0, 0, 2), **bare),
          sample(2.0, armed=False, **bare)]
    assert [r for h in hs for r in sup.check(h)] == []
