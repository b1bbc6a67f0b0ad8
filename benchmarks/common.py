"""Shared helpers: timing by medians of repeats, JSON-safe numbers, figure saving, output folders."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# where `python -m benchmarks` and `python -m benchmarks.soak` write unless told: untracked
# (.gitignore), so a run never dirties the checkout
DEFAULT_OUT = ROOT / "bench-out"
# the committed reference figures and numbers (benchmarks/README.md): written only on request
REFERENCE_OUT = ROOT / "benchmarks" / "results"
OUT_HELP = (f"output folder (default: {DEFAULT_OUT.relative_to(ROOT)}/ at the repository root, untracked; "
            f"--out {REFERENCE_OUT.relative_to(ROOT)} refreshes the committed reference results)")


def median_time(fn, *, repeats=7, min_time=0.02, max_inner=100_000, clock=time.perf_counter):
    """Median wall time of one call of fn, from `repeats` batches each lasting >= min_time.

    The machine is shared, so a median over batches (not a mean) is reported.  With
    ``clock=time.thread_time`` it is the CPU time of the calling thread instead: the time a
    single-threaded kernel computes, without the time other jobs held the core (on a loaded
    machine wall time counts those too; threaded kernels need wall time).
    """
    fn()  # warm-up: compilation and caches
    n = 1
    while True:
        t0 = clock()
        for _ in range(n):
            fn()
        el = clock() - t0
        if el >= min_time or n >= max_inner:
            break
        n = min(max_inner, max(2 * n, int(n * 1.5 * min_time / max(el, 1e-9))))
    ts = []
    for _ in range(repeats):
        t0 = clock()
        for _ in range(n):
            fn()
        ts.append((clock() - t0) / n)
    return float(np.median(ts))


def finite_or_none(x):
    """A JSON-safe float (None for NaN/inf)."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, out_dir, name):
    path = out_dir / name
    from vmenv.data.atomic import savefig

    savefig(fig, path, dpi=110, bbox_inches="tight")
    figure().close(fig)
    return str(path)
