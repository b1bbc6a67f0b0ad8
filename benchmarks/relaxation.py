"""Issue 18, quasi-static relaxation: ``relax`` (FIRE, and ``method="lbfgs"`` / ``"newton"``)
against ``scipy.optimize.minimize(method="L-BFGS-B")`` on the engine's own energy and
gradient (one force pass gives both), T1s off for all, time to max |F| < 1e-8.

The scenes are a step of a rigidity scan: a periodic Voronoi tissue relaxed (FIRE with T1s,
max |F| < 1e-3) at p0 = 3.7, then given the target perimeter of p0 = 3.6 (solid), 3.8 (near
the transition) or 3.85 (fluid) and every vertex jittered by 1 % of sqrt(<A>); and a free
hexagonal patch with border line tension.  (A raw Voronoi tissue has no T1-free minimum:
with T1s off, FIRE, L-BFGS-B and L-BFGS all stall against collapsing edges.)

scipy's L-BFGS-B decides its line search on the energy, which stops resolving steps at
max |F| ~ 1e-7 for 1,600 cells (E ~ 1e3, round-off 1e-13): it then stops ("relative reduction
of f") short of 1e-8.  So each row gives scipy's time and the max |F| it reached, the
engine's time to 1e-8, and the engine's time to scipy's final max |F| (like for like); the
ratios are medians of interleaved repeats in the same run.
"""

from __future__ import annotations

import time

import numpy as np

FTOL = 1e-8


def scan_step(n, p0, *, jitter=0.01, seed=None):
    import vmenv

    t = vmenv.generate.periodic_voronoi(n, seed=n if seed is None else seed, lloyd=2, p0=3.7)
    t = vmenv.relax(t, ftol=1e-3).tissue
    rng = np.random.default_rng(n)
    ell = np.sqrt(np.mean(t.areas()))
    v = t.vertices + jitter * ell * rng.standard_normal(t.vertices.shape)
    return t.replace(vertices=v, L0=p0 * np.sqrt(t.A0))


def free_patch(n, line_tension=0.1):
    import vmenv

    side = max(2, int(round(np.sqrt(n))))
    t = vmenv.generate.hexagonal(side, side, periodic=False, noise=0.1, seed=n, p0=3.5)
    return t.replace(line_tension=line_tension)


def scipy_lbfgsb(t, ftol=FTOL):
    """scipy's L-BFGS-B on the engine's energy and gradient: (seconds, max |F| reached, iterations,
    message).  gtol is on the largest gradient component; ftol=0 leaves the energy test to
    round-off; held (fixed/driven border) vertices are not used here."""
    import scipy.optimize as so

    from vmenv.kernels import mesh as km

    d = t.dynamics()
    shape = t.vertices.shape
    out = np.empty(shape)

    def fg(x):
        f = d.raw_forces(x.reshape(shape), out)
        e = km.energy_from(d.area, d.perim, d.ka, d.a0, d.kl, d.l0, d.ev, d.ext, d.use_ext)
        return e, -f.ravel()

    t0 = time.perf_counter()
    r = so.minimize(fg, np.array(t.vertices).ravel(), jac=True, method="L-BFGS-B",
                    options=dict(maxiter=200_000, maxfun=400_000, ftol=0.0, gtol=ftol / 2, maxcor=10))
    el = time.perf_counter() - t0
    f = d.raw_forces(r.x.reshape(shape))
    return el, float(np.max(np.linalg.norm(f, axis=1))), int(r.nit), str(r.message)


def engine(t, method, ftol=FTOL):
    import vmenv

    t0 = time.perf_counter()
    r = vmenv.relax(t, ftol=ftol, t1=False, method=method, max_iter=200_000)
    return time.perf_counter() - t0, r


def measure(name, t, repeats, methods=("lbfgs", "fire", "newton")):
    engine(t, "lbfgs", 1e-2)  # compile
    rows = {m: [] for m in ("scipy", "lbfgs_to_scipy_fmax") + tuple(methods)}
    info = {}
    for _ in range(repeats):  # interleaved: every method once per round
        s = scipy_lbfgsb(t)
        rows["scipy"].append(s[0])
        info["scipy"] = {"max_force": s[1], "n_iter": s[2], "message": s[3]}
        el, _ = engine(t, "lbfgs", max(s[1], FTOL))
        rows["lbfgs_to_scipy_fmax"].append(el)
        for m in methods:
            el, r = engine(t, m)
            rows[m].append(el)
            info[m] = {"max_force": r.max_force, "n_iter": r.n_iter, "converged": bool(r.converged)}
    med = {m: float(np.median(v)) for m, v in rows.items()}
    res = {"scene": name, "n_cells": t.n_cells, "seconds": med, "info": info,
           "scipy_over_lbfgs": med["scipy"] / med["lbfgs"],
           "scipy_over_lbfgs_same_fmax": med["scipy"] / med["lbfgs_to_scipy_fmax"],
           "fire_over_lbfgs": med["fire"] / med["lbfgs"] if "fire" in med else None}
    sc = info["scipy"]
    lb = info["lbfgs"]
    print(f"  {name:28s} scipy L-BFGS-B {med['scipy']:.3f} s to max|F| {sc['max_force']:.1e} ({sc['n_iter']} it) | "
          f"lbfgs {med['lbfgs']:.3f} s to {lb['max_force']:.1e} ({lb['n_iter']} it, conv {lb['converged']}), "
          f"{med['lbfgs_to_scipy_fmax']:.3f} s to scipy's | "
          + " | ".join(f"{m} {med[m]:.3f} s ({info[m]['max_force']:.0e})" for m in methods if m != "lbfgs")
          + f" || scipy/lbfgs {res['scipy_over_lbfgs']:.2f}x (same max|F| {res['scipy_over_lbfgs_same_fmax']:.2f}x)"
          + (f", fire/lbfgs {res['fire_over_lbfgs']:.1f}x" if res["fire_over_lbfgs"] else ""), flush=True)
    return res


def run(quick=False, out=None):
    sizes = (400,) if quick else (400, 1600)
    repeats = 1 if quick else 3
    res = []
    for n in sizes:
        for p0 in (3.6, 3.8, 3.85):
            methods = ("lbfgs", "fire") if (n > 400 or p0 > 3.81) else ("lbfgs", "fire", "newton")
            res.append(measure(f"periodic {n} p0={p0}", scan_step(n, p0), repeats, methods))
        res.append(measure(f"free patch {n} T=0.1", free_patch(n), repeats, ("lbfgs", "fire")))
    return {"ftol": FTOL, "rows": res}
