"""Package discovery for the wheel (the metadata is in pyproject.toml).

The repository keeps drivers/, sim/ and config/ at the top level, but installs them inside the
`companion` import package (companion.drivers, companion.sim, companion.config) so that no
generic top-level name such as `sim` or `drivers` shadows another installed package. A
pyproject `packages.find` cannot give found packages a prefix, hence this file: every package
under each folder is found (new subpackages need no edit here), and config/ and systemd/ (YAML, DBC
and unit files, no Python) are installed as package data.
"""

from setuptools import find_namespace_packages, find_packages, setup

ROOTS = {"companion": "companion", "companion.drivers": "drivers", "companion.sim": "sim"}
# folders of data files (no Python), installed as packages of data
DATA_ROOTS = {"companion.config": "config", "companion.systemd": "systemd"}
DATA_FILES = ["*.yaml", "*.dbc", "*.md", "*.service", "*.sysusers", "*.tmpfiles", "*.conf", "*.network"]

packages: list[str] = []
package_dir: dict[str, str] = {}
for name, folder in ROOTS.items():
    package_dir[name] = folder
    packages.append(name)
    packages += [f"{name}.{sub}" for sub in find_packages(where=folder)]
data_packages: list[str] = []
for name, folder in DATA_ROOTS.items():
    package_dir[name] = folder
    data_packages.append(name)
    data_packages += [f"{name}.{sub}" for sub in find_namespace_packages(where=folder)]
packages = sorted(set(packages + data_packages))

setup(
    packages=packages,
    package_dir=package_dir,
    package_data={
        "companion": ["py.typed"],
        **{p: DATA_FILES for p in data_packages},
    },
)
