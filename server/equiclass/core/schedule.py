"""The schedule: which pass runs when, and why.  One place to read; the iteration itself is
``iterate.py``, building the Result is ``pipeline.py``.

    run(eng, start, warm=None) -> Outcome

Passes, in order (each is recorded in ``Engine.passes`` with the iterations it used, so the
history, the preview plot and the Hops report can show which state was kept):

  estimate  A lower bound of the classes clustering alone needs (sorted side lengths 4 eps apart
            cannot share a class), in milliseconds.  Only used to explain a tolerance out of reach.
  baseline  Clustering alone at the tolerance, without moving a vertex, when it is cheap (faces x
            classes bounded).  Clustering alone is always a valid answer (zero deviation): the
            optimizer must beat it, so the climb is capped one class below it.
  climb     The paper's loop (section 4) from ``start``: iterate, add classes when progress stalls.
            Several classes are added at once while many faces are over the tolerance, one at a
            time once the max gap is within 1.5x the tolerance (any climb past 60k faces adds
            in bulk; a warm start's climb adds one per face over the tolerance after 2 stalled
            iterations, ``iterate.n_to_add``).  Near the tolerance the faces over it weigh
            more in the solve (min-max, ``faces.focus_weights``).  When ``max_classes`` is reached
            and the gap stays above the tolerance the climb ends, and the result says why, with
            the numbers.
  restart   (``restarts`` > 0, the loose climbs do not run, at most 20k vertices: on larger
            meshes it cost many iterations and was never kept) From the climb's state at about
            60% of its final class count, a more patient climb capped at one class fewer; kept
            only when it reaches the tolerance with fewer classes (the count the paper's loop
            ends with depends on when classes are added).
  loose     When the climb's state used less than half the deviation budget (``max_deviation``,
            else twice the tolerance), on meshes up to 20k vertices, instead of the restart:
            the climb again from ``start``, with fresh weights, 0.3x the closeness and the
            budget as a hard limit (a vertex that nears its target is still held as hard as at
            full closeness), capped at one class fewer than the best so far and at 3x the first
            climb's iterations.  Twice (``LOOSE``: vertices held from 0.5, then 0.7 of their
            target), the second only when the first found fewer classes.  The best replaces the
            climb's state when it reaches the tolerance with fewer classes.  Deviation buys
            classes (inspired_mesh 8 -> 4, Manta 24 -> 15, dome 8 -> 5): where the surface may
            move further, it moves.
  baseline  When the optimizer did not reach the tolerance, or needs 75% or more of the
            classes of clustering alone, the undisturbed surface with the baseline's classes is
            a candidate too (merging from it, with the whole deviation budget left, was measured
            to end with fewer classes: Xochimilco 58 against 60); from 85% on it is the only one.
  merge     Every candidate, each with its own weights: remove classes one at a time, most
            promising first; each trial is a short re-optimization that stops as soon as it is
            clearly failing; a removal is kept when the tolerance holds.  The fewest classes
            win (then the smaller deviation).  The paper only adds classes.
  custom    (``max_custom`` > 0) Spend the one-off panel budget on the smallest classes.
  guard     The returned state keeps every limit (normal change, ``max_deviation``): states that
            break one are never kept, and when no admissible state reached the tolerance the best
            admissible one is returned (the undisturbed mesh at worst), not converged.

A warm start (``initial=``, a slider step in Grasshopper) starts the climb from the previous
result instead of from one class, with the closeness and anchor weights that run grew
(``Result.holds``), skips the baseline, the restart and the loose climbs, adds classes in
batches, and ends its merge pass at the first failed removal once it has used a tenth of the
iterations of the cold solve it descends from (or at two in a row): it answers a step of the
tolerance, not a new design.  A tighter step whose climb added no class tries no removal: those
classes are where the merge pass of a run at a looser tolerance ended (``warm_tighter``).  A cold
solve can find fewer classes on a looser step (fertility at 1.2x: 124 against 163): the warm
start keeps the previous answer's structure.  A looser step from a result that did not reach
its tolerance is solved from the start (``pipeline``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple, Optional

import numpy as np

from .iterate import Engine, State, iterate, measure

# The measurements behind each value are in docs/engine.md.
#: outer iterations a class removal may take before it counts as failed
MERGE_TRIAL_ITERATIONS = 12
#: iterations without 3% progress before the climb adds classes
CLIMB_PATIENCE = 4
#: clustering alone is tried first while faces x classes stays below this (a few seconds at most)
BASELINE_MAX_WORK = 4e6
#: a warm start's climb: iterations without 3% progress before it adds classes, and iterations
#: it goes on stalled at ``max_classes`` (a tolerance out of reach answers sooner, the same)
WARM_PATIENCE = 2
WARM_CAP_WAIT = 6
#: a warm start holds faces from this share of ``max_tilt`` on (a tilt-bound tighter step
#: otherwise waits at the limit); not in a cold solve, where it moved counts both ways
WARM_TILT_HOLD_FROM = 0.95
#: a warm start's merge pass goes on past its first failed removal (up to ``merge_trials``, and
#: until WARM_FAILURE_STREAK removals in a row failed) while the run has used less than this
#: share of the iterations of the cold solve it descends from
WARM_MERGE_SHARE = 0.1
WARM_FAILURE_STREAK = 2
#: past this many vertices an iteration near the tolerance refactors every time (its min-max
#: weights change): the share is halved there and bounds the first removal too
WARM_LARGE_VERTICES = 30_000
WARM_MERGE_SHARE_LARGE = 0.05
#: the undisturbed surface is preferred when the optimizer needs this share of its classes
BASELINE_PREFERRED = 0.85
#: the loose climbs run when the climb's state used less than this share of the deviation
#: budget, on meshes of at most LOOSE_MAX_VERTICES vertices (larger ones took long, never kept)
LOOSE_BELOW = 0.5
LOOSE_MAX_VERTICES = 20_000
#: the snapshot restart runs on meshes of at most this many vertices (never kept on larger ones)
RESTART_MAX_VERTICES = 20_000
#: the loose climbs: closeness (relative to ``closeness``) and the share of the deviation target
#: past which vertices are held closer (the climb: 1 and 0.5).  Two, because the count each ends
#: with depends on its path; the second is capped at one class fewer than the first
LOOSE = ((0.3, 0.5), (0.3, 0.7))
#: each loose climb's iterations at most, relative to the first climb's
LOOSE_ITERATIONS = 3.0
#: iterations a loose climb stalled at its cap goes on (the climb: 20); the merge pass after it
#: finishes the job
LOOSE_CAP_WAIT = 8
#: clustering alone is merged too when the optimizer's state needs this share of its classes
BASELINE_CONSIDER = 0.75


@dataclass
class Outcome:
    state: State
    reached: bool
    warnings: list = field(default_factory=list)
    passes: list = field(default_factory=list)
    kept: str = ""
    estimate: Optional[int] = None
    fell_back: bool = False
    baseline_classes: Optional[int] = None   # clustering alone's, when it ran and reached


class Candidate(NamedTuple):
    """A state a pass produced, with the pass (its origin) and the engine context (weights,
    closeness, limit) to go on from it."""
    origin: str
    state: State
    context: "_Context"


class _Passes:
    """The pass log: first and last iteration, class count and gap at the end of each pass."""

    def __init__(self, eng: Engine):
        self.eng = eng
        self.items: list = []

    def start(self, name: str) -> dict:
        self.eng.pass_name = name
        d = {"pass": name, "first_iteration": self.eng.iterations + 1}
        self.items.append(d)
        return d

    def end(self, d: dict, st: State, reached: bool, note: str = "") -> None:
        d["last_iteration"] = self.eng.iterations
        d["iterations"] = d["last_iteration"] - d["first_iteration"] + 1
        d["classes"] = st.k
        d["max_gap"] = st.max_gap
        d["reached"] = bool(reached)
        if note:
            d["note"] = note

    def mark(self, name: str, st: State, note: str = "") -> None:
        """A pass that takes no iteration (a warm start that already holds, the baseline)."""
        it = self.eng.iterations
        d = {"pass": name, "first_iteration": it, "last_iteration": it, "iterations": 0,
             "classes": st.k, "max_gap": st.max_gap, "reached": True}
        if note:
            d["note"] = note
        self.items.append(d)


def run(eng: Engine, start: State, warm: Optional[State] = None,
        warm_same_tolerance: bool = False, warm_tighter: bool = False) -> Outcome:
    """The passes of the module docstring, in order; each takes and returns values (states,
    candidates), the engine carries the iteration count, the history and the weights."""
    opts = eng.opts
    lo = eng.model.min_classes     # 1, or one per number of sides (polygons)
    log = _Passes(eng)
    estimate, base = _estimate_and_baseline(eng, warm)
    k_base = len(base[0]) if base is not None else None

    st = warm if warm is not None else start
    if warm is not None:
        eng.tilt_hold_from = WARM_TILT_HOLD_FROM
    reached = eng.reached(st)
    if warm is not None and reached and warm_same_tolerance:
        # the previous answer already holds at these options: nothing to do
        log.mark("warm start", st)
        return Outcome(st, True, passes=log.items, kept="warm start", estimate=estimate,
                       baseline_classes=k_base)
    kept = "warm start" if warm is not None else "start"
    climb_iterations, snapshots = 0, []
    climb_cap = opts.max_classes if k_base is None else max(lo, min(opts.max_classes, k_base - 1))
    if not reached and (k_base is None or k_base > lo):
        st, reached, snapshots, climb_iterations = _climb(eng, st, warm is not None, climb_cap, log)
        kept = "climb"

    loose = reached and warm is None and st.k > lo + 1 and st.max_dev < LOOSE_BELOW * eng.dev_budget \
        and len(eng.V0) <= LOOSE_MAX_VERTICES
    if reached and opts.restarts and st.k > lo + 1 and snapshots and warm is None and not loose \
            and len(eng.V0) <= RESTART_MAX_VERTICES:
        st, kept = _restart(eng, st, kept, snapshots, log)

    main = _context(eng)
    rejected = (eng.rejected_b, eng.rejected_gap)
    cands = [Candidate(kept, st, main)] if reached else []
    if loose:
        cands = _loose(eng, start, cands, climb_iterations, main, log)
    k_opt, reached_opt = (cands[0].state.k, True) if cands else (st.k, False)
    if base is not None and (not cands or cands[0].state.k >= BASELINE_CONSIDER * k_base):
        cands = _with_baseline(eng, base, cands, main, log)
        reached = True

    origin = kept
    # a tighter step whose climb added no class keeps the classes of a run that reached a looser
    # tolerance and whose merge pass ended with them: a removal that failed there is not tried
    # again where the tolerance is tighter
    settled = warm_tighter and warm is not None and cands and cands[0].state.k <= warm.k
    if reached and opts.merge and not settled and any(c.state.k > lo for c in cands):
        best, origin = _merge_candidates(eng, cands, warm is not None, log)
        cands = [best]
    elif cands:
        origin = cands[0].origin
    if cands:
        kept, st, ctx = cands[0]
        # the pass's weights and closeness go on (custom panels); the limit is the user's again
        _set_context(eng, ctx._replace(dev_limit=main.dev_limit))
    eng.rejected_b, eng.rejected_gap = rejected

    if reached and opts.max_custom > 0:
        d = log.start("custom")
        k_before = st.k
        st = _custom_pass(eng, st)
        log.end(d, st, True)
        if st.k < k_before:
            kept = "custom"
    st, kept, reached = _guard(eng, st, kept, reached)
    out = Outcome(st, reached, passes=log.items, kept=kept, estimate=estimate, baseline_classes=k_base,
                  fell_back=origin == "baseline")
    if out.fell_back:
        got = (f"the optimizer's best needs {k_opt}" if reached_opt
               else "the optimizer found no fewer")
        out.warnings.append(f"clustering alone reaches the tolerance with {k_base} classes ({got})"
                            + (f"; merging from there reached {st.k}" if st.k < k_base
                               else ", so no vertex was moved"))
    return out


def _estimate_and_baseline(eng: Engine, warm: Optional[State]):
    """estimate: a lower bound of the classes clustering alone needs; baseline: clustering alone
    at the tolerance, first, when it is cheap (faces x classes bounded): it caps the climb, and
    is kept when the climb cannot beat it.  Returns (estimate, (b, labels, gap) or None)."""
    opts, V0 = eng.opts, eng.V0
    estimate = eng.model.lower_bound(V0, eng.eps, cap=max(4 * opts.max_classes, 50))
    base = None
    if estimate <= opts.max_classes and warm is None:
        base = eng.model.clustering_only(V0, eng.eps, max_classes=opts.max_classes,
                                         deadline=eng.t0 + min(0.25 * opts.time_limit, 30.0),
                                         max_work=BASELINE_MAX_WORK, check=eng.check_cancel)
    return estimate, base


def _climb(eng: Engine, st: State, warm: bool, cap: int, log: _Passes):
    """The paper's loop from ``st`` up to ``cap`` classes.  Returns the state, whether it reached
    the tolerance, the snapshots taken where classes were added (cold climbs) and the
    iterations."""
    opts = eng.opts
    snapshots: list = []
    d = log.start("climb")
    if not warm:
        st, reached = iterate(eng, st, opts.max_iterations, patience=CLIMB_PATIENCE,
                              max_classes=cap, on_add=snapshots.append)
    else:
        st, reached = iterate(eng, st, opts.max_iterations, patience=WARM_PATIENCE,
                              max_classes=cap, cap_wait=WARM_CAP_WAIT, warm=True)
    note = ""
    top = max((h[1] for h in eng.history if h[0] >= d["first_iteration"]), default=st.k)
    if not reached and max(top, st.k) >= cap:
        note = ("max_classes reached" if cap == opts.max_classes
                else "as many classes as clustering alone")
    log.end(d, st, reached, note)
    return st, reached, snapshots, d["iterations"]


def _restart(eng: Engine, st: State, kept: str, snapshots: list, log: _Passes):
    """From the climb's state at about 60% of its class count, a more patient climb capped at one
    class fewer; kept when it reaches the tolerance with fewer classes.  Returns (state, kept)."""
    for i in range(eng.opts.restarts):
        if eng.out_of_time() or st.k <= eng.model.min_classes + 1:
            break
        target = 0.6 * st.k
        snap = min(snapshots, key=lambda s: (abs(s.k - target), s.k))
        if snap.k >= st.k - 1:
            break
        d = log.start("restart")
        alt, ok = iterate(eng, snap, max(20, eng.iterations - snap.iteration),
                          max_classes=st.k - 1, patience=5 + 2 * i)
        log.end(d, alt, ok)
        if ok and alt.k < st.k:
            st, kept = alt, "restart"
    return st, kept


def _loose(eng: Engine, start: State, cands: list, climb_iterations: int, main: "_Context",
           log: _Passes) -> list:
    """The climb again from ``start``, spending the deviation budget (``LOOSE``); the best
    replaces the candidate when it reaches the tolerance with fewer classes."""
    opts = eng.opts
    for i, (closeness, hold_from) in enumerate(LOOSE):
        best = cands[0].state
        if best.k <= eng.model.min_classes + 1 or eng.out_of_time() or (i > 0 and cands[0].origin != "loose"):
            break   # (the next one runs only where the first found fewer classes)
        _set_context(eng, _Context(np.ones_like(eng.vertex_weight),
                                   np.zeros_like(eng.anchor_weight),
                                   closeness * opts.closeness, eng.dev_budget, hold_from))
        d = log.start("loose")
        alt, ok = iterate(eng, start, max(20, int(LOOSE_ITERATIONS * climb_iterations)),
                          patience=CLIMB_PATIENCE, max_classes=best.k - 1,
                          cap_wait=LOOSE_CAP_WAIT)
        log.end(d, alt, ok, f"closeness x{closeness:g}, held from {hold_from:g} of the target")
        if ok and alt.k < best.k:
            cands = [Candidate("loose", alt, _context(eng))]
        _set_context(eng, main)
    return cands


def _with_baseline(eng: Engine, base, cands: list, main: "_Context", log: _Passes) -> list:
    """Clustering alone on the undisturbed surface as a candidate too, first (merging from it,
    with the whole deviation budget left, was measured to end with fewer classes than merging
    from the optimized one: Xochimilco 58 against 60); the only one when the optimizer's state
    needs nearly as many classes."""
    b, lab, gap = base
    bst = State(eng.V0.copy(), b, lab, np.zeros(len(eng.F), bool), float(gap.max()), 0.0, 0.0,
                eng.iterations)
    eng.pass_name = "baseline"
    eng.record(bst.k, bst.max_gap, 0.0)
    log.mark("baseline", bst, "clustering alone, no vertex moved")
    if cands and cands[0].state.k >= BASELINE_PREFERRED * len(b):
        cands = []
    return [Candidate("baseline", bst, main)] + cands


def _merge_candidates(eng: Engine, cands: list, warm: bool, log: _Passes):
    """The merge pass on every candidate, each in its own engine context; the fewest classes win
    (then the smaller deviation, then the first).  Returns (the candidate, the pass it came
    from before the merge)."""
    opts = eng.opts
    done = []       # (candidate after its merge, the pass it came from)
    for name, cst, ctx in cands:
        _set_context(eng, ctx.copy())
        first = name
        if cst.k > eng.model.min_classes and not eng.out_of_time():
            d = log.start("merge")
            # a warm start re-solves a slider step: past its first failed removal it goes on
            # only while within a share of the iterations of the solve it descends from
            large = len(eng.V0) > WARM_LARGE_VERTICES
            until = None if not warm else int(
                (WARM_MERGE_SHARE_LARGE if large else WARM_MERGE_SHARE) * eng.cold_iterations)
            m = _merge_pass(eng, cst, max_failures=opts.merge_trials, until=until, strict=large)
            log.end(d, m, True, f"{cst.k - m.k} classes removed from the {name} state")
            if m.k < cst.k:
                name, cst = "merge", m
        done.append((Candidate(name, cst, _context(eng)), first))
    i = min(range(len(done)), key=lambda i: (done[i][0].state.k, done[i][0].state.max_dev, i))
    return done[i]


def _guard(eng: Engine, st: State, kept: str, reached: bool):
    """The returned state keeps every limit: else the undisturbed mesh with its classes; and
    when every state that came closer broke a limit, their classes on the undisturbed surface
    when that is better than the best admissible state.  Returns (state, kept, reached)."""
    if not eng.admissible(st):
        st = kmeans_state(eng, eng.V0.copy(), st.b, st.custom)
        kept = "undisturbed"
        reached = eng.reached(st)
    if not reached and eng.rejected_b is not None:
        alt = kmeans_state(eng, eng.V0.copy(), eng.rejected_b, np.zeros(len(eng.F), bool))
        if alt.max_gap < st.max_gap:
            st, kept, reached = alt, "undisturbed", eng.reached(alt)
    return st, kept, reached


class _Context(NamedTuple):
    """What a pass changes in the engine besides the iteration count: the per-vertex closeness
    and anchor weights, the closeness of the pass, the deviation limit it keeps and the share of
    the deviation target past which vertices are held."""
    vertex_weight: np.ndarray
    anchor_weight: np.ndarray
    closeness: Optional[float]
    dev_limit: Optional[float]
    hold_from: float

    def copy(self) -> "_Context":
        return self._replace(vertex_weight=self.vertex_weight.copy(),
                             anchor_weight=self.anchor_weight.copy())


def _context(eng: Engine) -> _Context:
    return _Context(eng.vertex_weight, eng.anchor_weight, eng.closeness, eng.dev_limit,
                    eng.hold_from)


def _set_context(eng: Engine, ctx: _Context) -> None:
    eng.vertex_weight, eng.anchor_weight, eng.closeness, eng.dev_limit, eng.hold_from = ctx


def _merge_order(eng: Engine, st: State) -> list:
    """Classes worth trying to remove, most promising first.

    For class j the score is the worst member's distance to its second-best class,
    sqrt(D / 3) (the RMS vertex distance, a lower bound of the member's max gap after the
    merge without moving a vertex).  Classes whose members all sit far from every other class are
    not tried: the optimizer would have to move the surface a long way."""
    keep = ~st.custom
    lab = st.labels[keep]
    k = st.k
    if k <= eng.model.min_classes or not len(lab):
        return []
    second = eng.model.second_nearest(st.X, st.b, st.labels, keep)
    score = np.zeros(k)
    np.maximum.at(score, lab, second)
    return [int(j) for j in np.argsort(score, kind="stable") if score[j] < 4.0 * eng.eps]


def _merge_pass(eng: Engine, st: State, max_failures: int,
                until: Optional[int] = None, strict: bool = False) -> State:
    """Try to remove classes (most promising first), re-optimize briefly, keep each removal while
    the tolerance holds; stop after ``max_failures`` failures.  With ``until`` (a warm start), stop
    at the first failure once the engine has run ``until`` iterations, and at WARM_FAILURE_STREAK
    failures in a row before (``strict``: no trial starts past ``until``).  A trial stops as soon
    as the tolerance holds (often after one or two iterations) or as soon as it is clearly
    failing.
    (Removing several classes per trial was measured slower: failed batches cost more than the
    single removals they replace.)"""
    failed: list = []
    streak = 0      # failed removals in a row

    def within_budget() -> bool:
        if until is None or (not failed and not strict):
            return True
        return eng.iterations < until and streak < WARM_FAILURE_STREAK

    model = eng.model
    while st.k > model.min_classes and not eng.out_of_time() and len(failed) < max_failures \
            and within_budget():
        cand = [j for j in _merge_order(eng, st)
                if not any(model.same(model.outline(st.b, j), f, 1e-3 * eng.eps) for f in failed)]
        if not cand:
            break
        j = cand[0]
        keep = np.ones(st.k, bool)
        keep[j] = False
        b2 = model.take(st.b, keep)
        remap = np.cumsum(keep) - 1
        hint = np.where(keep[st.labels], remap[st.labels], -1)
        trial = State(st.X, b2, hint, st.custom, np.inf, st.max_dev, st.max_normal, st.iteration)
        new, reached = iterate(eng, trial, MERGE_TRIAL_ITERATIONS, allow_add=False,
                               max_classes=len(b2), abort_above=2.0 * eng.eps)
        if reached and new.k <= len(b2):
            st = new
            streak = 0
        else:
            failed.append(model.outline(st.b, j).copy())
            streak += 1
    return st


def _custom_pass(eng: Engine, st: State) -> State:
    """Spend the one-off panel budget on the smallest classes when that removes them."""
    budget = eng.opts.max_custom - int(st.custom.sum())
    model = eng.model
    while budget > 0 and st.k > model.min_classes and not eng.out_of_time():
        counts = np.bincount(st.labels[~st.custom], minlength=st.k)
        # (a class the face model must keep, e.g. the last of a polygon group, is not spent)
        removable = model.removable(st.b)
        j = int(np.argmin(np.where(removable, counts, np.iinfo(np.int64).max)))
        if counts[j] > budget or not removable[j]:
            break
        custom = st.custom | ((st.labels == j) & ~st.custom)
        keep = np.ones(st.k, bool)
        keep[j] = False
        remap = np.cumsum(keep) - 1
        trial = State(st.X, model.take(st.b, keep), np.where(custom, 0, remap[st.labels]), custom, np.inf,
                      st.max_dev, st.max_normal, st.iteration)
        new, reached = iterate(eng, trial, 8, allow_add=False, max_classes=int(keep.sum()))
        if not reached:
            break
        budget -= int(counts[j])
        st = new
    return st


def kmeans_state(eng: Engine, X: np.ndarray, b, custom: np.ndarray) -> State:
    """Classes b refitted by k-means on positions X (no vertex moved), measured."""
    b2, labels = eng.model.kmeans(X, b, custom)
    return measure(eng, State(X, b2, labels, custom, np.inf, 0.0))
