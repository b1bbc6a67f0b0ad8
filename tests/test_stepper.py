"""The compiled dopri5 loop (vmenv.kernels.stepper) against the Python loop it replaces.

Both run the same steps in the same order, so step counts, T1 events and rejections must be
identical and positions agree to round-off (fastmath may reassociate sums)."""

import numpy as np
import pytest
from conftest import EPS, assert_valid_mesh, randomise, step_time_resolution

import vmenv
from vmenv import generate
from vmenv.dynamics.integrate import compiled_covers


def both(t, t_end, **kw):
    out = []
    for compiled in (True, False):
        try:
            out.append(vmenv.integrate(t, t_end, compiled=compiled, **kw))
        except vmenv.SimulationError as err:
            out.append(err)
    return out


def assert_same_run(a, b, tol=1e-10, rtol=None):
    """Both runs finished with the same steps, or both stopped at the same place and cells
    (the step count of a crawl into a pinching cell, steps shrunk 1e4-fold and rescue T1s
    tried, depends on round-off).

    Event times are step ends: for an adaptive run (``rtol`` given) they agree to the
    clock's resolution `step_time_resolution`; fixed steps are the same sums of dt."""
    assert type(a) is type(b)
    if isinstance(a, vmenv.SimulationError):
        assert a.cells == b.cells and a.time == pytest.approx(b.time, rel=1e-6)
        assert_valid_mesh(a.last_valid)
        assert_valid_mesh(b.last_valid)
        return
    assert (a.n_steps, a.n_rejected, a.n_force_evals, a.n_t1) == (b.n_steps, b.n_rejected, b.n_force_evals,
                                                                   b.n_t1)
    assert [e.vertices for e in a.t1_events] == [e.vertices for e in b.t1_events]
    clock = 4 * EPS if rtol is None else step_time_resolution(a.n_steps, rtol)
    np.testing.assert_allclose([e.time for e in a.t1_events], [e.time for e in b.t1_events], rtol=clock)
    np.testing.assert_array_equal(a.times, b.times)
    scale = np.sqrt(np.mean(a.tissue.areas()))
    assert np.max(np.abs(a.vertices - b.vertices)) <= tol * scale
    # a pressure is K_A times an area; areas move with the positions (<= tol scale per vertex)
    k_a = np.max(a.tissue.K_A)
    p_tol = k_a * 4 * tol * scale * np.max(np.sqrt(a.tissue.areas())) + 1e-12
    np.testing.assert_allclose(a.mean_pressure, b.mean_pressure, rtol=0, atol=p_tol)


def stiff_tissue():
    rng = np.random.default_rng(7)
    t = generate.hexagonal(6, 6, noise=0.15, seed=1, p0=3.7)
    return t.replace(K_A=10 ** rng.uniform(-2, 2, t.n_cells), A0=rng.uniform(0.8, 1.2, t.n_cells))


def scene(kind):
    """Solid scenes that finish (generated tissues hold short edges that need T1s)."""
    rng = np.random.default_rng(12345)
    if kind in ("free", "line_tension"):
        t = randomise(generate.hexagonal(6, 6, periodic=False, noise=0.1, seed=2), rng, p0=(3.3, 3.6))
        return t.replace(line_tension=0.3) if kind == "line_tension" else t
    if kind in ("periodic", "gamma"):
        t = randomise(generate.periodic_voronoi(30, seed=3, lloyd=2), rng, p0=(3.3, 3.6))
        return t.replace(gamma=2.5) if kind == "gamma" else t
    t = randomise(generate.voronoi_patch(30, seed=4, lloyd=2), rng, p0=(3.3, 3.6))
    if kind == "fixed":
        return t.replace(border="fixed")
    nb = t.topology.border_vertices.size
    return t.replace(border="driven", border_velocity=np.tile([0.02, -0.01], (nb, 1)))


@pytest.mark.parametrize("kind", ["periodic", "free", "fixed", "driven_constant", "line_tension", "gamma"])
def test_compiled_loop_takes_the_python_loops_steps(kind):
    t = scene(kind)
    assert compiled_covers(t.dynamics())
    a, b = both(t, 1.0, rtol=1e-7, save_every=0.25, t1=kind != "free")
    assert not isinstance(a, Exception)
    assert_same_run(a, b, rtol=1e-7)


def test_compiled_loop_in_the_zero_pressure_gauge_matches():
    t = stiff_tissue()
    a, b = both(t, 2.0, rtol=1e-6, gauge="zpg", save_at=[0.5, 2.0], t1=False)
    assert_same_run(a, b, rtol=1e-6)
    np.testing.assert_allclose(a.A0, b.A0, rtol=1e-10)
    assert np.max(np.abs(a.mean_pressure)) < 1e-12


def test_compiled_loop_applies_the_same_t1s():
    t = generate.periodic_voronoi(40, seed=6, lloyd=1, p0=3.7)
    a, b = both(t, 2.0, rtol=1e-5, t1_threshold=0.05, save_every=0.5)
    assert a.n_t1 > 0
    assert_same_run(a, b, tol=1e-8, rtol=1e-5)
    assert len(a.topologies) == len(b.topologies)
    assert_valid_mesh(a.tissue)


def test_compiled_loop_fails_like_the_python_loop():
    """A fluid tissue that pinches a cell: both paths try the same rescue T1s and stop at the
    same step with a valid last state (or both finish)."""
    t = generate.periodic_voronoi(40, seed=6, lloyd=1, p0=3.9)
    a, b = both(t, 2.0, rtol=1e-5, t1_threshold=0.05)
    assert_same_run(a, b, tol=1e-8, rtol=1e-5)


def test_max_steps_is_enforced_by_the_compiled_loop():
    with pytest.raises(vmenv.SimulationError, match="max_steps") as err:
        vmenv.integrate(stiff_tissue(), 10.0, rtol=1e-6, max_steps=50, t1=False)
    assert err.value.trajectory is not None and np.all(np.isfinite(err.value.last_valid.vertices))


def test_the_compiled_loop_reaches_the_requested_accuracy():
    """Against a tight Python-loop reference: the global error stays within a few rtol."""
    t = stiff_tissue()
    ref = vmenv.integrate(t, 5.0, rtol=1e-11, t1=False, compiled=False)
    ell = np.sqrt(np.mean(t.areas()))
    for rtol in (1e-4, 1e-6):
        tr = vmenv.integrate(t, 5.0, rtol=rtol, t1=False)
        assert np.max(np.abs(tr.vertices[-1] - ref.vertices[-1])) <= 3 * rtol * ell


def test_a_border_velocity_function_falls_back_to_the_python_loop(free_tissue):
    t = free_tissue.replace(border="driven", border_velocity=lambda r, time: 0.05 * r)
    assert not compiled_covers(t.dynamics())
    a, b = both(t, 0.5, rtol=1e-6, t1=False)
    assert_same_run(a, b, tol=0.0, rtol=1e-6)


def test_a_step_that_inverts_cells_is_rejected_by_the_compiled_loop():
    """A first trial step of 50 time units inverts cells and gives non-finite stages: the loop
    rejects and shrinks it, and what it returns is finite and valid."""
    t = stiff_tissue()
    tr = vmenv.integrate(t, 1.0, dt=50.0, rtol=1e-4, t1=False)
    ref = vmenv.integrate(t, 1.0, dt=50.0, rtol=1e-4, t1=False, compiled=False)
    assert tr.n_rejected > 0
    assert_same_run(tr, ref, rtol=1e-4)
    assert np.all(np.isfinite(tr.vertices))
    assert_valid_mesh(tr.tissue)


def test_an_affine_border_flow_runs_compiled_with_the_python_loops_steps():
    """The same pure shear given as an AffineFlow (compiled loop) and as a lambda (Python
    loop): same steps, same positions, border vertices moving with the flow."""
    t = scene("fixed")
    flow = vmenv.AffineFlow([[0.05, 0.0], [0.0, -0.05]])
    ta = t.replace(border="driven", border_velocity=flow)
    tl = t.replace(border="driven", border_velocity=lambda r, time: np.stack([0.05 * r[:, 0], -0.05 * r[:, 1]], 1))
    assert compiled_covers(ta.dynamics()) and not compiled_covers(tl.dynamics())
    a = vmenv.integrate(ta, 1.0, rtol=1e-7, save_every=0.5)
    b = vmenv.integrate(tl, 1.0, rtol=1e-7, save_every=0.5)
    assert_same_run(a, b, rtol=1e-7)
    bv = t.topology.border_vertices
    expected = t.vertices[bv] * np.exp([0.05, -0.05])  # dx/dt = G x, G diagonal
    np.testing.assert_allclose(a.vertices[-1][bv], expected, rtol=1e-6)


def test_affine_flow_rejects_bad_input():
    with pytest.raises(ValueError, match="2x2"):
        vmenv.AffineFlow([[1.0, 0.0]])
    with pytest.raises(ValueError, match="v0"):
        vmenv.AffineFlow(np.eye(2), v0=[np.nan, 0.0])


def test_a_sphere_runs_the_python_loop():
    from vmenv.sphere import spherical_voronoi

    s = spherical_voronoi(40, 2.0, seed=1)
    assert not compiled_covers(s.dynamics())
    tr = vmenv.integrate(s, 0.2, rtol=1e-6)
    assert np.allclose(np.linalg.norm(tr.vertices[-1], axis=1), 2.0, rtol=1e-10)


@pytest.mark.parametrize("method, dt", [("euler", 2e-3), ("rk4", 1e-2)])
@pytest.mark.parametrize("kind", ["periodic", "driven_constant"])
def test_compiled_fixed_step_loops_match_the_python_loop(method, dt, kind):
    t = scene(kind)
    a, b = both(t, 1.0, method=method, dt=dt, save_every=0.25)
    assert not isinstance(a, Exception)
    assert_same_run(a, b, tol=1e-12)


def test_compiled_fixed_step_loop_applies_t1s_like_the_python_loop():
    t = generate.periodic_voronoi(40, seed=6, lloyd=1, p0=3.7)
    a, b = both(t, 1.0, method="rk4", dt=5e-3, t1_threshold=0.05, save_every=0.5)
    assert a.n_t1 > 0
    assert_same_run(a, b, tol=1e-10)


@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_a_fixed_step_that_breaks_the_mesh_fails_the_same_way_compiled(method):
    """dt far above the stability limit: both loops stop at the same step, naming the same
    cells, with the same last valid state."""
    t = stiff_tissue()
    a, b = both(t, 5.0, method=method, dt=0.5, t1=False)
    assert isinstance(a, vmenv.SimulationError) and isinstance(b, vmenv.SimulationError)
    assert (a.step, a.cells) == (b.step, b.cells) and "reduce dt" in str(a)
    np.testing.assert_array_equal(a.last_valid.vertices, b.last_valid.vertices)
    assert_valid_mesh(a.last_valid)


def test_unchecked_inner_stage_evaluation_matches_the_checked_one(periodic_tissue, free_tissue):
    """The inner Runge-Kutta stages skip the validity flags: forces, areas and perimeters must
    be those of the full evaluation, and the flags must be left alone."""
    from vmenv.kernels import mesh as km

    for t in (periodic_tissue, free_tissue.replace(line_tension=0.4)):
        d = t.dynamics()
        x = np.array(t.vertices)
        f = d.raw_forces(x).copy()
        area, perim = d.area.copy(), d.perim.copy()
        d.flags[:] = 7
        out = np.empty_like(x)
        km.evaluate_unchecked(x, d.edges, d.shifts, d.edge_cells, d.ptr, d.he_edge, d.he_sign, d.ka, d.a0, d.kl,
                              d.l0, d.ext, d.use_ext, d.zpg, d.ev, d.area, d.perim, d.hp, d.tc, out)
        np.testing.assert_allclose(out, f, rtol=0, atol=1e-13 * np.abs(f).max())
        np.testing.assert_allclose(d.area, area, rtol=1e-14)
        np.testing.assert_allclose(d.perim, perim, rtol=1e-14)
        assert np.all(d.flags == 7)
