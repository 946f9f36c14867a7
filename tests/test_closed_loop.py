"""Closed loop: the controllers against the simulated plant, which carries the mismatch.

These are the figures the control-core issue asks for, measured at the onboard rates
(arm 1 kHz, platform 500 Hz, +-5 % parameter error, seed 1).
"""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np
import pytest

from companion.profiles.profile import load_study_profile
from companion.study.runner import run_study

MISMATCH = ["plant.tool_mass_kg=0.2", "plant.parameter_error=0.2"]


@cache
def metrics(scenario: str, controller: str, overrides: tuple[str, ...] = ()) -> dict[str, Any]:
    return run_study(load_study_profile(scenario, list(overrides)), controller).metrics


@pytest.mark.parametrize("controller", ["ngftsmc", "rbfnn"])
def test_paper_arm_holds_the_force_within_five_thousandths_without_chatter(controller: str) -> None:
    m = metrics("paper-arm", controller)
    assert m["force_error_rms_n"] <= 0.005
    assert m["joint_torque_chatter_nm"] <= 0.03
    # issue 12: no torque that flips every step, on any joint, in the hold or the run
    assert max(m["torque_step_rms_nm"]["hold"]) <= 0.03
    assert max(m["torque_step_rms_nm"]["run"]) <= 0.03


# the adaptive variant in the slow run (3.4 s): the default run keeps the plain law here
# and the adaptive one in test_rbfnn_adapts_to_an_unmodelled_tool_and_twenty_percent_parameter_error
@pytest.mark.parametrize("controller", ["ngftsmc", pytest.param("rbfnn", marks=pytest.mark.slow)])
def test_paper_platform_hovers_within_a_tenth_of_a_millimetre(controller: str) -> None:
    m = metrics("paper-platform", controller)
    assert max(m["position_error_rms_m"].values()) <= 1e-4


def test_rbfnn_is_never_more_than_ten_percent_worse_in_the_nominal_paper_scenarios() -> None:
    arm_n, arm_r = metrics("paper-arm", "ngftsmc"), metrics("paper-arm", "rbfnn")
    assert arm_r["force_error_rms_n"] <= 1.1 * arm_n["force_error_rms_n"]
    assert np.mean(arm_r["joint_error_rms_rad"]) <= 1.1 * np.mean(arm_n["joint_error_rms_rad"])
    plat_n, plat_r = metrics("paper-platform", "ngftsmc"), metrics("paper-platform", "rbfnn")
    for axis in "xyz":
        assert plat_r["position_error_rms_m"][axis] <= 1.1 * plat_n["position_error_rms_m"][axis]


def test_rbfnn_adapts_to_an_unmodelled_tool_and_twenty_percent_parameter_error() -> None:
    plain = metrics("paper-arm", "ngftsmc", tuple(MISMATCH))
    adaptive = metrics("paper-arm", "rbfnn", tuple(MISMATCH))
    assert adaptive["force_error_rms_n"] <= 0.7 * plain["force_error_rms_n"]
    assert np.mean(adaptive["joint_error_rms_rad"]) <= 0.7 * np.mean(plain["joint_error_rms_rad"])


def test_the_plant_mismatch_is_real_the_nominal_controller_suffers_from_it() -> None:
    nominal = metrics("paper-arm", "ngftsmc")
    mismatched = metrics("paper-arm", "ngftsmc", tuple(MISMATCH))
    assert np.mean(mismatched["joint_error_rms_rad"]) > 5 * np.mean(nominal["joint_error_rms_rad"])
