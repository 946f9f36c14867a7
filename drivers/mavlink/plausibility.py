"""Plausibility of the autopilot's telemetry before the driver believes it (pure).

A frame with a valid CRC (and signature) from the autopilot's ids may still carry a state
the vehicle cannot have reached since the last sample: a forged ATTITUDE with roll 3 rad,
a LOCAL_POSITION_NED 0.5 m off, a corrupted field. Each new sample is compared with the
last *accepted* one of its kind, ``dt`` [s] after it on the driver's clock:

* attitude (roll, pitch, yaw, each wrapped): ``|d angle| <= max_rate * dt + attitude_margin``;
* body rates: ``|w| <= max_rate + rate_margin`` and
  ``|d w| <= max_angular_accel * dt + rate_margin``;
* position: ``|p - (p_last + v_last dt)| <= max_accel dt^2 / 2 + position_margin`` per axis
  (constant-acceleration bound of the motion since the last sample);
* velocity: ``|v| <= max_speed + velocity_margin`` and
  ``|d v| <= max_accel * dt + velocity_margin`` per axis.

``dt`` is the time between the two samples on the driver's clock, or on the autopilot's
own sample stamps (``time_boot_ms``) when those are smaller: a stall of the companion
(a loaded machine, a late event loop) must not widen the bounds, or a forged sample
arriving after it would pass. A sample stamped before the reference counts as ``dt`` 0.
The margins absorb the estimator's noise and a burst of samples delivered together
(``dt`` ~ 0). An implausible sample is refused whole (the state keeps the last accepted
values) and counted; ``run`` is the number of implausible samples since the last
plausible one (of either kind), what the safety supervisor's ``telemetry_implausible``
rule looks at, with the total ``rejected``. As ``dt`` grows the bounds widen, so after a
real outage the first sample of the resumed stream is accepted again.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["PlausibilityGate", "PlausibilityLimits"]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class PlausibilityLimits:
    """What the vehicle can physically do (SI units; defaults for the 2.3 kg vehicle).

    max_rate_rad_s: body rate [rad/s] (PX4 MC_ROLLRATE_MAX default 220 deg/s = 3.8 rad/s).
    max_angular_accel_rad_s2: [rad/s^2] ((max rotor torque 6 N m + the arm's reaction on the
        body, up to joint 1's 18 N m) / pitch inertia 0.032 kg m^2 = 750: a quick retract
        from the wall pitches the body at ~480 rad/s^2, measured in a --wire flight).
    max_speed_m_s: [m/s] (PX4 MPC_XY_VEL_MAX default 12 m/s).
    max_accel_m_s2: [m/s^2] (max thrust / mass + g: 60 N / 2.32 kg + 9.81 = 36).
    *_margin: noise and delivery-jitter allowance [rad, rad/s, m, m/s].
    enabled: False switches the gate off (every finite sample is accepted).
    """

    max_rate_rad_s: float = 6.0
    max_angular_accel_rad_s2: float = 800.0
    max_speed_m_s: float = 15.0
    max_accel_m_s2: float = 40.0
    attitude_margin_rad: float = 0.05
    rate_margin_rad_s: float = 0.5
    position_margin_m: float = 0.05
    velocity_margin_m_s: float = 0.3
    enabled: bool = True

    def problems(self) -> list[tuple[str, str]]:
        """(field, problem) for every limit that is not a positive finite number."""
        out = []
        for name in ("max_rate_rad_s", "max_angular_accel_rad_s2", "max_speed_m_s", "max_accel_m_s2",
                     "attitude_margin_rad", "rate_margin_rad_s", "position_margin_m",
                     "velocity_margin_m_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                out.append((name, f"must be > 0, got {v!r}"))
        return out


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class PlausibilityGate:
    """Checks attitude/rate and position/velocity samples (see module docstring)."""

    def __init__(self, limits: PlausibilityLimits) -> None:
        self.limits = limits
        self._att: tuple[float, Vec3, Vec3] | None = None  # t, attitude, rate
        self._pos: tuple[float, Vec3, Vec3] | None = None  # t, position, velocity
        self._att_stamp: float | None = None  # the autopilot's stamp of the reference [s]
        self._pos_stamp: float | None = None
        self.rejected = 0
        self.rejected_attitude = 0
        self.rejected_position = 0
        self.run = 0
        self.last_reason = ""

    def reset(self) -> None:
        """Forget the reference samples (the link was re-established)."""
        self._att = None
        self._pos = None
        self._att_stamp = self._pos_stamp = None
        self.run = 0

    @staticmethod
    def _dt(t_s: float, t0: float, stamp: float | None, stamp0: float | None) -> float:
        dt = max(0.0, t_s - t0)
        if stamp is not None and stamp0 is not None:
            dt = min(dt, max(0.0, stamp - stamp0))
        return dt

    def _verdict(self, reason: str) -> str:
        if reason:
            self.rejected += 1
            self.run += 1
            self.last_reason = reason
        else:
            self.run = 0
        return reason

    def check_attitude(self, t_s: float, attitude_rad: Sequence[float], rate_rad_s: Sequence[float],
                       *, has_rate: bool = True, stamp_s: float | None = None) -> str:
        """'' if plausible (and it becomes the reference), else why not (counted)."""
        lim = self.limits
        if not lim.enabled:
            return ""
        att = (float(attitude_rad[0]), float(attitude_rad[1]), float(attitude_rad[2]))
        rate = (float(rate_rad_s[0]), float(rate_rad_s[1]), float(rate_rad_s[2]))
        reason = ""
        if has_rate:
            for i, w in enumerate(rate):
                if abs(w) > lim.max_rate_rad_s + lim.rate_margin_rad_s:
                    reason = f"body rate {i} = {w:.2f} rad/s above {lim.max_rate_rad_s:g} rad/s"
                    break
        ref = self._att
        if not reason and ref is not None:
            t0, a0, w0 = ref
            dt = self._dt(t_s, t0, stamp_s, self._att_stamp)
            bound = lim.max_rate_rad_s * dt + lim.attitude_margin_rad
            for i in range(3):
                d = abs(_wrap(att[i] - a0[i]))
                if d > bound:
                    reason = (f"attitude {('roll', 'pitch', 'yaw')[i]} jumped {d:.3f} rad in "
                              f"{dt * 1e3:.1f} ms (bound {bound:.3f} rad)")
                    break
            if not reason and has_rate:
                wbound = lim.max_angular_accel_rad_s2 * dt + lim.rate_margin_rad_s
                for i in range(3):
                    d = abs(rate[i] - w0[i])
                    if d > wbound:
                        reason = (f"body rate {i} jumped {d:.2f} rad/s in {dt * 1e3:.1f} ms "
                                  f"(bound {wbound:.2f} rad/s)")
                        break
        if reason:
            self.rejected_attitude += 1
        else:
            self._att = (t_s, att, rate if has_rate else (ref[2] if ref is not None else rate))
            self._att_stamp = stamp_s
        return self._verdict(reason)

    def check_position(self, t_s: float, position_m: Sequence[float] | None,
                       velocity_m_s: Sequence[float] | None, *, stamp_s: float | None = None) -> str:
        """'' if plausible (and it becomes the reference), else why not (counted).

        ``position_m`` / ``velocity_m_s`` None: that part is not in the sample."""
        lim = self.limits
        if not lim.enabled:
            return ""
        pos = None if position_m is None else (float(position_m[0]), float(position_m[1]),
                                                float(position_m[2]))
        vel = None if velocity_m_s is None else (float(velocity_m_s[0]), float(velocity_m_s[1]),
                                                  float(velocity_m_s[2]))
        reason = ""
        if vel is not None:
            for i, v in enumerate(vel):
                if abs(v) > lim.max_speed_m_s + lim.velocity_margin_m_s:
                    reason = f"velocity {'xyz'[i]} = {v:.2f} m/s above {lim.max_speed_m_s:g} m/s"
                    break
        ref = self._pos
        if not reason and ref is not None:
            t0, p0, v0 = ref
            dt = self._dt(t_s, t0, stamp_s, self._pos_stamp)
            if pos is not None:
                bound = 0.5 * lim.max_accel_m_s2 * dt * dt + lim.position_margin_m
                for i in range(3):
                    d = abs(pos[i] - (p0[i] + v0[i] * dt))
                    if d > bound:
                        reason = (f"position {'xyz'[i]} {d:.3f} m off the motion since the last "
                                  f"sample {dt * 1e3:.1f} ms ago (bound {bound:.3f} m)")
                        break
            if not reason and vel is not None:
                vbound = lim.max_accel_m_s2 * dt + lim.velocity_margin_m_s
                for i in range(3):
                    d = abs(vel[i] - v0[i])
                    if d > vbound:
                        reason = (f"velocity {'xyz'[i]} jumped {d:.2f} m/s in {dt * 1e3:.1f} ms "
                                  f"(bound {vbound:.2f} m/s)")
                        break
        if reason:
            self.rejected_position += 1
        else:
            if ref is None:
                if pos is None:  # a velocity alone cannot seed the position reference
                    return self._verdict(reason)
                p_new = pos
                v_new = vel if vel is not None else (0.0, 0.0, 0.0)
            else:
                dt = self._dt(t_s, ref[0], stamp_s, self._pos_stamp)
                p_new = pos if pos is not None else tuple(  # type: ignore[assignment]
                    ref[1][i] + ref[2][i] * dt for i in range(3))
                v_new = vel if vel is not None else ref[2]
            self._pos = (t_s, p_new, v_new)
            self._pos_stamp = stamp_s
        return self._verdict(reason)
