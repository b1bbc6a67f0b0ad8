"""The long numerical stress test: run seeded hard scenes (:mod:`benchmarks.stress`) and count
outcomes.  ``python -m benchmarks.soak --n 10000 [--seed0 0] [--out DIR]``.

NaN escapes, invalid meshes and unexpected exceptions must be 0; every such scene is listed
with its seed (``benchmarks.stress.make_scene(seed)`` rebuilds it).  Completions are counted
per kind and in the classes of :func:`benchmarks.stress.completion`: ``ordinary`` (the
must-hold: 95%), ``ordinary_t1_on``, ``fixed_topology`` (T1s off: a clean error that says a
topological change was needed, confirmed by the T1-on twin, is the right answer; any other
failure there is an engine failure and counts against ``ordinary``) and ``provoked``.  Every
ordinary failure is listed with its cause (``ordinary_failures``).
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from pathlib import Path

from benchmarks.stress import FAILURES, PROVOKED, completion, count, make_scene, run_scene
from vmenv.data.jsonio import write_json

from . import common


def run(n=10_000, seed0=0, progress=True, checkpoint=None):
    """Run scenes seed0 .. seed0+n-1; with checkpoint (a path) the partial result is written
    every 200 scenes, so a long soak can be read while it runs."""
    t0 = time.perf_counter()
    outcomes = []
    for k in range(n):
        outcomes.append(run_scene(make_scene(seed0 + k)))
        if progress and (k + 1) % 200 == 0:
            print(f"  soak {k + 1}/{n}: {count(outcomes)}", flush=True)
        if checkpoint is not None and (k + 1) % 200 == 0:
            write_json(checkpoint, _summary(outcomes, n, seed0, t0), indent=1)
    return _summary(outcomes, n, seed0, t0)


def _summary(outcomes, n, seed0, t0):
    by_kind = Counter((o.kind, o.status) for o in outcomes)
    errors = [o.error for o in outcomes if o.error is not None]
    res = {
        "n_scenes": len(outcomes),
        "n_planned": n,
        "seed0": seed0,
        "counts": count(outcomes),
        "completion": completion(outcomes),
        "by_kind": {f"{k}/{s}": v for (k, s), v in sorted(by_kind.items())},
        "failures": [{"seed": o.seed, "kind": o.kind, "status": o.status, "message": o.message}
                     for o in outcomes if o.status in FAILURES][:50],
        # every ordinary scene that did not complete (bar the fixed-topology ones whose right
        # answer was the topological error), with its cause
        "ordinary_failures": [{"seed": o.seed, "kind": o.kind, "t1": o.details.get("t1"), "status": o.status,
                               "message": o.message} for o in outcomes
                              if o.kind not in PROVOKED and o.status != "completed"
                              and not o.details.get("topology_needed")],
        "topology_needed_seeds": [o.seed for o in outcomes if o.details.get("topology_needed")],
        "inaccurate": [{"seed": o.seed, "kind": o.kind, "error_in_rtol_ell": o.error}
                       for o in outcomes if o.status == "inaccurate"][:50],
        "outgrew_box_seeds": [o.seed for o in outcomes if o.status == "outgrew_box"][:50],
        "checked_error_max_in_ell": max(errors) if errors else None,
        "n_error_checked": len(errors),
        "wall_s": time.perf_counter() - t0,
    }
    return res


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--n", type=int, default=10_000)
    p.add_argument("--seed0", type=int, default=0)
    p.add_argument("--out", type=Path, default=common.DEFAULT_OUT, help=common.OUT_HELP)
    a = p.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    path = a.out / f"soak_{a.seed0}.json"
    res = run(a.n, a.seed0, checkpoint=path)
    write_json(path, res, indent=1)
    print(json.dumps({k: res[k] for k in ("n_scenes", "counts", "wall_s")}, indent=1))
    for kind, c in res["completion"].items():
        rate = "-" if c["rate"] is None else f"{100 * c['rate']:.1f}%"
        tag = " (built to fail)" if c.get("provoked") else ""
        if "topology_needed" in c:
            tag = (f"; {c['topology_needed']} clean 'topological change needed' errors (the right answer), "
                   f"{c['engine_failures']} engine failures")
        print(f"  {kind:15s} {c['completed']:5d}/{c['n']:5d} completed {rate}{tag}")


if __name__ == "__main__":
    main()
