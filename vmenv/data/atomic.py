"""Atomic file writing: the one way the project replaces a file.

A writer that goes straight onto its target leaves, when it is killed half way, a file that
is neither the old one nor the new one.  Every writer of the project instead writes a
temporary file in the same directory (same file system, so the rename is atomic) and then
``os.replace``\\ s the target with it: a reader, or a run killed at any moment, sees the old
file or the new one, never a mix.

* :func:`atomic_path` -- a context manager giving the temporary path to write to; the target
  is replaced when the block ends without an exception, and the temporary file removed when
  it raises.  For writers that take a path (``np.savez``, ``fig.savefig``, h5netcdf...).
* :func:`write_text`, :func:`savez`, :func:`savefig` -- the common cases in one call.
* :func:`write_json` (from :mod:`vmenv.data.jsonio`) -- standard JSON, atomically.

A killed writer can leave its temporary file behind (``.NAME.PID.XXXX.tmpSUFFIX``, hidden,
next to the target); it never takes the target's name.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import uuid
from pathlib import Path

__all__ = ["atomic_path", "ensure_room", "file_error", "temporary_name", "write_text", "savez", "savefig", "write_json"]


def temporary_name(path) -> Path:
    """A fresh hidden name beside ``path`` that keeps its suffix (matplotlib picks the format
    from it, numpy's savez appends ``.npz`` without it)."""
    path = Path(path)
    return path.with_name(f".{path.stem}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp{path.suffix}")


def _fsync(path):
    """Flush the temporary file to disk before the rename, so that the rename cannot reach
    the disk before the data (a crash would then leave an empty file under the target's name)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems refuse fsync on a read-only descriptor: best effort
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path, *, mkdir=True):
    """Write to the yielded temporary path; on success it replaces ``path`` atomically.

    Parameters
    ----------
    path : str or Path
        The target.  An existing directory there is an error (``IsADirectoryError``), found
        before anything is written.
    mkdir : bool
        Create the parent directories if missing.

    Examples
    --------
    >>> with atomic_path("tissue.npz") as tmp:          # doctest: +SKIP
    ...     np.savez(tmp, **arrays)
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(21, "is a directory, not a file", str(path))
    if mkdir:
        path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_name(path)
    try:
        yield tmp
        _fsync(tmp)
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if exc.filename is None:  # a full disk inside numpy, zipfile or matplotlib: say which file
            raise file_error(exc, path) from exc
        raise
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


ROOM_MARGIN = 1 << 18  # bytes kept free beyond a write's own: HDF5 adds metadata (a few kB) when it closes a file


def ensure_room(path, nbytes: int, *, name=None):
    """Raise an OSError naming ``path`` -- ENOSPC (disk or quota full) or EFBIG (the file-size
    limit, ``ulimit -f``) -- unless ``nbytes`` more bytes (plus :data:`ROOM_MARGIN`) fit.

    HDF5 cannot recover from a failed write: the library is left in a state where closing the
    file, or the interpreter's exit, crashes the process (SIGSEGV).  Its writers therefore
    check before each write that it will fit.  Another process filling the disk between the
    check and the write is not covered.  ``name`` is the file named in the error (default
    ``path``; e.g. the target of a temporary file)."""
    import resource

    path = Path(path)
    need = int(nbytes) + ROOM_MARGIN
    folder = path.parent if not path.is_dir() else path
    try:
        st = os.statvfs(folder)
    except OSError:
        return
    if st.f_bavail * st.f_frsize < need:
        raise OSError(errno.ENOSPC, f"{os.strerror(errno.ENOSPC)} ({st.f_bavail * st.f_frsize:,} bytes free, "
                      f"about {need:,} needed)", str(name or path))
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if limit != resource.RLIM_INFINITY:
        size = path.stat().st_size if path.is_file() else 0
        if size + need > limit:
            raise OSError(errno.EFBIG, f"{os.strerror(errno.EFBIG)} (the file-size limit, ulimit -f, is {limit:,} "
                          "bytes)", str(name or path))


def file_error(exc: BaseException, path) -> OSError:
    """``exc`` (an OSError without a file name, or an h5py error whose text carries the errno)
    as an OSError naming ``path``: a full disk (ENOSPC), a quota, a file-size limit (EFBIG)
    or an I/O error then reads "PATH: No space left on device"."""
    code = getattr(exc, "errno", None)
    if code is None:
        m = re.search(r"errno = (\d+)", str(exc))
        code = int(m.group(1)) if m else None
    if code is None:  # no errno to go by: keep the library's words
        return OSError(errno.EIO, " ".join(str(exc).split()) or type(exc).__name__, str(path))
    return OSError(code, os.strerror(code), str(path))


def write_text(path, text: str, *, encoding="utf-8") -> Path:
    """Write ``text`` to ``path`` atomically; returns the path."""
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "x", encoding=encoding) as f:
            f.write(text)
    return path


def savez(path, **arrays) -> Path:
    """``numpy.savez(path, **arrays)``, atomically (``.npz`` appended to ``path`` if missing,
    as numpy does); returns the path written."""
    import numpy as np

    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    with atomic_path(path) as tmp:
        np.savez(tmp, **arrays)
    return path


def savefig(fig, path, **kwargs) -> Path:
    """``fig.savefig(path, **kwargs)``, atomically; the format comes from the suffix of
    ``path`` (or ``format=``).  Returns the path."""
    path = Path(path)
    if "format" not in kwargs and path.suffix:
        kwargs["format"] = path.suffix[1:]
    with atomic_path(path) as tmp:
        fig.savefig(tmp, **kwargs)
    return path


def write_json(path, obj, *, indent=2, default=None) -> Path:
    """Standard JSON, atomically: see :func:`vmenv.data.jsonio.write_json`."""
    from .jsonio import write_json as _write_json

    return _write_json(path, obj, indent=indent, default=default)


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` of this machine still runs (a lock or a temporary output whose
    writer is gone may be taken over or cleaned)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, owned by someone else
        return True
    return True
