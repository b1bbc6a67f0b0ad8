"""Layer 7: the ``vmenv`` command line (also ``python -m vmenv``).

Each subcommand lives in its own module and is imported only when it runs, so the CLI
stays fast to start.  A subcommand module provides ``add_arguments(parser)`` and
``run(args) -> int``.

Every failure is one line on stderr, never a traceback (:func:`guarded`, shared with ``vmcal``):

* exit 2, ``PROG: error: ...``: the user's input is wrong: a :class:`UserError`, a
  :class:`vmenv.errors.InputError` or a subclass (vmenv's own checks of arguments, files and
  tissues, e.g. :class:`vmenv.gauge.GaugeSymmetryBroken`), a missing or unwritable file (an
  ``OSError`` naming its file, or one of a full disk, a quota, a read-only file system or a
  refused permission), or a scene that cannot be simulated
  (:class:`vmenv.errors.SimulationError`: the scene's parameters or step make the run fail;
  the message gives the cause);
* exit 1, ``PROG: internal error: ...``: anything else is a bug in vmenv; the line asks for a
  report, and ``VMENV_DEBUG=1`` prints the traceback too;
* exit 130 on Ctrl-C.

A ``ValueError`` that is not an ``InputError`` is a bug, not a user error: the CLI does not
turn every ValueError into "user error".  Commands writing an ``--out`` folder use
:class:`OutputDir` (:mod:`vmenv.cli.outdir`): a non-empty folder is refused unless
``--overwrite``, which replaces only a folder vmenv wrote (its manifest lists every file in
it) and never one holding the run's inputs, ``.``, ``..`` or a home; the new output is
written beside it and swapped in at the end, so old and new outputs never mix, and a failed
run's output goes to ``NAME.failed``.  SIGTERM is handled as Ctrl-C (exit 143).  Output piped to a reader that stops early
(``vmenv observables t.npz --json | head``) ends the command quietly with exit code 141,
as a program killed by SIGPIPE does.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import importlib
import os
import sys
import signal
from pathlib import Path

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


EXIT_USER, EXIT_BUG, EXIT_INTERRUPTED = 2, 1, 130
DEBUG_VARIABLE = "VMENV_DEBUG"
REPORT_HINT = ("this is a bug in vmenv: please report it (the command line and this message) on the vmenv "
               f"issue tracker; {DEBUG_VARIABLE}=1 prints the traceback")


# the machine's state, not vmenv's: a full or failing disk, a quota, a file too large for the
# limit, a read-only file system, no permission (even when the library reporting it names no file)
_USER_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EIO, errno.EROFS, errno.EACCES, errno.EPERM}


def _one_line(exc) -> str:
    """The exception's message on one line (some libraries write several), with its notes
    (e.g. where the output of a failed run went)."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return "; ".join([text, *(" ".join(str(n).split()) for n in getattr(exc, "__notes__", ()))])


def _os_error_text(exc: OSError) -> str:
    """'PATH: reason' for an OSError about a file (PermissionError, IsADirectoryError...)."""
    name = exc.filename if exc.filename2 is None else f"{exc.filename} -> {exc.filename2}"
    notes = "".join(f"; {n}" for n in getattr(exc, "__notes__", ()))
    return f"{name}: {exc.strerror or _one_line(exc)}{notes}"


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that the command cleans up as on Ctrl-C."""


EXIT_TERMINATED = 128 + signal.SIGTERM


_MAIN_PID = os.getpid()


def _on_sigterm(signum, frame):
    if os.getpid() != _MAIN_PID:  # a forked worker (a pool): die as SIGTERM says, quietly
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGTERM)
        return
    raise Terminated()


@contextlib.contextmanager
def _signals():
    """SIGTERM ends the command like Ctrl-C (its temporary outputs removed), and SIGXFSZ (a
    file-size limit, ``ulimit -f``) is ignored so that the write fails with EFBIG, which is
    reported, instead of killing the process."""
    global _MAIN_PID
    _MAIN_PID = os.getpid()
    saved = {}
    try:
        for sig, handler in ((signal.SIGTERM, _on_sigterm), (getattr(signal, "SIGXFSZ", None), signal.SIG_IGN)):
            if sig is not None:
                saved[sig] = signal.signal(sig, handler)
    except ValueError:  # not the main thread: leave the signals alone
        pass
    try:
        yield
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)


def guarded(prog: str, func, *args) -> int:
    """``func(*args)`` as a command: its return value as the exit code, or every failure as one
    line on stderr with exit code 2 (the user's input) or 1 (a bug, with a hint to report it;
    the traceback only with VMENV_DEBUG=1).  Broken pipes propagate (see :func:`main`)."""
    from ..errors import InputError, SimulationError

    try:
        with _signals():
            return int(func(*args) or 0)
    except BrokenPipeError:
        raise
    except (UserError, InputError) as exc:
        print(f"{prog}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USER
    except SimulationError as exc:  # the scene cannot be simulated: its fault, not vmenv's
        print(f"{prog}: error: the run failed: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USER
    except OSError as exc:
        if exc.filename is None and not isinstance(exc, FileNotFoundError) and exc.errno not in _USER_ERRNOS:
            return _bug(prog, exc)  # not about the user's files or disk: a bug
        print(f"{prog}: error: {_os_error_text(exc) if exc.filename else _one_line(exc)}", file=sys.stderr)
        return EXIT_USER
    except Terminated:
        print(f"{prog}: terminated (SIGTERM)", file=sys.stderr)
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # noqa: BLE001 - the one place where any failure becomes one line
        return _bug(prog, exc)


def _bug(prog, exc) -> int:
    if os.environ.get(DEBUG_VARIABLE, "") not in ("", "0"):
        import traceback

        traceback.print_exception(exc, file=sys.stderr)
    print(f"{prog}: internal error: {type(exc).__name__}: {_one_line(exc)} ({REPORT_HINT})", file=sys.stderr)
    return EXIT_BUG


from .outdir import OutputDir  # noqa: E402  (needs UserError, defined above)


def add_out_arguments(p, default, what="output folder"):
    """``--out`` and ``--overwrite``, the same for every command that writes a folder."""
    p.add_argument("--out", default=default, help=f"{what} (default: {default}); must be empty or new")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a non-empty --out folder (the new outputs are swapped in at the end)")


def version_text(prog: str) -> str:
    """``PROG VERSION`` and the git commit when vmenv runs from a checkout (``--version``)."""
    from .._version import __version__
    from ..data.provenance import git_commit

    git = git_commit()
    where = "" if git["commit"] is None else f" (commit {git['commit'][:12]}{', modified' if git['dirty'] else ''})"
    return f"{prog} {__version__}{where}"


class VersionAction(argparse.Action):
    """``--version``: print :func:`version_text` and exit (the text is made only when asked)."""

    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS,
                         help="print the version (and git commit) and exit", **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        print(version_text(parser.prog))
        parser.exit()


def chosen_command(argv, commands):
    """The subcommand an argument list runs: its first word if that is one, else None (the
    top-level options take no value, so the first word that is not an option is the command)."""
    first = next((a for a in argv if not a.startswith("-")), None)
    return first if first in commands else None


def build_parser(commands=None):
    """The parser; ``commands``: the subcommands whose arguments are added (default: all).  The
    others are listed with their help but their modules are not imported, so ``vmenv --help``
    and ``vmenv run --help`` import no other subcommand's dependencies."""
    parser = argparse.ArgumentParser(prog="vmenv", description="Heterogeneous 2D vertex-model engine.")
    parser.add_argument("--version", action=VersionAction)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        if commands is None or name in commands:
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
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(commands=[chosen_command(argv, SUBCOMMANDS)])
    args = parser.parse_args(argv)
    return guarded(f"vmenv {args.command}", lambda: importlib.import_module(args._module).run(args))


if __name__ == "__main__":
    sys.exit(main())
