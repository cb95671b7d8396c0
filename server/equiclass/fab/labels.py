"""Panel labels: every face gets ``C07-012`` (class 7, instance 12) and an orientation mark.

The corners of a class are named after its canonical outline: A = outline[0], B = outline[1],
C = outline[2] (sides AB, BC, CA are the class's ``edge_lengths``).  For every face we find which of its
three vertices is corner A, so the piece marked "A" goes in the right way round.  Instances are numbered
1, 2, ... within a class in face order.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, Tuple

import numpy as np

_EVEN = ((0, 1, 2), (1, 2, 0), (2, 0, 1))
_ODD = ((0, 2, 1), (2, 1, 0), (1, 0, 2))


@dataclass(frozen=True)
class PanelLabel:
    face: int
    class_id: int
    instance: int                # 1-based within the class
    text: str                    # e.g. "C07-012"
    mirrored: bool
    corners: Tuple[int, int, int]  # face-local vertex index (0..2 into faces[face]) of corners A, B, C
    position: np.ndarray         # (3,) where the label goes on the model: the panel's incenter
    mark: np.ndarray             # (3,) where the orientation mark "A" goes: inside the panel near A

    @property
    def corner_a(self) -> int:
        return self.corners[0]

    def to_json(self) -> dict:
        return {"face": int(self.face), "class": int(self.class_id), "instance": int(self.instance),
                "label": self.text, "mirrored": bool(self.mirrored), "corner_a": int(self.corners[0]),
                "corners": [int(c) for c in self.corners],
                "position": [float(v) for v in self.position], "mark": [float(v) for v in self.mark]}


def label_widths(result) -> Tuple[int, int]:
    """Digits of the class and instance numbers (at least 2 and 3)."""
    labels = np.asarray(result.labels, np.int64).reshape(-1)
    n_cls = max(len(result.classes), 1)
    most = int(np.bincount(labels).max()) if labels.size else 1
    return max(2, len(str(n_cls - 1))), max(3, len(str(most)))


def class_tag(class_id: int, width: int = 2) -> str:
    return f"C{int(class_id):0{width}d}"


def incenter(tri: np.ndarray) -> np.ndarray:
    t = np.asarray(tri, float)
    w = np.linalg.norm(t[[1, 2, 0]] - t[[2, 0, 1]], axis=1)   # side opposite each corner
    s = w.sum()
    return (w[:, None] * t).sum(0) / s if s > 0 else t.mean(0)


def incenters(tris: np.ndarray) -> np.ndarray:
    """:func:`incenter` of every triangle of ``tris`` (n, 3, d) at once."""
    t = np.asarray(tris, float)
    w = np.linalg.norm(t[:, [1, 2, 0]] - t[:, [2, 0, 1]], axis=2)             # side opposite each corner
    s = w.sum(axis=1)
    c = (w[:, :, None] * t).sum(axis=1) / np.where(s > 0, s, 1.0)[:, None]
    return np.where((s > 0)[:, None], c, t.mean(axis=1))


def inradius(tri: np.ndarray) -> float:
    t = np.asarray(tri, float)
    e = np.linalg.norm(t[[1, 2, 0]] - t, axis=1)
    if t.shape[1] == 2:
        area = 0.5 * abs((t[1, 0] - t[0, 0]) * (t[2, 1] - t[0, 1]) - (t[2, 0] - t[0, 0]) * (t[1, 1] - t[0, 1]))
    else:
        area = 0.5 * float(np.linalg.norm(np.cross(t[1] - t[0], t[2] - t[0])))
    p = e.sum()
    return 2 * area / p if p > 0 else 0.0


def mark_point(tri: np.ndarray, corner: int = 0, depth: float = 0.3) -> np.ndarray:
    """A point inside ``tri`` on the way from its corner ``corner`` to the incenter."""
    t = np.asarray(tri, float)
    c = incenter(t)
    return t[corner] + depth * (c - t[corner])


MARK_DEPTH = 0.3      # the "A" mark sits 30% of the way from corner A to the incenter


def text_layout(outline2d: np.ndarray, text: str) -> dict:
    """Where and how big to write ``text`` and the "A" mark inside a cut part (rows A, B, C).

    The label is centred on the incenter and at most one inradius ``r`` wide (a character is taken
    as 0.62 of the text height wide), so it stays inside the inscribed circle; the mark, 0.25 r high,
    sits at ``MARK_DEPTH`` from A towards the incenter: 0.3 r from both sides at A and at least 0.7 r
    from the incenter, clear of the label whatever the angle at A."""
    o = np.asarray(outline2d, float)
    if len(o) != 3:  # a polygon panel (polygons=True)
        c, h, mark, mh = label_spot(o, text)
        return {"center": c, "height": h, "mark": mark, "mark_height": mh}
    r = inradius(o)
    n = max(len(text), 1)
    height = min(0.4 * r, r / (0.62 * n))
    return {"center": incenter(o), "height": height, "mark": mark_point(o, 0, MARK_DEPTH),
            "mark_height": 0.25 * r}


def text_spots(parts) -> list:
    """(height, centre x, y, mark height, mark x, y) of every part's label and mark, as
    :func:`equiclass.fab.labels.text_layout` places them, for all triangles at once."""
    if not parts or any(len(p.outline) != 3 for p in parts):
        out = []
        for p in parts:
            t = text_layout(p.outline, p.label)
            out.append((float(t["height"]), *map(float, t["center"][:2]),
                        float(t["mark_height"]), *map(float, t["mark"][:2])))
        return out
    o = np.asarray([p.outline for p in parts], float)                       # (n, 3, 2)
    w = np.linalg.norm(o[:, [1, 2, 0]] - o[:, [2, 0, 1]], axis=2)            # side opposite a corner
    ws = w.sum(1)
    inc = np.where(ws[:, None] > 0, (w[:, :, None] * o).sum(1) / np.where(ws > 0, ws, 1.0)[:, None],
                   o.mean(1))
    area = 0.5 * np.abs((o[:, 1, 0] - o[:, 0, 0]) * (o[:, 2, 1] - o[:, 0, 1])
                        - (o[:, 2, 0] - o[:, 0, 0]) * (o[:, 1, 1] - o[:, 0, 1]))
    r = np.where(ws > 0, 2 * area / np.where(ws > 0, ws, 1.0), 0.0)
    n = np.array([max(len(p.label), 1) for p in parts], float)
    height = np.minimum(0.4 * r, r / (0.62 * n))
    mark = o[:, 0] + MARK_DEPTH * (inc - o[:, 0])
    return list(zip(height.tolist(), inc[:, 0].tolist(), inc[:, 1].tolist(), (0.25 * r).tolist(),
                    mark[:, 0].tolist(), mark[:, 1].tolist()))


def label_spot(o: np.ndarray, text: str):
    """Centre, text height, mark point and mark height inside a part outline (n, 2): the label at the
    vertex mean, sized by the shortest distance from there to an edge."""
    o = np.asarray(o, float)
    c = o.mean(0)
    n = len(o)
    r = min(_pt_seg(c, o[i], o[(i + 1) % n]) for i in range(n))
    height = min(0.4 * r, r / (0.62 * max(len(text), 1)))
    mark = o[0] + 0.3 * (c - o[0])
    return c, height, mark, 0.25 * r


def _pt_seg(x, a, b):
    ab = b - a
    t = np.clip(np.dot(x - a, ab) / max(np.dot(ab, ab), 1e-300), 0, 1)
    return float(np.linalg.norm(x - (a + t * ab)))


_PERMS = np.array(_EVEN + _ODD)              # rows: panel vertex of corners A, B, C; first 3 even


def corner_orders(pts: np.ndarray, edges: np.ndarray, mirrored: np.ndarray) -> np.ndarray:
    """(m, 3): panel vertex index of outline corners A, B, C for every panel ``pts`` (m, 3, 3), the
    correspondence whose side lengths best match ``edges`` (m, 3); ties (isosceles, equilateral) go to
    the one whose handedness matches ``mirrored`` (m,) (reversed winding for mirrored panels)."""
    m = len(pts)
    if m == 0:
        return np.zeros((0, 3), np.int64)
    d = np.linalg.norm(pts[:, :, None, :] - pts[:, None, :, :], axis=3)          # (m,3,3)
    P = _PERMS
    rows = np.arange(m)[:, None]
    err = np.zeros((m, 6))
    for k in range(3):
        err += (d[rows, P[None, :, k], P[None, :, (k + 1) % 3]] - edges[:, k:k + 1]) ** 2
    scale = np.maximum(edges.max(1) ** 2, 1e-300)[:, None]
    err = np.round(err / scale, 9)
    odd = np.arange(6) >= 3
    wrong_hand = odd[None, :] != mirrored[:, None]
    # errors are rounded to a 1e-9 grid, so the 1e-10 for the wrong hand only breaks exact ties
    order = np.argmin(err + 1e-10 * wrong_hand, axis=1)
    return P[order]


class LabelTable:
    """The labels of a result's faces as arrays, in face order (what nesting needs, without the
    corners): class, mirrored, instance within the class (1-based) and text.  The texts are
    written when first asked for (the Sheets output of 50k parts never needs them)."""

    def __init__(self, classes: np.ndarray, mirrored: np.ndarray, instance: np.ndarray,
                 text: Optional[List[str]] = None, widths: Tuple[int, int] = (2, 3)):
        self.classes = classes           # (m,) int64
        self.mirrored = mirrored         # (m,) bool
        self.instance = instance         # (m,) int64
        self._text = text
        self._widths = widths

    @property
    def text(self) -> List[str]:
        if self._text is None:
            wc, wi = self._widths
            fmt = f"C{{:0{wc}d}}-{{:0{wi}d}}".format
            self._text = [fmt(a, b) for a, b in zip(self.classes.tolist(), self.instance.tolist())]
        return self._text

    @classmethod
    def of(cls, result) -> "LabelTable":
        m = len(np.asarray(result.faces).reshape(-1, 3))
        c = np.asarray(result.labels, np.int64).reshape(-1)
        if len(c) != m:
            raise ValueError(f"result has {len(c)} labels for {m} faces")
        if m and (c.min() < 0 or c.max() >= len(result.classes)):
            raise ValueError("result labels refer to classes that do not exist")
        mirrored = np.asarray(result.mirrored, bool).reshape(-1) if result.mirrored is not None \
            else np.zeros(m, bool)
        if len(mirrored) != m:
            mirrored = np.zeros(m, bool)
        order = np.argsort(c, kind="stable")
        inst = np.empty(m, np.int64)
        if m:
            starts = np.r_[0, np.flatnonzero(np.diff(c[order])) + 1]
            run = np.arange(m) - np.repeat(starts, np.diff(np.r_[starts, m]))
            inst[order] = run + 1
        return cls(c, mirrored, inst, widths=label_widths(result))

    @classmethod
    def from_labels(cls, labels) -> "LabelTable":
        n = len(labels)
        faces = np.fromiter((lab.face for lab in labels), np.int64, n)
        if not np.array_equal(faces, np.arange(n)):
            raise ValueError("labels must be one per face, in face order")
        return cls(np.fromiter((lab.class_id for lab in labels), np.int64, n),
                   np.fromiter((bool(lab.mirrored) for lab in labels), bool, n),
                   np.fromiter((lab.instance for lab in labels), np.int64, n), [lab.text for lab in labels])


def panel_labels(result) -> List[PanelLabel]:
    """One :class:`PanelLabel` per face of ``result``, in face order."""
    table = LabelTable.of(result)
    faces = np.asarray(result.faces, np.int64).reshape(-1, 3)
    verts = np.asarray(result.vertices, float).reshape(-1, 3)
    cls, mirrored = table.classes, table.mirrored
    m = len(faces)
    fv = verts[faces] if m else np.zeros((0, 3, 3))
    panels = np.asarray(result.panels, float) if result.panels is not None else np.zeros((0, 3, 3))
    pts = fv.copy()
    if panels.shape == (m, 3, 3):
        ok = np.isfinite(panels).all(axis=(1, 2))
        pts[ok] = panels[ok]
    edges = np.array([np.asarray(c.edge_lengths, float) for c in result.classes]).reshape(-1, 3)[cls] \
        if m else np.zeros((0, 3))
    order = corner_orders(pts, edges, mirrored)                                   # (m,3)
    # which face vertex each matched panel corner sits on (panel vertex k normally sits on face vertex k)
    rows = np.arange(m)[:, None]
    matched = pts[rows, order]                                                    # (m,3,3) A, B, C
    dist = np.linalg.norm(matched[:, :, None, :] - fv[:, None, :, :], axis=3)     # (m,3 corners,3 verts)
    nearest = dist.argmin(axis=2)
    own = dist[rows, np.arange(3)[None, :], order]
    corners = np.where(np.isclose(own, dist.min(axis=2)), order, nearest)
    srt = np.sort(corners, axis=1)
    bad = (srt[:, 0] == srt[:, 1]) | (srt[:, 1] == srt[:, 2])
    corners[bad] = order[bad]
    # incenters of the panels and the "A" marks
    w = np.linalg.norm(matched[:, [1, 2, 0]] - matched[:, [2, 0, 1]], axis=2)     # side opposite A, B, C
    ws = w.sum(1, keepdims=True)
    inc = (w[:, :, None] * matched).sum(1) / np.where(ws > 0, ws, 1.0)
    mark = matched[:, 0] + MARK_DEPTH * (inc - matched[:, 0])
    return [PanelLabel(face=i, class_id=c, instance=k, text=t, mirrored=mr, corners=tuple(cn),
                       position=inc[i], mark=mark[i])
            for i, (c, k, t, mr, cn) in enumerate(zip(cls.tolist(), table.instance.tolist(), table.text,
                                                      mirrored.tolist(), corners.tolist()))]
