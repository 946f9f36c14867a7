"""Preflight: every device answering, and the autopilot set up as this profile needs.

One function, :func:`run_preflight`, used by the mission's preflight phase (the app) and by
``companion check`` (one line per check). It first waits -- up to the phase's timeout, not
a fixed time -- for what a real autopilot sends only when it is ready, saying what it waits
for: the heartbeat, attitude, then local position (ArduPilot streams LOCAL_POSITION_NED
only once its EKF has an origin, ~40 s after boot in SITL with GPS), and the servos' and
force sensor's first samples. Then it checks, on a MAVLink autopilot:

* the flavour its HEARTBEAT names (MAV_AUTOPILOT_PX4 / MAV_AUTOPILOT_ARDUPILOTMEGA) is the
  profile's: PX4 and ArduCopter number their modes differently (PX4's OFFBOARD main mode 6
  is ArduCopter's RTL);
* ArduCopter GUID_OPTIONS has bit 3 (value 8, ``SetAttitudeTarget_ThrustAsThrust``,
  ArduCopter/mode.h ModeGuided::Option): without it GUIDED reads SET_ATTITUDE_TARGET's
  thrust as a climb rate;
* the offboard-loss timeout (ArduCopter GUID_TIMEOUT, default 3 s; PX4 COM_OF_LOSS_T,
  default 1 s) is at most ``devices.autopilot.offboard_loss_timeout_s``: that long the
  autopilot flies the last setpoint of a frozen companion;
* the battery: PX4 BAT1_N_CELLS is the profile's ``battery_cells``, and the voltage fits
  that many cells (3.0-4.4 V per cell; ArduPilot has no cell-count parameter);
* the vehicle is disarmed (a mission starts on the ground).

Where ``devices.autopilot.set_parameters`` allows it, a wrong GUID_OPTIONS, timeout or cell
count is set (PARAM_SET, checked by the echo) and reported as fixed. The returned checks
name every problem in one line; the mission refuses to arm on any.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

from companion.drivers.base import DriverError, Flavour
from companion.profiles.app_profile import MavlinkDevice

if TYPE_CHECKING:
    from companion.profiles.app_profile import AppProfile
    from companion.runtime.devices import DeviceSet

#: ArduCopter GUID_OPTIONS bit 3 (value 8): SET_ATTITUDE_TARGET thrust is thrust.
GUID_OPTIONS_THRUST = 8
#: Plausible voltage of one LiPo / LiHV cell at rest [V] (3.0 V empty, 4.35 V full LiHV).
CELL_V_RANGE = (3.0, 4.4)
#: While waiting, a progress line at least this often [s].
REPORT_EVERY_S = 5.0


class Clock(Protocol):
    def now(self) -> float: ...

    async def sleep(self, seconds: float) -> None: ...


@dataclass(frozen=True, slots=True)
class Check:
    """One preflight check: its name, the outcome, and one line of detail."""

    name: str
    ok: bool
    detail: str

    def line(self) -> str:
        return f"[{'ok' if self.ok else 'FAIL'}] {self.name:19s} {self.detail}"


@dataclass
class PreflightResult:
    checks: list[Check] = field(default_factory=list)
    waited_s: float = 0.0

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks)

    @property
    def problems(self) -> list[str]:
        """One line per failed check, e.g. 'autopilot flavour: ...'."""
        return [f"{c.name}: {c.detail}" for c in self.checks if not c.ok]


def _mavlink_settings(profile: AppProfile) -> MavlinkDevice:
    dev = profile.devices.autopilot
    if isinstance(dev, MavlinkDevice):
        return dev
    return MavlinkDevice(backend="mavlink", url="")  # --wire: the driver with its defaults


def _is_mavlink(autopilot: Any) -> bool:
    return all(hasattr(autopilot, a) for a in ("read_param", "set_param", "link_report"))


def _waiting_for(devices: DeviceSet) -> list[str]:
    """What has not arrived yet, in words."""
    ap: Any = devices.autopilot  # a MAVLink driver has more to say than the protocol
    missing: list[str] = []
    if _is_mavlink(ap):
        rep = ap.link_report()
        if not rep["heartbeat"]:
            missing.append("the autopilot's heartbeat")
        elif not ap.status().link_ok:
            missing.append("the autopilot's heartbeat (lost)")
        if not rep["attitude"]:
            missing.append("attitude (ATTITUDE)")
        if not rep["local_position"]:
            gps = rep["gps"]
            gps_text = ("no GPS_RAW_INT" if gps is None else
                        f"GPS fix type {gps[0]}, {gps[1]} satellites")
            missing.append("local position (LOCAL_POSITION_NED; ArduPilot sends it once its EKF "
                           f"has an origin, PX4 once its position is valid: GPS/EKF not ready, {gps_text})")
    else:
        if not ap.status().link_ok:
            missing.append("the autopilot link")
        if ap.latest_state() is None:
            missing.append("vehicle state")
    if devices.joints.latest() is None:
        missing.append("servo replies")
    if devices.force_sensor.latest() is None:
        missing.append("force-sensor samples")
    return missing


async def wait_for_devices(devices: DeviceSet, clock: Clock, timeout_s: float,
                           report: Callable[[str], None] | None = None) -> list[str]:
    """Wait up to ``timeout_s`` [s] (the app's clock) for every device; returns what is
    still missing ([] when all came). A flavour mismatch ends the wait at once."""
    start = clock.now()
    last: list[str] | None = None
    next_report = start
    while True:
        missing = _waiting_for(devices)
        problem: str = getattr(devices.autopilot, "flavour_problem", "")
        if not missing or problem:
            return missing
        now = clock.now()
        if now - start >= timeout_s:
            return missing
        if report is not None and (missing != last or now >= next_report):
            report(f"waiting for {', '.join(missing)} ({now - start:.0f} of {timeout_s:g} s)")
            next_report = now + REPORT_EVERY_S
            last = missing
        await clock.sleep(0.05)


async def _param(ap: Any, name: str) -> float | str:
    try:
        return float(await ap.read_param(name))
    except DriverError as err:
        return f"cannot read {name}: {err}"


async def _fix(ap: Any, name: str, value: float, int_param: bool) -> str:
    """Set ``name`` to ``value``; '' on success, else why not."""
    from pymavlink.dialects.v20 import common as mavlink

    ptype = mavlink.MAV_PARAM_TYPE_INT32 if int_param else mavlink.MAV_PARAM_TYPE_REAL32
    try:
        await ap.set_param(name, value, ptype)
    except DriverError as err:
        return f"setting {name}={value:g} failed: {err}"
    return ""


async def _autopilot_params(ap: Any, cfg: MavlinkDevice, flavour: Flavour) -> list[Check]:
    checks: list[Check] = []
    allow = cfg.set_parameters
    hint = "devices.autopilot.set_parameters: true lets the preflight set it"
    if flavour is Flavour.ARDUPILOT:
        v = await _param(ap, "GUID_OPTIONS")
        if isinstance(v, str):
            checks.append(Check("GUID_OPTIONS", False, v))
        elif round(v) & GUID_OPTIONS_THRUST:
            checks.append(Check("GUID_OPTIONS", True, f"{round(v)} (bit 3 set: thrust is thrust)"))
        else:
            want = round(v) | GUID_OPTIONS_THRUST
            problem = (f"GUID_OPTIONS={round(v)} lacks bit 3 (value 8, SetAttitudeTarget_ThrustAsThrust): "
                       "GUIDED would read the thrust as a climb rate")
            if allow:
                err = await _fix(ap, "GUID_OPTIONS", want, True)
                checks.append(Check("GUID_OPTIONS", not err, err or f"set to {want} (was {round(v)})"))
            else:
                checks.append(Check("GUID_OPTIONS", False, f"{problem}; set GUID_OPTIONS={want}, or {hint}"))
    name = "GUID_TIMEOUT" if flavour is Flavour.ARDUPILOT else "COM_OF_LOSS_T"
    limit = cfg.offboard_loss_timeout_s
    v = await _param(ap, name)
    if isinstance(v, str):
        checks.append(Check("offboard-loss time", False, v))
    elif v <= limit + 1e-6:
        checks.append(Check("offboard-loss time", True, f"{name}={v:g} s (limit {limit:g} s)"))
    elif allow:
        err = await _fix(ap, name, limit, False)
        checks.append(Check("offboard-loss time", not err, err or f"{name} set to {limit:g} s (was {v:g} s)"))
    else:
        checks.append(Check("offboard-loss time", False,
                            f"{name}={v:g} s exceeds devices.autopilot.offboard_loss_timeout_s={limit:g} s "
                            f"(a frozen companion's last setpoint would be flown that long); set "
                            f"{name}={limit:g}, or {hint}"))
    cells = cfg.battery_cells
    if cells is not None and flavour is Flavour.PX4:
        v = await _param(ap, "BAT1_N_CELLS")
        if isinstance(v, str):
            checks.append(Check("battery cells", False, v))
        elif round(v) == cells:
            checks.append(Check("battery cells", True, f"BAT1_N_CELLS={round(v)}"))
        elif allow:
            err = await _fix(ap, "BAT1_N_CELLS", cells, True)
            checks.append(Check("battery cells", not err,
                                err or f"BAT1_N_CELLS set to {cells} (was {round(v)})"))
        else:
            checks.append(Check("battery cells", False,
                                f"BAT1_N_CELLS={round(v)} but devices.autopilot.battery_cells={cells}; "
                                f"set BAT1_N_CELLS={cells}, or {hint}"))
    return checks


def _battery_voltage(voltage: float, cells: int | None) -> Check | None:
    if cells is None:
        return None
    if not math.isfinite(voltage):
        return Check("battery voltage", False, "the autopilot reports no battery voltage (SYS_STATUS)")
    per_cell = voltage / cells
    lo, hi = CELL_V_RANGE
    ok = lo <= per_cell <= hi
    return Check("battery voltage", ok, f"{voltage:.2f} V = {per_cell:.2f} V per cell for {cells} cells"
                 + ("" if ok else f": outside {lo:g}-{hi:g} V, not a {cells}-cell pack "
                                  "(devices.autopilot.battery_cells)"))


async def run_preflight(devices: DeviceSet, profile: AppProfile, clock: Clock, *,
                        timeout_s: float = 30.0,
                        report: Callable[[str], None] | None = None) -> PreflightResult:
    """Wait for the devices (up to ``timeout_s`` [s]), then check them and the autopilot's
    set-up against ``profile`` (module docstring); ``report`` gets the waiting lines."""
    t0 = clock.now()
    missing = await wait_for_devices(devices, clock, timeout_s, report)
    result = PreflightResult(waited_s=clock.now() - t0)
    checks = result.checks
    ap: Any = devices.autopilot  # a MAVLink driver has more to say than the protocol
    st = ap.status()
    mavlink_ap = _is_mavlink(ap)
    problem = getattr(ap, "flavour_problem", "") if mavlink_ap else ""
    link = st.link_ok and ap.latest_state() is not None
    if mavlink_ap:
        rep = ap.link_report()
        named = rep["heartbeat_autopilot"] or "no heartbeat yet"
        checks.append(Check("autopilot flavour", not problem and rep["heartbeat"],
                            problem or f"profile '{ap.flavour.value}', heartbeat says {named}"))
    autopilot_missing = [m for m in missing if m not in ("servo replies", "force-sensor samples")]
    if link:
        mode = st.mode_name or st.mode.value
        checks.append(Check("autopilot link", True, f"mode {mode}, armed {st.armed}, "
                            f"{devices.description.get('autopilot', '')}".rstrip(", ")))
    else:
        checks.append(Check("autopilot link", False, "no telemetry: waited "
                            f"{result.waited_s:.0f} s for {', '.join(autopilot_missing) or 'telemetry'}"))
    if link and st.armed:
        # e.g. a service restart in the air: never start a mission from the top there
        checks.append(Check("autopilot armed", False,
                            "already armed; a mission starts disarmed on the ground"))
    cfg = _mavlink_settings(profile)
    if mavlink_ap and link and not problem:
        checks.extend(await _autopilot_params(ap, cfg, ap.flavour))
        battery = _battery_voltage(ap.status().battery_v, cfg.battery_cells)
        if battery is not None:
            checks.append(battery)
    sample = devices.joints.latest()
    if sample is None:
        checks.append(Check("servos", False, "no reply from the servos"))
    elif any(sample.error_code):
        checks.append(Check("servos", False, f"servo error codes {sample.error_code}"))
    else:
        limits = profile.vehicle.arm.torque_limit_nm
        checks.append(Check("servos", True, f"q {tuple(round(v, 3) for v in sample.position_rad)} rad, "
                            f"T {sample.temperature_c} C, torque limits {limits} N m"))
    fs = devices.force_sensor.latest()
    checks.append(Check("force sensor", fs is not None,
                        "not streaming" if fs is None else f"streaming, reads {fs.force_n} N"))
    return result
