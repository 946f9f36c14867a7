"""MavlinkAutopilot on the wire: ground station, link loss, signing, ArduPilot refusal,
faulty bytes, config errors, transports. Loopback (127.0.0.1) and ephemeral ports only."""

from __future__ import annotations

import asyncio
import json
import math
import os
import sys
import textwrap
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from companion.drivers.base import (
    AttitudeSetpoint,
    CommandRejectedError,
    CommandTimeoutError,
    DriverConfigError,
    FlightMode,
    MocapPose,
    UnsupportedCommandError,
)
from companion.drivers.mavlink import MavlinkAutopilot, MavlinkConfig
from companion.sim.quadrotor import QuadrotorParams, QuadrotorPlant
from companion.sim.vehicle_emulator import VehicleEmulator

QP = QuadrotorParams()
WEIGHT_N = QP.mass_kg * QP.gravity_m_s2


async def wait_for(pred: Callable[[], bool], timeout_s: float, what: str) -> float:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.005)
    return time.monotonic() - t0


@asynccontextmanager
async def rig(flavour: str = "px4", emu_kw: dict[str, Any] | None = None,
              **cfg: Any) -> AsyncIterator[tuple[VehicleEmulator, MavlinkAutopilot]]:
    emu = VehicleEmulator(QuadrotorPlant(QP), flavour=flavour, **(emu_kw or {}))
    await emu.start()
    cfg.setdefault("url", f"udpout:127.0.0.1:{emu.address[1]}")
    ap = MavlinkAutopilot(MavlinkConfig(flavour=flavour, mass_kg=QP.mass_kg, **cfg))
    await ap.open()
    try:
        yield emu, ap
    finally:
        await ap.close()
        await emu.stop()


def run(coro: Any, timeout_s: float = 30.0) -> Any:
    async def main() -> Any:
        return await asyncio.wait_for(coro, timeout_s)
    return asyncio.run(main())


# ---- ground station in a separate process ------------------------------------------------

GCS_SCRIPT = textwrap.dedent("""
    import json, os, sys, time
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil
    port = int(sys.argv[1])
    m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                   source_component=190)
    out = {}
    def beat():
        m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                             0, 0, 0)
    def wait(pred, timeout=5.0, **kw):
        t0 = time.time()
        while time.time() - t0 < timeout:
            beat()
            msg = m.recv_match(blocking=True, timeout=0.2, **kw)
            if msg is not None and pred(msg):
                return msg
        return None
    hb = wait(lambda x: x.get_srcSystem() == 1, type="HEARTBEAT")
    out["heartbeat"] = hb is not None and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
    out["initial_custom_mode"] = hb.custom_mode if hb else None
    att = wait(lambda x: True, type="ATTITUDE")
    out["attitude"] = att is not None
    m.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0,
                            mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3, 0, 0, 0, 0)
    ack = wait(lambda x: x.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE, type="COMMAND_ACK")
    out["ack_result"] = ack.result if ack else None
    want = (4 << 16) | (3 << 24)
    hb2 = wait(lambda x: x.get_srcSystem() == 1 and x.custom_mode == want, type="HEARTBEAT")
    out["new_mode_seen"] = hb2 is not None
    print(json.dumps(out))
""")


def test_ground_station_process_sees_vehicle_and_switches_mode(tmp_path: Path) -> None:
    script = tmp_path / "gcs.py"
    script.write_text(GCS_SCRIPT)

    async def main() -> dict[str, Any]:
        emu = VehicleEmulator(QuadrotorPlant(QP))
        await emu.start()
        try:
            proc = await asyncio.create_subprocess_exec(
                sys.executable, str(script), str(emu.address[1]),
                stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
            out, err = await asyncio.wait_for(proc.communicate(), 25.0)
            assert proc.returncode == 0, err.decode()
            result: dict[str, Any] = json.loads(out.decode().strip().splitlines()[-1])
            result["emulator_mode"] = emu.fc.mode.name
            return result
        finally:
            await emu.stop()

    r = run(main())
    assert r["heartbeat"] and r["attitude"]
    assert r["initial_custom_mode"] == 1 << 16  # PX4 MANUAL
    assert r["ack_result"] == mavlink.MAV_RESULT_ACCEPTED
    assert r["new_mode_seen"] and r["emulator_mode"] == "HOLD"


# ---- link loss --------------------------------------------------------------------------


def test_link_loss_detected_within_timeout_and_recovers() -> None:
    async def main() -> tuple[float, float, int]:
        async with rig() as (emu, ap):
            await wait_for(lambda: ap.status().link_ok, 3.0, "link")
            await asyncio.sleep(1.1)  # let a heartbeat pass so silence starts mid-period
            emu.go_silent(2.0)
            t_silence = time.monotonic()
            detect = await wait_for(lambda: not ap.status().link_ok, 3.0, "link loss")
            assert not ap.health().connected
            recover_abs = await wait_for(lambda: ap.status().link_ok, 4.0, "recovery")
            recover = (time.monotonic() - t_silence) - 2.0
            assert recover_abs > 0
            seq = ap.latest_state().seq
            await asyncio.sleep(0.2)
            assert ap.latest_state().seq > seq  # telemetry flows again
            return detect, recover, ap.health().error_counts.get("link_loss", 0)

    detect, recover, losses = run(main())
    assert detect <= 1.5, f"link loss reported {detect:.3f} s after silence"
    assert recover <= 1.1, f"recovered {recover:.3f} s after the emulator resumed"
    assert losses == 1


def test_heartbeat_withheld_when_app_unhealthy() -> None:
    healthy = {"ok": False}

    async def main() -> tuple[int, int, int]:
        emu = VehicleEmulator(QuadrotorPlant(QP))
        await emu.start()
        ap = MavlinkAutopilot(MavlinkConfig(url=f"udpout:127.0.0.1:{emu.address[1]}",
                                            heartbeat_rate_hz=10.0),
                              healthy=lambda: healthy["ok"])
        await ap.open()
        try:
            await asyncio.sleep(0.5)
            before = emu.received.get("HEARTBEAT", 0)
            healthy["ok"] = True
            await asyncio.sleep(0.5)
            return before, emu.received.get("HEARTBEAT", 0), ap.health().error_counts["app_unhealthy"]
        finally:
            await ap.close()
            await emu.stop()

    before, after, withheld = run(main())
    assert before == 0 and after >= 3 and withheld >= 3


# ---- signing ----------------------------------------------------------------------------


def _key_file(tmp_path: Path, key: bytes) -> str:
    p = tmp_path / "mavlink.key"
    p.write_bytes(key)
    return str(p)


def test_signed_link_accepted(tmp_path: Path) -> None:
    key = os.urandom(32)

    async def main() -> None:
        async with rig(emu_kw={"signing_key": key, "signing_required": True},
                       signing_key_file=_key_file(tmp_path, key)) as (emu, ap):
            await wait_for(lambda: ap.latest_state() is not None and ap.status().link_ok, 3.0, "link")
            await ap.arm()
            assert ap.status().armed
            assert emu.stats.get("signature", 0) == 0
            assert ap.health().error_counts.get("signature", 0) == 0
            assert emu._mav.signing.goodsig_count > 0 and ap._mav.signing.goodsig_count > 0

    run(main())


def test_unsigned_refused_when_signing_required(tmp_path: Path) -> None:
    key = os.urandom(32)

    async def main() -> None:
        # unsigned driver -> emulator requiring signatures: every command is dropped
        async with rig(emu_kw={"signing_key": key, "signing_required": True},
                       command_timeout_s=0.2, command_retries=1) as (emu, ap):
            await wait_for(lambda: ap.status().link_ok, 3.0, "link")  # we still hear it
            with pytest.raises(CommandTimeoutError):
                await ap.arm()
            assert emu.stats.get("signature", 0) >= 2 and not emu.fc.armed
        # signing driver -> unsigned emulator: nothing it says is accepted
        async with rig(signing_key_file=_key_file(tmp_path, key)) as (emu, ap):
            await asyncio.sleep(1.2)
            assert not ap.status().link_ok and ap.latest_state() is None
            assert ap.health().error_counts["signature"] > 10

    run(main())


def test_signing_key_file_errors_name_the_field(tmp_path: Path) -> None:
    with pytest.raises(DriverConfigError) as e:
        MavlinkAutopilot(MavlinkConfig(url="udpout:127.0.0.1:9", signing_key_file=str(tmp_path / "nope")),
                         field_prefix="vehicle.autopilot")
    assert e.value.field_path == "vehicle.autopilot.signing_key_file"
    with pytest.raises(DriverConfigError) as e:
        MavlinkAutopilot(MavlinkConfig(url="udpout:127.0.0.1:9",
                                       signing_key_file=_key_file(tmp_path, b"short")))
    assert e.value.field_path == "autopilot.signing_key_file"
    hexkey = tmp_path / "hex.key"
    hexkey.write_text(os.urandom(32).hex() + "\n")
    MavlinkAutopilot(MavlinkConfig(url="udpout:127.0.0.1:9", signing_key_file=str(hexkey)))


# ---- ArduPilot GUID_OPTIONS -------------------------------------------------------------


def test_ardupilot_refuses_offboard_when_thrust_would_be_climb_rate() -> None:
    async def main() -> None:
        async with rig("ardupilot", emu_kw={"guid_options": 0}) as (emu, ap):
            await wait_for(lambda: ap.status().link_ok, 3.0, "link")
            with pytest.raises(UnsupportedCommandError, match="GUID_OPTIONS"):
                await ap.set_mode(FlightMode.OFFBOARD)
            assert emu.fc.mode.name != "OFFBOARD"
            # never raised from the control loop: not sent, counted
            ap.send_attitude_target(AttitudeSetpoint(0.0, WEIGHT_N, (0.0, 0.0, 0.0)))
            assert ap.health().error_counts["refused_setpoint"] == 1
            assert "climb rate" in ap.health().detail
            await asyncio.sleep(0.1)
            assert emu.received.get("SET_ATTITUDE_TARGET", 0) == 0
        async with rig("ardupilot", emu_kw={"guid_options": 8 | 1}) as (emu, ap):
            await wait_for(lambda: ap.status().link_ok, 3.0, "link")
            await ap.set_mode(FlightMode.OFFBOARD)
            assert ap.mode_name() == "GUIDED" and ap.params["GUID_OPTIONS"] == 9.0
            ap.send_attitude_target(AttitudeSetpoint(0.0, WEIGHT_N, (0.0, 0.0, 0.1)))
            await wait_for(lambda: emu.received.get("SET_ATTITUDE_TARGET", 0) > 0, 1.0, "setpoint")
            assert emu.stats.get("setpoint_bad_quaternion", 0) == 0
            assert emu.last_setpoint_normalised == pytest.approx(0.5, abs=1e-3)

    run(main())


def test_ardupilot_guided_nogps_mode_number() -> None:
    async def main() -> None:
        async with rig("ardupilot", ardupilot_guided_nogps=True) as (emu, ap):
            await wait_for(lambda: ap.status().link_ok, 3.0, "link")
            await ap.set_mode(FlightMode.OFFBOARD)
            assert emu.custom_mode() == 20 and ap.mode_name() == "GUIDED_NOGPS"

    run(main())


# ---- setpoint and mocap encoding over the wire ------------------------------------------


def test_attitude_setpoint_and_mocap_reach_the_autopilot_in_its_frames() -> None:
    async def main() -> None:
        async with rig(emu_kw={"hover_thrust_normalised": 0.5}) as (emu, ap):
            await wait_for(lambda: ap.status().link_ok, 3.0, "link")
            ap.send_attitude_target(AttitudeSetpoint(0.0, WEIGHT_N, (0.1, 0.2, 0.3)))
            await wait_for(lambda: emu.fc._att_sp is not None, 1.0, "setpoint")
            sp = emu.fc._att_sp
            assert sp is not None
            assert sp.attitude_rad == pytest.approx((0.1, 0.2, 0.3), abs=1e-6)
            # driver map uses g = 9.80665, the emulator (plant) 9.8
            assert sp.thrust_n == pytest.approx(WEIGHT_N * 9.8 / 9.80665, rel=1e-6)
            ap.send_mocap_pose(MocapPose(12.5, (1.0, 2.0, 3.0), (0.0, 0.1, 0.5)))
            await wait_for(lambda: emu.last_mocap is not None, 1.0, "mocap")
            m = emu.last_mocap
            assert m.get_type() == "VISION_POSITION_ESTIMATE"
            assert (m.x, m.y, m.z) == pytest.approx((1.0, -2.0, -3.0))
            assert (m.roll, m.pitch, m.yaw) == pytest.approx((0.0, -0.1, -0.5), abs=1e-6)
            assert m.usec == 12_500_000

    run(main())


def test_telemetry_and_status_text_iterators() -> None:
    async def main() -> None:
        async with rig(emu_kw={"heartbeat_hz": 4.0}) as (emu, ap):
            await wait_for(lambda: ap.status().link_ok, 3.0, "link")
            seqs: list[int] = []
            async for s in ap.telemetry():
                seqs.append(s.seq)
                if len(seqs) == 5:
                    break
            assert seqs == sorted(seqs) and len(set(seqs)) == 5
            # the driver's SET_MESSAGE_INTERVAL requests reached the autopilot
            await wait_for(lambda: emu.stream_intervals_s[mavlink.MAVLINK_MSG_ID_ATTITUDE] == 0.01,
                           2.0, "ATTITUDE at 100 Hz")
            assert emu.stream_intervals_s[mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION] is None
            assert emu.stream_intervals_s[mavlink.MAVLINK_MSG_ID_SYS_STATUS] == 0.5

            async def first_text() -> str:
                async for t in ap.status_texts():
                    return t.text
                return ""

            task = asyncio.create_task(first_text())
            await asyncio.sleep(0.05)
            await ap.set_mode(FlightMode.HOLD)
            await ap.arm()
            assert "Mode HOLD" in await asyncio.wait_for(task, 2.0)
            assert ap.status().status_text in ("Armed", "Mode HOLD")

    run(main())


def test_thrust_map_refits_hover_while_hovering() -> None:
    """True hover thrust 0.6, configured 0.5: a hover loop with integral action holds the
    vehicle near 1 m, and the driver's refit (tau 1 s) moves its estimate to about 0.6."""

    async def main() -> tuple[float, float]:
        async with rig(emu_kw={"hover_thrust_normalised": 0.6, "heartbeat_hz": 4.0},
                       thrust_adapt_tau_s=1.0) as (_emu, ap):
            await wait_for(lambda: ap.latest_state() is not None, 3.0, "state")
            integ = [0.0]

            async def control_loop() -> None:  # the app's platform loop stand-in, 50 Hz
                while True:
                    s = ap.latest_state()
                    assert s is not None
                    err = 1.0 - s.position_m[2]
                    if ap.status().armed and s.position_m[2] > 0.2:  # no wind-up on the ground
                        integ[0] += 0.02 * 0.3 * err
                    thrust = WEIGHT_N * (1.0 + integ[0]) + QP.mass_kg * (4.0 * err - 4.0 * s.velocity_m_s[2])
                    ap.send_attitude_target(AttitudeSetpoint(time.monotonic(), thrust, (0.0, 0.0, 0.0)))
                    await asyncio.sleep(0.02)

            task = asyncio.create_task(control_loop())
            try:
                await asyncio.sleep(1.2)
                await ap.set_mode(FlightMode.OFFBOARD)
                await ap.arm()
                await asyncio.sleep(7.0)
                assert ap.status().mode is FlightMode.OFFBOARD
                z = ap.latest_state().position_m[2]
            finally:
                task.cancel()
            return ap.hover_thrust_normalised, z

    hover, z = run(main())
    assert abs(z - 1.0) < 0.3, z
    assert 0.57 < hover < 0.63, hover


# ---- faulty bytes -----------------------------------------------------------------------


def _packer() -> mavlink.MAVLink:
    class Sink:
        def write(self, _b: bytes) -> None:
            pass
    return mavlink.MAVLink(Sink(), srcSystem=1, srcComponent=1)


def _frames() -> list[bytes]:
    p = _packer()
    return [
        p.heartbeat_encode(2, 12, 1, 1 << 16, 3).pack(p),
        p.attitude_encode(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(p),
        p.local_position_ned_encode(10, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0).pack(p),
    ]


def _offline_driver() -> MavlinkAutopilot:
    return MavlinkAutopilot(MavlinkConfig(url="udpout:127.0.0.1:9"))


def test_bad_crc_unknown_id_truncated_and_garbage_are_counted() -> None:
    ap = _offline_driver()
    hb, att, pos = _frames()
    bad = bytearray(att)
    bad[-1] ^= 0xFF
    assert ap.receive_bytes(bytes(bad)) == 0
    unknown = bytes([0xFD, 2, 0, 0, 0, 1, 1, 0xEE, 0xEE, 0x0E, 1, 2, 0, 0])
    assert ap.receive_bytes(unknown) == 0
    assert ap.receive_bytes(pos[: len(pos) // 2]) == 0
    assert ap.receive_bytes(b"\x01\x02garbage") == 0
    counts = ap.health().error_counts
    assert counts["crc"] == 1 and counts["unknown_id"] == 1
    assert counts["truncated"] == 1 and counts["decode"] >= 1
    assert ap.receive_bytes(b"junk" + hb + att + pos) == 3
    s = ap.latest_state()
    assert s is not None and s.position_m == pytest.approx((1.0, -2.0, 3.0))
    assert s.attitude_rad == pytest.approx((0.1, -0.2, -0.3))
    assert ap.status().mode is FlightMode.MANUAL


def test_stream_transport_reassembles_split_frames() -> None:
    ap = _offline_driver()
    data = b"".join(_frames())
    n = 0
    for i in range(0, len(data), 7):
        n += ap.receive_bytes(data[i:i + 7], datagram=False)
    assert n == 3 and ap.health().errors == 0 and ap.latest_state() is not None


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=300), st.booleans())
def test_random_bytes_never_raise_and_parser_recovers(data: bytes, datagram: bool) -> None:
    ap = _offline_driver()
    ap.receive_bytes(data, datagram=datagram)
    if datagram:  # the next datagram starts clean
        assert ap.receive_bytes(b"".join(_frames())) == 3
        assert ap.latest_state() is not None


def test_garbage_on_the_live_link_is_counted_not_fatal() -> None:
    async def main() -> None:
        async with rig() as (emu, ap):
            await wait_for(lambda: ap.status().link_ok, 3.0, "link")
            for _ in range(20):
                emu.send_raw(os.urandom(40))
            emu.send_raw(_frames()[1][:10])
            await asyncio.sleep(0.3)
            h = ap.health()
            assert h.errors >= 20 and h.connected
            seq = ap.latest_state().seq
            await asyncio.sleep(0.1)
            assert ap.latest_state().seq > seq

    run(main())


# ---- configuration and transports -------------------------------------------------------


@pytest.mark.parametrize("url", ["udp:foo", "udpin:127.0.0.1:notaport", "bogus:1:2", "serial:", "tcp:h:70000",
                                 "serial:/dev/ttyX:12345"])
def test_bad_url_raises_config_error(url: str) -> None:
    with pytest.raises(DriverConfigError) as e:
        MavlinkAutopilot(MavlinkConfig(url=url), field_prefix="profile.autopilot")
    assert e.value.field_path == "profile.autopilot.url"
    assert "profile.autopilot.url" in str(e.value)


def test_bad_fields_name_the_field() -> None:
    cases: list[tuple[dict[str, Any], str]] = [
        ({"flavour": "betaflight"}, "autopilot.flavour"),
        ({"message_rates_hz": {"NOT_A_MESSAGE": 5.0}}, "autopilot.message_rates_hz.NOT_A_MESSAGE"),
        ({"hover_thrust_normalised": 1.5}, "autopilot.hover_thrust_normalised"),
        ({"system_id": 0}, "autopilot.system_id"),
        ({"mocap_message": "pose"}, "autopilot.mocap_message"),
    ]
    for kw, field in cases:
        with pytest.raises(DriverConfigError) as e:
            MavlinkAutopilot(MavlinkConfig(url="udpout:127.0.0.1:9", **kw))
        assert e.value.field_path == field


def test_udpin_port_in_use_is_a_config_error() -> None:
    async def main() -> None:
        emu = VehicleEmulator(QuadrotorPlant(QP), realtime=False)
        await emu.start()
        try:
            ap = MavlinkAutopilot(MavlinkConfig(url=f"udpin:127.0.0.1:{emu.address[1]}"))
            with pytest.raises(DriverConfigError, match=r"autopilot\.url"):
                await ap.open()
        finally:
            await emu.stop()

    run(main())


def test_udpin_listens_like_px4_sitl_offboard_port() -> None:
    """Driver listens (udpin), the emulator sends to it first (as PX4 does to 14540)."""

    async def main() -> None:
        import socket
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        s.close()
        ap = MavlinkAutopilot(MavlinkConfig(url=f"udpin:127.0.0.1:{port}"))
        await ap.open()
        emu = VehicleEmulator(QuadrotorPlant(QP), targets=[("127.0.0.1", port)], heartbeat_hz=4.0)
        await emu.start()
        try:
            await wait_for(lambda: ap.status().link_ok and ap.latest_state() is not None, 3.0, "link")
            await ap.set_mode(FlightMode.HOLD)
            assert emu.fc.mode.name == "HOLD"
        finally:
            await ap.close()
            await emu.stop()

    run(main())


def test_serial_transport_over_a_pty() -> None:
    async def main() -> None:
        master, slave = os.openpty()
        os.set_blocking(master, False)
        ap = MavlinkAutopilot(MavlinkConfig(url=f"serial:{os.ttyname(slave)}:921600"))
        await ap.open()
        try:
            data = b"".join(_frames())
            os.write(master, data[:17])
            await asyncio.sleep(0.05)
            os.write(master, data[17:])
            await wait_for(lambda: ap.latest_state() is not None, 2.0, "state over serial")
            assert ap.status().link_ok
            await asyncio.sleep(0.1)
            out = b""
            for _ in range(50):
                try:
                    out += os.read(master, 4096)
                except BlockingIOError:
                    await asyncio.sleep(0.02)
                if out:
                    break
            parser = _packer()
            parser.robust_parsing = True
            msgs = parser.parse_buffer(out) or []
            hb = [m for m in msgs if m.get_type() == "HEARTBEAT"]
            assert hb and hb[0].type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
            assert hb[0].get_srcComponent() == 191 and hb[0].autopilot == mavlink.MAV_AUTOPILOT_INVALID
        finally:
            await ap.close()
            os.close(master)
            os.close(slave)

    run(main())


def test_serial_missing_device_is_config_error() -> None:
    async def main() -> None:
        ap = MavlinkAutopilot(MavlinkConfig(url="serial:/dev/does-not-exist-42:57600"))
        with pytest.raises(DriverConfigError, match=r"autopilot\.url"):
            await ap.open()

    run(main())


def test_tcp_client_transport_receives_and_sends() -> None:
    async def main() -> None:
        got: list[bytes] = []

        async def handle(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            writer.write(b"".join(_frames()))
            await writer.drain()
            got.append(await reader.read(4096))
            await asyncio.sleep(0.5)
            writer.close()

        server = await asyncio.start_server(handle, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        ap = MavlinkAutopilot(MavlinkConfig(url=f"tcp:127.0.0.1:{port}"))
        await ap.open()
        try:
            await wait_for(lambda: ap.latest_state() is not None and bool(got), 3.0, "tcp exchange")
            assert got[0][0] == 0xFD  # our heartbeat, MAVLink 2
        finally:
            await ap.close()
            server.close()
            await server.wait_closed()

    run(main())


def test_send_thrust_torque_is_unsupported_and_nan_setpoint_not_sent() -> None:
    async def main() -> None:
        async with rig() as (emu, ap):
            await wait_for(lambda: ap.status().link_ok, 3.0, "link")
            ap.send_attitude_target(AttitudeSetpoint(0.0, math.nan, (0.0, 0.0, 0.0)))
            await asyncio.sleep(0.1)
            assert emu.received.get("SET_ATTITUDE_TARGET", 0) == 0
            assert ap.health().error_counts["bad_setpoint"] == 1

    run(main())


def test_quaternion_odometry_and_chunked_statustext_decode() -> None:
    # decoding only: the vehicle teleports between frames, so the plausibility gate is off
    from companion.drivers.mavlink.plausibility import PlausibilityLimits

    ap = MavlinkAutopilot(MavlinkConfig(url="udpout:127.0.0.1:9",
                                        plausibility=PlausibilityLimits(enabled=False)))
    p = _packer()
    # ATTITUDE_QUATERNION: FRD yaw +90 deg (East) is FLU yaw -90 deg (towards -y, right)
    q = [math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)]
    ap.receive_bytes(p.attitude_quaternion_encode(0, *q, 0.1, 0.2, 0.3).pack(p))
    ap.receive_bytes(p.local_position_ned_encode(0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0).pack(p))
    s = ap.latest_state()
    assert s is not None
    assert s.attitude_rad == pytest.approx((0.0, 0.0, -math.pi / 2))
    assert s.body_rate_rad_s == pytest.approx((0.1, -0.2, -0.3))
    # ODOMETRY, body-frame velocity: 1 m/s forward while facing East -> world (0, -1, 0)
    nan = float("nan")
    cov = [nan] + [0.0] * 20
    ap.receive_bytes(p.odometry_encode(
        0, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, 1.0, 2.0, -3.0, q,
        1.0, 0.0, 0.0, 0.0, 0.0, 0.5, cov, cov).pack(p))
    s = ap.latest_state()
    assert s is not None
    assert s.position_m == pytest.approx((1.0, -2.0, 3.0))
    assert s.velocity_m_s == pytest.approx((0.0, -1.0, 0.0), abs=1e-6)
    assert s.body_rate_rad_s == pytest.approx((0.0, 0.0, -0.5))
    text = "x" * 50 + "tail"
    ap.receive_bytes(p.statustext_encode(4, text[:50].encode(), 7, 0).pack(p))
    assert ap.status().status_text == ""
    ap.receive_bytes(p.statustext_encode(4, text[50:].encode(), 7, 1).pack(p))
    assert ap.status().status_text == text
    assert ap.health().errors == 0


def test_command_refusal_timeout_and_link_lost_errors() -> None:
    from companion.drivers.base import LinkLostError

    async def main() -> None:
        async with rig(command_timeout_s=0.2, command_retries=1) as (emu, ap):
            await wait_for(lambda: ap.status().link_ok, 3.0, "link")
            with pytest.raises(CommandRejectedError) as e:  # PX4 denies take-off when disarmed
                await ap.takeoff(1.0)
            assert e.value.result == "MAV_RESULT_DENIED"
            emu.go_silent(3.0)
            with pytest.raises(CommandTimeoutError):
                await ap.set_mode(FlightMode.HOLD)  # the command arrives, its ACK does not
            await wait_for(lambda: not ap.status().link_ok, 2.0, "link loss")
            t0 = time.monotonic()
            with pytest.raises(LinkLostError):
                await ap.arm()
            assert time.monotonic() - t0 < 1.6

    run(main())


def test_timesync_requests_are_answered_with_our_clock() -> None:
    class Capture:
        datagram = True
        connected = True

        def __init__(self) -> None:
            self.frames: list[bytes] = []

        def send(self, data: bytes) -> bool:
            self.frames.append(data)
            return True

    ap = MavlinkAutopilot(MavlinkConfig(url="udpout:127.0.0.1:9"), clock=lambda: 12.5)
    cap = Capture()
    ap._transport = cap
    p = _packer()
    ap.receive_bytes(p.timesync_encode(0, 777).pack(p))
    ap.receive_bytes(p.timesync_encode(5, 778).pack(p))  # a reply, not a request: ignored
    parser = _packer()
    msgs = [m for f in cap.frames for m in (parser.parse_buffer(f) or [])]
    assert [(m.get_type(), m.tc1, m.ts1) for m in msgs] == [("TIMESYNC", 12_500_000_000, 777)]


def test_lossy_link_commands_still_succeed_with_retries() -> None:
    # the loss is structural, not a race with the clock: once the link is up the emulator
    # loses the COMMAND_ACK of every command's first attempt (it still carries the
    # command out), so each command succeeds only through the driver's retry; the
    # per-attempt timeout is generous (a loopback ACK takes well under a millisecond), so a
    # loaded machine does not turn a late ACK into a failure
    async def main() -> None:
        async with rig(emu_kw={"heartbeat_hz": 4.0}, command_timeout_s=0.5, command_retries=3) as (emu, ap):
            await wait_for(lambda: ap.status().link_ok and ap.latest_state() is not None, 3.0, "link")
            emu.lose_first_acks = 1
            await ap.set_mode(FlightMode.HOLD)
            await ap.arm()
            await ap.disarm()
            assert emu.stats["acks_lost"] >= 3  # set_mode, arm, disarm (and any stream request)
            # each sent at least twice: the first attempt and the retry that got the ACK
            assert emu.commands_received[mavlink.MAV_CMD_DO_SET_MODE] >= 2
            assert emu.commands_received[mavlink.MAV_CMD_COMPONENT_ARM_DISARM] >= 4
            assert ap.health().error_counts.get("timeout", 0) >= 3  # the driver saw each loss
            assert ap.status().armed is False and ap.health().connected

    run(main())


# ---- parameters ------------------------------------------------------------------------

def test_a_stale_param_value_before_the_echo_is_asked_again_and_a_refusal_is_not() -> None:
    """PARAM_SET: a PARAM_VALUE with the old value may be the late answer to an earlier read
    (the emulator here sends it just before its echo): the set is sent again and succeeds.
    An autopilot that keeps the old value (a parameter it does not let change) refuses."""

    async def main() -> None:
        async with rig("ardupilot", command_timeout_s=0.2) as (emu, ap):
            await wait_for(lambda: ap.status().link_ok, 3.0, "link")
            echo = emu._send_param
            stale = {"GUID_OPTIONS": 1}  # answers with the old value first, this many times

            def late_then_echo(name: str) -> None:
                if stale.get(name, 0) > 0:
                    stale[name] -= 1
                    new = emu.params[name]
                    emu.params[name] = (0.0, new[1])
                    echo(name)  # what an earlier read of it would have answered
                    emu.params[name] = new
                echo(name)

            emu._send_param = late_then_echo  # type: ignore[method-assign]
            assert await ap.set_param("GUID_OPTIONS", 8.0) == 8.0
            assert emu.received.get("PARAM_SET", 0) == 2 and emu.params["GUID_OPTIONS"][0] == 8.0

            held = emu.params["GUID_TIMEOUT"][0]
            handle = emu._handle  # a parameter the autopilot keeps: it answers its value, unchanged

            def keep_guid_timeout(m: Any, t: str) -> None:
                if t == "PARAM_SET" and str(m.param_id).rstrip("\x00") == "GUID_TIMEOUT":
                    echo("GUID_TIMEOUT")
                else:
                    handle(m, t)

            emu._handle = keep_guid_timeout  # type: ignore[method-assign]
            sets = emu.received.get("PARAM_SET", 0)
            with pytest.raises(CommandRejectedError, match=f"autopilot holds {held}"):
                await ap.set_param("GUID_TIMEOUT", held + 1.0)
            assert emu.received["PARAM_SET"] - sets == ap.config.command_retries + 1

    run(main())
