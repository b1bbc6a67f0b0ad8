"""An optimisation agent on vmenv/Matching-v0: find the constant per-group action that
reproduces the observation of the hidden parameter set (scipy Nelder-Mead, or a small
CMA-ES-like (mu, lambda) search with --method es).

The policy is a constant action (one log K_A and one B channel per cell group) applied for a
fixed horizon; the objective is minus the mean reward over the last steps of the episode.
Gauge: the common part of the B channel does nothing (pure gauge), so ``gauge_fixed=True``
removes that flat direction from the search.

    .venv/bin/python examples/env_optimise_matching.py [--evals 60] [--method es]

VMENV_QUICK=1 uses a small budget.
"""

import argparse
import os

import gymnasium as gym
import numpy as np
from scipy.optimize import minimize

import vmenv  # noqa: F401


def episode_cost(env, action, seed, horizon):
    env.reset(seed=seed)
    rewards = []
    for _ in range(horizon):
        _, r, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32))
        rewards.append(r)
        if terminated or truncated:
            break
    return -float(np.mean(rewards[-5:]))


def evolution_strategy(f, x0, sigma, evals, rng):
    """A tiny (mu, lambda) evolution strategy with a shrinking step: enough for a few parameters."""
    lam, mu = 8, 3
    x, best = np.array(x0, float), (f(x0), np.array(x0, float))
    n = 1
    while n + lam <= evals:
        pop = np.clip(x + sigma * rng.standard_normal((lam, x.size)), -1, 1)
        costs = np.array([f(p) for p in pop])
        n += lam
        order = np.argsort(costs)
        x = pop[order[:mu]].mean(axis=0)
        if costs[order[0]] < best[0]:
            best = (costs[order[0]], pop[order[0]])
        sigma *= 0.85
    return best


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    quick = bool(os.environ.get("VMENV_QUICK"))
    ap.add_argument("out", nargs="?", default=None, help="unused (output directory of the example runner)")
    ap.add_argument("--evals", type=int, default=12 if quick else 60)
    ap.add_argument("--horizon", type=int, default=10 if quick else 30)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--method", default="nelder-mead", choices=["nelder-mead", "es"])
    args = ap.parse_args()

    env = gym.make("vmenv/Matching-v0", action_mode="group", gauge_fixed=True, scene={"n_cells": 36})
    k = env.action_space.shape[0]
    f = lambda a: episode_cost(env, np.clip(a, -1, 1), args.seed, args.horizon)  # noqa: E731
    zero = f(np.zeros(k))
    if args.method == "es":
        cost, x = evolution_strategy(f, np.zeros(k), 0.5, args.evals, np.random.default_rng(args.seed))
    else:
        res = minimize(f, np.zeros(k), method="Nelder-Mead",
                       options={"maxfev": args.evals, "initial_simplex": np.vstack([np.zeros(k), 0.5 * np.eye(k)])})
        cost, x = res.fun, res.x
    print(f"distance to the hidden observation: no action {zero:.3f} -> optimised {cost:.3f}")
    print("constant action (log K_A channels, then B channels):", np.round(np.clip(x, -1, 1), 3))


if __name__ == "__main__":
    main()
