"""The ``vmenv degeneracy`` report: runs from the CLI, writes consistent JSON and figures."""

import json

import pytest

from vmenv import cli


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("degeneracy")
    rc = cli.main(["degeneracy", "--out", str(out), "--cells", "20", "--rigidity-cells", "20",
                   "--p0", "3.6", "3.75", "3.95", "--no-shear", "--steps", "200"])
    assert rc == 0
    return out, json.loads((out / "degeneracy.json").read_text())


def test_report_json_states_the_paper_results(report):
    _, d = report
    ns = d["null_space"]["heterogeneous_periodic"]
    assert ns["n_null"] == 1 and ns["n_parameters"] == 80
    assert ns["overlap_with_null_space"]["gauge orbit q_A = P0/K_A"] > 0.999999
    assert ns["null_over_next"] < 1e-8
    ft = d["finite_transformations"]
    assert ft["periodic"]["exact"] and ft["fixed_border"]["exact"]
    assert not ft["free_border"]["exact"] and ft["free_border"]["max_bulk_relative"] < 1e-12
    assert not ft["uniform_A0_shift_periodic"]["exact"]
    assert ft["line_tension_compensation"]["relative_residual"] > 0.05
    sig = d["sigma_K"]
    assert sig["relative_force_change"][0] < 1e-13 and sig["slope"] == pytest.approx(sig["slope_2a"], rel=1e-9)
    z = d["zpg_vs_fixed"]
    # 1e-10 is tested in test_gauge; here a T1 may fire one step apart (an edge a round-off
    # away from the threshold), which leaves a difference of the order of the local error
    assert z["steps_fixed"] >= 200 and z["max_vertex_difference"] < 1e-8
    assert z["max_abs_mean_pressure_zpg"] < 1e-12
    rig = d["rigidity"]
    assert set(rig) == {"A_total/Nc", "A_total/(4 Nc)"}
    assert rig["A_total/(4 Nc)"]["p0"] == pytest.approx([2 * x for x in rig["A_total/Nc"]["p0"]])
    sph = d["sphere"]
    assert abs(sph["slope_full"] + 1) < 0.1 and max(sph["rel_quasi_spherical_planar"]) < 1e-12


def test_report_writes_figures(report):
    out, _ = report
    for name in ("force_difference.png", "force_change_vs_sigmaK.png", "rigidity.png"):
        f = out / name
        assert f.exists() and f.stat().st_size > 5000
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_rejects_bad_arguments(tmp_path, capsys):
    assert cli.main(["degeneracy", "--out", str(tmp_path), "--cells", "3"]) == 2
    assert "--cells" in capsys.readouterr().err


def test_report_json_records_its_provenance(report):
    from vmenv import __version__

    p = report[1]["provenance"]
    assert p["vmenv_version"] == __version__ and p["packages"]["numba"] and p["cpu_count"] >= 1
