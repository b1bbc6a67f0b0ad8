"""Standard JSON files, written atomically: the one JSON writer of the project.

Every JSON file the project writes (``vmcal demo``'s ``report.json``, ``vmenv demo``'s
``summary.json``, ``vmenv degeneracy``'s ``degeneracy.json``, the benchmarks' results) goes
through :func:`write_json`, so that:

* it is **standard JSON** (RFC 8259) that strict parsers accept: non-finite floats (``nan``,
  ``inf``, ``-inf``), which Python's ``json`` would write as the bare tokens ``NaN`` and
  ``Infinity``, become ``null``; numpy scalars and arrays become plain numbers and lists,
  tuples lists, dict keys strings;
* it is **atomic**: the text goes to a temporary file in the same directory, which then
  replaces the target with ``os.replace``, so a reader (or a run killed mid-write) never
  sees a half-written file.
"""

from __future__ import annotations

import json
import math
import os
import uuid
from pathlib import Path

import numpy as np

__all__ = ["jsonable", "dumps", "write_json"]


def jsonable(x, default=None):
    """``x`` as plain JSON data: dicts (keys as strings), lists, str, int, finite floats,
    bools and None.  Non-finite floats become None.  Other objects go through
    ``default(obj)`` (whose result is converted too), or raise TypeError without one."""
    if isinstance(x, dict):
        return {str(k): jsonable(v, default) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v, default) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist(), default)
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if x is None or isinstance(x, str):
        return x
    if default is not None:
        return jsonable(default(x))
    raise TypeError(f"object of type {type(x).__name__} is not JSON serialisable")


def dumps(obj, *, indent=2, default=None) -> str:
    """Standard JSON text of ``obj`` (see :func:`jsonable`)."""
    return json.dumps(jsonable(obj, default), indent=indent, allow_nan=False)


def write_json(path, obj, *, indent=2, default=None) -> Path:
    """Write ``obj`` to ``path`` as standard JSON (non-finite floats as ``null``), atomically:
    a temporary file in the same directory, then ``os.replace``.  Returns the path."""
    path = Path(path)
    text = dumps(obj, indent=indent, default=default) + "\n"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        with open(tmp, "x", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
