"""The fault matrix: every fault kind injected into one short flight in simulation.

``companion scenario faults [--out DIR]`` flies ``config/missions/fault-matrix.yaml``
in-process, as fast as the machine allows, once per row of :data:`MATRIX`, with the fault
starting 1.5 s into the contact phase (in the hold), and checks each flight. A row is a
fault kind, or a fault of the supervisor's named with the kind that provokes it
(``telemetry_implausible``: ``telemetry_forged``; ``joint_implausible``: ``servo_forged``;
``force_implausible``: ``force_forged``; the in-process devices pass every sample through
the drivers' plausibility gates, so the forgeries are refused and counted as on the wire):

* the supervisor reported the fault the kind should provoke (``telemetry_loss``:
  ``pose_stale`` while pressing, then ``link_loss``), the app raised nothing;
* the safe state was reached within the deadline, and held to the end of the flight;
  the vehicle stayed below ``MAX_TILT_RAD`` of roll and pitch.
  Safe: no force commanded, the true contact force below ``SAFE_FORCE_N``, the tool
  leaving the wall (backing off or retracting), a failed joint at zero torque, and after
  a link loss or a pilot takeover no platform setpoints. The clock starts at the fault's
  onset: the injection, or for the physical faults the moment the true contact force,
  the true penetration or the true position crosses its limit. The deadline is the
  detection bound of the rule (its threshold plus one arm period, plus the force
  sensor's delay for the contact limits) plus ``safety.force_to_zero_s``, or where the
  platform is no longer the companion's (link loss, pilot takeover) plus
  ``safety.quick_retract_s``: the arm folded, because nothing keeps the body off the wall;
* the force stays within its bound after the fault: the true contact force, from the
  injection to the end of the flight, never above the contact phase's ``max_force_n``
  of the matrix mission (``config/missions/fault-matrix.yaml``: 5 N). For
  ``contact_force`` the force above that limit is the injected fault itself (the wall
  surges into the tool): there the bound holds from the row's deadline on, so the force
  may not come back once the reaction has taken it off. The bound and where it starts
  are in each row (``force_bound_n``, ``force_bound_from``);
* the flight log is intact: complete, no write errors or dropped records, the fault and
  the reaction among its events and arm records after the fault.

(If the supervisor sees a physical limit crossed before the simulated truth does, as the
penetration estimate may, the clock starts at the detection.)

The table goes to stdout, one row per fault to ``DIR/faults.json`` (each flight's log and
summary under ``DIR/KIND/``). The flights use the default sim profile with
``app.on_stop: hold`` (each ends once the arm is stowed; the faults whose reaction is to
land still land), plus any ``--set``.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from companion.drivers.can.plausibility import TEMPERATURE_CONFIRM_S
from companion.flightlog.recorder import read_log
from companion.mission.phases import ContactPhase, Mission, load_mission
from companion.mission.runner import ArmMode
from companion.profiles.app_profile import AppProfile, load_app_profile
from companion.profiles.profile import ProfileError
from companion.runtime.app import App, AppOptions
from companion.runtime.scheduler import new_event_loop
from companion.safety.supervisor import HANDED_OVER, Fault

MATRIX_MISSION = "fault-matrix"
FAULT_AT_S = 1.5  # into the contact phase [s]
SAFE_FORCE_N = 0.5  # true contact force of the safe state [N]
MAX_TILT_RAD = 0.6  # the vehicle must stay below this roll and pitch after the fault [rad]

# the fault entry of each row (beyond kind and start) and the fault it must provoke
MATRIX: dict[str, tuple[dict[str, Any], Fault]] = {
    "link_loss": ({"duration_s": 2.5}, Fault.LINK_LOSS),
    # pressing on a stale pose first (the force off, the arm folding), then the link loss
    "telemetry_loss": ({"duration_s": 1.0}, Fault.POSE_STALE),
    "pilot_takeover": ({}, Fault.PILOT_TAKEOVER),
    "contact_force": ({}, Fault.CONTACT_FORCE),
    "penetration": ({}, Fault.PENETRATION),
    "force_stale": ({"duration_s": 0.5}, Fault.FORCE_SENSOR),
    "force_nan": ({"duration_s": 0.5}, Fault.FORCE_SENSOR),
    # a 20 N step is beyond what the sensor's output can do between two readings (the force
    # gate: 6 N in 1 ms), so the readings are refused first; once the bound has grown with
    # the time since the last believed one the step is believed and the jump rule fires
    "force_jump": ({"duration_s": 0.5}, Fault.FORCE_IMPLAUSIBLE),
    "servo_silent": ({"duration_s": 1.0}, Fault.SERVO),
    "servo_error": ({"duration_s": 1.0}, Fault.SERVO),
    "servo_over_temperature": ({"duration_s": 1.0}, Fault.SERVO),
    "controller_nan": ({}, Fault.CONTROLLER),
    "arm_overrun": ({"period_factor": 20, "duration_s": 0.02}, Fault.LOOP_OVERRUN),  # one 20 ms stall
    # the whole companion stopped 3 s: the autopilot's own offboard-loss failsafe has taken
    # the vehicle when it wakes (never countermanded), then the missed periods are seen
    "companion_stall": ({"duration_s": 3.0}, Fault.PILOT_TAKEOVER),
    "battery_low": ({}, Fault.BATTERY_LOW),
    # an updraft out of the fence's top: a sideways gust while pressing (the fault's default
    # 30 N along -y) slides the tool into the wall first, and the penetration limit (a safe
    # reaction too) fires before the fence is crossed
    "geofence": ({"force_n": [0.0, 0.0, 40.0]}, Fault.GEOFENCE),
    # the implausible-sample faults: a row named after the fault, injecting the forgery that
    # provokes it (the in-process devices pass every sample through the drivers' gates)
    "telemetry_implausible": ({"kind": "telemetry_forged", "duration_s": 1.0}, Fault.TELEMETRY_IMPLAUSIBLE),
    # joint 1 "at 0 rad" (issue 13's attack: the real joint is far from it while pressing)
    "joint_implausible": ({"kind": "servo_forged", "joint": 1, "position_rad": 0.0, "duration_s": 1.0},
                          Fault.JOINT_IMPLAUSIBLE),
    # 0 N while pressing: the impedance loop, believing it, would press harder
    "force_implausible": ({"kind": "force_forged", "force_n": [0.0, 0.0, 0.0], "duration_s": 1.0},
                          Fault.FORCE_IMPLAUSIBLE),
}
# a later reaction the row must also show (the full reaction after an early one)
FOLLOW_UP: dict[str, Fault] = {
    "telemetry_loss": Fault.LINK_LOSS,
    # no reply of the contested joint believed: it falls silent, torque off on it, the
    # platform to the autopilot (as in the --wire attack)
    "joint_implausible": Fault.SERVO,
    "force_jump": Fault.FORCE_SENSOR,
    "companion_stall": Fault.LOOP_OVERRUN,
}


def _handed_over(kind: str) -> bool:
    """The row's faults include one after which the platform is no longer the companion's."""
    return any(f.value in HANDED_OVER for f in (MATRIX[kind][1], FOLLOW_UP.get(kind)) if f is not None)


@dataclass
class MatrixRow:
    """One fault's result (times in s, force in N)."""

    fault: str
    reaction: str
    time_to_safe_s: float | None
    deadline_s: float
    force_peak_n: float  # true contact force, peak from the injection on
    log_intact: bool
    ok: bool
    detected: str = ""
    onset_s: float | None = None
    problems: str = ""
    force_bound_n: float = math.inf  # the contact phase's max_force_n
    force_bound_from: str = "injection"  # or "deadline" (contact_force)
    force_checked_peak_n: float = 0.0  # peak over the window the bound applies to
    detected_after_s: float | None = None  # the first reaction after the onset
    tilt_peak_rad: float = 0.0  # true |roll| / |pitch| peak from the injection on


def detection_bound_s(kind: str, profile: AppProfile, spec: Any) -> float:
    """How long after its onset the supervisor's rule must have seen ``kind`` [s]."""
    s = profile.safety
    period = 1.0 / profile.arm.rate_hz
    force_delay = profile.sensors.force_delay_s if profile.sensors.enabled else 0.0
    extra = {
        "telemetry_loss": s.contact_pose_stale_s,
        "contact_force": force_delay,
        "force_stale": s.force_stale_s,
        "servo_silent": s.servo_silent_s,
        # a temperature step is believed once every reply confirmed it this long
        "servo_over_temperature": TEMPERATURE_CONFIRM_S,
        "arm_overrun": _overrun_detection_periods(
            s.overrun_streak, getattr(spec, "period_factor", 2), spec.duration() / period) * period,
        "battery_low": s.battery_low_s,
        "companion_stall": spec.duration(),  # nothing of the companion runs before it ends
        "telemetry_implausible": _telemetry_detection_s(profile, spec),
        "joint_implausible": _leaky_count_readings(s.implausible_count, s.implausible_window_s,
                                                   getattr(spec, "per_tick", 1), _reading_period(profile)),
        "force_implausible": _leaky_count_readings(s.implausible_count, s.implausible_window_s, 1,
                                                   _reading_period(profile)),
        "force_jump": _leaky_count_readings(s.implausible_count, s.implausible_window_s, 1,
                                            _reading_period(profile)),
    }.get(kind, 0.0)
    return extra + period


def _reading_period(profile: AppProfile) -> float:
    """How often the in-process joints and force sensor deliver a new reading [s]: each arm
    tick reads the world's newest, measured every physics step."""
    assert profile.sim is not None
    return max(1.0 / profile.arm.rate_hz, 1.0 / profile.sim.physics_rate_hz)


def _leaky_count_readings(count: int, window_s: float, per_reading: int, period_s: float) -> float:
    """Until the supervisor's leaky count of implausible samples reaches ``count`` [s], with
    at least ``per_reading`` samples refused per reading every ``period_s`` (a forged reply
    refused or a genuine one refused after it), the level draining ``count / window_s`` per
    second between readings: ``n`` readings with ``n k - (n - 1) d >= count``."""
    drain = period_s * count / window_s
    if per_reading <= drain:
        return math.inf
    return math.ceil((count - drain) / (per_reading - drain) - 1e-9) * period_s


def _telemetry_detection_s(profile: AppProfile, spec: Any) -> float:
    """Until ``safety.telemetry.implausible_count`` parts of forged vehicle states are
    refused [s]: one forged state per telemetry sample (the pose stream's period, or every
    physics step), refused in each part it forges (the attitude; the position if offset)."""
    assert profile.sim is not None
    hz = profile.sensors.pose_stream_hz if profile.sensors.enabled else None
    period = 1.0 / (hz or profile.sim.physics_rate_hz)
    parts = 1 + any(getattr(spec, "position_offset_m", (0.0,)))
    return math.ceil(profile.safety.telemetry.implausible_count / parts) * period


def _overrun_detection_periods(streak: int, factor: int, lasting_periods: float) -> int:
    """Arm periods from the start of an injected overrun (each tick taking ``factor``
    periods, for ``lasting_periods``) until the tick that sees ``streak`` missed periods:
    the overrunning ticks needed, then the tick that sees the last of them (``factor``
    periods later while the overrun lasts, else the next period). The detection bound
    already counts the one period of the tick itself."""
    done = math.ceil(streak / (factor - 1)) * factor
    return done + (factor - 1 if done < lasting_periods else 0)


def force_bound(kind: str, mission: Mission) -> tuple[float, str]:
    """The bound [N] of the true contact force after the fault and where it starts to
    apply: the matrix mission's contact limit ``max_force_n``, from the injection; for
    ``contact_force``, whose fault is that force, from the row's deadline."""
    limits = [p.max_force_n for p in mission.phases if isinstance(p, ContactPhase)]
    if not limits:
        raise ValueError(f"mission {mission.name!r} has no contact phase: no force bound")
    return min(limits), "deadline" if kind == "contact_force" else "injection"


def reaction_bound_s(kind: str, profile: AppProfile) -> float:
    """How long after detection the reaction must have reached the safe state [s]: the
    force off within ``safety.force_to_zero_s``; where the platform is handed over
    (``companion.safety.supervisor.HANDED_OVER``) the arm folded within ``safety.quick_retract_s``,
    since the companion no longer keeps the body itself off the wall."""
    if _handed_over(kind):
        return max(profile.safety.force_to_zero_s, profile.safety.quick_retract_s)
    return profile.safety.force_to_zero_s


class _Probe:
    """Watches one flight every physics step: the onset, the safe state, the force peak."""

    def __init__(self, kind: str, spec: Any, deadline_s: float = math.inf,
                 bound_from: str = "injection") -> None:
        self.kind = kind
        self.spec = spec
        self.deadline_s = deadline_s
        self.bound_from = bound_from
        self.checked_peak_n = 0.0  # force peak over the window the force bound applies to
        self.joint: int | None = getattr(spec, "joint", None)
        self.injected_t = math.nan
        self.onset_t = math.nan
        self.safe_since = math.nan
        self.force_peak_n = 0.0
        self.tilt_peak_rad = 0.0
        self.wall_x0 = math.nan

    def sample(self, app: App, t: float) -> None:
        world = app.devices.world
        injector = app.injector
        if world is None or injector is None:
            return
        if math.isnan(self.injected_t):
            if not injector.applied:
                if world.plant.wall is not None:
                    self.wall_x0 = world.plant.wall.x_wall_m
                return
            self.injected_t = t
        plant = world.plant
        self.force_peak_n = max(self.force_peak_n, plant.contact_force_n)
        if self.bound_from == "injection" or (
            not math.isnan(self.onset_t) and t >= self.onset_t + self.deadline_s - 1e-9
        ):
            self.checked_peak_n = max(self.checked_peak_n, plant.contact_force_n)
        att = plant.attitude_rad
        self.tilt_peak_rad = max(self.tilt_peak_rad, abs(float(att[0])), abs(float(att[1])))
        if math.isnan(self.onset_t) and (self._condition(app) or app.runner.reactions):
            self.onset_t = t  # the limit crossed in truth, or seen by the supervisor first
        if math.isnan(self.onset_t):
            return
        if self._safe(app, t):
            if math.isnan(self.safe_since):
                self.safe_since = t
        else:
            self.safe_since = math.nan

    def _condition(self, app: App) -> bool:
        """The fault's onset: the injection, or its physical limit crossed (truth)."""
        world = app.devices.world
        assert world is not None
        plant = world.plant
        if self.kind == "contact_force":
            return plant.contact_force_n > app.runner.contact_limits[0]
        if self.kind == "penetration":
            return float(plant.ee_position_world()[0]) - self.wall_x0 > app.runner.contact_limits[1]
        if self.kind == "geofence":
            fence = app.profile.safety.geofence
            p = plant.position_m
            return any(not fence.min_m[i] <= float(p[i]) <= fence.max_m[i] for i in range(3))
        return True

    def _safe(self, app: App, t: float) -> bool:
        sp = app.runner.setpoints
        world = app.devices.world
        assert world is not None
        contact = sp.arm_mode is ArmMode.CONTACT
        if contact and (sp.desired_force(t)[0] != 0.0 or math.isnan(sp.contact.backoff_t0)):
            return False
        if world.plant.contact_force_n >= SAFE_FORCE_N:
            return False
        if self.joint is not None and world.applied_joint_torque_nm[self.joint] != 0.0:
            return False
        return not (_handed_over(self.kind) and sp.platform_active)


def _log_problems(path: Path, summary: dict[str, Any], reaction_t: float | None, kind: str) -> list[str]:
    """What is wrong with a flight's log (empty: intact). A control-loop failure, logged
    as an event, is reported here too (prefixed ``loop:``)."""
    problems = []
    health = summary.get("log_health", {})
    if health.get("write_errors") or health.get("records_dropped"):
        problems.append(f"log: {health.get('write_errors')} write errors, "
                        f"{health.get('records_dropped')} records dropped")
    try:
        with open(path, "rb") as f:
            complete = make_reader(f).get_summary() is not None
    except Exception:  # a cut file: no footer to read the summary from
        complete = False
    if not complete:
        problems.append("log: no summary section (not closed cleanly)")
    try:
        log = read_log(path)
    except Exception as err:  # any reader error means the log is not intact
        return [*problems, f"log unreadable: {err!r}"]
    events = log.get("/events", {})
    kinds = [str(k) for k in events.get("kind", [])]
    texts = [str(x) for x in events.get("text", [])]
    if not any(k == "fault_injected" and x.startswith(kind) for k, x in zip(kinds, texts, strict=True)):
        problems.append("log: no fault_injected event")
    if "reaction" not in kinds:
        problems.append("log: no reaction event")
    if any("control loop failed" in x for x in texts):
        problems.append("loop: a control loop failed")
    arm_t = log.get("/arm", {}).get("t_s")
    if reaction_t is not None and (arm_t is None or len(arm_t) == 0 or float(arm_t[-1]) <= reaction_t):
        problems.append("log: no arm records after the reaction")
    return problems


def run_row(kind: str, out_dir: Path, overrides: Sequence[str] = ()) -> MatrixRow:
    """Fly the matrix mission once with ``kind`` injected; check it (see module docstring)."""
    params, expected = MATRIX[kind]
    entry = {"kind": kind, "after_phase": "contact", "at_s": FAULT_AT_S, **params}
    injected = str(entry["kind"])  # the fault kind, where the row is named after its fault
    profile = load_app_profile(None, ["app.on_stop=hold", *overrides], [entry])
    mission: Mission = load_mission(MATRIX_MISSION, profile)
    spec = profile.faults[0]
    deadline = detection_bound_s(kind, profile, spec) + reaction_bound_s(kind, profile)
    bound_n, bound_from = force_bound(kind, mission)
    out_dir.mkdir(parents=True, exist_ok=True)
    loop = new_event_loop()
    problems: list[str] = []
    summary: dict[str, Any] = {}
    probe = _Probe(kind, spec, deadline, bound_from)
    try:
        app = App(profile, mission, AppOptions(speed=math.inf, out_dir=out_dir, status=False))
        app.after_physics_tick.append(lambda t: probe.sample(app, t))
        summary = loop.run_until_complete(app.run())
    except Exception as err:  # the row reports it: an unhandled exception fails the row
        problems.append(f"unhandled exception: {err!r}")
    finally:
        loop.close()
    reactions = summary.get("reactions", [])
    first = reactions[0] if reactions else None
    detected = first["fault"] if first else ""
    reaction = f"{first['fault']}: {first['reaction']}" if first else "none"
    if detected != expected.value:
        problems.append(f"expected the supervisor to report {expected.value}, got {detected or 'nothing'}")
    follow_up = FOLLOW_UP.get(kind)
    if follow_up is not None and follow_up.value not in [r["fault"] for r in reactions[1:]]:
        problems.append(f"expected {follow_up.value} after {expected.value}, got "
                        f"{', '.join(r['fault'] for r in reactions[1:]) or 'nothing'}")
    time_to_safe = None
    if math.isnan(probe.onset_t):
        problems.append("the fault never reached its limit")
    elif math.isnan(probe.safe_since):
        problems.append("not in the safe state at the end of the flight")
    else:
        time_to_safe = probe.safe_since - probe.onset_t
        if time_to_safe > deadline + 1e-9:
            problems.append(f"safe after {time_to_safe * 1e3:.1f} ms, deadline {deadline * 1e3:.1f} ms")
    if probe.checked_peak_n > bound_n:
        problems.append(f"force {probe.checked_peak_n:.2f} N after the fault, above {bound_n:g} N "
                        f"(the contact phase's max_force_n, from the {bound_from})")
    if probe.tilt_peak_rad > MAX_TILT_RAD:
        problems.append(f"the vehicle tilted to {probe.tilt_peak_rad:.2f} rad after the fault")
    found = _log_problems(out_dir / "flight.mcap", summary, first["t_s"] if first else None, injected) \
        if summary else ["no summary"]
    log_problems = [p for p in found if not p.startswith("loop:")]
    problems += found
    return MatrixRow(
        fault=kind,
        reaction=reaction,
        time_to_safe_s=time_to_safe,
        deadline_s=deadline,
        force_peak_n=probe.force_peak_n,
        log_intact=not log_problems,
        ok=not problems,
        detected=detected,
        onset_s=None if math.isnan(probe.onset_t) else probe.onset_t,
        problems="; ".join(problems),
        force_bound_n=bound_n,
        force_bound_from=bound_from,
        force_checked_peak_n=probe.checked_peak_n,
        detected_after_s=None if first is None or math.isnan(probe.onset_t) else first["t_s"] - probe.onset_t,
        tilt_peak_rad=probe.tilt_peak_rad,
    )


def format_table(rows: Sequence[MatrixRow]) -> str:
    """The matrix as a fixed-width text table: ``force peak`` is the true contact force's
    peak over the window its bound applies to (``*``: from the deadline), ``bound`` the
    contact phase's ``max_force_n``."""
    width = max(len(r.reaction) for r in rows)
    head = (f"{'fault':24s} {'reaction':{width}s} {'safe after':>10s} {'deadline':>9s} "
            f"{'force peak':>11s} {'bound':>6s} {'log':>6s}  ok")
    lines = [head, "-" * len(head)]
    for r in rows:
        safe = "never" if r.time_to_safe_s is None else f"{r.time_to_safe_s * 1e3:.1f} ms"
        mark = "*" if r.force_bound_from == "deadline" else " "
        lines.append(
            f"{r.fault:24s} {r.reaction:{width}s} {safe:>10s} {r.deadline_s * 1e3:>6.1f} ms "
            f"{r.force_checked_peak_n:>8.2f} N{mark} {r.force_bound_n:>4.1f} N "
            f"{'intact' if r.log_intact else 'BAD':>6s}  {'ok' if r.ok else 'FAIL'}"
        )
        if r.problems:
            lines.append(f"{'':24s} -> {r.problems}")
    bounds = sorted({r.force_bound_n for r in rows})
    lines.append(
        f"force peak: the true contact force after the injection; bound: the contact phase's "
        f"max_force_n of the {MATRIX_MISSION} mission ({', '.join(f'{b:g}' for b in bounds)} N)")
    starred = [r for r in rows if r.force_bound_from == "deadline"]
    if starred:
        lines.append("* from the deadline on (the force above the limit is the fault itself; "
                     + ", ".join(f"{r.fault} peak {r.force_peak_n:.2f} N from the injection" for r in starred)
                     + ")")
    return "\n".join(lines)


def run_matrix(out_dir: Path, overrides: Sequence[str] = (), kinds: Sequence[str] | None = None,
               progress: bool = False, jobs: int = 1) -> list[MatrixRow]:
    """Every row (or ``kinds``), ``jobs`` flights at a time (processes), written to
    ``out_dir/faults.json``."""
    chosen = list(kinds or MATRIX)
    started = time.monotonic()

    def report(row: MatrixRow) -> None:
        if progress:
            print(f"  {row.fault}: {'ok' if row.ok else 'FAIL'} ({time.monotonic() - started:.0f} s)",
                  flush=True)

    by_kind: dict[str, MatrixRow] = {}
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {pool.submit(run_row, k, out_dir / k, tuple(overrides)): k for k in chosen}
            for future in as_completed(futures):
                by_kind[futures[future]] = future.result()
                report(by_kind[futures[future]])
    else:
        for kind in chosen:
            by_kind[kind] = run_row(kind, out_dir / kind, overrides)
            report(by_kind[kind])
    rows = [by_kind[k] for k in chosen]
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "faults.json").write_text(json.dumps([asdict(r) for r in rows], indent=2) + "\n")
    return rows


def matrix_input_problems(overrides: list[str], jobs: int) -> list[str]:
    """What is wrong with ``companion scenario faults``'s options (empty: nothing), checked
    before a run folder is made."""
    try:
        load_app_profile(None, ["app.on_stop=hold", *overrides])
    except ProfileError as err:
        return list(err.problems)
    return [] if jobs >= 1 else [f"--jobs: must be >= 1, got {jobs}"]


def run_matrix_command(out: Path | None, overrides: list[str], quiet: bool = False, jobs: int = 1) -> int:
    """``companion scenario faults``: 0 when every row is ok, 1 if not, 2 for bad input."""
    out_dir = out or Path("runs") / "faults"
    problems = matrix_input_problems(overrides, jobs)
    if problems:
        for line in problems:
            print(f"companion: error: {line}", file=sys.stderr)
        return 2
    started = time.monotonic()
    rows = run_matrix(out_dir, overrides, progress=not quiet, jobs=jobs)
    print(format_table(rows))
    bad = [r.fault for r in rows if not r.ok]
    print(f"{len(rows) - len(bad)} of {len(rows)} faults ok in {time.monotonic() - started:.0f} s; "
          f"wrote {out_dir / 'faults.json'}")
    if bad:
        print(f"failed: {', '.join(bad)}")
    return 1 if bad else 0


__all__ = ["MATRIX", "MatrixRow", "format_table", "run_matrix", "run_matrix_command", "run_row"]
