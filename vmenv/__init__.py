"""vmenv: a fast heterogeneous 2D vertex-model engine (numba) and Gymnasium environments.

Layers, lowest first: ``vmenv.kernels`` (numba), the tissue model (:class:`Tissue`,
:mod:`vmenv.generate`, :mod:`vmenv.observables`, :mod:`vmenv.gauge`), drivers
(:func:`integrate`, :func:`relax`), faces (environments, CLI).
"""

from . import gauge, generate, observables
from . import envs  # registers the vmenv/ Gymnasium environments
from .errors import SimulationError, VmenvError
from .integrate import RelaxResult, Trajectory, integrate, relax
from .model import energy, forces
from .sphere import SphereTissue
from .tissue import AffineFlow, Tissue
from .topology import T1Event

__version__ = "0.1.0"

__all__ = [
    "Tissue", "AffineFlow", "SphereTissue", "energy", "forces", "integrate", "relax", "Trajectory", "RelaxResult", "T1Event",
    "SimulationError", "VmenvError", "generate", "observables", "gauge",
]
