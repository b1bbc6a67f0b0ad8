"""Layer 1: the step loops of ``integrate``, compiled: adaptive Dormand-Prince (dopri5) and
the fixed-step euler and rk4 (:func:`fixed`).

The Python loop in :mod:`vmenv.integrate` pays ~25 us of interpreter work per force
evaluation, which on a tissue of a few hundred vertices is 5-10x the kernel itself.  This
loop runs the same steps (same tableau, error norm, PI controller and validity checks, in the
same order, so the two paths agree to round-off; ``tests/test_stepper.py`` compares them) and
returns to Python only for what needs Python: a saved frame, a due T1, a rescue T1, or a
failure.  What it leaves to its caller:

- it stops *after* an accepted step that left an edge shorter than ``t1_threshold`` which is
  not marked in ``skip`` (edges known not to allow a T1), or a triangle of ``tri`` with an
  area below ``t2_area``: the caller applies the T1s and T2s (status T1_DUE for both);
- it stops after a step rejected on an invalid mesh once the step has shrunk
  ``rescue_ratio``-fold (0 disables): the caller may try a rescue T1, then checks
  :func:`~vmenv.kernels.step_control.underflow` itself;
- the scratch arrays (``ev, area, perim, flags, hp, tc``) end evaluated at the last state
  tried: the accepted ``y`` on REACHED and T1_DUE, the rejected trial otherwise.

State in and out: ``st = [t, h, err_prev, h_good, en]`` and ``cnt = [steps, rejected, evals]``.
The arguments come grouped: ``ctrl = (scale, max_steps, check_simple, t1_threshold, skip,
rescue_ratio, tri, t2_area, bseg)`` (the controls, bseg the border segments whose crossing
makes a state invalid; :func:`fixed` ignores ``scale`` and ``rescue_ratio``) and
``scene = (mesh, params, scratch, cons, vb, grad, gamma)`` (what the force pass reads).  The
step-size decisions are :mod:`vmenv.kernels.step_control`'s, as in the Python loops.

No fastmath here (the force kernel it calls keeps its own): an approximate ``pow`` in the
step controller moved a step-size-underflow decision by one step against the Python loop.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .cache import announce_if_cold
from .mesh import INVALID, bad_cells, border_crossing, evaluate, evaluate_unchecked
from .step_control import (DOPRI5_ALPHA, DOPRI5_BETA, DOPRI5_ORDER, err_memory, reject_factor, stalled, step_factor,
                           underflow)

REACHED, T1_DUE, RESCUE, UNDERFLOW, MAX_STEPS, INVALID_STEP = 0, 1, 2, 3, 4, 5

# Dormand-Prince 5(4), the one copy (vmenv.integrate's Python loop reads these too)
C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0])
A = np.zeros((7, 6))
A[1, :1] = [1 / 5]
A[2, :2] = [3 / 40, 9 / 40]
A[3, :3] = [44 / 45, -56 / 15, 32 / 9]
A[4, :4] = [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729]
A[5, :5] = [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656]
A[6, :6] = [35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84]
E = np.array([71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40])


@njit(cache=True, error_model="numpy")
def velocity(ys, out, scene):
    """dr/dt at ys into out (Dynamics.velocity), with the validity flags; returns the number
    of flagged cells.

    Border vertex b moves at ``vb[b] + grad r_b`` (a constant or an affine velocity field)."""
    mesh, params, scratch = scene[0], scene[1], scene[2]
    edges, shifts, edge_cells, ptr, he_edge, he_sign = mesh
    ka, a0, kl, l0, ext, use_ext, zpg = params
    ev, area, perim, flags, hp, tc = scratch
    nflag = evaluate(ys, edges, shifts, edge_cells, ptr, he_edge, he_sign, ka, a0, kl, l0, ext, use_ext, zpg,
                     ev, area, perim, flags, hp, tc, out)
    _borders_and_friction(ys, out, scene)
    return nflag


@njit(cache=True, error_model="numpy")
def velocity_unchecked(ys, out, scene):
    """dr/dt at ys into out without the validity flags: an inner stage, whose state is never
    accepted.  (A separate function rather than a flag: a constant flag would compile one
    specialisation per literal value.)"""
    mesh, params, scratch = scene[0], scene[1], scene[2]
    edges, shifts, edge_cells, ptr, he_edge, he_sign = mesh
    ka, a0, kl, l0, ext, use_ext, zpg = params
    ev, area, perim, flags, hp, tc = scratch
    evaluate_unchecked(ys, edges, shifts, edge_cells, ptr, he_edge, he_sign, ka, a0, kl, l0, ext, use_ext, zpg,
                       ev, area, perim, hp, tc, out)
    _borders_and_friction(ys, out, scene)


@njit(cache=True, error_model="numpy")
def _borders_and_friction(ys, out, scene):
    """The border vertices' imposed velocity, and dr/dt = F / gamma."""
    cons, vb, grad, gamma = scene[3], scene[4], scene[5], scene[6]
    for b in range(cons.shape[0]):
        i = cons[b]
        x = ys[i, 0]
        y = ys[i, 1]
        out[i, 0] = gamma * (x * grad[0, 0] + y * grad[0, 1] + vb[b, 0])
        out[i, 1] = gamma * (x * grad[1, 0] + y * grad[1, 1] + vb[b, 1])
    if gamma != 1.0:
        g = 1.0 / gamma
        for i in range(out.shape[0]):
            out[i, 0] *= g
            out[i, 1] *= g


@njit(cache=True, error_model="numpy")
def _n_bad(nflag, check_simple, mesh, scratch):
    """How many cells make the state last evaluated invalid (Dynamics.bad_cells)."""
    if nflag == 0:
        return 0
    flags = scratch[3]
    if check_simple:
        return bad_cells(mesh[3], mesh[4], mesh[5], scratch[0], flags).shape[0]
    n = 0
    for c in range(flags.shape[0]):
        n += flags[c] == INVALID
    return n


@njit(cache=True, error_model="numpy")
def _n_invalid(ys, nflag, check_simple, mesh, scratch, bseg):
    """Dynamics.bad_cells of the state ys last evaluated, as a count (the border test, when no
    cell is bad, counts 1 for a pair of crossing border segments, as bad_cells names two)."""
    n = _n_bad(nflag, check_simple, mesh, scratch)
    if n == 0 and check_simple and bseg.shape[0] > 0:
        if border_crossing(ys, bseg)[0] >= 0:
            n = 1
    return n


@njit(cache=True, error_model="numpy")
def _t1_due(ev, threshold, skip):
    for e in range(ev.shape[0]):
        if ev[e, 2] < threshold and not skip[e]:
            return True
    return False


@njit(cache=True, error_model="numpy")
def _event_due(ev, area, threshold, skip, tri, t2_area):
    """A T1 (an edge below threshold not in skip) or a T2 (a triangle of tri, the ones that
    may T2, below t2_area) is due; lengths and areas only, so the gauge cannot move it."""
    if threshold > 0.0 and _t1_due(ev, threshold, skip):
        return True
    for k in range(tri.shape[0]):
        if area[tri[k]] < t2_area:
            return True
    return False


@njit(cache=True, error_model="numpy")
def dopri5(y, ks, ys, t_target, st, cnt, ctrl, scene):
    """Adaptive steps from (st[0], y) towards t_target; ks[0] must hold dr/dt at y.

    Returns REACHED (st[0] == t_target), T1_DUE, RESCUE, UNDERFLOW or MAX_STEPS; y, ks[0],
    st and cnt are updated in place.
    """
    scale, max_steps, check_simple, t1_threshold, skip, rescue_ratio, tri, t2_area, bseg = ctrl
    mesh, scratch = scene[0], scene[2]
    ev = scratch[0]
    nv = y.shape[0]
    n_coord = 2 * nv
    t = st[0]
    h = st[1]
    err_prev = st[2]
    h_good = st[3]
    status = REACHED
    while t < t_target:
        if cnt[0] + cnt[1] >= max_steps:
            status = MAX_STEPS
            break
        last = t_target - t <= h * (1 + 1e-9)
        h_try = t_target - t if last else h
        for s in range(1, 7):
            for i in range(nv):
                ys[i, 0] = y[i, 0]
                ys[i, 1] = y[i, 1]
            for j in range(s):
                a = A[s, j]
                if a != 0.0:
                    ha = h_try * a
                    for i in range(nv):
                        ys[i, 0] += ha * ks[j, i, 0]
                        ys[i, 1] += ha * ks[j, i, 1]
            if s == 6:
                nflag = velocity(ys, ks[s], scene)
            else:
                velocity_unchecked(ys, ks[s], scene)
        cnt[2] += 6
        acc = 0.0
        finite = True
        for i in range(nv):
            for d in range(2):
                err = 0.0
                for s in range(7):
                    if E[s] != 0.0:
                        err += E[s] * ks[s, i, d]
                q = h_try * err / scale
                acc += q * q
                finite = finite and math.isfinite(ks[6, i, d])
        en = math.sqrt(acc / n_coord) if n_coord else 0.0
        n_bad = _n_invalid(ys, nflag, check_simple, mesh, scratch, bseg)
        st[4] = en
        if math.isfinite(en) and en <= 1.0 and n_bad == 0 and finite:
            t = t_target if last else t + h_try
            for i in range(nv):
                y[i, 0] = ys[i, 0]
                y[i, 1] = ys[i, 1]
                ks[0, i, 0] = ks[6, i, 0]
                ks[0, i, 1] = ks[6, i, 1]
            cnt[0] += 1
            h_good = max(0.98 * h_good, h_try)
            h_next = h_try * step_factor(en, err_prev, DOPRI5_ALPHA, DOPRI5_BETA)
            h = h_next if not last else max(h, h_next)
            err_prev = err_memory(en)
            if not last and stalled(h_try, t, cnt[0]):
                status = UNDERFLOW
                break
            if _event_due(ev, scratch[1], t1_threshold, skip, tri, t2_area):
                status = T1_DUE
                break
        else:
            cnt[1] += 1
            h = h_try * reject_factor(en, DOPRI5_ORDER)
            if n_bad > 0 and h_try < rescue_ratio * h_good:
                status = RESCUE  # the caller may try a rescue T1 before going on with the shorter h
                break
            if underflow(h, t, cnt[0], cnt[1]):
                status = UNDERFLOW
                break
    st[0] = t
    st[1] = h
    st[2] = err_prev
    st[3] = h_good
    return status


@njit(cache=True, error_model="numpy")
def fixed(y, ks, ys, n_left, h, rk4, st, cnt, ctrl, scene):
    """Up to n_left fixed steps of size h (euler, or rk4 if rk4) from (st[0], y); ks[0] must
    hold dr/dt at y.  The same operations in the same order as vmenv.integrate's _euler and
    _rk4, so both paths give the same numbers.

    Returns (status, steps taken): REACHED, T1_DUE (after the step that left a due short
    edge), INVALID_STEP (the step's end state is invalid; y is left at the last valid state,
    the scratch at the invalid one) or MAX_STEPS.
    """
    max_steps, check_simple, t1_threshold, skip, tri, t2_area = ctrl[1], ctrl[2], ctrl[3], ctrl[4], ctrl[6], ctrl[7]
    bseg = ctrl[8]
    mesh, scratch = scene[0], scene[2]
    ev = scratch[0]
    nv = y.shape[0]
    k1 = ks[0]
    done = 0
    while done < n_left:
        if cnt[0] >= max_steps:
            return MAX_STEPS, done
        t = st[0]
        if rk4:
            hh = 0.5 * h
            for i in range(nv):
                ys[i, 0] = y[i, 0] + hh * k1[i, 0]
                ys[i, 1] = y[i, 1] + hh * k1[i, 1]
            velocity_unchecked(ys, ks[1], scene)
            for i in range(nv):
                ys[i, 0] = y[i, 0] + hh * ks[1, i, 0]
                ys[i, 1] = y[i, 1] + hh * ks[1, i, 1]
            velocity_unchecked(ys, ks[2], scene)
            for i in range(nv):
                ys[i, 0] = y[i, 0] + h * ks[2, i, 0]
                ys[i, 1] = y[i, 1] + h * ks[2, i, 1]
            velocity_unchecked(ys, ks[3], scene)
            h6 = h / 6.0
            for i in range(nv):
                for d in range(2):
                    ys[i, d] = y[i, d] + h6 * (((k1[i, d] + 2.0 * ks[1, i, d]) + 2.0 * ks[2, i, d]) + ks[3, i, d])
            cnt[2] += 3
        else:
            for i in range(nv):
                ys[i, 0] = y[i, 0] + h * k1[i, 0]
                ys[i, 1] = y[i, 1] + h * k1[i, 1]
        nflag = velocity(ys, ks[4], scene)
        cnt[2] += 1
        finite = True
        for i in range(nv):
            finite = finite and math.isfinite(ks[4, i, 0]) and math.isfinite(ks[4, i, 1])
        if _n_invalid(ys, nflag, check_simple, mesh, scratch, bseg) > 0 or not finite:
            return INVALID_STEP, done
        for i in range(nv):
            y[i, 0] = ys[i, 0]
            y[i, 1] = ys[i, 1]
            k1[i, 0] = ks[4, i, 0]
            k1[i, 1] = ks[4, i, 1]
        st[0] = t + h
        cnt[0] += 1
        done += 1
        if _event_due(ev, scratch[1], t1_threshold, skip, tri, t2_area):
            return T1_DUE, done
    return REACHED, done


# the first call compiles this (and what it calls) when numba's cache is cold: say so, once
announce_if_cold(dopri5)
