"""Platform figures of a flight from its log (``flight.mcap``): hold, tilt, touchdown, landing.

The figures of issue 11's autopilot check (``config/missions/hover.yaml``), computed from
what the app records (``/platform`` at the platform rate: estimated pose, attitude and its
setpoint; ``/sim/truth`` at 100 Hz in simulation: the true position and pitch; ``/events``:
phase starts and ends):

* ``hold_rms_m``: RMS of the 3-D position error during the hold, the part of the (first)
  ``goto`` phase after its trajectory ended (the setpoint constant), true position when
  the log has it, else the estimate;
* ``pitch_rms_deg``: RMS pitch while airborne (more than ``airborne_m`` above the start);
* ``max_tilt_deg``: the largest tilt ``acos(cos roll cos pitch)`` of the flight;
* ``tilt_saturated_fraction``: share of airborne platform ticks whose roll or pitch
  setpoint sits at the tilt limit (``max_tilt_rad``; a limit cycle of the x/y loop lives
  there), and the same in the hold (``hold_tilt_saturated_fraction``);
* ``hold_pitch_sp_p2p_deg``: peak-to-peak of the pitch setpoint in the hold;
* ``touchdown_m_s``: the fastest descent in the 0.3 s before the vehicle is first back
  within ``ground_m`` of its start height after the ``land`` phase began;
* ``landed_distance_m``: horizontal distance of the final position from the start (the
  hover mission returns and lands there).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.flightlog.recorder import EVENTS_TOPIC, read_log

__all__ = ["FlightMetrics", "flight_metrics"]


@dataclass(frozen=True)
class FlightMetrics:
    """See the module docstring; NaN where the log does not have what a figure needs."""

    hold_rms_m: float
    hold_duration_s: float
    hold_tilt_saturated_fraction: float
    hold_pitch_sp_p2p_deg: float
    pitch_rms_deg: float
    max_tilt_deg: float
    tilt_saturated_fraction: float
    touchdown_m_s: float
    landed_distance_m: float

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


def _phase_window(events: dict[str, np.ndarray] | None, phase: str) -> tuple[float, float] | None:
    """(start, end) [s] of the first phase of this type (end = inf while it never ended)."""
    if events is None or "text" not in events:
        return None
    start = math.nan
    for t, text in zip(events["t_s"], events["text"], strict=False):
        s = str(text)
        if not s.endswith(f": {phase} started") and not s.endswith(f": {phase} done"):
            continue
        if s.endswith("started") and math.isnan(start):
            start = float(t)
        elif s.endswith("done") and not math.isnan(start):
            return start, float(t)
    return None if math.isnan(start) else (start, math.inf)


def flight_metrics(log_path: Path | str, *, max_tilt_rad: float = 0.35, airborne_m: float = 0.1,
                   ground_m: float = 0.03) -> FlightMetrics:
    """The figures of the module docstring from the flight log at ``log_path``.
    ``max_tilt_rad``: the platform's tilt limit (``platform.max_tilt_rad``) [rad]."""
    log = read_log(log_path)
    plat = log.get("/platform")
    if plat is None or len(plat.get("t_s", ())) == 0:
        raise ValueError(f"{log_path}: no /platform records")
    truth = log.get("/sim/truth")
    if truth is not None and len(truth.get("t_s", ())) < 2:
        truth = None
    events = log.get(EVENTS_TOPIC)
    t = np.asarray(plat["t_s"], dtype=float)
    pos = np.column_stack([np.asarray(plat[k], dtype=float) for k in ("x", "y", "z")])
    sp = np.column_stack([np.asarray(plat[k], dtype=float) for k in ("x_sp", "y_sp", "z_sp")])
    roll, pitch = np.asarray(plat["roll"], dtype=float), np.asarray(plat["pitch"], dtype=float)
    roll_sp, pitch_sp = np.asarray(plat["roll_sp"], dtype=float), np.asarray(plat["pitch_sp"], dtype=float)
    if truth is not None:
        tt = np.asarray(truth["t_s"], dtype=float)
        tpos = np.column_stack([np.asarray(truth[k], dtype=float) for k in ("x", "y", "z")])
    else:
        tt, tpos = t, pos
    home = tpos[0]
    z_rel = np.interp(t, tt, tpos[:, 2]) - home[2]
    airborne = z_rel > airborne_m
    saturated = np.maximum(np.abs(roll_sp), np.abs(pitch_sp)) >= 0.98 * max_tilt_rad
    tilt = np.degrees(np.arccos(np.clip(np.cos(roll) * np.cos(pitch), -1.0, 1.0)))

    hold_rms = hold_dur = hold_sat = hold_p2p = math.nan
    window = _phase_window(events, "goto")
    if window is not None:
        in_goto = (t >= window[0]) & (t < window[1])
        if np.any(in_goto):
            final = sp[in_goto][-1]
            held = in_goto & np.all(np.abs(sp - final) < 1e-9, axis=1)
            if np.count_nonzero(held) >= 2:
                t0, t1 = float(t[held][0]), float(t[held][-1])
                hold_dur = t1 - t0
                sel = (tt >= t0) & (tt <= t1)
                err = tpos[sel] - final
                hold_rms = float(np.sqrt(np.mean(np.sum(err * err, axis=1))))
                hold_sat = float(np.mean(saturated[held]))
                hold_p2p = float(np.degrees(np.ptp(pitch_sp[held])))

    touchdown = math.nan
    land = _phase_window(events, "land")
    if land is not None and len(tt) > 2:
        vz = np.gradient(tpos[:, 2], tt)
        after = np.nonzero((tt >= land[0]) & (tpos[:, 2] - home[2] < ground_m))[0]
        if after.size:
            t_td = float(tt[after[0]])
            near = (tt >= t_td - 0.3) & (tt <= t_td)
            touchdown = float(max(0.0, -float(np.min(vz[near]))))
    landed = float(np.hypot(*(tpos[-1, :2] - home[:2])))
    return FlightMetrics(
        hold_rms_m=hold_rms,
        hold_duration_s=hold_dur,
        hold_tilt_saturated_fraction=hold_sat,
        hold_pitch_sp_p2p_deg=hold_p2p,
        pitch_rms_deg=(float(np.degrees(np.sqrt(np.mean(pitch[airborne] ** 2))))
                       if np.any(airborne) else math.nan),
        max_tilt_deg=float(np.max(tilt)),
        tilt_saturated_fraction=float(np.mean(saturated[airborne])) if np.any(airborne) else math.nan,
        touchdown_m_s=touchdown,
        landed_distance_m=landed,
    )


def format_metrics(m: FlightMetrics) -> str:
    """One line of the figures, for reports."""
    d: dict[str, Any] = m.as_dict()
    return ("hold RMS {hold_rms_m:.3f} m over {hold_duration_s:.1f} s, pitch RMS {pitch_rms_deg:.2f} deg, "
            "max tilt {max_tilt_deg:.1f} deg, tilt at limit {tilt_saturated_fraction:.1%}, "
            "touchdown {touchdown_m_s:.2f} m/s, landed {landed_distance_m:.3f} m from start").format(**d)
