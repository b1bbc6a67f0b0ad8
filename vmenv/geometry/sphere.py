"""Layer 3: the sphere geometry: the right-hand side of a
:class:`vmenv.tissue.sphere.SphereTissue`'s dynamics (paper, section "Curved tissues")."""

from __future__ import annotations

import numpy as np

from ..kernels import mesh as km
from ..kernels import sphere as ks
from ..tissue.sphere import SphereTissue
from ..tissue.surgery import apply_t1 as _apply_t1_topology
from ..tissue.tissue import register_geometry
from .base import DynamicsBase


class SphereDynamics(DynamicsBase):
    """The right-hand side of a :class:`vmenv.tissue.sphere.SphereTissue`'s ODE: the sphere's
    :class:`vmenv.geometry.base.Geometry` (no Hessian, no compiled loop; T1s on the sphere).

    Every evaluation first puts the positions back on the sphere (``R y/|y|``) and projects
    the forces on the tangent plane there, so the ODE is defined on all of R^3 minus the
    origin, depends on directions only, and conserves ``|y|``; an integrator then drifts off
    the sphere only by its local error, which ``project`` removes after each step.
    """

    name = "sphere"
    constrained = None  # no border
    has_hessian = False
    supports_compiled_loop = False
    supports_t1 = True

    def __init__(self, tissue: SphereTissue, *, zpg=False):
        super().__init__(tissue, zpg=zpg)  # ev column 2: model edge lengths (used for T1 detection)
        self.radius = tissue.radius
        self.planar = tissue.area_method == "planar"
        self.quasi = tissue.pressure_force == "quasi_spherical"
        self.pos = np.empty((tissue.n_vertices, 3))
        self._evaluated = None

    # -- geometry -------------------------------------------------------------------------------
    def project(self, y):
        """y put back on the sphere, R y/|y| (called by the drivers after each step)."""
        out = np.empty_like(y)
        ks.to_sphere(np.ascontiguousarray(y, dtype=np.float64), self.radius, out)
        return out

    def evaluate_geometry_at(self, v):
        t = self.topo
        self.n_flagged = ks.geometry(v, self.radius, t.edges, t.ptr, t.idx, t.he_edge, self.planar, self.ev,
                                     self.area, self.perim, self.flags)
        self._evaluated = v
        return self.n_flagged

    def _to_pos(self, verts):
        ks.to_sphere(np.ascontiguousarray(verts, dtype=np.float64), self.radius, self.pos)
        return self.pos

    def update_geometry(self, verts):
        return self.evaluate_geometry_at(self._to_pos(verts))

    def bad_cells(self, check_simple=True):
        """Invalid (clockwise, degenerate, non-finite) cells at the state last evaluated and,
        with check_simple, self-intersecting ones."""
        if self.n_flagged == 0:
            return np.zeros(0, dtype=np.int64)
        if not check_simple:
            return np.flatnonzero(self.flags == km.INVALID)
        return ks.bad_cells(self._evaluated, self.topo.ptr, self.topo.idx, self.flags)

    # -- forces -----------------------------------------------------------------------------------
    def full_forces(self, v, out=None):
        """Forces at v as given (geometry evaluated at v), before tangent projection."""
        if out is None:
            out = np.empty((v.shape[0], 3))
        t = self.topo
        self.evaluate_geometry_at(v)
        km.cell_stresses(self.ka, self.a0, self.kl, self.l0, self.area, self.perim, self.zpg, self.hp, self.tc)
        if self.quasi:
            ks.edge_forces(v, self.radius, t.edges, t.edge_cells, self.ev, self.hp, self.tc, ks.W_GEODESIC, False, out)
        elif self.planar:
            ks.planar_gradient(v, t.ptr, t.idx, t.edges, t.edge_cells, self.ev, self.hp, self.tc, out)
        else:
            ks.edge_forces(v, self.radius, t.edges, t.edge_cells, self.ev, self.hp, self.tc, ks.W_GIRARD, True, out)
        self.n_evals += 1
        return out

    def raw_forces(self, verts, out=None):
        """Tangential -dE/dr (or quasi-spherical force) at verts put back on the sphere."""
        v = self._to_pos(verts)
        out = self.full_forces(v, out)
        ks.tangent_project(v, out)
        return out

    def forces(self, verts, time=0.0, out=None):
        return self.raw_forces(verts, out)

    def energy_evaluated(self):
        return float(km.energy_from(self.area, self.perim, self.ka, self.target_areas(), self.kl, self.l0, self.ev,
                                    np.zeros(0), False))

    def energy(self, verts):
        self.update_geometry(verts)
        return self.energy_evaluated()

    # -- topology ---------------------------------------------------------------------------------
    def apply_t1(self, verts, edge_ids, new_length, time):
        """T1s on the candidate edges; returns (verts, new SphereDynamics or None, events).

        The cell-list surgery is :func:`vmenv.tissue.surgery.apply_t1`'s (run on placeholder plane
        positions, whose result is discarded); the geometry is done here: each edge is turned
        by 90 degrees in the tangent plane at its midpoint, given length new_length and put
        back on the sphere.
        """
        nv = self.tissue.n_vertices
        placeholder = np.column_stack([np.arange(nv, dtype=np.float64), np.zeros(nv)])
        _, topo, events = _apply_t1_topology(placeholder, self.topo, np.zeros(2), False, edge_ids, 1.0, time)
        if topo is None:
            return verts, None, []
        new_verts = self._to_pos(verts).copy()
        for ev in events:
            i, j = ev.vertices
            _rotate_on_sphere(new_verts, i, j, new_length, self.radius)
        dyn = SphereDynamics(self.tissue.with_topology(topo, new_verts), zpg=self.zpg)
        return new_verts, dyn, events


def _rotate_on_sphere(verts, i, j, new_length, radius):
    """Turn edge (i, j) by 90 degrees about the normal at its midpoint; i goes to the left
    of i->j seen from outside (the side of cell c1, as in the planar rule)."""
    mid = 0.5 * (verts[i] + verts[j])
    n = mid / np.linalg.norm(mid)
    d = verts[j] - verts[i]
    d = d - np.dot(d, n) * n
    u = d / np.linalg.norm(d)
    perp = np.cross(n, u)
    m = radius * n
    a = m + 0.5 * new_length * perp
    b = m - 0.5 * new_length * perp
    verts[i] = radius * a / np.linalg.norm(a)
    verts[j] = radius * b / np.linalg.norm(b)


register_geometry(SphereTissue, SphereDynamics)
