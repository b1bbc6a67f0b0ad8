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
