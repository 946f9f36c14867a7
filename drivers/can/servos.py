"""``JointActuators`` over CAN: N CubeMars AK-series servos in MIT mode (pure torque).

Per cycle the app calls :meth:`CanJointActuators.send_torques` (one MIT command per joint
with ``kp = kd = 0``, sent with ``bus.send(timeout=0)``: never blocks) and
:meth:`CanJointActuators.latest` (newest reply of every joint). Replies arrive through the
shared :class:`~companion.drivers.can.bus.CanLink` Notifier on the loop thread.

Receive path rules: nothing raises out of it. Counted ``ErrorCounter`` kinds:

* ``decode``: a reply frame with a DLC other than 6, 7 or 8 (``mit_codec.REPLY_LENGTHS``);
* ``unknown_id``: a reply whose motor ID (byte 0) is no configured joint;
* ``bus_error``: a CAN error frame;
* ``out_of_range``: a reply position at the end of the 16-bit range (saturated encoder);
* ``device_error``: a joint starts reporting a non-zero error code (counted on change);
* ``over_temperature``: a joint crosses its ``max_temperature_c`` (counted on crossing);
* ``timeout``: a command stayed unanswered for longer than ``reply_timeout_s`` when the
  next command went out;
* ``send``: ``bus.send`` failed (full queue, bus off); ``clamped``: a torque outside the
  servo's range (or NaN) was clamped; ``not_enabled``: ``send_torques`` before ``enable``;
* ``implausible``: a well-formed reply the joint cannot have sent (below); not used;
* ``exit_failed``: at ``close()`` a joint's EXIT (motor mode off) frame could not be sent
  or was not confirmed: that servo may still be in torque mode (also logged as an error
  and kept in :attr:`CanJointActuators.shutdown_problems`).

Plausibility before belief (CAN frames carry no sender authentication: any participant
can answer on the reply ID with a servo's motor ID). A reply is compared with the joint's
last believed reply, ``dt`` seconds older, and with the last commands; it is
implausible, counted and dropped (the sample keeps the last believed values, the reply
age keeps growing) when

* the position moved further than the joint can turn: ``|q - q_last| > max_speed * (dt +
  timing_allowance_s) + 2 position steps`` (``MitJointConfig.speed_limit_rad_s``);
* the velocity is beyond ``max_speed`` (plus two velocity steps);
* (temperature only: the rest of the reply is used) the temperature changed faster than a
  winding can, ``|T - T_last| > 1 °C (one step) + max_temperature_rate_c_s * (dt +
  timing_allowance_s)``: one reading of 120 °C after 40 °C is not believed, and counted
  once a reply at the believed level contradicts it; a step every reply confirms for
  ``temperature_confirm_s`` is believed;
* in torque mode, the torque lies outside ``[min(0, c), max(0, c)]`` widened by
  ``torque_tolerance`` (a fraction of the model's torque range), ``c`` the last two torque
  commands: a servo reports the torque it was asked for, or less (voltage limit at speed,
  firmware timeout), never much more or the opposite sign.

The rules are :class:`~companion.drivers.can.plausibility.JointReplyGate`'s (shared with the
in-process simulated joints). A real reply arriving after forged ones is still compared
with the last believed reply, and the bounds grow with ``dt``, so a joint that really
moved is believed again.

Two senders in one joint's name: a servo in MIT mode answers every frame sent to it once,
never on its own. A reply beyond the frames sent to the joint (``excess_reply``; what it
owes is capped at eight, each owed until ``4 * reply_timeout_s`` after its command, or
``enable_timeout_s`` after a mode frame, so that replies late behind a stalled loop are no
excess) proves a second sender, and nothing tells which of the two replies is the servo's. One excess
reply is refused alone (a single forged 120 °C switches nothing off). A second one
within ``contest_window_s`` makes the joint *contested*: no reply of it is believed until
``contest_hold_s`` after the last excess one, so its reply age grows and the supervisor's
``servo`` fault (silent joint: torque off on it) follows ``joint_implausible``. Without
this, a forged constant position became believed as soon as the real joint, retracting,
passed near it (then the real replies were the "jumps"): the arm was driven on the
forger's reading and the vehicle flipped (a --wire flight, joint 1 forged at 0 rad).

Every reply in a joint's name not believed counts in ``implausible_counts``; those with
the ``excess_reply``, ``decode`` and ``unknown_id`` frames (strangers on the reply ID) are
``health().implausible``, which the safety supervisor watches.

Multi-turn position: the 16-bit position field covers ±12.5 rad (AK80-9 etc.) and wraps
on firmware that keeps counting; each joint's readings go through a
:class:`~companion.drivers.can.mit_codec.MitPositionUnwrapper` (motor frame) before the
joint conversion, so the joint angle stays continuous across the wrap.

Joint/motor conversion (per :class:`MitJointConfig`): ``q = direction * p_motor +
zero_offset_rad``, ``qd = direction * v_motor``, ``tau_joint = direction * tau_motor``.

Reply arbitration ID: CubeMars servos in MIT mode answer with the host ("master") ID,
0x000 by default, and the motor ID in byte 0; some firmware answers on the motor's own ID.
Both are accepted (``reply_id`` configures the first).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable, Sequence

import can

from companion.drivers.base import (
    AsyncDevice,
    CommandTimeoutError,
    DeviceHealth,
    DriverConfigError,
    ErrorCounter,
    JointSample,
    JointTorqueCommand,
)
from companion.drivers.can.bus import CanBusConfig, CanLink
from companion.drivers.can.mit_codec import (
    ENTER_MOTOR_MODE,
    ERROR_CODE_NAMES,
    EXIT_MOTOR_MODE,
    REPLY_LENGTHS,
    ZERO_POSITION,
    MitJointConfig,
    MitLimits,
    MitPositionUnwrapper,
    encode_command_clamped,
    uint_to_float,
)
from companion.drivers.can.plausibility import TEMPERATURE_CONFIRM_S, JointGateLimits, JointReplyGate

__all__ = ["CanJointActuators", "MitJointConfig", "MitLimits"]

log = logging.getLogger(__name__)


def _bin_middle(u: int, limit: float, bits: int) -> float:
    """The value of MIT reply field ``u`` in [-limit, limit]. The firmware truncates when it
    encodes (mit_codec), so a reading lies anywhere in [u, u + 1) steps and its expected
    value is the middle of that bin: the bin start is half a step low on average (12 mrad/s
    of velocity, 4 mN m of torque on an AK80-9). The top code is the clamped maximum itself."""
    top = (1 << bits) - 1
    return uint_to_float(u + 0.5 if u < top else u, -limit, limit, bits)


class CanJointActuators(AsyncDevice):
    """The arm's MIT-protocol servos on one CAN bus, implementing ``JointActuators``.

    Parameters (units in brackets):

    * ``bus``: a :class:`CanBusConfig` (the driver opens its own link) or a shared
      :class:`CanLink` (e.g. servos and force sensor on one ``can0``).
    * ``joints``: one :class:`MitJointConfig` per joint, base joint first.
    * ``field_prefix``: profile path of this device (e.g. ``"arm.can"``); config errors
      name ``<field_prefix>.joints[i].<field>``.
    * ``reply_id``: arbitration ID of the servos' replies (CubeMars master ID, default 0).
    * ``reply_timeout_s`` [s]: a command unanswered for longer counts as a ``timeout``.
    * ``enable_timeout_s`` [s]: how long ``enable``/``disable`` wait for each joint's reply.
    * ``link_timeout_s`` [s]: ``health().connected`` is False once the oldest joint's
      newest reply is older than this.
    * ``timing_allowance_s`` [s]: receive-time jitter allowed in the plausibility bounds
      (replies handed over together by one poll, bus queueing).
    * ``temperature_confirm_s`` [s]: a temperature step is believed once every reply
      confirmed it for this long (see :meth:`_believed_temperature`).
    * ``torque_tolerance``: fraction of the model's torque range a reply may exceed the
      commanded torque by (current-loop ripple and lag, the firmware's torque estimate).
    * ``contest_window_s`` [s], ``contest_hold_s`` [s]: a second reply beyond the frames
      sent to a joint within ``contest_window_s`` of the first makes it contested; no reply
      of it is believed until ``contest_hold_s`` after the last (module doc).
    * ``clock``: monotonic clock [s] for stamps and ages.
    """

    def __init__(
        self,
        bus: CanBusConfig | CanLink,
        joints: Sequence[MitJointConfig],
        field_prefix: str,
        *,
        reply_id: int = 0x000,
        reply_timeout_s: float = 0.005,
        enable_timeout_s: float = 0.2,
        link_timeout_s: float = 0.1,
        timing_allowance_s: float = 0.002,
        torque_tolerance: float = 0.15,
        temperature_confirm_s: float = TEMPERATURE_CONFIRM_S,
        contest_window_s: float = 0.1,
        contest_hold_s: float = 0.05,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.field_prefix = field_prefix
        if isinstance(bus, CanLink):
            self._link = bus
        elif isinstance(bus, CanBusConfig):
            self._link = CanLink(bus, field_prefix)
        else:
            raise DriverConfigError(f"{field_prefix}.bus", "must be a CanBusConfig or CanLink")
        if not joints:
            raise DriverConfigError(f"{field_prefix}.joints", "at least one joint is needed")
        ids: dict[int, int] = {}
        for i, joint in enumerate(joints):
            if not isinstance(joint, MitJointConfig):
                raise DriverConfigError(f"{field_prefix}.joints[{i}]", "must be a MitJointConfig")
            joint.validate(f"{field_prefix}.joints[{i}]")
            if joint.can_id in ids:
                raise DriverConfigError(
                    f"{field_prefix}.joints[{i}].can_id",
                    f"CAN ID 0x{joint.can_id:02X} already used by joints[{ids[joint.can_id]}]",
                )
            if joint.can_id == reply_id:
                raise DriverConfigError(
                    f"{field_prefix}.joints[{i}].can_id", "must differ from reply_id"
                )
            ids[joint.can_id] = i
        if not 0 <= reply_id <= 0x7FF:
            raise DriverConfigError(f"{field_prefix}.reply_id", "must be 0..0x7FF")
        for name, value in (
            ("reply_timeout_s", reply_timeout_s),
            ("enable_timeout_s", enable_timeout_s),
            ("link_timeout_s", link_timeout_s),
            ("timing_allowance_s", timing_allowance_s),
            ("torque_tolerance", torque_tolerance),
            ("temperature_confirm_s", temperature_confirm_s),
            ("contest_window_s", contest_window_s),
            ("contest_hold_s", contest_hold_s),
        ):
            if not (math.isfinite(value) and value > 0):
                raise DriverConfigError(f"{field_prefix}.{name}", f"must be > 0, got {value!r}")
        for i, joint in enumerate(joints):
            self._link.claim((joint.can_id,), field_prefix, f"{field_prefix}.joints[{i}].can_id")
        self._link.claim((reply_id,), field_prefix, f"{field_prefix}.reply_id")
        self.joints = tuple(joints)
        self.joint_count = len(self.joints)
        self._index_of = ids
        self._reply_id = reply_id
        self._reply_timeout_s = reply_timeout_s
        self._enable_timeout_s = enable_timeout_s
        self._link_timeout_s = link_timeout_s
        self._clock = clock
        self._errors = ErrorCounter()
        n = self.joint_count
        # per-joint state, joint frame
        self._pos = [math.nan] * n
        self._vel = [math.nan] * n
        self._tau = [math.nan] * n
        self._temp = [math.nan] * n
        self._err = [0] * n
        self._stamp = [-math.inf] * n
        self._pending_since: list[float | None] = [None] * n
        self._over_temp = [False] * n
        self._answered = 0  # number of joints that replied at least once
        self._replies = 0
        # plausibility: per joint, motor-frame unwrapping, and the gate (plausibility.py:
        # the last believed reply, the last two torque commands, the replies owed)
        self._unwrap = [MitPositionUnwrapper(j.limits.p_max_rad) for j in joints]
        self._gate = JointReplyGate(
            [JointGateLimits.from_mit(j) for j in joints], timing_allowance_s=timing_allowance_s,
            torque_tolerance=torque_tolerance, temperature_confirm_s=temperature_confirm_s,
            contest_window_s=contest_window_s, contest_hold_s=contest_hold_s)
        self.shutdown_problems: tuple[str, ...] = ()
        self._seq = 0
        self._dirty = False
        self._sample: JointSample | None = None
        self._enabled = False
        # precomputed per joint
        self._dir = [j.direction for j in self.joints]
        self._off = [j.zero_offset_rad for j in self.joints]
        self._lim = [j.limits for j in self.joints]
        self._toff = [j.temperature_offset_c for j in self.joints]

    # -- lifecycle -------------------------------------------------------------------

    async def _open(self) -> None:
        await self._link.open()
        self._link.subscribe(self._on_frame)

    async def _close(self) -> None:
        if self._enabled:
            await self._exit_at_close()
        self._link.unsubscribe(self._on_frame)
        await self._link.close()

    async def _exit_at_close(self) -> None:
        """EXIT (motor mode off) to every joint at shutdown, and wait up to
        ``enable_timeout_s`` for each joint's confirmation. A frame that could not be sent or
        a joint that did not confirm is counted (``exit_failed``), logged as an error and kept
        in :attr:`shutdown_problems`: that servo may still be in torque mode (it applies its
        last command until its own CAN timeout)."""
        self._enabled = self._gate.enabled = False
        problems: list[str] = []
        t0 = self._clock()
        waiting: list[int] = []
        for i, joint in enumerate(self.joints):
            if self._link.send_nowait(joint.can_id, EXIT_MOTOR_MODE):
                self._gate.owe(i, t0 + self._enable_timeout_s)
                waiting.append(i)
            else:
                problems.append(
                    f"{self.field_prefix}.joints[{i}] (CAN ID 0x{joint.can_id:02X}): "
                    "EXIT frame not sent"
                )
        deadline = t0 + self._enable_timeout_s
        # and on the wall clock too: the driver's clock may be a simulated world's that no
        # longer moves at shutdown (--wire), which must not hang the stop
        wall_deadline = time.monotonic() + self._enable_timeout_s
        while waiting:
            self._link.poll()
            waiting = [i for i in waiting if self._stamp[i] < t0]
            if not waiting or self._clock() >= deadline or time.monotonic() >= wall_deadline:
                break
            await asyncio.sleep(0.0005)
        for i in waiting:
            problems.append(
                f"{self.field_prefix}.joints[{i}] (CAN ID 0x{self.joints[i].can_id:02X}): "
                f"EXIT not confirmed within {self._enable_timeout_s:g} s"
            )
        for problem in problems:
            self._errors.count("exit_failed", problem)
            log.error("%s: the servo may still be in motor mode", problem)
        self.shutdown_problems = tuple(problems)

    @property
    def enabled(self) -> bool:
        return self._enabled

    async def _special_to_all(self, data: bytes, what: str) -> None:
        """Send ``data`` to every joint, wait for one reply from each (one retry)."""
        missing = list(range(self.joint_count))
        for _attempt in range(2):
            t0 = self._clock()
            for i in missing:
                if not self._link.send_nowait(self.joints[i].can_id, data):
                    self._errors.count("send", f"{what} to joint {i}")
                else:
                    self._gate.owe(i, t0 + self._enable_timeout_s)
            deadline = t0 + self._enable_timeout_s
            while True:
                self._link.poll()  # a polled link delivers the replies here
                missing = [i for i in missing if self._stamp[i] < t0]
                if not missing or self._clock() >= deadline:
                    break
                await asyncio.sleep(0.0005)
            if not missing:
                return
        names = ", ".join(
            f"{self.field_prefix}.joints[{i}] (CAN ID 0x{self.joints[i].can_id:02X})"
            for i in missing
        )
        for _ in missing:
            self._errors.count("timeout", f"no reply to {what}")
        raise CommandTimeoutError(f"no reply to {what} within {self._enable_timeout_s} s: {names}")

    async def enable(self) -> None:
        """Enter motor mode on every joint; raises CommandTimeoutError naming silent joints."""
        self._require_open()
        await self._special_to_all(ENTER_MOTOR_MODE, "enter motor mode")
        self._pending_since = [None] * self.joint_count
        self._gate.start_commands()
        self._enabled = True

    async def disable(self) -> None:
        """Exit motor mode (torque off) on every joint; raises CommandTimeoutError naming
        the joints that did not confirm (the frames went out to all of them anyway)."""
        self._require_open()
        self._enabled = self._gate.enabled = False
        await self._special_to_all(EXIT_MOTOR_MODE, "exit motor mode")

    async def zero_position(self, joint_index: int) -> None:
        """Set the servo's current position as its encoder zero (setup step, not per cycle)."""
        self._require_open()
        joint = self.joints[joint_index]
        # the encoder steps to 0: the next reply is no jump, and starts a new unwrapping
        self._unwrap[joint_index].reset()
        self._gate.forget(joint_index)
        if self._link.send_nowait(joint.can_id, ZERO_POSITION):
            self._gate.owe(joint_index, self._clock() + self._enable_timeout_s)
        await asyncio.sleep(0.01)

    # -- per cycle -------------------------------------------------------------------

    def send_torques(self, command: JointTorqueCommand) -> None:
        """Send one pure-torque MIT command (N·m, joint frame) to every joint; never blocks.

        Raises DeviceNotOpenError if not open and ValueError for a wrong joint count
        (programming errors); everything else is counted in ``health()``.
        """
        self._require_open()
        torques = command.torque_nm
        if len(torques) != self.joint_count:
            raise ValueError(f"expected {self.joint_count} torques, got {len(torques)}")
        if not self._enabled:
            self._errors.count("not_enabled", "send_torques before enable()")
            return
        now = self._clock()
        due = now + 4.0 * self._reply_timeout_s
        link = self._link
        pending = self._pending_since
        for i, joint in enumerate(self.joints):
            since = pending[i]
            if since is not None and now - since > self._reply_timeout_s:
                self._errors.count("timeout", f"joint {i}: no reply")
                pending[i] = None
            data, clamped = encode_command_clamped(
                0.0, 0.0, 0.0, 0.0, self._dir[i] * torques[i], self._lim[i]
            )
            if clamped:
                self._errors.count("clamped", f"joint {i}: torque {torques[i]!r} clamped")
            self._gate.commanded(i, torques[i])
            if not link.send_nowait(joint.can_id, data):
                self._errors.count("send", f"joint {i}: send failed")
                continue
            self._gate.owe(i, due)
            if pending[i] is None:
                pending[i] = now

    def _on_frame(self, msg: can.Message) -> None:
        """Receive path (loop thread): decode a reply, count anything wrong, never raise."""
        aid = msg.arbitration_id
        if msg.is_error_frame:
            self._errors.count("bus_error", "CAN error frame")
            return
        if msg.is_extended_id or msg.is_remote_frame:
            return
        if aid != self._reply_id and aid not in self._index_of:
            return  # another device's frame
        data = msg.data
        if len(data) not in REPLY_LENGTHS:
            self._errors.count("decode", f"reply 0x{aid:03X} with DLC {len(data)}")
            log.debug("%s: reply 0x%03X with DLC %d", self.field_prefix, aid, len(data))
            return
        i = self._index_of.get(data[0])
        if i is None or (aid != self._reply_id and data[0] != aid):
            self._errors.count("unknown_id", f"reply from motor ID 0x{data[0]:02X}")
            log.debug("%s: reply from unknown motor ID 0x%02X", self.field_prefix, data[0])
            return
        lim = self._lim[i]
        p_i = (data[1] << 8) | data[2]
        v_i = (data[3] << 4) | (data[4] >> 4)
        t_i = ((data[4] & 0xF) << 8) | data[5]
        d = self._dir[i]
        p_motor = self._unwrap[i].unwrap(_bin_middle(p_i, lim.p_max_rad, 16))
        pos = d * p_motor + self._off[i]
        vel = d * _bin_middle(v_i, lim.v_max_rad_s, 12)
        tau = d * _bin_middle(t_i, lim.t_max_nm, 12)
        temp = float(data[6] - self._toff[i]) if len(data) > 6 else math.nan
        now = self._clock()
        gate = self._gate
        if gate.excess(i, now):  # a reply nobody asked for: a second sender in this joint's name
            self._errors.count("excess_reply", f"joint {i}: a reply beyond the frames sent to it")
            log.debug("%s: joint %d: a reply beyond the frames sent to it", self.field_prefix, i)
            return
        why = gate.reason(i, now, pos, vel, tau)
        if why:
            self._errors.count("implausible", f"joint {i}: {why}")
            log.debug("%s: joint %d reply not believed: %s", self.field_prefix, i, why)
            return
        temp, unconfirmed = gate.believe(i, now, pos, temp)
        if unconfirmed:
            self._errors.count("implausible", f"joint {i}: {unconfirmed}")
        self._unwrap[i].accept(p_motor)
        self._pos[i] = pos
        self._vel[i] = vel
        self._tau[i] = tau
        self._temp[i] = temp
        code = data[7] if len(data) > 7 else 0
        if p_i in (0, 0xFFFF):
            self._errors.count("out_of_range", f"joint {i}: position at range end")
        if code != self._err[i]:
            if code:
                name = ERROR_CODE_NAMES.get(code, "unknown")
                self._errors.count("device_error", f"joint {i}: error {code} ({name})")
                log.warning("%s: joint %d reports error %d (%s)", self.field_prefix, i, code, name)
            self._err[i] = code
        hot = temp > self.joints[i].max_temperature_c
        if hot and not self._over_temp[i]:
            self._errors.count("over_temperature", f"joint {i}: {temp:.0f} °C")
            log.warning("%s: joint %d at %.0f °C", self.field_prefix, i, temp)
        self._over_temp[i] = hot
        if self._stamp[i] == -math.inf:
            self._answered += 1
        self._stamp[i] = now
        self._pending_since[i] = None
        self._replies += 1
        self._dirty = True

    def latest(self) -> JointSample | None:
        """Newest reply of every joint as one JointSample (None until all answered once).

        ``stamp_s`` is the time of the newest reply in the set; ``seq`` counts the distinct
        samples handed out (it grows only when a new reply arrived). Never blocks.
        """
        self._link.poll()  # polled links deliver the replies now
        if self._answered < self.joint_count:
            return None
        if self._dirty or self._sample is None:
            self._dirty = False
            self._sample = JointSample(
                stamp_s=max(self._stamp),
                seq=self._seq,
                position_rad=tuple(self._pos),
                velocity_rad_s=tuple(self._vel),
                torque_nm=tuple(self._tau),
                temperature_c=tuple(self._temp),
                error_code=tuple(self._err),
            )
            self._seq += 1
        return self._sample

    def reply_age_s(self, joint_index: int) -> float:
        """Age [s] of the newest reply of one joint (inf before its first reply)."""
        return self._clock() - self._stamp[joint_index]

    def health(self) -> DeviceHealth:
        """Connected = open and every joint answered within ``link_timeout_s``;
        ``last_sample_age_s`` = age of the oldest joint's newest reply."""
        age = self._clock() - min(self._stamp)
        problems = [
            f"joint {i}: error {c} ({ERROR_CODE_NAMES.get(c, 'unknown')})"
            for i, c in enumerate(self._err)
            if c
        ]
        problems += [f"joint {i}: over temperature" for i, h in enumerate(self._over_temp) if h]
        problems += [
            f"joint {i}: {k} replies not believed in a row"
            for i, k in enumerate(self._gate.streak)
            if k
        ]
        problems += list(self.shutdown_problems)
        if self._errors.last_error:
            problems.append(f"last: {self._errors.last_error}")
        errors = self._errors
        return DeviceHealth(
            connected=self._is_open and self._link.is_open and age <= self._link_timeout_s,
            last_sample_age_s=age,
            samples=self._replies,
            error_counts=errors.snapshot(),
            detail="; ".join(problems),
            implausible=self.implausible_total(),
        )

    def implausible_total(self) -> int:
        """Replies not believed so far: implausible ones, and strangers' frames on the reply ids."""
        errors = self._errors
        return errors["implausible"] + errors["excess_reply"] + errors["unknown_id"] + errors["decode"]

    @property
    def implausible_counts(self) -> tuple[int, ...]:
        """Replies not believed so far, per joint (see the module doc)."""
        return tuple(self._gate.implausible)
