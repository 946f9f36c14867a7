"""Metrics of a study run (the figures the paper reports, and the ones users need)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from companion.profiles.profile import StudyProfile

DIVERGED_FORCE_ERROR_N = 50.0  # ten times the paper's 5 N: not a control error any more
DIVERGED_POSITION_ERROR_M = 1.0
RELEASE_ZERO_N = 0.05


def _rms(values: np.ndarray) -> float:
    values = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(values * values))) if values.size else math.nan


def _window(t: np.ndarray, start: float, end: float) -> np.ndarray:
    return (t >= start - 1e-9) & (t <= end + 1e-9)


def compute_metrics(profile: StudyProfile, columns: dict[str, np.ndarray]) -> dict[str, Any]:
    """Metrics of one run; keys absent from a scenario kind are ``None``.

    * ``force_error_rms_n`` / ``force_error_peak_n``: true contact force minus desired, in
      the hold phase ``[contact.ramp_end_s, contact.hold_end_s]``.
    * ``position_error_rms_m`` and ``attitude_error_rms_rad``: platform, once hovering
      (from ``flight.end_s``); attitude against the controller's desired attitude.
    * ``position_error_peak_m``: the platform's largest distance from its setpoint once
      hovering [m]; ``attitude_setpoint_step_peak_rad``: ``roll`` and ``pitch``, the largest
      change of the desired angle from one platform period to the next once hovering [rad]
      (a gain or phase hand-over that is not bumpless shows here as a step).
    * ``joint_error_rms_rad``, ``ee_error_rms_m``: arm, whole run (in task space the joint
      reference is the inverse kinematics of the task reference).
    * ``joint_torque_chatter_nm``: RMS of the step-to-step change of the joint torques
      (all joints, whole run); ``torque_step_rms_nm``: the same per joint, ``hold`` and
      ``run`` [N m] (a torque that flips every period shows here).
    * ``force_peak_n``: the largest true contact force of the whole run.
    * ``release``: with ``contact.release_end_s``, ``overshoot_n`` (the largest force
      above the desired one from ``hold_end_s``) and ``time_to_zero_s`` (from
      ``hold_end_s`` until the force stays below ``RELEASE_ZERO_N``).
    * ``diverged`` / ``diverged_at_s``: a non-finite sample, a run that stopped early
      (the law raised), a force error above ``DIVERGED_FORCE_ERROR_N`` or a platform
      position error above ``DIVERGED_POSITION_ERROR_M``; the time of the first.
    """
    sc = profile.scenario
    kind = sc.kind
    arm_prefix = "arm." if kind == "coupled" else ""
    plat_prefix = "platform." if kind == "coupled" else ""
    out: dict[str, Any] = {
        "scenario": sc.name,
        "seed": sc.seed,
        "force_error_rms_n": None,
        "force_error_peak_n": None,
        "position_error_rms_m": None,
        "attitude_error_rms_rad": None,
        "joint_error_rms_rad": None,
        "ee_error_rms_m": None,
        "joint_torque_chatter_nm": None,
        "torque_step_rms_nm": None,
        "force_peak_n": None,
        "position_error_peak_m": None,
        "attitude_setpoint_step_peak_rad": None,
        "release": None,
        "diverged": False,
        "diverged_at_s": None,
    }
    first_bad: list[float] = []
    if kind in ("arm", "coupled"):
        c = {k[len(arm_prefix):]: v for k, v in columns.items() if k.startswith(arm_prefix)}
        t = c["t"]
        hold = _window(t, sc.contact.ramp_end_s, sc.contact.hold_end_s)
        err = (c["force"] - c["force_d"])[hold]
        out["force_error_rms_n"] = _rms(err)
        out["force_error_peak_n"] = float(np.max(np.abs(err))) if err.size else math.nan
        out["joint_error_rms_rad"] = [_rms(c[f"q{i}"] - c[f"q{i}_d"]) for i in (1, 2, 3)]
        out["ee_error_rms_m"] = {"x": _rms(c["ee_x"] - c["ee_x_d"]), "z": _rms(c["ee_z"] - c["ee_z_d"])}
        tau = np.stack([c["tau1"], c["tau2"], c["tau3"]])
        steps = np.diff(tau, axis=1)
        out["joint_torque_chatter_nm"] = _rms(steps.ravel())
        out["torque_step_rms_nm"] = {
            "hold": [_rms(steps[i][hold[1:]]) for i in range(3)],
            "run": [_rms(steps[i]) for i in range(3)],
        }
        force = c["force"]
        out["force_peak_n"] = float(np.nanmax(force)) if force.size else math.nan
        if sc.contact.release_end_s is not None:
            out["release"] = _release(t, force, c["force_d"], sc.contact.hold_end_s)
        all_err = c["force"] - c["force_d"]
        bad = (~np.isfinite(all_err) | ~np.isfinite(tau).all(axis=0)
               | (np.abs(all_err) > DIVERGED_FORCE_ERROR_N))
        if bad.any():
            first_bad.append(float(t[np.argmax(bad)]))
        if t.size and t[-1] < sc.duration_s - 2.0 / profile.arm.rate_hz:
            first_bad.append(float(t[-1]))
    if kind in ("platform", "coupled"):
        assert sc.flight is not None
        c = {k[len(plat_prefix):]: v for k, v in columns.items() if k.startswith(plat_prefix)}
        hover = c["t"] >= sc.flight.end_s
        out["position_error_rms_m"] = {a: _rms((c[a] - c[f"{a}_d"])[hover]) for a in ("x", "y", "z")}
        att_err = {}
        for a in ("roll", "pitch", "yaw"):
            d = c[a] - c[f"{a}_d"]
            att_err[a] = _rms(((d + math.pi) % (2 * math.pi) - math.pi)[hover])
        out["attitude_error_rms_rad"] = att_err
        pos_err = np.sqrt(sum((c[a] - c[f"{a}_d"]) ** 2 for a in ("x", "y", "z")))
        hovering = pos_err[hover]
        out["position_error_peak_m"] = float(np.nanmax(hovering)) if hovering.size else math.nan
        out["attitude_setpoint_step_peak_rad"] = {
            a: float(np.nanmax(np.abs(np.diff(c[f"{a}_d"][hover])))) if hover.sum() > 1 else math.nan
            for a in ("roll", "pitch")
        }
        bad = ~np.isfinite(pos_err) | (pos_err > DIVERGED_POSITION_ERROR_M)
        if bad.any():
            first_bad.append(float(c["t"][np.argmax(bad)]))
        if c["t"].size and c["t"][-1] < sc.duration_s - 2.0 / profile.platform.rate_hz:
            first_bad.append(float(c["t"][-1]))
    if first_bad:
        out["diverged"] = True
        out["diverged_at_s"] = min(first_bad)
    return out


def _release(t: np.ndarray, force: np.ndarray, force_d: np.ndarray, hold_end_s: float) -> dict[str, float]:
    after = t >= hold_end_s - 1e-9
    if not after.any():
        return {"overshoot_n": math.nan, "time_to_zero_s": math.nan}
    over = force[after] - force_d[after]
    above = np.flatnonzero(force[after] > RELEASE_ZERO_N)
    tt = t[after]
    if above.size == 0:
        to_zero = 0.0
    elif above[-1] + 1 < tt.size:
        to_zero = float(tt[above[-1] + 1] - hold_end_s)
    else:
        to_zero = math.nan  # never back to zero in the run
    return {"overshoot_n": float(np.nanmax(over)), "time_to_zero_s": to_zero}
