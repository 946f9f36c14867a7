"""The platform loop: vehicle pose -> platform NGFTSMC -> thrust and torques, or thrust and attitude.

One :meth:`PlatformLoop.tick` per platform period (``platform.rate_hz``): read the pose
(the arm loop's latency-compensated estimate, or the autopilot's newest state before the
first arm tick), run the platform law on the mission's reference, write the setpoint once,
record it, and kick the systemd watchdog (so a hung control loop stops the service).

In ``thrust_torque`` mode the rotor command also carries the arm's reaction torque, which
changes at the arm's rate: :class:`RotorOutput` sends it from both loops, in the cycle the
joint torques go out.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from companion.control.platform_controller import OutputMode, PlatformCommand, PlatformReference
from companion.control.vehicle_controller import Pose, VehicleController, euler_rates_from_body_rates
from companion.drivers.base import AttitudeSetpoint, Autopilot, ThrustTorqueSetpoint, VehicleState
from companion.flightlog.recorder import Channel
from companion.mission.runner import ArmMode, Setpoints
from companion.runtime.sd_notify import Notifier


def measured_pose(vs: VehicleState | None) -> Pose | None:
    """An autopilot state as a Pose (None before the first)."""
    if vs is None:
        return None
    return Pose(
        vs.position_m,
        vs.velocity_m_s,
        vs.attitude_rad,
        euler_rates_from_body_rates(vs.attitude_rad, vs.body_rate_rad_s),
    )


@dataclass
class LoopExchange:
    """What one loop hands the other between ticks (nothing else is shared)."""

    pose: Pose | None = None  # the arm loop's pose estimate of its last tick
    platform_cmd: PlatformCommand | None = None  # the platform loop's last command


class RotorOutput:
    """thrust_torque mode: the platform's torques plus the arm's reaction, cancelled at the
    arm's rate, in the cycle the joint torques go out (``VehicleController.rotor_torque``)."""

    def __init__(self, control: VehicleController, autopilot: Autopilot, setpoints: Setpoints,
                 exchange: LoopExchange) -> None:
        self.control = control
        self.autopilot = autopilot
        self.setpoints = setpoints
        self.exchange = exchange

    def send(self, t: float, pose: Pose) -> None:
        cmd = self.exchange.platform_cmd
        if cmd is None or not self.setpoints.platform_active:
            return
        if self.control.platform.mode is OutputMode.THRUST_TORQUE:
            torque = self.control.rotor_torque(cmd.torque_nm, pose)
            self.autopilot.send_thrust_torque(ThrustTorqueSetpoint(t, cmd.thrust_n, torque))


class LoopWatchdog:
    """systemd: READY once both control loops have ticked, then WATCHDOG at its interval."""

    def __init__(self, notifier: Notifier | None) -> None:
        self.notifier = notifier
        self.ticked: set[str] = set()
        self.ready_sent = False
        self._next = 0.0

    def kick(self) -> None:
        n = self.notifier
        if n is None:
            return
        if not self.ready_sent and {"arm", "platform"} <= self.ticked:
            n.ready("loops running")
            self.ready_sent = True
        interval = n.watchdog_interval_s
        now = time.monotonic()
        if interval is not None and now >= self._next:
            n.watchdog()
            self._next = now + interval


class PlatformLoop:
    """One platform tick: read the pose, run the platform law, write one setpoint, record."""

    def __init__(self, control: VehicleController, autopilot: Autopilot, setpoints: Setpoints,
                 exchange: LoopExchange, rotors: RotorOutput, rate_hz: float, channel: Channel,
                 watchdog: LoopWatchdog) -> None:
        self.control = control
        self.autopilot = autopilot
        self.setpoints = setpoints
        self.exchange = exchange
        self.rotors = rotors
        self.period_s = 1.0 / rate_hz
        self.channel = channel
        self.watchdog = watchdog

    def tick(self, t: float) -> None:
        self.watchdog.ticked.add("platform")
        pose = self.exchange.pose
        if pose is None:
            pose = measured_pose(self.autopilot.latest_state())
        sp = self.setpoints
        if pose is not None and sp.platform_active and sp.platform_path is not None:
            p, v, a = sp.platform_reference(t)
            contact = sp.arm_mode is ArmMode.CONTACT
            force_d = sp.desired_force(t)[0] if contact else 0.0
            ref = PlatformReference(p, v, a, sp.yaw_rad, force_d, in_contact=contact)
            cmd = self.control.platform_step(self.period_s, pose, ref, reaction_feedforward=False)
            self.exchange.platform_cmd = cmd
            if self.control.platform.mode is OutputMode.THRUST_TORQUE:
                self.rotors.send(t, pose)
            else:
                self.autopilot.send_attitude_target(AttitudeSetpoint(t, cmd.thrust_n, cmd.attitude_rad))
            self.channel.append(
                t, *pose.position_m, *p, *pose.attitude_rad, *cmd.attitude_rad, cmd.thrust_n, *cmd.torque_nm
            )
        self.watchdog.kick()
