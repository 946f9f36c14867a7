"""Simulation only: the world's physics step and the control loops in lockstep with it.

On the desk the world and the two control loops run in one fixed-rate loop (the physics
rate): each tick advances the world by one step, then runs the arm and platform steps due
at that tick. A stall of the desk computer then stalls all three together: the plant never
runs on while its controllers are descheduled. One step per tick, never more: when the
desk computer stalls (this machine's hypervisor takes the CPU away for up to tens of ms),
simulation time runs slightly behind the wall clock instead of the world running open loop
on a stale torque command.

Fault injection ticks here too, on the app's clock, as the phase start times are. An
injected ``companion_stall`` is a stall of the whole companion: the tick steps the world on
its own until the stall ends, without returning to the event loop, so no control loop,
mission step, log drain or status line runs, and the clock jumps over it at once. The
control loops then see the periods they missed, as a real stall shows them.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING

from companion.flightlog.recorder import Channel
from companion.runtime.scheduler import FixedRateLoop, VirtualClock

if TYPE_CHECKING:
    from companion.safety.injection import FaultInjector
    from companion.sim.world import SimWorld

# the truth channel is recorded every this many physics steps
TRUTH_DECIMATION = 10


class SimLockstep:
    """Physics step, then the arm and platform steps due at this tick."""

    def __init__(
        self,
        world: SimWorld,
        physics_step: Callable[[float], None],
        physics_rate_hz: float,
        arm_every: int,
        platform_every: int,
        arm_loop: FixedRateLoop,
        platform_loop: FixedRateLoop,
        clock: VirtualClock | None,
        truth: Channel,
        injector: FaultInjector | None,
        phase_started_s: Mapping[str, float],
        now: Callable[[], float],
        after_tick: list[Callable[[float], None]] | None = None,
        app_clock: VirtualClock | None = None,
    ) -> None:
        self.world = world
        self.physics_step = physics_step
        self.dt_s = 1.0 / physics_rate_hz
        self.arm_every = arm_every  # physics steps per arm period
        self.platform_every = platform_every
        self.arm_loop = arm_loop
        self.platform_loop = platform_loop
        self.clock = clock  # real time: the world's time moves this clock
        self.truth = truth
        self.injector = injector
        self.phase_started_s = phase_started_s
        self.now = now
        self.after_tick = after_tick if after_tick is not None else []  # observers, e.g. the fault matrix
        self.app_clock = app_clock  # the app's simulated time (virtual runs), moved through a stall
        self.sim_loop: FixedRateLoop | None = None  # the loop running this tick, for its lateness
        self.k = 0
        self.arm_skipped = 0  # arm periods skipped by an injected overrun
        self._loops = ((arm_every, arm_loop), (platform_every, platform_loop))
        self._skipped = [0, 0]  # arm, platform periods an injected stall took, not yet charged
        self._truth_counter = 0

    def tick(self, t: float) -> None:
        if self.injector is not None:
            self.injector.tick(self.now(), self.phase_started_s)
            if self.injector.stall_end_s() > self.world.t_s:
                t += self._stall(self.injector) * self.dt_s  # the loops wake after it
        self._physics()
        if self.clock is not None:
            t = self.world.t_s
            self.clock.advance(t)
        late = self.sim_loop.stats.last_lateness_us if self.sim_loop is not None else 0.0
        for i, (every, loop) in enumerate(self._loops):
            if self.k % every == 0:
                missed = 0
                if loop is self.arm_loop and self.injector is not None:
                    # an injected overrun: each arm tick takes `factor` periods
                    factor = self.injector.arm_period_factor()
                    self.arm_skipped += 1
                    if self.arm_skipped < factor:
                        continue
                    missed, self.arm_skipped = factor - 1, 0
                missed += self._skipped[i]  # the periods of this loop that fell in a stall
                self._skipped[i] = 0
                t0 = time.monotonic()
                loop.step(t)
                loop.stats.record(late, (time.monotonic() - t0) * 1e6, missed)
        self.k += 1
        for observe in self.after_tick:
            observe(t)

    def _stall(self, injector: FaultInjector) -> int:
        """The world alone until the injected stall ends: physics steps (the autopilot, the
        servos, the sensors, the other faults) and nothing of the companion; returns how
        many. The app's clock moves with the world (what the injector logs is stamped with
        the world's time), but no task waiting on it runs before the stall is over."""
        steps = 0
        t0 = self.app_clock.t if self.app_clock is not None else 0.0
        while injector.stall_end_s() > self.world.t_s:
            self._physics()
            steps += 1
            if self.clock is not None:
                self.clock.advance(self.world.t_s)
            elif self.app_clock is not None:
                self.app_clock.advance(t0 + steps * self.dt_s)
            for i, every in enumerate((self.arm_every, self.platform_every)):
                if self.k % every == 0:
                    self._skipped[i] += 1
            self.k += 1
            for observe in self.after_tick:
                observe(self.world.t_s)
            injector.tick(self.world.t_s, self.phase_started_s)
        if self.sim_loop is not None:  # the scheduler's time jumps over the stall too
            self.sim_loop.stalled_periods = steps
        return steps

    def _physics(self) -> None:
        self.physics_step(self.dt_s)
        self._truth_counter += 1
        if self._truth_counter % TRUTH_DECIMATION == 0:
            plant = self.world.plant
            pos = plant.position_m
            self.truth.append(self.world.t_s, plant.contact_force_n, pos[0], pos[1], pos[2],
                              plant.attitude_rad[1])
