"""Every `vmenv` subcommand end to end on a tiny input, and user errors as one line (exit 2)."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vmenv import cli, io

SCENE = """\
[tissue]
generator = "periodic_voronoi"
n_cells = 16
seed = 2

[types]
n_types = 2
fractions = [0.75, 0.25]

[parameters]
K_A = [1.0, 3.0]
A0 = [1.1, 0.8]
p0 = 3.6

[integrate]
t_end = 1.0
save_every = 0.25
gauge = "zpg"
"""


def run_cli(argv, capsys):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def scene_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    (d / "scene.toml").write_text(SCENE)
    rc = cli.main(["run", str(d / "scene.toml"), "--out", str(d / "out"), "--quiet"])
    assert rc == 0
    return d


def test_run_writes_a_trajectory_with_the_scene(scene_run):
    traj = io.load_trajectory(scene_run / "out" / "trajectory.nc")
    np.testing.assert_allclose(traj.times, [0, 0.25, 0.5, 0.75, 1.0])
    final = io.load_tissue(scene_run / "out" / "final.npz")
    assert np.array_equal(final.vertices, traj.vertices[-1])
    assert set(np.unique(final.K_A)) == {1.0, 3.0}
    # p0 = 3.6 applies to the initial A0 of each type
    with io.open_trajectory(scene_run / "out" / "trajectory.nc") as ds:
        np.testing.assert_allclose(ds["L0"].values, 3.6 * np.sqrt(ds["A0"].values))
        assert ds.attrs["gauge"] == "zpg" and "K_A = [1.0, 3.0]" in ds.attrs["scene"]
    assert abs(np.mean(-final.K_A * (final.areas() - final.A0))) < 1e-12  # the ZPG


def test_observables_prints_both_gauges(scene_run, capsys):
    rc, out, _ = run_cli(["observables", scene_run / "out" / "trajectory.nc", "--frame", "0", "--json"], capsys)
    assert rc == 0
    rows = json.loads(out)
    t = io.load_tissue(scene_run / "out" / "trajectory.nc", frame=0)
    assert rows["shape_index"]["raw"]["value"] == pytest.approx(rows["shape_index"]["zpg"]["value"])
    assert rows["pressure"]["zpg"]["mean"] == pytest.approx(0.0, abs=1e-12)
    assert rows["pressure"]["raw"]["mean"] == pytest.approx(float(np.mean(-t.K_A * (t.areas() - t.A0))))
    rc, out, _ = run_cli(["observables", scene_run / "out" / "final.npz"], capsys)
    assert rc == 0 and "relative_pressure" in out and "ZPG" in out


def test_observables_raw_differs_from_zpg_off_gauge(tmp_path, capsys):
    from vmenv import gauge, generate

    t = gauge.transform(generate.periodic_voronoi(16, seed=1, lloyd=1), 0.7)
    io.save_tissue(tmp_path / "t.npz", t)
    rc, out, _ = run_cli(["observables", tmp_path / "t.npz", "--json"], capsys)
    rows = json.loads(out)
    assert rows["pressure"]["raw"]["mean"] == pytest.approx(float(np.mean(-t.K_A * (t.areas() - t.A0))))
    assert abs(rows["pressure"]["raw"]["mean"] - rows["pressure"]["zpg"]["mean"]) > 0.5


def test_render_writes_frames_and_a_gif(scene_run, capsys):
    out = scene_run / "frames"
    rc, msg, _ = run_cli(["render", scene_run / "out" / "trajectory.nc", "--out", out, "--every", "2", "--gif",
                          "--dpi", "40"], capsys)
    assert rc == 0
    assert sorted(p.name for p in out.glob("*.png")) == ["frame_00000.png", "frame_00002.png", "frame_00004.png"]
    from PIL import Image

    with Image.open(out / "animation.gif") as gif:
        assert gif.n_frames == 3


def test_demo_runs(tmp_path, capsys):
    rc, out, _ = run_cli(["demo", "--cells", "20", "--t-end", "1", "--out", tmp_path / "demo"], capsys)
    assert rc == 0 and (tmp_path / "demo" / "tissue.png").exists()
    assert json.loads((tmp_path / "demo" / "summary.json").read_text())["n_cells"] == 20


@pytest.mark.parametrize("edit, key, pattern", [
    (("t_end = 1.0", 't_end = "ten"'), "t_end", r"integrate.t_end: must be a number, got 'ten'"),
    (("p0 = 3.6", "q0 = 3.6"), "q0", r"parameters.q0: unknown key"),
    (("K_A = [1.0, 3.0]", "K_A = [1.0, 3.0, 2.0]"), "K_A", r"parameters.K_A: needs 2 numbers"),
    (("K_A = [1.0, 3.0]", "K_A = [-1.0, 3.0]"), "K_A", r"parameters.K_A: parameter K_A of cell \d+ is -1"),
    (('gauge = "zpg"', 'gauge = "zpq"'), "gauge", r'integrate.gauge: must be "raw", "zpg" or a gauge pressure'),
    (('generator = "periodic_voronoi"', 'generator = "file"\nfile = "nope.npz"'), "file",
     r"tissue.file: .*no such file"),
])
def test_run_errors_name_key_and_line(tmp_path, capsys, edit, key, pattern):
    text = SCENE.replace(*edit)
    line = next(n for n, s in enumerate(text.splitlines(), 1) if s.startswith(key + " ="))
    (tmp_path / "s.toml").write_text(text)
    rc, out, err = run_cli(["run", tmp_path / "s.toml", "--out", tmp_path / "o", "--quiet"], capsys)
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert re.search(rf"s.toml: line {line}: {pattern}", err), err


def test_invalid_toml_names_the_line(tmp_path, capsys):
    (tmp_path / "s.toml").write_text(SCENE.replace("n_cells = 16", "n_cells = 16\nn_cells = 17"))
    rc, _, err = run_cli(["run", tmp_path / "s.toml", "--quiet"], capsys)
    assert rc == 2 and re.search(r"invalid TOML: .*line 4", err) and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("argv", [
    ["observables", "missing.npz"],
    ["render", "missing.nc"],
    ["run", "missing.toml"],
    ["demo", "--cells", "3"],
])
def test_missing_inputs_exit_2_with_one_line(tmp_path, capsys, argv):
    rc, _, err = run_cli(argv, capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "error" in err


def test_not_a_trajectory_is_one_line_from_a_fresh_process(tmp_path):
    (tmp_path / "x.nc").write_text("hello")
    proc = subprocess.run([sys.executable, "-m", "vmenv", "render", str(tmp_path / "x.nc")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [proc.stderr.strip()] and "not a readable netCDF" in proc.stderr


@pytest.mark.parametrize("name", sorted(cli.SUBCOMMANDS))
def test_every_subcommand_is_registered_with_help(name, capsys):
    """Registration works for every subcommand (end-to-end runs: the tests above, and
    tests/test_degeneracy.py for `vmenv degeneracy`)."""
    with pytest.raises(SystemExit) as exc:
        cli.main([name, "--help"])
    assert exc.value.code == 0 and name in capsys.readouterr().out


def test_help_schema_prints_every_table_and_key_without_a_scene(capsys):
    from vmenv.cli import run as cli_run

    with pytest.raises(SystemExit) as exc:
        cli.main(["run", "--help-schema"])
    out = capsys.readouterr().out
    assert exc.value.code == 0
    for table, (_, keys) in cli_run.TABLES.items():
        assert f"[{table}]" in out
        for key in keys:
            assert re.search(rf"^  {key} ", out, re.MULTILINE), key
    assert re.search(r"t_end .* required", out) and '"dopri5"' in out
    assert cli_run.SCHEMA["integrate"]["t1"] is bool  # the checking table comes from the same one
    with pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    assert "--help-schema" in capsys.readouterr().out


def test_schema_defaults_are_the_engines():
    """Defaults the scene table states for integrate/relax keys are those of the functions."""
    import inspect

    from vmenv.cli import run as cli_run
    from vmenv import integrate, relax

    for table, fn, keys in (("integrate", integrate, ("method", "rtol", "atol", "t1")), ("relax", relax, ("ftol",))):
        sig = inspect.signature(fn).parameters
        for key in keys:
            assert sig[key].default == cli_run.TABLES[table][1][key][1], (table, key)


def test_t_end_option_overrides_the_scene(tmp_path, capsys):
    (tmp_path / "s.toml").write_text(SCENE)
    rc, _, _ = run_cli(["run", tmp_path / "s.toml", "--out", tmp_path / "o", "--quiet", "--t-end", "0.5"], capsys)
    assert rc == 0
    np.testing.assert_allclose(io.load_trajectory(tmp_path / "o" / "trajectory.nc").times, [0, 0.25, 0.5])
    rc, _, err = run_cli(["run", tmp_path / "s.toml", "--out", tmp_path / "o", "--t-end", "-1"], capsys)
    assert rc == 2 and "--t-end" in err


SCENES = sorted((Path(__file__).resolve().parents[1] / "examples" / "scenes").glob("*.toml"))


def test_example_scenes_are_shipped():
    assert len(SCENES) >= 2


@pytest.mark.parametrize("scene", SCENES, ids=[p.stem for p in SCENES])
def test_example_scene_runs_and_its_frames_change(scene, tmp_path):
    """Each shipped scene runs from a fresh process (a short t_end) and moves visibly: some
    vertex travels more than 0.05 cell lengths between the first and the last frame."""
    proc = subprocess.run([sys.executable, "-m", "vmenv", "run", str(scene), "--out", str(tmp_path), "--quiet",
                           "--t-end", "3"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    traj = io.load_trajectory(tmp_path / "trajectory.nc")
    first = io.load_tissue(tmp_path / "trajectory.nc", frame=0)
    assert traj.times[-1] == pytest.approx(3.0) and len(traj.times) >= 3
    d = np.asarray(traj.vertices[-1]) - np.asarray(traj.vertices[0])
    if first.box is not None:
        box = np.asarray(first.box, dtype=float)
        d -= box * np.round(d / box)  # nearest periodic image
    # rows of vertices freed by topological events (border corner merges, T2s) are NaN
    assert np.nanmax(np.linalg.norm(d, axis=1)) > 0.05 * np.sqrt(np.mean(first.areas()))


@pytest.mark.parametrize("argv, code", [
    (["observables", "{t}", "--json"], cli.EXIT_BROKEN_PIPE),
    (["observables", "{t}"], cli.EXIT_BROKEN_PIPE),
    (["run", "--help-schema"], cli.EXIT_BROKEN_PIPE),
    (["--help"], 0),  # argparse ignores a failed write of its help text
])
def test_a_reader_that_stops_early_ends_the_command_quietly(tmp_path, argv, code):
    """`vmenv ... | head`: the pipe closes before the command writes; no BrokenPipeError,
    exit code 141 as for a program killed by SIGPIPE."""
    from vmenv import generate

    io.save_tissue(tmp_path / "t.npz", generate.periodic_voronoi(16, seed=1, lloyd=1))
    proc = subprocess.Popen([sys.executable, "-m", "vmenv"] + [a.format(t=tmp_path / "t.npz") for a in argv],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader is gone before anything is written
    err = proc.stderr.read().decode()
    rc = proc.wait(timeout=120)
    assert "Traceback" not in err and "BrokenPipe" not in err and "Exception ignored" not in err, err
    assert rc == code
