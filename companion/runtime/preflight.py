"""The preflight checks of the mission's first phase: links, servos, force sensor.

The profile is valid (or the app would not have started); this waits a short while for
every device to report, then lists what is wrong in words a person can act on.
"""

from __future__ import annotations

from typing import Protocol

from companion.drivers.base import Autopilot, ForceSensor, JointActuators

# how long the devices get to report [s]
DEVICE_WAIT_S = 3.0
POLL_S = 0.05


class Clock(Protocol):
    def now(self) -> float: ...

    async def sleep(self, seconds: float) -> None: ...


async def preflight_problems(autopilot: Autopilot, joints: JointActuators, force_sensor: ForceSensor,
                             clock: Clock) -> list[str]:
    """What keeps the vehicle from flying (empty: ready)."""
    problems: list[str] = []
    deadline = clock.now() + DEVICE_WAIT_S
    while clock.now() < deadline:
        if (
            autopilot.latest_state() is not None
            and joints.latest() is not None
            and force_sensor.latest() is not None
            and autopilot.status().link_ok
        ):
            break
        await clock.sleep(POLL_S)
    if not autopilot.status().link_ok or autopilot.latest_state() is None:
        problems.append("autopilot: no telemetry")
    elif autopilot.status().armed:
        # e.g. a service restart in the air: never start a mission from the top there
        problems.append("autopilot: already armed; a mission starts disarmed on the ground")
    sample = joints.latest()
    if sample is None:
        problems.append("joints: no reply from the servos")
    elif any(sample.error_code):
        problems.append(f"joints: servo error codes {sample.error_code}")
    if force_sensor.latest() is None:
        problems.append("force sensor: not streaming")
    return problems
