"""``vmenv degeneracy``: the paper's degeneracy results, computed and drawn.

Writes ``degeneracy.json`` and three figures to the output folder:

- ``force_difference.png``: |F' - F| per vertex under the gauge transformation on a free
  tissue (bulk at round-off, border not) and on a fixed-border tissue (round-off everywhere);
- ``force_change_vs_sigmaK.png``: relative force change of a uniform shift of A0 against
  the spread of K_A (linear, zero at sigma_K = 0);
- ``rigidity.png``: residual energy, shear modulus and q of energy-minimised disordered
  tissues against p0 in the gauges A0 = A_total/Nc and A0 = A_total/(4 Nc).

Every number in the JSON is recomputed on the run; nothing is hard-coded.  The module is
imported by the CLI parser, so everything heavy is imported inside the functions.
"""

from __future__ import annotations

import json
import math

import numpy as np

from . import OutputDir, UserError, add_out_arguments
from ..data.atomic import savefig
from ..data.jsonio import write_json
from ..data.provenance import provenance

DEFAULT_P0 = (3.55, 3.65, 3.75, 3.85, 3.95, 4.05)


def add_arguments(p):
    add_out_arguments(p, "degeneracy-out")
    p.add_argument("--cells", type=int, default=40, help="cells of the heterogeneous tissues (default: 40)")
    p.add_argument("--seed", type=int, default=1, help="random seed (default: 1)")
    p.add_argument("--p0", type=float, nargs="+", default=list(DEFAULT_P0),
                   help="p0 values of the rigidity scan in the gauge A0 = A_total/Nc")
    p.add_argument("--rigidity-cells", type=int, default=48, help="cells of the rigidity tissues (default: 48)")
    p.add_argument("--no-shear", action="store_true", help="skip the shear modulus (faster)")
    p.add_argument("--no-rigidity", action="store_true", help="skip the rigidity scan")
    p.add_argument("--steps", type=int, default=1000, help="minimum adaptive steps of the ZPG-vs-fixed run")


# -- tissues ----------------------------------------------------------------------------------

def heterogeneous_periodic(n_cells, seed):
    """Relaxed-ish random heterogeneous periodic tissue (all four parameters vary per cell)."""
    from ..tissue import generate

    rng = np.random.default_rng(seed)
    t = generate.periodic_voronoi(n_cells, seed=rng, lloyd=3)
    a0 = rng.uniform(0.8, 1.2, n_cells)
    return t.replace(K_A=rng.uniform(0.5, 2.0, n_cells), A0=a0, K_L=rng.uniform(0.5, 1.5, n_cells),
                     L0=3.5 * np.sqrt(a0) * rng.uniform(0.95, 1.05, n_cells))


def heterogeneous_patch(n_cells, seed, border="free"):
    """Random heterogeneous free Voronoi patch; border="fixed" holds its border."""
    from ..tissue import generate

    rng = np.random.default_rng(seed)
    t = generate.voronoi_patch(n_cells, seed=rng, lloyd=3)
    a0 = rng.uniform(0.8, 1.2, n_cells)
    t = t.replace(K_A=rng.uniform(0.5, 2.0, n_cells), A0=a0, K_L=rng.uniform(0.5, 1.5, n_cells),
                  L0=3.5 * np.sqrt(a0))
    return t if border == "free" else t.replace(border=border)


# -- computations -----------------------------------------------------------------------------

def null_space_section(t):
    from ..analysis import degeneracy as dg
    from ..tissue import generate

    rep = dg.find(t)
    hexa = generate.hexagonal(6, 6).replace(A0=0.8)
    reg = dg.find(hexa, probes="affine")
    rnd = dg.find(t, probes="affine")
    return {
        "heterogeneous_periodic": rep.summary(),
        "regular_equal_areas_uniform_K_A_overlap": reg.overlaps["uniform K_A"],
        "random_tissue_uniform_K_A_overlap": rnd.overlaps["uniform K_A"],
        "note": "probes='random' (jittered configurations) for the heterogeneous tissue; probes='affine' "
                "(equal areas stay equal) for the regular-vs-random comparison of the uniform K_A direction",
    }


def transformation_section(periodic, free, fixed, P0=0.5):
    from ..analysis import degeneracy as dg
    from ..physics import gauge

    def orbit(u):
        return gauge.transform(u, P0)

    out = {"P0": P0}
    for name, tissue in (("periodic", periodic), ("fixed_border", fixed), ("free_border", free)):
        out[name] = dg.finite_transformation_test(tissue, orbit).summary()
    out["uniform_A0_shift_periodic"] = dg.finite_transformation_test(periodic, lambda u: dg.shift_A0(u, 0.1)).summary()
    lt = dg.line_tension_compensation(free, P0)
    out["line_tension_compensation"] = {k: (v if not isinstance(v, np.ndarray) else None) for k, v in lt.items()
                                        if k != "dT"}
    return out


def sigma_section(periodic, a=0.1):
    from ..analysis import degeneracy as dg

    sigmas = np.linspace(0.0, 0.4, 9)
    s, ch, slope = dg.sigma_k_sweep(periodic.replace(K_A=1.0), sigmas, a)
    _, ch2, slope2 = dg.sigma_k_sweep(periodic.replace(K_A=1.0), sigmas, 2 * a)
    return {"a": a, "mean_area": float(np.mean(periodic.areas())), "sigma_K_over_K": s.tolist(),
            "relative_force_change": ch.tolist(), "slope": slope,
            "relative_force_change_2a": ch2.tolist(), "slope_2a": slope2}


def zpg_section(t, min_steps=1000):
    from ..dynamics.integrate import integrate

    t_end, rtol = 10.0, 1e-9
    while True:
        a = integrate(t, t_end, rtol=rtol, save_every=t_end / 10)
        if a.n_steps >= min_steps or t_end > 1e4:
            break
        t_end *= max(1.5, 1.1 * min_steps / max(a.n_steps, 1))
    b = integrate(t, t_end, rtol=rtol, save_every=t_end / 10, gauge="zpg")
    ell = math.sqrt(float(np.mean(t.areas())))
    return {"t_end": t_end, "steps_fixed": a.n_steps, "steps_zpg": b.n_steps, "t1": a.n_t1,
            "t1_times_differ_by": float(max((abs(x.time - y.time) for x, y in zip(a.t1_events, b.t1_events)),
                                            default=0.0)),
            "max_vertex_difference": float(np.max(np.abs(a.vertices - b.vertices))) / ell,
            "max_abs_mean_pressure_zpg": float(np.max(np.abs(b.mean_pressure))),
            "mean_pressure_fixed_range": [float(a.mean_pressure.min()), float(a.mean_pressure.max())]}


def rigidity_section(p0, n_cells, seed, shear):
    from ..analysis import rigidity

    scans = rigidity.scan_both_gauges(p0, n_cells=n_cells, seed=seed, shear=shear, progress=True)
    return scans, {k: v.summary() for k, v in scans.items()}


def sphere_section():
    """Tissue on a sphere: the gauge force change of the local planar approximation against
    R (slope ~ -1, tangential part ~ -2) and its absence with quasi-spherical forces or
    Girard areas (:func:`vmenv.sphere.gauge_scaling`)."""
    from ..tissue.sphere import gauge_scaling

    return json.loads(json.dumps(gauge_scaling(), default=_jsonable))


def _jsonable(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    return str(x)


# -- figures ----------------------------------------------------------------------------------

def figure_force_difference(free, fixed, path, P0=0.5):
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    from ..analysis import degeneracy as dg
    from ..physics import gauge
    from ..data import render

    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    floor = 1e-17
    tests = [(free, "free border"), (fixed, "fixed border")]
    mags = [dg.force_difference(t, lambda u: gauge.transform(u, P0))[0] for t, _ in tests]
    scale = max(dg.force_scale(t) for t, _ in tests)
    norm = LogNorm(vmin=1e-17, vmax=1.0)
    for ax, (t, label), df in zip(axes, tests, mags):
        m = np.maximum(np.hypot(df[:, 0], df[:, 1]) / scale, floor)
        render.draw(t, ax=ax, title=f"{label}: |F' - F| / force scale, P0 = {P0:g}")
        sc = ax.scatter(t.vertices[:, 0], t.vertices[:, 1], c=m, s=14, cmap="viridis", norm=norm, zorder=3)
    fig.colorbar(sc, ax=axes, shrink=0.8, label="|F' - F| / (<K_A><A><l>)")
    savefig(fig, path, dpi=110)
    plt.close(fig)


def figure_sigma(sig, path):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    s = np.array(sig["sigma_K_over_K"])
    for key, a in (("relative_force_change", sig["a"]), ("relative_force_change_2a", 2 * sig["a"])):
        ax.plot(s, sig[key], "o-", label=f"a/<A> = {a / sig['mean_area']:.2f}")
    ax.plot(s, sig["slope"] * sig["a"] / sig["mean_area"] * s, "k--", lw=0.8,
            label=f"slope {sig['slope']:.3f} x (a/<A>)(sigma_K/<K>)")
    ax.set_xlabel("sigma_K / <K_A>")
    ax.set_ylabel("rms |F' - F| / (<K_A><A><l>)")
    ax.set_title("uniform shift A0 -> A0 + a")
    ax.legend(fontsize=8)
    fig.tight_layout()
    savefig(fig, path, dpi=110)
    plt.close(fig)


def figure_rigidity(scans, path):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for label, r in scans.items():
        axes[0].semilogy(r.p0, np.maximum(r.energy, 1e-16), "o-", label=f"A0 = {label}, p0* = {r.p0_star:.3f}")
        if r.shear_modulus is not None:
            axes[1].plot(r.p0, r.shear_modulus, "o-", label=f"A0 = {label}")
        axes[2].plot(r.p0 * math.sqrt(r.a0_factor), r.q, "o-", label=f"A0 = {label}")
        axes[0].axvline(r.p0_star, color="0.5", lw=0.6, ls="--")
    axes[0].set_xlabel("p0 = L0 / sqrt(A0)")
    axes[0].set_ylabel("residual energy per cell (ZPG)")
    axes[1].set_xlabel("p0 = L0 / sqrt(A0)")
    axes[1].set_ylabel("shear modulus G")
    axes[2].set_xlabel("L0 / sqrt(A_total/Nc)")
    axes[2].set_ylabel("q = <L/sqrt(A)> (gauge invariant)")
    for ax in axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    savefig(fig, path, dpi=110)
    plt.close(fig)


def run(args) -> int:
    import matplotlib

    matplotlib.use("Agg")

    if args.cells < 12:
        raise UserError(f"--cells must be at least 12, got {args.cells}")
    if args.rigidity_cells < 12:
        raise UserError(f"--rigidity-cells must be at least 12, got {args.rigidity_cells}")
    if args.steps < 1:
        raise UserError(f"--steps must be >= 1, got {args.steps}")
    with OutputDir(args.out, overwrite=args.overwrite, command="vmenv degeneracy",
                   expected=("degeneracy.json", "*.png")) as outdir:
        result = _report(args, outdir.path)
    _print_summary(result, outdir.target)
    return 0


def _report(args, out):
    """Compute every section and write the JSON and the figures into ``out``."""
    periodic = heterogeneous_periodic(args.cells, args.seed)
    free = heterogeneous_patch(args.cells, args.seed)
    fixed = free.replace(border="fixed")
    result = {"provenance": provenance(), "n_cells": args.cells, "seed": args.seed}
    result["null_space"] = null_space_section(periodic)
    result["finite_transformations"] = transformation_section(periodic, free, fixed)
    result["sigma_K"] = sigma_section(periodic)
    result["zpg_vs_fixed"] = zpg_section(periodic, args.steps)
    figure_force_difference(free, fixed, out / "force_difference.png")
    figure_sigma(result["sigma_K"], out / "force_change_vs_sigmaK.png")
    if not args.no_rigidity:
        scans, result["rigidity"] = rigidity_section(np.array(args.p0), args.rigidity_cells, args.seed,
                                                     not args.no_shear)
        figure_rigidity(scans, out / "rigidity.png")
    result["sphere"] = sphere_section()
    write_json(out / "degeneracy.json", result, default=_jsonable)
    return result


def _print_summary(result, out):
    ns = result["null_space"]["heterogeneous_periodic"]
    print(f"vmenv degeneracy: {ns['n_null']} null direction(s) of {ns['n_parameters']} parameters, "
          f"null/next = {ns['null_over_next']:.2e}, gauge-orbit overlap = "
          f"{ns['overlap_with_null_space']['gauge orbit q_A = P0/K_A']:.12f}")
    print(f"  uniform A0 shift: relative force change = {result['sigma_K']['slope']:.4f} (a/<A>)(sigma_K/<K>)")
    print(f"  ZPG vs fixed run: max |dr|/ell = {result['zpg_vs_fixed']['max_vertex_difference']:.2e} after "
          f"{result['zpg_vs_fixed']['steps_fixed']} steps")
    if "rigidity" in result:
        print("  rigidity: " + ", ".join(f"A0 = {k}: p0* = {v['p0_star']:.3f}" for k, v in result["rigidity"].items()))
    print(f"  wrote {out / 'degeneracy.json'} and figures")
