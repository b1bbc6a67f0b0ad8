"""Layer 6: the rigidity transition of disordered homogeneous tissues, in a chosen gauge.

Paper, section "Fixing the gauge pressure": with ``A0 = A_total/Nc`` the transition of the
energy-minimised disordered tissue sits at ``p0* = L0/sqrt(A0) ~ 3.81``; choosing
``A0 = A_total/(4 Nc)`` changes nothing in the dynamics (a uniform shift of A0 with uniform
K_A is the gauge symmetry) but moves the transition to ``p0* ~ 7.62``, while the geometric
shape index ``q = <L_c/sqrt(A_c)>`` (gauge invariant) stays put.

Each point of a scan: a periodic Voronoi tissue (Lloyd-smoothed), ``K_A = K_L = 1``,
``A0 = a0_factor * A_total/Nc``, ``L0 = p0 sqrt(A0)``, relaxed with FIRE and T1s.  Measured:
``q``; the residual energy per cell in the zero-average-pressure gauge (the energy itself
is gauge dependent, by a constant in a periodic box; the ZPG energy is not); optionally the
shear modulus from finite area-preserving pure shears of the box (+-s) followed by
relaxation without T1s.

Gauge-independent relaxation: every relaxation here runs on the tissue's representative in
the zero-average-pressure gauge (:func:`gauge_invariant_representative`: the same forces,
and, for uniform ``K_A`` and ``A0``, target areas that do not depend on the gauge at all),
then gives the result its own target areas back.  FIRE's stopping and acceptance read the
energy (and its round-off), which a gauge shifts by a constant; on the representative they
read the same numbers in every gauge, so the two gauges' scans relax the same tissues step
for step and ``p0*`` of the quarter gauge is 2 x ``p0*`` to round-off.

Locating p0*: the default estimator is the shear modulus (:func:`shear_transition_point`,
``RigidityScan.p0_star``): the linear response of the relaxed network, which vanishes in
the fluid.  The residual-energy estimator is kept beside it (``p0_star_energy``): in the
solid the cells cannot reach their target perimeter, the residual
energy per cell is ``~ K_L/2 <A> (q* - p0 sqrt(A0/<A>))^2``, so ``sqrt(2 e / (K_L <A>))`` is
linear in p0 and vanishes at the transition; :func:`transition_point` fits that line over
the solid points and returns its root.  It is biased when a frustrated cell leaves residual
energy in the fluid phase (then a fluid point looks solid), which the shear modulus does
not see.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..errors import InputError, deprecated_alias

A0_GAUGES = {"A_total/Nc": 1.0, "A_total/(4 Nc)": 0.25}


@dataclass
class RigidityScan:
    """Result of :func:`scan` (arrays over the scanned p0 values).

    p0 : target shape index L0/sqrt(A0) in this gauge ; q : geometric shape index ;
    energy : residual energy per cell in the ZPG ; shear_modulus : or None ; converged :
    relaxations reached max |F| < 10 ftol (see :func:`relax_robust`) ; t1_thresholds : the
    T1 threshold used ; a0_factor : A0 = a0_factor * A_total/Nc ; p0_star : the transition,
    from the shear modulus when it was measured (the default estimator), else from the
    residual energy ; p0_star_energy : from the residual energy ; p0_star_shear : from the
    shear modulus ; estimator : which one p0_star is ; max_force : after relaxing.
    """

    p0: np.ndarray
    q: np.ndarray
    energy: np.ndarray
    shear_modulus: np.ndarray | None
    converged: np.ndarray
    t1_thresholds: np.ndarray
    a0_factor: float
    p0_star: float
    n_cells: int
    seed: int
    p0_star_shear: float = float("nan")
    max_force: np.ndarray | None = None
    p0_star_energy: float = float("nan")
    estimator: str = "energy"

    def summary(self) -> dict:
        g = None if self.shear_modulus is None else [float(x) for x in self.shear_modulus]
        return {"a0_factor": self.a0_factor, "p0_star": self.p0_star, "estimator": self.estimator,
                "p0_star_shear": self.p0_star_shear, "p0_star_energy": self.p0_star_energy,
                "n_cells": self.n_cells, "seed": self.seed,
                "p0": [float(x) for x in self.p0], "q": [float(x) for x in self.q],
                "energy_per_cell_zpg": [float(x) for x in self.energy], "shear_modulus": g,
                "converged": [bool(x) for x in self.converged],
                "t1_threshold": [float(x) for x in self.t1_thresholds],
                "max_force": None if self.max_force is None else [float(x) for x in self.max_force]}


def homogeneous_tissue(p0: float, *, n_cells: int = 48, seed: int = 0, a0_factor: float = 1.0, lloyd: int = 2):
    """Periodic Voronoi tissue of unit mean area, K_A = K_L = 1, A0 = a0_factor, L0 = p0 sqrt(A0)."""
    from ..tissue import generate

    if not (math.isfinite(p0) and p0 > 0):
        raise InputError(f"p0 must be finite and > 0, got {p0}")
    if not (math.isfinite(a0_factor) and a0_factor > 0):
        raise InputError(f"a0_factor must be finite and > 0, got {a0_factor}")
    t = generate.periodic_voronoi(n_cells, seed=seed, lloyd=lloyd, mean_area=1.0)
    a0 = a0_factor * float(np.mean(t.areas()))
    return t.replace(K_A=1.0, A0=a0, K_L=1.0, L0=p0 * math.sqrt(a0))


def gauge_invariant_representative(t):
    """The tissue with its target areas moved along the gauge orbit to the ZPG,
    ``A0c -> A0c + (<K_A A> - <K_A A0>)/K_Ac``: the same forces (periodic, fixed or driven
    borders), an energy that does not depend on the gauge.  For uniform ``K_A`` and ``A0``
    the new targets are computed as ``<K_A A>/K_A`` directly, which does not involve the old
    ``A0`` at all: the representatives of two gauges are then identical to the bit."""
    from ..physics.gauge import require_symmetry

    require_symmetry(t, "a gauge-independent relaxation")
    K, A0, A = t.K_A, t.A0, t.areas()
    if np.ptp(K) == 0 and np.ptp(A0) == 0:
        a0 = np.full_like(A0, float(np.mean(K * A)) / K[0])
    else:
        a0 = A0 + (float(np.mean(K * A)) - float(np.mean(K * A0))) / K
    return t.replace(A0=a0)


def relax_robust(t, *, ftol: float = 1e-7, thresholds=(0.1, 0.15, 0.2), max_iter: int = 30_000, t1: bool = True,
                 accept: float = 10.0):
    """FIRE relaxation, retried with larger T1 thresholds (in units of sqrt(<A>)) when it
    stalls (a cell pinched before its short edge is due for a T1).

    Returns (RelaxResult, threshold used, ok).  ``ok`` is True when max |F| < ``accept *
    ftol``: FIRE also stops when the energy no longer decreases at round-off, and the
    round-off of E grows with the gauge constant that a uniform A0 shift adds to E (e.g.
    A0 = A_total/(4 Nc)), so it may stop just above ftol in one gauge and not in another;
    the forces, which do not see the gauge, decide.  The last attempt is returned when none
    is ok.

    Every attempt relaxes :func:`gauge_invariant_representative` of ``t`` (FIRE's own
    decisions read the energy, whose round-off a gauge changes), so the relaxation, its
    T1s, the convergence and the threshold chosen are the same in every gauge; the
    returned tissue has ``t``'s target areas back (the energies of the result are those of
    the ZPG representative).
    """
    import dataclasses

    from ..dynamics.relax import relax

    rep = gauge_invariant_representative(t)
    ell = math.sqrt(float(np.mean(t.areas())))
    res = None
    for thr in thresholds if t1 else thresholds[:1]:
        res = relax(rep, ftol=ftol, max_iter=max_iter, t1=t1, t1_threshold=thr * ell, warn=False)
        ok = res.max_force < accept * ftol
        if ok or thr == (thresholds if t1 else thresholds[:1])[-1]:
            break
    res = dataclasses.replace(res, tissue=res.tissue.replace(A0=t.A0))
    return res, thr, bool(ok)


def pure_shear(t, strain: float):
    """Affine area-preserving pure shear x -> e^s x, y -> e^-s y of a periodic tissue and its box."""
    if not t.periodic:
        raise InputError("pure_shear needs a periodic tissue (the box is deformed with it)")
    m = np.exp([strain, -strain])
    return t.replace(vertices=t.vertices * m, box=t.box * m)


class FiniteStrainModulus(NamedTuple):
    """A shear modulus from finite strains, and whether its relaxations converged."""

    G: float
    converged: bool


def finite_strain_shear_modulus(t, *, strain: float = 0.01, ftol: float = 1e-7) -> FiniteStrainModulus:
    """G = (E(s) + E(-s) - 2 E(0)) / (4 s^2 A_total) from finite pure shears +-s, each
    relaxed without T1s (the linear response of the network; T1s would let it flow
    plastically).  ``t`` must be relaxed.  Energies in the ZPG; the shear preserves the total
    area, so the result is the same in every gauge.  Returns ``(G, converged)``.

    The linear-response modulus of the same pure shear, from the Hessian without finite
    strains, is :func:`vmenv.hessian.shear_modulus` with ``shear="pure"`` (a float); its
    default, a simple shear, probes another component of the elastic tensor, which differs
    in an anisotropic (small disordered) tissue."""
    from ..physics.energy import energy

    if not 0 < abs(strain) < 0.2:
        raise InputError(f"strain must be small and non-zero, got {strain}")
    # energies of the gauge-invariant representative (the ZPG energy, the same in every gauge
    # to the bit for uniform K_A and A0); a pure shear keeps every area sum, so its ZPG is t's
    e0 = energy(gauge_invariant_representative(t))
    e = []
    ok = True
    for s in (strain, -strain):
        res, _, converged = relax_robust(pure_shear(t, s), ftol=ftol, t1=False)
        e.append(energy(gauge_invariant_representative(res.tissue)))
        ok &= converged
    area = float(np.prod(t.box))
    return FiniteStrainModulus(float((e[0] + e[1] - 2 * e0) / (4 * strain ** 2 * area)), bool(ok))


# the old name clashed with vmenv.hessian.shear_modulus, which returns a float
shear_modulus = deprecated_alias(finite_strain_shear_modulus, "vmenv.rigidity.shear_modulus",
                                 "vmenv.rigidity.finite_strain_shear_modulus")


def transition_point(p0, energy, converged=None, *, K_L: float = 1.0, mean_area: float = 1.0,
                     solid_floor: float = 1e-7) -> float:
    """p0* from the root of the line through ``sqrt(2 e / (K_L <A>))`` against p0 over the
    solid points (energy per cell above ``solid_floor``); NaN when fewer than two."""
    p0 = np.asarray(p0, dtype=np.float64)
    e = np.asarray(energy, dtype=np.float64)
    ok = np.isfinite(e) & (e > solid_floor)
    if converged is not None:
        ok &= np.asarray(converged, dtype=bool)
    # only the solid branch: points below the first fluid point
    fluid = np.flatnonzero(np.isfinite(e) & (e <= solid_floor) & (True if converged is None else np.asarray(converged)))
    if fluid.size:
        ok &= p0 < p0[fluid].min()
    if ok.sum() < 2:
        return float("nan")
    y = np.sqrt(2 * e[ok] / (K_L * mean_area))
    slope, intercept = np.polyfit(p0[ok], y, 1)
    if slope >= 0:
        return float("nan")
    return float(-intercept / slope)


def shear_transition_point(p0, G, converged=None, *, floor: float = 1e-6) -> float:
    """p0* where a straight line through the solid points (G > floor) of G(p0) vanishes."""
    p0 = np.asarray(p0, dtype=np.float64)
    G = np.asarray(G, dtype=np.float64)
    ok = np.isfinite(G) & (G > floor)
    if converged is not None:
        ok &= np.asarray(converged, dtype=bool)
    if ok.sum() < 2:
        return float("nan")
    slope, intercept = np.polyfit(p0[ok], G[ok], 1)
    return float(-intercept / slope) if slope < 0 else float("nan")


def scan(p0_values, *, n_cells: int = 48, seed: int = 0, a0_factor: float = 1.0, lloyd: int = 2,
         shear: bool = True, strain: float = 0.01, ftol: float = 1e-7, progress: bool = False) -> RigidityScan:
    """Relax one disordered homogeneous tissue (same seed) at every p0 and measure q, the
    ZPG residual energy per cell and optionally the shear modulus.

    a0_factor : the gauge, A0 = a0_factor * A_total/Nc (1: the usual one; 0.25: the
        paper's A_total/(4 Nc), where the transition moves to 2 x 3.81).
    """
    from ..physics.observables import shape_index, zpg_energy

    p0_values = np.asarray(p0_values, dtype=np.float64)
    if p0_values.ndim != 1 or p0_values.size == 0:
        raise InputError("p0_values must be a non-empty 1D sequence")
    n = p0_values.size
    q = np.empty(n)
    e = np.empty(n)
    g = np.full(n, np.nan) if shear else None
    conv = np.zeros(n, dtype=bool)
    thr = np.empty(n)
    fmax = np.empty(n)
    it = range(n)
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(it, desc=f"rigidity scan (A0 = {a0_factor:g} A_total/Nc)")
    for k in it:
        t = homogeneous_tissue(p0_values[k], n_cells=n_cells, seed=seed, a0_factor=a0_factor, lloyd=lloyd)
        res, thr[k], conv[k] = relax_robust(t, ftol=ftol)
        fmax[k] = res.max_force
        q[k] = shape_index(res.tissue)
        e[k] = zpg_energy(res.tissue) / n_cells
        if shear:
            g[k], ok = finite_strain_shear_modulus(res.tissue, strain=strain, ftol=ftol)
            conv[k] &= ok
    p_star_e = transition_point(p0_values, e, conv, mean_area=1.0)
    p_star_g = shear_transition_point(p0_values, g, conv) if shear else float("nan")
    # the shear modulus is the default estimator where it was measured (it does not see the
    # residual energy a frustrated cell leaves in the fluid phase); the energy one beside it
    use_shear = shear and math.isfinite(p_star_g)
    return RigidityScan(p0_values, q, e, g, conv, thr, float(a0_factor), p_star_g if use_shear else p_star_e,
                        int(n_cells), int(seed), p_star_g, fmax, p_star_e, "shear" if use_shear else "energy")


def scan_both_gauges(p0_values, **options) -> dict:
    """:func:`scan` in the gauge A0 = A_total/Nc at ``p0_values`` and in A0 = A_total/(4 Nc)
    at ``2 * p0_values`` (the same target perimeters L0).  Returns {gauge label: RigidityScan}."""
    p0_values = np.asarray(p0_values, dtype=np.float64)
    return {label: scan(p0_values / math.sqrt(f), a0_factor=f, **options) for label, f in A0_GAUGES.items()}
