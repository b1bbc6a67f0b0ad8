"""Layer 2: the Tissue object, its validation and its derived topology tables.

A :class:`Tissue` is immutable: :meth:`Tissue.replace` returns a copy with other parameters
or vertices that shares the (read-only) topology tables.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .. import validate
from ..errors import InputError
from ..kernels import mesh as km

BORDERS = ("periodic", "free", "fixed", "driven")
PARAMETERS = ("K_A", "A0", "K_L", "L0")

DEFAULT_K_L = 1.0
DEFAULT_L0 = 3.6  # target shape index 3.6 for unit target area: a solid-like default


def _arrays(state):
    """(key, array) of a state dict, one level into dicts (the parameters)."""
    for key, value in state.items():
        for k, a in value.items() if isinstance(value, dict) else ((None, value),):
            if isinstance(a, np.ndarray):
                yield (key, k), a


def _state_with_flags(obj):
    """__getstate__ of the read-only objects, with which arrays are writable: numpy hands every
    array of a pickle or a deepcopy back writable, and a copy must be as read-only as its
    original (read-only tables are also another type for the compiled kernels)."""
    state = obj.__dict__.copy()
    state["_writable"] = tuple(key for key, a in _arrays(state) if a.flags.writeable)
    return state


def _restore_flags(obj, state):
    state = dict(state)
    writable = set(state.pop("_writable", ()))
    for key, a in _arrays(state):
        if key not in writable:
            a.setflags(write=False)
    obj.__dict__.update(state)


@dataclass(frozen=True)
class Topology:
    """Read-only tables derived from the cell lists; shared between copies of a tissue.

    ptr, idx : CSR cell table; half-edge h = entry idx[h] -> next entry of the same cell.
    he_cell : cell of each half-edge.
    he_sign : +1 if the half-edge runs along its edge's (i, j) orientation, else -1.
    twin : half-edge in the opposite direction (other cell), -1 on a border.
    he_edge : edge index of each half-edge.
    edges : (Ne, 2) vertex pairs (i, j), oriented as the half-edge of edge_cells[:, 0].
    edge_cells : (Ne, 2) cell left of i->j and cell right of it (-1 on a border).
    border_segments : (Nb, 2) border edges oriented as their cell's half-edge.
    border_vertices : sorted indices of vertices on border edges.
    vertex_degree : number of cells at each vertex.
    """

    ptr: np.ndarray
    idx: np.ndarray
    he_cell: np.ndarray
    twin: np.ndarray
    he_next: np.ndarray
    he_edge: np.ndarray
    he_sign: np.ndarray
    edges: np.ndarray
    edge_cells: np.ndarray
    border_segments: np.ndarray
    border_edge_ids: np.ndarray
    border_vertices: np.ndarray
    vertex_degree: np.ndarray

    @property
    def n_cells(self):
        return self.ptr.shape[0] - 1

    __getstate__, __setstate__ = _state_with_flags, _restore_flags


def _readonly(a):
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def _as_cell_table(cells, n_vertices):
    """Cells (sequence of index sequences) -> CSR (ptr, idx), with per-cell checks."""
    if isinstance(cells, np.ndarray) and cells.ndim == 2:
        cells = list(cells)
    try:
        cell_list = [np.asarray(c) for c in cells]
    except TypeError as exc:
        raise InputError("cells must be a sequence of vertex-index sequences") from exc
    if len(cell_list) == 0:
        raise InputError("a tissue needs at least one cell")
    for c, cell in enumerate(cell_list):
        if cell.ndim != 1:
            raise InputError(f"cell {c}: expected a flat sequence of vertex indices, got shape {cell.shape}")
        if cell.size and not np.issubdtype(cell.dtype, np.integer):
            if np.issubdtype(cell.dtype, np.floating) and np.all(np.isfinite(cell)) and np.all(cell == np.round(cell)):
                pass
            else:
                raise InputError(f"cell {c}: vertex indices must be integers, got dtype {cell.dtype}")
        if cell.size < 3:
            raise InputError(f"cell {c} has {cell.size} vertices; a cell needs at least 3")
        bad = cell[(cell < 0) | (cell >= n_vertices)]
        if bad.size:
            raise InputError(f"cell {c}: vertex index {int(bad[0])} out of range [0, {n_vertices})")
        values, counts = np.unique(cell, return_counts=True)
        if np.any(counts > 1):
            raise InputError(f"cell {c}: vertex {int(values[counts > 1][0])} is repeated")
    sizes = np.array([c.size for c in cell_list], dtype=np.int64)
    ptr = np.zeros(len(cell_list) + 1, dtype=np.int64)
    np.cumsum(sizes, out=ptr[1:])
    idx = np.concatenate(cell_list).astype(np.int64)
    return ptr, idx


def build_topology(ptr, idx, n_vertices):
    """Half-edge twins, edges, border segments from a CSR cell table."""
    m = idx.shape[0]
    sizes = np.diff(ptr)
    he_cell = np.repeat(np.arange(sizes.size, dtype=np.int64), sizes)
    pos = np.arange(m, dtype=np.int64)
    he_next = pos + 1
    last = ptr[1:] - 1
    he_next[last] = ptr[:-1]
    src = idx
    dst = idx[he_next]
    key = src * n_vertices + dst
    order = np.argsort(key, kind="stable")
    skey = key[order]
    dup = np.flatnonzero(skey[1:] == skey[:-1])
    if dup.size:
        h = order[dup[0]]
        h2 = order[dup[0] + 1]
        raise InputError(
            f"edge {int(src[h])}->{int(dst[h])} is used in the same direction by cells "
            f"{int(he_cell[h])} and {int(he_cell[h2])}: cells overlap or one is clockwise"
        )
    rkey = dst * n_vertices + src
    loc = np.searchsorted(skey, rkey)
    loc_c = np.minimum(loc, m - 1)
    found = skey[loc_c] == rkey
    twin = np.where(found, order[loc_c], -1).astype(np.int64)
    # one edge per half-edge pair; the representative is the half-edge with the smaller index
    rep = (twin < 0) | (pos < twin)
    edge_he = np.flatnonzero(rep)
    he_edge = np.empty(m, dtype=np.int64)
    he_edge[edge_he] = np.arange(edge_he.size)
    paired = twin >= 0
    he_edge[pos[paired & ~rep]] = he_edge[twin[paired & ~rep]]
    he_sign = np.where(rep, 1.0, -1.0)
    edges = np.stack([src[edge_he], dst[edge_he]], axis=1)
    right = np.where(twin[edge_he] >= 0, he_cell[np.maximum(twin[edge_he], 0)], -1)
    edge_cells = np.stack([he_cell[edge_he], right], axis=1)
    border_he = np.flatnonzero(twin < 0)
    border_segments = np.stack([src[border_he], dst[border_he]], axis=1).reshape(-1, 2)
    border_vertices = np.unique(border_segments)
    degree = np.bincount(idx, minlength=n_vertices).astype(np.int64)
    return Topology(
        ptr=_readonly(ptr), idx=_readonly(idx), he_cell=_readonly(he_cell), twin=_readonly(twin),
        he_next=_readonly(he_next), he_edge=_readonly(he_edge), he_sign=_readonly(he_sign), edges=_readonly(edges),
        edge_cells=_readonly(edge_cells), border_segments=_readonly(border_segments),
        border_edge_ids=_readonly(he_edge[border_he]), border_vertices=_readonly(border_vertices),
        vertex_degree=_readonly(degree),
    )


class AffineFlow:
    """A border velocity ``v(r, t) = G r + v0``: uniform stretch, shear or rotation of a
    driven border (``border="driven", border_velocity=AffineFlow(G)``).

    It is an ordinary callable ``v(r, t)``, so it works everywhere a function does; given as
    this object (and not as a lambda) it also lets ``integrate`` run its compiled dopri5 loop,
    which evaluates ``G r + v0`` at every stage without calling back into Python.
    """

    def __init__(self, G, v0=(0.0, 0.0)):
        g = np.array(G, dtype=np.float64)
        v = np.array(v0, dtype=np.float64)
        if g.shape != (2, 2) or not np.all(np.isfinite(g)):
            raise InputError(f"AffineFlow: G must be a finite 2x2 velocity gradient, got {np.asarray(G).tolist()}")
        if v.shape != (2,) or not np.all(np.isfinite(v)):
            raise InputError(f"AffineFlow: v0 must be a finite 2-vector, got {np.asarray(v0).tolist()}")
        self.G = _readonly(g)
        self.v0 = _readonly(v)

    __getstate__, __setstate__ = _state_with_flags, _restore_flags

    def __call__(self, r, time=0.0):
        r = np.asarray(r, dtype=np.float64)
        return r[:, :1] * self.G[:, 0] + r[:, 1:2] * self.G[:, 1] + self.v0

    def __repr__(self):
        return f"AffineFlow(G={self.G.tolist()}, v0={self.v0.tolist()})"


def _morton_keys(points, box=None):
    """Z-order keys of 2D points on a 2^16 grid over their bounding box (or a periodic box)."""
    if box is not None:
        lo, span = np.zeros(2), np.asarray(box, dtype=np.float64)
        points = np.mod(points, span)
    else:
        lo, span = points.min(axis=0), np.ptp(points, axis=0)
    q = np.clip((points - lo) / np.where(span > 0, span, 1.0) * 65535, 0, 65535).astype(np.uint64)
    key = np.zeros(points.shape[0], dtype=np.uint64)
    for bit in range(16):
        one = np.uint64(1)
        key |= ((q[:, 0] >> np.uint64(bit)) & one) << np.uint64(2 * bit)
        key |= ((q[:, 1] >> np.uint64(bit)) & one) << np.uint64(2 * bit + 1)
    return key


def _as_vertices(vertices):
    v = np.asarray(vertices)
    if v.dtype == object or not (np.issubdtype(v.dtype, np.floating) or np.issubdtype(v.dtype, np.integer)) \
            or v.dtype == np.bool_:
        raise InputError(f"vertices must be a real numeric array, got dtype {v.dtype}")
    if v.ndim != 2 or v.shape[1] != 2:
        raise InputError(f"vertices must have shape (Nv, 2), got {v.shape}")
    v = np.array(v, dtype=np.float64)
    bad = np.flatnonzero(~np.all(np.isfinite(v), axis=1))
    if bad.size:
        raise InputError(f"vertex {int(bad[0])} has a non-finite coordinate {v[bad[0]].tolist()}")
    return v


def _as_parameter(name, value, n_cells, *, positive=False, nonnegative=False):
    a = np.asarray(value)
    if a.dtype == object or a.dtype == np.bool_ or not (
        np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)
    ):
        raise InputError(f"parameter {name} must be real numbers, got dtype {a.dtype}")
    if a.ndim == 0:
        a = np.full(n_cells, float(a))
    elif a.shape != (n_cells,):
        raise InputError(f"parameter {name} has shape {a.shape}; expected a scalar or length {n_cells} (one per cell)")
    a = np.array(a, dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise InputError(f"parameter {name} of cell {int(bad[0])} is {a[bad[0]]}")
    if positive:
        bad = np.flatnonzero(a <= 0)
        if bad.size:
            raise InputError(f"parameter {name} of cell {int(bad[0])} is {a[bad[0]]}; it must be > 0")
    if nonnegative:
        bad = np.flatnonzero(a < 0)
        if bad.size:
            raise InputError(f"parameter {name} of cell {int(bad[0])} is {a[bad[0]]}; it must be >= 0")
    return _readonly(a)


def _check_energy_scales(K_A, area, K_L, perimeter, names):
    """Refuse cells whose energy scale K_A A^2 or K_L L^2 (``names``: the target or the
    actual area and perimeter) would overflow float64 in a run: the step control squares
    forces of that size, and the run then stalls at time 0 instead of failing."""
    with np.errstate(over="ignore"):
        validate.scale(f"the energy scale K_A {names[0]}^2", K_A * np.square(area), detail="of cell {i}")
        validate.scale(f"the energy scale K_L {names[1]}^2", K_L * np.square(perimeter), detail="of cell {i}")


# tissue type -> the dynamics of its geometry; filled by vmenv.geometry (a higher layer), so
# that a tissue can hand out its dynamics without this layer importing the geometries
_GEOMETRIES: dict[type, type] = {}
GEOMETRY_PACKAGE = "vmenv.geometry"  # importing it registers the planar and sphere geometries


def register_geometry(tissue_type: type, dynamics_type: type):
    """Declare ``dynamics_type`` (a :class:`vmenv.geometry.base.Geometry`) the dynamics of
    tissues of ``tissue_type``."""
    _GEOMETRIES[tissue_type] = dynamics_type


class CellTissueBase:
    """Read-only accessors shared by every tissue geometry (planar, sphere): the cell table,
    its topology and the per-cell parameters, stored as ``_v``, ``_topo``, ``_params``,
    ``_gamma`` and ``_types``."""

    __getstate__, __setstate__ = _state_with_flags, _restore_flags

    @property
    def vertices(self):
        return self._v

    @property
    def cells(self):
        ptr, idx = self._topo.ptr, self._topo.idx
        return [idx[ptr[c]:ptr[c + 1]] for c in range(ptr.shape[0] - 1)]

    @property
    def topology(self) -> Topology:
        return self._topo

    @property
    def n_cells(self) -> int:
        return self._topo.n_cells

    @property
    def n_vertices(self) -> int:
        return self._v.shape[0]

    @property
    def n_edges(self) -> int:
        return self._topo.edges.shape[0]

    @property
    def K_A(self):
        return self._params["K_A"]

    @property
    def A0(self):
        return self._params["A0"]

    @property
    def K_L(self):
        return self._params["K_L"]

    @property
    def L0(self):
        return self._params["L0"]

    @property
    def gamma(self) -> float:
        return self._gamma

    @property
    def cell_types(self):
        return self._types

    @property
    def edges(self):
        return self._topo.edges

    @property
    def border_segments(self):
        return self._topo.border_segments

    @property
    def border_vertices(self):
        return self._topo.border_vertices

    def parameters(self):
        """Dict of the per-cell parameter arrays (copies)."""
        return {k: v.copy() for k, v in self._params.items()}

    def dynamics(self, *, zpg=False):
        """The right-hand side of this tissue's ODE: the dynamics of its geometry
        (:class:`vmenv.geometry.planar.Dynamics`, :class:`vmenv.geometry.sphere.SphereDynamics`),
        target areas following the zero-average-pressure gauge with ``zpg``."""
        for _ in range(2):
            for cls in type(self).__mro__:
                if cls in _GEOMETRIES:
                    return _GEOMETRIES[cls](self, zpg=zpg)
            # the package loads its names lazily (a fast command-line start), so the geometries
            # may not have registered yet: load them by name, as a plug-in table would
            importlib.import_module(GEOMETRY_PACKAGE)
        raise TypeError(f"no geometry is registered for {type(self).__name__}")


class Tissue(CellTissueBase):
    """A heterogeneous 2D vertex-model tissue.

    Parameters
    ----------
    vertices : array (Nv, 2)
    cells : sequence of sequences of int
        Vertex indices of each cell, counter-clockwise.
    box : (Lx, Ly) or None
        Periodic box; ``None`` makes a finite tissue.  Periodic edges follow the minimum-image
        convention, so every cell must be smaller than half the box.
    K_A, A0, K_L, L0 : float or array (Nc,)
        Area stiffness, target area, perimeter stiffness, target perimeter of each cell.
        ``A0`` may take any sign (the gauge transformation shifts it by ``dP/K_A``).
    border : {"periodic", "free", "fixed", "driven"} or None
        ``None`` picks "periodic" with a box, else "free".  "fixed" holds border vertices in
        place; "driven" moves them with ``border_velocity`` while bulk vertices feel the model.
    line_tension : float or array (Nb,)
        External tension on each border edge (order of :attr:`border_segments`), adding
        ``sum_k T_ext,k l_k`` to the energy.
    border_velocity : array (Nb_vertices, 2) or (Nv, 2), or callable ``v(r, t) -> (Nb_vertices, 2)``
        Imposed velocity of the border vertices (:attr:`border_vertices`) when border="driven".
    gamma : float
        Friction coefficient of the overdamped dynamics ``dr/dt = F/gamma``.
    cell_types : array of int (Nc,), optional
        Labels carried along for analysis and parameterisation (not used by the physics).
    cell_ids : array of int (Nc,), optional
        Persistent identity of each cell (default ``0 .. Nc-1``): kept through T1s, and a
        cell removed by a T2 takes its id with it, so ids name the same cells before and
        after topological events while cell indices may shift.
    vertex_ids : array of int (Nv,), optional
        Persistent identity of each vertex (default ``0 .. Nv-1``): the vertices a T2 or a
        border corner merge frees disappear with their ids when a tissue leaves a run
        (:meth:`compacted`), so files can keep each vertex's trajectory in its own column.
    """

    def __init__(self, vertices, cells, *, box=None, K_A=1.0, A0=1.0, K_L=DEFAULT_K_L, L0=DEFAULT_L0,
                 border=None, line_tension=0.0, border_velocity=None, gamma=1.0, cell_types=None,
                 cell_ids=None, vertex_ids=None, _topology=None, _validate=True):
        v = _as_vertices(vertices)
        # the box first: a bad one would otherwise show as clockwise cells
        self._box, self._periodic = _as_box(box)
        if _topology is None:
            ptr, idx = _as_cell_table(cells, v.shape[0])
            _check_orientation(v, ptr, idx, self._box if self._periodic else None)
            topo = build_topology(ptr, idx, v.shape[0])
        else:
            topo = _topology
        nc = topo.n_cells
        self._v = _readonly(v)
        self._topo = topo
        self._border = _as_border(border, self._periodic)
        self._params = {
            "K_A": _as_parameter("K_A", K_A, nc, positive=True),
            "A0": _as_parameter("A0", A0, nc),
            "K_L": _as_parameter("K_L", K_L, nc, positive=True),
            "L0": _as_parameter("L0", L0, nc, nonnegative=True),
        }
        _check_energy_scales(self._params["K_A"], self._params["A0"], self._params["K_L"], self._params["L0"],
                             ("A0", "L0"))
        self._gamma = validate.positive("gamma", gamma)
        self._shifts = _readonly(edge_shifts(self._v, topo.edges, self._box, self._periodic))
        self._line_tension = self._as_line_tension(line_tension)
        self._border_velocity = self._as_border_velocity(border_velocity)
        self._types = None if cell_types is None else _as_types(cell_types, nc)
        self._ids = _as_ids(cell_ids, nc)
        self._vids = _as_ids(vertex_ids, v.shape[0], "vertex_ids")
        if _validate:
            self._validate_mesh()

    # -- construction helpers -------------------------------------------------------------
    def _as_line_tension(self, value):
        nb = self._topo.border_segments.shape[0]
        a = np.asarray(value, dtype=np.float64) if np.ndim(value) else None
        if a is None:
            t = validate.finite("line_tension", value)
            if t != 0.0 and self._periodic:
                raise InputError("line_tension acts on border edges; a periodic tissue has none")
            return _readonly(np.full(nb, t))
        if self._periodic and np.any(a != 0):
            raise InputError("line_tension acts on border edges; a periodic tissue has none")
        if a.shape != (nb,):
            raise InputError(f"line_tension has shape {a.shape}; expected a scalar or length {nb} (one per border edge)")
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise InputError(f"line_tension of border edge {int(bad[0])} is {a[bad[0]]}")
        return _readonly(a.copy())

    def _as_border_velocity(self, value):
        if self._border != "driven":
            if value is not None:
                raise InputError(f"border_velocity is only used with border='driven' (border is {self._border!r})")
            return None
        nbv = self._topo.border_vertices.size
        if value is None:
            raise InputError("border='driven' needs border_velocity (an array or a callable v(r, t))")
        if callable(value):
            return value
        a = np.asarray(value, dtype=np.float64)
        if a.shape == (self._v.shape[0], 2):
            a = a[self._topo.border_vertices]
        if a.shape != (nbv, 2):
            raise InputError(f"border_velocity has shape {a.shape}; expected ({nbv}, 2) for the border vertices or ({self._v.shape[0]}, 2)")
        bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
        if bad.size:
            raise InputError(f"border_velocity of border vertex {int(self._topo.border_vertices[bad[0]])} is not finite")
        return _readonly(a.copy())

    def _validate_mesh(self):
        topo = self._topo
        nv = self._v.shape[0]
        unused = np.flatnonzero(topo.vertex_degree == 0)
        if unused.size:
            raise InputError(f"vertex {int(unused[0])} is used by no cell ({unused.size} unused vertices)")
        if self._periodic:
            if topo.border_segments.shape[0]:
                i, j = topo.border_segments[0]
                raise InputError(
                    f"periodic tissue: edge {int(i)}->{int(j)} of cell {int(topo.he_cell[np.flatnonzero(topo.twin < 0)[0]])} "
                    "has no neighbour cell; the cells do not tile the box"
                )
            self._check_minimum_image()
        ev, area, perimeter, flags = self.geometry()
        _check_energy_scales(self._params["K_A"], area, self._params["K_L"], perimeter, ("A", "L"))
        bad = np.flatnonzero(flags == km.INVALID)
        if bad.size:
            c = int(bad[0])
            raise InputError(f"cell {c} is clockwise or degenerate (signed area {area[c]:.6g}); cells must be counter-clockwise")
        bad = km.bad_cells(topo.ptr, topo.he_edge, topo.he_sign, ev, flags)
        if bad.size:
            raise InputError(f"cell {int(bad[0])} is self-intersecting")
        if not self._periodic:
            self._check_border_simple()
            self._check_no_overlap(np.sqrt(np.mean(np.abs(area))))
        if self._periodic:
            total = float(np.sum(self.areas()))
            box_area = float(self._box[0] * self._box[1])
            if abs(total - box_area) > 1e-8 * box_area:
                raise InputError(f"periodic cells cover area {total:.12g}, but the box has area {box_area:.12g}; they do not tile it once")
        del nv

    def _check_border_simple(self):
        """The outline of a bordered tissue is simple: no two border edges cross (a free border
        folded onto itself, a vertex across another cell's border edge, passes the per-cell tests)."""
        seg = np.asarray(self._topo.border_segments, dtype=np.int64)
        k, m = km.border_crossing(self._v, seg)
        if k >= 0:
            cells = self._topo.he_cell[self._topo.twin < 0]
            (a, b), (c, d) = seg[k], seg[m]
            raise InputError(f"border edges {int(a)}->{int(b)} (cell {int(cells[k])}) and {int(c)}->{int(d)} "
                             f"(cell {int(cells[m])}) cross: the border folds onto itself (cells overlap)")

    def _check_no_overlap(self, ell):
        """No border vertex lies inside another cell or on another cell's edge: a cell nested
        inside another, or a hanging node (a vertex on a neighbour's edge that the neighbour
        does not list), passes the per-cell and the outline tests but counts the same area
        twice, or leaves the neighbours unconnected.  Only border vertices can do either (an
        inner cell's or a hanging node's vertices are on the border), each tested against the
        cells whose bounding box holds it."""
        v, topo = self._v, self._topo
        border = np.asarray(topo.border_vertices, dtype=np.int64)
        if border.size == 0:
            return
        tol = 1e-9 * ell
        vert, cell = _candidate_cells(v, topo.ptr, topo.idx, v[border], tol)
        vert = border[vert]
        own = _cell_has_vertex(topo.ptr, topo.idx, cell, vert)
        vert, cell = vert[~own], cell[~own]
        if vert.size == 0:
            return
        inside, distance, (p, q) = _point_in_cells(v, topo.ptr, topo.idx, v[vert], cell)
        first_cell = np.empty(v.shape[0], dtype=np.int64)
        first_cell[topo.idx[::-1]] = topo.he_cell[::-1]
        touching = distance <= tol
        # a vertex touching a neighbour's border edge from outside is a valid state (a run stops
        # there, before the border folds); a hanging node is one whose own cell also holds both
        # ends of that edge: the two cells then leave the edge unconnected
        own = first_cell[vert]
        hanging = np.flatnonzero(touching & _cell_has_vertex(topo.ptr, topo.idx, own, p)
                                 & _cell_has_vertex(topo.ptr, topo.idx, own, q))
        if hanging.size:
            k = int(hanging[0])
            raise InputError(f"vertex {int(vert[k])} of cell {int(own[k])} lies on edge {int(p[k])}-{int(q[k])} of "
                             f"cell {int(cell[k])}, which does not list it: a hanging node (add the vertex to cell "
                             f"{int(cell[k])} between {int(p[k])} and {int(q[k])}, or move it)")
        nested = np.flatnonzero(inside & ~touching)
        if nested.size:
            k = int(nested[0])
            raise InputError(f"vertex {int(vert[k])} of cell {int(first_cell[vert[k]])} lies inside cell {int(cell[k])}: "
                             "the cells overlap")

    def _check_minimum_image(self):
        """Every edge must be shorter than half the box, or its image shift is ambiguous, and
        each cell's chained edges must close (a cell may not wrap around the torus)."""
        topo = self._topo
        d = self._v[topo.edges[:, 1]] - self._v[topo.edges[:, 0]] + self._shifts
        too_long = np.flatnonzero(np.any(np.abs(d) >= 0.5 * self._box, axis=1))
        if too_long.size:
            e = int(too_long[0])
            c = int(topo.edge_cells[e, 0])
            raise InputError(
                f"cell {c}: edge {int(topo.edges[e, 0])}-{int(topo.edges[e, 1])} spans {np.abs(d[e]).tolist()} "
                f"of the periodic box {self._box.tolist()}; edges must be shorter than half the box "
                "(minimum-image convention): use a larger box or smaller cells"
            )
        he = d[topo.he_edge] * topo.he_sign[:, None]
        closure = np.add.reduceat(he, topo.ptr[:-1], axis=0)
        open_cells = np.flatnonzero(np.any(np.abs(closure) > 1e-9 * self._box, axis=1))
        if open_cells.size:
            c = int(open_cells[0])
            raise InputError(f"cell {c} wraps around the periodic box {self._box.tolist()} "
                             "(its minimum-image edges do not close); cells must be smaller than the box")

    # -- public read-only state ---------------------------------------------------------------

    @property
    def box(self):
        return None if not self._periodic else self._box.copy()

    @property
    def box_lengths(self):
        """(Lx, Ly) of the periodic box, zeros without one: the read-only array the kernels
        and :func:`vmenv.tissue.surgery.apply_t1` take."""
        return self._box

    @property
    def periodic(self) -> bool:
        return self._periodic

    @property
    def border(self) -> str:
        return self._border

    @property
    def line_tension(self):
        return self._line_tension

    @property
    def border_velocity(self):
        return self._border_velocity

    @property
    def has_line_tension(self) -> bool:
        return bool(np.any(self._line_tension != 0.0))

    @property
    def cell_ids(self):
        return self._ids

    @property
    def vertex_ids(self):
        return self._vids

    @property
    def edge_shifts(self):
        """(Ne, 2) periodic image shift of each edge: its vector is r_j - r_i + shift."""
        return self._shifts

    def geometry(self):
        """(edge vectors (Ne, 4) = dx, dy, length, 1/length; areas; perimeters; flags)."""
        topo = self._topo
        ne, nc = topo.edges.shape[0], topo.n_cells
        ev = np.empty((ne, 4))
        area = np.empty(nc)
        perim = np.empty(nc)
        flags = np.empty(nc, dtype=np.int8)
        km.geometry(self._v, topo.edges, self._shifts, topo.ptr, topo.he_edge, topo.he_sign, ev, area, perim, flags)
        return ev, area, perim, flags

    def areas(self):
        return self.geometry()[1]

    def perimeters(self):
        return self.geometry()[2]


    # -- copies -------------------------------------------------------------------------------
    def replace(self, **changes) -> "Tissue":
        """A copy with some of vertices, K_A, A0, K_L, L0, line_tension, border, border_velocity,
        gamma, cell_types changed; the topology tables are shared, not copied."""
        allowed = {"vertices", "K_A", "A0", "K_L", "L0", "line_tension", "border", "border_velocity",
                   "gamma", "cell_types", "box", "cell_ids", "vertex_ids"}
        unknown = set(changes) - allowed
        if unknown:
            raise InputError(f"replace(): unknown field(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
        kw = dict(
            box=self.box, K_A=self.K_A, A0=self.A0, K_L=self.K_L, L0=self.L0, border=self._border,
            line_tension=self._line_tension, border_velocity=self._border_velocity, gamma=self._gamma,
            cell_types=self._types, cell_ids=self._ids,
            vertex_ids=self._vids if np.shape(changes.get("vertices", self._v))[0] == self._v.shape[0] else None,
        )
        if "border" in changes and changes["border"] != "driven" and "border_velocity" not in changes:
            kw["border_velocity"] = None
        if changes and set(changes) <= set(self._params) and type(self) is Tissue:
            return self._with_parameters(changes)
        kw.update({k: v for k, v in changes.items() if k != "vertices"})
        vertices = changes.get("vertices", self._v)
        geometry_changed = "vertices" in changes or "box" in changes
        return Tissue(vertices, None, _topology=self._topo, _validate=geometry_changed, **kw)

    def _with_parameters(self, changes):
        """replace() of cell parameters only: those are checked as the constructor checks
        them, every other field is this tissue's, already checked.  A calibration makes one
        such copy per forward run, where rebuilding every field cost more than a 16-cell run."""
        nc = self._topo.n_cells
        checks = {"K_A": dict(positive=True), "A0": {}, "K_L": dict(positive=True), "L0": dict(nonnegative=True)}
        params = dict(self._params)
        params.update({k: _as_parameter(k, v, nc, **checks[k]) for k, v in changes.items()})
        _check_energy_scales(params["K_A"], params["A0"], params["K_L"], params["L0"], ("A0", "L0"))
        return self._copy(_params=params)

    def _copy(self, **fields):
        """A copy with some internal fields replaced by values the caller has checked."""
        new = object.__new__(Tissue)
        new.__dict__.update(self.__dict__)
        new.__dict__.update(fields)
        return new

    def with_topology(self, topology: Topology, vertices, *, line_tension=None) -> "Tissue":
        """A copy on a new topology (after T1 transitions); parameters stay per cell."""
        if topology is self._topo and line_tension is None and type(self) is Tissue \
                and np.shape(vertices) == self._v.shape:
            # the same cells at new positions (every run's last frame): only the positions
            # and the edges' periodic images are new
            v = _readonly(_as_vertices(vertices))
            return self._copy(_v=v, _shifts=_readonly(edge_shifts(v, topology.edges, self._box, self._periodic)))
        lt = self._line_tension if line_tension is None else line_tension
        return Tissue(vertices, None, _topology=topology, _validate=False, box=self.box, K_A=self.K_A,
                      A0=self.A0, K_L=self.K_L, L0=self.L0, border=self._border, line_tension=lt,
                      border_velocity=self._border_velocity, gamma=self._gamma, cell_types=self._types,
                      cell_ids=self._ids, vertex_ids=self._vids if np.shape(vertices)[0] == self._v.shape[0] else None)

    def after_surgery(self, topology: Topology, vertices, keep, line_tension, border_velocity) -> "Tissue":
        """A copy on a topology from :mod:`vmenv.surgery`: ``keep`` is the old index of each
        cell of the new topology, so parameters, types and ids follow their cells.  Vertices
        a T2 freed stay (used by no cell) until :meth:`compacted`."""
        p = {k: v[keep] for k, v in self._params.items()}
        types = None if self._types is None else self._types[keep]
        return Tissue(vertices, None, _topology=topology, _validate=False, box=self.box, border=self._border,
                      line_tension=line_tension, border_velocity=border_velocity, gamma=self._gamma,
                      cell_types=types, cell_ids=self._ids[keep], vertex_ids=self._vids, **p)

    def compacted(self) -> "Tissue":
        """This tissue without vertices that no cell uses (left by T2s during a run), the
        others renumbered in their order; itself if there are none."""
        used = self._topo.vertex_degree > 0
        if np.all(used):
            return self
        new_id = np.cumsum(used) - 1
        topo = self._topo
        new_topo = build_topology(np.array(topo.ptr), new_id[topo.idx], int(np.count_nonzero(used)))
        return Tissue(self._v[used], None, _topology=new_topo, _validate=False, box=self.box, K_A=self.K_A,
                      A0=self.A0, K_L=self.K_L, L0=self.L0, border=self._border, line_tension=self._line_tension,
                      border_velocity=self._border_velocity, gamma=self._gamma, cell_types=self._types,
                      cell_ids=self._ids, vertex_ids=self._vids[used])

    def renumbered(self) -> "Tissue":
        """The same tissue with cells, vertices and edges renumbered for memory locality.

        Cells follow a Morton (Z-order) curve of their centroids, vertices the order in which
        the cells first use them, edges follow (built from the cell table).  Generators number
        cells in seed order, so neighbouring cells lie far apart in memory; renumbering makes
        the force kernel's gathers local (serial forces at 10^4 cells 36 -> 31 ns/vertex) and
        gives each thread of :mod:`vmenv.kernels.parallel` its own part of the tissue (2
        threads at 10^4 cells: 54 -> 25 ns/vertex; ``python -m benchmarks --only scaling``).
        Energy and forces are unchanged up to the permutation; per-cell parameters, cell
        types, border line tensions and border velocities move with their cells and vertices.
        """
        corder = np.argsort(_morton_keys(self._cell_centroids(), self._box if self._periodic else None),
                            kind="stable")
        topo = self._topo
        cells = [topo.idx[topo.ptr[c]:topo.ptr[c + 1]] for c in corder]
        flat = np.concatenate(cells)
        _, first = np.unique(flat, return_index=True)
        vorder = flat[np.sort(first)]
        new_id = np.empty(self.n_vertices, dtype=np.int64)
        new_id[vorder] = np.arange(vorder.size)
        types = None if self._types is None else self._types[corder]
        bv = self._border_velocity
        if bv is not None and not callable(bv) and np.ndim(bv) == 2:  # one row per border vertex, sorted by id
            order = np.argsort(new_id[topo.border_vertices])
            bv = np.asarray(bv)[order]
        out = Tissue(self._v[vorder], [new_id[c] for c in cells], box=self.box, K_A=self.K_A[corder],
                     A0=self.A0[corder], K_L=self.K_L[corder], L0=self.L0[corder], border=self._border,
                     border_velocity=bv, gamma=self._gamma, cell_types=types, cell_ids=self._ids[corder], vertex_ids=self._vids[vorder],
                     _validate=False)
        changes = {}
        if np.ndim(self._line_tension):
            old = {(int(new_id[i]), int(new_id[j])): k for k, (i, j) in enumerate(topo.border_segments)}
            changes["line_tension"] = self._line_tension[[old[(int(i), int(j))] for i, j in out.border_segments]]
        elif self._line_tension != 0.0:
            changes["line_tension"] = self._line_tension
        return out.replace(**changes) if changes else out

    def _cell_centroids(self):
        """Vertex-mean centre of each cell, its polygon unwrapped across periodic images."""
        topo = self._topo
        ev = self.geometry()[0]
        sv = topo.he_sign[:, None] * ev[topo.he_edge, :2]
        before = np.cumsum(sv, axis=0) - sv  # vertex k of a cell is its first vertex + these sums
        start = topo.ptr[:-1]
        sizes = np.diff(topo.ptr)
        rel = before - np.repeat(before[start], sizes, axis=0)
        return self._v[topo.idx[start]] + np.add.reduceat(rel, start, axis=0) / sizes[:, None]

    def validate(self):
        """Re-run the mesh checks (CCW, simple, tiling); raises ValueError naming the cell."""
        self._validate_mesh()
        return self

    def __repr__(self):
        box = "" if not self._periodic else f", box=({self._box[0]:.4g}, {self._box[1]:.4g})"
        return f"Tissue(n_cells={self.n_cells}, n_vertices={self.n_vertices}, border={self._border!r}{box})"


def _candidate_cells(verts, ptr, idx, points, tol):
    """(point, cell) pairs with the point inside the cell's bounding box (widened by tol),
    found through a grid of about one cell per bin, so the cost grows with the pairs found."""
    start = ptr[:-1]
    x, y = verts[idx, 0], verts[idx, 1]
    lo = np.stack([np.minimum.reduceat(x, start), np.minimum.reduceat(y, start)], axis=1) - tol
    hi = np.stack([np.maximum.reduceat(x, start), np.maximum.reduceat(y, start)], axis=1) + tol
    origin = lo.min(axis=0)
    span = float(np.max(hi.max(axis=0) - origin))
    bin_size = max(float(np.median(np.max(hi - lo, axis=1))), span * 1e-6, 1e-300)
    for _ in range(8):  # coarser bins until the (bin, cell) table stays small
        first = np.floor((lo - origin) / bin_size).astype(np.int64)
        last = np.floor((hi - origin) / bin_size).astype(np.int64)
        per_cell = np.prod(last - first + 1, axis=1)
        if per_cell.sum() <= 20 * per_cell.size + 100_000:
            break
        bin_size *= 2.0
    n_y = int(last[:, 1].max()) + 1
    cells = np.repeat(np.arange(per_cell.size), per_cell)
    rank = np.arange(cells.size) - np.repeat(np.cumsum(per_cell) - per_cell, per_cell)
    width = (last - first + 1)[cells, 1]
    bx = first[cells, 0] + rank // width
    by = first[cells, 1] + rank % width
    keys = bx * n_y + by
    order = np.argsort(keys, kind="stable")
    keys, cells = keys[order], cells[order]
    pb = np.floor((points - origin) / bin_size).astype(np.int64)
    pkey = pb[:, 0] * n_y + pb[:, 1]
    left, right = np.searchsorted(keys, pkey, "left"), np.searchsorted(keys, pkey, "right")
    n = right - left
    point = np.repeat(np.arange(points.shape[0]), n)
    cell = cells[np.repeat(left, n) + np.arange(point.size) - np.repeat(np.cumsum(n) - n, n)]
    p = points[point]
    keep = np.all((p >= lo[cell]) & (p <= hi[cell]), axis=1)
    return point[keep], cell[keep]


def _cell_has_vertex(ptr, idx, cell, vert):
    """For each pair, whether cell lists vert (cells are short: one pass over their entries)."""
    sizes = np.diff(ptr)[cell]
    entry = np.repeat(ptr[cell], sizes) + np.arange(sizes.sum()) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    hit = idx[entry] == np.repeat(vert, sizes)
    return np.add.reduceat(hit, np.cumsum(sizes) - sizes) > 0 if sizes.size else np.zeros(0, dtype=bool)


def _point_in_cells(verts, ptr, idx, points, cell):
    """(inside by the even-odd rule, distance to the cell's outline) of each point and cell."""
    sizes = np.diff(ptr)[cell]
    starts = np.cumsum(sizes) - sizes
    local = np.arange(sizes.sum()) - np.repeat(starts, sizes)
    entry = np.repeat(ptr[cell], sizes) + local
    following = np.repeat(ptr[cell], sizes) + (local + 1) % np.repeat(sizes, sizes)
    a, b = verts[idx[entry]], verts[idx[following]]
    p = np.repeat(points, sizes, axis=0)
    crosses = ((a[:, 1] > p[:, 1]) != (b[:, 1] > p[:, 1]))
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = a[:, 0] + (p[:, 1] - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    crosses &= p[:, 0] < x_at
    d = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-300), 0.0, 1.0)
    gap = np.hypot(*(a + t[:, None] * d - p).T)
    inside = np.add.reduceat(crosses.astype(np.int64), starts) % 2 == 1
    pair = np.repeat(np.arange(cell.size), sizes)
    nearest = np.lexsort((gap, pair))[starts]  # per pair, its closest edge first
    return inside, gap[nearest], (idx[entry[nearest]], idx[following[nearest]])


def edge_shifts(verts, edges, box, periodic):
    """Image shift of each edge so that r_j - r_i + shift is the minimum-image vector."""
    if not periodic:
        return np.zeros((edges.shape[0], 2))
    d = verts[edges[:, 1]] - verts[edges[:, 0]]
    return -box * np.floor(d / box + 0.5)


def _check_orientation(verts, ptr, idx, box):
    """Name a clockwise cell before the edge tables report it as an overlap."""
    sizes = np.diff(ptr)
    nxt = np.arange(idx.size) + 1
    nxt[ptr[1:] - 1] = ptr[:-1]
    d = verts[idx[nxt]] - verts[idx]
    b = None if box is None else np.asarray(box, dtype=np.float64)
    if b is not None and b.shape == (2,) and np.all(b > 0):
        d -= b * np.floor(d / b + 0.5)
    before = np.cumsum(d, axis=0) - d  # chained position of each half-edge's start...
    rel = before - np.repeat(before[ptr[:-1]], sizes, axis=0)  # ...relative to its cell's first vertex
    area = 0.5 * np.add.reduceat(rel[:, 0] * d[:, 1] - rel[:, 1] * d[:, 0], ptr[:-1])
    bad = np.flatnonzero(area < 0)
    if bad.size:
        hint = ("; in a periodic box an edge longer than half the box also does this (minimum-image "
                "convention): cells must be smaller than half the box") if b is not None else ""
        raise InputError(f"cell {int(bad[0])} is clockwise (signed area {area[bad[0]]:.6g}); "
                         f"cells must be counter-clockwise{hint}")


def _as_box(box):
    if box is None:
        return np.zeros(2), False
    try:
        b = np.asarray(box, dtype=np.float64)
    except (TypeError, ValueError):
        b = np.zeros(0)
    if b.shape != (2,) or not np.all(np.isfinite(b)) or np.any(b <= 0):
        raise InputError(f"box must be (Lx, Ly) with finite positive lengths, got {box!r}")
    return _readonly(b), True


def _as_border(border, periodic):
    if border is None:
        return "periodic" if periodic else "free"
    if border not in BORDERS:
        raise InputError(f"border must be one of {BORDERS}, got {border!r}")
    if (border == "periodic") != periodic:
        raise InputError("border='periodic' goes with a box, and a box with border='periodic'"
                         f" (got border={border!r}, box={'given' if periodic else 'None'})")
    return border


def _as_ids(ids, n, name="cell_ids"):
    if ids is None:
        return _readonly(np.arange(n, dtype=np.int64))
    a = np.asarray(ids)
    if a.shape != (n,) or not np.issubdtype(a.dtype, np.integer):
        raise InputError(f"{name} must be {n} integers, got shape {a.shape} dtype {a.dtype}")
    if a.dtype == np.uint64 and n and int(a.max()) > validate.INT64_MAX:
        raise InputError(f"{name} must fit in int64, got {int(a.max())}")
    a = a.astype(np.int64)
    order = np.argsort(a, kind="stable")
    same = np.flatnonzero(a[order][1:] == a[order][:-1])
    if same.size:
        i, j = sorted((int(order[same[0]]), int(order[same[0] + 1])))
        raise InputError(f"{name} must be distinct, but entries {i} and {j} are both {int(a[i])}")
    return _readonly(a)


def _as_types(types, n_cells):
    a = np.asarray(types)
    if a.shape != (n_cells,) or not np.issubdtype(a.dtype, np.integer):
        raise InputError(f"cell_types must be {n_cells} integers, got shape {a.shape} dtype {a.dtype}")
    if a.dtype == np.uint64 and n_cells and int(a.max()) > validate.INT64_MAX:
        raise InputError(f"cell_types must fit in int64, got {int(a.max())}")
    a = a.astype(np.int64)
    negative = np.flatnonzero(a < 0)
    if negative.size:  # a label indexes per-type tables: -1 would silently take the last type's values
        c = int(negative[0])
        raise InputError(f"cell_types of cell {c} is {int(a[c])}; types are labels 0, 1, 2, ... (>= 0)")
    return _readonly(a)


VelocityField = Callable[[np.ndarray, float], np.ndarray]
