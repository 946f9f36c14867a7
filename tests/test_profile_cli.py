"""Profiles and the ``companion scenario`` command line: good input runs, bad input is refused."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from companion.cli import main
from companion.profiles.profile import CONFIG_DIR, ProfileError, load_study_profile, scenario_names

REQUIRED_METRICS = {
    "force_error_rms_n",
    "force_error_peak_n",
    "position_error_rms_m",
    "attitude_error_rms_rad",
    "joint_error_rms_rad",
    "ee_error_rms_m",
    "joint_torque_chatter_nm",
    "realtime_factor",
}


def short_arm_scenario(tmp_path: Path) -> Path:
    """A 1.2 s version of paper-arm: approach 0-0.6 s, ramp 0.6-0.9 s, hold to 1.2 s."""
    path = tmp_path / "short-arm.yaml"
    path.write_text(f"""
include: [{CONFIG_DIR}/scenarios/paper-arm.yaml]
scenario:
  name: short-arm
  duration_s: 1.2
  approach: {{start_s: 0.0, end_s: 0.6, target: [0.7479, -0.3072, 1.56]}}
  contact: {{force_n: 2.0, ramp_start_s: 0.6, ramp_end_s: 0.9, hold_end_s: 1.2}}
""")
    return path


def test_every_shipped_scenario_validates() -> None:
    names = scenario_names()
    assert {"paper-platform", "paper-arm", "coupled"} <= set(names)
    for name in names:
        assert load_study_profile(name).scenario.name == name


@pytest.mark.parametrize(
    "key",
    [
        "plant.tool_mass_kg=0.1",
        "plant.parameter_error=0.2",
        "arm.rate_hz=500",
        "platform.rate_hz=250",
        "sensors.enabled=true",
    ],
)
def test_the_documented_set_keys_exist_and_apply(key: str) -> None:
    dotted, value = key.split("=")
    profile = load_study_profile("paper-arm", [key])
    section, field = dotted.split(".")
    got = getattr(getattr(profile, section), field)
    assert str(got).lower() == value.lower() or float(got) == float(value)


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        ("plant.parameter_error=0.9", ["paper-arm.yaml", "plant.parameter_error", "<= 0.5", "0.9"]),
        ("plant.tool_mass_kg=-1", ["plant.tool_mass_kg", ">= 0.0", "[kg]"]),
        ("arm.rate_hz=fast", ["arm.rate_hz", "valid number", "'fast'"]),
        ("scenario.controller=pid", ["scenario.controller", "ngftsmc"]),
        ("arm.joint1.surface.mu1=4", ["mu1, nu1 must be positive odd integers"]),
    ],
)
def test_bad_values_name_the_file_the_field_and_the_allowed_range(override: str, expected: list[str]) -> None:
    with pytest.raises(ProfileError) as err:
        load_study_profile("paper-arm", [override])
    text = str(err.value)
    for fragment in expected:
        assert fragment in text, text
    assert "\n" not in text  # one problem, one line


@pytest.mark.parametrize(
    "argv",
    [
        ["scenario", "no-such-scenario"],
        ["scenario", "paper-arm", "--controller", "pid"],
        ["scenario", "paper-arm", "--compare", "ngftsmc,pid"],
        ["scenario", "paper-arm", "--set", "plant.no_such_key=1"],
        ["scenario", "paper-arm", "--set", "plant.tool_mass_kg=heavy"],
        ["scenario", "paper-arm", "--set", "plant.parameter_error=2"],
        ["scenario", "paper-arm", "--seed", "-3"],
        ["scenario", "paper-arm", "--set", "arm.rate_hz=333"],
    ],
)
def test_bad_command_lines_exit_2_with_one_line_and_write_nothing(
    argv: list[str], tmp_path: Path, capsys
) -> None:
    out = tmp_path / "out"
    assert main([*argv, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("companion: error:")
    assert not out.exists()


def test_a_run_writes_metrics_timeseries_and_figures(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    assert (
        main(
            [
                "scenario",
                str(short_arm_scenario(tmp_path)),
                "--controller",
                "ngftsmc",
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) >= REQUIRED_METRICS
    # realtime_factor is reported, not asserted: speed is measured in bench/, not in tests
    assert metrics["force_error_rms_n"] < 0.05 and metrics["realtime_factor"] > 0.0
    assert (out / "timeseries-ngftsmc.csv").stat().st_size > 1000
    assert {p.name for p in out.glob("*.png")} == {
        "fig08_joint_error.png",
        "fig09_ee_error.png",
        "fig10_force_error.png",
    }
    assert "force error RMS" in capsys.readouterr().out


def test_compare_runs_each_controller_on_the_same_seed_and_prints_ratios(tmp_path: Path, capsys) -> None:
    out = tmp_path / "cmp"
    assert (
        main(
            [
                "scenario",
                str(short_arm_scenario(tmp_path)),
                "--compare",
                "ngftsmc,rbfnn",
                "--seed",
                "4",
                "--out",
                str(out),
                "--no-plots",
                "--quiet",
            ]
        )
        == 0
    )
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {"ngftsmc", "rbfnn"}
    assert metrics["ngftsmc"]["seed"] == metrics["rbfnn"]["seed"] == 4
    assert "rbfnn/ngftsmc" in capsys.readouterr().out
