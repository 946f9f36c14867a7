"""Driver contracts: one ``typing.Protocol`` per device kind, typed samples and commands.

Every backend of a device kind (real hardware, in-process simulation, wire-level emulator)
implements the same protocol, so the app cannot tell them apart. Stdlib only.

Frames and units (the controllers' frame, converted once at each driver's edge):

* world frame ``W``: x forward (towards the wall), y left, z up; metres, m/s.
* body frame ``B``: x forward, y left, z up (FLU); attitude as roll/pitch/yaw (Z-Y-X
  Euler, radians) of ``B`` relative to ``W``; body rates in rad/s about the ``B`` axes.
* arm joints: radians, rad/s, N·m, in the arm's own joint order (base joint first).
* force sensor: newtons along the sensor's x (normal to the wall, positive pushing), y, z.

Timestamps ``stamp_s`` are seconds on the clock the backend was opened with (the app's
monotonic clock for real hardware, simulation time for the simulator). ``seq`` counts the
samples a backend produced, starting at 0, so a consumer can see gaps.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType, TracebackType
from typing import Protocol, Self, runtime_checkable

# --------------------------------------------------------------------------------------
# Errors: setup faults raise; per-cycle faults are counted in DeviceHealth, never raised
# from a loop.
# --------------------------------------------------------------------------------------


class DriverError(Exception):
    """Root of every error a driver raises."""


class DriverConfigError(DriverError):
    """A profile value cannot be used (bad URL, CAN channel, DBC path, signing key).

    The message names the profile field, e.g. ``autopilot.url: cannot parse 'udp:foo'``.
    """

    def __init__(self, field_path: str, message: str) -> None:
        super().__init__(f"{field_path}: {message}")
        self.field_path = field_path


class DeviceNotOpenError(DriverError):
    """A method that needs an open device was called before ``open()`` or after ``close()``."""


class LinkLostError(DriverError):
    """The link to the device is down (no heartbeat / replies within the loss timeout)."""


class CommandRejectedError(DriverError):
    """The device answered a command with a refusal (e.g. COMMAND_ACK with a failure)."""

    def __init__(self, command: str, result: str, reason: str = "") -> None:
        super().__init__(f"{command} rejected: {result}" + (f" ({reason})" if reason else ""))
        self.command = command
        self.result = result
        self.reason = reason  # the device's own words, e.g. ArduPilot's 'PreArm: ...' text


class CommandTimeoutError(DriverError):
    """A command got no answer after all its retries."""


class UnsupportedCommandError(DriverError):
    """The backend cannot carry out this command safely (e.g. thrust read as climb rate)."""


class FlavourMismatchError(DriverConfigError):
    """The autopilot's HEARTBEAT names another autopilot than the profile's ``flavour``.

    Nothing is armed or commanded: PX4 and ArduPilot number their modes differently (PX4's
    OFFBOARD main mode 6 is ArduCopter's RTL), so every mode request would be wrong.
    """


# --------------------------------------------------------------------------------------
# Health
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class DeviceHealth:
    """Snapshot of a device's health, cheap to take every cycle.

    ``last_sample_age_s`` is ``inf`` before the first sample. ``error_counts`` counts per
    kind (``"decode"``, ``"sequence"``, ``"timeout"``, ``"device_error"``, ...).
    ``implausible``: how many received samples or frames the driver did not believe so far
    (physically impossible since the last believed sample, faster than the device sends,
    or frames on the device's IDs that are no proper sample); each is also in
    ``error_counts`` under its own kind. The safety supervisor turns a run of them into a
    fault (``joint_implausible``, ``force_implausible``).
    """

    connected: bool
    last_sample_age_s: float
    samples: int
    error_counts: Mapping[str, int] = field(default_factory=lambda: MappingProxyType({}))
    detail: str = ""
    implausible: int = 0

    @property
    def errors(self) -> int:
        """Total errors of every kind."""
        return sum(self.error_counts.values())


class ErrorCounter:
    """Mutable per-kind error counter that backends keep and snapshot into DeviceHealth."""

    __slots__ = ("_counts", "last_error")

    def __init__(self) -> None:
        self._counts: dict[str, int] = {}
        self.last_error = ""

    def count(self, kind: str, message: str = "") -> None:
        self._counts[kind] = self._counts.get(kind, 0) + 1
        if message:
            self.last_error = f"{kind}: {message}"

    def snapshot(self) -> Mapping[str, int]:
        return MappingProxyType(dict(self._counts))

    def __getitem__(self, kind: str) -> int:
        return self._counts.get(kind, 0)


# --------------------------------------------------------------------------------------
# Autopilot
# --------------------------------------------------------------------------------------


class FlightMode(enum.Enum):
    """Flight modes the app asks for; each backend maps them to its autopilot's own."""

    MANUAL = "manual"
    HOLD = "hold"  # position hold / loiter
    OFFBOARD = "offboard"  # PX4 OFFBOARD, ArduPilot GUIDED / GUIDED_NOGPS
    LAND = "land"
    RETURN = "return"
    UNKNOWN = "unknown"


class Flavour(enum.Enum):
    PX4 = "px4"
    ARDUPILOT = "ardupilot"
    SIM = "sim"


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Platform state in the world frame (z up). Units: m, m/s, rad, rad/s.

    ``seq`` counts states; ``attitude_seq`` / ``position_seq`` count the samples of each
    channel (attitude + rates, position + velocity), which an autopilot may stream at its
    own rates (MAVLink ATTITUDE and LOCAL_POSITION_NED): a consumer faster than the stream
    sees a channel unchanged for some ticks and can tell how old it is (-1: not counted
    separately, use ``seq``).
    """

    stamp_s: float
    seq: int
    position_m: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float]
    attitude_rad: tuple[float, float, float]  # roll, pitch, yaw
    body_rate_rad_s: tuple[float, float, float]
    attitude_seq: int = -1
    position_seq: int = -1


@dataclass(frozen=True, slots=True)
class AutopilotStatus:
    """Slow-changing autopilot status (from heartbeat and system status)."""

    stamp_s: float
    armed: bool
    mode: FlightMode
    battery_v: float = float("nan")
    battery_remaining: float = float("nan")  # 0..1, nan if unknown
    link_ok: bool = True
    status_text: str = ""
    # The autopilot's own name of its mode (e.g. 'AUTO.RTL', 'BRAKE'); '' if the backend has none.
    mode_name: str = ""
    # Non-empty while armed in a mode the companion did not ask for (a failsafe such as PX4's
    # offboard-loss RTL, or the pilot's mode switch): the autopilot's decision, which the
    # companion must not countermand (no HOLD or LAND over it). Says which mode and why.
    autopilot_decision: str = ""


@dataclass(frozen=True, slots=True)
class AttitudeSetpoint:
    """Collective thrust and desired attitude (``attitude`` output mode).

    ``thrust_n`` is the total rotor thrust along body z in newtons; the driver maps it to
    the autopilot's normalised thrust with its thrust map.
    """

    stamp_s: float
    thrust_n: float
    attitude_rad: tuple[float, float, float]  # roll, pitch, yaw
    body_rate_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # feed-forward


@dataclass(frozen=True, slots=True)
class ThrustTorqueSetpoint:
    """u1..u4 of the paper (``thrust_torque`` output mode): thrust N, torques N·m (body)."""

    stamp_s: float
    thrust_n: float
    torque_nm: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class MocapPose:
    """External pose estimate sent to the autopilot (world frame, z up)."""

    stamp_s: float
    position_m: tuple[float, float, float]
    attitude_rad: tuple[float, float, float]


@runtime_checkable
class Autopilot(Protocol):
    """The flight controller (Pixhawk over MAVLink, or the simulated platform)."""

    flavour: Flavour

    async def open(self) -> None:
        """Connect and start background tasks. Idempotent."""
        ...

    async def close(self) -> None:
        """Stop background tasks and release the link. Idempotent."""
        ...

    async def __aenter__(self) -> Self: ...

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...

    def latest_state(self) -> VehicleState | None:
        """Newest platform state, or None before the first one. Never blocks."""
        ...

    def status(self) -> AutopilotStatus:
        """Newest armed/mode/battery/link status. Never blocks."""
        ...

    def health(self) -> DeviceHealth: ...

    def send_attitude_target(self, setpoint: AttitudeSetpoint) -> None:
        """Send one attitude + thrust setpoint; also the offboard keep-alive. Never blocks."""
        ...

    def send_thrust_torque(self, setpoint: ThrustTorqueSetpoint) -> None:
        """Send u1..u4 (only where the backend supports it; else UnsupportedCommandError)."""
        ...

    def send_mocap_pose(self, pose: MocapPose) -> None: ...

    async def arm(self) -> None: ...

    async def disarm(self, force: bool = False) -> None: ...

    async def set_mode(self, mode: FlightMode) -> None: ...

    async def takeoff(self, altitude_m: float) -> None: ...

    async def land(self) -> None: ...


# --------------------------------------------------------------------------------------
# Arm joints
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class JointSample:
    """Joint state of all servos, in joint order. Units: rad, rad/s, N·m, °C."""

    stamp_s: float
    seq: int
    position_rad: tuple[float, ...]
    velocity_rad_s: tuple[float, ...]
    torque_nm: tuple[float, ...]
    temperature_c: tuple[float, ...]
    error_code: tuple[int, ...]  # 0 = no error, per joint


@dataclass(frozen=True, slots=True)
class JointTorqueCommand:
    """Feed-forward torque per joint (N·m); pure torque mode (kp = kd = 0)."""

    stamp_s: float
    torque_nm: tuple[float, ...]


@runtime_checkable
class JointActuators(Protocol):
    """The arm's joint servos."""

    joint_count: int

    async def open(self) -> None: ...

    async def close(self) -> None: ...

    async def __aenter__(self) -> Self: ...

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...

    async def enable(self) -> None:
        """Enter torque (motor) mode on every joint."""
        ...

    async def disable(self) -> None:
        """Torque off on every joint (exit motor mode)."""
        ...

    def send_torques(self, command: JointTorqueCommand) -> None:
        """Send one torque command to every joint. Never blocks."""
        ...

    def latest(self) -> JointSample | None: ...

    def reply_age_s(self, joint_index: int) -> float:
        """Age [s, on the backend's clock] of one joint's newest reply (inf before the first)."""
        ...

    def implausible_total(self) -> int:
        """Replies not believed so far (``health().implausible``, cheap enough for every tick)."""
        ...

    def health(self) -> DeviceHealth: ...


# --------------------------------------------------------------------------------------
# Force sensor
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ForceSample:
    """Tared force (N) and torque (N·m) in the sensor frame; x is the contact normal."""

    stamp_s: float
    seq: int
    force_n: tuple[float, float, float]
    torque_nm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    status: int = 0


@runtime_checkable
class ForceSensor(Protocol):
    """The force/torque sensor at the end effector."""

    async def open(self) -> None: ...

    async def close(self) -> None: ...

    async def __aenter__(self) -> Self: ...

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...

    async def tare(self, samples: int = 50) -> None:
        """Average ``samples`` readings at rest and subtract them from then on."""
        ...

    def latest(self) -> ForceSample | None: ...

    def implausible_total(self) -> int:
        """Readings not believed so far (``health().implausible``, cheap enough for every tick)."""
        ...

    def health(self) -> DeviceHealth: ...


class AsyncDevice:
    """Mixin giving the idempotent open/close lifecycle and the async context manager.

    Subclasses implement ``_open()`` and ``_close()``; ``open()``/``close()`` may be called
    any number of times.
    """

    _is_open: bool = False

    async def open(self) -> None:
        if not self._is_open:
            await self._open()
            self._is_open = True

    async def close(self) -> None:
        if self._is_open:
            self._is_open = False
            await self._close()

    @property
    def is_open(self) -> bool:
        return self._is_open

    def _require_open(self) -> None:
        if not self._is_open:
            raise DeviceNotOpenError(f"{type(self).__name__} is not open")

    async def _open(self) -> None:
        raise NotImplementedError

    async def _close(self) -> None:
        raise NotImplementedError

    async def __aenter__(self) -> Self:
        await self.open()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()
