"""Exact nearest-class search by branch and bound (the assignment step of eq. 2, and certification).

The brute-force assignment compares every face with every class over every vertex correspondence
(faces x classes x 6).  Two facts about triangles make almost all of that unnecessary (engineering
notes, "Round 2 facts"; both tight, both checked in ``tests/test_core_assign.py``):

    |sort(e_A) - sort(e_B)|_2^2  <=  3 D(A, B)          (e: the three side lengths)
    |sort(e_A) - sort(e_B)|_inf  <=  2 gap(A, B)        (gap: max vertex distance of any placement)

So with a k-d tree over the classes' sorted side lengths, a face only needs the exact D against the
classes inside the ball of radius sqrt(3 D_up) around its own sorted side lengths, where D_up is
any upper bound of its best D (its current class, or the class nearest in side-length space).
There is usually one such class.  The answer is exactly the brute-force one: every D is computed
by the same pair kernel, and ties go to the lowest class index, as ``np.argmin`` does.

Few classes (``BRUTE_MAX_CLASSES`` or fewer): the dense faces x classes matrix of
``congruence.distance_to_classes`` (BLAS), cheaper then than building and querying a tree; it
agrees with the pair kernel to rounding.

With numba (``kernels.AVAILABLE``) the same searches run compiled, one face at a time, over the
classes sorted by their largest side (``kernels.nearest_k``, ``smallest_gap_k``,
``second_nearest_k``): no tree, no temporary arrays; the numpy forms here stay as the fallback
and as the reference the tests compare them with.
"""
from __future__ import annotations

from typing import Optional

import numpy as np
from scipy.spatial import cKDTree

from . import kernels as _K
from .congruence import PERMS, distance_to_classes, place

#: up to this many classes every pair is evaluated (the tree costs more than it saves)
BRUTE_MAX_CLASSES = 6
#: relative slack on the search radii (rounding of the sorted side lengths and of D)
_SLACK = 1e-9
#: D and the gap of near-congruent pairs lose digits to cancellation: radii are widened by
#: sqrt(_ROUND |sides|^2), about 1e-6 of the triangle's size
_ROUND = 1e-12


def side_lengths(z: np.ndarray) -> np.ndarray:
    """(m, 3) sorted side lengths of (m, 3) complex triangles."""
    return np.sort(np.abs(z[:, [1, 2, 0]] - z), axis=1)


# flat indices l * 3 + perm[l] of the products a_l b_perm(l), per correspondence and position
_GATHER = (np.arange(3)[None, :] * 3 + PERMS).T.copy()       # (3, 6)


def _products(a: np.ndarray, b: np.ndarray):
    """Real and imaginary parts of a_l conj(b_j) and a_l b_j, (p, 9) each, index l * 3 + j."""
    ar, ai, br, bi = a.real, a.imag, b.real, b.imag
    rr = (ar[:, :, None] * br[:, None, :]).reshape(-1, 9)
    ii = (ai[:, :, None] * bi[:, None, :]).reshape(-1, 9)
    ir = (ai[:, :, None] * br[:, None, :]).reshape(-1, 9)
    ri = (ar[:, :, None] * bi[:, None, :]).reshape(-1, 9)
    return rr, ii, ir, ri


def _c(z: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(z, dtype=np.complex128)


def pair_distance_np(a: np.ndarray, b: np.ndarray, oriented: bool):
    """The numpy form of ``pair_distance`` (explicit sums of the nine vertex products: no
    reductions over short axes)."""
    nperm = 3 if oriented else 6
    rr, ii, ir, ri = _products(a, b)
    g0, g1, g2 = _GATHER[0, :nperm], _GATHER[1, :nperm], _GATHER[2, :nperm]
    x = rr + ii          # Re a conj(b)
    y = ir - ri          # Im a conj(b)
    sx = x[:, g0] + x[:, g1] + x[:, g2]
    sy = y[:, g0] + y[:, g1] + y[:, g2]
    rot = sx * sx + sy * sy                                   # (p, nperm)
    if oriented:
        idx = np.argmax(rot, axis=1)
        val = np.take_along_axis(rot, idx[:, None], 1)[:, 0]
        code = 2 * idx
    else:
        x = rr - ii      # Re a b
        y = ir + ri      # Im a b
        fx = x[:, g0] + x[:, g1] + x[:, g2]
        fy = y[:, g0] + y[:, g1] + y[:, g2]
        ref = fx * fx + fy * fy
        both = np.empty((len(a), 2 * nperm))
        both[:, 0::2] = rot
        both[:, 1::2] = ref
        idx = np.argmax(both, axis=1)
        val = np.take_along_axis(both, idx[:, None], 1)[:, 0]
        code = idx
    a2 = (a.real ** 2 + a.imag ** 2)
    b2 = (b.real ** 2 + b.imag ** 2)
    base = a2[:, 0] + a2[:, 1] + a2[:, 2] + b2[:, 0] + b2[:, 1] + b2[:, 2]
    return np.maximum(base - 2 * np.sqrt(val), 0.0), code.astype(np.int64)


@_K.compiled_or(pair_distance_np)
def pair_distance(a: np.ndarray, b: np.ndarray, oriented: bool):
    """D and best correspondence code of face a_i against class b_i, for paired rows.

    a, b : (p, 3) complex centred.  Returns D (p,) float and code (p,) int64 (see congruence).
    This is the one kernel every D of the assignment is computed with: compiled
    (``kernels.pair_distance_k``), or ``pair_distance_np`` (``kernels.compiled_or``).
    """
    return _K.pair_distance_k(_c(a), _c(b), bool(oriented))


def pair_gap_np(a: np.ndarray, b: np.ndarray, oriented: bool):
    """The numpy form of ``pair_gap`` (vectorized over pairs and correspondences; the chosen
    placement's distances are measured directly)."""
    nperm = 3 if oriented else 6
    rr, ii, ir, ri = _products(a, b)
    a2 = a.real ** 2 + a.imag ** 2                              # (p, 3)
    b2 = b.real ** 2 + b.imag ** 2
    g = _GATHER[:, :nperm]                                       # (3, nperm)
    perms = PERMS[:nperm]                                        # (nperm, 3)
    b2p = b2[:, perms]                                           # (p, nperm, 3): |b_perm(l)|^2
    out = []
    for x, y in ((rr + ii, ir - ri), (rr - ii, ir + ri)) if not oriented else ((rr + ii, ir - ri),):
        xs = x[:, g]                                             # (p, 3, nperm)
        ys = y[:, g]
        sx, sy = xs.sum(1), ys.sum(1)                            # (p, nperm)
        ns = np.sqrt(sx * sx + sy * sy)
        zero = ns <= 0
        inv = 1.0 / np.where(zero, 1.0, ns)
        cx = np.where(zero, 1.0, sx * inv)
        cy = np.where(zero, 0.0, sy * inv)
        dot = cx[:, None, :] * xs + cy[:, None, :] * ys          # (p, 3, nperm): Re conj(a_l) q_l
        d2 = a2[:, :, None] + np.swapaxes(b2p, 1, 2) - 2 * dot   # (p, 3, nperm)
        out.append(np.maximum(d2, 0.0))
    if oriented:
        d2 = out[0]
        codes = 2 * np.arange(nperm)
    else:
        d2 = np.empty(out[0].shape[:2] + (2 * nperm,))
        d2[:, :, 0::2] = out[0]
        d2[:, :, 1::2] = out[1]
        codes = np.arange(2 * nperm)
    gmax = d2.max(axis=1)                                        # (p, ncodes) squared gaps
    pick = codes[np.argmin(gmax, axis=1)].astype(np.int64)
    # the expanded squares above lose digits near 0 (cancellation): the chosen placement's
    # distances are measured directly
    dist = np.abs(place(a, b, pick) - a)
    return dist.max(1), (dist * dist).sum(1), pick


@_K.compiled_or(pair_gap_np)
def pair_gap(a: np.ndarray, b: np.ndarray, oriented: bool):
    """Panel gap of face a_i with class b_i, for paired rows: over the allowed correspondences,
    the least-squares rigid placement with the smallest max vertex distance (ties: the lower
    correspondence code, as ``congruence.best_placement``).

    Returns gap (p,), the sum of squared vertex distances of that placement (p,) and its code (p,).
    Compiled (``kernels.pair_gap_k``), or ``pair_gap_np`` (``kernels.compiled_or``).
    """
    return _K.pair_gap_k(_c(a), _c(b), bool(oriented))


_pair_gap = pair_gap


def _first_per_row(rows: np.ndarray, *keys: np.ndarray) -> np.ndarray:
    """Index (into the pair arrays) of the lexicographically smallest (keys...) pair of each row,
    the last key primary (``np.lexsort`` order).  ``rows`` must cover 0..m-1.

    Linear time: one radix sort of the rows, then per key a segmented minimum (reduceat) that
    narrows the pairs still in the running."""
    order = np.argsort(rows, kind="stable")
    r = rows[order]
    starts = np.flatnonzero(np.r_[True, r[1:] != r[:-1]])
    counts = np.diff(np.r_[starts, len(r)])
    alive = np.ones(len(r), bool)
    for key in reversed(keys):
        k = np.asarray(key)[order]
        kk = np.where(alive, k, np.inf if k.dtype.kind == "f" else np.iinfo(np.int64).max)
        mins = np.minimum.reduceat(kk, starts)
        alive &= kk == np.repeat(mins, counts)
    pos = np.flatnonzero(alive)
    first = np.r_[True, r[pos[1:]] != r[pos[:-1]]]
    return order[pos[first]]


class ClassIndex:
    """The canonical triangles of one iteration, ready for exact nearest-class queries."""

    def __init__(self, b: np.ndarray, oriented: bool, compiled: Optional[bool] = None):
        """``compiled``: use the compiled searches of ``kernels`` (default: when numba is
        there); False forces the numpy k-d tree form (the tests compare the two)."""
        self.b = np.asarray(b, complex)
        self.oriented = bool(oriented)
        self.k = len(self.b)
        self.s = side_lengths(self.b) if self.k else np.zeros((0, 3))
        use = _K.AVAILABLE if compiled is None else (bool(compiled) and _K.AVAILABLE)
        self.compiled = use and self.k > 0
        if self.compiled:
            # the compiled searches scan the classes sorted by their largest side
            self.b = _c(self.b)
            self.keys, self.order = _K.class_keys(self.b)
            self.tree = None
        else:
            self.tree = cKDTree(self.s) if self.k > BRUTE_MAX_CLASSES else None
        self.pairs_evaluated = 0  # how many exact D were computed (for the bench)

    # -- least-squares D (the assignment) -------------------------------------------------------
    def nearest(self, a: np.ndarray, hint: Optional[np.ndarray] = None):
        """Nearest class of every face by D.  Returns labels (m,), D (m,), code (m,).

        ``hint``: a guess of each face's class (e.g. its class of the previous iteration); it only
        tightens the search radius, never changes the answer."""
        a = np.asarray(a, complex)
        m = len(a)
        if m == 0 or self.k == 0:
            return np.zeros(m, np.int64), np.zeros(m), np.zeros(m, np.int64)
        if self.compiled:
            h = np.full(m, -1, np.int64) if hint is None else \
                np.ascontiguousarray(hint, dtype=np.int64)
            lab, D, code, n = _K.nearest_k(_c(a), self.b, self.keys, self.order, h,
                                           self.oriented)
            self.pairs_evaluated += int(n)
            return lab, D, code
        if self.tree is None:
            # few classes: the dense faces x classes matrix (BLAS) is cheapest
            D, code = distance_to_classes(a, self.b, self.oriented, with_code=True)
            lab = np.argmin(D, axis=1)
            r = np.arange(m)
            self.pairs_evaluated += m * self.k
            return lab.astype(np.int64), D[r, lab], code[r, lab].astype(np.int64)
        rows, cols, D, code = self._candidates_D(a, hint)
        pick = _first_per_row(rows, cols, D)
        return cols[pick].astype(np.int64), D[pick], code[pick]

    def _candidates_D(self, a, hint):
        """Every (face, class) pair that can hold each face's nearest class, with its D and code.

        A k-nearest query in side-length space gives, for each face, the class nearest there;
        its D (or the hint's, when smaller) bounds the search radius, and the query mostly holds
        every candidate at once; faces whose ball holds more than ``kq`` classes get a ball
        query.  The pairs the bound came from are always candidates (whatever the rounding) and
        their D is computed once."""
        m = len(a)
        sa = side_lengths(a)
        kq = min(4, self.k)
        dist, nn = self.tree.query(sa, k=kq)
        nn = nn.astype(np.int64)
        n0 = nn[:, 0]
        D0, c0 = pair_distance(a, self.b[n0], self.oriented)
        up = D0.copy()
        rows, cols, Ds, codes = [np.arange(m)], [n0], [D0], [c0]
        hint_col = np.full(m, -1, np.int64)
        if hint is not None:
            hint = np.asarray(hint, np.int64)
            ok = (hint >= 0) & (hint < self.k) & (hint != n0)
            if ok.any():
                hr = np.flatnonzero(ok)
                dh, ch = pair_distance(a[hr], self.b[hint[hr]], self.oriented)
                up[hr] = np.minimum(up[hr], dh)
                hint_col[hr] = hint[hr]
                rows.append(hr)
                cols.append(hint[hr])
                Ds.append(dh)
                codes.append(ch)
        r = self._radius_D(up, sa)
        inside = (dist <= r[:, None]) & (nn != hint_col[:, None])
        inside[:, 0] = False
        full = (dist[:, -1] <= r) if kq < self.k else np.zeros(m, bool)
        inside &= ~full[:, None]
        new_r = [np.nonzero(inside)[0]]
        new_c = [nn[inside]]
        if full.any():
            fi = np.flatnonzero(full)
            fr, fc = self._ball(sa[fi], r[fi], p=2.0)
            fr = fi[fr]
            keep = (fc != n0[fr]) & (fc != hint_col[fr])
            new_r.append(fr[keep])
            new_c.append(fc[keep])
        nr, nc = np.concatenate(new_r), np.concatenate(new_c)
        if len(nr):
            dn, cn = pair_distance(a[nr], self.b[nc], self.oriented)
            rows.append(nr)
            cols.append(nc)
            Ds.append(dn)
            codes.append(cn)
        self.pairs_evaluated += sum(len(x) for x in rows)
        return (np.concatenate(rows), np.concatenate(cols), np.concatenate(Ds),
                np.concatenate(codes))

    @staticmethod
    def _radius_D(up, sa):
        """sqrt(3 D_up), widened by the rounding of D near 0 (cancellation: ~1e-16 of |A|^2)."""
        return np.sqrt(3.0 * up + _ROUND * (sa * sa).sum(1)) * (1 + _SLACK)

    def _ball(self, sa, r, p):
        lists = self.tree.query_ball_point(sa, r, p=p)
        lens = np.fromiter((len(x) for x in lists), np.int64, len(lists))
        rows = np.repeat(np.arange(len(sa)), lens)
        cols = np.fromiter((j for x in lists for j in x), np.int64, int(lens.sum()))
        return rows, cols

    # -- max-gap (certification) ----------------------------------------------------------------
    def smallest_gap(self, a: np.ndarray, hint: Optional[np.ndarray] = None):
        """The class with the smallest panel gap for every face (ties: smaller D, then the lower
        class index).  Returns labels (m,), gap (m,), code (m,) of the placement."""
        a = np.asarray(a, complex)
        m = len(a)
        if m == 0 or self.k == 0:
            return np.zeros(m, np.int64), np.zeros(m), np.zeros(m, np.int64)
        if self.compiled:
            lab, _, _ = self.nearest(a, hint)
            return _K.smallest_gap_k(_c(a), self.b, self.keys, self.order, lab, self.oriented)
        if self.tree is None:
            rows = np.repeat(np.arange(m), self.k)
            cols = np.tile(np.arange(self.k), m)
        else:
            lab, _, _ = self.nearest(a, hint)
            g0, _, _ = _pair_gap(a, self.b[lab], self.oriented)
            sa = side_lengths(a)
            r = 2.0 * np.sqrt(g0 * g0 + _ROUND * (sa * sa).sum(1)) * (1 + _SLACK)
            rows, cols = self._ball(sa, r, p=np.inf)
            rows = np.concatenate([rows, np.arange(m)])   # the bound's own class, always
            cols = np.concatenate([cols, lab])
        gap, d, code = _pair_gap(a[rows], self.b[cols], self.oriented)
        self.pairs_evaluated += len(rows)
        pick = _first_per_row(rows, cols, d, gap)
        return cols[pick].astype(np.int64), gap[pick], code[pick]

    def second_nearest_D(self, a: np.ndarray, labels: np.ndarray) -> np.ndarray:
        """D of every face to its nearest class other than ``labels`` (inf with one class)."""
        a = np.asarray(a, complex)
        m = len(a)
        if self.k < 2:
            return np.full(m, np.inf)
        labels = np.asarray(labels, np.int64)
        if self.compiled:
            return _K.second_nearest_k(_c(a), self.b, self.keys, self.order,
                                       np.ascontiguousarray(labels), self.oriented)
        if self.tree is None:
            rows = np.repeat(np.arange(m), self.k)
            cols = np.tile(np.arange(self.k), m)
        else:
            sa = side_lengths(a)
            _, nn = self.tree.query(sa, k=2)
            other = np.where(nn[:, 0] == labels, nn[:, 1], nn[:, 0]).astype(np.int64)
            up, _ = pair_distance(a, self.b[other], self.oriented)
            rows, cols = self._ball(sa, self._radius_D(up, sa), p=2.0)
            rows = np.concatenate([rows, np.arange(m)])
            cols = np.concatenate([cols, other])
        keep = cols != labels[rows]
        rows, cols = rows[keep], cols[keep]
        D, _ = pair_distance(a[rows], self.b[cols], self.oriented)
        out = np.full(m, np.inf)
        np.minimum.at(out, rows, D)
        return out


def brute_nearest(a: np.ndarray, b: np.ndarray, oriented: bool):
    """Reference: every face against every class with the same pair kernel."""
    m, k = len(a), len(b)
    rows = np.repeat(np.arange(m), k)
    cols = np.tile(np.arange(k), m)
    D, code = pair_distance(a[rows], b[cols], oriented)
    D = D.reshape(m, k)
    lab = np.argmin(D, axis=1)
    return lab, D[np.arange(m), lab], code.reshape(m, k)[np.arange(m), lab]


def brute_smallest_gap(a: np.ndarray, b: np.ndarray, oriented: bool):
    """Reference for certification: every face against every class."""
    m, k = len(a), len(b)
    rows = np.repeat(np.arange(m), k)
    cols = np.tile(np.arange(k), m)
    gap, d, code = _pair_gap(a[rows], b[cols], oriented)
    pick = _first_per_row(rows, cols, d, gap)
    return cols[pick], gap[pick], code[pick]
