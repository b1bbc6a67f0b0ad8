"""The sparse analytic Hessian against finite differences of the forces, and what it serves."""

import numpy as np
import pytest
import scipy.optimize as so

import vmenv
from vmenv import generate
from vmenv.hessian import HessianBuilder, affine_state, hessian, shear_modulus, soft_modes
from vmenv.kernels import hessian as kh
from vmenv.kernels import lbfgs as kl
from vmenv.rigidity import finite_strain_shear_modulus


def _heterogeneous(t, seed, line_tension=False):
    rng = np.random.default_rng(seed)
    n = t.n_cells
    t = t.replace(K_A=10 ** rng.uniform(-2, 2, n), A0=rng.uniform(0.5, 1.5, n), K_L=rng.uniform(0.2, 2, n),
                  L0=rng.uniform(2.0, 4.5, n))
    if line_tension:
        t = t.replace(line_tension=rng.uniform(0.1, 1.0, t.border_segments.shape[0]))
    return t


def _fd_hessian(t, eps=1e-6):
    d = t.dynamics()
    x = np.array(t.vertices).ravel()
    h = np.empty((x.size, x.size))
    for j in range(x.size):
        xp, xm = x.copy(), x.copy()
        xp[j] += eps
        xm[j] -= eps
        h[:, j] = -(d.raw_forces(xp.reshape(-1, 2)) - d.raw_forces(xm.reshape(-1, 2))).ravel() / (2 * eps)
    return h


@pytest.mark.parametrize("case", ["periodic", "free_line_tension", "hex_types"])
def test_hessian_matches_finite_differences_of_forces(case):
    if case == "periodic":
        t = _heterogeneous(generate.periodic_voronoi(30, seed=1), 0)
    elif case == "free_line_tension":
        t = _heterogeneous(generate.voronoi_patch(20, seed=2), 1, line_tension=True)
    else:  # two cell types with K_A 1e-2 vs 1e2: an interface between very different cells
        t = generate.hexagonal(4, 4, noise=0.1, seed=3)
        types = generate.assign_types(t.n_cells, 2, seed=3)
        t = t.replace(K_A=np.where(types == 0, 1e-2, 1e2), A0=np.where(types == 0, 0.7, 1.3))
    h = hessian(t).toarray()
    h_fd = _fd_hessian(t)
    assert np.max(np.abs(h - h_fd)) <= 1e-6 * np.max(np.abs(h))
    assert np.allclose(h, h.T, rtol=0, atol=1e-12 * np.max(np.abs(h)))


def test_hessian_couples_only_vertices_of_one_cell():
    t = generate.periodic_voronoi(20, seed=4)
    h = hessian(t).tocoo()
    same = set()
    for cell in t.cells:
        for a in cell:
            for b in cell:
                same.add((int(a), int(b)))
    pairs = {(int(r) // 2, int(c) // 2) for r, c in zip(h.row, h.col)}
    assert pairs <= same


def test_velocity_jacobian_holds_fixed_border_rows():
    t = generate.voronoi_patch(15, seed=5).replace(border="fixed")
    d = t.dynamics()
    j = HessianBuilder(d).velocity_jacobian(np.array(t.vertices)).toarray()
    b = t.border_vertices
    assert np.all(j[2 * b] == 0) and np.all(j[2 * b + 1] == 0)
    bulk = np.setdiff1d(np.arange(t.n_vertices), b)
    assert np.max(np.abs(j[2 * bulk])) > 0


def _minimise(t, gamma=0.0):
    """Energy minimum over vertex positions at affine simple shear gamma (independent of the
    Hessian: L-BFGS on energy and forces of the exact kernels)."""
    d = t.dynamics()
    f = np.empty_like(t.vertices)
    x0 = np.array(t.vertices)

    def fg(u):
        e = affine_state(d, u.reshape(-1, 2), gamma, f)
        # forces in the sheared frame -> gradient in the unsheared coordinates
        g = -f.copy()
        g[:, 1] += gamma * g[:, 0]
        return e, g.ravel()

    r = so.minimize(fg, x0.ravel(), jac=True, method="L-BFGS-B",
                    options=dict(gtol=1e-12, ftol=1e-15, maxiter=20000, maxcor=30))
    return r.fun, r.x.reshape(-1, 2)


def test_shear_modulus_matches_relaxation_under_shear():
    t = generate.hexagonal(4, 4, p0=3.5, noise=0.1, seed=1)
    _, x = _minimise(t)
    t = t.replace(vertices=x)
    g = shear_modulus(t)
    s = 2e-3
    e = [_minimise(t, gm)[0] for gm in (-s, 0.0, s)]
    box = t.box
    g_relaxed = (e[0] - 2 * e[1] + e[2]) / s**2 / (box[0] * box[1])
    assert g > 0.05
    assert g == pytest.approx(g_relaxed, rel=2e-3)


def test_soft_modes_of_a_relaxed_periodic_tissue():
    t = generate.hexagonal(4, 4, p0=3.5, noise=0.1, seed=2)
    _, x = _minimise(t)
    w, modes = soft_modes(t.replace(vertices=x), k=4)
    scale = np.max(np.abs(w))
    assert np.all(np.abs(w[:2]) < 1e-5 * scale)  # the two translations
    assert w[2] > 1e-6  # nothing else is floppy in a solid honeycomb
    tr = modes[:2].reshape(2, -1, 2)
    # the zero modes are uniform translations: every vertex moves the same way
    assert np.allclose(tr - tr.mean(axis=1, keepdims=True), 0, atol=1e-6)


def _relaxed(t):
    r = vmenv.relax(t, ftol=1e-10, t1=False)
    assert r.converged
    return r.tissue


def test_pure_shear_modulus_matches_the_finite_strain_one_on_a_disordered_tissue():
    """The Hessian's linear response to a pure shear against finite pure shears, each relaxed
    (an independent path: no Hessian).  A 16-cell Voronoi tissue is anisotropic, so the simple
    shear modulus (another component of the elastic tensor) differs from both."""
    t = _relaxed(generate.periodic_voronoi(16, seed=3, lloyd=2, p0=3.6))
    g_pure = shear_modulus(t, shear="pure")
    g_finite = finite_strain_shear_modulus(t, strain=1e-3, ftol=1e-10)
    assert g_finite.converged
    assert g_pure == pytest.approx(g_finite.G, rel=1e-4)
    assert abs(shear_modulus(t) - g_pure) > 0.05 * g_pure


def test_simple_and_pure_shear_moduli_agree_on_a_regular_honeycomb():
    """A regular honeycomb is elastically isotropic: every shear gives the same modulus."""
    t = _relaxed(generate.hexagonal(4, 4, p0=3.6))
    assert shear_modulus(t, shear="pure") == pytest.approx(shear_modulus(t), rel=1e-6)
    with pytest.raises(ValueError, match="shear must be one of"):
        shear_modulus(t, shear="twist")


def _blocks(t):
    d = t.dynamics()
    d.update_geometry(np.array(t.vertices, dtype=np.float64))
    out = np.empty((t.n_vertices, 2, 2))
    kh.diagonal_blocks(d.ptr, d.he_edge, d.he_sign, d.edges, d.ev, d.area, d.perim, d.ka, d.target_areas(), d.kl,
                       d.l0, d.ext, d.use_ext, out)
    return out


@pytest.mark.parametrize("case", ["periodic", "free_line_tension"])
def test_diagonal_blocks_are_the_hessians(case):
    if case == "periodic":
        t = _heterogeneous(generate.periodic_voronoi(30, seed=1), 0)
    else:
        t = _heterogeneous(generate.voronoi_patch(20, seed=2), 1, line_tension=True)
    h = hessian(t).toarray()
    ref = np.array([h[2 * v:2 * v + 2, 2 * v:2 * v + 2] for v in range(t.n_vertices)])
    got = _blocks(t)
    assert np.max(np.abs(got - ref)) <= 1e-12 * np.max(np.abs(ref))


def test_block_preconditioner_is_the_positive_definite_inverse_of_the_blocks():
    # far from a minimum (random targets): some blocks are indefinite
    t = _heterogeneous(generate.periodic_voronoi(30, seed=4), 3)
    blocks = _blocks(t)
    lam = np.linalg.eigvalsh(blocks)
    assert np.any(lam < 0), "the scene should have indefinite blocks"
    d = t.dynamics()
    d.update_geometry(np.array(t.vertices, dtype=np.float64))
    mesh, params, scratch = d.kernel_tables()
    held = np.array([3], dtype=np.int64)
    floor_rel = 1e-3
    pinv = np.empty((t.n_vertices, 3))
    kl.block_preconditioner(mesh, params, scratch, held, np.empty_like(blocks), pinv, floor_rel)
    floor = floor_rel * np.mean(np.abs(blocks[:, 0, 0]) + np.abs(blocks[:, 1, 1])) / 2
    w, v = np.linalg.eigh(blocks)
    ref = np.einsum("nij,nj,nkj->nik", v, 1.0 / np.maximum(np.abs(w), floor), v)
    ref[held] = 0.0
    got = np.stack([pinv[:, 0], pinv[:, 1], pinv[:, 1], pinv[:, 2]], axis=1).reshape(-1, 2, 2)
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12 * np.max(np.abs(ref)))
    spd = np.all(w > floor, axis=1)
    spd[held] = False
    assert spd.sum() > 10
    eye = np.broadcast_to(np.eye(2), (spd.sum(), 2, 2))
    np.testing.assert_allclose(np.einsum("nij,njk->nik", got[spd], blocks[spd]), eye, atol=1e-9)
