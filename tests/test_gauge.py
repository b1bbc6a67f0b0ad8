"""Gauge pressure, the symmetry A0c -> A0c + P0/K_Ac, gauge-aware observables and the ZPG run."""

import numpy as np
import pytest
from conftest import global_error_bound, heterogeneous

import vmenv
from vmenv import gauge, generate, integrate
from vmenv import observables as obs


@pytest.fixture(scope="module")
def periodic():
    return heterogeneous()


def rel_diff(a, b):
    return np.max(np.abs(a - b)) / max(np.max(np.abs(a)), 1e-300)


@pytest.mark.parametrize("border", [None, "fixed", "driven"])
@pytest.mark.parametrize("P0", [-0.7, 0.3, 5.0])
def test_forces_invariant_under_symmetry(border, P0):
    t = heterogeneous(border=border)
    f = vmenv.forces(t, time=0.5)
    assert np.max(np.abs(f)) > 1e-3  # not an equilibrium: the test can fail
    assert rel_diff(f, vmenv.forces(gauge.transform(t, P0), time=0.5)) < 1e-12


def test_free_border_breaks_symmetry_at_border_only():
    t = heterogeneous(border="free")
    f0, f1 = vmenv.forces(t), vmenv.forces(gauge.transform(t, 0.5))
    b = np.zeros(t.n_vertices, bool)
    b[t.border_vertices] = True
    scale = np.max(np.abs(f0))
    assert np.max(np.abs(f1 - f0)[~b]) < 1e-12 * scale
    assert np.max(np.abs(f1 - f0)[b]) > 1e-3 * scale


def test_transform_shifts_pressures_and_gauge_pressure(periodic):
    P0 = 0.37
    t2 = gauge.transform(periodic, P0)
    assert np.allclose(obs.pressure(t2) - obs.pressure(periodic), P0, atol=1e-13)
    assert gauge.gauge_pressure(t2) == pytest.approx(gauge.gauge_pressure(periodic) + P0, abs=1e-13)
    # eq. guagePressure_transformation: any target gauge, from any start
    for target in (-1.0, 0.0, 2.5):
        assert gauge.gauge_pressure(gauge.regauge(t2, target)) == pytest.approx(target, abs=1e-13)
        assert np.allclose(gauge.regauge(t2, target).A0, gauge.regauge(periodic, target).A0, atol=1e-13)
    # eq. targetAreaFGP: A0c = A0c_ini + (P_g - <K_A A0_ini>)/K_Ac, written out
    P_g = 1.3
    expected = periodic.A0 + (P_g - np.mean(periodic.K_A * periodic.A0)) / periodic.K_A
    assert np.allclose(gauge.fixed(periodic, P_g).A0, expected, atol=1e-14)


def test_zpg_gives_zero_mean_pressure_from_any_gauge(periodic):
    z = gauge.zpg(periodic)
    assert abs(np.mean(obs.pressure(z))) < 1e-13
    assert np.allclose(gauge.zpg(gauge.transform(periodic, 3.0)).A0, z.A0, atol=1e-13)
    assert gauge.gauge_pressure(z) == pytest.approx(gauge.zpg_pressure(periodic), abs=1e-13)
    # in the ZPG the pressure is the relative pressure
    assert np.allclose(obs.pressure(z), obs.relative_pressure(periodic), atol=1e-13)


def _regauge_pairs(t):
    return [(t, gauge.transform(t, P0)) for P0 in (0.4, 2.0)]


@pytest.mark.parametrize("name", sorted(obs.GAUGE_INVARIANT))
def test_every_declaration_checked_by_regauging(name, periodic):
    fn = getattr(obs, name)
    assert fn.gauge_invariant is obs.GAUGE_INVARIANT[name]
    for a, b in _regauge_pairs(periodic):
        va, vb = np.asarray(fn(a), dtype=float), np.asarray(fn(b), dtype=float)
        d = np.max(np.abs(va - vb)) if va.size else 0.0
        scale = max(float(np.max(np.abs(va))), 1.0)
        if obs.GAUGE_INVARIANT[name]:
            assert d < 1e-10 * scale, f"{name} declared invariant but changed by {d}"
        else:
            assert d > 1e-6 * scale, f"{name} declared gauge dependent but did not change ({d})"


def test_p0_variants_follow_their_definitions(periodic):
    t = periodic
    assert np.allclose(obs.p0(t), t.L0 / np.sqrt(t.A0))
    assert obs.p0_I(t) == pytest.approx(np.mean(t.L0 / np.sqrt(t.A0)))
    assert obs.p0_II(t) == pytest.approx(np.mean(t.L0) / np.sqrt(np.mean(t.areas())))
    assert obs.p0_III(t) == pytest.approx(np.mean(t.L0) / np.sqrt(np.mean(t.A0)))
    # the paper's example: A0 = A_total/(4 Nc) doubles p0 at the same L0 (homogeneous tissue)
    h = generate.periodic_voronoi(30, seed=2, lloyd=2, p0=3.81)
    quarter = h.replace(A0=np.mean(h.areas()) / 4)
    assert obs.p0_I(quarter) == pytest.approx(2 * 3.81, rel=1e-9)
    with pytest.raises(ValueError, match="cell"):
        obs.p0(h.replace(A0=-1.0))


def _stress_by_energy_derivative(t, h=1e-6):
    """Diagonal of A_total * sigma = dE/d(epsilon_aa) for stretching box and vertices along
    axis a (Yang et al.; independent of the stress-tensor kernel)."""
    out = np.zeros(2)
    for a in range(2):
        e = []
        for s in (h, -h):
            m = np.ones(2)
            m[a] += s
            e.append(vmenv.energy(t.replace(vertices=t.vertices * m, box=t.box * m)))
        out[a] = (e[0] - e[1]) / (2 * h)
    return out / np.prod(t.box)


def test_tissue_stress_equals_energy_derivative(periodic):
    sig = gauge.tissue_stress(periodic, "raw")
    ref = _stress_by_energy_derivative(periodic)
    assert np.allclose(np.diag(sig), ref, rtol=1e-6, atol=1e-8)
    assert np.max(np.abs(ref)) > 1e-3


def test_stress_in_gauges(periodic):
    t = periodic
    raw = gauge.stress_tensor(t, "raw")
    assert np.allclose(raw, obs.stress_tensor(t))
    P0 = 0.8
    t2 = gauge.transform(t, P0)
    assert np.allclose(gauge.stress_tensor(t2, "raw"), raw - P0 * np.eye(2), atol=1e-12)
    assert np.allclose(gauge.stress_tensor(t2, "zpg"), gauge.stress_tensor(t, "zpg"), atol=1e-12)
    mean_p = np.mean(obs.pressure(t))
    assert np.allclose(gauge.stress_tensor(t, "zpg"), raw + mean_p * np.eye(2), atol=1e-12)
    assert np.allclose(gauge.stress_tensor(t2, 1.5), gauge.stress_tensor(t, 1.5), atol=1e-12)
    assert np.allclose(gauge.tissue_stress(t2, "zpg"), obs.zpg_tissue_stress(t), atol=1e-12)
    for bad in ("ZPG", None, [1.0], float("nan")):
        with pytest.raises(ValueError, match="gauge"):
            gauge.stress_tensor(t, bad)


def _relaxing_tissue():
    t = heterogeneous(36, seed=5)
    return t


def test_zpg_run_equals_fixed_target_run():
    t = _relaxing_tissue()
    t_end = 200.0
    a = integrate(t, t_end, rtol=1e-10, save_every=20.0)
    b = integrate(t, t_end, rtol=1e-10, save_every=20.0, gauge="zpg")
    assert a.n_steps >= 1000
    assert [e.vertices for e in a.t1_events] == [e.vertices for e in b.t1_events]
    # the two runs round differently (the ZPG targets move), so their adaptive steps may part:
    # positions agree within the integrator's accuracy, and the ZPG targets, which follow the
    # areas, within what that moves an area by (perimeter x displacement)
    dx = global_error_bound(1e-10, t)
    assert np.max(np.abs(a.vertices - b.vertices)) <= dx
    assert np.max(np.abs(b.mean_pressure)) < 1e-12
    # the fixed-target run has a non-zero, time-dependent mean pressure, the ZPG one follows the rule
    assert np.ptp(a.mean_pressure) > 1e-4
    da0 = np.mean(t.K_A * t.perimeters()) * dx / t.K_A
    assert np.all(np.abs(b.A0 - gauge.zpg_target_history(a)) <= da0 + 1e-13)
    for k in (0, len(b.times) - 1):
        assert abs(np.mean(obs.pressure(b.frame(k)))) < 1e-12


def test_zpg_run_fixed_border():
    t = heterogeneous(30, seed=6, border="fixed")
    a = integrate(t, 20.0, rtol=1e-9, save_every=5.0)
    b = integrate(t, 20.0, rtol=1e-9, save_every=5.0, gauge="zpg")
    assert np.max(np.abs(a.vertices - b.vertices)) <= global_error_bound(1e-9, t)
    assert np.max(np.abs(b.mean_pressure)) < 1e-12
    assert np.max(np.abs(a.vertices[-1] - a.vertices[0])) > 1e-3  # the bulk did move
