"""Layer 5: drivers. Overdamped dynamics ``dr/dt = F/gamma`` and FIRE energy minimisation.

Methods (see ``benchmarks/`` for the work-precision measurements behind the defaults):

==========  ========  ================================================================
method      order     notes
==========  ========  ================================================================
euler       1         fixed step ``dt`` (compiled loop where dopri5's is)
rk4         4         fixed step ``dt`` (compiled loop where dopri5's is)
dopri5      5(4)      adaptive Dormand-Prince, FSAL, PI step control; the default; its step
                      loop is compiled (vmenv.kernels.stepper) for planar tissues whose border
                      velocity is an array or an AffineFlow, 4-10x faster than the Python loop
rosenbrock  2(3)      linearly implicit W-method on the sparse Hessian (vmenv.dynamics.stiff), for stiff
                      tissues (K_A over decades, long horizons, moderate accuracy)
bdf         1-5       scipy's variable-order BDF stepper with the sparse analytic Jacobian
                      (vmenv.dynamics.stiff), for stiff tissues at tight tolerances
rkc         2         Runge-Kutta-Chebyshev, stabilised explicit: ~sqrt(h rho) force evaluations
                      a step and no linear algebra (vmenv.dynamics.rkc), for stiff tissues at
                      scale and moderate accuracy
==========  ========  ================================================================

Error control of ``dopri5``: the local error of every vertex coordinate is kept below
``atol + rtol * ell``, where ``ell = sqrt(<A_c>)`` is the tissue's cell length.  Positions
are not scaled by their own magnitude (as ``solve_ivp`` does) because a vertex's distance
from the origin carries no meaning: the tolerance must not change when the tissue is
translated.

Every accepted step is checked: finite positions and forces, every cell counter-clockwise
and simple (the force pass flags cells for free; only non-convex ones get the full
self-intersection test) and, in a tissue with a border, no two border edges crossing (a
free border folded onto itself).  Topological events (:mod:`vmenv.surgery`, through the one
hand-off :class:`vmenv.dynamics.events.TopologyEvents`) are applied between steps: T1s on
edges below ``t1_threshold`` (in the bulk and at free, fixed and driven borders) and T2s of
triangles below ``t2_area``.  An adaptive method rejects a failing step
and shrinks it; when the step has shrunk 1e4-fold against a cell that keeps pinching (an
edge next to a recent T1 buckling, a vertex pushed onto an edge of its own cell), it tries
the event that unblocks it (a "rescue", listed with the others): a T2 of a small blocking
triangle, a T1 on an edge of the blocking cell or of its neighbours, with the new edge in
one of several geometries, or a fold of a zero-width spike of the blocking cell (a T3-like
event that moves no vertex, :func:`vmenv.tissue.surgery.plan_fold`), and when none of these
helps, the cut of a cell pinched by its own vertex (:func:`~vmenv.tissue.surgery.plan_pinch`)
or the T3 of a free border folding onto itself (:func:`~vmenv.tissue.surgery.plan_t3`); it is
kept if the mesh is valid and the blocking cell can then move on further than before.  With
``t1=False`` a run that stops where its physics needed such an event says so
(:data:`TOPOLOGY_NEEDED`, naming the collapsed edge or the pinching cells) and tells the user to
switch T1s on; a dopri5 run that crawls at collapsed edges stops early (:data:`CRAWL_CHECK`).  A fixed-step method raises :class:`vmenv.SimulationError`
naming the step, the time and the cells, with the last valid tissue and the trajectory so
far attached; so does an adaptive one whose step underflows.  Every such decision uses
lengths and areas only, so gauge-equivalent tissues make the same ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .. import validate
from ..errors import InputError, SimulationError, warn_deprecated
from ..kernels import step_control as ctl
from ..physics import gauge as _gauge
from ..kernels import stepper
from ..tissue.tissue import AffineFlow, Tissue
from ..tissue.surgery import T1Event, T2Event
from .events import T2_AREA, EventOutcome, TopologyEvents, _cell_edges, check_tissue  # noqa: F401  (the hand-off; T2_AREA re-exported)

METHODS = ("euler", "rk4", "dopri5", "rosenbrock", "bdf", "rkc")  # rosenbrock, bdf: vmenv.dynamics.stiff; rkc: .rkc
RESCUE_STEP_RATIO = 1e-4  # a rescue T1 is tried when the step has shrunk this much at a mesh barrier
UNDERFLOW_MESSAGE = ("dopri5 step size underflow: steps no longer advance the time (a mesh the state cannot be "
                     "advanced through, or a problem too stiff for dopri5: try method='rosenbrock' or 'bdf', or "
                     "rescale the parameters)")
# what a run with T1s off says when its physics needed a neighbour exchange (the soak counts
# these errors as the right answer of a fixed-topology scene)
TOPOLOGY_NEEDED = "a topological change is needed here"
# a T1-off run checks its pace every CRAWL_CHECK steps + rejections, and stops when an edge has
# been below CRAWL_LENGTH t1_threshold (collapsed) at CRAWL_CHECKS checks in a row
# and, at the pace of the steps between them, t_end is out of reach of max_steps (it would crawl
# at the collapsed edge to the step budget)
CRAWL_CHECK = 1000
CRAWL_CHECKS = 3
CRAWL_LENGTH = 1e-3
CRAWL_MESSAGE = "the run crawls at a collapsed edge"


class StepOptions(NamedTuple):
    """What every step loop is given besides the state: the method, the step or first trial
    step ``dt``, the tolerances, the step budget and the gauge (for the error messages)."""

    method: str
    dt: float | None
    rtol: float
    atol: float
    max_steps: int
    gauge: str | float
FIXED_STEP = ("euler", "rk4")
MAX_FIXED_RESCUES = 8  # rescue events in a row at one fixed step before the run gives up


@dataclass
class Trajectory:
    """What a run produced.

    times : (n_saved,) ; vertices : (n_saved, Nv, 2) saved positions (periodic positions are
    not wrapped, so displacements are continuous; Nv is the starting tissue's count: the two
    vertices each T2 frees stay as rows no cell uses, frozen where they merged) ;
    tissue : the final Tissue (without freed vertices) ; t1_events : list of T1Event ;
    t2_events : list of T2Event (removed cells) ; n_steps, n_rejected, n_force_evals : counters ;
    A0 : (n_saved, Nc) target areas at each save when gauge="zpg", else None; its columns are
    the starting tissue's cells, NaN once a cell is removed ;
    mean_pressure : (n_saved,) <P_c> at each save in the gauge of the run.
    Cells are named by their ids (``Tissue.cell_ids``) in events; :meth:`cell_ids_at` gives
    the cells of a frame, :meth:`frame` the whole tissue.
    """

    times: np.ndarray
    vertices: np.ndarray
    tissue: Tissue
    t1_events: list
    n_steps: int
    n_rejected: int
    n_force_evals: int
    method: str
    gauge: str | float  # "raw", "zpg" or the gauge pressure P_g of a fixed gauge
    mean_pressure: np.ndarray
    A0: np.ndarray | None = None
    topologies: list = field(default_factory=list)  # (first frame index, Topology)
    t2_events: list = field(default_factory=list)
    tissues: list = field(default_factory=list)  # (first frame index, Tissue of that topology), vertices not compacted

    @property
    def n_t1(self) -> int:
        return len(self.t1_events)

    @property
    def n_t2(self) -> int:
        return len(self.t2_events)

    def tissue_at(self, k: int) -> Tissue:
        """Deprecated name of :meth:`frame`."""
        warn_deprecated("Trajectory.tissue_at(k)", "Trajectory.frame(k)")
        return self.frame(k)

    def _template(self, k):
        k = int(range(len(self.times))[k])
        entries = self.tissues or [(s, self.tissue.with_topology(t, self.tissue.vertices)) for s, t in self.topologies]
        if not entries:
            return k, self.tissue
        out = entries[0][1]
        for start, t in entries:
            if start <= k:
                out = t
        return k, out

    def cell_ids_at(self, k: int):
        """Ids of the cells of saved frame k, in that frame's cell order."""
        return self._template(k)[1].cell_ids

    def frame(self, k: int) -> Tissue:
        """The tissue of saved frame k (with the topology and cells in force at that frame)."""
        k, template = self._template(k)
        # each vertex has its own row (by id) through the run; freed ones are NaN in files
        first = self.tissues[0][1] if self.tissues else template
        ids = getattr(template, "vertex_ids", None)
        rows = _columns(first.vertex_ids, ids) if ids is not None else slice(0, template.n_vertices)
        tissue = template.with_topology(template.topology, self.vertices[k][rows])
        if self.A0 is not None:
            first = self.tissues[0][1] if self.tissues else tissue
            a0 = self.A0[k]
            if hasattr(tissue, "cell_ids"):
                a0 = a0[_columns(first.cell_ids, tissue.cell_ids)]
            tissue = tissue.replace(A0=a0)
        compact = getattr(tissue, "compacted", None)
        return tissue if compact is None else compact()


def _columns(first_ids, ids):
    """Column of each cell id of ids among the starting cells first_ids."""
    order = np.argsort(first_ids)
    return order[np.searchsorted(first_ids, ids, sorter=order)]


class _Recorder:
    def __init__(self, save_times, tissue, zpg):
        n = save_times.size
        self.times = save_times
        self.vertices = np.empty((n,) + tissue.vertices.shape)  # (Nv, 2), or (Nv, 3) on a sphere
        self.mean_pressure = np.empty(n)
        self.A0 = np.empty((n, tissue.n_cells)) if zpg else None
        self.first_ids = getattr(tissue, "cell_ids", None)
        self.count = 0
        self.on_save = None  # optional callback(k, time, tissue) after each saved frame
        self.topologies = [(0, tissue.topology)]
        self.tissues = [(0, tissue)]

    def save(self, verts, dyn):
        """Save a frame; dyn must have been evaluated at verts."""
        k = self.count
        self.vertices[k] = verts
        self.mean_pressure[k] = dyn.mean_pressure()
        if self.A0 is not None:
            a0 = dyn.target_areas()
            if a0.size == self.A0.shape[1]:
                self.A0[k] = a0
            else:  # T2s removed cells: columns stay the starting cells'
                self.A0[k] = np.nan
                self.A0[k, _columns(self.first_ids, dyn.tissue.cell_ids)] = a0
        self.count += 1
        if self.on_save is not None:
            self.on_save(k, float(self.times[k]), dyn.tissue_with(verts))

    def new_topology(self, dyn):
        self.topologies.append((self.count, dyn.topo))
        self.tissues.append((self.count, dyn.tissue))

    def trim(self, n):
        del self.topologies[n:]
        del self.tissues[n:]

    def trajectory(self, tissue, events, counts, method, gauge):
        n = self.count
        return Trajectory(
            times=self.times[:n].copy(), vertices=self.vertices[:n].copy(), tissue=tissue,
            t1_events=[e for e in events if not isinstance(e, T2Event)], n_steps=counts[0], n_rejected=counts[1],
            n_force_evals=counts[2], method=method, gauge=gauge, mean_pressure=self.mean_pressure[:n].copy(),
            A0=None if self.A0 is None else self.A0[:n].copy(), topologies=list(self.topologies),
            t2_events=[e for e in events if isinstance(e, T2Event)], tissues=list(self.tissues),
        )


def _save_times(t_start, t_end, save_every, save_at, frame_bytes):
    """The frame times: ``save_at`` (finite, increasing, inside [t_start, t_end]), or every
    ``save_every`` from t_start with t_end last, or the start and the end.  The frames'
    memory (``frame_bytes`` each) is checked before anything is allocated."""
    if save_at is not None and save_every is not None:
        raise InputError("integrate: give save_every or save_at, not both (save_at lists every frame time; "
                         "add the regular times to it with numpy.arange if you want both)")
    if save_at is not None:
        s = validate.times("save_at", save_at, t_start, t_end, where="integrate")
        validate.memory(f"{s.size} frames", s.size * frame_bytes, where="integrate")
        return s
    if save_every is None:
        return np.array([t_start, t_end]) if t_end > t_start else np.array([t_start])
    save_every = validate.positive("save_every", save_every, where="integrate")
    frames = math.floor((t_end - t_start) / save_every + 1e-9) + 2.0  # float: 1e300 frames must not overflow
    validate.memory(f"save_every={save_every:g} from t={t_start:g} to {t_end:g} ({frames:.3g} frames)",
                    frames * frame_bytes, where="integrate", hint="raise save_every")
    n = int(math.floor((t_end - t_start) / save_every + 1e-9))
    s = t_start + save_every * np.arange(n + 1)
    if t_end - s[-1] > 1e-9 * save_every:
        s = np.append(s, t_end)
    return s


def _frame_bytes(t, zpg):
    """Memory of one saved frame: positions, time and mean pressure (and targets with zpg)."""
    return 8 * (t.vertices.size + 2 + (t.n_cells if zpg else 0))


def _check_fixed_budget(method, dt, save_times, t_start, max_steps):
    """A fixed step takes a known number of steps: refuse a run that max_steps cannot finish
    before its first step, instead of failing at step max_steps after hours."""
    targets = save_times[1:] if save_times[0] <= t_start + 1e-12 else save_times  # the start frame takes no step
    gaps = np.diff(np.concatenate([[t_start], targets]))
    with np.errstate(over="ignore"):
        steps = float(np.sum(np.maximum(1.0, np.ceil(gaps / dt - 1e-9))))
    if steps > max_steps:
        raise InputError(f"integrate: method {method!r} with dt={dt:g} needs {steps:.4g} steps from t={t_start:g} to "
                         f"{float(save_times[-1]):g}, more than max_steps={max_steps}; raise dt or max_steps")


class _Run(TopologyEvents):
    """State shared by the steppers: the topological events (:class:`TopologyEvents`), plus
    validation, the start of a run and its failure report."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._crawl = []  # (steps + rejections, time) at the last pace checks that found an edge collapsed

    def evaluate(self, verts, time):
        """Velocity at verts and the cells that make verts invalid (empty when valid)."""
        k = self.dyn.velocity(verts, time)
        bad = self.dyn.bad_cells(self.check_simple)
        if bad.size == 0 and not np.all(np.isfinite(k)):
            bad = np.array([-1])
        return k, bad

    def start(self, verts, time, save_times, recorder, method, gauge):
        """(state as a fresh array, its velocity, index of the next frame to save): fails if
        the initial state is invalid, and saves the first frame when it is at the start."""
        y = np.array(verts, dtype=np.float64)
        k1, bad = self.evaluate(y, time)
        if bad.size:
            self.fail("the initial state is invalid", 0, time, bad, y, recorder, (0, 0, self.n_evals), method, gauge)
        if save_times[0] <= time + 1e-12:
            recorder.save(y, self.dyn)  # before any step-size probe moves the dynamics' state
            return y, k1, 1
        return y, k1, 0

    def project(self, y):
        """y put back on the dynamics' constraint manifold (e.g. a sphere), if it has one."""
        return self.dyn.project(y)

    def fail(self, message, step, time, cells, verts_valid, recorder, counts, method, gauge):
        last = self.tissue_now(verts_valid)
        traj = recorder.trajectory(last, self.events, counts, method, gauge) if recorder else None
        cells = [int(c) for c in np.asarray(cells).ravel()[:20] if c >= 0]
        where = f" (cells {cells})" if cells else ""
        why = ""
        if self.t1_off and step > 0 and method not in FIXED_STEP:  # a fixed step fails on its size
            why = self.topology_needed(verts_valid, cells)
        raise SimulationError(f"{message} at step {step}, time {time:.6g}{where}{why}", step=step, time=time,
                              cells=cells, last_valid=last, trajectory=traj)

    def crawling(self, y, time, count, t_end, max_steps):
        """At a pace check of a T1-off run (every CRAWL_CHECK steps + rejections, count of them
        so far): whether it crawls at a collapsed edge (see CRAWL_CHECK), and the message."""
        dyn = self.dyn
        dyn.update_geometry(y)
        e = int(np.argmin(dyn.ev[:, 2])) if dyn.ev.shape[0] else -1
        if e < 0 or not dyn.ev[e, 2] < CRAWL_LENGTH * self.t1_threshold:
            self._crawl = []
            return None
        # the collapsed edge may change from check to check (several can be collapsed at once)
        self._crawl = hist = (self._crawl + [(count, time)])[-CRAWL_CHECKS:]
        if len(hist) < CRAWL_CHECKS:
            return None
        (c0, t0), (c1, t1) = hist[0], hist[-1]
        if t1 > t0 and (t_end - t1) * (c1 - c0) / (t1 - t0) <= max_steps - c1:
            return None
        return (f"{CRAWL_MESSAGE}: {c1 - c0} steps took it from t = {t0:.6g} to {t1:.6g}, a pace at which "
                f"t_end = {t_end:.6g} is beyond max_steps = {max_steps}")

    def topology_needed(self, verts, cells):
        """With T1s off: the sentence (starting with TOPOLOGY_NEEDED) that names the edge that
        has collapsed (below the T1 threshold: the run would exchange neighbours there) or,
        failing that, the cells that pinch (no step keeps them simple); "" if neither."""
        dyn = self.dyn
        dyn.update_geometry(verts)
        topo = dyn.topo
        edges = _cell_edges(topo, cells) if cells else np.arange(topo.edges.shape[0])
        ids = getattr(dyn.tissue, "cell_ids", np.arange(topo.n_cells))
        off = ("and t1=False asks for a fixed topology, so the run has no legal continuation: integrate with "
               "t1=True to let cells exchange neighbours (T1s) and small triangles be removed (T2s)")
        if edges.size:
            e = int(edges[np.argmin(dyn.ev[edges, 2])])
            if dyn.ev[e, 2] < self.t1_threshold:
                i, j = (int(v) for v in topo.edges[e])
                a, b = (int(ids[c]) if c >= 0 else -1 for c in topo.edge_cells[e])
                between = f"cells {a} and {b}" if b >= 0 else f"cell {a} and the border"
                return (f"; {TOPOLOGY_NEEDED}: edge {i}-{j} (between {between}) has shrunk to "
                        f"{dyn.ev[e, 2] / self.ell:.2g} sqrt(<A>), below the T1 threshold "
                        f"{self.t1_threshold / self.ell:.2g} sqrt(<A>), {off}")
        if cells:
            return (f"; {TOPOLOGY_NEEDED}: cells {[int(ids[c]) for c in cells]} pinch (no step keeps them simple "
                    f"polygons) {off}")
        return ""


def integrate(t: Tissue, t_end: float, *, method: str = "dopri5", dt: float | None = None,
              rtol: float = 1e-6, atol: float = 0.0, t1: bool = True, t1_threshold: float | None = None,
              t1_length: float | None = None, save_every: float | None = None, save_at=None,
              t_start: float = 0.0, gauge: str | float = "raw", check_simple: bool = True,
              max_steps: int = 10_000_000, progress: bool = False, on_save=None,
              compiled: bool = True, t2: bool = True, t2_area: float | None = None) -> Trajectory:
    """Integrate ``dr/dt = F/gamma`` from ``t_start`` to ``t_end``.

    Parameters
    ----------
    method : "dopri5" (adaptive explicit Runge-Kutta, default), "rk4" or "euler" (fixed step
        ``dt``), or the stiff ones of :mod:`vmenv.dynamics.stiff`: "rosenbrock" (adaptive
        W-method on the sparse Hessian), "bdf" (scipy's BDF with the sparse Jacobian) and "rkc"
        (:mod:`vmenv.dynamics.rkc`, Runge-Kutta-Chebyshev); these three need a geometry with a
        Hessian (ValueError otherwise, e.g. on a sphere).
    dt : fixed step size; for dopri5 the first trial step (estimated if None).
    rtol, atol : dopri5 local error bound per coordinate, ``atol + rtol * sqrt(<A>)``.
    t1 : apply T1 transitions after each accepted step (see :mod:`vmenv.tissue.surgery`).
    t1_threshold, t1_length : T1 edge-length threshold (default ``0.02 sqrt(<A>)``) and
        the new edge length (default twice the threshold).  T1s also act on and next to
        free, fixed and driven borders (:mod:`vmenv.surgery`).
    t2, t2_area : remove a three-sided cell whose area falls below ``t2_area`` (default
        ``T2_AREA * <A>`` of the starting tissue), merging its vertices (a T2; needs ``t1``).
        ``Trajectory.t2_events`` lists them; the other cells keep their parameters and ids.
    save_every, save_at : save frames every ``save_every`` or at the times ``save_at`` (finite,
        increasing, inside ``[t_start, t_end]``; not both); steps are shortened to land on them,
        so frames are at exact times.  Default: start and end.  The frames must fit in memory
        (checked before the first step).
    gauge : "raw" (the target areas as given, the default), "zpg" to let the target areas
        follow the zero-average-pressure gauge (paper eq. timeDependentTargetArea): ``<P_c> = 0``
        at all times, or a number ``P_g``: the fixed gauge of that gauge pressure (the run starts
        from :func:`vmenv.gauge.regauge`'s target areas).  Vertex trajectory unchanged for
        periodic, fixed and driven borders.  (``None`` is the deprecated spelling of "raw".)
        Where the symmetry does not hold (a free border, with or without line tension; a
        sphere in the planar approximation with gradient forces) "zpg" and a number would
        change the dynamics, so they raise :class:`vmenv.gauge.GaugeSymmetryBroken` (a
        ValueError) naming the reason; use "raw" there.
    check_simple : also reject steps that make a cell self-intersecting (default True).
    max_steps : the most steps; a fixed-step run that needs more (``t_end / dt``), or a
        dopri5 run whose stable step (about 3.3 / rho, rho the stiffest rate of the starting
        tissue) could not reach ``t_end`` in 100 times as many, is refused before the first step.
    progress : show a tqdm progress bar.
    on_save : optional callable ``on_save(k, time, tissue)`` called as soon as frame ``k`` is
        saved (e.g. :class:`vmenv.io.TrajectoryWriter`, so an interrupted run keeps its frames).
    compiled : dopri5, rk4 and euler: run the step loop compiled (:mod:`vmenv.kernels.stepper`)
        where the scene allows (planar tissue; border velocity an array or an AffineFlow); False
        runs the Python loop, the reference the compiled one is tested against.  Same steps
        either way.

    Returns
    -------
    Trajectory
    """
    t, t_start, t_end, dt, rtol, atol, max_steps, gauge, save_times = _checked_arguments(
        t, t_end, method, dt, rtol, atol, max_steps, t_start, gauge, save_every, save_at)
    run = _Run(t, t1=t1, t1_threshold=t1_threshold, t1_length=t1_length, gauge=gauge,
               check_simple=check_simple, t2=t2, t2_area=t2_area)
    if method == "dopri5":
        _check_explicit_budget(run, t, t_end - t_start, max_steps)
    rec = _Recorder(save_times, t, run.zpg)
    rec.on_save = on_save
    bar = _progress(progress, t_end - t_start)
    opts = StepOptions(method, dt, rtol, atol, max_steps, gauge)
    try:
        if method in FIXED_STEP:
            loop = _fixed_compiled if compiled and compiled_covers(run.dyn) else _fixed_steps
        elif method == "rosenbrock":
            from .stiff import rosenbrock_steps as loop

            run.dyn.require("has_hessian", "integrate(method='rosenbrock')")
        elif method == "bdf":
            from .stiff import bdf_steps as loop

            run.dyn.require("has_hessian", "integrate(method='bdf')")
        elif method == "rkc":
            from .rkc import rkc_steps as loop

            run.dyn.require("has_hessian", "integrate(method='rkc')")
        else:
            loop = _adaptive_compiled if compiled and compiled_covers(run.dyn) else _adaptive
        counts, verts = loop(run, rec, t.vertices, t_start, save_times, opts, bar)
    finally:
        if bar is not None:
            bar.close()
    return rec.trajectory(run.tissue_now(verts), run.events, counts, method, gauge)


def _checked_arguments(t, t_end, method, dt, rtol, atol, max_steps, t_start, gauge, save_every, save_at):
    """integrate's arguments, each named when refused (vmenv.validate), before any work: the
    tissue (regauged for a fixed gauge), the numbers normalised, the frame times (their memory
    checked) and a fixed step's budget against max_steps."""
    check_tissue(t, "integrate")
    t_start = validate.finite("t_start", t_start, where="integrate")
    t_end = validate.finite("t_end", t_end, where="integrate")
    dt = None if dt is None else validate.positive("dt", dt, where="integrate")
    rtol = validate.tolerance("rtol", rtol, where="integrate", allow_zero=True)
    atol = validate.nonnegative("atol", atol, where="integrate")
    max_steps = validate.integer("max_steps", max_steps, where="integrate", minimum=1)
    if method not in METHODS:
        raise InputError(f"integrate: method must be one of {METHODS}, got {method!r}")
    if not t_end >= t_start:
        raise InputError(f"integrate: t_end must be >= t_start, got t_end={t_end}, t_start={t_start}")
    if method in FIXED_STEP and dt is None:
        raise InputError(f"integrate: method {method!r} needs a step dt > 0")
    if not rtol + atol > 0:
        raise InputError("integrate: rtol and atol must not both be 0")
    gauge = _gauge.as_gauge(gauge)
    if gauge != "raw":
        _gauge.require_symmetry(t, f"integrate(gauge={gauge!r})")
    if not isinstance(gauge, str):
        t = _gauge.regauge(t, gauge)
    save_times = _save_times(t_start, t_end, save_every, save_at, _frame_bytes(t, gauge == "zpg"))
    if method in FIXED_STEP:
        _check_fixed_budget(method, dt, save_times, t_start, max_steps)
    return t, t_start, t_end, dt, rtol, atol, max_steps, gauge, save_times


DOPRI5_STABILITY = 3.3  # dopri5's stability interval on the negative real axis: h rho <= 3.3
BUDGET_MARGIN = 100.0  # refuse only runs that would need this many times max_steps at today's stiffness


def _check_explicit_budget(run, t, duration, max_steps):
    """dopri5 cannot step longer than its stability limit 3.3 / rho (rho: the largest
    eigenvalue of the velocity Jacobian), so a run of ``duration`` needs at least
    ``duration rho / 3.3`` steps.  Refused before the first step when that exceeds
    ``BUDGET_MARGIN * max_steps``: the margin covers a tissue that softens as it moves (the
    power iteration estimates rho from below, so the bound errs towards running).  Estimated
    only for runs longer than ~1e3 relaxation times, where it can matter."""
    if not run.dyn.has_hessian or duration <= 0:
        return
    stiffness = float(np.max(t.K_A) * np.mean(np.abs(t.areas())) + np.max(t.K_L))
    if not duration * stiffness / t.gamma > 1e-4 * max_steps:
        return
    from .rkc import SpectralRadius

    rho = SpectralRadius()(run.dyn, np.array(t.vertices, dtype=np.float64))
    needed = duration * rho / DOPRI5_STABILITY
    if needed > BUDGET_MARGIN * max_steps:
        raise InputError(f"integrate: a dopri5 run of duration {duration:g} needs about {needed:.3g} steps (its stable "
                         f"step is about {DOPRI5_STABILITY / rho:.3g} here), far more than max_steps={max_steps}; "
                         "shorten t_end, or use a stiff method (method='rkc' or 'rosenbrock')")


def check_arguments(t, t_end, *, method="dopri5", dt=None, rtol=1e-6, atol=0.0, t1=True, t1_threshold=None,
                    t1_length=None, save_every=None, save_at=None, t_start=0.0, gauge="raw", max_steps=10_000_000,
                    t2=True, t2_area=None):
    """Every check :func:`integrate` makes before its first step, without running: a caller
    about to write outputs (``vmenv run``) refuses a bad run before touching anything.
    Raises the same InputError as ``integrate`` would."""
    t, t_start, t_end, _, _, _, max_steps, gauge, _ = _checked_arguments(
        t, t_end, method, dt, rtol, atol, max_steps, t_start, gauge, save_every, save_at)
    run = _Run(t, t1=t1, t1_threshold=t1_threshold, t1_length=t1_length, gauge=gauge, t2=t2, t2_area=t2_area)
    if method == "dopri5":
        _check_explicit_budget(run, t, t_end - t_start, max_steps)


def _progress(enabled, total):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=float(total), unit="t", desc="integrate", bar_format="{l_bar}{bar}| {n:.3g}/{total:.3g} [{elapsed}<{remaining}]")


class _RelaxBar:
    """Progress of a minimisation on stderr: iterations and the running max |F| against ftol
    (a tqdm bar without a total: how many iterations convergence takes is not known)."""

    def __init__(self, ftol, every):
        from tqdm.auto import tqdm

        self.ftol, self.every, self.done = ftol, every, 0
        self.bar = tqdm(desc="relax", unit="it", bar_format="{desc}: {n} iterations [{elapsed}, {rate_fmt}{postfix}]")

    def show(self, it, fmax):
        if it - self.done >= self.every:
            self.bar.set_postfix_str(f"max |F| = {fmax:.2e}, ftol {self.ftol:g}", refresh=False)
            self.bar.update(it - self.done)
            self.done = it

    def close(self):
        self.bar.close()


def _fixed_steps(run, rec, verts, time, save_times, opts, bar):
    """euler / rk4 in Python: the reference path of :func:`_fixed_compiled`, and the path of
    scenes the compiled loop does not cover."""
    method, dt, max_steps, gauge = opts.method, opts.dt, opts.max_steps, opts.gauge
    step = 0
    y, k1, k = run.start(verts, time, save_times, rec, method, gauge)
    advance = _rk4 if method == "rk4" else _euler
    rescues = 0
    for target in save_times[k:]:
        n = max(1, int(math.ceil((target - time) / dt - 1e-9)))
        h = (target - time) / n
        done = 0
        while done < n:
            if step >= max_steps:
                run.fail("max_steps exceeded", step, time, [], y, rec, (step, 0, run.n_evals), method, gauge)
            y_new = run.project(advance(run.dyn, y, time, h, k1))
            k_new, bad = run.evaluate(y_new, time + h)
            if bad.size:
                run.dyn.update_geometry(y)
                y, rescues = _fixed_rescue(run, y, bad, time, rec, h, rescues, (step, 0, run.n_evals), opts)
                k1, _ = run.evaluate(y, time)
                continue
            y, k1 = y_new, k_new
            time += h
            step += 1
            done += 1
            rescues = 0
            y, changed, _ = run.apply_due(y, time, rec)
            if changed:
                k1, _ = run.evaluate(y, time)
            if bar is not None:
                bar.update(h)
        time = target
        rec.save(y, run.dyn)
    return (step, 0, run.n_evals), y


def _fixed_rescue(run, y, bad, time, rec, h, rescues, counts, opts):
    """A fixed step from y gave an invalid mesh: the rescue event of the adaptive loops (a cell
    pinching while its short edge is still above ``t1_threshold`` is not cured by a smaller
    step), so the run goes on from the rescued state; ``rescues`` counts the rescues since
    the last step taken, and the run fails with the reason when none helps or they repeat."""
    if run.t1 and rescues < MAX_FIXED_RESCUES:
        y_r, changed, _ = run.rescue(y, bad, time, rec, probe=True)
        if changed:
            return np.array(y_r, dtype=np.float64), rescues + 1
        why = "no topological event (T1, T2, fold, cut) around them makes the step valid"
    elif run.t1:
        why = f"{MAX_FIXED_RESCUES} rescue events in a row did not let a step through"
    else:
        why = "with t1=False no neighbour exchange can resolve a pinching cell"
    run.fail(f"{opts.method} step of size {h:.3g} gave an invalid mesh (non-finite, inverted or self-intersecting "
             f"cells) and {why}: reduce dt if the step is too large for the forces, or use method='dopri5', "
             "which chooses its steps", counts[0], time, bad, y, rec, counts, opts.method,
             opts.gauge)


def _euler(dyn, y, t, h, k1):
    return y + h * k1


def _rk4(dyn, y, t, h, k1):
    k2 = dyn.velocity(y + 0.5 * h * k1, t + 0.5 * h)
    k3 = dyn.velocity(y + 0.5 * h * k2, t + 0.5 * h)
    k4 = dyn.velocity(y + h * k3, t + h)
    return y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


# Dormand-Prince 5(4) tableau: one copy, shared with the compiled loop
_C = stepper.C
_A = [list(stepper.A[s, :s]) for s in range(7)]
_E = stepper.E  # b5 - b4


def _dopri_step(dyn, y, t, h, k1):
    ks = [k1]
    for s in range(1, 7):
        ys = y.copy()
        for j, a in enumerate(_A[s]):
            if a != 0.0:
                ys += (h * a) * ks[j]
        ks.append(dyn.velocity(ys, t + _C[s] * h))
    y_new = ys  # stage 7 is evaluated at the 5th-order solution (FSAL)
    err = h * sum(e * k for e, k in zip(_E, ks) if e != 0.0)
    return y_new, ks[6], err


def _initial_step(dyn, y, t, scale, k1):
    """Hairer's starting-step heuristic, with the length-based error scale."""
    d0 = 1.0  # positions are measured in units of the error scale, not their magnitude
    d1 = np.sqrt(np.mean((k1 / scale) ** 2))
    h0 = 1e-6 if d1 < 1e-10 else 0.01 * d0 / d1
    y1 = y + h0 * k1
    k2 = dyn.velocity(y1, t + h0)
    d2 = np.sqrt(np.mean(((k2 - k1) / scale) ** 2)) / h0
    h1 = max(1e-6, h0 * 1e-3) if max(d1, d2) <= 1e-15 else (0.01 / max(d1, d2)) ** (1 / 5)
    return min(100 * h0, h1)


def _dopri5_start(run, rec, verts, time, save_times, opts):
    """Checked initial state, its velocity, the error scale, the first frame saved (index of
    the next frame to save) and the first trial step."""
    y, k1, k = run.start(verts, time, save_times, rec, "dopri5", opts.gauge)
    scale = opts.atol + opts.rtol * run.ell
    h = opts.dt if opts.dt is not None else _initial_step(run.dyn, y, time, scale, k1)
    return y, k1, scale, k, h


def _adaptive(run, rec, verts, time, save_times, opts, bar):
    """dopri5 in Python: the reference path of the compiled loop, and the path of scenes it
    does not cover (a sphere, a border velocity given as a general function)."""
    y, k1, scale, k, h = _dopri5_start(run, rec, verts, time, save_times, opts)
    max_steps, gauge = opts.max_steps, opts.gauge
    steps = rejected = 0
    err_prev = ctl.ERR_PREV_FLOOR
    h_good = h
    t_end, next_check = float(save_times[-1]), CRAWL_CHECK if run.t1_off else max_steps
    for target in save_times[k:]:
        while time < target:
            if steps + rejected >= max_steps:
                run.fail("max_steps exceeded", steps, time, [], y, rec, (steps, rejected, run.n_evals), "dopri5", gauge)
            if steps + rejected >= next_check:  # a T1-off run's pace check
                next_check += CRAWL_CHECK
                crawl = run.crawling(y, time, steps + rejected, t_end, max_steps)
                if crawl:
                    run.fail(crawl, steps, time, [], y, rec, (steps, rejected, run.n_evals), "dopri5", gauge)
            last = target - time <= h * (1 + 1e-9)
            h_try = target - time if last else h
            y_new, k_new, err = _dopri_step(run.dyn, y, time, h_try, k1)
            with np.errstate(over="ignore", invalid="ignore"):  # an overflowing trial step is rejected below
                en = math.sqrt(float(np.mean((err / scale) ** 2))) if err.size else 0.0
            ok = math.isfinite(en) and en <= 1.0
            bad = run.dyn.bad_cells(run.check_simple)  # stage 7 was evaluated at y_new
            if ok and bad.size == 0 and np.all(np.isfinite(k_new)):
                time = target if last else time + h_try
                y = run.project(y_new)
                k1 = k_new
                steps += 1
                h_good = max(0.98 * h_good, h_try)
                h_next = h_try * ctl.step_factor(en, err_prev, ctl.DOPRI5_ALPHA, ctl.DOPRI5_BETA)
                h = h_next if not last else max(h, h_next)
                err_prev = ctl.err_memory(en)
                if not last and ctl.stalled(h_try, time, steps):
                    run.fail(UNDERFLOW_MESSAGE, steps, time, run.dyn.bad_cells(run.check_simple), y, rec,
                             (steps, rejected, run.n_evals), "dopri5", gauge)
                y, changed, _ = run.apply_due(y, time, rec)
                if changed:
                    k1, _ = run.evaluate(y, time)
                if bar is not None:
                    bar.update(h_try)
            else:
                rejected += 1
                if bad.size and h_try < RESCUE_STEP_RATIO * h_good:
                    # crawling into a mesh barrier (a pinched cell): try the event it needs
                    y, changed, _ = run.rescue(y, bad, time, rec, probe=True)
                    if changed:
                        k1, _ = run.evaluate(y, time)
                        h = h_good
                        continue
                h = h_try * ctl.reject_factor(en, ctl.DOPRI5_ORDER)
                if ctl.underflow(h, time, steps, rejected):
                    run.fail(UNDERFLOW_MESSAGE, steps, time, bad, y, rec, (steps, rejected, run.n_evals),
                             "dopri5", gauge)
        rec.save(y, run.dyn)
    return (steps, rejected, run.n_evals), y


def compiled_covers(dyn) -> bool:
    """Whether the compiled loops (:mod:`vmenv.kernels.stepper`) can run this dynamics: a
    geometry that supports them, with a border velocity constant or an
    :class:`vmenv.tissue.AffineFlow`."""
    if not dyn.supports_compiled_loop:
        return False
    field = dyn.velocity_field
    return not (dyn.border == "driven" and callable(field) and not isinstance(field, AffineFlow))


class _Compiled:
    """The arrays the compiled loops (:mod:`vmenv.kernels.stepper`) work on, rebuilt when a
    T1 changes the dynamics."""

    def __init__(self, run, y, time):
        dyn = run.dyn
        self.dyn = dyn
        self.ks = np.empty((7,) + y.shape)
        self.ys = np.empty_like(y)
        self.mesh, self.params, self.scratch = dyn.kernel_tables()
        cons = dyn.constrained if dyn.constrained is not None else np.zeros(0, dtype=np.int64)
        self.cons = np.array(cons, dtype=np.int64)  # writable copies: one compiled signature
        field = dyn.velocity_field
        self.grad = np.zeros((2, 2))
        if isinstance(field, AffineFlow) and dyn.border == "driven":
            self.grad[:] = field.G
            vb = np.tile(field.v0, (self.cons.size, 1))
        else:
            vb = dyn.border_velocity(y, time) if self.cons.size else np.zeros((0, 2))
        self.vb = np.array(vb, dtype=np.float64)
        self.skip = np.zeros(dyn.edges.shape[0], dtype=np.bool_)
        self.t2_area = float(run.t2_area)
        self.update_skip(run)

    def update_skip(self, run):
        """Short edges and small triangles known not to allow a T1 or T2 in this topology do
        not stop the loop."""
        self.skip[:] = False
        self.skip[run.ineligible_edges()] = True
        self.tri = np.array(run.triangles(), dtype=np.int64)

    def scene(self):
        """What the compiled force pass reads (the loops' ``scene`` tuple)."""
        return self.mesh, self.params, self.scratch, self.cons, self.vb, self.grad, float(self.dyn.gamma)

    def ctrl(self, run, scale, max_steps, rescue_ratio):
        """The loops' ``ctrl`` tuple: (scale, max_steps, check_simple, t1_threshold, skip,
        rescue_ratio, tri, t2_area, border segments)."""
        threshold = run.t1_threshold if run.t1 else 0.0
        return (float(scale), int(max_steps), bool(run.check_simple), float(threshold), self.skip,
                float(rescue_ratio), self.tri, self.t2_area, self.dyn.border_seg)


def _compiled_start(run, y, time, k1):
    """The compiled loop's arrays for the state y (velocity k1) of run's current dynamics."""
    kern = _Compiled(run, y, time)
    kern.ks[0] = k1
    return kern


def _compiled_restart(run, y_new, time):
    """After a T1: the new state as a fresh array, and the loop's arrays for the new dynamics."""
    y = np.array(y_new, dtype=np.float64)
    k1, _ = run.evaluate(y, time)
    return y, _compiled_start(run, y, time, k1)


def _after_kernel(run, evals, bar, advanced, kern):
    """Bring the dynamics up to date with what the compiled loop did to its scratch arrays
    (and the progress bar with the time it advanced)."""
    dyn = run.dyn
    dyn.last_verts = kern.ys  # the state the scratch arrays were last evaluated at
    dyn.n_evals += int(evals)
    dyn.n_flagged = int(np.count_nonzero(dyn.flags))  # the flags of the last state tried
    if bar is not None:
        bar.update(advanced)
    return dyn


def _due_t1s(run, y, time, rec, kern):
    """The compiled loop stopped on a short edge: apply the T1s due, or learn that the edge
    cannot T1 in this topology.  Returns the state and the loop's arrays to go on with."""
    y_t1, changed, _ = run.apply_due(y, time, rec)
    if changed:
        return _compiled_restart(run, y_t1, time)
    kern.update_skip(run)
    return y, kern


def _adaptive_compiled(run, rec, verts, time, save_times, opts, bar):
    """dopri5 with the step loop compiled; T1s, rescues, saves and failures stay here.

    The steps are those of :func:`_adaptive` (tests compare the two paths)."""
    y, k1, scale, k, h = _dopri5_start(run, rec, verts, time, save_times, opts)
    max_steps, gauge = opts.max_steps, opts.gauge
    st = np.array([time, h, ctl.ERR_PREV_FLOOR, h, 0.0])
    cnt = np.zeros(3, dtype=np.int64)
    rescue_ratio = RESCUE_STEP_RATIO if run.t1 else 0.0
    kern = _compiled_start(run, y, time, k1)
    t_end, next_check = float(save_times[-1]), CRAWL_CHECK if run.t1_off else max_steps

    def counts():
        return int(cnt[0]), int(cnt[1]), run.n_evals

    for target in save_times[k:]:
        while st[0] < target:
            t_before, evals_before = st[0], cnt[2]
            status = stepper.dopri5(y, kern.ks, kern.ys, float(target), st, cnt,
                                    kern.ctrl(run, scale, min(max_steps, next_check), rescue_ratio), kern.scene())
            dyn = _after_kernel(run, cnt[2] - evals_before, bar, st[0] - t_before, kern)
            time = float(st[0])
            if status == stepper.T1_DUE:
                y, kern = _due_t1s(run, y, time, rec, kern)
            bad = dyn.bad_cells(run.check_simple) if status in (stepper.RESCUE, stepper.UNDERFLOW) else None
            if status == stepper.RESCUE:
                # crawling into a mesh barrier (a pinched cell): try the T1 it needs
                y_r, changed, _ = run.rescue(y, bad, time, rec, probe=True)
                if changed:
                    y, kern = _compiled_restart(run, y_r, time)
                    st[1] = st[3]
                elif ctl.underflow(st[1], time, cnt[0], cnt[1]):
                    status = stepper.UNDERFLOW
            if status == stepper.UNDERFLOW:
                run.fail(UNDERFLOW_MESSAGE, int(cnt[0]), time, bad, y, rec, counts(), "dopri5", gauge)
            if status == stepper.MAX_STEPS and cnt[0] + cnt[1] < max_steps:  # a T1-off run's pace check
                next_check += CRAWL_CHECK
                crawl = run.crawling(y, time, int(cnt[0] + cnt[1]), t_end, max_steps)
                if crawl:
                    run.fail(crawl, int(cnt[0]), time, [], y, rec, counts(), "dopri5", gauge)
            elif status == stepper.MAX_STEPS:
                run.fail("max_steps exceeded", int(cnt[0]), time, [], y, rec, counts(), "dopri5", gauge)
        rec.save(y, run.dyn)
    return counts(), y


def _fixed_compiled(run, rec, verts, time, save_times, opts, bar):
    """euler / rk4 with the step loop compiled: the steps of :func:`_fixed_steps`."""
    method, dt, max_steps, gauge = opts.method, opts.dt, opts.max_steps, opts.gauge
    y, k1, k = run.start(verts, time, save_times, rec, method, gauge)
    st = np.array([time, 0.0, 0.0, 0.0, 0.0])
    cnt = np.zeros(3, dtype=np.int64)
    kern = _compiled_start(run, y, time, k1)
    rescues = 0
    for target in save_times[k:]:
        n = max(1, int(math.ceil((target - st[0]) / dt - 1e-9)))
        h = (target - st[0]) / n
        while n > 0:
            t_before, evals_before = st[0], cnt[2]
            status, done = stepper.fixed(y, kern.ks, kern.ys, n, h, method == "rk4", st, cnt,
                                         kern.ctrl(run, 0.0, max_steps, 0.0), kern.scene())
            n -= done
            dyn = _after_kernel(run, cnt[2] - evals_before, bar, st[0] - t_before, kern)
            time = float(st[0])
            counts = (int(cnt[0]), 0, run.n_evals)
            if status == stepper.T1_DUE:
                y, kern = _due_t1s(run, y, time, rec, kern)
            elif status == stepper.INVALID_STEP:
                bad = dyn.bad_cells(run.check_simple)
                dyn.update_geometry(y)
                y_r, rescues = _fixed_rescue(run, y, bad, time, rec, h, rescues if done == 0 else 0, counts, opts)
                y, kern = _compiled_restart(run, y_r, time)
            elif status == stepper.MAX_STEPS:
                run.fail("max_steps exceeded", counts[0], time, [], y, rec, counts, method, gauge)
        st[0] = target
        rec.save(y, run.dyn)
    return (int(cnt[0]), 0, run.n_evals), y


def __getattr__(name):
    """``RelaxResult`` and ``relax`` live in :mod:`vmenv.dynamics.relax`; the old import path
    ``from vmenv.dynamics.integrate import relax`` still finds them."""
    if name in ("relax", "RelaxResult"):
        from . import relax as _relax

        return getattr(_relax, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
