"""Layer 4: the gauge pressure and the symmetry A0c -> A0c + dP/K_Ac (paper, section
"Managing the degeneracy").

A gauge is named one way everywhere (``integrate``, these functions, the ``vmenv run`` scene,
calibration): ``"raw"`` (the target areas as given), ``"zpg"`` (the zero-average-pressure
gauge) or a number, the gauge pressure ``P_g`` of a fixed gauge (:func:`as_gauge` checks a
spelling and maps the deprecated ones: ``None`` / ``"none"`` for "raw", ``"fixed"`` with
``P_fix`` for a number).

``P_g = <K_Ac A0c>`` is invisible to the dynamics of periodic, fixed and driven tissues:
every function here changes target areas only along the gauge orbit, so positions,
areas, perimeters, forces and relative pressures are unchanged while ``P_c``, the stress
tensor and ``p0 = L0/sqrt(A0)`` shift.
"""

from __future__ import annotations

import warnings

import numpy as np

from .. import validate
from ..errors import InputError, PrecisionWarning
from ..geometry.base import zpg_target_areas
from ..tissue.tissue import Tissue

# the gauge-aware observables have one home, vmenv.observables: pressure, stress_tensor and
# tissue_stress take gauge="raw" | "zpg" | P_g there, and are re-exported here
from .observables import pressure, stress_tensor, tissue_stress  # noqa: F401


def as_gauge(gauge, *, P_fix=None, where="gauge", old_spellings=True):
    """The gauge ``"raw"``, ``"zpg"`` or a finite float P_g that ``gauge`` names.

    With ``old_spellings`` (where they were accepted: ``integrate``, the trajectory writer,
    calibration) the old spellings stay one release, with a DeprecationWarning: ``None`` and
    ``"none"`` for "raw", ``"fixed"`` (with ``P_fix``, default 0) for the number ``P_fix``.  A
    ValueError names ``where`` for anything else.
    """
    if old_spellings and (gauge is None or (isinstance(gauge, str) and gauge == "none")):
        warnings.warn(f"{where}={gauge!r} is deprecated; use {where}='raw'", DeprecationWarning, stacklevel=3)
        return "raw"
    if old_spellings and isinstance(gauge, str) and gauge == "fixed":
        warnings.warn(f"{where}='fixed' with P_fix is deprecated; give the gauge pressure itself, {where}=P_g",
                      DeprecationWarning, stacklevel=3)
        gauge = 0.0 if P_fix is None else P_fix
    if isinstance(gauge, str):
        if gauge in ("raw", "zpg"):
            return gauge
        raise InputError(f"{where} must be 'raw', 'zpg' or a gauge pressure P_g (a number), got {gauge!r}")
    if isinstance(gauge, bool) or not np.isscalar(gauge):
        raise InputError(f"{where} must be 'raw', 'zpg' or a gauge pressure P_g (a number), got {gauge!r}")
    P_g = float(gauge)
    if not np.isfinite(P_g):
        raise InputError(f"gauge pressure P_g must be finite, got {P_g}")
    return P_g


def gauge_pressure(t: Tissue) -> float:
    """P_g = <K_Ac A0c> (paper eq. gaugepressure)."""
    return float(np.mean(t.K_A * t.A0))


def transform(t: Tissue, dP: float | None = None, *, P0: float | None = None) -> Tissue:
    """The symmetry transformation A0c -> A0c + dP / K_Ac (eq. vm_simetryHeterogeneous): every
    pressure, and the gauge pressure, shifts by ``dP``.  (``P0=`` is the deprecated name of
    ``dP``.)"""
    if P0 is not None:
        if dP is not None:
            raise TypeError("transform() got both dP and its deprecated name P0")
        warnings.warn("transform(t, P0=...) is deprecated; the shift is called dP", DeprecationWarning, stacklevel=2)
        dP = P0
    if dP is None:
        raise TypeError("transform() missing the shift dP")
    dP = validate.finite("dP", dP, where="gauge.transform")
    a0 = t.A0 + dP / t.K_A
    _check_shift_precision(t, a0, dP)
    return t.replace(A0=a0)


# Target areas this many times the cell areas keep fewer than ~6 (warn: ~10) of float64's
# 16 digits in A - A0, hence in the pressures and forces.
_SHIFT_REFUSE, _SHIFT_WARN = 1e10, 1e6


def _check_shift_precision(t, a0, dP):
    """The shift keeps the forces only up to round-off of the new target areas, eps |A0'| K_A,
    against pressures of order K_A |A|: refuse a shift that would change the forces visibly
    (dP = 1e16 on unit cells changes them by O(1)), warn when it costs several digits."""
    scale = float(np.mean(np.abs(t.areas())))
    ratio = float(np.max(np.abs(a0))) / scale if scale > 0 else np.inf
    if ratio > _SHIFT_REFUSE:
        raise InputError(f"gauge.transform: dP = {dP:g} moves the target areas to {np.max(np.abs(a0)):.3g}, "
                         f"{ratio:.2g} times the cell areas: float64 would keep only ~{_digits(ratio):.0f} digits of "
                         "the pressures (the forces change through round-off); use a smaller shift")
    if ratio > _SHIFT_WARN:
        warnings.warn(f"gauge.transform: dP = {dP:g} makes the target areas {ratio:.2g} times the cell areas; "
                      f"the pressures and forces keep only ~{_digits(ratio):.0f} digits", PrecisionWarning,
                      stacklevel=3)


def _digits(ratio):
    return max(0.0, -np.log10(validate.EPS * ratio))


def regauge(t: Tissue, P_g: float) -> Tissue:
    """Move to the gauge with gauge pressure P_g (eq. guagePressure_transformation); this is
    also the fixed gauge of eq. targetAreaFGP with P_g^fix = P_g."""
    return transform(t, float(P_g) - gauge_pressure(t))


fixed = regauge


def zpg(t: Tissue) -> Tissue:
    """The zero-average-pressure gauge at this configuration: <P_c> = 0 (eq.
    timeDependentTargetArea applied once)."""
    return t.replace(A0=zpg_target_areas(t.K_A, t.A0, t.areas()))


def zpg_pressure(t: Tissue) -> float:
    """P_g of the zero-average-pressure gauge, <K_Ac A_c>."""
    return float(np.mean(t.K_A * t.areas()))


# -- gauge-aware stress ------------------------------------------------------------------------

def in_gauge(t: Tissue, gauge="raw") -> Tissue:
    """The tissue with its target areas moved to ``gauge``.

    Parameters
    ----------
    gauge : "raw", "zpg" or float
        "raw": the target areas as given; "zpg": the zero-average-pressure gauge at this
        configuration (:func:`zpg`); a number: the fixed gauge with that gauge pressure
        (:func:`regauge`).
    """
    gauge = as_gauge(gauge, old_spellings=False)
    if gauge == "raw":
        return t
    if gauge == "zpg":
        return zpg(t)
    return regauge(t, gauge)


def zpg_target_history(traj) -> np.ndarray:
    """Target areas of the ZPG at every saved frame of a fixed-target run, shape (n_saved, Nc).

    The symmetry does not change the dynamics, so a run with fixed targets can be moved to
    the ZPG afterwards (paper, after eq. timeDependentTargetArea); for a run made with
    ``gauge="zpg"`` this returns ``traj.A0``.
    """
    if traj.A0 is not None:
        return traj.A0.copy()
    out = np.empty((len(traj.times), traj.tissue.n_cells))
    for k in range(len(traj.times)):
        frame = traj.frame(k)
        out[k] = zpg_target_areas(frame.K_A, frame.A0, frame.areas())
    return out


class GaugeSymmetryBroken(InputError):
    """The tissue breaks the symmetry ``A0c -> A0c + dP/K_Ac``, so gauge fixing would change
    the dynamics (an InputError, so a ValueError: the request does not fit the tissue)."""


def symmetry_breaking(t) -> str | None:
    """Why the gauge symmetry does not hold for ``t``, or None where it is exact.

    Exact: periodic, fixed and driven borders (paper, section "Finite tissues": border
    vertices feel no model force), a sphere with Girard areas and gradient forces or with
    quasi-spherical pressure forces.  Broken: a free border, with or without an external
    line tension (the cells' areas at a border vertex do not sum to a constant; a change of
    line tension cannot compensate, 2 N_b - 3 independent equations for N_b tensions), and
    a sphere in the local planar approximation with gradient forces (by ~ (3 dP/2)(D/R)).
    """
    border = getattr(t, "border", None)
    if border == "free":
        lt = " with an external line tension" if getattr(t, "has_line_tension", False) else ""
        return (f"the tissue has a free border{lt}: the symmetry A0c -> A0c + dP/K_Ac holds at bulk vertices "
                "only, a change of P_g moves the border vertices (a line tension cannot compensate), so P_g is "
                "physical and identifiable there")
    if getattr(t, "area_method", None) == "planar" and getattr(t, "pressure_force", None) == "gradient":
        return ("the sphere uses the local planar approximation with gradient forces, which breaks the symmetry "
                "A0c -> A0c + dP/K_Ac by ~ (3 dP/2)(D/R); use area='girard' or pressure_force='quasi_spherical' "
                "for an exact symmetry")
    return None


def require_symmetry(t, what: str) -> None:
    """Raise :class:`GaugeSymmetryBroken` naming ``what`` and the alternative if ``t`` breaks
    the gauge symmetry (see :func:`symmetry_breaking`)."""
    why = symmetry_breaking(t)
    if why is not None:
        raise GaugeSymmetryBroken(
            f"{what} needs the gauge symmetry, but {why}. Gauge fixing would change the dynamics "
            "(a confident, wrong answer); use the raw target areas instead (gauge='raw' in vmenv; "
            "RawParams or LogKB coordinates in calibration, in which P_g is then identifiable).")
