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

import pytest
import rhino3dm

import compute_rhino3d.Grasshopper as gh
import compute_rhino3d.Util as cu
from equiclass.app import create_app
from hops_emulator import HopsEmulator, LiveServer, grid_mesh, http_transport, rhino_mesh

FAST = {"Tolerance": 1.0, "MaxClasses": 4}


@pytest.fixture(scope="module")
def server():
    s = LiveServer(create_app({"EQUICLASS_HOPS_TIME_BUDGET": 30.0, "MAX_CONTENT_LENGTH": 8 << 20}))
    old = cu.url
    cu.url = s.url + "/"
    yield s
    cu.url = old
    s.close()


def _get_json(url: str):
    with urllib.request.urlopen(url, timeout=10) as r:
        return r.status, r.headers.get("Content-Type"), json.loads(r.read())


def test_hops_over_http(server):
    h = HopsEmulator(http_transport(), server.url + "/discretize")
    h.connect()
    V, F = grid_mesh(3)
    r = h.solve({"Mesh": rhino_mesh(V, F), **FAST})
    assert r.status == 200, r.errors
    assert len(r.values("Labels")) == len(F)
    assert isinstance(r.single("Mesh"), rhino3dm.Mesh)
    assert sum(r.values("Counts")) == len(F)


def test_compute_rhino3d_evaluate_definition(server):
    """Brace-less path keys, items without "type", numbers as raw JSON values."""
    V, F = grid_mesh(3)
    mesh = rhino_mesh(V, F)
    t_mesh = gh.DataTree("Mesh")
    t_mesh.Append([0], [json.dumps(mesh.Encode())])
    t_tol = gh.DataTree("Tolerance")
    t_tol.Append([0], [1.0])
    t_max = gh.DataTree("MaxClasses")
    t_max.Append([0], [4])
    t_or = gh.DataTree("Oriented")
    t_or.Append([0], [False])
    res = gh.EvaluateDefinition(server.url + "/discretize", [t_mesh, t_tol, t_max, t_or])
    assert res["errors"] == [], res["errors"]
    trees = {v["ParamName"]: v["InnerTree"] for v in res["values"]}
    out_mesh = rhino3dm.CommonObject.Decode(json.loads(trees["Mesh"]["{0}"][0]["data"]))
    assert isinstance(out_mesh, rhino3dm.Mesh) and len(out_mesh.Faces) == len(F)
    labels = [int(it["data"]) for it in trees["Labels"]["{0}"]]
    counts = [int(it["data"]) for it in trees["Counts"]["{0}"]]
    assert len(labels) == len(F) and counts == [labels.count(i) for i in range(len(counts))]
    curves = [rhino3dm.CommonObject.Decode(json.loads(it["data"])) for it in trees["Outlines"]["{0}"]]
    assert len(curves) == len(counts) and all(c.IsClosed and c.PointCount == 4 for c in curves)


def test_compute_rhino3d_evaluate_definition_with_a_bad_input(server):
    t = gh.DataTree("Mesh")
    t.Append([0], [json.dumps(rhino3dm.LineCurve(rhino3dm.Point3d(0, 0, 0),
                                                 rhino3dm.Point3d(1, 0, 0)).Encode())])
    res = gh.EvaluateDefinition(server.url + "/discretize", [t])
    assert res["values"] == [] and "expected a Mesh, got a LineCurve" in res["errors"][0]
    res = gh.EvaluateDefinition(server.url + "/nothing", [t])
    assert "no component named 'nothing'" in res["errors"][0]


def test_compute_rhino3d_compute_fetch(server):
    """A JSON list [mesh, options] with no Content-Type; geometry comes back decodable."""
    V, F = grid_mesh(3)
    mesh = rhino_mesh(V, F)
    res = cu.ComputeFetch("equiclass/discretize", [mesh, {"tolerance": 1.0, "max_classes": 4}])
    out = cu.DecodeToCommonObject(res["mesh"])
    assert isinstance(out, rhino3dm.Mesh) and len(out.Vertices) == len(V)
    panels = cu.DecodeToCommonObject(res["panels"])
    assert isinstance(panels, rhino3dm.Mesh) and len(panels.Faces) == len(F)
    outlines = cu.DecodeToCommonObject(res["outlines"])
    assert len(outlines) == len(res["counts"]) and all(c.IsClosed for c in outlines)
    assert len(res["labels"]) == len(F) and sum(res["counts"]) == len(F)
    assert res["max_gap"] >= 0 and res["stats"]["max_gap"] == res["max_gap"]
    # the mesh alone takes the default options; a bad option is a JSON error, not a crash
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


def test_equiclass_serve_prints_the_component_url_and_serves():
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "equiclass", "serve", "--port", "0",
                             "--threads", "4"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=env)
    try:
        lines = []
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not any("Grasshopper definition" in x for x in lines):
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
        text = "".join(lines)
        m = re.search(r"Hops component URL.*?(http://127\.0\.0\.1:(\d+)/discretize)", text)
        assert m, text
        url = m.group(1)
        assert "equiclass_discretize.ghx" in text, text
        status, ctype, body = _get_json(url)
        assert status == 200 and ctype.startswith("application/json")
        assert [p["Name"] for p in body["Inputs"]][0] == "Mesh"
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
        proc.stdout.close()


def test_equiclass_serve_on_a_busy_port_says_so():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "equiclass", "serve", "--port", str(port)],
                           capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and f"cannot listen on 127.0.0.1:{port}" in r.stderr
