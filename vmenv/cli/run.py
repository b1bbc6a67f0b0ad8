"""``vmenv run scene.toml --out DIR``: run a scene described in a TOML file.

Writes ``DIR/trajectory.nc`` (frames appended while the run goes, see
:class:`vmenv.io.TrajectoryWriter`), ``DIR/final.npz`` (the last tissue) and a copy of the
scene.  `vmenv run --help-schema` prints the schema (every table and key, its type, default
and meaning) from :data:`TABLES`, the table the scene is checked against; the scenes in
``examples/scenes/`` are starting points to copy.

Relative paths in the file are relative to the scene file.
"""

from __future__ import annotations

import argparse
import re
import tomllib
import warnings
from pathlib import Path

import numpy as np

from . import OutputDir, UserError, add_out_arguments

class _Required:
    def __repr__(self):
        return "required"


REQUIRED = _Required()  # a key without a default: the scene must give it
MAX_SCENE_BYTES = 1_000_000  # scene files are a few hundred bytes; a larger one is some other file
_NOT_SET = None  # the key's absence has the meaning its text says
_FROM_SCHEMA = object()


def _method_meaning():
    """The methods :func:`vmenv.integrate` accepts, from its own list (imported only when the
    schema is printed: the engine is not loaded for ``--help``)."""
    from ..dynamics.integrate import FIXED_STEP, METHODS

    adaptive = [m for m in METHODS if m not in FIXED_STEP]
    return (" | ".join(f'"{m}"' for m in METHODS) + f" ({', '.join(FIXED_STEP)}: fixed step dt; "
            f"{', '.join(adaptive)}: adaptive; see vmenv.integrate)")


def _dt_meaning():
    from ..dynamics.integrate import FIXED_STEP

    return f"step size: required for {' and '.join(FIXED_STEP)}; the adaptive methods' first trial step"


# table -> (what the table is for, {key: (accepted Python types, default, meaning)}); a meaning
# that lists what the engine accepts is a function reading the engine's own list.
# Scenes are checked against it, Scene.get falls back to its defaults and
# `vmenv run --help-schema` prints it: the one description of the scene file.
TABLES = {
    "tissue": ("where the cells come from", {
        "generator": (str, "periodic_voronoi", '"periodic_voronoi" | "voronoi_patch" (a free patch) | "hexagonal" '
                      '| "file" | "mask"'),
        "n_cells": (int, 100, "number of cells (voronoi generators)"),
        "nx": (int, 6, "cells per row (hexagonal)"),
        "ny": (int, 6, "rows of cells (hexagonal)"),
        "seed": (int, 1, "random seed of the generator"),
        "lloyd": (int, 2, "Lloyd iterations making the Voronoi cells more regular (voronoi generators)"),
        "mean_area": ((int, float), 1.0, "mean cell area (the cell area for hexagonal)"),
        "file": (str, _NOT_SET, 'generator = "file": a saved tissue (.npz) or trajectory (.nc)'),
        "frame": (int, -1, 'generator = "file": frame of a trajectory (-1: the last)'),
        "mask": (str, _NOT_SET, 'generator = "mask": an integer label image (.npy)'),
        "pixel_size": ((int, float), 1.0, 'generator = "mask": length of one pixel'),
    }),
    "types": ("optional: random cell types (needed for per-type parameter lists)", {
        "n_types": (int, 2, "number of cell types"),
        "fractions": (list, _NOT_SET, "proportion of each type (not set: equal)"),
        "seed": (int, 1, "random seed of the assignment"),
    }),
    "parameters": ("a number, or a list with one number per cell type (not set: the generator's or the file's)", {
        "K_A": ((int, float, list), _NOT_SET, "area stiffness (generators: 1)"),
        "A0": ((int, float, list), _NOT_SET, "target area (generators: mean_area)"),
        "K_L": ((int, float, list), _NOT_SET, "perimeter stiffness (generators: 1)"),
        "L0": ((int, float, list), _NOT_SET, "target perimeter (give L0 or p0; A0 alone sets L0 = 3.6 sqrt(|A0|))"),
        "p0": ((int, float, list), _NOT_SET, "target shape index: L0 = p0 sqrt(|A0|) (generators: 3.6; "
               "about 3.81 and above is fluid)"),
        "gamma": ((int, float), _NOT_SET, "friction: dr/dt = F / gamma (generators: 1)"),
    }),
    "border": ("finite tissues only (voronoi_patch, hexagonal with kind != periodic, file, mask)", {
        "kind": (str, _NOT_SET, '"free" | "fixed" | "driven" (not set: the tissue\'s own; free for voronoi_patch)'),
        "line_tension": ((int, float), _NOT_SET, "tension of the border edges (not set: the tissue's own, 0 "
                         "for generated ones)"),
        "velocity": (list, _NOT_SET, 'kind = "driven": [vx, vy], one velocity for every border vertex'),
        "strain_rate": (list, _NOT_SET, 'kind = "driven": [[exx, exy], [eyx, eyy]], the velocity E (r - <r>) '
                        "at the start positions (give velocity or strain_rate)"),
    }),
    "relax": ("optional: FIRE energy minimisation before the run (the table's presence turns it on)", {
        "ftol": ((int, float), 1e-6, "stop when max |F| < ftol"),
        "max_iter": (int, 20000, "at most this many iterations"),
    }),
    "integrate": ("the run (required, with t_end)", {
        "t_end": ((int, float), REQUIRED, "end time (`vmenv run --t-end` overrides it)"),
        "save_every": ((int, float), _NOT_SET, "time between saved frames (not set: the start and the end only)"),
        "method": (str, "dopri5", _method_meaning),
        "dt": ((int, float), _NOT_SET, _dt_meaning),
        "rtol": ((int, float), 1e-6, "dopri5 local error bound per coordinate: atol + rtol sqrt(<A>)"),
        "atol": ((int, float), 0.0, "dopri5 absolute part of that bound"),
        "gauge": ((str, int, float), "raw", '"raw" (the targets as given) | "zpg" (target areas follow the '
                  'zero-average-pressure gauge) | a number: the fixed gauge pressure P_g'),
        "t1": (bool, True, "apply T1 transitions (neighbour exchanges)"),
    }),
    "output": ("metadata written into the trajectory", {
        "units": (dict, _NOT_SET, 'names of the units, e.g. { length = "um", time = "min", energy = "nN um" }'),
    }),
}
# table -> key -> accepted Python types
SCHEMA = {table: {key: spec[0] for key, spec in keys.items()} for table, (_, keys) in TABLES.items()}
_TYPE_NAMES = {int: "an integer", float: "a number", str: "a string", list: "a list", dict: "a table",
               bool: "true or false"}


def _type_names(types):
    if int in types and float in types:
        types = tuple(t for t in types if t is not int)
    return " or ".join(_TYPE_NAMES[t] for t in types)


GENERATORS = ("periodic_voronoi", "voronoi_patch", "hexagonal", "file", "mask")


def _toml(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    return repr(value)


def _text(meaning):
    return meaning() if callable(meaning) else meaning


def schema_text() -> str:
    """The scene-file schema, one line per key (printed by ``vmenv run --help-schema``)."""
    lines = ["Scene file (TOML) of `vmenv run`: every table and key is optional unless marked required.",
             "Relative paths are relative to the scene file. Examples to copy: examples/scenes/.", ""]
    rows = {table: [(key, _type_names(types if isinstance(types, tuple) else (types,)),
                     "required" if default is REQUIRED else "not set" if default is None else f"= {_toml(default)}",
                     _text(meaning)) for key, (types, default, meaning) in keys.items()]
            for table, (_, keys) in TABLES.items()}
    widths = [max(len(r[i]) for rs in rows.values() for r in rs) for i in range(3)]
    lines.append("  ".join(f"{h:<{w}}" for h, w in zip(("  key", "type", "default"), (widths[0] + 2, *widths[1:])))
                 + "  meaning")
    for table, (what, _) in TABLES.items():
        lines.append(f"[{table}]  {what}")
        for row in rows[table]:
            lines.append("  " + "  ".join(f"{c:<{w}}" for c, w in zip(row[:3], widths)) + "  " + row[3])
        lines.append("")
    return "\n".join(lines)


class _SchemaAction(argparse.Action):
    """``--help-schema``: print the schema and exit (no scene file needed, like --help)."""

    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        print(schema_text())
        parser.exit()


class Scene:
    """A parsed scene file: its tables, and the text to locate keys in error messages."""

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.exists():
            raise UserError(f"{self.path}: no such scene file")
        if not self.path.is_file():  # a folder, a FIFO (reading it would block) or a device
            raise UserError(f"{self.path}: not a regular file; give a scene file (TOML)")
        if self.path.stat().st_size > MAX_SCENE_BYTES:
            raise UserError(f"{self.path}: {self.path.stat().st_size} bytes, larger than a scene file can be "
                            f"({MAX_SCENE_BYTES}); is it the right file?")
        try:
            self.text = self.path.read_bytes().decode("utf-8")
        except UnicodeDecodeError as exc:
            raise UserError(f"{self.path}: not a UTF-8 text file (byte {exc.start}: {exc.reason}); "
                            "a scene file is TOML, which is UTF-8") from None
        try:
            self.data = tomllib.loads(self.text)
        except tomllib.TOMLDecodeError as exc:
            raise UserError(f"{self.path}: invalid TOML: {exc}") from None
        except RecursionError:
            raise UserError(f"{self.path}: the TOML nests arrays or tables too deeply to read") from None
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

    def get(self, table, key, default=_FROM_SCHEMA):
        """The value of ``key`` in ``[table]``; if absent, ``default`` or else the schema's default."""
        if default is _FROM_SCHEMA:
            default = TABLES[table][1][key][1]
            default = None if default is REQUIRED else default
        return self.data.get(table, {}).get(key, default)

    def resolve(self, name):
        p = Path(name)
        return p if p.is_absolute() else self.path.parent / p


def add_arguments(p):
    p.add_argument("scene", help="scene file (TOML): see --help-schema, and examples/scenes/ to copy from")
    p.add_argument("--help-schema", action=_SchemaAction,
                   help="print every table and key of a scene file (type, default, meaning) and exit")
    add_out_arguments(p, "run-out")
    p.add_argument("--t-end", type=float, default=None, metavar="T",
                   help="end time, overriding the scene's integrate.t_end")
    p.add_argument("--quiet", action="store_true", help="no progress bars (relaxation, run) on stderr")


def build_tissue(scene: Scene):
    """The initial tissue of a scene (generator, types, parameters, border)."""
    from ..tissue import generate

    gen = scene.get("tissue", "generator")
    if gen not in GENERATORS:
        raise scene.error("tissue", "generator", f"unknown generator {gen!r}; expected one of {list(GENERATORS)}")
    seed = scene.get("tissue", "seed")
    try:
        if gen == "periodic_voronoi":
            t = generate.periodic_voronoi(scene.get("tissue", "n_cells"), seed=seed,
                                          lloyd=scene.get("tissue", "lloyd"),
                                          mean_area=scene.get("tissue", "mean_area"))
        elif gen == "voronoi_patch":
            t = generate.voronoi_patch(scene.get("tissue", "n_cells"), seed=seed,
                                       lloyd=scene.get("tissue", "lloyd"),
                                       mean_area=scene.get("tissue", "mean_area"))
        elif gen == "hexagonal":
            t = generate.hexagonal(scene.get("tissue", "nx"), scene.get("tissue", "ny"),
                                   mean_area=scene.get("tissue", "mean_area"),
                                   periodic=scene.get("border", "kind", "periodic") == "periodic")
        elif gen == "file":
            t = _from_file(scene)
        else:
            t = _from_mask(scene)
    except (ValueError, FileNotFoundError) as exc:
        raise scene.error("tissue", "generator" if "generator" in scene.data.get("tissue", {}) else None, str(exc)) from None
    t = _apply_types(scene, t)
    t = _apply_parameters(scene, t)
    return _apply_border(scene, t)


def _scene_file(scene, key, what):
    """The existing file that [tissue] ``key`` names (relative to the scene), or an error."""
    name = scene.get("tissue", key)
    if name is None:
        raise scene.error("tissue", "generator", f'generator = "{key}" needs tissue.{key}{what}')
    path = scene.resolve(name)
    if not path.exists():
        raise scene.error("tissue", key, f"{path}: no such file")
    if not path.is_file():  # a folder, or a FIFO that np.load would wait on forever
        raise scene.error("tissue", key, f"{path}: not a regular file")
    return path


def _from_file(scene):
    from ..data.io import load_tissue

    return load_tissue(_scene_file(scene, "file", ""), frame=scene.get("tissue", "frame"))


def _from_mask(scene):
    from ..data.segmentation import from_mask

    from ..data.safefile import regular_file

    path = regular_file(_scene_file(scene, "mask", " (a .npy label image)"))  # a FIFO would block np.load
    try:
        mask = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise scene.error("tissue", "mask", f"{path}: not a .npy array ({exc})") from None
    return from_mask(mask, pixel_size=scene.get("tissue", "pixel_size"))


def _apply_types(scene, t):
    from ..tissue import generate

    if "types" not in scene.data:
        return t
    n_types = scene.get("types", "n_types")
    fractions = scene.get("types", "fractions")
    try:
        types = generate.assign_types(t.n_cells, n_types, seed=scene.get("types", "seed"), fractions=fractions)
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
    try:
        t = t.replace(**changes) if changes else t
    except ValueError as exc:
        key = "kind" if "border_velocity" not in changes else next(
            k for k in ("velocity", "strain_rate") if k in scene.data["border"])
        raise scene.error("border", key, str(exc)) from None
    if "line_tension" in scene.data["border"]:  # on its own, so that its error names it
        try:
            t = t.replace(line_tension=float(scene.get("border", "line_tension")))
        except ValueError as exc:
            raise scene.error("border", "line_tension", str(exc)) from None
    return t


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


def integrate_options(scene: Scene, t_end=None):
    """Keyword arguments of :func:`vmenv.integrate` from the [integrate] table (``t_end``, if
    given, overrides integrate.t_end)."""
    from ..dynamics.integrate import FIXED_STEP, METHODS

    if t_end is None and scene.get("integrate", "t_end") is None:
        raise scene.error("integrate", None, "integrate.t_end is required")
    opts = {"t_end": float(scene.get("integrate", "t_end") if t_end is None else t_end)}
    if opts["t_end"] <= 0:
        if t_end is not None:
            raise UserError(f"--t-end must be > 0, got {t_end:g}")
        raise scene.error("integrate", "t_end", f"must be > 0, got {opts['t_end']}")
    method = scene.get("integrate", "method")
    if method not in METHODS:
        raise scene.error("integrate", "method", f"unknown method {method!r}; expected one of {list(METHODS)}")
    opts["method"] = method
    if method in FIXED_STEP and scene.get("integrate", "dt") is None:
        raise scene.error("integrate", "method", f"method {method!r} needs integrate.dt")
    for key in ("save_every", "dt", "rtol", "atol"):
        v = scene.get("integrate", key)
        if v is not None:
            if not v > 0 and not (key == "atol" and v == 0):
                raise scene.error("integrate", key, f"must be > 0, got {v}")
            opts[key] = float(v)
    gauge = scene.get("integrate", "gauge")
    if gauge == "none":
        warnings.warn('integrate.gauge = "none" is deprecated; write "raw"', DeprecationWarning, stacklevel=2)
        gauge = "raw"
    if isinstance(gauge, bool) or not (gauge in ("raw", "zpg") or isinstance(gauge, (int, float))):
        raise scene.error("integrate", "gauge", f'must be "raw", "zpg" or a gauge pressure P_g (a number), got {gauge!r}')
    opts["gauge"] = gauge if isinstance(gauge, str) else float(gauge)
    opts["t1"] = bool(scene.get("integrate", "t1"))
    return opts


RUN_FILES = ("scene.toml", "trajectory.nc", "final.npz")  # what `vmenv run` writes into its folder


def scene_inputs(scene: Scene):
    """The files a run reads: the scene and the tissue file or mask it names (an --overwrite'd
    folder holding one of them is never replaced)."""
    out = [scene.path]
    for key in ("file", "mask"):
        name = scene.get("tissue", key)
        if name is not None:
            out.append(scene.resolve(name))
    return out


def run(args) -> int:
    if getattr(args, "quiet", False):
        from ..kernels.cache import silence

        silence()
    from ..data import atomic, io
    from ..data.provenance import netcdf_attributes
    from ..dynamics.relax import relax
    from ..errors import SimulationError
    from ..dynamics.integrate import check_arguments, integrate

    scene = Scene(args.scene)
    tissue = build_tissue(scene)
    opts = integrate_options(scene, t_end=getattr(args, "t_end", None))
    units = _units(scene)
    if "relax" in scene.data:
        tissue = _relaxed(scene, tissue, relax, progress=not args.quiet)
    t_end = opts.pop("t_end")
    check_arguments(tissue, t_end, **opts)  # a run integrate would refuse is refused before any output
    if not isinstance(opts["gauge"], str):  # a fixed gauge: the file stores the targets of gauge pressure P_g
        from ..physics.gauge import regauge

        tissue = regauge(tissue, opts["gauge"])
    # every check passed: only now touch the output folder (a refused scene leaves it as it was)
    with OutputDir(args.out, overwrite=args.overwrite, inputs=scene_inputs(scene), command="vmenv run",
                   expected=RUN_FILES) as outdir:
        out, final_dir = outdir.path, outdir.target
        atomic.write_text(out / "scene.toml", scene.text)
        writer = io.TrajectoryWriter(out / "trajectory.nc", tissue, gauge=opts["gauge"], method=opts["method"],
                                     units=units, attrs={"scene": scene.text, "scene_file": str(scene.path),
                                                          **netcdf_attributes()})
        try:
            traj = integrate(tissue, t_end, progress=not args.quiet, on_save=writer, **opts)
            writer.finish(traj)
        except SimulationError as exc:
            # the failed run's frames (complete = 0, no final.npz) stay where it wrote them: in place
            # for a new folder, beside an --overwrite'd one (OutputDir keeps that one as it was)
            writer.close()
            where = "" if outdir.swapping else f"; the frames saved before it are in {final_dir / 'trajectory.nc'} " \
                                                "(no final.npz)"
            raise SimulationError(f"{exc}{where}", step=exc.step, time=exc.time, cells=exc.cells,
                                  last_valid=exc.last_valid, trajectory=exc.trajectory) from None
        finally:
            writer.close()
        io.save_tissue(out / "final.npz", traj.tissue)
    print(f"vmenv run: {tissue.n_cells} cells, t = 0..{t_end:g}, {len(traj.times)} frames, "
          f"{traj.n_steps} steps, {traj.n_t1} T1s; wrote {final_dir / 'trajectory.nc'} and {final_dir / 'final.npz'}")
    return 0


def _units(scene):
    """The [output] units table: names (strings) of the length, time and energy units."""
    units = scene.get("output", "units")
    if units is None:
        return None
    if not set(units) <= {"length", "time", "energy"}:
        raise scene.error("output", "units", f"keys must be among length, time, energy; got {sorted(units)}")
    for key, value in units.items():
        if not isinstance(value, str) or not value.strip() or len(value) > 100 or not value.isprintable():
            raise scene.error("output", "units", f"{key} must be the name of a unit (a short string such as "
                              f'"um"), got {value!r}')
    return units


def _relaxed(scene, tissue, relax, progress=False):
    """The [relax] step: its tissue, or a one-line failure naming the table (a run does not go
    on from a state the scene asked to be relaxed but is not)."""
    ftol = float(scene.get("relax", "ftol"))
    max_iter = int(scene.get("relax", "max_iter"))
    if not ftol > 0:
        raise scene.error("relax", "ftol", f"must be > 0, got {ftol}")
    if max_iter < 1:
        raise scene.error("relax", "max_iter", f"must be >= 1, got {max_iter}")
    from ..errors import SimulationError

    try:
        result = relax(tissue, ftol=ftol, max_iter=max_iter, warn=False, progress=progress)
    except SimulationError as exc:
        raise scene.error("relax", None, f"the relaxation failed: {exc}") from None
    if not result.converged:
        raise scene.error("relax", None, f"did not converge: max |F| = {result.max_force:.3g} > ftol = {ftol:g} after "
                          f"{result.n_iter} iterations; raise relax.max_iter or relax.ftol")
    return result.tissue
