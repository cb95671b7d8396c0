"""The .3dm output's ``<name>::labels`` and ``<name>::nesting`` layers, written and read back with rhino3dm."""
import json

import numpy as np
import pytest
import rhino3dm

import equiclass
from equiclass.fab import NestingError, nest, panel_labels
from equiclass.io import rhino as R
from equiclass.io.model3dm import process_3dm, write_result_3dm
from equiclass.io.sheets import default_sheet, mm_per_unit, nest_options
from fab_checks import labels_on_their_parts
from test_io_3dm import FAST, make_model, sheet


def objects_on(f, full_path):
    idx = [i for i, lay in enumerate(f.Layers) if lay.FullPath == full_path]
    return [o for o in f.Objects if idx and o.Attributes.LayerIndex == idx[0]]


def points_of(curve) -> np.ndarray:
    return np.array([[curve.Point(j).X, curve.Point(j).Y, curve.Point(j).Z] for j in range(curve.PointCount)])


def bbox2(points) -> np.ndarray:
    p = np.asarray(points, float).reshape(-1, 3)
    return np.array([p[:, :2].min(0), p[:, :2].max(0)])


def overlap(a, b) -> bool:
    return bool(np.all(a[0] <= b[1]) and np.all(b[0] <= a[1]))


def group_points(f, path):
    pts = []
    for o in objects_on(f, path):
        g = o.Geometry
        if isinstance(g, rhino3dm.PolylineCurve):
            pts.extend(points_of(g))
        elif isinstance(g, rhino3dm.TextDot):
            pts.append([g.Point.X, g.Point.Y, g.Point.Z])
        elif isinstance(g, rhino3dm.Mesh):
            pts.extend(R.mesh_vertices(g))
    return np.asarray(pts, float).reshape(-1, 3)


def edges(tri) -> np.ndarray:
    t = np.asarray(tri, float)[:3]
    return np.sort(np.linalg.norm(t[[1, 2, 0]] - t, axis=1))


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    d = tmp_path_factory.mktemp("nest3dm")
    src, out = d / "model.3dm", d / "out.3dm"
    make_model(src)                          # metres: a 10 m membrane and a 6 m canopy of quads
    results = process_3dm(src, out, FAST)
    return {"results": dict(results), "f": rhino3dm.File3dm.Read(str(out))}


def check_nesting_layer(f, name, res, sheet_size):
    """Sheets, parts and dots of one result's nesting layer; returns the parts' labels."""
    objs = objects_on(f, f"{name}::nesting")
    curves = [o for o in objs if isinstance(o.Geometry, rhino3dm.PolylineCurve)]
    dots = [o for o in objs if isinstance(o.Geometry, rhino3dm.TextDot)]
    borders = [o for o in curves if o.Attributes.Name.startswith("sheet_")]
    parts = [o for o in curves if not o.Attributes.Name.startswith("sheet_")]
    assert borders and [o.Attributes.Name for o in borders] == \
        [f"sheet_{i + 1:03d}" for i in range(len(borders))]
    # parts per class, over all sheets, are the class counts; one part per face
    per_class = {}
    for o in parts:
        per_class[o.Attributes.GetUserString("class")] = per_class.get(o.Attributes.GetUserString("class"), 0) + 1
    assert per_class == {f"C{c.id:02d}": c.count for c in res.classes}
    assert sorted(int(o.Attributes.GetUserString("face")) for o in parts) == list(range(len(res.faces)))
    labels = {lab.face: lab for lab in panel_labels(res)}
    mirrored = {p.face: p.mirrored for p in nest(res, sheet=sheet_size).parts}
    boxes = {}
    for o in borders:
        g = o.Geometry
        assert g.IsClosed and g.PointCount == 5
        P = points_of(g)
        assert np.all(P[:, 2] == 0)
        b = bbox2(P)
        assert np.allclose(b[1] - b[0], sheet_size, rtol=1e-9)
        boxes[o.Attributes.Name] = b
    for o in parts:
        g = o.Geometry
        assert g.IsClosed and g.PointCount == 4
        P = points_of(g)
        face = int(o.Attributes.GetUserString("face"))
        lab = labels[face]
        assert o.Attributes.Name == lab.text == o.Attributes.GetUserString("label")
        assert o.Attributes.GetUserString("class") == f"C{lab.class_id:02d}"
        assert o.Attributes.GetUserString("mirrored") == ("1" if mirrored[face] else "0")
        # the part's user strings live on its attributes only (half the bytes of a part)
        assert g.UserStringCount == 0
        # the part is its class's triangle, on its own sheet
        assert np.allclose(edges(P), np.sort(res.classes[lab.class_id].edge_lengths), rtol=1e-6)
        b = boxes[o.Attributes.GetUserString("sheet")]
        assert np.all(P[:, :2] >= b[0] - 1e-9) and np.all(P[:, :2] <= b[1] + 1e-9)
    # sheets side by side, not overlapping each other
    bs = list(boxes.values())
    assert all(not overlap(bs[i], bs[j]) for i in range(len(bs)) for j in range(i))
    texts = sorted(o.Geometry.Text for o in dots)
    assert texts == sorted([o.Attributes.Name for o in parts] + list(boxes))
    # each part's label dot lies on that part (a dot on another part mislabels two panels)
    labels_on_their_parts({o.Attributes.Name: points_of(o.Geometry)[:3] for o in parts},
                          [(o.Geometry.Text, o.Geometry.Point.X, o.Geometry.Point.Y) for o in dots])
    return [o.Attributes.Name for o in parts]


def test_labels_layer_has_one_dot_per_face(model):
    f = model["f"]
    for name, res in model["results"].items():
        dots = objects_on(f, f"{name}::labels")
        assert len(dots) == len(res.faces)
        assert all(isinstance(o.Geometry, rhino3dm.TextDot) for o in dots)
        want = panel_labels(res)
        assert [o.Geometry.Text for o in dots] == [lab.text for lab in want]
        assert len({o.Geometry.Text for o in dots}) == len(dots)        # labels are unique
        for o, lab in zip(dots, want):
            assert o.Attributes.Name == lab.text
            assert o.Attributes.GetUserString("face") == str(lab.face)
            assert o.Attributes.GetUserString("class") == f"C{lab.class_id:02d}"
            assert o.Attributes.GetUserString("corner_a") == str(lab.corner_a)
            assert o.Attributes.GetUserString("label") == lab.text
            assert o.Attributes.GetUserString("instance") == str(lab.instance)
            assert o.Attributes.GetUserString("mirrored") == ("1" if lab.mirrored else "0")
            p = o.Geometry.Point
            # on its own panel: the dot sits inside the triangle placed on the face
            tri = np.asarray(res.panels[lab.face], float)
            q = np.array([p.X, p.Y, p.Z])
            assert np.linalg.norm(q - tri.mean(0)) < np.max(np.linalg.norm(tri - tri.mean(0), axis=1))


def test_nesting_layer_uses_the_default_sheet_in_model_units(model):
    f = model["f"]
    assert f.Settings.ModelUnitSystem == rhino3dm.UnitSystem.Meters
    for name, res in model["results"].items():
        check_nesting_layer(f, name, res, (3.21, 6.0))
        assert not any("sheet layout" in w for w in res.warnings)


def test_nesting_does_not_overlap_the_models_or_the_outlines(model):
    f = model["f"]
    names = list(model["results"])
    groups = {"meshes": np.vstack([R.mesh_vertices(o.Geometry) for o in f.Objects
                                   if isinstance(o.Geometry, rhino3dm.Mesh)])}
    for n in names:
        groups[f"{n}::outlines"] = group_points(f, f"{n}::outlines")
        groups[f"{n}::nesting"] = group_points(f, f"{n}::nesting")
    boxes = {k: bbox2(v) for k, v in groups.items()}
    for n in names:
        nb = boxes[f"{n}::nesting"]
        for k, b in boxes.items():
            if k != f"{n}::nesting":
                assert not overlap(nb, b), (n, k)
        # right of the model and of its own outlines
        assert nb[0, 0] > boxes["meshes"][1, 0] and nb[0, 0] > boxes[f"{n}::outlines"][1, 0]


def test_explicit_sheet_options_and_mm(tmp_path):
    V, T, _ = sheet(4, size=4000.0, offset=(1e4, 0, 0), amp=300.0)    # a 4 m roof in mm
    res = equiclass.discretize(V, T, **FAST)
    opts = {"sheet": "2500x3000", "kerf": 3, "margin": 20, "spacing": 5}
    p = write_result_3dm(tmp_path / "roof.3dm", res, name="roof", units="mm", nesting=opts)
    f = rhino3dm.File3dm.Read(str(p))
    check_nesting_layer(f, "roof", res, (2500.0, 3000.0))
    layout = nest(res, sheet=(2500, 3000), kerf=3, margin=20, spacing=5)
    borders = [o for o in objects_on(f, "roof::nesting") if o.Attributes.Name.startswith("sheet_")
               and isinstance(o.Geometry, rhino3dm.PolylineCurve)]
    assert len(borders) == layout.n_sheets
    assert borders[0].Attributes.GetUserString("units") == "mm"
    # the margin is kept: every part at least 20 from its sheet's edges
    boxes = {o.Attributes.Name: bbox2(points_of(o.Geometry)) for o in borders}
    for o in objects_on(f, "roof::nesting"):
        if isinstance(o.Geometry, rhino3dm.PolylineCurve) and not o.Attributes.Name.startswith("sheet_"):
            b = boxes[o.Attributes.GetUserString("sheet")]
            P = points_of(o.Geometry)[:, :2]
            assert np.all(P >= b[0] + 20 - 1e-6) and np.all(P <= b[1] - 20 + 1e-6)
    # the default in mm is the jumbo sheet itself
    q = write_result_3dm(tmp_path / "roof2.3dm", res, name="roof", units="mm")
    check_nesting_layer(rhino3dm.File3dm.Read(str(q)), "roof", res, (3210.0, 6000.0))


def test_a_sheet_too_small_skips_the_layer_with_a_warning(tmp_path):
    V, T, _ = sheet(3, size=6.0)
    res = equiclass.discretize(V, T, **FAST)
    p = write_result_3dm(tmp_path / "small.3dm", res, name="roof", units="m", nesting={"sheet": (0.5, 0.5)})
    f = rhino3dm.File3dm.Read(str(p))
    paths = {lay.FullPath for lay in f.Layers}
    assert "roof::nesting" not in paths and "roof::labels" in paths
    assert len(objects_on(f, "roof::labels")) == len(res.faces)
    warn = [w for w in res.warnings if "no sheet layout" in w]
    assert len(warn) == 1 and "0.5 x 0.5 m" in warn[0]
    mesh = objects_on(f, "roof::panels")[0].Geometry
    assert warn[0] in json.loads(mesh.GetUserString("equiclass.warnings"))
    # more panels than max_panels: left out the same way
    res.warnings = []
    p = write_result_3dm(tmp_path / "many.3dm", res, name="roof", units="m", nesting={"max_panels": 4})
    f = rhino3dm.File3dm.Read(str(p))
    assert "roof::nesting" not in {lay.FullPath for lay in f.Layers}
    assert any("more than the 4 nested" in w for w in res.warnings)
    p = write_result_3dm(tmp_path / "all.3dm", res, name="roof", units="m", nesting={"max_panels": None})
    check_nesting_layer(rhino3dm.File3dm.Read(str(p)), "roof", res, (3.21, 6.0))


def test_nesting_and_labels_can_be_left_out_and_bad_options_fail_first(tmp_path):
    src = tmp_path / "m.3dm"
    make_model(src)
    process_3dm(src, tmp_path / "plain.3dm", FAST, nesting=False, labels=False)
    paths = {lay.FullPath for lay in rhino3dm.File3dm.Read(str(tmp_path / "plain.3dm")).Layers}
    assert "membrane::panels" in paths
    assert not any(p.endswith("::nesting") or p.endswith("::labels") for p in paths)
    for bad, match in (({"kerf": -1}, "kerf"), ({"sheet": "big"}, "sheet"), ({"sheets": "1x2"}, "sheets"),
                       ({"margin": 5}, "margin"), ({"max_panels": -1}, "max_panels")):
        with pytest.raises(NestingError, match=match):
            process_3dm(src, tmp_path / "bad.3dm", FAST, nesting=bad)
        assert not (tmp_path / "bad.3dm").exists()
    assert isinstance(NestingError("x"), ValueError)


def test_default_sheet_in_units():
    assert default_sheet("Millimeters") == (3210.0, 6000.0)
    assert default_sheet(rhino3dm.UnitSystem.Meters) == (3.21, 6.0)
    assert default_sheet("cm") == (321.0, 600.0)
    w, h = default_sheet("Inches")
    assert w == pytest.approx(3210 / 25.4) and h == pytest.approx(6000 / 25.4)
    assert default_sheet(None) == (3210.0, 6000.0) and mm_per_unit("furlongs") is None
    assert nest_options(None, "Feet")["units"] == "ft"
    assert nest_options({"sheet": "1x2", "kerf": 0.1}, "m")["sheet"] == (1.0, 2.0)


def test_cli_cutlist_sheets_are_the_3dm_sheets(tmp_path):
    """``discretize -o out.3dm --cutlist DIR``: the nesting layer shows the very sheets of the cut list."""
    from equiclass.cli import main
    from equiclass.io.meshfile import write_mesh
    V, T, _ = sheet(4, size=4000.0, amp=300.0)
    src = tmp_path / "roof.obj"
    write_mesh(src, V, T)
    out, cut = tmp_path / "roof.3dm", tmp_path / "cut"
    rc = main(["discretize", str(src), "-o", str(out), "--cutlist", str(cut), "--sheet", "2500x3000",
               "--kerf", "3", "--margin", "20", "--tolerance", "2", "--max-classes", "4",
               "--time-limit", "4", "-q"])
    assert rc in (0, 3)
    report = json.loads((cut / "nesting.json").read_text())
    f = rhino3dm.File3dm.Read(str(out))
    borders = [o for o in objects_on(f, "roof::nesting") if isinstance(o.Geometry, rhino3dm.PolylineCurve)
               and o.Attributes.Name.startswith("sheet_")]
    assert len(borders) == report["sheets"]
    for o in borders:
        b = bbox2(points_of(o.Geometry))
        assert np.allclose(b[1] - b[0], (2500, 3000))
    parts = {o.Attributes.Name: points_of(o.Geometry)[:3, :2] - bbox2(points_of(
        next(b for b in borders if b.Attributes.Name == o.Attributes.GetUserString("sheet")).Geometry))[0]
        for o in objects_on(f, "roof::nesting") if isinstance(o.Geometry, rhino3dm.PolylineCurve)
        and not o.Attributes.Name.startswith("sheet_")}
    for s in report["layout"]:
        for part in s["parts"]:
            assert np.allclose(parts[part["label"]], part["outline"], atol=1e-6)
