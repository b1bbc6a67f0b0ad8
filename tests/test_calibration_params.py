"""Parameterisations, priors, Jacobians, re-gauging (calibration.params / regauge)."""

import numpy as np
import pytest

import vmenv
from calibration import params, regauge
from calibration.forward import RelaxationModel

GROUPS = np.array([0, 1, 1, 0, 2, 1, 0, 2])


def _fd_logdet(f, x, h=1e-6):
    J = np.empty((x.size, x.size))
    for i in range(x.size):
        e = np.zeros(x.size)
        e[i] = h
        J[:, i] = (f(x + e) - f(x - e)) / (2 * h)
    return np.log(abs(np.linalg.det(J)))


def test_jacobian_raw_logkb_is_one_by_finite_differences():
    lk = params.LogKB(GROUPS)
    raw = params.RawParams(GROUPS)
    rng = np.random.default_rng(0)
    for _ in range(5):
        th = np.concatenate([rng.normal(0, 0.5, 3), rng.normal(1, 1, 3)])
        # theta (logK, B) -> raw (K, A0)
        ld = _fd_logdet(lambda t: np.concatenate(lk.to_raw(t)), th)
        assert abs(ld - lk.log_jacobian(th, "raw")) < 1e-6
        # raw -> logkb (the inverse)
        r = np.concatenate(lk.to_raw(th))
        ld2 = _fd_logdet(lambda t: np.concatenate(raw.to_logkb(t)), r)
        assert abs(ld2 - raw.log_jacobian(r, "logkb")) < 1e-6


def test_gauge_fixed_slice_has_the_requested_gauge_pressure_and_contrasts():
    areas = np.linspace(0.8, 1.2, GROUPS.size)
    for gf in (params.GaugeFixed(GROUPS, gauge=1.7), params.GaugeFixed(GROUPS, gauge="zpg", ref_areas=areas)):
        th = np.array([0.1, -0.3, 0.5, 0.4, -1.2])
        K, A0 = gf.cell_parameters(th)
        pg = np.mean(K * A0)
        target = 1.7 if gf.gauge != "zpg" else np.mean(K * areas)
        assert pg == pytest.approx(target, abs=1e-12)
        B = K * A0
        assert B[GROUPS == 1][0] - B[GROUPS == 0][0] == pytest.approx(0.4)
        # round trip through log-K/B coordinates
        assert np.allclose(gf.from_logkb(*gf.to_logkb(th)), th)


def test_regauge_keeps_invariants_and_dynamics():
    t = vmenv.generate.periodic_voronoi(12, seed=4, lloyd=5)
    t = vmenv.relax(t, ftol=1e-8).tissue
    groups = vmenv.generate.assign_types(12, 2, seed=4)
    lk = params.LogKB(groups)
    th = np.array([0.0, 1.0, 0.9, 3.5])
    moved = regauge.regauge_samples(lk, th[None], gauge=-0.7)[0]
    assert lk.gauge_pressure(moved) == pytest.approx(-0.7)
    assert np.allclose(lk.identifiable(moved), lk.identifiable(th))
    # independent check: the engine's trajectories are the same along the orbit
    m = RelaxationModel(t, [0.2, 0.5], rtol=1e-9)
    x1 = m.run(*lk.cell_parameters(th))
    x2 = m.run(*lk.cell_parameters(moved))
    assert np.max(np.abs(x1 - x2)) < 1e-6
    # but a uniform shift of A0 (not the orbit) changes them when K_A varies
    K, A0 = lk.cell_parameters(th)
    assert np.max(np.abs(m.run(K, A0 + 0.3) - x1)) > 1e-4


def test_improper_prior_along_orbit_is_refused_with_a_clear_error():
    lk = params.LogKB(np.array([0, 1, 0, 1]))
    u = params.Uniform(-1, 1)
    with pytest.raises(ValueError, match="gauge orbit"):
        params.Prior(lk, [u, u, params.Flat(), u])
    raw = params.RawParams(np.array([0, 1, 0, 1]))
    with pytest.raises(ValueError, match="gauge orbit"):
        params.Prior(raw, [u, u, u, params.Flat()])
    gf = params.GaugeFixed(np.array([0, 1, 0, 1]))
    with pytest.raises(ValueError, match="improper"):
        params.Prior(gf, [u, u, params.Flat()])
    with pytest.raises(ValueError, match="components"):
        params.Prior(gf, [u, u])


def test_prior_in_other_coordinates_matches_direct_density():
    g = np.array([0, 1, 0, 1])
    lk = params.LogKB(g)
    raw = params.RawParams(g)
    comps = [params.Uniform(-1, 1)] * 2 + [params.Normal(1.0, 2.0)] * 2
    p_lk = params.Prior(lk, comps)
    p_raw = params.Prior(raw, comps, coords="logkb")
    rng = np.random.default_rng(1)
    s = p_raw.sample(rng, 50)
    for r in s:
        th = raw.to_logkb(r)
        assert p_raw.logpdf(r) == pytest.approx(p_lk.logpdf(np.concatenate(th)))
