"""The Runge-Kutta-Chebyshev integrator (method="rkc"): its coefficients, accuracy against a
converged reference, where it wins (counts, not times), T1s and refusals.  Its order and
its T1s are tested beside rosenbrock's in tests/test_stiff.py."""

import math

import numpy as np
import pytest

import vmenv
from vmenv import generate
from vmenv.dynamics import rkc


def _stiff_tissue(nx=6, seed=0):
    rng = np.random.default_rng(seed)
    t = generate.hexagonal(nx, 2 * (nx // 2), noise=0.15, seed=1, p0=3.7)
    n = t.n_cells
    return t.replace(K_A=10 ** rng.uniform(-2, 2, n), A0=rng.uniform(0.8, 1.2, n))


def _stability(s, z):
    """R(z): one step of the s-stage method on y' = lambda y, h lambda = z, from y = 1."""
    mu, nu, mut, gt, _ = rkc.coefficients(s)
    prev2, prev = 1.0, 1.0 + mut[1] * z
    for j in range(2, s + 1):
        prev2, prev = prev, (1 - mu[j] - nu[j]) + mu[j] * prev + nu[j] * prev2 + mut[j] * z * prev + gt[j] * z
    return prev


@pytest.mark.parametrize("s", [2, 5, 20, 100])
def test_coefficients_are_second_order_and_stable_on_the_promised_interval(s):
    assert rkc.coefficients(s)[4][s] == pytest.approx(1.0, abs=1e-12)  # the last stage is at t + h
    for z in (-1e-2, -2e-3):
        r = _stability(s, z)
        # 1 + z + z^2/2 exactly up to O(z^3)
        assert abs(r - (1 + z + z * z / 2)) < 2 * abs(z) ** 3 * s ** 2
    # the largest h*rho the step-size rule gives this many stages must be stable
    beta = max(hr for hr in np.linspace(0, 0.7 * s * s, 4000) if rkc.stages_for(hr) <= s)
    zs = -np.linspace(0.0, beta, 2000)
    assert max(abs(_stability(s, z)) for z in zs) <= 1.0 + 1e-12
    # and the method is really explicit-unstable beyond a bit more than that
    assert abs(_stability(s, -1.3 * (beta + 2))) > 1.0


@pytest.mark.parametrize("rtol", [1e-4, 1e-7])
def test_rkc_agrees_with_a_converged_dopri5_reference(rtol):
    t = _stiff_tissue(nx=5)
    t_end = 5.0
    ref = vmenv.integrate(t, t_end, method="dopri5", rtol=1e-11, t1=False, save_at=[1.0, t_end])
    tr = vmenv.integrate(t, t_end, method="rkc", rtol=rtol, t1=False, save_at=[1.0, t_end])
    ell = np.sqrt(np.mean(t.areas()))
    err = np.max(np.abs(tr.vertices - ref.vertices)) / ell
    # rtol bounds the local error; the global error stays within two decades of it here
    assert 0 < err < 100 * rtol
    assert tr.method == "rkc" and tr.n_rejected <= tr.n_steps


def test_rkc_tightening_rtol_converges_at_second_order_in_evaluations():
    t = _stiff_tissue(nx=5)
    t_end = 5.0
    ref = vmenv.integrate(t, t_end, method="dopri5", rtol=1e-11, t1=False).vertices[-1]
    runs = [vmenv.integrate(t, t_end, method="rkc", rtol=r, t1=False) for r in (1e-5, 1e-7)]
    errs = [np.max(np.abs(r.vertices[-1] - ref)) for r in runs]
    assert errs[1] < errs[0] / 10
    # the Chebyshev stages grow as sqrt(h rho): at fixed rho, 100x less error costs about
    # 100^(1/3) (steps) times 100^(-1/6) (stages per step), ~2.2x more evaluations; allow 4x
    assert runs[1].n_force_evals < 4 * runs[0].n_force_evals


def test_rkc_wins_on_a_stiff_tissue_in_force_evaluations():
    t = _stiff_tissue(nx=6)
    t_end = 30.0
    ex = vmenv.integrate(t, t_end, method="dopri5", rtol=1e-4, t1=False)
    st = vmenv.integrate(t, t_end, method="rkc", rtol=1e-4, t1=False)
    assert st.n_force_evals * 5 < ex.n_force_evals
    ell = math.sqrt(np.mean(t.areas()))
    assert np.max(np.abs(st.vertices[-1] - ex.vertices[-1])) < 0.01 * ell


def test_rkc_on_a_time_dependent_driven_border_matches_dopri5():
    """A border velocity that changes in time: the inner stages must be evaluated at their
    own times (wrong stage times would leave an O(h) error)."""
    p = generate.hexagonal(6, 6, periodic=False, noise=0.1, seed=2, p0=3.5)

    def flow(r, time):
        g = 0.05 * math.cos(2.0 * time)
        return np.stack([g * r[:, 0], -g * r[:, 1]], 1)

    p = p.replace(border="driven", border_velocity=flow)
    ref = vmenv.integrate(p, 2.0, method="dopri5", rtol=1e-10, t1=False)
    tr = vmenv.integrate(p, 2.0, method="rkc", rtol=1e-7, t1=False)
    ell = math.sqrt(np.mean(p.areas()))
    assert np.max(np.abs(tr.vertices[-1] - ref.vertices[-1])) / ell < 1e-5


def test_rkc_refuses_a_sphere_naming_the_method():
    from vmenv.sphere import spherical_voronoi

    s = spherical_voronoi(30, 1.8, seed=5, lloyd=1)
    with pytest.raises(ValueError, match="rkc"):
        vmenv.integrate(s, 0.1, method="rkc")


def test_rkc_is_listed_in_integrate_methods():
    assert "rkc" in vmenv.integrate.__globals__["METHODS"]
