"""The onboard app's profile: vehicle, gains, devices (one backend per device), rates, mission.

One YAML file (with ``include:``) says everything the app needs; it is validated before
anything is opened or armed, and every problem is reported as
``FILE: FIELD: PROBLEM (allowed: RANGE)`` with exit status 2.

Devices are chosen per kind by ``backend``: ``sim`` (the in-process simulated world),
``mavlink`` (the Pixhawk), ``can`` (the servos or the force sensor), so a real autopilot
can fly with a simulated arm, or a real arm run on the bench against a simulated platform.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, model_validator

from companion.profiles.profile import (
    CONFIG_DIR,
    ArmControl,
    EstimationCfg,
    PlantCfg,
    PlatformControl,
    ProfileError,
    SensorsCfg,
    Strict,
    Vec3,
    Vehicle,
    _f,
    apply_overrides,
    load_yaml_tree,
    validate_tree,
)
from companion.safety.faults import InjectedFault

APP_DIR = CONFIG_DIR / "app"
DEFAULT_SIM_PROFILE = APP_DIR / "sim.yaml"


class SimDevice(Strict):
    backend: Literal["sim"]


class SimAutopilotDevice(SimDevice):
    signing_key_file: str | None = Field(
        None, description="with --wire: MAVLink 2 signing key (32 raw bytes or 64 hex digits) of "
        "the vehicle emulator and the driver; unsigned, wrongly signed and replayed frames are refused")


class MavlinkDevice(Strict):
    backend: Literal["mavlink"]
    url: str = Field(description="udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or serial:DEVICE:BAUD")
    flavour: Literal["px4", "ardupilot"] = "px4"
    system_id: int = _f(1, unit="-", ge=1, le=255)
    heartbeat_timeout_s: float = _f(1.3, unit="s", gt=0.2, le=10.0)
    hover_thrust_normalised: float = _f(0.5, unit="-", gt=0.05, lt=0.95)
    signing_key_file: str | None = None
    telemetry_rate_hz: float = _f(
        250.0, unit="Hz", gt=0.0, le=1000.0,
        doc="ATTITUDE and LOCAL_POSITION_NED requested at this rate (the contact was validated at 250 Hz)")
    offboard_loss_timeout_s: float = _f(
        1.0, unit="s", gt=0.0, le=5.0,
        doc="preflight: the autopilot's offboard-loss timeout (ArduCopter GUID_TIMEOUT, PX4 COM_OF_LOSS_T) "
            "must not exceed this (PX4's default is 1 s, ArduCopter's 3 s)")
    battery_cells: int | None = _f(
        None, unit="cells", ge=1, le=14,
        doc="preflight: the pack's cell count (PX4 BAT1_N_CELLS, and the voltage per cell); null = no check")
    log_download_url: str | None = Field(
        default=None, description="after the flight, the autopilot's newest log is downloaded with MAVSDK "
                                  "over this MAVLink endpoint (e.g. udpout://127.0.0.1:14551, a second "
                                  "mavlink-router endpoint) next to flight.mcap; null = not downloaded")
    set_parameters: bool = Field(
        default=False, description="preflight may set GUID_OPTIONS bit 3, the offboard-loss timeout and "
                           "BAT1_N_CELLS on the autopilot to what this profile says")


class ServoCfg(Strict):
    can_id: int = _f(unit="-", ge=1, le=127)
    model: Literal["AK80-9", "AK60-6", "AK70-10"] = "AK80-9"
    direction: Literal[1, -1] = 1
    zero_offset_rad: float = _f(0.0, unit="rad", ge=-3.2, le=3.2)
    max_temperature_c: float = _f(80.0, unit="degC", gt=0.0, le=150.0)
    temperature_offset_c: float | None = _f(
        None, unit="degC", ge=0.0, le=100.0,
        doc="reply byte 6 = degC + this (null: the model's, 40 for the shipped models)")
    max_speed_rad_s: float | None = _f(
        None, unit="rad/s", gt=0.0, le=50.0,
        doc="fastest the joint really turns; faster replies are not believed (null: the model's range)")


class CanJointsDevice(Strict):
    backend: Literal["can"]
    interface: str = Field(
        "socketcan", description="python-can interface (socketcan on the Pi, virtual in tests)"
    )
    channel: str = "can0"
    bitrate: int = _f(1_000_000, unit="bit/s", ge=10_000, le=1_000_000)
    servos: list[ServoCfg] = Field(min_length=3, max_length=3)


class CanForceDevice(Strict):
    backend: Literal["can"]
    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = _f(1_000_000, unit="bit/s", ge=10_000, le=1_000_000)
    dbc: str = Field("config/can/robotous_rft.dbc", description="DBC file of the sensor's frames")
    rate_hz: float = _f(200.0, unit="Hz", gt=0.0, le=2000.0,
                        doc="the sensor's output rate (RFT default 200 Hz); faster readings are not believed")


AutopilotDevice = Annotated[SimAutopilotDevice | MavlinkDevice, Field(discriminator="backend")]
JointsDevice = Annotated[SimDevice | CanJointsDevice, Field(discriminator="backend")]
ForceDevice = Annotated[SimDevice | CanForceDevice, Field(discriminator="backend")]


class Devices(Strict):
    autopilot: AutopilotDevice
    joints: JointsDevice
    force_sensor: ForceDevice

    @property
    def any_sim(self) -> bool:
        return any(isinstance(d, SimDevice) for d in (self.autopilot, self.joints, self.force_sensor))


class AppCfg(Strict):
    mission: str = Field(description="mission name in config/missions or a YAML path")
    controller: Literal["ngftsmc", "rbfnn-paper", "rbfnn"] = "rbfnn"
    log_rate_hz: float = _f(50.0, unit="Hz", ge=1.0, le=500.0)
    status_rate_hz: float = _f(5.0, unit="Hz", ge=0.1, le=50.0)
    log_dir: str = Field("runs/app", description="folder for the flight log and summary")
    on_stop: Literal["land", "hold"] = "land"
    stop_release_s: float = _f(1.0, unit="s", gt=0.0, le=10.0, doc="force ramp-down on SIGTERM")
    stop_retract_s: float = _f(2.0, unit="s", gt=0.0, le=20.0, doc="arm retract on SIGTERM")
    stow_joints_rad: Vec3 = _f((0.0, 0.0, 0.0), unit="rad", doc="arm posture when stowed")
    wall_estimation_rate_1_s: float = _f(
        0.5, unit="1/s", ge=0.0, le=2.0, doc="integral of the force error into the wall position (0 = off)")


PlatformChoice = Literal["on_stop", "land", "hold"]


class SafetyReactions(Strict):
    """What the autopilot is told once the arm is safe, per fault (``on_stop``: ``app.on_stop``).

    After a pilot takeover the platform is always left to the pilot (no choice here)."""

    link_loss: Literal["land", "hold"] = "land"
    contact_force: PlatformChoice = "on_stop"
    penetration: PlatformChoice = "on_stop"
    force_sensor: PlatformChoice = "on_stop"
    servo: PlatformChoice = "on_stop"
    controller: PlatformChoice = "on_stop"
    loop_overrun: PlatformChoice = "on_stop"
    battery_low: PlatformChoice = "land"
    geofence: PlatformChoice = "hold"
    joint_implausible: PlatformChoice = "on_stop"
    force_implausible: PlatformChoice = "on_stop"
    telemetry_implausible: Literal["land", "hold"] = "hold"


class GeofenceCfg(Strict):
    """Box the vehicle must stay in (world frame, z up)."""

    min_m: Vec3 = _f((-10.0, -10.0, -1.0), unit="m", doc="lower corner")
    max_m: Vec3 = _f((10.0, 10.0, 10.0), unit="m", doc="upper corner")

    @model_validator(mode="after")
    def _ordered(self) -> GeofenceCfg:
        for axis, name in enumerate("xyz"):
            if not self.min_m[axis] < self.max_m[axis]:
                raise ValueError(
                    f"{name}: min_m must be below max_m, got {self.min_m[axis]} >= {self.max_m[axis]}")
        return self

    def contains(self, position_m: Sequence[float]) -> bool:
        """``position_m`` [m] (world, z up) inside the box, faces included."""
        return all(lo <= v <= hi for v, lo, hi in zip(position_m, self.min_m, self.max_m, strict=True))

    def describe(self) -> str:
        """``x -1 .. 2.5, y ... m (safety.geofence)`` for an error message."""
        bounds = zip("xyz", self.min_m, self.max_m, strict=True)
        axes = ", ".join(f"{n} {lo:g} .. {hi:g}" for n, lo, hi in bounds)
        return f"{axes} m; safety.geofence"


class TelemetryPlausibilityCfg(Strict):
    """What the vehicle can physically do between two telemetry samples (the MAVLink
    driver refuses a state beyond it: drivers/mavlink/plausibility.py) and when refusals
    become the ``telemetry_implausible`` fault."""

    enabled: bool = True
    max_rate_rad_s: float = _f(6.0, unit="rad/s", gt=0.5, le=50.0,
                               doc="body rate (PX4 MC_ROLLRATE_MAX default 220 deg/s = 3.8 rad/s)")
    max_angular_accel_rad_s2: float = _f(
        800.0, unit="rad/s^2", gt=1.0, le=10_000.0,
        doc="(rotor torque 6 N m + the arm's reaction, joint 1's 18 N m) / 0.032 kg m^2 = 750")
    max_speed_m_s: float = _f(15.0, unit="m/s", gt=0.5, le=100.0, doc="PX4 MPC_XY_VEL_MAX default 12 m/s")
    max_accel_m_s2: float = _f(40.0, unit="m/s^2", gt=1.0, le=500.0,
                               doc="max thrust / mass + g: 60 N / 2.32 kg + 9.81 = 36")
    attitude_margin_rad: float = _f(0.05, unit="rad", gt=0.0, le=0.5, doc="noise and jitter allowance")
    rate_margin_rad_s: float = _f(0.5, unit="rad/s", gt=0.0, le=10.0, doc="noise and jitter allowance")
    position_margin_m: float = _f(0.05, unit="m", gt=0.0, le=1.0, doc="noise and jitter allowance")
    velocity_margin_m_s: float = _f(0.3, unit="m/s", gt=0.0, le=5.0, doc="noise and jitter allowance")
    implausible_run: int = _f(5, unit="samples", ge=1, le=10_000, doc="refused in a row: the fault")
    implausible_count: int = _f(20, unit="samples", ge=1, le=100_000,
                                doc="refused within implausible_window_s: the fault")
    implausible_window_s: float = _f(0.5, unit="s", gt=0.0, le=60.0)


class SafetyCfg(Strict):
    """The safety supervisor's limits (companion.safety.supervisor) and the fault reactions' timing."""

    force_to_zero_s: float = _f(0.02, unit="s", gt=0.001, le=0.5,
                                doc="after a fault the contact force is below 0.5 N within this")
    force_ramp_s: float = _f(0.005, unit="s", gt=0.0, le=0.5,
                             doc="the commanded force ramps to zero over this (<= force_to_zero_s)")
    backoff_m: float = _f(0.02, unit="m", gt=0.0, le=0.1, doc="tool pulled back off the wall after a fault")
    backoff_s: float = _f(0.2, unit="s", gt=0.001, le=2.0, doc="time for that back-off")
    quick_retract_s: float = _f(0.3, unit="s", gt=0.05, le=5.0,
                                doc="retract time when the platform is not ours (link loss, pilot)")
    force_stale_s: float = _f(0.010, unit="s", gt=0.0, le=1.0, doc="no new force sample for this long")
    force_jump_n: float = _f(10.0, unit="N", gt=0.0, le=500.0, doc="largest plausible change between samples")
    telemetry_timeout_s: float = _f(0.1, unit="s", gt=0.0, le=5.0, doc="no new vehicle state for this long")
    contact_pose_stale_s: float = _f(
        0.04, unit="s", gt=0.0, le=1.0,
        doc="pressing on the wall and no new vehicle state for this long (below telemetry_timeout_s): "
            "the force off and the arm folded before the link loss is declared (pose_stale); a few "
            "periods of the autopilot's pose stream, so its jitter does not end a contact")
    retract_clear_m: float = _f(
        0.08, unit="m", gt=0.0, le=0.3,
        doc="a quick retract from the wall first moves the tool this far back in the arm's frame")
    retract_clear_s: float = _f(
        0.06, unit="s", gt=0.005, le=1.0,
        doc="over this; the fold to the stowed posture starts halfway through it")
    link_loss_action_after_s: float = _f(2.0, unit="s", ge=0.0, le=60.0,
                                         doc="link lost this long: hold or land through the autopilot")
    servo_silent_s: float = _f(0.02, unit="s", gt=0.0, le=1.0, doc="a joint not answering for this long")
    servo_max_temperature_c: float = _f(80.0, unit="degC", gt=0.0, le=150.0,
                                        doc="sim servos (CAN: devices.joints.servos[].max_temperature_c)")
    controller_fault_hold_s: float = _f(0.01, unit="s", ge=0.0, le=0.5,
                                        doc="last safe command held this long, then the arm torque off")
    overrun_streak: int = _f(5, unit="periods", ge=1, le=10_000, doc="arm periods missed in a row")
    battery_min_v: float = _f(14.0, unit="V", ge=0.0, le=100.0, doc="0 = no check")
    battery_low_s: float = _f(0.5, unit="s", ge=0.0, le=60.0, doc="below battery_min_v this long")
    implausible_count: int = _f(
        5, unit="samples", ge=1, le=10_000,
        doc="this many samples a driver did not believe within implausible_window_s: a fault")
    implausible_window_s: float = _f(0.1, unit="s", gt=0.0, le=60.0,
                                     doc="window of implausible_count (a leaky count)")
    airborne_height_m: float = _f(0.3, unit="m", gt=0.0, le=10.0,
                                  doc="climbed this far since arming: a disarm is unexpected_disarm")
    telemetry: TelemetryPlausibilityCfg = TelemetryPlausibilityCfg()
    geofence: GeofenceCfg = GeofenceCfg()
    reactions: SafetyReactions = SafetyReactions()

    @model_validator(mode="after")
    def _ramp_within_deadline(self) -> SafetyCfg:
        if self.force_ramp_s > self.force_to_zero_s:
            raise ValueError(f"force_ramp_s ({self.force_ramp_s:g} s) must not exceed "
                             f"force_to_zero_s ({self.force_to_zero_s:g} s)")
        if self.contact_pose_stale_s >= self.telemetry_timeout_s:
            raise ValueError(f"contact_pose_stale_s ({self.contact_pose_stale_s:g} s) must be below "
                             f"telemetry_timeout_s ({self.telemetry_timeout_s:g} s)")
        return self


class SimWorldCfg(Strict):
    physics_rate_hz: float = _f(1000.0, unit="Hz", ge=100.0, le=5000.0)
    start_position_m: Vec3 = _f((0.0, 0.0, 0.0), unit="m")
    wall_x_m: float = _f(unit="m", ge=-100.0, le=100.0, doc="wall plane x = wall_x_m (world frame)")
    seed: int = _f(1, unit="-", ge=0)
    offboard_loss_timeout_s: float = _f(
        1.0, unit="s", gt=0.0, le=60.0, doc="the sim autopilot's offboard-loss timeout (PX4 COM_OF_LOSS_T)")
    joint_command_delay_ticks: int = _f(
        0, unit="arm periods", ge=0, le=1,
        doc="with sensors.enabled: a joint command acts one period late (MIT servo bus)")
    autopilot_model: Literal["ideal", "ardupilot", "px4"] = Field(
        "ideal", description="the simulated autopilot: its attitude loop and mode semantics "
        "(companion.sim.autopilot_models; ideal = the 35 rad/s PD) [-]")
    autopilot_params: dict[str, float] = Field(
        default_factory=dict, description="the simulated autopilot's parameters by their real names "
        "(e.g. ATC_INPUT_TC, MC_ROLL_P, GUID_TIMEOUT, COM_OF_LOSS_T); unset ones keep the stock default [-]")
    autopilot_ekf_origin_delay_s: float = _f(
        0.0, unit="s", ge=0.0, le=120.0, doc="ardupilot model: no position estimate this long after boot")
    # autopilot_params' names and ranges, and the x/y loops' margin behind a declared
    # attitude lag, are checked against the model and the laws where the app is built
    # (companion.runtime.profile_checks): the schema imports neither


class AppProfile(Strict):
    app: AppCfg
    devices: Devices
    vehicle: Vehicle
    platform: PlatformControl
    arm: ArmControl
    plant: PlantCfg
    sensors: SensorsCfg
    estimation: EstimationCfg = EstimationCfg()
    safety: SafetyCfg = SafetyCfg()
    sim: SimWorldCfg | None = None
    faults: list[InjectedFault] = Field(
        default_factory=list, max_length=100, description="faults injected into the simulation")

    @model_validator(mode="after")
    def _sim_world(self) -> AppProfile:
        if self.devices.any_sim and self.sim is None:
            raise ValueError("sim: required when any device has backend: sim")
        for i, fault in enumerate(self.faults):
            device = fault.needs_device()
            if device is not None and not isinstance(getattr(self.devices, device), SimDevice):
                raise ValueError(f"faults.{i} ({fault.kind}): injected into the simulation only; "
                                 f"devices.{device} must have backend: sim")
        problem = self.vehicle.arm.joint_problem(self.app.stow_joints_rad, "app.stow_joints_rad")
        if problem is not None:  # the stowed posture is the target of every safety retract
            raise ValueError(problem)
        fence = self.safety.geofence
        if self.sim is not None and not fence.contains(self.sim.start_position_m):
            raise ValueError(f"sim.start_position_m: {list(self.sim.start_position_m)} m is outside the "
                             f"geofence (allowed: {fence.describe()})")
        if isinstance(self.devices.autopilot, MavlinkDevice) and self.platform.output_mode != "attitude":
            raise ValueError(
                "platform.output_mode: MAVLink autopilots take attitude + thrust only; set 'attitude'"
            )
        return self


def load_app_profile(
    path: str | Path | None,
    overrides: list[str] | None = None,
    faults: list[dict[str, Any]] | None = None,
) -> AppProfile:
    """Load and validate an app profile (default: the simulated vehicle, config/app/sim.yaml);
    ``faults``: raw fault entries (``--fault``) added to the profile's ``faults`` list."""
    file = Path(path) if path is not None else DEFAULT_SIM_PROFILE
    if not file.exists():
        raise ProfileError([f"--profile: no such file '{file}'"])
    tree = apply_overrides(load_yaml_tree(file), overrides or [], AppProfile)
    if faults:
        listed = tree.get("faults") or []
        tree["faults"] = [*listed, *faults] if isinstance(listed, list) else listed
    profile: AppProfile = validate_tree(tree, str(file), AppProfile)
    return profile
