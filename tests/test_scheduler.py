"""The fixed-rate scheduler: deadlines without drift, overruns counted, errors surfaced.

No timing figure is asserted here (speed belongs in bench/bench_scheduler.py); these are
properties that hold on any machine.
"""

from __future__ import annotations

import asyncio
import itertools
import time

import pytest

from companion.runtime.scheduler import FixedRateLoop, Scheduler, VirtualClock, VirtualScheduler


def _run(scheduler: Scheduler, seconds: float) -> None:
    async def main() -> None:
        stop = asyncio.Event()
        asyncio.get_running_loop().call_later(seconds, stop.set)
        await scheduler.run(stop)

    asyncio.run(main())


def test_deadlines_are_multiples_of_the_period_from_one_start() -> None:
    scheduler = Scheduler()
    deadlines: list[float] = []
    scheduler.add_loop("fast", 200.0, deadlines.append)
    _run(scheduler, 0.5)
    assert len(deadlines) > 20
    steps = [b - a for a, b in itertools.pairwise(deadlines)]
    # every deadline is start + k * period: differences are whole periods, never drifting
    for d in steps:
        assert d == pytest.approx(round(d / 0.005) * 0.005, abs=1e-9)
    # every period from the loop's start to its last deadline is counted once, run or missed
    # (the first tick too may come late by whole periods on a loaded machine)
    loop = scheduler.loops[0]
    total = loop.stats
    assert total.ticks == len(deadlines)
    assert total.ticks + total.overruns == round((deadlines[-1] - loop._start_s) / 0.005) + 1


def test_two_loops_run_together_at_their_own_rates() -> None:
    scheduler = Scheduler()
    counts = {"a": 0, "b": 0}

    def step_a(t: float) -> None:
        counts["a"] += 1

    def step_b(t: float) -> None:
        counts["b"] += 1

    scheduler.add_loop("a", 400.0, step_a)
    scheduler.add_loop("b", 100.0, step_b)
    _run(scheduler, 0.6)
    a, b = scheduler.loops
    # counted periods (run + missed) follow the rates 4:1 whatever the machine's load
    assert (a.stats.ticks + a.stats.overruns) == pytest.approx(
        4 * (b.stats.ticks + b.stats.overruns), rel=0.1
    )
    assert counts["a"] == a.stats.ticks and counts["b"] == b.stats.ticks


def test_a_step_longer_than_its_period_is_counted_as_overrun() -> None:
    scheduler = Scheduler()
    scheduler.add_loop("slow", 500.0, lambda t: time.sleep(0.0045))  # 4.5 ms work in a 2 ms period
    _run(scheduler, 0.3)
    stats = scheduler.loops[0].stats
    assert stats.overruns >= stats.ticks  # at least one missed period per run period
    assert stats.summary().exec_p50_us >= 4000


def test_an_exception_in_a_step_stops_the_run_and_is_raised() -> None:
    scheduler = Scheduler()
    calls = []

    def bad(t: float) -> None:
        calls.append(t)
        if len(calls) == 3:
            raise RuntimeError("controller exploded")

    scheduler.add_loop("bad", 100.0, bad)
    with pytest.raises(RuntimeError, match="exploded"):
        _run(scheduler, 5.0)
    assert len(calls) == 3


def test_a_rate_must_be_positive() -> None:
    with pytest.raises(ValueError, match="rate must be > 0"):
        Scheduler().add_loop("x", 0.0, lambda t: None)


def test_a_stalled_step_makes_simulated_time_jump_and_every_loop_miss_its_periods() -> None:
    """A virtual-time step that stood for a stall of the whole process (an injected
    companion_stall sets ``stalled_periods``): the clock jumps over it, no loop runs inside
    it, and each loop counts the periods it missed there as overruns."""
    clock = VirtualClock()
    sched = VirtualScheduler(clock)
    seen: dict[str, list[float]] = {"physics": [], "status": []}
    stop = asyncio.Event()
    physics: list[FixedRateLoop] = []

    def physics_step(t: float) -> None:
        seen["physics"].append(t)
        if len(seen["physics"]) == 10:  # at t = 9 ms: a 300 ms stall
            physics[0].stalled_periods = 300
        if t >= 0.5:
            stop.set()

    physics.append(sched.add_loop("physics", 1000.0, physics_step))
    status = sched.add_loop("status", 20.0, lambda t: seen["status"].append(t))
    asyncio.run(sched.run(stop))
    p = seen["physics"]
    assert p[9] == pytest.approx(0.009) and p[10] == pytest.approx(0.310)  # the jump
    assert all(b - a == pytest.approx(0.001) for a, b in itertools.pairwise(p[10:]))
    assert not [t for t in seen["status"] if 0.009 < t < 0.310]  # nothing ran inside it
    assert seen["status"][:2] == [0.0, pytest.approx(0.35)]  # 0.05-0.30 skipped
    assert physics[0].stats.overruns == 300
    assert status.stats.overruns == 6  # 0.05, 0.10, ..., 0.30
