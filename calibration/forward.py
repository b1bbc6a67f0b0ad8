"""Forward models: parameters -> simulated data, with the vmenv engine.

:class:`RelaxationModel` integrates the overdamped dynamics of a tissue from a fixed initial
geometry and returns the vertex positions at the observation times (periodic positions are
not wrapped, so they are continuous in time).  T1 transitions are off by default: they make
the trajectory, hence the likelihood, a discontinuous function of the parameters.

:func:`invariant_summaries` reduces frames to gauge-invariant summary statistics for ABC and
the synthetic likelihood: per group and per frame, the mean cell area and mean perimeter.
Both depend on positions only, so they are unchanged along the gauge orbit.
"""

from __future__ import annotations

import numpy as np

import vmenv
from vmenv.kernels import mesh as km
from vmenv.tissue.tissue import edge_shifts
from vmenv.errors import InputError

from .params import check_groups

__all__ = ["RelaxationModel", "NeedsT1", "invariant_summaries", "summary_names", "add_noise"]

# An edge shorter than this x sqrt(<A>) in the last valid state of a failed run is taken as
# collapsing (5x the engine's default T1 threshold, 0.02 sqrt(<A>)).
COLLAPSING_EDGE = 0.1


class NeedsT1(vmenv.SimulationError):
    """A forward run without T1 transitions failed with an edge collapsing to zero length:
    the trajectory at these parameters needs a neighbour exchange (T1), which a model on a
    fixed topology (``t1=False``) cannot follow.  Such parameters are outside the domain of
    the forward model, not an integration accident; ``edge`` is the shortest edge length
    (in units of sqrt(<A>)) of the last valid state."""

    def __init__(self, message, *, edge, **kwargs):
        super().__init__(message, **kwargs)
        self.edge = edge


def _shortest_edge(tissue, unit):
    if tissue is None:
        return float("nan")
    return float(np.min(tissue.geometry()[0][:, 2])) / unit


class RelaxationModel:
    """Vertex positions at ``times`` of a tissue relaxing from ``tissue0``.

    Parameters
    ----------
    tissue0 : vmenv.Tissue
        Initial geometry and the known parameters (``K_L``, ``L0``, ``gamma``, border).
    times : (n_obs,) increasing positive times
    rtol : float
        Tolerance of the adaptive integrator (dopri5); keep it well below the noise level
        relative to the cell size.
    t1 : bool
        Allow T1 transitions (default False: a smooth likelihood).
    gauge : "raw", "zpg" or a gauge pressure P_g
        Passed to :func:`vmenv.integrate` (changes nothing in the positions).
    """

    def __init__(self, tissue0, times, *, rtol=1e-5, t1=False, gauge="raw"):
        times = np.asarray(times, dtype=float).ravel()
        if times.size == 0 or not np.all(np.isfinite(times)) or times[0] <= 0 or np.any(np.diff(times) <= 0):
            raise InputError(f"times must be finite, positive and increasing, got {times.tolist()}")
        if not rtol > 0:
            raise InputError(f"rtol must be > 0, got {rtol}")
        self.tissue0 = tissue0
        self.times = times
        self.rtol = float(rtol)
        self.t1 = bool(t1)
        self.gauge = vmenv.gauge.as_gauge(gauge)
        if self.gauge != "raw":  # gauge fixing in the engine needs the symmetry too
            vmenv.gauge.require_symmetry(tissue0, f"RelaxationModel(gauge={self.gauge!r})")
        self.n_evals = 0

    @property
    def shape(self):
        """Shape of one simulated data set, ``(n_obs, Nv, 2)``."""
        return (self.times.size, self.tissue0.n_vertices, 2)

    def run(self, K_A, A0):
        """Positions ``(n_obs, Nv, 2)`` for per-cell ``K_A`` and ``A0``.

        Raises
        ------
        vmenv.SimulationError
            If the integration fails (invalid mesh, step underflow) or gives non-finite
            positions; callers turn it into a -inf log-likelihood.  Without T1s, a failure
            with an edge collapsing is a :class:`NeedsT1` (a SimulationError).
        """
        t = self.tissue0.replace(K_A=K_A, A0=A0)
        # t2=False: the data are positions of a fixed set of vertices and cells, which a T2
        # (a cell removed) would change; T1s keep both counts
        try:
            traj = vmenv.integrate(t, float(self.times[-1]), method="dopri5", rtol=self.rtol, t1=self.t1,
                                   save_at=self.times, gauge=self.gauge, t2=False)
        except vmenv.SimulationError as e:
            edge = _shortest_edge(e.last_valid, np.sqrt(np.mean(self.tissue0.areas())))
            if self.t1 or not edge < COLLAPSING_EDGE:
                raise
            raise NeedsT1(f"forward run without T1 transitions failed at t = {e.time:.4g} with an edge collapsing "
                          f"(shortest edge {edge:.3g} sqrt(<A>)): these parameters need a neighbour exchange, "
                          f"which this fixed-topology model (t1=False) cannot follow ({e})", edge=edge,
                          step=e.step, time=e.time, cells=e.cells, last_valid=e.last_valid,
                          trajectory=e.trajectory) from e
        self.n_evals += 1
        x = traj.vertices
        if x.shape != self.shape or not np.all(np.isfinite(x)):
            raise vmenv.SimulationError(f"forward run returned {x.shape} / non-finite positions")
        return x


def add_noise(frames, sigma, rng):
    """Frames plus i.i.d. Gaussian position noise of standard deviation ``sigma``."""
    return frames + sigma * rng.standard_normal(np.shape(frames))


def invariant_summaries(tissue0, frames, groups):
    """Gauge-invariant summaries of frames ``(..., n_obs, Nv, 2)``.

    Returns ``(..., n_obs * 2 * G)``: for each frame, the mean cell area of each group, then
    the mean perimeter of each group.  Computed with the topology of ``tissue0``.
    """
    groups = check_groups(groups, tissue0.n_cells)
    G = int(groups.max()) + 1
    counts = np.bincount(groups, minlength=G)
    f = np.asarray(frames, dtype=float)
    lead = f.shape[:-2]
    flat = f.reshape(-1, f.shape[-2], 2)
    out = np.empty((flat.shape[0], 2 * G))
    geometry = _FrameGeometry(tissue0)
    for k, verts in enumerate(flat):
        area, perim = geometry(verts)
        out[k, :G] = np.bincount(groups, weights=area, minlength=G) / counts
        out[k, G:] = np.bincount(groups, weights=perim, minlength=G) / counts
    return out.reshape(lead[:-1] + (lead[-1] * 2 * G,)) if lead else out.ravel()


class _FrameGeometry:
    """Cell areas and perimeters of ``tissue0``'s cells at other vertex positions: what
    ``tissue0.with_topology(tissue0.topology, verts).geometry()`` gives, without building
    (and checking the parameters of) a Tissue per frame, which cost more than the
    geometry itself in ABC and the synthetic likelihood (thousands of frames per run)."""

    def __init__(self, tissue0):
        topo = tissue0.topology
        self.topo = topo
        self.box = None if tissue0.box is None else np.asarray(tissue0.box, dtype=float)
        self.ev = np.empty((topo.edges.shape[0], 4))
        self.flags = np.empty(topo.n_cells, dtype=np.int8)

    def __call__(self, verts):
        topo = self.topo
        verts = np.ascontiguousarray(verts, dtype=float)
        area, perim = np.empty(topo.n_cells), np.empty(topo.n_cells)
        km.geometry(verts, topo.edges, edge_shifts(verts, topo.edges, self.box, self.box is not None), topo.ptr,
                    topo.he_edge, topo.he_sign, self.ev, area, perim, self.flags)
        return area, perim


def summary_names(n_obs, n_groups):
    """Labels matching :func:`invariant_summaries`."""
    names = []
    for k in range(n_obs):
        names += [f"area_g{g}_t{k}" for g in range(n_groups)]
        names += [f"perim_g{g}_t{k}" for g in range(n_groups)]
    return names
