"""Each control law on its own: signs, Lyapunov decrease, adaptation direction, kinematics."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from companion.control.arm_kinematics import PlanarArmKinematics, SingularJacobianError, solve3
from companion.control.arm_model import ArmModel, ArmModelParams
from companion.control.impedance import ImpedanceOuterLoop, ImpedanceParams
from companion.control.platform_controller import contact_force_from_pitch, contact_pitch_rad
from companion.control.rbf_network import (
    AdaptationGains,
    RBFBank,
    RBFNetwork,
    diagonal_centres,
    random_centres,
)
from companion.control.sliding_mode import (
    ReachingGains,
    SurfaceGains,
    ngftsmc_acceleration,
    reaching,
    sig_power,
    sig_power_slope,
    surface,
    switching,
)
from companion.control.trajectory import QuinticSegment, quintic_blend

LENGTHS = (0.25, 0.25, 0.4)


# ------------------------------------------------------------------ sliding mode
@pytest.mark.parametrize("p", [0.6, 3 / 5, 0.2, 5 / 3])
def test_sig_power_is_exact_outside_eps_odd_and_c1(p: float) -> None:
    eps = 1e-3
    for x in (2e-3, 0.01, 0.5, 3.0):
        assert sig_power(x, p, eps) == pytest.approx(x**p, rel=1e-12)
        assert sig_power(-x, p, eps) == pytest.approx(-(x**p), rel=1e-12)
    # value and slope continuous across the regularisation radius
    below, above = sig_power(eps * (1 - 1e-9), p, eps), sig_power(eps * (1 + 1e-9), p, eps)
    assert below == pytest.approx(above, rel=1e-6)
    s_below, s_above = sig_power_slope(eps * (1 - 1e-9), p, eps), sig_power_slope(eps * (1 + 1e-9), p, eps)
    assert s_below == pytest.approx(s_above, rel=1e-6)


def test_sig_power_slope_matches_finite_differences_and_is_bounded_at_zero() -> None:
    p, eps, h = 0.6, 1e-3, 1e-9
    for x in np.linspace(-3e-3, 3e-3, 61):
        fd = (sig_power(x + h, p, eps) - sig_power(x - h, p, eps)) / (2 * h)
        assert sig_power_slope(x, p, eps) == pytest.approx(fd, rel=1e-4, abs=1e-3)
    # the unregularised slope p |x|^(p-1) is infinite at 0 (erratum 2); ours is finite
    assert math.isfinite(sig_power_slope(0.0, p, eps))
    assert sig_power_slope(0.0, p, eps) == pytest.approx(0.5 * (3 - p) * eps ** (p - 1))


def test_switching_is_sgn_without_boundary_layer_and_saturates_with_one() -> None:
    assert switching(0.3, 0.0) == 1.0 and switching(-1e-9, 0.0) == -1.0 and switching(0.0, 0.0) == 0.0
    assert switching(0.05, 0.1) == pytest.approx(0.5)
    assert switching(5.0, 0.1) == 1.0 and switching(-5.0, 0.1) == -1.0


def test_surface_and_reaching_signs_follow_the_error() -> None:
    sg = SurfaceGains(alpha1=10.0, beta1=2.0, power=0.6, eps=1e-3)
    rg = ReachingGains(alpha2=5.0, beta2=1.0, mu2=0.6, nu2=5 / 3, eps=1e-3, robust=0.5, boundary_layer=0.01)
    assert surface(0.1, 0.0, sg) > 0 and surface(-0.1, 0.0, sg) < 0
    assert surface(0.0, 0.2, sg) == pytest.approx(0.2)
    for s in (-2.0, -0.01, -1e-6, 1e-6, 0.01, 2.0):
        assert math.copysign(1.0, reaching(s, rg)) == math.copysign(1.0, s)
    # monotone in s
    values = [reaching(s, rg) for s in np.linspace(-1, 1, 201)]
    assert all(b > a for a, b in itertools.pairwise(values))


def test_lyapunov_function_decreases_on_a_scalar_plant_with_bounded_disturbance() -> None:
    """x_dd = u + d, |d| <= 0.4 < D: V = s^2/2 decreases outside the boundary layer (Eq. 22)."""
    sg = SurfaceGains(alpha1=5.0, beta1=2.0, power=0.6, eps=1e-3)
    rg = ReachingGains(alpha2=4.0, beta2=1.0, mu2=0.6, nu2=5 / 3, eps=1e-3, robust=0.5, boundary_layer=0.005)
    x, v, dt = 0.8, -0.5, 1e-4
    v_prev = None
    reached_at = None
    for k in range(60_000):
        t = k * dt
        d = 0.4 * math.sin(3.0 * t)
        u, s = ngftsmc_acceleration(x, v, 0.0, sg, rg)  # desired x_d = 0
        lyap = 0.5 * s * s
        if v_prev is not None and abs(s) > rg.boundary_layer:
            assert lyap < v_prev, f"V rose at t={t:.4f}: {v_prev} -> {lyap}"
        v_prev = lyap
        if reached_at is None and abs(s) <= rg.boundary_layer:
            reached_at = t
        v += (u + d) * dt
        x += v * dt
    assert reached_at is not None and reached_at < 1.0
    assert abs(x) < 1e-3  # then slides to the origin


# ------------------------------------------------------------------ RBF network
def test_rbf_activation_is_gaussian_of_the_normalised_input() -> None:
    centres = np.array([[0.0, 0.0], [1.0, -1.0]])
    net = RBFNetwork(
        centres,
        width=2.0,
        outputs=1,
        gains=AdaptationGains(1.0),
        input_offset=np.array([1.0, 1.0]),
        input_scale=np.array([2.0, 2.0]),
    )
    h = net.activations(np.array([3.0, -1.0]))  # normalised: (1, -1)
    assert h[0] == pytest.approx(math.exp(-2.0 / 4.0))
    assert h[1] == pytest.approx(1.0)


def test_adaptive_law_moves_the_output_against_the_sliding_variable() -> None:
    """W_hat_dot = -Gamma h s^T (Eq. 54 read for W_hat): s > 0 means too much, so less."""
    net = RBFNetwork(random_centres(8, 3, seed=1), 1.5, 2, AdaptationGains(2.0), bias_unit=True)
    x = np.array([0.1, -0.2, 0.3])
    h = np.array(net.activations(x))
    before = np.array(net.output(h))
    net.adapt(h, np.array([0.5, -0.25]), dt=0.01)
    after = np.array(net.output(h))
    assert after[0] < before[0] and after[1] > before[1]
    # exactly the Euler step of the law
    expected = before - 0.01 * 2.0 * float(h @ h) * np.array([0.5, -0.25])
    assert after == pytest.approx(expected)


def test_projection_bounds_the_weights_and_dead_zone_freezes_them() -> None:
    gains = AdaptationGains(learning_rate=100.0, max_weight_norm=0.5, dead_zone=0.01)
    net = RBFNetwork(diagonal_centres([-1.0, 0.0, 1.0], 2), 1.0, 1, gains, bias_unit=True)
    h = net.activations(np.zeros(2))
    for _ in range(100):
        net.adapt(h, np.array([1.0]), dt=0.01)
    assert np.linalg.norm(net.weights) == pytest.approx(0.5)
    frozen = net.weights.copy()
    net.adapt(h, np.array([0.005]), dt=0.01)
    assert np.array_equal(net.weights, frozen)


def test_rbf_bank_channels_adapt_independently() -> None:
    bank = RBFBank(3, diagonal_centres([-2, -1, 0, 1, 2], 5), 5.0, AdaptationGains(1.0))
    x = np.zeros((3, 5))
    h = bank.activations(x)
    bank.adapt(h, np.array([1.0, 0.0, -1.0]), dt=0.1)
    out = bank.output(h)
    assert out[0] < 0 and out[1] == 0.0 and out[2] > 0


# ------------------------------------------------------------------ kinematics and model
def _random_postures(n: int, seed: int = 3) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.5, 1.5, size=(n, 3))


def test_jacobian_and_its_rate_match_finite_differences() -> None:
    kin = PlanarArmKinematics(LENGTHS)
    h = 1e-6
    rng = np.random.default_rng(4)
    for q in _random_postures(10):
        jac = np.array(kin.jacobian(q))
        for j in range(3):
            dq = np.zeros(3)
            dq[j] = h
            fd = (np.array(kin.forward(q + dq)) - np.array(kin.forward(q - dq))) / (2 * h)
            assert jac[:, j] == pytest.approx(fd, abs=1e-8)
        qd = rng.uniform(-2, 2, 3)
        jac2, jac_dot = kin.jacobian_and_rate(q, qd)
        assert np.array(jac2) == pytest.approx(jac)
        fd_dot = (np.array(kin.jacobian(q + h * qd)) - np.array(kin.jacobian(q - h * qd))) / (2 * h)
        assert np.array(jac_dot) == pytest.approx(fd_dot, abs=1e-7)


def test_jacobian_determinant_is_l1_l2_sin_q2_so_the_start_posture_is_singular() -> None:
    kin = PlanarArmKinematics(LENGTHS)
    for q in _random_postures(5):
        assert np.linalg.det(np.array(kin.jacobian(q))) == pytest.approx(
            LENGTHS[0] * LENGTHS[1] * math.sin(q[1])
        )
    with pytest.raises(SingularJacobianError):
        solve3(kin.jacobian((0.0, 0.0, 0.0)), (1.0, 0.0, 0.0))


def test_inverse_kinematics_round_trip_and_the_paper_posture() -> None:
    kin = PlanarArmKinematics(LENGTHS)
    q = kin.inverse(0.7479, -0.3072, 1.56)
    assert q == pytest.approx((0.46, 0.79, 0.31), abs=0.005)  # Section 5.2.2
    for q0 in _random_postures(10):
        if abs(math.sin(q0[1])) < 0.1:
            continue
        q1 = kin.inverse(*kin.forward(q0), elbow=math.copysign(1.0, q0[1]))
        assert np.array(kin.forward(q1)) == pytest.approx(np.array(kin.forward(q0)), abs=1e-9)
    with pytest.raises(ValueError, match="out of reach"):
        kin.inverse(2.0, 0.0, 1.5)


def test_nominal_arm_model_is_a_valid_rigid_body_model() -> None:
    model = ArmModel(ArmModelParams(tool_mass_kg=0.1))
    rng = np.random.default_rng(5)
    h = 1e-6
    for q in _random_postures(6):
        qd = rng.uniform(-2, 2, 3)
        b = model.mass_matrix(q)
        assert b == pytest.approx(b.T)
        assert np.all(np.linalg.eigvalsh(b) > 0)
        b_dot = (model.mass_matrix(q + h * qd) - model.mass_matrix(q - h * qd)) / (2 * h)
        skew = b_dot - 2 * model.coriolis_matrix(q, qd)
        assert skew == pytest.approx(-skew.T, abs=1e-8)  # Eq. 53
        qdd = rng.uniform(-3, 3, 3)
        tau = model.inverse_dynamics(q, qd, qd, qdd)
        expected = b @ qdd + model.coriolis_matrix(q, qd) @ qd + model.gravity_torque(q)
        assert np.array(tau) == pytest.approx(expected, abs=1e-10)


def test_gravity_torque_is_the_gradient_of_the_potential() -> None:
    p = ArmModelParams()
    model = ArmModel(p)
    kin = PlanarArmKinematics(p.link_lengths_m)

    def potential(q: np.ndarray) -> float:
        th = np.cumsum(q)
        z_joint, energy = 0.0, 0.0
        for m, length, t in zip(p.link_masses_kg, p.link_lengths_m, th, strict=True):
            energy += m * p.gravity_m_s2 * (z_joint - 0.5 * length * math.cos(t))
            z_joint -= length * math.cos(t)
        return energy

    h = 1e-6
    for q in _random_postures(5):
        grad = [(potential(q + h * e) - potential(q - h * e)) / (2 * h) for e in np.eye(3)]
        assert model.gravity_torque(q) == pytest.approx(np.array(grad), abs=1e-7)
        assert kin.forward(q)[2] == pytest.approx(float(np.sum(q)))


# ------------------------------------------------------------------ impedance, compensation, trajectories
def test_impedance_reference_has_the_dc_gains_of_eq_40() -> None:
    """Free (no measured force): delta_r = delta_t + F/k_t + F/k; pressing F: delta_t + F/k_t."""
    params = ImpedanceParams()
    loop = ImpedanceOuterLoop(params, dt=1e-3)
    wall = 0.75
    for _ in range(20_000):
        x, xd, _ = loop.step(wall, 5.0, 0.0, 0.0)
    assert x - wall == pytest.approx(5.0 / 10_000 + 5.0 / 1_000, rel=1e-4)  # 5.5 mm (paper-notes 7)
    assert abs(xd) < 1e-6
    loop.reset()
    for _ in range(20_000):
        x, _, _ = loop.step(wall, 5.0, 0.0, 5.0)
    assert x - wall == pytest.approx(5.0 / 10_000, rel=1e-6)


def test_contact_pitch_of_eq_12_inverts_eq_11() -> None:
    theta = contact_pitch_rad(5.0, 2.32, 9.8)
    assert theta == pytest.approx(math.atan(5.0 / (2.32 * 9.8)))
    assert contact_force_from_pitch(theta, 2.32, 9.8) == pytest.approx(5.0)


def test_quintic_has_zero_rate_and_acceleration_at_both_ends_and_consistent_derivatives() -> None:
    for t in (0.0, 2.0):
        _b, bd, bdd = quintic_blend(t, 0.0, 2.0)
        assert bd == 0.0 and bdd == 0.0
    assert quintic_blend(2.0, 0.0, 2.0)[0] == 1.0
    seg = QuinticSegment(1.0, 4.0, (0.0, 1.0), (2.0, -1.0))
    h = 1e-6
    for t in (1.5, 2.7, 4.9):
        _p0, v0, a0 = seg.sample(t)
        pp, vp, _ = seg.sample(t + h)
        pm, vm, _ = seg.sample(t - h)
        for i in range(2):
            assert v0[i] == pytest.approx((pp[i] - pm[i]) / (2 * h), rel=1e-5)
            assert a0[i] == pytest.approx((vp[i] - vm[i]) / (2 * h), rel=1e-4)


def test_the_one_call_channel_terms_equal_the_separate_laws() -> None:
    from companion.control.sliding_mode import axis_terms, surface_rate_term

    sg = SurfaceGains(alpha1=50.0, beta1=5.0, power=0.6, eps=1e-3)
    rg = ReachingGains(alpha2=7.0, beta2=2.0, mu2=0.6, nu2=5 / 3, eps=5e-3, robust=0.66, boundary_layer=0.01)
    rng = np.random.default_rng(8)
    for e, ed, v, a in rng.uniform(-0.02, 0.02, size=(50, 4)):
        s, v_r, a_r, k = axis_terms(e, ed, v, a, sg, rg)
        assert s == pytest.approx(surface(e, ed, sg))
        assert v_r == pytest.approx(v - (s - ed))
        assert a_r == pytest.approx(a - surface_rate_term(e, ed, sg))
        assert k == pytest.approx(reaching(s, rg))


@pytest.mark.parametrize("q", [(0.0, 0.0, 0.0), (0.4, -1.1, 0.7), (-1.2, 2.0, -0.3)])
def test_free_base_inertia_is_the_arm_inertia_less_what_the_body_takes(q: tuple[float, float, float]) -> None:
    """B_red = B - b b^T / (I_b + B_00): its inverse is B^-1 + e1 e1^T / I_b (joint 1's
    torque also turns the body back), and its joint-1 entry is the series inertia."""
    model = ArmModel(ArmModelParams(tool_mass_kg=0.1))
    body = 0.032
    big = model.mass_matrix(q)
    assert model.mass_matrix_column0(q) == pytest.approx(tuple(big[:, 0]), rel=1e-12)
    reduced = big + np.column_stack([model.free_base_inertial_correction(q, e, body) for e in np.eye(3)])
    e1 = np.zeros((3, 3))
    e1[0, 0] = 1.0 / body
    assert reduced @ (np.linalg.inv(big) + e1) == pytest.approx(np.eye(3), abs=1e-9)
    assert reduced[0, 0] == pytest.approx(big[0, 0] * body / (big[0, 0] + body), rel=1e-12)
