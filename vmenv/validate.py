"""Layer 0: the argument validators every public entry point uses.

Each validator checks one argument and returns it normalised (a Python ``float`` or ``int``,
or a float64 array), or raises :class:`vmenv.errors.InputError` whose message names the
function, the argument and the bad value::

    >>> positive("dt", 0, where="integrate")
    Traceback (most recent call last):
    ...
    vmenv.errors.InputError: integrate: dt must be a positive finite number, got 0

They are cheap (O(1), or one numpy pass over an array) and meant for API entry points only,
never for a hot loop.  The numerical limits:

* :data:`MIN_RTOL`: a relative tolerance below ~50 machine epsilons cannot be met by any
  float64 computation (round-off alone exceeds it), so a solver asked for it never stops;
* :data:`MAX_CELLS`, :data:`MAX_ITERATIONS`: upper bounds of sizes and iteration counts
  a call may ask for (a generator's cells, Lloyd or settle steps), so a mistyped number is
  refused at once, naming the bound, instead of running for hours; :func:`memory` refuses an
  allocation larger than the machine's memory (frames of a run) before it is made;
* :data:`MAX_SCALE`: the largest energy or force scale (``K_A A^2``, ``K_L L^2``, a mean
  area...) accepted; solvers square such numbers (error norms, energies of sums), and
  ``MAX_SCALE**2`` is still far below the float64 maximum (1.8e308), so nothing overflows.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from .errors import InputError

__all__ = [
    "EPS", "MIN_RTOL", "MAX_SCALE", "number", "finite", "positive", "nonnegative", "in_range", "integer",
    "tolerance", "scale", "finite_array", "one_of", "instance", "times", "memory", "memory_limit",
    "INT64_MIN", "INT64_MAX", "MAX_CELLS", "MAX_ITERATIONS",
]

EPS = float(np.finfo(np.float64).eps)
MIN_RTOL = 1e-14
MAX_SCALE = 1e100
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1
# Upper bounds of what a call may ask for, so that a mistyped size ends at once, not after hours:
# a million cells is far above every study of the project (tessellated in about a minute)...
MAX_CELLS = 1_000_000
# ... and a million iterations of a generator's or an environment's inner loop (Lloyd steps,
# settle steps, substeps) is far beyond where any of them stops changing anything
MAX_ITERATIONS = 1_000_000


def _prefix(where):
    return f"{where}: " if where else ""


def _show(value):
    """The bad value as it would be typed (floats shortest, others repr, long ones cut)."""
    text = repr(value) if not isinstance(value, float) else f"{value:g}" if math.isfinite(value) else str(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _is_real(value):
    """A real number (Python or numpy, or a 0-d numeric array); bool is not a number here."""
    if isinstance(value, (bool, np.bool_)):
        return False
    if isinstance(value, numbers.Real):
        return True
    return isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf"


def number(name, value, *, where="", what="a number", allow_inf=False) -> float:
    """``value`` as a float: a real number (not bool, not a string), finite unless ``allow_inf``."""
    if not _is_real(value):
        raise InputError(f"{_prefix(where)}{name} must be {what}, got {_show(value)} ({type(value).__name__})")
    x = float(value)
    if math.isnan(x) or (math.isinf(x) and not allow_inf):
        raise InputError(f"{_prefix(where)}{name} must be {what}, got {_show(value)}")
    return x


def finite(name, value, *, where="") -> float:
    """A finite real number."""
    return number(name, value, where=where, what="a finite number")


def positive(name, value, *, where="") -> float:
    """A finite number > 0."""
    x = number(name, value, where=where, what="a positive finite number")
    if not x > 0:
        raise InputError(f"{_prefix(where)}{name} must be a positive finite number, got {_show(value)}")
    return x


def nonnegative(name, value, *, where="") -> float:
    """A finite number >= 0."""
    x = number(name, value, where=where, what="a non-negative finite number")
    if not x >= 0:
        raise InputError(f"{_prefix(where)}{name} must be a non-negative finite number, got {_show(value)}")
    return x


def in_range(name, value, lo=None, hi=None, *, where="", closed=(True, True)) -> float:
    """A finite number in [lo, hi] (``closed`` says which ends are included; None: unbounded)."""
    x = finite(name, value, where=where)
    low_ok = lo is None or (x >= lo if closed[0] else x > lo)
    high_ok = hi is None or (x <= hi if closed[1] else x < hi)
    if not (low_ok and high_ok):
        left = "-inf" if lo is None else f"{lo:g}"
        right = "inf" if hi is None else f"{hi:g}"
        interval = f"{'[' if closed[0] and lo is not None else '('}{left}, {right}{']' if closed[1] and hi is not None else ')'}"
        raise InputError(f"{_prefix(where)}{name} must be in {interval}, got {_show(value)}")
    return x


def integer(name, value, *, where="", minimum=None, maximum=None) -> int:
    """An integer (Python or numpy; not bool, not a float such as 3.0) within the bounds, and
    always within int64 (the compiled loops take int64: a larger one is a typing error there)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise InputError(f"{_prefix(where)}{name} must be an integer, got {_show(value)} ({type(value).__name__})")
    n = int(value)
    low = INT64_MIN if minimum is None else max(minimum, INT64_MIN)
    high = INT64_MAX if maximum is None else min(maximum, INT64_MAX)
    if n < low:
        raise InputError(f"{_prefix(where)}{name} must be >= {low}, got {_show(n)}")
    if n > high:
        raise InputError(f"{_prefix(where)}{name} must be <= {high}, got {_show(n)}")
    return n


def tolerance(name, value, *, where="", allow_zero=False, minimum=MIN_RTOL) -> float:
    """A relative tolerance float64 can honour: finite, >= ``minimum`` (or exactly 0 when
    ``allow_zero``).  A smaller one cannot be met through round-off, so a solver asked for
    it would run until its iteration limit."""
    x = nonnegative(name, value, where=where) if allow_zero else positive(name, value, where=where)
    if x == 0 and allow_zero:
        return x
    if x < minimum:
        raise InputError(f"{_prefix(where)}{name} = {x:g} is below what float64 can honour "
                         f"(minimum {minimum:g}, about {minimum / EPS:.0f} machine epsilons)")
    return x


def scale(name, value, *, where="", limit=MAX_SCALE, detail="") -> np.ndarray:
    """Magnitudes (a number or an array, e.g. ``K_A * A0**2`` per cell) that stay below
    ``limit``, so that squaring or summing them cannot overflow float64.  ``detail`` says how
    an offending entry is named (``"of cell {i}"``); returns the values as a float64 array."""
    with np.errstate(over="ignore", invalid="ignore"):
        a = np.abs(np.asarray(value, dtype=np.float64))
    bad = np.flatnonzero(~(a.ravel() <= limit))
    if bad.size:
        i = int(bad[0])
        which = " " + detail.format(i=i) if detail else ""
        raise InputError(f"{_prefix(where)}{name}{which} is {a.ravel()[i]:.3g}, above {limit:g}: "
                         "forces and energies this large overflow float64 in a run; rescale the units")
    return a


def finite_array(name, value, *, where="", shape=None, dtype=np.float64) -> np.ndarray:
    """A numeric array (not object, not bool), of ``shape`` when given (-1: any length), every
    entry finite; returned as a new array of ``dtype``."""
    a = np.asarray(value)
    if a.dtype == object or a.dtype == np.bool_ or a.dtype.kind not in "iuf":
        raise InputError(f"{_prefix(where)}{name} must be an array of real numbers, got dtype {a.dtype}")
    if shape is not None and (a.ndim != len(shape) or any(s not in (-1, n) for s, n in zip(shape, a.shape))):
        want = "(" + ", ".join("n" if s == -1 else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise InputError(f"{_prefix(where)}{name} must have shape {want}, got {a.shape}")
    out = np.array(a, dtype=dtype)
    if out.dtype.kind == "f":
        bad = np.flatnonzero(~np.isfinite(out.ravel()))
        if bad.size:
            where_idx = np.unravel_index(int(bad[0]), out.shape) if out.ndim > 1 else int(bad[0])
            raise InputError(f"{_prefix(where)}{name} has a non-finite entry {out.ravel()[bad[0]]} at index {where_idx}")
    return out


def one_of(name, value, choices, *, where=""):
    """One of ``choices`` (compared with ==; a non-hashable value is simply not one of them)."""
    try:
        ok = any(value == c and type(value) is type(c) for c in choices)
    except Exception:  # noqa: BLE001 - an array compared with a string: not a choice
        ok = False
    if not ok:
        raise InputError(f"{_prefix(where)}{name} must be one of {list(choices)}, got {_show(value)}")
    return value


def instance(name, value, types, *, where="", what=None):
    """``value`` if it is an instance of ``types``, else an InputError naming the type wanted."""
    if not isinstance(value, types):
        wanted = what or " or ".join(t.__name__ for t in (types if isinstance(types, tuple) else (types,)))
        raise InputError(f"{_prefix(where)}{name} must be {wanted}, got {type(value).__name__}")
    return value


def times(name, value, lo, hi, *, where="") -> np.ndarray:
    """A non-empty list of finite, strictly increasing times inside [lo, hi] (a float64 array)."""
    a = finite_array(name, value, where=where).ravel()
    if a.size == 0:
        raise InputError(f"{_prefix(where)}{name} is empty; give at least one time")
    down = np.flatnonzero(np.diff(a) <= 0)
    if down.size:
        k = int(down[0]) + 1
        raise InputError(f"{_prefix(where)}{name} must increase strictly, but entry {k} ({a[k]:g}) follows {a[k - 1]:g}")
    slack = 1e-12 * max(1.0, abs(hi))
    outside = np.flatnonzero((a < lo) | (a > hi + slack))
    if outside.size:
        k = int(outside[0])
        raise InputError(f"{_prefix(where)}{name} entry {k} ({a[k]:g}) is outside [{lo:g}, {hi:g}]")
    return a


def memory_limit() -> int:
    """Bytes one array a call asks for may take: the machine's physical memory (anything larger
    could only swap or be killed), or 64 GiB where the system does not say."""
    import os

    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):
        return 64 * 2**30


def _bytes(n):
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} bytes"


def memory(what, n_bytes, *, where="", hint="") -> int:
    """``n_bytes`` (what ``what`` would allocate) if it fits in :func:`memory_limit`, else an
    InputError naming the size asked for and the limit, before anything is allocated."""
    limit = memory_limit()
    if not n_bytes <= limit:
        more = f"; {hint}" if hint else ""
        raise InputError(f"{_prefix(where)}{what} would take {_bytes(n_bytes)}, more than this machine's memory "
                         f"({_bytes(limit)}){more}")
    return int(n_bytes)
