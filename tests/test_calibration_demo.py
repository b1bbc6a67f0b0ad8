"""The demonstration on a small budget (`vmcal demo --quick`): with gauge fixing R-hat < 1.01
over 4 ensembles and the truth inside the 95% intervals; without it, the ridge (>= 20x) and
its collapse (>= 20x); figures, tables, netCDF and report.json written; the notebook runs on
the saved run; stderr holds no warning blocks, only one summary line per run, and report.json
is strict JSON recording the forward-model failures.  The full demo is checked under the
`slow` marker."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from calibration import cli


def _strict(constant):
    raise ValueError(f"non-standard JSON constant {constant!r}")


def _demo(out, quick):
    """``vmcal demo`` in a subprocess (its stderr as a newcomer sees it); returns (report, stderr)."""
    cmd = [sys.executable, "-m", "calibration.cli", "demo", "--out", str(out), "--no-progress"]
    p = subprocess.run(cmd + (["--quick"] if quick else []), capture_output=True, text=True, timeout=1800)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads((out / "report.json").read_text(), parse_constant=_strict), p.stderr


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    report, stderr = _demo(out, True)
    return out, report, stderr


@pytest.fixture(scope="module")
def quick(quick_run):
    return quick_run[:2]


def _check_quiet_stderr(stderr, report):
    """No warning blocks: every stderr line is a one-line summary of a run, at most one per run."""
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert "failures so far" not in stderr
    assert "chain is shorter than" not in stderr.lower()
    assert "Warning" not in stderr, stderr[:3000]
    assert all(ln.startswith("vmcal demo: ") for ln in lines), lines
    runs = [ln.split(" run: ")[0].removeprefix("vmcal demo: ") for ln in lines]
    assert len(runs) == len(set(runs)) and set(runs) <= {"MAP search", "gauge-fixed", "log K-B", "raw", "ABC"}, runs
    # each failure line says what the number means, and matches the counts in report.json
    f = report["forward_model_failures"]
    for key, label in (("map", "MAP search"), ("gauge_fixed", "gauge-fixed"), ("logkb", "log K-B"), ("raw", "raw"),
                       ("abc", "ABC")):
        n, total = f[key]["n_failed"], f[key]["n_evaluations"]
        assert 0 <= n <= total and total > 0
        mine = [ln for ln in lines if ln.startswith(f"vmcal demo: {label} run: ")]
        if n:
            assert len(mine) == 1 and f"{n:,} of {total:,}" in mine[0] and "could not simulate" in mine[0]
        chk = report["coordinate_systems"].get(key, {}).get("chain_length")
        if chk is not None and chk["shorter_than_tol_tau"]:
            assert len(mine) == 1 and "autocorrelation time" in mine[0]


def test_quick_demo_stderr_is_summary_lines_and_report_is_strict_json(quick_run):
    out, r, stderr = quick_run
    _check_quiet_stderr(stderr, r)
    text = (out / "report.json").read_text()
    assert "Infinity" not in text and "NaN" not in text
    json.loads(text, parse_constant=_strict)
    # ABC's prior generation has an infinite threshold: written as null, as documented
    assert r["abc"]["epsilons"][0] is None
    # the emcee counts cover every evaluation of every walker and step
    for key in ("gauge_fixed", "logkb", "raw"):
        assert r["forward_model_failures"][key]["n_evaluations"] == r["coordinate_systems"][key]["n_evals"]
    assert r["forward_model_failures"]["abc"] == {"n_evaluations": r["abc"]["n_sims"],
                                                  "n_failed": r["abc"]["n_failed"]}
    assert not list(out.glob(".*.tmp"))  # the atomic write left no temporary file


def _check_claims(r):
    assert r["rhat_max"] < 1.01
    assert r["config"]["budget"]["gf"][0] >= 4
    assert r["truth_in_95ci"] is True  # joint 95% credible region
    assert r["truth_mahalanobis2"] >= 0
    assert r["ridge_spread_ratio"] >= 20
    assert r["collapse_ratio"] >= 20
    assert r["collapse_ratio_vs_gauge_fixed_run"] >= 20
    # the likelihood is exactly flat along <B> (up to integrator round-off) and not across it
    sl = r["likelihood_slices"]
    assert sl["range_along"] < 1e-3 * sl["range_across"]


def test_quick_demo_claims(quick):
    _, r = quick
    print({k: r[k] for k in ("ridge_spread_ratio", "collapse_ratio", "rhat_max", "ess_min", "runtime_s",
                             "ess_per_second")})
    _check_claims(r)
    for key in ("ridge_spread_ratio", "collapse_ratio", "rhat_max", "ess_min", "truth_in_95ci", "runtime_s"):
        assert key in r
    assert set(r["ess_per_second"]) == {"raw", "logkb", "gauge_fixed"}
    assert all(v > 0 for v in r["ess_per_second"].values())
    g = r["gauge_diagnostics"]
    # the data say nothing along the orbit: posterior width there is the prior's
    assert 0.7 < g["posterior_to_prior_width_along_orbit"] < 1.3
    assert g["fraction_at_prior_bound"]["gauge_fixed"] == 0.0


def test_quick_demo_files(quick):
    out, r = quick
    for name in ("pair_before_regauge.png", "pair_after_regauge.png", "trace_logkb.png", "trace_gauge_fixed.png",
                 "ridge_A0_plane.png", "abc_ridge.png", "summary_gauge_fixed.txt", "posterior_gauge_fixed.nc",
                 "posterior_logkb.nc", "chains_gauge_fixed.h5", "data.npz"):
        assert (out / name).stat().st_size > 0, name
    import arviz as az
    dt = az.from_netcdf(out / "posterior_gauge_fixed.nc")
    n_ens, n_walk = r["config"]["budget"]["gf"][:2]
    assert dt["posterior"]["logK_0"].shape[0] == n_ens * n_walk  # every walker of every ensemble a chain
    for g in ("log_likelihood", "posterior_predictive", "observed_data", "prior", "sample_stats"):
        assert g in dt.children, g
    assert "accepted" in dt["sample_stats"] and "lp" in dt["sample_stats"]
    a = r["abc"]
    assert az.from_netcdf(out / "posterior_abc.nc")["particles"]["weight"].size == a["n_particles"][-1]
    assert a["collapse_ratio"] > 1


def _check_abc_honest(r, stderr):
    """ABC either reached the distance of simulations at the truth or says, in the report
    and in one stderr line, that it stopped before (never a silent budget stop); an
    independent set of simulations at the truth measures where it got."""
    a = r["abc"]
    assert a["n_sims"] <= r["config"]["budget"]["abc"][2]
    assert a["kernel"] == "olcm" and len(set(a["n_particles"])) > 1  # the population size adapted
    assert np.isfinite(a["final_epsilon_over_truth_distance"]) and a["final_epsilon_over_truth_distance"] > 0
    note = [ln for ln in stderr.splitlines() if ln.startswith("vmcal demo: ABC run: ")]
    if a["reached_eps_target"]:
        assert not a["stopped_early"], a["stop_reason"]
        assert a["epsilons"][-1] == pytest.approx(a["eps_targets"][-1])
        assert a["final_epsilon_over_truth_distance"] < 1.3
    else:
        assert a["stopped_early"] and a["stop_reason"]
        assert len(note) == 1 and a["stop_reason"] in note[0], note


def test_quick_demo_abc_says_how_far_it_got(quick_run):
    """The quick demo's ABC budget (8,000 simulations) stops it before the truth's scale:
    it must say so."""
    _, r, stderr = quick_run
    _check_abc_honest(r, stderr)


def test_quick_demo_records_the_time_of_every_stage(quick):
    _, r = quick
    stages = r["timing"]["stages"]
    assert [s["stage"] for s in stages] == list(range(1, 9))
    assert all(s["wall_s"] >= 0 and s["cpu_s"] >= 0 and s["text"] for s in stages)
    assert r["runtime_s"] == r["timing"]["wall_s"]


def test_quick_demo_ess_is_bounded_by_draws_and_matches_tau(quick):
    """arviz's ESS from the saved DataTree (walkers as chains) is at most the number of
    draws and, in every run whose tau is reliable (chain >= 50 tau, walkers mixed), within
    3x of emcee's tau-based ESS (it was 20-30x above it when walkers were flattened into
    draws).  The gauge-fixed run must be one of them; the log K-B and raw runs are not
    (chains 10 and 30 tau, walker R-hat about 1.5 and 7), and say so."""
    import arviz as az

    out, r = quick
    cs = r["coordinate_systems"]
    assert cs["gauge_fixed"]["ess_tau_reliable"], cs["gauge_fixed"]["ess_tau_unreliable_because"]
    for key, c in cs.items():
        dt = az.from_netcdf(out / f"posterior_{key}.nc")
        n_draws = dt["posterior"].sizes["chain"] * dt["posterior"].sizes["draw"]
        names = list(c["ess_tau"])
        vars_ = list(c["ess_bulk_arviz"])
        ess = az.ess(dt, var_names=vars_)
        assert all(float(ess[v]) <= n_draws for v in vars_), key
        assert all(v <= c["n_draws_datatree"] for v in c["ess_bulk_arviz"].values()), key
        if c["ess_tau_reliable"]:
            for n, v in zip(names, vars_):
                assert c["ess_tau"][n] / 3 <= float(ess[v]) <= 3 * c["ess_tau"][n], (key, n, float(ess[v]))
            assert c["ess_from"] == "tau"
        else:  # the report then stands by arviz's ESS, never the unreliable tau one
            assert c["ess_from"] == "arviz" and c["ess_tau_unreliable_because"]
            assert c["ess"] == {n: c["ess_bulk_arviz"][v] for n, v in zip(names, vars_)}


def test_notebook_executes_on_the_saved_run(quick):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    out, r = quick
    path = os.path.join(os.path.dirname(__file__), "..", "examples", "posterior_diagnostics.ipynb")
    nb = nbformat.read(path, as_version=4)
    os.environ["VMCAL_RUN_DIR"] = str(out)
    try:
        nbclient.NotebookClient(nb, timeout=300, kernel_name="python3").execute()
    finally:
        os.environ.pop("VMCAL_RUN_DIR", None)
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "ridge ratio" in text and "collapse ratio" in text


def test_bad_cli_arguments_error_before_work(tmp_path, capsys):
    assert cli.main(["demo", "--out", str(tmp_path / "x"), "--workers", "0"]) == 2
    assert "--workers" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_full_demo_claims(tmp_path):
    r, stderr = _demo(tmp_path, False)
    print({k: r[k] for k in ("ridge_spread_ratio", "collapse_ratio", "rhat_max", "ess_min", "runtime_s",
                             "ess_per_second")})
    _check_claims(r)
    _check_quiet_stderr(stderr, r)
    _check_abc_honest(r, stderr)


def test_engine_and_calibration_demos_write_to_different_default_folders():
    import argparse
    from pathlib import Path

    from calibration import cli as calibration_cli
    from vmenv.cli import demo as engine_demo

    outs = []
    for add_arguments in (engine_demo.add_arguments, calibration_cli.add_demo_arguments):
        p = argparse.ArgumentParser()
        add_arguments(p)
        outs.append(p.get_default("out"))
    assert outs[0] != outs[1]
    ignored = (Path(__file__).parents[1] / ".gitignore").read_text().split()
    assert all(f"{o}/" in ignored for o in outs)


def test_calibration_draws_without_pyplot_or_switching_the_backend():
    """run_demo and the plot helpers draw on Figure objects: a notebook that calls them keeps
    its inline backend and collects no pyplot figures (run_demo used to call
    matplotlib.use("Agg"), switching inline figures off)."""
    from pathlib import Path

    import matplotlib
    import matplotlib.pyplot as plt

    from calibration import diagnostics as diag

    src = {p.name: p.read_text() for p in (Path(__file__).parents[1] / "calibration").glob("*.py")}
    bad = ("import matplotlib.pyplot", "from matplotlib import pyplot", "matplotlib.use(")
    assert not [(n, b) for n, s in src.items() for b in bad if b in s]
    backend, before = matplotlib.get_backend(), plt.get_fignums()
    rng = np.random.default_rng(0)
    fig = diag.pair_plot(rng.standard_normal((50, 2)), ["a", "b"], truth=[0, 0])
    ax = diag.ridge_plot(rng.random((20, 4)), rng.random((20, 4)), np.ones(2), np.ones(2))
    assert isinstance(fig, matplotlib.figure.Figure) and ax.figure is not None
    assert plt.get_fignums() == before and matplotlib.get_backend() == backend
