"""T1 transitions: one documented rule, valid meshes through hundreds of events."""

import numpy as np
import pytest
from conftest import assert_valid_mesh, euler_characteristic

import vmenv
from vmenv import generate
from vmenv.tissue.surgery import apply_t1


def forced_t1_storm(t, rng, n_events, *, relax_time=0.05):
    """Force T1s on random edges, a few at a time, relaxing briefly in between.  A brief run
    that stops with a SimulationError (a forced T1 can leave a scene the dynamics cannot go
    through, a matter of the history's rounding) goes on from its last valid state: what is
    tested is the surgery, on whatever state the storm reaches."""
    events = 0
    invariants = []
    for _ in range(20 * n_events):  # bounded: each round adds an event unless none applies
        if events >= n_events:
            break
        d = t.dynamics()
        d.update_geometry(t.vertices)
        cand = rng.permutation(t.n_edges)[:12]
        verts, topo, ev = apply_t1(t.vertices, t.topology, t.box_lengths, t.periodic, cand, 0.08)
        if topo is None:
            continue
        events += len(ev)
        t = t.with_topology(topo, verts)
        t.validate()
        try:
            tr = vmenv.integrate(t, relax_time, rtol=1e-5, t1=True)
            t = tr.tissue
            events += tr.n_t1
        except vmenv.SimulationError as e:
            t = e.last_valid
        invariants.append((euler_characteristic(t), t.areas().sum(), np.diff(t.topology.ptr).min()))
    assert events >= n_events, f"the storm made only {events} T1s"
    return t, events, invariants


def test_hundreds_of_t1s_in_a_periodic_box_keep_a_valid_mesh():
    rng = np.random.default_rng(0)
    t0 = generate.periodic_voronoi(60, seed=5, lloyd=4, p0=3.7)
    box_area = t0.box[0] * t0.box[1]
    t, events, inv = forced_t1_storm(t0, rng, 300)
    assert events >= 300
    assert_valid_mesh(t)
    chi, area, min_sides = np.array(inv).T
    assert np.all(chi == 0)  # a torus
    np.testing.assert_allclose(area, box_area, rtol=1e-10)
    assert min_sides.min() >= 3
    assert t.n_vertices == t0.n_vertices and t.n_edges == t0.n_edges


def test_t1s_in_a_free_patch_keep_the_border_and_the_disk_topology():
    rng = np.random.default_rng(1)
    t0 = generate.hexagonal(8, 8, periodic=False, noise=0.05, seed=2)
    t, events, inv = forced_t1_storm(t0, rng, 60)
    assert events >= 60
    assert_valid_mesh(t)
    chi = np.array(inv)[:, 0]
    assert np.all(chi == euler_characteristic(t0))  # a disk: V - E + F = 1
    np.testing.assert_array_equal(np.sort(t.border_vertices), np.sort(t0.border_vertices))


def test_t1_rule_geometry_and_counts():
    t = generate.periodic_voronoi(30, seed=2, lloyd=3)
    ev = t.geometry()[0]
    e = int(np.argsort(ev[:, 2])[0])
    i, j = t.edges[e]
    sides = np.diff(t.topology.ptr)
    verts, topo, events = apply_t1(t.vertices, t.topology, t.box_lengths, True, np.array([e]), 0.1)
    assert len(events) == 1
    (event,) = events
    new = t.with_topology(topo, verts)
    new.validate()
    new_sides = np.diff(new.topology.ptr)
    for c in event.lost:
        assert new_sides[c] == sides[c] - 1
    for c in event.gained:
        assert new_sides[c] == sides[c] + 1
    # the edge keeps its two vertices, is rotated by 90 degrees and has the new length
    old_d = t.geometry()[0][e, :2]
    k = np.flatnonzero(np.all(np.sort(new.edges, axis=1) == np.sort([i, j]), axis=1))[0]
    new_d = new.geometry()[0][k, :2]
    assert np.hypot(*new_d) == pytest.approx(0.1)
    assert abs(np.dot(old_d, new_d)) < 1e-12
    # the two cells that shared the edge no longer do; the other two now do
    ec = {frozenset(map(int, c)) for c in new.topology.edge_cells}
    assert frozenset(event.lost) not in ec and frozenset(event.gained) in ec


def cell_edge_ids(t, c):
    topo = t.topology
    return np.unique(topo.he_edge[topo.ptr[c]:topo.ptr[c + 1]])


def test_t1_never_leaves_a_cell_with_fewer_than_three_sides():
    """Shrink one hexagon to a triangle by T1s on its own edges; then every T1 that would
    take a side from it is refused."""
    t = generate.hexagonal(6, 6, noise=0.02, seed=1)
    c = 14
    while np.diff(t.topology.ptr)[c] > 3:
        for e in cell_edge_ids(t, c):
            v, topo, ev = apply_t1(t.vertices, t.topology, t.box_lengths, True, np.array([e]), 0.05)
            if topo is not None:
                assert c in ev[0].lost
                t = t.with_topology(topo, v)
                break
        else:
            pytest.fail("no T1 could shrink the cell")
    assert np.diff(t.topology.ptr)[c] == 3
    t.validate()
    for e in cell_edge_ids(t, c):
        _, topo, ev = apply_t1(t.vertices, t.topology, t.box_lengths, True, np.array([e]), 0.05)
        assert topo is None and ev == []


def test_t1_events_are_reported_by_integrate():
    t = generate.periodic_voronoi(40, seed=6, lloyd=1, p0=3.7)
    tr = vmenv.integrate(t, 2.0, rtol=1e-5, t1_threshold=0.05)
    assert tr.n_t1 == len(tr.t1_events) > 0
    assert all(ev.time <= 2.0 for ev in tr.t1_events)
    assert len(tr.topologies) >= 2  # the topology in force at each saved frame is kept
    assert_valid_mesh(tr.tissue)
    no = vmenv.integrate(t, 0.5, rtol=1e-5, t1=False)
    assert no.n_t1 == 0


def test_a_pinched_fluid_cell_stops_the_run_cleanly():
    """At p0 = 3.9 a raw Voronoi tissue pinches a cell within t ~ 0.2: the adaptive method
    shrinks its step, tries the T1 the cell needs, and if no step keeps the mesh valid it
    stops with SimulationError and the last valid state, never with an invalid mesh."""
    t = generate.periodic_voronoi(40, seed=6, lloyd=1, p0=3.9)
    try:
        tr = vmenv.integrate(t, 2.0, rtol=1e-5, t1_threshold=0.05)
    except vmenv.SimulationError as err:
        assert err.cells and err.last_valid is not None
        assert_valid_mesh(err.last_valid)
        assert np.all(np.isfinite(err.trajectory.vertices))
    else:
        assert_valid_mesh(tr.tissue)
