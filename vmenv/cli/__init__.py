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
:class:`OutputDir`: a non-empty folder is refused unless ``--overwrite``, and then the new
output is written beside it and swapped in at the end, so old and new outputs never mix.  Output piped to a reader that stops early
(``vmenv observables t.npz --json | head``) ends the command quietly with exit code 141,
as a program killed by SIGPIPE does.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import os
import shutil
import sys
import tempfile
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


# the machine's state, not vmenv's: a full disk or quota, a file too large for the limit, a
# read-only file system, no permission (even when the library reporting it names no file)
_USER_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EACCES, errno.EPERM}


def _one_line(exc) -> str:
    """The exception's message on one line (some libraries write several)."""
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _os_error_text(exc: OSError) -> str:
    """'PATH: reason' for an OSError about a file (PermissionError, IsADirectoryError...)."""
    name = exc.filename if exc.filename2 is None else f"{exc.filename} -> {exc.filename2}"
    return f"{name}: {exc.strerror or _one_line(exc)}"


def guarded(prog: str, func, *args) -> int:
    """``func(*args)`` as a command: its return value as the exit code, or every failure as one
    line on stderr with exit code 2 (the user's input) or 1 (a bug, with a hint to report it;
    the traceback only with VMENV_DEBUG=1).  Broken pipes propagate (see :func:`main`)."""
    from ..errors import InputError, SimulationError

    try:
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


class OutputDir:
    """The ``--out`` folder of a command, so that a run never leaves old and new outputs mixed.

    A missing or empty folder is written in place (an interrupted run leaves what it wrote,
    e.g. every completed trajectory frame).  A non-empty one is refused unless ``overwrite``;
    with it, the outputs go to a fresh hidden folder beside it, which :meth:`commit` swaps in
    at the end (:meth:`discard` drops it and leaves the old folder as it was).  A path that is
    a file, or a folder that cannot be written, is a :class:`UserError`.
    """

    def __init__(self, path, *, overwrite=False, option="--out"):
        self.target = Path(path)
        if self.target.exists() and not self.target.is_dir():
            raise UserError(f"{option} {self.target}: is a file, not a folder")
        nonempty = self.target.is_dir() and any(self.target.iterdir())
        if nonempty and not overwrite:
            raise UserError(f"{option} {self.target}: the folder is not empty (an earlier run?); pass --overwrite "
                            "to replace it, or choose another folder")
        try:
            if nonempty:
                self.path = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.", suffix=".new", dir=self.target.parent))
                os.chmod(self.path, 0o755)  # mkdtemp makes it private; the output folder is not
            else:
                self.target.mkdir(parents=True, exist_ok=True)
                self.path = self.target
        except OSError as exc:
            raise UserError(f"{option} {self.target}: cannot create the folder ({exc.strerror or exc})") from None
        if not os.access(self.path, os.W_OK | os.X_OK):
            raise UserError(f"{option} {self.target}: the folder is not writable")

    @property
    def swapping(self) -> bool:
        return self.path != self.target

    def commit(self):
        """Put the new outputs at the target (the old folder, if any, is removed)."""
        if not self.swapping:
            return
        old = self.target.with_name(f".{self.target.name}.{os.getpid()}.old")
        os.replace(self.target, old)
        os.replace(self.path, self.target)
        shutil.rmtree(old, ignore_errors=True)
        self.path = self.target

    def discard(self):
        """Drop the new outputs of a failed command; the target stays as it was."""
        if self.swapping:
            shutil.rmtree(self.path, ignore_errors=True)
            self.path = self.target

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        """Commit on success; on a failure drop what a swapped run wrote (an in-place one keeps
        it: nothing older was there to mix with)."""
        if exc_type is None:
            self.commit()
        else:
            self.discard()
        return False


def add_out_arguments(p, default, what="output folder"):
    """``--out`` and ``--overwrite``, the same for every command that writes a folder."""
    p.add_argument("--out", default=default, help=f"{what} (default: {default}); must be empty or new")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a non-empty --out folder (the new outputs are swapped in at the end)")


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
    return guarded(f"vmenv {args.command}", lambda: importlib.import_module(args._module).run(args))


if __name__ == "__main__":
    sys.exit(main())
