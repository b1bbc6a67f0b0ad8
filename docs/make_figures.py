"""Make the figures of the docs (committed PNGs in docs/img/).

Run from the repository root:  ``.venv/bin/python docs/make_figures.py``.
The gauge figure: one heterogeneous tissue seen in two gauges.  Pressures shift by P0, the
relative pressure and every force do not.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import vmenv  # noqa: E402
from vmenv import gauge, generate, observables as obs, render  # noqa: E402

OUT = Path(__file__).resolve().parent / "img"


def gauge_figure(path):
    """Three panels: P_c in gauge P_g, P_c in gauge P_g + P0, and dP_c (the same in both)."""
    n = 60
    t = generate.periodic_voronoi(n, seed=4, lloyd=3)
    types = generate.assign_types(n, 2, seed=4, fractions=(0.7, 0.3))
    t = t.replace(K_A=np.where(types == 1, 4.0, 1.0), A0=np.where(types == 1, 0.8, 1.1), cell_types=types)
    t = vmenv.relax(t, ftol=1e-8).tissue
    P0 = 0.5
    s = gauge.transform(t, P0)
    df = np.max(np.abs(vmenv.forces(s) - vmenv.forces(t)))
    p_t, p_s = obs.pressure(t), obs.pressure(s)
    lim = float(max(np.abs(p_t).max(), np.abs(p_s).max()))
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.6))
    panels = [
        (t, p_t, f"$P_c$, gauge $P_g$ = {gauge.gauge_pressure(t):.3f}"),
        (s, p_s, f"$P_c$ after $A_{{0c}} \\to A_{{0c}} + P_0/K_{{Ac}}$, $P_0$ = {P0}"),
        (t, obs.relative_pressure(t), "$\\Delta P_c = P_c - \\langle P_c \\rangle$ (both gauges)"),
    ]
    for ax, (tis, values, title) in zip(axes, panels):
        render.draw(tis, values, ax=ax, colorbar=False, centered=False, title=title)
        ax.collections[0].set_clim(-lim, lim)
    fig.colorbar(axes[0].collections[0], ax=axes, shrink=0.8, label="pressure")
    fig.suptitle(f"same tissue, same forces (max |F' - F| = {df:.1e}); pressures shift by $P_0$", y=0.98)
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)
    return path


def main(argv=None):
    OUT.mkdir(parents=True, exist_ok=True)
    print(gauge_figure(OUT / "gauge.png"))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
