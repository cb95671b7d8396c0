"""The result of a discretization and its one JSON encoding (DESIGN.md, "Result JSON").

``result_to_json`` is the only encoder: the CLI's ``--json``, the REST API, the Hops report and the
tests all go through it, so the wire form cannot drift.  Everything it returns is plain Python
(lists, floats, ints, bools, str, None): no numpy types.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

#: the two face models (``Result.face_model``)
TRIANGLES, POLYGONS = "triangles", "polygons"


@dataclass
class CanonicalClass:
    """One panel type: a canonical triangle in the normal form (0,0), (x2,0), (x3,y3), y3 > 0.

    ``edge_lengths`` are |c1-c0|, |c2-c1|, |c0-c2| of ``outline``; ``count`` faces use it, ``mirrored``
    of them are placed flipped over (a different part for one-sided materials).  ``custom`` marks a
    one-off panel (``max_custom``).
    """
    id: int
    outline: np.ndarray  # (3, 2) float
    count: int = 0
    mirrored: int = 0
    custom: bool = False

    @property
    def sides(self) -> int:
        return int(np.asarray(self.outline).shape[0])

    @property
    def edge_lengths(self) -> np.ndarray:
        """Edge i runs from outline point i to point i + 1 (n edges for an n-gon)."""
        o = np.asarray(self.outline, float)
        if len(o) != 3:
            return np.linalg.norm(np.roll(o, -1, axis=0) - o, axis=1)
        return np.linalg.norm(o[[1, 2, 0]] - o, axis=1)

    @property
    def area(self) -> float:
        o = np.asarray(self.outline, float)
        if len(o) != 3:
            return 0.5 * abs(float((o[:, 0] * np.roll(o[:, 1], -1) - np.roll(o[:, 0], -1) * o[:, 1]).sum()))
        return 0.5 * abs((o[1, 0] - o[0, 0]) * (o[2, 1] - o[0, 1]) - (o[2, 0] - o[0, 0]) * (o[1, 1] - o[0, 1]))


@dataclass
class Result:
    """What ``discretize`` returns.

    vertices : (n, 3) float64, optimized positions (same faces as the validated input)
    faces    : (m, 3) int64
    labels   : (m,) int64, class id of each face (index into ``classes``)
    classes  : list of CanonicalClass, ``classes[i].id == i``
    panels   : (m, 3, 3) float64, the canonical triangle placed on each face by the best rigid
               motion (what is actually built; gaps to ``vertices`` are visible)
    mirrored : (m,) bool, whether face i's panel is placed flipped over
    gaps     : (m,) float64, certified panel gap of each face (model units)
    deviation: (n,) float64, distance of each vertex from the original surface (model units)
    stats    : dict, see DESIGN.md
    face_model: "triangles" or "polygons" (read-only, from ``sides``): what the faces are
    warnings : list of str, repairs and notices (validation, caps reached, ...)
    sides    : polygon results only (``polygons=True``): (m,) int64 number of sides of each face;
               ``faces`` is then (m, 8) padded with -1, ``panels`` (m, 8, 3) padded with NaN
    planarity: polygon results only: (m,) max distance of each face's vertices to its best-fit plane
    flipped  : with ``flips`` on: (r, 2, 2) int64, the edges flipped, each as the edge removed
               and the edge added (vertex pairs); ``faces`` are then the faces after flipping
               (same count, same vertex order, same boundary).  None with ``flips`` off.
    holds    : what a warm start (``initial=``) reuses besides the geometry: the closeness
               (``"vertex"``) and anchor (``"anchor"``) weight of each vertex that the run grew, as
               (n,) arrays multiplied by the closeness, the deviation targets they were grown
               for (``"target"``, (n,)) and the iterations of the cold solve a chain of warm
               starts descends from (``"iterations"``).  Not part of the JSON; a Result read
               back from JSON warm-starts with fresh weights.
    """
    vertices: np.ndarray
    faces: np.ndarray
    labels: np.ndarray
    classes: list
    panels: np.ndarray
    mirrored: np.ndarray
    gaps: np.ndarray
    deviation: np.ndarray
    stats: dict
    warnings: list = field(default_factory=list)
    original_vertices: Optional[np.ndarray] = None
    sides: Optional[np.ndarray] = None
    planarity: Optional[np.ndarray] = None
    holds: Optional[dict] = field(default=None, repr=False)
    flipped: Optional[np.ndarray] = None

    @property
    def face_model(self) -> str:
        """``"triangles"``, or ``"polygons"`` for a ``polygons=True`` result (planar panels of
        3..8 sides: ``sides`` and ``planarity`` are set, ``faces`` and ``panels`` padded)."""
        return POLYGONS if self.sides is not None else TRIANGLES

    @property
    def is_polygonal(self) -> bool:
        return self.face_model == POLYGONS

    def polygons(self) -> list:
        """Faces as lists of vertex indices (variable length for polygon results)."""
        if self.face_model == TRIANGLES:
            return np.asarray(self.faces).tolist()
        return [f[:s].tolist() for f, s in zip(np.asarray(self.faces), self.sides)]

    def panel_polygons(self) -> list:
        """Placed panels as a list of (n_i, 3) arrays."""
        if self.face_model == TRIANGLES:
            return list(np.asarray(self.panels))
        return [p[:s] for p, s in zip(np.asarray(self.panels), self.sides)]

    @property
    def converged(self) -> bool:
        return bool(self.stats.get("converged", False))

    @property
    def n_classes(self) -> int:
        return len(self.classes)

    def to_json(self) -> dict:
        return result_to_json(self)


def _plain(x: Any) -> Any:
    """numpy scalars/arrays -> plain Python; non-finite floats -> None (JSON has no NaN)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        f = float(x)
        return f if math.isfinite(f) else None
    return x


def class_to_json(c: CanonicalClass, polygons: bool = False) -> dict:
    o = np.asarray(c.outline, float)
    d = {"id": int(c.id), "edge_lengths": c.edge_lengths.tolist(), "outline": o.tolist(),
         "count": int(c.count), "mirrored": int(c.mirrored)}
    if polygons:
        d["sides"] = int(len(o))
    if c.custom:
        d["custom"] = True
    return d


def result_to_json(result: Result) -> dict:
    """The result JSON of DESIGN.md (plus ``warnings``, ``mirrored`` and per-face ``gaps``).
    Polygon results (DESIGN.md, "Polygon panels") carry variable-length ``faces`` and ``panels``,
    classes with ``sides`` and a per-face ``planarity``."""
    if result.face_model == POLYGONS:
        return _plain({
            "vertices": np.asarray(result.vertices, float),
            "faces": result.polygons(),
            "labels": np.asarray(result.labels, np.int64),
            "classes": [class_to_json(c, polygons=True) for c in result.classes],
            "panels": [p.tolist() for p in result.panel_polygons()],
            "mirrored": np.asarray(result.mirrored, bool),
            "gaps": np.asarray(result.gaps, float),
            "planarity": np.asarray(result.planarity, float),
            "stats": result.stats,
            "warnings": list(result.warnings),
        })
    out = {
        "vertices": np.asarray(result.vertices, float),
        "faces": np.asarray(result.faces, np.int64),
        "labels": np.asarray(result.labels, np.int64),
        "classes": [class_to_json(c) for c in result.classes],
        "panels": np.asarray(result.panels, float),
        "mirrored": np.asarray(result.mirrored, bool),
        "gaps": np.asarray(result.gaps, float),
        "stats": result.stats,
        "warnings": list(result.warnings),
    }
    if result.flipped is not None:   # DESIGN.md, "Edge flips": [[a, b], [c, d]] per flip
        out["flipped"] = np.asarray(result.flipped, np.int64).reshape(-1, 2, 2)
    return _plain(out)


def result_from_json(data: dict) -> Result:
    """Read back what :func:`result_to_json` wrote (e.g. ``equiclass nest RESULT.json``)."""
    if _is_polygonal(data):
        return _polygon_result_from_json(data)
    try:
        classes = [CanonicalClass(id=int(c["id"]), outline=np.asarray(c["outline"], float),
                                  count=int(c.get("count", 0)), mirrored=int(c.get("mirrored", 0)),
                                  custom=bool(c.get("custom", False)))
                   for c in data["classes"]]
        faces = np.asarray(data["faces"], np.int64).reshape(-1, 3)
        m = len(faces)
        return Result(
            vertices=np.asarray(data["vertices"], float).reshape(-1, 3),
            faces=faces,
            labels=np.asarray(data["labels"], np.int64).reshape(m),
            classes=classes,
            panels=np.asarray(data["panels"], float).reshape(m, 3, 3),
            mirrored=np.asarray(data.get("mirrored", [False] * m), bool).reshape(m),
            gaps=np.asarray([np.nan if g is None else g for g in data.get("gaps", [np.nan] * m)],
                            float).reshape(m),
            deviation=np.zeros(0),
            stats=dict(data.get("stats", {})),
            warnings=list(data.get("warnings", [])),
            flipped=None if data.get("flipped") is None else
            np.asarray(data["flipped"], np.int64).reshape(-1, 2, 2),
        )
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"not an equiclass result JSON: {e}") from None


def _is_polygonal(data) -> bool:
    try:
        return any("sides" in c for c in data["classes"]) or \
            any(len(f) != 3 for f in data["faces"])
    except (KeyError, TypeError):
        return False


def _polygon_result_from_json(data: dict) -> Result:
    try:
        classes = [CanonicalClass(id=int(c["id"]), outline=np.asarray(c["outline"], float).reshape(-1, 2),
                                  count=int(c.get("count", 0)), mirrored=int(c.get("mirrored", 0)),
                                  custom=bool(c.get("custom", False)))
                   for c in data["classes"]]
        polys = [[int(i) for i in f] for f in data["faces"]]
        m = len(polys)
        sides = np.asarray([len(f) for f in polys], np.int64)
        if m and (sides.min() < 3 or sides.max() > 8):
            raise ValueError("faces must have 3 to 8 vertices")
        F = -np.ones((m, 8), np.int64)
        Pn = np.full((m, 8, 3), np.nan)
        for i, (f, p) in enumerate(zip(polys, data["panels"])):
            F[i, :len(f)] = f
            Pn[i, :len(f)] = np.asarray(p, float).reshape(len(f), 3)
        return Result(
            vertices=np.asarray(data["vertices"], float).reshape(-1, 3), faces=F,
            labels=np.asarray(data["labels"], np.int64).reshape(m), classes=classes, panels=Pn,
            mirrored=np.asarray(data.get("mirrored", [False] * m), bool).reshape(m),
            gaps=np.asarray([np.nan if g is None else g for g in data.get("gaps", [np.nan] * m)],
                            float).reshape(m),
            deviation=np.zeros(0), stats=dict(data.get("stats", {})),
            warnings=list(data.get("warnings", [])), sides=sides,
            planarity=np.asarray([np.nan if g is None else g
                                  for g in data.get("planarity", [np.nan] * m)], float).reshape(m))
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"not an equiclass result JSON: {e}") from None


def dumps(result: Result, **kw) -> str:
    return json.dumps(result_to_json(result), **kw)


def measured_stats(eps: float, dev_limit, diag: float, gaps: np.ndarray, dev: np.ndarray,
                   used: np.ndarray, normal_change: np.ndarray) -> dict:
    """The stats both face models report from a certified result: the tolerance, the gaps (m,),
    the deviations of the used vertices (n,), the deviation limit and target, the normal changes
    (degrees), in model units and in % of the bounding-box diagonal (DESIGN.md)."""
    pct = 100.0 / diag
    max_gap, max_dev = float(gaps.max()), float(dev.max())
    return {
        "tolerance": eps, "tolerance_percent": eps * pct,
        "max_gap": max_gap, "mean_gap": float(gaps.mean()),
        "max_gap_percent": max_gap * pct, "mean_gap_percent": float(gaps.mean()) * pct,
        "max_deviation": max_dev, "mean_deviation": float(dev[used].mean()),
        "max_deviation_percent": max_dev * pct, "mean_deviation_percent": float(dev[used].mean()) * pct,
        "max_deviation_limit": dev_limit,
        "deviation_target": float(dev_limit if dev_limit is not None else 2.0 * eps),
        "max_normal_change_deg": float(normal_change.max()),
        "mean_normal_change_deg": float(normal_change.mean()),
        "bbox_diagonal": diag,
    }


def unmet_limits(stats: dict) -> list:
    """The warnings of a certified result over its tolerance or its max_deviation."""
    out = []
    eps, lim = stats["tolerance"], stats["max_deviation_limit"]
    if stats["max_gap"] > eps:
        out.append(f"tolerance not reached: certified max gap {stats['max_gap']:.6g} > {eps:.6g}")
    if lim is not None and stats["max_deviation"] > lim:
        out.append(f"max_deviation not met: {stats['max_deviation']:.6g} > {lim:.6g}")
    return out


def describe_passes(stats: dict) -> str:
    """One line naming the passes of the run and the state that was kept, e.g.
    ``passes: climb 1-113 (62 classes), merge 114-125 (60 classes); kept: merge, iteration 125``.
    The history concatenates the passes; this says which point of it the result is."""
    parts = []
    for p in stats.get("passes") or []:
        span = (f"{p['first_iteration']}-{p['last_iteration']}" if p.get("iterations", 0) > 0
                else "no iteration")
        parts.append(f"{p['pass']} {span} ({p.get('classes', '?')} classes)")
    kept = stats.get("kept") or {}
    text = "passes: " + (", ".join(parts) if parts else "none")
    if kept:
        text += f"; kept: {kept.get('pass', '?')}, iteration {kept.get('iteration', '?')}"
    return text
