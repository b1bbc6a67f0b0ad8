"""Layer 6: pictures of a tissue (matplotlib, imported only when drawing)."""

from __future__ import annotations

import numpy as np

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


def draw(t: Tissue, values=None, *, ax=None, cmap="coolwarm", label=None, centered=True, edgecolor="k",
         linewidth=0.6, colorbar=True, title=None):
    """Draw the cells, coloured by per-cell ``values`` (e.g. relative pressure)."""
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import Normalize

    if ax is None:
        _, ax = plt.subplots(figsize=(5, 5))
    polys = cell_polygons(t)
    coll = PolyCollection(polys, edgecolors=edgecolor, linewidths=linewidth)
    if values is not None:
        values = np.asarray(values, dtype=float)
        if values.shape != (t.n_cells,):
            raise ValueError(f"values must have one entry per cell ({t.n_cells}), got shape {values.shape}")
        vmax = float(np.max(np.abs(values))) if centered else None
        norm = Normalize(-vmax, vmax) if centered and vmax > 0 else Normalize()
        coll.set_array(values)
        coll.set_cmap(cmap)
        coll.set_norm(norm)
    else:
        coll.set_facecolor("#dde6f0")
    ax.add_collection(coll)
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
    if title:
        ax.set_title(title)
    return ax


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
