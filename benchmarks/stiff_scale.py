"""Issue 18, stiff runs at scale: the relaxation problem of :mod:`benchmarks.work_precision`
(noisy honeycomb, K_A log-uniform over 4 decades, A0 +-20 %, no T1s) at 1,600 cells
(``--quick``: 400) and 6,400 cells, t = 10: wall time and error for the engine's dopri5,
rosenbrock, bdf and rkc beside ``solve_ivp`` RK45, BDF and Radau given the engine's right-hand
side and, for BDF and Radau, its sparse analytic Jacobian (their best case here).

Error: max |r - r_ref| / sqrt(<A>) at t = 10 against dopri5 at rtol 1e-11.  At each
tolerance the methods run one after the other in the same process, so each ratio
``best solve_ivp / best engine`` compares neighbours in time.  A run is skipped when the
previous tolerance of the same method took more than ``BUDGET_S`` (Radau and BDF at 6,400
cells: each sparse LU takes seconds).  This piece takes tens of minutes at full size.
Each run is timed by wall and by CPU time (the latter is the steadier ratio on a loaded
machine); BLAS is single-threaded (``benchmarks/__init__.py``), as the engine is.
"""

from __future__ import annotations

import math
import time

import numpy as np

BUDGET_S = 300.0
ENGINE = ("dopri5", "rosenbrock", "bdf", "rkc")
SCIPY = ("RK45", "BDF", "Radau")


def problem(nx, t_end=10.0):
    import vmenv

    rng = np.random.default_rng(7)
    t = vmenv.generate.hexagonal(nx, nx, noise=0.15, seed=1, p0=3.7)
    t = t.replace(K_A=10 ** rng.uniform(-2, 2, t.n_cells), A0=rng.uniform(0.8, 1.2, t.n_cells))
    return t, t_end


def _scipy(t, t_end, method, tol, ell):
    from scipy.integrate import solve_ivp

    from vmenv.hessian import HessianBuilder

    d = t.dynamics()
    hb = HessianBuilder(d)
    shape = t.vertices.shape
    kw = {} if method == "RK45" else {"jac": lambda tt, y: hb.velocity_jacobian(y.reshape(shape))}
    t0, c0 = time.perf_counter(), time.process_time()
    s = solve_ivp(lambda tt, y: d.velocity(y.reshape(shape), tt).ravel(), (0.0, t_end), t.vertices.ravel().copy(),
                  method=method, rtol=1e-13, atol=tol * ell, t_eval=[t_end], **kw)
    return time.perf_counter() - t0, time.process_time() - c0, s.y[:, -1].reshape(shape), int(s.nfev)


def _engine(t, t_end, method, tol):
    import vmenv

    t0, c0 = time.perf_counter(), time.process_time()
    tr = vmenv.integrate(t, t_end, method=method, rtol=tol, t1=False)
    return time.perf_counter() - t0, time.process_time() - c0, tr.tissue.vertices, int(tr.n_force_evals)


def measure(nx, tols=(1e-5, 1e-6, 1e-7), engine=ENGINE, scipy=SCIPY):
    import vmenv

    t, t_end = problem(nx)
    ell = math.sqrt(float(np.mean(t.areas())))
    for m in engine:  # compile outside the timings
        vmenv.integrate(vmenv.generate.hexagonal(4, 4), 0.1, method=m)
    ref = vmenv.integrate(t, t_end, rtol=1e-11, t1=False).tissue.vertices
    rows = []
    last = {}
    for tol in tols:
        for m in engine + scipy:
            if last.get(m, 0.0) > BUDGET_S:
                continue
            el, cpu, v, nf = _engine(t, t_end, m, tol) if m in ENGINE else _scipy(t, t_end, m, tol, ell)
            last[m] = el
            err = float(np.max(np.abs(v - ref)) / ell)
            rows.append({"method": m if m in ENGINE else "solve_ivp " + m, "tol": tol, "time_s": el, "cpu_s": cpu,
                         "error": err, "n_force_evals": nf})
            print(f"  {t.n_cells} cells {rows[-1]['method']:16s} tol {tol:.0e}: {el:8.2f} s ({cpu:.2f} s CPU)  "
                  f"error {err:.1e}  ({nf} evaluations)", flush=True)
        here = [r for r in rows if r["tol"] == tol]
        eng = min((r for r in here if r["method"] in ENGINE), key=lambda r: r["time_s"])
        sci = [r for r in here if r["method"].startswith("solve_ivp")]
        if sci:
            best = min(sci, key=lambda r: r["time_s"])
            print(f"  -> tol {tol:.0e}: best engine {eng['method']} {eng['time_s']:.2f} s (error {eng['error']:.1e}), "
                  f"best solve_ivp {best['method']} {best['time_s']:.2f} s (error {best['error']:.1e}): "
                  f"{best['time_s'] / eng['time_s']:.1f}x; each engine method: "
                  + ", ".join(f"{r['method']} {best['time_s'] / r['time_s']:.2f}x" for r in here if r["method"] in ENGINE),
                  flush=True)
    rows_at = {m: [r for r in rows if r["method"] == m] for m in {r["method"] for r in rows}}
    # wall time, and the process's CPU time (which leaves out the time other jobs held the
    # cores: on a loaded machine it is the steadier ratio)
    for target in (1e-4, 1e-6):  # the error floor that T1s leave, and the goal
        for key in ("time_s", "cpu_s"):
            at = {m: time_at_error(rs, target, key) for m, rs in rows_at.items()}
            sci = [a for m, a in at.items() if m.startswith("solve_ivp") and a is not None]
            for m in sorted(at):
                ratio = f" ({min(sci) / at[m]:.2f}x the best solve_ivp)" if sci and at[m] is not None else ""
                print(f"  {t.n_cells} cells {m:16s}: {'wall' if key == 'time_s' else 'CPU'} time to error {target:.0e} "
                      + (f"{at[m]:.2f} s{ratio}" if at[m] is not None else "not bracketed"), flush=True)
    return {"n_cells": t.n_cells, "t_end": t_end, "rows": rows}


def time_at_error(rows, target, key="time_s"):
    """Time (row[key]) to reach error `target`, log-log interpolated between the two runs that
    bracket it (None when no two runs do)."""
    rs = sorted((r for r in rows if r["error"] > 0), key=lambda r: r["error"])
    for lo, hi in zip(rs, rs[1:]):
        if lo["error"] <= target <= hi["error"]:
            w = math.log(target / lo["error"]) / math.log(hi["error"] / lo["error"])
            return math.exp((1 - w) * math.log(lo[key]) + w * math.log(hi[key]))
    return None


def run(quick=False, out=None):
    return {"sizes": [measure(n) for n in ((20,) if quick else (40, 80))]}
