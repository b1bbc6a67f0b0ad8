"""Peers measured in the same run: tyssue's gradient at N = 1600 cells against our forces.

tyssue (PyPI ``tyssue``) declares no dependencies, so it lives in its own virtual environment
``benchmarks/.venv-tyssue``, created on demand (``--peers``).  Which tyssue: 1.1.0, the newest,
is published only as an sdist whose C++ extension does not build here; 0.8.0 is the newest
pure-Python wheel, and it still uses ``np.float`` (removed in numpy 1.24), so it needs
numpy < 1.24 and therefore Python <= 3.11 (see :data:`PACKAGES`).  The venv is made from
the first ``python3.11`` / ``python3.10`` / ``python3`` that is old enough; without one, or
without the venv, the measurement is skipped with a message.  Our own plain reference path
is measured in :mod:`benchmarks.engine`.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from .common import median_time

VENV = Path(__file__).resolve().parent / ".venv-tyssue"
# tyssue imports skimage and quantities; the upper bounds keep the stack numpy-1.23 compatible
PACKAGES = ["tyssue==0.8.0", "numpy<1.24", "pandas<2", "scipy<1.12", "numba<0.59", "matplotlib<3.9",
            "scikit-image<0.23", "quantities"]
PYTHONS = ("python3.11", "python3.10", "python3")


# Runs inside the tyssue venv: a planar periodic-free hexagonal sheet of ~n cells, the
# planar vertex model's gradient timed by the median of repeats.
_SCRIPT = r"""
import json, sys, time, warnings
warnings.filterwarnings("ignore")
import numpy as np
from tyssue import Sheet, PlanarGeometry
from tyssue.dynamics.planar_vertex_model import PlanarModel
n = int(sys.argv[1])
side = int(round(n ** 0.5))
sheet = Sheet.planar_sheet_2d("bench", side, side, 1.0, 1.0, noise=0.1)
sheet.sanitize(trim_borders=True, order_edges=True)
PlanarGeometry.update_all(sheet)
sheet.update_specs(PlanarModel.specs, reset=True)
PlanarModel.compute_gradient(sheet)
ts = []
for r in range(7):
    t0 = time.perf_counter()
    for _ in range(3):
        PlanarModel.compute_gradient(sheet)
    ts.append((time.perf_counter() - t0) / 3)
ts.sort()
import tyssue
print(json.dumps({"n_cells": int(sheet.Nf), "n_vertices": int(sheet.Nv), "gradient_s": ts[len(ts) // 2],
                  "version": getattr(tyssue, "__version__", "?")}))
"""


def python():
    return VENV / "bin" / "python"


def base_python():
    """An interpreter old enough for numpy < 1.24 (Python <= 3.11), or None."""
    for name in PYTHONS:
        exe = shutil.which(name)
        if exe is None:
            continue
        r = subprocess.run([exe, "-c", "import sys; print(sys.version_info[:2] <= (3, 11))"], capture_output=True,
                           text=True, env={**os.environ, "PYENV_VERSION": os.environ.get("PYENV_VERSION", "system")})
        if r.returncode == 0 and r.stdout.strip() == "True":
            return exe
    return None


def ensure_venv(verbose=True):
    """Create benchmarks/.venv-tyssue with tyssue installed (once); returns True if usable."""
    if python().exists() and _has_tyssue():
        return True
    exe = base_python()
    if exe is None:
        if verbose:
            print(f"  peers: no Python <= 3.11 found ({', '.join(PYTHONS)}); tyssue 0.8.0 needs numpy < 1.24")
        return False
    if verbose:
        print(f"  creating {VENV} with {exe} and installing {' '.join(PACKAGES)} ...", flush=True)
    r = subprocess.run([exe, "-m", "venv", "--clear", str(VENV)], capture_output=True, text=True)
    if r.returncode == 0:
        r = subprocess.run([str(python()), "-m", "pip", "install", "-q", *PACKAGES], capture_output=True, text=True)
    if r.returncode != 0 and verbose:
        print("  venv or pip install failed:", r.stderr[-500:])
    return _has_tyssue()


def _has_tyssue():
    """The pinned tyssue imports, generation included (1.1.0 without its extension does not)."""
    want = PACKAGES[0].split("==")[1]
    check = f"import tyssue, tyssue.generation; assert tyssue.__version__ == {want!r}"
    r = subprocess.run([str(python()), "-c", check], capture_output=True)
    return r.returncode == 0


def our_forces_time(n_cells):
    import vmenv

    t = vmenv.generate.periodic_voronoi(n_cells, seed=1, lloyd=1)
    d = t.dynamics()
    x = np.array(t.vertices)
    out = np.empty_like(x)
    return median_time(lambda: d.raw_forces(x, out)), t.n_vertices


def run(quick=False, install=False, n_cells=1600):
    """{"tyssue_gradient_s", "ours_forces_s", "ratio", ...} or {"skipped": reason}."""
    if install:
        ensure_venv()
    if not python().exists() or not _has_tyssue():
        msg = f"tyssue not installed in {VENV}; run python -m benchmarks --peers to create it"
        print("  peers: skipped:", msg)
        return {"skipped": msg}
    r = subprocess.run([str(python()), "-c", _SCRIPT, str(n_cells)], capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        msg = "tyssue script failed: " + r.stderr.strip()[-400:]
        print("  peers:", msg)
        return {"skipped": msg}
    ty = json.loads(r.stdout.strip().splitlines()[-1])
    ours, nv = our_forces_time(n_cells)
    res = {
        "tyssue": ty,
        "ours_forces_s": ours,
        "ours_n_vertices": nv,
        "ours_ns_per_vertex": 1e9 * ours / nv,
        "tyssue_ns_per_vertex": 1e9 * ty["gradient_s"] / ty["n_vertices"],
        "ratio_tyssue_over_ours": ty["gradient_s"] / ours,
    }
    print(f"  peers: tyssue {ty['gradient_s'] * 1e3:.2f} ms/gradient ({ty['n_cells']} cells), ours "
          f"{ours * 1e6:.1f} us/forces ({n_cells} cells): ratio {res['ratio_tyssue_over_ours']:.0f}x")
    return res


if __name__ == "__main__":
    print(run(install="--install" in sys.argv))
