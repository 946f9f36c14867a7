"""Latency-compensating state predictor for the platform pose (pure: stdlib math only).

The companion receives two pose channels with different latencies (``sim/sensors.py``,
``config/plant.yaml``): attitude and Euler rates from the autopilot's IMU/EKF about
``attitude_delay_s`` old, position and velocity from motion capture through the EKF about
``position_delay_s`` old. A controller that closes its loops on them directly pays the
latency as phase: on the coupled vehicle a 2 ms old pitch rate in the arm's level-frame
joint rate and in the attitude loop makes the arm, the body and the stiff wall oscillate
(~40 Hz) and the contact force runs away.

What the predictor does (the idea of PX4 EKF2's output predictor and of a Smith predictor,
using the commands the companion itself sent):

* it keeps the last samples of the modelled accelerations the commands cause: angular
  ``alpha = tau / I`` per axis [rad/s^2] (``tau`` the platform law's torques [N m], the
  arm's reaction being cancelled in the rotors, ``I`` the model inertia [kg m^2]; Euler
  rates are taken as body rates, small-angle) and linear
  ``a = (u1 / m) R(att) e_z - g e_z - (F_contact / m) e_x`` [m/s^2];
* attitude: the delayed (attitude, rate) is integrated forward through the samples of
  the last ``attitude_delay_s``, exactly for piecewise-constant acceleration;
* position: a second-order complementary filter runs at the delayed horizon, driven by
  the stored accelerations and corrected by the delayed measurement (position gain with
  natural frequency ``position_bandwidth_hz`` [Hz], damping 0.7; velocity measurement
  blended with gain ``velocity_bandwidth_hz`` [Hz]); its state is then integrated forward
  through the last ``position_delay_s``. Bandwidth 0 = no filtering, prediction only.

Vehicle centre of mass: the thrust accelerates the whole vehicle, but motion capture sees
the body, which jiggles against the arm whenever the arm accelerates (0.7 kg of arm on a
1.6 kg body). Given ``body_to_com`` (world vector from the body's centre to the vehicle's
centre of mass [m], from the encoders and the attitude, see :func:`arm_com_offset`) and its
rate [m/s], the filter and the forward integration run on the vehicle CoM (for which the
thrust model is right), and the estimate returns the body position and velocity now. The
platform's translation loops, whose model is the whole vehicle, should damp the CoM
velocity, not the body's jiggle (with a 5 ms old body velocity they otherwise chase it and
the contact force runs away): the estimate's ``translation_velocity_m_s`` is for them, the body velocity below
``translation_offset_bandwidth_hz``, the CoM velocity above. Above it the body swings about
the CoM whenever its pitch rate changes, and a torque step changes the predicted pitch rate
by ``alpha * latency`` at once; fed back through the x loop, that closes a loop at the
platform rate's Nyquist frequency (pitch setpoint and torque alternating every step).

Time steps: call :meth:`PosePredictor.predict_attitude` and then
:meth:`PosePredictor.update_position` once per control tick with the tick length
``dt`` [s] and the commands that were applied during it; the delays are rounded to whole
ticks.

Held samples: an autopilot streams attitude and position at its own rates (MAVLink
ATTITUDE / LOCAL_POSITION_NED at 250 Hz against a 1 kHz arm loop), so a sample is reused
for several ticks. Each call takes the sample's age since it arrived [s] (0 on the tick
it arrived): the attitude is integrated forward through ``latency + age``, and the
position filter is corrected only on the tick a sample arrives (with the gains of the
ticks since the last correction) and otherwise predicts. Forward-integrating a held
sample as if it were fresh is an error of ``rate * age``: at 250 Hz up to 3 ms of pitch
rate, a few tenths of a milliradian, several newtons at a stiff wall.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

Triple = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class PredictorConfig:
    """Model mass [kg], inertia [kg m^2], gravity [m/s^2]; latencies [s]; filter bandwidths [Hz]."""

    mass_kg: float
    inertia_kg_m2: Triple
    gravity_m_s2: float
    attitude_delay_s: float = 0.0
    position_delay_s: float = 0.0
    position_bandwidth_hz: float = 0.0
    velocity_bandwidth_hz: float = 0.0
    damping: float = 0.7
    translation_offset_bandwidth_hz: float = 0.0
    max_sample_age_s: float = 0.02  # a held sample is integrated forward at most this much longer


@dataclass(frozen=True, slots=True)
class PoseEstimate:
    """Predicted current position [m], velocity [m/s], Euler angles [rad], Euler rates [rad/s];
    ``translation_velocity_m_s`` [m/s] for the translation loops (module docstring)."""

    position_m: Triple
    velocity_m_s: Triple
    attitude_rad: Triple
    euler_rate_rad_s: Triple
    translation_velocity_m_s: Triple = (0.0, 0.0, 0.0)


def _thrust_direction(att: Triple) -> Triple:
    """World components of the body z axis, ``R_WB e_z`` for Z-Y-X Euler angles."""
    phi, theta, psi = att
    cf, sf, ct, st, cp, sp = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi), \
        math.sin(psi)
    return cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf


class PosePredictor:
    """See module docstring. ``update`` returns the current :class:`PoseEstimate`."""

    def __init__(self, config: PredictorConfig) -> None:
        self.config = config
        self._samples: deque[tuple[float, Triple, Triple]] = deque()  # (dt, alpha, a_lin), oldest first
        self._offsets: deque[tuple[Triple, Triple]] = deque()  # body -> CoM offset and rate, oldest first
        self._p: list[float] | None = None  # complementary filter state at the delayed horizon
        self._v: list[float] = [0.0, 0.0, 0.0]
        self._dt = 0.0
        self._offset_rate_lp: list[float] | None = None
        self._attitude: Triple = (0.0, 0.0, 0.0)
        self._rate: Triple = (0.0, 0.0, 0.0)
        self._ticks_since_correction = 0
        self.last: PoseEstimate | None = None

    def reset(self) -> None:
        self._samples.clear()
        self._offsets.clear()
        self._p = None
        self.last = None

    @staticmethod
    def _ticks(delay_s: float, dt: float) -> int:
        return max(0, round(delay_s / dt)) if dt > 0.0 else 0

    def _age(self, age_s: float) -> float:
        return min(max(age_s, 0.0), self.config.max_sample_age_s)

    def predict_attitude(
        self, dt: float, attitude_rad: Triple, euler_rate_rad_s: Triple, thrust_n: float | None,
        torque_nm: Triple | None, contact_force_n: float = 0.0, attitude_age_s: float = 0.0,
    ) -> tuple[Triple, Triple]:
        """First half of a tick: store the modelled accelerations of the tick that just ended
        (thrust [N], body torques [N m] without the arm's cancelled reaction, contact force
        on the vehicle along -x [N]) and return the current attitude [rad] and Euler rates
        [rad/s], the delayed measurement (``attitude_age_s`` [s] since it arrived) integrated
        forward. Then call :meth:`update_position` with the CoM offset computed from this
        attitude (a tick-old pitch rate in the offset rate feeds the arm's jiggle back into
        the x loop: a 2 Hz body-arm oscillation).

        ``thrust_n`` / ``torque_nm`` None: the autopilot flies on its own (takeoff, landing,
        its hold) and its command is unknown; the tick is modelled as unaccelerated (thrust
        balancing gravity, no angular acceleration) rather than with a stale command."""
        c = self.config
        self._dt = dt
        n_att = self._ticks(c.attitude_delay_s + self._age(attitude_age_s), dt)
        n_keep = self._ticks(max(c.attitude_delay_s, c.position_delay_s + dt) + c.max_sample_age_s, dt)
        # the attitude used for the thrust direction is the last estimate (the best guess
        # of the attitude during the tick that just ended)
        att_then = self.last.attitude_rad if self.last is not None else attitude_rad
        if torque_nm is None:
            alpha = (0.0, 0.0, 0.0)
        else:
            alpha = (torque_nm[0] / c.inertia_kg_m2[0], torque_nm[1] / c.inertia_kg_m2[1],
                     torque_nm[2] / c.inertia_kg_m2[2])
        ez = _thrust_direction(att_then)
        k = thrust_n / c.mass_kg if thrust_n is not None else c.gravity_m_s2 / max(ez[2], 0.5)
        a_lin = (k * ez[0] - contact_force_n / c.mass_kg, k * ez[1], k * ez[2] - c.gravity_m_s2)
        samples = self._samples
        samples.append((dt, alpha, a_lin))
        while len(samples) > n_keep:
            samples.popleft()
        a0, a1, a2 = attitude_rad
        r0, r1, r2 = euler_rate_rad_s
        if n_att:
            # the ticks of samples[len - n_att:] (a slice's rules: a negative start counts from
            # the end), oldest first; deque indexing near its end is O(1)
            n = len(samples)
            start = n - n_att
            if start < 0:
                start = max(0, start + n)
            for j in range(start, n):
                h, (al0, al1, al2), _ = samples[j]
                a0 += r0 * h + 0.5 * al0 * h * h
                a1 += r1 * h + 0.5 * al1 * h * h
                a2 += r2 * h + 0.5 * al2 * h * h
                r0 += al0 * h
                r1 += al1 * h
                r2 += al2 * h
        self._attitude = (a0, a1, a2)
        self._rate = (r0, r1, r2)
        return self._attitude, self._rate

    def update_position(
        self, position_m: Triple, velocity_m_s: Triple,
        body_to_com_m: Triple = (0.0, 0.0, 0.0), body_to_com_rate_m_s: Triple = (0.0, 0.0, 0.0),
        position_age_s: float = 0.0,
    ) -> PoseEstimate:
        """Second half of a tick: the current estimate from the latest (delayed) position
        [m] and velocity [m/s], ``position_age_s`` [s] since that sample arrived, and the
        body-to-CoM offset [m] and rate [m/s] now."""
        c = self.config
        dt = self._dt
        n_pos = self._ticks(c.position_delay_s, dt)
        fresh = self._ticks(self._age(position_age_s), dt) == 0
        self._ticks_since_correction += 1
        recent = list(self._samples)
        # position: on the vehicle CoM (measurement + the offset as it was then)
        offsets = self._offsets
        offsets.append((body_to_com_m, body_to_com_rate_m_s))
        while len(offsets) > n_pos + 1:
            offsets.popleft()
        off_then, offd_then = offsets[0] if len(offsets) == n_pos + 1 else offsets[-1]
        com_m = [position_m[i] + off_then[i] for i in range(3)]
        comd_m = [velocity_m_s[i] + offd_then[i] for i in range(3)]
        # complementary filter at the delayed horizon, then forward
        if self._p is None or c.position_bandwidth_hz <= 0.0:
            if fresh or self._p is None:
                self._p = com_m
                self._v = comd_m
                self._ticks_since_correction = 0
            else:  # a held sample without the filter: predict from the last one
                h, _, a_del = recent[len(recent) - n_pos - 1] if len(recent) > n_pos else recent[0]
                for i in range(3):
                    self._p[i] += self._v[i] * h + 0.5 * a_del[i] * h * h
                    self._v[i] += a_del[i] * h
        else:
            # acceleration of the tick that ended at the delayed horizon
            older = recent[len(recent) - n_pos - 1] if len(recent) > n_pos else recent[0]
            h, _, a_del = older
            for i in range(3):
                self._p[i] += self._v[i] * h + 0.5 * a_del[i] * h * h
                self._v[i] += a_del[i] * h
            if fresh:  # corrected once per sample, with the gains of the ticks it covers
                span = dt * self._ticks_since_correction
                self._ticks_since_correction = 0
                w = 2.0 * math.pi * c.position_bandwidth_hz
                wv = 2.0 * math.pi * c.velocity_bandwidth_hz
                l1 = min(1.0, 2.0 * c.damping * w * span)
                l2 = w * w * span
                lv = min(1.0, wv * span)
                for i in range(3):
                    err = com_m[i] - self._p[i]
                    self._p[i] += l1 * err
                    self._v[i] += l2 * err + lv * (comd_m[i] - self._v[i])
        p0, p1, p2 = self._p
        v0, v1, v2 = self._v
        for h, _, (al0, al1, al2) in recent[len(recent) - n_pos:] if n_pos else ():
            p0 += v0 * h + 0.5 * al0 * h * h
            p1 += v1 * h + 0.5 * al1 * h * h
            p2 += v2 * h + 0.5 * al2 * h * h
            v0 += al0 * h
            v1 += al1 * h
            v2 += al2 * h
        pos = (p0, p1, p2)
        vel = (v0, v1, v2)
        off, offd = body_to_com_m, body_to_com_rate_m_s
        # velocity for the translation loops: the body's below the bandwidth, the CoM's above
        lp = self._offset_rate_lp
        if lp is None or c.translation_offset_bandwidth_hz <= 0.0:
            lp = self._offset_rate_lp = list(offd)
        else:
            a = 1.0 - math.exp(-2.0 * math.pi * c.translation_offset_bandwidth_hz * dt)
            for i in range(3):
                lp[i] += a * (offd[i] - lp[i])
        self.last = PoseEstimate(
            (pos[0] - off[0], pos[1] - off[1], pos[2] - off[2]),
            (vel[0] - offd[0], vel[1] - offd[1], vel[2] - offd[2]),
            self._attitude, self._rate,
            (vel[0] - lp[0], vel[1] - lp[1], vel[2] - lp[2]),
        )
        return self.last


class SampleAge:
    """How long ago a stream's newest sample arrived [s], from its sample counter: 0 on the
    tick the counter changes, one tick length more on every tick it does not."""

    def __init__(self) -> None:
        self._seq: int | None = None
        self.age_s = 0.0

    def update(self, seq: int, dt: float) -> float:
        """The age after this tick of length ``dt`` [s] that saw counter value ``seq``."""
        if seq != self._seq:
            self._seq = seq
            self.age_s = 0.0
        else:
            self.age_s += dt
        return self.age_s


def arm_com_offset(
    q_level: Triple, qd_level: Triple, pitch_rad: float, pitch_rate_rad_s: float,
    mount_offset_m: Triple, link_masses_kg: Triple, link_lengths_m: Triple, total_mass_kg: float,
) -> tuple[Triple, Triple]:
    """World vector [m] from the body's centre to the vehicle's centre of mass, and its rate
    [m/s], for a planar arm (uniform rods, docs/conventions.md) under a body pitched by
    ``pitch_rad``: ``(m_arm / m_total) (R_y(pitch) mount + c_arm(q_level))``. Yaw and roll
    are taken as zero (the arm's plane is the world x-z plane)."""
    c, s = math.cos(pitch_rad), math.sin(pitch_rad)
    xm, _, zm = mount_offset_m
    bx, bz = c * xm + s * zm, -s * xm + c * zm
    bvx, bvz = (-s * xm + c * zm) * pitch_rate_rad_s, (-c * xm - s * zm) * pitch_rate_rad_s
    th = th_d = 0.0
    jx = jz = jvx = jvz = 0.0  # joint position along the chain, and its velocity
    sx = sz = svx = svz = 0.0
    m_arm = 0.0
    for i in range(3):
        th += q_level[i]
        th_d += qd_level[i]
        li, mi = link_lengths_m[i], link_masses_kg[i]
        ux, uz = math.sin(th), -math.cos(th)
        sx += mi * (jx + 0.5 * li * ux)
        sz += mi * (jz + 0.5 * li * uz)
        svx += mi * (jvx + 0.5 * li * (-uz) * th_d)
        svz += mi * (jvz + 0.5 * li * ux * th_d)
        jx, jz = jx + li * ux, jz + li * uz
        jvx, jvz = jvx - li * uz * th_d, jvz + li * ux * th_d
        m_arm += mi
    k = 1.0 / total_mass_kg
    offset = (k * (m_arm * bx + sx), 0.0, k * (m_arm * bz + sz))
    rate = (k * (m_arm * bvx + svx), 0.0, k * (m_arm * bvz + svz))
    return offset, rate
