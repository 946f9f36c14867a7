"""Benchmark: wake-up lateness of the 1 kHz arm loop and the 500 Hz platform loop running together.

Plain script, not a test:  python bench/bench_scheduler.py [--seconds 10] [--no-uvloop]

Each loop runs the real controller step (arm task-space rbfnn, platform rbfnn) so the
figures include realistic work. Prints lateness p50/p99/max and execution time per loop,
overruns, and the CPU used by the process as per cent of one core. Target: p99 lateness
<= 200 us on the development machine.
"""

from __future__ import annotations

import argparse
import asyncio
import platform
import resource
import time

from companion.control.arm_controller import ArmMeasurement, ArmReference, ArmSpace
from companion.control.platform_controller import PlatformReference, PlatformState
from companion.control.variants import ControllerVariant
from companion.profiles.profile import load_study_profile
from companion.runtime.scheduler import Scheduler, new_event_loop, timerfd_available
from companion.study import builders


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--no-uvloop", action="store_true")
    args = parser.parse_args()
    profile = load_study_profile("coupled")
    arm = builders.build_arm_controller(profile, ControllerVariant.RBFNN)
    plat = builders.build_platform_controller(profile, ControllerVariant.RBFNN)
    meas = ArmMeasurement((0.4584, 0.7922, 0.3094), (0.0, 0.0, 0.0), 5.0)
    aref = ArmReference(ArmSpace.TASK, (0.7485, -0.3072, 1.56), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    state = PlatformState((1.0, 0.0, 2.0), (0.0, 0.0, 0.0), (0.0, 0.2, 0.0), (0.0, 0.0, 0.0))
    pref = PlatformReference((1.0, 0.0, 2.0), contact_force_n=5.0)

    scheduler = Scheduler()
    scheduler.add_loop("arm", 1000.0, lambda t: arm.step(0.001, aref, meas))
    scheduler.add_loop("platform", 500.0, lambda t: plat.step(0.002, pref, state))

    async def run() -> None:
        stop = asyncio.Event()
        asyncio.get_running_loop().call_later(args.seconds, stop.set)
        await scheduler.run(stop)

    loop = asyncio.new_event_loop() if args.no_uvloop else new_event_loop()
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    wall0 = time.monotonic()
    loop.run_until_complete(run())
    wall = time.monotonic() - wall0
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    cpu = (cpu1.ru_utime - cpu0.ru_utime + cpu1.ru_stime - cpu0.ru_stime) / wall * 100.0
    print(
        f"machine: {platform.machine()} python {platform.python_version()}"
        f"  event loop: {type(loop).__module__}"
        f"  timer: {'timerfd' if timerfd_available() else 'thread'}  {args.seconds:g} s"
    )
    print(
        f"{'loop':10s} {'ticks':>7s} {'overruns':>8s} {'late p50':>9s} {'p99':>7s} {'max':>8s}  "
        f"{'exec p50':>8s} {'p99':>6s} {'max':>7s}  [us]"
    )
    for t in scheduler.timing():
        print(
            f"{t.name:10s} {t.ticks:7d} {t.overruns:8d} {t.lateness_p50_us:9.1f} {t.lateness_p99_us:7.1f} "
            f"{t.lateness_max_us:8.1f}  {t.exec_p50_us:8.1f} {t.exec_p99_us:6.1f} {t.exec_max_us:7.1f}"
        )
    print(f"CPU: {cpu:.1f} % of one core")


if __name__ == "__main__":
    main()
