"""Registration of the vmenv/ Gymnasium environments without importing Gymnasium.

``import vmenv`` must not load the Gymnasium face (it is slow to import and the engine does
not need it).  The ids are registered with entry-point strings, so registering imports nothing
of ``vmenv.envs``; and if Gymnasium is not imported yet, registration waits for it: the first
``import gymnasium`` anywhere registers the ids right after Gymnasium finished importing, so
``gym.make("vmenv/ShapeTarget-v0")`` works after ``import vmenv`` in either order.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import sys

# id -> (single env class, native vector env class, max_episode_steps)
ENVS = {
    "vmenv/ShapeTarget-v0": ("ShapeTargetEnv", "ShapeTargetVectorEnv", 200),
    "vmenv/Pattern-v0": ("PatternEnv", "PatternVectorEnv", 200),
    "vmenv/Matching-v0": ("MatchingEnv", "MatchingVectorEnv", 50),
}


def register_envs():
    from gymnasium.envs.registration import register, registry

    for env_id, (single, vector, steps) in ENVS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=f"vmenv.envs.tissue_env:{single}",
                     vector_entry_point=f"vmenv.envs.vector:{vector}", max_episode_steps=steps)


class _AfterGymnasium(importlib.abc.MetaPathFinder):
    """Finds ``gymnasium`` like the path finder does, and registers once it has executed."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname != "gymnasium":
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None:
            return spec
        run = spec.loader.exec_module

        def exec_then_register(module):
            run(module)
            sys.meta_path[:] = [f for f in sys.meta_path if not isinstance(f, _AfterGymnasium)]
            register_envs()

        spec.loader.exec_module = exec_then_register
        return spec


def register_when_imported():
    if "gymnasium" in sys.modules:
        register_envs()
    elif not any(isinstance(f, _AfterGymnasium) for f in sys.meta_path):
        sys.meta_path.insert(0, _AfterGymnasium())
