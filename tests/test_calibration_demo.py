"""The demonstration on a small budget (`vmcal demo --quick`): with gauge fixing R-hat < 1.01
over 4 ensembles and the truth inside the 95% intervals; without it, the ridge (>= 20x) and
its collapse (>= 20x); figures, tables, netCDF and report.json written; the notebook runs on
the saved run.  The full demo is checked under the `slow` marker."""

import json
import os

import numpy as np
import pytest

from calibration import cli


def _run(out, quick):
    assert cli.main(["demo", "--out", str(out), "--no-progress"] + (["--quick"] if quick else [])) == 0
    return json.loads((out / "report.json").read_text())


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    return out, _run(out, True)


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
    assert dt["posterior"]["logK_0"].shape[0] == 4  # one chain per ensemble
    # ABC-SMC ran with an adaptive, decreasing threshold
    eps = r["abc"]["epsilons"]
    assert len(eps) >= 2 and all(a > b for a, b in zip(eps[1:], eps[2:]))
    assert r["abc"]["collapse_ratio"] > 1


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
    r = _run(tmp_path, False)
    print({k: r[k] for k in ("ridge_spread_ratio", "collapse_ratio", "rhat_max", "ess_min", "runtime_s",
                             "ess_per_second")})
    _check_claims(r)
