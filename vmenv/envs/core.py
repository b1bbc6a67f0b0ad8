"""The state and stepping shared by the single and the batched environments.

:class:`TissueBatch` holds B tissues (of any sizes: tables padded to the largest) and
advances them with one call of :func:`vmenv.envs.step_kernel.control_step` per control step,
which runs the engine's own fixed-step loop (:func:`vmenv.kernels.stepper.fixed`, the loop of
``vmenv.integrate(method="euler" | "rk4")``).  Topological events (rare) are applied in Python
through the engine's hand-off, :class:`vmenv.dynamics.events.TopologyEvents` (the one T1 rule
of :mod:`vmenv.tissue.surgery` with border and corner T1s, T2s, its validity check and its
cache of ineligible edges), and the kernel resumes the remaining substeps.  So an episode
with zero actions is ``integrate(tissue, ..., method=scene.method, dt=scene.dt)``, to
round-off, on every border kind (tests/test_envs.py checks it).

A T2 removes a cell: the per-cell tables shrink, and the cells keep their ids
(``Tissue.cell_ids``), parameters, groups and action channels (``slot``: per cell, its index
among the episode's starting cells in the per-cell action mode), so a removed cell's action
entries change nothing from then on.  Observations are statistics over the current cells,
whatever their number.

:class:`EnvCore` adds the action mapping, the task, the observation layout, the episode
bookkeeping and the failure penalty.  The single environment is an EnvCore with B = 1, the
vector environment one with B = num_envs: the same code, so they agree step for step.

Failure never pays: every per-step reward lies in ``[-W, 0]`` with
``W = reward_clip + action_cost``; a step that breaks the mesh ends the episode with reward
``-W * (horizon - steps already taken)``, i.e. as if every remaining step had cost the worst,
so no policy can end a costly episode early by breaking the tissue.
"""

from __future__ import annotations

import math

import numpy as np

from ..dynamics.events import TopologyEvents
from .. import validate
from ..errors import InputError, SimulationError
from ..tissue.tissue import AffineFlow
from . import step_kernel as sk
from .actions import ActionMap
from .observations import ObservationLayout
from .scene import Scene


def check_options(options, allowed):
    """Gymnasium's reset convention: ``options`` is None or a dict, with keys among ``allowed``."""
    if options is not None and not isinstance(options, dict):
        raise InputError(f"reset: options must be None or a dict (keys {list(allowed)}), got "
                         f"{type(options).__name__}")
    unknown = set(options or ()) - set(allowed)
    if unknown:
        raise InputError(f"reset options: unknown key(s) {sorted(map(str, unknown))}; allowed: {list(allowed)}")


def refuse_shallow_copy(env):
    """``copy.copy`` of an environment: a shallow copy would share the tissue tables with the
    original, so stepping either would step both; refused with the way to an exact copy."""
    raise InputError(f"copy.copy of a {type(env).__name__} would share its tissue state with the original "
                     "(stepping one would step both); use copy.deepcopy(env) or a pickle round trip for an "
                     "independent copy that continues exactly as the original")


def table_sizes(tissue):
    """(Nv, Ne, Nc, half-edges)."""
    return (tissue.n_vertices, tissue.n_edges, tissue.n_cells, int(tissue.topology.idx.size))


def _readonly(a):
    """A read-only view (what the engine's kernels are compiled for; the memory stays ours)."""
    v = a.view()
    v.setflags(write=False)
    return v


def _grown(a, axis, size):
    if a.shape[axis] >= size:
        return a
    shape = list(a.shape)
    shape[axis] = size
    out = np.zeros(shape, dtype=a.dtype)
    out[tuple(slice(0, s) for s in a.shape)] = a
    return out


class TissueBatch:
    """B tissues, each with its own tables, box, gamma, border and topological events."""

    # array name -> axis sized by (0: Nv, 1: Ne, 2: Nc, 3: Nc + 1, 4: half-edges, 5: border vertices,
    # 6: 10 Nv, 7: border segments)
    _PADDED = {"verts": (1, 0), "edges": (1, 1), "shifts": (1, 1), "edge_cells": (1, 1), "ptr": (1, 3),
               "he_edge": (1, 4), "he_sign": (1, 4), "params": (2, 2), "ext": (1, 1), "cons": (1, 5),
               "vb": (1, 5), "ev": (1, 1), "cellw": (2, 2), "flags": (1, 2), "ks": (1, 6), "ys": (1, 0),
               "skip": (1, 1), "groups": (1, 2), "slot": (1, 2), "tri": (1, 2),
               "bseg": (1, 7)}

    def __init__(self, n, scene: Scene, plan, layout: ObservationLayout, task, amap: ActionMap, action_cost):
        self.n = n
        self.scene = scene
        self.plan = plan
        self.layout = layout
        self.task = task
        z = np.zeros
        self.sizes = z((n, 8), dtype=np.int64)
        self.fb = z((n, sk.N_FB))
        self.fb[:, sk.B_GAMMA] = 1.0
        self.fb[:, sk.B_SCALE] = 1.0
        self.verts = z((n, 0, 2))
        self.edges = z((n, 0, 2), dtype=np.int64)
        self.shifts = z((n, 0, 2))
        self.edge_cells = z((n, 0, 2), dtype=np.int64)
        self.ptr = z((n, 1), dtype=np.int64)
        self.he_edge = z((n, 0), dtype=np.int64)
        self.he_sign = z((n, 0))
        self.params = z((n, 4, 0))
        self.ext = z((n, 0))
        self.cons = z((n, 0), dtype=np.int64)
        self.vb = z((n, 0, 2))
        self.grad = z((n, 2, 2))
        self.ev = z((n, 0, 4))
        self.cellw = z((n, 6, 0))
        self.flags = z((n, 0), dtype=np.int8)
        self.ks = z((n, 0))  # (5, Nv, 2) per tissue, flat
        self.ys = z((n, 0, 2))
        self.skip = z((n, 0), dtype=np.bool_)
        self.st = z((n, 5))
        self.cnt = z((n, 3), dtype=np.int64)
        self.result = z((n, 3), dtype=np.int64)
        self.actions = z((n, 2 * amap.k))
        self.groups = z((n, 0), dtype=np.int64)
        self.slot = z((n, 0), dtype=np.int64)  # action channel of each cell
        self.tri = z((n, 0), dtype=np.int64)  # three-sided cells that may T2
        self.bseg = z((n, 0, 2), dtype=np.int64)  # border segments, tested for crossings as integrate does
        self.stats = z((n, layout.n_stats))
        self.obs = z((n, len(layout)), dtype=np.float32)
        self.fout = z((n, 6))
        self.icfg = np.array([{"global": 0, "group": 1, "cell": 2}[amap.mode], int(amap.gauge_fixed),
                              sk.METHOD_CODES[scene.method], plan.need, scene.n_groups, sk.EVALUATE,
                              scene.substeps, int(plan.zpg), 1, task.hold_steps, sk.MAX_STEPS], dtype=np.int64)
        self.fcfg = np.array([scene.dt, scene.control_time, amap.kappa_step, amap.B_step, amap.log_bounds[0],
                              amap.log_bounds[1], amap.B_contrast, action_cost, 1.0 / task.scale, task.reward_clip,
                              task.tolerance])
        self.mode = amap.mode
        self.kernel = sk.control_step
        self.runs = [None] * n  # TopologyEvents of each tissue
        self.home = [None] * n  # index of each cell among the episode's starting cells
        self._args = None

    def __getstate__(self):
        # the kernel's argument tuple holds read-only views of the tables; a deepcopy or a
        # pickle would turn each into an array of its own, which the copy's steps then read
        # while they write the tables (the copy ran other physics): rebuild them instead
        state = self.__dict__.copy()
        state["_args"] = None
        return state

    # -- loading ------------------------------------------------------------------------------
    def _reserve(self, need):
        """Grow the padded tables so that a tissue of sizes need = (Nv, Ne, Nc, Nc+1, half-edges,
        border vertices) fits."""
        grown = False
        for name, (axis, which) in self._PADDED.items():
            a = getattr(self, name)
            if a.shape[axis] < need[which]:
                setattr(self, name, _grown(a, axis, need[which]))
                grown = True
        if grown:
            self._args = None

    def args(self):
        if self._args is None:
            ro = _readonly
            self._args = (self.icfg, self.fcfg, self.sizes, self.fb, self.verts, ro(self.edges), ro(self.shifts),
                          ro(self.edge_cells), ro(self.ptr), ro(self.he_edge), ro(self.he_sign), self.params,
                          ro(self.params), self.ext, self.cons,
                          self.vb, self.grad, self.ev, self.cellw, self.flags, self.ks, self.ys, self.skip, self.st,
                          self.cnt, self.result, self.actions, self.groups, self.slot, self.tri, ro(self.bseg), self.stats,
                          self.layout.index, self.layout.affine, self.obs, self.task.achieved, self.task.desired,
                          self.task.weights, self.fout)
        return self._args

    def load(self, b, tissue, groups):
        """Start slot b from tissue (its own box, gamma, border, line tension)."""
        dyn = tissue.dynamics()
        if not dyn.supports_compiled_loop:
            raise InputError(f"the environments run planar tissues only (got a {dyn.name} tissue)")
        field = tissue.border_velocity
        if tissue.border == "driven" and callable(field) and not isinstance(field, AffineFlow):
            raise InputError("options['tissue'] has a driven border whose velocity is a general callable; the "
                             "environments run a constant border velocity or a vmenv.AffineFlow (the compiled "
                             "step loop's cases); use vmenv.integrate for other border velocities")
        ell = math.sqrt(float(np.mean(tissue.areas())))
        thr = self.scene.t1_threshold * ell
        run = TopologyEvents(tissue, t1=self.plan.t1, t1_threshold=thr, t1_length=2.0 * thr,
                             gauge="zpg" if self.plan.zpg else "raw", check_simple=True, t2=self.scene.t2,
                             t2_area=self.scene.t2_area * ell * ell)
        self.runs[b] = run
        nc = tissue.n_cells
        self._load_dyn(b, run.dyn, tissue.vertices)
        self.params[b, 0, :nc] = tissue.K_A
        self.params[b, 1, :nc] = tissue.A0
        self.params[b, 2, :nc] = tissue.K_L
        self.params[b, 3, :nc] = tissue.L0
        self.groups[b, :nc] = groups
        self.home[b] = np.arange(nc)
        self.slot[b, :nc] = {"global": 0, "group": groups, "cell": self.home[b]}[self.mode]
        self.fb[b, sk.B_GAMMA] = tissue.gamma
        self.fb[b, sk.B_THR] = thr if run.t1 else 0.0
        self.fb[b, sk.B_T2AREA] = run.t2_area
        self.fb[b, sk.B_T1] = 0.0
        self.fb[b, sk.B_T2] = 0.0
        self.st[b] = 0.0

    def _load_dyn(self, b, dyn, verts):
        """The tables of dyn (one topology) into slot b, as integrate's compiled loop gets them."""
        (edges, shifts, edge_cells, ptr, he_edge, he_sign), (_, _, _, _, ext, use_ext, _), _ = dyn.kernel_tables()
        cons = dyn.constrained if dyn.constrained is not None else np.zeros(0, dtype=np.int64)
        nv, ne, nc, nh, nb = verts.shape[0], edges.shape[0], ptr.shape[0] - 1, he_edge.shape[0], cons.shape[0]
        bseg = dyn.border_seg
        self._reserve((nv, ne, nc, nc + 1, nh, nb, 10 * nv, bseg.shape[0]))
        self.sizes[b, :6] = (nv, ne, nc, nh, nb, int(use_ext))
        self.sizes[b, 7] = bseg.shape[0]
        self.bseg[b, :bseg.shape[0]] = bseg
        self.verts[b, :nv] = verts
        self.edges[b, :ne] = edges
        self.shifts[b, :ne] = shifts
        self.edge_cells[b, :ne] = edge_cells
        self.ptr[b, :nc + 1] = ptr
        self.he_edge[b, :nh] = he_edge
        self.he_sign[b, :nh] = he_sign
        self.ext[b, :ne] = ext
        self.cons[b, :nb] = cons
        self.grad[b] = 0.0
        field = dyn.velocity_field
        if isinstance(field, AffineFlow) and dyn.border == "driven":
            self.grad[b] = field.G
            self.vb[b, :nb] = field.v0
        elif nb:
            self.vb[b, :nb] = dyn.border_velocity(verts, 0.0)
        self._update_skip(b)

    def _update_skip(self, b):
        """Short edges and small triangles known not to allow a T1 or a T2 in this topology do
        not stop the loop (integrate's compiled loop does the same)."""
        run = self.runs[b]
        self.skip[b] = False
        self.skip[b, run.ineligible_edges()] = True
        tri = run.triangles()
        self.tri[b, :tri.size] = tri
        self.sizes[b, 6] = tri.size

    def tissue(self, b):
        """Tissue b now (a copy; parameters as currently set)."""
        run = self.runs[b]
        nv, nc = int(self.sizes[b, 0]), int(self.sizes[b, 2])
        t = run.dyn.tissue.with_topology(run.dyn.topo, self.verts[b, :nv].copy())
        # without the vertices border events freed (the run keeps their rows), as integrate hands it out
        return t.replace(K_A=self.params[b, 0, :nc].copy(), A0=self.params[b, 1, :nc].copy()).compacted()

    # -- stepping -----------------------------------------------------------------------------
    def advance(self, active, phase, n_sub=None):
        """One kernel call (phase ACT with self.actions set, or EVALUATE), plus one more per
        round of T1s.  Results in self.result, self.stats, self.obs, self.fout."""
        self.icfg[sk.I_PHASE] = phase
        self.icfg[sk.I_NSUB] = self.scene.substeps if n_sub is None else n_sub
        args = self.args()
        kernel = self.kernel
        kernel(active, *args)
        status = self.result[:, 0]
        if not status.any():
            return  # every tissue DONE: the common case
        if phase == sk.ACT and np.any(active & (status == sk.BAD_ACTION)):
            raise InputError("action has a non-finite entry")
        due = status == sk.T1_DUE
        while due.any():
            due &= active
            for b in np.flatnonzero(due):
                self._events(b)
            self.icfg[sk.I_PHASE] = sk.RESUME
            kernel(due, *self.args())
            due = due & (self.result[:, 0] == sk.T1_DUE)

    def _events(self, b):
        """The engine's topological events on slot b, at the state the kernel stopped at."""
        run = self.runs[b]
        nv, ne = int(self.sizes[b, 0]), int(self.sizes[b, 1])
        run.dyn.ev[:] = self.ev[b, :ne]  # the geometry of y, which the loop left evaluated
        run.dyn.area[:] = self.cellw[b, 0, :int(self.sizes[b, 2])]  # and the areas (T2s)
        ids_before = run.dyn.tissue.cell_ids
        out = run.apply_due(self.verts[b, :nv].copy(), float(self.st[b, 0]))
        if not out.changed:
            self._update_skip(b)
            return
        removed = out.removed_cells
        self.fb[b, sk.B_T1] += len(out.events) - len(removed)
        if removed:
            self.fb[b, sk.B_T2] += len(removed)
            self._keep_cells(b, _positions(ids_before, run.dyn.tissue.cell_ids))
        self._load_dyn(b, run.dyn, np.asarray(out.vertices, dtype=np.float64))

    def _keep_cells(self, b, keep):
        """After a T2: the per-cell rows of the cells kept (positions keep, in their new order)."""
        nc = keep.size
        for name in ("params", "groups", "slot"):
            a = getattr(self, name)[b]
            a[..., :nc] = a[..., keep]
        self.home[b] = self.home[b][keep]
        self.task.cells_kept(b, keep, self)


def _positions(ids, kept):
    """Position in ids of each id of kept."""
    order = np.argsort(ids)
    return order[np.searchsorted(ids, kept, sorter=order)]


class EnvCore:
    """Scene + task + action map + observation layout over a TissueBatch (B = 1 or many)."""

    def __init__(self, n, scene, task, *, action_mode="group", gauge_fixed=False, kappa_step=0.05, B_step=0.02,
                 K_A_bounds=(0.1, 10.0), B_contrast=1.0, action_cost=0.01, horizon=200, parallel=False):
        if isinstance(scene, dict):
            scene = Scene(**scene)
        elif scene is None:
            scene = Scene()
        elif not isinstance(scene, Scene):
            raise InputError(f"scene must be a Scene or a dict of Scene fields, got {type(scene).__name__}")
        validate.nonnegative("action_cost", action_cost)
        self.n = n
        self.scene = scene
        self.task = task
        self.plan = scene.plan(task.extra)
        groups = set(scene.observables) | set(task.extra)
        stat_names = ObservationLayout(groups, scene.n_groups).names
        self.layout = ObservationLayout(groups, scene.n_groups, task.goal_names(stat_names, scene.n_groups))
        self.actions = ActionMap(action_mode, scene.n_cells, scene.n_groups, kappa_step=kappa_step, B_step=B_step,
                                 K_A_bounds=K_A_bounds, B_contrast=B_contrast, gauge_fixed=gauge_fixed)
        self.action_cost = float(action_cost)
        self.worst_step = task.reward_clip + self.action_cost  # no step costs more
        self.horizon = int(horizon)
        self.steps = np.zeros(n, dtype=np.int64)
        self._one = np.ones(1, dtype=np.bool_)
        self.failed = np.zeros(n, dtype=np.bool_)
        self.ended = np.zeros(n, dtype=np.bool_)
        self.success = np.zeros(n, dtype=np.bool_)
        self.task.allocate(n, self)
        self.batch = TissueBatch(n, scene, self.plan, self.layout, task, self.actions, self.action_cost)
        if parallel:
            # the tissues spread over numba's threads: the same numbers (each tissue is on its
            # own), faster only where the cores are free (docs/environments.md, Speed)
            self.batch.kernel = sk.control_step_parallel

    @property
    def time(self):
        return self.batch.st[:, 0]

    def check_tissue(self, tissue):
        from ..tissue.tissue import Tissue

        if not isinstance(tissue, Tissue):
            raise InputError(f"options['tissue'] must be a vmenv.Tissue, got {type(tissue).__name__}")
        if tissue.border != self.scene.geometry:
            raise InputError(f"options['tissue'] has border {tissue.border!r}, but the scene geometry is "
                             f"{self.scene.geometry!r}")
        if self.actions.mode == "cell" and tissue.n_cells != self.scene.n_cells:
            raise InputError(f"options['tissue'] has {tissue.n_cells} cells; action_mode='cell' was set up for "
                             f"{self.scene.n_cells}")
        return tissue

    def reset_env(self, b, rng, tissue=None):
        """Start tissue b (drawn from rng, or the given one); returns its reset info."""
        if tissue is None:
            tissue = self.scene.draw(rng)
        else:
            tissue = self.check_tissue(tissue)
        groups = self.scene.cell_groups(tissue, rng)
        tb = self.batch
        tb.load(b, tissue, groups)
        # the B scale comes from gauge-invariant quantities only (K_A and areas)
        tb.fb[b, sk.B_SCALE] = float(np.mean(tissue.K_A)) * float(np.mean(tissue.areas()))
        self.failed[b] = False
        self.ended[b] = False
        self.steps[b] = 0
        mask = np.zeros(self.n, dtype=np.bool_)
        mask[b] = True
        self.task.reset_target(b, rng, self)
        tb.advance(mask, sk.EVALUATE)
        if tb.result[b, 0] == sk.FAILED:
            raise InputError(f"the initial tissue is invalid (cell {tb.result[b, 2]} inverted, degenerate or "
                             "self-intersecting)")
        return {"time": 0.0, "n_cells": int(tissue.n_cells)}

    def simulate_stats(self, tissue, groups, n_steps):
        """Statistics (float64, full vector) of tissue after n_steps control steps without
        actions, with this core's scene and plan (used for hidden targets)."""
        tb = TissueBatch(1, self.scene, self.plan, self.layout, self.task, self.actions, 0.0)
        tb.load(0, tissue, groups)
        one = np.ones(1, dtype=np.bool_)
        tb.advance(one, sk.EVALUATE)
        tb.actions[:] = 0.0
        for _ in range(n_steps):
            tb.advance(one, sk.ACT)
            if tb.result[0, 0] == sk.FAILED:
                raise SimulationError(f"the hidden target tissue failed (cell {tb.result[0, 2]})",
                                      cells=[int(tb.result[0, 2])])
        return tb.stats[0].copy()

    def step(self, action, active):
        """One control step of the active tissues.

        Returns (obs float32 (B, n_obs), reward (B,), terminated (B,), failed (B,)); the
        details are in :meth:`step_info` and batch.fout.
        """
        tb = self._act(action, active)
        fout = tb.fout
        reward = fout[:, sk.O_REWARD].copy()
        self.success = active & (fout[:, sk.O_SUCCESS] > 0)
        status = tb.result[:, 0]
        self.steps += active
        if not status.any():
            return tb.obs, reward, self.success, np.zeros(self.n, dtype=np.bool_)
        fail = active & (status == sk.FAILED)
        terminated = self.success | fail
        if fail.any():
            reward = np.where(fail, self.failure_reward(self.steps), reward)
            self.failed |= fail
            self.ended |= fail
        return tb.obs, reward, terminated, fail

    def step_one(self, action):
        """:meth:`step` of a single environment (B = 1) in Python scalars (the per-step Python
        of ``TissueEnv.step`` kept small): (reward, terminated, failed)."""
        tb = self._act(action, self._one)
        fo = tb.fout[0].tolist()
        success = fo[sk.O_SUCCESS] > 0
        self.success[0] = success
        self.steps[0] += 1
        if tb.result[0, 0] != sk.FAILED:
            return fo[sk.O_REWARD], success, False
        self.failed[0] = self.ended[0] = True
        return float(self.failure_reward(self.steps[0])), True, True

    def failure_reward(self, steps):
        """Failure never pays: the reward of a step that breaks the mesh after ``steps`` steps
        (this one included) is the worst cost of every step left, this one included."""
        return -self.worst_step * np.maximum(self.horizon - steps + 1, 1)

    def _act(self, action, active):
        """Checks, then the compiled control step of the active tissues; returns the batch."""
        tb = self.batch
        if np.size(action) != tb.actions.size:
            raise InputError(f"action has {np.size(action) // self.n} entries per environment; expected "
                             f"{tb.actions.shape[1]}")
        if self.ended.any() and np.any(self.ended & active):
            raise SimulationError("step() after the episode ended (numerical failure); call reset() first")
        tb.actions[:] = np.reshape(action, tb.actions.shape)
        tb.advance(active, sk.ACT)
        return tb

    def failure_message(self, b):
        tb = self.batch
        done = int(tb.result[b, 1])
        when = float(tb.st[b, 0])
        cell = int(tb.result[b, 2])
        # the step loop names no cell when only the border test failed
        what = f"cell {cell} inverted, degenerate or self-intersecting" if cell >= 0 else \
            "the border folded onto itself (two border edges cross)"
        return (f"invalid mesh after substep {done + 1} of the control step (time {when:.6g}): {what}; state kept "
                f"at the last valid substep; reward = -{self.worst_step:g} x the "
                f"{int(max(self.horizon - self.steps[b] + 1, 1))} remaining steps")

    def step_info(self, b, fail):
        tb = self.batch
        fo, fb = tb.fout[b].tolist(), tb.fb[b].tolist()
        info = {"pure_gauge_fraction": fo[sk.O_FRAC], "t1_events": int(fb[sk.B_T1]), "t2_events": int(fb[sk.B_T2]),
                "n_cells": int(tb.sizes[b, 2]), "time": float(tb.st[b, 0]), "error": fo[sk.O_ERR],
                "is_success": bool(self.success[b]), "within_tolerance": fo[sk.O_WITHIN] > 0}
        if fail:
            info["failure"] = self.failure_message(b)
        return info
