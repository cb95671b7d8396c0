"""Congruence of planar polygon panels (quads and n-gons, 3 <= n <= 8): distance, placement, fit,
pruned nearest-class search and certification.

Data forms
    faces  : (m, 8) int64 padded with -1, ``sides`` (m,) int64 (3..8) -- the core's polygon mesh
    A      : (f, n, 3) float, the vertices of f faces with n sides, centred on their vertex mean
    normal : (f, 3) float, unit area vector of each face (Newell), the side its winding faces
    B      : (k, n, 2) float, k canonical polygons with n sides, centred, counter-clockwise
A face and a class are only ever compared when they have the same number of sides.

Correspondences.  Face vertex i is matched to class vertex sigma_s(i); s = 0..n-1 are the cyclic
ones, sigma_s(i) = (i + s) mod n, and s = n..2n-1 the reversed ones, sigma_s(i) = (s - i) mod n.
Oriented panels use the cyclic ones only.

Distance.  For a centred planar B and a centred 3D A, the best proper rigid motion R gives
    min_R sum_i |R b_sigma(i) - a_i|^2 = |A|^2 + |B|^2 - 2 ||M||_*,   M = B_sigma^T A  (2 x 3)
with rows p = sum_i x_sigma(i) a_i and q = sum_i y_sigma(i) a_i; the nuclear norm of a 2 x 3 matrix
is sqrt(|p|^2 + |q|^2 + 2 |p x q|).  The determinant correction of the 3D Kabsch solution lands on the
zero third singular value, so it costs nothing: flipping the panel over is free, and the optimum puts
the panel's normal (x, y -> the class's counter-clockwise side) along p x q.  For ``oriented`` panels
the panel must face the side the face's winding faces: when (p x q) . normal < 0 the best placement
on that side is the other stationary branch, |A|^2 + |B|^2 - 2 sqrt(|p|^2 + |q|^2 - 2 |p x q|)
(the best rotation about the normal -p x q).  Both are checked against a batched SVD Kabsch in
tests/test_core_polygons.py.  For triangles (always planar) this is the closed form of
congruence.py: the 6 correspondences of a triangle are its 3 cyclic and 3 reversed ones.

Pruning bound (exact).  For any correspondence and placement with residuals d_i = R b_sigma(i) - a_i,
every vertex pair (i, j) has ||a_i - a_j| - |b_sigma(i) - b_sigma(j)|| <= |d_i - d_j| and
sum_{i<j} |d_i - d_j|^2 = n sum |d_i|^2 - |sum d_i|^2 <= n D.  The multiset of all n(n-1)/2 vertex
distances (edges and diagonals) is invariant under any relabelling, and sorted pairing minimises the
sum of squared differences (rearrangement), so with P the sorted vertex distances
    |P(A) - P(B)|^2 <= n D(A, B).
For n = 3 this is the triangle bound |sort(e_A) - sort(e_B)|^2 <= 3 D of the engineering notes.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

MIN_SIDES, MAX_SIDES = 3, 8
_TINY = 1e-300


# ---------------------------------------------------------------- correspondences and frames

@lru_cache(maxsize=None)
def perms(n: int, oriented: bool = False) -> np.ndarray:
    """(s, n) int64: sigma_s(i) for the allowed correspondences (n cyclic, then n reversed)."""
    i = np.arange(n)
    cyc = [(i + s) % n for s in range(n)]
    rev = [] if oriented else [(s - i) % n for s in range(n)]
    out = np.asarray(cyc + rev, np.int64)
    out.setflags(write=False)
    return out


def polygon_normals(P: np.ndarray) -> np.ndarray:
    """(f, 3) unit area vectors (Newell) of (f, n, 3) polygons; zero for degenerate ones."""
    P = np.asarray(P, float)
    c = P - P.mean(axis=1, keepdims=True)
    s = np.cross(c, np.roll(c, -1, axis=1)).sum(axis=1)
    ln = np.linalg.norm(s, axis=1, keepdims=True)
    return np.divide(s, ln, out=np.zeros_like(s), where=ln > 0)


def polygon_areas(P: np.ndarray) -> np.ndarray:
    """(f,) vector areas (half the Newell vector's length) of (f, n, 3) polygons."""
    P = np.asarray(P, float)
    c = P - P.mean(axis=1, keepdims=True)
    return 0.5 * np.linalg.norm(np.cross(c, np.roll(c, -1, axis=1)).sum(axis=1), axis=1)


def face_frames(P: np.ndarray):
    """(f, n, 3) face vertices -> centroid (f, 3), centred A (f, n, 3), unit normal (f, 3)."""
    P = np.asarray(P, float)
    c = P.mean(axis=1)
    return c, P - c[:, None, :], polygon_normals(P)


def planarity(A: np.ndarray) -> np.ndarray:
    """(f,) max distance of the vertices of (f, n, 3) polygons to their least-squares plane."""
    A = np.asarray(A, float)
    A = A - A.mean(axis=1, keepdims=True)
    C = np.einsum("fni,fnj->fij", A, A)
    _, vec = np.linalg.eigh(C)
    nrm = vec[:, :, 0]  # eigenvector of the smallest eigenvalue
    return np.abs(np.einsum("fni,fi->fn", A, nrm)).max(axis=1)


def planar_projection(A: np.ndarray):
    """(f, n, 3) polygons -> their projections onto their least-squares planes (f, n, 3) and the
    largest vertex distance of each (f,) (its planarity defect): the planar panel nearest to the
    face, a one-off (custom) panel cut to it."""
    A = np.asarray(A, float)
    c = A.mean(axis=1, keepdims=True)
    Ac = A - c
    _, vec = np.linalg.eigh(np.einsum("fni,fnj->fij", Ac, Ac))
    nrm = vec[:, :, 0]
    h = np.einsum("fni,fi->fn", Ac, nrm)
    return A - h[..., None] * nrm[:, None, :], np.abs(h).max(axis=1)


def planar_coords(P: np.ndarray) -> np.ndarray:
    """(f, n, 2) coordinates of (f, n, 3) polygons in their least-squares plane, centred, oriented
    by the winding (counter-clockwise for a convex face seen from its normal)."""
    c, A, nrm = face_frames(P)
    u = A[:, 1] - A[:, 0]
    u = u - (u * nrm).sum(1, keepdims=True) * nrm
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), _TINY)
    w = np.cross(nrm, u)
    return np.stack([np.einsum("fni,fi->fn", A, u), np.einsum("fni,fi->fn", A, w)], axis=-1)


def keep_twist(T: np.ndarray, Xf: np.ndarray, m: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Targets T (f, n, 3) that keep (w - 1) / w of the faces' present non-planarity: the
    heights of the face vertices Xf (f, n, 3) over their centroid along the face normals m
    (f, 3), added along each target's own normal (turned to m's side).  A face weight w > 1
    then matches the in-plane shape only (``faces.MINIMAX_*``); w = 1 leaves T as it is."""
    h = ((Xf - Xf.mean(1, keepdims=True)) * m[:, None, :]).sum(-1)
    nT = polygon_normals(T)
    nT *= np.where((nT * m).sum(1) < 0, -1.0, 1.0)[:, None]
    return T + ((w - 1) / w)[:, None, None] * h[..., None] * nT[:, None, :]


# ---------------------------------------------------------------- canonical polygons

def signed_area_2d(B: np.ndarray) -> np.ndarray:
    """(k,) signed (shoelace) areas of (k, n, 2) planar polygons; > 0 counter-clockwise."""
    x, y = B[..., 0], B[..., 1]
    return 0.5 * (x * np.roll(y, -1, axis=-1) - np.roll(x, -1, axis=-1) * y).sum(-1)


def normal_form(B: np.ndarray, oriented: bool = False) -> np.ndarray:
    """(k, n, 2) polygons -> outlines with vertex 0 at the origin and vertex 1 on the +x axis.

    Unoriented classes are reflected (y -> -y) when clockwise, so every outline is counter-clockwise
    (a reflection is a flip of the panel, free for two-sided panels); oriented ones keep their
    handedness.  Vertex labels are kept."""
    B = np.asarray(B, float)
    z = B[..., 0] + 1j * B[..., 1]
    z = z - z[:, :1]
    e = z[:, 1]
    r = np.conj(e) / np.maximum(np.abs(e), _TINY)
    z = z * r[:, None]
    out = np.stack([z.real, z.imag], axis=-1)
    if not oriented:
        flip = signed_area_2d(out) < 0
        out[flip, :, 1] *= -1
    out[:, 0] = 0.0
    out[:, 1, 1] = 0.0
    return out


def centred(outlines: np.ndarray) -> np.ndarray:
    """(k, n, 2) outlines -> centred on their vertex mean (the internal class form)."""
    o = np.asarray(outlines, float)
    return o - o.mean(axis=1, keepdims=True)


def face_outline(P: np.ndarray, oriented: bool = False) -> np.ndarray:
    """(f, n, 2) centred canonical polygons shaped like the faces (f, n, 3), projected to their
    best-fit planes (planar by construction)."""
    return centred(normal_form(planar_coords(P), oriented))


# ---------------------------------------------------------------- distance and placement

def _pq(A: np.ndarray, Bs: np.ndarray):
    """A (..., n, 3), Bs (..., n, 2) matched vertex by vertex -> p, q (..., 3)."""
    M = np.matmul(np.swapaxes(Bs, -1, -2), A)
    return M[..., 0, :], M[..., 1, :]


def _trace(p, q, normal, oriented: bool):
    """The best sum_i (R b_i) . a_i: the nuclear norm, or for oriented panels the best value with
    the panel facing ``normal``'s side (module docstring)."""
    px, py, pz = p[..., 0], p[..., 1], p[..., 2]
    qx, qy, qz = q[..., 0], q[..., 1], q[..., 2]
    cx, cy, cz = py * qz - pz * qy, pz * qx - px * qz, px * qy - py * qx
    c = np.sqrt(cx * cx + cy * cy + cz * cz)
    pp = px * px + py * py + pz * pz + qx * qx + qy * qy + qz * qz
    if oriented:
        side = cx * normal[..., 0] + cy * normal[..., 1] + cz * normal[..., 2]
        c = np.where(side >= 0, c, -c)
    return np.sqrt(np.maximum(pp + 2 * c, 0.0))


def pair_distance(A: np.ndarray, normal: np.ndarray, B: np.ndarray, oriented: bool = False,
                  chunk: int = 200_000):
    """D of each face against its own class.

    A (f, n, 3) centred faces, normal (f, 3), B (f, n, 2) centred class polygons (one per face).
    Returns D (f,) float and code (f,) int64, the best correspondence s (module docstring).
    """
    f, n = A.shape[:2]
    S = perms(n, oriented)
    normal = _panel_side(normal, B)
    a2 = (A * A).sum((1, 2))
    b2 = (B * B).sum((1, 2))
    D = np.empty(f)
    code = np.empty(f, np.int64)
    step = max(1, chunk // len(S))
    for s0 in range(0, f, step):
        sl = slice(s0, s0 + step)
        Bl = B[sl]
        G = np.concatenate([Bl[:, :, 0][:, S], Bl[:, :, 1][:, S]], axis=1)   # (c, 2s, n)
        M = np.matmul(G, A[sl])                   # (c, 2s, 3): p for each s, then q
        ns = len(S)
        t = _trace(M[:, :ns], M[:, ns:], normal[sl][:, None], oriented)
        j = np.argmax(t, axis=1)
        code[sl] = j
        D[sl] = np.maximum(a2[sl] + b2[sl] - 2 * t[np.arange(len(j)), j], 0.0)
    return D, code


def distance_matrix(A: np.ndarray, normal: np.ndarray, B: np.ndarray, oriented: bool = False):
    """Brute force: D (f, k) and code (f, k) of every face against every class (same n)."""
    f, k = len(A), len(B)
    D = np.empty((f, k))
    code = np.empty((f, k), np.int64)
    step = max(1, 200_000 // max(1, k))
    for s in range(0, f, step):
        c = min(f, s + step) - s
        fi = s + np.repeat(np.arange(c), k)
        kj = np.tile(np.arange(k), c)
        d_, c_ = pair_distance(A[fi], normal[fi], B[kj], oriented)
        D[s:s + c], code[s:s + c] = d_.reshape(c, k), c_.reshape(c, k)
    return D, code


def _panel_side(normal, B):
    """The face normal times the handedness of the class polygon (+1 counter-clockwise): the side
    the class's front must face.  Classes are counter-clockwise by construction; a clockwise one
    (an oriented class fitted to clockwise members) has its front on the other side."""
    sgn = np.where(signed_area_2d(B) < 0, -1.0, 1.0)
    return normal * sgn[:, None]


def _frame(A, normal, Bs, oriented: bool):
    """The rotation of the best placement of Bs (f, n, 2, already in face-vertex order) on A
    (f, n, 3): its first two columns r1, r2 (f, 3) and the placed panel normal N = r1 x r2."""
    p, q = _pq(A, Bs)
    cr = np.cross(p, q)
    cl = np.linalg.norm(cr, axis=1, keepdims=True)
    big = cl > 1e-12 * np.maximum((p * p).sum(1, keepdims=True) + (q * q).sum(1, keepdims=True), _TINY)
    N = np.where(big, cr / np.maximum(cl, _TINY), normal)
    if oriented:
        N = np.where(((N * normal).sum(1) < 0)[:, None], -N, N)
    # an orthonormal frame (u, w) of the plane normal to N, with u along p when possible
    u = p - (p * N).sum(1, keepdims=True) * N
    ul = np.linalg.norm(u, axis=1, keepdims=True)
    alt = np.cross(N, np.where(np.abs(N[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    alt /= np.maximum(np.linalg.norm(alt, axis=1, keepdims=True), _TINY)
    u = np.where(ul > 1e-150, u / np.maximum(ul, _TINY), alt)
    w = np.cross(N, u)
    p1, p2 = (p * u).sum(1), (p * w).sum(1)
    q1, q2 = (q * u).sum(1), (q * w).sum(1)
    cc, ss = p1 + q2, p2 - q1
    r = np.hypot(cc, ss)
    ok = r > 0
    cc = np.where(ok, cc / np.where(ok, r, 1), 1.0)
    ss = np.where(ok, ss / np.where(ok, r, 1), 0.0)
    r1 = cc[:, None] * u + ss[:, None] * w
    r2 = -ss[:, None] * u + cc[:, None] * w
    return r1, r2, N


def place(A: np.ndarray, normal: np.ndarray, B: np.ndarray, code: np.ndarray, oriented: bool = False):
    """Best rigid placement of class polygon B_i on face A_i for correspondence code_i.

    A (f, n, 3) centred, normal (f, 3), B (f, n, 2) centred, code (f,) int.
    Returns Q (f, n, 3), the placed class vertex matched to face vertex i (centred like A), and
    mirrored (f,) bool: the panel lies flipped over (its front, the side from which the class
    outline runs as stored, away from the face's normal)."""
    n = A.shape[1]
    S = perms(n, False)  # codes < n are cyclic in both tables; reversed ones only when unoriented
    Bs = np.take_along_axis(B, S[code][:, :, None], axis=1)     # (f, n, 2) class vertex sigma(i)
    normal = _panel_side(normal, B)
    r1, r2, N = _frame(A, normal, Bs, oriented)
    Q = Bs[..., 0:1] * r1[:, None, :] + Bs[..., 1:2] * r2[:, None, :]
    return Q, (N * normal).sum(1) < 0


def placed_gap(A: np.ndarray, normal: np.ndarray, B: np.ndarray, code: np.ndarray,
               oriented: bool = False) -> np.ndarray:
    """(f,) max vertex distance of ``place`` (the least-squares placement by correspondence
    code_i): an upper bound of the panel gap of B_i on A_i."""
    Q, _ = place(A, normal, B, code, oriented)
    return np.sqrt(((Q - A) ** 2).sum(-1)).max(1)


def best_placement(A: np.ndarray, normal: np.ndarray, B: np.ndarray, oriented: bool = False,
                   minmax: bool = True, chunk: int = 8192):
    """Best placement of B_i on A_i over all allowed correspondences: the least-squares placement
    for each correspondence, the correspondence chosen by the smallest max vertex distance (the
    panel gap) with ``minmax``, else by the least-squares residual.

    Returns Q (f, n, 3), code (f,), gap (f,), d (f,) sum of squared distances, mirrored (f,)."""
    f, n = A.shape[:2]
    S = perms(n, oriented)
    ns = len(S)
    side = _panel_side(normal, B)
    Q0 = np.zeros_like(A)
    c0 = np.zeros(f, np.int64)
    g0, d0 = np.zeros(f), np.zeros(f)
    m0 = np.zeros(f, bool)
    for s0 in range(0, f, chunk):
        sl = slice(s0, min(f, s0 + chunk))
        c = sl.stop - sl.start
        Bs = B[sl][:, S].reshape(c * ns, n, 2)
        Af = np.repeat(A[sl], ns, axis=0)
        nf = np.repeat(side[sl], ns, axis=0)
        r1, r2, N = _frame(Af, nf, Bs, oriented)
        Q = (Bs[..., 0:1] * r1[:, None, :] + Bs[..., 1:2] * r2[:, None, :]).reshape(c, ns, n, 3)
        dist = np.sqrt(((Q - A[sl][:, None]) ** 2).sum(-1))          # (c, ns, n)
        gap, d = dist.max(-1), (dist ** 2).sum(-1)
        j = np.argmin(gap if minmax else d, axis=1)
        r = np.arange(c)
        Q0[sl], c0[sl], g0[sl], d0[sl] = Q[r, j], j, gap[r, j], d[r, j]
        m0[sl] = ((N * nf).sum(1) < 0).reshape(c, ns)[r, j]
    return Q0, c0, g0, d0, m0


def aligned_members(A: np.ndarray, normal: np.ndarray, B: np.ndarray, code: np.ndarray,
                    oriented: bool = False) -> np.ndarray:
    """Each face brought into its class's plane frame, indexed by class vertex: (f, n, 2).
    (The inverse of ``place``: R^T a_i projected on the class plane, put at class vertex sigma(i).)"""
    n = A.shape[1]
    S = perms(n, False)[code]
    Bs = np.take_along_axis(B, S[:, :, None], axis=1)
    r1, r2, _ = _frame(A, _panel_side(normal, B), Bs, oriented)
    est = np.stack([np.einsum("fne,fe->fn", A, r1), np.einsum("fne,fe->fn", A, r2)], axis=-1)
    out = np.empty_like(est)
    np.put_along_axis(out, S[:, :, None], est, axis=1)
    return out


def fit_canonical(A: np.ndarray, normal: np.ndarray, labels: np.ndarray, B: np.ndarray,
                  oriented: bool = False, steps: int = 2, weights=None, codes=None, *,
                  pair_distance=pair_distance, aligned_members=aligned_members) -> np.ndarray:
    """Generalized Procrustes fit of every class to its members: align each member with its best
    correspondence, average the aligned copies in the class plane (the least-squares optimum for
    those alignments, planar by construction), back to the normal form.  Classes without members
    keep their polygon.  ``codes``: the members' best correspondences with B, when known (the
    first step skips their search).  Returns B (k, n, 2) centred.  (``pair_distance`` and
    ``aligned_members``: the kernels of the backend in use, ``polykernels.fit_canonical``.)"""
    k = len(B)
    B = np.array(B, float)
    w = np.ones(len(A)) if weights is None else np.asarray(weights, float)
    for step in range(steps):
        if codes is not None and step == 0:   # the best correspondences, already known
            code = np.asarray(codes, np.int64)
        else:
            _, code = pair_distance(A, normal, B[labels], oriented)
        est = aligned_members(A, normal, B[labels], code, oriented)
        wst = est * w[:, None, None]
        acc = np.stack([np.stack([np.bincount(labels, weights=wst[:, v, c], minlength=k)
                                  for c in range(2)], -1) for v in range(B.shape[1])], 1)
        cnt = np.bincount(labels, weights=w, minlength=k)
        has = cnt > 0
        B[has] = acc[has] / cnt[has, None, None]
        B = centred(normal_form(B, oriented))
    return B


# ---------------------------------------------------------------- pruned nearest-class search

def pair_distances_sorted(P: np.ndarray) -> np.ndarray:
    """(f, n(n-1)/2) sorted distances between all vertex pairs (edges and diagonals) of (f, n, d)
    polygons: a congruence invariant, the key of the pruning bound (module docstring)."""
    P = np.asarray(P, float)
    n = P.shape[1]
    i, j = np.triu_indices(n, 1)
    return np.sort(np.linalg.norm(P[:, i] - P[:, j], axis=-1), axis=1)


def nearest_class(A: np.ndarray, normal: np.ndarray, B: np.ndarray, oriented: bool = False,
                  keys_a=None, keys_b=None, return_stats: bool = False, skip=None):
    """Nearest class of every face, equal to the brute-force argmin of ``distance_matrix`` (ties to
    the lowest class index), computing the exact D only where the bound
    |P(A) - P(B)|^2 / n <= D allows a class to beat the best one found; ``skip`` (f,): a class
    each face may not take (its own: the second nearest), -1 for none.

    Returns labels (f,), D (f,), code (f,) [, number of exact evaluations]."""
    f, n = A.shape[:2]
    k = len(B)
    if k == 0:
        raise ValueError("no classes with this number of sides")
    ka = pair_distances_sorted(A) if keys_a is None else keys_a
    kb = pair_distances_sorted(B) if keys_b is None else keys_b
    step = max(1, 4_000_000 // max(1, k * ka.shape[1]))
    if f > step:  # bounded memory: the (f, k, pairs) differences in chunks of faces
        parts = [nearest_class(A[s:s + step], normal[s:s + step], B, oriented, ka[s:s + step], kb,
                               return_stats=True, skip=None if skip is None else skip[s:s + step])
                 for s in range(0, f, step)]
        out = tuple(np.concatenate([p_[i] for p_ in parts]) for i in range(3))
        return out + (sum(p_[3] for p_ in parts),) if return_stats else out
    lb = ((ka[:, None, :] - kb[None, :, :]) ** 2).sum(-1) / n           # (f, k) lower bounds of D
    if skip is not None:
        lb[np.flatnonzero(skip >= 0), skip[skip >= 0]] = np.inf
    j0 = np.argmin(lb, axis=1)
    d0, _ = pair_distance(A, normal, B[j0], oriented)
    cand = lb <= d0[:, None] * (1 + 1e-9) + 1e-12 * (ka[:, -1:] ** 2 + 1e-300)
    cand[np.arange(f), j0] = False
    fi, kj = np.nonzero(cand)
    Dm = np.full((f, k), np.inf)
    Dm[np.arange(f), j0] = d0
    if len(fi):
        Dm[fi, kj] = pair_distance(A[fi], normal[fi], B[kj], oriented)[0]
    lab = np.argmin(Dm, axis=1)
    D, code = pair_distance(A, normal, B[lab], oriented)
    if return_stats:
        return lab, D, code, f + len(fi)
    return lab, D, code
