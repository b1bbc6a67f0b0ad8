"""Layer 6: tissues and trajectories on disk.

Three formats, each for its own reader:

* **Tissue** -> ``.npz`` (:func:`save_tissue`, :func:`load_tissue`): every array that defines
  the tissue, in float64/int64, so forces and energies are bit-for-bit the same after a
  round trip.
* **Trajectory** -> netCDF-4 (:func:`save_trajectory`, :class:`TrajectoryWriter`,
  :func:`open_trajectory`, :func:`load_trajectory`): an xarray Dataset, written with the
  ``h5netcdf`` engine, readable by xarray, arviz, ncdump, ParaView's netCDF reader...
  Parameters, units and the gauge are attributes.  :class:`TrajectoryWriter` appends frames
  during a run (``integrate(..., on_save=writer)``) and flushes each one, so a run that is
  interrupted leaves a file with every completed frame.
* **VTK PolyData** -> ``.vtp`` (:func:`write_vtp`, :func:`write_vtp_series`) for ParaView.

Trajectory layout (``format = "vmenv-trajectory"``, ``format_version = 1``)
------------------------------------------------------------------------------

=====================  ==========================  ============================================
variable               dimensions                  meaning
=====================  ==========================  ============================================
``time``               (time)                      saved times (coordinate)
``vertices``           (time, vertex, xy)          positions, never wrapped into the box
``mean_pressure``      (time)                      ``<P_c>`` in the gauge of the run
``frame_topology``     (time)                      index of the topology in force at the frame
``target_area``        (time, cell)                target areas per frame (only gauge "zpg")
``K_A A0 K_L L0``      (cell)                      per-cell parameters (``A0`` as at the start)
``cell_types``         (cell)                      optional integer labels
``cell_size``          (topology, cell)            vertices of each cell, per topology
``cell_vertices``      (topology, half_edge)       CSR vertex lists (counter-clockwise)
``topology_start``     (topology)                  first frame of each topology
``line_tension``       (border_edge)               external tension on border edges
``border_velocity``    (border_vertex, xy)         imposed velocity ("driven" border); an
                                                   AffineFlow is stored as the attributes
                                                   ``border_velocity_gradient`` / ``_offset``
``t1_time`` ...        (t1), (t1, pair)            T1 events (when known)
=====================  ==========================  ============================================

Global attributes: ``border``, ``periodic``, ``box`` ([Lx, Ly] or empty), ``gamma``,
``gauge`` ("raw", "zpg" or the number P_g of a fixed gauge; files written before 0.x say
"none" for "raw"), ``gauge_pressure`` (``<K_A A0>`` of the stored parameters),
``method``, ``units_length`` / ``units_time`` / ``units_energy``, ``complete`` (1 once the
run finished), the run counters, and anything passed as ``attrs``.
"""

from __future__ import annotations

import contextlib
import os
import xml.etree.ElementTree as ET
import zipfile
import zlib
from pathlib import Path

import numpy as np

from . import atomic, safefile
from .. import validate
from ..errors import InputError, deprecated_alias
from ..tissue.tissue import AffineFlow, Tissue, build_topology

TISSUE_FORMAT = "vmenv-tissue"
TRAJECTORY_FORMAT = "vmenv-trajectory"
FORMAT_VERSION = 2  # 2: per-topology cell ids and sizes, so T2s and border T1s can change the counts
KNOWN_FORMAT_VERSIONS = (1, 2)  # what the readers understand; a newer file is refused, not misread
DEFAULT_UNITS = {"length": "model length unit", "time": "model time unit", "energy": "model energy unit"}

# quantity -> its powers of the run's length, time and energy units
DIMENSIONS = {
    "length": {"length": 1}, "time": {"time": 1}, "area": {"length": 2},
    "pressure": {"energy": 1, "length": -2}, "K_A": {"energy": 1, "length": -4}, "K_L": {"energy": 1, "length": -2},
    "tension": {"energy": 1, "length": -1}, "velocity": {"length": 1, "time": -1},
}
_PARAM_QUANTITY = {"K_A": "K_A", "A0": "area", "K_L": "K_L", "L0": "length"}


def _power(name, p):
    return name if p == 1 else f"{name}^{p}"


def dimension_text(quantity) -> str:
    """``"energy / length^4"``: the quantity's dimensions in words."""
    dims = DIMENSIONS[quantity]
    num = " ".join(_power(k, p) for k, p in dims.items() if p > 0) or "1"
    den = " ".join(_power(k, -p) for k, p in dims.items() if p < 0)
    return f"{num} / {den}" if den else num


def udunits(quantity, units) -> str | None:
    """The quantity's unit in UDUNITS syntax from the run's named ``units`` ({"length": "um",
    "energy": "nN um"} -> ``"(nN um)/um^2"`` for a pressure), or None when one of its
    dimensions has no named unit (model units)."""
    dims = DIMENSIONS[quantity]
    if not all(units.get(k) for k in dims):
        return None
    word = lambda k: units[k] if units[k].isidentifier() else f"({units[k]})"  # noqa: E731
    num = " ".join(_power(word(k), p) for k, p in dims.items() if p > 0) or "1"
    den = [_power(word(k), -p) for k, p in dims.items() if p < 0]
    if not den:
        return num
    return f"{num}/{den[0] if len(den) == 1 else '(' + ' '.join(den) + ')'}"


def unit_attributes(quantity, long_name, units=None) -> dict:
    """``units`` and ``long_name`` attributes of a variable: its UDUNITS unit when the run named
    its units, else the dimensionless "1" (every ``units`` attribute parses) with the model
    units' dimensions in the ``long_name``."""
    unit = udunits(quantity, units or {})
    if unit is None:
        return {"units": "1", "long_name": f"{long_name} [model units: {dimension_text(quantity)}]"}
    return {"units": unit, "long_name": long_name}


# -- tissues ----------------------------------------------------------------------------------
def _check_plain_tissue(t, what):
    if not isinstance(t, Tissue):
        raise InputError(f"{what} supports planar vmenv.Tissue objects, got {type(t).__name__}")
    if callable(t.border_velocity) and not isinstance(t.border_velocity, AffineFlow):
        raise InputError(
            f"{what}: the tissue's border_velocity is a callable v(r, t), which cannot be saved; "
            "evaluate it into an array (one row per border vertex), or give it as a vmenv.AffineFlow, "
            "before saving")


def tissue_arrays(t: Tissue) -> dict:
    """Every array needed to rebuild ``t`` exactly, as a dict of numpy arrays.

    Parameters
    ----------
    t : Tissue
        A planar tissue whose ``border_velocity`` (if any) is an array.

    Returns
    -------
    dict
        ``vertices``, ``cell_ptr``, ``cell_vertices``, ``box`` (empty if not periodic),
        ``border``, ``gamma``, ``K_A``, ``A0``, ``K_L``, ``L0``, ``line_tension``, and
        ``border_velocity`` / ``cell_types`` when present.
    """
    _check_plain_tissue(t, "save_tissue")
    topo = t.topology
    out = {
        "format": np.array(TISSUE_FORMAT),
        "format_version": np.array(FORMAT_VERSION),
        "vertices": np.asarray(t.vertices, dtype=np.float64),
        "cell_ptr": np.asarray(topo.ptr, dtype=np.int64),
        "cell_vertices": np.asarray(topo.idx, dtype=np.int64),
        "box": np.zeros(0) if t.box is None else np.asarray(t.box, dtype=np.float64),
        "border": np.array(t.border),
        "gamma": np.array(t.gamma, dtype=np.float64),
        "line_tension": np.asarray(t.line_tension, dtype=np.float64),
    }
    out.update({k: np.asarray(v, dtype=np.float64) for k, v in t.parameters().items()})
    if isinstance(t.border_velocity, AffineFlow):
        out["border_velocity_gradient"] = np.asarray(t.border_velocity.G)
        out["border_velocity_offset"] = np.asarray(t.border_velocity.v0)
    elif t.border_velocity is not None:
        out["border_velocity"] = np.asarray(t.border_velocity, dtype=np.float64)
    if t.cell_types is not None:
        out["cell_types"] = np.asarray(t.cell_types, dtype=np.int64)
    out["cell_ids"] = np.asarray(t.cell_ids, dtype=np.int64)
    out["vertex_ids"] = np.asarray(t.vertex_ids, dtype=np.int64)
    return out


def _affine_or(gradient, offset, array):
    """The border velocity stored as an AffineFlow's G and v0, else the stored array."""
    if gradient is None:
        return array
    return AffineFlow(np.reshape(np.asarray(gradient, dtype=np.float64), (2, 2)), np.asarray(offset).ravel())


def tissue_from_arrays(a, *, source="arrays") -> Tissue:
    """Rebuild a Tissue from the dict written by :func:`tissue_arrays`.

    Parameters
    ----------
    a : mapping of str to array
    source : str
        Name used in error messages (e.g. the file name).

    Returns
    -------
    Tissue
    """
    for key in ("vertices", "cell_ptr", "cell_vertices", "K_A", "A0", "K_L", "L0", "border"):
        if key not in a:
            raise InputError(f"{source}: not a vmenv tissue file (missing array {key!r})")
    ptr = _int_array(a, "cell_ptr", source)
    idx = _int_array(a, "cell_vertices", source)
    if ptr.ndim != 1 or ptr.size < 2 or ptr[0] != 0 or ptr[-1] != idx.size or np.any(np.diff(ptr) < 0):
        raise InputError(f"{source}: cell_ptr is not a valid CSR pointer for {idx.size} cell vertices")
    cells = [idx[ptr[c]:ptr[c + 1]] for c in range(ptr.size - 1)]
    box = np.asarray(a.get("box", np.zeros(0)), dtype=np.float64)
    try:
        return Tissue(
            a["vertices"], cells, box=None if box.size == 0 else box, K_A=a["K_A"], A0=a["A0"],
            K_L=a["K_L"], L0=a["L0"], border=_scalar(a, "border", str, source),
            line_tension=a.get("line_tension", 0.0),
            border_velocity=_affine_or(a.get("border_velocity_gradient"), a.get("border_velocity_offset"),
                                       a.get("border_velocity")), gamma=_scalar(a, "gamma", float, source, 1.0),
            cell_types=a.get("cell_types"), cell_ids=a.get("cell_ids"), vertex_ids=a.get("vertex_ids"))
    except (ValueError, TypeError) as exc:  # the Tissue's checks, or numpy refusing a stored array
        raise InputError(f"{source}: {exc}") from None


def _int_array(a, key, source):
    """A stored integer table (cell_ptr, cell_vertices) as int64, or an error naming it."""
    v = np.asarray(a[key])
    if v.ndim != 1 or not (np.issubdtype(v.dtype, np.integer) or v.size == 0):
        raise InputError(f"{source}: {key} must be a 1-D integer array, got shape {v.shape} dtype {v.dtype}")
    return v.astype(np.int64)


def _scalar(a, key, kind, source, default=None):
    """A stored 0-d value (border, gamma) as ``kind``, or an error naming it."""
    if key not in a:
        return default
    v = np.asarray(a[key])
    if v.ndim != 0 or (kind is str) != (v.dtype.kind in "US"):
        raise InputError(f"{source}: {key} must be a single {'string' if kind is str else 'number'}, "
                         f"got shape {v.shape} dtype {v.dtype}")
    return kind(v)


def save_tissue(path, t: Tissue) -> Path:
    """Save a tissue losslessly to a ``.npz`` file.

    Parameters
    ----------
    path : str or Path
        Destination; ``.npz`` is appended if missing (numpy's convention).
    t : Tissue

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    ValueError
        If the tissue's border velocity is a callable (it cannot be serialised).
    """
    arrays = tissue_arrays(t)
    return atomic.savez(path, **arrays)  # old file or new one, never a half-written one


def load_tissue(path, *, frame: int = -1) -> Tissue:
    """Load a tissue from a ``.npz`` tissue file or a frame of a netCDF trajectory.

    Parameters
    ----------
    path : str or Path
        A file written by :func:`save_tissue` (``.npz``) or a trajectory (``.nc``).
    frame : int
        For a trajectory, the frame to load (default: the last).

    Returns
    -------
    Tissue
    """
    path = _existing_file(path)
    if path.suffix == ".nc":
        ds = open_trajectory(path)
        try:
            return read_frame(ds, frame)
        finally:
            ds.close()
    try:
        arrays = _read_npz(path)
    except InputError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, KeyError) as exc:
        # truncated or empty files fail in zipfile, zlib or numpy, each in its own way
        raise InputError(f"{path}: not a readable .npz tissue file ({type(exc).__name__}: {exc})") from None
    fmt = str(arrays.get("format", ""))
    if fmt != TISSUE_FORMAT:
        raise InputError(f"{path}: not a vmenv tissue file (format {fmt!r}, expected {TISSUE_FORMAT!r})")
    _check_format_version(arrays.get("format_version"), path)
    return tissue_from_arrays(arrays, source=str(path))


def _check_format_version(value, source):
    """A file's ``format_version`` is one this reader knows (absent: the first files, version 1)."""
    if value is None:
        return
    v = np.asarray(value)
    if v.ndim != 0 or v.dtype.kind not in "iu" or int(v) not in KNOWN_FORMAT_VERSIONS:
        shown = v.tolist() if v.size <= 4 else f"an array of shape {v.shape}"
        raise InputError(f"{source}: format_version {shown!r} is not one this vmenv reads "
                         f"({', '.join(map(str, KNOWN_FORMAT_VERSIONS))}); a file from a newer vmenv needs that version")


def _read_npz(path):
    return safefile.read_npz(path)


def _existing_file(path) -> Path:
    """``path`` as a Path: FileNotFoundError if missing, InputError if it is a folder, a FIFO
    or a device (see :func:`vmenv.data.safefile.regular_file`)."""
    return safefile.regular_file(path)


# -- trajectories -----------------------------------------------------------------------------
def _static_variables(t: Tissue, units=None):
    """(name, dims, values, attrs) of the per-run constants of a trajectory."""
    out = []
    for name, values in t.parameters().items():
        out.append((name, ("cell",), values, unit_attributes(_PARAM_QUANTITY[name], f"{name} per cell", units)))
    if t.cell_types is not None:
        out.append(("cell_types", ("cell",), np.asarray(t.cell_types, dtype=np.int64), {"long_name": "cell type"}))
    out.append(("cell_ids", ("cell",), np.asarray(t.cell_ids, dtype=np.int64),
                {"long_name": "persistent id of each starting cell (the columns of every (cell) variable)"}))
    out.append(("vertex_ids", ("vertex",), np.asarray(t.vertex_ids, dtype=np.int64),
                {"long_name": "persistent id of each starting vertex (the rows of vertices)"}))
    if t.border_segments.shape[0]:
        out.append(("line_tension", ("border_edge",), np.asarray(t.line_tension, dtype=np.float64),
                    unit_attributes("tension", "external tension of each border edge", units)))
    if t.border_velocity is not None and not isinstance(t.border_velocity, AffineFlow):
        out.append(("border_velocity", ("border_vertex", "xy"), np.asarray(t.border_velocity, dtype=np.float64),
                    unit_attributes("velocity", "imposed velocity of each border vertex", units)))
    return out


def _global_attrs(t: Tissue, *, gauge, method, units, attrs):
    from .._version import __version__
    from ..physics.gauge import gauge_pressure

    u = dict(DEFAULT_UNITS)
    u.update(units or {})
    out = {
        "format": TRAJECTORY_FORMAT, "format_version": FORMAT_VERSION, "vmenv_version": __version__,
        "border": t.border, "periodic": int(t.periodic),
        "box": np.zeros(0) if t.box is None else np.asarray(t.box, dtype=np.float64),
        "gamma": float(t.gamma), "gauge": gauge, "gauge_pressure": gauge_pressure(t),
        "method": method or "unknown", "complete": 0,
        "units_length": u["length"], "units_time": u["time"], "units_energy": u["energy"],
    }
    if isinstance(t.border_velocity, AffineFlow):
        out["border_velocity_gradient"] = np.asarray(t.border_velocity.G).ravel()
        out["border_velocity_offset"] = np.asarray(t.border_velocity.v0)
    for k, v in (attrs or {}).items():
        out[str(k)] = v if isinstance(v, (str, int, float, np.ndarray)) else str(v)
    return out


def _topology_arrays(topo):
    return np.diff(topo.ptr).astype(np.int64), np.asarray(topo.idx, dtype=np.int64)


class TrajectoryWriter:
    """Write a trajectory to netCDF one frame at a time, flushing after each frame.

    Use it as the ``on_save`` callback of :func:`vmenv.integrate`; an interrupted run (an
    exception, Ctrl-C, a killed job) leaves a file with every completed frame.  The file is
    made under a temporary name and replaces ``path`` (atomically) once its first frame is
    written, so a run that fails before it leaves an older file at ``path`` untouched.  The file is
    opened and closed for each frame: HDF5 only guarantees a consistent file on disk once it
    is closed (a flush is not enough when the process is killed).  It is opened without an
    HDF5 file lock, so a reader keeping the file open (:func:`open_trajectory`, or
    ``h5py.File(path, "r")``) never stops the run; the attribute ``n_frames``, written after
    each frame's values, tells readers (:func:`open_trajectory` does it) how many frames are
    finished.  A write that fails (a full disk, ``ulimit -f``) raises an ``OSError`` naming
    the file, after closing it.

    Parameters
    ----------
    path : str or Path
        The ``.nc`` file to create (overwritten).
    tissue : Tissue
        The initial tissue: it fixes the parameters, the border and the sizes.
    gauge : "raw", "zpg" or a float P_g
        The gauge of the run (``integrate(gauge=...)``, default "raw"); with "zpg" the target
        areas of each frame are stored in ``target_area``.
    method : str, optional
        Integration method, recorded as an attribute.
    units : dict, optional
        Names of the ``length``, ``time`` and ``energy`` units (attributes).
    attrs : dict, optional
        Extra global attributes (e.g. the scene file's text).

    Examples
    --------
    >>> with TrajectoryWriter("run.nc", t, gauge="zpg") as w:          # doctest: +SKIP
    ...     traj = vmenv.integrate(t, 10.0, save_every=1.0, gauge="zpg", on_save=w)
    ...     w.finish(traj)
    """

    def __init__(self, path, tissue: Tissue, *, gauge="raw", method=None, units=None, attrs=None):
        import h5netcdf

        from ..physics.gauge import as_gauge

        _check_plain_tissue(tissue, "TrajectoryWriter")
        gauge = as_gauge(gauge)
        self.path = Path(path)
        if self.path.is_dir():
            raise IsADirectoryError(21, "is a directory, not a trajectory file", str(self.path))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # the header goes to a temporary name, which replaces the target once it holds a frame:
        # an older file at the target survives a run killed before its first frame
        self._file = atomic.temporary_name(self.path)
        self._published = False
        self.zpg = gauge == "zpg"
        self.n_frames = 0
        self.n_topologies = 0
        self._last_idx = None
        self._n_half_edges = int(tissue.topology.idx.size)
        self._closed = False
        # a frame's values, and its topology when it changes (HDF5 must never meet a full disk)
        self._frame_bytes = 8 * (2 * tissue.n_vertices + 2 * tissue.n_cells + 4) + 8 * (
            3 * tissue.topology.idx.size + 3 * tissue.n_cells + tissue.n_vertices + 2 * tissue.border_segments.shape[0])
        atomic.ensure_room(self._file, 8 * 8 * (tissue.n_cells + tissue.n_vertices) + self._frame_bytes,
                           name=self.path)
        try:
            self._write_header(h5netcdf.File(self._file, "w", locking=False), tissue, gauge, method, units, attrs)
        except BaseException as exc:
            self._abandon()
            if isinstance(exc, OSError) or "errno" in str(exc):
                raise atomic.file_error(exc, self.path) from None
            raise

    def _write_header(self, f, tissue, gauge, method, units, attrs):
        self._f = f
        f.dimensions["count"] = 5
        # cells and vertices only disappear (T2s); half-edges and border edges come and go
        # (border T1s), so their dimensions grow as needed and each topology stores its counts
        f.dimensions.update({"time": None, "vertex": tissue.n_vertices, "xy": 2, "cell": tissue.n_cells,
                             "topology": None, "half_edge": None})
        self._border_rows = tissue.border_segments.shape[0] > 0
        self._velocity_rows = tissue.border_velocity is not None and not isinstance(tissue.border_velocity,
                                                                                  AffineFlow)
        if self._border_rows:
            f.dimensions["border_edge"] = None
        if self._velocity_rows:
            f.dimensions["border_vertex"] = None
        self._first_ids = np.asarray(tissue.cell_ids, dtype=np.int64)
        self._first_vids = np.asarray(tissue.vertex_ids, dtype=np.int64)
        f.attrs.update(_global_attrs(tissue, gauge=gauge, method=method, units=units, attrs=attrs))
        self._var("time", ("time",), np.float64, **unit_attributes("time", "time", units))
        self._var("vertices", ("time", "vertex", "xy"), np.float64, **unit_attributes(
            "length", "vertex positions (not wrapped into the periodic box; NaN rows past the topology's vertex count)",
            units))
        self._var("mean_pressure", ("time",), np.float64,
                  **unit_attributes("pressure", "mean cell pressure <P_c> in the gauge of the run", units))
        self._var("frame_topology", ("time",), np.int64, long_name="index of the topology of each frame")
        if self.zpg:
            self._var("target_area", ("time", "cell"), np.float64,
                      **unit_attributes("area", "target areas A0c(t) of the zero-average-pressure gauge", units))
        self._var("cell_size", ("topology", "cell"), np.int64, long_name="number of vertices of each cell")
        self._var("cell_vertices", ("topology", "half_edge"), np.int64,
                  long_name="vertex indices of the cells, counter-clockwise, concatenated (CSR)")
        self._var("topology_start", ("topology",), np.int64, long_name="first frame with this topology")
        self._var("topology_cell_id", ("topology", "cell"), np.int64, long_name="id of each cell (-1: none)")
        self._var("topology_vertex_id", ("topology", "vertex"), np.int64, long_name="id of each vertex (-1: none)")
        self._var("topology_counts", ("topology", "count"), np.int64,
                  long_name="cells, vertices, half-edges, border edges, border vertices of each topology")
        if self._border_rows:
            self._var("topology_line_tension", ("topology", "border_edge"), np.float64,
                      **unit_attributes("tension", "external tension of each border edge of the topology", units))
        if self._velocity_rows:
            self._var("topology_border_velocity", ("topology", "border_vertex", "xy"), np.float64,
                      **unit_attributes("velocity", "imposed velocity of each border vertex of the topology",
                                        units))
        if self._border_rows:
            f.resize_dimension("border_edge", int(tissue.border_segments.shape[0]))
        if self._velocity_rows:
            f.resize_dimension("border_vertex", int(tissue.border_vertices.size))
        for name, dims, values, var_attrs in _static_variables(tissue, units):
            v = f.create_variable(name, dims, data=values)
            v.attrs.update(var_attrs)
        self._n_vertices, self._n_cells = tissue.n_vertices, tissue.n_cells
        f.attrs["n_frames"] = 0
        self._done()

    def _open(self):
        """The file, opened for this frame without an HDF5 file lock (h5py ``locking=False``):
        a reader holding the file open (``h5py.File(path, "r")`` takes a shared lock) never
        stops the run; what readers see is bounded by ``n_frames``, written last."""
        import h5netcdf

        if self._closed:
            raise InputError(f"{self.path}: the writer is closed")
        self._f = h5netcdf.File(self._file, "a", locking=False)
        return self._f

    def _done(self):
        """Close the file now, also after an error (an h5py object left to the interpreter's
        teardown after a failed write can crash it)."""
        f, self._f = self._f, None
        if f is not None:
            f.close()

    def _abandon(self):
        """After a failed write: close whatever is open (ignoring a second failure) and, if the
        file was never published, remove it."""
        try:
            self._done()
        except Exception:  # noqa: BLE001 - the first error is the one reported
            self._f = None
        if not self._published:
            Path(self._file).unlink(missing_ok=True)
        self._closed = True

    def _publish(self):
        """Move the file, now closed and complete up to its last frame, onto the target."""
        if not self._published:
            os.replace(self._file, self.path)
            self._file = self.path
            self._published = True

    def _var(self, name, dims, dtype, **attrs):
        v = self._f.create_variable(name, dims, dtype)
        v.attrs.update(attrs)
        return v

    def __call__(self, k, time, tissue):
        """The ``on_save(k, time, tissue)`` callback: append ``tissue`` as the next frame."""
        self.append(time, tissue)

    def append(self, time, tissue: Tissue, *, mean_pressure=None):
        """Append one frame and flush it to disk.

        Parameters
        ----------
        time : float
        tissue : Tissue
            The tissue at ``time``: the initial one's cells (by id) or some of them, and at most
            as many vertices.
        mean_pressure : float, optional
            ``<P_c>``; computed from ``tissue`` if not given.
        """
        if tissue.n_vertices > self._n_vertices or tissue.n_cells > self._n_cells \
                or not np.all(np.isin(tissue.cell_ids, self._first_ids)) \
                or not np.all(np.isin(tissue.vertex_ids, self._first_vids)):
            raise InputError(f"{self.path}: frame has {tissue.n_vertices} vertices and {tissue.n_cells} cells; "
                             "the file was created for a different tissue")
        if mean_pressure is None:
            mean_pressure = float(np.mean(-tissue.K_A * (tissue.areas() - tissue.A0)))
        k = self.n_frames
        atomic.ensure_room(self._file, self._frame_bytes, name=self.path)
        with self._failing_write():
            f = self._open()
            self._maybe_new_topology(tissue, k)
            self._write_frame(f, k, time, tissue, mean_pressure)
            f.attrs["n_frames"] = k + 1  # last: a reader never counts a frame whose values are not written
            self._done()
        self.n_frames = k + 1
        self._publish()

    @contextlib.contextmanager
    def _failing_write(self):
        """A write that fails (a full disk, an I/O error, a size limit) closes the file and
        ends the writer, with an OSError naming the file (the frames published so far stay)."""
        try:
            yield
        except InputError:
            self._abandon()
            raise
        except Exception as exc:
            self._abandon()
            if isinstance(exc, OSError) or "errno" in str(exc):
                raise atomic.file_error(exc, self.path) from None
            raise
        except BaseException:
            self._abandon()
            raise

    def _write_frame(self, f, k, time, tissue, mean_pressure):
        f.resize_dimension("time", k + 1)
        f["time"][k] = float(time)
        v = np.full((self._n_vertices, 2), np.nan)  # each vertex in its own row; freed ones NaN
        v[_rows(self._first_vids, tissue.vertex_ids)] = tissue.vertices
        f["vertices"][k] = v
        f["mean_pressure"][k] = float(mean_pressure)
        f["frame_topology"][k] = self.n_topologies - 1
        if self.zpg:
            f["target_area"][k] = self._by_first_cells(tissue, tissue.A0)

    def _by_first_cells(self, tissue, values, fill=np.nan):
        """Per-cell values in the columns of the starting cells (fill for removed ones)."""
        out = np.full(self._n_cells, fill, dtype=np.float64)
        order = np.argsort(self._first_ids)
        out[order[np.searchsorted(self._first_ids, tissue.cell_ids, sorter=order)]] = values
        return out

    def _maybe_new_topology(self, tissue, k):
        sizes, idx = _topology_arrays(tissue.topology)
        if self._last_idx is not None and np.array_equal(idx, self._last_idx[1]) \
                and np.array_equal(sizes, self._last_idx[0]) and np.array_equal(tissue.cell_ids, self._last_idx[2]) \
                and np.array_equal(tissue.vertex_ids, self._last_idx[3]):
            return
        f = self._f
        j = self.n_topologies
        f.resize_dimension("topology", j + 1)
        if idx.size > f.dimensions["half_edge"].size:
            f.resize_dimension("half_edge", idx.size)
        row = np.full(f.dimensions["half_edge"].size, -1, dtype=np.int64)
        row[:idx.size] = idx
        f["cell_vertices"][j] = row
        cs = np.zeros(self._n_cells, dtype=np.int64)
        cs[:sizes.size] = sizes  # in the topology's own cell order
        f["cell_size"][j] = cs
        ids = np.full(self._n_cells, -1, dtype=np.int64)
        ids[:tissue.n_cells] = tissue.cell_ids
        f["topology_cell_id"][j] = ids
        vids = np.full(self._n_vertices, -1, dtype=np.int64)
        vids[:tissue.n_vertices] = tissue.vertex_ids
        f["topology_vertex_id"][j] = vids
        nb, nbv = tissue.border_segments.shape[0], tissue.border_vertices.size
        f["topology_counts"][j] = [tissue.n_cells, tissue.n_vertices, idx.size, nb, nbv]
        if self._border_rows:
            if nb > f.dimensions["border_edge"].size:
                f.resize_dimension("border_edge", nb)
            lt = np.full(f.dimensions["border_edge"].size, np.nan)
            lt[:nb] = tissue.line_tension
            f["topology_line_tension"][j] = lt
        if self._velocity_rows:
            if nbv > f.dimensions["border_vertex"].size:
                f.resize_dimension("border_vertex", nbv)
            bv = np.full((f.dimensions["border_vertex"].size, 2), np.nan)
            bv[:nbv] = tissue.border_velocity
            f["topology_border_velocity"][j] = bv
        f["topology_start"][j] = k
        self.n_topologies = j + 1
        self._last_idx = (sizes, idx, np.array(tissue.cell_ids), np.array(tissue.vertex_ids))

    def finish(self, trajectory=None):
        """Mark the run complete and record its counters and T1 events; closes the file.

        Parameters
        ----------
        trajectory : Trajectory, optional
            The run's result, for ``n_steps``, ``n_rejected``, ``n_force_evals`` and T1 events.
        """
        if self._closed:
            return
        n_events = 0 if trajectory is None else len(trajectory.t1_events) + len(getattr(trajectory, "t2_events", []))
        atomic.ensure_room(self._file, 64 * n_events + 4096, name=self.path)
        with self._failing_write():
            f = self._open()
            if trajectory is not None:
                f.attrs.update({"n_steps": int(trajectory.n_steps), "n_rejected": int(trajectory.n_rejected),
                                "n_force_evals": int(trajectory.n_force_evals), "method": str(trajectory.method)})
                _write_t1(f, trajectory.t1_events)
                _write_t2(f, getattr(trajectory, "t2_events", []))
            f.attrs["complete"] = 1
            self._done()
        self._publish()
        self.close()

    def close(self):
        """Stop writing (the file holds every frame appended so far).  A writer closed before
        its first frame leaves the target as it was (its temporary file is removed)."""
        if self._f is not None:
            self._abandon()
        if not self._published and not self._closed:
            Path(self._file).unlink(missing_ok=True)
        self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _write_t1(f, events):
    if not events:
        return
    f.dimensions["t1"] = len(events)
    f.dimensions["pair"] = 2
    f.create_variable("t1_time", ("t1",), data=np.array([e.time for e in events], dtype=np.float64))
    for name in ("vertices", "lost", "gained"):
        f.create_variable(f"t1_{name}", ("t1", "pair"),
                          data=np.array([getattr(e, name) for e in events], dtype=np.int64))
    f.create_variable("t1_kind", ("t1",), data=np.array([T1_KINDS.index(e.kind) for e in events], dtype=np.int64))
    f["t1_kind"].attrs["flag_meanings"] = " ".join(T1_KINDS)


T1_KINDS = ("bulk", "spoke", "border", "corner", "merge", "fold", "pinch", "t3", "fourfold")


def _write_t2(f, events):
    if not events:
        return
    f.dimensions["t2"] = len(events)
    f.create_variable("t2_time", ("t2",), data=np.array([e.time for e in events], dtype=np.float64))
    f.create_variable("t2_cell", ("t2",), data=np.array([e.cell for e in events], dtype=np.int64))


def save_trajectory(path, trajectory, *, initial=None, units=None, attrs=None) -> Path:
    """Write a finished :class:`vmenv.Trajectory` to a netCDF file.

    Parameters
    ----------
    path : str or Path
        Destination ``.nc`` file (overwritten).
    trajectory : Trajectory
    initial : Tissue, optional
        The tissue the run started from; its target areas are stored as ``A0``.  By default
        the parameters of ``trajectory.tissue`` are used.
    units, attrs : dict, optional
        See :class:`TrajectoryWriter`.

    Returns
    -------
    Path
    """
    ref = trajectory.tissue if initial is None else initial
    w = TrajectoryWriter(path, ref, gauge=trajectory.gauge, method=trajectory.method, units=units, attrs=attrs)
    try:
        for k in range(len(trajectory.times)):
            w.append(trajectory.times[k], trajectory.frame(k), mean_pressure=trajectory.mean_pressure[k])
        w.finish(trajectory)
    finally:
        w.close()
    return Path(path)


def open_trajectory(path):
    """Open a trajectory file as an :class:`xarray.Dataset` (engine ``h5netcdf``).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    xarray.Dataset
        Lazily loaded; close it (or use ``with``) when done.  Opened without an HDF5 file
        lock (a run writing the file is never stopped) and cut to the frames the writer has
        finished (attribute ``n_frames``).

    Raises
    ------
    InputError
        Not a regular file (a FIFO, a device), not a vmenv trajectory, or a file that points
        outside itself (HDF5 external storage, virtual datasets, soft or external links) or
        declares more data than it holds (:func:`vmenv.data.safefile.check_hdf5`).
    """
    path = safefile.check_hdf5(_existing_file(path))  # nothing that points outside the file is followed
    ds = _open_unlocked(path)
    if ds.attrs.get("format") != TRAJECTORY_FORMAT:
        ds.close()
        raise InputError(f"{path}: not a vmenv trajectory (attribute format={ds.attrs.get('format')!r})")
    try:
        _check_format_version(ds.attrs.get("format_version"), path)
        _check_layout(ds, path)
        ds = _written_prefix(ds, path)
    except InputError:
        ds.close()
        raise
    return ds


def _open_unlocked(path):
    """The file as an xarray Dataset, opened without an HDF5 file lock (h5py
    ``locking=False``): a reader never blocks the writer of a live run."""
    import h5netcdf
    import xarray as xr

    try:
        f = safefile.open_unlocked(h5netcdf.File, path)
    except Exception as exc:  # h5py/h5netcdf raise OSError or their own errors for non-HDF5 files
        raise InputError(f"{path}: not a readable netCDF-4 file ({type(exc).__name__}: {' '.join(str(exc).split())})") \
            from None
    try:
        ds = xr.open_dataset(xr.backends.H5NetCDFStore(f))
    except Exception as exc:
        f.close()
        raise InputError(f"{path}: not a readable netCDF-4 file ({type(exc).__name__}: {' '.join(str(exc).split())})") \
            from None
    ds.encoding.setdefault("source", str(path))
    return ds


def _written_prefix(ds, path):
    """The frames the writer has finished (``n_frames``, updated last for each frame): a file
    read while its run goes on may already hold the next frame's rows, not yet its values."""
    n = ds.attrs.get("n_frames")
    if n is None:
        return ds
    n = validate.integer("n_frames", n, where=str(path))
    if n < 1 or n > ds.sizes["time"]:
        if n < 1:
            raise InputError(f"{path}: the trajectory holds no finished frame (n_frames = {n})")
        raise InputError(f"{path}: attribute n_frames = {n}, but the file has {ds.sizes['time']} time rows")
    return ds if n == ds.sizes["time"] else ds.isel(time=slice(0, n))


# what every trajectory file holds (format_version 1); optional ones are checked when present
_REQUIRED_ATTRS = ("border", "gamma")
_REQUIRED_VARIABLES = {
    "time": ("time",), "vertices": ("time", "vertex", "xy"), "mean_pressure": ("time",),
    "frame_topology": ("time",), "cell_size": ("topology", "cell"), "cell_vertices": ("topology", "half_edge"),
    "topology_start": ("topology",), "K_A": ("cell",), "A0": ("cell",), "K_L": ("cell",), "L0": ("cell",),
}


def _check_layout(ds, source):
    """The names and dimensions of the layout (cheap: no values read)."""
    for name in _REQUIRED_ATTRS:
        if name not in ds.attrs:
            raise InputError(f"{source}: the trajectory has no attribute {name!r}")
    for name, dims in _REQUIRED_VARIABLES.items():
        if name not in ds.variables:
            raise InputError(f"{source}: the trajectory has no variable {name!r}")
        if tuple(ds[name].dims) != dims:
            raise InputError(f"{source}: variable {name!r} has dimensions {tuple(ds[name].dims)}, expected {dims}")
    if ds.sizes.get("time", 0) == 0:
        raise InputError(f"{source}: the trajectory holds no frame")
    if ds.sizes.get("topology", 0) == 0:
        raise InputError(f"{source}: the trajectory holds no topology")
    if ds.sizes["xy"] != 2:
        raise InputError(f"{source}: dimension 'xy' has size {ds.sizes['xy']}, expected 2")


def _source(ds):
    """The file a Dataset was read from, for error messages."""
    return str(ds.encoding.get("source", "trajectory"))


def _check_values(ds, source):
    """Every frame's values: finite vertices, increasing finite times, topology indices in
    range, cell tables that fit the vertices (one pass over the arrays)."""
    times = np.asarray(ds["time"].values, dtype=np.float64)
    if not np.all(np.isfinite(times)):
        k = int(np.flatnonzero(~np.isfinite(times))[0])
        raise InputError(f"{source}: time of frame {k} is {times[k]}")
    if np.any(np.diff(times) <= 0):
        k = int(np.flatnonzero(np.diff(times) <= 0)[0]) + 1
        raise InputError(f"{source}: times must increase, but frame {k} is at {times[k]:g} after {times[k - 1]:g}")
    n_topo = ds.sizes["topology"]
    _check_topology_starts(ds, source)
    ft = np.asarray(ds["frame_topology"].values)
    bad = np.flatnonzero((ft < 0) | (ft >= n_topo))
    if bad.size:
        raise InputError(f"{source}: frame_topology of frame {int(bad[0])} is {int(ft[bad[0]])}, "
                         f"outside [0, {n_topo})")
    sizes, idx = np.asarray(ds["cell_size"].values), np.asarray(ds["cell_vertices"].values)
    live = []
    for j in range(n_topo):
        nc, nv, nh, _, _ = _counts(ds, j)
        _check_cell_table(sizes[j][:nc], idx[j][:nh], nv, f"{source}: topology {j}")
        live.append(_live_rows(ds, j, nv))
    verts = np.asarray(ds["vertices"].values)
    for k in range(verts.shape[0]):
        # rows of vertices freed by a topological event are NaN by design; the frame's own must be finite
        rows = live[int(ft[k])]
        bad = rows[~np.all(np.isfinite(verts[k, rows]), axis=1)]
        if bad.size:
            v = int(bad[0])
            raise InputError(f"{source}: vertex {v} of frame {k} is not finite ({verts[k, v].tolist()})")


def _live_rows(ds, j, nv):
    """Rows of the vertices array that topology j uses (format 2 keeps each vertex in its row)."""
    if "topology_vertex_id" not in ds:
        return np.arange(nv)
    vids = np.asarray(ds["topology_vertex_id"].values[j][:nv], dtype=np.int64)
    first = np.asarray(ds["vertex_ids"].values, dtype=np.int64)
    return _rows(first, vids, "vertex", f"{_source(ds)}: topology {j}")


def _check_cell_table(sizes, idx, n_vertices, where):
    if np.any(sizes < 3):
        c = int(np.flatnonzero(sizes < 3)[0])
        raise InputError(f"{where}: cell_size of cell {c} is {int(sizes[c])}; a cell needs at least 3 vertices")
    if int(np.sum(sizes)) != idx.size:
        raise InputError(f"{where}: cell_size sums to {int(np.sum(sizes))}, but cell_vertices holds {idx.size}")
    bad = np.flatnonzero((idx < 0) | (idx >= n_vertices))
    if bad.size:
        raise InputError(f"{where}: cell_vertices entry {int(bad[0])} is vertex {int(idx[bad[0]])}, "
                         f"outside [0, {n_vertices})")


def to_dataset(trajectory, *, initial=None, units=None, attrs=None):
    """A finished trajectory as an in-memory :class:`xarray.Dataset` (the file layout).

    Parameters
    ----------
    trajectory : Trajectory
    initial, units, attrs
        As in :func:`save_trajectory`.

    Returns
    -------
    xarray.Dataset
    """
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        p = save_trajectory(Path(d) / "t.nc", trajectory, initial=initial, units=units, attrs=attrs)
        ds = open_trajectory(p)
        out = ds.load()
        ds.close()
    return out


def _rows(first_ids, ids, what="vertex", source="trajectory"):
    """Row of each id of ids among first_ids (the starting tissue's): an InputError naming
    the table if first_ids repeats an id or ids names one it does not hold."""
    first_ids = np.asarray(first_ids, dtype=np.int64)
    ids = np.asarray(ids, dtype=np.int64)
    order = np.argsort(first_ids, kind="stable")
    ranked = first_ids[order]
    if np.any(ranked[1:] == ranked[:-1]):
        k = int(np.flatnonzero(ranked[1:] == ranked[:-1])[0])
        raise InputError(f"{source}: {what}_ids holds id {int(ranked[k])} twice")
    pos = np.minimum(np.searchsorted(ranked, ids), max(ranked.size - 1, 0))
    missing = np.flatnonzero(ranked[pos] != ids) if ranked.size else np.arange(ids.size)
    if missing.size:
        k = int(missing[0])
        raise InputError(f"{source}: topology_{what}_id entry {k} is {what} id {int(ids[k])}, which {what}_ids "
                         "does not hold")
    return order[pos]


def _counts(ds, j):
    """(cells, vertices, half-edges, border edges, border vertices) of topology j, each within
    its table (a count past the table, or negative, would silently slice another table)."""
    if "topology_counts" not in ds:
        return ds.sizes["cell"], ds.sizes["vertex"], ds.sizes["half_edge"], -1, -1  # format 1: fixed counts
    row = np.asarray(ds["topology_counts"].values[j])
    if row.shape != (5,) or row.dtype.kind not in "iu":
        raise InputError(f"{_source(ds)}: topology_counts of topology {j} must be 5 integers, got {row.tolist()}")
    counts = tuple(int(x) for x in row)
    for name, n, dim in zip(("cells", "vertices", "half-edges"), counts, ("cell", "vertex", "half_edge")):
        if not 1 <= n <= ds.sizes[dim]:
            raise InputError(f"{_source(ds)}: topology {j} counts {n} {name}, outside [1, {ds.sizes[dim]}] "
                             f"(the size of dimension {dim!r})")
    if min(counts[3:]) < 0:
        raise InputError(f"{_source(ds)}: topology {j} counts {counts[3]} border edges and {counts[4]} border vertices")
    return counts


def _check_topology_starts(ds, source):
    """Topology 0 starts at frame 0 and each later one no earlier than the one before (a
    negative start would read a frame from the end)."""
    starts = np.asarray(ds["topology_start"].values)
    if starts.dtype.kind not in "iu" or starts[0] != 0 or np.any(np.diff(starts) < 0):
        raise InputError(f"{source}: topology_start must be non-decreasing frame indices from 0, got "
                         f"{starts.tolist()[:8]}")


def _columns_of(ds, ids):
    first = np.asarray(ds["cell_ids"].values, dtype=np.int64) if "cell_ids" in ds else np.arange(ds.sizes["cell"])
    return _rows(first, ids, "cell", _source(ds))


def _base_tissue(ds, topology_index):
    nc, _, nh, _, _ = _counts(ds, topology_index)
    sizes = np.asarray(ds["cell_size"].values[topology_index], dtype=np.int64)[:nc]
    idx = np.asarray(ds["cell_vertices"].values[topology_index], dtype=np.int64)[:nh]
    ptr = np.zeros(sizes.size + 1, dtype=np.int64)
    np.cumsum(sizes, out=ptr[1:])
    return ptr, idx


def _tissue_kwargs(ds):
    box = np.asarray(ds.attrs.get("box", np.zeros(0)), dtype=np.float64).ravel()
    kw = dict(box=None if box.size == 0 else box, border=str(ds.attrs["border"]), gamma=float(ds.attrs["gamma"]))
    for name in ("K_A", "A0", "K_L", "L0"):
        kw[name] = np.asarray(ds[name].values, dtype=np.float64)
    if "cell_types" in ds:
        kw["cell_types"] = np.asarray(ds["cell_types"].values, dtype=np.int64)
    if "line_tension" in ds:
        kw["line_tension"] = np.asarray(ds["line_tension"].values, dtype=np.float64)
    if "border_velocity" in ds:
        kw["border_velocity"] = np.asarray(ds["border_velocity"].values, dtype=np.float64)
    if "border_velocity_gradient" in ds.attrs:
        kw["border_velocity"] = _affine_or(ds.attrs["border_velocity_gradient"], ds.attrs["border_velocity_offset"], None)
    return kw


def read_frame(ds, k: int = -1) -> Tissue:
    """The tissue of frame ``k`` of a trajectory Dataset (from :func:`open_trajectory`).

    Parameters
    ----------
    ds : xarray.Dataset
    k : int
        Frame index (negative counts from the end).

    Returns
    -------
    Tissue
        With the topology in force at that frame and, for a "zpg" run, that frame's target areas.
    """
    source = _source(ds)
    _check_layout(ds, source)
    n = ds.sizes["time"]
    try:
        k = range(n)[validate.integer("frame", k, where=source)]
    except IndexError:
        raise InputError(f"{source}: frame {k} is out of range: the trajectory has {n} frames") from None
    j = int(ds["frame_topology"].values[k])
    if not 0 <= j < ds.sizes["topology"]:
        raise InputError(f"{source}: frame_topology of frame {k} is {j}, outside [0, {ds.sizes['topology']})")
    nc, nv, nh, _, _ = _counts(ds, j)
    _check_cell_table(np.asarray(ds["cell_size"].values[j], dtype=np.int64)[:nc],
                      np.asarray(ds["cell_vertices"].values[j])[:nh], nv, f"{source}: topology {j}")
    ptr, idx = _base_tissue(ds, j)
    try:
        nb, nbv = _counts(ds, j)[3:]
        kw = _tissue_kwargs(ds)
        ids = np.asarray(ds["topology_cell_id"].values[j][:nc], dtype=np.int64) if "topology_cell_id" in ds \
            else np.arange(nc)
        cols = _columns_of(ds, ids)
        for name in ("K_A", "A0", "K_L", "L0", "cell_types"):
            if name in kw:
                kw[name] = kw[name][cols]
        kw["cell_ids"] = ids
        if "topology_line_tension" in ds:
            kw["line_tension"] = np.asarray(ds["topology_line_tension"].values[j][:nb], dtype=np.float64)
        if "topology_border_velocity" in ds:
            kw["border_velocity"] = np.asarray(ds["topology_border_velocity"].values[j][:nbv], dtype=np.float64)
        if "target_area" in ds:
            kw["A0"] = np.asarray(ds["target_area"].values[k], dtype=np.float64)[cols]
        verts = np.asarray(ds["vertices"].values[k], dtype=np.float64)
        if "topology_vertex_id" in ds:
            vids = np.asarray(ds["topology_vertex_id"].values[j][:nv], dtype=np.int64)
            verts = verts[_rows(np.asarray(ds["vertex_ids"].values, dtype=np.int64), vids, "vertex", source)]
            kw["vertex_ids"] = vids
        else:
            verts = verts[:nv]
        cells = [idx[ptr[c]:ptr[c + 1]] for c in range(ptr.size - 1)]
        return Tissue(verts, cells, **kw)
    except (ValueError, TypeError) as exc:  # the Tissue's checks, or an attribute of the wrong kind
        if isinstance(exc, InputError) and str(exc).startswith(source):
            raise  # a table check, which names the file already
        raise InputError(f"{source}: frame {k}: {exc}") from None


tissue_at = deprecated_alias(read_frame, "vmenv.io.tissue_at", "vmenv.io.read_frame")


def load_trajectory(path):
    """Read a trajectory file back into a :class:`vmenv.Trajectory`.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Trajectory
        ``tissue`` is the last frame; ``topologies``, ``A0`` (gauge "zpg"), ``mean_pressure``
        and the T1 events are restored; counters of an interrupted run are -1.
    """
    from ..dynamics.integrate import Trajectory

    ds = open_trajectory(path)
    try:
        ds = ds.load()
    finally:
        ds.close()
    _check_values(ds, path)
    n = ds.sizes["time"]
    topologies, tissues = [], []
    for j in range(ds.sizes["topology"]):
        start = int(ds["topology_start"].values[j])
        if start >= n:
            break  # a topology written just before an interruption, with no frame of its own
        template = read_frame(ds, start)
        topologies.append((start, template.topology))
        tissues.append((start, template))
    events, t2 = _events(ds, path)
    gauge = _stored_gauge(ds, path)
    a0 = np.asarray(ds["target_area"].values, dtype=np.float64) if "target_area" in ds else None
    last = read_frame(ds, n - 1)
    return Trajectory(
        times=np.asarray(ds["time"].values, dtype=np.float64), vertices=np.asarray(ds["vertices"].values, dtype=np.float64),
        tissue=last, t1_events=events, n_steps=_counter(ds, "n_steps", path),
        n_rejected=_counter(ds, "n_rejected", path), n_force_evals=_counter(ds, "n_force_evals", path),
        method=str(ds.attrs.get("method", "unknown")), gauge=gauge,
        mean_pressure=np.asarray(ds["mean_pressure"].values, dtype=np.float64), A0=a0, topologies=topologies,
        t2_events=t2, tissues=tissues)


def _events(ds, source):
    """The T1 and T2 events a trajectory lists, each table checked (kinds among T1_KINDS,
    integer entries, one row per event)."""
    from ..tissue.surgery import T1Event, T2Event

    events, t2 = [], []
    try:
        if "t1_time" in ds:
            n = ds.sizes["t1"]
            kinds = np.asarray(ds["t1_kind"].values) if "t1_kind" in ds else np.zeros(n, dtype=np.int64)
            if kinds.shape != (n,) or kinds.dtype.kind not in "iu":
                raise InputError(f"{source}: t1_kind must be {n} integers, got shape {kinds.shape} dtype {kinds.dtype}")
            bad = np.flatnonzero((kinds < 0) | (kinds >= len(T1_KINDS)))
            if bad.size:
                raise InputError(f"{source}: t1_kind of T1 event {int(bad[0])} is {int(kinds[bad[0]])}, outside "
                                 f"[0, {len(T1_KINDS)}) ({' '.join(T1_KINDS)})")
            times = _finite_column(ds, "t1_time", n, source)
            tables = [_int_table(ds, name, n, source) for name in ("t1_vertices", "t1_lost", "t1_gained")]
            events = [T1Event(float(times[i]), *(tuple(int(x) for x in tab[i]) for tab in tables), T1_KINDS[int(kinds[i])])
                      for i in range(n)]
        if "t2_time" in ds:
            n = ds.sizes["t2"]
            times = _finite_column(ds, "t2_time", n, source)
            cells = _int_table(ds, "t2_cell", n, source).reshape(n)
            t2 = [T2Event(float(times[i]), int(cells[i]), -1, ()) for i in range(n)]
    except (KeyError, ValueError, TypeError, IndexError) as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"{source}: the event tables are damaged ({type(exc).__name__}: {exc})") from None
    return events, t2


def _finite_column(ds, name, n, source):
    v = np.asarray(ds[name].values)
    if v.shape != (n,) or v.dtype.kind not in "iuf" or not np.all(np.isfinite(v)):
        raise InputError(f"{source}: {name} must be {n} finite times")
    return v


def _int_table(ds, name, n, source):
    v = np.asarray(ds[name].values)
    if v.shape[:1] != (n,) or v.dtype.kind not in "iu":
        raise InputError(f"{source}: {name} must be integers, one row per event ({n}), got shape {v.shape} "
                         f"dtype {v.dtype}")
    return v


def _stored_gauge(ds, source):
    """The gauge attribute: "raw" ("none" in old files), "zpg" or a number P_g."""
    from ..physics.gauge import as_gauge

    gauge = ds.attrs.get("gauge", "raw")
    if isinstance(gauge, str):
        gauge = "raw" if gauge == "none" else gauge
    elif isinstance(gauge, np.ndarray) and gauge.size == 1 and gauge.dtype.kind in "iuf":
        gauge = gauge.reshape(()).item()  # h5netcdf may hand a scalar attribute back as a 1-element array
    try:
        return as_gauge(gauge, where="the trajectory's gauge attribute", old_spellings=False)
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from None


def _counter(ds, name, source):
    """A run counter attribute (n_steps...): an integer, -1 when absent (an interrupted run)."""
    v = ds.attrs.get(name, -1)
    a = np.asarray(v)
    if a.size != 1 or a.dtype.kind not in "iu":
        raise InputError(f"{source}: attribute {name} must be an integer, got {v!r}")
    return int(a.reshape(()))


# -- VTK ----------------------------------------------------------------------------------------
def _vtk_geometry(t: Tissue):
    """Points (with z = 0) and polygon lists, one point per vertex so that cells sharing a
    vertex share its point (ParaView's edge and neighbour filters see the connectivity).  A
    periodic cell is drawn unwrapped near the box: its corners are vertex images
    ``r + n L``, one point per (vertex, image) used, so cells across the box edge from each
    other use different images of their common vertices."""
    sizes = np.diff(t.topology.ptr)
    idx = np.asarray(t.topology.idx, dtype=np.int64)
    v = np.asarray(t.vertices, dtype=np.float64)
    if t.periodic:
        from .render import cell_polygons

        box = np.asarray(t.box_lengths, dtype=np.float64)
        corners = np.vstack(cell_polygons(t))
        images = np.rint((corners - v[idx]) / box).astype(np.int64)
        keys, conn = np.unique(np.column_stack([idx, images]), axis=0, return_inverse=True)
        pts = v[keys[:, 0]] + keys[:, 1:] * box
        conn = conn.ravel().astype(np.int64)
    else:
        pts, conn = v, idx
    pts3 = np.column_stack([pts, np.zeros(pts.shape[0])])
    return pts3, conn, np.cumsum(sizes)


def _default_cell_data(t: Tissue):
    from ..physics import observables as obs

    data = {"area": obs.areas(t), "perimeter": obs.perimeters(t), "pressure": obs.pressure(t),
            "relative_pressure": obs.relative_pressure(t), "shape_index": obs.cell_shape_index(t)}
    data.update(t.parameters())
    if t.cell_types is not None:
        data["cell_type"] = np.asarray(t.cell_types)
    return data


def _data_array(parent, name, values, ncomp=1):
    values = np.asarray(values)
    vtype = "Int64" if np.issubdtype(values.dtype, np.integer) else "Float64"
    el = ET.SubElement(parent, "DataArray", type=vtype, Name=name, format="ascii")
    if ncomp != 1:
        el.set("NumberOfComponents", str(ncomp))
    fmt = "%d" if vtype == "Int64" else "%.17g"
    el.text = " ".join(fmt % x for x in values.ravel())
    return el


def write_vtp(path, t: Tissue, cell_data=None) -> Path:
    """Export a tissue as VTK XML PolyData (``.vtp``) for ParaView.

    Parameters
    ----------
    path : str or Path
    t : Tissue
    cell_data : dict of str to array (Nc,), optional
        Per-cell fields; default: area, perimeter, pressure (raw gauge), relative_pressure,
        shape_index, K_A, A0, K_L, L0 and cell_type.

    Returns
    -------
    Path

    Notes
    -----
    Coordinates are written with 17 significant digits, so they read back exactly.  Cells
    share the points of their common vertices; a periodic tissue is written with each cell
    unwrapped near the box, one point per image of a vertex that some cell uses.
    """
    pts, conn, offsets = _vtk_geometry(t)
    data = _default_cell_data(t) if cell_data is None else dict(cell_data)
    for name, values in data.items():
        if np.shape(values) != (t.n_cells,):
            raise InputError(f"cell_data[{name!r}] has shape {np.shape(values)}; expected ({t.n_cells},)")
    root = ET.Element("VTKFile", type="PolyData", version="1.0", byte_order="LittleEndian")
    piece = ET.SubElement(ET.SubElement(root, "PolyData"), "Piece", NumberOfPoints=str(pts.shape[0]),
                          NumberOfVerts="0", NumberOfLines="0", NumberOfStrips="0", NumberOfPolys=str(t.n_cells))
    _data_array(ET.SubElement(piece, "Points"), "Points", pts, ncomp=3)
    cd = ET.SubElement(piece, "CellData")
    for name, values in data.items():
        _data_array(cd, name, values)
    polys = ET.SubElement(piece, "Polys")
    _data_array(polys, "connectivity", conn)
    _data_array(polys, "offsets", offsets)
    path = Path(path)
    with atomic.atomic_path(path) as tmp:
        ET.ElementTree(root).write(tmp, xml_declaration=True, encoding="utf-8")
    return path


def write_vtp_series(directory, source, *, prefix="frame") -> Path:
    """Export every frame of a trajectory as ``.vtp`` files plus a ParaView ``.pvd`` index.

    Parameters
    ----------
    directory : str or Path
    source : Trajectory, xarray.Dataset or path of a trajectory file
    prefix : str
        File name prefix of the frames.

    Returns
    -------
    Path
        The ``.pvd`` collection file (open it in ParaView to get the time series).
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    frames = _frames(source)
    root = ET.Element("VTKFile", type="Collection", version="1.0", byte_order="LittleEndian")
    coll = ET.SubElement(root, "Collection")
    for k, (time, tissue) in enumerate(frames):
        name = f"{prefix}_{k:05d}.vtp"
        write_vtp(directory / name, tissue)
        ET.SubElement(coll, "DataSet", timestep=repr(float(time)), group="", part="0", file=name)
    pvd = directory / f"{prefix}.pvd"
    with atomic.atomic_path(pvd) as tmp:
        ET.ElementTree(root).write(tmp, xml_declaration=True, encoding="utf-8")
    return pvd


def _frames(source):
    """(time, Tissue) of each frame of a Trajectory, a Dataset or a trajectory file."""
    if isinstance(source, (str, os.PathLike)):
        with open_trajectory(source) as ds:
            ds = ds.load()
        return [(float(ds["time"].values[k]), read_frame(ds, k)) for k in range(ds.sizes["time"])]
    if hasattr(source, "frame") and hasattr(source, "times"):
        return [(float(source.times[k]), source.frame(k)) for k in range(len(source.times))]
    return [(float(source["time"].values[k]), read_frame(source, k)) for k in range(source.sizes["time"])]


def read_vtp(path):
    """Read back the points, polygons and cell data of a ``.vtp`` written by :func:`write_vtp`.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    points : ndarray (Np, 3)
    polygons : list of ndarray of int
    cell_data : dict of str to ndarray
    """
    path = _existing_file(path)
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not an XML file ({exc})") from None
    piece = root.find("PolyData/Piece")
    if piece is None:
        raise InputError(f"{path}: not a VTK PolyData file")
    pts = _vtp_array(path, piece.find("Points/DataArray"), "Points")
    if pts.size % 3:
        raise InputError(f"{path}: Points holds {pts.size} numbers, not a multiple of 3")
    pts = pts.reshape(-1, 3)
    if not np.all(np.isfinite(pts)):
        raise InputError(f"{path}: point {int(np.flatnonzero(~np.all(np.isfinite(pts), axis=1))[0])} is not finite")
    polys = piece.find("Polys")
    arrays = {el.get("Name"): _vtp_array(path, el, el.get("Name")) for el in (polys if polys is not None else [])}
    for name in ("connectivity", "offsets"):
        if name not in arrays:
            raise InputError(f"{path}: Polys has no {name!r} array")
    conn, offsets = arrays["connectivity"], arrays["offsets"]
    if offsets.dtype.kind != "i" or conn.dtype.kind != "i":
        raise InputError(f"{path}: Polys connectivity and offsets must be Int arrays")
    if np.any(np.diff(offsets) < 1) or (offsets.size and (offsets[0] < 1 or offsets[-1] != conn.size)):
        raise InputError(f"{path}: Polys offsets must increase to the {conn.size} connectivity entries")
    bad = np.flatnonzero((conn < 0) | (conn >= pts.shape[0]))
    if bad.size:
        raise InputError(f"{path}: connectivity entry {int(bad[0])} is point {int(conn[bad[0]])}, "
                         f"outside [0, {pts.shape[0]})")
    starts = np.concatenate([[0], offsets[:-1]])
    polygons = [conn[a:b] for a, b in zip(starts, offsets)]
    cd = piece.find("CellData")
    cell_data = {el.get("Name"): _vtp_array(path, el, el.get("Name")) for el in (cd if cd is not None else [])}
    for name, values in cell_data.items():
        if values.size != len(polygons):
            raise InputError(f"{path}: cell data {name!r} has {values.size} values for {len(polygons)} polygons")
    return pts, polygons, cell_data


def _vtp_array(path, el, name):
    """The numbers of a DataArray element (ascii), or an error naming the file and array."""
    if el is None:
        raise InputError(f"{path}: no {name!r} DataArray")
    dtype = np.int64 if el.get("type", "").startswith("Int") else np.float64
    try:
        return np.array((el.text or "").split(), dtype=dtype)
    except (ValueError, OverflowError) as exc:
        raise InputError(f"{path}: DataArray {name!r} holds a non-number ({exc})") from None


def polygon_area(points) -> float:
    """Shoelace area of a polygon given by its (n, 2+) corner coordinates."""
    p = np.asarray(points)[:, :2]
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


__all__ = [
    "save_tissue", "load_tissue", "tissue_arrays", "tissue_from_arrays", "TrajectoryWriter", "save_trajectory",
    "open_trajectory", "load_trajectory", "to_dataset", "read_frame", "tissue_at", "write_vtp", "write_vtp_series", "read_vtp",
    "polygon_area",
]
