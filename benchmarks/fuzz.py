"""The long fuzz run (issue 17): ``tests/test_fuzz.py`` with ``VMENV_FUZZ_SCALE`` times more
examples, new ones each run (not the default suite's replayed set).

``python -m benchmarks --only fuzz`` (scale 10, --quick 3) or ``python -m benchmarks.fuzz N``.
It reports the tests that passed and failed and the wall time; a failure prints hypothesis's
smallest failing example.  Nothing is asserted on time.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(scale=10, *, verbose=True) -> dict:
    env = dict(os.environ, VMENV_FUZZ_SCALE=str(int(scale)), MPLBACKEND="Agg")
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--no-header",
                           str(ROOT / "tests" / "test_fuzz.py")], cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    tail = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ""
    if verbose:
        print(f"  fuzz x{scale}: {tail} ({wall:.0f} s)")
        if proc.returncode:
            print(proc.stdout[-6000:])
    return {"scale": int(scale), "returncode": proc.returncode, "summary": tail, "wall_s": wall}


if __name__ == "__main__":
    sys.exit(run(int(sys.argv[1]) if len(sys.argv) > 1 else 10)["returncode"])
