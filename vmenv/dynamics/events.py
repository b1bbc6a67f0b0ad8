"""Layer 5: the engine's topological events on a state, the one hand-off every driver uses.

:class:`TopologyEvents` holds a tissue's dynamics and applies to a state what
:mod:`vmenv.tissue.surgery` allows there: T1s on edges shorter than ``t1_threshold`` (in the
bulk, at free, fixed and driven borders, at corners), T2s of three-sided cells smaller than
``t2_area``, and the "rescue" of a run held at a mesh barrier.  ``integrate``'s step loops
(Python and compiled), ``relax``, ``minimize``, the stiff methods and the Gymnasium
environments (:mod:`vmenv.envs.core`) all call it, so there is one rule and one validity
check for every event:

- :meth:`TopologyEvents.apply_due` after an accepted step (the dynamics evaluated at the
  state: its edge lengths and cell areas decide what is due);
- :meth:`TopologyEvents.rescue` when a step cannot be made valid (an adaptive method);
- both return an :class:`EventOutcome`: the new state, whether the topology changed, and the
  events done (:class:`vmenv.tissue.surgery.T1Event`, :class:`~vmenv.tissue.surgery.T2Event`,
  cells named by their ids, ``Tissue.cell_ids``).  After a change, ``.dyn`` is the new
  topology's dynamics (a T2 keeps the freed vertices as rows no cell uses; the other cells
  keep their parameters and ids);
- :meth:`TopologyEvents.ineligible_edges` and :meth:`~TopologyEvents.triangles`: the short
  edges known not to allow a T1 and the triangles that may still T2 in the current topology,
  what a compiled loop must (not) stop on.

Every decision uses lengths and areas only, so gauge-equivalent tissues make the same ones.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .. import validate
from ..errors import InputError
from ..tissue.surgery import (T1_GEOMETRIES, T1_MIN_OVER_THRESHOLD, border_pinch_points, fold_tips, pinch_points,
                              short_edges, t1_moves)

RESCUE_FACTOR = 5.0  # rescue T1 only on edges shorter than this many t1_length
FOLD_CHAIN = 3  # a rescue fold may zip a spike of up to this many vertices
PROBE = 0.25  # a rescue must let the fastest vertex move further (up to this many t1_threshold) than before
PROBE_HALVINGS = 16  # ... measured down to PROBE * 2^-16 t1_threshold
PROBE_GAIN = 4.0  # ... by this factor at least
T2_AREA = 0.01  # default T2 threshold: a triangle below this fraction of the initial <A> is removed


class EventOutcome(NamedTuple):
    """What :meth:`TopologyEvents.apply_due` or :meth:`TopologyEvents.rescue` did: the state
    to go on from (``vertices``; the input when nothing changed), whether the topology
    changed, and the events done, in order (empty when nothing changed)."""

    vertices: np.ndarray
    changed: bool
    events: tuple

    @property
    def removed_cells(self) -> list:
        """Ids of the cells the events removed (T2s)."""
        return [e.cell for e in self.events if hasattr(e, "cell")]


def _cell_edges(topo, cells):
    """Edge ids of the given cells."""
    if len(cells) == 0:
        return np.zeros(0, np.int64)
    he = np.concatenate([np.arange(topo.ptr[c], topo.ptr[c + 1]) for c in cells])
    return np.unique(topo.he_edge[he])


def check_tissue(t, where):
    """``t`` is a tissue (planar or spherical), or an InputError naming what it is instead."""
    from ..tissue.tissue import CellTissueBase

    if not isinstance(t, CellTissueBase):
        raise InputError(f"{where}: the tissue must be a vmenv Tissue, got {type(t).__name__}")


class TopologyEvents:
    """A tissue's dynamics and the topological events applied to its states.

    Parameters
    ----------
    tissue : the starting Tissue.
    t1 : T1s (and so T2s and rescues) on; a geometry without neighbour exchange runs without.
    t1_threshold, t1_length : edge length below which a T1 is due (default ``0.02 sqrt(<A>)``)
        and the new edge's length (default twice the threshold).
    gauge : "raw", "zpg" or a gauge pressure (the dynamics' target-area gauge).
    check_simple : whether validity includes cells being simple (as the step loop checks).
    t2, t2_area : T2s of three-sided cells below ``t2_area`` (default ``T2_AREA * <A>``);
        only with T1s on and where the geometry has vmenv.surgery's events (planar tissues).

    Attributes: ``dyn`` (the dynamics of the current topology), ``events`` (every event done,
    in order), ``n_rescues``.
    """

    def __init__(self, tissue, *, t1=True, t1_threshold=None, t1_length=None, gauge="raw", check_simple=True,
                 t2=True, t2_area=None, where="integrate"):
        check_tissue(tissue, where)
        if not (gauge in ("raw", "zpg") or isinstance(gauge, float)):
            raise InputError(f"gauge must be 'raw', 'zpg' or a gauge pressure P_g (a number), got {gauge!r}")
        self.tissue = tissue
        self.zpg = gauge == "zpg"
        self.dyn = tissue.dynamics(zpg=self.zpg)
        self.t1_off = not t1  # the caller asked for a fixed topology (fail() then says when it needed a change)
        self.t1 = bool(t1) and self.dyn.supports_t1  # a geometry without neighbour exchange runs without
        ell = math.sqrt(abs(float(np.mean(tissue.areas()))))
        self.ell = ell
        # NaN would compare False everywhere and silently switch the events off
        self.t1_threshold = 0.02 * ell if t1_threshold is None else validate.positive(
            "t1_threshold", t1_threshold, where=where)
        self.t1_length = 2.0 * self.t1_threshold if t1_length is None else validate.positive(
            "t1_length", t1_length, where=where)
        if self.t1 and not self.t1_length > self.t1_threshold:
            raise InputError(f"{where}: T1 needs t1_threshold < t1_length, got t1_threshold={self.t1_threshold:g}, "
                             f"t1_length={self.t1_length:g}")
        self.check_simple = check_simple
        # vmenv.surgery's events where the dynamics can do them (planar tissues; a sphere has
        # the bulk T1 only); T2 only with T1s on
        self.surgery = hasattr(self.dyn, "apply_events")
        self.t2 = bool(t2) and self.t1 and self.surgery
        if t2_area is not None:
            t2_area = validate.nonnegative("t2_area", t2_area, where=where)
        self.t2_area = (T2_AREA * ell * ell if t2_area is None else t2_area) if self.t2 else 0.0
        self.events: list = []  # T1Event and T2Event, in the order they happened
        self.n_rescues = 0
        self._last_rescue = None  # (time, vertices) of the last rescue T1
        self._ineligible = (None, np.zeros(0, np.int64))  # (topology, short edges that cannot T1)
        self._ineligible_tri = (None, np.zeros(0, np.int64))  # (topology, small triangles that cannot T2)
        self._triangles = (None, np.zeros(0, np.int64))  # (topology, its three-sided cells)
        self.n_evals_before = 0

    @property
    def n_evals(self):
        return self.n_evals_before + self.dyn.n_evals

    def apply_due(self, verts, time, recorder=None) -> EventOutcome:
        """Apply the T1s (edges below ``t1_threshold``) and T2s (triangles below
        ``t2_area``) due at ``verts``, where the dynamics was last evaluated.  Events whose
        result would leave a cell invalid are tried one by one (the new edge shorter, or in
        other geometries); those impossible in this topology are remembered
        (:meth:`ineligible_edges`).  ``recorder`` (optional) gets each new topology."""
        n = len(self.events)
        verts, changed = self._due(verts, time, recorder)
        return EventOutcome(verts, changed, tuple(self.events[n:]))

    def rescue(self, verts, bad, time, recorder=None, forces=None, probe=None) -> EventOutcome:
        """The topological event that unblocks a run held at a mesh barrier.

        A cell gets pinched when an edge next to a recent T1 rotates instead of shrinking
        (negative-tension buckling), or a vertex is pushed onto a non-adjacent edge of its own
        cell: no step keeps the mesh valid, yet no edge is below the threshold.  Candidates,
        around the blocking cells ``bad`` (and the cells at the vertex with the largest force):
        a T2 of a blocking triangle smaller than ``RESCUE_FACTOR`` times the T2 area, then T1s
        on the edges shorter than ``RESCUE_FACTOR * t1_length`` of the blocking cells and of
        their neighbours, shortest first, and folds of zero-width spikes.  The first that leaves
        every cell simple is done (``probe=True``: only if the blocking cells can then move
        further than before).  When none does, the cut of a blocking cell pinched by its own
        vertex, or the T3 of a border folding onto itself there, closer than ``t1_threshold``.
        Lengths and areas only decide, so gauge-equivalent tissues pick the same one.
        """
        n = len(self.events)
        verts, changed = self._rescue(verts, bad, time, recorder, forces, probe)
        return EventOutcome(verts, changed, tuple(self.events[n:]))

    def ineligible_edges(self) -> np.ndarray:
        """Short edges of the current topology known not to allow a T1 (a compiled loop need
        not stop on them)."""
        topo, edges = self._ineligible
        return edges if topo is self.dyn.topo else np.zeros(0, np.int64)

    def tissue_now(self, verts):
        return self.dyn.tissue_with(verts)

    def triangles(self):
        """The three-sided cells that may still T2 in this topology (none without T2)."""
        if not self.t2:
            return np.zeros(0, np.int64)
        topo = self.dyn.topo
        if self._triangles[0] is not topo:  # once per topology, not per step
            self._triangles = (topo, np.flatnonzero(np.diff(topo.ptr) == 3))
        tri = self._triangles[1]
        if tri.size and self._ineligible_tri[0] is topo:
            tri = tri[~np.isin(tri, self._ineligible_tri[1])]
        return tri

    def _cache_ineligible(self, cand, tri):
        topo = self.dyn.topo
        known = self._ineligible[1] if self._ineligible[0] is topo else np.zeros(0, np.int64)
        self._ineligible = (topo, np.union1d(known, cand))
        known = self._ineligible_tri[1] if self._ineligible_tri[0] is topo else np.zeros(0, np.int64)
        self._ineligible_tri = (topo, np.union1d(known, tri))

    def _due(self, verts, time, recorder):
        if not self.t1:
            return verts, False
        cand = short_edges(self.dyn.ev[:, 2], self.t1_threshold)
        if cand.size and self._ineligible[0] is self.dyn.topo:
            cand = cand[~np.isin(cand, self._ineligible[1])]  # known not to allow a T1
        tri = self.triangles()
        tri = tri[self.dyn.area[tri] < self.t2_area] if tri.size else tri
        if cand.size == 0 and tri.size == 0:
            return verts, False
        new_verts, changed = self._apply(verts, cand, time, recorder, tri)
        if not changed:  # topologically ineligible (border bridge, triangle, 4-fold): cache it
            self._cache_ineligible(cand, tri)
            return verts, False
        if self._valid_after(new_verts):
            return new_verts, True
        self._undo()
        return self._apply_one_valid(verts, cand, time, recorder, tri)

    def _apply_one_valid(self, verts, cand, time, recorder, tri=()):
        """The first event among tri (T2s) and cand (T1s) that leaves every cell simple, each
        T1 tried with its new edge t1_length long, then shorter (a rotated edge can cut
        through a thin neighbour cell).  Events not done now are tried again later; events
        that fail in every form are cached as ineligible so the loop does not stop on them."""
        done, refused_e, refused_t = self._first_valid(verts, cand, tri, time, recorder)
        if done is not None:
            return done, True
        self._cache_ineligible(refused_e, refused_t)
        self.dyn.update_geometry(verts)
        return verts, False

    def _first_valid(self, verts, cand, tri, time, recorder, probe=None, folds=(), n_first=None, pinches=()):
        """(new verts or None, edges and triangles whose event was impossible or invalid).

        probe: a distance; an event is then kept only if the Euler step from the new state
        that moves the fastest vertex that far is valid too (a rescue must unblock the run).
        folds: (width, cell, entry) of spike folds: those thinner than t1_threshold (a spike of
        zero width, whose fold moves no vertex) are tried after the T2s and the first n_first
        T1 candidates (the blocking cells' short edges), the others after every T1.
        pinches: (distance, kind, where) of pinched cells and folding borders (:meth:`_pinches`),
        tried last."""
        refused_t = []
        for c in tri:
            trial, ok = self._apply(verts, np.zeros(0, np.int64), time, recorder, np.array([c]))
            if ok and self._valid_after(trial, probe, time):
                return trial, None, None
            if ok:
                self._undo()
            refused_t.append(int(c))
        n_first = len(cand) if n_first is None else n_first
        thin = [f for f in folds if f[0] < self.t1_threshold]
        steps = [("t1", e) for e in cand[:n_first]] + [("fold", f) for f in thin] + \
            [("t1", e) for e in cand[n_first:]] + [("fold", f) for f in folds if f[0] >= self.t1_threshold] + \
            [("pinch", p) for p in pinches]
        refused_e = []
        for what, x in steps:
            if what == "t1":
                trial = self._try_t1(verts, x, time, recorder, probe)
            elif what == "fold":
                trial = self._zip(verts, x[1:], time, recorder, probe)
            else:
                trial = self._cut(verts, x[1:], time, recorder, probe)
            if trial is not None:
                return trial, None, None
            if what == "t1":
                refused_e.append(int(x))
        return None, np.array(refused_e, np.int64), np.array(refused_t, np.int64)

    def _try_t1(self, verts, e, time, recorder, probe):
        """The T1 on edge e, its new edge in the first of T1_GEOMETRIES that passes
        :meth:`_valid_after`; None (undone) if none does."""
        trial, ok = self._apply(verts, np.array([e]), time, recorder)
        if not ok:
            return None
        if self._valid_after(trial, probe, time):
            return trial
        ev = self.events[-1]
        # the other placements are planar surgery (a sphere has only its own T1)
        others = T1_GEOMETRIES[1:] if self.surgery and ev.kind not in ("corner", "merge") else ()
        for f, centre, angle in others:  # same topology, the new edge in other places
            length = max(f * self.t1_length, T1_MIN_OVER_THRESHOLD * self.t1_threshold)
            moves = t1_moves(verts, self.dyn.box, self.dyn.periodic, ev.kind, *ev.vertices, length, centre, angle)
            for v, r in moves.items():
                trial[v] = r
            if self._valid_after(trial, probe, time):
                return trial
        self._undo()
        return None

    def _zip(self, verts, fold, time, recorder, probe):
        """The fold, then (while the cell is still blocked) up to FOLD_CHAIN - 1 more folds of
        the same cell's narrowest spike (a spike with several vertices zips up one at a time);
        the new vertices, or None with everything undone."""
        none = np.zeros(0, np.int64)
        trial, ok = self._apply(verts, none, time, recorder, folds=(fold,))
        if not ok:
            return None
        first = self._before
        cid = self.dyn.tissue.cell_ids[fold[0]]  # folds are planar: cells have ids
        for _ in range(FOLD_CHAIN):
            if self._valid_after(trial, probe, time):
                return trial
            more = self._folds(trial, np.flatnonzero(self.dyn.tissue.cell_ids == cid))
            if not more:
                break
            trial, ok = self._apply(trial, none, time, recorder, folds=(more[0][1:],))
            if not ok:
                break
        self._before = first
        self._undo()
        return None

    def _cut(self, verts, pinch, time, recorder, probe):
        """The cut of a pinched cell or of a folding border (pinch: (kind, where), kind "cut"
        or "t3", :func:`vmenv.tissue.surgery.plan_pinch` and :func:`~vmenv.tissue.surgery.plan_t3`);
        the new vertices, or None (undone) if it does not pass :meth:`_valid_after`."""
        kind, where = pinch
        kw = {"pinches": (where,)} if kind == "cut" else {"t3s": (where,)}
        trial, ok = self._apply(verts, np.zeros(0, np.int64), time, recorder, **kw)
        if not ok:
            return None
        if self._valid_after(trial, probe, time):
            return trial
        self._undo()
        return None

    def _free_distance(self, verts, time, blocking):
        """How far (the largest vertex displacement, PROBE * t1_threshold halved down to
        2^-PROBE_HALVINGS of it) an Euler move along the velocity at verts keeps each cell
        with an id in blocking valid, at that distance and at every shorter one tried (0 if not
        even the shortest), one entry per id.  Shortest first: a long move can jump a vertex
        clean across the edge it is about to cross, and look free."""
        dyn = self.dyn
        out = np.zeros(len(blocking))
        v = dyn.velocity(verts, time)
        vmax = float(np.max(np.hypot(v[:, 0], v[:, 1]))) if v.size else 0.0
        if vmax > 0 and math.isfinite(vmax):
            ids = getattr(dyn.tissue, "cell_ids", None)
            alive = np.ones(len(blocking), dtype=bool)
            for k in range(PROBE_HALVINGS - 1, -1, -1):
                d = PROBE * self.t1_threshold * 0.5 ** k
                dyn.update_geometry(verts + (d / vmax) * v)
                bad = dyn.bad_cells()
                alive &= ~np.isin(blocking, bad if ids is None else ids[bad])
                out[alive] = d
                if not alive.any():
                    break
        dyn.update_geometry(verts)
        return out

    def _valid_after(self, verts, probe=None, time=0.0):
        self.dyn.update_geometry(verts)
        ok = self.dyn.bad_cells().size == 0 and bool(np.all(np.isfinite(verts)))
        if ok and probe:
            # the run was blocked: the event must let the blocking cells move on further than
            # before (a free distance is a length, so the gauge cannot change the verdict)
            # cells about to pinch elsewhere at the same time are the next rescue's business
            blocking, watch, before, strict = probe
            after = self._free_distance(verts, time, watch)
            gone = ~np.isin(watch, getattr(self.dyn.tissue, "cell_ids", watch))  # removed by a T2
            mine = np.isin(watch, blocking)
            ok = bool(np.any((after > PROBE_GAIN * before) & mine | gone & mine))
            if strict:
                ok = ok and bool(np.all((PROBE_GAIN * after >= before) | gone))
            elif ok and self._last_rescue is not None:
                # the lenient pass must not undo the rescue just done (two rescues undoing
                # each other for ever)
                ev = self.events[-1]
                ok = (getattr(ev, "vertices", None) is None or time != self._last_rescue[0]
                      or set(ev.vertices) != self._last_rescue[1])
        return ok

    def _rescue(self, verts, bad, time, recorder, forces=None, probe=None):
        """The event that unblocks a run held at a mesh barrier (see :meth:`rescue`)."""
        if not self.t1:
            return verts, False
        dyn = self.dyn
        topo = dyn.topo
        cells = [int(c) for c in np.asarray(bad if bad is not None else [], dtype=np.int64) if c >= 0]
        if forces is not None:
            worst = int(np.argmax(np.hypot(forces[:, 0], forces[:, 1])))
            cells += [int(c) for c in topo.he_cell[topo.idx == worst]]
        if not cells:
            return verts, False
        dyn.update_geometry(verts)
        cells = np.unique(cells)
        tri = cells[np.diff(topo.ptr)[cells] == 3] if self.t2 else np.zeros(0, np.int64)
        tri = tri[dyn.area[tri] < RESCUE_FACTOR * self.t2_area]
        ring = np.unique(np.concatenate([cells, topo.edge_cells[_cell_edges(topo, cells)].ravel()]))
        ring = ring[ring >= 0]
        edges = _cell_edges(topo, ring)
        lengths = dyn.ev[edges, 2]
        own = np.isin(edges, _cell_edges(topo, cells))
        # a blocking cell's own edges at any length up to half a cell (a zero-width spike can be
        # long), its neighbours' short ones; the blocking cells' edges first, shortest first
        keep = (lengths < RESCUE_FACTOR * self.t1_length) | (own & (lengths < 0.5 * self.ell))
        order = np.lexsort((lengths[keep], ~own[keep]))
        cand = edges[keep][order]
        folds = self._folds(verts, cells)
        pinches = self._pinches(verts, cells)
        none = np.zeros(0, np.int64)
        # zero-width spike folds come after the blocking cells' short edges
        n_first = int(np.count_nonzero((own & (lengths < RESCUE_FACTOR * self.t1_length))[keep]))
        if probe is not None:
            # a blocking cell must get PROBE_GAIN times further, and no cell around it that
            # much less far (else two rescues can undo each other for ever)
            ids = getattr(dyn.tissue, "cell_ids", None)
            near = np.unique(topo.he_cell[np.isin(topo.idx, topo.idx[np.isin(topo.he_cell, ring)])])
            blocking = cells if ids is None else ids[cells]
            watch = near if ids is None else ids[near]
            before = self._free_distance(verts, time, watch)
            # strict first (no cell around blocked instead), then lenient; the cuts of pinched
            # cells only when nothing else unblocks the run
            for strict, stage in ((True, 0), (False, 0), (True, 1), (False, 1)):
                if stage == 1 and not pinches:
                    break
                if stage == 0:
                    new_verts, _, _ = self._first_valid(verts, cand, tri, time, recorder,
                                                        (blocking, watch, before, strict), folds, n_first)
                else:
                    new_verts, _, _ = self._first_valid(verts, none, none, time, recorder,
                                                        (blocking, watch, before, strict), pinches=pinches)
                if new_verts is not None:
                    break
        else:
            new_verts, _, _ = self._first_valid(verts, cand, tri, time, recorder, folds=folds, n_first=n_first)
            if new_verts is None and pinches:
                new_verts, _, _ = self._first_valid(verts, none, none, time, recorder, pinches=pinches)
        if new_verts is not None:
            self.n_rescues += 1
            ev = self.events[-1]
            self._last_rescue = (time, set(getattr(ev, "vertices", ())))
            return new_verts, True
        self.dyn.update_geometry(verts)
        return verts, False

    def _folds(self, verts, cells):
        """(width, cell, entry) of the spikes of the blocking cells narrower than RESCUE_FACTOR
        t1_length, narrowest first (none where the geometry has no surgery)."""
        if not self.surgery:
            return []
        dyn = self.dyn
        return sorted((w, int(c), k) for c in cells
                      for w, k in fold_tips(verts, dyn.topo, dyn.box, dyn.periodic, int(c), RESCUE_FACTOR * self.t1_length))

    def _pinches(self, verts, cells):
        """(distance, kind, where) of the blocking cells' pinches and of the folds of the
        border at them narrower than t1_threshold, nearest first (none where the geometry has no
        surgery): ("cut", (cell, vertex entry, edge entry)) and ("t3", (vertex, border segment))."""
        if not self.surgery:
            return []
        dyn = self.dyn
        out = [(d, "cut", (int(c), k, m)) for c in cells
               for d, k, m in pinch_points(verts, dyn.topo, dyn.box, dyn.periodic, int(c), self.t1_threshold)]
        if not dyn.periodic:
            out += [(d, "t3", (v, s_)) for d, v, s_ in border_pinch_points(verts, dyn.topo, cells, self.t1_threshold)]
        return sorted(out, key=lambda p: p[0])

    def _undo(self):
        self.dyn, n_events, n_topo, rec, self.n_evals_before = self._before
        del self.events[n_events:]
        if rec is not None:
            rec.trim(n_topo)

    def _apply(self, verts, cand, time, recorder, tri=(), length=None, folds=(), pinches=(), t3s=()):
        before = (self.dyn, len(self.events), len(recorder.topologies) if recorder is not None else 0, recorder,
                  self.n_evals_before)
        length = self.t1_length if length is None else length
        if len(tri) or len(folds) or len(pinches) or len(t3s):
            new_verts, new_dyn, events = self.dyn.apply_events(verts, cand, tri, length, time, folds, pinches, t3s)
        else:
            new_verts, new_dyn, events = self.dyn.apply_t1(verts, cand, length, time)
        if new_dyn is None:
            return verts, False
        self._before = before
        self.n_evals_before += self.dyn.n_evals
        self.dyn = new_dyn
        self.events.extend(events)
        if recorder is not None:
            recorder.new_topology(new_dyn)
        return new_verts, True

