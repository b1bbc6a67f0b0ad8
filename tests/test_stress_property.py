"""Property: every hard scene completes valid and within tolerance, or stops cleanly."""

from hypothesis import given, settings
from hypothesis import strategies as st

from benchmarks.stress import FAILURES, KINDS, make_scene, run_scene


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
