"""Every minimiser ends in :func:`vmenv.dynamics.relax.finish`: a run whose last iterate is
not a valid mesh returns the last valid state it passed with ``converged=False`` and a reason,
even when max |F| fell below ftol there (issue 25: relax(method="newton") on floppy tissues
raised SimulationError instead)."""

import numpy as np

from vmenv import generate
from vmenv.dynamics.integrate import _Run
from vmenv.dynamics.relax import finish


def test_a_minimum_reached_on_a_self_intersecting_mesh_is_not_converged():
    t = generate.periodic_voronoi(30, seed=3, lloyd=2)
    run = _Run(t, t1=True, t1_threshold=None, t1_length=None, gauge="raw", check_simple=True, t2=True,
               t2_area=None)
    good = np.array(t.vertices, dtype=np.float64)
    bad = good.copy()
    # throw one vertex of the first cell far across the cell's centre: the cell self-intersects
    c = np.asarray(t.cells[0])
    centre = good[c].mean(axis=0)
    bad[c[0]] = centre + 3.0 * (centre - good[c[0]])
    run.dyn.update_geometry(bad)
    assert run.dyn.bad_cells().size > 0  # the construction is an invalid mesh
    r = finish(run, bad, (good, run.dyn, 0), 10, 1e-12, True, [0.0], "newton")
    assert not r.converged
    assert "self-intersecting" in r.reason
    np.testing.assert_array_equal(np.asarray(r.tissue.vertices), good)
    r.tissue.validate()
