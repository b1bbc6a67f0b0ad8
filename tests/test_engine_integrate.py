"""Integrators reach the accuracy they promise; relax minimises; failures are clean."""

import math

import numpy as np
import pytest
from conftest import assert_valid_mesh, randomise

import vmenv
from vmenv import generate


@pytest.fixture(scope="module")
def smooth_start():
    """A heterogeneous tissue away from equilibrium, no short edges (so not stiff), no T1."""
    rng = np.random.default_rng(7)
    return randomise(generate.hexagonal(6, 6, noise=0.15, seed=3), rng, p0=(3.4, 3.6))


@pytest.fixture(scope="module")
def reference(smooth_start):
    tr = vmenv.integrate(smooth_start, 0.5, method="dopri5", rtol=1e-13, atol=1e-15, t1=False)
    return tr.vertices[-1]


def final_error(t, ref, **kw):
    tr = vmenv.integrate(t, 0.5, t1=False, **kw)
    return float(np.max(np.abs(tr.vertices[-1] - ref))), tr


def observed_order(t, ref, method, dts):
    errs = [final_error(t, ref, method=method, dt=dt)[0] for dt in dts]
    slopes = np.diff(np.log(errs)) / np.diff(np.log(dts))
    return float(np.median(slopes)), errs


def test_rk4_converges_at_order_4(smooth_start, reference):
    order, errs = observed_order(smooth_start, reference, "rk4", [0.05, 0.025, 0.0125])
    assert 3.6 < order < 4.4, errs


def test_euler_converges_at_order_1(smooth_start, reference):
    order, errs = observed_order(smooth_start, reference, "euler", [0.004, 0.002, 0.001])
    assert 0.85 < order < 1.15, errs


@pytest.mark.parametrize("rtol", [1e-4, 1e-6, 1e-8])
def test_adaptive_meets_its_tolerance(smooth_start, reference, rtol):
    ell = math.sqrt(np.mean(smooth_start.areas()))
    err, tr = final_error(smooth_start, reference, method="dopri5", rtol=rtol)
    assert err <= 3 * rtol * ell, (err, rtol * ell)
    # and does not waste effort: a looser tolerance takes fewer steps
    if rtol < 1e-4:
        assert tr.n_steps > final_error(smooth_start, reference, method="dopri5", rtol=rtol * 100)[1].n_steps


def test_save_times_are_exact_and_frames_are_consistent(smooth_start):
    tr = vmenv.integrate(smooth_start, 1.0, save_every=0.3, rtol=1e-6)
    np.testing.assert_allclose(tr.times, [0.0, 0.3, 0.6, 0.9, 1.0], atol=1e-12)
    assert tr.vertices.shape == (5, smooth_start.n_vertices, 2)
    np.testing.assert_array_equal(tr.vertices[0], smooth_start.vertices)
    np.testing.assert_array_equal(tr.vertices[-1], tr.tissue.vertices)
    np.testing.assert_array_equal(tr.frame(2).vertices, tr.vertices[2])
    assert tr.n_force_evals >= 6 * tr.n_steps
    for method in ("euler", "rk4"):
        trf = vmenv.integrate(smooth_start, 1.0, method=method, dt=0.07, save_at=[0.0, 0.5, 1.0])
        np.testing.assert_allclose(trf.times, [0.0, 0.5, 1.0])


def test_relax_never_raises_the_energy_and_converges(rng):
    t = randomise(generate.hexagonal(6, 6, noise=0.2, seed=5), rng, p0=(3.4, 3.6))
    r = vmenv.relax(t, ftol=1e-8, t1=False)
    assert r.converged and r.max_force < 1e-8
    assert np.all(np.diff(r.energies) <= 1e-12 * abs(r.energies[0]))
    assert r.energies[-1] < r.energies[0]
    np.testing.assert_allclose(vmenv.forces(r.tissue), 0.0, atol=1e-8)
    assert_valid_mesh(r.tissue)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_relax_with_t1_reaches_a_valid_minimum_in_a_solid(seed):
    t = generate.periodic_voronoi(60, seed=seed, lloyd=3, p0=3.5)
    r = vmenv.relax(t, ftol=1e-6)
    assert r.converged
    assert r.energies[-1] < r.energies[0]
    assert_valid_mesh(r.tissue)


@pytest.mark.parametrize("seed", [2, 3, 4])
def test_relax_of_a_fluid_tissue_goes_down_and_stays_valid(seed):
    """p0 = 3.9 > 3.81: cells pass through transient self-intersections and T1 storms; the
    result is valid and close to the zero-energy floor (a 4-fold vertex can stop the force
    just short of ftol: then converged is False, honestly)."""
    t = generate.periodic_voronoi(60, seed=seed, lloyd=3, p0=3.9)
    f0 = np.max(np.abs(vmenv.forces(t)))
    r = vmenv.relax(t, ftol=1e-6)
    assert_valid_mesh(r.tissue)
    assert r.energies[-1] < 1e-2 * r.energies[0]
    assert r.max_force < 1e-2 * f0
    assert r.converged == (r.max_force < 1e-6)


def test_relax_holds_fixed_border(free_tissue):
    t = free_tissue.replace(border="fixed")
    r = vmenv.relax(t, ftol=1e-6, t1=False)
    np.testing.assert_array_equal(r.tissue.vertices[t.border_vertices], t.vertices[t.border_vertices])


def test_driven_border_moves_with_imposed_velocity(rng):
    patch = randomise(generate.hexagonal(5, 5, periodic=False, noise=0.1, seed=2), rng, p0=(3.4, 3.6))
    nb = patch.border_vertices.size
    v = np.tile([0.05, 0.02], (nb, 1))
    t = patch.replace(border="driven", border_velocity=v)
    tr = vmenv.integrate(t, 2.0, rtol=1e-8, t1=False)
    np.testing.assert_allclose(tr.tissue.vertices[t.border_vertices], t.vertices[t.border_vertices] + 2.0 * v,
                               atol=1e-10)


def test_fixed_step_failure_is_reported_with_last_valid_state(smooth_start):
    with pytest.raises(vmenv.SimulationError) as info:
        vmenv.integrate(smooth_start, 50.0, method="euler", dt=5.0, save_every=5.0)
    err = info.value
    assert err.step is not None and err.time is not None and "step" in str(err)
    assert err.cells, "the failing cells are named"
    assert err.last_valid is not None
    assert_valid_mesh(err.last_valid)
    assert err.trajectory is not None and np.all(np.isfinite(err.trajectory.vertices))


def test_no_silent_nan_from_any_method(smooth_start):
    for method, kw in [("dopri5", {"rtol": 1e-3}), ("rk4", {"dt": 0.05}), ("euler", {"dt": 0.01})]:
        tr = vmenv.integrate(smooth_start, 2.0, method=method, save_every=0.5, **kw)
        assert np.all(np.isfinite(tr.vertices)) and np.all(np.isfinite(tr.mean_pressure))
        assert_valid_mesh(tr.tissue)


def test_adaptive_step_rejection_shrinks_instead_of_failing(smooth_start):
    tr = vmenv.integrate(smooth_start, 1.0, method="dopri5", dt=10.0, rtol=1e-6)
    assert tr.n_rejected >= 1
    assert_valid_mesh(tr.tissue)


@pytest.mark.parametrize("bad", [dict(method="rk5"), dict(method="euler"), dict(method="rk4", dt=-1.0),
                                 dict(rtol=0.0, atol=0.0), dict(save_every=-1.0), dict(gauge="wrong")])
def test_bad_integrate_arguments(smooth_start, bad):
    with pytest.raises(ValueError):
        vmenv.integrate(smooth_start, 1.0, **bad)


def test_progress_bar_runs(smooth_start, capsys):
    tr = vmenv.integrate(smooth_start, 0.2, progress=True)
    assert tr.times[-1] == pytest.approx(0.2)
