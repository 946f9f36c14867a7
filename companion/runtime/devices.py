"""Build the app's devices from its profile: one backend per device kind, chosen by name.

``sim`` backends share one :class:`~companion.sim.world.SimWorld`; ``mavlink`` and ``can``
backends are the real drivers. With ``wire=True`` the simulated devices are replaced by
the real drivers talking to the wire-level emulators (MAVLink 2 over loopback UDP, CAN on
a python-can ``virtual`` bus), which the same world drives. Backend modules are imported
only when a profile names them.
"""

from __future__ import annotations

import dataclasses
import itertools
import socket
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from companion.drivers.base import Autopilot, ForceSensor, JointActuators
from companion.profiles.app_profile import (
    AppProfile,
    CanForceDevice,
    CanJointsDevice,
    MavlinkDevice,
    ServoCfg,
    SimDevice,
)
from companion.profiles.profile import CONFIG_DIR

if TYPE_CHECKING:
    from companion.sim.world import SimWorld

_VIRTUAL_CHANNELS = itertools.count()
# the simulated wind's seed is the profile's sim.seed plus this (its gusts independent of the sensors')
WIND_SEED_OFFSET = 7919


@dataclass
class DeviceSet:
    """The three devices, the simulated world behind any sim device, and what to start/stop."""

    autopilot: Autopilot
    joints: JointActuators
    force_sensor: ForceSensor
    world: SimWorld | None = None
    physics_step: Callable[[float], None] | None = None  # advances the simulated world by dt [s]
    start: list[Callable[[], Awaitable[None]]] = field(default_factory=list)
    stop: list[Callable[[], Awaitable[None]]] = field(default_factory=list)
    description: dict[str, str] = field(default_factory=dict)
    # the wire emulators standing in for sim devices with --wire ("autopilot", "joints",
    # "force_sensor"), for fault injection
    emulators: dict[str, Any] = field(default_factory=dict)


def build_world(profile: AppProfile) -> SimWorld:
    """The simulated vehicle and wall, with the plant's parameter errors and sensor models."""
    from companion.sim.arm import ArmParams
    from companion.sim.contact import WallContact
    from companion.sim.disturbance import Wind, perturb_params
    from companion.sim.quadrotor import QuadrotorParams
    from companion.sim.sensors import build_sensor_models
    from companion.sim.world import SimWorld

    assert profile.sim is not None
    v, p, s = profile.vehicle, profile.plant, profile.sensors
    rng = np.random.default_rng(profile.sim.seed)
    body_mass = v.platform.mass_kg - sum(v.arm.link_masses_kg)
    quad = perturb_params(
        QuadrotorParams(
            mass_kg=body_mass,
            inertia_kg_m2=v.platform.inertia_kg_m2,
            gravity_m_s2=v.platform.gravity_m_s2,
            max_thrust_n=v.platform.max_thrust_n,
            max_torque_nm=v.platform.max_torque_nm,
        ),
        p.parameter_error,
        rng,
        exclude=("max_thrust_n", "max_torque_nm"),
    )
    arm = perturb_params(
        ArmParams(
            link_masses_kg=v.arm.link_masses_kg,
            link_lengths_m=v.arm.link_lengths_m,
            gravity_m_s2=v.platform.gravity_m_s2,
        ),
        p.parameter_error,
        rng,
        exclude=("link_lengths_m",),
    )
    arm = dataclasses.replace(arm, tool_mass_kg=p.tool_mass_kg)
    sensors = build_sensor_models(s, profile.sim.seed)
    fc = SimWorld.default_fc_params(
        quad, arm, max_torque_nm=v.platform.max_torque_nm, max_thrust_n=v.platform.max_thrust_n,
        **_autopilot_model_fields(profile),
    )
    wind = None
    if any(p.wind_m_s) or p.turbulence_m_s > 0.0:
        wind = Wind(p.wind_m_s, p.turbulence_m_s, correlation_time_s=p.turbulence_time_s,
                    drag_coefficient_n_s2_m2=p.wind_drag_n_s2_m2, seed=profile.sim.seed + WIND_SEED_OFFSET)
    return SimWorld(
        quad=quad,
        arm=arm,
        mount_offset_body_m=v.arm.mount_offset_m,
        wall=WallContact(profile.sim.wall_x_m, p.wall_stiffness_n_m, p.wall_damping_n_s_m),
        start_position_m=profile.sim.start_position_m,
        fc_params=fc,
        joint_torque_limit_nm=v.arm.torque_limit_nm,
        wind=wind,
        **sensors,
    )


def _autopilot_model_fields(profile: AppProfile) -> dict[str, Any]:
    """Flight-controller fields of the profile's simulated autopilot (``sim.autopilot_model``):
    ideal keeps ``sim.offboard_loss_timeout_s``; ardupilot / px4 take their stock mode
    settings with ``sim.autopilot_params`` applied (GUID_TIMEOUT / COM_OF_LOSS_T included)."""
    from companion.sim.autopilot_models import ArduCopterParams, apply_parameters
    from companion.sim.flight_controller import params_for_model

    assert profile.sim is not None
    sim = profile.sim
    model = sim.autopilot_model
    if model == "ideal":
        return {"offboard_loss_timeout_s": sim.offboard_loss_timeout_s}
    params = apply_parameters(model, dict(sim.autopilot_params))
    key = "ardupilot" if model == "ardupilot" else "px4"
    if isinstance(params, ArduCopterParams):
        params = dataclasses.replace(params, ekf_origin_delay_s=sim.autopilot_ekf_origin_delay_s)
    base = params_for_model(model, **{key: params})
    names = ("model", "ardupilot", "px4", "offboard_loss_timeout_s", "offboard_loss_action",
             "offboard_requires_stream", "takeoff_speed_m_s", "land_speed_m_s", "auto_disarm_s",
             "max_tilt_rad", "ekf_origin_delay_s")
    return {n: getattr(base, n) for n in names}


def _telemetry_limits(profile: AppProfile) -> Any:
    """The telemetry plausibility gate's limits from ``safety.telemetry`` (the MAVLink
    driver's and the in-process autopilot's gate alike)."""
    from companion.drivers.mavlink.plausibility import PlausibilityLimits

    tp = profile.safety.telemetry
    return PlausibilityLimits(
        max_rate_rad_s=tp.max_rate_rad_s, max_angular_accel_rad_s2=tp.max_angular_accel_rad_s2,
        max_speed_m_s=tp.max_speed_m_s, max_accel_m_s2=tp.max_accel_m_s2,
        attitude_margin_rad=tp.attitude_margin_rad, rate_margin_rad_s=tp.rate_margin_rad_s,
        position_margin_m=tp.position_margin_m, velocity_margin_m_s=tp.velocity_margin_m_s,
        enabled=tp.enabled)


def _mavlink(device: MavlinkDevice, profile: AppProfile, clock: Callable[[], float] = time.monotonic
             ) -> Autopilot:
    from companion.drivers.mavlink.autopilot import MavlinkAutopilot, MavlinkConfig

    rate = device.telemetry_rate_hz
    limits = _telemetry_limits(profile)
    rates = {"ATTITUDE": rate, "ATTITUDE_QUATERNION": 0.0, "LOCAL_POSITION_NED": rate, "SYS_STATUS": 2.0,
             "GPS_RAW_INT": 1.0}  # the GPS fix the preflight reports while it waits for the EKF
    config = MavlinkConfig(
        url=device.url,
        flavour=device.flavour,
        system_id=device.system_id,
        heartbeat_timeout_s=device.heartbeat_timeout_s,
        mass_kg=profile.vehicle.platform.mass_kg,
        hover_thrust_normalised=device.hover_thrust_normalised,
        max_thrust_n=profile.vehicle.platform.max_thrust_n,
        signing_key_file=device.signing_key_file,
        message_rates_hz=rates,
        plausibility=limits,
    )
    autopilot: Autopilot = MavlinkAutopilot(config, field_prefix="devices.autopilot", clock=clock)
    return autopilot


def _joint_configs(device: CanJointsDevice) -> list[Any]:
    from companion.drivers.can.mit_codec import MIT_PRESETS, MIT_TEMPERATURE_OFFSET_C, MitJointConfig

    return [
        MitJointConfig(
            can_id=s.can_id,
            limits=MIT_PRESETS[s.model],
            direction=s.direction,
            zero_offset_rad=s.zero_offset_rad,
            max_temperature_c=s.max_temperature_c,
            temperature_offset_c=(MIT_TEMPERATURE_OFFSET_C[s.model] if s.temperature_offset_c is None
                                  else s.temperature_offset_c),
            max_speed_rad_s=s.max_speed_rad_s,
        )
        for s in device.servos
    ]


def _wire_servos(channel: str) -> CanJointsDevice:
    """The servos standing in for the simulated joints on a wire (the default model)."""
    return CanJointsDevice(backend="can", interface="virtual", channel=channel,
                           servos=[ServoCfg(can_id=11 + i) for i in range(3)])


def _sim_joint_gate() -> list[Any]:
    """The in-process joints' plausibility limits: those of the servos that stand in for
    them with --wire (the CAN driver's gate, drivers/can/plausibility.py)."""
    from companion.drivers.can.plausibility import JointGateLimits

    return [JointGateLimits.from_mit(c) for c in _joint_configs(_wire_servos("sim"))]


def _sim_force_gate(profile: AppProfile) -> Any:
    """The in-process force sensor's plausibility gate: the CAN driver's, at the rate the
    world measures (every physics step), two of the sensor model's resolution steps as
    the quantisation allowance."""
    from companion.drivers.can.plausibility import MAX_FORCE_RATE_N_S, MAX_TORQUE_RATE_NM_S, ForceReadingGate

    assert profile.sim is not None
    step2 = 2.0 * profile.sensors.force_resolution_n if profile.sensors.enabled else 0.0
    rates = (MAX_FORCE_RATE_N_S,) * 3 + (MAX_TORQUE_RATE_NM_S,) * 3
    return ForceReadingGate(profile.sim.physics_rate_hz, rates, (step2,) * 6)


def _dbc_path(dbc: str) -> Path:
    path = Path(dbc)
    if not path.is_absolute() and not path.exists():
        path = CONFIG_DIR.parent / dbc
    return path


# the force-sensor emulator's output rate with --wire, and what its driver is told [Hz]
WIRE_FORCE_RATE_HZ = 1000.0


def build_devices(profile: AppProfile, wire: bool = False) -> DeviceSet:
    """Devices for ``profile``; ``wire`` routes simulated devices through the wire emulators."""
    d = profile.devices
    world = build_world(profile) if d.any_sim else None
    sim_world: Any = world  # only dereferenced on the sim branches, where it exists
    description: dict[str, str] = {}
    emulators: dict[str, Any] = {}
    start: list[Callable[[], Awaitable[None]]] = []
    stop: list[Callable[[], Awaitable[None]]] = []
    lockstep: list[Any] = []  # wire emulators stepped with the world
    mavlink_drivers: list[Any] = []  # read right after each physics step

    def world_clock() -> float:
        """The wire drivers' clock: the world's, as the in-process devices have (a stall of
        the desk computer stalls the emulators with it and is no sample age)."""
        return float(sim_world.t_s)

    physics_step: Callable[[float], None] | None = None if world is None else world.step

    autopilot: Autopilot
    if isinstance(d.autopilot, SimDevice) and not wire:
        from companion.sim.backends import SimAutopilot

        stream_hz = profile.sensors.pose_stream_hz if profile.sensors.enabled else None
        autopilot = SimAutopilot(sim_world, stream_hz=stream_hz, plausibility=_telemetry_limits(profile))
        description["autopilot"] = "sim (in-process)"
    elif isinstance(d.autopilot, SimDevice):
        from companion.drivers.mavlink.autopilot import load_signing_key
        from companion.sim.vehicle_emulator import VehicleEmulator

        assert profile.sim is not None  # a sim device has a sim world
        physics_hz = profile.sim.physics_rate_hz
        key_file = getattr(d.autopilot, "signing_key_file", None)
        # both ends hold the key: the emulator refuses unsigned, wrongly signed, replayed frames
        key = None if key_file is None else load_signing_key(key_file, "devices.autopilot.signing_key_file")
        port = _free_udp_port()
        fc_params = sim_world.flight_controller.params
        flavour: Literal["px4", "ardupilot"] = "ardupilot" if fc_params.model == "ardupilot" else "px4"
        emulator = VehicleEmulator(
            sim_world.platform_port,
            flavour=flavour,
            hover_thrust_normalised=fc_params.px4.hover_thrust if fc_params.model == "px4" else 0.5,
            port=port,
            realtime=False,
            physics_hz=physics_hz,  # one emulator step per world step: the world's clock
            fc_params=sim_world.flight_controller.params,
            estimate=lambda: _pose_sensor_reading(sim_world),  # the sensor model, as in-process
            signing_key=key,
            signing_required=key is not None,
        )
        # the emulator's flight controller steps the world; the app's physics loop drives it
        physics_step = _mavlink_lockstep(emulator)
        emulators["autopilot"] = emulator
        start.append(emulator.start)
        stop.append(emulator.stop)
        # telemetry at the platform loop's rate (loopback UDP carries it; a 921600 baud
        # serial link carries ATTITUDE and LOCAL_POSITION_NED at 250 Hz too)
        stream_hz = profile.sensors.pose_stream_hz or 250.0
        wire_device = MavlinkDevice(backend="mavlink", url=f"udpout:127.0.0.1:{port}",
                                    telemetry_rate_hz=stream_hz, signing_key_file=key_file,
                                    flavour=flavour)
        autopilot = _mavlink(wire_device, profile, clock=world_clock)
        description["autopilot"] = (f"mavlink driver <-> {flavour} vehicle emulator "
                                    f"({fc_params.model} model) on udp 127.0.0.1:{port}"
                                    + (" (signed)" if key is not None else ""))
        mavlink_drivers.append(autopilot)
    else:
        assert isinstance(d.autopilot, MavlinkDevice)
        autopilot = _mavlink(d.autopilot, profile)
        description["autopilot"] = f"mavlink {d.autopilot.url} ({d.autopilot.flavour})"

    joints: JointActuators
    force: ForceSensor
    channel = f"companion-wire-{next(_VIRTUAL_CHANNELS)}"
    if isinstance(d.joints, SimDevice) and not wire:
        from companion.sim.backends import SimJointActuators

        assert profile.sim is not None
        delay = profile.sim.joint_command_delay_ticks if profile.sensors.enabled else 0
        joints = SimJointActuators(sim_world, command_delay_ticks=delay, gate=_sim_joint_gate())
        description["joints"] = "sim (in-process)"
    elif isinstance(d.joints, SimDevice):
        from companion.drivers.can.bus import CanBusConfig
        from companion.drivers.can.servos import CanJointActuators
        from companion.sim.can_devices import MitServoEmulator

        configs = _joint_configs(_wire_servos(channel))
        servo_emulator = MitServoEmulator(channel, configs, sim_world.joint_port, clock=lambda: sim_world.t_s)
        emulators["joints"] = servo_emulator
        lockstep.append(servo_emulator)
        stop.append(_device_stop(servo_emulator))
        joints = CanJointActuators(CanBusConfig("virtual", channel, polled=True), configs, "devices.joints",
                                   clock=world_clock)
        description["joints"] = "CAN driver <-> MIT servo emulators on a virtual bus"
    else:
        assert isinstance(d.joints, CanJointsDevice)
        from companion.drivers.can.bus import CanBusConfig
        from companion.drivers.can.servos import CanJointActuators

        joints = CanJointActuators(
            CanBusConfig(d.joints.interface, d.joints.channel, d.joints.bitrate),
            _joint_configs(d.joints),
            "devices.joints",
        )
        description["joints"] = f"CAN {d.joints.interface}:{d.joints.channel}"

    if isinstance(d.force_sensor, SimDevice) and not wire:
        from companion.sim.backends import SimForceSensor

        force = SimForceSensor(sim_world, gate=_sim_force_gate(profile))
        description["force_sensor"] = "sim (in-process)"
    elif isinstance(d.force_sensor, SimDevice):
        from companion.drivers.can.bus import CanBusConfig
        from companion.drivers.can.force_sensor import CanForceSensor
        from companion.sim.can_devices import ForceSensorEmulator

        dbc = _dbc_path("config/can/robotous_rft.dbc")
        force_emulator = ForceSensorEmulator(channel, sim_world.wrench_port, dbc, rate_hz=WIRE_FORCE_RATE_HZ,
                                             clock=lambda: sim_world.t_s)
        emulators["force_sensor"] = force_emulator
        lockstep.append(force_emulator)
        stop.append(_device_stop(force_emulator))
        # the driver knows the rate, as onboard (devices.force_sensor.rate_hz): a reading
        # sooner than half a period after the last is someone else's
        force = CanForceSensor(CanBusConfig("virtual", channel, polled=True), dbc, "devices.force_sensor",
                               rate_hz=WIRE_FORCE_RATE_HZ, clock=world_clock)
        description["force_sensor"] = "CAN driver <-> force-sensor emulator on a virtual bus"
    else:
        assert isinstance(d.force_sensor, CanForceDevice)
        from companion.drivers.can.bus import CanBusConfig
        from companion.drivers.can.force_sensor import CanForceSensor

        force = CanForceSensor(
            CanBusConfig(d.force_sensor.interface, d.force_sensor.channel, d.force_sensor.bitrate),
            _dbc_path(d.force_sensor.dbc),
            "devices.force_sensor",
            rate_hz=d.force_sensor.rate_hz,
        )
        description["force_sensor"] = f"CAN {d.force_sensor.interface}:{d.force_sensor.channel}"

    if lockstep or mavlink_drivers:
        physics_step = _with_emulators(physics_step, lockstep, sim_world, mavlink_drivers)
    return DeviceSet(autopilot, joints, force, world, physics_step, start, stop, description, emulators)


def _with_emulators(step: Callable[[float], None] | None, emulators: list[Any], world: Any,
                    mavlink_drivers: list[Any]) -> Callable[[float], None]:
    """The physics step, then every CAN emulator serviced on the world's clock (a servo
    answers within its firmware's ~0.1 ms, not whenever a Python thread gets the GIL) and
    the telemetry the step sent read by the MAVLink driver (a 250 Hz stream's sample is
    ~0.4 ms in flight on a 921600 baud link, not "whenever the event loop looks", which
    changes from tick to tick when a tick runs late)."""

    def step_and_service(dt: float) -> None:
        if step is not None:
            step(dt)
        for emulator in emulators:
            emulator.service(world.t_s)
        for driver in mavlink_drivers:
            driver.poll()

    return step_and_service


def _mavlink_lockstep(emulator: Any) -> Callable[[float], None]:
    """One emulator physics step, after handling the setpoints the app sent since the last."""

    def step(dt: float) -> None:
        emulator.poll()
        emulator.step(dt)

    return step


def _pose_sensor_reading(world: Any) -> tuple[Any, Any, Any, Any]:
    m = world.pose_measurement
    return m.position_m, m.velocity_m_s, m.attitude_rad, m.body_rate_rad_s


def _device_stop(device: Any) -> Callable[[], Awaitable[None]]:
    async def stop() -> None:
        device.stop()

    return stop


def _free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that is free right now (for the loopback emulator)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])
