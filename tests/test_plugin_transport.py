"""The Rhino command's transport against the real server, outside Rhino.

The server runs on waitress on a free 127.0.0.1 port (what ``equiclass serve`` runs); rhino3dm's
``json.dumps(mesh.Encode())`` stands in for RhinoCommon's ``mesh.ToJSON(...)`` (the same four-key JSON).
Whatever comes back must decode with rhino3dm, as RhinoCommon's ``FromJSON`` will decode it in Rhino.
The two plugin files must also be valid Python 3.9 (Rhino 8's CPython) using only the standard library
(the transport) or the standard library and RhinoCommon (the command).
"""
from __future__ import annotations

import ast
import http.server
import json
import math
import socket
import sys
import threading
import time
from pathlib import Path

import pytest
import rhino3dm

from plugin_support import PLUGIN, python39

# isort: split
import equiclass  # noqa: E402
import equiclass_transport as transport  # noqa: E402  (plugin_support put the plugin on sys.path)
from answer_checks import check_answer, diagonal, mesh_arrays, panel_polygons  # noqa: E402
from equiclass.app import create_app  # noqa: E402

# ------------------------------------------------------------------------------------------------
# servers on free loopback ports

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server():
    from waitress.server import create_server
    app = create_app()
    srv = create_server(app, host="127.0.0.1", port=0, threads=4)
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{srv.effective_port}"
    for _ in range(50):  # bounded wait until it answers
        try:
            transport.check_server(url, timeout=1)
            break
        except transport.TransportError:
            time.sleep(0.1)
    yield url
    srv.close()
    thread.join(10)
    app.extensions["equiclass"].shutdown(wait=False)


class _Handler(http.server.BaseHTTPRequestHandler):
    body = b"<html><body>Welcome</body></html>"

    def do_GET(self):
        self.send_response(200)
        self.send_header("Content-Type", "text/html")
        self.send_header("Content-Length", str(len(self.body)))
        self.end_headers()
        self.wfile.write(self.body)

    do_POST = do_GET

    def log_message(self, *args):
        pass


@pytest.fixture
def html_server():
    """Something else listening on the port (a web page, not equiclass)."""
    srv = http.server.HTTPServer(("127.0.0.1", 0), _Handler)
    t = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    t.start()
    yield f"http://127.0.0.1:{srv.server_port}"
    srv.shutdown()
    srv.server_close()
    t.join(5)


# ------------------------------------------------------------------------------------------------
# meshes, as a Rhino user has them

def grid_mesh(n: int = 6, size: float = 1000.0, bulge: float = 0.15, skew: float = 0.0) -> rhino3dm.Mesh:
    """An n x n grid on a gentle dome, triangulated; millimetre-sized coordinates, doubles."""
    m = rhino3dm.Mesh()
    for j in range(n + 1):
        for i in range(n + 1):
            u, v = i / n, j / n
            x, y = size * (u + skew * v * v), size * v
            z = bulge * size * (1 - (2 * u - 1) ** 2) * (1 - (2 * v - 1) ** 2)
            m.Vertices.AddPoint3d(x, y, z)
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i
            b, c, d = a + 1, a + n + 2, a + n + 1
            m.Faces.AddFace(a, b, c)
            m.Faces.AddFace(a, c, d)
    m.Normals.ComputeNormals()
    return m


def to_json(geom) -> str:
    """What RhinoCommon's ``geom.ToJSON(SerializationOptions())`` returns (compact JSON)."""
    return json.dumps(geom.Encode(), separators=(",", ":"))


def decode(text: str):
    return rhino3dm.CommonObject.Decode(json.loads(text))


# ------------------------------------------------------------------------------------------------
# Python 3.9, standard library (and RhinoCommon)

STDLIB = set(sys.stdlib_module_names)


def imports_of(path: Path) -> set:
    tree = ast.parse(path.read_text(encoding="utf-8"), feature_version=(3, 9))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_plugin_files_are_python39_and_import_only_what_rhino_has():
    command = PLUGIN / "equiclass_discretize.py"
    trans = PLUGIN / "equiclass_transport.py"
    launcher = PLUGIN / "equiclass_launcher.py"
    for path in (command, trans, launcher):
        source = path.read_text(encoding="utf-8")
        ast.parse(source, filename=str(path), feature_version=(3, 9))
        compile(source, str(path), "exec")
        assert "from __future__ import annotations" not in source  # plain 3.9 code, no crutches
    assert command.read_text(encoding="utf-8").splitlines()[0] == "#! python 3"
    assert imports_of(trans) <= STDLIB, imports_of(trans) - STDLIB
    assert imports_of(launcher) - STDLIB <= {"Rhino"}
    assert launcher.read_text(encoding="utf-8").splitlines()[0] == "#! python 3"
    assert imports_of(command) - STDLIB <= {"Rhino", "System", "equiclass_transport"}
    # a 3.10 feature is refused by the same check (so the check does check)
    with pytest.raises(SyntaxError):
        ast.parse("match x:\n    case 1:\n        pass\n", feature_version=(3, 9))


# ------------------------------------------------------------------------------------------------
# against the real server

def test_solve_round_trip(server):
    mesh = grid_mesh()
    n_faces = len(mesh.Faces)
    opts = {"tolerance": 0.5, "classes": 2, "max_classes": 12, "oriented": False, "time_limit": 20}
    r = transport.solve(to_json(mesh), opts, server, timeout=60)
    # the optimized mesh decodes as RhinoCommon will decode it, with the faces that were sent
    out = decode(r.mesh)
    assert isinstance(out, rhino3dm.Mesh)
    assert len(out.Faces) == n_faces == r.n_faces
    assert [tuple(out.Faces[i])[:3] for i in range(n_faces)] == \
        [tuple(mesh.Faces[i])[:3] for i in range(n_faces)]
    assert 1 <= r.n_classes <= 12
    assert sum(r.counts) == n_faces
    assert [r.labels.count(i) for i in range(r.n_classes)] == r.counts
    # outlines: closed planar 4-point polylines in the XY plane, beside the model, matching classes
    bbox_max_x = max(p.X for p in out.Vertices.ToPoint3dArray())
    for i, text in enumerate(r.outlines):
        c = decode(text)
        assert isinstance(c, rhino3dm.PolylineCurve) and c.IsClosed and c.PointCount == 4
        pts = [c.Point(k) for k in range(4)]
        assert all(abs(p.Z) < 1e-9 for p in pts)
        assert min(p.X for p in pts) > bbox_max_x
        corners = [(p.X, p.Y, p.Z) for p in pts[:3]]
        assert transport.edge_lengths(corners) == pytest.approx(r.classes[i]["edge_lengths"], rel=1e-9)
        flat = [c for p in r.outline_points[i][:3] for c in p]
        assert flat == pytest.approx([c for p in corners for c in p])
        assert r.classes[i]["count"] == r.counts[i] and 0 <= r.mirrored(i) <= r.counts[i]
    panels = decode(r.panels)
    assert isinstance(panels, rhino3dm.Mesh) and len(panels.Faces) == n_faces
    assert r.max_gap is not None and r.max_gap >= 0 and math.isfinite(r.max_gap)
    assert r.stats["max_gap"] == pytest.approx(r.max_gap)
    assert "panel classes" in r.report
    # the options reached the engine: the tolerance it reports is 0.5 % of the diagonal
    assert r.stats["tolerance"] == pytest.approx(0.005 * r.stats["bbox_diagonal"], rel=1e-9)


def test_the_answer_is_the_engines_and_every_panel_holds(server):
    """Checked against a computation of its own: the mesh the plugin receives is discretize's
    vertices for the same mesh and options (moved: this skewed grid needs it), and every face fits
    its class's outline, as the plugin bakes it, within the tolerance; the panels are those
    outlines placed that close."""
    mesh = grid_mesh(6, skew=0.3)
    V, F = mesh_arrays(mesh)
    opts = {"tolerance": 0.2, "max_classes": 12, "time_limit": 60}
    r = transport.solve(to_json(mesh), opts, server, timeout=120)
    X, faces = mesh_arrays(decode(r.mesh))
    assert faces == F
    ref = equiclass.discretize(V, F, **opts)
    check_answer(V, F, X, r.labels, r.outline_points, tolerance=0.002 * diagonal(V),
                 reference=ref.vertices, panels=panel_polygons(decode(r.panels), faces),
                 max_gap=r.max_gap, counts=r.counts)


def test_classes_and_absolute_tolerance_reach_the_server(server):
    mesh = grid_mesh(5, skew=0.3)
    r = transport.solve(to_json(mesh), {"classes": 1, "max_classes": 1, "tolerance_abs": 1e9,
                                        "time_limit": 20}, server, timeout=60)
    assert r.n_classes == 1 and r.counts == [len(mesh.Faces)]
    assert r.stats["tolerance"] == pytest.approx(1e9)
    r3 = transport.solve(to_json(mesh), {"classes": 3, "max_classes": 3, "tolerance": 1e-6, "time_limit": 3},
                         server, timeout=60)
    assert r3.n_classes <= 3  # a cap the engine keeps however tight the tolerance


def test_what_is_baked_from_a_result(server):
    mesh = grid_mesh(4)
    opts = {"tolerance": 1.0, "classes": 2, "time_limit": 20}
    r = transport.solve(to_json(mesh), opts, server, timeout=60)
    k = r.n_classes
    paths = transport.layer_paths("membrane", k)
    assert paths["panels"] == "membrane::panels" and paths["outlines"] == "membrane::outlines"
    assert paths["class"] == [f"membrane::classes::C{i:02d}" for i in range(k)]
    us = transport.mesh_user_strings(r, opts)
    assert json.loads(us["equiclass.labels"]) == r.labels
    assert [c["count"] for c in json.loads(us["equiclass.classes"])] == r.counts
    assert json.loads(us["equiclass.stats"])["max_gap"] == pytest.approx(r.max_gap)
    assert json.loads(us["equiclass.options"]) == opts
    # user strings survive on a rhino3dm mesh as they will on the Rhino one
    out = decode(r.mesh)
    for key, value in us.items():
        out.SetUserString(key, value)
    back = decode(to_json(out))
    assert json.loads(back.GetUserString("equiclass.labels")) == r.labels
    by_class = transport.faces_by_class(r.labels, k)
    assert sorted(f for fs in by_class for f in fs) == list(range(r.n_faces))
    assert [len(fs) for fs in by_class] == r.counts
    for i in range(k):
        ous = transport.outline_user_strings(i, r)
        assert ous["class"] == f"C{i:02d}" and ous["quantity"] == str(r.counts[i])
        assert ous["mirrored"] == str(r.classes[i]["mirrored"])
        assert json.loads(ous["edge_lengths"]) == pytest.approx(r.classes[i]["edge_lengths"])
        a, b, c = r.classes[i]["edge_lengths"]
        h = (a + b + c) / 2
        assert float(ous["area"]) == pytest.approx(math.sqrt(h * (h - a) * (h - b) * (h - c)))
        assert transport.outline_label(i, r.counts[i]) == f"C{i:02d} x{r.counts[i]}"
        x, y, _ = transport.label_point(r, i)
        xs = [p[0] for p in r.outline_points[i]]
        assert min(xs) < x < max(xs)
    lines = transport.summary_lines("membrane", r, "Millimeters", 1.25)
    assert lines[0].startswith(f"equiclass: membrane: {r.n_faces} faces -> {k} panel classes")
    assert lines[1].startswith("  max gap ") and " mm (tolerance " in lines[1] and "1.2 s" in lines[3]
    assert all(transport.outline_label(i, r.counts[i]) in lines[4] for i in range(k))


def test_the_bake_reads_like_the_3dm_files_equiclass_writes(server):
    """The same result through the .3dm writer (REST route; the server's cache makes it the very same
    result): same layers, names, user strings and labels as the command bakes."""
    import urllib.request

    from equiclass.core.result import result_from_json
    from equiclass.io.model3dm import add_result_to_model
    mesh = grid_mesh(5, skew=0.2)
    opts = {"tolerance": 0.5, "classes": 2, "time_limit": 20}
    r = transport.solve(to_json(mesh), opts, server, timeout=60, units="Millimeters",
                        layers=transport.EXTRA_LAYERS)
    vertices = [[p.X, p.Y, p.Z] for p in mesh.Vertices.ToPoint3dArray()]
    faces = [list(mesh.Faces[i])[:3] for i in range(len(mesh.Faces))]
    req = urllib.request.Request(server + "/api/v1/discretize", method="POST",
                                 data=json.dumps({"vertices": vertices, "faces": faces,
                                                  "options": opts}).encode(),
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=60) as resp:
        assert resp.headers["X-Equiclass-Cache"] == "hit"
        rest = json.loads(resp.read())
    f = rhino3dm.File3dm()
    add_result_to_model(f, result_from_json(rest), "membrane")
    layers = {i: f.Layers[i] for i in range(len(f.Layers))}
    full = {}
    for i, layer in layers.items():
        parent = [l for l in layers.values() if str(l.Id) == str(layer.ParentLayerId)]
        full[i] = (full_path(parent[0], layers) + "::" if parent else "") + layer.Name
    paths = transport.layer_paths("membrane", r.n_classes)
    expected = {paths[k] for k in ("parent", "panels", "classes", "outlines", "labels", "nesting")}
    assert set(full.values()) == expected | set(paths["class"])  # every layer the writer makes
    by_layer = {}
    for o in f.Objects:
        by_layer.setdefault(full[o.Attributes.LayerIndex], []).append(o)
    colours = transport.class_colors(r.n_classes)
    for i, path in enumerate(paths["class"]):
        layer = next(layers[j] for j, p in full.items() if p == path)
        assert tuple(layer.Color)[:3] == colours[i][:3]
    (panels,) = by_layer[paths["panels"]]
    ours = transport.mesh_user_strings(r)
    for key in ("equiclass.labels", "equiclass.classes", "equiclass.stats", "equiclass.warnings"):
        assert json.loads(panels.Geometry.GetUserString(key)) == json.loads(ours[key]), key
    faces_of = transport.faces_by_class(r.labels, r.n_classes)
    out = decode(r.mesh)
    corners = [[xyz(out.Vertices.Point3dAt(v)) for v in list(out.Faces[f])[:3]]
               for f in range(len(out.Faces))]
    for i, path in enumerate(paths["class"]):
        (obj,) = by_layer[path]
        assert obj.Attributes.Name == transport.class_name(i)
        assert dict(obj.Geometry.GetUserStrings()) == \
            transport.class_mesh_user_strings(i, r, faces_of[i])
        # the command's class mesh: the optimized mesh less faces_to_drop -- the writer's triangles
        drop = set(transport.faces_to_drop(r.labels, i))
        ours = [corners[f] for f in range(len(corners)) if f not in drop]
        g = obj.Geometry
        theirs = [[xyz(g.Vertices.Point3dAt(v)) for v in list(g.Faces[f])[:3]] for f in range(len(g.Faces))]
        assert flat(ours) == pytest.approx(flat(theirs))
    curves = [o for o in by_layer[paths["outlines"]] if isinstance(o.Geometry, rhino3dm.PolylineCurve)]
    dots = [o for o in by_layer[paths["outlines"]] if isinstance(o.Geometry, rhino3dm.TextDot)]
    assert len(curves) == len(dots) == r.n_classes
    for i, (curve, dot) in enumerate(zip(curves, dots)):
        assert curve.Attributes.Name == transport.class_name(i)
        assert dict(curve.Attributes.GetUserStrings()) == transport.outline_user_strings(i, r)
        assert dot.Geometry.Text == transport.outline_label(i, r.counts[i])
        assert dot.Attributes.Name == transport.class_name(i) + " label"
        p = dot.Geometry.Point
        assert (p.X, p.Y, p.Z) == pytest.approx(transport.label_point(r, i))
    # the labels and nesting layers: the writer's objects, one for one, as the command bakes them
    for name in transport.EXTRA_LAYERS:
        layer = next(layers[j] for j, p in full.items() if p == paths[name])
        assert r.layers[name]["color"] == tuple(layer.Color)
        theirs = by_layer[paths[name]]
        ours = r.layers[name]["objects"]
        assert len(ours) == len(theirs) > 0
        for o, t in zip(ours, theirs):
            assert o["name"] == t.Attributes.Name
            assert o["user"] == dict(t.Attributes.GetUserStrings())
            assert o["geometry_user"] == dict(t.Geometry.GetUserStrings())
            if o["kind"] == "dot":
                assert o["text"] == t.Geometry.Text
                q = t.Geometry.Point
                assert o["point"] == pytest.approx((q.X, q.Y, q.Z))
            else:
                g = t.Geometry
                assert flat(o["points"]) == pytest.approx(flat([xyz(g.Point(k)) for k in range(g.PointCount)]))
    assert len(r.layers["labels"]["objects"]) == r.n_faces  # a dot per face


def xyz(p):
    return (p.X, p.Y, p.Z)


def flat(nested):
    """Nested lists of numbers as one list (pytest.approx compares flat sequences)."""
    if isinstance(nested, (list, tuple)):
        return [x for n in nested for x in flat(n)]
    return [nested]


def full_path(layer, layers):
    parent = [l for l in layers.values() if str(l.Id) == str(layer.ParentLayerId)]
    return (full_path(parent[0], layers) + "::" if parent else "") + layer.Name


def test_layer_colours_are_the_servers_panel_colours(server):
    from equiclass.io.rhino import class_colors
    for k in (1, 5, 30, 80):
        assert transport.class_colors(k) == class_colors(k)
    # and the Panels mesh the server sends is painted with them, class by class
    r = transport.solve(to_json(grid_mesh(4)), {"tolerance": 1.0, "classes": 3, "time_limit": 20},
                        server, timeout=60)
    panels = decode(r.panels)
    colours = transport.class_colors(r.n_classes)
    seen = {tuple(panels.VertexColors[3 * f])[:3] for f in range(r.n_faces)}
    assert seen <= {c[:3] for c in colours}
    for f in range(r.n_faces):
        assert tuple(panels.VertexColors[3 * f])[:3] == colours[r.labels[f]][:3]


def test_server_errors_carry_the_servers_message(server):
    # a degenerate mesh: every triangle has zero area
    flat = rhino3dm.Mesh()
    for x in range(4):
        flat.Vertices.AddPoint3d(float(x), 0.0, 0.0)
    flat.Faces.AddFace(0, 1, 2)
    flat.Faces.AddFace(1, 2, 3)
    with pytest.raises(transport.ServerError) as e:
        transport.solve(to_json(flat), {}, server, timeout=30)
    assert 400 <= e.value.status < 500 and "zero area" in str(e.value)
    # a curve where a mesh is expected
    curve = rhino3dm.PolylineCurve([rhino3dm.Point3d(0, 0, 0), rhino3dm.Point3d(1, 0, 0),
                                    rhino3dm.Point3d(0, 1, 0)])
    with pytest.raises(transport.ServerError) as e:
        transport.solve(to_json(curve), {}, server, timeout=30)
    assert 400 <= e.value.status < 500 and "mesh" in str(e.value).lower()
    # an option value the engine refuses
    with pytest.raises(transport.ServerError) as e:
        transport.solve(to_json(grid_mesh(2)), {"tolerance": -1}, server, timeout=30)
    assert "tolerance" in str(e.value)
    # quads: refused by the server, which is why the command triangulates first
    quad = rhino3dm.Mesh()
    for x, y in ((0, 0), (1, 0), (1, 1), (0, 1)):
        quad.Vertices.AddPoint3d(float(x), float(y), 0.0)
    quad.Faces.AddFace(0, 1, 2, 3)
    with pytest.raises(transport.ServerError) as e:
        transport.solve(to_json(quad), {}, server, timeout=30)
    assert "triangl" in str(e.value).lower()
    transport.check_server(server)  # and it keeps serving


def test_bad_requests_are_refused_before_sending():
    with pytest.raises(ValueError, match="unknown option"):
        transport.build_request(to_json(grid_mesh(2)), {"tolerence": 1})
    with pytest.raises(ValueError, match="not a ToJSON"):
        transport.build_request("not json", {})
    with pytest.raises(ValueError, match="no 'data'"):
        transport.build_request('{"version": 10000}', {})
    mesh, opts = transport.build_request(to_json(grid_mesh(2)),
                                         {"tolerance": 0.1, "oriented": None, "fixed": [(1, 2, 3), 4]})
    assert set(mesh) == {"version", "archive3dm", "opennurbs", "data"}
    assert opts == {"tolerance": 0.1, "fixed": [[1.0, 2.0, 3.0], 4]}


def test_fixed_points_are_sent_and_kept(server):
    mesh = grid_mesh(4)
    corner = mesh.Vertices.Point3dAt(12)  # an interior vertex
    r = transport.solve(to_json(mesh), {"tolerance": 1.0, "time_limit": 20,
                                           "fixed": [(corner.X, corner.Y, corner.Z)]},
                        server, timeout=60)
    moved = decode(r.mesh).Vertices.Point3dAt(12)
    assert (moved.X, moved.Y, moved.Z) == pytest.approx((corner.X, corner.Y, corner.Z), abs=1e-9)


def test_support_points_go_only_to_the_mesh_they_touch():
    pts = [(0, 0, 0), (5, 0, 0), (100, 0, 0)]
    assert transport.points_on_mesh(pts, [0.0, 0.9, 30.0], diagonal=100.0) == [(0, 0, 0), (5, 0, 0)]
    assert transport.points_on_mesh(pts, [0.0, 1.5, 30.0], diagonal=100.0) == [(0, 0, 0)]
    # a small mesh in a model with a coarse tolerance: ten tolerances still count as "on" it
    assert transport.points_on_mesh(pts, [0.0, 0.05, 3.0], diagonal=1.0, absolute_tolerance=0.01) == \
        [(0, 0, 0), (5, 0, 0)]


def test_a_clear_message_when_the_server_is_not_running():
    url = f"http://127.0.0.1:{free_port()}"
    t0 = time.time()
    with pytest.raises(transport.ServerNotRunning) as e:
        transport.check_server(url)
    msg = str(e.value)
    assert url in msg and "not running" in msg and "equiclass serve" in msg
    with pytest.raises(transport.ServerNotRunning):
        transport.solve(to_json(grid_mesh(2)), {}, url, timeout=5)
    assert time.time() - t0 < 5  # refused at once, not after the time-out


def test_something_else_on_the_port_is_not_taken_for_the_server(html_server):
    with pytest.raises(transport.ProtocolError, match="not JSON"):
        transport.check_server(html_server)
    with pytest.raises(transport.ProtocolError):
        transport.solve(to_json(grid_mesh(2)), {}, html_server, timeout=5)


def test_a_server_that_does_not_answer_times_out_with_a_message():
    with socket.socket() as s:  # accepts connections (backlog) but never answers
        s.bind(("127.0.0.1", 0))
        s.listen(4)
        url = "http://127.0.0.1:%d" % s.getsockname()[1]
        t0 = time.time()
        with pytest.raises(transport.TransportError) as e:
            transport.solve(to_json(grid_mesh(2)), {}, url, timeout=0.5)
        assert time.time() - t0 < 5
    assert not isinstance(e.value, transport.ServerNotRunning)
    assert "did not answer within 0.5 s" in str(e.value)


def test_a_system_proxy_does_not_intercept_the_local_server(server, monkeypatch):
    dead = f"http://127.0.0.1:{free_port()}"
    for var in ("http_proxy", "HTTP_PROXY", "all_proxy", "ALL_PROXY"):
        monkeypatch.setenv(var, dead)
    monkeypatch.delenv("no_proxy", raising=False)
    monkeypatch.delenv("NO_PROXY", raising=False)
    assert transport.check_server(server)["name"] == "equiclass"


def test_addresses_and_layer_names():
    assert transport.server_root("127.0.0.1:8750") == "http://127.0.0.1:8750"
    assert transport.server_root("http://localhost:8750/discretize") == "http://localhost:8750"
    assert transport.server_root(None) == transport.DEFAULT_URL
    with pytest.raises(ValueError):
        transport.server_root("ftp://x")
    assert transport.DEFAULT_URL.endswith(":8750")
    assert transport.clean_layer_name("membrane") == "membrane"
    assert transport.clean_layer_name("roof::north") == "roof_north"
    assert transport.clean_layer_name("(roof)\t") == "roof"
    assert transport.choose_bases([("1", ""), ("2", None)], {}) == ["mesh01", "mesh02"]
    assert transport.choose_bases([("1", "A")], {"a": {"9"}, "a_2": {""}}) == ["A_3"]
    assert transport.class_name(7) == "C07" and transport.class_name(123) == "C123"


def test_the_default_url_is_the_servers_default_port():
    from equiclass.app import DEFAULT_HOST, DEFAULT_PORT
    assert transport.DEFAULT_URL == f"http://{DEFAULT_HOST}:{DEFAULT_PORT}"


def test_a_solve_in_the_background_keeps_the_caller_free(server):
    pending = transport.solve_in_background(to_json(grid_mesh(3)), {"tolerance": 1.0, "time_limit": 20},
                                            server, timeout=60)
    polls = 0
    while not pending.wait(0.01):  # what the command does between Rhino redraws
        polls += 1
        assert polls < 6000
    r = pending.result()
    assert pending.done and r.n_faces == 18 and pending.elapsed >= 0
    # errors come out of result(), as from solve()
    gone = transport.solve_in_background(to_json(grid_mesh(2)), {}, f"http://127.0.0.1:{free_port()}")
    assert gone.wait(10)
    with pytest.raises(transport.ServerNotRunning):
        gone.result()
    with pytest.raises(ValueError, match="unknown option"):  # refused before a thread starts
        transport.solve_in_background(to_json(grid_mesh(2)), {"colour": 1})


# ------------------------------------------------------------------------------------------------
# under a real CPython 3.9, the interpreter Rhino 8 embeds

def test_the_transport_runs_under_python39(server, tmp_path):
    found = python39()
    if found is None:
        pytest.skip("no CPython 3.9 on this machine (set PYTHON39 to one)")
    import subprocess
    cmd, env = found
    (tmp_path / "mesh.json").write_text(to_json(grid_mesh(4)), encoding="utf-8")
    script = (
        "import json, sys\n"
        "sys.path.insert(0, sys.argv[1])\n"
        "import equiclass_transport as t\n"
        "t.check_server(sys.argv[2])\n"
        "mesh = open(sys.argv[3], encoding='utf-8').read()\n"
        "p = t.solve_in_background(mesh, {'tolerance': 1.0, 'classes': 2, 'time_limit': 20}, sys.argv[2],\n"
        "                          units='Millimeters', layers=t.EXTRA_LAYERS)\n"
        "while not p.wait(0.05): pass\n"
        "r = p.result()\n"
        "print(json.dumps({'faces': r.n_faces, 'counts': r.counts, 'labels': r.labels,\n"
        "                  'user': t.mesh_user_strings(r, {}), 'lines': t.summary_lines('m', r, 'Meters'),\n"
        "                  'colors': t.class_colors(r.n_classes),\n"
        "                  'dots': len(r.layers['labels']['objects'])}))\n"
        "try:\n"
        "    t.check_server('http://127.0.0.1:%s' % sys.argv[4])\n"
        "except t.ServerNotRunning as e:\n"
        "    print(json.dumps({'not_running': str(e)}))\n")
    p = subprocess.run(cmd + ["-c", script, str(PLUGIN), server, str(tmp_path / "mesh.json"),
                              str(free_port())], capture_output=True, text=True, timeout=60, env=env)
    assert p.returncode == 0, p.stderr
    out, gone = (json.loads(line) for line in p.stdout.splitlines())
    assert out["faces"] == 32 and sum(out["counts"]) == 32 and len(out["labels"]) == 32
    assert json.loads(out["user"]["equiclass.labels"]) == out["labels"]
    assert out["lines"][0].startswith("equiclass: m: 32 faces")
    assert [tuple(c) for c in out["colors"]] == transport.class_colors(len(out["counts"]))
    assert out["dots"] == 32  # the labels layer, a dot per face, read by 3.9 too
    assert "equiclass serve" in gone["not_running"]


def test_the_extra_layers_are_asked_for_by_name(server):
    """``?layers=`` names layers of the .3dm writer; another name is refused with a sentence, and
    without the query the answer is what ComputeFetch callers always got."""
    import urllib.error
    import urllib.request
    body = json.dumps(transport.build_request(to_json(grid_mesh(2, size=1.0)), {"time_limit": 10})).encode()

    def post(query):
        req = urllib.request.Request(server + transport.FETCH_PATH + query, data=body, method="POST",
                                     headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=60) as resp:
                return resp.status, json.loads(resp.read())
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read())
    status, answer = post("?layers=labels,sheets")
    assert status == 400 and "unknown layers sheets" in answer["error"]["message"]
    status, answer = post("")
    assert status == 200 and "layers" not in answer
    status, answer = post("?layers=nesting&units=Meters")
    assert status == 200 and set(answer["layers"]) == {"nesting", "warnings"}
    (border,) = [o for o in answer["layers"]["nesting"]["objects"] if o["name"] == "sheet_001"]
    xs = [p[0] for p in border["points"]]
    assert max(xs) - min(xs) == pytest.approx(3.21)  # the 3210 mm sheet, in the document's metres
    assert border["user"]["units"] == "m"


def quad_mesh(nx: int = 4, ny: int = 3, w: float = 2000.0, h: float = 1000.0) -> rhino3dm.Mesh:
    """A grid of 2:1 rectangles on a cylinder (every quad planar), as quads."""
    m = rhino3dm.Mesh()
    radius = 4000.0
    for j in range(ny + 1):
        for i in range(nx + 1):
            t = (i * w / nx) / radius
            m.Vertices.AddPoint3d(radius * math.sin(t), j * h / ny, radius * (math.cos(t) - 1.0))
    for j in range(ny):
        for i in range(nx):
            a = j * (nx + 1) + i
            m.Faces.AddFace(a, a + 1, a + nx + 2, a + nx + 1)
    m.Normals.ComputeNormals()
    return m


def plane_area_and_centroid(points):
    """Area and area centroid of a planar polygon, computed in its own 2D frame (shoelace)."""
    import numpy as np
    P = np.asarray(points, float)
    if len(P) > 3 and np.allclose(P[0], P[-1]):
        P = P[:-1]
    o = P[0]
    u = P[1] - o
    u /= np.linalg.norm(u)
    n = np.cross(P[1] - o, P[2] - o)
    n /= np.linalg.norm(n)
    v = np.cross(n, u)
    xy = np.stack([(P - o) @ u, (P - o) @ v], 1)
    x, y = xy[:, 0], xy[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    a = cross.sum() / 2
    cx, cy = ((x + x1) * cross).sum() / (6 * a), ((y + y1) * cross).sum() / (6 * a)
    return abs(a), o + cx * u + cy * v


def test_polygon_panels_have_their_real_area_centroid_and_sides(server):
    """Polygons=Yes: a 2:1 rectangle's outline says its area (not that of its first three corners,
    half of it), its label sits at its centre, and it carries ``sides`` as the .3dm writer writes."""
    from equiclass.core.result import result_from_json
    from equiclass.io.model3dm import add_result_to_model
    mesh = quad_mesh()
    opts = {"tolerance": 0.5, "classes": 1, "polygons": True, "time_limit": 20}
    r = transport.solve(to_json(mesh), opts, server, timeout=60)
    assert all(c.get("sides") == 4 for c in r.classes)
    for i in range(r.n_classes):
        area, centre = plane_area_and_centroid(r.outline_points[i])
        ous = transport.outline_user_strings(i, r)
        assert ous["sides"] == "4"
        assert float(ous["area"]) == pytest.approx(area, rel=1e-9)
        assert float(ous["area"]) == pytest.approx(2000.0 * 1000.0 / 12, rel=0.02)  # one rectangle
        assert transport.label_point(r, i) == pytest.approx(tuple(centre), abs=1e-6)
    # the same result through the .3dm writer: the very same user strings on the outlines
    import urllib.request
    vertices = [[p.X, p.Y, p.Z] for p in mesh.Vertices.ToPoint3dArray()]
    faces = [list(mesh.Faces[i]) for i in range(len(mesh.Faces))]
    req = urllib.request.Request(server + "/api/v1/discretize", method="POST",
                                 data=json.dumps({"vertices": vertices, "faces": faces,
                                                  "options": opts}).encode(),
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=60) as resp:
        rest = json.loads(resp.read())
    assert rest["labels"] == r.labels
    f = rhino3dm.File3dm()
    add_result_to_model(f, result_from_json(rest), "roof")
    names = [transport.class_name(i) for i in range(r.n_classes)]
    curves = [o for o in f.Objects if isinstance(o.Geometry, rhino3dm.PolylineCurve)
              and o.Attributes.Name in names]
    assert [c.Attributes.Name for c in curves] == names
    for i, curve in enumerate(curves):
        theirs = dict(curve.Attributes.GetUserStrings())
        ours = transport.outline_user_strings(i, r)
        assert set(theirs) == set(ours)
        for key in ours:
            if key in ("area", "edge_lengths"):
                assert json.loads(ours[key]) == pytest.approx(json.loads(theirs[key]), rel=1e-9), key
            else:
                assert ours[key] == theirs[key], key
