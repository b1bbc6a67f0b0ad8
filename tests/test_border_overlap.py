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
