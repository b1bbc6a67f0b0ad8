"""Property: every hard scene completes valid and within tolerance, or stops cleanly."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from benchmarks.stress import FAILURES, KINDS, MAX_STEPS, make_scene, run_scene
from vmenv.errors import SimulationError


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), kind=st.sampled_from(KINDS))
def test_hard_scene_never_escapes_nan_or_returns_invalid_mesh(seed, kind):
    scene = make_scene(seed, kind)
    # a short horizon keeps the suite fast; the hard part (the start) is unchanged, and the
    # soak script (benchmarks/soak.py) runs the full scenes
    inj = scene.inject or {}
    end = max(0.5, inj.get("at", 0.0) + 0.2, inj.get("velocity_nan_at", 0.0) + 0.2)
    scene.t_end = min(scene.t_end, max(end, 5 * (scene.dt or 0.0)))
    out = run_scene(scene)
    assert out.status not in FAILURES, (seed, kind, out.status, out.message)
    assert out.status != "inaccurate", (seed, kind, out.error, scene.rtol)
    if scene.inject is not None:
        assert out.status in ("rejected_input", "clean_error"), out.status


def test_scenes_are_reproducible_from_their_seed():
    a, b = make_scene(123), make_scene(123)
    assert a.kind == b.kind and (a.tissue.vertices == b.tissue.vertices).all()
    assert run_scene(a).status == run_scene(b).status


def test_t1_off_error_names_the_topological_change_it_needed():
    import vmenv
    from benchmarks.stress import _topology_needed
    from vmenv.dynamics.integrate import TOPOLOGY_NEEDED
    from vmenv.errors import SimulationError

    scene = make_scene(41)  # an aspect scene with T1s off: an edge collapses at t ~ 0.15
    assert scene.kind == "aspect" and not scene.t1
    run = run_scene(scene)
    assert run.status == "clean_error" and run.details["topology_needed"]
    try:
        vmenv.integrate(scene.tissue, scene.t_end, method=scene.method, rtol=scene.rtol, t1=False)
    except SimulationError as exc:
        msg = str(exc)
        assert TOPOLOGY_NEEDED in msg and "t1=True" in msg and "below the T1 threshold" in msg
        assert _topology_needed(scene, exc)
    else:
        raise AssertionError("the fixed-topology run was expected to need a T1")


def test_a_solid_scene_with_t1s_off_is_not_counted_as_needing_a_topological_change():
    scene = make_scene(27)  # a stiff scene drawn with T1s off that runs to its end
    assert not scene.t1
    out = run_scene(scene)
    assert out.status == "completed" and not out.details.get("topology_needed")


@pytest.mark.parametrize("seed", [37, 52, 55, 65])
def test_soak_scenes_held_by_a_zero_width_spike_complete(seed):
    # each stopped on main at d94a69e with a step-size underflow on a cell folded onto itself
    out = run_scene(make_scene(seed))
    assert out.status == "completed", out.message


def test_an_error_is_measured_only_against_a_reference_that_a_tighter_run_confirms(monkeypatch):
    """The soak's accuracy check: a checked scene gets a number; when the tighter of the two
    references fails (the exact fixed-topology solution collapses an edge, as at soak seed
    1079) or lands elsewhere, the error is not measured instead of being counted inaccurate."""
    import benchmarks.stress as stress
    from vmenv.errors import SimulationError

    scene = make_scene(27)  # a stiff scene that dopri5 completes and whose error is checked
    out = run_scene(scene)
    assert out.status == "completed" and out.error is not None and out.error < stress.ERROR_FACTOR * scene.rtol

    real = stress.integrate
    calls = []

    def tighter_fails(t, t_end, **kw):
        calls.append(kw["rtol"])
        if len(calls) == 2:
            raise SimulationError("max_steps exceeded (a collapsing edge)")
        return real(t, t_end, **kw)

    monkeypatch.setattr(stress, "integrate", tighter_fails)
    traj = real(scene.tissue, scene.t_end, method=scene.method, rtol=scene.rtol, t1=scene.t1)
    assert stress._global_error(scene, traj) is None
    assert calls[1] < calls[0]

    def tighter_elsewhere(t, t_end, **kw):
        tr = real(t, t_end, **kw)
        if kw["rtol"] < scene.rtol * 1e-3:
            tr.vertices[-1] += 0.1 * stress.ERROR_FACTOR * scene.rtol * 2
        return tr

    monkeypatch.setattr(stress, "integrate", tighter_elsewhere)
    assert stress._global_error(scene, traj) is None


@pytest.mark.parametrize("seed", [489, 513])
def test_driven_soak_scenes_with_a_pinched_cell_complete_the_same_in_every_gauge_and_loop(seed):
    # each stopped at dbfbd5d with a step-size underflow: a vertex pushed across its cell onto
    # the cell's far edge (an hourglass), with no short edge for a T1
    from vmenv import gauge, integrate

    scene = make_scene(seed)
    runs = [integrate(t, scene.t_end, method=scene.method, rtol=scene.rtol, compiled=compiled)
            for t, compiled in ((scene.tissue, True), (gauge.transform(scene.tissue, 0.7), True),
                                (scene.tissue, False))]
    events = [[(e.vertices, e.lost, e.gained, e.kind) for e in r.t1_events] for r in runs]
    assert [k for *_, k in events[0]].count("pinch") == 1
    assert events[1] == events[0] and events[2] == events[0]
    assert runs[2].n_steps == runs[0].n_steps
    runs[0].tissue.validate()


@pytest.mark.parametrize("seed", [284, 497, 828])
def test_tiny_cell_soak_scenes_stuck_at_a_four_fold_vertex_complete(seed):
    # each ran out of steps or stalled at dbfbd5d: an edge collapsed at a four-fold vertex (left
    # by a fold or a cut), on which no T1 acted
    out = run_scene(make_scene(seed))
    assert out.status == "completed", out.message


@pytest.mark.parametrize("compiled", [True, False])
def test_a_t1_off_run_crawling_at_collapsed_edges_stops_early_and_says_why(compiled):
    # soak seed 44 (a stretched tissue, T1s off): at dbfbd5d it crawled at edges of 1e-7 to
    # 1e-5 sqrt(<A>) (dt ~ 1e-6) to max_steps = 20,000 at t = 0.05 of 1.45
    from vmenv import integrate
    from vmenv.dynamics.integrate import CRAWL_CHECK, CRAWL_CHECKS, CRAWL_MESSAGE, TOPOLOGY_NEEDED

    scene = make_scene(44)
    assert not scene.t1
    with pytest.raises(SimulationError) as info:
        integrate(scene.tissue, scene.t_end, method=scene.method, rtol=scene.rtol, t1=False, max_steps=MAX_STEPS,
                  compiled=compiled)
    msg = str(info.value)
    assert CRAWL_MESSAGE in msg and TOPOLOGY_NEEDED in msg and "max_steps exceeded" not in msg
    assert info.value.step <= CRAWL_CHECK * CRAWL_CHECKS < MAX_STEPS
    info.value.last_valid.validate()


@pytest.mark.parametrize("seed", [287, 514])
def test_driven_soak_scenes_whose_blocking_cell_looked_free_to_the_probe_complete(seed):
    # each stopped at dbfbd5d (and with the cuts alone, in another history) on a pinched cell
    # that the rescue's Euler probe judged free: its longest move jumped a vertex clean across
    # the edge it was about to cross, so no event could show a gain
    out = run_scene(make_scene(seed))
    assert out.status == "completed", out.message
