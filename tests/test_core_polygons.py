"""Congruence of planar polygon panels (equiclass.core.polygons).

Every closed form is checked against a plain batched SVD Kabsch written here (det-corrected, proper
3D rotations) over the allowed vertex correspondences; the pruned nearest-class search against brute
force; the pruning bound itself against the SVD residual.
"""
from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from equiclass.core import polygons as P

SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def kabsch(B2: np.ndarray, A: np.ndarray):
    """Batched SVD Kabsch: planar B (f, n, 2) onto 3D A (f, n, 3), both matched vertex by vertex.
    Returns the residual (f,) and the placed panel normal R e_z (f, 3)."""
    B3 = np.concatenate([B2 - B2.mean(1, keepdims=True), np.zeros(B2.shape[:2] + (1,))], axis=2)
    Ac = A - A.mean(1, keepdims=True)
    U, _, Vt = np.linalg.svd(np.einsum("fni,fnj->fij", B3, Ac))
    V = np.transpose(Vt, (0, 2, 1))
    d = np.sign(np.linalg.det(V @ np.transpose(U, (0, 2, 1))))
    d[d == 0] = 1
    Dg = np.zeros((len(A), 3, 3))
    Dg[:, 0, 0] = Dg[:, 1, 1] = 1
    Dg[:, 2, 2] = d
    R = V @ Dg @ np.transpose(U, (0, 2, 1))
    res = ((np.einsum("fij,fnj->fni", R, B3) - Ac) ** 2).sum((1, 2))
    return res, R[:, :, 2]


def brute_D(A, B, oriented):
    """min over the allowed correspondences of the SVD Kabsch residual; for oriented panels only
    placements whose panel normal faces the face's winding side count (inf otherwise)."""
    n = A.shape[1]
    nrm = P.polygon_normals(A)
    best = np.full(len(A), np.inf)
    for s in P.perms(n, oriented):
        r, ez = kabsch(B[:, s], A)
        if oriented:
            r = np.where((ez * nrm).sum(1) >= -1e-12, r, np.inf)
        best = np.minimum(best, r)
    return best


def rotation(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def random_polygons(rng, f, n, convex=True):
    """(f, n, 2) random simple polygons (star-shaped around the origin, counter-clockwise)."""
    t = np.sort(rng.uniform(0, 2 * np.pi, size=(f, n)), axis=1)
    r = rng.uniform(0.5, 1.5, size=(f, n)) if not convex else np.ones((f, n)) * rng.uniform(0.5, 2, (f, 1))
    return np.stack([r * np.cos(t), r * np.sin(t)], axis=-1)


def lift(B2, R, t):
    B3 = np.concatenate([B2, np.zeros(B2.shape[:-1] + (1,))], axis=-1)
    return B3 @ R.T + t


sides = st.integers(3, 8)
seeds = st.integers(0, 2**32 - 1)


@SETTINGS
@given(n=sides, seed=seeds)
def test_closed_form_equals_svd_kabsch(n, seed):
    """Unoriented D (nuclear norm) = min over 2n correspondences of the proper 3D Kabsch residual,
    for arbitrary (non-planar) faces; the placement realizes it."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(30, n, 3))
    B = P.centred(rng.normal(size=(30, n, 2)))
    c, Ac, nrm = P.face_frames(A)
    D, code = P.pair_distance(Ac, nrm, B)
    ref = brute_D(A, B, False)
    assert np.allclose(D, ref, rtol=1e-9, atol=1e-9)
    Q, _ = P.place(Ac, nrm, B, code)
    assert np.allclose(((Q - Ac) ** 2).sum((1, 2)), D, rtol=1e-8, atol=1e-9)


@SETTINGS
@given(n=sides, seed=seeds)
def test_oriented_matches_kabsch_when_the_optimum_faces_up(n, seed):
    """Oriented D lies between the unoriented D and the SVD brute force restricted to face-up
    optima (per correspondence, the other stationary branch may be better than a face-down
    optimum); where the unconstrained optimum already faces up, all three agree."""
    rng = np.random.default_rng(seed)
    B2 = P.centred(random_polygons(rng, 30, n))
    A = np.stack([lift(B2[i], rotation(rng), rng.normal(size=3)) for i in range(30)])
    A += rng.normal(scale=rng.uniform(0, 0.3), size=A.shape)
    c, Ac, nrm = P.face_frames(A)
    Do, code = P.pair_distance(Ac, nrm, B2, oriented=True)
    Du, _ = P.pair_distance(Ac, nrm, B2)
    assert np.all(Do >= Du - 1e-9)
    ref = brute_D(A, B2, True)
    fin = np.isfinite(ref)
    assert np.all(Do[fin] <= ref[fin] * (1 + 1e-8) + 1e-9)
    up = np.isclose(Do, Du, rtol=1e-12, atol=1e-12)
    assert np.allclose(Do[up], ref[up], rtol=1e-8, atol=1e-9)
    assert up.sum() >= 1
    Q, mirrored = P.place(Ac, nrm, B2, code, oriented=True)
    assert not mirrored.any()
    assert np.allclose(((Q - Ac) ** 2).sum((1, 2)), Do, rtol=1e-8, atol=1e-9)


@SETTINGS
@given(n=sides, seed=seeds, shift=st.integers(0, 7), oriented=st.booleans())
def test_zero_for_congruent_under_motion_and_relabelling(n, seed, shift, oriented):
    rng = np.random.default_rng(seed)
    B = P.centred(P.normal_form(random_polygons(rng, 10, n, convex=False), oriented))
    A = np.stack([np.roll(lift(B[i], rotation(rng), rng.normal(size=3) * 10), shift % n, axis=0)
                  for i in range(10)])
    c, Ac, nrm = P.face_frames(A)
    D, code = P.pair_distance(Ac, nrm, B, oriented)
    scale = (B ** 2).sum((1, 2))
    assert np.all(D <= 1e-9 * scale)
    _, _, gap, _, mirrored = P.best_placement(Ac, nrm, B, oriented)
    assert np.all(gap <= 1e-6) and not mirrored.any()


@SETTINGS
@given(n=sides, seed=seeds, shift=st.integers(0, 7))
def test_mirror_image_free_unless_oriented(n, seed, shift):
    """A face whose winding runs the other way round the panel (the panel's mirror image) is
    congruent with the panel flipped over, and never matched when oriented."""
    rng = np.random.default_rng(seed)
    B = P.centred(random_polygons(rng, 10, n, convex=False))
    # make the polygons clearly asymmetric: perturb the radii
    B = P.centred(B * rng.uniform(0.6, 1.4, size=(10, n, 1)))
    A = np.stack([np.roll(lift(B[i], rotation(rng), rng.normal(size=3))[::-1], shift % n, axis=0)
                  for i in range(10)])
    c, Ac, nrm = P.face_frames(A)
    D, code = P.pair_distance(Ac, nrm, B)
    assert np.all(D <= 1e-9 * (B ** 2).sum((1, 2)))
    _, mirrored = P.place(Ac, nrm, B, code)
    assert mirrored.all()
    Do, _ = P.pair_distance(Ac, nrm, B, oriented=True)
    # the mirror image is congruent only to a mirror-symmetric polygon: compare with B's own mirror
    Bm = B.copy()
    Bm[..., 1] *= -1
    Bm = Bm[:, ::-1]
    Bm3 = np.concatenate([Bm, np.zeros(Bm.shape[:2] + (1,))], 2)
    sym = P.pair_distance(Bm3, P.polygon_normals(Bm3), B, oriented=True)[0]
    assert np.allclose(Do, sym, rtol=1e-6, atol=1e-9)
    scale = (B ** 2).sum((1, 2))
    asym = sym > 1e-3 * scale                 # random polygons are rarely nearly symmetric
    assert np.all(Do[asym] > 1e-6 * scale[asym])


@SETTINGS
@given(seed=seeds, oriented=st.booleans())
def test_triangles_equal_the_triangle_closed_form(seed, oriented):
    from equiclass.core.congruence import congruence_distance
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(40, 3, 3))
    T = rng.normal(size=(40, 3, 3))
    c, Ac, nrm = P.face_frames(A)
    D = P.pair_distance(Ac, nrm, P.face_outline(T, oriented), oriented)[0]
    assert np.allclose(D, congruence_distance(A, T, oriented), rtol=1e-9, atol=1e-10)


@SETTINGS
@given(n=sides, seed=seeds, oriented=st.booleans())
def test_pruning_bound_and_search_equal_brute_force(n, seed, oriented):
    rng = np.random.default_rng(seed)
    k = int(rng.integers(1, 25))
    B = P.centred(P.normal_form(random_polygons(rng, k, n, convex=False), oriented))
    pick = rng.integers(0, k, 60)
    A = np.stack([lift(B[j], rotation(rng), rng.normal(size=3)) for j in pick])
    A += rng.normal(scale=rng.uniform(0, 0.5), size=A.shape)
    c, Ac, nrm = P.face_frames(A)
    Dm, _ = P.distance_matrix(Ac, nrm, B, oriented)
    # the bound, against the SVD brute force (unoriented: the least constrained D)
    lb = ((P.pair_distances_sorted(A)[:, None] - P.pair_distances_sorted(B)[None]) ** 2).sum(-1) / n
    ref = np.stack([brute_D(A, np.repeat(B[j:j + 1], len(A), 0), False) for j in range(k)], 1)
    assert np.all(lb <= ref * (1 + 1e-9) + 1e-12)
    lab, D, code, evals = P.nearest_class(Ac, nrm, B, oriented, return_stats=True)
    assert np.allclose(D, Dm.min(1), rtol=1e-12, atol=1e-12)
    assert np.all((lab == Dm.argmin(1)) | np.isclose(Dm[np.arange(len(A)), lab], Dm.min(1)))
    assert evals <= len(A) * (k + 1)


@SETTINGS
@given(n=sides, seed=seeds, oriented=st.booleans())
def test_procrustes_fit_is_planar_and_monotone(n, seed, oriented):
    rng = np.random.default_rng(seed)
    B = P.centred(P.normal_form(random_polygons(rng, 1, n), oriented))
    A = np.stack([lift(B[0], rotation(rng), rng.normal(size=3)) for _ in range(25)])
    A += rng.normal(scale=0.05, size=A.shape)
    c, Ac, nrm = P.face_frames(A)
    lab = np.zeros(len(A), np.int64)
    start = P.face_outline(A[:1], oriented)
    before = P.pair_distance(Ac, nrm, start[lab], oriented)[0].sum()
    fit = P.fit_canonical(Ac, nrm, lab, start, oriented, steps=3)
    after = P.pair_distance(Ac, nrm, fit[lab], oriented)[0].sum()
    assert fit.shape == (1, n, 2)
    assert after <= before * (1 + 1e-9) + 1e-12
    assert P.signed_area_2d(fit)[0] > 0


def test_planarity_and_normal_form():
    sq = np.array([[[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.2]]], float)
    # the best-fit plane of this quad leaves every vertex 0.05 away
    assert np.isclose(P.planarity(sq)[0], 0.05, atol=1e-3)
    o = P.normal_form(np.array([[[3, 3], [3, 5], [1, 5], [1, 3]]], float))
    assert np.allclose(o[0], [[0, 0], [2, 0], [2, 2], [0, 2]])
