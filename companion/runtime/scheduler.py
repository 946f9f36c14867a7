"""Fixed-rate loops on an asyncio event loop, woken by kernel timers, with timing statistics.

Why not ``asyncio.sleep``: the event loop waits in ``epoll_wait``, whose timeout has a
1 ms granularity, so a plain sleep wakes ~1.1 ms late at p99 (uvloop ~0.6 ms). Here each
loop owns a Linux ``timerfd`` armed with an *absolute, periodic* CLOCK_MONOTONIC deadline:
the kernel's high-resolution timer makes the descriptor readable on time, ``epoll``
returns at once, and the step runs in the reader callback. Deadlines are
``start + k * period``, so there is no drift, and the timer's expiration count tells
how many periods were missed (overruns).

The scheduler owns timing (architecture.md, after ros2_control): per loop it records the
wake-up lateness (now - deadline), the execution time of the step and the overruns.
Where ``timerfd`` is not available (not Linux), a thread sleeping on ``time.sleep`` with
absolute deadlines wakes the loop through ``call_soon_threadsafe`` instead.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import math
import os
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

StepFunction = Callable[[float], None]

_CLOCK_MONOTONIC = 1
_TFD_NONBLOCK = os.O_NONBLOCK
_TFD_CLOEXEC = os.O_CLOEXEC
_TFD_TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        lib = ctypes.CDLL(name, use_errno=True)
        lib.timerfd_create.argtypes = [ctypes.c_int, ctypes.c_int]
        lib.timerfd_settime.argtypes = [
            ctypes.c_int,
            ctypes.c_int,
            ctypes.POINTER(_Itimerspec),
            ctypes.POINTER(_Itimerspec),
        ]
        return lib
    except (OSError, AttributeError):
        return None


_LIBC = _libc()


def timerfd_available() -> bool:
    return _LIBC is not None


def _timespec(seconds: float) -> _Timespec:
    sec = math.floor(seconds)
    return _Timespec(int(sec), round((seconds - sec) * 1e9))


class _PeriodicTimerFd:
    """A CLOCK_MONOTONIC timerfd firing at ``first_deadline + k * period``."""

    def __init__(self, period_s: float, first_deadline_s: float) -> None:
        assert _LIBC is not None
        fd = _LIBC.timerfd_create(_CLOCK_MONOTONIC, _TFD_NONBLOCK | _TFD_CLOEXEC)
        if fd < 0:
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_create: {os.strerror(err)}")
        self.fd = fd
        spec = _Itimerspec(_timespec(period_s), _timespec(first_deadline_s))
        if _LIBC.timerfd_settime(fd, _TFD_TIMER_ABSTIME, ctypes.byref(spec), None) != 0:
            err = ctypes.get_errno()
            os.close(fd)
            raise OSError(err, f"timerfd_settime: {os.strerror(err)}")

    def expirations(self) -> int:
        """Periods elapsed since the last read (0 if none)."""
        try:
            return int(struct.unpack("Q", os.read(self.fd, 8))[0])
        except BlockingIOError:
            return 0

    def close(self) -> None:
        os.close(self.fd)


@dataclass(frozen=True, slots=True)
class LoopTiming:
    """Timing summary of one loop [microseconds]; ``overruns`` counts missed periods."""

    name: str
    rate_hz: float
    ticks: int
    overruns: int
    lateness_p50_us: float
    lateness_p99_us: float
    lateness_max_us: float
    exec_p50_us: float
    exec_p99_us: float
    exec_max_us: float

    def as_dict(self) -> dict[str, float | int | str]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


class LoopStats:
    """Lateness and execution time of every tick (kept in a ring of ``capacity`` samples)."""

    def __init__(self, name: str, rate_hz: float, capacity: int = 200_000) -> None:
        self.name = name
        self.rate_hz = rate_hz
        self._lateness = np.zeros(capacity)
        self._exec = np.zeros(capacity)
        self._capacity = capacity
        self.ticks = 0
        self.overruns = 0
        self.overrun_streak = 0
        self.last_lateness_us = 0.0
        self.last_exec_us = 0.0

    def record(self, lateness_us: float, exec_us: float, missed: int) -> None:
        i = self.ticks % self._capacity
        self._lateness[i] = lateness_us
        self._exec[i] = exec_us
        self.ticks += 1
        self.overruns += missed
        self.overrun_streak = self.overrun_streak + 1 if missed else 0
        self.last_lateness_us = lateness_us
        self.last_exec_us = exec_us

    def summary(self) -> LoopTiming:
        n = min(self.ticks, self._capacity)
        lat = self._lateness[:n] if n else np.zeros(1)
        ex = self._exec[:n] if n else np.zeros(1)
        return LoopTiming(
            self.name,
            self.rate_hz,
            self.ticks,
            self.overruns,
            float(np.percentile(lat, 50)),
            float(np.percentile(lat, 99)),
            float(lat.max()),
            float(np.percentile(ex, 50)),
            float(np.percentile(ex, 99)),
            float(ex.max()),
        )


class FixedRateLoop:
    """One loop: ``step(t)`` called every ``1 / rate_hz`` seconds; ``t`` is the deadline [s]."""

    def __init__(self, name: str, rate_hz: float, step: StepFunction) -> None:
        if not rate_hz > 0.0:
            raise ValueError(f"{name}: rate must be > 0 Hz, got {rate_hz}")
        self.name = name
        self.rate_hz = rate_hz
        self.period_s = 1.0 / rate_hz
        self.step = step
        self.stats = LoopStats(name, rate_hz)
        self._start_s = 0.0
        self._k = 0
        self.error: BaseException | None = None
        # set by a step that stood for a stall of the whole process (an injected
        # companion_stall, simulation only): the periods of this loop it took beyond its own
        self.stalled_periods = 0

    def _run_tick(self, missed: int) -> None:
        self._k += 1 + missed
        deadline = self._start_s + (self._k - 1) * self.period_s
        woke = time.monotonic()
        try:
            self.step(deadline)
        except Exception as exc:  # the owner decides; one bad step must be seen, not lost
            self.error = exc
            raise
        finally:
            done = time.monotonic()
            self.stats.record((woke - deadline) * 1e6, (done - woke) * 1e6, missed)


class _Loops:
    """The loops a scheduler runs, and their timing."""

    loops: list[FixedRateLoop]

    def add_loop(self, name: str, rate_hz: float, step: StepFunction) -> FixedRateLoop:
        loop = FixedRateLoop(name, rate_hz, step)
        self.loops.append(loop)
        return loop

    def timing(self) -> list[LoopTiming]:
        return [loop.stats.summary() for loop in self.loops]


class Scheduler(_Loops):
    """Runs fixed-rate loops together on the current event loop until stopped."""

    def __init__(self) -> None:
        self.loops: list[FixedRateLoop] = []
        self._timers: list[_PeriodicTimerFd] = []
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._failed: asyncio.Future[None] | None = None

    async def run(self, stop: asyncio.Event) -> None:
        """Run every loop until ``stop`` is set; re-raises the first exception of a step."""
        aloop = asyncio.get_running_loop()
        self._failed = aloop.create_future()
        start = time.monotonic() + 0.002
        try:
            for loop in self.loops:
                loop._start_s = start
                if timerfd_available():
                    timer = _PeriodicTimerFd(loop.period_s, start)
                    self._timers.append(timer)
                    aloop.add_reader(timer.fd, self._on_timer, loop, timer)
                else:
                    thread = threading.Thread(
                        target=self._ticker, args=(aloop, loop, start), daemon=True, name=f"tick-{loop.name}"
                    )
                    self._threads.append(thread)
                    thread.start()
            stop_task: asyncio.Future[object] = asyncio.ensure_future(stop.wait())
            failed: asyncio.Future[object] = self._failed  # type: ignore[assignment]
            done, _ = await asyncio.wait({stop_task, failed}, return_when=asyncio.FIRST_COMPLETED)
            stop_task.cancel()
            if failed in done:
                failed.result()
        finally:
            self._stop.set()
            for timer in self._timers:
                aloop.remove_reader(timer.fd)
                timer.close()
            self._timers.clear()
            for thread in self._threads:
                thread.join(timeout=1.0)
            self._threads.clear()
            self._stop.clear()

    def _on_timer(self, loop: FixedRateLoop, timer: _PeriodicTimerFd) -> None:
        expirations = timer.expirations()
        if expirations == 0:
            return
        self._tick(loop, expirations - 1)

    def _tick(self, loop: FixedRateLoop, missed: int) -> None:
        try:
            loop._run_tick(missed)
        except Exception as exc:
            if self._failed is not None and not self._failed.done():
                self._failed.set_exception(exc)

    def _ticker(self, aloop: asyncio.AbstractEventLoop, loop: FixedRateLoop, start: float) -> None:
        k = 0
        while not self._stop.is_set():
            deadline = start + k * loop.period_s
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            now = time.monotonic()
            missed = max(0, int((now - deadline) / loop.period_s))
            k += 1 + missed
            aloop.call_soon_threadsafe(self._tick, loop, missed)


def new_event_loop() -> asyncio.AbstractEventLoop:
    """An event loop, uvloop's when installed."""
    try:
        import uvloop
    except ImportError:
        return asyncio.new_event_loop()
    loop: asyncio.AbstractEventLoop = uvloop.new_event_loop()
    return loop


class VirtualClock:
    """Simulated time for runs faster than real time: ``now()`` and an awaitable ``sleep``."""

    def __init__(self) -> None:
        self.t = 0.0
        self._waiters: list[tuple[float, asyncio.Future[None]]] = []

    def now(self) -> float:
        return self.t

    async def sleep(self, seconds: float) -> None:
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._waiters.append((self.t + max(0.0, seconds), fut))
        await fut

    def advance(self, t: float) -> None:
        """Move time to ``t`` and wake every sleeper whose time has come."""
        self.t = t
        due = [w for w in self._waiters if w[0] <= t + 1e-12]
        if due:
            self._waiters = [w for w in self._waiters if w[0] > t + 1e-12]
            for _, fut in due:
                if not fut.done():
                    fut.set_result(None)


class RealClock:
    """The monotonic clock and ``asyncio.sleep`` (onboard, and ``--sim`` in real time)."""

    @staticmethod
    def now() -> float:
        return time.monotonic()

    @staticmethod
    async def sleep(seconds: float) -> None:
        await asyncio.sleep(seconds)


class VirtualScheduler(_Loops):
    """The same loops on simulated time: deadlines in order, ``speed`` times real time.

    ``speed = inf`` runs as fast as the machine allows. Between ticks the event loop gets
    a turn so tasks waiting on :class:`VirtualClock` (the mission) move on. Lateness is
    zero by construction; execution times are real.
    """

    def __init__(self, clock: VirtualClock, speed: float = math.inf) -> None:
        self.loops: list[FixedRateLoop] = []
        self.clock = clock
        self.speed = speed

    async def run(self, stop: asyncio.Event) -> None:
        start_wall = time.monotonic()
        start_t = self.clock.t
        ticks = [0] * len(self.loops)
        while not stop.is_set():
            i = min(range(len(self.loops)), key=lambda j: (start_t + ticks[j] * self.loops[j].period_s, j))
            loop = self.loops[i]
            deadline = start_t + ticks[i] * loop.period_s
            ticks[i] += 1
            self.clock.advance(deadline)
            if math.isfinite(self.speed):
                ahead = (deadline - start_t) / self.speed - (time.monotonic() - start_wall)
                if ahead > 0.002:
                    await asyncio.sleep(ahead)
            t0 = time.monotonic()
            loop.step(deadline)
            loop.stats.record(0.0, (time.monotonic() - t0) * 1e6, loop.stalled_periods)
            if loop.stalled_periods:
                self._skip_stall(i, ticks, start_t)
            if i == 0:
                await asyncio.sleep(0)  # let the tasks woken by the clock run

    def _skip_stall(self, i: int, ticks: list[int], start_t: float) -> None:
        """Loop ``i``'s step stood for a stall: simulated time jumps over it, and every loop's
        periods inside it are skipped and counted as missed (as a real stall misses them)."""
        stalled = self.loops[i]
        ticks[i] += stalled.stalled_periods
        stalled.stalled_periods = 0
        resume = start_t + ticks[i] * stalled.period_s
        for j, loop in enumerate(self.loops):
            if j != i:
                skipped = max(0, math.ceil((resume - start_t) / loop.period_s - 1e-9) - ticks[j])
                ticks[j] += skipped
                loop.stats.overruns += skipped
