"""Compiled kernels of the polygon face model (numba), one face at a time, with the numpy forms of
``polygons`` as their reference (``tests/test_core_polykernels.py`` runs both).

  polygon_normals(P)                        unit area vectors (Newell)
  planarity(P)                              max vertex distance to the least-squares plane
  rotate_toward(T, m, n, fraction)          ``solve.rotate_toward`` (the normal pull)
  keep_twist(T, Xf, m, w)                   targets that keep a share of the faces' twist
  face_frames(P)                            centroid, centred vertices, normal
  pair_distance(A, normal, B, oriented)     D and code of paired rows (face i, class i)
  distance_matrix(A, normal, B, oriented)   D and code of every face against every class
  place(A, normal, B, code, oriented)       the placed class of a given correspondence
  placed_gap(A, normal, B, code, oriented)  its max vertex distance (a bound of the panel gap)
  best_placement(A, normal, B, ...)         the placement of smallest gap over correspondences
  aligned_members(A, normal, B, code, ...)  faces in their class's frame (the Procrustes step)
  pair_distances_sorted(P)                  the pruning keys
  nearest_class(A, normal, B, ...)          exact nearest class by D (the pruned search)
  fit_canonical(...)                        ``polygons.fit_canonical`` over the kernels above

The arithmetic is that of ``polygons`` (its module docstring: correspondences, the trace of the
best rotation, the panel side, the frame of a placement); the first best correspondence wins, and
ties between classes go to the lower class index, as there.  Importing this module needs numba
(``kernels.AVAILABLE``); ``backend`` chooses between the two forms.
"""
from __future__ import annotations

import numpy as np

from . import polygons as _ref
from .kernels import njit, njit_inline

_TINY = 1e-300


@njit_inline
def _side(B, j):
    """+1 for a counter-clockwise class polygon B[j], -1 for a clockwise one (``_panel_side``)."""
    n = B.shape[1]
    s = 0.0
    for v in range(n):
        w = (v + 1) % n
        s += B[j, v, 0] * B[j, w, 1] - B[j, w, 0] * B[j, v, 1]
    return -1.0 if 0.5 * s < 0 else 1.0


@njit_inline
def _sigma(s, v, n):
    """Class vertex matched to face vertex v by correspondence s (cyclic, then reversed)."""
    if s < n:
        t = v + s
        return t - n if t >= n else t
    t = s - n - v
    return t + n if t < 0 else t


@njit_inline
def _pq(A, i, B, j, s):
    """p, q (six numbers) of face A[i] and class B[j] under correspondence s."""
    n = A.shape[1]
    px = py = pz = qx = qy = qz = 0.0
    for v in range(n):
        t = _sigma(s, v, n)
        bx = B[j, t, 0]
        by = B[j, t, 1]
        ax, ay, az = A[i, v, 0], A[i, v, 1], A[i, v, 2]
        px += bx * ax
        py += bx * ay
        pz += bx * az
        qx += by * ax
        qy += by * ay
        qz += by * az
    return px, py, pz, qx, qy, qz


@njit_inline
def _norm2(A, i):
    s = 0.0
    for v in range(A.shape[1]):
        for c in range(A.shape[2]):
            s += A[i, v, c] * A[i, v, c]
    return s


@njit_inline
def _trace_one(A, i, B, j, s, nx, ny, nz, oriented):
    """The trace of the best rotation of class B[j] onto face A[i] by correspondence s (with the
    panel facing (nx, ny, nz) when oriented)."""
    px, py, pz, qx, qy, qz = _pq(A, i, B, j, s)
    cx = py * qz - pz * qy
    cy = pz * qx - px * qz
    cz = px * qy - py * qx
    c = np.sqrt(cx * cx + cy * cy + cz * cz)
    if oriented and cx * nx + cy * ny + cz * nz < 0:
        c = -c
    return np.sqrt(max(px * px + py * py + pz * pz + qx * qx + qy * qy + qz * qz + 2 * c, 0.0))


@njit_inline
def _trace_best(A, i, B, j, nx, ny, nz, oriented):
    """The best trace over the allowed correspondences and its (first) correspondence."""
    n = A.shape[1]
    best = -1.0
    code = 0
    for s in range(n if oriented else 2 * n):
        t = _trace_one(A, i, B, j, s, nx, ny, nz, oriented)
        if t > best:
            best = t
            code = s
    return best, code


@njit_inline
def _dist_one(A, i, nrm, B, j, oriented):
    """D and code of face A[i] against class B[j]."""
    sg = _side(B, j)
    best, code = _trace_best(A, i, B, j, nrm[i, 0] * sg, nrm[i, 1] * sg, nrm[i, 2] * sg, oriented)
    return max(_norm2(A, i) + _norm2(B, j) - 2 * best, 0.0), code


@njit
def _pair_distance(A, nrm, B, oriented):
    f = A.shape[0]
    D = np.empty(f)
    code = np.empty(f, np.int64)
    for i in range(f):
        D[i], code[i] = _dist_one(A, i, nrm, B, i, oriented)
    return D, code


@njit
def _distance_matrix(A, nrm, B, oriented):
    f, k = A.shape[0], B.shape[0]
    D = np.empty((f, k))
    code = np.empty((f, k), np.int64)
    for i in range(f):
        for j in range(k):
            D[i, j], code[i, j] = _dist_one(A, i, nrm, B, j, oriented)
    return D, code


@njit_inline
def _frame(px, py, pz, qx, qy, qz, nx, ny, nz, oriented, out):
    """The rotation of a placement from its p, q and the panel side (``polygons._frame``): r1 into
    out[0:3], r2 into out[3:6], the placed normal N into out[6:9]."""
    cx = py * qz - pz * qy
    cy = pz * qx - px * qz
    cz = px * qy - py * qx
    cl = np.sqrt(cx * cx + cy * cy + cz * cz)
    if cl > 1e-12 * max(px * px + py * py + pz * pz + qx * qx + qy * qy + qz * qz, _TINY):
        d = max(cl, _TINY)
        Nx, Ny, Nz = cx / d, cy / d, cz / d
    else:
        Nx, Ny, Nz = nx, ny, nz
    if oriented and Nx * nx + Ny * ny + Nz * nz < 0:
        Nx, Ny, Nz = -Nx, -Ny, -Nz
    pn = px * Nx + py * Ny + pz * Nz
    ux, uy, uz = px - pn * Nx, py - pn * Ny, pz - pn * Nz
    ul = np.sqrt(ux * ux + uy * uy + uz * uz)
    if ul > 1e-150:
        d = max(ul, _TINY)
        ux, uy, uz = ux / d, uy / d, uz / d
    else:   # N x e1, or N x e2 when N is near e1
        if abs(Nx) < 0.9:
            ax, ay, az = 0.0, Nz, -Ny
        else:
            ax, ay, az = -Nz, 0.0, Nx
        d = max(np.sqrt(ax * ax + ay * ay + az * az), _TINY)
        ux, uy, uz = ax / d, ay / d, az / d
    wx = Ny * uz - Nz * uy
    wy = Nz * ux - Nx * uz
    wz = Nx * uy - Ny * ux
    p1 = px * ux + py * uy + pz * uz
    p2 = px * wx + py * wy + pz * wz
    q1 = qx * ux + qy * uy + qz * uz
    q2 = qx * wx + qy * wy + qz * wz
    cc, ss = p1 + q2, p2 - q1
    r = np.hypot(cc, ss)
    if r > 0:
        cc, ss = cc / r, ss / r
    else:
        cc, ss = 1.0, 0.0
    out[0], out[1], out[2] = cc * ux + ss * wx, cc * uy + ss * wy, cc * uz + ss * wz
    out[3], out[4], out[5] = -ss * ux + cc * wx, -ss * uy + cc * wy, -ss * uz + cc * wz
    out[6], out[7], out[8] = Nx, Ny, Nz


@njit_inline
def _placed(A, i, nrm, B, j, s, oriented, fr, Q):
    """Place class B[j] on face A[i] by correspondence s: Q (n, 3) (face-vertex order); returns
    whether the panel lies flipped over."""
    n = A.shape[1]
    sg = _side(B, j)
    nx, ny, nz = nrm[i, 0] * sg, nrm[i, 1] * sg, nrm[i, 2] * sg
    px, py, pz, qx, qy, qz = _pq(A, i, B, j, s)
    _frame(px, py, pz, qx, qy, qz, nx, ny, nz, oriented, fr)
    for v in range(n):
        t = _sigma(s, v, n)
        bx, by = B[j, t, 0], B[j, t, 1]
        for c in range(3):
            Q[v, c] = bx * fr[c] + by * fr[3 + c]
    return fr[6] * nx + fr[7] * ny + fr[8] * nz < 0


@njit
def _place(A, nrm, B, code, oriented):
    f, n = A.shape[0], A.shape[1]
    Q = np.empty((f, n, 3))
    mir = np.empty(f, np.bool_)
    fr = np.empty(9)
    for i in range(f):
        mir[i] = _placed(A, i, nrm, B, i, code[i], oriented, fr, Q[i])
    return Q, mir


@njit_inline
def _distances(Q, A, i):
    """The largest vertex distance of a placed polygon Q (n, 3) from face A[i], and the sum of
    the squared distances."""
    gap = 0.0
    d = 0.0
    for v in range(A.shape[1]):
        e = 0.0
        for c in range(3):
            x = Q[v, c] - A[i, v, c]
            e += x * x
        r = np.sqrt(e)
        d += r * r
        if r > gap:
            gap = r
    return gap, d


@njit
def _placed_gap(A, nrm, B, code, oriented):
    f, n = A.shape[0], A.shape[1]
    g = np.empty(f)
    fr = np.empty(9)
    Q = np.empty((n, 3))
    for i in range(f):
        _placed(A, i, nrm, B, i, code[i], oriented, fr, Q)
        g[i] = _distances(Q, A, i)[0]
    return g


@njit
def _best_placement(A, nrm, B, oriented, minmax):
    f, n = A.shape[0], A.shape[1]
    ns = n if oriented else 2 * n
    Q0 = np.empty((f, n, 3))
    c0 = np.zeros(f, np.int64)
    g0 = np.zeros(f)
    d0 = np.zeros(f)
    m0 = np.zeros(f, np.bool_)
    fr = np.empty(9)
    Q = np.empty((n, 3))
    Ds = np.empty(ns)
    for i in range(f):
        # the least-squares residual D_s of every correspondence bounds its gap from below
        # (max_v |d_v| >= sqrt(D_s / n)): a correspondence that cannot beat the best is not placed
        sg = _side(B, i)
        nx, ny, nz = nrm[i, 0] * sg, nrm[i, 1] * sg, nrm[i, 2] * sg
        a2 = _norm2(A, i) + _norm2(B, i)
        s0 = 0
        for s in range(ns):
            Ds[s] = max(a2 - 2 * _trace_one(A, i, B, i, s, nx, ny, nz, oriented), 0.0)
            if Ds[s] < Ds[s0]:
                s0 = s
        # the least-squares best first (most often the best), then the others in order: the
        # smallest gap wins, the first correspondence among equal ones
        best = np.inf
        for r in range(-1, ns):
            s = s0 if r < 0 else r
            low = np.sqrt(Ds[s] / n) if minmax else Ds[s]
            if (r == s0) or low > best * (1 + 1e-9) + 1e-300:
                continue
            mi = _placed(A, i, nrm, B, i, s, oriented, fr, Q)
            gap, d = _distances(Q, A, i)
            key = gap if minmax else d
            if key < best or (key == best and s < c0[i]):
                best = key
                Q0[i] = Q
                c0[i] = s
                g0[i] = gap
                d0[i] = d
                m0[i] = mi
    return Q0, c0, g0, d0, m0


@njit
def _aligned_members(A, nrm, B, code, oriented):
    f, n = A.shape[0], A.shape[1]
    out = np.empty((f, n, 2))
    fr = np.empty(9)
    for i in range(f):
        s = code[i]
        sg = _side(B, i)
        px, py, pz, qx, qy, qz = _pq(A, i, B, i, s)
        _frame(px, py, pz, qx, qy, qz, nrm[i, 0] * sg, nrm[i, 1] * sg, nrm[i, 2] * sg, oriented,
               fr)
        for v in range(n):
            t = _sigma(s, v, n)
            out[i, t, 0] = A[i, v, 0] * fr[0] + A[i, v, 1] * fr[1] + A[i, v, 2] * fr[2]
            out[i, t, 1] = A[i, v, 0] * fr[3] + A[i, v, 1] * fr[4] + A[i, v, 2] * fr[5]
    return out


@njit
def _pair_distances_sorted(P):
    f, n, dim = P.shape
    out = np.empty((f, n * (n - 1) // 2))
    for i in range(f):
        k = 0
        for a in range(n):
            for b in range(a + 1, n):
                e = 0.0
                for c in range(dim):
                    x = P[i, a, c] - P[i, b, c]
                    e += x * x
                x = np.sqrt(e)
                t = k   # insertion sort: a handful of values
                while t > 0 and out[i, t - 1] > x:
                    out[i, t] = out[i, t - 1]
                    t -= 1
                out[i, t] = x
                k += 1
    return out


@njit
def _nearest_class(A, nrm, B, ka, kb, oriented, skip):
    """The pruned search of ``polygons.nearest_class`` one face at a time: the class of smallest
    lower bound first, then every class whose bound does not exceed the best D found so far
    (never the class ``skip[i]``)."""
    f, n = A.shape[0], A.shape[1]
    k, npair = kb.shape
    lab = np.empty(f, np.int64)
    D = np.empty(f)
    code = np.empty(f, np.int64)
    lb = np.empty(k)
    sgs = np.empty(k)
    b2s = np.empty(k)
    for j in range(k):
        sgs[j] = _side(B, j)
        b2s[j] = _norm2(B, j)
    evals = 0
    for i in range(f):
        j0 = 0
        for j in range(k):
            s = 0.0
            for t in range(npair):
                x = ka[i, t] - kb[j, t]
                s += x * x
            lb[j] = s / n if j != skip[i] else np.inf
            if lb[j] < lb[j0]:
                j0 = j
        a2 = _norm2(A, i)
        t0, bc = _trace_best(A, i, B, j0, nrm[i, 0] * sgs[j0], nrm[i, 1] * sgs[j0],
                             nrm[i, 2] * sgs[j0], oriented)
        bd = max(a2 + b2s[j0] - 2 * t0, 0.0)
        bj = j0
        evals += 1
        slack = 1e-12 * (ka[i, npair - 1] ** 2 + 1e-300)
        # every other class whose bound does not exceed the best D found so far
        for j in range(k):
            if j == j0 or lb[j] > bd * (1 + 1e-9) + slack:
                continue
            t, c = _trace_best(A, i, B, j, nrm[i, 0] * sgs[j], nrm[i, 1] * sgs[j],
                               nrm[i, 2] * sgs[j], oriented)
            d = max(a2 + b2s[j] - 2 * t, 0.0)
            evals += 1
            if d < bd or (d == bd and j < bj):
                bd, bc, bj = d, c, j
        lab[i], D[i], code[i] = bj, bd, bc
    return lab, D, code, evals


@njit_inline
def _centre(P, i, C):
    """C (n, 3) <- polygon P[i] centred on its vertex mean."""
    n = P.shape[1]
    for c in range(3):
        m = 0.0
        for v in range(n):
            m += P[i, v, c]
        m /= n
        for v in range(n):
            C[v, c] = P[i, v, c] - m


@njit_inline
def _newell(P, i, C):
    """The unit area vector (Newell) of polygon P[i], zero when degenerate (C: scratch (n, 3))."""
    n = P.shape[1]
    _centre(P, i, C)
    sx = sy = sz = 0.0
    for v in range(n):
        w = (v + 1) % n
        sx += C[v, 1] * C[w, 2] - C[v, 2] * C[w, 1]
        sy += C[v, 2] * C[w, 0] - C[v, 0] * C[w, 2]
        sz += C[v, 0] * C[w, 1] - C[v, 1] * C[w, 0]
    ln = np.sqrt(sx * sx + sy * sy + sz * sz)
    if ln > 0:
        return sx / ln, sy / ln, sz / ln
    return 0.0, 0.0, 0.0


@njit
def _polygon_normals(P):
    f, n = P.shape[0], P.shape[1]
    out = np.zeros((f, 3))
    C = np.empty((n, 3))
    for i in range(f):
        out[i, 0], out[i, 1], out[i, 2] = _newell(P, i, C)
    return out


@njit
def _face_frames(P):
    """``polygons.face_frames`` one polygon at a time: vertex means, centred vertices, normals."""
    f, n = P.shape[0], P.shape[1]
    c = np.empty((f, 3))
    A = np.empty_like(P)
    nrm = np.empty((f, 3))
    C = np.empty((n, 3))
    for i in range(f):
        for d in range(3):
            s = 0.0
            for v in range(n):
                s += P[i, v, d]
            c[i, d] = s / n
            for v in range(n):
                A[i, v, d] = P[i, v, d] - c[i, d]
        nrm[i, 0], nrm[i, 1], nrm[i, 2] = _newell(P, i, C)
    return c, A, nrm


@njit
def _planarity(P):
    """Max distance of each polygon's vertices to its least-squares plane: the plane's normal is
    the eigenvector of the smallest eigenvalue of the vertex covariance, found by cyclic Jacobi
    rotations (3 x 3, to machine precision in a few sweeps)."""
    f, n = P.shape[0], P.shape[1]
    out = np.zeros(f)
    C = np.empty((n, 3))
    a = np.empty((3, 3))
    V = np.empty((3, 3))
    for i in range(f):
        _centre(P, i, C)
        for r in range(3):
            for c in range(3):
                x = 0.0
                for v in range(n):
                    x += C[v, r] * C[v, c]
                a[r, c] = x
                V[r, c] = 1.0 if r == c else 0.0
        scale = a[0, 0] + a[1, 1] + a[2, 2]
        for _ in range(30):
            off = a[0, 1] * a[0, 1] + a[0, 2] * a[0, 2] + a[1, 2] * a[1, 2]
            if off <= 1e-30 * scale * scale + _TINY:
                break
            for pq in range(3):
                p = 0 if pq < 2 else 1
                q = 1 if pq == 0 else 2
                apq = a[p, q]
                if apq == 0.0:
                    continue
                theta = (a[q, q] - a[p, p]) / (2.0 * apq)
                t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
                if theta < 0:
                    t = -t
                cs = 1.0 / np.sqrt(t * t + 1.0)
                sn = t * cs
                for k in range(3):   # a <- a G (columns p, q)
                    akp, akq = a[k, p], a[k, q]
                    a[k, p] = cs * akp - sn * akq
                    a[k, q] = sn * akp + cs * akq
                for k in range(3):   # a <- G^T a (rows p, q)
                    apk, aqk = a[p, k], a[q, k]
                    a[p, k] = cs * apk - sn * aqk
                    a[q, k] = sn * apk + cs * aqk
                for k in range(3):   # V <- V G
                    vkp, vkq = V[k, p], V[k, q]
                    V[k, p] = cs * vkp - sn * vkq
                    V[k, q] = sn * vkp + cs * vkq
        j = 0
        if a[1, 1] < a[j, j]:
            j = 1
        if a[2, 2] < a[j, j]:
            j = 2
        h = 0.0
        for v in range(n):
            d = abs(C[v, 0] * V[0, j] + C[v, 1] * V[1, j] + C[v, 2] * V[2, j])
            if d > h:
                h = d
        out[i] = h
    return out


@njit
def _rotate_toward(T, m, nt, frac):
    """``solve.rotate_toward`` one polygon at a time (Rodrigues about the centroid)."""
    f, n = T.shape[0], T.shape[1]
    out = np.empty_like(T)
    for i in range(f):
        ax = m[i, 1] * nt[i, 2] - m[i, 2] * nt[i, 1]
        ay = m[i, 2] * nt[i, 0] - m[i, 0] * nt[i, 2]
        az = m[i, 0] * nt[i, 1] - m[i, 1] * nt[i, 0]
        s = np.sqrt(ax * ax + ay * ay + az * az)
        c = min(max(m[i, 0] * nt[i, 0] + m[i, 1] * nt[i, 1] + m[i, 2] * nt[i, 2], -1.0), 1.0)
        theta = np.arctan2(s, c) * frac[i]
        kx = ky = kz = 0.0
        if s > 1e-15:
            kx, ky, kz = ax / s, ay / s, az / s
        ct, st = np.cos(theta), np.sin(theta)
        cx = cy = cz = 0.0
        for v in range(n):
            cx += T[i, v, 0]
            cy += T[i, v, 1]
            cz += T[i, v, 2]
        cx, cy, cz = cx / n, cy / n, cz / n
        for v in range(n):
            vx, vy, vz = T[i, v, 0] - cx, T[i, v, 1] - cy, T[i, v, 2] - cz
            kvx = ky * vz - kz * vy
            kvy = kz * vx - kx * vz
            kvz = kx * vy - ky * vx
            kd = (vx * kx + vy * ky + vz * kz) * (1 - ct)
            out[i, v, 0] = cx + vx * ct + kvx * st + kx * kd
            out[i, v, 1] = cy + vy * ct + kvy * st + ky * kd
            out[i, v, 2] = cz + vz * ct + kvz * st + kz * kd
    return out


@njit
def _keep_twist(T, Xf, m, w):
    """``polygons.keep_twist`` one polygon at a time."""
    f, n = T.shape[0], T.shape[1]
    out = T.copy()
    C = np.empty((n, 3))
    for i in range(f):
        if w[i] == 1.0:
            continue
        sx, sy, sz = _newell(T, i, C)
        if sx * m[i, 0] + sy * m[i, 1] + sz * m[i, 2] < 0:
            sx, sy, sz = -sx, -sy, -sz
        _centre(Xf, i, C)
        r = (w[i] - 1.0) / w[i]
        for v in range(n):
            h = C[v, 0] * m[i, 0] + C[v, 1] * m[i, 1] + C[v, 2] * m[i, 2]
            out[i, v, 0] += r * h * sx
            out[i, v, 1] += r * h * sy
            out[i, v, 2] += r * h * sz
    return out


def _f(x):
    return np.ascontiguousarray(x, dtype=np.float64)


def keep_twist(T, Xf, m, w):
    return _keep_twist(_f(T), _f(Xf), _f(m), _f(w))


def rotate_toward(tris, m, n, fraction):
    fraction = np.asarray(fraction, float)
    if not np.any(fraction):
        return tris
    return _rotate_toward(_f(tris), _f(m), _f(n), _f(np.broadcast_to(fraction, (len(tris),))))


def planarity(P):
    return _planarity(_f(P))


def polygon_normals(P):
    return _polygon_normals(_f(P))


def face_frames(P):
    return _face_frames(_f(P))


def pair_distance(A, normal, B, oriented: bool = False, chunk: int = 0):
    return _pair_distance(_f(A), _f(normal), _f(B), bool(oriented))


def distance_matrix(A, normal, B, oriented: bool = False):
    return _distance_matrix(_f(A), _f(normal), _f(B), bool(oriented))


def place(A, normal, B, code, oriented: bool = False):
    return _place(_f(A), _f(normal), _f(B), np.ascontiguousarray(code, np.int64), bool(oriented))


def placed_gap(A, normal, B, code, oriented: bool = False):
    return _placed_gap(_f(A), _f(normal), _f(B), np.ascontiguousarray(code, np.int64), bool(oriented))


def best_placement(A, normal, B, oriented: bool = False, minmax: bool = True, chunk: int = 0):
    return _best_placement(_f(A), _f(normal), _f(B), bool(oriented), bool(minmax))


def aligned_members(A, normal, B, code, oriented: bool = False):
    return _aligned_members(_f(A), _f(normal), _f(B), np.ascontiguousarray(code, np.int64),
                            bool(oriented))


def pair_distances_sorted(P):
    return _pair_distances_sorted(_f(P))


def nearest_class(A, normal, B, oriented: bool = False, keys_a=None, keys_b=None,
                  return_stats: bool = False, skip=None):
    if len(B) == 0:
        raise ValueError("no classes with this number of sides")
    A, B = _f(A), _f(B)
    ka = _pair_distances_sorted(A) if keys_a is None else _f(keys_a)
    kb = _pair_distances_sorted(B) if keys_b is None else _f(keys_b)
    skip = np.full(len(A), -1, np.int64) if skip is None else np.ascontiguousarray(skip, np.int64)
    lab, D, code, evals = _nearest_class(A, _f(normal), B, ka, kb, bool(oriented), skip)
    return (lab, D, code, int(evals)) if return_stats else (lab, D, code)


@njit
def _fit_sums(A, nrm, B, labels, codes, w, oriented):
    """One Procrustes step's sums: every face aligned with its class by its best correspondence
    (``_pair_distance`` then ``_aligned_members`` of the reference; ``codes[i]`` >= 0: that one,
    already known), weighted, summed per class vertex.  Returns acc (k, n, 2), cnt (k,)."""
    f, n = A.shape[0], A.shape[1]
    k = B.shape[0]
    acc = np.zeros((k, n, 2))
    cnt = np.zeros(k)
    fr = np.empty(9)
    for i in range(f):
        j = labels[i]
        sg = _side(B, j)
        nx, ny, nz = nrm[i, 0] * sg, nrm[i, 1] * sg, nrm[i, 2] * sg
        s = codes[i]
        if s < 0:
            _, s = _trace_best(A, i, B, j, nx, ny, nz, oriented)
        px, py, pz, qx, qy, qz = _pq(A, i, B, j, s)
        _frame(px, py, pz, qx, qy, qz, nx, ny, nz, oriented, fr)
        wi = w[i]
        for v in range(n):
            t = _sigma(s, v, n)
            acc[j, t, 0] += (A[i, v, 0] * fr[0] + A[i, v, 1] * fr[1] + A[i, v, 2] * fr[2]) * wi
            acc[j, t, 1] += (A[i, v, 0] * fr[3] + A[i, v, 1] * fr[4] + A[i, v, 2] * fr[5]) * wi
        cnt[j] += wi
    return acc, cnt


def fit_canonical(A, normal, labels, B, oriented: bool = False, steps: int = 2, weights=None,
                  codes=None):
    """``polygons.fit_canonical`` with each step's sums in one kernel (``_fit_sums``)."""
    B = np.array(B, float)
    A, normal = _f(A), _f(normal)
    labels = np.ascontiguousarray(labels, np.int64)
    w = np.ones(len(A)) if weights is None else _f(weights)
    search = np.full(len(A), -1, np.int64)
    for step in range(steps):
        c = search if codes is None or step else np.ascontiguousarray(codes, np.int64)
        acc, cnt = _fit_sums(A, normal, B, labels, c, w, bool(oriented))
        has = cnt > 0
        B[has] = acc[has] / cnt[has, None, None]
        B = _ref.centred(_ref.normal_form(B, oriented))
    return B


def on_disk():
    """Whether numba's disk cache holds every polygon kernel (``kernels.on_disk`` for this file):
    then :func:`warm_up` only loads them (a third of a second), else it compiles (20-40 s, once
    on a machine)."""
    from numba.core.registry import CPUDispatcher

    from .kernels import cached
    return cached(*(v for v in globals().values() if isinstance(v, CPUDispatcher)
                    and v.targetoptions.get("inline") != "always"))


def warm_up() -> None:
    """Compile (or load from the cache) every polygon kernel."""
    rng = np.random.default_rng(0)
    P = rng.normal(size=(3, 4, 3))
    c, A, nrm = face_frames(P)
    planarity(P)
    polygon_normals(P)
    B = _ref.centred(_ref.normal_form(_ref.planar_coords(P)))
    for oriented in (False, True):
        _, code = pair_distance(A, nrm, B, oriented)
        distance_matrix(A, nrm, B, oriented)
        place(A, nrm, B, code, oriented)
        placed_gap(A, nrm, B, code, oriented)
        best_placement(A, nrm, B, oriented, True)
        aligned_members(A, nrm, B, code, oriented)
        nearest_class(A, nrm, B, oriented)
        fit_canonical(A, nrm, np.zeros(len(A), np.int64), B[:1], oriented, steps=1)
    rotate_toward(P, nrm, nrm[::-1], 0.5)
    keep_twist(P, P + 0.1, nrm, np.array([1.0, 2.0, 3.0]))
