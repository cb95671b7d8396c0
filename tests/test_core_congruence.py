"""The congruence distance D of eq. (1), the best rigid placement and the clustering of eq. (2).

Every closed-form result of ``equiclass.core.congruence`` is checked against a plain SVD Kabsch
written here (the paper's method: Arun et al. 1987, det-corrected), over the 6 vertex
correspondences (3 cyclic ones when ``oriented``).
"""
from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from equiclass.core import examples
from equiclass.core.clustering import kmeans, seed_clusters
from equiclass.core.congruence import (
    ALL_CODES,
    ORIENTED_CODES,
    PERMS,
    allowed_codes,
    best_placement,
    congruence_distance,
    distance_to_classes,
    face_frames,
    normal_form,
    outline_coords,
    place,
    planar_coords,
    sorted_edge_lengths,
    to_3d,
)
from equiclass.core.mesh import bbox_diagonal
from equiclass.core.pipeline import clustering_only

SETTINGS = settings(max_examples=50, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])

ALL_PERMS = [list(p) for p in itertools.permutations(range(3))]
CYCLIC_PERMS = [[0, 1, 2], [1, 2, 0], [2, 0, 1]]


# ---------------------------------------------------------------------------------------------
# reference implementations (plain SVD, no closed form)

def kabsch_residual(P: np.ndarray, Q: np.ndarray) -> float:
    """min over proper rotations R (det +1) and translations t of sum |R p_i + t - q_i|^2,
    for (k, d) point sets, by the SVD of the cross-covariance (det-corrected)."""
    pc, qc = P - P.mean(0), Q - Q.mean(0)
    d = P.shape[1]
    U, _, Vt = np.linalg.svd(pc.T @ qc)
    s = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0] * (d - 1) + [s]) @ U.T
    return float(((pc @ R.T - qc) ** 2).sum())


def kabsch_fit(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """P moved by its best proper rigid motion onto Q (same SVD as above)."""
    pc, qc = P - P.mean(0), Q - Q.mean(0)
    d = P.shape[1]
    U, _, Vt = np.linalg.svd(pc.T @ qc)
    s = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0] * (d - 1) + [s]) @ U.T
    return pc @ R.T + Q.mean(0)


def as3d(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, float)
    return T if T.shape[1] == 3 else np.c_[T, np.zeros(len(T))]


def ref_D(A: np.ndarray, B: np.ndarray) -> float:
    """Eq. (1): min over the 6 correspondences of the 3x3 SVD Kabsch residual in space."""
    A3, B3 = as3d(A), as3d(B)
    return min(kabsch_residual(B3[p], A3) for p in ALL_PERMS)


def plane_coords(T: np.ndarray) -> np.ndarray:
    """(3, 2) centred coordinates of a triangle in a right-handed frame about its winding normal.
    The x axis is taken along edge 1->2 (not the engine's edge 0->1): any such frame will do."""
    T = np.asarray(T, float)
    if T.shape[1] == 2:
        return T - T.mean(0)
    n = np.cross(T[1] - T[0], T[2] - T[0])
    n /= np.linalg.norm(n)
    e1 = (T[2] - T[1]) / np.linalg.norm(T[2] - T[1])
    e2 = np.cross(n, e1)
    c = T - T.mean(0)
    return np.stack([c @ e1, c @ e2], axis=1)


def ref_D_oriented(A: np.ndarray, B: np.ndarray) -> float:
    """One-sided panels: in-plane rotations only (2x2 SVD, det +1), cyclic correspondences."""
    a, b = plane_coords(A), plane_coords(B)
    return min(kabsch_residual(b[p], a) for p in CYCLIC_PERMS)


def ref_gap(face: np.ndarray, outline: np.ndarray, oriented: bool) -> float:
    """Certified panel gap: the max vertex distance of the best placement of ``outline`` on
    ``face``; each correspondence (and, unoriented, each of rotation / reflection) takes its
    least-squares rigid motion, the gap is the smallest max distance over them."""
    a = plane_coords(face)
    o = np.asarray(outline, float)
    shapes = [o] if oriented else [o, o * [1.0, -1.0]]
    best = np.inf
    for shape in shapes:
        for p in (CYCLIC_PERMS if oriented else ALL_PERMS):
            placed = kabsch_fit(shape[p], a)
            best = min(best, float(np.linalg.norm(placed - a, axis=1).max()))
    return best


def size2(T: np.ndarray) -> float:
    """sum of squared distances to the centroid (the scale D is measured against)."""
    T = np.asarray(T, float)
    return float(((T - T.mean(0)) ** 2).sum())


def signed_area2d(t: np.ndarray) -> float:
    return 0.5 * float((t[1, 0] - t[0, 0]) * (t[2, 1] - t[0, 1])
                       - (t[2, 0] - t[0, 0]) * (t[1, 1] - t[0, 1]))


def quality(T: np.ndarray) -> float:
    """4 sqrt(3) area / sum of squared sides: 1 for equilateral, 0 for degenerate."""
    T = as3d(T)
    area = 0.5 * np.linalg.norm(np.cross(T[1] - T[0], T[2] - T[0]))
    s2 = ((T[[1, 2, 0]] - T) ** 2).sum()
    return float(4 * np.sqrt(3) * area / s2) if s2 > 0 else 0.0


def scalene_margin(T: np.ndarray) -> float:
    """Smallest relative difference between two side lengths (0 for an isosceles triangle)."""
    e = np.sort(np.linalg.norm(as3d(T)[[1, 2, 0]] - as3d(T), axis=1))
    return float(min(e[1] - e[0], e[2] - e[1]) / e[2])


# ---------------------------------------------------------------------------------------------
# strategies

coord = st.floats(-10, 10, allow_nan=False, allow_infinity=False)


@st.composite
def triangles(draw, dim=3, min_quality=0.05):
    T = np.array([[draw(coord) for _ in range(dim)] for _ in range(3)])
    assume(np.ptp(T, axis=0).max() > 1e-2)
    assume(quality(T) > min_quality)
    return T


@st.composite
def rotations(draw):
    q = np.array([draw(st.floats(-1, 1)) for _ in range(4)])
    assume(np.linalg.norm(q) > 0.1)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


translations = st.lists(st.floats(-100, 100), min_size=3, max_size=3).map(np.array)
perms = st.sampled_from(ALL_PERMS)
cyclic = st.sampled_from(CYCLIC_PERMS)
angles = st.floats(0, 2 * np.pi)


def rot2(t: float) -> np.ndarray:
    return np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])


def close(x, y, scale, rel=1e-9):
    return abs(float(x) - float(y)) <= rel * scale


# ---------------------------------------------------------------------------------------------
# D: symmetric, congruence-invariant, equal to the SVD reference

@SETTINGS
@given(triangles(), triangles())
def test_D_symmetric_3d(A, B):
    s = size2(A) + size2(B)
    assert close(congruence_distance(A, B), congruence_distance(B, A), s)
    assert close(congruence_distance(A, B, oriented=True), congruence_distance(B, A, oriented=True), s)


@SETTINGS
@given(triangles(dim=2), triangles(dim=3))
def test_D_symmetric_mixed_2d_3d(A2, B3):
    s = size2(A2) + size2(B3)
    assert close(congruence_distance(A2, B3), congruence_distance(B3, A2), s)


@SETTINGS
@given(triangles(), triangles())
def test_D_equals_svd_kabsch_over_six_correspondences(A, B):
    s = size2(A) + size2(B)
    D = congruence_distance(A, B)
    assert D >= 0
    assert close(D, ref_D(A, B), s), (D, ref_D(A, B))


@SETTINGS
@given(triangles(dim=2), triangles(dim=2))
def test_D_equals_svd_kabsch_for_planar_triangles(A, B):
    s = size2(A) + size2(B)
    assert close(congruence_distance(A, B), ref_D(A, B), s)


@SETTINGS
@given(st.lists(triangles(), min_size=1, max_size=6), st.data())
def test_D_vectorized_over_pairs_equals_one_by_one(As, data):
    Bs = [data.draw(triangles()) for _ in As]
    A, B = np.stack(As), np.stack(Bs)
    D = congruence_distance(A, B)
    assert D.shape == (len(As),)
    for i in range(len(As)):
        assert close(D[i], ref_D(As[i], Bs[i]), size2(As[i]) + size2(Bs[i]))


@SETTINGS
@given(triangles(), rotations(), translations, perms, st.booleans())
def test_D_zero_under_rigid_motion_reflection_and_relabelling_3d(A, R, t, p, reflect):
    M = R @ np.diag([-1.0, 1, 1]) if reflect else R
    B = (A @ M.T + t)[p]
    assert congruence_distance(A, B) <= 1e-9 * size2(A)
    assert congruence_distance(B, A) <= 1e-9 * size2(A)


@SETTINGS
@given(triangles(dim=2), angles, st.lists(st.floats(-100, 100), min_size=2, max_size=2),
       perms, st.booleans())
def test_D_zero_under_rigid_motion_reflection_and_relabelling_2d(A, theta, t, p, reflect):
    B = A * ([-1.0, 1.0] if reflect else [1.0, 1.0])
    B = (B @ rot2(theta).T + np.array(t))[p]
    assert congruence_distance(A, B) <= 1e-9 * size2(A)


@SETTINGS
@given(triangles(dim=2), rotations(), translations, perms)
def test_D_zero_between_planar_triangle_and_its_copy_in_space(A2, R, t, p):
    B3 = (as3d(A2) @ R.T + t)[p]
    assert congruence_distance(A2, B3) <= 1e-9 * size2(A2)


@SETTINGS
@given(triangles(), triangles(), st.floats(0.01, 100))
def test_D_scales_as_s_squared(A, B, s):
    D = congruence_distance(A, B)
    Ds = congruence_distance(s * A, s * B)
    assert close(Ds, s * s * D, s * s * (size2(A) + size2(B)))
    Do = congruence_distance(A, B, oriented=True)
    assert close(congruence_distance(s * A, s * B, oriented=True), s * s * Do,
                 s * s * (size2(A) + size2(B)))


@SETTINGS
@given(triangles(), triangles())
def test_D_positive_for_non_congruent_triangles(A, B):
    e = sorted_edge_lengths(np.stack([A, B]))
    assume(np.abs(e[0] - e[1]).max() > 0.05 * e.max())
    assert congruence_distance(A, B) > 1e-8 * (size2(A) + size2(B))


# ---------------------------------------------------------------------------------------------
# oriented D: 3 cyclic correspondences, rotations only

@SETTINGS
@given(triangles(), triangles())
def test_oriented_D_equals_rotation_only_kabsch_over_cyclic_correspondences(A, B):
    s = size2(A) + size2(B)
    Do = congruence_distance(A, B, oriented=True)
    assert close(Do, ref_D_oriented(A, B), s), (Do, ref_D_oriented(A, B))
    assert Do >= congruence_distance(A, B) - 1e-9 * s  # fewer correspondences, never smaller


@SETTINGS
@given(triangles(dim=2), triangles(dim=2))
def test_oriented_D_planar_equals_reference(A, B):
    assert close(congruence_distance(A, B, oriented=True), ref_D_oriented(A, B),
                 size2(A) + size2(B))


@SETTINGS
@given(triangles(dim=2, min_quality=0.1), angles, cyclic)
def test_oriented_D_never_matches_a_scalene_triangle_to_its_mirror_image_2d(A, theta, p):
    assume(scalene_margin(A) > 0.05)
    mirror = (A * [-1.0, 1.0]) @ rot2(theta).T
    assert congruence_distance(A, mirror) <= 1e-9 * size2(A)          # unoriented: congruent
    Do = congruence_distance(A, mirror[p], oriented=True)
    assert Do > 1e-4 * size2(A), Do
    assert close(Do, ref_D_oriented(A, mirror[p]), 2 * size2(A))


@SETTINGS
@given(triangles(min_quality=0.1), rotations(), translations, st.sampled_from([[0, 2, 1], [2, 1, 0], [1, 0, 2]]))
def test_oriented_D_never_matches_the_reversed_winding_3d(A, R, t, odd):
    # in space, the mirror image of a one-sided panel is the same triangle wound the other way
    assume(scalene_margin(A) > 0.05)
    B = (A @ R.T + t)[odd]
    assert congruence_distance(A, B) <= 1e-9 * size2(A)
    assert congruence_distance(A, B, oriented=True) > 1e-4 * size2(A)


@SETTINGS
@given(triangles(), rotations(), translations, cyclic)
def test_oriented_D_matches_rotated_copies_3d(A, R, t, p):
    B = (A @ R.T + t)[p]
    assert congruence_distance(A, B, oriented=True) <= 1e-9 * size2(A)


@SETTINGS
@given(triangles(dim=2), angles, cyclic)
def test_oriented_D_matches_rotated_copies_2d(A, theta, p):
    B = (A @ rot2(theta).T + 3.0)[p]
    assert congruence_distance(A, B, oriented=True) <= 1e-9 * size2(A)


def test_allowed_codes():
    assert list(allowed_codes(False)) == list(ALL_CODES) == list(range(12))
    assert list(allowed_codes(True)) == list(ORIENTED_CODES) == [0, 2, 4]
    # codes 0, 2, 4 are the cyclic correspondences, unreflected
    for c in ORIENTED_CODES:
        assert PERMS[c // 2].tolist() in CYCLIC_PERMS and c % 2 == 0


def test_single_pair_returns_a_scalar():
    A = np.array([[0.0, 0, 0], [1, 0, 0], [0, 2, 0]])
    B = np.array([[0.0, 0], [1, 0], [0, 2.5]])
    d = congruence_distance(A, B)
    assert np.ndim(d) == 0
    assert d == pytest.approx(ref_D(A, B), rel=1e-9, abs=1e-12)


# ---------------------------------------------------------------------------------------------
# frames, normal form, distance_to_classes, placement

@SETTINGS
@given(st.lists(triangles(), min_size=1, max_size=5))
def test_face_frames_reconstruct_the_triangles(tris):
    T = np.stack(tris)
    c, e1, e2, a = face_frames(T)
    assert np.allclose(c, T.mean(1))
    assert np.allclose((e1 * e2).sum(1), 0, atol=1e-12)
    assert np.allclose(np.linalg.norm(e1, axis=1), 1) and np.allclose(np.linalg.norm(e2, axis=1), 1)
    n = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    assert np.allclose(np.cross(e1, e2), n, atol=1e-9)      # right-handed about the winding normal
    assert np.allclose(to_3d(a, c, e1, e2), T, atol=1e-9 * (1 + np.abs(T).max()))
    assert np.allclose(a.sum(1), 0, atol=1e-9 * (1 + np.abs(T).max()))


@SETTINGS
@given(st.lists(triangles(), min_size=1, max_size=5), st.booleans())
def test_normal_form_is_the_papers_form_and_congruent(tris, oriented):
    T = np.stack(tris)
    a = planar_coords(T)
    o = normal_form(a, oriented)
    assert o.shape == (len(T), 3, 2)
    assert np.all(o[:, 0] == 0) and np.all(o[:, 1, 1] == 0) and np.all(o[:, 1, 0] > 0)
    assert np.all(o[:, 2, 1] >= 0)
    for i in range(len(T)):
        s = size2(T[i])
        assert congruence_distance(T[i], o[i]) <= 1e-9 * s
        if oriented:
            assert congruence_distance(T[i], o[i], oriented=True) <= 1e-9 * s
    assert np.allclose(outline_coords(o).sum(1), 0, atol=1e-9)


@SETTINGS
@given(st.lists(triangles(), min_size=1, max_size=5), st.lists(triangles(), min_size=1, max_size=4),
       st.booleans())
def test_distance_to_classes_matrix_and_codes(faces, classes, oriented):
    F, C = np.stack(faces), np.stack(classes)
    a = planar_coords(F)
    b = outline_coords(normal_form(planar_coords(C), oriented))
    D, code = distance_to_classes(a, b, oriented)
    assert D.shape == code.shape == (len(F), len(C))
    assert set(np.unique(code)) <= set(allowed_codes(oriented).tolist())
    D2 = distance_to_classes(a, b, oriented, with_code=False)
    assert np.allclose(D, D2, rtol=0, atol=1e-12 * (1 + D.max()))
    for i, j in itertools.product(range(len(F)), range(len(C))):
        s = size2(F[i]) + size2(C[j])
        ref = ref_D_oriented(F[i], C[j]) if oriented else ref_D(F[i], C[j])
        assert close(D[i, j], ref, s)
        # the returned correspondence really achieves D
        q = place(a[i:i + 1], b[j:j + 1], code[i:i + 1, j])
        assert close((np.abs(q - a[i]) ** 2).sum(), D[i, j], s)


@SETTINGS
@given(st.lists(triangles(), min_size=1, max_size=5), st.data(), st.booleans())
def test_best_placement_gap_bounds_and_placed_shape(faces, data, oriented):
    F = np.stack(faces)
    C = np.stack([data.draw(triangles()) for _ in faces])
    a = planar_coords(F)
    b = outline_coords(normal_form(planar_coords(C), oriented))
    q, code, gap, d = best_placement(a, b, oriented, minmax=True)
    q2, code2, gap2, d2 = best_placement(a, b, oriented, minmax=False)
    for i in range(len(F)):
        s = size2(F[i]) + size2(C[i])
        D = ref_D_oriented(F[i], C[i]) if oriented else ref_D(F[i], C[i])
        assert int(code[i]) in allowed_codes(oriented) and int(code2[i]) in allowed_codes(oriented)
        # least squares: d is D; the gap is the max vertex distance of that placement
        assert close(d2[i], D, s)
        assert gap2[i] == pytest.approx(np.abs(q2[i] - a[i]).max(), rel=1e-12, abs=1e-15)
        # min-max: gap >= RMS vertex distance >= sqrt(D/3) and <= the least-squares gap <= sqrt(D)
        assert gap[i] == pytest.approx(np.abs(q[i] - a[i]).max(), rel=1e-12, abs=1e-15)
        tol = 1e-7 * np.sqrt(s)
        assert gap[i] >= np.sqrt(d[i] / 3) - tol
        assert gap[i] >= np.sqrt(D / 3) - tol
        assert gap[i] <= gap2[i] + tol
        assert gap2[i] <= np.sqrt(D) + tol
        assert d[i] >= D - 1e-9 * s
        # ... and equals the reference min-max over the allowed placements
        o = normal_form(b[i:i + 1], oriented)[0]
        assert gap[i] == pytest.approx(ref_gap(F[i], o, oriented), rel=1e-7, abs=1e-9 * np.sqrt(s))
        # the placed panel is the class triangle, rigidly moved
        for qq in (q[i], q2[i]):
            placed = np.stack([qq.real, qq.imag], 1)
            assert np.allclose(sorted_edge_lengths(placed[None]), sorted_edge_lengths(o[None]),
                               atol=1e-9 * np.sqrt(s))
            if oriented:  # never flipped over
                assert signed_area2d(placed) > 0


@SETTINGS
@given(triangles(), rotations(), translations, perms)
def test_sorted_edge_lengths_invariant(A, R, t, p):
    B = (A @ R.T + t)[p]
    assert np.allclose(sorted_edge_lengths(A[None]), sorted_edge_lengths(B[None]), atol=1e-9 * np.abs(A).max())


# ---------------------------------------------------------------------------------------------
# clustering (eq. 2)

@pytest.mark.parametrize("v,k", [(2, 2), (3, 2), (4, 5), (6, 6)])
def test_clustering_finds_the_exact_classes_of_geodesic_spheres(v, k):
    V, F = examples.geodesic_sphere(v)
    eps = 1e-9 * bbox_diagonal(V)
    out = clustering_only(V, F, eps)
    assert out is not None
    b, labels, gap = out
    assert len(b) == k
    assert gap.max() <= eps
    assert sorted(np.unique(labels)) == list(range(k))
    # every member is congruent to its class, by the reference gap
    o = normal_form(b)
    for f in range(0, len(F), max(1, len(F) // 60)):
        assert ref_gap(V[F[f]], o[labels[f]], False) <= 1e-7


@pytest.mark.parametrize("v", [3, 4, 6])
def test_clustering_is_deterministic(v):
    V, F = examples.geodesic_sphere(v)
    eps = 1e-9 * bbox_diagonal(V)
    b1, l1, g1 = clustering_only(V, F, eps)
    b2, l2, g2 = clustering_only(V.copy(), F.copy(), eps)
    assert np.array_equal(l1, l2)
    assert np.array_equal(b1, b2)
    a = face_frames(V[F])[3]
    s1 = seed_clusters(a, 4, False)
    s2 = seed_clusters(a.copy(), 4, False)
    assert np.array_equal(s1[1], s2[1]) and np.array_equal(s1[0], s2[0])


def test_clustering_classes_are_congruence_classes_of_edge_lengths():
    # v=4 sphere: two faces are in the same class exactly when their sorted edge lengths agree
    V, F = examples.geodesic_sphere(4)
    b, labels, gap = clustering_only(V, F, 1e-9 * bbox_diagonal(V))
    e = np.round(sorted_edge_lengths(V[F]), 9)
    _, by_lengths = np.unique(e, axis=0, return_inverse=True)
    pairs = set(zip(labels.tolist(), by_lengths.reshape(-1).tolist()))
    assert len(pairs) == len(b) == len(np.unique(by_lengths))


def test_kmeans_keeps_exact_classes_and_drops_empty_ones():
    V, F = examples.geodesic_sphere(3)
    a = face_frames(V[F])[3]
    b, lab, D, code = seed_clusters(a, 2, False)
    assert len(b) == 2 and D.max() <= 1e-12 * (np.abs(a) ** 2).sum(1).mean()
    # a third, duplicate class gets no members and is dropped
    b3 = np.concatenate([b, b[:1]])
    b_out, lab_out, D_out, _ = kmeans(a, b3, False)
    assert len(b_out) == 2
    assert D_out.max() <= 1e-12 * (np.abs(a) ** 2).sum(1).mean()


def test_clustering_only_respects_max_classes():
    V, F = examples.geodesic_sphere(6)
    assert clustering_only(V, F, 1e-9 * bbox_diagonal(V), max_classes=3) is None


def test_oriented_clustering_separates_mirror_images():
    # a strip of a scalene triangle and its mirror image: one class unoriented, two oriented
    o = np.array([[0.0, 0.0], [3.0, 0.0], [1.0, 1.7]])
    tris = []
    for k in range(6):
        t = o + [4.0 * k, 0.0]
        if k % 2:
            t = (o * [-1.0, 1.0])[[0, 2, 1]] + [4.0 * k + 3.0, 0.0]  # mirrored, wound CCW
        tris.append(np.c_[t, np.zeros(3)])
    V = np.concatenate(tris)
    F = np.arange(len(V)).reshape(-1, 3)
    eps = 1e-9 * bbox_diagonal(V)
    assert len(clustering_only(V, F, eps, oriented=False)[0]) == 1
    assert len(clustering_only(V, F, eps, oriented=True)[0]) == 2
