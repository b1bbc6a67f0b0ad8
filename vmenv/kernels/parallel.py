"""Layer 1: a threaded (numba ``prange``) force evaluation, for multi-core runs.

Each thread runs the single-threaded kernel's own loops (:mod:`vmenv.kernels.mesh`) on a
contiguous block of edges, of cells and of vertices: three parallel regions (edge vectors;
areas, perimeters, flags and stresses; forces), each a ``prange`` over the blocks, run in
turn by :func:`evaluate_blocks`.  On a tissue numbered by
:meth:`vmenv.tissue.Tissue.renumbered` (cells along a Morton curve, vertices and edges in the
order the cells first use them) the first-use split makes the blocks match: a block's edges
are those its cells use first, its vertices those its edges use first.  The forces are
scattered as in the serial kernel, each thread adding only into its own vertices; the few
edges with an end in another thread's vertex block are visited by both threads, each adding
its own end (owner computes).  So the threaded kernel on one thread costs about what the
serial one does (1.08-1.15x, against 1.6-1.9x for the earlier per-edge store and per-vertex
gather).  The blocks are built once per topology and thread count; on a tissue not
renumbered they are split by count instead, and the kernel is right but slower (many edges
cross the cuts).

Areas, perimeters, flags, tensions and (without ``zpg``) pressures are the serial kernel's bit
for bit (its own loops); forces agree to round-off (cut edges are added to a vertex in another
order, and with ``zpg`` the mean pressure is summed per block).

The default path of the engine stays single-threaded; this module is opt-in
(:class:`ParallelForces`, on one :class:`vmenv.geometry.planar.Dynamics`).
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange, uint64

from .mesh import FASTMATH, cell_pass, edge_vectors, flag_short_edges


@njit(cache=True, parallel=True)
def edge_region(verts, edges, shifts, ev, eb):
    """Edge vectors, each thread its edge block; returns the number of edges not > 0 long."""
    nshort = 0
    for t in prange(eb.shape[0] - 1):
        nshort += edge_vectors(verts, edges, shifts, ev, eb[t], eb[t + 1])
    return nshort


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def cell_stresses_in(ka, a0, kl, l0, area, perim, hp, tc, c0, c1):
    """mesh.cell_stresses without the zpg shift on the cells c0 <= c < c1; returns the block's
    sum of K_A (A - A0), from which the caller forms the shift."""
    total = 0.0
    for c in range(uint64(c0), uint64(c1)):
        da = ka[c] * (area[c] - a0[c])
        total += da
        hp[c] = -0.5 * da
        tc[c] = kl[c] * (perim[c] - l0[c])
    return total


@njit(cache=True, parallel=True)
def cell_region(ptr, he_edge, he_sign, ev, area, perim, flags, ka, a0, kl, l0, hp, tc, cb):
    """Areas, perimeters, flags and stresses, each thread its cell block; returns the number of
    flagged cells and the sum of K_A (A - A0)."""
    nflag = 0
    pressure_sum = 0.0
    for t in prange(cb.shape[0] - 1):
        nflag += cell_pass(ptr, he_edge, he_sign, ev, area, perim, flags, cb[t], cb[t + 1])
        pressure_sum += cell_stresses_in(ka, a0, kl, l0, area, perim, hp, tc, cb[t], cb[t + 1])
    return nflag, pressure_sum


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def edge_forces_owned(edges, edge_cells, ev, hp, tc, ext, use_ext, half_shift, out, spans, v0, v1):
    """mesh.edge_forces on the edges of the spans (rows e0, e1: e0 <= e < e1), adding only into
    the vertices v0 <= v < v1 (zeroed first).  hp lacks the zpg shift, which cancels across an
    inner edge and is added (half_shift) on a border edge.  Contiguous spans, not a list of
    edges: a loop over a list or a mixed loop ran 25% slower (measured).  The body is the
    serial loop's, written out again: a per-edge helper shared by both, inlined by numba
    (``inline="always"``), ran the serial kernel 4.6x slower (measured)."""
    lo = uint64(v0)
    n_own = uint64(v1) - lo  # v is this block's iff v - lo < n_own (unsigned: one compare)
    for v in range(lo, uint64(v1)):
        out[v, 0] = 0.0
        out[v, 1] = 0.0
    for k in range(spans.shape[0]):
        for e in range(uint64(spans[k, 0]), uint64(spans[k, 1])):
            cl = uint64(edge_cells[e, 0])
            if edge_cells[e, 1] >= 0:
                cr = uint64(edge_cells[e, 1])
                dp = hp[cl] - hp[cr]
                t = tc[cl] + tc[cr]
            else:
                dp = hp[cl] + half_shift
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
            if i - lo < n_own:
                out[i, 0] += fx + tu * dx
                out[i, 1] += fy + tu * dy
            if j - lo < n_own:
                out[j, 0] += fx - tu * dx
                out[j, 1] += fy - tu * dy


@njit(cache=True, parallel=True)
def force_region(edges, edge_cells, ev, hp, tc, ext, use_ext, half_shift, out, vb, span_ptr, spans, cb, hp_out):
    """The force pass; with hp_out (zpg), also each block's cells' shifted half pressures."""
    for t in prange(vb.shape[0] - 1):
        edge_forces_owned(edges, edge_cells, ev, hp, tc, ext, use_ext, half_shift, out,
                          spans[span_ptr[t]:span_ptr[t + 1]], vb[t], vb[t + 1])
        if hp_out.shape[0]:
            for c in range(uint64(cb[t]), uint64(cb[t + 1])):
                hp_out[c] = hp[c] + half_shift


@njit(cache=True)
def evaluate_blocks(verts, edges, shifts, edge_cells, ptr, he_edge, he_sign, ka, a0, kl, l0, ext, use_ext, zpg,
                    ev, area, perim, flags, hp, tc, hp_raw, cb, eb, vb, span_ptr, spans, out):
    """mesh.evaluate as the three parallel regions; returns the number of flagged cells.  With
    zpg, hp_raw is the scratch for the unshifted half pressures.  One compiled call: from
    Python, the three calls cost 20 us more (1 ns/vertex at 1e4 cells, measured)."""
    nshort = edge_region(verts, edges, shifts, ev, eb)
    hp_in = hp_raw if zpg else hp
    nflag, pressure_sum = cell_region(ptr, he_edge, he_sign, ev, area, perim, flags, ka, a0, kl, l0, hp_in, tc, cb)
    if nshort:
        nflag = flag_short_edges(ptr, he_edge, ev, flags)
    half_shift = 0.5 * pressure_sum / area.shape[0] if zpg else 0.0
    force_region(edges, edge_cells, ev, hp_in, tc, ext, use_ext, half_shift, out, vb, span_ptr, spans, cb,
                 hp if zpg else hp_raw[:0])
    return nflag


def _bounds(first_use, n, n_blocks):
    """Block bounds 0 = b_0 <= ... <= b_T = n at first_use (for each inner bound, one past the
    last item the earlier blocks use: matched blocks on a renumbered tissue), or by count when
    that would give a block over 1.5x its share (a tissue not renumbered)."""
    b = np.concatenate([[0], np.maximum.accumulate(np.minimum(first_use, n)), [n]]).astype(np.int64)
    if np.max(np.diff(b)) > 1.5 * n / n_blocks:
        b = np.round(np.linspace(0, n, n_blocks + 1)).astype(np.int64)
    return b


def thread_blocks(ptr, he_edge, edges, n_vertices, n_blocks):
    """(cb, eb, vb, span_ptr, spans): cell, edge and vertex block bounds, and per block (CSR)
    the spans of edges its force pass visits: its own edge block, then the runs of edges
    outside it with an end in its vertex block."""
    nc, ne = ptr.shape[0] - 1, edges.shape[0]
    cb = np.round(np.linspace(0, nc, n_blocks + 1)).astype(np.int64)
    last_edge = np.maximum.accumulate(np.concatenate([[-1], he_edge]))  # max edge of the first h half-edges
    eb = _bounds(last_edge[ptr[cb[1:-1]]] + 1, ne, n_blocks)
    last_vertex = np.maximum.accumulate(np.concatenate([[-1], edges.max(axis=1)]))
    vb = _bounds(last_vertex[eb[1:-1]] + 1, n_vertices, n_blocks)
    edge_block = np.searchsorted(eb, np.arange(ne), side="right") - 1
    spans, span_ptr = [], [0]
    for b in range(n_blocks):
        mine = (edges >= vb[b]) & (edges < vb[b + 1])
        away = np.flatnonzero(mine.any(axis=1) & (edge_block != b))
        starts = away[np.r_[True, np.diff(away) > 1]] if away.size else away
        ends = away[np.r_[np.diff(away) > 1, True]] + 1 if away.size else away
        spans += [[eb[b], eb[b + 1]]] + np.stack([starts, ends], axis=1).tolist()
        span_ptr.append(len(spans))
    return cb, eb, vb, np.array(span_ptr, dtype=np.int64), np.array(spans, dtype=np.int64).reshape(-1, 2)


class ParallelForces:
    """Threaded -dE/dr of one :class:`vmenv.geometry.planar.Dynamics` (its arrays and scratch reused).

    ``n_threads`` sets numba's thread count for each call (None: numba's default) and so the
    number of blocks; the dynamics' ``n_flagged``, geometry and stresses are updated as by
    ``Dynamics.raw_forces``.  Build the tissue with :meth:`vmenv.tissue.Tissue.renumbered`
    for the speed-up: on another numbering the forces are the same but the blocks do not
    match and many edges are visited twice.
    """

    def __init__(self, dyn, n_threads=None):
        self.dyn = dyn
        self.n_threads = n_threads
        self._blocks = {}
        self._hp_raw = np.empty_like(dyn.hp)

    def blocks(self, n_blocks):
        if n_blocks not in self._blocks:
            d = self.dyn
            self._blocks[n_blocks] = thread_blocks(d.ptr, d.he_edge, d.edges, d.tissue.n_vertices, n_blocks)
        return self._blocks[n_blocks]

    def __call__(self, verts, out=None):
        d = self.dyn
        if out is None:
            out = np.empty_like(verts)
        if self.n_threads is not None:
            numba.set_num_threads(int(self.n_threads))
        cb, eb, vb, span_ptr, spans = self.blocks(numba.get_num_threads())
        d.n_flagged = evaluate_blocks(verts, d.edges, d.shifts, d.edge_cells, d.ptr, d.he_edge, d.he_sign, d.ka, d.a0,
                                      d.kl, d.l0, d.ext, d.use_ext, d.zpg, d.ev, d.area, d.perim, d.flags, d.hp, d.tc,
                                      self._hp_raw, cb, eb, vb, span_ptr, spans, out)
        d.n_evals += 1
        return out
