"""vmenv.segmentation: tissues from label masks and from tracked tables."""

import numpy as np
import pytest

from vmenv import generate, segmentation as seg


def _match_areas(t, t_back, labels, px):
    """|A - A_true| within a one-pixel band around each cell's outline."""
    true = t.areas()[labels - 1]
    band = t.perimeters()[labels - 1] * px
    assert np.all(np.abs(t_back.areas() - true) <= band), np.max(np.abs(t_back.areas() - true) / band)


def test_periodic_voronoi_mask_gives_back_its_cells():
    t = generate.periodic_voronoi(30, seed=3, lloyd=2)
    px = t.box[0] / 120
    shape = (int(round(t.box[1] / px)), 120)
    mask = seg.rasterize(t, shape, pixel_size=px)
    back, labels = seg.from_mask(mask, pixel_size=px, periodic=True, return_labels=True)
    assert back.n_cells == t.n_cells and back.periodic
    assert np.array_equal(labels, np.arange(1, t.n_cells + 1))
    _match_areas(t, back, labels, px)
    assert back.areas().sum() == pytest.approx(t.box[0] * t.box[1], rel=1e-9)
    # neighbour counts are topology: a three-fold junction is found for every true vertex
    assert np.mean(np.diff(back.topology.ptr) == np.diff(t.topology.ptr)) > 0.9


def test_free_voronoi_patch_mask_gives_back_its_cells():
    t = generate.voronoi_patch(20, seed=5, lloyd=2)
    px = 0.04
    origin = t.vertices.min(axis=0) - 0.3
    ext = t.vertices.max(axis=0) + 0.3 - origin
    mask = seg.rasterize(t, (int(ext[1] / px) + 1, int(ext[0] / px) + 1), pixel_size=px, origin=origin)
    back, labels = seg.from_mask(mask, pixel_size=px, origin=origin, return_labels=True, K_A=2.0)
    assert back.n_cells == t.n_cells and back.border == "free"
    assert np.all(back.K_A == 2.0)
    _match_areas(t, back, labels, px)


def _blocks():
    m = np.zeros((12, 12), dtype=int)
    m[:, :4], m[:, 4:8], m[:6, 8:], m[6:, 8:] = 1, 2, 3, 4
    return m


def test_block_mask_exact_geometry():
    t = seg.from_mask(_blocks(), pixel_size=0.5)
    np.testing.assert_allclose(t.areas(), 0.25 * np.array([48, 48, 24, 24]))
    # junctions with >= 3 labels (outside counts as one): 5 where two cells meet the outline,
    # 1 inside (labels 2, 3, 4 at x=8, y=6); plus the 4 image corners kept by Douglas-Peucker
    assert t.n_vertices == 10 and t.topology.vertex_degree.max() == 3


def test_hole_is_refused_naming_the_labels():
    m = _blocks()
    m[5:7, 3:5] = 0  # background between labels 1 and 2
    with pytest.raises(ValueError, match=r"hole .* labels \[1, 2\]"):
        seg.from_mask(m)


def test_split_label_is_refused():
    m = _blocks()
    m[0:2, 10:12] = 1
    with pytest.raises(ValueError, match="label 1 is split into 2"):
        seg.from_mask(m)


def test_enclosed_label_is_refused():
    m = _blocks()
    m[4:7, 1:3] = 9
    with pytest.raises(ValueError, match=r"label 1 encloses labels \[9\]"):
        seg.from_mask(m)


def test_label_touching_itself_at_a_corner_is_refused():
    m = np.array([[1, 1, 1, 2],
                  [1, 3, 1, 2],
                  [1, 1, 4, 2],   # label 1 meets itself diagonally at corner (x=2, y=2)
                  [2, 2, 2, 2]])
    with pytest.raises(ValueError, match=r"label 1 touches itself diagonally at pixel corner \(x=2, y=2\)"):
        seg.from_mask(m)


def test_overlapping_masks_are_refused_naming_both():
    stack = np.zeros((3, 8, 8), dtype=bool)
    stack[0, :, :4] = True
    stack[1, :, 4:] = True
    stack[2, :4, 3:5] = True  # overlaps both
    with pytest.raises(ValueError, match=r"labels \[1, 3\]"):
        seg.from_mask(stack)
    stack[2] = False
    stack[2, :4, :4], stack[0, :4, :4] = True, False
    assert seg.from_mask(stack).n_cells == 3


def test_bad_masks():
    with pytest.raises(ValueError, match="integer labels"):
        seg.from_mask(np.zeros((4, 4)))
    with pytest.raises(ValueError, match="no labelled cell"):
        seg.from_mask(np.zeros((4, 4), dtype=int))
    with pytest.raises(ValueError, match="fully labelled"):
        m = _blocks()
        m[0, 0] = 0
        seg.from_mask(m, periodic=True)


def _tables(t, n_frames=3, clockwise=False):
    """Long-format tables of a tissue moving rigidly, with scrambled track ids."""
    rng = np.random.default_rng(0)
    vid = rng.permutation(1000)[:t.n_vertices] + 7
    cid = rng.permutation(500)[:t.n_cells]
    v = {"frame": [], "vertex": [], "x": [], "y": [], "time": []}
    c = {"frame": [], "cell": [], "vertex": []}
    for f in range(n_frames):
        for i in rng.permutation(t.n_vertices):
            v["frame"].append(f), v["vertex"].append(vid[i]), v["time"].append(0.5 * f)
            v["x"].append(t.vertices[i, 0] + 0.1 * f), v["y"].append(t.vertices[i, 1])
        for k, cell in enumerate(t.cells):
            for i in (cell[::-1] if clockwise else cell):
                c["frame"].append(f), c["cell"].append(cid[k]), c["vertex"].append(vid[i])
    return v, c, vid, cid


def test_tables_round_trip_and_stack():
    t = generate.voronoi_patch(15, seed=2, lloyd=1)
    v, c, vid, cid = _tables(t, clockwise=True)
    frames = seg.from_tables(v, c)
    assert len(frames) == 3 and np.array_equal(frames.times, [0.0, 0.5, 1.0])
    order = np.argsort(cid)
    for f, tis in enumerate(frames.tissues):
        np.testing.assert_allclose(np.sort(tis.areas()), np.sort(t.areas()), rtol=1e-12)
        np.testing.assert_allclose(tis.areas(), t.areas()[order], rtol=1e-12)
        assert np.array_equal(frames.vertex_ids[f], np.sort(vid))
    stacked = frames.stacked()
    assert stacked["vertices"].shape == (3, t.n_vertices, 2)
    np.testing.assert_allclose(stacked["vertices"][2] - stacked["vertices"][0], [[0.2, 0.0]] * t.n_vertices)


def test_table_errors_name_frame_and_track():
    t = generate.voronoi_patch(10, seed=2, lloyd=1)
    v, c, vid, cid = _tables(t, n_frames=2)
    c["vertex"][-1] = 99999
    with pytest.raises(ValueError, match=r"frame 1: cell \d+ uses vertex 99999"):
        seg.from_tables(v, c)
    with pytest.raises(ValueError, match="no column 'x'"):
        seg.from_tables({k: val for k, val in v.items() if k != "x"}, c)
