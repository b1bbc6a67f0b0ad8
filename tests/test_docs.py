"""The docs site builds with warnings as errors and shows what exists.

``mkdocs build --strict`` fails on any warning: a broken link, a missing page, a
docstring mkdocstrings cannot parse.  ``docs/hooks.py`` replaces the API reference of a
module that does not import by a note; here we check that every module that *does* import
is rendered, so the guard cannot hide a face that exists.
"""

import builtins
import importlib
import importlib.util
import os
import re
import symtable
import subprocess
import sys
from dataclasses import dataclass, field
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


# ---------------------------------------------------------------------------------------
# Docs that run: every ```python and ```bash block of README.md and docs/**/*.md.
#
# Conventions (docs/architecture.md, "Docs that run"):
# * the python blocks of a page run in order as one script (one namespace, as a reader who
#   pastes them one after the other), in a fresh temporary folder, then its bash blocks in
#   that same folder, with `.venv` there linking to this interpreter's environment and
#   `examples/` to the repository's;
# * a block that uses names defined by the blocks above it is marked `<!-- fragment -->`
#   on the line before it; an unmarked block defines every name it uses (checked
#   statically here, so the marker cannot lie either way);
# * `<!-- docs-test: replace OLD => NEW -->` lines before a block shrink its budget for the
#   test (OLD must occur in the block); `<!-- docs-test: requires MOD -->` skips a block
#   whose optional package is missing; `<!-- docs-test: file NAME -->` before any block
#   writes its text to NAME in the folder (a file the page asks the reader to save);
#   `<!-- docs-test: not run: REASON -->` before a bash block leaves it out, with a reason.
# ---------------------------------------------------------------------------------------

DOC_PAGES = [ROOT / "README.md"] + sorted(DOCS.rglob("*.md"))
FENCE = re.compile(r"^```(\w*)\s*$")
DIRECTIVE = re.compile(r"^<!--\s*(fragment|docs-test:\s*(.*?))\s*-->\s*$")


@dataclass
class Block:
    page: Path
    line: int          # 1-based line of the first line of code
    lang: str
    code: str
    fragment: bool = False
    replace: list = field(default_factory=list)
    requires: list = field(default_factory=list)
    file: str | None = None
    not_run: str | None = None

    @property
    def where(self):
        return f"{self.page.relative_to(ROOT)}:{self.line}"


def _apply(block, text):
    """Read one directive line into the block it precedes."""
    m = DIRECTIVE.match(text)
    if m.group(1) == "fragment":
        block.fragment = True
        return
    verb, _, rest = m.group(2).partition(" ")
    rest = rest.strip()
    if verb == "replace":
        old, sep, new = rest.partition(" => ")
        assert sep, f"{block.where}: replace needs 'OLD => NEW', got {rest!r}"
        block.replace.append((old, new))
    elif verb == "requires":
        block.requires += [r.strip() for r in rest.split(",") if r.strip()]
    elif verb == "file":
        block.file = rest
    elif verb == "not" and rest.startswith("run:"):
        block.not_run = rest[4:].strip()
        assert block.not_run, f"{block.where}: 'not run:' needs a reason"
    else:
        raise AssertionError(f"{block.where}: unknown docs-test directive {m.group(2)!r}")


def doc_blocks(page):
    """Every fenced block of a page with a language, with the directives on the lines just
    above it."""
    lines = page.read_text().splitlines()
    blocks, i = [], 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        end = next(j for j in range(i + 1, len(lines)) if lines[j].startswith("```"))
        b = Block(page, i + 2, m.group(1), "\n".join(lines[i + 1:end]) + "\n")
        k = i - 1
        while k >= 0 and DIRECTIVE.match(lines[k]):
            _apply(b, lines[k])
            k -= 1
        if b.lang:
            blocks.append(b)
        i = end + 1
    return blocks


def free_names(code):
    """Global names a block reads but neither binds nor imports (nor are builtins)."""
    top = symtable.symtable(code, "<block>", "exec")
    bound = {s.get_name() for s in top.get_symbols() if s.is_assigned() or s.is_imported()}
    used, todo = set(), [top]
    while todo:
        t = todo.pop()
        todo += t.get_children()
        for s in t.get_symbols():
            if t is top and s.is_referenced():
                used.add(s.get_name())
            elif t is not top and s.is_global() and s.is_referenced():
                used.add(s.get_name())
    return used - bound - set(dir(builtins))


def test_the_docs_block_reader_reads_directives_and_free_names(tmp_path):
    page = tmp_path / "p.md"
    page.write_text("text\n<!-- fragment -->\n<!-- docs-test: replace n=100 => n=3 -->\n```python\nprint(x, n=100)\n"
                    "```\n\n<!-- docs-test: not run: it installs things -->\n```bash\nbash x.sh\n```\n"
                    "```\nplain\n```\n")
    a, b = doc_blocks(page)
    assert (a.lang, a.line, a.fragment, a.replace) == ("python", 5, True, [("n=100", "n=3")])
    assert (b.lang, b.not_run, b.fragment) == ("bash", "it installs things", False)
    assert free_names("import numpy as np\ndef f():\n    return np.sum(y)\nfor k in range(3):\n    z = k\n") == {"y"}
    assert free_names("with open('f') as h:\n    print(h, __name__)\n") == set()


BLOCKS = [b for p in DOC_PAGES for b in doc_blocks(p) if b.lang in ("python", "bash")]


@pytest.mark.parametrize("block", [b for b in BLOCKS if b.lang == "python"], ids=lambda b: b.where)
def test_fragments_are_marked(block):
    """A block is marked a fragment exactly when it uses names from the blocks above it."""
    free = free_names(block.code)
    if block.fragment:
        assert free, f"{block.where} is marked <!-- fragment --> but defines every name it uses"
    else:
        assert not free, (f"{block.where} uses {sorted(free)} without defining them: define them in the block, "
                          "or mark it <!-- fragment --> if the blocks above on the page do")


def _budgeted(block):
    code = block.code
    for old, new in block.replace:
        assert old in code, f"{block.where}: docs-test replace: {old!r} is not in the block"
        code = code.replace(old, new)
    return code


def _page_script(blocks):
    """The page's python blocks as one script whose line numbers are the page's (other lines
    blank), so a traceback points at the page line."""
    n = max(b.line + b.code.count("\n") for b in blocks)
    lines = [""] * n
    for b in blocks:
        for k, text in enumerate(_budgeted(b).splitlines()):
            lines[b.line - 1 + k] = text
    return "\n".join(lines) + "\n"


def _missing(block):
    return [m for m in block.requires if importlib.util.find_spec(m) is None]


RUN_PAGES = sorted({b.page for b in BLOCKS if b.not_run is None})


@pytest.mark.parametrize("page", RUN_PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_page_runs_as_a_reader_runs_it(page, tmp_path):
    """The page's python blocks, then its bash blocks, in a fresh folder: exit 0, no
    traceback, no lost tasks, no worker that failed to start."""
    blocks = doc_blocks(page)
    for b in blocks:
        if b.file:
            (tmp_path / b.file).parent.mkdir(parents=True, exist_ok=True)
            (tmp_path / b.file).write_text(b.code)
    (tmp_path / ".venv").symlink_to(sys.prefix)
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    env.pop("VMCAL_RUN_DIR", None)
    python = [b for b in blocks if b.lang == "python"]
    skipped = [b.where for b in python if _missing(b)]
    for b in python:
        if _missing(b):
            assert not any(c.fragment and c.line > b.line for c in python), \
                f"{b.where} is skipped ({_missing(b)} missing) but a fragment after it needs it"
    python = [b for b in python if not _missing(b)]
    name = page.stem.replace("-", "_")
    runs = []
    if python:
        (tmp_path / f"page_{name}.py").write_text(_page_script(python))
        runs.append(([sys.executable, f"page_{name}.py"], python[0].where))
    for b in blocks:
        if b.lang == "bash" and b.not_run is None and not _missing(b):
            runs.append((["bash", "-euo", "pipefail", "-c", _budgeted(b)], b.where))
    for cmd, where in runs:
        proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, f"{where}:\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
        for bad in ("Traceback", "Nanny failed", "lost"):
            assert bad.lower() not in proc.stderr.lower(), f"{where}: {bad!r} on stderr:\n{proc.stderr[-4000:]}"
    if skipped:
        pytest.skip(f"ran the rest; skipped {skipped} (optional packages missing)")


def test_bash_blocks_not_run_say_why():
    for b in BLOCKS:
        if b.lang == "bash" and b.not_run is not None:
            assert len(b.not_run) > 10, b.where
