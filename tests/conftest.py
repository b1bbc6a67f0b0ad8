"""Shared fixtures: small heterogeneous tissues of every border kind."""

import os

# no "compiling kernels" notice in the tests' processes and subprocesses (tests that read
# stderr would see it on a cold cache); tests/test_cli_basics.py checks the notice itself
os.environ.setdefault("VMENV_QUIET", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import vmenv  # noqa: E402
from vmenv import generate  # noqa: E402


def randomise(t, rng, *, ka=(0.2, 5.0), a0=(0.6, 1.4), kl=(0.2, 2.0), p0=(3.3, 3.9)):
    """Per-cell random parameters (log-uniform K_A), L0 from a random target shape index."""
    n = t.n_cells
    k_a = np.exp(rng.uniform(np.log(ka[0]), np.log(ka[1]), n))
    a_0 = rng.uniform(*a0, n)
    return t.replace(K_A=k_a, A0=a_0, K_L=rng.uniform(*kl, n), L0=rng.uniform(*p0, n) * np.sqrt(a_0))


def heterogeneous(n=30, seed=3, border=None, line_tension=0.0):
    """The heterogeneous Voronoi tissue of the gauge and degeneracy tests: periodic (border
    None) or a free patch (border "free", "fixed" or "driven", a slow dilation), K_A, A0,
    K_L and L0 drawn per cell from ``seed``; optional border line tension."""
    rng = np.random.default_rng(seed)
    t = generate.periodic_voronoi(n, seed=rng, lloyd=3) if border is None else \
        generate.voronoi_patch(n, seed=rng, lloyd=3)
    a0 = rng.uniform(0.8, 1.2, n)
    t = t.replace(K_A=rng.uniform(0.5, 2.0, n), A0=a0, K_L=rng.uniform(0.5, 1.5, n),
                  L0=3.5 * np.sqrt(a0) * rng.uniform(0.95, 1.05, n))
    if border in ("fixed", "driven"):
        kw = {}
        if border == "driven":
            kw["border_velocity"] = lambda r, time: 0.05 * r  # a slow dilation
        t = t.replace(border=border, **kw)
    if line_tension:
        t = t.replace(line_tension=line_tension)
    return t


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def periodic_tissue(rng):
    return randomise(generate.periodic_voronoi(30, seed=3, lloyd=2), rng)


@pytest.fixture
def free_tissue(rng):
    return randomise(generate.voronoi_patch(30, seed=4, lloyd=2), rng)


def central_difference_forces(t, h=1e-6):
    """-dE/dr by central differences of vmenv.energy (independent of the force kernels)."""
    d = t.dynamics()
    v = np.array(t.vertices)
    g = np.zeros_like(v)
    for i in range(v.shape[0]):
        for k in range(2):
            vp = v.copy()
            vp[i, k] += h
            vm = v.copy()
            vm[i, k] -= h
            g[i, k] = -(d.energy(vp) - d.energy(vm)) / (2 * h)
    return g


EPS = np.finfo(float).eps


def step_time_resolution(n_steps, rtol):
    """Relative resolution of an adaptive run's clock when two paths round differently.

    The error estimate is a difference of two solutions that agree to about rtol, so its
    relative round-off is eps / rtol; each accepted step size inherits that, and event
    times are sums of up to n_steps of them."""
    return max(n_steps, 1) * EPS / rtol


def global_error_bound(rtol, tissue):
    """What two runs, each within 3 rtol sqrt(<A>) of the exact solution (the accuracy that
    tests/test_stepper.py asserts for dopri5), may differ by."""
    return 2 * 3 * rtol * np.sqrt(np.mean(tissue.areas()))


NUDGE = 1e-12  # relative size of the vertex perturbations that make a family of one scene


def nudged(t, k, rel=NUDGE):
    """t with every vertex moved by ``rel`` sqrt(<A>) times standard normal draws of seed k
    (k = 0: t itself).  A chaotic run's history depends on the last bits of rounding, which
    differ between CPUs and builds; the runs of such nudges are the nearby histories another
    machine may take, so a test asks how many of them complete instead of asking one to."""
    if k == 0:
        return t
    ell = float(np.sqrt(np.mean(t.areas())))
    rng = np.random.default_rng(k)
    return t.replace(vertices=t.vertices + rel * ell * rng.standard_normal(t.vertices.shape))


def euler_characteristic(t):
    return t.n_vertices - t.n_edges + t.n_cells


def assert_valid_mesh(t):
    """Every cell a simple counter-clockwise polygon (raises otherwise)."""
    t.validate()
    assert np.all(t.areas() > 0)
    assert np.all(np.isfinite(t.vertices))


__all__ = ["randomise", "nudged", "NUDGE", "step_time_resolution", "global_error_bound", "EPS", "central_difference_forces", "euler_characteristic", "assert_valid_mesh", "vmenv"]


def edited_netcdf(source, tmp_path, edit):
    """A copy of the netCDF file ``source`` as tmp_path/edited.nc, changed in place by
    ``edit(h5netcdf.File)``: a crafted file for the readers' tests."""
    import shutil

    import h5netcdf

    p = tmp_path / "edited.nc"
    shutil.copyfile(source, p)
    with h5netcdf.File(p, "a") as f:
        edit(f)
    return p
