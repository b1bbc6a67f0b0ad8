"""Actions on K_A and A0 that commute with the gauge.

Coordinates: ``kappa_c = log K_Ac`` and ``B_c = K_Ac A0c``.  The gauge transformation
``A0c -> A0c + dP / K_Ac`` is the common shift ``B_c -> B_c + dP`` at fixed kappa, so a move
that changes kappa at fixed B and adds to B commutes with it: two gauge-equivalent tissues
stay gauge-equivalent under the same action.  (A multiplicative change of A0 would not:
``lambda (A0 + dP/K) != lambda A0 + dP/K``.)

An action ``a in [-1, 1]^(2k)`` holds k channels ``u`` for kappa and k channels ``v`` for B,
one per target (global: 1; group: one per cell group; cell: one per cell):

    kappa_c += kappa_step * u_g(c)          (then clipped to log K_A_bounds)
    B_c     += B_step * b_scale * v_g(c)    (then B contrasts clipped to B_contrast * b_scale)
    A0c      = B_c / K_Ac

``b_scale = <K_A>_0 <A>`` is fixed at reset from gauge-invariant quantities.  The clips act on
kappa (invariant) and on ``B_c - <B>`` (invariant), so they commute with the gauge too.

The pure-gauge part of a move is its B component along (1, ..., 1): it changes no force.
``gauge_fixed=True`` removes it; either way ``pure_gauge_fraction`` reports its share of the
squared norm of the move (over cells, in action units).
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from .. import validate
from ..errors import InputError


def _pair(name, value):
    """Two finite numbers (lo, hi), or an InputError naming ``name``."""
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a pair (min, max), got {value!r}") from None
    return validate.finite(name, lo), validate.finite(name, hi)

MODES = ("global", "group", "cell")
ALIASES = {"type": "group", "region": "group", "types": "group", "regions": "group"}


def canonical_mode(mode):
    mode = ALIASES.get(mode, mode)
    if mode not in MODES:
        raise InputError(f"action_mode must be one of {MODES + tuple(ALIASES)}, got {mode!r}")
    return mode


class ActionMap:
    """Map Box(-1, 1) actions to bounded, gauge-commuting changes of K_A and A0.

    Parameters
    ----------
    mode : "global", "group" (alias "type", "region") or "cell"
    n_cells, n_groups : sizes (the action has 2, 2 n_groups or 2 n_cells entries).
    kappa_step : max change of log K_A per step.
    B_step : max change of B_c per step, in units of b_scale.
    K_A_bounds : (min, max) of K_A.
    B_contrast : max |B_c - <B>|, in units of b_scale.
    gauge_fixed : drop the common-shift (pure gauge) part of the B move.
    """

    def __init__(self, mode, n_cells, n_groups, *, kappa_step=0.05, B_step=0.02, K_A_bounds=(0.1, 10.0),
                 B_contrast=1.0, gauge_fixed=False):
        self.mode = canonical_mode(mode)
        self.n_cells = int(n_cells)
        self.n_groups = int(n_groups)
        self.k = {"global": 1, "group": self.n_groups, "cell": self.n_cells}[self.mode]
        for name, v in (("kappa_step", kappa_step), ("B_step", B_step), ("B_contrast", B_contrast)):
            validate.positive(name, v)
        lo, hi = _pair("K_A_bounds", K_A_bounds)
        if not (0 < lo < hi < np.inf):
            raise InputError(f"K_A_bounds must be 0 < min < max < inf, got {K_A_bounds!r}")
        self.kappa_step = float(kappa_step)
        self.B_step = float(B_step)
        self.log_bounds = (float(np.log(lo)), float(np.log(hi)))
        self.B_contrast = float(B_contrast)
        self.gauge_fixed = bool(gauge_fixed)

    def space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (2 * self.k,), dtype=np.float32)

    def expand(self, channels, groups):
        """(B, k) channel values -> (B, Nc) per-cell values."""
        if self.mode == "global":
            return np.repeat(channels, self.n_cells, axis=1)
        if self.mode == "group":
            return np.take_along_axis(channels, groups, axis=1)
        return channels

    def apply(self, action, groups, K_A, A0, b_scale):
        """New (K_A, A0) of a batch and the pure-gauge fraction of each move.

        action (B, 2k) in [-1, 1] (clipped; non-finite -> ValueError); groups (B, Nc) int;
        K_A, A0 (B, Nc) float64; b_scale (B,).
        """
        a = np.asarray(action, dtype=np.float64).reshape(K_A.shape[0], 2 * self.k)
        if not np.all(np.isfinite(a)):
            raise InputError("action has a non-finite entry")
        a = np.clip(a, -1.0, 1.0)
        u = self.expand(a[:, :self.k], groups)
        v = self.expand(a[:, self.k:], groups)
        v_common = v.mean(axis=1, keepdims=True)
        norm2 = np.sum(u * u, axis=1) + np.sum(v * v, axis=1)
        pure = self.n_cells * v_common[:, 0] ** 2
        fraction = np.divide(pure, norm2, out=np.zeros_like(pure), where=norm2 > 0)
        if self.gauge_fixed:
            v = v - v_common
        B = K_A * A0
        kappa = np.clip(np.log(K_A) + self.kappa_step * u, *self.log_bounds)
        B = B + (self.B_step * b_scale)[:, None] * v
        B = clip_contrasts(B, self.B_contrast * b_scale)
        K_new = np.exp(kappa)
        return K_new, B / K_new, fraction


def clip_contrasts(B, limit):
    """Clip the contrasts B_c - <B> to [-limit, limit] per row.  Only contrasts enter the
    clip, so a common shift of B (the gauge) passes through it unchanged."""
    mean = B.mean(axis=1, keepdims=True)
    d = B - mean
    lim = np.asarray(limit, dtype=np.float64).reshape(-1, 1)
    if np.all(np.abs(d) <= lim):
        return B
    return mean + np.clip(d, -lim, lim)
