"""``vmenv observables FILE``: a tissue's observables in two gauges, side by side.

``FILE`` is a saved tissue (``.npz``) or a trajectory (``.nc``, last frame unless
``--frame``).  The *raw* column uses the target areas as stored; the *ZPG* column the
zero-average-pressure gauge at this configuration (:func:`vmenv.gauge.zpg`).  Gauge-invariant
observables (positions, areas, perimeters, relative pressure, shape index...) agree in both
columns; pressure, stress and the target shape index ``p0`` do not.
"""

from __future__ import annotations


import numpy as np

from ..data.jsonio import dumps
from . import UserError


def add_arguments(p):
    p.add_argument("file", help="tissue (.npz) or trajectory (.nc)")
    p.add_argument("--frame", type=int, default=-1, help="frame of a trajectory (default: the last)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")


def _summary(value):
    """Scalars as they are; per-cell arrays as their mean and standard deviation."""
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        return {"value": float(a)}
    if a.ndim == 1:
        return {"mean": float(a.mean()), "std": float(a.std())}
    return {"mean": [float(x) for x in a.mean(axis=0).ravel()]}


def observables_in_gauges(t):
    """{name: (raw summary, ZPG summary, gauge_invariant)} for the tissue ``t``."""
    from ..physics import gauge, observables as obs

    z = gauge.zpg(t)
    rows = {}
    for name, invariant in obs.GAUGE_INVARIANT.items():
        fn = getattr(obs, name)
        rows[name] = (_summary(fn(t)), _summary(fn(z)), invariant)
    if "p0" not in rows:
        p0 = lambda s: s.L0 / np.sqrt(np.abs(s.A0))  # noqa: E731 - target shape index, gauge dependent
        rows["p0"] = (_summary(p0(t)), _summary(p0(z)), False)
    rows["gauge_pressure"] = (_summary(gauge.gauge_pressure(t)), _summary(gauge.gauge_pressure(z)), False)
    return rows


def _fmt(s):
    if "value" in s:
        return f"{s['value']:.6g}"
    if isinstance(s["mean"], list):
        return "[" + ", ".join(f"{x:.4g}" for x in s["mean"]) + "]"
    return f"{s['mean']:.6g} ± {s['std']:.3g}"


def run(args) -> int:
    from ..data import io

    path = args.file
    try:
        t = io.load_tissue(path, frame=args.frame)
    except IsADirectoryError:
        raise UserError(f"{path}: is a folder, not a tissue file") from None
    if not hasattr(t, "K_A"):
        raise UserError(f"{path}: not a tissue")
    rows = observables_in_gauges(t)
    if args.json:
        # standard JSON (a non-finite value is null), like every JSON the project writes
        print(dumps({k: {"raw": r, "zpg": z, "gauge_invariant": inv} for k, (r, z, inv) in rows.items()}))
        return 0
    print(f"{path}: {t.n_cells} cells, {t.n_vertices} vertices, border {t.border}")
    print("per-cell quantities: mean ± std over cells; tensors: mean components")
    width = max(len(k) for k in rows)
    print(f"{'observable':<{width}}  {'raw gauge':>24}  {'ZPG (<P>=0)':>24}  invariant")
    for name, (raw, zpg, inv) in rows.items():
        print(f"{name:<{width}}  {_fmt(raw):>24}  {_fmt(zpg):>24}  {'yes' if inv else 'no'}")
    return 0
