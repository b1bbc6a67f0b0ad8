"""Rigidity transition of energy-minimised disordered tissues in two gauges (paper, section
"Fixing the gauge pressure"): p0* ~ 3.81 with A0 = A_total/Nc, ~ 7.62 with A_total/(4 Nc),
q unchanged."""

import numpy as np
import pytest

from vmenv import rigidity as rg

P0 = np.array([3.55, 3.65, 3.75, 3.85, 3.95, 4.05])


@pytest.fixture(scope="module")
def scans():
    return rg.scan_both_gauges(P0, n_cells=36, seed=1, shear=True)


def test_transition_near_3_81_and_doubled_in_quarter_gauge(scans):
    usual, quarter = scans["A_total/Nc"], scans["A_total/(4 Nc)"]
    assert np.all(usual.converged)
    assert 3.72 < usual.p0_star < 3.92
    assert np.allclose(quarter.p0, 2 * P0)
    assert quarter.p0_star == pytest.approx(2 * usual.p0_star, rel=1e-3)
    assert quarter.p0_star == pytest.approx(7.62, abs=0.2)


def test_q_and_zpg_energy_are_the_same_in_both_gauges(scans):
    usual, quarter = scans["A_total/Nc"], scans["A_total/(4 Nc)"]
    ok = usual.converged & quarter.converged
    assert ok.sum() >= 5
    assert np.allclose(usual.q[ok], quarter.q[ok], atol=1e-6)
    assert np.allclose(usual.energy[ok], quarter.energy[ok], atol=1e-9)


def test_solid_and_fluid_sides(scans):
    r = scans["A_total/Nc"]
    solid = P0 < r.p0_star - 0.03
    fluid = P0 > r.p0_star + 0.03
    assert solid.sum() >= 2 and fluid.sum() >= 2
    # fluid: every cell reaches its target shape, so q = p0 and no residual energy or shear modulus
    assert np.allclose(r.q[fluid], P0[fluid], atol=1e-3)
    assert np.all(r.energy[fluid] < 1e-8)
    assert np.all(np.abs(r.shear_modulus[fluid]) < 1e-5)
    # solid: q sticks near the transition value, finite energy and rigidity
    assert np.all(np.abs(r.q[solid] - r.p0_star) < 0.1)
    assert np.all(r.energy[solid] > 1e-4)
    assert np.all(r.shear_modulus[solid] > 1e-2)
    assert 3.6 < r.p0_star_shear < 4.0


def test_transition_point_estimator_on_exact_data():
    p0 = np.linspace(3.4, 4.2, 9)
    star = 3.81
    e = np.where(p0 < star, 0.5 * (star - p0) ** 2, 0.0)
    assert rg.transition_point(p0, e) == pytest.approx(star, abs=1e-12)
    assert np.isnan(rg.transition_point(p0, np.zeros_like(p0)))
    g = np.where(p0 < star, 2.0 * (star - p0), 0.0)
    assert rg.shear_transition_point(p0, g) == pytest.approx(star, abs=1e-12)


def test_pure_shear_preserves_area_and_bad_input():
    t = rg.homogeneous_tissue(3.7, n_cells=20, seed=0)
    s = rg.pure_shear(t, 0.02)
    assert np.prod(s.box) == pytest.approx(np.prod(t.box), rel=1e-14)
    assert np.sum(s.areas()) == pytest.approx(np.sum(t.areas()), rel=1e-12)
    with pytest.raises(ValueError, match="p0"):
        rg.homogeneous_tissue(-1.0)
    with pytest.raises(ValueError, match="a0_factor"):
        rg.homogeneous_tissue(3.7, a0_factor=0.0)
    with pytest.raises(ValueError, match="strain"):
        rg.finite_strain_shear_modulus(t, strain=0.0)


@pytest.mark.parametrize("seed", [1, 2, 17])
def test_transition_exactly_doubled_in_quarter_gauge_on_three_seeds(seed):
    """The relaxations run on the gauge-invariant representative, so the two gauges relax
    the same tissues: p0* doubles to 1e-3 (to round-off in fact), with both estimators, and
    no point converges in one gauge and not the other."""
    sc = rg.scan_both_gauges(P0, n_cells=36, seed=seed, shear=True)
    usual, quarter = sc["A_total/Nc"], sc["A_total/(4 Nc)"]
    assert usual.estimator == quarter.estimator == "shear"  # the default estimator
    np.testing.assert_array_equal(usual.converged, quarter.converged)
    assert quarter.p0_star / usual.p0_star == pytest.approx(2.0, abs=1e-3)
    assert quarter.p0_star_energy / usual.p0_star_energy == pytest.approx(2.0, abs=1e-3)
    assert np.allclose(usual.q, quarter.q, atol=1e-12)
    assert 3.7 < usual.p0_star < 3.95


def test_gauge_invariant_representative_keeps_forces_and_refuses_free_borders():
    import vmenv
    from vmenv.gauge import GaugeSymmetryBroken
    from vmenv.tissue import generate

    t = rg.homogeneous_tissue(3.7, n_cells=20, seed=0)
    a = rg.gauge_invariant_representative(t)
    b = rg.gauge_invariant_representative(t.replace(A0=0.25 * t.A0))
    np.testing.assert_array_equal(a.A0, b.A0)
    assert np.max(np.abs(vmenv.forces(a) - vmenv.forces(t))) < 1e-12
    with pytest.raises(GaugeSymmetryBroken, match="free border"):
        rg.gauge_invariant_representative(generate.voronoi_patch(10, seed=0))
