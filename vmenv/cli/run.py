"""``vmenv run scene.toml --out DIR``: run a scene described in a TOML file.

Writes ``DIR/trajectory.nc`` (frames appended while the run goes, see
:class:`vmenv.io.TrajectoryWriter`), ``DIR/final.npz`` (the last tissue) and a copy of the
scene.  The schema (every table and key optional unless marked)::

    [tissue]                     # where the cells come from
    generator = "periodic_voronoi"   # "periodic_voronoi" | "voronoi_patch" | "hexagonal" | "file" | "mask"
    n_cells = 100                # voronoi generators
    nx = 6                       # hexagonal
    ny = 6                       # hexagonal
    seed = 1
    lloyd = 2                    # voronoi generators
    mean_area = 1.0
    file = "tissue.npz"          # generator = "file": a saved tissue or trajectory (.nc)
    mask = "labels.npy"          # generator = "mask": an integer label image (.npy)
    pixel_size = 1.0             # generator = "mask"

    [types]                      # optional cell types
    n_types = 2
    fractions = [0.7, 0.3]
    seed = 1

    [parameters]                 # a number, or one number per cell type
    K_A = [1.0, 4.0]
    A0 = [1.1, 0.8]
    K_L = 1.0
    p0 = 3.6                     # target shape index: L0 = p0 * sqrt(|A0|) (or give L0)
    gamma = 1.0

    [border]                     # non-periodic tissues
    kind = "free"                # "free" | "fixed" | "driven"
    line_tension = 0.0
    velocity = [0.0, 0.0]        # "driven": one velocity for all border vertices, or
    strain_rate = [[0.1, 0.0], [0.0, -0.1]]   # v = E r at the start positions

    [relax]                      # optional FIRE minimisation before the run
    ftol = 1e-6
    max_iter = 20000

    [integrate]
    t_end = 10.0                 # required
    save_every = 1.0
    method = "dopri5"            # "dopri5" | "rk4" | "euler"
    dt = 0.01                    # required for rk4 / euler
    rtol = 1e-6
    gauge = "raw"                # "raw" | "zpg" | a number (fixed gauge pressure P_g)
    t1 = true

    [output]
    units = { length = "um", time = "min", energy = "nN um" }

Relative paths in the file are relative to the scene file.
"""

from __future__ import annotations

import re
import shutil
import tomllib
import warnings
from pathlib import Path

import numpy as np

from . import UserError

# table -> key -> accepted Python types
SCHEMA = {
    "tissue": {"generator": str, "n_cells": int, "nx": int, "ny": int, "seed": int, "lloyd": int,
               "mean_area": (int, float), "file": str, "mask": str, "pixel_size": (int, float), "frame": int},
    "types": {"n_types": int, "fractions": list, "seed": int},
    "parameters": {"K_A": (int, float, list), "A0": (int, float, list), "K_L": (int, float, list),
                   "L0": (int, float, list), "p0": (int, float, list), "gamma": (int, float)},
    "border": {"kind": str, "line_tension": (int, float), "velocity": list, "strain_rate": list},
    "relax": {"ftol": (int, float), "max_iter": int},
    "integrate": {"t_end": (int, float), "save_every": (int, float), "method": str, "dt": (int, float),
                  "rtol": (int, float), "atol": (int, float), "gauge": str, "t1": bool},
    "output": {"units": dict},
}
_TYPE_NAMES = {int: "an integer", float: "a number", str: "a string", list: "a list", dict: "a table",
               bool: "true or false"}


def _type_names(types):
    if int in types and float in types:
        types = tuple(t for t in types if t is not int)
    return " or ".join(_TYPE_NAMES[t] for t in types)


GENERATORS = ("periodic_voronoi", "voronoi_patch", "hexagonal", "file", "mask")


class Scene:
    """A parsed scene file: its tables, and the text to locate keys in error messages."""

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.is_file():
            raise UserError(f"{self.path}: no such scene file")
        self.text = self.path.read_text()
        try:
            self.data = tomllib.loads(self.text)
        except tomllib.TOMLDecodeError as exc:
            raise UserError(f"{self.path}: invalid TOML: {exc}") from None
        self._check_schema()

    def line_of(self, table, key=None):
        """1-based line of ``key`` in ``[table]`` (or of the table header), or None."""
        current = None
        header = None
        for n, line in enumerate(self.text.splitlines(), 1):
            s = line.strip()
            m = re.match(r"^\[\s*([A-Za-z0-9_.\-]+)\s*\]", s)
            if m:
                current = m.group(1)
                if current == table and header is None:
                    header = n
                continue
            if current == table and key is not None and re.match(rf"^{re.escape(key)}\s*=", s):
                return n
        return header

    def error(self, table, key, message):
        """A UserError naming the file, the key and its line."""
        n = self.line_of(table, key)
        where = f"line {n}: " if n else ""
        name = f"{table}.{key}" if key else f"[{table}]"
        return UserError(f"{self.path}: {where}{name}: {message}")

    def _check_schema(self):
        for table, value in self.data.items():
            if not isinstance(value, dict):
                n = next((i for i, line in enumerate(self.text.splitlines(), 1)
                          if re.match(rf"^\s*{re.escape(table)}\s*=", line)), None)
                raise UserError(f"{self.path}: line {n or '?'}: key {table!r} is outside any table; "
                                f"put it in one of {sorted(SCHEMA)}")
            if table not in SCHEMA:
                raise self.error(table, None, f"unknown table; expected one of {sorted(SCHEMA)}")
            for key, v in value.items():
                if key not in SCHEMA[table]:
                    raise self.error(table, key, f"unknown key; expected one of {sorted(SCHEMA[table])}")
                types = SCHEMA[table][key] if isinstance(SCHEMA[table][key], tuple) else (SCHEMA[table][key],)
                if not isinstance(v, types) or (isinstance(v, bool) and bool not in types):
                    raise self.error(table, key, f"must be {_type_names(types)}, got {v!r}")

    def get(self, table, key, default=None):
        return self.data.get(table, {}).get(key, default)

    def resolve(self, name):
        p = Path(name)
        return p if p.is_absolute() else self.path.parent / p


def add_arguments(p):
    p.add_argument("scene", help="scene file (TOML); see `vmenv run --help-schema`")
    p.add_argument("--out", default="run-out", help="output folder (default: run-out)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def build_tissue(scene: Scene):
    """The initial tissue of a scene (generator, types, parameters, border)."""
    from ..tissue import generate

    gen = scene.get("tissue", "generator", "periodic_voronoi")
    if gen not in GENERATORS:
        raise scene.error("tissue", "generator", f"unknown generator {gen!r}; expected one of {list(GENERATORS)}")
    seed = scene.get("tissue", "seed", 1)
    try:
        if gen == "periodic_voronoi":
            t = generate.periodic_voronoi(scene.get("tissue", "n_cells", 100), seed=seed,
                                          lloyd=scene.get("tissue", "lloyd", 2),
                                          mean_area=scene.get("tissue", "mean_area", 1.0))
        elif gen == "voronoi_patch":
            t = generate.voronoi_patch(scene.get("tissue", "n_cells", 100), seed=seed,
                                       lloyd=scene.get("tissue", "lloyd", 2),
                                       mean_area=scene.get("tissue", "mean_area", 1.0))
        elif gen == "hexagonal":
            t = generate.hexagonal(scene.get("tissue", "nx", 6), scene.get("tissue", "ny", 6),
                                   area=scene.get("tissue", "mean_area", 1.0),
                                   periodic=scene.get("border", "kind", "periodic") == "periodic")
        elif gen == "file":
            t = _from_file(scene)
        else:
            t = _from_mask(scene)
    except (ValueError, FileNotFoundError) as exc:
        raise scene.error("tissue", "generator" if scene.get("tissue", "generator") else None, str(exc)) from None
    t = _apply_types(scene, t)
    t = _apply_parameters(scene, t)
    return _apply_border(scene, t)


def _from_file(scene):
    from ..data.io import load_tissue

    name = scene.get("tissue", "file")
    if name is None:
        raise scene.error("tissue", "generator", 'generator = "file" needs tissue.file')
    path = scene.resolve(name)
    if not path.exists():
        raise scene.error("tissue", "file", f"{path}: no such file")
    return load_tissue(path, frame=scene.get("tissue", "frame", -1))


def _from_mask(scene):
    from ..data.segmentation import from_mask

    name = scene.get("tissue", "mask")
    if name is None:
        raise scene.error("tissue", "generator", 'generator = "mask" needs tissue.mask (a .npy label image)')
    path = scene.resolve(name)
    if not path.exists():
        raise scene.error("tissue", "mask", f"{path}: no such file")
    try:
        mask = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise scene.error("tissue", "mask", f"{path}: not a .npy array ({exc})") from None
    return from_mask(mask, pixel_size=scene.get("tissue", "pixel_size", 1.0))


def _apply_types(scene, t):
    from ..tissue import generate

    if "types" not in scene.data:
        return t
    n_types = scene.get("types", "n_types", 2)
    fractions = scene.get("types", "fractions")
    try:
        types = generate.assign_types(t.n_cells, n_types, seed=scene.get("types", "seed", 1), fractions=fractions)
    except ValueError as exc:
        raise scene.error("types", "fractions" if fractions is not None else "n_types", str(exc)) from None
    return t.replace(cell_types=types)


def _per_cell(scene, key, value, t):
    """A scalar, or a list with one value per cell type, as a per-cell array."""
    if not isinstance(value, list):
        return float(value)
    if t.cell_types is None:
        raise scene.error("parameters", key, "a list gives one value per cell type; add a [types] table")
    n_types = int(t.cell_types.max()) + 1
    if len(value) != n_types or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
        raise scene.error("parameters", key, f"needs {n_types} numbers (one per cell type), got {value!r}")
    return np.asarray(value, dtype=float)[t.cell_types]


def _apply_parameters(scene, t):
    params = scene.data.get("parameters", {})
    if "L0" in params and "p0" in params:
        raise scene.error("parameters", "p0", "give either L0 or p0, not both")
    changes = {k: _per_cell(scene, k, params[k], t) for k in ("K_A", "A0", "K_L", "L0") if k in params}
    if "p0" in params:
        a0 = changes.get("A0", t.A0)
        changes["L0"] = _per_cell(scene, "p0", params["p0"], t) * np.sqrt(np.abs(a0))
    elif "A0" in changes and "L0" not in changes:
        changes["L0"] = 3.6 * np.sqrt(np.abs(changes["A0"]))
    if "gamma" in params:
        changes["gamma"] = float(params["gamma"])
    for key, value in changes.items():
        try:
            t = t.replace(**{key: value})
        except ValueError as exc:
            raise scene.error("parameters", "p0" if key == "L0" and "p0" in params else key, str(exc)) from None
    return t


def _apply_border(scene, t):
    if "border" not in scene.data:
        return t
    kind = scene.get("border", "kind", t.border)
    if t.periodic and kind != "periodic":
        raise scene.error("border", "kind", f"the tissue is periodic; border kind {kind!r} needs a finite tissue "
                          "(generator voronoi_patch, hexagonal with kind != periodic, file or mask)")
    changes = {}
    if kind != t.border:
        changes["border"] = kind
    if kind == "driven":
        changes["border_velocity"] = _border_velocity(scene, t)
    elif "velocity" in scene.data["border"] or "strain_rate" in scene.data["border"]:
        raise scene.error("border", "velocity" if "velocity" in scene.data["border"] else "strain_rate",
                          'a border velocity needs kind = "driven"')
    if "line_tension" in scene.data["border"]:
        changes["line_tension"] = float(scene.get("border", "line_tension"))
    try:
        return t.replace(**changes) if changes else t
    except ValueError as exc:
        raise scene.error("border", "kind", str(exc)) from None


def _border_velocity(scene, t):
    b = t.border_vertices
    vel, rate = scene.get("border", "velocity"), scene.get("border", "strain_rate")
    if (vel is None) == (rate is None):
        raise scene.error("border", "kind", 'kind = "driven" needs exactly one of velocity or strain_rate')
    try:
        if vel is not None:
            v = np.asarray(vel, dtype=float)
            if v.shape != (2,):
                raise ValueError
            return np.tile(v, (b.size, 1))
        e = np.asarray(rate, dtype=float)
        if e.shape != (2, 2):
            raise ValueError
    except (ValueError, TypeError):
        key = "velocity" if vel is not None else "strain_rate"
        shape = "[vx, vy]" if vel is not None else "[[exx, exy], [eyx, eyy]]"
        raise scene.error("border", key, f"must be {shape}, got {vel if vel is not None else rate!r}") from None
    r = t.vertices[b]
    return (r - r.mean(axis=0)) @ e.T


def integrate_options(scene: Scene):
    """Keyword arguments of :func:`vmenv.integrate` from the [integrate] table."""
    from ..dynamics.integrate import METHODS

    if scene.get("integrate", "t_end") is None:
        raise scene.error("integrate", None, "integrate.t_end is required")
    opts = {"t_end": float(scene.get("integrate", "t_end"))}
    if opts["t_end"] <= 0:
        raise scene.error("integrate", "t_end", f"must be > 0, got {opts['t_end']}")
    method = scene.get("integrate", "method", "dopri5")
    if method not in METHODS:
        raise scene.error("integrate", "method", f"unknown method {method!r}; expected one of {list(METHODS)}")
    opts["method"] = method
    if method != "dopri5" and scene.get("integrate", "dt") is None:
        raise scene.error("integrate", "method", f"method {method!r} needs integrate.dt")
    for key in ("save_every", "dt", "rtol", "atol"):
        v = scene.get("integrate", key)
        if v is not None:
            if not v > 0 and not (key == "atol" and v == 0):
                raise scene.error("integrate", key, f"must be > 0, got {v}")
            opts[key] = float(v)
    gauge = scene.get("integrate", "gauge", "raw")
    if gauge == "none":
        warnings.warn('integrate.gauge = "none" is deprecated; write "raw"', DeprecationWarning, stacklevel=2)
        gauge = "raw"
    if isinstance(gauge, bool) or not (gauge in ("raw", "zpg") or isinstance(gauge, (int, float))):
        raise scene.error("integrate", "gauge", f'must be "raw", "zpg" or a gauge pressure P_g (a number), got {gauge!r}')
    opts["gauge"] = gauge if isinstance(gauge, str) else float(gauge)
    opts["t1"] = bool(scene.get("integrate", "t1", True))
    return opts


def run(args) -> int:
    from ..data import io
    from ..dynamics.relax import relax
    from ..errors import SimulationError
    from ..dynamics.integrate import integrate

    scene = Scene(args.scene)
    tissue = build_tissue(scene)
    opts = integrate_options(scene)
    units = scene.get("output", "units")
    if units is not None and not set(units) <= {"length", "time", "energy"}:
        raise scene.error("output", "units", f"keys must be among length, time, energy; got {sorted(units)}")
    if "relax" in scene.data:
        tissue = relax(tissue, ftol=float(scene.get("relax", "ftol", 1e-6)),
                       max_iter=int(scene.get("relax", "max_iter", 20000))).tissue
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(scene.path, out / "scene.toml")
    path = out / "trajectory.nc"
    t_end = opts.pop("t_end")
    if not isinstance(opts["gauge"], str):  # a fixed gauge: the file stores the targets of gauge pressure P_g
        from ..physics.gauge import regauge

        tissue = regauge(tissue, opts["gauge"])
    writer = io.TrajectoryWriter(path, tissue, gauge=opts["gauge"], method=opts["method"], units=units,
                                 attrs={"scene": scene.text, "scene_file": str(scene.path)})
    try:
        traj = integrate(tissue, t_end, progress=not args.quiet, on_save=writer, **opts)
        writer.finish(traj)
    except SimulationError as exc:
        writer.close()
        raise UserError(f"the run failed: {exc}; the frames saved before it are in {path}") from None
    finally:
        writer.close()
    io.save_tissue(out / "final.npz", traj.tissue)
    print(f"vmenv run: {tissue.n_cells} cells, t = 0..{t_end:g}, {len(traj.times)} frames, "
          f"{traj.n_steps} steps, {traj.n_t1} T1s; wrote {path} and {out / 'final.npz'}")
    return 0
