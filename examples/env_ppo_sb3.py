# requires: stable_baselines3, torch
"""PPO (stable-baselines3) on vmenv/Pattern-v0: the optional ``rl`` extra.

    pip install -e '.[rl]'    # stable-baselines3 + torch (CPU wheel for Python 3.11 here)
    python examples/env_ppo_sb3.py [--timesteps 20000]

Not run by the default tests.  Exits with a clear message when stable-baselines3 is missing.
"""

import argparse
import os
import sys

import gymnasium as gym

import vmenv  # noqa: F401


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", default=None, help="unused (output directory of the example runner)")
    ap.add_argument("--timesteps", type=int, default=1024 if os.environ.get("VMENV_QUICK") else 20_000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    try:
        import torch
        from stable_baselines3 import PPO
        from stable_baselines3.common.env_checker import check_env
    except ImportError as exc:
        print(f"skipping: this example needs the optional 'rl' extra (stable-baselines3, torch): {exc}")
        return 0
    torch.set_num_threads(1)  # small networks; the machine is shared

    from vmenv.envs.sb3 import make_sb3_vec_env

    env = gym.make("vmenv/Pattern-v0", action_mode="group", gauge_fixed=True)
    check_env(env.unwrapped)
    # train on the native batched env (one compiled call per step for all 16 tissues)
    venv = make_sb3_vec_env("vmenv/Pattern-v0", num_envs=16, seed=args.seed, action_mode="group", gauge_fixed=True)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=256, seed=args.seed, verbose=1)
    model.learn(total_timesteps=args.timesteps)
    obs, _ = env.reset(seed=args.seed + 1)
    total = 0.0
    for _ in range(200):
        action, _ = model.predict(obs, deterministic=True)
        obs, r, term, trunc, info = env.step(action)
        total += r
        if term or trunc:
            break
    print(f"greedy return {total:.3f} (success: {info['is_success']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
