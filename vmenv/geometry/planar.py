"""Layer 3: the planar geometry: the right-hand side of a (flat, periodic or bordered)
:class:`vmenv.tissue.Tissue`'s dynamics.

``forces(verts)`` is the force field that drives the overdamped dynamics ``dr/dt = F/gamma``:
``-dE/dr`` on free vertices, and ``gamma * v_B`` on border vertices of a fixed (v_B = 0) or
driven tissue (paper, section "Finite tissues"); ``raw_forces`` is the plain ``-dE/dr``.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..kernels import mesh as km
from ..tissue.surgery import apply_t1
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
        self.constrained = topo.border_vertices if tissue.border in ("fixed", "driven") else None
        self.velocity_field = tissue.border_velocity

    def update_geometry(self, verts):
        self.n_flagged = km.geometry(verts, self.edges, self.shifts, self.ptr, self.he_edge, self.he_sign,
                                     self.ev, self.area, self.perim, self.flags)
        return self.n_flagged

    def bad_cells(self, check_simple=True):
        """Invalid (non-finite, clockwise or degenerate) cells at the state last evaluated,
        and, with check_simple, self-intersecting ones."""
        if self.n_flagged == 0:
            return np.zeros(0, dtype=np.int64)
        if not check_simple:
            return np.flatnonzero(self.flags == km.INVALID)
        return km.bad_cells(self.ptr, self.he_edge, self.he_sign, self.ev, self.flags)

    def raw_forces(self, verts, out=None):
        """-dE/dr at verts."""
        if out is None:
            out = np.empty_like(verts)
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
        new_verts, topo, events = apply_t1(verts, self.topo, self.box, self.periodic, edge_ids, new_length, time)
        if topo is None:
            return verts, None, []
        return new_verts, Dynamics(self.tissue.with_topology(topo, new_verts), zpg=self.zpg), events


register_geometry(Tissue, Dynamics)
