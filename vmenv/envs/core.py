"""The state and stepping shared by the single and the batched environments.

:class:`TissueBatch` holds B tissues with tables of the same sizes as stacked arrays and
advances them with one call of :func:`vmenv.kernels.batch.advance_batch` per control step;
T1s (rare) are applied in Python with :func:`vmenv.tissue.surgery.apply_t1` and the kernel resumes
the remaining substeps.  :class:`EnvCore` adds the action mapping, the task and the
observation layout.  The single environment is an EnvCore with B = 1, the vector
environment one with B = num_envs: the same code, so they agree step for step.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import SimulationError
from ..kernels import batch as kb
from ..tissue.tissue import edge_shifts
from ..tissue.surgery import apply_t1
from .actions import ActionMap
from .observations import ObservationLayout
from .scene import Scene


def table_sizes(tissue):
    """(Nv, Ne, Nc, half-edges): tissues with equal sizes can share a batch."""
    return (tissue.n_vertices, tissue.n_edges, tissue.n_cells, int(tissue.topology.idx.size))


class TissueBatch:
    """B tissues of equal table sizes, advanced together by the fused kernel."""

    def __init__(self, n, scene: Scene, plan, sizes):
        nv, ne, nc, m = sizes
        self.n = n
        self.sizes = sizes
        self.scene = scene
        self.plan = plan
        self.verts = np.zeros((n, nv, 2))
        self.edges = np.zeros((n, ne, 2), dtype=np.int64)
        self.shifts = np.zeros((n, ne, 2))
        self.edge_cells = np.zeros((n, ne, 2), dtype=np.int64)
        self.ptr = np.zeros((n, nc + 1), dtype=np.int64)
        self.he_edge = np.zeros((n, m), dtype=np.int64)
        self.he_sign = np.ones((n, m))
        self.params = np.ones((n, 4, nc))
        self.ext = np.zeros((n, ne))
        self.fixed = np.zeros((n, nv), dtype=np.bool_)
        self.t1_ok = np.zeros((n, nv), dtype=np.bool_)
        self.t1_threshold = np.zeros(n)
        self.t1_length = np.zeros(n)
        self.t1_count = np.zeros(n)
        self.groups = np.zeros((n, nc), dtype=np.int64)
        self.n_stats = kb.N_BASE_STATS + scene.n_groups
        self.icfg = np.array([kb.METHOD_CODES[scene.method], int(plan.border_terms), int(plan.zpg),
                              int(plan.border_terms), plan.need, scene.n_groups, 0, 0, 0], dtype=np.int64)
        self.fcfg = np.array([scene.dt, scene.control_time])
        self.ev = np.zeros((n, ne, 4))
        self.flags = np.zeros((n, nc), dtype=np.int8)
        self.work_c = np.zeros((n, 6, nc))
        self.work_v = np.zeros((n, 7, nv, 2))
        self.stats = np.zeros((n, self.n_stats))
        self.result = np.zeros((n, 3), dtype=np.int64)
        self.n_sub = np.zeros(n, dtype=np.int64)
        self.topos = [None] * n
        self.templates = [None] * n
        self.acfg = np.array([0.05, 0.02, np.log(0.1), np.log(10.0), 1.0])
        self.b_scale = np.ones(n)
        self.actions = np.zeros((n, 2))
        self.frac = np.zeros(n)
        self.box = None
        self.periodic = scene.geometry == "periodic"

    # -- loading ------------------------------------------------------------------------------
    def load(self, b, tissue, groups):
        if table_sizes(tissue) != self.sizes:
            raise ValueError(f"tissue has table sizes {table_sizes(tissue)} (Nv, Ne, Nc, half-edges); this batch "
                             f"holds {self.sizes}")
        topo = tissue.topology
        self.box = tissue.box
        self.verts[b] = tissue.vertices
        self._load_topology(b, topo, tissue.vertices, tissue.line_tension)
        self.params[b, 0] = tissue.K_A
        self.params[b, 1] = tissue.A0
        self.params[b, 2] = tissue.K_L
        self.params[b, 3] = tissue.L0
        self.fixed[b] = False
        if tissue.border == "fixed":
            self.fixed[b, topo.border_vertices] = True
        self.groups[b] = groups
        ell = math.sqrt(float(np.mean(tissue.areas())))
        self.t1_threshold[b] = self.scene.t1_threshold * ell if self.plan.t1 else 0.0
        self.t1_length[b] = 2.0 * self.t1_threshold[b]
        self.templates[b] = tissue

    def _load_topology(self, b, topo, verts, line_tension):
        self.edges[b] = topo.edges
        self.edge_cells[b] = topo.edge_cells
        self.ptr[b] = topo.ptr
        self.he_edge[b] = topo.he_edge
        self.he_sign[b] = topo.he_sign
        self.shifts[b] = edge_shifts(verts, topo.edges, self.box, self.periodic)
        self.ext[b] = 0.0
        if line_tension.size and np.any(line_tension != 0):
            np.add.at(self.ext[b], topo.border_edge_ids, line_tension)
        ok = topo.vertex_degree == 3
        ok[topo.border_vertices] = False
        self.t1_ok[b] = ok
        self.topos[b] = topo

    def tissue(self, b):
        """Tissue b now (a copy; parameters as currently set)."""
        t = self.templates[b]
        t = t.with_topology(self.topos[b], self.verts[b].copy())
        return t.replace(K_A=self.params[b, 0].copy(), A0=self.params[b, 1].copy())

    # -- stepping -----------------------------------------------------------------------------
    def configure_actions(self, amap, b_scale):
        """Action mode and bounds for the fused kernel (see vmenv.kernels.batch.apply_action)."""
        self.icfg[6] = {"global": 0, "group": 1, "cell": 2}[amap.mode]
        self.icfg[7] = int(amap.gauge_fixed)
        self.acfg = np.array([amap.kappa_step, amap.B_step, amap.log_bounds[0], amap.log_bounds[1], amap.B_contrast])
        self.b_scale = b_scale
        self.actions = np.zeros((self.n, 2 * amap.k))
        self.frac = np.zeros(self.n)

    def advance(self, active, n_sub, actions=None):
        """Apply actions (if given) and n_sub substeps (0: just evaluate) to the active
        tissues, in one kernel call plus one more per T1 round.  Returns (status, bad cell,
        T1 count, pure-gauge fraction) arrays; the statistics are in self.stats."""
        if actions is None:
            self.icfg[8] = 2
        else:
            self.icfg[8] = 1
            self.actions[...] = actions
        self.n_sub[:] = n_sub
        thr = self.t1_threshold
        now = active
        while True:
            kb.advance_batch(now, self.n_sub, self.verts, self.edges, self.shifts, self.edge_cells, self.ptr,
                             self.he_edge, self.he_sign, self.params, self.ext, self.fixed, self.t1_ok, thr,
                             self.t1_count, self.groups, self.icfg, self.fcfg, self.ev, self.flags, self.work_c,
                             self.work_v, self.stats, self.result, self.actions, self.acfg, self.b_scale, self.frac)
            status = self.result[:, 0]
            if self.icfg[8] == 1 and np.any(now & (status == kb.BAD_ACTION)):
                raise ValueError("action has a non-finite entry")
            due = now & (status == kb.T1_DUE)
            if not due.any():
                break
            if thr is self.t1_threshold:
                thr = thr.copy()
            for b in np.flatnonzero(due):
                k = self._apply_t1(b, thr[b])
                if k == 0:
                    thr[b] = 0.0  # only ineligible short edges: no more T1 search this step
                self.t1_count[b] += k
                self.n_sub[b] = n_sub - self.result[b, 1]
            now = due
            self.icfg[8] = 0
        return self.result[:, 0].copy(), self.result[:, 2].copy(), self.t1_count.copy(), self.frac.copy()

    def _apply_t1(self, b, threshold):
        topo = self.topos[b]
        cand = np.flatnonzero(self.ev[b, :, 2] < threshold)
        new_verts, new_topo, events = apply_t1(self.verts[b], topo, self.box, self.periodic, cand,
                                               self.t1_length[b], 0.0)
        if new_topo is None:
            return 0
        if (new_topo.edges.shape[0], int(new_topo.idx.size)) != (self.sizes[1], self.sizes[3]):
            raise SimulationError(f"a T1 changed the table sizes of tissue {b}", cells=[])
        self.verts[b] = new_verts
        self._load_topology(b, new_topo, new_verts, self.templates[b].line_tension)
        return len(events)


class EnvCore:
    """Scene + task + action map + observation layout over a TissueBatch (B = 1 or many)."""

    def __init__(self, n, scene, task, *, action_mode="group", gauge_fixed=False, kappa_step=0.05, B_step=0.02,
                 K_A_bounds=(0.1, 10.0), B_contrast=1.0, action_cost=0.01, failure_penalty=10.0):
        if isinstance(scene, dict):
            scene = Scene(**scene)
        elif scene is None:
            scene = Scene()
        elif not isinstance(scene, Scene):
            raise ValueError(f"scene must be a Scene or a dict of Scene fields, got {type(scene).__name__}")
        for name, v in (("action_cost", action_cost), ("failure_penalty", failure_penalty)):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        self.n = n
        self.scene = scene
        self.task = task
        self.plan = scene.plan(task.extra)
        self.layout = ObservationLayout(set(scene.observables) | set(task.extra), scene.n_groups)
        self.actions = ActionMap(action_mode, scene.n_cells, scene.n_groups, kappa_step=kappa_step, B_step=B_step,
                                 K_A_bounds=K_A_bounds, B_contrast=B_contrast, gauge_fixed=gauge_fixed)
        self.action_cost = float(action_cost)
        self.failure_penalty = float(failure_penalty)
        self.batch = None
        self.b_scale = np.ones(n)
        self.obs = None
        self.failed = np.zeros(n, dtype=np.bool_)
        self.time = np.zeros(n)
        task.allocate(n, self)

    def _ensure_batch(self, tissue, resizable):
        sizes = table_sizes(tissue)
        if self.batch is None or (self.batch.sizes != sizes and resizable):
            self.batch = TissueBatch(self.n, self.scene, self.plan, sizes)
            self.batch.configure_actions(self.actions, self.b_scale)
            self.obs = np.zeros((self.n, len(self.layout)))

    def check_tissue(self, tissue):
        from ..tissue.tissue import Tissue

        if not isinstance(tissue, Tissue):
            raise ValueError(f"options['tissue'] must be a vmenv.Tissue, got {type(tissue).__name__}")
        if tissue.border != self.scene.geometry:
            raise ValueError(f"options['tissue'] has border {tissue.border!r}, but the scene geometry is "
                             f"{self.scene.geometry!r}")
        if self.actions.mode == "cell" and tissue.n_cells != self.scene.n_cells:
            raise ValueError(f"options['tissue'] has {tissue.n_cells} cells; action_mode='cell' was set up for "
                             f"{self.scene.n_cells}")
        return tissue

    def reset_env(self, b, rng, tissue=None, resizable=False):
        """Start tissue b (drawn from rng, or the given one); returns its float64 observation."""
        if tissue is None:
            tissue = self.scene.draw(rng)
        else:
            tissue = self.check_tissue(tissue)
        groups = self.scene.cell_groups(tissue, rng)
        self._ensure_batch(tissue, resizable)
        self.batch.load(b, tissue, groups)
        # the B scale comes from gauge-invariant quantities only (K_A and areas)
        self.b_scale[b] = float(np.mean(tissue.K_A)) * float(np.mean(tissue.areas()))
        self.failed[b] = False
        self.time[b] = 0.0
        mask = np.zeros(self.n, dtype=np.bool_)
        mask[b] = True
        status, bad, _, _ = self.batch.advance(mask, 0)
        if status[b] == kb.FAILED:
            raise ValueError(f"the initial tissue is invalid (cell {bad[b]} inverted, degenerate or self-intersecting)")
        self.obs[b] = self.layout.select(self.batch.stats[b])
        self.task.reset_target(b, rng, self)
        return self.obs[b].copy()

    def simulate_stats(self, tissue, groups, n_steps):
        """Statistics (float64, full vector) of tissue after n_steps control steps without
        actions, with this core's scene and plan (used for hidden targets)."""
        tb = TissueBatch(1, self.scene, self.plan, table_sizes(tissue))
        tb.load(0, tissue, groups)
        tb.configure_actions(self.actions, np.ones(1))
        one = np.ones(1, dtype=np.bool_)
        tb.advance(one, 0)
        for _ in range(n_steps):
            status, bad, _, _ = tb.advance(one, self.scene.substeps)
            if status[0] == kb.FAILED:
                raise SimulationError(f"the hidden target tissue failed (cell {bad[0]})", cells=[int(bad[0])])
        return tb.stats[0].copy()

    def step(self, action, active):
        """One control step of the active tissues.

        Returns (obs float64 (B, n_obs), reward (B,), terminated (B,), pure-gauge fraction (B,),
        T1 count (B,), failure messages (list of str, "" when none)).
        """
        tb = self.batch
        act = np.asarray(action, dtype=np.float64).reshape(self.n, -1)
        if act.shape[1] != 2 * self.actions.k:
            raise ValueError(f"action has {act.shape[1]} entries per environment; expected {2 * self.actions.k}")
        if self.failed.any() and np.any(self.failed & active):
            raise SimulationError("step() after a numerical failure; call reset() first")
        status, bad, t1, frac = tb.advance(active, self.scene.substeps, act)
        obs = self.layout.select(tb.stats)
        fail = active & (status == kb.FAILED)
        if fail.any() or not np.isfinite(obs).all():
            # a failed step is observed at its last valid state; if even that is not finite,
            # the previous observation stands
            good = active & np.all(np.isfinite(obs), axis=1)
            self.obs[good] = obs[good]
        else:
            self.obs[active] = obs[active]
        # plain ufuncs: np.clip and np.mean cost ~25 us of Python per call on these tiny arrays
        clipped = np.minimum(np.maximum(act, -1.0), 1.0)
        cost = (self.action_cost / act.shape[1]) * np.add.reduce(clipped * clipped, axis=1)
        reward, success = self.task.reward(self.obs, cost, self)
        any_fail = bool(fail.any())
        if any_fail:
            reward = np.where(fail, reward - self.failure_penalty, reward)
        terminated = active & (success | fail)
        self.failed |= fail
        messages = [""] * self.n
        for b in (np.flatnonzero(fail) if any_fail else ()):
            done = int(tb.result[b, 1])
            when = self.time[b] + done * self.scene.dt
            messages[b] = (f"invalid mesh after substep {done + 1} of the control step (time {when:.6g}): "
                           f"cell {int(bad[b])} inverted, degenerate or self-intersecting; state kept at the "
                           "last valid substep")
        self.time[active] += self.scene.control_time
        return self.obs.copy(), reward, terminated, frac, t1, messages
