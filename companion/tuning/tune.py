"""``companion tune``: an Optuna study of a target's gains over a set of conditions.

Each trial samples the search space, flies every run of the conditions (each condition
with each seed) and is scored per objective by the worst run (``--aggregate worst``, the
default: gains that hold everywhere) or the mean. Objectives are metrics of
:mod:`.targets`: one (TPE or CMA-ES) or several (TPE, multi-objective: the Pareto front).

Pruning, after each run:

* one objective: the running score is reported as the trial's intermediate value at that
  step and Optuna's median pruner stops a trial worse than the median of the trials before
  it at the same step;
* several objectives (Optuna's pruners take one value): with ``--aggregate worst`` the
  running worst can only grow, so a trial whose running worst is already dominated by a
  completed trial's final scores can never reach the Pareto front: it is pruned. The
  scores so far are kept per trial in the user attribute ``runs``.

The study lives in an Optuna RDB storage: by default SQLite in the run folder, or any
SQLAlchemy URL (``postgresql://user@host:port/db``), which lets many ``companion tune``
processes on many machines work on one study: each runs trials until the study has
``--trials`` finished (complete or pruned) ones. Every worker beats a heartbeat into the
storage; a trial whose worker died (kill -9, a lost machine) goes stale after the grace
period, is marked FAIL by the next worker that starts a trial, and its parameters are
queued once more (Optuna's ``RetryHeartbeatStaleTrialCallback``), so the study stays
consistent and no sampled point is lost. The storage is what ``optuna-dashboard URL``
opens.
"""

from __future__ import annotations

import json
import logging
import math
import multiprocessing
import os
import socket
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from companion.profiles.profile import ProfileError
from companion.tuning.conditions import Conditions
from companion.tuning.space import SearchSpace
from companion.tuning.targets import Target, set_value

log = logging.getLogger(__name__)


class StorageError(Exception):
    """The storage cannot be reached or used (one line, exit status 2)."""


@dataclass(frozen=True)
class TuneSpec:
    """Everything a tuning worker needs (picklable: it is handed to worker processes)."""

    target: Target
    space: SearchSpace
    conditions: Conditions
    objectives: tuple[str, ...]
    trials: int
    storage: str
    study: str
    sampler: str = "tpe"
    aggregate: str = "worst"
    seed: int | None = None
    heartbeat_s: int = 10
    startup_trials: int = 4
    quiet: bool = False
    attrs: dict[str, Any] = field(default_factory=dict)

    @property
    def multi(self) -> bool:
        return len(self.objectives) > 1


def aggregate(runs: Sequence[dict[str, Any]], objectives: Sequence[str], how: str) -> list[float]:
    if how == "worst":
        return [max(float(r[o]) for r in runs) for o in objectives]
    return [sum(float(r[o]) for r in runs) / len(runs) for o in objectives]


def _dominated(partial: Sequence[float], finals: Sequence[Sequence[float]]) -> bool:
    """Some final vector is no worse in every objective and better in one."""
    return any(
        all(f <= p for f, p in zip(fv, partial, strict=True))
        and any(f < p for f, p in zip(fv, partial, strict=True))
        for fv in finals
    )


def _quiet_optuna() -> None:
    import warnings

    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    # the heartbeat and its retry callback are marked experimental; they are what makes a
    # dead worker's trial fail instead of staying RUNNING forever
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    warnings.filterwarnings("ignore", message="PedAnovaImportanceEvaluator computes")


def _storage(spec: TuneSpec) -> Any:
    import optuna
    import sqlalchemy.exc

    _quiet_optuna()
    for attempt in range(3):
        try:
            return optuna.storages.RDBStorage(
                spec.storage,
                engine_kwargs=_engine_kwargs(spec.storage),
                heartbeat_interval=spec.heartbeat_s,
                grace_period=3 * spec.heartbeat_s,
                heartbeat_stale_trial_callback=optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=1),
            )
        except sqlalchemy.exc.SQLAlchemyError as err:
            # two workers starting at once on an empty database both create the tables:
            # the loser's CREATE fails, and the tables are there when it tries again
            if attempt == 2:
                url = _safe(spec.storage)
                raise StorageError(f"--storage: cannot use '{url}': {_first_line(err)}") from err
            time.sleep(1.0 + attempt)
    raise AssertionError("unreachable")


def _engine_kwargs(url: str) -> dict[str, Any]:
    if url.startswith("sqlite"):
        # several local worker processes share the file: wait for the lock instead of failing
        return {"connect_args": {"timeout": 60}}
    if url.startswith("postgresql"):
        return {"connect_args": {"connect_timeout": 5}, "pool_pre_ping": True}
    return {}


def check_storage(url: str) -> None:
    """Connect once (nothing is written): raise StorageError with one line if that fails."""
    import sqlalchemy

    try:
        engine = sqlalchemy.create_engine(url, **_engine_kwargs(url))
    except Exception as err:  # a bad URL or a missing driver
        raise StorageError(f"--storage: cannot use '{_safe(url)}': {_first_line(err)}") from err
    try:
        with engine.connect() as conn:
            conn.execute(sqlalchemy.text("SELECT 1"))
    except Exception as err:
        raise StorageError(f"--storage: cannot reach '{_safe(url)}': {_first_line(err)}") from err
    finally:
        engine.dispose()


def _safe(url: str) -> str:
    """The URL without a password."""
    try:
        import sqlalchemy

        return sqlalchemy.engine.make_url(url).render_as_string(hide_password=True)
    except Exception:
        return url.split("@")[-1]


def _first_line(err: BaseException) -> str:
    text = str(getattr(err, "orig", None) or err).strip().splitlines()
    return text[0] if text else type(err).__name__


def _sampler(spec: TuneSpec) -> Any:
    import optuna

    if spec.sampler == "cmaes":
        return optuna.samplers.CmaEsSampler(
            seed=spec.seed, n_startup_trials=spec.startup_trials, warn_independent_sampling=False
        )
    return optuna.samplers.TPESampler(
        seed=spec.seed, n_startup_trials=spec.startup_trials, multivariate=True, constant_liar=True
    )


def open_study(spec: TuneSpec, create: bool) -> Any:
    """Create (or load) the study; the study's attributes must match this spec."""
    import optuna

    storage = _storage(spec)
    directions: list[Any] = ["minimize"] * len(spec.objectives)
    pruner = optuna.pruners.MedianPruner(n_startup_trials=spec.startup_trials, n_warmup_steps=0)
    if create:
        try:
            study = optuna.create_study(
                study_name=spec.study,
                storage=storage,
                directions=directions,
                sampler=_sampler(spec),
                pruner=pruner,
                load_if_exists=True,
            )
        except ValueError as err:
            raise StorageError(f"--study {spec.study}: {err}") from err
    else:
        study = optuna.load_study(
            study_name=spec.study, storage=storage, sampler=_sampler(spec), pruner=pruner
        )
    if len(study.directions) != len(directions):
        raise StorageError(
            f"--study {spec.study}: it has {len(study.directions)} objectives, "
            f"this search {len(directions)} ({', '.join(spec.objectives)})"
        )
    attrs = study.user_attrs
    if not attrs:
        for key, value in spec.attrs.items():
            study.set_user_attr(key, value)
    else:
        for key in ("target", "objectives", "aggregate", "space", "conditions"):
            if key in attrs and attrs[key] != spec.attrs.get(key):
                raise StorageError(
                    f"--study {spec.study}: the study was made with another {key} "
                    f"({json.dumps(attrs[key])[:120]}); use another --study"
                )
    return study


def make_objective(spec: TuneSpec) -> Any:
    import optuna
    from optuna.trial import TrialState

    runs = spec.conditions.runs

    def objective(trial: optuna.Trial) -> Any:
        trial.set_user_attr("worker", f"{socket.gethostname()}:{os.getpid()}")
        params = spec.space.suggest(trial)
        done: list[dict[str, Any]] = []
        for step, run in enumerate(runs):
            try:
                metrics = spec.target.run({**params, **run.values})
            except ProfileError as err:  # a combination the schema refuses (a cross-field rule)
                trial.set_user_attr("error", err.problems[0])
                raise
            done.append(
                {
                    "run": run.run_id,
                    **{k: metrics[k] for k in spec.objectives},
                    "failed": metrics["failed"],
                    "wall_time_s": round(metrics["wall_time_s"], 3),
                }
            )
            trial.set_user_attr("runs", done)
            partial = aggregate(done, spec.objectives, spec.aggregate)
            if not spec.multi:
                trial.report(partial[0], step)
                if step < len(runs) - 1 and trial.should_prune():
                    raise optuna.TrialPruned(f"run {step}: {partial[0]:.4g}")
            elif spec.aggregate == "worst" and step < len(runs) - 1:
                finals = [
                    t.values for t in trial.study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
                ]
                if _dominated(partial, finals):
                    raise optuna.TrialPruned(f"run {step}: dominated")
        values = aggregate(done, spec.objectives, spec.aggregate)
        return values[0] if not spec.multi else tuple(values)

    return objective


def _finished(study: Any) -> int:
    from optuna.trial import TrialState

    return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED)))


def run_worker(spec: TuneSpec, create: bool = True) -> int:
    """Run trials until the study has ``spec.trials`` finished ones; the trials this worker
    ran. Also the entry of ``--jobs`` worker processes."""
    from optuna.study import MaxTrialsCallback
    from optuna.trial import TrialState

    study = open_study(spec, create)
    ran = 0

    def progress(study: Any, trial: Any) -> None:
        nonlocal ran
        ran += 1
        if not spec.quiet:
            vals = "" if trial.values is None else " ".join(f"{v:.4g}" for v in trial.values)
            print(
                f"trial {trial.number:4d} {trial.state.name.lower():8s} {vals}", file=sys.stderr, flush=True
            )

    if _finished(study) < spec.trials:
        study.optimize(
            make_objective(spec),
            n_trials=2 * spec.trials + 10,  # a bound if every trial fails
            callbacks=[
                MaxTrialsCallback(spec.trials, states=(TrialState.COMPLETE, TrialState.PRUNED)),
                progress,
            ],
            catch=(ProfileError,),
            gc_after_trial=False,
        )
    return ran


def _worker_process(spec: TuneSpec) -> None:
    run_worker(spec, create=False)


def run_tune(spec: TuneSpec, jobs: int, out: Path, argv: Sequence[str]) -> dict[str, Any]:
    """Run the search (``jobs`` worker processes, this one included), then write the
    overlay, the report and the figures into ``out``; returns the report's figures."""
    import optuna

    started = time.monotonic()
    open_study(spec, create=True)  # created once, before the workers load it
    ctx = multiprocessing.get_context("spawn")
    workers = [ctx.Process(target=_worker_process, args=(spec,), daemon=False) for _ in range(jobs - 1)]
    for w in workers:
        w.start()
    try:
        run_worker(spec, create=False)
    finally:
        for w in workers:
            w.join()
    study = optuna.load_study(study_name=spec.study, storage=_storage(spec))
    from companion.tuning.report import write_tune_report

    return write_tune_report(study, spec, out, argv, time.monotonic() - started)


def pick_best(study: Any, objectives: Sequence[str]) -> Any | None:
    """The trial of the overlay: the best (one objective), else the Pareto trial with the
    smallest sum of its scores divided by the front's best score per objective."""
    from optuna.trial import TrialState

    if not study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        return None
    if len(objectives) == 1:
        return study.best_trial
    front = study.best_trials
    best = [min(t.values[i] for t in front) for i in range(len(objectives))]
    return min(
        front,
        key=lambda t: sum(
            v / b if b > 0 else (0.0 if v == b else math.inf) for v, b in zip(t.values, best, strict=True)
        ),
    )


def overlay_tree(params: dict[str, Any]) -> dict[str, Any]:
    tree: dict[str, Any] = {}
    for key, value in params.items():
        set_value(tree, key, value)
    return tree


def overlay_text(study: Any, trial: Any, spec: TuneSpec, argv: Sequence[str]) -> str:
    values = ", ".join(f"{o} {v:.5g}" for o, v in zip(spec.objectives, trial.values, strict=True))
    head = [
        f"# companion tune: study '{study.study_name}', trial {trial.number} ({spec.aggregate} over "
        f"{len(spec.conditions.runs)} runs: {values})",
        f"# target {spec.target.label}; made by: companion {' '.join(argv)}",
        "# load it with `include:` after the profile it tunes, e.g. include: [sim.yaml, best.yaml]",
    ]
    return "\n".join(head) + "\n" + yaml.safe_dump(overlay_tree(dict(trial.params)), sort_keys=True)
