"""The ``--out`` folder of a command: written whole, replaced only if vmenv wrote it.

Every folder a command writes carries a manifest, ``.vmenv-output.json`` (the command, the
vmenv version, the files written, whether the run completed).  ``--overwrite`` replaces a
folder only if its manifest is valid and lists every file in it; it never replaces ``.``,
``..``, ``/``, a home folder, an ancestor of any of these, or a folder holding (or above) one
of the run's own inputs.  A user's own folder is therefore never deleted, whatever
``--out`` says.

How a folder is replaced, so that a kill at any moment loses nothing:

1. the new output is written into a hidden sibling ``.NAME.vmenv-PID-XXXXXXXX.new`` (its
   manifest names the target, the pid and ``complete = false``);
2. on success it is swapped with the target by one ``renameat2(RENAME_EXCHANGE)`` (Linux),
   then the old output, now under the hidden name, is removed.  Where the exchange is not
   supported, the documented two-step is used: target -> ``.NAME.vmenv-PID-XXXXXXXX.old``,
   then new -> target;
3. on a failure (a run that fails, a full disk...) the new output goes beside the old one,
   to ``NAME.failed`` (replacing an earlier failed output of vmenv only), and the message
   says where; an interruption (Ctrl-C, SIGTERM) drops it.

Recovery: every command opening a target first looks at the hidden siblings of that target
whose name and manifest show they are vmenv's and whose writer is dead: if the target is
missing (a kill between the two renames), the completed new output, else the old one, is
renamed back to it; the others are removed.  An in-place run (the folder was new or empty)
writes straight into the target, so an interrupted run keeps what it wrote (every
completed trajectory frame).
"""

from __future__ import annotations

import contextlib
import errno
import fnmatch
import json
import os
import re
import shutil
import sys
import uuid
from pathlib import Path

from ..data.atomic import pid_alive
from . import UserError

MANIFEST = ".vmenv-output.json"
MANIFEST_FORMAT = "vmenv-output"
# temporary files of vmenv.data.atomic writers (".NAME.PID.XXXXXXXX.tmpSUFFIX"): a killed writer's litter
_ATOMIC_TMP = re.compile(r"^\..+\.\d+\.[0-9a-f]{8}\.tmp[^/]*$")
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _litter_re(name):
    return re.compile(rf"^\.{re.escape(name)}\.vmenv-(\d+)-[0-9a-f]{{8}}\.(new|old)$")


def _default_command():
    argv = [Path(sys.argv[0]).name if sys.argv and sys.argv[0] else "vmenv"] + sys.argv[1:2]
    return " ".join(a for a in argv if not a.startswith("-"))


def read_manifest(folder):
    """The manifest of ``folder`` as a dict, or None if it has none or an invalid one."""
    p = Path(folder) / MANIFEST
    try:
        if p.is_symlink() or not p.is_file() or p.stat().st_size > 1 << 24:
            return None
        m = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(m, dict) or m.get("format") != MANIFEST_FORMAT or not isinstance(m.get("files"), list) \
            or not all(isinstance(x, str) for x in m["files"] + list(m.get("expected", []))):
        return None
    return m


def _entries(folder):
    """Every file, folder and link under ``folder`` (relative, links not followed)."""
    out = []
    for root, dirs, files in os.walk(folder, followlinks=False):
        rel = Path(root).relative_to(folder)
        out += [(rel / n).as_posix() for n in dirs + files]
    return out


def _foreign_entries(folder, manifest):
    """Entries of ``folder`` that its manifest does not account for (the command's expected
    patterns count only for a run killed before it listed its files)."""
    files = set(manifest["files"])
    parents = {p.as_posix() for f in files for p in Path(f).parents if str(p) != "."}
    expected = [] if manifest.get("listed", True) else list(manifest.get("expected", []))
    return [e for e in _entries(folder) if e != MANIFEST and e not in files and e not in parents
            and not any(fnmatch.fnmatchcase(e, pat) for pat in expected) and not _ATOMIC_TMP.match(Path(e).name)]



def _exchange(a, b) -> bool:
    """Swap the paths ``a`` and ``b`` atomically (Linux renameat2); False if not supported here."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _protected(target: Path, inputs):
    """Why replacing ``target`` (resolved) could destroy what the user owns, or None."""
    cwd = Path.cwd().resolve()
    homes = {Path.home().resolve()}
    with contextlib.suppress(ImportError, KeyError, OSError):
        import pwd

        homes |= {Path(p.pw_dir).resolve() for p in pwd.getpwall() if p.pw_dir not in ("", "/")}
    if target == cwd or target in cwd.parents:
        return "it is the current folder or one of its parents"
    if target == Path(target.anchor):
        return "it is the root of the file system"
    for h in homes:
        if target == h or target in h.parents:
            return f"it is a home folder ({h}) or one of its parents"
    for p in inputs:
        p = Path(p).resolve()
        if p == target or target in p.parents:
            return f"it holds {p}, an input of this run"
    return None


class OutputDir:
    """The ``--out`` folder of a command (see the module docstring).

    Parameters
    ----------
    path : str or Path
        The target folder.
    overwrite : bool
        Replace a non-empty target that vmenv wrote.
    option : str
        The option named in messages.
    inputs : iterable of paths
        The run's input files: a target holding one of them is never replaced.
    command : str, optional
        Recorded in the manifest (default: the program and subcommand).
    expected : iterable of str
        Glob patterns of the files the command writes, recorded in the manifest from the
        start, so that a folder of a run killed before its end (no file list yet) can be
        replaced.

    Use it as a context manager: the block writes into :attr:`path`; on success the output
    is committed at :attr:`target`; on an error it is kept beside an older output
    (:attr:`failed`), and on an interruption dropped.
    """

    def __init__(self, path, *, overwrite=False, option="--out", inputs=(), command=None, expected=()):
        self.target = Path(path)
        self.option = option
        self.command = command or _default_command()
        self.expected = list(expected)
        self.failed = None
        if self.target.is_symlink():
            raise UserError(f"{option} {self.target}: is a symbolic link; give the folder itself")
        if self.target.exists() and not self.target.is_dir():
            raise UserError(f"{option} {self.target}: is a file, not a folder")
        with contextlib.suppress(OSError):
            recover(self.target)
        nonempty = self.target.is_dir() and any(self.target.iterdir())
        if nonempty and not overwrite:
            raise UserError(f"{option} {self.target}: the folder is not empty (an earlier run?); pass --overwrite "
                            "to replace it, or choose another folder")
        if nonempty:
            self._check_replaceable(inputs)
        try:
            if nonempty:
                self.path = self.target.with_name(f".{self.target.name}.vmenv-{os.getpid()}-{uuid.uuid4().hex[:8]}.new")
                self.path.mkdir(mode=0o755)
            else:
                self.target.mkdir(parents=True, exist_ok=True)
                self.path = self.target
            self._write_manifest(self.path, complete=False, listed=False)
        except OSError as exc:
            raise UserError(f"{option} {self.target}: cannot create the folder ({exc.strerror or exc})") from None
        if not os.access(self.path, os.W_OK | os.X_OK):
            raise UserError(f"{option} {self.target}: the folder is not writable")

    def _check_replaceable(self, inputs):
        where = f"{self.option} {self.target}: refusing to replace it"
        why = _protected(self.target.resolve(), inputs)
        if why:
            raise UserError(f"{where}: {why}; choose another folder")
        manifest = read_manifest(self.target)
        if manifest is None:
            raise UserError(f"{where}: vmenv did not write it (no valid {MANIFEST}); remove it yourself or choose "
                            "another folder")
        foreign = _foreign_entries(self.target, manifest)
        if foreign:
            more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
            raise UserError(f"{where}: it holds {foreign[0]}{more}, which vmenv did not write (not in its {MANIFEST}); "
                            "remove it yourself or choose another folder")

    @property
    def swapping(self) -> bool:
        return self.path != self.target

    def _write_manifest(self, folder, *, complete, failed=False, listed=True):
        import socket

        from .._version import __version__
        from ..data.atomic import write_json

        files = sorted(e for e in _entries(folder) if e != MANIFEST and (Path(folder) / e).is_file()
                       and not _ATOMIC_TMP.match(Path(e).name))
        write_json(Path(folder) / MANIFEST, {
            "format": MANIFEST_FORMAT, "command": self.command, "vmenv_version": __version__,
            "target": self.target.name, "pid": os.getpid(), "host": socket.gethostname(),
            "complete": bool(complete), "failed": bool(failed), "listed": bool(listed), "files": files,
            "expected": self.expected})

    def commit(self):
        """Put the new outputs at the target (an old output of vmenv, if any, is removed)."""
        self._write_manifest(self.path, complete=True)
        if self.swapping:
            _replace(self.path, self.target)
            self.path = self.target

    def keep_failed(self):
        """A failed run: its output goes beside the target's (``NAME.failed``), the target stays as it
        was; in place (no older output) it stays where it is.  Returns where it is."""
        self._write_manifest(self.path, complete=False, failed=True)
        if not self.swapping:
            return self.target
        failed = self.target.with_name(self.target.name + ".failed")
        for n in range(1, 100):
            if not (failed.exists() or failed.is_symlink()):
                os.rename(self.path, failed)
                break
            m = read_manifest(failed) if failed.is_dir() and not failed.is_symlink() else None
            if m is not None and not _foreign_entries(failed, m):
                _replace(self.path, failed)
                break
            failed = self.target.with_name(f"{self.target.name}.failed-{n}")
        else:
            return self.path
        self.failed = self.path = failed
        return failed

    def discard(self):
        """Drop the new outputs of an interrupted command; the target stays as it was."""
        if self.swapping:
            shutil.rmtree(self.path, ignore_errors=True)
            self.path = self.target

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        """Commit on success; keep a failed run's output beside the old one (and say where in
        the error); drop an interrupted one."""
        if exc_type is None:
            try:
                self.commit()
            except BaseException:  # e.g. a full disk while writing the manifest: the old output stays
                self.discard()
                raise
        elif issubclass(exc_type, (KeyboardInterrupt, SystemExit)):
            if self.swapping:
                self.discard()
            else:
                with contextlib.suppress(OSError):
                    self._write_manifest(self.path, complete=False, failed=True)
        else:
            try:
                where = self.keep_failed()
            except OSError:
                self.discard()
                where = None
            if where is not None and self.failed is not None and exc is not None:
                exc.add_note(f"{self.target} is unchanged; the output of this failed run is in {where}")
        return False


def _replace(new: Path, target: Path):
    """Make ``new`` the ``target`` folder (which exists), then remove the old one."""
    if _exchange(new, target):
        shutil.rmtree(new, ignore_errors=True)
        return
    # two renames: a kill between them leaves the target missing, which recover() repairs
    old = target.with_name(f".{target.name}.vmenv-{os.getpid()}-{uuid.uuid4().hex[:8]}.old")
    os.rename(target, old)
    os.rename(new, target)
    shutil.rmtree(old, ignore_errors=True)


def _litter(target: Path):
    """vmenv's hidden siblings of ``target`` whose writer is dead: [(path, kind, manifest)]."""
    pattern = _litter_re(target.name)
    out = []
    for p in target.parent.iterdir() if target.parent.is_dir() else ():
        m = pattern.match(p.name)
        if not m or p.is_symlink() or not p.is_dir() or (int(m.group(1)) != os.getpid() and pid_alive(int(m.group(1)))):
            continue
        manifest = read_manifest(p)
        if manifest is None or manifest.get("target") != target.name or _foreign_entries(p, manifest):
            continue  # not provably ours: left alone
        out.append((p, m.group(2), manifest))
    return out


def recover(target) -> list:
    """Repair what a killed command left around ``target`` (see the module docstring);
    returns the paths removed or renamed."""
    target = Path(target)
    found = _litter(target)
    done = []
    if not (target.exists() or target.is_symlink()):
        best = [p for p, kind, m in found if kind == "new" and m.get("complete")] + \
               [p for p, kind, m in found if kind == "old"]
        if best:
            os.rename(best[0], target)
            done.append(best[0])
            found = [f for f in found if f[0] != best[0]]
    for p, _, _ in found:
        shutil.rmtree(p, ignore_errors=True)
        done.append(p)
    return done
