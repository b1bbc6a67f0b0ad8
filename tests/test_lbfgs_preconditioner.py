"""relax(method="lbfgs")'s block-diagonal preconditioner (vmenv.kernels.hessian.diagonal_blocks,
vmenv.kernels.lbfgs.block_preconditioner): the blocks are the analytic Hessian's, the
preconditioner is their positive-definite inverse, and the preconditioned L-BFGS reaches
Newton's minimum in fewer iterations than the unpreconditioned one."""

import numpy as np
import pytest

import vmenv
from vmenv import generate
from vmenv.dynamics import minimize
from vmenv.hessian import hessian
from vmenv.kernels import hessian as kh
from vmenv.kernels import lbfgs as kl


def _heterogeneous(t, seed, line_tension=False):
    rng = np.random.default_rng(seed)
    n = t.n_cells
    t = t.replace(K_A=10 ** rng.uniform(-1, 1, n), A0=rng.uniform(0.5, 1.5, n), K_L=rng.uniform(0.2, 2, n),
                  L0=rng.uniform(2.0, 4.5, n))
    if line_tension:
        t = t.replace(line_tension=rng.uniform(0.1, 1.0, t.border_segments.shape[0]))
    return t


def _blocks(t):
    d = t.dynamics()
    d.update_geometry(np.array(t.vertices, dtype=np.float64))
    out = np.empty((t.n_vertices, 2, 2))
    kh.diagonal_blocks(d.ptr, d.he_edge, d.he_sign, d.edges, d.ev, d.area, d.perim, d.ka, d.target_areas(), d.kl,
                       d.l0, d.ext, d.use_ext, out)
    return out


@pytest.mark.parametrize("case", ["periodic", "free_line_tension"])
def test_diagonal_blocks_are_the_hessians(case):
    if case == "periodic":
        t = _heterogeneous(generate.periodic_voronoi(30, seed=1), 0)
    else:
        t = _heterogeneous(generate.voronoi_patch(20, seed=2), 1, line_tension=True)
    h = hessian(t).toarray()
    ref = np.array([h[2 * v:2 * v + 2, 2 * v:2 * v + 2] for v in range(t.n_vertices)])
    got = _blocks(t)
    assert np.max(np.abs(got - ref)) <= 1e-12 * np.max(np.abs(ref))


def test_block_preconditioner_is_the_positive_definite_inverse_of_the_blocks():
    # far from a minimum (random targets): some blocks are indefinite
    t = _heterogeneous(generate.periodic_voronoi(30, seed=4), 3)
    blocks = _blocks(t)
    lam = np.linalg.eigvalsh(blocks)
    assert np.any(lam < 0), "the scene should have indefinite blocks"
    d = t.dynamics()
    d.update_geometry(np.array(t.vertices, dtype=np.float64))
    mesh, params, scratch = d.kernel_tables()
    held = np.array([3], dtype=np.int64)
    floor_rel = 1e-3
    pinv = np.empty((t.n_vertices, 3))
    kl.block_preconditioner(mesh, params, scratch, held, np.empty_like(blocks), pinv, floor_rel)
    floor = floor_rel * np.mean(np.abs(blocks[:, 0, 0]) + np.abs(blocks[:, 1, 1])) / 2
    w, v = np.linalg.eigh(blocks)
    ref = np.einsum("nij,nj,nkj->nik", v, 1.0 / np.maximum(np.abs(w), floor), v)
    ref[held] = 0.0
    got = np.stack([pinv[:, 0], pinv[:, 1], pinv[:, 1], pinv[:, 2]], axis=1).reshape(-1, 2, 2)
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12 * np.max(np.abs(ref)))
    spd = np.all(w > floor, axis=1)
    spd[held] = False
    assert spd.sum() > 10
    np.testing.assert_allclose(np.einsum("nij,njk->nik", got[spd], blocks[spd]), np.broadcast_to(np.eye(2), (spd.sum(), 2, 2)),
                               atol=1e-9)


def _scan_step(n, seed):
    t = vmenv.relax(generate.periodic_voronoi(n, seed=seed, lloyd=2, p0=3.7), ftol=1e-3).tissue
    rng = np.random.default_rng(seed)
    ell = np.sqrt(np.mean(t.areas()))
    return t.replace(vertices=t.vertices + 0.01 * ell * rng.standard_normal(t.vertices.shape), L0=3.6 * np.sqrt(t.A0))


def test_preconditioned_lbfgs_reaches_newtons_minimum_in_fewer_iterations(monkeypatch):
    """A rigidity-scan step (relaxed at p0 = 3.7, given p0 = 3.6, jittered) on three 400-cell
    tissues: the same minimum as Newton's (started near it), and fewer iterations in total than without the
    preconditioner (gamma I)."""
    pre, plain = 0, 0
    for seed in (1, 2, 3):
        t = _scan_step(400, seed)
        r = vmenv.relax(t, ftol=1e-10, t1=False, method="lbfgs", max_iter=100_000)
        # Newton from where L-BFGS was at 1e-5 (from the jittered start it can stall on a barrier)
        near = vmenv.relax(t, ftol=1e-5, t1=False, method="lbfgs", max_iter=100_000).tissue
        ref = vmenv.relax(near, ftol=1e-10, t1=False, method="newton")
        assert r.converged and ref.converged and r.max_force < 1e-10
        d = r.tissue.vertices - ref.tissue.vertices
        assert np.max(np.abs(d - d.mean(axis=0))) < 1e-7
        assert r.energies[-1] == pytest.approx(ref.energies[-1], rel=1e-12)
        pre += r.n_iter
        with monkeypatch.context() as m:
            m.setattr(minimize, "LBFGS_REFRESH", 0)
            plain += vmenv.relax(t, ftol=1e-10, t1=False, method="lbfgs", max_iter=100_000).n_iter
    assert pre < 0.75 * plain
