"""What a user meets first: fast --help and --version, provenance in the reports, the set-up
script's extras and stamps, the files ParaView and netCDF tools read."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# modules that take seconds to import (or compile): none of them may load for --help
HEAVY = ("numba", "matplotlib", "xarray", "h5py", "h5netcdf", "scipy", "arviz", "emcee", "gymnasium",
         "vmenv.kernels", "vmenv.dynamics", "calibration.demo")


def _loaded_after(main, argv):
    """The HEAVY modules in sys.modules after ``main(argv)`` in a fresh interpreter, and its stdout."""
    code = (f"import sys\nfrom {main} import main\n"
            f"try:\n    main({argv!r})\nexcept SystemExit:\n    pass\n"
            f"print('LOADED', sorted(m for m in {HEAVY!r} if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    out, _, loaded = proc.stdout.rpartition("LOADED ")
    return eval(loaded), out


@pytest.mark.parametrize("main, argv", [
    ("vmenv.cli", ["--help"]), ("vmenv.cli", ["--version"]), ("vmenv.cli", ["run", "--help"]),
    ("vmenv.cli", ["render", "--help"]), ("vmenv.cli", ["demo", "--help"]), ("vmenv.cli", ["degeneracy", "--help"]),
    ("vmenv.cli", ["observables", "--help"]), ("calibration.cli", ["--help"]), ("calibration.cli", ["--version"]),
    ("calibration.cli", ["demo", "--help"]),
])
def test_help_and_version_import_no_heavy_module(main, argv):
    loaded, out = _loaded_after(main, argv)
    assert loaded == [], f"{main} {argv} imported {loaded}"
    assert out.strip()


@pytest.mark.parametrize("main, prog", [("vmenv.cli", "vmenv"), ("calibration.cli", "vmcal")])
def test_version_names_the_package_version(main, prog):
    from vmenv import __version__

    _, out = _loaded_after(main, ["--version"])
    assert out.split()[:2] == [prog, __version__]


def test_every_vmcal_demo_option_has_a_help_string():
    import argparse

    from calibration import cli

    sub = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    undocumented = [a.option_strings for a in sub.choices["demo"]._actions if not a.help]
    assert undocumented == []


# -- provenance ---------------------------------------------------------------------------------

def test_provenance_names_version_commit_machine_and_libraries():
    import numpy as np

    from vmenv import __version__
    from vmenv.data.provenance import provenance

    p = provenance(packages=("emcee",))
    assert p["vmenv_version"] == __version__
    assert p["packages"]["numpy"] == np.__version__ and "numba" in p["packages"] and "emcee" in p["packages"]
    assert p["cpu_count"] >= 1 and p["machine"] and p["python"] == ".".join(map(str, sys.version_info[:3]))
    json.dumps(p)  # a JSON-ready record
    if (ROOT / ".git").exists():  # a checkout (a worktree's .git is a file): the commit is known
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
        assert p["git_commit"] == head and isinstance(p["git_dirty"], bool)


def test_git_commit_is_none_outside_a_checkout(tmp_path, monkeypatch):
    from vmenv.data import provenance

    monkeypatch.setattr(provenance, "_PACKAGE_FILE", tmp_path / "__init__.py")
    (tmp_path / "__init__.py").write_text("")
    assert provenance.git_commit() == {"commit": None, "dirty": None}


def test_git_commit_is_none_when_git_is_missing(monkeypatch):
    from vmenv.data import provenance

    monkeypatch.setenv("PATH", "/nonexistent")
    assert provenance.git_commit() == {"commit": None, "dirty": None}


SCENE = """
[tissue]
generator = "periodic_voronoi"
n_cells = 16

[integrate]
t_end = 0.5
"""


def test_vmenv_demo_summary_and_run_trajectory_record_their_provenance(tmp_path, capsys):
    from vmenv import __version__, cli, io

    assert cli.main(["demo", "--cells", "16", "--t-end", "0.5", "--out", str(tmp_path / "demo")]) == 0
    summary = json.loads((tmp_path / "demo" / "summary.json").read_text())
    assert summary["provenance"]["vmenv_version"] == __version__ and summary["provenance"]["python"]
    (tmp_path / "scene.toml").write_text(SCENE)
    assert cli.main(["run", str(tmp_path / "scene.toml"), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    with io.open_trajectory(tmp_path / "run" / "trajectory.nc") as ds:
        attrs = dict(ds.attrs)
    assert attrs["vmenv_version"] == __version__
    assert attrs["provenance_numba_version"] and attrs["provenance_machine"] and attrs["provenance_cpu_count"] >= 1
    assert "provenance_git_commit" in attrs and "provenance_created" in attrs


# -- netCDF units ---------------------------------------------------------------------------------

def _unit_attributes(path):
    import h5netcdf

    with h5netcdf.File(path, "r") as f:
        return {name: v.attrs["units"] for name, v in f.variables.items() if "units" in v.attrs}


def _driven_patch_run(tmp_path, units):
    import numpy as np

    from vmenv import generate, integrate, io

    t = generate.voronoi_patch(12, seed=3, lloyd=2)
    b = t.border_vertices
    t = t.replace(border="driven", border_velocity=np.tile([0.01, 0.0], (b.size, 1)),
                  line_tension=0.1)
    traj = integrate(t, 0.2, save_every=0.1, gauge="zpg")
    return io.save_trajectory(tmp_path / "run.nc", traj, initial=t, units=units)


def test_every_units_attribute_is_dimensionless_1_in_model_units(tmp_path):
    import h5netcdf

    path = _driven_patch_run(tmp_path, None)
    units = _unit_attributes(path)
    assert {"time", "vertices", "mean_pressure", "target_area", "K_A", "A0", "K_L", "L0", "line_tension",
            "border_velocity"} <= set(units)
    assert set(units.values()) == {"1"}
    with h5netcdf.File(path, "r") as f:  # the model units' dimensions are in the long name
        assert "energy / length^4" in f.variables["K_A"].attrs["long_name"]


def test_named_units_compose_into_udunits_strings_of_those_units_only(tmp_path):
    import re

    named = {"length": "um", "time": "min", "energy": "nN um"}
    units = _unit_attributes(_driven_patch_run(tmp_path, named))
    assert units["K_A"] == "(nN um)/um^4" and units["border_velocity"] == "um/min" and units["A0"] == "um^2"
    for name, unit in units.items():  # a product of the named units' symbols with integer powers
        assert set(re.findall(r"[A-Za-z_]+", unit)) <= {"um", "min", "nN"}, (name, unit)
        assert re.fullmatch(r"[A-Za-z_ ()/^\-0-9]+", unit), (name, unit)


# -- VTP connectivity ------------------------------------------------------------------------------

def _edges(polygons):
    from collections import Counter

    return Counter(tuple(sorted((int(a), int(b)))) for p in polygons for a, b in zip(p, list(p[1:]) + [p[0]]))


@pytest.mark.parametrize("kind", ["periodic", "patch"])
def test_vtp_cells_share_their_vertices_points(tmp_path, kind):
    import numpy as np

    from vmenv import generate, io, observables as obs

    t = generate.periodic_voronoi(30, seed=4, lloyd=2) if kind == "periodic" else generate.voronoi_patch(30, seed=4)
    pts, polygons, _ = io.read_vtp(io.write_vtp(tmp_path / "t.vtp", t))
    assert len(np.unique(pts, axis=0)) == len(pts)  # no point twice
    areas = [io.polygon_area(pts[p]) for p in polygons]
    assert np.allclose(areas, obs.areas(t), rtol=1e-12, atol=1e-12)  # each cell drawn whole
    edges = _edges(polygons)
    assert max(edges.values()) <= 2
    shared = sum(1 for n in edges.values() if n == 2)
    if kind == "patch":  # one point per vertex; every inner edge between two cells
        assert len(pts) == t.n_vertices and shared == len(edges) - t.border_segments.shape[0]
    else:  # cells across the box edge use other images: most edges are still shared
        assert t.n_vertices <= len(pts) < sum(len(p) for p in polygons) and shared > 0.5 * len(edges)


# -- the scene schema ----------------------------------------------------------------------------

def test_schema_lists_every_integration_method_the_engine_accepts():
    from vmenv.cli import run as cli_run
    from vmenv.dynamics.integrate import METHODS

    line = next(ln for ln in cli_run.schema_text().splitlines() if ln.split()[:1] == ["method"])
    assert all(f'"{m}"' in line for m in METHODS)


@pytest.mark.parametrize("method, needs_dt", [("euler", True), ("rk4", True), ("rosenbrock", False),
                                              ("bdf", False), ("rkc", False), ("dopri5", False)])
def test_only_the_fixed_step_methods_need_dt(tmp_path, method, needs_dt):
    from vmenv.cli import UserError, run as cli_run

    (tmp_path / "s.toml").write_text(SCENE + f'method = "{method}"\n')
    scene = cli_run.Scene(tmp_path / "s.toml")
    if needs_dt:
        with pytest.raises(UserError, match="needs integrate.dt"):
            cli_run.integrate_options(scene)
    else:
        assert cli_run.integrate_options(scene)["method"] == method


# -- figures ---------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def typed():
    import numpy as np

    from vmenv import generate

    t = generate.periodic_voronoi(20, seed=5, lloyd=2)
    return t.replace(cell_types=generate.assign_types(20, 2, seed=5), K_A=np.linspace(1, 2, 20))


def test_draw_names_the_colourbar_and_the_cell_types(typed):
    from matplotlib.figure import Figure

    from vmenv.data import render

    fig = Figure()
    ax = render.draw(typed, typed.K_A, ax=fig.add_subplot(), label="K_A [model units]")
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["type 0", "type 1"]
    (cbar,) = [a for a in fig.axes if a is not ax]
    assert cbar.get_ylabel() == "K_A [model units]"
    ax = render.draw(typed, ax=Figure().add_subplot(), types="colour")
    assert len(ax.get_legend().get_texts()) == 2 and len(ax.figure.axes) == 1  # a legend, no colourbar


def test_render_colourbar_label_has_the_runs_units_or_the_model_dimensions():
    from vmenv.cli.render import colourbar_label

    named = {"units_length": "um", "units_time": "min", "units_energy": "nN um"}
    assert colourbar_label("relative_pressure", named).endswith("[(nN um)/um^2]")
    assert colourbar_label("area", {"units_length": "model length unit"}).endswith("[model units: length^2]")
    assert colourbar_label("shape_index", named).endswith("(dimensionless)")


def test_demo_panels_share_one_colour_scale_and_one_colourbar(typed):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from vmenv.cli import demo
    from vmenv.data import render

    dp0, dp = np.linspace(-3, 3, 20), np.linspace(-0.1, 0.1, 20)
    fig = demo._figure(plt, render, typed, typed, dp0, dp, 5.0)
    panels = fig.axes[:2]
    assert [ax.collections[0].get_clim() for ax in panels] == [(-3.0, 3.0), (-3.0, 3.0)]
    assert len(fig.axes) == 4 and fig.axes[2].get_legend() is not None  # three panels and one colourbar
    plt.close(fig)


def test_render_reports_progress_on_stderr_unless_quiet(tmp_path, capsys):
    from vmenv import cli

    (tmp_path / "scene.toml").write_text(SCENE.replace("t_end = 0.5", "t_end = 0.5\nsave_every = 0.25"))
    assert cli.main(["run", str(tmp_path / "scene.toml"), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    capsys.readouterr()
    nc = str(tmp_path / "run" / "trajectory.nc")
    assert cli.main(["render", nc, "--out", str(tmp_path / "a")]) == 0
    out, err = capsys.readouterr()
    assert "rendering" in err and "frame" in err and out.strip().startswith("vmenv render: wrote 3 frames")
    assert cli.main(["render", nc, "--out", str(tmp_path / "b"), "--quiet"]) == 0
    out, err = capsys.readouterr()
    assert err == "" and out.count("\n") == 1


def test_run_shows_the_relaxation_with_its_max_force_unless_quiet(tmp_path, capsys):
    from vmenv import cli

    (tmp_path / "scene.toml").write_text(SCENE + "\n[relax]\nftol = 1e-6\n")
    assert cli.main(["run", str(tmp_path / "scene.toml"), "--out", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err
    assert "relax: " in err and "max |F| = " in err and "iterations" in err
    assert cli.main(["run", str(tmp_path / "scene.toml"), "--out", str(tmp_path / "b"), "--quiet"]) == 0
    assert "relax" not in capsys.readouterr().err


# -- the compile notice ----------------------------------------------------------------------------

def _stderr_of(code, tmp_path, **env):
    import os

    environ = {k: v for k, v in os.environ.items() if k != "VMENV_QUIET"}
    environ.update(env)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=tmp_path,
                          env=environ)
    assert proc.returncode == 0, proc.stderr
    return proc.stderr


def test_a_cold_kernel_cache_is_announced_once_on_stderr(tmp_path):
    from vmenv.kernels.cache import MESSAGE

    cold = {"NUMBA_CACHE_DIR": str(tmp_path / "empty-cache")}
    err = _stderr_of("import vmenv.kernels.stepper, vmenv.envs.step_kernel", tmp_path, **cold)
    assert err.splitlines() == [MESSAGE]
    assert _stderr_of("import vmenv.kernels.stepper", tmp_path, VMENV_QUIET="1", **cold) == ""


def test_is_cold_follows_numbas_cache(tmp_path):
    """A kernel is cold until a process compiled it into the cache, warm in the next process."""
    (tmp_path / "tiny_kernel.py").write_text("from numba import njit\n\n\n@njit(cache=True)\ndef f(x):\n"
                                             "    return x + 1\n")
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "cache"), "PYTHONPATH": str(tmp_path)}
    code = ("import sys\nimport tiny_kernel\nfrom vmenv.kernels.cache import is_cold\n"
            "print(is_cold(tiny_kernel.f), file=sys.stderr)\n")
    assert _stderr_of(code + "tiny_kernel.f(1)\n", tmp_path, **env).strip() == "True"
    assert _stderr_of(code, tmp_path, **env).strip() == "False"
