"""Fixed-step euler and rk4 through rearrangements: a step that breaks the mesh at a cell
pinching above the T1 threshold gets the adaptive loops' rescue event, so raw fluid tissues
run on at a dt that dopri5's steps suggest (issue 25: before, every such run stopped with
"reduce dt", and a smaller dt did not help)."""

import numpy as np
import pytest

import vmenv
from vmenv import generate

# raw Voronoi tissues (their short edges T1 at once) across the solid-fluid transition
FAMILY = [(seed, p0) for seed in range(3) for p0 in (3.7, 3.9, 4.1)]


def raw_tissue(seed, p0):
    t = generate.periodic_voronoi(100, seed=seed, lloyd=0)
    return t.replace(L0=p0 * np.sqrt(np.asarray(t.A0)))


def outcome(t, method, compiled):
    """'completed' or the SimulationError; any other exception propagates and fails the test."""
    try:
        tr = vmenv.integrate(t, 0.5, method=method, dt=2e-4, save_every=0.25, compiled=compiled)
    except vmenv.SimulationError as e:
        assert "invalid mesh" in str(e) or "max_steps" in str(e), str(e)
        e.last_valid.validate()
        return e
    assert np.all(np.isfinite(tr.vertices))
    tr.tissue.validate()
    return "completed"


@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_fixed_step_runs_complete_raw_fluid_tissues_through_rearrangements(method):
    """At least 7 of the 9 scenes complete (measured: 8-9 of 9 on each method, 1 of 9 for rk4
    before the rescue); every run ends completed or with a named error and a valid state."""
    done = [outcome(raw_tissue(*sp), method, compiled=True) == "completed" for sp in FAMILY]
    assert sum(done) >= 7, done


def test_the_python_fixed_step_loop_rescues_too():
    """The reference loop takes the rescue events as well (before, none of these completed)."""
    done = [outcome(raw_tissue(*sp), "rk4", compiled=False) == "completed" for sp in FAMILY[::3]]
    assert sum(done) >= 2, done


def test_a_fixed_step_run_that_no_event_can_save_names_the_cells_and_the_way_out():
    """t1=False: no rescue, the error names the cells and says what to change."""
    t = raw_tissue(0, 4.1)
    with pytest.raises(vmenv.SimulationError) as info:
        vmenv.integrate(t, 0.5, method="rk4", dt=2e-4, t1=False)
    assert "t1=False" in str(info.value) and "reduce dt" in str(info.value)
    assert len(info.value.cells) > 0
