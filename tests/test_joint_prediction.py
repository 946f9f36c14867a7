"""The joint predictor across the servos' one-period command delay (VehicleController.predict_joints):
the cofactor forward dynamics against the mass matrix, and one predicted period against
the arm plant (an independent model: sim/arm.py) integrated over that period."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control.vehicle_controller import Pose
from companion.profiles.app_profile import load_app_profile
from companion.sim.arm import ArmParams, ArmPlant
from companion.study import builders

angles = st.floats(-2.5, 2.5)
torques = st.floats(-5.0, 5.0)


def _controller(delay: int):  # type: ignore[no-untyped-def]
    profile = load_app_profile(None, [f"estimation.joint_command_delay_ticks={delay}"])
    return builders.build_vehicle_controller(profile, builders.variant_of("ngftsmc"))


@settings(max_examples=50, deadline=None)
@given(st.tuples(angles, angles, angles), st.tuples(torques, torques, torques))
def test_the_cofactor_solve_is_the_mass_matrix_solve(q, rhs) -> None:  # type: ignore[no-untyped-def]
    model = _controller(0).arm.model
    expected = np.linalg.solve(model.mass_matrix(q), np.asarray(rhs))
    assert np.allclose(model.solve_mass_matrix3(q, rhs), expected, rtol=1e-10, atol=1e-12)


LEVEL = Pose((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def test_without_the_delay_the_joints_pass_through() -> None:
    q, qd = (0.4, 0.8, 0.3), (0.2, -0.1, 0.05)
    assert _controller(0).predict_joints(0.001, LEVEL, q, qd, 1.0) == (q, qd)


def test_one_predicted_period_matches_the_plant_over_that_period() -> None:
    vc = _controller(1)
    v = load_app_profile(None).vehicle.arm
    plant = ArmPlant(ArmParams(link_masses_kg=v.link_masses_kg, link_lengths_m=v.link_lengths_m),
                     q0=(0.4, 0.8, 0.3), qd0=(0.3, -0.2, 0.1))
    tau = (1.5, 0.8, 0.2)
    vc.last_arm_torque = tau  # the command sent last period: it acts during the next one
    q0, qd0 = tuple(plant.q), tuple(plant.qd)
    q_pred, qd_pred = vc.predict_joints(0.001, LEVEL, q0, qd0, 0.0)
    plant.step(0.001, tau)
    # the plant's own accelerations over 1 ms: the prediction is a Taylor step of the same
    # dynamics, exact to O(dt^3) in angle and O(dt^2) in rate
    assert np.allclose(q_pred, plant.q, atol=1e-7)
    assert np.allclose(qd_pred, plant.qd, atol=2e-4)
    # and it moved: the held state would be off by the rate times the period
    assert not np.allclose(q0, plant.q, atol=1e-5)
    assert abs(qd_pred[0] - plant.qd[0]) < 0.1 * abs(plant.qd[0] - qd0[0])


@pytest.mark.parametrize("pitch", [0.0, 0.2])
def test_the_prediction_is_in_the_level_frame(pitch: float) -> None:
    """A body pitched by ``pitch`` with the arm's level-frame state the same: the same
    level-frame prediction (joint 1 offset by the pitch, its rate by the pitch rate)."""
    vc = _controller(1)
    vc.last_arm_torque = (1.0, 0.5, 0.1)
    pose = Pose((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), (0.0, pitch, 0.0), (0.0, 0.3, 0.0))
    q_level, qd_level = (0.4, 0.8, 0.3), (0.1, 0.2, 0.0)
    q = (q_level[0] + pitch, q_level[1], q_level[2])
    qd = (qd_level[0] + 0.3, qd_level[1], qd_level[2])
    qp, qdp = vc.predict_joints(0.001, pose, q, qd, 0.0)
    ql, qdl = vc.level_joints(pose, qp, qdp)
    ref_q, ref_qd = vc.predict_joints(0.001, LEVEL, q_level, qd_level, 0.0)
    assert np.allclose(ql, ref_q, atol=1e-12) and np.allclose(qdl, ref_qd, atol=1e-12)
