"""Fuzz the public entry points with hypothesis (issue 17): every call gives a valid result or
one of the allowed errors (InputError, SimulationError, the CLI's one line), with a message,
within a time budget; nothing hangs, nothing else escapes.

``VMENV_FUZZ_SCALE=N`` multiplies the number of examples (``python -m benchmarks --only
fuzz`` runs it long).  Each call runs under a wall-time guard (SIGALRM) besides hypothesis's
deadline, so a hang fails as a hang instead of stalling the suite.
"""

import contextlib
import os
import signal
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import vmenv
from vmenv import cli, generate, io
from vmenv.errors import InputError, SimulationError

SCALE = max(1, int(os.environ.get("VMENV_FUZZ_SCALE", "1")))
GUARD_S = 20  # wall time of one call before it counts as a hang
ALLOWED = (InputError, SimulationError)


def fuzz(n):
    # the default suite replays the same examples (derandomize); a scaled run draws new ones
    return settings(max_examples=n * SCALE, deadline=None, derandomize=SCALE == 1,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


class Hang(Exception):
    pass


@contextlib.contextmanager
def guard(seconds=GUARD_S):
    def alarm(signum, frame):
        raise Hang(f"no answer within {seconds} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def call(f, *args, **kwargs):
    """``f(...)`` under the guard: its result, or None after an allowed error with a message."""
    with guard():
        try:
            return f(*args, **kwargs)
        except ALLOWED as exc:
            assert str(exc).strip(), f"{type(exc).__name__} without a message"
            return None


# any float a user could type, extremes included
wild = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0, 1e-300, 1e300, 5e-324]),
                 st.integers(-10**6, 10**6))
odd = st.one_of(wild, st.none(), st.booleans(), st.text(max_size=3), st.lists(st.floats(), max_size=3))
# counts: wrong types and signs, but no huge valid count (a million cells is slow, not a hang)
count = st.one_of(st.integers(-2, 30), st.floats(), st.none(), st.booleans(), st.text(max_size=2))


@pytest.fixture(scope="module")
def tiny():
    t = generate.hexagonal(4, 4)
    vmenv.integrate(t, 0.1)  # compile before the timed examples
    vmenv.relax(t, max_iter=5)
    return t


# -- Tissue --------------------------------------------------------------------------------------
@fuzz(80)
@given(st.data())
def test_tissue_construction(data):
    nv = data.draw(st.integers(3, 8))
    verts = data.draw(st.lists(st.tuples(wild, wild), min_size=nv, max_size=nv))
    cells = data.draw(st.lists(st.lists(st.integers(-1, nv), min_size=0, max_size=6), min_size=0, max_size=3))
    params = {k: data.draw(odd) for k in data.draw(st.sets(st.sampled_from(["K_A", "A0", "K_L", "L0", "gamma"])))}
    t = call(vmenv.Tissue, np.array(verts, dtype=float), cells, **params)
    if t is not None:
        assert np.all(np.isfinite(t.vertices)) and np.all(t.K_A > 0)


@fuzz(40)
@given(K_A=wild, A0=wild, K_L=wild, L0=wild, scale=st.sampled_from([1.0, 1e-60, 1e60]))
def test_square_with_any_parameters(K_A, A0, K_L, L0, scale):
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]) * scale
    call(vmenv.Tissue, square, [[0, 1, 2, 3]], K_A=K_A, A0=A0, K_L=K_L, L0=L0)


# -- generators ----------------------------------------------------------------------------------
@fuzz(30)
@given(nx=count, ny=count, mean_area=wild, p0=wild,
       noise=st.one_of(st.floats(0, 0.5), wild), periodic=st.booleans())
def test_hexagonal(nx, ny, mean_area, p0, noise, periodic):
    t = call(generate.hexagonal, nx, ny, mean_area=mean_area, p0=p0, noise=noise, periodic=periodic, seed=1)
    assert t is None or t.n_cells == nx * ny


@fuzz(25)
@given(n=count, lloyd=st.one_of(st.integers(0, 2), st.integers(-3, -1), st.floats(), st.none()), mean_area=wild,
       aspect=st.one_of(st.floats(0.2, 5), wild), patch=st.booleans())
def test_voronoi_generators(n, lloyd, mean_area, aspect, patch):
    if patch:
        t = call(generate.voronoi_patch, n, seed=1, lloyd=lloyd, mean_area=mean_area)
    else:
        t = call(generate.periodic_voronoi, n, seed=1, lloyd=lloyd, mean_area=mean_area, aspect=aspect)
    assert t is None or t.n_cells == n


@fuzz(60)
@given(n=st.integers(1, 50), fractions=st.lists(st.one_of(st.floats(0, 1e308), wild), min_size=1, max_size=4))
def test_assign_types(n, fractions):
    types = call(generate.assign_types, n, len(fractions), seed=1, fractions=fractions)
    if types is not None:
        assert types.shape == (n,) and types.min() >= 0 and types.max() < len(fractions)


# -- integrate / relax ---------------------------------------------------------------------------
@fuzz(25)
@given(method=st.sampled_from(["dopri5", "rk4", "euler"]), dt=st.one_of(st.none(), st.floats(1e-3, 1.0), wild),
       rtol=st.one_of(st.floats(1e-10, 1e-2), wild), atol=st.one_of(st.just(0.0), wild),
       t_end=st.one_of(st.floats(0, 2), wild), max_steps=st.one_of(st.integers(1, 2000), odd))
def test_integrate_options(tiny, method, dt, rtol, atol, t_end, max_steps):
    if isinstance(dt, (int, float)) and not isinstance(dt, bool) and 0 < dt < 1e-3 and method != "dopri5":
        dt = 1e-3  # a legal but tiny fixed step only takes long: bounded by max_steps anyway
    traj = call(vmenv.integrate, tiny, t_end, method=method, dt=dt, rtol=rtol, atol=atol,
                max_steps=max_steps if not isinstance(max_steps, int) or isinstance(max_steps, bool) else
                min(max_steps, 2000))
    if traj is not None:
        assert np.all(np.isfinite(traj.vertices))


@fuzz(20)
@given(ftol=st.one_of(st.floats(1e-8, 1.0), wild), max_iter=st.one_of(st.integers(1, 300), odd),
       dt=st.one_of(st.none(), st.floats(1e-3, 0.5), wild))
def test_relax_options(tiny, ftol, max_iter, dt):
    res = call(vmenv.relax, tiny, ftol=ftol, max_iter=max_iter if not isinstance(max_iter, int) or
               isinstance(max_iter, bool) else min(max_iter, 300), dt=dt)
    if res is not None:
        assert np.all(np.isfinite(res.tissue.vertices))


# -- readers ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def files(tiny, tmp_path_factory):
    d = tmp_path_factory.mktemp("good")
    traj = vmenv.integrate(tiny, 0.5, save_every=0.25)
    return {".npz": io.save_tissue(d / "t.npz", tiny).read_bytes(),
            ".nc": io.save_trajectory(d / "t.nc", traj).read_bytes(),
            ".vtp": io.write_vtp(d / "t.vtp", tiny).read_bytes()}


READERS = {".npz": io.load_tissue, ".nc": io.load_trajectory, ".vtp": io.read_vtp}


@fuzz(40)
@given(suffix=st.sampled_from(sorted(READERS)), cut=st.floats(0, 1), flips=st.lists(st.integers(0, 10**9), max_size=3),
       noise=st.binary(max_size=64))
def test_readers_on_damaged_files(files, suffix, cut, flips, noise):
    data = bytearray(files[suffix][: int(cut * len(files[suffix]))])
    for f in flips:
        if data:
            data[f % len(data)] ^= 0xFF
    data += noise
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / f"x{suffix}"
        p.write_bytes(bytes(data))
        call(READERS[suffix], p)


@pytest.fixture(scope="module")
def trajectory_reader(files):
    """The files, with the trajectory reader's imports (xarray, pandas) done outside the guard."""
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "t.nc").write_bytes(files[".nc"])
        io.load_trajectory(Path(d) / "t.nc")
    return files


TABLES_NC = ["time", "frame_topology", "cell_size", "cell_vertices", "topology_start", "topology_cell_id",
             "topology_vertex_id", "topology_counts", "cell_ids", "vertex_ids", "t1_kind", "t1_time", "K_A"]
ATTRS_NC = ["format_version", "gauge", "border", "gamma", "box", "n_steps", "method"]


@fuzz(10)
@given(edits=st.lists(st.tuples(st.sampled_from(TABLES_NC + ATTRS_NC), st.integers(0, 10**6), wild), min_size=1,
                      max_size=3))
def test_load_trajectory_with_hostile_tables_and_attributes(trajectory_reader, edits):
    """Entries of the id and index tables and the attributes set to any value: the file
    loads (the edit was harmless) or is refused with an InputError; nothing else escapes."""
    import h5netcdf

    files = trajectory_reader
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "x.nc"
        p.write_bytes(files[".nc"])
        with h5netcdf.File(p, "a") as f:
            for name, where, value in edits:
                if name in ATTRS_NC:
                    f.attrs[name] = value if not isinstance(value, float) or name != "format_version" else int(value) \
                        if np.isfinite(value) and abs(value) < 2**62 else value
                elif name in f.variables and np.prod(f[name].shape):
                    a = np.asarray(f[name][...])
                    flat = a.reshape(-1)
                    with np.errstate(all="ignore"):
                        flat[where % flat.size] = value if a.dtype.kind == "f" else \
                            np.clip(np.nan_to_num(value), -2**62, 2**62)
                    f[name][...] = a
        t = call(io.load_trajectory, p)
        if t is not None:
            assert np.all(np.isfinite(t.times)) and np.all(np.isfinite(t.tissue.vertices))


# -- CLI argument parsers ------------------------------------------------------------------------
WORDS = ["run", "render", "observables", "degeneracy", "demo", "--out", "--t-end", "--frame", "--every", "--fps",
         "--dpi", "--color", "--cells", "--seed", "--json", "--quiet", "--overwrite", "--gif", "type", "nan", "-1",
         "0", "1e999", "x", "", "--p0", "--steps"]


@fuzz(80)
@given(argv=st.lists(st.one_of(st.sampled_from(WORDS), st.text(max_size=4)), max_size=6))
def test_cli_parser(argv):
    with guard():
        try:
            args = cli.build_parser().parse_args(argv)
        except SystemExit as exc:  # argparse: usage error (2) or --help (0)
            assert exc.code in (0, 2)
            return
    assert args.command in cli.SUBCOMMANDS


@fuzz(20)
@given(frame=st.integers(-10, 10), content=st.sampled_from(["npz", "nc", "garbage", "empty"]))
def test_cli_observables_on_any_file(files, frame, content, capsys):
    with tempfile.TemporaryDirectory() as d:
        suffix = {"npz": ".npz", "nc": ".nc"}.get(content, ".npz")
        p = Path(d) / f"x{suffix}"
        p.write_bytes({"npz": files[".npz"], "nc": files[".nc"], "garbage": b"\x00garbage", "empty": b""}[content])
        with guard():
            rc = cli.main(["observables", str(p), "--frame", str(frame)])
    err = capsys.readouterr().err
    assert rc in (0, 2), err
    if rc:
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


# -- scene files (TOML) ------------------------------------------------------------------------------
def _toml_value(value):
    """A Python value as TOML text (floats as TOML spells nan and inf)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if value != value else ("inf" if value > 0 else "-inf") if abs(value) == float("inf") else repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + " }"
    return str(value)


# every key of the schema, with a hostile value of any kind (wrong types, signs, NaN, huge sizes)
toml_wild = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-2**63, 2**63 - 1),
                      st.sampled_from([0, -1, 1, 2, 10**7, 10**9, 0.0, -0.0, 1e-300, 1e300, 5e-324]),
                      st.booleans(), st.text(max_size=4), st.lists(st.floats(-3, 3), max_size=3))
toml_units = st.dictionaries(st.sampled_from(["length", "time", "energy", "mass"]),
                             st.one_of(st.text(max_size=3), st.integers(), st.floats()), max_size=2)
BASE_SCENE = {"tissue": {"generator": "periodic_voronoi", "n_cells": 12, "seed": 2},
              "integrate": {"t_end": 0.05}}


def _scene_keys():
    from vmenv.cli.run import TABLES

    return [(table, key) for table, (_, keys) in TABLES.items() for key in keys]


@fuzz(15)
@given(data=st.data())
def test_cli_run_on_hostile_scenes(tmp_path_factory, data, capsys):
    """A small scene with a few keys set to hostile values: the run succeeds, or exit 2 with
    one line naming the problem; never exit 1, a traceback or a hang."""
    scene = {table: dict(keys) for table, keys in BASE_SCENE.items()}
    for table, key in data.draw(st.lists(st.sampled_from(_scene_keys()), min_size=1, max_size=3, unique=True)):
        value = data.draw(toml_units if key == "units" else toml_wild)
        scene.setdefault(table, {})[key] = value
    text = "\n".join(f"[{table}]\n" + "\n".join(f"{k} = {_toml_value(v)}" for k, v in keys.items())
                     for table, keys in scene.items()) + "\n"
    d = tmp_path_factory.mktemp("scene")
    (d / "s.toml").write_text(text)
    with guard():
        rc = cli.main(["run", str(d / "s.toml"), "--out", str(d / "out"), "--quiet", "--t-end", "0.05"])
    err = capsys.readouterr().err
    assert rc in (0, 2), f"{text}\n{err}"
    if rc:
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err and "internal error" not in err, err


ENV_IDS = ["vmenv/ShapeTarget-v0", "vmenv/Pattern-v0", "vmenv/Matching-v0"]


@pytest.fixture(scope="module")
def envs():
    import gymnasium as gym

    made = {i: gym.make(i, scene={"n_cells": 16}) for i in ENV_IDS}
    yield made
    for e in made.values():
        e.close()


@fuzz(15)
@given(env_id=st.sampled_from(ENV_IDS), seed=st.integers(0, 2**31 - 1),
       actions=st.lists(st.lists(st.one_of(st.floats(-1, 1), st.sampled_from([-1.0, 0.0, 1.0])), min_size=64,
                                 max_size=64), min_size=1, max_size=4))
def test_env_reset_and_step(envs, env_id, seed, actions):
    """Any seed, any in-space actions: observations stay in the space, rewards finite and at
    most 0, an ended episode says so."""
    env = envs[env_id]
    with guard():
        obs, info = env.reset(seed=seed)
        assert env.observation_space.contains(obs)
        n = env.action_space.shape[0]
        for a in actions:
            obs, reward, term, trunc, info = env.step(np.asarray(a[:n], dtype=np.float32))
            assert env.observation_space.contains(obs) and np.isfinite(reward) and reward <= 0
            if term or trunc:
                break


@pytest.fixture(scope="module")
def posteriors():
    from calibration import data
    from calibration.problem import build_problem

    ds = data.synthetic_dataset(**dict(data.QUICK, times=(0.25,)))
    return build_problem(ds, rtol=1e-5)[3]


@fuzz(30)
@given(kind=st.sampled_from(["raw", "logkb", "gauge_fixed"]),
       theta=st.lists(st.one_of(st.floats(-5, 5), wild), min_size=3, max_size=4))
def test_calibration_log_posterior(posteriors, kind, theta):
    """Any parameter vector of the right length: a finite log-posterior or -inf (outside the
    support, or a forward model the engine could not run), never NaN, never an exception."""
    post = posteriors[kind]
    theta = np.asarray(theta[:post.param.ndim] + [0.0] * max(0, post.param.ndim - len(theta)), dtype=float)
    with guard():
        lp = post(theta)
    lp = lp[0] if isinstance(lp, tuple) else lp
    assert not np.isnan(lp) and (np.isfinite(lp) or lp == -np.inf)
