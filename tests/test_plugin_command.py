"""The EquiclassDiscretize command itself, run end to end outside Rhino: against the real server, with
RhinoCommon replaced by the model in ``rhino_model.py`` (written from RhinoCommon's documentation).

What this shows: the command's own logic -- the questions, the server address and its errors, the
bake, the bookkeeping of earlier results, the refused objects -- does what the issue asks, given a
RhinoCommon that behaves as documented (hidden and locked objects survive ``Delete(obj, quiet)``, are
skipped by default searches, and so on).  What it cannot show: that Rhino behaves like the model.
"""
from __future__ import annotations

import importlib.util
import json
import re
import uuid
from pathlib import Path

import pytest

import rhino_model as rm
from answer_checks import check_answer, diagonal
from fab_checks import labels_on_their_parts
from plugin_support import PLUGIN, free_port, running_server


@pytest.fixture(scope="module")
def server():
    with running_server() as url:
        yield url


def grid(n=4, size=1000.0, skew=0.0):
    """An n x n grid on a gentle dome, triangulated (``skew``: sheared, so that the engine must
    move its vertices)."""
    vertices = [(size * (i / n + skew * (j / n) ** 2), size * j / n,
                 0.15 * size * (1 - (2 * i / n - 1) ** 2) * (1 - (2 * j / n - 1) ** 2))
                for j in range(n + 1) for i in range(n + 1)]
    faces = []
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i
            faces += [(a, a + 1, a + n + 2), (a, a + n + 2, a + n + 1)]
    return rm.Mesh(vertices, faces)


def run(doc, answers):
    """Run the command with these answers; (its result, the User with what it printed)."""
    user = rm.install(doc, answers)
    spec = importlib.util.spec_from_file_location(f"equiclass_command_{uuid.uuid4().hex}",
                                                  PLUGIN / "equiclass_discretize.py")
    command = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(command)
    return command.RunCommand(), user


def solve_answers(obj, tolerance=1.0, classes=2, extra=()):
    return [("objects", [obj]), ("number", tolerance), *extra, ("number", classes), ("enter",)]


def of_source(doc, obj):
    return [o for o in doc.Objects.objects if o.Attributes.GetUserString("equiclass.source") == str(obj.Id)]


def layer_of(doc, o):
    return doc.Layers[o.Attributes.LayerIndex].FullPath


def test_a_run_bakes_every_layer_of_the_3dm_writer(server, monkeypatch):
    monkeypatch.setenv("EQUICLASS_URL", server)
    doc = rm.Doc()
    obj = doc.Objects.add_mesh_object(grid(skew=0.3), "membrane")
    result, user = run(doc, solve_answers(obj, tolerance=0.2, classes=3))
    assert result == "success", user.lines
    paths = doc.layer_paths()
    for sub in ("panels", "classes", "outlines", "labels", "nesting"):
        assert f"membrane::{sub}" in paths
    (panels,) = doc.on("membrane::panels")
    labels = json.loads(panels.Geometry.GetUserString("equiclass.labels"))
    k = max(labels) + 1
    assert k >= 2
    classes = [p for p in paths if p.startswith("membrane::classes::")]
    assert classes == [f"membrane::classes::C{i:02d}" for i in range(k)]
    # each class mesh: the optimized mesh less the other faces, dropped in one DeleteFaces call
    for i, path in enumerate(classes):
        (m,) = doc.on(path)
        assert len(m.Geometry.faces) == labels.count(i)
        assert json.loads(m.Geometry.GetUserString("equiclass.faces")) == \
            [f for f, lab in enumerate(labels) if lab == i]
        assert [c for c in m.Geometry.calls if c[0] == "DeleteFaces"] == [("DeleteFaces", 32 - labels.count(i))]
        assert m.Geometry.vertices  # and the vertices no face uses went with them (compact)
        assert {v for f in m.Geometry.faces for v in f} == set(range(len(m.Geometry.vertices)))
    assert len(doc.on("membrane::labels")) == 32  # a dot per face
    sheets = [o for o in doc.on("membrane::nesting") if re.fullmatch(r"sheet_\d+", o.Attributes.Name)]
    assert sheets and all(isinstance(o.Geometry, rm.PolylineCurve) for o in sheets)
    # every part's label dot lies on that part (a dot on another part mislabels two panels)
    nested = doc.on("membrane::nesting")
    parts = {o.Attributes.Name: [(p.X, p.Y) for p in o.Geometry.points]
             for o in nested if isinstance(o.Geometry, rm.PolylineCurve) and o not in sheets}
    dots = [(o.Geometry.Text, o.Geometry.Point.X, o.Geometry.Point.Y)
            for o in nested if isinstance(o.Geometry, rm.TextDot) and o.Geometry.Text in parts]
    assert len(parts) == 32 and len(dots) == 32
    labels_on_their_parts(parts, dots)
    # every object added is tied to the mesh it came from; the mesh itself is untouched
    ours = [o for o in doc.Objects.objects if o is not obj]
    assert ours and all(o.Attributes.GetUserString("equiclass.source") == str(obj.Id) for o in ours)
    assert obj in doc.Objects.objects and obj.Attributes.GetUserString("equiclass.source") is None
    assert any(line.startswith("equiclass: membrane: 32 faces ->") for line in user.lines)
    # what was baked, checked against a computation of its own: the panels mesh moved, and every
    # face fits its class's outline (the outlines layer's curves) within the tolerance asked
    source = grid(skew=0.3)
    outlines = sorted((o for o in doc.on("membrane::outlines") if isinstance(o.Geometry, rm.PolylineCurve)),
                      key=lambda o: o.Attributes.Name)
    assert len(outlines) == k
    check_answer(source.vertices, source.faces, panels.Geometry.vertices, labels,
                 [[(p.X, p.Y, p.Z) for p in o.Geometry.points] for o in outlines],
                 tolerance=0.002 * diagonal(source.vertices),
                 counts=[int(o.Attributes.GetUserString("quantity")) for o in outlines],
                 max_gap=json.loads(panels.Geometry.GetUserString("equiclass.stats"))["max_gap"])


def test_a_rerun_replaces_hidden_and_locked_results_and_drops_stale_class_layers(server, monkeypatch):
    monkeypatch.setenv("EQUICLASS_URL", server)
    doc = rm.Doc()
    obj = doc.Objects.add_mesh_object(grid(), "membrane")
    assert run(doc, solve_answers(obj, tolerance=0.2, classes=3))[0] == "success"
    first = len(of_source(doc, obj))
    classes_before = [p for p in doc.layer_paths() if "::classes::" in p]
    assert len(classes_before) >= 2
    # what the docs suggest: hide and lock the class layers; hide an outline, lock a label
    for path in classes_before + ["membrane::outlines"]:
        layer = doc.Layers[doc.Layers.FindByFullPath(path, -1)]
        layer.IsVisible, layer.IsLocked = False, True
    doc.on("membrane::labels")[0].locked = True
    hidden = doc.on(classes_before[0])[0]
    assert doc.Objects.Delete(hidden, True) is False  # what the old call did: nothing
    # the second run, after an edit of the mesh (a new mesh to the server): one class only
    obj.Geometry.vertices = [(x, y, 1.05 * z) for x, y, z in obj.Geometry.vertices]
    result, user = run(doc, solve_answers(obj, tolerance=0.2, classes=1,
                                          extra=[("option", "MaxClasses", 1)]))
    assert result == "success", user.lines
    mine = of_source(doc, obj)
    assert hidden not in doc.Objects.objects
    by_layer = {}
    for o in mine:
        by_layer.setdefault(layer_of(doc, o), []).append(o)
    (panels,) = by_layer["membrane::panels"]
    assert set(json.loads(panels.Geometry.GetUserString("equiclass.labels"))) == {0}  # one class now
    assert len(by_layer["membrane::classes::C00"]) == 1
    assert len(by_layer["membrane::labels"]) == 32  # not 64: nothing doubled
    assert len(by_layer["membrane::outlines"]) == 2  # the outline of C00 and its dot
    names = [o.Attributes.Name for o in by_layer["membrane::nesting"]]
    assert len(names) == len(set(names))
    assert len(mine) == sum(len(v) for v in by_layer.values()) < first + 32  # no second copy
    assert [p for p in doc.layer_paths() if "::classes::" in p] == ["membrane::classes::C00"]
    c00 = doc.Layers[doc.Layers.FindByFullPath("membrane::classes::C00", -1)]
    assert c00.IsVisible is False  # the layer the designer hid stays hidden
    assert any("replaced the" in line for line in user.lines)


def test_another_unnamed_mesh_does_not_clear_the_first_ones_results(server, monkeypatch):
    monkeypatch.setenv("EQUICLASS_URL", server)
    doc = rm.Doc()
    a = doc.Objects.add_mesh_object(grid(4))
    b = doc.Objects.add_mesh_object(grid(3))
    assert run(doc, solve_answers(a))[0] == "success"
    a_objects = of_source(doc, a)
    assert {layer_of(doc, o).split("::")[0] for o in a_objects} == {"mesh01"}
    assert run(doc, solve_answers(b))[0] == "success"
    assert of_source(doc, a) == a_objects  # all still there
    assert {layer_of(doc, o).split("::")[0] for o in of_source(doc, b)} == {"mesh02"}
    # and A again: back on mesh01, B's results untouched
    b_objects = of_source(doc, b)
    assert run(doc, solve_answers(a))[0] == "success"
    assert of_source(doc, b) == b_objects
    assert {layer_of(doc, o).split("::")[0] for o in of_source(doc, a)} == {"mesh01"}


def test_a_malformed_address_is_reported_and_asked_for_not_a_traceback(server, monkeypatch):
    monkeypatch.setenv("EQUICLASS_URL", "htp:/127.0.0.1:8750")
    doc = rm.Doc()
    obj = doc.Objects.add_mesh_object(grid(), "roof")
    result, user = run(doc, [("string", server)] + solve_answers(obj))
    assert result == "success", user.lines
    assert any("EQUICLASS_URL" in line and "not a server address" in line for line in user.lines)
    assert doc.Strings.GetValue("equiclass", "server") == server  # remembered: the Server option


def test_a_server_that_is_not_running_then_the_server_option(server, monkeypatch):
    dead = f"http://127.0.0.1:{free_port()}"
    monkeypatch.setenv("EQUICLASS_URL", dead)
    doc = rm.Doc()
    obj = doc.Objects.add_mesh_object(grid(), "roof")
    # not running: Enter tries again (still not), then the right address; then the Server option on
    # the tolerance prompt, given the same address again
    answers = [("enter",), ("string", server), ("objects", [obj]), ("option", "Server"),
               ("string", server), ("number", 1.0), ("number", 2), ("enter",)]
    result, user = run(doc, answers)
    assert result == "success", user.lines
    assert sum("not running" in line for line in user.lines) == 2
    assert any("Start the server" in p for p in user.prompts)
    assert any(server in p for p in user.prompts if p.startswith("Tolerance"))


def test_objects_rhino_refuses_are_reported_and_not_counted_as_success(server, monkeypatch):
    monkeypatch.setenv("EQUICLASS_URL", server)
    doc = rm.Doc()
    obj = doc.Objects.add_mesh_object(grid(), "membrane")
    doc.Objects.refuse = lambda g, a: a.GetUserString("equiclass.class") == "0"
    result, user = run(doc, solve_answers(obj))
    assert result == "failure"
    assert any("Rhino refused 1 of the result's objects (the mesh of C00)" in line for line in user.lines)
    assert not any("faces ->" in line for line in user.lines)  # no success summary


def test_labels_and_nesting_can_be_left_out(server, monkeypatch):
    monkeypatch.setenv("EQUICLASS_URL", server)
    doc = rm.Doc()
    obj = doc.Objects.add_mesh_object(grid(), "membrane")
    result, user = run(doc, solve_answers(obj, extra=[("option", "Labels", False),
                                                      ("option", "Nesting", False)]))
    assert result == "success", user.lines
    assert "membrane::labels" not in doc.layer_paths() and "membrane::nesting" not in doc.layer_paths()
    assert doc.Strings.GetValue("equiclass", "labels") == "False"


def test_enter_on_the_address_prompt_tries_again_without_saving_the_address(server, monkeypatch):
    """RhinoCommon answers Enter on a GetString with a default as GetResult.String (GotDefault true):
    "press Enter to try again" must not save the address as the document's Server option, which
    would override EQUICLASS_URL from then on."""
    dead = f"http://127.0.0.1:{free_port()}"
    monkeypatch.setenv("EQUICLASS_URL", dead)
    doc = rm.Doc()
    doc.Objects.add_mesh_object(grid(), "roof")
    result, user = run(doc, [("enter",), ("escape",)])
    assert result == "cancel"
    assert sum("not running" in line for line in user.lines) == 2  # tried twice
    assert doc.Strings.GetValue("equiclass", "server") is None
    # the environment variable still decides: pointed at the running server, the command finds it
    monkeypatch.setenv("EQUICLASS_URL", server)
    obj = doc.Objects.add_mesh_object(grid(), "roof2")
    result, user = run(doc, solve_answers(obj))
    assert result == "success", user.lines


def test_the_model_answers_enter_as_rhinocommon_does():
    """GetBaseClass.SetDefaultString / SetDefaultNumber: Enter returns the default as a String /
    Number result with GotDefault() true; without a default, Nothing."""
    rm.install(rm.Doc(), [("enter",), ("enter",), ("enter",), ("string", "x")])
    gs = rm._Get()
    gs.SetDefaultString("http://127.0.0.1:8750")
    gs.AcceptNothing(True)
    assert gs.Get() == rm.GetResult.String and gs.GotDefault()
    assert gs.StringResult() == "http://127.0.0.1:8750"
    gn = rm._Get()
    gn.SetDefaultNumber(0.05)
    assert gn.Get() == rm.GetResult.Number and gn.GotDefault() and gn.Number() == 0.05
    plain = rm._Get()
    plain.AcceptNothing(True)
    assert plain.Get() == rm.GetResult.Nothing and not plain.GotDefault()
    assert gs.Get() == rm.GetResult.String and not gs.GotDefault()


def test_the_model_splits_quads_as_opennurbs_does():
    """rhino3dm 8 is opennurbs: each quad is split along its shorter diagonal (0-2 on a tie), as
    ConvertQuadsToTriangles does in Rhino; the model must do the same, and keep 4 indices per quad
    until then (a quad coming back from the server stays a quad)."""
    import random

    import rhino3dm
    rnd = random.Random(5)
    for _ in range(40):
        pts = [(0.0, 0.0, 0.0), (rnd.uniform(0.5, 3), rnd.uniform(-0.5, 0.5), rnd.uniform(-1, 1)),
               (rnd.uniform(0.5, 3), rnd.uniform(0.5, 3), rnd.uniform(-1, 1)),
               (rnd.uniform(-0.5, 0.5), rnd.uniform(0.5, 3), rnd.uniform(-1, 1))]
        for quad in ([pts], [[(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]])[rnd.random() < 0.1]:
            real = rhino3dm.Mesh()
            for p in quad:
                real.Vertices.AddPoint3d(*p)
            real.Faces.AddFace(0, 1, 2, 3)
            model = rm.from_json(json.dumps(real.Encode()))
            assert model.faces == [(0, 1, 2, 3)] and model.Faces.QuadCount == 1
            real.Faces.ConvertQuadsToTriangles()
            model.Faces.ConvertQuadsToTriangles()
            assert [tuple(real.Faces[i])[:3] for i in range(len(real.Faces))] == model.faces


def test_the_model_finds_the_closest_point_on_the_surface_and_matches_wildcards_only():
    m = rm.Mesh([(0, 0, 0), (10, 0, 0), (10, 10, 0), (0, 10, 0)], [(0, 1, 2, 3)])
    p = m.ClosestPoint(rm.Point3d(4, 5, 2))   # above the middle of the face, far from any vertex
    assert (p.X, p.Y, p.Z) == pytest.approx((4, 5, 0))
    q = m.ClosestPoint(rm.Point3d(12, 5, 0))  # beside an edge
    assert (q.X, q.Y, q.Z) == pytest.approx((10, 5, 0))
    match = rm.wildcard_match
    assert match("equiclass.*", "equiclass.source", True) and match("C0?", "C07", True)
    assert not match("C0?", "C070", True) and match("*", "", True)
    assert match("EQUICLASS.*", "equiclass.x", False) and not match("EQUICLASS.*", "equiclass.x", True)
    assert not match("[ab]", "a", True) and match("[ab]", "[ab]", True)  # no fnmatch sets


def quad_grid(nx=4, ny=3, w=2000.0, h=1000.0, radius=4000.0):
    """2:1 rectangles on a cylinder (every quad planar), as a quad mesh."""
    import math
    vertices = []
    for j in range(ny + 1):
        for i in range(nx + 1):
            t = (i * w / nx) / radius
            vertices.append((radius * math.sin(t), j * h / ny, radius * (math.cos(t) - 1.0)))
    faces = [(j * (nx + 1) + i, j * (nx + 1) + i + 1, (j + 1) * (nx + 1) + i + 1, (j + 1) * (nx + 1) + i)
             for j in range(ny) for i in range(nx)]
    return rm.Mesh(vertices, faces)


def test_a_quad_mesh_with_polygons_yes_bakes_quad_panels(server, monkeypatch):
    """Polygons=Yes keeps the quads: the panels and class meshes come back as quads (4 indices), the
    outlines are closed 4-corner polylines with the rectangle's whole area and ``sides`` = 4, the
    label at its centre; the option is remembered."""
    monkeypatch.setenv("EQUICLASS_URL", server)
    doc = rm.Doc()
    obj = doc.Objects.add_mesh_object(quad_grid(), "facade")
    result, user = run(doc, [("objects", [obj]), ("option", "Polygons", True), ("number", 0.5),
                             ("number", 1), ("enter",)])
    assert result == "success", user.lines
    assert not any("split the quads" in line for line in user.lines)
    (panels,) = doc.on("facade::panels")
    assert panels.Geometry.faces and all(len(f) == 4 for f in panels.Geometry.faces)
    assert len(panels.Geometry.faces) == 12
    labels = json.loads(panels.Geometry.GetUserString("equiclass.labels"))
    assert len(labels) == 12
    for path in [p for p in doc.layer_paths() if p.startswith("facade::classes::")]:
        for o in doc.on(path):
            assert all(len(f) == 4 for f in o.Geometry.faces)
    outlines = [o for o in doc.on("facade::outlines") if isinstance(o.Geometry, rm.PolylineCurve)]
    dots = [o for o in doc.on("facade::outlines") if isinstance(o.Geometry, rm.TextDot)]
    assert outlines and len(outlines) == len(dots)
    for o, dot in zip(outlines, dots):
        pts = [(p.X, p.Y, p.Z) for p in o.Geometry.points]
        assert len(pts) == 5 and pts[0] == pts[-1]
        assert o.Attributes.GetUserString("sides") == "4"
        assert float(o.Attributes.GetUserString("area")) == pytest.approx(2000.0 * 1000.0 / 12, rel=0.02)
        mid = [sum(p[k] for p in pts[:4]) / 4 for k in range(3)]  # a rectangle's centre
        d = dot.Geometry.Point
        assert (d.X, d.Y, d.Z) == pytest.approx(tuple(mid), abs=1e-6)
    assert doc.Strings.GetValue("equiclass", "polygons") == "True"
    # Polygons=No on the same quads: split along the shorter diagonals, as Rhino splits them
    doc2 = rm.Doc()
    obj2 = doc2.Objects.add_mesh_object(quad_grid(), "facade")
    result, user = run(doc2, solve_answers(obj2, tolerance=0.5, classes=1))
    assert result == "success", user.lines
    assert any("split the quads" in line for line in user.lines)
    (panels,) = doc2.on("facade::panels")
    assert len(panels.Geometry.faces) == 24 and all(len(f) == 3 for f in panels.Geometry.faces)


def test_a_stale_transport_module_in_rhinos_process_is_loaded_again(server, monkeypatch):
    """Rhino 8 keeps one CPython process: after an update, sys.modules may still hold the transport
    an older version imported (another version, or another folder).  The command loads the one next
    to it instead of running against the stale one."""
    import sys
    import types
    monkeypatch.setenv("EQUICLASS_URL", server)
    stale = types.ModuleType("equiclass_transport")
    stale.VERSION = "0.0.9"
    stale.__file__ = "/old/package/0.0.9/equiclass_transport.py"
    monkeypatch.setitem(sys.modules, "equiclass_transport", stale)
    doc = rm.Doc()
    obj = doc.Objects.add_mesh_object(grid(), "roof")
    result, user = run(doc, solve_answers(obj))
    assert result == "success", user.lines
    fresh = sys.modules["equiclass_transport"]
    assert fresh is not stale and fresh.VERSION != "0.0.9"
    assert Path(fresh.__file__).resolve() == (PLUGIN / "equiclass_transport.py").resolve()
    # the same version from another folder (an old copy): loaded again too
    other = types.ModuleType("equiclass_transport")
    other.VERSION = fresh.VERSION
    other.__file__ = "/elsewhere/equiclass_transport.py"
    monkeypatch.setitem(sys.modules, "equiclass_transport", other)
    assert run(doc, solve_answers(obj))[0] == "success"
    assert sys.modules["equiclass_transport"] is not other
    # and the current one is kept as it is
    current = sys.modules["equiclass_transport"]
    assert run(doc, solve_answers(obj))[0] == "success"
    assert sys.modules["equiclass_transport"] is current


def copy_object(doc, obj):
    """What Rhino's Copy command makes: a new object with the same geometry and attributes (user
    strings included) and a new Id."""
    att = rm.Attributes()
    att.LayerIndex, att.Name = obj.Attributes.LayerIndex, obj.Attributes.Name
    att._user = dict(obj.Attributes._user)
    geometry = obj.Geometry.DuplicateMesh() if isinstance(obj.Geometry, rm.Mesh) else obj.Geometry
    new = rm.RhinoObject(geometry, att)
    doc.Objects.objects.append(new)
    return new


def test_a_failure_midway_leaves_the_earlier_results(server, monkeypatch):
    """Baked first, then the previous run's objects deleted: when adding fails midway (an exception
    from RhinoCommon), the earlier results stay as they were and nothing of the new run is left."""
    monkeypatch.setenv("EQUICLASS_URL", server)
    doc = rm.Doc()
    obj = doc.Objects.add_mesh_object(grid(), "membrane")
    assert run(doc, solve_answers(obj, tolerance=0.2, classes=3))[0] == "success"
    before = list(of_source(doc, obj))
    layers_before = doc.layer_paths()

    def broken(geometry, attributes):
        if isinstance(geometry, rm.PolylineCurve):
            raise RuntimeError("Rhino ran out of something")
        return False
    doc.Objects.refuse = broken
    obj.Geometry.vertices = [(x, y, 1.1 * z) for x, y, z in obj.Geometry.vertices]  # a new solve
    result, user = run(doc, solve_answers(obj, tolerance=0.2, classes=2))
    assert result == "failure"
    assert any("could not add the result" in line and "ran out" in line for line in user.lines)
    assert of_source(doc, obj) == before  # the same objects, none deleted, none added
    assert set(layers_before) <= set(doc.layer_paths())


def test_replace_deletes_the_previous_runs_objects_only_and_keep_keeps_them(server, monkeypatch):
    """A copy a designer kept as a variant (same user strings, new Id) survives Replace; Keep leaves
    the previous results and puts the new ones beside them; the next Replace replaces that run."""
    monkeypatch.setenv("EQUICLASS_URL", server)
    doc = rm.Doc()
    obj = doc.Objects.add_mesh_object(grid(), "membrane")
    assert run(doc, solve_answers(obj, tolerance=0.2, classes=2))[0] == "success"
    (panels,) = doc.on("membrane::panels")
    variant = copy_object(doc, panels)
    first = [o for o in of_source(doc, obj) if o is not variant]
    # run 2, Replace (the default): the first run's objects go, the copy stays
    obj.Geometry.vertices = [(x, y, 1.05 * z) for x, y, z in obj.Geometry.vertices]
    result, user = run(doc, solve_answers(obj, tolerance=0.2, classes=2))
    assert result == "success", user.lines
    assert variant in doc.Objects.objects
    assert not any(o in doc.Objects.objects for o in first)
    second = [o for o in of_source(doc, obj) if o is not variant]
    assert second and {layer_of(doc, o).split("::")[0] for o in second} == {"membrane"}
    # run 3, Keep: run 2's objects stay; the new ones go to membrane_2
    obj.Geometry.vertices = [(x, y, 1.05 * z) for x, y, z in obj.Geometry.vertices]
    result, user = run(doc, solve_answers(obj, tolerance=0.2, classes=2,
                                          extra=[("option", "PreviousResults", True)]))
    assert result == "success", user.lines
    assert all(o in doc.Objects.objects for o in second) and variant in doc.Objects.objects
    third = [o for o in of_source(doc, obj) if o not in second and o is not variant]
    assert third and {layer_of(doc, o).split("::")[0] for o in third} == {"membrane_2"}
    assert doc.Strings.GetValue("equiclass", "keep_previous") == "True"
    # run 4, Replace again: run 3's objects (on membrane_2) are replaced there; run 2's stay
    obj.Geometry.vertices = [(x, y, 1.05 * z) for x, y, z in obj.Geometry.vertices]
    result, user = run(doc, solve_answers(obj, tolerance=0.2, classes=2,
                                          extra=[("option", "PreviousResults", False)]))
    assert result == "success", user.lines
    assert not any(o in doc.Objects.objects for o in third)
    assert all(o in doc.Objects.objects for o in second) and variant in doc.Objects.objects
    fourth = [o for o in of_source(doc, obj) if o not in second and o is not variant]
    assert fourth and {layer_of(doc, o).split("::")[0] for o in fourth} == {"membrane_2"}


def test_the_supports_answer_is_remembered(server, monkeypatch):
    monkeypatch.setenv("EQUICLASS_URL", server)
    doc = rm.Doc()
    obj = doc.Objects.add_mesh_object(grid(), "roof")
    corner = doc.Objects.add_point_object(0.0, 0.0, 0.0)
    far = doc.Objects.add_point_object(0.0, 0.0, 5000.0)  # on no mesh: never sent

    def sent_fixed():
        (panels,) = doc.on("roof::panels")
        return json.loads(panels.Geometry.GetUserString("equiclass.options")).get("fixed")
    answers = [("objects", [obj]), ("number", 1.0), ("number", 2), ("objects", [corner, far])]
    result, user = run(doc, answers)
    assert result == "success", user.lines
    assert sent_fixed() == [[0.0, 0.0, 0.0]]
    # the next run: Enter takes the same supports, as the other prompts take their last answer
    result, user = run(doc, solve_answers(obj))
    assert result == "success", user.lines
    assert any("the 2 point(s) of the last run" in p for p in user.prompts)
    assert sent_fixed() == [[0.0, 0.0, 0.0]]
    # a support deleted meanwhile is left out; the option NoSupports clears them
    doc.Objects.objects.remove(far)
    result, user = run(doc, solve_answers(obj)[:-1] + [("option", "NoSupports")])
    assert result == "success", user.lines
    assert any("the 1 point(s) of the last run" in p for p in user.prompts)
    assert sent_fixed() is None
    result, user = run(doc, solve_answers(obj))
    assert result == "success" and any("Enter for none" in p for p in user.prompts)


def test_labels_default_off_for_a_large_mesh(server, monkeypatch):
    """Above LABEL_DOTS_LIMIT faces the Labels option starts off (one text dot per face clutters
    the view and is slow), and that answer is remembered apart from the one for small meshes."""
    import equiclass_transport as transport
    monkeypatch.setenv("EQUICLASS_URL", server)
    monkeypatch.setattr(transport, "LABEL_DOTS_LIMIT", 20)  # grid(4) has 32 faces
    doc = rm.Doc()
    big = doc.Objects.add_mesh_object(grid(4), "big")
    small = doc.Objects.add_mesh_object(grid(2), "small")
    result, user = run(doc, solve_answers(big))
    assert result == "success", user.lines
    assert "big::labels" not in doc.layer_paths()
    assert any("off by default above 20 faces" in line for line in user.lines)
    result, user = run(doc, solve_answers(small))
    assert result == "success" and "small::labels" in doc.layer_paths()
    # turned on for large meshes: remembered for them
    result, user = run(doc, solve_answers(big, extra=[("option", "Labels", True)]))
    assert result == "success" and "big::labels" in doc.layer_paths()
    assert doc.Strings.GetValue("equiclass", "labels_large") == "True"


def test_a_brep_is_meshed_with_its_render_mesh_settings(server, monkeypatch):
    """A Brep (two faces, their render meshes unwelded at the shared edge as Rhino makes them) is
    meshed as Rhino renders it, welded into one mesh, and the command says which settings."""
    monkeypatch.setenv("EQUICLASS_URL", server)
    doc = rm.Doc()
    doc.meshing = rm.MeshingParameters(RefineAngle=0.349066, MaximumEdgeLength=250.0)
    whole = grid(4)
    left = rm.Mesh(whole.vertices, whole.faces[:16])
    right = rm.Mesh(whole.vertices, whole.faces[16:])
    left.Faces.DeleteFaces([], True)
    right.Faces.DeleteFaces([], True)
    brep = doc.Objects.add_mesh_object(rm.Brep([left, right]), "shell")
    result, user = run(doc, solve_answers(brep))
    assert result == "success", user.lines
    assert brep.mesh_calls and brep.mesh_calls[0][0] == rm.MeshType.Render  # made, not yet shaded
    (panels,) = doc.on("shell::panels")
    assert len(panels.Geometry.faces) == 32 and len(panels.Geometry.vertices) == 25  # welded
    line = next(line for line in user.lines if "render mesh settings" in line)
    assert "'Quality'" in line and "max angle 20 deg" in line and "max edge length 250" in line
    assert all(o.Attributes.GetUserString("equiclass.source") == str(brep.Id)
               for o in doc.Objects.objects if o is not brep)


def test_a_mesh_with_ngons_and_polygons_yes_says_what_is_sent(server, monkeypatch):
    """A Rhino mesh's n-gons are made of its triangles and quads (MeshNgonList), and only those
    reach the server: with Polygons=Yes the command says so and where n-gon panels go instead."""
    monkeypatch.setenv("EQUICLASS_URL", server)
    doc = rm.Doc()
    mesh = quad_grid()
    mesh.Ngons.Count = 1
    obj = doc.Objects.add_mesh_object(mesh, "facade")
    result, user = run(doc, [("objects", [obj]), ("option", "Polygons", True), ("number", 0.5),
                             ("number", 1), ("enter",)])
    assert result == "success", user.lines
    assert any("1 n-gon(s) are sent as the triangles and quads" in line and
               "equiclass_discretize_polylines.ghx" in line for line in user.lines)


def lattice_mesh():
    """A triangle lattice drawn with some edges the other way (test_core_flips' designer
    lattice), 10 m across: flips take it from 2 classes to 1."""
    from test_core_flips import designer_lattice
    V, F, F_lattice = designer_lattice()
    return rm.Mesh([tuple(float(1000.0 * c) for c in v) for v in V], [tuple(int(i) for i in f) for f in F]), \
        F, F_lattice


def test_flips_yes_bakes_the_flipped_faces_and_says_how_many(server, monkeypatch):
    """Flips=Yes (the Tolerance prompt's option, remembered): the server may flip edges; the
    panels and class meshes hold the flipped faces (the lattice's own), the command says how many
    edges were flipped and the classes without them, and Flips=No on the next run sends the mesh's
    own faces back (the run without flips, no warning about the previous result)."""
    monkeypatch.setenv("EQUICLASS_URL", server)
    doc = rm.Doc()
    mesh, F, F_lattice = lattice_mesh()
    obj = doc.Objects.add_mesh_object(mesh, "lattice")
    result, user = run(doc, [("objects", [obj]), ("option", "Flips", True), ("number", 0.5),
                             ("number", 1), ("enter",)])
    assert result == "success", user.lines
    assert doc.Strings.GetValue("equiclass", "flips") == "True"
    (panels,) = doc.on("lattice::panels")
    assert json.loads(panels.Geometry.GetUserString("equiclass.options"))["flips"] is True
    faces = [tuple(f) for f in panels.Geometry.faces]
    assert {tuple(sorted(f)) for f in faces} == {tuple(sorted(f)) for f in F_lattice.tolist()}
    assert {tuple(sorted(f)) for f in faces} != {tuple(sorted(f)) for f in F.tolist()}
    labels = json.loads(panels.Geometry.GetUserString("equiclass.labels"))
    assert set(labels) == {0}
    (c00,) = doc.on("lattice::classes::C00")
    assert len(c00.Geometry.faces) == len(F)
    line = next(line for line in user.lines if "edge flips:" in line)
    n = int(re.search(r"edge flips: (\d+) edges flipped \(2 classes without flips\)", line).group(1))
    assert n == sum(1 for f in faces if tuple(sorted(f)) not in {tuple(sorted(g)) for g in F.tolist()}) // 2
    # Flips=No (remembered as Yes, toggled off): the mesh's own faces, two classes, no flip line
    result, user = run(doc, [("objects", [obj]), ("option", "Flips", False), ("number", 0.5),
                             ("number", 1), ("enter",)])
    assert result == "success", user.lines
    assert doc.Strings.GetValue("equiclass", "flips") == "False"
    (panels,) = doc.on("lattice::panels")
    assert [tuple(f) for f in panels.Geometry.faces] == [tuple(f) for f in F.tolist()]
    assert len(set(json.loads(panels.Geometry.GetUserString("equiclass.labels")))) == 2
    assert not any("edge flips" in line or "not of this mesh" in line for line in user.lines), user.lines


def test_flips_with_polygons_yes_is_not_sent_and_the_command_says_why(server, monkeypatch):
    """The server refuses flips with polygons: the command sends Polygons alone and says so."""
    monkeypatch.setenv("EQUICLASS_URL", server)
    doc = rm.Doc()
    obj = doc.Objects.add_mesh_object(quad_grid(), "facade")
    result, user = run(doc, [("objects", [obj]), ("option", "Polygons", True), ("option", "Flips", True),
                             ("number", 0.5), ("number", 1), ("enter",)])
    assert result == "success", user.lines
    assert any("Flips applies to triangle meshes" in line for line in user.lines)
    (panels,) = doc.on("facade::panels")
    assert all(len(f) == 4 for f in panels.Geometry.faces)   # the quads, as Polygons=Yes keeps them
    assert not any("edge flips" in line for line in user.lines)
    assert "flips" not in json.loads(panels.Geometry.GetUserString("equiclass.options"))
