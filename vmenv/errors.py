"""Exceptions raised by vmenv.

Bad input is an :class:`InputError` (a ``ValueError``) whose message names the offending
argument, cell, vertex, parameter or file and the bad value: the CLI prints exactly these
(and :class:`SimulationError`) as one line, and treats any other exception as a bug.  Numerical failure during a run is a :class:`SimulationError`, which carries the
last valid state so that nothing already computed is lost.
"""

from __future__ import annotations


class VmenvError(Exception):
    """Base class of vmenv's own exceptions."""


class InputError(VmenvError, ValueError):
    """Bad input, found by vmenv's own checks (:mod:`vmenv.validate`, Tissue validation, the
    readers): the message names the argument, cell or file and the bad value.  A subclass of
    ``ValueError``, so ``except ValueError`` still catches it."""


class PrecisionWarning(UserWarning):
    """A computation that float64 can only carry out with a visible loss of digits (e.g. a
    gauge shift much larger than the target areas)."""


class ConvergenceWarning(UserWarning):
    """An iterative method stopped short of the tolerance it was asked for (e.g. ``relax``
    reaching ``max_iter`` or stalling); the result says why (``RelaxResult.reason``)."""


class SimulationError(VmenvError, RuntimeError):
    """A run could not continue: a step gave non-finite positions or an invalid mesh.

    Attributes
    ----------
    step, time : int, float
        The step index and the time at the start of the step that failed.
    cells : list of int
        Cells found inverted, self-intersecting or non-finite (may be empty when the failure
        is not attributable to cells, e.g. a NaN parameter).
    last_valid : Tissue or None
        The last tissue that passed validation.
    trajectory : Trajectory or None
        Everything saved up to the failure.
    """

    def __init__(self, message, *, step=None, time=None, cells=(), last_valid=None, trajectory=None):
        super().__init__(message)
        self.step = step
        self.time = time
        self.cells = list(cells)
        self.last_valid = last_valid
        self.trajectory = trajectory


def warn_deprecated(old: str, new: str, *, stacklevel: int = 3) -> None:
    """The DeprecationWarning of a name kept one release: ``old`` is now ``new``."""
    import warnings

    warnings.warn(f"{old} is deprecated; use {new}", DeprecationWarning, stacklevel=stacklevel)


def deprecated_alias(func, old: str, new: str):
    """``func`` under its old name ``old``: the same call, with a DeprecationWarning naming
    ``new``."""
    import functools

    @functools.wraps(func)
    def alias(*args, **kwargs):
        warn_deprecated(old, new)
        return func(*args, **kwargs)

    alias.__name__ = alias.__qualname__ = old.rsplit(".", 1)[-1].split("(")[0]
    alias.__doc__ = f"Deprecated alias of :func:`{new}` (kept one release)."
    return alias
