"""tyssue side by side with the engine on issue 14's ordinary free patches: does it complete,
and are its final meshes valid by our validator?

The scenes are :func:`benchmarks.ordinary_scenes.patch_scene` (``voronoi_patch(80, lloyd=2)``,
line tension 0.5 on the border, p0 3.7 and 4.0, to t = 20), exported as they are (vertices,
each cell's vertices, K_A, A0, K_L, L0) into a tyssue 0.8.0 ``Sheet`` with a model of exactly
our energy: ``FaceAreaElasticity + PerimeterElasticity + LineTension`` (tyssue's line tension
is per half-edge and halved, so a border half-edge gets twice ours and an inner one 0).
tyssue integrates with its ``EulerSolver`` (the only time integrator it has: explicit Euler,
fixed ``dt``) and ``auto_reconnect=True`` (its rearrangements: vertex merging below
``threshold_length`` and stochastic detachment of 4-fold vertices, Finegan et al. 2019),
settings at tyssue's defaults, as a new user would run it.  tyssue 0.8.0 has no periodic
planar geometry, so the periodic kinds are not run, and no driven border, so neither is the
shear.  Each run has a wall-time budget; a run over it is reported as ``timeout``.

The final tyssue mesh is rebuilt as a :class:`vmenv.Tissue` and checked with our validator
(counter-clockwise simple cells, a simple border); the energy of the starting sheet is checked
against ours (same physics).  The engine's own runs of the same scenes are in
:mod:`benchmarks.ordinary_scenes`.

``python -m benchmarks.peers_ordinary [--seeds 3] [--dt 0.01] [--budget 600] [--threshold 0.02] [--t-end 20]`` (the tyssue venv
of :mod:`benchmarks.peers` must exist: ``python -m benchmarks --only peers --peers``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time

import numpy as np

from . import peers
from .ordinary_scenes import patch_scene

T_END = 20.0
P0S = (3.7, 4.0)

# Runs inside the tyssue venv: reads a scene (JSON on stdin), integrates it and prints the result.
_SCRIPT = r"""
import json, sys, time, warnings
warnings.filterwarnings("ignore")
import numpy as np, pandas as pd
from tyssue import Sheet, PlanarGeometry
from tyssue.dynamics import effectors, model_factory
from tyssue.solvers.viscous import EulerSolver
scene = json.loads(sys.stdin.read())
t_end, dt = scene["t_end"], scene["dt"]
model = model_factory([effectors.FaceAreaElasticity, effectors.PerimeterElasticity, effectors.LineTension])
rows = [(c[k], c[(k + 1) % len(c)], f) for f, c in enumerate(scene["cells"]) for k in range(len(c))]
edge_df = pd.DataFrame(rows, columns=["srce", "trgt", "face"])
vert_df = pd.DataFrame(np.array(scene["vertices"]), columns=["x", "y"])
face_df = pd.DataFrame(index=pd.RangeIndex(len(scene["cells"])))
for df, name in ((edge_df, "edge"), (vert_df, "vert"), (face_df, "face")):
    df.index.name = name
sheet = Sheet("ordinary", {"vert": vert_df, "edge": edge_df, "face": face_df}, coords=["x", "y"])
sheet.update_specs(model.specs, reset=True)
sheet.face_df["area_elasticity"] = scene["K_A"]
sheet.face_df["prefered_area"] = scene["A0"]
sheet.face_df["perimeter_elasticity"] = scene["K_L"]
sheet.face_df["prefered_perimeter"] = scene["L0"]
sheet.get_opposite()
sheet.edge_df["line_tension"] = np.where(sheet.edge_df["opposite"] < 0, 2.0 * scene["line_tension"], 0.0)
sheet.vert_df["viscosity"] = 1.0
if scene.get("threshold_length") is not None:
    sheet.settings["threshold_length"] = scene["threshold_length"]
PlanarGeometry.update_all(sheet)
out = {"energy0": float(model.compute_energy(sheet)), "status": "completed", "message": ""}
t0 = time.perf_counter()
solver = EulerSolver(sheet, PlanarGeometry, model, auto_reconnect=True)
try:
    solver.solve(tf=t_end, dt=dt)
except Exception as exc:
    out["status"], out["message"] = "error", f"{type(exc).__name__}: {exc}"[:200]
out["seconds"] = time.perf_counter() - t0
out["t_reached"] = float(solver.prev_t)
verts = sheet.vert_df[["x", "y"]]
vidx = {v: k for k, v in enumerate(verts.index)}
faces = []
for f, edges in sheet.edge_df.groupby("face"):
    nxt = dict(zip(edges.srce, edges.trgt))
    start = edges.srce.iloc[0]
    ring, v = [], start
    for _ in range(len(nxt) + 1):
        ring.append(vidx[v])
        v = nxt.get(v)
        if v is None or v == start:
            break
    faces.append(ring if v == start and len(ring) == len(nxt) else None)
out["vertices"] = verts.values.tolist()
out["faces"] = faces
out["n_faces"] = int(sheet.Nf)
print(json.dumps(out))
"""


def export(t):
    """The scene as the tyssue script reads it."""
    return {"vertices": np.asarray(t.vertices).tolist(), "cells": [list(map(int, c)) for c in t.cells],
            "K_A": np.asarray(t.K_A).tolist(), "A0": np.asarray(t.A0).tolist(), "K_L": np.asarray(t.K_L).tolist(),
            "L0": np.asarray(t.L0).tolist(), "line_tension": float(np.mean(t.line_tension))}


def our_verdict(out):
    """None if tyssue's final mesh is a valid tissue by our validator, else the reason."""
    import vmenv

    if any(f is None for f in out["faces"]):
        return "a face whose edges do not form one closed ring"
    try:
        vmenv.Tissue(np.array(out["vertices"]), out["faces"]).validate()
    except ValueError as exc:
        return str(exc)[:160]
    return None


def run_one(seed, p0, dt, budget, t_end=T_END, threshold=None):
    """One scene in tyssue; threshold: its threshold_length in units of sqrt(<A>) (None: tyssue's
    default, 1e-3 absolute)."""
    import vmenv

    t = patch_scene(seed, p0)
    ell = float(np.sqrt(np.mean(t.areas())))
    scene = export(t) | {"t_end": t_end, "dt": dt, "threshold_length": None if threshold is None else threshold * ell}
    t0 = time.perf_counter()
    try:
        r = subprocess.run([str(peers.python()), "-c", _SCRIPT], input=json.dumps(scene), capture_output=True,
                           text=True, timeout=budget)
    except subprocess.TimeoutExpired:
        return {"seed": seed, "p0": p0, "status": "timeout", "message": f"over the {budget:.0f} s budget",
                "seconds": time.perf_counter() - t0}
    if r.returncode != 0:
        return {"seed": seed, "p0": p0, "status": "crash", "message": r.stderr.strip()[-200:],
                "seconds": time.perf_counter() - t0}
    out = json.loads(r.stdout.strip().splitlines()[-1])
    invalid = our_verdict(out)
    return {"seed": seed, "p0": p0, "status": out["status"], "message": out["message"],
            "seconds": out["seconds"], "t_reached": out["t_reached"], "n_cells": [t.n_cells, out["n_faces"]],
            "valid": invalid is None, "invalid_reason": invalid,
            "energy_rel_diff": abs(out["energy0"] - vmenv.energy(t)) / abs(vmenv.energy(t))}


def run(n_seeds=3, dt=0.01, budget=600.0, threshold=None, t_end=T_END):
    if not peers.python().exists() or not peers._has_tyssue():
        print(f"  tyssue not installed in {peers.VENV}; run python -m benchmarks --only peers --peers")
        return {"skipped": "no tyssue venv"}
    rows = []
    for seed in range(1, n_seeds + 1):
        for p0 in P0S:
            row = run_one(seed, p0, dt, budget, t_end=t_end, threshold=threshold)
            rows.append(row)
            print(f"  tyssue patch seed {seed} p0 {p0}: {row['status']:9s} {row['seconds']:6.1f} s, t reached "
                  f"{row.get('t_reached', float('nan')):.2f}, cells {row.get('n_cells')}, valid by our validator: "
                  f"{row.get('valid')} {row.get('invalid_reason') or ''} {row['message']} (start energy vs ours: "
                  f"{row.get('energy_rel_diff', float('nan')):.1e})", flush=True)
    done = [r for r in rows if r["status"] == "completed"]
    valid = [r for r in done if r.get("valid")]
    thr = "tyssue's default" if threshold is None else f"{threshold:g} sqrt(<A>) (ours)"
    print(f"tyssue 0.8.0 EulerSolver dt={dt}, auto_reconnect, threshold_length {thr}: {len(done)}/{len(rows)} "
          f"completed to t = {t_end}, {len(valid)}/{len(done)} of those valid by our validator")
    return {"runs": rows, "completed": len(done), "valid": len(valid), "dt": dt, "threshold": threshold, "t_end": t_end}


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.peers_ordinary", description=__doc__)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--dt", type=float, default=0.01)
    p.add_argument("--budget", type=float, default=600.0, help="wall-time budget per run, seconds")
    p.add_argument("--threshold", type=float, default=None,
                   help="tyssue's threshold_length in units of sqrt(<A>) (default: tyssue's own, 1e-3); ours is 0.02")
    p.add_argument("--t-end", type=float, default=T_END, help="end time (the engine's benchmark runs to 20)")
    a = p.parse_args(argv)
    run(a.seeds, a.dt, a.budget, a.threshold, a.t_end)


if __name__ == "__main__":
    main()
