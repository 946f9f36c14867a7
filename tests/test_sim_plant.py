"""Tests of the simulated plant: integrators, quadrotor, arm model and plant, wall contact."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.sim.arm import (
    ArmParams,
    ArmPlant,
    coriolis_matrix,
    forward_kinematics,
    gravity_torque,
    jacobian,
    mass_matrix,
    potential_energy,
)
from companion.sim.contact import WallContact
from companion.sim.integrators import rk4_step, rk4_step_floats
from companion.sim.quadrotor import (
    QuadrotorParams,
    QuadrotorPlant,
    body_rate_from_euler_rate,
    euler_from_quaternion,
    euler_from_rotation,
    euler_rate_from_body_rate,
    quaternion_from_euler,
    rotation_from_euler,
    rotation_from_quaternion,
)

SIM_DIR = Path(__file__).resolve().parents[1] / "sim"
PLANT_MODULES = (
    "integrators.py",
    "quadrotor.py",
    "arm.py",
    "contact.py",
    "coupled.py",
    "disturbance.py",
    "sensors.py",
)
STDLIB_ALLOWED = {"__future__", "math", "dataclasses", "collections", "typing"}

angles = st.floats(-math.pi + 1e-3, math.pi - 1e-3)
pitches = st.floats(-math.pi / 2 + 1e-2, math.pi / 2 - 1e-2)
joint_angles = st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3)
joint_rates = st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3)


# --------------------------------------------------------------------------------------
# Import rule: the plant knows numpy, the stdlib, drivers.base and itself only.
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("module", PLANT_MODULES)
def test_plant_module_imports_only_numpy_stdlib_and_sim(module: str) -> None:
    tree = ast.parse((SIM_DIR / module).read_text())
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{module}: relative import"
            names = [node.module or ""]
        for name in names:
            top = name.split(".")[0]
            ok = (
                top in STDLIB_ALLOWED
                or top == "numpy"
                or name.startswith("companion.sim.")
                or name == "companion.drivers.base"
            )
            assert ok, f"sim/{module} imports {name}"


# --------------------------------------------------------------------------------------
# Integrators
# --------------------------------------------------------------------------------------


def test_rk4_is_exact_for_quartic_and_fourth_order_on_exponential() -> None:
    # dx/dt = 4 t^3 has the exact solution t^4, which classical RK4 integrates exactly.
    x = np.array([0.0])
    t = 0.0
    for _ in range(10):
        x = rk4_step(lambda tt, _x: np.array([4.0 * tt**3]), t, x, 0.1)
        t += 0.1
    assert x[0] == pytest.approx(1.0, abs=1e-12)

    def error(dt: float) -> float:
        y = [1.0]
        for i in range(round(1.0 / dt)):
            y = rk4_step_floats(lambda _t, v: [-v[0]], i * dt, y, dt)
        return abs(y[0] - math.exp(-1.0))

    ratio = error(0.1) / error(0.05)
    assert 14.0 < ratio < 18.0  # halving the step divides the error by 2^4


def test_float_and_vector_rk4_agree() -> None:
    def f_vec(t: float, x: np.ndarray) -> np.ndarray:
        return np.array([x[1], -math.sin(x[0]) + 0.1 * t])

    def f_flt(t: float, x: list[float] | tuple[float, ...]) -> list[float]:
        return [x[1], -math.sin(x[0]) + 0.1 * t]

    a = rk4_step(f_vec, 0.3, np.array([1.0, 0.5]), 0.01)
    b = rk4_step_floats(f_flt, 0.3, [1.0, 0.5], 0.01)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)


# --------------------------------------------------------------------------------------
# Quadrotor
# --------------------------------------------------------------------------------------


def test_hover_with_thrust_mg_keeps_the_vehicle_still() -> None:
    params = QuadrotorParams()
    quad = QuadrotorPlant(params, position_m=(1.0, -2.0, 3.0), yaw_rad=0.7, ground=True)
    hover = params.mass_kg * params.gravity_m_s2
    for _ in range(2000):
        quad.step(1e-3, hover, (0.0, 0.0, 0.0))
    np.testing.assert_allclose(quad.position_m, [1.0, -2.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(quad.velocity_m_s, 0.0, atol=1e-12)
    np.testing.assert_allclose(quad.attitude_rad, [0.0, 0.0, 0.7], atol=1e-12)
    assert quad.t_s == pytest.approx(2.0)


def test_free_fall_with_zero_thrust_without_ground() -> None:
    params = QuadrotorParams()
    quad = QuadrotorPlant(params, position_m=(0.0, 0.0, 1.0), ground=False)
    for _ in range(1000):
        quad.step(1e-3, 0.0, (0.0, 0.0, 0.0))
    g = params.gravity_m_s2
    assert quad.position_m[2] == pytest.approx(1.0 - 0.5 * g, abs=1e-9)
    assert quad.velocity_m_s[2] == pytest.approx(-g, abs=1e-9)
    assert quad.position_m[2] < 0.0  # no ground: it fell through z = 0


def test_torque_free_rotation_conserves_angular_momentum_and_energy() -> None:
    params = QuadrotorParams(inertia_kg_m2=(0.03, 0.04, 0.05), gravity_m_s2=0.0)
    quad = QuadrotorPlant(params, position_m=(0.0, 0.0, 1.0), ground=False)
    quad.set_state(body_rate_rad_s=(2.0, 0.3, 1.0), attitude_rad=(0.2, -0.1, 0.5))
    h_body0 = np.linalg.norm(quad.body_angular_momentum())
    h_world0 = quad.rotation @ quad.body_angular_momentum()
    energy0 = quad.kinetic_energy()
    for _ in range(20000):
        quad.step(1e-4, 0.0, (0.0, 0.0, 0.0))
    # The body rates really changed (the intermediate axis makes the motion non-trivial).
    assert np.linalg.norm(quad.body_rate_rad_s - [2.0, 0.3, 1.0]) > 0.1
    assert np.linalg.norm(quad.body_angular_momentum()) == pytest.approx(h_body0, rel=1e-9)
    assert quad.kinetic_energy() == pytest.approx(energy0, rel=1e-9)
    np.testing.assert_allclose(quad.rotation @ quad.body_angular_momentum(), h_world0, atol=1e-9)


def test_rotor_gyroscopic_term_couples_roll_rate_into_pitch() -> None:
    params = QuadrotorParams(rotor_inertia_kg_m2=1e-4, rotor_speed_rad_s=500.0)
    quad = QuadrotorPlant(params, position_m=(0.0, 0.0, 5.0), ground=False)
    quad.set_state(body_rate_rad_s=(1.0, 0.0, 0.0))
    dt = 1e-4
    quad.step(dt, 0.0, (0.0, 0.0, 0.0))
    # I_yy q_dot = + J_r Omega p (gyroscopic torque -w x (J_r Omega e3)).
    expected_q_dot = 1e-4 * 500.0 * 1.0 / 0.032
    assert quad.body_rate_rad_s[1] / dt == pytest.approx(expected_q_dot, rel=1e-3)


@settings(max_examples=200, deadline=None)
@given(angles, pitches, angles)
def test_euler_helpers_round_trip(roll: float, pitch: float, yaw: float) -> None:
    rot = rotation_from_euler(roll, pitch, yaw)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(euler_from_rotation(rot), [roll, pitch, yaw], atol=1e-9)
    quat = quaternion_from_euler(roll, pitch, yaw)
    np.testing.assert_allclose(rotation_from_quaternion(quat), rot, atol=1e-12)
    np.testing.assert_allclose(euler_from_quaternion(quat), [roll, pitch, yaw], atol=1e-9)


@settings(max_examples=50, deadline=None)
@given(angles, pitches, angles)
def test_rotation_is_rz_ry_rx(roll: float, pitch: float, yaw: float) -> None:
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
        math.cos(yaw), math.sin(yaw),
    )
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    np.testing.assert_allclose(rotation_from_euler(roll, pitch, yaw), rz @ ry @ rx, atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(angles, pitches, angles, st.lists(st.floats(-3, 3), min_size=3, max_size=3))
def test_euler_rate_conversions_are_inverse(
    roll: float, pitch: float, yaw: float, rates: list[float]
) -> None:
    att = (roll, pitch, yaw)
    back = body_rate_from_euler_rate(att, euler_rate_from_body_rate(att, rates))
    np.testing.assert_allclose(back, rates, atol=1e-9 / math.cos(pitch) ** 2)


def test_euler_rate_matches_finite_difference_of_attitude() -> None:
    quad = QuadrotorPlant(QuadrotorParams(gravity_m_s2=0.0), position_m=(0, 0, 1), ground=False)
    quad.set_state(attitude_rad=(0.3, -0.4, 1.0), body_rate_rad_s=(0.5, -0.7, 0.9))
    dt = 1e-5
    before = quad.attitude_rad
    rate = quad.euler_rate_rad_s
    quad.step(dt, 0.0, (0.0, 0.0, 0.0))
    after = quad.attitude_rad
    midpoint_rate = 0.5 * (rate + quad.euler_rate_rad_s)
    np.testing.assert_allclose((after - before) / dt, midpoint_rate, atol=1e-8)


def test_positive_pitch_accelerates_towards_plus_x() -> None:
    params = QuadrotorParams()
    quad = QuadrotorPlant(params, position_m=(0.0, 0.0, 2.0), ground=False)
    pitch = 0.1
    quad.set_state(attitude_rad=(0.0, pitch, 0.0))
    thrust = params.mass_kg * params.gravity_m_s2 / math.cos(pitch)
    for _ in range(100):
        quad.step(1e-3, thrust, (0.0, 0.0, 0.0))
    g = params.gravity_m_s2
    assert quad.velocity_m_s[0] == pytest.approx(g * math.tan(pitch) * 0.1, rel=1e-9)
    assert quad.velocity_m_s[1] == pytest.approx(0.0, abs=1e-12)
    assert quad.velocity_m_s[2] == pytest.approx(0.0, abs=1e-12)


def test_positive_roll_accelerates_towards_minus_y() -> None:
    quad = QuadrotorPlant(QuadrotorParams(), position_m=(0.0, 0.0, 2.0), ground=False)
    quad.set_state(attitude_rad=(0.1, 0.0, 0.0))
    quad.step(1e-2, 30.0, (0.0, 0.0, 0.0))
    assert quad.velocity_m_s[1] < -1e-3


def test_ground_holds_a_resting_vehicle_and_takeoff_above_weight() -> None:
    params = QuadrotorParams()
    weight = params.mass_kg * params.gravity_m_s2
    quad = QuadrotorPlant(params, position_m=(0.5, 0.0, 0.0), yaw_rad=0.3, ground=True)
    assert quad.on_ground
    for _ in range(500):
        quad.step(1e-3, 0.9 * weight, (0.1, -0.1, 0.05))
    np.testing.assert_array_equal(quad.position_m, [0.5, 0.0, 0.0])
    np.testing.assert_array_equal(quad.velocity_m_s, [0.0, 0.0, 0.0])
    np.testing.assert_allclose(quad.attitude_rad, [0.0, 0.0, 0.3], atol=1e-15)
    np.testing.assert_array_equal(quad.body_rate_rad_s, [0.0, 0.0, 0.0])
    assert quad.t_s == pytest.approx(0.5)
    for _ in range(500):
        quad.step(1e-3, 1.2 * weight, (0.0, 0.0, 0.0))
    assert not quad.on_ground
    assert quad.velocity_m_s[2] == pytest.approx(0.2 * params.gravity_m_s2 * 0.5, rel=1e-6)


def test_landing_stops_the_vehicle_on_the_ground() -> None:
    quad = QuadrotorPlant(QuadrotorParams(), position_m=(0.0, 0.0, 0.2), ground=True)
    quad.set_state(attitude_rad=(0.05, 0.05, 0.0))
    for _ in range(1000):
        quad.step(1e-3, 0.0, (0.0, 0.0, 0.0))
    assert quad.on_ground
    assert quad.position_m[2] == 0.0
    np.testing.assert_array_equal(quad.velocity_m_s, [0.0, 0.0, 0.0])


def test_thrust_and_torque_are_clipped() -> None:
    params = QuadrotorParams(gravity_m_s2=0.0, max_thrust_n=10.0, max_torque_nm=(0.1, 0.1, 0.1))
    quad = QuadrotorPlant(params, position_m=(0, 0, 1), ground=False)
    quad.step(0.1, 1000.0, (5.0, 0.0, 0.0))
    assert quad.velocity_m_s[2] == pytest.approx(10.0 / params.mass_kg * 0.1, rel=1e-3)
    assert quad.body_rate_rad_s[0] == pytest.approx(0.1 / 0.032 * 0.1, rel=1e-12)
    other = QuadrotorPlant(params, position_m=(0, 0, 1), ground=False)
    other.step(0.1, 0.0, (0.0, -5.0, 0.0))
    assert other.body_rate_rad_s[1] == pytest.approx(-0.1 / 0.032 * 0.1, rel=1e-12)
    other.step(0.1, 0.0, (0.0, 0.0, 5.0))
    assert other.body_rate_rad_s[2] == pytest.approx(0.1 / 0.048 * 0.1, rel=1e-3)
    quad.step(0.1, -50.0, (0.0, 0.0, 0.0))  # negative thrust is clipped to zero
    assert quad.velocity_m_s[2] == pytest.approx(10.0 / params.mass_kg * 0.1, rel=1e-3)


def test_external_force_and_drag() -> None:
    params = QuadrotorParams(gravity_m_s2=0.0, linear_drag_n_s_m=0.5)
    quad = QuadrotorPlant(params, position_m=(0, 0, 1), ground=False)
    for _ in range(10000):
        quad.step(1e-3, 0.0, (0.0, 0.0, 0.0), ext_force_world_n=(1.0, 0.0, 0.0))
    # Terminal velocity F / c_d after many time constants (m / c_d = 4.64 s).
    assert quad.velocity_m_s[0] == pytest.approx(2.0 * (1 - math.exp(-10 / 4.64)), rel=1e-3)


# --------------------------------------------------------------------------------------
# Arm model
# --------------------------------------------------------------------------------------

ARM = ArmParams(tool_mass_kg=0.1)


def _com_positions(params: ArmParams, q: np.ndarray) -> list[np.ndarray]:
    """Independent computation of link centres of mass and the tool (x, z)."""
    theta = np.cumsum(q)
    joint = np.zeros(2)
    points = []
    for length, th in zip(params.link_lengths_m, theta, strict=True):
        direction = np.array([math.sin(th), -math.cos(th)])
        points.append(joint + 0.5 * length * direction)
        joint = joint + length * direction
    points.append(joint)
    return points


def _numerical_mass_matrix(params: ArmParams, q: np.ndarray) -> np.ndarray:
    """B = sum m J_c^T J_c + I J_w^T J_w with COM Jacobians by finite differences."""
    h = 1e-6
    masses = [*params.link_masses_kg, params.tool_mass_kg]
    inertias = [m * length**2 / 12 for m, length in zip(
        params.link_masses_kg, params.link_lengths_m, strict=True)] + [0.0]
    jacs = [np.zeros((2, 3)) for _ in masses]
    for j in range(3):
        dq = np.zeros(3)
        dq[j] = h
        plus, minus = _com_positions(params, q + dq), _com_positions(params, q - dq)
        for k in range(4):
            jacs[k][:, j] = (plus[k] - minus[k]) / (2 * h)
    b = np.zeros((3, 3))
    for k in range(4):
        j_w = np.array([1.0 if j <= min(k, 2) else 0.0 for j in range(3)])
        b += masses[k] * jacs[k].T @ jacs[k] + inertias[k] * np.outer(j_w, j_w)
    return b


@settings(max_examples=50, deadline=None)
@given(joint_angles)
def test_mass_matrix_is_spd_and_matches_com_jacobians(q: list[float]) -> None:
    b = mass_matrix(ARM, q)
    np.testing.assert_allclose(b, b.T, atol=1e-15)
    assert np.min(np.linalg.eigvalsh(b)) > 0.0
    np.testing.assert_allclose(b, _numerical_mass_matrix(ARM, np.array(q)), atol=1e-8)


@settings(max_examples=50, deadline=None)
@given(joint_angles, joint_rates)
def test_bdot_minus_2c_is_skew_symmetric(q: list[float], qd: list[float]) -> None:
    qa, qda = np.array(q), np.array(qd)
    h = 1e-6
    b_dot = (mass_matrix(ARM, qa + h * qda) - mass_matrix(ARM, qa - h * qda)) / (2 * h)
    n = b_dot - 2.0 * coriolis_matrix(ARM, q, qd)
    scale = 1.0 + float(np.max(np.abs(b_dot)))
    np.testing.assert_allclose(n + n.T, 0.0, atol=1e-7 * scale)
    # And C qd is the true velocity-product term: B_dot qd - 1/2 d(qd^T B qd)/dq.
    grad = np.zeros(3)
    for j in range(3):
        dq = np.zeros(3)
        dq[j] = h
        grad[j] = qda @ (mass_matrix(ARM, qa + dq) - mass_matrix(ARM, qa - dq)) @ qda / (2 * h)
    expected = b_dot @ qda - 0.5 * grad
    np.testing.assert_allclose(coriolis_matrix(ARM, q, qd) @ qda, expected, atol=1e-6 * scale)


@settings(max_examples=50, deadline=None)
@given(joint_angles)
def test_gravity_torque_is_gradient_of_potential(q: list[float]) -> None:
    qa = np.array(q)
    masses = [*ARM.link_masses_kg, ARM.tool_mass_kg]
    g = ARM.gravity_m_s2

    def potential(qq: np.ndarray) -> float:
        return sum(m * g * p[1] for m, p in zip(masses, _com_positions(ARM, qq), strict=True))

    h = 1e-6
    grad = np.array([
        (potential(qa + h * e) - potential(qa - h * e)) / (2 * h) for e in np.eye(3)
    ])
    np.testing.assert_allclose(gravity_torque(ARM, q), grad, atol=1e-7)
    assert potential_energy(ARM, q) == pytest.approx(potential(qa), abs=1e-12)
    # A sideways gravity vector rotates the problem: V(q) under (g, 0) is V(q - pi/2) ...
    side = gravity_torque(ARM, qa, gravity_xz=(g, 0.0))
    shifted = gravity_torque(ARM, qa - np.array([math.pi / 2, 0.0, 0.0]))
    np.testing.assert_allclose(side, shifted, atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(joint_angles)
def test_jacobian_matches_finite_differences(q: list[float]) -> None:
    qa = np.array(q)
    h = 1e-6
    def fk(qq: np.ndarray) -> np.ndarray:
        return np.array(forward_kinematics(ARM, qq))

    numeric = np.column_stack([(fk(qa + h * e) - fk(qa - h * e)) / (2 * h) for e in np.eye(3)])
    np.testing.assert_allclose(jacobian(ARM, q), numeric, atol=1e-8)
    l1, l2, _ = ARM.link_lengths_m
    assert np.linalg.det(jacobian(ARM, q)) == pytest.approx(l1 * l2 * math.sin(q[1]), abs=1e-12)


def test_forward_kinematics_follows_conventions() -> None:
    x, z, tool = forward_kinematics(ArmParams(), (0.46, 0.79, 0.31))
    assert x == pytest.approx(0.748, abs=1e-3)
    assert z == pytest.approx(-0.307, abs=1e-3)
    assert tool == pytest.approx(1.56)
    assert forward_kinematics(ArmParams(), (0.0, 0.0, 0.0)) == pytest.approx((0.0, -0.9, 0.0))
    # Positive q1 swings the arm towards +x (the wall).
    assert forward_kinematics(ArmParams(), (0.1, 0.0, 0.0))[0] > 0.0


# --------------------------------------------------------------------------------------
# Arm plant
# --------------------------------------------------------------------------------------


@settings(max_examples=30, deadline=None)
@given(joint_angles, joint_rates, st.lists(st.floats(-2, 2), min_size=3, max_size=3))
def test_plant_acceleration_is_eq5(q: list[float], qd: list[float], tau: list[float]) -> None:
    arm = ArmPlant(ARM, q0=q, qd0=qd)
    rhs = np.array(tau) - coriolis_matrix(ARM, q, qd) @ qd - gravity_torque(ARM, q)
    expected = np.linalg.solve(mass_matrix(ARM, q), rhs)
    np.testing.assert_allclose(arm.joint_acceleration(tau), expected, rtol=1e-9, atol=1e-9)


def test_energy_is_conserved_without_torque_and_damping() -> None:
    arm = ArmPlant(ArmParams(tool_mass_kg=0.05), q0=(0.5, -0.3, 0.8), qd0=(1.0, -1.0, 0.5))
    energy0 = arm.energy()
    kinetic_scale = abs(energy0 - potential_energy(arm.params, arm.q))
    worst = 0.0
    for k in range(20000):
        arm.step(1e-4, (0.0, 0.0, 0.0))
        if k % 5 == 4:  # every 0.5 ms: energy() costs three steps
            worst = max(worst, abs(arm.energy() - energy0))
    assert np.linalg.norm(arm.q - [0.5, -0.3, 0.8]) > 0.1  # it did move
    assert worst / kinetic_scale < 1e-6


def test_joint_damping_dissipates_energy() -> None:
    params = ArmParams(joint_damping_nm_s=(0.05, 0.05, 0.05))
    arm = ArmPlant(params, q0=(0.8, 0.2, -0.3))
    energies = [arm.energy()]
    for _ in range(2000):
        arm.step(1e-3, (0.0, 0.0, 0.0))
        energies.append(arm.energy())
    assert np.all(np.diff(energies) <= 1e-12)
    assert energies[-1] < energies[0] - 0.1


def test_static_equilibrium_with_gravity_compensation() -> None:
    q0 = (0.46, 0.79, 0.31)
    arm = ArmPlant(ARM, q0=q0)
    tau = gravity_torque(ARM, q0)
    for _ in range(1000):
        arm.step(1e-3, tau)
    np.testing.assert_allclose(arm.q, q0, atol=1e-12)
    np.testing.assert_allclose(arm.qd, 0.0, atol=1e-12)
    # Without compensation it falls.
    arm2 = ArmPlant(ARM, q0=q0)
    z0 = arm2.ee_position()[1]
    arm2.step(1e-2, (0.0, 0.0, 0.0))
    assert arm2.ee_position()[1] < z0 - 1e-5


def test_disturbance_torque_adds_to_applied_torque() -> None:
    a = ArmPlant(ARM, q0=(0.3, 0.4, 0.5))
    b = ArmPlant(ARM, q0=(0.3, 0.4, 0.5))
    a.step(1e-3, (0.3, 0.1, -0.2), disturbance_torque_nm=(0.1, -0.2, 0.05))
    b.step(1e-3, (0.4, -0.1, -0.15))
    np.testing.assert_allclose(a.q, b.q, atol=1e-15)
    np.testing.assert_allclose(a.qd, b.qd, atol=1e-15)


def test_ee_velocity_is_jacobian_times_rates() -> None:
    arm = ArmPlant(ARM, q0=(0.3, 0.9, -0.4), qd0=(0.2, -0.5, 1.1))
    expected = jacobian(ARM, arm.q) @ arm.qd
    np.testing.assert_allclose(arm.ee_velocity(), expected[:2], atol=1e-14)
    np.testing.assert_allclose(arm.ee_position(), forward_kinematics(ARM, arm.q)[:2], atol=1e-15)


# --------------------------------------------------------------------------------------
# Contact
# --------------------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(st.floats(-0.1, 0.1), st.floats(-20.0, 20.0))
def test_normal_force_is_one_sided(x: float, x_dot: float) -> None:
    wall = WallContact(x_wall_m=0.0)
    force = wall.normal_force(x, x_dot)
    assert force >= 0.0
    if x <= 0.0:
        assert force == 0.0
    else:
        assert force == pytest.approx(max(0.0, 1e4 * x + 10.0 * x_dot))
    fx, fz = wall.force_on_tool((x, 0.0), (x_dot, 0.3))
    assert fx == -force
    assert fz == 0.0


def test_friction_opposes_sliding_and_is_bounded() -> None:
    wall = WallContact(x_wall_m=0.0, friction_coeff=0.4)
    fx, fz_up = wall.force_on_tool((1e-3, 0.0), (0.0, 0.5))
    _, fz_down = wall.force_on_tool((1e-3, 0.0), (0.0, -0.5))
    assert fx == pytest.approx(-10.0)
    assert fz_up == pytest.approx(-4.0, rel=1e-6)
    assert fz_down == pytest.approx(4.0, rel=1e-6)
    _, fz_slow = wall.force_on_tool((1e-3, 0.0), (0.0, 1e-6))
    assert abs(fz_slow) < 4.0 * 1e-2  # regularised: no jump at zero speed
    _, fy, fz = wall.force_on_tool_3d((1e-3, 0.0, 0.0), (0.0, 0.3, 0.4))
    assert math.hypot(fy, fz) == pytest.approx(4.0, rel=1e-6)
    assert fy / fz == pytest.approx(0.75)
    assert fy < 0.0


def test_arm_pushing_steadily_gives_the_applied_task_force() -> None:
    params = ArmParams(joint_damping_nm_s=(0.3, 0.3, 0.3))
    wall = WallContact(x_wall_m=0.75)
    arm = ArmPlant(params, q0=(0.46, 0.79, 0.31), wall=wall)
    assert arm.contact_force_n == 0.0  # starts 1.8 mm off the wall
    task_force = np.array([5.0, 0.0, 0.0])  # push along +x
    for _ in range(3000):
        tau = gravity_torque(params, arm.q) + jacobian(params, arm.q).T @ task_force
        arm.step(1e-3, tau)
    assert arm.contact_force_n == pytest.approx(5.0, abs=1e-4)
    assert arm.ee_position()[0] - 0.75 == pytest.approx(5.0 / 1e4, abs=1e-7)


def test_arm_bounces_off_the_wall_without_pulling() -> None:
    wall = WallContact(x_wall_m=0.75, damping_n_s_m=50.0)
    arm = ArmPlant(ArmParams(gravity_m_s2=0.0), q0=(0.5, 0.5, 0.3), qd0=(3.0, 0.0, 0.0), wall=wall)
    assert arm.contact_force_n == 0.0
    energy0 = arm.energy()
    forces, xs = [], []
    for _ in range(1000):
        arm.step(1e-4, (0.0, 0.0, 0.0))
        forces.append(arm.contact_force_n)
        xs.append(arm.ee_position()[0])
    assert min(forces) >= 0.0
    assert max(forces) > 10.0  # it hit
    assert arm.ee_velocity()[0] < 0.0  # and bounced back
    off_wall = [f for f, x in zip(forces, xs, strict=True) if x <= 0.75]
    assert off_wall and max(off_wall) == 0.0
    assert xs[-1] < 0.75
    # Energy went into the wall damper, none was created.
    assert arm.energy() < 0.95 * energy0


def test_energy_is_conserved_through_an_undamped_wall_bounce() -> None:
    # With l_t = 0 the wall is a pure spring: kinetic + gravity + elastic energy is
    # conserved only if the contact force is mapped to the joints correctly (J^T F).
    wall = WallContact(x_wall_m=0.75, damping_n_s_m=0.0)
    arm = ArmPlant(ArmParams(), q0=(0.5, 0.5, 0.3), qd0=(3.0, 0.0, 0.0), wall=wall)
    energy0 = arm.energy()
    kinetic0 = energy0 - potential_energy(arm.params, arm.q)
    worst, peak = 0.0, 0.0
    for k in range(10000):
        arm.step(1e-4, (0.0, 0.0, 0.0))
        if k % 5 == 4:  # every 0.5 ms (the contact lasts 25 ms); energy() costs three steps
            worst = max(worst, abs(arm.energy() - energy0))
        peak = max(peak, arm.contact_force_n)
    assert peak > 50.0
    # RK4 loses an order at the force kink where contact starts; still tight.
    assert worst < 1e-5 * kinetic0


def test_plant_wall_force_matches_contact_model() -> None:
    wall = WallContact(x_wall_m=0.5, friction_coeff=0.3)
    arm = ArmPlant(ARM, q0=(0.5, 0.5, 0.3), qd0=(0.2, -0.1, 0.3), wall=wall)
    pos, vel = arm.ee_position(), arm.ee_velocity()
    fx, fz = wall.force_on_tool(pos, vel)
    assert fx < 0.0
    assert arm.tool_force_n == pytest.approx((fx, fz))
    assert arm.contact_force_n == pytest.approx(-fx)
