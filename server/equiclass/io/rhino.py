"""rhino3dm <-> numpy: the one conversion module (CLI, server and plugin all use it).

Precision: rhino3dm's ``Mesh.Vertices.Add`` stores float32 and plain indexing of ``Mesh.Vertices``
returns float32.  Everything here writes with ``AddPoint3d`` and reads with ``ToPoint3dArray``, so
coordinates go through rhino3dm (and through ``Encode``/``Decode`` and ``.3dm`` files) bit-for-bit.

Arrays:
vertices : (n, 3) float64
faces    : (m, 3) int64 triangles (rhino3dm gives 4-tuples; triangles are (a, b, c, c))
labels   : (m,) int, class id of each face
colors   : list of (r, g, b, a) int tuples, one per class
"""
from __future__ import annotations

import colorsys
import json
from typing import Any, Optional, Sequence, Union

import numpy as np
import rhino3dm

from ..core.mesh import MeshError, validate_mesh
from .archive import checked_arrays, checked_polyline

__all__ = ["mesh_to_arrays", "mesh_to_validated", "arrays_to_mesh", "colored_mesh", "class_colors",
           "polyline_curve", "encode", "encode_json", "decode", "decode_mesh", "mesh_face_tuples",
           "mesh_vertices", "mesh_to_polygons", "polygons_to_mesh", "colored_polygons"]


# ---------------------------------------------------------------------------------------------
# Mesh -> arrays

def _require_mesh(mesh: Any) -> None:
    if not isinstance(mesh, rhino3dm.Mesh):
        raise TypeError(f"expected a rhino3dm.Mesh, got {type(mesh).__name__}")


def mesh_vertices(mesh: "rhino3dm.Mesh") -> np.ndarray:
    """(n, 3) float64 vertex positions in double precision (``ToPoint3dArray``, never indexing)."""
    _require_mesh(mesh)
    pts = mesh.Vertices.ToPoint3dArray()
    if not pts:
        return np.zeros((0, 3), np.float64)
    return np.array([(p.X, p.Y, p.Z) for p in pts], dtype=np.float64)


def mesh_face_tuples(mesh: "rhino3dm.Mesh") -> np.ndarray:
    """(m, 4) int64 face tuples as rhino3dm gives them (triangles are (a, b, c, c))."""
    _require_mesh(mesh)
    faces = mesh.Faces
    n = len(faces)
    if n == 0:
        return np.zeros((0, 4), np.int64)
    return np.array(list(map(faces.__getitem__, range(n))), dtype=np.int64).reshape(n, 4)


def mesh_to_validated(mesh: "rhino3dm.Mesh", quads: str = "split"):
    """Read a rhino3dm mesh and pass it through :func:`equiclass.core.mesh.validate_mesh`.

    Returns the :class:`~equiclass.core.mesh.ValidatedMesh` (its ``face_source`` maps each
    triangle back to the rhino3dm face it came from).  Raises MeshError for meshes that cannot be
    processed (out-of-range indices, as in some files written by other tools, degenerate faces,
    non-manifold edges, ...) and, with ``quads="refuse"``, for meshes with quads.
    """
    V = mesh_vertices(mesh)
    F4 = mesh_face_tuples(mesh)
    if len(F4) == 0:
        raise MeshError("empty", "the mesh has no faces")
    # classify from the tuples: Faces.TriangleCount can be stale on files read from disk
    tri = F4[:, 2] == F4[:, 3]
    F = F4[:, :3] if np.all(tri) else F4
    return validate_mesh(V, F, quads=quads)


def mesh_to_arrays(mesh: "rhino3dm.Mesh", quads: str = "split") -> tuple:
    """rhino3dm.Mesh -> (vertices (n, 3) float64, faces (m, 3) int64, warnings list of str).

    Quads are split along their shorter diagonal (with a warning) or refused (``quads="refuse"``);
    the faces are those of the engine's validator (winding made consistent, duplicates removed).
    """
    vm = mesh_to_validated(mesh, quads=quads)
    return vm.vertices, vm.faces, list(vm.warnings)


#: user string on meshes written by equiclass with n-gons (5..8 sides): the polygon faces as JSON
#: (rhino3dm has no n-gon API, so such faces are stored as fans of triangles plus this record)
POLYGONS_KEY = "equiclass.polygons"


def mesh_to_polygons(mesh: "rhino3dm.Mesh", max_faces: Optional[int] = None):
    """Read a rhino3dm mesh as planar-panel polygons (``polygons=True``) through
    :func:`equiclass.core.mesh.validate_mesh` with ``polygons=True``: triangles and quads are kept as they are.
    n-gons (5..8 sides) come back from meshes equiclass wrote (the ``equiclass.polygons`` user
    string); other n-gons arrive as the triangles or quads rhino3dm stores them as.
    Returns a :class:`~equiclass.core.mesh.ValidatedPolygons`."""
    V = mesh_vertices(mesh)
    F4 = mesh_face_tuples(mesh)
    if len(F4) == 0:
        raise MeshError("empty", "the mesh has no faces")
    polys = [f[:3] if f[2] == f[3] else f for f in F4.tolist()]
    rec = mesh.GetUserString(POLYGONS_KEY) if hasattr(mesh, "GetUserString") else None
    if rec:
        try:
            stored = json.loads(rec)
            flat = [i for p in stored for i in p]
            if isinstance(stored, list) and all(isinstance(i, int) for i in flat) \
                    and _fan_faces(stored) == polys:
                polys = stored
        except (ValueError, TypeError):
            pass
    return validate_mesh(V, polys, polygons=True, max_faces=max_faces)


def _fan_faces(polys: list) -> list:
    """The rhino3dm faces a polygon list is written as: triangles and quads as they are, n-gons
    as fans of triangles."""
    out = []
    for p in polys:
        if len(p) <= 4:
            out.append(list(p))
        else:
            out += [[p[0], p[k], p[k + 1]] for k in range(1, len(p) - 1)]
    return out


def polygons_to_mesh(vertices: Any, polys: Sequence, normals: bool = True) -> "rhino3dm.Mesh":
    """Vertices and polygon faces (3..8 indices each) -> rhino3dm.Mesh: triangles and quads as
    mesh faces, n-gons as fans of triangles with the polygons kept in the ``equiclass.polygons``
    user string (read back by :func:`mesh_to_polygons`)."""
    V = np.asarray(vertices, dtype=np.float64)
    polys = [[int(i) for i in p] for p in polys]
    m = rhino3dm.Mesh()
    add = m.Vertices.AddPoint3d
    for x, y, z in V.tolist():
        add(x, y, z)
    af = m.Faces.AddFace
    for f in _fan_faces(polys):
        af(*f)
    if any(len(p) > 4 for p in polys):
        m.SetUserString(POLYGONS_KEY, json.dumps(polys))
    if normals and len(polys):
        m.Normals.ComputeNormals()
    return m


def colored_polygons(panels: Sequence, labels: Any, colors: Optional[Sequence] = None,
                     normals: bool = True) -> "rhino3dm.Mesh":
    """An unwelded mesh of placed polygon panels ((n_i, 3) point arrays), each coloured by its
    class: the polygon analogue of :func:`colored_mesh`."""
    L = np.asarray(labels, np.int64)
    k = int(L.max()) + 1 if L.size else 0
    cols = class_colors(k) if colors is None else [_as_color(c) for c in colors]
    pts, polys, col = [], [], []
    for p, lab in zip(panels, L.tolist()):
        p = np.asarray(p, float)
        polys.append(list(range(len(pts), len(pts) + len(p))))
        pts += p.tolist()
        col += [cols[lab]] * len(p)
    m = polygons_to_mesh(np.asarray(pts).reshape(-1, 3), polys, normals=normals)
    vc = m.VertexColors
    for r, g, b, a in col:
        vc.Add(r, g, b)
    return m


# ---------------------------------------------------------------------------------------------
# Arrays -> Mesh

def arrays_to_mesh(vertices: Any, faces: Any, normals: bool = True) -> "rhino3dm.Mesh":
    """(vertices (n, 3), faces (m, 3) or (m, 4)) -> rhino3dm.Mesh with double-precision vertices.

    Vertex order and face order are kept (no compaction, so unused vertices keep their index);
    vertex normals are computed when ``normals`` is true.
    """
    V, F = checked_arrays(vertices, faces)
    m = rhino3dm.Mesh()
    add = m.Vertices.AddPoint3d
    for x, y, z in V.tolist():
        add(x, y, z)
    af = m.Faces.AddFace
    if F.shape[1] == 3:
        for a, b, c in F.tolist():
            af(a, b, c)
    else:
        for a, b, c, d in F.tolist():
            if c == d:
                af(a, b, c)
            else:
                af(a, b, c, d)
    if normals and len(F):
        m.Normals.ComputeNormals()
    return m


def class_colors(k: int) -> list:
    """``k`` distinct colours as (r, g, b, 255) tuples; the same ``k`` always gives the same list.

    Hues step by the golden angle (neighbouring classes get far-apart hues); saturation and value
    cycle through three levels so that long lists stay distinguishable.
    """
    k = int(k)
    if k < 0:
        raise ValueError(f"k must be >= 0, got {k}")
    out = []
    seen = set()
    phi = 0.6180339887498949
    i = 0
    while len(out) < k:
        h = (0.02 + i * phi) % 1.0
        s = (0.75, 0.55, 0.95)[(i // 7) % 3]
        v = (0.95, 0.75, 0.6)[(i // 21) % 3]
        r, g, b = colorsys.hsv_to_rgb(h, s, v)
        c = (int(round(r * 255)), int(round(g * 255)), int(round(b * 255)), 255)
        i += 1
        if c in seen:
            continue
        seen.add(c)
        out.append(c)
    return out


def _as_color(c: Any) -> tuple:
    t = tuple(int(x) for x in c)
    if len(t) == 3:
        t = t + (255,)
    if len(t) != 4 or any(x < 0 or x > 255 for x in t):
        raise ValueError(f"a colour must be (r, g, b) or (r, g, b, a) with 0..255 values, got {c!r}")
    return t


def colored_mesh(vertices: Any, faces: Any, labels: Any,
                 colors: Optional[Sequence] = None, normals: bool = True) -> "rhino3dm.Mesh":
    """An unwelded copy (three vertices per face) coloured per face: every vertex of face i gets
    ``colors[labels[i]]`` (default :func:`class_colors`), so each panel shows flat in its class colour.

    Vertex 3i + k of the result is corner k of face i.
    """
    V, F = checked_arrays(vertices, faces)
    if F.shape[1] != 3:
        raise ValueError(f"faces must have shape (m, 3), got {F.shape}")
    L = np.asarray(labels)
    if L.shape != (len(F),):
        raise ValueError(f"labels must have shape ({len(F)},), one per face, got {L.shape}")
    if L.size and (L.dtype.kind not in "iu" or L.min() < 0):
        raise ValueError("labels must be non-negative integers")
    L = L.astype(np.int64)
    k = int(L.max()) + 1 if L.size else 0
    cols = class_colors(k) if colors is None else [_as_color(c) for c in colors]
    if len(cols) < k:
        raise ValueError(f"labels go up to {k - 1} but only {len(cols)} colours were given")
    soup = V[F].reshape(-1, 3)
    m = arrays_to_mesh(soup, np.arange(len(soup), dtype=np.int64).reshape(-1, 3), normals=normals)
    vc = m.VertexColors
    for lab in L.tolist():
        r, g, b, a = cols[lab]
        for _ in range(3):
            vc.Add(r, g, b)
    if any(c[3] != 255 for c in cols):
        for i, lab in enumerate(np.repeat(L, 3).tolist()):
            vc[i] = cols[lab]
    return m


# ---------------------------------------------------------------------------------------------
# Curves

def polyline_curve(points: Any, closed: bool = True) -> "rhino3dm.PolylineCurve":
    """(k, 3) or (k, 2) points -> rhino3dm.PolylineCurve (double precision).

    With ``closed`` the first point is appended at the end unless it is already there.
    """
    P = checked_polyline(points, closed)
    return rhino3dm.PolylineCurve([rhino3dm.Point3d(x, y, z) for x, y, z in P.tolist()])


# ---------------------------------------------------------------------------------------------
# JSON dict form (what Hops and compute_rhino3d exchange)

def encode(obj: "rhino3dm.CommonObject") -> dict:
    """rhino3dm object -> its JSON dict form ``{"version", "archive3dm", "opennurbs", "data"}``."""
    if not isinstance(obj, rhino3dm.CommonObject):
        raise TypeError(f"expected a rhino3dm object, got {type(obj).__name__}")
    return obj.Encode()


def encode_json(obj: "rhino3dm.CommonObject") -> str:
    """:func:`encode` as a JSON string (the ``data`` field of a Hops value)."""
    return json.dumps(encode(obj))


def decode(data: Union[dict, str, bytes]) -> "rhino3dm.CommonObject":
    """The JSON dict form (or a JSON string of it) -> rhino3dm object.

    Raises ValueError with a sentence when the data is not an encoded rhino3dm object.
    """
    if isinstance(data, (bytes, bytearray)):
        data = data.decode("utf-8", "replace")
    if isinstance(data, str):
        try:
            data = json.loads(data)
        except ValueError:
            raise ValueError("not an encoded rhino3dm object: the text is not JSON") from None
    if not isinstance(data, dict):
        raise ValueError(f"not an encoded rhino3dm object: expected a JSON object, got "
                         f"{type(data).__name__}")
    if "data" not in data or not isinstance(data.get("data"), str):
        raise ValueError("not an encoded rhino3dm object: no 'data' string")
    d = {"version": data.get("version", 10000), "archive3dm": data.get("archive3dm", 60),
         "opennurbs": data.get("opennurbs", 0), "data": data["data"]}
    try:
        obj = rhino3dm.CommonObject.Decode(d)
    except Exception as e:  # rhino3dm raises assorted errors on bad archives
        raise ValueError(f"not an encoded rhino3dm object: {e}") from None
    if obj is None:
        raise ValueError("not an encoded rhino3dm object: rhino3dm could not decode the data")
    return obj


def decode_mesh(data: Union[dict, str, bytes]) -> "rhino3dm.Mesh":
    """Like :func:`decode`, but the object must be a Mesh (ValueError otherwise)."""
    obj = decode(data)
    if not isinstance(obj, rhino3dm.Mesh):
        raise ValueError(f"expected an encoded Mesh, got a {type(obj).__name__}")
    return obj
