"""The local/global iteration of section 4, and the measurements every pass shares.

One outer iteration, written once for both face models (``faces.Triangles``, ``faces.Polygons``):
  1. one Lloyd pass of eq. (2): refit the canonical panels (generalized Procrustes), reassign
     every face to its nearest class (exact: branch and bound, ``assign.ClassIndex``, or the
     pruned search of ``polygons.nearest_class``).  The faces are reassigned after the refit as
     well as after the solve (the counts are steadier under a rescaling);
  2. place every canonical panel on its face by the best rigid motion (eq. 1) and rotate it
     toward the original normal (section 3.2; ``adaptive_pull`` turns tilting faces back harder);
  3. one global sparse solve (``solve.GlobalSolver``) for new vertex positions;
  4. measure: max panel gap, deviation from the original, normal change; raise the closeness of
     vertices that near their deviation target or whose faces tilt; near the tolerance, weigh
     the faces still over it more in the next solve (the tolerance is a max, the solve a sum:
     the face model's ``reweigh``); when progress stalls, add classes at the worst faces.

Which passes run, in which order and why, is ``schedule.py``; building the Result is
``pipeline.py``.  Everything here works on plain arrays.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from .options import Options
from .solve import GlobalSolver, SolveTerms, SurfaceProjector

#: past this many vertices grown closeness weights are rounded to powers of two, so the system
#: is refactored only when a weight doubles (the factorization dominates an iteration there);
#: below it they are not: rounding costs classes there (docs/engine.md)
QUANTIZE_WEIGHTS_ABOVE = 30_000
#: iterations a stalled loop goes on when no face over the tolerance can seed a class (a polygon
#: further from planar than the tolerance: a class of its own shape would not fit it either)
NO_SEED_WAIT = 20


class Cancelled(Exception):
    """Raised when the caller's cancel event is set during a run."""


def raise_if_cancelled(cancel) -> None:
    """Raise Cancelled when ``cancel`` (a threading.Event-like object, or a callable returning
    True) says so."""
    if cancel is None:
        return
    if (cancel() if callable(cancel) and not hasattr(cancel, "is_set") else cancel.is_set()):
        raise Cancelled("cancelled")


@dataclass
class State:
    """A candidate answer: positions, classes, labels, and what was measured on them."""
    X: np.ndarray
    b: object               # the classes (the face model's: ``faces``)
    labels: np.ndarray
    custom: np.ndarray  # (m,) bool
    max_gap: float
    max_dev: float
    max_normal: float = 0.0   # degrees, largest change of a face normal from the original
    iteration: int = 0        # the engine iteration that produced it (0: before any solve)

    @property
    def k(self) -> int:
        return len(self.b)


@dataclass
class Engine:
    """What every pass shares: the input and its face model (``faces``), the options in model
    units, the solver and the bookkeeping (iterations, history, time, cancellation)."""
    V0: np.ndarray
    model: object           # faces.Triangles or faces.Polygons
    opts: Options
    eps: float
    dev_limit: Optional[float]
    dev_target: np.ndarray  # (n,) per-vertex deviation target (model units)
    normal_limit: float     # degrees: no returned state turns a face further than this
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
    n0: np.ndarray          # (m, 3) original face normals
    diag: float = 1.0       # the bounding-box diagonal of the used vertices
    used: Optional[np.ndarray] = None   # (n,) bool: the vertices some face uses
    history: list = field(default_factory=list)
    iterations: int = 0
    pass_name: str = "climb"
    #: the classes of the smallest-gap state that broke a limit (normal change, deviation): the
    #: guard refits them on the undisturbed surface when no admissible state reached the tolerance
    rejected_b: Optional[object] = None
    rejected_gap: float = np.inf
    #: the closeness weight of the running pass (None: ``opts.closeness``); a looser pass lowers
    #: it, and vertices that near their deviation target are still held as hard as at
    #: ``opts.closeness`` (``_adapt_weights``)
    closeness: Optional[float] = None
    #: vertices past this share of their deviation target are held closer (``_adapt_weights``)
    hold_from: float = 0.5
    #: faces turned past this share of ``max_tilt`` hold their vertices (``_adapt_weights``)
    tilt_hold_from: float = 1.0
    #: a warm start: the iterations of the cold solve it descends from (0: a cold solve)
    cold_iterations: int = 0

    @property
    def F(self) -> np.ndarray:
        return self.model.F

    @property
    def dev_budget(self) -> float:
        """The deviation a result may use: ``max_deviation`` when given, else twice the
        tolerance (the bench's 'budget' column is max deviation / this)."""
        return self.dev_limit if self.dev_limit is not None else 2.0 * self.eps

    @property
    def alpha(self) -> float:
        return self.opts.closeness if self.closeness is None else self.closeness

    def check_cancel(self):
        raise_if_cancelled(self.cancel)

    def out_of_time(self) -> bool:
        return time.perf_counter() > self.deadline or self.iterations >= self.opts.max_iterations

    def seconds(self) -> float:
        return time.perf_counter() - self.t0

    def admissible(self, s: State) -> bool:
        """Within the deviation limit (when given) and the normal-change limit."""
        return (self.dev_limit is None or s.max_dev <= self.dev_limit) and \
            s.max_normal <= self.normal_limit

    def reached(self, s: State) -> bool:
        return s.max_gap <= self.eps and self.admissible(s)

    def better(self, cur: State, best: State) -> bool:
        """Admissible states first, then fewer classes at the tolerance, then the smaller gap."""
        def key(s):
            ok = self.admissible(s)
            r = s.max_gap <= self.eps
            return (not ok, not r, s.k if r else 0, s.max_gap)
        return key(cur) < key(best)

    def record(self, k: int, max_gap: float, max_dev: float) -> None:
        self.history.append([self.iterations, k, max_gap])
        if self.progress is not None:
            try:
                self.progress({"iteration": self.iterations, "classes": k, "max_gap": max_gap,
                               "max_deviation": max_dev, "tolerance": self.eps,
                               "seconds": self.seconds(), "pass": self.pass_name})
            except Exception:  # a broken progress callback must not kill the run
                self.progress = None


def normal_change(n0: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(m,) degrees between each face's current unit normal and its original normal."""
    return np.degrees(np.arccos(np.clip((normals * n0).sum(1), -1, 1)))


def measure(eng: Engine, st: State) -> State:
    """The same state with its gap, deviation and normal change measured (labels: nearest)."""
    lab, gap, fr, _ = eng.model.evaluate(st.X, st.b, st.custom, hint=st.labels)
    d2, _, _ = eng.proj.closest(st.X)
    return State(st.X, st.b, np.where(st.custom, 0, lab), st.custom, float(gap.max()),
                 float(np.sqrt(max(float(d2.max()), 0.0))),
                 float(normal_change(eng.n0, fr.normals).max()), st.iteration)


def iterate(eng: Engine, st: State, n_iter: int, *, stop_at_tol: bool = True,
            allow_add: bool = True, max_classes: Optional[int] = None,
            abort_above: Optional[float] = None, patience: int = 3, cap_wait: int = 20,
            stop_when: Optional[Callable[[State, int], bool]] = None,
            on_add: Optional[Callable[[State], None]] = None,
            warm: bool = False) -> tuple[State, bool]:
    """Run up to n_iter outer iterations from state st.  Returns (best state, reached).
    ``warm``: the climb of a warm start, which adds classes for the faces over the tolerance
    in batches (``n_to_add``).

    ``abort_above``: give up (a merge trial) when the gap is still above this after 3 iterations,
    or has stopped falling.  ``cap_wait``: iterations a stalled loop at ``max_classes`` (or one
    that can add no class) goes on before it gives up.  ``stop_when(state, iteration)`` ends the
    loop early (the schedule's diagnosis of a tolerance out of reach); ``on_add(state)`` sees the
    state before each class addition (the schedule keeps them as restart points)."""
    opts = eng.opts
    model = eng.model
    m = model.m
    max_classes = opts.max_classes if max_classes is None else max_classes
    X, b, custom = st.X.copy(), st.b, st.custom.copy()
    keep = ~custom
    best = st
    since_add = 0
    recent: list = []
    before = st.max_gap     # the gap before the last addition (the start's: measured, or inf)
    focus = np.ones(m)   # per-face matching weights of the min-max step (``faces``: reweigh)
    fr = model.frames(X)
    lab, code = model.assign(fr, b, st.labels)
    # tracked queries (vertices, centroids) walk from their previous closest faces; reported
    # and certified deviations are measured exactly (``measure``, the face model's ``certify``)
    d2v, pv, _ = eng.proj.closest(X, track="vertices", exact=True)
    for it in range(n_iter):
        eng.check_cancel()
        if eng.out_of_time():
            break
        eng.iterations += 1
        # 1. one Lloyd pass of eq. (2): refit the canonical panels, reassign
        if keep.any():
            b = model.fit(fr, lab, b, keep, code)
            lk, ck = model.assign(fr, b, lab, keep)
            used = model.used(lk, b)
            if len(used) < len(b):  # a class lost all its faces
                remap = -np.ones(len(b), np.int64)
                remap[used] = np.arange(len(used))
                b, lk = model.take(b, used), remap[lk]
            lab = np.zeros(m, np.int64)
            code = np.zeros(m, np.int64)
            lab[keep], code[keep] = lk, ck
        # 2. placement (eq. 1) + rotation toward the original normal (section 3.2)
        # (the reported normal change is against the face's own original normal: the adaptive
        # pull turns a face there when it has turned away from it, else toward the closest
        # point's normal)
        _, pc, nc = eng.proj.closest(fr.centroids, track="centroids")
        targets = model.targets(fr, b, lab, code, keep, eng.n0, nc, opts, focus, X)
        # 3. global solve
        tb = eng.proj.closest_on_boundary(X[eng.boundary]) if len(eng.boundary) else None
        terms = SolveTerms(free=eng.free, boundary=eng.boundary, alpha=eng.alpha,
                           beta=opts.boundary, vertex_weight=eng.vertex_weight,
                           face_weight=model.face_weight(custom, focus),
                           anchor_weight=eng.anchor_weight, anchor=eng.V0)
        X = eng.solver.solve(X, targets, terms, pv, pc, tb)
        # 4. measure: gap of the best placement of each face's nearest class
        lab, gap, fr, code = model.evaluate(X, b, custom, hint=lab, eps=eng.eps)
        lab = np.where(custom, 0, lab)
        d2v, pv, _ = eng.proj.closest(X, track="vertices")
        dev = np.sqrt(np.maximum(d2v, 0))
        tilt = normal_change(eng.n0, fr.normals)
        max_gap, max_dev, max_normal = float(gap.max()), float(dev.max()), float(tilt.max())
        _adapt_weights(eng, dev, tilt)
        focus = model.reweigh(focus, gap, eng.eps, fr, X)
        eng.record(len(b), max_gap, max_dev)
        cur = State(X.copy(), b, lab.copy(), custom.copy(), max_gap, max_dev, max_normal,
                    eng.iterations)
        if eng.better(cur, best):
            best = cur
        if not eng.admissible(cur) and cur.max_gap < eng.rejected_gap:
            eng.rejected_b, eng.rejected_gap = cur.b, cur.max_gap
        if stop_at_tol and eng.reached(cur):
            return cur, True
        recent.append(max_gap)
        if abort_above is not None and it >= 2:
            if max_gap > abort_above or (len(recent) >= 4 and recent[-1] > 0.98 * min(recent[:-2])):
                break
        if stop_when is not None and stop_when(cur, it):
            break
        # stall detection (section 4): add classes at the worst faces
        # (a state within the tolerance that breaks a limit, e.g. tilted faces, is not helped
        # by more classes: its weights grow instead)
        since_add += 1
        if allow_add and since_add >= patience and max_gap > eng.eps:
            if stalled(recent, patience, before) or since_add > 30:
                if len(b) >= max_classes:
                    if since_add > cap_wait:
                        break
                    continue
                if on_add is not None:
                    on_add(cur)
                n_add = n_to_add(gap, eng.eps, len(b), max_classes, warm=warm)
                b2 = model.add_classes(fr, b, gap, n_add, eng.eps, custom)
                if len(b2) == len(b):
                    # no face over the tolerance can seed a class (polygons not planar enough
                    # yet): the solve goes on planarizing them, for up to NO_SEED_WAIT iterations
                    if since_add > NO_SEED_WAIT:
                        break
                    continue
                b = b2
                lab, code = model.assign(fr, b, lab)
                lab = np.where(custom, 0, lab)
                since_add = 0
                recent = []
                before = max_gap
    return best, eng.reached(best)


def stalled(recent: list, patience: int, before: float) -> bool:
    """Whether the gap made less than 3% progress over the last ``patience`` iterations: the
    last gap (of ``recent``, the gaps since the last addition) against the smallest before them,
    and with ``patience`` 1 against ``before``, the gap before that addition, too."""
    prior = recent[:1 - patience] if patience > 1 else [before] + recent[:-1]
    return recent[-1] > 0.97 * min(prior)


def _adapt_weights(eng: Engine, dev: np.ndarray, tilt: np.ndarray) -> None:
    """Bounded deviation and no jagged panels (ours): vertices past ``hold_from`` (half) of their
    deviation target are held closer to the surface; faces turned past max_tilt degrees (times
    ``tilt_hold_from``) hold their vertices closer and stop sliding (on a rough surface a vertex
    that slides onto other facets tilts its faces while staying on the surface).  Weights only
    grow within a run of passes."""
    opts = eng.opts
    # weights are relative to the running pass's closeness: in a looser pass (eng.closeness
    # below opts.closeness) a vertex that nears its target is held as hard as at opts.closeness
    r = opts.closeness / eng.alpha if eng.alpha > 0 else 1.0
    over = dev / (eng.hold_from * eng.dev_target)
    w = np.where(over > 1, r * over ** 2, 0)
    if opts.max_tilt > 0:
        bad = tilt > eng.tilt_hold_from * opts.max_tilt
        if bad.any():
            wt = np.zeros(len(dev))
            verts, count = eng.model.corners(bad)
            np.maximum.at(wt, verts, np.repeat(2.0 * tilt[bad] / opts.max_tilt, count))
            w = np.maximum(w, wt * eng.vertex_weight)
            aw = eng.anchor_weight
            grown = np.where(wt > 0, np.maximum(2 * aw, 0.5 * r), 0)
            eng.anchor_weight = np.minimum(np.maximum(aw, grown), r * 2.0 ** 10)
    # weights move in powers of two: the system matrix (and its factorization) changes only when
    # a weight doubles, not at every iteration
    if len(dev) > QUANTIZE_WEIGHTS_ABOVE:
        w = np.where(w > 1, 2.0 ** np.floor(np.log2(np.maximum(w, 1.0))), 0.0)
    eng.vertex_weight = np.minimum(np.maximum(eng.vertex_weight, w), r * 2.0 ** 14)


#: a stall with the max gap below this multiple of the tolerance adds one class (near the
#: tolerance bulk additions overshoot; the measurements behind this and the next two values are
#: in docs/engine.md)
NEAR_ONE_AT_A_TIME = 1.5
#: past this many faces classes are added in bulk near the tolerance too (an added class costs
#: several iterations there)
NEAR_MAX_FACES = 60_000
#: a warm start's climb (a slider step) adds a class per face over the tolerance (faces
#: congruent to one just added share it), at most this share of the classes there are: it
#: starts from a good state and answers a step in as few iterations as it can
WARM_ADD_SHARE = 1 / 8


def n_to_add(gap: np.ndarray, eps: float, k: int, max_classes: int, warm: bool = False) -> int:
    """How many classes to add at a stall, never past ``max_classes``:

    - a warm start's climb (``warm``): one per face over the tolerance, at most k x
      WARM_ADD_SHARE (at least one);
    - near the tolerance (max gap below NEAR_ONE_AT_A_TIME x eps, at most NEAR_MAX_FACES
      faces): one;
    - else one per 20 faces over the tolerance, at most a third of the classes there are (at
      least one)."""
    over = int((gap > eps).sum())
    if warm:
        n = max(1, min(over, int(k * WARM_ADD_SHARE)))
    elif len(gap) <= NEAR_MAX_FACES and gap.max() < NEAR_ONE_AT_A_TIME * eps:
        n = 1
    else:
        n = max(1, min(over // 20, max(1, k // 3)))
    return int(max(0, min(n, max_classes - k)))
