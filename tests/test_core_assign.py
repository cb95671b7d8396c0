"""The pruned (branch-and-bound) assignment is exactly the brute-force one.

Brute force here is every face against every class through the same pair kernels; the kernels
themselves are checked against the closed-form matrix D of ``congruence`` and against an SVD Kabsch.
"""
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from assign_support import random_classes, random_tris
from equiclass.core import assign as A
from equiclass.core.congruence import best_placement, distance_to_classes, planar_coords

_tris = random_tris
_classes = random_classes


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 300), k=st.integers(1, 90),
       oriented=st.booleans(), with_hint=st.booleans(), near=st.booleans())
def test_pruned_nearest_equals_brute_force(seed, m, k, oriented, with_hint, near):
    rng = np.random.default_rng(seed)
    a = _tris(rng, m)
    b = _classes(rng, k, a if near else None)
    hint = rng.integers(-1, len(b) + 2, size=m) if with_hint else None
    idx = A.ClassIndex(b, oriented)
    lab, D, code = idx.nearest(a, hint)
    lab0, D0, code0 = A.brute_nearest(a, b, oriented)
    assert np.array_equal(lab, lab0)
    assert np.array_equal(code, code0)
    np.testing.assert_allclose(D, D0, rtol=1e-12, atol=1e-12)  # dense BLAS path below 7 classes


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 300), k=st.integers(1, 90),
       oriented=st.booleans(), near=st.booleans())
def test_pruned_smallest_gap_equals_brute_force(seed, m, k, oriented, near):
    rng = np.random.default_rng(seed)
    a = _tris(rng, m)
    b = _classes(rng, k, a if near else None)
    lab, gap, code = A.ClassIndex(b, oriented).smallest_gap(a)
    lab0, gap0, code0 = A.brute_smallest_gap(a, b, oriented)
    assert np.array_equal(lab, lab0)
    assert np.array_equal(code, code0)
    np.testing.assert_allclose(gap, gap0, rtol=1e-12, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 200), k=st.integers(2, 60),
       oriented=st.booleans())
def test_second_nearest_equals_brute_force(seed, m, k, oriented):
    rng = np.random.default_rng(seed)
    a = _tris(rng, m)
    b = _classes(rng, k)
    lab = rng.integers(0, k, size=m)
    got = A.ClassIndex(b, oriented).second_nearest_D(a, lab)
    D = distance_to_classes(a, b, oriented, with_code=False)
    D[np.arange(m), lab] = np.inf
    np.testing.assert_allclose(got, D.min(1), rtol=1e-9, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), oriented=st.booleans())
def test_pair_kernels_match_the_closed_form_and_the_loop(seed, oriented):
    rng = np.random.default_rng(seed)
    a = _tris(rng, 200)
    b = _classes(rng, 200)
    D, code = A.pair_distance(a, b, oriented)
    full = distance_to_classes(a, b, oriented, with_code=True)
    np.testing.assert_allclose(D, np.diag(full[0]), rtol=1e-10, atol=1e-12)
    _, code_loop, gap_loop, d_loop = best_placement(a, b, oriented, minmax=True)
    gap, d, code_g = A.pair_gap(a, b, oriented)
    np.testing.assert_allclose(gap, gap_loop, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(d, d_loop, rtol=1e-10, atol=1e-12)
    assert np.array_equal(code_g, code_loop)


def _kabsch(P, Q):
    """min over proper rotations R, translations t of sum |R p + t - q|^2 (3D SVD)."""
    P = P - P.mean(0)
    Q = Q - Q.mean(0)
    U, S, Vt = np.linalg.svd(P.T @ Q)
    d = np.sign(np.linalg.det(U @ Vt))
    return (P ** 2).sum() + (Q ** 2).sum() - 2 * (S[0] + S[1] + d * S[2])


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_the_bounds_the_search_stands_on(seed):
    """|sort(e_A) - sort(e_B)|^2 <= 3 D and max |sort(e_A) - sort(e_B)| <= 2 gap, with D from an
    SVD Kabsch over the 6 correspondences (mirror images allowed)."""
    rng = np.random.default_rng(seed)
    TA = rng.normal(size=(3, 3)) * rng.uniform(0.1, 3)
    TB = np.c_[rng.normal(size=(3, 2)) * rng.uniform(0.1, 3), np.zeros(3)]
    D = min(_kabsch(TB[list(p)], TA) for p in A.PERMS)
    sa = A.side_lengths(planar_coords(TA[None]))[0]
    sb = A.side_lengths(planar_coords(TB[None, :, :2]))[0]
    assert ((sa - sb) ** 2).sum() <= 3 * D * (1 + 1e-9) + 1e-12
    gap, _, _ = A.pair_gap(planar_coords(TA[None]), planar_coords(TB[None, :, :2]), False)
    assert np.abs(sa - sb).max() <= 2 * gap[0] * (1 + 1e-9) + 1e-12


def test_the_search_evaluates_few_pairs_on_a_real_state():
    """On clustered data (faces near their classes) the tree visits about one class per face."""
    rng = np.random.default_rng(3)
    b = _classes(rng, 150)
    lab = rng.integers(0, 150, size=5000)
    a = b[lab] * np.exp(1j * rng.uniform(0, 6.3, size=(5000, 1))) + 1e-3 * (
        rng.normal(size=(5000, 3)) + 1j * rng.normal(size=(5000, 3)))
    a -= a.mean(1, keepdims=True)
    idx = A.ClassIndex(b, False)
    got, _, _ = idx.nearest(a, lab)
    assert np.array_equal(got, A.brute_nearest(a, b, False)[0])
    assert idx.pairs_evaluated < 5 * len(a)   # brute force: 150 per face
