"""Environment speed: steps/s of a 64-cell periodic tissue with 5 substeps, single and batched
(serial and on numba's threads), the cold start (fresh process, empty numba cache: first make +
reset + step) with the compile time of each numba function, and what each scene skip saves
(stress tensor, T1 search, rendering).

Prints medians over repeats and ratios measured in the same run (CartPole through
``gymnasium.make`` is measured too, for scale); asserts nothing.

    .venv/bin/python benchmarks/bench_envs.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import gymnasium as gym
import numba
import numpy as np

import vmenv  # registers the environments
import vmenv.envs

ENV_ID = "vmenv/ShapeTarget-v0"
BASE = dict(n_cells=64, substeps=5)


def steps_per_second(env, n_steps, repeats, batch=1):
    """Median env-steps/s of env.step with fixed random actions (resets excluded)."""
    rng = np.random.default_rng(0)
    shape = env.action_space.shape
    acts = [0.2 * rng.uniform(-1, 1, shape).astype(env.action_space.dtype) for _ in range(16)]
    rates = []
    env.reset(seed=0)
    for _ in range(repeats):
        t0 = time.perf_counter()
        for k in range(n_steps):
            out = env.step(acts[k % 16])
            if batch == 1 and (out[2] or out[3]):
                env.reset()
        rates.append(n_steps * batch / (time.perf_counter() - t0))
    return float(np.median(rates))


def cartpole(n_steps, repeats):
    env = gym.make("CartPole-v1")
    rates = []
    env.reset(seed=0)
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n_steps):
            _, _, term, trunc, _ = env.step(env.action_space.sample())
            if term or trunc:
                env.reset()
        rates.append(n_steps / (time.perf_counter() - t0))
    return float(np.median(rates))


def single(scene_changes=None, n_steps=2000, repeats=5, render=False, **kw):
    scene = dict(BASE, **(scene_changes or {}))
    env = gym.make(ENV_ID, scene=scene, target_q=10.0, render_mode="rgb_array" if render else None, **kw)
    if render:
        base_step = env.step

        def step_and_render(a):
            out = base_step(a)
            env.render()
            return out

        env.step = step_and_render
    return steps_per_second(env, n_steps, repeats)


def batched(num_envs, n_steps, repeats, parallel=False):
    venv = gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point", scene=BASE,
                        target_q=10.0, parallel=parallel)
    return steps_per_second(venv, n_steps, repeats, batch=num_envs)


COLD = ("import time; t0 = time.perf_counter(); import gymnasium as gym, vmenv, numpy as np; "
        "env = gym.make('vmenv/ShapeTarget-v0'); env.reset(seed=0); env.step(env.action_space.sample()); "
        "print(time.perf_counter() - t0)")


COLD_BREAKDOWN = """
import collections, time
from numba.core import event
stack, own = [], collections.Counter()


class Compiles(event.Listener):
    # compile time of each numba function, less that of the functions it compiles in turn
    def on_start(self, ev):
        f = ev.data["dispatcher"].py_func
        stack.append([f.__module__ + "." + f.__name__, time.perf_counter(), 0.0])

    def on_end(self, ev):
        name, t0, inner = stack.pop()
        d = time.perf_counter() - t0
        own[name] += d - inner
        if stack:
            stack[-1][2] += d


event.register("numba:compile", Compiles())
t0 = time.perf_counter()
import gymnasium as gym, vmenv
t1 = time.perf_counter()
env = gym.make("vmenv/ShapeTarget-v0")
env.reset(seed=0)
t2 = time.perf_counter()
env.step(env.action_space.sample())
t3 = time.perf_counter()
print(f"import {t1 - t0:.1f} s, make + reset {t2 - t1:.1f} s, first step {t3 - t2:.2f} s; numba compiling "
      f"{sum(own.values()):.1f} s, of which:")
for name, sec in own.most_common(8):
    print(f"  {sec:5.2f} s  {name}")
"""


def cold_breakdown():
    """The cold start again (empty cache), with where its time goes."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        return subprocess.run([sys.executable, "-c", COLD_BREAKDOWN], env=env, capture_output=True, text=True,
                              check=True).stdout


def cold_start():
    """Seconds of import + first make + reset + step in a fresh process with an empty numba
    cache (the layouts are relaxed and the kernels compiled), and the same with the cache warm."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        cold = float(subprocess.run([sys.executable, "-c", COLD], env=env, capture_output=True, text=True,
                                    check=True).stdout.split()[-1])
        warm = float(subprocess.run([sys.executable, "-c", COLD], env=env, capture_output=True, text=True,
                                    check=True).stdout.split()[-1])
    return cold, warm


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps (noisier)")
    ap.add_argument("--no-cold", action="store_true", help="skip the cold-start measurement")
    args = ap.parse_args()
    n, reps = (400, 3) if args.quick else (2000, 5)
    # warm up the numba kernels and the layout cache (every layout: a reset that relaxes one
    # would be timed as a step)
    vmenv.envs.Scene(**BASE).layouts()
    single(n_steps=10, repeats=1)
    batched(4, 2, 1)

    rows = []
    ref = cartpole(n, reps)
    rows.append(("CartPole-v1 via gymnasium.make (scale)", ref))
    full = single(n_steps=n, repeats=reps)
    rows.append(("single env, gymnasium.make, default scene", full))
    raw = gym.make(ENV_ID, scene=BASE, target_q=10.0).unwrapped
    rows.append(("single env, unwrapped", steps_per_second(raw, n, reps)))
    rows.append(("batched env, 256 envs (env-steps/s)", batched(256, max(4, n // 200), reps)))
    batched(4, 2, 1, parallel=True)  # compile the threaded step
    rows.append((f"batched, 256 envs, parallel=True, {numba.get_num_threads()} threads",
                 batched(256, max(4, n // 200), reps, parallel=True)))
    print(f"{'configuration':55s} {'steps/s':>10s} {'/ CartPole':>10s}")
    for name, rate in rows:
        print(f"{name:55s} {rate:10.0f} {rate / ref:10.3f}")
    print("goals: single >= 10,000/s and >= 0.15 x CartPole; batched 256 >= 50,000 env-steps/s")
    if not args.no_cold:
        cold, warm = cold_start()
        print(f"\ncold start (fresh process, empty numba cache; first make + reset + step): {cold:.1f} s "
              f"(goal < 10 s); same with the cache warm: {warm:.1f} s")
        print(cold_breakdown())

    print("\nwhat each skip saves (single env, gymnasium.make; ratio = skipped / computed)")
    skips = [
        ("stress tensor", dict(observables=("shape", "area", "pressure", "elongation", "neighbours", "t1")), {}),
        ("T1 search", dict(t1=False), {}),
    ]
    for name, off, on in skips:
        r_off = single(off, n_steps=n, repeats=reps)
        r_on = single(on, n_steps=n, repeats=reps)
        print(f"{name:40s} computed {r_on:9.0f}/s  skipped {r_off:9.0f}/s  ratio {r_off / r_on:6.3f}")
    m = max(20, n // 50)
    r_render = single(n_steps=m, repeats=reps, render=True)
    r_plain = single(n_steps=m, repeats=reps)
    print(f"{'rendering (rgb_array every step)':40s} computed {r_render:9.0f}/s  skipped {r_plain:9.0f}/s  "
          f"ratio {r_plain / r_render:6.1f}")


if __name__ == "__main__":
    main()
