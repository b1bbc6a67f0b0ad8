"""Plain reference path (cellGPU style): one cell at a time, straight from the paper's
appendix formulas, with minimum-image edge vectors recomputed on the fly.

The optimised kernels in :mod:`vmenv.kernels.mesh` use a different formulation (per-edge
forces from pressure differences and tensions, periodic image shifts stored per edge); the
tests compare the two.  Nothing in the hot paths calls this module.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, inline="always", error_model="numpy")
def min_image(dx, length, inv_length, periodic):
    if periodic:
        return dx - length * math.floor(dx * inv_length + 0.5)
    return dx


@njit(cache=True, error_model="numpy")
def max_cell_size(ptr):
    m = 0
    for c in range(ptr.shape[0] - 1):
        n = ptr[c + 1] - ptr[c]
        if n > m:
            m = n
    return m


@njit(cache=True, error_model="numpy")
def _cell_edges(verts, idx, start, n, lx, ly, ilx, ily, periodic, buf):
    """Fill buf[k] = (dx, dy, |d|) for edge k -> k+1 of one cell; return (area, perimeter)."""
    area2 = 0.0
    perim = 0.0
    px = 0.0
    py = 0.0
    for k in range(n):
        i = idx[start + k]
        j = idx[start + (k + 1 if k + 1 < n else 0)]
        dx = min_image(verts[j, 0] - verts[i, 0], lx, ilx, periodic)
        dy = min_image(verts[j, 1] - verts[i, 1], ly, ily, periodic)
        ln = math.sqrt(dx * dx + dy * dy)
        buf[k, 0] = dx
        buf[k, 1] = dy
        buf[k, 2] = ln
        # shoelace with the polygon chained from its first vertex (p_0 = 0)
        area2 += px * dy - py * dx
        px += dx
        py += dy
        perim += ln
    return 0.5 * area2, perim


@njit(cache=True, error_model="numpy")
def areas_perimeters(verts, ptr, idx, box, periodic):
    nc = ptr.shape[0] - 1
    areas = np.empty(nc)
    perims = np.empty(nc)
    buf = np.empty((max_cell_size(ptr), 3))
    lx, ly = box[0], box[1]
    ilx = 1.0 / lx if periodic else 0.0
    ily = 1.0 / ly if periodic else 0.0
    for c in range(nc):
        a, p = _cell_edges(verts, idx, ptr[c], ptr[c + 1] - ptr[c], lx, ly, ilx, ily, periodic, buf)
        areas[c] = a
        perims[c] = p
    return areas, perims


@njit(cache=True, error_model="numpy")
def energy(verts, ptr, idx, box, periodic, ka, a0, kl, l0):
    areas, perims = areas_perimeters(verts, ptr, idx, box, periodic)
    e = 0.0
    for c in range(areas.shape[0]):
        da = areas[c] - a0[c]
        dl = perims[c] - l0[c]
        e += 0.5 * ka[c] * da * da + 0.5 * kl[c] * dl * dl
    return e


@njit(cache=True, error_model="numpy")
def add_cell_forces(verts, ptr, idx, box, periodic, ka, a0, kl, l0, out):
    """out += -dE/dr of the area and perimeter terms (appendix eqs. A1-A3 of the paper).

    Per vertex i of cell c: f = P_c dA_c/dr_i - T_c dL_c/dr_i with P_c = -K_A(A-A0),
    T_c = K_L(L-L0), dA/dr_i = (1/2)(r_{i+1}-r_{i-1}) x (-z) and
    dL/dr_i = -(unit edge to next) - (unit edge to previous).
    """
    nc = ptr.shape[0] - 1
    buf = np.empty((max_cell_size(ptr), 3))
    lx, ly = box[0], box[1]
    ilx = 1.0 / lx if periodic else 0.0
    ily = 1.0 / ly if periodic else 0.0
    for c in range(nc):
        start = ptr[c]
        n = ptr[c + 1] - start
        a, p = _cell_edges(verts, idx, start, n, lx, ly, ilx, ily, periodic, buf)
        pres = -ka[c] * (a - a0[c])
        ten = kl[c] * (p - l0[c])
        half_p = 0.5 * pres
        # previous edge (k-1 -> k) of vertex k=0 is edge n-1
        qx = buf[n - 1, 0]
        qy = buf[n - 1, 1]
        ql = buf[n - 1, 2]
        for k in range(n):
            dx = buf[k, 0]
            dy = buf[k, 1]
            dl = buf[k, 2]
            # r_{k+1} - r_{k-1} = d_k + d_{k-1}
            sx = dx + qx
            sy = dy + qy
            fx = half_p * sy + ten * (dx / dl - qx / ql)
            fy = -half_p * sx + ten * (dy / dl - qy / ql)
            v = idx[start + k]
            out[v, 0] += fx
            out[v, 1] += fy
            qx = dx
            qy = dy
            ql = dl


@njit(cache=True, error_model="numpy")
def segment_lengths(verts, seg, box, periodic):
    """Lengths of the segments seg[k] = (i, j) under the minimum image."""
    n = seg.shape[0]
    out = np.empty(n)
    lx, ly = box[0], box[1]
    ilx = 1.0 / lx if periodic else 0.0
    ily = 1.0 / ly if periodic else 0.0
    for k in range(n):
        i = seg[k, 0]
        j = seg[k, 1]
        dx = min_image(verts[j, 0] - verts[i, 0], lx, ilx, periodic)
        dy = min_image(verts[j, 1] - verts[i, 1], ly, ily, periodic)
        out[k] = math.sqrt(dx * dx + dy * dy)
    return out


@njit(cache=True, error_model="numpy")
def add_line_tension_forces(verts, seg, tension, box, periodic, out):
    """out += -d/dr sum_k T_k l_k over the border segments (paper eq. for E_B)."""
    lx, ly = box[0], box[1]
    ilx = 1.0 / lx if periodic else 0.0
    ily = 1.0 / ly if periodic else 0.0
    for k in range(seg.shape[0]):
        i = seg[k, 0]
        j = seg[k, 1]
        dx = min_image(verts[j, 0] - verts[i, 0], lx, ilx, periodic)
        dy = min_image(verts[j, 1] - verts[i, 1], ly, ily, periodic)
        ln = math.sqrt(dx * dx + dy * dy)
        t = tension[k] / ln
        out[i, 0] += t * dx
        out[i, 1] += t * dy
        out[j, 0] -= t * dx
        out[j, 1] -= t * dy


@njit(cache=True, error_model="numpy")
def line_tension_energy(verts, seg, tension, box, periodic):
    lengths = segment_lengths(verts, seg, box, periodic)
    e = 0.0
    for k in range(seg.shape[0]):
        e += tension[k] * lengths[k]
    return e


@njit(cache=True, error_model="numpy")
def _segments_cross(ax, ay, bx, by, cx, cy, dx, dy):
    """Proper or touching intersection of segments ab and cd (shared endpoints excluded by caller)."""
    d1 = (dx - cx) * (ay - cy) - (dy - cy) * (ax - cx)
    d2 = (dx - cx) * (by - cy) - (dy - cy) * (bx - cx)
    d3 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    d4 = (bx - ax) * (dy - ay) - (by - ay) * (dx - ax)
    if ((d1 > 0.0 and d2 < 0.0) or (d1 < 0.0 and d2 > 0.0)) and (
        (d3 > 0.0 and d4 < 0.0) or (d3 < 0.0 and d4 > 0.0)
    ):
        return True
    return False


@njit(cache=True, error_model="numpy")
def _cell_is_simple(buf, n, pts):
    """Simple-polygon test on the chained coordinates of one cell (edge vectors in buf).

    Fast path: a polygon that turns left at every vertex and whose edge direction winds once
    is convex and simple, which is the common case in a tissue.  Otherwise all pairs of
    non-adjacent edges are tested.
    """
    convex = True
    wraps = 0
    for k in range(n):
        q = k - 1 if k > 0 else n - 1
        cross = buf[q, 0] * buf[k, 1] - buf[q, 1] * buf[k, 0]
        if cross <= 0.0:
            convex = False
            break
        # the direction angle passes through 0 when dy changes from < 0 to >= 0
        if buf[q, 1] < 0.0 and buf[k, 1] >= 0.0:
            wraps += 1
    if convex and wraps == 1:
        return True
    px = 0.0
    py = 0.0
    for k in range(n):
        pts[k, 0] = px
        pts[k, 1] = py
        px += buf[k, 0]
        py += buf[k, 1]
    for a in range(n):
        a1 = a + 1 if a + 1 < n else 0
        for b in range(a + 2, n):
            if a == 0 and b == n - 1:
                continue
            b1 = b + 1 if b + 1 < n else 0
            if _segments_cross(pts[a, 0], pts[a, 1], pts[a1, 0], pts[a1, 1],
                               pts[b, 0], pts[b, 1], pts[b1, 0], pts[b1, 1]):
                return False
    return True


@njit(cache=True, error_model="numpy")
def invalid_cells(verts, ptr, idx, box, periodic, check_simple):
    """Indices of cells that are non-finite, not counter-clockwise (area <= 0), have a zero
    length edge, or (if check_simple) self-intersect.  Empty when the mesh is valid."""
    nc = ptr.shape[0] - 1
    m = max_cell_size(ptr)
    buf = np.empty((m, 3))
    pts = np.empty((m, 2))
    bad = np.empty(nc, dtype=np.int64)
    nbad = 0
    lx, ly = box[0], box[1]
    ilx = 1.0 / lx if periodic else 0.0
    ily = 1.0 / ly if periodic else 0.0
    for c in range(nc):
        start = ptr[c]
        n = ptr[c + 1] - start
        a, p = _cell_edges(verts, idx, start, n, lx, ly, ilx, ily, periodic, buf)
        ok = math.isfinite(a) and math.isfinite(p) and a > 0.0
        if ok:
            for k in range(n):
                if not buf[k, 2] > 0.0:
                    ok = False
                    break
        if ok and check_simple:
            ok = _cell_is_simple(buf, n, pts)
        if not ok:
            bad[nbad] = c
            nbad += 1
    return bad[:nbad]


@njit(cache=True, error_model="numpy")
def cell_stress(verts, ptr, idx, box, periodic, ka, a0, kl, l0, edge_of_he, edge_tension):
    """Cell stress tensors sigma_c = -P_c I + 1/(2 A_c) sum_k T_k l_k (x) l_k / l_k.

    edge_tension[e] is the tension of edge e (both cells' K_L (L - L0), plus any line
    tension); edge_of_he maps each half-edge (CSR entry) to its edge.
    Returns (Nc, 2, 2).
    """
    nc = ptr.shape[0] - 1
    out = np.zeros((nc, 2, 2))
    buf = np.empty((max_cell_size(ptr), 3))
    lx, ly = box[0], box[1]
    ilx = 1.0 / lx if periodic else 0.0
    ily = 1.0 / ly if periodic else 0.0
    for c in range(nc):
        start = ptr[c]
        n = ptr[c + 1] - start
        a, p = _cell_edges(verts, idx, start, n, lx, ly, ilx, ily, periodic, buf)
        pres = -ka[c] * (a - a0[c])
        sxx = 0.0
        sxy = 0.0
        syy = 0.0
        for k in range(n):
            t = edge_tension[edge_of_he[start + k]] / buf[k, 2]
            sxx += t * buf[k, 0] * buf[k, 0]
            sxy += t * buf[k, 0] * buf[k, 1]
            syy += t * buf[k, 1] * buf[k, 1]
        f = 0.5 / a
        out[c, 0, 0] = -pres + f * sxx
        out[c, 0, 1] = f * sxy
        out[c, 1, 0] = f * sxy
        out[c, 1, 1] = -pres + f * syy
    return out
