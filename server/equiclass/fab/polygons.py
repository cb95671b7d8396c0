"""Fabrication of planar polygon panels (``polygons=True`` results): labels, cut list rows (n edges, n
angles per class) and nesting without overlap.  The files (cut list, DXF and SVG sheets) are written by
the writers both face models share (:mod:`equiclass.fab.output`).

Corners of a class are named after its canonical outline: A = outline[0], B = outline[1], ...; edge i
runs from corner i to corner i + 1 (the class's ``edge_lengths``).  Every face's label says which of
its vertices is corner A (the least-squares placement of the certificate), so the part marked "A" goes
in the right way round.

Nesting: each part (or, for triangles, two copies on a common side, the second turned 180 degrees and
``max(kerf, spacing)`` away: a parallelogram), turned so that one of its edges lies along x (the turn
with the smallest bounding box, tried also a quarter turn further), is reserved its bounding box grown
by the kerf and the spacing;
the boxes are packed on the sheets' usable area (the sheet less the margin) by rectpack's MaxRects
packer on an integer grid whose rounding only ever makes boxes bigger and sheets smaller.  Disjoint
boxes make disjoint parts, at least ``max(kerf, spacing)`` apart.  The yield (part area over the area
of the sheets used) is reported.  Part outlines are net sizes, as built.
"""
from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

import numpy as np
import rectpack

from .labels import label_spot  # noqa: F401  (where a polygon part's label goes, for the writers)
from .layout import DEFAULT_SHEET, Layout, NestingError, PlacedPart, SheetLayout, parse_sheet

__all__ = ["PolygonLabel", "polygon_labels", "polygon_cutlist_csv", "nest_polygons", "parts_overlap", "label_spot"]


def _area(o: np.ndarray) -> float:
    o = np.asarray(o, float)
    return 0.5 * float((o[:, 0] * np.roll(o[:, 1], -1) - np.roll(o[:, 0], -1) * o[:, 1]).sum())


def corner_angles(outline: np.ndarray) -> List[float]:
    """Interior angles (degrees) at corners A, B, ... of a counter-clockwise outline (n, 2)."""
    o = np.asarray(outline, float)
    if _area(o) < 0:
        o = o[::-1]
        rev = True
    else:
        rev = False
    prev, nxt = np.roll(o, 1, axis=0) - o, np.roll(o, -1, axis=0) - o
    ang = np.degrees(np.arctan2(prev[:, 0] * nxt[:, 1] - prev[:, 1] * nxt[:, 0], (prev * nxt).sum(1)))
    ang = np.where(ang < 0, ang + 360.0, ang)          # the turn from "next" to "prev", inside
    ang = 360.0 - ang
    ang = np.where(ang > 360.0 - 1e-12, ang - 360.0, ang)
    out = ang[::-1].tolist() if rev else ang.tolist()
    return [float(a) for a in out]


@dataclass(frozen=True)
class PolygonLabel:
    face: int
    class_id: int
    instance: int
    text: str
    mirrored: bool
    corner_a: int            # face-local vertex (0..n-1) where corner A goes
    position: np.ndarray     # (3,) the panel's vertex mean, where the label goes

    def to_json(self) -> dict:
        return {"face": int(self.face), "class": int(self.class_id), "instance": int(self.instance),
                "label": self.text, "mirrored": bool(self.mirrored), "corner_a": int(self.corner_a),
                "position": [float(v) for v in self.position]}


def polygon_labels(result) -> List[PolygonLabel]:
    """``C07-012`` per face (class 7, instance 12 in face order) and where corner A goes."""
    labels = np.asarray(result.labels, np.int64)
    n_cls = max(len(result.classes), 1)
    most = int(np.bincount(labels).max()) if labels.size else 1
    wc, wi = max(2, len(str(n_cls - 1))), max(3, len(str(most)))
    seen: Dict[int, int] = {}
    out = []
    for f, (panel, lab) in enumerate(zip(result.panel_polygons(), labels.tolist())):
        seen[lab] = seen.get(lab, 0) + 1
        outline = np.asarray(result.classes[lab].outline, float)
        # corner A: the panel vertex whose in-plane position matches outline[0] (the panel is the
        # class outline placed; its vertex i matches face vertex i)
        P = np.asarray(panel, float)
        d = _corner_match(P, outline)
        out.append(PolygonLabel(face=f, class_id=lab, instance=seen[lab],
                                text=f"C{lab:0{wc}d}-{seen[lab]:0{wi}d}",
                                mirrored=bool(np.asarray(result.mirrored)[f]), corner_a=d,
                                position=P.mean(axis=0)))
    return out


def _corner_match(P: np.ndarray, outline: np.ndarray) -> int:
    """Which vertex of the placed panel P (n, 3) is outline corner 0: the cyclic or reversed shift
    whose pairwise distances agree best."""
    n = len(P)
    DP = np.linalg.norm(P[:, None] - P[None], axis=2)
    DO = np.linalg.norm(outline[:, None] - outline[None], axis=2)
    best, arg = np.inf, 0
    for s in range(n):
        for sign in (1, -1):
            idx = (s + sign * np.arange(n)) % n          # panel vertex matched to corner j
            e = np.abs(DP[np.ix_(idx, idx)] - DO).max()
            if e < best - 1e-12:
                best, arg = e, s
    return int(arg)


# ---------------------------------------------------------------------------------------- cut list

def polygon_cutlist_csv(rows: List[dict], units: str = "mm") -> str:
    """One line per class: id, tag, sides, the n edge lengths and n angles (space separated, edge i
    from corner i to corner i + 1, angle i at corner i), area, quantity, mirrored, face ids."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["id", "tag", "sides", f"edges_{units}", "angles_deg", f"area_{units}2", "quantity",
                "mirrored", "unmirrored", "face_ids"])
    for r in rows:
        w.writerow([r["id"], r["tag"], r["sides"], " ".join(f"{e:.6f}" for e in r["edge_lengths"]),
                    " ".join(f"{a:.4f}" for a in r["angles"]), f"{r['area']:.6f}", r["quantity"],
                    r["mirrored"], r["unmirrored"], " ".join(str(f) for f in r["face_ids"])])
    return buf.getvalue()


# ----------------------------------------------------------------------------------------- nesting

@dataclass
class PolygonPart(PlacedPart):
    """A nested polygon part: ``outline`` (n, 2) in sheet coordinates, rows = corners A, B, ..."""

    @property
    def area(self) -> float:
        return abs(_area(self.outline))


def _best_turn(o: np.ndarray) -> np.ndarray:
    """The outline turned so an edge lies along x, with the smallest bounding box (then the
    shorter height), moved to the origin."""
    best, key = None, None
    n = len(o)
    for i in range(n):
        e = o[(i + 1) % n] - o[i]
        t = -math.atan2(e[1], e[0])
        for extra in (0.0, math.pi / 2):
            c, s = math.cos(t + extra), math.sin(t + extra)
            p = o @ np.array([[c, s], [-s, c]])
            ext = p.max(0) - p.min(0)
            k = (round(float(ext[0] * ext[1]), 12), float(ext[1]))
            if key is None or k < key:
                best, key = p - p.min(0), k
    return best


def _triangle_pair(o: np.ndarray, gap: float):
    """Two copies of triangle ``o`` (3, 2) on a common side, the second turned 180 degrees about
    the side's midpoint and moved ``gap`` away from the first across it, turned and moved as
    :func:`_best_turn` does for the pair's smallest bounding box over the three sides.
    Returns (first, second) (3, 2) each, or None."""
    best, key = None, None
    for i in range(3):
        a, b = o[i], o[(i + 1) % 3]
        e = b - a
        nrm = np.array([e[1], -e[0]]) / max(np.hypot(*e), 1e-300)
        if np.dot(o[(i + 2) % 3] - a, nrm) > 0:
            nrm = -nrm                                   # away from the first copy
        o2 = a + b - o + gap * nrm
        both = np.vstack([o, o2])
        for j in range(3):
            d = o[(j + 1) % 3] - o[j]
            t = -math.atan2(d[1], d[0])
            for extra in (0.0, math.pi / 2):
                c, s_ = math.cos(t + extra), math.sin(t + extra)
                R = np.array([[c, s_], [-s_, c]])
                pb = both @ R
                ext = pb.max(0) - pb.min(0)
                k = (round(float(ext[0] * ext[1]), 12), float(ext[1]))
                if key is None or k < key:
                    m = pb.min(0)
                    best, key = (o @ R - m, o2 @ R - m), k
    return best


def nest_polygons(result, sheet=DEFAULT_SHEET, kerf: float = 0.0, margin: float = 0.0,
                  spacing: float = 0.0, units: str = "mm", one_sided: bool = True,
                  labels: Optional[List[PolygonLabel]] = None, method: str = "best") -> Layout:
    """Lay every polygon panel of ``result`` out on sheets without overlap (module docstring).
    ``one_sided``: a mirrored panel is cut as the mirror image of its class outline.
    Raises NestingError for a bad sheet or a panel that does not fit.  (``method`` is accepted for
    the triangle nesting's signature; polygon parts have one packer.)"""
    W, H = parse_sheet(sheet)
    for nm, v in (("kerf", kerf), ("margin", margin), ("spacing", spacing)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise NestingError(f"{nm} must be a finite number >= 0, got {v!r}")
    if labels is None:
        labels = polygon_labels(result)
    gap = max(float(kerf), float(spacing))
    uw, uh = W - 2 * margin, H - 2 * margin
    if uw <= 0 or uh <= 0:
        raise NestingError(f"the margin {margin:g} leaves nothing of the {W:g} x {H:g} sheet")
    q = max(W, H) / 200000.0                               # the integer grid
    bw, bh = int(math.floor((uw + gap) / q)), int(math.floor((uh + gap) / q))
    # units to pack: single parts, or two copies of a triangle standing on a common side, the
    # second turned 180 degrees (a parallelogram, a rectangle for a right triangle), ``gap`` apart
    singles = {}
    groups: Dict[tuple, list] = {}
    for lab in labels:
        groups.setdefault((lab.class_id, bool(one_sided and lab.mirrored)), []).append(lab)
    work = []
    for key, labs in groups.items():
        o = np.asarray(result.classes[key[0]].outline, float)
        if key[1]:
            o = o * [1.0, -1.0]
        single = _best_turn(o)
        singles[key] = single
        pair = _triangle_pair(o, gap) if len(o) == 3 and len(labs) >= 2 else None
        area1 = float(np.prod(single.max(0) + gap))
        if pair is not None and np.prod(pair[0].max(0).clip(0) + gap) >= 2 * area1:
            pair = None                                   # pairing would not save room
        k = 0
        while k < len(labs):
            if pair is not None and k + 1 < len(labs):
                work.append(([labs[k], labs[k + 1]], list(pair)))
                k += 2
            else:
                work.append(([labs[k]], [single]))
                k += 1
    packed = []
    for labs, shapes in work:
        ext = np.max([sh.max(0) for sh in shapes], axis=0)
        w, h = int(math.ceil((ext[0] + gap) / q)), int(math.ceil((ext[1] + gap) / q))
        if not ((w <= bw and h <= bh) or (h <= bw and w <= bh)):
            if len(labs) > 1:                            # a pair too big: pack the two alone
                one = singles[(labs[0].class_id, bool(one_sided and labs[0].mirrored))]
                e1 = one.max(0)
                w1, h1 = int(math.ceil((e1[0] + gap) / q)), int(math.ceil((e1[1] + gap) / q))
                packed += [([lab], [one], w1, h1) for lab in labs]
                if (w1 <= bw and h1 <= bh) or (h1 <= bw and w1 <= bh):
                    continue
                ext = e1
            raise NestingError(f"panel {labs[0].text} ({ext[0]:.6g} x {ext[1]:.6g} {units}) does "
                               f"not fit on the {W:g} x {H:g} sheet with margin {margin:g}")
        packed.append((labs, shapes, w, h))
    packer = rectpack.newPacker(mode=rectpack.PackingMode.Offline, bin_algo=rectpack.PackingBin.BFF,
                                pack_algo=rectpack.MaxRectsBssf, sort_algo=rectpack.SORT_AREA,
                                rotation=True)
    for i, (_, _, w, h) in enumerate(packed):
        packer.add_rect(w, h, rid=i)
    packer.add_bin(bw, bh, count=float("inf"))
    packer.pack()
    placed = {}
    for b, x, y, w, h, rid in packer.rect_list():
        placed[rid] = (b, x, y, w, h)
    if len(placed) != len(packed):  # pragma: no cover - every unit fits a bin by the check above
        raise NestingError("the packer left parts out")
    n_sheets = 1 + max((v[0] for v in placed.values()), default=-1)
    sheets = [SheetLayout(index=i, width=W, height=H) for i in range(n_sheets)]
    parts: List[PlacedPart] = []
    box = []                                               # reserved area of each part
    for rid in range(len(packed)):
        labs, shapes, w, h = packed[rid]
        b, x, y, pw, ph = placed[rid]
        turned = (pw, ph) != (w, h)                       # a quarter turn by the packer
        lo = np.min([sh.min(0) for sh in shapes], axis=0)
        if turned:
            allp = np.vstack([np.column_stack([sh[:, 1], -sh[:, 0]]) for sh in shapes])
            lo = allp.min(0)
        for lab, sh in zip(labs, shapes):
            pts = np.column_stack([sh[:, 1], -sh[:, 0]]) if turned else sh
            pts = pts - lo + [margin + x * q, margin + y * q]
            part = PolygonPart(face=lab.face, class_id=lab.class_id, label=lab.text,
                               mirrored=bool(lab.mirrored), sheet=b, strip=-1, outline=pts)
            sheets[b].parts.append(len(parts))
            sheets[b].part_area += part.area
            parts.append(part)
            box.append(pw * ph * q * q / len(labs))
    # as for triangle strips: "strip_area" is the area reserved for the class's parts (their boxes),
    # each sheet's area shared among the classes in proportion to it
    on_sheet = np.zeros(n_sheets)
    for p, a_ in zip(parts, box):
        on_sheet[p.sheet] += a_
    classes = []
    for c in result.classes:
        idx = [i for i, p in enumerate(parts) if p.class_id == c.id]
        part_area = float(sum(parts[i].area for i in idx))
        reserved = float(sum(box[i] for i in idx))
        share = float(sum(W * H * box[i] / on_sheet[parts[i].sheet] for i in idx))
        classes.append({"id": int(c.id), "quantity": len(idx),
                        "mirrored": sum(1 for i in idx if parts[i].mirrored), "strips": 0,
                        "sheets": sorted({parts[i].sheet for i in idx}),
                        "strip_area": reserved, "part_area": part_area,
                        "yield": part_area / reserved if reserved else 0.0,
                        "sheet_area": share, "sheet_yield": part_area / share if share else 0.0})
    return Layout(sheet=(W, H), kerf=float(kerf), margin=float(margin), spacing=float(spacing),
                  units=units, one_sided=one_sided, sheets=sheets, strips=[], parts=parts,
                  classes=classes, algorithm="polygon bounding boxes, rectpack MaxRects")


def parts_overlap(layout: Layout) -> List[Tuple[str, str]]:
    """Pairs of part labels on the same sheet whose outlines come closer than the kerf (a check)."""
    bad = []
    for s in layout.sheets:
        ps = [layout.parts[i] for i in s.parts]
        boxes = [(p.outline.min(0), p.outline.max(0)) for p in ps]
        for i in range(len(ps)):
            for j in range(i + 1, len(ps)):
                (a0, a1), (b0, b1) = boxes[i], boxes[j]
                if np.all(a0 < b1 + layout.kerf - 1e-9) and np.all(b0 < a1 + layout.kerf - 1e-9):
                    if _polys_close(ps[i].outline, ps[j].outline, layout.kerf):
                        bad.append((ps[i].label, ps[j].label))
    return bad


def _polys_close(A, B, d) -> bool:
    """Do convex-or-not polygons A, B (k, 2) overlap or come closer than d?  (segment distances and
    containment; for checks, not speed)"""
    def seg_dist(p, q, r, s):
        def pt_seg(x, a, b):
            ab = b - a
            t = np.clip(np.dot(x - a, ab) / max(np.dot(ab, ab), 1e-300), 0, 1)
            return np.linalg.norm(x - (a + t * ab))
        def cross(o, a, b):
            return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
        if cross(p, q, r) * cross(p, q, s) < 0 and cross(r, s, p) * cross(r, s, q) < 0:
            return 0.0
        return min(pt_seg(p, r, s), pt_seg(q, r, s), pt_seg(r, p, q), pt_seg(s, p, q))

    def inside(x, P):
        c = False
        for i in range(len(P)):
            a, b = P[i], P[(i + 1) % len(P)]
            if (a[1] > x[1]) != (b[1] > x[1]) and x[0] < a[0] + (x[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1]):
                c = not c
        return c
    if inside(A[0], B) or inside(B[0], A):
        return True
    for i in range(len(A)):
        for j in range(len(B)):
            if seg_dist(A[i], A[(i + 1) % len(A)], B[j], B[(j + 1) % len(B)]) < d - 1e-9:
                return True
    return False
