"""Forces are exact: finite differences of the energy, the plain reference path, symmetries."""

import numpy as np
import pytest
from conftest import central_difference_forces, randomise

import vmenv
from vmenv import generate
from vmenv.kernels import reference as kref


def relative_error(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def test_periodic_forces_equal_finite_differences(periodic_tissue):
    f = vmenv.forces(periodic_tissue)
    assert relative_error(f, central_difference_forces(periodic_tissue)) <= 1e-7


def test_free_forces_equal_finite_differences(free_tissue):
    f = vmenv.forces(free_tissue)
    assert relative_error(f, central_difference_forces(free_tissue)) <= 1e-7


def test_line_tension_forces_equal_finite_differences(free_tissue, rng):
    t = free_tissue.replace(line_tension=rng.uniform(0.1, 2.0, free_tissue.border_segments.shape[0]))
    f = vmenv.forces(t)
    assert relative_error(f, central_difference_forces(t)) <= 1e-7
    # the border term really acts: border forces differ from the tissue without it
    assert not np.allclose(f[t.border_vertices], vmenv.forces(free_tissue)[t.border_vertices])


def test_fixed_border_bulk_forces_equal_finite_differences_and_border_is_held(free_tissue):
    t = free_tissue.replace(border="fixed")
    f = vmenv.forces(t)
    fd = central_difference_forces(t)
    bulk = np.setdiff1d(np.arange(t.n_vertices), t.border_vertices)
    assert relative_error(f[bulk], fd[bulk]) <= 1e-7
    assert np.all(f[t.border_vertices] == 0.0)
    assert relative_error(vmenv.forces(t, constrained=False), fd) <= 1e-7


def test_driven_border_force_is_gamma_times_velocity(free_tissue):
    nb = free_tissue.border_vertices.size
    v_b = np.tile([0.3, -0.1], (nb, 1))
    t = free_tissue.replace(border="driven", border_velocity=v_b, gamma=2.5)
    f = vmenv.forces(t)
    np.testing.assert_allclose(f[t.border_vertices], 2.5 * v_b)
    shear = t.replace(border_velocity=lambda r, time: np.stack([0.1 * r[:, 1] * time, 0 * r[:, 0]], 1))
    fs = vmenv.forces(shear, time=2.0)
    np.testing.assert_allclose(fs[t.border_vertices, 0], 2.5 * 0.2 * t.vertices[t.border_vertices, 1])


def test_forces_exact_at_interfaces_of_very_different_cells(rng):
    """Two cell types with K_A, K_L three decades apart (the mixed-tissue index bug class)."""
    t = generate.periodic_voronoi(30, seed=8, lloyd=2)
    types = generate.assign_types(t.n_cells, 2, seed=1)
    t = t.replace(K_A=np.where(types == 1, 30.0, 0.03), K_L=np.where(types == 1, 0.05, 5.0),
                  A0=np.where(types == 1, 0.7, 1.3), L0=np.where(types == 1, 3.0, 4.2))
    assert relative_error(vmenv.forces(t), central_difference_forces(t)) <= 1e-7


@pytest.mark.parametrize("kind", ["periodic", "free", "line_tension"])
def test_optimised_kernels_match_reference_path(kind, periodic_tissue, free_tissue, rng):
    t = periodic_tissue if kind == "periodic" else free_tissue
    if kind == "line_tension":
        t = t.replace(line_tension=rng.uniform(0.1, 1.0, t.border_segments.shape[0]))
    topo = t.topology
    args = (t.vertices, topo.ptr, topo.idx, t.box_lengths, t.periodic)
    a_ref, p_ref = kref.areas_perimeters(*args)
    np.testing.assert_allclose(t.areas(), a_ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(t.perimeters(), p_ref, rtol=1e-12)
    f_ref = np.zeros_like(t.vertices)
    kref.add_cell_forces(*args, t.K_A, t.A0, t.K_L, t.L0, f_ref)
    e_ref = kref.energy(*args, t.K_A, t.A0, t.K_L, t.L0)
    if kind == "line_tension":
        kref.add_line_tension_forces(t.vertices, topo.border_segments, t.line_tension, t.box_lengths, t.periodic, f_ref)
        e_ref += kref.line_tension_energy(t.vertices, topo.border_segments, t.line_tension, t.box_lengths, t.periodic)
    np.testing.assert_allclose(vmenv.forces(t), f_ref, rtol=1e-10, atol=1e-12)
    assert vmenv.energy(t) == pytest.approx(e_ref, rel=1e-12)


@pytest.mark.parametrize("fixture", ["periodic_tissue", "free_tissue"])
def test_forces_sum_to_zero(fixture, request, rng):
    t = request.getfixturevalue(fixture)
    if not t.periodic:
        t = t.replace(line_tension=rng.uniform(0.1, 1.0, t.border_segments.shape[0]))
    f = vmenv.forces(t)
    assert np.max(np.abs(f.sum(axis=0))) <= 1e-12 * np.abs(f).sum()


def test_periodic_translation_changes_nothing(periodic_tissue):
    t = periodic_tissue
    f = vmenv.forces(t)
    for shift in ([0.37, -1.21], [t.box[0], 0.0], [-2.5 * t.box[0], 3.0 * t.box[1]]):
        moved = t.replace(vertices=t.vertices + np.asarray(shift))
        np.testing.assert_allclose(vmenv.forces(moved), f, atol=1e-12)
        assert vmenv.energy(moved) == pytest.approx(vmenv.energy(t), rel=1e-12)
    # wrapping single vertices into another image is the same tissue too
    wrapped = t.vertices.copy()
    wrapped[::3] += t.box * np.array([1.0, -1.0])
    np.testing.assert_allclose(vmenv.forces(t.replace(vertices=wrapped)), f, atol=1e-12)


def test_free_rigid_rotation_rotates_forces(free_tissue):
    t = free_tissue
    th = 0.7
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    moved = t.replace(vertices=t.vertices @ rot.T + np.array([3.0, -2.0]))
    np.testing.assert_allclose(vmenv.forces(moved), vmenv.forces(t) @ rot.T, atol=1e-12)
    assert vmenv.energy(moved) == pytest.approx(vmenv.energy(t), rel=1e-12)


def test_observables_shapes_and_definitions(periodic_tissue):
    from vmenv import observables as obs

    t = periodic_tissue
    p = obs.pressure(t)
    np.testing.assert_allclose(p, -t.K_A * (obs.areas(t) - t.A0))
    ten = obs.tension(t)
    assert ten.shape == (t.n_edges,)
    cell_t = t.K_L * (obs.perimeters(t) - t.L0)
    e = 5
    c1, c2 = t.topology.edge_cells[e]
    assert ten[e] == pytest.approx(cell_t[c1] + cell_t[c2])
    sigma = obs.stress_tensor(t)
    assert sigma.shape == (t.n_cells, 2, 2)
    np.testing.assert_allclose(sigma, np.transpose(sigma, (0, 2, 1)))
    # trace: -2P + (1/2A) sum_k T_k l_k
    c = 3
    h = np.arange(t.topology.ptr[c], t.topology.ptr[c + 1])
    lk = obs.edge_lengths(t)[t.topology.he_edge[h]]
    expected = -2 * p[c] + (ten[t.topology.he_edge[h]] * lk).sum() / (2 * obs.areas(t)[c])
    assert np.trace(sigma[c]) == pytest.approx(expected)
    q = obs.shape_index(t)
    assert q == pytest.approx(np.mean(obs.perimeters(t) / np.sqrt(obs.areas(t))))


def test_regular_hexagon_shape_index():
    from vmenv import observables as obs

    t = generate.hexagonal(4, 4)
    assert obs.shape_index(t) == pytest.approx(np.sqrt(8 * np.sqrt(3)), rel=1e-12)  # 3.7224
    assert np.max(np.abs(vmenv.forces(t))) < 1e-12  # a regular honeycomb is in equilibrium


def test_randomise_helper_is_heterogeneous(rng):
    t = randomise(generate.periodic_voronoi(20, seed=1, lloyd=2), rng)
    assert np.std(t.K_A) > 0 and np.std(t.A0) > 0


def test_a_zero_length_edge_flags_both_its_cells_invalid():
    """The cell pass leaves the length test to a slow path run only when the edge pass found
    a zero-length edge: the two cells of that edge are INVALID, no others flagged."""
    from vmenv.kernels import mesh as km

    t = generate.periodic_voronoi(30, seed=3, lloyd=2)
    d = t.dynamics()
    x = np.array(t.vertices)
    e = 5
    i, j = t.topology.edges[e]
    x[j] = x[i] - d.shifts[e]  # r_j - r_i + shift = 0
    for evaluate in (d.raw_forces, d.update_geometry):
        evaluate(x)
        flagged = np.flatnonzero(d.flags != km.OK)
        assert set(np.flatnonzero(d.flags == km.INVALID)) == set(t.topology.edge_cells[e])
        assert d.n_flagged == flagged.size and set(t.topology.edge_cells[e]) <= set(d.bad_cells())
