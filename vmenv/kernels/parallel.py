"""Layer 1: a threaded (numba ``prange``) force evaluation, for multi-core runs.

The same passes as :func:`vmenv.kernels.mesh.evaluate`, each a parallel loop over its own
items and each its own function, called in turn by :class:`ParallelForces`.  The cell pass
is the serial one's branch-free loop: an earlier version with early-exit booleans ran slower
on 2 threads than on 1 (measured 55 vs 41 ns/vertex at 1600 cells), while this one runs 1.7x
faster on 2.  The single-threaded kernel scatters every edge's force into its two vertices;
threads cannot share that scatter without races, so here each edge first stores its two
contributions and every vertex then gathers from its incident edges (a vertex -> edge CSR
table built once per topology); this measured faster than per-thread copies of the output.
Sums run in a different order, so results agree with the single-threaded kernel to
round-off, not bit for bit.

The default path of the engine stays single-threaded; this module is opt-in
(:class:`ParallelForces`, on one :class:`vmenv.geometry.planar.Dynamics`).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange

from .mesh import FASTMATH, INVALID, NONCONVEX, OK, cell_stresses


@njit(cache=True, fastmath=FASTMATH, parallel=True, error_model="numpy")
def edge_vectors_parallel(verts, edges, shifts, ev):
    """ev[e] = (dx, dy, length, 1/length), threaded over edges."""
    for e in prange(edges.shape[0]):
        i = edges[e, 0]
        j = edges[e, 1]
        dx = verts[j, 0] - verts[i, 0] + shifts[e, 0]
        dy = verts[j, 1] - verts[i, 1] + shifts[e, 1]
        ln = math.sqrt(dx * dx + dy * dy)
        ev[e, 0] = dx
        ev[e, 1] = dy
        ev[e, 2] = ln
        ev[e, 3] = 1.0 / ln


@njit(cache=True, fastmath=FASTMATH, parallel=True, error_model="numpy")
def cell_pass_parallel(ptr, he_edge, he_sign, ev, area, perim, flags):
    """mesh.cell_pass threaded over cells; returns the number flagged."""
    nflag = 0
    for c in prange(ptr.shape[0] - 1):
        a2 = 0.0
        p = 0.0
        px = 0.0
        py = 0.0
        h0 = ptr[c]
        h1 = ptr[c + 1]
        e = he_edge[h1 - 1]
        s = he_sign[h1 - 1]
        qx = s * ev[e, 0]
        qy = s * ev[e, 1]
        right_turns = 0
        wraps = 0
        shortest = math.inf
        for h in range(h0, h1):
            e = he_edge[h]
            s = he_sign[h]
            dx = s * ev[e, 0]
            dy = s * ev[e, 1]
            a2 += px * dy - py * dx
            px += dx
            py += dy
            ln = ev[e, 2]
            p += ln
            shortest = min(shortest, ln)
            right_turns += qx * dy - qy * dx <= 0.0
            wraps += (qy < 0.0) & (dy >= 0.0)
            qx = dx
            qy = dy
        a = 0.5 * a2
        area[c] = a
        perim[c] = p
        if not (a > 0.0) or not (shortest > 0.0) or not math.isfinite(p):
            flags[c] = INVALID
            nflag += 1
        elif right_turns != 0 or wraps != 1:
            flags[c] = NONCONVEX
            nflag += 1
        else:
            flags[c] = OK
    return nflag


@njit(cache=True, fastmath=FASTMATH, parallel=True, error_model="numpy")
def edge_contributions_parallel(edges, edge_cells, ev, hp, tc, ext, use_ext, fe):
    """fe[e] = (pressure part of F_ij, the same at both ends; tension part, + at i, - at j)."""
    for e in prange(edges.shape[0]):
        cl = edge_cells[e, 0]
        cr = edge_cells[e, 1]
        if cr >= 0:
            dp = hp[cl] - hp[cr]
            t = tc[cl] + tc[cr]
        else:
            dp = hp[cl]
            t = tc[cl]
        if use_ext:
            t += ext[e]
        tu = t * ev[e, 3]
        fe[e, 0] = dp * ev[e, 1]
        fe[e, 1] = -dp * ev[e, 0]
        fe[e, 2] = tu * ev[e, 0]
        fe[e, 3] = tu * ev[e, 1]


@njit(cache=True, fastmath=FASTMATH, parallel=True, error_model="numpy")
def gather_forces_parallel(vptr, vedge, vsign, fe, out):
    """out[v] = sum of the contributions of the edges at v (no two threads write one vertex)."""
    for v in prange(vptr.shape[0] - 1):
        fx = 0.0
        fy = 0.0
        for k in range(vptr[v], vptr[v + 1]):
            e = vedge[k]
            s = vsign[k]
            fx += fe[e, 0] + s * fe[e, 2]
            fy += fe[e, 1] + s * fe[e, 3]
        out[v, 0] = fx
        out[v, 1] = fy


def vertex_edge_table(edges, n_vertices):
    """CSR (vptr, vedge, vsign): edges at each vertex, +1 where it is the edge's i, -1 its j."""
    ne = edges.shape[0]
    v = np.concatenate([edges[:, 0], edges[:, 1]])
    e = np.concatenate([np.arange(ne), np.arange(ne)])
    s = np.concatenate([np.ones(ne), -np.ones(ne)])
    order = np.argsort(v, kind="stable")
    vptr = np.zeros(n_vertices + 1, dtype=np.int64)
    np.cumsum(np.bincount(v, minlength=n_vertices), out=vptr[1:])
    return vptr, e[order].astype(np.int64), s[order]


class ParallelForces:
    """Threaded -dE/dr of one :class:`vmenv.geometry.planar.Dynamics` (its arrays and scratch reused).

    ``n_threads`` sets numba's thread count for each call (None: numba's default); the
    dynamics' ``n_flagged`` and geometry are updated as by ``Dynamics.raw_forces``.
    """

    def __init__(self, dyn, n_threads=None):
        self.dyn = dyn
        self.n_threads = n_threads
        self.vptr, self.vedge, self.vsign = vertex_edge_table(dyn.edges, dyn.tissue.n_vertices)
        self.fe = np.empty((dyn.edges.shape[0], 4))

    def __call__(self, verts, out=None):
        d = self.dyn
        if out is None:
            out = np.empty_like(verts)
        if self.n_threads is not None:
            numba.set_num_threads(int(self.n_threads))
        # four parallel regions called from here: the same calls made from inside one
        # njit function ran 2x slower on 2 threads (measured)
        edge_vectors_parallel(verts, d.edges, d.shifts, d.ev)
        d.n_flagged = cell_pass_parallel(d.ptr, d.he_edge, d.he_sign, d.ev, d.area, d.perim, d.flags)
        cell_stresses(d.ka, d.a0, d.kl, d.l0, d.area, d.perim, d.zpg, d.hp, d.tc)
        edge_contributions_parallel(d.edges, d.edge_cells, d.ev, d.hp, d.tc, d.ext, d.use_ext, self.fe)
        gather_forces_parallel(self.vptr, self.vedge, self.vsign, self.fe, out)
        d.n_evals += 1
        return out
