"""Bad input gets a ValueError that names the problem and the offending cell/vertex/parameter."""

import numpy as np
import pytest

import vmenv
from vmenv import generate

SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


def two_squares():
    v = np.array([[0, 0], [1, 0], [2, 0], [2, 1], [1, 1], [0, 1]], dtype=float)
    return v, [[0, 1, 4, 5], [1, 2, 3, 4]]


def test_valid_two_square_tissue_builds():
    v, cells = two_squares()
    t = vmenv.Tissue(v, cells)
    np.testing.assert_allclose(t.areas(), [1.0, 1.0])
    assert t.border == "free" and t.n_edges == 7


@pytest.mark.parametrize("vertices, match", [
    (np.zeros((6, 3)), r"shape \(Nv, 2\)"),
    (np.zeros(12), r"shape \(Nv, 2\)"),
    (np.array([["a", "b"]] * 6), "real numeric"),
    (np.zeros((6, 2), dtype=complex), "real numeric"),
])
def test_wrong_vertex_shape_or_dtype(vertices, match):
    with pytest.raises(ValueError, match=match):
        vmenv.Tissue(vertices, two_squares()[1])


@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_non_finite_coordinate_names_the_vertex(value):
    v, cells = two_squares()
    v[3, 1] = value
    with pytest.raises(ValueError, match="vertex 3"):
        vmenv.Tissue(v, cells)


@pytest.mark.parametrize("name", ["K_A", "A0", "K_L", "L0"])
def test_non_finite_parameter_names_parameter_and_cell(name):
    v, cells = two_squares()
    with pytest.raises(ValueError, match=f"{name} of cell 1"):
        vmenv.Tissue(v, cells, **{name: [1.0, np.nan]})


@pytest.mark.parametrize("name", ["K_A", "K_L"])
@pytest.mark.parametrize("value", [0.0, -1.0])
def test_non_positive_stiffness(name, value):
    v, cells = two_squares()
    with pytest.raises(ValueError, match=f"{name} of cell 0 .* must be > 0"):
        vmenv.Tissue(v, cells, **{name: [value, 1.0]})


def test_negative_target_perimeter():
    v, cells = two_squares()
    with pytest.raises(ValueError, match="L0 of cell 1"):
        vmenv.Tissue(v, cells, L0=[3.0, -1.0])


def test_target_area_may_be_negative_as_the_gauge_allows():
    v, cells = two_squares()
    assert vmenv.Tissue(v, cells, A0=[-0.5, 2.0]).A0[0] == -0.5


def test_parameter_array_of_wrong_length():
    v, cells = two_squares()
    with pytest.raises(ValueError, match="K_A has shape .* length 2"):
        vmenv.Tissue(v, cells, K_A=[1.0, 2.0, 3.0])


def test_cell_with_fewer_than_three_vertices():
    v, cells = two_squares()
    with pytest.raises(ValueError, match="cell 1 has 2 vertices"):
        vmenv.Tissue(v, [cells[0], [2, 3]])


def test_repeated_vertex_in_a_cell():
    v, cells = two_squares()
    with pytest.raises(ValueError, match="cell 1: vertex 3 is repeated"):
        vmenv.Tissue(v, [cells[0], [1, 2, 3, 3, 4]])


@pytest.mark.parametrize("bad", [6, -1])
def test_index_out_of_range(bad):
    v, cells = two_squares()
    with pytest.raises(ValueError, match=f"cell 1: vertex index {bad} out of range"):
        vmenv.Tissue(v, [cells[0], [1, 2, bad, 4]])


def test_non_integer_indices():
    v, cells = two_squares()
    with pytest.raises(ValueError, match="cell 0: vertex indices must be integers"):
        vmenv.Tissue(v, [[0, 1.5, 4, 5], cells[1]])


def test_clockwise_cell():
    v, cells = two_squares()
    with pytest.raises(ValueError, match="cell 0 is clockwise"):
        vmenv.Tissue(v, [cells[0][::-1], cells[1]])
    with pytest.raises(ValueError, match="cell 0 is clockwise"):
        vmenv.Tissue(SQUARE, [[3, 2, 1, 0]])


def test_self_intersecting_cell():
    bow = np.array([[0, 0], [2, 0], [0, 2], [2, 2], [1, -3]], dtype=float)
    with pytest.raises(ValueError, match="cell 0 is self-intersecting"):
        vmenv.Tissue(bow, [[0, 4, 1, 2, 3]])


def test_vertex_used_by_no_cell():
    v, cells = two_squares()
    v = np.vstack([v, [5.0, 5.0]])
    with pytest.raises(ValueError, match="vertex 6 is used by no cell"):
        vmenv.Tissue(v, cells)


def test_overlapping_cells():
    with pytest.raises(ValueError, match="used in the same direction by cells 0 and 1"):
        vmenv.Tissue(SQUARE, [[0, 1, 2, 3], [0, 1, 2, 3]])


def test_cell_too_large_for_the_periodic_box():
    """A 3 x 3 lattice whose last column is 2.4 wide in a box 3 wide: its horizontal edges are
    longer than half the box, so minimum-image edges cannot represent the cell."""
    xs, n = np.array([0.0, 0.3, 0.6]), 3
    v = np.array([[xs[x], float(y)] for y in range(n) for x in range(n)])
    idx = lambda x, y: (y % n) * n + (x % n)  # noqa: E731
    cells = [[idx(x, y), idx(x + 1, y), idx(x + 1, y + 1), idx(x, y + 1)] for y in range(n) for x in range(n)]
    with pytest.raises(ValueError, match=r"cell \d+ .*half the box"):
        vmenv.Tissue(v, cells, box=(3.0, 3.0))
    ok = np.array([[float(x), float(y)] for y in range(n) for x in range(n)])
    assert vmenv.Tissue(ok, cells, box=(3.0, 3.0)).n_cells == 9


def test_periodic_cells_must_tile_the_box():
    t = generate.hexagonal(4, 4)
    with pytest.raises(ValueError, match="no neighbour cell"):
        vmenv.Tissue(t.vertices, t.cells[:-1], box=t.box)


@pytest.mark.parametrize("kw, match", [
    (dict(box=(1.0, -1.0)), "box must be"),
    (dict(border="sticky"), "border must be one of"),
    (dict(border="periodic"), "border='periodic' goes with a box"),
    (dict(border="driven"), "needs border_velocity"),
    (dict(border_velocity=np.zeros((6, 2))), "only used with border='driven'"),
    (dict(gamma=0.0), "gamma must be"),
    (dict(line_tension=[1.0, 2.0]), "line_tension has shape"),
    (dict(cell_types=[0, 1, 2]), "cell_types must be 2 integers"),
])
def test_bad_keywords(kw, match):
    v, cells = two_squares()
    with pytest.raises(ValueError, match=match):
        vmenv.Tissue(v, cells, **kw)


def test_driven_border_velocity_of_wrong_shape():
    v, cells = two_squares()
    with pytest.raises(ValueError, match="border_velocity has shape"):
        vmenv.Tissue(v, cells, border="driven", border_velocity=np.zeros((3, 2)))


def test_replace_rejects_unknown_fields_and_keeps_topology():
    t = generate.hexagonal(4, 4)
    with pytest.raises(ValueError, match="unknown field"):
        t.replace(K_B=1.0)
    u = t.replace(A0=2.0, K_A=np.arange(1, t.n_cells + 1.0))
    assert u.topology is t.topology
    assert np.all(u.A0 == 2.0) and np.all(t.A0 == 1.0)
    with pytest.raises(ValueError, match="vertex 0 has a non-finite"):
        t.replace(vertices=np.full_like(t.vertices, np.nan))


def test_tissue_arrays_are_read_only():
    t = generate.hexagonal(4, 4)
    with pytest.raises(ValueError):
        t.vertices[0, 0] = 1.0
    with pytest.raises(ValueError):
        t.K_A[0] = 2.0
