#!/usr/bin/env bash
# Install everything into .venv and run the tests. Arguments go to pytest,
# e.g. `bash scripts/test.sh -m slow` for the slow tests.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

bash scripts/setup.sh

export MPLBACKEND=Agg
export NUMBA_CACHE_DIR="$ROOT/.numba-cache"   # compiled kernels cached between runs

set +e
.venv/bin/python -m pytest "$@"
rc=$?
set -e

if [[ $rc -eq 5 ]]; then
    echo "pytest collected no tests: failing on purpose" >&2
    exit 1
fi
exit "$rc"
