"""Speed and work-precision measurements of vmenv (figures and a JSON of numbers).

Run ``python -m benchmarks [--quick] [--out DIR] [--peers]``; see ``benchmarks/README.md``.
Benchmarks print and save figures; they never assert times (tests check correctness).
"""
