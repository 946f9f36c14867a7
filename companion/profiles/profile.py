"""Study profiles: YAML files validated into frozen, typed settings (pydantic).

A profile file may name other files under ``include:`` (paths relative to the file, or
``shipped:NAME`` for a file of the shipped configuration, see companion/profiles/shipped.py); they
are merged first, in order, and the file's own keys override them. Every leaf has a unit
(in its name and description) and an allowed range; anything unknown is refused.

Reading is bounded (a profile or mission is hostile input until validated): regular files
only (a FIFO or a device is refused before it is opened, and the open never blocks), at
most :data:`MAX_YAML_BYTES` per file, UTF-8 text, at most :data:`MAX_YAML_NODES` nodes once
``&anchor``/``*alias`` references are expanded (an alias bomb is refused while it is being
parsed, before anything is built), nesting at most :data:`MAX_YAML_DEPTH` deep, includes at
most :data:`MAX_INCLUDE_DEPTH` levels deep and :data:`MAX_INCLUDE_FILES` files per profile.
Every problem line is at most :data:`MAX_PROBLEM_CHARS` characters.

pydantic is used because it reports *where* a value is wrong (the dotted field path) and
why, and keeps the ranges next to the field; the messages are reshaped into one line per
problem: ``FILE: FIELD: PROBLEM (allowed: RANGE)``.
"""

from __future__ import annotations

import copy
import math
import os
import re
import stat
import types
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic.fields import FieldInfo

from companion.profiles.shipped import config_dir, resolve_include

CONFIG_DIR = config_dir()  # the checkout's config/, or companion/config of an installed wheel
SCENARIO_DIR = CONFIG_DIR / "scenarios"


MAX_YAML_BYTES = 1 << 20
"""Largest profile, mission or include file [bytes] (the shipped ones are below 7 KiB)."""
MAX_YAML_NODES = 100_000
"""Most YAML nodes in one file once aliases are expanded (the shipped ones have < 1,000)."""
MAX_YAML_ALIASES = 10_000
"""Most ``*alias`` references in one file."""
MAX_YAML_DEPTH = 64
"""Deepest nesting of mappings and sequences in one file."""
MAX_INCLUDE_DEPTH = 16
"""Most levels of ``include:`` below the file given."""
MAX_INCLUDE_FILES = 64
"""Most files read for one profile (the file itself and every include, counted each time)."""
MAX_PROBLEM_CHARS = 500
"""Longest problem line; longer ones are cut (a huge value must not become a huge message)."""
MAX_PROBLEMS = 30
"""Most problem lines reported at once (the rest are counted)."""


def _clip(text: str, limit: int = MAX_PROBLEM_CHARS) -> str:
    """``text`` on one line, at most ``limit`` characters (the cut is said)."""
    text = " ".join(text.split()) if ("\n" in text or "\r" in text) else text
    if len(text) <= limit:
        return text
    tail = f" ... [cut: {len(text)} characters in all]"
    return text[: limit - len(tail)] + tail


class ProfileError(Exception):
    """A profile cannot be used; ``str(err)`` is one line per problem, naming file and field.

    Each line is clipped to :data:`MAX_PROBLEM_CHARS` and at most :data:`MAX_PROBLEMS` lines
    are kept (the number left out is said), whatever the input was.
    """

    def __init__(self, problems: list[str]) -> None:
        kept = [_clip(str(p)) for p in problems[:MAX_PROBLEMS]]
        if len(problems) > MAX_PROBLEMS:
            kept.append(f"... and {len(problems) - MAX_PROBLEMS} more problems")
        super().__init__("\n".join(kept))
        self.problems = kept


class Strict(BaseModel):
    """Base of every profile section: unknown keys refused, frozen, floats finite.

    NaN and inf are refused everywhere (a NaN position or gain would pass every range check
    it is not compared with); a field where inf means "no bound" says so (``allow_inf``).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def _f(
    default: Any = ...,
    *,
    unit: str,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    doc: str = "",
    allow_inf: bool = False,
) -> Any:
    """A profile field: default, unit, range (ge/gt/le/lt) and doc. ``allow_inf``: +-inf is
    a valid value (e.g. "no bound"); NaN is still refused by the range."""
    return Field(
        default, ge=ge, gt=gt, le=le, lt=lt, description=f"{doc} [{unit}]".strip(),
        allow_inf_nan=True if allow_inf else None,
    )


Vec3 = tuple[float, float, float]
PositiveVec3 = tuple[
    Annotated[float, Field(gt=0)], Annotated[float, Field(gt=0)], Annotated[float, Field(gt=0)]
]


# ---------------------------------------------------------------- vehicle (Section 5.1)
class PlatformVehicle(Strict):
    mass_kg: float = _f(unit="kg", gt=0.2, le=30.0, doc="mass of the whole aerial manipulator")
    inertia_kg_m2: PositiveVec3 = _f(unit="kg m^2", doc="Ixx, Iyy, Izz")
    gravity_m_s2: float = _f(unit="m/s^2", ge=9.0, le=10.0)
    max_thrust_n: float = _f(unit="N", gt=0.0, le=400.0)
    max_torque_nm: PositiveVec3 = _f(unit="N m")


JointAngles = tuple[
    Annotated[float, Field(ge=-3.2, le=3.2)],
    Annotated[float, Field(ge=-3.2, le=3.2)],
    Annotated[float, Field(ge=-3.2, le=3.2)],
]
"""Three joint angles [rad], each within one turn (|q| <= 3.2 rad)."""


class ArmVehicle(Strict):
    """The arm; ``q = 0`` hangs straight down, positive towards the wall (+x)."""

    link_masses_kg: PositiveVec3 = _f(unit="kg")
    link_lengths_m: PositiveVec3 = _f(unit="m")
    mount_offset_m: Vec3 = _f(unit="m", doc="arm base in the platform body frame (coupled)")
    torque_limit_nm: PositiveVec3 = _f(unit="N m", doc="servo torque limits")
    # joint 1 no higher than 0.1 rad above horizontal (the link would meet the platform);
    # joints 2 and 3 short of folding back onto the previous link
    joint_min_rad: JointAngles = _f((-1.67, -2.6, -2.6), unit="rad", doc="lower joint limits")
    joint_max_rad: JointAngles = _f((1.67, 2.6, 2.6), unit="rad", doc="upper joint limits")

    @model_validator(mode="after")
    def _limits_ordered(self) -> ArmVehicle:
        for i, (low, high) in enumerate(zip(self.joint_min_rad, self.joint_max_rad, strict=True)):
            if not low < high:
                raise ValueError(
                    f"joint {i + 1}: joint_min_rad must be below joint_max_rad, got {low} >= {high}")
        return self

    def joint_problem(self, q: Sequence[float], field: str) -> str | None:
        """The first joint of ``q`` [rad] outside the limits, as ``FIELD.I: PROBLEM (allowed: ...)``."""
        for i, (value, low, high) in enumerate(zip(q, self.joint_min_rad, self.joint_max_rad, strict=True)):
            if not low <= value <= high:
                return (f"{field}.{i}: joint {i + 1} at {value:g} rad is outside the arm's joint limits "
                        f"(allowed: {low:g} .. {high:g} rad; vehicle.arm.joint_min_rad, joint_max_rad)")
        return None


class Vehicle(Strict):
    platform: PlatformVehicle
    arm: ArmVehicle


# ---------------------------------------------------------------- gains (Table 1)
class SurfaceCfg(Strict):
    """``s = e_dot + alpha1 e + beta1 sig(e)^(mu1/nu1)`` (Eq. 14/42; mu1 < nu1 positive odd)."""

    alpha1: float = _f(unit="1/s", gt=0.0, le=5000.0)
    beta1: float = _f(unit="unit^(1-p)/s", ge=0.0, le=5000.0)
    mu1: int = _f(unit="-", ge=1, le=99, doc="positive odd integer")
    nu1: int = _f(unit="-", ge=1, le=99, doc="positive odd integer > mu1")
    eps: float = _f(1e-3, unit="unit of e", gt=0.0, le=10.0, doc="regularisation radius")

    @model_validator(mode="after")
    def _odd(self) -> SurfaceCfg:
        if self.mu1 % 2 == 0 or self.nu1 % 2 == 0 or self.mu1 >= self.nu1:
            raise ValueError(
                f"mu1, nu1 must be positive odd integers with mu1 < nu1, got {self.mu1}, {self.nu1}"
            )
        return self


class ReachingCfg(Strict):
    """``K(s) = alpha2 sig^mu2 + beta2 sig^nu2 + D sat(s/phi)`` (Eq. 18/49)."""

    alpha2: float = _f(unit="unit^(1-mu2)/s", ge=0.0, le=1e5)
    beta2: float = _f(unit="unit^(1-nu2)/s", ge=0.0, le=1e5)
    mu2: float = _f(unit="-", gt=0.0, lt=1.0)
    nu2: float = _f(unit="-", gt=1.0, le=5.0)
    eps: float = _f(1e-3, unit="unit of s", gt=0.0, le=100.0, doc="regularisation radius")
    robust: float = _f(0.0, unit="unit of s / s", ge=0.0, le=1e5, doc="robust gain D (+ Y)")
    boundary_layer: float = _f(0.0, unit="unit of s", ge=0.0, le=100.0, doc="0 = sgn")


class AxisCfg(Strict):
    surface: SurfaceCfg
    reaching: ReachingCfg


class PlatformNetworkCfg(Strict):
    centre_values: list[float] = Field(min_length=1, max_length=15, description="diagonal centres [-]")
    width: float = _f(unit="-", gt=0.0, le=100.0)
    learning_rate: float = _f(unit="-", ge=0.0, le=1e4, doc="xi")
    leakage: float = _f(0.0, unit="1/s", ge=0.0, le=100.0)
    max_weight_norm: float = _f(
        math.inf, unit="-", gt=0.0, allow_inf=True, doc="projection bound (inf = none)"
    )
    dead_zone: float = _f(0.0, unit="unit of s", ge=0.0, le=10.0)
    input_scale: tuple[float, float, float, float, float] = _f((1.0,) * 5, unit="unit of input")
    bias_unit: bool = False
    attitude_channels: bool = Field(True, description="networks on the attitude channels too (rbfnn)")


class PlatformAxes(Strict):
    x: AxisCfg
    y: AxisCfg
    z: AxisCfg
    roll: AxisCfg
    pitch: AxisCfg
    yaw: AxisCfg


class PlatformControl(PlatformAxes):
    rate_hz: float = _f(unit="Hz", ge=50.0, le=2000.0)
    contact_x: AxisCfg | None = Field(
        None, description="x gains while the tool presses on the wall (coupled); null = x gains [as x]",
    )
    gain_handover_s: float = _f(
        0.0, unit="s", ge=0.0, le=10.0,
        doc="a switch between the x and contact_x gains is blended over this (0 = at once)")
    output_mode: Literal["attitude", "thrust_torque"] = "thrust_torque"
    max_tilt_rad: float = _f(unit="rad", gt=0.0, le=0.8)
    paper_gains: PlatformAxes
    paper_network: PlatformNetworkCfg
    network: PlatformNetworkCfg


class ImpedanceCfg(Strict):
    mass_kg: float = _f(unit="kg", gt=0.0, le=100.0, doc="impedance inertia m")
    damping_n_s_m: float = _f(unit="N s/m", gt=0.0, le=1e5, doc="impedance damping l")
    stiffness_n_m: float = _f(unit="N/m", gt=0.0, le=1e6, doc="impedance stiffness k")
    target_stiffness_n_m: float = _f(unit="N/m", gt=0.0, le=1e7, doc="wall model k_t")
    target_damping_n_s_m: float = _f(unit="N s/m", gt=0.0, le=1e5, doc="wall model l_t")
    force_trim_gain_m_n_s: float = _f(
        0.0, unit="m/(N s)", ge=0.0, le=0.05,
        doc="force trim: the target moves by this times the force error's integral (0 = the paper's loop)")
    max_force_trim_m: float = _f(0.0002, unit="m", gt=0.0, le=0.01, doc="bound of the force trim")
    force_trim_band_n: float = _f(0.5, unit="N", gt=0.0, le=50.0,
                                  doc="the trim integrates only while the force error is below this")


class WallTrackerCfg(Strict):
    """``companion.control.wall_estimator.ContactWallTracker`` (online wall position and stiffness)."""

    enabled: bool = False  # estimate the wall online (else the assumed wall and k_t)
    initial_stiffness_n_m: float = _f(100_000.0, unit="N/m", gt=0.0, le=1e7,
                                      doc="k_hat before identification")
    min_stiffness_n_m: float = _f(300.0, unit="N/m", gt=0.0, le=1e7)
    max_stiffness_n_m: float = _f(1e6, unit="N/m", gt=0.0, le=1e8)
    touch_force_n: float = _f(0.2, unit="N", gt=0.0, le=10.0)
    search_speed_m_s: float = _f(0.005, unit="m/s", ge=0.0, le=0.1)
    max_search_m: float = _f(0.02, unit="m", ge=0.0, le=0.1)
    forgetting: float = _f(0.9995, unit="-", gt=0.9, le=1.0, doc="RLS forgetting factor per tick")
    min_rate_n_s: float = _f(0.2, unit="N/s", ge=0.0, le=100.0, doc="identify only while |dF_d/dt| exceeds")
    min_force_n: float = _f(0.5, unit="N", ge=0.0, le=50.0)
    wall_bandwidth_hz: float = _f(30.0, unit="Hz", gt=0.0, le=200.0)
    trim_rate_1_s: float = _f(1.0, unit="1/s", ge=0.0, le=20.0)
    max_trim_m: float = _f(0.001, unit="m", ge=0.0, le=0.01)
    trim_band_n: float = _f(0.5, unit="N", gt=0.0, le=50.0)


class ResidualNetworkCfg(Strict):
    centres: int = _f(unit="-", ge=1, le=256)
    width: float = _f(unit="-", gt=0.0, le=100.0)
    seed: int = _f(unit="-", ge=0)
    learning_rate: float = _f(unit="-", ge=0.0, le=1e5, doc="Gamma")
    leakage: float = _f(0.0, unit="1/s", ge=0.0, le=100.0)
    max_weight_norm: float = _f(unit="N m", gt=0.0, allow_inf=True, doc="projection bound (inf = none)")
    dead_zone: float = _f(unit="rad/s", ge=0.0, le=1.0)
    posture_centre_rad: Vec3 = _f(unit="rad")
    posture_scale_rad: float = _f(unit="rad", gt=0.0)
    freeze_above_force_n: float = _f(unit="N", ge=0.0, le=50.0, doc="no learning while in contact")
    freeze_average_s: float = _f(0.0, unit="s", ge=0.0, le=60.0,
                                 doc="frozen weights = their running mean over this (0 = last)")


class ArmPaperNetworkCfg(Strict):
    centre_values: list[float] = Field(min_length=1, max_length=15, description="diagonal centres [-]")
    width: float = _f(unit="-", gt=0.0, le=100.0)
    learning_rate: float = _f(unit="-", ge=0.0, le=1e4, doc="Gamma")


class ArmAxes(Strict):
    joint1: AxisCfg
    joint2: AxisCfg
    joint3: AxisCfg
    task_x: AxisCfg
    task_z: AxisCfg
    task_phi: AxisCfg


class ArmControl(ArmAxes):
    rate_hz: float = _f(unit="Hz", ge=100.0, le=5000.0)
    inertia_scaled_reaching: bool = False  # reaching gains in 1/s, shaped by the inertia (not paper_gains)
    impedance: ImpedanceCfg
    wall_tracker: WallTrackerCfg = WallTrackerCfg()
    network: ResidualNetworkCfg
    paper_gains: ArmAxes
    paper_network: ArmPaperNetworkCfg
    hold_frame: Literal["level", "body"] = Field(
        "level", description="a joint-space hold (constant reference, out of contact) measures link 1 "
        "from the true vertical ('level', the paper's frame) or from the body axis ('body': the arm held "
        "along the thrust axis, which puts no torque on the body while the vehicle tilts to accelerate; "
        "for attitude output mode behind a real autopilot, config/autopilot-attitude.yaml) [-]")


# ---------------------------------------------------------------- plant, sensors, scenario
class PlantCfg(Strict):
    parameter_error: float = _f(unit="fraction", ge=0.0, le=0.5, doc="plant parameters within +-")
    tool_mass_kg: float = _f(unit="kg", ge=0.0, le=2.0, doc="unmodelled mass at the end effector")
    platform_force_disturbance_n: float = _f(unit="N", ge=0.0, le=20.0, doc="RMS per axis")
    platform_torque_disturbance_nm: float = _f(unit="N m", ge=0.0, le=2.0, doc="RMS per axis")
    arm_torque_disturbance_nm: float = _f(unit="N m", ge=0.0, le=5.0, doc="RMS per joint")
    disturbance_bandwidth_hz: float = _f(unit="Hz", gt=0.0, le=200.0)
    rotor_inertia_kg_m2: float = _f(0.0, unit="kg m^2", ge=0.0, le=1e-2)
    rotor_speed_rad_s: float = _f(0.0, unit="rad/s", ge=-5000.0, le=5000.0)
    joint_damping_nm_s: float = _f(0.0, unit="N m s", ge=0.0, le=10.0)
    wall_stiffness_n_m: float = _f(unit="N/m", ge=100.0, le=1e7, doc="true wall stiffness")
    wall_damping_n_s_m: float = _f(unit="N s/m", ge=0.0, le=1e5, doc="true wall damping")
    wall_offset_m: float = _f(0.0, unit="m", ge=-0.02, le=0.02,
                              doc="the true wall this far beyond where the mission assumes it")
    wall_motion_amplitude_m: float = _f(0.0, unit="m", ge=0.0, le=0.005, doc="the wall moves along x")
    wall_motion_hz: float = _f(0.0, unit="Hz", ge=0.0, le=20.0, doc="its frequency")
    wind_m_s: Vec3 = _f((0.0, 0.0, 0.0), unit="m/s", doc="mean wind (world x, y, z), drag on the platform")
    turbulence_m_s: float = _f(0.0, unit="m/s", ge=0.0, le=10.0,
                               doc="gust RMS per horizontal axis (Dryden-like; vertical half of it)")
    turbulence_time_s: float = _f(2.0, unit="s", gt=0.0, le=60.0, doc="gust correlation time L/V")
    wind_drag_n_s2_m2: float = _f(0.06, unit="N s^2/m^2", ge=0.0, le=5.0,
                                  doc="0.5 rho Cd A of the vehicle: drag = k |w - v| (w - v)")


class SensorsCfg(Strict):
    """Sensor models (``companion.sim.sensors``). The pose has two channels: position and
    velocity (motion capture through the EKF, ``pose_delay_s``) and attitude and rates (the
    autopilot's IMU/EKF, ``attitude_delay_s``; null = ``pose_delay_s``, the old one-delay
    model). White-noise figures are per sample."""

    enabled: bool
    force_noise_n: float = _f(unit="N", ge=0.0, le=5.0, doc="standard deviation")
    force_bias_n: float = _f(unit="N", ge=-5.0, le=5.0, doc="residual after tare")
    force_resolution_n: float = _f(unit="N", ge=0.0, le=1.0)
    force_delay_s: float = _f(unit="s", ge=0.0, le=0.05)
    position_noise_m: float = _f(unit="m", ge=0.0, le=0.05, doc="white, std per axis")
    velocity_noise_m_s: float = _f(0.0, unit="m/s", ge=0.0, le=1.0, doc="white, std per axis")
    pose_delay_s: float = _f(unit="s", ge=0.0, le=0.1, doc="position and velocity delay")
    attitude_noise_rad: float = _f(unit="rad", ge=0.0, le=0.05, doc="white, std per axis")
    attitude_drift_rad: float = _f(0.0, unit="rad", ge=0.0, le=0.05,
                                   doc="slow attitude wander (Gauss-Markov), std per axis")
    attitude_drift_time_s: float = _f(5.0, unit="s", gt=0.0, le=600.0, doc="wander correlation time")
    rate_noise_rad_s: float = _f(0.0, unit="rad/s", ge=0.0, le=1.0, doc="gyro white noise, std per axis")
    rate_bias_rad_s: float = _f(0.0, unit="rad/s", ge=0.0, le=0.1, doc="residual gyro bias per axis")
    attitude_delay_s: float | None = _f(None, unit="s", ge=0.0, le=0.1,
                                        doc="attitude and rate delay (null = pose_delay_s)")
    rate_delay_s: float | None = _f(None, unit="s", ge=0.0, le=0.1,
                                    doc="rate delay alone (null = attitude_delay_s)")
    joint_resolution_rad: float = _f(unit="rad", ge=0.0, le=0.01)
    joint_noise_rad: float = _f(unit="rad", ge=0.0, le=0.01)
    pose_stream_hz: float | None = _f(
        None, unit="Hz", gt=0.0, le=10_000.0,
        doc="the in-process autopilot streams the pose at this rate and holds it between samples, "
            "as MAVLink telemetry does (null = every physics step; --wire streams at 250 Hz)")


class EstimationCfg(Strict):
    """Controller-side latency compensation of the measured pose (coupled runs;
    ``companion.control.state_predictor``). The latencies are the sensors' nominal figures,
    known to the companion from the message time stamps."""

    enabled: bool = False
    attitude_latency_s: float = _f(0.0, unit="s", ge=0.0, le=0.05, doc="attitude and rate latency")
    position_latency_s: float = _f(0.0, unit="s", ge=0.0, le=0.1, doc="position and velocity latency")
    position_bandwidth_hz: float = _f(0.0, unit="Hz", ge=0.0, le=100.0,
                                      doc="complementary filter on the CoM position (0 = prediction only)")
    velocity_bandwidth_hz: float = _f(0.0, unit="Hz", ge=0.0, le=100.0, doc="velocity measurement blend")
    translation_offset_bandwidth_hz: float = _f(
        0.0, unit="Hz", ge=0.0, le=500.0,
        doc="translation loops: body velocity below this, vehicle-CoM velocity above (0 = body)")
    autopilot_attitude_wn_rad_s: Vec3 | None = _f(
        None, unit="rad/s", doc="attitude mode: natural frequency of the autopilot's attitude loop per axis")
    autopilot_attitude_zeta: float = _f(0.85, unit="-", gt=0.0, le=2.0, doc="its damping")
    autopilot_attitude_tc_s: float | None = _f(
        None, unit="s", ge=0.02, le=0.5,
        doc="attitude mode: the autopilot's attitude response time constant as declared for this "
            "vehicle (ArduCopter ~ ATC_INPUT_TC, PX4 ~ 1 / MC_ROLL_P); sizes the x/y loop check and the "
            "predictor's attitude model (null: autopilot_attitude_wn_rad_s)")
    joint_command_delay_ticks: int = _f(
        0, unit="arm periods", ge=0, le=1, doc="joint commands act this many periods late: predict across it")
    contact_wall_bandwidth_hz: float = _f(0.0, unit="Hz", ge=0.0, le=400.0,
                                          doc="wall distance from the tool's contact below this (0 = off)")
    contact_wall_min_force_n: float = _f(0.5, unit="N", ge=0.0, le=50.0, doc="contact threshold for it")
    contact_velocity_bandwidth_hz: float = _f(
        0.0, unit="Hz", ge=0.0, le=400.0,
        doc="while pressing, the tool's velocity from the force's rate below this, from the kinematics "
            "above (0 = kinematics only)")

    @model_validator(mode="before")
    @classmethod
    def _attitude_tc(cls, data: Any) -> Any:
        """A declared attitude time constant sets the predictor's attitude model: critically
        damped, ``wn = 2 / tc`` (two equal lags summing to tc), yaw included."""
        if isinstance(data, dict) and data.get("autopilot_attitude_tc_s") is not None:
            tc = data["autopilot_attitude_tc_s"]
            if isinstance(tc, int | float) and not isinstance(tc, bool) and tc > 0:
                data = dict(data)
                wn = 2.0 / float(tc)
                data["autopilot_attitude_wn_rad_s"] = (wn, wn, wn)
                data["autopilot_attitude_zeta"] = 1.0
        return data


class FlightCfg(Strict):
    start_position_m: Vec3 = _f(unit="m")
    target_position_m: Vec3 = _f(unit="m")
    start_s: float = _f(unit="s", ge=0.0)
    end_s: float = _f(unit="s", ge=0.0)


class ApproachCfg(Strict):
    start_s: float = _f(unit="s", ge=0.0)
    end_s: float = _f(unit="s", ge=0.0)
    target: Vec3 = _f(unit="m, m, rad", doc="tool (x, z, phi) in the arm base frame at the wall")
    start_joints_rad: Vec3 = _f((0.0, 0.0, 0.0), unit="rad")


class ContactCfg(Strict):
    force_n: float = _f(unit="N", gt=0.0, le=50.0)
    ramp_start_s: float = _f(unit="s", ge=0.0)
    ramp_end_s: float = _f(unit="s", ge=0.0)
    hold_end_s: float = _f(unit="s", ge=0.0)
    release_end_s: float | None = _f(None, unit="s", ge=0.0)


class ScenarioCfg(Strict):
    name: str
    kind: Literal["platform", "arm", "coupled"]
    description: str = ""
    duration_s: float = _f(unit="s", gt=0.0, le=600.0)
    controller: Literal["ngftsmc", "rbfnn-paper", "rbfnn"]
    seed: int = _f(unit="-", ge=0)
    physics_rate_hz: float = _f(unit="Hz", ge=100.0, le=20000.0)
    record_rate_hz: float = _f(unit="Hz", ge=1.0, le=5000.0)
    flight: FlightCfg | None = None
    approach: ApproachCfg | None = None
    contact: ContactCfg

    @model_validator(mode="after")
    def _timeline(self) -> ScenarioCfg:
        c = self.contact
        if not c.ramp_start_s <= c.ramp_end_s <= c.hold_end_s <= self.duration_s:
            raise ValueError("contact: need ramp_start_s <= ramp_end_s <= hold_end_s <= duration_s")
        if c.release_end_s is not None and not c.hold_end_s <= c.release_end_s <= self.duration_s:
            raise ValueError("contact: need hold_end_s <= release_end_s <= duration_s")
        if self.kind in ("platform", "coupled") and self.flight is None:
            raise ValueError(f"flight: required for a {self.kind} scenario")
        if self.kind in ("arm", "coupled"):
            if self.approach is None:
                raise ValueError(f"approach: required for a {self.kind} scenario")
            if not self.approach.start_s < self.approach.end_s <= c.ramp_start_s:
                raise ValueError("approach: need start_s < end_s <= contact.ramp_start_s")
        return self


class StudyProfile(Strict):
    """Everything one offline study run needs."""

    scenario: ScenarioCfg
    vehicle: Vehicle
    plant: PlantCfg
    sensors: SensorsCfg
    platform: PlatformControl
    arm: ArmControl
    estimation: EstimationCfg = EstimationCfg()


# ---------------------------------------------------------------- loading
def _deep_merge(base: dict[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _unalias(node: Any) -> Any:
    """Copy a YAML tree so that ``&anchor``/``*alias`` nodes become independent values."""
    if isinstance(node, dict):
        return {k: _unalias(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_unalias(v) for v in node]
    return node


_YamlLoader: type = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def _file_kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def read_text_file(path: Path, what: str = "a profile or mission file", limit: int = MAX_YAML_BYTES) -> str:
    """The UTF-8 text of a regular file of at most ``limit`` bytes (ProfileError otherwise).

    The kind of file is checked with ``os.stat`` before it is opened, and it is opened with
    ``O_NONBLOCK`` and checked again (``fstat``): a FIFO or a device swapped in between can
    neither block the open nor be read.
    """
    def refuse(problem: str) -> ProfileError:
        return ProfileError([f"{path}: {problem}"])

    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):
            raise refuse(f"{_file_kind(st.st_mode)}, not a regular file; {what} must be a YAML file")
        if st.st_size > limit:
            raise refuse(f"{st.st_size} bytes, larger than the {limit} bytes {what} may have")
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode):
                raise refuse(f"{_file_kind(st.st_mode)}, not a regular file; {what} must be a YAML file")
            chunks: list[bytes] = []
            size = 0
            while size <= limit:
                chunk = os.read(fd, min(1 << 16, limit + 1 - size))
                if not chunk:
                    break
                chunks.append(chunk)
                size += len(chunk)
        finally:
            os.close(fd)
    except OSError as err:
        raise refuse(f"cannot read: {err.strerror or err}") from err
    if size > limit:
        raise refuse(f"larger than the {limit} bytes {what} may have")
    data = b"".join(chunks)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise refuse(f"not UTF-8 text (byte 0x{data[err.start]:02x} at offset {err.start}); "
                     f"{what} must be a YAML file") from err
    nul = text.find("\x00")
    if nul >= 0:
        raise refuse(f"binary data (a NUL byte at offset {nul}); {what} must be a YAML file")
    return text


def _check_yaml_events(text: str, source: str) -> None:
    """Refuse, while parsing and before anything is built, a document that would expand to
    more than :data:`MAX_YAML_NODES` nodes through aliases, has more than
    :data:`MAX_YAML_ALIASES` aliases, nests deeper than :data:`MAX_YAML_DEPTH`, or refers
    to an anchor from inside itself (a recursive alias)."""
    expanded = aliases = 0
    open_nodes: list[tuple[str | None, int]] = []  # (anchor, expanded count at its start)
    sizes: dict[str, int] = {}  # anchor -> expanded size of its node

    def refuse(event: yaml.Event, problem: str) -> ProfileError:
        mark = event.start_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        return ProfileError([f"{source}: not a usable YAML file: {where}{problem}"])

    for event in yaml.parse(text, Loader=_YamlLoader):
        if isinstance(event, yaml.CollectionStartEvent):
            if len(open_nodes) >= MAX_YAML_DEPTH:
                raise refuse(event, f"nested more than {MAX_YAML_DEPTH} levels deep")
            open_nodes.append((event.anchor, expanded))
            expanded += 1
        elif isinstance(event, yaml.CollectionEndEvent):
            anchor, start = open_nodes.pop()
            if anchor is not None:
                sizes[anchor] = expanded - start
        elif isinstance(event, yaml.ScalarEvent):
            expanded += 1
            if event.anchor is not None:
                sizes[event.anchor] = 1
        elif isinstance(event, yaml.AliasEvent):
            aliases += 1
            if aliases > MAX_YAML_ALIASES:
                raise refuse(event, f"more than {MAX_YAML_ALIASES} aliases")
            if any(anchor == event.anchor for anchor, _ in open_nodes):
                name = _clip(str(event.anchor), 80)
                raise refuse(event, f"alias *{name} refers to a node that contains it")
            expanded += sizes.get(str(event.anchor), 1)  # an undefined alias: the composer names it
        if expanded > MAX_YAML_NODES:
            raise refuse(event, f"more than {MAX_YAML_NODES} nodes once the aliases are expanded "
                                "(an alias bomb?)")


def parse_yaml(text: str, source: str) -> Any:
    """``yaml.safe_load`` with the bounds of :func:`_check_yaml_events`; ProfileError names
    ``source``, the line and the column of a problem."""
    try:
        _check_yaml_events(text, source)
        return yaml.load(text, Loader=_YamlLoader)  # a safe loader: CSafeLoader or SafeLoader
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = " ".join(str(p) for p in (err.context, err.problem) if p)
        raise ProfileError([f"{source}: not valid YAML: {where}{problem}"]) from err
    except yaml.YAMLError as err:
        raise ProfileError([f"{source}: not valid YAML: {err}"]) from err
    except RecursionError as err:  # pragma: no cover - the depth bound comes first
        raise ProfileError([f"{source}: not a usable YAML file: nested too deeply"]) from err


def read_yaml_file(path: Path) -> Any:
    """The YAML document of one file, bounded (:func:`read_text_file`, :func:`parse_yaml`)."""
    return parse_yaml(read_text_file(path), str(path))


def load_yaml_tree(
    path: Path, _seen: tuple[Path, ...] = (), _files: list[int] | None = None
) -> dict[str, Any]:
    """Read ``path`` with its ``include:`` files merged underneath it.

    At most :data:`MAX_INCLUDE_DEPTH` levels of includes and :data:`MAX_INCLUDE_FILES`
    files in all (``_files`` counts them across the recursion).
    """
    try:
        path = path.resolve()
    except (OSError, RuntimeError) as err:  # a symlink loop
        raise ProfileError([f"{path}: cannot read: {err}"]) from err
    if path in _seen:
        raise ProfileError([f"{path}: include: circular include"])
    if len(_seen) > MAX_INCLUDE_DEPTH:
        raise ProfileError([f"{_seen[0]}: include: more than {MAX_INCLUDE_DEPTH} levels of includes "
                            f"(reached {path})"])
    files = _files if _files is not None else [0]
    files[0] += 1
    if files[0] > MAX_INCLUDE_FILES:
        raise ProfileError([f"{_seen[0] if _seen else path}: include: more than {MAX_INCLUDE_FILES} "
                            f"files read (includes of includes; reached {path})"])
    data = read_yaml_file(path) or {}
    if not isinstance(data, dict):
        raise ProfileError([f"{path}: the top level must be a mapping"])
    data = _unalias(data)
    merged: dict[str, Any] = {}
    includes = data.pop("include", []) or []
    if isinstance(includes, str):
        includes = [includes]
    for inc in includes:
        merged = _deep_merge(merged, load_yaml_tree(resolve_include(str(inc), path), (*_seen, path), files))
    return _deep_merge(merged, data)


def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def scenario_path(name: str) -> Path:
    """Path of a shipped scenario, or of a YAML file given by path."""
    candidate = Path(name)
    if candidate.suffix in (".yaml", ".yml") and candidate.exists():
        return candidate
    path = SCENARIO_DIR / f"{name}.yaml"
    if not path.exists():
        raise ProfileError(
            [f"scenario: unknown scenario '{name}' (choose from: {', '.join(scenario_names())})"]
        )
    return path


def _unwrap(annotation: Any) -> Any:
    """``X`` from ``Annotated[X, ...]``."""
    while get_origin(annotation) is Annotated:
        annotation = get_args(annotation)[0]
    return annotation


def _members(annotation: Any) -> list[Any]:
    """The alternatives of a union (or the annotation itself)."""
    annotation = _unwrap(annotation)
    if get_origin(annotation) in (Union, types.UnionType):
        return [_unwrap(a) for a in get_args(annotation)]
    return [annotation]


def _field_at(model: type[BaseModel], dotted: str) -> FieldInfo | None:
    """The pydantic field at a dotted path (None if it does not exist).

    The path may step through list indices (``phases.3``) and through the tag of a
    discriminated union (``phases.3.contact.max_force_n``), as pydantic's error locations do.
    """
    current: Any = model
    info: FieldInfo | None = None
    for part in dotted.split("."):
        found = False
        for member in _members(current):
            if get_origin(member) in (list, tuple) and part.isdigit():
                current, found = get_args(member)[0], True
                break
            if isinstance(member, type) and issubclass(member, BaseModel):
                if part in member.model_fields:
                    info = member.model_fields[part]
                    current, found = info.annotation, True
                    break
                tag = member.model_fields.get("type")
                if tag is not None and part in (get_args(tag.annotation) or ()):
                    current, found = member, True
                    break
        if not found:
            return None
    return info


def _locate(model: type[BaseModel], loc: Sequence[Any]) -> tuple[str, FieldInfo | None, Any]:
    """The YAML path of a pydantic error location, its field, and the item annotation.

    pydantic puts the tag of a discriminated union into the location
    (``devices.autopilot.mavlink.url``); the YAML file has no such key, so the tag is left
    out (``devices.autopilot.url``). List and tuple items keep their index
    (``devices.joints.servos.1.can_id``). The item annotation (with its ``Annotated``
    constraints, e.g. of ``PositiveVec3``) is returned when the location ends at an item of
    a list or tuple of plain values, else None.
    """
    current: Any = model
    info: FieldInfo | None = None
    item: Any = None
    path: list[str] = []
    for part in loc:
        key = str(part)
        found = False
        for member in _members(current):
            origin = get_origin(member)
            if origin in (list, tuple) and key.isdigit():
                args = get_args(member)
                index = int(key)
                item = args[0] if origin is list or (len(args) == 2 and args[1] is Ellipsis) else (
                    args[index] if index < len(args) else Any
                )
                current, found = item, True
                path.append(key)
                break
            if isinstance(member, type) and issubclass(member, BaseModel):
                if key in member.model_fields:
                    info = member.model_fields[key]
                    current, found = info.annotation, True
                    item = None
                    path.append(key)
                    break
                if any(get_origin(f.annotation) is Literal and key in get_args(f.annotation)
                       for f in member.model_fields.values()):
                    current, found = member, True  # the union's tag value: not a YAML key
                    break
        if not found:
            path.append(key)
            info, item = None, None
            current = Any
    if isinstance(_model_of(item), type) and issubclass(_model_of(item), BaseModel):
        item = None  # an item that is a section (a phase, a servo): no range of its own
    return ".".join(path), info, item


def _model_of(annotation: Any) -> Any:
    """The BaseModel class inside ``X`` or ``X | None``, else the annotation."""
    for member in _members(annotation):
        if isinstance(member, type) and issubclass(member, BaseModel):
            return member
    return annotation


def leaf_keys(model: type[BaseModel] = StudyProfile, prefix: str = "") -> Iterator[str]:
    """Every settable dotted key of a profile model."""
    for name, info in model.model_fields.items():
        sub = _model_of(info.annotation)
        key = f"{prefix}{name}"
        if isinstance(sub, type) and issubclass(sub, BaseModel):
            yield from leaf_keys(sub, key + ".")
        else:
            yield key


def _bounds(metadata: Iterable[Any]) -> list[str]:
    """``>= 0.0``-style texts of the ge/gt/le/lt constraints in pydantic metadata."""
    bounds: list[str] = []
    for meta in metadata:
        for attr, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
            value = getattr(meta, attr, None)
            if value is not None:
                bounds.append(f"{sym} {value}")
        for attr, text in (("min_length", "at least {} items"), ("max_length", "at most {} items")):
            value = getattr(meta, attr, None)
            if value is not None:
                bounds.append(text.format(value))
        if isinstance(meta, FieldInfo):  # Annotated[float, Field(gt=0)] of a tuple item
            bounds += _bounds(meta.metadata)
    if len(bounds) >= 2 and bounds[-2].startswith("at least ") and bounds[-1].startswith("at most "):
        low, high = bounds[-2].split()[2], bounds[-1].split()[2]
        if low == high:
            bounds[-2:] = [f"exactly {low} items"]
    return bounds


def allowed_range(info: FieldInfo, item: Any = None) -> str:
    """Human text of a field's range and unit, from its metadata.

    ``item``: the annotation of one item of a tuple/list field, when the problem is that
    item; its constraints come first (``each > 0.0``) and its type stands for the field's.
    """
    item_bounds = _bounds(get_args(item)[1:]) if get_origin(item) is Annotated else []
    bounds = ["each " + " and ".join(item_bounds)] if item_bounds else []
    bounds += _bounds(info.metadata)
    annotation = info.annotation if item is None else _unwrap(item)
    choices = getattr(annotation, "__args__", None)
    if getattr(annotation, "__origin__", None) is Literal and choices:
        bounds.append("one of " + ", ".join(str(c) for c in choices))
    text = " and ".join(bounds) if bounds else (getattr(annotation, "__name__", None) or str(annotation))
    if info.description:
        text += f"; {info.description}"
    return text


def _nearby_keys(model: type[BaseModel], key: str) -> str:
    """The valid keys that share the longest dotted prefix with ``key``, for the error."""
    keys = list(leaf_keys(model))
    parts = key.split(".")
    for n in range(len(parts) - 1, 0, -1):
        prefix = ".".join(parts[:n]) + "."
        near = [k for k in keys if k.startswith(prefix)]
        if near:
            shown = ", ".join(near[:12]) + (", ..." if len(near) > 12 else "")
            return f"keys under {prefix[:-1]}: {shown}"
    return "top-level sections: " + ", ".join(model.model_fields)


def apply_overrides(
    tree: dict[str, Any], overrides: list[str], model: type[BaseModel] = StudyProfile
) -> dict[str, Any]:
    """Apply ``KEY=VALUE`` overrides (dotted keys, YAML values) to a raw profile tree."""
    out = copy.deepcopy(tree)
    for item in overrides:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ProfileError([f"--set {item}: expected KEY=VALUE"])
        if _field_at(model, key) is None:
            raise ProfileError([f"--set {key}: no such key ({_nearby_keys(model, key)})"])
        value = parse_yaml(raw, f"--set {key}")
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            child = node.get(part)
            if not isinstance(child, dict):
                child = {}
                node[part] = child
            node = child
        node[parts[-1]] = value
    return out


_FIELD_FIRST = re.compile(r"^[a-z_][a-z0-9_]*(\.[a-z0-9_]+)+: ")
"""A model validator's message that starts with the dotted field it is about."""


def validate_tree(tree: dict[str, Any], source: str, model: type[BaseModel] = StudyProfile) -> Any:
    """Validate a raw tree; raise ProfileError with one line per problem."""
    try:
        return model.model_validate(tree)
    except ValidationError as err:
        problems = []
        for e in err.errors():
            loc, info, item = _locate(model, e["loc"])
            is_tag = e["type"] in ("union_tag_invalid", "union_tag_not_found")
            if is_tag:  # the tag field itself is the problem: name it (devices.autopilot.backend)
                tag = str((e.get("ctx") or {}).get("discriminator", "")).strip("'")
                loc = f"{loc}.{tag}" if loc and tag else loc or tag
            got = e.get("input")
            got_text = "" if isinstance(got, dict) else f", got {got!r}"
            annotation = _model_of(info.annotation) if info is not None and item is None else None
            is_section = isinstance(annotation, type) and issubclass(annotation, BaseModel)
            allowed = (
                f" (allowed: {allowed_range(info, item)})"
                if info is not None and not is_section and not is_tag else ""
            )
            msg = e["msg"]
            own = msg.removeprefix("Value error, ")
            if not loc and e["type"] == "value_error" and _FIELD_FIRST.match(own):
                problems.append(f"{source}: {own}")  # a model check that names its own field
                continue
            problems.append(f"{source}: {loc or '<top>'}: {msg}{got_text}{allowed}")
        raise ProfileError(problems) from err


def load_study_profile(name_or_path: str, overrides: list[str] | None = None) -> StudyProfile:
    """Load a shipped scenario by name (or a file), apply ``--set`` overrides, validate."""
    path = scenario_path(name_or_path)
    tree = apply_overrides(load_yaml_tree(path), overrides or [])
    profile: StudyProfile = validate_tree(tree, str(_display(path)))
    return profile


def _display(path: Path) -> Path:
    try:
        return path.resolve().relative_to(Path.cwd())
    except ValueError:
        return path
