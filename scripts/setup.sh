#!/usr/bin/env bash
# Create/refresh .venv in the repo root and install the project with its test
# extras. Idempotent: re-runs skip pip when pyproject.toml has not changed.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

CHECK='import sys; sys.exit(0 if sys.version_info >= (3,12) else 1)'
VERSION='import sys; print(".".join(map(str, sys.version_info[:3])))'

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

HASH="$(.venv/bin/python -c 'import hashlib,sys; print(hashlib.sha256(open(sys.argv[1],"rb").read()).hexdigest())' pyproject.toml)"
STAMP=".venv/.installed-$HASH"

if [[ -f "$STAMP" ]]; then
    echo "setup: dependencies up to date (stamp $STAMP)"
    exit 0
fi

echo "setup: installing vmenv + calibration with test extras into .venv"
export PIP_DISABLE_PIP_VERSION_CHECK=1
.venv/bin/python -m pip install -qq --upgrade pip
.venv/bin/python -m pip install -qq -e ".[test]"
rm -f .venv/.installed-*
touch "$STAMP"
echo "setup: done"
