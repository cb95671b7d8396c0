"""The polygon kernels added for speed agree with their numpy reference forms (as in
test_core_polykernels.py: every backend of ``core.backend`` through the ``ops`` fixture)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from equiclass.core import backend
from test_core_polykernels import case

SETTINGS = settings(max_examples=25, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
BACKENDS = backend.polygon_backends()
REF = BACKENDS["numpy"]


@pytest.fixture(params=sorted(BACKENDS))
def ops(request):
    return BACKENDS[request.param]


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
