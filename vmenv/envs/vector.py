"""Layer 7: native batched VectorEnv (one compiled call per control step for all tissues).

Sub-environment i seeded with ``seed + i`` is the single environment seeded with
``seed + i``, step for step (same core, same kernel).  Reset episodes restart on the next
step (``autoreset_mode=AutoresetMode.NEXT_STEP``, the default, as ``CartPoleVectorEnv``) or
in the same step (``AutoresetMode.SAME_STEP``: the returned observation is the new
episode's, ``info["final_obs"]`` and ``info["final_info"]`` hold the ended one's; what
:class:`vmenv.envs.sb3.SB3VecEnv` uses).  Tissues of any sizes share a batch (the tables are
padded), each with its own box, gamma and border.
"""

from __future__ import annotations

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .. import validate
from ..errors import InputError
from .core import EnvCore, check_options, refuse_shallow_copy
from . import step_kernel as sk
from .tasks import Matching, Pattern, ShapeTarget


MAX_ENVS = 100_000  # tissues stepped together; each holds its own tables


class TissueVectorEnv(VectorEnv):
    """Batched tissue environment; see the single environments for the task documentation.

    Parameters
    ----------
    num_envs : int
    max_episode_steps : int
        Truncation (the registration's value when made with ``gymnasium.make_vec``); also the
        horizon of the failure penalty.
    autoreset_mode : AutoresetMode.NEXT_STEP (default) or AutoresetMode.SAME_STEP
    parallel : bool
        Step the tissues on all of numba's threads (``numba.set_num_threads``); the same
        numbers as the serial step.  Faster only on free cores: on a loaded machine the
        threads wait for each other (docs/environments.md, Speed).
    Other keyword arguments as the single environment (``obs_mode`` must be "vector").
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10, "autoreset_mode": AutoresetMode.NEXT_STEP}
    task_class = None

    def __init__(self, num_envs=1, max_episode_steps=200, scene=None, *, render_mode=None, render_values="pressure",
                 obs_mode="vector", action_mode="group", gauge_fixed=False, kappa_step=0.05, B_step=0.02,
                 K_A_bounds=(0.1, 10.0), B_contrast=1.0, action_cost=0.01, autoreset_mode=AutoresetMode.NEXT_STEP,
                 parallel=False, **task_kwargs):
        num_envs = validate.integer("num_envs", num_envs, minimum=1, maximum=MAX_ENVS)
        max_episode_steps = validate.integer("max_episode_steps", max_episode_steps, minimum=1)
        if obs_mode != "vector":
            raise InputError("the batched environment supports obs_mode='vector' only")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise InputError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        autoreset_mode = AutoresetMode(autoreset_mode)
        if autoreset_mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise InputError(f"autoreset_mode must be NEXT_STEP or SAME_STEP, got {autoreset_mode!r}")
        self.metadata = dict(self.metadata, autoreset_mode=autoreset_mode)
        self.autoreset_mode = autoreset_mode
        self.num_envs = int(num_envs)
        self.max_episode_steps = int(max_episode_steps)
        self.render_mode = render_mode
        self.render_values = render_values
        self.core = EnvCore(self.num_envs, scene, self.task_class(**task_kwargs), action_mode=action_mode,
                            gauge_fixed=gauge_fixed, kappa_step=kappa_step, B_step=B_step, K_A_bounds=K_A_bounds,
                            B_contrast=B_contrast, action_cost=action_cost, horizon=self.max_episode_steps,
                            parallel=bool(parallel))
        self.scene = self.core.scene
        self.single_action_space = self.core.actions.space()
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.single_observation_space = self.core.layout.space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.prev_done = np.zeros(self.num_envs, dtype=np.bool_)
        self._rngs = None
        self._all = np.ones(self.num_envs, dtype=np.bool_)

    def __copy__(self):
        refuse_shallow_copy(self)

    @property
    def observation_names(self):
        return list(self.core.layout.names)

    def _seed_all(self, seed):
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise InputError(f"seed list has {len(seeds)} entries; expected num_envs={self.num_envs}")
        self._rngs = [seeding.np_random(s)[0] for s in seeds]

    def _reset_infos(self, infos, mask):
        """The single env's reset info, batched (values and ``_key`` masks)."""
        time = np.zeros(self.num_envs)
        n_cells = self.core.batch.sizes[:, 2].copy()
        return {"time": time, "_time": mask.copy(), "n_cells": n_cells, "_n_cells": mask.copy()}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed if isinstance(seed, (int, np.integer)) or seed is None else None)
        if seed is not None or self._rngs is None:
            self._seed_all(seed)
        tissues = [None] * self.num_envs
        check_options(options, ("tissue", "tissues"))
        if options:
            if "tissue" in options:
                tissues = [options["tissue"]] * self.num_envs
            if "tissues" in options:
                tissues = list(options["tissues"])
                if len(tissues) != self.num_envs:
                    raise InputError(f"options['tissues'] has {len(tissues)} tissues; expected {self.num_envs}")
        infos = [self.core.reset_env(b, self._rngs[b], tissues[b]) for b in range(self.num_envs)]
        self.prev_done[:] = False
        return self.core.batch.obs.copy(), self._reset_infos(infos, self._all)

    def step(self, actions):
        if self._rngs is None:
            raise RuntimeError("call reset() before step()")
        core = self.core
        done = self.prev_done
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            for b in np.flatnonzero(done):
                core.reset_env(b, self._rngs[b])
            active = ~done
        else:
            active = self._all
        obs, reward, terminated, failed = core.step(actions, active)
        truncated = active & (core.steps >= self.max_episode_steps)
        reward = np.where(active, reward, 0.0)
        terminated = terminated & active
        fout = core.batch.fout
        info = {
            "pure_gauge_fraction": np.where(active, fout[:, sk.O_FRAC], 0.0), "_pure_gauge_fraction": active.copy(),
            "t1_events": np.where(active, core.batch.fb[:, sk.B_T1], 0).astype(np.int64), "_t1_events": active.copy(),
            "t2_events": np.where(active, core.batch.fb[:, sk.B_T2], 0).astype(np.int64), "_t2_events": active.copy(),
            "n_cells": core.batch.sizes[:, 2].copy(), "_n_cells": active.copy(),
            "time": core.time.copy(), "_time": self._all.copy(),
            "error": np.where(active, fout[:, sk.O_ERR], 0.0), "_error": active.copy(),
            "is_success": core.success & active, "_is_success": active.copy(),
        }
        if failed.any():
            info["failure"] = np.array([core.failure_message(b) if failed[b] else "" for b in range(self.num_envs)],
                                       dtype=object)
            info["_failure"] = failed.copy()
        ended = terminated | truncated
        obs = obs.copy()
        if self.autoreset_mode == AutoresetMode.SAME_STEP and ended.any():
            final = np.empty(self.num_envs, dtype=object)
            for b in np.flatnonzero(ended):
                final[b] = obs[b].copy()
            info["final_obs"] = final
            info["_final_obs"] = ended.copy()
            info["final_info"] = {k: v.copy() for k, v in info.items() if not k.startswith("final")}
            info["_final_info"] = ended.copy()
            resets = [core.reset_env(b, self._rngs[b]) for b in np.flatnonzero(ended)]
            obs[ended] = core.batch.obs[ended]
            del resets
            self.prev_done = np.zeros(self.num_envs, dtype=np.bool_)
        else:
            self.prev_done = ended
        return obs, reward, terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from ..physics import observables
        from ..data.render import to_rgb_array

        frames = []
        for b in range(self.num_envs):
            t = self.core.batch.tissue(b)
            v = observables.relative_pressure(t) if self.render_values == "pressure" else observables.cell_shape_index(t)
            frames.append(to_rgb_array(t, v, size=tuple(self.scene.render_size),
                                       centered=self.render_values == "pressure"))
        return tuple(frames)


class ShapeTargetVectorEnv(TissueVectorEnv):
    """Batched ``vmenv/ShapeTarget-v0``."""

    task_class = ShapeTarget


class PatternVectorEnv(TissueVectorEnv):
    """Batched ``vmenv/Pattern-v0``."""

    task_class = Pattern


class MatchingVectorEnv(TissueVectorEnv):
    """Batched ``vmenv/Matching-v0``."""

    task_class = Matching
