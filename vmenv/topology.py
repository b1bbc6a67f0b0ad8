"""Layer 2: T1 transitions (neighbour exchange).

The rule, one for all borders: an edge (i, j) shorter than ``threshold`` whose two vertices
are both three-fold and whose two cells have at least four sides each is rotated by 90
degrees about its midpoint and given length ``new_length``.  The two cells that shared it
lose one side each and the two cells at its ends gain one.  Edges touching a free, fixed or
driven border (a vertex with fewer than three cells, or the edge itself on the border) are
left alone, so a border is never torn; periodic images need no special case because edge
vectors are minimum-image.

With the cells ``c1`` (left of i->j), ``c2`` (right), ``c3`` (at i, not j) and ``c4`` (at j,
not i), the exchange is ``c1: a i j b -> a i b``, ``c2: d j i e -> d j e``,
``c3: e i a -> e j i a``, ``c4: b j d -> b i j d``, and i moves to the side of c1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .tissue import Topology, build_topology


@dataclass(frozen=True)
class T1Event:
    time: float
    vertices: tuple  # (i, j)
    lost: tuple  # cells that stopped being neighbours (c1, c2)
    gained: tuple  # cells that became neighbours (c3, c4); -1 for the outside at a border T1
    kind: str = "bulk"  # "bulk", "spoke", "border" or "corner" (vmenv.surgery); cells named by their ids in a run


def short_edges(edge_lengths, threshold):
    """Edge ids shorter than threshold; the lengths come from the last force evaluation."""
    return np.flatnonzero(edge_lengths < threshold)


def _cell_list(topo, c):
    return list(topo.idx[topo.ptr[c]:topo.ptr[c + 1]])


def _third_cell(topo, vertex, exclude, cells_at):
    for c in cells_at[vertex]:
        if c not in exclude:
            return c
    return -1


def _vertex_cells(topo, vertices):
    """Cells at each requested vertex (only computed for T1 candidates)."""
    out = {}
    want = set(int(v) for v in vertices)
    he = np.flatnonzero(np.isin(topo.idx, list(want)))
    for h in he:
        out.setdefault(int(topo.idx[h]), []).append(int(topo.he_cell[h]))
    return out


def apply_t1(verts, topo: Topology, box, periodic, edge_ids, new_length, time=0.0):
    """Apply T1s to the eligible edges among edge_ids (no two touching the same cell).

    Returns (new_vertices, new_topology or None if nothing changed, events).
    """
    if len(edge_ids) == 0:
        return verts, None, []
    cand = topo.edges[edge_ids]
    cells_at = _vertex_cells(topo, cand.ravel())
    deg = topo.vertex_degree
    border = set(topo.border_vertices.tolist())
    busy = set()
    new_cells = {}
    new_verts = None
    events = []
    for e in edge_ids:
        i, j = (int(x) for x in topo.edges[e])
        c1, c2 = (int(x) for x in topo.edge_cells[e])
        if c2 < 0 or deg[i] != 3 or deg[j] != 3:
            continue
        if i in border or j in border:
            continue
        c3 = _third_cell(topo, i, (c1, c2), cells_at)
        c4 = _third_cell(topo, j, (c1, c2), cells_at)
        group = {c1, c2, c3, c4}
        if c3 < 0 or c4 < 0 or len(group) < 4 or group & busy:
            continue
        l1 = new_cells.get(c1, _cell_list(topo, c1))
        l2 = new_cells.get(c2, _cell_list(topo, c2))
        if len(l1) < 4 or len(l2) < 4:
            continue
        l3 = new_cells.get(c3, _cell_list(topo, c3))
        l4 = new_cells.get(c4, _cell_list(topo, c4))
        busy |= group
        l1.remove(j)
        l2.remove(i)
        l3.insert(l3.index(i), j)
        l4.insert(l4.index(j), i)
        new_cells.update({c1: l1, c2: l2, c3: l3, c4: l4})
        if new_verts is None:
            new_verts = np.array(verts, dtype=np.float64)
        _rotate_edge(new_verts, i, j, box, periodic, new_length)
        events.append(T1Event(float(time), (i, j), (c1, c2), (c3, c4)))
    if not events:
        return verts, None, []
    cells = [new_cells.get(c, None) for c in range(topo.n_cells)]
    sizes = np.array([len(cells[c]) if cells[c] is not None else topo.ptr[c + 1] - topo.ptr[c]
                      for c in range(topo.n_cells)], dtype=np.int64)
    ptr = np.zeros(topo.n_cells + 1, dtype=np.int64)
    np.cumsum(sizes, out=ptr[1:])
    idx = np.empty(ptr[-1], dtype=np.int64)
    for c in range(topo.n_cells):
        idx[ptr[c]:ptr[c + 1]] = cells[c] if cells[c] is not None else topo.idx[topo.ptr[c]:topo.ptr[c + 1]]
    return new_verts, build_topology(ptr, idx, verts.shape[0]), events


def _rotate_edge(verts, i, j, box, periodic, new_length):
    d = verts[j] - verts[i]
    if periodic:
        d = d - box * np.floor(d / box + 0.5)
    length = np.hypot(d[0], d[1])
    u = d / length
    mid = verts[i] + 0.5 * d
    perp = np.array([-u[1], u[0]])  # points into c1, the cell left of i->j
    verts[i] = mid + 0.5 * new_length * perp
    verts[j] = mid - 0.5 * new_length * perp
