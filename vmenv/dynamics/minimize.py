"""Layer 5: :func:`minimize`, quasi-static relaxation inside the engine's validity checks:
``relax(t, method="lbfgs")`` and ``relax(t, method="newton")``.

- ``"lbfgs"``: the compiled L-BFGS loop of :mod:`vmenv.kernels.lbfgs` (its docstring has the
  line search and acceptance rules), returning to Python for T1s.  On periodic tissues its
  initial inverse Hessian is the inverse of the Hessian's 2x2 diagonal vertex blocks
  (``LBFGS_REFRESH``), which takes out the single-vertex soft modes that otherwise set the
  rate near the minimum; elsewhere ``gamma I``.  It pays only a force pass and the two-loop
  recursion per iteration, and it reaches max |F| of 1e-8 where L-BFGS-B stops on the
  energy's round-off.  Geometries with ``supports_compiled_loop`` (planar).
- ``"newton"``: damped Newton on the sparse analytic Hessian
  (:class:`vmenv.physics.hessian.HessianBuilder`): tens of iterations instead of hundreds, but
  each is a sparse LU (SuperLU), which costs more than the iterations it saves from a few
  hundred cells on (``benchmarks/relaxation.py``).  Geometries with ``has_hessian``.

Newton's iteration (Levenberg-Marquardt damping with a backtracking line search)::

    (H + mu I) p = F                       F = -dE/dr, held border vertices removed
    x <- x + alpha p,  alpha = 1, 1/2, ...  until the step is accepted

- **Zero modes.** The Hessian is singular: the two translations of a periodic tissue, three
  rigid motions of a free one, and the floppy modes of a fluid tissue (p0 > 3.81).  The
  damping ``mu >= MU_MIN * s`` (s: the median |diagonal| of H) keeps ``H + mu I`` regular;
  F is orthogonal to the rigid motions, so they get no step.
- **Indefinite Hessians** far from a minimum: when ``p`` is not a descent direction
  (``F . p <= 0``), or no step along it is accepted, mu grows tenfold and the system is
  solved again; it shrinks threefold after every full step, so Newton's quadratic
  convergence returns near the minimum.
- **Acceptance:** the step may not invert or degenerate a cell (the same check as FIRE's;
  a transient self-intersection is allowed and the result is checked), and it must lower the
  energy (Armijo), or, once the energy change is below its round-off (1e-14 relative), keep
  the energy within round-off and lower max |F|.  A step moves no vertex by more than
  ``MAX_STEP`` sqrt(<A>).
- **T1s** (``t1=True``) as in :func:`vmenv.relax`: applied between steps; the Hessian is
  rebuilt on the new topology.
- **Geometries:** those with ``has_hessian`` (planar: periodic, free, with border line
  tension, fixed and driven borders, whose border vertices are held).  Others (the sphere)
  are refused with a ValueError naming the method and the geometry.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse.linalg import splu

from .. import validate
from ..errors import InputError
from ..kernels import lbfgs as kl
from ..kernels import mesh as km
from ..physics.hessian import HessianBuilder
from ..tissue.tissue import Tissue
from .integrate import _RelaxBar, _Run
from .relax import ENERGY_NOISE, STUCK, RelaxResult, _barrier, finish

METHODS = ("lbfgs", "newton")
LBFGS_MEMORY = 10
# L-BFGS iterations between refreshes of its block-diagonal preconditioner (0: none; a refresh
# costs about one iteration; 10, 20 and 40 need the same iterations at 1,600 cells).  Periodic
# tissues only: on a free patch it made the iterations 1.2-1.3x more and the time 2x
# (benchmarks/relaxation.py), presumably because a border vertex's own block misses most of
# the stiffness its neighbours give it
LBFGS_REFRESH = 20
# smallest eigenvalue of a preconditioner block, relative to the mean block: 1e-8 and 1e-3 need
# the same iterations at 1,600 cells; with 1e-8 (and 1e-2) one floppy tissue of
# test_lbfgs_relaxes_a_floppy_tissue_to_a_valid_zero_energy_mesh ended stuck at max |F| 1e-2
LBFGS_BLOCK_FLOOR = 1e-3
MU_MIN = 1e-12  # relative to the median |diagonal| of H: keeps H + mu I regular on its zero modes
MU_START = 1e-8
MU_MAX = 1e12
MAX_STEP = 0.25  # largest vertex displacement of one step, in sqrt(<A>)
ARMIJO = 1e-4
MAX_HALVINGS = 12
MAX_IDLE_RESCUES = 20  # rescues in a row after which the L-BFGS loop made no iteration: give up
BLOCKING_HALVINGS = 30  # a stuck line search's blocking cells are looked for down to max_step * 2^-30
NEWTON_STALL_WINDOW = 50  # iterations over which E must fall by 1e-9 relative or max |F| halve


def _energy_forces(dyn, x, held, out):
    """(E, F = -dE/dr with held vertices zeroed, cells made invalid) at x: one force pass."""
    f = dyn.raw_forces(x, out)
    f[held] = 0.0
    e = km.energy_from(dyn.area, dyn.perim, dyn.ka, dyn.target_areas(), dyn.kl, dyn.l0, dyn.ev, dyn.ext,
                       dyn.use_ext)
    bad = dyn.bad_cells(check_simple=False)
    if bad.size == 0 and not (math.isfinite(e) and np.all(np.isfinite(f))):
        bad = np.array([-1])
    return e, f, bad


class _Newton:
    """The linear algebra of one topology: the Hessian's CSR pattern, its diagonal slots and
    the free degrees of freedom."""

    def __init__(self, dyn):
        self.builder = HessianBuilder(dyn)
        b = self.builder
        n = b.n
        free = np.ones(n, dtype=bool)
        free[b.held_dofs] = False
        self.free = np.flatnonzero(free)
        self.all_free = self.free.size == n
        rows = np.repeat(np.arange(n), np.diff(b.indptr))
        self.diag_slot = np.flatnonzero(rows == b.indices)

    def hessian(self, x):
        """H at x (the dynamics must have been evaluated at x) on the free dofs, CSC."""
        h = self.builder.hessian(x, evaluated=True)
        if not self.all_free:
            h = h[self.free][:, self.free]
        return h.tocsc()

    def solve(self, h, mu, rhs):
        a = h.copy()
        a.setdiag(a.diagonal() + mu)
        lu = splu(a, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                  options={"SymmetricMode": True})
        p = np.zeros(self.builder.n)
        p[self.free] = lu.solve(rhs.ravel()[self.free])
        return p.reshape(rhs.shape)


def _lbfgs(run, x, ftol, max_iter, max_step, memory):
    """relax(method="lbfgs"): the compiled loop (:mod:`vmenv.kernels.lbfgs`), returning to
    Python for T1s.  Returns (x, final status, iterations, max |F|, energies, last valid state)."""
    energies = [run.dyn.energy(x)]
    it = 0
    last_valid = (x.copy(), run.dyn, 0)
    watch_topo = None
    rearmed_at = -1
    idle = 0
    while True:
        dyn = run.dyn
        if watch_topo is not dyn.topo:
            watch_topo = dyn.topo
            watch = np.ones(dyn.edges.shape[0], dtype=np.bool_)
            held = dyn.constrained if dyn.constrained is not None else np.zeros(0, dtype=np.int64)
            nv = x.shape[0]
            mem = (np.zeros((memory, 2 * nv)), np.zeros((memory, 2 * nv)), np.zeros(memory), np.zeros(memory))
        watch[run.ineligible_edges()] = False
        mesh, params, scratch = dyn.kernel_tables()
        left = max_iter - it
        e_buf = np.empty(max(left, 1))
        ctrl = (float(ftol), int(left), float(max_step), float(ENERGY_NOISE),
                float(run.t1_threshold) if run.t1 else 0.0, LBFGS_REFRESH if dyn.tissue.periodic else 0,
                float(LBFGS_BLOCK_FLOOR))
        status, k, fmax, n_eval = kl.lbfgs_loop(x, mesh, params, scratch, held, mem, ctrl, watch, e_buf,
                                                dyn.border_seg)
        dyn.n_evals += n_eval
        it += k
        energies.extend(e_buf[:k].tolist())
        if status == kl.INVALID_START:
            run.fail("relax(method='lbfgs'): the state is invalid", it, 0.0, dyn.bad_cells(False), last_valid[0],
                     None, (it, 0, run.n_evals), "lbfgs", "raw")
        if status == kl.STUCK and run.t1 and not watch.all() and it > rearmed_at:
            # stalled while short edges were set aside: look at them again (once per stall)
            rearmed_at = it
            watch[:] = True
            watch[run.ineligible_edges()] = False
            x_new, changed, _ = run.apply_due(x, 0.0, None)
            if changed:
                x = np.ascontiguousarray(x_new)
                continue
        if status == kl.STUCK and run.t1:
            # pressed against a mesh barrier (a cell about to pinch): the event it needs, as FIRE;
            # bounded: every round either iterates (max_iter) or counts as idle
            idle = idle + 1 if k == 0 else 0
            bad = _blocking_cells(dyn, x, held, max_step) if idle <= MAX_IDLE_RESCUES else np.zeros(0, np.int64)
            if bad.size:
                x_new, changed, _ = run.rescue(x, bad, 0.0, None, probe=True)
                if changed:
                    x = np.ascontiguousarray(x_new)
                    continue
        if status != kl.T1_DUE:
            return x, status, it, fmax, energies, last_valid
        if dyn.bad_cells().size == 0:
            last_valid = (x.copy(), dyn, len(run.events))
        short = np.flatnonzero(dyn.ev[:, 2] < run.t1_threshold)
        x_new, changed, _ = run.apply_due(x, 0.0, None)
        if changed:
            x = np.ascontiguousarray(x_new)
        else:  # no valid T1 on them now: do not stop for these edges again in this topology
            watch[short] = False


def _blocking_cells(dyn, x, held, max_step):
    """The cells that stop a stuck line search: those a short step along the forces makes
    invalid or self-intersecting (the shortest such step's; none if every step is valid).
    Leaves the dynamics evaluated at x."""
    f = dyn.raw_forces(x)
    f[held] = 0.0
    big = float(np.max(np.linalg.norm(f, axis=1)))
    bad = np.zeros(0, np.int64)
    if big > 0:
        alpha = max_step / big
        for _ in range(BLOCKING_HALVINGS):
            dyn.update_geometry(x + alpha * f)
            now = dyn.bad_cells(check_simple=True)
            if not now.size:
                break
            bad = now
            alpha *= 0.5
    dyn.update_geometry(x)
    return bad


def minimize(t: Tissue, *, method: str = "lbfgs", ftol: float = 1e-8, t1: bool = True, max_iter: int = 10_000,
             t1_threshold: float | None = None, t1_length: float | None = None,
             progress: bool = False, t2: bool = True, t2_area: float | None = None) -> RelaxResult:
    """Minimise the energy until max |F| < ftol inside the engine's validity checks:
    ``method="lbfgs"`` (default) runs the compiled L-BFGS loop of :mod:`vmenv.kernels.lbfgs`,
    ``"newton"`` damped Newton steps on the sparse analytic Hessian (module docstring).

    Returns a :class:`vmenv.RelaxResult` like :func:`vmenv.relax` (``n_iter`` counts Newton
    iterations, ``energies`` the energy after each).  ``relax(t, method="newton", ...)`` calls
    this.  Raises ValueError on a geometry without an analytic Hessian (the sphere) and a
    :class:`SimulationError` if the initial state is not a valid mesh; a run that ends on an
    invalid iterate returns the last valid state it passed with ``converged=False``.
    """
    if method not in METHODS:
        raise InputError(f"relax: method must be 'fire' or one of {METHODS}, got {method!r}")
    ftol = validate.positive("ftol", ftol, where="minimize")
    max_iter = validate.integer("max_iter", max_iter, where="minimize", minimum=1)
    run = _Run(t, t1=t1, t1_threshold=t1_threshold, t1_length=t1_length, gauge="raw", check_simple=True, t2=t2,
               t2_area=t2_area, where="minimize")
    x = np.array(t.vertices, dtype=np.float64)
    if method == "lbfgs":
        run.dyn.require("supports_compiled_loop", f"relax(method={method!r})")
        x, status, it, fmax, energies, (x_ok, dyn_ok, n_ev) = _lbfgs(run, x, ftol, max_iter, MAX_STEP * run.ell,
                                                                      LBFGS_MEMORY)
        converged = status == kl.CONVERGED
        why = "" if converged else _why_stopped(run, status == kl.STUCK, max_iter, fmax)
        return finish(run, x, (x_ok, dyn_ok, n_ev), it, fmax, converged, energies, method, why)
    run.dyn.require("has_hessian", f"relax(method={method!r})")

    def held_of(dyn):
        return dyn.constrained if dyn.constrained is not None else np.zeros(0, dtype=np.int64)

    held = held_of(run.dyn)
    out = np.empty_like(x)
    e, f, bad = _energy_forces(run.dyn, x, held, out)
    if bad.size:
        run.fail("relax(method='newton'): the initial state is invalid", 0, 0.0, bad, x, None, (0, 0, run.n_evals),
                 method, "raw")
    f = f.copy()
    fmax = float(np.max(np.linalg.norm(f, axis=1)))
    energies = [e]
    lin = _Newton(run.dyn)
    mu_rel = MU_START
    max_step = MAX_STEP * run.ell
    it = 0
    bar = _RelaxBar(ftol, every=10) if progress else None
    stuck = False
    last_simple = (x.copy(), run.dyn, 0)
    e_window, f_window = e, math.inf
    stalled = False
    last_bad = None
    while fmax >= ftol and it < max_iter and not stuck:
        it += 1
        if it % NEWTON_STALL_WINDOW == 0:
            # pressed against a mesh barrier, damped Newton creeps: neither E nor |F| falls
            if e_window - e <= 1e-9 * max(abs(e), 1e-300) and fmax > 0.5 * f_window:
                stalled = True
                break
            e_window, f_window = e, fmax
        h = lin.hessian(x)  # the dynamics was last evaluated at x
        scale = float(np.median(np.abs(h.diagonal()))) or 1.0
        accepted = False
        while not accepted:
            mu = max(mu_rel, MU_MIN) * scale
            try:
                p = lin.solve(h, mu, f)
                slope = float(np.sum(f * p))
            except RuntimeError:  # exactly singular: more damping
                slope = -1.0
            if not (slope > 0 and math.isfinite(slope)):
                mu_rel *= 10.0
                if mu_rel > MU_MAX:
                    stuck = True
                    break
                continue
            big = float(np.max(np.linalg.norm(p, axis=1)))
            alpha = min(1.0, max_step / big) if big > 0 else 1.0
            full = alpha == 1.0
            for _ in range(MAX_HALVINGS):
                x_try = x + alpha * p
                e_try, f_try, bad = _energy_forces(run.dyn, x_try, held, out)
                if bad.size:
                    last_bad = bad
                else:
                    if e_try <= e - ARMIJO * alpha * slope:
                        accepted = True
                    elif e_try <= e + ENERGY_NOISE * abs(e):
                        fmax_try = float(np.max(np.linalg.norm(f_try, axis=1)))
                        accepted = fmax_try < fmax
                if accepted:
                    break
                alpha *= 0.5
                full = False
            if not accepted:
                mu_rel *= 10.0
                if mu_rel > MU_MAX:
                    stuck = True
                    break
        if not accepted:
            run.dyn.update_geometry(x)
            break
        mu_rel = mu_rel / 3.0 if full else mu_rel * 2.0
        x, e = x_try, e_try
        f = f_try.copy()
        if run.dyn.n_flagged == 0 or run.dyn.bad_cells().size == 0:  # evaluated at x
            last_simple = (x.copy(), run.dyn, len(run.events))
        if run.t1:
            x_new, changed, _ = run.apply_due(x, 0.0, None)
            if changed:
                x = x_new
                held = held_of(run.dyn)
                out = np.empty_like(x)
                e, f, _ = _energy_forces(run.dyn, x, held, out)
                f = f.copy()
                lin = _Newton(run.dyn)
                mu_rel = max(mu_rel, MU_START)
        energies.append(e)
        fmax = float(np.max(np.linalg.norm(f, axis=1)))
        if bar is not None:
            bar.show(it, fmax)
    if bar is not None:
        bar.close()
    if stalled:
        why = f"stalled: energy and max |F| did not fall over {NEWTON_STALL_WINDOW} iterations " \
              f"(E = {e:.3g}, max |F| = {fmax:.3g})" \
              + _barrier(run, last_bad if last_bad is not None else _blocking_cells(run.dyn, x, held_of(run.dyn), max_step))
    else:
        why = "" if fmax < ftol else _why_stopped(run, stuck, max_iter, fmax)
    return finish(run, x, last_simple, it, fmax, fmax < ftol, energies, method, why)


def _why_stopped(run, stuck, max_iter, fmax):
    """RelaxResult.reason of a minimisation that stopped short of ftol."""
    if not stuck:
        return f"max_iter ({max_iter}) reached with max |F| = {fmax:.3g}"
    why = f"{STUCK} at max |F| = {fmax:.3g}: the line search found no step that lowers the " \
          "energy without inverting a cell or making one self-intersecting"
    if not run.t1:
        why += " (with t1=False no neighbour exchange can resolve it; t1=True lets the cells rearrange)"
    return why
