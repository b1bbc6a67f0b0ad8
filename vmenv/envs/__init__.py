"""Layer 7: Gymnasium environments on a heterogeneous vertex-model tissue.

Registered as soon as both vmenv and Gymnasium are imported (:mod:`vmenv._gym`) (each with a native batched ``vector_entry_point``):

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

from .._gym import ENVS, register_envs
from .scene import Plan, Scene
from .tissue_env import MatchingEnv, PatternEnv, ShapeTargetEnv, TissueEnv

register_envs()  # already done if vmenv was imported before gymnasium; idempotent

__all__ = ["Scene", "Plan", "TissueEnv", "ShapeTargetEnv", "PatternEnv", "MatchingEnv", "ENVS"]
