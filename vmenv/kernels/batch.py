"""Layer 1: fused control-step kernels for the Gymnasium environments.

One call applies the agent's parameter move, advances a tissue by several explicit substeps
(Euler or RK4), checks every new state for validity, looks for T1 candidates and computes the invariant statistics of the
final state, all without returning to Python.  :func:`advance_batch` does the same for many
tissues whose tables have the same sizes (e.g. periodic Voronoi tissues with the same number
of cells: Nv = 2 Nc, Ne = 3 Nc always, and a T1 keeps every size), so a batched
environment pays one dispatch per control step for all its tissues.

The per-state work reuses :mod:`vmenv.kernels.mesh` (``evaluate``, ``bad_cells``) from inside
numba.  A T1 is not applied here: topology rebuilding stays in :mod:`vmenv.tissue.surgery`.  When
an eligible short edge appears the kernel stops that tissue with ``T1_DUE`` after the substep
that made it short (the same moment :func:`vmenv.integrate` applies T1s), the caller applies
the T1 and calls again for the remaining substeps.

Packed arrays (one leading batch axis ``b``):

- ``params (B, 4, Nc)``: K_A, A0, K_L, L0.
- ``work_c (B, 6, Nc)``: area, perimeter, P/2, K_L (L - L0), relative pressure, sort scratch.
- ``work_v (B, 7, Nv, 2)``: force, k1, k2, k3, k4, stage positions, last valid positions.
- ``icfg``: method, use_ext, zpg, use_fixed, need (bit mask of the statistics wanted),
  n_groups, action mode, gauge_fixed, phase.  ``fcfg``: dt, duration of a control step.
- ``actions (B, 2k)``, ``acfg``: kappa_step, B_step, log K_A min, log K_A max, B_contrast.
- ``result (B, 3)``: status, substeps done (accumulated), first bad cell (or -1).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .mesh import FASTMATH, bad_cells, evaluate

DONE, T1_DUE, FAILED, BAD_ACTION = 0, 1, 2, 3
EULER, RK4 = 0, 1
METHOD_CODES = {"euler": EULER, "rk4": RK4}

# bits of ``need``: which optional statistics to compute
NEED_PRESSURE, NEED_STRESS, NEED_ELONGATION, NEED_GROUPS = 1, 2, 4, 8

# layout of the statistics vector (see vmenv.envs.observations for units and bounds)
Q_MEAN, Q_STD, AREA_CV = 0, 1, 2
DP_Q = 3  # 5 quantiles of the relative pressure: 5, 25, 50, 75, 95 %
SIGMA_XX, SIGMA_YY, SIGMA_XY = 8, 9, 10
ELONGATION = 11
SIDES = 12  # fractions of cells with <= 4, 5, 6, 7, >= 8 sides
T1_RATE = 17
GROUP_DP = 18  # mean relative pressure of each group
N_BASE_STATS = 18
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _forces(verts, edges, shifts, edge_cells, ptr, he_edge, he_sign, params, ext, use_ext, zpg,
            fixed, use_fixed, ev, flags, work_c, out):
    """Forces at verts (held vertices get none); returns the number of flagged cells."""
    nflag = evaluate(verts, edges, shifts, edge_cells, ptr, he_edge, he_sign, params[0], params[1],
                     params[2], params[3], ext, use_ext, zpg, ev, work_c[0], work_c[1], flags,
                     work_c[2], work_c[3], out)
    if use_fixed:
        for i in range(verts.shape[0]):
            if fixed[i]:
                out[i, 0] = 0.0
                out[i, 1] = 0.0
    return nflag


@njit(cache=True, error_model="numpy")
def _first_bad(nflag, ptr, he_edge, he_sign, ev, flags):
    """First invalid or self-intersecting cell, or -1; the full test runs only on flagged cells."""
    if nflag == 0:
        return -1
    bad = bad_cells(ptr, he_edge, he_sign, ev, flags)
    if bad.size == 0:
        return -1
    return bad[0]


@njit(cache=True, error_model="numpy")
def t1_due(edges, edge_cells, ptr, ev, t1_ok, threshold):
    """True when an edge shorter than threshold could take a T1: a bulk edge between two
    three-fold, non-border vertices whose cells have at least four sides each (the rule of
    :func:`vmenv.tissue.surgery.apply_t1`)."""
    for e in range(edges.shape[0]):
        if ev[e, 2] < threshold:
            cl = edge_cells[e, 0]
            cr = edge_cells[e, 1]
            if cr < 0 or not (t1_ok[edges[e, 0]] and t1_ok[edges[e, 1]]):
                continue
            if ptr[cl + 1] - ptr[cl] >= 4 and ptr[cr + 1] - ptr[cr] >= 4:
                return True
    return False


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def advance(verts, edges, shifts, edge_cells, ptr, he_edge, he_sign, params, ext, fixed, t1_ok,
            n_sub, t1_threshold, icfg, fcfg, ev, flags, work_c, work_v):
    """Up to n_sub explicit substeps of one tissue, in place.

    Returns (status, substeps done, first bad cell).  On DONE and T1_DUE, verts is the new
    state and ev/work_c hold its geometry and stresses.  On FAILED, verts is restored to the
    last valid state (and re-evaluated) so the caller can still observe it.
    """
    method = icfg[0]
    use_ext = icfg[1] != 0
    zpg = icfg[2] != 0
    use_fixed = icfg[3] != 0
    dt = fcfg[0]
    f = work_v[0]
    k1 = work_v[1]
    k2 = work_v[2]
    k3 = work_v[3]
    k4 = work_v[4]
    ys = work_v[5]
    y0 = work_v[6]
    nv = verts.shape[0]
    nflag = _forces(verts, edges, shifts, edge_cells, ptr, he_edge, he_sign, params, ext, use_ext, zpg,
                    fixed, use_fixed, ev, flags, work_c, f)
    bad = _first_bad(nflag, ptr, he_edge, he_sign, ev, flags)
    if bad >= 0:
        return FAILED, 0, bad
    for s in range(n_sub):
        for i in range(nv):
            y0[i, 0] = verts[i, 0]
            y0[i, 1] = verts[i, 1]
        if method == EULER:
            for i in range(nv):
                verts[i, 0] += dt * f[i, 0]
                verts[i, 1] += dt * f[i, 1]
        else:
            for i in range(nv):
                k1[i, 0] = f[i, 0]
                k1[i, 1] = f[i, 1]
                ys[i, 0] = y0[i, 0] + 0.5 * dt * k1[i, 0]
                ys[i, 1] = y0[i, 1] + 0.5 * dt * k1[i, 1]
            _forces(ys, edges, shifts, edge_cells, ptr, he_edge, he_sign, params, ext, use_ext, zpg,
                    fixed, use_fixed, ev, flags, work_c, k2)
            for i in range(nv):
                ys[i, 0] = y0[i, 0] + 0.5 * dt * k2[i, 0]
                ys[i, 1] = y0[i, 1] + 0.5 * dt * k2[i, 1]
            _forces(ys, edges, shifts, edge_cells, ptr, he_edge, he_sign, params, ext, use_ext, zpg,
                    fixed, use_fixed, ev, flags, work_c, k3)
            for i in range(nv):
                ys[i, 0] = y0[i, 0] + dt * k3[i, 0]
                ys[i, 1] = y0[i, 1] + dt * k3[i, 1]
            _forces(ys, edges, shifts, edge_cells, ptr, he_edge, he_sign, params, ext, use_ext, zpg,
                    fixed, use_fixed, ev, flags, work_c, k4)
            h6 = dt / 6.0
            for i in range(nv):
                verts[i, 0] = y0[i, 0] + h6 * (k1[i, 0] + 2.0 * k2[i, 0] + 2.0 * k3[i, 0] + k4[i, 0])
                verts[i, 1] = y0[i, 1] + h6 * (k1[i, 1] + 2.0 * k2[i, 1] + 2.0 * k3[i, 1] + k4[i, 1])
        nflag = _forces(verts, edges, shifts, edge_cells, ptr, he_edge, he_sign, params, ext, use_ext, zpg,
                        fixed, use_fixed, ev, flags, work_c, f)
        bad = _first_bad(nflag, ptr, he_edge, he_sign, ev, flags)
        if bad >= 0:
            for i in range(nv):
                verts[i, 0] = y0[i, 0]
                verts[i, 1] = y0[i, 1]
            _forces(verts, edges, shifts, edge_cells, ptr, he_edge, he_sign, params, ext, use_ext, zpg,
                    fixed, use_fixed, ev, flags, work_c, f)
            return FAILED, s, bad
        if t1_threshold > 0.0 and t1_due(edges, edge_cells, ptr, ev, t1_ok, t1_threshold):
            return T1_DUE, s + 1, -1
    return DONE, n_sub, -1


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _quantile_sorted(a, q):
    """numpy's default ('linear') quantile of a sorted array."""
    pos = q * (a.shape[0] - 1)
    lo = int(math.floor(pos))
    hi = min(lo + 1, a.shape[0] - 1)
    w = pos - lo
    return a[lo] + w * (a[hi] - a[lo])


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def observe(ptr, he_edge, edges, edge_cells, ev, work_c, ext, use_ext, need, groups, n_groups, t1_rate, out):
    """Invariant statistics of the state last evaluated (ev and work_c) into out.

    Only gauge-invariant quantities enter: shapes, areas, relative pressures
    dP_c = P_c - <P_c> and the stress with dP_c in its isotropic part.
    """
    area = work_c[0]
    perim = work_c[1]
    hp = work_c[2]
    tc = work_c[3]
    dp = work_c[4]
    srt = work_c[5]
    nc = area.shape[0]
    qs = 0.0
    qq = 0.0
    a_s = 0.0
    aa = 0.0
    ps = 0.0
    for c in range(nc):
        q = perim[c] / math.sqrt(area[c])
        qs += q
        qq += q * q
        a_s += area[c]
        aa += area[c] * area[c]
        ps += 2.0 * hp[c]
    qm = qs / nc
    am = a_s / nc
    pm = ps / nc
    out[Q_MEAN] = qm
    out[Q_STD] = math.sqrt(max(qq / nc - qm * qm, 0.0))
    out[AREA_CV] = math.sqrt(max(aa / nc - am * am, 0.0)) / am
    for c in range(nc):
        dp[c] = 2.0 * hp[c] - pm
    for k in range(5):
        out[DP_Q + k] = 0.0
    if need & NEED_PRESSURE:
        for c in range(nc):
            srt[c] = dp[c]
        srt.sort()
        for k in range(5):
            out[DP_Q + k] = _quantile_sorted(srt, QUANTILES[k])
    sxx = 0.0
    syy = 0.0
    sxy = 0.0
    if need & NEED_STRESS:
        # area-weighted mean of sigma_c = -dP_c I + 1/(2 A_c) sum_k T_k l_k l_k / l_k: every
        # edge enters once per cell it bounds
        iso = 0.0
        for c in range(nc):
            iso -= area[c] * dp[c]
        for e in range(edges.shape[0]):
            cl = edge_cells[e, 0]
            cr = edge_cells[e, 1]
            t = tc[cl]
            mult = 1.0
            if cr >= 0:
                t += tc[cr]
                mult = 2.0
            if use_ext:
                t += ext[e]
            w = 0.5 * mult * t * ev[e, 3]
            dx = ev[e, 0]
            dy = ev[e, 1]
            sxx += w * dx * dx
            syy += w * dy * dy
            sxy += w * dx * dy
        sxx = (sxx + iso) / a_s
        syy = (syy + iso) / a_s
        sxy = sxy / a_s
    out[SIGMA_XX] = sxx
    out[SIGMA_YY] = syy
    out[SIGMA_XY] = sxy
    el = 0.0
    if need & NEED_ELONGATION:
        for c in range(nc):
            gxx = 0.0
            gxy = 0.0
            gyy = 0.0
            for h in range(ptr[c], ptr[c + 1]):
                e = he_edge[h]
                il = ev[e, 3]
                dx = ev[e, 0]
                dy = ev[e, 1]
                gxx += dx * dx * il
                gxy += dx * dy * il
                gyy += dy * dy * il
            el += math.sqrt((gxx - gyy) ** 2 + 4.0 * gxy * gxy) / (gxx + gyy)
        el /= nc
    out[ELONGATION] = el
    for k in range(5):
        out[SIDES + k] = 0.0
    for c in range(nc):
        n = ptr[c + 1] - ptr[c]
        k = min(max(n - 4, 0), 4)
        out[SIDES + k] += 1.0 / nc
    out[T1_RATE] = t1_rate
    if need & NEED_GROUPS:
        for g in range(n_groups):
            out[GROUP_DP + g] = 0.0
        cnt = np.zeros(n_groups)
        for c in range(nc):
            out[GROUP_DP + groups[c]] += dp[c]
            cnt[groups[c]] += 1.0
        for g in range(n_groups):
            if cnt[g] > 0:
                out[GROUP_DP + g] /= cnt[g]


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def apply_action(action, mode, groups, params, b_scale, acfg, gauge_fixed, scratch):
    """Gauge-commuting parameter move of one tissue (see :mod:`vmenv.envs.actions`); returns
    the pure-gauge fraction of the move.

    kappa_c = log K_Ac += kappa_step u_g(c) (clipped to [log_lo, log_hi]); B_c = K_Ac A0c +=
    B_step b_scale v_g(c) (contrasts B_c - <B> clipped to +-B_contrast b_scale); A0c = B_c / K_Ac.
    mode 0: one channel pair for all cells, 1: one per group, 2: one per cell.
    """
    k = action.shape[0] // 2
    nc = params.shape[1]
    kappa_step = acfg[0]
    b_step = acfg[1] * b_scale
    lo = acfg[2]
    hi = acfg[3]
    lim = acfg[4] * b_scale
    v = scratch[0]
    bb = scratch[1]
    vs = 0.0
    norm2 = 0.0
    for c in range(nc):
        g = 0
        if mode == 1:
            g = groups[c]
        elif mode == 2:
            g = c
        u = min(max(action[g], -1.0), 1.0)
        vc = min(max(action[k + g], -1.0), 1.0)
        v[c] = vc
        vs += vc
        norm2 += u * u + vc * vc
        kap = math.log(params[0, c]) + kappa_step * u
        kap = min(max(kap, lo), hi)
        bb[c] = params[0, c] * params[1, c]
        params[0, c] = math.exp(kap)
    vm = vs / nc
    frac = nc * vm * vm / norm2 if norm2 > 0.0 else 0.0
    shift = vm if gauge_fixed else 0.0
    bm = 0.0
    for c in range(nc):
        bb[c] += b_step * (v[c] - shift)
        bm += bb[c]
    bm /= nc
    for c in range(nc):
        # only the contrast B_c - <B> is clipped, so a common shift (the gauge) passes through
        d = min(max(bb[c] - bm, -lim), lim)
        params[1, c] = (bm + d) / params[0, c]
    return frac


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def advance_batch(active, n_sub, verts, edges, shifts, edge_cells, ptr, he_edge, he_sign, params, ext, fixed,
                  t1_ok, t1_threshold, t1_count, groups, icfg, fcfg, ev, flags, work_c, work_v, stats, result,
                  actions, acfg, b_scale, frac):
    """One control step (or the rest of one) for every active tissue b.

    icfg[8] is the phase: 1 a new control step with actions (non-finite actions stop
    everything with BAD_ACTION before any change), 2 a new step without actions, 0 the rest
    of a step after a T1.  A new step resets result[b, 1] and t1_count[b].  Then
    :func:`advance` (n_sub[b] substeps) and, unless a T1 is due, :func:`observe`.
    result[b] = (status, substeps done so far in this control step, first bad cell).
    """
    use_ext = icfg[1] != 0
    need = icfg[4]
    n_groups = icfg[5]
    amode = icfg[6]
    gauge_fixed = icfg[7] != 0
    phase = icfg[8]
    nb = verts.shape[0]
    if phase == 1:
        for b in range(nb):
            if active[b]:
                for j in range(actions.shape[1]):
                    if not math.isfinite(actions[b, j]):
                        result[b, 0] = BAD_ACTION
                        return
    for b in range(nb):
        if not active[b]:
            continue
        if phase != 0:
            result[b, 1] = 0
            t1_count[b] = 0.0
        if phase == 1:
            frac[b] = apply_action(actions[b], amode, groups[b], params[b], b_scale[b], acfg, gauge_fixed,
                                   work_c[b, 4:])
        st, done, bad = advance(verts[b], edges[b], shifts[b], edge_cells[b], ptr[b], he_edge[b], he_sign[b],
                                params[b], ext[b], fixed[b], t1_ok[b], n_sub[b], t1_threshold[b], icfg, fcfg,
                                ev[b], flags[b], work_c[b], work_v[b])
        result[b, 0] = st
        result[b, 1] += done
        result[b, 2] = bad
        if st != T1_DUE:
            rate = t1_count[b] / (params.shape[2] * fcfg[1])  # T1s per cell per unit time
            observe(ptr[b], he_edge[b], edges[b], edge_cells[b], ev[b], work_c[b], ext[b], use_ext, need,
                    groups[b], n_groups, rate, stats[b])
