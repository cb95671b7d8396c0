"""Planar polygon panels through every door: CLI (OBJ and .3dm), REST, the real compute_rhino3d
client on a live server, Hops, and the fabrication files."""
from __future__ import annotations

import json

import ezdxf
import numpy as np
import pytest
import rhino3dm

from answer_checks import check_answer, check_rhino_answer, diagonal, planarity
from conftest import QUADS_MAX_CLASSES, QUADS_TOLERANCE
from equiclass import discretize
from equiclass.cli import EXIT_NOT_CONVERGED, EXIT_OK, main
from equiclass.core import polygon_examples as E
from equiclass.io import rhino as R
from equiclass.io.meshfile import read_mesh
from fab_checks import marks_by_corner_a

FAST = {"tolerance": 0.1, "max_classes": 8, "time_limit": 30}


def _quads(n=6):
    return E.quad_grid(n, n, "dome", angle=25, size=1000.0)


def _quads_tolerance(V):
    return QUADS_TOLERANCE / 100 * diagonal(V)


def _write_obj(path, V, F):
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in np.asarray(V).tolist()]
    lines += ["f " + " ".join(str(i + 1) for i in f) for f in F]
    path.write_text("\n".join(lines) + "\n")


def test_python_entry_point_dispatches_on_polygons():
    V, F = _quads()
    r = discretize(V, F, polygons=True, **FAST)
    assert r.sides is not None and r.polygons() == [list(f) for f in F]
    t = discretize(V, np.asarray(F), **FAST)          # without the option: today's behaviour
    assert t.sides is None and np.asarray(t.faces).shape == (2 * len(F), 3)


def test_cli_obj_keeps_quads(tmp_path):
    V, F = E.mixed_grid(5, 5, "wavy", size=1000.0)
    src = tmp_path / "roof.obj"
    _write_obj(src, V, F)
    out, js = tmp_path / "out.obj", tmp_path / "r.json"
    code = main(["discretize", str(src), "--polygons", "-o", str(out), "--json", str(js), "-q",
                 "--tolerance", "0.1", "--time-limit", "30"])
    assert code in (EXIT_OK, EXIT_NOT_CONVERGED)
    d = json.loads(js.read_text())
    assert d["faces"] == [list(f) for f in F]
    assert [len(p) for p in d["panels"]] == [len(f) for f in F]
    assert {c["sides"] for c in d["classes"]} == {3, 4}
    assert d["stats"]["converged"] == (code == EXIT_OK)
    V2, F2, _ = read_mesh(out)
    assert [[i for i in f if i >= 0] for f in F2.tolist()] == [list(f) for f in F]
    assert np.allclose(V2, d["vertices"])
    png = tmp_path / "p.png"
    assert main(["discretize", str(src), "--polygons", "--json", str(tmp_path / "r2.json"), "-q",
                 "--preview", str(png), "--tolerance", "0.5"]) in (EXIT_OK, EXIT_NOT_CONVERGED)
    assert png.stat().st_size > 1000
    # the same file without --polygons: split into triangles, as before
    js2 = tmp_path / "t.json"
    main(["discretize", str(src), "--json", str(js2), "-q", "--tolerance", "0.5"])
    assert all(len(f) == 3 for f in json.loads(js2.read_text())["faces"])


def test_3dm_round_trip_keeps_quads(tmp_path):
    V, F = _quads()
    model = rhino3dm.File3dm()
    model.Objects.AddMesh(R.polygons_to_mesh(V, F))
    src, out = tmp_path / "in.3dm", tmp_path / "out.3dm"
    model.Write(str(src), 7)
    code = main(["discretize", str(src), "--polygons", "-o", str(out), "-q", "--tolerance", "0.1"])
    assert code in (EXIT_OK, EXIT_NOT_CONVERGED)
    back = rhino3dm.File3dm.Read(str(out))
    meshes = [o for o in back.Objects if isinstance(o.Geometry, rhino3dm.Mesh)
              and o.Geometry.GetUserString("equiclass.classes")]
    assert len(meshes) == 1
    g = meshes[0].Geometry
    tuples = R.mesh_face_tuples(g)
    assert len(tuples) == len(F) and np.all(tuples[:, 2] != tuples[:, 3])    # all quads
    classes = json.loads(g.GetUserString("equiclass.classes"))
    assert all(c["sides"] == 4 and len(c["outline"]) == 4 for c in classes)
    vp = R.mesh_to_polygons(g)
    assert vp.polygons() == [list(f) for f in F]
    curves = [o.Geometry for o in back.Objects if isinstance(o.Geometry, rhino3dm.PolylineCurve)
              and o.Geometry.GetUserString("sides")]
    assert curves and all(c.IsClosed and c.PointCount == 5 for c in curves)


def test_rhino_mesh_with_ngons_round_trips():
    V, F = E.hex_mesh(2)
    g = rhino3dm.CommonObject.Decode(R.polygons_to_mesh(V, F).Encode())
    assert R.mesh_to_polygons(g).polygons() == [list(f) for f in F]


@pytest.fixture(scope="module")
def app():
    from equiclass.app import create_app
    a = create_app({"EQUICLASS_HOPS_TIME_BUDGET": 300.0})
    yield a
    a.extensions["equiclass"].shutdown()


def test_rest_polygons(app):
    V, F = E.mixed_grid(4, 4, "wavy", size=1000.0)
    c = app.test_client()
    r = c.post("/api/v1/discretize", json={"vertices": V.tolist(), "faces": F,
                                           "options": dict(FAST, polygons=True)})
    assert r.status_code == 200, r.get_json()
    d = r.get_json()
    assert d["faces"] == [list(f) for f in F] and "max_planarity" in d["stats"]
    bad = c.post("/api/v1/discretize", json={"vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]],
                                             "faces": [[0, 1, 2, 3]], "options": {"polygons": True}})
    assert bad.status_code == 422
    assert bad.get_json()["error"]["mesh"]["problem"] == "non_simple"
    assert bad.get_json()["error"]["mesh"]["indices"] == [0]


def test_rest_polygons_are_discretizes_answer_and_every_panel_holds(app, moving_quads,
                                                                     moving_quads_reference):
    """The quads the engine moves, through REST: discretize's vertices, each panel its class's shape
    (sides and diagonals) placed within the tolerance of its face, each face planar within it."""
    V, F = moving_quads
    ref = moving_quads_reference
    assert ref.converged and ref.stats["iterations"] > 0 and len(ref.classes) >= 2
    r = app.test_client().post("/api/v1/discretize", json={
        "vertices": V.tolist(), "faces": F,
        "options": {"tolerance": QUADS_TOLERANCE, "max_classes": QUADS_MAX_CLASSES, "polygons": True}})
    assert r.status_code == 200, r.get_json()
    d = r.get_json()
    assert d["faces"] == F
    check_answer(V, F, d["vertices"], d["labels"], [c["outline"] for c in d["classes"]],
                 tolerance=_quads_tolerance(V), reference=ref.vertices, panels=d["panels"],
                 gaps=d["gaps"], max_gap=d["stats"]["max_gap"],
                 counts=[c["count"] for c in d["classes"]], planar=True)
    X = np.asarray(d["vertices"])
    assert np.allclose(d["planarity"], [planarity(X[f]) for f in F], atol=1e-9 * diagonal(V))


def test_hops_polygons_input(app, moving_quads_reference):
    from hops_emulator import HopsEmulator, flask_transport
    V, F = _quads()
    h = HopsEmulator(flask_transport(app.test_client()), "http://localhost:8750/discretize")
    r = h.solve({"Mesh": R.polygons_to_mesh(V, F), "Tolerance": QUADS_TOLERANCE,
                 "MaxClasses": QUADS_MAX_CLASSES, "Polygons": True})
    assert r.status == 200, r.errors
    mesh = r.single("Mesh")
    t = R.mesh_face_tuples(mesh)
    assert len(t) == len(F) and np.all(t[:, 2] != t[:, 3])
    outlines = r.values("Outlines")
    assert outlines and all(c.IsClosed and c.PointCount == 5 for c in outlines)
    assert len(r.values("Labels")) == len(F) and sum(r.values("Counts")) == len(F)
    panels = r.single("Panels")
    assert len(panels.Faces) == len(F)
    check_rhino_answer(V, F, mesh, r.values("Labels"), outlines, panels,
                       tolerance=_quads_tolerance(V), reference=moving_quads_reference.vertices,
                       max_gap=r.single("MaxGap"), counts=r.values("Counts"), planar=True)


def test_compute_rhino3d_client_keeps_quads(app, moving_quads_reference, live_server):
    import compute_rhino3d.Util as cu
    s = live_server(app)                     # the module's app, closed with the server
    old = cu.url
    try:
        cu.url = s.url + "/"
        V, F = _quads()
        res = cu.ComputeFetch("equiclass/discretize", [R.polygons_to_mesh(V, F), dict(FAST, polygons=True)])
        assert "error" not in res, res
        out = cu.DecodeToCommonObject(res["mesh"])
        t = R.mesh_face_tuples(out)
        assert len(t) == len(F) and np.all(t[:, 2] != t[:, 3])
        assert len(res["labels"]) == len(F)
        check_rhino_answer(V, F, out, res["labels"], cu.DecodeToCommonObject(res["outlines"]),
                           cu.DecodeToCommonObject(res["panels"]), tolerance=_quads_tolerance(V),
                           reference=moving_quads_reference.vertices, max_gap=res["max_gap"],
                           counts=res["counts"], planar=True)
    finally:
        cu.url = old


def test_fabrication_files_for_polygons(tmp_path):
    from equiclass.fab import write_fabrication
    from equiclass.fab.polygons import nest_polygons, parts_overlap
    V, F = E.mixed_grid(5, 5, "wavy", size=3000.0)
    r = discretize(V, F, polygons=True, tolerance=0.1, time_limit=30)
    rep = write_fabrication(r, tmp_path / "fab", kerf=3, margin=20, spacing=5)
    assert (tmp_path / "fab" / "cutlist.csv").is_file() and rep["sheets"] >= 1
    cl = json.loads((tmp_path / "fab" / "cutlist.json").read_text())
    for row in cl["classes"]:
        assert len(row["edge_lengths"]) == len(row["angles"]) == row["sides"]
        assert abs(sum(row["angles"]) - 180 * (row["sides"] - 2)) < 1e-6
    assert cl["totals"]["quantity"] == len(F)
    assert any(p.suffix == ".dxf" for p in (tmp_path / "fab" / "sheets").iterdir())
    # the files as a fabricator reads them, against the result's own outlines: the cut list's
    # edges are the outline's sides, and every part the DXF sheets cut is a class outline moved
    dist = lambda P: np.linalg.norm(P[:, None] - P[None], axis=2)  # noqa: E731
    by_id = {c.id: np.asarray(c.outline, float) for c in r.classes}
    for row in cl["classes"]:
        o = by_id[row["id"]]
        assert np.allclose(row["edge_lengths"], np.linalg.norm(np.roll(o, -1, 0) - o, axis=1), rtol=1e-9)
    shapes = {}
    for o in by_id.values():
        shapes.setdefault(len(o), []).append(np.sort(dist(o).ravel()))
    cut = 0
    for f in sorted((tmp_path / "fab" / "sheets").glob("*.dxf")):
        msp = ezdxf.readfile(f).modelspace()
        parts = [np.array([q[:2] for q in pl.get_points()]) for pl in msp.query("LWPOLYLINE[layer=='CUT']")]
        for pts in parts:
            d = np.sort(dist(pts).ravel())
            assert any(np.allclose(d, s, atol=1e-6) for s in shapes[len(pts)]), f"{f.name}: a part no class has"
        # each part's "A" mark by its corner A (the polylines start at corner A)
        marks_by_corner_a(parts, [(t.dxf.insert.x, t.dxf.insert.y) for t in msp.query("TEXT")
                                  if t.dxf.text == "A"])
        cut += len(parts)
    assert cut == len(F)
    layout = nest_polygons(r, sheet=(3210, 6000), kerf=3, margin=20, spacing=5)
    assert len(layout.parts) == len(F) and not parts_overlap(layout)
    for p in layout.parts:
        assert p.outline.min() >= 20 - 1e-9
        assert p.outline[:, 0].max() <= 3210 - 20 + 1e-9 and p.outline[:, 1].max() <= 6000 - 20 + 1e-9
    assert 0 < layout.yield_ <= 1
    for p in layout.parts:                             # every part is its class outline, moved
        o = np.asarray(r.classes[p.class_id].outline)
        dist = lambda P: np.linalg.norm(P[:, None] - P[None], axis=2)  # noqa: E731
        assert np.allclose(dist(p.outline), dist(o), atol=1e-6)
        area = lambda P: (P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1]).sum()  # noqa: E731
        assert np.sign(area(p.outline)) == (-1 if p.mirrored else 1) * np.sign(area(o))


# ---------------------------------------------------------------- faces as closed polylines

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st

from equiclass.core.mesh import MeshError  # noqa: E402
from equiclass.io.polylines import polylines_to_polygons, weld_loops  # noqa: E402


def _loops(V, F, closed=True):
    return [np.vstack([V[f], V[f[:1]]]) if closed else V[f] for f in F]


def _curves(V, F):
    return [rhino3dm.PolylineCurve([rhino3dm.Point3d(*p) for p in lp.tolist()])
            for lp in _loops(V, F)]


@settings(max_examples=30, deadline=None)
@given(st.sampled_from(["quad", "hex", "mixed"]), st.floats(0, 0.4), st.booleans(),
       st.randoms(use_true_random=False))
def test_welding_closed_polylines_recovers_the_mesh(kind, noise, closed, rnd):
    V, F = {"quad": lambda: E.quad_grid(4, 3, "dome", size=100.0),
            "hex": lambda: E.hex_mesh(2, "saddle", size=100.0),
            "mixed": lambda: E.mixed_grid(4, 4, "wavy", size=100.0)}[kind]()
    tol = 1e-3
    rng = np.random.default_rng(rnd.randint(0, 2**31))
    F = [list(np.roll(f, -int(rng.integers(len(f))))) for f in F]          # any start corner
    loops = [lp + rng.uniform(-1, 1, lp.shape) * noise * tol / np.sqrt(3)  # within the weld
             for lp in _loops(V, F, closed)]                               # distance
    W, G = weld_loops(loops, tol)
    assert len(G) == len(F) and [len(g) for g in G] == [len(f) for f in F]
    # the same topology: a bijection of vertices maps every face onto its polyline's corners
    perm = {}
    for f, g in zip(F, G):
        for a, b in zip(f, g):
            assert perm.setdefault(b, a) == a
    assert len(perm) == len(W) == len({i for f in F for i in f})
    for b, a in perm.items():
        assert np.linalg.norm(W[b] - V[a]) <= tol


def test_polylines_refused_with_their_index():
    V, F = E.quad_grid(3, 3, "dome", size=100.0)
    loops = _loops(V, F)
    with pytest.raises(MeshError) as e:                 # a bow-tie among good quads
        polylines_to_polygons(loops[:4] + [loops[4][[0, 2, 1, 3, 0]]] + loops[5:])
    assert e.value.problem == "non_simple" and e.value.indices == [4]
    open_curve = rhino3dm.PolylineCurve([rhino3dm.Point3d(*p) for p in V[F[2]].tolist()])
    with pytest.raises(MeshError) as e:
        polylines_to_polygons(_curves(V, F)[:2] + [open_curve])
    assert e.value.problem == "open_curve" and e.value.indices == [2]
    arc = rhino3dm.NurbsCurve.CreateFromCircle(rhino3dm.Circle(5.0))
    with pytest.raises(MeshError) as e:
        polylines_to_polygons([arc] + _curves(V, F))
    assert e.value.problem == "not_polyline" and e.value.indices == [0]
    with pytest.raises(MeshError) as e:
        polylines_to_polygons([V[:9]])                  # a 9-gon
    assert e.value.problem == "polygon_size"
    with pytest.raises(MeshError) as e:                 # a panel given twice, from another corner
        polylines_to_polygons(loops[:5] + [np.roll(loops[2][:-1], 1, axis=0)] + loops[5:])
    assert e.value.problem == "duplicate" and e.value.indices == [2, 5]
    # a reversed polyline is the same panel seen from the back: its winding is repaired
    vp = polylines_to_polygons([lp[::-1] for lp in loops[:2]] + loops[2:])
    assert len(vp.faces) == len(F) and any("winding" in w for w in vp.warnings)


def test_hops_polylines_component_on_a_live_server(live_server):
    """The panels of a hexagon mesh as closed polylines in two branches (as a panelization tool
    outputs them), through real HTTP: one polygon mesh with its hexagons, n-point outlines."""
    from hops_emulator import HopsEmulator, http_transport
    V, F = E.hex_mesh(3, "saddle", size=1000.0)
    curves = _curves(V, F)
    s = live_server(EQUICLASS_HOPS_TIME_BUDGET=30.0)
    base = s.url + "/discretize_polylines"
    h = HopsEmulator(http_transport(60.0), base)
    d = h.connect()
    assert d.access("Polylines") == "tree" and "Polygons" not in d.input_names
    half = len(curves) // 2
    r = h.solve({"Polylines": {(0,): curves[:half], (1,): curves[half:]}, "Tolerance": 0.1,
                 "MaxClasses": 8})
    assert r.status == 200, r.errors
    vp = R.mesh_to_polygons(r.single("Mesh"))
    assert [len(p) for p in vp.polygons()] == [6] * len(F)
    got = np.asarray(vp.vertices)[np.asarray(vp.polygons())]     # face i is polyline i,
    edge = np.linalg.norm(V[F[0][1]] - V[F[0][0]])              # corner j on corner j
    assert np.abs(got - V[np.asarray(F)]).max() < 0.05 * edge
    outlines = r.values("Outlines")
    assert outlines and all(c.IsClosed and c.PointCount == 7 for c in outlines)
    assert len(r.values("Labels")) == len(F) and sum(r.values("Counts")) == len(F)
    # bad input: a clear 4xx naming the item, never a crash
    bad = h.solve({"Polylines": curves[:3] + [rhino3dm.PolylineCurve(
        [rhino3dm.Point3d(*p) for p in V[F[3]].tolist()])]})
    assert bad.status == 422 and "{0}[3]" in " ".join(bad.errors) and "open" in " ".join(bad.errors)
    wrong = h.solve({"Polylines": [R.polygons_to_mesh(V, F)]})
    assert wrong.status == 400 and "closed polyline" in " ".join(wrong.errors)
    empty = h.solve({"Polylines": None})
    assert empty.status == 400 and "no curves" in " ".join(empty.errors)


def test_3dm_closed_polylines_on_a_layer_and_in_a_group(tmp_path):
    """A .3dm with hexagons as closed polylines on a layer and quads as a group of closed
    polylines: each set is welded into a polygon mesh; open curves and arcs are not panels; the
    curves an equiclass run writes (outlines, nesting) are never read back as input."""
    from equiclass.io.model3dm import polyline_sets, process_3dm
    Vh, Fh = E.hex_mesh(2, "saddle", size=1000.0)
    Vq, Fq = E.quad_grid(4, 4, "dome", size=1000.0)
    Vq = Vq + [5000.0, 0, 0]
    f = rhino3dm.File3dm()
    lay = rhino3dm.Layer()
    lay.Name = "roof"
    li = f.Layers.Add(lay)
    grp = rhino3dm.Group()
    grp.Name = "canopy"
    f.Groups.Add(grp)
    for V, F, group in ((Vh, Fh, None), (Vq, Fq, 0)):
        for c in _curves(V, F):
            a = rhino3dm.ObjectAttributes()
            a.LayerIndex = li
            if group is not None:
                a.AddToGroup(group)
            f.Objects.AddCurve(c, a)
    a = rhino3dm.ObjectAttributes()
    a.LayerIndex = li
    f.Objects.AddCurve(rhino3dm.PolylineCurve([rhino3dm.Point3d(*p) for p in Vh[:3].tolist()]), a)
    f.Objects.AddCurve(rhino3dm.NurbsCurve.CreateFromCircle(rhino3dm.Circle(50.0)), a)
    src, out = tmp_path / "in.3dm", tmp_path / "out.3dm"
    f.Write(str(src), 7)
    sets = polyline_sets(rhino3dm.File3dm.Read(str(src)))
    assert sorted((lbl, len(objs)) for objs, lbl, _ in sets) == [("canopy", len(Fq)), ("roof", len(Fh))]
    assert polyline_sets(rhino3dm.File3dm.Read(str(src)), name="canopy")[0][1] == "canopy"
    res = dict(process_3dm(src, out, {"polygons": True, "tolerance": 0.5, "time_limit": 30}))
    assert set(res) == {"roof", "canopy"}
    assert [len(p) for p in res["roof"].polygons()] == [6] * len(Fh)
    assert [len(p) for p in res["canopy"].polygons()] == [4] * len(Fq)
    back = rhino3dm.File3dm.Read(str(out))
    panels = {o.Attributes.Name: o.Geometry for o in back.Objects
              if isinstance(o.Geometry, rhino3dm.Mesh) and o.Geometry.GetUserString("equiclass.classes")}
    assert [len(p) for p in R.mesh_to_polygons(panels["roof"]).polygons()] == [6] * len(Fh)
    assert polyline_sets(back) == []       # only the open curve and the arc are left, and results
    leftover = [o for o in back.Objects if isinstance(o.Geometry, rhino3dm.Curve)
                and back.Layers[o.Attributes.LayerIndex].Name == "roof"]
    assert len(leftover) == 2              # the source polylines were replaced by the results
    # without the polygons option closed polylines are not input
    with pytest.raises(Exception, match="no mesh objects"):
        process_3dm(src, tmp_path / "o2.3dm", {"tolerance": 0.5})
