"""Strip nesting of congruent triangles and stacking of the strips on sheets.

Copies of one triangle laid along one of its sides, each rotated 180 degrees from its neighbour, fill a
strip of height ``2 * area / side``; every cut is a straight line from one edge of the strip to the other
and is shared by two parts (guillotine cuts: glass scoring, panel saws).  For each panel type we choose the
side and the start (first copy standing on the side or hanging from it) that waste least.

Strips are stacked on sheets so that each sheet can be cut edge to edge, two ways, keeping the layout
with fewest sheets: shelves built sheet by sheet with strips sized to the room left (the compiled packer
of :mod:`equiclass.fab.shelves`, followed by a local search over the sides each group opens a shelf
on), and, for small jobs, fixed strips packed by rectpack's guillotine packers with a few heuristics
(:func:`_pack`).  Everything around the packer works on arrays: the strips of every group, side and
start are one table (:class:`_StripTable`), and the layout's parts are made from arrays on demand
(:class:`PartList`, ``Layout.outlines``).

All lengths are model units.  ``kerf`` is the width of material a cut removes: parts that share a cut are
moved apart so that their outlines are at least ``kerf`` apart.  ``spacing`` is the clear gap between
strips (at least ``kerf``), ``margin`` the clear border of the sheet.  Part outlines are net sizes, as built.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Iterable, List, Optional, Sequence, Tuple

import numpy as np
import rectpack

from . import shelves
from .labels import LabelTable, PanelLabel, incenters, text_layout
from .layout import (
    DEFAULT_SHEET,
    SIDE_NAMES,
    Layout,
    NestingError,
    PartList,
    PlacedPart,
    PlacedStrip,
    SheetLayout,
    _check_length,
    parse_sheet,
    signed_area,
)
from .polygons import nest_polygons

__all__ = ["nest", "nest_strips", "StripPattern", "best_strip", "strip_yield", "base_frame",
           "nesting_polylines", "nesting_polyline_runs", "nesting_labels", "sheet_offsets", "iter_parts", "DEFAULT_SHEET",
           "SIDE_NAMES", "Layout", "NestingError", "PartList", "PlacedPart", "PlacedStrip", "SheetLayout",
           "parse_sheet", "signed_area"]

# ------------------------------------------------------------------------------------------ triangles

def base_frame(tri, side: int) -> np.ndarray:
    """``tri`` (3,2) moved rigidly (no reflection) so its side ``side`` (0: AB, 1: BC, 2: CA) lies on the
    x axis from (0, 0) to (L, 0) and the third corner is above it.  Rows keep the corner order A, B, C."""
    return _patterns(np.asarray(tri, float)[None])["up"][0, side % 3].copy()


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
        return cls.of(_patterns(np.asarray(tri, float)[None], kerf), 0, side % 3)

    @classmethod
    def of(cls, P: dict, g: int, side: int) -> "StripPattern":
        """The pattern of triangle ``g`` on ``side`` from a table of :func:`_patterns`."""
        return cls(up=P["up"][g, side], down=P["down"][g, side], height=float(P["height"][g, side]),
                   period=float(P["period"][g, side]), d1=float(P["d1"][g, side]),
                   ext=tuple(float(x) for x in P["ext"][g, side]))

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


# ------------------------------------------------------------------------------------------ packing

@dataclass
class _Group:
    class_id: int
    mirrored: bool
    tri: np.ndarray              # outline as cut (mirror image for mirrored parts)
    members: np.ndarray          # its faces, in instance order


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

    def sizes(self, lengths: np.ndarray) -> np.ndarray:
        """:meth:`size`'s first number for an array of lengths (int64)."""
        return np.ceil((np.asarray(lengths, float) + self.gap) / self.q - 1e-6).astype(np.int64)

    def caps(self, along_long: bool) -> Tuple[int, int]:
        """(room along the strip, room across it) of a strip laid along the sheet's long side or not."""
        bw, bh = self.bin
        return (max(bw, bh), min(bw, bh)) if along_long else (min(bw, bh), max(bw, bh))

    def fits(self, length: float, depth: float, along_long: Optional[bool] = None) -> bool:
        w, h = self.size(length, depth)
        bw, bh = self.bin
        normal = w <= bw and h <= bh
        turned = h <= bw and w <= bh
        if along_long is None:
            return normal or turned
        long_is_x = bw >= bh
        return (normal if along_long == long_is_x else turned)


def _patterns(tris, kerf: float = 0.0) -> dict:
    """:meth:`StripPattern.make` for every triangle of ``tris`` (m, 3, 2) and side at once: ``up`` and
    ``down`` (m, 3, 3, 2), ``height``, ``period``, ``d1`` (m, 3) and ``ext`` (m, 3, 4), indexed
    [triangle, side].  Raises NestingError for a degenerate triangle."""
    t = np.asarray(tris, float).reshape(-1, 3, 2)
    m = len(t)
    ar = np.arange(m)
    area2 = (t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1]) - (t[:, 2, 0] - t[:, 0, 0]) * (t[:, 1, 1] - t[:, 0, 1])
    cw = area2 < 0                  # clockwise (a mirrored part): walk each side the other way
    up = np.empty((m, 3, 3, 2))
    for side in range(3):
        i = np.where(cw, (side + 1) % 3, side)
        j = np.where(cw, side, (side + 1) % 3)
        p0, p1 = t[ar, i], t[ar, j]
        d = p1 - p0
        L = np.hypot(d[:, 0], d[:, 1])
        if m and not (L > 0).all():
            raise NestingError("degenerate triangle (zero-length side)")
        u = d / L[:, None] if m else d
        rel = t - p0[:, None, :]
        f = np.stack([rel[:, :, 0] * u[:, None, 0] + rel[:, :, 1] * u[:, None, 1],
                      rel[:, :, 1] * u[:, None, 0] - rel[:, :, 0] * u[:, None, 1]], axis=2)
        f[ar, i] = 0.0
        f[ar, j, 0] = L
        f[ar, j, 1] = 0.0
        up[:, side] = f
    ys, xs = up[..., 1], up[..., 0]
    apex = ys.argmax(axis=2)                                     # (m, 3)
    h = np.take_along_axis(ys, apex[..., None], 2)[..., 0]
    if m and not (h > 0).all():
        raise NestingError("degenerate triangle (zero area)")
    # the two base corners are the ones at y = 0: from x = 0 to x = L
    a = np.take_along_axis(xs, apex[..., None], 2)[..., 0]
    base = np.where(np.arange(3)[None, None, :] == apex[..., None], np.nan, xs)
    L = np.nanmax(base, axis=2) - np.nanmin(base, axis=2)
    down = np.stack([(L + a)[..., None] - xs, h[..., None] - ys], axis=3)   # through the right side's midpoint
    d1 = kerf * np.hypot(a - L, h) / h                  # perpendicular gap between the shared cuts = kerf
    d2 = kerf * np.hypot(a, h) / h
    ext = np.stack([xs.min(2), xs.max(2), down[..., 0].min(2), down[..., 0].max(2)], axis=2)
    return {"up": up, "down": down, "height": h, "period": L + d1 + d2, "d1": d1, "ext": ext}


def _strip_lengths(P: dict, n_max: int) -> np.ndarray:
    """(m, 3, 2, n_max): the length of the strip of n = 1 .. n_max copies, per triangle, side and start,
    as :meth:`StripPattern.lengths`."""
    ext, period, d1 = P["ext"], P["period"], P["d1"]
    out = np.zeros(ext.shape[:2] + (2, max(n_max, 0)))
    if n_max <= 0:
        return out
    for start in (0, 1):
        e = np.arange(start, start + n_max)
        odd = e % 2 == 1
        off = (e // 2)[None, None, :] * period[..., None] + np.where(odd, d1[..., None], 0.0)
        lo = np.where(odd, ext[..., 2:3], ext[..., 0:1]) + off
        hi = np.where(odd, ext[..., 3:4], ext[..., 1:2]) + off
        first = np.minimum(lo[..., 0], lo[..., 1]) if n_max > 1 else lo[..., 0]
        first = np.repeat(first[..., None], n_max, axis=2)
        first[..., 0] = lo[..., 0]
        last = hi.copy()
        last[..., 1:] = np.maximum(hi[..., 1:], hi[..., :-1])
        out[:, :, start] = last - first
    return out


class _StripTable:
    """Every strip the groups can make: per group g, side s and start t the pattern, the grid depth
    ``depth[g][s]``, and the lengths and grid widths of the strips of n = 1 .. K copies
    (``lengths[g][s][t][n - 1]``), with ``klen[g][s][t]`` of them no wider than the sheet's long side
    and no more than the group has."""

    def __init__(self, groups: List[_Group], grid: _Grid, kerf: float):
        self.kerf = kerf
        self.tris = np.stack([g.tri for g in groups]) if groups else np.zeros((0, 3, 2))
        P = self.P = _patterns(self.tris, kerf)
        counts = np.array([len(g.members) for g in groups], np.int64)
        room = max(grid.bin)
        # a strip of n copies is at least (n - 1) // 2 periods long
        reach = (room * grid.q) / P["period"].min(axis=1) if len(groups) else np.zeros(0)
        K = int(min(counts.max(), np.ceil(reach.max()) * 2 + 3)) if len(groups) else 0
        ln = _strip_lengths(P, K)
        w = grid.sizes(ln)
        n = np.arange(1, K + 1)
        ok = (w <= room) & (n[None, None, None, :] <= counts[:, None, None, None])
        self.klen_a = ok.sum(axis=3)                            # widths never shrink with n
        self.depth_a = np.ceil((P["height"] + grid.gap) / grid.q - 1e-6).astype(np.int64)
        self.lengths_a, self.widths_a = ln, w
        self.klen, self.depth = self.klen_a.tolist(), self.depth_a.tolist()
        # as lists for the planner, each (group, side) cut after the strips that fit the sheet with
        # either start (at least one): the planner reads no further, and the whole (m, 3, 2, K)
        # tables are hundreds of thousands of numbers
        keep = np.maximum(self.klen_a.max(axis=2), 1) if len(groups) else np.zeros((0, 3), np.int64)
        self.lengths = [[ln[g, s, :, :keep[g, s]].tolist() for s in range(3)] for g in range(len(groups))]
        self.widths = [[w[g, s, :, :keep[g, s]].tolist() for s in range(3)] for g in range(len(groups))]
        self.height = P["height"].tolist()
        self.counts = counts.tolist()

    def fits_somehow(self, g: int, grid: _Grid) -> bool:
        """Whether one copy fits the sheet standing on some side, either way round."""
        bw, bh = grid.bin
        for s in range(3):
            for t in (0, 1):
                w, d = self.widths[g][s][t][0], self.depth[g][s]
                if (w <= bw and d <= bh) or (d <= bw and w <= bh):
                    return True
        return False

    def shelf_tables(self, area) -> shelves.Tables:
        W, off, klen = [], [], []
        at = 0
        for g in range(len(self.counts)):
            for s in range(3):
                for t in (0, 1):
                    k = self.klen[g][s][t]
                    W.append(self.widths_a[g, s, t, :k])
                    off.append(at)
                    klen.append(k)
                    at += k
        W = np.concatenate(W) if W else np.zeros(0, np.int64)
        return shelves.Tables(W, off, klen, self.depth_a.reshape(-1), area, self.counts)


def _plan_groups(T: _StripTable, grid: _Grid):
    """For every group, per (along the sheet's long side or not) x (stacked or not), the strips that
    waste least: a list of (side, [(start, count, length, times)]), or None when no strip fits that way.

    Waste is the strips' area, or when stacked the area they take when strips of the group are
    stacked across the sheet (a strip two thirds of the sheet deep wastes the last third, a strip
    that stops short of the sheet's end wastes the rest of its length)."""
    gap, q = grid.gap, grid.q
    out = []
    for g in range(len(T.counts)):
        n = T.counts[g]
        per = {}
        for along_long in (True, False):
            cap_w, cap_h = grid.caps(along_long)
            cross, run = cap_h * q, cap_w * q
            best = {True: None, False: None}
            for side in range(3):
                if T.depth[g][side] > cap_h:
                    continue
                L0, L1 = T.lengths[g][side][0], T.lengths[g][side][1]
                Wd = T.widths[g][side]
                height = T.height[g][side]
                for start in (0, 1):
                    k = bisect.bisect_right(Wd[start], cap_w, 0, T.klen[g][side][start])
                    if k == 0:
                        continue
                    full, rest = divmod(n, k)
                    sizes = []
                    for c, times in ((k, full), (rest, 1)):
                        if c == 0 or times == 0:
                            continue
                        # each strip picks its own best start (a short last strip may prefer the other)
                        st = 0 if L0[c - 1] <= L1[c - 1] else 1
                        if Wd[st][c - 1] > cap_w:
                            st = start
                        sizes.append((st, c, (L0 if st == 0 else L1)[c - 1], times))
                    n_strips = full + (1 if rest else 0)
                    for stacked in (True, False):
                        across = height + gap
                        if stacked and across <= cross:
                            across = cross / math.floor(cross / across)
                        cost = 0.0
                        for st, c, ln, times in sizes:
                            # stacked: a full strip uses the whole run of the sheet (what is left past
                            # its end is rarely long enough for another strip)
                            used = run if (stacked and c == k and full > 1) else ln + gap
                            cost += times * (used * across)
                        key = (round(cost / (q * q), 3), n_strips, side, start)
                        if best[stacked] is None or key < best[stacked][0]:
                            best[stacked] = (key, side, sizes)
            for stacked in (True, False):
                per[along_long, stacked] = None if best[stacked] is None else best[stacked][1:]
        out.append(per)
    return out


def _plans_of(choice, T: _StripTable, prefer_long: bool, stacked: bool) -> List[_StripPlan]:
    plans: List[_StripPlan] = []
    for g, per in enumerate(choice):
        got = per[prefer_long, stacked] or per[not prefer_long, stacked]
        side, sizes = got
        first = 0
        for st, c, ln, times in sizes:
            for _ in range(times):
                plans.append(_StripPlan(g, side, st, c, ln, T.height[g][side], first))
                first += c
    return plans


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


def _score(plans, sizes, placed):
    """Smaller is better: sheets used, then how much of the last sheet the strips take (a bigger
    offcut left), then the strips' total area."""
    nb = 1 + max(r[0] for r in placed)
    last = sum(r[3] * r[4] for r in placed if r[0] == nb - 1)
    total = sum(w * h for w, h in sizes)
    return (nb, last, total)


def _caps(grid: _Grid, long_x: bool) -> Tuple[int, int]:
    bw, bh = grid.bin
    return (bw, bh) if long_x else (bh, bw)


def _improve_sides(tables: shelves.Tables, groups, grid, start):
    """Local search over the side each group stands on (shelf packing): try the other sides of the
    groups with most panel area first, keep a change when the score improves.  The number of tries
    shrinks with the size of the job (a try packs every strip again)."""
    key, sides, long_x, rows = start
    n_strips = max(len(rows), 1)
    work = max(len(groups), 1) * n_strips
    tries, room = (_SIDE_TRIES, _SIDE_WORK) if shelves.AVAILABLE else _SIDE_TRIES_PLAIN
    budget = int(max(6, min(tries, room // work)))
    order = sorted(range(len(groups)), key=lambda gi: -len(groups[gi].members) * abs(signed_area(groups[gi].tri)))
    cap_u, cap_v = _caps(grid, long_x)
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
                got = shelves.shelf_pack(tables, trial, cap_u, cap_v)
                if got is None:
                    continue
                k = shelves.score(got)
                if k < key:
                    key, sides, rows, improved = k, trial, got, True
    return key, sides, long_x, rows


#: the side search's tries: at most ``_SIDE_TRIES``, fewer when groups x strips is large (each try
#: costs about that many steps of the packer)
_SIDE_TRIES = 200
_SIDE_WORK = 2_000_000
#: the same without numba (the packer as plain Python, some 100x slower): the tries of 41ccef8
_SIDE_TRIES_PLAIN = (60, 250_000)


def _groups(result, table: LabelTable, one_sided: bool) -> List[_Group]:
    """One group per class and hand (one-sided: mirrored parts are cut as the mirror image), faces in
    instance order; raises NestingError for a degenerate class."""
    mir = table.mirrored & bool(one_sided)
    order = np.lexsort((table.instance, mir, table.classes))
    groups: List[_Group] = []
    if not len(order):
        return groups
    keys = table.classes[order] * 2 + mir[order]
    for chunk in np.split(order, np.flatnonzero(np.diff(keys)) + 1):
        c, m = int(table.classes[chunk[0]]), bool(mir[chunk[0]])
        tri = np.asarray(result.classes[c].outline, float).reshape(3, 2)
        if signed_area(tri) < 0:
            tri = tri * [1.0, -1.0]
        if m:
            tri = tri * [1.0, -1.0]
        if abs(signed_area(tri)) <= 1e-15 * max(1.0, float(np.abs(tri).max()) ** 2):
            raise NestingError(f"panel type C{c:02d} is degenerate (zero area)")
        groups.append(_Group(c, m, tri, chunk))
    return groups


def nest_strips(result, sheet=DEFAULT_SHEET, kerf: float = 0.0, margin: float = 0.0, spacing: float = 0.0,
                units: str = "mm", one_sided: bool = True, labels: Optional[List[PanelLabel]] = None,
                method: str = "best") -> Layout:
    """Strip nesting of the triangle panels of ``result`` (:func:`nest`)."""
    if method not in ("best", "shelves", "rectpack"):
        raise NestingError(f"unknown nesting method {method!r}: use best, shelves or rectpack")
    sheet = parse_sheet(sheet)
    kerf = _check_length("kerf", kerf)
    margin = _check_length("margin", margin)
    spacing = _check_length("spacing", spacing)
    usable = (sheet[0] - 2 * margin, sheet[1] - 2 * margin)
    if usable[0] <= 0 or usable[1] <= 0:
        raise NestingError(f"margin {margin:g} leaves no usable area on a {sheet[0]:g} x {sheet[1]:g} sheet")
    gap = max(spacing, kerf)
    grid = _Grid(usable, gap)
    table = LabelTable.of(result) if labels is None else LabelTable.from_labels(labels)
    groups = _groups(result, table, one_sided)
    if not groups:
        return _build_layout(groups, None, table, None, grid, sheet, kerf, margin, spacing, units,
                             one_sided, "")
    T = _StripTable(groups, grid, kerf)
    for gi, g in enumerate(groups):
        if not T.fits_somehow(gi, grid):
            raise NestingError(_too_big_message(g, sheet, margin))
    choice = _plan_groups(T, grid)
    for g, per in zip(groups, choice):
        if all(v is None for v in per.values()):
            raise NestingError(_too_big_message(g, sheet, margin))
    tried = {}                                   # the groups' strips -> (prefer_long, stacked), in order
    for prefer_long, stacked in ((True, True), (True, False), (False, True), (False, False)):
        signature = tuple(per[prefer_long, stacked] or per[not prefer_long, stacked] for per in choice)
        signature = tuple((side, tuple(sizes)) for side, sizes in signature)
        tried.setdefault(signature, (prefer_long, stacked))
    best = None
    # two-stage shelves with strips sized to the room left, on the sides the plans above chose
    if method != "rectpack":
        tables = T.shelf_tables([abs(signed_area(g.tri)) for g in groups])
        side_sets = []
        for sig in tried:
            sides = [side for side, _ in sig]
            if sides not in side_sets:
                side_sets.append(sides)
        shelf_best = None
        for sides in side_sets:
            for long_x in (grid.bin[0] >= grid.bin[1], grid.bin[0] < grid.bin[1]):
                rows = shelves.shelf_pack(tables, sides, *_caps(grid, long_x))
                if rows is not None:
                    key = shelves.score(rows)
                    if shelf_best is None or key < shelf_best[0]:
                        shelf_best = (key, list(sides), long_x, rows)
        if shelf_best is not None:
            key, sides, long_x, rows = _improve_sides(tables, groups, grid, shelf_best)
            best = (key, _strips_of_shelves(rows, T, long_x), f"shelves/{'x' if long_x else 'y'}")
    # strips of fixed size stacked by rectpack's guillotine packers, where they could use fewer sheets
    # than the shelves (no packing can use fewer sheets than the strips' area needs); in "best", only
    # small jobs (it never won on the bench's real panel sets, and its cost grows with strips x sheets)
    for signature, (prefer_long, stacked) in (tried.items() if method != "shelves" else ()):
        if method == "best" and sum(times for _, sizes in signature for _, _, _, times in sizes) > _RECTPACK_STRIPS:
            continue
        plans = _plans_of(choice, T, prefer_long, stacked)
        sizes = [grid.size(p.length, p.depth) for p in plans]
        bound = math.ceil(sum(w * h for w, h in sizes) / (grid.bin[0] * grid.bin[1]))
        if best is not None and (bound > best[0][0] or (bound == best[0][0] and method == "best")):
            continue
        for algo, sort in _pack_tries(len(plans)):
            placed = _pack(sizes, grid, algo, sort)
            if placed is None:
                continue
            key = _score(plans, sizes, placed)
            if best is None or key < best[0]:
                best = (key, _strips_of_plans(plans, sizes, placed),
                        f"{algo}/{sort}/{'long' if prefer_long else 'short'}/{'stacked' if stacked else 'area'}")
    if best is None:
        raise NestingError("the strips could not be packed on the sheets")
    _, S, algo_name = best
    return _build_layout(groups, T, table, S, grid, sheet, kerf, margin, spacing, units, one_sided, algo_name)


#: in ``method="best"``, rectpack is tried on plans of at most this many strips
_RECTPACK_STRIPS = 60


def _strips_of_shelves(rows, T: _StripTable, long_x: bool) -> dict:
    """The strips of the shelf packer's rows (:func:`equiclass.fab.shelves.shelf_pack`) as arrays, in
    the order placed: group, side, start, count, sheet, grid position (xi, yi) and whether turned."""
    g, side, st, n, b, u, v, w, d = rows.T
    xi, yi = (u, v) if long_x else (v, u)
    # the grid box (w, d) placed as (d, w) when the shelves run along y (a square box stays as it is)
    rotated = np.zeros(len(rows), bool) if long_x else (w != d)
    return {"group": g, "side": side, "start": st, "count": n, "sheet": b, "xi": xi, "yi": yi,
            "rotated": rotated}


def _strips_of_plans(plans: List[_StripPlan], sizes, placed) -> dict:
    """The same for strips of fixed size placed by rectpack ((sheet, x, y, w, h, plan) rows)."""
    rows = np.array(sorted(placed, key=lambda r: r[5]), np.int64).reshape(-1, 6)
    sz = np.array(sizes, np.int64).reshape(-1, 2)
    return {"group": np.array([p.group for p in plans], np.int64),
            "side": np.array([p.side for p in plans], np.int64),
            "start": np.array([p.start for p in plans], np.int64),
            "count": np.array([p.count for p in plans], np.int64),
            "sheet": rows[:, 0], "xi": rows[:, 1], "yi": rows[:, 2],
            "rotated": (rows[:, 3] != sz[:, 0]) | (rows[:, 4] != sz[:, 1])}


def _build_layout(groups, T, table, S, grid, sheet, kerf, margin, spacing, units, one_sided,
                  algo_name) -> Layout:
    """The layout of strips ``S`` (arrays, :func:`_strips_of_shelves`), every array at once."""
    n_strips = len(S["group"]) if S else 0
    if not n_strips:
        empty = np.zeros(0, np.int64)
        return Layout(sheet=sheet, kerf=kerf, margin=margin, spacing=spacing, units=units,
                      one_sided=one_sided, sheets=[], strips=[],
                      parts=PartList(empty, empty, empty.astype(bool), empty, empty, np.zeros((0, 3, 2)), []),
                      classes=[], algorithm=algo_name, outlines=np.zeros((0, 3, 2)), part_areas=np.zeros(0))
    # which of its group's faces each strip takes: the next ones, in the order the strips were placed
    grp, cnt = S["group"], S["count"]
    by_g = np.argsort(grp, kind="stable")
    csum = np.cumsum(cnt[by_g])
    gstart = np.searchsorted(grp[by_g], grp[by_g], side="left")
    first = np.empty(n_strips, np.int64)
    first[by_g] = csum - cnt[by_g] - np.r_[0, csum][gstart]
    # strips by sheet, then bottom-to-top, left-to-right, so names read naturally
    o = np.lexsort((S["xi"], S["yi"], S["sheet"]))
    grp, cnt, first = grp[o], cnt[o], first[o]
    side, start, b = S["side"][o], S["start"][o], S["sheet"][o]
    rot = S["rotated"][o]
    X, Y = margin + S["xi"][o] * grid.q, margin + S["yi"][o] * grid.q
    lengths_a, height_a = T.lengths_a, T.P["height"]
    length = lengths_a[grp, side, start, cnt - 1]
    depth = height_a[grp, side]
    n_sheets = int(b.max()) + 1
    # the parts: each strip's copies (StripPattern.parts for every strip at once: copy j of a
    # strip starting with element t is element e = t + j of its pattern), moved onto the sheet
    si = np.repeat(np.arange(n_strips), cnt)
    pstart = np.r_[0, np.cumsum(cnt)]
    j = np.arange(len(si)) - pstart[:-1][si]
    gs, ss = grp[si], side[si]
    e = start[si] + j
    odd = e % 2 == 1
    local = np.where(odd[:, None, None], T.P["down"][gs, ss], T.P["up"][gs, ss])
    off = (e // 2) * T.P["period"][gs, ss] + np.where(odd, T.P["d1"][gs, ss], 0.0)
    local[:, :, 0] += off[:, None]
    local[:, :, 0] -= np.minimum.reduceat(local[:, :, 0].min(axis=1), pstart[:-1])[si, None]
    # which face each copy is: the strip's group's members from the strip's first one on
    mstart = np.r_[0, np.cumsum([len(g_.members) for g_ in groups])]
    every = np.concatenate([g_.members for g_ in groups]) if groups else np.zeros(0, np.int64)
    face = every[mstart[:-1][gs] + first[si] + j]
    Xp, Yp, Dp, Rp = X[si, None], Y[si, None], depth[si, None], rot[si, None]
    outlines = np.empty_like(local)
    outlines[:, :, 0] = np.where(Rp, Xp + Dp - local[:, :, 1], Xp + local[:, :, 0])
    outlines[:, :, 1] = np.where(Rp, Yp + local[:, :, 0], Yp + local[:, :, 1])
    area_g = np.array([abs(signed_area(g.tri)) for g in groups])
    part_area = area_g[grp][si]
    sheet_p = b[si]
    cls = table.classes[face]
    mir = table.mirrored[face]
    parts = PartList(face, cls, mir, sheet_p, si, outlines, table)

    cls_s = np.array([g.class_id for g in groups], np.int64)[grp]
    mir_s = np.array([g.mirrored for g in groups], bool)[grp]
    width = np.where(rot, depth, length)
    height = np.where(rot, length, depth)
    strips = [PlacedStrip(index=k, sheet=bb, class_id=c, mirrored=m, side=s, start=t, count=n, length=ln,
                          depth=dp, x=x, y=y, width=w, height=h, rotated=r, parts=range(p0, p0 + n))
              for k, (bb, c, m, s, t, n, ln, dp, x, y, w, h, r, p0) in enumerate(zip(
                  b.tolist(), cls_s.tolist(), mir_s.tolist(), side.tolist(), start.tolist(), cnt.tolist(),
                  length.tolist(), depth.tolist(), X.tolist(), Y.tolist(), width.tolist(), height.tolist(),
                  rot.tolist(), pstart[:-1].tolist()))]
    s_start = np.searchsorted(b, np.arange(n_sheets + 1))
    p_start = pstart[s_start]
    sheet_part_area = np.bincount(sheet_p, weights=part_area, minlength=n_sheets)
    sheets = [SheetLayout(i, sheet[0], sheet[1], strips=range(int(s_start[i]), int(s_start[i + 1])),
                          parts=range(int(p_start[i]), int(p_start[i + 1])), part_area=float(sheet_part_area[i]))
              for i in range(n_sheets)]

    # each sheet's area shared among the classes in proportion to their strips' area on it
    sheet_area = sheet[0] * sheet[1]
    strip_area = length * depth
    strip_on_sheet = np.bincount(b, weights=strip_area, minlength=n_sheets)
    share = sheet_area * strip_area / strip_on_sheet[b]
    classes = []
    for c in sorted({g.class_id for g in groups}):
        ms, mp = cls_s == c, cls == c
        sa, pa, sh = float(strip_area[ms].sum()), float(part_area[mp].sum()), float(share[ms].sum())
        classes.append({"id": c, "quantity": int(mp.sum()), "mirrored": int(mir[mp].sum()),
                        "strips": int(ms.sum()), "sheets": np.unique(b[ms]).tolist(),
                        "strip_area": sa, "part_area": pa, "yield": pa / sa if sa else 0.0,
                        "sheet_area": sh, "sheet_yield": pa / sh if sh else 0.0})
    return Layout(sheet=sheet, kerf=kerf, margin=margin, spacing=spacing, units=units, one_sided=one_sided,
                  sheets=sheets, strips=strips, parts=parts, classes=classes, algorithm=algo_name,
                  outlines=outlines, part_areas=part_area)


def nest(result, sheet=DEFAULT_SHEET, kerf: float = 0.0, margin: float = 0.0, spacing: float = 0.0,
         units: str = "mm", one_sided: bool = True, labels: Optional[List[PanelLabel]] = None,
         method: str = "best") -> Layout:
    """Lay every panel of ``result`` out on sheets.

    ``method``: ``"shelves"`` (two-stage guillotine: full-length shelves filled with strips sized to
    the room left), ``"rectpack"`` (strips of fixed size stacked by rectpack's guillotine packers) or
    ``"best"`` (both; the layout with fewest sheets wins, then the one leaving most of the last sheet
    free, then the one with least strip area; rectpack is tried only where the strips' area leaves it
    room to use fewer sheets than the shelves).

    ``one_sided`` (default): a mirrored panel is cut as the mirror image of its class outline (a
    different part: coated glass, painted sheet).  With ``one_sided=False`` every panel of a class is
    cut from the class outline and the mirrored ones are turned over when installed.
    """
    if method not in ("best", "shelves", "rectpack"):
        raise NestingError(f"unknown nesting method {method!r}: use best, shelves or rectpack")
    if result.is_polygonal:                           # planar polygon panels: box nesting
        layout = nest_polygons(result, sheet=sheet, kerf=kerf, margin=margin, spacing=spacing,
                               units=units, one_sided=one_sided, labels=labels, method=method)
    else:
        layout = nest_strips(result, sheet=sheet, kerf=kerf, margin=margin, spacing=spacing, units=units,
                             one_sided=one_sided, labels=labels, method=method)
    layout.method = method
    return layout


# ------------------------------------------------------------------------------ geometry for others

def nesting_polylines(layout: Layout, gap: Optional[float] = None, parts: bool = True) -> List[np.ndarray]:
    """Closed 3D polylines of the layout laid out in the XY plane: for each sheet its border, then (with
    ``parts``) its parts (rows A, B, C, A).  Sheets are placed side by side along x, ``gap`` apart
    (default: a tenth of the sheet width).  Each polyline is a (k, 3) array whose last point equals its
    first: 5 points for a sheet border, 4 for a part."""
    return [p for run in nesting_polyline_runs(layout, gap, parts) for p in run]


def nesting_polyline_runs(layout: Layout, gap: Optional[float] = None,
                          parts: bool = True) -> List[np.ndarray]:
    """:func:`nesting_polylines` as runs of polylines of one size, in the same order: (n_i, k_i, 3)
    arrays (for a triangle layout, per sheet its border as a (1, 5, 3) array, then its parts as one
    (n, 4, 3) array), so that 50k parts are a few arrays, not 50k."""
    out: List[np.ndarray] = []
    offsets = sheet_offsets(layout, gap)
    closed = _closed_parts(layout, offsets) if parts else None
    for s, off in zip(layout.sheets, offsets):
        border = np.array([[0, 0], [s.width, 0], [s.width, s.height], [0, s.height], [0, 0]], float)
        out.append(_lift(border, off)[None])
        if closed is None or not len(s.parts):
            continue
        if isinstance(closed, np.ndarray):
            idx = s.parts
            out.append(closed[idx.start:idx.stop] if isinstance(idx, range) and idx.step == 1
                       else closed[list(idx)])
            continue
        run: list = []
        for i in s.parts:                      # polygons: consecutive parts of one size together
            if run and closed[i].shape != run[-1].shape:
                out.append(np.stack(run))
                run = []
            run.append(closed[i])
        out.append(np.stack(run))
    return out


def _closed_parts(layout: Layout, offsets: List[float]):
    """Every part's closed outline in 3D on its sheet's offset: an (n, 4, 3) array for a layout with
    ``outlines``, else a list of (k + 1, 3) arrays."""
    n = len(layout.parts)
    dx = np.zeros(n)
    for s, off in zip(layout.sheets, offsets):
        dx[list(s.parts)] = off
    O = layout.outlines
    if O is not None and len(O) == n and O.ndim == 3:
        P = np.zeros((n, O.shape[1] + 1, 3))
        P[:, :-1, :2] = O
        P[:, -1, :2] = O[:, 0]
        P[:, :, 0] += dx[:, None]
        return P
    return [_lift(np.vstack([p.outline, p.outline[:1]]), dx[i]) for i, p in enumerate(layout.parts)]


def nesting_labels(layout: Layout, gap: Optional[float] = None) -> List[Tuple[str, np.ndarray]]:
    """(text, point (3,)) for each part label and each sheet name, placed as :func:`nesting_polylines`."""
    offsets = sheet_offsets(layout, gap)
    n = len(layout.parts)
    O = layout.outlines
    if O is not None and len(O) == n and O.ndim == 3 and O.shape[1] == 3:
        centers = incenters(O)                        # where text_layout puts a triangle's label
    else:
        centers = np.array([text_layout(p.outline, p.label)["center"] for p in layout.parts]).reshape(-1, 2)
    parts = layout.parts
    texts = parts.labels() if isinstance(parts, PartList) else [p.label for p in parts]
    pts = np.zeros((n, 3))
    pts[:, :2] = centers
    out = []
    for s, off in zip(layout.sheets, offsets):
        out.append((s.name, np.array([off, -0.02 * s.height, 0.0])))
        idx = list(s.parts)
        pts[idx, 0] += off
        out.extend(zip((texts[i] for i in idx), pts[idx]))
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
