"""Bounded profile/mission loading and target ranges (issue 13, items 4 and 5), in-process.

The hostile files through the real command line are in tests/test_hostile_files.py; these
are the bounds one by one, just above and below each, and the ranges of every target.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from companion.mission.phases import load_mission
from companion.profiles import profile as prof
from companion.profiles.app_profile import load_app_profile
from companion.profiles.profile import ProfileError, load_yaml_tree, parse_yaml

FLY = """
name: t
phases:
  - {type: preflight, timeout_s: 10}
  - {type: arm, timeout_s: 5}
  - {type: takeoff, altitude_m: 1.5, timeout_s: 15}
  - {type: goto, position_m: GOTO, timeout_s: 20}
  - {type: approach, target: APPROACH, duration_s: 4.0, timeout_s: 8}
  - {type: release, duration_s: 1.0, timeout_s: 2}
  - {type: retract, joints_rad: RETRACT, duration_s: 3.0, timeout_s: 6}
  - {type: land, timeout_s: 20}
"""


def mission_file(tmp_path: Path, goto: str = "[1.0, 0.0, 2.0]", approach: str = "[0.7429, -0.3072, 1.56]",
                 retract: str = "[0.0, 0.0, 0.0]") -> str:
    path = tmp_path / "m.yaml"
    path.write_text(FLY.replace("GOTO", goto).replace("APPROACH", approach).replace("RETRACT", retract))
    return str(path)


def refused(fn: object, *args: object) -> str:
    with pytest.raises(ProfileError) as info:
        fn(*args)  # type: ignore[operator]
    text = str(info.value)
    assert all(len(line) <= prof.MAX_PROBLEM_CHARS for line in text.splitlines())
    return text


# ---------------------------------------------------------------- YAML bounds
def test_alias_expansion_bound_just_below_and_above() -> None:
    """10 anchors of 10 aliases: 10^4 nodes pass, 10^5+ are refused while parsing."""
    def doc(levels: int) -> str:
        lines = ["a0: &a0 [" + ",".join(["1"] * 10) + "]"]
        for i in range(1, levels):
            lines.append(f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 10) + "]")
        return "\n".join(lines)

    tree = parse_yaml(doc(4), "ok.yaml")  # 10 + 100 + 1000 + 10000 values: within the bound
    assert len(tree["a3"]) == 10 and tree["a3"][0][0][0] == [1] * 10
    text = refused(parse_yaml, doc(5), "bomb.yaml")
    assert text.startswith("bomb.yaml: ") and f"more than {prof.MAX_YAML_NODES} nodes" in text


def test_recursive_alias_and_deep_nesting_are_refused() -> None:
    assert "refers to a node that contains it" in refused(parse_yaml, "a: &a [1, *a]\n", "r.yaml")
    assert "nested more than" in refused(parse_yaml, "a: " + "[" * 100 + "]" * 100, "d.yaml")
    assert parse_yaml("a: " + "[" * 50 + "]" * 50, "ok.yaml") is not None


def test_yaml_errors_are_one_line_with_line_and_column() -> None:
    text = refused(parse_yaml, "a: [1, 2\nb: 3\n", "bad.yaml")
    assert "\n" not in text and text.startswith("bad.yaml: not valid YAML: line ")


def test_file_kinds_size_and_encoding(tmp_path: Path) -> None:
    fifo = tmp_path / "p.yaml"
    os.mkfifo(fifo)
    assert "a FIFO, not a regular file" in refused(load_yaml_tree, fifo)
    assert "a folder" in refused(load_yaml_tree, tmp_path)
    assert "a character device" in refused(load_yaml_tree, Path("/dev/null"))
    big = tmp_path / "big.yaml"
    big.write_bytes(b"a: 1\n" + b"#" * prof.MAX_YAML_BYTES)
    assert f"the {prof.MAX_YAML_BYTES} bytes" in refused(load_yaml_tree, big)
    big.write_bytes(b"a: 1\n" + b"#" * (prof.MAX_YAML_BYTES - 10))
    assert load_yaml_tree(big) == {"a": 1}
    latin = tmp_path / "latin.yaml"
    latin.write_bytes("a: caf\xe9\n".encode("latin-1"))
    assert "not UTF-8 text (byte 0xe9 at offset 6)" in refused(load_yaml_tree, latin)


def test_include_depth_and_count_bounds(tmp_path: Path) -> None:
    def chain(folder: Path, depth: int, fan_out: int) -> Path:
        folder.mkdir()
        for i in range(depth):
            (folder / f"f{i}.yaml").write_text(f"include: [{', '.join([f'f{i + 1}.yaml'] * fan_out)}]\n")
        (folder / f"f{depth}.yaml").write_text("x: 1\n")
        return folder / "f0.yaml"

    assert load_yaml_tree(chain(tmp_path / "ok", prof.MAX_INCLUDE_DEPTH, 1)) == {"x": 1}
    too_deep = chain(tmp_path / "deep", prof.MAX_INCLUDE_DEPTH + 1, 1)
    assert "levels of includes" in refused(load_yaml_tree, too_deep)
    assert load_yaml_tree(chain(tmp_path / "fan", 5, 2)) == {"x": 1}  # 63 files: within the bound
    assert "files read" in refused(load_yaml_tree, chain(tmp_path / "fan2", 6, 2))  # 127


def test_problem_lines_are_clipped_and_counted() -> None:
    err = ProfileError(["f.yaml: x: " + "y" * 10_000, *[f"f.yaml: k{i}: bad" for i in range(100)]])
    lines = str(err).splitlines()
    assert len(lines[0]) <= prof.MAX_PROBLEM_CHARS and "cut: " in lines[0]
    assert len(lines) == prof.MAX_PROBLEMS + 1
    assert lines[-1] == f"... and {101 - prof.MAX_PROBLEMS} more problems"


def test_a_huge_value_gives_a_short_error(tmp_path: Path) -> None:
    path = tmp_path / "p.yaml"
    values = ", ".join(["1"] * 50_000)
    path.write_text(f"include: [{prof.CONFIG_DIR}/app/sim.yaml]\napp:\n  log_rate_hz: [{values}]\n")
    text = refused(load_app_profile, path)
    assert "app.log_rate_hz" in text and len(text) < 1000


def test_set_and_fault_values_are_bounded() -> None:
    bomb = "{a: &a [1,1,1,1,1,1,1,1,1,1], b: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a,*a], " \
           "c: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b,*b], d: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c,*c], " \
           "e: [*d,*d,*d,*d,*d,*d,*d,*d,*d,*d]}"
    text = refused(load_app_profile, None, [f"app.mission={bomb}"])
    assert "--set app.mission: not a usable YAML file" in text


# ---------------------------------------------------------------- target ranges
def test_stow_posture_in_degrees_is_refused() -> None:
    text = refused(load_app_profile, None, ["app.stow_joints_rad=[30, -30, 30]"])
    assert "sim.yaml: app.stow_joints_rad.0: joint 1 at 30 rad is outside the arm's joint limits" in text
    assert "allowed: -1.67 .. 1.67 rad" in text
    ok = load_app_profile(None, ["app.stow_joints_rad=[0.3, -0.5, 0.5]"])
    assert ok.app.stow_joints_rad == (0.3, -0.5, 0.5)


def test_joint_limits_are_a_profile_setting() -> None:
    profile = load_app_profile(None, ["vehicle.arm.joint_max_rad=[1.0, 2.0, 2.0]"])
    assert profile.vehicle.arm.joint_max_rad == (1.0, 2.0, 2.0)
    assert "must be below" in refused(load_app_profile, None, ["vehicle.arm.joint_min_rad=[1.0, -2.0, -2.0]",
                                                               "vehicle.arm.joint_max_rad=[0.5, 2.0, 2.0]"])
    text = refused(load_app_profile, None, ["vehicle.arm.joint_max_rad=[30, 2, 2]"])
    assert "vehicle.arm.joint_max_rad.0" in text and "<= 3.2" in text


def test_mission_targets_against_the_profile(tmp_path: Path) -> None:
    profile = load_app_profile(None)
    assert load_mission(mission_file(tmp_path), profile).name == "t"
    text = refused(load_mission, mission_file(tmp_path, retract="[100, -100, 1.0e6]"), profile, "sim.yaml")
    assert "phases.6.joints_rad.0: joint 1 at 100 rad is outside the arm's joint limits" in text
    text = refused(load_mission, mission_file(tmp_path, goto="[1.0e6, 0.0, 2.0]"), profile, "sim.yaml")
    assert "phases.3.position_m (goto): [1000000.0, 0.0, 2.0] m is outside the geofence of sim.yaml" in text
    assert "allowed: x -1 .. 2.5, y -1 .. 1, z -0.5 .. 4 m; safety.geofence" in text
    text = refused(load_mission, mission_file(tmp_path, approach="[2.0, -0.3, 1.56]"), profile)
    assert "phases.4.target (approach): target (2.000, -0.300) m" in text and "out of reach" in text
    # reachable, but only with joint 2 folded past its limit
    tight = load_app_profile(None, ["vehicle.arm.joint_max_rad=[1.67, 0.5, 2.6]"])
    text = refused(load_mission, mission_file(tmp_path), tight)
    assert "phases.4.target.1: joint 2 would be at 0.83028 rad, outside the arm's joint limits" in text
    # without a profile (a mission on its own) the targets are not judged
    assert load_mission(mission_file(tmp_path, goto="[1.0e6, 0.0, 2.0]")).name == "t"


def test_takeoff_above_the_geofence_is_refused(tmp_path: Path) -> None:
    profile = load_app_profile(None, ["safety.geofence.max_m=[2.5, 1.0, 1.2]"])
    text = refused(load_mission, mission_file(tmp_path, goto="[1.0, 0.0, 1.0]"), profile)
    assert "phases.2.altitude_m (takeoff)" in text and "z up to 1.2 m" in text


@pytest.mark.parametrize("name", ["paper", "wall-push", "everything", "fault-matrix"])
@pytest.mark.parametrize("profile_file", ["sim.yaml", "sim-wire.yaml"])
def test_shipped_missions_are_within_the_shipped_limits(name: str, profile_file: str) -> None:
    profile = load_app_profile(prof.CONFIG_DIR / "app" / profile_file)
    assert load_mission(name, profile).name == name
