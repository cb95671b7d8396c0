"""A real waitress server on a free loopback port: Hops over HTTP, the real compute_rhino3d client,
concurrent solves, and ``equiclass serve`` itself."""
from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import time
import urllib.request
from concurrent.futures import ThreadPoolExecutor

import compute_rhino3d.Grasshopper as gh
import compute_rhino3d.Util as cu
import pytest
import rhino3dm

from answer_checks import check_rhino_answer, diagonal
from conftest import MOVING_MAX_CLASSES, MOVING_TOLERANCE, read_line_until
from equiclass.app import create_app
from hops_emulator import HopsEmulator, LiveServer, grid_mesh, http_transport, rhino_mesh

FAST = {"Tolerance": 1.0, "MaxClasses": 4}
MOVING = {"Tolerance": MOVING_TOLERANCE, "MaxClasses": MOVING_MAX_CLASSES}


@pytest.fixture(scope="module")
def server():
    s = LiveServer(create_app({"EQUICLASS_HOPS_TIME_BUDGET": 300.0, "MAX_CONTENT_LENGTH": 8 << 20}))
    old = cu.url
    cu.url = s.url + "/"
    yield s
    cu.url = old
    s.close()


def _get_json(url: str):
    with urllib.request.urlopen(url, timeout=10) as r:
        return r.status, r.headers.get("Content-Type"), json.loads(r.read())


def _tolerance(V):
    return MOVING_TOLERANCE / 100 * diagonal(V)


def test_hops_over_http(server, moving_mesh, moving_reference):
    """The moving mesh is solved at MOVING only on this server (so never warm-started from
    another answer): Hops, EvaluateDefinition and ComputeFetch all get discretize's answer."""
    s = server
    h = HopsEmulator(http_transport(), s.url + "/discretize")
    h.connect()
    V, F = moving_mesh
    r = h.solve({"Mesh": rhino_mesh(V, F), **MOVING})
    assert r.status == 200, r.errors
    assert isinstance(r.single("Mesh"), rhino3dm.Mesh)
    check_rhino_answer(V, F, r.single("Mesh"), r.values("Labels"), r.values("Outlines"),
                       r.single("Panels"), tolerance=_tolerance(V),
                       reference=moving_reference.vertices, max_gap=r.single("MaxGap"),
                       counts=r.values("Counts"))
    assert r.values("Labels") == moving_reference.labels.tolist()


def test_compute_rhino3d_evaluate_definition(server, moving_mesh, moving_reference):
    """Brace-less path keys, items without "type", numbers as raw JSON values."""
    s = server
    V, F = moving_mesh
    mesh = rhino_mesh(V, F)
    t_mesh = gh.DataTree("Mesh")
    t_mesh.Append([0], [json.dumps(mesh.Encode())])
    t_tol = gh.DataTree("Tolerance")
    t_tol.Append([0], [MOVING_TOLERANCE])
    t_max = gh.DataTree("MaxClasses")
    t_max.Append([0], [MOVING_MAX_CLASSES])
    t_or = gh.DataTree("Oriented")
    t_or.Append([0], [False])
    res = gh.EvaluateDefinition(s.url + "/discretize", [t_mesh, t_tol, t_max, t_or])
    assert res["errors"] == [], res["errors"]
    trees = {v["ParamName"]: v["InnerTree"] for v in res["values"]}

    def decode(name):
        return [rhino3dm.CommonObject.Decode(json.loads(it["data"])) for it in trees[name]["{0}"]]
    out_mesh = decode("Mesh")[0]
    assert isinstance(out_mesh, rhino3dm.Mesh) and len(out_mesh.Faces) == len(F)
    labels = [int(it["data"]) for it in trees["Labels"]["{0}"]]
    counts = [int(it["data"]) for it in trees["Counts"]["{0}"]]
    curves = decode("Outlines")
    assert len(curves) == len(counts) and all(c.IsClosed and c.PointCount == 4 for c in curves)
    check_rhino_answer(V, F, out_mesh, labels, curves, decode("Panels")[0],
                       tolerance=_tolerance(V), reference=moving_reference.vertices,
                       max_gap=float(trees["MaxGap"]["{0}"][0]["data"]), counts=counts)


def test_compute_rhino3d_evaluate_definition_with_a_bad_input(server):
    t = gh.DataTree("Mesh")
    t.Append([0], [json.dumps(rhino3dm.LineCurve(rhino3dm.Point3d(0, 0, 0),
                                                 rhino3dm.Point3d(1, 0, 0)).Encode())])
    res = gh.EvaluateDefinition(server.url + "/discretize", [t])
    assert res["values"] == [] and "expected a Mesh, got a LineCurve" in res["errors"][0]
    res = gh.EvaluateDefinition(server.url + "/nothing", [t])
    assert "no component named 'nothing'" in res["errors"][0]


def test_compute_rhino3d_compute_fetch(server, moving_mesh, moving_reference):
    """A JSON list [mesh, options] with no Content-Type; geometry comes back decodable, and is
    discretize's answer, every panel within the tolerance of its face."""
    V, F = moving_mesh
    mesh = rhino_mesh(V, F)
    res = cu.ComputeFetch("equiclass/discretize",
                          [mesh, {"tolerance": MOVING_TOLERANCE, "max_classes": MOVING_MAX_CLASSES}])
    out = cu.DecodeToCommonObject(res["mesh"])
    assert isinstance(out, rhino3dm.Mesh) and len(out.Vertices) == len(V)
    panels = cu.DecodeToCommonObject(res["panels"])
    assert isinstance(panels, rhino3dm.Mesh) and len(panels.Faces) == len(F)
    outlines = cu.DecodeToCommonObject(res["outlines"])
    assert len(outlines) == len(res["counts"]) and all(c.IsClosed for c in outlines)
    assert len(res["labels"]) == len(F) and sum(res["counts"]) == len(F)
    assert res["stats"]["max_gap"] == res["max_gap"]
    check_rhino_answer(V, F, out, res["labels"], outlines, panels, tolerance=_tolerance(V),
                       reference=moving_reference.vertices, max_gap=res["max_gap"],
                       counts=res["counts"])
    assert res["labels"] == moving_reference.labels.tolist()
    # the outline points beside the curves are the same outlines
    assert len(res["outline_points"]) == len(outlines)


def test_compute_rhino3d_compute_fetch_errors(server):
    V, F = grid_mesh(3)
    mesh = rhino_mesh(V, F)
    # a bad option is a JSON error, not a crash
    bad = cu.ComputeFetch("equiclass/discretize", [mesh, {"tolerance": -1}])
    assert "tolerance must be > 0" in bad["error"]["message"]
    bad = cu.ComputeFetch("equiclass/discretize", [{"data": "AAAA"}, {}])
    assert "could not be decoded" in bad["error"]["message"]


def test_compute_fetch_returns_the_sheets_of_the_hops_route(server):
    """ComputeFetch answers the Sheets (sheet borders and nested outlines) as the Hops route does,
    in the document units given by ?units=, from the same cached result."""
    V, F = grid_mesh(4, seed=3)
    h = HopsEmulator(http_transport(), server.url + "/discretize")
    r = h.solve({"Mesh": rhino_mesh(V, F), "Tolerance": 0.7, "MaxClasses": 6},
                modelunits="Millimeters")
    assert r.status == 200, r.errors
    hops_sheets = r.values("Sheets")
    assert hops_sheets and all(isinstance(c, rhino3dm.PolylineCurve) for c in hops_sheets)
    # the sheets are kept with the cached result: a re-solve hitting the cache does not nest again
    cache = server.app.extensions["equiclass"].solver.cache
    assert any("hops_sheets:millimeters" in e.extras for e in list(cache._d.values()))
    res = cu.ComputeFetch("equiclass/discretize?units=Millimeters",
                          [rhino_mesh(V, F), {"tolerance": 0.7, "max_classes": 6}])
    assert res["cached"] is True  # the Hops solve's result, with its sheets
    fetched = [cu.DecodeToCommonObject(c) for c in res["sheets"]]
    assert len(fetched) == len(hops_sheets)

    def pts(c):
        return [(round(p.X, 6), round(p.Y, 6)) for p in (c.Point(k) for k in range(c.PointCount))]
    assert [pts(c) for c in fetched] == [pts(c) for c in hops_sheets]
    assert res["sheets_summary"]["parts"] == len(F)
    assert "sheets (Sheets output)" in res["report"]


def test_four_and_more_concurrent_hops_solves(server):
    """Six solves at once (Hops sends up to 4) give exactly what the same solves give one by one
    on a fresh server: no state leaks between concurrent requests."""
    from hops_emulator import flask_transport
    opts = {"Tolerance": 0.1, "MaxClasses": 30}
    meshes = [grid_mesh(4 + (i % 3), seed=10 + i) for i in range(6)]
    ref_app = create_app()
    try:
        ref = HopsEmulator(flask_transport(ref_app.test_client()), "http://127.0.0.1/discretize")
        expected = [ref.solve({"Mesh": rhino_mesh(*VF), **opts}).values("Labels") for VF in meshes]
    finally:
        ref_app.extensions["equiclass"].shutdown()

    def one(VF):
        h = HopsEmulator(http_transport(), server.url + "/discretize")
        return h.solve({"Mesh": rhino_mesh(*VF), **opts})

    with ThreadPoolExecutor(max_workers=6) as pool:
        futs = [pool.submit(one, VF) for VF in meshes]
        # the server still answers while the solves run
        t0 = time.perf_counter()
        status, _, _ = _get_json(server.url + "/health")
        health_latency = time.perf_counter() - t0
        results = [f.result(timeout=120) for f in futs]
    assert status == 200 and health_latency < 5
    for (V, F), r, want in zip(meshes, results, expected):
        assert r.status == 200, r.errors
        assert r.values("Labels") == want
        assert sum(r.values("Counts")) == len(F)


def test_http_errors_are_json_not_html(server):
    send = http_transport()
    for method, path, body in [("POST", "/solve", b"{oops"), ("GET", "/no/such/page", None),
                               ("POST", "/api/v1/discretize", b"[]"),
                               ("POST", "/solve", b"x" * (9 << 20))]:
        status, ctype, raw = send(method, server.url + path, body, {})
        assert 400 <= status < 500, (path, status)
        assert ctype.startswith("application/json"), (path, ctype, raw[:100])
        json.loads(raw)
    status, _, _ = send("GET", server.url + "/health", None, {})
    assert status == 200


def test_equiclass_serve_prints_the_component_url_and_serves(processes):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = processes([sys.executable, "-m", "equiclass", "serve", "--port", "0", "--threads", "4"],
                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    text = read_line_until(proc, lambda t: "Grasshopper definition" in t, timeout=60)
    m = re.search(r"Hops component URL.*?(http://127\.0\.0\.1:(\d+)/discretize)", text)
    assert m, text
    url = m.group(1)
    assert "equiclass_discretize.ghx" in text, text
    status, ctype, body = _get_json(url)
    assert status == 200 and ctype.startswith("application/json")
    assert [p["Name"] for p in body["Inputs"]][0] == "Mesh"


def test_equiclass_serve_on_a_busy_port_says_so():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "equiclass", "serve", "--port", str(port)],
                           capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and f"cannot listen on 127.0.0.1:{port}" in r.stderr
