"""The one interface of a tissue's dynamics, whatever its geometry, and what the geometries share.

A driver (``integrate``, ``relax``, the Hessian, the stiff methods) only talks to a
:class:`Geometry` and asks its declared capabilities, never its type:

- ``has_hessian``: :class:`vmenv.physics.hessian.HessianBuilder` can build its Hessian (so the
  stiff methods ``rosenbrock``, ``bdf`` and ``rkc`` can run on it);
- ``supports_compiled_loop``: :meth:`Geometry.kernel_tables` feeds the compiled step loops of
  :mod:`vmenv.kernels.stepper`;
- ``supports_t1``: :meth:`Geometry.apply_t1` does neighbour exchanges.

:meth:`DynamicsBase.require` turns a missing capability into a ``ValueError`` that names what
was asked and the geometry.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from ..errors import InputError


@runtime_checkable
class Geometry(Protocol):
    """The right-hand side of one tissue's ODE (one topology), with scratch allocated once."""

    name: str
    has_hessian: bool
    supports_compiled_loop: bool
    supports_t1: bool
    n_evals: int
    n_flagged: int

    def update_geometry(self, verts) -> int: ...

    def bad_cells(self, check_simple: bool = True) -> np.ndarray: ...

    def raw_forces(self, verts, out=None) -> np.ndarray: ...

    def forces(self, verts, time: float = 0.0, out=None) -> np.ndarray: ...

    def velocity(self, verts, time: float = 0.0, out=None) -> np.ndarray: ...

    def energy(self, verts) -> float: ...

    def target_areas(self, verts=None) -> np.ndarray: ...

    def mean_pressure(self) -> float: ...

    def project(self, y) -> np.ndarray: ...

    def apply_t1(self, verts, edge_ids, new_length, time): ...

    def tissue_with(self, verts): ...


def zpg_target_areas(ka, a0_ini, areas):
    """Paper eq. (timeDependentTargetArea): A0c = A0c_ini + (<K_A A> - <K_A A0_ini>) / K_Ac."""
    return a0_ini + (np.mean(ka * areas) - np.mean(ka * a0_ini)) / ka


class DynamicsBase:
    """What every geometry's dynamics shares: the cell parameters and the cell scratch, the
    gauge of the run (fixed or zero average pressure), and the capability checks."""

    name = "abstract"
    has_hessian = False
    supports_compiled_loop = False
    supports_t1 = False

    def __init__(self, tissue, *, zpg=False):
        topo = tissue.topology
        self.tissue = tissue
        self.topo = topo
        self.ka = tissue.K_A
        self.a0 = tissue.A0
        self.kl = tissue.K_L
        self.l0 = tissue.L0
        self.gamma = tissue.gamma
        self.zpg = zpg
        self.n_evals = 0
        ne, nc = topo.edges.shape[0], topo.n_cells
        self.ev = np.empty((ne, 4))
        self.area = np.empty(nc)
        self.perim = np.empty(nc)
        self.flags = np.empty(nc, dtype=np.int8)
        self.hp = np.empty(nc)
        self.tc = np.empty(nc)
        self.n_flagged = 0

    def require(self, capability: str, what: str):
        """ValueError unless this geometry has ``capability`` (e.g. 'has_hessian')."""
        if not getattr(self, capability):
            raise InputError(f"{what} is not available on a {self.name} tissue "
                             f"({type(self.tissue).__name__}: {capability} is False)")

    def project(self, y):
        """y on the geometry's constraint manifold (the plane has none: y itself)."""
        return y

    def target_areas(self, verts=None):
        """Target areas in use: fixed, or following the zero-average-pressure gauge at the
        state last evaluated (or at verts)."""
        if not self.zpg:
            return self.a0
        if verts is not None:
            self.update_geometry(verts)
        return zpg_target_areas(self.ka, self.a0, self.area)

    def mean_pressure(self):
        """<P_c> at the state last evaluated, in the gauge of the run."""
        return float(np.mean(-self.ka * (self.area - self.target_areas())))

    def velocity(self, verts, time=0.0, out=None):
        out = self.forces(verts, time, out)
        if self.gamma != 1.0:
            out *= 1.0 / self.gamma
        return out

    def tissue_at(self, verts):
        """Deprecated name of :meth:`tissue_with`."""
        from ..errors import warn_deprecated

        warn_deprecated("Dynamics.tissue_at(verts)", "Dynamics.tissue_with(verts)")
        return self.tissue_with(verts)

    def tissue_with(self, verts):
        """The tissue with the vertices verts (this topology), target areas as used by the
        dynamics."""
        v = self.project(verts)
        t = self.tissue.with_topology(self.topo, v)
        if self.zpg:
            self.update_geometry(v)
            t = t.replace(A0=self.target_areas())
        return t
