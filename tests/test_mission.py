"""Missions and force profiles: shipped files load, impossible orders and limits are refused."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import pytest

from companion.mission.phases import (
    ForceProfile,
    HoldSegment,
    RampSegment,
    SineSegment,
    StepSegment,
    load_mission,
)
from companion.profiles.profile import ProfileError

BASE = """
name: t
phases:
"""


def write(tmp_path: Path, phases: str) -> Path:
    path = tmp_path / "mission.yaml"
    path.write_text(BASE + phases)
    return path


@pytest.mark.parametrize("name", ["paper", "wall-push", "everything"])
def test_shipped_missions_load(name: str) -> None:
    mission = load_mission(name)
    assert mission.phases[0].type == "preflight" and mission.phases[-1].type == "land"


def test_everything_uses_every_phase_type_and_segment_type() -> None:
    mission = load_mission("everything")
    phase_types = {p.type for p in mission.phases}
    assert {
        "preflight",
        "arm",
        "takeoff",
        "goto",
        "approach",
        "contact",
        "retract",
        "return",
        "land",
    } <= phase_types
    contact = next(p for p in mission.phases if p.type == "contact")
    assert {s.type for s in contact.profile} == {"ramp", "sine", "step", "hold"}
    assert any(p.on_timeout == "continue" for p in mission.phases)
    assert "release" in {p.type for p in load_mission("paper").phases}


FLY = """  - {type: preflight, timeout_s: 5}
  - {type: arm, timeout_s: 5}
  - {type: takeoff, altitude_m: 1.0, timeout_s: 10}
"""


@pytest.mark.parametrize(
    ("phases", "fragment"),
    [
        (
            "  - {type: takeoff, altitude_m: 1.0, timeout_s: 10}\n",
            "phases[0] (takeoff): needs an arm phase first",
        ),
        (
            FLY + "  - {type: contact, max_force_n: 6, max_penetration_m: 0.003, timeout_s: 9,"
            " profile: [{type: ramp, to_n: 5, duration_s: 2}]}\n",
            "phases[3] (contact): needs the arm at the wall",
        ),
        (
            FLY + "  - {type: approach, target: [0.7479, -0.3072, 1.56], duration_s: 2, timeout_s: 4}\n"
            "  - {type: land, timeout_s: 10}\n",
            "phases[4] (land): needs the vehicle airborne with the arm stowed",
        ),
        (FLY, "the mission ends airborne"),
        (
            FLY + "  - {type: approach, target: [0.7479, -0.3072, 1.56], duration_s: 2, timeout_s: 4}\n"
            "  - {type: contact, max_force_n: 6, max_penetration_m: 0.003, timeout_s: 9,"
            " profile: [{type: ramp, to_n: 5, duration_s: 2}]}\n"
            "  - {type: retract, duration_s: 2, timeout_s: 4}\n",
            "phases[5] (retract): needs the force released",
        ),
    ],
)
def test_impossible_orders_are_refused_naming_the_phase(tmp_path: Path, phases: str, fragment: str) -> None:
    with pytest.raises(ProfileError) as err:
        load_mission(str(write(tmp_path, phases)))
    assert fragment in str(err.value) and "mission.yaml" in str(err.value)


@pytest.mark.parametrize(
    ("phase", "fragments"),
    [
        (
            "{type: contact, max_force_n: 4, max_penetration_m: 0.003, timeout_s: 9,"
            " profile: [{type: ramp, to_n: 5, duration_s: 2}]}",
            ["reaches 5 N, above max_force_n = 4 N"],
        ),
        (
            "{type: contact, max_force_n: 9, max_penetration_m: 0.003, timeout_s: 9,"
            " profile: [{type: ramp, to_n: 5, duration_s: 2},"
            " {type: sine, amplitude_n: 5, frequency_hz: 1, duration_s: 2}]}",
            ["reaches 10 N"],
        ),
        (
            "{type: contact, max_force_n: 60, max_penetration_m: 0.003, timeout_s: 9,"
            " profile: [{type: ramp, to_n: 5, duration_s: 2}]}",
            ["max_force_n", "<= 50"],
        ),
        ("{type: goto, position_m: [1, 0], timeout_s: 5}", ["position_m"]),
        ("{type: goto, position_m: [1, 0, 2], speed_m_s: -1, timeout_s: 5}", ["speed_m_s", "> 0.0", "[m/s]"]),
        ("{type: hover, timeout_s: 5}", ["does not match any of the expected tags", "'hover'"]),
        (
            "{type: takeoff, altitude_m: 1.0, timeout_s: 5, colour: red}",
            ["colour", "Extra inputs are not permitted"],
        ),
    ],
)
def test_bad_phase_fields_are_refused_with_file_field_and_range(
    tmp_path: Path, phase: str, fragments: list[str]
) -> None:
    with pytest.raises(ProfileError) as err:
        load_mission(str(write(tmp_path, FLY + f"  - {phase}\n")))
    text = str(err.value)
    assert "mission.yaml: phases.3" in text
    for fragment in fragments:
        assert fragment in text, text


def test_force_profile_is_continuous_and_follows_its_segments() -> None:
    profile = ForceProfile(
        [
            RampSegment(type="ramp", to_n=2.0, duration_s=2.0),
            HoldSegment(type="hold", duration_s=1.0),
            StepSegment(type="step", to_n=5.0, rise_s=0.2),
            SineSegment(type="sine", amplitude_n=0.5, frequency_hz=1.0, duration_s=2.0),
            RampSegment(type="ramp", to_n=0.0, duration_s=1.0),
        ]
    )
    assert profile.duration_s == pytest.approx(6.2)
    assert profile.peak_n() == pytest.approx(5.5)
    assert profile.sample(0.0) == (0.0, 0.0)
    assert profile.sample(2.5) == (2.0, 0.0)
    assert isinstance(profile.segment_at(2.5), HoldSegment)
    assert profile.sample(3.2)[0] == pytest.approx(5.0)
    assert profile.sample(3.2 + 0.25)[0] == pytest.approx(5.5)  # sine peak a quarter period in
    assert profile.sample(10.0) == (0.0, 0.0)
    ts = [i * 1e-3 for i in range(6300)]
    values = [profile.sample(t)[0] for t in ts]
    jumps = max(abs(b - a) for a, b in itertools.pairwise(values))
    fastest = max(abs(profile.sample(t)[1]) for t in ts)
    # no step in the force asked for (even the step segment is smoothed): 1 ms moves it
    # no more than its steepest rate allows
    assert jumps <= 1.01 * fastest * 1e-3
    assert fastest == pytest.approx(1.875 * 3.0 / 0.2, rel=1e-3)  # the step's quintic peak rate
    h = 1e-6
    for t in (1.0, 3.1, 4.0, 5.7):
        f_dot = (profile.sample(t + h)[0] - profile.sample(t - h)[0]) / (2 * h)
        assert profile.sample(t)[1] == pytest.approx(f_dot, rel=1e-4, abs=1e-6)
    assert math.isclose(profile.final_n, 0.0)
