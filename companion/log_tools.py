"""Offline tools on recorder logs: CSV export and figures (``companion log export``, ``companion plot``).

Both read with :func:`companion.recorder.read_log`, so they also work on the log of a flight
whose process was killed (up to the truncated tail).
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from companion.recorder import EVENTS_TOPIC, read_log

__all__ = ["export_csv", "plot_log", "topic_file_stem"]

MAX_FIELDS_PER_FIGURE = 6
"""Subplots (field groups) per figure; a topic with more groups gets several figures."""

_TIME_FIELD = "t_s"
_REFERENCE_SUFFIX = re.compile(r"(_sp|_ref|_des|_desired|_cmd|_setpoint|_target|_d)$")
_REFERENCE_PREFIX = re.compile(r"^(sp_|ref_|des_|desired_|cmd_|setpoint_|target_)")


def topic_file_stem(topic: str) -> str:
    """File name stem of a topic: ``"/arm/joints"`` -> ``"arm_joints"``."""
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", topic.strip("/")).strip("_")
    return stem or "root"


def _cell(value: object) -> str:
    if isinstance(value, float | np.floating):
        f = float(value)
        return "" if math.isnan(f) else repr(f)
    if isinstance(value, np.bool_ | bool):
        return "true" if value else "false"
    if isinstance(value, np.generic):
        return str(value.item())
    return str(value)


def export_csv(log_path: Path | str, out_dir: Path | str, warnings: list[str] | None = None) -> list[Path]:
    """Write one CSV per topic into ``out_dir`` (created): header = field names, ``t_s`` first.

    Floats are written with full precision (``repr``), NaN as an empty cell, bools as
    ``true``/``false``. Returns the written paths, in topic order of the log. The log is
    read (bounded) before anything is written: :class:`companion.recorder.LogReadError`
    leaves ``out_dir`` untouched; ``warnings`` gets the truncated-tail line, if any.
    """
    log = read_log(log_path, warnings)
    if not log:
        return []  # nothing to write (a log cut before its first record): no folder either
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for topic, columns in log.items():
        path = out / f"{topic_file_stem(topic)}.csv"
        names = list(columns)
        rows = len(next(iter(columns.values()))) if columns else 0
        with open(path, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(names)
            for i in range(rows):
                w.writerow([_cell(columns[n][i]) for n in names])
        written.append(path)
    return written


def _group_key(name: str) -> str:
    """Base name of a field: ``x_sp``, ``x_ref``, ``ref_x`` -> ``x`` (actual and reference share a plot)."""
    base = _REFERENCE_PREFIX.sub("", name)
    base = _REFERENCE_SUFFIX.sub("", base)
    return base or name


def _groups(names: Sequence[str]) -> list[list[str]]:
    groups: dict[str, list[str]] = {}
    for n in names:
        groups.setdefault(_group_key(n), []).append(n)
    return list(groups.values())


def _numeric(columns: dict[str, np.ndarray]) -> list[str]:
    return [
        n
        for n, a in columns.items()
        if n != _TIME_FIELD and a.dtype.kind in "fiub" and a.size and np.isfinite(a.astype(float)).any()
    ]


def _figure(
    title: str,
    panels: list[list[tuple[str, np.ndarray, np.ndarray]]],
    events: list[tuple[float, str]],
    path: Path,
) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    height_in = 2.0 + 1.8 * len(panels)
    fig, axes = plt.subplots(len(panels), 1, sharex=True, squeeze=False, figsize=(10, height_in))
    for ax, lines in zip(axes[:, 0], panels, strict=True):
        for label, t, y in lines:
            field = label.split(":")[-1]
            ref = _group_key(field) != field
            ax.plot(t, y.astype(float), label=label, lw=1.0, ls="--" if ref else "-")
        for t_ev, _kind in events:
            ax.axvline(t_ev, color="0.6", lw=0.6, ls=":")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="small")
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_log(log_path: Path | str, out_dir: Path | str, warnings: list[str] | None = None) -> list[Path]:
    """Write PNG figures of a log into ``out_dir`` (created); returns their paths.

    One figure per topic with numeric fields, one subplot per field group (a field and its
    reference share a subplot: ``x`` with ``x_sp``/``x_ref``/``x_des``/``x_cmd``, the reference
    dashed), at most :data:`MAX_FIELDS_PER_FIGURE` subplots per figure (more give
    ``<topic>_2.png``, ...). If topics with ``force`` in their name exist, a combined
    ``force.png`` (``force_combined.png`` if a topic is itself named ``/force``) overlays them
    (measured vs desired force). Events are vertical dotted lines.
    The x axis is ``t_s`` [s] as recorded. The log is read (bounded) before anything is
    written; ``warnings`` gets the truncated-tail line, if any.
    """
    log = read_log(log_path, warnings)
    if not log:
        return []  # nothing to draw: no folder either
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    events: list[tuple[float, str]] = []
    if EVENTS_TOPIC in log and _TIME_FIELD in log[EVENTS_TOPIC]:
        ev = log[EVENTS_TOPIC]
        kinds = ev.get("kind", np.full(len(ev[_TIME_FIELD]), ""))
        events = [(float(t), str(k)) for t, k in zip(ev[_TIME_FIELD], kinds, strict=True)]
    written: list[Path] = []
    force_panels: dict[str, list[tuple[str, np.ndarray, np.ndarray]]] = {}
    for topic, columns in log.items():
        if topic == EVENTS_TOPIC or _TIME_FIELD not in columns:
            continue
        t = columns[_TIME_FIELD].astype(float)
        groups = _groups(_numeric(columns))
        if not groups:
            continue
        panels = [[(n, t, columns[n]) for n in g] for g in groups]
        stem = topic_file_stem(topic)
        for k in range(0, len(panels), MAX_FIELDS_PER_FIGURE):
            part = k // MAX_FIELDS_PER_FIGURE
            name = stem if part == 0 else f"{stem}_{part + 1}"
            written.append(_figure(topic, panels[k : k + MAX_FIELDS_PER_FIGURE], events, out / f"{name}.png"))
        if "force" in topic.lower():
            for g in groups:
                key = _group_key(g[0])
                force_panels.setdefault(key, []).extend((f"{topic}:{n}", t, columns[n]) for n in g)
    if force_panels:
        panels = list(force_panels.values())[:MAX_FIELDS_PER_FIGURE]
        name = "force_combined" if any(p.stem == "force" for p in written) else "force"
        written.append(_figure("force", panels, events, out / f"{name}.png"))
    return written
