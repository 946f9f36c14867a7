"""Figures like the paper's Figs. 5-10, one curve per compared controller (matplotlib, Agg).

Fig. 5: platform position error, Fig. 6: attitude error, Fig. 7: control inputs u1..u4,
Fig. 8: joint tracking error, Fig. 9: end-effector error (x, z), Fig. 10: contact force
error. A scenario draws only the figures its kind has (platform, arm, or both).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from companion.study.runner import StudyResult


def _prefixes(result: StudyResult) -> tuple[str | None, str | None]:
    """Column prefixes of the platform and arm series (None when absent)."""
    if "platform.t" in result.columns:
        return "platform.", "arm."
    if "q1" in result.columns:
        return None, ""
    return "", None


def _figure(rows: int, title: str) -> tuple[plt.Figure, Sequence[plt.Axes]]:
    fig, axes = plt.subplots(rows, 1, figsize=(8.0, 2.2 * rows + 0.6), sharex=True, squeeze=False)
    fig.suptitle(title)
    return fig, [a[0] for a in axes]


def _save(fig: plt.Figure, axes: Sequence[plt.Axes], path: Path) -> Path:
    axes[-1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_curves(ax: plt.Axes, curves: list[tuple[np.ndarray, np.ndarray, str]],
                 diverged: Sequence[bool] | None = None) -> None:
    """Plot curves; a curve far larger than the others is clipped so the rest stay readable.
    The scale is set by the runs that did not diverge (``diverged``, one flag per curve)."""
    bad = list(diverged) if diverged is not None else [False] * len(curves)
    spans = [float(np.nanpercentile(np.abs(y), 99)) if np.isfinite(y).any() else 0.0 for _, y, _ in curves]
    finite = [v for v, b in zip(spans, bad, strict=True) if v > 0.0 and not b]
    limit = 20.0 * min(finite) if finite else 0.0
    for (t, y, label), span, b in zip(curves, spans, bad, strict=True):
        clipped = bool(limit) and span > limit
        ax.plot(t, y, lw=0.9, label=label + (" (clipped)" if clipped and not b else ""))
    kept = [v for v, b in zip(spans, bad, strict=True) if not b and (not limit or v <= limit)]
    if limit and kept and (max(spans) > limit or any(bad)):
        top = 1.1 * max(kept)
        ax.set_ylim(-top, top)


def _label(result: StudyResult) -> str:
    m = result.metrics
    if m.get("diverged"):
        return f"{result.controller} (diverged at {m.get('diverged_at_s') or 0.0:.2f} s)"
    return result.controller


def _series(
    results: Sequence[StudyResult],
    prefix: str,
    rows: list[tuple[str, str, str | None, float]],
    title: str,
    path: Path,
) -> Path:
    """Plot ``column - reference`` (or the column when reference is None) per row."""
    fig, axes = _figure(len(rows), title)
    for ax, (label, column, reference, scale) in zip(axes, rows, strict=True):
        curves = []
        for result in results:
            c = result.columns
            y = c[f"{prefix}{column}"] - (c[f"{prefix}{reference}"] if reference else 0.0)
            curves.append((c[f"{prefix}t"], y * scale, _label(result)))
        if reference is None:  # absolute signals (inputs): no clipping, they share an offset
            for t, y, name in curves:
                ax.plot(t, y, lw=0.9, label=name)
        else:
            _plot_curves(ax, curves, [bool(r.metrics.get("diverged")) for r in results])
        ax.set_ylabel(label)
    return _save(fig, axes, path)


def write_figures(results: Sequence[StudyResult], out_dir: Path) -> list[Path]:
    """Write every figure the scenario has; returns the paths written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    plat, arm = _prefixes(results[0])
    written: list[Path] = []
    if plat is not None:
        written.append(
            _series(
                results,
                plat,
                [
                    ("x error [mm]", "x", "x_d", 1e3),
                    ("y error [mm]", "y", "y_d", 1e3),
                    ("z error [mm]", "z", "z_d", 1e3),
                ],
                "Fig. 5: platform position error",
                out_dir / "fig05_position_error.png",
            )
        )
        written.append(
            _series(
                results,
                plat,
                [
                    ("roll error [mrad]", "roll", "roll_d", 1e3),
                    ("pitch error [mrad]", "pitch", "pitch_d", 1e3),
                    ("yaw error [mrad]", "yaw", "yaw_d", 1e3),
                ],
                "Fig. 6: platform attitude error",
                out_dir / "fig06_attitude_error.png",
            )
        )
        written.append(
            _series(
                results,
                plat,
                [
                    ("u1 [N]", "u1", None, 1.0),
                    ("u2 [N m]", "u2", None, 1.0),
                    ("u3 [N m]", "u3", None, 1.0),
                    ("u4 [N m]", "u4", None, 1.0),
                ],
                "Fig. 7: platform control inputs",
                out_dir / "fig07_control_inputs.png",
            )
        )
    if arm is not None:
        written.append(
            _series(
                results,
                arm,
                [
                    ("joint 1 error [mrad]", "q1", "q1_d", 1e3),
                    ("joint 2 error [mrad]", "q2", "q2_d", 1e3),
                    ("joint 3 error [mrad]", "q3", "q3_d", 1e3),
                ],
                "Fig. 8: joint tracking error",
                out_dir / "fig08_joint_error.png",
            )
        )
        written.append(
            _series(
                results,
                arm,
                [
                    ("x error [mm]", "ee_x", "ee_x_d", 1e3),
                    ("z error [mm]", "ee_z", "ee_z_d", 1e3),
                ],
                "Fig. 9: end-effector error",
                out_dir / "fig09_ee_error.png",
            )
        )
        written.append(_force_figure(results, arm, out_dir / "fig10_force_error.png"))
    return written


def _force_figure(results: Sequence[StudyResult], prefix: str, path: Path) -> Path:
    fig, axes = _figure(2, "Fig. 10: contact force and its error")
    forces, errors = [], []
    for result in results:
        c = result.columns
        t = c[f"{prefix}t"]
        forces.append((t, c[f"{prefix}force"], _label(result)))
        contact = c[f"{prefix}force_d"] > 0.0
        errors.append(
            (t, np.where(contact, c[f"{prefix}force"] - c[f"{prefix}force_d"], np.nan), _label(result))
        )
    diverged = [bool(r.metrics.get("diverged")) for r in results]
    _plot_curves(axes[0], forces, diverged)
    _plot_curves(axes[1], errors, diverged)
    c0 = results[0].columns
    axes[0].plot(c0[f"{prefix}t"], c0[f"{prefix}force_d"], "k--", lw=0.8, label="desired")
    axes[0].set_ylabel("force [N]")
    axes[1].set_ylabel("force error [N]")
    return _save(fig, axes, path)
