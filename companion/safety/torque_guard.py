"""What joint torque may go out after the arm law failed: the law's, the last safe one, none.

Pure, like the supervisor: the arm loop hands it each tick's torque from the law (and the
error text when the law raised) and gets back the torque to send and the reactions to
apply. After a non-finite torque (or a raised law) the last finite torque is held for
``safety.controller_fault_hold_s``; a law still failing then has the arm go limp: every
joint off, and the platform handed to the autopilot (its law counts on a working arm).
"""

from __future__ import annotations

import math

from companion.safety.supervisor import Fault, Reaction, SafetySupervisor

Triple = tuple[float, float, float]


class TorqueGuard:
    """Holds the last safe joint torque [N m] across a failing arm law, for a bounded time [s]."""

    def __init__(self, supervisor: SafetySupervisor, hold_s: float) -> None:
        self.supervisor = supervisor
        self.hold_s = hold_s
        self.last_safe: Triple | None = None
        self.failing_since = math.nan

    def check(self, t: float, torque: Triple, error: str, all_joints_off: bool
              ) -> tuple[Triple, list[Reaction]]:
        """The torque to send at ``t`` [s] and the reactions to apply (first the fault, then
        the arm going limp); ``all_joints_off``: every joint is already switched off."""
        if not error and all(math.isfinite(x) for x in torque):
            self.failing_since = math.nan
            self.last_safe = torque
            return torque, []
        reactions: list[Reaction] = []
        reaction = self.supervisor.check_command(t, torque, error)
        if reaction is not None:
            reactions.append(reaction)
        if math.isnan(self.failing_since):
            self.failing_since = t
        held = t - self.failing_since
        if self.last_safe is not None and held <= self.hold_s:
            return self.last_safe, reactions
        if not all_joints_off:
            # no arm law any more: the arm goes limp, and the platform law (which counts
            # on a working arm) hands the vehicle to the autopilot
            reactions.append(Reaction(t, Fault.CONTROLLER, f"arm controller still failing after "
                                      f"{held * 1e3:.0f} ms: torque off on every joint",
                                      self.supervisor.platform_action(Fault.CONTROLLER), stop_platform=True,
                                      all_joints_off=True))
        return (0.0, 0.0, 0.0), reactions
