"""Layer 2: the gauge pressure and the symmetry A0c -> A0c + P0/K_Ac (paper, section
"Managing the degeneracy").

``P_g = <K_Ac A0c>`` is invisible to the dynamics of periodic, fixed and driven tissues:
every function here changes target areas only along the gauge orbit, so positions,
areas, perimeters, forces and relative pressures are unchanged while ``P_c``, the stress
tensor and ``p0 = L0/sqrt(A0)`` shift.
"""

from __future__ import annotations

import numpy as np

from .model import zpg_target_areas
from .tissue import Tissue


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
