"""Tissue.renumbered(): the same tissue physically, numbered for memory locality."""

import numpy as np
import pytest
from conftest import global_error_bound, randomise

import vmenv
from vmenv import generate


def vertex_map(t, r):
    """old vertex id -> new id, by exact coordinates (renumbering copies them)."""
    where = {tuple(v): k for k, v in enumerate(r.vertices)}
    return np.array([where[tuple(v)] for v in t.vertices])


def cell_map(t, r, vmap):
    where = {frozenset(c.tolist()): k for k, c in enumerate(r.cells)}
    return np.array([where[frozenset(vmap[c].tolist())] for c in t.cells])


def scenes():
    rng = np.random.default_rng(3)
    yield randomise(generate.periodic_voronoi(120, seed=1), rng)
    p = randomise(generate.voronoi_patch(60, seed=2), rng)
    nb, nv = p.border_segments.shape[0], p.border_vertices.size
    yield p.replace(line_tension=rng.uniform(0.1, 1.0, nb), border="driven",
                    border_velocity=rng.normal(size=(nv, 2)), cell_types=rng.integers(0, 3, p.n_cells))


@pytest.mark.parametrize("k", [0, 1])
def test_renumbering_keeps_the_physics(k):
    t = list(scenes())[k]
    r = t.renumbered()
    r.validate()
    vmap = vertex_map(t, r)
    cmap = cell_map(t, r, vmap)
    assert sorted(vmap) == list(range(t.n_vertices)) and sorted(cmap) == list(range(t.n_cells))
    for name in ("K_A", "A0", "K_L", "L0"):
        np.testing.assert_array_equal(getattr(r, name)[cmap], getattr(t, name))
    np.testing.assert_allclose(r.areas()[cmap], t.areas(), rtol=1e-12)
    assert vmenv.energy(r) == pytest.approx(vmenv.energy(t), rel=1e-12)
    # forces include border velocities and line tensions: they must follow their vertices and edges
    np.testing.assert_allclose(vmenv.forces(r)[vmap], vmenv.forces(t), atol=1e-12)
    if t.cell_types is not None:
        np.testing.assert_array_equal(r.cell_types[cmap], t.cell_types)


def test_renumbered_cells_are_local_in_memory():
    """Neighbouring cells get nearby numbers: the median index gap across an edge shrinks."""
    t = generate.periodic_voronoi(2000, seed=4)
    r = t.renumbered()

    def gap(x):
        ec = x.topology.edge_cells
        return np.median(np.abs(ec[:, 0] - ec[:, 1]))

    assert gap(r) < 0.1 * gap(t)


def test_a_renumbered_tissue_runs_the_same_trajectory():
    rng = np.random.default_rng(5)
    t = generate.hexagonal(8, 8, noise=0.15, seed=1, p0=3.7)
    t = t.replace(K_A=10 ** rng.uniform(-1, 1, t.n_cells), A0=rng.uniform(0.8, 1.2, t.n_cells))
    r = t.renumbered()
    vmap = vertex_map(t, r)
    a = vmenv.integrate(t, 0.5, rtol=1e-9, t1=False)
    b = vmenv.integrate(r, 0.5, rtol=1e-9, t1=False)
    # the two orders round differently, so the adaptive steps differ: each run is within the
    # integrator's accuracy of the exact solution, not within round-off of the other
    np.testing.assert_allclose(b.vertices[-1][vmap], a.vertices[-1], rtol=0, atol=global_error_bound(1e-9, t))
