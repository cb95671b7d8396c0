"""Engine behaviour beyond a single run: warm starts, the limits every returned result keeps,
the diagnosis of a tolerance out of reach, the pass marks of the history, determinism."""
from __future__ import annotations

import threading

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import equiclass
from equiclass.core import examples
from test_core_pipeline import check_result


def normal_change_deg(V0, X, F):
    n0 = np.cross(V0[F[:, 1]] - V0[F[:, 0]], V0[F[:, 2]] - V0[F[:, 0]])
    n1 = np.cross(X[F[:, 1]] - X[F[:, 0]], X[F[:, 2]] - X[F[:, 0]])
    c = (n0 * n1).sum(1) / np.linalg.norm(n0, axis=1) / np.linalg.norm(n1, axis=1)
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


@pytest.fixture(scope="module")
def dome_result():
    V, F = examples.paraboloid_dome(14)
    return V, F, equiclass.discretize(V, F, tolerance=0.1)


def test_warm_start_from_a_converged_result_returns_at_once_with_the_same_answer(dome_result):
    V, F, r = dome_result
    assert r.converged
    w = equiclass.discretize(V, F, tolerance=0.1, initial=r)
    assert w.converged
    assert w.stats["iterations"] == 0                       # nothing to do
    assert w.stats["kept"]["pass"] == "warm start"
    np.testing.assert_array_equal(w.vertices, r.vertices)
    np.testing.assert_array_equal(w.labels, r.labels)
    assert [c.outline.tolist() for c in w.classes] == [c.outline.tolist() for c in r.classes]
    assert w.stats["max_gap"] == pytest.approx(r.stats["max_gap"], rel=1e-12)
    check_result(V, F, w, tol_pct=0.1)


@pytest.mark.parametrize("step", [0.8, 1.25])
def test_a_tolerance_step_from_a_warm_start_is_certified_and_cheaper(dome_result, step):
    V, F, r = dome_result
    cold = equiclass.discretize(V, F, tolerance=0.1 * step)
    warm = equiclass.discretize(V, F, tolerance=0.1 * step, initial=r)
    assert warm.converged
    check_result(V, F, warm, tol_pct=0.1 * step)
    assert warm.stats["iterations"] < cold.stats["iterations"]
    if step > 1:   # a looser tolerance never needs more classes than the previous answer
        assert warm.stats["classes"] <= r.stats["classes"]


def test_a_tighter_step_that_needs_no_new_class_tries_no_removal(dome_result):
    """The classes of a converged run whose merge pass ended with them, at a tighter tolerance
    that they still hold: no removal is tried again (it took 8 iterations, and failed).  A
    tighter step that adds classes merges; a looser one does too."""
    V, F, r = dome_result
    assert "merge" in [p["pass"] for p in r.stats["passes"]]
    w = equiclass.discretize(V, F, tolerance=0.099, initial=r)
    assert w.converged and w.stats["classes"] == r.stats["classes"]
    assert w.stats["iterations"] == 0 and w.stats["passes"] == []
    check_result(V, F, w, tol_pct=0.099)
    t = equiclass.discretize(V, F, tolerance=0.08, initial=r)
    assert t.converged and t.stats["classes"] > r.stats["classes"]
    assert [p["pass"] for p in t.stats["passes"]] == ["climb", "merge"]
    lo = equiclass.discretize(V, F, tolerance=0.125, initial=r)
    assert "merge" in [p["pass"] for p in lo.stats["passes"]]
    # other options than the tolerance: the earlier merge pass says nothing of these
    other = equiclass.discretize(V, F, tolerance=0.099, max_deviation=0.3, initial=r)
    assert "merge" in [p["pass"] for p in other.stats["passes"]]


def test_a_result_carries_its_holds_and_a_warm_start_resumes_them(dome_result):
    import pickle
    from types import SimpleNamespace

    from equiclass.core.pipeline import _carry_holds
    from equiclass.core.result import result_from_json, result_to_json
    V, F, r = dome_result
    n = len(V)
    h = r.holds
    assert set(h) == {"vertex", "anchor", "target", "iterations"}
    assert all(np.shape(h[k]) == (n,) and np.isfinite(h[k]).all() for k in h if k != "iterations")
    assert h["iterations"] == r.stats["iterations"] > 0
    assert (h["vertex"] > 0).all() and (h["anchor"] >= 0).all()
    # they travel to a worker process with the result, and are not part of the JSON
    assert np.array_equal(pickle.loads(pickle.dumps(r)).holds["vertex"], h["vertex"])
    assert "holds" not in result_to_json(r)
    back = result_from_json(result_to_json(r))
    assert back.holds is None
    w = equiclass.discretize(V, F, tolerance=0.08, initial=back)   # fresh weights: still warm
    assert w.converged and w.stats["passes"][0]["pass"] != "loose"
    # a chain of warm starts keeps the iterations of the cold solve it descends from
    w2 = equiclass.discretize(V, F, tolerance=0.07, initial=equiclass.discretize(
        V, F, tolerance=0.085, initial=r))
    assert w2.holds["iterations"] == r.stats["iterations"]
    # resumed on an engine: never weaker than its own start, rescaled to the new targets
    # (a weight grows with (deviation / target)^2), anchors as they were; other meshes ignored
    eng = SimpleNamespace(alpha=0.5, dev_target=np.full(3, 2.0), vertex_weight=np.ones(3),
                          anchor_weight=np.zeros(3))
    _carry_holds(eng, {"vertex": np.array([0.25, 2.0, 8.0]), "anchor": np.array([0, 1.0, 3.0]),
                       "target": np.full(3, 1.0)})
    np.testing.assert_allclose(eng.vertex_weight, [1.0, 1.0, 4.0])   # 8 / 0.5 * (1/2)^2
    np.testing.assert_allclose(eng.anchor_weight, [0.0, 2.0, 6.0])
    before = (eng.vertex_weight.copy(), eng.anchor_weight.copy())
    for bad in (None, {}, {"vertex": np.ones(4), "anchor": np.ones(4)},
                {"vertex": np.array([np.nan, 1, 1]), "anchor": np.ones(3) * np.inf}, "holds"):
        _carry_holds(eng, bad)
        assert np.array_equal(eng.vertex_weight, before[0])
        assert np.array_equal(eng.anchor_weight, before[1])


def test_a_warm_climb_adds_a_class_per_face_over_in_batches():
    from equiclass.core.iterate import WARM_ADD_SHARE, n_to_add
    eps = 1.0
    gap = np.r_[np.full(5, 1.2), np.zeros(995)]          # 5 faces just over the tolerance
    assert n_to_add(gap, eps, 80, 200) == 1              # a cold climb near the tolerance: one
    assert n_to_add(gap, eps, 80, 200, warm=True) == 5   # a warm one: one per face over
    assert n_to_add(gap, eps, 16, 200, warm=True) == int(16 * WARM_ADD_SHARE)
    assert n_to_add(gap, eps, 3, 200, warm=True) == 1    # at least one
    assert n_to_add(gap, eps, 80, 82, warm=True) == 2    # never past max_classes
    assert n_to_add(gap, eps, 82, 82, warm=True) == 0


def test_a_looser_step_from_a_result_that_failed_its_tolerance_starts_over():
    V, F = examples.paraboloid_dome(10)
    failed = equiclass.discretize(V, F, tolerance=0.01, max_classes=2, merge_trials=1)
    assert not failed.converged
    looser = equiclass.discretize(V, F, tolerance=0.2, max_classes=2, initial=failed)
    cold = equiclass.discretize(V, F, tolerance=0.2, max_classes=2)
    assert any("did not reach its tolerance" in w for w in looser.warnings), looser.warnings
    assert looser.stats["iterations"] == cold.stats["iterations"]
    np.testing.assert_array_equal(looser.vertices, cold.vertices)
    # a tighter step from it is still a warm start (it cannot do better from the start either)
    seen = []
    tighter = equiclass.discretize(V, F, tolerance=0.008, max_classes=2, initial=failed,
                                   progress=lambda p: seen.append(p["pass"]))
    assert not any("did not reach" in w for w in tighter.warnings)
    assert seen[0] == "warm start"


def test_warm_start_of_another_mesh_is_ignored_with_a_warning(dome_result):
    V, F, r = dome_result
    V2, F2 = examples.paraboloid_dome(10)
    w = equiclass.discretize(V2, F2, tolerance=0.1, initial=r)
    assert any("not of this mesh" in x for x in w.warnings), w.warnings
    check_result(V2, F2, w, tol_pct=0.1)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n=st.integers(6, 12), amp=st.floats(0.2, 2.5),
       tol=st.sampled_from([1e-4, 0.01, 0.05, 0.2]), max_classes=st.integers(1, 8),
       max_tilt=st.sampled_from([0.0, 3.0, 10.0]), iters=st.integers(1, 40))
def test_every_returned_result_keeps_the_normal_change_limit(seed, n, amp, tol, max_classes,
                                                             max_tilt, iters):
    rng = np.random.default_rng(seed)
    V, F = examples.wavy_sheet(n, amp=amp, seed=seed % 7)
    V = V + rng.normal(scale=0.02, size=V.shape)            # a rough, irregular surface
    r = equiclass.discretize(V, F, tolerance=tol, max_classes=max_classes, max_tilt=max_tilt,
                             max_iterations=iters, time_limit=20)
    limit = max_tilt if max_tilt > 0 else 10.0
    got = normal_change_deg(r.original_vertices, r.vertices, r.faces)
    assert got.max() <= limit + 1e-6, (got.max(), r.stats["kept"], r.warnings)
    assert r.stats["max_normal_change_deg"] <= limit + 1e-6
    check_result(V, F, r, tol_pct=tol)


def test_a_time_limited_run_keeps_the_normal_change_limit():
    V, F = examples.wavy_sheet(20, amp=2.0)
    r = equiclass.discretize(V, F, tolerance=1e-4, time_limit=0.5)
    assert not r.converged
    assert normal_change_deg(V, r.vertices, F).max() <= 10.0 + 1e-6


def test_a_cancelled_run_raises_and_leaves_nothing_half_done():
    V, F = examples.wavy_sheet(14)
    ev = threading.Event()
    calls = []

    def progress(p):
        calls.append(p)
        if p["iteration"] >= 3:
            ev.set()
    with pytest.raises(equiclass.Cancelled):
        equiclass.discretize(V, F, tolerance=1e-4, progress=progress, cancel=ev)
    assert calls and calls[-1]["iteration"] <= 4


def test_a_tolerance_out_of_reach_is_diagnosed_with_the_numbers():
    rng = np.random.default_rng(1)
    V, F = examples.wavy_sheet(16, amp=1.0)
    V = V + rng.normal(scale=0.05, size=V.shape)             # every triangle different
    r = equiclass.discretize(V, F, tolerance=0.005, max_classes=4, time_limit=60)
    assert not r.converged
    text = " ".join(r.warnings)
    assert "max_classes" in text and "without moving a vertex" in text, r.warnings
    assert "raise the tolerance" in text
    # said early: the climb stops soon after it reaches max_classes, not at the time limit
    climb = [p for p in r.stats["passes"] if p["pass"] == "climb"][0]
    assert climb["note"] == "max_classes reached"
    assert r.stats["iterations"] < 120
    check_result(V, F, r, tol_pct=0.005)


def test_the_history_marks_its_passes_and_the_kept_state(dome_result):
    V, F, r = dome_result
    s = r.stats
    names = [p["pass"] for p in s["passes"]]
    assert names and names[0] in ("climb", "baseline")
    its = [row[0] for row in s["history"]]
    for p in s["passes"]:
        assert p["first_iteration"] >= 0 and p["last_iteration"] <= s["iterations"]
        assert p["iterations"] == max(0, p["last_iteration"] - p["first_iteration"] + 1)
    kept = s["kept"]
    assert kept["pass"] in names + ["start"]
    assert kept["iteration"] in its
    # the kept row of the history is the returned class count (before certification relabels)
    row = [h for h in s["history"] if h[0] == kept["iteration"]][-1]
    assert row[1] >= s["classes"]
    assert row[2] <= s["tolerance"] * (1 + 1e-9)


def test_clustering_alone_is_never_beaten_by_a_worse_answer():
    """A near-flat regular grid: clustering alone is exact with 2 classes (no vertex moves);
    the result never has more."""
    V, F = examples.tensile_grid(12, relax=False)
    V = V.copy()
    V[:, 2] = 0.0
    r = equiclass.discretize(V, F, tolerance=0.01)
    assert r.converged and r.stats["classes"] <= 2


def test_a_warm_start_never_overrides_the_new_options(dome_result):
    """The same mesh with other options is not 'the same request': max_classes, oriented and
    the rest hold for the warm-started run as for a cold one."""
    V, F, r = dome_result
    assert r.stats["classes"] > 1
    w = equiclass.discretize(V, F, tolerance=0.1, max_classes=1, initial=r)
    assert w.stats["classes"] <= 1
    check_result(V, F, w, tol_pct=0.1)
    o = equiclass.discretize(V, F, tolerance=0.1, oriented=True, initial=r)
    assert o.stats["oriented"] is True and o.stats["iterations"] > 0
    check_result(V, F, o, tol_pct=0.1, oriented=True)


@pytest.mark.parametrize("opts", [{"tolerance": 5e-324}, {"tolerance_abs": 1e-300},
                                  {"max_deviation_abs": 1e-320}])
def test_a_tolerance_below_double_precision_is_an_options_error(opts):
    V, F = examples.paraboloid_dome(4)
    with pytest.raises(equiclass.OptionsError, match="too small"):
        equiclass.discretize(V, F, **opts)



@pytest.fixture(scope="module")
def loose_result():
    """A dome whose climb uses under half the deviation budget: the loose climbs run."""
    V, F = examples.paraboloid_dome(20)
    return V, F, equiclass.discretize(V, F, tolerance=0.05)


def test_the_loose_climbs_spend_the_deviation_budget_without_breaking_it(loose_result):
    V, F, r = loose_result
    s = r.stats
    names = [p["pass"] for p in s["passes"]]
    assert "loose" in names and "restart" not in names
    climb = [p for p in s["passes"] if p["pass"] == "climb"][0]
    assert r.converged and s["classes"] < climb["classes"]
    assert s["max_deviation"] <= s["deviation_target"] * (1 + 1e-9)
    check_result(V, F, r, tol_pct=0.05)


def test_the_loose_climbs_keep_an_enforced_max_deviation():
    V, F = examples.paraboloid_dome(20)
    r = equiclass.discretize(V, F, tolerance=0.05, max_deviation=0.06)
    assert r.converged
    assert r.stats["max_deviation_percent"] <= 0.06 * (1 + 1e-9)
    check_result(V, F, r, tol_pct=0.05)


def test_the_kept_state_has_the_fewest_classes_of_every_pass_that_reached(loose_result):
    V, F, r = loose_result
    reached = [p["classes"] for p in r.stats["passes"] if p["reached"]]
    assert reached and r.stats["classes"] <= min(reached)


def test_same_answer_in_another_process(loose_result):
    """Every pass (climb, loose climbs, merges of several candidates) is deterministic: a fresh
    interpreter returns the very same vertices and classes."""
    import hashlib
    import subprocess
    import sys
    V, F, r = loose_result
    code = ("import hashlib, equiclass; from equiclass.core import examples; "
            "V, F = examples.paraboloid_dome(20); r = equiclass.discretize(V, F, tolerance=0.05); "
            "print(hashlib.sha256(r.vertices.tobytes()).hexdigest(), r.stats['classes'])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    digest, k = out.stdout.split()
    assert digest == hashlib.sha256(r.vertices.tobytes()).hexdigest()
    assert int(k) == r.stats["classes"]


def test_a_result_says_its_face_model_and_keeps_it_through_json(dome_result):
    from equiclass.core import polygon_examples as E
    from equiclass.core.result import result_from_json, result_to_json
    V, F, r = dome_result
    assert r.face_model == "triangles" and r.sides is None
    Vq, Q = E.quad_grid(4, 4, "dome")
    p = equiclass.discretize(Vq, Q, tolerance=0.5, polygons=True)
    assert p.face_model == "polygons" and np.array_equal(p.sides, np.full(len(Q), 4))
    for res in (r, p):
        back = result_from_json(result_to_json(res))
        assert back.face_model == res.face_model
        assert back.polygons() == res.polygons()


def test_polygons_a_looser_step_from_a_result_that_failed_its_tolerance_starts_over():
    """The warm-start rule of the triangle engine, on planar quads."""
    from equiclass.core import polygon_examples as E
    V, F = E.quad_grid(6, 6, "dome", angle=25)
    opts = dict(polygons=True, max_classes=2, merge_trials=1, time_limit=30)
    failed = equiclass.discretize(V, F, tolerance=0.002, **opts)
    assert not failed.converged
    looser = equiclass.discretize(V, F, tolerance=0.3, initial=failed, **opts)
    cold = equiclass.discretize(V, F, tolerance=0.3, **opts)
    assert any("did not reach its tolerance" in w for w in looser.warnings), looser.warnings
    assert looser.stats["warm_start"] is False and looser.converged
    assert looser.stats["iterations"] == cold.stats["iterations"]
    np.testing.assert_array_equal(looser.vertices, cold.vertices)
    # a tighter step is not what the failed-result rule is about (it is solved from the start
    # here for another reason: the failed answer is further from planar than 0.001 %)
    tighter = equiclass.discretize(V, F, tolerance=0.001, initial=failed, **opts)
    assert not any("did not reach its tolerance" in w for w in tighter.warnings)
    assert any("from planar, more than this tolerance" in w for w in tighter.warnings)


def test_polygons_a_layout_that_cannot_be_planar_within_the_budget_is_diagnosed_with_numbers():
    """The freeform quad grid: 110 quads 0.05-0.089 % of the diagonal from planar, at 0.05 %: the
    run says at once how far from planar they are and that the budget cannot planarize them."""
    import re

    from equiclass.core import polygon_examples as E
    V, F = E.quad_grid(30, 30, "freeform")
    r = equiclass.discretize(V, F, polygons=True, tolerance=0.05)
    assert not r.converged
    msg = [w for w in r.warnings if "cannot be made planar" in w]
    assert msg, r.warnings
    n, worst, budget = re.search(r"(\d+) faces are up to ([\d.]+)% of the diagonal from planar; "
                                 r"this quad layout cannot be made planar within ([\d.]+)% "
                                 r"deviation", msg[0]).groups()
    assert int(n) == 110 and float(worst) == pytest.approx(0.089, abs=1e-3)
    assert float(budget) == pytest.approx(0.1)
    assert "re-mesh along curvature lines" in msg[0]
    assert r.stats["iterations"] == 0            # no class search that could not succeed
    check = np.asarray(r.stats["max_planarity_percent"])
    assert check <= 0.0886                       # nothing made worse: the input geometry
    # within a tolerance the faces meet, no diagnosis
    ok = equiclass.discretize(V, F, polygons=True, tolerance=0.2, time_limit=60)
    assert not any("cannot be made planar" in w for w in ok.warnings)


def test_polygons_carry_their_holds_and_a_chain_of_warm_starts_keeps_the_cold_iterations():
    from equiclass.core import polygon_examples as E
    V, F = E.quad_grid(10, 10, "dome", angle=25)
    r = equiclass.discretize(V, F, tolerance=0.05, polygons=True)
    h = r.holds
    assert set(h) == {"vertex", "anchor", "target", "iterations"}
    assert all(np.shape(h[k]) == (len(V),) and np.isfinite(h[k]).all() for k in h if k != "iterations")
    assert h["iterations"] == r.stats["iterations"] > 0
    # a tighter step, still above the previous answer's planarity (below it: the next test)
    t2 = max(0.04, 1.02 * r.stats["max_planarity_percent"])
    w = equiclass.discretize(V, F, tolerance=t2, polygons=True, initial=r)
    assert w.stats["warm_start"] and w.converged
    assert w.holds["iterations"] == r.stats["iterations"]
    # resumed: never weaker than the previous run's grown weights (rescaled to the new targets)
    scale = (h["target"] / w.holds["target"]) ** 2
    cap = 1e4 * r.stats["options"]["closeness"]              # the loop's cap on a weight
    assert (w.holds["vertex"] >= np.minimum(h["vertex"] * scale, cap) * (1 - 1e-9)).all()
    assert (w.holds["anchor"] >= h["anchor"] - 1e-12).all()


def test_polygons_a_step_below_the_previous_planarity_solves_from_the_start():
    """Faces further from planar than the new tolerance fit no class: a previous answer like that
    is no start, the step is solved from the start (same answer as a cold solve), with a word."""
    from equiclass.core import polygon_examples as E
    V, F = E.quad_grid(8, 8, "dome", angle=25)
    r = equiclass.discretize(V, F, tolerance=0.05, polygons=True)
    pl = r.stats["max_planarity_percent"]
    assert 0 < pl < 0.05
    tight = 0.9 * pl
    w = equiclass.discretize(V, F, tolerance=tight, polygons=True, initial=r)
    cold = equiclass.discretize(V, F, tolerance=tight, polygons=True)
    assert w.stats["warm_start"] is False
    assert any("from planar, more than this tolerance" in x for x in w.warnings), w.warnings
    assert w.stats["classes"] == cold.stats["classes"]
    np.testing.assert_array_equal(w.vertices, cold.vertices)
    # above it, the same previous answer is a start
    ok = equiclass.discretize(V, F, tolerance=1.1 * pl, polygons=True, initial=r)
    assert ok.stats["warm_start"] is True


def _newell(V, faces, sides):
    out = []
    for f, s in zip(np.asarray(faces), sides):
        P = V[f[:s]] - V[f[:s]].mean(0)
        n = np.cross(P, np.roll(P, -1, axis=0)).sum(0)
        out.append(n / np.linalg.norm(n))
    return np.asarray(out)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n=st.integers(5, 9), shape=st.sampled_from(["dome", "saddle", "wavy"]),
       tol=st.sampled_from([0.01, 0.05, 0.2]), max_classes=st.integers(1, 6),
       max_tilt=st.sampled_from([0.0, 2.0, 10.0]), iters=st.integers(1, 30))
def test_polygons_every_returned_result_keeps_the_normal_change_limit(seed, n, shape, tol, max_classes,
                                                                      max_tilt, iters):
    """The triangle engine's guard, on quads: whatever stops the run, no returned face has
    turned further from its original normal than max_tilt (else 10 degrees), measured here
    from the faces' own Newell normals."""
    from equiclass.core import polygon_examples as E
    V, F = E.quad_grid(n, n, shape, angle=10 + seed % 40)
    r = equiclass.discretize(V, F, polygons=True, tolerance=tol, max_classes=max_classes,
                             max_tilt=max_tilt, max_iterations=iters, time_limit=20)
    limit = max_tilt if max_tilt > 0 else 10.0
    n0, n1 = _newell(V, r.faces, r.sides), _newell(r.vertices, r.faces, r.sides)
    got = np.degrees(np.arccos(np.clip((n0 * n1).sum(1), -1, 1)))
    assert got.max() <= limit + 1e-6, (got.max(), r.stats["kept"], r.warnings)
    assert r.stats["max_normal_change_deg"] <= limit + 1e-6
    assert r.stats["normal_change_limit_deg"] == limit


def test_polygons_a_tolerance_out_of_reach_is_diagnosed_with_the_numbers():
    """The triangle engine's max_classes diagnosis, on quads: said early, with the numbers."""
    from equiclass.core import polygon_examples as E
    V, F = E.quad_grid(12, 12, "dome", angle=25)
    r = equiclass.discretize(V, F, polygons=True, tolerance=0.03, max_classes=2, time_limit=60)
    assert not r.converged
    text = " ".join(r.warnings)
    assert "max_classes" in text and "without moving a vertex" in text, r.warnings
    assert "panel layout" in text and "raise the tolerance" in text
    climb = [p for p in r.stats["passes"] if p["pass"] == "climb"][0]
    assert climb["note"] == "max_classes reached"
    assert r.stats["iterations"] < 120
    assert r.stats["classes"] <= 2
    # the numbers said are the measured ones: the best gap is at least the tolerance
    best = float(text.split("max gap is ")[1].split("%")[0])
    assert best >= 0.03


def test_a_stall_is_less_than_three_percent_progress_over_the_patience():
    from equiclass.core.iterate import stalled
    assert stalled([1.0, 0.99, 0.985], 2, np.inf)          # 0.985 > 0.97 * 0.99
    assert not stalled([1.0, 0.99, 0.95], 2, np.inf)
    assert stalled([1.0, 0.99, 0.985, 0.98], 4, np.inf)    # against the first only
    assert not stalled([1.0, 0.99, 0.985, 0.96], 4, np.inf)
    # patience 1: the one gap since the addition against the gap before it
    assert stalled([0.99], 1, 1.0) and not stalled([0.9], 1, 1.0)
    assert stalled([0.99], 1, np.inf) is False and stalled([1.0, 0.99], 1, np.inf)


def test_a_climb_with_patience_one_runs_and_adds_classes():
    import time as _time

    from equiclass.core.faces import Triangles
    from equiclass.core.iterate import State, iterate
    from equiclass.core.options import parse_options
    from equiclass.core.pipeline import _setup
    V, F = examples.paraboloid_dome(8)
    model = Triangles(F, False)
    opts = parse_options({"tolerance": 0.01})
    eng = _setup(V, model, opts, None, None, _time.perf_counter(), [])
    b, lab = model.seed(V, 1)
    st = State(V.copy(), b, lab, np.zeros(len(F), bool), np.inf, 0.0)
    out, _ = iterate(eng, st, 12, patience=1)
    assert eng.iterations == 12 or out.max_gap <= eng.eps
    assert out.k > 1


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 2500), st.integers(1, 6), st.floats(0.001, 0.3), st.integers(1, 600),
       st.integers(0, 2**31))
def test_the_lower_bound_counts_as_the_plain_greedy_scan(m, d, eps, cap, seed):
    """``faces._separated`` reads its order in blocks and skips a block's taken faces at once:
    the count is the plain greedy scan's, face by face."""
    from scipy.spatial import cKDTree

    from equiclass.core.faces import _separated
    rng = np.random.default_rng(seed)
    s = rng.random((m, d))
    order = rng.permutation(m)
    tree, taken, n = cKDTree(s), np.zeros(m, bool), 0
    for f in order:
        if not taken[f]:
            n += 1
            if n >= cap:
                break
            taken[tree.query_ball_point(s[f], 4.0 * eps, p=np.inf)] = True
    assert _separated(s, order, eps, cap, 0) == n
