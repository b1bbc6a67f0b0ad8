"""Every examples/*.py runs to completion on a small budget (VMENV_QUICK=1).

A script that needs an optional package says so on its first line, e.g.
``# requires: stable_baselines3, torch``; it is skipped only when one of them is missing.
Scripts run in a temporary folder (their outputs land there). Notebooks (examples/*.ipynb)
are executed by the calibration tests.
"""

import importlib.util
import os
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
