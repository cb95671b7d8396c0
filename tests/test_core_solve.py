"""The global solve: the bincount assembly is the sum of the energy's terms, and the LDL^T
(qdldl) and SuperLU back-ends solve the same system."""
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from equiclass.core import examples
from equiclass.core import solve as S


def _reference(G, terms):
    wf = np.repeat(terms.face_weight, 3)
    wc = terms.alpha * G.area_w * (terms.face_weight > 0)
    d = terms.alpha * terms.vertex_weight + terms.alpha * terms.anchor_weight
    d[terms.boundary] += terms.beta
    A = (G.G.T @ sp.diags(wf) @ G.G + G.Cavg.T @ sp.diags(wc) @ G.Cavg + sp.diags(d)).tocsr()
    free = terms.free
    return A[free][:, free], A[free][:, ~free]


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 12), pinned=st.integers(1, 10),
       custom=st.booleans())
def test_assembly_and_backends_solve_the_energy(seed, n, pinned, custom):
    rng = np.random.default_rng(seed)
    V, F = examples.wavy_sheet(n)
    nv, m = len(V), len(F)
    free = np.ones(nv, bool)
    free[rng.choice(nv, min(pinned, nv - 1), replace=False)] = False
    fw = rng.uniform(0.5, 8.0, m)
    if custom:
        fw[rng.random(m) < 0.2] = 0.0
    terms = S.SolveTerms(free=free, boundary=np.flatnonzero(free)[:3], alpha=0.3, beta=10.0,
                         vertex_weight=rng.uniform(1, 4, nv), face_weight=fw,
                         anchor_weight=rng.uniform(0, 1, nv), anchor=V)
    targets = V[F] + 0.01 * rng.normal(size=(m, 3, 3))
    tv, tc = V + 0.01, V[F].mean(1)
    tb = V[terms.boundary]
    out = []
    for backend in ("qdldl", "superlu"):
        G = S.GlobalSolver(nv, F, np.ones(m))
        if backend == "superlu":
            G.use_superlu = True
        X = G.solve(V.copy(), targets, terms, tv, tc, tb)
        Aff, Afc = _reference(G, terms)
        data = G._sdata.copy()
        B = sp.csc_matrix((data, G._ff_indices, G._ff_indptr), shape=Aff.shape)
        off = (B - Aff).tocsr()
        off.setdiag(0)
        assert abs(off).max() < 1e-12 if off.nnz else True
        assert abs(G._Afc - Afc).max() < 1e-12 if Afc.nnz else True
        # X solves the normal equations of the energy (up to the 1e-10 regularization)
        rhs = (G.G.T @ (np.repeat(fw, 3)[:, None] *
                        (np.roll(targets, -1, axis=1) - targets).reshape(-1, 3)))
        rhs += (terms.alpha * terms.vertex_weight)[:, None] * tv
        rhs += (terms.alpha * terms.anchor_weight)[:, None] * V
        rhs += G.Cavg.T @ ((terms.alpha * G.area_w * (fw > 0))[:, None] * tc)
        rhs[terms.boundary] += terms.beta * tb
        res = Aff @ X[free] + Afc @ X[~free] - rhs[free]
        assert np.abs(res).max() <= 1e-6 * max(1.0, np.abs(rhs).max())
        assert np.array_equal(X[~free], V[~free])
        out.append(X)
    np.testing.assert_allclose(out[0], out[1], rtol=1e-7, atol=1e-7)


def test_new_weights_refactor_on_the_same_pattern():
    if S._qdldl is None:
        pytest.skip("qdldl is not installed")
    V, F = examples.wavy_sheet(8)
    nv, m = len(V), len(F)
    G = S.GlobalSolver(nv, F, np.ones(m))
    free = np.ones(nv, bool)
    free[0] = False
    base = dict(free=free, boundary=np.zeros(0, np.int64), alpha=0.3, beta=10.0,
                anchor_weight=np.zeros(nv), anchor=V)
    T = V[F]
    for k in range(3):
        terms = S.SolveTerms(vertex_weight=np.full(nv, 1.0 + k), face_weight=np.full(m, 1.0 + k),
                             **base)
        G.solve(V.copy(), T, terms, V, V[F].mean(1), None)
    assert G.factorizations == 3 and isinstance(G._lu, S._LDL)
    ldl = G._lu
    G.solve(V.copy(), T, terms, V, V[F].mean(1), None)   # same weights: no refactorization
    assert G.factorizations == 3 and G._lu is ldl


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 10))
def test_one_solver_for_both_face_models(seed, n):
    """Triangles given as padded polygons (sides 3) solve to the same positions as triangles: the
    polygon half-edges, target edges and vertex means are the triangle ones."""
    rng = np.random.default_rng(seed)
    V, F = examples.wavy_sheet(n)
    nv, m = len(V), len(F)
    free = np.ones(nv, bool)
    free[rng.choice(nv, 2, replace=False)] = False
    terms = S.SolveTerms(free=free, boundary=np.flatnonzero(free)[:3], alpha=0.3, beta=10.0,
                         vertex_weight=rng.uniform(1, 4, nv), face_weight=rng.uniform(0.5, 8, m),
                         anchor_weight=rng.uniform(0, 1, nv), anchor=V)
    targets = V[F] + 0.01 * rng.normal(size=(m, 3, 3))
    tv, tc, tb = V + 0.01, V[F].mean(1), V[terms.boundary]
    Xt = S.GlobalSolver(nv, F, np.ones(m)).solve(V.copy(), targets, terms, tv, tc, tb)
    Fp = np.c_[F, -np.ones((m, 5), np.int64)]
    Tp = np.concatenate([targets, np.repeat(targets[:, :1], 5, axis=1)], axis=1)
    Xp = S.GlobalSolver(nv, Fp, np.ones(m), sides=np.full(m, 3)).solve(V.copy(), Tp, terms, tv,
                                                                       tc, tb)
    np.testing.assert_allclose(Xp, Xt, rtol=0, atol=1e-12 * np.abs(V).max())


def test_the_same_points_asked_again_are_answered_without_the_tree():
    """An exact query of the points the tree has just answered returns that answer (copies: a
    caller that writes into it changes no later answer); other points ask the tree."""
    V, F = examples.paraboloid_dome(6)
    proj = S.SurfaceProjector(V, F)
    calls = []
    tree = proj.tree

    class Counting:
        def squared_distance(self, *args):
            calls.append(1)
            return tree.squared_distance(*args)
    proj.tree = Counting()
    P = V + np.array([0.01, -0.02, 0.05])
    d2, C, n = proj.closest(P)
    C[:] = 0.0
    d2b, Cb, nb = proj.closest(P.copy())
    assert len(calls) == 1
    d2c, Cc, _ = S.SurfaceProjector(V, F).closest(P)
    assert np.array_equal(d2b, d2c) and np.array_equal(Cb, Cc) and np.array_equal(n, nb)
    proj.closest(P + 1e-9)
    assert len(calls) == 2


@pytest.mark.parametrize("polygons", [False, True])
def test_the_kept_set_up_is_that_of_the_mesh_asked(polygons):
    """A warm step finds the set-up (solver areas, deviation target, lower bound keys) of its mesh
    kept; another mesh of the same shape, or the same faces on moved vertices, gets its own."""
    from equiclass.core import polygon_examples
    from equiclass.core.faces import model_of
    from equiclass.core.mesh import validate_mesh

    def set_up(V, F):
        vm = validate_mesh(V, F, polygons=polygons)
        model = model_of(vm, False)
        V0 = vm.vertices
        return (model.dev_target(V0, 1e9, None), model.solver(V0).area_w,
                model.lower_bound(V0, 1e-3, 10_000))

    V, F = (polygon_examples.quad_grid(8, 8, "dome") if polygons else examples.paraboloid_dome(8))
    V2 = V.copy()
    V2[len(V) // 2] += 0.02 * np.ptp(V, axis=0)
    S.forget()
    fresh = set_up(V2, F)
    S.forget()
    first = set_up(V, F)
    again = set_up(V, F)                 # kept
    other = set_up(V2, F)                # the same faces, a vertex moved: its own
    for a, b in zip(first, again):
        assert np.array_equal(a, b)
    for a, b in zip(fresh, other):
        assert np.array_equal(a, b)
    assert not np.array_equal(first[0], other[0]) and not np.array_equal(first[1], other[1])
