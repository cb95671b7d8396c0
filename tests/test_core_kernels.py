"""The compiled kernels compute what their numpy forms compute, and the engine without them
(no numba, or EQUICLASS_NO_COMPILE=1) still gives a certified answer."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from assign_support import random_classes, random_tris
from equiclass.core import assign as A
from equiclass.core import clustering as C
from equiclass.core import kernels as K
from equiclass.core import solve as S
from equiclass.core.congruence import face_frames_np

pytestmark = pytest.mark.skipif(not K.AVAILABLE, reason="numba is not installed")


_tris = random_tris
_classes = random_classes


def test_the_kernels_use_the_correspondences_of_congruence():
    from equiclass.core.congruence import PERMS
    assert np.array_equal(K._PERMS, PERMS)


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 200), oriented=st.booleans())
def test_pair_kernels_equal_numpy(seed, m, oriented):
    rng = np.random.default_rng(seed)
    a, b = _tris(rng, m), _tris(rng, m)
    D, code = A.pair_distance(a, b, oriented)
    D0, code0 = A.pair_distance_np(a, b, oriented)
    np.testing.assert_allclose(D, D0, rtol=1e-9, atol=1e-12)
    # the codes may differ only where two correspondences tie to rounding: the placement of
    # each code is as close as D says, for every pair
    from equiclass.core.congruence import place
    assert (code != code0).mean() <= 0.05
    for c in (code, code0):
        np.testing.assert_allclose((np.abs(place(a, b, c) - a) ** 2).sum(1), D0, rtol=1e-7,
                                   atol=1e-9)
    gap, d, gcode = A.pair_gap(a, b, oriented)
    gap0, d0, _ = A.pair_gap_np(a, b, oriented)
    np.testing.assert_allclose(gap, gap0, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(d, d0, rtol=1e-9, atol=1e-12)
    if oriented:
        assert set(np.unique(gcode)) <= {0, 2, 4} and set(np.unique(code)) <= {0, 2, 4}
    # a triangle against itself, moved rigidly and relabelled: D and gap 0
    rot = a * np.exp(1j * rng.uniform(0, 6.3, size=(m, 1)))
    Dz, _ = A.pair_distance(rot[:, [1, 2, 0]], a, oriented)
    gz, _, _ = A.pair_gap(rot[:, [1, 2, 0]], a, oriented)
    scale = (np.abs(a) ** 2).sum(1)
    assert np.all(Dz <= 1e-10 * scale) and np.all(gz <= 1e-6 * np.sqrt(scale))


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 250), k=st.integers(1, 80),
       oriented=st.booleans(), near=st.booleans(), with_hint=st.booleans())
def test_compiled_searches_equal_the_tree_searches(seed, m, k, oriented, near, with_hint):
    rng = np.random.default_rng(seed)
    a = _tris(rng, m)
    b = _classes(rng, k, a if near else None)
    hint = rng.integers(-1, len(b) + 2, size=m) if with_hint else None
    fast, tree = A.ClassIndex(b, oriented), A.ClassIndex(b, oriented, compiled=False)
    assert fast.compiled and not tree.compiled
    lab, D, code = fast.nearest(a, hint)
    lab0, D0, code0 = tree.nearest(a, hint)
    np.testing.assert_allclose(D, D0, rtol=1e-9, atol=1e-12)
    # equal labels, except where two classes are equally near to rounding
    diff = lab != lab0
    if diff.any():
        Dm = A.pair_distance_np(a[diff], b[lab[diff]], oriented)[0]
        Dm0 = A.pair_distance_np(a[diff], b[lab0[diff]], oriented)[0]
        np.testing.assert_allclose(Dm, Dm0, rtol=1e-9, atol=1e-12)
    g, gg, _ = fast.smallest_gap(a)
    g0, gg0, _ = tree.smallest_gap(a)
    np.testing.assert_allclose(gg, gg0, rtol=1e-9, atol=1e-12)
    if len(b) > 1:
        np.testing.assert_allclose(fast.second_nearest_D(a, lab0), tree.second_nearest_D(a, lab0),
                                   rtol=1e-9, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 200), k=st.integers(1, 12),
       oriented=st.booleans())
def test_fit_step_equals_numpy(seed, m, k, oriented):
    rng = np.random.default_rng(seed)
    a = _tris(rng, m)
    b = _classes(rng, k)
    lab = rng.integers(0, k, size=m)
    w = rng.uniform(0.1, 2.0, size=m)
    acc, cnt = K.fit_step_k(a, lab, b, w, oriented)
    acc0, cnt0 = C.fit_step_np(a, lab, b, w, oriented)
    np.testing.assert_allclose(cnt, cnt0)
    np.testing.assert_allclose(acc, acc0, rtol=1e-9, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 200), adaptive=st.booleans(),
       pull=st.sampled_from([0.0, 0.1, 0.5]))
def test_frames_and_targets_equal_numpy(seed, m, adaptive, pull):
    rng = np.random.default_rng(seed)
    T = rng.normal(size=(m, 3, 3))
    c, e1, e2, nrm, a = K.frames_k(T)
    c0, e10, e20, a0 = face_frames_np(T)
    for x, y in ((c, c0), (e1, e10), (e2, e20), (a, a0)):
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(nrm, np.cross(e10, e20), atol=1e-9)
    b = _classes(rng, 5)
    lab = rng.integers(0, 5, size=m)
    code = rng.integers(0, 12, size=m)
    keep = rng.random(m) < 0.8
    n0 = rng.normal(size=(m, 3))
    n0 /= np.linalg.norm(n0, axis=1, keepdims=True)
    nc = nrm + 0.2 * rng.normal(size=(m, 3))
    nc /= np.linalg.norm(nc, axis=1, keepdims=True)
    t = S.placed_targets(a, b, lab, code, keep, c, e1, e2, n0, nc, pull, adaptive)
    t0 = S.placed_targets_np(a0, b, lab, code, keep, c0, e10, e20, n0, nc, pull, adaptive)
    np.testing.assert_allclose(t, t0, rtol=1e-8, atol=1e-8)


def test_the_engine_without_compiled_kernels_is_certified_and_close():
    """The numpy fallback (a platform without numba wheels) is a full engine, not a stub."""
    code = (
        "import json, equiclass\n"
        "from equiclass.core import kernels, examples\n"
        "V, F = examples.paraboloid_dome(12)\n"
        "r = equiclass.discretize(V, F, tolerance=0.1)\n"
        "print(json.dumps([kernels.AVAILABLE, r.stats['converged'], r.stats['classes'],"
        " r.stats['max_gap_percent']]))\n")
    out = {}
    for flag in ("0", "1"):
        env = dict(os.environ, EQUICLASS_NO_COMPILE=flag)
        p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                           timeout=300)
        assert p.returncode == 0, p.stderr
        out[flag] = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["0"][0] is True and out["1"][0] is False
    for flag in ("0", "1"):
        assert out[flag][1] is True and out[flag][3] <= 0.1 + 1e-9
    assert abs(out["0"][2] - out["1"][2]) <= 2


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 14), amp=st.floats(0.0, 2.0),
       move=st.sampled_from([1e-4, 1e-2, 0.2]))
def test_tracked_closest_points_are_on_the_surface_and_exact_where_smooth(seed, n, amp, move):
    from equiclass.core import examples
    from equiclass.core.solve import SurfaceProjector
    rng = np.random.default_rng(seed)
    V, F = examples.wavy_sheet(n, size=10.0, amp=amp)
    proj = SurfaceProjector(V, F)
    P = V[F].mean(1)
    proj.closest(P, track="c", exact=True)
    Q = P + rng.normal(size=P.shape) * move
    d2, C, nrm = proj.closest(Q, track="c")
    d2t, Ct, nt = proj.closest(Q)
    # every answer is a point of the surface: never closer than the exact closest point
    back, _, _ = proj.closest(C)
    assert np.all(back <= 1e-18 + 1e-12 * np.abs(C).max() ** 2)
    assert np.all(d2 >= d2t - 1e-12)
    np.testing.assert_allclose(d2, (np.linalg.norm(Q - C, axis=1)) ** 2, rtol=1e-9, atol=1e-15)
    if move <= 1e-2:      # small motion on a smooth sheet: the walk finds the exact point
        np.testing.assert_allclose(d2, d2t, rtol=1e-9, atol=1e-15)
    # a walk that may not step answers from the tree
    proj.WALK_STEPS = 0
    d2z, _, _ = proj.closest(Q + 0.3, track="c")
    np.testing.assert_allclose(d2z, proj.closest(Q + 0.3)[0], rtol=1e-9, atol=1e-15)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 200), oriented=st.booleans(),
       eps=st.sampled_from([0.0, 0.05, 0.3, 10.0]))
def test_gap_of_code_is_exact_over_the_tolerance_and_bounded_under_it(seed, m, oriented, eps):
    rng = np.random.default_rng(seed)
    a = _tris(rng, m)
    b = a * np.exp(1j * rng.uniform(0, 6.3, size=(m, 1))) + 0.1 * rng.normal(size=(m, 3))
    b -= b.mean(1, keepdims=True)
    _, code = A.pair_distance(a, b, oriented)
    g = K.gap_of_code_k(a, b, code, eps, oriented)
    exact, _, _ = A.pair_gap(a, b, oriented)
    over = g > eps
    np.testing.assert_allclose(g[over], exact[over], rtol=1e-12, atol=1e-15)
    assert np.all(g >= exact - 1e-12)            # an upper bound everywhere
    assert np.all((g <= eps) == (exact <= eps))  # the same verdict against the tolerance


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_major=st.integers(1, 40), n_minor=st.integers(1, 40),
       n=st.integers(0, 400))
def test_compressed_pattern_equals_the_sort(seed, n_major, n_minor, n):
    # the solver's fixed pattern: every entry's slot, the minor indices and pointers, the keys
    rng = np.random.default_rng(seed)
    major = rng.integers(0, n_major, n)
    minor = rng.integers(0, n_minor, n)
    got = S._compressed(major, minor, n_major, n_minor)
    ref = S._compressed_np(major, minor, n_major, n_minor)
    for g, r in zip(got, ref):
        assert g.dtype == r.dtype and np.array_equal(g, r)
    inv, idx, ptr, _ = got
    # summing every entry into its slot gives the dense matrix with duplicates summed
    dense = np.zeros((n_major, n_minor))
    np.add.at(dense, (major, minor), 1.0)
    data = np.bincount(inv, minlength=len(idx)).astype(float)
    import scipy.sparse as sp
    M = sp.csr_matrix((data, idx, ptr), shape=(n_major, n_minor)).toarray()
    assert np.array_equal(M, dense)
