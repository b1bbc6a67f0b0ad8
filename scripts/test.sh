#!/usr/bin/env bash
# Install the package with its test extras into .venv and run the tests. Arguments go to pytest,
# e.g. `bash scripts/test.sh -m slow` for the slow tests.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

bash scripts/setup.sh test   # the package and its test extras

export MPLBACKEND=Agg
# one BLAS thread: on 2 cores OpenBLAS threads fight numba and each other (an SVD ran 200x slower)
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}" OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"

set +e
.venv/bin/python -m pytest --durations=25 "$@"  # the slowest tests, to keep the suite short
rc=$?
set -e

if [[ $rc -eq 5 ]]; then
    echo "pytest collected no tests: failing on purpose" >&2
    exit 1
fi
exit "$rc"
