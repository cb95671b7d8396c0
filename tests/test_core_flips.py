"""Edge flips (option ``flips``): the topology of a flip on random meshes, and the policy end to
end in Python (fewer classes or nothing, faces and flipped edges consistent, flips off unchanged).
Every check is recomputed here from the returned arrays."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import equiclass
from equiclass.core import examples
from equiclass.core import flips as FL
from equiclass.core.congruence import outline_coords
from equiclass.core.mesh import face_normals
from equiclass.core.pipeline import certify
from test_core_pipeline import distance_to_mesh

# ---------------------------------------------------------------------------------------------
# meshes

def lattice(n: int = 8, bend: float = 0.02):
    """An equilateral triangle lattice (rows offset by half an edge) on a gently bent sheet: one
    panel class, 2 n^2 faces."""
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)   # idx[j, i]
    j, i = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    V = np.stack([i + 0.5 * (j % 2), j * np.sqrt(3) / 2, np.zeros_like(i, float)], -1)
    V = V.reshape(-1, 3).astype(float)
    V[:, 2] = bend * (V[:, 0] - n / 2) ** 2
    F = []
    for jj in range(n):
        for ii in range(n):
            a, b, c, d = idx[jj, ii], idx[jj, ii + 1], idx[jj + 1, ii], idx[jj + 1, ii + 1]
            F += [[a, b, c], [b, d, c]] if jj % 2 == 0 else [[a, b, d], [a, d, c]]
    return V, np.asarray(F, np.int64)


def designer_lattice(n: int = 8, every: int = 3):
    """The lattice with every ``every``-th of its flippable interior edges flipped: the
    triangulation a designer might have drawn, with a second triangle shape."""
    V, F = lattice(n)
    q = FL.flippable(V, F, FL._pinned(V, F, equiclass.parse_options()))
    which = FL.independent(q, -np.arange(len(q)))[::every]
    F2, _ = FL.apply_flips(F, q, which)
    return V, F2, F


def random_sheet(n, amp, seed, closed):
    if closed:
        V, F = examples.torus(n_major=3 * n, n_minor=n + 3)
    else:
        V, F = examples.wavy_sheet(n, size=10.0, amp=amp, seed=seed)
    rng = np.random.default_rng(seed)
    V = V + rng.normal(scale=0.01 * amp, size=V.shape)
    return V, F


# ---------------------------------------------------------------------------------------------
# topology

def half_edges(F):
    return np.stack([F, np.roll(F, -1, 1)], 2).reshape(-1, 2)


def undirected(F):
    return {tuple(sorted(e)) for e in half_edges(F).tolist()}


def boundary_half_edges(F):
    he = [tuple(e) for e in half_edges(F).tolist()]
    und = {}
    for e in he:
        und[tuple(sorted(e))] = und.get(tuple(sorted(e)), 0) + 1
    return sorted(e for e in he if und[tuple(sorted(e))] == 1)


def check_manifold_oriented(F, n):
    he = [tuple(e) for e in half_edges(F).tolist()]
    assert len(he) == len(set(he)), "a directed edge is used twice: orientation broken"
    counts = {}
    for e in he:
        counts[tuple(sorted(e))] = counts.get(tuple(sorted(e)), 0) + 1
    assert max(counts.values()) <= 2, "an edge with more than two faces"
    assert all(len(set(f)) == 3 for f in F.tolist()), "a face with a repeated vertex"
    assert len({tuple(sorted(f)) for f in F.tolist()}) == len(F), "duplicate faces"
    return len(counts)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(3, 9), amp=st.floats(0.0, 2.0), seed=st.integers(0, 10**6),
       closed=st.booleans(), share=st.floats(0.0, 0.5), limit=st.floats(1.0, 20.0))
def test_a_flip_keeps_the_mesh_manifold_oriented_and_away_from_boundary_and_fixed(
        n, amp, seed, closed, share, limit):
    V, F = random_sheet(n, amp, seed, closed)
    rng = np.random.default_rng(seed + 1)
    fixed = np.flatnonzero(rng.random(len(V)) < share)
    opts = equiclass.parse_options(fixed=fixed.tolist())
    pinned = FL._pinned(V, F, opts)
    q = FL.flippable(V, F, pinned, max_dihedral=limit)
    which = FL.independent(q, rng.random(len(q)))
    F2, flipped = FL.apply_flips(F, q, which)
    e_before = check_manifold_oriented(F, len(V))
    e_after = check_manifold_oriented(F2, len(V))
    assert e_after == e_before and len(F2) == len(F)       # same Euler characteristic
    assert boundary_half_edges(F2) == boundary_half_edges(F)
    bnd = {v for e in boundary_half_edges(F) for v in e}
    before, after = undirected(F), undirected(F2)
    for (a, b), (c, d) in flipped.tolist():
        assert tuple(sorted((a, b))) in before and tuple(sorted((a, b))) not in after
        assert tuple(sorted((c, d))) not in before and tuple(sorted((c, d))) in after
        assert not {a, b, c, d} & bnd, "a flip touched a boundary vertex"
        assert not {a, b, c, d} & set(fixed.tolist()), "a flip touched a fixed vertex"
    # the dihedral limit: across the removed edge, across the added one, old to new normals
    n0, n1 = face_normals(V, F), face_normals(V, F2)
    for (f, g) in q.face[which]:
        for u, w in ((n0[f], n0[g]), (n1[f], n1[g]), (n0[f], n1[f]), (n0[g], n1[g]),
                     (n0[f], n1[g]), (n0[g], n1[f])):
            assert np.degrees(np.arccos(np.clip(u @ w, -1, 1))) <= limit + 1e-9
    assert np.array_equal(FL.replay_flips(F, flipped), F2)
    # the faces each flip rewrote, found again from the faces and the added edges alone
    assert np.array_equal(FL.flip_pairs(F, F2, flipped), np.sort(q.face[which], axis=1))


def test_boundary_edges_and_valence_three_vertices_never_flip():
    V, F = examples.paraboloid_dome(6)
    q = FL.flippable(V, F, np.zeros(len(V), bool), max_dihedral=90.0)
    bnd = set(map(tuple, np.sort(np.asarray(boundary_half_edges(F)), 1).tolist()))
    assert len(q) and not {tuple(sorted(e)) for e in q.abcd[:, :2].tolist()} & bnd
    # a vertex of valence 3 (a tetrahedron's corner) loses no edge: that would duplicate one
    V3 = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    F3 = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    assert len(FL.flippable(V3, F3, np.zeros(4, bool), max_dihedral=180.0)) == 0


def test_non_manifold_edges_are_never_flipped():
    # three faces on edge (0, 1)
    V = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1]], float)
    F = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    assert len(FL.flippable(V, F, np.zeros(5, bool), max_dihedral=180.0)) == 0


def test_the_thickness_is_the_distance_between_the_diagonals():
    V, F = examples.wavy_sheet(5, size=10.0, amp=2.0, seed=3)
    q = FL.flippable(V, F, np.zeros(len(V), bool), max_dihedral=30.0)
    assert len(q) > 5
    t = np.linspace(0, 1, 401)
    for (a, b, c, d), h in zip(q.abcd[:6], q.thickness[:6]):
        P = V[a] + t[:, None] * (V[b] - V[a])
        Q = V[c] + t[:, None] * (V[d] - V[c])
        brute = np.linalg.norm(P[:, None] - Q[None], axis=-1).min()
        assert h == pytest.approx(brute, rel=1e-3, abs=1e-9)


# ---------------------------------------------------------------------------------------------
# the policy, end to end

def gaps_from_arrays(r):
    """The certified gap of every face, recomputed from the result's vertices, faces and
    class outlines."""
    rep = [c for c in r.classes if not c.custom]
    b = outline_coords(np.asarray([c.outline for c in rep], float))
    custom = np.array([r.classes[int(lab)].custom for lab in r.labels], bool)
    return certify(np.asarray(r.vertices), np.asarray(r.faces), b, custom, r.stats["oriented"])[2]


@pytest.fixture(scope="module")
def flipped_run():
    V, F, F_lattice = designer_lattice()
    off = equiclass.discretize(V, F, tolerance=0.5)
    on = equiclass.discretize(V, F, tolerance=0.5, flips=True)
    return V, F, F_lattice, off, on


def test_flips_pay_on_a_designer_triangulation_of_one_shape(flipped_run):
    V, F, F_lattice, off, on = flipped_run
    assert on.stats["classes"] < off.stats["classes"] and on.converged
    assert on.stats["flips"] == len(on.flipped) > 0
    # the regular triangulation comes back: one class, the lattice's own faces
    assert on.stats["classes"] == 1
    assert {tuple(sorted(f)) for f in on.faces.tolist()} == \
        {tuple(sorted(f)) for f in F_lattice.tolist()}


def test_a_flipped_result_is_consistent_and_certified_against_the_original(flipped_run):
    V, F, _, off, on = flipped_run
    assert np.array_equal(FL.replay_flips(F, on.flipped), on.faces)
    check_manifold_oriented(on.faces, len(V))
    assert boundary_half_edges(on.faces) == boundary_half_edges(F)
    assert len(on.labels) == len(on.faces) and len(on.panels) == len(on.faces)
    gaps = gaps_from_arrays(on)
    assert gaps.max() <= on.stats["tolerance"] * (1 + 1e-9)
    np.testing.assert_allclose(gaps, on.gaps, atol=1e-12)
    # deviation: distance of every vertex from the input surface (its faces, not the flipped)
    dev = distance_to_mesh(np.asarray(on.vertices), V, F)
    np.testing.assert_allclose(on.deviation, dev, atol=1e-9)
    assert on.stats["max_deviation"] == pytest.approx(dev.max(), abs=1e-9)
    js = equiclass.result_to_json(on)
    assert js["stats"]["flips"] == len(js["flipped"])
    assert all(len(p) == 2 and len(p[0]) == 2 for p in js["flipped"])
    back = equiclass.result_from_json(js)
    assert np.array_equal(back.flipped, on.flipped) and np.array_equal(back.faces, on.faces)


def test_flips_off_is_todays_behaviour_bit_for_bit():
    V, F, _ = designer_lattice()
    a = equiclass.discretize(V, F, tolerance=0.5)
    b = equiclass.discretize(V, F, tolerance=0.5, flips=False)
    for name in ("vertices", "faces", "labels", "panels", "gaps", "deviation", "mirrored"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(a.faces, np.asarray(F))
    assert a.flipped is None and "flips" not in a.stats
    assert "flipped" not in equiclass.result_to_json(a)


def test_no_flip_is_kept_when_none_pays():
    """A geodesic sphere has no flippable edge that beats its exact classes: the result is the
    run without flips, bit for bit, with stats.flips 0."""
    V, F = examples.geodesic_sphere(3)
    a = equiclass.discretize(V, F, tolerance=0.05)
    b = equiclass.discretize(V, F, tolerance=0.05, flips=True)
    assert b.stats["flips"] == 0 and len(b.flipped) == 0
    for name in ("vertices", "faces", "labels", "panels", "gaps"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_flips_are_deterministic(flipped_run):
    V, F, _, _, on = flipped_run
    again = equiclass.discretize(V, F, tolerance=0.5, flips=True)
    assert np.array_equal(again.flipped, on.flipped)
    assert np.array_equal(again.vertices, on.vertices) and np.array_equal(again.faces, on.faces)


def test_a_warm_start_from_a_flipped_result_keeps_its_faces(flipped_run):
    V, F, _, _, on = flipped_run
    w = equiclass.discretize(V, F, tolerance=0.6, flips=True, initial=on)
    assert np.array_equal(w.faces, on.faces) and np.array_equal(w.flipped, on.flipped)
    assert w.stats["flips"] == on.stats["flips"] and w.converged
    assert not any("not of this mesh" in x for x in w.warnings)
    # from its JSON too (a REST or Hops warm start)
    w2 = equiclass.discretize(V, F, tolerance=0.6, flips=True,
                              initial=equiclass.result_from_json(equiclass.result_to_json(on)))
    assert np.array_equal(w2.faces, on.faces)
    # with flips off the triangulation is the designer's again: solved from the start
    w3 = equiclass.discretize(V, F, tolerance=0.6, initial=on)
    assert np.array_equal(w3.faces, F) and w3.flipped is None


def test_toggling_flips_off_after_a_flipped_result_is_the_run_without_flips(flipped_run):
    """The Flips toggle turned off: the server warm-starts from its latest result of the mesh,
    the flipped one.  The answer is the run without flips from the start, bit for bit, and no
    warning says the previous result is not of this mesh (it is, flipped)."""
    V, F, _, _, on = flipped_run
    assert on.stats["flips"] > 0
    cold = equiclass.discretize(V, F, tolerance=0.6)
    for initial in (on, equiclass.result_from_json(equiclass.result_to_json(on))):
        w = equiclass.discretize(V, F, tolerance=0.6, initial=initial)
        assert not any("initial" in x for x in w.warnings), w.warnings
        assert w.warnings == cold.warnings
        for name in ("vertices", "faces", "labels", "panels", "gaps", "deviation"):
            assert np.array_equal(getattr(w, name), getattr(cold, name)), name
    # a flipped result of another mesh still says so
    other = examples.paraboloid_dome(4)
    w = equiclass.discretize(*other, tolerance=0.6, initial=on)
    assert any("not of this mesh" in x for x in w.warnings)


def test_toggling_flips_on_after_a_result_without_flips_tries_the_flips(flipped_run):
    """The Flips toggle turned on: a warm start from the run without flips would answer a step
    and try no flip; it is the run with flips from the start, bit for bit."""
    V, F, _, off, on = flipped_run
    w = equiclass.discretize(V, F, tolerance=0.5, flips=True, initial=off)
    assert w.stats["flips"] == on.stats["flips"] > 0
    for name in ("vertices", "faces", "labels", "flipped"):
        assert np.array_equal(getattr(w, name), getattr(on, name)), name
    # a step of a run with flips (none paid) stays a step: no flip is tried on it
    V2, F2 = examples.geodesic_sphere(3)
    none = equiclass.discretize(V2, F2, tolerance=0.05, flips=True)
    step = equiclass.discretize(V2, F2, tolerance=0.06, flips=True, initial=none)
    assert step.stats["flips"] == 0 and "flips_tried" not in step.stats


@pytest.mark.parametrize("tolerance,pays", [(0.2, False), (0.1, True)])
def test_the_candidates_stay_within_their_share_of_the_first_runs_iterations(tolerance, pays,
                                                                           monkeypatch):
    """What bounds the time of a run with flips: the solves on flipped faces together take at
    most CANDIDATE_ITERATIONS of the run without flips' iterations (the progress reports count
    on from the first run's), whether a flip set pays or not."""
    monkeypatch.setattr(FL, "TIME_SHARE", 1e6)   # the iterations decide, not the clock
    V, F = examples.paraboloid_dome(12)
    off = equiclass.discretize(V, F, tolerance=tolerance)
    seen = []
    on = equiclass.discretize(V, F, tolerance=tolerance, flips=True, progress=seen.append)
    base = off.stats["iterations"]
    flipped = [p for p in seen if str(p.get("pass", "")).startswith("flips")]
    assert flipped, "no candidate ran"
    assert base <= min(p["iteration"] for p in flipped)
    assert max(p["iteration"] for p in flipped) <= base + max(FL.CANDIDATE_ITERATIONS * base,
                                                              FL.CANDIDATE_MIN_ITERATIONS)
    assert (on.stats["flips"] > 0) == pays
    if pays:
        assert on.stats["classes"] < off.stats["classes"] == on.stats["classes_without_flips"]
    else:   # none paid: the run without flips, bit for bit
        assert on.stats["flips_tried"] > 0
        for name in ("vertices", "faces", "labels", "gaps"):
            assert np.array_equal(getattr(on, name), getattr(off, name)), name


def fitting_by_exact_gaps(V, F, q, base, share):
    """fitting_flips' rule with the exact gap of every old and new face."""
    from equiclass.core.assign import ClassIndex
    from equiclass.core.congruence import face_frames
    rep = [c for c in base.classes if not c.custom]
    index = ClassIndex(outline_coords(np.asarray([c.outline for c in rep], float)),
                       bool(base.stats["oriented"]))

    def gap(tri):
        return index.smallest_gap(face_frames(V[tri])[3])[1]
    f1, g1 = FL.new_faces(q.abcd)
    new = np.maximum(gap(f1), gap(g1))
    old = np.maximum(gap(F[q.face[:, 0]]), gap(F[q.face[:, 1]]))
    good = np.nonzero(new < share * old)[0]
    gain = (old[good] - new[good]) / np.maximum(old[good], 1e-300)
    return good[FL.independent(q.subset(good), gain)] if len(good) else good


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(4, 8), amp=st.floats(0.2, 1.5), seed=st.integers(0, 10**6),
       share=st.sampled_from([0.5, 0.7, 0.9, 1.0]), oriented=st.booleans())
def test_fitting_flips_are_those_of_the_exact_gaps(n, amp, seed, share, oriented):
    """The lower bound that spares most exact gaps never changes which flips fit."""
    V, F = random_sheet(n, amp, seed, closed=False)
    base = equiclass.discretize(V, F, tolerance=0.5, max_iterations=30, oriented=oriented)
    q = FL.flippable(V, F, FL._pinned(V, F, equiclass.parse_options()), max_dihedral=20.0)
    assert np.array_equal(FL.fitting_flips(V, F, q, base, share),
                          fitting_by_exact_gaps(V, F, q, base, share))


def test_fixed_vertices_keep_their_edges():
    V, F, _ = designer_lattice()
    everything = list(range(len(V)))
    r = equiclass.discretize(V, F, tolerance=0.5, flips=True, fixed=everything)
    assert r.stats["flips"] == 0 and np.array_equal(r.faces, F)


def test_flips_with_polygons_is_refused_with_a_sentence():
    with pytest.raises(equiclass.OptionsError, match="flips applies to triangle meshes"):
        equiclass.parse_options(flips=True, polygons=True)
