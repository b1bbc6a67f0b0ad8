"""The benchmark pieces run on tiny sizes and write finite numbers (no time assertions)."""

import json
import math

from benchmarks import engine, scaling, work_precision
from benchmarks.__main__ import main


def _finite_numbers(x):
    if isinstance(x, dict):
        return all(_finite_numbers(v) for v in x.values())
    if isinstance(x, list):
        return all(_finite_numbers(v) for v in x)
    if isinstance(x, float):
        return math.isfinite(x)
    return True


def test_engine_measure_small():
    r = engine.measure(100)
    assert r["n_vertices"] == 200
    assert all(r[k] > 0 for k in ("forces_ns_per_vertex", "full_step_ns_per_vertex", "reference_ns_per_vertex"))


def test_scaling_step_and_memory_small():
    import vmenv

    t = vmenv.generate.periodic_voronoi(50, seed=1)
    step, peak = scaling.step_and_memory(t)
    assert step > 0 and peak > 0


def test_scaling_thread_speedup_small():
    import vmenv

    r = scaling.thread_speedup(vmenv.generate.periodic_voronoi(100, seed=1).renumbered(), single_calls=20)
    keys = ("serial_ns_per_vertex", "threads_1_cpu_ns_per_vertex", "threads_1_over_serial_cpu", "critical_path_speedup_2")
    assert all(r[k] > 0 and math.isfinite(r[k]) for k in keys)
    assert _finite_numbers(r)


def test_time_at_error_interpolates():
    rows = [{"method": "m", "error": 1e-4, "time_s": 1.0}, {"method": "m", "error": 1e-8, "time_s": 16.0}]
    assert work_precision.time_at_error(rows, "m", 1e-6) == 4.0 or abs(
        work_precision.time_at_error(rows, "m", 1e-6) - 4.0) < 1e-9
    assert work_precision.time_at_error(rows, "m", 1e-9) is None


def test_main_writes_json_with_finite_numbers(tmp_path):
    main(["--quick", "--only", "soak", "--soak", "3", "--out", str(tmp_path)])
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["soak"]["n_scenes"] == 3
    assert sum(data["soak"]["counts"].values()) == 3
    assert _finite_numbers(data)


def test_peers_skip_with_a_message_without_their_venv(tmp_path, monkeypatch):
    from benchmarks import peers

    monkeypatch.setattr(peers, "VENV", tmp_path / "absent")
    r = peers.run(quick=True, install=False)
    assert "skipped" in r and "tyssue" in r["skipped"]


def test_default_output_is_untracked_and_outside_the_reference_results(tmp_path, monkeypatch):
    """Without --out the benchmarks write to bench-out/ (gitignored), never into the committed
    benchmarks/results/."""
    import shutil
    import subprocess

    from benchmarks import common

    assert common.DEFAULT_OUT != common.REFERENCE_OUT
    assert common.REFERENCE_OUT not in common.DEFAULT_OUT.parents
    if shutil.which("git") and (common.ROOT / ".git").exists():
        ignored = subprocess.run(["git", "check-ignore", "-q", str(common.DEFAULT_OUT / "results.json")],
                                 cwd=common.ROOT)
        assert ignored.returncode == 0, f"{common.DEFAULT_OUT} is not gitignored"
    monkeypatch.setattr(common, "DEFAULT_OUT", tmp_path / "default")
    main(["--quick", "--only", "soak", "--soak", "2"])
    assert (tmp_path / "default" / "results.json").is_file()


def test_relaxation_measure_small():
    from benchmarks import relaxation

    r = relaxation.measure("small", [relaxation.scan_step(60, 3.6, seed=s) for s in (1, 2)], 1, ("lbfgs",))
    assert all(i["lbfgs"]["converged"] and i["lbfgs"]["max_force"] < relaxation.FTOL for i in r["info"])
    assert r["scipy_over_lbfgs"] > 0 and r["plain_over_lbfgs"] > 0
    assert all(_finite_numbers(s) for s in r["seconds"] + r["cpu_seconds"])
