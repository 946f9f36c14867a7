"""Turn a validated study profile into controllers, plants, disturbances and sensors.

This is the only place where the profile's settings meet the control laws and the plant;
the two sides never see each other (architecture.md).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Protocol

import numpy as np

from companion.control.arm_controller import (
    ArmController,
    ArmGains,
    PaperNetworkConfig,
    ResidualNetworkConfig,
)
from companion.control.arm_model import ArmModel, ArmModelParams
from companion.control.impedance import ImpedanceOuterLoop, ImpedanceParams
from companion.control.platform_controller import (
    AxisGains,
    OutputMode,
    PlatformController,
    PlatformGains,
    PlatformModelParams,
    PlatformNetworkConfig,
)
from companion.control.rbf_network import AdaptationGains
from companion.control.sliding_mode import ReachingGains, SurfaceGains
from companion.control.state_predictor import PosePredictor, PredictorConfig
from companion.control.trajectory import quintic_blend
from companion.control.variants import ControllerVariant
from companion.control.vehicle_controller import VehicleController
from companion.control.wall_estimator import ContactWallTracker, WallTrackerConfig
from companion.profiles.profile import (
    ArmControl,
    AxisCfg,
    ContactCfg,
    EstimationCfg,
    PlatformControl,
    PlatformNetworkCfg,
    ReachingCfg,
    StudyProfile,
    SurfaceCfg,
    Vehicle,
)
from companion.sim.arm import ArmParams
from companion.sim.disturbance import perturb_params
from companion.sim.quadrotor import QuadrotorParams


class ControlProfile(Protocol):
    """What the builders read: a study profile and the app's profile both have these."""

    @property
    def vehicle(self) -> Vehicle: ...

    @property
    def platform(self) -> PlatformControl: ...

    @property
    def arm(self) -> ArmControl: ...


class EstimatingProfile(ControlProfile, Protocol):
    """A control profile with the latency-compensation settings (study and app)."""

    @property
    def estimation(self) -> EstimationCfg: ...


def surface_gains(cfg: SurfaceCfg) -> SurfaceGains:
    return SurfaceGains(cfg.alpha1, cfg.beta1, cfg.mu1 / cfg.nu1, cfg.eps)


def reaching_gains(cfg: ReachingCfg) -> ReachingGains:
    return ReachingGains(cfg.alpha2, cfg.beta2, cfg.mu2, cfg.nu2, cfg.eps, cfg.robust, cfg.boundary_layer)


def axis_gains(cfg: AxisCfg) -> AxisGains:
    return AxisGains(surface_gains(cfg.surface), reaching_gains(cfg.reaching))


def _platform_network(cfg: PlatformNetworkCfg) -> PlatformNetworkConfig:
    return PlatformNetworkConfig(
        centre_values=tuple(cfg.centre_values), width=cfg.width, learning_rate=cfg.learning_rate,
        leakage=cfg.leakage, max_weight_norm=cfg.max_weight_norm, dead_zone=cfg.dead_zone,
        input_scale=cfg.input_scale, bias_unit=cfg.bias_unit, attitude_channels=cfg.attitude_channels,
    )


def platform_model(profile: ControlProfile) -> PlatformModelParams:
    v = profile.vehicle.platform
    return PlatformModelParams(v.mass_kg, v.inertia_kg_m2, v.gravity_m_s2)


def build_platform_controller(
    profile: ControlProfile, variant: ControllerVariant, mode: OutputMode | None = None,
) -> PlatformController:
    v = profile.vehicle.platform
    p = profile.platform.paper_gains if variant is ControllerVariant.RBFNN_PAPER else profile.platform
    gains = PlatformGains(
        x=axis_gains(p.x), y=axis_gains(p.y), z=axis_gains(p.z),
        roll=axis_gains(p.roll), pitch=axis_gains(p.pitch), yaw=axis_gains(p.yaw),
        max_tilt_rad=profile.platform.max_tilt_rad, thrust_range_n=(0.0, v.max_thrust_n),
        torque_limit_nm=v.max_torque_nm,
        contact_x=None if profile.platform.contact_x is None else axis_gains(profile.platform.contact_x),
        gain_handover_s=profile.platform.gain_handover_s,
    )
    pc = profile.platform
    network = _platform_network(pc.paper_network if variant is ControllerVariant.RBFNN_PAPER else pc.network)
    return PlatformController(
        platform_model(profile), gains, variant, mode or OutputMode(pc.output_mode), network,
    )


def arm_model(profile: ControlProfile) -> ArmModel:
    v = profile.vehicle.arm
    g = profile.vehicle.platform.gravity_m_s2
    return ArmModel(ArmModelParams(v.link_masses_kg, v.link_lengths_m, 0.0, g))


def build_arm_controller(profile: ControlProfile, variant: ControllerVariant) -> ArmController:
    a = profile.arm
    axes = a.paper_gains if variant is ControllerVariant.RBFNN_PAPER else a
    joint = (axis_gains(axes.joint1), axis_gains(axes.joint2), axis_gains(axes.joint3))
    task = (axis_gains(axes.task_x), axis_gains(axes.task_z), axis_gains(axes.task_phi))
    gains = ArmGains(
        joint_surface=(joint[0].surface, joint[1].surface, joint[2].surface),
        joint_reaching=(joint[0].reaching, joint[1].reaching, joint[2].reaching),
        task_surface=(task[0].surface, task[1].surface, task[2].surface),
        task_reaching=(task[0].reaching, task[1].reaching, task[2].reaching),
        torque_limit_nm=profile.vehicle.arm.torque_limit_nm,
        inertia_scaled_reaching=a.inertia_scaled_reaching and variant is not ControllerVariant.RBFNN_PAPER,
    )
    n = a.network
    residual = ResidualNetworkConfig(
        centres=n.centres, width=n.width, seed=n.seed,
        adaptation=AdaptationGains(n.learning_rate, n.leakage, n.max_weight_norm, n.dead_zone),
        posture_centre_rad=n.posture_centre_rad, posture_scale_rad=n.posture_scale_rad,
        freeze_above_force_n=n.freeze_above_force_n, freeze_average_s=n.freeze_average_s,
    )
    pn = a.paper_network
    paper = PaperNetworkConfig(tuple(pn.centre_values), pn.width, pn.learning_rate)
    return ArmController(arm_model(profile), gains, variant, residual, paper)


def build_impedance(profile: ControlProfile) -> ImpedanceOuterLoop:
    i = profile.arm.impedance
    params = ImpedanceParams(
        i.mass_kg, i.damping_n_s_m, i.stiffness_n_m, i.target_stiffness_n_m, i.target_damping_n_s_m,
        i.force_trim_gain_m_n_s, i.max_force_trim_m, i.force_trim_band_n,
    )
    return ImpedanceOuterLoop(params, 1.0 / profile.arm.rate_hz)


def build_wall_tracker(profile: ControlProfile) -> ContactWallTracker | None:
    """The online wall estimator of the contact phase, or None when ``arm.wall_tracker`` is off."""
    w = profile.arm.wall_tracker
    if not w.enabled:
        return None
    imp = profile.arm.impedance
    cfg = WallTrackerConfig(
        assumed_stiffness_n_m=imp.target_stiffness_n_m, initial_stiffness_n_m=w.initial_stiffness_n_m,
        min_stiffness_n_m=w.min_stiffness_n_m, max_stiffness_n_m=w.max_stiffness_n_m,
        touch_force_n=w.touch_force_n, search_speed_m_s=w.search_speed_m_s, max_search_m=w.max_search_m,
        forgetting=w.forgetting, min_rate_n_s=w.min_rate_n_s, min_force_n=w.min_force_n,
        wall_bandwidth_hz=w.wall_bandwidth_hz, trim_rate_1_s=w.trim_rate_1_s, max_trim_m=w.max_trim_m,
        trim_band_n=w.trim_band_n,
    )
    return ContactWallTracker(cfg, imp.stiffness_n_m)


def build_vehicle_controller(profile: EstimatingProfile, variant: ControllerVariant,
                             wall_tracker: ContactWallTracker | None = None) -> VehicleController:
    """Platform and arm laws with their coupling (companion.control.vehicle_controller), and the pose
    predictor when ``estimation.enabled``. ``wall_tracker``: the wall found online in contact
    (the coupled study passes :func:`build_wall_tracker`; the app finds it in its mission)."""
    v = profile.vehicle
    est = profile.estimation
    predictor = None
    if est.enabled:
        predictor = PosePredictor(PredictorConfig(
            v.platform.mass_kg, v.platform.inertia_kg_m2, v.platform.gravity_m_s2,
            est.attitude_latency_s, est.position_latency_s, est.position_bandwidth_hz,
            est.velocity_bandwidth_hz, translation_offset_bandwidth_hz=est.translation_offset_bandwidth_hz,
        ))
    return VehicleController(
        build_platform_controller(profile, variant), build_arm_controller(profile, variant),
        build_impedance(profile), v.arm.mount_offset_m, sum(v.arm.link_masses_kg), v.platform.gravity_m_s2,
        max_torque_nm=v.platform.max_torque_nm, predictor=predictor, link_masses_kg=v.arm.link_masses_kg,
        contact_wall_bandwidth_hz=est.contact_wall_bandwidth_hz if est.enabled else 0.0,
        wall_stiffness_n_m=profile.arm.impedance.target_stiffness_n_m,
        contact_wall_min_force_n=est.contact_wall_min_force_n,
        autopilot_attitude_wn_rad_s=est.autopilot_attitude_wn_rad_s if est.enabled else None,
        autopilot_attitude_zeta=est.autopilot_attitude_zeta,
        joint_command_delay_ticks=est.joint_command_delay_ticks if est.enabled else 0,
        hold_in_body_frame=profile.arm.hold_frame == "body",
        wall_tracker=wall_tracker,
        contact_velocity_bandwidth_hz=est.contact_velocity_bandwidth_hz if est.enabled else 0.0,
    )


# ---------------------------------------------------------------- plant side
def plant_quadrotor_params(profile: StudyProfile, rng: np.random.Generator, body_mass_kg: float,
                           ) -> QuadrotorParams:
    """The simulated platform: nominal values perturbed within ``plant.parameter_error``."""
    v = profile.vehicle.platform
    nominal = QuadrotorParams(
        mass_kg=body_mass_kg, inertia_kg_m2=v.inertia_kg_m2,
        rotor_inertia_kg_m2=profile.plant.rotor_inertia_kg_m2,
        rotor_speed_rad_s=profile.plant.rotor_speed_rad_s, gravity_m_s2=v.gravity_m_s2,
        max_thrust_n=v.max_thrust_n, max_torque_nm=v.max_torque_nm,
    )
    perturbed = perturb_params(nominal, profile.plant.parameter_error, rng)
    # actuator limits and rotor speed are settings, not uncertain physics
    return dataclasses.replace(
        perturbed, max_thrust_n=v.max_thrust_n, max_torque_nm=v.max_torque_nm,
        rotor_speed_rad_s=profile.plant.rotor_speed_rad_s,
    )


def plant_arm_params(profile: StudyProfile, rng: np.random.Generator) -> ArmParams:
    """The simulated arm: masses within ``parameter_error`` plus the unmodelled tool.

    Link lengths are not perturbed: they are measured to a fraction of a millimetre, and
    the position-based impedance loop has no integral action, so a kinematic error of
    ``d`` metres would bias the force by about ``909 N/m * d`` whatever the controller.
    """
    v = profile.vehicle.arm
    nominal = ArmParams(
        link_masses_kg=v.link_masses_kg, link_lengths_m=v.link_lengths_m, tool_mass_kg=0.0,
        joint_damping_nm_s=(profile.plant.joint_damping_nm_s,) * 3,
        gravity_m_s2=profile.vehicle.platform.gravity_m_s2,
    )
    perturbed = perturb_params(nominal, profile.plant.parameter_error, rng)
    return dataclasses.replace(
        perturbed, link_lengths_m=v.link_lengths_m, tool_mass_kg=profile.plant.tool_mass_kg,
    )


# ---------------------------------------------------------------- references
def force_profile(t: float, c: ContactCfg) -> tuple[float, float]:
    """Desired contact force [N] and its rate [N/s]: quintic ramp, hold, quintic release."""
    if t < c.hold_end_s or c.release_end_s is None:
        b, bd, _ = quintic_blend(t, c.ramp_start_s, c.ramp_end_s - c.ramp_start_s)
        return c.force_n * b, c.force_n * bd
    b, bd, _ = quintic_blend(t, c.hold_end_s, c.release_end_s - c.hold_end_s)
    return c.force_n * (1.0 - b), -c.force_n * bd


def variant_of(name: str) -> ControllerVariant:
    return ControllerVariant(name)


def integer_ratio(physics_hz: float, control_hz: float, field: str) -> int:
    """Physics steps per control period; the rates must divide evenly."""
    ratio = physics_hz / control_hz
    n = round(ratio)
    if n < 1 or not math.isclose(ratio, n, rel_tol=1e-9):
        raise ValueError(
            f"{field}: the physics rate {physics_hz:g} Hz must be an integer multiple of {control_hz:g} Hz"
        )
    return n
