"""The threaded force kernel against the single-threaded one."""

import numba
import numpy as np
import pytest

from vmenv import generate
from vmenv.kernels.parallel import ParallelForces, thread_blocks


def _tissues():
    rng = np.random.default_rng(0)
    t = generate.periodic_voronoi(200, seed=1)
    n = t.n_cells
    t = t.replace(K_A=10 ** rng.uniform(-2, 2, n), A0=rng.uniform(0.5, 1.5, n), K_L=rng.uniform(0.2, 2, n))
    yield t, False
    yield t.renumbered(), False
    yield t.renumbered(), True
    p = generate.voronoi_patch(60, seed=2)
    p = p.replace(line_tension=rng.uniform(0.1, 1.0, p.border_segments.shape[0]))
    yield p, False
    yield p.renumbered(), True


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("k", range(5))
def test_parallel_forces_match_single_threaded(k, threads):
    """As generated and renumbered (the first-use split), periodic and bordered, with and
    without the zero-average-pressure targets (zpg): forces, stresses, areas and flags."""
    if threads > numba.config.NUMBA_NUM_THREADS:
        pytest.skip("numba has fewer threads")
    t, zpg = list(_tissues())[k]
    d = t.dynamics(zpg=zpg)
    x = np.array(t.vertices)
    f1 = d.raw_forces(x).copy()
    flags1, area1, hp1, tc1 = d.flags.copy(), d.area.copy(), d.hp.copy(), d.tc.copy()
    n1 = d.n_flagged
    d.hp[:] = d.tc[:] = d.area[:] = np.nan
    f2 = ParallelForces(d, n_threads=threads)(x)
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    assert np.max(np.abs(f2 - f1)) <= 1e-12 * np.max(np.abs(f1))
    assert d.n_flagged == n1 and np.array_equal(d.flags, flags1) and np.array_equal(d.area, area1)
    assert np.array_equal(d.tc, tc1) and np.allclose(d.hp, hp1, rtol=1e-12, atol=1e-14 * np.max(np.abs(hp1)))
    if not zpg:
        assert np.array_equal(d.hp, hp1)


@pytest.mark.parametrize("renumber", [False, True])
@pytest.mark.parametrize("n_blocks", [1, 2, 3, 5])
def test_thread_blocks_give_every_edge_end_to_exactly_one_block(n_blocks, renumber):
    """The owner-computes split: each (edge, end) is visited by exactly one block that owns the
    vertex, so every force term is added once and no two threads write one vertex.  On a
    renumbered tissue the blocks are balanced and few edges cross the cuts."""
    t = generate.periodic_voronoi(300, seed=4)
    t = t.renumbered() if renumber else t
    topo = t.topology
    cb, eb, vb, span_ptr, spans = thread_blocks(topo.ptr, topo.he_edge, topo.edges, t.n_vertices, n_blocks)
    ne = topo.edges.shape[0]
    for b in (cb, eb, vb):
        assert b[0] == 0 and np.all(np.diff(b) >= 0) and b.size == n_blocks + 1
    assert cb[-1] == t.n_cells and eb[-1] == ne and vb[-1] == t.n_vertices
    count = np.zeros((ne, 2), dtype=int)
    for b in range(n_blocks):
        visited = np.concatenate([np.arange(s0, s1) for s0, s1 in spans[span_ptr[b]:span_ptr[b + 1]]])
        assert np.unique(visited).size == visited.size
        owned = (topo.edges[visited] >= vb[b]) & (topo.edges[visited] < vb[b + 1])
        np.add.at(count, visited, owned)
    assert np.all(count == 1)
    if renumber:
        assert np.max(np.diff(eb)) <= 1.5 * ne / n_blocks
        assert span_ptr[-1] - n_blocks <= 0.1 * ne  # spans of cut edges


def test_parallel_kernel_flags_an_inverted_cell():
    t = generate.hexagonal(4, 4)
    d = t.dynamics()
    x = np.array(t.vertices)
    c = t.cells[0]
    x[c[0]] = x[c[2]] + 2.0 * (x[c[2]] - x[c[0]])  # fold the cell over itself
    ParallelForces(d, n_threads=1)(x)
    assert d.n_flagged > 0 and d.bad_cells().size > 0
