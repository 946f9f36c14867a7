"""Offline tools on recorder logs: CSV export and figures (``companion log export``, ``companion plot``).

Both read with :func:`companion.flightlog.recorder.read_log`, so they also work on the log of a flight
whose process was killed (up to the truncated tail).
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from companion.flightlog.recorder import EVENTS_TOPIC, read_log

__all__ = ["LogFileError", "export_csv", "field_unit", "plot_log", "topic_file_stem"]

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
    ``true``/``false``. Returns the written paths, in topic order of the log. The log is read
    (bounded) before anything is written; ``warnings`` gets the truncated-tail line, if any.
    :raises LogFileError: the log is missing or unreadable, or ``out_dir`` cannot be a folder.
    """
    log = _read(Path(log_path), warnings)
    out = _out_folder(out_dir)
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


class LogFileError(Exception):
    """A log or output folder that cannot be used: one line naming the path (CLI: exit 2)."""


# units of the app's fields (companion/runtime/app.py channels); other fields by their name's suffix
_UNITS = {
    "x": "m", "y": "m", "z": "m", "tool_x": "m", "tool_z": "m",
    "roll": "rad", "pitch": "rad", "yaw": "rad", "q1": "rad", "q2": "rad", "q3": "rad",
    "tau1": "N m", "tau2": "N m", "tau3": "N m",
    "torque_x": "N m", "torque_y": "N m", "torque_z": "N m",
    "lateness": "µs", "exec": "µs", "overruns": "count",
}
_SUFFIX_UNITS = (("_us", "µs"), ("_ms", "ms"), ("_nm", "N m"), ("_n", "N"), ("_m", "m"),
                 ("_rad", "rad"), ("_s", "s"), ("_hz", "Hz"), ("_c", "°C"))
_NAMES = {
    "x": "position x", "y": "position y", "z": "position z (up)", "tool_x": "tool x",
    "tool_z": "tool z", "roll": "roll", "pitch": "pitch", "yaw": "yaw",
    "q1": "joint 1", "q2": "joint 2", "q3": "joint 3", "tau1": "joint 1 torque",
    "tau2": "joint 2 torque", "tau3": "joint 3 torque", "thrust": "thrust", "force": "force",
}


def field_unit(name: str) -> str:
    """Unit of a field from its base name (``x_sp`` -> ``m``, ``force_n`` -> ``N``); "" if unknown."""
    base = _group_key(name)
    if base in _UNITS:
        return _UNITS[base]
    for suffix, unit in _SUFFIX_UNITS:
        if base.endswith(suffix) or name.endswith(suffix):
            return unit
    return ""


def _ylabel(group: list[str]) -> str:
    base = _group_key(group[0])
    stem = re.sub(r"_(n|m|rad|us|nm|s)$", "", base)
    unit = field_unit(group[0])
    label = _NAMES.get(stem, stem.replace("_", " "))
    return f"{label} [{unit}]" if unit else label


_Event = tuple[float, str, str]  # t_s, kind, text


def _phase_label(text: str) -> str:
    """``"3: contact started"`` -> ``"contact"``."""
    m = re.match(r"\s*\d+:\s*(\S+)\s+started", text)
    return m.group(1) if m else ""


def _mark_events(ax: object, events: list[_Event], labels: bool) -> None:
    """Phase starts as grey lines named at the top (``labels``); faults and aborts in red."""
    from matplotlib.axes import Axes

    assert isinstance(ax, Axes)
    starts = [(t, _phase_label(x)) for t, k, x in events if k == "phase" and _phase_label(x)]
    span = (starts[-1][0] - starts[0][0]) if len(starts) > 1 else 0.0
    merged: list[tuple[float, str]] = []  # phases closer than 2 % of the flight share a label
    for t_ev, name in starts:
        ax.axvline(t_ev, color="0.55", lw=0.7, ls=":", zorder=0)
        if merged and t_ev - merged[-1][0] < 0.02 * span:
            merged[-1] = (merged[-1][0], f"{merged[-1][1]}, {name}")
        else:
            merged.append((t_ev, name))
    if labels:
        for t_ev, name in merged:
            ax.text(t_ev, 1.0, f" {name}", transform=ax.get_xaxis_transform(), rotation=90,
                    va="top", ha="left", fontsize=7, color="0.35")
    for t_ev, kind, _text in events:
        if kind == "phase":
            continue
        elif kind in ("abort", "fault_injected", "stop"):
            ax.axvline(t_ev, color="tab:red", lw=0.9, ls="-.", zorder=0)
            if labels:
                ax.text(t_ev, 0.02, f" {kind}", transform=ax.get_xaxis_transform(), rotation=90,
                        va="bottom", ha="left", fontsize=7, color="tab:red")


def _plot_lines(ax: object, lines: list[tuple[str, np.ndarray, np.ndarray]]) -> None:
    """Setpoints wide, grey, dashed, underneath; measurements thin and in colour on top:
    where they agree the grey shows on both sides of the line, where the setpoint is
    noisy (an attitude setpoint) the measurement still shows over it."""
    from matplotlib.axes import Axes

    assert isinstance(ax, Axes)
    refs = [ln for ln in lines if _group_key(ln[0].split(":")[-1]) != ln[0].split(":")[-1]]
    meas = [ln for ln in lines if ln not in refs]
    for label, t, y in refs:
        ax.plot(t, y.astype(float), label=f"{label} (setpoint)", lw=2.4, ls=(0, (5, 2)), color="0.55",
                zorder=2)
    for label, t, y in meas:
        ax.plot(t, y.astype(float), label=label, lw=0.9, zorder=3)


def _save(fig: object, path: Path, title: str) -> Path:
    import matplotlib.pyplot as plt
    from matplotlib.figure import Figure

    assert isinstance(fig, Figure)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _subplots(n: int) -> tuple[object, np.ndarray]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(n, 1, sharex=True, squeeze=False, figsize=(10, 2.0 + 1.9 * n))
    return fig, axes[:, 0]


def _figure(
    title: str,
    panels: list[list[tuple[str, np.ndarray, np.ndarray]]],
    events: list[_Event],
    path: Path,
) -> Path:
    fig, axes = _subplots(len(panels))
    for i, (ax, lines) in enumerate(zip(axes, panels, strict=True)):
        _plot_lines(ax, lines)
        _mark_events(ax, events, labels=i == 0)
        ax.set_ylabel(_ylabel([ln[0].split(":")[-1] for ln in lines]))
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="small")
    axes[-1].set_xlabel("mission time t [s]")
    return _save(fig, path, title)


def _timing_figure(columns: dict[str, np.ndarray], events: list[_Event], path: Path) -> Path:
    """One panel per loop: lateness and execution time [µs], overruns in the legend."""
    t = columns[_TIME_FIELD].astype(float)
    loops = columns["loop"]
    names = list(dict.fromkeys(str(n) for n in loops))
    fig, axes = _subplots(len(names))
    for i, (ax, name) in enumerate(zip(axes, names, strict=True)):
        sel = loops == name
        for field, label in (("lateness_us", "start lateness"), ("exec_us", "execution time")):
            if field in columns:
                ax.plot(t[sel], columns[field][sel].astype(float), label=label, lw=0.9)
        if "overruns" in columns and sel.any():
            ax.plot([], [], " ", label=f"overruns: {int(np.nanmax(columns['overruns'][sel].astype(float)))}")
        _mark_events(ax, events, labels=i == 0)
        ax.set_ylabel(f"{name} loop [µs]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="small")
    axes[-1].set_xlabel("mission time t [s]")
    return _save(fig, path, "control-loop timing: lateness of each start and execution time per loop")


def _force_figure(
    log: dict[str, dict[str, np.ndarray]], events: list[_Event], limits: dict[str, float], path: Path
) -> Path:
    """The contact force: measured, true (simulation), the setpoint (dashed) and the limits."""
    fig, axes = _subplots(1)
    ax = axes[0]
    arm = log["/arm"]
    t = arm[_TIME_FIELD].astype(float)
    ax.plot(t, arm["force_sp_n"].astype(float), ls=(0, (5, 2)), color="0.45", lw=2.6, label="setpoint",
            zorder=2)
    ax.plot(t, arm["force_n"].astype(float), lw=0.9, color="tab:blue", label="measured (sensor)", zorder=4)
    truth = log.get("/sim/truth", {})
    if "force_n" in truth:
        ax.plot(truth[_TIME_FIELD].astype(float), truth["force_n"].astype(float), lw=0.8,
                color="tab:orange", alpha=0.8, label="true (simulation)", zorder=3)
    for i, (name, value) in enumerate(sorted(limits.items())):
        ax.axhline(value, color="tab:red", ls=(0, (4, 2 + 2 * i)), lw=1.0, label=f"{name} = {value:g} N")
    _mark_events(ax, events, labels=True)
    ax.set_ylabel("force on the wall [N]")
    ax.set_xlabel("mission time t [s]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="center right", fontsize="small")
    note = "" if limits else " (limits unknown: no summary.json with the mission beside the log)"
    return _save(fig, path, f"contact force{note}")


def _mission_limits(log_path: Path, mission: str | None) -> dict[str, float]:
    """``max_force_n`` of the contact phases of the flight's mission (``summary.json`` beside
    the log names it) and the supervisor's ``safety.max_force_n`` if the profile is known."""
    import json

    name = mission
    if name is None:
        try:
            name = json.loads((log_path.parent / "summary.json").read_text()).get("mission")
        except (OSError, ValueError, AttributeError):
            return {}
    if not isinstance(name, str):
        return {}
    from companion.mission.phases import load_mission
    from companion.profiles.profile import ProfileError

    try:
        m = load_mission(name)
    except ProfileError:
        return {}
    peaks = [float(p.max_force_n) for p in m.phases if hasattr(p, "max_force_n")]
    return {"mission max_force_n": max(peaks)} if peaks else {}


def _read(log_path: Path, warnings: list[str] | None = None) -> dict[str, dict[str, np.ndarray]]:
    """:func:`read_log`, every failure one :class:`LogFileError` naming the path."""
    if not log_path.exists():
        raise LogFileError(f"{log_path}: no such file")
    if not log_path.is_file():
        raise LogFileError(f"{log_path}: not a regular file")
    try:
        log = read_log(log_path, warnings)
    except OSError as err:
        raise LogFileError(f"{log_path}: cannot read: {err.strerror or err}") from err
    except Exception as err:  # any decoder error of a damaged or foreign file: one line
        text = str(err).splitlines()[0][:300] if str(err) else type(err).__name__
        if str(log_path) in text:  # the bounded reader's errors name the file already
            raise LogFileError(text) from err
        raise LogFileError(f"{log_path}: not a readable flight log (MCAP): {text}") from err
    if not any(len(next(iter(c.values()), ())) for c in log.values()):
        raise LogFileError(f"{log_path}: no records (not an MCAP flight log, or empty)")
    return log


def _out_folder(out_dir: Path | str) -> Path:
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError) as err:
        raise LogFileError(f"--out: '{out}' is, or is inside, a file, not a folder") from err
    except OSError as err:
        raise LogFileError(f"--out: cannot create '{out}': {err.strerror or err}") from err
    return out


def plot_log(log_path: Path | str, out_dir: Path | str, mission: str | None = None,
             warnings: list[str] | None = None) -> list[Path]:
    """Write PNG figures of a log into ``out_dir`` (created); returns their paths.

    One figure per topic with numeric fields, one subplot per field group (a field and its
    reference share a subplot: ``x`` with ``x_sp``/``x_ref``/``x_des``/``x_cmd``, the reference
    wide grey dashed under the thin measurement), y axes labelled with the unit of the field,
    at most :data:`MAX_FIELDS_PER_FIGURE` subplots per figure (more give ``<topic>_2.png``,
    ...). A flight log of the app also gives ``timing.png`` (one panel per loop) and
    ``force.png`` (measured, true and setpoint force with the mission's ``max_force_n``, from
    the mission named in ``summary.json`` beside the log, or ``mission``); another log with
    topics named ``force`` gets a combined ``force.png`` (``force_combined.png`` if a topic
    is itself named ``/force``). Phase starts are dotted lines named at the top; aborts and
    injected faults red. The x axis is the mission time ``t_s`` [s] as recorded.
    :raises LogFileError: the log is missing or unreadable, or ``out_dir`` cannot be a folder.
    """
    log_path = Path(log_path)
    log = _read(log_path, warnings)
    out = _out_folder(out_dir)
    events: list[_Event] = []
    if EVENTS_TOPIC in log and _TIME_FIELD in log[EVENTS_TOPIC]:
        ev = log[EVENTS_TOPIC]
        n = len(ev[_TIME_FIELD])
        kinds = ev.get("kind", np.full(n, ""))
        texts = ev.get("text", np.full(n, ""))
        events = [(float(t), str(k), str(x)) for t, k, x in zip(ev[_TIME_FIELD], kinds, texts, strict=True)]
    written: list[Path] = []
    force_panels: dict[str, list[tuple[str, np.ndarray, np.ndarray]]] = {}
    app_log = "/arm" in log and {"force_n", "force_sp_n"} <= set(log["/arm"])
    for topic, columns in log.items():
        if topic == EVENTS_TOPIC or _TIME_FIELD not in columns:
            continue
        stem = topic_file_stem(topic)
        if "loop" in columns and columns["loop"].dtype.kind == "U":
            written.append(_timing_figure(columns, events, out / f"{stem}.png"))
            continue
        t = columns[_TIME_FIELD].astype(float)
        groups = _groups(_numeric(columns))
        if not groups:
            continue
        panels = [[(n, t, columns[n]) for n in g] for g in groups]
        for k in range(0, len(panels), MAX_FIELDS_PER_FIGURE):
            part = k // MAX_FIELDS_PER_FIGURE
            name = stem if part == 0 else f"{stem}_{part + 1}"
            title = topic if len(panels) <= MAX_FIELDS_PER_FIGURE else f"{topic} ({part + 1})"
            written.append(_figure(title, panels[k : k + MAX_FIELDS_PER_FIGURE], events, out / f"{name}.png"))
        if not app_log and "force" in topic.lower():
            for g in groups:
                key = _group_key(g[0])
                force_panels.setdefault(key, []).extend((f"{topic}:{n}", t, columns[n]) for n in g)
    if app_log:
        name = "force_combined" if any(p.stem == "force" for p in written) else "force"
        written.append(_force_figure(log, events, _mission_limits(log_path, mission), out / f"{name}.png"))
    elif force_panels:
        panels = list(force_panels.values())[:MAX_FIELDS_PER_FIGURE]
        name = "force_combined" if any(p.stem == "force" for p in written) else "force"
        written.append(_figure("force", panels, events, out / f"{name}.png"))
    return written
