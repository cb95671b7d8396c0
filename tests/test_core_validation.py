"""The door every mesh passes: each bad mesh gets its documented error or its stated repair, and
bad options get an OptionsError that names the problem."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import equiclass
from equiclass import MeshError, OptionsError, parse_options, validate_mesh
from equiclass.core import examples


def square_grid(n=3, size=1.0):
    """A flat n x n grid of (n+1)^2 vertices, 2 n^2 triangles, consistently wound (normal +z)."""
    s = np.linspace(0, size, n + 1)
    x, y = np.meshgrid(s, s, indexing="ij")
    V = np.stack([x, y, np.zeros_like(x)], -1).reshape(-1, 3)
    return V, examples.grid_faces(n, n)


def quad_grid(n=3):
    s = np.linspace(0, 1, n + 1)
    x, y = np.meshgrid(s, s, indexing="ij")
    V = np.stack([x, y, 0.1 * x * y], -1).reshape(-1, 3)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    Q = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
    return V, Q


def moebius(n=12, R=2.0, w=0.4):
    t = 2 * np.pi * np.arange(n) / n
    radial = np.stack([np.cos(t), np.sin(t), 0 * t], 1)
    axis = np.stack([np.cos(t / 2) * np.cos(t), np.cos(t / 2) * np.sin(t), np.sin(t / 2)], 1)
    top, bot = R * radial + w * axis, R * radial - w * axis
    V = np.concatenate([top, bot])
    T, B = np.arange(n), np.arange(n) + n
    F = []
    for i in range(n):
        if i < n - 1:
            t0, b0, t1, b1 = T[i], B[i], T[i + 1], B[i + 1]
        else:  # the half twist: the top edge comes back as the bottom edge
            t0, b0, t1, b1 = T[i], B[i], B[0], T[0]
        F += [[t0, b0, b1], [t0, b1, t1]]
    return V, np.array(F)


def directed_edges(F):
    return np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])


def consistently_wound(F) -> bool:
    """Every directed edge at most once (interior edges then run both ways)."""
    e = directed_edges(F)
    return len(np.unique(e, axis=0)) == len(e)


def refused(V, F, problem, **kw) -> MeshError:
    with pytest.raises(MeshError) as ei:
        validate_mesh(V, F, **kw)
    assert ei.value.problem == problem, (ei.value.problem, str(ei.value))
    return ei.value


# ---------------------------------------------------------------------------------------------
# refused

@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_or_inf_coordinates(bad):
    V, F = square_grid()
    V[5, 1] = bad
    e = refused(V, F, "nan")
    assert e.kind == "vertex" and e.indices == [5]
    assert "NaN" in str(e) and "5" in str(e)
    js = e.to_json()
    assert js["problem"] == "nan" and js["indices"] == [5]


@pytest.mark.parametrize("polygons", [False, True])
@pytest.mark.parametrize("far", [1.0000001e15, -3e200, 1.7e308])
def test_coordinates_too_far_out_are_refused_before_they_overflow(far, polygons):
    """Finite but huge coordinates would overflow squared lengths and areas (the answer was a
    refusal for another reason, with numpy's overflow warnings on the way)."""
    V, F = square_grid()
    V[7, 2] = far
    with np.errstate(over="raise"):
        e = refused(V, F, "far", polygons=polygons)
    assert e.kind == "vertex" and e.indices == [7] and "1e+15" in str(e)
    V[7, 2] = 1e15                   # the largest accepted
    W = np.array(V)
    W[:, :2] *= 1e14                 # a mesh that large, not degenerate
    validate_mesh(W, F, polygons=polygons)


@pytest.mark.parametrize("index", [16, 99, -1])
def test_out_of_range_index(index):
    V, F = square_grid()          # 16 vertices
    F = F.copy()
    F[7, 2] = index
    e = refused(V, F, "index")
    assert e.kind == "face" and e.indices == [7]
    assert "0..15" in str(e) and "7" in str(e)


def test_non_integer_index():
    V, F = square_grid()
    F = F.astype(float)
    F[3, 0] = 1.5
    e = refused(V, F, "index")
    assert 3 in e.indices


def test_zero_area_face():
    V, F = square_grid()
    V = np.concatenate([V, [[5.0, 5, 0], [6, 6, 0], [7, 7, 0]]])   # three collinear points
    F = np.concatenate([F, [[16, 17, 18]]])
    e = refused(V, F, "zero_area")
    assert e.indices == [len(F) - 1]
    assert "zero area" in str(e) and str(len(F) - 1) in str(e)


def test_repeated_vertex_in_a_face():
    V, F = square_grid()
    F = F.copy()
    F[4] = [3, 7, 3]
    e = refused(V, F, "zero_area")
    assert e.indices == [4]
    assert "same vertex twice" in str(e)


def test_non_manifold_edge():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1]])
    F = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])    # edge (0,1) used by three faces
    e = refused(V, F, "non_manifold")
    assert e.kind == "edge" and e.indices == [[0, 1]]
    assert "[0, 1]" in str(e)
    for f in "012":
        assert f in str(e).split("faces")[-1]


def test_non_orientable_moebius_strip():
    V, F = moebius()
    e = refused(V, F, "non_orientable")
    assert e.kind == "face" and len(e.indices) > 0
    assert all(0 <= i < len(F) for i in e.indices)
    assert "orientable" in str(e)


@pytest.mark.parametrize("faces", [[], np.zeros((0, 3), np.int64)])
def test_empty_mesh(faces):
    V, _ = square_grid()
    refused(V, faces, "empty")


def test_no_vertices():
    refused(np.zeros((0, 3)), [[0, 1, 2]], "empty")


@pytest.mark.parametrize("V", [np.zeros((4, 2)), np.zeros(12), "abc"])
def test_bad_vertex_shape(V):
    refused(V, [[0, 1, 2]], "shape")


def test_face_with_fewer_than_three_corners():
    V, _ = square_grid()
    refused(V, [[0, 1, 2], [0, 1]], "shape")


def test_too_large():
    V, F = square_grid(3)
    e = refused(V, F, "too_large", max_faces=10)
    assert "18" in str(e) and "10" in str(e)
    assert len(validate_mesh(V, F, max_faces=18).faces) == 18


def test_quads_refused_on_request():
    V, Q = quad_grid()
    e = refused(V, Q, "non_triangle", quads="refuse")
    assert e.indices == list(range(len(Q)))
    with pytest.raises(ValueError):
        validate_mesh(V, Q, quads="maybe")


# ---------------------------------------------------------------------------------------------
# repaired, with a warning

def test_quads_split_with_a_warning():
    V, Q = quad_grid(3)
    vm = validate_mesh(V, Q)
    assert vm.faces.shape == (2 * len(Q), 3)
    assert any("quad" in w for w in vm.warnings)
    assert np.array_equal(np.bincount(vm.face_source), np.full(len(Q), 2))
    assert consistently_wound(vm.faces)
    # each quad's two triangles use exactly its four corners and share its shorter diagonal
    for qi, quad in enumerate(Q):
        tri = vm.faces[vm.face_source == qi]
        assert set(tri.reshape(-1)) == set(quad)
        shared = set(tri[0]) & set(tri[1])
        d_ac = np.linalg.norm(V[quad[0]] - V[quad[2]])
        d_bd = np.linalg.norm(V[quad[1]] - V[quad[3]])
        assert shared == ({quad[0], quad[2]} if d_ac <= d_bd else {quad[1], quad[3]})


def test_polygons_fan_triangulated_and_mixed_lists():
    V = np.array([[np.cos(t), np.sin(t), 0.0] for t in np.linspace(0, 2 * np.pi, 6)[:-1]]
                 + [[0.0, 0.0, 1.0]])
    vm = validate_mesh(V, [[0, 1, 2, 3, 4]])
    assert len(vm.faces) == 3 and any("polygon" in w for w in vm.warnings)
    vm2 = validate_mesh(V, [[0, 1, 5], [1, 2, 3, 4]])   # ragged list: a triangle and a quad
    assert len(vm2.faces) == 3
    assert np.array_equal(vm2.face_source, [0, 1, 1])


def test_rhino_style_triangles_and_padding_accepted():
    V, F = square_grid(2)
    padded = np.c_[F, F[:, 2]]                  # rhino3dm: (a, b, c, c)
    vm = validate_mesh(V, padded)
    assert np.array_equal(vm.faces, F) and not any("quad" in w for w in vm.warnings)
    minus = np.c_[F, -np.ones(len(F), np.int64)]
    assert np.array_equal(validate_mesh(V, minus).faces, F)


def test_duplicate_faces_removed_with_a_warning():
    V, F = square_grid(3)
    Fd = np.concatenate([F, F[[2, 5]], F[[7]][:, ::-1][:, [2, 0, 1]]])  # also one re-ordered copy
    vm = validate_mesh(V, Fd)
    assert len(vm.faces) == len(F)
    assert np.array_equal(vm.faces, F)
    w = [w for w in vm.warnings if "duplicate" in w]
    assert w and "3 duplicate" in w[0]


def test_inconsistent_winding_repaired():
    V, F = square_grid(4)
    bad = np.array([1, 4, 9, 10, 11, 20])
    Fb = F.copy()
    Fb[bad] = Fb[bad][:, ::-1]
    assert not consistently_wound(Fb)
    vm = validate_mesh(V, Fb)
    assert consistently_wound(vm.faces)
    # the majority winding is kept: the flipped faces are exactly the ones reversed on input
    assert np.array_equal(np.nonzero(vm.flipped)[0], bad)
    assert np.array_equal(vm.faces, F)
    assert any("reversed the winding of 6 faces" in w for w in vm.warnings)


def test_inconsistent_winding_on_a_closed_surface():
    V, F = examples.geodesic_sphere(2)
    Fb = F.copy()
    Fb[::3] = Fb[::3][:, ::-1]
    vm = validate_mesh(V, Fb)
    assert consistently_wound(vm.faces)
    assert vm.faces.shape == F.shape
    # every face keeps its vertex set
    assert np.array_equal(np.sort(vm.faces, 1), np.sort(F, 1))


def test_several_parts_warned():
    V1, F1 = square_grid(2)
    V2, F2 = square_grid(2)
    V = np.concatenate([V1, V2 + [5.0, 0, 0]])
    F = np.concatenate([F1, F2 + len(V1)])
    vm = validate_mesh(V, F)
    assert vm.n_parts == 2
    assert any("2 connected parts" in w for w in vm.warnings)
    assert np.array_equal(vm.faces, F)


def test_unreferenced_vertices_kept_and_never_moved():
    V, F = square_grid(3)
    V = np.concatenate([V, [[9.0, 9.0, 9.0]]])
    vm = validate_mesh(V, F)
    assert len(vm.vertices) == len(V)
    assert any("used by no face" in w and "16" in w for w in vm.warnings)
    r = equiclass.discretize(V, F, tolerance=1.0, time_limit=10)
    assert np.array_equal(r.vertices[16], V[16])


def test_clean_mesh_passes_without_warnings():
    V, F = examples.paraboloid_dome(4)
    vm = validate_mesh(V, F)
    assert vm.warnings == [] and vm.n_parts == 1
    assert np.array_equal(vm.faces, F) and vm.faces.dtype == np.int64
    assert not vm.flipped.any()


@settings(max_examples=30, deadline=None)
@given(st.lists(st.booleans(), min_size=32, max_size=32), st.lists(st.integers(0, 31), max_size=4),
       st.booleans())
def test_both_face_models_repair_a_triangle_mesh_alike(flips, dups, two_parts):
    """One validator: the same triangles through ``polygons=True`` get the same duplicates
    removed, the same faces re-wound and the same warnings as through the triangle door."""
    V, F = square_grid(4)
    Fb = F.copy()
    Fb[np.asarray(flips)] = Fb[np.asarray(flips)][:, ::-1]
    Fb = np.concatenate([Fb, Fb[dups]])
    if two_parts:
        Fb = np.concatenate([Fb, Fb + len(V)])
        V = np.concatenate([V, V + [5.0, 0, 0]])
    vm = validate_mesh(V, Fb)
    vp = validate_mesh(V, Fb, polygons=True)
    assert vp.face_model == "polygons" and vm.face_model == "triangles"
    assert np.array_equal(vp.sides, np.full(len(vm.faces), 3))
    assert np.array_equal(vp.faces[:, :3], vm.faces) and (vp.faces[:, 3:] == -1).all()
    assert np.array_equal(vp.flipped, vm.flipped) and np.array_equal(vp.face_source, vm.face_source)
    assert vp.warnings == vm.warnings and vp.n_parts == vm.n_parts
    assert consistently_wound(vm.faces)


def test_polygon_winding_repaired_by_reversing_each_face_in_place():
    V, Q = quad_grid(3)
    Qb = Q.copy()
    Qb[[1, 5]] = Qb[[1, 5]][:, ::-1]
    vp = validate_mesh(V, Qb, polygons=True)
    assert np.array_equal(np.nonzero(vp.flipped)[0], [1, 5])
    # reversed faces start at their last vertex: the same cycle as the input's, other way round
    for f in (1, 5):
        assert vp.faces[f, :4].tolist() == Qb[f, ::-1].tolist()
    assert any("reversed the winding of 2 faces" in w for w in vp.warnings)


# ---------------------------------------------------------------------------------------------
# the engine uses the same door

def test_discretize_refuses_bad_meshes_with_the_same_errors():
    V, F = square_grid()
    Vn = V.copy()
    Vn[2, 0] = np.nan
    with pytest.raises(MeshError) as ei:
        equiclass.discretize(Vn, F)
    assert ei.value.problem == "nan"
    with pytest.raises(MeshError) as ei:
        equiclass.discretize(*moebius())
    assert ei.value.problem == "non_orientable"
    Vq, Q = quad_grid()
    with pytest.raises(MeshError) as ei:
        equiclass.discretize(Vq, Q, quads="refuse")
    assert ei.value.problem == "non_triangle"


def test_discretize_repairs_and_reports_warnings():
    V, Q = quad_grid(3)
    r = equiclass.discretize(V, Q, tolerance=1.0, time_limit=10)
    assert r.faces.shape == (2 * len(Q), 3)
    assert any("quad" in w for w in r.warnings)
    V, F = square_grid(4)
    Fb = F.copy()
    Fb[[0, 3]] = Fb[[0, 3]][:, ::-1]
    r = equiclass.discretize(V, Fb, tolerance=1.0, time_limit=10)
    assert consistently_wound(r.faces)
    assert np.array_equal(r.faces, F)
    assert any("reversed the winding" in w for w in r.warnings)


# ---------------------------------------------------------------------------------------------
# options

def options_error(**kw) -> OptionsError:
    with pytest.raises(OptionsError) as ei:
        parse_options(**kw)
    return ei.value


@pytest.mark.parametrize("value", [-0.1, 0, 0.0, "-1"])
def test_negative_or_zero_tolerance(value):
    e = options_error(tolerance=value)
    assert "tolerance must be > 0" in str(e)


def test_classes_above_max_classes():
    e = options_error(classes=5, max_classes=3)
    assert "classes (5) must be <= max_classes (3)" in str(e)


def test_unknown_option_named():
    e = options_error(tolerence=0.1)
    assert "unknown option 'tolerence'" in str(e) and "tolerance" in str(e)


def test_every_problem_listed_at_once():
    e = options_error(tolerance=-1, max_classes=0, colour="red")
    assert len(e.problems) == 3
    assert any("tolerance" in p for p in e.problems)
    assert any("max_classes" in p for p in e.problems)
    assert any("colour" in p for p in e.problems)


@pytest.mark.parametrize("kw,phrase", [
    ({"tolerance": "abc"}, "tolerance must be a number"),
    ({"tolerance": float("nan")}, "tolerance must be finite"),
    ({"classes": 2.5}, "classes must be a whole number"),
    ({"oriented": "perhaps"}, "oriented must be true or false"),
    ({"time_limit": 0}, "time_limit must be > 0"),
    ({"tolerance_abs": -2}, "tolerance_abs must be > 0"),
    ({"max_deviation": 0}, "max_deviation must be > 0"),
    ({"fixed": [-1]}, "fixed vertex indices must be >= 0"),
    ({"fixed": [1, [0.0, 0.0, 0.0]]}, "not a mix"),
    ({"fixed": [[0.0, 1.0]]}, "3 finite numbers"),
    ({"tolerance": True}, "tolerance must be a number"),
])
def test_bad_option_values(kw, phrase):
    assert phrase in str(options_error(**kw))


def test_good_options_parsed():
    o = parse_options({"tolerance": "0.1", "oriented": "yes", "fixed": [3, 4.0]}, classes=2)
    assert o.tolerance == 0.1 and o.oriented is True and o.fixed == (3, 4) and o.classes == 2
    assert o.tolerance_length(200.0) == pytest.approx(0.2)
    assert parse_options(tolerance_abs=0.5).tolerance_length(1e6) == 0.5
    assert parse_options(max_deviation=1.0).deviation_length(50.0) == pytest.approx(0.5)
    assert parse_options().deviation_length(50.0) is None


def test_discretize_bad_options():
    V, F = square_grid()
    with pytest.raises(OptionsError, match="tolerance must be > 0"):
        equiclass.discretize(V, F, tolerance=-1)
    with pytest.raises(OptionsError, match="unknown option 'colour'"):
        equiclass.discretize(V, F, colour="red")
    with pytest.raises(OptionsError, match=r"classes \(4\) must be <= max_classes \(2\)"):
        equiclass.discretize(V, F, classes=4, max_classes=2)


def test_fixed_index_out_of_range():
    V, F = square_grid()   # 16 vertices
    with pytest.raises(OptionsError) as ei:
        equiclass.discretize(V, F, fixed=[3, 16, 40])
    msg = str(ei.value)
    assert "must be < 16" in msg and "16" in msg and "40" in msg


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 6), st.integers(3, 10))
def test_a_polygon_array_is_validated_as_its_list_of_lists(seed, m, k):
    """The vectorized path for integer arrays (trailing -1 or repeated indices as padding) gives
    the faces, sides and refusals of the per-face path of the same polygons as lists."""
    rng = np.random.default_rng(seed)
    arr = rng.integers(-2, 8, size=(m, k))
    V = rng.normal(size=(8, 3))

    def run(faces):
        try:
            r = validate_mesh(V, faces, polygons=True)
            return ("ok", r.faces.tolist(), r.sides.tolist(), r.warnings)
        except MeshError as e:
            return ("refused", str(e))
    assert run(arr) == run(arr.tolist())
