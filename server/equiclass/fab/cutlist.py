"""The cut list: one row per panel type (class).

For each class: id and tag (``C07``), side lengths AB, BC, CA and corner angles A, B, C of its canonical
outline, area, quantity, how many are placed mirrored (a different part for one-sided materials), and
the face ids (and labels) of its panels.  Quantities are counted from the per-face labels, so they are
what the model actually uses.
"""
from __future__ import annotations

import csv
import io
import math
from typing import List, Optional

import numpy as np

from .labels import PanelLabel, class_tag, label_widths, panel_labels
from .polygons import corner_angles as polygon_angles
from .polygons import polygon_cutlist_csv, polygon_labels


def corner_angles(edges) -> List[float]:
    """Angles in degrees at corners A, B, C of a triangle with sides AB, BC, CA."""
    ab, bc, ca = (float(e) for e in edges)

    def ang(opp, s1, s2):
        if s1 <= 0 or s2 <= 0:
            return float("nan")
        c = (s1 * s1 + s2 * s2 - opp * opp) / (2 * s1 * s2)
        return math.degrees(math.acos(max(-1.0, min(1.0, c))))

    return [ang(bc, ab, ca), ang(ca, ab, bc), ang(ab, bc, ca)]


def cut_list(result, labels: Optional[List[PanelLabel]] = None) -> List[dict]:
    """Rows of the cut list of either face model, one per class in id order (classes no face uses
    have quantity 0): id, tag, sides, edge lengths and corner angles (from corner A on), area,
    quantity, mirrored and unmirrored counts, custom (a one-off panel), outline, face ids,
    mirrored face ids and labels."""
    if labels is None:
        labels = labels_of(result)
    width = label_widths(result)[0]
    mine: dict = {}
    for lab in labels:
        mine.setdefault(lab.class_id, []).append(lab)
    rows = []
    for c in result.classes:
        own = mine.get(c.id, [])
        outline = np.asarray(c.outline, float)
        edges = [float(e) for e in np.asarray(c.edge_lengths, float)]
        mirrored = [lab.face for lab in own if lab.mirrored]
        rows.append({
            "id": int(c.id),
            "tag": class_tag(c.id, width),
            "sides": int(len(outline)),
            "edge_lengths": edges,
            "angles": polygon_angles(outline) if result.is_polygonal else corner_angles(edges),
            "area": float(c.area),
            "quantity": len(own),
            "mirrored": len(mirrored),
            "unmirrored": len(own) - len(mirrored),
            "custom": bool(getattr(c, "custom", False)),
            "outline": outline.tolist(),
            "face_ids": [lab.face for lab in own],
            "mirrored_face_ids": mirrored,
            "labels": [lab.text for lab in own],
        })
    return rows


def check_counts(result, rows: List[dict]) -> List[str]:
    """Warnings where a class's stored count/mirrored differs from what the face labels say."""
    out = []
    for c, r in zip(result.classes, rows):
        if int(c.count) != r["quantity"] or int(c.mirrored) != r["mirrored"]:
            out.append(f"class {r['tag']}: stored count {c.count} (mirrored {c.mirrored}) differs from "
                       f"the faces labelled with it: {r['quantity']} (mirrored {r['mirrored']}); the cut "
                       f"list uses the faces")
    return out


def labels_of(result) -> list:
    """The panel labels of either face model: :func:`panel_labels` or, for polygon panels,
    :func:`equiclass.fab.polygons.polygon_labels`."""
    return polygon_labels(result) if result.is_polygonal else panel_labels(result)


def cutlist_json(result, units: str = "mm", labels: Optional[List[PanelLabel]] = None) -> dict:
    """The cut list of either face model: classes, panels, totals and warnings."""
    if labels is None:
        labels = labels_of(result)
    rows = cut_list(result, labels)
    return {
        "units": units,
        "classes": rows,
        "panels": [lab.to_json() for lab in labels],
        "totals": {"classes": sum(1 for r in rows if r["quantity"]),
                   "quantity": sum(r["quantity"] for r in rows),
                   "mirrored": sum(r["mirrored"] for r in rows),
                   "area": float(sum(r["area"] * r["quantity"] for r in rows))},
        "warnings": check_counts(result, rows),
    }


CSV_COLUMNS = ["id", "tag", "edge_ab", "edge_bc", "edge_ca", "angle_a", "angle_b", "angle_c", "area",
               "quantity", "mirrored", "unmirrored", "custom", "face_ids"]


def cutlist_csv(rows: List[dict], units: str = "mm", polygons: Optional[bool] = None) -> str:
    """CSV text: a header (lengths in ``units``, angles in degrees), one line per class; face ids are
    separated by spaces.  A polygon result's rows (``polygons``; None: any class with other than 3
    sides) get the polygon columns (n edges and n angles, space separated:
    :func:`equiclass.fab.polygons.polygon_cutlist_csv`)."""
    if polygons if polygons is not None else any(r["sides"] != 3 for r in rows):
        return polygon_cutlist_csv(rows, units)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    head = list(CSV_COLUMNS)
    for k in ("edge_ab", "edge_bc", "edge_ca"):
        head[head.index(k)] = f"{k}_{units}"
    head[head.index("area")] = f"area_{units}2"
    head = [h.replace("angle_a", "angle_a_deg").replace("angle_b", "angle_b_deg").replace("angle_c", "angle_c_deg")
            for h in head]
    w.writerow(head)
    for r in rows:
        e, a = r["edge_lengths"], r["angles"]
        w.writerow([r["id"], r["tag"], _f(e[0]), _f(e[1]), _f(e[2]), _f(a[0], 4), _f(a[1], 4), _f(a[2], 4),
                    _f(r["area"]), r["quantity"], r["mirrored"], r["unmirrored"], int(r["custom"]),
                    " ".join(str(f) for f in r["face_ids"])])
    return buf.getvalue()


def _f(x: float, digits: int = 6) -> str:
    return "" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"
