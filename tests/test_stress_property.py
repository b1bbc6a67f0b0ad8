"""Property: every hard scene completes valid and within tolerance, or stops cleanly."""

import dataclasses
import math

import numpy as np
import pytest
from conftest import nudged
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


# Soak scenes that stopped on an engine bug, each fixed since.  A driven or fluid scene's history
# can depend on the last bits of rounding: driven seed 514 ran out of steps on an AMD EPYC, and
# does here too at 55787d0, where 6 of 7 1e-12 nudges of it complete.  So no test asks one
# scene to complete: each asks a family (the seeds that stopped, and in the slow tests nudges
# of each, tests/conftest.py:nudged) to end clean, every member, and mostly to complete.  The
# spike, four-fold and pinch seeds are not chaotic (all their nudges take the same steps and
# events); the probe seeds are (each nudge its own history), so their family runs with the
# slow tests and the probe's verdict is checked deterministically below.  Each fix's own
# mechanism is also checked alone (tests/test_surgery.py).
CLEAN = ("completed", "clean_error")
SLOW_NUDGES = 8  # members per seed in the slow families: the scene and seven nudges
# ... of which at least this fraction must complete: measured 14 of 16 for the probe seeds
# (the others 100%), and 2 of 16 with the probe fix undone
SLOW_RATE = 0.5
SPIKE_SEEDS = (37, 52, 55, 65)  # stopped at d94a69e: step-size underflow on a cell folded onto itself
FOUR_FOLD_SEEDS = (284, 497, 828)  # stopped at dbfbd5d: an edge collapsed at a four-fold vertex
PINCH_SEEDS = (489, 513)  # stopped at dbfbd5d: a vertex pushed across its cell (an hourglass)
# stopped before 76caa50: the probe judged a blocking cell free.  The third seed the fix named,
# 514, runs out of steps in 2 of its 8 members with the fix or without (the scene itself among
# them), so its family says nothing of the probe
PROBE_SEEDS = (287, 392)


def _family(seeds, nudges=1):
    """The outcome of each seed's scene and of its first nudges - 1 nudges, with the member's
    seed and nudge."""
    out = []
    for seed in seeds:
        scene = make_scene(seed)
        for k in range(nudges):
            out.append((seed, k, run_scene(dataclasses.replace(scene, tissue=nudged(scene.tissue, k)))))
    return out


def _assert_clean_and_mostly_complete(family, min_completed):
    """Every member ends clean (completed, or a SimulationError with a valid last state and
    a message), and at least min_completed complete."""
    named = [(seed, k, o.status, o.message) for seed, k, o in family]
    assert all(o.status in CLEAN for *_, o in family), [m for m in named if m[2] not in CLEAN]
    assert all(o.message for *_, o in family if o.status == "clean_error"), named
    done = sum(o.status == "completed" for *_, o in family)
    assert done >= min_completed, [m for m in named if m[2] != "completed"]


def test_soak_scenes_held_by_a_zero_width_spike_end_clean_and_mostly_complete():
    _assert_clean_and_mostly_complete(_family(SPIKE_SEEDS), len(SPIKE_SEEDS) - 1)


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


def _recording_event_kinds(monkeypatch):
    """The kinds of the T1-like events of every run_scene from now on, appended to a list."""
    import benchmarks.stress as stress

    kinds, real = [], stress.integrate

    def integrate(*args, **kw):
        try:
            traj = real(*args, **kw)
        except SimulationError as exc:
            kinds.extend(e.kind for e in (exc.trajectory.t1_events if exc.trajectory is not None else ()))
            raise
        kinds.extend(e.kind for e in traj.t1_events)
        return traj

    monkeypatch.setattr(stress, "integrate", integrate)
    return kinds


def test_driven_soak_scenes_with_a_pinched_cell_end_clean_and_mostly_complete_by_cutting_it(monkeypatch):
    # the cut itself (the smaller lobe to the cell across, no vertex moved) is
    # tests/test_surgery.py::test_a_pinched_cell_gives_its_smaller_lobe_to_the_cell_across_without_moving_a_vertex
    kinds = _recording_event_kinds(monkeypatch)
    _assert_clean_and_mostly_complete(_family(PINCH_SEEDS), len(PINCH_SEEDS) - 1)
    assert "pinch" in kinds  # the rescue did cut a pinched cell


def test_a_driven_soak_scene_cuts_its_pinched_cell_the_same_in_every_gauge_and_loop():
    # seed 513 is not chaotic: its 1e-12 nudges take the same 262 steps and 21 events, so the
    # two gauges and the two loops, which round differently, must agree on every event
    from vmenv import gauge, integrate

    scene = make_scene(513)
    runs = [integrate(t, scene.t_end, method=scene.method, rtol=scene.rtol, compiled=compiled)
            for t, compiled in ((scene.tissue, True), (gauge.transform(scene.tissue, 0.7), True),
                                (scene.tissue, False))]
    events = [[(e.vertices, e.lost, e.gained, e.kind) for e in r.t1_events] for r in runs]
    assert "pinch" in [k for *_, k in events[0]]
    assert events[1] == events[0] and events[2] == events[0]
    assert runs[2].n_steps == runs[0].n_steps
    runs[0].tissue.validate()


def test_tiny_cell_soak_scenes_stuck_at_a_four_fold_vertex_end_clean_and_mostly_complete():
    # the T1 at a four-fold vertex is tests/test_surgery.py::test_a_collapsed_edge_at_a_four_fold_vertex_gets_a_t1
    _assert_clean_and_mostly_complete(_family(FOUR_FOLD_SEEDS), len(FOUR_FOLD_SEEDS) - 1)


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


def test_the_rescue_probe_counts_a_move_free_only_if_every_shorter_move_keeps_the_cell_valid():
    """The mechanism of the probe seeds: a long Euler move jumped a vertex clean across the
    edge it was about to cross, the cell looked free at that distance, and no rescue could
    show a gain.  Here vertex 3 of a dart moves across the cell's own edge 1 -> 2: the moves
    of 1/4 and 1/2 cross it, the longest (1) has passed it and the cell is valid again; the
    shortest tried (1/8 here) is the free distance."""
    from vmenv.dynamics.events import PROBE, TopologyEvents
    from vmenv.tissue.tissue import Tissue

    t = Tissue(np.array([[0, 0], [1, 0], [1, 1], [0.9, 0.5]], float), [[0, 1, 2, 3]])
    velocity = np.zeros((t.topology.border_vertices.size, 2))
    velocity[list(t.topology.border_vertices).index(3)] = np.array([1.0, 2.0]) / np.sqrt(5.0)
    t = t.replace(border="driven", border_velocity=velocity)
    events = TopologyEvents(t, t1_threshold=1.0 / PROBE)  # the longest move tried: 1
    dyn = events.dyn
    for d, valid in ((1.0, True), (0.5, False), (0.25, False), (0.125, True)):
        dyn.update_geometry(t.vertices + d * dyn.velocity(t.vertices, 0.0))
        assert (dyn.bad_cells().size == 0) == valid, d
    assert events._free_distance(t.vertices, 0.0, np.array([0])).tolist() == [0.125]


@pytest.mark.slow
@pytest.mark.parametrize("seeds", [SPIKE_SEEDS, FOUR_FOLD_SEEDS, PINCH_SEEDS, PROBE_SEEDS],
                         ids=["spike", "four_fold", "pinch", "probe"])
def test_families_of_the_soak_scenes_that_stopped_end_clean_and_mostly_complete(seeds):
    family = _family(seeds, SLOW_NUDGES)
    _assert_clean_and_mostly_complete(family, math.ceil(SLOW_RATE * len(family)))
