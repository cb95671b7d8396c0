"""Strip nesting of congruent triangles and stacking of the strips on sheets.

Copies of one triangle laid along one of its sides, each rotated 180 degrees from its neighbour, fill a
strip of height ``2 * area / side``; every cut is a straight line from one edge of the strip to the other
and is shared by two parts (guillotine cuts: glass scoring, panel saws).  For each panel type we choose the
side and the start (first copy standing on the side or hanging from it) that waste least.

Strips are stacked on sheets so that each sheet can be cut edge to edge, two ways, keeping the layout
with fewest sheets: shelves built sheet by sheet with strips sized to the room left (:func:`_shelf_pack`,
followed by a short local search over the sides), and fixed strips packed by rectpack's guillotine
packers with a few heuristics (:func:`_pack`).

All lengths are model units.  ``kerf`` is the width of material a cut removes: parts that share a cut are
moved apart so that their outlines are at least ``kerf`` apart.  ``spacing`` is the clear gap between
strips (at least ``kerf``), ``margin`` the clear border of the sheet.  Part outlines are net sizes, as built.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Iterable, List, Optional, Sequence, Tuple

import numpy as np

from ..core.result import _plain  # the one numpy -> plain JSON converter

from .labels import PanelLabel, panel_labels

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


# ------------------------------------------------------------------------------------------ triangles

def signed_area(tri) -> float:
    t = np.asarray(tri, float)
    return 0.5 * float((t[1, 0] - t[0, 0]) * (t[2, 1] - t[0, 1]) - (t[2, 0] - t[0, 0]) * (t[1, 1] - t[0, 1]))


def base_frame(tri, side: int) -> np.ndarray:
    """``tri`` (3,2) moved rigidly (no reflection) so its side ``side`` (0: AB, 1: BC, 2: CA) lies on the
    x axis from (0, 0) to (L, 0) and the third corner is above it.  Rows keep the corner order A, B, C."""
    t = np.asarray(tri, float)
    i, j = side % 3, (side + 1) % 3
    if signed_area(t) < 0:          # clockwise (a mirrored part): walk the side the other way
        i, j = j, i
    p0, p1 = t[i], t[j]
    d = p1 - p0
    L = float(np.hypot(*d))
    if L <= 0:
        raise NestingError("degenerate triangle (zero-length side)")
    u = d / L
    R = np.array([[u[0], u[1]], [-u[1], u[0]]])
    f = (t - p0) @ R.T
    f[i] = (0.0, 0.0)
    f[j] = (L, 0.0)
    return f


@dataclass(frozen=True)
class StripPattern:
    """The alternating sequence of one triangle along one side: element 2i is the base-down copy
    shifted by ``i * period``, element 2i+1 the copy rotated 180 degrees, shifted by ``i * period + d1``."""
    up: np.ndarray      # (3,2) base on y = 0, apex at y = height, corner order A, B, C
    down: np.ndarray    # (3,2) the up copy rotated 180 degrees about the middle of its right side
    height: float
    period: float
    d1: float
    ext: Tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)   # x range of up, then of down

    @classmethod
    def make(cls, tri, side: int, kerf: float = 0.0) -> "StripPattern":
        up = base_frame(tri, side)
        # the base runs from the corner at (0,0) to the corner at (L,0); the apex is the third one
        ys = up[:, 1]
        apex = int(np.argmax(ys))
        h = float(ys[apex])
        if h <= 0:
            raise NestingError("degenerate triangle (zero area)")
        others = [k for k in range(3) if k != apex]
        left = min(others, key=lambda k: up[k, 0])
        right = max(others, key=lambda k: up[k, 0])
        L = float(up[right, 0] - up[left, 0])
        a = float(up[apex, 0])
        down = np.array([L + a, h]) - up          # point reflection through the right side's midpoint
        right_side = math.hypot(a - L, h)
        left_side = math.hypot(a, h)
        d1 = kerf * right_side / h                 # perpendicular gap between the shared cuts = kerf
        d2 = kerf * left_side / h
        ext = (float(up[:, 0].min()), float(up[:, 0].max()), float(down[:, 0].min()), float(down[:, 0].max()))
        return cls(up=up, down=down, height=h, period=L + d1 + d2, d1=d1, ext=ext)

    def _extent(self, e: int) -> Tuple[float, float]:
        if e % 2 == 0:
            off = (e // 2) * self.period
            return self.ext[0] + off, self.ext[1] + off
        off = (e // 2) * self.period + self.d1
        return self.ext[2] + off, self.ext[3] + off

    def length(self, n: int, start: int = 0) -> float:
        """Length of the strip of ``n`` copies starting with element ``start`` (0 up, 1 down)."""
        if n <= 0:
            return 0.0
        first = [self._extent(start + k) for k in range(min(2, n))]
        last = [self._extent(start + n - 1 - k) for k in range(min(2, n))]
        return max(x for _, x in last) - min(x for x, _ in first)

    def lengths(self, n_max: int, start: int = 0) -> np.ndarray:
        """``lengths(N, s)[n - 1] == length(n, s)`` for n = 1..N, vectorized."""
        e = np.arange(start, start + max(n_max, 0))
        odd = e % 2 == 1
        off = (e // 2) * self.period + np.where(odd, self.d1, 0.0)
        lo = np.where(odd, self.ext[2], self.ext[0]) + off
        hi = np.where(odd, self.ext[3], self.ext[1]) + off
        if len(e) == 0:
            return np.zeros(0)
        first = np.full(len(e), min(lo[:2]))
        first[0] = lo[0]
        last = hi.copy()
        last[1:] = np.maximum(hi[1:], hi[:-1])
        return last - first

    def parts(self, n: int, start: int = 0) -> np.ndarray:
        """(n, 3, 2) the copies of a strip of ``n``, shifted so the strip starts at x = 0."""
        e = np.arange(start, start + n)
        base = np.where((e % 2 == 0)[:, None, None], self.up[None], self.down[None])
        off = (e // 2) * self.period + np.where(e % 2 == 1, self.d1, 0.0)
        out = base.copy()
        out[:, :, 0] += off[:, None]
        if n:
            out[:, :, 0] -= out[:, :, 0].min()
        return out


def best_strip(tri, n: int, kerf: float = 0.0) -> Tuple[int, int, float]:
    """(side, start, length) of the shortest strip of ``n`` copies of ``tri`` (ties: smaller height)."""
    best = None
    for side in range(3):
        p = StripPattern.make(tri, side, kerf)
        for start in (0, 1):
            ln = p.length(n, start)
            key = (ln * p.height, p.height, side, start)
            if best is None or key < best[0]:
                best = (key, side, start, ln)
    return best[1], best[2], best[3]


def strip_yield(tri, n: int, side: int, start: int = 0, kerf: float = 0.0) -> float:
    p = StripPattern.make(tri, side, kerf)
    return n * abs(signed_area(tri)) / (p.length(n, start) * p.height)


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

    @property
    def n_sheets(self) -> int:
        return len(self.sheets)

    @property
    def part_area(self) -> float:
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
            "algorithm": self.algorithm,
        }

    def to_json(self) -> dict:
        d = self.summary()
        d["layout"] = [{
            "sheet": s.name, "index": s.index, "width": s.width, "height": s.height,
            "strips": [{"index": st.index, "class": st.class_id, "mirrored": st.mirrored,
                        "side": SIDE_NAMES[st.side], "first": "standing" if st.start == 0 else "hanging",
                        "count": st.count, "length": st.length, "depth": st.depth,
                        "rect": [st.x, st.y, st.width, st.height], "rotated": st.rotated,
                        "parts": [self.parts[i].label for i in st.parts]}
                       for st in (self.strips[k] for k in s.strips)],
            "parts": [{"label": p.label, "face": p.face, "class": p.class_id, "mirrored": p.mirrored,
                       "strip": p.strip, "outline": p.outline.tolist()}
                      for p in (self.parts[k] for k in s.parts)],
        } for s in self.sheets]
        return _plain(d)


# ------------------------------------------------------------------------------------------ packing

@dataclass
class _Group:
    class_id: int
    mirrored: bool
    tri: np.ndarray              # outline as cut (mirror image for mirrored parts)
    labels: List[PanelLabel]


@dataclass
class _StripPlan:
    group: int
    side: int
    start: int
    count: int
    length: float
    depth: float
    first: int                   # index of its first label in the group


class _Grid:
    """Integer grid the packers work on: sizes are rounded up, sheets down, so no overlap can come from
    rounding."""

    def __init__(self, usable: Tuple[float, float], gap: float):
        self.gap = gap
        # a power of ten, so sizes typed as decimals (3210 x 6000, 2.44 x 1.22) fall on the grid exactly
        self.q = 10.0 ** (math.floor(math.log10(max(usable) + gap)) - 6)
        # a millionth of a grid step forgives floating-point noise (exact fits stay fits)
        self.bin = (int(math.floor((usable[0] + gap) / self.q + 1e-6)),
                    int(math.floor((usable[1] + gap) / self.q + 1e-6)))

    def size(self, length: float, depth: float) -> Tuple[int, int]:
        return (int(math.ceil((length + self.gap) / self.q - 1e-6)),
                int(math.ceil((depth + self.gap) / self.q - 1e-6)))

    def fits(self, length: float, depth: float, along_long: Optional[bool] = None) -> bool:
        w, h = self.size(length, depth)
        bw, bh = self.bin
        normal = w <= bw and h <= bh
        turned = h <= bw and w <= bh
        if along_long is None:
            return normal or turned
        long_is_x = bw >= bh
        return (normal if along_long == long_is_x else turned)


def _max_per_strip(pat: StripPattern, start: int, grid: _Grid, along_long: bool, limit: int) -> int:
    if not grid.fits(pat.length(1, start), pat.height, along_long):
        return 0
    lo, hi = 1, max(1, limit)
    if grid.fits(pat.length(hi, start), pat.height, along_long):
        return hi
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if grid.fits(pat.length(mid, start), pat.height, along_long):
            lo = mid
        else:
            hi = mid
    return lo


def _plan_group(gi: int, g: _Group, grid: _Grid, kerf: float, prefer_long: bool,
                stacked: bool) -> List[_StripPlan]:
    """The strips of one group: the side and start that waste least.  Waste is the strips' area, or
    with ``stacked`` the area they take when strips of the group are stacked across the sheet (a strip
    two thirds of the sheet deep wastes the last third, a strip that stops short of the sheet's end
    wastes the rest of its length)."""
    n = len(g.labels)
    gap = grid.gap
    best = None
    for along_long in ((True, False) if prefer_long else (False, True)):
        bw, bh = grid.bin
        cross = (min(bw, bh) if along_long else max(bw, bh)) * grid.q
        run = (max(bw, bh) if along_long else min(bw, bh)) * grid.q
        for side in range(3):
            pat = StripPattern.make(g.tri, side, kerf)
            across = pat.height + gap
            if stacked and across <= cross:
                across = cross / math.floor(cross / across)
            for start in (0, 1):
                k = _max_per_strip(pat, start, grid, along_long, n)
                if k == 0:
                    continue
                full, rest = divmod(n, k)
                sizes = [k] * full + ([rest] if rest else [])
                plans, cost, first = [], 0.0, 0
                for c in sizes:
                    # each strip picks its own best start (a short last strip may prefer the other)
                    st = min((0, 1), key=lambda s: pat.length(c, s))
                    if not grid.fits(pat.length(c, st), pat.height, along_long):
                        st = start
                    ln = pat.length(c, st)
                    plans.append(_StripPlan(gi, side, st, c, ln, pat.height, first))
                    # stacked: a full strip uses the whole run of the sheet (what is left past its
                    # end is rarely long enough for another strip)
                    used = run if (stacked and c == k and full > 1) else ln + gap
                    cost += used * across
                    first += c
                key = (round(cost / (grid.q * grid.q), 3), len(plans), side, start)
                if best is None or key < best[0]:
                    best = (key, plans)
        if best is not None:
            return best[1]
    return []


def _too_big_message(g: _Group, sheet, margin: float) -> str:
    e = np.linalg.norm(g.tri[[1, 2, 0]] - g.tri, axis=1)
    hs = [StripPattern.make(g.tri, s).height for s in range(3)]
    return (f"panel type C{g.class_id:02d} (sides {e[0]:.6g}, {e[1]:.6g}, {e[2]:.6g}; heights "
            f"{', '.join(f'{h:.6g}' for h in hs)}) does not fit on a {sheet[0]:g} x {sheet[1]:g} sheet "
            f"with margin {margin:g}: the usable area is {sheet[0] - 2 * margin:g} x "
            f"{sheet[1] - 2 * margin:g}")


# (pack algorithm, sort) pairs tried: a spread of rectpack's guillotine heuristics.  Big jobs try
# fewer (rectpack's cost grows with strips x open sheets).
_PACK_TRIES = (("GuillotineBssfSas", "SORT_AREA"), ("GuillotineBafMinas", "SORT_AREA"),
               ("GuillotineBssfLas", "SORT_AREA"), ("GuillotineBafSas", "SORT_LSIDE"),
               ("GuillotineBlsfSas", "SORT_PERI"), ("GuillotineBssfMaxas", "SORT_LSIDE"),
               ("GuillotineBssfLas", "SORT_SSIDE"), ("GuillotineBafMinas", "SORT_LSIDE"))


def _pack_tries(n_strips: int):
    if n_strips > 400:
        return _PACK_TRIES[:2]
    if n_strips > 120:
        return _PACK_TRIES[:4]
    return _PACK_TRIES


def _pack(sizes: Sequence[Tuple[int, int]], grid: _Grid, algo: str, sort: str):
    import rectpack
    # best-fit over all open sheets is quadratic in strips x sheets: big jobs fill one sheet at a time
    bin_algo = rectpack.PackingBin.BFF if len(sizes) <= 300 else rectpack.PackingBin.BNF
    packer = rectpack.newPacker(mode=rectpack.PackingMode.Offline, bin_algo=bin_algo,
                                pack_algo=getattr(rectpack, algo), sort_algo=getattr(rectpack, sort),
                                rotation=True)
    for rid, (w, h) in enumerate(sizes):
        packer.add_rect(w, h, rid)
    # merge=False keeps the free space a guillotine subdivision, so every sheet can be cut edge to edge
    packer.add_bin(grid.bin[0], grid.bin[1], count=float("inf"), merge=False)
    packer.pack()
    placed = packer.rect_list()
    if len(placed) != len(sizes):
        return None
    return placed


def _shelf_pack(groups: List[_Group], sides: Sequence[int], grid: _Grid, kerf: float, long_x: bool):
    """Two-stage guillotine packing with strips sized on the fly, one sheet at a time.

    A sheet is cut into shelves running its full length (along x if ``long_x``).  Each shelf is opened
    by the deepest group left that still fits across the sheet, standing on its side ``sides[g]``
    (when none does, by whichever group and side puts most panel area into a shelf that fits), and is
    filled to its end with strips, of any group and side no deeper than the shelf, each time the one
    that puts most panel area into the room left.  Returns (plans, sizes, placed) or None."""
    bw, bh = grid.bin
    cap_u, cap_v = (bw, bh) if long_x else (bh, bw)
    ng = len(groups)
    pats = [[StripPattern.make(g.tri, side, kerf) for side in range(3)] for g in groups]
    dep = [[grid.size(0.0, p.height)[1] for p in row] for row in pats]
    areas = [abs(signed_area(g.tri)) for g in groups]
    rem = [len(g.labels) for g in groups]
    nxt = [0] * ng

    # integer widths of the strips of 1..n copies, per group, side and start (non-decreasing in n)
    q, gap = grid.q, grid.gap
    widths = [[[np.ceil((p.lengths(rem[gi], st) + gap) / q - 1e-6).astype(np.int64) for st in (0, 1)]
               for p in pats[gi]] for gi in range(ng)]

    def longest(gi, side, room):
        """(n, start, width) of the longest strip of group gi on ``side`` within ``room``, or None."""
        best = None
        for st in (0, 1):
            w = widths[gi][side][st]
            n = int(np.searchsorted(w[:rem[gi]], room, side="right"))
            if n == 0:
                continue
            cand = (n, -int(w[n - 1]), -st)
            if best is None or cand > best:
                best = cand
        return None if best is None else (best[0], -best[2], -best[1])

    def most_area(room_u, max_depth):
        best, best_area = None, 0.0
        for gi in range(ng):
            if not rem[gi]:
                continue
            for side in range(3):
                if dep[gi][side] > max_depth:
                    continue
                fit = longest(gi, side, room_u)
                if fit is not None and fit[0] * areas[gi] > best_area:
                    best, best_area = (gi, side) + fit, fit[0] * areas[gi]
        return best

    plans: List[_StripPlan] = []
    sizes: List[Tuple[int, int]] = []
    placed = []
    b = -1
    while any(rem):
        b += 1
        v = 0
        while any(rem):
            room_v = cap_v - v
            openers = [gi for gi in range(ng) if rem[gi] and dep[gi][sides[gi]] <= room_v]
            pick = None
            if openers:
                g0 = max(openers, key=lambda gi: (dep[gi][sides[gi]], -gi))
                fit = longest(g0, sides[g0], cap_u)
                if fit is not None:
                    pick = (g0, sides[g0]) + fit
            if pick is None:
                pick = most_area(cap_u, room_v)
            if pick is None:
                break
            d, u = dep[pick[0]][pick[1]], 0
            while pick is not None:
                gi, side, n, st, w = pick
                pat = pats[gi][side]
                plans.append(_StripPlan(gi, side, st, n, pat.length(n, st), pat.height, nxt[gi]))
                sizes.append(grid.size(plans[-1].length, plans[-1].depth))
                nxt[gi] += n
                rem[gi] -= n
                sw, sh = sizes[-1]
                placed.append((b, u, v, sw, sh, len(plans) - 1) if long_x else (b, v, u, sh, sw, len(plans) - 1))
                u += w
                pick = most_area(cap_u - u, d)
            v += d
        if v == 0:
            return None                    # nothing fits on an empty sheet
    return plans, sizes, placed


def _score(plans, sizes, placed):
    """Smaller is better: sheets used, then how much of the last sheet the strips take (a bigger
    offcut left), then the strips' total area."""
    nb = 1 + max(r[0] for r in placed)
    last = sum(r[3] * r[4] for r in placed if r[0] == nb - 1)
    total = sum(w * h for w, h in sizes)
    return (nb, last, total)


def _improve_sides(groups, grid, kerf, start):
    """Local search over the side each group stands on (shelf packing): try the other sides of the
    groups with most panel area first, keep a change when the score improves.  The number of tries
    shrinks with the size of the job."""
    key, sides, long_x, got = start
    n_strips = max(len(got[0]), 1)
    budget = int(max(6, min(60, 250000 // (max(len(groups), 1) * n_strips))))
    order = sorted(range(len(groups)), key=lambda gi: -len(groups[gi].labels) * abs(signed_area(groups[gi].tri)))
    improved = True
    while improved and budget > 0:
        improved = False
        for gi in order:
            for side in range(3):
                if side == sides[gi] or budget <= 0:
                    continue
                budget -= 1
                trial = list(sides)
                trial[gi] = side
                res = _shelf_pack(groups, trial, grid, kerf, long_x)
                if res is None:
                    continue
                k = _score(*res)
                if k < key:
                    key, sides, got, improved = k, trial, res, True
    return key, sides, long_x, got


def nest(result, sheet=DEFAULT_SHEET, kerf: float = 0.0, margin: float = 0.0, spacing: float = 0.0,
         units: str = "mm", one_sided: bool = True, labels: Optional[List[PanelLabel]] = None,
         method: str = "best") -> Layout:
    """Lay every panel of ``result`` out on sheets.

    ``method``: ``"shelves"`` (two-stage guillotine: full-length shelves filled with strips sized to
    the room left), ``"rectpack"`` (strips of fixed size stacked by rectpack's guillotine packers) or
    ``"best"`` (both; the layout with fewest sheets wins, then the one leaving most of the last sheet
    free, then the one with least strip area).

    ``one_sided`` (default): a mirrored panel is cut as the mirror image of its class outline (a
    different part: coated glass, painted sheet).  With ``one_sided=False`` every panel of a class is
    cut from the class outline and the mirrored ones are turned over when installed.
    """
    if method not in ("best", "shelves", "rectpack"):
        raise NestingError(f"unknown nesting method {method!r}: use best, shelves or rectpack")
    if getattr(result, "sides", None) is not None:   # planar polygon panels (polygons=True)
        from .polygons import nest_polygons
        return nest_polygons(result, sheet=sheet, kerf=kerf, margin=margin, spacing=spacing,
                             units=units, one_sided=one_sided)
    sheet = parse_sheet(sheet)
    kerf = _check_length("kerf", kerf)
    margin = _check_length("margin", margin)
    spacing = _check_length("spacing", spacing)
    usable = (sheet[0] - 2 * margin, sheet[1] - 2 * margin)
    if usable[0] <= 0 or usable[1] <= 0:
        raise NestingError(f"margin {margin:g} leaves no usable area on a {sheet[0]:g} x {sheet[1]:g} sheet")
    gap = max(spacing, kerf)
    grid = _Grid(usable, gap)
    if labels is None:
        labels = panel_labels(result)

    groups: List[_Group] = []
    by_key = {}
    for lab in labels:
        mir = bool(lab.mirrored) and one_sided
        key = (lab.class_id, mir)
        if key not in by_key:
            tri = np.asarray(result.classes[lab.class_id].outline, float).reshape(3, 2)
            if signed_area(tri) < 0:
                tri = tri * [1.0, -1.0]
            if mir:
                tri = tri * [1.0, -1.0]
            if abs(signed_area(tri)) <= 1e-15 * max(1.0, float(np.abs(tri).max()) ** 2):
                raise NestingError(f"panel type C{lab.class_id:02d} is degenerate (zero area)")
            by_key[key] = len(groups)
            groups.append(_Group(lab.class_id, mir, tri, []))
        groups[by_key[key]].labels.append(lab)
    groups.sort(key=lambda g: (g.class_id, g.mirrored))
    for g in groups:
        g.labels.sort(key=lambda lab: lab.instance)
        pats = [StripPattern.make(g.tri, side, kerf) for side in range(3)]
        if not any(grid.fits(p.length(1, st), p.height) for p in pats for st in (0, 1)):
            raise NestingError(_too_big_message(g, sheet, margin))

    if not groups:
        return _build_layout(result, groups, [], [], [], grid, sheet, kerf, margin, spacing, units,
                             one_sided, "")
    best = None
    tried = {}                                   # signature -> None, in the order tried
    for prefer_long, stacked in ((True, True), (True, False), (False, True), (False, False)):
        plans: List[_StripPlan] = []
        for gi, g in enumerate(groups):
            p = _plan_group(gi, g, grid, kerf, prefer_long, stacked)
            if not p:
                raise NestingError(_too_big_message(g, sheet, margin))
            plans.extend(p)
        sizes = [grid.size(p.length, p.depth) for p in plans]
        signature = tuple((p.group, p.side, p.start, p.count) for p in plans)
        if signature in tried:
            continue
        tried[signature] = None
        # no packing can use fewer sheets than the strips' area needs: skip plans that cannot win
        bound = math.ceil(sum(w * h for w, h in sizes) / (grid.bin[0] * grid.bin[1]))
        if best is not None and bound > best[0][0]:
            continue
        for algo, sort in (_pack_tries(len(plans)) if method != "shelves" else ()):
            placed = _pack(sizes, grid, algo, sort)
            if placed is None:
                continue
            key = _score(plans, sizes, placed)
            if best is None or key < best[0]:
                best = (key, plans, sizes, placed, f"{algo}/{sort}/{'long' if prefer_long else 'short'}"
                                                    f"/{'stacked' if stacked else 'area'}")
    # two-stage shelves with strips sized to the room left, on the sides the plans above chose
    side_sets = []
    for sig in tried:
        sides = [None] * len(groups)
        for gi, side, _, _ in sig:
            sides[gi] = side
        if None not in sides and sides not in side_sets:
            side_sets.append(sides)
    if method != "rectpack":
        shelf_best = None
        for sides in side_sets:
            for long_x in (grid.bin[0] >= grid.bin[1], grid.bin[0] < grid.bin[1]):
                got = _shelf_pack(groups, sides, grid, kerf, long_x)
                if got is not None:
                    key = _score(*got)
                    if shelf_best is None or key < shelf_best[0]:
                        shelf_best = (key, list(sides), long_x, got)
        if shelf_best is not None:
            shelf_best = _improve_sides(groups, grid, kerf, shelf_best)
            key, sides, long_x, (plans, sizes, placed) = shelf_best
            if best is None or key < best[0]:
                best = (key, plans, sizes, placed, f"shelves/{'x' if long_x else 'y'}")
    if best is None:
        raise NestingError("the strips could not be packed on the sheets")
    _, plans, sizes, placed, algo_name = best
    return _build_layout(result, groups, plans, sizes, placed, grid, sheet, kerf, margin,
                         spacing, units, one_sided, algo_name)


def _build_layout(result, groups, plans, sizes, placed, grid, sheet, kerf, margin, spacing, units,
                  one_sided, algo_name) -> Layout:
    n_sheets = (1 + max(r[0] for r in placed)) if placed else 0
    sheets = [SheetLayout(i, sheet[0], sheet[1]) for i in range(n_sheets)]
    # order strips by sheet, then bottom-to-top, left-to-right, so names read naturally
    order = sorted(placed, key=lambda r: (r[0], r[2], r[1]))
    strips: List[PlacedStrip] = []
    parts: List[PlacedPart] = []
    q = grid.q
    for b, xi, yi, wi, hi, rid in order:
        plan = plans[rid]
        g = groups[plan.group]
        w0, h0 = sizes[rid]
        rotated = not (wi == w0 and hi == h0)
        X, Y = margin + xi * q, margin + yi * q
        pat = StripPattern.make(g.tri, plan.side, kerf)
        local = pat.parts(plan.count, plan.start)            # (n,3,2) in [0,length] x [0,depth]
        if rotated:
            sx = X + plan.depth - local[:, :, 1]
            sy = Y + local[:, :, 0]
            width, height = plan.depth, plan.length
        else:
            sx = X + local[:, :, 0]
            sy = Y + local[:, :, 1]
            width, height = plan.length, plan.depth
        st = PlacedStrip(index=len(strips), sheet=b, class_id=g.class_id, mirrored=g.mirrored,
                         side=plan.side, start=plan.start, count=plan.count, length=plan.length,
                         depth=plan.depth, x=X, y=Y, width=width, height=height, rotated=rotated)
        for k in range(plan.count):
            lab = g.labels[plan.first + k]
            part = PlacedPart(face=lab.face, class_id=lab.class_id, label=lab.text,
                              mirrored=bool(lab.mirrored), sheet=b, strip=st.index,
                              outline=np.stack([sx[k], sy[k]], axis=1))
            st.parts.append(len(parts))
            sheets[b].parts.append(len(parts))
            sheets[b].part_area += part.area
            parts.append(part)
        sheets[b].strips.append(st.index)
        strips.append(st)

    # each sheet's area shared among the classes in proportion to their strips' area on it
    sheet_area = sheet[0] * sheet[1]
    strip_on_sheet = [sum(strips[k].length * strips[k].depth for k in sh.strips) for sh in sheets]
    classes = []
    for c in sorted({g.class_id for g in groups}):
        cs = [s for s in strips if s.class_id == c]
        cp = [parts[i] for s in cs for i in s.parts]
        strip_area = sum(s.length * s.depth for s in cs)
        part_area = sum(p.area for p in cp)
        share = sum(sheet_area * s.length * s.depth / strip_on_sheet[s.sheet] for s in cs)
        classes.append({"id": c, "quantity": len(cp), "mirrored": sum(p.mirrored for p in cp),
                        "strips": len(cs), "sheets": sorted({s.sheet for s in cs}),
                        "strip_area": strip_area, "part_area": part_area,
                        "yield": part_area / strip_area if strip_area else 0.0,
                        "sheet_area": share, "sheet_yield": part_area / share if share else 0.0})
    return Layout(sheet=sheet, kerf=kerf, margin=margin, spacing=spacing, units=units, one_sided=one_sided,
                  sheets=sheets, strips=strips, parts=parts, classes=classes, algorithm=algo_name)


# ------------------------------------------------------------------------------ geometry for others

def nesting_polylines(layout: Layout, gap: Optional[float] = None, parts: bool = True) -> List[np.ndarray]:
    """Closed 3D polylines of the layout laid out in the XY plane: for each sheet its border, then (with
    ``parts``) its parts (rows A, B, C, A).  Sheets are placed side by side along x, ``gap`` apart
    (default: a tenth of the sheet width).  Each polyline is a (k, 3) array whose last point equals its
    first: 5 points for a sheet border, 4 for a part."""
    out: List[np.ndarray] = []
    for s, off in zip(layout.sheets, sheet_offsets(layout, gap)):
        border = np.array([[0, 0], [s.width, 0], [s.width, s.height], [0, s.height], [0, 0]], float)
        out.append(_lift(border, off))
        for i in (s.parts if parts else ()):
            o = layout.parts[i].outline
            out.append(_lift(np.vstack([o, o[:1]]), off))
    return out


def nesting_labels(layout: Layout, gap: Optional[float] = None) -> List[Tuple[str, np.ndarray]]:
    """(text, point (3,)) for each part label and each sheet name, placed as :func:`nesting_polylines`."""
    from .labels import text_layout
    out = []
    for s, off in zip(layout.sheets, sheet_offsets(layout, gap)):
        out.append((s.name, np.array([off, -0.02 * s.height, 0.0])))
        for i in s.parts:
            p = layout.parts[i]
            t = text_layout(p.outline, p.label)
            out.append((p.label, np.array([t["center"][0] + off, t["center"][1], 0.0])))
    return out


def sheet_offsets(layout: Layout, gap: Optional[float] = None) -> List[float]:
    g = 0.1 * layout.sheet[0] if gap is None else float(gap)
    return [i * (layout.sheet[0] + g) for i in range(layout.n_sheets)]


def _lift(pts2: np.ndarray, dx: float) -> np.ndarray:
    p = np.zeros((len(pts2), 3))
    p[:, 0] = pts2[:, 0] + dx
    p[:, 1] = pts2[:, 1]
    return p


def iter_parts(layout: Layout, sheet: int) -> Iterable[PlacedPart]:
    return (layout.parts[i] for i in layout.sheets[sheet].parts)
