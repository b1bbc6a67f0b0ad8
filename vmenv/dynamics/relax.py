"""Layer 5: :func:`relax`, energy minimisation with FIRE (Bitzek et al. 2006), and its
:class:`RelaxResult`.  It shares the integrator's run state (validation, and T1s, T2s and
rescues through :class:`vmenv.dynamics.events.TopologyEvents`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import validate
from ..errors import ConvergenceWarning, SimulationError
from ..tissue.surgery import T2Event
from ..tissue.tissue import Tissue
from .integrate import RESCUE_STEP_RATIO, _RelaxBar, _Run

STUCK = "no valid downhill step left"  # how a reason begins when no valid step lowers the energy
ENERGY_NOISE = 1e-14  # relative round-off of E: near the minimum E cannot resolve |F|^2 dt
SIMPLE_CHECK_EVERY = 50  # FIRE keeps the last fully valid (simple) state this often
STALL_WINDOW = 200  # FIRE iterations over which the energy must fall by 1e-9 relative or max |F| halve

@dataclass
class RelaxResult:
    """What :func:`relax` returns: the relaxed ``tissue``, whether max |F| < ftol
    (``converged``), the iterations, the final max |F|, the energy at each iteration and
    the T1s applied.

    For one release an attribute of the Tissue read on the result (``relax(t).vertices``,
    from when ``relax`` returned the Tissue) is forwarded to ``.tissue`` with a
    DeprecationWarning.
    """

    tissue: Tissue
    converged: bool
    n_iter: int
    max_force: float
    energies: np.ndarray
    t1_events: list
    reason: str = ""  # why it stopped short of ftol ("" when converged)
    t2_events: list = field(default_factory=list)

    def __getattr__(self, name):
        if name.startswith("__") or name == "tissue":
            raise AttributeError(name)
        value = getattr(self.tissue, name)
        import warnings

        warnings.warn(f"relax() returns a RelaxResult: read .tissue.{name}, not .{name}", DeprecationWarning,
                      stacklevel=2)
        return value


def relax(t: Tissue, *, ftol: float = 1e-6, t1: bool = True, max_iter: int = 100_000, dt: float | None = None,
          t1_threshold: float | None = None, t1_length: float | None = None, full_output: bool | None = None,
          progress: bool = False, t2: bool = True, t2_area: float | None = None, warn: bool = True,
          method: str = "fire") -> RelaxResult:
    """Minimise the energy with FIRE (Bitzek et al. 2006) until max |F| < ftol.

    ``method="lbfgs"`` (compiled L-BFGS) or ``"newton"`` (damped Newton on the sparse
    Hessian) run :func:`vmenv.dynamics.minimize.minimize` instead (``dt`` does not apply).

    The energy never rises under a FIRE step (beyond its round-off, 1e-14 relative): a step
    that would raise it, invert a cell or make one self-intersecting is undone (velocities
    zeroed, step halved).  Topological events (when ``t1``) are applied between steps as in
    :func:`integrate` (T1s, and T2s unless ``t2=False``); each may change the energy by about
    ``T_k * t1_threshold``, and ``RelaxResult.t1_events`` / ``t2_events`` list them.  When
    the way down runs into a mesh barrier (the step halved 1e4-fold against a cell about to
    pinch), or progress stalls over ``STALL_WINDOW`` steps, the rescue event of
    :func:`integrate` is tried; when none helps it stops early with ``converged=False`` and
    ``RelaxResult.reason`` says why (a floppy tissue, p0 above ~3.81 with its degenerate
    zero-energy manifold, converges to E ~ 0 and |F| ~ 0).  Fixed and driven
border vertices are held in place.  Returns a :class:`RelaxResult` (the relaxed Tissue
    is its ``.tissue``); ``full_output`` is deprecated and ignored (it chose between the two).
    A result short of ``ftol`` is never silent: it warns with a
    :class:`~vmenv.errors.ConvergenceWarning` naming the reason, unless ``warn=False`` (for
    callers that read ``converged`` themselves).
    """
    if method != "fire":
        from .minimize import minimize

        kw = dict(ftol=ftol, t1=t1, t1_threshold=t1_threshold, t1_length=t1_length, progress=progress, t2=t2,
                  t2_area=t2_area)
        r = minimize(t, method=method, max_iter=max_iter, **kw)
        if method == "lbfgs" and t1 and not r.converged and r.reason.startswith(STUCK) and r.n_iter < max_iter:
            r = _fire_finish(r, relax(r.tissue, max_iter=max_iter - r.n_iter, warn=False, **kw))
        return _reported(r, ftol, warn)
    if full_output is not None:
        import warnings

        warnings.warn("relax(full_output=...) is deprecated: relax always returns a RelaxResult (the Tissue is "
                      "its .tissue)", DeprecationWarning, stacklevel=2)
    # the numeric options, each named when refused (vmenv.validate); before any work
    ftol = validate.positive("ftol", ftol, where="relax")
    max_iter = validate.integer("max_iter", max_iter, where="relax", minimum=1)
    dt = None if dt is None else validate.positive("dt", dt, where="relax")
    run = _Run(t, t1=t1, t1_threshold=t1_threshold, t1_length=t1_length, gauge="raw", check_simple=True, t2=t2,
               t2_area=t2_area, where="relax")
    x = np.array(t.vertices, dtype=np.float64)
    held = run.dyn.constrained if run.dyn.constrained is not None else np.zeros(0, dtype=np.int64)

    def force(xv):
        f = run.dyn.raw_forces(xv)
        f[held] = 0.0
        return f

    f = force(x)
    e = run.dyn.energy(x)
    energies = [e]
    h = (0.05 * run.ell / max(1.0, float(np.max(np.abs(f))))) if dt is None else float(dt)
    h = min(h, 0.1)
    h_max = 10 * h
    v = np.zeros_like(x)
    alpha, n_pos = 0.1, 0
    it = 0
    h_floor = 1e-10 * h
    e_window = e
    last_bad = None
    n_acc = 0
    f_window = math.inf
    last_simple = (x.copy(), run.dyn, 0)
    fmax = float(np.max(np.linalg.norm(f, axis=1)))  # 2D or 3D vertices
    reason = ""
    bar = _RelaxBar(ftol, every=100) if progress else None
    while fmax >= ftol and it < max_iter:
        it += 1
        power = float(np.sum(f * v))
        if power > 0:
            n_pos += 1
            vn = math.sqrt(float(np.sum(v * v)))
            fn = math.sqrt(float(np.sum(f * f)))
            v = (1 - alpha) * v + alpha * vn * f / fn
            if n_pos > 5:
                h = min(1.1 * h, h_max)
                alpha *= 0.99
        else:
            n_pos = 0
            v[:] = 0.0
            h *= 0.5
            alpha = 0.1
        v_try = v + h * f
        x_try = run.project(x + h * v_try)
        e_try = run.dyn.energy(x_try)
        # a step may not invert a cell nor make one self-intersecting: where the way down
        # runs into such a barrier, the topological event it needs is done (a rescue)
        bad = run.dyn.bad_cells(check_simple=True)
        if bad.size:
            e_try = math.inf
            last_bad = bad
        if not e_try <= e + ENERGY_NOISE * abs(e):
            v[:] = 0.0
            h *= 0.5
            n_pos = 0
            alpha = 0.1
            if bad.size and run.t1 and h < RESCUE_STEP_RATIO * h_max:
                x_r, changed, _ = run.rescue(x, bad, 0.0, None, probe=True)
                run.dyn.update_geometry(x_r)
                if changed:
                    x, e = x_r, run.dyn.energy(x_r)
                    f = force(x)
                    fmax = float(np.max(np.linalg.norm(f, axis=1)))
                    h = h_max / 10
                    continue
            if h < h_floor:  # no valid downhill step left (e.g. an edge collapsing with t1=False)
                reason = STUCK + _barrier(run, bad if bad.size else None)
                break
            continue
        x, v, e = x_try, v_try, e_try
        n_acc += 1
        if run.t1:
            x, changed, _ = run.apply_due(x, 0.0, None)
            if changed:  # a T1 is a topological move: it may change E by ~ T * threshold
                e = run.dyn.energy(x)
                v[:] = 0.0
        if n_acc % STALL_WINDOW == 0:
            if e_window - e <= 1e-9 * max(abs(e), 1e-300) and fmax > 0.5 * f_window:
                # stalled: pressed against a mesh barrier (a cell about to pinch)? take the T1 it needs
                x_r, changed, _ = run.rescue(x, last_bad, 0.0, None, forces=f)
                if not changed:
                    reason = (f"stalled: energy and max |F| did not fall over {STALL_WINDOW} steps "
                              f"(E = {e:.3g}, max |F| = {fmax:.3g})" + _barrier(run, last_bad))
                    break
                x, e = x_r, run.dyn.energy(x_r)
                v[:] = 0.0
                h = h_max / 10
                last_bad = None
            e_window, f_window = e, fmax
        f = force(x)
        energies.append(e)
        fmax = float(np.max(np.linalg.norm(f, axis=1)))  # 2D or 3D vertices
        if n_acc % SIMPLE_CHECK_EVERY == 0 or fmax < ftol:
            if run.dyn.bad_cells().size == 0:
                last_simple = (x.copy(), run.dyn, len(run.events))
            elif fmax < ftol:
                fmax = math.inf  # converged to a self-intersecting mesh: keep minimising
        if bar is not None:
            bar.show(it, fmax)
    if bar is not None:
        bar.close()
    if fmax >= ftol and not reason:
        reason = f"max_iter ({max_iter}) reached with max |F| = {fmax:.3g}"
    return _reported(finish(run, x, last_simple, it, fmax, fmax < ftol, energies, "fire", reason), ftol, warn)


def _barrier(run, bad):
    """What blocks a stalled relaxation, for its reason: the cells that would invert or
    self-intersect, and, with T1s off, that no neighbour exchange may resolve it."""
    if bad is None or not len(bad):
        return ""
    why = f"; cells {np.asarray(bad)[:10].tolist()} block it (a step would invert them or make them self-intersecting)"
    if not run.t1:
        why += ", and with t1=False no neighbour exchange can resolve it (t1=True lets the cells rearrange)"
    return why


def finish(run, x, last_simple, it, fmax, converged, energies, method, reason=""):
    """The RelaxResult of a minimiser that stopped at ``x`` (every method ends here), always on
    a valid mesh: if ``x`` is not one, the last valid state it passed, ``last_simple`` =
    (vertices, dynamics, number of events by then), with ``converged=False`` and the reason."""
    run.dyn.update_geometry(x)
    bad = run.dyn.bad_cells()
    if bad.size:
        # a minimiser that stopped on an invalid mesh (max_iter, a stall, or |F| < ftol reached on
        # a self-intersecting iterate) hands back the valid state it passed last, as FIRE's always
        # is, and says it did not converge: a minimum of an invalid mesh is no answer of the model
        x_ok, dyn_ok, n_ev = last_simple
        run.dyn = dyn_ok
        del run.events[n_ev:]
        if converged:
            reason = "max |F| < ftol was reached on a self-intersecting mesh"
            converged = False
        reason += (f"; its last iterate was self-intersecting (cells {bad[:10].tolist()}), so the result is "
                   "the last valid state it passed")
        fmax = _max_force(run.dyn, x_ok)
        x = x_ok
    t1s = [ev for ev in run.events if not isinstance(ev, T2Event)]
    t2s = [ev for ev in run.events if isinstance(ev, T2Event)]
    return RelaxResult(run.tissue_now(x), converged, it, fmax, np.array(energies), t1s, reason, t2s)


def _max_force(dyn, x):
    """max |F| at x, held vertices excluded (their forces are balanced by the border)."""
    f = dyn.raw_forces(x)
    if dyn.constrained is not None:
        f[dyn.constrained] = 0.0
    return float(np.max(np.linalg.norm(f, axis=1)))


def _fire_finish(stuck, fire):
    """One RelaxResult for an L-BFGS run that found no valid downhill step and the FIRE run that
    went on from where it stopped.  L-BFGS's steps follow its curvature model into a mesh
    barrier, where FIRE's inertia and halved steps slide along it (a floppy tissue at p0 = 4.7,
    K_L = 0.1, seed 4: L-BFGS stuck at max |F| 0.04, FIRE from there converges in 0.4 s)."""
    return RelaxResult(fire.tissue, fire.converged, stuck.n_iter + fire.n_iter, fire.max_force,
                       np.concatenate([stuck.energies, fire.energies[1:]]), stuck.t1_events + fire.t1_events,
                       fire.reason, stuck.t2_events + fire.t2_events)


def _reported(result, ftol, warn):
    """``result``, with a ConvergenceWarning naming the reason when it stopped short of ftol."""
    if warn and not result.converged:
        import warnings

        why = result.reason or f"max |F| = {result.max_force:.3g} after {result.n_iter} iterations"
        warnings.warn(f"relax did not reach ftol={ftol:g}: {why}", ConvergenceWarning, stacklevel=3)
    return result
