"""The old names kept one release: each still works and emits a DeprecationWarning."""

import numpy as np
import pytest

import vmenv
from vmenv import gauge, generate, io


@pytest.fixture(scope="module")
def tissue():
    return generate.periodic_voronoi(12, seed=3, lloyd=2)


def test_integrate_gauge_none_warns_and_means_raw(tissue):
    with pytest.warns(DeprecationWarning, match="gauge"):
        old = vmenv.integrate(tissue, 0.2, gauge=None)
    new = vmenv.integrate(tissue, 0.2, gauge="raw")
    assert old.gauge == new.gauge == "raw"
    np.testing.assert_array_equal(old.vertices, new.vertices)


def test_integrate_takes_a_fixed_gauge_pressure(tissue):
    traj = vmenv.integrate(tissue, 0.2, gauge=1.5)
    assert traj.gauge == 1.5
    assert gauge.gauge_pressure(traj.tissue) == pytest.approx(1.5)
    np.testing.assert_allclose(traj.vertices, vmenv.integrate(tissue, 0.2).vertices, atol=1e-10)


def test_in_gauge_still_refuses_none(tissue):
    with pytest.raises(ValueError, match="gauge"):
        gauge.in_gauge(tissue, None)


def test_transform_P0_keyword_warns(tissue):
    with pytest.warns(DeprecationWarning, match="dP"):
        old = gauge.transform(tissue, P0=0.5)
    np.testing.assert_array_equal(old.A0, gauge.transform(tissue, dP=0.5).A0)


def test_gauge_scaling_P0_keyword_warns():
    from vmenv.sphere import gauge_scaling

    with pytest.warns(DeprecationWarning, match="dP"):
        gauge_scaling(radii=[3.0], P0=1.0, lloyd=0)


def test_trajectory_and_io_tissue_at_warn(tissue, tmp_path):
    traj = vmenv.integrate(tissue, 0.2, save_every=0.1)
    with pytest.warns(DeprecationWarning, match="frame"):
        old = traj.tissue_at(1)
    np.testing.assert_array_equal(old.vertices, traj.frame(1).vertices)
    io.save_trajectory(tmp_path / "t.nc", traj)
    with io.open_trajectory(tmp_path / "t.nc") as ds:
        with pytest.warns(DeprecationWarning, match="read_frame"):
            a = io.tissue_at(ds, 1)
        np.testing.assert_array_equal(a.vertices, io.read_frame(ds, 1).vertices)


def test_dynamics_tissue_at_warns(tissue):
    dyn = tissue.dynamics()
    with pytest.warns(DeprecationWarning, match="tissue_with"):
        old = dyn.tissue_at(tissue.vertices)
    np.testing.assert_array_equal(old.vertices, dyn.tissue_with(tissue.vertices).vertices)


def test_relax_returns_a_result_and_full_output_warns(tissue):
    r = vmenv.relax(tissue, ftol=1e-3)
    assert isinstance(r, vmenv.RelaxResult) and isinstance(r.tissue, vmenv.Tissue)
    with pytest.warns(DeprecationWarning, match="full_output"):
        vmenv.relax(tissue, ftol=1e-3, full_output=True)
    with pytest.warns(DeprecationWarning, match=r"\.tissue\.vertices"):
        np.testing.assert_array_equal(r.vertices, r.tissue.vertices)


def test_toml_gauge_none_warns(tmp_path):
    from vmenv.cli.run import Scene, integrate_options

    path = tmp_path / "scene.toml"
    path.write_text('[integrate]\nt_end = 1.0\ngauge = "none"\n')
    with pytest.warns(DeprecationWarning, match="raw"):
        opts = integrate_options(Scene(path))
    assert opts["gauge"] == "raw"


def test_calibration_fixed_gauge_old_spelling_warns():
    from calibration import params, regauge

    groups = np.array([0, 1, 0, 1])
    with pytest.warns(DeprecationWarning, match="P_g"):
        old = params.GaugeFixed(groups, gauge="fixed", P_fix=1.7)
    new = params.GaugeFixed(groups, gauge=1.7)
    assert old.gauge == new.gauge == 1.7 and new.P_g == 1.7
    with pytest.warns(DeprecationWarning, match="P_g"):
        assert old.P_fix == 1.7
    lk = params.LogKB(groups)
    th = np.array([0.0, 1.0, 0.9, 3.5])
    with pytest.warns(DeprecationWarning, match="P_g"):
        a = regauge.regauge_samples(lk, th[None], P_fix=-0.7)
    np.testing.assert_array_equal(a, regauge.regauge_samples(lk, th[None], gauge=-0.7))


def test_hexagonal_area_keyword_warns():
    with pytest.warns(DeprecationWarning, match="mean_area"):
        old = generate.hexagonal(4, 4, area=2.0)
    np.testing.assert_array_equal(old.vertices, generate.hexagonal(4, 4, mean_area=2.0).vertices)


def test_observables_have_one_home(tissue):
    from vmenv import observables as obs

    assert gauge.pressure is obs.pressure and gauge.stress_tensor is obs.stress_tensor
    assert obs.energy is vmenv.energy
    np.testing.assert_allclose(obs.pressure(tissue, "zpg"), obs.relative_pressure(tissue), atol=1e-12)


def test_rigidity_shear_modulus_is_renamed_and_warns():
    from vmenv import hessian, rigidity

    t = rigidity.homogeneous_tissue(3.6, n_cells=16, seed=1)
    res = vmenv.relax(t, ftol=1e-9)
    with pytest.warns(DeprecationWarning, match="finite_strain_shear_modulus"):
        old = rigidity.shear_modulus(res.tissue)
    new = rigidity.finite_strain_shear_modulus(res.tissue)
    assert old == new and isinstance(new.G, float) and new.converged
    assert isinstance(hessian.shear_modulus(res.tissue), float)  # the linear-response one: a float
