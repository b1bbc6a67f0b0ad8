"""Scaling: time per full step and peak memory against N (100 to 1e5 cells; --quick to 1e4),
and the speed-up of the threaded force kernel (:mod:`vmenv.kernels.parallel`) on 2 threads.

Each size is measured as generated (cells in seed order) and after ``Tissue.renumbered()``
(cells along a Morton curve); the threaded kernel is measured on the renumbered tissue, where
each thread works on its own part of the tissue.

Peak memory is tracemalloc's peak (numpy reports its buffers to it) while building the
dynamics and taking steps: the engine's run state, not the tissue generator's.
"""

from __future__ import annotations

import os
import time
import tracemalloc

import numpy as np

from .common import figure, median_time, save

SIZES = (100, 1000, 10_000, 100_000)
QUICK_SIZES = (100, 1000, 10_000)


def _tissue(n):
    import vmenv

    return vmenv.generate.periodic_voronoi(n, seed=11, lloyd=0)


def step_and_memory(t):
    from vmenv.tissue.surgery import short_edges

    tracemalloc.start()
    d = t.dynamics()
    y = np.array(t.vertices)
    k = np.empty_like(y)
    thr = 0.02

    def step():
        d.velocity(y, 0.0, k)
        y_new = y + 1e-9 * k
        d.update_geometry(y_new)
        d.bad_cells()
        short_edges(d.ev[:, 2], thr)

    step()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return median_time(step, repeats=5), peak


def thread_speedup(t, single_calls=None):
    """Wall-time medians of the serial kernel and the threaded one on 1 and 2 threads; the
    thread CPU time of the serial kernel and the threaded one on 1 thread (their ratio, the
    threaded kernel's own overhead, holds under load, where the 2-thread wall time does not:
    each parallel region waits for the other core); the fast tail of single interleaved calls;
    and the critical path of two blocks.  single_calls: how many single calls (None: about
    2e7 vertex-evaluations' worth)."""
    import numba

    from vmenv.kernels.parallel import ParallelForces

    d = t.dynamics()
    x = np.array(t.vertices)
    out = np.empty_like(x)
    serial = median_time(lambda: d.raw_forces(x, out))
    res = {"serial_s": serial, "serial_cpu_s": median_time(lambda: d.raw_forces(x, out), clock=time.thread_time)}
    pf = ParallelForces(d)
    for nt in (1, 2):
        if nt > numba.config.NUMBA_NUM_THREADS:
            continue
        pf.n_threads = nt
        res[f"threads_{nt}_s"] = median_time(lambda: pf(x, out))
        if nt == 1:
            res["threads_1_cpu_s"] = median_time(lambda: pf(x, out), clock=time.thread_time)
            res["threads_1_over_serial_cpu"] = res["threads_1_cpu_s"] / res["serial_cpu_s"]
    if numba.config.NUMBA_NUM_THREADS >= 2:
        pf.n_threads = 2
        res.update(single_call_speedup(lambda: d.raw_forces(x, out), lambda: pf(x, out), x.shape[0], single_calls))
    res["critical_path_speedup_2"] = block_critical_path(d, x, 2)
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    res["load_average"] = os.getloadavg()[0]
    if "threads_2_s" in res:
        res["speedup_2_over_1"] = res["threads_1_s"] / res["threads_2_s"]
        res["speedup_2_over_serial"] = serial / res["threads_2_s"]
    nv = t.n_vertices
    res.update({k.replace("_s", "_ns_per_vertex"): 1e9 * v / nv for k, v in list(res.items()) if k.endswith("_s")})
    return res


def single_call_speedup(serial, threaded, n_vertices, calls=None):
    """Serial / 2-thread wall time of single calls, interleaved, at the fastest call and the
    10th percentile: on a shared machine a batch of calls is almost always interrupted by a
    wait for the other core, while the fast tail of single calls shows what the kernel does
    when both cores are free."""
    calls = calls or min(20_000, max(200, int(2e7 / n_vertices)))
    ts = np.empty((calls, 2))
    for k in range(calls):
        for m, fn in enumerate((serial, threaded)):
            t0 = time.perf_counter()
            fn()
            ts[k, m] = time.perf_counter() - t0
    lo, p10 = np.min(ts, axis=0), np.percentile(ts, 10, axis=0)
    return {"single_calls": calls, "speedup_2_fastest_call": lo[0] / lo[1], "speedup_2_p10_call": p10[0] / p10[1]}


def block_critical_path(d, x, n_blocks, rounds=15):
    """Serial time over what n_blocks threads of the threaded kernel would take with no
    waiting: each block's work in each of the three parallel regions timed alone, the slowest
    block summed over the regions.  Thread CPU time, one thread, every piece and the serial
    kernel interleaved in each round (medians over rounds), so it holds on a loaded machine,
    where the wall time of a 2-thread call mostly measures the wait for the other core."""
    import numba

    from vmenv.kernels import mesh as km
    from vmenv.kernels import parallel as kp

    numba.set_num_threads(1)
    cb, eb, vb, span_ptr, spans = kp.thread_blocks(d.ptr, d.he_edge, d.edges, x.shape[0], n_blocks)
    out = np.empty_like(x)
    regions = (
        lambda b: km.edge_vectors(x, d.edges, d.shifts, d.ev, eb[b], eb[b + 1]),
        lambda b: (km.cell_pass(d.ptr, d.he_edge, d.he_sign, d.ev, d.area, d.perim, d.flags, cb[b], cb[b + 1]),
                   kp.cell_stresses_in(d.ka, d.a0, d.kl, d.l0, d.area, d.perim, d.hp, d.tc, cb[b], cb[b + 1])),
        lambda b: kp.edge_forces_owned(d.edges, d.edge_cells, d.ev, d.hp, d.tc, d.ext, d.use_ext, 0.0, out,
                                       spans[span_ptr[b]:span_ptr[b + 1]], vb[b], vb[b + 1]))
    pieces = [lambda: d.raw_forces(x, out)] + [(lambda r, b: lambda: r(b))(r, b) for r in regions for b in range(n_blocks)]
    reps = max(1, int(5e5 / x.shape[0]))
    ts = np.empty((rounds, len(pieces)))
    for f in pieces:
        f()
    for k in range(rounds):
        for m, f in enumerate(pieces):
            t0 = time.thread_time()
            for _ in range(reps):
                f()
            ts[k, m] = time.thread_time() - t0
    med = np.median(ts, axis=0)
    return med[0] / med[1:].reshape(len(regions), n_blocks).max(axis=1).sum()


def run(quick=False, out_dir=None):
    rows = []
    for n in (QUICK_SIZES if quick else SIZES):
        t = _tissue(n)
        tr = t.renumbered()
        step, peak = step_and_memory(t)
        step_r, _ = step_and_memory(tr)
        nv = t.n_vertices
        r = {"n_cells": t.n_cells, "n_vertices": nv, "step_s": step, "step_ns_per_vertex": 1e9 * step / nv,
             "step_renumbered_ns_per_vertex": 1e9 * step_r / nv,
             "peak_bytes": int(peak), "peak_bytes_per_vertex": peak / nv}
        if n >= 1000:
            r["threads"] = thread_speedup(tr)
        rows.append(r)
        th = r.get("threads", {})
        print(f"  scaling N={n:6d}: step {r['step_ns_per_vertex']:6.1f} ns/v ({r['step_renumbered_ns_per_vertex']:.1f} "
              f"renumbered), peak {peak / 2**20:7.2f} MiB ({r['peak_bytes_per_vertex']:.0f} B/v)"
              + (f", forces renumbered serial {th.get('serial_ns_per_vertex', float('nan')):.1f} / threaded x1 "
                 f"{th.get('threads_1_ns_per_vertex', float('nan')):.1f} / x2 "
                 f"{th.get('threads_2_ns_per_vertex', float('nan')):.1f} ns/v (x2 {th.get('speedup_2_over_serial', float('nan')):.2f}x "
                 f"serial; single calls: fastest {th.get('speedup_2_fastest_call', float('nan')):.2f}x, 10th percentile "
                 f"{th.get('speedup_2_p10_call', float('nan')):.2f}x; x1 CPU time {th['threads_1_over_serial_cpu']:.2f}x "
                 f"serial's; critical path of 2 blocks "
                 f"{th['critical_path_speedup_2']:.2f}x faster than serial; load {th['load_average']:.1f})"
                 if th else ""), flush=True)
    res = {"sizes": rows}
    if out_dir is not None:
        plt = figure()
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.5))
        nc = [r["n_cells"] for r in rows]
        a1.plot(nc, [r["step_ns_per_vertex"] for r in rows], "o-", label="full step, 1 thread")
        a1.plot(nc, [r["step_renumbered_ns_per_vertex"] for r in rows], "o-", label="full step, renumbered")
        th = [(r["n_cells"], r["threads"]) for r in rows if "threads" in r]
        for key, label in (("serial_ns_per_vertex", "forces, serial kernel (renumbered)"),
                           ("threads_1_ns_per_vertex", "forces, threaded kernel x1 (renumbered)"),
                           ("threads_2_ns_per_vertex", "forces, threaded kernel x2 (renumbered)")):
            pts = [(n, d[key]) for n, d in th if key in d]
            if pts:
                a1.plot(*zip(*pts), "s--", label=label)
        a1.set_xscale("log")
        a1.set_xlabel("cells")
        a1.set_ylabel("ns per vertex")
        a1.legend(fontsize=7)
        a2.loglog(nc, [r["peak_bytes"] / 2**20 for r in rows], "o-")
        a2.set_xlabel("cells")
        a2.set_ylabel("peak memory of the run state [MiB]")
        res["figure"] = save(fig, out_dir, "scaling.png")
    return res
