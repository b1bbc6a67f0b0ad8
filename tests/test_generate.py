"""Tests for vmenv.generate.

The geometry tests exercise the private ``_*_geometry`` functions, which do
not need ``vmenv.tissue``; the ``test_*_builds_tissue`` tests construct the
real Tissue and need the lead's ``vmenv.tissue`` module.
"""

import numpy as np
import pytest

from vmenv import generate as gen


# --------------------------------------------------------------------------
# independent geometry checks (deliberately not reusing generate's helpers)
# --------------------------------------------------------------------------


def polygon(vertices, cell, box):
    pts = np.asarray(vertices)[np.asarray(cell)]
    if box is None:
        return pts
    box = np.asarray(box, dtype=float)
    out = [pts[0]]
    for a, b in zip(pts[:-1], pts[1:]):
        d = b - a
        d -= box * np.round(d / box)
        out.append(out[-1] + d)
    return np.array(out)


def shoelace(poly):
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)


def areas(vertices, cells, box):
    return np.array([shoelace(polygon(vertices, c, box)) for c in cells])


def valence(vertices, cells):
    return np.bincount(np.concatenate(cells), minlength=len(vertices))


def edges(cells):
    return {
        tuple(sorted((int(c[k]), int(c[(k + 1) % len(c)]))))
        for c in cells
        for k in range(len(c))
    }


def euler(vertices, cells):
    return len(vertices) - len(edges(cells)) + len(cells)


def assert_well_formed(vertices, cells):
    assert vertices.dtype == np.float64 and vertices.shape[1] == 2
    for c in cells:
        assert len(c) >= 3
        assert len(set(int(i) for i in c)) == len(c)
    assert np.all(valence(vertices, cells) >= 1)


def same_geometry(a, b):
    va, ca, ba = a[:3]
    vb, cb, bb = b[:3]
    return (
        ba == bb
        and np.array_equal(va, vb)
        and len(ca) == len(cb)
        and all(np.array_equal(x, y) for x, y in zip(ca, cb))
    )


# --------------------------------------------------------------------------
# periodic Voronoi
# --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def pv50():
    return gen._periodic_voronoi_geometry(50, np.random.default_rng(1), return_centres=True)


def test_periodic_voronoi_areas_ccw_and_sum_to_box(pv50):
    vertices, cells, box, _ = pv50
    a = areas(vertices, cells, box)
    assert np.all(a > 0)
    assert a.sum() == pytest.approx(box[0] * box[1], rel=1e-9)
    assert box[0] * box[1] == pytest.approx(50.0, rel=1e-12)


def test_periodic_voronoi_topology(pv50):
    vertices, cells, box, _ = pv50
    assert_well_formed(vertices, cells)
    assert len(cells) == 50
    assert len(vertices) == 2 * len(cells)
    assert np.all(valence(vertices, cells) == 3)
    assert euler(vertices, cells) == 0  # torus


def test_periodic_voronoi_vertices_wrapped_and_cells_small(pv50):
    vertices, cells, box, _ = pv50
    assert np.all(vertices >= 0) and np.all(vertices < np.asarray(box))
    for c in cells:
        extent = np.ptp(polygon(vertices, c, box), axis=0)
        assert np.all(extent < 0.5 * np.asarray(box))


def test_periodic_voronoi_no_duplicate_vertex_images(pv50):
    vertices, _, box, _ = pv50
    box = np.asarray(box)
    d = vertices[:, None, :] - vertices[None, :, :]
    d -= box * np.round(d / box)
    dist = np.hypot(d[..., 0], d[..., 1])
    np.fill_diagonal(dist, np.inf)
    assert dist.min() > 1e-6


def test_periodic_voronoi_centres_inside_their_cells(pv50):
    vertices, cells, box, centres = pv50
    assert centres.shape == (50, 2)
    box = np.asarray(box)
    for c, x in zip(cells, centres):
        poly = polygon(vertices, c, box)
        # bring the centre next to the polygon, then check it is left of every edge
        x = x - box * np.round((x - poly[0]) / box)
        e = np.roll(poly, -1, axis=0) - poly
        r = x - poly
        assert np.all(e[:, 0] * r[:, 1] - e[:, 1] * r[:, 0] > 0)


def test_periodic_voronoi_reproducible():
    a = gen._periodic_voronoi_geometry(50, np.random.default_rng(1))
    b = gen._periodic_voronoi_geometry(50, np.random.default_rng(1))
    c = gen._periodic_voronoi_geometry(50, np.random.default_rng(2))
    assert same_geometry(a, b)
    assert not same_geometry(a, c)


def test_periodic_voronoi_lloyd_reduces_area_spread():
    v0, c0, b0 = gen._periodic_voronoi_geometry(50, np.random.default_rng(1))
    v5, c5, b5 = gen._periodic_voronoi_geometry(50, np.random.default_rng(1), lloyd=5)
    a0, a5 = areas(v0, c0, b0), areas(v5, c5, b5)
    assert a5.std() < a0.std()
    assert np.all(a5 > 0)
    assert np.all(valence(v5, c5) == 3)
    assert a5.sum() == pytest.approx(b5[0] * b5[1], rel=1e-9)


def test_periodic_voronoi_aspect_and_mean_area():
    v, c, box = gen._periodic_voronoi_geometry(
        40, np.random.default_rng(3), aspect=2.0, mean_area=0.5
    )
    assert box[0] / box[1] == pytest.approx(2.0)
    assert box[0] * box[1] == pytest.approx(20.0)
    a = areas(v, c, box)
    assert np.all(a > 0) and a.sum() == pytest.approx(20.0, rel=1e-9)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(n_cells=2),
        dict(n_cells=50, mean_area=-1.0),
        dict(n_cells=50, mean_area=0.0),
        dict(n_cells=50, lloyd=-1),
        dict(n_cells=50, aspect=0.0),
        dict(n_cells=50, p0=-3.6),
        dict(n_cells=50.5),
    ],
)
def test_periodic_voronoi_bad_arguments(kwargs):
    n = kwargs.pop("n_cells")
    with pytest.raises(ValueError):
        gen.periodic_voronoi(n, seed=0, **kwargs)


def test_periodic_voronoi_too_few_cells_raises():
    with pytest.raises(ValueError, match="n_cells=4"):
        gen.periodic_voronoi(4, seed=0)


# --------------------------------------------------------------------------
# honeycomb
# --------------------------------------------------------------------------


def test_hexagonal_periodic_geometry():
    vertices, cells, box = gen._hexagonal_geometry(5, 4, area=2.5)
    a = areas(vertices, cells, box)
    np.testing.assert_allclose(a, 2.5, rtol=1e-12, atol=0)
    assert a.sum() == pytest.approx(box[0] * box[1], rel=1e-12)
    s = np.sqrt(2 * 2.5 / (3 * np.sqrt(3)))
    assert box == pytest.approx((5 * np.sqrt(3) * s, 4 * 1.5 * s))
    assert_well_formed(vertices, cells)
    assert len(cells) == 20 and len(vertices) == 40
    assert np.all(valence(vertices, cells) == 3)
    assert euler(vertices, cells) == 0
    assert np.all(vertices >= 0) and np.all(vertices < np.asarray(box))


def test_hexagonal_free_patch_geometry():
    vertices, cells, box = gen._hexagonal_geometry(4, 3, area=1.0, periodic=False)
    assert box is None
    a = areas(vertices, cells, None)
    np.testing.assert_allclose(a, 1.0, rtol=1e-12, atol=0)
    assert_well_formed(vertices, cells)
    val = valence(vertices, cells)
    assert set(np.unique(val)) == {1, 2, 3}
    assert euler(vertices, cells) == 1  # disk


def test_hexagonal_noise_is_seeded():
    a = gen._hexagonal_geometry_checked(4, 4, 1.0, True, 0.05, 7)
    b = gen._hexagonal_geometry_checked(4, 4, 1.0, True, 0.05, 7)
    c = gen._hexagonal_geometry_checked(4, 4, 1.0, True, 0.05, 8)
    plain = gen._hexagonal_geometry(4, 4, 1.0)
    assert same_geometry(a, b) and not same_geometry(a, c)
    assert not np.allclose(a[0], plain[0])
    ar = areas(*a)
    assert np.all(ar > 0) and ar.sum() == pytest.approx(a[2][0] * a[2][1], rel=1e-9)


@pytest.mark.parametrize(
    "args, kwargs, match",
    [
        ((4, 3), {}, "ny"),
        ((4, 5), {}, "ny"),
        ((4, 2), {}, "ny"),
        ((2, 4), {}, "nx"),
        ((0, 2), dict(periodic=False), "nx"),
        ((4, 4), dict(mean_area=-1.0), "area"),
        ((4, 4), dict(noise=-0.1), "noise"),
        ((4, 4), dict(noise=5.0, seed=0), "noise"),
        ((4, 4), dict(p0=0.0), "p0"),
    ],
)
def test_hexagonal_bad_arguments(args, kwargs, match):
    with pytest.raises(ValueError, match=match):
        gen.hexagonal(*args, **kwargs)


# --------------------------------------------------------------------------
# free Voronoi patch
# --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def patch80():
    return gen._voronoi_patch_geometry(80, np.random.default_rng(1))


def test_voronoi_patch_geometry(patch80):
    vertices, cells, box = patch80
    assert box is None
    assert len(cells) == 80
    assert_well_formed(vertices, cells)
    a = areas(vertices, cells, None)
    assert np.all(a > 0)
    R2 = 80 / np.pi
    assert a.sum() == pytest.approx(np.pi * R2, rel=0.2)
    val = valence(vertices, cells)
    assert val.min() >= 1 and val.max() <= 3
    assert np.any(val == 3) and np.any(val < 3)
    assert euler(vertices, cells) == 1  # a single disk-like patch


def test_voronoi_patch_lloyd_and_reproducible():
    a = gen._voronoi_patch_geometry(60, np.random.default_rng(4), lloyd=3)
    b = gen._voronoi_patch_geometry(60, np.random.default_rng(4), lloyd=3)
    c = gen._voronoi_patch_geometry(60, np.random.default_rng(4))
    assert same_geometry(a, b) and not same_geometry(a, c)
    assert areas(*a).std() < areas(*c).std()
    assert np.all(areas(*a) > 0) and len(a[1]) == 60


@pytest.mark.parametrize("kwargs", [dict(n_cells=2), dict(n_cells=30, mean_area=-1.0)])
def test_voronoi_patch_bad_arguments(kwargs):
    n = kwargs.pop("n_cells")
    with pytest.raises(ValueError):
        gen.voronoi_patch(n, seed=0, **kwargs)


# --------------------------------------------------------------------------
# cell types
# --------------------------------------------------------------------------


def test_assign_types_counts_and_seed():
    t = gen.assign_types(100, 3, seed=0, fractions=[0.5, 0.3, 0.2])
    assert t.shape == (100,) and t.dtype.kind == "i"
    assert np.bincount(t, minlength=3).tolist() == [50, 30, 20]
    assert np.array_equal(t, gen.assign_types(100, 3, seed=0, fractions=[5, 3, 2]))
    assert not np.array_equal(t, gen.assign_types(100, 3, seed=1, fractions=[5, 3, 2]))
    even = gen.assign_types(10, 3, seed=np.random.default_rng(0))
    assert sorted(np.bincount(even).tolist()) == [3, 3, 4]


@pytest.mark.parametrize(
    "args, kwargs",
    [
        ((0, 2), {}),
        ((10, 0), {}),
        ((10, 2), dict(fractions=[1.0])),
        ((10, 2), dict(fractions=[1.0, -0.5])),
        ((10, 2), dict(fractions=[0.0, 0.0])),
    ],
)
def test_assign_types_bad_arguments(args, kwargs):
    with pytest.raises(ValueError):
        gen.assign_types(*args, **kwargs)


# --------------------------------------------------------------------------
# public functions (need vmenv.tissue)
# --------------------------------------------------------------------------


def test_hexagonal_builds_tissue():
    from vmenv.tissue import Tissue

    assert isinstance(gen.hexagonal(4, 4, seed=0), Tissue)
    assert isinstance(gen.hexagonal(4, 4, seed=0, noise=0.05), Tissue)
    assert isinstance(gen.hexagonal(3, 3, periodic=False), Tissue)


def test_periodic_voronoi_builds_tissue():
    from vmenv.tissue import Tissue

    assert isinstance(gen.periodic_voronoi(50, seed=1, lloyd=2), Tissue)
    K_A = np.linspace(0.5, 1.5, 30)
    assert isinstance(gen.periodic_voronoi(30, seed=2, K_A=K_A, p0=3.8), Tissue)


def test_voronoi_patch_builds_tissue():
    from vmenv.tissue import Tissue

    assert isinstance(gen.voronoi_patch(40, seed=1), Tissue)
