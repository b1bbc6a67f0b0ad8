"""Layer 7: the ``vmenv`` command line (also ``python -m vmenv``).

Each subcommand lives in its own module and is imported only when it runs, so the CLI
stays fast to start.  A subcommand module provides ``add_arguments(parser)`` and
``run(args) -> int``.  User mistakes (bad files, bad values) are reported as one line on
stderr with exit code 2, never as a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help)
SUBCOMMANDS = {
    "demo": ("vmenv.cli.demo", "relax and run a heterogeneous periodic tissue; write a picture and a summary"),
    "degeneracy": ("vmenv.cli.report", "the parameter degeneracy (gauge pressure) results: JSON and figures"),
    "run": ("vmenv.cli.run", "run a scene file (TOML) and write the trajectory (netCDF)"),
    "render": ("vmenv.cli.render", "render a saved trajectory to PNG frames (and a GIF)"),
    "observables": ("vmenv.cli.observables", "print a tissue's observables in the raw and ZPG gauges"),
}


class UserError(Exception):
    """A mistake in the user's input: printed as one line, exit code 2."""


def build_parser():
    parser = argparse.ArgumentParser(prog="vmenv", description="Heterogeneous 2D vertex-model engine.")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        importlib.import_module(module).add_arguments(p)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except (UserError, ValueError, FileNotFoundError) as exc:
        print(f"vmenv {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
