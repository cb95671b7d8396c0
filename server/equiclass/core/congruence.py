"""The congruence distance D of eq. (1), in closed form, and the best rigid placement.

Data form: triangles as (m, 3, 3) float arrays (3D) or (m, 3, 2) (planar).  Each triangle is put in
its own 2D frame (origin at the centroid, x along its first edge, y completing the right-handed frame
around its winding normal) and written as 3 complex numbers ``a``.  A canonical triangle is stored in
the normal form (0,0), (x2,0), (x3,y3) of section 3.1 and used centred, as complex ``b``.

For a vertex correspondence sigma (a_l <-> b_sigma(l)) the best rotation in the plane leaves
|A|^2 + |B|^2 - 2 |sum a conj(b)|, the best reflection |A|^2 + |B|^2 - 2 |sum a b|
(engineering notes, "Closed-form distance"; the same as the SVD of Arun et al. [1987] used in the
paper, without an SVD).  A reflection in the plane is a proper rotation in space (the panel flipped
over), so "rotation or reflection" here is the paper's det(R) = +1 Kabsch over 3D rigid motions.

Correspondences are coded 0..11 as ``2 * perm + reflected`` with perms 0..2 the cyclic ones and
3..5 the reversed ones.  ``oriented=True`` allows only codes 0, 2, 4 (cyclic perms, no reflection):
a one-sided panel is never matched to its mirror image.
"""
from __future__ import annotations

import numpy as np

from . import kernels as _K

PERMS = np.array([[0, 1, 2], [1, 2, 0], [2, 0, 1], [0, 2, 1], [2, 1, 0], [1, 0, 2]], dtype=np.int64)
ALL_CODES = np.arange(12)
ORIENTED_CODES = np.array([0, 2, 4])


def allowed_codes(oriented: bool) -> np.ndarray:
    return ORIENTED_CODES if oriented else ALL_CODES


def face_frames_np(tris: np.ndarray):
    """The numpy form of ``face_frames`` (the reference of ``kernels.frames_k``)."""
    tris = np.asarray(tris, float)
    c = tris.mean(axis=1)
    d1 = tris[:, 1] - tris[:, 0]
    e1 = d1 / np.linalg.norm(d1, axis=1, keepdims=True)
    n = np.cross(d1, tris[:, 2] - tris[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    e2 = np.cross(n, e1)
    rel = tris - c[:, None, :]
    a = np.einsum("mlk,mk->ml", rel, e1) + 1j * np.einsum("mlk,mk->ml", rel, e2)
    return c, e1, e2, a


@_K.compiled_or(face_frames_np)
def face_frames(tris: np.ndarray):
    """Local 2D frames of 3D triangles (``kernels.frames_k``, or ``face_frames_np``).

    tris : (m, 3, 3) float
    Returns centroid (m, 3), e1 (m, 3), e2 (m, 3), a (m, 3) complex (centred 2D coordinates).
    """
    tris = np.asarray(tris, float)
    if tris.ndim != 3 or tris.shape[1:] != (3, 3):
        return face_frames_np(tris)
    c, e1, e2, _, a = _K.frames_k(np.ascontiguousarray(tris))
    return c, e1, e2, a


def planar_coords(tris: np.ndarray) -> np.ndarray:
    """(m, 3) complex centred 2D coordinates of 3D (m,3,3) or planar (m,3,2) triangles."""
    tris = np.asarray(tris, float)
    if tris.shape[-1] == 2:
        z = tris[..., 0] + 1j * tris[..., 1]
        return z - z.mean(axis=-1, keepdims=True)
    return face_frames(tris)[3]


def outline_coords(outlines: np.ndarray) -> np.ndarray:
    """(k, 3, 2) canonical outlines -> (k, 3) complex, centred."""
    o = np.asarray(outlines, float)
    z = o[..., 0] + 1j * o[..., 1]
    return z - z.mean(axis=-1, keepdims=True)


def normal_form(b: np.ndarray, oriented: bool = False) -> np.ndarray:
    """(k, 3) complex triangles -> (k, 3, 2) outlines (0,0), (x2,0), (x3,y3) with y3 >= 0.

    Unoriented classes are reflected when needed (y3 < 0); oriented ones keep their handedness, so
    the vertex labels are cycled instead to put a proper corner at the origin.  Vertex labels of an
    unoriented class are kept.
    """
    b = np.atleast_2d(np.asarray(b, complex))
    z = b - b[:, :1]
    r = np.conj(z[:, 1]) / np.abs(z[:, 1])
    z = z * r[:, None]
    if not oriented:
        z = np.where((z[:, 2].imag < 0)[:, None], np.conj(z), z)
    out = np.stack([z.real, z.imag], axis=-1)
    out[:, 0] = 0.0
    out[:, 1, 1] = 0.0
    return out


def _pair_sums(a: np.ndarray, bp: np.ndarray):
    """a (m,3), bp (m,6,3) permuted b -> s_rot, s_ref (m,6)."""
    s_rot = np.einsum("ml,mpl->mp", a, np.conj(bp))
    s_ref = np.einsum("ml,mpl->mp", a, bp)
    return s_rot, s_ref


def congruence_distance(A: np.ndarray, B: np.ndarray, oriented: bool = False) -> np.ndarray:
    """D(A_i, B_i) of eq. (1) for pairs of triangles.

    A, B : (m, 3, 3) or (m, 3, 2) float (3D or planar; each may be either), or a single (3, d)
    Returns (m,) float: min over allowed correspondences of the rigid-alignment sum of squared
    vertex distances.
    """
    single = np.asarray(A).ndim == 2
    a = planar_coords(np.atleast_3d(A) if not single else np.asarray(A, float)[None])
    b = planar_coords(np.asarray(B, float)[None] if single else B)
    bp = b[:, PERMS]
    s_rot, s_ref = _pair_sums(a, bp)
    base = (np.abs(a) ** 2).sum(1)[:, None] + (np.abs(b) ** 2).sum(1)[:, None]
    if oriented:
        d = base[:, :3] - 2 * np.abs(s_rot[:, :3])
    else:
        d = base - 2 * np.maximum(np.abs(s_rot), np.abs(s_ref))
    d = np.maximum(d.min(axis=1), 0.0)
    return d[0] if single else d


def distance_to_classes(a: np.ndarray, b: np.ndarray, oriented: bool = False,
                        chunk_elems: int = 4_000_000, with_code: bool = True):
    """D of every face against every class.

    a : (m, 3) complex centred face coordinates;  b : (k, 3) complex centred class coordinates
    Returns D (m, k) float and code (m, k) int8, the best correspondence code (see module doc),
    or only D when ``with_code`` is false (faster).
    """
    m, k = len(a), len(b)
    nperm = 3 if oriented else 6
    bp = b[:, PERMS[:nperm]].reshape(k * nperm, 3)  # (k*p, 3)
    a2 = (a.real ** 2 + a.imag ** 2).sum(1)
    b2 = (b.real ** 2 + b.imag ** 2).sum(1)
    D = np.empty((m, k))
    code = np.empty((m, k), np.int8) if with_code else None
    step = max(1, chunk_elems // max(1, k * nperm))
    bpc = np.conj(bp).T.copy()
    bpt = bp.T.copy()
    for s in range(0, m, step):
        aa = a[s:s + step]
        sr = aa @ bpc
        best = (sr.real ** 2 + sr.imag ** 2).reshape(-1, k, nperm)
        refl = None
        if not oriented:
            sf = aa @ bpt
            ref = (sf.real ** 2 + sf.imag ** 2).reshape(-1, k, nperm)
            if with_code:
                refl = ref > best
            best = np.maximum(best, ref)
        if with_code:
            p = np.argmax(best, axis=2)
            val = np.take_along_axis(best, p[..., None], 2)[..., 0]
            c = 2 * p
            if refl is not None:
                c = c + np.take_along_axis(refl, p[..., None], 2)[..., 0]
            code[s:s + step] = c
        else:
            val = best.max(axis=2)
        D[s:s + step] = np.maximum(a2[s:s + step, None] + b2[None, :] - 2 * np.sqrt(val), 0.0)
    return (D, code) if with_code else D


def place(a: np.ndarray, b: np.ndarray, code: np.ndarray) -> np.ndarray:
    """Best placement of class triangles on faces for given correspondences.

    a : (m, 3) complex face coords, b : (m, 3) complex class coords (one class per face),
    code : (m,) int correspondence codes.
    Returns q (m, 3) complex: the placed class vertex matched to face vertex l, in the face frame.
    """
    perm = PERMS[code // 2]
    refl = (code % 2).astype(bool)
    bp = np.take_along_axis(b, perm, axis=1)
    bq = np.where(refl[:, None], np.conj(bp), bp)
    s = (a * np.conj(bq)).sum(1)
    r = np.where(np.abs(s) > 0, s / np.where(np.abs(s) > 0, np.abs(s), 1.0), 1.0)
    return r[:, None] * bq


def best_placement(a: np.ndarray, b: np.ndarray, oriented: bool = False, minmax: bool = True):
    """Best rigid placement of class triangle b_i on face a_i over all allowed correspondences.

    With ``minmax`` the correspondence is chosen to minimise the max vertex distance (the panel
    gap that certification reports); otherwise the least-squares D.
    Returns q (m, 3) complex, code (m,) int, gap (m,) float (max vertex distance), d (m,) float
    (sum of squared distances).
    """
    m = len(a)
    codes = allowed_codes(oriented)
    best_q = np.zeros((m, 3), complex)
    best_gap = np.full(m, np.inf)
    best_d = np.full(m, np.inf)
    best_code = np.zeros(m, np.int64)
    for c in codes:
        cc = np.full(m, c)
        q = place(a, b, cc)
        dist = np.abs(q - a)
        gap = dist.max(1)
        d = (dist ** 2).sum(1)
        better = gap < best_gap - 1e-15 if minmax else d < best_d - 1e-15
        best_q[better], best_gap[better], best_d[better], best_code[better] = q[better], gap[better], d[better], c
    return best_q, best_code, best_gap, best_d


def to_3d(q: np.ndarray, centroid: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    """Face-frame complex coordinates (m, 3) -> 3D points (m, 3, 3)."""
    return centroid[:, None, :] + q.real[..., None] * e1[:, None, :] + q.imag[..., None] * e2[:, None, :]


def sorted_edge_lengths(tris: np.ndarray) -> np.ndarray:
    """(m, 3) sorted side lengths of (m, 3, d) triangles (a congruence invariant)."""
    t = np.asarray(tris, float)
    e = np.linalg.norm(t[:, [1, 2, 0]] - t, axis=2)
    return np.sort(e, axis=1)
