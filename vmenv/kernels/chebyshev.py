"""Layer 1: the stage update of the Runge-Kutta-Chebyshev integrator (:mod:`vmenv.dynamics.rkc`),
one fused pass instead of nine numpy temporaries (a stage costs about one force evaluation
more that way)."""

from __future__ import annotations

import math

from numba import njit

from .mesh import FASTMATH


@njit(cache=True, fastmath=FASTMATH)
def rkc_stage(y, prev, prev2, fj, hf0, mu, nu, mu_h, gamma_h, out):
    """out = (1 - mu - nu) y + mu prev + nu prev2 + mu_h fj + gamma_h hf0 (flat arrays)."""
    a = 1.0 - mu - nu
    for i in range(y.shape[0]):
        out[i] = a * y[i] + mu * prev[i] + nu * prev2[i] + mu_h * fj[i] + gamma_h * hf0[i]


@njit(cache=True, fastmath=FASTMATH)
def rkc_error_norm(y, y1, f0, f1, h, scale):
    """RMS over coordinates of (0.8 (y - y1) + 0.4 h (f0 + f1)) / scale: the method's local
    error estimate (Sommeijer, Shampine & Verwer, eq. 2.14) in units of the tolerance."""
    n = y.shape[0]
    acc = 0.0
    for i in range(n):
        e = (0.8 * (y[i] - y1[i]) + 0.4 * h * (f0[i] + f1[i])) / scale
        acc += e * e
    return math.sqrt(acc / n) if n else 0.0
