"""Parameterisations of the area terms (K_A, A0) and explicit, proper priors.

The gauge symmetry ``A0c -> A0c + dP/K_Ac`` (paper eq. vm_simetryHeterogeneous) leaves the
dynamics unchanged.  Written in ``B_c = K_Ac A0c`` it is a common shift ``B -> B + dP``, so
in the coordinates ``(log K_A, B)`` the orbit is a straight line.  Three parameterisations:

=============  ==========================================  ===================================
class          coordinates (per group g)                    gauge orbit
=============  ==========================================  ===================================
RawParams      ``K_A_g, A0_g``                              curve ``A0_g + dP / K_A_g``
LogKB          ``logK_g, B_g``                              straight line ``B_g + dP``
GaugeFixed     ``logK_g, dB_g`` (g >= 1, ``dB_g = B_g-B_0``)  none: ``P_g`` fixed (or ZPG)
=============  ==========================================  ===================================

A *group* is a set of cells sharing parameters: a cell type (``groups = cell_types``) or a
single cell (``groups = arange(Nc)``).  ``P_g = <K_Ac A0c>`` over cells is
``sum_g f_g B_g`` with ``f_g`` the fraction of cells in group ``g``.

Priors are products of proper 1-D distributions stated in one coordinate system
(``"native"`` = the parameterisation's own, ``"raw"`` = ``(K_A_g, A0_g)``, ``"logkb"`` =
``(logK_g, B_g)`` or ``"logk_a0"`` = ``(logK_g, A0_g)``, the modeller's common "log-normal
stiffness, uniform target area"); the density in the sampling coordinates carries the
Jacobian (:meth:`Parameterisation.log_jacobian`, derived there).  In short, with
``u = log K``: raw <-> logkb has determinant exactly 1, every map to ``logk_a0`` has
``log|det| = -sum_g u_g`` (``dA0/dB = 1/K``), and a gauge-fixed slice inherits these
(the gauge condition is imposed along the orbit, whose coordinate ``P_g`` enters ``B``
linearly).

A run without gauge fixing samples along the orbit, where the likelihood is exactly flat:
its posterior is proper only if the prior is bounded along the orbit.  :class:`Prior`
refuses improper components (:class:`Flat`) with an error that says so.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from vmenv.errors import InputError

__all__ = [
    "Uniform", "Normal", "Flat", "Prior", "RawParams", "LogKB", "GaugeFixed",
    "group_fractions", "check_groups", "COORDS",
]

COORDS = ("native", "raw", "logkb", "logk_a0")


# --------------------------------------------------------------------------------------
# 1-D distributions
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Uniform:
    """Uniform on ``[lo, hi]`` (proper, bounded)."""

    lo: float
    hi: float
    proper = True

    def __post_init__(self):
        if not (math.isfinite(self.lo) and math.isfinite(self.hi) and self.hi > self.lo):
            raise InputError(f"Uniform needs finite lo < hi, got lo={self.lo}, hi={self.hi}")

    def logpdf(self, x):
        x = np.asarray(x, dtype=float)
        inside = (x >= self.lo) & (x <= self.hi)
        return np.where(inside, -math.log(self.hi - self.lo), -np.inf)

    def sample(self, rng, size=None):
        return rng.uniform(self.lo, self.hi, size)

    def cdf(self, x):
        return np.clip((np.asarray(x, dtype=float) - self.lo) / (self.hi - self.lo), 0.0, 1.0)

    @property
    def bounds(self):
        return (self.lo, self.hi)

    @property
    def sd(self):
        return (self.hi - self.lo) / math.sqrt(12.0)


@dataclass(frozen=True)
class Normal:
    """Normal ``N(mu, sigma^2)`` (proper, unbounded)."""

    mu: float
    sigma: float
    proper = True

    def __post_init__(self):
        if not (math.isfinite(self.mu) and math.isfinite(self.sigma) and self.sigma > 0):
            raise InputError(f"Normal needs finite mu and sigma > 0, got mu={self.mu}, sigma={self.sigma}")

    def logpdf(self, x):
        z = (np.asarray(x, dtype=float) - self.mu) / self.sigma
        return -0.5 * z * z - math.log(self.sigma * math.sqrt(2.0 * math.pi))

    def sample(self, rng, size=None):
        return rng.normal(self.mu, self.sigma, size)

    @property
    def bounds(self):
        return (-math.inf, math.inf)

    @property
    def sd(self):
        return self.sigma


@dataclass(frozen=True)
class Flat:
    """The improper flat density on the real line.  Only here so that asking for it gives
    a clear error: every prior of this package must be proper."""

    proper = False

    def logpdf(self, x):
        return np.zeros_like(np.asarray(x, dtype=float))

    @property
    def bounds(self):
        return (-math.inf, math.inf)


# --------------------------------------------------------------------------------------
# groups
# --------------------------------------------------------------------------------------


def check_groups(groups, n_cells=None):
    """Validate a cell -> group map: integers 0..G-1, every group used at least once."""
    g = np.asarray(groups)
    if g.ndim != 1 or g.size == 0 or not np.issubdtype(g.dtype, np.integer):
        raise InputError(f"groups must be a 1-D integer array (one group per cell), got shape {g.shape} dtype {g.dtype}")
    if n_cells is not None and g.size != n_cells:
        raise InputError(f"groups has {g.size} entries but the tissue has {n_cells} cells")
    n = int(g.max()) + 1
    if g.min() < 0 or np.any(np.bincount(g, minlength=n) == 0):
        raise InputError(f"groups must use every label 0..{n - 1} at least once, got labels {np.unique(g).tolist()}")
    return g.astype(np.int64)


def group_fractions(groups):
    """Fraction of cells in each group, ``f_g`` (so ``P_g = sum_g f_g B_g``)."""
    g = check_groups(groups)
    return np.bincount(g) / g.size


# --------------------------------------------------------------------------------------
# parameterisations
# --------------------------------------------------------------------------------------


class Parameterisation:
    """Base class: a map ``theta -> (K_A_g, A0_g)`` per group.

    Subclasses define ``names``, :meth:`to_logkb` and :meth:`from_logkb`.  All methods take
    a single parameter vector (shape ``(ndim,)``); the ``*_many`` helpers map arrays of
    samples ``(..., ndim)``.
    """

    kind = "base"
    gauge_fixed = False

    def __init__(self, groups):
        self.groups = check_groups(groups)
        self.n_groups = int(self.groups.max()) + 1
        self.fractions = np.bincount(self.groups) / self.groups.size

    # -- to implement -------------------------------------------------------------------
    names: list

    def to_logkb(self, theta):
        raise NotImplementedError

    def from_logkb(self, u, B):
        raise NotImplementedError

    # -- shared -------------------------------------------------------------------------
    @property
    def ndim(self):
        return len(self.names)

    def check_theta(self, theta):
        th = np.asarray(theta, dtype=float)
        if th.shape != (self.ndim,):
            raise InputError(f"theta must have shape ({self.ndim},) for parameters {self.names}, got {th.shape}")
        return th

    def in_domain(self, theta):
        """Can theta be mapped to the engine's parameters (finite, ``K_A > 0``)?  Outside
        it the posterior is -inf (outside the support), never an exception."""
        th = np.asarray(theta, dtype=float)
        if th.shape != (self.ndim,) or not np.all(np.isfinite(th)):
            return False
        with np.errstate(all="ignore"):
            u, B = self.to_logkb(th)
            K = np.exp(u)
        return bool(np.all(np.isfinite(u)) and np.all(np.isfinite(B)) and np.all(K > 0) and np.all(np.isfinite(K)))

    def to_raw(self, theta):
        """``(K_A_g, A0_g)`` per group."""
        u, B = self.to_logkb(theta)
        K = np.exp(u)
        return K, B / K

    def cell_parameters(self, theta):
        """``(K_A, A0)`` per cell, the arrays the engine takes."""
        K, A0 = self.to_raw(theta)
        return K[self.groups], A0[self.groups]

    def from_raw(self, K, A0):
        K = np.asarray(K, dtype=float)
        return self.from_logkb(np.log(K), K * np.asarray(A0, dtype=float))

    def gauge_pressure(self, theta):
        """``P_g = <K_Ac A0c> = sum_g f_g B_g``."""
        _, B = self.to_logkb(theta)
        return float(self.fractions @ B)

    def identifiable(self, theta):
        """The gauge-invariant content of theta: ``(logK_g, dB_g = B_g - B_0 for g >= 1)``."""
        u, B = self.to_logkb(theta)
        return np.concatenate([u, B[1:] - B[0]])

    @property
    def identifiable_names(self):
        return [f"logK_{g}" for g in range(self.n_groups)] + [f"dB_{g}" for g in range(1, self.n_groups)]

    def many(self, fn, samples):
        """Apply a per-theta method over samples ``(..., ndim)``; returns ``(..., k)``."""
        s = np.asarray(samples, dtype=float)
        flat = s.reshape(-1, s.shape[-1])
        out = np.array([np.atleast_1d(fn(th)) for th in flat])
        return out.reshape(s.shape[:-1] + out.shape[1:])

    def log_jacobian(self, theta, coords):
        """``log |det d x / d theta|`` for a prior density stated in ``coords``, so that
        ``p_theta(theta) = p_x(x(theta)) |det dx/dtheta|``.

        Derivation (per group ``g``, ``u = log K``, ``B = K A0``; the maps are block
        triangular, so each determinant is a product over groups):

        * theta -> "native": the identity, 0.
        * RawParams ``(K, A0)`` -> "logkb" ``(u, B)``: ``du/dK = 1/K``, ``dB/dA0 = K``,
          ``du/dA0 = 0``: determinant ``(1/K) K = 1``, log 0.  LogKB -> "raw": the
          inverse, also 1.
        * any -> "logk_a0" ``(u, A0 = B e^{-u})``: from ``(u, B)``, ``dA0/dB = e^{-u}``,
          ``du/dB = 0``: ``log|det| = -sum_g u_g``; RawParams -> logk_a0 directly:
          ``du/dK = 1/K``, ``dA0/dA0 = 1``: the same ``-sum_g log K_g``.
        * GaugeFixed ``theta = (u, c)`` (``c_g = dB_g``, g >= 1) has one coordinate fewer
          than x: a 2G-dimensional prior is read as its conditional on the gauge
          condition, with the gauge orbit as the transverse direction (the only
          physically meaningful one: the data cannot see along it).  Complete theta with
          ``s``, the position along the orbit, ``B = B*(u, c) + s (1,..,1)``, where
          ``B*_g = P*(u) - f.c + c_g`` and ``P*(u)`` is the fixed gauge pressure (a
          constant, or ``<K_Ac A_c>`` in the ZPG).  Then ``dB/du = dP*/du (1,..,1)`` is
          parallel to ``dB/ds`` and drops out of the determinant; ``(c, s) -> B`` is linear
          with determinant ``+-1``.  So ``(u, c, s) -> (u, B)`` has ``|det| = 1`` even in
          the ZPG, where ``B_0`` depends on ``exp(u)``; the conditional density at ``s = 0``
          is ``p_x(x(theta))`` times the Jacobian of ``(u, B) -> x`` above (0 for raw and
          logkb, ``-sum u`` for logk_a0).  (The surface measure of the slice in the
          Euclidean metric of x would add ``1/2 log det(J^T J)``, which depends on
          ``exp(u)`` in the ZPG, but it conditions on the distance to the slice in mixed
          units of log K and B, not on the gauge, and it is not what a re-gauged run
          without gauge fixing gives.)

        Tests check each by sampling a known density through the transform.
        """
        if coords not in COORDS:
            raise InputError(f"coords must be one of {COORDS}, got {coords!r}")
        if coords in ("native", "raw", "logkb"):
            return 0.0
        u, _ = self.to_logkb(theta)
        return float(-np.sum(u))

    def coords_of(self, theta, coords):
        """theta expressed in ``coords`` (for evaluating a prior stated there)."""
        if coords == "native":
            return np.asarray(theta, dtype=float)
        u, B = self.to_logkb(theta)
        if coords == "logkb":
            return np.concatenate([u, B])
        if coords == "raw":
            K = np.exp(u)
            return np.concatenate([K, B / K])
        if coords == "logk_a0":
            return np.concatenate([u, B * np.exp(-u)])
        raise InputError(f"coords must be one of {COORDS}, got {coords!r}")

    def check_tissue(self, tissue, what=None):
        """Raise if this parameterisation cannot describe ``tissue``: gauge fixing needs the
        gauge symmetry (:func:`vmenv.gauge.require_symmetry`).  No-op for RawParams and LogKB,
        which are right on every tissue (on a free border their P_g is identifiable)."""
        if self.gauge_fixed:
            from vmenv.gauge import require_symmetry

            require_symmetry(tissue, what or f"{type(self).__name__}(gauge={self.gauge!r})")
        return self

    def orbit_tangent(self, theta):
        """Unit tangent of the gauge orbit at theta in these coordinates (None if fixed)."""
        return None

    def describe(self):
        return {"kind": self.kind, "names": list(self.names), "n_groups": self.n_groups,
                "fractions": self.fractions.tolist(), "gauge_fixed": self.gauge_fixed}


class RawParams(Parameterisation):
    """``theta = (K_A_0..K_A_{G-1}, A0_0..A0_{G-1})``."""

    kind = "raw"

    def __init__(self, groups):
        super().__init__(groups)
        self.names = [f"K_A_{g}" for g in range(self.n_groups)] + [f"A0_{g}" for g in range(self.n_groups)]

    def to_logkb(self, theta):
        th = self.check_theta(theta)
        G = self.n_groups
        K, A0 = th[:G], th[G:]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.log(K)
        return u, K * A0

    def from_logkb(self, u, B):
        K = np.exp(np.asarray(u, dtype=float))
        return np.concatenate([K, np.asarray(B, dtype=float) / K])

    def orbit_tangent(self, theta):
        th = self.check_theta(theta)
        G = self.n_groups
        d = np.concatenate([np.zeros(G), 1.0 / th[:G]])
        return d / np.linalg.norm(d)


class LogKB(Parameterisation):
    """``theta = (logK_0..logK_{G-1}, B_0..B_{G-1})`` with ``B_g = K_A_g A0_g``; the gauge
    orbit is the straight line ``B -> B + dP (1, ..., 1)``."""

    kind = "logkb"

    def __init__(self, groups):
        super().__init__(groups)
        self.names = [f"logK_{g}" for g in range(self.n_groups)] + [f"B_{g}" for g in range(self.n_groups)]

    def to_logkb(self, theta):
        th = self.check_theta(theta)
        G = self.n_groups
        return th[:G].copy(), th[G:].copy()

    def from_logkb(self, u, B):
        return np.concatenate([np.asarray(u, dtype=float), np.asarray(B, dtype=float)])

    def orbit_tangent(self, theta):
        G = self.n_groups
        d = np.concatenate([np.zeros(G), np.ones(G)])
        return d / np.linalg.norm(d)


def _as_gauge(gauge, P_fix):
    """The gauge in vmenv's one vocabulary; the old ``P_fix=`` keyword warns."""
    from vmenv.gauge import as_gauge

    if P_fix is not None and not (isinstance(gauge, str) and gauge == "fixed"):
        warnings.warn("P_fix= is deprecated; give the gauge pressure as gauge=P_g", DeprecationWarning, stacklevel=4)
        gauge = P_fix
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        new = as_gauge(gauge, P_fix=P_fix)
    if isinstance(gauge, str) and gauge == "fixed":
        warnings.warn("gauge='fixed' with P_fix is deprecated; give the gauge pressure as gauge=P_g",
                      DeprecationWarning, stacklevel=4)
    return new


class GaugeFixed(Parameterisation):
    """``theta = (logK_0..logK_{G-1}, dB_1..dB_{G-1})``, ``dB_g = B_g - B_0``, with the gauge
    fixed so the orbit is gone.

    Parameters
    ----------
    groups : (Nc,) int
    gauge : float or "zpg"
        The gauge, named as everywhere in vmenv (:func:`vmenv.gauge.as_gauge`): a number is
        the fixed gauge pressure ``P_g = <K_A A0>`` (paper eq. targetAreaFGP; default 0).
        "zpg": the zero-average-pressure gauge at the reference geometry, ``P_g = <K_Ac A_c>``
        with ``A_c = ref_areas`` (paper eq. timeDependentTargetArea at ``t = 0``).  The old
        spelling ``gauge="fixed", P_fix=...`` still works one release (DeprecationWarning).
    ref_areas : (Nc,) array
        Cell areas of the reference frame for ``gauge="zpg"``.
    tissue : vmenv.Tissue, optional
        The tissue these parameters will drive.  Checked: gauge fixing is only right where
        the gauge symmetry holds, so a free border (with or without line tension) or a
        sphere in the planar approximation raises
        :class:`vmenv.gauge.GaugeSymmetryBroken` (a ValueError) naming the reason; sample
        in :class:`RawParams` or :class:`LogKB` there, where ``P_g`` is identifiable.
        The forward models and :class:`calibration.likelihood.Posterior` make the same
        check, so leaving it out here does not skip it.
    """

    kind = "gauge_fixed"
    gauge_fixed = True

    def __init__(self, groups, *, gauge=0.0, P_fix=None, ref_areas=None, tissue=None):
        super().__init__(groups)
        gauge = _as_gauge(gauge, P_fix)
        if gauge == "raw":
            raise InputError("gauge must be 'zpg' or a gauge pressure P_g (a number), got 'raw'")
        self.gauge = gauge
        if tissue is not None:
            self.check_tissue(tissue)
            if ref_areas is None and gauge == "zpg":
                ref_areas = tissue.areas()
        if gauge == "zpg":
            if ref_areas is None:
                raise InputError("gauge='zpg' needs ref_areas (the cell areas of the reference frame)")
            a = np.asarray(ref_areas, dtype=float)
            if a.shape != self.groups.shape or not np.all(np.isfinite(a)):
                raise InputError(f"ref_areas must be {self.groups.size} finite areas, got shape {a.shape}")
            # <K_Ac A_c> = sum_g (sum of areas in g / Nc) K_g
            self._area_weights = np.bincount(self.groups, weights=a) / a.size
        self.names = [f"logK_{g}" for g in range(self.n_groups)] + [f"dB_{g}" for g in range(1, self.n_groups)]

    @property
    def P_g(self):
        """The fixed gauge pressure (0.0 in the ZPG, where it depends on the stiffnesses)."""
        return 0.0 if self.gauge == "zpg" else self.gauge

    @property
    def P_fix(self):
        """Deprecated name of :attr:`P_g`."""
        warnings.warn("GaugeFixed.P_fix is deprecated; use GaugeFixed.P_g", DeprecationWarning, stacklevel=2)
        return self.P_g

    def target_gauge_pressure(self, u):
        """The gauge pressure this parameterisation imposes, for stiffnesses exp(u)."""
        if self.gauge != "zpg":
            return self.gauge
        return float(self._area_weights @ np.exp(u))

    def to_logkb(self, theta):
        th = self.check_theta(theta)
        G = self.n_groups
        u = th[:G].copy()
        c = np.concatenate([[0.0], th[G:]])
        # sum_g f_g (B_0 + c_g) = P  =>  B_0 = P - f.c
        B0 = self.target_gauge_pressure(u) - self.fractions @ c
        return u, B0 + c

    def from_logkb(self, u, B):
        """Project onto the slice: the point of the same orbit in this gauge."""
        u = np.asarray(u, dtype=float)
        B = np.asarray(B, dtype=float)
        return np.concatenate([u, B[1:] - B[0]])

    def describe(self):
        d = super().describe()
        d.update(gauge=self.gauge, P_g=self.P_g)
        return d


# --------------------------------------------------------------------------------------
# priors
# --------------------------------------------------------------------------------------


class Prior:
    """A product of proper 1-D priors, stated in one coordinate system.

    Parameters
    ----------
    param : Parameterisation
        The sampling coordinates.
    components : sequence of distributions
        One per coordinate of ``coords`` (``len == param.ndim`` for "native", ``2 G`` for
        "raw"/"logkb"), in that system's order.
    coords : "native", "raw", "logkb" or "logk_a0"

    Raises
    ------
    ValueError
        Wrong number of components, or an improper component.  Improper priors on a target
        area or ``B`` of a parameterisation without gauge fixing are refused with a message
        naming the gauge orbit: the likelihood is exactly flat along it, so the posterior
        would be improper too.
    """

    def __init__(self, param: Parameterisation, components, coords="native"):
        if coords not in COORDS:
            raise InputError(f"coords must be one of {COORDS}, got {coords!r}")
        self.param = param
        self.coords = coords
        self.components = list(components)
        names = self.coordinate_names
        if len(self.components) != len(names):
            raise InputError(f"prior has {len(self.components)} components but coordinates {coords!r} "
                             f"have {len(names)}: {names}")
        for name, comp in zip(names, self.components):
            if not hasattr(comp, "logpdf"):
                raise InputError(f"prior component for {name} has no logpdf: {comp!r}")
            if not getattr(comp, "proper", False):
                along = name.startswith(("A0_", "B_")) and not param.gauge_fixed
                if along:
                    raise InputError(
                        f"prior for {name} is improper; without gauge fixing the likelihood is exactly flat "
                        "along the gauge orbit A0 -> A0 + dP/K_A (B -> B + dP), so an improper prior there "
                        "gives an improper posterior. Use a bounded prior (e.g. Uniform) on the target areas "
                        "or B, or sample in GaugeFixed coordinates.")
                raise InputError(f"prior for {name} is improper ({comp!r}); every prior must be proper")

    @property
    def coordinate_names(self):
        p = self.param
        G = p.n_groups
        if self.coords == "native":
            return list(p.names)
        if self.coords == "raw":
            return [f"K_A_{g}" for g in range(G)] + [f"A0_{g}" for g in range(G)]
        if self.coords == "logk_a0":
            return [f"logK_{g}" for g in range(G)] + [f"A0_{g}" for g in range(G)]
        return [f"logK_{g}" for g in range(G)] + [f"B_{g}" for g in range(G)]

    def logpdf(self, theta):
        """Log prior density in the sampling coordinates (Jacobian included)."""
        x = self.param.coords_of(theta, self.coords)
        if not np.all(np.isfinite(x)):
            return -np.inf
        lp = 0.0
        for comp, xi in zip(self.components, x):
            lp += float(comp.logpdf(xi))
            if lp == -np.inf:
                return -np.inf
        return lp + self.param.log_jacobian(theta, self.coords)

    def sample(self, rng, size):
        """Draws ``(size, ndim)`` in the sampling coordinates.

        Supported when the prior is stated in the native coordinates, or in raw / log-K-B
        coordinates of a parameterisation that is a bijection of them (not gauge fixed).
        """
        rng = np.random.default_rng(rng)
        cols = np.column_stack([c.sample(rng, size) for c in self.components])
        if self.coords == "native":
            return cols
        if self.param.gauge_fixed:
            raise InputError("cannot sample a prior stated in raw/logkb coordinates on a gauge-fixed slice; "
                             "state it in the native coordinates")
        G = self.param.n_groups
        if self.coords == "raw":
            return np.array([self.param.from_raw(r[:G], r[G:]) for r in cols])
        if self.coords == "logk_a0":
            return np.array([self.param.from_logkb(r[:G], np.exp(r[:G]) * r[G:]) for r in cols])
        return np.array([self.param.from_logkb(r[:G], r[G:]) for r in cols])

    def bounds(self):
        """(lo, hi) per coordinate of ``coords``."""
        return np.array([c.bounds for c in self.components], dtype=float)

    def at_bound_fraction(self, samples, rtol=0.01):
        """Fraction of samples within ``rtol`` of the prior width from a finite bound of any
        coordinate of ``coords`` (a sign that the posterior is the prior's box)."""
        s = np.asarray(samples, dtype=float).reshape(-1, self.param.ndim)
        x = np.array([self.param.coords_of(t, self.coords) for t in s])
        b = self.bounds()
        width = np.where(np.isfinite(b[:, 1] - b[:, 0]), b[:, 1] - b[:, 0], np.inf)
        near = (np.abs(x - b[:, 0]) < rtol * width) | (np.abs(b[:, 1] - x) < rtol * width)
        return float(np.mean(np.any(near, axis=1)))
