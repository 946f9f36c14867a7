"""The paper mission with ``--wire`` in real time: the real MAVLink 2 driver over UDP and the
real CAN drivers over python-can against the autopilot, servo and force-sensor emulators,
with the realistic sensor model (config/app/sim-wire.yaml). About a minute: marker
``realtime`` (``python -m pytest -m realtime``; CI runs it after the default tests)."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.mission.phases import load_mission
from companion.profiles.app_profile import load_app_profile
from companion.profiles.profile import CONFIG_DIR
from companion.runtime.app import AppOptions, run_app

PHASES = ["preflight", "arm", "takeoff", "goto", "approach", "contact", "release", "retract", "return",
          "land"]


@pytest.mark.realtime
def test_the_paper_mission_flies_to_the_end_through_the_wire(tmp_path: Path) -> None:
    profile = load_app_profile(CONFIG_DIR / "app" / "sim-wire.yaml", [])
    options = AppOptions(wire=True, out_dir=tmp_path, status=False)
    summary = run_app(profile, load_mission("paper"), options)
    assert summary["mission_complete"] is True, summary["aborted_reason"]
    assert summary["phases_completed"] == PHASES
    # the same set-up in-process: 0.080 N (tests/test_app_attitude_mode.py asserts 0.1)
    assert summary["force_error_rms_n"] <= 0.1
    assert summary["force_peak_n"] < 7.0
    assert (tmp_path / "flight.mcap").stat().st_size > 0
