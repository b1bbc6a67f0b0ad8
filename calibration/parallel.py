"""One ``map`` for serial runs, multiprocessing pools, concurrent.futures executors and
dask.distributed clients.

Pointing a run at a real cluster: start a scheduler and workers (``dask scheduler`` and
``dask worker tcp://HOST:8786`` on each machine, or a job-queue launcher), then pass
``pool=dask.distributed.Client("tcp://HOST:8786")``.  The client is used through
``client.get_executor(pure=False)``: plain ``Client.map`` assumes pure functions and would
cache the results of repeated calls with equal arguments.  The forward model, the data and
the posterior must be importable on the workers (install this package there).
Results do not depend on the pool: every random number is drawn in the calling process or
from a seed passed with each task.
"""

from __future__ import annotations

from vmenv.errors import InputError

__all__ = ["as_map", "as_pool"]


def as_pool(pool):
    """An object with a ``map(fn, iterable)`` method, or None for serial."""
    if pool is None:
        return None
    if hasattr(pool, "get_executor"):  # dask.distributed.Client
        return pool.get_executor(pure=False)
    if not hasattr(pool, "map"):
        raise InputError(f"pool must have a map() method (multiprocessing Pool, Executor) or be a "
                         f"dask.distributed Client, got {type(pool).__name__}")
    return pool


def as_map(pool):
    """A function ``map(fn, items) -> list`` in item order."""
    p = as_pool(pool)
    if p is None:
        return lambda fn, items: [fn(x) for x in items]
    return lambda fn, items: list(p.map(fn, list(items)))
