"""Initial-condition generators for vertex-model tissues.

Each public generator returns a :class:`vmenv.tissue.Tissue` with default
mechanical parameters (``K_A``, ``A0`` = mean cell area, ``K_L``,
``L0 = p0 * sqrt(A0)``).  The geometric work is done by private functions that
return plain arrays ``(vertices, cells, box)`` so it can be tested without the
Tissue class:

- :func:`hexagonal` -- regular honeycomb, periodic or free patch
  (:func:`_hexagonal_geometry`).
- :func:`periodic_voronoi` -- random Voronoi tessellation of a periodic box,
  optionally Lloyd-relaxed (:func:`_periodic_voronoi_geometry`).
- :func:`voronoi_patch` -- free-standing disk-shaped Voronoi patch
  (:func:`_voronoi_patch_geometry`).
- :func:`assign_types` -- random cell-type labels with prescribed fractions.

Conventions (shared with ``vmenv.tissue``): ``vertices`` is a float64 array
``(Nv, 2)``; ``cells`` is a list of int64 arrays of vertex indices in
counter-clockwise order; ``box`` is ``(Lx, Ly)`` or ``None``.  In periodic
tissues vertices lie in ``[0, Lx) x [0, Ly)``, periodic images are a single
vertex, and cell polygons are recovered by chaining minimum-image edge vectors.

All randomness goes through the ``seed`` argument (an int, ``None`` or a
:class:`numpy.random.Generator`), normalised with
:func:`numpy.random.default_rng`.
"""

from __future__ import annotations

import numbers

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import QhullError, Voronoi, cKDTree

from .. import validate
from ..errors import InputError

__all__ = ["hexagonal", "periodic_voronoi", "voronoi_patch", "assign_types"]

# Relative tolerance (times the box / patch size) under which two vertex
# positions are taken to be the same vertex.
_MERGE_RTOL = 1e-9

# Lloyd iterations converge geometrically: after a few hundred the cells no longer change,
# and more would only take time (each is one tessellation).
MAX_LLOYD = 1000

# How many times a Voronoi construction is re-drawn before giving up.
_MAX_ATTEMPTS = 10

# The central copy comes first so its seeds keep indices 0..n-1 in the tiling.
_TILE_OFFSETS = np.array(
    [(0, 0)] + [(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1) if (i, j) != (0, 0)],
    dtype=float,
)


class _DegenerateTessellation(Exception):
    """Raised internally when a draw must be rejected and re-drawn."""


# --------------------------------------------------------------------------
# argument checking
# --------------------------------------------------------------------------


def _check_int(name, value, minimum, maximum=None):
    return validate.integer(name, value, minimum=minimum, maximum=maximum)


def _check_cell_count(n, what):
    """A count of cells the generators can make in bounded time and memory."""
    if n > validate.MAX_CELLS:
        raise InputError(f"{what} asks for {n} cells, more than the {validate.MAX_CELLS} a generator makes "
                         "(vmenv.validate.MAX_CELLS)")
    return n


def _check_positive(name, value):
    return validate.positive(name, value)


def _check_nonnegative(name, value):
    return validate.nonnegative(name, value)


def _rng(seed):
    """numpy's Generator for ``seed``; a seed numpy refuses is named as such."""
    try:
        return np.random.default_rng(seed)
    except (TypeError, ValueError) as exc:
        raise InputError(f"seed must be an int >= 0, None or a numpy.random.Generator, got {seed!r} ({exc})") from None


# Cell areas outside this range are refused up front: Qhull squares coordinates (sqrt of the
# area) and loses every digit beyond it, and the Tissue refuses K_A A0^2 > MAX_SCALE anyway.
_MIN_AREA, _MAX_AREA = 1e-100, 1e50


def _check_area(value):
    area = validate.positive("mean_area", value)
    if not _MIN_AREA <= area <= _MAX_AREA:
        raise InputError(f"mean_area must be in [{_MIN_AREA:g}, {_MAX_AREA:g}] (float64 geometry loses its digits "
                         f"outside; rescale the length unit), got {area:g}")
    return area


def _check_cell_parameter(name, value, n_cells):
    """Accept a scalar or a length-``n_cells`` array for a per-cell parameter."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number or an array of {n_cells} numbers, got {value!r}") from None
    if arr.ndim == 0:
        return float(arr)
    if arr.shape != (n_cells,):
        raise InputError(
            f"{name} must be a scalar or an array of length {n_cells}, "
            f"got shape {arr.shape}"
        )
    return arr


# --------------------------------------------------------------------------
# small geometry helpers
# --------------------------------------------------------------------------


def _wrap(points, box):
    """Wrap points into ``[0, Lx) x [0, Ly)``.

    ``np.mod`` of a tiny negative number rounds to exactly ``L``, which is
    outside the half-open box (and rejected by a periodic cKDTree).
    """
    box = np.asarray(box, dtype=float)
    wrapped = np.mod(points, box)
    return np.where(wrapped >= box, wrapped - box, wrapped)


def _signed_area(polygon):
    x, y = polygon[:, 0], polygon[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _centroid(polygon):
    x, y = polygon[:, 0], polygon[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = 0.5 * cross.sum()
    return np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6.0 * area)


def _unwrapped_polygon(vertices, cell, box):
    """Cell polygon in continuous coordinates by chaining min-image edges."""
    pts = vertices[cell]
    if box is None:
        return pts
    box = np.asarray(box, dtype=float)
    d = np.diff(pts, axis=0)
    d -= box * np.round(d / box)
    return np.vstack([pts[:1], pts[0] + np.cumsum(d, axis=0)])


def _cell_areas(vertices, cells, box):
    return np.array([_signed_area(_unwrapped_polygon(vertices, c, box)) for c in cells])


def _sort_ccw_around(region, vertex_positions, centre):
    """Order a convex region's vertices counter-clockwise around an interior point.

    scipy's Voronoi regions have no guaranteed orientation; a Voronoi cell is
    convex and contains its seed, so the angle about the seed is monotone.
    """
    region = np.asarray(region, dtype=np.int64)
    rel = vertex_positions[region] - centre
    return region[np.argsort(np.arctan2(rel[:, 1], rel[:, 0]), kind="stable")]


def _merge_close_points(points, tol, box=None):
    """Group points closer than ``tol`` (minimum-image distance if ``box``).

    Returns ``(representatives, labels)`` where ``labels[i]`` indexes the
    representative of point ``i`` (the first point of each group).
    """
    n = len(points)
    tree = cKDTree(points, boxsize=None if box is None else np.asarray(box, float))
    pairs = tree.query_pairs(tol, output_type="ndarray")
    graph = coo_matrix(
        (np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)
    )
    _, labels = connected_components(graph, directed=False)
    _, first = np.unique(labels, return_index=True)
    # Renumber groups in order of first appearance for a stable layout.
    order = np.argsort(first)
    relabel = np.empty_like(order)
    relabel[order] = np.arange(len(order))
    return points[np.sort(first)], relabel[labels]


def _compact_vertices(vertices, cells):
    """Drop unused vertices; number the rest in order of first use by the cells."""
    flat = np.concatenate(cells)
    _, first = np.unique(flat, return_index=True)
    used_in_order = flat[np.sort(first)]
    new_index = np.full(len(vertices), -1, dtype=np.int64)
    new_index[used_in_order] = np.arange(len(used_in_order))
    return vertices[used_in_order], [new_index[c] for c in cells]


def _vertex_valence(n_vertices, cells):
    return np.bincount(np.concatenate(cells), minlength=n_vertices)


def _has_repeated_vertex(cells):
    return any(len(np.unique(c)) != len(c) for c in cells)


def _voronoi_regions(vor, n_real):
    """CCW regions of the first ``n_real`` input points; reject unbounded ones."""
    regions = []
    for i in range(n_real):
        region = vor.regions[vor.point_region[i]]
        if len(region) < 3 or -1 in region:
            raise _DegenerateTessellation(f"Voronoi region of seed {i} is unbounded")
        regions.append(_sort_ccw_around(region, vor.vertices, vor.points[i]))
    return regions


def _regions_to_cells(vor, regions, tol, box=None):
    """Turn scipy regions into ``(vertices, cells)`` with merged duplicate vertices."""
    used = np.unique(np.concatenate(regions))
    positions = vor.vertices[used]
    if box is not None:
        positions = _wrap(positions, box)
    merged, labels = _merge_close_points(positions, tol, box)
    lookup = np.full(len(vor.vertices), -1, dtype=np.int64)
    lookup[used] = labels
    cells = [lookup[r] for r in regions]
    if _has_repeated_vertex(cells):
        raise _DegenerateTessellation("coincident Voronoi vertices in one cell")
    return _compact_vertices(merged, cells)


# --------------------------------------------------------------------------
# honeycomb
# --------------------------------------------------------------------------


def _hexagon_side(area):
    return np.sqrt(2.0 * area / (3.0 * np.sqrt(3.0)))


def _hexagonal_geometry(nx, ny, area=1.0, periodic=True, noise=0.0, rng=None):
    """Pointy-top honeycomb of ``nx * ny`` hexagons of equal ``area``.

    Returns ``(vertices, cells, box)``; ``box`` is ``None`` when not periodic.
    Row ``j`` is shifted by half a cell width when ``j`` is odd, which is why a
    periodic honeycomb needs an even number of rows.
    """
    s = _hexagon_side(area)
    w = np.sqrt(3.0) * s
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    i, j = i.ravel(), j.ravel()
    centres = np.column_stack([(i + 0.5 + 0.5 * (j % 2)) * w, s + 1.5 * s * j])
    angles = np.pi / 6.0 + np.arange(6) * np.pi / 3.0  # increasing angle = CCW
    offsets = s * np.column_stack([np.cos(angles), np.sin(angles)])
    corners = (centres[:, None, :] + offsets[None, :, :]).reshape(-1, 2)

    box = (nx * w, ny * 1.5 * s) if periodic else None
    if box is not None:
        corners = _wrap(corners, box)
    scale = max(nx * w, ny * 1.5 * s)
    vertices, labels = _merge_close_points(corners, _MERGE_RTOL * scale, box)
    cells = list(labels.reshape(-1, 6).astype(np.int64))
    vertices, cells = _compact_vertices(vertices, cells)

    if noise > 0:
        vertices = vertices + noise * s * rng.standard_normal(vertices.shape)
        if box is not None:
            vertices = _wrap(vertices, box)
        if np.any(_cell_areas(vertices, cells, box) <= 0):
            raise InputError(
                f"noise={noise} is too large: some jittered hexagons are inverted"
            )
    return vertices, cells, box


def hexagonal(
    nx,
    ny,
    *,
    mean_area=1.0,
    p0=3.6,
    K_A=1.0,
    K_L=1.0,
    periodic=True,
    seed=None,
    noise=0.0,
    area=None,
):
    """Regular honeycomb tissue of ``nx * ny`` hexagonal cells.

    Hexagons are pointy-top with side ``s`` such that
    ``mean_area = 3 * sqrt(3) / 2 * s**2``; the periodic box is
    ``(nx * sqrt(3) * s, ny * 1.5 * s)``.

    Parameters
    ----------
    nx, ny : int
        Number of cells per row and number of rows.  A periodic honeycomb
        needs ``nx >= 3`` and an even ``ny >= 4`` (cells must be smaller than
        half the box for minimum-image reconstruction); a free patch needs
        ``nx, ny >= 1``.
    mean_area : float, optional
        Area of every cell (also used as ``A0``); the name the other generators use.
        ``area=`` is its deprecated name (kept one release).
    p0 : float, optional
        Target shape index; ``L0 = p0 * sqrt(A0)``.
    K_A, K_L : float or array_like, optional
        Area and perimeter stiffness, scalar or one value per cell.
    periodic : bool, optional
        If True (default) the honeycomb tiles a periodic box; otherwise a free
        patch is returned whose border vertices belong to one or two cells.
    seed : int, None or numpy.random.Generator, optional
        Randomness for ``noise``.
    noise : float, optional
        Standard deviation of the Gaussian vertex jitter, in units of ``s``.

    Returns
    -------
    Tissue

    Raises
    ------
    ValueError
        For non-integer or too small ``nx``/``ny``, odd ``ny`` in a periodic
        honeycomb, non-positive ``mean_area``/``p0``, negative ``noise``, or a
        ``noise`` so large that a cell is inverted.
    """
    if area is not None:
        from ..errors import warn_deprecated

        warn_deprecated("hexagonal(area=...)", "hexagonal(mean_area=...)")
        mean_area = area
    p0 = _check_positive("p0", p0)
    vertices, cells, box = _hexagonal_geometry_checked(nx, ny, mean_area, periodic, noise, seed)
    return _make_tissue(vertices, cells, box, mean_area, p0, K_A, K_L)


def _hexagonal_geometry_checked(nx, ny, area, periodic, noise, seed):
    if periodic:
        nx = _check_int("nx", nx, 3)
        ny = _check_int("ny", ny, 4)
        if ny % 2:
            raise InputError(
                f"ny must be even for a periodic honeycomb (odd rows are shifted "
                f"by half a cell), got ny={ny}"
            )
    else:
        nx = _check_int("nx", nx, 1)
        ny = _check_int("ny", ny, 1)
    _check_cell_count(nx * ny, f"hexagonal: nx * ny = {nx} * {ny}")
    area = _check_area(area)
    noise = _check_nonnegative("noise", noise)
    rng = _rng(seed)
    return _hexagonal_geometry(nx, ny, area, periodic=periodic, noise=noise, rng=rng)


# --------------------------------------------------------------------------
# periodic Voronoi
# --------------------------------------------------------------------------


def _box_for(n_cells, mean_area, aspect):
    ly = np.sqrt(n_cells * mean_area / aspect)
    return (aspect * ly, ly)


def _tiled_voronoi(points, box):
    """Voronoi diagram of ``points`` tiled 3x3; the central copy is points 0..n-1."""
    shifts = _TILE_OFFSETS * np.asarray(box, dtype=float)
    return Voronoi((points[None, :, :] + shifts[:, None, :]).reshape(-1, 2))


def _lloyd_step_periodic(points, box):
    vor = _tiled_voronoi(points, box)
    regions = _voronoi_regions(vor, len(points))
    centroids = np.array([_centroid(vor.vertices[r]) for r in regions])
    return _wrap(centroids, box)


def _check_periodic_cells(vertices, cells, box, n_cells):
    """Reject draws violating the periodic contract (3-valent, small cells)."""
    valence = _vertex_valence(len(vertices), cells)
    if len(vertices) != 2 * n_cells or np.any(valence != 3):
        raise _DegenerateTessellation("non-3-fold vertex in periodic Voronoi")
    half = 0.5 * np.asarray(box, dtype=float)
    for cell in cells:
        poly = _unwrapped_polygon(vertices, cell, box)
        if np.any(np.ptp(poly, axis=0) >= half):
            raise _DegenerateTessellation("cell not smaller than half the box")


def _periodic_voronoi_once(points, box, lloyd):
    for _ in range(lloyd):
        points = _lloyd_step_periodic(points, box)
    vor = _tiled_voronoi(points, box)
    regions = _voronoi_regions(vor, len(points))
    tol = _MERGE_RTOL * max(box)
    vertices, cells = _regions_to_cells(vor, regions, tol, box)
    _check_periodic_cells(vertices, cells, box, len(points))
    return vertices, cells, points


def _periodic_voronoi_geometry(
    n_cells, rng, lloyd=0, aspect=1.0, mean_area=1.0, return_centres=False
):
    """Voronoi tessellation of ``n_cells`` random seeds in a periodic box.

    Degenerate or oversized draws are re-drawn from the same ``rng`` (so the
    result stays a deterministic function of the seed).

    Returns ``(vertices, cells, box)``, plus the ``(n_cells, 2)`` seed points
    after Lloyd relaxation if ``return_centres``.
    """
    box = _box_for(n_cells, mean_area, aspect)
    last_error = None
    for _ in range(_MAX_ATTEMPTS):
        points = rng.uniform(0.0, 1.0, size=(n_cells, 2)) * np.asarray(box)
        try:
            vertices, cells, centres = _periodic_voronoi_once(points, box, lloyd)
        except (_DegenerateTessellation, QhullError) as exc:  # Qhull: a flat or coincident draw
            last_error = exc
            continue
        return (vertices, cells, box, centres) if return_centres else (vertices, cells, box)
    raise InputError(
        f"could not build a valid periodic Voronoi tissue with n_cells={n_cells} "
        f"in {_MAX_ATTEMPTS} draws ({str(last_error).splitlines()[0]}); use more cells or lloyd > 0"
    )


def _check_voronoi_args(n_cells, lloyd, mean_area):
    n_cells = _check_cell_count(_check_int("n_cells", n_cells, 3), f"n_cells = {n_cells}")
    lloyd = _check_int("lloyd", lloyd, 0, MAX_LLOYD)
    mean_area = _check_area(mean_area)
    return n_cells, lloyd, mean_area


def periodic_voronoi(
    n_cells,
    *,
    seed=None,
    lloyd=0,
    aspect=1.0,
    mean_area=1.0,
    p0=3.6,
    K_A=1.0,
    K_L=1.0,
):
    """Random Voronoi tissue in a periodic box.

    Seeds are uniform in a box of area ``n_cells * mean_area`` with
    ``Lx / Ly = aspect``.  The tessellation is computed on the seeds tiled
    3x3 and the central copy's regions are kept, with periodic images of a
    vertex merged into one.  Every vertex is shared by exactly three cells and
    ``Nv == 2 * Nc``; degenerate draws are re-drawn from the same generator.

    Parameters
    ----------
    n_cells : int
        Number of cells (>= 3; in practice small counts may be rejected because
        cells must be smaller than half the box).
    seed : int, None or numpy.random.Generator, optional
        Source of randomness.
    lloyd : int, optional
        Number of Lloyd iterations (seeds moved to their cell centroids)
        before the final tessellation; makes cells more regular.
    aspect : float, optional
        Box aspect ratio ``Lx / Ly``.
    mean_area : float, optional
        Mean cell area (also ``A0``).
    p0 : float, optional
        Target shape index; ``L0 = p0 * sqrt(A0)``.
    K_A, K_L : float or array_like, optional
        Area and perimeter stiffness, scalar or one value per cell.

    Returns
    -------
    Tissue

    Raises
    ------
    ValueError
        For bad arguments, or if no valid tessellation was found in a few draws.
    """
    n_cells, lloyd, mean_area = _check_voronoi_args(n_cells, lloyd, mean_area)
    p0 = _check_positive("p0", p0)
    # a box thinner than this holds no cell smaller than half of it (and 5e-324 made it inf x 0)
    aspect = validate.in_range("aspect", aspect, 1e-6, 1e6, where="periodic_voronoi")
    rng = _rng(seed)
    vertices, cells, box = _periodic_voronoi_geometry(
        n_cells, rng, lloyd=lloyd, aspect=aspect, mean_area=mean_area
    )
    return _make_tissue(vertices, cells, box, mean_area, p0, K_A, K_L)


# --------------------------------------------------------------------------
# free Voronoi patch
# --------------------------------------------------------------------------


def _disk_points(n, radius, rng):
    r = radius * np.sqrt(rng.uniform(0.0, 1.0, n))
    theta = rng.uniform(0.0, 2.0 * np.pi, n)
    return np.column_stack([r * np.cos(theta), r * np.sin(theta)])


def _ghost_ring(radius, spacing):
    """Ghost seeds on a circle, about ``spacing`` apart.

    The ring polygon's inradius must exceed the real seeds' radius so every
    real seed is strictly inside the convex hull (hence a bounded region).
    """
    m = max(8, int(np.ceil(2.0 * np.pi * radius / spacing)))
    theta = 2.0 * np.pi * np.arange(m) / m
    return radius * np.column_stack([np.cos(theta), np.sin(theta)])


def _patch_radii(n_cells, mean_area):
    """Radius of the real-seed disk and of the ghost ring.

    The ghosts sit half a typical spacing outside the disk: the border then
    runs roughly along the disk edge, so the patch area stays near
    ``n_cells * mean_area`` and border cells are not much larger than bulk ones.
    """
    radius = np.sqrt(n_cells * mean_area / np.pi)
    spacing = np.sqrt(mean_area)
    return radius, radius + 0.5 * spacing, spacing


def _lloyd_step_patch(points, ghosts, radius):
    vor = Voronoi(np.vstack([points, ghosts]))
    regions = _voronoi_regions(vor, len(points))
    centroids = np.array([_centroid(vor.vertices[r]) for r in regions])
    # Border seeds drift outwards towards the ghosts; pull them back to the
    # disk so the patch keeps its size and stays bounded by the ring.
    r = np.hypot(centroids[:, 0], centroids[:, 1])
    too_far = r > radius
    centroids[too_far] *= (radius / r[too_far])[:, None]
    return centroids


def _check_patch_cells(vertices, cells):
    valence = _vertex_valence(len(vertices), cells)
    if np.any(valence > 3):
        raise _DegenerateTessellation("4-fold vertex in Voronoi patch")


def _voronoi_patch_once(points, ghosts, radius, lloyd):
    for _ in range(lloyd):
        points = _lloyd_step_patch(points, ghosts, radius)
    vor = Voronoi(np.vstack([points, ghosts]))
    regions = _voronoi_regions(vor, len(points))
    vertices, cells = _regions_to_cells(vor, regions, _MERGE_RTOL * radius)
    _check_patch_cells(vertices, cells)
    return vertices, cells, points


def _voronoi_patch_geometry(n_cells, rng, lloyd=0, mean_area=1.0, return_centres=False):
    """Free Voronoi patch of ``n_cells`` cells from seeds in a disk.

    Real seeds are uniform in a disk of area ``n_cells * mean_area``; a ring
    of ghost seeds just outside bounds their regions.  Only the real cells are
    kept, and vertices used by no real cell are dropped.

    Returns ``(vertices, cells, None)``, plus the seed points after Lloyd
    relaxation if ``return_centres``.
    """
    radius, ghost_radius, spacing = _patch_radii(n_cells, mean_area)
    ghosts = _ghost_ring(ghost_radius, spacing)
    last_error = None
    for _ in range(_MAX_ATTEMPTS):
        points = _disk_points(n_cells, radius, rng)
        try:
            vertices, cells, centres = _voronoi_patch_once(points, ghosts, radius, lloyd)
        except (_DegenerateTessellation, QhullError) as exc:  # Qhull: a flat or coincident draw
            last_error = exc
            continue
        return (vertices, cells, None, centres) if return_centres else (vertices, cells, None)
    raise InputError(
        f"could not build a valid Voronoi patch with n_cells={n_cells} "
        f"in {_MAX_ATTEMPTS} draws ({str(last_error).splitlines()[0]})"
    )


def voronoi_patch(
    n_cells,
    *,
    seed=None,
    lloyd=0,
    mean_area=1.0,
    p0=3.6,
    K_A=1.0,
    K_L=1.0,
):
    """Free-standing, roughly disk-shaped Voronoi tissue of ``n_cells`` cells.

    Real seeds are uniform in a disk of radius ``R = sqrt(n_cells * mean_area
    / pi)``; ghost seeds on a ring at ``R + sqrt(mean_area) / 2`` bound the
    real regions, and only the real cells are kept (no clipping).  Border
    vertices belong to one or two cells, bulk vertices to three.

    Parameters
    ----------
    n_cells : int
        Number of cells (>= 3).
    seed : int, None or numpy.random.Generator, optional
        Source of randomness.
    lloyd : int, optional
        Number of Lloyd iterations on the real seeds (ghosts stay fixed;
        seeds that would leave the disk are pulled back onto its edge).
    mean_area : float, optional
        Nominal mean cell area, sets the disk size; also used as ``A0``.
    p0 : float, optional
        Target shape index; ``L0 = p0 * sqrt(A0)``.
    K_A, K_L : float or array_like, optional
        Area and perimeter stiffness, scalar or one value per cell.

    Returns
    -------
    Tissue
        Free-standing (``box=None``, ``border="free"``).

    Raises
    ------
    ValueError
        For bad arguments, or if no valid tessellation was found in a few draws.
    """
    n_cells, lloyd, mean_area = _check_voronoi_args(n_cells, lloyd, mean_area)
    p0 = _check_positive("p0", p0)
    rng = _rng(seed)
    vertices, cells, box = _voronoi_patch_geometry(
        n_cells, rng, lloyd=lloyd, mean_area=mean_area
    )
    return _make_tissue(vertices, cells, box, mean_area, p0, K_A, K_L)


# --------------------------------------------------------------------------
# cell types and Tissue construction
# --------------------------------------------------------------------------


def _type_counts(n_cells, fractions):
    """Integer counts summing to ``n_cells``, closest to ``fractions * n_cells``.

    Largest-remainder rounding, so the realised fractions are exact up to one
    cell instead of fluctuating like independent draws.
    """
    ideal = fractions * n_cells
    counts = np.floor(ideal).astype(np.int64)
    shortfall = n_cells - counts.sum()
    # rounding leaves at most one cell per type to place; anything else is a bug upstream
    assert 0 <= shortfall <= counts.size, (shortfall, fractions)
    order = np.argsort(-(ideal - counts), kind="stable")
    counts[order[:shortfall]] += 1
    return counts


def assign_types(n_cells, n_types, *, seed=None, fractions=None):
    """Random cell-type labels with prescribed proportions.

    Parameters
    ----------
    n_cells : int
        Number of cells (>= 1).
    n_types : int
        Number of types (>= 1); labels are ``0 .. n_types - 1``.
    seed : int, None or numpy.random.Generator, optional
        Source of randomness for the shuffle.
    fractions : array_like of length n_types, optional
        Relative proportion of each type (non-negative, normalised to sum 1).
        Default: equal proportions.

    Returns
    -------
    numpy.ndarray of int64, shape (n_cells,)
        Type of each cell.  Type ``t`` occurs ``round(fractions[t] * n_cells)``
        times (largest-remainder rounding, so counts sum to ``n_cells``),
        in random order.

    Raises
    ------
    ValueError
        For bad ``n_cells``/``n_types`` or invalid ``fractions``.
    """
    n_cells = _check_cell_count(_check_int("n_cells", n_cells, 1), f"assign_types: n_cells = {n_cells}")
    n_types = _check_int("n_types", n_types, 1, validate.MAX_CELLS)
    if fractions is None:
        fractions = np.full(n_types, 1.0 / n_types)
    else:
        fractions = np.asarray(fractions, dtype=float)
        if fractions.shape != (n_types,):
            raise InputError(
                f"fractions must have length n_types={n_types}, got shape {fractions.shape}"
            )
        if not np.all(np.isfinite(fractions)) or np.any(fractions < 0):
            raise InputError(f"fractions must be finite and non-negative, got {fractions}")
        if fractions.max() <= 0:
            raise InputError("fractions must not all be zero")
        # divide by the largest first: the sum of huge fractions (1e308 each) overflows to inf
        fractions = fractions / fractions.max()
        fractions = fractions / fractions.sum()
    rng = _rng(seed)
    labels = np.repeat(np.arange(n_types, dtype=np.int64), _type_counts(n_cells, fractions))
    return rng.permutation(labels)


def _make_tissue(vertices, cells, box, A0, p0, K_A, K_L):
    """Wrap geometry in a Tissue with the default parameters."""
    n_cells = len(cells)
    K_A = _check_cell_parameter("K_A", K_A, n_cells)
    K_L = _check_cell_parameter("K_L", K_L, n_cells)
    L0 = p0 * np.sqrt(A0)
    # Imported here so the geometry functions work without vmenv.tissue.
    from .tissue import Tissue

    kwargs = dict(box=box, K_A=K_A, A0=A0, K_L=K_L, L0=L0)
    if box is None:
        kwargs["border"] = "free"
    return Tissue(vertices, cells, **kwargs)


# Tissues on a sphere live in vmenv/sphere.py (which does not import this module: no cycle).
from .sphere import spherical_voronoi  # noqa: E402,F401
