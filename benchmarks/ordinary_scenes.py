"""Ordinary scenes, as a modeller runs them (issue 14): do they complete?

Kinds (each integrated with the defaults: dopri5, T1s and T2s on):

``periodic_raw``      periodic_voronoi(n, lloyd=2), K_A log-normal (sigma 0.5), A0 = 1, K_L = 1,
                      p0 in {3.7, 3.9, 4.1}, to t_end;
``periodic_relaxed``  the same after ``relax()``;
``patch_tension``     voronoi_patch(n, lloyd=2), line tension 0.5, p0 in {3.7, 4.0};
``patch_shear``       a relaxed patch (line tension 0.5) under an AffineFlow pure shear, rate 0.05;
``relax_floppy``      ``relax`` on periodic_voronoi(64), K_A = 1, A0 = 1, K_L = 0.1, L0 = 4.7.

Every run goes in its own process with a wall-time budget; a run that overruns it is
reported as ``timeout`` (a failure), never waited for.  Printed per kind: completion rate,
topological events per unit time, median and max wall time, and each failure's reason.

With ``--rtols`` (e.g. ``--rtols 1e-5 1e-6 1e-7``) every integrated kind runs at each
tolerance and a last table prints the T1s (and T2s) per unit time of each kind at each rtol,
with the event count (its Poisson spread, sqrt(n), is the noise to judge the rates by): once
the integration is converged the rate of topological events should not depend on rtol.

``python -m benchmarks --only ordinary_scenes`` (``--quick``: fewer seeds), or
``python -m benchmarks.ordinary_scenes --seeds 5 --kinds periodic_raw``, or
``python -m benchmarks.ordinary_scenes --seeds 1 --kinds periodic_raw patch_tension patch_shear
--rtols 1e-5 1e-6 1e-7``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time

import numpy as np

KINDS = ("periodic_raw", "periodic_relaxed", "patch_tension", "patch_shear", "relax_floppy")
BUDGET_S = {"periodic_raw": 60.0, "periodic_relaxed": 90.0, "patch_tension": 60.0, "patch_shear": 90.0,
            "relax_floppy": 30.0}


def periodic_scene(seed, p0, n=100):
    from vmenv import generate

    t = generate.periodic_voronoi(n, seed=seed, lloyd=2, p0=p0)
    rng = np.random.default_rng(seed + 1000)
    return t.replace(K_A=rng.lognormal(0.0, 0.5, t.n_cells), A0=1.0, K_L=1.0, L0=p0)


def patch_scene(seed, p0, n=80, tension=0.5):
    from vmenv import generate

    t = generate.voronoi_patch(n, seed=seed, lloyd=2, p0=p0)
    return t.replace(line_tension=tension)


def shear_scene(seed, p0=3.8, n=80, rate=0.05):
    from vmenv import AffineFlow, relax

    t = relax(patch_scene(seed, p0, n)).tissue
    c = t.vertices[t.border_vertices].mean(axis=0)
    flow = AffineFlow([[rate, 0.0], [0.0, -rate]], v0=(-rate * c[0], rate * c[1]))
    return t.replace(border="driven", border_velocity=flow)


def floppy_scene(seed, n=64):
    from vmenv import generate

    t = generate.periodic_voronoi(n, seed=seed)
    return t.replace(K_A=1.0, A0=1.0, K_L=0.1, L0=4.7)


RTOL = 1e-6  # integrate's default


def scenes(kind, seeds, rtol=RTOL):
    """(kind, seed, p0, t_end, rtol) of every run of a kind."""
    if kind in ("periodic_raw", "periodic_relaxed"):
        return [(kind, s, p0, 30.0, rtol) for s in seeds for p0 in (3.7, 3.9, 4.1)]
    if kind == "patch_tension":
        return [(kind, s, p0, 20.0, rtol) for s in seeds for p0 in (3.7, 4.0)]
    if kind == "patch_shear":
        return [(kind, s, 3.8, 10.0, rtol) for s in seeds]
    return [(kind, s, 4.7, 0.0, rtol) for s in seeds]


def run_one(spec):
    """One run: (status, message, n_t1, n_t2, t_end, wall seconds, valid); never raises."""
    kind, seed, p0, t_end, rtol = spec
    import vmenv
    from vmenv import relax
    from vmenv.errors import SimulationError

    t0 = time.perf_counter()
    try:
        if kind == "relax_floppy":
            r = relax(floppy_scene(seed), ftol=1e-9)
            e = vmenv.energy(r.tissue) / r.tissue.n_cells
            ok = r.converged and e < 1e-10
            _valid(r.tissue)
            msg = f"E/cell {e:.2e}, {r.n_iter} it" + ("" if r.converged else f", {getattr(r, 'reason', '')}")
            return ("completed" if ok else "not_converged", msg, len(r.t1_events), 0, 0.0,
                    time.perf_counter() - t0, True)
        if kind == "periodic_raw":
            t = periodic_scene(seed, p0)
        elif kind == "periodic_relaxed":
            t = relax(periodic_scene(seed, p0)).tissue
        elif kind == "patch_tension":
            t = patch_scene(seed, p0)
        else:
            t = shear_scene(seed, p0)
        tr = vmenv.integrate(t, t_end, rtol=rtol)
        _valid(tr.tissue)
        n2 = len(getattr(tr, "t2_events", []))
        return "completed", "", tr.n_t1, n2, t_end, time.perf_counter() - t0, True
    except SimulationError as exc:
        return "error", str(exc)[:160], 0, 0, float(exc.time or 0.0), time.perf_counter() - t0, True
    except Exception as exc:  # noqa: BLE001 - everything else is a failure worth reporting
        return "unexpected", f"{type(exc).__name__}: {exc}"[:160], 0, 0, 0.0, time.perf_counter() - t0, False


def _valid(t):
    t.validate()


def _run_with_budget(spec, budget):
    ctx = mp.get_context("spawn")
    with ctx.Pool(1) as pool:
        job = pool.apply_async(run_one, (spec,))
        try:
            return job.get(timeout=budget)
        except mp.TimeoutError:
            pool.terminate()
            return "timeout", f"over the wall-time budget of {budget:.0f} s", 0, 0, 0.0, budget, True


def run(quick, out=None, kinds=KINDS, n_seeds=None, rtols=(RTOL,)):
    n_seeds = n_seeds or (2 if quick else 5)
    seeds = list(range(1, n_seeds + 1))
    res = {}
    for rtol in rtols:
        tag = "" if len(rtols) == 1 else f" rtol={rtol:g}"
        for kind in kinds:
            if kind == "relax_floppy" and rtol != rtols[0]:
                continue  # relax has no rtol
            res[kind + tag] = _run_kind(kind, seeds, rtol)
    if len(rtols) > 1:
        _print_rates(res, kinds, rtols)
    return res


def _print_rates(res, kinds, rtols):
    print("topological events per unit time (completed runs; n = events) by rtol:")
    print("  " + f"{'kind':17s}" + "".join(f"{f'rtol={r:g}':>24s}" for r in rtols))
    for kind in kinds:
        if kind == "relax_floppy":
            continue
        cells = []
        for r in rtols:
            d = res[f"{kind} rtol={r:g}"]
            rate = "-" if d["t1_per_time"] is None else f"T1 {d['t1_per_time']:.2f} (n={d['n_t1']})"
            cells.append(f"{rate:>24s}")
        print(f"  {kind:17s}" + "".join(cells), flush=True)


def _run_kind(kind, seeds, rtol):
    """Every run of a kind at one rtol, printed as it ends, and the kind's summary."""
    rows = []
    for spec in scenes(kind, seeds, rtol):
        r = _run_with_budget(spec, BUDGET_S[kind])
        rows.append((spec, r))
        status, msg, n1, n2, t_end, wall, _ = r
        print(f"  {kind:17s} seed {spec[1]} p0 {spec[2]}: {status:13s} {wall:6.1f} s  T1 {n1:4d} T2 {n2:3d}  {msg}",
              flush=True)
    done = [r for _, r in rows if r[0] == "completed"]
    span = sum(r[4] for r in done)
    walls = [r[5] for _, r in rows]
    d = {
        "runs": len(rows), "completed": len(done), "rate": len(done) / max(1, len(rows)), "rtol": rtol,
        "n_t1": sum(r[2] for r in done), "n_t2": sum(r[3] for r in done),
        "t1_per_time": sum(r[2] for r in done) / span if span else None,
        "t2_per_time": sum(r[3] for r in done) / span if span else None,
        "wall_median_s": float(np.median(walls)), "wall_max_s": float(np.max(walls)),
        "failures": [{"seed": s[1], "p0": s[2], "status": r[0], "message": r[1]} for s, r in rows
                     if r[0] != "completed"],
    }
    print(f"{kind} (rtol {rtol:g}): {d['completed']}/{d['runs']} completed ({100 * d['rate']:.0f}%), "
          f"wall median {d['wall_median_s']:.1f} s max {d['wall_max_s']:.1f} s, "
          f"T1/time {d['t1_per_time']}, T2/time {d['t2_per_time']}", flush=True)
    return d


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.ordinary_scenes", description=__doc__)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--kinds", nargs="+", choices=KINDS, default=list(KINDS))
    p.add_argument("--rtols", nargs="+", type=float, default=[RTOL],
                   help="run the integrated kinds at each of these tolerances and print the event rates side by side")
    a = p.parse_args(argv)
    run(False, kinds=a.kinds, n_seeds=a.seeds, rtols=tuple(a.rtols))


if __name__ == "__main__":
    main()
