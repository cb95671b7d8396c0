"""What the Rhino command bakes, and where, decided outside Rhino.

The command (``plugin/equiclass_discretize.py``) needs RhinoCommon; every decision it makes that does
not lives in ``plugin/equiclass_transport.py`` and is checked here: which parent layer each mesh's
results go to (and whose results a re-run may delete), which layers a re-run leaves stale, which
faces each class mesh drops, the server address and its errors.  The same cases run again under a
real CPython 3.9 (the interpreter Rhino 8 embeds) when the machine has one.
"""
from __future__ import annotations

import ast
import json
import subprocess
import uuid

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plugin_support import PLUGIN, python39

# isort: split
import equiclass_transport as transport  # noqa: E402  (plugin_support put the plugin on sys.path)

A, B, C = (str(uuid.UUID(int=i)) for i in (1, 2, 3))


# ------------------------------------------------------------------------------------------------
# which parent layer, whose results

def test_names_and_unnamed_meshes_get_their_own_parent_layers():
    assert transport.choose_bases([(A, "membrane"), (B, None), (C, "")], {}) == \
        ["membrane", "mesh01", "mesh02"]
    # names made valid layer names, as the .3dm writer makes them
    assert transport.choose_bases([(A, "roof::north"), (B, "(roof)\t")], {}) == ["roof_north", "roof"]
    # two meshes of one name in one run, told apart without regard to case
    assert transport.choose_bases([(A, "Roof"), (B, "roof"), (C, "ROOF")], {}) == \
        ["Roof", "roof_2", "ROOF_3"]


def test_a_rerun_on_another_unnamed_mesh_leaves_the_first_meshes_results_alone():
    # run 1 baked unnamed mesh A under mesh01; run 2 selects only the unnamed mesh B
    owners = transport.owners_by_base([("mesh01::panels", A), ("mesh01::classes::C00", A)])
    assert transport.choose_bases([(B, None)], owners) == ["mesh02"]
    # and A's own re-run lands where its results are, whatever the selection order
    assert transport.choose_bases([(B, None), (A, None)], owners) == ["mesh02", "mesh01"]


def test_results_of_unknown_origin_are_never_taken_over():
    # objects with equiclass user strings but no source Id: an earlier version, a converted .3dm
    owners = transport.owners_by_base([("membrane::panels", "")])
    assert transport.choose_bases([(A, "membrane")], owners) == ["membrane_2"]
    # a layer of that name holding no results (e.g. the one the mesh itself is on) is reused
    assert transport.choose_bases([(A, "membrane")], transport.owners_by_base([])) == ["membrane"]
    # parent layers compare without regard to case, as Rhino compares them
    owners = transport.owners_by_base([("Membrane::outlines", B)])
    assert transport.choose_bases([(A, "MEMBRANE")], owners) == ["MEMBRANE_2"]


def test_who_baked_an_object():
    assert transport.owner_of({transport.SOURCE_KEY: A.upper(), "class": "C00"}) == A
    assert transport.owner_of({"equiclass.labels": "[0]"}) == ""
    assert transport.owner_of({"class": "C03", "quantity": "4"}) == ""
    assert transport.owner_of({"sheet": "sheet_001"}) == ""
    assert transport.owner_of({"material": "glass"}) is None and transport.owner_of({}) is None
    assert transport.owners_by_base([("a::b::c", A), ("A", B), ("x", None)]) == {"a": {A, B}}


names = st.one_of(st.none(), st.sampled_from(["", "a", "A", "roof", "Roof", "a_2", "mesh01", "m::x"]))
ids = st.sampled_from([A, B, C, str(uuid.UUID(int=4))])


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(ids, names), min_size=1, max_size=6, unique_by=lambda s: s[0]),
       st.dictionaries(st.sampled_from(["a", "a_2", "roof", "roof_2", "mesh01", "mesh02", "m_x"]),
                       st.sets(st.one_of(ids, st.just("")), min_size=1, max_size=2), max_size=5))
def test_a_run_never_lands_on_another_meshes_results(sources, owners):
    bases = transport.choose_bases(sources, owners)
    assert len(bases) == len(sources)
    assert len({transport.layer_key(b) for b in bases}) == len(bases)  # unique, ignoring case
    for (sid, name), base in zip(sources, bases):
        assert owners.get(transport.layer_key(base), set()) <= {sid}
        stem = transport.clean_layer_name(name) or "mesh"
        assert base.startswith(stem) and "::" not in base
    assert transport.choose_bases(sources, owners) == bases  # the same document, the same answer


# ------------------------------------------------------------------------------------------------
# what a re-run leaves behind

def test_only_the_class_layers_the_new_result_lost_are_stale():
    layers = {"membrane": 1,                    # the user's layer, holding the source mesh
              "membrane::panels": 0, "membrane::classes": 0, "membrane::outlines": 0,
              "membrane::labels": 0, "membrane::nesting": 0,
              "membrane::classes::C00": 0, "membrane::classes::C01": 0, "membrane::classes::C02": 0,
              "membrane::classes::C03": 2,      # objects the user put there stay, with their layer
              "membrane::notes": 0}             # not a result layer
    used = all_paths(transport.layer_paths("Membrane", 2))  # case differs: the same layers to Rhino
    assert transport.stale_layers(layers, {"membrane"}, used) == ["membrane::classes::C02"]


def all_paths(paths):
    return [p for v in paths.values() for p in (v if isinstance(v, list) else [v])]


def test_a_renamed_mesh_leaves_all_its_old_result_layers():
    layers = {"old": 0, "old::panels": 0, "old::classes": 0, "old::classes::C00": 0,
              "old::classes::C01": 0, "old::outlines": 0, "old::labels": 0, "old::nesting": 0,
              "old::mine": 0, "new::panels": 0}
    stale = transport.stale_layers(layers, {"old"}, all_paths(transport.layer_paths("new", 1)))
    assert stale == ["old::classes::C00", "old::classes::C01", "old::classes", "old::labels",
                     "old::nesting", "old::outlines", "old::panels"]  # deepest first
    # a result layer with something left below it stays
    layers["old::classes::C01"] = 3
    assert "old::classes" not in transport.stale_layers(layers, {"old"})
    assert transport.stale_layers(layers, set()) == []


# ------------------------------------------------------------------------------------------------
# the class meshes

@settings(max_examples=100, deadline=None)
@given(st.integers(1, 6).flatmap(lambda k: st.tuples(st.just(k), st.lists(st.integers(0, k - 1),
                                                                           max_size=300))))
def test_the_faces_each_class_mesh_drops(case):
    k, labels = case
    by_class = transport.faces_by_class(labels, k)
    for i in range(k):
        drop = transport.faces_to_drop(labels, i)
        assert drop == sorted(drop)
        assert set(drop).isdisjoint(by_class[i])
        assert sorted(drop + by_class[i]) == list(range(len(labels)))
        # deleting them leaves the class's faces in face order: equiclass.faces of the class mesh
        kept = [f for f in range(len(labels)) if f not in set(drop)]
        assert kept == by_class[i]


# ------------------------------------------------------------------------------------------------
# the server's address

def test_addresses():
    assert transport.server_root("127.0.0.1:8750") == "http://127.0.0.1:8750"
    assert transport.server_root("http://localhost:8750/discretize") == "http://localhost:8750"
    assert transport.server_root(" https://[::1]:9000/ ") == "https://[::1]:9000"
    assert transport.server_root(None) == transport.DEFAULT_URL
    for bad in ("ftp://x", "http://localhost:87a0", "http://", "http://my host:8750", "http://:8750"):
        with pytest.raises(transport.BadAddress, match="not a server address"):
            transport.server_root(bad)
    e = transport.BadAddress("x")
    assert isinstance(e, transport.TransportError) and isinstance(e, ValueError)


def test_where_the_address_comes_from():
    env = {"EQUICLASS_URL": "127.0.0.1:8751"}
    assert transport.resolve_server_url(None, {}) == (transport.DEFAULT_URL, "the default")
    assert transport.resolve_server_url("", env) == ("http://127.0.0.1:8751",
                                                     "the environment variable EQUICLASS_URL")
    assert transport.resolve_server_url("http://10.0.0.5:8750/x", env) == ("http://10.0.0.5:8750",
                                                                          "the Server option")
    with pytest.raises(transport.BadAddress) as e:
        transport.resolve_server_url(None, {"EQUICLASS_URL": "htp:/127.0.0.1"})
    assert "EQUICLASS_URL" in str(e.value) and "Server option" in str(e.value)
    with pytest.raises(transport.BadAddress, match="the Server option"):
        transport.resolve_server_url("http://host:port", env)


def test_a_malformed_address_is_a_transport_error_not_a_traceback():
    # what the command catches: check_server and solve refuse it as a TransportError, at once
    with pytest.raises(transport.TransportError, match="not a server address"):
        transport.check_server("http://localhost:87a0")
    with pytest.raises(transport.TransportError, match="not a server address"):
        transport.solve_in_background('{"data": "x"}', {}, "ftp://nowhere")


def test_the_request_asks_for_the_extra_layers_in_the_documents_units():
    assert transport.fetch_url("127.0.0.1:8750") == "http://127.0.0.1:8750/equiclass/discretize"
    assert transport.fetch_url("127.0.0.1:8750", "Millimeters", ("labels", "nesting")) == \
        "http://127.0.0.1:8750/equiclass/discretize?layers=labels%2Cnesting&units=Millimeters"
    with pytest.raises(ValueError, match="unknown layers"):
        transport.fetch_url(transport.DEFAULT_URL, None, ("sheets",))


def test_refused_objects_are_reported_not_counted():
    assert transport.failure_lines("membrane", []) == []
    (line,) = transport.failure_lines("membrane", ["the mesh of C03"] + ["x"] * 9)
    assert "membrane" in line and "10" in line and "the mesh of C03" in line and "incomplete" in line


def test_the_layers_of_an_answer_are_checked():
    ok = transport._layers({"labels": {"color": [0, 90, 160, 255], "objects": [
        {"kind": "dot", "text": "C00-001", "point": [1, 2, 3], "name": "C00-001",
         "user": {"face": 0}, "geometry_user": {}}]}, "warnings": ["w"]})
    assert ok["labels"]["color"] == (0, 90, 160, 255) and ok["warnings"] == ["w"]
    assert ok["labels"]["objects"][0]["point"] == (1.0, 2.0, 3.0)
    assert ok["labels"]["objects"][0]["user"] == {"face": "0"}
    assert transport._layers(None) == {"warnings": []}
    for bad in ({"labels": {"objects": [{"kind": "mesh"}]}},
                {"nesting": {"objects": [{"kind": "polyline", "points": [[0, 0]]}]}},
                {"labels": {"objects": [{"kind": "dot", "point": [0, 0, 0]}]}}, []):
        with pytest.raises(transport.ProtocolError):
            transport._layers(bad)


# ------------------------------------------------------------------------------------------------
# the command itself, read as source: the calls the review found wrong stay right

def _calls(tree, attr):
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)
            and n.func.attr == attr]


def test_the_command_uses_the_calls_that_work_on_hidden_layers_and_checks_every_add():
    source = (PLUGIN / "equiclass_discretize.py").read_text(encoding="utf-8")
    tree = ast.parse(source, feature_version=(3, 9))
    # object deletions ignore hidden / locked modes: Delete(obj, quiet, ignoreModes)
    deletes = [c for c in _calls(tree, "Delete") if "Objects" in ast.unparse(c.func)]
    assert deletes and all(len(c.args) == 3 and ast.unparse(c.args[2]) == "True" for c in deletes)
    # every AddMesh / AddCurve / AddTextDot result goes through the Guid check
    adds = [c for a in ("AddMesh", "AddCurve", "AddTextDot") for c in _calls(tree, a)]
    checked = [a for c in _calls(tree, "_check") for a in ast.walk(c) if isinstance(a, ast.Call)]
    assert len(adds) == 3 and all(a in checked for a in adds)
    # class meshes: one DeleteFaces call with the faces computed in Python, no per-face loop
    (fn,) = [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == "class_mesh"]
    assert not [n for n in ast.walk(fn) if isinstance(n, (ast.For, ast.While, ast.comprehension))]
    assert "transport.faces_to_drop" in ast.unparse(fn) and len(_calls(fn, "DeleteFaces")) == 1
    assert "CommitChanges" not in source
    assert any(isinstance(n, ast.Import) and any(a.name == "System.Drawing" for a in n.names)
               for n in tree.body)
    assert "FindByUserString" in source and transport.SOURCE_KEY == "equiclass.source"


# ------------------------------------------------------------------------------------------------
# the same decisions under CPython 3.9

CASES = [
    ["choose_bases", [[A, "membrane"], [B, None], [C, ""]], {}],
    ["choose_bases", [[B, None], [A, None]], {"mesh01": [A]}],
    ["choose_bases", [[A, "Membrane"]], {"membrane": [""]}],
    ["stale_layers", {"m::classes::C00": 0, "m::classes::C01": 0, "m::panels": 0, "m::x": 0}, ["m"],
     ["m::classes::C00", "m::panels"]],
    ["faces_to_drop", [0, 2, 1, 2, 0, 2], 2],
    ["owner_of", {"equiclass.source": A.upper()}],
    ["owner_of", {"equiclass.stats": "{}"}],
    ["clean_layer_name", "\t(roof::north)"],
    ["server_root", "localhost:8751/discretize"],
    ["server_root", "http://localhost:87a0"],
    ["resolve_server_url", None, {"EQUICLASS_URL": "no such thing://"}],
    ["resolve_server_url", "", {"EQUICLASS_URL": "127.0.0.1:9000"}],
    ["fetch_url", "127.0.0.1:8750", "Meters", ["labels"]],
    ["failure_lines", "m", ["the outline of C01"]],
    ["class_colors", 3],
    ["choose_bases", [[A, "membrane"]], {"membrane": [A], "membrane_2": [A]}, False],
    ["choose_bases", [[A, "membrane"]], {"membrane": [A], "membrane_2": [A]}, True, {A: "membrane_2"}],
    ["previous_run", [A, B, C], ["x", [B.upper()]]],
    ["previous_run", [A, B], None],
    ["read_run_record", '{"base": "roof", "ids": ["X"]}'],
    ["meshing_summary", "Fast", {"RefineAngle": 0.0, "MaximumEdgeLength": 12.5}],
    ["labels_setting_key", 100000],
    ["polygon_area", [[0, 0, 0], [2, 0, 0], [2, 1, 0], [0, 1, 0], [0, 0, 0]]],
    ["polygon_centroid", [[0, 0, 0], [4, 0, 0], [4, 1, 0], [1, 1, 0], [1, 3, 0], [0, 3, 0]]],
    ["geometry_options", False, True],
    ["geometry_options", True, True],
    ["flips_line", {"flips": 12, "classes_without_flips": 2}],
    ["flips_line", {"flips": 0}],
    ["flips_line", {"classes": 3}],
]

RUNNER = '''
import json
def run(t, cases):
    out = []
    for name, *args in cases:
        if name == "choose_bases":
            args = [[tuple(s) for s in args[0]], {k: set(v) for k, v in args[1].items()}] + args[2:]
        if name == "previous_run" and args[1] is not None:
            args = [args[0], (args[1][0], set(i.lower() for i in args[1][1]))]
        if name == "stale_layers":
            args = [args[0], set(args[1]), args[2]]
        try:
            value = getattr(t, name)(*args)
            out.append({"value": [sorted(v) if isinstance(v, set) else list(v) if isinstance(v, tuple)
                                  else v for v in value]
                        if isinstance(value, (list, tuple)) else value})
        except Exception as e:
            out.append({"error": type(e).__name__, "message": str(e)})
    return json.loads(json.dumps(out))
'''


def run_cases():
    scope = {}
    exec(RUNNER, scope)
    return scope["run"](transport, CASES)


def test_the_cases_give_what_the_tests_above_say():
    got = run_cases()
    assert got[0]["value"] == ["membrane", "mesh01", "mesh02"]
    assert got[1]["value"] == ["mesh02", "mesh01"]
    assert got[2]["value"] == ["Membrane_2"]
    assert got[3]["value"] == ["m::classes::C01"]
    assert got[4]["value"] == [0, 2, 4]
    assert got[5]["value"] == A and got[6]["value"] == ""
    assert got[7]["value"] == "roof_north"
    assert got[8]["value"] == "http://localhost:8751"
    assert got[9]["error"] == "BadAddress"
    assert got[10]["error"] == "BadAddress" and "EQUICLASS_URL" in got[10]["message"]
    assert got[11]["value"] == ["http://127.0.0.1:9000", "the environment variable EQUICLASS_URL"]
    assert got[15]["value"] == ["membrane_3"] and got[16]["value"] == ["membrane_2"]
    assert got[17]["value"] == [B] and got[18]["value"] == [A, B]
    assert got[19]["value"] == ["roof", ["x"]]
    assert got[20]["value"] == "render mesh settings 'Fast': max angle off, max edge length 12.5"
    assert got[21]["value"] == ["labels_large", False]
    assert got[22]["value"] == 2.0
    # an L of area 4 + 2: centroid ((4 * 2 + 2 * 0.5) / 6, (4 * 0.5 + 2 * 2) / 6)
    assert got[23]["value"] == pytest.approx([1.5, 1.0, 0.0])
    # Flips: sent alone; with Polygons not sent, and said why
    assert got[24]["value"] == [{"flips": True}, None]
    assert got[25]["value"][0] == {"polygons": True}
    assert "Flips applies to triangle meshes" in got[25]["value"][1]
    assert got[26]["value"].startswith("  edge flips: 12 edges flipped (2 classes without flips)")
    assert "none paid" in got[27]["value"] and got[28]["value"] is None


def test_the_same_under_python39():
    found = python39()
    if found is None:
        pytest.skip("no CPython 3.9 on this machine (set PYTHON39 to one): the plugin's pure-Python "
                    "parts were not run under 3.9")
    cmd, env = found
    script = ("import json, sys\nsys.path.insert(0, sys.argv[1])\nimport equiclass_transport as t\n"
              + RUNNER + "\nprint(sys.version_info[:2])\n"
              "print(json.dumps(run(t, json.loads(sys.stdin.read()))))\n")
    p = subprocess.run(cmd + ["-c", script, str(PLUGIN)], input=json.dumps(CASES), capture_output=True,
                       text=True, timeout=60, env=env)
    assert p.returncode == 0, p.stderr
    version, answer = p.stdout.splitlines()
    assert version == "(3, 9)"
    assert json.loads(answer) == run_cases()


def test_keep_and_replace_choose_their_parent_layers():
    owners = transport.owners_by_base([("membrane::panels", A), ("membrane_2::panels", A)])
    # Replace: back where the previous run was (membrane_2), not the first free name
    assert transport.choose_bases([(A, "membrane")], owners, preferred={A: "membrane_2"}) == ["membrane_2"]
    # Keep: the mesh's own results count as taken, the new ones go beside them
    assert transport.choose_bases([(A, "membrane")], owners, reuse_own=False) == ["membrane_3"]
    # a renamed mesh goes to its new name (the old layers are purged when left empty)
    assert transport.choose_bases([(A, "roof")], owners, preferred={A: "membrane_2"}) == ["roof"]
    assert transport.choose_bases([(A, None)], transport.owners_by_base([("mesh03::panels", A)]),
                                  preferred={A: "mesh03"}) == ["mesh03"]
    # a previous layer another mesh has taken meanwhile is not used
    owners = transport.owners_by_base([("membrane_2::panels", B)])
    assert transport.choose_bases([(A, "membrane")], owners, preferred={A: "membrane_2"}) == ["membrane"]


def test_the_record_of_a_run_names_exactly_its_objects():
    ids = [str(uuid.UUID(int=i)).upper() for i in (7, 8)]
    record = transport.read_run_record(transport.run_record("roof_2", ids))
    assert record == ("roof_2", {i.lower() for i in ids})
    tagged = [ids[0].lower(), str(uuid.UUID(int=9)), ids[1]]  # 9: a copy (same user strings)
    assert transport.previous_run(tagged, record) == [ids[0].lower(), ids[1]]
    # no record (an earlier version's results) or an unreadable one: every tagged object
    for text in (None, "", "{", '{"base": 1}', "[]"):
        assert transport.previous_run(tagged, transport.read_run_record(text)) == tagged


def test_what_the_command_says_about_meshing_and_label_dots():
    line = transport.meshing_summary("Quality", {"RelativeTolerance": 0.5, "RefineAngle": 0.349066,
                                                 "Tolerance": 0.0, "MaximumEdgeLength": 250.0,
                                                 "MinimumEdgeLength": 0.0001, "GridAspectRatio": 6.0})
    assert line == ("render mesh settings 'Quality': density 0.5, max angle 20 deg, max distance, "
                    "edge to surface off, max edge length 250, min edge length 0.0001, max aspect "
                    "ratio 6")
    assert transport.labels_setting_key(transport.LABEL_DOTS_LIMIT) == ("labels", True)
    assert transport.labels_setting_key(transport.LABEL_DOTS_LIMIT + 1) == ("labels_large", False)
