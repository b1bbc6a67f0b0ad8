"""Layer 4: Gymnasium environments on a heterogeneous vertex-model tissue.

Registered on ``import vmenv`` (each with a native batched ``vector_entry_point``):

=========================  =======================================  =================
id                         task                                     max_episode_steps
=========================  =======================================  =================
``vmenv/ShapeTarget-v0``   reach a target mean shape index q        200
``vmenv/Pattern-v0``       reach a pattern of group relative        200
                           pressures
``vmenv/Matching-v0``      reach the observation of a hidden        50
                           parameter set (optimisation agents)
=========================  =======================================  =================

Agents act on K_A and A0 in coordinates that commute with the gauge
(:mod:`vmenv.envs.actions`) and observe gauge-invariant statistics only
(:mod:`vmenv.envs.observations`); what is simulated is a :class:`Scene`.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from .scene import Plan, Scene
from .tissue_env import MatchingEnv, PatternEnv, ShapeTargetEnv, TissueEnv

ENVS = {
    "vmenv/ShapeTarget-v0": ("ShapeTargetEnv", "ShapeTargetVectorEnv", 200),
    "vmenv/Pattern-v0": ("PatternEnv", "PatternVectorEnv", 200),
    "vmenv/Matching-v0": ("MatchingEnv", "MatchingVectorEnv", 50),
}


def _register():
    for env_id, (single, vector, steps) in ENVS.items():
        if env_id in registry:
            continue
        register(id=env_id, entry_point=f"vmenv.envs.tissue_env:{single}",
                 vector_entry_point=f"vmenv.envs.vector:{vector}", max_episode_steps=steps)


_register()

__all__ = ["Scene", "Plan", "TissueEnv", "ShapeTargetEnv", "PatternEnv", "MatchingEnv", "ENVS"]
