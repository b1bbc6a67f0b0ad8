"""Layer 1: the optimised numba kernels (arrays in, arrays out).

Mesh tables (built in :mod:`vmenv.tissue`):

- ``edges (Ne, 2)``: vertex pairs (i, j); ``shifts (Ne, 2)``: periodic image shift, so that
  the edge vector is ``r_j - r_i + shift`` (zero in a finite tissue).  Vertices are never
  wrapped during a run, so shifts only change when the topology does (VertAX's per-edge
  image offsets; no floor() in the hot path).
- ``edge_cells (Ne, 2)``: the cell left of i->j and the one right of it (-1 on a border).
- CSR cells ``ptr, he_edge, he_sign``: half-edge h of a cell runs along edge ``he_edge[h]``
  forwards (+1) or backwards (-1), counter-clockwise around the cell.

One force evaluation is three passes: edge vectors and lengths (one sqrt per edge, not per
half-edge), cell areas and perimeters (with validity flags for free), and per-edge forces
``F_ij = (P_l - P_r)/2 * l_ij x z + T_ij l_ij/|l_ij|`` (the paper's eq. Fij, which equals
the appendix's cell-wise gradient).  :mod:`vmenv.kernels.reference` is the plain cell-wise
path that the tests compare against.

The loops are written out in each kernel on purpose: factoring a loop body into a helper that
takes arrays made numba pass array structs per edge and ran 10x slower (measured).  The edge
and cell passes take the range of edges or cells they cover, so :mod:`vmenv.kernels.parallel`
runs these same loops on each thread's block; its force loop is a copy, checked against this
one by the tests.

Table entries and loop bounds used as indices are cast to ``uint64`` first: a signed index
makes numba add a negative-index wraparound to every access; without it the cell pass ran
8.9 -> 7.1 and the edge forces 6.1 -> 4.3 ns/vertex (1,600 cells).  Every such entry is a
valid index by construction (the one -1, a border's missing cell, is tested before it is
cast).

fastmath drops only flags that keep NaN and inf meaningful, and ``error_model="numpy"`` makes
1/0 an inf instead of a Python exception: a zero-length edge or a non-finite vertex must
reach the validity flags, never crash a run or be optimised away.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, uint64

from .cache import announce_if_cold

FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}

OK, NONCONVEX, INVALID = 0, 1, 2


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def edge_vectors(verts, edges, shifts, ev, e0, e1):
    """ev[e] = (dx, dy, length, 1/length) of the edges e0 <= e < e1 (all of them, or one
    thread's block in kernels.parallel); returns the number of them whose length is not > 0
    (zero or NaN), so the cell pass need not look for them."""
    nshort = 0
    for e in range(uint64(e0), uint64(e1)):
        i = edges[e, 0]
        j = edges[e, 1]
        dx = verts[j, 0] - verts[i, 0] + shifts[e, 0]
        dy = verts[j, 1] - verts[i, 1] + shifts[e, 1]
        ln = math.sqrt(dx * dx + dy * dy)
        ev[e, 0] = dx
        ev[e, 1] = dy
        ev[e, 2] = ln
        ev[e, 3] = 1.0 / ln
        nshort += not (ln > 0.0)
    return nshort


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def cell_pass(ptr, he_edge, he_sign, ev, area, perim, flags, c0, c1):
    """Areas, perimeters and validity flags of the cells c0 <= c < c1 (all of them, or one
    thread's block in kernels.parallel); returns the number flagged.

    A cell is INVALID when its area is not > 0 (clockwise, degenerate or NaN) or its perimeter
    is not finite, NONCONVEX when it turns right somewhere or its edge direction winds more
    than once (then only the full self-intersection test can clear it), else OK.  Cells with a
    zero-length edge are flagged INVALID by :func:`flag_short_edges`, called only when
    :func:`edge_vectors` found such an edge (a per-half-edge min here cost 1.1 of 20 ns/vertex).
    """
    nflag = 0
    for c in range(uint64(c0), uint64(c1)):
        a2 = 0.0
        p = 0.0
        px = 0.0
        py = 0.0
        h0 = uint64(ptr[c])
        h1 = uint64(ptr[c + 1])
        e = uint64(he_edge[h1 - 1])
        s = he_sign[h1 - 1]
        qx = s * ev[e, 0]
        qy = s * ev[e, 1]
        # accumulated, not branched on: branch-free flags keep this loop ~20% faster; the
        # smallest turn (a min) and a float count of upward crossings are ~10% faster again
        # than integer counts of right turns and crossings (measured at 1,600 cells)
        turn = math.inf
        wraps = 0.0
        for h in range(h0, h1):
            e = uint64(he_edge[h])
            s = he_sign[h]
            dx = s * ev[e, 0]
            dy = s * ev[e, 1]
            a2 += px * dy - py * dx
            px += dx
            py += dy
            p += ev[e, 2]
            turn = min(turn, qx * dy - qy * dx)
            wraps += 1.0 if (qy < 0.0) and (dy >= 0.0) else 0.0
            qx = dx
            qy = dy
        a = 0.5 * a2
        area[c] = a
        perim[c] = p
        if not (a > 0.0) or not math.isfinite(p):
            flags[c] = INVALID
            nflag += 1
        elif not (turn > 0.0) or wraps != 1.0:
            flags[c] = NONCONVEX
            nflag += 1
        else:
            flags[c] = OK
    return nflag


@njit(cache=True, error_model="numpy")
def flag_short_edges(ptr, he_edge, ev, flags):
    """Flag INVALID every cell with an edge whose length is not > 0; returns the number of
    flagged cells (of any flag) after that.  The slow path of cell_pass's length test."""
    nflag = 0
    for c in range(ptr.shape[0] - 1):
        for h in range(ptr[c], ptr[c + 1]):
            if not (ev[he_edge[h], 2] > 0.0):
                flags[c] = INVALID
        nflag += flags[c] != OK
    return nflag


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def cell_sizes(ptr, he_edge, he_sign, ev, area, perim):
    """Areas and perimeters only: cell_pass without its validity flags (5 of 16 ns/vertex),
    for evaluations whose state is never accepted (the inner stages of a Runge-Kutta step)."""
    for c in range(ptr.shape[0] - 1):
        a2 = 0.0
        p = 0.0
        px = 0.0
        py = 0.0
        for h in range(uint64(ptr[c]), uint64(ptr[c + 1])):
            e = uint64(he_edge[h])
            s = he_sign[h]
            dx = s * ev[e, 0]
            dy = s * ev[e, 1]
            a2 += px * dy - py * dx
            px += dx
            py += dy
            p += ev[e, 2]
        area[c] = 0.5 * a2
        perim[c] = p


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def cell_stresses(ka, a0, kl, l0, area, perim, zpg, hp, tc):
    """Half pressures hp = P_c/2 and perimeter tensions tc = K_L (L - L0) of every cell.

    zpg: use the zero-average-pressure targets (paper eq. timeDependentTargetArea), which
    amounts to subtracting the mean pressure.
    """
    n = area.shape[0]
    shift = 0.0
    if zpg:
        for c in range(n):
            shift += ka[c] * (area[c] - a0[c])
        shift /= n
    for c in range(n):
        hp[c] = -0.5 * (ka[c] * (area[c] - a0[c]) - shift)
        tc[c] = kl[c] * (perim[c] - l0[c])


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def edge_forces(edges, edge_cells, ev, hp, tc, ext, use_ext, out):
    """out = sum over edges of F_ij: pressure difference across the edge times its normal,
    plus its tension (both cells' K_L (L - L0), plus any external line tension)."""
    out[:] = 0.0
    for e in range(edges.shape[0]):
        cl = uint64(edge_cells[e, 0])
        if edge_cells[e, 1] >= 0:
            cr = uint64(edge_cells[e, 1])
            dp = hp[cl] - hp[cr]
            t = tc[cl] + tc[cr]
        else:
            dp = hp[cl]
            t = tc[cl]
        if use_ext:
            t += ext[e]
        dx = ev[e, 0]
        dy = ev[e, 1]
        tu = t * ev[e, 3]
        fx = dp * dy
        fy = -dp * dx
        i = uint64(edges[e, 0])
        j = uint64(edges[e, 1])
        out[i, 0] += fx + tu * dx
        out[i, 1] += fy + tu * dy
        out[j, 0] += fx - tu * dx
        out[j, 1] += fy - tu * dy


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def evaluate(verts, edges, shifts, edge_cells, ptr, he_edge, he_sign, ka, a0, kl, l0, ext, use_ext, zpg,
             ev, area, perim, flags, hp, tc, out):
    """One full force evaluation: out = -dE/dr; returns the number of flagged cells."""
    nshort = edge_vectors(verts, edges, shifts, ev, 0, edges.shape[0])
    nflag = cell_pass(ptr, he_edge, he_sign, ev, area, perim, flags, 0, ptr.shape[0] - 1)
    if nshort:
        nflag = flag_short_edges(ptr, he_edge, ev, flags)
    cell_stresses(ka, a0, kl, l0, area, perim, zpg, hp, tc)
    edge_forces(edges, edge_cells, ev, hp, tc, ext, use_ext, out)
    return nflag


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def evaluate_unchecked(verts, edges, shifts, edge_cells, ptr, he_edge, he_sign, ka, a0, kl, l0, ext, use_ext, zpg,
                       ev, area, perim, hp, tc, out):
    """evaluate without validity flags (flags are left as they were)."""
    edge_vectors(verts, edges, shifts, ev, 0, edges.shape[0])
    cell_sizes(ptr, he_edge, he_sign, ev, area, perim)
    cell_stresses(ka, a0, kl, l0, area, perim, zpg, hp, tc)
    edge_forces(edges, edge_cells, ev, hp, tc, ext, use_ext, out)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def geometry(verts, edges, shifts, ptr, he_edge, he_sign, ev, area, perim, flags):
    """Edge vectors, areas, perimeters and flags without forces; returns the number flagged."""
    nshort = edge_vectors(verts, edges, shifts, ev, 0, edges.shape[0])
    nflag = cell_pass(ptr, he_edge, he_sign, ev, area, perim, flags, 0, ptr.shape[0] - 1)
    return flag_short_edges(ptr, he_edge, ev, flags) if nshort else nflag


@njit(cache=True, error_model="numpy")
def energy_from(area, perim, ka, a0, kl, l0, ev, ext, use_ext):
    e = 0.0
    for c in range(area.shape[0]):
        da = area[c] - a0[c]
        dl = perim[c] - l0[c]
        e += 0.5 * ka[c] * da * da + 0.5 * kl[c] * dl * dl
    if use_ext:
        for k in range(ext.shape[0]):
            e += ext[k] * ev[k, 2]
    return e


@njit(cache=True, error_model="numpy")
def _segments_cross(ax, ay, bx, by, cx, cy, dx, dy):
    d1 = (dx - cx) * (ay - cy) - (dy - cy) * (ax - cx)
    d2 = (dx - cx) * (by - cy) - (dy - cy) * (bx - cx)
    d3 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    d4 = (bx - ax) * (dy - ay) - (by - ay) * (dx - ax)
    return ((d1 > 0.0 and d2 < 0.0) or (d1 < 0.0 and d2 > 0.0)) and (
        (d3 > 0.0 and d4 < 0.0) or (d3 < 0.0 and d4 > 0.0))


@njit(cache=True, error_model="numpy")
def border_crossing(verts, seg):
    """(k, l), two rows of seg (border segments i -> j, absolute positions: a tissue with a
    border) that cross without sharing a vertex, or (-1, -1): the outline of a bordered tissue
    must stay simple.  A free border that folds onto itself (a vertex crossing another cell's
    border edge) passes every per-cell test.  A sweep along x: segments sorted by their left
    end, each compared only with those that start before it ends (and overlap it in y), so
    the cost is about Nb log Nb for Nb ~ sqrt(N) border segments."""
    nb = seg.shape[0]
    x0 = np.empty(nb)
    x1 = np.empty(nb)
    for k in range(nb):
        a = verts[seg[k, 0], 0]
        b = verts[seg[k, 1], 0]
        x0[k] = min(a, b)
        x1[k] = max(a, b)
    order = np.argsort(x0)
    for p in range(nb):
        k = order[p]
        a = seg[k, 0]
        b = seg[k, 1]
        ax, ay, bx, by = verts[a, 0], verts[a, 1], verts[b, 0], verts[b, 1]
        y0, y1 = min(ay, by), max(ay, by)
        for q in range(p + 1, nb):
            m = order[q]
            if x0[m] > x1[k]:
                break
            c = seg[m, 0]
            d = seg[m, 1]
            cx, cy, dx, dy = verts[c, 0], verts[c, 1], verts[d, 0], verts[d, 1]
            if max(cy, dy) < y0 or min(cy, dy) > y1 or c == a or c == b or d == a or d == b:
                continue
            if _segments_cross(ax, ay, bx, by, cx, cy, dx, dy):
                return min(k, m), max(k, m)
    return -1, -1


@njit(cache=True, error_model="numpy")
def polygon_is_simple(pts, n):
    """No two non-adjacent edges of the polygon pts[0..n-1] cross (pts needs n+1 rows)."""
    pts[n, 0] = pts[0, 0]
    pts[n, 1] = pts[0, 1]
    for a in range(n):
        for b in range(a + 2, n):
            if a == 0 and b == n - 1:
                continue
            if _segments_cross(pts[a, 0], pts[a, 1], pts[a + 1, 0], pts[a + 1, 1],
                               pts[b, 0], pts[b, 1], pts[b + 1, 0], pts[b + 1, 1]):
                return False
    return True


@njit(cache=True, error_model="numpy")
def bad_cells(ptr, he_edge, he_sign, ev, flags):
    """Cells that are INVALID, or NONCONVEX and self-intersecting (all pairs of non-adjacent
    edges tested on the chained polygon).  Call after cell_pass; convex cells cost nothing."""
    nc = ptr.shape[0] - 1
    out = np.empty(nc, dtype=np.int64)
    nbad = 0
    m = 0
    for c in range(nc):
        m = max(m, ptr[c + 1] - ptr[c])
    pts = np.empty((m + 1, 2))
    for c in range(nc):
        if flags[c] == OK:
            continue
        if flags[c] == INVALID:
            out[nbad] = c
            nbad += 1
            continue
        h0 = ptr[c]
        n = ptr[c + 1] - h0
        px = 0.0
        py = 0.0
        for k in range(n):
            pts[k, 0] = px
            pts[k, 1] = py
            e = he_edge[h0 + k]
            s = he_sign[h0 + k]
            px += s * ev[e, 0]
            py += s * ev[e, 1]
        if not polygon_is_simple(pts, n):
            out[nbad] = c
            nbad += 1
    return out[:nbad]


@njit(cache=True, error_model="numpy")
def cell_stress_tensors(ptr, he_edge, he_sign, ev, area, pressure, edge_tension):
    """sigma_c = -P_c I + 1/(2 A_c) sum_k T_k l_k (x) l_k / l_k, shape (Nc, 2, 2)."""
    nc = ptr.shape[0] - 1
    out = np.zeros((nc, 2, 2))
    for c in range(nc):
        sxx = 0.0
        sxy = 0.0
        syy = 0.0
        for h in range(ptr[c], ptr[c + 1]):
            e = he_edge[h]
            w = edge_tension[e] * ev[e, 3]
            dx = ev[e, 0]
            dy = ev[e, 1]
            sxx += w * dx * dx
            sxy += w * dx * dy
            syy += w * dy * dy
        f = 0.5 / area[c]
        out[c, 0, 0] = -pressure[c] + f * sxx
        out[c, 0, 1] = f * sxy
        out[c, 1, 0] = f * sxy
        out[c, 1, 1] = -pressure[c] + f * syy
    return out


# the first call compiles this (and what it calls) when numba's cache is cold: say so, once
announce_if_cold(evaluate)
