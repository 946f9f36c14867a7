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


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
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
        {r.controller: _json_safe(r.metrics) for r in results} if compare else _json_safe(results[0].metrics)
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
