"""Baselines of every registered task: random, zero, the best constant action (grid search)
and PPO (stable-baselines3 on the native batched env), with success rates.

    .venv/bin/python benchmarks/env_baselines.py --episodes 32            # no PPO
    /tmp/rlvenv/bin/python benchmarks/env_baselines.py --ppo 100000 1000000 --out results.json

Every policy is scored on the same evaluation episodes (seeds ``10_000 + i``): mean return
and the fraction of episodes ending in success (``info["is_success"]``).  The constant-action
grid is every action with entries in {-1, 0, 1} (group mode, 2 groups: 81 actions), each
scored on ``--grid-episodes`` episodes; the best by mean return is then scored on the
evaluation episodes.  Prints a Markdown table (the one in docs/environments.md).
"""

from __future__ import annotations

import argparse
import itertools
import json
import time

import gymnasium as gym
import numpy as np

import vmenv  # noqa: F401  (registers the environments)
from vmenv.envs import ENVS

EVAL_SEED = 10_000


def evaluate(env_id, policy, episodes, seed=EVAL_SEED, **kw):
    """(mean return, success rate) of policy(obs batch) -> actions over `episodes` episodes,
    one per sub-env of a batched env (first episode of each)."""
    steps = ENVS[env_id][2]
    venv = gym.make_vec(env_id, num_envs=episodes, vectorization_mode="vector_entry_point", max_episode_steps=steps,
                        **kw)
    obs, _ = venv.reset(seed=seed)
    total = np.zeros(episodes)
    done = np.zeros(episodes, dtype=bool)
    success = np.zeros(episodes, dtype=bool)
    failed = np.zeros(episodes, dtype=bool)
    while not done.all():
        obs, r, term, trunc, info = venv.step(policy(obs))
        total += np.where(done, 0.0, r)
        ended = (term | trunc) & ~done
        success |= ended & info["is_success"]
        if "_failure" in info:
            failed |= ended & info["_failure"]
        done |= ended
    venv.close()
    return float(total.mean()), float(success.mean()), float(failed.mean())


def constant(a, n):
    a = np.asarray(a, dtype=np.float32)
    return lambda obs: np.tile(a, (n, 1))


def best_constant(env_id, grid_episodes, dim):
    best = None
    for a in itertools.product((-1.0, 0.0, 1.0), repeat=dim):
        ret, succ, _ = evaluate(env_id, constant(a, grid_episodes), grid_episodes, seed=0)
        if best is None or ret > best[1]:
            best = (a, ret, succ)
    return best


def ppo(env_id, total_steps, seed=0, num_envs=16):
    from stable_baselines3 import PPO
    from vmenv.envs.sb3 import make_sb3_vec_env

    venv = make_sb3_vec_env(env_id, num_envs=num_envs, seed=seed)
    model = PPO("MlpPolicy", venv, n_steps=256, batch_size=256, n_epochs=10, gamma=0.98, seed=seed, device="cpu",
                verbose=0)
    t0 = time.perf_counter()
    model.learn(total_steps)
    return model, time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=64, help="evaluation episodes per policy")
    ap.add_argument("--grid-episodes", type=int, default=8)
    ap.add_argument("--ppo", type=int, nargs="*", default=[], help="PPO training budgets (env steps)")
    ap.add_argument("--envs", nargs="*", default=sorted(ENVS))
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    args = ap.parse_args()
    rows = []
    for env_id in args.envs:
        probe = gym.make(env_id)
        dim = probe.action_space.shape[0]
        rng = np.random.default_rng(0)
        n = args.episodes
        res = {"env": env_id}
        res["random"] = evaluate(env_id, lambda obs: rng.uniform(-1, 1, (obs.shape[0], dim)).astype(np.float32), n)
        res["zero"] = evaluate(env_id, constant(np.zeros(dim), n), n)
        a, _, _ = best_constant(env_id, args.grid_episodes, dim)
        res["best_constant"] = evaluate(env_id, constant(a, n), n) + (list(a),)
        for budget in args.ppo:
            model, secs = ppo(env_id, budget)
            res[f"ppo_{budget}"] = evaluate(env_id, lambda obs: model.predict(obs, deterministic=True)[0], n) + (secs,)
        rows.append(res)
        print(json.dumps(res), flush=True)
    cols = ["random", "zero", "best_constant"] + [f"ppo_{b}" for b in args.ppo]
    print("\n| task | " + " | ".join(cols) + " |")
    print("|---|" + "---|" * len(cols))
    for res in rows:
        cells = [f"{res[c][0]:.1f} ({100 * res[c][1]:.0f} %)" for c in cols]
        print(f"| {res['env']} | " + " | ".join(cells) + " |")
    print("\nentries: mean return (success rate) over", args.episodes, "evaluation episodes")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
