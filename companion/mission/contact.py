"""The contact phase's own state and its per-tick logic: touch, wall estimate, penetration.

The mission task starts a contact (the force profile, the guarded move towards the wall),
releases it and backs the tool off; the arm loop calls :meth:`ContactTracker.target` and
:meth:`ContactTracker.penetration_m` once per tick with that tick's force and tool
position. Everything the contact knows lives here, in one place:

* the guarded move: the tool's target advances past where the wall was assumed at
  ``touch_speed_m_s`` until the force first reaches ``touch_force_n``; the wall is then
  where the tool touched it (less the wall's deflection at that force) and the force
  profile starts at that instant;
* the wall estimate: the slow correction of :class:`WallPositionEstimator` while a force
  above 0.5 N is commanded and not released;
* the penetration: against the far end of the search until the touch, then against the
  touch point (:class:`PenetrationMonitor`);
* the release (a force ramp to zero) and the backoff (the tool's wall target pulled back
  in task space), started by the mission or by a fault reaction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.control.arm_kinematics import PlanarArmKinematics
from companion.control.trajectory import quintic_blend
from companion.control.vehicle_controller import ContactTarget
from companion.control.wall_estimator import PenetrationMonitor, WallPositionEstimator
from companion.mission.phases import ForceProfile

Triple = tuple[float, float, float]

# the wall estimator learns only while a force above this is commanded [N]
WALL_ESTIMATION_MIN_FORCE_N = 0.5


@dataclass
class ContactState:
    """The contact phase's state: written by the mission task and by :class:`ContactTracker`."""

    wall_x_m: float = math.nan  # world x of the wall: the approach's guess, then the touch point
    tool_target: Triple = (math.nan, math.nan, math.nan)  # tool (x, z, phi) in the level frame
    force_profile: ForceProfile | None = None
    force_t0: float = 0.0  # when the force profile started [s]
    release_from_n: float = 0.0
    release_t0: float = math.nan  # a release ramp started then [s] (NaN: none)
    release_s: float = 1.0
    in_hold_segment: bool = False
    # after the force is released, the tool backs off the wall in task space before the
    # joint-space retract (a joint path starts along the wall, and the body's motion
    # would bump the tool back into it)
    backoff_t0: float = math.nan
    backoff_s: float = 0.5
    backoff_m: float = 0.02
    # the guarded move to the wall (ContactPhase.touch_*): the tracker sets `touched` and
    # `force_t0` when the force first reaches `touch_force_n`
    touched: bool = True
    touch_t0: float = 0.0
    touch_force_n: float = 0.3
    touch_speed_m_s: float = 0.01
    touch_travel_m: float = 0.03

    @property
    def releasing(self) -> bool:
        return not math.isnan(self.release_t0)

    def search_advance(self, t: float) -> float:
        """How far [m] past the assumed wall the tool's target has moved in the search at ``t``."""
        if self.touched:
            return 0.0
        return min(self.touch_travel_m, self.touch_speed_m_s * max(0.0, t - self.touch_t0))

    def wall_backoff(self, t: float) -> float:
        """How far [m] the tool's wall target is pulled back from the wall at ``t``."""
        if math.isnan(self.backoff_t0):
            return 0.0
        return self.backoff_m * quintic_blend(t, self.backoff_t0, self.backoff_s)[0]

    def desired_force(self, t: float) -> tuple[float, float]:
        """Desired contact force [N] and rate [N/s] at ``t``."""
        if not math.isnan(self.release_t0):
            b, bd, _ = quintic_blend(t, self.release_t0, self.release_s)
            return self.release_from_n * (1.0 - b), -self.release_from_n * bd
        if self.force_profile is None or not self.touched:
            return 0.0, 0.0
        return self.force_profile.sample(t - self.force_t0)

    def start(self, t: float, profile: ForceProfile, touch_force_n: float, touch_speed_m_s: float,
              touch_travel_m: float) -> None:
        """A new contact at ``t`` [s]: the guarded move starts, the profile waits for the touch."""
        self.force_profile = profile
        self.release_t0 = math.nan
        self.touch_force_n = touch_force_n
        self.touch_speed_m_s = touch_speed_m_s
        self.touch_travel_m = touch_travel_m
        self.touch_t0 = self.force_t0 = t
        self.touched = False

    def start_release(self, t: float, duration_s: float) -> None:
        """Ramp the commanded force from its value at ``t`` to zero over ``duration_s``."""
        self.release_from_n = self.desired_force(t)[0]
        self.release_t0 = t
        self.release_s = duration_s

    def start_safety_release(self, t: float, ramp_s: float, backoff_m: float, backoff_s: float) -> None:
        """A fault reaction: the force to zero over ``ramp_s`` and the tool ``backoff_m`` off
        the wall over ``backoff_s``; a guarded move stops where it is."""
        self.start_release(t, ramp_s)
        self.backoff_m, self.backoff_s, self.backoff_t0 = backoff_m, backoff_s, t
        self.touched = True

    def end(self) -> None:
        """The arm leaves the wall (a joint-space retract takes over)."""
        self.force_profile = None
        self.release_t0 = math.nan
        self.backoff_t0 = math.nan


class ContactTracker:
    """The contact's per-tick logic, run by the arm loop: touch, wall estimate, penetration."""

    def __init__(self, state: ContactState, kinematics: PlanarArmKinematics,
                 wall_estimator: WallPositionEstimator, penetration: PenetrationMonitor) -> None:
        self.state = state
        self.kinematics = kinematics
        self.wall_estimator = wall_estimator
        self.penetration = penetration

    def reset(self) -> None:
        """A new contact: forget the wall estimate and the touch point."""
        self.wall_estimator.reset()
        self.penetration.reset()

    def target(self, t: float, dt: float, force_n: float, arm_base_x_m: float,
               q_level: Triple) -> ContactTarget:
        """This tick's contact target, after the touch check and the wall estimate's update.

        ``force_n`` [N] is this tick's force reading, ``arm_base_x_m`` [m] the arm base's
        world x and ``q_level`` [rad] the joints in the level frame (the tool's position at
        the touch).
        """
        c = self.state
        if not c.touched and force_n >= c.touch_force_n:
            # the guarded move found the wall: it is here, and the force profile starts now
            tool_x = arm_base_x_m + self.kinematics.forward(q_level)[0]
            c.wall_x_m = self.penetration.touched(tool_x, force_n)
            c.force_t0 = t
            c.touched = True
        force_sp, rate = c.desired_force(t)
        if force_sp > WALL_ESTIMATION_MIN_FORCE_N and math.isnan(c.release_t0):
            self.wall_estimator.update(dt, force_sp, force_n)
        wall = c.wall_x_m + c.search_advance(t) + self.wall_estimator.offset_m - c.wall_backoff(t)
        return ContactTarget(wall, c.tool_target[1], c.tool_target[2], force_sp, rate)

    def penetration_m(self, tool_world_x_m: float) -> float:
        """How far [m] the tool is past the wall (negative: short of it), for the contact limit."""
        c = self.state
        return self.penetration.update(tool_world_x_m, c.wall_x_m + c.touch_travel_m)
