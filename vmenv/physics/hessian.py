"""Layer 4: the sparse analytic Hessian of the energy and what it serves: the Jacobian of
the stiff integrator (:mod:`vmenv.dynamics.stiff`) and rigidity (shear modulus, soft modes).

Degrees of freedom are ordered ``(x_0, y_0, x_1, y_1, ...)``, i.e. ``verts.ravel()``.
The Hessian couples only vertices of the same cell (and the two ends of a border edge under
line tension), so its pattern is fixed by the topology: :class:`HessianBuilder` computes the
CSR pattern once and refills its values at each state in one numba pass.

The zero-average-pressure gauge (``zpg=True`` dynamics) adds a rank-one term that vanishes
exactly in periodic, fixed and driven tissues (the cell areas around a bulk vertex sum to a
constant); it is left out, so with a free border and zpg the matrix is the Hessian of the
fixed-target energy (an approximate Jacobian, which a W-method tolerates).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..errors import InputError
from ..kernels import hessian as kh
from ..kernels import mesh as km


class HessianBuilder:
    """Hessian of one :class:`vmenv.geometry.planar.Dynamics` (one topology) at any vertex state."""

    def __init__(self, dyn):
        dyn.require("has_hessian", "the Hessian")
        self.dyn = dyn
        topo = dyn.topo
        self.ext_edges = (np.ascontiguousarray(topo.border_edge_ids, dtype=np.int64) if dyn.use_ext
                          else np.zeros(0, dtype=np.int64))
        m = kh.n_entries(topo.ptr, self.ext_edges.shape[0])
        rows = np.empty(m, dtype=np.int64)
        cols = np.empty(m, dtype=np.int64)
        kh.hessian_pattern(topo.ptr, topo.idx, topo.edges, self.ext_edges, rows, cols)
        n = 2 * dyn.tissue.n_vertices
        self.n = n
        key = rows * n + cols
        uniq, slot = np.unique(key, return_inverse=True)
        self.slot = slot.astype(np.int64)
        indptr = np.zeros(n + 1, dtype=np.int64)
        np.add.at(indptr, uniq // n + 1, 1)
        self.indptr = np.cumsum(indptr)
        self.indices = (uniq % n).astype(np.int32 if n < 2**31 else np.int64)
        self.vals = np.empty(m)
        self.data = np.empty(uniq.size)
        # rows of fixed or driven border vertices: their velocity does not depend on the state
        c = dyn.constrained
        self.held_dofs = (np.zeros(0, dtype=np.int64) if c is None or c.size == 0
                          else np.concatenate([2 * c, 2 * c + 1]))

    def hessian(self, verts, *, evaluated=False):
        """d2E/dr2 at verts as CSR (n, n); evaluated=True reuses the dynamics' last geometry."""
        d = self.dyn
        if not evaluated:
            d.update_geometry(verts)
        a0 = d.target_areas()
        kh.hessian_values(d.ptr, d.he_edge, d.he_sign, d.edges, d.ev, d.area, d.perim, d.ka, a0, d.kl, d.l0,
                          d.ext, self.ext_edges, self.vals)
        kh.scatter_add(self.vals, self.slot, self.data)
        return sp.csr_matrix((self.data.copy(), self.indices, self.indptr), shape=(self.n, self.n))

    def velocity_jacobian(self, verts, *, evaluated=False):
        """d(velocity)/dr = -H / gamma, with zero rows for held border vertices."""
        j = self.hessian(verts, evaluated=evaluated)
        j.data *= -1.0 / self.dyn.gamma
        if self.held_dofs.size:
            keep = np.ones(self.n)
            keep[self.held_dofs] = 0.0
            j = sp.diags(keep) @ j
        return j.tocsr()


def hessian(t, verts=None):
    """Sparse analytic Hessian d2E/dr2 (CSR, 2 Nv x 2 Nv) of tissue t (at verts if given)."""
    d = t.dynamics()
    return HessianBuilder(d).hessian(t.vertices if verts is None else np.asarray(verts, dtype=np.float64))


def soft_modes(t, k=6):
    """The k lowest eigenvalues of the Hessian and their modes, shape (k,) and (k, Nv, 2).

    Zero modes: the two translations of a periodic tissue (three rigid motions of a free one),
    plus any floppy modes of an under-constrained tissue.  Dense for small tissues, shift-invert
    Lanczos otherwise.
    """
    h = hessian(t)
    n = h.shape[0]
    k = int(min(k, n - 1))
    if n <= 1500:
        w, v = np.linalg.eigh(h.toarray())
        w, v = w[:k], v[:, :k]
    else:
        from scipy.sparse.linalg import eigsh

        scale = abs(h.diagonal()).mean()
        w, v = eigsh(h.tocsc(), k=k, sigma=-1e-6 * scale, which="LM")
        order = np.argsort(w)
        w, v = w[order], v[:, order]
    return w, v.T.reshape(k, -1, 2)


SHEARS = ("simple", "pure")


def _sheared(d, verts, gamma, shear="simple"):
    """Vertices and periodic image shifts under an affine area-preserving shear of the box:
    simple, x -> x + gamma y, or pure, x -> e^gamma x, y -> e^-gamma y."""
    s = np.array(d.shifts, dtype=np.float64)
    if shear == "pure":
        m = np.exp([gamma, -gamma])
        return verts * m, s * m
    v = verts.copy()
    v[:, 0] += gamma * verts[:, 1]
    s[:, 0] += gamma * d.shifts[:, 1]
    return v, s


def affine_state(d, verts, gamma, out, shear="simple"):
    """Energy of the dynamics ``d`` at ``verts`` under the affine shear ``gamma`` (``shear``:
    "simple" or "pure") of the periodic box (its forces into ``out``): the affine derivatives
    of :func:`shear_modulus`."""
    v, s = _sheared(d, verts, gamma, shear)
    km.evaluate(v, d.edges, s, d.edge_cells, d.ptr, d.he_edge, d.he_sign, d.ka, d.a0, d.kl, d.l0, d.ext,
                d.use_ext, False, d.ev, d.area, d.perim, d.flags, d.hp, d.tc, out)
    return km.energy_from(d.area, d.perim, d.ka, d.a0, d.kl, d.l0, d.ev, d.ext, d.use_ext)


def shear_modulus(t, *, strain_step=1e-4, shear="simple"):
    """Static shear modulus of a periodic tissue at mechanical equilibrium.

    ``G = (d2E/dgamma2 |affine - Xi^T H^+ Xi) / (Lx Ly)`` with ``Xi = d2E/dr dgamma`` (the
    force each vertex feels under an affine shear): the affine response minus the non-affine
    relaxation.  The affine derivatives are central differences in the strain (exact
    kernels, step ``strain_step``); ``H^+`` is applied by a sparse solve on the complement of
    the translations.  Meaningful only at a force-balanced state (use :func:`vmenv.relax`);
    a floppy tissue gives G ~ 0 (or slightly negative from round-off).

    shear : "simple" (x -> x + gamma y: the modulus C_xyxy) or "pure" (x -> e^g x,
        y -> e^-g y: (C_xxxx - 2 C_xxyy + C_yyyy) / 4, what
        :func:`vmenv.rigidity.finite_strain_shear_modulus` measures).  The two agree for an
        isotropic network (a regular honeycomb); a small disordered tissue is anisotropic,
        and they differ by tens of percent there.
    """
    if not t.periodic:
        raise InputError("shear_modulus needs a periodic tissue (the shear is applied to the box)")
    if shear not in SHEARS:
        raise InputError(f"shear must be one of {SHEARS}, got {shear!r}")
    from scipy.sparse.linalg import spsolve

    d = t.dynamics()
    x = np.array(t.vertices, dtype=np.float64)
    f_p = np.empty_like(x)
    f_m = np.empty_like(x)
    h = strain_step
    e_p = affine_state(d, x, h, f_p, shear)
    e_m = affine_state(d, x, -h, f_m, shear)
    e_0 = affine_state(d, x, 0.0, np.empty_like(x), shear)
    d2e = (e_p - 2.0 * e_0 + e_m) / h**2
    xi = -((f_p - f_m) / (2.0 * h)).ravel()  # d(grad E)/dgamma
    xi = xi.reshape(-1, 2)
    xi -= xi.mean(axis=0)  # translations carry no energy; keep the solve on their complement
    xi = xi.ravel()
    hm = HessianBuilder(d).hessian(x)
    # pin one vertex: removes the two translation zero modes without changing the response
    n = hm.shape[0]
    free = np.arange(2, n)
    sol = np.zeros(n)
    sol[free] = spsolve(hm[free][:, free].tocsc(), xi[free])
    box = t.box
    # a pure shear of strain g has energy density 2 G g^2, a simple one G g^2 / 2
    per_strain2 = 4.0 if shear == "pure" else 1.0
    return float((d2e - xi @ sol) / (per_strain2 * box[0] * box[1]))
