"""The examples of issue 17 ("Hostile input: nothing hangs, nothing is lost, every error names
its cause") in this branch's scope, each reproduced: a clean, named error or the right result."""

import os
import warnings
from pathlib import Path

import numpy as np
import pytest

from conftest import edited_netcdf
import vmenv
from vmenv import cli, gauge, generate, io, segmentation, validate
from vmenv.errors import InputError, PrecisionWarning

SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


def run_cli(argv, capsys):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def one_line(err):
    return len(err.strip().splitlines()) == 1 and "Traceback" not in err


# -- validators -------------------------------------------------------------------------------
def test_validators_name_the_function_the_argument_and_the_value():
    with pytest.raises(InputError, match=r"^integrate: dt must be a positive finite number, got 0$"):
        validate.positive("dt", 0, where="integrate")
    with pytest.raises(InputError, match="n must be an integer, got True"):
        validate.integer("n", True)
    with pytest.raises(InputError, match="rtol = 1e-16 is below what float64 can honour"):
        validate.tolerance("rtol", 1e-16)
    with pytest.raises(InputError, match="x must be a finite number, got 'a'"):
        validate.finite("x", "a")
    with pytest.raises(InputError, match=r"K_A A0\^2 of cell 1 is 1e\+200"):
        validate.scale("K_A A0^2", [1.0, 1e200], detail="of cell {i}")
    assert validate.in_range("p", 0.5, 0, 1) == 0.5 and isinstance(validate.positive("dt", np.float32(2)), float)


# -- generators, tissues, gauge -------------------------------------------------------------------
def test_periodic_voronoi_huge_mean_area_is_a_named_error_not_a_qhull_error():
    for make in (generate.periodic_voronoi, generate.voronoi_patch):
        with pytest.raises(InputError, match="mean_area must be in"):
            make(20, mean_area=1e300)


@pytest.mark.parametrize("fractions", [[1e308, 1e308, 1e308], [1e-300, 1.0], [5e-324, 1.0], [1e300, 1e300]])
def test_assign_types_extreme_fractions_give_every_cell_a_type(fractions):
    types = generate.assign_types(10, len(fractions), seed=0, fractions=fractions)
    assert types.shape == (10,)


def test_tissue_with_an_overflowing_energy_scale_is_refused():
    """K_A = 1e300 with A0 = 2 hung integrate at time 0; the tissue is now refused by name."""
    with pytest.raises(InputError, match=r"energy scale K_A A0\^2 of cell 0 is 4e\+300"):
        vmenv.Tissue(SQUARE, [[0, 1, 2, 3]], K_A=1e300, A0=2)
    with pytest.raises(InputError, match=r"K_A A\^2 of cell 0"):
        vmenv.Tissue(SQUARE * 1e60, [[0, 1, 2, 3]], A0=1.0)


def test_gauge_transform_refuses_a_shift_lost_in_round_off():
    t = generate.periodic_voronoi(20, seed=1, lloyd=1)
    with pytest.raises(InputError, match="dP = 1e\\+16 .* digits"):
        gauge.transform(t, 1e16)
    with pytest.warns(PrecisionWarning, match="keep only ~9 digits"):
        gauge.transform(t, 1e7)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gauge.transform(t, 3.0)  # an ordinary shift: silent


def test_rasterize_with_a_nan_pixel_size_is_refused():
    t = generate.periodic_voronoi(12, seed=1, lloyd=1)
    with pytest.raises(InputError, match="pixel_size must be a positive finite number, got nan"):
        segmentation.rasterize(t, (10, 10), pixel_size=np.nan)
    with pytest.raises(InputError, match="pixels, more than"):
        segmentation.rasterize(t, (10**6, 10**6))


def test_mask_labels_near_2_to_the_40_build_a_tissue_and_keep_their_labels():
    big = 2**40
    m = np.full((24, 24), big, dtype=np.int64)
    m[:, 8:16] = big + 7
    m[:, 16:] = big + 3
    t, labels = segmentation.from_mask(m, return_labels=True)
    assert t.n_cells == 3 and labels.tolist() == [big, big + 3, big + 7]
    m[0, 0] = big + 3  # a piece of label big+3 cut off: the message names the mask's own label
    with pytest.raises(InputError, match=f"label {big + 3} is split"):
        segmentation.from_mask(m)


# -- integrate / relax options --------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, match", [
    (dict(dt=0), "integrate: dt must be a positive finite number, got 0"),
    (dict(dt=float("nan")), "integrate: dt must be a positive finite number, got nan"),
    (dict(rtol=1e-20), "integrate: rtol = 1e-20 is below what float64 can honour"),
    (dict(max_steps=2.5), "integrate: max_steps must be an integer"),
    (dict(atol=-1.0), "integrate: atol must be a non-negative finite number"),
])
def test_integrate_refuses_bad_options_at_once(kwargs, match):
    t = generate.hexagonal(4, 4)
    with pytest.raises(InputError, match=match):
        vmenv.integrate(t, 1.0, **kwargs)


def test_integrate_t_end_nan_and_relax_max_iter_are_named():
    t = generate.hexagonal(4, 4)
    with pytest.raises(InputError, match="integrate: t_end must be a finite number, got nan"):
        vmenv.integrate(t, float("nan"))
    with pytest.raises(InputError, match="relax: max_iter must be >= 1, got 0"):
        vmenv.relax(t, max_iter=0)
    with pytest.raises(InputError, match="relax: ftol must be a positive finite number"):
        vmenv.relax(t, ftol=float("inf"))


# -- readers ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("good")
    t = generate.periodic_voronoi(12, seed=1, lloyd=1)
    traj = vmenv.integrate(t, 1.0, save_every=0.25)
    io.save_trajectory(d / "t.nc", traj)
    io.save_tissue(d / "t.npz", t)
    return d


@pytest.mark.parametrize("cut", [0, 10, 200, -20])
def test_truncated_or_empty_npz_is_a_value_error_naming_the_file(good_run, tmp_path, cut):
    data = (good_run / "t.npz").read_bytes()
    bad = tmp_path / "bad.npz"
    bad.write_bytes(data[:cut] if cut >= 0 else data[:cut])
    with pytest.raises(InputError, match="bad.npz: not a readable .npz tissue file"):
        io.load_tissue(bad)


def _edited_copy(good_run, tmp_path, edit):
    return edited_netcdf(good_run / "t.nc", tmp_path, edit)


def _nan_middle(f):
    f["vertices"][2, 3, 0] = np.nan


def _decreasing(f):
    f["time"][3] = 0.1


def _bad_index(f):
    f["cell_vertices"][0, 5] = 10**6


def _no_border(f):
    del f.attrs["border"]


@pytest.mark.parametrize("edit, match", [
    (_nan_middle, "vertex 3 of frame 2 is not finite"),
    (_decreasing, "times must increase, but frame 3 is at 0.1"),
    (_bad_index, "topology 0: cell_vertices entry 5 is vertex 1000000"),
    (_no_border, "the trajectory has no attribute 'border'"),
])
def test_load_trajectory_refuses_bad_values_naming_file_and_field(good_run, tmp_path, edit, match):
    p = _edited_copy(good_run, tmp_path, edit)
    with pytest.raises(InputError, match=f"edited.nc: .*{match}"):
        io.load_trajectory(p)


def test_read_vtp_refuses_broken_files(tmp_path):
    t = generate.hexagonal(4, 4)
    p = io.write_vtp(tmp_path / "t.vtp", t)
    text = p.read_text()
    for broken, match in ((text[: len(text) // 2], "not an XML file"),
                          (text.replace('Name="offsets" format="ascii">', 'Name="offsets" format="ascii">x '),
                           "DataArray 'offsets' holds a non-number")):
        (tmp_path / "b.vtp").write_text(broken)
        with pytest.raises(InputError, match=match):
            io.read_vtp(tmp_path / "b.vtp")


# -- CLI --------------------------------------------------------------------------------------
SCENE = """\
[tissue]
generator = "periodic_voronoi"
n_cells = 12
seed = 2

[integrate]
t_end = 0.5
save_every = 0.25
"""


def test_run_over_an_earlier_run_is_refused_and_overwrite_swaps_whole(tmp_path, capsys):
    (tmp_path / "s.toml").write_text(SCENE)
    out = tmp_path / "out"
    assert run_cli(["run", tmp_path / "s.toml", "--out", out, "--quiet"], capsys)[0] == 0
    good = io.load_trajectory(out / "trajectory.nc")
    # a failing run (a step too large for euler) into the same folder: refused, nothing touched
    (tmp_path / "bad.toml").write_text(SCENE.replace("t_end = 0.5", 't_end = 50.0\nmethod = "euler"\ndt = 40.0'))
    rc, _, err = run_cli(["run", tmp_path / "bad.toml", "--out", out, "--quiet"], capsys)
    assert rc == 2 and one_line(err) and "not empty" in err and "--overwrite" in err
    assert np.array_equal(io.load_trajectory(out / "trajectory.nc").vertices, good.vertices)
    # with --overwrite the failed run goes beside the good output, whole, and the message says where
    rc, _, err = run_cli(["run", tmp_path / "bad.toml", "--out", out, "--quiet", "--overwrite"], capsys)
    assert rc == 2 and one_line(err) and "the run failed" in err and "out.failed" in err
    assert np.array_equal(io.load_trajectory(out / "trajectory.nc").vertices, good.vertices)
    failed = tmp_path / "out.failed"
    assert not (failed / "final.npz").exists()
    with io.open_trajectory(failed / "trajectory.nc") as ds:
        assert ds.attrs["complete"] == 0
    # no temporary folder left
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml", "out", "out.failed", "s.toml"]
    # and a good run with --overwrite replaces it again
    assert run_cli(["run", tmp_path / "s.toml", "--out", out, "--quiet", "--overwrite"], capsys)[0] == 0
    assert (out / "final.npz").exists()


def test_out_naming_a_file_is_one_line(tmp_path, capsys):
    (tmp_path / "s.toml").write_text(SCENE)
    (tmp_path / "f").write_text("x")
    rc, _, err = run_cli(["run", tmp_path / "s.toml", "--out", tmp_path / "f", "--quiet"], capsys)
    assert rc == 2 and one_line(err) and "is a file, not a folder" in err
    rc, _, err = run_cli(["run", tmp_path / "s.toml", "--out", tmp_path / "f" / "sub", "--quiet"], capsys)
    assert rc == 2 and one_line(err)


def _unwritable_folder(tmp_path):
    """A folder this process cannot create files in: a read-only one, or for root (who
    writes into those) a kernel file system that refuses new entries."""
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        return ro
    return Path("/sys")


def test_out_in_a_read_only_folder_is_one_line(tmp_path, capsys):
    (tmp_path / "s.toml").write_text(SCENE)
    ro = _unwritable_folder(tmp_path)
    try:
        rc, _, err = run_cli(["run", tmp_path / "s.toml", "--out", ro / "vmenv-test-out", "--quiet"], capsys)
    finally:
        if ro != Path("/sys"):
            ro.chmod(0o755)
    assert rc == 2 and one_line(err) and "vmenv-test-out" in err


def test_failing_relax_in_a_scene_is_one_line(tmp_path, capsys):
    (tmp_path / "s.toml").write_text(SCENE + "\n[relax]\nftol = 1e-12\nmax_iter = 3\n")
    rc, _, err = run_cli(["run", tmp_path / "s.toml", "--out", tmp_path / "o", "--quiet"], capsys)
    assert rc == 2 and one_line(err) and "[relax]" in err and "did not converge" in err
    assert not (tmp_path / "o").exists()  # refused before any output


def test_files_without_border_or_truncated_are_one_line(good_run, tmp_path, capsys):
    p = _edited_copy(good_run, tmp_path, _no_border)
    rc, _, err = run_cli(["render", p, "--out", tmp_path / "r"], capsys)
    assert rc == 2 and one_line(err) and "no attribute 'border'" in err
    (tmp_path / "cut.npz").write_bytes((good_run / "t.npz").read_bytes()[:100])
    rc, _, err = run_cli(["observables", tmp_path / "cut.npz"], capsys)
    assert rc == 2 and one_line(err) and "cut.npz" in err


def test_a_bug_is_one_line_with_a_report_hint_and_exit_1(monkeypatch, capsys):
    from vmenv.cli import observables

    def broken(args):
        raise ValueError("an internal ValueError is not a user error")

    monkeypatch.setattr(observables, "run", broken)
    monkeypatch.delenv("VMENV_DEBUG", raising=False)
    rc, _, err = run_cli(["observables", "x.npz"], capsys)
    assert rc == 1 and one_line(err) and "internal error: ValueError" in err and "report" in err
    monkeypatch.setenv("VMENV_DEBUG", "1")
    rc, _, err = run_cli(["observables", "x.npz"], capsys)
    assert rc == 1 and "Traceback" in err


def test_periodic_voronoi_denormal_aspect_is_named():
    """Found by the fuzz test: aspect=5e-324 made the box inf x 0 and Qhull saw NaN points."""
    with pytest.raises(InputError, match=r"periodic_voronoi: aspect must be in \[1e-06, 1e\+06\]"):
        generate.periodic_voronoi(3, aspect=5e-324)


def test_relax_short_of_ftol_warns_with_its_reason():
    t = generate.periodic_voronoi(30, seed=3, lloyd=2)
    with pytest.warns(vmenv.ConvergenceWarning, match="max_iter"):
        r = vmenv.relax(t, ftol=1e-10, max_iter=5)
    assert not r.converged and "max_iter" in r.reason
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert not vmenv.relax(t, ftol=1e-10, max_iter=5, warn=False).converged  # the caller reads it


def test_vmcal_demo_refuses_a_non_empty_out_unless_overwrite(tmp_path, capsys):
    from calibration import cli as vmcal

    out = tmp_path / "d"
    out.mkdir()
    (out / "report.json").write_text("{}")
    rc = vmcal.main(["demo", "--out", str(out), "--quick", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "--overwrite" in err and (out / "report.json").read_text() == "{}"


@pytest.mark.parametrize("compiled", [True, False])
def test_a_run_whose_steps_no_longer_advance_time_stops_early(compiled, monkeypatch):
    """K_A = 1e90 on one square: dopri5's stable step is ~1e-91, so the run would crawl to
    max_steps (1e7 steps, t ~ 1e-84). It is refused before the first step (its stable step is
    known); and without that check both loops stop at the first accepted step too short to
    advance the time, naming the stiff methods, with the state still valid."""
    from vmenv.dynamics import integrate as integrate_module

    sq = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    t = vmenv.Tissue(sq, [[0, 1, 2, 3]], K_A=1e90, A0=2.0)
    with pytest.raises(InputError, match="stable step is about .*rosenbrock"):
        vmenv.integrate(t, 1.0, compiled=compiled)
    monkeypatch.setattr(integrate_module, "BUDGET_MARGIN", float("inf"))  # the step loops' own guard
    with pytest.raises(vmenv.SimulationError, match="rosenbrock") as err:
        vmenv.integrate(t, 1.0, compiled=compiled)
    assert err.value.step < 1000
    assert np.all(np.isfinite(err.value.last_valid.vertices))


def test_an_env_scene_with_an_overflowing_stiffness_is_refused_at_once():
    gym = pytest.importorskip("gymnasium")
    with pytest.raises(InputError, match="K_L"):
        gym.make("vmenv/ShapeTarget-v0", scene={"K_L": 1e300}).reset(seed=0)


@pytest.mark.parametrize("geometry", ["fixed", "free"])
def test_matching_resets_and_steps_on_finite_scenes(geometry):
    """Matching-v0 on a fixed or free scene failed reset for some seeds, then step raised TypeError."""
    gym = pytest.importorskip("gymnasium")
    env = gym.make("vmenv/Matching-v0", scene={"geometry": geometry})
    for seed in range(4):
        obs, _ = env.reset(seed=seed)
        assert env.observation_space.contains(obs)
        for _ in range(2):
            obs, reward, _, _, _ = env.step(env.action_space.sample())
            assert np.isfinite(reward) and env.observation_space.contains(obs)
