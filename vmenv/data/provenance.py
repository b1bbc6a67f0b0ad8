"""Where a result came from: the one provenance record of every report the project writes.

:func:`provenance` gives the package version, the git commit (when the package is a file of a
git checkout), the Python, the machine and the versions of the numerical libraries, so that a
``report.json`` (``vmenv demo``, ``vmenv degeneracy``, ``vmcal demo``) or a trajectory's
attributes (``vmenv run``) say which code on which machine produced them.  Nothing here imports
numba or the kernels: versions come from the installed distributions' metadata.
"""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path

from .._version import __version__

__all__ = ["provenance", "git_commit", "netcdf_attributes"]

GIT_TIMEOUT = 5.0  # seconds; a hung git (network file system, lock) gives None, not a hung report
_PACKAGE_FILE = Path(__file__).resolve().parents[1] / "__init__.py"
DEFAULT_PACKAGES = ("numpy", "numba", "scipy")


def _git(*args, cwd):
    try:
        proc = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=GIT_TIMEOUT,
                              check=False)
    except (OSError, subprocess.SubprocessError):  # no git, or it hung
        return None
    return proc.stdout.strip() if proc.returncode == 0 else None


def git_commit() -> dict:
    """``{"commit": sha or None, "dirty": bool or None}`` of the checkout holding vmenv's own files.

    None when vmenv is not a tracked file of a git work tree (an installed wheel, or a virtual
    environment that merely sits inside some other repository), or when git is missing or slow.
    """
    cwd = _PACKAGE_FILE.parent
    if _git("ls-files", "--error-unmatch", _PACKAGE_FILE.name, cwd=cwd) is None:
        return {"commit": None, "dirty": None}
    commit = _git("rev-parse", "HEAD", cwd=cwd)
    status = _git("status", "--porcelain", "--untracked-files=no", cwd=cwd) if commit else None
    return {"commit": commit, "dirty": None if status is None else bool(status)}


def _version_of(name):
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def provenance(packages=()) -> dict:
    """The provenance record of a report (a JSON-ready dict of strings, numbers and None).

    Parameters
    ----------
    packages : iterable of str
        Distributions whose versions are recorded besides numpy, numba and scipy (for
        example ``("emcee", "arviz")`` in a calibration report).
    """
    git = git_commit()
    return {
        "vmenv_version": __version__,
        "git_commit": git["commit"],
        "git_dirty": git["dirty"],
        "python": platform.python_version(),
        "implementation": platform.python_implementation(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "packages": {name: _version_of(name) for name in dict.fromkeys((*DEFAULT_PACKAGES, *packages))},
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


def _attribute(value):
    """A netCDF attribute value: integers stay, None is "" (netCDF has no null), the rest text."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(value).lower()
    return value if isinstance(value, int) else str(value)


def netcdf_attributes(record=None) -> dict:
    """A provenance record as flat netCDF attributes ``provenance_*`` (package versions as
    ``provenance_NAME_version``)."""
    record = provenance() if record is None else record
    flat = {}
    for key, value in record.items():
        if isinstance(value, dict):
            flat.update({f"provenance_{name}_version": _attribute(v) for name, v in value.items()})
        elif key != "vmenv_version":  # a trajectory has its own vmenv_version attribute
            flat[f"provenance_{key}"] = _attribute(value)
    return flat
