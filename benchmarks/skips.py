"""Skip what a scene doesn't need: each optional piece on and off, and the saving.

Pieces: T1 search (``t1=``), stress tensor, border line-tension term, observables per frame,
rendering per frame, and spherical geometry when a sphere tissue type is available.  Costs
are per step (or per frame) at N = 1600 cells (400 with --quick), medians of repeats.
"""

from __future__ import annotations

import numpy as np

from .common import median_time


def _periodic(n):
    import vmenv

    return vmenv.generate.periodic_voronoi(n, seed=5, lloyd=1)


def _steps(t, n_steps, **kw):
    import vmenv

    return lambda: vmenv.integrate(t, n_steps * 1e-4, method="euler", dt=1e-4, **kw)


def run(quick=False, out_dir=None):
    import vmenv
    from vmenv import observables as obs

    n = 400 if quick else 1600
    t = _periodic(n)
    d = t.dynamics()
    x = np.array(t.vertices)
    out = np.empty_like(x)
    forces = median_time(lambda: d.raw_forces(x, out))
    res = {"n_cells": n, "forces_s": forces}
    # T1 search on a noisy honeycomb of the same size: a raw Voronoi tissue without T1s can
    # pinch a cell within these few steps (euler then stops with SimulationError)
    side = 2 * max(1, round(np.sqrt(n) / 2))
    hexa = vmenv.generate.hexagonal(side, side, noise=0.1, seed=5, p0=3.7)
    k = 20
    on = median_time(_steps(hexa, k, t1=True), repeats=5) / k
    off = median_time(_steps(hexa, k, t1=False), repeats=5) / k
    run_on = vmenv.integrate(hexa, 0.5, rtol=1e-6, t1=True)
    run_off = vmenv.integrate(hexa, 0.5, rtol=1e-6, t1=False)
    on_c = median_time(lambda: vmenv.integrate(hexa, 0.5, rtol=1e-6, t1=True), repeats=5) / run_on.n_force_evals
    off_c = median_time(lambda: vmenv.integrate(hexa, 0.5, rtol=1e-6, t1=False), repeats=5) / run_off.n_force_evals
    res["t1_search"] = {"euler_on_s_per_step": on, "euler_off_s_per_step": off, "euler_saving": 1 - off / on,
                        "dopri5_on_s_per_eval": on_c, "dopri5_off_s_per_eval": off_c,
                        "dopri5_saving": 1 - off_c / on_c}
    res["stress_tensor"] = {"cost_s": median_time(lambda: obs.stress_tensor(t), repeats=5),
                            "forces_s": forces,
                            "note": "computed only when asked for; forces never build it"}
    patch = vmenv.generate.voronoi_patch(n, seed=5, lloyd=1)
    dp = patch.dynamics()
    xp = np.array(patch.vertices)
    outp = np.empty_like(xp)
    off_b = median_time(lambda: dp.raw_forces(xp, outp))
    dl = patch.replace(line_tension=0.3).dynamics()
    on_b = median_time(lambda: dl.raw_forces(xp, outp))
    res["border_line_tension"] = {"on_s": on_b, "off_s": off_b, "saving": 1 - off_b / on_b}
    res["observables_per_frame"] = {
        "cost_s": median_time(lambda: (obs.pressure(t), obs.tension(t), obs.shape_index(t)), repeats=5),
        "forces_s": forces}
    try:
        from vmenv import render

        res["rendering_per_frame"] = {"cost_s": median_time(lambda: render.to_rgb_array(t, size=(128, 128)),
                                                            repeats=3, min_time=0.0),
                                      "forces_s": forces}
    except Exception as exc:  # noqa: BLE001 - optional piece, reported not raised
        res["rendering_per_frame"] = {"skipped": str(exc)[:200]}
    res["spherical_geometry"] = _sphere(n)
    for key, v in res.items():
        if isinstance(v, dict):
            print(f"  skips {key}: " + ", ".join(f"{a}={b:.3g}" if isinstance(b, float) else f"{a}={b}"
                                                  for a, b in v.items()), flush=True)
    return res


def _sphere(n):
    """Spherical geometry cost, if the engine has a sphere tissue type."""
    try:
        import vmenv.sphere as sphere  # noqa: F401
    except ImportError:
        return {"skipped": "no vmenv.sphere module in this tree"}
    gen = getattr(sphere, "spherical_voronoi", None) or getattr(sphere, "sphere_voronoi", None)
    if gen is None:
        return {"skipped": "vmenv.sphere has no spherical_voronoi generator"}
    try:
        s = gen(n, float(np.sqrt(n / (4 * np.pi))), seed=5)  # unit mean cell area
        ds = s.dynamics()
        xs = np.array(s.vertices)
        return {"forces_s": median_time(lambda: ds.raw_forces(xs)), "n_cells": s.n_cells}
    except Exception as exc:  # noqa: BLE001
        return {"skipped": f"sphere measurement failed: {exc}"[:200]}
