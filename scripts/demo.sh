#!/usr/bin/env bash
# Install the package (without the test extras) into .venv and run the main job on its built-in default.
# Usage: bash scripts/demo.sh [OUT_DIR] [extra args passed to the demo...]
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

bash scripts/setup.sh   # only what the commands run: no test extras

OUT="demo-out"
if [[ $# -gt 0 && "$1" != -* ]]; then
    OUT="$1"
    shift
fi

export MPLBACKEND="${MPLBACKEND:-Agg}"
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}" OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"  # see test.sh

if [[ -f calibration/cli.py ]]; then
    exec .venv/bin/vmcal demo --out "$OUT" --overwrite "$@"   # a re-run replaces the earlier demo whole
else
    exec .venv/bin/python -m vmenv demo --out "$OUT" --overwrite "$@"
fi
