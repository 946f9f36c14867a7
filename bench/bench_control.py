"""Benchmark: microseconds per controller step, and the simulator's real-time factor.

Plain script, not a test:  python bench/bench_control.py [--repeat N]

Targets on the 2-core development machine: platform step <= 25 us, arm step <= 50 us
(a Raspberry Pi 4 is about 4x slower and must fit the 1 kHz arm loop), `paper-arm` >= 20x
real time. Prints the machine it ran on, and each target's worst case against it.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from collections.abc import Callable

from companion.control.arm_controller import ArmMeasurement, ArmReference, ArmSpace
from companion.control.platform_controller import OutputMode, PlatformReference, PlatformState
from companion.control.variants import ControllerVariant
from companion.profiles.profile import load_study_profile
from companion.study import builders
from companion.study.runner import run_study


def _per_call_us(fn: Callable[[], object], calls: int, repeat: int) -> tuple[float, float]:
    """Median and best of ``repeat`` timings of ``calls`` calls, in microseconds per call."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - t0) / calls * 1e6)
    return statistics.median(times), min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--calls", type=int, default=5000)
    args = parser.parse_args()
    print(f"machine: {platform.machine()} {platform.processor() or ''} python {platform.python_version()}")
    profile = load_study_profile("coupled")
    dt_p = 1.0 / profile.platform.rate_hz
    dt_a = 1.0 / profile.arm.rate_hz
    state = PlatformState((1.0, 0.0, 2.0), (0.01, 0.0, -0.01), (0.01, 0.2, 0.0), (0.0, 0.01, 0.0))
    ref = PlatformReference((1.0, 0.0, 2.0), contact_force_n=5.0)
    print(f"{'controller step':44s} {'median us':>10s} {'best us':>9s}")
    platform_us: dict[str, float] = {}
    arm_us: dict[str, float] = {}
    for mode in OutputMode:
        for variant in ControllerVariant:
            ctl = builders.build_platform_controller(profile, variant, mode)
            med, best = _per_call_us(lambda c=ctl: c.step(dt_p, ref, state), args.calls, args.repeat)
            name = f"platform {mode.value} {variant.value}"
            platform_us[name] = med
            print(f"{name:44s} {med:10.1f} {best:9.1f}")
    q, qd = (0.4584, 0.7922, 0.3094), (0.001, -0.002, 0.001)
    meas = ArmMeasurement(q, qd, 5.0)  # pressing: the rbfnn residual network holds its weights
    free = ArmMeasurement(q, qd, 0.0)  # free space: it learns every step
    task = ArmReference(ArmSpace.TASK, (0.7485, -0.3072, 1.56), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    joint = ArmReference(ArmSpace.JOINT, (0.46, 0.79, 0.31), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    impedance = builders.build_impedance(profile)
    cases = (("task", task, meas), ("joint", joint, meas), ("joint free space", joint, free))
    for variant in ControllerVariant:
        for label, r, m in cases:
            if label == "joint free space" and variant is not ControllerVariant.RBFNN:
                continue  # only the rbfnn network freezes in contact
            ctl = builders.build_arm_controller(profile, variant)
            med, best = _per_call_us(lambda c=ctl, r=r, m=m: c.step(dt_a, r, m), args.calls, args.repeat)
            name = f"arm {label} {variant.value}"
            arm_us[name] = med
            print(f"{name:44s} {med:10.1f} {best:9.1f}")
    med, best = _per_call_us(lambda: impedance.step(0.7479, 5.0, 0.0, 4.99), args.calls, args.repeat)
    print(f"{'impedance outer loop':44s} {med:10.1f} {best:9.1f}")
    print()
    print(f"{'simulation (whole scenario, incl. recording)':44s} {'real-time factor':>16s}")
    paper_arm: dict[str, float] = {}
    for scenario in ("paper-arm", "paper-platform", "coupled"):
        for controller in ("ngftsmc", "rbfnn"):
            rtf = run_study(load_study_profile(scenario), controller).metrics["realtime_factor"]
            if scenario == "paper-arm":
                paper_arm[f"paper-arm {controller}"] = rtf
            print(f"{scenario + ' ' + controller:44s} {rtf:15.1f}x")
    print()
    worst_platform = max(platform_us, key=platform_us.__getitem__)
    worst_arm = max(arm_us, key=arm_us.__getitem__)
    slowest_sim = min(paper_arm, key=paper_arm.__getitem__)
    for what, target, value, unit, met in (
        (f"platform step <= 25 us (worst: {worst_platform})", 25.0, platform_us[worst_platform], "us",
         platform_us[worst_platform] <= 25.0),
        (f"arm step <= 50 us (worst: {worst_arm})", 50.0, arm_us[worst_arm], "us", arm_us[worst_arm] <= 50.0),
        (f"paper-arm >= 20x real time (slowest: {slowest_sim})", 20.0, paper_arm[slowest_sim], "x",
         paper_arm[slowest_sim] >= 20.0),
    ):
        print(f"target {what}: {value:.1f} {unit} {'met' if met else 'NOT MET'} (target {target:g})")


if __name__ == "__main__":
    main()
