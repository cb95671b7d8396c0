"""The set-up both face models share: the tolerance and deviation in model units, the vertices that
do not move, and whether a previous result is of this mesh (warm starts)."""
from __future__ import annotations

from typing import Optional

import numpy as np
from scipy.spatial import cKDTree

from .flips import flipped_result_of
from .mesh import bbox_diagonal
from .options import Options, OptionsError
from .solve import SurfaceProjector, corner_vertices


def _snap_fixed(fixed, V, warnings) -> np.ndarray:
    if not fixed:
        return np.zeros(0, np.int64)
    if isinstance(fixed[0], tuple):
        pts = np.asarray(fixed, float)
        d, idx = cKDTree(V).query(pts)
        if not np.all(np.isfinite(d)) or (len(idx) and int(np.max(idx)) >= len(V)):
            raise OptionsError(["fixed points could not be snapped to a vertex (coordinates out "
                                "of range for this model)"])
        far = d > 1e-6 * max(bbox_diagonal(V), 1e-300)
        if far.any():
            warnings.append(f"snapped {int(far.sum())} fixed points to their nearest vertices "
                            f"(max distance {d.max():.6g})")
        return np.unique(idx).astype(np.int64)
    idx = np.asarray(fixed, np.int64)
    if idx.size and idx.max() >= len(V):
        bad = idx[idx >= len(V)]
        raise OptionsError([f"fixed vertex indices must be < {len(V)} (the vertex count), got "
                            f"{bad[:10].tolist()}"])
    return np.unique(idx)


def model_lengths(opts: Options, diag: float):
    """The tolerance and the enforced deviation (None when not given) in model units, refusing
    values below what double precision can certify for a model of this size (OptionsError)."""
    eps = opts.tolerance_length(diag)
    dev_limit = opts.deviation_length(diag)
    if not (np.isfinite(eps) and eps > 1e-12 * max(diag, 1e-300)):
        raise OptionsError([f"tolerance is too small for this model: {eps:.3g} model units, "
                            f"below 1e-12 of the bounding-box diagonal ({diag:.6g}); no "
                            "computation in double precision can certify it"])
    if dev_limit is not None and not (np.isfinite(dev_limit) and dev_limit > 1e-12 * max(diag, 1e-300)):
        raise OptionsError([f"max_deviation is too small for this model ({dev_limit:.3g} model "
                            "units)"])
    return eps, dev_limit


def pinned_and_boundary(V0, used, proj: SurfaceProjector, opts: Options, warnings):
    """Vertices that do not move (unreferenced, ``fixed``, boundary corners) and the free boundary
    vertices held to the original boundary polylines.  Returns pinned (n,) bool, boundary (b,)."""
    pinned = np.zeros(len(V0), bool)
    pinned[~used] = True
    pinned[_snap_fixed(list(opts.fixed), V0, warnings)] = True
    bverts = np.unique(np.concatenate([np.asarray(lp, np.int64) for lp in proj.loops])) \
        if proj.loops else np.zeros(0, np.int64)
    if opts.pin_corners and len(bverts):
        pinned[corner_vertices(V0, proj.loops)] = True
    return pinned, bverts[~pinned[bverts]]


def previous_vertices(initial, V0: np.ndarray, F: np.ndarray, sides=None,
                      what: str = "mesh", warnings: Optional[list] = None):
    """The vertices of a previous Result when it is of this mesh (the same faces, and ``sides``
    for polygons, finite vertices of the same count), else None with a warning; without one when
    it is a flipped result of this mesh (``flips`` on then, off now: the run without flips)."""
    try:
        X = np.asarray(initial.vertices, float)
        F1 = np.asarray(initial.faces)
        ok = X.shape == V0.shape and F1.shape == F.shape and np.array_equal(F1, F) \
            and bool(np.isfinite(X).all())
        if sides is not None:
            s1 = getattr(initial, "sides", None)
            ok = ok and s1 is not None and np.array_equal(np.asarray(s1), sides)
    except (AttributeError, TypeError, ValueError):
        ok = False
    if not ok:
        # a result of this mesh with flips, and flips now off (the Flips toggle): the faces are
        # the designer's again and the run is the one without flips, from the start, silently
        if warnings is not None and not flipped_result_of(initial, F):
            warnings.append(f"initial: the previous result is not of this {what} (other "
                            "vertices or faces); solved from the start")
        return None
    return X


def looser_than_failed(initial, eps: float, warnings: list) -> bool:
    """True (with a warning) when ``initial`` failed its tolerance and this run's ``eps`` is
    looser: a state that failed its tolerance is no start for a looser one, the climb from one
    class can reach it where that state cannot (bunny at 0.12 %: 172 classes, converged, from the
    start; stuck at max_classes from the 0.1 % result).  The same rule for both face models."""
    stats = getattr(initial, "stats", None) or {}
    prev_eps = stats.get("tolerance")
    if stats.get("converged") is False and isinstance(prev_eps, (int, float)) \
            and eps > prev_eps * (1 + 1e-9):
        warnings.append("initial: the previous result did not reach its tolerance; this looser "
                        "one is solved from the start")
        return True
    return False


def cold_iterations(initial, holds) -> int:
    """The iterations of the cold solve a warm start descends from (through a chain of warm
    starts: ``holds["iterations"]``), else those of the previous result."""
    try:
        if isinstance(holds, dict) and "iterations" in holds:
            return max(0, int(holds["iterations"]))
        return max(0, int(initial.stats.get("iterations", 0)))
    except (AttributeError, TypeError, ValueError):
        return 0


def carry_holds(eng, holds) -> None:
    """Start from the closeness and anchor weights the previous run grew (``Result.holds``),
    where they are of this mesh: a vertex held back from its deviation target, or from tilting
    its faces, is held at once instead of after the first iterations re-grow the weight (a
    tighter step on mountain tilted faces to 16 degrees with fresh weights, and its climb added
    classes that could not fix it).  ``eng``: the run of either face model (its ``alpha``,
    ``dev_target``, ``vertex_weight`` and ``anchor_weight``)."""
    if not isinstance(holds, dict) or eng.alpha <= 0:
        return
    # a vertex's closeness weight grows with (deviation / target)^2: it is rescaled to this
    # run's deviation targets (weaker for a looser step, stronger for a tighter one)
    t_old = np.asarray(holds.get("target", eng.dev_target), float)
    scale = {"vertex": (t_old / eng.dev_target) ** 2 if t_old.shape == eng.dev_target.shape
             else None, "anchor": 1.0}
    for key, attr in (("vertex", "vertex_weight"), ("anchor", "anchor_weight")):
        w = np.asarray(holds.get(key, ()), float)
        cur = getattr(eng, attr)
        if w.shape == cur.shape and scale[key] is not None and bool(np.isfinite(w).all()):
            setattr(eng, attr, np.maximum(cur, scale[key] * w / eng.alpha))
