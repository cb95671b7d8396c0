"""What a returned answer promises, recomputed here with plain numpy from the geometry that came back
(never with the engine's own functions): a plain SVD (Kabsch) fit of each class outline onto each
returned face over its vertex correspondences, the gaps recomputed from it, panels compared with their
outlines by their side and diagonal lengths, planarity from a best-fit plane.

Every door of the server (Hops, ComputeFetch, REST, jobs) and the polygon core use these, so that an
engine that moves nothing, an output that echoes the input, or a panel that is not its class's
shape fails a test instead of passing for a quick solve."""
from __future__ import annotations

import json

import numpy as np
import rhino3dm


def correspondences(n: int):
    """The 2n vertex correspondences of an n-gon: every rotation of the corners, and reversed."""
    rots = [np.roll(np.arange(n), -s) for s in range(n)]
    return rots + [r[::-1] for r in rots]


def lift(outline) -> np.ndarray:
    """A flat outline ((n, 2) or (n, 3) with z = 0) as (n, 3) points."""
    o = np.asarray(outline, float)
    return o if o.shape[1] == 3 else np.concatenate([o, np.zeros((len(o), 1))], axis=1)


def kabsch_place(outline, face) -> np.ndarray:
    """The least-squares proper rigid motion of ``outline`` onto ``face`` (corner i on corner i),
    applied to the outline: the placed (n, 3) panel."""
    B = lift(outline)
    A = np.asarray(face, float)
    bc, ac = B.mean(0), A.mean(0)
    U, _, Vt = np.linalg.svd((B - bc).T @ (A - ac))
    d = 1.0 if np.linalg.det(Vt.T @ U.T) >= 0 else -1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return (B - bc) @ R.T + ac


def fit_gap(face, outline) -> float:
    """The smallest max vertex distance between ``face`` and ``outline`` placed on it by the
    least-squares rigid motion of one of its correspondences (unoriented: reversals allowed, a planar
    outline turned over is a proper rotation in space)."""
    A = np.asarray(face, float)
    best = np.inf
    for p in correspondences(len(A)):
        placed = kabsch_place(np.asarray(outline, float)[p], A)
        best = min(best, float(np.linalg.norm(placed - A, axis=1).max()))
    return best


def pairwise(P) -> np.ndarray:
    P = np.asarray(P, float)
    return np.linalg.norm(P[:, None] - P[None], axis=-1)


def shape_difference(P, Q) -> float:
    """How far polygons P and Q are from congruent: the smallest, over the rotations and the reversal
    of Q's corners, of the largest difference between their side and diagonal lengths."""
    P, Q = np.asarray(P, float), np.asarray(Q, float)
    if len(P) != len(Q):
        return np.inf
    dp = pairwise(P)
    return min(float(np.abs(dp - pairwise(Q[p])).max()) for p in correspondences(len(Q)))


def planarity(face) -> float:
    """Largest distance of the corners from their least-squares plane."""
    A = np.asarray(face, float)
    A = A - A.mean(0)
    n = np.linalg.svd(A)[2][-1]
    return float(np.abs(A @ n).max())


def diagonal(V) -> float:
    V = np.asarray(V, float)
    return float(np.linalg.norm(V.max(0) - V.min(0)))


def check_answer(V_in, faces, vertices, labels, outlines, *, tolerance, reference=None,
                 panels=None, gaps=None, max_gap=None, counts=None, planar=False,
                 must_move=True):
    """Check one answer against the input and an independent computation.

    V_in, faces : the mesh sent (faces: lists of vertex indices, any number of sides)
    vertices    : the vertices that came back; ``reference``, when given, the vertices
                  ``equiclass.discretize`` returns for the same mesh and options: they must be equal
    labels      : class of each face; ``outlines`` the class outlines as points (2D or flat 3D,
                  laid out anywhere: only their shape counts), closing point repeated or not
    tolerance   : the largest gap allowed, in model units
    panels      : the placed panels (one (n_i, 3) array per face), when the answer has them
    gaps        : the per-face gaps reported; ``max_gap`` the reported largest gap
    counts      : the reported number of faces of each class
    planar      : polygon panels: every returned face is planar within the tolerance
    must_move   : the solve had to move the vertices (the mesh sent is not an answer)

    Returns the recomputed per-face gaps."""
    V_in = np.asarray(V_in, float)
    X = np.asarray(vertices, float)
    faces = [list(map(int, f)) for f in faces]
    diag = diagonal(V_in)
    atol = 1e-7 * diag
    assert X.shape == V_in.shape, (X.shape, V_in.shape)
    assert np.all(np.isfinite(X))
    if reference is not None:
        ref = np.asarray(reference, float)
        assert np.abs(X - ref).max() <= atol, \
            f"returned vertices differ from discretize's by {np.abs(X - ref).max():g}"
    if must_move:
        moved = float(np.abs(X - V_in).max())
        assert moved > 1e-4 * diag, f"the vertices moved by {moved:g} only: the input came back"
    labels = [int(x) for x in labels]
    assert len(labels) == len(faces)
    shapes = []
    for o in outlines:
        o = np.asarray(o, float)
        if len(o) > 3 and np.allclose(o[0], o[-1]):
            o = o[:-1]                                  # a closed polyline repeats its start
        if o.shape[1] == 3:
            assert np.allclose(o[:, 2], o[0, 2]), "an outline is not flat"
            o = o[:, :2]
        shapes.append(o)
    assert min(labels) >= 0 and max(labels) < len(shapes)
    if counts is not None:
        assert list(counts) == [labels.count(i) for i in range(len(shapes))]
    mine = np.empty(len(faces))
    for f, (poly, lab) in enumerate(zip(faces, labels)):
        face = X[poly]
        assert len(shapes[lab]) == len(poly), f"face {f} has {len(poly)} corners, its class " \
                                               f"{lab} {len(shapes[lab])}"
        mine[f] = fit_gap(face, shapes[lab])
        if planar:
            assert planarity(face) <= tolerance * (1 + 1e-6) + atol, (f, planarity(face), tolerance)
        if panels is not None:
            panel = np.asarray(panels[f], float)
            # the panel is its class's shape ...
            assert shape_difference(panel, shapes[lab]) <= atol, \
                (f, shape_difference(panel, shapes[lab]))
            # ... placed on its face: its distance to it is the face's gap
            # (a triangle's panel is the best fit; a polygon's may be one no better than it)
            d = float(np.linalg.norm(panel - face, axis=1).max())
            assert mine[f] <= d * (1 + 1e-6) + atol, (f, d, mine[f])
            if len(poly) == 3:
                assert d <= mine[f] * (1 + 1e-6) + atol, (f, d, mine[f])
            mine[f] = d
        if gaps is not None:
            assert abs(mine[f] - float(gaps[f])) <= 1e-6 * mine[f] + atol, (f, mine[f], gaps[f])
        assert mine[f] <= tolerance * (1 + 1e-6) + atol, \
            f"face {f}: gap {mine[f]:g} above the tolerance {tolerance:g}"
    if max_gap is not None:
        assert abs(float(max_gap) - mine.max()) <= 1e-6 * mine.max() + atol, (max_gap, mine.max())
    return mine


# ---------------------------------------------------------------------------------------------
# reading what came back, with rhino3dm alone


def mesh_arrays(mesh):
    """(vertices (n, 3), faces as lists) of a rhino3dm mesh: triangles (a, b, c, c) as 3 indices,
    quads as 4 (n-gons stay the triangles or quads rhino3dm stores them as)."""
    V = np.array([[p.X, p.Y, p.Z] for p in mesh.Vertices.ToPoint3dArray()], float)
    faces = []
    for i in range(len(mesh.Faces)):
        f = list(mesh.Faces[i])
        faces.append(f[:3] if f[2] == f[3] else f)
    return V, faces


def curve_points(curve) -> np.ndarray:
    """The points of a polyline curve, the closing point dropped."""
    P = np.array([[curve.Point(k).X, curve.Point(k).Y, curve.Point(k).Z]
                  for k in range(curve.PointCount)], float)
    return P[:-1] if len(P) > 1 and np.allclose(P[0], P[-1]) else P


def panel_polygons(mesh, faces) -> list:
    """The placed panels of an unwelded panels mesh, one per face of ``faces`` (its corners in order)."""
    P, pf = mesh_arrays(mesh)
    assert len(pf) == len(faces), (len(pf), len(faces))
    return [P[f] for f in pf]


def check_rhino_answer(V_in, F_in, mesh, labels, outlines, panels, *, tolerance, reference=None,
                       max_gap=None, counts=None, planar=False):
    """:func:`check_answer` on rhino3dm outputs (Hops, ComputeFetch): the mesh keeps the faces sent."""
    X, faces = mesh_arrays(mesh)
    assert [list(f) for f in faces] == [list(map(int, f)) for f in F_in]
    return check_answer(V_in, F_in, X, labels, [curve_points(c) for c in outlines],
                        tolerance=tolerance, reference=reference,
                        panels=panel_polygons(panels, faces), max_gap=max_gap, counts=counts,
                        planar=planar)


def written_panels_answer(path, name: str):
    """What a reader of a ``.3dm`` equiclass wrote finds for ``name``: the vertices and faces of
    its ``name::panels`` mesh, and from the mesh's user strings the labels, the class outlines in
    label order, the counts and the reported max gap."""
    f = rhino3dm.File3dm.Read(str(path))
    layer = [i for i, lay in enumerate(f.Layers) if lay.FullPath == f"{name}::panels"]
    assert layer, f"{path} has no {name}::panels layer"
    (g,) = [o.Geometry for o in f.Objects if o.Attributes.LayerIndex == layer[0]]
    X, faces = mesh_arrays(g)
    classes = sorted(json.loads(g.GetUserString("equiclass.classes")), key=lambda c: c["id"])
    assert [c["id"] for c in classes] == list(range(len(classes)))
    return (X, faces, json.loads(g.GetUserString("equiclass.labels")), [c["outline"] for c in classes],
            [c["count"] for c in classes], json.loads(g.GetUserString("equiclass.stats"))["max_gap"])
