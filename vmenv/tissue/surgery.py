"""Layer 2: topological surgery: T1 transitions (neighbour exchange), border T1s and T2s.

The bulk rule (:func:`apply_t1`, used by the batched environments and the sphere): an edge (i, j) shorter than ``threshold`` whose two vertices
are both three-fold and whose two cells have at least four sides each is rotated by 90
degrees about its midpoint and given length ``new_length``.  The two cells that shared it
lose one side each and the two cells at its ends gain one.  :func:`apply_t1` leaves edges touching a
free, fixed or driven border alone (the forms below handle them); periodic images need no special case because edge
vectors are minimum-image.

With the cells ``c1`` (left of i->j), ``c2`` (right), ``c3`` (at i, not j) and ``c4`` (at j,
not i), the exchange is ``c1: a i j b -> a i b``, ``c2: d j i e -> d j e``,
``c3: e i a -> e j i a``, ``c4: b j d -> b i j d``, and i moves to the side of c1.

Every topological event of a planar run (:func:`plan_t1`, :func:`plan_t2`, :func:`rebuild`):
Every event is planned on the cell lists of the few cells it touches, applied to a copy, and
kept only if the whole mesh is still valid (counter-clockwise simple polygons, the same box
area); a caller tries its candidates in order until one is kept.  Decisions use lengths and
areas only, never pressures or energies, so gauge-equivalent tissues (``A0 -> A0 + P0/K_A``)
make the same ones.

T1, in three forms (an edge i->j with the cell c1 on its left and c2 on its right):

``bulk``    both vertices three-fold inside the tissue: the rule above;
``spoke``   an inner edge with one vertex on a free/fixed/driven border (i, shared by c1 and
            c2 only) and one three-fold inner vertex j (also in c4): c1 and c2 stop being
            neighbours and c4 reaches the border between them, so the border gains an edge
            (x -> i -> j -> y); ``c1: x i j b -> x i b``, ``c2: d j i y -> d j y``,
            ``c4: b j d -> b i j d``;
``border``  a border edge of c1 whose ends are shared with one other cell each (c3 at i, c4
            at j): c1 leaves the border there, c3 and c4 become neighbours along a new inner
            edge (the border loses an edge, x -> i -> y); ``c1: a i j b -> a j b``,
            ``c3: x i a -> x i j a``, ``c4: b j y -> b j i y``;
``corner``  a border edge with an end i that is a corner of c1 alone: i is merged into j (at
            the edge's midpoint) and freed, ``c1: a i j -> a j`` (the border loses an edge).
            Not a neighbour exchange, but the same kind of event at a border: without it a
            short corner edge under line tension shrinks without end.

``merge``   an inner edge with a two-fold end i (left by a fold, below; shared by c1 and c2
            only): i is merged into j at the edge's midpoint and freed, ``c1, c2`` lose i.

``fourfold`` an inner edge with a four-fold end i (cells c1, c2, d1, d2 round it, d2 next to c2;
            a fold or a cut leaves one) and a three-fold end j: the bulk exchange with d2 in
            the place of c3 (``d2: e i x -> e j i x``); c1 and c2 stop being neighbours, d2 and
            c4 become neighbours, and i stays four-fold.  Without it an edge collapsed at a
            four-fold vertex crawls (dt ~ its length) with nothing to act on it.

Fold (:func:`plan_fold`, a T3-like event, offered by the rescue): a cell c whose boundary
folds back on itself at a vertex s, ``a -> s -> b`` with the two edges nearly on top of each
other (a zero-width spike pushed in by its neighbours X, across ``a s``, and Y, across
``s b``): c drops s and the sliver between the two edges goes to the neighbour across the
longer edge, whose boundary now runs through the nearer base vertex (``c: a s b -> a b``,
``Y: b s -> b a s`` when a is the nearer, the mirror image otherwise).  No vertex moves; X
and Y become neighbours along the spike, and s is left two-fold between them (or on the
border, when the longer edge was a border edge).  Without it, a neighbour pressed into the
spike can only cross its other edge: no step is valid and no edge is short.

Cut of a pinched cell (:func:`plan_pinch`, offered by the rescue when nothing else unblocks it):
a vertex v of cell c meets an edge a -> b of c that is not one of v's (an hourglass: a
neighbour pushed v across the cell onto its far side).  The two lobes ``b .. v`` and
``v .. a`` meet at v; c keeps the larger, and the smaller goes to the cell across a -> b (or to
the outside), which now runs round it through v.  No vertex moves.  A flat triangle (a vertex on
its opposite edge) is removed whole: a T2 that merges no vertices.

T3 at a free border (:func:`plan_t3`): a border vertex v meets another border edge a -> b from
the outside (the outline folds onto itself).  Merging v into the edge would enclose a hole,
which is no tissue of the engine's (a cell list has no holes and the outline is one loop), so the
pocket of outside that the outline closes between v and the edge goes to the edge's cell,
whose boundary now runs round it through v: the two cells become neighbours and the outline
stays one simple loop.  No vertex moves.

In each form the cells that lose a side need four sides or more (a triangle may gain a side,
never lose one: a 2-gon is not a cell), so each keeps at least three.

T2: a three-sided cell whose area is below ``t2_area`` is removed and its three vertices are
merged into one at its centroid; every other cell keeps its parameters.  The two vertices
that disappear stay in the vertex array, used by no cell, until the tissue leaves the run
(:meth:`vmenv.tissue.Tissue.compacted`): a run's vertex arrays keep their shape.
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
    kind: str = "bulk"  # "bulk", "spoke", "border", "corner", "merge", "fourfold", "fold", "pinch" or "t3"
    # (see above); cells named by their ids in a run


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


# -- every topological event of a planar run ----------------------------------------------


# Geometries of the new edge, (length as a fraction of t1_length, centre, angle from the old
# edge direction in degrees), tried in turn when the first leaves a cell non-simple: a rotated
# edge can cut through a thin neighbour, and a vertex pushed onto an edge of its own cell (a
# zero-width spike) is undone by the swap (angle 0) centred on the spike's base.
T1_GEOMETRIES = ((1.0, "mid", 90.0), (0.75, "mid", 90.0), (0.6, "mid", 90.0)) + tuple(
    (0.6, c, a) for c in ("mid", "i", "j") for a in (60.0, 120.0, 30.0, 150.0, 0.0, 180.0, 90.0))
# ... but never shorter than this many t1_threshold: a new edge already below the threshold
# would be exchanged back at the next step, and again, for ever (a T1 storm)
T1_MIN_OVER_THRESHOLD = 1.1


@dataclass(frozen=True)
class T2Event:
    time: float
    cell: int  # id of the removed cell
    vertex: int  # the vertex its three vertices merged into
    neighbours: tuple  # ids of the cells around it


@dataclass(frozen=True)
class Plan:
    """A topological event on a few cells: their new vertex lists, the cells removed, the
    vertices moved (vertex -> new position) and the event to log."""

    kind: str
    lists: dict
    removed: tuple
    moves: dict
    event: object
    inherit: dict  # new border vertex -> the vertex whose border velocity it takes


def cell_list(topo, c):
    return [int(v) for v in topo.idx[topo.ptr[c]:topo.ptr[c + 1]]]


def cells_at(topo, vertex):
    return [int(c) for c in topo.he_cell[topo.idx == vertex]]


def _min_image(d, box, periodic):
    return d - box * np.floor(d / box + 0.5) if periodic else d


def t1_form(topo, e, border):
    """(form, i, j, c1, c2, c3, c4) of the T1 edge e allows, or None: see the module doc."""
    i, j = (int(x) for x in topo.edges[e])
    c1, c2 = (int(x) for x in topo.edge_cells[e])
    deg = topo.vertex_degree
    bi, bj = i in border, j in border
    if c2 >= 0:
        if (deg[i] == 2 and not bi) or (deg[j] == 2 and not bj):
            # a two-fold inner vertex (a fold left it between two cells): merged into the other end
            return ("merge", i, j, c1, c2, -1, -1) if deg[i] == 2 and not bi else ("merge", j, i, c1, c2, -1, -1)
        if not bi and not bj:
            if sorted((int(deg[i]), int(deg[j]))) == [3, 4]:
                return _fourfold_form(topo, i, j, c1, c2)
            if deg[i] != 3 or deg[j] != 3:
                return None
            c3 = _other(cells_at(topo, i), (c1, c2))
            c4 = _other(cells_at(topo, j), (c1, c2))
            if c3 < 0 or c4 < 0 or len({c1, c2, c3, c4}) < 4:
                return None
            return "bulk", i, j, c1, c2, c3, c4
        if bi and bj:
            return None  # a bridge of two cells across the tissue: a T1 would tear it
        if bj:  # put the border vertex first
            i, j, c1, c2 = j, i, c2, c1
        if deg[i] != 2 or deg[j] != 3:
            return None
        c4 = _other(cells_at(topo, j), (c1, c2))
        if c4 < 0 or c4 in (c1, c2):
            return None
        return "spoke", i, j, c1, c2, -1, c4
    if deg[i] == 1 or deg[j] == 1:
        # a corner of one cell on the border: the short border edge is merged into its other end
        return ("corner", i, j, c1, -1, -1, -1) if deg[i] == 1 else ("corner", j, i, c1, -1, -1, -1)
    if deg[i] != 2 or deg[j] != 2:
        return None
    c3 = _other(cells_at(topo, i), (c1,))
    c4 = _other(cells_at(topo, j), (c1,))
    if c3 < 0 or c4 < 0 or c3 == c4:
        return None
    return "border", i, j, c1, -1, c3, c4


def _fourfold_form(topo, i, j, c1, c2):
    """The T1 of an inner edge with a four-fold end (a fold or a pinch leaves one): the
    four-fold end first (i, cells c1, c2, d1, d2 round it, d2 next to c2) and the bulk exchange
    with d2 in the place of c3, so the new edge is between d2 and c4 and i stays four-fold."""
    if topo.vertex_degree[i] == 3:
        i, j, c1, c2 = j, i, c2, c1
    l2 = cell_list(topo, c2)
    d2 = _across(topo, c2, l2.index(i))  # across c2's edge i -> e
    c4 = _other(cells_at(topo, j), (c1, c2))
    if d2 < 0 or c4 < 0 or len({c1, c2, d2, c4}) < 4 or c4 in cells_at(topo, i) or d2 in cells_at(topo, j):
        return None
    return "fourfold", i, j, c1, c2, d2, c4


def _other(cells, exclude):
    for c in cells:
        if c not in exclude:
            return c
    return -1


def t1_length_of(verts, box, periodic, i, j):
    d = _min_image(np.asarray(verts[j], dtype=np.float64) - np.asarray(verts[i], dtype=np.float64), box, periodic)
    return float(np.hypot(d[0], d[1]))


def t1_moves(verts, box, periodic, kind, i, j, new_length, centre="mid", angle=90.0):
    """New positions {i: r_i, j: r_j} of the T1 edge (i, j) (as planned: i, j of the event).

    The new edge is new_length long, at ``angle`` degrees from the old direction i->j
    (90: rotated so that i goes to the side of c1, the classic T1), centred on the old
    edge's midpoint or on one of its ends.  A border T1 keeps i on the border and puts j
    new_length inside, in the same direction."""
    ri = np.asarray(verts[i], dtype=np.float64)
    d = _min_image(np.asarray(verts[j], dtype=np.float64) - ri, box, periodic)
    u = d / np.hypot(d[0], d[1])
    a = np.radians(angle)
    w = np.array([np.cos(a) * u[0] - np.sin(a) * u[1], np.sin(a) * u[0] + np.cos(a) * u[1]])
    c = ri + {"mid": 0.5, "i": 0.0, "j": 1.0}[centre] * d
    if kind == "border":
        return {i: c, j: c + new_length * w}
    return {i: c + 0.5 * new_length * w, j: c - 0.5 * new_length * w}


def plan_t1(verts, topo, box, periodic, e, border, new_length, time, lists=None, centre="mid", angle=90.0):
    """The T1 on edge e with its new edge new_length long, or None if its form does not
    allow it.  lists: cell lists already changed by other events of the same batch."""
    form = t1_form(topo, e, border)
    if form is None:
        return None
    kind, i, j, c1, c2, c3, c4 = form
    lists = {} if lists is None else lists

    def get(c):
        return list(lists[c]) if c in lists else cell_list(topo, c)

    if not t1_length_of(verts, box, periodic, i, j) > 0:
        return None
    if kind in ("corner", "merge"):
        merged = (c1,) if kind == "corner" else (c1, c2)
        new = {c: get(c) for c in merged}
        if any(len(lc) < 4 for lc in new.values()):
            return None
        for lc in new.values():
            lc.remove(i)
        mid = np.asarray(verts[i], dtype=np.float64) + 0.5 * _min_image(
            np.asarray(verts[j], dtype=np.float64) - np.asarray(verts[i], dtype=np.float64), box, periodic)
        ev = T1Event(float(time), (i, j), (c1, -1 if kind == "corner" else c2), (-1, -1), kind)
        return Plan(kind, new, (), {j: mid, i: mid}, ev, {})
    if kind in ("bulk", "fourfold"):
        l1, l2, l3, l4 = get(c1), get(c2), get(c3), get(c4)
        if len(l1) < 4 or len(l2) < 4:
            return None
        l1.remove(j)
        l2.remove(i)
        l3.insert(l3.index(i), j)
        l4.insert(l4.index(j), i)
        new = {c1: l1, c2: l2, c3: l3, c4: l4}
        lost, gained = (c1, c2), (c3, c4)
    elif kind == "spoke":
        l1, l2, l4 = get(c1), get(c2), get(c4)
        if len(l1) < 4 or len(l2) < 4:
            return None
        l1.remove(j)
        l2.remove(i)
        l4.insert(l4.index(j), i)
        new = {c1: l1, c2: l2, c4: l4}
        lost, gained = (c1, c2), (c4, -1)
    else:
        l1, l3, l4 = get(c1), get(c3), get(c4)
        if len(l1) < 4:
            return None
        l1.remove(i)
        l3.insert(l3.index(i) + 1, j)
        l4.insert(l4.index(j) + 1, i)
        new = {c1: l1, c3: l3, c4: l4}
        lost, gained = (c1, -1), (c3, c4)
    moves = t1_moves(verts, box, periodic, kind, i, j, new_length, centre, angle)
    inherit = {j: i} if kind == "spoke" else {}
    ev = T1Event(float(time), (i, j), lost, gained, kind)
    return Plan(kind, new, (), moves, ev, inherit)


def _across(topo, c, k):
    """The cell across the edge from entry k to entry k + 1 of cell c's list (-1: the outside)."""
    n = int(topo.ptr[c + 1] - topo.ptr[c])
    h = int(topo.ptr[c]) + k % n
    tw = int(topo.twin[h])
    return int(topo.he_cell[tw]) if tw >= 0 else -1


def fold_tips(verts, topo, box, periodic, c, max_width):
    """[(width, k)] of the spike tips of cell c, narrowest first: entries s = list[k] where the
    boundary a -> s -> b turns by more than 90 degrees (a convex tip) and the nearer base vertex
    lies within max_width of the longer edge.  Lengths only: the gauge cannot move the choice."""
    lst = cell_list(topo, c)
    n = len(lst)
    out = []
    if n < 4:
        return out
    for k in range(n):
        a, s_, b = lst[k - 1], lst[k], lst[(k + 1) % n]
        rs = np.asarray(verts[s_], dtype=np.float64)
        da = _min_image(np.asarray(verts[a], dtype=np.float64) - rs, box, periodic)
        db = _min_image(np.asarray(verts[b], dtype=np.float64) - rs, box, periodic)
        la, lb = float(np.hypot(*da)), float(np.hypot(*db))
        cross = float(da[0] * db[1] - da[1] * db[0])
        if not (la > 0 and lb > 0) or float(np.dot(da, db)) <= 0 or cross >= 0:
            continue
        width = -cross / max(la, lb)
        if width < max_width:
            out.append((width, k))
    return sorted(out)


def plan_fold(verts, topo, box, periodic, c, k, time):
    """The fold of cell c at its entry k (see the module doc), or None if c is a triangle or the
    spike is not between two distinct cells (or a cell and the outside)."""
    lst = cell_list(topo, c)
    n = len(lst)
    if n < 4:
        return None
    a, s_, b = lst[(k - 1) % n], lst[k % n], lst[(k + 1) % n]
    x, y = _across(topo, c, k - 1), _across(topo, c, k)
    if x == y:
        return None
    la = t1_length_of(verts, box, periodic, a, s_)
    lb = t1_length_of(verts, box, periodic, s_, b)
    # the nearer base vertex joins the boundary of the cell across the longer edge: y's b -> s
    # gains a, or x's s -> a gains b
    near, gainer = (a, y) if la <= lb else (b, x)
    new = {c: [v for v in lst if v != s_]}
    if gainer >= 0:
        lg = cell_list(topo, gainer)
        if near in lg:
            return None
        lg.insert(lg.index(s_) + (0 if gainer == y else 1), near)
        new[gainer] = lg
    ev = T1Event(float(time), (near, s_), (c, x if gainer == y else y), (x, y), "fold")
    return Plan("fold", new, (), {}, ev, {near: s_} if gainer < 0 else {})


def _unwrapped(verts, lst, box, periodic):
    """Positions of the vertices of lst, each the minimum image of the next from the first."""
    r = np.asarray(verts, dtype=np.float64)[lst]
    d = _min_image(np.diff(r, axis=0), box, periodic)
    return np.vstack([r[:1], r[:1] + np.cumsum(d, axis=0)])


def _point_segment(p, a, b):
    ab = b - a
    den = float(np.dot(ab, ab))
    u = 0.0 if den == 0 else min(1.0, max(0.0, float(np.dot(p - a, ab)) / den))
    return float(np.hypot(*(a + u * ab - p)))


def _shoelace(r):
    x, y = r[:, 0], r[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def pinch_points(verts, topo, box, periodic, c, max_dist):
    """[(distance, k, m)] of cell c, nearest first: its vertex list[k] closer than max_dist to
    its edge list[m] -> list[m + 1], not one of that vertex's own edges (the cell is pinched
    there: a neighbour pushed the vertex across the cell onto its far side).  Lengths only."""
    lst = cell_list(topo, c)
    n = len(lst)
    r = _unwrapped(verts, lst, box, periodic)
    out = []
    for k in range(n):
        for m in range(n):
            if m == k or (m + 1) % n == k:
                continue
            d = _point_segment(r[k], r[m], r[(m + 1) % n])
            if d < max_dist:
                out.append((d, k, m))
    return sorted(out)


def plan_pinch(verts, topo, box, periodic, c, k, m, time):
    """Cell c cut at its pinch (see :func:`pinch_points`): its vertex v = list[k] meets its edge
    a -> b (list[m], list[m + 1]), which splits c into the lobes ``b .. v`` and ``v .. a``.  c
    keeps the larger lobe (by area) and the smaller one goes to the cell Y across a -> b (or to
    the outside, when a -> b is a border edge): ``c: a b p.. v q.. -> b p.. v`` and
    ``Y: b a -> b v q.. a`` when ``v q.. a`` is the smaller, the mirror image otherwise.  No
    vertex moves; v joins Y.  A flat triangle (v on its opposite edge) has two empty lobes and is
    removed whole (a T2 without merging: Y gains v).  None if Y already has a vertex it would gain."""
    lst = cell_list(topo, c)
    n = len(lst)
    k, m = k % n, m % n
    if m == k or (m + 1) % n == k:
        return None
    a, b, v = lst[m], lst[(m + 1) % n], lst[k]
    rot = lst[(m + 1) % n:] + lst[:(m + 1) % n]  # b first, a last
    kv = rot.index(v)
    lobe_b, lobe_a = rot[:kv + 1], rot[kv:]  # b .. v and v .. a
    y = _across(topo, c, m)
    if y == c:
        return None
    r = _unwrapped(verts, rot, box, periodic)
    small_a = _shoelace(r[kv:]) <= _shoelace(r[:kv + 1])
    keep, give = (lobe_b, lobe_a[:-1]) if small_a else (lobe_a, lobe_b[1:])
    new = {}
    if y >= 0:
        ly = cell_list(topo, y)
        if set(give) & set(ly) or ly[(ly.index(b) + 1) % len(ly)] != a:
            return None
        at = ly.index(b) + 1
        new[y] = ly[:at] + give + ly[at:]
    inherit = {w: a for w in give} if y < 0 else {}  # new border vertices take a's border velocity
    if n == 3:
        around = sorted({int(x) for w in lst for x in cells_at(topo, w)} - {c})
        return Plan("t2", new, (c,), {}, T2Event(float(time), c, v, tuple(around)), inherit)
    if len(keep) < 3:
        return None
    new[c] = keep
    # c lost the lobe, y (or the outside, -1) gained it
    ev = T1Event(float(time), (v, a if small_a else b), (c, -1), (y, -1), "pinch")
    return Plan("pinch", new, (), {}, ev, inherit)


def border_pinch_points(verts, topo, cells, max_dist):
    """[(distance, v, s)] nearest first: a border vertex v of one of cells closer than max_dist
    to the border segment s (``topo.border_segments[s]``, a -> b) that does not end at v, and
    an end of a border segment of one of cells that close to another border segment (the
    outline is about to fold onto itself there).  Lengths only."""
    seg = topo.border_segments
    he = np.flatnonzero(topo.twin < 0)
    mine = np.isin(topo.he_cell[he], np.asarray(list(cells), dtype=np.int64))
    r = np.asarray(verts, dtype=np.float64)
    ends = np.unique(seg[mine])
    out = []
    for v in ends:
        for s_ in range(seg.shape[0]):
            a, b = int(seg[s_, 0]), int(seg[s_, 1])
            if v in (a, b):
                continue
            d = _point_segment(r[v], r[a], r[b])
            if d < max_dist:
                out.append((d, int(v), s_))
    return sorted(out)


def _outline_path(seg, start, stop):
    """The border vertices from start to stop along the outline (cell orientation), or None
    if stop is not reached (another piece of border)."""
    nxt = {int(a): int(b) for a, b in seg}
    path = [start]
    while path[-1] != stop:
        w = nxt.get(path[-1])
        if w is None or len(path) > len(nxt):
            return None
        path.append(w)
    return path


def plan_t3(verts, topo, box, periodic, v, s_, time):
    """A free border that folds onto itself, repaired (T3-like): the border vertex v meets the
    border edge a -> b (``topo.border_segments[s_]``, of cell Y) from the outside, which cuts
    the outside into the open part and a pocket closed by the outline from v to a (or from b to
    v).  The pocket goes to Y, whose boundary now runs round it through v:
    ``Y: a b -> a q_m .. q_1 v b`` for the pocket ``v q_1 .. q_m a`` (the mirror image for
    ``b p_1 .. p_k v``), so v and the cells along the pocket become Y's neighbours and the
    outline stays one simple loop (an enclosed hole is not a tissue the engine has).  No vertex
    moves.  None if Y already has a vertex it would gain."""
    seg = topo.border_segments
    a, b = int(seg[s_, 0]), int(seg[s_, 1])
    y = int(topo.he_cell[np.flatnonzero(topo.twin < 0)[s_]])
    to_a, from_b = _outline_path(seg, v, a), _outline_path(seg, b, v)
    if to_a is None or from_b is None:
        return None
    # the outline walks a pocket clockwise (the tissue is on its left) and the open side round
    # the tissue: the pocket is the side of smaller signed area (an empty one has none)
    pocket_a = _shoelace(_unwrapped(verts, to_a, box, periodic)) < _shoelace(_unwrapped(verts, from_b, box, periodic))
    give = to_a[-2::-1] if pocket_a else from_b[-1:0:-1]  # q_m .. q_1 v, or v p_k .. p_1
    ly = cell_list(topo, y)
    if set(give) & set(ly) or ly[(ly.index(a) + 1) % len(ly)] != b:
        return None
    at = ly.index(a) + 1
    ev = T1Event(float(time), (v, a if pocket_a else b), (-1, -1), (y, -1), "t3")  # y gained the pocket
    return Plan("t3", {y: ly[:at] + give + ly[at:]}, (), {}, ev, {})


def plan_t2(verts, topo, box, periodic, c, time):
    """Removal of the triangle c (its vertices merged at its centroid), or None if a cell
    around it would be left with fewer than three vertices."""
    tri = cell_list(topo, c)
    if len(tri) != 3:
        return None
    v0, v1, v2 = tri
    r0 = np.asarray(verts[v0], dtype=np.float64)
    d1 = _min_image(np.asarray(verts[v1], dtype=np.float64) - r0, box, periodic)
    d2 = _min_image(np.asarray(verts[v2], dtype=np.float64) - r0, box, periodic)
    centre = r0 + (d1 + d2) / 3.0
    around = sorted({int(x) for v in tri for x in cells_at(topo, v)} - {c})
    if not around:
        return None
    new = {}
    for n in around:
        merged = [v0 if v in (v1, v2) else v for v in cell_list(topo, n)]
        out = [v for k, v in enumerate(merged) if v != merged[k - 1]]  # cyclic: merged[-1] before merged[0]
        if len(out) < 3 or len(set(out)) != len(out):
            return None
        new[n] = out
    ev = T2Event(float(time), c, v0, tuple(around))
    return Plan("t2", new, (c,), {v0: centre}, ev, {})


def rebuild(verts, topo, plans):
    """New vertex array and Topology after the plans (on disjoint cells), and the old index
    of each kept cell in the new order."""
    lists, removed, moves = {}, set(), {}
    for p in plans:
        lists.update(p.lists)
        removed.update(p.removed)
        moves.update(p.moves)
    keep = np.array([c for c in range(topo.n_cells) if c not in removed], dtype=np.int64)
    sizes = np.array([len(lists[c]) if c in lists else topo.ptr[c + 1] - topo.ptr[c] for c in keep], dtype=np.int64)
    ptr = np.zeros(keep.size + 1, dtype=np.int64)
    np.cumsum(sizes, out=ptr[1:])
    idx = np.empty(ptr[-1], dtype=np.int64)
    for k, c in enumerate(keep):
        idx[ptr[k]:ptr[k + 1]] = lists[c] if c in lists else topo.idx[topo.ptr[c]:topo.ptr[c + 1]]
    new_verts = np.array(verts, dtype=np.float64)
    for v, r in moves.items():
        new_verts[v] = r
    return new_verts, build_topology(ptr, idx, new_verts.shape[0]), keep


def border_line_tension(old_topo, new_topo, line_tension, keep):
    """Line tension of each new border segment: the old segment's where it survives, else
    that of an old border segment of the same cell, else the mean (uniform stays uniform)."""
    lt = np.asarray(line_tension, dtype=np.float64)
    nb = new_topo.border_segments.shape[0]
    if lt.size == 0 or np.all(lt == lt[0]):
        return np.full(nb, lt[0] if lt.size else 0.0)
    old = {(int(a), int(b)): float(t) for (a, b), t in zip(old_topo.border_segments, lt)}
    bhe_old = np.flatnonzero(old_topo.twin < 0)
    by_cell = {}
    for h, t in zip(bhe_old, lt):
        by_cell.setdefault(int(old_topo.he_cell[h]), float(t))
    bhe_new = np.flatnonzero(new_topo.twin < 0)
    out = np.empty(nb)
    for k, ((a, b), h) in enumerate(zip(new_topo.border_segments, bhe_new)):
        c_old = int(keep[new_topo.he_cell[h]])
        out[k] = old.get((int(a), int(b)), by_cell.get(c_old, float(lt.mean())))
    return out


def border_velocity_rows(old_topo, new_topo, velocity, inherit):
    """Rows of a border velocity array (one per border vertex) for the new border vertices:
    a vertex keeps its row, a vertex new on the border takes the row of the vertex it split from."""
    if velocity is None or callable(velocity):
        return velocity
    rows = {int(v): k for k, v in enumerate(old_topo.border_vertices)}
    out = np.empty((new_topo.border_vertices.size, 2))
    for k, v in enumerate(new_topo.border_vertices):
        v = int(v)
        src = v if v in rows else inherit.get(v, v)
        out[k] = velocity[rows[src]] if src in rows else np.mean(velocity, axis=0)
    return out
