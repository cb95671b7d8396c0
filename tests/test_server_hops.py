"""The Hops side of the server, through Flask's test client and the Hops emulator."""
from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
import rhino3dm
from shapely.geometry import Polygon

from answer_checks import check_rhino_answer, diagonal, mesh_arrays
from conftest import MOVING_MAX_CLASSES, MOVING_TOLERANCE
from equiclass.app import create_app
from equiclass.app.hops import component_description
from equiclass.core.options import SPEC_BY_NAME
from fab_checks import interiors_disjoint
from hops_emulator import HopsEmulator, HopsFailure, flask_transport, grid_mesh, rhino_mesh

URL = "http://127.0.0.1:8750/discretize"
FAST = {"Tolerance": 1.0, "MaxClasses": 4}  # loose tolerance, few classes: quick solves
# the options at which the engine iterates on the moving mesh (conftest)
MOVING = {"Tolerance": MOVING_TOLERANCE, "MaxClasses": MOVING_MAX_CLASSES}

INPUTS = ["Mesh", "Tolerance", "AbsTolerance", "Classes", "MaxClasses", "Oriented", "Fixed",
          "MaxDeviation", "Polygons", "Flips"]
OUTPUTS = ["Mesh", "Labels", "Outlines", "Counts", "Panels", "MaxGap", "Report", "Sheets"]


@pytest.fixture(scope="module")
def app():
    # a budget no solve here reaches, even on a loaded machine: the answers are compared with
    # discretize's, which has no budget
    a = create_app({"EQUICLASS_HOPS_TIME_BUDGET": 300.0})
    yield a
    a.extensions["equiclass"].shutdown()


@pytest.fixture(scope="module")
def client(app):
    return app.test_client()


@pytest.fixture(scope="module")
def hops(client):
    h = HopsEmulator(flask_transport(client), URL)
    h.connect()
    return h


@pytest.fixture(scope="module")
def mesh3(moving_mesh):
    """The mesh most tests solve (always at MOVING, so that this app never warm-starts it from
    another answer): 128 different triangles the engine moves."""
    V, F = moving_mesh
    return V, F, rhino_mesh(V, F)


@pytest.fixture(scope="module")
def solved(hops, mesh3):
    return hops.solve({"Mesh": mesh3[2], **MOVING})


# --------------------------------------------------------------------------------------------
# the description


def test_description_is_what_get_returns_and_hops_accepts(client, hops):
    r = client.get("/discretize")
    assert r.status_code == 200 and r.mimetype == "application/json"
    assert r.get_json() == component_description("discretize")
    assert client.get("/discretize/").get_json() == r.get_json()  # pasted with a trailing slash
    assert hops.description.input_names == INPUTS
    assert hops.description.output_names == OUTPUTS
    assert hops.description.access("Mesh") == "item"
    assert hops.description.access("Fixed") == "list" and hops.description.optional("Fixed")
    assert hops.description.optional("MaxDeviation")
    assert not hops.description.optional("Mesh") and not hops.description.optional("Tolerance")


def test_slider_defaults_and_ranges_come_from_the_options_schema(hops):
    by = {p["Name"]: p for p in hops.description.inputs}
    for name, opt in [("Tolerance", "tolerance"), ("Classes", "classes"),
                      ("MaxClasses", "max_classes")]:
        s = SPEC_BY_NAME[opt]
        assert by[name]["Default"] == s.default
        assert by[name]["Minimum"] == s.minimum and by[name]["Maximum"] == s.maximum
    assert by["Oriented"]["Default"] is SPEC_BY_NAME["oriented"].default
    assert by["AbsTolerance"]["Default"] == 0.0 and by["AbsTolerance"]["Minimum"] == 0.0
    assert isinstance(by["Classes"]["Default"], int) and isinstance(by["Tolerance"]["Default"], float)


def test_root_lists_the_component_for_the_function_manager(client):
    r = client.get("/")
    assert r.status_code == 200 and r.mimetype == "application/json"
    comps = r.get_json()
    assert isinstance(comps, list) and [c["Uri"] for c in comps] == ["/discretize",
                                                                      "/discretize_polylines"]


def test_unknown_component_description_is_json_with_errors(client):
    r = client.get("/panelize")
    assert r.status_code == 404 and r.mimetype == "application/json"
    body = r.get_json()
    assert body["Inputs"] == [] and "panelize" in body["Errors"][0]


# --------------------------------------------------------------------------------------------
# a solve


def _edges(tri) -> np.ndarray:
    t = np.asarray(tri, float)
    return np.sort(np.linalg.norm(t[[1, 2, 0]] - t, axis=1))


def test_solve_returns_every_output_consistently(solved, mesh3):
    V, F, _ = mesh3
    r = solved
    assert r.status == 200 and r.errors == [] and not r.rebuild
    assert [t["ParamName"] for t in r.body["values"]] == OUTPUTS
    mesh = r.single("Mesh")
    assert isinstance(mesh, rhino3dm.Mesh)
    assert len(mesh.Vertices) == len(V) and len(mesh.Faces) == len(F)
    labels, counts, outlines = r.values("Labels"), r.values("Counts"), r.values("Outlines")
    assert len(labels) == len(F) and all(isinstance(x, int) for x in labels)
    assert len(counts) == len(outlines) == max(labels) + 1
    assert counts == [labels.count(i) for i in range(len(counts))]
    # Outlines[i] is class i's triangle: a closed 4-point polyline whose first three points are
    # congruent to every panel placed on a face labelled i
    panels = r.single("Panels")
    assert isinstance(panels, rhino3dm.Mesh) and len(panels.Faces) == len(F)
    pv = panels.Vertices.ToPoint3dArray()
    for c in outlines:
        assert isinstance(c, rhino3dm.PolylineCurve) and c.PointCount == 4 and c.IsClosed
    outline_edges = [_edges([[c.Point(k).X, c.Point(k).Y, c.Point(k).Z] for k in range(3)])
                     for c in outlines]
    for i, lab in enumerate(labels):
        tri = [[pv[3 * i + k].X, pv[3 * i + k].Y, pv[3 * i + k].Z] for k in range(3)]
        assert np.allclose(_edges(tri), outline_edges[lab], rtol=1e-6, atol=1e-6)
    # one colour per class on the placed panels
    colours = {}
    for i, lab in enumerate(labels):
        col = tuple(panels.VertexColors[3 * i])
        assert colours.setdefault(lab, col) == col
    assert len(set(colours.values())) == len(colours)
    gap = r.single("MaxGap")
    assert isinstance(gap, float) and math.isfinite(gap)


def test_the_hops_answer_is_the_engines_and_every_panel_holds(solved, mesh3, moving_reference):
    """Checked against a computation of its own: the Mesh output is discretize's vertices for the
    same options, a Kabsch fit of each face's Outline onto the returned face is within the
    tolerance, the Panels are the Outlines placed that close, MaxGap is the largest of those."""
    V, F, _ = mesh3
    r = solved
    ref = moving_reference
    assert ref.stats["iterations"] > 0 and len(ref.classes) >= 2       # a mesh that moves
    gaps = check_rhino_answer(V, F, r.single("Mesh"), r.values("Labels"), r.values("Outlines"),
                              r.single("Panels"), tolerance=MOVING_TOLERANCE / 100 * diagonal(V),
                              reference=ref.vertices, max_gap=r.single("MaxGap"),
                              counts=r.values("Counts"))
    assert r.values("Labels") == ref.labels.tolist()
    assert np.allclose(gaps, ref.gaps, rtol=1e-6, atol=1e-9 * diagonal(V))


def _points(curve) -> np.ndarray:
    return np.array([[curve.Point(k).X, curve.Point(k).Y, curve.Point(k).Z] for k in range(curve.PointCount)])


def test_sheets_are_the_nested_parts_beside_the_outlines(solved, mesh3):
    V, F, _ = mesh3
    r = solved
    sheets = r.values("Sheets")
    assert sheets and all(isinstance(c, rhino3dm.PolylineCurve) and c.IsClosed for c in sheets)
    borders = [c for c in sheets if c.PointCount == 5]
    parts = [c for c in sheets if c.PointCount == 4]
    assert len(borders) + len(parts) == len(sheets) and sheets[0].PointCount == 5
    assert len(parts) == len(F)                       # every panel once
    # a sheet border, then its parts: the default sheet in the document's units (mm)
    for b in borders:
        P = _points(b)
        assert np.allclose(P[:, :2].max(0) - P[:, :2].min(0), (3210, 6000))
    # the parts are the classes' triangles, Counts[i] of class i
    outline_edges = [tuple(_edges(_points(c)[:3]).round(6)) for c in r.values("Outlines")]
    part_edges = [tuple(_edges(_points(c)[:3]).round(6)) for c in parts]
    counts = r.values("Counts")
    for e in set(outline_edges):
        assert sum(pe == e for pe in part_edges) == sum(n for n, oe in zip(counts, outline_edges) if oe == e)
    assert set(part_edges) <= set(outline_edges)
    # flat, and right of the mesh and of the Outlines
    allp = np.vstack([_points(c) for c in sheets])
    outl = np.vstack([_points(c) for c in r.values("Outlines")])
    assert np.all(allp[:, 2] == 0)
    assert allp[:, 0].min() > max(V[:, 0].max(), outl[:, 0].max())
    assert "sheets (Sheets output): %d of 3210 x 6000 mm" % len(borders) in r.single("Report")
    # each sheet's parts (the curves after its border) lie inside it, no two of them overlapping:
    # a layout that can be cut (shapely, exact)
    sheet_of, current = [], -1
    for c in sheets:
        current += c.PointCount == 5
        sheet_of.append(current)
    for k, b in enumerate(borders):
        border = Polygon(_points(b)[:4, :2])
        mine = [Polygon(_points(c)[:3, :2]) for c, s in zip(sheets, sheet_of) if s == k and c.PointCount == 4]
        assert all(border.buffer(1e-6).contains(p) for p in mine)
        assert interiors_disjoint(mine), f"parts on sheet {k + 1} overlap"


def test_sheets_are_empty_with_a_warning_when_a_panel_does_not_fit(hops, mesh3, monkeypatch):
    # the same mesh in a model in metres: panels of 333 m do not go on a 3.21 x 6 m sheet
    r = hops.solve({"Mesh": mesh3[2], **MOVING}, modelunits="Meters")
    assert r.status == 200 and r.errors == []
    assert r.values("Sheets") == [] and [t["ParamName"] for t in r.body["values"]] == OUTPUTS
    assert any("no sheet layout on 3.21 x 6 m sheets" in w for w in r.warnings)
    assert "no sheet layout" in r.single("Report") and r.values("Labels")
    # more panels than a Hops solve nests
    from equiclass.app import runner
    monkeypatch.setattr(runner, "HOPS_MAX_NESTED_PANELS", 4)
    r = hops.solve({"Mesh": mesh3[2], **MOVING}, modelunits="Centimeters")
    assert r.values("Sheets") == [] and any("equiclass nest" in w for w in r.warnings)


def test_integers_go_as_plain_digits_and_no_item_is_numpy(solved):
    for name in ("Labels", "Counts"):
        for items in solved.raw_items[name].values():
            for it in items:
                assert it["type"] == "System.Int32" and it["data"].isdigit()
    # the whole body survives a strict JSON round trip (no NaN, no numpy repr)
    json.loads(json.dumps(solved.body, allow_nan=False))


def test_report_uses_the_document_units_and_tolerance(solved):
    rep = solved.single("Report")
    assert isinstance(rep, str) and rep.isascii()
    assert "Millimeters" in rep and "mm" in rep
    assert "absolute tolerance 0.0010 mm" in rep  # as many decimals as the document tolerance


@pytest.mark.parametrize("style", ["0", "{0}", "{0;3}"])
def test_any_path_key_is_accepted(hops, mesh3, solved, style):
    mesh = mesh3[2]
    if style == "{0;3}":
        inputs = {"Mesh": {(0, 3): [mesh]}, "Tolerance": {(0, 3): [MOVING["Tolerance"]]},
                  "MaxClasses": {(0, 3): [MOVING["MaxClasses"]]}}
        r = hops.solve(inputs)
    else:
        r = hops.solve({"Mesh": mesh, **MOVING}, path_style=style)
    assert r.status == 200, r.errors
    assert r.values("Labels") == solved.values("Labels")
    assert r.values("Counts") == solved.values("Counts")


def test_empty_trees_take_the_defaults(hops, client):
    """Only a mesh connected: every other input arrives as an empty tree."""
    V, F = grid_mesh(2)
    r = hops.solve({"Mesh": rhino_mesh(V, F)})
    assert r.status == 200, r.errors
    assert len(r.values("Labels")) == len(F)
    # and without the empty trees at all (a hand-written client)
    body = hops.build_request({"Mesh": rhino_mesh(V, F)})
    body["values"] = [t for t in body["values"] if t["ParamName"] == "Mesh"]
    r2 = hops.post(body)
    assert r2.status == 200 and r2.values("Labels") == r.values("Labels")


def test_several_meshes_in_one_solve_come_back_branch_by_branch(hops, mesh3, solved):
    V2, F2 = grid_mesh(2)
    m2 = rhino_mesh(V2, F2)
    single2 = hops.solve({"Mesh": m2, **MOVING})
    # Hops: a list of meshes into the item-access Mesh input is one request per mesh, filed by
    # iteration; a grafted list keeps the branches the answers name
    posts = hops.posts
    sol = hops.run({"Mesh": [mesh3[2], m2], **MOVING})
    assert hops.posts - posts == 2 and sol.errors == []
    assert sorted(sol.tree("Labels")) == [(0,), (1,)]
    assert sol.tree("Labels")[(0,)] == solved.values("Labels")
    assert sol.tree("Labels")[(1,)] == single2.values("Labels")
    sol = hops.run({"Mesh": {(0, 0): [mesh3[2]], (0, 1): [m2]}, **MOVING})
    for name in OUTPUTS:
        assert sorted(sol.tree(name)) == [(0, 0), (0, 1)], name
    assert sol.tree("Counts")[(0, 1)] == single2.values("Counts")
    # compute_rhino3d may send a list of meshes in one request: one output branch per mesh
    r = hops.post(hops.build_request({"Mesh": [mesh3[2], m2], **MOVING}))
    assert r.status == 200, r.errors
    assert sorted(r.outputs["Labels"]) == [(0, 0), (0, 1)]
    assert r.outputs["Labels"][(0, 0)] == solved.values("Labels")
    assert r.outputs["Labels"][(0, 1)] == single2.values("Labels")
    for name in OUTPUTS:
        assert sorted(r.outputs[name]) == [(0, 0), (0, 1)]
    # or one mesh per branch, options matched by Grasshopper's longest-list rule
    r = hops.post(hops.build_request({"Mesh": {(0, 0): [mesh3[2]], (0, 1): [m2]}, **MOVING}))
    assert r.status == 200
    assert r.outputs["Counts"][(0, 1)] == single2.values("Counts")
    assert r.outputs["Labels"][(0, 0)] == solved.values("Labels")


def test_identical_solve_is_answered_from_the_cache(hops, client):
    V, F = grid_mesh(4, seed=3)
    body = hops.build_request({"Mesh": rhino_mesh(V, F), **FAST})
    data = json.dumps(body).encode()
    t0 = time.perf_counter()
    r1 = client.post("/solve", data=data, content_type="application/json")
    t1 = time.perf_counter()
    r2 = client.post("/solve", data=data, content_type="application/json")
    t2 = time.perf_counter()
    assert r1.status_code == r2.status_code == 200
    assert r1.headers["X-Equiclass-Cache"] == "miss" and r2.headers["X-Equiclass-Cache"] == "hit"
    a, b = r1.get_json(), r2.get_json()
    assert a["values"][1] == b["values"][1]          # same labels
    assert "cache" in b["values"][6]["InnerTree"]["{0}"][0]["data"]
    assert t2 - t1 < max(0.5, (t1 - t0) / 2)


def test_fixed_points_are_accepted(hops, mesh3):
    V, F, mesh = mesh3
    pts = [rhino3dm.Point3d(*V[20]), rhino3dm.Point3d(*V[30])]     # two inner vertices
    r = hops.solve({"Mesh": mesh, "Fixed": pts, **MOVING})
    assert r.status == 200, r.errors
    X, _ = mesh_arrays(r.single("Mesh"))
    assert np.array_equal(X[[20, 30]], V[[20, 30]])
    free = mesh_arrays(hops.solve({"Mesh": mesh, **MOVING}).single("Mesh"))[0]
    assert np.abs(free[[20, 30]] - V[[20, 30]]).min() > 1e-3 * diagonal(V)  # they would move


def test_a_solve_over_budget_returns_the_best_so_far_with_a_warning():
    a = create_app({"EQUICLASS_HOPS_TIME_BUDGET": 3.0})
    try:
        h = HopsEmulator(flask_transport(a.test_client()), URL)
        # thousands of different faces at a tolerance no 400 classes reach within 3 s
        V, F = grid_mesh(40, seed=1)
        inputs = {"Mesh": rhino_mesh(V, F), "Tolerance": 0.0001, "MaxClasses": 400}
        t0 = time.perf_counter()
        r = h.solve(inputs)
        took = time.perf_counter() - t0
        # the same request again finds the budget-limited answer in the cache
        t0 = time.perf_counter()
        again = h.solve(inputs)
        took_again = time.perf_counter() - t0
    finally:
        a.extensions["equiclass"].shutdown()
    assert r.status == 200, r.errors
    assert any("time budget" in w for w in r.warnings), r.warnings
    assert len(r.values("Labels")) == len(F) and r.values("Counts")
    assert took < 3.0 + 42                  # the budget, then encoding (generous: loaded machines)
    assert "cache" in again.single("Report") and again.values("Labels") == r.values("Labels")
    assert took_again < took / 2


# --------------------------------------------------------------------------------------------
# bad input: a JSON envelope with a 4xx status naming the problem, and the server keeps serving


def _item(type_, data):
    return {"type": type_, "data": data}


def _curve():
    return rhino3dm.PolylineCurve([rhino3dm.Point3d(0, 0, 0), rhino3dm.Point3d(1, 0, 0),
                                   rhino3dm.Point3d(1, 1, 0)])


def _mesh_from(points, faces, quads=None):
    m = rhino3dm.Mesh()
    for p in points:
        m.Vertices.AddPoint3d(*p)
    for f in faces:
        m.Faces.AddFace(*f)
    return m


def _bad_cases():
    V, F = grid_mesh(2)
    good = rhino_mesh(V, F)
    curve = _curve()
    curve_as_mesh = {"type": "Rhino.Geometry.Mesh", "data": json.dumps(curve.Encode())}
    garbage = _item("Rhino.Geometry.Mesh", json.dumps({"version": 10000, "archive3dm": 60,
                                                       "opennurbs": 0, "data": "AAAAAAAA"}))
    flat = _mesh_from([(0, 0, 0), (1, 0, 0), (2, 0, 0)], [(0, 1, 2)])
    quad = _mesh_from([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], [(0, 1, 2, 3)])
    nan = _mesh_from([(0, 0, 0), (1, 0, 0), (float("nan"), 1, 0)], [(0, 1, 2)])
    return [
        ("malformed JSON", None, b'{"pointer": "discretize", "values": [', 400, "not valid JSON"),
        ("not an object", None, b"[1, 2, 3]", 400, "JSON object"),
        ("unknown pointer", {"pointer": "panelize", "values": []}, None, 404, "panelize"),
        ("no pointer", {"values": []}, None, 404, "pointer"),
        ("no mesh", {"Tolerance": 1.0}, None, 400, "no mesh"),
        ("Curve for Mesh", {"Mesh": curve}, None, 400, "PolylineCurve"),
        ("Curve labelled Mesh", {"Mesh": curve_as_mesh}, None, 400, "PolylineCurve"),
        ("mesh data not JSON", {"Mesh": _item("Rhino.Geometry.Mesh", "not json")}, None, 400,
         "not JSON"),
        ("undecodable mesh", {"Mesh": garbage}, None, 400, "could not be decoded"),
        ("degenerate mesh", {"Mesh": flat}, None, 422, "zero area"),
        ("quads", {"Mesh": quad}, None, 422, "Triangulate"),
        ("NaN coordinates", {"Mesh": nan}, None, 422, "NaN"),
        ("text for a number", {"Mesh": good, "Tolerance": _item("System.String", '"abc"')}, None,
         400, "Tolerance"),
        ("fraction for an integer", {"Mesh": good, "Classes": _item("System.Double", "2.5")}, None,
         400, "whole number"),
        ("zero tolerance", {"Mesh": good, "Tolerance": 0.0}, None, 422, "Tolerance must be > 0"),
        ("classes above max", {"Mesh": good, "Classes": 9, "MaxClasses": 3}, None, 422,
         "MaxClasses"),
        ("bad point", {"Mesh": good, "Fixed": _item("Rhino.Geometry.Point3d", '{"X": 1}')}, None,
         400, "Fixed"),
    ]


@pytest.mark.parametrize("case", _bad_cases(), ids=lambda c: c[0])
def test_bad_input_gets_a_json_error_naming_the_problem(hops, client, case):
    name, inputs, raw, status, words = case
    if raw is not None:
        r = hops.post(None, raw=raw)
    elif "pointer" in inputs or "values" in inputs:
        r = hops.post(inputs)
    else:
        r = hops.solve(inputs)
    assert r.status == status, (r.status, r.errors)
    assert r.body["values"] == [] and r.errors and words in r.errors[0], r.errors
    assert not r.cacheable
    assert client.get("/health").status_code == 200


def test_one_bad_mesh_among_several_fails_only_its_branch(hops):
    V, F = grid_mesh(2)
    flat = _mesh_from([(0, 0, 0), (1, 0, 0), (2, 0, 0)], [(0, 1, 2)])
    # several meshes in one request (compute_rhino3d)
    r = hops.post(hops.build_request({"Mesh": [rhino_mesh(V, F), flat], **MOVING}))
    assert r.status == 422
    assert len(r.outputs["Labels"][(0, 0)]) == len(F) and r.outputs["Labels"][(0, 1)] == []
    assert any("mesh 1" in e and "zero area" in e for e in r.errors)
    # Hops: one request per mesh; the bad one answers its error, the good one its outputs
    sol = hops.run({"Mesh": [rhino_mesh(V, F), flat], **MOVING})
    assert [x.status for x in sol.responses] == [200, 422]
    assert len(sol.tree("Labels")[(0,)]) == len(F) and (1,) not in sol.tree("Labels")
    assert any("zero area" in e for e in sol.errors)


def test_limits_on_request_size_and_face_count():
    a = create_app({"MAX_CONTENT_LENGTH": 20_000, "EQUICLASS_MAX_FACES": 40})
    try:
        c = a.test_client()
        h = HopsEmulator(flask_transport(c), URL)
        V, F = grid_mesh(5)            # 50 faces > 40
        r = h.solve({"Mesh": rhino_mesh(V, F)})
        assert r.status == 413 and "at most 40" in r.errors[0]
        V, F = grid_mesh(30)           # a body far above 20 kB
        r = h.solve({"Mesh": rhino_mesh(V, F)})
        assert r.status == 413 and "larger than this server accepts" in r.errors[0]
        assert c.get("/health").status_code == 200
    finally:
        a.extensions["equiclass"].shutdown()


def test_the_emulator_catches_what_hops_would_choke_on():
    """The emulator is strict where Hops is: a float in an Int32 item, HTML, unknown outputs."""
    from hops_emulator import goo_from_resthopper
    with pytest.raises(HopsFailure):
        goo_from_resthopper({"type": "System.Int32", "data": "3.0"}, "Integer")
    with pytest.raises(HopsFailure):
        goo_from_resthopper({"type": "System.Drawing.Color", "data": "1"}, "Colour")
    h = HopsEmulator(lambda *a: (200, "application/json",
                                 json.dumps(component_description()).encode()), URL)
    h.connect()
    with pytest.raises(HopsFailure):
        h.decode_response(500, b"<html>Internal Server Error</html>")
    with pytest.raises(HopsFailure):
        h.decode_response(200, json.dumps({"values": [{"ParamName": "Offcuts", "InnerTree": {}}]
                                           }).encode())
