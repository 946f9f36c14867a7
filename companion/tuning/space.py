"""The search space of ``companion tune``: a YAML file of ranges over dotted profile keys.

.. code-block:: yaml

    parameters:
      arm.impedance.damping_n_s_m: {low: 50.0, high: 800.0, log: true}
      arm.task_x.reaching.alpha2: {low: 1.0, high: 200.0, log: true}
      arm.joint1.surface.mu1: {low: 1, high: 3, step: 2}      # an int field: integers
      app.controller: {choices: [rbfnn, ngftsmc]}

A float field gets a float range (``log: true`` samples the logarithm uniformly, ``step``
a grid), an int field an integer range, a bool or one-of field ``choices``. The file is
refused, with one line naming the file and the parameter, when a key is not a profile key
of the target, a range is empty (``low >= high``), a log range does not stay above 0, or
either bound is a value the profile schema refuses there (its range, and the cross-field
rules such as ``mu1 < nu1`` with the other values of the profile).
"""

from __future__ import annotations

import math
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin

from companion.profiles.profile import ProfileError, _field_at, load_yaml_tree
from companion.tuning.targets import Target, key_known, unknown_key_hint

_SPEC_KEYS = {"low", "high", "log", "step", "choices"}


@dataclass(frozen=True)
class Parameter:
    key: str
    kind: str  # "float" | "int" | "categorical"
    low: float | None = None
    high: float | None = None
    log: bool = False
    step: float | None = None
    choices: tuple[Any, ...] = ()

    def suggest(self, trial: Any) -> Any:
        if self.kind == "categorical":
            return trial.suggest_categorical(self.key, list(self.choices))
        if self.kind == "int":
            assert self.low is not None and self.high is not None
            return trial.suggest_int(
                self.key, int(self.low), int(self.high), step=int(self.step or 1), log=self.log
            )
        assert self.low is not None and self.high is not None
        return trial.suggest_float(self.key, self.low, self.high, log=self.log, step=self.step)

    def describe(self) -> dict[str, Any]:
        if self.kind == "categorical":
            return {"choices": list(self.choices)}
        out: dict[str, Any] = {"low": self.low, "high": self.high}
        if self.log:
            out["log"] = True
        if self.step is not None:
            out["step"] = self.step
        return out


@dataclass(frozen=True)
class SearchSpace:
    source: str
    parameters: tuple[Parameter, ...]

    def suggest(self, trial: Any) -> dict[str, Any]:
        return {p.key: p.suggest(trial) for p in self.parameters}

    @property
    def keys(self) -> list[str]:
        return [p.key for p in self.parameters]

    def describe(self) -> dict[str, Any]:
        return {p.key: p.describe() for p in self.parameters}


def _field_kind(target: Target, key: str) -> str:
    """float, int or categorical, from the profile field's annotation."""
    if key.rsplit(".", 1)[-1].isdigit():
        return "float"  # an item of a vector field
    info = _field_at(target.model, key)
    assert info is not None
    members = [info.annotation]
    if get_origin(info.annotation) in (Union, types.UnionType):
        members = [a for a in get_args(info.annotation) if a is not type(None)]
    ann = members[0] if len(members) == 1 else None
    if ann is bool or get_origin(ann) is Literal:
        return "categorical"
    if ann is int:
        return "int"
    if ann is float:
        return "float"
    return "other"


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def load_space(path: Path, target: Target) -> SearchSpace:
    """Read and validate a search space file for ``target`` (see the module docstring).

    :raises ProfileError: one line per problem, ``FILE: parameters.KEY: PROBLEM``.
    """
    src = str(path)
    if not path.exists():
        raise ProfileError([f"--space: no such file '{path}'"])
    tree = load_yaml_tree(path)
    extra = sorted(set(tree) - {"parameters"})
    if extra:
        raise ProfileError([f"{src}: {extra[0]}: unknown field (allowed: parameters)"])
    params = tree.get("parameters")
    if not isinstance(params, dict) or not params:
        raise ProfileError([f"{src}: parameters: a mapping of at least one dotted profile key to a range"])
    out: list[Parameter] = []
    for key, spec in params.items():
        where = f"{src}: parameters.{key}"
        key = str(key)
        if not key_known(target.model, key):
            raise ProfileError([f"{where}: no such profile key ({unknown_key_hint(target.model, key)})"])
        if not isinstance(spec, dict):
            raise ProfileError([f"{where}: a mapping {{low, high[, log, step]}} or {{choices}}"])
        unknown = sorted(set(spec) - _SPEC_KEYS)
        if unknown:
            raise ProfileError(
                [f"{where}.{unknown[0]}: unknown field (allowed: {', '.join(sorted(_SPEC_KEYS))})"]
            )
        kind = _field_kind(target, key)
        if "choices" in spec:
            choices = spec["choices"]
            if set(spec) != {"choices"}:
                raise ProfileError([f"{where}: choices goes alone (no low/high/log/step)"])
            if not isinstance(choices, list) or not choices:
                raise ProfileError([f"{where}.choices: a non-empty list"])
            param = Parameter(key, "categorical", choices=tuple(choices))
            corners: list[tuple[str, Any]] = [(f"choices.{i}", c) for i, c in enumerate(choices)]
        else:
            if kind == "categorical":
                raise ProfileError([f"{where}: a bool or one-of field: give choices: [...]"])
            if kind == "other":
                raise ProfileError(
                    [f"{where}: not a number field; give its items (KEY.0, KEY.1, ...) or choices"]
                )
            low, high = spec.get("low"), spec.get("high")
            for name, value in (("low", low), ("high", high)):
                if not _number(value):
                    raise ProfileError([f"{where}.{name}: a finite number is required, got {value!r}"])
            assert low is not None and high is not None
            if not low < high:
                raise ProfileError([f"{where}: empty range: low {low} must be below high {high}"])
            log = spec.get("log", False)
            if not isinstance(log, bool):
                raise ProfileError([f"{where}.log: true or false, got {log!r}"])
            step = spec.get("step")
            if step is not None and (not _number(step) or step <= 0 or step > high - low):
                raise ProfileError([f"{where}.step: a number in (0, high - low], got {step!r}"])
            if log and step is not None:
                raise ProfileError([f"{where}: log and step do not go together"])
            if log and low <= 0:
                raise ProfileError([f"{where}.low: a log range needs low > 0, got {low}"])
            if kind == "int":
                for name, value in (("low", low), ("high", high), ("step", step)):
                    if value is not None and float(value) != int(value):
                        raise ProfileError([f"{where}.{name}: an integer field: an integer, got {value!r}"])
                low, high = int(low), int(high)
            param = Parameter(
                key,
                kind,
                float(low) if kind == "float" else low,
                float(high) if kind == "float" else high,
                log,
                None if step is None else float(step),
            )
            corners = [("low", low), ("high", high)]
        for name, value in corners:  # every bound must be a value the profile takes there
            target.build({key: value}, source=f"{where}.{name}")
        out.append(param)
    return SearchSpace(src, tuple(out))
