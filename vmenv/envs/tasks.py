"""Tasks: what an environment rewards, goal-conditioned and vectorised over a batch.

Every task draws its goal per episode (at reset, from the environment's random generator)
and the agent observes it (the ``goal_*`` entries at the end of the observation, scaled like
the statistics they target).  The reward of every task has one form, computed inside the
compiled step (:func:`vmenv.envs.step_kernel.control_step`)::

    err    = sqrt(sum_j w_j (achieved_j - desired_j)^2)
    reward = -min(err / scale, reward_clip) - action_cost * mean(clip(a, -1, 1)^2)

and success is ``err < tolerance`` on ``hold_steps`` consecutive steps (the goal must be
reached and held, not crossed; the episode then terminates).  :meth:`Task.compute_reward` (the env's ``goal_reward``) evaluates the same error
term on given achieved and desired goals (Gymnasium-Robotics' ``compute_reward``).  Every
per-step reward lies in ``[-(reward_clip + action_cost), 0]``, which is what makes a failure
penalty that never pays possible (:mod:`vmenv.envs.core`).
"""

from __future__ import annotations

import numpy as np

from .. import validate
from ..errors import InputError
from . import step_kernel as sk
from .actions import _pair

MAX_SETTLE_STEPS = 100_000  # a reset that long (minutes) is a mistyped number, not a task


def _finite_positive(name, v):
    return validate.positive(name, v)


class Task:
    """Base class: ``extra`` observable groups, the goal's statistics, per-episode goals."""

    extra: tuple = ()

    def __init__(self, tolerance, scale, reward_clip=10.0, hold_steps=5):
        self.hold_steps = validate.integer("hold_steps", hold_steps, minimum=1, maximum=validate.MAX_ITERATIONS)
        self.tolerance = _finite_positive("tolerance", tolerance)
        self.scale = _finite_positive("scale", scale)
        self.reward_clip = _finite_positive("reward_clip", reward_clip)

    def goal_names(self, stat_names, n_groups):
        """Names of the statistics the goal targets (one goal entry each)."""
        raise NotImplementedError

    def allocate(self, n, core):
        self.n = n
        layout = core.layout
        self.achieved = layout.goal_source
        self.desired = layout.goal_index
        self.weights = np.ones((n, self.achieved.size))

    def reset_target(self, b, rng, core):
        """Draw tissue b's goal: write it into core.batch.stats[b, desired], set weights[b]."""
        raise NotImplementedError

    def cells_kept(self, b, keep, batch):
        """A T2 removed cells of tissue b (keep: positions of the cells left); most goals do
        not depend on the cells."""

    def compute_reward(self, achieved_goal, desired_goal, info=None, weights=None):
        """``-min(err / scale, reward_clip)`` of raw (unscaled) goals (the last axis), a scalar
        for one goal and shape (...) for goals of shape (..., goal_dim); ``weights`` default to
        the first tissue's."""
        w = self.weights[0] if weights is None else weights
        d = np.asarray(achieved_goal, dtype=np.float64) - np.asarray(desired_goal, dtype=np.float64)
        err = np.sqrt(np.sum(w * d * d, axis=-1))
        return -np.minimum(err / self.scale, self.reward_clip)


class ShapeTarget(Task):
    """Reach a target mean shape index q, drawn per episode from ``target_range``
    (or fixed: ``target_q``).  ``err = |q - q*|``."""

    extra = ("shape",)

    def __init__(self, target_q=None, target_range=(3.80, 3.95), tolerance=0.005, scale=0.05, reward_clip=10.0,
                 hold_steps=5):
        super().__init__(tolerance, scale, reward_clip, hold_steps)
        self.target_q = None if target_q is None else _finite_positive("target_q", target_q)
        lo, hi = _pair("target_range", target_range)
        if not (0 < lo <= hi < np.inf):
            raise InputError(f"target_range must be 0 < low <= high < inf, got {target_range!r}")
        self.target_range = (lo, hi)

    def goal_names(self, stat_names, n_groups):
        return ["q_mean"]

    def reset_target(self, b, rng, core):
        q = self.target_q if self.target_q is not None else rng.uniform(*self.target_range)
        core.batch.stats[b, self.desired[0]] = q


class Pattern(Task):
    """Reach a pattern of group-mean relative pressures, drawn per episode.

    Each group's target ``dP*_g ~ U(-amplitude, amplitude)`` (units K_A A), or fixed:
    ``target``; either way made consistent with <dP_c> = 0 by removing its cell-weighted
    mean.  ``err = sqrt(sum_g w_g (dP_g - dP*_g)^2)``, w_g the fraction of cells in group g.
    """

    extra = ("groups",)

    def __init__(self, target=None, amplitude=0.15, tolerance=0.01, scale=0.05, reward_clip=10.0,
                 hold_steps=5):
        super().__init__(tolerance, scale, reward_clip, hold_steps)
        self.target = None if target is None else np.asarray(target, dtype=np.float64).ravel()
        if self.target is not None and not np.all(np.isfinite(self.target)):
            raise InputError(f"target must be finite, got {target!r}")
        self.amplitude = _finite_positive("amplitude", amplitude)

    def goal_names(self, stat_names, n_groups):
        if self.target is not None and self.target.size != n_groups:
            raise InputError(f"target has {self.target.size} entries; the scene has {n_groups} groups")
        return [f"dP_group_{k}" for k in range(n_groups)]

    def reset_target(self, b, rng, core):
        g = core.scene.n_groups
        nc = int(core.batch.sizes[b, 2])
        w = np.bincount(core.batch.groups[b, :nc], minlength=g) / nc
        t = self.target if self.target is not None else rng.uniform(-self.amplitude, self.amplitude, g)
        self.weights[b] = w
        core.batch.stats[b, self.desired] = t - np.sum(w * t)

    def cells_kept(self, b, keep, batch):
        """The group weights follow the cells left, and the goal stays consistent with
        <dP_c> = 0 over them (a shift by the weighted mean, of order 1/Nc of the goal)."""
        g = batch.scene.n_groups
        w = np.bincount(batch.groups[b, :keep.size], minlength=g) / keep.size
        t = batch.stats[b, self.desired]
        self.weights[b] = w
        batch.stats[b, self.desired] = t - np.sum(w * t)


class Matching(Task):
    """Reach the statistics produced by hidden parameters (observed as the goal).

    At reset, hidden per-group offsets ``d kappa_g ~ U(-hidden_kappa, hidden_kappa)`` of
    log K_A and ``d B_g ~ U(-hidden_B, hidden_B) b_scale`` of B = K_A A0 are drawn; the
    hidden tissue (same start, those parameters) is run for ``settle_steps`` control steps
    and its statistics are the goal.  ``err = sqrt(mean(((x - x*) / match_scale)^2))`` over
    the observed statistics.
    """

    def __init__(self, hidden_kappa=0.4, hidden_B=0.3, settle_steps=40, tolerance=0.2, scale=1.0,
                 reward_clip=10.0, hold_steps=5):
        super().__init__(tolerance, scale, reward_clip, hold_steps)
        self.hidden_kappa = _finite_positive("hidden_kappa", hidden_kappa)
        self.hidden_B = _finite_positive("hidden_B", hidden_B)
        # each settle step is a control step of the hidden tissue, run at every reset
        self.settle_steps = validate.integer("settle_steps", settle_steps, minimum=0, maximum=MAX_SETTLE_STEPS)
        self.attempts = 10

    def goal_names(self, stat_names, n_groups):
        return [n for n in stat_names if n != "t1_rate"]  # the T1 rate of one step is noise

    def allocate(self, n, core):
        super().allocate(n, core)
        layout = core.layout
        scale = np.array([layout.scale[layout.names.index(f"goal_{name}")] for name in layout.goal_names])
        self.weights[:] = 1.0 / (scale.size * scale * scale)

    def hidden_tissue(self, b, rng, core):
        g = core.scene.n_groups
        t = core.batch.tissue(b)
        groups = core.batch.groups[b, :t.n_cells]
        dk = rng.uniform(-self.hidden_kappa, self.hidden_kappa, g)
        db = rng.uniform(-self.hidden_B, self.hidden_B, g) * core.batch.fb[b, sk.B_SCALE]
        ka = t.K_A * np.exp(dk[groups])
        B = t.K_A * t.A0 + db[groups]
        return t.replace(K_A=ka, A0=B / ka), groups

    def reset_target(self, b, rng, core):
        from ..errors import SimulationError

        last = None
        for _ in range(self.attempts):
            hidden, groups = self.hidden_tissue(b, rng, core)
            try:
                stats = core.simulate_stats(hidden, groups, self.settle_steps)
            except SimulationError as exc:
                last = exc
                continue  # a hidden set whose tissue breaks down is no target: draw again
            core.batch.stats[b, self.desired] = stats[self.achieved]
            return
        raise SimulationError(f"Matching: {self.attempts} hidden parameter draws all failed ({last})")


TASKS = {"shape_target": ShapeTarget, "pattern": Pattern, "matching": Matching}
