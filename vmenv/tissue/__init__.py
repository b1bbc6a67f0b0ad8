"""Layer 2, the tissue: the :class:`Tissue` and :class:`SphereTissue` objects, their
validation, their topology tables (:class:`Topology`), T1 transitions and other surgery
(:mod:`vmenv.tissue.surgery`) and the generators (:mod:`vmenv.tissue.generate`).

May import: ``vmenv.kernels`` and ``vmenv.errors``.  How a tissue moves is not decided here:
``Tissue.dynamics()`` asks the geometry registered for its type (layer 3, ``vmenv.geometry``).
"""

from .tissue import BORDERS, PARAMETERS, AffineFlow, CellTissueBase, Tissue, Topology, build_topology, edge_shifts
from .surgery import T1Event, apply_t1, short_edges


__all__ = ["Tissue", "AffineFlow", "CellTissueBase", "Topology", "build_topology", "edge_shifts",
           "T1Event", "apply_t1", "short_edges", "BORDERS", "PARAMETERS"]
