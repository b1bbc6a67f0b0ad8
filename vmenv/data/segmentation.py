"""Layer 6: tissues from data — labelled segmentation masks and tracked vertex/cell tables.

Masks
-----
:func:`from_mask` turns a label image (one integer label per cell, ``0`` for background,
e.g. from Cellpose or a watershed) into a :class:`vmenv.Tissue`:

* pixel ``(row i, column j)`` is the unit square ``[j, j+1] x [i, i+1]`` in ``(x, y)``
  coordinates (times ``pixel_size``): ``x`` is the column, ``y`` the row, as in
  ``imshow(mask, origin="lower")``;
* a **vertex** sits at every pixel corner whose 2x2 block of pixels holds three or more
  labels (the outside of the image and the background count as one label, so a vertex
  where two cells meet the tissue's edge has degree 2);
* each cell's boundary is traced along pixel edges, counter-clockwise, and its vertices are
  the junctions met on the way; cell-cell edges are straight segments between junctions,
  and a stretch of boundary facing the background is simplified (Douglas-Peucker, tolerance
  ``border_tolerance`` pixels) with its kept corners as extra border vertices.

Masks that do not tile are refused with a ``ValueError`` naming the labels: a background
hole inside the tissue, a label in several pieces, a label touching itself at a corner, a
label that encloses others, a cell with fewer than three corners, and (for a stack of
per-cell boolean masks) two masks that overlap.

Tables
------
:func:`from_tables` builds one tissue per frame from tracked vertex and cell tables, the
long format that tracking software and :mod:`calibration` use:

* vertex table: columns ``frame``, ``vertex`` (track id), ``x``, ``y``;
* cell table: columns ``frame``, ``cell`` (track id), ``vertex``, one row per corner in
  boundary order (or with an ``order`` column giving it).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from ..tissue.tissue import Tissue

BACKGROUND = 0


# -- masks ---------------------------------------------------------------------------------------
def _as_label_image(mask):
    """A 2D int64 label image from a label image or a (n, H, W) stack of boolean masks."""
    m = np.asarray(mask)
    if m.ndim == 3:
        if m.dtype != np.bool_ and not np.isin(m, (0, 1)).all():
            raise ValueError("a 3D mask must be a stack of boolean (0/1) masks, one per cell, shape (n, H, W)")
        stack = m.astype(bool)
        count = stack.sum(axis=0)
        if np.any(count > 1):
            r, c = np.argwhere(count > 1)[0]
            owners = (np.flatnonzero(stack[:, r, c]) + 1).tolist()
            n_px = int(np.sum(count > 1))
            raise ValueError(f"masks overlap: labels {owners} both cover pixel (row {r}, column {c}) "
                             f"({n_px} overlapping pixels in all); cells must not overlap")
        labels = np.zeros(m.shape[1:], dtype=np.int64)
        for k in range(stack.shape[0]):
            labels[stack[k]] = k + 1
        return labels
    if m.ndim != 2:
        raise ValueError(f"mask must be a 2D label image or a 3D stack of boolean masks, got shape {m.shape}")
    if m.dtype == np.bool_ or not np.issubdtype(m.dtype, np.integer):
        raise ValueError(f"mask must hold integer labels (0 = background), got dtype {m.dtype}")
    if m.size and m.min() < 0:
        raise ValueError(f"mask labels must be >= 0, found {int(m.min())}")
    if m.shape[0] < 2 or m.shape[1] < 2:
        raise ValueError(f"mask of shape {m.shape} is too small")
    return m.astype(np.int64)


def _check_pieces(labels, periodic):
    """Every label must be one 4-connected piece."""
    from scipy import ndimage

    objects = ndimage.find_objects(labels)
    for lab0, sl in enumerate(objects):
        if sl is None:
            continue
        lab = lab0 + 1
        if periodic:
            region = labels == lab  # a piece may wrap around the box: label on the whole torus
        else:
            region = labels[sl] == lab
        comp, n = ndimage.label(region)
        if periodic and n > 1:
            n = _merge_wrapped(comp, n)
        if n > 1:
            raise ValueError(f"label {lab} is split into {n} separate pieces; each cell must be one connected region")


def _merge_wrapped(comp, n):
    """Number of components after joining those that touch across the periodic edges."""
    parent = list(range(n + 1))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a_edge, b_edge in ((comp[0], comp[-1]), (comp[:, 0], comp[:, -1])):
        for a, b in zip(a_edge, b_edge):
            if a and b:
                parent[find(a)] = find(b)
    return len({find(a) for a in range(1, n + 1)})


def _check_holes(labels, periodic):
    """Background must only be outside the tissue (connected to the image edge)."""
    from scipy import ndimage

    bg = labels == BACKGROUND
    if not bg.any():
        return
    if periodic:
        r, c = np.argwhere(bg)[0]
        raise ValueError(f"a periodic mask must be fully labelled, but pixel (row {r}, column {c}) is background "
                         f"(next to labels {_labels_around(labels, bg)})")
    comp, n = ndimage.label(np.pad(bg, 1, constant_values=True))
    outside = comp[0, 0]
    for k in range(1, n + 1):
        if k == outside:
            continue
        hole = (comp == k)[1:-1, 1:-1]
        r, c = np.argwhere(hole)[0]
        raise ValueError(f"the mask has a hole (background label 0 inside the tissue) of {int(hole.sum())} pixels "
                         f"at (row {r}, column {c}), surrounded by labels {_labels_around(labels, hole)}")


def _labels_around(labels, region):
    from scipy import ndimage

    ring = ndimage.binary_dilation(region) & ~region
    return sorted(int(x) for x in np.unique(labels[ring]) if x != BACKGROUND)


def _neighbour(labels, di, dj, periodic):
    """labels of the neighbour at offset (di, dj) of each pixel (background outside)."""
    if periodic:
        return np.roll(labels, (-di, -dj), axis=(0, 1))
    p = np.pad(labels, 1, constant_values=BACKGROUND)
    h, w = labels.shape
    return p[1 + di:1 + di + h, 1 + dj:1 + dj + w]


def _corner_id(r, c, shape, periodic):
    h, w = shape
    if periodic:
        return (r % h) * w + (c % w)
    return r * (w + 1) + c


def _boundary_edges(labels, periodic):
    """Directed pixel edges with their cell on the left: (label, neighbour label, start, end)."""
    i, j = np.indices(labels.shape)
    shape = labels.shape
    cid = lambda r, c: _corner_id(r, c, shape, periodic)  # noqa: E731
    # (neighbour offset, start corner, end corner) for the bottom, right, top and left sides
    sides = (((-1, 0), cid(i, j), cid(i, j + 1)), ((0, 1), cid(i, j + 1), cid(i + 1, j + 1)),
             ((1, 0), cid(i + 1, j + 1), cid(i + 1, j)), ((0, -1), cid(i + 1, j), cid(i, j)))
    out = []
    for (di, dj), start, end in sides:
        nb = _neighbour(labels, di, dj, periodic)
        sel = (labels != nb) & (labels != BACKGROUND)
        out.append(np.stack([labels[sel], nb[sel], start[sel], end[sel]], axis=1))
    return np.concatenate(out).astype(np.int64)


def _junctions(labels, periodic):
    """Boolean per corner: three or more distinct labels in its 2x2 block of pixels."""
    if periodic:
        a = labels
        b = np.roll(labels, 1, axis=1)
        c = np.roll(labels, 1, axis=0)
        d = np.roll(labels, (1, 1), axis=(0, 1))
    else:
        p = np.pad(labels, 1, constant_values=BACKGROUND)
        a, b, c, d = p[1:, 1:], p[1:, :-1], p[:-1, 1:], p[:-1, :-1]
    n = 1 + (b != a) + ((c != a) & (c != b)) + ((d != a) & (d != b) & (d != c))
    pinch = ((a == d) & (b == c) & (a != b)) | ((a == d) & (a != b) & (a != c)) | ((b == c) & (b != a) & (b != d))
    return (n >= 3).ravel(), pinch, (a, b, c, d)


def _check_pinches(pinch, blocks, periodic):
    """A label meeting itself only diagonally at a corner makes its outline touch itself."""
    if not pinch.any():
        return
    a, b, c, d = blocks
    r, col = np.argwhere(pinch)[0]
    lab = int(a[r, col]) if a[r, col] == d[r, col] else int(b[r, col])
    if lab == BACKGROUND:
        others = sorted({int(x[r, col]) for x in blocks} - {BACKGROUND})
        raise ValueError(f"background touches itself diagonally at pixel corner (x={col}, y={r}) between labels "
                         f"{others}; the outline of the tissue must be a simple curve")
    raise ValueError(f"label {lab} touches itself diagonally at pixel corner (x={col}, y={r}); "
                     "its outline is not a simple polygon (smooth the mask or split the label)")


def _trace_loops(edges):
    """Closed loops of directed edges, grouped by label: {label: [array of edge rows]}."""
    order = np.lexsort((edges[:, 2], edges[:, 0]))
    e = edges[order]
    key_start = e[:, 0] * (e[:, 2].max() + 1) + e[:, 2]
    key_end = e[:, 0] * (e[:, 2].max() + 1) + e[:, 3]
    nxt = np.searchsorted(key_start, key_end)
    visited = np.zeros(len(e), dtype=bool)
    loops = {}
    for s in range(len(e)):
        if visited[s]:
            continue
        loop = []
        k = s
        while not visited[k]:
            visited[k] = True
            loop.append(k)
            k = nxt[k]
        loops.setdefault(int(e[s, 0]), []).append(e[loop])
    return loops


def _douglas_peucker(points, tol):
    """Indices of the points kept by Douglas-Peucker simplification (end points always)."""
    keep = np.zeros(len(points), dtype=bool)
    keep[[0, -1]] = True
    stack = [(0, len(points) - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        p, q = points[a], points[b]
        d = q - p
        seg = points[a + 1:b] - p
        norm = np.hypot(*d)
        dist = np.abs(d[0] * seg[:, 1] - d[1] * seg[:, 0]) / norm if norm > 0 else np.hypot(seg[:, 0], seg[:, 1])
        k = int(np.argmax(dist))
        if dist[k] > tol:
            m = a + 1 + k
            keep[m] = True
            stack += [(a, m), (m, b)]
    return np.flatnonzero(keep)


def _corner_xy(ids, shape, periodic):
    h, w = shape
    width = w if periodic else w + 1
    return np.stack([ids % width, ids // width], axis=1).astype(np.float64)


def _unwrap(xy, shape):
    """Chain periodic corner positions into a continuous polyline (steps are +-1 pixel)."""
    h, w = shape
    d = np.diff(xy, axis=0)
    d -= np.array([w, h]) * np.round(d / np.array([w, h]))
    return np.vstack([xy[:1], xy[0] + np.cumsum(d, axis=0)])


def _cell_corners(lab, loops, is_junction, shape, periodic, tol, labels):
    """Vertex list of one cell: ('j', corner id) junctions and ('b', (x, y)) border points."""
    if len(loops) > 1:
        inner = _enclosed_by(labels, lab)
        what = f"encloses labels {inner}" if inner else "has a hole or touches itself"
        raise ValueError(f"label {lab} {what}: its outline is not one simple loop ({len(loops)} loops)")
    loop = loops[0]
    starts = loop[:, 2]
    jpos = np.flatnonzero(is_junction[starts])
    neighbours = sorted(set(int(x) for x in loop[:, 1]) - {BACKGROUND})
    if jpos.size == 0:
        if neighbours:
            raise ValueError(f"label {lab} is enclosed by label {neighbours[0]}; cells must tile the plane")
        raise ValueError(f"label {lab} touches no other cell; a tissue's cells must share edges")
    loop = np.roll(loop, -jpos[0], axis=0)
    starts = loop[:, 2]
    jpos = np.flatnonzero(is_junction[starts])
    out = []
    bounds = list(jpos) + [len(loop)]
    for a, b in zip(bounds[:-1], bounds[1:]):
        out.append(("j", int(starts[a])))
        if loop[a, 1] == BACKGROUND and b - a > 1:
            ids = np.append(starts[a:b], loop[b - 1, 3])
            xy = _corner_xy(ids, shape, periodic)
            if periodic:
                xy = _unwrap(xy, shape)
            for k in _douglas_peucker(xy, tol)[1:-1]:
                out.append(("b", (float(xy[k, 0]), float(xy[k, 1]))))
    if len(out) < 3:
        raise ValueError(f"label {lab} has only {len(out)} corners (junctions with labels {neighbours}); "
                         "a cell needs at least 3: it is too thin or meets too few neighbours")
    return out


def _enclosed_by(labels, lab):
    """Labels whose only neighbour is ``lab`` (cells lying inside it)."""
    from scipy import ndimage

    inner = []
    for other in np.unique(labels):
        if other in (BACKGROUND, lab):
            continue
        region = labels == other
        if _labels_around(labels, region) == [int(lab)]:
            ring = ndimage.binary_dilation(region) & ~region
            if not np.any(labels[ring] == BACKGROUND) and not (region[0].any() or region[-1].any()
                                                               or region[:, 0].any() or region[:, -1].any()):
                inner.append(int(other))
    return inner


def from_mask(mask, *, pixel_size=1.0, origin=(0.0, 0.0), periodic=False, border=None, border_tolerance=1.0,
              return_labels=False, **parameters):
    """Build a Tissue from a labelled segmentation mask.

    Parameters
    ----------
    mask : array (H, W) of int, or array (n, H, W) of bool
        A label image (``0`` = background, each other integer one cell), or a stack of
        one boolean mask per cell (cell ``k`` gets label ``k + 1``).
    pixel_size : float
        Length of a pixel side; coordinates and areas are scaled by it.
    origin : (float, float)
        Position of the mask's corner ``(row 0, column 0)``.
    periodic : bool
        Treat the mask as one periodic tile (opposite edges glued); every pixel must be labelled.
    border : str, optional
        Border kind of a non-periodic tissue ("free" by default, or "fixed"; "driven" needs
        ``border_velocity`` in ``parameters``).
    border_tolerance : float
        Douglas-Peucker tolerance, in pixels, for the outline facing the background.
    return_labels : bool
        Also return the mask label of each cell.
    **parameters
        Passed to :class:`vmenv.Tissue` (``K_A``, ``A0``, ``K_L``, ``L0``, ``gamma``,
        ``cell_types``, ...).  Defaults: ``A0`` the mean cell area, ``L0 = 3.6 sqrt(A0)``.

    Returns
    -------
    Tissue, or (Tissue, labels) with ``labels[c]`` the mask label of cell ``c``
        Cells are in increasing label order.

    Raises
    ------
    ValueError
        For a mask that does not tile, naming the labels involved.
    """
    labels = _as_label_image(mask)
    pixel_size = float(pixel_size)
    if not (np.isfinite(pixel_size) and pixel_size > 0):
        raise ValueError(f"pixel_size must be finite and > 0, got {pixel_size}")
    present = np.unique(labels)
    present = present[present != BACKGROUND]
    if present.size == 0:
        raise ValueError("the mask holds no labelled cell")
    _check_holes(labels, periodic)
    _check_pieces(labels, periodic)
    is_junction, pinch, blocks = _junctions(labels, periodic)
    _check_pinches(pinch, blocks, periodic)
    loops = _trace_loops(_boundary_edges(labels, periodic))
    vertex_of = {}
    positions = []
    cells = []
    for lab in present:
        corners = _cell_corners(int(lab), loops[int(lab)], is_junction, labels.shape, periodic, border_tolerance,
                                labels)
        cell = []
        for kind, value in corners:
            if kind == "j":
                if value not in vertex_of:
                    vertex_of[value] = len(positions)
                    positions.append(_corner_xy(np.array([value]), labels.shape, periodic)[0])
                cell.append(vertex_of[value])
            else:
                cell.append(len(positions))
                positions.append(np.array(value))
        cells.append(cell)
    verts = np.asarray(positions) * pixel_size + np.asarray(origin, dtype=np.float64)
    tissue = _make_tissue(verts, cells, labels.shape, pixel_size, periodic, border, parameters, present)
    return (tissue, present.copy()) if return_labels else tissue


def _make_tissue(verts, cells, shape, pixel_size, periodic, border, parameters, present):
    kw = dict(parameters)
    if periodic:
        h, w = shape
        kw["box"] = (w * pixel_size, h * pixel_size)
        if border not in (None, "periodic"):
            raise ValueError(f"a periodic mask gives a periodic tissue; border={border!r} does not apply")
    else:
        kw["border"] = border or "free"
    try:
        if "A0" not in kw:
            probe = Tissue(verts, cells, **{k: kw[k] for k in ("box", "border", "border_velocity") if k in kw})
            kw["A0"] = float(np.mean(probe.areas()))
        if "L0" not in kw:
            kw["L0"] = 3.6 * np.sqrt(np.abs(kw["A0"]))
        return Tissue(verts, cells, **kw)
    except ValueError as exc:
        raise ValueError(_name_labels(str(exc), present)) from None


def _name_labels(message, present):
    """Add the mask label to 'cell N' in a Tissue error message."""
    def repl(m):
        c = int(m.group(1))
        return f"cell {c} (label {int(present[c])})" if c < len(present) else m.group(0)

    return "mask gives an invalid tissue: " + re.sub(r"\bcell (\d+)", repl, message, count=1)


def rasterize(t: Tissue, shape, *, pixel_size=1.0, origin=(0.0, 0.0)):
    """Label image of a tissue: pixel centres inside cell ``c`` get label ``c + 1``.

    The inverse of :func:`from_mask` up to pixelation; periodic cells are painted with
    their periodic images.  Useful for tests and for making synthetic data.

    Parameters
    ----------
    t : Tissue
    shape : (H, W)
    pixel_size : float
    origin : (float, float)

    Returns
    -------
    ndarray (H, W) of int64
    """
    from matplotlib.path import Path as MplPath

    from .render import cell_polygons

    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    centres = np.column_stack([(xx.ravel() + 0.5) * pixel_size + origin[0], (yy.ravel() + 0.5) * pixel_size + origin[1]])
    out = np.zeros(h * w, dtype=np.int64)
    images = [np.zeros(2)]
    if t.periodic:
        lx, ly = t.box
        images = [np.array([a * lx, b * ly]) for a in (-1, 0, 1) for b in (-1, 0, 1)]
    for c, poly in enumerate(cell_polygons(t)):
        for shift in images:
            inside = MplPath(poly + shift).contains_points(centres)
            out[inside] = c + 1
    return out.reshape(h, w)


# -- tracked tables ----------------------------------------------------------------------------
@dataclass
class TrackedFrames:
    """Tissues built from tracked tables, one per frame.

    Attributes
    ----------
    frames : ndarray
        Frame labels, increasing.
    tissues : list of Tissue
    vertex_ids : list of ndarray
        Track id of each vertex of each tissue (``tissues[f].vertices[i]`` is vertex
        ``vertex_ids[f][i]``).
    cell_ids : list of ndarray
        Track id of each cell of each tissue.
    times : ndarray or None
        Time of each frame, if the vertex table has a ``time`` column.
    """

    frames: np.ndarray
    tissues: list
    vertex_ids: list
    cell_ids: list

    times: np.ndarray | None = None

    def __len__(self):
        return len(self.tissues)

    def stacked(self) -> dict:
        """The frames as one array set in the layout of :func:`calibration.data.load_dataset`.

        Needs the same vertex tracks and the same cells (topology) in every frame, which is
        what the calibration forward model assumes.

        Returns
        -------
        dict
            ``vertices`` (F, Nv, 2), ``times`` (F,), ``cell_ptr``, ``cell_idx``, ``box``
            (``(2,)`` or empty); write it with ``numpy.savez``.
        """
        first = self.tissues[0]
        for f, t in enumerate(self.tissues[1:], 1):
            if not np.array_equal(self.vertex_ids[f], self.vertex_ids[0]):
                raise ValueError(f"frame {_id(self.frames[f])!r} has other vertex tracks than frame {_id(self.frames[0])!r}")
            if not (np.array_equal(self.cell_ids[f], self.cell_ids[0])
                    and np.array_equal(t.topology.idx, first.topology.idx)
                    and np.array_equal(t.topology.ptr, first.topology.ptr)):
                raise ValueError(f"frame {_id(self.frames[f])!r} has other cells than frame {_id(self.frames[0])!r} "
                                 "(a T1 or a division): the calibration format keeps one topology")
        times = self.times if self.times is not None else np.asarray(self.frames, dtype=np.float64)
        return {"vertices": np.stack([t.vertices for t in self.tissues]), "times": np.asarray(times, dtype=np.float64),
                "cell_ptr": np.asarray(first.topology.ptr), "cell_idx": np.asarray(first.topology.idx),
                "box": np.zeros(0) if first.box is None else np.asarray(first.box)}

    def __getitem__(self, k):
        return self.tissues[k]


def _id(x):
    """A track id or frame label as a plain Python value, for error messages."""
    return x.item() if hasattr(x, "item") else x


def _column(table, name, what):
    try:
        col = table[name]
    except (KeyError, IndexError, ValueError, TypeError):
        raise ValueError(f"{what} table has no column {name!r}") from None
    return np.asarray(col)


def _signed_area(xy, box):
    d = np.roll(xy, -1, axis=0) - xy
    if box is not None:
        d -= box * np.round(d / box)
    p = np.vstack([xy[:1], xy[0] + np.cumsum(d[:-1], axis=0)])
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def from_tables(vertices, cells, *, box=None, orient=True, **parameters) -> TrackedFrames:
    """Tissues from tracked vertex and cell tables, one per frame.

    Parameters
    ----------
    vertices : table
        Columns ``frame``, ``vertex``, ``x``, ``y`` and optionally ``time`` (a dict of arrays,
        a pandas DataFrame, a numpy structured array...).
    cells : table
        Columns ``frame``, ``cell``, ``vertex``: one row per corner of a cell, in boundary
        order, or in the order of an optional ``order`` column.
    box : (Lx, Ly), optional
        Periodic box (positions are then taken modulo the box by the minimum-image rule).
    orient : bool
        Reverse cells listed clockwise (e.g. tables in image coordinates with y down).
    **parameters
        Passed to :class:`vmenv.Tissue` for every frame (``K_A``, ``A0``, ``border``, ...).

    Returns
    -------
    TrackedFrames

    Raises
    ------
    ValueError
        Naming the frame and the cell or vertex track id at fault.
    """
    vf, vid = _column(vertices, "frame", "vertex"), _column(vertices, "vertex", "vertex")
    vx, vy = _column(vertices, "x", "vertex").astype(float), _column(vertices, "y", "vertex").astype(float)
    cf, cid, cv = _column(cells, "frame", "cell"), _column(cells, "cell", "cell"), _column(cells, "vertex", "cell")
    try:
        corder = _column(cells, "order", "cell")
    except ValueError:
        corder = np.arange(cf.size)
    if not (vf.size == vid.size == vx.size == vy.size):
        raise ValueError("vertex table columns frame, vertex, x, y have different lengths")
    if not (cf.size == cid.size == cv.size == corder.size):
        raise ValueError("cell table columns frame, cell, vertex have different lengths")
    b = None if box is None else np.asarray(box, dtype=float)
    frames = np.unique(vf)
    missing = np.setdiff1d(np.unique(cf), frames)
    if missing.size:
        raise ValueError(f"cell table has frame {_id(missing[0])!r}, which the vertex table lacks")
    out = TrackedFrames(frames, [], [], [], times=_frame_times(vertices, vf, frames))
    for fr in frames:
        t, v_ids, c_ids = _one_frame(fr, vf, vid, vx, vy, cf, cid, cv, corder, b, orient, parameters, box)
        out.tissues.append(t)
        out.vertex_ids.append(v_ids)
        out.cell_ids.append(c_ids)
    return out


def _frame_times(table, vf, frames):
    """The ``time`` column per frame if the vertex table has one (one time per frame)."""
    try:
        tcol = _column(table, "time", "vertex").astype(float)
    except ValueError:
        return None
    out = np.empty(frames.size)
    for k, fr in enumerate(frames):
        values = np.unique(tcol[vf == fr])
        if values.size != 1:
            raise ValueError(f"frame {_id(fr)!r}: the vertex table gives {values.size} different times")
        out[k] = values[0]
    return out


def _one_frame(fr, vf, vid, vx, vy, cf, cid, cv, corder, b, orient, parameters, box):
    vs = vf == fr
    ids = vid[vs]
    order = np.argsort(ids, kind="stable")
    ids = ids[order]
    if np.any(ids[1:] == ids[:-1]):
        dup = ids[1:][ids[1:] == ids[:-1]][0]
        raise ValueError(f"frame {_id(fr)!r}: vertex {_id(dup)!r} appears twice in the vertex table")
    xy = np.column_stack([vx[vs][order], vy[vs][order]])
    cs = np.flatnonzero(cf == fr)
    if cs.size == 0:
        raise ValueError(f"frame {_id(fr)!r}: the cell table has no cell")
    cs = cs[np.lexsort((corder[cs], cid[cs]))]
    cell_ids, starts = np.unique(cid[cs], return_index=True)
    bounds = list(starts) + [cs.size]
    cell_lists = []
    for k, c in enumerate(cell_ids):
        rows = cs[bounds[k]:bounds[k + 1]]
        pos = np.searchsorted(ids, cv[rows])
        bad = (pos >= ids.size) | (ids[np.minimum(pos, ids.size - 1)] != cv[rows])
        if np.any(bad):
            raise ValueError(f"frame {_id(fr)!r}: cell {_id(c)!r} uses vertex {_id(cv[rows][bad][0])!r}, "
                             "which is not in the vertex table")
        if orient and pos.size >= 3 and _signed_area(xy[pos], b) < 0:
            pos = pos[::-1]
        cell_lists.append(pos)
    try:
        t = Tissue(xy, cell_lists, box=box, **parameters)
    except ValueError as exc:
        msg = re.sub(r"\bcell (\d+)", lambda m: f"cell {_id(cell_ids[int(m.group(1))])!r}"
                     if int(m.group(1)) < len(cell_ids) else m.group(0), str(exc), count=1)
        msg = re.sub(r"\bvertex (\d+)", lambda m: f"vertex {_id(ids[int(m.group(1))])!r}"
                     if int(m.group(1)) < len(ids) else m.group(0), msg, count=1)
        raise ValueError(f"frame {_id(fr)!r}: {msg}") from None
    return t, ids, cell_ids


__all__ = ["from_mask", "from_tables", "rasterize", "TrackedFrames"]
