"""A bordered tissue's outline must stay simple: a border that folds onto itself (a vertex
across another cell's border edge) passes every per-cell test, so the validator and the step
loops test the border edges against each other (issue 14)."""

import numpy as np
import pytest

import vmenv
from vmenv.errors import SimulationError
from vmenv.tissue.tissue import Tissue

# two cells sharing the edge 1-2: a square A and a six-sided B whose tip, vertex 7, hangs
# over A's top edge 2-3 (at y = 1.05 the outline is simple; at y = 0.8 it crosses it)
_V = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [2, 0], [2, 1.5], [0.5, 1.5], [0.5, 1.05]], dtype=float)
_CELLS = [[0, 1, 2, 3], [1, 4, 5, 6, 7, 2]]


def _folded():
    v = _V.copy()
    v[7] = [0.5, 0.8]
    return v


def test_validate_refuses_a_border_folded_onto_itself():
    Tissue(_V, _CELLS)  # the unfolded patch is fine
    with pytest.raises(ValueError, match=r"border edges 2->3 \(cell 0\) and 6->7 \(cell 1\) cross"):
        Tissue(_folded(), _CELLS)
    # each cell alone is a simple counter-clockwise polygon: only the border test sees the fold
    for cell in _CELLS:
        Tissue(_folded()[cell], [list(range(len(cell)))])


def _pushed_down(speed=1.0):
    """Every vertex is on the border, driven: vertex 7 moves down through A's top edge."""
    t = Tissue(_V, _CELLS)
    vel = np.zeros((t.topology.border_vertices.size, 2))
    vel[list(t.topology.border_vertices).index(7)] = [0.0, -speed]
    return t.replace(border="driven", border_velocity=vel)


@pytest.mark.parametrize("compiled", [True, False])
def test_a_run_does_not_step_through_a_folded_border(compiled):
    with pytest.raises(SimulationError) as info:
        vmenv.integrate(_pushed_down(), 0.5, compiled=compiled, t1=False)
    exc = info.value
    # it stops where vertex 7 reaches the edge (y = 1 at t = 0.05), on a valid tissue, naming
    # the two cells whose border edges would cross
    assert exc.time == pytest.approx(0.05, abs=1e-6)
    exc.last_valid.validate()
    assert sorted(exc.cells) == [0, 1]


def test_compiled_and_python_loops_stop_at_the_same_step():
    stops = []
    for compiled in (True, False):
        with pytest.raises(SimulationError) as info:
            vmenv.integrate(_pushed_down(), 0.5, compiled=compiled, t1=False)
        stops.append((info.value.step, info.value.time))
    assert stops[0] == stops[1]


def test_with_topological_events_on_every_returned_mesh_is_unfolded():
    try:
        out = vmenv.integrate(_pushed_down(), 0.5).tissue
    except SimulationError as exc:
        out = exc.last_valid
    out.validate()


def _touching():
    """The patch with vertex 7 on A's top edge (1e-9 above it): the border has just met itself."""
    v = _V.copy()
    v[7] = [0.5, 1.0 + 1e-9]
    return Tissue(v, _CELLS)


def test_t3_gives_the_pocket_to_the_cell_whose_border_edge_is_met():
    from vmenv.tissue import surgery

    t = _touching()
    topo = t.topology
    s = int(np.flatnonzero((topo.border_segments == [2, 3]).all(axis=1))[0])
    assert surgery.border_pinch_points(t.vertices, topo, [0, 1], 1e-3)[0][1:] == (7, s)
    plan = surgery.plan_t3(t.vertices, topo, None, False, 7, s, 0.3)
    verts, new, keep = surgery.rebuild(t.vertices, topo, [plan])
    out = t.with_topology(new, verts, line_tension=0.0)
    out.validate()
    # A runs round the pocket (7 -> 2 -> the point of 2-3 that 7 meets) through 7; no vertex
    # moves; the outline stays one loop, and vertex 2 is left inside, between A and B only
    assert surgery.cell_list(new, 0) == [0, 1, 2, 7, 3]
    assert surgery.cell_list(new, 1) == _CELLS[1]
    assert np.array_equal(verts, t.vertices)
    assert sorted(new.border_vertices.tolist()) == [0, 1, 3, 4, 5, 6, 7]
    # A gains the pocket, the triangle 2, 7 (1e-9 above 2-3), 3; B keeps its area
    assert out.areas() - t.areas() == pytest.approx([0.5e-9, 0.0], abs=1e-14)
    assert plan.event.kind == "t3" and plan.event.gained == (0, -1)


@pytest.mark.parametrize("compiled", [True, False])
def test_a_border_folding_onto_itself_is_repaired_and_the_run_goes_on(compiled):
    # dbfbd5d stopped at t = 0.3 ("step size underflow ... cells [0, 1]"): vertex 7 met A's top edge
    out = vmenv.integrate(_pushed_down(), 0.5, compiled=compiled)
    out.tissue.validate()
    t3 = [e for e in out.t1_events if e.kind == "t3"]
    assert len(t3) == 1 and t3[0].gained == (0, -1) and t3[0].time == pytest.approx(0.3, abs=1e-4)
    assert out.times[-1] == 0.5
    # the tip (merged with its corner 6 at t = 0.05, 0.25 higher) went on down, inside A's old square
    tip = out.tissue.vertices[np.isclose(out.tissue.vertices[:, 0], 0.5)]
    assert tip[:, 1] == pytest.approx([1.25 - 0.45], abs=1e-6)
