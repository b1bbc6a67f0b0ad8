"""Layer 4: the gauge pressure and the symmetry A0c -> A0c + P0/K_Ac (paper, section
"Managing the degeneracy").

``P_g = <K_Ac A0c>`` is invisible to the dynamics of periodic, fixed and driven tissues:
every function here changes target areas only along the gauge orbit, so positions,
areas, perimeters, forces and relative pressures are unchanged while ``P_c``, the stress
tensor and ``p0 = L0/sqrt(A0)`` shift.
"""

from __future__ import annotations

import numpy as np

from ..geometry.base import zpg_target_areas
from ..tissue.tissue import Tissue


def gauge_pressure(t: Tissue) -> float:
    """P_g = <K_Ac A0c> (paper eq. gaugepressure)."""
    return float(np.mean(t.K_A * t.A0))


def transform(t: Tissue, P0: float) -> Tissue:
    """The symmetry transformation A0c -> A0c + P0 / K_Ac (eq. vm_simetryHeterogeneous)."""
    P0 = float(P0)
    if not np.isfinite(P0):
        raise ValueError(f"P0 must be finite, got {P0}")
    return t.replace(A0=t.A0 + P0 / t.K_A)


def regauge(t: Tissue, P_g: float) -> Tissue:
    """Move to the gauge with gauge pressure P_g (eq. guagePressure_transformation); this is
    also the fixed gauge of eq. targetAreaFGP with P_g^fix = P_g."""
    return transform(t, float(P_g) - gauge_pressure(t))


fixed = regauge


def zpg(t: Tissue) -> Tissue:
    """The zero-average-pressure gauge at this configuration: <P_c> = 0 (eq.
    timeDependentTargetArea applied once)."""
    return t.replace(A0=zpg_target_areas(t.K_A, t.A0, t.areas()))


def zpg_pressure(t: Tissue) -> float:
    """P_g of the zero-average-pressure gauge, <K_Ac A_c>."""
    return float(np.mean(t.K_A * t.areas()))


# -- gauge-aware stress ------------------------------------------------------------------------

def in_gauge(t: Tissue, gauge="raw") -> Tissue:
    """The tissue with its target areas moved to ``gauge``.

    Parameters
    ----------
    gauge : "raw", "zpg" or float
        "raw": the target areas as given; "zpg": the zero-average-pressure gauge at this
        configuration (:func:`zpg`); a number: the fixed gauge with that gauge pressure
        (:func:`regauge`).
    """
    if isinstance(gauge, str):
        if gauge == "raw":
            return t
        if gauge == "zpg":
            return zpg(t)
        raise ValueError(f"gauge must be 'raw', 'zpg' or a gauge pressure P_g (a number), got {gauge!r}")
    if isinstance(gauge, bool) or not np.isscalar(gauge):
        raise ValueError(f"gauge must be 'raw', 'zpg' or a gauge pressure P_g (a number), got {gauge!r}")
    P_g = float(gauge)
    if not np.isfinite(P_g):
        raise ValueError(f"gauge pressure P_g must be finite, got {P_g}")
    return regauge(t, P_g)


def pressure(t: Tissue, gauge="raw") -> np.ndarray:
    """Cell pressures P_c in the chosen gauge ("raw", "zpg" = relative pressure, or P_g)."""
    from .observables import pressure as _pressure

    return _pressure(in_gauge(t, gauge))


def stress_tensor(t: Tissue, gauge="raw") -> np.ndarray:
    """Cell stress tensors sigma_c = -P_c I + 1/(2A_c) sum_k T_k l_k (x) l_k / l_k in a gauge,
    shape (Nc, 2, 2).

    In the ZPG ``P_c`` is the relative pressure ``dP_c`` (paper: "replacing P_c by dP_c is
    equivalent to fixing the stress tensor at the ZPG"), which makes the result gauge
    invariant; with a number, the pressures of the fixed gauge ``P_g`` are used.
    """
    from .observables import stress_in_gauge

    return stress_in_gauge(t, pressure(t, gauge))


def tissue_stress(t: Tissue, gauge="raw") -> np.ndarray:
    """Area-weighted mean of the cell stress tensors in a gauge, shape (2, 2)."""
    a = t.areas()
    return np.einsum("c,cij->ij", a, stress_tensor(t, gauge)) / a.sum()


def zpg_target_history(traj) -> np.ndarray:
    """Target areas of the ZPG at every saved frame of a fixed-target run, shape (n_saved, Nc).

    The symmetry does not change the dynamics, so a run with fixed targets can be moved to
    the ZPG afterwards (paper, after eq. timeDependentTargetArea); for a run made with
    ``gauge="zpg"`` this returns ``traj.A0``.
    """
    if traj.A0 is not None:
        return traj.A0.copy()
    out = np.empty((len(traj.times), traj.tissue.n_cells))
    for k in range(len(traj.times)):
        frame = traj.tissue_at(k)
        out[k] = zpg_target_areas(frame.K_A, frame.A0, frame.areas())
    return out
