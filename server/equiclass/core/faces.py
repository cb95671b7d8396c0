"""The face-model seam: what the engine needs to know about its faces, for triangles and for
planar polygons (quads and n-gons, the paper's future work, section 5).

The iteration (``iterate.py``), the schedule (``schedule.py``) and the Result (``pipeline.py``)
are written once, against a model; the geometry differs, the policy does not:

    model = Triangles(F, oriented)            # faces (m, 3), classes (k, 3) complex outlines
    model = Polygons(F, sides, oriented)      # faces (m, 8) padded, classes ``PolygonClasses``

A model gives, on positions X (n, 3):
  frames(X)                     the per-face frames the other calls take (``Frames``)
  assign(fr, b, hint, keep)     the nearest class of every (kept) face, exact: labels, codes
  fit(fr, labels, b, keep)      one generalized Procrustes step of every class on its members
  evaluate(X, b, custom, ...)   labels, the panel gap of every face, the frames, the codes
  targets(...)                  the placed canonical panels the global solve pulls faces to
  add_classes(...)              classes shaped like the worst faces
  used / take / outline         dropping and removing classes
  seed, kmeans, clustering_only, lower_bound, second_nearest: the clustering of section 3.1
  certify(X, b, custom)         every face against every class, from the final geometry
  outlines, result_extras       the Result's classes and the face model's own stats and fields
and the few places the policy asks the face model (``reweigh``: the min-max face weights of a
triangle, the in-plane ones of a polygon gated by its planarity; ``precheck``: whether the
polygons can be made planar within the deviation budget at all).

Class labels are flat indices into the model's classes: for polygons the classes of each number
of sides are stored together (``PolygonClasses``), the flat order by sides then position.
"""
from __future__ import annotations

import time
from typing import Callable, NamedTuple, Optional

import numpy as np
from scipy.spatial import cKDTree

from . import kernels as K
from .assign import ClassIndex, pair_gap, side_lengths
from .backend import polygons as P
from .clustering import assign as _tri_assign
from .clustering import fit_canonical as _tri_fit
from .clustering import kmeans as _tri_kmeans
from .clustering import seed_clusters, used_classes
from .congruence import distance_to_classes, face_frames, normal_form, outline_coords, place, to_3d
from .mesh import face_areas, face_normals, fan_triangles, polygon_half_edges
from .result import POLYGONS, TRIANGLES
from .solve import GlobalSolver, SolveTerms, _key, _last, adaptive_pull, placed_targets

#: min-max face weights of a triangle (``Triangles.reweigh``, ours): the tolerance is a max over
#: faces, the solve's energy a sum.  The largest weight of a face over the tolerance (1 = off;
#: the measurements behind these values are in docs/engine.md).
FOCUS_MAX = 8.0
#: reweighting starts when at most this share of the faces, and at most this many faces, are
#: over the tolerance
FOCUS_SHARE = 0.05
FOCUS_FACES = 200
#: the emphasis changes face weights, so the system is refactored at every iteration it is on
#: (a numeric LDL^T update, ~2 s at 250k vertices): only on meshes of at most this many vertices
FOCUS_MAX_VERTICES = 150_000

#: minimax face weights of a polygon (``Polygons.reweigh``, ours).  A face whose gap is past
#: MINIMAX_FROM of the tolerance gets a matching weight growing to 1 + MINIMAX_GAIN at the
#: tolerance (and on, capped at MINIMAX_CAP); weights decay by MINIMAX_DECAY per iteration when the
#: face improves.  Only the in-plane part of the face's matching is weighted (the extra weight
#: keeps the face's present non-planarity in its target): pulling single faces planar only pushes
#: the twist onto their neighbours (on a grid that is not a conjugate net the twists of the faces
#: around a vertex sum to what the surface imposes).  Faces whose own non-planarity is past
#: MINIMAX_PLANARITY_GATE of the tolerance are not weighted: their shape is not what keeps them
#: out (the planarity gate).
MINIMAX_FROM, MINIMAX_GAIN, MINIMAX_DECAY, MINIMAX_CAP = 0.6, 4.0, 0.7, 20.0
MINIMAX_PLANARITY_GATE = 0.7

#: the closeness of the planarity probe (``Polygons.precheck``): weak, so that only the deviation
#: budget holds a vertex
PROBE_CLOSENESS = 1e-3


def focus_weights(w: np.ndarray, gap: np.ndarray, eps: float) -> np.ndarray:
    """Min-max, not least squares: near the tolerance (few faces over it) the faces over it weigh
    twice as much at each iteration (up to FOCUS_MAX), the others return to 1 (Lawson-style
    reweighting)."""
    over = gap > eps
    if over.mean() > FOCUS_SHARE or over.sum() > FOCUS_FACES:
        return np.ones_like(w) if (w != 1).any() else w
    return np.where(over, np.minimum(2.0 * w, FOCUS_MAX), np.maximum(1.0, 0.5 * w))


def minimax_weights(fw: np.ndarray, gap: np.ndarray, eps: float, planar: np.ndarray) -> np.ndarray:
    """The polygon face weights of the constants above (1 <= w <= MINIMAX_CAP)."""
    w = 1.0 + MINIMAX_GAIN * np.maximum(0.0, gap / eps - MINIMAX_FROM) / (1.0 - MINIMAX_FROM)
    w = np.where(planar > MINIMAX_PLANARITY_GATE * eps, 1.0, w)
    return np.clip(np.maximum(w, MINIMAX_DECAY * fw), 1.0, MINIMAX_CAP)


class Frames(NamedTuple):
    """Per-face frames on some positions: centroids (m, 3), unit normals (m, 3) and the shape
    data of the face model (triangles: e1, e2 (m, 3) and the complex coordinates a (m, 3);
    polygons: {sides: (centroids, centred vertices, normals)} per group)."""
    centroids: np.ndarray
    normals: np.ndarray
    data: tuple


def _of_mesh(model, kind: str, V0: np.ndarray, build):
    """What ``build`` gives for the model's mesh (V0, its faces and, for polygons, their sides),
    kept for the next run on the same mesh (a warm step's set-up: ``solve._last``; read only).
    The mesh's digest (``solve._key``) is computed once per V0 of the model."""
    hit = getattr(model, "_mesh_digest", None)
    if hit is None or hit[0] is not V0:
        faces = (model.F,) if model.sides is None else (model.F, model.sides)
        hit = model._mesh_digest = (V0, _key(V0, *faces))
    return _last(kind, hit[1], build)


def _local_edge_length(V: np.ndarray, he: np.ndarray) -> np.ndarray:
    """(n,) mean length of the edges (half-edges he (h, 2)) at each vertex (inf when none)."""
    ln = np.linalg.norm(V[he[:, 0]] - V[he[:, 1]], axis=1)
    s = np.bincount(he.reshape(-1), weights=np.repeat(ln, 2), minlength=len(V))
    c = np.bincount(he.reshape(-1), minlength=len(V))
    return np.where(c > 0, s / np.maximum(c, 1), np.inf)


# ============================================================================ triangles

def least_squares_gap_np(a, bl, code, eps: float, oriented: bool) -> np.ndarray:
    """The gap of the least-squares placement of each class bl_i by correspondence code_i, an
    upper bound of the panel gap (the best correspondence for the max distance can only be
    better), made exact (over every correspondence) where it is over ``eps``."""
    gap = np.abs(place(a, bl, code) - a).max(1)
    over = np.flatnonzero(gap > eps)
    if len(over):
        gap[over] = pair_gap(a[over], bl[over], oriented)[0]
    return gap


@K.compiled_or(least_squares_gap_np)
def least_squares_gap(a, bl, code, eps: float, oriented: bool) -> np.ndarray:
    """``least_squares_gap_np`` compiled (``kernels.gap_of_code_k``)."""
    cx = np.ascontiguousarray
    return K.gap_of_code_k(cx(a), cx(bl), cx(code, dtype=np.int64), eps, bool(oriented))


class Triangles:
    """Triangles (m, 3); classes (k, 3) complex outlines (``congruence``)."""
    name = TRIANGLES
    what = "mesh"
    sides = None

    def __init__(self, F: np.ndarray, oriented: bool):
        self.F = F
        self.m = len(F)
        self.oriented = oriented
        self.min_classes = 1

    # -- set-up
    def surface(self) -> np.ndarray:
        return self.F

    def solver(self, V0: np.ndarray) -> GlobalSolver:
        return GlobalSolver(len(V0), self.F, _of_mesh(self, "areas", V0, lambda: face_areas(V0, self.F)))

    def unit_normals(self, X: np.ndarray) -> np.ndarray:
        return face_normals(X, self.F)

    def local_edge_length(self, V0: np.ndarray) -> np.ndarray:
        F = self.F
        return _local_edge_length(V0, np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]))

    def dev_target(self, V0: np.ndarray, target: float, dev_limit) -> np.ndarray:
        # a vertex that leaves the surface by more than a tenth of its edges tilts its faces by
        # more than ~10 degrees, whatever the global target: capped by the local edge length
        edge = _of_mesh(self, "edge length", V0, lambda: self.local_edge_length(V0))
        return np.minimum(target, 0.1 * edge)

    def corners(self, faces: np.ndarray):
        """The vertices of the selected faces, and how many each face has."""
        return self.F[faces].reshape(-1), 3

    # -- classes
    def n_classes(self, b) -> int:
        return len(b)

    def take(self, b, idx):
        return b[idx]

    def outline(self, b, j: int) -> np.ndarray:
        return b[j]

    def same(self, x: np.ndarray, y: np.ndarray, atol: float) -> bool:
        return x.shape == y.shape and np.allclose(x, y, atol=atol)

    def removable(self, b) -> np.ndarray:
        return np.full(len(b), len(b) > 1)

    def used(self, labels: np.ndarray, b) -> np.ndarray:
        return used_classes(labels, len(b))

    # -- geometry
    def frames(self, X: np.ndarray) -> Frames:
        c, e1, e2, a = face_frames(X[self.F])
        return Frames(c, np.cross(e1, e2), (e1, e2, a))

    def assign(self, fr: Frames, b, hint=None, keep=None):
        a = fr.data[2]
        if keep is not None:
            a = a[keep]
            hint = None if hint is None else hint[keep]
        lab, _, code = _tri_assign(a, b, self.oriented, hint)
        return lab, code

    def fit(self, fr: Frames, labels, b, keep, codes=None):
        return _tri_fit(fr.data[2][keep], labels[keep], b, self.oriented, steps=1)

    def evaluate(self, X, b, custom, labels=None, hint=None, eps=None):
        """Assign faces to their nearest class (unless ``labels`` are given), then the per-face
        max gap of the best rigid placement (0 for custom panels).  Returns labels (m,),
        gap (m,), the frames and the least-squares correspondence codes (None with
        ``labels``)."""
        fr = self.frames(X)
        a = fr.data[2]
        oriented = self.oriented
        code = None
        if labels is None:
            labels, _, code = _tri_assign(a, b, oriented, hint)
            gap = least_squares_gap(a, b[labels], code, 0.0 if eps is None else float(eps),
                                    oriented)
        else:
            gap, _, _ = pair_gap(a, b[labels], oriented)
        return labels, np.where(custom, 0.0, gap), fr, code

    def targets(self, fr: Frames, b, lab, code, keep, n0, nc, opts, focus, X):
        e1, e2, a = fr.data
        return placed_targets(a, b, lab, code, keep, fr.centroids, e1, e2, n0, nc,
                              opts.normal_pull, opts.adaptive_pull)

    def face_weight(self, custom, focus):
        return np.where(custom, 0.0, focus)

    def reweigh(self, focus, gap, eps, fr, X):
        if FOCUS_MAX > 1 and len(X) <= FOCUS_MAX_VERTICES:
            return focus_weights(focus, gap, eps)
        return focus

    def add_classes(self, fr: Frames, b, gap, n_add, eps, custom):
        """Up to n_add classes shaped like the worst faces, skipping faces congruent (within the
        tolerance) to a class just added."""
        a = fr.data[2]
        oriented = self.oriented
        order = np.argsort(-np.where(custom, -1, gap), kind="stable")
        new = []
        for f in order[: max(50, 20 * n_add)]:
            if gap[f] <= eps or len(new) >= n_add:
                break
            cand = outline_coords(normal_form(a[f:f + 1], oriented))
            if new:
                D, _ = distance_to_classes(cand, np.concatenate(new), oriented)
                if D.min() < (2 * eps) ** 2:
                    continue
            new.append(cand)
        if not new:
            f = int(order[0])
            new = [outline_coords(normal_form(a[f:f + 1], oriented))]
        return np.concatenate([b] + new)

    # -- clustering alone (section 3.1)
    def seed(self, V0, n: int):
        b, lab, _, _ = seed_clusters(self.frames(V0).data[2], n, self.oriented)
        return b, lab

    def kmeans(self, X, b, custom):
        """Classes b refitted by k-means on positions X; returns b, labels (custom: 0)."""
        a = self.frames(X).data[2]
        keep = ~custom
        b2, lab, _, _ = _tri_kmeans(a[keep], b, self.oriented, max_iter=10)
        labels = np.zeros(self.m, np.int64)
        labels[keep] = lab
        return b2, labels

    def clustering_only(self, V, eps, max_classes=10**6, deadline=None, max_work=None, check=None):
        return clustering_only(V, self.F, eps, self.oriented, max_classes=max_classes,
                               deadline=deadline, max_work=max_work, check=check)

    def lower_bound(self, V0, eps, cap: int) -> int:
        s, order = _of_mesh(self, "lower bound", V0, lambda: lower_bound_keys(self.frames(V0).data[2]))
        return _separated(s, order, eps, cap, 0) if len(s) else 0

    def second_nearest(self, X, b, labels, keep) -> np.ndarray:
        """(kept faces,) RMS vertex distance of each kept face to its second-nearest class."""
        a = face_frames(X[self.F[keep]])[3]
        return np.sqrt(ClassIndex(b, self.oriented).second_nearest_D(a, labels[keep]) / 3.0)

    # -- the result
    def certify(self, X, b, custom):
        """Every face's gap from the final geometry: the class whose best rigid placement (over
        all allowed correspondences) has the smallest max vertex distance, found exactly by
        branch and bound (``assign.ClassIndex.smallest_gap``).  Returns labels (m,), panels
        (m, 3, 3), gap (m,), mirrored (m,) bool."""
        F = self.F
        c, e1, e2, a = face_frames(X[F])
        best_lab, best_gap, best_code = ClassIndex(b, self.oriented).smallest_gap(a)
        panels = to_3d(place(a, b[best_lab], best_code), c, e1, e2)
        panels[custom] = X[F[custom]]      # one-off panels are cut to their face exactly
        best_gap[custom] = 0.0
        mirrored = (best_code % 2 == 1) & ~custom
        return best_lab, panels, best_gap, mirrored

    def outlines(self, b) -> list:
        return list(normal_form(b, self.oriented))

    def custom_outline(self, X, f: int) -> np.ndarray:
        return normal_form(face_frames(X[self.F[f:f + 1]])[3], self.oriented)[0]

    def warm_classes(self, outlines: list):
        """Classes from a previous result's outlines, in their order (None when they do not fit
        this face model)."""
        try:
            b = outline_coords(np.asarray([np.asarray(o, float) for o in outlines]))
        except (ValueError, TypeError):
            return None
        if b.ndim != 2 or b.shape[1] != 3:
            return None
        return b, np.arange(len(outlines))

    def warm_start_fits(self, X, eps) -> Optional[str]:
        return None

    def result_extras(self, X, diag):
        """The face model's own stats and Result fields on the final positions X."""
        return {}, {}

    def precheck(self, eng) -> Optional[str]:
        return None


def clustering_only(vertices: np.ndarray, faces: np.ndarray, eps: float, oriented: bool = False,
                    max_classes: int = 10**6, deadline: Optional[float] = None,
                    max_work: Optional[float] = None, check: Optional[Callable] = None):
    """Classes needed at tolerance ``eps`` (model units) without moving any vertex (triangles):
    deterministic seeding, k-means, classes added at the worst faces until every panel gap is
    <= eps.  Clustering alone is always a valid answer (zero deviation); the optimizer must beat
    it.  Returns (b (k,3) complex, labels (m,), gap (m,)), or None when max_classes, the deadline
    (a time.perf_counter() value) or ``max_work`` (faces x classes, a deterministic cap) comes
    first.  ``check`` is called between steps (cancellation)."""
    model = Triangles(faces, oriented)
    fr = model.frames(vertices)
    a = fr.data[2]
    b, lab, D, code = seed_clusters(a, 1, oriented)
    none = np.zeros(len(faces), bool)
    while True:
        _, gap, _, _ = model.evaluate(vertices, b, none, lab)
        if gap.max() <= eps:
            return b, lab, gap
        if check is not None:
            check()
        if len(b) >= max_classes or (deadline is not None and time.perf_counter() > deadline) \
                or (max_work is not None and len(b) * len(faces) > max_work):
            return None
        over = int((gap > eps).sum())
        n_add = int(min(max(1, min(over // 10, len(b) // 2 + 1)), max_classes - len(b)))
        b = model.add_classes(fr, b, gap, n_add, eps, none)
        b, lab, D, code = _tri_kmeans(a, b, oriented, max_iter=10)


def lower_bound_keys(a: np.ndarray) -> tuple:
    """The keys of the lower bound of the classes clustering alone needs (``lower_bound``):
    faces whose sorted side lengths differ by more than 4 eps (max norm) cannot share a class
    (each side of a member is within 2 eps of its class's, ``assign``'s gap bound), so a greedy
    set of pairwise-separated faces needs one class each.  The sorted side lengths of the faces
    a (m, 3) and the order the greedy count visits them in (largest side first: deterministic)."""
    s = side_lengths(a)
    return s, _greedy_order(s)


def _greedy_order(s: np.ndarray) -> np.ndarray:
    """The order the lower bound's greedy count visits faces by their sorted keys s (f, d):
    largest last key first, then by the others (deterministic)."""
    return np.lexsort(tuple(s[:, i] for i in range(s.shape[1] - 1)) + (-s[:, -1],))


def _separated(s: np.ndarray, order: np.ndarray, eps: float, cap: int, n: int) -> int:
    """Greedy count, from n, of the keys s (f, d) visited in ``order`` that are pairwise more
    than 4 eps apart (max norm); stops at ``cap``.  (``order`` is read in blocks, and a block's
    faces already taken are skipped at once.)"""
    tree = cKDTree(s)
    taken = np.zeros(len(s), bool)
    for at in range(0, len(order), 256):
        block = order[at:at + 256]
        for f in block[~taken[block]]:
            if taken[f]:
                continue
            n += 1
            if n >= cap:
                return n
            taken[tree.query_ball_point(s[f], 4.0 * eps, p=np.inf)] = True
    return n


# ============================================================================ polygons

class PolygonClasses:
    """Canonical polygons grouped by number of sides: ``groups`` {n: (k_n, n, 2) centred}.  Class
    j is the j-th in the flat order (by sides, then position)."""
    __slots__ = ("groups", "sides", "offset")

    def __init__(self, groups: dict):
        self.groups = {int(n): np.asarray(b, float) for n, b in sorted(groups.items())}
        self.sides = np.concatenate([np.full(len(b), n, np.int64) for n, b in self.groups.items()]) \
            if self.groups else np.zeros(0, np.int64)
        off, o = {}, 0
        for n, b in self.groups.items():
            off[n] = o
            o += len(b)
        self.offset = off

    def __len__(self) -> int:
        return len(self.sides)

    def take(self, idx) -> "PolygonClasses":
        idx = np.asarray(idx)
        if idx.dtype == bool:
            idx = np.flatnonzero(idx)
        out = {}
        for n, b in self.groups.items():
            loc = idx[(idx >= self.offset[n]) & (idx < self.offset[n] + len(b))] - self.offset[n]
            out[n] = b[loc]
        return PolygonClasses(out)

    def outline(self, j: int) -> np.ndarray:
        n = int(self.sides[j])
        return self.groups[n][j - self.offset[n]]



class Polygons:
    """Planar polygons (m, 8) padded with -1, ``sides`` (m,) 3..8; classes ``PolygonClasses``.  A
    face is only ever in a class with the same number of sides (triangles, quads, ... are
    clustered separately and share the one global solve); a face's gap contains its
    non-planarity; a one-off (custom) panel is cut to its face's planar projection (its gap is
    its planarity defect)."""
    name = POLYGONS
    what = "polygon mesh"

    def __init__(self, F: np.ndarray, sides: np.ndarray, oriented: bool):
        self.F = F
        self.sides = sides
        self.m = len(F)
        self.oriented = oriented
        self.groups = {int(k): np.nonzero(sides == k)[0] for k in np.unique(sides)}
        #: each group's vertex indices (n_k, k), and its rows: a slice when the group is every face
        self.corners_of = {k: F[idx, :k] for k, idx in self.groups.items()}
        self.rows = {k: slice(None) if len(idx) == self.m else idx for k, idx in self.groups.items()}
        self.min_classes = len(self.groups)
        self._key_cache: dict = {}

    # -- set-up
    def surface(self) -> np.ndarray:
        return fan_triangles(self.F, self.sides)[0]

    def solver(self, V0):
        def areas():
            out = np.zeros(self.m)
            for k, idx in self.groups.items():
                out[idx] = P.polygon_areas(V0[self.corners_of[k]])
            return out
        return GlobalSolver(len(V0), self.F, _of_mesh(self, "areas", V0, areas), sides=self.sides)

    def unit_normals(self, X):
        return self._normals(X)

    def local_edge_length(self, V0):
        return _local_edge_length(V0, polygon_half_edges(self.F, self.sides)[0])

    def dev_target(self, V0, target, dev_limit):
        def of_mesh():
            pv = np.zeros(len(V0))
            np.maximum.at(pv, self.F[self.F >= 0], np.repeat(self.planarity(V0), self.sides))
            return pv, self.local_edge_length(V0)
        pv, edge = _of_mesh(self, "deviation target", V0, of_mesh)
        if dev_limit is None:
            # a non-planar face cannot become planar without its vertices leaving the surface by
            # about its planarity defect: the deviation target of a vertex is at least twice the
            # largest original defect of its faces (else the closeness term fights planarity)
            target = np.maximum(target, 2.0 * pv)
        return np.minimum(target, 0.1 * edge)

    def corners(self, faces):
        Fb = self.F[faces]
        return Fb[Fb >= 0], self.sides[faces]

    # -- classes
    def n_classes(self, b) -> int:
        return len(b)

    def take(self, b: PolygonClasses, idx):
        return b.take(idx)

    def outline(self, b: PolygonClasses, j: int):
        return b.outline(j)

    def same(self, x, y, atol):
        return x.shape == y.shape and np.allclose(x, y, atol=atol)

    def removable(self, b: PolygonClasses) -> np.ndarray:
        """A group keeps one class (its faces need somewhere to go)."""
        return np.array([len(b.groups[int(n)]) > 1 for n in b.sides], bool)

    def used(self, labels, b: PolygonClasses):
        """The classes some face uses, and the first of any group none of whose faces is left
        (all one-off panels: the group keeps a class)."""
        u = np.bincount(labels, minlength=len(b)) > 0
        for n, o in b.offset.items():
            if len(b.groups[n]) and not u[o:o + len(b.groups[n])].any():
                u[o] = True
        return np.flatnonzero(u)

    # -- geometry
    def _normals(self, X):
        out = np.zeros((self.m, 3))
        for k, rows in self.rows.items():
            out[rows] = P.polygon_normals(X[self.corners_of[k]])
        return out

    def planarity(self, X, where=None) -> np.ndarray:
        """(m,) planarity defects (of the faces ``where`` (m,) bool when given, else 0)."""
        out = np.zeros(self.m)
        for k, idx in self.groups.items():
            if k == 3:
                continue
            if where is None:
                out[self.rows[k]] = P.planarity(X[self.corners_of[k]])
                continue
            sub = idx[where[idx]]
            if len(sub):
                out[sub] = P.planarity(X[self.F[sub, :k]])
        return out

    def frames(self, X) -> Frames:
        g = {k: P.face_frames(X[self.corners_of[k]]) for k in self.groups}
        c = np.zeros((self.m, 3))
        nrm = np.zeros((self.m, 3))
        for k, rows in self.rows.items():
            c[rows], nrm[rows] = g[k][0], g[k][2]
        return Frames(c, nrm, g)

    @staticmethod
    def _local(b: PolygonClasses, k: int, lab: np.ndarray) -> np.ndarray:
        """Flat labels of faces with k sides -> their group's class indices (a one-off face's
        label, 0, may be another group's class: it is clipped, and its panel is its own)."""
        return np.clip(lab - b.offset[k], 0, len(b.groups[k]) - 1)

    def _sel(self, k, keep):
        idx = self.groups[k]
        if keep is None:
            return idx, slice(None)
        s = keep[idx]
        return idx[s], s

    def _keys(self, k: int, A: np.ndarray) -> np.ndarray:
        """The pruning keys of the faces A (one group's, of one set of frames), computed once
        for the frames (the loop assigns on the same frames twice)."""
        hit = self._key_cache.get(k)
        if hit is None or hit[0] is not A:
            hit = (A, P.pair_distances_sorted(A))
            self._key_cache[k] = hit
        return hit[1]

    def assign(self, fr: Frames, b: PolygonClasses, hint=None, keep=None):
        lab = np.zeros(self.m, np.int64)
        code = np.zeros(self.m, np.int64)
        for k, idx in self.groups.items():
            sel, s = self._sel(k, keep)
            if not len(sel):
                continue
            _, A, nrm = fr.data[k]
            l_, _, c_ = P.nearest_class(A[s], nrm[s], b.groups[k], self.oriented,
                                        keys_a=self._keys(k, A)[s])
            lab[sel], code[sel] = l_ + b.offset[k], c_
        if keep is not None:
            return lab[keep], code[keep]
        return lab, code

    def fit(self, fr: Frames, labels, b: PolygonClasses, keep, codes=None):
        """One Procrustes step per group (``codes``: the faces' best correspondences with their
        classes, known from the assignment, so the step does not search them again)."""
        out = {}
        for k, idx in self.groups.items():
            sel, s = self._sel(k, keep)
            if not len(sel):
                out[k] = b.groups[k]
                continue
            _, A, nrm = fr.data[k]
            out[k] = P.fit_canonical(A[s], nrm[s], labels[sel] - b.offset[k], b.groups[k],
                                     self.oriented, steps=1,
                                     codes=None if codes is None else codes[sel])
        return PolygonClasses(out)

    def _own_panels(self, fr: Frames, custom, T=None, gap=None, mir=None) -> None:
        """Custom faces: their own planar projection in T (and their planarity in gap, not
        mirrored), in place; each of T, gap, mir when given."""
        if custom is None or not custom.any():
            return
        for k, idx in self.groups.items():
            sel = custom[idx]
            if sel.any():
                c, A, _ = fr.data[k]
                Q, d = P.planar_projection(A[sel])
                if T is not None:
                    T[idx[sel], :k] = Q + c[sel, None, :]
                if gap is not None:
                    gap[idx[sel]] = d
                if mir is not None:
                    mir[idx[sel]] = False

    def _gaps(self, fr: Frames, b: PolygonClasses, lab, custom) -> np.ndarray:
        """(m,) max vertex gap of the best placement (over the allowed correspondences) of each
        face's class (a custom face: its planarity defect)."""
        gap = np.zeros(self.m)
        for k, rows in self.rows.items():
            _, A, nrm = fr.data[k]
            gap[rows] = P.best_placement(A, nrm, b.groups[k][self._local(b, k, lab[rows])],
                                         self.oriented, minmax=True)[2]
        self._own_panels(fr, custom, gap=gap)
        return gap

    def evaluate(self, X, b, custom, labels=None, hint=None, eps=None):
        """As ``Triangles.evaluate``: with ``labels`` the gaps of those classes; else the
        nearest classes, and the gap of the least-squares placement (an upper bound of the panel
        gap) made exact, over every correspondence, for the faces it puts over MINIMAX_FROM x
        ``eps`` (the minimax weights read the gaps from there on)."""
        fr = self.frames(X)
        if labels is not None:
            gap = self._gaps(fr, b, labels, custom)
            return labels, gap, fr, None
        labels, code = self.assign(fr, b)
        gap = np.zeros(self.m)
        lim = 0.0 if eps is None else MINIMAX_FROM * float(eps)
        for k, rows in self.rows.items():
            _, A, nrm = fr.data[k]
            Bk = b.groups[k][self._local(b, k, labels[rows])]
            g = P.placed_gap(A, nrm, Bk, code[rows], self.oriented)
            over = np.flatnonzero(g > lim)
            if len(over):
                g[over] = P.best_placement(A[over], nrm[over], Bk[over], self.oriented,
                                           minmax=True)[2]
            gap[rows] = g
        self._own_panels(fr, custom, gap=gap)
        return labels, gap, fr, code

    def targets(self, fr: Frames, b: PolygonClasses, lab, code, keep, n0, nc, opts, focus, X):
        """Least-squares placements (m, 8, 3) (padding copies corner 0) rotated toward the
        original normal (section 3.2, with the adaptive pull of the triangle engine); one-off
        faces get their own planar projection (pulled planar too).  The part of a face weight
        above 1 matches the in-plane shape only: the face's present non-planarity, along the
        target's normal, is kept in its target (``MINIMAX_*``, ``reweigh``)."""
        custom = ~keep
        T = np.zeros((self.m, P.MAX_SIDES, 3))
        for k, rows in self.rows.items():
            c, A, nrm = fr.data[k]
            Q, _ = P.place(A, nrm, b.groups[k][self._local(b, k, lab[rows])], code[rows], self.oriented)
            T[rows, :k] = Q + c[:, None, :]
        self._own_panels(fr, custom, T)
        m_i = fr.normals
        for k, rows in self.rows.items():
            Tk = T[rows, :k]
            mk, n0k, nck = m_i[rows], n0[rows], nc[rows]
            if opts.adaptive_pull:
                own = (mk * n0k).sum(1) < (mk * nck).sum(1)
                nt = np.where(own[:, None], n0k, nck)
                Tk = P.rotate_toward(Tk, mk, nt, adaptive_pull(mk, nt, opts.normal_pull))
            else:
                Tk = P.rotate_toward(Tk, mk, nck, opts.normal_pull)
            fw = focus[rows]
            if (fw != 1).any():
                Tk = P.keep_twist(Tk, X[self.corners_of[k]], mk, fw)
            T[rows, :k] = Tk
            T[rows, k:] = T[rows, :1]
        return T

    def face_weight(self, custom, focus):
        return np.where(custom, 1.0, focus)

    def reweigh(self, focus, gap, eps, fr, X):
        """The minimax face weights, in-plane and gated by planarity (``MINIMAX_*``), in every
        pass and in warm starts too (docs/engine.md: against the triangle rule there)."""
        # the planarity gate reads only faces past MINIMAX_FROM (the others weigh 1 anyway)
        return minimax_weights(focus, gap, eps, self.planarity(X, gap > MINIMAX_FROM * eps))

    def add_classes(self, fr: Frames, b: PolygonClasses, gap, n_add, eps, custom):
        """Up to n_add classes shaped like the worst faces (each in its own group), skipping faces
        congruent within the tolerance to a class just added, and faces not planar enough yet (a
        class of their own shape would not fit them either).  May add none."""
        gap = np.where(custom, 0.0, gap)
        top = np.argsort(-gap, kind="stable")[: max(50, 20 * n_add)]
        top = top[gap[top] > eps]
        # the outlines of the candidates, and whether each fits its own face, per group at once
        outline, fits = {}, np.ones(self.m, bool)
        for k, idx in self.groups.items():
            f = top[self.sides[top] == k]
            if len(f):
                _, A, nrm = fr.data[k]
                i = np.searchsorted(idx, f)
                out = P.face_outline(A[i], self.oriented)
                outline.update(zip(f.tolist(), out[:, None]))
                if k > 3:
                    fits[f] = P.best_placement(A[i], nrm[i], out, self.oriented)[2] <= eps
        added = 0
        new: dict = {}
        for f in top[fits[top]].tolist():
            if added >= n_add:
                break
            k, cand = int(self.sides[f]), outline[f]
            if k in new:
                nb = np.concatenate(new[k])
                Dm, _ = P.distance_matrix(_lift(cand), np.array([[0, 0, 1.0]]), nb, self.oriented)
                if Dm.min() < (2 * eps) ** 2:
                    continue
            new.setdefault(k, []).append(cand)
            added += 1
        if not new:
            return b
        return PolygonClasses({k: np.concatenate([bk] + new.get(k, [])) for k, bk in b.groups.items()})

    # -- clustering alone
    def _kmeans_group(self, A, nrm, b, max_iter: int = 30):
        """Lloyd iterations of eq. (2) in one group; empty classes dropped.  Returns b, labels, D."""
        oriented = self.oriented
        prev = None
        for _ in range(max_iter):
            lab, D, _ = P.nearest_class(A, nrm, b, oriented)
            used = np.unique(lab)
            if len(used) < len(b):
                remap = -np.ones(len(b), np.int64)
                remap[used] = np.arange(len(used))
                b, lab = b[used], remap[lab]
                prev = None
            b = P.fit_canonical(A, nrm, lab, b, oriented, steps=1)
            if prev is not None and np.array_equal(lab, prev):
                break
            prev = lab
        lab, D, _ = P.nearest_class(A, nrm, b, oriented)
        used = np.unique(lab)
        if len(used) < len(b):
            b = b[used]
            lab, D, _ = P.nearest_class(A, nrm, b, oriented)
        return b, lab, D

    def _seed_groups(self, fr: Frames, counts: dict) -> PolygonClasses:
        B = {}
        for k, idx in self.groups.items():
            _, A, nrm = fr.data[k]
            scale = (A ** 2).sum((1, 2))
            start = int(np.argmin(np.abs(scale - np.median(scale))))
            b = P.face_outline(A[start:start + 1] + 0.0, self.oriented)
            b = P.fit_canonical(A, nrm, np.zeros(len(A), np.int64), b, self.oriented, steps=3)
            b, _, D = self._kmeans_group(A, nrm, b)
            while len(b) < min(counts.get(k, 1), len(idx)):
                w = int(np.argmax(D))
                b = np.concatenate([b, P.face_outline(A[w:w + 1], self.oriented)])
                b, _, D = self._kmeans_group(A, nrm, b)
            B[k] = b
        return PolygonClasses(B)

    def seed(self, V0, n: int):
        """Deterministic seeding per number of sides, ``n`` classes shared by face count."""
        fr = self.frames(V0)
        counts = {k: max(1, int(round(n * len(idx) / self.m))) for k, idx in self.groups.items()}
        b = self._seed_groups(fr, counts)
        return b, self.assign(fr, b)[0]

    def kmeans(self, X, b: PolygonClasses, custom):
        fr = self.frames(X)
        keep = ~custom
        out = {}
        for k, idx in self.groups.items():
            sel, s = self._sel(k, keep)
            if len(sel):
                _, A, nrm = fr.data[k]
                out[k], _, _ = self._kmeans_group(A[s], nrm[s], b.groups[k], max_iter=10)
            else:
                out[k] = b.groups[k]
        b2 = PolygonClasses(out)
        labels = np.zeros(self.m, np.int64)
        labels[keep] = self.assign(fr, b2, keep=keep)[0]
        return b2, labels

    def clustering_only(self, V, eps, max_classes=10**6, deadline=None, max_work=None, check=None):
        """Classes needed at tolerance ``eps`` without moving any vertex.  A face whose own planar
        projection is already more than ``eps`` away (non-planar) can never be matched: None at
        once then, and when max_classes, the deadline or max_work come first.  Returns
        (classes, labels (m,), gap (m,))."""
        fr = self.frames(V)
        none = np.zeros(self.m, bool)
        if self.planarity(V).max() > eps:
            return None
        b = self._seed_groups(fr, {})
        while True:
            lab, _ = self.assign(fr, b)
            gap = self._gaps(fr, b, lab, none)
            if gap.max() <= eps:
                return b, lab, gap
            if check is not None:
                check()
            k = len(b)
            if k >= max_classes or (deadline is not None and time.perf_counter() > deadline) \
                    or (max_work is not None and k * self.m > max_work):
                return None
            over = int((gap > eps).sum())
            n_add = int(min(max(1, min(over // 10, k // 2 + 1)), max_classes - k))
            b = self.add_classes(fr, b, gap, n_add, eps, none)
            if len(b) == k:
                return None
            out = {}
            for g, idx in self.groups.items():
                _, A, nrm = fr.data[g]
                out[g], _, _ = self._kmeans_group(A, nrm, b.groups[g], max_iter=10)
            b = PolygonClasses(out)

    def lower_bound(self, V0, eps, cap: int) -> int:
        """A lower bound of the classes clustering alone needs, per number of sides: faces whose
        sorted vertex-pair distances differ by more than 4 eps somewhere cannot share a class
        (each distance of a member is within 2 eps of its class's)."""
        def keys():
            out = []
            for k, idx in self.groups.items():
                s = P.pair_distances_sorted(V0[self.corners_of[k]])
                out.append((s, _greedy_order(s)))
            return out
        n = 0
        for s, order in _of_mesh(self, "lower bound", V0, keys):
            n = _separated(s, order, eps, cap, n)
            if n >= cap:
                return n
        return n

    def second_nearest(self, X, b: PolygonClasses, labels, keep):
        fr = self.frames(X)
        out = np.full(self.m, np.inf)
        for k, idx in self.groups.items():
            sel, s = self._sel(k, keep)
            bk = b.groups[k]
            if len(bk) < 2 or not len(sel):
                continue
            _, A, nrm = fr.data[k]
            D = P.nearest_class(A[s], nrm[s], bk, self.oriented, skip=labels[sel] - b.offset[k])[1]
            out[sel] = np.sqrt(D / k)
        return out[keep]

    # -- the result
    def certify(self, X, b: PolygonClasses, custom, candidates: int = 4):
        """Every face's gap from the final geometry: among its ``candidates`` nearest classes by
        D (same number of sides), the one whose best placement over all allowed correspondences
        has the smallest max vertex distance (a custom face: its own planar projection, the gap
        its planarity defect).  Returns labels (m,), panels (m, 8, 3) (NaN padding), gap (m,),
        mirrored (m,)."""
        fr = self.frames(X)
        lab = np.zeros(self.m, np.int64)
        gap = np.full(self.m, np.inf)
        T = np.full((self.m, P.MAX_SIDES, 3), np.nan)
        mir = np.zeros(self.m, bool)
        for k, idx in self.groups.items():
            c, A, nrm = fr.data[k]
            bk = b.groups[k]
            Dm, _ = P.distance_matrix(A, nrm, bk, self.oriented)
            kc = min(candidates, len(bk))
            cand = np.argsort(Dm, axis=1, kind="stable")[:, :kc]
            bg = np.full(len(idx), np.inf)
            for r in range(kc):
                lr = cand[:, r]
                Q, _, g, _, mi = P.best_placement(A, nrm, bk[lr], self.oriented, minmax=True)
                better = g < bg - 1e-15 * (1 + bg) if r else np.ones(len(idx), bool)
                bg[better] = g[better]
                sel = idx[better]
                lab[sel] = lr[better] + b.offset[k]
                T[sel, :k] = Q[better] + c[better, None, :]
                mir[sel] = mi[better]
            gap[idx] = bg
        self._own_panels(fr, custom, T, gap, mir)
        return lab, T, gap, mir

    def outlines(self, b: PolygonClasses) -> list:
        out = []
        for n, bk in b.groups.items():
            out += list(P.normal_form(bk, self.oriented))
        return out

    def custom_outline(self, X, f: int):
        k = int(self.sides[f])
        return P.normal_form(P.planar_coords(X[self.F[f:f + 1, :k]]), self.oriented)[0]

    def warm_classes(self, outlines: list):
        groups: dict = {}
        where = []
        for o in outlines:
            o = np.asarray(o, float)
            if o.ndim != 2 or o.shape[1] != 2 or len(o) not in self.groups:
                return None
            groups.setdefault(len(o), []).append(o)
            where.append((len(o), len(groups[len(o)]) - 1))
        if set(groups) != set(self.groups):
            return None
        b = PolygonClasses({k: P.centred(np.asarray(v)) for k, v in groups.items()})
        return b, np.array([b.offset[k] + i for k, i in where], np.int64)

    def warm_start_fits(self, X, eps) -> Optional[str]:
        """Why a previous result on positions X is no start at tolerance eps, or None: faces
        further from planar than the tolerance can fit no class, and planarizing them undoes
        the answer (a 10 x 10 dome solved at 0.05 %, 0.044 % from planar, stepped to 0.04 %:
        stuck above the tolerance at 12 classes; from the start: 11 classes, converged)."""
        pl = float(self.planarity(X).max())
        if pl > eps:
            return (f"initial: the previous result's faces are up to {pl:.6g} from planar, more "
                    f"than this tolerance ({eps:.6g}); solved from the start")
        return None

    def result_extras(self, X, diag):
        """The planarity stats and the Result's ``sides`` and ``planarity`` (measured once)."""
        planar = self.planarity(X)
        stats = {"max_planarity": float(planar.max()),
                 "max_planarity_percent": float(planar.max()) * 100.0 / diag,
                 "mean_planarity": float(planar.mean()), "polygons": True,
                 "faces_by_sides": {str(k): int(len(idx)) for k, idx in self.groups.items()}}
        return stats, {"sides": self.sides, "planarity": planar}

    def precheck(self, eng) -> Optional[str]:
        """Faces further from planar than the tolerance: can they be made planar at all within
        the deviation budget?  Else the class search cannot succeed: say so, with numbers."""
        budget = eng.dev_budget
        probe = self._planarity_probe(eng, budget)
        if probe is None:
            return None
        pct = 100.0 / eng.diag
        n_over, pl0, pl1, dev1 = probe
        layout = "quad" if set(self.groups) == {4} else "polygon"
        return (f"{n_over} faces are up to {pl0 * pct:.2g}% of the diagonal from planar; this "
                f"{layout} layout cannot be made planar within {budget * pct:.2g}% deviation "
                f"(planarizing alone, without classes, reached {pl1 * pct:.2g}% at "
                f"{dev1 * pct:.2g}% deviation): raise the tolerance or max_deviation, or re-mesh "
                "along curvature lines")

    def _planarity_probe(self, eng, budget: float, iterations: int = 40, seconds: float = 1.5):
        """A few global solves toward each face's own planar projection (no classes: the least any
        panel layout needs), the closeness grown where a vertex passes half the budget, as in the
        loop.  Returns None when the faces can be made planar within the tolerance (or none is
        over), else (faces over, their max defect, the max defect reached, the max deviation
        then)."""
        eps = eng.eps
        pl = self.planarity(eng.V0)
        over = pl > eps
        if not over.any():
            return None
        n_over, pl0 = int(over.sum()), float(pl.max())
        own = np.ones(self.m, bool)
        X = eng.V0.copy()
        vw = np.ones(len(X))
        t_end = time.perf_counter() + seconds
        _, pv, _ = eng.proj.closest(X, track="probe", exact=True)
        dev = np.zeros(len(X))
        for _ in range(iterations):
            eng.check_cancel()
            fr = self.frames(X)
            T = np.zeros((self.m, P.MAX_SIDES, 3))
            self._own_panels(fr, own, T)
            for k, idx in self.groups.items():
                T[idx, k:] = T[idx, :1]
            _, pc, _ = eng.proj.closest(fr.centroids, track="probe centroids")
            tb = eng.proj.closest_on_boundary(X[eng.boundary]) if len(eng.boundary) else None
            terms = SolveTerms(free=eng.free, boundary=eng.boundary, alpha=PROBE_CLOSENESS,
                               beta=eng.opts.boundary, vertex_weight=vw, face_weight=np.ones(self.m),
                               anchor_weight=np.zeros(len(X)), anchor=eng.V0)
            X = eng.solver.solve(X, T, terms, pv, pc, tb)
            d2, pv, _ = eng.proj.closest(X, track="probe")
            dev = np.sqrt(np.maximum(d2, 0))
            pl = self.planarity(X)
            if pl.max() <= eps and dev.max() <= budget:
                return None
            ov = dev / (0.5 * budget)
            vw = np.minimum(np.maximum(vw, np.where(ov > 1, ov ** 2 / PROBE_CLOSENESS, 0)), 1e6)
            if time.perf_counter() > t_end:
                break
        return n_over, pl0, float(pl.max()), float(dev.max())


def _lift(B2: np.ndarray) -> np.ndarray:
    """(k, n, 2) -> (k, n, 3) in the z = 0 plane."""
    return np.concatenate([B2, np.zeros(B2.shape[:2] + (1,))], axis=2)


def model_of(validated, oriented: bool):
    """The face model of a validated mesh (``mesh.validate_mesh``)."""
    if getattr(validated, "face_model", TRIANGLES) == POLYGONS:
        return Polygons(validated.faces, validated.sides, oriented)
    return Triangles(validated.faces, oriented)


