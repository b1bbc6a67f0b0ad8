"""Layer 2: a heterogeneous vertex-model tissue on a sphere (paper, section "Curved tissues").

A :class:`SphereTissue` has vertices ``(Nv, 3)`` on a sphere of radius ``R`` and cells that
tile the sphere, counter-clockwise seen from outside, with the planar model's per-cell
parameters.  Two choices, per tissue:

``area``
    ``"planar"``: the local planar approximation (chord edges, area with the cell-centre
    normal ``R_c/|R_c|`` in place of z); ``"girard"``: exact geodesic lengths and spherical
    polygon areas (Girard's theorem).
``pressure_force``
    ``"gradient"``: ``-dE/dr`` of the chosen energy; ``"quasi_spherical"``: the paper's
    ``F^P_ij = 1/2 (P^l - P^r) l_ij t x r`` with tensions along the geodesic tangent.

The gauge symmetry ``A0c -> A0c + dP/K_Ac`` is exact with Girard areas and gradient forces
(the exact areas around a vertex sum to a constant) and with quasi-spherical forces (only
pressure differences enter); the planar approximation breaks it by ``~ (3 dP/2)(D/R)``
(:func:`gauge_scaling` measures it).

:meth:`SphereTissue.dynamics` returns a :class:`vmenv.geometry.sphere.SphereDynamics`, the
sphere's :class:`vmenv.geometry.base.Geometry`, so :func:`vmenv.integrate` and :func:`vmenv.relax` run on it:
it evaluates forces at the positions put back on the sphere, projects them on the tangent
plane (so ``d|r|/dt = 0`` exactly) and offers ``project(y)``, which the drivers call after
every accepted step to keep the vertices on the sphere to round-off.
"""

from __future__ import annotations

import math

import numpy as np

from ..kernels import mesh as km
from ..kernels import sphere as ks
from .tissue import (DEFAULT_K_L, DEFAULT_L0, CellTissueBase, Topology, _as_cell_table, _as_parameter, _as_types, _readonly,
                     build_topology)

AREAS = ("planar", "girard")
PRESSURE_FORCES = ("gradient", "quasi_spherical")
RADIUS_RTOL = 1e-8  # vertices further than this (relative) from the sphere are rejected

__all__ = ["SphereTissue", "spherical_voronoi", "draw_sphere", "gauge_scaling",
           "euler_characteristic", "AREAS", "PRESSURE_FORCES"]


# -- validation helpers -------------------------------------------------------------------------
def _as_vertices3(vertices):
    v = np.asarray(vertices)
    if v.dtype == object or v.dtype == np.bool_ or not (
            np.issubdtype(v.dtype, np.floating) or np.issubdtype(v.dtype, np.integer)):
        raise ValueError(f"vertices must be a real numeric array, got dtype {v.dtype}")
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices of a SphereTissue must have shape (Nv, 3), got {v.shape}")
    v = np.array(v, dtype=np.float64)
    bad = np.flatnonzero(~np.all(np.isfinite(v), axis=1))
    if bad.size:
        raise ValueError(f"vertex {int(bad[0])} has a non-finite coordinate {v[bad[0]].tolist()}")
    return v


def _as_radius(radius):
    try:
        r = float(radius)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"radius must be a positive number, got {radius!r}") from exc
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"radius must be finite and > 0, got {radius!r}")
    return r


def _as_choice(name, value, choices):
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")
    return value


def euler_characteristic(t) -> int:
    """V - E + F of the tissue's mesh (2 for a valid tiling of the sphere)."""
    topo = t.topology
    return int(t.n_vertices - topo.edges.shape[0] + topo.n_cells)


class SphereTissue(CellTissueBase):
    """A heterogeneous vertex-model tissue tiling a sphere.

    Parameters
    ----------
    vertices : array (Nv, 3)
        On the sphere ``|r| = radius`` (relative tolerance ``RADIUS_RTOL``).
    cells : sequence of sequences of int
        Vertex indices of each cell, counter-clockwise seen from outside.  The cells must
        tile the whole sphere (every edge shared by two cells, V - E + F = 2).
    radius : float
        Sphere radius R (centre at the origin).
    K_A, A0, K_L, L0 : float or array (Nc,)
        As in :class:`vmenv.Tissue`.
    area : {"planar", "girard"}
        Local planar approximation or exact spherical geometry.
    pressure_force : {"gradient", "quasi_spherical"}
        Forces: the gradient of the energy, or the quasi-spherical pressure force.
    gamma : float
        Friction coefficient, ``dr/dt = F/gamma``.
    cell_types : array of int (Nc,), optional
        Labels carried along for analysis.

    Notes
    -----
    The quasi-spherical force is not the gradient of an energy, so :func:`vmenv.relax`
    (FIRE, which accepts only downhill steps of :meth:`energy`) may stop short of a force
    balance with it; integrate it with :func:`vmenv.integrate` instead.
    """

    periodic = False
    box = None
    border = "closed"
    has_line_tension = False

    def __init__(self, vertices, cells, *, radius, K_A=1.0, A0=1.0, K_L=DEFAULT_K_L, L0=DEFAULT_L0,
                 area="planar", pressure_force="gradient", gamma=1.0, cell_types=None, _topology=None,
                 _validate=True):
        v = _as_vertices3(vertices)
        self._radius = _as_radius(radius)
        self._area = _as_choice("area", area, AREAS)
        self._pressure_force = _as_choice("pressure_force", pressure_force, PRESSURE_FORCES)
        if _topology is None:
            ptr, idx = _as_cell_table(cells, v.shape[0])
            topo = build_topology(ptr, idx, v.shape[0])
        else:
            topo = _topology
        nc = topo.n_cells
        self._v = _readonly(v)
        self._topo = topo
        self._params = {
            "K_A": _as_parameter("K_A", K_A, nc, positive=True),
            "A0": _as_parameter("A0", A0, nc),
            "K_L": _as_parameter("K_L", K_L, nc, positive=True),
            "L0": _as_parameter("L0", L0, nc, nonnegative=True),
        }
        self._gamma = float(gamma)
        if not (math.isfinite(self._gamma) and self._gamma > 0):
            raise ValueError(f"gamma must be finite and > 0, got {gamma}")
        self._types = None if cell_types is None else _as_types(cell_types, nc)
        if _validate:
            self._validate_mesh()

    # -- validation -------------------------------------------------------------------------
    def _validate_mesh(self):
        topo, v, r = self._topo, self._v, self._radius
        dist = np.sqrt(np.sum(v * v, axis=1))
        off = np.flatnonzero(np.abs(dist - r) > RADIUS_RTOL * r)
        if off.size:
            k = int(off[np.argmax(np.abs(dist[off] - r))])
            raise ValueError(f"vertex {k} is off the sphere: |r| = {dist[k]:.12g}, radius {r:.12g} "
                             f"(tolerance {RADIUS_RTOL:g} relative)")
        unused = np.flatnonzero(topo.vertex_degree == 0)
        if unused.size:
            raise ValueError(f"vertex {int(unused[0])} is used by no cell ({unused.size} unused vertices)")
        if topo.border_segments.shape[0]:
            h = int(np.flatnonzero(topo.twin < 0)[0])
            i, j = topo.border_segments[0]
            raise ValueError(f"edge {int(i)}->{int(j)} of cell {int(topo.he_cell[h])} has no neighbour cell; "
                             "the cells of a SphereTissue must tile the whole sphere")
        chi = euler_characteristic(self)
        if chi != 2:
            raise ValueError(f"the mesh has Euler characteristic V - E + F = {chi}, not 2: it does not tile a sphere")
        _, area, _, flags = self.geometry()
        bad = np.flatnonzero(flags == km.INVALID)
        if bad.size:
            c = int(bad[0])
            raise ValueError(f"cell {c} is clockwise seen from outside, degenerate or wider than a hemisphere "
                             f"(area {area[c]:.6g}); cells must be counter-clockwise seen from outside")
        bad = ks.bad_cells(self._v, topo.ptr, topo.idx, flags)
        if bad.size:
            raise ValueError(f"cell {int(bad[0])} is self-intersecting")
        total = float(np.sum(self._girard_areas()))
        sphere = 4.0 * math.pi * r * r
        if abs(total - sphere) > 1e-6 * sphere:
            raise ValueError(f"the cells cover {total:.12g}, but the sphere has area {sphere:.12g}; "
                             "they do not tile it once")

    def validate(self):
        """Re-run the mesh checks; raises ValueError naming the vertex or cell."""
        self._validate_mesh()
        return self

    # -- read-only state ----------------------------------------------------------------------

    @property
    def radius(self) -> float:
        return self._radius

    @property
    def area_method(self) -> str:
        return self._area

    @property
    def pressure_force(self) -> str:
        return self._pressure_force

    @property
    def line_tension(self):
        return np.zeros(0)








    # -- geometry -----------------------------------------------------------------------------
    def _geometry(self, planar):
        topo = self._topo
        ev = np.empty((topo.edges.shape[0], 4))
        area = np.empty(topo.n_cells)
        perim = np.empty(topo.n_cells)
        flags = np.empty(topo.n_cells, dtype=np.int8)
        ks.geometry(self._v, self._radius, topo.edges, topo.ptr, topo.idx, topo.he_edge, planar, ev, area,
                    perim, flags)
        return ev, area, perim, flags

    def geometry(self):
        """(edge table (Ne, 4) = chord, geodesic length, model length, 1/length; areas;
        perimeters; flags), with the tissue's area method."""
        return self._geometry(self._area == "planar")

    def _girard_areas(self):
        return self._geometry(False)[1]

    def areas(self):
        """Cell areas A_c with the tissue's area method, shape (Nc,)."""
        return self.geometry()[1]

    def perimeters(self):
        """Cell perimeters L_c (chords or geodesics), shape (Nc,)."""
        return self.geometry()[2]

    def normals(self):
        """Unit outward normals r/|r| at the vertices, shape (Nv, 3)."""
        return self._v / np.sqrt(np.sum(self._v ** 2, axis=1))[:, None]

    # -- energy and forces --------------------------------------------------------------------
    def energy(self, vertices=None) -> float:
        """Total energy at vertices (default: the tissue's), evaluated as given (not put back
        on the sphere), so that its 3D gradient is the full force."""
        d = self.dynamics()
        v = self._v if vertices is None else np.ascontiguousarray(vertices, dtype=np.float64)
        d.evaluate_geometry_at(v)
        return d.energy_evaluated()

    def forces(self, time=0.0, constrained=True, tangent=True, vertices=None):
        """Forces on the vertices, shape (Nv, 3).

        tangent=True: projected on the tangent plane at each vertex, the part that moves
        vertices kept on the sphere (what :func:`vmenv.forces` returns by default);
        tangent=False: the full 3D force before projection (``-dE/dr`` of the energy as a
        function of 3D positions for pressure_force="gradient").  ``time`` and
        ``constrained`` are accepted for the common interface; a closed sphere has no
        constrained vertices.
        """
        del time, constrained
        d = self.dynamics()
        v = self._v if vertices is None else np.ascontiguousarray(vertices, dtype=np.float64)
        out = d.full_forces(v)
        if tangent:
            ks.tangent_project(v, out)
        return out

    # -- copies ---------------------------------------------------------------------------------
    def _kwargs(self):
        return dict(radius=self._radius, K_A=self.K_A, A0=self.A0, K_L=self.K_L, L0=self.L0, area=self._area,
                    pressure_force=self._pressure_force, gamma=self._gamma, cell_types=self._types)

    def replace(self, **changes) -> "SphereTissue":
        """A copy with some of vertices, K_A, A0, K_L, L0, area, pressure_force, gamma,
        cell_types changed; the topology tables are shared."""
        allowed = {"vertices", "K_A", "A0", "K_L", "L0", "area", "pressure_force", "gamma", "cell_types"}
        unknown = set(changes) - allowed
        if unknown:
            raise ValueError(f"replace(): unknown field(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
        kw = self._kwargs()
        kw.update({k: v for k, v in changes.items() if k != "vertices"})
        vertices = changes.get("vertices", self._v)
        return SphereTissue(vertices, None, _topology=self._topo, _validate="vertices" in changes, **kw)

    def with_topology(self, topology: Topology, vertices) -> "SphereTissue":
        """A copy on a new topology (after T1 transitions); parameters stay per cell."""
        return SphereTissue(vertices, None, _topology=topology, _validate=False, **self._kwargs())

    def __repr__(self):
        return (f"SphereTissue(n_cells={self.n_cells}, n_vertices={self.n_vertices}, radius={self._radius:.4g}, "
                f"area={self._area!r}, pressure_force={self._pressure_force!r})")


# -- generator --------------------------------------------------------------------------------------
def _regions_csr(sv):
    """Sorted regions of a SphericalVoronoi as CSR (ptr, idx) and each entry's successor."""
    sv.sort_vertices_of_regions()
    sizes = np.array([len(r) for r in sv.regions], dtype=np.int64)
    ptr = np.zeros(sizes.size + 1, dtype=np.int64)
    np.cumsum(sizes, out=ptr[1:])
    idx = np.concatenate([np.asarray(r, dtype=np.int64) for r in sv.regions])
    nxt = np.arange(idx.size) + 1
    nxt[ptr[1:] - 1] = ptr[:-1]
    return ptr, idx, nxt, sizes


def _region_means(sv):
    """Mean of each region's vertices, shape (Nc, 3)."""
    ptr, idx, _, sizes = _regions_csr(sv)
    return np.add.reduceat(sv.vertices[idx], ptr[:-1], axis=0) / sizes[:, None]


def _oriented_regions(sv):
    """Regions of a SphericalVoronoi, each counter-clockwise seen from outside."""
    ptr, idx, nxt, sizes = _regions_csr(sv)
    p = sv.vertices[idx]
    centre = np.repeat(np.add.reduceat(p, ptr[:-1], axis=0) / sizes[:, None], sizes, axis=0)
    s = 0.5 * np.add.reduceat(np.cross(p - centre, p[nxt] - centre), ptr[:-1], axis=0)
    flip = np.einsum("ij,ij->i", s, sv.points) < 0
    cells = np.split(idx, ptr[1:-1])
    return [c[::-1] if f else c for c, f in zip(cells, flip)]


def spherical_voronoi(n_cells, radius, *, seed=None, lloyd=0, K_A=1.0, A0=None, K_L=DEFAULT_K_L, p0=3.6,
                      area="planar", pressure_force="gradient", gamma=1.0, cell_types=None) -> SphereTissue:
    """Random Voronoi tiling of a sphere (scipy.spatial.SphericalVoronoi of uniform seeds).

    Parameters
    ----------
    n_cells : int
        Number of cells (>= 4).
    radius : float
        Sphere radius.
    seed : int, None or numpy.random.Generator
        Source of randomness.
    lloyd : int
        Lloyd iterations (each seed moved to the direction of its cell's vertex mean) before
        the final tiling; makes cells more regular.
    K_A, K_L : float or array (Nc,)
    A0 : float or array (Nc,), optional
        Target areas; default the mean cell area ``4 pi R^2 / n_cells``.
    p0 : float
        Target shape index: ``L0 = p0 sqrt(A0)`` (A0 = its mean when A0 is per cell).
    area, pressure_force, gamma, cell_types :
        As in :class:`SphereTissue`.
    """
    from scipy.spatial import SphericalVoronoi

    if isinstance(n_cells, bool) or not isinstance(n_cells, (int, np.integer)) or n_cells < 4:
        raise ValueError(f"n_cells must be an integer >= 4, got {n_cells!r}")
    if isinstance(lloyd, bool) or not isinstance(lloyd, (int, np.integer)) or lloyd < 0:
        raise ValueError(f"lloyd must be an integer >= 0, got {lloyd!r}")
    r = _as_radius(radius)
    if not (math.isfinite(p0) and p0 > 0):
        raise ValueError(f"p0 must be finite and > 0, got {p0!r}")
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(int(n_cells), 3))
    pts /= np.linalg.norm(pts, axis=1)[:, None]
    for _ in range(lloyd):
        new = _region_means(SphericalVoronoi(pts, 1.0))
        pts = new / np.linalg.norm(new, axis=1)[:, None]
    sv = SphericalVoronoi(pts, 1.0)
    cells = _oriented_regions(sv)
    vertices = r * sv.vertices / np.linalg.norm(sv.vertices, axis=1)[:, None]
    mean_area = 4.0 * math.pi * r * r / n_cells
    a0 = mean_area if A0 is None else A0
    l0 = p0 * math.sqrt(float(np.mean(a0)) if np.mean(a0) > 0 else mean_area)
    return SphereTissue(vertices, cells, radius=r, K_A=K_A, A0=a0, K_L=K_L, L0=l0, area=area,
                        pressure_force=pressure_force, gamma=gamma, cell_types=cell_types)


# -- picture ------------------------------------------------------------------------------------------
def draw_sphere(t: SphereTissue, values=None, *, ax=None, cmap="coolwarm", centered=True, edgecolor="k",
                linewidth=0.3, label=None, colorbar=True):
    """A 3D picture of the tissue (matplotlib Poly3DCollection), cells coloured by values.

    values : array (Nc,), optional; ``centered`` puts 0 at the centre of the colour map.
    Returns the Axes3D.
    """
    import matplotlib.pyplot as plt
    from matplotlib import cm
    from matplotlib.colors import Normalize
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    if ax is None:
        fig = plt.figure(figsize=(5, 5))
        ax = fig.add_subplot(projection="3d")
    polys = [t.vertices[c] for c in t.cells]
    coll = Poly3DCollection(polys, edgecolor=edgecolor, linewidth=linewidth)
    if values is None:
        coll.set_facecolor((0.85, 0.85, 0.8, 1.0))
    else:
        vals = np.asarray(values, dtype=np.float64)
        if vals.shape != (t.n_cells,):
            raise ValueError(f"values must have one entry per cell ({t.n_cells}), got shape {vals.shape}")
        lo, hi = float(np.min(vals)), float(np.max(vals))
        if centered:
            m = max(abs(lo), abs(hi)) or 1.0
            lo, hi = -m, m
        norm = Normalize(lo, hi if hi > lo else lo + 1.0)
        mapper = cm.ScalarMappable(norm=norm, cmap=cmap)
        coll.set_facecolor(mapper.to_rgba(vals))
        if colorbar:
            mapper.set_array(vals)
            ax.figure.colorbar(mapper, ax=ax, shrink=0.6, label=label)
    ax.add_collection3d(coll)
    r = t.radius
    ax.set_xlim(-r, r)
    ax.set_ylim(-r, r)
    ax.set_zlim(-r, r)
    ax.set_box_aspect((1, 1, 1))
    ax.set_axis_off()
    return ax


# -- the gauge-symmetry measurement ---------------------------------------------------------------
def _gauge_change(t, dP):
    """Forces before and after A0 -> A0 + dP/K_A (full 3D and tangential change)."""
    f = t.forces(tangent=False)
    t2 = t.replace(A0=t.A0 + dP / t.K_A)
    df = t2.forces(tangent=False) - f
    u = t.normals()
    df_t = df - np.sum(df * u, axis=1)[:, None] * u
    return f, df, df_t


def _slope(x, y):
    if len(x) < 2:
        return math.nan
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def gauge_scaling(radii=None, *, cell_area=1.0, dP=1.0, seed=0, lloyd=2, K_A=(1.0, 2.0), p0=3.6, P0=None) -> dict:
    """Measure how each sphere model breaks the gauge symmetry ``A0 -> A0 + dP/K_A`` (``P0=`` is the deprecated name of ``dP``).

    At fixed cell size (mean area ``cell_area``) on spheres of the given radii (default a
    decade, D/R from about 0.5 to 0.05), with K_A drawn at random among the values given
    (a heterogeneous tissue), measure the force change ``dF`` under the transformation:

    - planar approximation with gradient forces: RMS over vertices of the full 3D ``|dF|``
      and of its tangential part, their log-log slopes against R, and the paper's estimate
      ``(3 dP/2)(D/R) l`` (``D = 2 sqrt(<A>/pi)`` the cell diameter, ``l`` the mean edge
      length, the force scale of the paper's sum over the three cells at a vertex);
    - quasi-spherical forces (planar and Girard areas) and Girard areas with gradient forces:
      ``max |dF| / max |F|``, which should be round-off.

    Returns
    -------
    dict with arrays per radius (``radius``, ``n_cells``, ``D_over_R``, ``dF_full``,
    ``dF_tangent``, ``estimate``, ``magnitude_ratio`` = dF_full/estimate,
    ``rel_quasi_spherical_planar``, ``rel_quasi_spherical_girard``, ``rel_girard_gradient``)
    and the scalars ``slope_full``, ``slope_tangent``, ``slope_tangent_vs_D_over_R``,
    ``cell_diameter``, ``P0`` (the shift dP used).
    """
    if P0 is not None:
        import warnings

        warnings.warn("gauge_scaling(P0=...) is deprecated; the shift is called dP", DeprecationWarning, stacklevel=2)
        dP = P0
    if radii is None:
        d = 2.0 * math.sqrt(cell_area / math.pi)
        radii = d / np.geomspace(0.5, 0.05, 5)
    radii = np.asarray(radii, dtype=np.float64)
    rng = np.random.default_rng(seed)
    kvals = np.atleast_1d(np.asarray(K_A, dtype=np.float64))
    rows = {k: [] for k in ("n_cells", "D_over_R", "dF_full", "dF_tangent", "estimate", "edge_length",
                            "rel_quasi_spherical_planar", "rel_quasi_spherical_girard", "rel_girard_gradient")}
    diam = []
    for r in radii:
        n = max(4, int(round(4.0 * math.pi * r * r / cell_area)))
        base = spherical_voronoi(n, r, seed=rng, lloyd=lloyd, p0=p0)
        ka = rng.choice(kvals, size=n)
        t = base.replace(K_A=ka)
        a = t.areas()
        D = 2.0 * math.sqrt(float(np.mean(a)) / math.pi)
        ell = float(np.mean(t.geometry()[0][:, 0]))
        _, df, df_t = _gauge_change(t, dP)
        rows["n_cells"].append(n)
        rows["D_over_R"].append(D / r)
        rows["dF_full"].append(float(np.sqrt(np.mean(np.sum(df * df, axis=1)))))
        rows["dF_tangent"].append(float(np.sqrt(np.mean(np.sum(df_t * df_t, axis=1)))))
        rows["estimate"].append(1.5 * dP * (D / r) * ell)
        rows["edge_length"].append(ell)
        diam.append(D)
        for key, kw in (("rel_quasi_spherical_planar", dict(area="planar", pressure_force="quasi_spherical")),
                        ("rel_quasi_spherical_girard", dict(area="girard", pressure_force="quasi_spherical")),
                        ("rel_girard_gradient", dict(area="girard", pressure_force="gradient"))):
            tk = t.replace(**kw)
            f, dfk, _ = _gauge_change(tk, dP)
            rows[key].append(float(np.max(np.abs(dfk)) / np.max(np.abs(f))))
    out = {k: np.asarray(v) for k, v in rows.items()}
    out["radius"] = radii
    out["magnitude_ratio"] = out["dF_full"] / out["estimate"]
    out["slope_full"] = _slope(radii, out["dF_full"])
    out["slope_tangent"] = _slope(radii, out["dF_tangent"])
    out["slope_tangent_vs_D_over_R"] = _slope(out["D_over_R"], out["dF_tangent"])
    out["cell_diameter"] = float(np.mean(diam))
    out["P0"] = float(dP)
    return out
