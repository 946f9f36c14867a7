"""Simulator speed: the coupled study scenario and the app's in-process flight, in x real time.

Runs ``companion scenario coupled --no-plots`` and ``companion --sim --speed inf`` (the
paper mission) as subprocesses and prints, per run, the simulated seconds per wall-clock
second and per CPU second (user + system of the process; a loaded machine stretches the
wall clock but hardly the CPU time), with the machine and its load average. Given several
``--companion`` executables (e.g. two checkouts' venvs), the runs are interleaved so a
change of the machine's load hits all of them alike, and the medians are printed with
their ratio to the first.

    python bench/bench_sim_speed.py --runs 3
    python bench/bench_sim_speed.py --companion ../old/.venv/bin/companion --companion .venv/bin/companion
    python bench/bench_sim_speed.py --only coupled

Issue 15's target: both at >= 10x real time on one core.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

WORKLOADS = ("coupled", "app")


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("model name", "Model")):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def one_run(companion: str, workload: str) -> tuple[float, float, float]:
    """(simulated s, wall s, CPU s) of one run of ``workload``."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        if workload == "coupled":
            cmd = [companion, "scenario", "coupled", "--no-plots", "--quiet", "--out", str(out)]
        else:
            cmd = [companion, "--sim", "--speed", "inf", "--quiet", "--out", str(out)]
        cpu0 = _children_cpu_s()
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        cpu = _children_cpu_s() - cpu0
        if workload == "coupled":
            metrics = json.loads((out / "metrics.json").read_text())
            sim_s = float(metrics["realtime_factor"]) * float(metrics["wall_time_s"])
        else:
            sim_s = float(json.loads((out / "summary.json").read_text())["duration_s"])
    return sim_s, wall, cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--companion", action="append", help="a companion executable (repeatable)")
    parser.add_argument("--runs", type=int, default=3, help="runs per executable and workload")
    parser.add_argument("--only", choices=WORKLOADS, action="append", help="one workload (repeatable)")
    args = parser.parse_args()
    exes = args.companion or [shutil.which("companion") or str(Path(sys.executable).with_name("companion"))]
    workloads = args.only or list(WORKLOADS)
    print(f"machine: {_cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    results: dict[tuple[str, str], list[tuple[float, float, float]]] = {
        (w, e): [] for w in workloads for e in exes
    }
    for run in range(args.runs):
        for workload in workloads:
            for exe in exes:
                load = os.getloadavg()[0]
                sim_s, wall, cpu = one_run(exe, workload)
                results[(workload, exe)].append((sim_s, wall, cpu))
                print(f"run {run + 1} {workload:7s} {exe}: {sim_s:.1f} s simulated, wall {wall:.1f} s "
                      f"({sim_s / wall:.2f}x real time), CPU {cpu:.1f} s ({sim_s / cpu:.2f}x per CPU s), "
                      f"load {load:.1f}", flush=True)
    print("medians (x real time per wall s / per CPU s; ratio to the first executable):")
    for workload in workloads:
        base = None
        for exe in exes:
            rows = results[(workload, exe)]
            per_wall = statistics.median(s / w for s, w, _ in rows)
            per_cpu = statistics.median(s / c for s, _, c in rows)
            base = base or (per_wall, per_cpu)
            print(f"  {workload:7s} {exe}: {per_wall:.2f}x / {per_cpu:.2f}x "
                  f"(ratio {per_wall / base[0]:.2f} / {per_cpu / base[1]:.2f})")
    print(f"load average at the end: {' '.join(f'{v:.1f}' for v in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
