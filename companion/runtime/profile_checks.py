"""Cross-checks of an app profile against the controllers and the simulated autopilot it
will build: run by whoever builds the app (``App``, ``companion --sim`` / ``run`` /
``check`` before anything is opened), not by the profile schema, so ``companion.profiles``
stays free of the control laws and the plant (docs/architecture.md).

* ``sim.autopilot_params``: every name is a parameter of ``sim.autopilot_model``
  (``companion.sim.autopilot_models.parameter_names``) and within its range, in the
  autopilot's own units (cdeg, cm/s, ...);
* in ``attitude`` output mode with a declared ``estimation.autopilot_attitude_tc_s``: the
  x/y loops' small-error slopes leave a gain margin of at least
  :data:`MIN_ATTITUDE_LAG_MARGIN` behind that attitude lag
  (``companion.control.platform_controller.attitude_lag_margin``).

A failure is a :class:`~companion.profiles.profile.ProfileError` naming the file, the field
and the allowed range (the CLI prints it and exits 2; nothing is armed).
"""

from __future__ import annotations

import math

from companion.control.platform_controller import attitude_lag_margin, axis_slopes
from companion.profiles.app_profile import AppProfile
from companion.profiles.profile import ProfileError
from companion.sim.autopilot_models import parameter_names
from companion.study.builders import reaching_gains, surface_gains

__all__ = ["MIN_ATTITUDE_LAG_MARGIN", "check_app_profile", "profile_problems"]

MIN_ATTITUDE_LAG_MARGIN = 2.0
"""Gain margin the x/y loops need behind the declared attitude lag (attitude_lag_margin)."""


def profile_problems(profile: AppProfile) -> list[str]:
    """The cross-check failures of ``profile``, one ``field: what, allowed`` line each."""
    problems: list[str] = []
    sim = profile.sim
    if sim is not None:
        allowed = parameter_names(sim.autopilot_model)
        for name, value in sim.autopilot_params.items():
            if name not in allowed:
                problems.append(
                    f"sim.autopilot_params.{name}: not a parameter of the {sim.autopilot_model} model "
                    f"(allowed: {', '.join(sorted(allowed)) or 'none for ideal'})")
                continue
            lo, hi = allowed[name]
            if not (math.isfinite(value) and lo <= value <= hi):
                problems.append(f"sim.autopilot_params.{name}: {value} out of range (allowed: {lo} .. {hi})")
    tc = profile.estimation.autopilot_attitude_tc_s
    if tc is not None and profile.platform.output_mode == "attitude":
        for name in ("x", "y"):
            axis = getattr(profile.platform, name)
            lam, kap = axis_slopes(surface_gains(axis.surface), reaching_gains(axis.reaching))
            margin = attitude_lag_margin(lam, kap, tc)
            if margin < MIN_ATTITUDE_LAG_MARGIN:
                problems.append(
                    f"platform.{name}: slopes lambda {lam:.3g} /s, kappa {kap:.3g} /s limit-cycle behind "
                    f"an attitude response of estimation.autopilot_attitude_tc_s = {tc:g} s (margin "
                    f"{margin:.2f}, allowed: >= {MIN_ATTITUDE_LAG_MARGIN}; "
                    "e.g. config/autopilot-attitude.yaml)")
    return problems


def check_app_profile(profile: AppProfile, source: str = "the profile") -> None:
    """Raise :class:`ProfileError` with every :func:`profile_problems` line, prefixed by
    ``source`` (the profile's file), when there is any."""
    problems = profile_problems(profile)
    if problems:
        raise ProfileError([f"{source}: {p}" for p in problems])
