""".3dm in and out (equiclass.io.model3dm): real files written and read back with rhino3dm."""
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import rhino3dm

from answer_checks import check_answer, diagonal, written_panels_answer
from conftest import MOVING_MAX_CLASSES, MOVING_TOLERANCE
from equiclass.core.mesh import MeshError
from equiclass.core.options import OptionsError
from equiclass.core.result import result_to_json
from equiclass.io import rhino as R
from equiclass.io.model3dm import Model3dmError, process_3dm, write_result_3dm

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
SAMPLES = SHARED / "reference" / "3dm_samples"

# small and quick: the engine stops early, which is all these tests need
FAST = {"tolerance": 2.0, "max_classes": 4, "time_limit": 4.0}
# a tolerance the engine must iterate for (and may not reach): progress is reported
ITERATE = {"tolerance": 0.01, "max_classes": 3, "time_limit": 1.5, "merge": False}


def sha(p):
    return hashlib.sha256(Path(p).read_bytes()).hexdigest()


def sheet(n=4, size=10.0, offset=(0.0, 0.0, 0.0), amp=0.6):
    x, y = np.meshgrid(np.linspace(0, size, n + 1), np.linspace(0, size, n + 1), indexing="ij")
    z = amp * np.sin(x / size * 2.1) * np.cos(y / size * 1.7)
    V = np.column_stack([x.ravel(), y.ravel(), z.ravel()]) + np.asarray(offset)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    T, Q = [], []
    for i in range(n):
        for j in range(n):
            a, b, c, d = idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]
            T += [[a, b, c], [a, c, d]]
            Q.append([a, b, c, d])
    return V, np.asarray(T), np.asarray(Q)


def make_model(path, *, units=rhino3dm.UnitSystem.Meters, tol=0.004):
    """Two named meshes on two layers (one with quads), plus a curve, a point and a text dot."""
    f = rhino3dm.File3dm()
    f.Settings.ModelUnitSystem = units
    f.Settings.ModelAbsoluteTolerance = tol
    roofs = rhino3dm.Layer()
    roofs.Name = "Roofs"
    roofs.Color = (10, 20, 30, 255)
    li = f.Layers.Add(roofs)
    other = rhino3dm.Layer()
    other.Name = "Other"
    lo = f.Layers.Add(other)
    V, T, _ = sheet(4, offset=(1e5, 2e5, 30.0))
    a = rhino3dm.ObjectAttributes()
    a.LayerIndex, a.Name = li, "membrane"
    a.SetUserString("client", "ACME")
    f.Objects.AddMesh(R.arrays_to_mesh(V, T), a)
    V2, _, Q2 = sheet(3, size=6.0, offset=(1e5 + 20, 2e5, 30.0))
    a2 = rhino3dm.ObjectAttributes()
    a2.LayerIndex, a2.Name = lo, "canopy"
    f.Objects.AddMesh(R.arrays_to_mesh(V2, Q2), a2)
    ac = rhino3dm.ObjectAttributes()
    ac.LayerIndex, ac.Name = lo, "edge"
    f.Objects.AddCurve(R.polyline_curve([[0, 0, 0], [5, 0, 0], [5, 5, 1]], closed=False), ac)
    ap = rhino3dm.ObjectAttributes()
    ap.LayerIndex, ap.Name = li, "anchor"
    f.Objects.AddPoint(rhino3dm.Point3d(1.5, 2.5, 3.5), ap)
    at = rhino3dm.ObjectAttributes()
    at.LayerIndex, at.Name = lo, "note"
    f.Objects.AddTextDot("hello", rhino3dm.Point3d(1, 1, 1), at)
    assert f.Write(str(path), 8)
    return {"membrane": (V, T), "canopy": (V2, Q2)}


def layers_of(f):
    return {lay.FullPath: lay for lay in f.Layers}


def objects_on(f, full_path):
    idx = [i for i, lay in enumerate(f.Layers) if lay.FullPath == full_path]
    assert idx, full_path
    return [o for o in f.Objects if o.Attributes.LayerIndex == idx[0]]


@pytest.fixture(scope="module")
def processed(tmp_path_factory):
    d = tmp_path_factory.mktemp("m3dm")
    src, out = d / "model.3dm", d / "out" / "model_eq.3dm"
    out.parent.mkdir()
    geo = make_model(src)
    before = sha(src)
    seen = []
    results = process_3dm(src, out, ITERATE, progress=seen.append)
    return {"src": src, "out": out, "geo": geo, "results": dict(results), "order": results,
            "before": before, "progress": seen, "f": rhino3dm.File3dm.Read(str(out))}


def test_every_mesh_processed_and_input_unchanged(processed):
    assert [n for n, _ in processed["order"]] == ["membrane", "canopy"]
    assert sha(processed["src"]) == processed["before"]
    assert sorted(p.name for p in processed["out"].parent.iterdir()) == ["model_eq.3dm"]
    res = processed["results"]
    assert len(res["membrane"].faces) == 32
    assert len(res["canopy"].faces) == 18  # 9 quads split
    assert any("quad" in w for w in res["canopy"].warnings)
    seen = processed["progress"]
    assert {p["object"] for p in seen} == {"membrane", "canopy"}
    assert all(p["total"] == 2 and p["index"] == ["membrane", "canopy"].index(p["object"])
               and "iteration" in p for p in seen)


def test_units_tolerance_and_other_objects_kept(processed):
    f = processed["f"]
    assert f.Settings.ModelUnitSystem == rhino3dm.UnitSystem.Meters
    assert f.Settings.ModelAbsoluteTolerance == 0.004
    by_name = {}
    for o in f.Objects:
        by_name.setdefault(o.Attributes.Name, []).append(o)
    curve = by_name["edge"][0]
    assert isinstance(curve.Geometry, rhino3dm.PolylineCurve) and curve.Geometry.PointCount == 3
    assert f.Layers[curve.Attributes.LayerIndex].Name == "Other"
    pt = by_name["anchor"][0].Geometry
    assert isinstance(pt, rhino3dm.Point) and (pt.Location.X, pt.Location.Y, pt.Location.Z) == (1.5, 2.5, 3.5)
    assert by_name["note"][0].Geometry.Text == "hello"
    assert layers_of(f)["Roofs"].Color == (10, 20, 30, 255)
    # the processed source meshes are replaced by their results
    assert not [o for o in objects_on(f, "Roofs") if isinstance(o.Geometry, rhino3dm.Mesh)]


def test_panels_layer_holds_the_result_with_user_strings(processed):
    f = processed["f"]
    for name, res in processed["results"].items():
        objs = objects_on(f, f"{name}::panels")
        assert len(objs) == 1
        o = objs[0]
        assert o.Attributes.Name == name
        g = o.Geometry
        V, F, _ = R.mesh_to_arrays(g)
        assert np.array_equal(V, res.vertices)  # doubles, bit for bit, at 1e5
        assert np.array_equal(F, res.faces)
        js = result_to_json(res)
        assert json.loads(g.GetUserString("equiclass.labels")) == js["labels"]
        assert json.loads(g.GetUserString("equiclass.classes")) == js["classes"]
        assert json.loads(g.GetUserString("equiclass.stats")) == js["stats"]
        assert len(json.loads(g.GetUserString("equiclass.labels"))) == len(res.faces)
    # attribute user strings of the source object are carried over
    assert objects_on(f, "membrane::panels")[0].Attributes.GetUserString("client") == "ACME"


def test_one_layer_per_class_with_distinct_colours(processed):
    f = processed["f"]
    lays = layers_of(f)
    for name, res in processed["results"].items():
        k = res.n_classes
        assert k >= 1
        names = [f"{name}::classes::C{i:02d}" for i in range(k)]
        assert all(n in lays for n in names)
        assert f"{name}::classes::C{k:02d}" not in lays
        colors = [lays[n].Color for n in names]
        assert len(set(colors)) == k
        total = 0
        for i, n in enumerate(names):
            objs = objects_on(f, n)
            assert len(objs) == 1 and objs[0].Attributes.Name == f"C{i:02d}"
            g = objs[0].Geometry
            faces = json.loads(g.GetUserString("equiclass.faces"))
            assert faces == np.nonzero(res.labels == i)[0].tolist()
            assert len(g.Faces) == len(faces) == res.classes[i].count
            Vc, Fc, _ = R.mesh_to_arrays(g) if len(faces) else (None, None, None)
            # the class mesh holds exactly those faces of the panels mesh
            got = np.sort(np.sort(Vc[Fc].reshape(len(Fc), -1), axis=1), axis=0)
            want = np.sort(np.sort(res.vertices[res.faces[faces]].reshape(len(faces), -1), axis=1), axis=0)
            assert np.array_equal(got, want)
            total += len(faces)
        assert total == len(res.faces)


def test_outlines_layer(processed):
    f = processed["f"]
    for name, res in processed["results"].items():
        objs = objects_on(f, f"{name}::outlines")
        curves = [o for o in objs if isinstance(o.Geometry, rhino3dm.PolylineCurve)]
        dots = [o for o in objs if isinstance(o.Geometry, rhino3dm.TextDot)]
        assert len(curves) == len(dots) == res.n_classes
        xmax = res.vertices[:, 0].max()
        for i, (o, c) in enumerate(zip(curves, res.classes)):
            g = o.Geometry
            assert o.Attributes.Name == f"C{i:02d}"
            assert g.IsClosed and g.PointCount == 4
            P = np.array([[g.Point(j).X, g.Point(j).Y, g.Point(j).Z] for j in range(4)])
            assert np.all(P[:, 2] == 0) and np.all(P[:, 0] > xmax)
            L = np.linalg.norm(P[[1, 2, 0]] - P[:3], axis=1)
            assert np.allclose(L, c.edge_lengths, rtol=1e-9)
            for src in (o.Attributes, g):
                assert src.GetUserString("quantity") == str(c.count)
                assert src.GetUserString("mirrored") == str(c.mirrored)
                assert np.allclose(json.loads(src.GetUserString("edge_lengths")), c.edge_lengths)
        assert sorted(d.Geometry.Text for d in dots) == sorted(f"C{c.id:02d} x{c.count}" for c in res.classes)
    # the two grids sit side by side, right of both meshes
    xs = {}
    for name, res in processed["results"].items():
        curves = [o.Geometry for o in objects_on(f, f"{name}::outlines")
                  if isinstance(o.Geometry, rhino3dm.PolylineCurve)]
        xs[name] = [min(c.Point(j).X for c in curves for j in range(4)),
                    max(c.Point(j).X for c in curves for j in range(4))]
    right = max(r.vertices[:, 0].max() for r in processed["results"].values())
    assert xs["membrane"][0] > right and xs["canopy"][0] > xs["membrane"][1]


def test_layer_and_name_filters(tmp_path):
    src = tmp_path / "m.3dm"
    geo = make_model(src)
    out = tmp_path / "o.3dm"
    res = process_3dm(src, out, FAST, name="CANOPY")
    assert [n for n, _ in res] == ["canopy"]
    f = rhino3dm.File3dm.Read(str(out))
    # the other mesh is copied through untouched, with its name and layer
    kept = [o for o in objects_on(f, "Roofs") if isinstance(o.Geometry, rhino3dm.Mesh)]
    assert len(kept) == 1 and kept[0].Attributes.Name == "membrane"
    V, F, _ = R.mesh_to_arrays(kept[0].Geometry)
    assert np.array_equal(V, geo["membrane"][0]) and np.array_equal(F, geo["membrane"][1])
    assert "membrane::panels" not in layers_of(f)
    res = process_3dm(src, tmp_path / "o2.3dm", FAST, layer="roofs")
    assert [n for n, _ in res] == ["membrane"]
    with pytest.raises(Model3dmError, match="Roofs"):
        process_3dm(src, tmp_path / "o3.3dm", FAST, layer="Nope")
    assert not (tmp_path / "o3.3dm").exists()


def test_refuse_quads_names_the_object(tmp_path):
    src = tmp_path / "m.3dm"
    make_model(src)
    with pytest.raises(MeshError, match="canopy") as e:
        process_3dm(src, tmp_path / "o.3dm", FAST, quads="refuse")
    assert e.value.problem == "non_triangle"
    assert not (tmp_path / "o.3dm").exists()


def test_errors_are_clear_and_write_nothing(tmp_path):
    src = tmp_path / "m.3dm"
    make_model(src)
    before = sha(src)
    with pytest.raises(Model3dmError, match="input"):
        process_3dm(src, src, FAST)
    with pytest.raises(Model3dmError, match="input"):
        process_3dm(src, tmp_path / "." / "m.3dm", FAST)
    assert sha(src) == before
    with pytest.raises(OptionsError):
        process_3dm(src, tmp_path / "o.3dm", {"tolerance": -1})
    with pytest.raises(Model3dmError, match=".3dm"):
        process_3dm(src, tmp_path / "o.obj", FAST)
    with pytest.raises(Model3dmError, match="folder"):
        process_3dm(src, tmp_path / "nowhere" / "o.3dm", FAST)
    # no meshes
    f = rhino3dm.File3dm()
    f.Objects.AddPoint(rhino3dm.Point3d(0, 0, 0))
    f.Write(str(tmp_path / "empty.3dm"), 8)
    with pytest.raises(Model3dmError, match="no mesh objects"):
        process_3dm(tmp_path / "empty.3dm", tmp_path / "o.3dm", FAST)
    # damaged and fake files
    (tmp_path / "cut.3dm").write_bytes(src.read_bytes()[:2000])
    (tmp_path / "fake.3dm").write_text("v 0 0 0\n")
    for bad in ("cut.3dm", "fake.3dm", "missing.3dm"):
        with pytest.raises(Model3dmError):
            process_3dm(tmp_path / bad, tmp_path / "o.3dm", FAST)
    # a mesh the validator refuses: three faces on one edge
    m = rhino3dm.Mesh()
    for p in [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1)]:
        m.Vertices.AddPoint3d(*p)
    for fc in [(0, 1, 2), (1, 0, 3), (0, 1, 4)]:
        m.Faces.AddFace(*fc)
    f = rhino3dm.File3dm()
    a = rhino3dm.ObjectAttributes()
    a.Name = "fin"
    f.Objects.AddMesh(m, a)
    f.Write(str(tmp_path / "nm.3dm"), 8)
    with pytest.raises(MeshError, match="fin") as e:
        process_3dm(tmp_path / "nm.3dm", tmp_path / "o.3dm", FAST)
    assert e.value.problem == "non_manifold"
    assert not (tmp_path / "o.3dm").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.3dm", "empty.3dm", "fake.3dm",
                                                         "m.3dm", "nm.3dm"]


def test_unnamed_meshes_and_reprocessing_an_output(tmp_path):
    V, T, _ = sheet(3)
    f = rhino3dm.File3dm()
    f.Objects.AddMesh(R.arrays_to_mesh(V, T))
    f.Objects.AddMesh(R.arrays_to_mesh(V + [0, 0, 5], T))
    f.Write(str(tmp_path / "u.3dm"), 7)
    res = process_3dm(tmp_path / "u.3dm", tmp_path / "o.3dm", FAST)
    assert [n for n, _ in res] == ["mesh01", "mesh02"]
    g = rhino3dm.File3dm.Read(str(tmp_path / "o.3dm"))
    assert g.ArchiveVersion == 70  # the input's version is kept
    assert {"mesh01::panels", "mesh02::panels"} <= set(layers_of(g))
    # running on an output processes the panels meshes again (not the per-class copies) and
    # puts the new results beside the old ones
    res2 = process_3dm(tmp_path / "o.3dm", tmp_path / "o2.3dm", FAST)
    assert [n for n, _ in res2] == ["mesh01_2", "mesh02_2"]
    g2 = rhino3dm.File3dm.Read(str(tmp_path / "o2.3dm"))
    assert {"mesh01::panels", "mesh01_2::panels"} <= set(layers_of(g2))


def test_write_result_3dm(tmp_path):
    import equiclass
    V, T, _ = sheet(3, offset=(1e3, 0, 0))
    res = equiclass.discretize(V, T, **FAST)
    p = write_result_3dm(tmp_path / "r.3dm", res, name="roof", units="mm", tolerance=0.01)
    f = rhino3dm.File3dm.Read(str(p))
    assert f.Settings.ModelUnitSystem == rhino3dm.UnitSystem.Millimeters
    assert f.Settings.ModelAbsoluteTolerance == 0.01
    lays = layers_of(f)
    assert {"roof", "roof::panels", "roof::classes", "roof::outlines", "roof::classes::C00"} <= set(lays)
    g = objects_on(f, "roof::panels")[0].Geometry
    assert np.array_equal(R.mesh_vertices(g), res.vertices)
    with pytest.raises(Model3dmError, match="units"):
        write_result_3dm(tmp_path / "x.3dm", res, units="furlongs")
    with pytest.raises(ValueError, match="input"):
        write_result_3dm(p, res, inputs=[p])
    assert sorted(q.name for q in tmp_path.iterdir()) == ["r.3dm"]


@pytest.mark.skipif(not SAMPLES.is_dir(), reason="../shared reference files not present")
@pytest.mark.parametrize("name, faces, quads, version", [
    ("mesh.3dm", 276, False, 80), ("MeshSphere_r5.3dm", 180, True, 50),
    ("MeshBox_R8.3dm", 12, True, 80)])
def test_shared_samples(tmp_path, name, faces, quads, version):
    src = SAMPLES / name
    before = sha(src)
    out = tmp_path / name
    res = process_3dm(src, out, FAST)
    assert sha(src) == before
    assert len(res) == 1
    label, r = res[0]
    assert label == "mesh01" and len(r.faces) == faces
    assert any("quad" in w for w in r.warnings) == quads
    f_in, f_out = rhino3dm.File3dm.Read(str(src)), rhino3dm.File3dm.Read(str(out))
    assert f_out.ArchiveVersion == version
    assert f_out.Settings.ModelUnitSystem == f_in.Settings.ModelUnitSystem
    assert f_out.Settings.ModelAbsoluteTolerance == f_in.Settings.ModelAbsoluteTolerance
    g = objects_on(f_out, "mesh01::panels")[0].Geometry
    assert len(json.loads(g.GetUserString("equiclass.labels"))) == faces


def test_layout_outlines_grid():
    from equiclass.core.result import CanonicalClass
    from equiclass.io.outlines import label_point, layout_outlines
    rng = np.random.default_rng(3)
    classes = []
    for i in range(7):
        a = rng.uniform(1, 3)
        classes.append(CanonicalClass(id=i, outline=np.array([[0, 0], [a, 0], [rng.uniform(-0.5, a), rng.uniform(0.5, 2)]]),
                                      count=i + 1))
    bbox = (np.array([10.0, -5.0, 2.0]), np.array([20.0, 5.0, 4.0]))
    polys = layout_outlines(classes, bbox=bbox, spacing=0.5)
    assert len(polys) == 7
    boxes = []
    for c, p in zip(classes, polys):
        assert p.shape == (4, 3) and np.array_equal(p[3], p[0]) and np.all(p[:, 2] == 0)
        L = np.linalg.norm(p[[1, 2, 0]] - p[:3], axis=1)
        assert np.allclose(L, c.edge_lengths, rtol=1e-12)
        assert p[:, 0].min() >= 20.0 + 2 * 0.5 - 1e-12 and p[:, 1].min() >= -5.0 - 1e-12
        boxes.append((p[:, :2].min(0), p[:, :2].max(0)))
        assert np.allclose(label_point(p), p[:3].mean(0))
    for i in range(7):
        for j in range(i + 1, 7):
            (a0, a1), (b0, b1) = boxes[i], boxes[j]
            gap = np.maximum(b0 - a1, a0 - b1).max()  # separated along x or y
            assert gap >= 0.5 - 1e-9
    # default spacing and no bbox: starts at the origin
    polys = layout_outlines([c.outline for c in classes[:2]])
    assert np.allclose(polys[0][:, :2].min(0), 0)
    assert layout_outlines([]) == []
    with pytest.raises(ValueError, match="shape"):
        layout_outlines([np.zeros((9, 2))])     # polygon classes have 3..8 corners
    with pytest.raises(ValueError, match="shape"):
        layout_outlines([np.zeros((4, 3))])
    with pytest.raises(ValueError, match="spacing"):
        layout_outlines(classes, spacing=-1)
    with pytest.raises(ValueError, match="bbox"):
        layout_outlines(classes, bbox=[1, 2, 3])


def _kinds(f):
    """{layer full path: {geometry type name: count}} of a model read back."""
    paths = {i: lay.FullPath for i, lay in enumerate(f.Layers)}
    out: dict = {}
    for o in f.Objects:
        k = out.setdefault(paths[o.Attributes.LayerIndex], {})
        k[type(o.Geometry).__name__] = k.get(type(o.Geometry).__name__, 0) + 1
    return out


def test_written_file_keeps_every_layer_and_object_kind(tmp_path):
    """Every layer the writer makes, with the object kinds and counts it has always had: the
    panels mesh, a mesh per class, an outline and a dot per class, a dot per face, and per sheet a
    border, its parts and their dots; the optimized mesh keeps its doubles and its normals."""
    import equiclass
    from equiclass.fab import nest
    V, T, _ = sheet(4, offset=(1e3, 0, 0))
    res = equiclass.discretize(V, T, **FAST)
    p = write_result_3dm(tmp_path / "r.3dm", res, name="roof", units="m")
    f = rhino3dm.File3dm.Read(str(p))
    k, m = len(res.classes), len(res.faces)
    layout = nest(res, sheet=(3.21, 6.0), units="m")
    sheets = layout.n_sheets
    kinds = _kinds(f)
    want = {"roof::panels": {"Mesh": 1}, "roof::outlines": {"PolylineCurve": k, "TextDot": k},
            "roof::labels": {"TextDot": m},
            "roof::nesting": {"PolylineCurve": sheets + m, "TextDot": sheets + m}}
    want.update({f"roof::classes::C{c.id:02d}": {"Mesh": 1} for c in res.classes if c.count})
    assert kinds == want
    assert {"roof", "roof::classes"} <= set(layers_of(f))
    g = objects_on(f, "roof::panels")[0].Geometry
    assert np.array_equal(R.mesh_vertices(g), res.vertices)
    assert np.array_equal(R.mesh_face_tuples(g)[:, :3], res.faces)
    n = np.array([(v.X, v.Y, v.Z) for v in (g.Normals[i] for i in range(len(g.Normals)))])
    assert len(n) == len(V) and np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)
    for o in objects_on(f, "roof::classes::C00"):
        sel = json.loads(o.Geometry.GetUserString("equiclass.faces"))
        assert np.allclose(np.sort(R.mesh_vertices(o.Geometry), 0),
                           np.sort(res.vertices[np.unique(res.faces[sel])], 0))
    dots = [o for o in objects_on(f, "roof::nesting") if isinstance(o.Geometry, rhino3dm.TextDot)]
    assert all(o.Attributes.Name == o.Geometry.Text + " label" for o in dots)


def test_the_written_panels_are_the_engines_answer_and_hold_the_tolerance(tmp_path, moving_mesh,
                                                                          moving_reference):
    """Checked against a computation of its own: the panels mesh of the written file is what
    discretize returns for the same mesh and options, it moved, and every face fits its class's
    outline (from the file's user strings) within the tolerance."""
    V, F = moving_mesh
    src, out = tmp_path / "roof.3dm", tmp_path / "out" / "roof_eq.3dm"
    out.parent.mkdir()
    f = rhino3dm.File3dm()
    a = rhino3dm.ObjectAttributes()
    a.Name = "roof"
    f.Objects.AddMesh(R.arrays_to_mesh(V, F), a)
    assert f.Write(str(src), 8)
    process_3dm(src, out, {"tolerance": MOVING_TOLERANCE, "max_classes": MOVING_MAX_CLASSES})
    X, Fo, labels, outlines, counts, max_gap = written_panels_answer(out, "roof")
    assert np.array_equal(Fo, F)
    check_answer(V, F, X, labels, outlines, tolerance=MOVING_TOLERANCE / 100 * diagonal(V),
                 reference=moving_reference.vertices, counts=counts, max_gap=max_gap)
