"""Property tests: for any state and reference in the flight envelope, outputs are finite and limited."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control.arm_controller import ArmMeasurement, ArmReference, ArmSpace
from companion.control.platform_controller import OutputMode, PlatformReference, PlatformState
from companion.control.variants import ControllerVariant
from companion.profiles.profile import load_study_profile
from companion.study import builders

PROFILE = load_study_profile("coupled")
finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False)
small = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False, allow_infinity=False)
angle = st.floats(min_value=-1.2, max_value=1.2, allow_nan=False, allow_infinity=False)
triple = st.tuples(small, small, small)
variants = st.sampled_from(list(ControllerVariant))


@settings(max_examples=150, deadline=None)
@given(
    variants,
    st.sampled_from(list(OutputMode)),
    st.tuples(finite, finite, finite),
    triple,
    st.tuples(angle, angle, angle),
    triple,
    triple,
    st.floats(0.0, 30.0),
    st.integers(1, 20),
)
def test_platform_outputs_are_finite_and_within_limits(
    variant, mode, pos, vel, att, rates, ref_pos, force, steps
):
    ctl = builders.build_platform_controller(PROFILE, variant, mode)
    state = PlatformState(pos, vel, att, rates)
    ref = PlatformReference(ref_pos, contact_force_n=force)
    limits = PROFILE.vehicle.platform
    for _ in range(steps):
        cmd = ctl.step(1.0 / PROFILE.platform.rate_hz, ref, state)
        assert math.isfinite(cmd.thrust_n) and 0.0 <= cmd.thrust_n <= limits.max_thrust_n
        for i in range(3):
            assert (
                math.isfinite(cmd.torque_nm[i]) and abs(cmd.torque_nm[i]) <= limits.max_torque_nm[i] + 1e-12
            )
            assert abs(cmd.attitude_rad[i]) <= max(PROFILE.platform.max_tilt_rad, abs(ref.yaw_rad)) + 1e-12
    weights = ctl.network_weights
    assert weights is None or np.all(np.isfinite(weights))


posture = st.tuples(st.floats(-1.0, 1.5), st.floats(0.2, 2.5), st.floats(-1.5, 1.5))


@settings(max_examples=150, deadline=None)
@given(variants, st.booleans(), posture, triple, triple, triple, st.floats(0.0, 40.0), st.integers(1, 20))
def test_arm_outputs_are_finite_and_within_torque_limits(
    variant, task, q, qd, ref_vel, ref_acc, force, steps
):
    ctl = builders.build_arm_controller(PROFILE, variant)
    kin = ctl.kinematics
    if task:
        x, z, phi = kin.forward(q)
        ref = ArmReference(ArmSpace.TASK, (x + 0.01, z - 0.02, phi), ref_vel, ref_acc)
    else:
        ref = ArmReference(ArmSpace.JOINT, (0.46, 0.79, 0.31), ref_vel, ref_acc)
    limit = PROFILE.vehicle.arm.torque_limit_nm
    for _ in range(steps):
        cmd = ctl.step(1.0 / PROFILE.arm.rate_hz, ref, ArmMeasurement(q, qd, force))
        for i in range(3):
            assert math.isfinite(cmd.torque_nm[i]) and abs(cmd.torque_nm[i]) <= limit[i]
