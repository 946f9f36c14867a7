"""``companion tune`` and ``companion campaign``: the command-line wiring.

    companion tune TARGET --trials N --space FILE [--conditions FILE] [--seeds 1-4]
                   [--storage URL] [--study NAME] [--jobs N] [--out DIR] [--sampler tpe|cmaes]
                   [--objectives a,b] [--aggregate worst|mean] [--profile FILE]
                   [--overlay FILE ...] [--set KEY=VALUE ...]
    companion campaign TARGET --conditions FILE [--seeds 1-64] [--scheduler ADDRESS]
                   [--workers N] [--out DIR] [--profile FILE] [--overlay FILE ...] [--set KEY=VALUE ...]

TARGET: ``scenario:NAME|FILE``, ``mission:NAME|FILE`` or a bare name of either. Bad input
(a target, space or conditions file the schema refuses, an unreachable storage or
scheduler) prints one line naming it and exits with status 2 before anything is written to
the study or the campaign folder. This module imports neither Optuna nor Dask until a
command runs, so ``companion`` works without the ``tune`` extra.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Any

EXIT_USAGE = 2


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("target", help="scenario:NAME|FILE, mission:NAME|FILE, or a scenario or mission name")
    p.add_argument("--conditions", type=Path, help="conditions file (seeds and dotted-key values)")
    p.add_argument("--seeds", help="seeds, e.g. 1-64 or 1,2,5-8 (replaces the conditions file's)")
    p.add_argument("--out", type=Path, help="output folder")
    p.add_argument(
        "--profile",
        type=Path,
        dest="tune_profile",
        help="app profile of a mission target (default config/app/sim.yaml)",
    )
    p.add_argument(
        "--overlay",
        action="append",
        default=[],
        type=Path,
        metavar="FILE",
        help="YAML tree merged on the profile (e.g. a tune's best.yaml); repeatable",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a profile field by its dotted path (every run)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def add_commands(subparsers: Any) -> None:
    """Add ``tune`` and ``campaign`` to the ``companion`` command's subparsers."""
    tune = subparsers.add_parser("tune", help="search gains over a set of conditions (Optuna)")
    _common(tune)
    tune.add_argument("--trials", type=int, required=True, help="finished trials the study should have")
    tune.add_argument("--space", type=Path, required=True, help="search space file (ranges over dotted keys)")
    tune.add_argument(
        "--storage",
        help="Optuna RDB URL (default: sqlite in the output folder), e.g. postgresql://user@host:5432/db",
    )
    tune.add_argument("--study", help="study name (default: the target's name)")
    tune.add_argument("--jobs", type=int, default=1, help="worker processes on this machine")
    tune.add_argument("--sampler", choices=("tpe", "cmaes"), default="tpe")
    tune.add_argument(
        "--objectives",
        help="comma-separated metrics (default: all the target has): "
        "force_error_n, torque_step_nm, position_error_m",
    )
    tune.add_argument(
        "--aggregate",
        choices=("worst", "mean"),
        default="worst",
        help="a trial's score per objective over its runs",
    )
    tune.add_argument("--seed", type=int, dest="sampler_seed", help="seed of the sampler")
    tune.add_argument(
        "--startup-trials", type=int, default=4, help="random trials before TPE/CMA-ES and pruning"
    )
    tune.add_argument(
        "--heartbeat",
        type=int,
        default=10,
        help="heartbeat of a running trial [s]; stale (worker dead) after 3x",
    )
    camp = subparsers.add_parser("campaign", help="Monte-Carlo evaluation over many conditions (Dask)")
    _common(camp)
    camp.add_argument("--scheduler", help="Dask scheduler address (default: a local cluster)")
    camp.add_argument("--workers", type=int, default=2, help="local cluster: worker processes")


def _fail(lines: list[str] | str) -> int:
    for line in [lines] if isinstance(lines, str) else lines:
        print(f"companion: error: {line}", file=sys.stderr)
    return EXIT_USAGE


def _study_name(target: Any) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", Path(target.name).stem)


def handle(args: argparse.Namespace, argv: list[str]) -> int:
    try:
        import distributed  # noqa: F401
        import optuna  # noqa: F401
    except ImportError as err:
        return _fail(f"{args.command} needs the tune extra ({err.name} is missing): pip install -e '.[tune]'")
    from companion.profiles.profile import ProfileError
    from companion.tuning.conditions import load_conditions
    from companion.tuning.targets import resolve_target

    try:
        target = resolve_target(
            args.target,
            None if args.tune_profile is None else str(args.tune_profile),
            list(args.overrides),
            [str(p) for p in args.overlay],
        )
        if args.command == "campaign" and args.conditions is None:
            raise ProfileError(["--conditions: required for a campaign"])
        conditions = load_conditions(args.conditions, target, args.seeds)
        if args.command == "tune":
            return _tune(args, argv, target, conditions)
        return _campaign(args, target, conditions)
    except ProfileError as err:
        return _fail(err.problems)


def _tune(args: argparse.Namespace, argv: list[str], target: Any, conditions: Any) -> int:
    from companion.profiles.profile import ProfileError
    from companion.tuning.conditions import check_disjoint
    from companion.tuning.space import load_space
    from companion.tuning.tune import StorageError, TuneSpec, check_storage, run_tune

    space = load_space(args.space, target)
    check_disjoint(conditions, space.keys)
    available = target.metric_names()
    objectives = (
        available if not args.objectives else [o.strip() for o in args.objectives.split(",") if o.strip()]
    )
    for o in objectives:
        if o not in available:
            raise ProfileError(
                [
                    f"--objectives: '{o}' is not a metric of {target.label} "
                    f"(choose from: {', '.join(available)})"
                ]
            )
    if not objectives or len(set(objectives)) != len(objectives):
        raise ProfileError(["--objectives: give each metric at most once, at least one"])
    if args.sampler == "cmaes" and len(objectives) > 1:
        raise ProfileError(
            [
                f"--sampler cmaes: one objective only (got {', '.join(objectives)}); "
                "use --objectives NAME or --sampler tpe"
            ]
        )
    if args.sampler == "cmaes" and any(p.kind == "categorical" for p in space.parameters):
        raise ProfileError(["--sampler cmaes: no choices parameters (CMA-ES samples numbers)"])
    for flag, value, low in (
        ("--trials", args.trials, 1),
        ("--jobs", args.jobs, 1),
        ("--heartbeat", args.heartbeat, 1),
        ("--startup-trials", args.startup_trials, 0),
    ):
        if value < low:
            raise ProfileError([f"{flag}: must be >= {low}, got {value}"])
    study = args.study or _study_name(target)
    out: Path = args.out or Path("runs") / "tune" / study
    if out.exists() and not out.is_dir():
        raise ProfileError([f"--out: '{out}' exists and is not a folder"])
    storage = args.storage
    try:
        if storage is None:
            out.mkdir(parents=True, exist_ok=True)
            storage = f"sqlite:///{out.resolve() / 'study.db'}"
        else:
            check_storage(storage)
    except StorageError as err:
        return _fail(str(err))
    attrs = {
        "target": target.label,
        "objectives": list(objectives),
        "aggregate": args.aggregate,
        "space": space.describe(),
        "conditions": conditions.describe(),
    }
    spec = TuneSpec(
        target,
        space,
        conditions,
        tuple(objectives),
        args.trials,
        storage,
        study,
        sampler=args.sampler,
        aggregate=args.aggregate,
        seed=args.sampler_seed,
        heartbeat_s=args.heartbeat,
        startup_trials=args.startup_trials,
        quiet=args.quiet,
        attrs=attrs,
    )
    try:
        summary = run_tune(spec, args.jobs, out, argv)
    except StorageError as err:
        return _fail(str(err))
    print(f"study {study}: {summary['trials']}")
    print(summary["table"])
    if summary["best_trial"] is not None:
        print(f"best: trial {summary['best_trial']} {summary['best_values']}")
        print(f"wrote {out / 'best.yaml'} (load with include:), report {out / 'report.md'}")
    print(f"study storage: {_safe_url(storage)}  (optuna-dashboard {_safe_url(storage)})")
    return 0


def _safe_url(url: str) -> str:
    from companion.tuning.tune import _safe

    return _safe(url)


def _campaign(args: argparse.Namespace, target: Any, conditions: Any) -> int:
    from companion.profiles.profile import ProfileError
    from companion.tuning.campaign import CampaignDirError, SchedulerError, run_campaign

    if args.workers < 1:
        raise ProfileError([f"--workers: must be >= 1, got {args.workers}"])
    out: Path = args.out or Path("runs") / "campaign" / _study_name(target)
    try:
        summary = run_campaign(target, conditions, out, args.scheduler, args.workers, quiet=args.quiet)
    except (SchedulerError, CampaignDirError) as err:
        return _fail(str(err))
    print(
        f"campaign {summary['target']}: {summary['runs']} runs, {summary['flown_now']} flown now "
        f"in {summary['wall_time_s']:.1f} s"
    )
    print(summary["table"])
    if summary["stats"]["errors"]:
        print(
            f"{len(summary['stats']['errors'])} runs raised (flown again on resume): "
            f"{summary['stats']['errors'][0]}"
        )
    print(f"wrote {', '.join(summary['files'])} to {out}/")
    return 0 if not summary["stats"]["errors"] else 1
