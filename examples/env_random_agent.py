"""A random agent on vmenv/ShapeTarget-v0: the smallest complete loop over an episode.

    .venv/bin/python examples/env_random_agent.py [OUT_DIR] [--steps 200] [--mode group]

With OUT_DIR the last frame (rgb_array) is saved there as random_agent.png.  VMENV_QUICK=1
runs a short episode.
"""

import argparse
import os

import gymnasium as gym
import numpy as np

import vmenv  # registers the vmenv/ environments


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", default=None, help="directory for the last frame")
    ap.add_argument("--steps", type=int, default=20 if os.environ.get("VMENV_QUICK") else 200)
    ap.add_argument("--mode", default="group", choices=["global", "group", "cell"])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    env = gym.make("vmenv/ShapeTarget-v0", action_mode=args.mode, render_mode="rgb_array")
    env.action_space.seed(args.seed)
    obs, info = env.reset(seed=args.seed)
    names = env.unwrapped.observation_names
    print("observation (scaled to order 1):", ", ".join(f"{n}={v:.3g}" for n, v in zip(names, obs)))
    total, pure = 0.0, []
    for step in range(args.steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        total += reward
        pure.append(info["pure_gauge_fraction"])
        if terminated or truncated:
            why = info.get("failure", "success" if info["is_success"] else "time limit")
            print(f"episode ended after {step + 1} steps ({why})")
            break
    # obs[0] is q_mean scaled to order 1, (q - 3.81) / 0.1 (vmenv.envs.observations): the
    # shape index itself comes from the tissue
    q = vmenv.observables.shape_index(env.unwrapped.tissue)
    print(f"return {total:.3f}; final shape index q = {q:.4f} (observed as {obs[0]:.3f}); mean pure-gauge fraction "
          f"of the actions {np.mean(pure):.3f}")
    if args.out:
        import matplotlib.pyplot as plt

        os.makedirs(args.out, exist_ok=True)
        path = os.path.join(args.out, "random_agent.png")
        plt.imsave(path, env.render())
        print("saved", path)


if __name__ == "__main__":
    main()
