"""Layer 3: the planar geometry: the right-hand side of a (flat, periodic or bordered)
:class:`vmenv.tissue.Tissue`'s dynamics.

``forces(verts)`` is the force field that drives the overdamped dynamics ``dr/dt = F/gamma``:
``-dE/dr`` on free vertices, and ``gamma * v_B`` on border vertices of a fixed (v_B = 0) or
driven tissue (paper, section "Finite tissues"); ``raw_forces`` is the plain ``-dE/dr``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..errors import InputError
from ..kernels import mesh as km
from ..tissue import surgery
from ..tissue.tissue import Tissue, register_geometry
from .base import DynamicsBase


class Dynamics(DynamicsBase):
    """The right-hand side of one tissue's ODE, with its arrays unpacked and scratch space
    allocated once.

    Only the pieces the tissue needs are evaluated: no line-tension term unless a border edge
    carries tension, no border handling in a periodic tissue.  After every evaluation
    ``n_flagged`` counts cells that are invalid or need the full self-intersection test
    (:meth:`bad_cells`), so validating a state costs nothing extra on top of its forces.
    """

    name = "planar"
    has_hessian = True
    supports_compiled_loop = True
    supports_t1 = True

    def __init__(self, tissue: Tissue, *, zpg=False):
        super().__init__(tissue, zpg=zpg)
        topo = self.topo
        self.edges = topo.edges
        self.edge_cells = topo.edge_cells
        self.ptr = topo.ptr
        self.he_edge = topo.he_edge
        self.he_sign = topo.he_sign
        self.shifts = tissue.edge_shifts
        self.box = tissue.box_lengths
        self.periodic = tissue.periodic
        self.use_ext = tissue.has_line_tension
        self.ext = np.zeros(topo.edges.shape[0])
        if self.use_ext:
            np.add.at(self.ext, topo.border_edge_ids, tissue.line_tension)
        self.border = tissue.border
        # border segments (none in a periodic tissue) and their cells: the outline must stay simple
        self.border_seg = np.array(topo.border_segments if not self.periodic else np.zeros((0, 2)), dtype=np.int64)
        self.border_seg_cells = np.array(topo.he_cell[topo.twin < 0], dtype=np.int64)
        self.last_verts = None  # the state last evaluated (bad_cells tests its border)
        self.constrained = topo.border_vertices if tissue.border in ("fixed", "driven") else None
        self.velocity_field = tissue.border_velocity

    def update_geometry(self, verts):
        self.last_verts = verts
        # as a read-only view, the type Tissue.geometry passes: one compiled geometry pass, not two
        ro = np.asarray(verts).view()
        ro.setflags(write=False)
        self.n_flagged = km.geometry(ro, self.edges, self.shifts, self.ptr, self.he_edge, self.he_sign,
                                     self.ev, self.area, self.perim, self.flags)
        return self.n_flagged

    def bad_cells(self, check_simple=True):
        """Invalid (non-finite, clockwise or degenerate) cells at the state last evaluated,
        and, with check_simple, self-intersecting ones and the two cells of the first pair of
        border edges that cross (a border folded onto itself; the compiled loops test the same)."""
        if self.n_flagged == 0:
            bad = np.zeros(0, dtype=np.int64)
        elif not check_simple:
            bad = np.flatnonzero(self.flags == km.INVALID)
        else:
            bad = km.bad_cells(self.ptr, self.he_edge, self.he_sign, self.ev, self.flags)
        if check_simple and bad.size == 0 and self.border_seg.shape[0] and self.last_verts is not None:
            k, m = km.border_crossing(self.last_verts, self.border_seg)
            if k >= 0:
                bad = np.unique(self.border_seg_cells[[k, m]])
        return bad

    def raw_forces(self, verts, out=None):
        """-dE/dr at verts."""
        if out is None:
            out = np.empty_like(verts)
        self.last_verts = verts
        self.n_flagged = km.evaluate(verts, self.edges, self.shifts, self.edge_cells, self.ptr, self.he_edge,
                                     self.he_sign, self.ka, self.a0, self.kl, self.l0, self.ext, self.use_ext,
                                     self.zpg, self.ev, self.area, self.perim, self.flags, self.hp, self.tc, out)
        self.n_evals += 1
        return out

    def kernel_tables(self):
        """(mesh, params, scratch): the tuples of arrays the compiled stepper
        (:mod:`vmenv.kernels.stepper`) evaluates this dynamics with, scratch shared with self."""
        mesh = (self.edges, self.shifts, self.edge_cells, self.ptr, self.he_edge, self.he_sign)
        params = (self.ka, self.a0, self.kl, self.l0, self.ext, bool(self.use_ext), bool(self.zpg))
        scratch = (self.ev, self.area, self.perim, self.flags, self.hp, self.tc)
        return mesh, params, scratch

    def border_velocity(self, verts, time):
        b = self.constrained
        if self.border == "fixed":
            return np.zeros((b.size, 2))
        field = self.velocity_field
        v = np.asarray(field(verts[b], time) if callable(field) else field, dtype=np.float64)
        if v.shape != (b.size, 2):
            raise InputError(f"border_velocity returned shape {v.shape}; expected ({b.size}, 2)")
        if not np.all(np.isfinite(v)):
            raise InputError(f"border_velocity returned a non-finite value at time {time}")
        return v

    def forces(self, verts, time=0.0, out=None):
        out = self.raw_forces(verts, out)
        if self.constrained is not None and self.constrained.size:
            out[self.constrained] = self.gamma * self.border_velocity(verts, time)
        return out

    def energy(self, verts):
        self.update_geometry(verts)
        return km.energy_from(self.area, self.perim, self.ka, self.target_areas(), self.kl, self.l0, self.ev,
                              self.ext, self.use_ext)

    def apply_t1(self, verts, edge_ids, new_length, time):
        """T1s on the candidate edges; returns (verts, new Dynamics or None, events)."""
        return self.apply_events(verts, edge_ids, (), new_length, time)

    def apply_events(self, verts, edge_ids, triangles, new_length, time, folds=(), pinches=(), t3s=()):
        """T2s of the candidate triangles, then T1s (bulk and border, :mod:`vmenv.tissue.surgery`)
        on the candidate edges, then folds (cell, entry) of spikes and cuts (cell, vertex entry,
        edge entry) of pinched cells and border T3s (vertex, border segment), no two events touching
        the same cell; returns (verts, new Dynamics or None if nothing changed, events with cells
        named by their ids)."""
        topo = self.topo
        border = set(topo.border_vertices.tolist())
        busy, plans = set(), []
        geo = (verts, topo, self.box, self.periodic)
        wanted = [(surgery.plan_t2, (int(c), time)) for c in triangles] + \
            [(surgery.plan_t1, (int(e), border, new_length, time)) for e in edge_ids] + \
            [(surgery.plan_fold, (int(c), int(k), time)) for c, k in folds] + \
            [(surgery.plan_pinch, (int(c), int(k), int(m), time)) for c, k, m in pinches] + \
            [(surgery.plan_t3, (int(v), int(s_), time)) for v, s_ in t3s]
        for plan_of, where in wanted:
            plan = plan_of(*geo, *where)
            if plan is None:
                continue
            touched = set(plan.lists) | set(plan.removed)
            if not touched & busy:  # events on disjoint cells also move disjoint vertices
                busy.update(touched)
                plans.append(plan)
        if not plans:
            return verts, None, []
        new_verts, new_topo, keep = surgery.rebuild(verts, topo, plans)
        t = self.tissue
        inherit = {}
        for p in plans:
            inherit.update(p.inherit)
        lt = surgery.border_line_tension(topo, new_topo, t.line_tension, keep)
        bv = surgery.border_velocity_rows(topo, new_topo, t.border_velocity, inherit)
        new_tissue = t.after_surgery(new_topo, new_verts, keep, lt, bv)
        return new_verts, Dynamics(new_tissue, zpg=self.zpg), [_named(p.event, t.cell_ids) for p in plans]

    def tissue_with(self, verts):
        """The tissue with the vertices verts (this topology), target areas as used by the
        dynamics, without the vertices T2s left unused."""
        return super().tissue_with(verts).compacted()


def _named(event, ids):
    """The event with its cells named by their persistent ids (-1, no cell, stays -1)."""
    def name(cs):
        return tuple(int(ids[c]) if c >= 0 else -1 for c in cs)

    if isinstance(event, surgery.T2Event):
        return replace(event, cell=int(ids[event.cell]), neighbours=name(event.neighbours))
    return replace(event, lost=name(event.lost), gained=name(event.gained))


register_geometry(Tissue, Dynamics)
