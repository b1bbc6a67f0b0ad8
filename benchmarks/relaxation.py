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
    """A rigidity-scan step on the tissue of ``seed`` (default n): its Voronoi seeds and jitter."""
    import vmenv

    seed = n if seed is None else seed
    t = vmenv.generate.periodic_voronoi(n, seed=seed, lloyd=2, p0=3.7)
    t = vmenv.relax(t, ftol=1e-3).tissue
    rng = np.random.default_rng(seed)
    ell = np.sqrt(np.mean(t.areas()))
    v = t.vertices + jitter * ell * rng.standard_normal(t.vertices.shape)
    return t.replace(vertices=v, L0=p0 * np.sqrt(t.A0))


def free_patch(n, line_tension=0.1, seed=None):
    import vmenv

    side = max(2, int(round(np.sqrt(n))))
    t = vmenv.generate.hexagonal(side, side, periodic=False, noise=0.1, seed=n if seed is None else seed, p0=3.5)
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


def engine(t, method, ftol=FTOL, precondition=True):
    """relax(t, method) to ftol, T1s off: (seconds, thread CPU seconds, result).  With
    ``precondition=False`` lbfgs runs without its block-diagonal preconditioner (the
    reference beside it: the L-BFGS of before, gamma I)."""
    import vmenv
    from vmenv.dynamics import minimize

    keep = minimize.LBFGS_REFRESH
    minimize.LBFGS_REFRESH = keep if precondition else 0
    try:
        t0, c0 = time.perf_counter(), time.thread_time()
        r = vmenv.relax(t, ftol=ftol, t1=False, method=method, max_iter=200_000, warn=False)
        return time.perf_counter() - t0, time.thread_time() - c0, r
    finally:
        minimize.LBFGS_REFRESH = keep


def measure(name, tissues, repeats, methods=("lbfgs", "fire", "newton")):
    """Every method on every tissue (seed) once per round, interleaved; per tissue the median
    over rounds, and the ratios are medians over tissues of the per-tissue ratios."""
    engine(tissues[0], "lbfgs", 1e-2)  # compile
    engine(tissues[0], "lbfgs", 1e-2, precondition=False)
    keys = ("scipy", "lbfgs_to_scipy_fmax", "lbfgs_plain") + tuple(methods)
    wall = [{k: [] for k in keys} for _ in tissues]
    cpu = [{k: [] for k in keys} for _ in tissues]
    info = [{} for _ in tissues]
    for _ in range(repeats):
        for i, t in enumerate(tissues):
            c0 = time.thread_time()
            s = scipy_lbfgsb(t)
            wall[i]["scipy"].append(s[0])
            cpu[i]["scipy"].append(time.thread_time() - c0)
            info[i]["scipy"] = {"max_force": s[1], "n_iter": s[2], "message": s[3]}
            runs = [("lbfgs_to_scipy_fmax", "lbfgs", max(s[1], FTOL), True), ("lbfgs_plain", "lbfgs", FTOL, False)]
            for key, m, ftol, pre in runs + [(m, m, FTOL, True) for m in methods]:
                el, c, r = engine(t, m, ftol, pre)
                wall[i][key].append(el)
                cpu[i][key].append(c)
                info[i][key] = {"max_force": r.max_force, "n_iter": r.n_iter, "converged": bool(r.converged)}
    med_w = [{k: float(np.median(v)) for k, v in w.items()} for w in wall]
    med_c = [{k: float(np.median(v)) for k, v in c.items()} for c in cpu]

    def ratio(a, b, med):
        return float(np.median([m[a] / m[b] for m in med]))

    res = {"scene": name, "n_cells": tissues[0].n_cells, "seeds": len(tissues), "repeats": repeats,
           "seconds": med_w, "cpu_seconds": med_c, "info": info,
           "scipy_over_lbfgs": ratio("scipy", "lbfgs", med_w),
           "scipy_over_lbfgs_cpu": ratio("scipy", "lbfgs", med_c),
           "scipy_over_lbfgs_same_fmax": ratio("scipy", "lbfgs_to_scipy_fmax", med_w),
           "plain_over_lbfgs": ratio("lbfgs_plain", "lbfgs", med_w),
           "scipy_over_plain": ratio("scipy", "lbfgs_plain", med_w),
           "fire_over_lbfgs": ratio("fire", "lbfgs", med_w) if "fire" in methods else None}

    def col(key, what):
        return "/".join(f"{x[key][what]:.0e}" if what == "max_force" else f"{x[key][what]}" for x in info)

    def secs(key):
        return float(np.median([m[key] for m in med_c]))

    print(f"  {name:24s} cpu s (median over {len(tissues)} tissues): scipy {secs('scipy'):.3f} to max|F| "
          f"{col('scipy', 'max_force')} | lbfgs {secs('lbfgs'):.3f} ({col('lbfgs', 'n_iter')} it, to "
          f"{col('lbfgs', 'max_force')}), to scipy's {secs('lbfgs_to_scipy_fmax'):.3f} | unpreconditioned "
          f"{secs('lbfgs_plain'):.3f} ({col('lbfgs_plain', 'n_iter')} it) | "
          + " | ".join(f"{m} {secs(m):.3f} ({col(m, 'max_force')})" for m in methods if m != "lbfgs")
          + f" || scipy/lbfgs {res['scipy_over_lbfgs']:.2f}x wall, {res['scipy_over_lbfgs_cpu']:.2f}x cpu "
          f"(same max|F| {res['scipy_over_lbfgs_same_fmax']:.2f}x), scipy/unpreconditioned "
          f"{res['scipy_over_plain']:.2f}x, unpreconditioned/lbfgs {res['plain_over_lbfgs']:.2f}x"
          + (f", fire/lbfgs {res['fire_over_lbfgs']:.1f}x" if res["fire_over_lbfgs"] else ""), flush=True)
    return res


def run(quick=False, out=None, seeds=None):
    """seeds: tissues per scene (default 1 with quick, 3 otherwise); the ratios are medians over them."""
    sizes = (400,) if quick else (400, 1600)
    repeats = 1 if quick else 2
    n_seeds = seeds or (1 if quick else 3)
    res = []
    for n in sizes:
        seed_list = [n + k for k in range(n_seeds)]
        for p0 in (3.6, 3.8, 3.85):
            methods = ("lbfgs", "fire") if (n > 400 or p0 > 3.81) else ("lbfgs", "fire", "newton")
            res.append(measure(f"periodic {n} p0={p0}", [scan_step(n, p0, seed=s) for s in seed_list], repeats,
                               methods))
        res.append(measure(f"free patch {n} T=0.1", [free_patch(n, seed=s) for s in seed_list], repeats,
                           ("lbfgs", "fire")))
    return {"ftol": FTOL, "rows": res}
