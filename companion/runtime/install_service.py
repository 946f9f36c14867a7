"""``companion install-service``: from an installed wheel to the files of the systemd service.

Writes, under ``--root`` (default ``/``; a staging root for images and for the test):

    etc/systemd/system/companion.service   the shipped unit, ExecStart= this install's `companion`
    etc/sysusers.d/companion.conf          the `companion` system user (systemd-sysusers)
    etc/tmpfiles.d/companion.conf          ageing of /var/log/companion (systemd-tmpfiles)
    etc/companion/profile.yaml             the shipped onboard example (or --profile), mode 0640

The unit, sysusers and tmpfiles files are the package's own and are replaced (they carry no
local settings); an existing ``profile.yaml`` is the operator's and is kept (``--force``
replaces it). ``/etc/companion`` and the profile are group-owned by ``--group`` (default
``companion``) when that group exists, so only root and the service read the profile (it may
hold a signing key). Nothing is started: the printed next steps (systemd-sysusers,
daemon-reload, enable) are the operator's, as in docs/onboard.md.
"""

from __future__ import annotations

import contextlib
import grp
import os
import sys
from pathlib import Path

from companion.profiles.shipped import SHIPPED_PREFIX, config_dir, systemd_dir

UNIT_NAME = "companion.service"
PROFILE = Path("etc/companion/profile.yaml")
DEFAULT_PROFILE = f"{SHIPPED_PREFIX}app/onboard-example.yaml"


class InstallError(Exception):
    """One line naming the file; the CLI exits with 2."""


def _exec_path(root: Path, exec_path: Path | None) -> str:
    """The ExecStart= binary as the installed system sees it (root-relative)."""
    # this interpreter's `companion` script: the venv's bin/, not resolved (a venv's python
    # is a symlink to the base interpreter)
    path = exec_path or Path(sys.executable).parent / "companion"
    path = Path(os.path.abspath(path))
    if not path.is_file():
        raise InstallError(f"--exec: '{path}' is not a file (the installed `companion` script)")
    if root != Path("/"):
        try:
            return "/" + str(path.relative_to(root))
        except ValueError as err:
            raise InstallError(
                f"--exec: '{path}' is not inside --root '{root}' (install the venv into the root, "
                "or give --exec)"
            ) from err
    return str(path)


def unit_text(exec_start: str) -> str:
    """The shipped unit with ``ExecStart=`` pointing at ``exec_start``."""
    lines = []
    for line in (systemd_dir() / UNIT_NAME).read_text().splitlines():
        if line.startswith("ExecStart="):
            line = f"ExecStart={exec_start} run --profile /{PROFILE}"
        lines.append(line)
    return "\n".join(lines) + "\n"


def _write(path: Path, text: str, mode: int) -> None:
    """Write via a temporary file + rename (never a half-written unit or profile)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.chmod(mode)
    tmp.replace(path)


def _profile_source(name: str) -> Path:
    path = config_dir() / name[len(SHIPPED_PREFIX):] if name.startswith(SHIPPED_PREFIX) else Path(name)
    if not path.is_file():
        raise InstallError(f"--profile: '{name}' is not a file ({path})")
    return path


def install(
    root: Path,
    profile: str = DEFAULT_PROFILE,
    exec_path: Path | None = None,
    group: str = "companion",
    force: bool = False,
) -> list[str]:
    """Write the service files under ``root``; returns one line per file, what was done."""
    root = Path(os.path.abspath(root))
    if not root.is_dir():
        raise InstallError(f"--root: '{root}' is not a folder")
    src = _profile_source(profile)
    exec_start = _exec_path(root, exec_path)
    sd = systemd_dir()
    done: list[str] = []
    try:
        unit = root / "etc/systemd/system" / UNIT_NAME
        _write(unit, unit_text(exec_start), 0o644)
        done.append(f"wrote {unit} (ExecStart={exec_start})")
        for name, dest in (("companion.sysusers", "etc/sysusers.d/companion.conf"),
                           ("companion.tmpfiles", "etc/tmpfiles.d/companion.conf")):
            _write(root / dest, (sd / name).read_text(), 0o644)
            done.append(f"wrote {root / dest}")
        conf = root / PROFILE
        conf.parent.mkdir(parents=True, exist_ok=True)
        conf.parent.chmod(0o750)
        gid = None
        with contextlib.suppress(KeyError):
            gid = grp.getgrnam(group).gr_gid
        if conf.exists() and not force:
            done.append(f"kept {conf} (exists; --force replaces it)")
        else:
            _write(conf, src.read_text(), 0o640)
            done.append(f"wrote {conf} from {src.name}")
        if gid is not None and os.geteuid() == 0:
            os.chown(conf.parent, 0, gid)
            os.chown(conf, 0, gid)
        elif gid is None:
            done.append(f"note: group '{group}' does not exist yet: after systemd-sysusers run "
                        f"`chgrp {group} /{PROFILE.parent} /{PROFILE}`")
    except OSError as err:
        raise InstallError(f"{err.filename or root}: {err.strerror or err}") from err
    return done


def main(root: Path, profile: str, exec_path: Path | None, group: str, force: bool) -> int:
    try:
        lines = install(root, profile, exec_path, group, force)
    except InstallError as err:
        print(f"companion: error: {err}", file=sys.stderr)
        return 2
    for line in lines:
        print(line)
    if Path(os.path.abspath(root)) == Path("/"):
        print("next: sudo systemd-sysusers && sudo systemctl daemon-reload && "
              f"sudoedit /{PROFILE} && sudo -u companion companion check --profile /{PROFILE} && "
              "sudo systemctl enable --now companion")
    return 0
