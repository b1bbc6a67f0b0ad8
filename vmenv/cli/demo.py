"""``vmenv demo``: the engine's demonstration on a built-in default.

Builds a periodic Voronoi tissue, relaxes it with FIRE as a homogeneous tissue, then makes
it heterogeneous (two cell types differing in K_A and A0) and runs the overdamped dynamics
with the adaptive integrator as the tissue rearranges to the new parameters.  Writes
``tissue.png`` (cells coloured by relative pressure, the gauge-invariant pressure, before
and after) and ``summary.json`` / a printed summary to the output folder.
"""

from __future__ import annotations

import time

import numpy as np

from . import OutputDir, UserError, add_out_arguments
from ..data.atomic import savefig
from ..data.jsonio import write_json
from ..data.provenance import provenance


def add_arguments(p):
    add_out_arguments(p, "vmenv-demo-out", "output folder (vmcal demo writes to demo-out)")
    p.add_argument("--cells", type=int, default=200, help="number of cells (default: 200)")
    p.add_argument("--t-end", type=float, default=50.0, help="integration time (default: 50)")
    p.add_argument("--seed", type=int, default=1, help="random seed (default: 1)")


def build_default_tissue(n_cells=200, seed=1):
    """Two cell types: stiff small cells (K_A=4, A0=0.8) among soft ones (K_A=1, A0=1.1)."""
    from ..tissue import generate

    t = generate.periodic_voronoi(n_cells, seed=seed, lloyd=3)
    types = generate.assign_types(n_cells, 2, seed=seed, fractions=(0.7, 0.3))
    k_a = np.where(types == 1, 4.0, 1.0)
    a0 = np.where(types == 1, 0.8, 1.1)
    # target shape index 3.6 < 3.81 in both types: a solid tissue, whose minimum is a point
    return t.replace(K_A=k_a, A0=a0, K_L=1.0, L0=3.6 * np.sqrt(a0), cell_types=types)


def _figure(plt, render, start, final, dp0, dp, t_end):
    """Relative pressure at t = 0 and t = t_end on one colour scale (one colourbar for both),
    and the cell types with their legend."""
    import matplotlib.cm
    from matplotlib.colors import Normalize

    vmax = float(max(np.max(np.abs(dp0)), np.max(np.abs(dp)))) or 1.0
    fig, axes = plt.subplots(1, 3, figsize=(17, 5.6), layout="constrained")
    for ax, t, v, when in ((axes[0], start, dp0, 0.0), (axes[1], final, dp, t_end)):
        render.draw(t, v, ax=ax, limits=(-vmax, vmax), colorbar=False, types=None,
                    title=f"relative pressure at t = {when:g}")
    fig.colorbar(matplotlib.cm.ScalarMappable(Normalize(-vmax, vmax), "coolwarm"), ax=axes[:2], shrink=0.85,
                 label="relative pressure $\\Delta P_c$ [model units: energy / length^2]")
    render.draw(final, ax=axes[2], types="colour", title="cell types (type 1: K_A=4, A0=0.8)")
    return fig


def run(args) -> int:
    if args.cells < 12:
        raise UserError(f"--cells must be at least 12, got {args.cells}")
    with OutputDir(args.out, overwrite=args.overwrite, command="vmenv demo",
                   expected=("tissue.png", "summary.json")) as outdir:
        _demo(args, outdir.path, outdir.target)
    return 0


def _demo(args, out, shown):
    """Run the demo, writing into ``out``; messages name ``shown`` (where the files end up)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..physics import gauge, observables as obs
    from ..dynamics.integrate import integrate
    from ..dynamics.relax import relax
    from ..data import render

    t0 = time.perf_counter()
    tissue = build_default_tissue(args.cells, args.seed)
    homogeneous = tissue.replace(K_A=1.0, A0=float(np.mean(tissue.areas())), L0=3.6)
    relaxed = relax(homogeneous, ftol=1e-6, progress=True)
    start = relaxed.tissue.replace(K_A=tissue.K_A, A0=tissue.A0, L0=tissue.L0)
    t_relax = time.perf_counter() - t0
    t1 = time.perf_counter()
    traj = integrate(start, args.t_end, rtol=1e-6, save_every=args.t_end / 10, progress=True)
    t_run = time.perf_counter() - t1
    final = traj.tissue
    dp = obs.relative_pressure(final)
    fig = _figure(plt, render, start, final, obs.relative_pressure(start), dp, args.t_end)
    savefig(fig, out / "tissue.png", dpi=120)
    plt.close(fig)
    summary = {
        "provenance": provenance(),
        "n_cells": final.n_cells,
        "n_vertices": final.n_vertices,
        "relax": {"converged": bool(relaxed.converged), "iterations": relaxed.n_iter,
                  "energy_initial": float(relaxed.energies[0]), "energy_final": float(relaxed.energies[-1]),
                  "t1": len(relaxed.t1_events), "seconds": t_relax},
        "run": {"t_end": args.t_end, "steps": traj.n_steps, "rejected": traj.n_rejected,
                "force_evaluations": traj.n_force_evals, "t1": traj.n_t1, "seconds": t_run},
        "shape_index_q": obs.shape_index(final),
        "gauge_pressure": gauge.gauge_pressure(final),
        "mean_pressure": float(np.mean(obs.pressure(final))),
        "relative_pressure_by_type": {
            str(k): float(np.mean(dp[final.cell_types == k])) for k in np.unique(final.cell_types)},
        "energy_final": float(__import__("vmenv").energy(final)),
    }
    write_json(out / "summary.json", summary)
    print(f"vmenv demo: {final.n_cells} cells; relaxed in {relaxed.n_iter} FIRE iterations "
          f"({summary['relax']['t1']} T1s), ran t={args.t_end:g} in {traj.n_steps} steps "
          f"({traj.n_rejected} rejected, {traj.n_t1} T1s), q = {summary['shape_index_q']:.4f}")
    print(f"  mean relative pressure by type: {summary['relative_pressure_by_type']}")
    print(f"  wrote {shown / 'tissue.png'} and {shown / 'summary.json'}")
    return 0
