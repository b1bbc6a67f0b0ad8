"""vmenv: a fast heterogeneous 2D vertex-model engine (numba) and Gymnasium environments.

The code is laid out by layer, lowest first; a layer imports only the layers below it
(``tests/test_architecture.py`` checks it):

1. ``vmenv.kernels``: numba kernels, arrays in and arrays out.
2. ``vmenv.tissue``: the :class:`Tissue` (planar) and :class:`SphereTissue`, their topology
   tables, T1 and other surgery, the generators.
3. ``vmenv.geometry``: the right-hand side of the dynamics of each geometry (planar, sphere)
   behind one interface with declared capabilities.
4. ``vmenv.physics``: energy and forces, observables, the gauge, the Hessian.
5. ``vmenv.dynamics``: :func:`integrate`, the stiff methods, :func:`relax`.
6. ``vmenv.analysis`` (degeneracy, rigidity) and ``vmenv.data`` (I/O, segmentation, rendering).
7. faces: ``vmenv.envs`` (Gymnasium) and ``vmenv.cli`` (every command).

This module is the public surface: the names below, and the flat module names
``vmenv.generate``, ``vmenv.observables``, ``vmenv.gauge``, ``vmenv.io``, ``vmenv.sphere``, ...
(see :mod:`vmenv._compat`).  Importing vmenv loads neither numba nor the kernels (the names
above are imported on first use, so ``vmenv --help`` is fast), nor Gymnasium; the ``vmenv/``
environment ids are registered as soon as Gymnasium is imported (:mod:`vmenv._gym`).
"""

from typing import TYPE_CHECKING

from . import _compat, _gym
from ._version import __version__
from .errors import ConvergenceWarning, InputError, SimulationError, VmenvError

# name -> module defining it: imported on first use, so that ``import vmenv.cli`` (``vmenv
# --help``) does not load numba and the kernels
_LAZY = {
    "Trajectory": "vmenv.dynamics.integrate", "integrate": "vmenv.dynamics.integrate",
    "RelaxResult": "vmenv.dynamics.relax", "relax": "vmenv.dynamics.relax",
    "energy": "vmenv.physics.energy", "forces": "vmenv.physics.energy",
    "SphereTissue": "vmenv.tissue.sphere", "T1Event": "vmenv.tissue.surgery",
    "AffineFlow": "vmenv.tissue.tissue", "Tissue": "vmenv.tissue.tissue",
}

if TYPE_CHECKING:  # the same names, eagerly, for type checkers and documentation tools
    from .dynamics.integrate import Trajectory, integrate
    from .dynamics.relax import RelaxResult, relax
    from .physics import gauge, observables
    from .physics.energy import energy, forces
    from .tissue import generate
    from .tissue.sphere import SphereTissue
    from .tissue.surgery import T1Event
    from .tissue.tissue import AffineFlow, Tissue

_compat.install()
_gym.register_when_imported()


def __getattr__(name):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    return _compat.package_getattr(name)


__all__ = [
    "Tissue", "AffineFlow", "SphereTissue", "energy", "forces", "integrate", "relax", "Trajectory", "RelaxResult", "T1Event",
    "SimulationError", "VmenvError", "InputError", "ConvergenceWarning", "generate", "observables", "gauge",
]


def __dir__():
    return sorted(set(globals()) | set(__all__))
