#!/usr/bin/env bash
# Create/refresh .venv in the repo root and install the project, pinned by
# requirements-lock.txt (the versions the tests last passed with).
# Usage: bash scripts/setup.sh [EXTRAS]
#   no argument: what the commands run (scripts/demo.sh); `test` (or e.g. `test,dask`): with
#   those extras of pyproject.toml too (scripts/test.sh).
# VMENV_UNPINNED=1 installs today's newest versions instead (see scripts/lock.sh to refresh
# the lock). Idempotent: one stamp per (mode, extras) of the current pyproject.toml and lock,
# so a re-run skips pip, the tests after the demo install only the missing extras and the demo
# after the tests installs nothing (an install with extras also holds the runtime).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

CHECK='import sys; sys.exit(0 if sys.version_info >= (3,12) else 1)'
VERSION='import sys; print(".".join(map(str, sys.version_info[:3])))'
LOCK=requirements-lock.txt
MODE=pinned
[[ "${VMENV_UNPINNED:-0}" != 0 ]] && MODE=unpinned
EXTRAS="${1:-}"
if [[ $# -gt 1 || ! "$EXTRAS" =~ ^([a-z0-9_-]+(,[a-z0-9_-]+)*)?$ ]]; then
    echo "setup: usage: bash scripts/setup.sh [EXTRAS], e.g. 'test' or 'test,dask' (got: $*)" >&2
    exit 2
fi

if [[ -x .venv/bin/python ]] && .venv/bin/python -c "$CHECK" >/dev/null 2>&1; then
    echo "setup: using existing .venv (Python $(.venv/bin/python -c "$VERSION"))"
else
    PY="$(bash "$ROOT/scripts/find_python.sh")"   # exits 1 with a message if none
    echo "setup: chose Python $("$PY" -c "$VERSION") at $PY"
    if [[ -e .venv ]]; then
        echo "setup: .venv is missing its python or is older than 3.12; recreating it"
        "$PY" -m venv --clear .venv
    else
        "$PY" -m venv .venv
    fi
fi

if [[ "$MODE" == pinned && ! -f "$LOCK" ]]; then
    echo "setup: $LOCK is missing; restore it from git or run with VMENV_UNPINNED=1" >&2
    exit 1
fi
# the extras must be ones pyproject.toml defines (pip would only warn and install less)
.venv/bin/python - "$EXTRAS" <<'PY' || exit 2
import sys, tomllib
known = tomllib.load(open("pyproject.toml", "rb"))["project"].get("optional-dependencies", {})
unknown = [e for e in sys.argv[1].split(",") if e and e not in known]
if unknown:
    sys.exit(f"setup: unknown extras {unknown}; pyproject.toml defines {sorted(known)}")
PY
HASH="$(.venv/bin/python - "$MODE" pyproject.toml "$LOCK" <<'PY'
import hashlib, os, sys
h = hashlib.sha256(sys.argv[1].encode())
for name in sys.argv[2:]:
    if os.path.exists(name):
        h.update(open(name, "rb").read())
print(h.hexdigest())
PY
)"
NAME="${EXTRAS:-runtime}"
STAMP=".venv/.installed-$HASH-$NAME"
TARGET="."
WHAT="vmenv + calibration"
if [[ -n "$EXTRAS" ]]; then
    TARGET=".[$EXTRAS]"
    WHAT="$WHAT with extras [$EXTRAS]"
fi

if [[ -f "$STAMP" ]]; then
    echo "setup: dependencies up to date ($MODE, $NAME; stamp $STAMP)"
    exit 0
fi

export PIP_DISABLE_PIP_VERSION_CHECK=1
.venv/bin/python -m pip install -qq --upgrade pip
if [[ "$MODE" == pinned ]]; then
    echo "setup: installing $WHAT into .venv, pinned by $LOCK"
    .venv/bin/python -m pip install -qq -c "$LOCK" -e "$TARGET"
else
    echo "setup: installing $WHAT into .venv, newest versions (VMENV_UNPINNED=1)"
    .venv/bin/python -m pip install -qq --upgrade --upgrade-strategy eager -e "$TARGET"
fi
# stamps of another pyproject.toml, lock or mode no longer hold; this install holds the runtime too
find .venv -maxdepth 1 -name '.installed-*' ! -name ".installed-$HASH-*" -delete
touch "$STAMP" ".venv/.installed-$HASH-runtime"
echo "setup: done"
