"""Where the shipped configuration (missions, profiles, gains, DBC files) lives.

In a source checkout (editable install or tests) it is the repository's ``config/``; an
installed wheel carries the same tree as package data in ``companion/config/`` (pyproject:
``config/`` is installed as ``companion.config``). Profiles name shipped files as
``shipped:RELATIVE/PATH`` (e.g. ``include: [shipped:vehicle.yaml]``), which resolves the same
from any install, instead of an absolute path such as ``/opt/companion/config/...``.
"""

from __future__ import annotations

from pathlib import Path

SHIPPED_PREFIX = "shipped:"

_PACKAGE = Path(__file__).resolve().parents[1]  # .../companion


def config_dir() -> Path:
    """The shipped ``config/`` tree: ``companion/config`` of a wheel, else the checkout's."""
    installed = _PACKAGE / "config"
    if installed.is_dir():
        return installed
    return _PACKAGE.parent / "config"


def systemd_dir() -> Path:
    """The shipped systemd files (unit, sysusers, tmpfiles): ``companion/systemd`` of a
    wheel, else the checkout's ``systemd/``."""
    installed = _PACKAGE / "systemd"
    if installed.is_dir():
        return installed
    return _PACKAGE.parent / "systemd"


def resolve_include(name: str, including_file: Path) -> Path:
    """Path of an ``include:`` entry of ``including_file``.

    ``shipped:REL`` names a file of the shipped configuration (:func:`config_dir`); any other
    name is a path, relative to the including file's folder unless absolute. The path is not
    checked here: the loader reports one that cannot be read, naming it.
    """
    if name.startswith(SHIPPED_PREFIX):
        return config_dir() / name[len(SHIPPED_PREFIX):].lstrip("/")
    return including_file.parent / name
