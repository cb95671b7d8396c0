"""Polygon panels given as closed polylines (one per face), welded into one polygon mesh.

rhino3dm has no n-gon API (RhinoCommon's ``Mesh.Ngons`` is not in the Python bindings), so a
Rhino mesh's pentagons and hexagons reach a server as the triangles Rhino tessellates them with.
Closed polylines are what Grasshopper panelization tools output anyway; they carry every face as it
is, with any number of sides.

    weld_loops(loops, tol=None) -> (vertices (n, 3), faces: list of index lists)
    curves_to_loops(curves, what) -> list of (k, 3) arrays      (rhino3dm curves)
    polylines_to_polygons(curves_or_loops, tol=None, max_faces=None) -> ValidatedPolygons

Corners closer than ``tol`` (default 1e-6 of the bounding-box diagonal of all corners) become one
vertex.  The result goes through the one polygon validator (``core.mesh.validate_mesh(..., polygons=True)``): bad
faces are refused naming them, with the face index equal to the polyline's index.
"""
from __future__ import annotations

from typing import Any, Optional, Sequence

import numpy as np

from ..core.mesh import MeshError, validate_mesh

#: default welding distance, relative to the bounding-box diagonal of all corners
WELD_RELATIVE = 1e-6


def _as_loop(points: Any, i: int, tol: float) -> np.ndarray:
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] not in (2, 3) or not len(P):
        raise MeshError("shape", f"polyline {i}: expected (k, 3) corner points, got shape "
                                 f"{P.shape}", [i], "face")
    if P.shape[1] == 2:
        P = np.column_stack([P, np.zeros(len(P))])
    if not np.all(np.isfinite(P)):
        raise MeshError("nan", f"polyline {i} has NaN or infinite coordinates", [i], "face")
    return P


def weld_loops(loops: Sequence, tol: Optional[float] = None):
    """Closed polylines -> (vertices (n, 3), faces).

    Each loop is a (k, 3) array of its corners, the closing point repeated at the end or not.  A
    loop whose ends are further apart than ``tol`` while it has no repeated closing point is still
    read as closed (a polygon's last edge runs back to its first corner); consecutive corners
    within ``tol`` are merged (a doubled point is not a side).  Raises MeshError naming the loop
    for wrong shapes or NaN."""
    if not len(loops):
        raise MeshError("empty", "no polylines given")
    raw = [_as_loop(p, i, 0.0) for i, p in enumerate(loops)]
    allp = np.concatenate(raw)
    diag = float(np.linalg.norm(allp.max(0) - allp.min(0)))
    if tol is None or not np.isfinite(tol) or tol <= 0:
        tol = WELD_RELATIVE * max(diag, 1e-300)
    cleaned = []
    for P in raw:
        keep = [0]
        for j in range(1, len(P)):
            if np.linalg.norm(P[j] - P[keep[-1]]) > tol:
                keep.append(j)
        Q = P[keep]
        while len(Q) > 1 and np.linalg.norm(Q[-1] - Q[0]) <= tol:
            Q = Q[:-1]            # the closing point (or doubled first corners)
        cleaned.append(Q)
    pts = np.concatenate(cleaned)
    owner = np.repeat(np.arange(len(cleaned)), [len(q) for q in cleaned])
    # corners within tol are one vertex (union-find over the close pairs)
    from scipy.spatial import cKDTree
    parent = np.arange(len(pts))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in cKDTree(pts).query_pairs(tol, output_type="ndarray"):
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([find(a) for a in range(len(pts))])
    uniq, vid = np.unique(roots, return_inverse=True)
    V = np.zeros((len(uniq), 3))
    np.add.at(V, vid, pts)
    V /= np.bincount(vid, minlength=len(uniq))[:, None]
    faces = [vid[owner == i].tolist() for i in range(len(cleaned))]
    return V, faces


def _item_name(what: str, i: int, labels: Optional[Sequence[str]]) -> str:
    """"Polylines input, item 3", or with ``labels`` (e.g. Grasshopper's "{0;1}[0]") that label."""
    if labels is not None and 0 <= i < len(labels):
        return f"{what} {labels[i]}"
    return f"{what}, item {i}"


def curves_to_loops(curves: Sequence, what: str = "Polylines input",
                    labels: Optional[Sequence[str]] = None) -> list:
    """rhino3dm curves (PolylineCurve, degree-1 NurbsCurve, PolyCurve of lines) -> corner arrays.
    Refuses (MeshError "not_polyline", "open_curve", naming the item: ``labels[i]`` when given)
    curves that are not closed polylines: an arc or a spline has no corners to make a panel of."""
    out = []
    for i, c in enumerate(curves):
        ok = hasattr(c, "IsPolyline") and c.IsPolyline()
        pl = c.TryGetPolyline() if ok else None
        if pl is None:
            raise MeshError("not_polyline", f"{_item_name(what, i, labels)}: a {type(c).__name__} "
                                            "that is not a "
                                            "polyline; panels need straight edges (in Grasshopper: "
                                            "Explode the curve and rebuild it with Polyline, or "
                                            "use Face Boundaries of a mesh)", [i], "face")
        if not c.IsClosed:
            raise MeshError("open_curve", f"{_item_name(what, i, labels)}: the polyline is open; "
                                          "every panel "
                                          "must be a closed polyline", [i], "face")
        out.append(np.array([[pl[j].X, pl[j].Y, pl[j].Z] for j in range(pl.Count)], float))
    return out


def polylines_to_polygons(items: Sequence, tol: Optional[float] = None,
                          max_faces: Optional[int] = None, what: str = "Polylines input",
                          labels: Optional[Sequence[str]] = None):
    """Closed polylines (rhino3dm curves or (k, 3) corner arrays) -> ValidatedPolygons, face i
    being polyline i (see the module docstring).  ``labels``: how messages name item i (e.g.
    its Grasshopper branch and index, "{0;1}[0]"); "item i" without."""
    items = list(items)
    if max_faces is not None and len(items) > max_faces:
        raise MeshError("too_large", f"{len(items)} polylines, more than the limit of {max_faces} "
                                     "faces")
    loops = [it if isinstance(it, np.ndarray) or isinstance(it, (list, tuple)) else None
             for it in items]
    if any(lp is None for lp in loops):
        loops = curves_to_loops(items, what, labels)
    V, faces = weld_loops(loops, tol)
    # face i must stay polyline i (the outputs are in polyline order): a panel given twice is
    # refused here rather than dropped by the validator's duplicate repair
    seen: dict = {}
    for i, f in enumerate(faces):
        key = tuple(sorted(f))
        if key in seen:
            both = (f"{labels[seen[key]]} and {labels[i]}" if labels is not None
                    else f"items {seen[key]} and {i}")
            raise MeshError("duplicate", f"{what}: {both} are the same panel (the same corners); "
                                         "remove one", [seen[key], i], "face")
        seen[key] = i
    return validate_mesh(V, faces, polygons=True, max_faces=max_faces)
