"""Layer 3, geometry: the right-hand side of the dynamics of a tissue of each geometry
(:mod:`vmenv.geometry.planar`, :mod:`vmenv.geometry.sphere`) behind one interface,
:class:`vmenv.geometry.base.Geometry`, whose declared capabilities the drivers ask.

May import: ``vmenv.tissue``, ``vmenv.kernels``, ``vmenv.errors``.
"""

from .base import DynamicsBase, Geometry, zpg_target_areas
from .planar import Dynamics
from .sphere import SphereDynamics

__all__ = ["Geometry", "DynamicsBase", "Dynamics", "SphereDynamics", "zpg_target_areas"]
