"""relax(method="lbfgs" | "newton") (vmenv.dynamics.minimize, vmenv.kernels.lbfgs): the same
minimum as FIRE at tight tolerance, every border kind, T1s, and clear refusals."""

import numpy as np
import pytest

import vmenv
from vmenv import generate
from vmenv.sphere import spherical_voronoi

from conftest import assert_valid_mesh, randomise

METHODS = ("lbfgs", "newton")


def _same_minimum(a, b, periodic, tol):
    d = a.vertices - b.vertices
    if periodic:  # the two translations are zero modes
        d = d - d.mean(axis=0)
    assert np.max(np.abs(d)) < tol


@pytest.fixture(scope="module")
def solid():
    """A solid periodic tissue whose T1-free minimum exists: relaxed with T1s, then jittered."""
    t = vmenv.relax(generate.periodic_voronoi(40, seed=7, lloyd=3, p0=3.6), ftol=1e-4).tissue
    rng = np.random.default_rng(1)
    ell = np.sqrt(np.mean(t.areas()))
    return t.replace(vertices=t.vertices + 0.01 * ell * rng.standard_normal(t.vertices.shape))


@pytest.mark.parametrize("method", METHODS)
def test_same_minimum_as_fire_at_tight_tolerance(solid, method):
    ref = vmenv.relax(solid, ftol=1e-11, t1=False)
    r = vmenv.relax(solid, ftol=1e-11, t1=False, method=method)
    assert ref.converged and r.converged and r.max_force < 1e-11
    _same_minimum(r.tissue, ref.tissue, True, 1e-8)
    np.testing.assert_allclose(vmenv.forces(r.tissue), 0.0, atol=1e-11)
    assert r.energies[-1] == pytest.approx(ref.energies[-1], rel=1e-12)
    # never above the start, and down to round-off at every step
    assert np.all(np.diff(r.energies) <= 1e-13 * abs(r.energies[0]))
    assert_valid_mesh(r.tissue)


@pytest.fixture(scope="module")
def patch():
    return generate.hexagonal(6, 6, periodic=False, noise=0.1, seed=2, p0=3.5)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("line_tension", [0.0, 0.1])
def test_free_patch_with_and_without_line_tension(method, line_tension, patch):
    t = patch.replace(line_tension=line_tension) if line_tension else patch
    ref = vmenv.relax(t, ftol=1e-10, t1=False)
    r = vmenv.relax(t, ftol=1e-10, t1=False, method=method, max_iter=5000)
    assert ref.converged and r.converged
    # a free patch has a rotation zero mode too: compare energies and the rotation-free shape
    assert r.energies[-1] == pytest.approx(ref.energies[-1], rel=1e-11)
    np.testing.assert_allclose(r.tissue.areas(), ref.tissue.areas(), atol=1e-8)
    np.testing.assert_allclose(r.tissue.perimeters(), ref.tissue.perimeters(), atol=1e-8)
    np.testing.assert_allclose(vmenv.forces(r.tissue), 0.0, atol=1e-10)
    assert_valid_mesh(r.tissue)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("border", ["fixed", "driven"])
def test_held_border_vertices_do_not_move(method, border, patch):
    kw = {"border_velocity": np.zeros((patch.border_vertices.size, 2))} if border == "driven" else {}
    t = patch.replace(border=border, **kw)
    ref = vmenv.relax(t, ftol=1e-10, t1=False)
    r = vmenv.relax(t, ftol=1e-10, t1=False, method=method, max_iter=5000)
    assert ref.converged and r.converged
    b = t.border_vertices
    np.testing.assert_array_equal(r.tissue.vertices[b], t.vertices[b])
    _same_minimum(r.tissue, ref.tissue, False, 1e-8)


def test_lbfgs_with_t1_reaches_a_valid_minimum():
    t = generate.periodic_voronoi(60, seed=2, lloyd=3, p0=3.5)
    r = vmenv.relax(t, ftol=1e-8, method="lbfgs")
    assert r.converged and r.max_force < 1e-8
    assert r.t1_events
    assert r.energies[-1] < vmenv.energy(t)
    assert_valid_mesh(r.tissue)
    assert r.tissue.topology is not t.topology


@pytest.mark.parametrize("method", METHODS)
def test_sphere_is_refused_naming_method_and_geometry(method):
    t = spherical_voronoi(40, 2.0, seed=8, lloyd=2, p0=3.5)
    with pytest.raises(ValueError, match=rf"relax\(method='{method}'\).*sphere"):
        vmenv.relax(t, method=method)


def test_unknown_method_and_bad_ftol():
    t = generate.hexagonal(4, 4)
    with pytest.raises(ValueError, match="method must be 'fire'"):
        vmenv.relax(t, method="cg")
    with pytest.raises(ValueError, match="ftol"):
        vmenv.relax(t, method="lbfgs", ftol=0.0)


def test_max_iter_reports_not_converged(solid):
    with pytest.warns(vmenv.ConvergenceWarning):
        r = vmenv.relax(solid, ftol=1e-12, t1=False, method="lbfgs", max_iter=5)
    assert not r.converged and r.n_iter == 5 and len(r.energies) == 6


@pytest.mark.parametrize("method", ("fire",) + METHODS)
def test_a_blocked_relaxation_says_what_blocks_it(method):
    """A raw solid Voronoi tissue whose minimum needs a neighbour exchange, relaxed with T1s
    off: every method stops short and its reason names the barrier and the t1 switch."""
    t = generate.periodic_voronoi(64, seed=3, lloyd=2, p0=3.6)
    with pytest.warns(vmenv.ConvergenceWarning, match="t1=False"):
        r = vmenv.relax(t, ftol=1e-10, t1=False, method=method)
    assert not r.converged and "t1=True" in r.reason
    assert vmenv.relax(t, ftol=1e-10, t1=True, method=method, warn=False).converged


@pytest.mark.parametrize("method", METHODS)
def test_a_minimisation_out_of_iterations_says_so(method):
    with pytest.warns(vmenv.ConvergenceWarning, match="max_iter"):
        r = vmenv.relax(generate.periodic_voronoi(36, seed=1), max_iter=5, method=method)
    assert not r.converged and "max_iter (5)" in r.reason


@pytest.mark.parametrize("seed", (1, 2, 4))  # 4 met a barrier L-BFGS alone could not pass
def test_lbfgs_relaxes_a_floppy_tissue_to_a_valid_zero_energy_mesh(seed):
    """p0 = 4.7, K_L = 0.1: every polygon can reach its targets.  L-BFGS may not slide through
    self-intersecting shapes onto a zero-energy state that is not a mesh (it did, and then
    raised); where the line search is blocked by a pinching cell it takes the rescue FIRE takes."""
    t = generate.periodic_voronoi(64, seed=seed).replace(K_A=1.0, A0=1.0, K_L=0.1, L0=4.7)
    r = vmenv.relax(t, ftol=1e-8, method="lbfgs")
    assert r.converged, r.reason
    assert vmenv.energy(r.tissue) / r.tissue.n_cells < 1e-10
    assert len(r.t1_events) > 0
    r.tissue.validate()


def test_a_stuck_lbfgs_relaxation_is_finished_by_fire_in_one_result(monkeypatch, solid):
    """An L-BFGS run that finds no valid downhill step goes on with FIRE from where it stopped,
    in one result.  Floppy seed 4 (block preconditioner) stopped so at max |F| 0.04; whether
    one tissue's L-BFGS run meets such a barrier depends on its rounding, so here L-BFGS is
    stopped early and says it is stuck, on every machine alike."""
    import dataclasses

    from vmenv.dynamics import minimize as mn
    from vmenv.dynamics.relax import STUCK

    real, stuck = mn.minimize, []

    def stuck_early(t, **kw):
        r = real(t, **dict(kw, max_iter=20))
        stuck.append(dataclasses.replace(r, converged=False, reason=f"{STUCK} (stopped by the test)"))
        return stuck[-1]

    monkeypatch.setattr(mn, "minimize", stuck_early)
    r = vmenv.relax(solid, ftol=1e-8, method="lbfgs")
    (first,) = stuck
    assert r.converged and r.max_force < 1e-8, r.reason
    assert r.n_iter > first.n_iter == 20
    np.testing.assert_array_equal(r.energies[:first.energies.size], first.energies)
    assert r.energies[-1] < first.energies[-1]
    assert r.t1_events[:len(first.t1_events)] == first.t1_events
    r.tissue.validate()
