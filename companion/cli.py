"""``companion`` command line.

    companion scenario SCENARIO [--controller NAME] [--seed N] [--set KEY=VALUE ...]
                                [--out DIR] [--compare NAME,NAME,...] [--no-plots] [--quiet]
    companion scenario faults [--out DIR] [--set KEY=VALUE ...]   # the fault matrix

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
from companion.profile import ProfileError, StudyProfile, load_study_profile, scenario_names

EXIT_USAGE = 2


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
    logp = sub.add_parser("log", help="flight-log tools")
    logsub = logp.add_subparsers(dest="log_command")
    export = logsub.add_parser("export", help="export a flight log")
    export.add_argument("log", type=Path)
    export.add_argument("--csv", action="store_true", required=True, help="one CSV per topic")
    export.add_argument("--out", type=Path, dest="export_out", help="folder (default: next to the log)")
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
    return parser


def _fail(lines: Sequence[str]) -> int:
    for line in lines:
        print(f"companion: error: {line}", file=sys.stderr)
    return EXIT_USAGE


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
        from companion.fault_matrix import run_matrix_command

        return run_matrix_command(args.out, list(args.overrides), quiet=args.quiet, jobs=args.jobs)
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

    from companion.study import report
    from companion.study.runner import run_study

    out_dir: Path = args.out or Path("runs") / profile.scenario.name
    if args.seeds:
        try:
            seeds = _seed_list(args.seeds)
        except ValueError as err:
            return _fail([f"--seeds: {err}"])
        return _run_seeds(profile, controllers, seeds, out_dir, args.quiet)
    try:
        results = [run_study(profile, name, progress=_progress(name, args.quiet)) for name in controllers]
    except ValueError as err:  # rates that do not divide, unreachable targets
        return _fail([str(err)])
    paths = report.write_results(results, out_dir, compare=bool(args.compare))
    if not args.no_plots:
        from companion.study.plots import write_figures

        paths += write_figures(results, out_dir)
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


def _run_seeds(profile: StudyProfile, controllers: list[str], seeds: list[int], out_dir: Path,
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
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "metrics.json").write_text(json.dumps(summary, indent=2) + "\n")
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
    if args.command == "run":
        return run_flight(args, args.run_profile, sim=False)
    if args.command == "check":
        return run_check(args.check_profile)
    if args.command == "plot":
        from companion.log_tools import plot_log

        paths = plot_log(args.log, args.plot_out or args.log.parent / "figures")
        print(f"wrote {len(paths)} figures to {(args.plot_out or args.log.parent / 'figures')}/")
        return 0
    if args.command == "log":
        from companion.log_tools import export_csv

        out = args.export_out or args.log.parent / "csv"
        paths = export_csv(args.log, out)
        print(f"wrote {len(paths)} CSV files to {out}/")
        return 0
    if args.sim:
        return run_flight(args, args.profile, sim=True)
    parser.print_help()
    return EXIT_USAGE


def _load_flight(args: argparse.Namespace, profile_path: Path | None) -> tuple[object, object] | int:
    from companion.app_profile import load_app_profile
    from companion.faults import check_schedule, validate_fault_args
    from companion.mission import load_mission

    try:
        faults = validate_fault_args(list(getattr(args, "faults", []) or []))
        profile = load_app_profile(profile_path, list(getattr(args, "overrides", []) or []), faults)
        mission = load_mission(getattr(args, "mission", None) or profile.app.mission)
        check_schedule(profile.faults, [p.type for p in mission.phases], bool(getattr(args, "wire", False)))
    except ProfileError as err:
        return _fail(err.problems)
    return profile, mission


def run_flight(args: argparse.Namespace, profile_path: Path | None, sim: bool) -> int:
    """``companion --sim`` and ``companion run``: one flight, the log and summary at the end."""
    import json

    from companion.app import AppOptions, run_app
    from companion.app_profile import AppProfile
    from companion.sd_notify import Notifier

    loaded = _load_flight(args, profile_path)
    if isinstance(loaded, int):
        return loaded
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
    out = getattr(args, "out", None)
    if out is not None and Path(out).exists() and not Path(out).is_dir():
        return _fail([f"--out: '{out}' exists and is not a folder"])
    options = AppOptions(
        wire=bool(getattr(args, "wire", False)),
        speed=speed,
        out_dir=getattr(args, "out", None),
        status=not getattr(args, "quiet", False),
        notifier=Notifier.from_environment(),
    )
    from companion.app import LogDirError

    try:
        summary = run_app(profile, mission, options)  # type: ignore[arg-type]
    except LogDirError as err:
        return _fail([str(err)])
    keys = (
        "mission",
        "phases_completed",
        "mission_complete",
        "aborted_reason",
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
    if sim:
        return 0 if summary["mission_complete"] or summary["aborted_reason"] == "stopped" else 1
    # onboard, an aborted mission has ended in its safe sequence: that is not a failure for
    # systemd to restart (Restart=on-failure), which would start a new flight
    return 0


def run_check(profile_path: Path) -> int:
    """Preflight report: profile valid, autopilot link and mode, servos, force sensor."""
    import asyncio

    from companion.app_profile import load_app_profile
    from companion.devices import build_devices
    from companion.mission import load_mission

    try:
        profile = load_app_profile(profile_path)
        load_mission(profile.app.mission)
    except ProfileError as err:
        return _fail(err.problems)
    print(f"profile {profile_path}: valid")

    async def check() -> list[tuple[str, bool, str]]:
        devices = build_devices(profile)
        rows: list[tuple[str, bool, str]] = []
        for start in devices.start:
            await start()
        step = devices.physics_step

        async def step_world() -> None:  # simulated devices answer only while the world runs
            assert step is not None
            while True:
                step(0.002)
                await asyncio.sleep(0.002)

        stepper = asyncio.create_task(step_world()) if step is not None else None
        try:
            for dev in (devices.autopilot, devices.joints, devices.force_sensor):
                await dev.open()
            await asyncio.sleep(3.0)
            st = devices.autopilot.status()
            rows.append(
                (
                    "autopilot link",
                    st.link_ok and devices.autopilot.latest_state() is not None,
                    f"mode {st.mode.value}, armed {st.armed}, {devices.description['autopilot']}",
                )
            )
            js = devices.joints.latest()
            ok = js is not None and not any(js.error_code)
            limits = profile.vehicle.arm.torque_limit_nm
            detail = (
                "no reply"
                if js is None
                else (
                    f"q {tuple(round(v, 3) for v in js.position_rad)} rad, T {js.temperature_c} C, "
                    f"errors {js.error_code}, torque limits {limits} N m"
                )
            )
            rows.append(("servos", ok, detail))
            try:
                await devices.force_sensor.tare()
                fs = devices.force_sensor.latest()
                rows.append(
                    (
                        "force sensor",
                        fs is not None,
                        f"streaming, tared, reads {fs.force_n if fs else None} N",
                    )
                )
            except Exception as err:  # any driver error is a failed check, reported
                rows.append(("force sensor", False, f"tare failed: {err}"))
        finally:
            if stepper is not None:
                stepper.cancel()
            for dev in (devices.joints, devices.force_sensor, devices.autopilot):
                await dev.close()
            for stop in devices.stop:
                await stop()
        return rows

    rows = asyncio.run(check())
    for name, ok, detail in rows:
        print(f"  [{'ok' if ok else 'FAIL'}] {name:15s} {detail}")
    return 0 if all(ok for _, ok, _ in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
