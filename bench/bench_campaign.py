"""Campaign throughput: the same runs on a local Dask cluster of 1 and of 2 worker processes.

    python bench/bench_campaign.py [--runs 8] [--scenario paper-arm] [--set KEY=VALUE ...]

Prints, per cluster size, the wall time of the campaign (cluster start excluded), runs per
second and the mean cost of one run as the worker measured it, the 2-vs-1 ratio, and the
projection for 10,000 runs on N machines (each with the measured 2-worker throughput of
this machine). Figures depend on what else the machine runs: say so with them.
"""

from __future__ import annotations

import argparse
import os
import time

from distributed import Client, LocalCluster, wait

from companion.tuning.campaign import fly
from companion.tuning.conditions import load_conditions
from companion.tuning.targets import resolve_target


def measure(target, runs, workers: int) -> tuple[float, float]:
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, silence_logs=40) as cluster, Client(cluster) as client:
        client.submit(fly, target, runs[0], pure=False).result()  # warm the workers' imports
        started = time.perf_counter()
        futures = [client.submit(fly, target, r, pure=False) for r in runs]
        wait(futures)
        wall = time.perf_counter() - started
        cost = [f.result()["wall_time_s"] for f in futures]
    return wall, sum(cost) / len(cost)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--scenario", default="paper-arm")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    args = ap.parse_args()
    target = resolve_target(args.scenario, overrides=args.overrides)
    runs = load_conditions(None, target, f"1-{args.runs}").runs
    print(f"{target.label}, {len(runs)} runs (seeds 1-{args.runs}), os.cpu_count() {os.cpu_count()}, "
          f"load average {os.getloadavg()[0]:.1f}")
    rates = {}
    for workers in (1, 2):
        wall, cost = measure(target, runs, workers)
        rates[workers] = len(runs) / wall
        print(f"{workers} worker(s): {wall:7.1f} s, {rates[workers]:.3f} runs/s, "
              f"one run {cost:.2f} s (worker clock)")
    print(f"2 vs 1 workers: {rates[2] / rates[1]:.2f}x")
    for machines in (1, 4, 16, 64):
        hours = 10_000 / (rates[2] * machines) / 3600
        print(f"10,000 runs on {machines:3d} such machine(s): {hours:7.2f} h")


if __name__ == "__main__":
    main()
