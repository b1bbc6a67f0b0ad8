#!/usr/bin/env bash
# Refresh requirements-lock.txt from what is installed in .venv: the exact versions the
# tests last passed with. Typical refresh:
#   VMENV_UNPINNED=1 bash scripts/test.sh    # newest versions, then the whole suite
#   bash scripts/lock.sh                      # only after the suite passed
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

[[ -x .venv/bin/python ]] || { echo "lock: no .venv; run bash scripts/setup.sh test first" >&2; exit 1; }
# the lock pins the test extras too: a runtime-only .venv would drop their pins
.venv/bin/python -m pip show -q pytest >/dev/null 2>&1 || {
    echo "lock: .venv has no test extras (pytest); run bash scripts/setup.sh test first" >&2; exit 1; }
tmp="$(mktemp requirements-lock.txt.XXXXXX)"
trap 'rm -f "$tmp"' EXIT
{
    echo "# Exact versions the test suite last passed with (pip constraints file)."
    echo "# Written by scripts/lock.sh from .venv (Python $(.venv/bin/python -c 'import platform; print(platform.python_version())')); used by scripts/setup.sh."
    echo "# torch and stable-baselines3 pin the optional [rl] extra; they install only with it."
    {
        .venv/bin/python -m pip freeze --exclude-editable --disable-pip-version-check | grep -v '^-e '
        # the [rl] pins carry over from the old lock unless .venv has the extra installed
        for name in stable-baselines3 torch; do
            if ! .venv/bin/python -m pip show -q "$name" >/dev/null 2>&1 && [[ -f requirements-lock.txt ]]; then
                grep -i "^$name==" requirements-lock.txt || true
            fi
        done
    } | sort -f
} > "$tmp"
mv -f "$tmp" requirements-lock.txt
trap - EXIT
echo "lock: wrote requirements-lock.txt ($(grep -vc '^#' requirements-lock.txt) packages)"
