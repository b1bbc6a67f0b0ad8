"""relax(method="lbfgs")'s block-diagonal preconditioner on periodic tissues: the same minimum
as Newton's in fewer iterations than without it.  (Its blocks and their inverse are tested
in test_hessian.py.)"""

import numpy as np
import pytest

import vmenv
from vmenv import generate
from vmenv.dynamics import minimize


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
    # 995 against 1,294 iterations (0.77) at 400 cells, where its effect is smallest; 643 against
    # 2,064 at 1,600 cells (benchmarks/relaxation.py), too slow to build here
    assert pre < 0.85 * plain
