"""Layer 7: the compiled control step of the environments, on the engine's own step loop.

:func:`control_step` does everything one control step needs for a batch of tissues in one
call: it applies the agent's move to K_A and A0 (:func:`apply_action`), advances each tissue
``n_sub`` fixed steps with :func:`vmenv.kernels.stepper.fixed` (the loop ``vmenv.integrate``
runs for ``method="euler"``/``"rk4"``: gamma, fixed and driven borders with an affine border
velocity, line tension, the validity checks), computes the invariant statistics of the final
state (:func:`observe`), the scaled observation and the reward.  There is no second
integrator here: the physics is the engine's.

Topological events: the engine's loop stops after a step that left a short edge not known
to be ineligible, or a triangle below its T2 area (``T1_DUE``); the caller applies them in
Python through the engine's hand-off (:meth:`vmenv.dynamics.events.TopologyEvents.apply_due`:
the one T1 rule of :mod:`vmenv.tissue.surgery`, border and corner T1s, T2s) and calls again
with phase ``RESUME`` for the rest of the control step.

Tissues of different sizes share a batch: the tables are padded to the largest tissue and
``sizes[b] = (Nv, Ne, Nc, half-edges, border vertices, use_ext, triangles that may T2, border
segments)`` says
how much of each row is tissue b's.  Every tissue has its own box (in its periodic shifts),
gamma, border velocity, T1 threshold and T2 area.  Actions address cells through
``slot[b, c]``, the action channel of cell c (0; its group; its index among the episode's
starting cells), so a cell keeps its channel when a T2 removes another.

The statistics vector (float64, ``N_BASE_STATS + n_groups + n_goal`` entries): the layout
constants below; the last ``n_goal`` entries hold the task's per-episode goal (written at
reset, never by the kernel), so observation and reward are plain selections of one vector.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ..kernels import stepper
from ..kernels.cache import announce_if_cold
from ..kernels.mesh import FASTMATH, bad_cells

# status codes in result[b, 0]
DONE, T1_DUE, FAILED, BAD_ACTION = 0, 1, 2, 3
# phases (icfg[PHASE])
RESUME, ACT, EVALUATE = 0, 1, 2
METHOD_CODES = {"euler": 0, "rk4": 1}

# icfg layout
# (the step budget comes as data: a constant in the call would compile a second copy of the loop)
I_MODE, I_GAUGE_FIXED, I_RK4, I_NEED, I_NGROUPS, I_PHASE, I_NSUB, I_ZPG, I_CHECK, I_HOLD, I_MAX_STEPS = range(11)
# fcfg layout
F_H, F_CONTROL_TIME, F_KAPPA_STEP, F_B_STEP, F_LOG_LO, F_LOG_HI, F_B_CONTRAST, F_ACTION_COST, F_INV_RSCALE, \
    F_RCLIP, F_TOL = range(11)
# per-tissue float table fb (B, 7): gamma, T1 threshold, b_scale, T1 count in this control step,
# consecutive steps within tolerance, T2 area, T2 count in this control step
B_GAMMA, B_THR, B_SCALE, B_T1, B_HOLD, B_T2AREA, B_T2 = range(7)
N_FB = 7
# per-tissue outputs fout (B, 6): reward, success (held for icfg[I_HOLD] steps; 0/1), pure-gauge
# fraction, action cost, error, within tolerance this step (0/1)
O_REWARD, O_SUCCESS, O_FRAC, O_COST, O_ERR, O_WITHIN = range(6)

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
MAX_STEPS = 1 << 62
PARALLEL_SHARES = 32  # control_step_parallel cuts the batch into this many shares for the threads


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _quantile_sorted(a, q):
    """numpy's default ('linear') quantile of a sorted array."""
    pos = q * (a.shape[0] - 1)
    lo = int(math.floor(pos))
    hi = min(lo + 1, a.shape[0] - 1)
    w = pos - lo
    return a[lo] + w * (a[hi] - a[lo])


@njit(cache=True, error_model="numpy")
def _shell_sort(a):
    """Sort a in place (Shell's method, Ciura's gaps): the same sorted array as np.sort for
    finite values, and a small function where numba's quicksort compiles for seconds at a
    cold start."""
    n = a.shape[0]
    gap = 1
    while gap * 9 // 4 + 1 < n:
        gap = gap * 9 // 4 + 1  # 1, 3, 7, 16, 37, 84, ... (Ciura's sequence grows by ~2.25)
    while gap >= 1:
        for i in range(gap, n):
            x = a[i]
            j = i
            while j >= gap and a[j - gap] > x:
                a[j] = a[j - gap]
                j -= gap
            a[j] = x
        gap = 1 if gap == 2 else gap * 4 // 9
        if gap == 0:
            break
    return a


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def observe(ptr, he_edge, edges, edge_cells, ev, area, perim, hp, tc, dp, srt, ext, use_ext, need, groups,
            n_groups, t1_rate, out):
    """Invariant statistics of the state last evaluated (ev, area, perim, hp, tc) into out.

    Only gauge-invariant quantities enter: shapes, areas, relative pressures
    dP_c = P_c - <P_c> and the stress with dP_c in its isotropic part.
    """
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
        _shell_sort(srt)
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
        for g in range(n_groups):  # one pass per (of few) groups: no scratch array to allocate
            total = 0.0
            count = 0.0
            for c in range(nc):
                if groups[c] == g:
                    total += dp[c]
                    count += 1.0
            out[GROUP_DP + g] = total / count if count > 0 else 0.0


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def apply_action(action, slot, ka, a0, b_scale, kappa_step, b_step_rel, lo, hi, contrast, gauge_fixed, v, bb):
    """Gauge-commuting parameter move of one tissue (see :mod:`vmenv.envs.actions`); returns
    the pure-gauge fraction of the move.

    kappa_c = log K_Ac += kappa_step u_g(c) (clipped to [lo, hi]); B_c = K_Ac A0c +=
    B_step b_scale v_g(c) (contrasts B_c - <B> clipped to +-contrast b_scale); A0c = B_c / K_Ac.
    Cell c reads channel pair ``slot[c]`` (0 for all cells, its group, or its own); channels no
    cell reads (a removed cell's) change nothing.
    """
    k = action.shape[0] // 2
    nc = ka.shape[0]
    b_step = b_step_rel * b_scale
    lim = contrast * b_scale
    vs = 0.0
    norm2 = 0.0
    for c in range(nc):
        g = slot[c]
        u = min(max(action[g], -1.0), 1.0)
        vc = min(max(action[k + g], -1.0), 1.0)
        v[c] = vc
        vs += vc
        norm2 += u * u + vc * vc
        kap = math.log(ka[c]) + kappa_step * u
        kap = min(max(kap, lo), hi)
        bb[c] = ka[c] * a0[c]
        ka[c] = math.exp(kap)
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
        a0[c] = (bm + d) / ka[c]
    return frac


@njit(cache=True, error_model="numpy")
def _actions_finite(active, actions, result):
    """False (and BAD_ACTION in result) if an active tissue's action has a non-finite entry."""
    for b in range(actions.shape[0]):
        if active[b]:
            for j in range(actions.shape[1]):
                if not math.isfinite(actions[b, j]):
                    result[b, 0] = BAD_ACTION
                    return False
    return True


@njit(cache=True, error_model="numpy")
def control_step(active, icfg, fcfg, sizes, fb, verts, edges, shifts, edge_cells, ptr, he_edge, he_sign, params,
                 params_ro, ext, cons, vb, grad, ev, cellw, flags, ks, ys, skip, st, cnt, result, actions, groups, slot,
                 tri, bseg, stats, obs_idx, obs_aff, obs, goal_a, goal_d, goal_w, fout):
    """One control step (or its rest after T1s) of every active tissue b; see the module doc.

    result[b] = (status, substeps done so far in this control step, first bad cell or -1).
    ``obs_aff (4, n_obs)``: offset, 1/scale, low, high of each observation entry
    ``obs[b, j] = clip((stats[b, obs_idx[j]] - offset) / scale, low, high)`` (float32).
    The reward is ``-min(err / reward_scale, reward_clip) - cost`` with
    ``err = sqrt(sum_j goal_w[b, j] (stats[b, goal_a[j]] - stats[b, goal_d[j]])^2)``;
    success when ``err < tolerance`` on icfg[I_HOLD] consecutive control steps.

    The mesh tables and ``params_ro`` (the same memory as ``params``) come as read-only
    views: the types ``integrate`` gives the engine's kernels, so the compiled force pass,
    checks and step loop are shared with it (compiled once per process, or loaded once).
    """
    phase = icfg[I_PHASE]
    n_sub = icfg[I_NSUB]
    gauge_fixed = icfg[I_GAUGE_FIXED] != 0
    rk4 = icfg[I_RK4] != 0
    need = icfg[I_NEED]
    n_groups = icfg[I_NGROUPS]
    zpg = icfg[I_ZPG] != 0
    check_simple = icfg[I_CHECK] != 0
    h = fcfg[F_H]
    if phase == ACT and not _actions_finite(active, actions, result):
        return
    for b in range(verts.shape[0]):
        if not active[b]:
            continue
        nv = sizes[b, 0]
        ne = sizes[b, 1]
        nc = sizes[b, 2]
        nh = sizes[b, 3]
        ncons = sizes[b, 4]
        use_ext = sizes[b, 5] != 0
        n_tri = sizes[b, 6]
        n_bseg = sizes[b, 7]
        y = verts[b, :nv]
        ka = params[b, 0, :nc]
        a0 = params[b, 1, :nc]
        cw = cellw[b]
        mesh = (edges[b, :ne], shifts[b, :ne], edge_cells[b, :ne], ptr[b, :nc + 1], he_edge[b, :nh],
                he_sign[b, :nh])
        prm = (params_ro[b, 0, :nc], params_ro[b, 1, :nc], params_ro[b, 2, :nc], params_ro[b, 3, :nc], ext[b, :ne],
               use_ext, zpg)
        scratch = (ev[b, :ne], cw[0, :nc], cw[1, :nc], flags[b, :nc], cw[2, :nc], cw[3, :nc])
        scene = (mesh, prm, scratch, cons[b, :ncons], vb[b, :ncons], grad[b], fb[b, B_GAMMA])
        kb = ks[b, :10 * nv].reshape((5, nv, 2))
        if phase == ACT:
            result[b, 1] = 0
            fb[b, B_T1] = 0.0
            fb[b, B_T2] = 0.0
            a = actions[b]
            fout[b, O_FRAC] = apply_action(a, slot[b, :nc], ka, a0, fb[b, B_SCALE], fcfg[F_KAPPA_STEP],
                                           fcfg[F_B_STEP], fcfg[F_LOG_LO], fcfg[F_LOG_HI], fcfg[F_B_CONTRAST],
                                           gauge_fixed, cw[4, :nc], cw[5, :nc])
            c2 = 0.0
            for j in range(a.shape[0]):
                x = min(max(a[j], -1.0), 1.0)
                c2 += x * x
            fout[b, O_COST] = fcfg[F_ACTION_COST] * c2 / a.shape[0]
        elif phase == EVALUATE:
            result[b, 1] = 0
            fb[b, B_T1] = 0.0
            fb[b, B_T2] = 0.0
            fout[b, O_FRAC] = 0.0
            fout[b, O_COST] = 0.0
        # dr/dt at the state (new parameters, or a new topology after a T1)
        nflag = stepper.velocity(y, kb[0], scene)
        status = DONE
        bad = -1
        if phase == EVALUATE:
            if nflag > 0:
                bc = bad_cells(mesh[3], mesh[4], mesh[5], scratch[0], scratch[3])
                if bc.shape[0] > 0:
                    status = FAILED
                    bad = bc[0]
        else:
            n_left = n_sub - result[b, 1]
            ctrl = (0.0, icfg[I_MAX_STEPS], check_simple, fb[b, B_THR], skip[b, :ne], 0.0, tri[b, :n_tri],
                    fb[b, B_T2AREA], bseg[b, :n_bseg])
            cnt[b, 0] = 0
            st_loop, done = stepper.fixed(y, kb, ys[b, :nv], n_left, h, rk4, st[b], cnt[b], ctrl, scene)
            result[b, 1] += done
            if st_loop == stepper.T1_DUE:
                result[b, 0] = T1_DUE
                result[b, 2] = -1
                continue
            if st_loop == stepper.INVALID_STEP:
                status = FAILED
                bc = bad_cells(mesh[3], mesh[4], mesh[5], scratch[0], scratch[3])
                if bc.shape[0] > 0:
                    bad = bc[0]
                stepper.velocity(y, kb[0], scene)  # observe the last valid state
        result[b, 0] = status
        result[b, 2] = bad
        rate = fb[b, B_T1] / (nc * fcfg[F_CONTROL_TIME])  # T1s per cell per unit time
        sb = stats[b]
        observe(mesh[3], mesh[4], mesh[0], mesh[2], scratch[0], scratch[1], scratch[2], scratch[4], scratch[5],
                cw[4, :nc], cw[5, :nc], prm[4], use_ext, need, groups[b, :nc], n_groups, rate, sb)
        for j in range(obs_idx.shape[0]):
            x = (sb[obs_idx[j]] - obs_aff[0, j]) * obs_aff[1, j]
            if not math.isfinite(x):
                x = 0.0
            obs[b, j] = min(max(x, obs_aff[2, j]), obs_aff[3, j])
        e2 = 0.0
        for j in range(goal_a.shape[0]):
            d = sb[goal_a[j]] - sb[goal_d[j]]
            e2 += goal_w[b, j] * d * d
        err = math.sqrt(e2)
        fout[b, O_ERR] = err
        r = err * fcfg[F_INV_RSCALE]
        if not (r <= fcfg[F_RCLIP]):
            r = fcfg[F_RCLIP]
        fout[b, O_REWARD] = -r - fout[b, O_COST]
        within = err < fcfg[F_TOL] and status != FAILED
        fout[b, O_WITHIN] = 1.0 if within else 0.0
        if phase == EVALUATE:
            fb[b, B_HOLD] = 0.0
        elif within:
            fb[b, B_HOLD] += 1.0
        else:
            fb[b, B_HOLD] = 0.0
        fout[b, O_SUCCESS] = 1.0 if within and fb[b, B_HOLD] >= icfg[I_HOLD] else 0.0


@njit(cache=True, error_model="numpy", parallel=True)
def control_step_parallel(active, icfg, fcfg, sizes, fb, verts, edges, shifts, edge_cells, ptr, he_edge, he_sign,
                          params, params_ro, ext, cons, vb, grad, ev, cellw, flags, ks, ys, skip, st, cnt, result,
                          actions, groups, slot, tri, bseg, stats, obs_idx, obs_aff, obs, goal_a, goal_d, goal_w, fout):
    """:func:`control_step` with the tissues cut into ``PARALLEL_SHARES`` contiguous shares
    (contiguous: tissues next to each other share cache lines of the per-tissue tables) that
    numba's threads run with :func:`control_step` (each tissue's rows are its own, so the
    result is the same to the bit).  Compiled on first use only (a parallel compile is slow), by the
    vector environment with ``parallel=True``; the serial step stays one function, which is
    what a cold start compiles."""
    if icfg[I_PHASE] == ACT and not _actions_finite(active, actions, result):
        return
    nb = active.shape[0]
    for t in prange(PARALLEL_SHARES):
        mine = np.zeros_like(active)
        for b in range(t * nb // PARALLEL_SHARES, (t + 1) * nb // PARALLEL_SHARES):
            mine[b] = active[b]
        control_step(mine, icfg, fcfg, sizes, fb, verts, edges, shifts, edge_cells, ptr, he_edge, he_sign, params,
                     params_ro, ext, cons, vb, grad, ev, cellw, flags, ks, ys, skip, st, cnt, result, actions, groups,
                     slot, tri, bseg, stats, obs_idx, obs_aff, obs, goal_a, goal_d, goal_w, fout)


# the first call compiles this (and what it calls) when numba's cache is cold: say so, once
announce_if_cold(control_step)
