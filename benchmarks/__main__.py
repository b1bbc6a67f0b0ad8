"""``python -m benchmarks [--quick] [--out DIR] [--peers] [--only NAME ...] [--soak N]``.

Writes one PNG per figure and ``results.json`` with every number into DIR (default
``bench-out/`` at the repository root, untracked; ``--out benchmarks/results`` only to
refresh the committed reference figures).
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

from . import common

PIECES = ("engine", "work_precision", "scaling", "relaxation", "stiff_scale", "peers", "skips", "soak",
          "ordinary_scenes", "fuzz", "demo")


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    p.add_argument("--quick", action="store_true", help="small sizes and sweeps (a few minutes)")
    p.add_argument("--out", type=Path, default=common.DEFAULT_OUT, help=common.OUT_HELP)
    p.add_argument("--peers", action="store_true", help="create benchmarks/.venv-tyssue if missing and measure tyssue")
    p.add_argument("--only", nargs="+", choices=PIECES, help="run only these pieces")
    p.add_argument("--soak", type=int, default=None, help="scenes in the soak piece (default 1000, --quick 100; "
                   "the full 10,000 run: python -m benchmarks.soak)")
    p.add_argument("--seeds", type=int, default=None, help="tissues per scene in the relaxation piece (default 3, "
                   "--quick 1): its ratios are medians over them")
    a = p.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    import numba

    import vmenv

    res = {"quick": a.quick, "machine": {"python": platform.python_version(), "numba": numba.__version__,
                                         "cpus": __import__("os").cpu_count(), "platform": platform.platform()},
           "vmenv": vmenv.__version__}
    t0 = time.perf_counter()
    for name in a.only or PIECES:
        print(f"[{name}]", flush=True)
        t = time.perf_counter()
        if name == "engine":
            from . import engine as m
            res[name] = m.run(a.quick, a.out)
        elif name == "work_precision":
            from . import work_precision as m
            res[name] = m.run(a.quick, a.out)
        elif name == "scaling":
            from . import scaling as m
            res[name] = m.run(a.quick, a.out)
        elif name == "relaxation":
            from . import relaxation as m
            res[name] = m.run(a.quick, a.out, seeds=a.seeds)
        elif name == "stiff_scale":
            from . import stiff_scale as m
            res[name] = m.run(a.quick, a.out)
        elif name == "peers":
            from . import peers as m
            res[name] = m.run(a.quick, install=a.peers)
        elif name == "skips":
            from . import skips as m
            res[name] = m.run(a.quick, a.out)
        elif name == "soak":
            from . import soak as m
            n = a.soak if a.soak is not None else (100 if a.quick else 1000)
            res[name] = m.run(n, progress=False)
            print(f"  soak: {res[name]['counts']}")
            for kind, c in res[name]["completion"].items():
                print(f"  soak {kind}: {c['completed']}/{c['n']} completed")
        elif name == "ordinary_scenes":
            from . import ordinary_scenes as m
            res[name] = m.run(a.quick, a.out)
        elif name == "demo":
            from . import demo as m
            res[name] = m.run(a.quick)
        elif name == "fuzz":
            from . import fuzz as m
            res[name] = m.run(3 if a.quick else 10)
        res.setdefault("wall_s", {})[name] = time.perf_counter() - t
    res["total_wall_s"] = time.perf_counter() - t0
    path = a.out / "results.json"
    from vmenv.data.jsonio import write_json

    write_json(path, res, indent=1)
    print(f"wrote {path}")
    return res


if __name__ == "__main__":
    main()
