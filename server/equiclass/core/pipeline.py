"""The whole method: validate, set up, run the schedule, certify, build the Result (sections 3
and 4, and what we add beyond the paper).

    discretize(vertices (n,3), faces (m,3), **options) -> Result

Where to read what:
  iterate.py   one outer iteration (k-means step, placement, normal pull, global solve, measure)
               and the loop around it (stall detection, classes added at the worst faces);
  schedule.py  which pass runs when, and why (climb, restart, baseline, merge, custom, guard);
  this file    options and validation, the solver set-up, warm starts, certification of every
               face from the final geometry, and the Result with its statistics and warnings.
"""
from __future__ import annotations

import time
from typing import Callable, Optional

import numpy as np

from . import schedule
from .assign import ClassIndex
from .clustering import seed_clusters
from .congruence import face_frames, normal_form, outline_coords, place, to_3d
from .flips import discretize_flips
from .iterate import Cancelled, Engine, State, clustering_only, measure  # noqa: F401 (re-exported)
from .mesh import bbox_diagonal, face_areas, face_normals, validate_mesh
from .options import Options, parse_options, same_request
from .polypipeline import discretize_polygons
from .result import CanonicalClass, Result, measured_stats, unmet_limits
from .setup import carry_holds as _carry_holds  # noqa: F401
from .setup import cold_iterations, looser_than_failed, model_lengths, pinned_and_boundary, previous_vertices
from .solve import GlobalSolver, SurfaceProjector

#: vertex closeness at the start, relative to ``closeness``: loose, raised per vertex as it nears its
#: deviation target (iterate._adapt_weights), so the deviation budget is spent where it buys classes
VERTEX_CLOSENESS_START = 1.0

#: the normal-change limit (degrees) when ``max_tilt`` is off
DEFAULT_NORMAL_LIMIT = 10.0


def certify(X: np.ndarray, F: np.ndarray, b: np.ndarray, custom: np.ndarray, oriented: bool):
    """Recompute every face's gap from the final geometry: each face takes the class whose best
    rigid placement (over all allowed correspondences) has the smallest max vertex distance,
    found exactly by branch and bound (``assign.ClassIndex.smallest_gap``).

    Returns labels (m,), panels (m,3,3), gap (m,), mirrored (m,) bool.
    """
    c, e1, e2, a = face_frames(X[F])
    best_lab, best_gap, best_code = ClassIndex(b, oriented).smallest_gap(a)
    panels = to_3d(place(a, b[best_lab], best_code), c, e1, e2)
    # custom (one-off) panels are cut to their face exactly
    panels[custom] = X[F[custom]]
    best_gap[custom] = 0.0
    mirrored = (best_code % 2 == 1) & ~custom
    return best_lab, panels, best_gap, mirrored


def _setup(V0, F, opts: Options, progress, cancel, t0, warnings, surface=None) -> Engine:
    n = len(V0)
    used = np.zeros(n, bool)
    used[F.reshape(-1)] = True
    diag = bbox_diagonal(V0[used])
    eps, dev_limit = model_lengths(opts, diag)
    dev_target = dev_limit if dev_limit is not None else 2.0 * eps
    # A vertex that leaves the surface by more than a tenth of its edges tilts its faces by more
    # than ~10 degrees, whatever the global target: cap the target by the local edge length.
    dev_target = np.minimum(dev_target, 0.1 * _local_edge_length(V0, F))
    proj = SurfaceProjector(V0, F if surface is None else surface)
    pinned, boundary = pinned_and_boundary(V0, used, proj, opts, warnings)
    return Engine(V0=V0, F=F, opts=opts, eps=eps, dev_limit=dev_limit, dev_target=dev_target,
                  normal_limit=opts.max_tilt if opts.max_tilt > 0 else DEFAULT_NORMAL_LIMIT,
                  proj=proj, solver=GlobalSolver(n, F, face_areas(V0, F)), free=~pinned,
                  boundary=boundary, t0=t0, deadline=t0 + opts.time_limit, progress=progress,
                  cancel=cancel, vertex_weight=np.full(n, VERTEX_CLOSENESS_START),
                  anchor_weight=np.zeros(n),
                  n0=face_normals(V0, F))


def _warm_state(eng: Engine, initial, warnings) -> Optional[State]:
    """The state of a previous Result on the same mesh (vertices, classes, labels), or None with
    a warning when it does not fit."""
    F = eng.F
    X = previous_vertices(initial, eng.V0, F, warnings=warnings)
    if X is None:
        return None
    if looser_than_failed(initial, eng.eps, warnings):
        return None
    classes = list(initial.classes)
    rep = [c for c in classes if not getattr(c, "custom", False)]
    if not rep or len(rep) > eng.opts.max_classes:
        return None   # nothing to reuse, or more classes than now allowed: from the start
    b = outline_coords(np.asarray([np.asarray(c.outline, float) for c in rep]))
    ids = {c.id: i for i, c in enumerate(rep)}
    lab0 = np.asarray(initial.labels, np.int64)
    custom = np.array([not (int(l) in ids) for l in lab0], bool) if len(lab0) == len(F) \
        else np.zeros(len(F), bool)
    labels = np.array([ids.get(int(l), 0) for l in lab0], np.int64) if len(lab0) == len(F) \
        else np.zeros(len(F), np.int64)
    if eng.opts.max_custom <= 0:
        custom[:] = False
    X = np.where(eng.free[:, None], X, eng.V0)   # pinned vertices are where they were
    holds = getattr(initial, "holds", None)
    _carry_holds(eng, holds)
    eng.cold_iterations = cold_iterations(initial, holds)
    return measure(eng, State(X.copy(), b, labels, custom, np.inf, 0.0))


def discretize(vertices, faces, *, progress: Optional[Callable] = None, cancel=None,
               quads: str = "split", max_faces: Optional[int] = None, options=None,
               initial: Optional[Result] = None, surface=None, **kwargs) -> Result:
    """Move the vertices so every triangle is congruent to one of a few canonical triangles.

    vertices : (n, 3) float, faces : (m, 3) int (quads split with a warning unless quads="refuse")
    options  : see ``equiclass.core.options.OPTION_SPECS`` (tolerance in % of the bounding-box
               diagonal or tolerance_abs in model units, classes, max_classes, oriented, fixed,
               max_deviation, time_limit, max_custom, ...), as keywords or an ``options`` mapping.
    progress : called after each iteration with a dict (iteration, classes, max_gap, pass, ...)
    cancel   : a threading.Event (or a callable returning True) that stops the run: Cancelled
    initial  : a previous Result of the same mesh (e.g. at another tolerance): the run starts from
               its vertices, classes and labels (a warm start); an identical request returns at
               once with the same certified answer; with ``flips`` a flipped result's faces are kept
    surface  : (m, 3) int, other faces on the same vertices that the result is held to and
               measured against (the input's, when ``faces`` are flipped: flips.py)
    Returns a Result; ``stats["converged"]`` is true only when the certified max gap is within the
    tolerance (and the deviation within max_deviation when given).
    """
    opts = parse_options(options, **kwargs)
    if opts.polygons:  # planar quads and n-gons: their own face model (polypipeline.py)
        return discretize_polygons(vertices, faces, progress=progress, cancel=cancel,
                                   max_faces=max_faces, options=opts, initial=initial)
    if opts.flips:   # edge flips around this solve (flips.py)
        return discretize_flips(discretize, vertices, faces, opts, progress=progress,
                                cancel=cancel, quads=quads, max_faces=max_faces, initial=initial)
    t0 = time.perf_counter()
    vm = validate_mesh(vertices, faces, quads=quads, max_faces=max_faces)
    warnings = list(vm.warnings)
    V0, F = vm.vertices, vm.faces
    m = len(F)
    eng = _setup(V0, F, opts, progress, cancel, t0, warnings, surface)

    warm = _warm_state(eng, initial, warnings) if initial is not None else None
    if warm is None:
        # clustering (section 3.1): deterministic seeding up to the initial class count
        a = face_frames(V0[F])[3]
        b, lab, _, _ = seed_clusters(a, min(opts.classes, opts.max_classes, m), opts.oriented)
        start = measure(eng, State(V0.copy(), b, lab, np.zeros(m, bool), np.inf, 0.0))
        eng.pass_name = "start"
    else:
        start = warm   # (a warm start does not need the seeding: it starts from the result)
        eng.pass_name = "warm start"
    eng.record(start.k, start.max_gap, start.max_dev)
    out = schedule.run(eng, start, warm, warm_same_tolerance=warm is not None and
                       same_request(eng.opts, initial))
    warnings += out.warnings
    return _result(eng, out, warnings)


def _result(eng: Engine, out: "schedule.Outcome", warnings: list) -> Result:
    """Certify the kept state from its geometry and build the Result."""
    opts, V0, F = eng.opts, eng.V0, eng.F
    st = out.state
    n, m = len(V0), len(F)
    used = np.zeros(n, bool)
    used[F.reshape(-1)] = True
    diag = bbox_diagonal(V0[used])
    eps, dev_limit = eng.eps, eng.dev_limit
    X = st.X
    labels, panels, gaps, mirrored = certify(X, F, st.b, st.custom, opts.oriented)
    d2, _, _ = eng.proj.closest(X)
    dev = np.sqrt(np.maximum(d2, 0))
    dev[~used] = 0.0
    max_gap = float(gaps.max())
    max_dev = float(dev.max())
    converged = max_gap <= eps * (1 + 1e-9) and (dev_limit is None or max_dev <= dev_limit * (1 + 1e-9))

    # classes: repeatable ones sorted by count (C00 the most used), then one-off panels
    b = st.b
    counts = np.bincount(labels[~st.custom], minlength=len(b))
    order = [j for j in np.lexsort((np.arange(len(b)), -counts)) if counts[j] > 0]
    remap = -np.ones(len(b), np.int64)
    remap[order] = np.arange(len(order))
    final_labels = remap[labels]
    outlines = normal_form(b, opts.oriented)
    classes = [CanonicalClass(id=i, outline=outlines[j], count=int(counts[j]),
                              mirrored=int((mirrored & (labels == j) & ~st.custom).sum()))
               for i, j in enumerate(order)]
    for f in np.nonzero(st.custom)[0]:
        cid = len(classes)
        o = normal_form(face_frames(X[F[f:f + 1]])[3], opts.oriented)[0]
        classes.append(CanonicalClass(id=cid, outline=o, count=1, mirrored=0, custom=True))
        final_labels[f] = cid

    normal_change = _normal_change(V0, X, F)
    measured = measured_stats(eps, dev_limit, diag, gaps, dev, used, normal_change)
    n_classes = sum(1 for c_ in classes if not c_.custom)
    pct = 100.0 / diag
    if not converged:
        climbed = [p for p in out.passes if p["pass"] == "climb"]
        hit_cap = any(p.get("note") == "max_classes reached" for p in climbed) \
            or n_classes >= opts.max_classes
        if time.perf_counter() > eng.deadline:
            warnings.append(f"time limit of {opts.time_limit:g} s reached before the tolerance; "
                            "returning the best result so far")
        elif hit_cap:
            est = out.estimate
            need = (f"at least {est}" if est < max(4 * opts.max_classes, 50)
                    else f"more than {est}")
            first = min((p["first_iteration"] for p in climbed), default=0)
            best_gap = min((h[2] for h in eng.history if h[0] >= first and h[1] >= opts.max_classes),
                           default=max_gap)
            warnings.append(
                f"at {eps * pct:.4g}% this triangulation needs {need} classes without moving a "
                f"vertex, and with {opts.max_classes} classes (max_classes) the optimizer's best "
                f"max gap is {best_gap * pct:.4g}% ({best_gap / eps:.2f}x the tolerance): raise "
                f"the tolerance or max_classes, allow custom panels (max_custom) or remesh")
        warnings += unmet_limits(measured)
    if out.kept == "undisturbed":
        warnings.append(f"no optimized state kept every face within {eng.normal_limit:g} degrees "
                        "of its original normal: the undisturbed mesh is returned")
    kept_it = int(st.iteration)
    stats = {
        **measured,
        "normal_change_limit_deg": float(eng.normal_limit),
        "classes": n_classes,
        "custom_panels": int(st.custom.sum()), "faces": m, "vertices": n,
        "iterations": eng.iterations, "converged": bool(converged),
        "seconds": time.perf_counter() - eng.t0, "history": eng.history,
        "passes": out.passes, "kept": {"pass": out.kept, "iteration": kept_it},
        "classes_without_moving_at_least": int(out.estimate) if out.estimate is not None else None,
        "oriented": opts.oriented,
        "options": opts.to_dict(),
    }
    return Result(vertices=X, faces=F, labels=final_labels, classes=classes, panels=panels,
                  mirrored=mirrored, gaps=gaps, deviation=dev, stats=stats, warnings=warnings,
                  original_vertices=V0, holds={"vertex": eng.alpha * eng.vertex_weight,
                                               "anchor": eng.alpha * eng.anchor_weight,
                                               "target": eng.dev_target,
                                               "iterations": eng.cold_iterations or eng.iterations})


def _local_edge_length(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(n,) mean length of the edges at each vertex (inf for unreferenced vertices)."""
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    ln = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
    s = np.bincount(e.reshape(-1), weights=np.repeat(ln, 2), minlength=len(V))
    c = np.bincount(e.reshape(-1), minlength=len(V))
    return np.where(c > 0, s / np.maximum(c, 1), np.inf)


def _normal_change(V0, X, F) -> np.ndarray:
    """Angle (degrees) between each face's final and original normal."""
    n0, n1 = face_normals(V0, F), face_normals(X, F)
    return np.degrees(np.arccos(np.clip((n0 * n1).sum(1), -1, 1)))
