"""``companion campaign``: one profile flown over many conditions on Dask distributed.

Every run (a condition with a seed) is one Dask task: by default on a ``LocalCluster`` of
worker processes on this machine (``--workers``, one thread each: the simulation is pure
Python, threads would share one core), or on a running scheduler (``--scheduler
tcp://HOST:8786``) whose workers have this package installed. Each finished run is
appended to ``OUT/results.jsonl`` at once (one JSON line, flushed and fsynced), so a
campaign that is interrupted (Ctrl-C, a killed process, a lost scheduler) resumes where
it stopped: the runs already in the file are not flown again. ``OUT/campaign.json`` holds
what the campaign is (target, overlays, conditions); another campaign into the same folder
is refused. A worker that dies mid-run is Dask's to handle: the task goes to another
worker.

At the end: the table (mean, p95 and worst of each metric, per condition and over all
runs) to stdout and ``OUT/campaign.md``, the numbers in ``OUT/summary.json`` and the
figures ``conditions.png`` and ``distribution.png``.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from companion.tuning.conditions import Conditions, Run
from companion.tuning.targets import Target

RESULTS = "results.jsonl"


class SchedulerError(Exception):
    """The Dask scheduler cannot be reached (one line, exit status 2)."""


class CampaignDirError(Exception):
    """The output folder holds another campaign (one line, exit status 2)."""


def fly(target: Target, run: Run) -> dict[str, Any]:
    """One campaign run (executed on a Dask worker)."""
    record: dict[str, Any] = {"run": run.run_id, "condition": run.condition.name, "seed": run.seed}
    try:
        record.update(target.run(run.values))
    except Exception as err:  # recorded, and flown again when the campaign resumes
        record["error"] = f"{type(err).__name__}: {err}"
    record["worker_pid"] = os.getpid()
    return record


def identity(target: Target, conditions: Conditions) -> dict[str, Any]:
    tree = target.base_tree()
    digest = hashlib.sha256(json.dumps(tree, sort_keys=True, default=str).encode()).hexdigest()[:16]
    return {
        "target": target.label,
        "profile_digest": digest,
        "overrides": list(target.overrides),
        "conditions": conditions.fingerprint(),
    }


def read_results(path: Path) -> list[dict[str, Any]]:
    """The records of a results file; a line cut short by a killed process is skipped."""
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if isinstance(rec, dict) and "run" in rec:
            out.append(rec)
    return out


def prepare_out(out: Path, ident: dict[str, Any], write: bool = True) -> None:
    if out.exists() and not out.is_dir():
        raise CampaignDirError(f"--out: '{out}' exists and is not a folder")
    meta = out / "campaign.json"
    if meta.exists():
        try:
            old = json.loads(meta.read_text())
        except ValueError:
            old = None
        if old != ident:
            raise CampaignDirError(
                f"--out: '{out}' holds another campaign (target, profile or conditions "
                "differ); choose another --out"
            )
    if write:
        out.mkdir(parents=True, exist_ok=True)
        meta.write_text(json.dumps(ident, indent=2) + "\n")


def connect(scheduler: str | None, workers: int) -> tuple[Any, Any]:
    """A Dask client: on ``scheduler``, or on a new LocalCluster of ``workers`` processes."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            return Client(scheduler, timeout="5s"), None
        except (OSError, TimeoutError, ValueError) as err:
            raise SchedulerError(f"--scheduler: cannot reach '{scheduler}': {err}") from err
    cluster = LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
        scheduler_port=0,
        silence_logs=40,
    )
    return Client(cluster), cluster


def run_campaign(
    target: Target,
    conditions: Conditions,
    out: Path,
    scheduler: str | None = None,
    workers: int = 2,
    quiet: bool = False,
) -> dict[str, Any]:
    """Fly every run not yet in ``out/results.jsonl``; the statistics of all of them."""
    from distributed import as_completed

    ident = identity(target, conditions)
    prepare_out(out, ident, write=False)
    results_path = out / RESULTS
    wanted = {r.run_id: r for r in conditions.runs}
    done = {r["run"] for r in read_results(results_path) if "error" not in r}
    pending = [r for rid, r in wanted.items() if rid not in done]
    started = time.monotonic()
    flown = 0
    if pending:
        client, cluster = connect(scheduler, workers)
        try:
            prepare_out(out, ident)  # only once the scheduler answered
            n_workers = len(client.scheduler_info().get("workers", {}))
            if not quiet:
                print(
                    f"campaign {target.label}: {len(pending)} runs to fly "
                    f"({len(done & wanted.keys())} done), "
                    f"{n_workers} Dask workers",
                    file=sys.stderr,
                    flush=True,
                )
            futures = [
                client.submit(fly, target, run, pure=False, key=f"fly-{i}-{run.run_id}")
                for i, run in enumerate(pending)
            ]
            fd = os.open(results_path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o644)
            try:
                size = os.fstat(fd).st_size
                if size and os.pread(fd, 1, size - 1) != b"\n":  # a line cut short by a kill
                    os.write(fd, b"\n")
                for future in as_completed(futures):
                    rec = future.result()
                    os.write(fd, (json.dumps(rec) + "\n").encode())
                    os.fsync(fd)
                    flown += 1
                    if not quiet:
                        state = rec.get("error") or rec.get("failed") or "ok"
                        print(f"[{flown}/{len(pending)}] {rec['run']}: {state}", file=sys.stderr, flush=True)
            finally:
                os.close(fd)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    prepare_out(out, ident)
    wall_s = time.monotonic() - started
    latest: dict[str, dict[str, Any]] = {}
    for rec in read_results(results_path):  # a success wins over an earlier error of the same run
        if rec["run"] in wanted and ("error" not in rec or "error" in latest.get(rec["run"], rec)):
            latest[rec["run"]] = rec
    return summarise(target, conditions, list(latest.values()), out, flown, wall_s)


def summarise(
    target: Target,
    conditions: Conditions,
    records: Sequence[dict[str, Any]],
    out: Path,
    flown: int,
    wall_s: float,
) -> dict[str, Any]:
    from companion.tuning.report import (
        campaign_figures,
        campaign_stats,
        campaign_table,
        markdown_table,
        text_table,
    )

    metrics = target.metric_names()
    stats = campaign_stats(records, metrics)
    header, rows = campaign_table(stats, metrics)
    files = campaign_figures(records, metrics, out)
    run_cost = [float(r["wall_time_s"]) for r in records if "wall_time_s" in r]
    summary = {
        "target": target.label,
        "runs": len(conditions.runs),
        "flown_now": flown,
        "wall_time_s": wall_s,
        "runs_per_s": flown / wall_s if flown and wall_s > 0 else None,
        "mean_run_s": sum(run_cost) / len(run_cost) if run_cost else None,
        "stats": stats,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    md = [
        f"# companion campaign: {target.label}",
        "",
        f"{len(conditions.conditions)} conditions x {len(conditions.seeds)} seeds; "
        f"{len(stats['errors'])} runs raised.",
        "",
        markdown_table(header, rows),
        "",
        *[f"![{f}]({f})" for f in files],
    ]
    (out / "campaign.md").write_text("\n".join(md) + "\n")
    summary["table"] = text_table(header, rows)
    summary["files"] = [RESULTS, "summary.json", "campaign.md", *files]
    return summary
