"""From a wheel to a flight and to the service, outside the repository (docs/onboard.md).

The wheel is built from the checkout (`pip wheel`, an isolated build as on any machine) and
installed into a fresh venv in a temporary folder that stands for the Pi's root file system
(`ROOT/opt/companion/.venv`, the guide's path). Nothing of the checkout is on the path: the
installed app must find its missions, profiles and DBC files in the package. Then the
guide's deployment steps run in that root: `companion install-service --root ROOT`,
`systemd-sysusers --root`, `systemd-analyze verify --root`, and `companion check` as an
unprivileged service user with the unit's environment. Slow (about a minute: the build and
the install of the dependencies, from pip's cache when it has them).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

# the build and the install of the dependencies take minutes on a loaded machine
pytestmark = [pytest.mark.slow, pytest.mark.timeout(1800)]
_NOT_SOURCES = (".git", ".venv", "build", "dist", "*.egg-info", "runs", "__pycache__", ".mypy_cache",
                ".ruff_cache", ".pytest_cache", ".hypothesis")

REPO = Path(__file__).resolve().parents[1]
_UNIT_TREES = [Path("/usr/lib/systemd/system"), Path("/lib/systemd/system")]
# the unit's Environment= and UMask= (systemd/companion.service)
SERVICE_ENV = {"PYTHONUNBUFFERED": "1", "PYTHONDONTWRITEBYTECODE": "1", "PYTHONFAULTHANDLER": "1",
               "PATH": "/usr/bin:/bin", "LANG": "C.UTF-8"}


# companion check on a profile with every device: autopilot link, servos, force sensor, its tare
CHECKS = 4


def _run(cmd: list[str], cwd: Path, timeout: float = 600, **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, check=False, **kw)  # type: ignore[call-overload]


@pytest.fixture(scope="module")
def root() -> Iterator[Path]:
    """ROOT with the wheel installed in ROOT/opt/companion/.venv; removed afterwards."""
    top = Path(tempfile.mkdtemp(prefix="companion-wheel-"))
    top.chmod(0o755)  # the service user (nobody) must reach the venv, as on the Pi
    try:
        # build from a clean copy of the work tree: a stale build/ of the checkout would
        # put modules into the wheel that the tree no longer has
        src = top / "src"
        shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(*_NOT_SOURCES))
        dist = top / "dist"
        res = _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(dist), str(src)], top)
        assert res.returncode == 0, res.stderr[-3000:]
        wheels = list(dist.glob("aerial_companion-*.whl"))
        assert len(wheels) == 1, list(dist.iterdir())
        r = top / "root"
        venv = r / "opt/companion/.venv"
        res = _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], top)
        assert res.returncode == 0, res.stderr
        # this pip installs into the fresh venv (pip --python): no copy of pip needed there
        res = _run([sys.executable, "-m", "pip", "--python", str(venv / "bin/python"), "install", "-q",
                    str(wheels[0])], top)
        assert res.returncode == 0, res.stderr[-3000:]
        (top / "work").mkdir()
        yield r
    finally:
        shutil.rmtree(top, ignore_errors=True)


def _companion(root: Path) -> str:
    return str(root / "opt/companion/.venv/bin/companion")


def _shipped_config(root: Path) -> Path:
    code = "from companion.profiles.shipped import config_dir; print(config_dir())"
    res = _run([str(root / "opt/companion/.venv/bin/python"), "-c", code], root.parent / "work")
    assert res.returncode == 0, res.stderr
    return Path(res.stdout.strip())


def test_the_installed_wheel_holds_every_package_and_the_configuration(root: Path) -> None:
    config = _shipped_config(root)
    assert config.is_relative_to(root / "opt/companion/.venv") and not config.is_relative_to(REPO)
    for rel in ("app/sim.yaml", "app/onboard-example.yaml", "missions/paper.yaml",
                "scenarios/paper-arm.yaml", "can/robotous_rft.dbc", "vehicle.yaml", "gains.yaml"):
        assert (config / rel).is_file(), rel
    res = _run([str(root / "opt/companion/.venv/bin/python"), "-c",
                "import companion.study.runner, companion.drivers.can, companion.sim, companion.control; "
                "import companion.cli as c; print(c.__file__)"], root.parent / "work")
    assert res.returncode == 0, res.stderr
    assert not Path(res.stdout.strip()).is_relative_to(REPO)


def test_the_installed_app_flies_the_paper_mission_outside_the_repository(root: Path) -> None:
    work = root.parent / "work"
    res = _run([_companion(root), "--sim", "--speed", "inf", "--quiet"], work)
    assert res.returncode == 0, res.stderr[-3000:]
    summary = json.loads((work / "runs/app/latest/summary.json").read_text())
    assert summary["mission"] == "paper" and summary["mission_complete"] is True, summary
    assert summary["phases_completed"][-1] == "land"
    assert (work / "runs/app/latest/flight.mcap").stat().st_size > 100_000


def test_the_installed_app_runs_a_study_and_checks_the_shipped_sim_profile(root: Path) -> None:
    work = root.parent / "work"
    res = _run([_companion(root), "scenario", "paper-arm", "--no-plots", "--quiet"], work)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "scenario paper-arm" in res.stdout
    assert (work / "runs/paper-arm/latest/metrics.json").is_file()
    res = _run([_companion(root), "check", "--profile", str(_shipped_config(root) / "app/sim.yaml")], work)
    assert res.returncode == 0, res.stdout + res.stderr
    assert res.stdout.count("[ok]") == CHECKS and "[FAIL]" not in res.stdout


def _as_service_user(cmd: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    """``cmd`` as nobody:nogroup (when we are root) with the unit's environment and umask."""
    setpriv = shutil.which("setpriv")
    if os.geteuid() == 0 and setpriv is not None:
        cmd = [setpriv, "--reuid=nobody", "--regid=nogroup", "--clear-groups", *cmd]
    return _run(cmd, cwd, env=SERVICE_ENV, preexec_fn=lambda: os.umask(0o027))


def test_the_guide_installs_a_service_that_verifies_and_checks(root: Path) -> None:
    analyze, sysusers = shutil.which("systemd-analyze"), shutil.which("systemd-sysusers")
    tree = next((p for p in _UNIT_TREES if (p / "sysinit.target").exists()), None)
    if analyze is None or sysusers is None or tree is None:
        pytest.skip("systemd-analyze, systemd-sysusers or a unit tree missing (apt-get install systemd)")
    work = root.parent / "work"
    # the guide: companion install-service (here into ROOT), then systemd-sysusers
    res = _run([_companion(root), "install-service", "--root", str(root), "--group", "nogroup"], work)
    assert res.returncode == 0, res.stderr
    unit = root / "etc/systemd/system/companion.service"
    assert "ExecStart=/opt/companion/.venv/bin/companion run --profile /etc/companion/profile.yaml" in (
        unit.read_text().splitlines()
    )
    for installed, shipped in (("sysusers.d", "companion.sysusers"), ("tmpfiles.d", "companion.tmpfiles")):
        written = (root / "etc" / installed / "companion.conf").read_text()
        assert written == (REPO / "systemd" / shipped).read_text()
    profile = root / "etc/companion/profile.yaml"
    assert profile.read_text() == (REPO / "config/app/onboard-example.yaml").read_text()
    assert profile.stat().st_mode & 0o777 == 0o640
    res = _run([sysusers, f"--root={root}"], work)
    assert res.returncode == 0, res.stderr
    assert any(line.startswith("companion:") for line in (root / "etc/passwd").read_text().splitlines())

    # systemd-analyze verify against the host's unit tree, the real ExecStart= in ROOT
    shutil.copytree(tree, root / "usr/lib/systemd/system", symlinks=True, dirs_exist_ok=True)
    res = _run([analyze, "verify", f"--root={root}", "companion.service"], work)
    output = (res.stdout + res.stderr).strip()
    assert res.returncode == 0 and output == "", output

    # a second install keeps the operator's profile
    profile.write_text(profile.read_text() + "# edited\n")
    res = _run([_companion(root), "install-service", "--root", str(root), "--group", "nogroup"], work)
    assert res.returncode == 0 and "kept" in res.stdout and profile.read_text().endswith("# edited\n")

    # `companion check` as the service runs: an unprivileged user, the unit's environment,
    # WorkingDirectory= the state directory. The onboard profile validates (its devices are
    # the Pi's, absent here); the shipped sim profile installed the same way passes every row.
    state = root / "var/lib/companion"
    state.mkdir(parents=True, exist_ok=True)
    if os.geteuid() == 0:
        shutil.chown(state, "nobody", "nogroup")
    state.chmod(0o750)
    res = _as_service_user([_companion(root), "check", "--profile", str(profile)], state)
    assert f"profile {profile}: valid" in res.stdout, res.stdout + res.stderr
    # the Pi's CAN bus is not here: its two devices fail, each with its line, and nothing is armed
    assert res.returncode == 1 and "[FAIL] servos" in res.stdout and "[FAIL] force sensor" in res.stdout
    assert "nothing would be armed" in res.stderr
    assert "Traceback" not in res.stderr, res.stderr[-3000:]
    res = _run([_companion(root), "install-service", "--root", str(root), "--group", "nogroup",
                "--profile", "shipped:app/sim.yaml", "--force"], work)
    assert res.returncode == 0, res.stderr
    res = _as_service_user([_companion(root), "check", "--profile", str(profile)], state)
    assert res.returncode == 0, res.stdout + res.stderr
    assert res.stdout.count("[ok]") == CHECKS and "[FAIL]" not in res.stdout
    assert "Traceback" not in res.stderr


def test_install_service_refuses_bad_input_in_one_line(root: Path, tmp_path: Path) -> None:
    work = root.parent / "work"
    for argv, fragment in (
        (["--root", str(tmp_path / "nope")], "is not a folder"),
        (["--root", str(tmp_path), "--profile", "shipped:app/no-such.yaml"], "no-such.yaml"),
        (["--root", str(tmp_path)], "is not inside --root"),  # this venv lives in another root
    ):
        res = _run([_companion(root), "install-service", *argv], work)
        lines = res.stderr.strip().splitlines()
        assert res.returncode == 2 and len(lines) == 1 and fragment in lines[0], res.stderr
    assert list(tmp_path.iterdir()) == []  # nothing half-written
