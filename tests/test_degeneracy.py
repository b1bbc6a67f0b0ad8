"""The degeneracy finder: Jacobians (analytic vs finite differences vs complex step), the SVD
null space, finite transformations and the finite-tissue claims of the paper."""

import numpy as np
import pytest
from conftest import heterogeneous

import vmenv
from vmenv import degeneracy as dg
from vmenv import gauge, generate, integrate


@pytest.fixture(scope="module")
def periodic():
    return heterogeneous()


@pytest.mark.parametrize("kind", ["periodic", "free", "fixed", "line_tension"])
def test_analytic_jacobian_matches_fd_and_complex_step(kind):
    t = {"periodic": heterogeneous(20), "free": heterogeneous(20, border="free"),
         "fixed": heterogeneous(20, border="fixed"), "line_tension": heterogeneous(20, border="free", line_tension=0.3)}[kind]
    theta = dg.parameter_vector(t)
    ja = dg.force_jacobian(t)
    jf = dg.jacobian_fd(dg.engine_force_function(t), t.vertices, theta)
    ref = dg.reference_force_function(t)
    jc = dg.jacobian_complex_step(ref, t.vertices, theta)
    scale = np.max(np.abs(ja))
    assert np.max(np.abs(ja - jf)) < 1e-7 * scale
    assert np.max(np.abs(ja - jc)) < 1e-12 * scale
    # the plain numpy force function is an independent path to the engine's forces
    assert np.max(np.abs(ref(t.vertices, theta) - vmenv.forces(t))) < 1e-12 * np.max(np.abs(vmenv.forces(t)))


def test_line_tension_jacobian_matches_fd():
    t = heterogeneous(20, border="free", line_tension=0.2)
    jl = dg.line_tension_jacobian(t)
    h = 1e-6
    for k in (0, 3, 7):
        lt = np.array(t.line_tension)
        lp, lm = lt.copy(), lt.copy()
        lp[k] += h
        lm[k] -= h
        fd = (vmenv.forces(t.replace(line_tension=lp)) - vmenv.forces(t.replace(line_tension=lm))).ravel() / (2 * h)
        assert np.allclose(jl[:, k], fd, atol=1e-8)


def test_one_null_direction_the_gauge_orbit(periodic):
    rep = dg.find(periodic)
    assert rep.n_null == 1
    assert rep.overlaps["gauge orbit q_A = P0/K_A"] > 0.999999
    assert rep.gap < 1e-8  # null singular value far below the next one
    # the same with the engine's force function handed over as a user's model (finite differences)
    frames = [p.vertices for p in dg.probe_configurations(periodic, "random")]
    user = dg.find(frames, force_fn=dg.engine_force_function(periodic), params=dg.parameter_vector(periodic),
                   candidates={"orbit": dg.gauge_orbit(periodic)})
    assert user.n_null == 1 and user.overlaps["orbit"] > 0.999999
    # and with relative (log) parameter coordinates
    logrep = dg.find(periodic, scale="log")
    assert logrep.n_null == 1 and logrep.overlaps["gauge orbit q_A = P0/K_A"] > 0.999999


def test_single_configuration_has_pointwise_directions(periodic):
    rep = dg.find(periodic, probes=None)
    # two per cell (dK_A, dA0) ~ (K_A, A - A0) and (dK_L, dL0) ~ (K_L, L - L0), plus the gauge orbit
    assert rep.n_null == 2 * periodic.n_cells + 1
    assert rep.overlaps["gauge orbit q_A = P0/K_A"] > 0.999999


def test_trajectory_source_removes_pointwise_directions(periodic):
    traj = integrate(periodic, 2.0, save_at=[0.0, 0.5, 1.0, 2.0])
    rep = dg.find(traj)
    assert rep.n_null == 1
    assert rep.overlaps["gauge orbit q_A = P0/K_A"] > 0.999999


def test_regular_tissue_has_extra_uniform_K_A_direction(periodic):
    hexa = generate.hexagonal(6, 6).replace(A0=0.8)  # equal areas, A != A0
    reg = dg.find(hexa, probes="affine")  # affine probes keep the areas equal
    rnd = dg.find(periodic, probes="affine")
    assert reg.overlaps["uniform K_A"] > 1 - 1e-9
    assert rnd.overlaps["uniform K_A"] < 0.99
    # unequal areas (jittered configurations) lift it: only the gauge orbit is left
    jit = dg.find(hexa, probes="random")
    assert jit.n_null == 1 and jit.overlaps["uniform K_A"] < 1e-6


def test_free_border_has_no_exact_null_direction():
    t = heterogeneous(30, border="free")
    rep = dg.find(t)
    assert rep.overlaps["gauge orbit q_A = P0/K_A"] < 0.5


@pytest.mark.parametrize("border", [None, "fixed"])
def test_finite_transformation_exact_along_trajectory(border):
    t = heterogeneous(30, seed=4, border=border)
    traj = integrate(t, 5.0, save_every=1.0)
    res = dg.finite_transformation_test(traj, lambda u: gauge.transform(u, 1.5))
    assert res.relative.size == len(traj.times)
    assert res.exact and res.max_relative < 1e-12
    approx = dg.finite_transformation_test(traj, lambda u: dg.shift_A0(u, 0.1))
    assert not approx.exact and np.min(approx.relative) > 1e-4


def test_rerun_under_symmetry_gives_same_vertices():
    t = heterogeneous(24, seed=7)
    assert dg.compare_runs(t, lambda u: gauge.transform(u, 0.9), 5.0, rtol=1e-9, save_every=1.0) < 1e-10
    assert dg.compare_runs(t, lambda u: dg.shift_A0(u, 0.2), 5.0, rtol=1e-9, save_every=1.0) > 1e-6


def test_uniform_shift_force_change_linear_in_sigma_and_a(periodic):
    t = periodic.replace(K_A=1.0)
    sig = np.linspace(0.0, 0.4, 5)
    s, ch, slope = dg.sigma_k_sweep(t, sig, 0.1)
    _, ch2, slope2 = dg.sigma_k_sweep(t, sig, 0.2)
    assert ch[0] < 1e-13  # vanishes at sigma_K = 0: uniform K_A makes the shift the gauge symmetry
    assert np.allclose(ch[1:] / sig[1:], ch[1] / sig[1], rtol=1e-9)  # linear in sigma_K
    assert np.allclose(ch2, 2 * ch, rtol=1e-9, atol=1e-15)  # linear in a
    assert slope == pytest.approx(slope2, rel=1e-9)
    assert 0.1 < slope < 10  # the paper's estimate: O(1) times (a/<A>)(sigma_K/<K>)


def test_free_border_force_difference_is_area_gradient():
    """Paper eq. ForceDifferenceOpenTissue: dF_i = P0 d/dr_i sum_{c at i} A_c, zero in the bulk."""
    t = heterogeneous(30, border="free")
    P0 = 0.5
    df, _ = dg.force_difference(t, lambda u: gauge.transform(u, P0))
    cells_at = [[] for _ in range(t.n_vertices)]
    for c, cell in enumerate(t.cells):
        for v in cell:
            cells_at[v].append(c)
    h = 1e-6
    for i in list(t.border_vertices[:6]) + [int(np.flatnonzero(t.topology.vertex_degree == 3)[0])]:
        grad = np.zeros(2)
        for a in range(2):
            vp, vm = np.array(t.vertices), np.array(t.vertices)
            vp[i, a] += h
            vm[i, a] -= h
            cs = cells_at[i]
            grad[a] = (t.replace(vertices=vp).areas()[cs].sum() - t.replace(vertices=vm).areas()[cs].sum()) / (2 * h)
        assert np.allclose(df[i], P0 * grad, atol=1e-8)
    res = dg.finite_transformation_test(t, lambda u: gauge.transform(u, P0))
    assert res.bulk_relative[0] < 1e-12 and res.border_relative[0] > 1e-3


def test_line_tension_cannot_restore_symmetry():
    t = heterogeneous(30, border="free", line_tension=0.1)
    lt = dg.line_tension_compensation(t, 0.5)
    assert lt["n_equations"] > lt["n_unknowns"]
    assert lt["relative_residual"] > 0.05  # over-determined: a finite residual is left
    # the least-squares dT applied in the engine leaves exactly that residual on the border
    t2 = gauge.transform(t, 0.5).replace(line_tension=t.line_tension + lt["dT"])
    df = vmenv.forces(t2) - vmenv.forces(t)
    b = t.border_vertices
    assert np.sqrt(np.mean(df[b] ** 2)) == pytest.approx(lt["residual"], rel=1e-8)
    assert np.max(np.abs(np.delete(df, b, axis=0))) < 1e-12


def test_fit_loss_along_orbit_shallow_with_minimum_free_border():
    # a rough relaxation removes the Voronoi patch's tiny edges, which make the ODE stiff
    t = vmenv.relax(heterogeneous(60, seed=8, border="free"), ftol=1e-2).tissue
    s = np.array([-0.2, -0.1, 0.0, 0.1, 0.2])
    run = dict(t_end=0.5, n_frames=2)
    loss = dg.loss_along(t, lambda u, x: gauge.transform(u, x), s, **run)
    assert loss[2] == 0.0 and np.all(loss[[0, 1, 3, 4]] > 0)
    assert loss[4] / loss[3] == pytest.approx(4.0, rel=0.2)  # a quadratic bowl around s = 0
    # moves of the same size in A0 orthogonal to the orbit cost more: only the border feels the orbit
    q = 1.0 / t.K_A
    other = []
    for seed in range(2):
        u = np.random.default_rng(seed).standard_normal(t.n_cells)
        u -= u @ q / (q @ q) * q
        u *= np.linalg.norm(q) / np.linalg.norm(u)
        other.append(dg.loss_along(t, lambda w, x: w.replace(A0=w.A0 + x * u), s[3:4], **run)[0])
    assert loss[3] < 0.6 * np.mean(other)
    periodic_loss = dg.loss_along(heterogeneous(24, seed=8), lambda u, x: gauge.transform(u, x), [0.2], **run)
    assert periodic_loss[0] < 1e-20


def test_bad_input():
    t = heterogeneous(12)
    with pytest.raises(ValueError, match="parameter vector"):
        dg.with_parameters(t, np.ones(5))
    with pytest.raises(ValueError, match="method"):
        dg.jacobian(t, method="spline")
    with pytest.raises(ValueError, match="imaginary"):
        dg.jacobian_complex_step(lambda v, th: np.real(np.asarray(th))[:2].reshape(1, 2) * np.ones((3, 2)),
                                 t.vertices, dg.parameter_vector(t))
    with pytest.raises(ValueError, match="candidate"):
        dg.analyse(np.eye(3), candidates={"x": np.ones(2)})
    with pytest.raises(ValueError, match="probes"):
        dg.find(t, probes="everywhere")
    with pytest.raises(ValueError, match="free"):
        dg.line_tension_compensation(t, 0.1)
