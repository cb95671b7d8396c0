"""Geometric checks of a nesting layout shared by the fabrication tests."""
from __future__ import annotations

import numpy as np
from shapely import STRtree
from shapely.geometry import Point, Polygon, box

TOL = 1e-6


def signed_area(t) -> float:
    t = np.asarray(t, float)
    return 0.5 * ((t[1, 0] - t[0, 0]) * (t[2, 1] - t[0, 1]) - (t[2, 0] - t[0, 0]) * (t[1, 1] - t[0, 1]))


def sides(t) -> np.ndarray:
    t = np.asarray(t, float)
    return np.linalg.norm(t[[1, 2, 0]] - t, axis=1)


def check_layout(layout, result, one_sided=True):
    """Every part inside its sheet's margin, parts >= kerf apart, strips >= spacing apart, each face cut
    exactly once as a rigid copy of its class outline (mirror image for mirrored faces when one-sided)."""
    W, H = layout.sheet
    m, kerf = layout.margin, layout.kerf
    scale = max(W, H)
    tol = TOL * scale
    inner = box(m - tol, m - tol, W - m + tol, H - m + tol)
    gap = max(layout.spacing, kerf)
    seen = []
    for s in layout.sheets:
        polys = []
        for i in s.parts:
            p = layout.parts[i]
            poly = Polygon(p.outline)
            assert poly.is_valid and poly.area > 0
            assert inner.contains(poly), f"{p.label} leaves the usable area of {s.name}"
            polys.append(poly)
            c = result.classes[p.class_id]
            assert np.allclose(sides(p.outline), c.edge_lengths, rtol=1e-9, atol=tol), p.label
            assert p.mirrored == bool(np.asarray(result.mirrored)[p.face]), f"{p.label}: mirror flag"
            assert p.class_id == int(np.asarray(result.labels)[p.face]), f"{p.label}: class"
            want_cw = one_sided and p.mirrored
            assert (signed_area(p.outline) < 0) == want_cw, f"{p.label} has the wrong handedness"
            seen.append(p.face)
        # no two parts overlap, and parts are at least one kerf apart
        d = _min_distance(polys)
        assert d >= kerf - tol, f"{s.name}: two parts only {d} apart (kerf {kerf})"
        assert interiors_disjoint(polys), f"{s.name}: two parts overlap"
        rects = []
        for k in s.strips:
            st = layout.strips[k]
            r = box(st.x, st.y, st.x + st.width, st.y + st.height)
            assert inner.contains(r)
            for i in st.parts:
                assert r.buffer(tol).contains(Polygon(layout.parts[i].outline))
            rects.append(r)
        assert _min_distance(rects) >= gap - tol, f"{s.name}: strips closer than {gap}"
    assert sorted(seen) == list(range(len(result.faces))), "every face must be cut exactly once"


def interiors_disjoint(polys, tol=1e-9) -> bool:
    """No two polygons share interior points (touching along a shared cut is fine).  Uses the DE-9IM
    relation rather than overlay areas, which GEOS can get wrong for exactly shared edges."""
    tree = STRtree(polys)
    for i, p in enumerate(polys):
        for j in tree.query(p):
            j = int(j)
            if j > i and p.relate_pattern(polys[j], "T********"):
                # floating-point touching can read as a sliver of overlap: measure it on shrunk copies
                if p.buffer(-tol * p.length).intersects(polys[j].buffer(-tol * polys[j].length)):
                    return False
    return True


def _min_distance(geoms) -> float:
    if len(geoms) < 2:
        return float("inf")
    tree = STRtree(geoms)
    best = float("inf")
    for i, g in enumerate(geoms):
        reach = g.buffer(best) if np.isfinite(best) else None
        cand = tree.query(reach) if reach is not None else range(len(geoms))
        for j in cand:
            if int(j) > i:
                best = min(best, g.distance(geoms[int(j)]))
    return best


def is_guillotine(rects, tol=1e-9) -> bool:
    """Whether axis-aligned rectangles (x0, y0, x1, y1) can be separated by edge-to-edge cuts."""
    rects = list(rects)
    if len(rects) <= 1:
        return True
    for ax in (0, 1):
        order = sorted(rects, key=lambda r: r[ax])
        reach = -np.inf
        for k in range(len(order) - 1):
            reach = max(reach, order[k][ax + 2])
            if reach <= order[k + 1][ax] + tol:
                return is_guillotine(order[:k + 1], tol) and is_guillotine(order[k + 1:], tol)
    return False


def marks_by_corner_a(parts, marks) -> None:
    """Every part (its corners in order, A first) holds exactly one "A" mark, and the mark is
    nearer its corner A than any other corner (a mark by another corner has the part installed
    turned)."""
    polys = [Polygon(np.asarray(p, float)[:, :2]) for p in parts]
    tree = STRtree(polys)
    hits = [0] * len(parts)
    for m in marks:
        m = np.asarray(m, float)[:2]
        inside = [int(i) for i in tree.query(Point(m)) if polys[int(i)].contains(Point(m))]
        assert len(inside) == 1, f"the mark at {m} lies in {len(inside)} parts"
        i = inside[0]
        d = np.linalg.norm(np.asarray(parts[i], float)[:, :2] - m, axis=1)
        assert int(np.argmin(d)) == 0, f"part {i}: its A mark is by corner {'ABCDEFGH'[int(np.argmin(d))]}"
        hits[i] += 1
    assert hits == [1] * len(parts), "a part without its A mark, or with two"


def labels_on_their_parts(parts, dots) -> None:
    """Every label dot (text, x, y) whose text names a part of ``parts`` ({label: corners}) lies on
    that part (a dot on another part mislabels two panels)."""
    polys = {name: Polygon(np.asarray(p, float)[:, :2]) for name, p in parts.items()}
    for text, x, y in dots:
        if text in polys:
            assert polys[text].contains(Point(x, y)), f"label {text} is off its part"
