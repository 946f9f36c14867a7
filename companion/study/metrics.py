"""Metrics of a study run (the figures the paper reports, and the ones users need)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from companion.profiles.profile import StudyProfile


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
    * ``joint_error_rms_rad``, ``ee_error_rms_m``: arm, whole run (in task space the joint
      reference is the inverse kinematics of the task reference).
    * ``joint_torque_chatter_nm``: RMS of the step-to-step change of the joint torques.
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
    }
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
        out["joint_torque_chatter_nm"] = _rms(np.diff(tau, axis=1).ravel())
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
    return out
