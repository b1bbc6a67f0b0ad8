"""Layer 5: a linearly implicit (Rosenbrock-type) integrator for stiff tissues.

A tissue whose K_A spans decades is stiff: the stiffest cells set the explicit stability
limit ``h < ~3 gamma / (K_A,max |grad A|^2)`` while the dynamics of interest runs on the
softest cells' time scale, so ``dopri5`` takes steps that its error bound does not need.

``method="rosenbrock"`` of :func:`vmenv.integrate` is the modified Rosenbrock triple of
Shampine & Reichelt (SIAM J. Sci. Comput. 18, 1997; MATLAB's ``ode23s``)::

    W  = I - h d J,        d = 1 / (2 + sqrt 2),  J = -H / gamma (H: sparse analytic Hessian)
    k1 = W^-1 F0                                   F0 = f(y)
    k2 = W^-1 (F1 - k1) + k1                       F1 = f(y + h k1 / 2)
    y1 = y + h k2                                  F2 = f(y1)   (reused as the next F0)
    k3 = W^-1 (F2 - e32 (k2 - F1) - 2 (k1 - F0))   e32 = 6 + sqrt 2
    err = h / 6 (k1 - 2 k2 + k3)

Second order and L-stable; it is a W-method, so its order does not rest on J being the
exact Jacobian (the ZPG gauge term and a time-dependent border velocity are left out of J).
Per step: two force evaluations, one sparse Hessian, one sparse LU of W (scipy SuperLU) and
three solves.  The error norm, validity checks, T1 handling and saving are those of
``dopri5`` (:mod:`vmenv.integrate`): per coordinate ``atol + rtol sqrt(<A>)``.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from ..kernels import step_control as ctl
from ..physics.hessian import HessianBuilder
from .integrate import RESCUE_STEP_RATIO

D = 1.0 / (2.0 + math.sqrt(2.0))
E32 = 6.0 + math.sqrt(2.0)
NAME = "rosenbrock"
REUSE_GROWTH = 2.0  # reuse W while the controller would allow up to this many times its h
ORDER = 3  # of the error estimate, O(h^3): the step controller's exponent is 1 / ORDER


class WOperator:
    """The Jacobian and the factorised ``W = I - h d J``, kept across steps (the linear
    algebra of one Rosenbrock step, :func:`rosenbrock_step`).

    The method is a W-method, so W may use a Jacobian from an earlier state: one sparse LU is
    reused for as long as the step controller is content with the same h (a step at most
    :data:`REUSE_GROWTH` times shorter than it would allow), and J is refreshed whenever W is
    refactored.  The LU, not the force, dominates the cost of a step.
    """

    def __init__(self, reuse=True):
        self.builder = None
        self.jac = None
        self.h = None
        self.lu = None
        self.fresh = False
        self.reuse = reuse
        self.n_jac = 0
        self.n_lu = 0

    def stale(self):
        """The state moved on: the next factorisation must use a new Jacobian."""
        self.fresh = False

    def step_size(self, h_proposed):
        """The step to take: the factorised h if its W can be reused, else h_proposed."""
        if self.reuse and self.h is not None and self.h <= h_proposed <= REUSE_GROWTH * self.h:
            return self.h
        return h_proposed

    def factor(self, dyn, y, h):
        """Make W ready for step h from y; dyn must have been evaluated at y if J is stale."""
        if self.h == h and self.lu is not None and (self.reuse or self.fresh):
            return
        if not self.fresh:
            if self.builder is None or self.builder.dyn is not dyn:
                self.builder = HessianBuilder(dyn)
            self.jac = self.builder.velocity_jacobian(y, evaluated=True)
            self.fresh = True
            self.n_jac += 1
        n = self.jac.shape[0]
        w = (sp.identity(n, format="csr") - (h * D) * self.jac).tocsc()
        # minimum degree on A^T + A: W is structurally symmetric, and this ordering gives
        # 2-3x less fill than COLAMD on periodic tissues
        self.lu = splu(w, permc_spec="MMD_AT_PLUS_A")
        self.h = h
        self.n_lu += 1

    def solve(self, rhs):
        return self.lu.solve(rhs.ravel()).reshape(rhs.shape)


def rosenbrock_step(dyn, lin, y, t, h, f0):
    """One step from y; returns (y1, F2 = f(y1), error estimate).  dyn ends evaluated at y1."""
    lin.factor(dyn, y, h)
    k1 = lin.solve(f0)
    f1 = dyn.velocity(y + (0.5 * h) * k1, t + 0.5 * h)
    k2 = lin.solve(f1 - k1) + k1
    y1 = y + h * k2
    f2 = dyn.velocity(y1, t + h)
    k3 = lin.solve(f2 - E32 * (k2 - f1) - 2.0 * (k1 - f0))
    err = (h / 6.0) * (k1 - 2.0 * k2 + k3)
    return y1, f2, err


def _first_step(f0, scale, span):
    """First trial step: the fastest vertex moves by 1% of the error scale (the controller
    grows it by up to 5x a step once the fast transient has decayed)."""
    d1 = math.sqrt(float(np.mean((f0 / scale) ** 2))) if f0.size else 0.0
    h = 1e-2 / d1 if d1 > 1e-12 else 1e-2 * max(span, 1.0)
    return min(h, max(span, 1e-12))


def accept_step(run, rec, y_new, f_new, time, target, last, h, h_try, en, h_good):
    """The bookkeeping of an accepted step of an O(h^3) error estimate (rosenbrock, rkc):
    the time, the next step (the I controller, no PI memory), the longest recent step, and
    the due T1s.  Returns (y, F(y), time, h, h_good, changed); ``changed``: a T1 applied."""
    time = target if last else time + h_try
    h_good = max(0.98 * h_good, h_try)
    h_next = h_try * ctl.step_factor(en, 1.0, 1.0 / ORDER, 0.0)
    h = h_next if not last else max(h, h_next)
    y, changed, _ = run.apply_due(y_new, time, rec)
    f0 = run.evaluate(y, time)[0] if changed else f_new
    return y, f0, time, h, h_good, changed


def rescue_rejected(run, rec, y, bad, time, h_try, h_good):
    """After a rejected step: when it has shrunk RESCUE_STEP_RATIO-fold against an invalid
    mesh (crawling into a pinched cell), the event it needs, as dopri5 does.  Returns
    (y, F(y)) after an applied rescue, else None."""
    if bad.size and h_try < RESCUE_STEP_RATIO * h_good:
        y, changed, _ = run.rescue(y, bad, time, rec, probe=True)
        if changed:
            return y, run.evaluate(y, time)[0]
    return None


def fail_on_underflow(run, rec, name, gauge, h, time, steps, rejected, bad, y, t_check=None):
    """After a rejected step that no rescue unblocked: the step size underflow error of the
    stiff loops (rosenbrock, rkc, bdf), when ``h`` can no longer advance ``t_check`` (default
    ``time``) or rejections swamp the accepted steps."""
    if ctl.underflow(h, time if t_check is None else t_check, steps, rejected):
        run.fail(f"{name} step size underflow: the state cannot be advanced with a valid mesh", steps, time, bad, y,
                 rec, (steps, rejected, run.n_evals), name, gauge)


def rosenbrock_steps(run, rec, verts, time, save_times, opts, bar, reuse_lu=True):
    """The adaptive loop of ``method="rosenbrock"``: the same contract as ``dopri5``'s.

    Returns ((n_steps, n_rejected, n_force_evals), final vertices).  ``run`` is the
    integrator's shared state (:class:`vmenv.integrate._Run`), ``rec`` its recorder, ``opts``
    its :class:`vmenv.dynamics.integrate.StepOptions`.
    """
    max_steps, gauge = opts.max_steps, opts.gauge
    y, f0, k = run.start(verts, time, save_times, rec, NAME, gauge)
    scale = opts.atol + opts.rtol * run.ell
    lin = WOperator(reuse=reuse_lu)
    h = opts.dt if opts.dt is not None else _first_step(f0, scale, save_times[-1] - time)
    steps = rejected = 0
    h_good = h
    for target in save_times[k:]:
        while time < target:
            if steps + rejected >= max_steps:
                run.fail("max_steps exceeded", steps, time, [], y, rec, (steps, rejected, run.n_evals), NAME, gauge)
            h_use = lin.step_size(h)
            last = target - time <= h_use * (1 + 1e-9)
            h_try = target - time if last else h_use
            try:
                y_new, f_new, err = rosenbrock_step(run.dyn, lin, y, time, h_try, f0)
                en = math.sqrt(float(np.mean((err / scale) ** 2))) if err.size else 0.0
            except RuntimeError:  # singular W (SuperLU): treat as a failed step
                en = math.inf
                f_new = np.full_like(y, np.nan)
            ok = math.isfinite(en) and en <= 1.0
            bad = run.dyn.bad_cells()  # the last evaluation was at y_new
            if ok and bad.size == 0 and np.all(np.isfinite(f_new)):
                steps += 1
                y, f0, time, h, h_good, _ = accept_step(run, rec, y_new, f_new, time, target, last, h, h_try, en,
                                                        h_good)
                lin.stale()  # dyn was last evaluated at y (stage F2, or after T1s): J can be rebuilt from it
                if bar is not None:
                    bar.update(h_try)
            else:
                rejected += 1
                if not lin.fresh:  # the rejection may be W's stale Jacobian: rebuild it at y
                    run.dyn.update_geometry(y)
                h = h_try * ctl.reject_factor(en, ORDER)
                rescued = rescue_rejected(run, rec, y, bad, time, h_try, h_good)
                if rescued is not None:
                    y, f0 = rescued
                    lin.stale()
                    h = h_good
                    continue
                fail_on_underflow(run, rec, NAME, gauge, h, time, steps, rejected, bad, y)
        rec.save(y, run.dyn)
    run.stiff_stats = {"n_jacobians": lin.n_jac, "n_factorisations": lin.n_lu}
    return (steps, rejected, run.n_evals), y



BDF_NAME = "bdf"
SCIPY_MIN_RTOL = 100 * np.finfo(float).eps  # scipy's floor; the real bound is the atol below


def bdf_steps(run, rec, verts, time, save_times, opts, bar):
    """The loop of ``method="bdf"``: scipy's variable-order (1-5) BDF stepper
    (:class:`scipy.integrate.BDF`, as in ``solve_ivp``) driven one step at a time with the
    sparse analytic Jacobian ``-H / gamma``, so that every step gets the engine's validity
    check and T1 handling.

    The error bound is the engine's: ``atol + rtol * sqrt(<A>)`` per coordinate (scipy's
    rtol is set to its floor).  A step that leaves an invalid mesh, or whose Newton matrix is
    singular (SuperLU raises; a degenerate state), is retried from the previous state with a
    quarter of its size; a T1 restarts the stepper on the new topology.
    Frames between two accepted steps come from the stepper's dense output.  Planar tissues
    only (the Jacobian is :class:`vmenv.hessian.HessianBuilder`'s), like ``rosenbrock``.
    """
    from scipy.integrate import BDF

    max_steps, gauge = opts.max_steps, opts.gauge
    shape = np.shape(verts)
    y, _, k = run.start(verts, time, save_times, rec, BDF_NAME, gauge)
    scale = opts.atol + opts.rtol * run.ell
    t_end = float(save_times[-1])
    steps = rejected = 0
    h_good = 0.0  # the longest step lately accepted: no rescue before the first

    def stepper(y0, t0, first_step):
        """scipy's BDF from (t0, y0) on the current dynamics; the first step is capped by what
        is left of the run (scipy refuses one past t_end, e.g. after a T1 close to it)."""
        dyn = run.dyn
        jac = HessianBuilder(dyn)
        h0 = None if first_step is None else min(first_step, t_end - t0)
        return BDF(lambda t, x: dyn.velocity(x.reshape(shape), t).ravel(), t0, y0.ravel(), t_end,
                   rtol=SCIPY_MIN_RTOL, atol=scale, jac=lambda t, x: jac.velocity_jacobian(x.reshape(shape)),
                   first_step=h0)

    solver = stepper(y, time, opts.dt) if time < t_end else None
    while k < save_times.size:
        if steps + rejected >= max_steps:
            run.fail("max_steps exceeded", steps, time, [], y, rec, (steps, rejected, run.n_evals), BDF_NAME, gauge)
        t_prev = solver.t
        h_tried = solver.h_abs
        try:
            message = solver.step()
            singular = False
        except RuntimeError:  # SuperLU: the Newton matrix I - c J is singular (a degenerate state)
            singular = True
        if not singular and solver.status == "failed":
            run.fail(f"bdf step failed ({message})", steps, time, [], y, rec, (steps, rejected, run.n_evals),
                     BDF_NAME, gauge)
        if not singular:
            y_new = solver.y.reshape(shape).copy()
            _, bad = run.evaluate(y_new, solver.t)
        if singular or bad.size:
            # retry from the last accepted state with a quarter of the step
            rejected += 1
            h = ctl.SHRINK_INVALID * (h_tried if singular else solver.t - t_prev)
            if not singular:
                run.dyn.update_geometry(y)
                if h < RESCUE_STEP_RATIO * h_good:
                    # crawling into a mesh barrier (a pinched cell): the event it needs, as dopri5
                    y_r, changed, _ = run.rescue(y, bad, time, rec, probe=True)
                    if changed:
                        y = y_r
                        run.evaluate(y, time)
                        solver = stepper(y, time, h_good)
                        continue
            fail_on_underflow(run, rec, BDF_NAME, gauge, h, time, steps, rejected, [] if singular else bad, y,
                              t_check=t_prev)
            solver = stepper(y, time, h)
            continue
        steps += 1
        h_good = max(0.98 * h_good, float(solver.t - t_prev))
        dense = None
        while k < save_times.size and save_times[k] <= solver.t + 1e-12 * max(1.0, abs(solver.t)):
            if save_times[k] < solver.t:
                dense = dense or solver.dense_output()
                frame = dense(save_times[k]).reshape(shape)
            else:
                frame = y_new
            run.dyn.update_geometry(frame)
            rec.save(frame, run.dyn)
            k += 1
        if bar is not None:
            bar.update(solver.t - t_prev)
        y, time = y_new, float(solver.t)
        if k < save_times.size:
            run.dyn.update_geometry(y)
            y, changed, _ = run.apply_due(y, time, rec)
            if changed:  # restart on the new topology
                solver = stepper(y, time, solver.step_size)
    return (steps, rejected, run.n_evals), y
