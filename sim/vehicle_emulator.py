"""VehicleEmulator: a simulated PX4 (or ArduCopter) speaking MAVLink 2 over UDP.

The flight logic is :class:`~companion.sim.flight_controller.FlightController` (shared
with the in-process sim backend); this module adds only the wire: a UDP socket on
127.0.0.1, pymavlink's codec, message streams, parameters and fault hooks. It implements
the autopilot's side of the NED/FRD conversion itself (independently of the driver's
``frames`` module, so each checks the other in the loopback tests).

Presents as (system 1, component 1):

* PX4 (``flavour='px4'``): HEARTBEAT 1 Hz, MAV_AUTOPILOT_PX4, base_mode armed bit,
  ``custom_mode = main << 16 | sub << 24``; COMMAND_LONG -> COMMAND_ACK for
  COMPONENT_ARM_DISARM (21196 force), DO_SET_MODE, NAV_TAKEOFF (param7 AMSL, NaN ->
  MIS_TAKEOFF_ALT), NAV_LAND, SET_MESSAGE_INTERVAL; SET_ATTITUDE_TARGET as setpoint and
  keep-alive (thrust 0..1 -> N with the emulator's true hover thrust); streams ATTITUDE,
  ATTITUDE_QUATERNION, LOCAL_POSITION_NED, SYS_STATUS, STATUSTEXT; PARAM_* for a few params.
* ArduCopter (``flavour='ardupilot'``): MAV_AUTOPILOT_ARDUPILOTMEGA, mode numbers
  (GUIDED 4, GUIDED_NOGPS 20, ...), PARAM_VALUE for GUID_OPTIONS (C-cast float),
  SET_ATTITUDE_TARGET only in GUIDED*, ignored if "ignore throttle" is set, if the
  quaternion is not unit length within 1e-3 or if the rate bits are mixed; thrust -1..1
  when GUID_OPTIONS bit 3 is set, else climb rate (0.5 = hold, WPNAV_SPEED_UP 2.5 m/s,
  WPNAV_SPEED_DN 1.5 m/s); an invalid setpoint re-initialises GUIDED (holds position), as
  ``GCS_MAVLINK_Copter::handle_message_set_attitude_target`` does; attitude timeout
  GUID_TIMEOUT 3 s (level, hold altitude).
* the autopilot model (``fc_params.model``, ``sim/autopilot_models.py``): with
  ``ardupilot``, LOITER (5) and POSHOLD (16) descend without RC (throttle stick at the
  bottom), BRAKE (17) holds; LOCAL_POSITION_NED only once the EKF has an origin
  (``ekf_origin_delay_s``); before any SET_MESSAGE_INTERVAL the streams run at an
  unconfigured port's rates (ATTITUDE 4 Hz, LOCAL_POSITION_NED 3 Hz), requests capped at
  the 400 Hz main loop.

Both: HEARTBEAT.autopilot names the flavour; AUTOPILOT_VERSION on MAV_CMD_REQUEST_MESSAGE
(148) or REQUEST_AUTOPILOT_CAPABILITIES; COMMAND_INT for the same commands as
COMMAND_LONG; PARAM_REQUEST_READ by name or index, PARAM_SET, PARAM_REQUEST_LIST;
GLOBAL_POSITION_INT, GPS_RAW_INT, EXTENDED_SYS_STATE and HOME_POSITION (what a general
client such as MAVSDK reads), around a fixed home. ``ekf_origin_delay_s``: the estimator
has no origin for that long after start (ArduCopter streams no LOCAL_POSITION_NED then,
and neither autopilot arms: "PreArm: Need Position Estimate"), GPS without a fix. Refusals
(arming, mode) come as STATUSTEXT from ArduCopter and as EVENT messages from PX4 (its
arming checks report through events), with the DENIED COMMAND_ACK. ArduCopter HOLD is
requested as BRAKE (17) or LOITER (5) and the heartbeat shows the number asked for.
Its own flight log (a CSV of time, mode, armed and the true pose at 10 Hz, one log per
arming) is served over the MAVLink log protocol: LOG_REQUEST_LIST -> LOG_ENTRY,
LOG_REQUEST_DATA -> LOG_DATA (90-byte chunks), LOG_REQUEST_END.

Time: ``step(dt_s)`` advances simulation time (physics at ``physics_hz``) and sends what is
due; with ``realtime=True`` ``start()`` also runs a task calling it against the wall clock.
Faults: ``go_silent(duration_s)`` (send nothing), ``lose_link(duration_s)`` (send and
receive nothing), ``stop_telemetry(duration_s)`` (no state messages), ``pilot_takeover(mode)``,
``battery_v`` (the voltage SYS_STATUS reports), ``drop_probability`` (outgoing),
``lose_first_acks`` (the COMMAND_ACK of each command's first N attempts, by its
``confirmation`` field, is lost on the way back: the command itself is carried out),
``send_raw(bytes)`` (garbage to every peer).
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import math
import os
import random
import socket
import struct
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from companion.drivers.base import FlightMode

from .flight_controller import (
    CommandResult,
    FcMode,
    FlightController,
    FlightControllerParams,
    PlatformPlantPort,
)

__all__ = ["VehicleEmulator"]

_PX4_MODES: dict[FcMode, tuple[int, int]] = {
    FcMode.MANUAL: (1, 0), FcMode.HOLD: (4, 3), FcMode.OFFBOARD: (6, 0),
    FcMode.LAND: (4, 6), FcMode.RETURN: (4, 5), FcMode.TAKEOFF: (4, 2),
}
_PX4_REQUEST: dict[tuple[int, int], FlightMode] = {
    (1, 0): FlightMode.MANUAL, (2, 0): FlightMode.MANUAL, (3, 0): FlightMode.MANUAL,
    (7, 0): FlightMode.MANUAL, (4, 3): FlightMode.HOLD, (6, 0): FlightMode.OFFBOARD,
    (4, 6): FlightMode.LAND, (4, 5): FlightMode.RETURN,
}
_ARDU_MODES: dict[FcMode, int] = {
    FcMode.MANUAL: 0, FcMode.HOLD: 5, FcMode.OFFBOARD: 4, FcMode.LAND: 9, FcMode.RETURN: 6,
    FcMode.TAKEOFF: 4, FcMode.BRAKE: 17, FcMode.LOITER: 5,
}
# with the ardupilot autopilot model: LOITER (5) and POSHOLD (16) take the climb rate from
# the throttle stick, BRAKE (17) holds without it
_ARDU_MODEL_REQUEST: dict[int, FcMode] = {5: FcMode.LOITER, 16: FcMode.LOITER, 17: FcMode.BRAKE}
_ARDU_REQUEST: dict[int, FlightMode] = {
    0: FlightMode.MANUAL, 2: FlightMode.MANUAL, 5: FlightMode.HOLD, 16: FlightMode.HOLD,
    4: FlightMode.OFFBOARD, 20: FlightMode.OFFBOARD, 9: FlightMode.LAND, 6: FlightMode.RETURN,
    21: FlightMode.RETURN, 17: FlightMode.HOLD,
}
#: Where the emulated vehicle's local origin is on the globe (deg, deg, m AMSL).
_HOME_LAT_LON_ALT = (47.3977419, 8.5455938, 488.0)
_EARTH_RADIUS_M = 6378137.0
#: Component id of the emulator's events (libevents: the id's top byte) and its text ids.
_EVENT_COMPONENT = 1
_RATE_BITS = 0b111
_IGNORE_THROTTLE = 64
_IGNORE_ATTITUDE = 128
_FORCE_DISARM_MAGIC = 21196
_SIGNING_EPOCH_UNIX_S = 1420070400


def _euler_from_quaternion(q: Sequence[float]) -> tuple[float, float, float]:
    w, x, y, z = (float(c) for c in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return (
        math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)),
        math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x)))),
        math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)),
    )


def _quaternion_from_euler(roll: float, pitch: float, yaw: float) -> list[float]:
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return [cy * cp * cr + sy * sp * sr, cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr, sy * cp * cr - cy * sp * sr]


class _EventMessage(mavlink.MAVLink_message):
    """MAVLink EVENT (410; pymavlink 2.4 lacks it), packed as common.xml lays it out on the
    wire: id u32, event_time_boot_ms u32, sequence u16, destination component and system,
    log_levels (u8 each), arguments u8[40]; CRC extra 160. Only sent, never parsed here."""

    crc_extra = 160
    _packer = struct.Struct("<IIHBBB40s")

    def __init__(self, dest_component: int, dest_system: int, event_id: int, time_boot_ms: int,
                 sequence: int, log_levels: int, arguments: bytes) -> None:
        mavlink.MAVLink_message.__init__(self, 410, "EVENT")
        self._payload_fields = (event_id, time_boot_ms, sequence, dest_component, dest_system,
                                log_levels, arguments[:40].ljust(40, b"\x00"))

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        return bytes(self._pack(mav, self.crc_extra, self._packer.pack(*self._payload_fields),
                                force_mavlink1=force_mavlink1))


class _CommandIntAsLong:
    """A COMMAND_INT read as a COMMAND_LONG (x, y scaled back to degrees; same commands)."""

    def __init__(self, m: Any) -> None:
        self.command = m.command
        self.param1, self.param2, self.param3, self.param4 = m.param1, m.param2, m.param3, m.param4
        self.param5, self.param6, self.param7 = m.x * 1e-7, m.y * 1e-7, m.z


class _Codec(mavlink.MAVLink):
    """pymavlink's codec with the autopilot's signature check (MAVLink 2 signing rules):
    the 48-bit SHA-256 signature first, then a timestamp newer than the stream's last one
    (a new stream at most one minute behind ours); a stream's timestamp is stored only for a
    frame whose signature matched (pymavlink stores it first, so one forged frame with a
    future timestamp would make every genuine frame after it a "replay"). Refusals are
    counted in ``refused`` by reason; a badly signed frame is refused even when unsigned
    ones are allowed."""

    def setup_signing(self, key: bytes, required: bool) -> None:
        s = self.signing
        s.secret_key = bytes(key)
        s.sign_outgoing = True
        s.link_id = 1
        s.timestamp = int((time.time() - _SIGNING_EPOCH_UNIX_S) * 100_000)
        self.required = required
        self.signed_frame = False
        s.allow_unsigned_callback = self._allow_unsigned

    refused: dict[str, int]

    def _allow_unsigned(self, _mav: Any, _msg_id: int) -> bool:
        if self.signed_frame:
            self.signed_frame = False
            return False
        if self.required:
            self.refused["unsigned"] += 1
        return not self.required

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        s = self.signing
        self.signed_frame = True
        key = s.secret_key
        if key is None or len(msgbuf) < 13:
            self.refused["bad_signature"] += 1
            return False
        link_id, stamp = msgbuf[-13], int.from_bytes(bytes(msgbuf[-12:-6]), "little")
        if hashlib.sha256(bytes(key) + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
            self.refused["bad_signature"] += 1
            return False
        stream = (link_id, srcSystem, srcComponent)
        last = s.stream_timestamps.get(stream)
        if (last is not None and stamp <= last) or (last is None and stamp + 6_000_000 < s.timestamp):
            self.refused["replayed"] += 1
            return False
        self.signed_frame = False
        s.stream_timestamps[stream] = stamp
        s.timestamp = max(s.timestamp, stamp)
        return True


class _Writer:
    def __init__(self, owner: VehicleEmulator) -> None:
        self.owner = owner

    def write(self, buf: bytes | bytearray) -> None:
        self.owner._transmit(bytes(buf))


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, owner: VehicleEmulator) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: tuple[Any, int]) -> None:
        self.owner.receive_datagram(data, (str(addr[0]), int(addr[1])))

    def error_received(self, exc: Exception) -> None:
        self.owner.stats["socket_errors"] = self.owner.stats.get("socket_errors", 0) + 1


class VehicleEmulator:
    """Simulated autopilot on UDP (see module docstring).

    plant: the platform plant (world z-up). flavour: 'px4' | 'ardupilot'. host/port: where
    to listen (port 0 = ephemeral; read ``address`` after ``start``). targets: extra
    (host, port) to send to from the start (as PX4 SITL sends to 14540). realtime: run the
    physics against the wall clock after ``start``. physics_hz: physics/inner-loop rate [Hz].
    hover_thrust_normalised: the vehicle's true hover thrust [-] (thrust map of the wire).
    guid_options: ArduCopter GUID_OPTIONS. signing_key / signing_required: MAVLink 2 signing.
    fc_params: overrides the flight-controller parameters. estimate: what the autopilot's
    estimator reports, a callable returning (position [m], velocity [m/s], attitude [rad],
    body rate [rad/s]) in the world z-up frame (default: the plant's true state; the app's
    wire mode passes the world's pose sensor model, the same noise and delays the
    in-process autopilot gives).
    """

    def __init__(
        self,
        plant: PlatformPlantPort,
        *,
        flavour: str = "px4",
        host: str = "127.0.0.1",
        port: int = 0,
        targets: Sequence[tuple[str, int]] = (),
        realtime: bool = True,
        physics_hz: float = 250.0,
        heartbeat_hz: float = 1.0,
        hover_thrust_normalised: float = 0.5,
        guid_options: int = 8,
        signing_key: bytes | None = None,
        signing_required: bool = False,
        fc_params: FlightControllerParams | None = None,
        drop_probability: float = 0.0,
        lose_first_acks: int = 0,
        seed: int = 0,
        system_id: int = 1,
        component_id: int = 1,
        estimate: Callable[[], tuple[Sequence[float], Sequence[float], Sequence[float], Sequence[float]]]
        | None = None,
        ekf_origin_delay_s: float = 0.0,
        battery_cells: int = 4,
    ) -> None:
        if flavour not in ("px4", "ardupilot"):
            raise ValueError(f"flavour must be 'px4' or 'ardupilot', got {flavour!r}")
        self.flavour = flavour
        self.plant = plant
        self._estimate = estimate
        if fc_params is None:
            fc_params = FlightControllerParams(
                offboard_loss_timeout_s=1.0 if flavour == "px4" else 3.0,
                offboard_loss_action=FlightMode.HOLD if flavour == "px4" else None,
                offboard_requires_stream=flavour == "px4",
            )
        self.fc = FlightController(plant, fc_params)
        self._ardupilot = flavour == "ardupilot"
        self._host, self._port = host, port
        self._targets = [(str(h), int(p)) for h, p in targets]
        self.realtime = realtime
        self.physics_dt_s = 1.0 / physics_hz
        self.heartbeat_period_s = 1.0 / heartbeat_hz
        self.hover_thrust_normalised = hover_thrust_normalised
        self.drop_probability = drop_probability
        self.lose_first_acks = int(lose_first_acks)
        self._rng = random.Random(seed)
        self.system_id, self.component_id = system_id, component_id
        self._mav = _Codec(_Writer(self), srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
        self._mav.refused = {"unsigned": 0, "bad_signature": 0, "replayed": 0}
        if signing_key is not None:
            self._mav.setup_signing(signing_key, signing_required)
        self.params: dict[str, tuple[float, int]] = (
            {"GUID_OPTIONS": (float(guid_options), mavlink.MAV_PARAM_TYPE_INT32),
             "GUID_TIMEOUT": (3.0, mavlink.MAV_PARAM_TYPE_REAL32),
             "MOT_THST_HOVER": (hover_thrust_normalised, mavlink.MAV_PARAM_TYPE_REAL32)}
            if self._ardupilot else
            {"MIS_TAKEOFF_ALT": (2.5, mavlink.MAV_PARAM_TYPE_REAL32),
             "COM_OF_LOSS_T": (fc_params.offboard_loss_timeout_s, mavlink.MAV_PARAM_TYPE_REAL32),
             "MPC_THR_HOVER": (hover_thrust_normalised, mavlink.MAV_PARAM_TYPE_REAL32),
             "BAT1_N_CELLS": (float(battery_cells), mavlink.MAV_PARAM_TYPE_INT32)}
        )
        self.ekf_origin_delay_s = ekf_origin_delay_s
        self._ardu_numbers: dict[FcMode, int] = {}  # the ArduCopter number each mode was asked as
        self._event_seq = 0
        self._ardu_guided_number = 4
        # message id -> interval [s] (None = off); defaults of an onboard link
        self.stream_intervals_s: dict[int, float | None] = {
            mavlink.MAVLINK_MSG_ID_ATTITUDE: 1 / 50,
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 1 / 50,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1 / 30,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 1 / 5,
            mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
        }
        self._max_stream_hz = math.inf
        if fc_params.model == "ardupilot":  # what an unconfigured ArduCopter port streams
            rates = fc_params.ardupilot.stream_hz
            ids = {"ATTITUDE": mavlink.MAVLINK_MSG_ID_ATTITUDE,
                   "ATTITUDE_QUATERNION": mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                   "LOCAL_POSITION_NED": mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                   "SYS_STATUS": mavlink.MAVLINK_MSG_ID_SYS_STATUS}
            for name, msg_id in ids.items():
                hz = rates.get(name)
                self.stream_intervals_s[msg_id] = 1.0 / hz if hz else None
            self._max_stream_hz = fc_params.ardupilot.max_stream_hz
        self._defaults = dict(self.stream_intervals_s)
        self._next_due: dict[int, float] = {}
        self._next_hb = 0.0
        self._silent_until = -math.inf
        self._deaf_until = -math.inf
        self._no_telemetry_until = -math.inf
        self._t0 = float(plant.t_s)
        self._peers: dict[tuple[str, int], float] = {}
        self._transport: asyncio.DatagramTransport | None = None
        self._reader: socket.socket | None = None
        self._task: asyncio.Task[None] | None = None
        self._text_id = 0
        self.stats: dict[str, int] = {}
        self.received: dict[str, int] = {}
        self.setpoints_from: dict[tuple[str, int], int] = {}  # SET_ATTITUDE_TARGET per sender
        self.battery_v = 4.1 * battery_cells
        self.last_setpoint_normalised = float("nan")
        self.last_mocap: Any = None
        self.sent_events: list[tuple[int, str]] = []  # (EVENT id, the text it stands for)
        self.commands_received: dict[int, int] = {}  # MAV_CMD -> how many came
        self.flight_logs: list[bytearray] = []  # the emulator's own logs, one per arming
        self._log_next = 0.0
        self._was_armed = False

    # ---- lifecycle ----------------------------------------------------------------------

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) the emulator listens on (after ``start``)."""
        if self._transport is None:
            return (self._host, self._port)
        a = self._transport.get_extra_info("sockname")
        return (str(a[0]), int(a[1]))

    @property
    def sim_time_s(self) -> float:
        """Simulation time since construction [s]."""
        return float(self.plant.t_s) - self._t0

    async def start(self) -> None:
        """Open the UDP socket; with ``realtime`` also start the physics task."""
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_datagram_endpoint(
            lambda: _Protocol(self), local_addr=(self._host, self._port))
        self._transport = transport
        sock = transport.get_extra_info("socket")  # a second handle on it for poll()
        self._reader = socket.socket(fileno=os.dup(sock.fileno()))
        self._reader.setblocking(False)
        if self.realtime:
            self._task = asyncio.create_task(self._run(), name="vehicle-emulator")

    async def stop(self) -> None:
        """Stop the physics task and close the socket."""
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        if self._reader is not None:
            self._reader.close()
            self._reader = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def poll(self) -> int:
        """Handle every datagram waiting on the socket now, not when the event loop next
        looks (lockstep: the app's setpoints of the last tick before this physics step)."""
        n = 0
        while self._reader is not None:
            try:
                data, addr = self._reader.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.stats["socket_errors"] = self.stats.get("socket_errors", 0) + 1
                break
            self.receive_datagram(data, (str(addr[0]), int(addr[1])))
            n += 1
        return n

    async def __aenter__(self) -> VehicleEmulator:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def _run(self) -> None:
        last = time.monotonic()
        acc = 0.0
        while True:
            await asyncio.sleep(self.physics_dt_s)
            now = time.monotonic()
            acc = min(acc + now - last, 0.1)  # never more than 0.1 s of catch-up
            last = now
            n = int(acc / self.physics_dt_s)
            if n:
                self.step(n * self.physics_dt_s)
                acc -= n * self.physics_dt_s

    # ---- fault hooks --------------------------------------------------------------------

    def go_silent(self, duration_s: float) -> None:
        """Send nothing at all for ``duration_s`` of simulation time [s]."""
        self._silent_until = self.sim_time_s + duration_s

    @property
    def silent(self) -> bool:
        return self.sim_time_s < self._silent_until

    def lose_link(self, duration_s: float) -> None:
        """The radio link is gone for ``duration_s`` of simulation time [s]: nothing is sent
        and everything received is lost (setpoints too, so the offboard-loss failsafe runs)."""
        self.go_silent(duration_s)
        self._deaf_until = self.sim_time_s + duration_s

    def stop_telemetry(self, duration_s: float) -> None:
        """Send no vehicle state (attitude, position, system status) for ``duration_s`` [s];
        heartbeats and status texts go on."""
        self._no_telemetry_until = self.sim_time_s + duration_s

    def pilot_takeover(self, mode: FlightMode = FlightMode.MANUAL) -> None:
        """The pilot flips the mode switch: the autopilot leaves offboard for ``mode``."""
        self.fc.set_mode(mode)

    def send_raw(self, data: bytes) -> None:
        """Send raw bytes (garbage, truncated frames) to every peer."""
        self._transmit(data, raw=True)

    @property
    def signing_refused(self) -> dict[str, int]:
        """Frames refused by signing, by reason: 'unsigned', 'bad_signature', 'replayed'."""
        return dict(self._mav.refused)

    # ---- stepping -----------------------------------------------------------------------

    def step(self, dt_s: float) -> None:
        """Advance simulation time by dt_s [s] in physics steps, sending what falls due."""
        n = max(1, round(dt_s / self.physics_dt_s))
        for _ in range(n):
            self.fc.update(self.physics_dt_s)
            self._emit_due()

    @property
    def ekf_ready(self) -> bool:
        """The estimator has its origin (``ekf_origin_delay_s`` after start)."""
        return self.sim_time_s >= self.ekf_origin_delay_s

    def _record_log(self) -> None:
        """Append to the flight log at 10 Hz while armed (a new log at each arming)."""
        fc = self.fc
        if fc.armed and not self._was_armed:
            self.flight_logs.append(bytearray(b"t_s,mode,armed,x_m,y_m,z_m,roll_rad,pitch_rad,yaw_rad\n"))
            self._log_next = 0.0
        self._was_armed = fc.armed
        t = self.sim_time_s
        if not self.flight_logs or t < self._log_next or not (fc.armed or self._log_next > 0.0):
            return
        self._log_next = t + 0.1
        p, a = self.plant.position_m, self.plant.attitude_rad
        self.flight_logs[-1] += (f"{t:.3f},{fc.mode.name},{int(fc.armed)},{p[0]:.4f},{p[1]:.4f},{p[2]:.4f},"
                                 f"{a[0]:.4f},{a[1]:.4f},{a[2]:.4f}\n").encode()
        if not fc.armed:
            self._log_next = 0.0  # the disarm line closes the log

    def _emit_due(self) -> None:
        self._refresh_signing_clock()
        self._record_log()
        t = self.sim_time_s
        for severity, text in self.fc.events:
            self._report(severity, text)
        self.fc.events.clear()
        if t >= self._next_hb:
            self._next_hb = max(self._next_hb + self.heartbeat_period_s, t)
            self._send_heartbeat()
        for msg_id, interval in self.stream_intervals_s.items():
            if interval is None:
                continue
            due = self._next_due.get(msg_id, 0.0)
            if t >= due:
                self._next_due[msg_id] = max(due + interval, t)
                self._send_stream(msg_id)

    # ---- transmit -----------------------------------------------------------------------

    def _refresh_signing_clock(self) -> None:
        s = self._mav.signing
        if s.sign_outgoing:
            now = int((time.time() - _SIGNING_EPOCH_UNIX_S) * 100_000)
            if now > s.timestamp:
                s.timestamp = now

    def _transmit(self, buf: bytes, raw: bool = False) -> None:
        tr = self._transport
        if tr is None or self.silent:
            return
        if not raw and self.drop_probability > 0 and self._rng.random() < self.drop_probability:
            self.stats["dropped"] = self.stats.get("dropped", 0) + 1
            return
        now = time.monotonic()
        dests = {a for a, seen in self._peers.items() if now - seen < 30.0}
        dests.update(self._targets)
        for addr in dests:
            with contextlib.suppress(OSError):
                tr.sendto(buf, addr)

    def _time_boot_ms(self) -> int:
        return int(self.sim_time_s * 1000.0) & 0xFFFFFFFF

    def _send_autopilot_version(self) -> None:
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
        # flight_sw_version: major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE
        version = (1 << 24 | 15 << 16 | 0 << 8 | 255) if not self._ardupilot else (4 << 24 | 6 << 16 | 255)
        zeros = bytes(8)
        self._mav.send(self._mav.autopilot_version_encode(
            caps, version, 0, 0, 0, zeros, zeros, zeros, 0, 0, 0x1000 + self.system_id))

    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode of the current mode."""
        if self._ardupilot:
            if self.fc.mode is FcMode.OFFBOARD:
                return self._ardu_guided_number
            return self._ardu_numbers.get(self.fc.mode, _ARDU_MODES[self.fc.mode])
        main, sub = _PX4_MODES[self.fc.mode]
        return main << 16 | sub << 24

    def _send_heartbeat(self) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.fc.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        autopilot = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA if self._ardupilot else mavlink.MAV_AUTOPILOT_PX4
        status = mavlink.MAV_STATE_ACTIVE if self.fc.armed else mavlink.MAV_STATE_STANDBY
        self._mav.send(self._mav.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR, autopilot, base, self.custom_mode(), status))

    def _ned_state(self) -> tuple[list[float], list[float], tuple[float, float, float], list[float]]:
        p: Sequence[float] | np.ndarray
        v: Sequence[float] | np.ndarray
        a: Sequence[float] | np.ndarray
        w: Sequence[float] | np.ndarray
        if self._estimate is not None:
            p, v, a, w = self._estimate()
        else:
            p, v, a, w = (self.plant.position_m, self.plant.velocity_m_s, self.plant.attitude_rad,
                          self.plant.body_rate_rad_s)
        pos = [float(p[0]), -float(p[1]), -float(p[2])]
        vel = [float(v[0]), -float(v[1]), -float(v[2])]
        yaw = -float(a[2])
        yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
        att = (float(a[0]), -float(a[1]), yaw)
        rate = [float(w[0]), -float(w[1]), -float(w[2])]
        return pos, vel, att, rate

    def _send_stream(self, msg_id: int) -> None:
        if self.sim_time_s < self._no_telemetry_until:
            return
        mav = self._mav
        tb = self._time_boot_ms()
        if msg_id in (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
                      mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, mavlink.MAVLINK_MSG_ID_HOME_POSITION):
            self._send_general(msg_id, tb)
            return
        if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED and not self.ekf_ready:
            return  # ArduCopter: no local position before the EKF has an origin
        if msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            remaining = max(0, 100 - int(self.sim_time_s / 60.0))
            mav.send(mav.sys_status_encode(0, 0, 0, 200, int(self.battery_v * 1000), 800,
                                           remaining, 0, 0, 0, 0, 0, 0))
            return
        pos, vel, att, rate = self._ned_state()
        if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            mav.send(mav.attitude_encode(tb, *att, *rate))
        elif msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            q = _quaternion_from_euler(*att)
            mav.send(mav.attitude_quaternion_encode(tb, *q, *rate))
        elif msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            if not self.fc.position_estimate_valid():
                return  # ArduPilot: no LOCAL_POSITION_NED before the EKF has an origin
            mav.send(mav.local_position_ned_encode(tb, *pos, *vel))

    def _send_general(self, msg_id: int, tb: int) -> None:
        """The messages a general client reads: global position, GPS, landed state, home."""
        mav = self._mav
        lat0, lon0, alt0 = _HOME_LAT_LON_ALT
        ready = self.ekf_ready
        if msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            landed = (mavlink.MAV_LANDED_STATE_ON_GROUND if not self.fc.armed or self.fc.landed()
                      else mavlink.MAV_LANDED_STATE_IN_AIR)
            mav.send(mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, landed))
            return
        if msg_id == mavlink.MAVLINK_MSG_ID_GPS_RAW_INT:
            fix = mavlink.GPS_FIX_TYPE_3D_FIX if ready else mavlink.GPS_FIX_TYPE_NO_FIX
            mav.send(mav.gps_raw_int_encode(int(self.sim_time_s * 1e6), fix, int(lat0 * 1e7),
                                            int(lon0 * 1e7), int(alt0 * 1000), 80, 120, 0, 0,
                                            12 if ready else 3))
            return
        if not ready:
            return
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            home = self.fc.home_m
            q = [1.0, 0.0, 0.0, 0.0]
            mav.send(mav.home_position_encode(int(lat0 * 1e7), int(lon0 * 1e7), int(alt0 * 1000),
                                              float(home[0]), -float(home[1]), -float(home[2]), q,
                                              0.0, 0.0, 0.0))
            return
        pos, vel, att, _ = self._ned_state()
        lat = lat0 + math.degrees(pos[0] / _EARTH_RADIUS_M)
        lon = lon0 + math.degrees(pos[1] / (_EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        rel = -pos[2] - float(self.fc.home_m[2])  # above home [m]
        heading = int(math.degrees(att[2]) % 360.0 * 100)
        mav.send(mav.global_position_int_encode(
            tb, int(lat * 1e7), int(lon * 1e7), int((alt0 - pos[2]) * 1000), int(rel * 1000),
            int(vel[0] * 100), int(vel[1] * 100), int(vel[2] * 100), heading))

    def _report(self, severity: int, text: str) -> None:
        """A status report of the autopilot: PX4 sends its refusals as events, the rest
        (and all of ArduCopter's) as STATUSTEXT."""
        if not self._ardupilot and "denied" in text.lower():
            self._send_event(severity, text)
        else:
            self._send_statustext(severity, text)

    def _send_event(self, severity: int, text: str) -> None:
        """One EVENT (libevents over MAVLink): id = component << 24 | a 24-bit sub id of
        the text; no arguments; log_levels = internal << 4 | external (both ``severity``)."""
        sub_id = sum((i + 1) * b for i, b in enumerate(text.encode())) & 0xFFFFFF
        self._event_seq = (self._event_seq + 1) & 0xFFFF
        self.sent_events.append((_EVENT_COMPONENT << 24 | sub_id, text))
        self._mav.send(_EventMessage(0, 0, _EVENT_COMPONENT << 24 | sub_id, self._time_boot_ms(),
                                     self._event_seq, (severity << 4) | severity, bytes(40)))

    def _send_statustext(self, severity: int, text: str) -> None:
        data = text.encode("utf-8")[:200]
        if len(data) <= 50:
            self._mav.send(self._mav.statustext_encode(severity, data))
            return
        self._text_id = self._text_id % 65535 + 1
        for i in range(0, len(data), 50):
            self._mav.send(self._mav.statustext_encode(severity, data[i:i + 50], self._text_id, i // 50))
        if len(data) % 50 == 0:
            self._mav.send(self._mav.statustext_encode(severity, b"", self._text_id, len(data) // 50))

    # ---- receive ------------------------------------------------------------------------

    def _count(self, kind: str) -> None:
        self.stats[kind] = self.stats.get(kind, 0) + 1

    def receive_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        """Handle one received datagram from ``addr`` (never raises)."""
        if self.sim_time_s < self._deaf_until:
            self._count("lost_link_down")
            return
        self._peers[addr] = time.monotonic()
        mav = self._mav
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:
            self._count("decode")
            msgs = []
        if mav.buf_len() > 0:
            self._count("truncated")
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        for m in msgs:
            t = m.get_type()
            if t == "BAD_DATA":
                self._count("signature" if "signature" in str(getattr(m, "reason", "")) else "bad_data")
                continue
            if t == "SET_ATTITUDE_TARGET":
                self.setpoints_from[addr] = self.setpoints_from.get(addr, 0) + 1
            self.received[t] = self.received.get(t, 0) + 1
            try:
                self._handle(m, t)
            except Exception:
                self._count("handler_error")

    def _for_us(self, m: Any) -> bool:
        return (m.target_system in (0, self.system_id)
                and m.target_component in (0, self.component_id))

    def _handle(self, m: Any, t: str) -> None:
        if t in ("COMMAND_LONG", "COMMAND_INT") and self._for_us(m):
            self.commands_received[int(m.command)] = self.commands_received.get(int(m.command), 0) + 1
            result = self._command(m if t == "COMMAND_LONG" else _CommandIntAsLong(m))
            if t == "COMMAND_LONG" and int(m.confirmation) < self.lose_first_acks:
                self._count("acks_lost")
                return
            self._mav.send(self._mav.command_ack_encode(
                m.command, int(result), 0, 0, m.get_srcSystem(), m.get_srcComponent()))
        elif t == "SET_ATTITUDE_TARGET" and self._for_us(m):
            self._attitude_target(m)
        elif t == "PARAM_REQUEST_READ" and self._for_us(m):
            name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
            name = name.rstrip("\x00")
            if int(m.param_index) >= 0:  # by index: the name is ignored (MAVLink param protocol)
                names = list(self.params)
                name = names[int(m.param_index)] if int(m.param_index) < len(names) else ""
            self._send_param(name)
        elif t == "PARAM_REQUEST_LIST" and self._for_us(m):
            for name in self.params:
                self._send_param(name)
        elif t == "LOG_REQUEST_LIST" and self._for_us(m):
            n = len(self.flight_logs)
            for log_id in range(max(1, int(m.start)), min(n, int(m.end)) + 1):
                self._mav.send(self._mav.log_entry_encode(log_id, n, n, 0, len(self.flight_logs[log_id - 1])))
            if n == 0:
                self._mav.send(self._mav.log_entry_encode(0, 0, 0, 0, 0))
        elif t == "LOG_REQUEST_DATA" and self._for_us(m):
            self._send_log_data(int(m.id), int(m.ofs), int(m.count))
        elif t in ("VISION_POSITION_ESTIMATE", "ODOMETRY"):
            self.last_mocap = m
        elif t == "PARAM_SET" and self._for_us(m):
            name = (m.param_id if isinstance(m.param_id, str) else m.param_id.decode()).rstrip("\x00")
            if name in self.params:
                self.params[name] = (float(m.param_value), self.params[name][1])
                self._send_param(name)

    def _send_log_data(self, log_id: int, ofs: int, count: int) -> None:
        """LOG_DATA for bytes [ofs, ofs + count) of a log, 90 bytes a message (count 0 at
        or past its end, as the protocol ends a log)."""
        if not 1 <= log_id <= len(self.flight_logs):
            return
        data = bytes(self.flight_logs[log_id - 1])
        end = min(len(data), ofs + count)
        if ofs >= len(data):
            self._mav.send(self._mav.log_data_encode(log_id, ofs, 0, bytes(90)))
            return
        for start in range(ofs, end, 90):
            chunk = data[start:min(start + 90, end)]
            self._mav.send(self._mav.log_data_encode(log_id, start, len(chunk), chunk.ljust(90, b"\x00")))

    def _send_param(self, name: str) -> None:
        if name not in self.params:
            return
        value, ptype = self.params[name]
        names = list(self.params)
        self._mav.send(self._mav.param_value_encode(
            name.encode(), value, ptype, len(names), names.index(name)))

    def _command(self, m: Any) -> CommandResult:
        fc = self.fc
        cmd = int(m.command)
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if m.param1 == 1.0:
                if not fc.armed and not self.ekf_ready:
                    self._report(mavlink.MAV_SEVERITY_CRITICAL, "PreArm: Need Position Estimate"
                                 if self._ardupilot else "Arming denied: no position estimate")
                    return CommandResult.DENIED
                return fc.arm()[0]
            return fc.disarm(force=int(m.param2) == _FORCE_DISARM_MAGIC)[0]
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(m.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return CommandResult.UNSUPPORTED
            if self._ardupilot:
                number = int(m.param2)
                if fc.params.model == "ardupilot" and number in _ARDU_MODEL_REQUEST:
                    return fc.enter_mode(_ARDU_MODEL_REQUEST[number])[0]
                mode = _ARDU_REQUEST.get(number)
                if mode is None:
                    return CommandResult.UNSUPPORTED
                res = fc.set_mode(mode)[0]
                if res is CommandResult.ACCEPTED and mode is FlightMode.OFFBOARD:
                    self._ardu_guided_number = number
                if res is CommandResult.ACCEPTED:
                    self._ardu_numbers[FcMode(mode.value)] = number
                return res
            key = (int(m.param2), int(m.param3))
            if key == (4, 2):
                return fc.takeoff(self.params["MIS_TAKEOFF_ALT"][0])[0]
            mode = _PX4_REQUEST.get(key)
            return CommandResult.UNSUPPORTED if mode is None else fc.set_mode(mode)[0]
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            if self._ardupilot:
                return fc.takeoff(float(m.param7), stay_in_mode=True)[0]
            alt = float(m.param7)
            # PX4: param7 is AMSL; the emulator's home is at 0 m AMSL.
            rel = self.params["MIS_TAKEOFF_ALT"][0] if math.isnan(alt) else alt - float(fc.home_m[2])
            return fc.takeoff(rel)[0]
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            return fc.land()[0]
        if cmd in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            wanted = (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
                      if cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES else int(m.param1))
            if wanted == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                self._send_autopilot_version()
                return CommandResult.ACCEPTED
            if wanted in self._defaults:
                self._send_stream(wanted)
                return CommandResult.ACCEPTED
            return CommandResult.UNSUPPORTED
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id = int(m.param1)
            if msg_id not in self._defaults:
                return CommandResult.DENIED
            interval_us = float(m.param2)
            if interval_us < 0:
                self.stream_intervals_s[msg_id] = None
            elif interval_us == 0:
                self.stream_intervals_s[msg_id] = self._defaults[msg_id]
            else:
                self.stream_intervals_s[msg_id] = max(interval_us * 1e-6, self.physics_dt_s,
                                                      1.0 / self._max_stream_hz)
            return CommandResult.ACCEPTED
        return CommandResult.UNSUPPORTED

    def _attitude_target(self, m: Any) -> None:
        mask = int(m.type_mask)
        q = [float(c) for c in m.q]
        u = float(m.thrust)
        self.last_setpoint_normalised = u
        if self._ardupilot:
            if self.fc.mode is not FcMode.OFFBOARD:
                self._count("setpoint_outside_guided")
                return
            reason = None
            if mask & _IGNORE_THROTTLE:
                reason = "setpoint_ignore_throttle"
            elif not mask & _IGNORE_ATTITUDE and abs(math.sqrt(sum(c * c for c in q)) - 1.0) > 1e-3:
                reason = "setpoint_bad_quaternion"
            elif (mask & _RATE_BITS) not in (0, _RATE_BITS):
                reason = "setpoint_mixed_rate_bits"
            if reason is not None:
                self._count(reason)
                self.fc.hold_position()  # ArduCopter: mode_guided.init(true)
                return
        if mask & _IGNORE_ATTITUDE:
            self._count("setpoint_ignore_attitude")
            return
        if not all(math.isfinite(c) for c in q) or math.sqrt(sum(c * c for c in q)) < 0.5:
            self._count("setpoint_bad_quaternion")
            return
        roll, pitch, yaw = _euler_from_quaternion(q)
        att = (roll, -pitch, -yaw)  # FRD in NED -> FLU in z-up
        rates = (0.0, 0.0, 0.0) if mask & _RATE_BITS else (
            float(m.body_roll_rate), -float(m.body_pitch_rate), -float(m.body_yaw_rate))
        p = self.fc.params
        weight = p.mass_kg * p.gravity_m_s2
        if self._ardupilot and not int(self.params["GUID_OPTIONS"][0]) & 8:
            u = min(max(u, 0.0), 1.0)
            climb = (u - 0.5) * 2.0 * (2.5 if u > 0.5 else 1.5)  # WPNAV_SPEED_UP / _DN
            self.fc.attitude_setpoint(att, climb_rate_m_s=climb, body_rate_rad_s=rates)
            return
        lo = -1.0 if self._ardupilot else 0.0
        u = min(max(u, lo), 1.0)
        thrust = max(0.0, u) / self.hover_thrust_normalised * weight
        self.fc.attitude_setpoint(att, thrust_n=thrust, body_rate_rad_s=rates)

    # ---- convenience --------------------------------------------------------------------

    def state_summary(self) -> dict[str, Any]:
        """Mode, armed flag and plant state (world z-up) for tests and logs."""
        return {
            "mode": self.fc.mode, "armed": self.fc.armed,
            "position_m": np.array(self.plant.position_m, dtype=float),
            "attitude_rad": np.array(self.plant.attitude_rad, dtype=float),
        }
