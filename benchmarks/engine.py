"""Issue 2's speed figures: ns per vertex of forces() and of one full step at N = 100, 400,
1600, 6400 periodic Voronoi cells, single-threaded; the plain
reference path (:func:`vmenv.kernels.reference.add_cell_forces`) in the same run, as a ratio;
the cold start (first import, env step and integrate, from an empty and from a filled cache).

A full step is what an explicit step costs the engine: forces (velocity), the move, the
validity check (flags from the force pass, full test of flagged cells) and the T1 search.
``dopri5_ns_per_vertex_per_eval`` is what ``integrate`` (compiled dopri5 loop, T1s on) costs
per force evaluation and vertex over a whole run: the forces, the stages, the error norm, the
checks and the returns to Python for T1s and saves; ``euler_step_ns_per_vertex`` is one
whole euler step of ``integrate`` (compiled loop), both on a noisy honeycomb of that size.

``forces_cpu_ns_per_vertex`` is the same force evaluation timed by the thread's CPU time
(``time.thread_time``): on the shared machine, under load, wall time also counts the time
other jobs held the core, CPU time does not; ``load_average`` is the 1-minute load when it
was measured.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from .common import figure, median_time, save

SIZES = (100, 400, 1600, 6400)
QUICK_SIZES = (100, 400, 1600)


def _tissue(n):
    import vmenv

    return vmenv.generate.periodic_voronoi(n, seed=n, lloyd=1)


def measure(n):
    import vmenv
    from vmenv.kernels import reference as kref
    from vmenv.tissue.surgery import short_edges

    t = _tissue(n)
    d = t.dynamics()
    x = np.array(t.vertices)
    out = np.empty_like(x)
    nv = t.n_vertices
    forces = median_time(lambda: d.raw_forces(x, out))
    forces_cpu = median_time(lambda: d.raw_forces(x, out), clock=time.thread_time)
    topo = t.topology
    box = np.array(t.box)
    ref_out = np.zeros_like(x)

    def reference():
        ref_out[:] = 0.0
        kref.add_cell_forces(x, topo.ptr, topo.idx, box, True, t.K_A, t.A0, t.K_L, t.L0, ref_out)

    ref = median_time(reference)
    thr = 0.02 * np.sqrt(np.mean(t.areas()))
    y = x.copy()
    k = np.empty_like(x)
    h = 1e-9  # the state hardly moves, so every repeat times the same step

    def step():
        # as vmenv.integrate does it: the force pass at a state also flags its invalid cells,
        # so checking a new state costs no extra geometry pass
        d.velocity(y, 0.0, k)
        d.bad_cells()
        np.all(np.isfinite(k))
        short_edges(d.ev[:, 2], thr)
        y_new = y + h * k
        del y_new

    full = median_time(step)
    # a noisy honeycomb of the same size: raw Voronoi tissues can pinch a cell within t ~ 0.1
    side = 2 * max(1, round(math.sqrt(n) / 2))
    hexa = vmenv.generate.hexagonal(side, side, noise=0.1, seed=n, p0=3.7)
    run = dopri5_per_eval(hexa)
    euler = euler_per_step(hexa)
    return {"n_cells": n, "n_vertices": nv, "forces_ns_per_vertex": 1e9 * forces / nv,
            "forces_cpu_ns_per_vertex": 1e9 * forces_cpu / nv, "load_average": os.getloadavg()[0],
            "full_step_ns_per_vertex": 1e9 * full / nv, "reference_ns_per_vertex": 1e9 * ref / nv,
            "reference_over_forces": ref / forces, "dopri5_ns_per_vertex_per_eval": 1e9 * run / hexa.n_vertices,
            "euler_step_ns_per_vertex": 1e9 * euler / hexa.n_vertices}


def euler_per_step(t, n_steps=200, dt=1e-3, repeats=5):
    """Wall time per step of integrate(t, method="euler") (compiled loop): the full explicit
    step as integrate takes it."""
    return _integrate_cost(t, n_steps * dt, "n_steps", repeats, method="euler", dt=dt)


def dopri5_per_eval(t, t_end=0.2, repeats=5):
    """Wall time per force evaluation of integrate(t, t_end) (dopri5)."""
    return _integrate_cost(t, t_end, "n_force_evals", repeats, rtol=1e-6)


def _integrate_cost(t, t_end, per, repeats, **kw):
    """Median over runs of wall time / trajectory.<per> of integrate(t, t_end, **kw), after one
    short warm-up run (the compiled loop loaded)."""
    import vmenv

    vmenv.integrate(t, 0.05 * t_end, **kw)
    costs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        tr = vmenv.integrate(t, t_end, **kw)
        costs.append((time.perf_counter() - t0) / getattr(tr, per))
    return float(np.median(costs))


_COLD_START = r"""
import json, time
t0 = time.perf_counter()
import vmenv
t1 = time.perf_counter()
import gymnasium as gym
env = gym.make("vmenv/ShapeTarget-v0")
env.reset(seed=0)
env.step(env.action_space.sample())
t2 = time.perf_counter()
t = vmenv.generate.hexagonal(6, 6, noise=0.1, seed=1)
vmenv.integrate(t, 0.1)
t3 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "first_env_step_s": t2 - t1, "first_integrate_s": t3 - t2,
                  "total_s": t3 - t0}))
"""


def compile_times():
    """Cold start as a new user meets it, in a fresh process: the first ``import vmenv``, the
    first environment make + reset + step, the first ``integrate``. Once from an empty numba
    cache (everything compiles) and once from the cache that run filled (cache=True load)."""
    import json

    res = {}
    with tempfile.TemporaryDirectory() as cache:
        for label in ("cold", "cached"):
            env = dict(os.environ, NUMBA_CACHE_DIR=cache)
            r = subprocess.run([sys.executable, "-c", _COLD_START], capture_output=True, text=True, env=env,
                               timeout=900)
            res[label] = json.loads(r.stdout.strip().splitlines()[-1]) if r.returncode == 0 else None
    return res


def _format_start(label, r):
    if r is None:
        return f"{label}: failed"
    return (f"{label}: {r['total_s']:.1f} s (import {r['import_s']:.1f}, first env step "
            f"{r['first_env_step_s']:.1f}, first integrate {r['first_integrate_s']:.1f})")


def run(quick=False, out_dir=None):
    sizes = QUICK_SIZES if quick else SIZES
    rows = []
    for n in sizes:
        r = measure(n)
        rows.append(r)
        print(f"  engine N={n:5d}: forces {r['forces_ns_per_vertex']:6.1f} ns/v ({r['forces_cpu_ns_per_vertex']:.1f} "
              f"CPU time, load {r['load_average']:.1f}), full step "
              f"{r['full_step_ns_per_vertex']:6.1f} ns/v, integrate euler step {r['euler_step_ns_per_vertex']:6.1f} ns/v, "
              f"integrate (dopri5) "
              f"{r['dopri5_ns_per_vertex_per_eval']:6.1f} ns/v per evaluation, reference "
              f"{r['reference_ns_per_vertex']:6.1f} ns/v ({r['reference_over_forces']:.2f}x forces)", flush=True)
    comp = compile_times()
    print(f"  engine cold start: {_format_start('empty cache', comp['cold'])}; {_format_start('cached', comp['cached'])}")
    res = {"sizes": rows, "compile": comp, "threads": 1}
    if out_dir is not None:
        plt = figure()
        fig, ax = plt.subplots(figsize=(5, 3.5))
        nc = [r["n_cells"] for r in rows]
        for key, label in (("forces_ns_per_vertex", "forces"), ("full_step_ns_per_vertex", "full step"),
                           ("euler_step_ns_per_vertex", "integrate euler step (compiled)"),
                           ("dopri5_ns_per_vertex_per_eval", "integrate (dopri5), per evaluation"),
                           ("reference_ns_per_vertex", "reference path")):
            ax.plot(nc, [r[key] for r in rows], "o-", label=label)
        ax.axhline(20, color="gray", ls=":", lw=0.8)
        ax.axhline(40, color="gray", ls="--", lw=0.8)
        ax.set_xscale("log")
        ax.set_xlabel("cells (periodic Voronoi)")
        ax.set_ylabel("ns per vertex")
        ax.set_title("engine speed, 1 thread (goals: 20 / 40 ns)")
        ax.legend()
        res["figure"] = save(fig, out_dir, "engine.png")
    return res
