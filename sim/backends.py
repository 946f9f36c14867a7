"""In-process simulated backends of the device protocols of ``companion.drivers.base``.

:class:`SimAutopilot`, :class:`SimJointActuators` and :class:`SimForceSensor` read and write
one shared :class:`~companion.sim.world.SimWorld`. They never step it: whoever owns the
clock (a test, the app's scheduler, or ``world.run_realtime()`` as an asyncio task) calls
``world.step(dt_s)``; samples appear as the world advances. Every stamp is simulation time
``world.t_s`` [s]; every ``seq`` is the world's measurement counter of that sensor (it
starts at 0 with the world and grows by one per physics step, so a reader slower than
the physics sees gaps). ``health().last_sample_age_s`` is measured on the world clock, so
a sample goes stale only while the world runs (e.g. a frozen or dropped sensor).

No threads, no blocking: ``latest*()``/``send_*`` return at once; the async commands finish
at once (the simulated autopilot answers immediately), except ``SimForceSensor.tare``,
which waits (asyncio) for the clock owner to produce the samples it averages.

Units and frames are those of ``drivers/base.py`` (world z-up, body FLU, joint order).
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
from collections.abc import Sequence

from companion.drivers.base import (
    AsyncDevice,
    AttitudeSetpoint,
    AutopilotStatus,
    CommandRejectedError,
    CommandTimeoutError,
    DeviceHealth,
    ErrorCounter,
    Flavour,
    FlightMode,
    ForceSample,
    JointSample,
    JointTorqueCommand,
    MocapPose,
    ThrustTorqueSetpoint,
    VehicleState,
)
from companion.drivers.can.plausibility import ForceReadingGate, JointGateLimits, JointReplyGate
from companion.drivers.mavlink.plausibility import PlausibilityGate, PlausibilityLimits
from companion.sim.flight_controller import CommandResult, FcMode
from companion.sim.world import ForceMeasurement, JointMeasurement, PoseMeasurement, SimWorld

__all__ = ["SimAutopilot", "SimForceSensor", "SimJointActuators", "SimLinkStatus"]


def _finite(values: Sequence[float]) -> bool:
    return all(map(math.isfinite, values))


@dataclasses.dataclass(frozen=True, slots=True)
class SimLinkStatus:
    """The simulated autopilot's trust counters, as the MAVLink driver's ``link_status()``
    has them: vehicle states the plausibility gate refused so far (``implausible``, of
    which ``implausible_attitude`` / ``implausible_position``), refused in a row
    (``implausible_run``) and why the last one was."""

    implausible: int
    implausible_run: int
    implausible_attitude: int
    implausible_position: int
    last_implausible: str = ""


class SimAutopilot(AsyncDevice):
    """The simulated autopilot (world.flight_controller) behind the ``Autopilot`` protocol.

    Both output modes: ``send_attitude_target`` feeds the flight controller's inner
    attitude loop (``attitude`` mode), ``send_thrust_torque`` passes u1..u4 through
    (``thrust_torque`` mode); either is the offboard keep-alive. Commands follow the flight
    controller's PX4-like logic; a refusal raises :class:`CommandRejectedError` with the
    controller's reason. ``stream_hz`` [Hz]: the pose is sampled at this rate and held in
    between, as a MAVLink telemetry stream is (None: every physics step); the attitude and
    position counters of the state count the samples. ``link_timeout_s`` [s]: ``status().link_ok`` and
    ``health().connected`` turn False when the newest state is older than this on the
    world clock. While the world's autopilot link is cut (``world.set_autopilot_link``) the
    state and status freeze at their last values, ``link_ok`` is False, setpoints are lost
    (counted ``link_down``) and commands time out; with only the telemetry cut the state
    freezes and the rest goes through. ``status().autopilot_decision`` says when the flight
    controller is armed in a mode the companion's last command did not leave it in (its
    own failsafe), as the MAVLink driver does, so the supervisor never countermands it.

    Plausibility before belief, as in the MAVLink driver: every new state goes through the
    driver's own :class:`~companion.drivers.mavlink.plausibility.PlausibilityGate`
    (``plausibility``: the profile's ``safety.telemetry`` limits), attitude/rates and
    position/velocity each against the last accepted sample of its kind; a refused part
    keeps its last accepted values (both refused: the state does not move) and is counted
    in :meth:`link_status`, which the supervisor's ``telemetry_implausible`` rule reads.
    States forged in the autopilot's name (``world.forged_telemetry``, the
    ``telemetry_forged`` fault) are offered to the gate just before each genuine one, as
    a forger's frames arrive among the autopilot's stream.
    """

    flavour = Flavour.SIM

    def __init__(self, world: SimWorld, *, link_timeout_s: float = 0.5,
                 stream_hz: float | None = None,
                 plausibility: PlausibilityLimits | None = None) -> None:
        self.world = world
        self._gate = PlausibilityGate(plausibility if plausibility is not None else PlausibilityLimits())
        self.link_timeout_s = float(link_timeout_s)
        self.stream_period_s = 1.0 / stream_hz if stream_hz else 0.0
        self._next_stream_s = -math.inf
        self._streamed = 0
        self._errors = ErrorCounter()
        self._state: VehicleState | None = None
        self._samples = 0
        self._seq0 = 0
        self.mocap_poses = 0
        self._status: AutopilotStatus | None = None
        self._requested: FcMode | None = None  # the mode the companion's last command left it in
        self._last_seq = -1  # the world's pose measurement last received

    async def _open(self) -> None:
        self._seq0 = self.world.pose_measurement.seq

    async def _close(self) -> None:
        return None

    # ---- telemetry ------------------------------------------------------------------

    def latest_state(self) -> VehicleState | None:
        """Newest platform state through the pose model and the plausibility gate (None if
        never opened)."""
        w = self.world
        if self._is_open and w.autopilot_link_up and w.autopilot_telemetry_up:
            m = w.pose_measurement
            if self.stream_period_s:  # a telemetry stream: one sample per period, held
                if w.t_s >= self._next_stream_s - 1e-9:
                    self._next_stream_s = max(self._next_stream_s + self.stream_period_s, w.t_s)
                    self._streamed += 1
                    self._receive(m, self._streamed)
            elif self._state is None or self._last_seq != m.seq:
                self._receive(m, m.seq)
        return self._state

    def _receive(self, m: PoseMeasurement, n: int) -> None:
        """One new sample ``m`` (the ``n``-th of the stream): a forged one first if the
        world has a forger, then the genuine one, each through the gate."""
        self._last_seq = m.seq
        forged = self.world.forged_telemetry
        if forged is not None:
            self._believe(forged(m), n)
        self._believe(m, n)

    def _believe(self, m: PoseMeasurement, n: int) -> None:
        """``m`` becomes the state where the gate believes it (each part on its own)."""
        gate, old = self._gate, self._state
        att_ok = not gate.check_attitude(m.t_s, m.attitude_rad, m.body_rate_rad_s)
        pos_ok = not gate.check_position(m.t_s, m.position_m, m.velocity_m_s)
        if (att_ok and pos_ok) or old is None:
            self._state = VehicleState(m.t_s, m.seq, m.position_m, m.velocity_m_s,
                                       m.attitude_rad, m.body_rate_rad_s, n, n)
        elif att_ok:
            self._state = dataclasses.replace(
                old, stamp_s=m.t_s, seq=m.seq, attitude_rad=m.attitude_rad,
                body_rate_rad_s=m.body_rate_rad_s, attitude_seq=n)
        elif pos_ok:
            self._state = dataclasses.replace(
                old, stamp_s=m.t_s, seq=m.seq, position_m=m.position_m, velocity_m_s=m.velocity_m_s,
                position_seq=n)

    def link_status(self) -> SimLinkStatus:
        """The gate's counters (see :class:`SimLinkStatus`)."""
        g = self._gate
        return SimLinkStatus(g.rejected, g.run, g.rejected_attitude, g.rejected_position, g.last_reason)

    def _age_s(self) -> float:
        if not self._is_open:
            return math.inf
        w = self.world
        if not (w.autopilot_link_up and w.autopilot_telemetry_up):
            return w.t_s - (self._state.stamp_s if self._state is not None else -math.inf)
        return w.t_s - w.pose_measurement.t_s

    def status(self) -> AutopilotStatus:
        """Armed / mode / battery of the flight controller; link_ok while open, linked and
        fresh (frozen at the last values while the link is cut)."""
        w = self.world
        if not w.autopilot_link_up and self._status is not None:
            return dataclasses.replace(self._status, link_ok=False)
        fc = w.flight_controller
        texts = w.status_texts
        self._status = AutopilotStatus(
            stamp_s=w.t_s, armed=fc.armed, mode=fc.mode.flight_mode, battery_v=w.battery_v,
            link_ok=w.autopilot_link_up and self._age_s() < self.link_timeout_s,
            status_text=texts[-1][2] if texts else "",
            autopilot_decision=self._decision(),
        )
        return self._status

    def _decision(self) -> str:
        """``AutopilotStatus.autopilot_decision``, as the MAVLink driver judges it: armed in a
        mode the companion's last command did not leave it in (the offboard-loss failsafe,
        COM_OF_LOSS_T -> COM_OBL_RC_ACT on the PX4 model, HOLD on the ideal one). The
        autopilot's own plans are not decisions: TAKEOFF then HOLD (PX4 AUTO.TAKEOFF ->
        AUTO.LOITER), RETURN then LAND at home."""
        fc = self.world.flight_controller
        now, asked = fc.mode, self._requested
        if not fc.armed or asked is None or now is asked:
            return ""
        if (asked, now) in ((FcMode.TAKEOFF, FcMode.HOLD), (FcMode.RETURN, FcMode.LAND)):
            self._requested = now
            return ""
        return f"{now.name}: the autopilot left {asked.name} by itself"

    def health(self) -> DeviceHealth:
        age = self._age_s()
        fc = self.world.flight_controller
        samples = self.world.pose_measurement.seq - self._seq0 + 1 if self._is_open else 0
        return DeviceHealth(
            connected=self.world.autopilot_link_up and age < self.link_timeout_s,
            last_sample_age_s=age, samples=samples,
            error_counts=self._errors.snapshot(),
            detail=f"mode={fc.mode.name} armed={fc.armed}"
            + (f" last_error={self._errors.last_error}" if self._errors.last_error else ""),
        )

    # ---- setpoints ------------------------------------------------------------------

    def send_attitude_target(self, setpoint: AttitudeSetpoint) -> None:
        """Attitude [rad] + thrust [N] to the inner attitude loop; non-finite ones are
        dropped and counted (``invalid_setpoint``)."""
        self._require_open()
        if not self.world.autopilot_link_up:
            self._errors.count("link_down", "setpoint lost: link down")
            return
        if not (_finite((setpoint.thrust_n, *setpoint.attitude_rad, *setpoint.body_rate_rad_s))):
            self._errors.count("invalid_setpoint", f"non-finite {setpoint!r}")
            return
        self.world.flight_controller.attitude_setpoint(
            setpoint.attitude_rad, thrust_n=setpoint.thrust_n,
            body_rate_rad_s=setpoint.body_rate_rad_s,
        )

    def send_thrust_torque(self, setpoint: ThrustTorqueSetpoint) -> None:
        """u1 [N], u2..u4 [N m] straight to the plant (``thrust_torque`` mode)."""
        self._require_open()
        if not self.world.autopilot_link_up:
            self._errors.count("link_down", "setpoint lost: link down")
            return
        if not _finite((setpoint.thrust_n, *setpoint.torque_nm)):
            self._errors.count("invalid_setpoint", f"non-finite {setpoint!r}")
            return
        self.world.flight_controller.thrust_torque_setpoint(setpoint.thrust_n, setpoint.torque_nm)

    def send_mocap_pose(self, pose: MocapPose) -> None:
        """Accepted and counted; the simulated autopilot estimates from the truth."""
        self._require_open()
        self.mocap_poses += 1

    # ---- commands -------------------------------------------------------------------

    def _linked(self, command: str) -> None:
        self._require_open()
        if not self.world.autopilot_link_up:
            self._errors.count("timeout", f"{command}: link down")
            raise CommandTimeoutError(f"{command}: no answer (autopilot link down)")

    def _check(self, command: str, outcome: tuple[CommandResult, str]) -> None:
        result, text = outcome
        if result is not CommandResult.ACCEPTED:
            self._errors.count("rejected", f"{command}: {text}")
            raise CommandRejectedError(command, f"{result.name}: {text}")

    async def arm(self) -> None:
        self._linked("arm")
        self._check("arm", self.world.flight_controller.arm())
        self._requested = self.world.flight_controller.mode

    async def disarm(self, force: bool = False) -> None:
        self._linked("disarm")
        self._check("disarm", self.world.flight_controller.disarm(force=force))

    async def set_mode(self, mode: FlightMode) -> None:
        self._linked(f"set_mode {mode.name}")
        self._check(f"set_mode {mode.name}", self.world.flight_controller.set_mode(mode))
        self._requested = self.world.flight_controller.mode  # ArduCopter's HOLD is BRAKE

    async def takeoff(self, altitude_m: float) -> None:
        """Climb ``altitude_m`` [m] above home (PX4 semantics: TAKEOFF mode, then HOLD)."""
        self._linked("takeoff")
        self._check("takeoff", self.world.flight_controller.takeoff(altitude_m))
        self._requested = self.world.flight_controller.mode

    async def land(self) -> None:
        self._linked("land")
        self._check("land", self.world.flight_controller.land())
        self._requested = self.world.flight_controller.mode


class SimJointActuators(AsyncDevice):
    """The arm's simulated servos (world joint torque hold) behind ``JointActuators``.

    Readings are available whenever the device is open (the encoders answer in and out
    of torque mode). ``reply_timeout_s`` [s]: a joint whose reading is older than this at
    a ``send_torques`` counts a ``timeout``; ``link_timeout_s`` [s]: ``connected`` turns
    False when the oldest joint reading is older. ``max_temperature_c`` [°C]: hotter
    readings count ``over_temperature`` (once per episode); a new non-zero error code
    counts ``device_error``. Closing disables the servos (torque off).

    Plausibility before belief (``gate``: one :class:`JointGateLimits` per joint; None:
    every reading believed): each joint's new reading is a reply to the read that asked
    for it and goes through the CAN servo driver's own
    :class:`~companion.drivers.can.plausibility.JointReplyGate` (speed, torque against the
    last two commands, temperature rate, replies beyond those asked for). A refused reply
    is counted (``implausible``, ``excess_reply``; :meth:`implausible_total`) and not
    used: the joint keeps its last believed values and its reply age grows. Replies forged
    in a servo's name (``world.forged_joint_replies``, the ``servo_forged`` fault) arrive
    just before the genuine ones, as a rogue's frames on the bus.
    """

    def __init__(self, world: SimWorld, *, reply_timeout_s: float = 0.05,
                 link_timeout_s: float = 0.1, max_temperature_c: float = 80.0,
                 command_delay_ticks: int = 0, gate: Sequence[JointGateLimits] | None = None) -> None:
        """``command_delay_ticks`` (0 or 1): a command reaches the plant with the next one,
        as on an MIT servo bus at the loop rate (the servo answers a command with the state
        it had when the command arrived, and the next exchange is one period later)."""
        self.world = world
        n = world.joint_count
        if gate is not None and len(gate) != n:
            raise ValueError(f"gate: expected {n} joint limits, got {len(gate)}")
        self._gate = None if gate is None else JointReplyGate(gate)
        # per joint, the last believed reply (position, velocity, torque, temperature) and
        # its time, and the world's stamp of the last reading received
        self._believed: list[tuple[float, float, float, float]] = [(math.nan,) * 4] * n
        self._believed_t = [-math.inf] * n
        self._received_t = [-math.inf] * n
        self.command_delay_ticks = int(command_delay_ticks)
        self._delayed: tuple[float, ...] | None = None
        self.joint_count = world.joint_count
        self.reply_timeout_s = float(reply_timeout_s)
        self.link_timeout_s = float(link_timeout_s)
        self.max_temperature_c = float(max_temperature_c)
        self._errors = ErrorCounter()
        self._enabled = False
        self._sample: JointSample | None = None
        self._seq0 = 0
        self._err = [0] * self.joint_count
        self._hot = [False] * self.joint_count
        self._timed_out = [False] * self.joint_count

    async def _open(self) -> None:
        self._seq0 = self.world.joint_measurement.seq

    async def _close(self) -> None:
        if self._enabled:
            self.world.disable_servos()
        self._enabled = False
        if self._gate is not None:
            self._gate.enabled = False

    async def enable(self) -> None:
        """Torque mode on every joint."""
        self._require_open()
        self.world.enable_servos()
        self._enabled = True
        if self._gate is not None:
            self._gate.start_commands()

    async def disable(self) -> None:
        """Torque off on every joint."""
        self._require_open()
        self.world.disable_servos()
        self._enabled = False
        if self._gate is not None:
            self._gate.enabled = False

    def send_torques(self, command: JointTorqueCommand) -> None:
        """Hold ``command.torque_nm`` [N m] until the next one (or the servo timeout).

        Raises DeviceNotOpenError / ValueError (wrong joint count); everything else is
        counted in ``health()`` (``not_enabled``, ``invalid_command``, ``timeout``).
        """
        self._require_open()
        torques = command.torque_nm
        if len(torques) != self.joint_count:
            raise ValueError(f"expected {self.joint_count} torques, got {len(torques)}")
        if not self._enabled:
            self._errors.count("not_enabled", "send_torques before enable()")
            return
        if not _finite(torques):
            self._errors.count("invalid_command", f"non-finite torques {torques!r}")
            return
        now = self.world.t_s
        stamps = self.world.joint_measurement.stamp_s
        for i in range(self.joint_count):
            late = now - stamps[i] > self.reply_timeout_s
            if late and not self._timed_out[i]:
                self._errors.count("timeout", f"joint {i}: no reply")
            self._timed_out[i] = late
        if self._gate is not None:
            for i in range(self.joint_count):
                self._gate.commanded(i, torques[i])
        if self.command_delay_ticks:
            torques, self._delayed = (self._delayed or (0.0,) * self.joint_count), tuple(torques)
        self.world.command_joint_torques(torques)

    def latest(self) -> JointSample | None:
        """Newest joint reading, of the believed replies (None while closed and before the
        first open)."""
        if self._is_open:
            m = self.world.joint_measurement
            if self._sample is None or self._sample.seq != m.seq:
                if self._gate is None:
                    self._observe(m.temperature_c, m.error_code)
                    self._sample = JointSample(
                        stamp_s=max(m.stamp_s), seq=m.seq, position_rad=m.position_rad,
                        velocity_rad_s=m.velocity_rad_s, torque_nm=m.torque_nm,
                        temperature_c=m.temperature_c, error_code=m.error_code,
                    )
                else:
                    self._receive(m)
                    b = self._believed
                    temps = tuple(v[3] for v in b)
                    self._observe(temps, m.error_code)
                    self._sample = JointSample(
                        stamp_s=max(self._believed_t), seq=m.seq, position_rad=tuple(v[0] for v in b),
                        velocity_rad_s=tuple(v[1] for v in b), torque_nm=tuple(v[2] for v in b),
                        temperature_c=temps, error_code=m.error_code,
                    )
        return self._sample

    def _receive(self, m: JointMeasurement) -> None:
        """The replies of one reading: every joint with a new reading answers the read that
        asked for it; forged replies first, then the joints' own, each through the gate."""
        assert self._gate is not None
        fresh = [i for i in range(self.joint_count) if m.stamp_s[i] != self._received_t[i]]
        for i in fresh:
            self._gate.owe(i, math.inf)  # answered at once, below
            self._received_t[i] = m.stamp_s[i]
        forge = self.world.forged_joint_replies
        if forge is not None:
            for i, pos, vel, tau, temp in forge(m):
                self._reply(i, self.world.t_s, pos, vel, tau, temp)
        for i in fresh:
            self._reply(i, m.stamp_s[i], m.position_rad[i], m.velocity_rad_s[i], m.torque_nm[i],
                        m.temperature_c[i])

    def _reply(self, i: int, now: float, pos: float, vel: float, tau: float, temp: float) -> None:
        """One reply in joint ``i``'s name at ``now`` [s] (rad, rad/s, N m, °C): believed or
        counted."""
        gate = self._gate
        assert gate is not None
        if gate.excess(i, now):
            self._errors.count("excess_reply", f"joint {i}: a reply beyond the readings asked for")
            return
        why = gate.reason(i, now, pos, vel, tau)
        if why:
            self._errors.count("implausible", f"joint {i}: {why}")
            return
        temp, unconfirmed = gate.believe(i, now, pos, temp)
        if unconfirmed:
            self._errors.count("implausible", f"joint {i}: {unconfirmed}")
        self._believed[i] = (pos, vel, tau, temp)
        self._believed_t[i] = now

    def _observe(self, temps: Sequence[float], codes: Sequence[int]) -> None:
        for i in range(self.joint_count):
            if codes[i] != self._err[i]:
                if codes[i]:
                    self._errors.count("device_error", f"joint {i}: error {codes[i]}")
                self._err[i] = codes[i]
            hot = temps[i] > self.max_temperature_c
            if hot and not self._hot[i]:
                self._errors.count("over_temperature", f"joint {i}: {temps[i]:.0f} °C")
            self._hot[i] = hot

    def reply_age_s(self, joint_index: int) -> float:
        """Age [s, world clock] of one joint's newest (believed) reading (inf while closed)."""
        if not self._is_open:
            return math.inf
        if self._gate is not None:
            self.latest()
            return self.world.t_s - self._believed_t[joint_index]
        return self.world.t_s - self.world.joint_measurement.stamp_s[joint_index]

    def implausible_total(self) -> int:
        """Replies not believed so far: refused by the gate or beyond the readings asked
        for (0 without a gate)."""
        e = self._errors
        return e["implausible"] + e["excess_reply"]

    @property
    def implausible_counts(self) -> tuple[int, ...]:
        """Replies not believed so far, per joint."""
        return (0,) * self.joint_count if self._gate is None else tuple(self._gate.implausible)

    def health(self) -> DeviceHealth:
        """connected = open and every joint read within ``link_timeout_s`` (world clock);
        ``last_sample_age_s`` = age of the oldest joint's newest reading."""
        if not self._is_open:
            return DeviceHealth(False, math.inf, 0, self._errors.snapshot(), "closed",
                                implausible=self.implausible_total())
        m = self.world.joint_measurement
        if self._gate is None:
            self._observe(m.temperature_c, m.error_code)
            age = self.world.t_s - min(m.stamp_s)
        else:
            self.latest()
            age = self.world.t_s - min(self._believed_t)
        problems = [f"joint {i}: error {c}" for i, c in enumerate(m.error_code) if c]
        problems += [f"joint {i}: not answering" for i in sorted(self.world.dropped_joints)]
        if self._errors.last_error:
            problems.append(f"last: {self._errors.last_error}")
        return DeviceHealth(
            connected=age <= self.link_timeout_s, last_sample_age_s=age,
            samples=m.seq - self._seq0 + 1, error_counts=self._errors.snapshot(),
            detail="; ".join(problems), implausible=self.implausible_total(),
        )


class SimForceSensor(AsyncDevice):
    """The simulated end-effector force sensor behind ``ForceSensor``.

    Samples are the world's force measurements minus the tare offset (sensor frame: x the
    wall normal, positive pushing). ``link_timeout_s`` [s]: ``connected`` turns False when
    the newest sample is older on the world clock (e.g. ``world.freeze_force_sensor``).
    ``tare_timeout_s`` [s, wall clock]: how long ``tare`` waits for the world to produce
    its samples before raising :class:`CommandTimeoutError`.

    Plausibility before belief (``gate``: the CAN force driver's own
    :class:`~companion.drivers.can.plausibility.ForceReadingGate`; None: every reading
    believed): a reading sooner than half the sensor's period after the last believed one,
    or changing faster than the sensor's output can, is counted (``implausible``,
    :meth:`implausible_total`) and not used: the sample keeps the last believed reading,
    its ``seq`` and stamp. A reading forged in the sensor's name (``world.forged_force``,
    the ``force_forged`` fault) arrives just before each genuine one.
    """

    def __init__(self, world: SimWorld, *, link_timeout_s: float = 0.1,
                 tare_timeout_s: float = 2.0, gate: ForceReadingGate | None = None) -> None:
        self.world = world
        self._gate = gate
        self._seen_seq = -1  # the world's force measurement last received
        self._believed: ForceMeasurement | None = None
        self.link_timeout_s = float(link_timeout_s)
        self.tare_timeout_s = float(tare_timeout_s)
        self._errors = ErrorCounter()
        self._offset: tuple[float, ...] = (0.0,) * 6
        self._sample: ForceSample | None = None
        self._seq0 = 0

    async def _open(self) -> None:
        self._seq0 = self.world.force_measurement.seq

    async def _close(self) -> None:
        return None

    async def tare(self, samples: int = 50) -> None:
        """Average the next ``samples`` measurements (produced as the clock owner steps
        the world) and subtract them from then on."""
        self._require_open()
        if samples < 1:
            raise ValueError(f"samples must be >= 1, got {samples}")
        acc = [0.0] * 6
        got = 0
        loop = asyncio.get_running_loop()
        done: asyncio.Future[None] = loop.create_future()

        def on_sample(m: ForceMeasurement) -> None:
            # every world step's new sample, in order: the same tare on every run
            nonlocal got
            if got >= samples:
                return
            for k, v in enumerate((*m.force_n, *m.torque_nm)):
                acc[k] += v
            got += 1
            if got == samples:
                loop.call_soon_threadsafe(_finish)

        def _finish() -> None:
            if not done.done():
                done.set_result(None)

        self.world.force_listeners.append(on_sample)
        try:
            await asyncio.wait_for(done, self.tare_timeout_s)
        except TimeoutError:
            self._errors.count("timeout", "tare")
            raise CommandTimeoutError(
                f"tare: {got} of {samples} force samples in {self.tare_timeout_s} s "
                "(is anything stepping the world?)"
            ) from None
        finally:
            self.world.force_listeners.remove(on_sample)
        self._offset = tuple(a / samples for a in acc)
        self._sample = None

    def latest(self) -> ForceSample | None:
        """Newest tared sample of the believed readings (None while closed and before the
        first open)."""
        if self._is_open:
            m = self.world.force_measurement
            if self._gate is not None:
                if m.seq != self._seen_seq:
                    self._receive(m)
                if self._believed is None:
                    return self._sample
                m = self._believed
            if self._sample is None or self._sample.seq != m.seq:
                o = self._offset
                self._sample = ForceSample(
                    stamp_s=m.t_s, seq=m.seq,
                    force_n=(m.force_n[0] - o[0], m.force_n[1] - o[1], m.force_n[2] - o[2]),
                    torque_nm=(m.torque_nm[0] - o[3], m.torque_nm[1] - o[4],
                               m.torque_nm[2] - o[5]),
                )
        return self._sample

    def _receive(self, m: ForceMeasurement) -> None:
        """A new reading ``m``: a forged one first if the world has a rogue, then the
        sensor's own, each through the gate (times on the world clock)."""
        self._seen_seq = m.seq
        forge = self.world.forged_force
        if forge is not None:
            self._reading(forge(m))
        self._reading(m)

    def _reading(self, m: ForceMeasurement) -> None:
        gate = self._gate
        assert gate is not None
        raw = (*m.force_n, *m.torque_nm)
        why = gate.reason(raw, m.t_s, m.t_s)
        if why:
            self._errors.count("implausible", why)
            return
        gate.believe(raw, m.t_s, m.t_s)
        self._believed = m
        self._sample = None

    def implausible_total(self) -> int:
        """Readings not believed so far (0 without a gate)."""
        return self._errors["implausible"]

    def health(self) -> DeviceHealth:
        if not self._is_open:
            return DeviceHealth(False, math.inf, 0, self._errors.snapshot(), "closed",
                                implausible=self.implausible_total())
        m = self.world.force_measurement
        if self._gate is not None:
            self.latest()
            m = self._believed if self._believed is not None else m
        age = self.world.t_s - m.t_s
        return DeviceHealth(
            connected=age <= self.link_timeout_s, last_sample_age_s=age,
            samples=m.seq - self._seq0 + 1, error_counts=self._errors.snapshot(),
            detail=f"last: {self._errors.last_error}" if self._errors.last_error else "",
            implausible=self.implausible_total(),
        )
