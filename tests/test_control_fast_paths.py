"""The unrolled 1 kHz paths give the same numbers, bit for bit, as the plain definitions.

Each fast path (``AxisLaw.terms``, the fused network passes, ``task_state``, the arm
plant's written-out RK4, the runner's approach sampling) is compared with ``==`` on
floats against the function it replaces: a study run must not change by a rounding
step when the hot path is sped up.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from companion.control.arm_kinematics import PlanarArmKinematics, mat_vec
from companion.control.rbf_network import (
    AdaptationGains,
    RBFBank,
    RBFNetwork,
    diagonal_centres,
    random_centres,
)
from companion.control.sliding_mode import AxisLaw, ReachingGains, SurfaceGains, axis_terms
from companion.profiles.profile import load_study_profile
from companion.sim.arm import ArmParams, ArmPlant
from companion.sim.contact import WallContact
from companion.sim.integrators import rk4_step_floats
from companion.study import builders
from companion.study.runner import _ArmLoop

GAINS = [
    # arm task space (boundary layer), platform paper gains (plain sgn), no robust term,
    # and gains outside the paper's ranges (the general fallback)
    (SurfaceGains(80.0, 6.3, 0.6, 1e-3), ReachingGains(7.0, 2.0, 0.6, 5 / 3, 5e-3, 0.66, 0.01)),
    (SurfaceGains(200.0, 20.0, 0.6, 1e-3), ReachingGains(600.0, 200.0, 0.6, 5 / 3, 1e-3, 1.0, 0.0)),
    (SurfaceGains(10.5, 0.5, 0.6, 1e-3), ReachingGains(2.5, 0.5, 0.6, 1.6667, 0.05, 0.0, 0.02)),
    (SurfaceGains(2.0, 1.0, 1.2, 1e-3), ReachingGains(7.0, 2.0, 1.4, 5 / 3, 5e-3, 0.3, 0.01)),
]


def _same(a: object, b: object) -> bool:
    """Equal including the sign of zero (``repr`` tells 0.0 from -0.0)."""
    return repr(a) == repr(b)


@pytest.mark.parametrize(("sg", "rg"), GAINS)
def test_axis_law_terms_are_axis_terms_bit_for_bit(sg: SurfaceGains, rg: ReachingGains) -> None:
    law = AxisLaw(sg, rg)
    rng = np.random.default_rng(11)
    for scale in (1e-5, 1e-3, 3e-2, 2.0):  # inside and outside both regularisation radii
        for e, ed, v, a in rng.uniform(-scale, scale, size=(500, 4)).tolist():
            assert _same(law.terms(e, ed, v, a), axis_terms(e, ed, v, a, sg, rg))
    for e, ed in [(0.0, 0.0), (-0.0, 0.0), (0.0, -0.0), (sg.eps, 0.0), (-sg.eps, 0.0), (0.0, rg.eps),
                  (0.0, -rg.eps), (math.inf, 0.0), (0.0, -math.inf)]:
        assert _same(law.terms(e, ed, 0.0, 0.0), axis_terms(e, ed, 0.0, 0.0, sg, rg))


def _residual_network() -> RBFNetwork:
    """The arm's ``rbfnn`` layout, with a bound and dead zone the test reaches."""
    gains = AdaptationGains(learning_rate=20.0, max_weight_norm=0.3, dead_zone=1e-2)
    return RBFNetwork(random_centres(24, 3, seed=7), 2.0, 3, gains, input_offset=np.array([0.46, 0.79, 0.31]),
                      input_scale=np.full(3, 1.0), bias_unit=True)


def _leaky_network() -> RBFNetwork:
    """Leakage: the weights move even inside the dead zone."""
    gains = AdaptationGains(5.0, leakage=0.5, dead_zone=0.01)
    return RBFNetwork(random_centres(24, 3, seed=7), 2.0, 3, gains)


def _paper_network() -> RBFNetwork:
    """The arm's ``rbfnn-paper`` layout: 15 inputs (the generic path)."""
    return RBFNetwork(diagonal_centres([-2.0, -1.0, 0.0, 1.0, 2.0], 15), 5.0, 3, AdaptationGains(0.01))


@pytest.mark.parametrize("make", [_residual_network, _leaky_network, _paper_network])
def test_fused_network_pass_is_activations_output_adapt(make: Callable[[], RBFNetwork]) -> None:
    fused, plain = make(), make()
    rng = np.random.default_rng(12)
    inputs = fused.input_count
    for k in range(400):
        x = rng.uniform(-1.5, 1.5, inputs).tolist()
        s = (rng.normal(0.0, 0.05, 3) * (rng.uniform(size=3) < 0.7)).tolist()  # some inside the dead zone
        learn = k % 5 != 0
        h = plain.activations(x)
        expected = plain.output(h)
        if learn:
            plain.adapt(h, s, 0.001)
        assert fused.output_and_adapt(x, s, 0.001, learn) == expected
        assert np.array_equal(fused.weights, plain.weights)
    assert np.linalg.norm(plain.weights) > 0.0


@pytest.mark.parametrize("bias", [False, True])
def test_fused_bank_pass_is_activations_output_adapt(bias: bool) -> None:
    gains = AdaptationGains(5.0, leakage=0.1, max_weight_norm=0.05, dead_zone=5e-4)
    scale = np.array([0.01, 0.05, 5.0, 2.0, 2.0])
    fused, plain = (RBFBank(3, diagonal_centres([-2.0, -1.0, 0.0, 1.0, 2.0], 5), 2.0, gains, scale, bias)
                    for _ in range(2))
    rng = np.random.default_rng(13)
    for _ in range(400):
        x = [rng.normal(0.0, 0.5, 5).tolist() for _ in range(3)]
        s = (rng.normal(0.0, 0.01, 3) * (rng.uniform(size=3) < 0.8)).tolist()
        h = plain.activations(x)
        expected = plain.output(h)
        plain.adapt(h, s, 0.002)
        assert fused.output_and_adapt(x, s, 0.002) == expected
        assert np.array_equal(fused.weights, plain.weights)
    assert np.abs(plain.weights).max() > 0.0


def test_task_state_is_forward_and_the_jacobian_rate() -> None:
    kin = PlanarArmKinematics((0.25, 0.25, 0.4))
    rng = np.random.default_rng(14)
    postures, rates = rng.uniform(-1.5, 1.5, (50, 3)).tolist(), rng.uniform(-2.0, 2.0, (50, 3)).tolist()
    for q, qd in zip(postures, rates, strict=True):
        pose, rate, jac, jac_dot = kin.task_state(q, qd)
        assert pose == kin.forward(q)
        assert rate == mat_vec(jac, qd)
        assert (jac, jac_dot) == kin.jacobian_and_rate(q, qd)
        assert np.array(jac) == pytest.approx(np.array(kin.jacobian(q)), abs=1e-15)


@pytest.mark.parametrize(("q0", "pressing"), [((0.46, 0.79, 0.31), True), ((0.2, 0.3, 0.1), False)])
def test_arm_plant_rk4_is_rk4_step_floats_of_its_derivative(q0: tuple[float, ...], pressing: bool) -> None:
    params = ArmParams(link_masses_kg=(0.28, 0.25, 0.2), tool_mass_kg=0.05,
                       joint_damping_nm_s=(0.01, 0.02, 0.01))
    plant = ArmPlant(params, q0=q0, qd0=(0.1, -0.2, 0.3), wall=WallContact(0.745, 5000.0, 20.0, 0.3))
    touched = False
    for k in range(200):
        tau = (0.5 * math.sin(0.01 * k), 0.3, -0.1)
        plant._tau = tau  # what step() holds over the step
        expected = rk4_step_floats(plant._deriv, plant.t_s, plant._x, 0.001)
        plant.step(0.001, tau)
        assert plant._x == expected
        touched = touched or plant.contact_force_n > 0.0
    assert touched is pressing


def test_the_runner_samples_the_approach_as_the_segment_does() -> None:
    loop = _ArmLoop(load_study_profile("paper-arm"), builders.variant_of("ngftsmc"))
    for t in np.linspace(-0.5, 5.5, 301).tolist():
        assert loop.approach_sample(t) == loop.approach.sample(t)
