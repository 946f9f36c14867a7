"""Plausibility of servo replies and force readings before a driver believes them (pure).

The rules are those of :mod:`companion.drivers.can.servos` and
:mod:`companion.drivers.can.force_sensor` (their module docs explain them); they live here,
with no bus, no clock and no codec state, so that the CAN drivers and the in-process
simulated devices (``companion.sim.backends``) refuse the same samples. Times [s] are the
caller's clock; values in the joint frame (rad, rad/s, N m, °C) and the force sensor's
output frame (N, N m).

:class:`JointReplyGate`: per joint, a reply is compared with the joint's last believed one
(the joint's speed limit, the last two torque commands, the rate a winding's temperature
can change) and with the replies the joint owes (one per frame sent to it, until the
frame's reply is due): a reply beyond those is a second sender; two within
``contest_window_s`` make the joint *contested*, nothing of it believed until
``contest_hold_s`` after the last.

:class:`ForceReadingGate`: a reading sooner than half a period after the last believed one
(``rate_hz``), or one whose components changed faster than the sensor's output can, is
not believed.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

from companion.drivers.can.mit_codec import MitJointConfig

__all__ = ["MAX_FORCE_RATE_N_S", "MAX_TORQUE_RATE_NM_S", "TEMPERATURE_CONFIRM_S", "ForceReadingGate",
           "JointGateLimits", "JointReplyGate"]

# replies a joint may owe at most; each is owed only until it is due, so that replies late
# behind a stalled loop are no excess, and a run of lost replies does not let a stranger
# answer unnoticed later
OWED_CAP = 8
TEMPERATURE_CONFIRM_S = 0.02  # a temperature step every reply confirms this long is believed [s]
# the fastest a force sensor's output can change (force_sensor.py: four times a tool meeting
# the paper's wall, Table 1 k_t = 10^4 N/m, at 0.05 m/s) [N/s, N m/s]
MAX_FORCE_RATE_N_S = 2_000.0
MAX_TORQUE_RATE_NM_S = 100.0


@dataclass(frozen=True, slots=True)
class JointGateLimits:
    """What one joint's servo can report (joint frame): ``max_speed_rad_s`` [rad/s],
    ``t_max_nm`` [N m] (the servo's torque range), ``max_temperature_rate_c_s`` [°C/s],
    and two quantisation steps of the reply's position [rad] and velocity [rad/s]."""

    max_speed_rad_s: float
    t_max_nm: float
    max_temperature_rate_c_s: float
    position_step2_rad: float
    velocity_step2_rad_s: float

    @classmethod
    def from_mit(cls, joint: MitJointConfig) -> JointGateLimits:
        """The limits of an MIT-protocol servo (its model's ranges, 16-bit position and
        12-bit velocity fields)."""
        lim = joint.limits
        return cls(joint.speed_limit_rad_s, lim.t_max_nm, joint.max_temperature_rate_c_s,
                   4.0 * lim.p_max_rad / 65535.0, 4.0 * lim.v_max_rad_s / 4095.0)


class JointReplyGate:
    """Believes or refuses each joint's replies (see the module doc and ``servos.py``).

    Per reply: :meth:`excess` (a reply nobody asked for: refused, counted), then
    :meth:`reason` ('' or why not), then, if believed, :meth:`believe`. ``implausible``
    counts the refused replies per joint, ``streak`` those since the last believed one.
    """

    def __init__(self, limits: Sequence[JointGateLimits], *, timing_allowance_s: float = 0.002,
                 torque_tolerance: float = 0.15, temperature_confirm_s: float = TEMPERATURE_CONFIRM_S,
                 contest_window_s: float = 0.1, contest_hold_s: float = 0.05) -> None:
        n = len(limits)
        self.limits = tuple(limits)
        self.timing_allowance_s = timing_allowance_s
        self.torque_tolerance = torque_tolerance
        self.temperature_confirm_s = temperature_confirm_s
        self.contest_window_s = contest_window_s
        self.contest_hold_s = contest_hold_s
        self.enabled = False  # torque mode: a reply's torque is checked against the commands
        self.implausible = [0] * n
        self.streak = [0] * n
        # the last believed reply of each joint: position, temperature, time
        self._pos = [math.nan] * n
        self._temp = [math.nan] * n
        self._stamp = [-math.inf] * n
        self._fresh = [True] * n  # no believed reply to compare the next one with
        self._cmd_tau = [(0.0, 0.0)] * n  # the last two torque commands, clamped to the range
        self._commanded = [False] * n  # a torque command went out since enable
        self._owed: list[deque[float]] = [deque(maxlen=OWED_CAP) for _ in range(n)]  # due at [s]
        self._last_excess = [-math.inf] * n
        self._contested_until = [-math.inf] * n
        # per joint: a temperature not yet believed (value °C, first seen s, last seen s)
        self._temp_candidate: list[tuple[float, float, float] | None] = [None] * n

    # -- what went out -------------------------------------------------------------------

    def owe(self, i: int, due_s: float) -> None:
        """A frame went out to joint ``i``: it owes one reply more until ``due_s`` [s] (at
        most ``OWED_CAP`` replies, the oldest forgotten first)."""
        self._owed[i].append(due_s)

    def commanded(self, i: int, tau_nm: float) -> None:
        """A torque command ``tau_nm`` [N m] went out to joint ``i`` (clamped to its range;
        NaN counts as 0)."""
        t_max = self.limits[i].t_max_nm
        tau = min(max(tau_nm, -t_max), t_max) if tau_nm == tau_nm else 0.0
        self._cmd_tau[i] = (self._cmd_tau[i][1], tau)
        self._commanded[i] = True

    def start_commands(self) -> None:
        """Torque mode entered: no command yet, the torque check on (the servos' enable)."""
        n = len(self.limits)
        self._cmd_tau = [(0.0, 0.0)] * n
        self._commanded = [False] * n
        self.enabled = True

    def forget(self, i: int) -> None:
        """Joint ``i``'s next reply is compared with nothing (its encoder was re-zeroed)."""
        self._fresh[i] = True

    # -- what came in --------------------------------------------------------------------

    def excess(self, i: int, now: float) -> bool:
        """True (counted) if joint ``i`` owes no reply at ``now`` [s]: a second sender in its
        name. A reply past its due time is no longer owed."""
        owed = self._owed[i]
        while owed and owed[0] < now:
            owed.popleft()
        if owed:
            owed.popleft()
            return False
        if now - self._last_excess[i] <= self.contest_window_s:
            self._contested_until[i] = now + self.contest_hold_s
        self._last_excess[i] = now
        self.refused(i)
        return True

    def refused(self, i: int) -> None:
        """Count one reply of joint ``i`` not believed."""
        self.implausible[i] += 1
        self.streak[i] += 1

    def reason(self, i: int, now: float, pos: float, vel: float, tau: float) -> str:
        """Why joint ``i`` cannot have sent this reply ('' = plausible; a non-empty reason is
        counted). Units: s, rad, rad/s, N m (joint frame)."""
        why = self._reason(i, now, pos, vel, tau)
        if not why and now < self._contested_until[i]:
            why = "two senders answer in its name (contested): no reply believed"
        if why:
            self.refused(i)
        return why

    def _reason(self, i: int, now: float, pos: float, vel: float, tau: float) -> str:
        lim = self.limits[i]
        vmax = lim.max_speed_rad_s
        if abs(vel) > vmax + lim.velocity_step2_rad_s:
            return f"velocity {vel:+.2f} rad/s beyond the joint's {vmax:g} rad/s"
        if not self._fresh[i]:
            dt = max(now - self._stamp[i], 0.0) + self.timing_allowance_s
            jump = abs(pos - self._pos[i])
            if jump > vmax * dt + lim.position_step2_rad:
                return (
                    f"position {pos:+.3f} rad is {jump:.3f} rad from the last believed "
                    f"{self._pos[i]:+.3f} rad {dt * 1e3:.1f} ms ago (at most {vmax * dt:.3f} rad)"
                )
        if self.enabled and self._commanded[i]:
            c_prev, c_last = self._cmd_tau[i]
            tol = self.torque_tolerance * lim.t_max_nm
            lo = min(0.0, c_prev, c_last) - tol
            hi = max(0.0, c_prev, c_last) + tol
            if not lo <= tau <= hi:
                return (
                    f"torque {tau:+.2f} N m outside [{lo:+.2f}, {hi:+.2f}] N m "
                    f"(commanded {c_prev:+.2f}, {c_last:+.2f})"
                )
        return ""

    def believe(self, i: int, now: float, pos: float, temp: float) -> tuple[float, str]:
        """Joint ``i``'s plausible reply becomes the reference; returns the temperature [°C]
        to believe (see :meth:`_believed_temperature`) and, when a faster temperature
        change was not confirmed, why (that counts as one reply not believed)."""
        temp, unconfirmed = self._believed_temperature(i, now, temp)
        self.streak[i] = 0
        self._fresh[i] = False
        self._pos[i] = pos
        self._temp[i] = temp
        self._stamp[i] = now
        return temp, unconfirmed

    def _believed_temperature(self, i: int, now: float, temp: float) -> tuple[float, str]:
        """A change faster than ``max_temperature_rate_c_s`` is not believed (the last
        believed temperature is kept) unless every reply confirms the new level for
        ``temperature_confirm_s`` (a real sensor step, e.g. a reconnected thermistor); a
        reply back at the believed level ends that, and the unconfirmed level counts as one
        implausible reply (one forged 120 °C among 40 °C replies: counted, never believed)."""
        last = self._temp[i]
        if temp != temp or last != last:  # no temperature byte, or the first one
            self._temp_candidate[i] = None
            return temp, ""
        dt = max(now - self._stamp[i], 0.0) + self.timing_allowance_s
        rate = self.limits[i].max_temperature_rate_c_s
        if abs(temp - last) <= 1.0 + rate * dt:
            cand = self._temp_candidate[i]
            if cand is not None:
                self._temp_candidate[i] = None
                self.implausible[i] += 1
                return temp, (f"temperature {cand[0]:.0f} °C after {last:.0f} °C not confirmed "
                              f"(at most {rate:g} °C/s)")
            return temp, ""
        cand = self._temp_candidate[i]
        allowance = self.timing_allowance_s
        if cand is not None and abs(temp - cand[0]) <= 1.0 + rate * (now - cand[2] + allowance):
            since = cand[1]
        else:
            since = now
        if now - since >= self.temperature_confirm_s:
            self._temp_candidate[i] = None
            return temp, ""
        self._temp_candidate[i] = (temp, since, now)
        return last, ""


class ForceReadingGate:
    """Believes or refuses force/torque readings (see the module doc and ``force_sensor.py``).

    ``rate_hz`` [Hz]: the sensor's output rate (None: no rate check); ``max_rate``: the
    fastest each of the six components can change [N/s, N m/s]; ``steps2``: two counts of
    each component (quantisation allowance); ``timing_allowance_s`` [s]: receive jitter.
    """

    def __init__(self, rate_hz: float | None, max_rate: Sequence[float], steps2: Sequence[float],
                 timing_allowance_s: float = 0.002) -> None:
        self.min_interval_s = 0.0 if rate_hz is None else 0.5 / rate_hz
        self.max_rate = tuple(max_rate)
        self.steps2 = tuple(steps2)
        self.timing_allowance_s = timing_allowance_s
        self._rx_stamp = -math.inf  # receive time of the last believed reading [s]
        self._last: tuple[float, ...] | None = None  # the last believed reading
        self._stamp = -math.inf  # its time on the caller's clock [s]
        self._rate_ref = False  # the last believed reading bounds the next one's change

    def forget_rate_reference(self) -> None:
        """The output steps (the sensor's own bias): no rate bound across it."""
        self._rate_ref = False

    def reason(self, raw: Sequence[float], now: float, rx_s: float) -> str:
        """Why this reading (six components) cannot be the sensor's ('' = plausible);
        ``now``: the caller's clock, ``rx_s``: the reading's receive time [s]."""
        if self.min_interval_s and rx_s - self._rx_stamp < self.min_interval_s:
            return (
                f"reading {(rx_s - self._rx_stamp) * 1e3:.2f} ms after the last one "
                f"(the sensor sends every {2e3 * self.min_interval_s:.2f} ms)"
            )
        last = self._last
        if last is None or not self._rate_ref:
            return ""
        dt = max(now - self._stamp, 0.0) + self.timing_allowance_s
        for k in range(6):
            change = abs(raw[k] - last[k])
            limit = self.max_rate[k] * dt + self.steps2[k]
            if change > limit:
                name = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")[k]
                return f"{name} changed by {change:.3f} in {dt * 1e3:.1f} ms (at most {limit:.3f})"
        return ""

    def believe(self, raw: Sequence[float], now: float, rx_s: float) -> None:
        """A plausible reading becomes the reference."""
        self._rx_stamp = rx_s
        self._rate_ref = True
        self._last = tuple(raw)
        self._stamp = now
