"""Layer 4: observables of a tissue, each declaring whether it is gauge invariant.

Gauge (paper, section "Gauge pressure"): the transformation ``A0c -> A0c + dP/K_Ac`` leaves
every bulk force unchanged and shifts every pressure by ``dP``.  An observable is *gauge
invariant* when it does not change under it; ``GAUGE_INVARIANT`` records the declaration
of each function here and the tests check every entry by re-gauging.
"""

from __future__ import annotations

import numpy as np

from ..kernels import mesh as km
from ..tissue.tissue import Tissue
from .energy import energy as _energy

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


def _in(t: Tissue, gauge) -> Tissue:
    if isinstance(gauge, str) and gauge == "raw":
        return t
    from .gauge import in_gauge

    return in_gauge(t, gauge)


@_declare(False)
def pressure(t: Tissue, gauge="raw") -> np.ndarray:
    """Cell pressures P_c = -K_Ac (A_c - A0c) (gauge dependent: shifts by dP), in the chosen
    gauge: "raw" (the target areas as given), "zpg" (the relative pressure) or a gauge
    pressure P_g (:func:`vmenv.gauge.in_gauge`).  ``vmenv.gauge.pressure`` is this function."""
    t = _in(t, gauge)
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
def stress_tensor(t: Tissue, gauge="raw") -> np.ndarray:
    """Cell stress tensors sigma_c = -P_c I + 1/(2A_c) sum_k T_k l_k (x) l_k / l_k, shape
    (Nc, 2, 2), with P_c in the chosen gauge (as in :func:`pressure`).

    Gauge dependent through P_c.  In the ZPG ``P_c`` is the relative pressure ``dP_c``
    (paper: "replacing P_c by dP_c is equivalent to fixing the stress tensor at the ZPG"),
    which makes the result gauge invariant; with a number, the pressures of the fixed gauge
    ``P_g`` are used.  ``vmenv.gauge.stress_tensor`` is this function.
    """
    return stress_in_gauge(t, pressure(t, gauge))


def stress_in_gauge(t: Tissue, pressures) -> np.ndarray:
    """Cell stress tensors with the given cell pressures in the isotropic part."""
    topo = t.topology
    ev, area, _, _ = t.geometry()
    return km.cell_stress_tensors(topo.ptr, topo.he_edge, topo.he_sign, ev, area,
                                  np.asarray(pressures, dtype=np.float64), tension(t))


@_declare(False)
def tissue_stress(t: Tissue, gauge="raw") -> np.ndarray:
    """Area-weighted mean of the cell stress tensors in a gauge, shape (2, 2)
    (``vmenv.gauge.tissue_stress`` is this function)."""
    a = t.areas()
    return np.einsum("c,cij->ij", a, stress_tensor(t, gauge)) / a.sum()


@_declare(True)
def cell_shape_index(t: Tissue) -> np.ndarray:
    """q_c = L_c / sqrt(A_c) per cell."""
    _, a, p, _ = t.geometry()
    return p / np.sqrt(a)


@_declare(True)
def shape_index(t: Tissue) -> float:
    """Geometric shape index q = <L_c / sqrt(A_c)> (gauge invariant)."""
    return float(np.mean(cell_shape_index(t)))


# the total energy has one home, vmenv.physics.energy (vmenv.energy); it is not gauge
# invariant: the transformation changes E by a function of the total area, which is constant
# in a periodic box, so forces are unchanged but E is not
energy = _declare(False)(_energy)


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


# -- target shape indices (paper, section "Fixing the gauge pressure" and conclusions) -------

def _sqrt_target_areas(t: Tissue) -> np.ndarray:
    a0 = t.A0
    bad = np.flatnonzero(a0 <= 0)
    if bad.size:
        c = int(bad[0])
        raise ValueError(f"target shape index needs A0 > 0, but cell {c} has A0 = {a0[c]:.6g} "
                         "(in this gauge); move to another gauge with vmenv.gauge.regauge")
    return np.sqrt(a0)


@_declare(False)
def p0(t: Tissue) -> np.ndarray:
    """Target shape index p0_c = L0c / sqrt(A0c) per cell (eq. shapeindex), shape (Nc,).

    Gauge dependent: with A0 = A_total/(4 Nc) instead of A_total/Nc the rigidity transition
    moves from p0* = 3.81 to 7.62 although the dynamics is the same.
    """
    return t.L0 / _sqrt_target_areas(t)


@_declare(False)
def p0_I(t: Tissue) -> float:
    """p0_I = <L0c / sqrt(A0c)> (Arzash et al.'s first candidate; gauge dependent)."""
    return float(np.mean(p0(t)))


@_declare(True)
def p0_II(t: Tissue) -> float:
    """p0_II = <L0c> / sqrt(<A_c>): a mixed quantity (parameters and geometry), gauge
    invariant because it does not involve the target areas."""
    return float(np.mean(t.L0) / np.sqrt(np.mean(t.areas())))


@_declare(False)
def p0_III(t: Tissue) -> float:
    """p0_III = <L0c> / sqrt(<A0c>) (equals p0_II only when <A0c> = <A_c>; gauge dependent)."""
    m = float(np.mean(t.A0))
    if not m > 0:
        raise ValueError(f"p0_III needs <A0c> > 0, got {m:.6g} in this gauge")
    return float(np.mean(t.L0) / np.sqrt(m))


@_declare(True)
def zpg_pressure_stress(t: Tissue) -> np.ndarray:
    """Cell stress tensors in the zero-average-pressure gauge (P_c replaced by dP_c), shape
    (Nc, 2, 2); gauge invariant.  Same as ``vmenv.gauge.stress_tensor(t, "zpg")``."""
    return stress_in_gauge(t, relative_pressure(t))


@_declare(True)
def zpg_tissue_stress(t: Tissue) -> np.ndarray:
    """Area-weighted mean cell stress in the zero-average-pressure gauge, shape (2, 2)."""
    a = t.areas()
    return np.einsum("c,cij->ij", a, zpg_pressure_stress(t)) / a.sum()


@_declare(True)
def zpg_energy(t: Tissue) -> float:
    """Energy with the target areas of the zero-average-pressure gauge at this configuration.

    :func:`energy` changes under the gauge transformation; this one does not, because the
    ZPG targets are the same whatever gauge the tissue starts in.  For a homogeneous
    periodic tissue it is the usual residual energy with A0 = A_total/Nc.
    """
    from .energy import energy as _energy
    from ..geometry.base import zpg_target_areas

    return _energy(t.replace(A0=zpg_target_areas(t.K_A, t.A0, t.areas())))
