"""Attitude loops and mode settings of real autopilots, for the simulated flight controller.

:class:`~companion.sim.flight_controller.FlightController` flies one of three models
(``FlightControllerParams.model``):

* ``ideal``: the geometric PD on SO(3) at 35 rad/s of ``flight_controller.py`` (the default;
  existing results are unchanged);
* ``ardupilot``: ArduCopter's attitude controller (libraries/AC_AttitudeControl), modelled
  from its documented structure and stock parameters, not from its code:

  1. input shaping: the attitude *target* moves towards the commanded attitude with the
     square-root controller of gain ``1 / ATC_INPUT_TC`` (ATC_INPUT_TC, default 0.15 s) and
     its rate changes by at most ``ATC_ACCEL_R_MAX`` / ``ATC_ACCEL_P_MAX`` (110000 cdeg/s^2)
     / ``ATC_ACCEL_Y_MAX`` (27000 cdeg/s^2) per second (Eq. A1 below);
  2. angle loop: body-rate target = square-root controller of the error between the
     target and the measured attitude, gain ``ATC_ANG_RLL_P`` / ``ATC_ANG_PIT_P`` /
     ``ATC_ANG_YAW_P`` (4.5), acceleration bound half the axis limit, plus the target's own
     rate as feed-forward (ATC_RATE_FF_ENAB 1);
  3. rate PIDs ``ATC_RAT_RLL_*`` / ``ATC_RAT_PIT_*`` (P = I = 0.135, D = 0.0036, IMAX 0.5,
     target and derivative filters FLTT / FLTD 20 Hz), ``ATC_RAT_YAW_*`` (P 0.18, I 0.018,
     error filter FLTE 2.5 Hz); output normalised (-1..1) times the frame's torque authority;
  4. ANGLE_MAX (3000 cdeg) bounds the lean of GUIDED attitude targets; with a thrust
     target the throttle is divided by cos(tilt) (ANGLE_BOOST 1).

* ``px4``: PX4's multicopter attitude and rate controllers (src/modules/mc_att_control,
  mc_rate_control), from their documented laws and parameters: body-rate setpoint
  ``2 sign(q_e,w) q_e,xyz * (MC_ROLL_P, MC_PITCH_P, MC_YAW_P)`` on the quaternion error
  ``q_e = q^-1 q_sp`` (stock 6.5, 6.5, 2.8; the SIH quadrotor of the SITL runs in issue
  11 reported 4.0), clipped to MC_ROLLRATE_MAX / MC_PITCHRATE_MAX 220 deg/s,
  MC_YAWRATE_MAX 200 deg/s; rate PID with gain K (MC_ROLLRATE_P 0.15, _I 0.2, _D 0.003,
  _K 1, integrator limit MC_RR_INT_LIM 0.3; yaw MC_YAWRATE_P 0.2, _I 0.1), D on the
  measured rate (IMU_DGYRO_CUTOFF 30 Hz); output normalised times the torque authority.

Torque authority: both autopilots' rate loops end in a normalised command that the
mixer/allocator turns into motor thrusts, so what 1.0 means in N m depends on the frame.
``torque_per_output_nm`` is that figure for the simulated vehicle; the default (6, 6, 3)
N m with J = 0.032 kg m^2 gives a roll/pitch rate loop of about 25 rad/s with the stock
P gains, a tuned medium quad. The plant's own ``max_torque_nm`` still clips the result.

Small-angle structure: the shaped target and the errors are per-axis Euler angles (Z-Y-X),
the body-rate feed-forward the Euler-rate target; accurate for the tilts a position-holding
companion commands (< 15 deg).

Equations: (A1) ``w_t <- clip(sqrt_ctrl(a_sp - a_t, 1/tc, acc) , w_t +- acc dt)``,
``a_t <- a_t + w_t dt``; (A2) ``w_sp = sqrt_ctrl(a_t - a, P_ang, acc/2) + w_t``;
(A3) ``u = P e + I int(e) + D de/dt``, ``tau = u * torque_per_output``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "ArduCopterAttitude",
    "ArduCopterParams",
    "AttitudeLoop",
    "Px4Attitude",
    "Px4Params",
    "apply_parameters",
    "build_attitude_loop",
    "parameter_names",
    "sqrt_controller",
]

Triple = tuple[float, float, float]
Vec = Sequence[float] | Any  # a sequence or a numpy vector of 3 floats


def _cdeg(v: float) -> float:
    """Centidegrees (ArduPilot units) -> rad."""
    return math.radians(v / 100.0)


def sqrt_controller(error: float, p: float, accel_max: float, dt: float) -> float:
    """Rate [unit/s] that brings ``error`` to zero: linear ``p e`` near zero, the
    constant-deceleration curve ``sqrt(2 a (|e| - a / (2 p^2)))`` beyond ``a / p^2``
    (the two meet with equal value and slope), never more than ``|e| / dt`` (no overshoot
    within one step). ``accel_max`` <= 0: linear only."""
    if accel_max <= 0.0 or p <= 0.0:
        out = p * error
    else:
        linear = accel_max / (p * p)
        mag = abs(error)
        if mag > linear:
            out = math.copysign(math.sqrt(2.0 * accel_max * (mag - 0.5 * linear)), error)
        else:
            out = p * error
    if dt > 0.0:
        cap = abs(error) / dt
        out = max(-cap, min(cap, out))
    return out


def _lowpass_alpha(cutoff_hz: float, dt: float) -> float:
    if cutoff_hz <= 0.0:
        return 1.0
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt / (dt + rc)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class ArduCopterParams:
    """ArduCopter stock parameters (SI units; the ArduPilot name and its default in brackets).

    Attitude: input_tc_s [ATC_INPUT_TC 0.15 s]; accel_max_rad_s2 [ATC_ACCEL_R_MAX,
    ATC_ACCEL_P_MAX 110000 cdeg/s^2, ATC_ACCEL_Y_MAX 27000 cdeg/s^2]; angle_p
    [ATC_ANG_RLL_P, ATC_ANG_PIT_P, ATC_ANG_YAW_P 4.5]; rate_p/i/d, rate_imax [ATC_RAT_*];
    rate_target_filter_hz [FLTT 20 Hz], rate_error_filter_hz [FLTE 0, yaw 2.5 Hz],
    rate_d_filter_hz [FLTD 20 Hz]; angle_max_rad [ANGLE_MAX 3000 cdeg]; angle_boost
    [ANGLE_BOOST 1].
    Modes: guid_timeout_s [GUID_TIMEOUT 3 s]; land_speed_m_s [LAND_SPEED 50 cm/s] below
    land_alt_low_m [LAND_ALT_LOW 1000 cm], land_speed_high_m_s above it [LAND_SPEED_HIGH 0
    -> WPNAV_SPEED_DN 150 cm/s]; pilot_speed_dn_m_s [PILOT_SPEED_DN 0 -> PILOT_SPEED_UP
    250 cm/s]: LOITER's climb rate with the throttle stick at the bottom (no RC), reached at
    pilot_accel_z_m_s2 [PILOT_ACCEL_Z 250 cm/s^2]; rtl_alt_m [RTL_ALT 1500 cm],
    rtl_cone_slope [RTL_CONE_SLOPE 3], rtl_alt_min_m [RTL_ALT_MIN 200 cm]; land_detect_s:
    landed after this long on the ground, then LAND disarms [LAND_DETECTOR 1 s].
    Estimator: ekf_origin_delay_s: no position estimate (no LOCAL_POSITION_NED, arming
    refused "Need Position Estimate") until this long after boot (SITL: ~40 s until the EKF
    has a GPS origin; 0 = at once).
    Telemetry: stream_hz: what an unconfigured port streams before any
    SET_MESSAGE_INTERVAL (SRn_EXTRA1 4 Hz: ATTITUDE; SRn_POSITION 3 Hz: LOCAL_POSITION_NED;
    SRn_EXT_STAT 2 Hz: SYS_STATUS), requests capped at max_stream_hz [SCHED_LOOP_RATE 400].
    """

    input_tc_s: float = 0.15
    accel_max_rad_s2: Triple = (_cdeg(110000.0), _cdeg(110000.0), _cdeg(27000.0))
    angle_p: Triple = (4.5, 4.5, 4.5)
    rate_p: Triple = (0.135, 0.135, 0.18)
    rate_i: Triple = (0.135, 0.135, 0.018)
    rate_d: Triple = (0.0036, 0.0036, 0.0)
    rate_imax: Triple = (0.5, 0.5, 0.5)
    rate_target_filter_hz: Triple = (20.0, 20.0, 20.0)
    rate_error_filter_hz: Triple = (0.0, 0.0, 2.5)
    rate_d_filter_hz: Triple = (20.0, 20.0, 20.0)
    torque_per_output_nm: Triple = (6.0, 6.0, 3.0)
    angle_max_rad: float = _cdeg(3000.0)
    angle_boost: bool = True
    guid_timeout_s: float = 3.0
    land_speed_m_s: float = 0.5
    land_speed_high_m_s: float = 1.5
    land_alt_low_m: float = 10.0
    pilot_speed_dn_m_s: float = 2.5
    pilot_accel_z_m_s2: float = 2.5
    rtl_alt_m: float = 15.0
    rtl_cone_slope: float = 3.0
    rtl_alt_min_m: float = 2.0
    land_detect_s: float = 1.0
    ekf_origin_delay_s: float = 0.0
    stream_hz: dict[str, float] = field(default_factory=lambda: {
        "ATTITUDE": 4.0, "ATTITUDE_QUATERNION": 4.0, "LOCAL_POSITION_NED": 3.0, "SYS_STATUS": 2.0})
    max_stream_hz: float = 400.0


@dataclass(frozen=True)
class Px4Params:
    """PX4 stock parameters (SI units; PX4 name and default in brackets).

    Attitude: att_p [MC_ROLL_P 6.5, MC_PITCH_P 6.5, MC_YAW_P 2.8]; yaw_weight
    [MC_YAW_WEIGHT 0.4]; rate_max_rad_s [MC_ROLLRATE_MAX, MC_PITCHRATE_MAX 220 deg/s,
    MC_YAWRATE_MAX 200 deg/s]; rate_k/p/i/d [MC_ROLLRATE_K 1, _P 0.15, _I 0.2, _D 0.003; yaw
    MC_YAWRATE_P 0.2, _I 0.1, _D 0]; rate_int_lim [MC_RR_INT_LIM 0.3, MC_YR_INT_LIM 0.3];
    d_filter_hz [IMU_DGYRO_CUTOFF 30 Hz].
    Offboard: of_loss_t_s [COM_OF_LOSS_T 1 s]; obl_rc_act [COM_OBL_RC_ACT 0: Position;
    1 Altitude, 2 Stabilized, 3 Return, 4 Land, 5 Hold]; without RC (a companion-only
    vehicle) the stick modes 0-2 cannot run and PX4's failsafe falls back to Return, which
    is what the SIH SITL of issue 11 did 1-1.6 s after a 3 s freeze; stream_min_hz: OFFBOARD
    needs setpoints at more than 2 Hz; stream_before_s: and for about 1 s before the switch
    or arming in OFFBOARD (PX4 user guide, Offboard mode).
    Modes: takeoff_speed_m_s [MPC_TKO_SPEED 1.5 m/s]; land_speed_m_s [MPC_LAND_SPEED
    0.7 m/s]; disarm_land_s [COM_DISARM_LAND 2 s]; rtl_return_alt_m [RTL_RETURN_ALT 60 m]
    beyond rtl_min_dist_m [RTL_MIN_DIST 10 m] from home, else the current altitude;
    hover_thrust [MPC_THR_HOVER 0.5; SIH 0.49].
    """

    att_p: Triple = (6.5, 6.5, 2.8)
    yaw_weight: float = 0.4
    rate_max_rad_s: Triple = (math.radians(220.0), math.radians(220.0), math.radians(200.0))
    rate_k: Triple = (1.0, 1.0, 1.0)
    rate_p: Triple = (0.15, 0.15, 0.2)
    rate_i: Triple = (0.2, 0.2, 0.1)
    rate_d: Triple = (0.003, 0.003, 0.0)
    rate_int_lim: Triple = (0.3, 0.3, 0.3)
    d_filter_hz: float = 30.0
    torque_per_output_nm: Triple = (6.0, 6.0, 3.0)
    of_loss_t_s: float = 1.0
    obl_rc_act: int = 0
    stream_min_hz: float = 2.0
    stream_before_s: float = 1.0
    takeoff_speed_m_s: float = 1.5
    land_speed_m_s: float = 0.7
    disarm_land_s: float = 2.0
    rtl_return_alt_m: float = 60.0
    rtl_min_dist_m: float = 10.0
    hover_thrust: float = 0.5


class AttitudeLoop:
    """An autopilot's attitude + rate loop: ``torque`` once per physics step."""

    def reset(self, attitude_rad: Vec) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def torque(self, dt: float, attitude_sp_rad: Vec, attitude_rad: Vec,
               body_rate_rad_s: Vec) -> Triple:  # pragma: no cover - interface
        raise NotImplementedError


class _RatePid:
    """One axis of a rate PID (normalised output): target/error filters, D filter, I clamp."""

    def __init__(self, p: float, i: float, d: float, imax: float, target_hz: float, error_hz: float,
                 d_hz: float, d_on_measurement: bool, k: float = 1.0) -> None:
        self.p, self.i, self.d, self.imax, self.k = p, i, d, imax, k
        self.target_hz, self.error_hz, self.d_hz = target_hz, error_hz, d_hz
        self.d_on_measurement = d_on_measurement
        self.reset()

    def reset(self) -> None:
        self._target: float | None = None
        self._err: float | None = None
        self._prev: float | None = None
        self._deriv = 0.0
        self.integrator = 0.0

    def step(self, dt: float, target: float, measured: float) -> float:
        t = target if self._target is None else self._target + _lowpass_alpha(self.target_hz, dt) * (
            target - self._target)
        self._target = t
        raw = t - measured
        e = raw if self._err is None else self._err + _lowpass_alpha(self.error_hz, dt) * (raw - self._err)
        self._err = e
        signal = -measured if self.d_on_measurement else e
        if self._prev is not None and dt > 0.0:
            self._deriv += _lowpass_alpha(self.d_hz, dt) * ((signal - self._prev) / dt - self._deriv)
        self._prev = signal
        self.integrator = max(-self.imax, min(self.imax, self.integrator + self.i * e * dt))
        return self.k * (self.p * e + self.integrator + self.d * self._deriv)


class ArduCopterAttitude(AttitudeLoop):
    """ArduCopter input shaping + square-root angle controller + rate PIDs (module docstring)."""

    def __init__(self, params: ArduCopterParams, max_torque_nm: Sequence[float]) -> None:
        self.params = params
        self._lim = tuple(float(v) for v in max_torque_nm)
        p = params
        self._pids = [
            _RatePid(p.rate_p[i], p.rate_i[i], p.rate_d[i], p.rate_imax[i], p.rate_target_filter_hz[i],
                     p.rate_error_filter_hz[i], p.rate_d_filter_hz[i], d_on_measurement=False)
            for i in range(3)
        ]
        self._target: list[float] | None = None
        self._target_rate = [0.0, 0.0, 0.0]

    def reset(self, attitude_rad: Vec) -> None:
        self._target = [float(attitude_rad[0]), float(attitude_rad[1]), float(attitude_rad[2])]
        self._target_rate = [0.0, 0.0, 0.0]
        for pid in self._pids:
            pid.reset()

    def limit_lean(self, roll: float, pitch: float) -> tuple[float, float]:
        """GUIDED attitude targets: the lean scaled down to ANGLE_MAX [rad]."""
        total = math.hypot(roll, pitch)
        lim = self.params.angle_max_rad
        if total > lim > 0.0:
            return roll * lim / total, pitch * lim / total
        return roll, pitch

    def torque(self, dt: float, attitude_sp_rad: Vec, attitude_rad: Vec, body_rate_rad_s: Vec) -> Triple:
        p = self.params
        if self._target is None:
            self.reset(attitude_rad)
        target = self._target
        assert target is not None
        out = [0.0, 0.0, 0.0]
        for i in range(3):
            acc = p.accel_max_rad_s2[i]
            err_sp = float(attitude_sp_rad[i]) - target[i]
            if i == 2:
                err_sp = _wrap(err_sp)
            # (A1) input shaping: first order with time constant ATC_INPUT_TC, rate slewed at accel_max
            desired = sqrt_controller(err_sp, 1.0 / max(p.input_tc_s, 0.01), acc, dt)
            w = self._target_rate[i]
            w = max(w - acc * dt, min(w + acc * dt, desired))
            self._target_rate[i] = w
            target[i] += w * dt
            if i == 2:
                target[i] = _wrap(target[i])
            # (A2) angle P through the square-root controller + target-rate feed-forward
            err = float(target[i]) - float(attitude_rad[i])
            if i == 2:
                err = _wrap(err)
            acc_ctrl = min(max(0.5 * acc, math.radians(40.0)), math.radians(720.0))
            rate_sp = sqrt_controller(err, p.angle_p[i], acc_ctrl, dt) + w
            # (A3) rate PID, normalised, times the frame's authority
            u = self._pids[i].step(dt, rate_sp, float(body_rate_rad_s[i]))
            u = max(-1.0, min(1.0, u))
            tau = u * p.torque_per_output_nm[i]
            out[i] = max(-self._lim[i], min(self._lim[i], tau))
        return out[0], out[1], out[2]


def _quat_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (cy * cp * cr + sy * sp * sr, cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr, sy * cp * cr - cy * sp * sr)


def _qmul(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def _qconj(q: Sequence[float]) -> tuple[float, float, float, float]:
    return (q[0], -q[1], -q[2], -q[3])


class Px4Attitude(AttitudeLoop):
    """PX4 quaternion attitude P with yaw de-weighting + rate PIDs (module docstring)."""

    def __init__(self, params: Px4Params, max_torque_nm: Sequence[float]) -> None:
        self.params = params
        self._lim = tuple(float(v) for v in max_torque_nm)
        p = params
        self._pids = [
            _RatePid(p.rate_p[i], p.rate_i[i], p.rate_d[i], p.rate_int_lim[i], 0.0, 0.0, p.d_filter_hz,
                     d_on_measurement=True, k=p.rate_k[i])
            for i in range(3)
        ]

    def reset(self, attitude_rad: Vec) -> None:
        for pid in self._pids:
            pid.reset()

    def _rate_setpoint(self, attitude_sp_rad: Sequence[float], attitude_rad: Sequence[float]) -> list[float]:
        p = self.params
        q = _quat_from_euler(*(float(a) for a in attitude_rad))
        qd = _quat_from_euler(*(float(a) for a in attitude_sp_rad))
        # reduced attitude: the shortest rotation that aligns the thrust axes first
        ez = _rotate(q, (0.0, 0.0, 1.0))
        ezd = _rotate(qd, (0.0, 0.0, 1.0))
        dot = max(-1.0, min(1.0, ez[0] * ezd[0] + ez[1] * ezd[1] + ez[2] * ezd[2]))
        cx = (ez[1] * ezd[2] - ez[2] * ezd[1], ez[2] * ezd[0] - ez[0] * ezd[2],
              ez[0] * ezd[1] - ez[1] * ezd[0])
        s = math.sqrt(max(0.0, 2.0 * (1.0 + dot)))
        qd_red = (0.5 * s, cx[0] / s, cx[1] / s, cx[2] / s) if s > 1e-6 else (1.0, 0.0, 0.0, 0.0)
        qd_red = _qmul(qd_red, q)
        # mix in yaw with MC_YAW_WEIGHT
        qmix = _qmul(_qconj(qd_red), qd)
        w = max(-1.0, min(1.0, qmix[0]))
        z = max(-1.0, min(1.0, qmix[3]))
        half = p.yaw_weight
        ang_w = math.acos(w) * half
        ang_z = math.asin(z) * half
        qd_full = _qmul(qd_red, (math.cos(ang_w), 0.0, 0.0, math.sin(ang_z)))
        qe = _qmul(_qconj(q), qd_full)
        sign = 1.0 if qe[0] >= 0.0 else -1.0
        rate = [2.0 * sign * qe[1 + i] * p.att_p[i] for i in range(3)]
        return [max(-p.rate_max_rad_s[i], min(p.rate_max_rad_s[i], rate[i])) for i in range(3)]

    def torque(self, dt: float, attitude_sp_rad: Vec, attitude_rad: Vec, body_rate_rad_s: Vec) -> Triple:
        p = self.params
        rate_sp = self._rate_setpoint(attitude_sp_rad, attitude_rad)
        out = [0.0, 0.0, 0.0]
        for i in range(3):
            u = self._pids[i].step(dt, rate_sp[i], float(body_rate_rad_s[i]))
            u = max(-1.0, min(1.0, u))
            out[i] = max(-self._lim[i], min(self._lim[i], u * p.torque_per_output_nm[i]))
        return out[0], out[1], out[2]


def _rotate(q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    r = _qmul(_qmul(q, (0.0, v[0], v[1], v[2])), _qconj(q))
    return r[1], r[2], r[3]


def build_attitude_loop(model: str, ardupilot: ArduCopterParams, px4: Px4Params,
                        max_torque_nm: Sequence[float]) -> AttitudeLoop | None:
    """The attitude loop of ``model`` ('ideal' -> None: the flight controller's own PD)."""
    if model == "ideal":
        return None
    if model == "ardupilot":
        return ArduCopterAttitude(ardupilot, max_torque_nm)
    if model == "px4":
        return Px4Attitude(px4, max_torque_nm)
    raise ValueError(f"autopilot model must be 'ideal', 'ardupilot' or 'px4', got {model!r}")


# real parameter name -> (field, axis or None, scale to SI, allowed range in the parameter's own unit)
_ARDU_PARAMS: dict[str, tuple[str, int | None, float, tuple[float, float]]] = {
    "ATC_INPUT_TC": ("input_tc_s", None, 1.0, (0.0, 1.0)),
    "ATC_ANG_RLL_P": ("angle_p", 0, 1.0, (0.0, 30.0)),
    "ATC_ANG_PIT_P": ("angle_p", 1, 1.0, (0.0, 30.0)),
    "ATC_ANG_YAW_P": ("angle_p", 2, 1.0, (0.0, 30.0)),
    "ATC_ACCEL_R_MAX": ("accel_max_rad_s2", 0, math.radians(0.01), (0.0, 500000.0)),
    "ATC_ACCEL_P_MAX": ("accel_max_rad_s2", 1, math.radians(0.01), (0.0, 500000.0)),
    "ATC_ACCEL_Y_MAX": ("accel_max_rad_s2", 2, math.radians(0.01), (0.0, 200000.0)),
    "ATC_RAT_RLL_P": ("rate_p", 0, 1.0, (0.0, 2.0)),
    "ATC_RAT_RLL_I": ("rate_i", 0, 1.0, (0.0, 2.0)),
    "ATC_RAT_RLL_D": ("rate_d", 0, 1.0, (0.0, 0.1)),
    "ATC_RAT_PIT_P": ("rate_p", 1, 1.0, (0.0, 2.0)),
    "ATC_RAT_PIT_I": ("rate_i", 1, 1.0, (0.0, 2.0)),
    "ATC_RAT_PIT_D": ("rate_d", 1, 1.0, (0.0, 0.1)),
    "ATC_RAT_YAW_P": ("rate_p", 2, 1.0, (0.0, 2.5)),
    "ATC_RAT_YAW_I": ("rate_i", 2, 1.0, (0.0, 1.0)),
    "ANGLE_MAX": ("angle_max_rad", None, math.radians(0.01), (1000.0, 8000.0)),
    "ANGLE_BOOST": ("angle_boost", None, 1.0, (0.0, 1.0)),
    "GUID_TIMEOUT": ("guid_timeout_s", None, 1.0, (0.1, 5.0)),
    "LAND_SPEED": ("land_speed_m_s", None, 0.01, (30.0, 200.0)),
    "PILOT_SPEED_DN": ("pilot_speed_dn_m_s", None, 0.01, (0.0, 500.0)),
    "RTL_ALT": ("rtl_alt_m", None, 0.01, (30.0, 300000.0)),
}
_PX4_PARAMS: dict[str, tuple[str, int | None, float, tuple[float, float]]] = {
    "MC_ROLL_P": ("att_p", 0, 1.0, (0.0, 12.0)),
    "MC_PITCH_P": ("att_p", 1, 1.0, (0.0, 12.0)),
    "MC_YAW_P": ("att_p", 2, 1.0, (0.0, 5.0)),
    "MC_ROLLRATE_P": ("rate_p", 0, 1.0, (0.01, 0.5)),
    "MC_ROLLRATE_I": ("rate_i", 0, 1.0, (0.0, 1.0)),
    "MC_ROLLRATE_D": ("rate_d", 0, 1.0, (0.0, 0.01)),
    "MC_PITCHRATE_P": ("rate_p", 1, 1.0, (0.01, 0.6)),
    "MC_PITCHRATE_I": ("rate_i", 1, 1.0, (0.0, 1.0)),
    "MC_PITCHRATE_D": ("rate_d", 1, 1.0, (0.0, 0.01)),
    "COM_OF_LOSS_T": ("of_loss_t_s", None, 1.0, (0.0, 60.0)),
    "COM_OBL_RC_ACT": ("obl_rc_act", None, 1.0, (0.0, 5.0)),
    "MPC_THR_HOVER": ("hover_thrust", None, 1.0, (0.1, 0.8)),
    "MPC_TKO_SPEED": ("takeoff_speed_m_s", None, 1.0, (1.0, 5.0)),
    "MPC_LAND_SPEED": ("land_speed_m_s", None, 1.0, (0.6, 3.0)),
}


def parameter_names(model: str) -> dict[str, tuple[float, float]]:
    """Parameter names the model takes, with their allowed ranges (in the autopilot's units)."""
    table = _ARDU_PARAMS if model == "ardupilot" else _PX4_PARAMS if model == "px4" else {}
    return {name: entry[3] for name, entry in table.items()}


def apply_parameters(model: str, values: dict[str, float]) -> ArduCopterParams | Px4Params | None:
    """Stock parameters of ``model`` with ``values`` (real names, the autopilot's units:
    cdeg, cm/s, ...) applied; None for 'ideal'. Unknown names raise ValueError."""
    if model == "ideal":
        if values:
            raise ValueError(f"the ideal model takes no autopilot parameters, got {sorted(values)}")
        return None
    table = _ARDU_PARAMS if model == "ardupilot" else _PX4_PARAMS
    base: ArduCopterParams | Px4Params = ArduCopterParams() if model == "ardupilot" else Px4Params()
    changes: dict[str, object] = {}
    for name, value in values.items():
        if name not in table:
            raise ValueError(f"{name}: not a parameter of the {model} model")
        fname, axis, scale, _ = table[name]
        current = changes.get(fname, getattr(base, fname))
        if axis is None:
            if isinstance(current, bool):
                changes[fname] = bool(value)
            elif isinstance(current, int):
                changes[fname] = int(value)
            else:
                changes[fname] = float(value) * scale
        else:
            seq = list(current)  # type: ignore[call-overload]
            seq[axis] = float(value) * scale
            changes[fname] = tuple(seq)
    return dataclasses.replace(base, **changes)  # type: ignore[arg-type]
