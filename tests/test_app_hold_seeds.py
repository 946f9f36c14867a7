"""The app's hold precision with realistic sensors over 16 seeds (issue 12's target)."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
from pathlib import Path

import pytest

SEEDS = range(1, 17)
JOBS = 2  # flights at once (CI's two cores)


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_the_paper_mission_holds_5_n_within_0_03_n_rms_on_average_over_16_seeds(tmp_path: Path) -> None:
    """``companion --sim --speed inf --set sim.seed=N`` for N = 1..16, as a user measures it
    (the default profile: realistic sensors): the hold-phase error RMS against the commanded
    5 N, of the measured force (``force_error_rms_n``) and of the force the tool really
    applies (``true_force_error_rms_n``), 0.03 N on average. Before the tool's velocity was
    fused with the force sensor (estimation.contact_velocity_bandwidth_hz): 0.040 / 0.039 N
    mean. About a minute per flight, two at once."""
    pending = list(SEEDS)
    running: dict[int, subprocess.Popen[bytes]] = {}
    summaries: dict[int, dict] = {}
    try:
        while pending or running:
            while pending and len(running) < JOBS:
                seed = pending.pop(0)
                running[seed] = subprocess.Popen(
                    [sys.executable, "-m", "companion.cli", "--sim", "--speed", "inf", "--quiet",
                     "--set", f"sim.seed={seed}", "--out", str(tmp_path / f"s{seed}")],
                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            seed = next(iter(running))
            _, err = running.pop(seed).communicate(timeout=1200)
            summary = json.loads((tmp_path / f"s{seed}" / "summary.json").read_text())
            assert summary["mission_complete"] is True, (seed, err[-2000:])
            summaries[seed] = summary
    finally:
        for proc in running.values():
            proc.kill()
    measured = [summaries[s]["force_error_rms_n"] for s in SEEDS]
    true = [summaries[s]["true_force_error_rms_n"] for s in SEEDS]
    assert statistics.mean(measured) <= 0.03, measured
    assert statistics.mean(true) <= 0.03, true
