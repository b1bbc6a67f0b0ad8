"""Numba's on-disk cache of the kernels: say so when the first use will compile them.

A cold cache (a first run on this machine, or after the kernels' sources changed) makes the
first engine call compile for tens of seconds to minutes, silently.  :func:`announce_if_cold`
prints one line on stderr then, once per process; ``VMENV_QUIET=1`` (or :func:`silence`,
which the commands' ``--quiet`` call) keeps it quiet.  Importing this module does not import
numba.
"""

from __future__ import annotations

import os
import sys

QUIET_VARIABLE = "VMENV_QUIET"
MESSAGE = "vmenv: compiling kernels, once per machine (about 30 s of CPU; numba caches them) ..."
_done = False


def is_cold(dispatcher) -> bool | None:
    """Does numba's cache hold no compiled version of ``dispatcher`` for its current source?
    None when that cannot be told (JIT disabled, no cache, numba internals changed)."""
    try:
        return not dispatcher._cache._cache_file._load_index()
    except Exception:  # noqa: BLE001 - numba internals: unknown is not an error
        return None


def silence():
    """No compile notice in this process (the commands' ``--quiet``)."""
    global _done
    _done = True


def announce_if_cold(*dispatchers) -> bool:
    """Print :data:`MESSAGE` on stderr if one of ``dispatchers`` is not cached (once per process,
    unless silenced).  Returns whether it printed."""
    global _done
    if _done or os.environ.get(QUIET_VARIABLE, "") not in ("", "0"):
        return False
    if not any(is_cold(d) for d in dispatchers):
        return False
    _done = True
    print(MESSAGE, file=sys.stderr, flush=True)
    return True
