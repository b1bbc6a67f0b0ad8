"""The observation vector of the tissue environments: gauge-invariant statistics only,
scaled to order 1 and bounded.

Every entry is a statistic ``x`` of the tissue (or of the episode's goal), observed as
``clip((x - offset) / scale, low, high)`` (float32).  Units of ``x``: lengths in units of the
model's length (mean cell area is 1 in the default scenes), pressures and stresses in units
of K_A x area (the model's pressure unit), time in units of gamma / (K_A area).  Every entry
is invariant under the gauge transformation ``A0c -> A0c + dP / K_Ac``: no P_c, no sigma_c
with P_c, no p0 = L0 / sqrt(A0).

==============  =====================================================  =====  ======  =====  ============
name            meaning (x)                                            unit   offset  scale  bounds (obs)
==============  =====================================================  =====  ======  =====  ============
q_mean          mean cell shape index <L_c / sqrt(A_c)>                1      3.81    0.1    [-10, 10]
q_std           spread (std) of L_c / sqrt(A_c)                        1      0       0.1    [0, 10]
area_cv         std(A_c) / <A_c>                                       1      0       0.1    [0, 10]
dP_q05 .. q95   5/25/50/75/95 % quantiles of dP_c = P_c - <P_c>        K_A A  0       0.1    [-10, 10]
sigma_xx/yy/xy  area-weighted tissue stress with dP_c in place of P_c  K_A A  0       0.1    [-10, 10]
elongation      mean cell elongation (l1 - l2)/(l1 + l2) of the shape  1      0       0.1    [0, 10]
                tensor sum_k l_k (x) l_k / l_k
sides_le4 ..    fraction of cells with <= 4, 5, 6, 7, >= 8 sides       1      0       1      [0, 1]
sides_ge8
t1_rate         T1 transitions per cell per unit time in the last step 1/time 0       0.1    [0, 10]
dP_group_g      mean dP_c over the cells of group g (one per group)    K_A A  0       0.1    [-10, 10]
goal_*          the episode's goal, scaled as the entry it targets     --     --      --     --
==============  =====================================================  =====  ======  =====  ============

The vector holds the groups listed in ``Scene.observables`` (plus those a task adds), in the
order of this table, then the task's goal entries.  :func:`rows_table` prints one row per
index of a given environment (the docs' table).  ``match_scale`` (not a transform) is the
typical size of a meaningful difference, used by the matching task to make entries
comparable.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from . import step_kernel as sk

# name, stats index, meaning, unit, offset, scale, low, high, match_scale
_M = 10.0
_TABLE = {
    "shape": [("q_mean", sk.Q_MEAN, "mean cell shape index <L_c/sqrt(A_c)>", "1", 3.81, 0.1, -_M, _M, 0.05),
              ("q_std", sk.Q_STD, "std of L_c/sqrt(A_c)", "1", 0.0, 0.1, 0.0, _M, 0.05)],
    "area": [("area_cv", sk.AREA_CV, "std(A_c)/<A_c>", "1", 0.0, 0.1, 0.0, _M, 0.05)],
    "pressure": [(f"dP_q{int(q * 100):02d}", sk.DP_Q + k, f"{int(q * 100)} % quantile of dP_c = P_c - <P_c>",
                  "K_A A", 0.0, 0.1, -_M, _M, 0.05) for k, q in enumerate(sk.QUANTILES)],
    "stress": [(f"sigma_{c}", i, f"tissue stress {c} (dP_c in place of P_c), area-weighted", "K_A A", 0.0, 0.1,
                -_M, _M, 0.05) for c, i in (("xx", sk.SIGMA_XX), ("yy", sk.SIGMA_YY), ("xy", sk.SIGMA_XY))],
    "elongation": [("elongation", sk.ELONGATION, "mean cell elongation (l1-l2)/(l1+l2)", "1", 0.0, 0.1, 0.0, _M,
                    0.05)],
    "neighbours": [(n, sk.SIDES + k, f"fraction of cells with {m} sides", "1", 0.0, 1.0, 0.0, 1.0, 0.1)
                   for k, (n, m) in enumerate((("sides_le4", "<= 4"), ("sides_5", "5"), ("sides_6", "6"),
                                               ("sides_7", "7"), ("sides_ge8", ">= 8")))],
    "t1": [("t1_rate", sk.T1_RATE, "T1s per cell per unit time in the last step", "1/time", 0.0, 0.1, 0.0, _M,
            0.1)],
}
ORDER = ("shape", "area", "pressure", "stress", "elongation", "neighbours", "t1", "groups")


def _group_row(k):
    return (f"dP_group_{k}", sk.GROUP_DP + k, f"mean dP_c over the cells of group {k}", "K_A A", 0.0, 0.1, -_M, _M,
            0.05)


class ObservationLayout:
    """Which statistics form the observation vector (then the goal entries), with names,
    meanings, units, transforms and bounds.

    ``goal`` lists the names of the statistics the task's goal targets (one goal entry each,
    observed with the same transform as the statistic).
    """

    def __init__(self, groups, n_groups, goal=()):
        rows = []
        for g in ORDER:
            if g not in groups:
                continue
            rows += [_group_row(k) for k in range(n_groups)] if g == "groups" else _TABLE[g]
        self.n_stat_rows = len(rows)
        self.groups = tuple(g for g in ORDER if g in groups)
        self.n_stats = sk.N_BASE_STATS + n_groups + len(goal)
        everything = {r[0]: r for g in ORDER for r in
                      ([_group_row(k) for k in range(n_groups)] if g == "groups" else _TABLE[g])}
        self.goal_names = list(goal)
        self.goal_source = []  # stats index of the statistic each goal entry targets
        for k, name in enumerate(goal):
            r = everything[name]
            self.goal_source.append(r[1])
            rows.append((f"goal_{name}", sk.N_BASE_STATS + n_groups + k, f"goal: {r[2]}", *r[3:]))
        self.goal_source = np.array(self.goal_source, dtype=np.int64)
        self.goal_index = np.arange(sk.N_BASE_STATS + n_groups, self.n_stats, dtype=np.int64)
        self.rows = rows
        self.names = [r[0] for r in rows]
        self.index = np.array([r[1] for r in rows], dtype=np.int64)
        self.offset = np.array([r[4] for r in rows], dtype=np.float64)
        self.scale_obs = np.array([r[5] for r in rows], dtype=np.float64)
        self.low = np.array([r[6] for r in rows], dtype=np.float32)
        self.high = np.array([r[7] for r in rows], dtype=np.float32)
        self.scale = np.array([r[8] for r in rows], dtype=np.float64)  # match_scale
        self.affine = np.stack([self.offset, 1.0 / self.scale_obs, self.low.astype(np.float64),
                                self.high.astype(np.float64)])

    def __len__(self):
        return self.index.size

    def space(self) -> spaces.Box:
        return spaces.Box(self.low, self.high, dtype=np.float32)

    def select(self, stats):
        """float64 stats (..., n_stats) -> the raw (unscaled) observed statistics, float64."""
        return stats[..., self.index]

    def scaled(self, stats):
        """float64 stats (..., n_stats) -> the observation (float32, scaled and clipped)."""
        x = (stats[..., self.index] - self.offset) / self.scale_obs
        return np.clip(np.nan_to_num(x, nan=0.0), self.low, self.high).astype(np.float32)


def rows_table(layout) -> str:
    """A Markdown table, one row per index of the observation (name, meaning, unit, offset,
    scale, bounds)."""
    lines = ["| Num | Name | Meaning | Unit (of x) | Observed as | Bounds |", "|---|---|---|---|---|---|"]
    for i, r in enumerate(layout.rows):
        off = f"x - {r[4]:g}" if r[4] else "x"
        meaning = r[2].replace("<", "&lt;").replace(">", "&gt;")
        lines.append(f"| {i} | `{r[0]}` | {meaning} | {r[3]} | ({off}) / {r[5]:g} | [{r[6]:g}, {r[7]:g}] |")
    return "\n".join(lines)


def cell_features(tissue):
    """Per-cell invariant features (Nc, 5): q_c, A_c / <A>, dP_c, elongation_c, sides."""
    from ..physics import observables as obs

    a = tissue.areas()
    return np.stack([obs.cell_shape_index(tissue), a / a.mean(), obs.relative_pressure(tissue),
                     obs.elongation(tissue), obs.neighbour_counts(tissue).astype(np.float64)], axis=1)


CELL_FEATURES = ("q", "area_rel", "dP", "elongation", "sides")
CELL_BOUNDS = (np.array([0.0, 0.0, -50.0, 0.0, 0.0], np.float32), np.array([50.0, 50.0, 50.0, 1.0, 64.0], np.float32))
