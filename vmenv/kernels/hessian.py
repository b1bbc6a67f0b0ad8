"""Layer 1: the analytic Hessian of the vertex-model energy, as COO triplets (numba).

Per cell, with vertices r_a (a = 0..n-1, counter-clockwise) and
``E_c = K_A/2 (A - A0)^2 + K_L/2 (L - L0)^2``::

    d2E_c/dr_a dr_b = K_A gA_a (x) gA_b + K_A (A - A0) d2A/dr_a dr_b
                    + K_L gL_a (x) gL_b + K_L (L - L0) d2L/dr_a dr_b

with ``gA_a = 1/2 (y_{a+1} - y_{a-1}, x_{a-1} - x_{a+1})``, ``d2A`` the constant
antisymmetric blocks ``+-1/2 [[0, 1], [-1, 0]]`` between cyclic neighbours, and for every edge
of unit vector u and length l the block ``M = (I - u u^T) / l`` entering ``d2L`` as
``[[M, -M], [-M, M]]``.  A border edge with external line tension T adds ``T [[M, -M], [-M, M]]``.

So the Hessian couples only vertices of the same cell (or of one border edge): the pattern is
fixed by the topology, and :func:`hessian_pattern` emits it once in the same order as
:func:`hessian_values`, so that refilling the values is a single pass per state.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def n_entries(ptr, n_ext_edges):
    """Number of COO triplets: 4 n^2 per cell of n vertices, 16 per line-tension edge."""
    m = 0
    for c in range(ptr.shape[0] - 1):
        n = ptr[c + 1] - ptr[c]
        m += 4 * n * n
    return m + 16 * n_ext_edges


@njit(cache=True)
def hessian_pattern(ptr, idx, edges, ext_edges, rows, cols):
    """Row and column of every triplet (degree of freedom 2 v + coordinate)."""
    k = 0
    for c in range(ptr.shape[0] - 1):
        h0 = ptr[c]
        n = ptr[c + 1] - h0
        for a in range(n):
            va = idx[h0 + a]
            for b in range(n):
                vb = idx[h0 + b]
                for p in range(2):
                    for q in range(2):
                        rows[k] = 2 * va + p
                        cols[k] = 2 * vb + q
                        k += 1
    for m in range(ext_edges.shape[0]):
        e = ext_edges[m]
        for a in range(2):
            va = edges[e, a]
            for b in range(2):
                vb = edges[e, b]
                for p in range(2):
                    for q in range(2):
                        rows[k] = 2 * va + p
                        cols[k] = 2 * vb + q
                        k += 1
    return k


@njit(cache=True)
def _edge_block(dx, dy, inv_l, m):
    """m = (I - u u^T) / l for the edge vector (dx, dy)."""
    ux = dx * inv_l
    uy = dy * inv_l
    m[0, 0] = (1.0 - ux * ux) * inv_l
    m[0, 1] = -ux * uy * inv_l
    m[1, 0] = m[0, 1]
    m[1, 1] = (1.0 - uy * uy) * inv_l


@njit(cache=True)
def hessian_values(ptr, he_edge, he_sign, edges, ev, area, perim, ka, a0, kl, l0, ext, ext_edges, vals):
    """Fill vals in the order of :func:`hessian_pattern`; ev, area, perim at the state."""
    nmax = 0
    for c in range(ptr.shape[0] - 1):
        nmax = max(nmax, ptr[c + 1] - ptr[c])
    loc = np.zeros((2 * nmax, 2 * nmax))
    d = np.empty((nmax, 2))
    inv = np.empty(nmax)
    ga = np.empty((nmax, 2))
    gl = np.empty((nmax, 2))
    m = np.empty((2, 2))
    k = 0
    for c in range(ptr.shape[0] - 1):
        h0 = ptr[c]
        n = ptr[c + 1] - h0
        for a in range(n):
            e = he_edge[h0 + a]
            s = he_sign[h0 + a]
            d[a, 0] = s * ev[e, 0]  # edge a runs from vertex a to vertex a+1
            d[a, 1] = s * ev[e, 1]
            inv[a] = ev[e, 3]
        for a in range(n):
            b = a - 1 if a > 0 else n - 1
            # r_{a+1} - r_{a-1} = d_a + d_{a-1}
            sx = d[a, 0] + d[b, 0]
            sy = d[a, 1] + d[b, 1]
            ga[a, 0] = 0.5 * sy
            ga[a, 1] = -0.5 * sx
            gl[a, 0] = d[b, 0] * inv[b] - d[a, 0] * inv[a]
            gl[a, 1] = d[b, 1] * inv[b] - d[a, 1] * inv[a]
        pa = ka[c] * (area[c] - a0[c])
        tl = kl[c] * (perim[c] - l0[c])
        for a in range(2 * n):
            for b in range(2 * n):
                loc[a, b] = 0.0
        for a in range(n):
            for b in range(n):
                for p in range(2):
                    for q in range(2):
                        loc[2 * a + p, 2 * b + q] = ka[c] * ga[a, p] * ga[b, q] + kl[c] * gl[a, p] * gl[b, q]
        for a in range(n):
            b = a + 1 if a + 1 < n else 0
            # area: d2A/dx_a dy_b = +1/2, d2A/dy_a dx_b = -1/2 for b = a+1 (and transposed)
            loc[2 * a, 2 * b + 1] += 0.5 * pa
            loc[2 * a + 1, 2 * b] -= 0.5 * pa
            loc[2 * b + 1, 2 * a] += 0.5 * pa
            loc[2 * b, 2 * a + 1] -= 0.5 * pa
            _edge_block(d[a, 0], d[a, 1], inv[a], m)
            for p in range(2):
                for q in range(2):
                    w = tl * m[p, q]
                    loc[2 * a + p, 2 * a + q] += w
                    loc[2 * b + p, 2 * b + q] += w
                    loc[2 * a + p, 2 * b + q] -= w
                    loc[2 * b + p, 2 * a + q] -= w
        for a in range(n):
            for b in range(n):
                for p in range(2):
                    for q in range(2):
                        vals[k] = loc[2 * a + p, 2 * b + q]
                        k += 1
    for j in range(ext_edges.shape[0]):
        e = ext_edges[j]
        _edge_block(ev[e, 0], ev[e, 1], ev[e, 3], m)
        t = ext[e]
        for a in range(2):
            for b in range(2):
                sg = 1.0 if a == b else -1.0
                for p in range(2):
                    for q in range(2):
                        vals[k] = sg * t * m[p, q]
                        k += 1
    return k


@njit(cache=True)
def scatter_add(vals, slot, out):
    """out[slot[k]] += vals[k]: sums duplicate triplets into the CSR data array."""
    out[:] = 0.0
    for k in range(vals.shape[0]):
        out[slot[k]] += vals[k]


@njit(cache=True)
def diagonal_blocks(ptr, he_edge, he_sign, edges, ev, area, perim, ka, a0, kl, l0, ext, use_ext, out):
    """The 2x2 diagonal blocks d2E/dr_v dr_v of the Hessian into out (Nv, 2, 2), one pass over
    the half-edges (ev, area, perim at the state): the same terms as :func:`hessian_values`
    restricted to a = b (the area's second derivative has no diagonal block), without its
    triplets.  The vertex of half-edge h is where it starts: ``edges[e, 0]`` when it runs
    along its edge (sign +1), ``edges[e, 1]`` otherwise."""
    out[:] = 0.0
    m = np.empty((2, 2))
    for c in range(ptr.shape[0] - 1):
        h0 = ptr[c]
        n = ptr[c + 1] - h0
        tl = kl[c] * (perim[c] - l0[c])
        for a in range(n):
            ha = h0 + a  # edge a: vertex a -> a+1
            hb = h0 + (a - 1 if a > 0 else n - 1)  # edge a-1: vertex a-1 -> a
            ea = he_edge[ha]
            eb = he_edge[hb]
            sa = he_sign[ha]
            sb = he_sign[hb]
            v = edges[ea, 0] if sa > 0 else edges[ea, 1]
            dax = sa * ev[ea, 0]
            day = sa * ev[ea, 1]
            dbx = sb * ev[eb, 0]
            dby = sb * ev[eb, 1]
            gax = 0.5 * (day + dby)
            gay = -0.5 * (dax + dbx)
            glx = dbx * ev[eb, 3] - dax * ev[ea, 3]
            gly = dby * ev[eb, 3] - day * ev[ea, 3]
            out[v, 0, 0] += ka[c] * gax * gax + kl[c] * glx * glx
            out[v, 0, 1] += ka[c] * gax * gay + kl[c] * glx * gly
            out[v, 1, 1] += ka[c] * gay * gay + kl[c] * gly * gly
            _edge_block(dax, day, ev[ea, 3], m)
            out[v, 0, 0] += tl * m[0, 0]
            out[v, 0, 1] += tl * m[0, 1]
            out[v, 1, 1] += tl * m[1, 1]
            _edge_block(dbx, dby, ev[eb, 3], m)
            out[v, 0, 0] += tl * m[0, 0]
            out[v, 0, 1] += tl * m[0, 1]
            out[v, 1, 1] += tl * m[1, 1]
    if use_ext:
        for e in range(ext.shape[0]):
            if ext[e] != 0.0:
                _edge_block(ev[e, 0], ev[e, 1], ev[e, 3], m)
                for k in range(2):
                    v = edges[e, k]
                    out[v, 0, 0] += ext[e] * m[0, 0]
                    out[v, 0, 1] += ext[e] * m[0, 1]
                    out[v, 1, 1] += ext[e] * m[1, 1]
    for v in range(out.shape[0]):
        out[v, 1, 0] = out[v, 0, 1]
