"""The docs site builds with warnings as errors and shows what exists.

``mkdocs build --strict`` fails on any warning: a broken link, a missing page, a
docstring mkdocstrings cannot parse.  ``docs/hooks.py`` replaces the API reference of a
module that does not import by a note; here we check that every module that *does* import
is rendered, so the guard cannot hide a face that exists.
"""

import importlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
sys.path.insert(0, str(DOCS))
import hooks  # noqa: E402  (docs/hooks.py, the guard under test)

sys.path.pop(0)


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "WARNING" not in proc.stderr, proc.stderr
    return out


def _directives():
    """(page, object path) of every ``::: name`` in the docs."""
    for md in sorted(DOCS.rglob("*.md")):
        for name in re.findall(r"^::: ([\w.]+)\s*$", md.read_text(), re.MULTILINE):
            yield md, name


def _html(site, md):
    rel = md.relative_to(DOCS).with_suffix("")
    return (site / rel / "index.html" if rel.name != "index" else site / "index.html").read_text()


def test_every_importable_api_is_rendered(site):
    seen = 0
    for md, name in _directives():
        html = _html(site, md)
        if hooks.importable(name):
            seen += 1
            assert f'id="{name}"' in html, f"{md.name}: API of {name} not rendered"
        else:
            assert f"<code>{name}</code> does not import" in html
    assert seen >= 8


def test_guard_tells_importable_from_missing():
    assert hooks.importable("vmenv.io") and hooks.importable("vmenv.tissue.Tissue")
    assert not hooks.importable("vmenv.no_such_module")
    assert not hooks.importable("vmenv.tissue.NoSuchThing")


@pytest.mark.parametrize("module", ["vmenv.envs", "calibration"])
def test_faces_are_documented_once_they_import(site, module):
    page = {"vmenv.envs": "environments.md", "calibration": "calibration.md"}[module]
    html = _html(site, DOCS / page)
    try:
        importlib.import_module(module)
    except ImportError:
        assert "does not import" in html
    else:
        assert f'id="{module}"' in html


def test_required_pages_and_the_gauge_figure(site):
    for page in ("getting-started", "physics", "engine", "environments", "calibration", "benchmarks",
                 "architecture", "howto/fit-your-data", "howto/energy-term", "howto/dask"):
        assert (site / page / "index.html").exists(), page
    assert (site / "img" / "gauge.png").stat().st_size > 10_000
    assert 'src="../img/gauge.png"' in (site / "physics" / "index.html").read_text()
    assert "benchmarks/README.md" in (site / "benchmarks" / "index.html").read_text()


def test_getting_started_matches_the_readme():
    readme = (ROOT / "README.md").read_text()
    page = (DOCS / "getting-started.md").read_text()
    commands = re.findall(r"```bash\n(.*?)\n```", readme, re.DOTALL)[:2]
    assert commands == ["bash scripts/demo.sh", "bash scripts/test.sh"]
    for c in commands:
        assert f"```bash\n{c}\n```" in page


def _python_blocks(md):
    return re.findall(r"```python\n(.*?)```", md.read_text(), re.DOTALL)


def test_the_dask_howto_script_runs_cleanly(tmp_path):
    """The how-to's script, as a user saves and runs it: exit 0, and nothing on stderr about
    a nanny that failed to start, lost tasks or a traceback (a smaller sweep, same code)."""
    pytest.importorskip("distributed")
    scripts = [b for b in _python_blocks(DOCS / "howto" / "dask.md") if 'if __name__ == "__main__":' in b]
    assert len(scripts) == 1, "the dask how-to should hold one complete script"
    script = scripts[0].replace("periodic_voronoi(100,", "periodic_voronoi(25,").replace(
        "np.linspace(3.5, 4.0, 11)", "np.linspace(3.5, 4.0, 3)")
    (tmp_path / "sweep.py").write_text(script)
    proc = subprocess.run([sys.executable, "sweep.py"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-4000:]
    for bad in ("lost", "Nanny failed", "Traceback"):
        assert bad.lower() not in proc.stderr.lower(), proc.stderr[-4000:]
    assert proc.stdout.strip().startswith("["), proc.stdout


def test_cli_page_shows_every_option_the_schema_and_the_example_scenes(site):
    """docs/cli.md's generated parts: every subcommand's options (vmenv degeneracy too), the
    scene schema from the table the code checks against, and the shipped scenes."""
    import html as html_lib

    from vmenv import cli
    from vmenv.cli import run as cli_run

    page = html_lib.unescape(_html(site, DOCS / "cli.md"))
    assert "Generated text unavailable" not in page
    for name in cli.SUBCOMMANDS:
        assert f"usage: vmenv {name}" in page, name
    for option in ("--rigidity-cells", "--no-shear", "--help-schema", "--t-end", "--json", "--fps"):
        assert option in page, option
    for table, (_, keys) in cli_run.TABLES.items():
        assert f"[{table}]" in page and all(k in page for k in keys), table
    for scene in sorted((ROOT / "examples" / "scenes").glob("*.toml")):
        assert scene.name in page, scene.name
