"""Old module paths: the flat names users import (``vmenv.io``) and deprecated ones.

The package is laid out by layer (``vmenv.tissue``, ``vmenv.geometry``, ...), but users import
a flat surface: ``vmenv.io``, ``vmenv.generate``, ``vmenv.sphere`` keep working as the very
same module objects, found on first import by :class:`_PublicFinder` (no file at the old path,
so the layer folders stay the one home of the code).  Paths that only existed because of the
old flat layout (``vmenv.model``, ``vmenv.topology``, the ``vmenv.integrate`` module) stay one
release as aliases that emit :class:`DeprecationWarning` on use.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import types
import warnings

# old flat name -> its layer module; the same module object, no warning
PUBLIC = {
    "vmenv.generate": "vmenv.tissue.generate",
    "vmenv.sphere": "vmenv.tissue.sphere",
    "vmenv.observables": "vmenv.physics.observables",
    "vmenv.gauge": "vmenv.physics.gauge",
    "vmenv.hessian": "vmenv.physics.hessian",
    "vmenv.degeneracy": "vmenv.analysis.degeneracy",
    "vmenv.rigidity": "vmenv.analysis.rigidity",
    "vmenv.io": "vmenv.data.io",
    "vmenv.segmentation": "vmenv.data.segmentation",
    "vmenv.render": "vmenv.data.render",
}

# old name -> new home; warns (DeprecationWarning) when an attribute is read through it
DEPRECATED = {
    "vmenv.model": "vmenv.geometry.planar",
    "vmenv.topology": "vmenv.tissue.surgery",
    "vmenv.integrate": "vmenv.dynamics.integrate",  # the name vmenv.integrate is the function
    "vmenv.stiff": "vmenv.dynamics.stiff",
    "vmenv.report": "vmenv.cli.report",
}


class _Loader(importlib.abc.Loader):
    def __init__(self, target):
        self.target = target

    def create_module(self, spec):
        module = importlib.import_module(self.target)
        self.spec = module.__spec__
        return module

    def exec_module(self, module):
        # already executed under its own name; the import system set __spec__ to the alias's
        module.__spec__ = self.spec


class _PublicFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):
        if fullname in PUBLIC:
            return importlib.util.spec_from_loader(fullname, _Loader(PUBLIC[fullname]))
        return None


class _DeprecatedModule(types.ModuleType):
    """Forwards attribute reads to the new module, warning each time."""

    def __init__(self, old, new):
        super().__init__(old, f"Deprecated alias of {new}.")
        self._new = new

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        warnings.warn(f"{self.__name__} is deprecated; import {name} from {self._new}", DeprecationWarning,
                      stacklevel=2)
        return getattr(importlib.import_module(self._new), name)


def install():
    if not any(isinstance(f, _PublicFinder) for f in sys.meta_path):
        sys.meta_path.append(_PublicFinder())
    for old, new in DEPRECATED.items():
        # registered up front (not found by a finder) so that importing one never rebinds
        # the attribute of the same name on vmenv (vmenv.integrate is the function)
        sys.modules.setdefault(old, _DeprecatedModule(old, new))


def package_getattr(name):
    """vmenv.__getattr__: the flat public modules, loaded on first use."""
    full = f"vmenv.{name}"
    if full in PUBLIC:
        return importlib.import_module(full)
    if full in DEPRECATED:
        return sys.modules[full]
    raise AttributeError(f"module 'vmenv' has no attribute {name!r}")
