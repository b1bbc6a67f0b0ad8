"""Layer 6: a parameter-degeneracy finder for vertex models (and any force model).

The paper's method (section "Parameter space degeneracy"): transform all parameters at
once, ``theta -> theta + q``, and look for the ``q`` that leave every force unchanged.  To
first order this is the null space of the parameter Jacobian ``J = dF/dtheta``; this module
builds ``J`` over all ``4 Nc`` parameters (``K_A, A0, K_L, L0`` of every cell, in that block
order, see :func:`parameter_vector`), takes its SVD and reports

- exact null directions (singular values at round-off relative to the largest),
- near-null ("sloppy") directions,
- the overlap of both with named candidates such as the gauge orbit ``q_A = dP / K_A``.

A first-order null direction need not be a finite symmetry, so
:func:`finite_transformation_test` applies a finite transformation and measures the force
difference along a whole trajectory: an exact symmetry gives round-off everywhere, an
approximate one (a uniform shift of A0 with spread K_A, a free border) does not.

Jacobians
---------
``analytic`` (our model): ``F`` depends on the parameters only through the half pressures
``hp_c = -K_Ac (A_c - A0c)/2`` and perimeter tensions ``tc_c = K_Lc (L_c - L0c)`` (see
:mod:`vmenv.kernels.mesh`), and ``F`` is linear in both, so ``J = G diag(dhp/dtheta) +
H diag(dtc/dtheta)`` with the sparse per-edge geometry matrices ``G = dF/dhp`` and
``H = dF/dtc``.  ``fd`` (central differences) and ``complex`` (complex step) work on any
user force function ``F(vertices, params) -> (Nv, d)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..tissue.tissue import PARAMETERS, Tissue

METHODS = ("analytic", "fd", "complex")


# -- parameter vectors -------------------------------------------------------------------------

def parameter_vector(t: Tissue) -> np.ndarray:
    """theta = [K_A (Nc), A0 (Nc), K_L (Nc), L0 (Nc)], shape (4 Nc,)."""
    return np.concatenate([t.K_A, t.A0, t.K_L, t.L0])


def parameter_labels(n_cells: int) -> list[str]:
    """Names of the entries of :func:`parameter_vector`, e.g. ``"A0[3]"``."""
    return [f"{name}[{c}]" for name in PARAMETERS for c in range(n_cells)]


def split_parameters(theta, n_cells: int) -> dict:
    """Inverse of :func:`parameter_vector`: {"K_A": ..., "A0": ..., "K_L": ..., "L0": ...}."""
    theta = np.asarray(theta)
    if theta.shape != (4 * n_cells,):
        raise ValueError(f"parameter vector has shape {theta.shape}; expected ({4 * n_cells},) = 4 x {n_cells} cells")
    return {name: theta[k * n_cells:(k + 1) * n_cells] for k, name in enumerate(PARAMETERS)}


def with_parameters(t: Tissue, theta) -> Tissue:
    """A copy of ``t`` with the parameters of ``theta`` (real)."""
    return t.replace(**{k: np.asarray(v, dtype=np.float64) for k, v in split_parameters(theta, t.n_cells).items()})


def gauge_orbit(t: Tissue) -> np.ndarray:
    """Unit tangent of the gauge orbit A0c -> A0c + P0/K_Ac (eq. vm_simetryHeterogeneous)."""
    q = np.zeros(4 * t.n_cells)
    q[t.n_cells:2 * t.n_cells] = 1.0 / t.K_A
    return q / np.linalg.norm(q)


def uniform_direction(t: Tissue, name: str) -> np.ndarray:
    """Unit vector shifting parameter ``name`` of every cell by the same amount."""
    if name not in PARAMETERS:
        raise ValueError(f"unknown parameter {name!r}; expected one of {PARAMETERS}")
    k = PARAMETERS.index(name)
    q = np.zeros(4 * t.n_cells)
    q[k * t.n_cells:(k + 1) * t.n_cells] = 1.0
    return q / np.linalg.norm(q)


# -- force functions ---------------------------------------------------------------------------

def engine_force_function(t: Tissue, *, constrained: bool = True):
    """The engine's force field as a function ``F(vertices, theta)`` on ``t``'s topology."""
    from ..physics.energy import forces

    def force_fn(vertices, theta):
        changes = {k: np.asarray(v, dtype=np.float64) for k, v in split_parameters(theta, t.n_cells).items()}
        if vertices is not t.vertices:
            changes["vertices"] = vertices
        return forces(t.replace(**changes), constrained=constrained)

    return force_fn


def reference_force_function(t: Tissue, *, constrained: bool = True):
    """A plain numpy force function ``F(vertices, theta)`` from the appendix formulas
    (cell-wise gradients of area and perimeter), safe for complex parameters.

    It shares no code with the numba kernels, so it is an independent check of them, and it
    is the example of a user's force function for :func:`jacobian_complex_step`.
    """
    topo = t.topology
    nc = t.n_cells
    prev = np.empty_like(topo.he_next)
    prev[topo.he_next] = np.arange(topo.he_next.size)
    ext = np.zeros(topo.edges.shape[0])
    if t.has_line_tension:
        np.add.at(ext, topo.border_edge_ids, t.line_tension)
    held = topo.border_vertices if t.border in ("fixed", "driven") else None
    shifts = t.edge_shifts

    def force_fn(vertices, theta):
        p = split_parameters(theta, nc)
        v = np.asarray(vertices, dtype=np.float64)
        d_edge = v[topo.edges[:, 1]] - v[topo.edges[:, 0]] + shifts
        l_edge = np.hypot(d_edge[:, 0], d_edge[:, 1])
        d = d_edge[topo.he_edge] * topo.he_sign[:, None]  # r_next - r_this, per half-edge
        ln = l_edge[topo.he_edge]
        # shoelace on the chained polygon of each cell
        area = np.zeros(nc)
        perim = np.zeros(nc)
        for c in range(nc):
            h0, h1 = topo.ptr[c], topo.ptr[c + 1]
            pts = np.vstack([np.zeros(2), np.cumsum(d[h0:h1 - 1], axis=0)])
            area[c] = 0.5 * np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1])
            perim[c] = np.sum(ln[h0:h1])
        c_of = topo.he_cell
        dp = d[prev]  # r_this - r_prev
        s = dp + d  # r_next - r_prev
        grad_a = 0.5 * np.stack([s[:, 1], -s[:, 0]], axis=1)
        grad_l = dp / ln[prev][:, None] - d / ln[:, None]
        press = p["K_A"] * (area - p["A0"])
        tens = p["K_L"] * (perim - p["L0"])
        f = -(press[c_of][:, None] * grad_a) - tens[c_of][:, None] * grad_l
        dtype = np.result_type(f.dtype, np.float64)
        out = np.zeros((v.shape[0], 2), dtype=dtype)
        np.add.at(out, topo.idx, f)
        if np.any(ext != 0.0):
            u = d_edge / l_edge[:, None] * ext[:, None]
            np.add.at(out, topo.edges[:, 0], u)
            np.add.at(out, topo.edges[:, 1], -u)
        if constrained and held is not None and held.size:
            dyn = t.dynamics()
            out[held] = t.gamma * dyn.border_velocity(v, 0.0)
        return out

    return force_fn


# -- Jacobians -----------------------------------------------------------------------------------

def geometry_matrices(t: Tissue):
    """G = dF/dhp and H = dF/dtc, dense arrays of shape (2 Nv, Nc) (rows x0, y0, x1, ...).

    From the per-edge force ``F_ij = (hp_l - hp_r) l_ij x z + (tc_l + tc_r) l_ij/|l_ij|``
    applied to both ends with the tension term of opposite sign at j.
    """
    topo = t.topology
    ev = t.geometry()[0]
    nv, nc = t.n_vertices, t.n_cells
    G = np.zeros((2 * nv, nc))
    H = np.zeros((2 * nv, nc))
    i, j = topo.edges[:, 0], topo.edges[:, 1]
    nx, ny = ev[:, 1], -ev[:, 0]  # l x z
    ux, uy = ev[:, 0] * ev[:, 3], ev[:, 1] * ev[:, 3]
    for col, sign in ((topo.edge_cells[:, 0], 1.0), (topo.edge_cells[:, 1], -1.0)):
        ok = col >= 0
        c = col[ok]
        for v, tsign in ((i[ok], 1.0), (j[ok], -1.0)):
            np.add.at(G, (2 * v, c), sign * nx[ok])
            np.add.at(G, (2 * v + 1, c), sign * ny[ok])
            np.add.at(H, (2 * v, c), tsign * ux[ok])
            np.add.at(H, (2 * v + 1, c), tsign * uy[ok])
    return G, H


def force_jacobian(t: Tissue, *, constrained: bool = True) -> np.ndarray:
    """Analytic dF/dtheta of the engine's model, shape (2 Nv, 4 Nc), columns in the order
    of :func:`parameter_vector`, rows x0, y0, x1, y1, ...

    constrained=True: rows of fixed or driven border vertices are zero (their force is
    gamma v_B, independent of the parameters), as in :func:`vmenv.forces`.
    """
    G, H = geometry_matrices(t)
    area, perim = t.areas(), t.perimeters()
    J = np.hstack([
        G * (-0.5 * (area - t.A0)),  # dhp/dK_A
        G * (0.5 * t.K_A),  # dhp/dA0
        H * (perim - t.L0),  # dtc/dK_L
        H * (-t.K_L),  # dtc/dL0
    ])
    if constrained and t.border in ("fixed", "driven"):
        b = t.topology.border_vertices
        J[2 * b] = 0.0
        J[2 * b + 1] = 0.0
    return J


def line_tension_jacobian(t: Tissue) -> np.ndarray:
    """dF/dT_ext of the external line tension on each border edge, shape (2 Nv, Nb)
    (columns in the order of ``t.border_segments``)."""
    topo = t.topology
    ev = t.geometry()[0]
    e = topo.border_edge_ids
    nb = e.size
    u = ev[e, :2] * ev[e, 3:4]
    J = np.zeros((2 * t.n_vertices, nb))
    k = np.arange(nb)
    i, j = topo.edges[e, 0], topo.edges[e, 1]
    for v, s in ((i, 1.0), (j, -1.0)):
        np.add.at(J, (2 * v, k), s * u[:, 0])
        np.add.at(J, (2 * v + 1, k), s * u[:, 1])
    return J


def _check_force_output(f, where):
    f = np.asarray(f)
    if f.ndim != 2:
        raise ValueError(f"force function returned shape {f.shape} {where}; expected (Nv, dim)")
    return f


def jacobian_fd(force_fn, vertices, theta, *, rel_step: float = 1e-6) -> np.ndarray:
    """Central-difference dF/dtheta of a user's ``force_fn(vertices, theta)``, shape
    (Nv * dim, len(theta)).  The step of parameter k is ``rel_step * max(|theta_k|, 1)``."""
    theta = np.asarray(theta, dtype=np.float64)
    f0 = _check_force_output(force_fn(vertices, theta), "at theta")
    J = np.empty((f0.size, theta.size))
    for k in range(theta.size):
        h = rel_step * max(abs(theta[k]), 1.0)
        tp, tm = theta.copy(), theta.copy()
        tp[k] += h
        tm[k] -= h
        J[:, k] = (np.asarray(force_fn(vertices, tp)) - np.asarray(force_fn(vertices, tm))).ravel() / (2 * h)
    if not np.all(np.isfinite(J)):
        raise ValueError("finite-difference Jacobian is not finite: the force function failed near theta")
    return J


def jacobian_complex_step(force_fn, vertices, theta, *, step: float = 1e-30) -> np.ndarray:
    """Complex-step dF/dtheta = Im F(theta + i h e_k) / h: exact to round-off with no
    cancellation, for a ``force_fn`` that accepts complex parameters (e.g.
    :func:`reference_force_function`)."""
    theta = np.asarray(theta, dtype=np.float64)
    f0 = _check_force_output(force_fn(vertices, theta), "at theta")
    J = np.empty((f0.size, theta.size))
    for k in range(theta.size):
        tc = theta.astype(np.complex128)
        tc[k] += 1j * step
        fk = np.asarray(force_fn(vertices, tc))
        if not np.iscomplexobj(fk):
            raise ValueError("complex step: the force function dropped the imaginary part "
                             "(it must accept complex parameters); use method='fd'")
        J[:, k] = fk.imag.ravel() / step
    return J


# -- SVD analysis --------------------------------------------------------------------------------

@dataclass
class DegeneracyReport:
    """What the SVD of the parameter Jacobian says.

    singular_values : descending, absolute ; relative : divided by the largest ;
    null_directions : (n_null, P) unit vectors (rows) with relative singular value below
    ``null_tol`` ; sloppy_directions : (n_sloppy, P) between ``null_tol`` and ``sloppy_tol`` ;
    overlaps : name -> norm of the projection of the unit candidate on the null space ;
    sloppy_overlaps : same on null + sloppy space ; gap : largest null singular value over
    the next one (small = a clean separation).
    """

    singular_values: np.ndarray
    relative: np.ndarray
    null_directions: np.ndarray
    sloppy_directions: np.ndarray
    null_tol: float
    sloppy_tol: float
    overlaps: dict = field(default_factory=dict)
    sloppy_overlaps: dict = field(default_factory=dict)
    labels: list | None = None

    @property
    def n_null(self) -> int:
        return self.null_directions.shape[0]

    @property
    def n_sloppy(self) -> int:
        return self.sloppy_directions.shape[0]

    @property
    def gap(self) -> float:
        n = self.n_null
        if n == 0 or n >= self.relative.size:
            return float("nan")
        return float(self.relative[-n] / self.relative[-n - 1])

    def summary(self, n_smallest: int = 6) -> dict:
        """JSON-ready summary: counts, the smallest relative singular values, overlaps."""
        tail = self.relative[::-1][:n_smallest]
        out = {
            "n_parameters": int(self.relative.size), "n_null": self.n_null, "n_sloppy": self.n_sloppy,
            "null_tol": self.null_tol, "sloppy_tol": self.sloppy_tol,
            "largest_singular_value": float(self.singular_values[0]),
            "smallest_relative_singular_values": [float(x) for x in tail],
            "null_over_next": self.gap,
            "overlap_with_null_space": {k: float(v) for k, v in self.overlaps.items()},
            "overlap_with_null_and_sloppy_space": {k: float(v) for k, v in self.sloppy_overlaps.items()},
        }
        if self.labels is not None and self.n_null:
            v = self.null_directions[0]
            top = np.argsort(-np.abs(v))[:5]
            out["largest_entries_of_first_null_direction"] = {self.labels[k]: float(v[k]) for k in top}
        return out


def analyse(J, *, candidates: dict | None = None, null_tol: float = 1e-9, sloppy_tol: float = 1e-3,
            scale=None, labels=None) -> DegeneracyReport:
    """SVD of a parameter Jacobian ``J`` (rows: force components, columns: parameters).

    Parameters
    ----------
    candidates : dict name -> vector (P,) in parameter coordinates, e.g. the gauge orbit.
    null_tol, sloppy_tol : thresholds on the singular value relative to the largest.
    scale : None, "log" is not accepted here (it needs theta; see :func:`find`), or an array
        (P,) of column scales s: the SVD is of ``J diag(s)`` (coordinates ``theta = s phi``)
        and candidates are mapped to ``q / s``.  Directions are returned in those coordinates.
    """
    J = np.asarray(J, dtype=np.float64)
    if J.ndim != 2 or J.shape[1] == 0:
        raise ValueError(f"J must be a 2D array (force components x parameters), got shape {J.shape}")
    if not np.all(np.isfinite(J)):
        raise ValueError("J has non-finite entries")
    if not 0 < null_tol < sloppy_tol < 1:
        raise ValueError(f"need 0 < null_tol < sloppy_tol < 1, got {null_tol}, {sloppy_tol}")
    s_col = None
    if scale is not None:
        s_col = np.asarray(scale, dtype=np.float64)
        if s_col.shape != (J.shape[1],) or np.any(~np.isfinite(s_col)) or np.any(s_col == 0):
            raise ValueError(f"scale must be {J.shape[1]} finite non-zero numbers")
        J = J * s_col
    n_par = J.shape[1]
    if J.shape[0] < n_par:  # pad so the SVD returns all n_par right singular vectors
        J = np.vstack([J, np.zeros((n_par - J.shape[0], n_par))])
    _, sv, vt = np.linalg.svd(J, full_matrices=False)
    smax = sv[0] if sv[0] > 0 else 1.0
    rel = sv / smax
    null = vt[rel < null_tol]
    sloppy = vt[(rel >= null_tol) & (rel < sloppy_tol)]
    rep = DegeneracyReport(sv, rel, null, sloppy, null_tol, sloppy_tol, labels=labels)
    for name, q in (candidates or {}).items():
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (n_par,):
            raise ValueError(f"candidate {name!r} has shape {q.shape}; expected ({n_par},)")
        if s_col is not None:
            q = q / s_col
        nq = np.linalg.norm(q)
        if nq == 0:
            raise ValueError(f"candidate {name!r} is the zero vector")
        q = q / nq
        rep.overlaps[name] = float(np.linalg.norm(null @ q)) if null.size else 0.0
        both = np.vstack([null, sloppy])
        rep.sloppy_overlaps[name] = float(np.linalg.norm(both @ q)) if both.size else 0.0
    return rep


PROBES = (None, "affine", "random")


def probe_configurations(t: Tissue, kind: str | None = "affine", *, eps: float = 0.03, n: int = 3, seed=0):
    """``t`` and nearby configurations at which a symmetry of the force field must also hold.

    At one configuration the forces depend on the parameters only through ``hp_c`` and
    ``tc_c``, so every cell has two *pointwise* null directions (``(dK_A, dA0) ~ (K_A,
    A_c - A0c)`` and ``(dK_L, dL0) ~ (K_L, L_c - L0c)``) that are not symmetries of the
    dynamics: the areas and perimeters move and the forces change.  Probing other
    configurations removes them.

    kind : None (just ``t``), "affine" (``t``, an isotropic dilation and an area-preserving
        pure shear of the whole tissue and its box by ``eps``: equal areas stay equal, so the
        regular tissue's extra K_A direction survives), or "random" (``t`` and ``n - 1``
        copies with every vertex jittered by ``eps * sqrt(<A>)``, at most a quarter of the
        shortest edge, seeded).
    """
    if kind not in PROBES:
        raise ValueError(f"probes must be one of {PROBES}, got {kind!r}")
    if kind is None:
        return [t]
    if not 0 < eps < 0.5:
        raise ValueError(f"probe eps must be in (0, 0.5), got {eps}")
    out = [t]
    v = t.vertices
    centre = 0.0 if t.periodic else v.mean(axis=0)
    if kind == "affine":
        for m in (np.array([1 + eps, 1 + eps]), np.array([1 + eps, 1 / (1 + eps)])):
            changes = {"vertices": centre + (v - centre) * m}
            if t.periodic:
                changes["box"] = t.box * m
            out.append(t.replace(**changes))
        return out
    rng = np.random.default_rng(seed)
    ev = t.geometry()[0]
    # jitter below a quarter of the shortest edge, so no cell folds over
    amp = min(eps * np.sqrt(abs(float(np.mean(t.areas())))), 0.25 * float(ev[:, 2].min()))
    for k in range(max(n, 2) - 1):
        for _ in range(8):
            try:
                out.append(t.replace(vertices=v + amp * rng.standard_normal(v.shape)))
                break
            except ValueError:
                amp *= 0.5
        else:
            raise ValueError(f"could not jitter the tissue into a valid probe configuration {k}")
    return out


def _frames(source):
    """Tissues of a Tissue, a Trajectory or a sequence of Tissues."""
    if isinstance(source, Tissue):
        return [source]
    if hasattr(source, "frame") and hasattr(source, "times"):
        return [source.frame(k) for k in range(len(source.times))]
    frames = list(source)
    if not frames:
        raise ValueError("no frames to analyse")
    return frames


def jacobian(source, *, method: str = "analytic", force_fn=None, params=None, constrained: bool = True,
             rel_step: float = 1e-6) -> np.ndarray:
    """dF/dtheta stacked over the frames of ``source``, shape (n_frames * 2 Nv, P).

    source : Tissue, Trajectory, or a sequence of Tissues or of vertex arrays (the latter
        needs ``force_fn`` and ``params``).
    method : "analytic" (engine model only), "fd" or "complex".
    force_fn : ``F(vertices, params)``; None uses the engine's force field on each frame.
    params : parameter vector for ``force_fn``; default :func:`parameter_vector` of each frame.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if method == "analytic" and force_fn is not None:
        raise ValueError("method='analytic' is for the engine's model; use 'fd' or 'complex' with force_fn")
    try:
        frames = _frames(source)
    except TypeError as exc:
        raise ValueError("source must be a Tissue, a Trajectory or a sequence of frames") from exc
    blocks = []
    for k, fr in enumerate(frames):
        if isinstance(fr, Tissue):
            verts = fr.vertices
            theta = parameter_vector(fr) if params is None else params
            if method == "analytic":
                blocks.append(force_jacobian(fr, constrained=constrained))
                continue
            fn = force_fn
            if fn is None:
                fn = engine_force_function(fr, constrained=constrained) if method == "fd" else \
                    reference_force_function(fr, constrained=constrained)
        else:
            if force_fn is None or params is None or method == "analytic":
                raise ValueError(f"frame {k} is a vertex array: pass force_fn and params with method 'fd' or 'complex'")
            verts, theta, fn = np.asarray(fr, dtype=np.float64), params, force_fn
        if method == "fd":
            blocks.append(jacobian_fd(fn, verts, theta, rel_step=rel_step))
        else:
            blocks.append(jacobian_complex_step(fn, verts, theta))
    return np.vstack(blocks)


def find(source, *, method: str | None = None, force_fn=None, params=None, candidates: dict | None = None,
         probes: str | None = "default", probe_eps: float = 0.03, null_tol: float = 1e-9,
         sloppy_tol: float = 1e-3, scale=None, constrained: bool = True) -> DegeneracyReport:
    """Find the parameter degeneracies of a force model on a tissue or a trajectory.

    Builds :func:`jacobian` (analytic for the engine's model unless ``force_fn`` is given,
    then finite differences by default), takes its SVD and reports null and sloppy
    directions with their overlaps with ``candidates`` (default, for a Tissue source: the
    gauge orbit ``q_A = P0/K_A`` and uniform shifts of every parameter).

    probes : "default", None, "affine" or "random" (see :func:`probe_configurations`):
        extra configurations around every Tissue frame, so that only degeneracies of the
        force field (not of one configuration) are null.  "default" is "random" for a
        single Tissue and None for a trajectory or a sequence (its frames already differ).
    scale : None, "log" (relative parameter changes: columns scaled by ``|theta|``) or an
        array of column scales (see :func:`analyse`).
    """
    if method is None:
        method = "analytic" if force_fn is None else "fd"
    if probes == "default":
        probes = "random" if isinstance(source, Tissue) else None
    if probes is not None:
        frames = _frames(source)
        if not all(isinstance(f, Tissue) for f in frames):
            raise ValueError("probes need Tissue frames; pass probes=None for vertex arrays")
        source = [p for f in frames for p in probe_configurations(f, probes, eps=probe_eps)]
    J = jacobian(source, method=method, force_fn=force_fn, params=params, constrained=constrained)
    first = _frames(source)[0] if force_fn is None or params is None else None
    labels = None
    if isinstance(first, Tissue):
        labels = parameter_labels(first.n_cells)
        if candidates is None:
            candidates = {"gauge orbit q_A = P0/K_A": gauge_orbit(first)}
            candidates.update({f"uniform {p}": uniform_direction(first, p) for p in PARAMETERS})
    if isinstance(scale, str):
        if scale != "log":
            raise ValueError(f"scale must be None, 'log' or an array, got {scale!r}")
        theta = parameter_vector(first) if params is None else np.asarray(params, dtype=np.float64)
        scale = np.where(theta != 0, np.abs(theta), 1.0)
    return analyse(J, candidates=candidates, null_tol=null_tol, sloppy_tol=sloppy_tol, scale=scale, labels=labels)


# -- finite transformations ----------------------------------------------------------------------

def force_scale(t: Tissue) -> float:
    """The paper's force scale <K_Ac> <A_c> <l_k> (the size of a pressure force on a vertex)."""
    ev = t.geometry()[0]
    return float(np.mean(t.K_A) * abs(np.mean(t.areas())) * np.mean(ev[:, 2]))


def shift_A0(t: Tissue, a: float) -> Tissue:
    """Uniform shift A0c -> A0c + a of every cell (a symmetry only when K_A is uniform)."""
    return t.replace(A0=t.A0 + float(a))


@dataclass
class TransformationTest:
    """Force difference of a finite parameter transformation along frames.

    times : frame times (0 for a single tissue) ; relative : (n_frames,) max_i |F'_i - F_i|
    over max(max_i |F_i|, force scale) ; rms_relative : rms_i |dF_i| / force scale ;
    per_vertex : (n_frames, Nv) |dF_i| ; bulk_relative / border_relative : the max over
    bulk / border vertices (same normalisation; border is empty for a periodic tissue) ;
    exact : every frame below ``tol``.
    """

    times: np.ndarray
    relative: np.ndarray
    rms_relative: np.ndarray
    per_vertex: list
    bulk_relative: np.ndarray
    border_relative: np.ndarray
    tol: float

    @property
    def exact(self) -> bool:
        return bool(np.all(self.relative < self.tol))

    @property
    def max_relative(self) -> float:
        return float(np.max(self.relative))

    def summary(self) -> dict:
        return {"exact": self.exact, "tol": self.tol, "max_relative": self.max_relative,
                "max_bulk_relative": float(np.max(self.bulk_relative)),
                "max_border_relative": float(np.max(self.border_relative)),
                "max_rms_relative": float(np.max(self.rms_relative)), "n_frames": int(self.relative.size)}


def force_difference(t: Tissue, transform, *, constrained: bool = True):
    """(F(transform(t)) - F(t), F(t)), both (Nv, 2), with the engine's force field."""
    from ..physics.energy import forces

    f0 = forces(t, constrained=constrained)
    t2 = transform(t)
    if not isinstance(t2, Tissue) or t2.n_vertices != t.n_vertices:
        raise ValueError("transform must return a Tissue with the same vertices")
    return forces(t2, constrained=constrained) - f0, f0


def finite_transformation_test(source, transform, *, tol: float = 1e-12, constrained: bool = True) -> TransformationTest:
    """Apply ``transform`` (Tissue -> Tissue with other parameters) on every frame of
    ``source`` (a Tissue, a Trajectory or a sequence of Tissues) and measure the force
    difference: round-off (below ``tol``) on every frame for an exact symmetry.

    Using the frames of one run is enough: if the forces agree on the original trajectory
    the transformed run follows the same trajectory (same ODE right-hand side on it).
    """
    frames = _frames(source)
    times = np.asarray(getattr(source, "times", np.zeros(len(frames))), dtype=np.float64)
    rel, rms, per, bulk, border = [], [], [], [], []
    for fr in frames:
        df, f0 = force_difference(fr, transform, constrained=constrained)
        mag = np.hypot(df[:, 0], df[:, 1])
        scale_f = force_scale(fr)
        denom = max(float(np.max(np.hypot(f0[:, 0], f0[:, 1]))), scale_f)
        rel.append(float(mag.max()) / denom)
        rms.append(float(np.sqrt(np.mean(mag ** 2))) / scale_f)
        per.append(mag)
        is_border = np.zeros(fr.n_vertices, dtype=bool)
        is_border[fr.topology.border_vertices] = True
        bulk.append(float(mag[~is_border].max()) / denom if np.any(~is_border) else 0.0)
        border.append(float(mag[is_border].max()) / denom if np.any(is_border) else 0.0)
    return TransformationTest(times, np.array(rel), np.array(rms), per, np.array(bulk), np.array(border), tol)


def relative_force_change(t: Tissue, transform) -> float:
    """rms_i |F'_i - F_i| over the force scale <K_A><A><l> (paper, "Fixing the gauge
    pressure": the relative change of a uniform A0 shift ~ (a/<A>)(sigma_K/<K>))."""
    df, _ = force_difference(t, transform, constrained=False)
    return float(np.sqrt(np.mean(np.sum(df ** 2, axis=1)))) / force_scale(t)


def sigma_k_sweep(t: Tissue, sigmas, a: float, *, seed=0):
    """Relative force change of the uniform shift A0 -> A0 + a on ``t`` with
    ``K_Ac = <K> (1 + sigma xi_c)``, one fixed zero-mean unit-variance ``xi`` for all sigma.

    Returns (sigmas, changes, slope) where slope is the least-squares coefficient of
    ``change = slope * (a/<A>) * (sigma/<K>)`` (sigma here is already relative to <K>).
    """
    sigmas = np.asarray(sigmas, dtype=np.float64)
    rng = np.random.default_rng(seed)
    xi = rng.uniform(-1.0, 1.0, t.n_cells)
    xi = (xi - xi.mean()) / xi.std()
    k_mean = float(np.mean(t.K_A))
    if np.any(1 + sigmas.max() * xi.min() <= 0) or np.any(1 + sigmas.max() * xi.max() <= 0):
        raise ValueError(f"sigma up to {sigmas.max():g} makes some K_A <= 0; use smaller sigmas")
    changes = np.array([relative_force_change(t.replace(K_A=k_mean * (1 + s * xi)), lambda u: shift_A0(u, a))
                        for s in sigmas])
    x = (a / float(np.mean(t.areas()))) * sigmas
    slope = float(np.dot(x, changes) / np.dot(x, x)) if np.dot(x, x) > 0 else float("nan")
    return sigmas, changes, slope


# -- finite tissues ------------------------------------------------------------------------------

def line_tension_compensation(t: Tissue, dP: float) -> dict:
    """Least-squares search for border line-tension changes dT_ext that cancel the force
    difference of the gauge transformation by dP on a free tissue (paper eq.
    ForceDifferenceOpenTissue_tensionBorder).

    2(N_b - 1) independent equations for N_b unknowns: generally over-determined, so the
    residual stays non-zero.  Returns dict with ``dT`` (Nb,), ``residual`` and
    ``uncompensated`` (rms force difference with and without dT), their ratio
    ``relative_residual``, ``n_equations``, ``n_unknowns`` and ``rank``.
    """
    from ..physics import gauge

    if t.border not in ("free",):
        raise ValueError(f"line tension compensation is for free borders, got border={t.border!r}")
    df, _ = force_difference(t, lambda u: gauge.transform(u, dP), constrained=False)
    JT = line_tension_jacobian(t)
    b = t.topology.border_vertices
    rows = np.sort(np.concatenate([2 * b, 2 * b + 1]))
    A = JT[rows]
    rhs = -df.ravel()[rows]
    dT, *_ = np.linalg.lstsq(A, rhs, rcond=None)
    res = A @ dT - rhs
    unc = float(np.sqrt(np.mean(rhs ** 2)))
    r = float(np.sqrt(np.mean(res ** 2)))
    return {"dT": dT, "residual": r, "uncompensated": unc, "relative_residual": r / unc if unc > 0 else 0.0,
            "n_equations": int(rows.size), "n_unknowns": int(A.shape[1]), "rank": int(np.linalg.matrix_rank(A))}


def loss_along(t: Tissue, move, values, *, t_end: float, n_frames: int = 5, rtol: float = 1e-8, t1: bool = False):
    """Trajectory-matching loss along a one-parameter family of parameter moves.

    Data: the run of ``t`` itself; model: the run of ``move(t, s)`` for each ``s`` in
    ``values``.  Loss: mean over frames and vertices of ``|r_s - r_data|^2 / <A>`` (a fit's
    sum of squares).  Along an exact symmetry it is zero; along a partial one (a free
    border) it is a shallow bowl with its minimum at ``s = 0``.
    """
    from ..dynamics.integrate import integrate

    save_at = np.linspace(0.0, t_end, n_frames + 1)
    ref = integrate(t, t_end, rtol=rtol, save_at=save_at, t1=t1)
    a = abs(float(np.mean(t.areas())))
    out = []
    for s in values:
        run = integrate(move(t, float(s)), t_end, rtol=rtol, save_at=save_at, t1=t1)
        out.append(float(np.mean(np.sum((run.vertices - ref.vertices) ** 2, axis=2))) / a)
    return np.array(out)


def compare_runs(t: Tissue, transform, t_end: float, **integrate_options) -> float:
    """max over saved frames and vertices of |r'(t) - r(t)| / sqrt(<A>) between the runs of
    ``t`` and ``transform(t)`` (the finite-transformation test by re-running)."""
    from ..dynamics.integrate import integrate

    r1 = integrate(t, t_end, **integrate_options)
    r2 = integrate(transform(t), t_end, **integrate_options)
    if r1.vertices.shape != r2.vertices.shape:
        raise ValueError("the two runs saved different numbers of frames")
    return float(np.max(np.abs(r1.vertices - r2.vertices))) / np.sqrt(abs(float(np.mean(t.areas()))))
