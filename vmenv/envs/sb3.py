"""Layer 7: Stable-Baselines3 on the native batched environment.

:class:`SB3VecEnv` presents a :class:`vmenv.envs.vector.TissueVectorEnv` (one compiled call
per control step for all tissues) as an SB3 ``VecEnv``: SB3's conventions of auto-reset in
the same step, ``infos[i]["terminal_observation"]`` and ``"TimeLimit.truncated"``, reset
infos in ``reset_infos``.  Needs ``stable-baselines3`` (not a dependency of vmenv)::

    from stable_baselines3 import PPO
    from vmenv.envs.sb3 import make_sb3_vec_env

    venv = make_sb3_vec_env("vmenv/Pattern-v0", num_envs=16, seed=0)
    PPO("MlpPolicy", venv).learn(100_000)
"""

from __future__ import annotations

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from .._gym import ENVS
from ..errors import InputError
from .core import refuse_shallow_copy


class SB3VecEnv(VecEnv):
    """An SB3 VecEnv over a native TissueVectorEnv made with ``autoreset_mode=SAME_STEP``."""

    def __init__(self, venv):
        if venv.autoreset_mode != AutoresetMode.SAME_STEP:
            raise InputError("SB3VecEnv needs a TissueVectorEnv made with autoreset_mode=AutoresetMode.SAME_STEP")
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions = None
        self.render_mode = venv.render_mode

    def __copy__(self):
        refuse_shallow_copy(self)

    def reset(self):
        seeds = self._seeds
        seed = None
        if any(s is not None for s in seeds):
            seed = [s if s is not None else None for s in seeds]
            if all(s is not None for s in seeds):
                seed = [int(s) for s in seeds]
        obs, info = self.venv.reset(seed=seed, options=self._options[0] if self._options[0] else None)
        self._reset_seeds()
        self._reset_options()
        n = self.num_envs
        self.reset_infos = [{k: (v[i].item() if hasattr(v[i], "item") else v[i]) for k, v in info.items()
                             if not k.startswith("_")} for i in range(n)]
        return obs

    def step_async(self, actions):
        self._actions = np.asarray(actions, dtype=np.float32).reshape(self.venv.action_space.shape)

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        dones = terminated | truncated
        infos = []
        final = info.get("final_obs")
        for i in range(self.num_envs):
            d = {"is_success": bool(info["is_success"][i]), "error": float(info["error"][i]),
                 "pure_gauge_fraction": float(info["pure_gauge_fraction"][i]), "t1_events": int(info["t1_events"][i]),
                 "t2_events": int(info["t2_events"][i])}
            if "failure" in info and info["_failure"][i]:
                d["failure"] = info["failure"][i]
            if dones[i]:
                d["terminal_observation"] = final[i]
                d["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            infos.append(d)
        return obs, reward.astype(np.float32), dones, infos

    def close(self):
        self.venv.close()

    def get_images(self):
        """One rgb frame per tissue (``render_mode="rgb_array"``), which SB3's ``VecEnv.render``
        tiles into one image and ``VecVideoRecorder`` records; None per tissue otherwise."""
        frames = self.venv.render()
        return [None] * self.num_envs if frames is None else list(frames)

    def get_attr(self, attr_name, indices=None):
        return [getattr(self.venv, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name, value, indices=None):
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        return [getattr(self.venv, method_name)(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._get_indices(indices)]

    def _get_indices(self, indices):
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return indices


def make_sb3_vec_env(env_id, num_envs=8, seed=None, **kwargs):
    """An SB3 VecEnv of ``num_envs`` tissues of the registered ``env_id`` (its time limit)."""
    import gymnasium as gym

    kwargs.setdefault("max_episode_steps", ENVS[env_id][2])
    venv = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point",
                        autoreset_mode=AutoresetMode.SAME_STEP, **kwargs)
    out = SB3VecEnv(venv.unwrapped if hasattr(venv, "unwrapped") else venv)
    if seed is not None:
        out.seed(seed)
    return out
