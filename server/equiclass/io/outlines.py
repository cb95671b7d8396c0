"""Canonical triangles laid flat for nesting and counting: a grid in the XY plane beside the model.

Used by the .3dm writer (layer ``<name>::outlines``) and by the Hops server (Outlines output).

classes  : list of CanonicalClass (or dicts with an "outline"), outline (3, 2) float in the normal
           form (0, 0), (x2, 0), (x3, y3); polygon classes (n, 2), 3 <= n <= 8
bbox     : ((xmin, ymin, zmin), (xmax, ymax, zmax)) of the model, or None
returns  : list of (n + 1, 3) float64 closed polylines in the plane z = 0, one per class in class
           order; rows 0..n-1 are the corners (counter-clockwise, in outline order), row n == row 0
"""
from __future__ import annotations

import math
from typing import Any, Optional, Sequence

import numpy as np

__all__ = ["layout_outlines", "outline_of", "label_point", "default_spacing"]


def outline_of(c: Any) -> np.ndarray:
    """(3, 2) float64 outline of a CanonicalClass, a class dict, or a (3, 2) array; polygon
    classes (``polygons=True``) give (n, 2), 3 <= n <= 8."""
    if isinstance(c, dict):
        o = c.get("outline")
    else:
        o = getattr(c, "outline", c)
    try:
        o = np.asarray(o, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError("a class outline must be three (x, y) points") from None
    if o.ndim != 2 or o.shape[1] != 2 or not 3 <= o.shape[0] <= 8:
        raise ValueError(f"a class outline must have shape (3, 2) (or (n, 2), 3 <= n <= 8, for "
                         f"polygon panels), got {o.shape}")
    if not np.all(np.isfinite(o)):
        raise ValueError("a class outline must be finite")
    return o


def default_spacing(outlines: Sequence[np.ndarray]) -> float:
    """A quarter of the longest edge of all outlines (1.0 when there is no edge)."""
    longest = 0.0
    for o in outlines:
        longest = max(longest, float(np.max(np.linalg.norm(np.roll(o, -1, axis=0) - o, axis=1))))
    return 0.25 * longest if longest > 0 else 1.0


def layout_outlines(classes: Sequence[Any], bbox: Optional[Any] = None,
                    spacing: Optional[float] = None) -> list:
    """Lay the canonical triangles out in a grid of ceil(sqrt(k)) columns, row by row from the
    bottom-left, in the plane z = 0.

    With ``bbox`` the grid starts ``2 * spacing`` to the right of the model (x > xmax), level with
    its lowest y; without it, at the origin.  Cells are as wide and tall as the largest outline
    plus ``spacing`` (default :func:`default_spacing`), so no two outlines touch.  Counter-clockwise
    outlines (y3 > 0, the normal form) stay counter-clockwise; a clockwise one is kept as it is.
    """
    outs = [outline_of(c) for c in classes]
    if spacing is None:
        spacing = default_spacing(outs)
    spacing = float(spacing)
    if not math.isfinite(spacing) or spacing < 0:
        raise ValueError(f"spacing must be a finite number >= 0, got {spacing!r}")
    if not outs:
        return []
    if bbox is None:
        x0, y0 = 0.0, 0.0
    else:
        b = np.asarray(bbox, dtype=np.float64)
        if b.shape not in ((2, 3), (2, 2)) or not np.all(np.isfinite(b)):
            raise ValueError(f"bbox must be (min point, max point), got shape {b.shape}")
        x0, y0 = float(b[1, 0]) + 2 * spacing, float(b[0, 1])
    ext = np.array([o.max(0) - o.min(0) for o in outs])
    cw = float(ext[:, 0].max()) + spacing
    ch = float(ext[:, 1].max()) + spacing
    ncol = int(math.ceil(math.sqrt(len(outs))))
    result = []
    for i, o in enumerate(outs):
        r, c = divmod(i, ncol)
        p = o - o.min(0) + (x0 + c * cw, y0 + r * ch)
        poly = np.zeros((len(o) + 1, 3))
        poly[:-1, :2] = p
        poly[-1] = poly[0]
        result.append(poly)
    return result


def label_point(polyline: Any) -> np.ndarray:
    """(3,) float64 centroid of the corners of a laid-out outline (where its label goes)."""
    p = np.asarray(polyline, dtype=np.float64)
    if p.ndim != 2 or len(p) < 3 or p.shape[1] != 3:
        raise ValueError(f"polyline must have shape (k >= 3, 3), got {p.shape}")
    if len(p) > 4 and np.array_equal(p[0], p[-1]):
        return p[:-1].mean(axis=0)  # a closed polygon outline
    return p[:3].mean(axis=0)
