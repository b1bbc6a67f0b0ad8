"""The declarative Scene: what an environment simulates, and what it must compute.

A :class:`Scene` fixes the geometry and border, the number of cells and how their
heterogeneity is drawn, T1s, the integrator and its substeps, and the observables.  From it
(and the task's needs) :meth:`Scene.plan` derives a :class:`Plan`: the environment computes
only what the plan lists (no stress tensor unless observed or rewarded, no T1 search when
T1s are off, no border terms in a periodic scene, no picture unless rendering).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from .. import validate
from ..dynamics.events import T2_AREA
from ..errors import InputError
from ..tissue import generate
from . import step_kernel as kb

GEOMETRIES = ("periodic", "free", "fixed", "driven")
# bounds on what a scene may ask for: an environment of more cells than this steps too slowly
# to learn from, and a frame larger than 4096^2 pixels is only memory (bad_alloc in the renderer)
MAX_CELLS = 100_000
MAX_LAYOUTS = 1000
MAX_SUBSTEPS = 10_000  # engine steps per control step: beyond, one env.step takes minutes
MIN_RENDER, MAX_RENDER = 16, 4096
GROUPINGS = ("types", "stripes")
OBSERVABLE_GROUPS = ("shape", "area", "pressure", "stress", "elongation", "neighbours", "t1", "groups")
DEFAULT_OBSERVABLES = ("shape", "area", "pressure", "stress", "elongation", "neighbours", "t1")


@dataclass(frozen=True)
class Plan:
    """What one control step computes (derived from a Scene and a task)."""

    need: int  # bit mask of vmenv.envs.step_kernel.NEED_*
    t1: bool
    border_terms: bool  # the scene has a border (informational: the engine's loop reads the tissue)
    zpg: bool  # subtract the mean pressure inside the force kernel (conditioning only)

    @property
    def stress(self) -> bool:
        return bool(self.need & kb.NEED_STRESS)


@dataclass(frozen=True)
class Scene:
    """What is simulated.

    Parameters
    ----------
    geometry : "periodic", "free", "fixed" or "driven"
        Periodic box, free-standing patch, patch with its border vertices held in place, or
        patch whose border vertices move with the affine velocity field ``v = flow r``
        (:class:`vmenv.tissue.AffineFlow`).
    flow : 2x2 tuple
        Velocity gradient of a driven border (default a slow pure shear).
    gamma : float
        Friction coefficient of ``dr/dt = F / gamma``.
    n_cells : int
        Number of cells (12 to ``MAX_CELLS`` = 100 000).
    lloyd : int
        Lloyd iterations of the Voronoi layouts (>= 2 gives well-shaped cells).
    n_layouts, layout_seed : int
        Initial geometries are drawn from ``n_layouts`` Voronoi layouts made once from
        ``layout_seed`` (cached), so a reset costs no tessellation.
    groups, n_groups : "types" or "stripes", int
        Cell groups for the per-group action mode and the pattern task: random types
        (``vmenv.generate.assign_types``) or vertical stripes of the box.
    K_A : float or tuple
        Mean area stiffness of each group (a float: the same for all).
    K_A_spread, A0_spread : float
        Per-cell log-normal spread of K_A and relative normal spread of A0.
    p0 : float
        Target shape index: ``L0 = p0 sqrt(<A>)``.
    K_L : float
        Perimeter stiffness.
    line_tension : float
        External tension on the border edges of a free patch.
    t1 : bool
        T1 transitions on or off; ``t1_threshold`` in units of ``sqrt(<A>)``.
    t2, t2_area : bool, float
        T2s (needs ``t1``): a three-sided cell whose area falls below ``t2_area`` (in units of
        the starting ``<A>``, the engine's default ``vmenv.dynamics.events.T2_AREA``) is
        removed, as ``vmenv.integrate`` does; the episode goes on with one cell less.
    method, dt, substeps : integrator ("euler" or "rk4"), step and substeps per control step
        (at most ``MAX_SUBSTEPS`` = 10 000).
    observables : tuple of str
        Groups of the observation vector (see :mod:`vmenv.envs.observations`).
    border_terms : bool or None
        Informational (``Plan.border_terms``): None means "the geometry has a border".  The
        step loop is the engine's, which handles borders by the tissue's border kind.
    render_size : (H, W) of rgb_array frames, integers from 16 to 4096.

    Notes
    -----
    Every field is checked when the scene is made: a bad one is an
    :class:`vmenv.errors.InputError` naming it (``Scene.dt must be ...``).
    """

    geometry: str = "periodic"
    n_cells: int = 64
    lloyd: int = 2
    n_layouts: int = 4
    layout_seed: int = 0
    groups: str = "types"
    n_groups: int = 2
    K_A: float | tuple = (1.0, 2.0)
    K_A_spread: float = 0.1
    A0_spread: float = 0.1
    p0: float = 3.7
    K_L: float = 1.0
    line_tension: float = 0.0
    flow: tuple = ((0.01, 0.0), (0.0, -0.01))
    gamma: float = 1.0
    t1: bool = True
    t1_threshold: float = 0.05
    t2: bool = True
    t2_area: float = T2_AREA
    method: str = "euler"
    dt: float = 0.05
    substeps: int = 5
    observables: tuple = field(default=DEFAULT_OBSERVABLES)
    border_terms: bool | None = None
    render_size: tuple = (256, 256)

    def __post_init__(self):
        _check_choice("geometry", self.geometry, GEOMETRIES)
        _check_choice("groups", self.groups, GROUPINGS)
        _check_choice("method", self.method, tuple(kb.METHOD_CODES))
        _check_int("n_cells", self.n_cells, 12, MAX_CELLS)
        _check_int("lloyd", self.lloyd, 0, generate.MAX_LLOYD)
        _check_int("n_layouts", self.n_layouts, 1, MAX_LAYOUTS)
        _check_int("n_groups", self.n_groups, 1, self.n_cells)
        _check_int("layout_seed", self.layout_seed, 0)
        _check_int("substeps", self.substeps, 1, MAX_SUBSTEPS)
        for name in ("dt", "K_L", "p0", "t1_threshold", "gamma", "t2_area"):
            validate.positive(f"Scene.{name}", getattr(self, name))
        for name in ("K_A_spread", "A0_spread"):
            validate.nonnegative(f"Scene.{name}", getattr(self, name))
        validate.finite("Scene.line_tension", self.line_tension)
        for name in ("t1", "t2"):
            validate.instance(f"Scene.{name}", getattr(self, name), (bool, np.bool_), what="true or false")
        try:
            ka = self.group_K_A
        except (TypeError, ValueError):
            ka = None
        if ka is None or ka.shape != (self.n_groups,) or not np.all(np.isfinite(ka) & (ka > 0)):
            raise InputError(f"Scene.K_A must be a positive float or {self.n_groups} positive floats, got {self.K_A!r}")
        if self.line_tension != 0.0 and self.geometry != "free":
            raise InputError("Scene.line_tension acts on the border of a free patch; geometry is "
                             f"{self.geometry!r}")
        try:
            g = np.asarray(self.flow, dtype=np.float64)
        except (TypeError, ValueError):
            g = np.zeros(0)
        if g.shape != (2, 2) or not np.all(np.isfinite(g)):
            raise InputError(f"Scene.flow must be a finite 2x2 velocity gradient, got {self.flow!r}")
        if isinstance(self.observables, str) or not isinstance(self.observables, (tuple, list)):
            raise InputError(f"Scene.observables must be a tuple of group names from {OBSERVABLE_GROUPS}, "
                             f"got {self.observables!r}")
        bad = [o for o in self.observables if o not in OBSERVABLE_GROUPS]
        if bad or not self.observables:
            raise InputError(f"Scene.observables: unknown group(s) {bad}; choose from {OBSERVABLE_GROUPS}")
        size = self.render_size
        if not (isinstance(size, (tuple, list)) and len(size) == 2
                and all(isinstance(n, (int, np.integer)) and not isinstance(n, bool) and
                        MIN_RENDER <= n <= MAX_RENDER for n in size)):
            raise InputError(f"Scene.render_size must be (H, W), integers in [{MIN_RENDER}, {MAX_RENDER}] pixels, "
                             f"got {size!r}")

    @property
    def group_K_A(self) -> np.ndarray:
        ka = np.atleast_1d(np.asarray(self.K_A, dtype=np.float64))
        return np.full(self.n_groups, ka[0]) if ka.size == 1 else ka

    @property
    def control_time(self) -> float:
        """Simulated time per control step."""
        return self.dt * self.substeps

    def plan(self, extra=()) -> Plan:
        """The computations a step needs: the scene's observables plus the task's ``extra``."""
        wanted = set(self.observables) | set(extra)
        need = 0
        if "pressure" in wanted:
            need |= kb.NEED_PRESSURE
        if "stress" in wanted:
            need |= kb.NEED_STRESS
        if "elongation" in wanted:
            need |= kb.NEED_ELONGATION
        if "groups" in wanted:
            need |= kb.NEED_GROUPS
        border = self.geometry != "periodic" if self.border_terms is None else bool(self.border_terms)
        return Plan(need=need, t1=bool(self.t1), border_terms=border, zpg=self.geometry != "free")

    # -- drawing tissues ------------------------------------------------------------------
    def layouts(self):
        """The cached base layouts of this scene (tissues with unit mean area)."""
        return [self.layout(k) for k in range(self.n_layouts)]

    def layout(self, k):
        """Base layout k, made on first use (a reset relaxes only the layout it draws) and
        kept in a bounded LRU cache keyed on :meth:`layout_key`."""
        key = self.layout_key()
        entry = _LAYOUTS.get(key)
        if entry is None:
            entry = _LAYOUTS[key] = {}
            while len(_LAYOUTS) > LAYOUT_CACHE_SIZE:
                _LAYOUTS.popitem(last=False)  # least recently used
        _LAYOUTS.move_to_end(key)
        if k not in entry:
            entry[k] = self._make_layout(k)
        return entry[k]

    def layout_key(self) -> tuple:
        """Everything :meth:`_make_layout` reads: the key of the (bounded, LRU) layout cache.
        The border kind enters only as periodic or patch: free, fixed and driven patches
        relax the same way (held border for fixed and driven) and differ in what follows."""
        kind = "periodic" if self.geometry == "periodic" else ("free" if self.geometry == "free" else "held")
        return (kind, self.n_cells, self.lloyd, self.n_layouts, self.layout_seed, float(self.p0), float(self.K_L),
                _LAYOUT_RELAX_TIME, _LAYOUT_T1, _LAYOUT_DT)

    def _make_layout(self, k):
        """Layout k: a Voronoi tessellation relaxed briefly (T1s on) with
        uniform parameters, so that episodes do not start on the near-zero edges of a raw
        tessellation.  A draw that cannot be relaxed is replaced by the next one."""
        from ..errors import SimulationError
        from ..dynamics.integrate import integrate

        last = None
        for attempt in range(_LAYOUT_ATTEMPTS):
            rng = np.random.default_rng(np.random.SeedSequence([self.layout_seed, k, attempt]))
            if self.geometry == "periodic":
                t = generate.periodic_voronoi(self.n_cells, seed=rng, lloyd=self.lloyd)
            else:
                t = generate.voronoi_patch(self.n_cells, seed=rng, lloyd=self.lloyd)
                if self.geometry in ("fixed", "driven"):
                    t = t.replace(border="fixed")
            a = float(np.mean(t.areas()))
            t = t.replace(K_A=1.0, A0=a, K_L=self.K_L, L0=self.p0 * math.sqrt(a))
            # first the fixed-step Euler loop the environments run (a cold start then compiles
            # one loop), then, if the raw tessellation is too rough for it, adaptive dopri5;
            # t2=False: the environment's spaces are sized by n_cells
            for steps in (dict(method="euler", dt=_LAYOUT_DT), dict(method="dopri5")):
                try:
                    return integrate(t, _LAYOUT_RELAX_TIME, t1=True, t2=False,
                                     t1_threshold=_LAYOUT_T1 * math.sqrt(a), **steps).tissue
                except SimulationError as exc:
                    last = exc
        raise InputError(f"Scene: could not relax a {self.geometry} layout of {self.n_cells} cells in "
                         f"{_LAYOUT_ATTEMPTS} draws ({last}); try more cells or lloyd")

    def cell_groups(self, tissue, rng) -> np.ndarray:
        """Group label of each cell: the tissue's cell_types if set, else by the scene rule."""
        if tissue.cell_types is not None:
            g = np.asarray(tissue.cell_types, dtype=np.int64)
            if g.min() < 0 or g.max() >= self.n_groups:
                raise InputError(f"tissue cell_types must lie in [0, {self.n_groups}) for this scene, "
                                 f"got range [{g.min()}, {g.max()}]")
            return g
        if self.groups == "types":
            return generate.assign_types(tissue.n_cells, self.n_groups, seed=rng).astype(np.int64)
        x = cell_centres(tissue)[:, 0]
        lo, hi = (0.0, tissue.box[0]) if tissue.periodic else (x.min(), x.max() + 1e-12)
        return np.minimum(((x - lo) / (hi - lo) * self.n_groups).astype(np.int64), self.n_groups - 1)

    def draw(self, rng: np.random.Generator):
        """A fresh tissue: a random layout with heterogeneity drawn from rng."""
        base = self.layout(int(rng.integers(self.n_layouts)))
        groups = self.cell_groups(base, rng)
        n = base.n_cells
        mean_area = float(np.mean(base.areas()))
        ka = self.group_K_A[groups] * np.exp(self.K_A_spread * rng.standard_normal(n))
        a0 = mean_area * np.maximum(1.0 + self.A0_spread * rng.standard_normal(n), 0.2)
        kw = dict(K_A=ka, A0=a0, K_L=self.K_L, L0=self.p0 * math.sqrt(mean_area), cell_types=groups)
        if self.line_tension:
            kw["line_tension"] = self.line_tension
        if self.gamma != 1.0:
            kw["gamma"] = float(self.gamma)
        if self.geometry == "driven":
            from ..tissue.tissue import AffineFlow

            kw["border"] = "driven"
            kw["border_velocity"] = AffineFlow(self.flow)
        return base.replace(**kw)


_LAYOUTS: OrderedDict = OrderedDict()
LAYOUT_CACHE_SIZE = 16  # scenes' layout sets kept per process (least recently used dropped)
_LAYOUT_ATTEMPTS = 5
_LAYOUT_RELAX_TIME = 5.0
_LAYOUT_T1 = 0.1  # generous T1 threshold for the relaxation of a raw tessellation
_LAYOUT_DT = 0.02  # explicit Euler: the env's own compiled loop, so a cold start compiles one loop


def cell_centres(tissue) -> np.ndarray:
    """Vertex mean of each cell (unwrapped around its first vertex, then wrapped into the box)."""
    topo = tissue.topology
    ev = tissue.geometry()[0]
    d = ev[topo.he_edge, :2] * topo.he_sign[:, None]
    out = np.empty((tissue.n_cells, 2))
    v = tissue.vertices
    for c in range(tissue.n_cells):
        h0, h1 = topo.ptr[c], topo.ptr[c + 1]
        steps = np.vstack([np.zeros(2), np.cumsum(d[h0:h1 - 1], axis=0)])
        out[c] = v[topo.idx[h0]] + steps.mean(axis=0)
    if tissue.periodic:
        out = np.mod(out, tissue.box)
    return out


def _check_choice(name, value, choices):
    validate.one_of(f"Scene.{name}", value, choices)


def _check_int(name, value, minimum, maximum=None):
    validate.integer(f"Scene.{name}", value, minimum=minimum, maximum=maximum)
