"""Work-precision: wall time against error at fixed times, for every integrator of the
engine and for scipy.integrate.solve_ivp (RK45, DOP853, LSODA, BDF) on the same ODE.

Problems (both heterogeneous, K_A log-uniform over 4 decades, so both are stiff):

- ``relaxation``: a noisy periodic honeycomb with A0 spread +-20 %, relaxing, no T1s
  (36 cells with --quick, 100 without), and ``relaxation_large``, the same at 144 / 400 cells.
- ``driven_t1``: a free Voronoi patch whose border is driven in pure shear, T1s on
  (engine only: solve_ivp cannot change the topology inside one ODE solve).

Error: max over vertices and save times of |r - r_ref| / sqrt(<A>) against a converged
reference (dopri5 at rtol 1e-12).  solve_ivp gets the engine's ODE ``velocity(y)`` and the
engine's error norm (per coordinate ``atol = rtol * sqrt(<A>)``, its own rtol ~0, so the
tolerance is translation invariant as in the engine); LSODA (dense) and BDF (sparse) get the
analytic Jacobian of :mod:`vmenv.hessian`, their best case.

``dopri5`` is the engine's default (the compiled step loop of :mod:`vmenv.kernels.stepper`);
``dopri5-python`` is the same method with ``compiled=False``, the Python loop, in the same
run.  The driven problem's shear is a :class:`vmenv.AffineFlow`, so it runs compiled too.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .common import figure, finite_or_none, save


def relaxation_problem(quick, large=False):
    import vmenv

    rng = np.random.default_rng(7)
    nx = (12 if quick else 20) if large else (6 if quick else 10)
    t = vmenv.generate.hexagonal(nx, nx, noise=0.15, seed=1, p0=3.7)
    n = t.n_cells
    t = t.replace(K_A=10 ** rng.uniform(-2, 2, n), A0=rng.uniform(0.8, 1.2, n))
    t_end = 10.0 if quick else 40.0
    return {"name": "relaxation_large" if large else "relaxation", "tissue": t, "t_end": t_end,
            "save_at": np.array([0.25, 0.5, 1.0]) * t_end, "t1": False}


def relaxation_large_problem(quick):
    return relaxation_problem(quick, large=True)


def driven_problem(quick):
    import vmenv

    rng = np.random.default_rng(8)
    # a scene whose converged run passes through T1s without a pinched cell (many seeds
    # of driven patches end in the engine's clean "step size underflow" instead)
    t = vmenv.generate.voronoi_patch(30, seed=0, lloyd=3, p0=3.75)
    t = t.replace(K_A=10 ** rng.uniform(-1, 1, t.n_cells))

    shear = vmenv.AffineFlow([[0.05, 0.0], [0.0, -0.05]])  # pure shear, rate 0.05
    t = t.replace(border="driven", border_velocity=shear)
    t_end = 4.0 if quick else 6.0
    return {"name": "driven_t1", "tissue": t, "t_end": t_end, "save_at": np.array([0.5, 1.0]) * t_end, "t1": True}


def _engine_run(p, method, **kw):
    import vmenv

    if method == "dopri5-python":
        method, kw = "dopri5", {**kw, "compiled": False}
    t0 = time.perf_counter()
    tr = vmenv.integrate(p["tissue"], p["t_end"], method=method, t1=p["t1"], save_at=p["save_at"], **kw)
    return time.perf_counter() - t0, tr.vertices, tr.n_force_evals, tr.n_t1


def _error(v, ref, ell):
    return float(np.max(np.abs(v - ref)) / ell)


def _engine_sweeps(quick):
    rtols = [1e-3, 1e-4, 1e-5, 1e-6, 1e-7] if quick else [1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8]
    return {
        "euler": [("dt", d) for d in ([4e-3, 2e-3, 1e-3] if quick else [4e-3, 2e-3, 1e-3, 5e-4])],
        "rk4": [("dt", d) for d in ([8e-3, 4e-3, 2e-3] if quick else [8e-3, 4e-3, 2e-3, 1e-3])],
        "dopri5": [("rtol", r) for r in rtols],
        "dopri5-python": [("rtol", r) for r in rtols],
        "rosenbrock": [("rtol", r) for r in rtols[:-1]],
        "bdf": [("rtol", r) for r in rtols],
    }


def _scipy_runs(p, rtols):
    from scipy.integrate import solve_ivp

    from vmenv.hessian import HessianBuilder

    t = p["tissue"]
    d = t.dynamics()
    hb = HessianBuilder(d)
    shape = t.vertices.shape
    ell = math.sqrt(float(np.mean(t.areas())))

    def f(time, y):
        return d.velocity(y.reshape(shape), time).ravel()

    def jac_sparse(time, y):
        return hb.velocity_jacobian(y.reshape(shape))

    def jac_dense(time, y):
        return hb.velocity_jacobian(y.reshape(shape)).toarray()

    rows = []
    for name in ("RK45", "DOP853", "LSODA", "BDF"):
        for rtol in rtols:
            kw = {}
            if name == "BDF":
                kw["jac"] = jac_sparse
            elif name == "LSODA":
                kw["jac"] = jac_dense
            t0 = time.perf_counter()
            sol = solve_ivp(f, (0.0, p["t_end"]), t.vertices.ravel().copy(), method=name, t_eval=p["save_at"],
                            rtol=1e-13, atol=rtol * ell, **kw)
            el = time.perf_counter() - t0
            if sol.status != 0:
                rows.append({"method": "scipy." + name, "param": "rtol", "value": rtol, "time_s": el,
                             "error": None, "failed": sol.message})
                continue
            v = sol.y.T.reshape(len(p["save_at"]), *shape)
            rows.append({"method": "scipy." + name, "param": "rtol", "value": rtol, "time_s": el, "v": v,
                         "n_force_evals": int(sol.nfev)})
    return rows


def run_problem(p, quick):
    import vmenv

    ell = math.sqrt(float(np.mean(p["tissue"].areas())))
    try:
        ref = vmenv.integrate(p["tissue"], p["t_end"], method="dopri5", rtol=1e-12, t1=p["t1"], save_at=p["save_at"])
    except vmenv.SimulationError as exc:
        print(f"  wp {p['name']}: skipped, the reference run failed: {exc}")
        return {"problem": p["name"], "n_cells": p["tissue"].n_cells, "t_end": p["t_end"], "rows": [],
                "skipped": str(exc)[:200]}
    rows = []
    for method, sweep in _engine_sweeps(quick).items():
        for param, value in sweep:
            try:
                el, v, nfe, nt1 = _engine_run(p, method, **{param: value})
                rows.append({"method": method, "param": param, "value": value, "time_s": el,
                             "error": _error(v, ref.vertices, ell), "n_force_evals": nfe, "n_t1": nt1})
            except vmenv.SimulationError as exc:
                rows.append({"method": method, "param": param, "value": value, "error": None,
                             "failed": str(exc)[:120]})
    if not p["t1"]:
        rtols = [1e-3, 1e-4, 1e-5, 1e-6, 1e-7]
        for r in _scipy_runs(p, rtols):
            if "v" in r:
                r["error"] = _error(r.pop("v"), ref.vertices, ell)
            rows.append(r)
    for r in rows:
        print(f"  wp {p['name']:10s} {r['method']:13s} {r['param']}={r['value']:.0e}: "
              + (f"{r['time_s']:.3f} s, error {r['error']:.2e}" if r.get("error") is not None else
                 f"failed ({r.get('failed', '')[:60]})"), flush=True)
    return {"problem": p["name"], "n_cells": p["tissue"].n_cells, "t_end": p["t_end"], "reference_t1": ref.n_t1,
            "rows": [{k: (finite_or_none(v) if isinstance(v, float) else v) for k, v in r.items()} for r in rows]}


def time_at_error(rows, method, target=1e-6):
    """Wall time at error = target by log-log interpolation of a method's sweep (None if the
    sweep does not reach it)."""
    pts = sorted((r["error"], r["time_s"]) for r in rows if r["method"] == method and r.get("error"))
    if not pts or pts[0][0] > target:
        return None
    for (e0, t0), (e1, t1) in zip(pts, pts[1:]):
        if e0 <= target <= e1:
            if e1 == e0:
                return t0
            w = (math.log(target) - math.log(e0)) / (math.log(e1) - math.log(e0))
            return math.exp(math.log(t0) + w * (math.log(t1) - math.log(t0)))
    return pts[-1][1] if pts[-1][0] <= target else None


def summary(res, target=1e-6):
    rows = res["rows"]
    methods = sorted({r["method"] for r in rows})
    times = {m: time_at_error(rows, m, target) for m in methods}
    ours = {m: v for m, v in times.items() if v is not None and not m.startswith("scipy.")}
    peers = {m: v for m, v in times.items() if v is not None and m.startswith("scipy.")}
    out = {"target_error": target, "time_at_target": times}
    if ours:
        best = min(ours, key=ours.get)
        out["best_engine"] = best
    if ours and peers:
        bp = min(peers, key=peers.get)
        out["best_scipy"] = bp
        out["speedup_best_vs_best_scipy"] = peers[bp] / ours[best]
    if times.get("dopri5") and times.get("dopri5-python"):
        out["speedup_compiled_vs_python_loop"] = times["dopri5-python"] / times["dopri5"]
    return out


def plot(results, out_dir):
    plt = figure()
    fig, axes = plt.subplots(1, len(results), figsize=(5.2 * len(results), 4))
    axes = np.atleast_1d(axes)
    for ax, res in zip(axes, results):
        for m in sorted({r["method"] for r in res["rows"]}):
            pts = sorted((r["error"], r["time_s"]) for r in res["rows"] if r["method"] == m and r.get("error"))
            if pts:
                e, tm = zip(*pts)
                ax.loglog(e, tm, "o-" if not m.startswith("scipy.") else "s--", label=m, ms=4)
        ax.set_xlabel("error at fixed times / sqrt(<A>)")
        ax.set_ylabel("wall time [s]")
        ax.set_title(f"{res['problem']} ({res['n_cells']} cells, t_end={res['t_end']:g})")
        ax.axvline(1e-6, color="gray", ls=":", lw=0.8)
        if res["rows"]:
            ax.legend(fontsize=7)
    return save(fig, out_dir, "work_precision.png")


def run(quick=False, out_dir=None):
    results = []
    for make in (relaxation_problem, relaxation_large_problem, driven_problem):
        res = run_problem(make(quick), quick)
        res["summary"] = summary(res)
        s = res["summary"]
        print(f"  wp {res['problem']}: time at error 1e-6: " +
              ", ".join(f"{m} {v:.3f}s" for m, v in s["time_at_target"].items() if v is not None) +
              (f"; best engine ({s['best_engine']}) / best scipy ({s['best_scipy']}) speed-up "
               f"{s['speedup_best_vs_best_scipy']:.1f}x" if "speedup_best_vs_best_scipy" in s else "") +
              (f"; compiled / Python dopri5 loop {s['speedup_compiled_vs_python_loop']:.1f}x"
               if "speedup_compiled_vs_python_loop" in s else ""), flush=True)
        results.append(res)
    out = {"problems": results}
    if out_dir is not None:
        out["figure"] = plot(results, out_dir)
    return out
