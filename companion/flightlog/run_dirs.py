"""Run folders: every flight and study in its own folder, nothing overwritten silently.

Without ``--out`` a run gets a new folder ``BASE/<UTC time>/`` (e.g.
``runs/app/2026-12-16T17-30-05Z/``; ``-2``, ``-3`` ... if that second is taken) and
``BASE/latest`` is a symbolic link to it. An explicit ``--out DIR`` is used as given, but
never shared: the run holds an exclusive lock on ``DIR/.lock`` for its whole duration (a
second run on the same folder refuses at once), and a folder that already holds a finished
run (its ``summary.json`` or flight log) is refused too. summary.json is written atomically
(a temporary file in the same folder, fsync, rename), so a reader or a full disk never
leaves a half-written one.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import errno
import fcntl
import json
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

LATEST = "latest"
LOCK = ".lock"


class RunDirError(Exception):
    """The run folder cannot be used (one line naming the folder; the CLI exits with 2)."""


def utc_stamp(now: dt.datetime | None = None) -> str:
    """``2026-12-16T17-30-05Z``: sortable, no ``:`` (which some file systems refuse)."""
    now = now or dt.datetime.now(dt.UTC)
    return now.astimezone(dt.UTC).strftime("%Y-%m-%dT%H-%M-%SZ")


def new_run_dir(base: Path, now: dt.datetime | None = None) -> Path:
    """Create a new folder ``base/<UTC time>[-N]`` (exclusively) and point ``base/latest`` at it."""
    try:
        base.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RunDirError(f"{base}: cannot create the runs folder: {err.strerror or err}") from err
    stamp = utc_stamp(now)
    for n in range(1, 1000):
        path = base / (stamp if n == 1 else f"{stamp}-{n}")
        try:
            path.mkdir()
        except FileExistsError:
            continue
        except OSError as err:
            raise RunDirError(f"{path}: cannot create the run folder: {err.strerror or err}") from err
        _point_latest(base, path.name)
        return path
    raise RunDirError(f"{base}: 999 runs in the same second")


def _point_latest(base: Path, name: str) -> None:
    """``base/latest`` -> ``name``, replaced atomically (a symlink renamed over the old one)."""
    link = base / LATEST
    if link.exists() and not link.is_symlink():
        return  # someone's own file or folder called "latest": leave it alone
    tmp = base / f".{LATEST}.{os.getpid()}"
    with contextlib.suppress(OSError):
        tmp.unlink()
    try:
        tmp.symlink_to(name, target_is_directory=True)
        tmp.replace(link)
    except OSError:  # a file system without symlinks: the runs are still there, by time
        with contextlib.suppress(OSError):
            tmp.unlink()


@contextlib.contextmanager
def claim_run_dir(
    out: Path | None, base: Path, finished_markers: Iterable[str] = ("summary.json",)
) -> Iterator[Path]:
    """The folder of one run, locked for the duration of the ``with`` block.

    :param out: explicit ``--out`` folder, or None for a new ``base/<UTC time>/`` folder.
    :param base: the runs folder (``app.log_dir``, ``runs/SCENARIO``) when ``out`` is None.
    :param finished_markers: files whose presence means ``out`` holds a finished run.
    :raises RunDirError: ``out`` is a file, cannot be created, is locked by another run or
        holds a finished run.
    """
    if out is None:
        path = new_run_dir(base)
    else:
        path = Path(out)
        if path.exists() and not path.is_dir():
            raise RunDirError(f"--out: '{path}' exists and is not a folder")
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise RunDirError(f"--out: cannot create the run folder '{path}': {err.strerror or err}") from err
    try:
        fd = os.open(path / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as err:
        raise RunDirError(f"{path}: cannot write in the run folder: {err.strerror or err}") from err
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise RunDirError(
                    f"--out: '{path}' is in use by another run (locked); choose another folder"
                ) from err
            raise RunDirError(f"{path}: cannot lock the run folder: {err.strerror or err}") from err
        done = [m for m in finished_markers if (path / m).exists()]
        if done:
            raise RunDirError(
                f"--out: '{path}' holds a finished run ({done[0]}); choose another folder or remove it"
            )
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield path
    finally:
        os.close(fd)  # releases the lock; the (empty-pid) file stays, harmless


def discard_if_unused(path: Path, base: Path) -> None:
    """Remove a run folder that holds nothing but its lock (a run refused for bad input
    after the folder was claimed), and ``base/latest`` if it points there."""
    try:
        if {p.name for p in path.iterdir()} - {LOCK}:
            return
        (path / LOCK).unlink(missing_ok=True)
        path.rmdir()
        link = base / LATEST
        if link.is_symlink() and not link.exists():
            link.unlink()
    except OSError:
        return


def write_json_atomic(path: Path, data: Any) -> None:
    """Write ``data`` as JSON to ``path`` via a temporary file + fsync + rename.

    :raises OSError: the temporary file cannot be written (``path`` is then untouched).
    """
    text = json.dumps(data, indent=2) + "\n"
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
