"""The whole method: validate, set up, run the schedule, certify, build the Result (sections 3
and 4, and what we add beyond the paper), for triangles and for planar polygons alike.

    discretize(vertices (n,3), faces (m,3), **options) -> Result
    discretize(vertices, polygons, polygons=True, **options) -> Result   (3..8 sides)

Where to read what:
  faces.py     the face models (triangles, planar polygons): frames, assignment, fit, gaps,
               targets, classes added and removed, certification, the Result's classes;
  iterate.py   one outer iteration (k-means step, placement, normal pull, global solve, measure)
               and the loop around it (stall detection, classes added at the worst faces);
  schedule.py  which pass runs when, and why (climb, restart, baseline, merge, custom, guard);
  this file    options and validation, the solver set-up, warm starts, certification of every
               face from the final geometry, and the Result with its statistics and warnings.
Everything from validation on is written once; the face model is chosen by ``polygons``.
"""
from __future__ import annotations

import time
from typing import Callable, Optional

import numpy as np

from . import schedule
from .faces import Triangles, clustering_only, model_of  # noqa: F401 (clustering_only re-exported)
from .flips import discretize_flips
from .iterate import Cancelled, Engine, State, measure, normal_change  # noqa: F401 (re-exported)
from .mesh import bbox_diagonal, validate_mesh
from .options import Options, parse_options, same_request
from .result import CanonicalClass, Result, measured_stats, unmet_limits
from .setup import carry_holds as _carry_holds  # noqa: F401
from .setup import cold_iterations, looser_than_failed, model_lengths, pinned_and_boundary, previous_vertices
from .solve import SurfaceProjector

#: vertex closeness at the start, relative to ``closeness``: loose, raised per vertex as it nears its
#: deviation target (iterate._adapt_weights), so the deviation budget is spent where it buys classes
VERTEX_CLOSENESS_START = 1.0

#: the normal-change limit (degrees) when ``max_tilt`` is off
DEFAULT_NORMAL_LIMIT = 10.0


def certify(X: np.ndarray, F: np.ndarray, b: np.ndarray, custom: np.ndarray, oriented: bool):
    """Every triangle's gap from the final geometry (``faces.Triangles.certify``): labels (m,),
    panels (m,3,3), gap (m,), mirrored (m,) bool."""
    return Triangles(F, oriented).certify(X, b, custom)


def _setup(V0, model, opts: Options, progress, cancel, t0, warnings, surface=None) -> Engine:
    n = len(V0)
    F = model.F
    used = np.zeros(n, bool)
    used[F[F >= 0]] = True
    diag = bbox_diagonal(V0[used])
    eps, dev_limit = model_lengths(opts, diag)
    dev_target = model.dev_target(V0, dev_limit if dev_limit is not None else 2.0 * eps, dev_limit)
    proj = SurfaceProjector(V0, model.surface() if surface is None else surface)
    pinned, boundary = pinned_and_boundary(V0, used, proj, opts, warnings)
    return Engine(V0=V0, model=model, opts=opts, eps=eps, dev_limit=dev_limit,
                  dev_target=dev_target,
                  normal_limit=opts.max_tilt if opts.max_tilt > 0 else DEFAULT_NORMAL_LIMIT,
                  proj=proj, solver=model.solver(V0), free=~pinned,
                  boundary=boundary, t0=t0, deadline=t0 + opts.time_limit, progress=progress,
                  cancel=cancel, vertex_weight=np.full(n, VERTEX_CLOSENESS_START),
                  anchor_weight=np.zeros(n), n0=model.unit_normals(V0), diag=diag, used=used)


def _warm_state(eng: Engine, initial, warnings) -> Optional[State]:
    """The state of a previous Result on the same mesh (vertices, classes, labels), or None with
    a warning when it is not of this mesh, silently when it has more classes than now allowed or
    classes that do not fit (solved from the start then)."""
    model = eng.model
    F = model.F
    X = previous_vertices(initial, eng.V0, F, sides=model.sides, what=model.what,
                          warnings=warnings)
    if X is None:
        return None
    if looser_than_failed(initial, eng.eps, warnings):
        return None
    why = model.warm_start_fits(X, eng.eps)
    if why is not None:
        warnings.append(why)
        return None
    classes = list(initial.classes)
    rep = [c for c in classes if not getattr(c, "custom", False)]
    if not rep or len(rep) > eng.opts.max_classes:
        return None   # nothing to reuse, or more classes than now allowed: from the start
    got = model.warm_classes([c.outline for c in rep])
    if got is None:
        return None
    b, where = got
    # each face's class by its id, looked up at once (a label that is no class's id: custom)
    ids = {int(c.id): int(where[i]) for i, c in enumerate(rep)}
    keys = np.array(sorted(ids), np.int64)
    lab0 = np.asarray(initial.labels, np.int64)
    if len(lab0) == len(F):
        at = np.minimum(np.searchsorted(keys, lab0), len(keys) - 1)
        known = keys[at] == lab0
        custom = ~known
        labels = np.where(known, np.array([ids[k] for k in keys.tolist()], np.int64)[at], 0)
    else:
        custom, labels = np.zeros(len(F), bool), np.zeros(len(F), np.int64)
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
    """Move the vertices so every triangle is congruent to one of a few canonical triangles (with
    ``polygons=True``: every face, 3..8 sides, to one of a few planar canonical polygons with the
    same number of sides).

    vertices : (n, 3) float, faces : (m, 3) int (quads split with a warning unless quads="refuse");
               with ``polygons`` a list of polygons (3..8 vertex indices each) or an (m, k) array
               padded with -1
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
    tolerance (and the deviation within max_deviation when given).  A polygon Result has
    ``faces`` (m, 8) padded with -1, ``sides`` (m,), ``panels`` (m, 8, 3) padded with NaN and
    ``planarity`` (m,).
    """
    opts = parse_options(options, **kwargs)
    if opts.flips:   # edge flips around this solve (flips.py)
        return discretize_flips(discretize, vertices, faces, opts, progress=progress,
                                cancel=cancel, quads=quads, max_faces=max_faces, initial=initial)
    t0 = time.perf_counter()
    if opts.polygons:   # planar quads and n-gons (faces.Polygons)
        vm = validate_mesh(vertices, faces, polygons=True, max_faces=max_faces)
    else:
        vm = validate_mesh(vertices, faces, quads=quads, max_faces=max_faces)
    warnings = list(vm.warnings)
    V0 = vm.vertices
    model = model_of(vm, opts.oriented)
    m = model.m
    eng = _setup(V0, model, opts, progress, cancel, t0, warnings, surface)

    warm = _warm_state(eng, initial, warnings) if initial is not None else None
    # the face model's own question first (polygons: can they be made planar within the
    # deviation budget at all? else the class search cannot succeed: say so in seconds)
    stop = model.precheck(eng) if warm is None else None
    if warm is None:
        # clustering (section 3.1): deterministic seeding up to the initial class count
        b, lab = model.seed(V0, min(opts.classes, opts.max_classes, m))
        start = measure(eng, State(V0.copy(), b, lab, np.zeros(m, bool), np.inf, 0.0))
        eng.pass_name = "start"
    else:
        start = warm   # (a warm start does not need the seeding: it starts from the result)
        eng.pass_name = "warm start"
    eng.record(start.k, start.max_gap, start.max_dev)
    if stop is not None:
        warnings.append(stop)
        out = schedule.Outcome(start, eng.reached(start), kept="start")
    else:
        out = schedule.run(eng, start, warm, warm_same_tolerance=warm is not None and
                           same_request(eng.opts, initial),
                           warm_tighter=warm is not None and _tighter(eng, initial))
    warnings += out.warnings
    return _result(eng, out, warnings, warm is not None)


def _tighter(eng: Engine, initial) -> bool:
    """Whether ``initial`` reached its tolerance with these options but a looser tolerance."""
    if not same_request(eng.opts, initial, but=("tolerance", "tolerance_abs")):
        return False
    try:
        return eng.eps < float(initial.stats["tolerance"]) * (1.0 - 1e-9)
    except (KeyError, TypeError, ValueError):
        return False


def _result(eng: Engine, out: "schedule.Outcome", warnings: list, warm: bool) -> Result:
    """Certify the kept state from its geometry and build the Result."""
    opts, V0, model = eng.opts, eng.V0, eng.model
    F = model.F
    st = out.state
    n, m = len(V0), model.m
    used, diag = eng.used, eng.diag
    eps, dev_limit = eng.eps, eng.dev_limit
    X = st.X
    labels, panels, gaps, mirrored = model.certify(X, st.b, st.custom)
    d2, _, _ = eng.proj.closest(X)
    dev = np.sqrt(np.maximum(d2, 0))
    dev[~used] = 0.0
    max_gap = float(gaps.max())
    max_dev = float(dev.max())
    converged = max_gap <= eps * (1 + 1e-9) and (dev_limit is None or max_dev <= dev_limit * (1 + 1e-9))

    # classes: repeatable ones sorted by count (C00 the most used; ties: the face model's order,
    # for polygons by sides then position), then one-off panels
    b = st.b
    k = model.n_classes(b)
    counts = np.bincount(labels[~st.custom], minlength=k)
    order = [j for j in np.lexsort((np.arange(k), -counts)) if counts[j] > 0]
    remap = -np.ones(k, np.int64)
    remap[order] = np.arange(len(order))
    final_labels = remap[labels]
    outlines = model.outlines(b)
    classes = [CanonicalClass(id=i, outline=outlines[j], count=int(counts[j]),
                              mirrored=int((mirrored & (labels == j) & ~st.custom).sum()))
               for i, j in enumerate(order)]
    for f in np.nonzero(st.custom)[0]:
        cid = len(classes)
        classes.append(CanonicalClass(id=cid, outline=model.custom_outline(X, f), count=1,
                                      mirrored=0, custom=True))
        final_labels[f] = cid

    model_stats, model_fields = model.result_extras(X, diag)
    measured = measured_stats(eps, dev_limit, diag, gaps, dev, used,
                              normal_change(eng.n0, model.unit_normals(X)))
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
            need = (f"at least {est}" if est is not None and est < max(4 * opts.max_classes, 50)
                    else f"more than {est}")
            first = min((p["first_iteration"] for p in climbed), default=0)
            best_gap = min((h[2] for h in eng.history if h[0] >= first and h[1] >= opts.max_classes),
                           default=max_gap)
            layout = "triangulation" if model.sides is None else "panel layout"
            warnings.append(
                f"at {eps * pct:.4g}% this {layout} needs {need} classes without moving a "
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
        **model_stats,
        "baseline_classes": out.baseline_classes,
        "warm_start": bool(warm),
    }
    return Result(vertices=X, faces=F, labels=final_labels, classes=classes, panels=panels,
                  mirrored=mirrored, gaps=gaps, deviation=dev, stats=stats, warnings=warnings,
                  original_vertices=V0, holds={"vertex": eng.alpha * eng.vertex_weight,
                                               "anchor": eng.alpha * eng.anchor_weight,
                                               "target": eng.dev_target,
                                               "iterations": eng.cold_iterations or eng.iterations},
                  **model_fields)
