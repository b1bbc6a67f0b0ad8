"""Stable-Baselines3 on the environments (skipped without stable-baselines3)."""

import warnings

import gymnasium as gym
import numpy as np
import pytest

sb3 = pytest.importorskip("stable_baselines3")

from stable_baselines3.common.env_checker import check_env  # noqa: E402

import vmenv  # noqa: E402,F401
from vmenv.envs import ENVS  # noqa: E402

SMALL = dict(n_cells=16, n_layouts=2)


@pytest.mark.parametrize("env_id", sorted(ENVS))
def test_sb3_check_env_on_every_registered_env(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make(env_id, scene=SMALL).unwrapped)
        check_env(gym.make(env_id, scene=SMALL, action_mode="cell").unwrapped)
        check_env(gym.make(env_id, scene=dict(SMALL, geometry="driven"), action_mode="global").unwrapped)
        # the per-cell table is 2D by design: SB3 recommends (warns) flattening it, nothing else
        warnings.filterwarnings("ignore", message=".*unconventional shape.*")
        check_env(gym.make(env_id, scene=SMALL, obs_mode="dict").unwrapped, skip_render_check=True)


def test_sb3_vec_env_follows_sb3_conventions_and_ppo_runs():
    from stable_baselines3 import PPO
    from vmenv.envs.sb3 import make_sb3_vec_env

    venv = make_sb3_vec_env("vmenv/Pattern-v0", num_envs=4, seed=0, scene=SMALL, max_episode_steps=5)
    obs = venv.reset()
    assert obs.shape == (4,) + venv.observation_space.shape and venv.reset_infos[0]["n_cells"] == 16
    for _ in range(5):
        obs, rew, dones, infos = venv.step(np.zeros((4,) + venv.action_space.shape, np.float32))
    assert dones.all() and all(i["TimeLimit.truncated"] for i in infos)
    assert all(venv.observation_space.contains(i["terminal_observation"]) for i in infos)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(128)


def test_sb3_vec_env_renders_the_tissues_tiled():
    """SB3's VecEnv.render convention for 'rgb_array': the frames of get_images, tiled."""
    from stable_baselines3.common.vec_env.base_vec_env import tile_images
    from vmenv.envs.sb3 import make_sb3_vec_env

    venv = make_sb3_vec_env("vmenv/Pattern-v0", num_envs=3, seed=0, scene=dict(SMALL, render_size=(32, 40)),
                            render_mode="rgb_array")
    venv.reset()
    frames = venv.get_images()
    assert len(frames) == 3 and all(f.shape == (32, 40, 3) and f.dtype == np.uint8 for f in frames)
    assert not np.array_equal(frames[0], frames[1])  # each tissue its own picture
    assert np.array_equal(venv.render(), tile_images(frames))
