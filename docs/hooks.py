"""MkDocs hooks for the vmenv docs build.

``::: module`` blocks (mkdocstrings) whose module does not import are replaced by a note, so
the site builds while a face of the product (``vmenv.envs``, ``calibration``) is still
being written; ``tests/test_docs.py`` checks that every module that imports is rendered.
"""

from __future__ import annotations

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


def on_page_markdown(markdown, page, config, files):
    def repl(m):
        name = m.group(1)
        if importable(name):
            return m.group(0)
        return f'!!! note "API reference unavailable"\n    `{name}` does not import in this build.\n'

    return _DIRECTIVE.sub(repl, markdown)
