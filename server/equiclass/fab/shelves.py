"""The shelf packer's inner loop: strips sized to the room left, laid on sheets shelf by shelf.

One function, :func:`shelf_pack_core`, written so that it runs both compiled (numba, disk-cached as
the engine's kernels are) on int64 arrays and as plain Python on lists (no numba, or
``EQUICLASS_NO_COMPILE=1``): the two give the same answer (``tests/test_fab_shelves.py``).

The packer works on the integer grid of :class:`equiclass.fab.nesting._Grid`.  Its tables, per
group ``g`` (a class, mirrored or not), side ``s`` (0..2) and start ``t`` (0 standing, 1 hanging),
key ``k = (3 g + s) * 2 + t``:

  W[off[k] + n - 1]   the grid width of the strip of n copies, n = 1 .. klen[k] (non-decreasing)
  dep[3 g + s]        the grid depth of a strip standing on side s
  area[g]             the area of one part
  rem[g]              how many parts of the group are still to place
  sides[g]            the side the group stands on when it opens a shelf

A sheet (``cap_u`` along the shelves, ``cap_v`` across) is cut into shelves running its full
length.  Each shelf is opened by the deepest group left that still fits across the sheet, standing on
its ``sides[g]`` (when none does, by whichever group and side puts most panel area into a shelf that
fits), and is filled to its end with strips, of any group and side no deeper than the shelf, each
time the one that puts most panel area into the room left.  A strip takes the most copies that fit
(then the shorter, then the standing start).
"""
from __future__ import annotations

import contextlib
import time

import numpy as np

from ..core import kernels as _K

AVAILABLE = _K.AVAILABLE


def _longest(W, off, klen, g, s, room, rem_g):
    """(n, start, width) of the longest strip of group g on side s within ``room`` (n = 0: none)."""
    best_n = 0
    best_t = 0
    best_w = 0
    for t in range(2):
        k = (3 * g + s) * 2 + t
        m = klen[k]
        if rem_g < m:
            m = rem_g
        base = off[k]
        lo = 0
        hi = m
        while lo < hi:                      # how many widths are <= room
            mid = (lo + hi) // 2
            if W[base + mid] <= room:
                lo = mid + 1
            else:
                hi = mid
        if lo == 0:
            continue
        w = W[base + lo - 1]
        if lo > best_n or (lo == best_n and w < best_w):
            best_n = lo
            best_t = t
            best_w = w
    return best_n, best_t, best_w


def _most_area(W, off, klen, dep, area, dens, wmin, order, rem, room_u, max_depth):
    """(g, s, n, start, width) of the strip that puts most panel area into ``room_u`` with a depth
    of at most ``max_depth`` (g = -1: none); ties go to the lowest (g, s).  The (g, s) pairs are
    visited in ``order``, narrowest single copy (``wmin``) first, up to the first that does not fit;
    a pair whose best density ``dens`` (panel area per unit of width) times the room cannot reach
    the best area found is skipped."""
    best_g = -1
    best_s = 0
    best_n = 0
    best_t = 0
    best_w = 0
    best_area = 0.0
    for i in range(len(order)):
        gs = order[i]
        if wmin[gs] > room_u:
            break                           # no copy of this pair or the ones after it fits
        g = gs // 3
        s = gs - 3 * g
        if rem[g] == 0 or dep[gs] > max_depth:
            continue
        if best_g >= 0 and room_u * dens[gs] * (1.0 + 1e-9) < best_area:
            continue
        n, t, w = _longest(W, off, klen, g, s, room_u, rem[g])
        if n == 0:
            continue
        a = n * area[g]
        if a > best_area or (a == best_area and best_g >= 0 and gs < 3 * best_g + best_s):
            best_g = g
            best_s = s
            best_n = n
            best_t = t
            best_w = w
            best_area = a
    return best_g, best_s, best_n, best_t, best_w


def shelf_pack_core(W, off, klen, dep, area, dens, wmin, order, rem0, sides, cap_u, cap_v, out):
    """Pack every part (module docstring).  Writes one row of 9 per strip into the flat ``out``:
    group, side, start, count, sheet, u, v, width, depth (grid units, u along the shelves), and
    returns the number of strips, or -1 when nothing fits on an empty sheet."""
    ng = len(rem0)
    rem = rem0.copy()
    left = 0
    for g in range(ng):
        left += rem0[g]
    n_out = 0
    b = -1
    while left > 0:
        b += 1
        v = 0
        while left > 0:
            room_v = cap_v - v
            # the deepest group left that fits across, standing on its own side (ties: lowest g)
            g0 = -1
            d0 = -1
            for g in range(ng):
                if rem[g] > 0:
                    d = dep[3 * g + sides[g]]
                    if d <= room_v and d > d0:
                        g0 = g
                        d0 = d
            pg = -1
            ps = 0
            pn = 0
            pt = 0
            pw = 0
            if g0 >= 0:
                n, t, w = _longest(W, off, klen, g0, sides[g0], cap_u, rem[g0])
                if n > 0:
                    pg = g0
                    ps = sides[g0]
                    pn = n
                    pt = t
                    pw = w
            if pg < 0:
                pg, ps, pn, pt, pw = _most_area(W, off, klen, dep, area, dens, wmin, order, rem, cap_u, room_v)
            if pg < 0:
                break
            d = dep[3 * pg + ps]
            u = 0
            while pg >= 0:
                r = 9 * n_out
                out[r] = pg
                out[r + 1] = ps
                out[r + 2] = pt
                out[r + 3] = pn
                out[r + 4] = b
                out[r + 5] = u
                out[r + 6] = v
                out[r + 7] = pw
                out[r + 8] = dep[3 * pg + ps]
                n_out += 1
                rem[pg] -= pn
                left -= pn
                u += pw
                pg, ps, pn, pt, pw = _most_area(W, off, klen, dep, area, dens, wmin, order, rem, cap_u - u, d)
            v += d
        if v == 0:
            return -1
    return n_out


if AVAILABLE:      # compiled; the names are rebound so the compiled forms call each other
    _longest = _K.njit(_longest)
    _most_area = _K.njit(_most_area)
    shelf_pack_core = _K.njit(shelf_pack_core)


class Tables:
    """The packer's tables of a set of groups (module docstring), in the form the packer runs on,
    with each (group, side)'s best density (panel area per unit of strip width), the width of its
    single copy and the (group, side) pairs by that width."""

    def __init__(self, W, off, klen, dep, area, rem):
        W, off, klen = np.asarray(W, np.int64), np.asarray(off, np.int64), np.asarray(klen, np.int64)
        dep, area, rem = np.asarray(dep, np.int64), np.asarray(area, np.float64), np.asarray(rem, np.int64)
        # per entry: n * area / width, the best of each (group, side)
        key = np.repeat(np.arange(len(klen)), klen)
        n = np.arange(len(W)) - np.repeat(off, klen) + 1
        dens = np.zeros(len(dep))
        if len(W):
            np.maximum.at(dens, key // 2, n * area[key // 6] / W)
        big = np.iinfo(np.int64).max
        first = np.where(klen > 0, W[np.minimum(off, max(len(W) - 1, 0))] if len(W) else big, big)
        wmin = first.reshape(-1, 2).min(axis=1)
        order = np.argsort(wmin, kind="stable").astype(np.int64)
        self.arrays = (W, off, klen, dep, area, dens, wmin, order, rem)
        self.n_max = max(int(rem.sum()), 1)
        self.run = self.arrays if AVAILABLE else tuple(a.tolist() for a in self.arrays)


def shelf_pack(tables: Tables, sides, cap_u: int, cap_v: int):
    """:func:`shelf_pack_core` on ``tables`` with groups standing on ``sides``: an (n_strips, 9)
    int64 array of its rows, or None when nothing fits on an empty sheet."""
    if AVAILABLE:
        out = np.zeros(9 * tables.n_max, np.int64)
        sides = np.asarray(sides, np.int64)
    else:
        out = [0] * (9 * tables.n_max)
        sides = [int(s) for s in sides]
    n = shelf_pack_core(*tables.run, sides, int(cap_u), int(cap_v), out)
    if n < 0:
        return None
    return np.asarray(out[:9 * n], np.int64).reshape(n, 9)


def score(rows) -> tuple:
    """Smaller is better: sheets used, then the grid area the strips take on the last sheet (a
    bigger offcut left), then the strips' total grid area."""
    a = rows[:, 7] * rows[:, 8]
    nb = int(rows[:, 4].max()) + 1
    return (nb, int(a[rows[:, 4] == nb - 1].sum()), int(a.sum()))


_WARM = False   # the packer loaded (or compiled) in this process


def warm_up(notify=None) -> None:
    """Load the compiled packer from numba's disk cache, or compile it there (the first run on a
    machine: a few seconds), telling ``notify(message)`` before and after as
    :func:`equiclass.core.kernels.ensure_compiled` does for the engine's kernels.  The CLI calls
    it before a run that nests (a .3dm file, a cut list, a batch); a server's first Sheets output
    compiles it otherwise, with the one notice of ``kernels.compile_notice``."""
    global _WARM
    if not AVAILABLE or _WARM:
        return
    fresh = _K.cached(shelf_pack_core) is False
    # processes started together (a server's solvers) compile it once: the others wait, then load
    with (_K.compile_lock() if fresh else contextlib.nullcontext()):
        fresh = fresh and _K.cached(shelf_pack_core) is False
        if fresh and notify:
            _K.told()
            notify("compiling the nesting's packer (once on this machine)")
        t0 = time.perf_counter()
        # a one-group job of the types nest() passes: every function of the packer compiles
        W = np.array([1, 2, 3] * 6, np.int64)
        tables = Tables(W, np.arange(0, 18, 3), np.full(6, 3), np.ones(3, np.int64),
                        np.array([0.5]), np.array([3]))
        shelf_pack(tables, [0], 10, 10)
    _WARM = True
    if fresh and notify:
        notify(f"packer compiled in {time.perf_counter() - t0:.1f} s")
