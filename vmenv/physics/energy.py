"""Layer 4: the energy of a tissue and the forces on its vertices, for any geometry
(through the tissue's dynamics, :mod:`vmenv.geometry`)."""

from __future__ import annotations

import numpy as np


def energy(t) -> float:
    """Total energy: sum_c K_A/2 (A-A0)^2 + K_L/2 (L-L0)^2, plus border line tension."""
    return float(t.dynamics().energy(t.vertices))


def forces(t, *, time: float = 0.0, constrained: bool = True, **options) -> np.ndarray:
    """Forces on the vertices, shape (Nv, 2) (or (Nv, 3) for a tissue on a sphere).

    constrained=True (default): the force field of the dynamics, -dE/dr on free vertices and
    gamma * v_B(r, time) on fixed or driven border vertices.  constrained=False: -dE/dr.
    Other keyword options are passed to the tissue's own force model (e.g. ``tangent=`` for
    a SphereTissue).
    """
    if options:
        return t.forces(time=time, constrained=constrained, **options)
    d = t.dynamics()
    return d.forces(t.vertices, time) if constrained else d.raw_forces(t.vertices)
