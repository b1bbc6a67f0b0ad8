"""The run times a user sees: ``vmcal demo --quick``, ``vmcal demo`` and the notebook's
fallback run, each in a fresh process, as the README and the docs quote them.

``python -m benchmarks --only demo`` prints, per run, the wall and CPU seconds of every
stage (from the run's ``report.json``: CPU of the main process per stage, the pool
workers' in the total) and of the whole process tree (``RUSAGE_CHILDREN`` around it, so
pool workers and the Jupyter kernel count).  ``--quick`` leaves out the full demo.  The
first-run compile is measured on a cold numba cache (``NUMBA_CACHE_DIR`` set to an empty
temporary folder, so the repository's cache is left alone).
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from vmenv.kernels.cache import MESSAGE as COMPILE_NOTICE

from .common import ROOT

NOTEBOOK = ROOT / "examples" / "posterior_diagnostics.ipynb"


def _tree_cpu_s():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _timed(cmd, cwd, env):
    """Wall and CPU seconds of a command and of every process it waited for."""
    c0, t0 = _tree_cpu_s(), time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    wall, cpu = time.perf_counter() - t0, _tree_cpu_s() - c0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd))} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return wall, cpu, proc


def _stages(report):
    t = report.get("timing", {})
    return [{"stage": s["stage"], "text": s["text"].split(" (")[0], "wall_s": s["wall_s"], "cpu_s": s["cpu_s"]}
            for s in t.get("stages", [])]


def _print(name, row):
    print(f"  {name}: {row['wall_s']:.1f} s wall, {row['cpu_s']:.1f} s CPU (process tree)", flush=True)
    for s in row.get("stages", []):
        print(f"    {s['stage']}/8 {s['text']}: {s['wall_s']:.1f} s wall, {s['cpu_s']:.1f} s CPU")


def _vmcal_demo(tmp, quick, env, label):
    out = Path(tmp) / label
    cmd = [sys.executable, "-m", "calibration.cli", "demo", "--out", str(out), "--no-progress"]
    wall, cpu, proc = _timed(cmd + (["--quick"] if quick else []), ROOT, env)
    report = json.loads((out / "report.json").read_text())
    first = next((ln for ln in proc.stderr.splitlines() if ln.startswith(COMPILE_NOTICE)), None)
    return {"command": "vmcal demo" + (" --quick" if quick else ""), "wall_s": wall, "cpu_s": cpu,
            "stages": _stages(report), "compile_message": first,
            "workers": report["config"]["workers"], "timing": report.get("timing")}


def _notebook(tmp, env):
    """The notebook as a user with no saved run executes it: it makes its own quick run."""
    jupyter = Path(sys.executable).with_name("jupyter")
    if not jupyter.exists():
        return {"skipped": "jupyter is not installed next to this Python"}
    root = Path(tmp) / "notebook"
    (root / "examples").mkdir(parents=True)
    (root / "pyproject.toml").write_text("# the notebook finds the root by this file\n")
    shutil.copy(NOTEBOOK, root / "examples" / NOTEBOOK.name)
    env = {k: v for k, v in env.items() if k not in ("VMCAL_RUN_DIR", "MPLBACKEND")}
    env["PYTHONPATH"] = str(ROOT)
    wall, cpu, _ = _timed([str(jupyter), "execute", "--timeout=1800", "--output=executed",
                           f"examples/{NOTEBOOK.name}"], root, env)
    report = json.loads((root / "demo-out" / "report.json").read_text())
    return {"command": "jupyter execute examples/posterior_diagnostics.ipynb (no saved run)", "wall_s": wall,
            "cpu_s": cpu, "stages": _stages(report)}


def run(quick=False):
    """Measure and print; returns the figures for results.json."""
    res = {"load_average_before": os.getloadavg()}
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with tempfile.TemporaryDirectory(prefix="vmenv-bench-demo-") as tmp:
        cold = dict(env, NUMBA_CACHE_DIR=str(Path(tmp) / "numba-cache"))
        jobs = [("quick_cold_cache", lambda: _vmcal_demo(tmp, True, cold, "quick-cold")),
                ("quick", lambda: _vmcal_demo(tmp, True, env, "quick")),
                ("notebook_fallback", lambda: _notebook(tmp, env))]
        if not quick:
            jobs.append(("full", lambda: _vmcal_demo(tmp, False, env, "full")))
        for name, job in jobs:
            res[name] = row = job()
            if "skipped" in row:
                print(f"  {name}: skipped ({row['skipped']})")
            else:
                _print(name, row)
    cold, warm = res["quick_cold_cache"], res["quick"]
    res["first_run_compile_s"] = {"wall_s": cold["wall_s"] - warm["wall_s"], "cpu_s": cold["cpu_s"] - warm["cpu_s"],
                                  "message": cold["compile_message"]}
    print(f"  first-run compiling (cold cache - warm, quick demo): {res['first_run_compile_s']['wall_s']:.1f} s "
          f"wall, {res['first_run_compile_s']['cpu_s']:.1f} s CPU; announced as: {cold['compile_message']!r}")
    res["load_average_after"] = os.getloadavg()
    print(f"  load average before {res['load_average_before'][0]:.1f}, after {res['load_average_after'][0]:.1f}")
    return res
