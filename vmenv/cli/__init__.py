"""Layer 7: the ``vmenv`` command line (also ``python -m vmenv``).

Each subcommand lives in its own module and is imported only when it runs, so the CLI
stays fast to start.  A subcommand module provides ``add_arguments(parser)`` and
``run(args) -> int``.  User mistakes (bad files, bad values) are reported as one line on
stderr with exit code 2, never as a traceback.  Output piped to a reader that stops early
(``vmenv observables t.npz --json | head``) ends the command quietly with exit code 141,
as a program killed by SIGPIPE does.
"""

from __future__ import annotations

import argparse
import importlib
import os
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


EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, what a shell reports for a writer killed by a closed pipe


def main(argv=None) -> int:
    try:
        try:
            return _main(argv)
        finally:
            sys.stdout.flush()  # a closed pipe shows here (also after --help), not at the interpreter's exit
    except BrokenPipeError:
        # the reader went away: send what is left to /dev/null so the exit flush stays quiet
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
        except (OSError, ValueError):  # stdout without a file descriptor (captured output)
            pass
        return EXIT_BROKEN_PIPE


def _main(argv) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except (UserError, ValueError, FileNotFoundError) as exc:
        print(f"vmenv {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
