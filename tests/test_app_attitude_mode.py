"""The onboard configuration on the desk: the platform in ``attitude`` output mode (what a
PX4 or ArduPilot autopilot takes over MAVLink, its own attitude loop in between) with the
realistic sensor model, flown in-process through the paper mission."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.mission.phases import load_mission
from companion.profiles.app_profile import load_app_profile
from companion.runtime.app import AppOptions, run_app

ATTITUDE_MODE = ["platform.output_mode=attitude", "platform.rate_hz=250"]


def _fly(tmp_path: Path, overrides: list[str]) -> dict:
    profile = load_app_profile(None, ATTITUDE_MODE + overrides)
    options = AppOptions(speed=float("inf"), out_dir=tmp_path, status=False)
    return run_app(profile, load_mission("paper"), options)


@pytest.mark.slow  # a whole paper mission (47 s simulated, about 80 s of CPU here)
def test_attitude_mode_holds_the_force_with_realistic_sensors(tmp_path: Path) -> None:
    summary = _fly(tmp_path, [])
    assert summary["mission_complete"] is True, summary["aborted_reason"]
    assert summary["force_error_rms_n"] <= 0.05
    assert summary["force_peak_n"] <= 5.5


@pytest.mark.slow
def test_without_the_autopilot_model_the_attitude_latency_breaks_the_contact(tmp_path: Path) -> None:
    """The 2 ms attitude latency, held as a constant rate instead of predicted through the
    autopilot's attitude loop, is enough to lose the contact: the model is what makes it work."""
    summary = _fly(tmp_path, ["estimation.autopilot_attitude_wn_rad_s=null"])
    assert summary["mission_complete"] is False
    assert "contact" in summary["aborted_reason"] or summary["force_error_rms_n"] is None


@pytest.mark.slow
def test_a_250_hz_telemetry_stream_still_holds_the_contact(tmp_path: Path) -> None:
    """The autopilot streams the pose at 250 Hz (what --wire requests over MAVLink), held for
    four arm ticks: the predictor integrates each held sample through its age (a held
    sample taken as fresh lost the contact within 0.1 s of the touch)."""
    summary = _fly(tmp_path, ["sensors.pose_stream_hz=250"])
    assert summary["mission_complete"] is True, summary["aborted_reason"]
    assert summary["force_error_rms_n"] <= 0.1
    # the peak is a graze at the end of the approach (6.1 N measured), under the mission's
    # 7 N limit; at 1 kHz the approach stays off the wall (peak 5.2 N, in the hold)
    assert summary["force_peak_n"] < 7.0
