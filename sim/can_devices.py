"""Wire-level emulators of the arm's CAN devices, answering frames on a python-can bus.

* :class:`MitServoEmulator`: N CubeMars AK servos in MIT mode. Each servo answers every
  command (and ENTER/EXIT/ZERO) with a reply frame on ``reply_id`` (byte 0 = its CAN ID),
  applies the MIT law ``tau = kp (p_des - p) + kd (v_des - v) + t_ff`` (clamped to its
  range) to the plant through a :class:`JointPort`, and zeroes its command after
  ``command_timeout_s`` without frames (the firmware's CAN timeout). Not in motor mode it
  applies no torque and does not answer ordinary commands.
* :class:`ForceSensorEmulator`: a Robotous RFT (or any sensor the DBC/spec describe):
  start/stop/bias commands, frame pairs streamed at ``rate_hz`` from a :class:`WrenchPort`.

* :class:`RogueCanParticipant`: a stranger on the bus (another python-can Bus instance on
  the same channel) that forges servo replies and sensor frames or floods the bus with
  random frames, for the attack tests of the drivers' plausibility checks.

Both devices run either on their own thread (``start()``/``stop()``, like a real device) or
synchronously (``handle(msg)``, ``emit_once()``, ``poll()``) for benches and unit tests.
Fault hooks allow later fault injection (error codes, over-temperature, dropped replies,
garbage, dropped/out-of-sequence sensor frames).

Imports: ``companion.drivers.base`` and the pure codecs of ``companion.drivers.can`` (the
emulator reuses their scaling), python-can, stdlib. Never the controllers.
"""

from __future__ import annotations

import logging
import math
import random
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol, runtime_checkable

import can

from companion.drivers.can.codec_errors import CanCodecError
from companion.drivers.can.force_codec import ForceDbcSpec, ForceFrameCodec, Wrench
from companion.drivers.can.mit_codec import (
    REPLY_LENGTHS,
    MitCommand,
    MitJointConfig,
    SpecialFrame,
    decode_command,
    encode_reply,
    special_frame,
)

__all__ = ["ForceSensorEmulator", "JointPort", "MitServoEmulator", "RogueCanParticipant", "WrenchPort"]

log = logging.getLogger(__name__)


@runtime_checkable
class JointPort(Protocol):
    """The plant side of the servos (joint frame: rad, rad/s, N·m; joint order)."""

    def joint_state(self) -> tuple[Sequence[float], Sequence[float], Sequence[float]]:
        """(positions rad, velocities rad/s, torques N·m) of every joint."""
        ...

    def apply_joint_torques(self, torques: Sequence[float]) -> None:
        """Apply these joint torques (N·m) until the next call."""
        ...


@runtime_checkable
class WrenchPort(Protocol):
    """The plant side of the force sensor (sensor frame)."""

    def contact_wrench(self) -> Sequence[float]:
        """(Fx, Fy, Fz in N, Tx, Ty, Tz in N·m) acting on the sensor now."""
        ...


def _channel_of(bus: can.BusABC | str) -> str | None:
    """The channel name a second participant opens to join ``bus`` (virtual buses)."""
    if isinstance(bus, str):
        return bus
    channel = getattr(bus, "channel_id", None)
    return channel if isinstance(channel, str) else None


def _own_bus(bus: can.BusABC | str) -> tuple[can.BusABC, bool]:
    if isinstance(bus, str):
        return can.Bus(interface="virtual", channel=bus), True
    return bus, False


class _Threaded:
    """Own receive/poll thread for an emulator (``start``/``stop``/context manager)."""

    _bus: can.BusABC
    _owns_bus: bool

    def __init__(self) -> None:
        self._thread: threading.Thread | None = None
        self._running = threading.Event()

    def handle(self, msg: can.Message) -> None:
        raise NotImplementedError

    def poll(self, now: float | None = None) -> None:
        raise NotImplementedError

    def _poll_interval(self) -> float:
        return 0.002

    def _run(self) -> None:
        while self._running.is_set():
            try:
                msg = self._bus.recv(timeout=self._poll_interval())
                if msg is not None:
                    self.handle(msg)
                self.poll()
            except Exception:  # an emulator thread must survive anything
                log.exception("%s thread error", type(self).__name__)

    def service(self, now: float) -> None:
        """Lockstep use (no thread): handle every frame waiting on the bus, then
        :meth:`poll` at ``now`` [s] (the caller's clock, e.g. the simulated world's)."""
        while (msg := self._bus.recv(timeout=0.0)) is not None:
            self.handle(msg)
        self.poll(now)

    def start(self) -> None:
        """Answer frames on a background thread until :meth:`stop`."""
        if self._thread is None:
            self._running.set()
            self._thread = threading.Thread(target=self._run, name=type(self).__name__, daemon=True)
            self._thread.start()

    def stop(self) -> None:
        """Stop the thread (and shut the bus down if the emulator opened it)."""
        self._running.clear()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._owns_bus:
            self._bus.shutdown()
            self._owns_bus = False

    def __enter__(self) -> _Threaded:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class MitServoEmulator(_Threaded):
    """N MIT-protocol servos (CubeMars AK) on one bus, driven by a :class:`JointPort`.

    ``joints`` are the same :class:`MitJointConfig` the host driver uses (CAN ID, ranges,
    mounting direction and zero offset, so the emulated encoder reads what the real one
    would; the temperature byte uses each joint's ``temperature_offset_c``).
    ``temperature_c`` [°C] is the initial servo temperature. ``reply_length``: 8 (CubeMars
    MIT mode), 7, or 6 (mini-cheetah firmware: no temperature, no error code).
    ``position_wraps``: the 16-bit position wraps at ±p_max (firmware that keeps counting)
    instead of saturating.
    """

    def __init__(
        self,
        bus: can.BusABC | str,
        joints: Sequence[MitJointConfig],
        port: JointPort,
        *,
        reply_id: int = 0x000,
        command_timeout_s: float = 0.1,
        temperature_c: float = 30.0,
        reply_length: int = 8,
        position_wraps: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__()
        if reply_length not in REPLY_LENGTHS:
            raise ValueError(f"reply_length must be one of {REPLY_LENGTHS}, got {reply_length}")
        self._bus, self._owns_bus = _own_bus(bus)
        self.channel = _channel_of(bus)
        self.joints = tuple(joints)
        self.reply_length = reply_length
        self.position_wraps = position_wraps
        self._port = port
        self._reply_id = reply_id
        self.reply_id = reply_id
        self._timeout_s = command_timeout_s
        self._clock = clock
        self._index = {j.can_id: i for i, j in enumerate(self.joints)}
        n = len(self.joints)
        self._lock = threading.Lock()
        self.enabled = [False] * n
        self.commands: list[MitCommand | None] = [None] * n
        self._last_frame = [-math.inf] * n
        self._encoder_zero = [0.0] * n  # motor-frame position that reads as 0
        self.temperature_c = [float(temperature_c)] * n
        self.error_code = [0] * n
        self._drop_replies = [0] * n
        self.silent = [False] * n
        self.applied_torque_nm = [0.0] * n  # joint frame
        self.frames_received = 0
        self.replies_sent = 0
        self.timeouts = 0

    # -- fault hooks -----------------------------------------------------------------

    def inject_error(self, joint_index: int, code: int) -> None:
        """Make a servo report ``code`` in byte 7 from now on (0 clears it)."""
        with self._lock:
            self.error_code[joint_index] = code

    def set_temperature(self, joint_index: int, temperature_c: float) -> None:
        """Set the temperature [°C] a servo reports."""
        with self._lock:
            self.temperature_c[joint_index] = temperature_c

    def set_silent(self, joint_index: int, silent: bool = True) -> None:
        """Make a servo stop answering (it still applies the commands it receives)."""
        with self._lock:
            self.silent[joint_index] = silent

    def drop_replies(self, joint_index: int, count: int) -> None:
        """Let a servo swallow its next ``count`` replies."""
        with self._lock:
            self._drop_replies[joint_index] += count

    def send_raw(self, data: bytes, arbitration_id: int | None = None) -> None:
        """Put an arbitrary frame on the bus (garbage, wrong DLC, unknown motor ID)."""
        aid = self._reply_id if arbitration_id is None else arbitration_id
        self._bus.send(can.Message(arbitration_id=aid, data=data, is_extended_id=False))

    # -- device behaviour ------------------------------------------------------------

    def _motor_state(self, i: int) -> tuple[float, float, float]:
        q, qd, _tau = self._port.joint_state()
        j = self.joints[i]
        p_m = j.direction * (q[i] - j.zero_offset_rad) - self._encoder_zero[i]
        return p_m, j.direction * qd[i], j.direction * self.applied_torque_nm[i]

    def _update_torques(self) -> None:
        """Evaluate every servo's MIT law and apply the joint torques to the port."""
        q, qd, _tau = self._port.joint_state()
        torques = []
        for i, j in enumerate(self.joints):
            cmd = self.commands[i]
            if not self.enabled[i] or cmd is None:
                torques.append(0.0)
                continue
            p_m = j.direction * (q[i] - j.zero_offset_rad) - self._encoder_zero[i]
            v_m = j.direction * qd[i]
            tau_m = (
                cmd.kp * (cmd.position_rad - p_m)
                + cmd.kd * (cmd.velocity_rad_s - v_m)
                + cmd.torque_ff_nm
            )
            t_max = j.limits.t_max_nm
            tau_m = min(max(tau_m, -t_max), t_max)
            torques.append(j.direction * tau_m)
        self.applied_torque_nm = torques
        self._port.apply_joint_torques(torques)

    def _reply(self, i: int) -> None:
        if self.silent[i]:
            return
        if self._drop_replies[i] > 0:
            self._drop_replies[i] -= 1
            return
        j = self.joints[i]
        p_m, v_m, t_m = self._motor_state(i)
        if self.position_wraps:
            span = 2.0 * j.limits.p_max_rad
            p_m = (p_m + j.limits.p_max_rad) % span - j.limits.p_max_rad
        data = encode_reply(
            j.can_id, p_m, v_m, t_m, self.temperature_c[i], self.error_code[i], j.limits,
            length=self.reply_length, temperature_offset_c=j.temperature_offset_c,
        )
        self._bus.send(can.Message(arbitration_id=self._reply_id, data=data, is_extended_id=False))
        self.replies_sent += 1

    def handle(self, msg: can.Message) -> None:
        """Process one frame as the servos would (commands to their IDs only)."""
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        i = self._index.get(msg.arbitration_id)
        if i is None:
            return
        with self._lock:
            self.frames_received += 1
            self._last_frame[i] = self._clock()
            data = bytes(msg.data)
            special = special_frame(data)
            if special is SpecialFrame.ENTER:
                self.enabled[i] = True
                self.commands[i] = None
                self._update_torques()
                self._reply(i)
            elif special is SpecialFrame.EXIT:
                self.enabled[i] = False
                self.commands[i] = None
                self._update_torques()
                self._reply(i)
            elif special is SpecialFrame.ZERO:
                p_m, _v, _t = self._motor_state(i)
                self._encoder_zero[i] += p_m
                self._reply(i)
            elif self.enabled[i]:
                try:
                    self.commands[i] = decode_command(data, self.joints[i].limits)
                except CanCodecError:
                    return  # the firmware ignores malformed commands
                self._update_torques()
                self._reply(i)

    def poll(self, now: float | None = None) -> None:
        """Firmware CAN timeout: zero the command of a servo that got no frame lately."""
        t = self._clock() if now is None else now
        with self._lock:
            changed = False
            for i in range(len(self.joints)):
                if self.commands[i] is not None and t - self._last_frame[i] > self._timeout_s:
                    self.commands[i] = None
                    self.timeouts += 1
                    changed = True
            if changed:
                self._update_torques()


class ForceSensorEmulator(_Threaded):
    """A streaming CAN F/T sensor (default Robotous RFT) fed by a :class:`WrenchPort`.

    Answers the DBC's start/stop/bias commands; while streaming it emits one reading
    every ``1 / rate_hz`` s from its thread (or per :meth:`poll`), or on demand with
    :meth:`emit_once`. ``streaming`` may also be set directly.
    """

    def __init__(
        self,
        bus: can.BusABC | str,
        port: WrenchPort,
        dbc_path: str | Path,
        *,
        spec: ForceDbcSpec | None = None,
        rate_hz: float = 200.0,
        field_prefix: str = "sim.force_sensor",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__()
        self._bus, self._owns_bus = _own_bus(bus)
        self.channel = _channel_of(bus)
        self.codec = ForceFrameCodec(dbc_path, field_prefix, spec)
        self._port = port
        self._period = 1.0 / rate_hz
        self._clock = clock
        self._lock = threading.Lock()
        self.streaming = False
        self.device_bias: tuple[float, ...] = (0.0,) * 6
        self.status = 0
        self._next_emit = -math.inf
        self._drop = 0
        self._half = 0
        self._swap = 0
        self._garbage = 0
        self.readings_sent = 0

    # -- fault hooks -----------------------------------------------------------------

    def drop_next(self, readings: int = 1) -> None:
        """Send nothing for the next ``readings`` readings."""
        with self._lock:
            self._drop += readings

    def send_first_half_only(self, readings: int = 1) -> None:
        """Send only the first frame of the next readings (the second is lost)."""
        with self._lock:
            self._half += readings

    def out_of_sequence_next(self, readings: int = 1) -> None:
        """Send the frames of the next readings in reverse order."""
        with self._lock:
            self._swap += readings

    def garbage_next(self, readings: int = 1) -> None:
        """Send the next readings' first frame truncated to 3 bytes (wrong DLC)."""
        with self._lock:
            self._garbage += readings

    # -- device behaviour ------------------------------------------------------------

    def handle(self, msg: can.Message) -> None:
        """Process one command frame as the sensor would."""
        if msg.arbitration_id != self.codec.command_frame_id or msg.is_error_frame:
            return
        try:
            code, param = self.codec.parse_command(msg.data)
        except CanCodecError:
            return
        spec = self.codec.spec
        with self._lock:
            if code == spec.start_command:
                self.streaming = True
                self._next_emit = -math.inf
            elif code == spec.stop_command:
                self.streaming = False
            elif code == spec.bias_command:
                self.device_bias = (
                    tuple(float(x) for x in self._port.contact_wrench()) if param else (0.0,) * 6
                )

    def emit_once(self) -> None:
        """Read the port and send one reading now (fault hooks apply)."""
        w = self._port.contact_wrench()
        b = self.device_bias
        vals = [float(w[k]) - b[k] for k in range(6)]
        frames = self.codec.encode_reading(
            Wrench((vals[0], vals[1], vals[2]), (vals[3], vals[4], vals[5]), self.status)
        )
        with self._lock:
            if self._drop:
                self._drop -= 1
                return
            if self._half:
                self._half -= 1
                frames = frames[:1]
            elif self._swap:
                self._swap -= 1
                frames = frames[::-1]
            elif self._garbage:
                self._garbage -= 1
                frames = [(frames[0][0], frames[0][1][:3]), *frames[1:]]
        for fid, data in frames:
            self._bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        self.readings_sent += 1

    def poll(self, now: float | None = None) -> None:
        """Emit a reading if streaming and one is due at ``rate_hz``."""
        t = self._clock() if now is None else now
        if self.streaming and t >= self._next_emit:
            on_time = math.isfinite(self._next_emit) and t - self._next_emit < self._period
            self._next_emit = (self._next_emit if on_time else t) + self._period
            self.emit_once()

    def _poll_interval(self) -> float:
        return min(self._period / 4, 0.002)


class RogueCanParticipant:
    """A stranger on a CAN bus: its own python-can Bus on the channel, sending forged frames.

    Nothing on CAN says who sent a frame, so this is what a compromised node, a wrongly
    configured device or a fault-injection tool can do. Every method sends real frames
    and returns how many it sent.
    """

    def __init__(self, bus: can.BusABC | str, *, seed: int = 1) -> None:
        self._bus, self._owns_bus = _own_bus(bus)
        self._rng = random.Random(seed)
        self.frames_sent = 0

    def _send(self, arbitration_id: int, data: bytes) -> None:
        self._bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))
        self.frames_sent += 1

    def forge_servo_reply(
        self,
        joint: MitJointConfig,
        position_rad: float,
        velocity_rad_s: float = 0.0,
        torque_nm: float = 0.0,
        temperature_c: float = 40.0,
        error_code: int = 0,
        *,
        reply_id: int = 0x000,
        count: int = 1,
    ) -> int:
        """Send ``count`` MIT replies in ``joint``'s name (motor frame values: rad, rad/s,
        N·m, °C) on ``reply_id``."""
        data = encode_reply(
            joint.can_id, position_rad, velocity_rad_s, torque_nm, temperature_c, error_code,
            joint.limits, temperature_offset_c=joint.temperature_offset_c,
        )
        for _ in range(count):
            self._send(reply_id, data)
        return count

    def forge_force_reading(self, codec: ForceFrameCodec, force_n: Sequence[float],
                            torque_nm: Sequence[float] = (0.0, 0.0, 0.0)) -> int:
        """Send one complete, well-formed reading (frame pair) of the sensor ``codec``
        describes, with the given values (N, N·m, sensor frame)."""
        frames = codec.encode_reading(Wrench(
            (float(force_n[0]), float(force_n[1]), float(force_n[2])),
            (float(torque_nm[0]), float(torque_nm[1]), float(torque_nm[2]))))
        for fid, data in frames:
            self._send(fid, data)
        return len(frames)

    def flood(self, count: int, ids: Sequence[int] | None = None) -> int:
        """``count`` frames with random payloads (random length 0..8) on random ``ids``
        (default: any standard ID)."""
        rng = self._rng
        for _ in range(count):
            fid = rng.choice(ids) if ids else rng.randrange(0x800)
            self._send(fid, bytes(rng.randrange(256) for _ in range(rng.randrange(9))))
        return count

    def shutdown(self) -> None:
        if self._owns_bus:
            self._bus.shutdown()
            self._owns_bus = False
