"""Peers measured in the same run: tyssue's gradient at N = 1600 cells against our forces, and
(:func:`same_tissue`) tyssue and ``relax`` side by side on the same tissue, per evaluation and
per whole relaxation.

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
import time
from pathlib import Path

import numpy as np

from .common import median_time

VENV = Path(__file__).resolve().parent / ".venv-tyssue"
# tyssue imports skimage and quantities; the upper bounds keep the stack numpy-1.23 compatible
PACKAGES = ["tyssue==0.8.0", "numpy<1.24", "pandas<2", "scipy<1.12", "numba<0.59", "matplotlib<3.9",
            "scikit-image<0.23", "quantities"]
PYTHONS = ("python3.11", "python3.10", "python3")


_PRUNE = r"""
def pruned(sheet):
    # planar_sheet_2d with noise leaves faces from the Voronoi's far side (one of area ~600 cells,
    # and slivers) that no tissue has and no relaxation can fix; drop them as a modeller would,
    # so that both engines relax a sheet with a minimum
    for _ in range(10):
        PlanarGeometry.update_all(sheet)
        a = sheet.face_df.area
        bad = a.index[(a > 3 * a.median()) | (a < 0.2 * a.median())]
        if len(bad) == 0:
            return sheet
        sheet.remove(sheet.edge_df.index[sheet.edge_df.face.isin(bad)])
        sheet.sanitize(trim_borders=True, order_edges=True)
    raise RuntimeError("tyssue sheet still has degenerate faces after 10 prunings")
"""

# the sheet loses ~13 % of its faces to the pruning: a side of sqrt(n / 0.87) gives ~n cells
_SIDE = "side = int(round((n / 0.87) ** 0.5))"

# Runs inside the tyssue venv: a planar periodic-free hexagonal sheet of ~n cells, the
# planar vertex model's gradient timed by the median of repeats.
_SCRIPT = r"""
import json, sys, time, warnings
warnings.filterwarnings("ignore")
import numpy as np
from tyssue import Sheet, PlanarGeometry
from tyssue.dynamics.planar_vertex_model import PlanarModel
@PRUNE@
n = int(sys.argv[1])
@SIDE@
np.random.seed(3)
sheet = Sheet.planar_sheet_2d("bench", side, side, 1.0, 1.0, noise=0.1)
sheet.sanitize(trim_borders=True, order_edges=True)
sheet = pruned(sheet)
sheet.update_specs(PlanarModel.specs, reset=True)
PlanarModel.compute_gradient(sheet)
ts, cs = [], []
for r in range(7):
    t0, c0 = time.perf_counter(), time.thread_time()
    for _ in range(3):
        PlanarModel.compute_gradient(sheet)
    ts.append((time.perf_counter() - t0) / 3)
    cs.append((time.thread_time() - c0) / 3)
import tyssue
print(json.dumps({"n_cells": int(sheet.Nf), "n_vertices": int(sheet.Nv), "gradient_s": sorted(ts)[3],
                  "gradient_cpu_s": sorted(cs)[3], "version": getattr(tyssue, "__version__", "?")}))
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
    wall = median_time(lambda: d.raw_forces(x, out))
    return wall, median_time(lambda: d.raw_forces(x, out), clock=time.thread_time), t.n_vertices


# Runs inside the tyssue venv: tyssue's own noisy planar sheet (free border) with a model of
# exactly our energy (PerimeterElasticity + FaceAreaElasticity: K_A/2 (A-A0)^2 + K_L/2 (L-L0)^2),
# exported (vertices, each face's ordered vertices) so the engine builds the same tissue; timed
# per evaluation (what QSSolver pays: geometry, energy, gradient) and relaxed by QSSolver
# (scipy L-BFGS-B) with its default settings and with tight ones.
_SAME_TISSUE_SCRIPT = r"""
import json, sys, time, warnings
warnings.filterwarnings("ignore")
import numpy as np
from tyssue import Sheet, PlanarGeometry
from tyssue.dynamics import effectors, model_factory
from tyssue.solvers.quasistatic import QSSolver
model = model_factory([effectors.PerimeterElasticity, effectors.FaceAreaElasticity])
@PRUNE@
n, p0, NOISE = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
@SIDE@
def build():
    np.random.seed(3)
    sheet = Sheet.planar_sheet_2d("same", side, side, 1.0, 1.0, noise=NOISE)
    sheet.sanitize(trim_borders=True, order_edges=True)
    sheet = pruned(sheet)
    sheet.update_specs(model.specs, reset=True)
    a0 = float(sheet.face_df.area.mean())
    sheet.face_df["prefered_area"] = a0
    sheet.face_df["area_elasticity"] = 1.0
    sheet.face_df["perimeter_elasticity"] = 1.0
    sheet.face_df["prefered_perimeter"] = p0 * a0 ** 0.5
    PlanarGeometry.update_all(sheet)
    return sheet
sheet = build()
def loop(f):
    # each face's vertices in boundary order, walked from its edges (a removal leaves some
    # faces' edge rows out of order, which sanitize does not always restore)
    e = sheet.edge_df[sheet.edge_df.face == f]
    nxt = dict(zip(e.srce.tolist(), e.trgt.tolist()))
    v = [e.srce.iloc[0]]
    while len(v) < len(nxt) and nxt[v[-1]] != v[0]:
        v.append(nxt[v[-1]])
    return v
faces = [loop(f) for f in sheet.face_df.index]
vidx = {v: k for k, v in enumerate(sheet.vert_df.index)}
export = {"vertices": sheet.vert_df[["x", "y"]].values.tolist(), "faces": [[vidx[v] for v in f] for f in faces],
          "A0": sheet.face_df.prefered_area.tolist(), "L0": sheet.face_df.prefered_perimeter.tolist(),
          "energy": float(model.compute_energy(sheet)),
          "gradient": model.compute_gradient(sheet).loc[sheet.vert_df.index, ["gx", "gy"]].values.tolist()}
def one_eval():
    PlanarGeometry.update_all(sheet)
    model.compute_energy(sheet)
    model.compute_gradient(sheet)
ts, cs = [], []
for r in range(5):
    t0, c0 = time.perf_counter(), time.thread_time()
    for _ in range(3):
        one_eval()
    ts.append((time.perf_counter() - t0) / 3)
    cs.append((time.thread_time() - c0) / 3)
# a force evaluation as ours is one: geometry and gradient, no energy
fs = []
for r in range(5):
    c0 = time.thread_time()
    for _ in range(3):
        PlanarGeometry.update_all(sheet)
        model.compute_gradient(sheet)
    fs.append((time.thread_time() - c0) / 3)
out = {"export": export, "eval_s": sorted(ts)[2], "eval_cpu_s": sorted(cs)[2], "force_cpu_s": sorted(fs)[2],
       "relax": {}}
for name, kw in (("default", {}), ("tight", {"options": {"gtol": 1e-8, "ftol": 0.0, "maxiter": 100000}})):
    sheet = build()
    t0, c0 = time.perf_counter(), time.thread_time()
    res = QSSolver().find_energy_min(sheet, PlanarGeometry, model, **kw)
    out["relax"][name] = {"seconds": time.perf_counter() - t0, "cpu_seconds": time.thread_time() - c0,
                          "nit": int(res.nit), "message": str(res.message),
                          "vertices": sheet.vert_df[["x", "y"]].values.tolist()}
print(json.dumps(out))
"""

_SCRIPT, _SAME_TISSUE_SCRIPT = (x.replace("@PRUNE@", _PRUNE).replace("@SIDE@", _SIDE)
                                 for x in (_SCRIPT, _SAME_TISSUE_SCRIPT))


def same_tissue(n_cells=1600, p0=3.6, noise=0.1):
    """tyssue and relax side by side on the same tissue (tyssue's noisy planar sheet, free
    border, imported into the engine): per evaluation (tyssue's geometry + energy + gradient
    against our forces) and per whole relaxation (QSSolver with its default and tight
    settings; relax, lbfgs and FIRE, to the max |F| tyssue reached, measured by our kernel).
    T1s off on both sides."""

    import vmenv

    r = subprocess.run([str(python()), "-c", _SAME_TISSUE_SCRIPT, str(n_cells), str(p0), str(noise)], capture_output=True,
                       text=True, timeout=3600)
    if r.returncode != 0:
        return {"skipped": "tyssue same-tissue script failed: " + r.stderr.strip()[-400:]}
    ty = json.loads(r.stdout.strip().splitlines()[-1])
    ex = ty["export"]
    cells = [f if _ccw(ex["vertices"], f) else f[::-1] for f in ex["faces"]]
    t = vmenv.Tissue(np.array(ex["vertices"]), cells, K_A=1.0, A0=np.array(ex["A0"]), K_L=1.0,
                     L0=np.array(ex["L0"]), border="free")
    same_energy = abs(vmenv.energy(t) - ex["energy"]) / abs(ex["energy"])
    same_gradient = float(np.max(np.abs(np.array(ex["gradient"]) + vmenv.forces(t))))
    d = t.dynamics()
    x = np.array(t.vertices)
    ours_eval = median_time(lambda: d.raw_forces(x))  # forces with validity flags, as relax evaluates
    ours_eval_cpu = median_time(lambda: d.raw_forces(x), clock=time.thread_time)
    vmenv.relax(vmenv.generate.hexagonal(4, 4), ftol=1e-3, method="lbfgs")  # compile the loop before timing
    res = {"n_cells": t.n_cells, "n_vertices": t.n_vertices, "energy_rel_diff": same_energy,
           "gradient_max_abs_diff": same_gradient, "tyssue_eval_s": ty["eval_s"], "ours_eval_s": ours_eval,
           "eval_ratio": ty["eval_s"] / ours_eval, "tyssue_eval_cpu_s": ty["eval_cpu_s"],
           "ours_eval_cpu_s": ours_eval_cpu, "eval_cpu_ratio": ty["eval_cpu_s"] / ours_eval_cpu,
           "tyssue_force_cpu_s": ty["force_cpu_s"], "force_cpu_ratio": ty["force_cpu_s"] / ours_eval_cpu, "relax": {}}
    print(f"  same tissue ({t.n_cells} cells, tyssue's sheet, free border): energies agree to {same_energy:.1e} "
          f"(relative), tyssue's gradient = -our forces to {same_gradient:.1e}; per evaluation tyssue "
          f"{ty['eval_s'] * 1e3:.2f} ms vs ours {ours_eval * 1e6:.1f} us: {res['eval_ratio']:.0f}x "
          f"(CPU time {ty['eval_cpu_s'] * 1e3:.2f} ms vs {ours_eval_cpu * 1e6:.1f} us: {res['eval_cpu_ratio']:.0f}x); per "
          f"force evaluation (tyssue's geometry + gradient, no energy) {ty['force_cpu_s'] * 1e3:.2f} ms CPU time: "
          f"{res['force_cpu_ratio']:.0f}x",
          flush=True)
    for name, rel in ty["relax"].items():
        # tyssue's QSSolver has no validity check: its result may hold inverted cells, so it is
        # evaluated without building a Tissue (which would refuse it), and they are counted
        fmax = float(np.max(np.linalg.norm(d.raw_forces(np.array(rel["vertices"])), axis=1)))
        n_invalid = int(d.bad_cells().size)  # inverted and self-intersecting cells, a crossing border
        row = {"tyssue_s": rel["seconds"], "tyssue_cpu_s": rel["cpu_seconds"], "tyssue_nit": rel["nit"],
               "tyssue_max_force": fmax, "tyssue_message": rel["message"], "tyssue_invalid_cells": n_invalid}
        for method in ("lbfgs", "fire"):
            row.update(_timed_relax(t, method, max(fmax, 1e-12), rel))
        res["relax"][name] = row
        print(f"  relaxation, QSSolver {name}: tyssue {rel['seconds']:.2f} s ({rel['nit']} it, max|F| {fmax:.1e}, "
              f"{n_invalid} invalid cells; {rel['message']}) | relax to tyssue's max|F|, CPU time: "
              + " | ".join(f"{m} {row[m + '_cpu_s']:.3f} s ({row['tyssue_over_' + m + '_cpu']:.0f}x)"
                           + (f" [{row[m + '_error']}]" if m + "_error" in row else "") for m in ("lbfgs", "fire")),
              flush=True)
    row = _timed_relax(t, "lbfgs", 1e-8, ty["relax"]["tight"])
    res["relax"]["lbfgs_to_1e-8"] = row
    print(f"  relax lbfgs to max|F| 1e-8: {row['lbfgs_cpu_s']:.3f} s CPU time (tyssue's tight QSSolver / this: "
          f"{row['tyssue_over_lbfgs_cpu']:.0f}x)", flush=True)
    return res


def _timed_relax(t, method, ftol, tyssue_run):
    """relax(t) to ftol with T1s off, timed by wall and CPU time, against tyssue's run."""

    import vmenv

    t0, c0 = time.perf_counter(), time.process_time()
    row = {}
    try:
        rr = vmenv.relax(t, ftol=ftol, t1=False, method=method, max_iter=500_000, warn=False)
        row[f"{method}_max_force"], row[f"{method}_converged"] = rr.max_force, bool(rr.converged)
    except vmenv.SimulationError as err:  # reported, not hidden
        row[f"{method}_error"], row[f"{method}_max_force"] = str(err)[:200], None
    row[f"{method}_s"], row[f"{method}_cpu_s"] = time.perf_counter() - t0, time.process_time() - c0
    row[f"tyssue_over_{method}"] = tyssue_run["seconds"] / row[f"{method}_s"]
    row[f"tyssue_over_{method}_cpu"] = tyssue_run["cpu_seconds"] / row[f"{method}_cpu_s"]
    return row


def _ccw(vertices, face):
    p = np.asarray(vertices)[face]
    return float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])) > 0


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
    ours, ours_cpu, nv = our_forces_time(n_cells)
    # per vertex: the two tissues have about, not exactly, the same size
    res = {
        "tyssue": ty,
        "ours_forces_s": ours,
        "ours_forces_cpu_s": ours_cpu,
        "ours_n_vertices": nv,
        "ours_ns_per_vertex": 1e9 * ours / nv,
        "tyssue_ns_per_vertex": 1e9 * ty["gradient_s"] / ty["n_vertices"],
        "ratio_tyssue_over_ours": (ty["gradient_s"] / ty["n_vertices"]) / (ours / nv),
        "cpu_ratio_tyssue_over_ours": (ty["gradient_cpu_s"] / ty["n_vertices"]) / (ours_cpu / nv),
    }
    print(f"  peers: tyssue {ty['gradient_s'] * 1e3:.2f} ms/gradient ({ty['n_cells']} cells), ours "
          f"{ours * 1e6:.1f} us/forces ({n_cells} cells): per vertex {res['ratio_tyssue_over_ours']:.0f}x "
          f"(CPU time: {res['cpu_ratio_tyssue_over_ours']:.0f}x)")
    res["same_tissue"] = same_tissue(400 if quick else n_cells)
    return res


if __name__ == "__main__":
    print(run(install="--install" in sys.argv))
