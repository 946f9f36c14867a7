"""What a tuning trial or a campaign run flies, and the figures one run is scored by.

A target is a study scenario (``scenario:NAME`` or a scenario YAML file, run by
:func:`companion.study.runner.run_study`) or an app mission (``mission:NAME`` or a mission
file, flown by :func:`companion.runtime.app.run_app` in-process at ``--speed inf`` on an app profile,
by default ``config/app/sim.yaml``). A bare name is looked up among both.

Values are set by dotted profile key (the ``--set`` paths) on the raw profile tree, then the
whole profile is validated, so a value the schema refuses is refused with its field.

Metrics of one run (all lower is better):

* ``force_error_n``: RMS of the true contact force minus the desired force in the hold
  (scenario: ``[contact.ramp_end_s, contact.hold_end_s]``; app: the mission's hold
  segments, ``summary.json``'s ``true_force_error_rms_n``) [N];
* ``torque_step_nm``: RMS of the step-to-step change of the three joint torques (scenario:
  the whole run; app: while a contact force is commanded), the chatter a servo sees [N m];
* ``position_error_m``: RMS of the platform's position error, norm over x, y, z (scenario:
  from ``flight.end_s``; app: while a contact force is commanded) [m].

A run that diverges (a non-finite metric) or an app mission that does not complete scores
:data:`PENALTY` on every metric (and says why in ``failed``), so the search learns to stay
away from it rather than losing the trial.
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel

from companion.profiles.profile import (
    ProfileError,
    StudyProfile,
    _deep_merge,
    _field_at,
    _nearby_keys,
    apply_overrides,
    load_yaml_tree,
    scenario_names,
    scenario_path,
    validate_tree,
)

METRICS: dict[str, str] = {
    "force_error_n": "hold-phase force error RMS [N]",
    "torque_step_nm": "joint torque step RMS [N m]",
    "position_error_m": "platform position error RMS [m]",
}
# what a diverged run or an aborted mission scores: well above any working run's figure
PENALTY: dict[str, float] = {"force_error_n": 10.0, "torque_step_nm": 10.0, "position_error_m": 1.0}


def _mission_dir() -> Path:
    from companion.mission.phases import MISSION_DIR

    return Path(MISSION_DIR)


def mission_names() -> list[str]:
    return sorted(p.stem for p in _mission_dir().glob("*.yaml"))


def key_known(model: type[BaseModel], key: str) -> bool:
    return _field_at(model, key) is not None


def unknown_key_hint(model: type[BaseModel], key: str) -> str:
    return _nearby_keys(model, key)


def set_value(tree: dict[str, Any], key: str, value: Any) -> None:
    """Set ``key`` (dotted; list items by index) in a raw profile tree, creating sections."""
    node: Any = tree
    parts = key.split(".")
    for part in parts[:-1]:
        if isinstance(node, list) and part.isdigit():
            node = node[int(part)]
            continue
        child = node.get(part)
        if not isinstance(child, dict | list):
            child = {}
            node[part] = child
        node = child
    last = parts[-1]
    if isinstance(node, list) and last.isdigit():
        node[int(last)] = value
    else:
        node[last] = value


@dataclass(frozen=True)
class Target:
    """A scenario or a mission with its base profile and ``--set`` overrides (picklable: it
    crosses to Dask workers and tuning worker processes)."""

    kind: str  # "scenario" | "app"
    name: str  # scenario name or file; mission name or file
    profile: str | None = None  # app profile file (None: config/app/sim.yaml)
    overrides: tuple[str, ...] = ()
    overlays: tuple[str, ...] = ()  # YAML trees merged on the profile, in order (a tune's best.yaml)
    _kind_cache: dict[str, str] = field(default_factory=dict, compare=False, repr=False)

    @property
    def model(self) -> type[BaseModel]:
        if self.kind == "scenario":
            return StudyProfile
        from companion.profiles.app_profile import AppProfile

        return AppProfile

    @property
    def seed_key(self) -> str:
        return "scenario.seed" if self.kind == "scenario" else "sim.seed"

    @property
    def label(self) -> str:
        return f"{'scenario' if self.kind == 'scenario' else 'mission'}:{self.name}"

    def profile_file(self) -> Path:
        if self.kind == "scenario":
            return scenario_path(self.name)
        from companion.profiles.app_profile import DEFAULT_SIM_PROFILE

        path = Path(self.profile) if self.profile else DEFAULT_SIM_PROFILE
        if not path.exists():
            raise ProfileError([f"--profile: no such file '{path}'"])
        return path

    def base_tree(self) -> dict[str, Any]:
        """The raw profile tree with the base overrides applied (not validated)."""
        tree = load_yaml_tree(self.profile_file())
        for overlay in self.overlays:
            if not Path(overlay).exists():
                raise ProfileError([f"--overlay: no such file '{overlay}'"])
            tree = _deep_merge(tree, load_yaml_tree(Path(overlay)))
        return apply_overrides(tree, list(self.overrides), self.model)

    def build(self, values: Mapping[str, Any], source: str | None = None) -> Any:
        """The validated profile with ``values`` (dotted key -> value) set on top."""
        tree = self.base_tree()
        for key, value in values.items():
            if not key_known(self.model, key):
                raise ProfileError(
                    [f"{source or 'values'}: {key}: no such key ({unknown_key_hint(self.model, key)})"]
                )
            set_value(tree, key, value)
        return validate_tree(tree, source or str(self.profile_file()), self.model)

    def base_seed(self) -> int:
        profile = self.build({})
        return int(profile.scenario.seed if self.kind == "scenario" else profile.sim.seed)

    def check(self) -> None:
        """Raise ProfileError if the target itself (profile, overrides, mission) is unusable."""
        self.build({})
        if self.kind == "app":
            from companion.mission.phases import load_mission

            load_mission(self.name)

    def metric_names(self) -> list[str]:
        """The metrics this target has (an arm scenario has no platform, a platform none of the arm)."""
        if self.kind == "app":
            return list(METRICS)
        cached = self._kind_cache.get("kind")
        if cached is None:
            cached = str(self.build({}).scenario.kind)
            self._kind_cache["kind"] = cached
        return {
            "arm": ["force_error_n", "torque_step_nm"],
            "platform": ["position_error_m"],
        }.get(cached, list(METRICS))

    def run(self, values: Mapping[str, Any]) -> dict[str, Any]:
        """Fly once with ``values`` set; the metrics (see the module docstring), ``failed``
        (empty or why the run scored the penalty) and ``wall_time_s``."""
        started = time.perf_counter()
        profile = self.build(values)
        raw = self._run_scenario(profile) if self.kind == "scenario" else self._run_app(profile)
        names = self.metric_names()
        out: dict[str, Any] = {}
        failed = str(raw.pop("failed", ""))
        for name in names:
            value = raw.get(name)
            if value is None or not math.isfinite(value):
                failed = failed or f"{name} not finite"
        for name in names:
            value = raw.get(name)
            out[name] = PENALTY[name] if failed or value is None else float(value)
        out["failed"] = failed
        out["wall_time_s"] = time.perf_counter() - started
        return out

    @staticmethod
    def _run_scenario(profile: StudyProfile) -> dict[str, Any]:
        from companion.study.runner import run_study

        try:
            m = run_study(profile).metrics
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as err:  # a diverged plant
            return {"failed": f"{type(err).__name__}: {err}"}
        pos = m.get("position_error_rms_m")
        return {
            "force_error_n": m.get("force_error_rms_n"),
            "torque_step_nm": m.get("joint_torque_chatter_nm"),
            "position_error_m": None if pos is None else math.sqrt(sum(v * v for v in pos.values())),
        }

    def _run_app(self, profile: Any) -> dict[str, Any]:
        from companion.flightlog.recorder import read_log
        from companion.mission.phases import load_mission
        from companion.runtime.app import AppOptions, run_app

        mission = load_mission(self.name)
        with tempfile.TemporaryDirectory(prefix="companion-tune-") as tmp:
            summary = run_app(profile, mission, AppOptions(speed=math.inf, status=False, out_dir=Path(tmp)))
            log = read_log(Path(tmp) / "flight.mcap")
        out = app_log_metrics(log)
        out["force_error_n"] = summary.get("true_force_error_rms_n", summary.get("force_error_rms_n"))
        if not summary.get("mission_complete"):
            out["failed"] = f"mission aborted: {summary.get('aborted_reason') or 'incomplete'}"
        return out


def _rms(values: np.ndarray) -> float | None:
    values = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(values * values))) if values.size else None


def app_log_metrics(log: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, Any]:
    """Torque step and platform position error RMS of a flight log, while a contact force
    is commanded (``/arm`` ``force_sp_n > 0``)."""
    arm = log.get("/arm")
    plat = log.get("/platform")
    out: dict[str, Any] = {"torque_step_nm": None, "position_error_m": None}
    if arm is None or not len(arm.get("t_s", ())):
        return out
    pressing = np.asarray(arm["force_sp_n"], dtype=float) > 0.0
    if not pressing.any():
        return out
    tau = np.stack([np.asarray(arm[f"tau{i}"], dtype=float)[pressing] for i in (1, 2, 3)])
    out["torque_step_nm"] = _rms(np.diff(tau, axis=1).ravel())
    t_arm = np.asarray(arm["t_s"], dtype=float)[pressing]
    if plat is not None and len(plat.get("t_s", ())):
        t = np.asarray(plat["t_s"], dtype=float)
        window = (t >= t_arm[0]) & (t <= t_arm[-1])
        err = np.sqrt(
            sum(
                (np.asarray(plat[a], dtype=float) - np.asarray(plat[f"{a}_sp"], dtype=float)) ** 2
                for a in ("x", "y", "z")
            )
        )
        out["position_error_m"] = _rms(err[window])
    return out


def resolve_target(
    text: str, profile: str | None = None, overrides: Sequence[str] = (), overlays: Sequence[str] = ()
) -> Target:
    """``scenario:NAME|FILE``, ``mission:NAME|FILE`` or a bare name found among both.

    :raises ProfileError: unknown, ambiguous, or a profile/override the schema refuses.
    """
    prefix, sep, rest = text.partition(":")
    if sep and prefix in ("scenario", "mission"):
        kind, name = ("scenario" if prefix == "scenario" else "app"), rest
    else:
        name = text
        is_scenario = name in scenario_names() or (
            Path(name).suffix in (".yaml", ".yml")
            and Path(name).exists()
            and _looks_like_scenario(Path(name))
        )
        is_mission = name in mission_names() or (
            Path(name).suffix in (".yaml", ".yml") and Path(name).exists() and not is_scenario
        )
        if is_scenario == is_mission:
            raise ProfileError(
                [
                    f"TARGET: '{text}' is {'both' if is_scenario else 'neither'} a scenario "
                    f"({', '.join(scenario_names())}) {'and' if is_scenario else 'nor'} a mission "
                    f"({', '.join(mission_names())}); write scenario:NAME or mission:NAME"
                ]
            )
        kind = "scenario" if is_scenario else "app"
    if kind == "scenario" and profile is not None:
        raise ProfileError(["--profile: goes with a mission target (a scenario is its own profile)"])
    target = Target(kind, name, profile, tuple(overrides), tuple(overlays))
    target.check()
    return target


def _looks_like_scenario(path: Path) -> bool:
    try:
        return "scenario" in load_yaml_tree(path)
    except ProfileError:
        return False
