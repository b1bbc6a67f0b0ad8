"""Layer 7: single Gymnasium environments acting on a vertex-model tissue through K_A and A0."""

from __future__ import annotations

import numpy as np
import gymnasium as gym
from gymnasium import spaces

from .core import EnvCore
from .observations import CELL_FEATURES, cell_features
from .tasks import Matching, Pattern, ShapeTarget

_COMMON_DOC = """
    ## Action Space

    ``Box(-1, 1, (2k,), float32)``: k channels for ``kappa = log K_A`` then k channels for
    ``B = K_A A0``, with k = 1 (``action_mode="global"``), the number of cell groups
    (``"group"``, aliases ``"type"``, ``"region"``) or the number of cells (``"cell"``).

    | Num      | Action                                    | Min | Max | Unit                       |
    |----------|-------------------------------------------|-----|-----|----------------------------|
    | 0..k-1   | change of log K_A of the target, at fixed B | -1  | 1   | ``kappa_step`` per step    |
    | k..2k-1  | additive change of B of the target          | -1  | 1   | ``B_step * b_scale`` per step |

    Both moves commute with the gauge ``A0c -> A0c + dP/K_Ac`` (see :mod:`vmenv.envs.actions`);
    ``gauge_fixed=True`` removes the common shift of B (pure gauge: it changes nothing) and
    ``info["pure_gauge_fraction"]`` reports its share of every action.

    ## Observation Space

    ``Box(float32)`` of gauge-invariant statistics, the groups of ``scene.observables`` plus
    those of the task, in the order of the table in :mod:`vmenv.envs.observations`
    (``env.unwrapped.observation_names`` lists them):

    | Group      | Entries                                  | Unit  | Bounds      |
    |------------|------------------------------------------|-------|-------------|
    | shape      | q_mean, q_std (of L_c / sqrt(A_c))       | 1     | [0, inf)    |
    | area       | area_cv = std(A) / <A>                   | 1     | [0, inf)    |
    | pressure   | 5 quantiles of dP_c = P_c - <P_c>        | K_A A | (-inf, inf) |
    | stress     | sigma_xx, sigma_yy, sigma_xy (dP gauge)  | K_A A | (-inf, inf) |
    | elongation | mean cell elongation                     | 1     | [0, 1]      |
    | neighbours | fractions with <=4, 5, 6, 7, >=8 sides   | 1     | [0, 1]      |
    | t1         | T1 transitions per cell per unit time    | 1/t   | [0, inf)    |
    | groups     | mean dP_c of each cell group             | K_A A | (-inf, inf) |

    ``obs_mode="dict"`` gives ``{"stats": that Box, "cells": (n_cells, 5) per-cell q, A/<A>,
    dP, elongation, sides (padded), "mask": MultiBinary(n_cells)}``.

    ## Starting State

    One of ``scene.n_layouts`` Voronoi layouts (cached), with per-cell K_A and A0 drawn from
    ``self.np_random`` as the scene says; or ``reset(options={"tissue": t})`` starts from t
    (its ``cell_types`` give the groups, else the scene rule).

    ## Episode End

    ### Termination
    On success (task below), or on numerical failure: a substep made a cell inverted,
    degenerate or self-intersecting.  Then the state and the (finite) observation are those
    of the last valid substep, the reward carries ``-failure_penalty`` and
    ``info["failure"]`` says what happened.

    ### Truncation
    Only by the time limit (``max_episode_steps`` of the registration).

    ## Arguments

    ``gymnasium.make(id, scene=Scene(...) or dict, action_mode="group", gauge_fixed=False,
    obs_mode="vector", render_mode=None, render_values="pressure", kappa_step=0.05,
    B_step=0.02, K_A_bounds=(0.1, 10), B_contrast=1.0, action_cost=0.01,
    failure_penalty=10.0, **task_arguments)``; ``render_mode="rgb_array"`` draws the cells
    coloured by relative pressure (``render_values="pressure"``) or shape index (``"shape"``).

    ## Version History

    * v0: initial version.
"""


class TissueEnv(gym.Env):
    """Base class of the tissue environments (a task class and the shared core)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    task_class = None

    def __init__(self, scene=None, *, action_mode="group", gauge_fixed=False, obs_mode="vector", render_mode=None,
                 render_values="pressure", kappa_step=0.05, B_step=0.02, K_A_bounds=(0.1, 10.0), B_contrast=1.0,
                 action_cost=0.01, failure_penalty=10.0, **task_kwargs):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if obs_mode not in ("vector", "dict"):
            raise ValueError(f"obs_mode must be 'vector' or 'dict', got {obs_mode!r}")
        if render_values not in ("pressure", "shape"):
            raise ValueError(f"render_values must be 'pressure' or 'shape', got {render_values!r}")
        self.render_mode = render_mode
        self.render_values = render_values
        self.obs_mode = obs_mode
        self.core = EnvCore(1, scene, self.task_class(**task_kwargs), action_mode=action_mode,
                            gauge_fixed=gauge_fixed, kappa_step=kappa_step, B_step=B_step, K_A_bounds=K_A_bounds,
                            B_contrast=B_contrast, action_cost=action_cost, failure_penalty=failure_penalty)
        self.scene = self.core.scene
        self.action_space = self.core.actions.space()
        stats = self.core.layout.space()
        if obs_mode == "dict":
            n = self.scene.n_cells
            self.observation_space = spaces.Dict({
                "stats": stats,
                "cells": spaces.Box(-np.inf, np.inf, (n, len(CELL_FEATURES)), dtype=np.float32),
                "mask": spaces.MultiBinary(n),
            })
        else:
            self.observation_space = stats
        self._active = np.ones(1, dtype=np.bool_)

    @property
    def observation_names(self):
        return list(self.core.layout.names)

    @property
    def tissue(self):
        """The current tissue (a copy)."""
        return self.core.batch.tissue(0)

    def _observation(self, obs64):
        vec = self.core.layout.to_float32(obs64)
        if self.obs_mode == "vector":
            return vec
        n = self.scene.n_cells
        feats = np.zeros((n, len(CELL_FEATURES)), dtype=np.float32)
        f = cell_features(self.tissue)
        feats[:f.shape[0]] = f
        mask = np.zeros(n, dtype=np.int8)
        mask[:f.shape[0]] = 1
        return {"stats": vec, "cells": feats, "mask": mask}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        tissue = None
        if options:
            unknown = set(options) - {"tissue"}
            if unknown:
                raise ValueError(f"reset options: unknown key(s) {sorted(unknown)}; allowed: ['tissue']")
            tissue = options.get("tissue")
        obs = self.core.reset_env(0, self.np_random, tissue, resizable=self.core.actions.mode != "cell")
        return self._observation(obs), {"time": 0.0, "n_cells": int(self.core.batch.sizes[2])}

    def step(self, action):
        if self.core.batch is None:
            raise RuntimeError("call reset() before step()")
        obs, reward, terminated, frac, t1, messages = self.core.step(action, self._active)
        info = {"pure_gauge_fraction": float(frac[0]), "t1_events": int(t1[0]), "time": float(self.core.time[0]),
                "is_success": bool(terminated[0] and not messages[0])}
        if messages[0]:
            info["failure"] = messages[0]
        return self._observation(obs[0]), float(reward[0]), bool(terminated[0]), False, info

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

    ``-|q - target_q| / scale - action_cost * mean(a^2)``; success when
    ``|q - target_q| < tolerance``.  Task arguments: ``target_q=3.9``, ``tolerance=0.005``,
    ``scale=0.05``.
"""
    task_class = ShapeTarget


class PatternEnv(TissueEnv):
    __doc__ = """Make the cell groups reach a pattern of relative pressures.

    ## Description

    Same tissue and dynamics as ``vmenv/ShapeTarget-v0``; the cell groups (random types, or
    vertical stripes with ``scene.groups="stripes"``) must reach the target mean relative
    pressures ``target`` (one per group, units K_A A).  The observation gains the group-mean
    relative pressures.
""" + _COMMON_DOC + """
    ## Rewards

    ``-e / scale - action_cost * mean(a^2)`` with ``e = sqrt(sum_g w_g (dP_g - target_g)^2)``
    (w_g: fraction of cells in group g; the target is shifted to cell-weighted mean 0);
    success when ``e < tolerance``.  Task arguments: ``target=(-0.1, 0.1)``,
    ``tolerance=0.01``, ``scale=0.05``.
"""
    task_class = Pattern


class MatchingEnv(TissueEnv):
    __doc__ = """Reach the observation vector produced by a hidden parameter set.

    ## Description

    For optimisation agents (CMA-ES, Bayesian optimisation, ...).  At reset hidden per-group
    offsets of log K_A and of B = K_A A0 are drawn, the hidden tissue is run from the same
    start for ``settle_steps`` control steps and its observation becomes the target.  The
    agent must find actions that bring its own tissue to the same invariant statistics.
    Only gauge-invariant information is compared, so the target is reachable from every
    gauge-equivalent start alike.
""" + _COMMON_DOC + """
    ## Rewards

    ``-sqrt(mean(((obs - target) / scale)^2))`` with the ``scale`` column of the observation
    table (minus the distance; no action cost); success when below ``tolerance``.  Task
    arguments: ``hidden_kappa=0.4``, ``hidden_B=0.3``, ``settle_steps=40``,
    ``tolerance=0.05``.
"""
    task_class = Matching
