"""Layer 1: numba kernels for a tissue on a sphere of radius R (arrays in, arrays out).

Vertices ``verts (Nv, 3)``; the same CSR / edge tables as the planar kernels
(:mod:`vmenv.kernels.mesh`): ``edges (Ne, 2)``, ``edge_cells (Ne, 2)`` (left and right of
i->j seen from outside), ``ptr, idx, he_edge, he_sign``.  Cells are counter-clockwise seen
from outside the sphere.

Two geometries (paper, section "Curved tissues"):

- ``planar`` (local planar approximation): edge length = chord ``|r_j - r_i|``; cell area
  ``A_c = n_c . S_c`` with ``S_c = 1/2 sum_k r_k x r_k+1`` (the vector area, independent of
  the origin) and ``n_c = R_c/|R_c|`` the cell-centre normal, ``R_c`` the mean of the cell's
  vertices.  This energy depends on the full 3D positions.
- ``girard`` (exact): geodesic lengths ``R * angle(r_i, r_j)``; the area of the geodesic
  polygon, ``R^2 * sum of the signed solid angles of the fan (n_c, r_k, r_k+1)``, which is
  Girard's ``R^2 (sum of angles - (n - 2) pi)`` computed without angles (Van Oosterom and
  Strackee's formula).  It depends on the directions ``r/|r|`` only.

Forces:

- ``planar_gradient``: the exact -dE/dr of the planar-approximation energy, including the
  derivative of ``n_c`` (which the paper's estimate neglects).
- ``edge_forces``: per edge, ``F_ij = (P_l - P_r)/2 * w_ij * t_ij x r_i + T_ij t_ij`` with
  ``t_ij`` the unit geodesic tangent at r_i towards r_j.  With ``w = 2 R tan(l/2R)`` this is
  the exact gradient of the Girard energy (a vertex moved by ``d`` along the sphere sweeps
  ``R tan(l/2R) d`` of each adjacent geodesic edge); with ``w = l`` (geodesic length) it is
  the paper's quasi-spherical pressure force (eq. FP-sphere).  Either way the pressures enter
  only as differences across edges, so the gauge symmetry holds to round-off.

As in :mod:`vmenv.kernels.mesh`, ``error_model="numpy"`` makes 1/0 an inf: a zero-length edge
reaches the validity flags (its cells INVALID) instead of raising ZeroDivisionError.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .mesh import INVALID, NONCONVEX, OK, polygon_is_simple

W_GEODESIC, W_GIRARD = 0, 1


@njit(cache=True, error_model="numpy")
def _unit(verts, i):
    x = verts[i, 0]
    y = verts[i, 1]
    z = verts[i, 2]
    n = math.sqrt(x * x + y * y + z * z)
    return x / n, y / n, z / n, n


@njit(cache=True, error_model="numpy")
def edge_lengths(verts, radius, edges, planar, ev):
    """ev[e] = (chord, geodesic length, length used by the model, 1 / that length).

    The geodesic angle is ``2 asin(|u_j - u_i| / 2)`` of the unit vectors: accurate for the
    short edges that trigger T1s, where ``acos`` of a dot product loses half the digits.
    """
    for e in range(edges.shape[0]):
        i = edges[e, 0]
        j = edges[e, 1]
        dx = verts[j, 0] - verts[i, 0]
        dy = verts[j, 1] - verts[i, 1]
        dz = verts[j, 2] - verts[i, 2]
        chord = math.sqrt(dx * dx + dy * dy + dz * dz)
        ax, ay, az, _ = _unit(verts, i)
        bx, by, bz, _ = _unit(verts, j)
        cx = bx - ax
        cy = by - ay
        cz = bz - az
        half = 0.5 * math.sqrt(cx * cx + cy * cy + cz * cz)
        geo = 2.0 * radius * math.asin(min(half, 1.0))
        ln = chord if planar else geo
        ev[e, 0] = chord
        ev[e, 1] = geo
        ev[e, 2] = ln
        ev[e, 3] = 1.0 / ln if ln > 0.0 else math.inf


@njit(cache=True, error_model="numpy")
def _cell_frame(verts, idx, h0, h1):
    """Cell centre R_c (mean of the vertices), |R_c| and an orthonormal frame (e1, e2, n)
    with e1 x e2 = n = R_c / |R_c|."""
    m = h1 - h0
    cx = 0.0
    cy = 0.0
    cz = 0.0
    for h in range(h0, h1):
        k = idx[h]
        cx += verts[k, 0]
        cy += verts[k, 1]
        cz += verts[k, 2]
    cx /= m
    cy /= m
    cz /= m
    rc = math.sqrt(cx * cx + cy * cy + cz * cz)
    nx = cx / rc
    ny = cy / rc
    nz = cz / rc
    # e1 = normalise(a x n) with a the coordinate axis least aligned with n
    if abs(nx) <= abs(ny) and abs(nx) <= abs(nz):
        ex, ey, ez = 0.0, -nz, ny
    elif abs(ny) <= abs(nz):
        ex, ey, ez = nz, 0.0, -nx
    else:
        ex, ey, ez = -ny, nx, 0.0
    en = math.sqrt(ex * ex + ey * ey + ez * ez)
    ex /= en
    ey /= en
    ez /= en
    fx = ny * ez - nz * ey
    fy = nz * ex - nx * ez
    fz = nx * ey - ny * ex
    return cx, cy, cz, rc, nx, ny, nz, ex, ey, ez, fx, fy, fz


@njit(cache=True, error_model="numpy")
def _vector_area(verts, idx, h0, h1, cx, cy, cz):
    """S_c = 1/2 sum_k (r_k - R_c) x (r_k+1 - R_c) (origin at the centre for accuracy)."""
    sx = 0.0
    sy = 0.0
    sz = 0.0
    for h in range(h0, h1):
        a = idx[h]
        b = idx[h + 1] if h + 1 < h1 else idx[h0]
        ax = verts[a, 0] - cx
        ay = verts[a, 1] - cy
        az = verts[a, 2] - cz
        bx = verts[b, 0] - cx
        by = verts[b, 1] - cy
        bz = verts[b, 2] - cz
        sx += ay * bz - az * by
        sy += az * bx - ax * bz
        sz += ax * by - ay * bx
    return 0.5 * sx, 0.5 * sy, 0.5 * sz


@njit(cache=True, error_model="numpy")
def _girard_area(verts, idx, h0, h1, nx, ny, nz, radius):
    """R^2 * sum of signed solid angles of the triangles (n, u_k, u_k+1)."""
    omega = 0.0
    for h in range(h0, h1):
        a = idx[h]
        b = idx[h + 1] if h + 1 < h1 else idx[h0]
        ax, ay, az, _ = _unit(verts, a)
        bx, by, bz, _ = _unit(verts, b)
        # n . (a x b) = n . ((a - n) x (b - n)): differences keep small cells accurate
        px = ax - nx
        py = ay - ny
        pz = az - nz
        qx = bx - nx
        qy = by - ny
        qz = bz - nz
        num = nx * (py * qz - pz * qy) + ny * (pz * qx - px * qz) + nz * (px * qy - py * qx)
        den = 1.0 + (nx * ax + ny * ay + nz * az) + (nx * bx + ny * by + nz * bz) + (ax * bx + ay * by + az * bz)
        omega += 2.0 * math.atan2(num, den)
    return radius * radius * omega


@njit(cache=True, error_model="numpy")
def cell_pass(verts, radius, ptr, idx, he_edge, ev, planar, area, perim, flags):
    """Areas, perimeters and validity flags of every cell; returns the number flagged.

    Validity is judged on the gnomonic projection of the cell onto the plane tangent at its
    centre direction, which maps geodesics to straight lines: INVALID when a vertex is not in
    the centre's hemisphere, an edge has zero length, or the area (model or projected) is not
    > 0 (clockwise seen from outside); NONCONVEX when the projection turns right somewhere
    or winds more than once (then :func:`bad_cells` decides); else OK.
    """
    nflag = 0
    for c in range(ptr.shape[0] - 1):
        h0 = ptr[c]
        h1 = ptr[c + 1]
        cx, cy, cz, rc, nx, ny, nz, ex, ey, ez, fx, fy, fz = _cell_frame(verts, idx, h0, h1)
        if planar:
            sx, sy, sz = _vector_area(verts, idx, h0, h1, cx, cy, cz)
            a = nx * sx + ny * sy + nz * sz
        else:
            a = _girard_area(verts, idx, h0, h1, nx, ny, nz, radius)
        p = 0.0
        short = False
        for h in range(h0, h1):
            ln = ev[he_edge[h], 2]
            p += ln
            if not ln > 0.0:
                short = True
        area[c] = a
        perim[c] = p
        # gnomonic walk: convexity, winding and projected area
        behind = False
        convex = True
        wraps = 0
        a2 = 0.0
        k = idx[h1 - 1]
        ux, uy, uz, _ = _unit(verts, k)
        d = ux * nx + uy * ny + uz * nz
        if not d > 0.0:
            behind = True
            d = 1.0
        x0 = (ux * ex + uy * ey + uz * ez) / d
        y0 = (ux * fx + uy * fy + uz * fz) / d
        k = idx[h1 - 2] if h1 - h0 >= 2 else k
        ux, uy, uz, _ = _unit(verts, k)
        dd = ux * nx + uy * ny + uz * nz
        if not dd > 0.0:
            dd = 1.0
        qx = x0 - (ux * ex + uy * ey + uz * ez) / dd
        qy = y0 - (ux * fx + uy * fy + uz * fz) / dd
        xp = x0
        yp = y0
        for h in range(h0, h1):
            k = idx[h]
            ux, uy, uz, _ = _unit(verts, k)
            d = ux * nx + uy * ny + uz * nz
            if not d > 0.0:
                behind = True
                d = 1.0
            x = (ux * ex + uy * ey + uz * ez) / d
            y = (ux * fx + uy * fy + uz * fz) / d
            dx = x - xp
            dy = y - yp
            a2 += xp * y - yp * x
            if qx * dy - qy * dx <= 0.0:
                convex = False
            if qy < 0.0 and dy >= 0.0:
                wraps += 1
            qx = dx
            qy = dy
            xp = x
            yp = y
        if behind or short or not (a > 0.0) or not (a2 > 0.0) or not math.isfinite(p):
            flags[c] = INVALID
            nflag += 1
        elif not convex or wraps != 1:
            flags[c] = NONCONVEX
            nflag += 1
        else:
            flags[c] = OK
    return nflag


@njit(cache=True, error_model="numpy")
def geometry(verts, radius, edges, ptr, idx, he_edge, planar, ev, area, perim, flags):
    """Edge lengths, areas, perimeters and flags; returns the number of flagged cells."""
    edge_lengths(verts, radius, edges, planar, ev)
    return cell_pass(verts, radius, ptr, idx, he_edge, ev, planar, area, perim, flags)


@njit(cache=True, error_model="numpy")
def bad_cells(verts, ptr, idx, flags):
    """Cells that are INVALID, or NONCONVEX with a self-intersecting gnomonic projection."""
    nc = ptr.shape[0] - 1
    out = np.empty(nc, dtype=np.int64)
    nbad = 0
    m = 0
    for c in range(nc):
        m = max(m, ptr[c + 1] - ptr[c])
    pts = np.empty((m + 1, 2))
    for c in range(nc):
        if flags[c] == OK:
            continue
        if flags[c] == INVALID:
            out[nbad] = c
            nbad += 1
            continue
        h0 = ptr[c]
        h1 = ptr[c + 1]
        n = h1 - h0
        cx, cy, cz, rc, nx, ny, nz, ex, ey, ez, fx, fy, fz = _cell_frame(verts, idx, h0, h1)
        for k in range(n):
            ux, uy, uz, _ = _unit(verts, idx[h0 + k])
            d = ux * nx + uy * ny + uz * nz
            pts[k, 0] = (ux * ex + uy * ey + uz * ez) / d
            pts[k, 1] = (ux * fx + uy * fy + uz * fz) / d
        if not polygon_is_simple(pts, n):
            out[nbad] = c
            nbad += 1
    return out[:nbad]


@njit(cache=True, error_model="numpy")
def planar_gradient(verts, ptr, idx, edges, edge_cells, ev, hp, tc, out):
    """out = -dE/dr of the local-planar-approximation energy, full 3D (not projected).

    Pressure part, per cell: ``P_c dA_c/dr_i`` with
    ``dA_c/dr_i = 1/2 (r_i+1 - r_i-1) x n_c + (S_c - (n_c . S_c) n_c) / (m |R_c|)``; the
    second term is the turn of ``n_c`` as r_i moves the centre.  Tension part, per edge:
    ``T_ij (r_j - r_i)/|r_j - r_i|`` at i (chord lengths).  hp = P/2, tc = K_L (L - L0).
    """
    out[:] = 0.0
    for c in range(ptr.shape[0] - 1):
        h0 = ptr[c]
        h1 = ptr[c + 1]
        m = h1 - h0
        cx, cy, cz, rc, nx, ny, nz, ex, ey, ez, fx, fy, fz = _cell_frame(verts, idx, h0, h1)
        sx, sy, sz = _vector_area(verts, idx, h0, h1, cx, cy, cz)
        sn = nx * sx + ny * sy + nz * sz
        g = 1.0 / (m * rc)
        tx = (sx - sn * nx) * g
        ty = (sy - sn * ny) * g
        tz = (sz - sn * nz) * g
        p = 2.0 * hp[c]
        for h in range(h0, h1):
            i = idx[h]
            a = idx[h - 1] if h > h0 else idx[h1 - 1]
            b = idx[h + 1] if h + 1 < h1 else idx[h0]
            dx = 0.5 * (verts[b, 0] - verts[a, 0])
            dy = 0.5 * (verts[b, 1] - verts[a, 1])
            dz = 0.5 * (verts[b, 2] - verts[a, 2])
            out[i, 0] += p * (dy * nz - dz * ny + tx)
            out[i, 1] += p * (dz * nx - dx * nz + ty)
            out[i, 2] += p * (dx * ny - dy * nx + tz)
    for e in range(edges.shape[0]):
        cl = edge_cells[e, 0]
        cr = edge_cells[e, 1]
        t = tc[cl] + (tc[cr] if cr >= 0 else 0.0)
        i = edges[e, 0]
        j = edges[e, 1]
        w = t / ev[e, 0]
        for k in range(3):
            d = w * (verts[j, k] - verts[i, k])
            out[i, k] += d
            out[j, k] -= d


@njit(cache=True, error_model="numpy")
def _tangent_towards(verts, i, j):
    """Unit geodesic tangent at r_i towards r_j, and the unit radial u_i.

    Built from the difference r_j - r_i (accurate for short edges) with its radial part at
    r_i removed."""
    ux, uy, uz, _ = _unit(verts, i)
    dx = verts[j, 0] - verts[i, 0]
    dy = verts[j, 1] - verts[i, 1]
    dz = verts[j, 2] - verts[i, 2]
    dn = dx * ux + dy * uy + dz * uz
    dx -= dn * ux
    dy -= dn * uy
    dz -= dn * uz
    n = math.sqrt(dx * dx + dy * dy + dz * dz)
    return dx / n, dy / n, dz / n, ux, uy, uz


@njit(cache=True, error_model="numpy")
def edge_forces(verts, radius, edges, edge_cells, ev, hp, tc, weight, exact_scale, out):
    """out = sum over edges of ``(P_l - P_r)/2 * w * t x u + T t`` at both ends.

    weight: W_GEODESIC (w = geodesic length, the quasi-spherical force) or W_GIRARD
    (w = 2 R tan(l / 2R), the exact gradient of the Girard energy).  exact_scale multiplies
    the force at r_i by R/|r_i|, the chain rule of an energy of the directions only, so that
    the result is the exact 3D gradient also off the sphere.
    """
    out[:] = 0.0
    for e in range(edges.shape[0]):
        cl = edge_cells[e, 0]
        cr = edge_cells[e, 1]
        if cr >= 0:
            dp = hp[cl] - hp[cr]
            t = tc[cl] + tc[cr]
        else:
            dp = hp[cl]
            t = tc[cl]
        geo = ev[e, 1]
        if weight == W_GIRARD:
            w = 2.0 * radius * math.tan(0.5 * geo / radius)
        else:
            w = geo
        pw = dp * w
        i = edges[e, 0]
        j = edges[e, 1]
        for end in range(2):
            a = i if end == 0 else j
            b = j if end == 0 else i
            sgn = 1.0 if end == 0 else -1.0
            tx, ty, tz, ux, uy, uz, = _tangent_towards(verts, a, b)
            # t x u points away from the left cell of a->b (seen from outside)
            nx = ty * uz - tz * uy
            ny = tz * ux - tx * uz
            nz = tx * uy - ty * ux
            s = 1.0
            if exact_scale:
                s = radius / math.sqrt(verts[a, 0] ** 2 + verts[a, 1] ** 2 + verts[a, 2] ** 2)
            out[a, 0] += s * (sgn * pw * nx + t * tx)
            out[a, 1] += s * (sgn * pw * ny + t * ty)
            out[a, 2] += s * (sgn * pw * nz + t * tz)


@njit(cache=True, error_model="numpy")
def tangent_project(verts, f):
    """f -= (f . u) u at every vertex, u = r/|r| (in place)."""
    for i in range(verts.shape[0]):
        ux, uy, uz, _ = _unit(verts, i)
        d = f[i, 0] * ux + f[i, 1] * uy + f[i, 2] * uz
        f[i, 0] -= d * ux
        f[i, 1] -= d * uy
        f[i, 2] -= d * uz


@njit(cache=True, error_model="numpy")
def to_sphere(verts, radius, out):
    """out = R r / |r| (vertices put back on the sphere)."""
    for i in range(verts.shape[0]):
        ux, uy, uz, _ = _unit(verts, i)
        out[i, 0] = radius * ux
        out[i, 1] = radius * uy
        out[i, 2] = radius * uz
