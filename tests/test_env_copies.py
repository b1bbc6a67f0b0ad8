"""Copies of an environment (deepcopy, pickle) continue exactly as the original (issue 27).

Planning, tree search, population-based training and snapshot/restore copy environments; a
copy that answers an action with another reward than its original silently runs other
physics.  Every registered task, single and batched: the copy taken after k steps (k = 0:
right after a seeded reset) gives the original's observations, rewards, ends and infos to
the bit, across resets, and stepping it leaves the original as it was.
"""

import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import vmenv  # noqa: F401
from vmenv.envs import ENVS
from vmenv.envs import step_kernel as sk
from vmenv.errors import InputError

SMALL = dict(n_cells=16, n_layouts=1)
IDS = sorted(ENVS)
N_STEPS = 6  # after the copy; a reset (single env) or autoresets (batched) in between
VEC_HORIZON = 3  # so that the batched envs autoreset within the compared steps


def _task_kwargs(env_id):
    return dict(settle_steps=5) if "Matching" in env_id else {}


def make_single(env_id):
    return gym.make(env_id, scene=SMALL, **_task_kwargs(env_id))


def make_vector(env_id, autoreset_mode=AutoresetMode.NEXT_STEP):
    return gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point", scene=SMALL,
                        max_episode_steps=VEC_HORIZON, autoreset_mode=autoreset_mode, **_task_kwargs(env_id))


def deepcopied(env):
    return copy.deepcopy(env)


def pickled(env):
    return pickle.loads(pickle.dumps(env))


COPIERS = [deepcopied, pickled]


def actions_for(env, n, seed=1):
    rng = np.random.default_rng(seed)
    space = env.action_space
    return [rng.uniform(-1, 1, space.shape).astype(space.dtype) for _ in range(n)]


def assert_same(got, ref, where="result"):
    """Equal to the bit: arrays of the same dtype and shape, the same dict keys, the same floats."""
    if isinstance(ref, dict):
        assert isinstance(got, dict) and sorted(got) == sorted(ref), f"{where}: keys {sorted(got)} != {sorted(ref)}"
        for key in ref:
            assert_same(got[key], ref[key], f"{where}[{key!r}]")
    elif isinstance(ref, (tuple, list)):
        assert type(got) is type(ref) and len(got) == len(ref), f"{where}: {got!r} != {ref!r}"
        for i, (g, r) in enumerate(zip(got, ref)):
            assert_same(g, r, f"{where}[{i}]")
    elif isinstance(ref, np.ndarray):
        assert isinstance(got, np.ndarray) and got.dtype == ref.dtype and got.shape == ref.shape, where
        if ref.dtype == object:  # e.g. final_obs: one array (or None) per tissue
            for i, (g, r) in enumerate(zip(got.ravel(), ref.ravel())):
                assert_same(g, r, f"{where}[{i}]")
        else:
            assert np.array_equal(got, ref), f"{where}: {got!r} != {ref!r}"
    else:
        assert type(got) is type(ref) and got == ref, f"{where}: {got!r} != {ref!r}"


def roll_single(env, actions, reset_at=3):
    """Steps (and one reset without a seed: the copied random generator's next draw)."""
    out = []
    for i, a in enumerate(actions):
        if i == reset_at:
            out.append(env.reset())
        out.append(env.step(a))
        if out[-1][2] or out[-1][3]:
            out.append(env.reset())
    return out


def roll_vector(env, actions):
    return [env.step(a) for a in actions]


def advance(env, actions, roll):
    for step in roll(env, actions):
        pass


def check_copy(make, roll, env_id, k, copier):
    env, twin = make(env_id), make(env_id)
    env.reset(seed=0)
    twin.reset(seed=0)
    actions = actions_for(env, k + N_STEPS)
    if k:
        advance(env, actions[:k], roll)
        advance(twin, actions[:k], roll)
    dup = copier(env)
    got = roll(dup, actions[k:])  # the copy first: the original must not feel it
    ref = roll(env, actions[k:])
    assert_same(got, ref, "copy")
    assert_same(ref, roll(twin, actions[k:]), "original after its copy was stepped")


@pytest.mark.parametrize("copier", COPIERS)
@pytest.mark.parametrize("k", [0, 3])
@pytest.mark.parametrize("env_id", IDS)
def test_copy_of_a_single_env_continues_exactly(env_id, k, copier):
    check_copy(make_single, roll_single, env_id, k, copier)


@pytest.mark.parametrize("copier", COPIERS)
@pytest.mark.parametrize("k", [0, 3])
@pytest.mark.parametrize("env_id", IDS)
def test_copy_of_a_batched_env_continues_exactly(env_id, k, copier):
    check_copy(make_vector, roll_vector, env_id, k, copier)


@pytest.mark.parametrize("copier", COPIERS)
def test_copy_of_a_same_step_autoreset_batched_env_continues_exactly(copier):
    def make(env_id):
        return make_vector(env_id, AutoresetMode.SAME_STEP)

    check_copy(make, roll_vector, "vmenv/Pattern-v0", 3, copier)


def test_a_copy_compiles_nothing_new():
    """A copy hands the compiled step the same array types as its original (read-only tables
    included), so stepping it costs no compilation."""
    env = make_single("vmenv/ShapeTarget-v0").unwrapped
    env.reset(seed=0)
    actions = actions_for(env, 3)
    advance(env, actions, roll_single)
    before = len(sk.control_step.signatures)
    for copier in COPIERS:
        advance(copier(env), actions, roll_single)
    assert len(sk.control_step.signatures) == before


@pytest.mark.parametrize("make", [lambda: make_single("vmenv/Pattern-v0").unwrapped,
                                  lambda: make_vector("vmenv/Pattern-v0")])
def test_a_shallow_copy_is_refused(make):
    """copy.copy would share the tissue tables: stepping the copy would step the original."""
    with pytest.raises(InputError, match="deepcopy"):
        copy.copy(make())


def test_copy_of_the_sb3_adapter_continues_exactly():
    pytest.importorskip("stable_baselines3")
    from vmenv.envs.sb3 import make_sb3_vec_env

    def make(env_id):
        return make_sb3_vec_env(env_id, num_envs=2, seed=0, scene=SMALL, max_episode_steps=VEC_HORIZON)

    def roll(venv, actions):
        return [venv.step(np.stack([a, a])) for a in actions]

    venv = make("vmenv/Pattern-v0")
    venv.reset()
    actions = [a[0] for a in actions_for(venv.venv, 3 + N_STEPS)]
    roll(venv, actions[:3])
    for copier in COPIERS:
        dup = copier(venv)
        assert_same(roll(dup, actions[3:]), roll(venv, actions[3:]), f"sb3 copy ({copier.__name__})")
    with pytest.raises(InputError, match="deepcopy"):
        copy.copy(venv)


def _t2_env():
    """The T2 scene of tests/test_envs.py: cell 44 of this tissue, a stiff triangle with no
    preferred area, shrinks below the T2 area within a few steps, with T1s around it."""
    t = vmenv.integrate(vmenv.generate.periodic_voronoi(64, seed=2), 0.1, t2=False).tissue
    ka, a0 = np.array(t.K_A), np.array(t.A0)
    ka[44], a0[44] = 8.0, 0.0
    scene = dict(n_cells=64, n_layouts=1, method="rk4", dt=0.01, substeps=10, t2_area=0.25)
    env = gym.make("vmenv/ShapeTarget-v0", scene=scene, target_q=10.0, action_mode="cell", obs_mode="dict")
    env.reset(seed=0, options={"tissue": t.replace(K_A=ka, A0=a0, cell_types=np.arange(64) % 2)})
    return env


@pytest.mark.parametrize("copier", COPIERS)
def test_copy_across_and_after_topological_events_continues_exactly(copier):
    """The topology, the removed cell's rows and the events' caches are copied with the tables."""
    env = _t2_env()
    zero = [np.zeros(env.action_space.shape, np.float32)] * 8
    dup = copier(env)
    ref = roll_single(env, zero, reset_at=None)
    assert_same(roll_single(dup, zero, reset_at=None), ref)
    events = sum(info["t1_events"] + info["t2_events"] for *_, info in ref)
    after = copier(env)  # the copy of a tissue that has lost a cell
    actions = [0.1 * a for a in actions_for(env, 4)]
    assert_same(roll_single(after, actions, reset_at=None), roll_single(env, actions, reset_at=None))
    assert events > 0, "the scene had no topological event to copy across"


def _flags(obj, path="env", seen=None):
    """path -> writeable of every array reachable from obj through vmenv objects, lists and dicts."""
    seen = set() if seen is None else seen
    if id(obj) in seen:
        return {}
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        return {path: obj.flags.writeable}
    if isinstance(obj, dict):
        items = obj.items()
    elif isinstance(obj, (list, tuple)):
        items = enumerate(obj)
    elif type(obj).__module__.startswith("vmenv") and hasattr(obj, "__dict__"):
        items = vars(obj).items()
    else:
        return {}
    out = {}
    for key, value in items:
        out.update(_flags(value, f"{path}.{key}", seen))
    return out


@pytest.mark.parametrize("copier", COPIERS)
@pytest.mark.parametrize("geometry", ["periodic", "driven"])
def test_a_copy_is_as_read_only_as_its_original(geometry, copier):
    """numpy hands a pickle's or a deepcopy's arrays back writable; the tissues (their tables,
    parameters, border flow) in a copied env stay read-only, as immutable as the original's."""
    env = gym.make("vmenv/Pattern-v0", scene=dict(SMALL, geometry=geometry)).unwrapped
    env.reset(seed=0)
    env.step(actions_for(env, 1)[0])
    def flags(e):  # but the kernel's argument views, which a copy rebuilds when it steps
        return {k: w for k, w in _flags(e).items() if "._args." not in k}

    ref = flags(env)
    assert sum(not w for w in ref.values()) > 20  # the tissues' tables are among them
    assert flags(copier(env)) == ref
