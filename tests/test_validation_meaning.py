"""Issue 23, findings 7-11: validation of meaning, not only shape.  Each bad input of a kind
(a NaN time, a negative label, an id that does not exist, a count far beyond any use...) is
refused before any work, as an InputError naming the argument (the CLI: exit 2, one line);
a good input of the same kind still works."""

import os
import stat

import numpy as np
import pytest

from conftest import edited_netcdf
import vmenv
from vmenv import cli, generate, io, validate
from vmenv.errors import InputError


def square(x0=0.0, y0=0.0, s=1.0):
    return np.array([[x0, y0], [x0 + s, y0], [x0 + s, y0 + s], [x0, y0 + s]])


def run_cli(argv, capsys):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def one_line(err):
    return len(err.strip().splitlines()) == 1 and "Traceback" not in err and "internal error" not in err


@pytest.fixture(scope="module")
def hexa():
    return generate.hexagonal(4, 4)


# -- 7. silent wrong results -----------------------------------------------------------------------
@pytest.mark.parametrize("label", [-1, -2, np.iinfo(np.int64).min])
def test_negative_cell_types_are_refused_naming_the_cell(hexa, label):
    types = np.zeros(hexa.n_cells, dtype=np.int64)
    types[5] = label
    with pytest.raises(InputError, match=f"cell_types of cell 5 is {label}"):
        hexa.replace(cell_types=types)
    assert hexa.replace(cell_types=np.abs(types) % 3).cell_types[5] >= 0


def test_a_cell_inside_another_is_refused_naming_both():
    verts = np.vstack([square(0, 0, 3), square(1, 1, 1)])
    with pytest.raises(InputError, match="vertex 4 of cell 1 lies inside cell 0: the cells overlap"):
        vmenv.Tissue(verts, [[0, 1, 2, 3], [4, 5, 6, 7]])
    # the same two cells side by side are a tissue
    vmenv.Tissue(np.vstack([square(0, 0, 3), square(4, 1, 1)]), [[0, 1, 2, 3], [4, 5, 6, 7]])


@pytest.mark.parametrize("where", [0.25, 0.5, 0.9])
def test_a_hanging_node_is_refused_and_the_connected_tissue_accepted(where):
    # two unit squares; the left one has a vertex on the shared edge that the right one lacks
    verts = np.array([[0, 0], [1, 0], [1, where], [1, 1], [0, 1], [2, 0], [2, 1.0]])
    with pytest.raises(InputError, match="vertex 2 of cell 0 lies on edge 3-1 of cell 1.*hanging node"):
        vmenv.Tissue(verts, [[0, 1, 2, 3, 4], [1, 5, 6, 3]])
    t = vmenv.Tissue(verts, [[0, 1, 2, 3, 4], [1, 5, 6, 3, 2]])
    assert t.n_cells == 2 and t.topology.border_segments.shape[0] == 6


def test_load_tissue_refuses_overlapping_cells(tmp_path):
    t = vmenv.Tissue(np.vstack([square(0, 0, 3), square(4, 1, 1)]), [[0, 1, 2, 3], [4, 5, 6, 7]])
    arrays = io.tissue_arrays(t)
    arrays["vertices"] = np.vstack([square(0, 0, 3), square(1, 1, 1)])
    np.savez(tmp_path / "nested.npz", **arrays)
    with pytest.raises(InputError, match="nested.npz: .*lies inside cell 0"):
        io.load_tissue(tmp_path / "nested.npz")


def test_generated_patches_pass_the_overlap_check():
    for seed in range(3):
        generate.voronoi_patch(60, seed=seed, lloyd=1).validate()
    generate.hexagonal(7, 5, periodic=False, noise=0.05, seed=1).validate()


@pytest.mark.parametrize("save_at, match", [
    ([0.5, np.nan], "save_at has a non-finite entry nan at index 1"),
    ([0.5, 0.25], r"save_at must increase strictly, but entry 1 \(0.25\) follows 0.5"),
    ([0.5, 2.0], r"save_at entry 1 \(2\) is outside \[0, 1\]"),
    ([], "save_at is empty"),
    (["a"], "save_at must be an array of real numbers"),
])
def test_save_at_must_be_finite_sorted_times_inside_the_run(hexa, save_at, match):
    with pytest.raises(InputError, match=f"integrate: {match}"):
        vmenv.integrate(hexa, 1.0, save_at=save_at)


def test_save_every_beside_save_at_is_refused(hexa):
    with pytest.raises(InputError, match="give save_every or save_at, not both"):
        vmenv.integrate(hexa, 1.0, save_at=[0.5, 1.0], save_every=0.1)
    assert vmenv.integrate(hexa, 1.0, save_at=[0.5, 1.0]).times.tolist() == [0.5, 1.0]


@pytest.mark.parametrize("kwargs, match", [
    (dict(t2_area=np.nan), "integrate: t2_area must be a non-negative finite number, got nan"),
    (dict(t2_area=-1.0), "integrate: t2_area must be a non-negative"),
    (dict(t1_threshold=np.nan), "integrate: t1_threshold must be a positive finite number, got nan"),
    (dict(t1_length=np.inf), "integrate: t1_length must be a positive finite number, got inf"),
    (dict(t1_threshold=0.1, t1_length=0.05), "integrate: T1 needs t1_threshold < t1_length"),
    (dict(save_every=-1.0), "integrate: save_every must be a positive finite number"),
    (dict(save_every="1"), "integrate: save_every must be a positive finite number, got '1'"),
])
def test_event_thresholds_and_save_every_are_numbers_in_range(hexa, kwargs, match):
    with pytest.raises(InputError, match=match):
        vmenv.integrate(hexa, 0.1, **kwargs)


def test_relax_and_minimize_name_themselves_for_a_nan_threshold(hexa):
    with pytest.raises(InputError, match="relax: t1_threshold"):
        vmenv.relax(hexa, t1_threshold=np.nan)
    with pytest.raises(InputError, match="minimize: t2_area"):
        vmenv.relax(hexa, method="lbfgs", t2_area=np.nan)


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("good")
    t = generate.periodic_voronoi(12, seed=1, lloyd=1)
    io.save_trajectory(d / "t.nc", vmenv.integrate(t, 0.5, save_every=0.25))
    io.save_tissue(d / "t.npz", t)
    return d


def _edited(good_run, tmp_path, edit):
    return edited_netcdf(good_run / "t.nc", tmp_path, edit)


def _t1_kind(kind):
    def edit(f):
        f["t1_kind"][0] = kind
    return edit


@pytest.mark.parametrize("kind", [-1, 9, 99])
def test_t1_kind_outside_the_enum_is_refused(good_run, tmp_path, kind):
    assert io.load_trajectory(good_run / "t.nc").t1_events  # the run has T1s to edit
    p = _edited(good_run, tmp_path, _t1_kind(kind))
    with pytest.raises(InputError, match=f"edited.nc: t1_kind of T1 event 0 is {kind}, outside \\[0, 9\\)"):
        io.load_trajectory(p)
    ok = _edited(good_run, tmp_path, _t1_kind(8))
    assert io.load_trajectory(ok).t1_events[0].kind == "fourfold"


@pytest.mark.parametrize("version", [999, 0, -1, 3])
def test_unknown_format_versions_are_refused(good_run, tmp_path, version):
    def edit(f):
        f.attrs["format_version"] = version

    with pytest.raises(InputError, match=f"format_version {version} is not one this vmenv reads"):
        io.load_trajectory(_edited(good_run, tmp_path, edit))
    arrays = dict(np.load(good_run / "t.npz"))
    arrays["format_version"] = np.array(version)
    np.savez(tmp_path / "v.npz", **arrays)
    with pytest.raises(InputError, match=f"v.npz: format_version {version} is not one"):
        io.load_tissue(tmp_path / "v.npz")


def _cell_id(value):
    def edit(f):
        ids = np.asarray(f["topology_cell_id"][:])
        ids[:, 3] = value
        f["topology_cell_id"][:] = ids
    return edit


@pytest.mark.parametrize("value", [12345, -7])
def test_topology_cell_ids_must_exist_in_cell_ids(good_run, tmp_path, value):
    p = _edited(good_run, tmp_path, _cell_id(value))
    with pytest.raises(InputError, match=f"topology_cell_id entry 3 is cell id {value}, which cell_ids does not hold"):
        io.load_trajectory(p)
    with pytest.raises(InputError, match="cell_ids does not hold"):
        io.load_tissue(p)


def _set(name, index, value):
    def edit(f):
        a = np.asarray(f[name][:])
        a[index] = value
        f[name][:] = a
    return edit


@pytest.mark.parametrize("edit, match", [
    (_set("topology_counts", (1, 0), -3), "topology 1 counts -3 cells, outside \\[1, 12\\]"),
    (_set("topology_counts", (0, 1), 10**6), "topology 0 counts 1000000 vertices, outside"),
    (_set("topology_counts", (0, 3), -1), "topology 0 counts -1 border edges"),
    (_set("topology_start", 1, -2), "topology_start must be non-decreasing frame indices from 0"),
    (_set("topology_start", 0, 1), "topology_start must be non-decreasing frame indices from 0"),
])
def test_topology_tables_are_checked_for_range(good_run, tmp_path, edit, match):
    with pytest.raises(InputError, match=f"edited.nc: {match}"):
        io.load_trajectory(_edited(good_run, tmp_path, edit))


def test_repeated_cell_ids_in_a_file_are_refused(good_run, tmp_path):
    def edit(f):
        ids = np.asarray(f["cell_ids"][:])
        ids[1] = ids[0]
        f["cell_ids"][:] = ids

    with pytest.raises(InputError, match="cell_ids holds id 0 twice"):
        io.load_trajectory(_edited(good_run, tmp_path, edit))


def test_run_ensembles_with_no_ensemble_is_refused():
    from calibration import mcmc

    with pytest.raises(InputError, match=r"initial has shape \(0, 8, 2\): it needs at least 1 ensemble"):
        mcmc.run_ensembles(lambda th: (0.0, 0), np.zeros((0, 8, 2)), 10, seed=1, progress=False)
    with pytest.raises(InputError, match="run_ensembles: n_steps must be <= "):
        mcmc.run_ensembles(lambda th: (0.0, 0), np.zeros((1, 8, 2)), 10**12, seed=1, progress=False)


# -- 8. hangs and unbounded work -------------------------------------------------------------------
@pytest.fixture
def fifo(tmp_path):
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs on this system")
    p = tmp_path / "pipe.npz"
    os.mkfifo(p)
    assert stat.S_ISFIFO(p.stat().st_mode)
    return p


def test_a_fifo_is_refused_by_the_readers_without_blocking(fifo, capsys):
    with pytest.raises(InputError, match="pipe.npz: is a FIFO .*not a regular file"):
        io.load_tissue(fifo)
    rc, _, err = run_cli(["observables", fifo], capsys)
    assert rc == 2 and one_line(err) and "not a regular file" in err


def test_a_fifo_as_the_scene_tissue_file_is_one_line(fifo, tmp_path, capsys):
    (tmp_path / "s.toml").write_text(f'[tissue]\ngenerator = "file"\nfile = "{fifo.name}"\n[integrate]\nt_end = 1.0\n')
    rc, _, err = run_cli(["run", tmp_path / "s.toml", "--out", tmp_path / "o", "--quiet"], capsys)
    assert rc == 2 and one_line(err) and "tissue.file" in err and "not a regular file" in err


@pytest.mark.parametrize("make, match", [
    (lambda: generate.periodic_voronoi(10**7), "n_cells = 10000000 asks for 10000000 cells, more than the 1000000"),
    (lambda: generate.voronoi_patch(2 * 10**6), "more than the 1000000"),
    (lambda: generate.hexagonal(100000, 100000), "nx \\* ny = 100000 \\* 100000 asks for 10000000000 cells"),
    (lambda: generate.periodic_voronoi(10, lloyd=10**9), "lloyd must be <= 1000, got 1000000000"),
    (lambda: generate.voronoi_patch(10, lloyd=10**9), "lloyd must be <= 1000"),
    (lambda: generate.assign_types(10**9, 2), "more than the 1000000"),
])
def test_generators_name_their_upper_bounds(make, match):
    with pytest.raises(InputError, match=match):
        make()


@pytest.mark.parametrize("field, value", [("substeps", 10**9), ("n_cells", 10**7), ("lloyd", 10**9),
                                          ("n_layouts", 10**6), ("render_size", (10**5, 10**5)),
                                          ("render_size", (1e5, 1e5)), ("render_size", (256.0, 256.0))])
def test_scene_bounds_are_named(field, value):
    from vmenv.envs.scene import Scene

    with pytest.raises(InputError, match=f"Scene.{field} must be"):
        Scene(**{field: value})


def test_env_settle_steps_are_bounded():
    gym = pytest.importorskip("gymnasium")
    with pytest.raises(InputError, match="settle_steps must be <= 100000, got 1000000000"):
        gym.make("vmenv/Matching-v0", settle_steps=10**9)


@pytest.mark.parametrize("method, dt", [("rk4", 1e-9), ("euler", 1e-10)])
def test_a_fixed_step_run_that_max_steps_cannot_finish_is_refused_before_the_first_step(hexa, method, dt):
    with pytest.raises(InputError, match=f"method '{method}' with dt={dt:g} needs .* steps .* more than "
                                         "max_steps=10000000; raise dt or max_steps"):
        vmenv.integrate(hexa, 1.0, method=method, dt=dt)
    with pytest.raises(InputError, match="needs 1000 steps from t=0 to 1, more than max_steps=999;"):
        vmenv.integrate(hexa, 1.0, method=method, dt=1e-3, max_steps=999)
    assert vmenv.integrate(hexa, 0.01, method=method, dt=1e-3, max_steps=10).n_steps == 10


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_dopri5_run_far_beyond_what_max_steps_can_reach_is_refused_at_once(seed):
    """Stability caps dopri5's step near 3.3 / rho: t_end = 1e12 used to end at max_steps
    after an hour; now refused before the first step, and an ordinary run still goes."""
    t = generate.periodic_voronoi(20, seed=seed, lloyd=2)
    with pytest.raises(InputError, match="a dopri5 run of duration 1e\\+12 needs about .* steps .* far more than "
                                         "max_steps=10000000"):
        vmenv.integrate(t, 1e12)
    with pytest.raises(InputError, match="max_steps=1000;"):
        vmenv.integrate(t, 1e6, max_steps=1000)
    assert vmenv.integrate(t, 2.0).times[-1] == 2.0


@pytest.mark.parametrize("save_every", [1e-12, 1e-300])
def test_save_every_asking_for_more_memory_than_the_machine_has_is_refused(hexa, save_every):
    with pytest.raises(InputError, match=f"save_every={save_every:g} .* would take .* more than this machine's "
                                         "memory .*raise save_every"):
        vmenv.integrate(hexa, 1.0, save_every=save_every)


def test_integer_arguments_are_bounded_to_int64(hexa):
    with pytest.raises(InputError, match="integrate: max_steps must be <= 9223372036854775807, got 10{30}"):
        vmenv.integrate(hexa, 0.1, max_steps=10**30)
    with pytest.raises(InputError, match="relax: max_iter must be <= 9223372036854775807"):
        vmenv.relax(hexa, max_iter=10**30)
    with pytest.raises(InputError, match="minimize: max_iter must be <= 9223372036854775807"):
        vmenv.relax(hexa, method="lbfgs", max_iter=10**30)
    with pytest.raises(InputError, match="frame must be >= -9223372036854775808"):
        validate.integer("frame", -(10**30))


# -- 9. user mistakes are exit 2, one line ---------------------------------------------------------
SCENE = '[tissue]\ngenerator = "periodic_voronoi"\nn_cells = 12\n\n[integrate]\nt_end = 0.2\n'


@pytest.mark.parametrize("content, match", [
    (b"[tissue]\nn_cells = 12 # \xff\xfe\n", "not a UTF-8 text file"),
    (b"x = " + b"[" * 100_000 + b"]" * 100_000 + b"\n", "too deeply|invalid TOML"),
    (SCENE.encode() + b'[output]\nunits = { length = 5 }\n', "units: length must be the name of a unit"),
    (SCENE.encode() + b'[output]\nunits = { length = "" }\n', "units: length must be the name of a unit"),
    (SCENE.replace("n_cells = 12", "n_cells = 10000000").encode(), "more than the 1000000"),
    (SCENE.replace("n_cells = 12", "n_cells = 12\nlloyd = 1000000000").encode(), "lloyd must be <= 1000"),
    (SCENE.encode() + b"save_every = 1e-12\n", "more than this machine's memory"),
    (SCENE.replace("t_end = 0.2", "t_end = 1e12").encode(), "a dopri5 run of duration 1e\\+12 needs about"),
    (SCENE.replace('"periodic_voronoi"', '"hexagonal"\nnx = 100000\nny = 100000').encode(),
     "asks for 10000000000 cells"),
    (SCENE.replace('"periodic_voronoi"', '"voronoi_patch"').encode() + b'gauge = "zpg"\n', "free border"),
    (SCENE.replace('"periodic_voronoi"', '"voronoi_patch"').encode() + b"[border]\nline_tension = nan\n",
     "border.line_tension: line_tension must be a finite number, got nan"),
])
def test_scene_mistakes_are_exit_2_with_one_line(tmp_path, capsys, content, match):
    import re

    (tmp_path / "s.toml").write_bytes(content)
    rc, _, err = run_cli(["run", tmp_path / "s.toml", "--out", tmp_path / "o", "--quiet"], capsys)
    assert rc == 2 and one_line(err) and re.search(match, err), err
    assert not (tmp_path / "o").exists()  # refused before any output


def test_render_with_dpi_zero_is_one_line(good_run, tmp_path, capsys):
    for dpi, match in (("0", "--dpi must be >= 1, got 0"), ("100000", "--dpi must be <= 1200")):
        rc, _, err = run_cli(["render", good_run / "t.nc", "--out", tmp_path / "r", "--dpi", dpi], capsys)
        assert rc == 2 and one_line(err) and match in err
    rc, _, err = run_cli(["render", good_run / "t.nc", "--out", tmp_path / "r", "--fps", "nan", "--gif"], capsys)
    assert rc == 2 and one_line(err) and "--fps must be a positive finite number, got nan" in err
    assert not (tmp_path / "r").exists()


def test_vmcal_demo_with_a_negative_seed_is_refused_before_any_work(tmp_path, capsys):
    from calibration import cli as vmcal

    rc = vmcal.main(["demo", "--out", str(tmp_path / "d"), "--quick", "--no-progress", "--seed", "-100"])
    err = capsys.readouterr().err
    assert rc == 2 and one_line(err) and "--seed must be >= 0, got -100" in err
    assert not (tmp_path / "d").exists()


def test_gauge_symmetry_broken_is_an_input_error():
    from vmenv.physics.gauge import GaugeSymmetryBroken

    assert issubclass(GaugeSymmetryBroken, InputError)
    with pytest.raises(InputError, match="free border"):
        vmenv.integrate(generate.voronoi_patch(12, seed=1), 0.1, gauge="zpg")


def test_the_cli_maps_input_errors_and_disk_errors_to_exit_2_and_anything_else_to_1(capsys):
    import errno

    from vmenv.physics.gauge import GaugeSymmetryBroken

    def raising(exc):
        def f():
            raise exc
        return f

    cases = [(GaugeSymmetryBroken("no symmetry"), 2), (InputError("bad"), 2),
             (OSError(errno.ENOSPC, "No space left on device"), 2), (OSError(errno.EDQUOT, "Disk quota exceeded"), 2),
             (PermissionError(errno.EACCES, "Permission denied", "/x/y"), 2),
             (OSError(errno.EIO, "Input/output error"), 2), (ValueError("internal"), 1), (IndexError("internal"), 1)]
    for exc, code in cases:
        assert cli.guarded("vmenv x", raising(exc)) == code, exc
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and ("internal error" in err) == (code == 1)


# -- 10. raw exceptions from the API ---------------------------------------------------------------
def test_an_array_gauge_attribute_is_an_input_error(good_run, tmp_path):
    def edit(f):
        f.attrs["gauge"] = np.array([1.0, 2.0])

    with pytest.raises(InputError, match="edited.nc: the trajectory's gauge attribute must be"):
        io.load_trajectory(_edited(good_run, tmp_path, edit))


def test_a_damaged_counter_attribute_is_an_input_error(good_run, tmp_path):
    def edit(f):
        f.attrs["n_steps"] = "many"

    with pytest.raises(InputError, match="attribute n_steps must be an integer"):
        io.load_trajectory(_edited(good_run, tmp_path, edit))


def _prior():
    from calibration.params import Prior, RawParams, Uniform

    return Prior(RawParams(np.array([0, 1])), [Uniform(0.5, 2.0), Uniform(0.5, 2.0), Uniform(0.5, 2.0),
                                               Uniform(0.5, 2.0)], coords="native")


def test_abc_smc_with_a_simulator_of_the_wrong_length_names_both_lengths():
    from calibration.abc import abc_rejection, abc_smc

    prior = _prior()

    def simulator(task):
        theta, seed = task
        return np.asarray(theta)  # 4 summaries

    with pytest.raises(InputError, match="the simulator returned 4 summaries for proposal 0, but observed has 3"):
        abc_smc(simulator, prior, [1.0, 1.0, 1.0], n_particles=10, n_generations=1, seed=1, progress=False)
    with pytest.raises(InputError, match="returned 4 summaries"):
        abc_rejection(simulator, prior, [1.0, 1.0, 1.0], n_sims=10, seed=1, progress=False)
    res = abc_smc(simulator, prior, [1.0] * 4, n_particles=10, n_generations=1, seed=1, progress=False, warn=False)
    assert np.all(np.isfinite(res.particles))


@pytest.mark.parametrize("kwargs, match", [
    (dict(n_particles=10**30), "abc_smc: n_particles must be <= 1000000"),
    (dict(alpha=np.nan), "abc_smc: alpha must be a finite number, got nan"),
    (dict(n_generations=-1), "abc_smc: n_generations must be >= 0"),
    (dict(batch=0), "abc_smc: batch must be >= 1"),
    (dict(scale=[1.0, np.nan, 1.0, 1.0]), "abc_smc: scale has a non-finite entry"),
])
def test_abc_smc_arguments_are_named(kwargs, match):
    from calibration.abc import abc_smc

    prior = _prior()
    with pytest.raises(InputError, match=match):
        abc_smc(lambda task: np.asarray(task[0]), prior, [1.0] * 4, seed=1, progress=False, **kwargs)


@pytest.fixture(scope="module")
def dataset_file(tmp_path_factory):
    from calibration import data

    ds = data.synthetic_dataset(**dict(data.QUICK, times=(0.25,)))
    return data.save_dataset(ds, tmp_path_factory.mktemp("ds") / "d.npz")


@pytest.mark.parametrize("edit, match", [
    (lambda z: z.pop("times"), r"missing key\(s\) \['times'\]"),
    (lambda z: z.update(cell_ptr=z["cell_ptr"] + 10**6), "cell_ptr is not a valid pointer"),
    (lambda z: z.update(cell_idx=z["cell_idx"] + 10**6), "cells do not match cell_ptr / cell_idx"),
    (lambda z: z.update(sigma=np.array([1.0, 2.0])), "sigma must be one number"),
])
def test_load_dataset_names_the_file_and_what_is_wrong(dataset_file, tmp_path, edit, match):
    from calibration import data

    z = {k: v for k, v in np.load(dataset_file).items()}
    edit(z)
    np.savez(tmp_path / "bad.npz", **z)
    with pytest.raises(InputError, match=f"bad.npz: .*{match}"):
        data.load_dataset(tmp_path / "bad.npz")
    (tmp_path / "bad.json").write_text("[1, 2]")
    with pytest.raises(InputError, match="bad.json: a JSON data set is an object"):
        data.load_dataset(tmp_path / "bad.json")


@pytest.mark.parametrize("options", [5, "tissue", [("tissue", None)]])
def test_env_reset_options_must_be_a_dict(options):
    gym = pytest.importorskip("gymnasium")
    env = gym.make("vmenv/ShapeTarget-v0", scene={"n_cells": 16})
    with pytest.raises(InputError, match="reset: options must be None or a dict"):
        env.reset(seed=0, options=options)
    with pytest.raises(InputError, match=r"unknown key\(s\) \['x'\]"):
        env.reset(seed=0, options={"x": 1})
    env.reset(seed=0, options={})
    env.close()


@pytest.mark.parametrize("kwargs, match", [
    (dict(action_cost="x"), "action_cost must be a non-negative finite number"),
    (dict(kappa_step=np.nan), "kappa_step must be a positive finite number, got nan"),
    (dict(K_A_bounds=5), "K_A_bounds must be a pair"),
    (dict(target_range=("a", 2)), "target_range must be a finite number"),
    (dict(horizon=2.5), "horizon must be an integer"),
])
def test_env_arguments_are_named(kwargs, match):
    gym = pytest.importorskip("gymnasium")
    with pytest.raises(InputError, match=match):
        gym.make("vmenv/ShapeTarget-v0", scene={"n_cells": 16}, **kwargs)


def test_negative_seeds_of_the_samplers_are_named():
    from calibration import mcmc
    from calibration.abc import abc_smc

    with pytest.raises(InputError, match="run_ensembles: seed must be >= 0, got -1"):
        mcmc.run_ensembles(lambda th: (0.0, 0), np.zeros((1, 8, 2)), 2, seed=-1, progress=False)
    with pytest.raises(InputError, match="abc_smc: seed must be >= 0, got -5"):
        abc_smc(lambda task: np.asarray(task[0]), _prior(), [1.0] * 4, seed=-5, progress=False)


def test_scene_errors_are_input_errors():
    from vmenv.envs.scene import Scene

    for bad in (dict(geometry="torus"), dict(dt=np.nan), dict(K_A="a"), dict(flow="x"), dict(observables="shape"),
                dict(t1="yes")):
        with pytest.raises(InputError, match="Scene"):
            Scene(**bad)


# -- 11. misleading messages -----------------------------------------------------------------------
@pytest.mark.parametrize("box", [(0.0, 4.0), (np.nan, 4.0), (-4.0, 4.0), (4.0,), "4x4"])
def test_a_bad_box_is_reported_as_a_bad_box(box):
    t = generate.periodic_voronoi(12, seed=1, lloyd=1)
    cells = [list(c) for c in t.cells]
    with pytest.raises(InputError, match="box must be"):
        vmenv.Tissue(t.vertices, cells, box=box)


def test_a_nan_line_tension_is_blamed_on_line_tension(tmp_path, capsys):
    with pytest.raises(InputError, match="line_tension must be a finite number, got nan"):
        generate.voronoi_patch(12, seed=1).replace(line_tension=np.nan)
    scene = SCENE.replace('"periodic_voronoi"', '"voronoi_patch"') + '[border]\nkind = "fixed"\nline_tension = nan\n'
    (tmp_path / "s.toml").write_text(scene)
    rc, _, err = run_cli(["run", tmp_path / "s.toml", "--out", tmp_path / "o", "--quiet"], capsys)
    assert rc == 2 and one_line(err) and "border.line_tension" in err and "border.kind" not in err
