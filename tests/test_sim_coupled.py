"""Tests of the coupled quadrotor + arm floating-base plant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.sim.arm import ArmParams, ArmPlant, forward_kinematics, gravity_torque
from companion.sim.contact import WallContact
from companion.sim.coupled import CoupledPlant
from companion.sim.quadrotor import QuadrotorParams

ZERO3 = (0.0, 0.0, 0.0)


def _weightless() -> tuple[QuadrotorParams, ArmParams]:
    return QuadrotorParams(gravity_m_s2=0.0), ArmParams(gravity_m_s2=0.0, tool_mass_kg=0.05)


def _tumbling(plant: CoupledPlant) -> CoupledPlant:
    plant.set_state(
        velocity_m_s=(0.1, -0.2, 0.3),
        body_rate_rad_s=(0.3, -0.2, 0.5),
        attitude_rad=(0.1, -0.2, 0.3),
        qd=(1.0, -1.0, 2.0),
    )
    return plant


def _random_state(rng: np.random.Generator) -> np.ndarray:
    x = rng.normal(size=19)
    x[0] = rng.uniform(-0.3, 0.3)
    x[3:7] /= np.linalg.norm(x[3:7])
    return x


def test_total_mass_adds_the_arm() -> None:
    plant = CoupledPlant(QuadrotorParams(mass_kg=2.0), ArmParams(tool_mass_kg=0.1))
    assert plant.total_mass_kg == pytest.approx(2.0 + 0.26 + 0.26 + 0.18 + 0.1)


@pytest.mark.parametrize("on_ground", [False, True])
def test_closed_form_derivative_matches_the_9x9_mass_matrix(on_ground: bool) -> None:
    rng = np.random.default_rng(7)
    quad = QuadrotorParams(rotor_inertia_kg_m2=1e-4, rotor_speed_rad_s=400.0,
                           linear_drag_n_s_m=0.3)
    arm = ArmParams(tool_mass_kg=0.2, joint_damping_nm_s=(0.01, 0.02, 0.03))
    plant = CoupledPlant(quad, arm, mount_offset_body_m=(0.05, 0.0, -0.1),
                         wall=WallContact(0.3, friction_coeff=0.3), ground=False)
    plant.on_ground = on_ground
    hits = 0
    for _ in range(20):
        plant._thrust = float(rng.uniform(0, 40))
        plant._torque_tuple = tuple(rng.normal(size=3).tolist())
        plant._ext_force_tuple = tuple(rng.normal(size=3).tolist())
        plant._joint_torque_tuple = tuple(rng.normal(size=3).tolist())
        x = _random_state(rng)
        plant._x = x.copy()
        hits += plant._tool_world()[0][0] > 0.3
        reference = plant._deriv_reference(0.0, x)
        fast = np.array(plant._deriv_fast(0.0, x.tolist()))
        np.testing.assert_allclose(fast, reference, rtol=1e-10, atol=1e-10)
    assert hits >= 3  # the wall force was exercised


def test_heavy_platform_limit_is_the_fixed_base_arm() -> None:
    arm_params = ArmParams(tool_mass_kg=0.1)
    heavy = QuadrotorParams(mass_kg=1e9, inertia_kg_m2=(1e9, 1e9, 1e9), max_thrust_n=1e12)
    plant = CoupledPlant(heavy, arm_params, q0=(0.3, 0.5, -0.2), position_m=(0, 0, 1),
                         ground=False)
    arm = ArmPlant(arm_params, q0=(0.3, 0.5, -0.2))
    hover = plant.total_mass_kg * heavy.gravity_m_s2
    for i in range(1000):
        tau = (0.1 * math.sin(0.01 * i), -0.05, 0.02)
        plant.step(1e-3, hover, ZERO3, tau)
        arm.step(1e-3, tau)
    assert np.linalg.norm(arm.q - [0.3, 0.5, -0.2]) > 0.1
    np.testing.assert_allclose(plant.q, arm.q, atol=1e-7)
    np.testing.assert_allclose(plant.qd, arm.qd, atol=1e-6)
    # The end effector sits where the arm's own kinematics put it under the mount.
    x, z, _ = forward_kinematics(arm_params, plant.q)
    np.testing.assert_allclose(plant.ee_position_world(), [x, 0.0, 1.0 - 0.1 + z], atol=1e-6)


def test_momentum_is_constant_under_internal_joint_torques() -> None:
    quad, arm = _weightless()
    plant = _tumbling(CoupledPlant(quad, arm, q0=(0.3, 0.5, -0.2), position_m=(0.5, 0.2, 1.0),
                                   ground=False))
    momentum0, angular0 = plant.linear_momentum(), plant.angular_momentum()
    base_velocity0 = plant.velocity_m_s
    dt = 5e-4
    for i in range(2000):
        t = i * dt
        tau = 0.2 * np.array([math.sin(3 * t), math.cos(5 * t), math.sin(7 * t)])
        plant.step(dt, 0.0, ZERO3, tau)
    # The platform was pushed around by the arm ...
    assert np.linalg.norm(plant.velocity_m_s - base_velocity0) > 0.05
    # ... but the system's momenta did not change (RK4 error only).
    np.testing.assert_allclose(plant.linear_momentum(), momentum0, atol=1e-8)
    np.testing.assert_allclose(plant.angular_momentum(), angular0, atol=1e-8)


def test_energy_is_conserved_in_free_flight_with_zero_torques() -> None:
    arm = ArmParams(tool_mass_kg=0.05)
    plant = _tumbling(CoupledPlant(QuadrotorParams(), arm, q0=(0.3, 0.5, -0.2),
                                   position_m=(0.0, 0.0, 10.0), ground=False))
    energy0 = plant.energy()
    kinetic0 = plant.kinetic_energy()
    for _ in range(2000):
        plant.step(5e-4, 0.0, ZERO3, ZERO3)
    assert plant.position_m[2] < 9.0  # falling: potential turned into kinetic energy
    assert plant.kinetic_energy() > 100.0 * kinetic0
    assert abs(plant.energy() - energy0) < 1e-12 * plant.kinetic_energy()


def test_general_mount_uses_reference_path_and_conserves_momentum() -> None:
    quad, arm = _weightless()
    plant = _tumbling(CoupledPlant(quad, arm, mount_offset_body_m=(0.02, 0.05, -0.1),
                                   q0=(0.3, 0.5, -0.2), ground=False))
    assert not plant.use_closed_form
    momentum0, angular0 = plant.linear_momentum(), plant.angular_momentum()
    for _ in range(100):
        plant.step(1e-3, 0.0, ZERO3, (0.1, -0.1, 0.05))
    np.testing.assert_allclose(plant.linear_momentum(), momentum0, atol=1e-9)
    np.testing.assert_allclose(plant.angular_momentum(), angular0, atol=1e-9)


def _arm_mass_moment_x(arm: ArmParams, q: tuple[float, float, float], mount_x: float) -> float:
    """sum m_k x_k of the arm's bodies in the body frame [kg m] (independent of the plant)."""
    theta = np.cumsum(q)
    joint_x = mount_x
    moment = 0.0
    for m, length, th in zip(arm.link_masses_kg, arm.link_lengths_m, theta, strict=True):
        moment += m * (joint_x + 0.5 * length * math.sin(th))
        joint_x += length * math.sin(th)
    return moment + arm.tool_mass_kg * joint_x


def _hover_with_arm_forward(torque_y: float, steps: int) -> CoupledPlant:
    quad, arm = QuadrotorParams(max_torque_nm=(5.0, 5.0, 1.0)), ArmParams()
    plant = CoupledPlant(quad, arm, q0=(1.2, 0.0, 0.0), position_m=(0.0, 0.0, 2.0),
                         ground=False)
    weight = plant.total_mass_kg * quad.gravity_m_s2
    for _ in range(steps):
        plant.step(1e-3, weight, (0.0, torque_y, 0.0), gravity_torque(arm, plant.q))
    return plant


def test_arm_extended_forward_needs_pitch_torque_to_hover() -> None:
    # Without a pitch torque, the joint motor's reaction to holding the arm's weight ahead
    # of the centre of mass pitches the platform nose down (positive pitch) ...
    untrimmed = _hover_with_arm_forward(0.0, 30)
    assert untrimmed.attitude_rad[1] > 0.02
    assert untrimmed.body_rate_rad_s[1] > 1.0
    # ... and the torque that cancels the arm's weight moment about the body origin
    # holds everything still.
    moment = _arm_mass_moment_x(ArmParams(), (1.2, 0.0, 0.0), 0.0) * 9.8
    assert moment > 0.5
    trimmed = _hover_with_arm_forward(-moment, 500)
    np.testing.assert_allclose(trimmed.attitude_rad, 0.0, atol=1e-9)
    np.testing.assert_allclose(trimmed.position_m, [0.0, 0.0, 2.0], atol=1e-9)
    np.testing.assert_allclose(trimmed.q, (1.2, 0.0, 0.0), atol=1e-9)


def test_arm_swing_pushes_the_platform_back() -> None:
    quad, arm = _weightless()
    plant = CoupledPlant(quad, arm, q0=(0.0, 0.0, 0.0), ground=False)
    plant.step(1e-3, 0.0, ZERO3, (0.2, 0.0, 0.0))
    # Swinging the arm towards +x (rotation about body -y) kicks the platform the other way.
    assert plant.qd[0] > 0.0
    assert plant.velocity_m_s[0] < 0.0
    assert plant.body_rate_rad_s[1] > 0.0


def test_wall_impulse_equals_momentum_change() -> None:
    quad, arm = _weightless()
    wall = WallContact(x_wall_m=0.76)  # the tool starts at x = 0.748 m, 12 mm off the wall
    plant = CoupledPlant(quad, arm, q0=(0.46, 0.79, 0.31), position_m=(0.0, 0.0, 1.0),
                         wall=wall, ground=False)
    plant.set_state(velocity_m_s=(0.1, 0.0, 0.0))
    assert plant.contact_force_n == 0.0
    momentum0 = plant.linear_momentum()
    impulse = np.zeros(3)
    previous = plant.tool_force_world_n
    dt = 1e-4
    peak = 0.0
    for _ in range(5000):
        plant.step(dt, 0.0, ZERO3, ZERO3)
        impulse += 0.5 * dt * (previous + plant.tool_force_world_n)
        previous = plant.tool_force_world_n
        peak = max(peak, plant.contact_force_n)
    assert peak > 1.0
    assert impulse[0] < -0.1
    # Trapezoidal impulse; its error is dominated by the damper's force jump at impact.
    np.testing.assert_allclose(plant.linear_momentum() - momentum0, impulse, atol=1e-4)


def test_energy_is_conserved_through_an_undamped_wall_contact() -> None:
    quad, arm = _weightless()
    wall = WallContact(x_wall_m=0.76, damping_n_s_m=0.0)
    plant = CoupledPlant(quad, arm, q0=(0.46, 0.79, 0.31), position_m=(0.0, 0.0, 1.0),
                         wall=wall, ground=False)
    plant.set_state(velocity_m_s=(0.1, 0.0, 0.0), qd=(0.5, 0.0, 0.0))
    energy0 = plant.energy()
    worst, peak = 0.0, 0.0
    for k in range(5000):
        plant.step(1e-4, 0.0, ZERO3, ZERO3)
        if k % 5 == 4:  # every 0.5 ms (the contact lasts tens of ms); energy() costs 5 steps
            worst = max(worst, abs(plant.energy() - energy0))
        peak = max(peak, plant.contact_force_n)
    assert peak > 5.0
    assert worst < 1e-5 * energy0  # all kinetic + elastic here (no gravity)


def test_contact_force_pushes_a_hovering_platform_back() -> None:
    quad, arm = QuadrotorParams(), ArmParams()
    q = (0.46, 0.79, 0.31)
    x_tool = forward_kinematics(arm, q)[0]
    wall = WallContact(x_wall_m=x_tool - 1e-3)  # 1 mm penetration: 10 N
    plant = CoupledPlant(quad, arm, q0=q, position_m=(0.0, 0.0, 2.0), wall=wall, ground=False)
    assert plant.contact_force_n == pytest.approx(10.0, rel=1e-6)
    assert plant._deriv_fast(0.0, plant._x.tolist())[7] < 0.0  # the platform accelerates -x
    # The whole system's momentum changes at the rate of the wall force (hover thrust).
    momentum0 = plant.linear_momentum()
    weight = plant.total_mass_kg * quad.gravity_m_s2
    dt = 1e-5
    plant.step(dt, weight, ZERO3, ZERO3)
    rate = (plant.linear_momentum() - momentum0) / dt
    np.testing.assert_allclose(rate, [-10.0, 0.0, 0.0], atol=0.05)


def test_ground_holds_the_platform_while_the_arm_moves() -> None:
    quad, arm = QuadrotorParams(), ArmParams()
    plant = CoupledPlant(quad, arm, q0=(0.0, 0.0, 0.0), position_m=(0.0, 0.0, 0.0))
    assert plant.on_ground
    weight = plant.total_mass_kg * quad.gravity_m_s2
    for _ in range(300):
        plant.step(1e-3, 0.8 * weight, (0.0, 0.5, 0.0), (0.3, 0.0, 0.0))
    np.testing.assert_array_equal(plant.position_m, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(plant.velocity_m_s, [0.0, 0.0, 0.0])
    np.testing.assert_allclose(plant.attitude_rad, 0.0, atol=1e-15)
    assert plant.q[0] > 0.05  # the arm swung on its fixed base
    for _ in range(300):
        plant.step(1e-3, 1.3 * weight, ZERO3, ZERO3)
    assert not plant.on_ground
    assert plant.position_m[2] > 0.0


def test_euler_rate_and_rotation_properties() -> None:
    plant = CoupledPlant(QuadrotorParams(), ArmParams(), position_m=(0.0, 0.0, 3.0), ground=False)
    plant.set_state(attitude_rad=(0.1, 0.2, 0.3), body_rate_rad_s=(0.0, 0.0, 1.0))
    rot = plant.rotation
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(plant.attitude_rad, [0.1, 0.2, 0.3], atol=1e-12)
    # Pure body yaw rate r at roll phi, pitch theta: psi_dot = cos(phi) r / cos(theta).
    rate = plant.euler_rate_rad_s
    assert rate[2] == pytest.approx(math.cos(0.1) / math.cos(0.2))
