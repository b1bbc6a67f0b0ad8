"""Layer 3: a seeded generator of numerically hard scenes and the judge of their outcome.

Each scene is small (9-64 cells) and short, built from one seed, of one of these kinds:

``stiff``        K_A log-uniform over 4 decades, A0 spread, dopri5, rosenbrock or bdf;
``tiny_cells``   a few cells with A0 ~ 1e-3 - 1e-2 and high K_A: they shrink to near zero area;
``short_edges``  an unsmoothed Voronoi tissue (edges down to ~1e-3), T1 on or off;
``t1_storm``     high p0 (3.9-4.4) and noisy vertices: many neighbour exchanges;
``large_dt``     euler or rk4 at dt = 0.05 - 2 (far above the stability limit);
``aspect``       cells stretched by a factor 4-10 along x (an anisotropic hexagonal tissue);
``nan_param``    a run split in two, with NaN (or inf) put into one cell's parameter, or a
                 border velocity that turns NaN, in between / mid-run;
``driven``       a free patch whose border follows a random AffineFlow (stretch, shear,
                 rotation), T1s on, dopri5 (compiled), rosenbrock or bdf.

:func:`run_scene` runs one and returns an :class:`Outcome`:

``completed``        ended with a valid mesh and finite state, within tolerance where checked
                     (``error`` is the max vertex deviation from a run at rtol/1000, in units
                     of sqrt(<A>), for adaptive runs without T1s);
``clean_error``      :class:`vmenv.SimulationError` whose ``last_valid`` tissue is valid;
``rejected_input``   ``ValueError`` naming the bad parameter (the NaN scenes);
``inaccurate``       completed and valid but outside ``ERROR_FACTOR * rtol``;
``outgrew_box``      a returned periodic tissue in which a cell grew past half the box: its
                     edges (all short) still give the right geometry, but
                     :meth:`Tissue.validate` rejects it (minimum-image rule); an engine gap,
                     counted on its own so that it stays visible;
``nan_escape``       a non-finite number in a returned state;
``invalid_mesh``     a returned (final or last-valid) tissue that fails validation;
``unexpected``       any other exception.

The last three must never happen.  :func:`completion` counts completions per kind and sorts
the scenes in three classes:

- **provoked** (``PROVOKED``: ``large_dt``, ``nan_param``): built to fail; a clean error is the
  right answer.
- **fixed topology**: the scenes of the ordinary kinds drawn with T1s off.  They ask for a
  topology that never changes; where their physics needs a neighbour exchange (an edge that
  collapses, a cell that pinches) there is no legal continuation, and a clean
  :class:`~vmenv.SimulationError` that says so (its message contains
  :data:`~vmenv.dynamics.integrate.TOPOLOGY_NEEDED`, names the edge or cells and tells the
  user to switch T1s on) is the right answer.  Such an error counts as right only if the same
  scene with T1s on does a T1 or T2 by the failure time (``details["topology_needed"]``);
  any other failure of these scenes (step budget, an underflow with no topological cause, a
  solid scene that should finish) is an engine failure (``engine_failures``).
- **ordinary**: every scene of the ordinary kinds, T1s on or off, except the fixed-topology
  ones whose right answer was the topological error; they should all complete (the must-hold
  is 95%, the goal 99%).  ``ordinary_t1_on`` is the T1-on part alone.
"""

from __future__ import annotations

import math
import traceback
from dataclasses import dataclass, field

import numpy as np

from vmenv.tissue import generate
from vmenv.errors import SimulationError
from vmenv.dynamics.integrate import TOPOLOGY_NEEDED, integrate
from vmenv.tissue.tissue import AffineFlow, Tissue

KINDS = ("stiff", "tiny_cells", "short_edges", "t1_storm", "large_dt", "aspect", "nan_param", "driven")
OUTCOMES = ("completed", "clean_error", "rejected_input", "inaccurate", "outgrew_box", "nan_escape", "invalid_mesh",
            "unexpected")
FAILURES = ("nan_escape", "invalid_mesh", "unexpected")
# kinds built to make a run fail (a dt far above the stability limit, a NaN put in): their
# clean errors are the right answer; every other kind is a scene that should complete
PROVOKED = ("large_dt", "nan_param")
ERROR_FACTOR = 100.0  # global error allowed, in units of rtol * sqrt(<A>) (rtol bounds the local error)
# steps + rejections per run: a crawling scene ends as a clean "max_steps" error (3,000 before
# topological rescues, which cost a few rejections each; fluid scenes with hundreds of T1s
# need more)
MAX_STEPS = 20_000
TWIN_MARGIN = 1e-3  # the T1-on twin of a fixed-topology failure runs this fraction of t_end past it


@dataclass
class Scene:
    seed: int
    kind: str
    tissue: Tissue
    t_end: float
    method: str = "dopri5"
    dt: float | None = None
    rtol: float = 1e-6
    t1: bool = True
    inject: dict | None = None  # nan_param: {"at": time, "param": name, "cell": c, "value": v} or {"velocity_nan_at": t}
    check_error: bool = False


@dataclass
class Outcome:
    seed: int
    kind: str
    status: str
    message: str = ""
    error: float | None = None
    n_steps: int = 0
    n_t1: int = 0
    details: dict = field(default_factory=dict)


def _hex(rng, n_min=4, n_max=8, **kw):
    nx = int(rng.integers(n_min, n_max + 1))
    ny = 2 * int(rng.integers(n_min // 2, n_max // 2 + 1))
    noise = kw.pop("noise", 0.0)
    for _ in range(5):
        try:
            return generate.hexagonal(nx, ny, seed=rng, noise=noise, **kw)
        except ValueError:  # jitter inverted a cell: draw again, then with less jitter
            noise *= 0.7
    return generate.hexagonal(nx, ny, **kw)


def _voronoi(rng, lloyd=0, **kw):
    n = int(rng.integers(16, 65))
    for _ in range(5):
        try:
            return generate.periodic_voronoi(n, seed=rng, lloyd=lloyd, **kw)
        except ValueError:
            continue
    return generate.hexagonal(4, 4, seed=rng, noise=0.1)


def _stiff(rng, seed):
    t = _hex(rng, noise=0.15, p0=float(rng.uniform(3.4, 3.8))) if rng.random() < 0.5 else _voronoi(rng, lloyd=2)
    n = t.n_cells
    t = t.replace(K_A=10 ** rng.uniform(-2, 2, n), A0=rng.uniform(0.7, 1.3, n))
    method = str(rng.choice(["dopri5", "rosenbrock", "bdf"], p=[0.5, 0.25, 0.25]))
    rtol = float(10 ** rng.uniform(-7, -3))
    t1 = bool(rng.random() < 0.5)
    return Scene(seed, "stiff", t, float(rng.uniform(0.2, 3.0)), method=method, rtol=rtol, t1=t1,
                 check_error=not t1)


def _tiny_cells(rng, seed):
    t = _voronoi(rng, lloyd=1) if rng.random() < 0.5 else _hex(rng, noise=0.1)
    n = t.n_cells
    a0 = np.ones(n)
    ka = np.ones(n)
    few = rng.choice(n, size=int(rng.integers(1, 4)), replace=False)
    a0[few] = 10 ** rng.uniform(-3, -2, few.size)
    ka[few] = 10 ** rng.uniform(1, 2, few.size)
    t = t.replace(K_A=ka, A0=a0)
    return Scene(seed, "tiny_cells", t, float(rng.uniform(0.5, 5.0)), method="dopri5",
                 rtol=float(10 ** rng.uniform(-6, -3)), t1=bool(rng.random() < 0.7))


def _short_edges(rng, seed):
    t = _voronoi(rng, lloyd=0, p0=float(rng.uniform(3.5, 3.9)))
    return Scene(seed, "short_edges", t, float(rng.uniform(0.2, 2.0)),
                 method=str(rng.choice(["dopri5", "rosenbrock", "bdf"])), rtol=float(10 ** rng.uniform(-6, -3)),
                 t1=bool(rng.random() < 0.7))


def _t1_storm(rng, seed):
    t = _hex(rng, noise=float(rng.uniform(0.1, 0.3)), p0=float(rng.uniform(3.9, 4.4))) if rng.random() < 0.5 \
        else _voronoi(rng, lloyd=0, p0=float(rng.uniform(3.9, 4.4)))
    n = t.n_cells
    t = t.replace(K_A=10 ** rng.uniform(-1, 1, n))
    return Scene(seed, "t1_storm", t, float(rng.uniform(1.0, 5.0)), method="dopri5",
                 rtol=float(10 ** rng.uniform(-5, -3)), t1=True)


def _large_dt(rng, seed):
    t = _voronoi(rng, lloyd=1) if rng.random() < 0.5 else _hex(rng, noise=0.2)
    n = t.n_cells
    t = t.replace(K_A=10 ** rng.uniform(-1, 1.5, n))
    dt = float(10 ** rng.uniform(math.log10(0.05), math.log10(2.0)))
    return Scene(seed, "large_dt", t, float(rng.uniform(1.0, 4.0)) * max(1.0, dt), method=str(rng.choice(["euler", "rk4"])),
                 dt=dt, t1=bool(rng.random() < 0.7))


def _aspect(rng, seed):
    base = _hex(rng, n_min=4, n_max=6, noise=0.05)
    s = float(rng.uniform(2.0, math.sqrt(10.0)))
    verts = base.vertices * np.array([s, 1.0 / s])
    box = base.box * np.array([s, 1.0 / s])
    t = Tissue(verts, base.cells, box=box, K_A=10 ** rng.uniform(-1, 1, base.n_cells),
               L0=float(rng.uniform(3.0, 4.2)))
    return Scene(seed, "aspect", t, float(rng.uniform(0.2, 1.5)),
                 method=str(rng.choice(["dopri5", "rosenbrock", "bdf"])), rtol=float(10 ** rng.uniform(-6, -3)),
                 t1=bool(rng.random() < 0.7))


def _nan_param(rng, seed):
    if rng.random() < 0.3:
        t = generate.voronoi_patch(int(rng.integers(12, 40)), seed=rng, lloyd=1)
        t_nan = float(rng.uniform(0.1, 0.9))
        t = t.replace(border="driven", border_velocity=_velocity_turning_nan(t_nan))
        return Scene(seed, "nan_param", t, 1.0, rtol=1e-5, inject={"velocity_nan_at": t_nan})
    t = _voronoi(rng, lloyd=1)
    inject = {"at": float(rng.uniform(0.05, 0.5)), "param": str(rng.choice(["K_A", "A0", "K_L", "L0"])),
              "cell": int(rng.integers(t.n_cells)), "value": float(rng.choice([np.nan, np.inf, -np.inf]))}
    return Scene(seed, "nan_param", t, 1.0, method=str(rng.choice(["dopri5", "rk4"])), dt=0.01, rtol=1e-5,
                 inject=inject)


def _driven(rng, seed):
    t = generate.voronoi_patch(int(rng.integers(12, 40)), seed=rng, lloyd=int(rng.integers(1, 4)),
                               p0=float(rng.uniform(3.6, 3.9)))
    t = t.replace(K_A=10 ** rng.uniform(-1, 1, t.n_cells), border="driven",
                  border_velocity=AffineFlow(rng.normal(scale=float(rng.uniform(0.02, 0.2)), size=(2, 2))))
    return Scene(seed, "driven", t, float(rng.uniform(1.0, 5.0)),
                 method=str(rng.choice(["dopri5", "rosenbrock", "bdf"], p=[0.5, 0.25, 0.25])),
                 rtol=float(10 ** rng.uniform(-6, -3)), t1=True)


class _velocity_turning_nan:
    """A driven-border velocity field that turns NaN at time t_nan (mid-run injection)."""

    def __init__(self, t_nan):
        self.t_nan = t_nan

    def __call__(self, r, time):
        v = 0.05 * np.stack([r[:, 0], -r[:, 1]], axis=1)
        if time >= self.t_nan:
            v[0, 0] = np.nan
        return v


_MAKERS = {"stiff": _stiff, "tiny_cells": _tiny_cells, "short_edges": _short_edges, "t1_storm": _t1_storm,
           "large_dt": _large_dt, "aspect": _aspect, "nan_param": _nan_param, "driven": _driven}


def make_scene(seed: int, kind: str | None = None) -> Scene:
    """The hard scene of this seed (its kind drawn from the seed unless given)."""
    rng = np.random.default_rng(seed)
    if kind is None:
        kind = KINDS[int(rng.integers(len(KINDS)))]
    if kind not in _MAKERS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    return _MAKERS[kind](rng, int(seed))


def check_tissue(t: Tissue, why: list | None = None) -> str | None:
    """None if t is finite and valid (every cell a simple CCW polygon, tiling), else the
    failure status; the validation message is appended to ``why`` if given."""
    if not np.all(np.isfinite(t.vertices)):
        return "nan_escape"
    for name in ("K_A", "A0", "K_L", "L0"):
        if not np.all(np.isfinite(getattr(t, name))):
            return "nan_escape"
    try:
        t.validate()
    except ValueError as exc:
        if why is not None:
            why.append(str(exc))
        return "outgrew_box" if "minimum-image" in str(exc) else "invalid_mesh"
    return None


def _integrate(scene, t, t_end, t_start=0.0):
    kw = dict(method=scene.method, rtol=scene.rtol, t1=scene.t1, max_steps=MAX_STEPS, t_start=t_start)
    if scene.dt is not None:
        kw["dt"] = scene.dt
    return integrate(t, t_end, **kw)


def _run(scene):
    inj = scene.inject
    if inj is not None and "at" in inj:
        first = _integrate(scene, scene.tissue, inj["at"])
        bad = check_tissue(first.tissue)
        if bad:
            return first, bad
        values = np.array(getattr(first.tissue, inj["param"]), dtype=np.float64)
        values[inj["cell"]] = inj["value"]
        broken = first.tissue.replace(**{inj["param"]: values})  # must raise ValueError
        return _integrate(scene, broken, scene.t_end, t_start=inj["at"]), None
    return _integrate(scene, scene.tissue, scene.t_end), None


def run_scene(scene: Scene) -> Outcome:
    """Run one scene and classify what came back (see the module docstring)."""
    out = Outcome(scene.seed, scene.kind, "unexpected", details={"t1": bool(scene.t1)})
    try:
        traj, bad = _run(scene)
    except SimulationError as exc:
        out.message = str(exc)[:200]
        out.n_steps = exc.step or 0
        if exc.last_valid is None:
            out.status = "invalid_mesh"
            out.message = "SimulationError without last_valid: " + out.message
            return out
        why = []
        bad = check_tissue(exc.last_valid, why)
        if why:
            out.message = "last_valid: " + why[0][:200]
        if bad is None and exc.trajectory is not None and not np.all(np.isfinite(exc.trajectory.vertices)):
            bad = "nan_escape"
        out.status = bad or "clean_error"
        if out.status == "clean_error" and not scene.t1 and scene.inject is None:
            out.details["topology_needed"] = _topology_needed(scene, exc)
        return out
    except ValueError as exc:
        out.status = "rejected_input" if scene.inject is not None else "unexpected"
        out.message = str(exc)[:200]
        return out
    except Exception as exc:  # noqa: BLE001 - the stress test counts every other failure
        out.message = "".join(traceback.format_exception_only(exc)).strip()[:300]
        return out
    out.n_steps = traj.n_steps
    out.n_t1 = traj.n_t1
    why = []
    bad = bad or check_tissue(traj.tissue, why)
    out.message = "; ".join(why)[:300]
    if bad is None and not np.all(np.isfinite(traj.vertices)):
        bad = "nan_escape"
    if bad is not None:
        out.status = bad
        return out
    if scene.inject is not None:
        # a NaN went in and the run finished anyway: only fine if nothing non-finite came out
        out.status = "completed"
        return out
    out.status = "completed"
    if scene.check_error and scene.method in ("dopri5", "rosenbrock", "bdf") and traj.n_t1 == 0:
        out.error = _global_error(scene, traj)
        if out.error is not None and out.error > ERROR_FACTOR * scene.rtol:
            out.status = "inaccurate"
    return out


def _topology_needed(scene, exc):
    """Whether a run with T1s off failed because its physics needed a topological change: its
    error says so (:data:`vmenv.dynamics.integrate.TOPOLOGY_NEEDED`: an edge below the T1
    threshold, or cells that pinch) and the same scene with T1s on, run just past the failure
    time (both runs take the same steps until the twin's first event), does a T1 or T2 by then:
    the independent check that the engine does change the topology there."""
    if TOPOLOGY_NEEDED not in str(exc):
        return False
    kw = dict(method=scene.method, rtol=scene.rtol, t1=True, max_steps=MAX_STEPS)
    if scene.dt is not None:
        kw["dt"] = scene.dt
    until = min(scene.t_end, exc.time + TWIN_MARGIN * scene.t_end)
    try:
        twin = integrate(scene.tissue, until, **kw)
    except SimulationError as twin_exc:
        twin = twin_exc.trajectory
    if twin is None:
        return False
    times = [e.time for e in twin.t1_events + twin.t2_events]
    return bool(times) and min(times) <= until


def _global_error(scene, traj):
    """Max vertex deviation at t_end from a run at rtol/1000, in units of sqrt(<A>); None when
    that reference cannot be trusted: a run at rtol/10^4 fails or lands elsewhere (more than a
    tenth of the allowed error away).  A fixed-topology scene whose exact solution collapses an
    edge has no continuation; a loose reference may step over the collapse and one tighter
    stops at it (soak seed 1079: rtol/1000 completes, rtol/10^4 needs a T1), so an error
    measured against it says nothing of the integrator's accuracy."""
    ell = math.sqrt(float(np.mean(scene.tissue.areas())))
    refs = []
    for factor in (1e-3, 1e-4):
        try:
            refs.append(integrate(scene.tissue, scene.t_end, method="dopri5", rtol=max(scene.rtol * factor, 1e-12),
                                  t1=False, max_steps=20 * MAX_STEPS).vertices[-1])
        except SimulationError:
            return None
    if np.max(np.abs(refs[0] - refs[1])) / ell > 0.1 * ERROR_FACTOR * scene.rtol:
        return None
    return float(np.max(np.abs(refs[0] - traj.vertices[-1])) / ell)


def completion(outcomes) -> dict:
    """Per kind: scenes, completed, rate, and whether the kind is built to fail (PROVOKED);
    ``ordinary`` and ``provoked`` pool the kinds of each sort, and ``ordinary_t1_on`` /
    ``_off`` split the ordinary scenes by whether topological events were allowed (without
    them a cell that pinches cannot be resolved)."""
    out = {}
    for kind in KINDS:
        mine = [o for o in outcomes if o.kind == kind]
        done = sum(o.status == "completed" for o in mine)
        out[kind] = {"n": len(mine), "completed": done, "rate": done / len(mine) if mine else None,
                     "provoked": kind in PROVOKED}
    sorts = (("ordinary", lambda o: o.kind not in PROVOKED and not o.details.get("topology_needed")),
             ("ordinary_t1_on", lambda o: o.kind not in PROVOKED and o.details.get("t1", True)),
             ("fixed_topology", lambda o: o.kind not in PROVOKED and not o.details.get("t1", True)),
             ("provoked", lambda o: o.kind in PROVOKED))
    for name, keep in sorts:
        mine = [o for o in outcomes if keep(o)]
        done = sum(o.status == "completed" for o in mine)
        out[name] = {"n": len(mine), "completed": done, "rate": done / len(mine) if mine else None,
                     "clean_error": sum(o.status == "clean_error" for o in mine),
                     "rejected_input": sum(o.status == "rejected_input" for o in mine)}
    fixed = out["fixed_topology"]
    needed = sum(1 for o in outcomes if o.kind not in PROVOKED and o.details.get("topology_needed"))
    fixed["topology_needed"] = needed  # the right answer of these scenes: a clean, named error
    fixed["engine_failures"] = fixed["n"] - fixed["completed"] - needed  # also counted in "ordinary"
    fixed["right_answer_rate"] = (fixed["completed"] + needed) / fixed["n"] if fixed["n"] else None
    return out


def count(outcomes) -> dict:
    """Counts of each outcome status (every status present, zeros included)."""
    c = {k: 0 for k in OUTCOMES}
    for o in outcomes:
        c[o.status] += 1
    return c
