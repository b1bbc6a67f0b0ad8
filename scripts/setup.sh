#!/usr/bin/env bash
# Create/refresh .venv in the repo root and install the project with its test extras,
# pinned by requirements-lock.txt (the versions the tests last passed with).
# VMENV_UNPINNED=1 installs today's newest versions instead (see scripts/lock.sh to refresh
# the lock). Idempotent: re-runs skip pip when pyproject.toml, the lock and the mode have not
# changed.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

CHECK='import sys; sys.exit(0 if sys.version_info >= (3,12) else 1)'
VERSION='import sys; print(".".join(map(str, sys.version_info[:3])))'
LOCK=requirements-lock.txt
MODE=pinned
[[ "${VMENV_UNPINNED:-0}" != 0 ]] && MODE=unpinned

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
HASH="$(.venv/bin/python - "$MODE" pyproject.toml "$LOCK" <<'PY'
import hashlib, os, sys
h = hashlib.sha256(sys.argv[1].encode())
for name in sys.argv[2:]:
    if os.path.exists(name):
        h.update(open(name, "rb").read())
print(h.hexdigest())
PY
)"
STAMP=".venv/.installed-$HASH"

if [[ -f "$STAMP" ]]; then
    echo "setup: dependencies up to date ($MODE; stamp $STAMP)"
    exit 0
fi

export PIP_DISABLE_PIP_VERSION_CHECK=1
.venv/bin/python -m pip install -qq --upgrade pip
if [[ "$MODE" == pinned ]]; then
    echo "setup: installing vmenv + calibration with test extras into .venv, pinned by $LOCK"
    .venv/bin/python -m pip install -qq -c "$LOCK" -e ".[test]"
else
    echo "setup: installing vmenv + calibration with test extras into .venv, newest versions (VMENV_UNPINNED=1)"
    .venv/bin/python -m pip install -qq --upgrade --upgrade-strategy eager -e ".[test]"
fi
rm -f .venv/.installed-*
touch "$STAMP"
echo "setup: done"
