"""``vmenv render traj.nc --out DIR``: PNG frames (and optionally a GIF) of a saved run.

Cells are coloured by a per-cell quantity on one colour scale for the whole run, so frames
compare: ``relative_pressure`` (default, gauge invariant), ``pressure`` (the raw gauge of the
file), ``area``, ``shape_index``, ``type`` or ``none``.  Each frame has a colourbar naming the
quantity and its units (the run's named units, or the model units' dimensions) and, when the
cells have types, a legend of the types (their colour, or their hatching over the colour scale).
"""

from __future__ import annotations

import sys
from typing import NamedTuple

import numpy as np

from .. import validate
from . import OutputDir, UserError, add_out_arguments

MAX_DPI = 1200  # a frame at 1200 dpi is already ~60 megapixels; more only exhausts memory
COLOURS = ("relative_pressure", "pressure", "area", "shape_index", "type", "none")
# colour -> (colourbar name, quantity of vmenv.data.io.DIMENSIONS or None: dimensionless)
QUANTITIES = {"relative_pressure": ("relative pressure $\\Delta P_c$", "pressure"),
              "pressure": ("pressure $P_c$ (gauge of the file)", "pressure"), "area": ("area $A_c$", "area"),
              "shape_index": ("shape index $L_c / \\sqrt{A_c}$", None)}


def add_arguments(p):
    p.add_argument("trajectory", help="trajectory file written by `vmenv run` (.nc)")
    add_out_arguments(p, "render-out")
    p.add_argument("--color", default="relative_pressure", choices=COLOURS, help="per-cell colour")
    p.add_argument("--every", type=int, default=1, help="render every N-th frame (default: 1)")
    p.add_argument("--gif", action="store_true", help="also write animation.gif (needs pillow)")
    p.add_argument("--fps", type=float, default=5.0, help="GIF frames per second (default: 5)")
    p.add_argument("--dpi", type=int, default=100, help="PNG resolution (default: 100)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def cell_values(t, colour):
    """The per-cell values drawn for ``colour`` (None for plain cells)."""
    from ..physics import observables as obs

    if colour == "none":
        return None
    if colour == "type":
        if t.cell_types is None:
            raise UserError("--color type: the trajectory has no cell types")
        return t.cell_types.astype(float)
    return {"relative_pressure": obs.relative_pressure, "pressure": obs.pressure, "area": obs.areas,
            "shape_index": obs.cell_shape_index}[colour](t)


def _limits(values, centred):
    finite = [v for v in values if v is not None]
    if not finite:
        return None
    allv = np.concatenate(finite)
    if centred:
        m = float(np.max(np.abs(allv))) or 1.0
        return -m, m
    lo, hi = float(allv.min()), float(allv.max())
    return (lo, hi) if hi > lo else (lo - 0.5, hi + 0.5)


def colourbar_label(colour, attrs) -> str:
    """The quantity's name and units: the run's named units (attributes ``units_*`` of the
    trajectory) in UDUNITS form, or the model units' dimensions."""
    from ..data.io import DEFAULT_UNITS, dimension_text, udunits

    name, quantity = QUANTITIES[colour]
    if quantity is None:
        return f"{name} (dimensionless)"
    named = {k: str(attrs.get(f"units_{k}", "")) for k in DEFAULT_UNITS}
    named = {k: v for k, v in named.items() if v and v != DEFAULT_UNITS[k]}
    unit = udunits(quantity, named)
    return f"{name} [{unit}]" if unit else f"{name} [model units: {dimension_text(quantity)}]"


def run(args) -> int:
    if getattr(args, "quiet", False):
        from ..kernels.cache import silence

        silence()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..data import io

    validate.integer("--every", args.every, minimum=1)
    validate.positive("--fps", args.fps)
    validate.integer("--dpi", args.dpi, minimum=1, maximum=MAX_DPI)
    with io.open_trajectory(args.trajectory) as ds:
        ds = ds.load()
    # the output folder is checked before the frames are read: a refused --out costs no work
    with OutputDir(args.out, overwrite=args.overwrite, inputs=[args.trajectory], command="vmenv render",
                   expected=("frame_*.png", "animation.gif")) as outdir:
        ks = list(range(0, ds.sizes["time"], args.every))
        tissues = [io.read_frame(ds, k) for k in _bar(ks, "reading frames", args.quiet)]
        times = ds["time"].values[ks]
        values = [cell_values(t, args.color) for t in tissues]
        centred = args.color in ("relative_pressure", "pressure")
        frames = Frames(colour=args.color, limits=_limits(values, centred), extent=_extent(tissues),
                        label=colourbar_label(args.color, ds.attrs) if args.color in QUANTITIES else None)
        paths, gif = _render(args, outdir.path, plt, frames, ks, tissues, values, times)
    msg = f"vmenv render: wrote {len(paths)} frames to {outdir.target}"
    print(msg + (f"; {gif}" if gif else ""))
    return 0


class Frames(NamedTuple):
    """What every frame shares: the colouring, its scale and label, the axes' extent."""

    colour: str
    limits: tuple | None
    extent: tuple
    label: str | None


def _bar(items, what, quiet):
    """``items``, with a progress bar on stderr unless ``quiet`` (stdout stays the summary)."""
    if quiet:
        return items
    from tqdm.auto import tqdm

    return tqdm(items, desc=what, unit="frame", file=sys.stderr, leave=False)


def _render(args, out, plt, frames, ks, tissues, values, times):
    """Draw the frames (and the GIF) into ``out``; returns the frame paths and the GIF note."""
    from ..data import render
    from ..data.atomic import savefig

    fig, ax = plt.subplots(figsize=(6.6, 6.6))
    if frames.label is not None and frames.limits is not None:  # one colourbar for every frame
        import matplotlib.cm
        from matplotlib.colors import Normalize

        fig.colorbar(matplotlib.cm.ScalarMappable(Normalize(*frames.limits), "coolwarm"), ax=ax, shrink=0.8,
                     label=frames.label)
    types = "colour" if frames.colour == "type" else "hatch" if tissues[0].cell_types is not None else None
    paths = []
    for k, t, v, time in zip(ks, tissues, _bar(values, "rendering", args.quiet), times):
        ax.clear()
        render.draw(t, v, ax=ax, colorbar=False, limits=frames.limits, cmap="coolwarm", types=types,
                    title=f"{frames.colour.replace('_', ' ')}, t = {time:.4g}")
        ax.set_xlim(frames.extent[0], frames.extent[1])
        ax.set_ylim(frames.extent[2], frames.extent[3])
        p = out / f"frame_{k:05d}.png"
        savefig(fig, p, dpi=args.dpi)
        paths.append(p)
    plt.close(fig)
    return paths, (_write_gif(paths, out / "animation.gif", args.fps) if args.gif else "")


def _extent(tissues):
    from ..data.render import cell_polygons

    pts = np.vstack([np.vstack(cell_polygons(t)) for t in tissues])
    lo, hi = pts.min(axis=0) - 0.2, pts.max(axis=0) + 0.2
    return lo[0], hi[0], lo[1], hi[1]


def _write_gif(paths, target, fps):
    """Assemble the PNG frames into a GIF with matplotlib's PillowWriter."""
    try:
        import PIL  # noqa: F401  (PillowWriter needs it)
    except ImportError:
        return "no GIF: pillow is not installed (pip install pillow)"
    import matplotlib.image as mpimg
    import matplotlib.pyplot as plt
    from matplotlib.animation import PillowWriter

    from ..data.atomic import atomic_path

    first = mpimg.imread(paths[0])
    h, w = first.shape[:2]
    fig = plt.figure(figsize=(w / 100, h / 100), dpi=100)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.axis("off")
    im = ax.imshow(first)
    writer = PillowWriter(fps=fps)
    with atomic_path(target) as tmp, writer.saving(fig, str(tmp), dpi=100):
        for p in paths:
            im.set_data(mpimg.imread(p))
            writer.grab_frame()
    plt.close(fig)
    return f"wrote {target}"
