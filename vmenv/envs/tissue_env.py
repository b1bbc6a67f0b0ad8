"""Layer 7: single Gymnasium environments acting on a vertex-model tissue through K_A and A0."""

from __future__ import annotations

import numpy as np
import gymnasium as gym
from gymnasium import spaces

from .. import validate
from ..errors import InputError
from .core import EnvCore, check_options, refuse_shallow_copy
from .observations import CELL_FEATURES, cell_features
from .tasks import Matching, Pattern, ShapeTarget

_COMMON_DOC = """
    ## Action Space

    ``Box(-1, 1, (2k,), float32)``: k channels for ``kappa = log K_A`` then k channels for
    ``B = K_A A0``, with k = 1 (``action_mode="global"``), the number of cell groups
    (``"group"``, aliases ``"type"``, ``"region"``) or the number of cells (``"cell"``).

    | Num      | Action                                      | Min | Max | Unit                          |
    |----------|---------------------------------------------|-----|-----|-------------------------------|
    | 0..k-1   | change of log K_A of the target, at fixed B | -1  | 1   | ``kappa_step`` per step       |
    | k..2k-1  | additive change of B of the target          | -1  | 1   | ``B_step * b_scale`` per step |

    Both moves commute with the gauge ``A0c -> A0c + dP/K_Ac`` (see :mod:`vmenv.envs.actions`);
    ``gauge_fixed=True`` removes the common shift of B (pure gauge: it changes nothing) and
    ``info["pure_gauge_fraction"]`` reports its share of every action.

    ## Observation Space

    ``Box(float32)`` with finite bounds: gauge-invariant statistics ``x`` of the tissue, the
    groups of ``scene.observables`` plus those of the task, observed as
    ``clip((x - offset) / scale, low, high)`` (order 1), then the episode's goal entries
    ``goal_*`` scaled the same way.  One row per index: ``docs/environments.md`` and
    :func:`vmenv.envs.observations.rows_table`; ``env.unwrapped.observation_names`` lists
    them.  ``obs_mode="dict"`` gives ``{"stats": that Box, "cells": (n_cells, 5) per-cell q,
    A/<A>, dP, elongation, sides (clipped to finite bounds), "mask": MultiBinary(n_cells)}``.

    ## Starting State

    One of ``scene.n_layouts`` Voronoi layouts (cached), with per-cell K_A and A0 drawn from
    ``self.np_random`` as the scene says, and a goal drawn from it too; or
    ``reset(options={"tissue": t})`` starts from t (its ``cell_types`` give the groups, else
    the scene rule; its box, gamma, border and border velocity are its own; a driven border
    must move with a constant velocity or a ``vmenv.AffineFlow``, else ``ValueError``).
    Reset info: ``{"time": 0.0, "n_cells": Nc}``.

    ## Dynamics

    Each step applies the action, then ``scene.substeps`` steps of the engine's own
    fixed-step loop (``scene.method``, ``scene.dt``: the steps of ``vmenv.integrate``, with
    gamma, every border kind, line tension, and the engine's topological events: T1s in the
    bulk and at borders and corners, and T2s of three-sided cells smaller than
    ``scene.t2_area <A>``, unless ``scene.t2=False``).  ``info["t1_events"]`` and
    ``info["t2_events"]`` count this step's events, ``info["n_cells"]`` the cells left.  After
    a T2 the other cells keep their ids, parameters, groups and action channels: in
    ``action_mode="cell"`` channel j stays the j-th starting cell's, and a removed cell's
    channels change nothing (they still count in the action cost, which is on the action as
    sent).  The statistics are over the current cells, so the observation space does not
    change; ``obs_mode="dict"`` keeps row j for the j-th starting cell, ``mask`` 0 once it is
    removed.

    ## Episode End

    ### Termination
    On success (``info["is_success"]``: within tolerance on ``hold_steps`` consecutive
    steps; ``info["within_tolerance"]`` is this step's test), or on numerical failure: a substep made a cell
    inverted, degenerate or self-intersecting, or a free border fold onto itself.  Then the state and the observation are those
    of the last valid substep, ``info["failure"]`` says what happened and the reward is
    ``-(reward_clip + action_cost) * (steps left in the episode, this one included)``: the
    worst possible cost of every remaining step, so breaking the mesh never pays.

    ### Truncation
    By the time limit (``max_episode_steps`` of the registration) only.  A T2 (a small
    triangle removed) does not end the episode: see Dynamics.

    ## Arguments

    ``gymnasium.make(id, scene=Scene(...) or dict, action_mode="group", gauge_fixed=False,
    obs_mode="vector", render_mode=None, render_values="pressure", kappa_step=0.05,
    B_step=0.02, K_A_bounds=(0.1, 10), B_contrast=1.0, action_cost=0.01, horizon=None,
    **task_arguments)``; ``horizon`` (the failure penalty's episode length) defaults to the
    time limit of ``gymnasium.make``.  ``render_mode="rgb_array"`` draws the cells coloured by
    relative pressure (``render_values="pressure"``) or shape index (``"shape"``).

    ## Version History

    * v0 (issue 15): the engine's step loop (gamma, driven borders, per-tissue box), goals
      drawn per episode and observed, scaled bounded observations, failure penalty that never
      pays.  Before: a separate Euler/RK4 kernel, fixed goals, unbounded observations.  Later
      in issue 15: T2s run in the episode (before, a change of the cell count truncated it).
"""

_CELL_LOW = np.array([0.0, 0.0, -50.0, 0.0, 0.0], np.float32)
_CELL_HIGH = np.array([50.0, 50.0, 50.0, 1.0, 64.0], np.float32)


class TissueEnv(gym.Env):
    """Base class of the tissue environments (a task class and the shared core)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    task_class = None
    default_horizon = 200

    def __init__(self, scene=None, *, action_mode="group", gauge_fixed=False, obs_mode="vector", render_mode=None,
                 render_values="pressure", kappa_step=0.05, B_step=0.02, K_A_bounds=(0.1, 10.0), B_contrast=1.0,
                 action_cost=0.01, horizon=None, **task_kwargs):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise InputError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if obs_mode not in ("vector", "dict"):
            raise InputError(f"obs_mode must be 'vector' or 'dict', got {obs_mode!r}")
        if render_values not in ("pressure", "shape"):
            raise InputError(f"render_values must be 'pressure' or 'shape', got {render_values!r}")
        if horizon is not None:
            horizon = validate.integer("horizon", horizon, minimum=1)
        self.render_mode = render_mode
        self.render_values = render_values
        self.obs_mode = obs_mode
        self._horizon = horizon
        self.core = EnvCore(1, scene, self.task_class(**task_kwargs), action_mode=action_mode,
                            gauge_fixed=gauge_fixed, kappa_step=kappa_step, B_step=B_step, K_A_bounds=K_A_bounds,
                            B_contrast=B_contrast, action_cost=action_cost, horizon=horizon or self.default_horizon)
        self.scene = self.core.scene
        self.action_space = self.core.actions.space()
        stats = self.core.layout.space()
        if obs_mode == "dict":
            n = self.scene.n_cells
            self.observation_space = spaces.Dict({
                "stats": stats,
                "cells": spaces.Box(np.tile(_CELL_LOW, (n, 1)), np.tile(_CELL_HIGH, (n, 1)), dtype=np.float32),
                "mask": spaces.MultiBinary(n),
            })
        else:
            self.observation_space = stats
        self._started = False

    def __copy__(self):
        refuse_shallow_copy(self)

    @property
    def observation_names(self):
        return list(self.core.layout.names)

    @property
    def task(self):
        return self.core.task

    @property
    def tissue(self):
        """The current tissue (a copy)."""
        return self.core.batch.tissue(0)

    def goal_reward(self, achieved_goal, desired_goal, info=None):
        """The error part of the reward for raw (unscaled) goals: Gymnasium-Robotics'
        ``compute_reward``, named otherwise because the observation is a flat Box with the goal
        appended (SB3 takes any env with a ``compute_reward`` for a Dict-observation GoalEnv).
        Vectorised over leading axes: goals of shape (goal_dim,) give a scalar, (..., goal_dim)
        an array of shape (...)."""
        return self.core.task.compute_reward(achieved_goal, desired_goal, info)

    def _observation(self, obs32):
        vec = obs32.copy()
        if self.obs_mode == "vector":
            return vec
        n = self.scene.n_cells
        feats = np.zeros((n, len(CELL_FEATURES)), dtype=np.float32)
        f = cell_features(self.tissue)
        rows = self.core.batch.home[0]  # each cell's row: its index among the starting cells
        sel = rows < n
        rows = rows[sel]
        feats[rows] = np.clip(np.nan_to_num(f[sel]), _CELL_LOW, _CELL_HIGH)
        mask = np.zeros(n, dtype=np.int8)
        mask[rows] = 1
        return {"stats": vec, "cells": feats, "mask": mask}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        tissue = None
        check_options(options, ("tissue",))
        if options:
            tissue = options.get("tissue")
        if self._horizon is None and self.spec is not None and self.spec.max_episode_steps:
            self.core.horizon = int(self.spec.max_episode_steps)
        info = self.core.reset_env(0, self.np_random, tissue)
        self._started = True
        return self._observation(self.core.batch.obs[0]), info

    def step(self, action):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        reward, terminated, fail = self.core.step_one(action)
        info = self.core.step_info(0, fail)
        return self._observation(self.core.batch.obs[0]), reward, terminated, False, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from ..physics import observables
        from ..data.render import to_rgb_array

        t = self.tissue
        values = observables.relative_pressure(t) if self.render_values == "pressure" else observables.cell_shape_index(t)
        return to_rgb_array(t, values, size=tuple(self.scene.render_size), centered=self.render_values == "pressure")


class ShapeTargetEnv(TissueEnv):
    __doc__ = """Drive a heterogeneous tissue to a target mean shape index q.

    ## Description

    A vertex-model tissue (``vmenv.envs.Scene``: 64 cells in a periodic box by default, two
    cell types of different stiffness) relaxes under overdamped dynamics.  Each step the agent
    changes per-cell K_A and A0 (in gauge-commuting coordinates) and the tissue is advanced
    ``scene.substeps`` explicit substeps.  The goal is a mean shape index
    ``q = <L_c / sqrt(A_c)>`` equal to ``target_q`` (q ~ 3.81 is the rigidity transition of
    the homogeneous model).
""" + _COMMON_DOC + """
    ## Rewards

    ``-min(|q - q*| / scale, reward_clip) - action_cost * mean(a^2)``; success when
    ``|q - q*| < tolerance`` on ``hold_steps`` consecutive steps.  The goal ``q*`` is drawn per episode from ``target_range``
    (observed as ``goal_q_mean``), or fixed by ``target_q``.  Task arguments:
    ``target_q=None``, ``target_range=(3.80, 3.95)``, ``tolerance=0.005``, ``scale=0.05``,
    ``reward_clip=10``, ``hold_steps=5``.
"""
    task_class = ShapeTarget


class PatternEnv(TissueEnv):
    __doc__ = """Make the cell groups reach a pattern of relative pressures.

    ## Description

    Same tissue and dynamics as ``vmenv/ShapeTarget-v0``; the cell groups (random types, or
    vertical stripes with ``scene.groups="stripes"``) must reach the target mean relative
    pressures ``target`` (one per group, units K_A A).  The observation gains the group-mean
    relative pressures and the goal pattern (``goal_dP_group_g``), drawn per episode.
""" + _COMMON_DOC + """
    ## Rewards

    ``-min(e / scale, reward_clip) - action_cost * mean(a^2)`` with
    ``e = sqrt(sum_g w_g (dP_g - dP*_g)^2)`` (w_g: fraction of cells in group g); the goal
    ``dP*_g ~ U(-amplitude, amplitude)`` per episode (or fixed: ``target``), shifted to
    cell-weighted mean 0; success when ``e < tolerance`` on ``hold_steps`` consecutive steps.  Task arguments: ``target=None``,
    ``amplitude=0.15``, ``tolerance=0.01``, ``scale=0.05``, ``reward_clip=10``, ``hold_steps=5``.
"""
    task_class = Pattern


class MatchingEnv(TissueEnv):
    __doc__ = """Reach the observation vector produced by a hidden parameter set.

    ## Description

    For optimisation agents (CMA-ES, Bayesian optimisation, ...).  At reset hidden per-group
    offsets of log K_A and of B = K_A A0 are drawn, the hidden tissue is run from the same
    start for ``settle_steps`` control steps and its observation becomes the target.  The
    agent must find actions that bring its own tissue to the same invariant statistics,
    which it observes (the ``goal_*`` entries).  Only gauge-invariant information is
    compared, so the target is reachable from every gauge-equivalent start alike.
""" + _COMMON_DOC + """
    ## Rewards

    ``-min(d / scale, reward_clip) - action_cost * mean(a^2)``,
    ``d = sqrt(mean(((x - x*) / match_scale)^2))`` over the observed statistics but the T1
    rate; success when ``d < tolerance`` on ``hold_steps`` consecutive steps.  Task arguments: ``hidden_kappa=0.4``,
    ``hidden_B=0.3``, ``settle_steps=40``, ``tolerance=0.2``, ``scale=1``,
    ``reward_clip=10``, ``hold_steps=5``.
"""
    task_class = Matching
    default_horizon = 50
