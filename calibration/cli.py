"""``vmcal``: the calibration command line (console script ``vmcal = calibration.cli:main``).

    vmcal demo [--quick] [--out DIR] [--overwrite] [--seed N] [--workers N] [--no-progress]

The arguments are defined here and :mod:`calibration.demo` (emcee, the forward models) is
imported only when the demo runs, so ``vmcal --help`` and ``vmcal demo --help`` start fast.
"""

from __future__ import annotations

import argparse

from vmenv.cli import VersionAction, add_out_arguments, guarded

DEMO_HELP = "ridge without gauge fixing, its collapse, the gauge-fixed fast way"


def add_demo_arguments(p):
    """The options of ``vmcal demo``."""
    add_out_arguments(p, "demo-out", "output folder (vmenv demo writes to vmenv-demo-out)")
    p.add_argument("--quick", action="store_true",
                   help="small budget: fewer cells, walkers, steps and ABC simulations (for tests and a first look)")
    p.add_argument("--seed", type=int, default=0,
                   help="random seed of the walkers' starts, the samplers and ABC (default: 0; the synthetic data "
                        "has its own fixed seed)")
    p.add_argument("--workers", type=int, default=None,
                   help="processes for the likelihood (default: 2, or 1 with --quick)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bars on stderr (the stage lines are still printed)")


def _run_demo(args):
    from . import demo

    return demo.run(args)


def build_parser():
    p = argparse.ArgumentParser(prog="vmcal", description="Gauge-aware Bayesian calibration of vertex models")
    p.add_argument("--version", action=VersionAction)
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help=DEMO_HELP, description=DEMO_HELP)
    add_demo_arguments(d)
    d.set_defaults(func=_run_demo)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return guarded(f"vmcal {args.command}", args.func, args)  # one line per failure, as vmenv's CLI


if __name__ == "__main__":
    raise SystemExit(main())
