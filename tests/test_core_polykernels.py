"""The polygon kernels of both backends (core.backend: the numpy reference forms of core.polygons
and the compiled ones of core.polykernels) give the same answers: each test runs on every backend
through the ``ops`` fixture, and the compiled kernels are compared with the reference on random
faces, noisy copies of random classes and degenerate (symmetric, flat) cases."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from equiclass.core import backend

SETTINGS = settings(max_examples=25, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
BACKENDS = backend.polygon_backends()
REF = BACKENDS["numpy"]


@pytest.fixture(params=sorted(BACKENDS))
def ops(request):
    return BACKENDS[request.param]


def rotation(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q if np.linalg.det(q) > 0 else -q


def case(n, seed, f=12, k=5, noise=0.05):
    """k random planar classes; f faces, each a class moved rigidly, relabelled, bent out of plane
    by ``noise``; returns A, normal (of the faces), B (classes)."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0, 2 * np.pi, size=(k, n)), axis=1)
    r = rng.uniform(0.5, 1.5, size=(k, n))
    B = REF.centred(np.stack([r * np.cos(t), r * np.sin(t)], -1))
    lab = rng.integers(0, k, f)
    P = []
    for i in range(f):
        b3 = np.c_[np.roll(B[lab[i]], rng.integers(n), axis=0), np.zeros(n)]
        if rng.random() < 0.5:
            b3 = b3[::-1]
        P.append(b3 @ rotation(rng).T + rng.normal(size=3) + noise * rng.normal(size=(n, 3)))
    _, A, nrm = REF.face_frames(np.asarray(P))
    return A, nrm, B


sides = st.integers(3, 8)
seeds = st.integers(0, 2 ** 31 - 1)


@SETTINGS
@given(n=sides, seed=seeds, oriented=st.booleans())
def test_distances_and_placements_equal_the_reference(ops, n, seed, oriented):
    A, nrm, B = case(n, seed)
    c, A2, nrm2 = ops.face_frames(A + 1.0)
    np.testing.assert_allclose(A2, A, atol=1e-12)
    np.testing.assert_allclose(nrm2, REF.polygon_normals(A), atol=1e-12)
    Dm, cm = ops.distance_matrix(A, nrm, B, oriented)
    Dr, _ = REF.distance_matrix(A, nrm, B, oriented)
    np.testing.assert_allclose(Dm, Dr, rtol=1e-9, atol=1e-12)
    lab = np.argmin(Dr, axis=1)
    D, code = ops.pair_distance(A, nrm, B[lab], oriented)
    np.testing.assert_allclose(D, Dr[np.arange(len(A)), lab], rtol=1e-9, atol=1e-12)
    # the placement of the code found has the distance found (whichever of equal codes it is)
    Q, mir = ops.place(A, nrm, B[lab], code, oriented)
    np.testing.assert_allclose(((Q - A) ** 2).sum((1, 2)), D, rtol=1e-7, atol=1e-10)
    Qr, mr = REF.place(A, nrm, B[lab], code, oriented)
    np.testing.assert_allclose(Q, Qr, atol=1e-9)
    assert np.array_equal(mir, mr)
    # the gap of that placement bounds the panel gap (the best correspondence) from above
    pg = ops.placed_gap(A, nrm, B[lab], code, oriented)
    np.testing.assert_allclose(pg, np.linalg.norm(Qr - A, axis=2).max(1), rtol=1e-9, atol=1e-12)
    assert np.all(pg >= REF.best_placement(A, nrm, B[lab], oriented)[2] - 1e-12)
    for minmax in (True, False):
        Q, c_, g, d, m_ = ops.best_placement(A, nrm, B[lab], oriented, minmax=minmax)
        Qr, cr, gr, dr, mr = REF.best_placement(A, nrm, B[lab], oriented, minmax=minmax)
        np.testing.assert_allclose(g, gr, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(d, dr, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(Q - A, axis=2).max(1), g, rtol=1e-9, atol=1e-12)
    est = ops.aligned_members(A, nrm, B[lab], code, oriented)
    np.testing.assert_allclose(est, REF.aligned_members(A, nrm, B[lab], code, oriented), atol=1e-9)


@SETTINGS
@given(n=sides, seed=seeds, oriented=st.booleans(), k=st.integers(1, 12))
def test_the_pruned_search_equals_brute_force(ops, n, seed, oriented, k):
    A, nrm, B = case(n, seed, f=20, k=k, noise=0.2)
    lab, D, code, evals = ops.nearest_class(A, nrm, B, oriented, return_stats=True)
    Dm, _ = REF.distance_matrix(A, nrm, B, oriented)
    np.testing.assert_allclose(D, Dm.min(1), rtol=1e-9, atol=1e-12)
    assert np.all(Dm[np.arange(len(A)), lab] <= Dm.min(1) * (1 + 1e-9) + 1e-12)
    assert len(A) <= evals <= len(A) * k
    np.testing.assert_allclose(ops.pair_distances_sorted(A), REF.pair_distances_sorted(A),
                               atol=1e-12)


@SETTINGS
@given(n=sides, seed=seeds, oriented=st.booleans())
def test_the_procrustes_fit_equals_the_reference(ops, n, seed, oriented):
    A, nrm, B = case(n, seed, f=30, k=3, noise=0.02)
    lab, _, _ = REF.nearest_class(A, nrm, B, oriented)
    fit = ops.fit_canonical(A, nrm, lab, B, oriented, steps=2)
    np.testing.assert_allclose(fit, REF.fit_canonical(A, nrm, lab, B, oriented, steps=2), atol=1e-8)
    # the members' best correspondences, when known (the loop's), are the ones the fit finds
    _, code = REF.pair_distance(A, nrm, B[lab], oriented)
    np.testing.assert_allclose(ops.fit_canonical(A, nrm, lab, B, oriented, steps=2, codes=code), fit,
                               atol=1e-12)


@SETTINGS
@given(n=sides, seed=seeds, flat=st.sampled_from([1.0, 1e-4, 1e-9, 0.0]))
def test_planarity_equals_the_reference_and_measures_the_best_plane(ops, n, seed, flat):
    """The max vertex distance to the least-squares plane: the reference's eigh, the kernel's
    Jacobi rotations; zero for planar faces, rigid-motion invariant."""
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(20, n, 3))
    P[..., 2] *= flat
    pl = ops.planarity(P)
    np.testing.assert_allclose(pl, REF.planarity(P), atol=1e-12 * (1 + np.abs(P).max()))
    Pm = P @ rotation(rng).T + rng.normal(size=3)
    np.testing.assert_allclose(ops.planarity(Pm), pl, atol=1e-9)
    if flat == 0.0:
        assert np.all(pl <= 1e-12)
    if n == 3:
        assert np.all(pl <= 1e-12)     # three points are always planar


@SETTINGS
@given(n=sides, seed=seeds)
def test_the_normal_pull_equals_the_reference(ops, n, seed):
    """``rotate_toward`` (section 3.2's rotation about the centroid, by a fraction of the angle
    between two normals), including the fraction 0 and parallel or opposite normals."""
    from equiclass.core.solve import rotate_toward
    rng = np.random.default_rng(seed)
    T = rng.normal(size=(10, n, 3))
    m = rng.normal(size=(10, 3))
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    nt = rng.normal(size=(10, 3))
    nt /= np.linalg.norm(nt, axis=1, keepdims=True)
    nt[0], nt[1] = m[0], -m[1]
    frac = rng.uniform(0, 1, 10)
    for f in (frac, 0.3, 0.0):
        np.testing.assert_allclose(ops.rotate_toward(T, m, nt, f), rotate_toward(T, m, nt, f),
                                   atol=1e-12)
    R = ops.rotate_toward(T, m, nt, frac)          # a rigid motion of each polygon
    d0 = np.linalg.norm(T[:, :, None] - T[:, None], axis=-1)
    np.testing.assert_allclose(np.linalg.norm(R[:, :, None] - R[:, None], axis=-1)[2:], d0[2:],
                               atol=1e-12)


@SETTINGS
@given(n=sides, seed=seeds)
def test_the_twist_kept_in_a_target_equals_the_reference(ops, n, seed):
    """``keep_twist``: a weight 1 leaves the target as it is; else the target moves along its own
    normal by (w - 1) / w of each face vertex's height over its centroid (the face's twist)."""
    rng = np.random.default_rng(seed)
    f = 12
    T = np.concatenate([rng.normal(size=(f, n, 2)), np.zeros((f, n, 1))], -1)   # planar targets
    X = rng.normal(size=(f, n, 3))
    m = np.tile([0.0, 0.0, 1.0], (f, 1))
    w = rng.uniform(1, 6, f)
    w[::3] = 1.0
    out = ops.keep_twist(T, X, m, w)
    np.testing.assert_allclose(out, REF.keep_twist(T, X, m, w), atol=1e-12)
    np.testing.assert_array_equal(out[::3], T[::3])
    h = X[..., 2] - X[..., 2].mean(1, keepdims=True)
    # (the planar targets' normal, turned to m's side, is +z whatever their winding)
    np.testing.assert_allclose(out[..., 2], ((w - 1) / w)[:, None] * h, atol=1e-12)
    np.testing.assert_allclose(out[..., :2], T[..., :2], atol=1e-12)


@pytest.mark.parametrize("oriented", [False, True])
def test_symmetric_and_flat_faces(ops, oriented):
    """A square on a square (8 equal correspondences), a face whose p x q vanishes (a collinear
    class): the kernels answer what the reference answers."""
    sq = np.array([[1.0, 1, 0], [-1, 1, 0], [-1, -1, 0], [1, -1, 0]])
    A = np.stack([sq, sq[::-1] * [1, 1, 0]])
    nrm = REF.polygon_normals(A)
    B = REF.centred(np.array([[[0.0, 0], [2, 0], [2, 2], [0, 2]], [[0.0, 0], [1, 0], [2, 0], [3, 0.0]]]))
    D, _ = ops.distance_matrix(A, nrm, B, oriented)
    np.testing.assert_allclose(D, REF.distance_matrix(A, nrm, B, oriented)[0], atol=1e-12)
    assert D[0, 0] == pytest.approx(0.0, abs=1e-12)
    for j in (0, 1):
        Bj = np.repeat(B[j:j + 1], 2, axis=0)
        Q, _, g, _, _ = ops.best_placement(A, nrm, Bj, oriented)
        np.testing.assert_allclose(g, REF.best_placement(A, nrm, Bj, oriented)[2], atol=1e-12)
        assert np.isfinite(Q).all()


def test_the_backend_is_chosen_once():
    from equiclass.core import kernels
    assert backend.COMPILED == kernels.AVAILABLE
    assert ("compiled" in BACKENDS) == kernels.AVAILABLE
    assert backend.polygons.COMPILED == backend.COMPILED
    if backend.COMPILED:
        from equiclass.core import polykernels
        assert backend.polygons.nearest_class is polykernels.nearest_class


#: the triangle kernels chosen by ``kernels.compiled_or``: (module, name, its numpy form)
TRIANGLE_KERNELS = [("assign", "pair_distance", "pair_distance_np"), ("assign", "pair_gap", "pair_gap_np"),
                    ("clustering", "fit_step", "fit_step_np"),
                    ("clustering", "distance_to_classes_for_labels", "distance_to_classes_for_labels_np"),
                    ("congruence", "face_frames", "face_frames_np"),
                    ("solve", "_compressed", "_compressed_np"), ("solve", "placed_targets", "placed_targets_np"),
                    ("faces", "least_squares_gap", "least_squares_gap_np")]


def test_the_triangle_kernels_are_chosen_once_at_import():
    """Each name is its compiled wrapper when the kernels load and its numpy form when they do
    not (a child process with EQUICLASS_NO_COMPILE=1): no call site asks which one runs."""
    import importlib
    import json
    import os
    import subprocess
    import sys

    from equiclass.core import kernels
    for mod, name, ref in TRIANGLE_KERNELS:
        m = importlib.import_module(f"equiclass.core.{mod}")
        assert (getattr(m, name) is getattr(m, ref)) == (not kernels.AVAILABLE), (mod, name)
    code = ("import importlib, json; from equiclass.core import kernels, solve; "
            f"ks = {TRIANGLE_KERNELS!r}; "
            "print(json.dumps([kernels.AVAILABLE, solve._WALK is None] + [getattr(importlib.import_module("
            "'equiclass.core.' + m), n) is getattr(importlib.import_module('equiclass.core.' + m), r) "
            "for m, n, r in ks]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, EQUICLASS_NO_COMPILE="1"))
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got[0] is False and all(got[1:]), got


@SETTINGS
@given(n=st.integers(3, 8), seed=st.integers(0, 2 ** 31 - 1), oriented=st.booleans(),
       k=st.integers(2, 12))
def test_the_second_nearest_class_equals_brute_force(ops, n, seed, oriented, k):
    """``nearest_class(..., skip=)``: the nearest class but the one skipped (-1: none)."""
    A, nrm, B = case(n, seed, f=20, k=k, noise=0.2)
    lab, _, _ = ops.nearest_class(A, nrm, B, oriented)
    skip = np.where(np.arange(len(A)) % 3 == 0, -1, lab)
    lab2, D2, _ = ops.nearest_class(A, nrm, B, oriented, skip=skip)
    Dm, _ = REF.distance_matrix(A, nrm, B, oriented)
    Dm[np.flatnonzero(skip >= 0), skip[skip >= 0]] = np.inf
    np.testing.assert_allclose(D2, Dm.min(1), rtol=1e-9, atol=1e-12)
    assert np.all(lab2 != skip)


@SETTINGS
@given(n=st.integers(3, 8), seed=st.integers(0, 2 ** 31 - 1))
def test_the_face_frames_equal_the_reference(ops, n, seed):
    """``face_frames``: vertex means, centred vertices and unit normals, in one pass compiled."""
    A, _, _ = case(n, seed)
    P = A + np.random.default_rng(seed).normal(size=(len(A), 1, 3))
    for got, want in zip(ops.face_frames(P), REF.face_frames(P)):
        np.testing.assert_allclose(got, want, atol=1e-12)


@pytest.mark.skipif(not backend.COMPILED, reason="the compiled kernels need numba")
def test_the_polygon_kernels_say_when_the_disk_cache_holds_them():
    from equiclass.core import polykernels
    polykernels.warm_up()          # compiled into the cache, or loaded from it
    assert polykernels.on_disk() is True


@pytest.mark.skipif(not backend.COMPILED, reason="the compiled kernels need numba")
def test_the_warm_up_compiles_or_loads_every_polygon_kernel():
    """In a fresh process, ``warm_up`` alone leaves no kernel to a solve's first call (that one
    would compile there, and the disk cache would never hold them all: ``on_disk`` stays False)."""
    import json
    import subprocess
    import sys
    code = ("import json\n"
            "from numba.core.registry import CPUDispatcher\n"
            "from equiclass.core import polykernels as P\n"
            "P.warm_up()\n"
            "print(json.dumps(sorted(n for n, v in vars(P).items() if isinstance(v, CPUDispatcher)"
            " and v.targetoptions.get('inline') != 'always' and not v.signatures)))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout.strip().splitlines()[-1]) == []
