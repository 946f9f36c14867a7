"""YAML profiles mutated field by field (issue 5, item 4): every bad value is refused with the
file, the dotted field path and, for a value out of range, the allowed range.

For the app profiles (``config/app/sim.yaml`` and ``config/app/onboard-example.yaml``), a
mission (``config/missions/everything.yaml``) and a study scenario
(``config/scenarios/paper-arm.yaml``), the validated model is walked field by field --
nested sections, list items (servos, phases, force segments) and tuple items included, and
fields left at their default too -- and each leaf is mutated in turn:

* ``type``: a value of the wrong type;
* ``below`` / ``above``: just outside a ``ge``/``gt``/``le``/``lt`` bound;
* ``nan`` / ``inf`` / ``-inf`` for floats (refused everywhere, except +-inf where a field
  documents inf as "no bound");
* ``extra``: an unknown key next to it;
* ``delete``: the key removed, where it is required.

Each mutated tree is validated by the loaders' own ``validate_tree`` with the file's name;
every ``SAMPLE``-th mutation (all of them under ``-m fuzz``) is also written to a YAML file
and loaded by the real loader, and a few go through ``companion.cli.main`` (exit status 2,
one line, no output folder, nothing run).
"""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import pytest
import yaml
from pydantic import BaseModel
from pydantic.fields import FieldInfo

from companion.profiles.profile import (
    CONFIG_DIR,
    ProfileError,
    StudyProfile,
    load_study_profile,
    load_yaml_tree,
)

#: Every SAMPLE-th mutation also goes through a YAML file and the real loader.
SAMPLE = int(os.environ.get("FUZZ_PROFILE_SAMPLE", "100"))
# libyaml's emitter when PyYAML has it (the same YAML, about 10x faster)
SAFE_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


# ============================================================================ the walk
@dataclass(frozen=True)
class Leaf:
    """One settable value: its path in the YAML tree, its field and annotation."""

    path: tuple[str | int, ...]
    info: FieldInfo
    annotation: Any  # the leaf's own annotation (the item's for a tuple/list item)
    value: Any
    required: bool  # the key must be present (a required field of its section)
    tag: bool = False  # the discriminator of a tagged union (backend, type, kind)

    @property
    def dotted(self) -> str:
        return ".".join(str(p) for p in self.path)


def _unwrap(annotation: Any) -> tuple[Any, list[Any]]:
    """(type, constraints) of ``Annotated[type, ...]``."""
    metadata: list[Any] = []
    while get_origin(annotation) is Annotated:
        args = get_args(annotation)
        annotation = args[0]
        for meta in args[1:]:
            metadata += list(getattr(meta, "metadata", [meta]))
    return annotation, metadata


def _members(annotation: Any) -> list[Any]:
    annotation, _ = _unwrap(annotation)
    if get_origin(annotation) is Union or type(annotation).__name__ == "UnionType":
        return [_unwrap(a)[0] for a in get_args(annotation)]
    return [annotation]


def _discriminator(annotation: Any) -> str | None:
    """The tag field of ``Annotated[A | B, Field(discriminator=...)]``, else None."""
    for meta in get_args(annotation)[1:] if get_origin(annotation) is Annotated else ():
        tag = getattr(meta, "discriminator", None)
        if isinstance(tag, str):
            return tag
    return None


def walk(model: BaseModel, path: tuple[str | int, ...] = (), tag: str | None = None) -> Iterator[Leaf]:
    """Every leaf of a validated model, in file order (``tag``: the model's union tag field)."""
    for name, info in type(model).model_fields.items():
        value = getattr(model, name)
        p = (*path, name)
        if isinstance(value, BaseModel):
            yield Leaf(p, info, info.annotation, value, info.is_required())
            disc = info.discriminator if isinstance(info.discriminator, str) else None
            yield from walk(value, p, disc)
        elif isinstance(value, list | tuple):
            yield Leaf(p, info, info.annotation, value, info.is_required())
            container = next(m for m in _members(info.annotation) if get_origin(m) in (list, tuple))
            args = get_args(container)
            for i, item in enumerate(value):
                item_ann = args[0] if get_origin(container) is list or args[-1] is Ellipsis else args[i]
                if isinstance(item, BaseModel):
                    yield from walk(item, (*p, i), _discriminator(item_ann))
                else:
                    yield Leaf((*p, i), info, item_ann, item, True)
        else:
            yield Leaf(p, info, info.annotation, value, info.is_required(), tag=name == tag)


# ============================================================================ mutations
@dataclass(frozen=True)
class Mutation:
    leaf: Leaf
    kind: str
    value: Any = None
    bound: str | None = None  # the range text the error must show ("<= 0.5")
    accept: bool = False  # the mutated value is valid (inf where inf means "no bound")

    @property
    def label(self) -> str:
        return f"{self.leaf.dotted}:{self.kind}"


def _base_type(leaf: Leaf) -> tuple[Any, list[Any]]:
    """The leaf's scalar type (None stripped from an Optional) and its constraints."""
    ann, meta = _unwrap(leaf.annotation)
    if leaf.annotation is leaf.info.annotation:
        meta = meta + list(leaf.info.metadata)
    members = [m for m in _members(ann) if m is not type(None)]
    return (members[0] if len(members) == 1 else ann), meta


def mutations(leaf: Leaf) -> Iterator[Mutation]:
    base, meta = _base_type(leaf)
    is_section = isinstance(leaf.value, BaseModel) or (
        isinstance(base, type) and issubclass(base, BaseModel)
    )
    is_tag = leaf.tag
    # wrong type
    if base is bool:
        yield Mutation(leaf, "type", "maybe")
    elif base in (int, float) or get_origin(base) is Literal:
        yield Mutation(leaf, "type", "not-a-number" if base in (int, float) else "no-such-choice")
    elif base is str:
        yield Mutation(leaf, "type", {"not": "a string"})
    elif is_section or get_origin(base) in (list, tuple):
        yield Mutation(leaf, "type", "not-a-section" if is_section else 12345)
    # out of range, both sides
    if base in (int, float) and not isinstance(leaf.value, bool):
        step = 1 if base is int else None
        for m in meta:
            for attr, sym, sign in (("ge", ">=", -1), ("gt", ">", 0), ("le", "<=", 1), ("lt", "<", 0)):
                bound = getattr(m, attr, None)
                if bound is None:
                    continue
                delta = step if step is not None else max(1.0, abs(float(bound))) * 1e-3
                value = bound + sign * delta
                kind = "below" if attr in ("ge", "gt") else "above"
                yield Mutation(leaf, kind, int(value) if base is int else float(value), f"{sym} {bound}")
    # non-finite floats
    if base is float:
        yield Mutation(leaf, "nan", math.nan)
        allows_inf = "inf = none" in (leaf.info.description or "")  # documented "no bound"
        yield Mutation(leaf, "inf", math.inf, accept=allows_inf)
        yield Mutation(leaf, "-inf", -math.inf)  # every inf-allowing field is also > 0
    # an unknown key next to it, and the key deleted
    if isinstance(leaf.path[-1], str):
        yield Mutation(leaf, "extra", 1)
        if leaf.required and not is_tag:
            yield Mutation(leaf, "delete")
        if is_tag:
            yield Mutation(leaf, "delete")  # the union cannot tell which section this is


def _node(tree: Any, path: tuple[str | int, ...]) -> Any:
    for part in path:
        tree = tree[part]
    return tree


def apply(tree: dict[str, Any], dump: dict[str, Any], m: Mutation) -> tuple[dict[str, Any], str]:
    """The mutated tree and the dotted path the error must name.

    ``dump``: the validated model as Python values, to write out a section or tuple that the
    file leaves at its default before a value inside it is changed.
    """
    # copied along the mutated path only (the rest is shared with ``tree``, which the
    # validators never change: checked once per subject in fuzz_subject)
    out = dict(tree)
    *parents, last = m.leaf.path
    node: Any = out
    for depth, part in enumerate(parents):
        if isinstance(part, str) and part not in node:
            default = copy.deepcopy(_node(dump, tuple(parents[: depth + 1])))
            node[part] = list(default) if isinstance(default, tuple) else default
        else:
            child = node[part]
            node[part] = dict(child) if isinstance(child, dict) else list(child) \
                if isinstance(child, (list, tuple)) else child
        node = node[part]
    if m.kind == "extra":
        key = f"{last}_typo"
        node[key] = m.value
        return out, ".".join(str(p) for p in (*parents, key))
    if m.kind == "delete":
        node.pop(last, None)
        return out, m.leaf.dotted
    node[last] = m.value
    return out, m.leaf.dotted


# ============================================================================ the profiles
@dataclass(frozen=True)
class Subject:
    """One shipped profile and how to load it."""

    name: str
    tree: Callable[[Path], dict[str, Any]]  # the merged YAML tree (tmp dir for rewritten files)
    validate: Callable[[dict[str, Any], str], Any]  # validate_tree with the loader's model
    load_file: Callable[[Path], Any]  # the real loader


def _app_subject(file: str) -> Subject:
    from companion.profiles.app_profile import AppProfile, load_app_profile
    from companion.profiles.profile import validate_tree

    def tree(tmp: Path) -> dict[str, Any]:
        shipped = CONFIG_DIR / "app" / file
        text = shipped.read_text()
        if "/opt/companion/config" not in text:
            return load_yaml_tree(shipped)
        path = tmp / file  # the onboard example includes /opt/companion/config/... (installed)
        path.write_text(text.replace("/opt/companion/config", str(CONFIG_DIR)))
        return load_yaml_tree(path)

    return Subject(file, tree, lambda t, src: validate_tree(t, src, AppProfile), load_app_profile)


def _mission_subject() -> Subject:
    from companion.mission.phases import Mission, check_order, load_mission
    from companion.profiles.profile import validate_tree

    def validate(t: dict[str, Any], src: str) -> Any:
        mission = validate_tree(t, src, Mission)
        check_order(mission, src)
        return mission

    def tree(_tmp: Path) -> dict[str, Any]:
        return load_yaml_tree(CONFIG_DIR / "missions" / "everything.yaml")

    return Subject("everything.yaml", tree, validate, lambda p: load_mission(str(p)))


def _study_subject() -> Subject:
    from companion.profiles.profile import validate_tree

    def tree(_tmp: Path) -> dict[str, Any]:
        return load_yaml_tree(CONFIG_DIR / "scenarios" / "paper-arm.yaml")

    return Subject("paper-arm.yaml", tree, lambda t, src: validate_tree(t, src, StudyProfile),
                   lambda p: load_study_profile(str(p)))


SUBJECTS = {
    "sim.yaml": lambda: _app_subject("sim.yaml"),
    "onboard-example.yaml": lambda: _app_subject("onboard-example.yaml"),
    "everything.yaml": _mission_subject,
    "paper-arm.yaml": _study_subject,
}


def check_refusal(problems: list[str], source: str, dotted: str, m: Mutation) -> str | None:
    """None if one problem line names the file and the path (and the bound), else why not."""
    lines = [p for p in problems if p.startswith(f"{source}: ")]
    if not lines:
        return f"no line names the file {source}: {problems}"
    named = [p for p in lines if p.startswith(f"{source}: {dotted}:") or p.startswith(f"{source}: {dotted} ")]
    if not named:
        return f"no line names {dotted}: {problems}"
    if m.bound is not None and not any(m.bound in p for p in named):
        return f"the range '{m.bound}' is missing: {named}"
    return None


def fuzz_subject(key: str, tmp_path: Path, sample: int) -> dict[str, Any]:
    """Mutate every leaf of one profile; return the figures and the failures."""
    subject = SUBJECTS[key]()
    tree = subject.tree(tmp_path)
    source = str(tmp_path / f"mutated-{subject.name}")
    model = subject.validate(tree, source)  # the shipped profile is valid
    dump = model.model_dump()
    leaves = list(walk(model))
    pristine = copy.deepcopy(tree)
    failures: list[str] = []
    tried = 0
    fields = set()
    for leaf in leaves:
        for m in mutations(leaf):
            tried += 1
            fields.add(leaf.dotted)
            bad, dotted = apply(tree, dump, m)
            try:
                subject.validate(bad, source)
            except ProfileError as err:
                if m.accept:
                    failures.append(f"{m.label}: a valid value was refused: {err}")
                elif (why := check_refusal(err.problems, source, dotted, m)) is not None:
                    failures.append(f"{m.label}: {why}")
            else:
                if not m.accept:
                    failures.append(f"{m.label}: {m.value!r} was accepted")
                continue
            if tried % sample == 0 and not m.accept:  # the same through a real file
                path = Path(source)
                path.write_text(yaml.dump(bad, Dumper=SAFE_DUMPER, sort_keys=False))
                try:
                    subject.load_file(path)
                except ProfileError as err:
                    if (why := check_refusal(err.problems, str(path), dotted, m)) is not None:
                        failures.append(f"{m.label} (file): {why}")
                else:
                    failures.append(f"{m.label} (file): accepted")
    if tree != pristine:
        failures.append("a validator changed the tree it was given")
    return {"fields": len(fields), "mutations": tried, "failures": failures}


@pytest.mark.parametrize("key", list(SUBJECTS))
def test_every_mutated_field_is_refused_naming_file_field_and_range(
    key: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    figures = fuzz_subject(key, tmp_path, SAMPLE)
    with capsys.disabled():
        print(f"\n{key}: {figures['fields']} fields mutated, {figures['mutations']} mutations, "
              f"{len(figures['failures'])} failures")
    assert figures["fields"] > 20
    assert not figures["failures"], "\n".join(figures["failures"][:40])


@pytest.mark.fuzz
@pytest.mark.parametrize("key", list(SUBJECTS))
def test_long_every_mutation_through_a_real_file(key: str, tmp_path: Path) -> None:
    figures = fuzz_subject(key, tmp_path, 1)
    assert not figures["failures"], "\n".join(figures["failures"][:40])


def test_the_walk_reaches_list_items_nested_sections_and_defaults() -> None:
    from companion.mission.phases import Mission

    mission = Mission.model_validate(load_yaml_tree(CONFIG_DIR / "missions" / "everything.yaml"))
    paths = {leaf.dotted for leaf in walk(mission)}
    assert {"phases.6.profile.1.amplitude_n", "phases.3.position_m.2", "phases.0.on_timeout"} <= paths
    assert "phases.4.yaw_rad" in paths  # left at its default in the file
    tags = {leaf.dotted for leaf in walk(mission) if leaf.tag}
    assert {"phases.0.type", "phases.6.profile.3.type"} <= tags


def test_the_checks_can_fail() -> None:
    leaf = Leaf(("app", "log_rate_hz"), FieldInfo(annotation=float), float, 50.0, True)
    m = Mutation(leaf, "above", 501.0, "<= 500.0")
    assert check_refusal(["F: app.log_rate_hz: too big"], "F", "app.log_rate_hz", m) is not None
    assert check_refusal(["G: app.log_rate_hz: x (allowed: <= 500.0)"], "F", "app.log_rate_hz", m) is not None
    assert check_refusal(["F: app: x (allowed: <= 500.0)"], "F", "app.log_rate_hz", m) is not None
    assert check_refusal(["F: app.log_rate_hz: x (allowed: <= 500.0)"], "F", "app.log_rate_hz", m) is None


# ============================================================================ the command line
def _first_mutation(key: str, tmp_path: Path, kind: str, field: str) -> Path:
    subject = SUBJECTS[key]()
    tree = subject.tree(tmp_path)
    model = subject.validate(tree, "x")
    leaf = next(leaf for leaf in walk(model) if leaf.dotted == field)
    m = next(m for m in mutations(leaf) if m.kind == kind)
    bad, _ = apply(tree, model.model_dump(), m)
    path = tmp_path / f"bad-{kind}-{subject.name}"
    path.write_text(yaml.safe_dump(bad, sort_keys=False))
    return path


@pytest.mark.parametrize(
    ("kind", "field", "fragments"),
    [
        ("above", "app.log_rate_hz", ["app.log_rate_hz", "<= 500.0"]),
        ("nan", "sim.start_position_m.0", ["sim.start_position_m.0", "finite"]),
        ("delete", "devices.autopilot.backend", ["devices.autopilot.backend"]),
        ("extra", "vehicle.platform.mass_kg", ["vehicle.platform.mass_kg_typo", "Extra inputs"]),
    ],
)
def test_a_mutated_app_profile_exits_2_with_one_line_and_nothing_runs(
    kind: str, field: str, fragments: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import companion.runtime.app
    from companion.cli import main

    def no_flight(*_a: object, **_k: object) -> None:
        raise AssertionError("the app was started with a bad profile")

    monkeypatch.setattr(companion.runtime.app, "run_app", no_flight)
    bad = _first_mutation("sim.yaml", tmp_path, kind, field)
    out = tmp_path / "out"
    for argv in (
        ["--sim", "--profile", str(bad), "--quiet", "--out", str(out)],
        ["check", "--profile", str(bad)],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("companion: error: "), err
        assert str(bad) in err[0]
        for fragment in fragments:
            assert fragment in err[0], err[0]
        assert not out.exists()


def test_a_mutated_mission_and_scenario_exit_2_through_the_cli(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import companion.runtime.app
    from companion.cli import main

    monkeypatch.setattr(companion.runtime.app, "run_app", lambda *_a, **_k: pytest.fail("flew a bad mission"))
    out = tmp_path / "out"
    mission = _first_mutation("everything.yaml", tmp_path, "above", "phases.6.profile.1.amplitude_n")
    assert main(["--sim", "--mission", str(mission), "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "phases.6.profile.1.amplitude_n" in err[0] and "<= 20.0" in err[0], err
    scenario = _first_mutation("paper-arm.yaml", tmp_path, "below", "vehicle.platform.inertia_kg_m2.1")
    assert main(["scenario", str(scenario), "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "vehicle.platform.inertia_kg_m2.1" in err[0] and "each > 0" in err[0], err
    assert not out.exists()
