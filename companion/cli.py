"""``companion`` command line.

    companion scenario SCENARIO [--controller NAME] [--seed N] [--set KEY=VALUE ...]
                                [--out DIR] [--compare NAME,NAME,...] [--no-plots] [--quiet]
    companion scenario faults [--out DIR] [--jobs N] [--quiet] [--set KEY=VALUE ...]   # the fault matrix

Offline studies run as fast as the machine allows. Bad input (unknown scenario or
controller, a ``--set`` key that does not exist, a value of the wrong type or out of
range) prints one line per problem naming the key and what is allowed, writes nothing and
exits with status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from companion.control.variants import ControllerVariant
from companion.profiles.profile import ProfileError, StudyProfile, load_study_profile, scenario_names

EXIT_USAGE = 2
FLIGHT_MARKERS = ("flight.mcap", "summary.json")  # a folder holding these holds a flight
STUDY_MARKERS = ("metrics.json",)
FAULTS_MARKERS = ("faults.json",)
EXIT_ABORTED_BEFORE_TAKEOFF = 3  # the mission stopped before takeoff (preflight, arming refused)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        self.print_usage(sys.stderr)
        print(f"companion: error: {message}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="companion", description="Aerial manipulator companion: control, simulation, studies."
    )
    parser.add_argument(
        "--sim", action="store_true", help="fly the mission on the simulated vehicle (real time)"
    )
    parser.add_argument("--profile", type=Path, help="app profile (default for --sim: config/app/sim.yaml)")
    parser.add_argument("--mission", help="mission name or YAML file (default: the profile's)")
    parser.add_argument(
        "--wire",
        action="store_true",
        help="with --sim: real MAVLink and CAN drivers against the device emulators",
    )
    parser.add_argument(
        "--speed", type=float, help="with --sim: run N times faster than real time (in-process)"
    )
    parser.add_argument("--out", type=Path, help="folder for the flight log and summary.json")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override an app-profile field, e.g. sensors.enabled=false",
    )
    parser.add_argument(
        "--fault",
        dest="faults",
        action="append",
        default=[],
        metavar="KIND@T[:DURATION]",
        help="with --sim: inject a fault at T s (or PHASE+S) for DURATION s, e.g. force_stale@contact+1:0.5;"
        " parameters follow as ,KEY=VALUE",
    )
    parser.add_argument("--quiet", action="store_true", help="no live status line")
    sub = parser.add_subparsers(dest="command")
    run = sub.add_parser("run", help="fly onboard (as the systemd service does)")
    run.add_argument("--profile", type=Path, required=True, dest="run_profile")
    check = sub.add_parser("check", help="preflight check: profile, autopilot link, servos, force sensor")
    check.add_argument("--profile", type=Path, required=True, dest="check_profile")
    plot = sub.add_parser("plot", help="figures of a flight log (PNG)")
    plot.add_argument("log", type=Path)
    plot.add_argument("--out", type=Path, dest="plot_out", help="folder (default: next to the log)")
    plot.add_argument(
        "--mission", dest="plot_mission",
        help="mission whose force limits to draw (default: the one named in summary.json beside the log)",
    )
    logp = sub.add_parser("log", help="flight-log tools")
    logsub = logp.add_subparsers(dest="log_command")
    export = logsub.add_parser("export", help="export a flight log")
    export.add_argument("log", type=Path)
    export.add_argument("--csv", action="store_true", required=True, help="one CSV per topic")
    export.add_argument("--out", type=Path, dest="export_out", help="folder (default: next to the log)")
    inst = sub.add_parser(
        "install-service", help="write the systemd unit, sysusers/tmpfiles files, /etc/companion/profile.yaml"
    )
    inst.add_argument("--root", type=Path, default=Path("/"), help="install under this root (default: /)")
    inst.add_argument(
        "--profile", dest="service_profile", default="shipped:app/onboard-example.yaml",
        help="profile to install as etc/companion/profile.yaml (default: shipped:app/onboard-example.yaml)",
    )
    inst.add_argument(
        "--exec", type=Path, dest="exec_path",
        help="the `companion` script for ExecStart= (default: this install's)",
    )
    inst.add_argument("--group", default="companion", help="group reading the profile (default: companion)")
    inst.add_argument("--force", action="store_true", help="replace an existing etc/companion/profile.yaml")
    sc = sub.add_parser("scenario", help="run a simulation study (the paper's Section 5 and more)")
    sc.add_argument(
        "scenario",
        help=f"scenario name ({', '.join(scenario_names())}), a YAML file, or 'faults' (the fault matrix)",
    )
    sc.add_argument("--controller", help=f"controller variant ({', '.join(ControllerVariant.names())})")
    sc.add_argument("--seed", type=int, help="random seed of the plant, disturbances and sensors (>= 0)")
    sc.add_argument("--seeds", help="run every seed of a range or list (e.g. 1-16 or 1,3,5): mean and worst")
    sc.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a profile field by its dotted path, e.g. plant.tool_mass_kg=0.2",
    )
    sc.add_argument("--out", type=Path, help="output directory (default: runs/SCENARIO)")
    sc.add_argument("--compare", help="comma-separated controllers to run on the same seed")
    sc.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    sc.add_argument("--quiet", action="store_true", help="no progress bar")
    sc.add_argument("--jobs", type=int, default=1, help="faults: flights run at a time (processes)")
    from companion.tuning.cli import add_commands

    add_commands(sub)  # tune, campaign
    return parser


def _fail(lines: Sequence[str]) -> int:
    for line in lines:
        print(f"companion: error: {line}", file=sys.stderr)
    return EXIT_USAGE


def _warn(lines: Sequence[str]) -> None:
    for line in lines:
        print(f"companion: warning: {line}", file=sys.stderr)


def _controllers(args: argparse.Namespace, profile: StudyProfile) -> list[str]:
    names = ControllerVariant.names()
    if args.compare:
        chosen = [c.strip() for c in args.compare.split(",") if c.strip()]
        if not chosen:
            raise ProfileError(["--compare: give at least one controller"])
    else:
        chosen = [args.controller or profile.scenario.controller]
    for c in chosen:
        if c not in names:
            flag = "--compare" if args.compare else "--controller"
            raise ProfileError([f"{flag}: unknown controller '{c}' (choose from: {', '.join(names)})"])
    return chosen


def run_scenario(args: argparse.Namespace) -> int:
    if args.scenario == "faults":
        from companion.flightlog.run_dirs import RunDirError, claim_run_dir, discard_if_unused
        from companion.study.fault_matrix import matrix_input_problems, run_matrix_command

        problems = matrix_input_problems(list(args.overrides), args.jobs)
        if problems:  # refused before a run folder is made
            return _fail(problems)

        existed = args.out is not None and Path(args.out).exists()
        base = Path("runs") / "faults"
        try:
            with claim_run_dir(args.out, base, FAULTS_MARKERS) as out_dir:
                code = run_matrix_command(out_dir, list(args.overrides), quiet=args.quiet, jobs=args.jobs)
        except RunDirError as err:
            return _fail([str(err)])
        if code == EXIT_USAGE and not existed:  # bad options: nothing written, no folder left
            discard_if_unused(out_dir, base)
        return code
    overrides = list(args.overrides)
    if args.seed is not None:
        if args.seed < 0:
            return _fail([f"--seed: must be >= 0, got {args.seed}"])
        overrides.append(f"scenario.seed={args.seed}")
    try:
        profile = load_study_profile(args.scenario, overrides)
        controllers = _controllers(args, profile)
    except ProfileError as err:
        return _fail(err.problems)

    from companion.flightlog.run_dirs import RunDirError, claim_run_dir
    from companion.study import report
    from companion.study.runner import run_study

    done = [m for m in STUDY_MARKERS if args.out is not None and (Path(args.out) / m).exists()]
    if done:  # refused before minutes of computing; claimed (and checked again) below
        return _fail([f"--out: '{args.out}' holds a finished run ({done[0]}); choose another folder"])
    if args.seeds:
        try:
            seeds = _seed_list(args.seeds)
        except ValueError as err:
            return _fail([f"--seeds: {err}"])
        return _run_seeds(profile, controllers, seeds, args.out, args.quiet)
    try:
        results = [run_study(profile, name, progress=_progress(name, args.quiet)) for name in controllers]
    except ValueError as err:  # rates that do not divide, unreachable targets
        return _fail([str(err)])
    try:
        # a new runs/SCENARIO/<UTC time>/ folder, or --out locked for this study
        with claim_run_dir(args.out, Path("runs") / profile.scenario.name, STUDY_MARKERS) as out_dir:
            paths = report.write_results(results, out_dir, compare=bool(args.compare))
            if not args.no_plots:
                from companion.study.plots import write_figures

                paths += write_figures(results, out_dir)
    except RunDirError as err:
        return _fail([str(err)])
    print(f"scenario {profile.scenario.name} (seed {profile.scenario.seed})")
    print(report.comparison_table(results))
    print(f"wrote {len(paths)} files to {out_dir}/")
    return 0


def _seed_list(text: str) -> list[int]:
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if "-" in part:
            lo, hi = (int(v) for v in part.split("-", 1))
            if lo > hi:
                raise ValueError(f"empty range {part}")
            seeds += list(range(lo, hi + 1))
        elif part:
            seeds.append(int(part))
    if not seeds or min(seeds) < 0:
        raise ValueError(f"give seeds >= 0 as A-B or A,B,... (got {text!r})")
    return seeds


def _run_seeds(profile: StudyProfile, controllers: list[str], seeds: list[int], out: Path | None,
               quiet: bool) -> int:
    """Every controller on every seed; metrics.json holds each run, the mean and the worst."""
    import json

    from companion.study import report
    from companion.study.runner import StudyResult, run_study

    per: dict[str, list[StudyResult]] = {c: [] for c in controllers}
    try:
        for seed in seeds:
            scenario = profile.scenario.model_copy(update={"seed": seed})
            seeded = profile.model_copy(update={"scenario": scenario})
            for name in controllers:
                per[name].append(run_study(seeded, name, progress=_progress(f"{name} seed {seed}", quiet)))
    except ValueError as err:
        return _fail([str(err)])
    summary: dict[str, object] = {"seeds": seeds}
    tables = {}
    for kind in ("mean", "worst"):
        rows = []
        for name in controllers:
            mean, worst = report.aggregate(per[name])
            agg = mean if kind == "mean" else worst
            rows.append(StudyResult(profile.scenario.name, name, {}, agg))
        tables[kind] = rows
        summary[kind] = {r.controller: report.json_safe(r.metrics) for r in rows}
    summary["runs"] = {name: [report.json_safe(r.metrics) for r in runs] for name, runs in per.items()}
    from companion.flightlog.run_dirs import RunDirError, claim_run_dir

    try:
        with claim_run_dir(out, Path("runs") / profile.scenario.name, STUDY_MARKERS) as out_dir:
            (out_dir / "metrics.json").write_text(json.dumps(summary, indent=2) + "\n")
    except RunDirError as err:
        return _fail([str(err)])
    contiguous = seeds == list(range(seeds[0], seeds[-1] + 1))
    span = f"{seeds[0]}-{seeds[-1]}" if contiguous else ",".join(map(str, seeds))
    for kind, rows in tables.items():
        print(f"scenario {profile.scenario.name}, seeds {span}: {kind} over {len(seeds)} seeds")
        print(report.comparison_table(rows))
        print()
    print(f"wrote {out_dir / 'metrics.json'}")
    return 0


def _progress(name: str, quiet: bool) -> Callable[[float], None] | None:
    if quiet or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    bar = tqdm(total=100, desc=name, unit="%", leave=False, file=sys.stderr)
    state = {"done": 0}

    def update(fraction: float) -> None:
        pct = int(fraction * 100)
        if pct > state["done"]:
            bar.update(pct - state["done"])
            state["done"] = pct
        if pct >= 99:
            bar.close()

    return update


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "scenario":
        return run_scenario(args)
    if args.command in ("tune", "campaign"):
        from companion.tuning.cli import handle

        return handle(args, list(sys.argv[1:] if argv is None else argv))
    if args.command == "run":
        return run_flight(args, args.run_profile, sim=False)
    if args.command == "check":
        return run_check(args.check_profile)
    if args.command == "plot":
        from companion.flightlog.tools import LogFileError, plot_log

        out = args.plot_out or args.log.parent / "figures"
        warnings: list[str] = []
        try:
            paths = plot_log(args.log, out, mission=args.plot_mission, warnings=warnings)
        except LogFileError as err:
            return _fail([str(err)])
        _warn(warnings)
        print(f"wrote {len(paths)} figures to {out}/")
        return 0
    if args.command == "log":
        if args.log_command != "export":
            return _fail(["log: give a tool: companion log export LOG --csv"])
        from companion.flightlog.tools import LogFileError, export_csv

        out = args.export_out or args.log.parent / "csv"
        warnings = []
        try:
            paths = export_csv(args.log, out, warnings)
        except LogFileError as err:
            return _fail([str(err)])
        _warn(warnings)
        print(f"wrote {len(paths)} CSV files to {out}/")
        return 0
    if args.command == "install-service":
        from companion.runtime.install_service import main as install_main

        return install_main(args.root, args.service_profile, args.exec_path, args.group, args.force)
    if args.sim:
        return run_flight(args, args.profile, sim=True)
    print(WHAT_TO_TRY, end="")
    return 0


WHAT_TO_TRY = """\
companion: onboard software of a force-controlled aerial manipulator. Try:

  companion --sim --speed inf             fly the paper mission on the simulated vehicle, fast
  companion --sim                         the same in real time, with a live status line
  companion scenario paper-arm            the paper's Section 5.2.2 study (tables, figures)
  companion plot runs/app/latest/flight.mcap
                                          figures of the last flight
  companion check --profile FILE          preflight report of a profile's devices
  companion install-service               the systemd service files (on the Pi, as root)

  companion --help, companion COMMAND --help   every option
"""


def _load_flight(args: argparse.Namespace, profile_path: Path | None) -> tuple[object, object] | int:
    from companion.mission.phases import load_mission
    from companion.profiles.app_profile import load_app_profile
    from companion.safety.faults import check_schedule, validate_fault_args

    try:
        faults = validate_fault_args(list(getattr(args, "faults", []) or []))
        profile = load_app_profile(profile_path, list(getattr(args, "overrides", []) or []), faults)
        # imported once the file is read (it brings numpy and the control laws): a refused
        # file exits after 0.5 s of CPU here instead of 1.26 s (a Pi 4: ~2 s instead of ~5 s)
        from companion.runtime.profile_checks import check_app_profile

        check_app_profile(profile, str(profile_path or "config/app/sim.yaml"))
        mission = load_mission(getattr(args, "mission", None) or profile.app.mission, profile,
                               str(profile_path or "config/app/sim.yaml"))
        check_schedule(profile.faults, [p.type for p in mission.phases], bool(getattr(args, "wire", False)))
    except ProfileError as err:
        return _fail(err.problems)
    return profile, mission


def run_flight(args: argparse.Namespace, profile_path: Path | None, sim: bool) -> int:
    """``companion --sim`` and ``companion run``: one flight, the log and summary at the end."""
    import json

    from companion.profiles.app_profile import AppProfile

    loaded = _load_flight(args, profile_path)
    if isinstance(loaded, int):
        return loaded
    from companion.runtime.app import AppOptions, run_app
    from companion.runtime.sd_notify import Notifier
    profile, mission = loaded
    assert isinstance(profile, AppProfile)
    speed = getattr(args, "speed", None)
    if sim and not profile.devices.any_sim:
        return _fail(["--sim: the profile has no simulated device; use `companion run --profile FILE`"])
    if not sim and (getattr(args, "wire", False) or speed is not None):
        return _fail(["--wire and --speed go with --sim"])
    if speed is not None and not speed > 0:
        return _fail([f"--speed: must be > 0, got {speed}"])
    if getattr(args, "wire", False) and speed is not None:
        return _fail(["--speed runs in-process only: leave out --wire"])
    if getattr(args, "wire", False) and profile.platform.output_mode != "attitude":
        return _fail([
            "--wire: the autopilot is reached over MAVLink, which takes attitude + thrust only, but "
            f"platform.output_mode is '{profile.platform.output_mode}': "
            "use --profile config/app/sim-wire.yaml (attitude mode at 250 Hz, the pose streamed at 250 Hz)"
        ])
    from companion.drivers.base import DriverConfigError
    from companion.flightlog.run_dirs import RunDirError, claim_run_dir
    from companion.runtime.app import LogDirError

    try:
        # a new runs/app/<UTC time>/ folder (app.log_dir), or --out locked for this flight
        with claim_run_dir(getattr(args, "out", None), Path(profile.app.log_dir), FLIGHT_MARKERS) as out_dir:
            options = AppOptions(
                wire=bool(getattr(args, "wire", False)),
                speed=speed,
                out_dir=out_dir,
                status=not getattr(args, "quiet", False),
                notifier=Notifier.from_environment(),
            )
            summary = run_app(profile, mission, options)  # type: ignore[arg-type]
    except (LogDirError, RunDirError, DriverConfigError) as err:  # e.g. an unreadable signing key
        return _fail([str(err)])
    keys = (
        "mission",
        "phases_completed",
        "mission_complete",
        "aborted_reason",
        "aborted_before_takeoff",
        "force_error_rms_n",
        "true_force_error_rms_n",
        "force_peak_n",
        "duration_s",
        "realtime_factor",
    )
    print()
    print(json.dumps({k: summary.get(k) for k in keys if k in summary}, indent=2))
    for name, t in summary["loops"].items():
        if name in ("arm", "platform", "physics"):
            print(f"loop {name:9s} lateness p99 {t['lateness_p99_us']:8.1f} us  overruns {t['overruns']}")
    print(f"log: {summary['log']}  summary: {Path(summary['log']).parent / 'summary.json'}")
    _fetch_autopilot_log(profile, summary)
    if summary.get("aborted_before_takeoff"):
        # nothing was armed (or it never left the ground): say so, and exit 3, which the
        # systemd unit does not restart (RestartPreventExitStatus=3)
        print(f"companion: aborted before takeoff: {summary['aborted_reason']}", file=sys.stderr)
        return EXIT_ABORTED_BEFORE_TAKEOFF
    if sim:
        return 0 if summary["mission_complete"] or summary["aborted_reason"] == "stopped" else 1
    # onboard, an aborted mission has ended in its safe sequence: that is not a failure for
    # systemd to restart (Restart=on-failure), which would start a new flight
    return 0


def _fetch_autopilot_log(profile: object, summary: dict[str, object]) -> None:
    """After a flight that armed: the autopilot's own log next to flight.mcap (MAVSDK
    LogFiles, ``devices.autopilot.log_download_url``); noted in summary.json."""
    import asyncio
    import json

    from companion.profiles.app_profile import AppProfile, MavlinkDevice
    from companion.runtime.autopilot_log import AutopilotLogError, download_newest_log

    assert isinstance(profile, AppProfile)
    dev = profile.devices.autopilot
    phases = summary.get("phases_completed")
    if not isinstance(dev, MavlinkDevice) or dev.log_download_url is None or not (
            isinstance(phases, list) and "arm" in phases):
        return
    out_dir = Path(str(summary["log"])).parent
    try:
        path = asyncio.run(download_newest_log(dev.log_download_url, out_dir))
        summary["autopilot_log"] = str(path)
        print(f"autopilot log: {path}")
    except AutopilotLogError as err:
        summary["autopilot_log"] = None
        print(f"companion: warning: autopilot log not downloaded: {err}", file=sys.stderr)
    try:
        (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    except OSError as err:
        print(f"companion: warning: summary.json not updated: {err}", file=sys.stderr)


def run_check(profile_path: Path) -> int:
    """Preflight report, one line per check (companion.runtime.preflight, as the mission runs it,
    waiting up to the mission's preflight timeout), then the force sensor's tare; exit 1 on
    any failure."""
    import asyncio
    import contextlib

    from companion.mission.phases import load_mission
    from companion.profiles.app_profile import load_app_profile
    from companion.runtime.devices import build_devices
    from companion.runtime.preflight import Check, run_preflight
    from companion.runtime.profile_checks import check_app_profile
    from companion.runtime.scheduler import RealClock

    try:
        profile = load_app_profile(profile_path)
        check_app_profile(profile, str(profile_path))
        mission = load_mission(profile.app.mission, profile, str(profile_path))
    except ProfileError as err:
        return _fail(err.problems)
    print(f"profile {profile_path}: valid")
    timeout = next((p.timeout_s for p in mission.phases if p.type == "preflight"), 30.0)

    async def check() -> list[Check]:
        devices = build_devices(profile)
        for start in devices.start:
            await start()
        step = devices.physics_step

        async def step_world() -> None:  # simulated devices answer only while the world runs
            assert step is not None
            import time

            behind = 0.0  # the world keeps up with the wall clock (up to 50 ms at a time)
            last = time.monotonic()
            while True:
                now = time.monotonic()
                behind = min(behind + now - last, 0.05)
                last = now
                while behind >= 0.002:
                    step(0.002)
                    behind -= 0.002
                await asyncio.sleep(0.002)

        stepper = asyncio.create_task(step_world()) if step is not None else None
        try:
            checks: list[Check] = []
            for label, dev in (("autopilot link", devices.autopilot), ("servos", devices.joints),
                               ("force sensor", devices.force_sensor)):
                try:
                    await dev.open()
                except Exception as err:  # any driver error (no can0, port taken): a failed row
                    checks.append(Check(label, False, f"cannot open: {err}"))
            if checks:
                return checks
            result = await run_preflight(devices, profile, RealClock(), timeout_s=timeout,
                                         report=lambda text: print(f"  ... {text}", flush=True))
            checks = list(result.checks)
            if devices.force_sensor.latest() is not None:
                try:
                    await devices.force_sensor.tare()
                    checks.append(Check("force sensor tare", True, "tared"))
                except Exception as err:  # any driver error is a failed check, reported
                    checks.append(Check("force sensor tare", False, f"tare failed: {err}"))
        finally:
            if stepper is not None:
                stepper.cancel()
            for dev in (devices.joints, devices.force_sensor, devices.autopilot):
                with contextlib.suppress(Exception):  # one that never opened
                    await dev.close()
            for stop in devices.stop:
                await stop()
        return checks

    checks = asyncio.run(check())
    for c in checks:
        print(f"  {c.line()}")
    failed = [c for c in checks if not c.ok]
    if failed:
        print(f"companion check: {len(failed)} of {len(checks)} checks failed: nothing would be armed",
              file=sys.stderr)
    return 0 if not failed else 1


if __name__ == "__main__":
    raise SystemExit(main())
