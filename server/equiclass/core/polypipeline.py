"""Planar polygon panels (quads and n-gons, 3..8 sides): the method of the triangle pipeline with
polygon faces (the paper's future work, section 5).

    discretize_polygons(vertices (n,3), faces (list of 3..8 indices each), **options) -> Result

Faces keep their number of sides; a face is only ever in a class with the same number of sides
(triangles, quads, ... are clustered separately and share the one global solve).  One outer
iteration:
  1. one Lloyd pass: refit the canonical polygons (polygons.fit_canonical), reassign
     (polygons.nearest_class, exact pruned search);
  2. place every canonical polygon on its face by the best rigid motion, rotate it toward the
     original normal (section 3.2, with the adaptive pull of the triangle engine);
  3. one global solve (solve.GlobalSolver on polygon half-edges): edge vectors of every face to
     its placed planar polygon, closeness, boundary;
  4. measure the max panel gap (which contains each face's non-planarity) and the deviation; stop at
     the tolerance, add classes at the worst faces when progress stalls.
The restart re-runs the loop from the start with minimax face weights (faces near or over the
tolerance matched harder in their plane, ``_minimax_weights``) and is kept when it needs fewer
classes.  After convergence: a merge pass removes classes while the tolerance holds; then every face is
certified from the final geometry (gap over all allowed correspondences, planarity defect).
A warm start (``initial=``, a previous Result of the same mesh) starts from its vertices and
classes, skips clustering alone and the restart, and ends its merge pass at the first failure, as
in the triangle engine.  ``max_custom`` one-off panels: after the merge, the smallest classes
become custom panels while the budget lasts and the tolerance holds (each cut to its face's planar
projection; its gap is the face's planarity defect, certified like every other).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from .backend import polygons as P
from .iterate import raise_if_cancelled
from .mesh import bbox_diagonal, fan_triangles, polygon_half_edges, validate_mesh
from .options import Options, parse_options, same_request
from .result import CanonicalClass, Result, measured_stats, unmet_limits
from .setup import (
    carry_holds,
    cold_iterations,
    looser_than_failed,
    model_lengths,
    pinned_and_boundary,
    previous_vertices,
)
from .solve import GlobalSolver, SolveTerms, SurfaceProjector, adaptive_pull, rotate_toward

# ---------------------------------------------------------------- faces grouped by sides

@dataclass
class _Mesh:
    F: np.ndarray       # (m, 8) padded
    sides: np.ndarray   # (m,)
    groups: dict        # n -> (m_n,) face indices

    @classmethod
    def of(cls, F, sides):
        return cls(F, sides, {int(k): np.nonzero(sides == k)[0] for k in np.unique(sides)})

    def frames(self, X):
        """n -> (centroid (m_n,3), centred A (m_n,n,3), normal (m_n,3))."""
        return {k: P.face_frames(X[self.F[idx, :k]]) for k, idx in self.groups.items()}


def _n_classes(B: dict) -> int:
    return int(sum(len(b) for b in B.values()))


def _assign(mesh: _Mesh, fr: dict, B: dict, oriented: bool):
    m = len(mesh.F)
    lab, D, code = np.zeros(m, np.int64), np.zeros(m), np.zeros(m, np.int64)
    for k, idx in mesh.groups.items():
        _, A, nrm = fr[k]
        l_, d_, c_ = P.nearest_class(A, nrm, B[k], oriented)
        lab[idx], D[idx], code[idx] = l_, d_, c_
    return lab, D, code


def _drop_empty(mesh: _Mesh, B: dict, lab: np.ndarray, custom: Optional[np.ndarray] = None) -> dict:
    """Remove classes without members (relabels ``lab`` in place; one-off ``custom`` faces are
    no class's members, their label is 0)."""
    out = {}
    for k, idx in mesh.groups.items():
        mem = idx if custom is None else idx[~custom[idx]]
        used = np.unique(lab[mem])
        if len(used) < len(B[k]) and len(used):
            remap = -np.ones(len(B[k]), np.int64)
            remap[used] = np.arange(len(used))
            lab[idx] = np.maximum(remap[lab[idx]], 0)
            out[k] = B[k][used]
        else:
            out[k] = B[k]
    return out


def _fit(mesh: _Mesh, fr: dict, lab: np.ndarray, B: dict, oriented: bool, steps: int = 1,
         custom: Optional[np.ndarray] = None) -> dict:
    out = {}
    for k, idx in mesh.groups.items():
        keep = np.ones(len(idx), bool) if custom is None else ~custom[idx]
        out[k] = P.fit_canonical(fr[k][1][keep], fr[k][2][keep], lab[idx][keep], B[k], oriented,
                                 steps=steps) if keep.any() else B[k]
    return out


def _gaps(mesh: _Mesh, fr: dict, B: dict, lab: np.ndarray, oriented: bool,
          custom: Optional[np.ndarray] = None):
    """(m,) max vertex gap of the best placement (over the allowed correspondences) of each face's
    class, and the placed polygons (m, 8, 3) (absolute, NaN padding), mirrored (m,).  A one-off
    (``custom``) face gets its own planar projection: its gap is its planarity defect."""
    m = len(mesh.F)
    gap = np.zeros(m)
    T = np.full((m, P.MAX_SIDES, 3), np.nan)
    mir = np.zeros(m, bool)
    for k, idx in mesh.groups.items():
        c, A, nrm = fr[k]
        Q, _, g, _, mi = P.best_placement(A, nrm, B[k][lab[idx]], oriented, minmax=True)
        gap[idx] = g
        T[idx, :k] = Q + c[:, None, :]
        mir[idx] = mi
    _own_panels(mesh, fr, custom, T, gap, mir)
    return gap, T, mir


def _own_panels(mesh: _Mesh, fr: dict, custom, T, gap=None, mir=None) -> None:
    """Custom faces: their own planar projection in T (and their planarity in gap), in place."""
    if custom is None or not custom.any():
        return
    for k, idx in mesh.groups.items():
        sel = custom[idx]
        if sel.any():
            c, A, _ = fr[k]
            Q, d = P.planar_projection(A[sel])
            T[idx[sel], :k] = Q + c[sel, None, :]
            if gap is not None:
                gap[idx[sel]] = d
            if mir is not None:
                mir[idx[sel]] = False


def _targets(mesh: _Mesh, fr: dict, B: dict, lab: np.ndarray, code: np.ndarray, oriented: bool,
             custom: Optional[np.ndarray] = None):
    """Least-squares placements (m, 8, 3) (padding copies corner 0) for the solve (custom faces:
    their own planar projection, so that they are pulled planar too)."""
    m = len(mesh.F)
    T = np.zeros((m, P.MAX_SIDES, 3))
    for k, idx in mesh.groups.items():
        c, A, nrm = fr[k]
        Q, _ = P.place(A, nrm, B[k][lab[idx]], code[idx], oriented)
        T[idx, :k] = Q + c[:, None, :]
    _own_panels(mesh, fr, custom, T)
    for k, idx in mesh.groups.items():
        T[idx, k:] = T[idx, :1]
    return T


def _normals(mesh: _Mesh, X: np.ndarray) -> np.ndarray:
    out = np.zeros((len(mesh.F), 3))
    for k, idx in mesh.groups.items():
        out[idx] = P.polygon_normals(X[mesh.F[idx, :k]])
    return out


def _centroids(mesh: _Mesh, X: np.ndarray) -> np.ndarray:
    out = np.zeros((len(mesh.F), 3))
    for k, idx in mesh.groups.items():
        out[idx] = X[mesh.F[idx, :k]].mean(axis=1)
    return out


def _planarity(mesh: _Mesh, X: np.ndarray) -> np.ndarray:
    out = np.zeros(len(mesh.F))
    for k, idx in mesh.groups.items():
        if k > 3:
            out[idx] = P.planarity(X[mesh.F[idx, :k]])
    return out


# ---------------------------------------------------------------- clustering

def _seed(mesh: _Mesh, fr: dict, oriented: bool, counts: dict):
    """Deterministic seeding per number of sides: one class fitted to all faces, k-means, a class
    added at the worst face, ... up to ``counts[n]`` classes."""
    B = {}
    for k, idx in mesh.groups.items():
        _, A, nrm = fr[k]
        scale = (A ** 2).sum((1, 2))
        start = int(np.argmin(np.abs(scale - np.median(scale))))
        b = P.face_outline(A[start:start + 1] + 0.0, oriented)
        b = P.fit_canonical(A, nrm, np.zeros(len(A), np.int64), b, oriented, steps=3)
        b, _, D = _kmeans_group(A, nrm, b, oriented)
        while len(b) < min(counts.get(k, 1), len(idx)):
            w = int(np.argmax(D))
            b = np.concatenate([b, P.face_outline(A[w:w + 1], oriented)])
            b, _, D = _kmeans_group(A, nrm, b, oriented)
        B[k] = b
    return B


def _kmeans_group(A, nrm, b, oriented, max_iter: int = 30):
    """Lloyd iterations of eq. (2) in one group; empty classes dropped.  Returns b, labels, D."""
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


def _add_classes(mesh: _Mesh, fr: dict, B: dict, gap: np.ndarray, n_add: int, eps: float,
                 oriented: bool) -> dict:
    """Add up to n_add classes shaped like the worst faces (each in its own group), skipping faces
    congruent within the tolerance to a class just added."""
    B = {k: b.copy() for k, b in B.items()}
    pos = {}
    for k, idx in mesh.groups.items():
        pos.update({int(f): (k, i) for i, f in enumerate(idx)})
    added = 0
    new: dict = {}
    order = np.argsort(-gap, kind="stable")
    for f in order[: max(50, 20 * n_add)]:
        if gap[f] <= eps or added >= n_add:
            break
        k, i = pos[int(f)]
        _, A, nrm = fr[k]
        cand = P.face_outline(A[i:i + 1], oriented)
        if k > 3 and P.best_placement(A[i:i + 1], nrm[i:i + 1], cand, oriented)[2][0] > eps:
            continue  # not planar enough yet: a class of its own shape would not fit it either
        if k in new:
            nb = np.concatenate(new[k])
            Dm, _ = P.distance_matrix(_lift(cand), np.array([[0, 0, 1.0]]), nb, oriented)
            if Dm.min() < (2 * eps) ** 2:
                continue
        new.setdefault(k, []).append(cand)
        added += 1
    for k, lst in new.items():
        B[k] = np.concatenate([B[k]] + lst)
    return B


def _lift(B2: np.ndarray) -> np.ndarray:
    """(k, n, 2) -> (k, n, 3) in the z = 0 plane."""
    return np.concatenate([B2, np.zeros(B2.shape[:2] + (1,))], axis=2)


def _n_to_add(gap, eps, k, max_classes):
    over = int((gap > eps).sum())
    n = max(1, min(over // 20, max(1, k // 3)))
    return int(min(n, max_classes - k))


def clustering_only(V: np.ndarray, mesh: _Mesh, eps: float, oriented: bool = False,
                    max_classes: int = 10**6, deadline: Optional[float] = None,
                    max_work: Optional[float] = None, check: Optional[Callable] = None):
    """Classes needed at tolerance ``eps`` without moving any vertex (polygon faces).  A face whose
    own planar projection is already more than ``eps`` away (non-planar) can never be matched:
    returns None at once then, and when max_classes, the deadline or max_work come first.
    Returns (B dict, labels (m,), gap (m,))."""
    fr = mesh.frames(V)
    own = {k: P.face_outline(fr[k][1], oriented) for k in mesh.groups}
    lab_own = np.zeros(len(mesh.F), np.int64)
    for k, idx in mesh.groups.items():
        lab_own[idx] = np.arange(len(idx))
    gap_own, _, _ = _gaps(mesh, fr, own, lab_own, oriented)
    if gap_own.max() > eps:
        return None
    B = _seed(mesh, fr, oriented, {})
    while True:
        lab, _, _ = _assign(mesh, fr, B, oriented)
        gap, _, _ = _gaps(mesh, fr, B, lab, oriented)
        if gap.max() <= eps:
            return B, lab, gap
        if check is not None:
            check()
        k = _n_classes(B)
        if k >= max_classes or (deadline is not None and time.perf_counter() > deadline) \
                or (max_work is not None and k * len(mesh.F) > max_work):
            return None
        over = int((gap > eps).sum())
        n_add = int(min(max(1, min(over // 10, k // 2 + 1)), max_classes - k))
        B = _add_classes(mesh, fr, B, gap, n_add, eps, oriented)
        if _n_classes(B) == k:
            return None
        for g, idx in mesh.groups.items():
            _, A, nrm = fr[g]
            B[g], _, _ = _kmeans_group(A, nrm, B[g], oriented, max_iter=10)


# ---------------------------------------------------------------- the outer loop

#: minimax face weights (ours): the solve is least squares, the tolerance a max over faces.  A face
#: whose gap is past MINIMAX_FROM of the tolerance gets a matching weight growing to 1 + MINIMAX_GAIN
#: at the tolerance (and on, capped at MINIMAX_CAP); weights decay by MINIMAX_DECAY per iteration
#: when the face improves.  Only the in-plane part of the face's matching is weighted (the extra
#: weight keeps the face's present non-planarity in its target): pulling single faces planar only
#: pushes the twist onto their neighbours (on a grid that is not a conjugate net the twists of the
#: faces around a vertex sum to what the surface imposes).  Faces whose own non-planarity is past
#: MINIMAX_PLANARITY_GATE of the tolerance are not weighted: their shape is not what keeps them out.
#: The climb runs without them, the restart with them (the first restart; a second one without):
#: each alone is chaotic in the class count it ends with (saddle 9-13, dome 15-21 over the
#: variants tried), the pair was never worse than the climb alone on the ten meshes measured
#: (bench cases and five more: dome 27 -> 21, saddle 16 -> 11, jittered saddle 36 -> 14).
MINIMAX_FROM, MINIMAX_GAIN, MINIMAX_DECAY, MINIMAX_CAP = 0.6, 4.0, 0.7, 20.0
MINIMAX_PLANARITY_GATE = 0.7


def _minimax_weights(fw: np.ndarray, gap: np.ndarray, eps: float, planar: np.ndarray) -> np.ndarray:
    w = 1.0 + MINIMAX_GAIN * np.maximum(0.0, gap / eps - MINIMAX_FROM) / (1.0 - MINIMAX_FROM)
    w = np.where(planar > MINIMAX_PLANARITY_GATE * eps, 1.0, w)
    return np.clip(np.maximum(w, MINIMAX_DECAY * fw), 1.0, MINIMAX_CAP)



@dataclass
class _State:
    X: np.ndarray
    B: dict
    labels: np.ndarray
    max_gap: float
    max_dev: float
    custom: Optional[np.ndarray] = None   # (m,) bool: one-off panels (max_custom)


@dataclass
class _Run:
    V0: np.ndarray
    mesh: _Mesh
    opts: Options
    eps: float
    dev_limit: Optional[float]
    dev_target: np.ndarray
    proj: SurfaceProjector
    solver: GlobalSolver
    free: np.ndarray
    boundary: np.ndarray
    t0: float
    deadline: float
    progress: Optional[Callable]
    cancel: Optional[object]
    vertex_weight: np.ndarray
    anchor_weight: np.ndarray
    n0: np.ndarray
    face_weight: Optional[np.ndarray] = None   # (m,) minimax matching weights
    minimax: bool = False
    history: list = field(default_factory=list)
    iterations: int = 0
    cold_iterations: int = 0    # of the cold solve a warm start descends from (Result.holds)

    @property
    def alpha(self) -> float:
        return self.opts.closeness

    def check_cancel(self):
        raise_if_cancelled(self.cancel)

    def out_of_time(self) -> bool:
        return time.perf_counter() > self.deadline or self.iterations >= self.opts.max_iterations


def _better(cur: _State, best: _State, run: _Run) -> bool:
    def key(s):
        ok_dev = run.dev_limit is None or s.max_dev <= run.dev_limit
        reached = s.max_gap <= run.eps
        return (not ok_dev, not reached, _n_classes(s.B) if reached else 0, s.max_gap)
    return key(cur) < key(best)


def _iterate(run: _Run, st: _State, n_iter: int, stop_at_tol: bool = True, allow_add: bool = True,
             max_classes: Optional[int] = None, abort_above: Optional[float] = None,
             patience: int = 4):
    """Up to n_iter outer iterations from st.  Returns (best state, reached)."""
    opts, mesh = run.opts, run.mesh
    oriented = opts.oriented
    max_classes = opts.max_classes if max_classes is None else max_classes
    X, B = st.X.copy(), {k: b.copy() for k, b in st.B.items()}
    custom = np.zeros(len(mesh.F), bool) if st.custom is None else st.custom.copy()
    best = st
    since_add = 0
    recent: list = []
    fr = mesh.frames(X)
    lab, _, code = _assign(mesh, fr, B, oriented)
    B = _drop_empty(mesh, B, lab, custom)
    # tracked queries walk from their previous closest faces (``SurfaceProjector.closest``);
    # reported and certified deviations are measured exactly
    d2v, pv, _ = run.proj.closest(X, track="vertices", exact=True)
    for it in range(n_iter):
        run.check_cancel()
        if run.out_of_time():
            break
        run.iterations += 1
        # 1. one Lloyd pass: refit, reassign
        B = _fit(mesh, fr, lab, B, oriented, custom=custom)
        lab, _, code = _assign(mesh, fr, B, oriented)
        B = _drop_empty(mesh, B, lab, custom)
        # 2. placement + rotation toward the original normal
        T = _targets(mesh, fr, B, lab, code, oriented, custom)
        cen = _centroids(mesh, X)
        _, pc, nc = run.proj.closest(cen, track="centroids")
        m_i = _normals(mesh, X)
        for k, idx in mesh.groups.items():
            Tk = T[idx, :k]
            if opts.adaptive_pull:
                own = (m_i[idx] * run.n0[idx]).sum(1) < (m_i[idx] * nc[idx]).sum(1)
                nt = np.where(own[:, None], run.n0[idx], nc[idx])
                Tk = rotate_toward(Tk, m_i[idx], nt, adaptive_pull(m_i[idx], nt, opts.normal_pull))
            else:
                Tk = rotate_toward(Tk, m_i[idx], nc[idx], opts.normal_pull)
            if run.minimax:
                # the extra weight matches the in-plane shape only (the face's present
                # non-planarity, along the target's normal, is added to its target)
                fw = run.face_weight[idx]
                Xf = X[mesh.F[idx, :k]]
                h = ((Xf - Xf.mean(1, keepdims=True)) * m_i[idx][:, None, :]).sum(-1)
                nT = P.polygon_normals(Tk)
                nT *= np.where((nT * m_i[idx]).sum(1) < 0, -1.0, 1.0)[:, None]
                Tk = Tk + ((fw - 1) / fw)[:, None, None] * h[..., None] * nT[:, None, :]
            T[idx, :k] = Tk
        # 3. global solve
        tb = run.proj.closest_on_boundary(X[run.boundary]) if len(run.boundary) else None
        terms = SolveTerms(free=run.free, boundary=run.boundary, alpha=opts.closeness,
                           beta=opts.boundary, vertex_weight=run.vertex_weight,
                           face_weight=run.face_weight if run.minimax else np.ones(len(mesh.F)),
                           anchor_weight=run.anchor_weight,
                           anchor=run.V0)
        X = run.solver.solve(X, T, terms, pv, pc, tb)
        # 4. measure
        fr = mesh.frames(X)
        lab, _, code = _assign(mesh, fr, B, oriented)
        gap, _, _ = _gaps(mesh, fr, B, lab, oriented, custom)
        d2v, pv, _ = run.proj.closest(X, track="vertices")
        dev = np.sqrt(np.maximum(d2v, 0))
        max_gap, max_dev = float(gap.max()), float(dev.max())
        over = dev / (0.5 * run.dev_target)
        w = np.where(over > 1, over ** 2, 0)
        if opts.max_tilt > 0:
            nrm = _normals(mesh, X)
            tilt = np.degrees(np.arccos(np.clip((nrm * run.n0).sum(1), -1, 1)))
            bad = tilt > opts.max_tilt
            if bad.any():
                wt = np.zeros(len(X))
                Fb, sb = mesh.F[bad], mesh.sides[bad]
                vv = Fb[Fb >= 0]
                np.maximum.at(wt, vv, np.repeat(2.0 * tilt[bad] / opts.max_tilt, sb))
                w = np.maximum(w, wt * run.vertex_weight)
                run.anchor_weight = np.minimum(np.maximum(
                    run.anchor_weight, np.where(wt > 0, np.maximum(2 * run.anchor_weight, 0.5), 0)), 1e3)
        run.vertex_weight = np.minimum(np.maximum(run.vertex_weight, w), 1e4)
        if run.minimax:
            run.face_weight = _minimax_weights(run.face_weight, gap, run.eps, _planarity(mesh, X))
            run.face_weight[custom] = 1.0   # a one-off panel's gap is its planarity: pull it planar
        n_cls = _n_classes(B)
        run.history.append([run.iterations, n_cls, max_gap])
        if run.progress is not None:
            try:
                run.progress({"iteration": run.iterations, "classes": n_cls, "max_gap": max_gap,
                              "max_deviation": max_dev, "tolerance": run.eps,
                              "seconds": time.perf_counter() - run.t0})
            except Exception:  # a broken progress callback must not kill the run
                run.progress = None
        ok_dev = run.dev_limit is None or max_dev <= run.dev_limit
        cur = _State(X.copy(), {k: b.copy() for k, b in B.items()}, lab.copy(), max_gap, max_dev,
                     custom.copy())
        if _better(cur, best, run):
            best = cur
        if stop_at_tol and max_gap <= run.eps and ok_dev:
            return cur, True
        if abort_above is not None and it >= 3 and max_gap > abort_above:
            break
        recent.append(max_gap)
        since_add += 1
        if allow_add and since_add >= patience:
            stalled = recent[-1] > 0.97 * min(recent[:-patience + 1])
            if stalled or since_add > 30:
                if n_cls >= max_classes:
                    if since_add > 20:
                        break
                    continue
                gk = np.where(custom, 0.0, gap)   # one-off panels are no class's business
                B = _add_classes(mesh, fr, B, gk, _n_to_add(gk, run.eps, n_cls, max_classes),
                                 run.eps, oriented)
                if _n_classes(B) == n_cls:  # every face over the tolerance is still too far from planar
                    if since_add > 20:
                        break
                    continue
                lab, _, code = _assign(mesh, fr, B, oriented)
                B = _drop_empty(mesh, B, lab, custom)
                since_add = 0
                recent = []
    reached = best.max_gap <= run.eps and (run.dev_limit is None or best.max_dev <= run.dev_limit)
    return best, reached


#: the closeness of the planarity probe: weak, so that only the deviation budget holds a vertex
PROBE_CLOSENESS = 1e-3


def _planarity_probe(run: _Run, budget: float, iterations: int = 40, seconds: float = 1.5):
    """Can the faces that are further from planar than the tolerance be made planar within it
    while every vertex stays within ``budget`` of the surface?  A few global solves toward each
    face's own planar projection (no classes: the least any panel layout needs), the closeness
    grown where a vertex passes half the budget, as in the loop.  Returns None when they can (or
    no face is over), else (faces over, their max defect, the max defect reached, the max
    deviation then)."""
    mesh, eps = run.mesh, run.eps
    pl = _planarity(mesh, run.V0)
    over = pl > eps
    if not over.any():
        return None
    n_over, pl0 = int(over.sum()), float(pl.max())
    m = len(mesh.F)
    own = np.ones(m, bool)
    X = run.V0.copy()
    vw = np.ones(len(X))
    t_end = time.perf_counter() + seconds
    _, pv, _ = run.proj.closest(X, track="probe", exact=True)
    dev = np.zeros(len(X))
    for _ in range(iterations):
        run.check_cancel()
        T = np.zeros((m, P.MAX_SIDES, 3))
        _own_panels(mesh, mesh.frames(X), own, T)
        for k, idx in mesh.groups.items():
            T[idx, k:] = T[idx, :1]
        _, pc, _ = run.proj.closest(_centroids(mesh, X), track="probe centroids")
        tb = run.proj.closest_on_boundary(X[run.boundary]) if len(run.boundary) else None
        terms = SolveTerms(free=run.free, boundary=run.boundary, alpha=PROBE_CLOSENESS,
                           beta=run.opts.boundary, vertex_weight=vw, face_weight=np.ones(m),
                           anchor_weight=np.zeros(len(X)), anchor=run.V0)
        X = run.solver.solve(X, T, terms, pv, pc, tb)
        d2, pv, _ = run.proj.closest(X, track="probe")
        dev = np.sqrt(np.maximum(d2, 0))
        pl = _planarity(mesh, X)
        if pl.max() <= eps and dev.max() <= budget:
            return None
        ov = dev / (0.5 * budget)
        vw = np.minimum(np.maximum(vw, np.where(ov > 1, ov ** 2 / PROBE_CLOSENESS, 0)), 1e6)
        if time.perf_counter() > t_end:
            break
    return n_over, pl0, float(pl.max()), float(dev.max())


def _restarts(run: _Run, start: _State, best: _State, n: int) -> _State:
    """As the triangle engine: re-run from the start with a more patient schedule, capped at one
    class fewer than the best so far and at 1.5x the iterations the first run needed; keep it only
    when it reaches the tolerance with fewer classes.  The first restart runs with the minimax
    face weights (``_minimax_weights``), a second one without; the merge pass then goes on with
    the weighting of the state kept."""
    first_iters = max(20, run.iterations)
    weights, anchors = run.vertex_weight.copy(), run.anchor_weight.copy()
    fweights, mode = run.face_weight.copy(), run.minimax
    for i in range(n):
        if _n_classes(best.B) <= len(run.mesh.groups) or run.out_of_time():
            break
        run.vertex_weight = np.ones_like(weights)
        run.anchor_weight = np.zeros_like(anchors)
        run.face_weight = np.ones_like(fweights)
        run.minimax = i % 2 == 0
        alt, ok = _iterate(run, start, int(1.5 * first_iters), max_classes=_n_classes(best.B) - 1,
                           patience=4 + 2 * (i + 1))
        if ok and _n_classes(alt.B) < _n_classes(best.B):
            best, weights, anchors = alt, run.vertex_weight.copy(), run.anchor_weight.copy()
            fweights, mode = run.face_weight.copy(), run.minimax
    run.vertex_weight, run.anchor_weight = weights, anchors
    run.face_weight, run.minimax = fweights, mode
    return best


def _merge_pass(run: _Run, st: _State, max_failures: Optional[int] = None) -> _State:
    """Try to remove classes (most promising first: the worst member's RMS distance to its
    second-best class), re-optimize briefly, keep each removal while the tolerance holds; stop
    after ``max_failures`` failed removals (default ``merge_trials``)."""
    mesh, oriented = run.mesh, run.opts.oriented
    failed: list = []
    max_failures = run.opts.merge_trials if max_failures is None else max_failures
    while _n_classes(st.B) > len(mesh.groups) and not run.out_of_time() \
            and len(failed) < max_failures:
        fr = mesh.frames(st.X)
        cands = []
        for k, idx in mesh.groups.items():
            b = st.B[k]
            if len(b) < 2:
                continue
            _, A, nrm = fr[k]
            mem = np.ones(len(idx), bool) if st.custom is None else ~st.custom[idx]
            Dm, _ = P.distance_matrix(A[mem], nrm[mem], b, oriented)
            lab = st.labels[idx][mem]
            Dm[np.arange(len(lab)), lab] = np.inf
            second = np.sqrt(Dm.min(1) / k)
            score = np.zeros(len(b))
            np.maximum.at(score, lab, second)
            cands += [(float(score[j]), k, int(j)) for j in range(len(b)) if score[j] < 4 * run.eps]
        cands = [c for c in sorted(cands)
                 if not any(c[1] == fk and np.allclose(st.B[c[1]][c[2]], fb, atol=1e-3 * run.eps)
                            for fk, fb in failed)]
        if not cands:
            break
        _, k, j = cands[0]
        B2 = {g: b for g, b in st.B.items()}
        B2[k] = np.delete(st.B[k], j, axis=0)
        trial = _State(st.X, B2, np.zeros_like(st.labels), np.inf, st.max_dev, st.custom)
        new, reached = _iterate(run, trial, 15, stop_at_tol=True, allow_add=False,
                                max_classes=_n_classes(B2), abort_above=2.0 * run.eps)
        if reached and _n_classes(new.B) <= _n_classes(B2):
            st = new
        else:
            failed.append((k, st.B[k][j].copy()))
    return st


def _custom_pass(run: _Run, st: _State) -> _State:
    """Spend the one-off panel budget (``max_custom``) on the smallest classes when that removes
    them (as the triangle engine does): their faces become custom panels, each cut to its own
    planar projection (its gap is its planarity defect, pulled within the tolerance by the solve
    like any face), and the rest is re-optimized briefly; kept while the tolerance holds."""
    mesh = run.mesh
    m = len(mesh.F)
    custom = np.zeros(m, bool) if st.custom is None else st.custom.copy()
    budget = run.opts.max_custom - int(custom.sum())
    while budget > 0 and not run.out_of_time():
        best = None
        for k, idx in mesh.groups.items():
            if len(st.B[k]) < 2:       # a group keeps one class (new faces need somewhere to go)
                continue
            mem = idx[~custom[idx]]
            cnt = np.bincount(st.labels[mem], minlength=len(st.B[k]))
            j = int(np.argmin(cnt))
            if best is None or cnt[j] < best[0]:
                best = (int(cnt[j]), k, j)
        if best is None or best[0] > budget:
            break
        n_j, k, j = best
        idx = mesh.groups[k]
        c2 = custom.copy()
        c2[idx[(st.labels[idx] == j) & ~custom[idx]]] = True
        B2 = {g: b for g, b in st.B.items()}
        B2[k] = np.delete(st.B[k], j, axis=0)
        trial = _State(st.X, B2, np.zeros_like(st.labels), np.inf, st.max_dev, c2)
        new, reached = _iterate(run, trial, 8, stop_at_tol=True, allow_add=False,
                                max_classes=_n_classes(B2))
        if not reached or _n_classes(new.B) > _n_classes(B2):
            break
        budget -= n_j
        st, custom = new, new.custom.copy()
    return st


def certify(X: np.ndarray, mesh: _Mesh, B: dict, oriented: bool, candidates: int = 4,
            custom: Optional[np.ndarray] = None):
    """Every face's gap from the final geometry: among its ``candidates`` nearest classes by D
    (same number of sides), the one whose best placement over all allowed correspondences has the
    smallest max vertex distance (a ``custom`` face: its own planar projection, the gap its
    planarity defect).  Returns labels (m,) local to the face's group, panels (m, 8, 3) (NaN
    padding), gap (m,), mirrored (m,)."""
    m = len(mesh.F)
    fr = mesh.frames(X)
    lab = np.zeros(m, np.int64)
    gap = np.full(m, np.inf)
    T = np.full((m, P.MAX_SIDES, 3), np.nan)
    mir = np.zeros(m, bool)
    for k, idx in mesh.groups.items():
        c, A, nrm = fr[k]
        Dm, _ = P.distance_matrix(A, nrm, B[k], oriented)
        kc = min(candidates, len(B[k]))
        cand = np.argsort(Dm, axis=1, kind="stable")[:, :kc]
        bg = np.full(len(idx), np.inf)
        for r in range(kc):
            lr = cand[:, r]
            Q, _, g, _, mi = P.best_placement(A, nrm, B[k][lr], oriented, minmax=True)
            better = g < bg - 1e-15 * (1 + bg) if r else np.ones(len(idx), bool)
            bg[better] = g[better]
            sel = idx[better]
            lab[sel] = lr[better]
            T[sel, :k] = Q[better] + c[better, None, :]
            mir[sel] = mi[better]
        gap[idx] = bg
    _own_panels(mesh, fr, custom, T, gap, mir)
    return lab, T, gap, mir


def _local_edge_length(V, F, sides) -> np.ndarray:
    he, _ = polygon_half_edges(F, sides)
    ln = np.linalg.norm(V[he[:, 0]] - V[he[:, 1]], axis=1)
    s = np.bincount(he.reshape(-1), weights=np.repeat(ln, 2), minlength=len(V))
    c = np.bincount(he.reshape(-1), minlength=len(V))
    return np.where(c > 0, s / np.maximum(c, 1), np.inf)


def _measure(run: _Run, X: np.ndarray, B: dict) -> _State:
    """A state with nearest-class labels and its max gap and deviation measured."""
    fr = run.mesh.frames(X)
    lab, _, _ = _assign(run.mesh, fr, B, run.opts.oriented)
    gap, _, _ = _gaps(run.mesh, fr, B, lab, run.opts.oriented)
    d2, _, _ = run.proj.closest(X)
    return _State(X, B, lab, float(gap.max()), float(np.sqrt(max(float(d2.max()), 0.0))))


def _warm_state(run: _Run, initial, warnings: list) -> Optional[_State]:
    """The state of a previous polygon Result of the same mesh (vertices, classes), or None: with
    a warning when it is not of this mesh, silently when it has more classes than now allowed or
    no class for some number of sides (solved from the start then)."""
    mesh = run.mesh
    X = previous_vertices(initial, run.V0, mesh.F, sides=mesh.sides, what="polygon mesh",
                          warnings=warnings)
    if X is None or looser_than_failed(initial, run.eps, warnings):
        return None
    rep = [c for c in initial.classes if not getattr(c, "custom", False)]
    if not rep or len(rep) > run.opts.max_classes:
        return None
    B: dict = {}
    for c in rep:
        o = np.asarray(c.outline, float)
        if o.ndim == 2 and o.shape[1] == 2 and len(o) in mesh.groups:
            B.setdefault(len(o), []).append(o)
    if set(B) != set(mesh.groups):
        return None
    B = {k: P.centred(np.asarray(v)) for k, v in B.items()}
    X = np.where(run.free[:, None], X, run.V0)     # pinned vertices are where they were
    holds = getattr(initial, "holds", None)
    carry_holds(run, holds)
    run.cold_iterations = cold_iterations(initial, holds)
    return _measure(run, X, B)


def discretize_polygons(vertices, faces, *, progress: Optional[Callable] = None, cancel=None,
                        max_faces: Optional[int] = None, options=None,
                        initial: Optional[Result] = None, **kwargs) -> Result:
    """Move the vertices so every face (3..8 sides) is congruent to one of a few planar canonical
    polygons with the same number of sides.

    vertices : (n, 3) float; faces : list of polygons (lists of 3..8 vertex indices) or an (m, k)
    array padded with -1.  Options as for ``discretize`` (``polygons`` is implied).
    initial  : a previous polygon Result of the same mesh (e.g. at another tolerance, a slider
               step): the run starts from its vertices and classes, skips clustering alone and the
               restart, and ends its merge pass at the first failed removal; a converged result of
               the very same options is returned again at once (certified anew)
    Returns a Result with ``faces`` (m, 8) padded with -1 and ``sides`` (m,), ``panels`` (m, 8, 3)
    padded with NaN, ``planarity`` (m,); ``stats["converged"]`` only when every certified gap is
    within the tolerance (and the deviation within max_deviation when given).
    """
    kwargs.pop("quads", None)
    opts = parse_options(options, **kwargs)
    t0 = time.perf_counter()
    vp = validate_mesh(vertices, faces, polygons=True, max_faces=max_faces)
    warnings = list(vp.warnings)
    V0, F, sides = vp.vertices, vp.faces, vp.sides
    mesh = _Mesh.of(F, sides)
    n, m = len(V0), len(F)
    used = np.zeros(n, bool)
    used[F[F >= 0]] = True
    diag = bbox_diagonal(V0[used])
    eps, dev_limit = model_lengths(opts, diag)
    dev_target = dev_limit if dev_limit is not None else 2.0 * eps
    if dev_limit is None:
        # a non-planar face cannot become planar without its vertices leaving the surface by
        # about its planarity defect: the deviation target of a vertex is at least twice the
        # largest original defect of its faces (else the closeness term fights planarity)
        pl0 = _planarity(_Mesh.of(F, sides), V0)
        pv = np.zeros(n)
        np.maximum.at(pv, F[F >= 0], np.repeat(pl0, sides))
        dev_target = np.maximum(dev_target, 2.0 * pv)
    dev_target = np.minimum(dev_target, 0.1 * _local_edge_length(V0, F, sides))

    tris, _ = fan_triangles(F, sides)
    proj = SurfaceProjector(V0, tris)
    pinned, boundary = pinned_and_boundary(V0, used, proj, opts, warnings)
    areas = np.zeros(m)
    for k, idx in mesh.groups.items():
        areas[idx] = P.polygon_areas(V0[F[idx, :k]])
    run = _Run(V0=V0, mesh=mesh, opts=opts, eps=eps, dev_limit=dev_limit, dev_target=dev_target,
               proj=proj, solver=GlobalSolver(n, F, areas, sides=sides), free=~pinned, boundary=boundary,
               t0=t0, deadline=t0 + opts.time_limit, progress=progress, cancel=cancel,
               vertex_weight=np.ones(n), anchor_weight=np.zeros(n), n0=_normals(mesh, V0),
               face_weight=np.ones(m))

    warm = _warm_state(run, initial, warnings) if initial is not None else None
    # faces further from planar than the tolerance: first whether they can be made planar at all
    # within the deviation budget (else the class search cannot succeed; say so in seconds)
    budget = dev_limit if dev_limit is not None else 2.0 * eps
    probe = _planarity_probe(run, budget) if warm is None else None
    if probe is not None:
        pct = 100.0 / diag
        n_over, pl0, pl1, dev1 = probe
        layout = "quad" if set(mesh.groups) == {4} else "polygon"
        warnings.append(
            f"{n_over} faces are up to {pl0 * pct:.2g}% of the diagonal from planar; this "
            f"{layout} layout cannot be made planar within {budget * pct:.2g}% deviation "
            f"(planarizing alone, without classes, reached {pl1 * pct:.2g}% at {dev1 * pct:.2g}% "
            "deviation): raise the tolerance or max_deviation, or re-mesh along curvature lines")
    baseline = None if warm is not None or probe is not None else \
        clustering_only(V0, mesh, eps, opts.oriented, max_classes=opts.max_classes,
                        deadline=t0 + min(0.25 * opts.time_limit, 30.0), max_work=2e6,
                        check=run.check_cancel)
    max_classes = opts.max_classes if baseline is None else max(len(mesh.groups),
                                                                _n_classes(baseline[0]) - 1)
    fr = mesh.frames(V0)
    counts = {k: max(1, int(round(opts.classes * len(idx) / m))) for k, idx in mesh.groups.items()}
    B = _seed(mesh, fr, opts.oriented, counts)
    lab0, _, _ = _assign(mesh, fr, B, opts.oriented)
    gap0, _, _ = _gaps(mesh, fr, B, lab0, opts.oriented)
    st = _State(V0.copy(), B, lab0, float(gap0.max()), 0.0)
    run.history.append([0, _n_classes(B), st.max_gap])
    if progress is not None:
        progress({"iteration": 0, "classes": _n_classes(B), "max_gap": st.max_gap,
                  "max_deviation": 0.0, "tolerance": eps, "seconds": time.perf_counter() - t0})
    reached = st.max_gap <= eps
    start = st
    if warm is not None:
        # a slider step: from the previous answer (at once when it is the answer again)
        st = warm
        reached = st.max_gap <= eps and (dev_limit is None or st.max_dev <= dev_limit)
        if not (reached and same_request(opts, initial)):
            if not reached:
                st, reached = _iterate(run, st, opts.max_iterations, max_classes=opts.max_classes)
            if reached and opts.merge:
                st = _merge_pass(run, st, max_failures=1)
    elif not reached and probe is None and (baseline is None
                                             or _n_classes(baseline[0]) > len(mesh.groups)):
        st, reached = _iterate(run, st, opts.max_iterations, max_classes=max_classes)
    if warm is None and reached and opts.restarts and _n_classes(st.B) > len(mesh.groups):
        st = _restarts(run, start, st, opts.restarts)
    fell_back = False
    if not reached and baseline is not None:
        st = _State(V0.copy(), baseline[0], baseline[1], float(baseline[2].max()), 0.0)
        reached = fell_back = True
    if reached and opts.merge and warm is None:
        st = _merge_pass(run, st)
    if reached and opts.max_custom > 0:
        st = _custom_pass(run, st)
    if fell_back:
        nb = _n_classes(baseline[0])
        if _n_classes(st.B) < nb:
            warnings.append(f"clustering alone needs {nb} classes and the optimizer found no fewer; "
                            f"merging from there reached {_n_classes(st.B)}")
        else:
            warnings.append(f"clustering alone needs {nb} classes; the optimizer did not find "
                            "fewer, so no vertex was moved")

    # certification from the final geometry
    X = st.X
    custom = np.zeros(m, bool) if st.custom is None else st.custom
    lab, panels, gaps, mirrored = certify(X, mesh, st.B, opts.oriented, custom=custom)
    d2, _, _ = proj.closest(X)
    dev = np.sqrt(np.maximum(d2, 0))
    dev[~used] = 0.0
    planar = _planarity(mesh, X)
    max_gap, max_dev = float(gaps.max()), float(dev.max())
    converged = max_gap <= eps * (1 + 1e-9) and (dev_limit is None or max_dev <= dev_limit * (1 + 1e-9))

    # classes: sorted by count (C00 the most used); ties by sides then position
    entries = []
    for k, idx in sorted(mesh.groups.items()):
        cnt = np.bincount(lab[idx[~custom[idx]]], minlength=len(st.B[k]))
        for j in range(len(st.B[k])):
            if cnt[j] > 0:
                entries.append((-int(cnt[j]), k, j))
    entries.sort()
    gid = {}
    classes = []
    outlines = {k: P.normal_form(b, opts.oriented) for k, b in st.B.items()}
    for i, (negc, k, j) in enumerate(entries):
        gid[(k, j)] = i
        sel = (sides == k) & (lab == j) & ~custom
        classes.append(CanonicalClass(id=i, outline=outlines[k][j], count=-negc,
                                      mirrored=int((mirrored & sel).sum())))
    final = np.asarray([gid[(int(sides[f]), int(lab[f]))] if not custom[f] else -1
                        for f in range(m)], np.int64)
    n_classes = len(classes)
    # one-off panels: each its own class, cut to its face's planar projection
    for f in np.nonzero(custom)[0]:
        k = int(sides[f])
        o = P.normal_form(P.planar_coords(X[F[f:f + 1, :k]]), opts.oriented)[0]
        final[f] = len(classes)
        classes.append(CanonicalClass(id=len(classes), outline=o, count=1, mirrored=0, custom=True))
    n1 = _normals(mesh, X)
    normal_change = np.degrees(np.arccos(np.clip((run.n0 * n1).sum(1), -1, 1)))
    measured = measured_stats(eps, dev_limit, diag, gaps, dev, used, normal_change)
    if not converged:
        if time.perf_counter() > run.deadline:
            warnings.append(f"time limit of {opts.time_limit:g} s reached before the tolerance; "
                            "returning the best result so far")
        elif _n_classes(st.B) >= opts.max_classes:
            warnings.append(f"max_classes ({opts.max_classes}) reached before the tolerance")
        warnings += unmet_limits(measured)
    pct = 100.0 / diag
    stats = {
        **measured,
        "max_planarity": float(planar.max()), "max_planarity_percent": float(planar.max()) * pct,
        "mean_planarity": float(planar.mean()),
        "classes": n_classes, "custom_panels": int(custom.sum()), "faces": m,
        "vertices": n, "iterations": run.iterations, "converged": bool(converged),
        "seconds": time.perf_counter() - t0, "history": run.history, "oriented": opts.oriented,
        "polygons": True,
        "faces_by_sides": {str(k): int(len(idx)) for k, idx in sorted(mesh.groups.items())},
        "baseline_classes": None if baseline is None else _n_classes(baseline[0]),
        "warm_start": warm is not None,
        "options": opts.to_dict(),
    }
    return Result(vertices=X, faces=F, labels=final, classes=classes, panels=panels,
                  mirrored=mirrored, gaps=gaps, deviation=dev, stats=stats, warnings=warnings,
                  original_vertices=V0, sides=sides, planarity=planar,
                  holds={"vertex": run.alpha * run.vertex_weight,
                         "anchor": run.alpha * run.anchor_weight, "target": run.dev_target,
                         "iterations": run.cold_iterations or run.iterations})
