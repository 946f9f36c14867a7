"""The app's hold precision with realistic sensors over 16 seeds (issue 12's target)."""

from __future__ import annotations

import statistics
from pathlib import Path

import pytest

from companion.mission.phases import load_mission
from companion.profiles.app_profile import load_app_profile
from companion.runtime.app import AppOptions, run_app

SEEDS = range(1, 17)


@pytest.mark.slow
def test_the_paper_mission_holds_5_n_within_0_03_n_rms_on_average_over_16_seeds(tmp_path: Path) -> None:
    """``companion --sim --speed inf --set sim.seed=N`` for N = 1..16, the default profile
    (realistic sensors): the hold-phase error RMS against the commanded 5 N, of the measured
    force (``force_error_rms_n``) and of the force the tool really applies
    (``true_force_error_rms_n``), 0.03 N on average. Before the tool's velocity was fused
    with the force sensor (estimation.contact_velocity_bandwidth_hz): 0.040 / 0.039 N mean.
    About a minute per flight."""
    measured, true = [], []
    for seed in SEEDS:
        profile = load_app_profile(None, [f"sim.seed={seed}"])
        summary = run_app(profile, load_mission("paper"),
                          AppOptions(speed=float("inf"), out_dir=tmp_path / f"s{seed}", status=False))
        assert summary["mission_complete"] is True, seed
        measured.append(summary["force_error_rms_n"])
        true.append(summary["true_force_error_rms_n"])
    assert statistics.mean(measured) <= 0.03, measured
    assert statistics.mean(true) <= 0.03, true
