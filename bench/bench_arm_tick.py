"""Cost of one arm tick of the app (the whole tick: read, estimate, safety, contact, law, write, record).

Flies a mission in-process as fast as possible (``companion --sim --speed inf``) and reads
the arm loop's execution time per tick from ``summary.json`` (median and p99 over the
flight's ~47,000 ticks), and the flight's whole CPU time (user + system, which a busy
machine's waiting does not inflate as it does the wall-clock tick times). Given several
``--companion`` executables (e.g. two checkouts' venvs), the runs are interleaved so a
change of the machine's load hits all of them alike, and the medians are printed with
their ratio to the first.

    python bench/bench_arm_tick.py --runs 3
    python bench/bench_arm_tick.py --companion ../old/.venv/bin/companion --companion .venv/bin/companion

Report the figures with the machine they ran on (a Raspberry Pi 4 is about four times
slower than a desktop x86 core for this code).
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def one_run(companion: str, mission: str, extra: list[str]) -> tuple[float, float, int, float]:
    """Arm tick execution time p50, p99 [us], the tick count and the CPU time [s] of one flight."""
    with tempfile.TemporaryDirectory() as out:
        cmd = [companion, "--sim", "--speed", "inf", "--quiet", "--mission", mission, "--out", out, *extra]
        cpu0 = _children_cpu_s()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        cpu = _children_cpu_s() - cpu0
        arm = json.loads((Path(out) / "summary.json").read_text())["loops"]["arm"]
        return float(arm["exec_p50_us"]), float(arm["exec_p99_us"]), int(arm["ticks"]), cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--companion", action="append", help="a companion executable (repeatable)")
    parser.add_argument("--runs", type=int, default=3, help="flights per executable")
    parser.add_argument("--mission", default="paper")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    exes = args.companion or [shutil.which("companion") or str(Path(sys.executable).with_name("companion"))]
    extra = [x for kv in args.set for x in ("--set", kv)]
    results: dict[str, list[tuple[float, float, int, float]]] = {exe: [] for exe in exes}
    for run in range(args.runs):
        for exe in exes:
            results[exe].append(one_run(exe, args.mission, extra))
            p50, p99, ticks, cpu = results[exe][-1]
            print(f"run {run + 1}: {exe}: arm tick p50 {p50:.1f} us, p99 {p99:.1f} us ({ticks} ticks), "
                  f"flight CPU {cpu:.1f} s")
    first = statistics.median(r[0] for r in results[exes[0]])
    first_cpu = statistics.median(r[3] for r in results[exes[0]])
    print(f"\nmedian over {args.runs} flights ({args.mission} mission):")
    for exe in exes:
        p50 = statistics.median(r[0] for r in results[exe])
        p99 = statistics.median(r[1] for r in results[exe])
        cpu = statistics.median(r[3] for r in results[exe])
        print(f"  {exe}: arm tick p50 {p50:.1f} us, p99 {p99:.1f} us, flight CPU {cpu:.1f} s; "
              f"ratios to the first: p50 {p50 / first:.3f}, CPU {cpu / first_cpu:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
