"""Offline study runs: controllers against the simulated plant at fixed rates, as fast as possible.

The controller is held over its period while the plant integrates at the physics rate
(RK4). Controllers only see sensor outputs; the plant carries the parameter errors, the
unmodelled tool and the disturbances.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.control.arm_controller import ArmCommand, ArmMeasurement, ArmReference, ArmSpace
from companion.control.arm_kinematics import PlanarArmKinematics
from companion.control.platform_controller import (
    PlatformReference,
    PlatformState,
)
from companion.control.trajectory import QuinticSegment, quintic_blend
from companion.control.vehicle_controller import ContactTarget, Pose
from companion.profiles.profile import StudyProfile
from companion.sim.arm import ArmPlant
from companion.sim.contact import WallContact
from companion.sim.coupled import CoupledPlant
from companion.sim.disturbance import BandLimitedDisturbance
from companion.sim.quadrotor import QuadrotorPlant, euler_rate_from_body_rate
from companion.sim.sensors import (
    ForceSensorModel,
    JointEncoderModel,
    PoseSensorModel,
    build_sensor_models,
)
from companion.study import builders
from companion.study.metrics import compute_metrics

Progress = Callable[[float], None]
Triple = tuple[float, float, float]


@dataclass
class StudyResult:
    """Time series (one row per record sample) and the metrics of one run."""

    scenario: str
    controller: str
    columns: dict[str, np.ndarray]
    metrics: dict[str, Any]
    weights: dict[str, np.ndarray] = field(default_factory=dict)


class _Recorder:
    """Collects rows of named floats; cheap appends, arrays at the end."""

    def __init__(self, names: list[str]) -> None:
        self.names = names
        self.rows: list[tuple[float, ...]] = []

    def add(self, *values: float) -> None:
        self.rows.append(values)

    def add_row(self, row: tuple[float, ...]) -> None:
        """One row already in column order (no argument packing: the 1 kHz arm record)."""
        self.rows.append(row)

    def arrays(self) -> dict[str, np.ndarray]:
        data = np.array(self.rows, dtype=float).reshape(-1, len(self.names))
        return {name: data[:, i] for i, name in enumerate(self.names)}


def _sensors(profile: StudyProfile, seed: int) -> tuple[ForceSensorModel, PoseSensorModel, JointEncoderModel]:
    models = build_sensor_models(profile.sensors, seed)
    return models["force_model"], models["pose_model"], models["encoder_model"]


def _disturbances(profile: StudyProfile, seed: int
                  ) -> tuple[BandLimitedDisturbance, BandLimitedDisturbance, BandLimitedDisturbance]:
    p = profile.plant
    bw = p.disturbance_bandwidth_hz
    return (
        BandLimitedDisturbance([p.platform_force_disturbance_n] * 3, bw, seed + 21),
        BandLimitedDisturbance([p.platform_torque_disturbance_nm] * 3, bw, seed + 22),
        BandLimitedDisturbance([p.arm_torque_disturbance_nm] * 3, bw, seed + 23),
    )


def _flight_segment(profile: StudyProfile) -> QuinticSegment:
    f = profile.scenario.flight
    assert f is not None
    return QuinticSegment(f.start_s, f.end_s - f.start_s, f.start_position_m, f.target_position_m)


def run_study(profile: StudyProfile, controller: str | None = None,
              progress: Progress | None = None) -> StudyResult:
    """Run the profile's scenario with ``controller`` (default: the profile's)."""
    name = controller or profile.scenario.controller
    variant = builders.variant_of(name)
    kind = profile.scenario.kind
    started = time.perf_counter()
    if kind == "platform":
        columns, weights = _run_platform(profile, variant, progress)
    elif kind == "arm":
        columns, weights = _run_arm(profile, variant, progress)
    else:
        columns, weights = _run_coupled(profile, variant, progress)
    wall_s = time.perf_counter() - started
    metrics = compute_metrics(profile, columns)
    metrics["controller"] = name
    metrics["realtime_factor"] = profile.scenario.duration_s / wall_s
    metrics["wall_time_s"] = wall_s
    return StudyResult(profile.scenario.name, name, columns, metrics, weights)


PLATFORM_COLUMNS = [
    "t", "x", "y", "z", "x_d", "y_d", "z_d", "roll", "pitch", "yaw", "roll_d", "pitch_d", "yaw_d",
    "u1", "u2", "u3", "u4", "force_d",
]


def _platform_state(pose: tuple[Any, Any, Any, Any]) -> PlatformState:
    p, a, v, w = pose
    return PlatformState(
        (float(p[0]), float(p[1]), float(p[2])), (float(v[0]), float(v[1]), float(v[2])),
        (float(a[0]), float(a[1]), float(a[2])), (float(w[0]), float(w[1]), float(w[2])),
    )


def _run_platform(profile: StudyProfile, variant: builders.ControllerVariant, progress: Progress | None
                  ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    sc = profile.scenario
    rng = np.random.default_rng(sc.seed)
    plant = QuadrotorPlant(
        builders.plant_quadrotor_params(profile, rng, profile.vehicle.platform.mass_kg),
        position_m=sc.flight.start_position_m if sc.flight else (0, 0, 0), ground=False,
    )
    ctl = builders.build_platform_controller(profile, variant)
    _, pose_sensor, _ = _sensors(profile, sc.seed)
    dist_force, dist_torque, _ = _disturbances(profile, sc.seed)
    flight = _flight_segment(profile)
    dt_phys = 1.0 / sc.physics_rate_hz
    n_ctrl = builders.integer_ratio(sc.physics_rate_hz, profile.platform.rate_hz, "platform.rate_hz")
    dt_ctrl = n_ctrl * dt_phys
    steps = round(sc.duration_s / dt_phys)
    rec = _Recorder(PLATFORM_COLUMNS)
    thrust, torque = 0.0, (0.0, 0.0, 0.0)
    hover_thrust = profile.vehicle.platform.mass_kg * profile.vehicle.platform.gravity_m_s2
    thrust = hover_thrust
    report_every = max(1, steps // 100)
    for k in range(steps):
        t = k * dt_phys
        force_d, _ = builders.force_profile(t, sc.contact)
        if k % n_ctrl == 0:
            pos, vel, acc = flight.sample(t)
            ref = PlatformReference((pos[0], pos[1], pos[2]), (vel[0], vel[1], vel[2]),
                                    (acc[0], acc[1], acc[2]), 0.0, force_d)
            meas = pose_sensor.measure(t, plant.position_m, plant.attitude_rad, plant.velocity_m_s,
                                       plant.euler_rate_rad_s)
            cmd = ctl.step(dt_ctrl, ref, _platform_state(meas))
            thrust, torque = cmd.thrust_n, cmd.torque_nm
            pt, at = plant.position_m, plant.attitude_rad
            rec.add(t, pt[0], pt[1], pt[2], pos[0], pos[1], pos[2], at[0], at[1], at[2], *cmd.attitude_rad,
                    thrust, *torque, force_d)
        f_dist = dist_force.value(t)
        ext_force = (f_dist[0] - force_d, f_dist[1], f_dist[2])  # the wall pushes the platform back
        plant.step(dt_phys, thrust, torque, ext_force, tuple(dist_torque.value(t)))
        if progress is not None and k % report_every == 0:
            progress(k / steps)
    weights = {} if ctl.network_weights is None else {"platform": ctl.network_weights.copy()}
    return rec.arrays(), weights


ARM_COLUMNS = [
    "t", "q1", "q2", "q3", "q1_d", "q2_d", "q3_d", "ee_x", "ee_z", "ee_phi", "ee_x_d", "ee_z_d", "ee_phi_d",
    "force", "force_meas", "force_d", "tau1", "tau2", "tau3", "net1", "net2", "net3", "task",
]


class _ArmLoop:
    """The arm's reference generation + inner loop, shared by the arm and coupled runs."""

    def __init__(self, profile: StudyProfile, variant: builders.ControllerVariant) -> None:
        sc = profile.scenario
        assert sc.approach is not None
        self.profile = profile
        self.ctl = builders.build_arm_controller(profile, variant)
        self.impedance = builders.build_impedance(profile)
        self.tracker = builders.build_wall_tracker(profile)
        self.kin = PlanarArmKinematics(profile.vehicle.arm.link_lengths_m)
        self.target = sc.approach.target
        q_goal = self.kin.inverse(*self.target)
        self.approach = QuinticSegment(sc.approach.start_s, sc.approach.end_s - sc.approach.start_s,
                                       sc.approach.start_joints_rad, q_goal)
        start = self.approach.start
        self._approach_start = (start[0], start[1], start[2])
        self._approach_delta = (q_goal[0] - start[0], q_goal[1] - start[1], q_goal[2] - start[2])
        self._approach_end_s = sc.approach.end_s
        self._ramp_start_s = sc.contact.ramp_start_s
        self.dt = 1.0 / profile.arm.rate_hz
        self.in_contact_phase = False
        self.last_tau = (0.0, 0.0, 0.0)

    def approach_sample(self, t: float) -> tuple[Triple, Triple, Triple]:
        """``self.approach.sample(t)`` (the same numbers) without its generic per-coordinate loops."""
        b, bd, bdd = quintic_blend(t, self.approach.t0, self.approach.duration)
        s0, s1, s2 = self._approach_start
        d0, d1, d2 = self._approach_delta
        return ((s0 + b * d0, s1 + b * d1, s2 + b * d2), (bd * d0, bd * d1, bd * d2),
                (bdd * d0, bdd * d1, bdd * d2))

    def step(self, t: float, q: Triple, qd: Triple, force_meas: float, wall_x: float,
             base_velocity_x: float = 0.0, gravity_xz: tuple[float, float] | None = None,
             joint_reference: bool = True) -> tuple[ArmCommand, tuple[float, ...], float]:
        """Torques for one arm period; returns (command, reference row, desired force).

        In task space the reference row's joint part is the inverse kinematics of the task
        reference (for the metrics), or NaN with ``joint_reference=False`` (filled in after
        the run by :func:`_task_joint_reference`).
        """
        if t < self._approach_end_s:  # free space: no force is asked for before the approach ends
            force_d = 0.0
            pos, vel, acc = self.approach_sample(t)
            ref = ArmReference(ArmSpace.JOINT, pos, vel, acc)
            q_ref = pos
            eta_ref = self.kin.forward(pos) if joint_reference else _NAN3
        else:
            force_d, force_rate = builders.force_profile(t, self.profile.scenario.contact)
            if t >= self._ramp_start_s:
                if not self.in_contact_phase:
                    self.impedance.reset()
                    if self.tracker is not None:
                        self.tracker.reset(wall_x)
                    self.in_contact_phase = True
                stiffness = None
                if self.tracker is not None:
                    tool_x = self.kin.forward(q)[0]
                    est = self.tracker.update(self.dt, force_meas, force_d, force_rate, tool_x)
                    wall_x, stiffness = est.wall_x_m, est.stiffness_n_m
                x_d, xd_d, xdd_d = self.impedance.step(wall_x, force_d, force_rate, force_meas, stiffness)
            else:
                x_d, xd_d, xdd_d = wall_x, 0.0, 0.0
            eta_ref = (x_d, self.target[1], self.target[2])
            ref = ArmReference(ArmSpace.TASK, eta_ref, (xd_d - base_velocity_x, 0.0, 0.0), (xdd_d, 0.0, 0.0))
            q_ref = _NAN3
            if joint_reference:
                with contextlib.suppress(ValueError):
                    q_ref = self.kin.inverse(*eta_ref)
        cmd = self.ctl.step(self.dt, ref, ArmMeasurement(q, qd, force_meas, gravity_xz))
        return cmd, (*q_ref, *eta_ref), force_d


_NAN3 = (math.nan, math.nan, math.nan)


def _task_joint_reference(kin: PlanarArmKinematics, columns: dict[str, np.ndarray]) -> None:
    """Fill in the references left out of the loop: the inverse kinematics of eta_d in task
    space, the forward kinematics of q_d in joint space."""
    for i in np.flatnonzero(np.isnan(columns["ee_x_d"])):
        eta = kin.forward((columns["q1_d"][i], columns["q2_d"][i], columns["q3_d"][i]))
        columns["ee_x_d"][i], columns["ee_z_d"][i], columns["ee_phi_d"][i] = eta
    rows = np.flatnonzero(np.isnan(columns["q1_d"]))
    for i in rows:
        with contextlib.suppress(ValueError):
            q = kin.inverse(columns["ee_x_d"][i], columns["ee_z_d"][i], columns["ee_phi_d"][i])
            columns["q1_d"][i], columns["q2_d"][i], columns["q3_d"][i] = q


def _true_wall(profile: StudyProfile, assumed_x_m: float) -> WallContact:
    """The simulated wall: ``plant.wall_*`` (the controllers only know ``assumed_x_m``)."""
    p = profile.plant
    return WallContact(assumed_x_m + p.wall_offset_m, p.wall_stiffness_n_m, p.wall_damping_n_s_m,
                       motion_amplitude_m=p.wall_motion_amplitude_m, motion_hz=p.wall_motion_hz)


def _run_arm(profile: StudyProfile, variant: builders.ControllerVariant, progress: Progress | None
             ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    sc = profile.scenario
    assert sc.approach is not None
    rng = np.random.default_rng(sc.seed)
    wall_x = sc.approach.target[0]  # where the controller believes the wall is
    wall = _true_wall(profile, wall_x)
    plant = ArmPlant(builders.plant_arm_params(profile, rng), q0=sc.approach.start_joints_rad, wall=wall)
    loop = _ArmLoop(profile, variant)
    force_sensor, _, encoders = _sensors(profile, sc.seed)
    _, _, dist_joint = _disturbances(profile, sc.seed)
    dt_phys = 1.0 / sc.physics_rate_hz
    n_ctrl = builders.integer_ratio(sc.physics_rate_hz, profile.arm.rate_hz, "arm.rate_hz")
    steps = round(sc.duration_s / dt_phys)
    rec = _Recorder(ARM_COLUMNS)
    report_every = max(1, steps // 100)
    # the disturbance is a smooth function of time: evaluate it once for the whole run
    disturbance = dist_joint.values(np.arange(steps) * dt_phys).tolist()
    ideal = not profile.sensors.enabled
    approach_end_s = sc.approach.end_s
    record = rec.add_row  # one row per arm period, in ARM_COLUMNS order
    with _stops_on_divergence():
        _arm_steps(steps, dt_phys, n_ctrl, ideal, plant, encoders, force_sensor, loop, wall_x, record,
                   approach_end_s, disturbance, progress, report_every)
    columns = rec.arrays()
    _task_joint_reference(loop.kin, columns)
    weights = {} if loop.ctl.network_weights is None else {"arm": loop.ctl.network_weights.copy()}
    return columns, weights


@contextlib.contextmanager
def _stops_on_divergence() -> Any:
    """A law that raised (non-finite torque, singular Jacobian) or a plant that blew up ends
    the run there; the metrics report it as diverged at the last recorded time."""
    with contextlib.suppress(ArithmeticError, ValueError, np.linalg.LinAlgError):
        yield


def _arm_steps(steps: int, dt_phys: float, n_ctrl: int, ideal: bool, plant: ArmPlant,
               encoders: JointEncoderModel, force_sensor: ForceSensorModel, loop: _ArmLoop, wall_x: float,
               record: Callable[[tuple[float, ...]], None], approach_end_s: float,
               disturbance: list[list[float]], progress: Progress | None, report_every: int) -> None:
    tau: tuple[float, float, float] = (0.0, 0.0, 0.0)
    for k in range(steps):
        t = k * dt_phys
        if k % n_ctrl == 0:
            if ideal:
                q, qd = plant.joint_state()
                fm = plant.contact_force_n
            else:
                qm, qdm = encoders.measure(plant.q, plant.qd)
                fm = force_sensor.measure(t, plant.contact_force_n)
                q = (float(qm[0]), float(qm[1]), float(qm[2]))
                qd = (float(qdm[0]), float(qdm[1]), float(qdm[2]))
            cmd, ref_row, force_d = loop.step(t, q, qd, fm, wall_x, joint_reference=False)
            tau = cmd.torque_nm
            ex, ez, ephi = plant.ee_pose()
            (pq0, pq1, pq2), _ = plant.joint_state()
            q_d0, q_d1, q_d2, ee_d0, ee_d1, ee_d2 = ref_row
            net0, net1, net2 = cmd.network_torque_nm
            record((t, pq0, pq1, pq2, q_d0, q_d1, q_d2, ex, ez, ephi, ee_d0, ee_d1, ee_d2,
                    plant.contact_force_n, fm, force_d, tau[0], tau[1], tau[2], net0, net1, net2,
                    float(t >= approach_end_s)))
        plant.step(dt_phys, tau, disturbance[k])
        if progress is not None and k % report_every == 0:
            progress(k / steps)


def _run_coupled(profile: StudyProfile, variant: builders.ControllerVariant, progress: Progress | None
                 ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Arm under the quadrotor (``CoupledPlant``): fly, approach, press, hold, release.

    The coupling logic is :class:`companion.control.vehicle_controller.VehicleController` (the same
    class the onboard app runs); see its module docstring. Per arm period: one pose sample,
    :meth:`~VehicleController.estimate` (latency compensation when ``estimation.enabled``),
    the arm step, and :meth:`~VehicleController.rotor_torque` (the arm's reaction cancelled
    in the rotor torques in the same cycle the joint torques are sent: a platform period
    late, the stale joint-1 torque acts as negative pitch damping). Per platform period:
    the platform law (Eq. 12 from the DESIRED force; ``platform.contact_x`` while pressing,
    ramp to the end of the release, handed over as ``platform.gain_handover_s`` says).
    In contact the wall is found online (``arm.wall_tracker``, in the world frame: see
    ``VehicleController``).
    """
    sc = profile.scenario
    assert sc.approach is not None and sc.flight is not None
    rng = np.random.default_rng(sc.seed)
    vehicle = profile.vehicle
    arm_params = builders.plant_arm_params(profile, rng)
    body_mass = vehicle.platform.mass_kg - sum(vehicle.arm.link_masses_kg)
    quad_params = builders.plant_quadrotor_params(profile, rng, body_mass)
    mount = vehicle.arm.mount_offset_m
    wall_x_world = sc.flight.target_position_m[0] + mount[0] + sc.approach.target[0]
    if profile.plant.wall_motion_amplitude_m > 0.0 and profile.plant.wall_motion_hz > 0.0:
        raise ValueError("plant.wall_motion_amplitude_m: a moving wall is simulated in arm scenarios only "
                         "(set it to 0 for a coupled scenario)")
    wall = _true_wall(profile, wall_x_world)
    plant = CoupledPlant(quad_params, arm_params, mount_offset_body_m=mount, wall=wall,
                         q0=sc.approach.start_joints_rad, position_m=sc.flight.start_position_m, ground=False)
    vc = builders.build_vehicle_controller(profile, variant, builders.build_wall_tracker(profile))
    arm = _ArmLoop(profile, variant)  # reference generation (approach trajectory, IK for records)
    force_sensor, pose_sensor, encoders = _sensors(profile, sc.seed)
    dist_force, dist_torque, dist_joint = _disturbances(profile, sc.seed)
    flight = _flight_segment(profile)
    dt_phys = 1.0 / sc.physics_rate_hz
    n_arm = builders.integer_ratio(sc.physics_rate_hz, profile.arm.rate_hz, "arm.rate_hz")
    n_plat = builders.integer_ratio(sc.physics_rate_hz, profile.platform.rate_hz, "platform.rate_hz")
    if n_plat % n_arm:
        raise ValueError("coupled: platform.rate_hz must divide arm.rate_hz")
    dt_arm = n_arm * dt_phys
    dt_plat = n_plat * dt_phys
    steps = round(sc.duration_s / dt_phys)
    rec_arm = _Recorder(ARM_COLUMNS)
    rec_plat = _Recorder(PLATFORM_COLUMNS)
    thrust = vehicle.platform.mass_kg * vehicle.platform.gravity_m_s2
    torque: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tau: tuple[float, float, float] = (0.0, 0.0, 0.0)
    applied: tuple[float, float, float] = (0.0, 0.0, 0.0)
    fm = 0.0
    pose = _pose(pose_sensor.measure(0.0, plant.position_m, plant.attitude_rad, plant.velocity_m_s,
                                     plant.euler_rate_rad_s))
    # the tool is on the wall from the ramp until the release has ended (as the app's
    # contact phase, release included): the platform's x runs on its contact gains then
    release_end = sc.contact.release_end_s
    pressing = (sc.contact.ramp_start_s, sc.contact.hold_end_s if release_end is None else release_end)
    target = sc.approach.target
    report_every = max(1, steps // 100)
    # the disturbances at every physics step, in one numpy call each (as the arm scenario)
    times = np.arange(steps) * dt_phys
    force_table = dist_force.values(times).tolist()
    torque_table = dist_torque.values(times).tolist()
    joint_table = dist_joint.values(times).tolist()
    with _stops_on_divergence():
        for k in range(steps):
            t = k * dt_phys
            arm_tick, plat_tick = k % n_arm == 0, k % n_plat == 0
            if arm_tick:
                # one pose sample per arm period: the level-frame compensation needs the attitude
                # at the arm's rate (1 mrad of pitch is ~0.4 mm at the tool)
                q, qd = encoders.measure_floats(*plant.joint_floats())
                p_true, att_true, v_true, rate_true = plant.pose_floats()
                meas = _pose(pose_sensor.measure_floats(t, p_true, att_true, v_true,
                                                        euler_rate_from_body_rate(att_true, rate_true)))
                pushing = fm if t >= sc.contact.ramp_start_s else 0.0
                pose = vc.estimate(dt_arm, meas, q, qd, thrust, torque, pushing)
            if plat_tick:
                force_d, _ = builders.force_profile(t, sc.contact)
                pos, vel, acc = flight.sample(t)
                ref = PlatformReference((pos[0], pos[1], pos[2]), (vel[0], vel[1], vel[2]),
                                        (acc[0], acc[1], acc[2]), 0.0, force_d,
                                        in_contact=pressing[0] <= t < pressing[1])
                cmd = vc.platform_step(dt_plat, pose, ref, reaction_feedforward=False)
                thrust, torque = cmd.thrust_n, cmd.torque_nm
                pt, at = plant.position_m, plant.attitude_rad
                rec_plat.add(t, pt[0], pt[1], pt[2], pos[0], pos[1], pos[2], at[0], at[1], at[2],
                             *cmd.attitude_rad, thrust, *applied, force_d)
            if arm_tick:
                fm = force_sensor.measure(t, plant.contact_force_n)
                force_d, force_rate = builders.force_profile(t, sc.contact)
                if t < sc.approach.end_s:
                    jp, jv, ja = arm.approach_sample(t)
                    arm_cmd = vc.arm_joint_step(dt_arm, pose, q, qd, fm, (jp[0], jp[1], jp[2]),
                                                (jv[0], jv[1], jv[2]), (ja[0], ja[1], ja[2]))
                    q_ref: tuple[float, ...] = (jp[0], jp[1], jp[2])
                    eta_ref: tuple[float, ...] = arm.kin.forward(q_ref)
                else:
                    # before the ramp the impedance sees zero desired and measured force: the tool
                    # reference is the wall itself
                    in_ramp = t >= sc.contact.ramp_start_s
                    goal = ContactTarget(wall_x_world, target[1], target[2], force_d if in_ramp else 0.0,
                                         force_rate if in_ramp else 0.0)
                    arm_cmd = vc.arm_contact_step(dt_arm, pose, q, qd, fm if in_ramp else 0.0, goal)
                    eta_ref = vc.last_tool_ref
                    try:
                        q_ref = arm.kin.inverse(*eta_ref)
                    except ValueError:
                        q_ref = (math.nan, math.nan, math.nan)
                tau = arm_cmd.torque_nm
                # the arm's reaction on the body cancelled in the same cycle (see docstring)
                applied = vc.rotor_torque(torque, pose)
                ee = plant.ee_position_world()
                base_true = plant.position_m + plant.rotation @ np.asarray(mount)
                q_true = plant.q
                pitch_true = float(plant.attitude_rad[1])
                rec_arm.add(t, q_true[0] - pitch_true, q_true[1], q_true[2], *q_ref,
                            ee[0] - base_true[0], ee[2] - base_true[2], float(sum(q_true)) - pitch_true,
                            *eta_ref, plant.contact_force_n, fm, force_d, *tau,
                            *arm_cmd.network_torque_nm, float(t >= sc.approach.end_s))
            elif plat_tick:
                applied = vc.rotor_torque(torque, pose)
            plant.step(dt_phys, thrust, applied, tau, force_table[k], torque_table[k], joint_table[k])
            if progress is not None and k % report_every == 0:
                progress(k / steps)
    columns = {f"arm.{k}": v for k, v in rec_arm.arrays().items()}
    columns.update({f"platform.{k}": v for k, v in rec_plat.arrays().items()})
    weights = {}
    if vc.platform.network_weights is not None:
        weights["platform"] = vc.platform.network_weights.copy()
    if vc.arm.network_weights is not None:
        weights["arm"] = vc.arm.network_weights.copy()
    return columns, weights


def _pose(sample: tuple[Any, Any, Any, Any]) -> Pose:
    p, a, v, w = sample
    return Pose((float(p[0]), float(p[1]), float(p[2])), (float(v[0]), float(v[1]), float(v[2])),
                (float(a[0]), float(a[1]), float(a[2])), (float(w[0]), float(w[1]), float(w[2])))
