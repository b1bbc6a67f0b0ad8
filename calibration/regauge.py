"""Map samples to a common gauge (paper eq. guagePressure_transformation).

Every sample ``(K_A_g, A0_g)`` is moved along its own orbit, ``A0_g -> A0_g +
(P' - P_g) / K_A_g``, to the gauge pressure ``P'``: a fixed value (``gauge=P'``, a number) or
the zero-average-pressure value ``<K_Ac A_c>`` at reference areas (``gauge="zpg"``).  The
dynamics of each sample is unchanged, so runs made in different gauges become comparable
and the flat ridge collapses to its gauge-invariant content.
"""

from __future__ import annotations

import numpy as np

from .params import GaugeFixed, Parameterisation

__all__ = ["regauge_samples", "to_gauge_fixed", "orbit_coordinates"]


def to_gauge_fixed(param: Parameterisation, samples, *, gauge=0.0, P_fix=None, ref_areas=None, tissue=None):
    """Samples ``(..., ndim)`` in ``param`` -> the same points in GaugeFixed coordinates
    ``(logK_g, dB_g)``; returns ``(target_param, samples_gf)``.

    ``tissue`` (recommended): the tissue the samples describe; re-gauging moves samples to
    other dynamics where the gauge symmetry is broken (free border, planar sphere), so it
    then raises :class:`vmenv.gauge.GaugeSymmetryBroken`.  With ``gauge="zpg"`` its areas
    are the default ``ref_areas``."""
    target = GaugeFixed(param.groups, gauge=gauge, P_fix=P_fix, ref_areas=ref_areas, tissue=tissue)
    s = np.asarray(samples, dtype=float)
    out = param.many(lambda th: target.from_logkb(*param.to_logkb(th)), s)
    return target, out


def regauge_samples(param: Parameterisation, samples, *, gauge=0.0, P_fix=None, ref_areas=None, tissue=None):
    """Samples ``(..., ndim)`` moved to the gauge ``gauge`` (a gauge pressure P_g, or "zpg"),
    expressed in the same coordinates ``param`` (e.g. raw (K_A, A0) stays raw).  ``P_fix=``
    is the deprecated name of a numeric ``gauge``; ``tissue`` as in :func:`to_gauge_fixed`."""
    target, gf = to_gauge_fixed(param, samples, gauge=gauge, P_fix=P_fix, ref_areas=ref_areas, tissue=tissue)
    return param.many(lambda th: param.from_logkb(*target.to_logkb(th)), gf)


def orbit_coordinates(param: Parameterisation, samples):
    """Split samples into the gauge pressure ``P_g = <K_A A0>`` (the position along the
    orbit) and the invariant part ``(logK_g, dB_g)``; returns ``(P_g (...,), inv (..., k))``."""
    s = np.asarray(samples, dtype=float)
    pg = param.many(lambda th: np.array([param.gauge_pressure(th)]), s)[..., 0]
    inv = param.many(param.identifiable, s)
    return pg, inv
