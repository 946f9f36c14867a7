"""Writing a study's results: metrics.json, time-series CSV, network weights, the comparison table."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from companion.study.runner import StudyResult

# metric, label, unit scale for the table (value shown = metric * scale)
TABLE_ROWS: list[tuple[str, str, float]] = [
    ("diverged_at_s", "DIVERGED at [s]", 1.0),
    ("force_error_rms_n", "force error RMS (hold) [N]", 1.0),
    ("force_error_peak_n", "force error peak (hold) [N]", 1.0),
    ("position_error_rms_m.x", "platform x error RMS [mm]", 1e3),
    ("position_error_rms_m.y", "platform y error RMS [mm]", 1e3),
    ("position_error_rms_m.z", "platform z error RMS [mm]", 1e3),
    ("position_error_peak_m", "platform distance from setpoint, peak [mm]", 1e3),
    ("attitude_setpoint_step_peak_rad.roll", "roll setpoint step, peak [mrad]", 1e3),
    ("attitude_setpoint_step_peak_rad.pitch", "pitch setpoint step, peak [mrad]", 1e3),
    ("attitude_error_rms_rad.roll", "roll error RMS [mrad]", 1e3),
    ("attitude_error_rms_rad.pitch", "pitch error RMS [mrad]", 1e3),
    ("attitude_error_rms_rad.yaw", "yaw error RMS [mrad]", 1e3),
    ("joint_error_rms_rad.0", "joint 1 error RMS [mrad]", 1e3),
    ("joint_error_rms_rad.1", "joint 2 error RMS [mrad]", 1e3),
    ("joint_error_rms_rad.2", "joint 3 error RMS [mrad]", 1e3),
    ("ee_error_rms_m.x", "end-effector x error RMS [mm]", 1e3),
    ("ee_error_rms_m.z", "end-effector z error RMS [mm]", 1e3),
    ("joint_torque_chatter_nm", "joint torque chatter [N m]", 1.0),
    ("torque_step_rms_nm.hold.0", "joint 1 torque step RMS (hold) [N m]", 1.0),
    ("torque_step_rms_nm.hold.1", "joint 2 torque step RMS (hold) [N m]", 1.0),
    ("torque_step_rms_nm.hold.2", "joint 3 torque step RMS (hold) [N m]", 1.0),
    ("torque_step_rms_nm.run.0", "joint 1 torque step RMS (run) [N m]", 1.0),
    ("torque_step_rms_nm.run.1", "joint 2 torque step RMS (run) [N m]", 1.0),
    ("torque_step_rms_nm.run.2", "joint 3 torque step RMS (run) [N m]", 1.0),
    ("force_peak_n", "force peak (run) [N]", 1.0),
    ("release.overshoot_n", "release overshoot [N]", 1.0),
    ("release.time_to_zero_s", "release time to zero [s]", 1.0),
    ("realtime_factor", "real-time factor [x]", 1.0),
]


def metric_value(metrics: dict[str, Any], dotted: str) -> float | None:
    """``metrics`` value at a dotted path (list indices allowed), or None."""
    node: Any = metrics
    for part in dotted.split("."):
        if node is None:
            return None
        node = node[int(part)] if isinstance(node, list) else node.get(part)
    return None if node is None else float(node)


def json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [json_safe(v) for v in value]
    return value


def _csv_groups(columns: dict[str, np.ndarray]) -> dict[str, list[str]]:
    """Columns per CSV file: one file when all columns have one length; otherwise one per
    prefix (``arm.*`` at the arm's rate, ``platform.*`` at the platform's), suffixed ``-arm``..."""
    names = list(columns)
    if len({len(columns[n]) for n in names}) <= 1:
        return {"": names}
    groups: dict[str, list[str]] = {}
    for n in names:
        groups.setdefault("-" + n.split(".", 1)[0], []).append(n)
    return groups


def write_results(results: Sequence[StudyResult], out_dir: Path, compare: bool) -> list[Path]:
    """metrics.json (one object, or one per controller with ``compare``), CSV and weights."""
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics: Any = (
        {r.controller: json_safe(r.metrics) for r in results} if compare else json_safe(results[0].metrics)
    )
    paths = [out_dir / "metrics.json"]
    paths[0].write_text(json.dumps(metrics, indent=2) + "\n")
    for r in results:
        for suffix, names in _csv_groups(r.columns).items():
            path = out_dir / f"timeseries-{r.controller}{suffix}.csv"
            data = np.column_stack([r.columns[n] for n in names]) if names else np.zeros((0, 0))
            with path.open("w", newline="") as f:
                writer = csv.writer(f)
                writer.writerow(names)
                writer.writerows(np.round(data, 9).tolist())
            paths.append(path)
        if r.weights:
            wpath = out_dir / f"weights-{r.controller}.npz"
            np.savez(wpath, **r.weights)  # type: ignore[arg-type]
            paths.append(wpath)
    return paths


def comparison_table(results: Sequence[StudyResult]) -> str:
    """Paper-style table: one column per controller, and each one's ratio to the first."""
    base = results[0]

    def name(r: StudyResult) -> str:
        return f"{r.controller} (DIVERGED)" if r.metrics.get("diverged") else r.controller

    head = [
        "metric",
        *[name(r) for r in results],
        *[f"{r.controller}/{base.controller}" for r in results[1:]],
    ]
    rows: list[list[str]] = []
    for key, label, scale in TABLE_ROWS:
        values = [metric_value(r.metrics, key) for r in results]
        if all(v is None for v in values):
            continue
        cells = [label] + [("-" if v is None else f"{v * scale:.4g}") for v in values]
        b = values[0]
        base_ok = not base.metrics.get("diverged")
        for r, v in zip(results[1:], values[1:], strict=True):
            ok = (v is not None and b is not None and b != 0.0 and math.isfinite(b) and math.isfinite(v)
                  and base_ok and not r.metrics.get("diverged"))  # no ratio to a diverged run
            cells.append(f"{v / b:.2f}" if ok and v is not None and b is not None else "-")
        rows.append(cells)
    widths = [max(len(row[i]) for row in [head, *rows]) for i in range(len(head))]
    lines = [
        "  ".join(cell.ljust(widths[i]) if i == 0 else cell.rjust(widths[i]) for i, cell in enumerate(row))
        for row in [head, *rows]
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _leaves(node: Any, path: str = "") -> dict[str, float]:
    if isinstance(node, dict):
        out: dict[str, float] = {}
        for k, v in node.items():
            out.update(_leaves(v, f"{path}.{k}" if path else str(k)))
        return out
    if isinstance(node, list):
        out = {}
        for i, v in enumerate(node):
            out.update(_leaves(v, f"{path}.{i}"))
        return out
    if isinstance(node, bool) or not isinstance(node, (int, float)):
        return {}
    return {path: float(node)}


def _rebuild(template: Any, values: dict[str, float], path: str = "") -> Any:
    if isinstance(template, dict):
        return {k: _rebuild(v, values, f"{path}.{k}" if path else str(k)) for k, v in template.items()}
    if isinstance(template, list):
        return [_rebuild(v, values, f"{path}.{i}") for i, v in enumerate(template)]
    if isinstance(template, bool) or not isinstance(template, (int, float)):
        return template
    return values.get(path, math.nan)


# metrics where larger is better: their worst is the smallest
_LARGER_IS_BETTER = ("realtime_factor",)


def aggregate(runs: Sequence[StudyResult]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Mean and worst of every numeric metric over the runs of one controller (seeds).

    Worst is the largest value (the smallest for ``realtime_factor``); a diverged run's
    metrics count like the others (they are what it did), and ``diverged`` is the number of
    diverged runs with ``diverged_at_s`` the earliest time."""
    leaves = [_leaves(r.metrics) for r in runs]
    keys = sorted({k for lv in leaves for k in lv} - {"seed"})
    mean, worst = {}, {}
    for k in keys:
        vals = np.array([lv.get(k, math.nan) for lv in leaves])
        finite = vals[np.isfinite(vals)]
        if finite.size == 0:
            mean[k] = worst[k] = math.nan
            continue
        mean[k] = float(np.mean(finite)) if finite.size == vals.size else math.nan
        worst[k] = float(np.min(finite) if k in _LARGER_IS_BETTER else np.max(finite))
        if finite.size < vals.size and k not in _LARGER_IS_BETTER:
            worst[k] = math.inf  # a non-finite run is the worst
    template = runs[0].metrics
    out_mean, out_worst = _rebuild(template, mean), _rebuild(template, worst)
    n_div = sum(bool(r.metrics.get("diverged")) for r in runs)
    times = [r.metrics["diverged_at_s"] for r in runs if r.metrics.get("diverged_at_s") is not None]
    for agg in (out_mean, out_worst):
        agg["seed"] = [r.metrics.get("seed") for r in runs]
        agg["diverged"] = n_div
        agg["diverged_at_s"] = min(times) if times else None
    return out_mean, out_worst
