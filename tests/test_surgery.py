"""Topological events beyond the bulk T1 (vmenv.surgery): border T1s, T2s, cell identity,
rescues, gauge blindness, and ordinary scenes that must complete (issue 14)."""

import numpy as np
import pytest

import vmenv
from vmenv import gauge, generate
from vmenv.tissue import surgery
from vmenv.tissue import Tissue


def _euler_characteristic(t):
    used = np.count_nonzero(t.topology.vertex_degree > 0)
    return used - t.n_edges + t.n_cells


def _check_mesh(t):
    """Simple CCW polygons, V - E + F, box area, a border that is a set of closed curves."""
    c = t.compacted()
    c.validate()  # CCW, simple, tiles the box once (periodic)
    topo = c.topology
    assert _euler_characteristic(c) == (0 if c.periodic else 1)
    if not c.periodic:
        seg = topo.border_segments
        assert np.array_equal(np.sort(seg[:, 0]), np.sort(seg[:, 1]))  # each border vertex: one in, one out
        assert np.unique(seg[:, 0]).size == seg.shape[0]
    assert np.all(np.diff(topo.ptr) >= 3)


def _random_events(t, n, rng, new_length):
    """n random T1s (bulk, spoke, border) and T2s of any triangle, each kept only if the
    mesh stays valid, as the drivers do; returns the tissue and the kinds done."""
    kinds = []
    for _ in range(n):
        dyn = t.dynamics()
        dyn.update_geometry(t.vertices)
        tri = np.flatnonzero(np.diff(t.topology.ptr) == 3)
        if tri.size and rng.random() < 0.2:
            v, d, ev = dyn.apply_events(t.vertices, np.zeros(0, np.int64), tri[:1], new_length, 0.0)
        else:
            e = int(rng.integers(t.n_edges))
            v, d, ev = dyn.apply_events(t.vertices, np.array([e]), (), new_length, 0.0)
        if d is None:
            continue
        # every accepted topology is consistent whatever the geometry
        assert _euler_characteristic(d.tissue) == _euler_characteristic(t)
        d.update_geometry(v)
        if d.bad_cells().size:
            continue
        t = d.tissue
        kinds.append(getattr(ev[0], "kind", "t2"))
        _check_mesh(t)
    return t, kinds


def test_random_events_keep_periodic_mesh_valid():
    t = generate.periodic_voronoi(64, seed=3, lloyd=1)
    t, kinds = _random_events(t, 150, np.random.default_rng(0), 0.05)
    assert kinds.count("bulk") > 20
    assert abs(np.sum(t.compacted().areas()) - np.prod(t.box)) < 1e-9 * np.prod(t.box)


def test_random_events_keep_free_border_valid():
    t = generate.voronoi_patch(40, seed=2, lloyd=1).replace(line_tension=0.3)
    t, kinds = _random_events(t, 300, np.random.default_rng(1), 0.05)
    assert {"spoke", "border", "corner", "bulk"} <= set(kinds)
    assert t.line_tension.shape == (t.border_segments.shape[0],)
    assert np.all(t.line_tension == 0.3)  # uniform stays uniform


def test_driven_border_velocity_rows_follow_the_border():
    t = generate.voronoi_patch(40, seed=4, lloyd=1)
    t = t.replace(border="driven", border_velocity=np.tile([0.1, 0.0], (t.border_vertices.size, 1)))
    t, kinds = _random_events(t, 200, np.random.default_rng(2), 0.05)
    assert {"spoke", "border"} & set(kinds)
    assert t.border_velocity.shape == (t.border_vertices.size, 2)
    assert np.allclose(t.border_velocity, [0.1, 0.0])


def test_triangle_never_loses_a_side():
    t = generate.periodic_voronoi(64, seed=2)
    tri = np.flatnonzero(np.diff(t.topology.ptr) == 3)
    border = set()
    for c in tri:
        he = np.arange(t.topology.ptr[c], t.topology.ptr[c + 1])
        for e in t.topology.he_edge[he]:
            assert surgery.plan_t1(t.vertices, t.topology, t._box, True, int(e), border, 0.04, 0.0) is None


def _shrinking_triangle(seed=2, cell=44):
    t = generate.periodic_voronoi(64, seed=seed)
    assert np.diff(t.topology.ptr)[cell] == 3
    ka = np.array(t.K_A)
    ka[cell] = 20.0
    a0 = np.array(t.A0)
    a0[cell] = 0.0
    return t.replace(K_A=ka, A0=a0, cell_types=np.arange(t.n_cells) % 3)


def test_t2_removes_a_small_triangle_and_cells_keep_ids_and_parameters():
    t = _shrinking_triangle()
    tr = vmenv.integrate(t, 3.0, save_every=0.5)
    assert tr.n_t2 >= 1
    ev = tr.t2_events[0]
    assert ev.cell == 44 and ev.time > 0
    out = tr.tissue
    assert out.n_cells == t.n_cells - tr.n_t2
    assert 44 not in out.cell_ids
    by_id = {int(i): k for k, i in enumerate(t.cell_ids)}
    rows = [by_id[int(i)] for i in out.cell_ids]
    assert np.array_equal(out.K_A, t.K_A[rows]) and np.array_equal(out.cell_types, t.cell_types[rows])
    _check_mesh(out)
    assert out.n_vertices == t.n_vertices - 2 * tr.n_t2
    for k in range(len(tr.times)):  # every frame, before and after the T2, is a valid tissue
        _check_mesh(tr.frame(k))
    assert tr.frame(0).n_cells == t.n_cells
    assert tr.cell_ids_at(-1).size == out.n_cells


def test_t2_can_be_switched_off():
    t = _shrinking_triangle()
    try:
        tr = vmenv.integrate(t, 3.0, t2=False)
        assert tr.n_t2 == 0 and tr.tissue.n_cells == t.n_cells
    except vmenv.SimulationError as exc:  # without T2 the triangle may block the run; never a bad mesh
        exc.last_valid.validate()


def test_t2_in_zpg_gauge_keeps_columns_of_starting_cells():
    t = _shrinking_triangle()
    tr = vmenv.integrate(t, 3.0, save_every=1.0, gauge="zpg")
    assert tr.n_t2 >= 1
    assert tr.A0.shape == (len(tr.times), t.n_cells)
    assert np.isnan(tr.A0[-1, 44]) and np.all(np.isfinite(tr.A0[0]))
    _check_mesh(tr.frame(-1))


@pytest.mark.parametrize("compiled", [True, False])
def test_gauge_equivalent_tissues_make_the_same_events(compiled):
    t = _shrinking_triangle()
    u = gauge.transform(t, 0.7)
    a = vmenv.integrate(t, 3.0, compiled=compiled)
    b = vmenv.integrate(u, 3.0, compiled=compiled)
    assert a.n_t1 > 0 and a.n_t2 >= 1
    assert [(e.vertices, e.lost, e.gained, e.kind) for e in a.t1_events] == \
        [(e.vertices, e.lost, e.gained, e.kind) for e in b.t1_events]
    assert [(e.cell, e.neighbours) for e in a.t2_events] == [(e.cell, e.neighbours) for e in b.t2_events]
    times_a = np.array([e.time for e in a.t1_events + a.t2_events])
    times_b = np.array([e.time for e in b.t1_events + b.t2_events])
    assert np.allclose(times_a, times_b, rtol=1e-6, atol=1e-9)


def test_compiled_and_python_loops_take_the_same_t2():
    t = _shrinking_triangle()
    a = vmenv.integrate(t, 3.0)
    b = vmenv.integrate(t, 3.0, compiled=False)
    assert (a.n_steps, a.n_rejected, a.n_t1, a.n_t2) == (b.n_steps, b.n_rejected, b.n_t1, b.n_t2)
    assert np.allclose(a.tissue.vertices, b.tissue.vertices, atol=1e-10)


def test_cell_ids_validation_and_replace():
    t = generate.hexagonal(4, 4)
    assert np.array_equal(t.cell_ids, np.arange(t.n_cells))
    u = t.replace(cell_ids=np.arange(t.n_cells) + 100)
    assert u.cell_ids[0] == 100
    with pytest.raises(ValueError, match="distinct"):
        t.replace(cell_ids=np.zeros(t.n_cells, dtype=int))
    assert isinstance(t.compacted(), Tissue)


@pytest.mark.parametrize("scene", ["t2", "border"])
def test_netcdf_keeps_changing_counts(tmp_path, scene):
    from vmenv import io

    if scene == "t2":
        t = _shrinking_triangle()
    else:
        t = generate.voronoi_patch(30, seed=5, lloyd=2, p0=4.1)
        t = t.replace(line_tension=np.random.default_rng(5).uniform(0.3, 0.7, t.border_segments.shape[0]))
    path = tmp_path / "run.nc"
    with io.TrajectoryWriter(path, t) as w:
        tr = vmenv.integrate(t, 3.0, save_every=0.5, on_save=w)
        w.finish(tr)
    back = io.load_trajectory(path)
    assert back.n_t1 == tr.n_t1 and back.n_t2 == tr.n_t2
    assert [e.kind for e in back.t1_events] == [e.kind for e in tr.t1_events]
    if scene == "t2":
        assert tr.n_t2 >= 1
    else:
        assert any(e.kind != "bulk" for e in tr.t1_events)
    for k in range(len(tr.times)):
        a, b = tr.frame(k), back.frame(k)
        assert np.array_equal(a.cell_ids, b.cell_ids) and np.array_equal(a.vertex_ids, b.vertex_ids)
        assert np.allclose(a.vertices, b.vertices) and np.array_equal(a.topology.idx, b.topology.idx)
        assert np.allclose(a.K_A, b.K_A) and np.allclose(a.line_tension, b.line_tension)
        _check_mesh(b)


def test_gauge_equivalent_fluid_tissues_make_the_same_events():
    """A raw heterogeneous Voronoi tissue near the transition (T1s and rescues); over long
    fluid runs round-off differences between the two gauges grow, as any perturbation does,
    so the comparison is over a span where the trajectories agree."""
    t = generate.periodic_voronoi(36, seed=1, lloyd=2, p0=3.9)
    rng = np.random.default_rng(1001)
    t = t.replace(K_A=rng.lognormal(0.0, 0.5, t.n_cells), A0=1.0, K_L=1.0, L0=3.9)
    a = vmenv.integrate(t, 5.0)
    b = vmenv.integrate(gauge.transform(t, 0.7), 5.0)
    assert a.n_t1 > 0
    assert [(e.vertices, e.lost, e.gained, e.kind) for e in a.t1_events] == \
        [(e.vertices, e.lost, e.gained, e.kind) for e in b.t1_events]
    assert np.allclose([e.time for e in a.t1_events], [e.time for e in b.t1_events], rtol=1e-6, atol=1e-9)


def test_vertex_ids_survive_compaction():
    t = _shrinking_triangle()
    tr = vmenv.integrate(t, 3.0)
    out = tr.tissue
    assert out.n_vertices == t.n_vertices - 2 * tr.n_t2
    # each surviving vertex is where the run's array has it
    assert np.array_equal(out.vertices, tr.vertices[-1][out.vertex_ids])


def _spiked():
    """Cell 0 with a zero-width spike (tip 3, base vertices 2 and 4 0.002 apart) between
    cell 1 (right) and cell 2 (left)."""
    v = np.array([[0, 0], [2, 0], [1.001, 1.2], [1.0, 3.0], [0.999, 1.0], [3, 0], [3, 4], [-1, 4], [-1, 0]], float)
    return Tissue(v, [[0, 1, 2, 3, 4], [1, 5, 6, 3, 2], [0, 4, 3, 6, 7, 8]])


def test_fold_gives_a_zero_width_spike_to_the_neighbour_without_moving_a_vertex():
    t = _spiked()
    tips = surgery.fold_tips(t.vertices, t.topology, None, False, 0, 0.1)
    assert [k for _, k in tips] == [3] and tips[0][0] < 0.01  # the tip, and how thin it is
    plan = surgery.plan_fold(t.vertices, t.topology, None, False, 0, 3, 0.5)
    verts, topo, keep = surgery.rebuild(t.vertices, t.topology, [plan])
    out = t.with_topology(topo, verts)
    _check_mesh(out)
    assert np.array_equal(verts, t.vertices)
    # cell 0 drops the tip; the cell across the longer spike edge (3 -> 4) runs through the
    # nearer base vertex 2; the sliver's area changes hands, the total does not
    assert surgery.cell_list(topo, 0) == [0, 1, 2, 4]
    assert surgery.cell_list(topo, 2) == [0, 4, 2, 3, 6, 7, 8]
    assert surgery.cell_list(topo, 1) == surgery.cell_list(t.topology, 1)
    da = out.areas() - t.areas()
    assert da[0] < 0 and da[2] == pytest.approx(-da[0], abs=1e-12) and da[1] == 0.0
    assert plan.event.kind == "fold" and plan.event.lost == (0, 1) and plan.event.gained == (1, 2)
    # the tip is left two-fold between cells 1 and 2: a short edge there merges it away
    assert topo.vertex_degree[3] == 2
    e = int(np.flatnonzero(np.all(np.sort(topo.edges, axis=1) == [2, 3], axis=1))[0])
    assert surgery.t1_form(topo, e, set(topo.border_vertices.tolist()))[0] == "merge"


def test_a_triangle_has_no_fold():
    t = generate.hexagonal(4, 4)
    tri = Tissue(np.array([[0, 0], [1, 0], [0, 1.0]]), [[0, 1, 2]])
    assert surgery.plan_fold(tri.vertices, tri.topology, None, False, 0, 0, 0.0) is None
    assert surgery.fold_tips(t.vertices, t.topology, t.box_lengths, True, 0, 0.1) == []  # no spike in a hexagon


def _hourglass():
    """Cell 0 pinched: the tip 4 of cell 1's V pushed down onto 0's bottom edge 0 -> 1 (1e-9
    above it), which cuts 0 into the lobes 1 2 3 4 (area 3) and 4 5 6 0 (area 2.5); cell 2 is
    below that edge."""
    v = np.array([[0, 0], [4, 0], [4, 2], [3, 2], [2, 1e-9], [0.5, 2], [0, 2], [4, 4], [0, 4], [0, -1], [4, -1]],
                 float)
    return Tissue(v, [[0, 1, 2, 3, 4, 5, 6], [3, 2, 7, 8, 6, 5, 4], [9, 10, 1, 0]])


def test_a_pinched_cell_gives_its_smaller_lobe_to_the_cell_across_without_moving_a_vertex():
    t = _hourglass()
    assert surgery.pinch_points(t.vertices, t.topology, None, False, 0, 1e-3) == [(pytest.approx(1e-9), 4, 0)]
    assert surgery.pinch_points(t.vertices, t.topology, None, False, 1, 1e-3) == []
    plan = surgery.plan_pinch(t.vertices, t.topology, None, False, 0, 4, 0, 0.5)
    verts, topo, keep = surgery.rebuild(t.vertices, t.topology, [plan])
    out = t.with_topology(topo, verts)
    _check_mesh(out)
    assert np.array_equal(verts, t.vertices)
    assert surgery.cell_list(topo, 0) == [1, 2, 3, 4]
    assert surgery.cell_list(topo, 2) == [9, 10, 1, 4, 5, 6, 0]  # runs round the lobe through 4
    assert out.areas() - t.areas() == pytest.approx([-2.5, 0.0, 2.5], abs=1e-8)
    assert plan.event.kind == "pinch" and plan.event.lost == (0, -1) and plan.event.gained == (2, -1)


def test_a_flat_triangle_is_removed_whole_and_keeps_the_ids_of_the_others():
    # triangle 0 with its vertex 2 on its edge 0 -> 1: a T2 that merges nothing (the centroid
    # merge would move vertices 2 apart); cell 2 below gains vertex 2
    v = np.array([[0, 0], [2, 0], [1, 1e-9], [0, -1], [2, -1], [2, 1], [0, 1]], float)
    t = Tissue(v, [[0, 1, 2], [2, 1, 5, 6, 0], [3, 4, 1, 0]]).replace(cell_ids=[10, 11, 12])
    plan = surgery.plan_pinch(t.vertices, t.topology, None, False, 0, 2, 0, 0.5)
    assert plan.kind == "t2" and plan.removed == (0,) and plan.event.vertex == 2
    verts, topo, keep = surgery.rebuild(t.vertices, t.topology, [plan])
    out = t.after_surgery(topo, verts, keep, np.zeros(topo.border_segments.shape[0]), None)
    _check_mesh(out)
    assert out.cell_ids.tolist() == [11, 12] and surgery.cell_list(topo, 1) == [3, 4, 1, 2, 0]
    assert np.array_equal(verts, t.vertices) and out.areas().sum() == pytest.approx(t.areas().sum(), abs=1e-15)


def _four_fold():
    """Inner vertex 0, four-fold (cells 0 above, 2 and 3 to the left, 1 below), 0.005 from the
    three-fold vertex 1 (cells 0, 1 and 4 to the right)."""
    v = np.array([[0, 0], [0.005, 0], [-1, 1], [-1, 0], [-1, -1], [1, 1], [1, -1], [0, 1.5], [0, -1.5],
                  [-2, 0.5], [-2, -0.5], [2, 0]], float)
    return Tissue(v, [[0, 1, 5, 7, 2], [1, 0, 4, 8, 6], [3, 0, 2, 9], [4, 0, 3, 10], [5, 1, 6, 11]])


def test_a_collapsed_edge_at_a_four_fold_vertex_gets_a_t1():
    t = _four_fold()
    topo = t.topology
    e = int(np.flatnonzero(np.all(np.sort(topo.edges, axis=1) == [0, 1], axis=1))[0])
    plan = surgery.plan_t1(t.vertices, topo, None, False, e, set(topo.border_vertices.tolist()), 0.1, 0.0)
    assert plan is not None and plan.kind == "fourfold"
    verts, new, keep = surgery.rebuild(t.vertices, topo, [plan])
    out = t.with_topology(new, verts, line_tension=0.0)
    _check_mesh(out)
    # cells 0 and 1 stop being neighbours; 3 (next to 1 at the four-fold end) and 4 become neighbours
    assert surgery.cell_list(new, 0) == [0, 5, 7, 2] and surgery.cell_list(new, 1) == [1, 4, 8, 6]
    assert surgery.cell_list(new, 3) == [4, 1, 0, 3, 10] and surgery.cell_list(new, 4) == [5, 0, 1, 6, 11]
    assert new.vertex_degree[:2].tolist() == [4, 3]
    assert float(np.hypot(*(verts[1] - verts[0]))) == pytest.approx(0.1)
