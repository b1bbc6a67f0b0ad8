"""Data sets: synthetic ones from known parameters, and a loader for user data.

A :class:`Dataset` is an initial geometry (``tissue0``: vertices, cells, box and the known
parameters ``K_L``, ``L0``), observation times, the observed vertex positions at those times,
the position noise ``sigma`` and the cell -> group map (cell types, or one group per cell).

User data format
----------------
``.npz`` (as written by :func:`save_dataset`), keys:

=============  ===============  ==========================================================
key            shape            meaning
=============  ===============  ==========================================================
vertices       (F, Nv, 2)       vertex positions per frame; frame 0 is the initial state
times          (F,)             frame times, increasing (only differences matter)
cell_ptr       (Nc+1,)          CSR pointers into cell_idx
cell_idx       (sum n_c,)       vertex indices of each cell, counter-clockwise
box            (2,) or (0,)     periodic box (Lx, Ly); empty for a finite tissue
groups         (Nc,) int        cell -> group (cell type); optional, default one group
K_L, L0        () or (Nc,)      known perimeter stiffness and target perimeter
sigma          ()               position noise (same units as the vertices)
truth_K_A,     (G,)             optional: the true per-group parameters
truth_A0
tissue_*       (see below)      optional: every field of the initial tissue, as
                                :func:`vmenv.data.io.tissue_arrays` writes it (border
                                kind, line tension, border velocity, gamma, K_A, A0,
                                cell types, ...); when present it is the initial tissue
=============  ===============  ==========================================================

:func:`save_dataset` writes the ``tissue_*`` keys, so a data set round-trips exactly (a
free-border tissue with line tension keeps both, and so its log-likelihood); a file
without them (a user's own) gets the defaults above (periodic with a box, else a free
border without line tension, ``gamma = 1``).  The file is written atomically (a temporary
file in the same folder, then ``os.replace``): a reader never sees half a file.

``.json``: an object ``{"box": [Lx, Ly] or null, "cells": [[i, ...], ...], "frames":
[{"time": t, "vertices": [[x, y], ...]}, ...], "sigma": s, "groups": [...], "K_L": ..,
"L0": ..}``; a frame may also carry ``"cells"``, which must then equal the top-level list
(the forward model keeps one topology).  Periodic positions may be wrapped into the box:
they are unwrapped frame to frame by minimum image.  Frame 0 is taken as the exact initial
condition; frames 1.. are the observations.
"""

from __future__ import annotations

import json
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import vmenv
from vmenv import generate
from vmenv.data import atomic
from vmenv.errors import InputError

from .params import check_groups

__all__ = ["Dataset", "default_tissue", "free_border_tissue", "synthetic_dataset", "save_dataset", "load_dataset",
           "DEFAULT", "QUICK"]

# The built-in default: a periodic Voronoi tissue of 24 cells of two types, relaxing from the
# equilibrium of a homogeneous tissue after the types switch on their own K_A and A0.
DEFAULT = dict(n_cells=24, n_types=2, K_A=(1.0, 3.0), A0=(0.8, 1.3), times=(0.25, 0.5, 1.0, 2.0),
               sigma=0.002, seed=1)
# A cheaper configuration for tests and `vmcal demo --quick`.
QUICK = dict(n_cells=16, n_types=2, K_A=(1.0, 3.0), A0=(0.8, 1.3), times=(0.25, 0.5, 1.0),
             sigma=0.002, seed=2)


@dataclass
class Dataset:
    """Observed trajectory of a tissue (see the module docstring)."""

    tissue0: vmenv.Tissue
    times: np.ndarray
    frames: np.ndarray
    sigma: float
    groups: np.ndarray
    truth: dict | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.times = np.asarray(self.times, dtype=float).ravel()
        self.frames = np.asarray(self.frames, dtype=float)
        self.groups = check_groups(self.groups, self.tissue0.n_cells)
        self.sigma = float(self.sigma)
        self.validate()

    def validate(self):
        """Shapes, finiteness, noise level; ValueError naming what is wrong."""
        nv = self.tissue0.n_vertices
        n = self.times.size
        if n == 0 or not np.all(np.isfinite(self.times)) or self.times[0] <= 0 or np.any(np.diff(self.times) <= 0):
            raise InputError(f"times must be finite, positive and increasing, got {self.times.tolist()}")
        if self.frames.shape != (n, nv, 2):
            raise InputError(f"frames has shape {self.frames.shape}; expected (n_times={n}, Nv={nv}, 2)")
        bad = np.argwhere(~np.isfinite(self.frames))
        if bad.size:
            k, v, _ = bad[0]
            raise InputError(f"frames contain a non-finite value (frame {k}, vertex {v}); "
                             f"{len(bad)} non-finite entries in all")
        if not (np.isfinite(self.sigma) and self.sigma > 0):
            raise InputError(f"sigma (position noise) must be finite and > 0, got {self.sigma}")
        return self

    @property
    def n_groups(self):
        return int(self.groups.max()) + 1

    def truth_identifiable(self):
        """True ``(logK_g, dB_g = B_g - B_0)`` if known."""
        if self.truth is None:
            return None
        K = np.asarray(self.truth["K_A"], dtype=float)
        B = K * np.asarray(self.truth["A0"], dtype=float)
        return np.concatenate([np.log(K), B[1:] - B[0]])


def default_tissue(n_cells=24, n_types=2, *, seed=1, fractions=None, lloyd=5, p0=3.6):
    """Initial geometry: a periodic Voronoi tissue relaxed (FIRE, T1s allowed) as a
    homogeneous tissue (``K_A = 1``, ``A0 = 1``, ``L0 = p0``), with random cell types.

    A relaxed start avoids the short Voronoi edges that collapse when ``t1=False``; the
    relaxation observed afterwards is driven by the types' own parameters.
    """
    t = generate.periodic_voronoi(n_cells, seed=seed, lloyd=lloyd, p0=p0)
    relaxed = vmenv.relax(t, ftol=1e-8, warn=False)
    for _ in range(3):  # FIRE may stop after a T1; restart it until the minimum is reached
        if relaxed.max_force < 1e-6:
            break
        relaxed = vmenv.relax(relaxed.tissue, ftol=1e-8, warn=False)
    if not relaxed.max_force < 1e-6:
        raise InputError(f"the initial tissue (n_cells={n_cells}, seed={seed}) did not relax "
                         f"(max |F| = {relaxed.max_force:.3g}); try another seed")
    types = generate.assign_types(n_cells, n_types, seed=seed, fractions=fractions)
    return relaxed.tissue.replace(cell_types=types)


def free_border_tissue(n_cells=16, n_types=2, *, seed=1, line_tension=0.0, p0=3.6, lloyd=3):
    """Initial geometry with a free border: a Voronoi patch (:func:`vmenv.generate.voronoi_patch`)
    relaxed as a homogeneous tissue (``K_A = 1``, ``A0 = 1``, ``L0 = p0``) with the given
    border ``line_tension``, then random cell types.  Tissues from segmentation masks look
    like this: on them the gauge symmetry is broken and ``P_g`` is identifiable."""
    t = generate.voronoi_patch(n_cells, seed=seed, lloyd=lloyd, p0=p0)
    if line_tension:
        t = t.replace(line_tension=line_tension)
    relaxed = vmenv.relax(t, ftol=1e-8, t1=False, warn=False)
    for _ in range(3):  # FIRE restarts until the minimum is reached
        if relaxed.max_force < 1e-6:
            break
        relaxed = vmenv.relax(relaxed.tissue, ftol=1e-8, t1=False, warn=False)
    if not relaxed.max_force < 1e-5:
        raise InputError(f"the free-border tissue (n_cells={n_cells}, seed={seed}) did not relax "
                         f"(max |F| = {relaxed.max_force:.3g}); try another seed")
    types = generate.assign_types(n_cells, n_types, seed=seed)
    return relaxed.tissue.replace(cell_types=types)


def synthetic_dataset(n_cells=24, n_types=2, *, K_A=(1.0, 3.0), A0=(0.8, 1.3), times=(0.25, 0.5, 1.0, 2.0),
                      sigma=0.01, seed=1, p0=3.6, rtol=1e-7, fractions=None, tissue=None):
    """Synthetic "experimental" data from known per-type parameters.

    ``L0`` of each type is ``p0 * sqrt(A0_true)`` (a known constant, target shape index
    ``p0`` < 3.81: a solid tissue), ``K_L = 1``.  The trajectory is computed at a tighter
    tolerance than the forward model uses, then Gaussian noise of ``sigma`` is added.
    ``tissue``: the initial geometry (with ``cell_types``; e.g. :func:`free_border_tissue`)
    instead of :func:`default_tissue`'s periodic one; its border and line tension are kept.
    """
    from .forward import RelaxationModel, add_noise

    K_A = np.asarray(K_A, dtype=float)
    A0 = np.asarray(A0, dtype=float)
    if K_A.shape != (n_types,) or A0.shape != (n_types,):
        raise InputError(f"K_A and A0 need one value per type ({n_types}), got {K_A.shape}, {A0.shape}")
    if tissue is None:
        t0 = default_tissue(n_cells, n_types, seed=seed, fractions=fractions, p0=p0)
    else:
        if tissue.cell_types is None:
            raise InputError("tissue= needs cell_types (one type label per cell)")
        t0 = tissue
        n_cells = t0.n_cells
    types = t0.cell_types
    t0 = t0.replace(K_L=1.0, L0=p0 * np.sqrt(A0[types]))
    model = RelaxationModel(t0, times, rtol=rtol)
    clean = model.run(K_A[types], A0[types])
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 7]))
    frames = add_noise(clean, sigma, rng)
    return Dataset(t0, np.asarray(times, float), frames, sigma, types,
                   truth={"K_A": K_A.tolist(), "A0": A0.tolist()},
                   meta={"source": "synthetic", "seed": int(seed), "n_cells": int(n_cells)})


# --------------------------------------------------------------------------------------
# I/O
# --------------------------------------------------------------------------------------


TISSUE_PREFIX = "tissue_"


def save_dataset(ds: Dataset, path):
    """Write ``ds`` as ``.npz`` in the documented layout (frame 0 = ``tissue0``), with every
    field of ``tissue0`` under ``tissue_*`` keys; atomic (temporary file + ``os.replace``)."""
    from vmenv.data.io import tissue_arrays

    topo = ds.tissue0.topology
    verts = np.concatenate([ds.tissue0.vertices[None], ds.frames], axis=0)
    out = dict(vertices=verts, times=np.concatenate([[0.0], ds.times]), cell_ptr=topo.ptr, cell_idx=topo.idx,
               box=np.zeros(0) if ds.tissue0.box is None else ds.tissue0.box, groups=ds.groups,
               K_L=ds.tissue0.K_L, L0=ds.tissue0.L0, sigma=np.float64(ds.sigma))
    if ds.truth is not None:
        out["truth_K_A"] = np.asarray(ds.truth["K_A"], float)
        out["truth_A0"] = np.asarray(ds.truth["A0"], float)
    out.update({TISSUE_PREFIX + k: v for k, v in tissue_arrays(ds.tissue0).items()})
    atomic.savez(path, **out)  # atomic: a killed writer leaves the old file or the new one
    return Path(path)


def _unwrap(frames, box):
    """Continuous periodic trajectories: each frame's displacement is the minimum image."""
    if box is None:
        return frames
    out = frames.copy()
    for k in range(1, len(out)):
        d = frames[k] - out[k - 1]
        out[k] = out[k - 1] + d - box * np.round(d / box)
    return out


def _build(verts, times, cells, box, groups, K_L, L0, sigma, truth, source, tissue=None):
    verts = np.asarray(verts, dtype=float)
    times = np.asarray(times, dtype=float).ravel()
    if verts.ndim != 3 or verts.shape[-1] != 2:
        raise InputError(f"vertices must have shape (frames, Nv, 2), got {verts.shape}")
    if verts.shape[0] < 2:
        raise InputError(f"need at least 2 frames (initial state + one observation), got {verts.shape[0]}")
    if times.shape != (verts.shape[0],):
        raise InputError(f"times has shape {times.shape}; expected ({verts.shape[0]},), one per frame")
    bad = np.argwhere(~np.isfinite(verts))
    if bad.size:
        raise InputError(f"vertices contain a non-finite value (frame {bad[0][0]}, vertex {bad[0][1]})")
    box = None if box is None or np.size(box) == 0 else np.asarray(box, dtype=float)
    verts = _unwrap(verts, box)
    if groups is None:
        groups = np.zeros(len(cells), dtype=np.int64)
    groups = np.asarray(groups)
    if tissue is None:
        t0 = vmenv.Tissue(verts[0], cells, box=box, K_L=K_L, L0=L0, cell_types=groups)
    else:
        if tissue.n_vertices != verts.shape[1] or not np.array_equal(tissue.vertices, verts[0]):
            raise InputError(f"{source}: the stored tissue does not match frame 0 of the vertices")
        if len(cells) != tissue.n_cells or not all(np.array_equal(a, b) for a, b in zip(cells, tissue.cells)):
            raise InputError(f"{source}: the stored tissue's cells do not match cell_ptr / cell_idx")
        t0 = tissue
    return Dataset(t0, times[1:] - times[0], verts[1:], sigma, groups, truth=truth, meta={"source": source})


NPZ_KEYS = ("vertices", "times", "cell_ptr", "cell_idx", "box", "K_L", "L0", "sigma")
JSON_KEYS = ("cells", "frames", "sigma")


def load_dataset(path):
    """Read a data set from ``.npz`` or ``.json`` (layouts in the module docstring).

    Raises :class:`vmenv.errors.InputError` naming the file and what is wrong (a missing
    key, a table out of range, a value of the wrong kind), FileNotFoundError if it is absent.
    """
    from vmenv.data import safefile

    path = safefile.regular_file(path)  # a FIFO or a device would block the read; FileNotFoundError if absent
    try:
        return _load_dataset(path)
    except InputError as exc:
        if str(exc).startswith(str(path)):
            raise
        raise InputError(f"{path}: {exc}") from None  # the tissue's own checks name the cell, not the file
    except (KeyError, IndexError, TypeError, ValueError, EOFError, OSError, zipfile.BadZipFile,
            zlib.error) as exc:
        if isinstance(exc, OSError) and exc.filename is not None:
            raise
        raise InputError(f"{path}: not a readable data set ({type(exc).__name__}: {exc})") from None


def _load_dataset(path):
    from vmenv.data import safefile

    if path.suffix == ".npz":
        z = safefile.read_npz(path)  # no pickles, no zip bombs; read whole, so the checks see plain arrays
        missing = [k for k in NPZ_KEYS if k not in z]
        if missing:
            raise InputError(f"{path}: not a data set: missing key(s) {missing} (needs {list(NPZ_KEYS)})")
        ptr, idx = _cell_table(z["cell_ptr"], z["cell_idx"], path)
        cells = [idx[ptr[c]:ptr[c + 1]] for c in range(len(ptr) - 1)]
        truth = None
        if "truth_K_A" in z:
            truth = {"K_A": z["truth_K_A"].tolist(), "A0": z["truth_A0"].tolist()}
        groups = z["groups"] if "groups" in z else None
        tissue = None
        stored = {k[len(TISSUE_PREFIX):]: z[k] for k in z if k.startswith(TISSUE_PREFIX)}
        if stored:
            from vmenv.data.io import tissue_from_arrays

            tissue = tissue_from_arrays(stored, source=str(path))
        return _build(z["vertices"], z["times"], cells, z["box"], groups, z["K_L"], z["L0"], _sigma(z["sigma"], path),
                      truth, str(path), tissue=tissue)
    if path.suffix == ".json":
        d = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(d, dict):
            raise InputError(f"{path}: a JSON data set is an object with keys {list(JSON_KEYS)}, got {type(d).__name__}")
        for key in JSON_KEYS:
            if key not in d:
                raise InputError(f"{path}: missing key {key!r}")
        if not isinstance(d["frames"], list) or not all(isinstance(fr, dict) and "time" in fr and "vertices" in fr
                                                         for fr in d["frames"]):
            raise InputError(f"{path}: frames must be a list of objects with 'time' and 'vertices'")
        cells = d["cells"]
        for k, fr in enumerate(d["frames"]):
            if "cells" in fr and [list(c) for c in fr["cells"]] != [list(c) for c in cells]:
                raise InputError(f"{path}: frame {k} has different cell lists; the forward model needs one "
                                 "topology (no T1s between frames)")
        verts = [fr["vertices"] for fr in d["frames"]]
        times = [fr["time"] for fr in d["frames"]]
        return _build(verts, times, cells, d.get("box"), d.get("groups"), d.get("K_L", 1.0), d.get("L0", 3.6),
                      _sigma(d["sigma"], path), d.get("truth"), str(path))
    raise InputError(f"{path}: unknown data file type {path.suffix!r}; use .npz or .json")


def _cell_table(ptr, idx, path):
    """A stored CSR cell table (cell_ptr, cell_idx) checked for shape and range."""
    ptr, idx = np.asarray(ptr), np.asarray(idx)
    if ptr.ndim != 1 or idx.ndim != 1 or ptr.dtype.kind not in "iu" or idx.dtype.kind not in "iu" or ptr.size < 2:
        raise InputError(f"{path}: cell_ptr and cell_idx must be 1-D integer arrays")
    ptr = ptr.astype(np.int64)
    if ptr[0] != 0 or ptr[-1] != idx.size or np.any(np.diff(ptr) < 0):
        raise InputError(f"{path}: cell_ptr is not a valid pointer into the {idx.size} entries of cell_idx")
    return ptr, idx.astype(np.int64)


def _sigma(value, path):
    s = np.asarray(value)
    if s.size != 1 or s.dtype.kind not in "iuf":
        raise InputError(f"{path}: sigma must be one number, got {value!r}")
    return float(s.reshape(()))
