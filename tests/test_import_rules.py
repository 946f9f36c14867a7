"""The rooms of docs/architecture.md and who may import what, checked on the source files.

import-linter cannot follow this package's layout (``drivers/`` and ``sim/`` are installed
inside the ``companion`` import package from top-level folders), so the rules are checked
here by reading every module's imports with ``ast``.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
STDLIB = set(sys.stdlib_module_names)

# room -> (folder, allowed import prefixes beyond the stdlib, forbidden stdlib modules)
RULES: dict[str, tuple[Path, tuple[str, ...], tuple[str, ...]]] = {
    "control": (
        ROOT / "companion" / "control",
        ("numpy", "companion.control"),
        ("asyncio", "time", "socket", "threading", "os", "io", "subprocess"),
    ),
    "drivers.base": (ROOT / "drivers" / "base.py", (), ()),
    "drivers.mavlink": (
        ROOT / "drivers" / "mavlink",
        ("companion.drivers.base", "companion.drivers.mavlink", "pymavlink", "mavsdk", "numpy", "serial"),
        (),
    ),
    "drivers.can": (
        ROOT / "drivers" / "can",
        ("companion.drivers.base", "companion.drivers.can", "can", "cantools", "numpy"),
        (),
    ),
    # the onboard runtime's rooms
    "mission": (
        ROOT / "companion" / "mission",
        # the mission reads the device protocols (drivers.base), never a driver's internals,
        # and takes the supervisor's reactions as values
        ("companion.mission", "companion.control", "companion.profiles", "companion.drivers.base",
         "companion.safety.supervisor", "pydantic", "yaml"),
        ("socket", "threading", "subprocess"),
    ),
    "safety": (
        ROOT / "companion" / "safety",
        # never the app, the loops or the mission; fault injection acts on the simulated world
        ("companion.safety", "companion.profiles", "companion.drivers.base", "companion.control",
         "companion.sim", "pydantic", "yaml", "numpy"),
        ("socket", "threading", "subprocess"),
    ),
    "profiles": (
        ROOT / "companion" / "profiles",
        # the `faults:` section's schema lives with the fault kinds (companion.safety.faults);
        # cross-checks against the laws and the plant run where the app is built
        # (companion.runtime.profile_checks)
        ("companion.profiles", "companion.safety.faults", "pydantic", "pydantic_core", "yaml"),
        ("asyncio", "socket", "threading", "subprocess"),
    ),
    "flightlog": (
        ROOT / "companion" / "flightlog",
        # `companion plot` reads the mission's phases and limits to mark them on the figures
        ("companion.flightlog", "companion.profiles", "companion.mission.phases", "mcap", "numpy",
         "matplotlib", "zstandard", "lz4"),
        ("asyncio", "socket", "subprocess"),
    ),
    "sim": (
        ROOT / "sim",
        (
            "numpy",
            "companion.sim",
            "companion.drivers.base",
            "companion.drivers.can.mit_codec",
            "companion.drivers.can.force_codec",
            "companion.drivers.can.codec_errors",
            # the drivers' pure plausibility gates: the in-process backends believe no more
            "companion.drivers.mavlink.plausibility",
            "companion.drivers.can.plausibility",
            "can",
            "cantools",
            "pymavlink",
        ),
        (),
    ),
}


def _imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.extend(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
    return names


def _files(folder: Path) -> list[Path]:
    return [folder] if folder.is_file() else sorted(folder.rglob("*.py"))


@pytest.mark.parametrize("room", list(RULES))
def test_room_imports_only_what_it_may(room: str) -> None:
    folder, allowed, forbidden_std = RULES[room]
    problems = []
    for path in _files(folder):
        for name in _imports(path):
            top = name.split(".")[0]
            if top in STDLIB and top != "__future__":
                if top in forbidden_std:
                    problems.append(f"{path.relative_to(ROOT)} imports {name}")
                continue
            if top == "__future__" or any(name == a or name.startswith(a + ".") for a in allowed):
                continue
            problems.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not problems, "\n".join(problems)


# pieces the loops call every tick: no clock, no I/O, no device but its protocol types
PURE = [
    ROOT / "companion" / "mission" / "contact.py",
    ROOT / "companion" / "safety" / "supervisor.py",
    ROOT / "companion" / "safety" / "torque_guard.py",
    ROOT / "companion" / "control",
]
IO_MODULES = ("asyncio", "time", "socket", "threading", "os", "io", "subprocess", "logging",
              "companion.drivers.mavlink", "companion.drivers.can", "companion.runtime", "companion.sim",
              "pymavlink", "can", "mcap")


@pytest.mark.parametrize("target", PURE, ids=lambda p: str(p.relative_to(ROOT)))
def test_the_pure_pieces_import_no_io(target: Path) -> None:
    problems = [
        f"{path.relative_to(ROOT)} imports {name}"
        for path in _files(target)
        for name in _imports(path)
        if any(name == m or name.startswith(m + ".") for m in IO_MODULES)
    ]
    assert not problems, "\n".join(problems)


def test_only_the_runtime_the_studies_and_tuning_import_the_app() -> None:
    offenders = [
        str(p.relative_to(ROOT))
        for p in sorted((ROOT / "companion").rglob("*.py"))
        if any(n.startswith("companion.runtime") for n in _imports(p))
        and not p.is_relative_to(ROOT / "companion" / "runtime")
        and not p.is_relative_to(ROOT / "companion" / "study")
        and not p.is_relative_to(ROOT / "companion" / "tuning")
        and p.name != "cli.py"
    ]
    assert offenders == []


def test_the_plant_never_imports_the_controllers() -> None:
    offenders = [
        p for p in _files(ROOT / "sim") if any(n.startswith("companion.control") for n in _imports(p))
    ]
    assert offenders == []


def test_the_rule_checker_catches_a_forbidden_import(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("import asyncio\nfrom companion.sim.arm import ArmPlant\n")
    assert _imports(bad) == ["asyncio", "companion.sim.arm"]
