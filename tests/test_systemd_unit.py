"""systemd/companion.service: hardening score and a clean `systemd-analyze verify`.

`systemd-analyze verify` resolves ExecStart= on the machine it runs on, where
/opt/companion/.venv/bin/companion does not exist. So the unit is verified inside a
temporary root (`--root=`) that holds the host's unit tree (for sysinit.target & co), the
unit in /etc/systemd/system and an executable stand-in at the ExecStart path: the verify
then checks the real file, with the real ExecStart path, and nothing is ignored.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from companion.runtime.sd_notify import Notifier

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "systemd" / "companion.service"
MAX_EXPOSURE = 2.5

ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(
    ANALYZE is None, reason="systemd-analyze not installed (apt-get install systemd) - unit not checked"
)

# Where the host keeps its unit tree; the first that exists is copied into the fake root.
_UNIT_TREES = [Path("/usr/lib/systemd/system"), Path("/lib/systemd/system")]


def _unit_settings() -> dict[str, list[str]]:
    """Key -> values in file order (systemd allows repeated keys, configparser does not)."""
    settings: dict[str, list[str]] = {}
    for raw in UNIT.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";", "[")):
            continue
        key, _, value = line.partition("=")
        settings.setdefault(key.strip(), []).append(value.strip())
    return settings


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    assert ANALYZE is not None
    return subprocess.run([ANALYZE, *args], capture_output=True, text=True, timeout=120, check=False)


def _fake_root(tmp_path: Path, unit_text: str, *, with_exec: bool = True) -> Path:
    tree = next((p for p in _UNIT_TREES if (p / "sysinit.target").exists()), None)
    if tree is None:
        pytest.skip("no systemd unit tree (sysinit.target) on this machine to verify against")
    root = tmp_path / "root"
    shutil.copytree(tree, root / "usr/lib/systemd/system", symlinks=True)
    (root / "etc/systemd/system").mkdir(parents=True)
    (root / "etc/systemd/system/companion.service").write_text(unit_text)
    exec_start = _unit_settings()["ExecStart"][0].split()[0]
    if with_exec:
        stub = root / exec_start.lstrip("/")
        stub.parent.mkdir(parents=True)
        stub.write_text("#!/bin/sh\nexit 0\n")
        stub.chmod(0o755)
    return root


def _verify(root: Path) -> subprocess.CompletedProcess[str]:
    return _run("verify", f"--root={root}", "companion.service")


@needs_analyze
def test_security_exposure_at_most_2_5() -> None:
    result = _run("security", "--offline=yes", "--no-pager", str(UNIT))
    match = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", result.stdout)
    assert match, f"no exposure line in output:\n{result.stdout}\n{result.stderr}"
    exposure = float(match.group(1))
    assert exposure <= MAX_EXPOSURE, f"exposure {exposure} > {MAX_EXPOSURE}:\n{result.stdout}"
    # The offline analysis also reports problems with the file itself on stderr.
    assert result.stderr.strip() == "", result.stderr


@needs_analyze
def test_verify_is_clean(tmp_path: Path) -> None:
    result = _verify(_fake_root(tmp_path, UNIT.read_text()))
    output = (result.stdout + result.stderr).strip()
    assert result.returncode == 0 and output == "", f"rc={result.returncode}\n{output}"


@needs_analyze
def test_verify_harness_catches_mistakes(tmp_path: Path) -> None:
    """The temporary root makes verify meaningful: it still sees bad keys and a missing binary."""
    broken = UNIT.read_text().replace("UMask=0027", "UMask=0027\nWatchdogSecs=2s\nCPUSchedulingPriority=500")
    result = _verify(_fake_root(tmp_path / "typo", broken))
    output = result.stdout + result.stderr
    assert "Unknown key 'WatchdogSecs'" in output
    assert "out of range" in output

    result = _verify(_fake_root(tmp_path / "noexec", UNIT.read_text(), with_exec=False))
    assert result.returncode != 0
    assert "is not executable" in result.stdout + result.stderr


def test_unit_matches_the_app_contract() -> None:
    """The settings the app and docs/onboard.md rely on."""
    s = _unit_settings()
    assert s["Type"] == ["notify"] and s["NotifyAccess"] == ["main"]
    assert s["ExecStart"] == ["/opt/companion/.venv/bin/companion run --profile /etc/companion/profile.yaml"]
    assert s["Restart"] == ["on-failure"] and s["KillSignal"] == ["SIGTERM"]
    assert s["User"] == ["companion"] and s["SupplementaryGroups"] == ["dialout"]
    assert s["WatchdogSec"] == ["2s"]
    # What the app's control loop would derive from it (systemd passes WATCHDOG_USEC).
    notifier = Notifier("/run/systemd/notify", watchdog_usec=2_000_000)
    assert notifier.watchdog_interval_s == pytest.approx(1.0)
    # only what the app uses: sd_notify/journal, UDP to mavlink-router on 127.0.0.1, SocketCAN
    assert sorted(s["RestrictAddressFamilies"][0].split()) == ["AF_CAN", "AF_INET", "AF_UNIX"]
    assert s["IPAddressDeny"] == ["any"] and s["IPAddressAllow"] == ["localhost"]
    assert s["CPUSchedulingPolicy"] == ["fifo"] and s["RestrictRealtime"] == ["yes"]


# Peak RSS of a whole simulated mission, `/usr/bin/time -v companion --sim --speed inf`
# (Maximum resident set size: 66,492 kB), and the most the flight log's bounded queues hold
# while the disk fails (60,000 records per topic, about 100 MB for the app's topics).
MEASURED_PEAK_MB = 66.5
LOG_QUEUES_MB = 100.0


def _bytes(size: str) -> int:
    units = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30}
    return int(size[:-1]) * units[size[-1]] if size[-1] in units else int(size)


def test_memory_is_capped_with_margin() -> None:
    """MemoryMax= is set (OOMScoreAdjust=-900 alone would let a leak take the Pi), at least
    twice what the app was measured to need, and no lower than what it may mlock."""
    s = _unit_settings()
    assert s["OOMScoreAdjust"] == ["-900"]
    cap = _bytes(s["MemoryMax"][0])
    assert cap >= 2 * (MEASURED_PEAK_MB + LOG_QUEUES_MB) * (1 << 20)
    assert cap <= 1 << 30  # a cap, not a formality, on a Pi with 1-8 GiB
    assert _bytes(s["LimitMEMLOCK"][0]) <= cap
