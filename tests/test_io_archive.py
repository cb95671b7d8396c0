"""Archives written from arrays (equiclass.io.archive) are the archives rhino3dm writes: byte for
byte at rhino3dm's zlib level, and decoded by rhino3dm to the same mesh or curve at the fast
default, whatever the mesh (hypothesis)."""
import json

import numpy as np
import pytest
import rhino3dm
from hypothesis import given, settings
from hypothesis import strategies as st

from equiclass.io import archive as A
from equiclass.io import rhino as R


def random_mesh(n, m, seed, quads=False):
    rng = np.random.default_rng(seed)
    V = rng.normal(scale=10 ** rng.uniform(-3, 4), size=(n, 3)) + rng.uniform(-1e5, 1e5, 3)
    F = rng.integers(0, n, size=(m, 4 if quads else 3)) if n else np.zeros((0, 3), np.int64)
    return V, F


def reference(V, F, N=None, C=None):
    """The same mesh built and encoded through rhino3dm."""
    m = R.arrays_to_mesh(V, F, normals=False)
    if N is not None:
        for x, y, z in np.asarray(N, np.float32).tolist():
            m.Normals.Add(x, y, z)
    if C is not None:
        for r, g, b in np.asarray(C)[:, :3].tolist():
            m.VertexColors.Add(r, g, b)
    return m


def decoded(d):
    m = rhino3dm.CommonObject.Decode(d)
    assert isinstance(m, rhino3dm.Mesh)
    return m


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 300), m=st.integers(0, 200), seed=st.integers(0, 2**31),
       normals=st.booleans(), colors=st.booleans(), quads=st.booleans())
def test_mesh_is_byte_for_byte_what_rhino3dm_encodes(n, m, seed, normals, colors, quads):
    V, F = random_mesh(n, m, seed, quads)
    N = A.vertex_normals(V, F) if normals else None
    C = np.random.default_rng(seed).integers(0, 256, (n, 3)) if colors else None
    ref = reference(V, F, N, C)
    if normals:   # rhino3dm may round a normal by an ulp as it takes it: compare the bytes of its own
        N = np.array([(v.X, v.Y, v.Z) for v in (ref.Normals[i] for i in range(n))], np.float32)
    assert A.mesh_dict(V, F, N, C, level=9) == ref.Encode()


@pytest.mark.parametrize("n", [200, 300, 70_000])   # 1-, 2- and 4-byte face indices
@pytest.mark.parametrize("with_extras", [False, True])
def test_mesh_decodes_to_the_same_arrays(n, with_extras):
    V, F = random_mesh(n, 2 * n, n)
    N = A.vertex_normals(V, F) if with_extras else None
    C = np.random.default_rng(1).integers(0, 256, (n, 3)) if with_extras else None
    text = A.mesh_json(V, F, N, C)
    m = decoded(json.loads(text))
    assert np.array_equal(R.mesh_vertices(m), V)          # the doubles, bit for bit
    assert np.array_equal(R.mesh_face_tuples(m)[:, :3], F)
    if with_extras:
        assert len(m.Normals) == n and len(m.VertexColors) == n
        got = np.array([(v.X, v.Y, v.Z) for v in (m.Normals[i] for i in range(0, n, 97))])
        assert np.allclose(got, N[::97], atol=1e-6)
        assert [m.VertexColors[i][:3] for i in range(0, n, 97)] == [tuple(c) for c in C[::97].tolist()]
    else:
        assert len(m.Normals) == 0 and len(m.VertexColors) == 0


def test_empty_mesh_and_bad_arrays():
    assert A.mesh_dict(np.zeros((0, 3)), np.zeros((0, 3), int), level=9) == rhino3dm.Mesh().Encode()
    with pytest.raises(ValueError, match="finite"):
        A.mesh_json([[0, 0, np.nan]], [[0, 0, 0]])
    with pytest.raises(ValueError, match="indices must be in"):
        A.mesh_json(np.zeros((3, 3)), [[0, 1, 3]])
    with pytest.raises(ValueError, match="colors must have shape"):
        A.mesh_json(np.zeros((3, 3)), [[0, 1, 2]], colors=np.zeros((2, 3)))


def test_vertex_normals_are_unit_and_face_the_winding():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5]], float)
    N = A.vertex_normals(V, [[0, 1, 2]])
    assert np.allclose(N[:3], [0, 0, 1]) and np.allclose(N[3], [0, 0, 1])  # unused vertex
    N = A.vertex_normals(V, [[0, 2, 1, 1]])                                 # (a, b, c, c)
    assert np.allclose(N[:3], [0, 0, -1])


@settings(max_examples=40, deadline=None)
@given(k=st.integers(3, 9), count=st.integers(1, 12), seed=st.integers(0, 2**31),
       closed=st.booleans())
def test_polylines_are_byte_for_byte_what_rhino3dm_encodes(k, count, seed, closed):
    rng = np.random.default_rng(seed)
    polys = [rng.normal(scale=100.0, size=(k, 3)) for _ in range(count)]
    if closed:
        polys = [np.vstack([p, p[:1]]) for p in polys]
    ours = A.polylines_json(polys, closed=True)
    assert ours == [json.dumps(R.polyline_curve(p, closed=True).Encode()) for p in polys]
    assert A.polyline_json(polys[0][:, :2], closed=False) == \
        json.dumps(R.polyline_curve(polys[0][:, :2], closed=False).Encode())


def test_polylines_refuse_what_polyline_curve_refuses():
    with pytest.raises(ValueError, match="finite"):
        A.polylines_json([np.zeros((4, 3)), np.full((4, 3), np.inf)])
    with pytest.raises(ValueError, match="at least"):
        A.polyline_json(np.zeros((2, 3)))


def closed_runs(sizes, seed: int, scale: float) -> list:
    """Random runs of closed polylines: for each (points k, count) an (count, k, 3) array whose
    last point is its first."""
    rng = np.random.default_rng(seed)
    runs = []
    for k, count in sizes:
        R = rng.normal(scale=scale, size=(count, k, 3))
        R[:, -1] = R[:, 0]
        runs.append(R)
    return runs


@settings(max_examples=30, deadline=None)
@given(sizes=st.lists(st.tuples(st.integers(4, 9), st.integers(0, 6)), min_size=1, max_size=6),
       seed=st.integers(0, 2**31))
def test_runs_of_polylines_are_each_polylines_archive(sizes, seed):
    # runs of closed polylines of several sizes, in order (a sheet's border, then its parts, ...)
    runs = closed_runs(sizes, seed, 1e3)
    rows = A.polyline_runs_b64(runs)
    assert [len(r) for r in rows] == [len(r) for r in runs]
    lead, end = A.json_parts()
    for R_, B in zip(runs, rows):
        for p, b in zip(R_, B):
            assert lead + b.tobytes().decode("ascii") + end == \
                json.dumps(R.polyline_curve(p, closed=True).Encode())


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 40), m=st.integers(0, 60), seed=st.integers(0, 2**31),
       quads=st.booleans(), separate=st.booleans())
def test_vertex_normals_sum_the_faces_around_each_vertex(n, m, seed, quads, separate):
    V, F = random_mesh(n, m, seed, quads)
    if separate:                       # every vertex in one face only (the Panels mesh)
        V = np.asarray(V, float)[F.reshape(-1)] if len(F) else V[:0]
        F = np.arange(F.size).reshape(F.shape) if len(F) else F
    if quads and len(F):
        F[::2, 3] = F[::2, 2]          # triangles written as (a, b, c, c)
    V = np.asarray(V, float)
    ref = np.zeros_like(V)
    for f in np.asarray(F).tolist():
        if len(f) == 4 and f[2] != f[3]:
            fn = np.cross(V[f[2]] - V[f[0]], V[f[3]] - V[f[1]])
        else:
            fn = np.cross(V[f[1]] - V[f[0]], V[f[2]] - V[f[0]])
        for c in f[:3] + ([f[3]] if len(f) == 4 and f[3] != f[2] else []):
            ref[c] += fn
    length = np.linalg.norm(ref, axis=1)
    ok = length > 1e-9 * max(1.0, float(np.abs(V).max(initial=0.0))) ** 2
    N = A.vertex_normals(V, F)
    assert np.allclose(np.linalg.norm(N, axis=1), 1.0)
    assert np.allclose(N[ok], ref[ok] / length[ok, None], atol=1e-6)
