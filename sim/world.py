"""SimWorld: the one simulated world behind the in-process backends and the wire emulators.

It owns

* the plant: a :class:`~companion.sim.coupled.CoupledPlant` (quadrotor + 3-link arm under
  the platform + optional wall), resting on the ground at ``start_position_m``;
* the simulated autopilot: a :class:`~companion.sim.flight_controller.FlightController`
  driving the platform through :attr:`SimWorld.platform_port`, a
  :class:`~companion.sim.flight_controller.PlatformPlantPort` whose ``step`` advances the
  whole world (plant with the currently held joint torques, servo timeouts, sensors);
* the joint servos' held torque command, zeroed while the servos are disabled, for a
  dropped joint, and after ``servo_command_timeout_s`` without a command (the firmware's
  CAN timeout, 0.1 s by default);
* the sensor models (pose, joint encoders, force sensor), sampled once per physics step;
* fault hooks (used by ``companion.safety.injection``): a frozen or NaN force sensor, a
  dropped joint, servo error codes and temperatures, the autopilot link and battery
  voltage (read by the sim autopilot), the wall's position, an external wrench;
* the simulation clock ``t_s`` [s] (the plant's clock).

Time: nothing here runs by itself. Whoever owns the clock calls :meth:`SimWorld.step`
(a test, the app's scheduler, or :meth:`SimWorld.run_realtime` as an asyncio task); the
in-process backends in :mod:`companion.sim.backends` only read and write the world.

Wire emulators can be driven by the same world instead:

* ``VehicleEmulator(world.platform_port, ...)``: the emulator's own FlightController then
  steps the world through the port (call the emulator's ``step``, not ``world.step``; do
  not use :class:`~companion.sim.backends.SimAutopilot` at the same time);
* ``MitServoEmulator(bus, joints, world.joint_port)``: the emulator applies its MIT law and
  its own timeout; while the port is in use, its torques replace the world's servo logic;
* ``ForceSensorEmulator(bus, world.wrench_port, dbc)``: streams the measured wrench.

Sensor frame of the force sensor (docs/conventions.md): x = wall normal, positive when the
tool pushes; y, z along world y, z (a level tool); the wrench is the force the tool exerts
on the wall (the reaction of the Eq. 37 contact force, with friction if any) plus an
optional extra ``sensor load`` (e.g. a tool weight or a test push). The force-sensor model
(bias, noise, quantisation, delay) acts on the normal force x; the other components are
passed through exactly.

Imports: numpy, stdlib and companion.sim only (never the controllers).
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.sim.arm import ArmParams
from companion.sim.contact import WallContact
from companion.sim.coupled import CoupledPlant
from companion.sim.disturbance import Wind
from companion.sim.flight_controller import FlightController, FlightControllerParams
from companion.sim.quadrotor import QuadrotorParams
from companion.sim.sensors import (
    ForceSensorModel,
    JointEncoderModel,
    PoseSensorModel,
    build_sensor_models,
)

__all__ = ["ForceMeasurement", "JointMeasurement", "PoseMeasurement", "SimWorld"]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class PoseMeasurement:
    """Platform state through the pose model (world z-up, body FLU; m, m/s, rad, rad/s)."""

    t_s: float
    seq: int
    position_m: Vec3
    velocity_m_s: Vec3
    attitude_rad: Vec3
    body_rate_rad_s: Vec3


ForgedReply = tuple[int, float, float, float, float]  # joint, rad, rad/s, N m, °C


@dataclass(frozen=True, slots=True)
class JointMeasurement:
    """Joint state through the encoder model (rad, rad/s), applied torque [N m], °C.

    ``stamp_s`` holds each joint's newest reading time [s] (a dropped joint stops updating).
    """

    seq: int
    stamp_s: tuple[float, ...]
    position_rad: tuple[float, ...]
    velocity_rad_s: tuple[float, ...]
    torque_nm: tuple[float, ...]
    temperature_c: tuple[float, ...]
    error_code: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class ForceMeasurement:
    """Wrench at the sensor (sensor frame, see module docstring): N and N m."""

    t_s: float
    seq: int
    force_n: Vec3
    torque_nm: Vec3


def _vec3(v: Sequence[float] | np.ndarray) -> Vec3:
    return (float(v[0]), float(v[1]), float(v[2]))


class _PlatformPort:
    """PlatformPlantPort view of the world: ``step`` advances the whole world."""

    def __init__(self, world: SimWorld) -> None:
        self._world = world

    @property
    def t_s(self) -> float:
        return self._world.t_s

    @property
    def position_m(self) -> np.ndarray:
        return self._world.plant.position_m

    @property
    def velocity_m_s(self) -> np.ndarray:
        return self._world.plant.velocity_m_s

    @property
    def attitude_rad(self) -> np.ndarray:
        return self._world.plant.attitude_rad

    @property
    def body_rate_rad_s(self) -> np.ndarray:
        return self._world.plant.body_rate_rad_s

    def step(
        self,
        dt_s: float,
        thrust_n: float,
        torque_nm: Sequence[float],
        ext_force_world_n: Sequence[float] = (0.0, 0.0, 0.0),
        ext_torque_body_nm: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None:
        self._world._physics_step(dt_s, thrust_n, torque_nm, ext_force_world_n, ext_torque_body_nm)


class _JointPort:
    """``companion.sim.can_devices.JointPort`` view: true joint state, torques applied as-is."""

    def __init__(self, world: SimWorld) -> None:
        self._world = world

    def joint_state(self) -> tuple[Sequence[float], Sequence[float], Sequence[float]]:
        w = self._world
        with w._lock:
            return tuple(w.plant.q.tolist()), tuple(w.plant.qd.tolist()), w.applied_joint_torque_nm

    def apply_joint_torques(self, torques: Sequence[float]) -> None:
        w = self._world
        with w._lock:
            w._port_torque = tuple(float(t) for t in torques)


class _WrenchPort:
    """``companion.sim.can_devices.WrenchPort`` view: the measured sensor wrench."""

    def __init__(self, world: SimWorld) -> None:
        self._world = world

    def contact_wrench(self) -> Sequence[float]:
        m = self._world.force_measurement
        return (*m.force_n, *m.torque_nm)


class SimWorld:
    """The shared simulated world (see module docstring). All units SI.

    quad, arm: plant parameters. mount_offset_body_m: arm base joint in the body frame [m].
    wall: a :class:`WallContact`, or the wall's x position [m] (default stiffness and
    damping), or None for no wall. start_position_m: platform position [m] (on the ground
    at z = 0 by default); q0: initial joint angles [rad]. fc_params: the simulated
    autopilot's parameters (default: its model mass and inertia are the plant's, arm
    included). pose_model / encoder_model / force_model: sensor models (default: exact).
    sensor_settings: optional settings object (``companion.profiles.profile.SensorsCfg`` or the same
    attributes) from which :func:`~companion.sim.sensors.build_sensor_models` builds any
    model not given explicitly, seeded with ``sensor_seed``.
    servo_command_timeout_s: the servos zero their command after this long without one
    [s] (None: never). joint_torque_limit_nm: per-joint |torque| limit [N m] (None: none).
    servo_temperature_c: the temperature every servo reports [°C]. status_text_history:
    how many autopilot status texts to keep. wind: a :class:`~companion.sim.disturbance.Wind`
    (mean wind and gusts as drag on the platform; None: still air).
    """

    def __init__(
        self,
        *,
        quad: QuadrotorParams | None = None,
        arm: ArmParams | None = None,
        mount_offset_body_m: Sequence[float] = (0.0, 0.0, -0.1),
        wall: WallContact | float | None = None,
        start_position_m: Sequence[float] = (0.0, 0.0, 0.0),
        q0: Sequence[float] = (0.0, 0.0, 0.0),
        fc_params: FlightControllerParams | None = None,
        pose_model: PoseSensorModel | None = None,
        encoder_model: JointEncoderModel | None = None,
        force_model: ForceSensorModel | None = None,
        sensor_settings: Any = None,
        sensor_seed: int = 0,
        servo_command_timeout_s: float | None = 0.1,
        joint_torque_limit_nm: Sequence[float] | None = None,
        servo_temperature_c: float = 30.0,
        ground: bool = True,
        status_text_history: int = 64,
        wind: Wind | None = None,
    ) -> None:
        quad = quad if quad is not None else QuadrotorParams()
        wall_model = WallContact(float(wall)) if isinstance(wall, (int, float)) else wall
        self.plant = CoupledPlant(
            quad, arm, mount_offset_body_m=mount_offset_body_m, wall=wall_model, q0=q0,
            position_m=start_position_m, ground=ground,
        )
        self.joint_count = 3
        if fc_params is None:
            fc_params = self.default_fc_params(quad, arm)
        if sensor_settings is not None:
            built = build_sensor_models(sensor_settings, sensor_seed)
            pose_model = pose_model if pose_model is not None else built["pose_model"]
            encoder_model = encoder_model if encoder_model is not None else built["encoder_model"]
            force_model = force_model if force_model is not None else built["force_model"]
        self.pose_model = pose_model if pose_model is not None else PoseSensorModel()
        self.encoder_model = encoder_model if encoder_model is not None else JointEncoderModel()
        self.force_model = force_model if force_model is not None else ForceSensorModel()
        self.servo_command_timeout_s = servo_command_timeout_s
        self.joint_torque_limit_nm = (
            None if joint_torque_limit_nm is None else tuple(float(v) for v in joint_torque_limit_nm)
        )
        self._lock = threading.RLock()
        n = self.joint_count
        # Servo state.
        self.servos_enabled = False
        self._joint_cmd: tuple[float, ...] | None = None
        self._joint_cmd_t = -math.inf
        self._port_torque: tuple[float, ...] | None = None
        self.applied_joint_torque_nm: tuple[float, ...] = (0.0,) * n
        self.servo_timeouts = 0
        self.servo_temperature_c = [float(servo_temperature_c)] * n
        self.servo_error_code = [0] * n
        self.dropped_joints: set[int] = set()
        # Faults and loads.
        self._force_frozen_until = -math.inf
        self.force_reads_nan = False
        self.autopilot_link_up = True  # heartbeat, telemetry and commands get through
        self.autopilot_telemetry_up = True  # vehicle state messages get through
        # forgers in the devices' names (None: none), read by the in-process backends: a
        # forged vehicle state made from each genuine one, delivered just before it
        self.forged_telemetry: Callable[[PoseMeasurement], PoseMeasurement] | None = None
        # replies forged in the servos' names, (joint, rad, rad/s, N m, °C) each, with each reading
        self.forged_joint_replies: Callable[[JointMeasurement], list[ForgedReply]] | None = None
        # a force reading forged in the sensor's name, just before each genuine one
        self.forged_force: Callable[[ForceMeasurement], ForceMeasurement] | None = None
        self.battery_v = 16.4  # what the autopilot reports [V] (4S pack)
        self.sensor_load: tuple[float, ...] = (0.0,) * 6
        self.ext_force_world_n: Vec3 = (0.0, 0.0, 0.0)
        self.ext_torque_body_nm: Vec3 = (0.0, 0.0, 0.0)
        # wind and gusts as drag on the platform (None or inactive: no force at all)
        self.wind = wind if wind is not None and wind.active else None
        self.steps = 0
        # called (under the world's lock) with every new force measurement: lets a
        # backend wait for samples on the world's steps rather than on a timer
        self.force_listeners: list[Callable[[ForceMeasurement], None]] = []
        # Ports and the autopilot.
        self.platform_port = _PlatformPort(self)
        self.joint_port = _JointPort(self)
        self.wrench_port = _WrenchPort(self)
        self.flight_controller = FlightController(self.platform_port, fc_params)
        self.status_texts: deque[tuple[float, int, str]] = deque(maxlen=status_text_history)
        # Initial measurements (seq 0) so backends have a sample before the first step.
        self._pose_seq = self._joint_seq = self._force_seq = -1
        self._joint_stamp = [self.t_s] * n
        self._joint_values: list[tuple[float, float]] = [(0.0, 0.0)] * n
        self.pose_measurement = self._measure_pose()
        self.joint_measurement = self._measure_joints()
        self.force_measurement = self._measure_force()

    @staticmethod
    def default_fc_params(quad: QuadrotorParams | None = None, arm: ArmParams | None = None,
                          **overrides: Any) -> FlightControllerParams:
        """Flight-controller parameters whose vehicle model (mass with the arm and tool,
        inertia, limits) matches the plant; ``overrides`` set any other field."""
        quad = quad if quad is not None else QuadrotorParams()
        arm = arm if arm is not None else ArmParams()
        fields: dict[str, Any] = {
            "mass_kg": quad.mass_kg + sum(arm.link_masses_kg) + arm.tool_mass_kg,
            "gravity_m_s2": quad.gravity_m_s2, "inertia_kg_m2": quad.inertia_kg_m2,
            "max_thrust_n": quad.max_thrust_n, "max_torque_nm": quad.max_torque_nm,
        }
        fields.update(overrides)
        return FlightControllerParams(**fields)

    # ---- clock ----------------------------------------------------------------------

    @property
    def t_s(self) -> float:
        """Simulation time [s]."""
        return float(self.plant.t_s)

    @property
    def weight_n(self) -> float:
        """Weight of the whole vehicle (platform + arm + tool) [N]."""
        return self.plant.total_mass_kg * float(self.plant.quad_params.gravity_m_s2)

    def step(self, dt_s: float) -> None:
        """Advance the world by one physics step of ``dt_s`` [s]: the flight controller's
        mode logic and inner loop, the plant (held joint torques), servos and sensors."""
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        self.flight_controller.update(dt_s)
        events = self.flight_controller.events
        if events:
            for severity, text in events:
                self.status_texts.append((self.t_s, severity, text))
            events.clear()

    def run_for(self, duration_s: float, dt_s: float) -> None:
        """Step ``round(duration_s / dt_s)`` times [s]."""
        for _ in range(max(0, round(duration_s / dt_s))):
            self.step(dt_s)

    async def run_realtime(self, dt_s: float = 0.002, *, speed: float = 1.0,
                           max_lag_s: float = 0.1) -> None:
        """Step the world against the wall clock until cancelled (an asyncio task).

        ``speed`` scales simulation time to wall time; if the world falls more than
        ``max_lag_s`` [s] behind it drops the backlog instead of catching up.
        """
        wall0 = time.monotonic()
        sim0 = self.t_s
        while True:
            target = sim0 + (time.monotonic() - wall0) * speed
            if target - self.t_s > max_lag_s:
                sim0 += target - self.t_s - max_lag_s
                target = sim0 + (time.monotonic() - wall0) * speed
            while self.t_s + 0.5 * dt_s <= target:
                self.step(dt_s)
            await asyncio.sleep(dt_s / speed)

    # ---- servos ---------------------------------------------------------------------

    def enable_servos(self) -> None:
        """Enter torque mode (no torque until the first command)."""
        with self._lock:
            self.servos_enabled = True
            self._joint_cmd = None

    def disable_servos(self) -> None:
        """Torque off on every joint; the held command is dropped."""
        with self._lock:
            self.servos_enabled = False
            self._joint_cmd = None

    def command_joint_torques(self, torques: Sequence[float]) -> None:
        """Hold these joint torques [N m] (joint order) from now until the next command,
        the servo timeout or disable. Ignored while the servos are disabled."""
        if len(torques) != self.joint_count:
            raise ValueError(f"expected {self.joint_count} torques, got {len(torques)}")
        with self._lock:
            if self.servos_enabled:
                self._joint_cmd = tuple(map(float, torques))
                self._joint_cmd_t = self.t_s

    def release_joint_port(self) -> None:
        """Stop using the torques a wire emulator applied through :attr:`joint_port`."""
        with self._lock:
            self._port_torque = None

    def _effective_joint_torque(self) -> tuple[float, ...]:
        n = self.joint_count
        if self._port_torque is not None:
            torque = list(self._port_torque)
        else:
            timeout = self.servo_command_timeout_s
            if (self._joint_cmd is not None and timeout is not None
                    and self.t_s - self._joint_cmd_t > timeout):
                self._joint_cmd = None
                self.servo_timeouts += 1
            if not self.servos_enabled or self._joint_cmd is None:
                torque = [0.0] * n
            else:
                torque = list(self._joint_cmd)
        lim = self.joint_torque_limit_nm
        for i in range(n):
            if i in self.dropped_joints:
                torque[i] = 0.0
            elif lim is not None:
                torque[i] = min(lim[i], max(-lim[i], torque[i]))
        return tuple(torque)

    # ---- fault hooks and loads ------------------------------------------------------

    def freeze_force_sensor(self, duration_s: float) -> None:
        """The force sensor sends nothing for ``duration_s`` [s] of simulation time (its
        measurement freezes; a ForceSensorEmulator on :attr:`wrench_port` would keep
        streaming the frozen value: use the emulator's own hooks for wire faults)."""
        self._force_frozen_until = self.t_s + float(duration_s)

    def set_force_nan(self, nan: bool = True) -> None:
        """The force sensor reports NaN for the normal force while ``nan`` is set."""
        self.force_reads_nan = bool(nan)

    def set_autopilot_link(self, up: bool = True, telemetry_up: bool = True) -> None:
        """Cut or restore the link to the simulated autopilot: ``up`` False loses
        everything (heartbeat, telemetry, setpoints, commands); ``telemetry_up`` False loses
        the vehicle state messages only. Read by :class:`~companion.sim.backends.SimAutopilot`."""
        self.autopilot_link_up = bool(up)
        self.autopilot_telemetry_up = bool(telemetry_up)

    def forge_telemetry(self, forge: Callable[[PoseMeasurement], PoseMeasurement] | None) -> None:
        """A forger in the autopilot's name: ``forge(m)`` is the vehicle state it sends just
        before each genuine one ``m`` (None: no forger). Read by
        :class:`~companion.sim.backends.SimAutopilot`; the wire has no forger here."""
        self.forged_telemetry = forge

    def forge_joint_replies(self, forge: Callable[[JointMeasurement], list[ForgedReply]] | None) -> None:
        """A rogue in the servos' names: ``forge(m)`` lists the replies (joint, position rad,
        velocity rad/s, torque N m, temperature °C; joint frame) it sends just before the
        servos answer reading ``m`` (None: no rogue). Read by
        :class:`~companion.sim.backends.SimJointActuators`."""
        self.forged_joint_replies = forge

    def forge_force(self, forge: Callable[[ForceMeasurement], ForceMeasurement] | None) -> None:
        """A rogue in the force sensor's name: ``forge(m)`` is the reading it sends just
        before each genuine one ``m`` (None: no rogue). Read by
        :class:`~companion.sim.backends.SimForceSensor`."""
        self.forged_force = forge

    def set_battery_voltage(self, volts: float) -> None:
        """The battery voltage the autopilot reports [V]."""
        self.battery_v = float(volts)

    def move_wall(self, x_wall_m: float) -> None:
        """Move the wall plane to x = ``x_wall_m`` [m] (world), e.g. a surge or a give."""
        with self._lock:
            wall = self.plant.wall
            if wall is None:
                raise ValueError("the world has no wall")
            self.plant.wall = dataclasses.replace(wall, x_wall_m=float(x_wall_m))

    def drop_joint(self, index: int, dropped: bool = True) -> None:
        """Joint ``index`` stops answering (its reading freezes) and applies no torque."""
        with self._lock:
            if dropped:
                self.dropped_joints.add(index)
            else:
                self.dropped_joints.discard(index)

    def set_servo_error(self, index: int, code: int) -> None:
        """Servo ``index`` reports error ``code`` (0 clears it); the torque is unaffected."""
        with self._lock:
            self.servo_error_code[index] = int(code)

    def set_servo_temperature(self, index: int, temperature_c: float) -> None:
        """Servo ``index`` reports ``temperature_c`` [°C]."""
        with self._lock:
            self.servo_temperature_c[index] = float(temperature_c)

    def set_sensor_load(self, wrench: Sequence[float]) -> None:
        """Extra wrench on the force sensor (Fx, Fy, Fz N, Tx, Ty, Tz N m; sensor frame),
        added to the contact wrench, e.g. a tool's weight or a test push."""
        if len(wrench) != 6:
            raise ValueError(f"expected 6 wrench components, got {len(wrench)}")
        with self._lock:
            self.sensor_load = tuple(float(v) for v in wrench)

    def set_external_wrench(self, force_world_n: Sequence[float] = (0.0, 0.0, 0.0),
                            torque_body_nm: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """External force [N, world] and torque [N m, body] on the platform, e.g. wind."""
        self.ext_force_world_n = _vec3(force_world_n)
        self.ext_torque_body_nm = _vec3(torque_body_nm)

    # ---- physics --------------------------------------------------------------------

    def _physics_step(
        self,
        dt_s: float,
        thrust_n: float,
        torque_nm: Sequence[float],
        ext_force_world_n: Sequence[float],
        ext_torque_body_nm: Sequence[float],
    ) -> None:
        with self._lock:
            joint_torque = self._effective_joint_torque()
            self.applied_joint_torque_nm = joint_torque
            ef, et = self.ext_force_world_n, self.ext_torque_body_nm
            if self.wind is not None:
                fw = self.wind.force(self.t_s, self.plant.velocity_m_s)
                ef = (ef[0] + float(fw[0]), ef[1] + float(fw[1]), ef[2] + float(fw[2]))
            self.plant.step(
                dt_s, thrust_n, torque_nm, joint_torque,
                ext_force_world_n=[float(ext_force_world_n[i]) + ef[i] for i in range(3)],
                ext_torque_body_nm=[float(ext_torque_body_nm[i]) + et[i] for i in range(3)],
            )
            self.steps += 1
            self.pose_measurement = self._measure_pose()
            self.joint_measurement = self._measure_joints()
            if self.t_s >= self._force_frozen_until:
                m = self.force_measurement = self._measure_force()
                for listener in self.force_listeners:
                    listener(m)

    def _measure_pose(self) -> PoseMeasurement:
        t_s = float(self.plant.t_s)
        pos, att, vel, rate = self.pose_model.measure_floats(t_s, *self.plant.pose_floats())
        self._pose_seq += 1
        return PoseMeasurement(t_s, self._pose_seq, pos, vel, att, rate)

    def _measure_joints(self) -> JointMeasurement:
        t_s = float(self.plant.t_s)
        dropped = self.dropped_joints
        self._joint_seq += 1
        if self.joint_count == 3 and not dropped:  # every joint answers: this sample as it is
            q, qd = self.encoder_model.measure_floats(*self.plant.joint_floats())
            self._joint_values = [(q[0], qd[0]), (q[1], qd[1]), (q[2], qd[2])]
            stamps: tuple[float, ...] = (t_s, t_s, t_s)
            self._joint_stamp = [t_s, t_s, t_s]
            position: tuple[float, ...] = q
            velocity: tuple[float, ...] = qd
        else:
            qa, qda = self.encoder_model.measure(self.plant.q, self.plant.qd)
            for i in range(self.joint_count):
                if i not in dropped:
                    self._joint_values[i] = (float(qa[i]), float(qda[i]))
                    self._joint_stamp[i] = t_s
            stamps = tuple(self._joint_stamp)
            position = tuple(v[0] for v in self._joint_values)
            velocity = tuple(v[1] for v in self._joint_values)
        return JointMeasurement(
            seq=self._joint_seq,
            stamp_s=stamps,
            position_rad=position,
            velocity_rad_s=velocity,
            torque_nm=self.applied_joint_torque_nm,
            temperature_c=tuple(self.servo_temperature_c),
            error_code=tuple(self.servo_error_code),
        )

    def contact_wrench(self) -> tuple[float, ...]:
        """True wrench at the sensor (sensor frame, N and N m): contact reaction + load."""
        f = self.plant.tool_force_floats  # force of the wall on the tool (world)
        load = self.sensor_load
        return (
            -f[0] + load[0], -f[1] + load[1], -f[2] + load[2],
            load[3], load[4], load[5],
        )

    def _measure_force(self) -> ForceMeasurement:
        w = self.contact_wrench()
        fx = self.force_model.measure(self.t_s, w[0])
        if self.force_reads_nan:
            fx = math.nan
        self._force_seq += 1
        return ForceMeasurement(self.t_s, self._force_seq, (fx, w[1], w[2]), (w[3], w[4], w[5]))
