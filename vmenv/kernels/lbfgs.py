"""Layer 1: the compiled L-BFGS loop of ``relax(method="lbfgs")`` (numba, arrays in / out).

Limited-memory BFGS (Nocedal 1980; two-loop recursion) on the planar energy with the force
kernel :func:`vmenv.kernels.mesh.evaluate`.  The initial inverse Hessian is ``gamma P`` with
``gamma = s.y / y.P y``: ``P`` the inverse of the Hessian's 2x2 diagonal vertex blocks
(:func:`block_preconditioner`, refreshed every ``refresh`` iterations), or ``P = I`` with
``refresh = 0``.  Near a minimum of a disordered solid the softest Hessian modes are single
vertices (participation ~1 vertex of 3,200, eigenvalues 1e-5 to 1e-4 against ~1e-3 for the
softest extended mode): with ``gamma I`` they set the tail's rate, the blocks remove them
(at 1,600 cells, p0 = 3.6: 470 iterations to max |F| < 1e-8 instead of 860 to 3,100).  The
line search keeps the mesh valid:

- a trial state with an inverted or degenerate cell (``INVALID`` flag) is never accepted,
  nor, as in FIRE, one with a self-intersecting cell or a border that crosses itself (tested
  on the step about to be accepted only: a floppy tissue otherwise slides through
  self-intersecting shapes onto a zero-energy state that is not a mesh);
- the step is accepted on the Armijo condition on the energy, or, when the energy change is
  below its round-off (``noise`` relative), if the energy stays within round-off and the
  trapezoid estimate of its change, ``-alpha/2 (F.p + F_try.p)`` (exact to O(alpha^3), free
  of the energy's round-off), passes Armijo: this is what lets it reach max |F| of 1e-8 and
  below, where scipy's L-BFGS-B stops ("relative reduction of f") because the energy no
  longer resolves its steps (the test before, "|F| falls", rejected the steps along which
  L-BFGS lets |F| rise for a while: 13 % more iterations at 1,600 cells);
- no vertex moves by more than ``max_step`` in one step;
- a pair with ``s.y <= 0`` is not stored; when no step along the L-BFGS direction is accepted
  the memory is dropped and steepest descent is tried before giving up.

It returns to Python (status) when converged, when a watched edge gets shorter than the T1
threshold, when the line search fails and at ``max_iter``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .hessian import diagonal_blocks
from .mesh import FASTMATH, INVALID, energy_from, evaluate
from .stepper import _n_invalid

CONVERGED, MAX_ITER, T1_DUE, STUCK, INVALID_START = 0, 1, 2, 3, 4
ARMIJO = 1e-4
MAX_HALVINGS = 30


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _state(x, mesh, params, scratch, held, f):
    """(E, max |F|^2, |F|^2, any cell INVALID) at x; f = -dE/dr with held vertices zeroed."""
    edges, shifts, edge_cells, ptr, he_edge, he_sign = mesh
    ka, a0, kl, l0, ext, use_ext, zpg = params
    ev, area, perim, flags, hp, tc = scratch
    nflag = evaluate(x, edges, shifts, edge_cells, ptr, he_edge, he_sign, ka, a0, kl, l0, ext, use_ext, zpg,
                     ev, area, perim, flags, hp, tc, f)
    for k in range(held.shape[0]):
        f[held[k], 0] = 0.0
        f[held[k], 1] = 0.0
    invalid = False
    if nflag > 0:
        for c in range(flags.shape[0]):
            if flags[c] == INVALID:
                invalid = True
                break
    e = energy_from(area, perim, ka, a0, kl, l0, ev, ext, use_ext)
    fm = 0.0
    f2 = 0.0
    for i in range(f.shape[0]):
        q = f[i, 0] * f[i, 0] + f[i, 1] * f[i, 1]
        f2 += q
        fm = max(fm, q)
    if not (math.isfinite(e) and math.isfinite(f2)):
        invalid = True
    return e, fm, f2, invalid


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _dot(a, b):
    s = 0.0
    for i in range(a.shape[0]):
        s += a[i, 0] * b[i, 0] + a[i, 1] * b[i, 1]
    return s


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def block_preconditioner(mesh, params, scratch, held, blocks, pinv, floor_rel):
    """pinv[v] = the inverse of the 2x2 diagonal Hessian block of vertex v at the state last
    evaluated, made positive definite: its eigenvalues replaced by their absolute values and
    floored at floor_rel times the mean trace / 2 (a far-from-minimum block can be
    indefinite or singular); zero for held vertices."""
    edges, shifts, edge_cells, ptr, he_edge, he_sign = mesh
    ka, a0, kl, l0, ext, use_ext, zpg = params
    ev, area, perim = scratch[0], scratch[1], scratch[2]
    diagonal_blocks(ptr, he_edge, he_sign, edges, ev, area, perim, ka, a0, kl, l0, ext, use_ext, blocks)
    n = blocks.shape[0]
    tr = 0.0
    for v in range(n):
        tr += abs(blocks[v, 0, 0]) + abs(blocks[v, 1, 1])
    floor = floor_rel * tr / (2.0 * n) if tr > 0.0 else 1.0
    for v in range(n):
        a = blocks[v, 0, 0]
        b = blocks[v, 0, 1]
        d = blocks[v, 1, 1]
        half = 0.5 * (a + d)
        r = math.sqrt(0.25 * (a - d) * (a - d) + b * b)
        l1 = max(abs(half + r), floor)
        l2 = max(abs(half - r), floor)
        # eigenvector of l1: (b, l1_raw - a) or, for a diagonal block, the larger axis
        if r > 0.0:
            ux = b
            uy = (half + r) - a
            nu = math.hypot(ux, uy)
            if nu == 0.0:
                ux, uy = 1.0, 0.0
            else:
                ux /= nu
                uy /= nu
        else:
            ux, uy = 1.0, 0.0
        i1 = 1.0 / l1
        i2 = 1.0 / l2
        pinv[v, 0] = i1 * ux * ux + i2 * uy * uy
        pinv[v, 1] = (i1 - i2) * ux * uy
        pinv[v, 2] = i1 * uy * uy + i2 * ux * ux
    for k in range(held.shape[0]):
        pinv[held[k], 0] = 0.0
        pinv[held[k], 1] = 0.0
        pinv[held[k], 2] = 0.0


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _min_watched(ev, watch):
    m = math.inf
    for e in range(ev.shape[0]):
        if watch[e] and ev[e, 2] < m:
            m = ev[e, 2]
    return m


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def lbfgs_loop(x, mesh, params, scratch, held, memory, ctrl, watch, energies, bseg):
    """Minimise from x (overwritten with the result) until max |F| < ftol.

    ``memory = (S, Y, rho, alpha_k)``: (m, 2 Nv), (m, 2 Nv), (m,), (m,) work arrays;
    ``ctrl = (ftol, max_iter, max_step, noise, t1_threshold, refresh, floor_rel)``
    (t1_threshold <= 0: no T1 watch; refresh: iterations between preconditioner refreshes,
    0 for none; floor_rel: see :func:`block_preconditioner`); ``watch[e]``: edge e may
    stop the loop for a T1; ``energies``: the energy after each iteration (its length bounds
    max_iter); ``bseg``: the border segments (none when periodic), tested for crossings.
    Returns (status, iterations, max |F|, force evaluations).
    """
    S, Y, rho, ak = memory
    ftol, max_iter, max_step, noise, t1_threshold, refresh, floor_rel = ctrl
    m = S.shape[0]
    n = x.shape[0]
    nd = 2 * n
    f = np.empty((n, 2))
    f_try = np.empty((n, 2))
    x_try = np.empty((n, 2))
    p = np.empty((n, 2))
    ev = scratch[0]
    e, fm, f2, invalid = _state(x, mesh, params, scratch, held, f)
    n_eval = 1
    if invalid:
        return INVALID_START, 0, math.sqrt(fm), n_eval
    blocks = np.empty((n, 2, 2))
    pinv = np.empty((n, 3))
    if refresh > 0:
        block_preconditioner(mesh, params, scratch, held, blocks, pinv, floor_rel)
    else:
        for v in range(n):
            pinv[v, 0] = 1.0
            pinv[v, 1] = 0.0
            pinv[v, 2] = 1.0
    ftol2 = ftol * ftol
    n_mem = 0
    newest = -1
    gamma = 0.0
    it = 0
    while fm >= ftol2:
        if it >= max_iter:
            return MAX_ITER, it, math.sqrt(fm), n_eval
        # two-loop recursion on flat views, p = H_k F (a descent direction, F = -grad E); each
        # axpy is fused with the next pair's dot product: one pass over p per stored pair and
        # loop (25 % faster at 1,600 cells than separate passes, measured)
        pf = p.reshape(-1)
        ff = f.reshape(-1)
        for i in range(nd):
            pf[i] = ff[i]
        a = 0.0
        b = 0.0
        if n_mem > 0:
            s0 = S[newest]
            acc = 0.0
            for i in range(nd):
                acc += s0[i] * pf[i]
            a = rho[newest] * acc
        oldest = (newest - n_mem + 1) % m
        for k in range(n_mem):
            j = (newest - k) % m
            ak[j] = a
            yj = Y[j]
            acc = 0.0
            if k + 1 < n_mem:
                jn = (newest - k - 1) % m
                sn = S[jn]
                for i in range(nd):
                    q = pf[i] - a * yj[i]
                    pf[i] = q
                    acc += sn[i] * q
                a = rho[jn] * acc
            else:  # the last pair: apply H_0 = gamma P and start loop 2 (oldest y)
                yo = Y[oldest]
                for v in range(n):
                    qx = pf[2 * v] - a * yj[2 * v]
                    qy = pf[2 * v + 1] - a * yj[2 * v + 1]
                    rx = gamma * (pinv[v, 0] * qx + pinv[v, 1] * qy)
                    ry = gamma * (pinv[v, 1] * qx + pinv[v, 2] * qy)
                    pf[2 * v] = rx
                    pf[2 * v + 1] = ry
                    acc += yo[2 * v] * rx + yo[2 * v + 1] * ry
                b = ak[oldest] - rho[oldest] * acc
        for k in range(n_mem - 1, -1, -1):
            j = (newest - k) % m
            sj = S[j]
            if k > 0:
                jn = (newest - k + 1) % m
                yn = Y[jn]
                acc = 0.0
                for i in range(nd):
                    q = pf[i] + b * sj[i]
                    pf[i] = q
                    acc += yn[i] * q
                b = ak[jn] - rho[jn] * acc
            else:
                for i in range(nd):
                    pf[i] += b * sj[i]
        slope = _dot(f, p)  # -dE/dalpha at alpha = 0
        if not (slope > 0.0) or n_mem == 0:
            # no memory, or not a descent direction: steepest descent, scaled to max_step / 10
            n_mem = 0
            s_fd = gamma if gamma > 0.0 else 0.1 * max_step / math.sqrt(fm)
            for i in range(n):
                p[i, 0] = s_fd * f[i, 0]
                p[i, 1] = s_fd * f[i, 1]
            slope = s_fd * f2
        big = 0.0
        for i in range(n):
            big = max(big, p[i, 0] * p[i, 0] + p[i, 1] * p[i, 1])
        big = math.sqrt(big)
        alpha = 1.0 if big <= max_step else max_step / big
        accepted = False
        for _ in range(MAX_HALVINGS):
            for i in range(n):
                x_try[i, 0] = x[i, 0] + alpha * p[i, 0]
                x_try[i, 1] = x[i, 1] + alpha * p[i, 1]
            e_t, fm_t, f2_t, inv_t = _state(x_try, mesh, params, scratch, held, f_try)
            n_eval += 1
            if not inv_t:
                if e_t <= e - ARMIJO * alpha * slope:
                    accepted = True
                elif e_t <= e + noise * abs(e):
                    # E no longer resolves the step: Armijo on the trapezoid estimate of its
                    # change, -alpha/2 (F.p + F_try.p), exact to O(alpha^3) and free of round-off
                    accepted = _dot(f_try, p) >= -(1.0 - 2.0 * ARMIJO) * slope
            if accepted and _n_invalid(x_try, 1, True, mesh, scratch, bseg) > 0:
                accepted = False
            if accepted:
                break
            alpha *= 0.5
        if not accepted:
            if n_mem > 0:
                n_mem = 0  # drop the memory, try steepest descent (f is still the force at x)
                gamma = 0.0
                continue
            e, fm, f2, invalid = _state(x, mesh, params, scratch, held, f)  # leave scratch at x
            return STUCK, it, math.sqrt(fm), n_eval + 1
        it += 1
        # s = x_try - x, y = grad_new - grad_old = f - f_try
        nxt = (newest + 1) % m
        sy = 0.0
        sn = S[nxt]
        yn = Y[nxt]
        xf = x.reshape(-1)
        xt = x_try.reshape(-1)
        ft = f_try.reshape(-1)
        ff = f.reshape(-1)
        for i in range(nd):
            s_ = xt[i] - xf[i]
            y_ = ff[i] - ft[i]
            sn[i] = s_
            yn[i] = y_
            sy += s_ * y_
            xf[i] = xt[i]
            ff[i] = ft[i]
        if refresh > 0 and it % refresh == 0:
            block_preconditioner(mesh, params, scratch, held, blocks, pinv, floor_rel)  # scratch is at x
        yy = 0.0  # y.P y, P the preconditioner
        for v in range(n):
            yx = yn[2 * v]
            yv = yn[2 * v + 1]
            yy += yx * (pinv[v, 0] * yx + pinv[v, 1] * yv) + yv * (pinv[v, 1] * yx + pinv[v, 2] * yv)
        if sy > 1e-300 and yy > 0.0:
            rho[nxt] = 1.0 / sy
            newest = nxt
            n_mem = min(n_mem + 1, m)
            gamma = sy / yy
        e, fm, f2 = e_t, fm_t, f2_t
        energies[it - 1] = e
        if t1_threshold > 0.0 and _min_watched(ev, watch) < t1_threshold:
            return T1_DUE, it, math.sqrt(fm), n_eval
    return CONVERGED, it, math.sqrt(fm), n_eval
