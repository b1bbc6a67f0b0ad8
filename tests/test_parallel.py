"""The threaded force kernel against the single-threaded one."""

import numba
import numpy as np
import pytest

from vmenv import generate
from vmenv.kernels.parallel import ParallelForces


def _tissues():
    rng = np.random.default_rng(0)
    t = generate.periodic_voronoi(200, seed=1)
    n = t.n_cells
    yield t.replace(K_A=10 ** rng.uniform(-2, 2, n), A0=rng.uniform(0.5, 1.5, n), K_L=rng.uniform(0.2, 2, n))
    p = generate.voronoi_patch(60, seed=2)
    yield p.replace(line_tension=rng.uniform(0.1, 1.0, p.border_segments.shape[0]))


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("k", [0, 1])
def test_parallel_forces_match_single_threaded(k, threads):
    if threads > numba.config.NUMBA_NUM_THREADS:
        pytest.skip("numba has fewer threads")
    t = list(_tissues())[k]
    d = t.dynamics()
    x = np.array(t.vertices)
    f1 = d.raw_forces(x).copy()
    flags1, area1 = d.flags.copy(), d.area.copy()
    n1 = d.n_flagged
    f2 = ParallelForces(d, n_threads=threads)(x)
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    assert np.max(np.abs(f2 - f1)) <= 1e-12 * np.max(np.abs(f1))
    assert d.n_flagged == n1 and np.array_equal(d.flags, flags1) and np.allclose(d.area, area1, rtol=1e-14)


def test_parallel_kernel_flags_an_inverted_cell():
    t = generate.hexagonal(4, 4)
    d = t.dynamics()
    x = np.array(t.vertices)
    c = t.cells[0]
    x[c[0]] = x[c[2]] + 2.0 * (x[c[2]] - x[c[0]])  # fold the cell over itself
    ParallelForces(d, n_threads=1)(x)
    assert d.n_flagged > 0 and d.bad_cells().size > 0
