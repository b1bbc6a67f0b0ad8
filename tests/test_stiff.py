"""The Rosenbrock (stiff) integrator: order, accuracy, and where it wins (counts, not times)."""

import numpy as np
import pytest

import vmenv
from vmenv import generate
from vmenv.dynamics import rkc
from vmenv.dynamics.stiff import WOperator, rosenbrock_step


def _stiff_tissue(nx=5, seed=0):
    rng = np.random.default_rng(seed)
    t = generate.hexagonal(nx, 2 * (nx // 2), noise=0.15, seed=1, p0=3.7)
    n = t.n_cells
    return t.replace(K_A=10 ** rng.uniform(-2, 2, n), A0=rng.uniform(0.8, 1.2, n))


def _fixed_steps(t, h, n):
    """n Rosenbrock steps of size h (Jacobian refreshed every step)."""
    d = t.dynamics()
    lin = WOperator(reuse=False)
    y = np.array(t.vertices)
    f0 = d.velocity(y)
    for k in range(n):
        lin.stale()
        y, f0, _ = rosenbrock_step(d, lin, y, k * h, h, f0)
    return y


def _fixed_rkc_steps(t, h, n, stages=5):
    """n Runge-Kutta-Chebyshev steps of size h with a fixed number of stages."""
    d = t.dynamics()
    y = np.array(t.vertices)
    f0 = d.velocity(y).copy()
    for k in range(n):
        y = rkc.rkc_step(d, y, k * h, h, stages, f0)
        f0 = d.velocity(y).copy()
    return y


@pytest.mark.parametrize("steps", [_fixed_steps, _fixed_rkc_steps], ids=["rosenbrock", "rkc"])
def test_stiff_methods_are_second_order(steps):
    rng = np.random.default_rng(3)
    t = generate.hexagonal(4, 4, noise=0.1, seed=2, p0=3.7)
    t = t.replace(K_A=rng.uniform(0.5, 2.0, t.n_cells), A0=rng.uniform(0.8, 1.2, t.n_cells))
    t_end = 0.4
    ref = vmenv.integrate(t, t_end, method="dopri5", rtol=1e-12, t1=False).vertices[-1]
    errs = [np.max(np.abs(steps(t, t_end / n, n) - ref)) for n in (8, 16, 32)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 1.8) and np.all(orders < 2.3), orders


@pytest.mark.parametrize("rtol", [1e-4, 1e-6])
def test_rosenbrock_meets_its_tolerance_against_converged_reference(rtol):
    t = _stiff_tissue()
    t_end = 5.0
    ref = vmenv.integrate(t, t_end, method="dopri5", rtol=1e-11, t1=False, save_at=[1.0, t_end])
    tr = vmenv.integrate(t, t_end, method="rosenbrock", rtol=rtol, t1=False, save_at=[1.0, t_end])
    ell = np.sqrt(np.mean(t.areas()))
    err = np.max(np.abs(tr.vertices - ref.vertices)) / ell
    # rtol bounds the local error; the global error stays within two decades of it here
    assert err < 100 * rtol
    assert err > 0  # really an independent run


def test_rosenbrock_wins_on_a_stiff_tissue_in_force_evaluations():
    t = _stiff_tissue(nx=6)
    t_end = 30.0
    ex = vmenv.integrate(t, t_end, method="dopri5", rtol=1e-4, t1=False)
    im = vmenv.integrate(t, t_end, method="rosenbrock", rtol=1e-4, t1=False)
    assert im.n_force_evals * 10 < ex.n_force_evals
    assert im.n_steps * 5 < ex.n_steps
    assert np.max(np.abs(im.vertices[-1] - ex.vertices[-1])) < 0.05


@pytest.mark.parametrize("method", ["rosenbrock", "rkc"])
def test_stiff_method_with_t1_keeps_a_valid_mesh(method):
    t = generate.periodic_voronoi(40, seed=2, p0=4.0)
    try:
        tr = vmenv.integrate(t, 3.0, method=method, rtol=1e-4)
    except vmenv.SimulationError as exc:  # the clean failure: last state kept and valid
        assert exc.last_valid is not None
        exc.last_valid.validate()
        return
    assert tr.method == method
    assert tr.n_t1 > 0
    tr.tissue.validate()
    assert np.all(np.isfinite(tr.vertices))


def test_rosenbrock_is_listed_in_integrate_methods():
    assert "rosenbrock" in vmenv.integrate.__globals__["METHODS"]


@pytest.mark.parametrize("rtol", [1e-5, 1e-7])
def test_bdf_meets_its_tolerance_against_converged_reference(rtol):
    t = _stiff_tissue()
    t_end = 5.0
    ref = vmenv.integrate(t, t_end, method="dopri5", rtol=1e-11, t1=False, save_at=[0.3, 1.0, t_end])
    tr = vmenv.integrate(t, t_end, method="bdf", rtol=rtol, t1=False, save_at=[0.3, 1.0, t_end])
    np.testing.assert_allclose(tr.times, [0.3, 1.0, t_end])
    ell = np.sqrt(np.mean(t.areas()))
    err = np.max(np.abs(tr.vertices - ref.vertices)) / ell  # frames 0.3 and 1.0 come from dense output
    assert 0 < err < 30 * rtol


def test_bdf_wins_on_a_stiff_tissue_in_force_evaluations():
    t = _stiff_tissue(nx=6)
    ex = vmenv.integrate(t, 30.0, method="dopri5", rtol=1e-6, t1=False)
    im = vmenv.integrate(t, 30.0, method="bdf", rtol=1e-6, t1=False)
    assert im.n_force_evals * 5 < ex.n_force_evals
    assert np.max(np.abs(im.vertices[-1] - ex.vertices[-1])) < 1e-3


def test_bdf_with_t1_keeps_a_valid_mesh():
    t = generate.periodic_voronoi(40, seed=6, lloyd=1, p0=3.7)
    tr = vmenv.integrate(t, 2.0, method="bdf", rtol=1e-5, t1_threshold=0.05, save_every=0.5)
    assert tr.n_t1 > 0
    tr.tissue.validate()
    assert np.all(np.isfinite(tr.vertices))
    np.testing.assert_allclose(tr.times, [0.0, 0.5, 1.0, 1.5, 2.0])


def test_bdf_restarts_after_a_t1_close_to_the_end_of_the_run():
    """A T1 shortly before t_end restarted scipy's stepper with a first step past t_end,
    which scipy refuses (ValueError); the restart step is now capped by what is left."""
    rng = np.random.default_rng(8)
    t = generate.voronoi_patch(30, seed=0, lloyd=3, p0=3.75)
    t = t.replace(K_A=10 ** rng.uniform(-1, 1, t.n_cells), border="driven",
                  border_velocity=vmenv.AffineFlow([[0.05, 0.0], [0.0, -0.05]]))
    for rtol in (1e-3, 1e-5, 1e-6):
        tr = vmenv.integrate(t, 6.0, method="bdf", rtol=rtol, save_at=[3.0, 6.0])
        assert tr.n_t1 > 0 and tr.times[-1] == 6.0
        tr.tissue.validate()


def _singular_from(monkeypatch, first, last):
    """scipy's BDF steps raise SuperLU's 'Factor is exactly singular' from call ``first`` to
    ``last`` (1-based, inclusive); returns the list of the calls made."""
    from scipy.integrate import BDF

    real, calls = BDF.step, []

    def step(self):
        calls.append(len(calls) + 1)
        if first <= calls[-1] <= last:
            raise RuntimeError("Factor is exactly singular")
        return real(self)

    monkeypatch.setattr(BDF, "step", step)
    return calls


def test_bdf_treats_a_singular_newton_matrix_as_a_failed_step(monkeypatch):
    """Stress scene 1745 (K_A over 4 decades, no T1s) degenerated until SuperLU raised 'Factor
    is exactly singular' from inside scipy's BDF step.  Whether one scene's history reaches
    such a state depends on its rounding; here scipy raises it on demand.  Once: the step is
    retried smaller and the run goes on to its end.  For ever: a clean SimulationError with a
    valid last state, like every other method."""
    t = _stiff_tissue()
    calls = _singular_from(monkeypatch, 5, 5)
    tr = vmenv.integrate(t, 1.0, method="bdf", rtol=1e-5, t1=False)
    assert len(calls) > 5 and tr.n_rejected >= 1 and tr.times[-1] == 1.0
    tr.tissue.validate()
    monkeypatch.undo()
    _singular_from(monkeypatch, 5, 10**9)
    with pytest.raises(vmenv.SimulationError) as err:
        vmenv.integrate(t, 1.0, method="bdf", rtol=1e-5, t1=False, max_steps=3000)
    err.value.last_valid.validate()
    assert np.all(np.isfinite(err.value.trajectory.vertices))
