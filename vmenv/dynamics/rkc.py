"""Layer 5: a stabilised explicit (Runge-Kutta-Chebyshev) integrator for stiff tissues.

A tissue whose K_A spans decades is stiff, but its Jacobian ``J = -H / gamma`` is symmetric
(the Hessian's), so its eigenvalues lie on the negative real axis.  ``method="rkc"`` of
:func:`vmenv.integrate` takes the second-order Runge-Kutta-Chebyshev method of Sommeijer,
Shampine & Verwer (J. Comput. Appl. Math. 88, 1997) for it: ``s`` force evaluations a step,
whose stability interval ``[-beta(s), 0]`` grows as ``beta ~ 0.65 s^2``, so a step of size
h costs ``~ sqrt(h rho)`` evaluations (``rho``: the spectral radius of J) instead of the
``h rho / 3.3`` steps of six evaluations that dopri5 needs to stay stable.  No linear
algebra: where SuperLU's fill makes ``rosenbrock`` and ``bdf`` slow at thousands of cells,
this method's step costs what its force evaluations cost.

With ``w0 = 1 + eps / s^2`` (damping ``eps = 2/13``), ``w1 = T_s'(w0) / T_s''(w0)`` and
``b_j = T_j''(w0) / T_j'(w0)^2`` (``b_0 = b_1 = b_2``), Chebyshev polynomials ``T_j``::

    Y_0 = y,   Y_1 = Y_0 + mu~_1 h F(Y_0)
    Y_j = (1 - mu_j - nu_j) Y_0 + mu_j Y_{j-1} + nu_j Y_{j-2} + mu~_j h F(Y_{j-1}) + gamma~_j h F(Y_0)
    y_1 = Y_s,   err = 0.8 (y - y_1) + 0.4 h (F(y) + F(y_1))

with ``mu_j = 2 w0 b_j / b_{j-1}``, ``nu_j = -b_j / b_{j-2}``, ``mu~_j = 2 w1 b_j / b_{j-1}``,
``gamma~_j = -(1 - b_{j-1} T_{j-1}(w0)) mu~_j`` and ``mu~_1 = b_1 w1``.  The stage count is
the smallest with ``h rho <= beta(s)``, ``s = 1 + floor(sqrt(1.54 h rho + 1))``; rho is 1.2
times a power-iteration estimate on the sparse Hessian (:class:`SpectralRadius`), refreshed
every :data:`RHO_EVERY` steps and :data:`RHO_EVALS` evaluations, after a rejection and on a new
topology.

Second order: where rtol asks for less than ~1e-6 (global error), dopri5 is as fast (its
time is set by stability there too); at ~1e-4, the floor that T1s leave anyway, it takes
several times fewer evaluations (``benchmarks/stiff_scale.py``).  The error norm, validity
checks, T1 handling and saving are those of ``rosenbrock`` (:mod:`vmenv.dynamics.stiff`).
Planar tissues (the estimate of rho uses the Hessian), like ``rosenbrock`` and ``bdf``.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ..kernels import step_control as ctl
from ..kernels.chebyshev import rkc_error_norm, rkc_stage
from ..physics.hessian import HessianBuilder
from .stiff import ORDER, _first_step, accept_step, fail_on_underflow, rescue_rejected

NAME = "rkc"
DAMPING = 2.0 / 13.0
RHO_SAFETY = 1.2  # the power iteration estimates rho from below
RHO_EVERY = 25  # accepted steps between two estimates of rho (the geometry drifts slowly) ...
RHO_EVALS = 1000  # ... and force evaluations: an estimate (a Hessian and a few products) costs ~50
POWER_ITERS = (30, 6)  # power iterations: from a random start, and warm-started
MAX_STAGES = 400  # beta(400) ~ 1e5: a step of 1e5 / rho; longer steps are cut to that


@functools.lru_cache(maxsize=None)
def coefficients(s):
    """(mu, nu, mu~, gamma~, c) of the s-stage method, each of length s + 1 (index = stage).

    c_j, the time of stage j in units of h, comes from running the stages on y' = 1 (so
    ``c_s = 1`` checks the coefficients).
    """
    if s < 2:
        raise ValueError(f"rkc needs at least 2 stages, got {s}")
    w0 = 1.0 + DAMPING / (s * s)
    t = np.zeros(s + 1)
    dt = np.zeros(s + 1)
    d2t = np.zeros(s + 1)
    t[0], t[1], dt[1] = 1.0, w0, 1.0
    for j in range(2, s + 1):
        t[j] = 2.0 * w0 * t[j - 1] - t[j - 2]
        dt[j] = 2.0 * t[j - 1] + 2.0 * w0 * dt[j - 1] - dt[j - 2]
        d2t[j] = 4.0 * dt[j - 1] + 2.0 * w0 * d2t[j - 1] - d2t[j - 2]
    w1 = dt[s] / d2t[s]
    b = np.empty(s + 1)
    b[2:] = d2t[2:] / dt[2:] ** 2
    b[:2] = b[2]
    a = 1.0 - b * t
    mu = np.zeros(s + 1)
    nu = np.zeros(s + 1)
    mut = np.zeros(s + 1)
    gt = np.zeros(s + 1)
    mut[1] = b[1] * w1
    mu[2:] = 2.0 * w0 * b[2:] / b[1:-1]
    nu[2:] = -b[2:] / b[:-2]
    mut[2:] = 2.0 * w1 * b[2:] / b[1:-1]
    gt[2:] = -a[1:-1] * mut[2:]
    c = np.zeros(s + 1)
    c[1] = mut[1]
    for j in range(2, s + 1):
        c[j] = mu[j] * c[j - 1] + nu[j] * c[j - 2] + mut[j] + gt[j]
    return mu, nu, mut, gt, c


def stages_for(h_rho):
    """The fewest stages whose stability interval holds h * rho."""
    return 1 + int(math.sqrt(1.54 * h_rho + 1.0))


def max_step(rho):
    """The longest step MAX_STAGES stages keep stable."""
    return ((MAX_STAGES - 1) ** 2 - 1.0) / (1.54 * rho)


def rkc_step(dyn, y, t, h, s, f0):
    """One s-stage step from y (F(y) = f0); returns y_1 (a new array).  Inner stages are not
    checked."""
    mu, nu, mut, gt, c = coefficients(s)
    hf0 = h * f0
    fj = np.empty_like(y)
    bufs = [np.empty_like(y) for _ in range(3)]  # stage j goes to bufs[j % 3]: never over j-1, j-2
    np.add(y, mut[1] * hf0, out=bufs[1])
    flat = [b.reshape(-1) for b in bufs]
    y_flat, fj_flat, hf0_flat = y.reshape(-1), fj.reshape(-1), hf0.reshape(-1)
    for j in range(2, s + 1):
        dyn.velocity(bufs[(j - 1) % 3], t + c[j - 1] * h, out=fj)
        prev2 = y_flat if j == 2 else flat[(j - 2) % 3]
        rkc_stage(y_flat, flat[(j - 1) % 3], prev2, fj_flat, hf0_flat, mu[j], nu[j], mut[j] * h, gt[j],
                  flat[j % 3])
    return bufs[s % 3]


class SpectralRadius:
    """RHO_SAFETY times the largest |eigenvalue| of the velocity Jacobian, by power iteration
    on the sparse Hessian, warm-started from the last eigenvector while the topology holds."""

    def __init__(self, seed=0):
        self.builder = None
        self.vec = None
        self.rng = np.random.default_rng(seed)
        self.n_estimates = 0

    def __call__(self, dyn, y):
        if self.builder is None or self.builder.dyn is not dyn:
            self.builder = HessianBuilder(dyn)
            self.vec = None
        jac = self.builder.velocity_jacobian(y)
        iters = POWER_ITERS[1]
        if self.vec is None or self.vec.size != jac.shape[0]:
            self.vec = self.rng.standard_normal(jac.shape[0])
            iters = POWER_ITERS[0]
        v = self.vec / np.linalg.norm(self.vec)
        lam = 0.0
        for _ in range(iters):
            w = jac @ v
            lam = float(np.linalg.norm(w))
            if not (lam > 0.0) or not math.isfinite(lam):
                break
            v = w / lam
        self.vec = v
        self.n_estimates += 1
        # a zero Jacobian (no stiffness at all) still gets a positive rho: two stages a step
        return RHO_SAFETY * lam if lam > 0.0 and math.isfinite(lam) else 1e-12


def rkc_steps(run, rec, verts, time, save_times, opts, bar):
    """The adaptive loop of ``method="rkc"``: the same contract as ``rosenbrock``'s.

    Returns ((n_steps, n_rejected, n_force_evals), final vertices).  The accepted state is
    the last stage's evaluation point, so its force evaluation both checks it and starts the
    next step.
    """
    max_steps, gauge = opts.max_steps, opts.gauge
    y, f0, k = run.start(verts, time, save_times, rec, NAME, gauge)
    scale = opts.atol + opts.rtol * run.ell
    radius = SpectralRadius()
    rho = radius(run.dyn, y)
    h = opts.dt if opts.dt is not None else _first_step(f0, scale, save_times[-1] - time)
    steps = rejected = 0
    since_rho = 0
    evals_at_rho = run.n_evals
    h_good = h
    n_stages = []
    for target in save_times[k:]:
        while time < target:
            if steps + rejected >= max_steps:
                run.fail("max_steps exceeded", steps, time, [], y, rec, (steps, rejected, run.n_evals), NAME, gauge)
            h_use = min(h, max_step(rho))
            last = target - time <= h_use * (1 + 1e-9)
            h_try = target - time if last else h_use
            s = max(2, stages_for(h_try * rho))
            y_new = rkc_step(run.dyn, y, time, h_try, s, f0)
            f_new, bad = run.evaluate(y_new, time + h_try)
            en = rkc_error_norm(y.reshape(-1), y_new.reshape(-1), f0.reshape(-1), f_new.reshape(-1), h_try, scale)
            if math.isfinite(en) and en <= 1.0 and bad.size == 0:
                steps += 1
                since_rho += 1
                n_stages.append(s)
                y, f0, time, h, h_good, changed = accept_step(run, rec, y_new, f_new, time, target, last, h, h_try,
                                                              en, h_good)
                if changed or (since_rho >= RHO_EVERY and run.n_evals - evals_at_rho >= RHO_EVALS):
                    rho = radius(run.dyn, y)  # leaves the dynamics' geometry at y
                    since_rho = 0
                    evals_at_rho = run.n_evals
                if bar is not None:
                    bar.update(h_try)
            else:
                rejected += 1
                # a rejection may be an unstable stiff mode that rho missed: re-estimate (this
                # also puts the dynamics' geometry back at y, for a rescue)
                rho = radius(run.dyn, y)
                since_rho = 0
                evals_at_rho = run.n_evals
                h = h_try * (ctl.reject_factor(en, ORDER) if math.isfinite(en) else ctl.SHRINK_INVALID)
                rescued = rescue_rejected(run, rec, y, bad, time, h_try, h_good)
                if rescued is not None:
                    y, f0 = rescued
                    rho = radius(run.dyn, y)
                    h = h_good
                    continue
                fail_on_underflow(run, rec, NAME, gauge, h, time, steps, rejected, bad, y)
        rec.save(y, run.dyn)
    run.stiff_stats = {"n_rho_estimates": radius.n_estimates,
                       "mean_stages": float(np.mean(n_stages)) if n_stages else 0.0}
    return (steps, rejected, run.n_evals), y
