"""Speed and work-precision measurements of vmenv (figures and a JSON of numbers).

Run ``python -m benchmarks [--quick] [--out DIR] [--peers]``; see ``benchmarks/README.md``.
Benchmarks print and save figures; they never assert times (tests check correctness).
"""

import os

# single-threaded BLAS unless asked otherwise, set before numpy loads: the engine runs on one
# thread, and solve_ivp's RK45 step does a (7, n) product in BLAS whose threads, on the shared
# 2-core machine, made RK45 4x slower at 6,400 cells (0.28 s against 1.1 s for t = 1, measured)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
