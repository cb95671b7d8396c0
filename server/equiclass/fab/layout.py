"""What a nesting gives, for both face models: sheets, strips and placed parts (:class:`Layout`), the
options every nester checks the same way (sheet size, lengths) and the one test of the face model.

The bottom of the ``fab`` package: it imports nothing else of it."""
from __future__ import annotations

import collections.abc
import math
import re
from dataclasses import dataclass, field
from typing import List, Optional, Tuple

import numpy as np

from ..core.result import _plain  # the one numpy -> plain JSON converter

DEFAULT_SHEET = (3210.0, 6000.0)

SIDE_NAMES = ("AB", "BC", "CA")


class NestingError(ValueError):
    """The panels cannot be nested as asked (bad sheet size, a panel larger than the sheet, ...)."""


# --------------------------------------------------------------------------------------------- options

_SHEET_RE = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*[xX*\u00d7]\s*"
                       r"([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*$")


def parse_sheet(value) -> Tuple[float, float]:
    """``"3210x6000"`` or ``(3210, 6000)`` -> ``(3210.0, 6000.0)``; raises NestingError if not positive."""
    if isinstance(value, str):
        m = _SHEET_RE.match(value)
        if not m:
            raise NestingError(f"sheet size must look like WIDTHxHEIGHT (e.g. 3210x6000), got {value!r}")
        w, h = float(m.group(1)), float(m.group(2))
    else:
        try:
            w, h = (float(v) for v in value)
        except (TypeError, ValueError):
            raise NestingError(f"sheet size must be two numbers (width, height), got {value!r}") from None
    if not (math.isfinite(w) and math.isfinite(h) and w > 0 and h > 0):
        raise NestingError(f"sheet size must be two positive numbers, got {w:g} x {h:g}")
    return w, h


def _check_length(name: str, v) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise NestingError(f"{name} must be a number, got {v!r}") from None
    if not math.isfinite(f) or f < 0:
        raise NestingError(f"{name} must be a finite number >= 0, got {v!r}")
    return f


def signed_area(tri) -> float:
    t = np.asarray(tri, float)
    return 0.5 * float((t[1, 0] - t[0, 0]) * (t[2, 1] - t[0, 1]) - (t[2, 0] - t[0, 0]) * (t[1, 1] - t[0, 1]))


# ------------------------------------------------------------------------------------------- layout

@dataclass
class PlacedPart:
    face: int
    class_id: int
    label: str
    mirrored: bool
    sheet: int
    strip: int
    outline: np.ndarray          # (3,2) sheet coordinates, rows = corners A, B, C

    @property
    def area(self) -> float:
        return abs(signed_area(self.outline))


@dataclass
class PlacedStrip:
    index: int
    sheet: int
    class_id: int
    mirrored: bool               # cut as the mirror image of the class outline
    side: int                    # 0 AB, 1 BC, 2 CA: the side the copies stand on
    start: int                   # 0: first copy stands on ``side``, 1: first copy hangs from it
    count: int
    length: float                # along the strip
    depth: float                 # across the strip (the triangle's height over ``side``)
    x: float                     # the strip's rectangle on the sheet
    y: float
    width: float
    height: float
    rotated: bool                # strip runs along the sheet's y axis
    parts: List[int] = field(default_factory=list)

    @property
    def rect(self) -> Tuple[float, float, float, float]:
        return self.x, self.y, self.x + self.width, self.y + self.height


@dataclass
class SheetLayout:
    index: int
    width: float
    height: float
    strips: List[int] = field(default_factory=list)
    parts: List[int] = field(default_factory=list)
    part_area: float = 0.0

    @property
    def name(self) -> str:
        return f"sheet_{self.index + 1:03d}"

    @property
    def yield_(self) -> float:
        return self.part_area / (self.width * self.height)


@dataclass
class Layout:
    sheet: Tuple[float, float]
    kerf: float
    margin: float
    spacing: float
    units: str
    one_sided: bool
    sheets: List[SheetLayout]
    strips: List[PlacedStrip]
    parts: List[PlacedPart]
    classes: List[dict]          # per class: id, quantity, mirrored, strips, strip_area, part_area, yield
    algorithm: str = ""
    method: str = "best"         # the method asked for (``nest(method=...)``)
    #: the parts' outlines as one (n, 3, 2) array (triangle layouts: ``parts[i].outline`` is a view of
    #: ``outlines[i]``) and their areas (n,); None when a layout was made without them
    outlines: Optional[np.ndarray] = field(default=None, repr=False, compare=False)
    part_areas: Optional[np.ndarray] = field(default=None, repr=False, compare=False)

    @property
    def n_sheets(self) -> int:
        return len(self.sheets)

    @property
    def part_area(self) -> float:
        if self.part_areas is not None and len(self.part_areas) == len(self.parts):
            return float(self.part_areas.sum())
        return float(sum(p.area for p in self.parts))

    @property
    def yield_(self) -> float:
        """Area of all parts over the area of all sheets used."""
        total = self.n_sheets * self.sheet[0] * self.sheet[1]
        return self.part_area / total if total else 0.0

    @property
    def strip_yield(self) -> float:
        a = sum(s.length * s.depth for s in self.strips)
        return self.part_area / a if a else 0.0

    def summary(self) -> dict:
        return {
            "units": self.units, "sheet": [self.sheet[0], self.sheet[1]], "kerf": self.kerf,
            "margin": self.margin, "spacing": self.spacing, "one_sided": self.one_sided,
            "sheets": self.n_sheets, "parts": len(self.parts), "strips": len(self.strips),
            "part_area": self.part_area, "yield": self.yield_, "strip_yield": self.strip_yield,
            "classes": [dict(c) for c in self.classes],
            "per_sheet": [{"sheet": s.name, "parts": len(s.parts), "strips": len(s.strips),
                           "part_area": s.part_area, "yield": s.yield_} for s in self.sheets],
            "algorithm": self.algorithm, "method": self.method,
        }

    def to_json(self) -> dict:
        d = self.summary()
        labels = self.parts.labels() if isinstance(self.parts, PartList) else [p.label for p in self.parts]
        d["layout"] = [{
            "sheet": s.name, "index": s.index, "width": s.width, "height": s.height,
            "strips": [{"index": st.index, "class": st.class_id, "mirrored": st.mirrored,
                        "side": SIDE_NAMES[st.side], "first": "standing" if st.start == 0 else "hanging",
                        "count": st.count, "length": st.length, "depth": st.depth,
                        "rect": [st.x, st.y, st.width, st.height], "rotated": st.rotated,
                        "parts": [labels[i] for i in st.parts]}
                       for st in (self.strips[k] for k in s.strips)],
        } for s in self.sheets]
        d = _plain(d)
        rows = self._part_rows(labels)
        for sheet, s in zip(d["layout"], self.sheets):
            sheet["parts"] = [rows[k] for k in s.parts]
        return d

    def _part_rows(self, labels: List[str]) -> list:
        """The ``parts`` entries of :meth:`to_json`, plain already (from the arrays of a triangle
        layout: 50k PlacedPart objects and their walk through ``_plain`` cost most of it)."""
        parts, O = self.parts, self.outlines
        if isinstance(parts, PartList) and O is not None and len(O) == len(parts) \
                and np.all(np.isfinite(O)):
            col = parts.columns()
            return [{"label": lab, "face": f, "class": c, "mirrored": bool(m), "strip": st, "outline": o}
                    for lab, f, c, m, st, o in zip(labels, col["face"].tolist(), col["class_id"].tolist(),
                                                   col["mirrored"].tolist(), col["strip"].tolist(),
                                                   np.asarray(O, float).tolist())]
        return [_plain({"label": p.label, "face": p.face, "class": p.class_id, "mirrored": p.mirrored,
                        "strip": p.strip, "outline": p.outline.tolist()}) for p in parts]


class PartList(collections.abc.Sequence):
    """The parts of a triangle layout (:class:`PlacedPart`), made on demand from its arrays.
    ``text``: the label of each face, a list, or a table whose ``text`` gives it when first needed
    (:class:`equiclass.fab.labels.LabelTable`)."""

    def __init__(self, face, class_id, mirrored, sheet, strip, outlines, text):
        self._a = (face, class_id, mirrored, sheet, strip)
        self._outlines = outlines
        self._text_of = text

    @property
    def _text(self) -> List[str]:
        if not isinstance(self._text_of, (list, tuple)):
            self._text_of = self._text_of.text
        return self._text_of

    def __len__(self) -> int:
        return len(self._a[0])

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        face, cls, mir, sheet, strip = self._a
        f = int(face[i])
        return PlacedPart(face=f, class_id=int(cls[i]), label=self._text[f], mirrored=bool(mir[i]),
                          sheet=int(sheet[i]), strip=int(strip[i]), outline=self._outlines[i])

    def columns(self) -> dict:
        """Every part's face, class, mirror flag, sheet and strip as arrays, in part order."""
        return dict(zip(("face", "class_id", "mirrored", "sheet", "strip"), self._a))

    def labels(self) -> List[str]:
        """Every part's label, in part order."""
        return [self._text[f] for f in self._a[0].tolist()]

    def __eq__(self, other):
        if isinstance(other, (list, tuple, PartList)):
            return len(self) == len(other) and all(a == b for a, b in zip(self, other))
        return NotImplemented

    def __repr__(self) -> str:
        return f"PartList({len(self)} parts)"


