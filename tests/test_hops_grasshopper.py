"""The server as Grasshopper's Hops component really drives it (compute.rhino3d ``src/hops`` at
b826c51, modelled in ``hops_emulator``): one request per iteration with the input's real paths,
the answer's paths used as given for grafted trees, Number outputs read with ``double.Parse`` in
the PC's culture, Text outputs through ``Regex.Unescape``, "Cache On Server" unticked, and the
Polylines component naming a bad curve by its branch and index."""
from __future__ import annotations

import json

import numpy as np
import pytest
import rhino3dm

from equiclass.app import create_app
from equiclass.app.hops import encode_item
from hops_emulator import (
    CULTURES,
    HopsEmulator,
    HopsFailure,
    _iterations,
    dotnet_parse,
    flask_transport,
    goo_from_resthopper,
    grid_mesh,
    regex_unescape,
    resthopper_object,
    rhino_mesh,
)

URL = "http://127.0.0.1:8750/discretize"
FAST = {"Tolerance": 1.0, "MaxClasses": 4}


@pytest.fixture(scope="module")
def app():
    a = create_app({"EQUICLASS_HOPS_TIME_BUDGET": 20.0})
    yield a
    a.extensions["equiclass"].shutdown()


@pytest.fixture
def hops(app):
    h = HopsEmulator(flask_transport(app.test_client()), URL)
    h.connect()
    return h


@pytest.fixture(scope="module")
def meshes():
    """Three meshes told apart by their face counts (8, 18, 32)."""
    return [rhino_mesh(*grid_mesh(n)) for n in (2, 3, 4)]


def _single(app, mesh):
    """Labels and Counts of one mesh solved alone."""
    h = HopsEmulator(flask_transport(app.test_client()), URL)
    r = h.solve({"Mesh": mesh, **FAST})
    assert r.status == 200, r.errors
    return r.values("Labels"), r.values("Counts")


# --------------------------------------------------------------------------------------------
# trees: one request per iteration, each answered at its own path


def test_a_grafted_list_of_meshes_keeps_one_branch_per_mesh(app, hops, meshes):
    """Graft a list of three meshes: {0;0}, {0;1}, {0;2}.  Hops sends three requests, each mesh
    at its own path, and, the input having several branches, files each answer at the paths the
    answer gives (RD:586-628): every output must keep one branch per mesh."""
    sol = hops.run({"Mesh": {(0, i): [m] for i, m in enumerate(meshes)}, **FAST})
    assert len(sol.requests) == hops.posts == 3 and sol.errors == []
    for i, body in enumerate(sol.requests):
        mesh_tree = next(t for t in body["values"] if t["ParamName"] == "Mesh")["InnerTree"]
        assert list(mesh_tree) == ["{0;%d}" % i] and len(mesh_tree["{0;%d}" % i]) == 1
        # the server answers the mesh at its own path
        assert all(list(t["InnerTree"]) == ["{0;%d}" % i] for t in sol.responses[i].body["values"])
    for name in ("Labels", "Counts", "Outlines", "Mesh", "MaxGap", "Report", "Sheets"):
        assert sorted(sol.tree(name)) == [(0, 0), (0, 1), (0, 2)], name
    for i, m in enumerate(meshes):
        labels, counts = _single(app, m)
        assert sol.tree("Labels")[(0, i)] == labels and len(labels) == len(m.Faces)
        assert sol.tree("Counts")[(0, i)] == counts
        assert len(sol.tree("Mesh")[(0, i)][0].Faces) == len(m.Faces)


def test_an_ungrafted_list_of_meshes_is_one_request_per_mesh(app, hops, meshes):
    """A flat list of meshes into the item-access Mesh input: one request per mesh, each with
    the list's only path {0}; Hops files iteration i's answer at {i} (the single branch's last
    element becomes DA.Iteration)."""
    sol = hops.run({"Mesh": meshes[:2], **FAST})
    assert hops.posts == 2 and sol.errors == []
    for body in sol.requests:
        mesh_tree = next(t for t in body["values"] if t["ParamName"] == "Mesh")["InnerTree"]
        assert list(mesh_tree) == ["{0}"] and len(mesh_tree["{0}"]) == 1
    assert sorted(sol.tree("Labels")) == [(0,), (1,)]
    for i, m in enumerate(meshes[:2]):
        assert sol.tree("Labels")[(i,)] == _single(app, m)[0]


def test_a_single_mesh_is_answered_at_its_own_path(hops, meshes):
    for path in ((0, 1), (2,), (0, 0, 3)):
        r = hops.solve({"Mesh": {path: [meshes[0]]}, **FAST})
        assert r.status == 200, r.errors
        for name in r.outputs:
            assert list(r.outputs[name]) == [path], (name, path)
    # an old Hops path "0" is the path {0}
    r = hops.solve({"Mesh": meshes[0], **FAST}, path_style="0")
    assert all(list(r.outputs[n]) == [(0,)] for n in r.outputs)


def test_grafted_options_go_with_their_mesh(app, hops, meshes):
    """Grafted meshes and a grafted MaxClasses of the same shape: iteration i sends branch i of
    both, each at its own path."""
    m = rhino_mesh(*grid_mesh(4, seed=3))
    sol = hops.run({"Mesh": {(0, 0): [m], (0, 1): [m]}, "Tolerance": 0.1,
                    "MaxClasses": {(0, 0): [1], (0, 1): [6]}})
    assert hops.posts == 2 and sol.errors == []
    sent = [next(t for t in b["values"] if t["ParamName"] == "MaxClasses")["InnerTree"]
            for b in sol.requests]
    assert sent == [{"{0;0}": [{"type": "System.Int32", "data": "1"}]},
                    {"{0;1}": [{"type": "System.Int32", "data": "6"}]}]
    assert len(sol.tree("Counts")[(0, 0)]) == 1 < len(sol.tree("Counts")[(0, 1)]) <= 6


def test_the_emulator_sends_no_request_hops_would_not(hops, meshes):
    with pytest.raises(HopsFailure, match="one request per iteration"):
        hops.solve({"Mesh": meshes[:2]})
    with pytest.raises(HopsFailure, match="one request per iteration"):
        hops.solve({"Mesh": {(0, 0): [meshes[0]], (0, 1): [meshes[1]]}})
    with pytest.raises(HopsFailure, match="failed to collect data"):
        hops.run({"Tolerance": 1.0})                         # no mesh: Grasshopper does not solve
    assert hops.posts == 0


def test_the_emulator_iterates_as_grasshopper_does():
    """Longest list over item access inputs, branch by branch; list inputs whole."""
    t = {"A": {(0,): [1, 2, 3]}, "B": {(0,): [10]}, "L": {(0,): [5, 6]}}
    acc = {"A": "item", "B": "item", "L": "list"}
    assert _iterations(t, acc) == [{"A": (0, 0), "B": (0, 0), "L": (0, 0)},
                                   {"A": (0, 1), "B": (0, 0), "L": (0, 0)},
                                   {"A": (0, 2), "B": (0, 0), "L": (0, 0)}]
    t = {"A": {(0, 0): [1], (0, 1): [2, 3]}, "B": {(0,): [10]}}
    assert _iterations(t, {"A": "item", "B": "item"}) == [
        {"A": (0, 0), "B": (0, 0)}, {"A": (1, 0), "B": (0, 0)}, {"A": (1, 1), "B": (0, 0)}]


# --------------------------------------------------------------------------------------------
# "Cache On Server" unticked


def test_cache_on_server_unticked_solves_again_from_the_cached_result(app):
    h = HopsEmulator(flask_transport(app.test_client()), URL)
    V, F = grid_mesh(5, seed=11)
    inputs = {"Mesh": rhino_mesh(V, F), "Tolerance": 0.5, "MaxClasses": 12}
    solver = app.extensions["equiclass"].solver
    first = h.solve(inputs)
    assert first.status == 200 and "cache" not in first.single("Report")
    again = h.solve(inputs)                                  # ticked: answered from the cache
    assert "answered from the server's cache" in again.single("Report")
    warm = solver.warm_starts
    fresh = h.solve(inputs, cachesolve=False)                # unticked: solved again ...
    assert fresh.status == 200 and fresh.errors == []
    assert "answered from the server's cache" not in fresh.single("Report")
    assert solver.warm_starts == warm + 1                    # ... from the cached result
    assert fresh.values("Labels") == first.values("Labels")
    # the component's own memory cache is another thing: run() with it on sends nothing twice
    h.run(inputs, cache_on_server=False)
    n = h.posts
    h.run(inputs, cache_on_server=False)
    assert h.posts == n


# --------------------------------------------------------------------------------------------
# numbers that read the same in every culture


def test_the_dotnet_parse_model_reads_as_dotnet_does():
    """Facts of double.Parse(s) (NumberStyles.Float | AllowThousands) and int.Parse(s) in a
    culture, from dotnet/runtime Number.Parsing.cs."""
    assert dotnet_parse("9.68728696613681", "en-US") == 9.68728696613681
    assert dotnet_parse("9.68728696613681", "de-DE") == 968728696613681.0    # '.' groups digits
    assert dotnet_parse("1.2.3", "de-DE") == 123.0                          # group sizes unchecked
    assert dotnet_parse("9,5", "de-DE") == 9.5 and dotnet_parse("9,5", "en-US") == 95.0
    for culture in ("fr-FR", "fr-FR-nls", "sv-SE"):
        with pytest.raises(HopsFailure):
            dotnet_parse("9.68728696613681", culture)                       # '.' is nothing there
    assert dotnet_parse("1 304,5", "fr-FR") == 1304.5                       # a space for U+202F
    assert dotnet_parse("1\u00a0304,5", "fr-FR-nls") == 1304.5
    assert dotnet_parse("-25E-1", "sv-SE") == -2.5                          # '-' for U+2212
    assert dotnet_parse("1e5", "de-DE") == 1e5 and dotnet_parse(" 7 ", "de-DE") == 7.0
    for bad in (".", "1ex", "e5", "", "NaN", "0x10", "1_0", "1.5.", "--1"):
        with pytest.raises(HopsFailure):
            dotnet_parse(bad, "en-US")
    for data in ("3.0", "3,5", "1.000"):                 # int.Parse takes no point nor groups
        with pytest.raises(HopsFailure):
            goo_from_resthopper({"type": "System.Int32", "data": data}, "Integer", "de-DE")


@pytest.mark.parametrize("culture", sorted(CULTURES))
def test_number_outputs_read_the_same_in_every_culture(hops, meshes, culture):
    r = hops.solve({"Mesh": meshes[1], **FAST})
    item = r.raw_items["MaxGap"]["{0}"][0]
    want = json.loads(item["data"])                 # what JSON and compute_rhino3d clients read
    assert isinstance(want, (int, float)) and want == float(item["data"]) > 0
    hops.culture = culture
    got = hops.decode_response(r.status, json.dumps(r.body).encode())
    assert got.single("MaxGap") == want
    # and any double, not just this one
    rng = np.random.default_rng(5)
    for x in np.concatenate([rng.uniform(0, 10, 50), 10.0 ** rng.uniform(-300, 300, 50),
                             [0.0, 1.0, 1234567.125, 5e-324, 1.7976931348623157e308, -0.5]]):
        data = encode_item("Number", float(x))["data"]
        assert dotnet_parse(data, culture) == float(x) == float(data) == json.loads(data)


def test_number_text_has_no_decimal_point():
    assert [encode_item("Number", x)["data"] for x in (9.68728696613681, 0.05, 3.0, 1e16, -2.5)] == \
        ["968728696613681E-14", "5E-2", "3", "1E16", "-25E-1"]


# --------------------------------------------------------------------------------------------
# text through Regex.Unescape


def test_the_regex_unescape_model_is_dotnets():
    assert regex_unescape(r"{a\nb\t\\c\"d\u00e9\x41\101}") == '{a\nb\t\\c"d\u00e9AA}'
    assert regex_unescape("{caf\u00e9 \\{x\\}}") == "{caf\u00e9 {x}}"   # no Latin-1 round trip
    for bad in (r"{\q}", r"{\_}", r"{\u12}", r"{\xZ1}"):
        with pytest.raises(HopsFailure):
            regex_unescape(bad)


@pytest.mark.parametrize("text", ["{1,2}\\n is a line break", " {C:\\temp\\x}", "{\\}",
                                  "plain \\ text", "{ok}"])
def test_text_outputs_arrive_as_written(text):
    """Hops runs Regex.Unescape on a Text item that starts with '{' after Trim() and holds a
    backslash; the server's Text items come back as written either way."""
    item = encode_item("Text", text)
    assert goo_from_resthopper(item, "Text") == text


# --------------------------------------------------------------------------------------------
# what the emulator sends


def test_geometry_blobs_say_the_archive_version_they_were_written_with(meshes):
    enc = json.loads(resthopper_object(meshes[0])["data"])
    assert enc == meshes[0].Encode() and enc["archive3dm"] == 60     # rhino3dm writes version 6
    from fuzz_bodies import targets
    blob = targets()["hops"][2]["values"][0]["InnerTree"]["{0}"][0]["data"]
    assert blob[next(iter(blob))]["archive3dm"] == 60


# --------------------------------------------------------------------------------------------
# the Polylines component names a bad curve by branch and index


def test_polylines_errors_name_the_branch_and_the_index(app):
    h = HopsEmulator(flask_transport(app.test_client()), "http://127.0.0.1:8750/discretize_polylines")
    V, F = grid_mesh(2)
    P = [rhino3dm.Point3d(*p) for p in V.tolist()]
    closed = [rhino3dm.PolylineCurve([P[a], P[b], P[c], P[a]]) for a, b, c in F.tolist()]
    open_ = rhino3dm.PolylineCurve([P[0], P[1], P[4]])
    r = h.solve({"Polylines": {(0, 0): closed[:4], (0, 1): [open_] + closed[4:]}})
    assert r.status == 422 and r.body["values"] == []
    assert "Polylines input {0;1}[0]" in r.errors[0] and "open" in r.errors[0], r.errors
    assert "item 4" not in r.errors[0]
    arc = rhino3dm.Circle(rhino3dm.Point3d(0, 0, 0), 1.0).ToNurbsCurve()
    r = h.solve({"Polylines": {(0, 0): closed[:4], (0, 1): closed[4:6] + [arc]}})
    assert r.status == 422 and "Polylines input {0;1}[2]" in r.errors[0], r.errors
    r = h.solve({"Polylines": {(0, 0): closed[:4], (1, 3): [closed[2]] + closed[4:]}})
    assert r.status == 422 and "{0;0}[2] and {1;3}[0]" in r.errors[0], r.errors


# --------------------------------------------------------------------------------------------
# what Grasshopper shows of the outputs


@pytest.mark.parametrize("endpoint", ["discretize", "discretize_polylines"])
def test_the_component_description_says_what_the_outputs_hold(app, endpoint):
    """Hops builds outputs from Name, Nickname and ParamType only (IoParamSchema has no
    Description): the hints a designer needs are in the component's Description."""
    h = HopsEmulator(flask_transport(app.test_client()), f"http://127.0.0.1:8750/{endpoint}")
    d = h.connect()
    text = d.raw["Description"]
    for hint in ("Labels[f] = the class of face f", "Outlines[i] = class i's panel",
                 "Counts[i] = the number of panels of class i", "Panels = the class panels placed",
                 "MaxGap = the largest gap", "in model units", "Sheets = the panels nested"):
        assert hint in text, hint
    assert all(o["Name"] in text for o in d.outputs)
