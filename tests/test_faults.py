"""Fault injection input: ``--fault`` strings, the profile's ``faults:`` list, their checks."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.cli import main
from companion.profiles.app_profile import DEFAULT_SIM_PROFILE, AppProfile, load_app_profile
from companion.profiles.profile import ProfileError, load_yaml_tree, validate_tree
from companion.safety.faults import (
    FAULT_KINDS,
    ServoErrorFault,
    check_schedule,
    describe,
    parse_fault_arg,
    start_time,
    validate_fault_args,
)


@pytest.mark.parametrize(
    ("arg", "entry"),
    [
        ("force_stale@12.5:0.5", {"kind": "force_stale", "at_s": 12.5, "duration_s": 0.5}),
        ("pilot_takeover@3", {"kind": "pilot_takeover", "at_s": 3.0}),
        (
            "servo_error@contact+2:1,joint=2,code=3",
            {"kind": "servo_error", "after_phase": "contact", "at_s": 2.0, "duration_s": 1.0,
             "joint": 2, "code": 3},
        ),
        ("geofence@contact+1,force_n=[0, 20, 0]", {"kind": "geofence", "after_phase": "contact",
                                                     "at_s": 1.0, "force_n": [0, 20, 0]}),
    ],
)
def test_fault_strings_parse(arg: str, entry: dict[str, object]) -> None:
    assert parse_fault_arg(arg) == entry


@pytest.mark.parametrize(
    ("arg", "fragment"),
    [
        ("force_stale", "expected KIND@T[:DURATION]"),
        ("force_stale@", "expected KIND@T[:DURATION]"),
        ("bogus@1", "unknown fault kind 'bogus' (choose from: link_loss, telemetry_loss"),
        ("force_stale@soon", "T must be a number of seconds, got 'soon'"),
        ("force_stale@1:long", "DURATION must be a number of seconds, got 'long'"),
        ("force_stale@nan", "T must be finite"),
        ("servo_error@1,joint", "expected KEY=VALUE after a comma"),
        ("servo_error@1,joint=1,joint=2", "joint given twice"),
    ],
)
def test_bad_fault_strings_are_refused_naming_the_argument(arg: str, fragment: str) -> None:
    with pytest.raises(ProfileError) as err:
        parse_fault_arg(arg)
    assert str(err.value).startswith(f"--fault {arg!r}: ") and fragment in str(err.value)


@pytest.mark.parametrize(
    ("arg", "fragment"),
    [
        ("servo_error@1,joint=5", "joint: Input should be less than or equal to 2"),
        ("force_stale@-1", "at_s: Input should be greater than or equal to 0"),
        ("pilot_takeover@1:2", "duration_s: Extra inputs are not permitted"),
        ("force_stale@bogus+1", "after_phase: Input should be 'preflight', 'arm'"),
        ("servo_error@1,colour=red", "colour: Extra inputs are not permitted"),
        ("force_jump@1,jump_n=0", "jump_n: must not be 0"),
    ],
)
def test_out_of_range_fault_fields_are_refused_naming_the_field(arg: str, fragment: str) -> None:
    with pytest.raises(ProfileError) as err:
        validate_fault_args([arg])
    text = str(err.value)
    assert text.startswith(f"--fault {arg!r}: ") and fragment in text
    assert "fault." not in text.split(": ")[1]  # the field, not pydantic's tagged path


def test_every_kind_has_a_model_and_defaults_that_validate() -> None:
    assert len(FAULT_KINDS) == len(set(FAULT_KINDS)) == 20
    entries = validate_fault_args([f"{kind}@1" for kind in FAULT_KINDS])
    assert [e["kind"] for e in entries] == list(FAULT_KINDS)


def test_the_profile_takes_a_faults_list_and_the_command_line_adds_to_it() -> None:
    profile = load_app_profile(None, [], validate_fault_args(["servo_error@contact+2:1,joint=2,code=3"]))
    (fault,) = profile.faults
    assert isinstance(fault, ServoErrorFault) and (fault.joint, fault.code) == (2, 3)
    assert describe(fault) == "servo_error joint=2 code=3 for 1 s"
    assert start_time(fault, {}) is None  # its phase has not started
    assert start_time(fault, {"contact": 10.0}) == 12.0


def _sim_tree() -> dict[str, object]:
    return load_yaml_tree(DEFAULT_SIM_PROFILE)


def test_a_bad_fault_in_the_profile_is_refused_with_the_file_and_the_field() -> None:
    tree = _sim_tree()
    tree["faults"] = [{"kind": "force_stale", "at_s": 1.0}, {"kind": "meteor", "at_s": 2.0}]
    with pytest.raises(ProfileError) as err:
        validate_tree(tree, "p.yaml", AppProfile)
    assert "p.yaml: faults.1" in str(err.value) and "meteor" in str(err.value)
    tree["faults"] = [{"kind": "battery_low", "at_s": 1.0, "voltage_v": -3}]
    with pytest.raises(ProfileError) as err:
        validate_tree(tree, "p.yaml", AppProfile)
    assert "p.yaml: faults.0" in str(err.value) and "voltage_v: Input should be greater than or equal to 0" \
        in str(err.value)


def test_faults_need_the_device_they_act_on_simulated() -> None:
    tree = _sim_tree()
    tree["devices"] = dict(tree["devices"])  # type: ignore[call-overload]
    tree["devices"]["joints"] = {  # type: ignore[index]
        "backend": "can", "interface": "virtual", "channel": "t",
        "servos": [{"can_id": 11}, {"can_id": 12}, {"can_id": 13}],
    }
    tree["faults"] = [{"kind": "servo_error", "at_s": 1.0}]
    with pytest.raises(ProfileError) as err:
        validate_tree(tree, "p.yaml", AppProfile)
    assert ("faults.0 (servo_error): injected into the simulation only; devices.joints must have "
            "backend: sim") in str(err.value)


def test_the_schedule_is_checked_against_the_mission_and_the_wire() -> None:
    profile = load_app_profile(None, [], validate_fault_args(["force_nan@retract+1", "force_stale@1"]))
    with pytest.raises(ProfileError) as err:
        check_schedule(profile.faults, ["preflight", "arm", "land"], wire=True)
    assert err.value.problems == [
        "faults.0 (force_nan): after_phase: the mission has no retract phase (phases: preflight, arm, land)",
        "faults.0 (force_nan): cannot be sent on the wire (the CAN sensor sends int16 counts); run it "
        "in-process, without --wire",
    ]
    check_schedule(profile.faults, ["retract"], wire=False)  # in-process with the phase: fine


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["--fault", "meteor@1"], "--fault 'meteor@1': unknown fault kind 'meteor'"),
        (["--fault", "servo_error@1,joint=9"], "--fault 'servo_error@1,joint=9': joint:"),
        (["--fault", "force_stale@return+1"], "faults.0 (force_stale): after_phase: the mission has no"),
        (["--fault", "force_stale@bogus+1"], "after_phase"),
    ],
)
def test_a_bad_fault_on_the_command_line_exits_2_and_flies_nothing(
    argv: list[str], fragment: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "never"
    if "--mission" not in argv:
        argv = [*argv, "--mission", "fault-matrix"]
    code = main(["--sim", "--speed", "inf", "--quiet", "--out", str(out), *argv])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("companion: error:") and fragment in err
    assert not out.exists()


def test_bad_matrix_options_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenario", "faults", "--out", str(tmp_path / "m"), "--set", "safety.force_stale_s=-1"]) == 2
    assert "safety.force_stale_s" in capsys.readouterr().err
    assert main(["scenario", "faults", "--out", str(tmp_path / "m"), "--jobs", "0"]) == 2
    assert not (tmp_path / "m").exists()
