"""Layer 6: pictures of a tissue (matplotlib, imported only when drawing)."""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..tissue.tissue import Tissue


def cell_polygons(t: Tissue):
    """Each cell as an (n, 2) array of unwrapped corner positions; a periodic cell starts at
    its first vertex wrapped into the box, so every polygon is drawn whole near the box."""
    topo = t.topology
    ev = t.geometry()[0]
    d = ev[topo.he_edge, :2] * topo.he_sign[:, None]
    v = t.vertices
    polys = []
    for c in range(t.n_cells):
        h0, h1 = topo.ptr[c], topo.ptr[c + 1]
        start = v[topo.idx[h0]]
        if t.periodic:
            start = start - t.box_lengths * np.floor(start / t.box_lengths)
        steps = np.cumsum(d[h0:h1 - 1], axis=0)
        polys.append(np.vstack([start, start + steps]))
    return polys


TYPE_HATCHES = ("", "////", "....", "xxxx", "\\\\\\\\", "++++", "oooo", "----")


def type_colours(n_types):
    """One colour per cell type (matplotlib's Set2 cycle)."""
    import matplotlib

    cmap = matplotlib.colormaps["Set2"]
    return [cmap(k % cmap.N) for k in range(n_types)]


def _type_legend(ax, t, hatched):
    """A legend naming each cell type: its fill colour, or its hatch over the colour scale."""
    from matplotlib.patches import Patch

    n_types = int(np.max(t.cell_types)) + 1
    colours = type_colours(n_types)
    handles = [Patch(facecolor="white" if hatched else colours[k], edgecolor="k",
                     hatch=TYPE_HATCHES[k % len(TYPE_HATCHES)] if hatched else None, label=f"type {k}")
               for k in range(n_types)]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(0.0, -0.01), ncol=min(n_types, 4),
              frameon=False, fontsize="small", handlelength=1.6, handleheight=1.2)


def draw(t: Tissue, values=None, *, ax=None, cmap="coolwarm", label=None, centered=True, edgecolor="k",
         linewidth=0.6, colorbar=True, title=None, limits=None, types=None):
    """Draw the cells, coloured by per-cell ``values`` (e.g. relative pressure).

    ``limits`` (vmin, vmax) fixes the colour scale (several panels or frames on one scale);
    otherwise it is centred on 0 when ``centered``, else the values' range.  ``label`` names the
    colourbar (the quantity and its units).  ``types``: ``"colour"`` fills each cell with its
    type's colour and adds a type legend (``values`` is then ignored), ``"hatch"`` marks the
    types with hatching over the colour scale and adds a legend; default: ``"hatch"`` when
    ``values`` are drawn on a tissue with several cell types and a colourbar, else nothing.
    Returns the axes.
    """
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import Normalize

    if ax is None:
        _, ax = plt.subplots(figsize=(5, 5))
    polys = cell_polygons(t)
    n_types = 0 if t.cell_types is None else int(np.max(t.cell_types)) + 1
    if types is None:
        types = "hatch" if values is not None and colorbar and n_types > 1 else None
    if types not in (None, "colour", "hatch"):
        raise InputError(f"types must be None, 'colour' or 'hatch', got {types!r}")
    if types is not None and t.cell_types is None:
        raise InputError(f"types={types!r}: the tissue has no cell types")
    coll = PolyCollection(polys, edgecolors=edgecolor, linewidths=linewidth)
    if types == "colour":
        colours = type_colours(n_types)
        coll.set_facecolor([colours[k] for k in t.cell_types])
        values = None
    elif values is not None:
        values = np.asarray(values, dtype=float)
        if values.shape != (t.n_cells,):
            raise InputError(f"values must have one entry per cell ({t.n_cells}), got shape {values.shape}")
        coll.set_array(values)
        coll.set_cmap(cmap)
        coll.set_norm(_norm(values, limits, centered, Normalize))
    else:
        coll.set_facecolor("#dde6f0")
    ax.add_collection(coll)
    if types == "hatch":
        _hatch_types(ax, t, polys)
    if t.periodic:
        lx, ly = t.box
        ax.plot([0, lx, lx, 0, 0], [0, 0, ly, ly, 0], color="0.4", lw=0.8, ls="--")
    allp = np.vstack(polys)
    ax.set_xlim(allp[:, 0].min() - 0.2, allp[:, 0].max() + 0.2)
    ax.set_ylim(allp[:, 1].min() - 0.2, allp[:, 1].max() + 0.2)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if values is not None and colorbar:
        ax.figure.colorbar(coll, ax=ax, shrink=0.8, label=label)
    if types is not None:
        _type_legend(ax, t, hatched=types == "hatch")
    if title:
        ax.set_title(title)
    return ax


def _norm(values, limits, centered, Normalize):
    if limits is not None:
        return Normalize(*limits)
    vmax = float(np.max(np.abs(values))) if centered else 0.0
    return Normalize(-vmax, vmax) if centered and vmax > 0 else Normalize()


def _hatch_types(ax, t, polys):
    """Hatching over every cell of type >= 1 (type 0 plain), transparent so the colour shows."""
    from matplotlib.collections import PolyCollection

    for k in range(1, int(np.max(t.cell_types)) + 1):
        cells = np.flatnonzero(t.cell_types == k)
        if cells.size:
            ax.add_collection(PolyCollection([polys[c] for c in cells], facecolors="none", edgecolors="0.25",
                                             linewidths=0.0, hatch=TYPE_HATCHES[k % len(TYPE_HATCHES)]))


def to_rgb_array(t: Tissue, values=None, *, size=(256, 256), **kwargs) -> np.ndarray:
    """Render to an (H, W, 3) uint8 array (for Gymnasium's rgb_array render mode)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    dpi = 64
    fig = Figure(figsize=(size[1] / dpi, size[0] / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes([0, 0, 1, 1])
    draw(t, values, ax=ax, colorbar=False, linewidth=0.4, **kwargs)
    ax.axis("off")
    canvas.draw()
    img = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    return img
