"""The simulated autopilot's logic, independent of any transport.

Shared by the in-process sim backend and the MAVLink wire emulator
(``sim/vehicle_emulator.py``): both feed it commands and setpoints in the z-up world / FLU
body frame and call ``update(dt_s)``, which runs the mode logic and the inner loops and
steps the plant through :class:`PlatformPlantPort`.

What it models (PX4 semantics, ArduCopter where the emulator asks for them):

* arming checks: refused unless landed and level (|roll|, |pitch| < ``arm_max_tilt_rad``)
  and, in OFFBOARD, unless a setpoint stream is alive (PX4 "no offboard signal");
* modes MANUAL / HOLD / OFFBOARD / LAND / RETURN / TAKEOFF (PX4 AUTO.TAKEOFF); switching
  to OFFBOARD needs a live setpoint stream;
* offboard loss: no setpoint for ``offboard_loss_timeout_s`` (PX4 COM_OF_LOSS_T, 1 s)
  -> ``offboard_loss_action`` (HOLD by default, LAND possible); ``None`` models ArduCopter
  GUIDED's attitude timeout (GUID_TIMEOUT, 3 s): level and hold altitude, mode unchanged;
* take-off (climb at ``takeoff_speed_m_s`` to the target, then HOLD), landing (descend at
  ``land_speed_m_s``, landed detection, auto-disarm after ``auto_disarm_s``, PX4
  COM_DISARM_LAND), return (fly home at the current altitude, then land);
* inner attitude loop (``attitude`` output mode): geometric PD on SO(3) (Lee et al. 2010)
  ``tau = -K_R e_R - K_w e_w + w x J w`` with ``K_R = J wn^2``, ``K_w = 2 zeta wn J``
  per axis; with wn = 35 rad/s and zeta = 0.85 on roll/pitch (20 rad/s on yaw) a 0.1-0.2
  rad roll/pitch step settles (2 %) in 0.12-0.14 s with < 1 % overshoot (torque limit 2 N m),
  a 0.3 rad yaw step in about 0.3 s, at 250 or 500 Hz for J = (0.032, 0.032, 0.048) kg m^2;
* ``thrust_torque`` output mode: thrust [N] and body torques [N m] passed through.

Frames: world x forward, y left, z up; body FLU; Z-Y-X Euler; see docs/conventions.md.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from companion.drivers.base import FlightMode

from .autopilot_models import (
    ArduCopterAttitude,
    ArduCopterParams,
    AttitudeLoop,
    Px4Params,
    build_attitude_loop,
)

__all__ = [
    "CommandResult",
    "FcMode",
    "FlightController",
    "FlightControllerParams",
    "PlatformPlantPort",
    "attitude_gains",
    "params_for_model",
    "rotation_from_euler",
]


@runtime_checkable
class PlatformPlantPort(Protocol):
    """What the flight controller needs from the platform plant (world z-up, body FLU).

    Units: s, m, m/s, rad (roll, pitch, yaw; Z-Y-X), rad/s (body). ``step`` holds the
    inputs over ``dt_s`` (RK4 inside): thrust [N] along body z, torques [N m] about body
    axes, external force in the world frame [N], external torque in the body frame [N m].
    """

    @property
    def t_s(self) -> float: ...

    @property
    def position_m(self) -> np.ndarray: ...

    @property
    def velocity_m_s(self) -> np.ndarray: ...

    @property
    def attitude_rad(self) -> np.ndarray: ...

    @property
    def body_rate_rad_s(self) -> np.ndarray: ...

    def step(
        self,
        dt_s: float,
        thrust_n: float,
        torque_nm: Sequence[float],
        ext_force_world_n: Sequence[float] = (0.0, 0.0, 0.0),
        ext_torque_body_nm: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None: ...


class FcMode(enum.Enum):
    """Internal modes; TAKEOFF is PX4's AUTO.TAKEOFF; BRAKE and LOITER are ArduCopter's
    (BRAKE stops and holds position without the sticks; LOITER holds x/y but takes its
    climb rate from the throttle stick, which without RC sits at the bottom: it descends)."""

    MANUAL = "manual"
    HOLD = "hold"
    OFFBOARD = "offboard"
    LAND = "land"
    RETURN = "return"
    TAKEOFF = "takeoff"
    BRAKE = "brake"
    LOITER = "loiter"

    @property
    def flight_mode(self) -> FlightMode:
        """The app-level FlightMode (TAKEOFF has none: UNKNOWN; BRAKE, LOITER: HOLD)."""
        if self is FcMode.TAKEOFF:
            return FlightMode.UNKNOWN
        if self in (FcMode.BRAKE, FcMode.LOITER):
            return FlightMode.HOLD
        return FlightMode(self.value)


class CommandResult(enum.IntEnum):
    """Outcome of a command; values equal MAVLink's MAV_RESULT."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


@dataclass(frozen=True)
class FlightControllerParams:
    """Parameters of the simulated autopilot (SI units; PX4 parameter names in brackets).

    mass_kg / gravity_m_s2: the autopilot's model of the vehicle [kg, m/s^2].
    inertia_kg_m2: (Ixx, Iyy, Izz) [kg m^2] used to size the attitude gains.
    att_wn_rad_s / att_zeta: attitude-loop natural frequency per axis [rad/s], damping [-].
    pos_wn_rad_s / pos_zeta: position-loop natural frequency (xy, z) [rad/s], damping [-].
    max_tilt_rad: tilt limit of the position modes [rad]. max_thrust_n: [N].
    max_torque_nm: per-axis torque limit [N m].
    offboard_loss_timeout_s: [COM_OF_LOSS_T] [s]. offboard_loss_action: mode after loss
      (None: level and hold altitude in the same mode, as ArduCopter GUIDED does).
    offboard_requires_stream: PX4 refuses OFFBOARD (and arming in it) without a live
      setpoint stream; ArduCopter enters GUIDED without one (False).
    takeoff_speed_m_s [MPC_TKO_SPEED], land_speed_m_s [MPC_LAND_SPEED] [m/s].
    arm_max_tilt_rad: arming check [rad]. landed_altitude_m: below this height above the
      ground (world z = ground_z_m) the vehicle counts as landed when slow [m].
      auto_disarm_s: [COM_DISARM_LAND] [s].
    model: the attitude loop and mode semantics: 'ideal' (the geometric PD above, PX4-like
      modes), 'ardupilot' or 'px4' (``sim/autopilot_models.py``; :func:`params_for_model`
      sets the mode fields to that autopilot's defaults). ardupilot / px4: their parameters.
    return_alt_m: RETURN flies home at max(current, home + this) [m] (ideal model).
    ekf_origin_delay_s: no position estimate for this long after start [s] (arming refused).
    """

    mass_kg: float = 2.32
    gravity_m_s2: float = 9.8
    inertia_kg_m2: tuple[float, float, float] = (0.032, 0.032, 0.048)
    att_wn_rad_s: tuple[float, float, float] = (35.0, 35.0, 20.0)
    att_zeta: float = 0.85
    pos_wn_rad_s: tuple[float, float] = (1.5, 2.0)
    pos_zeta: float = 1.0
    max_tilt_rad: float = 0.6
    max_thrust_n: float = 60.0
    max_torque_nm: tuple[float, float, float] = (2.0, 2.0, 1.0)
    offboard_loss_timeout_s: float = 1.0
    offboard_loss_action: FlightMode | None = FlightMode.HOLD
    offboard_requires_stream: bool = True
    takeoff_speed_m_s: float = 1.0
    land_speed_m_s: float = 0.7
    arm_max_tilt_rad: float = 0.35
    landed_altitude_m: float = 0.05
    ground_z_m: float = 0.0
    auto_disarm_s: float = 2.0
    model: str = "ideal"
    ardupilot: ArduCopterParams = field(default_factory=ArduCopterParams)
    px4: Px4Params = field(default_factory=Px4Params)
    return_alt_m: float = 1.0
    ekf_origin_delay_s: float = 0.0


_PX4_OBL_ACTION = {0: FlightMode.RETURN, 1: FlightMode.RETURN, 2: FlightMode.RETURN,
                   3: FlightMode.RETURN, 4: FlightMode.LAND, 5: FlightMode.HOLD}


def params_for_model(model: str, **fields: object) -> FlightControllerParams:
    """Flight-controller parameters with the mode settings of ``model``'s stock autopilot
    (explicit ``fields`` override them): ardupilot: GUIDED's attitude timeout GUID_TIMEOUT
    (level, hold altitude, mode unchanged), GUIDED entered without a stream, take-off at
    WPNAV_SPEED_UP 2.5 m/s, LAND at LAND_SPEED, disarm on landing after the land detector
    (1 s), ANGLE_MAX as the tilt limit; px4: COM_OF_LOSS_T then COM_OBL_RC_ACT's mode (no
    RC: Return), MPC_TKO_SPEED, MPC_LAND_SPEED, COM_DISARM_LAND."""
    base: dict[str, object] = {"model": model}
    ap = fields.get("ardupilot")
    px = fields.get("px4")
    ardu = ap if isinstance(ap, ArduCopterParams) else ArduCopterParams()
    px4 = px if isinstance(px, Px4Params) else Px4Params()
    if model == "ardupilot":
        base.update(offboard_loss_timeout_s=ardu.guid_timeout_s, offboard_loss_action=None,
                    offboard_requires_stream=False, takeoff_speed_m_s=2.5,
                    land_speed_m_s=ardu.land_speed_m_s, auto_disarm_s=ardu.land_detect_s,
                    max_tilt_rad=ardu.angle_max_rad, ekf_origin_delay_s=ardu.ekf_origin_delay_s)
    elif model == "px4":
        base.update(offboard_loss_timeout_s=px4.of_loss_t_s,
                    offboard_loss_action=_PX4_OBL_ACTION.get(px4.obl_rc_act, FlightMode.RETURN),
                    offboard_requires_stream=True, takeoff_speed_m_s=px4.takeoff_speed_m_s,
                    land_speed_m_s=px4.land_speed_m_s, auto_disarm_s=px4.disarm_land_s)
    elif model != "ideal":
        raise ValueError(f"autopilot model must be 'ideal', 'ardupilot' or 'px4', got {model!r}")
    base.update(fields)
    return FlightControllerParams(**base)  # type: ignore[arg-type]


def euler_from_rotation(r: np.ndarray) -> tuple[float, float, float]:
    """Z-Y-X Euler angles [rad] of a body-to-world rotation."""
    pitch = -math.asin(max(-1.0, min(1.0, float(r[2, 0]))))
    return math.atan2(float(r[2, 1]), float(r[2, 2])), pitch, math.atan2(float(r[1, 0]), float(r[0, 0]))


def attitude_gains(params: FlightControllerParams) -> tuple[np.ndarray, np.ndarray]:
    """(K_R [N m/rad], K_w [N m s/rad]) per axis from inertia, wn and zeta."""
    j = np.asarray(params.inertia_kg_m2, dtype=float)
    wn = np.asarray(params.att_wn_rad_s, dtype=float)
    return j * wn * wn, 2.0 * params.att_zeta * wn * j


def rotation_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Body-to-world R = Rz(yaw) Ry(pitch) Rx(roll) [rad]."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
        [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
        [-sp, sr * cp, cr * cp],
    ])


def _clip1(x: float, lo: float, hi: float) -> float:
    """``float(np.clip(x, lo, hi))`` without numpy, comparison for comparison as numpy clips
    a float (max, then min, each keeping ``x`` on a tie and a NaN ``x``): the same value and
    sign of zero."""
    x = float(x)
    m = x if (x != x or x >= lo) else float(lo)
    return m if (m != m or m <= hi) else float(hi)


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``numpy.cross`` of two 3-vectors (the same products and differences, without its
    general-shape machinery, ~20x the cost of the arithmetic)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _vee(m: np.ndarray) -> np.ndarray:
    return np.array([m[2, 1], m[0, 2], m[1, 0]])


@dataclass
class _AttitudeTarget:
    t_s: float
    attitude_rad: tuple[float, float, float]
    body_rate_rad_s: tuple[float, float, float]
    thrust_n: float | None
    climb_rate_m_s: float | None


@dataclass
class _ThrustTorqueTarget:
    t_s: float
    thrust_n: float
    torque_nm: tuple[float, float, float]


class FlightController:
    """Simulated autopilot logic driving a :class:`PlatformPlantPort`.

    Time is the plant's clock ``plant.t_s``; ``update(dt_s)`` advances it by one step.
    Status texts (severity 0-7, text) accumulate in ``events`` for the owner to publish.
    """

    def __init__(self, plant: PlatformPlantPort, params: FlightControllerParams | None = None) -> None:
        self.plant = plant
        self.params = params if params is not None else FlightControllerParams()
        self._kr, self._kw = attitude_gains(self.params)
        self._j = np.asarray(self.params.inertia_kg_m2, dtype=float)
        self.armed = False
        self.mode = FcMode.MANUAL
        self.events: list[tuple[int, str]] = []
        self.home_m = np.array(plant.position_m, dtype=float)
        self._att_sp: _AttitudeTarget | None = None
        self._tt_sp: _ThrustTorqueTarget | None = None
        self._hold_m = np.array(plant.position_m, dtype=float)
        self._hold_yaw = float(plant.attitude_rad[2])
        self._guided_target: tuple[float, np.ndarray] | None = None  # (t set, position)
        self._level_hold_z: float | None = None
        self._takeoff_alt_m = 0.0
        self._z_ref = 0.0
        self._landed_since: float | None = None
        self.last_thrust_n = 0.0
        self.last_torque_nm = (0.0, 0.0, 0.0)
        p = self.params
        self._loop: AttitudeLoop | None = build_attitude_loop(p.model, p.ardupilot, p.px4, p.max_torque_nm)
        self._dt = 0.0
        self._boot_t = float(plant.t_s)
        self._stream_start: float | None = None
        self._loiter_vz = 0.0

    # ---- inputs -------------------------------------------------------------------------

    @property
    def t_s(self) -> float:
        """Controller time = plant time [s]."""
        return float(self.plant.t_s)

    def attitude_setpoint(
        self,
        attitude_rad: Sequence[float],
        *,
        thrust_n: float | None = None,
        climb_rate_m_s: float | None = None,
        body_rate_rad_s: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None:
        """Attitude + collective thrust [N] (or, ArduCopter default, climb rate [m/s]).

        Every call is the offboard keep-alive.
        """
        a = (float(attitude_rad[0]), float(attitude_rad[1]), float(attitude_rad[2]))
        w = (float(body_rate_rad_s[0]), float(body_rate_rad_s[1]), float(body_rate_rad_s[2]))
        self._mark_stream()
        self._att_sp = _AttitudeTarget(self.t_s, a, w, thrust_n, climb_rate_m_s)
        self._tt_sp = None

    def thrust_torque_setpoint(self, thrust_n: float, torque_nm: Sequence[float]) -> None:
        """Thrust [N] and body torques [N m] (``thrust_torque`` mode); also a keep-alive."""
        t = (float(torque_nm[0]), float(torque_nm[1]), float(torque_nm[2]))
        self._mark_stream()
        self._tt_sp = _ThrustTorqueTarget(self.t_s, float(thrust_n), t)
        self._att_sp = None

    def setpoint_age_s(self) -> float:
        """Age of the newest setpoint of either kind [s] (inf if none)."""
        ts = [s.t_s for s in (self._att_sp, self._tt_sp) if s is not None]
        return self.t_s - max(ts) if ts else math.inf

    def _mark_stream(self) -> None:
        """A setpoint arrives: a new stream starts after a gap longer than PX4's 2 Hz rule."""
        gap = 1.0 / self.params.px4.stream_min_hz
        if self._stream_start is None or self.setpoint_age_s() > gap:
            self._stream_start = self.t_s

    def _stream_alive(self) -> bool:
        return self.setpoint_age_s() < self.params.offboard_loss_timeout_s

    def _stream_ready(self) -> bool:
        """OFFBOARD may be entered (or armed in): PX4 wants setpoints at > 2 Hz for about
        1 s before (px4 model); the other models only a live stream."""
        if not self._stream_alive():
            return False
        if self.params.model != "px4":
            return True
        px = self.params.px4
        start = self._stream_start if self._stream_start is not None else self.t_s
        return self.setpoint_age_s() <= 1.0 / px.stream_min_hz and self.t_s - start >= px.stream_before_s

    def position_estimate_valid(self) -> bool:
        """The autopilot has a position estimate (ArduCopter: its EKF has an origin)."""
        return self.t_s - self._boot_t >= self.params.ekf_origin_delay_s

    # ---- state queries ------------------------------------------------------------------

    def height_m(self) -> float:
        """Height above home [m]."""
        return float(self.plant.position_m[2] - self.home_m[2])

    def landed(self) -> bool:
        """Near the ground and not moving (landed detector)."""
        v = np.asarray(self.plant.velocity_m_s, dtype=float)
        above_ground = float(self.plant.position_m[2]) - self.params.ground_z_m
        return above_ground < self.params.landed_altitude_m and float(np.linalg.norm(v)) < 0.3

    def level(self) -> bool:
        a = self.plant.attitude_rad
        lim = self.params.arm_max_tilt_rad
        return abs(float(a[0])) < lim and abs(float(a[1])) < lim

    # ---- commands -----------------------------------------------------------------------

    def _event(self, severity: int, text: str) -> None:
        self.events.append((severity, text[:200]))

    def arm(self) -> tuple[CommandResult, str]:
        """Arming checks, then arm."""
        if self.armed:
            return CommandResult.ACCEPTED, "already armed"
        if not self.landed():
            return self._deny("Arming denied: not landed")
        if not self.level():
            return self._deny("Arming denied: vehicle not level")
        if not self.position_estimate_valid():
            return self._deny("PreArm: Need Position Estimate")
        if self.mode is FcMode.OFFBOARD and self.params.offboard_requires_stream and (
            not self._stream_ready()
        ):
            return self._deny("Arming denied: no offboard setpoint stream")
        if self.mode in (FcMode.LAND, FcMode.RETURN):
            return self._deny(f"Arming denied: not in {self.mode.name}")
        self.armed = True
        if self._loop is not None:
            self._loop.reset(self.plant.attitude_rad)
        self.home_m = np.array(self.plant.position_m, dtype=float)
        self._hold_here()
        self._landed_since = None
        self._event(6, "Armed")
        return CommandResult.ACCEPTED, "armed"

    def _deny(self, text: str) -> tuple[CommandResult, str]:
        self._event(4, text)
        return CommandResult.DENIED, text

    def disarm(self, force: bool = False) -> tuple[CommandResult, str]:
        """Disarm; refused in the air unless forced."""
        if not self.armed:
            return CommandResult.ACCEPTED, "already disarmed"
        if not force and not self.landed():
            return self._deny("Disarming denied: not landed")
        self._disarm("Disarmed")
        return CommandResult.ACCEPTED, "disarmed"

    def _disarm(self, text: str) -> None:
        self.armed = False
        self._guided_target = None
        self._level_hold_z = None
        self._event(6, text)

    def set_mode(self, mode: FlightMode) -> tuple[CommandResult, str]:
        """Mode switch (UNKNOWN -> UNSUPPORTED)."""
        if mode is FlightMode.UNKNOWN:
            return CommandResult.UNSUPPORTED, "unknown mode"
        if (mode is FlightMode.OFFBOARD and self.params.offboard_requires_stream
                and not self._stream_ready()):
            return self._deny("Switching to OFFBOARD denied: no setpoint stream")
        fc_mode = FcMode(mode.value)
        if fc_mode is FcMode.HOLD and self.params.model == "ardupilot":
            fc_mode = FcMode.BRAKE  # the hold that does not depend on the sticks
        self._enter(fc_mode)
        return CommandResult.ACCEPTED, mode.name

    def enter_mode(self, mode: FcMode) -> tuple[CommandResult, str]:
        """Switch to an internal mode directly (the emulator's ArduCopter LOITER / BRAKE)."""
        if mode is FcMode.OFFBOARD:
            return self.set_mode(FlightMode.OFFBOARD)
        self._enter(mode)
        return CommandResult.ACCEPTED, mode.name

    def _enter(self, mode: FcMode) -> None:
        if mode in (FcMode.HOLD, FcMode.LAND, FcMode.RETURN, FcMode.MANUAL, FcMode.BRAKE, FcMode.LOITER):
            self._hold_here()
            self._loiter_vz = float(self.plant.velocity_m_s[2])
        if mode is not self.mode:
            self._event(6, f"Mode {mode.name}")
        self.mode = mode

    def _hold_here(self) -> None:
        self._hold_m = np.array(self.plant.position_m, dtype=float)
        self._hold_yaw = float(self.plant.attitude_rad[2])

    def takeoff(self, altitude_m: float, *, stay_in_mode: bool = False) -> tuple[CommandResult, str]:
        """Climb ``altitude_m`` above home [m]. PX4: TAKEOFF mode then HOLD; ArduCopter
        (``stay_in_mode``): needs GUIDED, climbs and holds in GUIDED."""
        if not self.armed:
            return self._deny("Takeoff denied: disarmed")
        if not (math.isfinite(altitude_m) and altitude_m > 0.0):
            return CommandResult.DENIED, "bad altitude"
        self._hold_here()
        if stay_in_mode:
            if self.mode is not FcMode.OFFBOARD:
                return self._deny("Takeoff denied: not in GUIDED")
            target = self._hold_m.copy()
            target[2] = self.home_m[2] + altitude_m
            self._guided_target = (self.t_s, target)
            self._z_ref = float(self.plant.position_m[2])
            self._takeoff_alt_m = float(target[2])
        else:
            self._takeoff_alt_m = float(self.home_m[2] + altitude_m)
            self._z_ref = float(self.plant.position_m[2])
            self._enter(FcMode.TAKEOFF)
        self._event(6, f"Takeoff to {altitude_m:.1f} m")
        return CommandResult.ACCEPTED, "takeoff"

    def hold_position(self) -> None:
        """Drop the current setpoint and hold the present position (mode unchanged)."""
        self._att_sp = self._tt_sp = None
        self._level_hold_z = None
        self._hold_here()
        if self.mode is FcMode.OFFBOARD:
            self._guided_target = (self.t_s, self._hold_m.copy())
            self._z_ref = float(self._hold_m[2])

    def land(self) -> tuple[CommandResult, str]:
        """Land here."""
        self._enter(FcMode.LAND)
        return CommandResult.ACCEPTED, "land"

    # ---- loop ---------------------------------------------------------------------------

    def update(self, dt_s: float) -> None:
        """Run mode logic and inner loops for one step of ``dt_s`` [s], stepping the plant."""
        p = self.params
        self._dt = dt_s
        if self.armed and self.mode is FcMode.OFFBOARD and not self._stream_alive() and (
            self._att_sp is not None or self._tt_sp is not None
        ):
            if p.offboard_loss_action is not None:
                self._event(4, f"Offboard lost: {p.offboard_loss_action.name}")
                self._att_sp = self._tt_sp = None
                self._enter(FcMode(p.offboard_loss_action.value))
            else:
                self._event(4, "Guided attitude timeout: level, holding altitude")
                self._att_sp = self._tt_sp = None
                self._level_hold_z = float(self.plant.position_m[2])
                self._hold_yaw = float(self.plant.attitude_rad[2])
        thrust, torque = self._control(dt_s)
        self.last_thrust_n, self.last_torque_nm = thrust, torque
        self.plant.step(dt_s, thrust, torque)
        self._landing_logic()

    def _landing_logic(self) -> None:
        if not self.armed:
            self._landed_since = None
            return
        if self.mode is FcMode.LAND and self.landed():
            if self._landed_since is None:
                self._landed_since = self.t_s
                self._event(6, "Landing detected")
            elif self.t_s - self._landed_since >= self.params.auto_disarm_s:
                self._disarm("Disarmed by auto disarm on land")
        else:
            self._landed_since = None

    def _control(self, dt_s: float) -> tuple[float, tuple[float, float, float]]:
        if not self.armed:
            return 0.0, (0.0, 0.0, 0.0)
        p = self.params
        pos = np.asarray(self.plant.position_m, dtype=float)
        zero = np.zeros(3)
        mode = self.mode
        if mode is FcMode.OFFBOARD:
            if self._tt_sp is not None:
                return self._tt_sp.thrust_n, self._tt_sp.torque_nm
            if self._att_sp is not None and (
                self._guided_target is None or self._att_sp.t_s >= self._guided_target[0]
            ):
                self._guided_target = None
                self._level_hold_z = None
                return self._attitude_mode(self._att_sp)
            if self._level_hold_z is not None:
                climb = _clip1(p.pos_wn_rad_s[1] * (self._level_hold_z - float(pos[2])), -1.0, 1.0)
                level = _AttitudeTarget(self.t_s, (0.0, 0.0, self._hold_yaw), (0.0, 0.0, 0.0), None, climb)
                return self._attitude_mode(level)
            if self._guided_target is not None:
                target = self._guided_target[1]
                self._z_ref = min(float(target[2]), self._z_ref + p.takeoff_speed_m_s * dt_s)
                vz = p.takeoff_speed_m_s if self._z_ref < target[2] else 0.0
                goal = np.array([target[0], target[1], self._z_ref])
                return self._position_mode(goal, np.array([0.0, 0.0, vz]), self._hold_yaw)
            return self._position_mode(self._hold_m, zero, self._hold_yaw)
        if mode in (FcMode.HOLD, FcMode.BRAKE):
            return self._position_mode(self._hold_m, zero, self._hold_yaw)
        if mode is FcMode.LOITER:
            # climb rate from the throttle stick: no RC -> the bottom -> PILOT_SPEED_DN
            ap = p.ardupilot
            step = ap.pilot_accel_z_m_s2 * dt_s
            self._loiter_vz = max(-ap.pilot_speed_dn_m_s, self._loiter_vz - step)
            goal = np.array([self._hold_m[0], self._hold_m[1], float(pos[2])])
            return self._position_mode(goal, np.array([0.0, 0.0, self._loiter_vz]), self._hold_yaw,
                                       z_velocity_only=True)
        if mode is FcMode.TAKEOFF:
            self._z_ref = min(self._takeoff_alt_m, self._z_ref + p.takeoff_speed_m_s * dt_s)
            goal = np.array([self._hold_m[0], self._hold_m[1], self._z_ref])
            vz = p.takeoff_speed_m_s if self._z_ref < self._takeoff_alt_m else 0.0
            if abs(float(pos[2]) - self._takeoff_alt_m) < 0.1 and vz == 0.0:
                self._enter(FcMode.HOLD)
                self._hold_m = goal
            return self._position_mode(goal, np.array([0.0, 0.0, vz]), self._hold_yaw)
        if mode is FcMode.LAND:
            goal = np.array([self._hold_m[0], self._hold_m[1], float(pos[2])])
            speed = p.land_speed_m_s
            if p.model == "ardupilot" and self.height_m() > p.ardupilot.land_alt_low_m:
                speed = p.ardupilot.land_speed_high_m_s
            return self._position_mode(goal, np.array([0.0, 0.0, -speed]),
                                       self._hold_yaw, z_velocity_only=True)
        if mode is FcMode.RETURN:
            goal = np.array([self.home_m[0], self.home_m[1], self._return_altitude()])
            if float(np.linalg.norm(goal[:2] - pos[:2])) < 0.3:
                self._enter(FcMode.LAND)
            return self._position_mode(goal, zero, self._hold_yaw)
        # MANUAL with sticks centred: level at the current yaw, hover thrust.
        yaw = float(self.plant.attitude_rad[2])
        r_d = rotation_from_euler(0.0, 0.0, yaw)
        return p.mass_kg * p.gravity_m_s2, self._attitude_torque(r_d, zero)

    def _return_altitude(self) -> float:
        """Altitude RETURN flies home at [m, world z]: ardupilot RTL_ALT within the cone
        RTL_CONE_SLOPE x distance (at least RTL_ALT_MIN), never lower than now; px4
        RTL_RETURN_ALT beyond RTL_MIN_DIST, else the current altitude; ideal home + 1 m."""
        p = self.params
        pos = np.asarray(self.plant.position_m, dtype=float)
        z, home_z = float(pos[2]), float(self.home_m[2])
        dist = float(np.linalg.norm(pos[:2] - self.home_m[:2]))
        if p.model == "ardupilot":
            ap = p.ardupilot
            rel = min(ap.rtl_alt_m, max(ap.rtl_cone_slope * dist, ap.rtl_alt_min_m))
            return max(z, home_z + rel)
        if p.model == "px4":
            return max(z, home_z + p.px4.rtl_return_alt_m) if dist > p.px4.rtl_min_dist_m else z
        return max(z, home_z + p.return_alt_m)

    def _attitude_mode(self, sp: _AttitudeTarget) -> tuple[float, tuple[float, float, float]]:
        p = self.params
        att = sp.attitude_rad
        if isinstance(self._loop, ArduCopterAttitude):
            roll, pitch = self._loop.limit_lean(att[0], att[1])  # ANGLE_MAX
            att = (roll, pitch, att[2])
        r_d = rotation_from_euler(*att)
        torque = self._attitude_torque(r_d, np.asarray(sp.body_rate_rad_s, dtype=float), att)
        if sp.thrust_n is not None:
            if p.model == "ardupilot" and p.ardupilot.angle_boost:
                a = self.plant.attitude_rad
                cos_tilt = math.cos(float(a[0])) * math.cos(float(a[1]))
                boost = min(1.0, 10.0 * cos_tilt) / min(1.0, max(0.1, cos_tilt))
                return min(p.max_thrust_n, float(sp.thrust_n) * boost), torque
            return float(sp.thrust_n), torque
        # climb-rate semantics: vertical velocity loop, thrust compensated for tilt
        vz = float(self.plant.velocity_m_s[2])
        climb = 0.0 if sp.climb_rate_m_s is None else sp.climb_rate_m_s
        kd = 2.0 * p.pos_zeta * p.pos_wn_rad_s[1]
        a = self.plant.attitude_rad
        tilt = max(0.3, math.cos(float(a[0])) * math.cos(float(a[1])))
        return p.mass_kg * (p.gravity_m_s2 + kd * (climb - vz)) / tilt, torque

    def _position_mode(self, p_d: np.ndarray, v_d: np.ndarray, yaw_d: float, *,
                       z_velocity_only: bool = False) -> tuple[float, tuple[float, float, float]]:
        p = self.params
        pos = np.asarray(self.plant.position_m, dtype=float)
        vel = np.asarray(self.plant.velocity_m_s, dtype=float)
        wn = np.array([p.pos_wn_rad_s[0], p.pos_wn_rad_s[0], p.pos_wn_rad_s[1]])
        kp = wn * wn
        kd = 2.0 * p.pos_zeta * wn
        if z_velocity_only:
            kp = kp.copy()
            kp[2] = 0.0
        acc = kp * (p_d - pos) + kd * (v_d - vel)
        acc[0] = _clip1(acc[0], -4.0, 4.0)
        acc[1] = _clip1(acc[1], -4.0, 4.0)
        acc[2] = _clip1(acc[2], -0.7 * p.gravity_m_s2, 6.0)
        f = p.mass_kg * (acc + np.array([0.0, 0.0, p.gravity_m_s2]))
        # tilt limit
        horiz = float(np.linalg.norm(f[:2]))
        max_h = f[2] * math.tan(p.max_tilt_rad)
        if horiz > max_h > 0.0:
            f[:2] *= max_h / horiz
        z_d = f / float(np.linalg.norm(f))
        x_c = np.array([math.cos(yaw_d), math.sin(yaw_d), 0.0])
        y_d = _cross3(z_d, x_c)
        y_d /= float(np.linalg.norm(y_d))
        x_d = _cross3(y_d, z_d)
        r_d = np.column_stack((x_d, y_d, z_d))
        a = self.plant.attitude_rad
        r = rotation_from_euler(float(a[0]), float(a[1]), float(a[2]))
        thrust = float(np.dot(f, r[:, 2]))
        thrust = min(p.max_thrust_n, max(0.0, thrust))
        return thrust, self._attitude_torque(r_d, np.zeros(3))

    def _attitude_torque(self, r_d: np.ndarray, w_d: np.ndarray,
                         euler_d: tuple[float, float, float] | None = None) -> tuple[float, float, float]:
        a = self.plant.attitude_rad
        if self._loop is not None:
            if euler_d is None:
                euler_d = euler_from_rotation(r_d)
            if self.landed() and self.last_thrust_n < 0.8 * self.params.mass_kg * self.params.gravity_m_s2:
                self._loop.reset(a)  # on the ground, spooled down: the loops relaxed
            return self._loop.torque(self._dt, euler_d, a, self.plant.body_rate_rad_s)
        r = rotation_from_euler(float(a[0]), float(a[1]), float(a[2]))
        w = np.asarray(self.plant.body_rate_rad_s, dtype=float)
        e_r = 0.5 * _vee(r_d.T @ r - r.T @ r_d)
        e_w = w - r.T @ r_d @ w_d
        tau = -self._kr * e_r - self._kw * e_w + _cross3(w, self._j * w)
        lim = self.params.max_torque_nm
        return (
            _clip1(tau[0], -lim[0], lim[0]),
            _clip1(tau[1], -lim[1], lim[1]),
            _clip1(tau[2], -lim[2], lim[2]),
        )
