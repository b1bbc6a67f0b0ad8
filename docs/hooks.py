"""MkDocs hooks for the vmenv docs build.

``::: module`` blocks (mkdocstrings) whose module does not import are replaced by a note, so
the site builds while a face of the product (``vmenv.envs``, ``calibration``) is still
being written; ``tests/test_docs.py`` checks that every module that imports is rendered.

``<!-- generated: ... -->`` markers are replaced by text the code prints, so the page cannot
drift from it: the scene-file schema (``vmenv run --help-schema``) and every subcommand's
``--help``.
"""

from __future__ import annotations

import argparse
import importlib
import re

_DIRECTIVE = re.compile(r"^::: ([A-Za-z_][\w.]*)\s*$", re.MULTILINE)
_IMPORTABLE: dict[str, bool] = {}


def importable(name: str) -> bool:
    """Whether ``name`` imports in this environment (cached)."""
    if name not in _IMPORTABLE:
        _IMPORTABLE[name] = _resolve(name)
    return _IMPORTABLE[name]


def _resolve(name: str) -> bool:
    """Import the longest module prefix of ``name`` and look the rest up as attributes."""
    parts = name.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        except Exception:  # a module that fails while importing: do not ask mkdocstrings to render it
            return False
        for attr in parts[cut:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def _schema():
    from vmenv.cli import run as cli_run

    return f"```text\n{cli_run.schema_text().rstrip()}\n```\n"


def _every_help():
    from vmenv import cli

    sub = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    parts = []
    for name, parser in sub.choices.items():
        parser.formatter_class = lambda prog: argparse.HelpFormatter(prog, width=92)
        parts.append(f"### `vmenv {name}`\n\n```text\n{parser.format_help().rstrip()}\n```\n")
    return "\n".join(parts)


GENERATED = {"vmenv run --help-schema": _schema, "vmenv --help of every subcommand": _every_help}
_MARKER = re.compile(r"^<!-- generated: (.+?) -->[ \t]*$", re.MULTILINE)


def _generated(m):
    try:
        return GENERATED[m.group(1)]()
    except Exception as exc:  # noqa: BLE001 - the page says what failed, mkdocs --strict still builds
        return f'!!! note "Generated text unavailable"\n    `{m.group(1)}` failed in this build: {exc}\n'


def on_page_markdown(markdown, page, config, files):
    markdown = _MARKER.sub(_generated, markdown)

    def repl(m):
        name = m.group(1)
        if importable(name):
            return m.group(0)
        return f'!!! note "API reference unavailable"\n    `{name}` does not import in this build.\n'

    return _DIRECTIVE.sub(repl, markdown)
