"""Mesh checks and topology on plain arrays.

``validate_mesh`` is the one door every mesh passes (Python, CLI, REST, Hops, .3dm): it either repairs
a problem and says so in a warning, or refuses with a :class:`MeshError` naming the problem and the
offending face / vertex indices.  The helpers below work on validated meshes:

vertices : (n, 3) float64
faces    : (m, 3) int64, consistently wound, every edge used by at most two faces
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional, Sequence

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, connected_components

MAX_LISTED = 20


class MeshError(ValueError):
    """The mesh cannot be processed.

    problem : short code ("shape", "empty", "nan", "far", "index", "non_triangle", "zero_area",
              "non_manifold", "non_orientable", "too_large")
    indices : offending indices (faces, vertices or edges as vertex pairs, see ``kind``)
    kind    : "face", "vertex", "edge" or ""
    """

    def __init__(self, problem: str, message: str, indices: Sequence = (), kind: str = ""):
        self.problem = problem
        self.indices = [i if isinstance(i, (list, tuple)) else int(i) for i in list(indices)[:1000]]
        self.kind = kind
        super().__init__(message)

    def to_json(self) -> dict:
        return {"problem": self.problem, "message": str(self), "kind": self.kind,
                "indices": [list(map(int, i)) if isinstance(i, (list, tuple)) else int(i)
                            for i in self.indices[:MAX_LISTED]]}


def _listed(idx: Sequence) -> str:
    idx = list(idx)
    shown = ", ".join(str(list(map(int, i)) if isinstance(i, (list, tuple, np.ndarray)) else int(i))
                      for i in idx[:MAX_LISTED])
    more = f" and {len(idx) - MAX_LISTED} more" if len(idx) > MAX_LISTED else ""
    return shown + more


@dataclass
class ValidatedMesh:
    """A mesh that passed ``validate_mesh``.

    face_source : (m,) int64, the input face (polygon) each output face came from
    flipped     : (m,) bool, faces whose winding was reversed to agree with their neighbours
    """
    vertices: np.ndarray
    faces: np.ndarray
    warnings: list = field(default_factory=list)
    face_source: Optional[np.ndarray] = None
    flipped: Optional[np.ndarray] = None
    n_parts: int = 1

    face_model = "triangles"


def _as_polygons(faces: Any) -> tuple[np.ndarray, Optional[list]]:
    """Return (array (m,k) int64, None) for rectangular input, or (None, list of lists) for ragged."""
    if isinstance(faces, np.ndarray) and faces.ndim == 2:
        arr = faces
    else:
        try:
            seq = [list(f) for f in faces]
        except TypeError:
            raise MeshError("shape", "faces must be a list of index triples (or quads)") from None
        lens = {len(f) for f in seq}
        if len(lens) > 1:
            return None, seq
        arr = np.asarray(seq) if seq else np.zeros((0, 3))
    if arr.ndim != 2 or (arr.size and arr.shape[1] < 3):
        raise MeshError("shape", f"faces must have shape (m, 3) or (m, 4), got {arr.shape}")
    if arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
            bad = np.nonzero(~np.all(np.isfinite(arr) & (arr == np.round(np.nan_to_num(arr))), axis=1))[0]
            raise MeshError("index", f"face indices must be whole numbers; faces {_listed(bad)} are not",
                            bad, "face")
    elif arr.dtype.kind not in "iu":
        raise MeshError("shape", f"face indices must be integers, got dtype {arr.dtype}")
    return arr.astype(np.int64), None


def _split_polygons(polys: list, vertices: np.ndarray, quads: str,
                    warnings: list) -> tuple[np.ndarray, np.ndarray]:
    """Polygons (lists of indices, trailing duplicates/-1 padding allowed) -> triangles."""
    tris, src = [], []
    n_quads = n_ngons = 0
    refused = []
    for fi, poly in enumerate(polys):
        p = [int(i) for i in poly]
        while len(p) > 3 and (p[-1] == p[-2] or p[-1] < 0):  # rhino3dm gives (a,b,c,c); some use -1
            p.pop()
        if len(p) == 3:
            tris.append(p)
            src.append(fi)
            continue
        if len(p) < 3:
            raise MeshError("shape", f"face {fi} has fewer than 3 vertices: {poly}", [fi], "face")
        if quads == "refuse":
            refused.append(fi)
            continue
        if len(p) == 4:
            a, b, c, d = p
            # split along the shorter diagonal: the flatter, better-shaped pair of triangles
            if np.linalg.norm(vertices[a] - vertices[c]) <= np.linalg.norm(vertices[b] - vertices[d]):
                tris += [[a, b, c], [a, c, d]]
            else:
                tris += [[a, b, d], [b, c, d]]
            src += [fi, fi]
            n_quads += 1
        else:
            for k in range(1, len(p) - 1):
                tris.append([p[0], p[k], p[k + 1]])
                src.append(fi)
            n_ngons += 1
    if refused:
        raise MeshError("non_triangle",
                        f"{len(refused)} faces are not triangles (faces {_listed(refused)}); "
                        "triangulate them first or allow splitting", refused, "face")
    if n_quads:
        warnings.append(f"split {n_quads} quad faces into triangles along their shorter diagonal")
    if n_ngons:
        warnings.append(f"fan-triangulated {n_ngons} polygons with more than 4 vertices")
    return np.asarray(tris, np.int64).reshape(-1, 3), np.asarray(src, np.int64)


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) float, triangle areas."""
    t = vertices[faces]
    return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m, 3) float, unit normals by the right-hand rule (zero for degenerate faces)."""
    t = vertices[faces]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, ln, out=np.zeros_like(n), where=ln > 0)


def bbox_diagonal(vertices: np.ndarray) -> float:
    if len(vertices) == 0:
        return 0.0
    return float(np.linalg.norm(vertices.max(0) - vertices.min(0)))


def edge_topology(faces: np.ndarray, n_vertices: int):
    """Unique undirected edges and their faces.

    Returns
    edges      : (e, 2) int64, sorted vertex pairs
    face_edges : (m, 3) int64, edge id of face edge k (from corner k to corner k+1)
    counts     : (e,) int64, number of faces using each edge
    """
    m = len(faces)
    he = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)  # (3m, 2)
    key = np.sort(he, axis=1)
    code = key[:, 0] * np.int64(n_vertices) + key[:, 1]
    uniq, inv, counts = np.unique(code, return_inverse=True, return_counts=True)
    edges = np.stack([uniq // n_vertices, uniq % n_vertices], axis=1)
    return edges, inv.reshape(m, 3), counts


def boundary_edges(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(b, 2) int64, directed boundary half-edges (in face winding order)."""
    he = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)
    edges, fe, counts = edge_topology(faces, n_vertices)
    return he[counts[fe.reshape(-1)] == 1]


def boundary_loops(faces: np.ndarray, n_vertices: int) -> list:
    """Boundary loops as lists of vertex indices, in winding order; open chains (at bow-ties) are
    returned as they are walked."""
    he = boundary_edges(faces, n_vertices)
    nxt = {}
    for a, b in he:
        nxt.setdefault(int(a), []).append(int(b))
    loops, seen = [], set()
    for start in sorted(nxt):
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        cur = start
        while True:
            cands = [v for v in nxt.get(cur, []) if v not in seen or v == start]
            if not cands:
                break
            cur = cands[0]
            if cur == start:
                break
            loop.append(cur)
            seen.add(cur)
        loops.append(loop)
    return loops


def _half_edge_pairs(faces: np.ndarray, n_vertices: int):
    """The half-edges (3m, 2) of a triangle array (half-edge 3f + k runs from corner k to k + 1)
    and the pairs (i, j) of half-edges that are consecutive on one undirected edge."""
    he = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)
    key = np.sort(he, axis=1)
    code = key[:, 0] * np.int64(n_vertices) + key[:, 1]
    order = np.argsort(code, kind="stable")
    c = code[order]
    same = np.nonzero(c[1:] == c[:-1])[0]
    return he, order[same], order[same + 1]


def faces_across_edges(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(m, 3) int64: the face across edge k (corner k to k + 1) of every face, -1 on the
    boundary (on a non-manifold edge, one of the others)."""
    m = len(faces)
    _, i, j = _half_edge_pairs(faces, n_vertices)
    tt = -np.ones(3 * m, np.int64)
    tt[i] = j // 3
    tt[j] = np.where(tt[j] < 0, i // 3, tt[j])
    return tt.reshape(m, 3)


def vertex_faces(faces: np.ndarray, n_vertices: int):
    """The faces around every vertex as CSR: faces of vertex v are idx[ptr[v]:ptr[v + 1]]."""
    flat = faces.reshape(-1)
    idx = (np.argsort(flat, kind="stable") // faces.shape[1]).astype(np.int64)
    ptr = np.zeros(n_vertices + 1, np.int64)
    np.cumsum(np.bincount(flat, minlength=n_vertices), out=ptr[1:])
    return ptr, idx


#: the largest coordinate accepted (in any unit: 1e15 mm is a billion kilometres); squared
#: lengths and areas of larger ones overflow
MAX_COORDINATE = 1e15


def _checked_vertices(vertices: Any) -> np.ndarray:
    """(n, 3) finite float64 vertices within MAX_COORDINATE, else MeshError ("shape", "nan",
    "far")."""
    try:
        V = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError):
        raise MeshError("shape", "vertices must be an (n, 3) array of numbers") from None
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError("shape", f"vertices must have shape (n, 3), got {V.shape}")
    bad = np.nonzero(~np.all(np.isfinite(V), axis=1))[0]
    if len(bad):
        raise MeshError("nan", f"{len(bad)} vertices have NaN or infinite coordinates "
                               f"(vertices {_listed(bad)})", bad, "vertex")
    far = np.nonzero(np.abs(V).max(axis=1, initial=0.0) > MAX_COORDINATE)[0]
    if len(far):
        raise MeshError("far", f"{len(far)} vertices have coordinates beyond {MAX_COORDINATE:g} in "
                               f"magnitude (vertices {_listed(far)}); move the model nearer the "
                               "origin or use larger units", far, "vertex")
    return V


def validate_mesh(vertices: Any, faces: Any, *, polygons: bool = False, quads: str = "split",
                  max_faces: Optional[int] = None) -> "ValidatedMesh":
    """Check a mesh and repair what can be repaired safely.

    Parameters
    vertices : (n, 3) array-like of float
    faces    : (m, 3) or (m, 4) array-like of int, or a list of polygons.  rhino3dm's (a, b, c, c)
               triangles are accepted.  Quads are split along the shorter diagonal with a warning
               (``quads="split"``) or refused (``quads="refuse"``).
    polygons : keep every face as it is (planar-panel polygons of 3..8 vertices, an (m, k) array
               padded with -1 at the end or a list): returns a :class:`ValidatedPolygons`.
    max_faces: refuse meshes with more faces (triangles after splitting) than this.

    Refused (MeshError): wrong shapes, no faces, NaN/inf coordinates, out-of-range indices, faces
    with a repeated vertex or zero area, non-manifold edges (more than two faces), non-orientable
    surfaces; with ``polygons`` also polygons with fewer than 3 or more than 8 vertices
    ("polygon_size"), a zero-length edge ("degenerate"), edges that cross ("non_simple") or touch
    or overlap ("self_overlapping") in the face's best-fit plane.  Repaired with a warning:
    quads/polygons (split, triangles only), duplicate faces (removed), inconsistent winding (faces
    flipped to agree with their neighbours), several connected parts (processed together, sharing
    classes), unreferenced vertices (kept, never moved).
    """
    if quads not in ("split", "refuse"):
        raise ValueError(f"quads must be 'split' or 'refuse', got {quads!r}")
    warnings: list = []
    V = _checked_vertices(vertices)
    if polygons:
        F, sides = _polygon_faces(V, faces, max_faces)
        src = np.arange(len(F), dtype=np.int64)
    else:
        F, src = _triangle_faces(V, faces, quads, max_faces, warnings)
        sides = np.full(len(F), 3, np.int64)
    F, sides, src, flip, n_parts, more = _checked_and_repaired(V, F, sides, src, polygons)
    warnings += more
    if polygons:
        return ValidatedPolygons(vertices=V, faces=F, sides=sides, warnings=warnings,
                                 face_source=src, flipped=flip, n_parts=n_parts)
    return ValidatedMesh(vertices=V, faces=F.astype(np.int64), warnings=warnings, face_source=src,
                         flipped=flip, n_parts=n_parts)


def _triangle_faces(V, faces, quads, max_faces, warnings):
    """The triangles (m, 3) of the input faces (quads and polygons split or refused) and the input
    face of each; refuses bad indices, repeated vertices and zero areas."""
    arr, ragged = _as_polygons(faces)
    n = len(V)
    polys_for_check = ragged if ragged is not None else arr
    n_input_faces = len(polys_for_check)
    if n_input_faces == 0:
        raise MeshError("empty", "the mesh has no faces")
    if n == 0:
        raise MeshError("empty", "the mesh has no vertices")
    # index range (padding -1 allowed only as trailing quad padding)
    if ragged is None:
        tail_pad = np.zeros(arr.shape, bool)
        if arr.shape[1] > 3:
            tail_pad[:, 3:] = arr[:, 3:] < 0
        oob = np.nonzero(np.any(((arr < 0) & ~tail_pad) | (arr >= n), axis=1))[0]
    else:
        oob = [i for i, p in enumerate(ragged)
               if any((int(x) < 0 and k < 3) or int(x) >= n for k, x in enumerate(p))]
    if len(oob):
        raise MeshError("index", f"{len(oob)} faces index vertices outside 0..{n - 1} "
                                 f"(faces {_listed(oob)})", oob, "face")
    if ragged is None and arr.shape[1] == 3:
        F = arr
        src = np.arange(len(F), dtype=np.int64)
    else:
        F, src = _split_polygons(ragged if ragged is not None else arr.tolist(), V, quads, warnings)
    if max_faces is not None and len(F) > max_faces:
        raise MeshError("too_large", f"the mesh has {len(F)} triangles; the limit is {max_faces}")
    rep = np.nonzero((F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0]))[0]
    if len(rep):
        s = np.unique(src[rep])
        raise MeshError("zero_area", f"{len(s)} faces use the same vertex twice (faces {_listed(s)})",
                        s, "face")
    diag = bbox_diagonal(V[np.unique(F)])
    area = face_areas(V, F)
    zero = np.nonzero(area <= 1e-14 * max(diag, 1e-300) ** 2)[0]
    if len(zero) or diag == 0:
        s = np.unique(src[zero]) if len(zero) else np.arange(n_input_faces)
        raise MeshError("zero_area", f"{len(s)} faces have zero area (faces {_listed(s)})", s, "face")
    return F, src


def _repair_topology(V, F, sides, src, warnings):
    """The steps both face models share, on faces (m, k) padded with -1 past ``sides``: duplicate
    faces removed, non-manifold edges refused, winding made to agree per connected part (or the
    surface refused as non-orientable), parts and unreferenced vertices reported.
    Returns F, sides, src, flipped (m,) bool, the number of parts."""
    n = len(V)
    # duplicate faces (same vertex set): keep the first
    key = np.sort(F, axis=1)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    dup = np.nonzero(first[inv] != np.arange(len(F)))[0]
    if len(dup):
        keep = np.sort(first)
        warnings.append(f"removed {len(dup)} duplicate faces (input faces {_listed(src[dup])})")
        F, sides, src = F[keep], sides[keep], src[keep]
    m = len(F)
    # non-manifold edges
    he, hf = polygon_half_edges(F, sides)
    ekey = np.sort(he, axis=1)
    code = ekey[:, 0] * np.int64(n) + ekey[:, 1]
    uniq, inv, counts = np.unique(code, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    nm = np.nonzero(counts > 2)[0]
    if len(nm):
        edges = np.stack([uniq[nm] // n, uniq[nm] % n], axis=1)
        nmf = np.unique(src[hf[np.isin(inv, nm)]])
        raise MeshError("non_manifold",
                        f"{len(nm)} edges are shared by more than two faces (edges "
                        f"{_listed(edges.tolist())}; faces {_listed(nmf)})", edges.tolist(), "edge")
    # winding: make neighbours agree, per connected part
    order = np.argsort(code, kind="stable")
    cs = code[order]
    same = np.nonzero(cs[1:] == cs[:-1])[0]
    i, j = order[same], order[same + 1]
    fi, fj = hf[i], hf[j]
    agree = he[i, 0] != he[j, 0]   # consistent winding walks the shared edge both ways
    adj = sp.coo_matrix((np.ones(len(fi)), (fi, fj)), shape=(m, m)).tocsr()
    adj = adj + adj.T
    n_parts, comp = connected_components(adj, directed=False)
    flip = np.zeros(m, bool)
    if not np.all(agree):
        wt = sp.coo_matrix((np.where(agree, 1, 2), (fi, fj)), shape=(m, m)).tocsr()
        wt = wt.maximum(wt.T)
        for c in range(n_parts):
            root = int(np.nonzero(comp == c)[0][0])
            bfs, pred = breadth_first_order(adj, root, directed=False, return_predecessors=True)
            for f in bfs[1:]:  # BFS order: the predecessor is always decided first
                flip[f] = flip[pred[f]] ^ (wt[f, pred[f]] == 2)
        ok = agree ^ (flip[fi] != flip[fj])
        if not np.all(ok):
            badf = np.unique(src[np.concatenate([fi[~ok], fj[~ok]])])
            raise MeshError("non_orientable",
                            f"the surface is not orientable (like a Moebius strip); winding cannot "
                            f"be made consistent around faces {_listed(badf)}", badf, "face")
        # keep the majority winding of each part
        for c in range(n_parts):
            sel = comp == c
            if flip[sel].sum() * 2 > sel.sum():
                flip[sel] = ~flip[sel]
        k = np.arange(F.shape[1])[None, :]
        rev = np.where(k < sides[:, None], sides[:, None] - 1 - k, k)   # the first sides reversed
        F = np.where(flip[:, None], np.take_along_axis(F, rev, axis=1), F)
        warnings.append(f"reversed the winding of {int(flip.sum())} faces to agree with their "
                        f"neighbours (input faces {_listed(src[flip])})")
    if n_parts > 1:
        warnings.append(f"the mesh has {n_parts} connected parts; they are processed together and "
                        "share panel classes")
    unref = np.setdiff1d(np.arange(n), F[F >= 0])
    if len(unref):
        warnings.append(f"{len(unref)} vertices are used by no face; they are kept and never moved "
                        f"(vertices {_listed(unref)})")
    return F, sides, src, flip, int(n_parts)


# ------------------------------------------------------------------ polygon meshes (polygons=True)

MAX_POLYGON_SIDES = 8

#: the last mesh checked and repaired (its vertices, faces, sides, sources) and the answer: a warm
#: tolerance step validates its previous solve's mesh again (the polygon checks cost ~15 ms for
#: 1600 quads, the repair 0.1 s at 50k triangles)
_LAST = None


def _checked_and_repaired(V, F, sides, src, polygons: bool) -> tuple:
    """The shape checks (polygons: ``_checked_polygons``) and ``_repair_topology`` of a mesh:
    (faces, sides, face sources, flipped, parts, warnings), in arrays of their own; the last
    mesh's answer is given again when the same mesh comes back (a refusal is never kept)."""
    global _LAST
    last = _LAST
    key = (V, F, sides, src)
    if last is None or last[0] != polygons or \
            not all(a.shape == b.shape and np.array_equal(a, b) for a, b in zip(last[1], key)):
        if polygons:
            _checked_polygons(V, F, sides)
        w: list = []
        answer = _repair_topology(V, F, sides, src, w) + (w,)
        last = _LAST = (polygons, tuple(a.copy() for a in key), answer)
    *arrays, n_parts, w = last[2]
    return tuple(a.copy() for a in arrays) + (n_parts, list(w))


def forget() -> None:
    """Forget the last mesh's answer (the next one is checked in full)."""
    global _LAST
    _LAST = None


@dataclass
class ValidatedPolygons(ValidatedMesh):
    """A polygon mesh that passed ``validate_mesh(..., polygons=True)``.

    faces       : (m, 8) int64, vertex indices padded with -1
    sides       : (m,) int64, 3..8
    face_source : (m,) int64, the input face each face came from (duplicates removed)
    flipped     : (m,) bool, faces whose winding was reversed to agree with their neighbours
    """
    sides: np.ndarray = None

    face_model = "polygons"

    def polygons(self) -> list:
        """The faces as lists of vertex indices (variable length)."""
        return [f[:s].tolist() for f, s in zip(self.faces, self.sides)]


def polygon_half_edges(faces: np.ndarray, sides: np.ndarray):
    """Directed half-edges (h, 2) of a padded polygon array and the face of each (h,)."""
    m = len(faces)
    k = faces.shape[1]
    nxt = (np.arange(k)[None, :] + 1) % sides[:, None]
    valid = np.arange(k)[None, :] < sides[:, None]
    a = faces[valid]
    b = np.take_along_axis(faces, nxt, axis=1)[valid]
    hf = np.repeat(np.arange(m), sides)
    return np.stack([a, b], axis=1), hf


def _segments_cross(p1, p2, p3, p4):
    """Closed 2D segments p1p2 and p3p4 (arrays (..., 2)) intersect: (proper, touching/collinear)."""
    def orient(a, b, c):
        return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])
    scale = np.maximum(np.abs(np.stack([p1, p2, p3, p4])).max(axis=(0, -1)), 1e-300)
    tol = 1e-12 * scale ** 2
    d1, d2 = orient(p3, p4, p1), orient(p3, p4, p2)
    d3, d4 = orient(p1, p2, p3), orient(p1, p2, p4)
    proper = (((d1 > tol) & (d2 < -tol)) | ((d1 < -tol) & (d2 > tol))) & \
             (((d3 > tol) & (d4 < -tol)) | ((d3 < -tol) & (d4 > tol)))

    def on_seg(a, b, c, d):  # c on segment ab given collinear (|d| small)
        return (np.abs(d) <= tol) & (np.minimum(a[..., 0], b[..., 0]) - 1e-12 * scale <= c[..., 0]) & \
            (c[..., 0] <= np.maximum(a[..., 0], b[..., 0]) + 1e-12 * scale) & \
            (np.minimum(a[..., 1], b[..., 1]) - 1e-12 * scale <= c[..., 1]) & \
            (c[..., 1] <= np.maximum(a[..., 1], b[..., 1]) + 1e-12 * scale)
    touch = on_seg(p3, p4, p1, d1) | on_seg(p3, p4, p2, d2) | on_seg(p1, p2, p3, d3) | on_seg(p1, p2, p4, d4)
    return proper, touch & ~proper


def _polygon_faces(V, faces, max_faces):
    """The polygons of the input as (m, 8) padded with -1 and their sides (m,); refuses bad sizes
    and indices (``_checked_polygons`` the shapes)."""
    if isinstance(faces, np.ndarray) and faces.ndim == 2 and faces.shape[1] >= 3:
        arr, _ = _as_polygons(faces)
        if len(arr) and len(V):
            return _polygon_array(V, arr, max_faces)
        polys = arr.tolist()
    else:
        try:
            polys = [list(f) for f in faces]
        except TypeError:
            raise MeshError("shape", "faces must be a list of polygons (lists of 3 to "
                                     f"{MAX_POLYGON_SIDES} vertex indices)") from None
    if len(polys) == 0:
        raise MeshError("empty", "the mesh has no faces")
    n = len(V)
    if n == 0:
        raise MeshError("empty", "the mesh has no vertices")
    lens = np.fromiter(map(len, polys), np.int64, len(polys))
    flat = np.asarray([i for p in polys for i in p])
    if flat.dtype.kind not in "iu":   # other whole numbers (floats, strings, big ints) or refused
        for fi, poly in enumerate(polys):
            try:
                if any(float(i) != int(i) for i in poly):
                    raise ValueError
            except (TypeError, ValueError, OverflowError):
                raise MeshError("index", f"face {fi} has indices that are not whole numbers: "
                                         f"{poly!r}", [fi], "face") from None
        flat = np.asarray([min(max(int(i), -2 ** 62), 2 ** 62) for p in polys for i in p], np.int64)
    arr = np.full((len(polys), max(int(lens.max()), 3)), -1, np.int64)
    arr[np.arange(arr.shape[1]) < lens[:, None]] = flat
    return _polygon_array(V, arr, max_faces, small=np.flatnonzero(lens < 3).tolist())


def _polygon_array(V, arr: np.ndarray, max_faces, small=()):
    """``_polygon_faces`` for an integer array (m, k): the same rules and refusals, vectorized
    (trailing -1 or repeated indices are padding, down to 3 sides; ``small``: the faces given
    with fewer than 3 indices)."""
    m, k = arr.shape
    pad = np.zeros((m, k), bool)
    tail = np.ones(m, bool)
    for j in range(k - 1, 2, -1):
        tail &= (arr[:, j] < 0) | (arr[:, j] == arr[:, j - 1])
        pad[:, j] = tail
    sides = (~pad).sum(1)
    large = sorted(set(small) | set(np.flatnonzero(sides > MAX_POLYGON_SIDES).tolist()))
    if large:
        raise MeshError("polygon_size", f"{len(large)} faces have fewer than 3 or more than "
                                        f"{MAX_POLYGON_SIDES} vertices (faces {_listed(large)})",
                        large, "face")
    real = ~pad
    oob = np.flatnonzero((((arr < 0) | (arr >= len(V))) & real).any(1)).tolist()
    if oob:
        raise MeshError("index", f"{len(oob)} faces index vertices outside 0..{len(V) - 1} "
                                 f"(faces {_listed(oob)})", oob, "face")
    if max_faces is not None and m > max_faces:
        raise MeshError("too_large", f"the mesh has {m} faces; the limit is {max_faces}")
    F = -np.ones((m, MAX_POLYGON_SIDES), np.int64)
    w = min(k, MAX_POLYGON_SIDES)
    F[:, :w] = np.where(real[:, :w], arr[:, :w], -1)
    return F, sides.astype(np.int64)


def _checked_polygons(V, F: np.ndarray, sides: np.ndarray) -> None:
    """Refuse degenerate, non-simple and self-overlapping polygons (F (m, 8) padded with -1)."""
    m = len(F)
    # degenerate: a repeated vertex, a zero-length edge or zero area
    srt = np.sort(np.where(F >= 0, F, -np.arange(1, F.shape[1] + 1)), axis=1)
    rep = np.flatnonzero((srt[:, 1:] == srt[:, :-1]).any(1)).tolist()
    if rep:
        raise MeshError("degenerate", f"{len(rep)} faces use the same vertex twice "
                                      f"(faces {_listed(rep)})", rep, "face")
    diag = bbox_diagonal(V[np.unique(F[F >= 0])])
    if diag == 0:
        raise MeshError("degenerate", "all vertices of the faces coincide", np.arange(m), "face")
    degen, crossing, touching = [], [], []
    for k in np.unique(sides):
        idx = np.nonzero(sides == k)[0]
        Pk = V[F[idx, :k]]
        c = Pk - Pk.mean(axis=1, keepdims=True)
        area_vec = 0.5 * np.cross(c, np.roll(c, -1, axis=1)).sum(axis=1)
        area = np.linalg.norm(area_vec, axis=1)
        edge = np.linalg.norm(np.roll(Pk, -1, axis=1) - Pk, axis=2).min(axis=1)
        zero_edge = edge <= 1e-12 * diag
        zero_area = area <= 1e-14 * diag ** 2
        degen += idx[zero_edge | (zero_area & (k == 3))].tolist()
        ok = ~zero_edge
        if k == 3 or not ok.any():
            continue
        # edges in the least-squares plane (oriented by the area vector): non-adjacent pairs must
        # not meet (a bow-tie has zero vector area but a well-defined plane)
        _, vec = np.linalg.eigh(np.einsum("fni,fnj->fij", c[ok], c[ok]))
        nrm = vec[:, :, 0]
        nrm = np.where(((nrm * area_vec[ok]).sum(1) < 0)[:, None], -nrm, nrm)
        u = c[ok, 1] - c[ok, 0]
        u -= (u * nrm).sum(1, keepdims=True) * nrm
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        w = np.cross(nrm, u)
        q = np.stack([np.einsum("fni,fi->fn", c[ok], u), np.einsum("fni,fi->fn", c[ok], w)], -1)
        pairs = [(i, j) for i in range(k) for j in range(i + 2, k) if not (i == 0 and j == k - 1)]
        pi = np.asarray([p_[0] for p_ in pairs])
        pj = np.asarray([p_[1] for p_ in pairs])
        proper, touch = _segments_cross(q[:, pi], q[:, (pi + 1) % k], q[:, pj], q[:, (pj + 1) % k])
        # adjacent edges folding back onto each other overlap too
        e0 = np.roll(q, -1, axis=1) - q
        e1 = np.roll(e0, -1, axis=1)
        cross_ = e0[..., 0] * e1[..., 1] - e0[..., 1] * e1[..., 0]
        dot_ = (e0 * e1).sum(-1)
        fold = (np.abs(cross_) <= 1e-12 * (np.linalg.norm(e0, axis=-1) * np.linalg.norm(e1, axis=-1))) & (dot_ < 0)
        okidx = idx[ok]
        bad_cross = proper.any(axis=1)
        bad_touch = (touch.any(axis=1) | fold.any(axis=1)) & ~bad_cross
        crossing += okidx[bad_cross].tolist()
        touching += okidx[bad_touch].tolist()
        degen += okidx[zero_area[ok] & ~bad_cross & ~bad_touch].tolist()
    if degen:
        degen = sorted(degen)
        raise MeshError("degenerate", f"{len(degen)} faces have zero area or a zero-length edge "
                                      f"(faces {_listed(degen)})", degen, "face")
    if crossing:
        crossing = sorted(crossing)
        raise MeshError("non_simple", f"{len(crossing)} polygons are not simple: their edges cross "
                                      f"(faces {_listed(crossing)})", crossing, "face")
    if touching:
        touching = sorted(touching)
        raise MeshError("self_overlapping", f"{len(touching)} polygons overlap themselves: edges touch "
                                            f"or fold back (faces {_listed(touching)})", touching, "face")


def fan_triangles(faces: np.ndarray, sides: np.ndarray):
    """Fan triangulation of a padded polygon array: triangles (t, 3) and their polygon (t,)."""
    tris, src = [], []
    for k in np.unique(sides):
        idx = np.nonzero(sides == k)[0]
        for j in range(1, k - 1):
            tris.append(faces[idx][:, [0, j, j + 1]])
            src.append(idx)
    t = np.concatenate(tris).astype(np.int64)
    s = np.concatenate(src).astype(np.int64)
    o = np.argsort(s, kind="stable")
    return t[o], s[o]
