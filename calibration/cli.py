"""``vmcal``: the calibration command line (console script ``vmcal = calibration.cli:main``).

    vmcal demo [--quick] [--out DIR] [--seed N] [--workers N]
"""

from __future__ import annotations

import argparse

from vmenv.cli import guarded

from . import demo


def build_parser():
    p = argparse.ArgumentParser(prog="vmcal", description="Gauge-aware Bayesian calibration of vertex models")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="ridge without gauge fixing, its collapse, the gauge-fixed fast way")
    demo.add_arguments(d)
    d.set_defaults(func=demo.run)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return guarded(f"vmcal {args.command}", args.func, args)  # one line per failure, as vmenv's CLI


if __name__ == "__main__":
    raise SystemExit(main())
