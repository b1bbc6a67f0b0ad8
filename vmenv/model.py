"""Layer 2: energy and forces of a tissue, and the right-hand side of its dynamics.

``forces(t)`` is the force field that drives the overdamped dynamics ``dr/dt = F/gamma``:
``-dE/dr`` on free vertices, and ``gamma * v_B`` on border vertices of a fixed (v_B = 0) or
driven tissue (paper, section "Finite tissues").  ``forces(t, constrained=False)`` is the
plain ``-dE/dr`` everywhere.
"""

from __future__ import annotations

import numpy as np

from .kernels import geometry as kg
from .tissue import Tissue


class Dynamics:
    """The right-hand side of one tissue's ODE, with its arrays unpacked once.

    Only the pieces the tissue needs are evaluated: no line-tension pass unless a border edge
    carries tension, no border handling in a periodic tissue.
    """

    def __init__(self, tissue: Tissue, *, zpg=False):
        topo = tissue.topology
        self.tissue = tissue
        self.ptr = topo.ptr
        self.idx = topo.idx
        self.box = tissue._box
        self.periodic = tissue.periodic
        self.ka = tissue.K_A
        self.a0 = tissue.A0
        self.kl = tissue.K_L
        self.l0 = tissue.L0
        self.gamma = tissue.gamma
        self.segments = topo.border_segments
        self.line_tension = tissue.line_tension
        self.use_line_tension = tissue.has_line_tension
        self.border = tissue.border
        self.constrained = topo.border_vertices if tissue.border in ("fixed", "driven") else None
        self.velocity_field = tissue.border_velocity
        self.zpg = zpg
        self.n_evals = 0

    def target_areas(self, verts):
        """Target areas in use: fixed, or following the zero-average-pressure gauge."""
        if not self.zpg:
            return self.a0
        areas, _ = kg.areas_perimeters(verts, self.ptr, self.idx, self.box, self.periodic)
        return zpg_target_areas(self.ka, self.a0, areas)

    def raw_forces(self, verts, out=None):
        """-dE/dr at verts."""
        if out is None:
            out = np.zeros_like(verts)
        else:
            out.fill(0.0)
        kg.add_cell_forces(verts, self.ptr, self.idx, self.box, self.periodic, self.ka,
                           self.target_areas(verts), self.kl, self.l0, out)
        if self.use_line_tension:
            kg.add_line_tension_forces(verts, self.segments, self.line_tension, self.box, self.periodic, out)
        self.n_evals += 1
        return out

    def border_velocity(self, verts, time):
        b = self.constrained
        if self.border == "fixed":
            return np.zeros((b.size, 2))
        field = self.velocity_field
        v = np.asarray(field(verts[b], time) if callable(field) else field, dtype=np.float64)
        if v.shape != (b.size, 2):
            raise ValueError(f"border_velocity returned shape {v.shape}; expected ({b.size}, 2)")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"border_velocity returned a non-finite value at time {time}")
        return v

    def forces(self, verts, time=0.0, out=None):
        out = self.raw_forces(verts, out)
        if self.constrained is not None and self.constrained.size:
            out[self.constrained] = self.gamma * self.border_velocity(verts, time)
        return out

    def velocity(self, verts, time=0.0, out=None):
        out = self.forces(verts, time, out)
        if self.gamma != 1.0:
            out *= 1.0 / self.gamma
        return out

    def energy(self, verts):
        e = kg.energy(verts, self.ptr, self.idx, self.box, self.periodic, self.ka,
                      self.target_areas(verts), self.kl, self.l0)
        if self.use_line_tension:
            e += kg.line_tension_energy(verts, self.segments, self.line_tension, self.box, self.periodic)
        return e


def zpg_target_areas(ka, a0_ini, areas):
    """Paper eq. (timeDependentTargetArea): A0c = A0c_ini + (<K_A A> - <K_A A0_ini>) / K_Ac."""
    return a0_ini + (np.mean(ka * areas) - np.mean(ka * a0_ini)) / ka


def energy(t: Tissue) -> float:
    """Total energy: sum_c K_A/2 (A-A0)^2 + K_L/2 (L-L0)^2, plus border line tension."""
    return float(Dynamics(t).energy(t.vertices))


def forces(t: Tissue, *, time: float = 0.0, constrained: bool = True) -> np.ndarray:
    """Forces on the vertices, shape (Nv, 2).

    constrained=True (default): the force field of the dynamics, -dE/dr on free vertices and
    gamma * v_B(r, time) on fixed or driven border vertices.  constrained=False: -dE/dr.
    """
    d = Dynamics(t)
    return d.forces(t.vertices, time) if constrained else d.raw_forces(t.vertices)
