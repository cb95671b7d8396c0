"""Planar polygon panels end to end through the one engine (the polygon face model, core.faces) and the polygon validator."""
from __future__ import annotations

import json

import numpy as np
import pytest

import equiclass
from answer_checks import correspondences, fit_gap, kabsch_place, planarity, shape_difference
from equiclass.core import polygon_examples as E
from equiclass.core.mesh import MeshError, validate_mesh
from equiclass.core.result import result_from_json, result_to_json


def discretize_polygons(V, F, **kw):
    """The polygon face model through the public entry point."""
    return equiclass.discretize(V, F, polygons=True, **kw)


def _check_certified(r, faces):
    """Everything the polygon Result promises, recomputed from r.vertices and the class outlines
    (answer_checks: plain SVD fits, side and diagonal lengths, best-fit planes)."""
    s = r.stats
    assert r.polygons() == [list(f) for f in faces]            # topology and face order unchanged
    assert len(r.labels) == len(faces)
    sides = np.asarray([len(f) for f in faces])
    assert np.array_equal(r.sides, sides)
    for f, lab in enumerate(r.labels):                         # a face's class has its sides
        assert r.classes[lab].sides == sides[f]
    X = np.asarray(r.vertices)
    scale = float(np.linalg.norm(X.max(0) - X.min(0)))
    atol = 1e-9 * scale
    # the certificate, recomputed: each panel is its class outline (its sides and diagonals, any
    # rotation or reversal of the corners) rigidly placed on its face by the least-squares fit of
    # one correspondence; the face's gap is its distance to it
    mine = np.empty(len(faces))
    for f, (poly, panel, lab) in enumerate(zip(r.polygons(), r.panel_polygons(), r.labels)):
        face, o = X[poly], np.asarray(r.classes[lab].outline, float)
        panel = np.asarray(panel, float)
        mine[f] = np.linalg.norm(face - panel, axis=1).max()
        if r.classes[lab].custom:       # cut to its face: the face's own shape, flattened
            assert shape_difference(panel, o) <= 2 * mine[f] + atol
            continue
        assert shape_difference(panel, o) <= atol, (f, shape_difference(panel, o))
        fits = [np.abs(kabsch_place(o[p], face) - panel).max() for p in correspondences(len(poly))]
        assert min(fits) <= 1e-7 * scale, (f, min(fits))
        assert fit_gap(face, o) <= mine[f] * (1 + 1e-9) + atol
    assert np.allclose(r.gaps, mine, rtol=1e-7, atol=atol), np.abs(r.gaps - mine).max()
    assert s["max_gap"] == pytest.approx(mine.max(), rel=1e-7, abs=atol)
    # planarity, recomputed from the returned vertices
    flat = np.array([planarity(X[poly]) for poly in r.polygons()])
    assert np.allclose(r.planarity, flat, rtol=1e-6, atol=atol), np.abs(r.planarity - flat).max()
    assert s["max_planarity"] == pytest.approx(flat.max(), rel=1e-6, abs=atol)
    if s["converged"]:
        assert mine.max() <= s["tolerance"] * (1 + 1e-9)
        assert flat.max() <= s["tolerance"] * (1 + 1e-9)       # every face planar within it
    counts = np.bincount(r.labels, minlength=len(r.classes))
    assert [c.count for c in r.classes] == counts.tolist() and counts.sum() == len(faces)


def test_quad_grid_converges_planar_with_few_classes():
    V, F = E.quad_grid(12, 12, "dome", angle=25)
    r = discretize_polygons(V, F, tolerance=0.05)
    _check_certified(r, F)
    s = r.stats
    assert s["converged"]
    assert s["faces_by_sides"] == {"4": 144}
    assert s["classes"] <= 0.5 * s["baseline_classes"]      # beats clustering alone
    assert s["max_planarity"] <= s["tolerance"]
    assert s["max_deviation"] <= 3 * s["tolerance"]
    assert s["max_normal_change_deg"] <= 10
    for c in r.classes:                                        # outlines: CCW, first edge on x
        o = np.asarray(c.outline)
        assert np.allclose(o[0], 0) and abs(o[1, 1]) < 1e-12 and o[1, 0] > 0
        assert (o[:, 0] * np.roll(o[:, 1], -1) - np.roll(o[:, 0], -1) * o[:, 1]).sum() > 0
        assert np.allclose(c.edge_lengths, np.linalg.norm(np.roll(o, -1, 0) - o, axis=1))


def test_too_far_from_planar_says_so():
    """The wavy roof's quads on a coarse grid are further from planar than the tolerance, and the
    grid does not follow the surface's conjugate directions: no planar quad mesh is near it.
    Clustering alone cannot answer, and the result says plainly that it did not converge."""
    V, F = E.quad_grid(12, 12, "wavy")
    r = discretize_polygons(V, F, tolerance=0.05, time_limit=20)
    s = r.stats
    assert max(planarity(V[f]) for f in F) > s["tolerance"]
    assert s["baseline_classes"] is None
    assert not s["converged"]
    assert any("tolerance not reached" in w for w in r.warnings)
    assert s["max_gap"] > s["tolerance"]
    _check_certified(r, F)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_planar_classes_need_no_motion(k):
    """A mesh made of k planar polygon classes: clustering alone finds the k classes with ~zero gap
    and no vertex moved; the answer is that, or fewer classes within the tolerance (the optimizer
    must beat clustering alone to be kept)."""
    V, F = E.planar_classes_mesh(k=k)
    r = discretize_polygons(V, F, tolerance=0.05, time_limit=60)
    assert r.stats["converged"]
    assert r.stats["baseline_classes"] == k
    assert r.stats["classes"] <= k
    if r.stats["classes"] == k:
        assert r.stats["max_gap"] <= 1e-9 * r.stats["bbox_diagonal"]
        assert np.abs(r.vertices - V).max() <= 1e-12
    else:
        assert r.stats["kept"]["pass"] != "baseline"
        assert r.stats["max_gap"] <= r.stats["tolerance"] * (1 + 1e-9)
    _check_certified(r, F)


def test_mixed_and_hex_meshes_keep_their_sides():
    V, F = E.mixed_grid(6, 6, "wavy", angle=20)
    r = discretize_polygons(V, F, tolerance=0.05)
    _check_certified(r, F)
    assert {c.sides for c in r.classes} == {3, 4}
    V, F = E.hex_mesh(3, "saddle")
    r = discretize_polygons(V, F, tolerance=0.05, oriented=True)
    _check_certified(r, F)
    assert all(c.sides == 6 for c in r.classes)
    assert not r.mirrored.any() and all(c.mirrored == 0 for c in r.classes)


def test_result_json_round_trip():
    V, F = E.mixed_grid(4, 4, "wavy")
    r = discretize_polygons(V, F, tolerance=0.1)
    d = json.loads(json.dumps(result_to_json(r)))
    assert d["faces"] == [list(f) for f in F]
    assert [len(p) for p in d["panels"]] == [len(f) for f in F]
    assert all(c["sides"] == len(c["outline"]) == len(c["edge_lengths"]) for c in d["classes"])
    assert "max_planarity" in d["stats"] and "max_planarity_percent" in d["stats"]
    back = result_from_json(d)
    assert back.polygons() == [list(f) for f in F]
    assert np.allclose(back.vertices, r.vertices)
    assert all(np.allclose(a, b) for a, b in zip(back.panel_polygons(), r.panel_polygons()))


@pytest.mark.parametrize("faces,problem,index", [
    ([[0, 1, 4, 3], [1, 2, 4, 5]], "non_simple", 1),           # a bow-tie
    ([[0, 1, 4, 3], [1, 2, 5, 4, 1]], "degenerate", 1),        # a vertex twice
    ([[0, 1, 4, 3], [0, 2, 5, 3, 6, 1]], "self_overlapping", 1),  # an edge through a vertex
    ([[0, 1, 4, 3], [0, 1]], "polygon_size", 1),
    ([[0, 1, 4, 3], list(range(7)) + [0, 1, 2]], "polygon_size", 1),
    ([[0, 1, 2], [0, 1, 4, 3]], "degenerate", 0),              # collinear triangle
    ([[0, 1, 4, 3], [1, 2, 5, 9]], "index", 1),
])
def test_validation_names_bad_polygons(faces, problem, index):
    V = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0], [0.5, 0.5, 0]], float)
    with pytest.raises(MeshError) as e:
        validate_mesh(V, faces, polygons=True)
    assert e.value.problem == problem
    assert index in e.value.indices
    assert f"{index}" in str(e.value)


def test_validation_repairs_winding_and_keeps_quads():
    V = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0]], float)
    vp = validate_mesh(V, [[0, 1, 4, 3], [4, 5, 2, 1]], polygons=True)
    assert vp.polygons() == [[0, 1, 4, 3], [1, 2, 5, 4]]
    assert any("reversed the winding" in w for w in vp.warnings)
    vp = validate_mesh(V, np.array([[0, 1, 4, 3, -1], [1, 2, 5, -1, -1]]), polygons=True)
    assert vp.sides.tolist() == [4, 3]


def test_a_tolerance_below_double_precision_is_an_options_error_for_polygons():
    """The same refusal as for triangles (one rule, core.pipeline.model_lengths)."""
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    with pytest.raises(equiclass.OptionsError, match="too small"):
        equiclass.discretize(V, [[0, 1, 2, 3]], polygons=True, tolerance=5e-324)


# ---------------------------------------------------------------- minimax face weights

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays  # noqa: E402

from equiclass.core import faces as PP  # noqa: E402


@settings(max_examples=60, deadline=None)
@given(arrays(float, 12, elements=st.floats(0, 3)), arrays(float, 12, elements=st.floats(0, 2)),
       arrays(float, 12, elements=st.floats(1, 30)))
def test_minimax_weights_grow_only_where_the_shape_is_out(gap_r, planar_r, prev):
    eps = 0.01
    w = PP.minimax_weights(np.ones(12), gap_r * eps, eps, planar_r * eps)
    assert np.all(w >= 1) and np.all(w <= PP.MINIMAX_CAP)
    # a fresh face below MINIMAX_FROM of the tolerance, or too far from planar, is not weighted
    quiet = (gap_r <= PP.MINIMAX_FROM) | (planar_r > PP.MINIMAX_PLANARITY_GATE)
    assert np.all(w[quiet] == 1)
    # at the tolerance a planar-enough face is matched 1 + MINIMAX_GAIN times harder
    at = PP.minimax_weights(np.ones(1), np.array([eps]), eps, np.zeros(1))
    assert at[0] == pytest.approx(1 + PP.MINIMAX_GAIN)
    # more gap never means less weight; a weight decays at most by MINIMAX_DECAY per iteration
    w2 = PP.minimax_weights(np.ones(12), (gap_r + 0.5) * eps, eps, planar_r * eps)
    assert np.all(w2 >= w)
    wd = PP.minimax_weights(prev, gap_r * eps, eps, planar_r * eps)
    assert np.all(wd >= np.minimum(PP.MINIMAX_DECAY * prev, PP.MINIMAX_CAP) - 1e-12)


def test_the_minimax_restart_is_kept_only_when_it_needs_fewer_classes():
    # the bench saddle's twist to tolerance ratio (planarity defect about half the tolerance)
    V, F = E.quad_grid(14, 14, "saddle", angle=25)
    kw = dict(tolerance=0.08, merge=False, time_limit=120)
    r0 = discretize_polygons(V, F, restarts=0, **kw)
    r1 = discretize_polygons(V, F, restarts=1, **kw)
    _check_certified(r0, F)
    _check_certified(r1, F)
    assert r0.stats["converged"] and r1.stats["converged"]
    assert r1.stats["classes"] <= r0.stats["classes"]
    assert r1.stats["max_deviation"] <= 3 * r1.stats["tolerance"]
    assert r1.stats["max_normal_change_deg"] <= 10


# ---------------------------------------------------------------- warm starts (initial=)

def test_warm_start_same_request_is_the_answer_again_and_a_step_starts_from_it():
    V, F = E.quad_grid(12, 12, "dome", angle=25)
    r1 = discretize_polygons(V, F, tolerance=0.05)
    assert r1.stats["converged"] and r1.stats["options"]["tolerance"] == 0.05
    same = discretize_polygons(V, F, tolerance=0.05, initial=r1, time_limit=99)  # budgets aside
    _check_certified(same, F)
    assert same.stats["warm_start"] and same.stats["iterations"] == 0
    assert np.array_equal(same.vertices, r1.vertices) and same.stats["classes"] == r1.stats["classes"]
    # a looser tolerance: the previous answer already holds; its merge pass may only remove classes
    loose = discretize_polygons(V, F, tolerance=0.07, initial=r1)
    _check_certified(loose, F)
    assert loose.stats["converged"] and loose.stats["classes"] <= r1.stats["classes"]
    assert loose.stats["baseline_classes"] is None            # clustering alone is skipped
    # a tighter one: climbs from there, certified within the new tolerance
    tight = discretize_polygons(V, F, tolerance=0.03, initial=r1)
    _check_certified(tight, F)
    assert tight.stats["converged"] and tight.stats["max_gap"] <= tight.stats["tolerance"] * (1 + 1e-9)
    assert tight.stats["max_deviation"] <= 3 * tight.stats["tolerance"]


def test_warm_start_reaches_polygons_through_the_one_entry_point():
    """equiclass.discretize(polygons=True, initial=...) (what the server and Hops slider steps
    call) passes the previous result on."""
    V, F = E.quad_grid(10, 10, "dome", angle=25)
    r1 = equiclass.discretize(V, F, tolerance=0.05, polygons=True)
    same = equiclass.discretize(V, F, tolerance=0.05, polygons=True, initial=r1)
    assert same.stats["warm_start"] and same.stats["iterations"] == 0
    assert np.array_equal(same.vertices, r1.vertices)
    step = equiclass.discretize(V, F, tolerance=0.07, polygons=True, initial=r1)
    assert step.stats["warm_start"] and step.stats["converged"]


def test_warm_start_from_another_mesh_or_too_many_classes_solves_from_the_start():
    V, F = E.quad_grid(12, 12, "dome", angle=25)
    r1 = discretize_polygons(V, F, tolerance=0.05)
    V2, F2 = E.quad_grid(10, 10, "dome", angle=25)
    cold = discretize_polygons(V2, F2, tolerance=0.05)
    other = discretize_polygons(V2, F2, tolerance=0.05, initial=r1)
    assert any("not of this polygon mesh" in w for w in other.warnings)
    assert not other.stats["warm_start"] and other.stats["classes"] == cold.stats["classes"]
    tri = discretize_polygons(V, F, tolerance=0.05, initial=object())   # not a Result at all
    assert not tri.stats["warm_start"] and tri.stats["converged"]
    if r1.stats["classes"] > 1:
        capped = discretize_polygons(V, F, tolerance=0.05, initial=r1,
                                     max_classes=r1.stats["classes"] - 1)
        assert not capped.stats["warm_start"]
        assert capped.stats["classes"] <= r1.stats["classes"] - 1 or not capped.stats["converged"]


# ---------------------------------------------------------------- one-off panels (max_custom)

@pytest.mark.parametrize("budget", [10, 120])
def test_max_custom_buys_fewer_classes_with_certified_planar_one_off_panels(budget):
    V, F = E.quad_grid(16, 16, "dome", angle=25)
    kw = dict(tolerance=0.03, time_limit=60)
    r0 = discretize_polygons(V, F, **kw)
    r = discretize_polygons(V, F, max_custom=budget, **kw)
    _check_certified(r, F)
    s = r.stats
    custom = [c for c in r.classes if c.custom]
    assert len(custom) == s["custom_panels"] <= budget
    assert s["classes"] == len(r.classes) - len(custom)
    assert s["converged"] and s["classes"] <= r0.stats["classes"]
    if custom:
        assert s["classes"] < r0.stats["classes"]          # a one-off panel is only used to remove a class
    assert all(c.count == 1 for c in custom)
    cust_faces = [f for f, lab in enumerate(r.labels) if r.classes[lab].custom]
    assert len(cust_faces) == len(custom) and len(set(r.labels[f] for f in cust_faces)) == len(custom)
    X = np.asarray(r.vertices)
    for f in cust_faces:
        # cut to the face: its outline is the face's own planar shape, placed within the tolerance
        poly = X[F[f]]
        o = np.asarray(r.classes[r.labels[f]].outline)
        d3 = np.linalg.norm(poly[:, None] - poly[None], axis=2)
        d2 = np.linalg.norm(o[:, None] - o[None], axis=2)
        assert np.abs(d3 - d2).max() <= 2 * s["tolerance"]
        assert r.gaps[f] == pytest.approx(planarity(poly), abs=1e-9 * s["bbox_diagonal"])
    js = json.loads(json.dumps(result_to_json(r)))
    back = result_from_json(js)
    assert sum(c.custom for c in back.classes) == len(custom)


@pytest.mark.parametrize("faces", [
    [[0, 1, 4, 3], [1, 2, 5, 4]], [[0, 1, 4, 3], [1, 2, 5, 4, -1, -1]], [[0, 1, 4], [1, 2, 5, 4, 4]],
    [[0, 1, 4, 3], [1, 2, 4, 5]], [[0, 1, 4, 3], [1, 2, 5, 4, 1]], [[0, 1, 4, 3], [0, 1]],
    [[0, 1, 4, 3], list(range(7)) + [0, 1, 2]], [[0, 1, 2], [0, 1, 4, 3]], [[0, 1, 4, 3], [1, 2, 5, 9]],
    [[0, 1, 4, 3], [1, 2, -1, 5]], [[0, 1, 4, 3], [0, 2, 5, 3, 6, 1]],
])
def test_integer_polygon_lists_validate_as_the_generic_lists(faces):
    """Lists of integers take the vectorized path; whole floats the per-face one: the same
    faces, sides and refusals."""
    V = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0], [0.5, 0.5, 0]], float)
    got = []
    for fs in (faces, [[float(i) for i in f] for f in faces]):
        try:
            vp = validate_mesh(V, fs, polygons=True)
            got.append((vp.faces.tolist(), vp.sides.tolist(), vp.warnings))
        except MeshError as e:
            got.append((e.problem, e.indices, str(e)))
    assert got[0] == got[1]


def test_validating_a_mesh_again_gives_the_same_independent_answer():
    """The last mesh's answer is kept (warm steps validate it again), for either face model: the
    same faces, sides and warnings, in arrays of its own; another mesh is checked anew."""
    V = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0]], float)
    faces = [[0, 1, 4, 3], [4, 5, 2, 1], [0, 1, 4, 3]]   # a duplicate, a reversed winding
    a = validate_mesh(V, faces, polygons=True)
    a.faces[:] = 0
    a.warnings.append("x")
    b = validate_mesh(V, faces, polygons=True)
    assert b.faces[:, :4].tolist() == [[0, 1, 4, 3], [1, 2, 5, 4]] and b.sides.tolist() == [4, 4]
    assert len(b.warnings) == 2 and b.flipped.tolist() == [False, True]
    with pytest.raises(MeshError) as e:
        validate_mesh(V, [[0, 1, 4, 3], [1, 2, 4, 5]], polygons=True)
    assert e.value.problem == "non_simple"
    with pytest.raises(MeshError):
        validate_mesh(V, [[0, 1, 4, 3], [1, 2, 4, 5]], polygons=True)
    # triangles: the repair kept the same way, the quad split said before it each time
    tris = [[0, 1, 4], [0, 4, 3], [0, 1, 4], [1, 2, 5, 4]]
    t = validate_mesh(V, tris)
    t.faces[:] = 0
    u = validate_mesh(V, tris)
    assert u.faces.tolist() == [[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]]
    assert u.warnings == validate_mesh(np.array(V), list(tris)).warnings and len(u.warnings) == 2
    assert not np.shares_memory(u.faces, validate_mesh(V, tris).faces)
    with pytest.raises(MeshError):
        validate_mesh(V, [[0, 1, 4], [0, 1, 4, 3], [1, 4, 0, 2]], quads="refuse")


def test_a_mesh_solved_again_gives_the_same_answer_from_the_kept_set_up():
    """The last mesh's validation, surface trees, operators and sparsity plan are kept for the
    next solve of the same mesh (warm tolerance steps): the same vertices, cold and warm, with
    another mesh solved in between or not."""
    V, F = E.quad_grid(8, 8, "saddle", angle=25)
    V2, F2 = E.quad_grid(6, 7, "dome", angle=10)
    a = equiclass.discretize(V, F, polygons=True, tolerance=0.05)
    b = equiclass.discretize(V, F, polygons=True, tolerance=0.05)
    equiclass.discretize(V2, F2, polygons=True, tolerance=0.05)
    c = equiclass.discretize(V, F, polygons=True, tolerance=0.05)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.vertices, c.vertices)
    w1 = equiclass.discretize(V, F, polygons=True, tolerance=0.04, initial=a)
    equiclass.discretize(V2, F2, polygons=True, tolerance=0.05)
    w2 = equiclass.discretize(V, F, polygons=True, tolerance=0.04, initial=a)
    assert np.array_equal(w1.vertices, w2.vertices) and w1.labels.tolist() == w2.labels.tolist()
