"""Rearrangements on a sphere end in a named outcome: a T1 whose first placement fails tries
no planar surgery there (issue 25: 28 of 32 spherical runs ended in AttributeError 'box')."""

import numpy as np
import pytest

import vmenv
from vmenv import sphere as vs


@pytest.mark.parametrize("area", ["planar", "girard"])
def test_fluid_spheres_through_t1s_end_completed_or_with_a_named_error(area):
    n_t1 = 0
    for seed in range(4):
        t = vs.spherical_voronoi(60, radius=2.2, seed=seed, lloyd=1, p0=3.9, area=area)
        try:
            tr = vmenv.integrate(t, 0.5)
            assert np.all(np.isfinite(tr.vertices))
            n_t1 += tr.n_t1
        except vmenv.SimulationError as e:
            assert e.last_valid is not None
            assert np.all(np.isfinite(np.asarray(e.last_valid.vertices)))
        r = vmenv.relax(t, max_iter=300, warn=False)
        assert r.converged or r.reason
        assert np.all(np.isfinite(np.asarray(r.tissue.vertices)))
        n_t1 += len(r.t1_events)
    assert n_t1 > 0  # the family does rearrange
