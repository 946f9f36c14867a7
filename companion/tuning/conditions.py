"""The conditions a tuning trial or a campaign is flown under: a YAML file.

.. code-block:: yaml

    seeds: 1-4                      # or [1, 2, 7]; default: the profile's own seed
    conditions:                     # each flown with every seed
      - {name: soft-wall, plant.wall_stiffness_n_m: 1000.0}
      - {name: stiff-wall, plant.wall_stiffness_n_m: 100000.0, plant.tool_mass_kg: 0.2}
    grid:                           # and/or the product of these lists
      plant.arm_torque_disturbance_nm: [0.0, 0.05]

``conditions`` and ``grid`` combine as a product (each listed condition with each grid
point); with neither there is one condition, ``nominal``, with nothing changed. A run is
one condition with one seed (the target's seed key: ``scenario.seed`` or ``sim.seed``).

Every key must be a profile key of the target, and every condition a profile the schema
takes (the whole profile is validated with the condition's values): anything else is
refused with one line naming the file, the condition and the field.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.profiles.profile import ProfileError, load_yaml_tree
from companion.tuning.targets import Target, key_known, unknown_key_hint

MAX_RUNS = 1_000_000


@dataclass(frozen=True)
class Condition:
    name: str
    values: tuple[tuple[str, Any], ...]

    def as_dict(self) -> dict[str, Any]:
        return dict(self.values)


@dataclass(frozen=True)
class Run:
    """One flight: a condition with a seed."""

    condition: Condition
    seed: int
    seed_key: str

    @property
    def run_id(self) -> str:
        return f"{self.condition.name}/seed{self.seed}"

    @property
    def values(self) -> dict[str, Any]:
        return {**self.condition.as_dict(), self.seed_key: self.seed}


@dataclass(frozen=True)
class Conditions:
    source: str
    conditions: tuple[Condition, ...]
    seeds: tuple[int, ...]
    seed_key: str

    @property
    def runs(self) -> list[Run]:
        return [Run(c, s, self.seed_key) for c in self.conditions for s in self.seeds]

    def fingerprint(self) -> str:
        """Of the conditions' definitions (not the seeds: more seeds extend a campaign)."""
        text = json.dumps([[c.name, list(c.values)] for c in self.conditions], sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def describe(self) -> dict[str, Any]:
        return {"conditions": {c.name: c.as_dict() for c in self.conditions}, "seeds": list(self.seeds)}


_RANGE = re.compile(r"^\s*(\d+)\s*(?:-\s*(\d+))?\s*$")


def parse_seeds(spec: Any, where: str) -> tuple[int, ...]:
    """``1-64``, ``3``, ``1,2,5-8`` or a YAML list of integers >= 0."""
    items: list[Any]
    if isinstance(spec, int) and not isinstance(spec, bool):
        items = [spec]
    elif isinstance(spec, str):
        items = [p for p in spec.split(",") if p.strip()]
    elif isinstance(spec, list):
        items = spec
    else:
        raise ProfileError([f"{where}: a list of integers >= 0 or a range like 1-64, got {spec!r}"])
    seeds: list[int] = []
    for item in items:
        if isinstance(item, int) and not isinstance(item, bool):
            if item < 0:
                raise ProfileError([f"{where}: seeds are >= 0, got {item}"])
            seeds.append(item)
            continue
        m = _RANGE.match(str(item))
        if not m:
            raise ProfileError([f"{where}: '{item}' is not a seed or a range like 1-64"])
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        if hi < lo:
            raise ProfileError([f"{where}: empty range {lo}-{hi}"])
        if hi - lo >= MAX_RUNS:
            raise ProfileError([f"{where}: at most {MAX_RUNS} seeds"])
        seeds.extend(range(lo, hi + 1))
    if not seeds:
        raise ProfileError([f"{where}: at least one seed"])
    if len(set(seeds)) != len(seeds):
        raise ProfileError([f"{where}: a seed is listed twice"])
    return tuple(seeds)


def _check_keys(values: dict[str, Any], where: str, target: Target) -> None:
    for key in values:
        if key == target.seed_key:
            raise ProfileError([f"{where}.{key}: the seed is set by seeds: (or --seeds), not per condition"])
        if not key_known(target.model, key):
            raise ProfileError(
                [f"{where}.{key}: no such profile key ({unknown_key_hint(target.model, key)})"]
            )


def load_conditions(path: Path | None, target: Target, seeds: str | None = None) -> Conditions:
    """Read and validate a conditions file for ``target``; ``seeds`` (``--seeds``) replaces
    the file's. Without a file: one nominal condition.

    :raises ProfileError: one line naming the file, the condition and the field.
    """
    if path is None:
        tree: dict[str, Any] = {}
        src = "--conditions"
    else:
        if not path.exists():
            raise ProfileError([f"--conditions: no such file '{path}'"])
        tree = load_yaml_tree(path)
        src = str(path)
    extra = sorted(set(tree) - {"seeds", "conditions", "grid"})
    if extra:
        raise ProfileError([f"{src}: {extra[0]}: unknown field (allowed: seeds, conditions, grid)"])
    if seeds is not None:
        seed_list = parse_seeds(seeds, "--seeds")
    elif "seeds" in tree:
        seed_list = parse_seeds(tree["seeds"], f"{src}: seeds")
    else:
        seed_list = (target.base_seed(),)
    listed: list[tuple[str, dict[str, Any]]] = []
    raw = tree.get("conditions")
    if raw is not None:
        if not isinstance(raw, list) or not raw:
            raise ProfileError([f"{src}: conditions: a non-empty list of mappings of dotted profile keys"])
        for i, item in enumerate(raw):
            where = f"{src}: conditions.{i}"
            if not isinstance(item, dict):
                raise ProfileError([f"{where}: a mapping of dotted profile keys to values"])
            item = dict(item)
            name = item.pop("name", None)
            if name is not None and (not isinstance(name, str) or not name or "/" in name):
                raise ProfileError([f"{where}.name: a non-empty text without '/', got {name!r}"])
            _check_keys(item, where, target)
            listed.append((name or f"c{i}", item))
    grid = tree.get("grid")
    points: list[dict[str, Any]] = [{}]
    if grid is not None:
        if not isinstance(grid, dict) or not grid:
            raise ProfileError([f"{src}: grid: a mapping of dotted profile keys to lists of values"])
        for key, values in grid.items():
            if not isinstance(values, list) or not values:
                raise ProfileError([f"{src}: grid.{key}: a non-empty list of values"])
        _check_keys(dict(grid), f"{src}: grid", target)
        keys = list(grid)
        points = [
            dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(grid[k] for k in keys))
        ]
    base = listed or [("nominal" if grid is None else "", {})]
    conditions: list[Condition] = []
    for name, values in base:
        for point in points:
            overlap = sorted(set(values) & set(point))
            if overlap:
                raise ProfileError([f"{src}: grid.{overlap[0]}: also set by condition '{name}'"])
            label = name or ""
            if point:
                suffix = ",".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in point.items())
                label = f"{label}:{suffix}" if label else suffix
            conditions.append(Condition(label.replace("/", "_"), tuple({**values, **point}.items())))
    names = [c.name for c in conditions]
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup is not None:
        raise ProfileError([f"{src}: conditions: the name '{dup}' is used twice"])
    if len(conditions) * len(seed_list) > MAX_RUNS:
        raise ProfileError([f"{src}: more than {MAX_RUNS} runs"])
    for i, cond in enumerate(conditions):  # each one a profile the schema takes
        target.build(
            {**cond.as_dict(), target.seed_key: seed_list[0]},
            source=f"{src}: condition {cond.name}" if path is not None or i else src,
        )
    return Conditions(src, tuple(conditions), seed_list, target.seed_key)


def check_disjoint(conditions: Conditions, keys: Sequence[str]) -> None:
    """A condition must not set a key the search tunes."""
    for cond in conditions.conditions:
        for key, _ in cond.values:
            if key in keys:
                raise ProfileError(
                    [
                        f"{conditions.source}: condition {cond.name}: {key} is a search-space "
                        "parameter; a condition cannot set it"
                    ]
                )
