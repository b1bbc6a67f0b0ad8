"""Tests of the Gymnasium environments (vmenv.envs) and their compiled step (vmenv.envs.step_kernel).

Independent references: vmenv.integrate (the driver's own Euler/RK4 loop and T1 handling),
vmenv.observables (plain numpy statistics), vmenv.gauge.transform, and the numpy ActionMap.
"""

import functools
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import vmenv
from vmenv import gauge, observables
from vmenv.envs import ENVS, Scene
from vmenv.envs.actions import ActionMap
from vmenv.envs.core import EnvCore
from vmenv.envs import step_kernel as kb
from vmenv.envs.scene import _LAYOUTS, LAYOUT_CACHE_SIZE
from vmenv.envs.tasks import Matching, ShapeTarget

SMALL = dict(n_cells=16, n_layouts=2)
MODES = ("global", "group", "cell")


def make(env_id, **kw):
    kw.setdefault("scene", SMALL)
    return gym.make(env_id, **kw)


def rollout(env, actions, seed=None, options=None):
    obs, _ = env.reset(seed=seed, options=options)
    out = [(obs, 0.0, False, False)]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append((obs, r, term, trunc))
        if term or trunc:
            break
    return out


@pytest.mark.parametrize("env_id", sorted(ENVS))
def test_check_env_on_every_registered_env(env_id):
    env = make(env_id)
    assert env.spec.max_episode_steps == ENVS[env_id][2]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # finite bounds, no warning of any kind
        check_env(env.unwrapped)
        check_env(make(env_id, obs_mode="dict").unwrapped, skip_render_check=True)
        for mode in MODES:
            check_env(make(env_id, action_mode=mode, gauge_fixed=True).unwrapped, skip_render_check=True)
        for geometry in ("free", "fixed", "driven"):
            check_env(make(env_id, scene=dict(SMALL, geometry=geometry)).unwrapped, skip_render_check=True)


def test_registration_has_vector_entry_point_and_import_is_cheap():
    import subprocess
    import sys

    code = "import sys, vmenv, gymnasium as g; print('matplotlib' in sys.modules, 'vmenv/Pattern-v0' in g.registry)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "True"]
    for env_id in ENVS:
        assert gym.spec(env_id).vector_entry_point is not None


def test_same_seed_and_actions_give_identical_episodes():
    env_a, env_b = make("vmenv/Matching-v0", action_mode="cell"), make("vmenv/Matching-v0", action_mode="cell")
    acts = np.random.default_rng(3).uniform(-1, 1, (12, env_a.action_space.shape[0])).astype(np.float32)
    ra, rb = rollout(env_a, acts, seed=5), rollout(env_b, acts, seed=5)
    assert len(ra) == len(rb)
    for (oa, a_r, a_t, a_tr), (ob, b_r, b_t, b_tr) in zip(ra, rb):
        np.testing.assert_array_equal(oa, ob)
        assert (a_r, a_t, a_tr) == (b_r, b_t, b_tr)
        assert isinstance(a_r, float) and isinstance(a_t, bool)
    other = rollout(env_a, acts, seed=6)
    assert not np.array_equal(other[0][0], ra[0][0])  # the seed matters


@pytest.mark.parametrize("env_id", ["vmenv/Pattern-v0", "vmenv/Matching-v0"])
def test_batched_env_matches_single_envs_step_for_step(env_id):
    n, horizon, seed = 3, 6, 11
    venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", scene=SMALL,
                        max_episode_steps=horizon)
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    singles = [make(env_id, max_episode_steps=horizon) for _ in range(n)]
    vobs, _ = venv.reset(seed=seed)
    sobs = [e.reset(seed=seed + i)[0] for i, e in enumerate(singles)]
    np.testing.assert_array_equal(vobs, np.stack(sobs))
    rng = np.random.default_rng(0)
    done = np.zeros(n, dtype=bool)
    n_truncated = 0
    for step in range(2 * horizon + 3):
        acts = rng.uniform(-1, 1, venv.action_space.shape).astype(np.float32)
        vobs, vrew, vterm, vtrunc, _ = venv.step(acts)
        for i, e in enumerate(singles):
            if done[i]:  # NEXT_STEP autoreset: this step is the reset
                o, _ = e.reset()
                r, te, tr = 0.0, False, False
            else:
                o, r, te, tr, _ = e.step(acts[i])
            np.testing.assert_array_equal(vobs[i], o)
            assert vrew[i] == r and vterm[i] == te and vtrunc[i] == tr
            done[i] = te or tr
            n_truncated += tr
    assert n_truncated >= n  # the time limit was reached and autoreset exercised


def _two_gauges(env_id, mode, gauge_fixed, P0=3.7, n_steps=8):
    tissue = Scene(**SMALL).draw(np.random.default_rng(4))
    shifted = gauge.transform(tissue, P0)
    assert abs(gauge.gauge_pressure(shifted) - gauge.gauge_pressure(tissue) - P0) < 1e-9
    env = make(env_id, action_mode=mode, gauge_fixed=gauge_fixed)
    acts = np.random.default_rng(8).uniform(-1, 1, (n_steps, env.action_space.shape[0])).astype(np.float32)
    ra = rollout(env, acts, seed=2, options={"tissue": tissue})
    rb = rollout(env, acts, seed=2, options={"tissue": shifted})
    return ra, rb


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("gauge_fixed", [False, True])
def test_gauge_equivalent_resets_give_identical_observations_and_rewards(mode, gauge_fixed):
    ra, rb = _two_gauges("vmenv/Matching-v0", mode, gauge_fixed)
    assert len(ra) == len(rb) > 2
    for (oa, a_r, a_t, _), (ob, b_r, b_t, _) in zip(ra, rb):
        # identical up to the rounding of A0 + P0/K_A (float32 observations)
        np.testing.assert_allclose(oa, ob, rtol=1e-5, atol=1e-6)
        assert abs(a_r - b_r) <= 1e-6 * max(1.0, abs(a_r)) and a_t == b_t


def test_multiplicative_A0_change_would_break_gauge_equivalence():
    """The check above can fail: scaling the A0 of one group (instead of moving its B)
    separates the two gauges, since lambda (A0 + P0/K) is not A0' + P0'/K for one P0'."""
    tissue = Scene(**SMALL).draw(np.random.default_rng(4))
    shifted = gauge.transform(tissue, 3.7)
    factor = np.where(tissue.cell_types == 0, 1.2, 1.0)
    obs = []
    for t in (tissue, shifted):
        env = make("vmenv/Matching-v0")
        env.reset(seed=2, options={"tissue": t.replace(A0=factor * t.A0)})
        obs.append(env.step(np.zeros(env.action_space.shape, np.float32))[0])
    assert not np.allclose(obs[0], obs[1], rtol=1e-3, atol=1e-3)


def test_action_mapping_commutes_with_gauge_and_reports_pure_gauge():
    rng = np.random.default_rng(1)
    t = Scene(**SMALL).draw(rng)
    groups = t.cell_types[None, :]
    P0 = 2.5
    for mode in MODES:
        amap = ActionMap(mode, t.n_cells, 2)
        a = rng.uniform(-1, 1, (1, amap.space().shape[0]))
        k1, a1, f1 = amap.apply(a, groups, t.K_A[None], t.A0[None], np.ones(1))
        k2, a2, f2 = amap.apply(a, groups, t.K_A[None], (t.A0 + P0 / t.K_A)[None], np.ones(1))
        np.testing.assert_allclose(k1, k2, rtol=1e-14)
        np.testing.assert_allclose(k2 * a2 - k1 * a1, P0, rtol=1e-12)  # still gauge-equivalent
        assert f1[0] == f2[0] and 0 <= f1[0] <= 1
    amap = ActionMap("global", t.n_cells, 2)
    pure = np.array([[0.0, 1.0]])  # B channel only, common to all cells: pure gauge
    _, _, frac = amap.apply(pure, groups, t.K_A[None], t.A0[None], np.ones(1))
    assert frac[0] == pytest.approx(1.0)
    fixed = ActionMap("global", t.n_cells, 2, gauge_fixed=True)
    k, a0, _ = fixed.apply(pure, groups, t.K_A[None], t.A0[None], np.ones(1))
    np.testing.assert_allclose(a0[0], t.A0, rtol=1e-13)  # the pure-gauge move was removed


def test_fused_action_kernel_matches_numpy_reference():
    rng = np.random.default_rng(2)
    t = Scene(**SMALL).draw(rng)
    for mode in MODES:
        for gf in (False, True):
            amap = ActionMap(mode, t.n_cells, 2, gauge_fixed=gf, B_contrast=0.3)
            a = rng.uniform(-1.5, 1.5, amap.space().shape[0])
            ref_k, ref_a0, ref_f = amap.apply(a[None], t.cell_types[None], t.K_A[None], t.A0[None], np.full(1, 1.7))
            params = np.stack([t.K_A, t.A0, t.K_L, t.L0]).copy()
            slot = {"global": np.zeros(t.n_cells, np.int64), "group": t.cell_types, "cell": np.arange(t.n_cells)}[mode]
            f = kb.apply_action(a, slot, params[0], params[1], 1.7, amap.kappa_step, amap.B_step,
                                *amap.log_bounds, amap.B_contrast, gf, np.zeros(t.n_cells), np.zeros(t.n_cells))
            np.testing.assert_allclose(params[0], ref_k[0], rtol=1e-12)
            np.testing.assert_allclose(params[1], ref_a0[0], rtol=1e-10, atol=1e-12)
            assert f == pytest.approx(ref_f[0], rel=1e-12)


def test_observation_sort_matches_numpy():
    rng = np.random.default_rng(0)
    for n in list(range(0, 40)) + [63, 64, 257]:
        for a in (rng.standard_normal(n), rng.integers(0, 4, n).astype(float)):  # with ties
            np.testing.assert_array_equal(kb._shell_sort(a.copy()), np.sort(a))


def _core(scene, task=None):
    core = EnvCore(1, scene, task or ShapeTarget())
    return core


def _scene_tissue(geometry, method, gamma, seed=0):
    thr = 0.35 if geometry == "periodic" else 0.25  # T1s happen, and the patches stay valid
    kw = dict(SMALL, geometry=geometry, method=method, gamma=gamma, t1_threshold=thr, dt=0.02, substeps=10)
    if geometry == "free":
        kw["line_tension"] = 0.3
    if geometry == "driven":
        kw["flow"] = ((0.05, 0.02), (0.0, -0.05))
    scene = Scene(**kw)
    return scene, scene.draw(np.random.default_rng(seed))


def _reference(scene, t, n_steps):
    thr = scene.t1_threshold * np.sqrt(np.mean(t.areas()))
    return vmenv.integrate(t, n_steps * scene.control_time, method=scene.method, dt=scene.dt, t1=True,
                           t1_threshold=thr, gauge="raw" if scene.geometry == "free" else "zpg")


def _assert_same_tissue(got, ref, atol=1e-9):
    assert [list(c) for c in got.cells] == [list(c) for c in ref.cells]
    np.testing.assert_allclose(got.vertices, ref.vertices, rtol=0, atol=atol)


@pytest.mark.parametrize("method", ["euler", "rk4"])
@pytest.mark.parametrize("geometry", ["periodic", "free", "fixed", "driven"])
@pytest.mark.parametrize("gamma", [1.0, 10.0])
def test_env_episode_equals_integrate(method, geometry, gamma):
    """Zero actions: the episode is vmenv.integrate with the same fixed steps and T1s, to
    round-off, on every border kind and with gamma != 1 (the envs run the engine's loop)."""
    scene, t = _scene_tissue(geometry, method, gamma)
    n_steps = 6
    env = gym.make("vmenv/ShapeTarget-v0", scene=scene, target_q=10.0)
    env.reset(seed=0, options={"tissue": t})
    n_t1 = 0
    for _ in range(n_steps):
        _, _, term, trunc, info = env.step(np.zeros(env.action_space.shape, np.float32))
        assert not (term or trunc)
        n_t1 += info["t1_events"]
    ref = _reference(scene, t, n_steps)
    assert n_t1 == ref.n_t1
    _assert_same_tissue(env.unwrapped.tissue, ref.tissue)
    if method == "euler" and gamma == 1.0 and geometry in ("periodic", "free", "driven"):
        assert n_t1 > 0  # the T1 path is exercised


def test_batched_tissues_keep_their_own_box_and_sizes():
    """One batch, tissues of different boxes and table sizes, each equal to integrate."""
    scene, t = _scene_tissue("periodic", "euler", 1.0)
    s = 1.4142
    scaled = t.replace(vertices=t.vertices * s, box=t.box * s, A0=t.A0 * s * s, L0=t.L0 * s)
    other = Scene(**dict(SMALL, n_cells=20, t1_threshold=0.35, dt=0.02, substeps=10)).draw(np.random.default_rng(1))
    tissues = [scaled, t, other]
    venv = gym.make_vec("vmenv/ShapeTarget-v0", num_envs=3, vectorization_mode="vector_entry_point", scene=scene,
                        target_q=10.0)
    _, info = venv.reset(seed=0, options={"tissues": tissues})
    assert list(info["n_cells"]) == [16, 16, 20]
    n_steps = 6
    n_t1 = np.zeros(3, dtype=int)
    for _ in range(n_steps):
        _, _, term, trunc, info = venv.step(np.zeros(venv.action_space.shape, np.float32))
        assert not (term.any() or trunc.any())
        n_t1 += info["t1_events"]
    for b, tis in enumerate(tissues):
        ref = _reference(scene, tis, n_steps)
        assert n_t1[b] == ref.n_t1
        _assert_same_tissue(venv.unwrapped.core.batch.tissue(b), ref.tissue)
    assert n_t1[0] > 0 and n_t1[1] > 0


def test_parallel_batched_step_gives_the_same_numbers():
    kw = dict(num_envs=6, vectorization_mode="vector_entry_point", scene=SMALL, max_episode_steps=5)
    serial = gym.make_vec("vmenv/Pattern-v0", **kw)
    threaded = gym.make_vec("vmenv/Pattern-v0", parallel=True, **kw)
    assert threaded.unwrapped.core.batch.kernel is kb.control_step_parallel
    obs_s, _ = serial.reset(seed=3)
    obs_t, _ = threaded.reset(seed=3)
    np.testing.assert_array_equal(obs_s, obs_t)
    rng = np.random.default_rng(0)
    for _ in range(8):
        a = rng.uniform(-1, 1, serial.action_space.shape).astype(np.float32)
        out_s, out_t = serial.step(a), threaded.step(a)
        for x, y in zip(out_s[:4], out_t[:4]):
            np.testing.assert_array_equal(x, y)


def test_a_driven_border_with_a_general_callable_is_refused_at_reset():
    scene = Scene(**dict(SMALL, geometry="driven"))
    t = scene.draw(np.random.default_rng(0)).replace(border_velocity=lambda r, time: 0.0 * r)
    env = make("vmenv/ShapeTarget-v0", scene=scene)
    with pytest.raises(ValueError, match="AffineFlow"):
        env.reset(options={"tissue": t})


def test_layout_cache_keys_on_everything_it_depends_on_and_is_bounded():
    Scene(**SMALL).layouts()
    t = Scene(p0=3.95, K_L=3.0, **SMALL).layouts()[0]
    a = np.mean(t.areas())
    np.testing.assert_allclose(t.K_L, 3.0)
    np.testing.assert_allclose(t.L0, 3.95 * np.sqrt(a), rtol=0.05)  # relaxed with its own p0
    base = Scene(**SMALL).layouts()[0]
    np.testing.assert_allclose(base.K_L, 1.0)
    for k in range(LAYOUT_CACHE_SIZE + 2):
        Scene(n_cells=16, n_layouts=1, layout_seed=100 + k).layouts()
    assert len(_LAYOUTS) <= LAYOUT_CACHE_SIZE


def test_reset_info_is_the_same_in_the_single_and_the_batched_env():
    env = make("vmenv/Pattern-v0")
    venv = gym.make_vec("vmenv/Pattern-v0", num_envs=2, vectorization_mode="vector_entry_point", scene=SMALL)
    _, info = env.reset(seed=0)
    _, vinfo = venv.reset(seed=0)
    assert set(info) == {k for k in vinfo if not k.startswith("_")}
    for k, v in info.items():
        assert vinfo[k][0] == v and vinfo["_" + k].all()


@functools.lru_cache(maxsize=1)
def _t2_scene_tissue():
    """A 64-cell periodic tissue whose three-sided cell 44 shrinks (K_A = 8, A0 = 0) below a
    T2 area of 0.25 <A> within a few control steps of rk4."""
    t = vmenv.integrate(vmenv.generate.periodic_voronoi(64, seed=2), 0.1, t2=False).tissue
    assert np.diff(t.topology.ptr)[44] == 3
    ka, a0 = np.array(t.K_A), np.array(t.A0)
    ka[44], a0[44] = 8.0, 0.0  # inside the env's K_A bounds, so a zero action leaves it
    scene = Scene(n_cells=64, n_layouts=1, method="rk4", dt=0.01, substeps=10, t2_area=0.25)
    return scene, t.replace(K_A=ka, A0=a0, cell_types=np.arange(64) % 2)


@pytest.mark.parametrize("mode", MODES)
def test_env_episode_with_a_t2_equals_integrate(mode):
    """A T2 (a small triangle removed) runs in the episode as in vmenv.integrate, to
    round-off, and the episode goes on with the same spaces."""
    scene, t = _t2_scene_tissue()
    n_steps = 8
    env = gym.make("vmenv/ShapeTarget-v0", scene=scene, target_q=10.0, action_mode=mode)
    env.reset(seed=0, options={"tissue": t})
    n_t1 = n_t2 = 0
    for _ in range(n_steps):
        obs, _, term, trunc, info = env.step(np.zeros(env.action_space.shape, np.float32))
        assert not (term or trunc) and env.observation_space.contains(obs)
        n_t1 += info["t1_events"]
        n_t2 += info["t2_events"]
    ma = np.mean(t.areas())
    ref = vmenv.integrate(t, n_steps * scene.control_time, method="rk4", dt=scene.dt, t1=True, gauge="zpg",
                          t1_threshold=scene.t1_threshold * np.sqrt(ma), t2_area=scene.t2_area * ma)
    assert n_t2 == ref.n_t2 == 1 and n_t1 == ref.n_t1 > 0
    got = env.unwrapped.tissue
    assert info["n_cells"] == got.n_cells == 63 and 44 not in got.cell_ids
    np.testing.assert_array_equal(got.cell_ids, ref.tissue.cell_ids)
    _assert_same_tissue(got, ref.tissue)
    np.testing.assert_allclose(got.K_A, ref.tissue.K_A, rtol=1e-13)  # the parameters followed their cells


def _until_t2(env, max_steps=12):
    for _ in range(max_steps):
        obs, _, _, _, info = env.step(np.zeros(env.action_space.shape, np.float32))
        if info["t2_events"]:
            return obs
    raise AssertionError("no T2 happened")


def test_per_cell_actions_address_cells_by_id_after_a_t2():
    """After cell 44 is removed, channel j still moves the cell with id j (which now sits at
    row j - 1), the removed cell's channels move nothing, and the dict observation keeps row j
    for cell j with mask 0 for the removed one."""
    scene, t = _t2_scene_tissue()
    env = gym.make("vmenv/ShapeTarget-v0", scene=scene, target_q=10.0, action_mode="cell", obs_mode="dict")
    env.reset(seed=0, options={"tissue": t})
    obs = _until_t2(env)
    assert obs["mask"][44] == 0 and obs["mask"].sum() == 63
    before = env.unwrapped.tissue
    a = np.zeros(env.action_space.shape, np.float32)
    k = 64  # the kappa channels come first, then the B channels
    a[50] = 1.0  # log K_A of the cell with id 50
    a[44] = a[k + 44] = 1.0  # the removed cell's channels
    env.step(a)
    after = env.unwrapped.tissue
    np.testing.assert_array_equal(after.cell_ids, before.cell_ids)
    ratio = after.K_A / before.K_A
    row = int(np.flatnonzero(after.cell_ids == 50)[0])
    assert row == 49
    np.testing.assert_allclose(ratio[row], np.exp(env.unwrapped.core.actions.kappa_step), rtol=1e-12)
    np.testing.assert_allclose(np.delete(ratio, row), 1.0, rtol=1e-12)
    B_before, B_after = before.K_A * before.A0, after.K_A * after.A0
    np.testing.assert_allclose(B_after, B_before, rtol=1e-12, atol=1e-15)  # no B moved, cell 44's channel neither


def test_pattern_goal_follows_the_cells_left_after_a_t2():
    scene, t = _t2_scene_tissue()
    env = gym.make("vmenv/Pattern-v0", scene=scene)
    env.reset(seed=0, options={"tissue": t})
    _until_t2(env)
    core = env.unwrapped.core
    groups = core.batch.groups[0, :63]
    w = np.bincount(groups, minlength=2) / 63
    np.testing.assert_allclose(core.task.weights[0], w, rtol=1e-15)
    goal = core.batch.stats[0, core.task.desired]
    assert abs(np.sum(w * goal)) < 1e-12  # consistent with <dP_c> = 0 over the cells left


@pytest.mark.parametrize("geometry", ["periodic", "free"])
def test_observation_statistics_match_observables(geometry):
    kw = dict(SMALL, geometry=geometry, observables=("shape", "area", "pressure", "stress", "elongation",
                                                     "neighbours", "t1", "groups"))
    if geometry == "free":
        kw["line_tension"] = 0.3
    scene = Scene(**kw)
    t = scene.draw(np.random.default_rng(7))
    core = _core(scene)
    core.reset_env(0, np.random.default_rng(0), t)
    s = core.batch.stats[0]
    q = observables.cell_shape_index(t)
    a = t.areas()
    dp = observables.relative_pressure(t)
    sigma = observables.stress_in_gauge(t, dp)
    tissue_sigma = np.einsum("c,cij->ij", a, sigma) / a.sum()
    sides = observables.neighbour_counts(t)
    np.testing.assert_allclose(s[kb.Q_MEAN], q.mean(), rtol=1e-12)
    np.testing.assert_allclose(s[kb.Q_STD], q.std(), rtol=1e-9)
    np.testing.assert_allclose(s[kb.AREA_CV], a.std() / a.mean(), rtol=1e-9)
    np.testing.assert_allclose(s[kb.DP_Q:kb.DP_Q + 5], np.quantile(dp, kb.QUANTILES), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(s[[kb.SIGMA_XX, kb.SIGMA_YY, kb.SIGMA_XY]],
                               tissue_sigma[[0, 1, 0], [0, 1, 1]], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(s[kb.ELONGATION], observables.elongation(t).mean(), rtol=1e-12)
    frac = [np.mean(sides <= 4), *(np.mean(sides == k) for k in (5, 6, 7)), np.mean(sides >= 8)]
    np.testing.assert_allclose(s[kb.SIDES:kb.SIDES + 5], frac, rtol=1e-12)
    for g in range(scene.n_groups):
        np.testing.assert_allclose(s[kb.GROUP_DP + g], dp[t.cell_types == g].mean(), rtol=1e-9, atol=1e-12)


def test_scene_plan_skips_what_is_not_needed():
    lean = Scene(observables=("shape",), t1=False, **SMALL)
    plan = lean.plan(ShapeTarget.extra)
    assert not plan.stress and not plan.t1 and not plan.border_terms
    core = _core(lean)
    core.reset_env(0, np.random.default_rng(0))
    assert core.layout.names == ["q_mean", "q_std", "goal_q_mean"]
    assert core.batch.stats[0, kb.SIGMA_XX] == 0.0 and core.batch.fb[0, kb.B_THR] == 0.0
    assert Scene(geometry="fixed", **SMALL).plan().border_terms
    assert Scene(**SMALL).plan(Matching.extra).stress  # observed by default


def test_numerical_failure_terminates_with_finite_observation():
    env = make("vmenv/ShapeTarget-v0", scene=dict(SMALL, dt=20.0), target_q=10.0)
    obs0, _ = env.reset(seed=0)
    obs, r, term, trunc, info = env.step(env.action_space.sample())
    assert term and not trunc and "failure" in info and "invalid mesh" in info["failure"]
    assert np.all(np.isfinite(obs)) and np.isfinite(r) and env.observation_space.contains(obs)
    assert info["is_success"] is False
    core = env.unwrapped.core
    assert r == -core.worst_step * env.spec.max_episode_steps  # every remaining step at the worst cost
    with pytest.raises(vmenv.SimulationError):
        env.step(env.action_space.sample())
    with pytest.raises(ValueError, match="non-finite"):
        env.reset(seed=0)
        env.step(np.full(env.action_space.shape, np.nan, np.float32))


def test_truncated_only_by_time_limit():
    env = make("vmenv/ShapeTarget-v0", target_q=10.0, max_episode_steps=5)
    env.reset(seed=0)
    flags = [env.step(np.zeros(env.action_space.shape, np.float32))[2:4] for _ in range(5)]
    assert flags == [(False, False)] * 4 + [(False, True)]
    raw = env.unwrapped
    raw.reset(seed=0)
    assert not any(raw.step(np.zeros(raw.action_space.shape, np.float32))[3] for _ in range(8))


def test_success_terminates():
    env = make("vmenv/ShapeTarget-v0")
    env.reset(seed=0)
    q0 = env.unwrapped.core.batch.stats[0, kb.Q_MEAN]
    env = make("vmenv/ShapeTarget-v0", target_q=float(q0), tolerance=0.05, hold_steps=1)
    env.reset(seed=0)
    _, _, term, trunc, info = env.step(np.zeros(env.action_space.shape, np.float32))
    assert term and not trunc and info["is_success"] and "failure" not in info


@pytest.mark.parametrize("env_id", sorted(ENVS))
def test_goal_reward_is_the_step_reward_a_scalar_for_one_goal_and_batched_over_leading_axes(env_id):
    """Gymnasium-Robotics' compute_reward convention: goals (goal_dim,) give a scalar, goals
    (..., goal_dim) an array (...); with a zero action it is the step's reward."""
    env = make(env_id).unwrapped
    env.reset(seed=0)
    _, reward, _, _, _ = env.step(np.zeros(env.action_space.shape, np.float32))
    stats, task = env.core.batch.stats[0], env.task
    achieved, desired = stats[task.achieved], stats[task.desired]
    one = env.goal_reward(achieved, desired)
    assert np.ndim(one) == 0 and one == pytest.approx(reward, rel=1e-9, abs=1e-12)
    shifts = np.linspace(0.0, 0.02, 6).reshape(2, 3, 1)
    batch = env.goal_reward(np.broadcast_to(achieved, (2, 3, achieved.size)), desired + shifts)
    assert batch.shape == (2, 3)
    for i, j in np.ndindex(2, 3):
        assert batch[i, j] == pytest.approx(env.goal_reward(achieved, desired + shifts[i, j]), rel=1e-12)


def test_render_rgb_array_shape():
    env = make("vmenv/Pattern-v0", scene=dict(SMALL, render_size=(48, 64)), render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (48, 64, 3) and img.dtype == np.uint8 and img.std() > 0


def test_batched_render_gives_each_single_envs_frame():
    """One rgb frame per tissue, the single env's (seeded seed + i): what the SB3 adapter's
    get_images hands SB3's VecEnv.render to tile and VecVideoRecorder to record."""
    scene = dict(SMALL, render_size=(32, 40))
    venv = gym.make_vec("vmenv/Pattern-v0", num_envs=2, vectorization_mode="vector_entry_point", scene=scene,
                        render_mode="rgb_array")
    venv.reset(seed=3)
    venv.step(np.full(venv.action_space.shape, 0.5, np.float32))
    frames = venv.render()
    assert len(frames) == 2
    for i, frame in enumerate(frames):
        env = make("vmenv/Pattern-v0", scene=scene, render_mode="rgb_array")
        env.reset(seed=3 + i)
        env.step(np.full(env.action_space.shape, 0.5, np.float32))
        assert frame.shape == (32, 40, 3) and frame.dtype == np.uint8 and np.array_equal(frame, env.render())


def test_bad_input_names_the_parameter():
    with pytest.raises(ValueError, match="action_mode"):
        make("vmenv/ShapeTarget-v0", action_mode="diagonal")
    with pytest.raises(ValueError, match="Scene.dt"):
        Scene(dt=-1.0)
    with pytest.raises(ValueError, match="border"):
        make("vmenv/ShapeTarget-v0").reset(options={"tissue": vmenv.generate.voronoi_patch(16, seed=0)})
    with pytest.raises(ValueError, match="Scene.flow"):
        Scene(flow=(1.0, 2.0))


@pytest.mark.parametrize("env_id", sorted(ENVS))
def test_failure_never_pays(env_id):
    """A policy that breaks the mesh early scores worse than doing nothing, on every task."""
    scene = dict(n_layouts=2)  # 64 cells: the push [1, -1, ...] breaks the mesh within ~30 steps
    env = gym.make(env_id, scene=scene)
    n = env.action_space.shape[0]
    breaking = np.tile([1.0, -1.0], n // 2).astype(np.float32)
    n_failed = 0
    for seed in (0, 1, 2, 3):
        returns = {}
        for name, a in (("zero", np.zeros(n, np.float32)), ("breaking", breaking)):
            env.reset(seed=seed)
            total, info, k = 0.0, {}, 0
            for k in range(env.spec.max_episode_steps):
                _, r, term, trunc, info = env.step(a)
                total += r
                assert r >= -env.unwrapped.core.worst_step * env.spec.max_episode_steps
                if term or trunc:
                    break
            returns[name] = total
        if "failure" not in info:
            continue  # this push happened to reach the goal on this draw
        n_failed += 1
        assert r == -env.unwrapped.core.worst_step * (env.spec.max_episode_steps - k)
        assert returns["breaking"] < returns["zero"], returns
    assert n_failed >= 2


@pytest.mark.parametrize("env_id", sorted(ENVS))
def test_docs_have_one_observation_row_per_index(env_id):
    from pathlib import Path

    from vmenv.envs.observations import rows_table

    page = (Path(__file__).resolve().parents[1] / "docs" / "environments.md").read_text()
    table = rows_table(gym.make(env_id).unwrapped.core.layout)
    assert table in page, f"docs/environments.md: regenerate the table of {env_id} with rows_table"


def test_an_env_stops_where_integrate_does_on_a_border_folding_onto_itself():
    """The batched step runs the engine's border test too: a driven vertex pushed through
    another cell's border edge ends the episode at the substep where integrate stops."""
    from test_border_overlap import _pushed_down

    t = _pushed_down()
    scene = Scene(n_cells=12, geometry="driven", method="euler", dt=0.01, substeps=1)
    env = gym.make("vmenv/ShapeTarget-v0", scene=scene)
    env.reset(seed=0, options={"tissue": t})
    for _ in range(20):
        _, _, term, trunc, info = env.step(np.zeros(env.action_space.shape, np.float32))
        if term or trunc:
            break
    assert term and "the border folded onto itself" in info["failure"]
    with pytest.raises(vmenv.SimulationError) as ref:
        vmenv.integrate(t, 0.2, method="euler", dt=0.01, t1=False)
    assert info["time"] == pytest.approx(ref.value.time, abs=1e-12)
    env.unwrapped.tissue.validate()
