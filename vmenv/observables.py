"""Layer 2: observables of a tissue, each declaring whether it is gauge invariant.

Gauge (paper, section "Gauge pressure"): the transformation ``A0c -> A0c + P0/K_Ac`` leaves
every bulk force unchanged and shifts every pressure by ``P0``.  An observable is *gauge
invariant* when it does not change under it; ``GAUGE_INVARIANT`` records the declaration
of each function here and the tests check every entry by re-gauging.
"""

from __future__ import annotations

import numpy as np

from .kernels import mesh as km
from .tissue import Tissue

GAUGE_INVARIANT: dict[str, bool] = {}


def _declare(invariant: bool):
    def mark(fn):
        GAUGE_INVARIANT[fn.__name__] = invariant
        fn.gauge_invariant = invariant
        return fn

    return mark


@_declare(True)
def areas(t: Tissue) -> np.ndarray:
    """Cell areas A_c, shape (Nc,)."""
    return t.areas()


@_declare(True)
def perimeters(t: Tissue) -> np.ndarray:
    """Cell perimeters L_c, shape (Nc,)."""
    return t.perimeters()


@_declare(False)
def pressure(t: Tissue) -> np.ndarray:
    """Cell pressures P_c = -K_Ac (A_c - A0c) (gauge dependent: shifts by P0)."""
    return -t.K_A * (t.areas() - t.A0)


@_declare(True)
def relative_pressure(t: Tissue) -> np.ndarray:
    """dP_c = P_c - <P_c>, invariant under the gauge transformation."""
    p = pressure(t)
    return p - p.mean()


@_declare(True)
def edge_lengths(t: Tissue) -> np.ndarray:
    """Length of each edge (order of ``t.edges``)."""
    return t.geometry()[0][:, 2].copy()


@_declare(True)
def tension(t: Tissue) -> np.ndarray:
    """Edge tensions T_k = dE/dl_k = sum over the edge's cells of K_Lc (L_c - L0c), plus the
    external line tension on border edges (order of ``t.edges``)."""
    topo = t.topology
    cell_t = t.K_L * (t.perimeters() - t.L0)
    ec = topo.edge_cells
    ten = cell_t[ec[:, 0]] + np.where(ec[:, 1] >= 0, cell_t[np.maximum(ec[:, 1], 0)], 0.0)
    if t.has_line_tension:
        ten = ten.copy()
        np.add.at(ten, topo.border_edge_ids, t.line_tension)
    return ten


@_declare(False)
def stress_tensor(t: Tissue) -> np.ndarray:
    """Cell stress tensors sigma_c = -P_c I + 1/(2A_c) sum_k T_k l_k (x) l_k / l_k, shape (Nc, 2, 2).

    Gauge dependent through P_c; see :func:`vmenv.gauge.stress_tensor` for a chosen gauge.
    """
    return stress_in_gauge(t, pressure(t))


def stress_in_gauge(t: Tissue, pressures) -> np.ndarray:
    """Cell stress tensors with the given cell pressures in the isotropic part."""
    topo = t.topology
    ev, area, _, _ = t.geometry()
    return km.cell_stress_tensors(topo.ptr, topo.he_edge, topo.he_sign, ev, area,
                                  np.asarray(pressures, dtype=np.float64), tension(t))


@_declare(False)
def tissue_stress(t: Tissue) -> np.ndarray:
    """Area-weighted mean of the cell stress tensors, shape (2, 2)."""
    a = t.areas()
    return np.einsum("c,cij->ij", a, stress_tensor(t)) / a.sum()


@_declare(True)
def cell_shape_index(t: Tissue) -> np.ndarray:
    """q_c = L_c / sqrt(A_c) per cell."""
    _, a, p, _ = t.geometry()
    return p / np.sqrt(a)


@_declare(True)
def shape_index(t: Tissue) -> float:
    """Geometric shape index q = <L_c / sqrt(A_c)> (gauge invariant)."""
    return float(np.mean(cell_shape_index(t)))


@_declare(False)
def energy(t: Tissue) -> float:
    """Total energy.  Not gauge invariant: the transformation changes E by a function of the
    total area, which is constant in a periodic box, so forces are unchanged but E is not."""
    from .model import energy as _energy

    return _energy(t)


@_declare(True)
def neighbour_counts(t: Tissue) -> np.ndarray:
    """Number of sides of each cell."""
    return np.diff(t.topology.ptr)


@_declare(True)
def elongation(t: Tissue) -> np.ndarray:
    """Cell elongation from the shape tensor: (l1 - l2)/(l1 + l2) of the eigenvalues of
    sum_k l_k (x) l_k / l_k (a dimensionless measure in [0, 1)), shape (Nc,)."""
    topo = t.topology
    ev = t.geometry()[0]
    d = ev[topo.he_edge, :2]
    ln = ev[topo.he_edge, 2]
    g = np.zeros((t.n_cells, 3))
    np.add.at(g, topo.he_cell, np.stack([d[:, 0] ** 2 / ln, d[:, 0] * d[:, 1] / ln, d[:, 1] ** 2 / ln], 1))
    tr = g[:, 0] + g[:, 2]
    dev = np.sqrt((g[:, 0] - g[:, 2]) ** 2 + 4 * g[:, 1] ** 2)
    return dev / tr
