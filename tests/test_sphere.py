"""Tissues on a sphere (issue 4): geometry, forces, gauge symmetry, dynamics, T1s.

Independent references: Girard's theorem with interior angles (plain numpy), the planar
vector-area formula, finite differences of the energy, the paper's force-change formula
-P0/2 sum_c n_c x (r_i+1 - r_i-1), and the closed-surface identities (4 pi R^2, V - E + F = 2).
"""

import math

import numpy as np
import pytest

import vmenv
from vmenv import gauge
from vmenv import observables as ob
from vmenv.sphere import SphereTissue, draw_sphere, euler_characteristic, gauge_scaling, spherical_voronoi

MODELS = [
    dict(area="planar", pressure_force="gradient"),
    dict(area="girard", pressure_force="gradient"),
    dict(area="planar", pressure_force="quasi_spherical"),
    dict(area="girard", pressure_force="quasi_spherical"),
]


def hetero(t, seed=0):
    """Two cell types with different K_A, K_L, and scattered targets (a heterogeneous tissue)."""
    rng = np.random.default_rng(seed)
    types = rng.integers(0, 2, t.n_cells)
    return t.replace(K_A=np.where(types, 3.0, 1.0), K_L=np.where(types, 0.5, 1.5),
                     A0=t.A0 * rng.uniform(0.7, 1.3, t.n_cells), L0=t.L0 * rng.uniform(0.8, 1.2, t.n_cells),
                     cell_types=types)


def mild(t, seed=0):
    """Two cell types differing in K_A and K_L only: heterogeneous but not fluidised by
    scattered targets, for the dynamics tests."""
    types = np.random.default_rng(seed).integers(0, 2, t.n_cells)
    return t.replace(K_A=np.where(types, 2.0, 1.0), K_L=np.where(types, 0.7, 1.0), cell_types=types)


@pytest.fixture(scope="module")
def small():
    return hetero(spherical_voronoi(30, 1.8, seed=5, lloyd=1))


# -- plain references -----------------------------------------------------------------------------
def girard_angles_area(verts, cell, radius):
    """R^2 (sum of interior angles - (n - 2) pi) of the geodesic polygon (Girard's theorem)."""
    u = verts[cell] / np.linalg.norm(verts[cell], axis=1)[:, None]
    n = len(cell)
    total = 0.0
    for k in range(n):
        p, c, q = u[k - 1], u[k], u[(k + 1) % n]
        t_next = q - np.dot(q, c) * c
        t_prev = p - np.dot(p, c) * c
        ang = math.atan2(np.dot(c, np.cross(t_next, t_prev)), np.dot(t_next, t_prev))
        total += ang % (2 * math.pi)
    return radius ** 2 * (total - (n - 2) * math.pi)


def planar_area(verts, cell):
    p = verts[cell]
    nc = p.mean(axis=0)
    nc /= np.linalg.norm(nc)
    s = 0.5 * np.sum(np.cross(p, np.roll(p, -1, axis=0)), axis=0)
    return float(np.dot(nc, s))


def paper_gauge_force(t, P0):
    """Paper, section Curved tissues: F' - F = -P0/2 sum_c n_c x (r_{i_c-1} - r_{i_c+1}) ...
    written with the counter-clockwise neighbours: P0/2 sum_c (r_next - r_prev) x n_c
    (the normal n_c held fixed)."""
    v = t.vertices
    out = np.zeros_like(v)
    for cell in t.cells:
        nc = v[cell].mean(axis=0)
        nc /= np.linalg.norm(nc)
        nxt = v[np.roll(cell, -1)]
        prv = v[np.roll(cell, 1)]
        out[cell] += 0.5 * P0 * np.cross(nxt - prv, nc)
    return out


def tangent_basis(u):
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(u, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(u, e1)


# -- generator and validation ---------------------------------------------------------------------
def test_generator_tiles_sphere_ccw_three_fold():
    t = spherical_voronoi(80, 2.5, seed=1, lloyd=2)
    assert t.vertices.shape == (2 * 80 - 4, 3)  # three-fold vertices on a closed surface
    assert np.all(t.topology.vertex_degree == 3)
    assert euler_characteristic(t) == 2
    assert np.allclose(np.linalg.norm(t.vertices, axis=1), 2.5, rtol=1e-14)
    for cell in t.cells:  # counter-clockwise seen from outside
        assert planar_area(t.vertices, cell) > 0
    again = spherical_voronoi(80, 2.5, seed=1, lloyd=2)
    assert np.array_equal(again.vertices, t.vertices)
    assert vmenv.generate.spherical_voronoi is spherical_voronoi


@pytest.mark.parametrize("mutate, match", [
    (lambda v, c: (_bump(v), c), "vertex 7 is off the sphere"),
    (lambda v, c: (v, [cc[::-1] for cc in c]), "clockwise"),
    (lambda v, c: (v[:, :2], c), r"shape \(Nv, 3\)"),
    (lambda v, c: (v, c[:-1]), "no neighbour cell"),
    (lambda v, c: (v, [np.r_[c[0], c[0][0]]] + list(c[1:])), "cell 0: vertex .* is repeated"),
    (lambda v, c: (v, [np.r_[c[0][:-1], 10_000]] + list(c[1:])), "cell 0: vertex index 10000 out of range"),
])
def test_bad_input_is_named(mutate, match):
    t = spherical_voronoi(20, 1.0, seed=2)
    v, c = mutate(t.vertices.copy(), [np.array(x) for x in t.cells])
    with pytest.raises(ValueError, match=match):
        SphereTissue(v, c, radius=1.0)


def _bump(v):
    v = v.copy()
    v[7] *= 1 + 1e-6
    return v


def test_bad_parameters_are_named():
    t = spherical_voronoi(20, 1.0, seed=2)
    k = np.ones(20)
    k[4] = -1.0
    with pytest.raises(ValueError, match="parameter K_A of cell 4"):
        t.replace(K_A=k)
    with pytest.raises(ValueError, match="area must be one of"):
        t.replace(area="exact")
    with pytest.raises(ValueError, match="pressure_force must be one of"):
        t.replace(pressure_force="laplace")
    with pytest.raises(ValueError, match="radius"):
        SphereTissue(t.vertices, t.cells, radius=-1.0)


# -- geometry --------------------------------------------------------------------------------------
@pytest.mark.parametrize("n, radius, seed", [(12, 1.0, 0), (200, 3.0, 1), (1000, 0.2, 2)])
def test_girard_areas_sum_to_sphere(n, radius, seed):
    t = spherical_voronoi(n, radius, seed=seed, area="girard")
    total = 4 * math.pi * radius ** 2
    assert abs(t.areas().sum() - total) <= 1e-12 * total


def test_girard_area_matches_angle_sum_and_planar_matches_vector_area():
    t = spherical_voronoi(40, 2.0, seed=3)
    g = t.replace(area="girard").areas()
    p = t.areas()
    for c, cell in enumerate(t.cells):
        assert g[c] == pytest.approx(girard_angles_area(t.vertices, cell, 2.0), rel=1e-12)
        assert p[c] == pytest.approx(planar_area(t.vertices, cell), rel=1e-12)
    geo = t.replace(area="girard").perimeters()
    chord = t.perimeters()
    assert np.all(geo > chord)  # an arc is longer than its chord


def test_planar_areas_converge_to_girard_as_D_over_R_squared():
    ratios, dr = [], []
    for n in (50, 200, 800, 3200):
        t = spherical_voronoi(n, 1.0, seed=n, lloyd=1)
        g = t.replace(area="girard").areas()
        ratios.append(np.mean(np.abs(t.areas() - g) / g))
        dr.append(2 * math.sqrt(np.mean(g) / math.pi))
    slope = np.polyfit(np.log(dr), np.log(ratios), 1)[0]
    assert slope == pytest.approx(2.0, abs=0.15)


# -- forces ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("model", MODELS)
def test_forces_are_tangent_and_full_force_before_projection(small, model):
    t = small.replace(**model)
    f = vmenv.forces(t)
    full = vmenv.forces(t, tangent=False)
    u = t.normals()
    assert f.shape == (t.n_vertices, 3)
    assert np.max(np.abs(np.sum(f * u, axis=1))) <= 1e-13 * np.max(np.abs(f))
    assert np.allclose(f, full - np.sum(full * u, axis=1)[:, None] * u, atol=1e-14 * np.max(np.abs(full)))
    normal = np.abs(np.sum(full * u, axis=1))
    if model == MODELS[0]:  # chords and planar areas pull vertices inwards/outwards
        assert np.max(normal) > 1e-2 * np.max(np.abs(f))
    else:  # energies of directions only, and the quasi-spherical force, are tangent already
        assert np.max(normal) <= 1e-13 * np.max(np.abs(full))


@pytest.mark.parametrize("area", ["planar", "girard"])
def test_gradient_matches_finite_differences_in_tangent_plane(small, area):
    t = small.replace(area=area)
    f = t.forces()
    v0 = t.vertices
    h = 1e-6
    worst = 0.0
    for i in range(t.n_vertices):
        for e in tangent_basis(v0[i] / np.linalg.norm(v0[i])):
            vp, vm = v0.copy(), v0.copy()
            vp[i] += h * e
            vm[i] -= h * e
            fd = -(t.energy(vp) - t.energy(vm)) / (2 * h)
            worst = max(worst, abs(fd - np.dot(f[i], e)))
    assert worst <= 1e-7 * np.max(np.abs(f))


def test_planar_full_gradient_matches_finite_differences(small):
    full = small.forces(tangent=False)
    v0 = small.vertices
    h = 1e-6
    for i in range(0, small.n_vertices, 5):
        for k in range(3):
            vp, vm = v0.copy(), v0.copy()
            vp[i, k] += h
            vm[i, k] -= h
            fd = -(small.energy(vp) - small.energy(vm)) / (2 * h)
            assert fd == pytest.approx(full[i, k], abs=1e-7 * np.max(np.abs(full)))


def test_quasi_spherical_force_tends_to_girard_gradient():
    """w = l instead of 2R tan(l/2R): the difference falls as (l/R)^2 (and has the right sign
    convention, which the gradient was checked for by finite differences)."""
    diffs, lr = [], []
    for r in (1.5, 3.0, 6.0, 12.0):
        t = hetero(spherical_voronoi(int(4 * math.pi * r * r), r, seed=4, lloyd=1), seed=1)
        g = t.replace(area="girard")
        q = g.replace(pressure_force="quasi_spherical")
        fg, fq = g.forces(), q.forces()
        diffs.append(np.linalg.norm(fq - fg) / np.linalg.norm(fg))
        lr.append(np.mean(g.geometry()[0][:, 1]) / r)
    slope = np.polyfit(np.log(lr), np.log(diffs), 1)[0]
    assert diffs[-1] < 1e-2
    assert slope == pytest.approx(2.0, abs=0.3)


# -- the gauge symmetry --------------------------------------------------------------------------------
@pytest.mark.parametrize("model", MODELS[1:])
def test_exact_models_are_gauge_invariant_to_round_off(small, model):
    t = small.replace(**model)
    for P0 in (0.3, -2.0, 10.0):
        f = t.forces(tangent=False)
        f2 = gauge.transform(t, P0).forces(tangent=False)
        assert np.max(np.abs(f2 - f)) <= 1e-12 * np.max(np.abs(f)) * max(1.0, abs(P0))


@pytest.fixture(scope="module")
def scaling():
    return gauge_scaling(seed=0, lloyd=2)


def test_planar_gauge_force_change_scales_as_one_over_R(scaling):
    s = scaling
    assert s["radius"][-1] / s["radius"][0] >= 10 * (1 - 1e-9)  # a decade of R
    assert np.ptp(np.sqrt(4 * math.pi * s["radius"] ** 2 / s["n_cells"])) < 1e-2  # fixed cell size
    assert s["slope_full"] == pytest.approx(-1.0, abs=0.1)
    # the paper's magnitude (3 P0/2)(D/R), times the edge length for a force
    assert np.all((s["magnitude_ratio"] > 0.5) & (s["magnitude_ratio"] < 2.0))
    # mostly normal: the tangential part is much smaller and falls faster, as (D/R)^2
    assert np.all(s["dF_tangent"] < 0.2 * s["dF_full"])
    assert s["slope_tangent"] < -1.5
    assert s["slope_tangent_vs_D_over_R"] == pytest.approx(2.0, abs=0.3)
    # the other models keep the symmetry at every radius
    for key in ("rel_quasi_spherical_planar", "rel_quasi_spherical_girard", "rel_girard_gradient"):
        assert np.all(s[key] <= 1e-12)


def test_planar_gauge_force_change_is_the_papers_formula():
    """The measured change agrees with the paper's formula (normal n_c held fixed) up to the
    turn of n_c, which is smaller by D/R."""
    P0 = 1.5
    for r, n in ((2.0, 50), (6.0, 450)):
        t = hetero(spherical_voronoi(n, r, seed=7, lloyd=2))
        df = gauge.transform(t, P0).forces(tangent=False) - t.forces(tangent=False)
        ref = paper_gauge_force(t, P0)
        rel = np.linalg.norm(df - ref) / np.linalg.norm(ref)
        d_over_r = 2 * math.sqrt(np.mean(t.areas()) / math.pi) / r
        assert rel < 0.5 * d_over_r


# -- observables --------------------------------------------------------------------------------------
@pytest.mark.parametrize("model", [MODELS[0], MODELS[3]])
def test_observables_under_gauge(small, model):
    t = small.replace(**model)
    t2 = gauge.transform(t, 0.7)
    assert np.allclose(ob.pressure(t2) - ob.pressure(t), 0.7, atol=1e-12)
    assert np.allclose(ob.relative_pressure(t2), ob.relative_pressure(t), atol=1e-12)
    assert ob.shape_index(t) == pytest.approx(np.mean(t.perimeters() / np.sqrt(t.areas())), rel=1e-14)
    assert gauge.gauge_pressure(gauge.regauge(t, 2.0)) == pytest.approx(2.0)


# -- dynamics and T1s -------------------------------------------------------------------------------
@pytest.mark.parametrize("model, method", [(MODELS[0], "dopri5"), (MODELS[3], "rk4")])
def test_dynamics_keep_vertices_on_sphere_with_t1s(model, method):
    r = 2.5
    t = mild(spherical_voronoi(60, r, seed=2, lloyd=1, p0=3.9, **model), seed=3)
    tr = vmenv.integrate(t, 15.0, method=method, dt=0.01, save_every=5.0, t1_threshold=0.1)
    dist = np.linalg.norm(tr.vertices, axis=2)
    assert tr.vertices.shape[2] == 3
    assert np.max(np.abs(dist - r)) <= 1e-13 * r
    assert tr.n_t1 > 0
    assert euler_characteristic(tr.tissue) == 2
    tr.tissue.validate()  # counter-clockwise, simple, tiles the sphere once
    assert np.allclose(tr.frame(-1).vertices, tr.tissue.vertices)
    # the energy went down (gradient model)
    if model["pressure_force"] == "gradient":
        assert vmenv.energy(tr.tissue) < vmenv.energy(t)


def test_relax_on_sphere():
    t = mild(spherical_voronoi(40, 2.0, seed=8, lloyd=2, p0=3.5))
    res = vmenv.relax(t, ftol=1e-6)
    assert res.converged
    assert np.max(np.abs(vmenv.forces(res.tissue))) < 1e-6
    assert np.max(np.abs(np.linalg.norm(res.tissue.vertices, axis=1) - 2.0)) <= 1e-13
    assert np.all(np.diff(res.energies) <= 1e-12 * abs(res.energies[0]))


def test_quasi_spherical_dynamics_is_gauge_free_and_zpg_centres_pressure():
    t = mild(spherical_voronoi(40, 2.0, seed=9, lloyd=1, p0=3.5, pressure_force="quasi_spherical"))
    a = vmenv.integrate(t, 2.0, save_every=1.0)
    b = vmenv.integrate(gauge.transform(t, 3.0), 2.0, save_every=1.0)
    z = vmenv.integrate(t, 2.0, gauge="zpg", save_every=1.0)
    assert a.n_t1 > 0
    assert [e.vertices for e in a.t1_events] == [e.vertices for e in b.t1_events] == [e.vertices for e in z.t1_events]
    assert np.max(np.abs(a.vertices[-1] - b.vertices[-1])) < 1e-9
    assert np.max(np.abs(a.vertices[-1] - z.vertices[-1])) < 1e-9
    assert np.max(np.abs(z.mean_pressure)) < 1e-12
    assert abs(a.mean_pressure[-1]) > 1e-3


def test_t1_on_sphere_rotates_edge_and_keeps_mesh_valid():
    r = 2.0
    t = spherical_voronoi(60, r, seed=11, lloyd=3)
    d = t.dynamics()
    d.update_geometry(t.vertices)
    topo = t.topology
    sizes = np.diff(topo.ptr)
    ok = [e for e in range(t.n_edges) if min(sizes[topo.edge_cells[e]]) >= 5]
    e = ok[0]
    i, j = topo.edges[e]
    c1, c2 = topo.edge_cells[e]
    old_dir = t.vertices[j] - t.vertices[i]
    new_len = 0.1
    verts, d2, events = d.apply_t1(t.vertices, np.array([e]), new_len, 0.0)
    assert d2 is not None and len(events) == 1
    t2 = d2.tissue
    assert euler_characteristic(t2) == 2
    t2.validate()
    assert np.max(np.abs(np.linalg.norm(verts, axis=1) - r)) <= 1e-14 * r
    new_dir = verts[j] - verts[i]
    assert np.linalg.norm(new_dir) == pytest.approx(new_len, rel=1e-3)
    assert abs(np.dot(new_dir, old_dir)) / (np.linalg.norm(new_dir) * np.linalg.norm(old_dir)) < 1e-3
    new_sizes = np.diff(t2.topology.ptr)
    assert new_sizes[c1] == sizes[c1] - 1 and new_sizes[c2] == sizes[c2] - 1
    c3, c4 = events[0].gained
    assert new_sizes[c3] == sizes[c3] + 1 and new_sizes[c4] == sizes[c4] + 1
    assert abs(t2.replace(area="girard").areas().sum() - 4 * math.pi * r * r) <= 1e-12 * 4 * math.pi * r * r


# -- picture ---------------------------------------------------------------------------------------------
def test_draw_sphere():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    t = spherical_voronoi(30, 1.0, seed=1)
    ax = draw_sphere(t, ob.relative_pressure(t))
    colls = [c for c in ax.collections if isinstance(c, Poly3DCollection)]
    assert len(colls) == 1 and len(colls[0].get_facecolor()) == t.n_cells
    ax.figure.canvas.draw()
    with pytest.raises(ValueError, match="one entry per cell"):
        draw_sphere(t, np.zeros(3))
    plt.close("all")


def test_a_zero_length_edge_flags_its_cells_instead_of_raising():
    t = spherical_voronoi(20, 1.0, seed=2, lloyd=2)
    i, j = (int(x) for x in t.topology.edges[0])
    v = np.array(t.vertices)
    v[j] = v[i]  # collapse edge 0
    dyn = t.dynamics()
    f = dyn.raw_forces(v)  # no ZeroDivisionError
    assert f.shape == v.shape
    bad = dyn.bad_cells()
    cells = set(int(c) for c in t.topology.edge_cells[0] if c >= 0)
    assert cells <= set(int(c) for c in bad)
