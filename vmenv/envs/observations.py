"""The observation vector of the tissue environments: gauge-invariant statistics only.

Units: lengths in units of the model's length (mean cell area is 1 in the default scenes),
pressures and stresses in units of K_A x area (the model's pressure unit), time in units
of gamma / (K_A area).  Every entry is invariant under the gauge transformation
``A0c -> A0c + dP / K_Ac``: no P_c, no sigma_c with P_c, no p0 = L0 / sqrt(A0).

=====  ==============  =====================================================  ==========  =========  =====
group  name            meaning                                                unit        bounds     scale
=====  ==============  =====================================================  ==========  =========  =====
shape  q_mean          mean cell shape index <L_c / sqrt(A_c)>                 1           [0, inf)   0.05
shape  q_std           spread (std) of L_c / sqrt(A_c)                        1           [0, inf)   0.05
area   area_cv         std(A_c) / <A_c>                                       1           [0, inf)   0.05
press  dP_q05 .. q95   5/25/50/75/95 % quantiles of dP_c = P_c - <P_c>        K_A A       (-inf,inf) 0.05
stress sigma_xx/yy/xy  area-weighted tissue stress with dP_c in place of P_c  K_A A       (-inf,inf) 0.05
elong  elongation      mean cell elongation (l1 - l2)/(l1 + l2) of the shape  1           [0, 1]     0.05
                       tensor sum_k l_k (x) l_k / l_k
neigh  sides_le4 ..    fraction of cells with <= 4, 5, 6, 7, >= 8 sides       1           [0, 1]     0.1
       sides_ge8
t1     t1_rate         T1 transitions per cell per unit time in the last step 1/time      [0, inf)   0.1
groups dP_group_g      mean dP_c over the cells of group g (one per group)    K_A A       (-inf,inf) 0.05
=====  ==============  =====================================================  ==========  =========  =====

The vector holds the groups listed in ``Scene.observables`` (plus those a task adds), in the
order of this table.  ``scale`` is the typical size of a meaningful difference, used by the
matching task to make entries comparable.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from ..kernels import batch as kb

INF = np.inf
# group -> list of (name, stats index, low, high, scale)
_TABLE = {
    "shape": [("q_mean", kb.Q_MEAN, 0.0, INF, 0.05), ("q_std", kb.Q_STD, 0.0, INF, 0.05)],
    "area": [("area_cv", kb.AREA_CV, 0.0, INF, 0.05)],
    "pressure": [(f"dP_q{int(q * 100):02d}", kb.DP_Q + k, -INF, INF, 0.05) for k, q in enumerate(kb.QUANTILES)],
    "stress": [("sigma_xx", kb.SIGMA_XX, -INF, INF, 0.05), ("sigma_yy", kb.SIGMA_YY, -INF, INF, 0.05),
               ("sigma_xy", kb.SIGMA_XY, -INF, INF, 0.05)],
    "elongation": [("elongation", kb.ELONGATION, 0.0, 1.0, 0.05)],
    "neighbours": [(n, kb.SIDES + k, 0.0, 1.0, 0.1)
                   for k, n in enumerate(("sides_le4", "sides_5", "sides_6", "sides_7", "sides_ge8"))],
    "t1": [("t1_rate", kb.T1_RATE, 0.0, INF, 0.1)],
}
ORDER = ("shape", "area", "pressure", "stress", "elongation", "neighbours", "t1", "groups")
F32_MAX = float(np.finfo(np.float32).max)


class ObservationLayout:
    """Which statistics form the observation vector, with names, bounds and scales."""

    def __init__(self, groups, n_groups):
        rows = []
        for g in ORDER:
            if g not in groups:
                continue
            if g == "groups":
                rows += [(f"dP_group_{k}", kb.GROUP_DP + k, -INF, INF, 0.05) for k in range(n_groups)]
            else:
                rows += _TABLE[g]
        self.groups = tuple(g for g in ORDER if g in groups)
        self.names = [r[0] for r in rows]
        self.index = np.array([r[1] for r in rows], dtype=np.int64)
        self.low = np.array([r[2] for r in rows], dtype=np.float32)
        self.high = np.array([r[3] for r in rows], dtype=np.float32)
        self.scale = np.array([r[4] for r in rows], dtype=np.float64)
        self.n_stats = kb.N_BASE_STATS + n_groups
        self._lo32 = self._hi32 = None

    def __len__(self):
        return self.index.size

    def space(self) -> spaces.Box:
        return spaces.Box(self.low, self.high, dtype=np.float32)

    def select(self, stats):
        """float64 stats (..., n_stats) -> the observation entries, float64."""
        return stats[..., self.index]

    def to_float32(self, values):
        """The Gymnasium boundary: a fresh float32 array, clipped into the declared bounds."""
        if self._lo32 is None:  # bounds as float64 arrays, once (np.clip's Python path is slow)
            self._lo32 = np.maximum(self.low, -F32_MAX).astype(np.float64)
            self._hi32 = np.minimum(self.high, F32_MAX).astype(np.float64)
        return np.minimum(np.maximum(values, self._lo32), self._hi32).astype(np.float32)


def cell_features(tissue):
    """Per-cell invariant features (Nc, 5): q_c, A_c / <A>, dP_c, elongation_c, sides."""
    from ..physics import observables as obs

    a = tissue.areas()
    return np.stack([obs.cell_shape_index(tissue), a / a.mean(), obs.relative_pressure(tissue),
                     obs.elongation(tissue), obs.neighbour_counts(tissue).astype(np.float64)], axis=1)


CELL_FEATURES = ("q", "area_rel", "dP", "elongation", "sides")
