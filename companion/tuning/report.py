"""Tables and figures of ``companion tune`` and ``companion campaign`` (matplotlib, Agg)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from companion.tuning.targets import METRICS


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    lines += ["| " + " | ".join(_fmt(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def text_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    cells = [list(header)] + [[_fmt(c) for c in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in cells)


# ---------------------------------------------------------------------------- tune
def write_tune_report(study: Any, spec: Any, out: Path, argv: Sequence[str], wall_s: float) -> dict[str, Any]:
    from optuna.trial import TrialState

    from companion.tuning.tune import overlay_text, pick_best

    out.mkdir(parents=True, exist_ok=True)
    trials = study.get_trials(deepcopy=False)
    complete = [t for t in trials if t.state is TrialState.COMPLETE]
    counts = {s.name.lower(): sum(1 for t in trials if t.state is s) for s in TrialState}
    best = pick_best(study, spec.objectives)
    files: list[str] = []
    if best is not None:
        (out / "best.yaml").write_text(overlay_text(study, best, spec, argv))
        files.append("best.yaml")
    front = ({t.number for t in study.best_trials} if spec.multi else {best.number}) if best else set()
    ranked = sorted(complete, key=lambda t: (t.number not in front, t.values[0]))[:15]
    header = ["trial", "front", *spec.objectives, *spec.space.keys]
    rows = [
        [t.number, "*" if t.number in front else "", *t.values, *(t.params.get(k) for k in spec.space.keys)]
        for t in ranked
    ]
    table = markdown_table(header, rows)
    files += _tune_figures(study, spec, complete, front, out)
    importance = _importances(study, spec)
    summary = {
        "study": study.study_name,
        "target": spec.target.label,
        "objectives": list(spec.objectives),
        "aggregate": spec.aggregate,
        "runs_per_trial": len(spec.conditions.runs),
        "trials": counts,
        "best_trial": None if best is None else best.number,
        "best_values": None if best is None else dict(zip(spec.objectives, best.values, strict=True)),
        "best_params": None if best is None else dict(best.params),
        "pareto_trials": sorted(front),
        "importance": importance,
        "wall_time_s": wall_s,
        "workers": sorted({str(t.user_attrs.get("worker", "")) for t in trials} - {""}),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    md = [
        f"# companion tune: {study.study_name}",
        "",
        f"Target `{spec.target.label}`, {len(spec.conditions.runs)} runs per trial "
        f"({len(spec.conditions.conditions)} conditions x {len(spec.conditions.seeds)} seeds), "
        f"score = {spec.aggregate} over the runs, objectives {', '.join(spec.objectives)} (lower is better).",
        f"Trials: {', '.join(f'{k} {v}' for k, v in counts.items() if v)}; "
        f"this command's wall time {wall_s:.1f} s.",
        "",
        "Command: `companion " + " ".join(argv) + "`",
        "",
        table,
        "",
        "Parameter importance (PED-ANOVA, first objective): "
        + (", ".join(f"{k} {v:.2f}" for k, v in importance.items()) if importance else "not enough trials"),
        "",
        *[f"![{f}]({f})" for f in files if f.endswith(".png")],
    ]
    (out / "report.md").write_text("\n".join(md) + "\n")
    files += ["summary.json", "report.md"]
    summary["table"] = text_table(header, rows)
    summary["files"] = files
    return summary


def _importances(study: Any, spec: Any) -> dict[str, float]:
    import optuna

    if len(spec.space.keys) < 2:
        return {}
    try:
        return dict(
            optuna.importance.get_param_importances(
                study, evaluator=optuna.importance.PedAnovaImportanceEvaluator(), target=lambda t: t.values[0]
            )
        )
    except (ValueError, RuntimeError, ZeroDivisionError):  # too few complete trials
        return {}


def _tune_figures(study: Any, spec: Any, complete: list[Any], front: set[int], out: Path) -> list[str]:
    plt = _plt()
    files = []
    # history: each objective per trial, the best so far
    fig, axes = plt.subplots(len(spec.objectives), 1, figsize=(7, 2.6 * len(spec.objectives)), squeeze=False)
    for i, name in enumerate(spec.objectives):
        ax = axes[i][0]
        xs = [t.number for t in complete]
        ys = [t.values[i] for t in complete]
        ax.plot(xs, ys, "o", ms=4, label="complete")
        if ys:
            ax.plot(xs, np.minimum.accumulate(ys), "-", drawstyle="steps-post", label="best so far")
        pruned = [t for t in study.get_trials(deepcopy=False) if t.state.name == "PRUNED"]
        for t in pruned:
            runs = t.user_attrs.get("runs") or []
            if runs:
                ax.plot([t.number], [max(r[name] for r in runs)], "x", color="grey", ms=4)
        ax.set_ylabel(METRICS.get(name, name), fontsize=8)
        ax.set_yscale("log" if ys and min(ys) > 0 and max(ys) / min(ys) > 20 else "linear")
        ax.grid(True, alpha=0.3)
    axes[0][0].set_title(
        f"{study.study_name}: {spec.aggregate} over {len(spec.conditions.runs)} runs "
        "(x: pruned, worst so far)",
        fontsize=9,
    )
    axes[-1][0].set_xlabel("trial")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "history.png", dpi=110)
    plt.close(fig)
    files.append("history.png")
    if spec.multi and complete:
        n = len(spec.objectives)
        pairs = [(a, b) for a in range(n) for b in range(a + 1, n)]
        fig, axes = plt.subplots(1, len(pairs), figsize=(4.2 * len(pairs), 3.8), squeeze=False)
        for k, (a, b) in enumerate(pairs):
            ax = axes[0][k]
            on = [t for t in complete if t.number in front]
            off = [t for t in complete if t.number not in front]
            ax.plot(
                [t.values[a] for t in off],
                [t.values[b] for t in off],
                "o",
                color="lightgrey",
                ms=4,
                label="dominated",
            )
            ax.plot(
                [t.values[a] for t in on],
                [t.values[b] for t in on],
                "o",
                color="C3",
                ms=5,
                label="Pareto front",
            )
            for t in on:
                ax.annotate(str(t.number), (t.values[a], t.values[b]), fontsize=6)
            ax.set_xlabel(METRICS.get(spec.objectives[a], spec.objectives[a]), fontsize=8)
            ax.set_ylabel(METRICS.get(spec.objectives[b], spec.objectives[b]), fontsize=8)
            ax.grid(True, alpha=0.3)
        axes[0][0].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "pareto.png", dpi=110)
        plt.close(fig)
        files.append("pareto.png")
    imp = _importances(study, spec)
    if imp:
        fig, ax = plt.subplots(figsize=(7, 0.5 + 0.4 * len(imp)))
        names = list(imp)[::-1]
        ax.barh(names, [imp[k] for k in names])
        ax.set_xlabel(f"importance for {spec.objectives[0]} (PED-ANOVA)")
        ax.tick_params(axis="y", labelsize=7)
        fig.tight_layout()
        fig.savefig(out / "importance.png", dpi=110)
        plt.close(fig)
        files.append("importance.png")
    return files


# ---------------------------------------------------------------------------- campaign
def _p95(values: np.ndarray) -> float:
    return float(np.percentile(values, 95)) if values.size else math.nan


def campaign_stats(records: Sequence[dict[str, Any]], metrics: Sequence[str]) -> dict[str, Any]:
    """mean, p95 and worst per metric, overall and per condition (runs that raised are
    counted apart)."""
    ok = [r for r in records if "error" not in r]

    def block(rs: Sequence[dict[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {"runs": len(rs), "failed": sum(1 for r in rs if r.get("failed"))}
        for m in metrics:
            v = np.array([float(r[m]) for r in rs], dtype=float)
            out[m] = {
                "mean": float(v.mean()) if v.size else math.nan,
                "p95": _p95(v),
                "worst": float(v.max()) if v.size else math.nan,
            }
            if v.size:
                worst = max(rs, key=lambda r: float(r[m]))
                out[m]["worst_run"] = worst["run"]
        return out

    by_condition: dict[str, list[dict[str, Any]]] = {}
    for r in ok:
        by_condition.setdefault(r["condition"], []).append(r)
    return {
        "all": block(ok),
        "conditions": {c: block(rs) for c, rs in by_condition.items()},
        "errors": [{"run": r["run"], "error": r["error"]} for r in records if "error" in r],
    }


def campaign_table(stats: dict[str, Any], metrics: Sequence[str]) -> tuple[list[str], list[list[Any]]]:
    header = ["condition", "runs", "failed"]
    for m in metrics:
        header += [f"{m} mean", f"{m} p95", f"{m} worst"]
    rows = []
    for name, blk in [*stats["conditions"].items(), ("ALL", stats["all"])]:
        row: list[Any] = [name, blk["runs"], blk["failed"]]
        for m in metrics:
            row += [blk[m]["mean"], blk[m]["p95"], blk[m]["worst"]]
        rows.append(row)
    return header, rows


def campaign_figures(records: Sequence[dict[str, Any]], metrics: Sequence[str], out: Path) -> list[str]:
    plt = _plt()
    ok = [r for r in records if "error" not in r]
    if not ok:
        return []
    conditions = list(dict.fromkeys(r["condition"] for r in ok))
    fig, axes = plt.subplots(
        len(metrics), 1, figsize=(max(6.0, 0.9 * len(conditions) + 3), 2.8 * len(metrics)), squeeze=False
    )
    for i, m in enumerate(metrics):
        ax = axes[i][0]
        data = [[float(r[m]) for r in ok if r["condition"] == c] for c in conditions]
        ax.boxplot(data, whis=(5, 95), showfliers=False)
        for j, d in enumerate(data):
            jitter = (np.arange(len(d)) % 7 - 3) * 0.04
            ax.plot(np.full(len(d), j + 1.0) + jitter, d, ".", ms=3, alpha=0.6, color="C0")
            p95 = _p95(np.array(d))
            ax.plot([j + 0.7, j + 1.3], [p95, p95], "-", color="C3", lw=1)
        ax.set_xticks(range(1, len(conditions) + 1))
        ax.set_xticklabels(conditions, rotation=20, ha="right", fontsize=7)
        ax.set_ylabel(METRICS.get(m, m), fontsize=8)
        ax.grid(True, axis="y", alpha=0.3)
    axes[0][0].set_title("per condition: box 25-75 %, whiskers 5-95 %, red p95, dots = runs", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "conditions.png", dpi=110)
    plt.close(fig)
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 3.4), squeeze=False)
    for i, m in enumerate(metrics):
        ax = axes[0][i]
        v = np.sort([float(r[m]) for r in ok])
        ax.plot(v, np.arange(1, len(v) + 1) / len(v), "-")
        ax.axhline(0.95, color="C3", lw=0.8, ls="--")
        ax.set_xlabel(METRICS.get(m, m), fontsize=8)
        ax.set_ylabel("fraction of runs", fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[0][0].set_title(f"all {len(ok)} runs (CDF)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "distribution.png", dpi=110)
    plt.close(fig)
    return ["conditions.png", "distribution.png"]
