"""``equiclass.discretize`` end to end: what it returns is checked against geometry recomputed
here from ``result.vertices`` and the class outlines (reference Kabsch of test_core_congruence),
never against the engine's own numbers alone."""
from __future__ import annotations

import functools
import threading
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import equiclass
from equiclass import Cancelled, validate_mesh
from equiclass.core import examples
from equiclass.core.mesh import bbox_diagonal, boundary_loops
from test_core_congruence import ref_gap, scalene_margin, signed_area2d

DESIGN_STATS = ("tolerance", "max_gap", "mean_gap", "max_deviation", "mean_deviation",
                "bbox_diagonal", "iterations", "converged", "seconds", "history")


# ---------------------------------------------------------------------------------------------
# independent geometry

def segment_distance(P, X, Y):
    """(q, s) distances of points P (q,3) to segments X->Y (s,3)."""
    e = Y - X
    t = np.clip(((P[:, None] - X[None]) * e[None]).sum(-1) / (e * e).sum(-1)[None], 0, 1)
    Q = X[None] + t[..., None] * e[None]
    return np.linalg.norm(P[:, None] - Q, axis=-1)


def distance_to_mesh(P, V, F):
    """(q,) exact distance of each point to the triangle mesh (V, F), brute force."""
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    n = np.cross(B - A, C - A)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    h = ((P[:, None] - A[None]) * n[None]).sum(-1)
    proj = P[:, None] - h[..., None] * n[None]

    def left(X, Y):
        return (np.cross(Y - X, proj - X[None]) * n[None]).sum(-1) >= 0
    inside = left(A, B) & left(B, C) & left(C, A)
    best = np.where(inside, np.abs(h), np.inf)
    for X, Y in ((A, B), (B, C), (C, A)):
        best = np.minimum(best, segment_distance(P, X, Y))
    return best.min(1)


def grid_corners(n):
    return [0, n, n * (n + 1), (n + 1) ** 2 - 1]


def consistently_wound(F) -> bool:
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    return len(np.unique(e, axis=0)) == len(e)


def check_result(V0, F0, r, tol_pct=None, tol_abs=None, oriented=False, dev_limit=None):
    """Everything a Result promises, recomputed from its vertices and class outlines."""
    vm = validate_mesh(V0, F0)
    V0, F = vm.vertices, vm.faces
    m = len(F)
    diag = bbox_diagonal(V0[np.unique(F)])
    eps = tol_abs if tol_abs is not None else tol_pct / 100 * diag
    X = r.vertices
    # topology unchanged, shapes
    assert np.array_equal(r.faces, F)
    assert X.shape == V0.shape and r.labels.shape == (m,) and r.panels.shape == (m, 3, 3)
    assert r.gaps.shape == (m,) and r.mirrored.shape == (m,) and r.deviation.shape == (len(V0),)
    assert np.all(np.isfinite(X))
    # stats
    s = r.stats
    for k in DESIGN_STATS:
        assert k in s, k
    assert s["tolerance"] == pytest.approx(eps, rel=1e-12)
    assert s["bbox_diagonal"] == pytest.approx(diag, rel=1e-12)
    # classes and labels
    k = len(r.classes)
    assert [c.id for c in r.classes] == list(range(k))
    assert r.labels.min() >= 0 and r.labels.max() < k
    counts = np.bincount(r.labels, minlength=k)
    assert [c.count for c in r.classes] == counts.tolist()
    assert counts.sum() == m and np.all(counts > 0)
    assert s["classes"] == sum(1 for c in r.classes if not c.custom)
    assert s["custom_panels"] == sum(1 for c in r.classes if c.custom)
    for c in r.classes:
        o = np.asarray(c.outline, float)
        assert o.shape == (3, 2)
        assert np.all(o[0] == 0) and o[1, 1] == 0 and o[1, 0] > 0 and o[2, 1] > 0
        assert np.allclose(c.edge_lengths, np.linalg.norm(o[[1, 2, 0]] - o, axis=1))
        if c.custom:
            assert c.count == 1 and c.mirrored == 0
    # mirrored
    assert [c.mirrored for c in r.classes] == \
        [int((r.mirrored & (r.labels == c.id)).sum()) for c in r.classes]
    assert all(0 <= c.mirrored <= c.count for c in r.classes)
    if oriented:
        assert not r.mirrored.any() and all(c.mirrored == 0 for c in r.classes)
    # certified gaps, recomputed with the reference Kabsch
    outlines = [np.asarray(c.outline, float) for c in r.classes]
    custom = np.array([r.classes[l].custom for l in r.labels])
    mine = np.array([0.0 if custom[f] else ref_gap(X[F[f]], outlines[r.labels[f]], oriented)
                     for f in range(m)])
    assert np.allclose(r.gaps, mine, rtol=1e-6, atol=1e-9 * diag), np.abs(r.gaps - mine).max()
    assert s["max_gap"] == pytest.approx(float(mine.max()), rel=1e-6, abs=1e-9 * diag)
    assert s["mean_gap"] == pytest.approx(float(mine.mean()), rel=1e-6, abs=1e-9 * diag)
    # panels: the class outline rigidly placed on its face, the gap visible
    el = np.sort(np.linalg.norm(r.panels[:, [1, 2, 0]] - r.panels, axis=2), axis=1)
    ol = np.sort(np.array([r.classes[l].edge_lengths for l in r.labels]), axis=1)
    assert np.allclose(el, ol, atol=1e-9 * diag)
    pg = np.linalg.norm(r.panels - X[F], axis=2).max(1)
    assert np.allclose(pg, r.gaps, rtol=1e-6, atol=1e-9 * diag)
    assert np.array_equal(r.panels[custom], X[F[custom]])
    # mirrored agrees with the geometry for scalene classes
    n_face = np.cross(X[F[:, 1]] - X[F[:, 0]], X[F[:, 2]] - X[F[:, 0]])
    checked = 0
    for f in range(m):
        o = outlines[r.labels[f]]
        if custom[f] or scalene_margin(o) < 1e-3:
            continue
        P = r.panels[f]
        pd = np.linalg.norm(P[[1, 2, 0]] - P, axis=1)
        match = [p for p in ([0, 1, 2], [1, 2, 0], [2, 0, 1], [0, 2, 1], [2, 1, 0], [1, 0, 2])
                 if np.allclose(pd, np.linalg.norm(o[p][[1, 2, 0]] - o[p], axis=1),
                                atol=1e-7 * diag)]
        assert len(match) == 1
        same_side = np.sign(np.cross(P[1] - P[0], P[2] - P[0]) @ n_face[f]) \
            == np.sign(signed_area2d(o[match[0]]))
        assert bool(r.mirrored[f]) == (not same_side), f
        checked += 1
    # deviation from the original surface, recomputed
    used = np.zeros(len(V0), bool)
    used[F.reshape(-1)] = True
    dev = distance_to_mesh(X[used], V0, F)
    assert np.allclose(r.deviation[used], dev, atol=1e-9 * diag)
    assert s["max_deviation"] == pytest.approx(float(dev.max()), abs=1e-9 * diag)
    assert s["mean_deviation"] == pytest.approx(float(dev.mean()), abs=1e-9 * diag)
    # converged exactly when the certified gap (and deviation, when limited) are within bounds
    ok = mine.max() <= eps * (1 + 1e-9) and (dev_limit is None or dev.max() <= dev_limit * (1 + 1e-9))
    assert r.converged == s["converged"] == bool(ok)
    # normal change against the original, recomputed
    n0 = np.cross(V0[F[:, 1]] - V0[F[:, 0]], V0[F[:, 2]] - V0[F[:, 0]])
    cosang = (n0 * n_face).sum(1) / np.linalg.norm(n0, axis=1) / np.linalg.norm(n_face, axis=1)
    change = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
    assert s["max_normal_change_deg"] == pytest.approx(float(change.max()), abs=1e-6)
    # a warning that no vertex was moved must be true
    if any("no vertex was moved" in w for w in r.warnings):
        assert np.array_equal(X, V0), np.abs(X - V0).max()
    # history: [iteration, classes, max_gap]
    h = s["history"]
    assert h and all(len(row) == 3 for row in h)
    assert [row[0] for row in h] == sorted(row[0] for row in h)
    assert h[-1][0] == s["iterations"]
    return checked


# ---------------------------------------------------------------------------------------------
# cached runs (each engine run is paid once)

DOME_N = 12
DOME_TOL = 0.1


@functools.lru_cache(maxsize=None)
def dome():
    return examples.paraboloid_dome(DOME_N)


@functools.lru_cache(maxsize=None)
def run(name):
    V, F = dome()
    if name == "dome":
        return equiclass.discretize(V, F, tolerance=DOME_TOL, time_limit=30)
    if name == "dome_again":
        return equiclass.discretize(V.copy(), F.copy(), tolerance=DOME_TOL, time_limit=30)
    if name == "dome_oriented":
        return equiclass.discretize(V, F, tolerance=DOME_TOL, oriented=True, time_limit=30)
    if name == "dome_fixed":
        return equiclass.discretize(V, F, tolerance=DOME_TOL, fixed=FIXED, time_limit=30)
    if name == "dome_fixed_points":
        return equiclass.discretize(V, F, tolerance=DOME_TOL, time_limit=30,
                                    fixed=[list(V[i] + 1e-9) for i in FIXED])
    if name == "dome_custom":
        return equiclass.discretize(V, F, tolerance=DOME_TOL, max_custom=10, time_limit=30)
    if name == "wavy":
        Vw, Fw = examples.wavy_sheet(12)
        return equiclass.discretize(Vw, Fw, tolerance=0.1, time_limit=8)
    if name == "wavy_dev":
        Vw, Fw = examples.wavy_sheet(12)
        return equiclass.discretize(Vw, Fw, tolerance=0.2, max_deviation=0.02, time_limit=8)
    raise KeyError(name)


FIXED = [20, 45, 84, 100, 128]   # interior vertices of the 13 x 13 dome grid


# ---------------------------------------------------------------------------------------------
# inputs already made of k classes

@pytest.mark.parametrize("v,k", [(2, 2), (3, 2), (4, 5), (6, 6)])
def test_geodesic_sphere_keeps_its_classes_without_motion(v, k):
    V, F = examples.geodesic_sphere(v)
    r = equiclass.discretize(V, F, tolerance=0.001, time_limit=30)
    diag = bbox_diagonal(V)
    assert r.converged
    assert r.stats["classes"] <= k
    assert r.stats["max_gap"] <= 1e-9 * diag
    assert np.abs(r.vertices - V).max() <= 1e-9 * diag
    check_result(V, F, r, tol_pct=0.001)


def test_geodesic_sphere_started_at_its_class_count():
    V, F = examples.geodesic_sphere(4)
    r = equiclass.discretize(V, F, tolerance=0.001, classes=5, time_limit=30)
    assert r.converged and r.stats["classes"] <= 5
    assert np.abs(r.vertices - V).max() <= 1e-9 * bbox_diagonal(V)


def flat_grid(widths, heights):
    x = np.concatenate([[0.0], np.cumsum(widths)])
    y = np.concatenate([[0.0], np.cumsum(heights)])
    X, Y = np.meshgrid(x, y, indexing="ij")
    V = np.stack([X, Y, np.zeros_like(X)], -1).reshape(-1, 3)
    return V, examples.grid_faces(len(widths), len(heights))


def test_flat_grid_of_identical_right_triangles_is_one_class():
    V, F = flat_grid([1.0] * 8, [1.0] * 8)
    r = equiclass.discretize(V, F, tolerance=0.01, time_limit=30)
    assert r.converged and r.n_classes == 1 and r.classes[0].count == len(F)
    assert r.stats["max_gap"] <= 1e-9 * bbox_diagonal(V)
    assert np.abs(r.vertices - V).max() <= 1e-9 * bbox_diagonal(V)
    assert sorted(r.classes[0].edge_lengths) == pytest.approx([1, 1, np.sqrt(2)])
    check_result(V, F, r, tol_pct=0.01)


@st.composite
def k_class_grids(draw):
    """A flat grid whose columns and rows have a few distinct widths, rigidly moved and scaled:
    the cells' right triangles fall into k = #distinct {w, h} leg pairs classes."""
    nw, nh = draw(st.integers(3, 6)), draw(st.integers(3, 6))
    ws = draw(st.lists(st.sampled_from([1.0, 1.5, 2.25]), min_size=nw, max_size=nw))
    hs = draw(st.lists(st.sampled_from([1.0, 1.5, 2.25]), min_size=nh, max_size=nh))
    V, F = flat_grid(ws, hs)
    k = len({tuple(sorted((w, h))) for w in ws for h in hs})
    a, b = draw(st.floats(0, 2 * np.pi)), draw(st.floats(0, np.pi))
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    scale = draw(st.sampled_from([0.01, 1.0, 300.0]))
    t = np.array(draw(st.lists(st.floats(-50, 50), min_size=3, max_size=3)))
    return scale * V @ (Rx @ Rz).T + t, F, k


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(k_class_grids())
def test_input_made_of_k_classes_returns_at_most_k_without_motion(case):
    V, F, k = case
    r = equiclass.discretize(V, F, tolerance=0.001, time_limit=30)
    diag = bbox_diagonal(V)
    assert r.converged
    assert r.stats["classes"] <= k
    assert r.stats["max_gap"] <= 1e-9 * diag
    assert np.abs(r.vertices - V).max() <= 1e-9 * diag
    assert np.array_equal(r.faces, F)


# ---------------------------------------------------------------------------------------------
# the result of a real run, recomputed

@pytest.mark.parametrize("name,kw", [
    ("dome", dict(tol_pct=DOME_TOL)),
    ("dome_oriented", dict(tol_pct=DOME_TOL, oriented=True)),
    ("dome_fixed", dict(tol_pct=DOME_TOL)),
    ("dome_custom", dict(tol_pct=DOME_TOL)),
])
def test_dome_results_are_what_they_claim(name, kw):
    V, F = dome()
    r = run(name)
    checked = check_result(V, F, r, **kw)
    assert checked > 0
    assert r.converged, r.warnings
    assert r.stats["max_gap"] <= r.stats["tolerance"]
    assert r.stats["iterations"] >= 1 and r.stats["classes"] >= 2   # the dome needs the optimizer


def test_wavy_sheet_results_are_what_they_claim():
    V, F = examples.wavy_sheet(12)
    r = run("wavy")
    check_result(V, F, r, tol_pct=0.1)
    assert r.converged, r.warnings


def test_end_to_end_dome_reaches_the_tolerance():
    V, F = examples.paraboloid_dome(14)            # 392 faces
    r = equiclass.discretize(V, F, tolerance=0.1, time_limit=40)
    check_result(V, F, r, tol_pct=0.1)
    assert r.converged, r.warnings
    # clustering alone at this tolerance needs many classes: the optimizer must have done better
    from equiclass.core.pipeline import clustering_only
    base = clustering_only(V, F, r.stats["tolerance"])
    assert base is not None                          # (16 classes today, the optimizer 6)
    assert r.stats["classes"] <= 0.5 * len(base[0])
    assert r.stats["classes"] < len(F) // 10
    assert r.stats["max_normal_change_deg"] < 10


def test_end_to_end_jittered_wavy_sheet_reaches_the_tolerance():
    V, F = examples.wavy_sheet(14, seed=3)        # 392 faces, all different
    r = equiclass.discretize(V, F, tolerance=0.1, time_limit=8)
    check_result(V, F, r, tol_pct=0.1)
    assert r.converged, r.warnings
    assert r.stats["max_normal_change_deg"] < 10


def test_oriented_panels_are_never_mirrored():
    r = run("dome_oriented")
    assert r.stats["oriented"] is True
    assert not r.mirrored.any()
    assert sum(c.mirrored for c in r.classes) == 0
    # the unoriented run does use mirror images on this symmetric dome
    assert run("dome").mirrored.any()


# ---------------------------------------------------------------------------------------------
# what does not move

def test_fixed_vertex_indices_do_not_move():
    V, F = dome()
    r, free = run("dome_fixed"), run("dome")
    assert np.array_equal(r.vertices[FIXED], V[FIXED])
    assert np.abs(free.vertices[FIXED] - V[FIXED]).max() > 0   # they would have moved


def test_fixed_points_snap_to_vertices_that_do_not_move():
    V, F = dome()
    r = run("dome_fixed_points")
    assert np.array_equal(r.vertices[FIXED], V[FIXED])
    assert r.converged


def test_far_fixed_points_snap_with_a_warning():
    V, F = examples.paraboloid_dome(6)
    r = equiclass.discretize(V, F, tolerance=0.5, fixed=[[0.1, 0.2, 3.5]], time_limit=20)
    i = int(np.argmin(np.linalg.norm(V - [0.1, 0.2, 3.5], axis=1)))
    assert np.array_equal(r.vertices[i], V[i])
    assert any("snapped 1 fixed point" in w for w in r.warnings)


def test_boundary_corners_do_not_move_and_boundary_stays_on_the_original_boundary():
    V, F = dome()
    for name in ("dome", "dome_oriented", "dome_custom"):
        r = run(name)
        c = grid_corners(DOME_N)
        assert np.array_equal(r.vertices[c], V[c]), name
        loop = boundary_loops(F, len(V))[0]
        seg = np.array([[loop[i], loop[(i + 1) % len(loop)]] for i in range(len(loop))])
        d = segment_distance(r.vertices[loop], V[seg[:, 0]], V[seg[:, 1]]).min(1)
        assert d.max() <= 2 * r.stats["tolerance"], (name, d.max())
        assert np.abs(r.vertices - V).max() > 0


def test_warning_no_vertex_moved_is_true():
    # here clustering alone reaches the tolerance with 11 classes and merging from there finds
    # none fewer: the answer is the clustering on the undisturbed surface, the warning says that no
    # vertex moved, and none did (where merging does remove a class, the warning says so instead)
    V, F = examples.paraboloid_dome(6)
    r = equiclass.discretize(V, F, tolerance=0.1, max_deviation_abs=1e-3, time_limit=20)
    check_result(V, F, r, tol_pct=0.1, dev_limit=1e-3)
    said = [w for w in r.warnings if "no vertex was moved" in w]
    assert said, r.warnings
    assert np.array_equal(r.vertices, V), np.abs(r.vertices - V).max()
    assert f"with {r.stats['classes']} classes" in said[0]       # the clustering's classes


def test_several_parts_processed_together():
    V1, F1 = examples.paraboloid_dome(5)
    V = np.concatenate([V1, V1 @ np.diag([1.0, -1.0, 1.0]) + [20.0, 0, 0]])   # a mirrored twin
    F = np.concatenate([F1, F1[:, ::-1] + len(V1)])
    r = equiclass.discretize(V, F, tolerance=0.1, time_limit=20)
    check_result(V, F, r, tol_pct=0.1)
    assert r.converged
    assert any("2 connected parts" in w for w in r.warnings)
    # the twins share their classes: almost every panel is of a class used on both parts (the
    # paper's loop adds a class at one worst face, so the two parts may differ by a class)
    m1 = len(F1)
    shared = [c.id for c in r.classes
              if (r.labels[:m1] == c.id).any() and (r.labels[m1:] == c.id).any()]
    assert np.isin(r.labels, shared).mean() >= 0.95


# ---------------------------------------------------------------------------------------------
# determinism

def test_same_input_same_result_bit_identical():
    a, b = run("dome"), run("dome_again")
    assert a is not b
    assert np.array_equal(a.vertices, b.vertices)
    assert np.array_equal(a.labels, b.labels)
    assert np.array_equal(a.gaps, b.gaps)
    assert np.array_equal(a.panels, b.panels)
    assert [c.outline.tolist() for c in a.classes] == [c.outline.tolist() for c in b.classes]
    assert a.stats["iterations"] == b.stats["iterations"]


# ---------------------------------------------------------------------------------------------
# caps, progress and cancellation

def test_time_limit_respected_and_reported():
    # 512 faces, all different, at a tolerance only one class per face reaches, after about 230
    # iterations (1.3 s on a 2-core machine): out of reach in a quarter of a second, and the
    # brute-force check of the answer stays short (it took 14 s on 3,200 faces)
    V, F = examples.wavy_sheet(16, seed=3)
    t0 = time.perf_counter()
    r = equiclass.discretize(V, F, tolerance=1e-5, time_limit=0.25, max_classes=5000)
    took = time.perf_counter() - t0
    assert took < 0.25 * 2 + 3.0, took           # roughly: the limit plus certification
    assert r.stats["seconds"] < 3.0
    assert not r.converged and r.stats["converged"] is False
    assert any("time limit" in w for w in r.warnings), r.warnings
    assert any("tolerance not reached" in w for w in r.warnings)
    check_result(V, F, r, tol_pct=1e-5)


def test_too_tight_with_max_classes_returns_not_converged_with_a_warning():
    V, F = examples.wavy_sheet(12)
    t0 = time.perf_counter()
    r = equiclass.discretize(V, F, tolerance=1e-5, max_classes=2, time_limit=3.0)
    assert time.perf_counter() - t0 < 3.0 * 2 + 3.0
    assert not r.converged
    assert r.stats["classes"] <= 2
    assert any("tolerance not reached" in w for w in r.warnings), r.warnings
    check_result(V, F, r, tol_pct=1e-5)


def test_progress_reports_iteration_classes_and_max_gap():
    V, F = examples.paraboloid_dome(8)
    calls = []
    r = equiclass.discretize(V, F, tolerance=0.1, time_limit=20, progress=calls.append)
    assert calls
    for c in calls:
        assert {"iteration", "classes", "max_gap"} <= set(c)
        assert isinstance(c["iteration"], int) and c["classes"] >= 1 and c["max_gap"] >= 0
    its = [c["iteration"] for c in calls]
    assert its[0] == 0 and its == sorted(its) and len(set(its)) == len(its)
    assert its[-1] == r.stats["iterations"]
    assert [[c["iteration"], c["classes"], c["max_gap"]] for c in calls] == r.stats["history"]


def test_broken_progress_callback_does_not_kill_the_run():
    V, F = examples.paraboloid_dome(6)
    def bad(info):
        if info["iteration"] >= 1:
            raise RuntimeError("boom")
    r = equiclass.discretize(V, F, tolerance=0.2, time_limit=20, progress=bad)
    assert r.stats["iterations"] >= 1


def test_cancel_from_the_progress_callback_raises_cancelled():
    V, F = examples.wavy_sheet(12)
    ev = threading.Event()
    seen = []

    def progress(info):
        seen.append(info["iteration"])
        if info["iteration"] >= 2:
            ev.set()
    t0 = time.perf_counter()
    with pytest.raises(Cancelled):
        equiclass.discretize(V, F, tolerance=1e-4, time_limit=8, progress=progress, cancel=ev)
    assert time.perf_counter() - t0 < 10
    assert max(seen) <= 3       # stopped at the next iteration


def test_cancel_by_callable_is_prompt():
    # cancelled before it starts: the run must stop at once, not after the clustering-alone
    # baseline (which may take 10% of the time limit, up to 20 s) has finished
    V, F = examples.wavy_sheet(24)                   # 1152 faces, all different
    t0 = time.perf_counter()
    with pytest.raises(Cancelled):
        equiclass.discretize(V, F, tolerance=1e-4, time_limit=30, cancel=lambda: True)
    assert time.perf_counter() - t0 < 1.0


# ---------------------------------------------------------------------------------------------
# deviation, units, custom panels

def test_max_deviation_enforced_when_converged():
    V, F = examples.wavy_sheet(12)
    r = run("wavy_dev")
    limit = 0.02 / 100 * bbox_diagonal(V)
    check_result(V, F, r, tol_pct=0.2, dev_limit=limit)
    assert r.stats["max_deviation_limit"] == pytest.approx(limit)
    assert r.converged, r.warnings
    assert r.stats["max_deviation"] <= limit * (1 + 1e-9)
    assert distance_to_mesh(r.vertices, V, F).max() <= limit * (1 + 1e-9)


def test_unreachable_max_deviation_is_not_converged():
    V, F = examples.paraboloid_dome(6)
    limit = 1e-6 / 100 * bbox_diagonal(V)
    r = equiclass.discretize(V, F, tolerance=0.1, max_deviation=1e-6, max_classes=3, time_limit=10)
    check_result(V, F, r, tol_pct=0.1, dev_limit=limit)
    assert not r.converged
    assert r.stats["classes"] <= 3
    assert any("not met" in w or "not reached" in w for w in r.warnings), r.warnings


def test_deviation_reported_when_not_limited():
    r = run("dome")
    assert r.stats["max_deviation_limit"] is None
    assert 0 < r.stats["max_deviation"] <= 3 * r.stats["tolerance"]


def test_tolerance_abs_in_model_units():
    V, F = dome()
    r = run("dome")
    eps = r.stats["tolerance"]
    a = equiclass.discretize(V, F, tolerance_abs=eps, time_limit=30)
    assert a.stats["tolerance"] == eps
    assert np.array_equal(a.vertices, r.vertices)   # the same length, the same run
    # tolerance_abs replaces tolerance
    b = equiclass.discretize(V, F, tolerance=5.0, tolerance_abs=eps, time_limit=30)
    assert b.stats["tolerance"] == eps and b.stats["classes"] == r.stats["classes"]


def test_scale_free_power_of_two_is_exact():
    V, F = dome()
    r = run("dome")
    s = 1024.0                                         # exact in binary: every rounding scales
    big = equiclass.discretize(V * s, F, tolerance_abs=r.stats["tolerance"] * s, time_limit=30)
    assert np.array_equal(big.vertices, r.vertices * s)
    assert np.array_equal(big.labels, r.labels)


@pytest.mark.parametrize("case", ["dome", "tensile", "wavy"])
def test_scale_free_x1000_same_class_count(case):
    if case == "dome":
        V, F = dome()
        tol = DOME_TOL
    elif case == "tensile":
        V, F = examples.tensile_grid(12)
        tol = 0.05
    else:
        V, F = examples.wavy_sheet(12)
        tol = 0.1
    eps = tol / 100 * bbox_diagonal(V)
    small = equiclass.discretize(V, F, tolerance_abs=eps, time_limit=8)
    big = equiclass.discretize(V * 1000, F, tolerance_abs=eps * 1000, time_limit=8)
    assert small.converged and big.converged
    # The weights are scale-free (the power-of-two test above is bit-exact), but a x1000 scale
    # changes the last bits of every number and the path of class additions is chaotic in them:
    # the counts may differ by one class, never more.
    assert abs(big.stats["classes"] - small.stats["classes"]) <= 1, \
        (case, small.stats["classes"], big.stats["classes"])


def test_max_custom_never_adds_classes_and_custom_classes_are_single():
    V, F = dome()
    plain, cust = run("dome"), run("dome_custom")
    assert cust.converged
    assert cust.stats["classes"] <= plain.stats["classes"]
    customs = [c for c in cust.classes if c.custom]
    assert len(customs) <= 10 and cust.stats["custom_panels"] == len(customs)
    assert all(c.count == 1 for c in customs)
    # one-off classes come after the repeatable ones; their faces are cut exactly (gap 0)
    kinds = [c.custom for c in cust.classes]
    assert kinds == sorted(kinds)
    faces = [int(np.nonzero(cust.labels == c.id)[0][0]) for c in customs]
    assert np.all(cust.gaps[faces] == 0)
    # a custom outline is its own face
    for c, f in zip(customs, faces):
        e = np.sort(np.linalg.norm(cust.vertices[F[f]][[1, 2, 0]] - cust.vertices[F[f]], axis=1))
        assert np.allclose(np.sort(c.edge_lengths), e, rtol=1e-9)


def test_result_json_round_trip():
    r = run("dome")
    js = r.to_json()
    assert set(DESIGN_STATS) <= set(js["stats"])
    back = equiclass.result_from_json(js)
    assert np.array_equal(back.vertices, r.vertices) and np.array_equal(back.labels, r.labels)
    assert [c.count for c in back.classes] == [c.count for c in r.classes]
