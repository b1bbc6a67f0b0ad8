"""Opening files a user was given: the one place every reader checks what it is about to read.

A crafted file must not turn a reader against its user: an HDF5/netCDF file can point its
datasets at other local files (external raw storage, virtual datasets, external links) and a
reader that follows them copies those files into its results; a FIFO or a device blocks a
reader forever; a few bytes can declare a terabyte array.  Every reader of the project opens
its input through these functions:

* :func:`regular_file` -- the path must be a regular file (``os.stat``, which never blocks on
  a FIFO); symlinks to regular files are fine, to anything else refused.
* :func:`check_hdf5` -- walks every object of an HDF5 file (without taking a file lock) and
  refuses links that are not hard links, external raw storage, virtual datasets and declared
  sizes larger than the file can hold (uncompressed) or than :data:`MAX_ARRAY_BYTES`.
* :func:`read_npz` -- the arrays of an ``.npz`` archive without pickles, each member's
  declared size checked against :data:`MAX_ARRAY_BYTES` and against what the archive holds
  before anything is decompressed (a zip bomb is refused, not inflated).

Each refusal is an :class:`vmenv.errors.InputError` naming the file and the object.
"""

from __future__ import annotations

import io
import os
import stat
import zipfile
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = ["MAX_ARRAY_BYTES", "regular_file", "check_hdf5", "open_unlocked", "read_npz"]

MAX_ARRAY_BYTES = 4 * 2**30  # one array a reader may allocate (4 GiB: far above any tissue or run we write)
MAX_NPZ_MEMBERS = 4096
_SLACK = 1 << 20  # uncompressed HDF5 data may declare this much more than the file holds (fill values)


def _kind(mode) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def regular_file(path) -> Path:
    """``path`` as a Path if it is a regular file (or a symlink to one).

    Raises FileNotFoundError if it is missing and InputError if it is a folder, a FIFO, a
    device or a socket (reading those blocks or never ends)."""
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise FileNotFoundError(2, "no such file", str(path)) from None
    except OSError as exc:
        raise InputError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):
        what = _kind(st.st_mode)
        raise InputError(f"{path}: is {what}, not a file" if what == "a folder"
                         else f"{path}: is {what}, not a regular file; refusing to read it")
    return path


def _dataset_problem(ds, file_size):
    """Why the dataset ``ds`` may not be read, or None."""
    if ds.is_virtual:
        return "is a virtual dataset (its data lives in other files)"
    plist = ds.id.get_create_plist()
    if plist.get_external_count() > 0:
        return "stores its data in an external file"
    n = int(np.prod(ds.shape, dtype=object)) if ds.shape else 1
    declared = n * ds.dtype.itemsize
    if declared > MAX_ARRAY_BYTES:
        return f"declares {declared:,} bytes, more than the {MAX_ARRAY_BYTES:,} a reader allocates"
    if plist.get_nfilters() == 0 and declared > file_size + _SLACK:
        return f"declares {declared:,} uncompressed bytes in a file of {file_size:,}"
    return None


def check_hdf5(path, h5file=None) -> Path:
    """Refuse an HDF5 file whose objects point outside it or declare more than it can hold.

    Parameters
    ----------
    path : str or Path
        The file (checked to be a regular file first).
    h5file : h5py.File, optional
        An already open handle of it (else it is opened read-only, without a file lock).

    Returns
    -------
    Path

    Raises
    ------
    InputError
        Naming the file and the link or dataset: a soft or external link, external raw
        storage, a virtual dataset, or a declared size beyond the file's or
        :data:`MAX_ARRAY_BYTES`.
    """
    import h5py

    path = regular_file(path)
    file_size = os.stat(path).st_size
    f = h5file
    if f is None:
        try:
            f = open_unlocked(h5py.File, path)
        except OSError as exc:
            raise InputError(f"{path}: not a readable netCDF-4/HDF5 file ({' '.join(str(exc).split())})") from None
    try:
        _walk(f, path, file_size)
    except InputError:
        raise
    except (KeyError, OSError, RuntimeError, ValueError, TypeError) as exc:  # a damaged file, in h5py's words
        raise InputError(f"{path}: not a readable netCDF-4/HDF5 file ({type(exc).__name__}: "
                         f"{' '.join(str(exc).split())})") from None
    finally:
        if h5file is None:
            f.close()
    return path


def open_unlocked(opener, path, **kwargs):
    """``opener(path, "r", locking=False, **kwargs)`` (h5py.File, h5netcdf.File): a reader that
    takes no HDF5 file lock never blocks a writer.  HDF5 shares one handle per file within a
    process and refuses a second open with other locking flags; then the file is opened
    with the flags of the first."""
    try:
        return opener(path, "r", locking=False, **kwargs)
    except OSError as exc:
        if "locking flag values don't match" not in str(exc):
            raise
        return opener(path, "r", **kwargs)


def _walk(group, path, file_size):
    import h5py

    todo = [group]
    while todo:
        g = todo.pop()
        for name in g:
            link = g.get(name, getlink=True)
            full = f"{g.name.rstrip('/')}/{name}"
            if isinstance(link, h5py.ExternalLink):
                raise InputError(f"{path}: {full} is an external link to {link.filename}:{link.path}; refusing to "
                                 "follow it")
            if isinstance(link, h5py.SoftLink):
                raise InputError(f"{path}: {full} is a soft link to {link.path}; the files vmenv reads have none")
            obj = g[name]
            if isinstance(obj, h5py.Group):
                todo.append(obj)
            elif isinstance(obj, h5py.Dataset):
                why = _dataset_problem(obj, file_size)
                if why:
                    raise InputError(f"{path}: dataset {full} {why}; refusing to read it")


def _npy_bytes(zf, info):
    """Declared size (bytes) of the array in one .npy member, read from its header only."""
    with zf.open(info) as m:
        version = np.lib.format.read_magic(m)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(m)
        else:
            shape, _, dtype = np.lib.format.read_array_header_2_0(m)
    if dtype.hasobject:
        raise ValueError(f"member {info.filename} holds Python objects (pickles are never loaded)")
    return int(np.prod(shape, dtype=object)) * dtype.itemsize


def read_npz(path) -> dict:
    """Every array of a ``.npz`` archive, as a dict, without pickles and within bounds.

    The file is opened with ``O_NONBLOCK`` and checked to be a regular file on the open
    descriptor (a FIFO swapped in after a check cannot block it).  Before anything is
    decompressed, each member's declared uncompressed size must be at most
    :data:`MAX_ARRAY_BYTES`, their sum too, and each array's declared shape must fit in its
    member.

    Raises
    ------
    InputError
        Not a regular file, too many members or bytes, or an array larger than its member.
    ValueError, OSError, zipfile.BadZipFile...
        A damaged archive (the callers name the file).
    """
    path = regular_file(path)
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise InputError(f"{path}: is {_kind(mode)}, not a regular file; refusing to read it")
        os.set_blocking(fd, True)
        f = os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
    with f:
        if not zipfile.is_zipfile(f):
            f.seek(0)
            if f.read(6) == b"\x93NUMPY":
                raise ValueError("a single .npy array, not a .npz archive")
            raise zipfile.BadZipFile("not a zip archive")
        f.seek(0)
        with zipfile.ZipFile(f) as zf:
            infos = zf.infolist()
            if len(infos) > MAX_NPZ_MEMBERS:
                raise InputError(f"{path}: {len(infos)} members, more than {MAX_NPZ_MEMBERS}")
            total = sum(i.file_size for i in infos)
            if total > MAX_ARRAY_BYTES:
                raise InputError(f"{path}: declares {total:,} uncompressed bytes, more than the "
                                 f"{MAX_ARRAY_BYTES:,} a reader allocates (a zip bomb?)")
            for info in infos:
                if not info.filename.endswith(".npy"):
                    continue
                need = _npy_bytes(zf, info)
                if need > info.file_size:
                    raise InputError(f"{path}: member {info.filename} declares an array of {need:,} bytes in "
                                     f"{info.file_size:,}")
            out = {}
            for info in infos:
                if not info.filename.endswith(".npy"):
                    continue
                with zf.open(info) as m:
                    out[info.filename[:-4]] = np.lib.format.read_array(m, allow_pickle=False)
            return out
