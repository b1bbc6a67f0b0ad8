"""Every examples/*.py runs to completion on a small budget (VMENV_QUICK=1).

A script that needs an optional package says so on its first line, e.g.
``# requires: stable_baselines3, torch``; it is skipped only when one of them is missing.
Scripts run in a temporary folder (their outputs land there).  The notebook runs with
``jupyter execute`` as a user runs it, from the repository root and from ``examples/``, in a
copy of the layout (a ``pyproject.toml`` and ``examples/``) so that the run it makes for
itself (the quick budget) lands in a temporary folder; tests/test_calibration_demo.py also
runs it on a saved run.
"""

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted((ROOT / "examples").glob("*.py"))
TIMEOUT = 300


def requirements(script: Path) -> list[str]:
    """Modules named on a ``# requires:`` first line (none if there is no such line)."""
    first = script.read_text().splitlines()[:1]
    if not first or not first[0].startswith("# requires:"):
        return []
    return [m.strip() for m in first[0].split(":", 1)[1].split(",") if m.strip()]


def test_there_are_examples():
    assert any(p.name == "engine_quickstart.py" for p in SCRIPTS)


def test_requirements_line_is_parsed(tmp_path):
    p = tmp_path / "x.py"
    p.write_text("# requires: stable_baselines3, torch\nprint(1)\n")
    assert requirements(p) == ["stable_baselines3", "torch"]
    p.write_text('"""doc"""\n# requires: later lines do not count\n')
    assert requirements(p) == []


@pytest.mark.parametrize("script", SCRIPTS, ids=[p.name for p in SCRIPTS])
def test_example_runs(script, tmp_path):
    missing = [m for m in requirements(script) if importlib.util.find_spec(m) is None]
    if missing:
        pytest.skip(f"{script.name} requires {', '.join(missing)} (not installed)")
    env = dict(os.environ, VMENV_QUICK="1", MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, f"{script.name} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"


NOTEBOOK = ROOT / "examples" / "posterior_diagnostics.ipynb"


def _execute(notebook: Path, cwd: Path, output: str):
    """``jupyter execute --output=NAME NOTEBOOK`` in ``cwd``; the executed notebook as JSON."""
    jupyter = Path(sys.executable).with_name("jupyter")
    if not jupyter.exists():
        pytest.skip("jupyter is not installed next to this Python")
    env = {k: v for k, v in os.environ.items() if k not in ("VMCAL_RUN_DIR", "MPLBACKEND")}
    proc = subprocess.run([str(jupyter), "execute", "--timeout=600", f"--output={output}", str(notebook)],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, f"jupyter execute from {cwd} failed:\n{proc.stderr[-4000:]}"
    return json.loads((cwd / notebook.parent / f"{output}.ipynb").read_text())


def _outputs(nb):
    return [o for c in nb["cells"] if c["cell_type"] == "code" for o in c.get("outputs", [])]


def test_notebook_runs_from_the_root_and_from_examples_and_shows_its_figures(tmp_path):
    for module in ("nbclient", "ipykernel"):
        if importlib.util.find_spec(module) is None:
            pytest.skip(f"the notebook test needs {module} (the test extra)")
    (tmp_path / "pyproject.toml").write_text("# the notebook finds the root by this file\n")
    (tmp_path / "examples").mkdir()
    shutil.copy(NOTEBOOK, tmp_path / "examples" / NOTEBOOK.name)
    copy = Path("examples") / NOTEBOOK.name

    # from the root, with no saved run: the notebook makes one (quick budget) at the root
    first = _execute(copy, tmp_path, "from_root")
    assert any((d / "report.json").is_file() for d in tmp_path.iterdir()), "no run made at the root"
    # from examples/: it finds that run by walking up to pyproject.toml and does not make another
    second = _execute(Path(NOTEBOOK.name), tmp_path / "examples", "from_examples")
    for nb, where in ((first, "root"), (second, "examples/")):
        outs = _outputs(nb)
        text = "".join("".join(o.get("text", "")) for o in outs)
        assert "ridge ratio" in text and "collapse ratio" in text, where
        pngs = [o for o in outs if "image/png" in o.get("data", {})]
        assert pngs, f"no inline figure in the notebook run from {where}"
    assert "making one" in "".join("".join(o.get("text", "")) for o in _outputs(first))
    assert "making one" not in "".join("".join(o.get("text", "")) for o in _outputs(second))
