"""Engine quick start: build, relax, integrate, measure, save, draw.

    .venv/bin/python examples/engine_quickstart.py [OUT_DIR]

With VMENV_QUICK=1 (the test suite) it runs a small tissue for a short time.
"""

import os
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import vmenv  # noqa: E402
from vmenv import gauge, generate, io, observables as obs, render  # noqa: E402

QUICK = os.environ.get("VMENV_QUICK") == "1"
N_CELLS, T_END = (20, 1.0) if QUICK else (150, 20.0)


def build(n_cells, seed=1):
    """Two cell types: a stiff, small minority among soft, large cells."""
    t = generate.periodic_voronoi(n_cells, seed=seed, lloyd=3)
    types = generate.assign_types(n_cells, 2, seed=seed, fractions=(0.7, 0.3))
    a0 = np.where(types == 1, 0.8, 1.1)
    return t.replace(K_A=np.where(types == 1, 4.0, 1.0), A0=a0, L0=3.6 * np.sqrt(a0), cell_types=types)


def main(out):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t = vmenv.relax(build(N_CELLS), ftol=1e-6).tissue
    with io.TrajectoryWriter(out / "trajectory.nc", t, gauge="zpg") as writer:
        traj = vmenv.integrate(t, T_END, save_every=T_END / 5, gauge="zpg", on_save=writer)
        writer.finish(traj)
    final = traj.tissue
    dp = obs.relative_pressure(final)
    print(f"{final.n_cells} cells, {traj.n_steps} steps, {traj.n_t1} T1s")
    print(f"shape index q = {obs.shape_index(final):.4f} (gauge invariant)")
    print(f"gauge pressure P_g = {gauge.gauge_pressure(final):.4f}; <P_c> = {obs.pressure(final).mean():.2e} (ZPG)")
    for k in np.unique(final.cell_types):
        print(f"  type {k}: mean relative pressure {dp[final.cell_types == k].mean():+.4f}")
    io.save_tissue(out / "final.npz", final)
    io.write_vtp(out / "final.vtp", final)
    ax = render.draw(final, dp, label="relative pressure", title=f"t = {T_END:g}")
    ax.figure.savefig(out / "final.png", dpi=100)
    plt.close(ax.figure)
    print(f"wrote {out}/trajectory.nc, final.npz, final.vtp, final.png")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "quickstart-out"))
