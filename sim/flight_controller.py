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
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from companion.drivers.base import FlightMode

__all__ = [
    "CommandResult",
    "FcMode",
    "FlightController",
    "FlightControllerParams",
    "PlatformPlantPort",
    "attitude_gains",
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
    """Internal modes; TAKEOFF is PX4's AUTO.TAKEOFF."""

    MANUAL = "manual"
    HOLD = "hold"
    OFFBOARD = "offboard"
    LAND = "land"
    RETURN = "return"
    TAKEOFF = "takeoff"

    @property
    def flight_mode(self) -> FlightMode:
        """The app-level FlightMode (TAKEOFF has none: UNKNOWN)."""
        return FlightMode.UNKNOWN if self is FcMode.TAKEOFF else FlightMode(self.value)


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
        self._att_sp = _AttitudeTarget(self.t_s, a, w, thrust_n, climb_rate_m_s)
        self._tt_sp = None

    def thrust_torque_setpoint(self, thrust_n: float, torque_nm: Sequence[float]) -> None:
        """Thrust [N] and body torques [N m] (``thrust_torque`` mode); also a keep-alive."""
        t = (float(torque_nm[0]), float(torque_nm[1]), float(torque_nm[2]))
        self._tt_sp = _ThrustTorqueTarget(self.t_s, float(thrust_n), t)
        self._att_sp = None

    def setpoint_age_s(self) -> float:
        """Age of the newest setpoint of either kind [s] (inf if none)."""
        ts = [s.t_s for s in (self._att_sp, self._tt_sp) if s is not None]
        return self.t_s - max(ts) if ts else math.inf

    def _stream_alive(self) -> bool:
        return self.setpoint_age_s() < self.params.offboard_loss_timeout_s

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
        if self.mode is FcMode.OFFBOARD and self.params.offboard_requires_stream and (
            not self._stream_alive()
        ):
            return self._deny("Arming denied: no offboard setpoint stream")
        if self.mode in (FcMode.LAND, FcMode.RETURN):
            return self._deny(f"Arming denied: not in {self.mode.name}")
        self.armed = True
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
                and not self._stream_alive()):
            return self._deny("Switching to OFFBOARD denied: no setpoint stream")
        self._enter(FcMode(mode.value))
        return CommandResult.ACCEPTED, mode.name

    def _enter(self, mode: FcMode) -> None:
        if mode in (FcMode.HOLD, FcMode.LAND, FcMode.RETURN, FcMode.MANUAL):
            self._hold_here()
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
                climb = float(np.clip(p.pos_wn_rad_s[1] * (self._level_hold_z - float(pos[2])), -1.0, 1.0))
                level = _AttitudeTarget(self.t_s, (0.0, 0.0, self._hold_yaw), (0.0, 0.0, 0.0), None, climb)
                return self._attitude_mode(level)
            if self._guided_target is not None:
                target = self._guided_target[1]
                self._z_ref = min(float(target[2]), self._z_ref + p.takeoff_speed_m_s * dt_s)
                vz = p.takeoff_speed_m_s if self._z_ref < target[2] else 0.0
                goal = np.array([target[0], target[1], self._z_ref])
                return self._position_mode(goal, np.array([0.0, 0.0, vz]), self._hold_yaw)
            return self._position_mode(self._hold_m, zero, self._hold_yaw)
        if mode is FcMode.HOLD:
            return self._position_mode(self._hold_m, zero, self._hold_yaw)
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
            return self._position_mode(goal, np.array([0.0, 0.0, -p.land_speed_m_s]),
                                       self._hold_yaw, z_velocity_only=True)
        if mode is FcMode.RETURN:
            goal = np.array([self.home_m[0], self.home_m[1], max(float(pos[2]), self.home_m[2] + 1.0)])
            if float(np.linalg.norm(goal[:2] - pos[:2])) < 0.3:
                self._enter(FcMode.LAND)
            return self._position_mode(goal, zero, self._hold_yaw)
        # MANUAL with sticks centred: level at the current yaw, hover thrust.
        yaw = float(self.plant.attitude_rad[2])
        r_d = rotation_from_euler(0.0, 0.0, yaw)
        return p.mass_kg * p.gravity_m_s2, self._attitude_torque(r_d, zero)

    def _attitude_mode(self, sp: _AttitudeTarget) -> tuple[float, tuple[float, float, float]]:
        p = self.params
        r_d = rotation_from_euler(*sp.attitude_rad)
        torque = self._attitude_torque(r_d, np.asarray(sp.body_rate_rad_s, dtype=float))
        if sp.thrust_n is not None:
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
        acc[:2] = np.clip(acc[:2], -4.0, 4.0)
        acc[2] = float(np.clip(acc[2], -0.7 * p.gravity_m_s2, 6.0))
        f = p.mass_kg * (acc + np.array([0.0, 0.0, p.gravity_m_s2]))
        # tilt limit
        horiz = float(np.linalg.norm(f[:2]))
        max_h = f[2] * math.tan(p.max_tilt_rad)
        if horiz > max_h > 0.0:
            f[:2] *= max_h / horiz
        z_d = f / float(np.linalg.norm(f))
        x_c = np.array([math.cos(yaw_d), math.sin(yaw_d), 0.0])
        y_d = np.cross(z_d, x_c)
        y_d /= float(np.linalg.norm(y_d))
        x_d = np.cross(y_d, z_d)
        r_d = np.column_stack((x_d, y_d, z_d))
        a = self.plant.attitude_rad
        r = rotation_from_euler(float(a[0]), float(a[1]), float(a[2]))
        thrust = float(np.dot(f, r[:, 2]))
        thrust = min(p.max_thrust_n, max(0.0, thrust))
        return thrust, self._attitude_torque(r_d, np.zeros(3))

    def _attitude_torque(self, r_d: np.ndarray, w_d: np.ndarray) -> tuple[float, float, float]:
        a = self.plant.attitude_rad
        r = rotation_from_euler(float(a[0]), float(a[1]), float(a[2]))
        w = np.asarray(self.plant.body_rate_rad_s, dtype=float)
        e_r = 0.5 * _vee(r_d.T @ r - r.T @ r_d)
        e_w = w - r.T @ r_d @ w_d
        tau = -self._kr * e_r - self._kw * e_w + np.cross(w, self._j * w)
        lim = self.params.max_torque_nm
        return (
            float(np.clip(tau[0], -lim[0], lim[0])),
            float(np.clip(tau[1], -lim[1], lim[1])),
            float(np.clip(tau[2], -lim[2], lim[2])),
        )
