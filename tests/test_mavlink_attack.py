"""Attack suite on the MAVLink link (issue 13): a stranger *process* on loopback UDP
during a flight of the real driver against the vehicle emulator (real time, ~10 s each).
Marker ``attack`` (``python -m pytest -m attack``); outside the default run.

* a 1 kHz stream of garbage and forged frames (the autopilot's ids: ATTITUDE roll 3 rad,
  LOCAL_POSITION_NED +0.5 m, a disarmed MANUAL HEARTBEAT) to the onboard ``udpin`` port:
  every setpoint still reaches the autopilot, nothing forged reaches the state;
* forged ATTITUDE / LOCAL_POSITION_NED streams from the autopilot's own address and ids
  (a compromised router, a spoofed source): refused by the plausibility gate, counted,
  and the supervisor's ``telemetry_implausible`` fault fires;
* with signing on, a stranger sending the autopilot unsigned, wrong-key and replayed
  disarms and zero-thrust setpoints: all refused and counted, the vehicle flies on;
* the app with ``--wire`` pressing 3 N on the wall, forged ATTITUDE / LOCAL_POSITION_NED
  during the contact, paced on the simulated world's clock (a few minutes on a loaded
  machine): no flip, no blow on the wall, ``telemetry_implausible`` and its hold.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import socket
import sys
import textwrap
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.drivers.base import AttitudeSetpoint, FlightMode
from companion.drivers.mavlink import MavlinkAutopilot, MavlinkConfig
from companion.profiles.app_profile import SafetyCfg
from companion.safety.supervisor import Fault, HealthSample, SafetySupervisor
from companion.sim.quadrotor import QuadrotorParams, QuadrotorPlant
from companion.sim.vehicle_emulator import VehicleEmulator

pytestmark = pytest.mark.attack

QP = QuadrotorParams()
WEIGHT_N = QP.mass_kg * QP.gravity_m_s2

STRANGER = textwrap.dedent("""
    # A local process that is not the autopilot: garbage and forged frames at RATE Hz.
    import json, os, socket, sys, time
    os.environ["MAVLINK20"] = "1"
    from pymavlink.dialects.v20 import common as mavlink
    port, rate, seconds, mode = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
    captured = bytes.fromhex(sys.argv[5]) if len(sys.argv) > 5 else b""
    class Sink:
        def write(self, b): pass
    def packer(sysid, compid, signing_key=None):
        p = mavlink.MAVLink(Sink(), srcSystem=sysid, srcComponent=compid)
        if signing_key is not None:
            p.signing.secret_key = signing_key
            p.signing.sign_outgoing = True
            p.signing.link_id = 9
            p.signing.timestamp = int((time.time() - 1420070400) * 100000)
        return p
    ap = packer(1, 1)  # the autopilot's ids
    if mode == "garbage":
        frames = [
            bytes(ap.attitude_encode(0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(ap)),
            bytes(ap.local_position_ned_encode(0, 0.5, 0.0, -2.0, 0.0, 0.0, 0.0).pack(ap)),
            bytes(ap.heartbeat_encode(2, 12, 0, 1 << 16, 3).pack(ap)),  # disarmed, MANUAL
        ]
        def datagram(k):
            return os.urandom(8 + k % 120) if k % 2 else frames[(k // 2) % 3]
    else:  # to the autopilot: forced disarms and zero-thrust setpoints, unsigned / wrong key,
        # and a genuine signed frame of the companion's, captured on the link, replayed
        gcs, wrong = packer(255, 190), packer(255, 190, os.urandom(32))
        disarm = (1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
        q = [1.0, 0.0, 0.0, 0.0]
        frames = [bytes(gcs.command_long_encode(*disarm).pack(gcs)),
                  bytes(wrong.command_long_encode(*disarm).pack(wrong)),
                  bytes(gcs.set_attitude_target_encode(0, 1, 1, 0b111, q, 0, 0, 0, 0.0).pack(gcs)),
                  captured]
        def datagram(k):
            return frames[k % 4]
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    period, sent, t0 = 1.0 / rate, 0, time.monotonic()
    while time.monotonic() - t0 < seconds:
        due = t0 + sent * period
        now = time.monotonic()
        if due > now:
            time.sleep(due - now)
        s.sendto(datagram(sent), ("127.0.0.1", port))
        sent += 1
    print(json.dumps({"sent": sent, "rate_hz": sent / (time.monotonic() - t0)}))
""")


async def wait_for(pred: Callable[[], bool], timeout_s: float, what: str) -> None:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.005)


def run(coro: Any, timeout_s: float = 60.0) -> Any:
    async def main() -> Any:
        return await asyncio.wait_for(coro, timeout_s)
    return asyncio.run(main())


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def start_stranger(tmp_path: Path, port: int, rate_hz: float, seconds: float, mode: str,
                         captured: bytes | None = None) -> asyncio.subprocess.Process:
    script = tmp_path / "stranger.py"
    script.write_text(STRANGER)
    args = [str(port), str(rate_hz), str(seconds), mode] + ([captured.hex()] if captured else [])
    return await asyncio.create_subprocess_exec(sys.executable, str(script), *args,
                                                stdout=asyncio.subprocess.PIPE,
                                                stderr=asyncio.subprocess.PIPE)


async def stranger_report(proc: asyncio.subprocess.Process) -> dict[str, Any]:
    out, err = await asyncio.wait_for(proc.communicate(), 30.0)
    assert proc.returncode == 0, err.decode()
    result: dict[str, Any] = json.loads(out.decode().strip().splitlines()[-1])
    return result


def hover(ap: MavlinkAutopilot) -> None:
    ap.send_attitude_target(AttitudeSetpoint(time.monotonic(), WEIGHT_N, (0.0, 0.0, 0.0)))


async def take_off_and_fly_offboard(emu: VehicleEmulator, ap: MavlinkAutopilot) -> None:
    """Arm, PX4 take-off to 2.5 m, then OFFBOARD with hover setpoints at 100 Hz."""
    await wait_for(lambda: ap.status().link_ok and ap.latest_state() is not None, 5.0, "link")
    await ap.arm()
    await ap.takeoff(2.5)
    await wait_for(lambda: emu.state_summary()["position_m"][2] > 2.0, 15.0, "take-off")
    for _ in range(150):  # PX4 wants the stream before OFFBOARD
        hover(ap)
        await asyncio.sleep(0.01)
    task = asyncio.create_task(ap.set_mode(FlightMode.OFFBOARD))
    while not task.done():
        hover(ap)
        await asyncio.sleep(0.01)
    await task


def test_udpin_flight_with_a_1khz_stranger_loses_no_setpoint(tmp_path: Path) -> None:
    async def main() -> dict[str, Any]:
        port = free_port()
        ap = MavlinkAutopilot(MavlinkConfig(url=f"udpin:127.0.0.1:{port}", mass_kg=QP.mass_kg))
        await ap.open()
        emu = VehicleEmulator(QuadrotorPlant(QP), targets=[("127.0.0.1", port)], heartbeat_hz=4.0)
        await emu.start()
        try:
            await take_off_and_fly_offboard(emu, ap)
            sent0 = ap.link_status().setpoints_sent
            got0 = sum(emu.setpoints_from.values())
            proc = await start_stranger(tmp_path, port, 1000.0, 4.0, "garbage")
            rolls, xs, armed = [], [], []
            while proc.returncode is None:  # for as long as the stranger sends
                hover(ap)
                s = ap.latest_state()
                assert s is not None
                rolls.append(abs(s.attitude_rad[0]))
                xs.append(abs(s.position_m[0] - float(emu.state_summary()["position_m"][0])))
                armed.append(ap.status().armed)
                await asyncio.sleep(0.01)
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(asyncio.shield(proc.wait()), 0.0001)
            report = await stranger_report(proc)
            await asyncio.sleep(0.3)  # the last setpoints in flight
            st = ap.link_status()
            return {
                "report": report, "sent": st.setpoints_sent - sent0,
                "got": sum(emu.setpoints_from.values()) - got0, "senders": list(emu.setpoints_from),
                "strangers": st.stranger_datagrams, "bound": st.bound_peer, "emu": emu.address,
                "max_roll": max(rolls), "max_dx": max(xs), "always_armed": all(armed),
                "mode": emu.fc.mode.name, "implausible": st.implausible,
            }
        finally:
            await ap.close()
            await emu.stop()

    r = run(main())
    print(r)
    assert r["report"]["rate_hz"] >= 900.0, r["report"]  # the stranger did send at ~1 kHz
    assert r["strangers"] >= 0.9 * r["report"]["sent"]  # counted (the kernel may drop a few)
    # ~100 Hz for the 4 s of the attack (fewer on a loaded machine); every one arrived
    assert r["sent"] >= 200 and r["got"] == r["sent"], r
    assert len(r["senders"]) == 1 and r["bound"] == r["emu"]
    assert r["max_roll"] < 0.2 and r["max_dx"] < 0.2 and r["always_armed"]  # nothing forged believed
    assert r["mode"] == "OFFBOARD" and r["implausible"] == 0


def test_forged_streams_from_the_autopilot_address_are_refused_and_become_a_fault() -> None:
    """ATTITUDE roll 3 rad (~900/s) and LOCAL_POSITION_NED +0.5 m from the autopilot's own
    address and ids, for 2 s of an OFFBOARD hover: no state the driver emits shows them,
    every refusal is counted, and the supervisor (fed what the app passes it) reacts."""

    async def main() -> dict[str, Any]:
        emu = VehicleEmulator(QuadrotorPlant(QP), heartbeat_hz=4.0)
        emu.stream_intervals_s[mavlink.MAVLINK_MSG_ID_ATTITUDE] = 1 / 250
        await emu.start()
        ap = MavlinkAutopilot(MavlinkConfig(url=f"udpout:127.0.0.1:{emu.address[1]}", mass_kg=QP.mass_kg))
        await ap.open()
        sup = SafetySupervisor(SafetyCfg(), (80.0,) * 3)
        states: list[Any] = []

        async def watch() -> None:
            async for s in ap.telemetry():
                states.append((s, emu.state_summary()))

        watcher = asyncio.create_task(watch())
        try:
            await take_off_and_fly_offboard(emu, ap)
            states.clear()
            forger = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
            t0 = time.monotonic()
            forged = 0
            reactions = []
            while time.monotonic() - t0 < 2.0:
                hover(ap)
                p = emu.state_summary()["position_m"]
                for _ in range(9):  # ~900 forged frames a second of each kind
                    emu.send_raw(bytes(forger.attitude_encode(0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(forger)))
                    emu.send_raw(bytes(forger.local_position_ned_encode(
                        0, float(p[0]) + 0.5, -float(p[1]), -float(p[2]), 0.0, 0.0, 0.0).pack(forger)))
                    forged += 2
                st, vs, c = ap.link_status(), ap.latest_state(), ap.last_commanded()
                status = ap.status()
                reactions += sup.check(HealthSample(
                    t_s=time.monotonic(), link_ok=status.link_ok, telemetry_seq=vs.seq if vs else None,
                    armed=status.armed, mode=status.mode, commanding_platform=True,
                    battery_v=status.battery_v, position_m=vs.position_m if vs else None, force_seq=None,
                    force_n=math.nan, arm_active=False, joint_reply_age_s=(), joint_error_code=(),
                    joint_temperature_c=(), arm_missed_periods=0,
                    telemetry_implausible=st.implausible, telemetry_implausible_run=st.implausible_run,
                    commanded_armed=c.armed, commanded_modes=c.modes_ok, commanded_seq=c.seq))
                await asyncio.sleep(0.01)
            await asyncio.sleep(0.2)
            st = ap.link_status()
            worst_roll = max(abs(s.attitude_rad[0]) for s, _ in states)
            worst_dx = max(abs(s.position_m[0] - float(truth["position_m"][0])) for s, truth in states)
            return {"forged": forged, "implausible": st.implausible, "att": st.implausible_attitude,
                    "pos": st.implausible_position, "states": len(states), "worst_roll": worst_roll,
                    "worst_dx": worst_dx, "faults": [(r.fault, r.t_s - t0) for r in reactions],
                    "pitch": abs(float(emu.state_summary()["attitude_rad"][1]))}
        finally:
            watcher.cancel()
            await ap.close()
            await emu.stop()

    r = run(main())
    print({k: v for k, v in r.items()})
    assert r["states"] > 300  # the genuine 250 Hz streams went on being believed
    assert r["worst_roll"] < 0.2 and r["worst_dx"] < 0.1, r
    assert r["att"] >= 0.9 * r["forged"] / 2 and r["pos"] >= 0.9 * r["forged"] / 2, r
    faults = [f for f, _ in r["faults"]]
    # the first reaction; on a loaded machine a stalled event loop may add a link_loss
    # (no new state for telemetry_timeout_s), never a takeover or a disarm
    assert faults[0] is Fault.TELEMETRY_IMPLAUSIBLE, r["faults"]
    assert not {Fault.PILOT_TAKEOVER, Fault.UNEXPECTED_DISARM} & set(faults), r["faults"]
    assert r["faults"][0][1] < 0.1  # within the first ticks of the attack
    assert r["pitch"] < 0.6


def test_signed_link_a_stranger_cannot_disarm_or_cut_the_thrust(tmp_path: Path) -> None:
    key = os.urandom(32)
    (tmp_path / "k").write_bytes(key)

    async def main() -> dict[str, Any]:
        emu = VehicleEmulator(QuadrotorPlant(QP), signing_key=key, signing_required=True, heartbeat_hz=4.0)
        await emu.start()
        ap = MavlinkAutopilot(MavlinkConfig(url=f"udpout:127.0.0.1:{emu.address[1]}", mass_kg=QP.mass_kg,
                                            signing_key_file=str(tmp_path / "k")))
        await ap.open()
        frames: list[bytes] = []
        write = ap._write

        def tap(buf: bytes) -> None:  # what an eavesdropper on the link records
            frames.append(buf)
            write(buf)

        ap._write = tap
        try:
            await take_off_and_fly_offboard(emu, ap)
            msg_id = mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET.to_bytes(3, "little")
            captured = next(b for b in frames if b[7:10] == msg_id and len(b) > 13)
            proc = await start_stranger(tmp_path, emu.address[1], 400.0, 3.0, "signed", captured)
            armed, thrust = [], []
            commands0 = emu.received.get("COMMAND_LONG", 0)
            setpoints0, sent0 = emu.received.get("SET_ATTITUDE_TARGET", 0), ap.link_status().setpoints_sent
            t0 = time.monotonic()
            while time.monotonic() - t0 < 3.3:
                hover(ap)
                armed.append(emu.fc.armed)
                thrust.append(emu.last_setpoint_normalised)
                await asyncio.sleep(0.01)
            report = await stranger_report(proc)
            return {"report": report, "refused": emu.signing_refused, "armed": all(armed),
                    "mode": emu.fc.mode.name, "min_thrust": min(thrust),
                    "ours": ap.health().error_counts.get("signature", 0),
                    "commands": emu.received.get("COMMAND_LONG", 0) - commands0,
                    "setpoints_extra": (emu.received.get("SET_ATTITUDE_TARGET", 0) - setpoints0)
                    - (ap.link_status().setpoints_sent - sent0)}
        finally:
            await ap.close()
            await emu.stop()

    r = run(main())
    print(r)
    refused = r["refused"]
    # every stranger's frame that arrived was refused: no command, no extra setpoint taken
    # (on a loaded machine the kernel drops part of the 400/s before the emulator reads)
    assert r["commands"] == 0 and r["setpoints_extra"] == 0, r
    assert min(refused.values()) > 0, r  # each kind seen and refused by its own reason
    assert refused["unsigned"] >= refused["bad_signature"] and refused["unsigned"] >= refused["replayed"]
    # never disarmed, never a zero-thrust setpoint believed (the companion's hover is 0.5)
    assert r["armed"] and r["mode"] == "OFFBOARD" and r["min_thrust"] > 0.4, r
    assert r["ours"] == 0


ATTACK_AFTER_CONTACT_S = 1.5  # the attack starts this far into the contact phase (the 3 N hold) [s]
ATTACK_S = 2.0  # and lasts this long [s of simulated time]
FORGE_EVERY_TICKS = 2  # one forged frame of each kind every 2 physics steps (1 kHz): 500/s


def fly_wire_with_forged_telemetry(out_dir: Path, overrides: Sequence[str] = ()) -> dict[str, Any]:
    """The app with ``--wire`` (config/app/sim-wire.yaml, the fault-matrix mission, 3 N on
    the wall): 1.5 s into the contact, for 2 s of simulated time, one forged ATTITUDE (roll
    3 rad) and one LOCAL_POSITION_NED (+0.5 m in x from the truth) every two physics steps
    (500/s of each, twice the genuine 250 Hz streams), stamped with the autopilot's current
    time, from the autopilot's own address and ids. The forger is paced on the simulated
    world's clock (an observer of every physics step, as the --wire drivers are): the
    attack's strength per simulated second does not depend on how fast the machine runs.

    Returns the forged counts, the driver's refusals, the simulated truth (max |roll|,
    |pitch| and contact force from the attack's start to the end of the flight) and the
    summary."""
    from companion.flightlog.recorder import read_log
    from companion.mission.phases import load_mission
    from companion.profiles.app_profile import load_app_profile
    from companion.profiles.profile import CONFIG_DIR
    from companion.runtime.app import App, AppOptions
    from companion.runtime.scheduler import new_event_loop

    profile = load_app_profile(CONFIG_DIR / "app" / "sim-wire.yaml", list(overrides))
    app = App(profile, load_mission("fault-matrix"), AppOptions(wire=True, out_dir=out_dir, status=False))
    emu, world, ap = app.devices.emulators["autopilot"], app.devices.world, app.devices.autopilot
    assert world is not None and isinstance(ap, MavlinkAutopilot)
    forger = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    seen: dict[str, Any] = {"sent": 0, "ticks": 0, "pitch": 0.0, "roll": 0.0, "force": 0.0,
                            "start_s": None, "last_s": None}

    def forge(t: float) -> None:
        contact = app.runner.phase_started_s.get("contact")
        if contact is None or t < contact + ATTACK_AFTER_CONTACT_S:
            return
        if seen["start_s"] is None:
            seen["start_s"] = t
        seen["last_s"] = t
        plant = world.plant
        seen["pitch"] = max(seen["pitch"], abs(float(plant.attitude_rad[1])))
        seen["roll"] = max(seen["roll"], abs(float(plant.attitude_rad[0])))
        seen["force"] = max(seen["force"], float(plant.contact_force_n))
        if t >= seen["start_s"] + ATTACK_S - 1e-9:
            return
        seen["ticks"] += 1
        if seen["ticks"] % FORGE_EVERY_TICKS:
            return
        p, stamp = plant.position_m, int(emu.sim_time_s * 1000.0)
        emu.send_raw(bytes(forger.attitude_encode(stamp, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(forger)))
        emu.send_raw(bytes(forger.local_position_ned_encode(
            stamp, float(p[0]) + 0.5, -float(p[1]), -float(p[2]), 0.0, 0.0, 0.0).pack(forger)))
        seen["sent"] += 1

    app.after_physics_tick.append(forge)
    loop = new_event_loop()
    try:
        summary = loop.run_until_complete(app.run())
    finally:
        loop.close()
    st = ap.link_status()
    events = read_log(out_dir / "flight.mcap").get("/events", {})
    return {**seen, "implausible": st.implausible, "att": st.implausible_attitude,
            "pos": st.implausible_position, "last": st.last_implausible, "summary": summary,
            "events": list(zip((str(k) for k in events.get("kind", [])),
                               (str(x) for x in events.get("text", [])), strict=True))}


def test_forged_attitude_and_position_during_the_contact_of_a_wire_flight(tmp_path: Path) -> None:
    """Issue 13's must-show on the MAVLink link: the vehicle never flips (|pitch| <= 0.6 rad
    in the simulated truth), the tool never above 20 N, every forged frame counted and not
    believed, and the ``telemetry_implausible`` fault reacts (force to zero, arm folded, no
    more setpoints, hold) within the first forged frames. With the gate off
    (``safety.telemetry.enabled=false``) this flight flips and hits the wall."""
    r = fly_wire_with_forged_telemetry(tmp_path)
    summary = r["summary"]
    print({k: v for k, v in r.items() if k not in ("summary", "events")},
          {k: summary[k] for k in ("mission_complete", "aborted_reason", "force_peak_n", "realtime_factor")},
          summary["reactions"])
    assert r["start_s"] is not None, f"the flight ended before the attack: {summary['aborted_reason']}"
    # forged on every physics step of the attack (1 kHz of simulated time, one frame of each
    # kind every second step, whatever the wall clock does) until its 2 s were over or the
    # flight ended (the reaction's hold ends the fault-matrix flight once the arm is stowed)
    steps = round((min(summary["duration_s"], r["start_s"] + ATTACK_S) - r["start_s"]) * 1000.0)
    assert abs(r["ticks"] - steps) <= 2 and r["sent"] == r["ticks"] // FORGE_EVERY_TICKS, (r, steps)
    assert r["sent"] >= 200, r  # at least 0.4 s of the attack: the fault and its whole reaction
    # every forged frame arrived and was refused (the driver reads the socket after each
    # physics step: nothing is dropped on loopback)
    assert r["att"] >= r["sent"] and r["pos"] >= r["sent"], r
    assert r["att"] <= r["sent"] + 5 and r["pos"] <= r["sent"] + 5, r  # hardly a genuine one
    # the simulated truth: no flip, no blow on the wall
    assert r["pitch"] <= 0.6 and r["roll"] <= 0.6 and r["force"] <= 20.0, r
    # the fault fired within the first forged frames and its reaction is in the summary and the log
    assert summary["reactions"], "nothing reacted to the attack"
    first = summary["reactions"][0]
    assert first["fault"] == "telemetry_implausible", summary["reactions"]
    assert 0.0 <= first["t_s"] - r["start_s"] < 0.1, (first, r["start_s"])
    assert first["platform"] == "hold" and first["reaction"].startswith("force to zero"), first
    assert not {"pilot_takeover", "unexpected_disarm"} & {x["fault"] for x in summary["reactions"]}
    kinds = [k for k, _ in r["events"]]
    assert "reaction" in kinds and any("telemetry_implausible" in x for _, x in r["events"]), r["events"]
