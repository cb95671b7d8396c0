"""Who may call the server: the API key (RhinoComputeKey header, what Hops and compute_rhino3d
send), web pages (a foreign Origin), DNS rebinding (a Host that is not the server's name), and
``equiclass serve`` refusing to listen beyond loopback without a key."""
from __future__ import annotations

import http.client
import json
import os
import re
import subprocess
import sys

import compute_rhino3d.Grasshopper as gh
import compute_rhino3d.Util as cu
import pytest
import rhino3dm

from conftest import read_line_until, stop_process
from equiclass.app import create_app
from hops_emulator import HopsEmulator, LiveServer, grid_mesh, http_transport, rhino_mesh

KEY = "correct horse battery staple"
FAST_OPTS = {"tolerance": 1.0, "max_classes": 4}
V, F = grid_mesh(3)


@pytest.fixture(scope="module")
def keyed():
    s = LiveServer(create_app({"EQUICLASS_API_KEY": KEY,
                               "EQUICLASS_ALLOWED_ORIGINS": ["http://localhost:3000"]}))
    yield s
    s.close()


@pytest.fixture
def compute(keyed):
    """compute_rhino3d pointed at the keyed server; its module globals restored after."""
    old = (cu.url, cu.apiKey)
    cu.url = keyed.url + "/"
    yield cu
    cu.url, cu.apiKey = old


def _raw(server, method, path, body=None, headers=None):
    """(status, headers, JSON body) with exactly the headers given (Host included)."""
    c = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)
    try:
        c.putrequest(method, path, skip_host="Host" in (headers or {}))
        data = json.dumps(body).encode() if body is not None else b""
        for k, v in (headers or {}).items():
            c.putheader(k, v)
        if body is not None:
            c.putheader("Content-Type", "application/json")
        c.putheader("Content-Length", str(len(data)))
        c.endheaders(data)
        r = c.getresponse()
        raw = r.read()
        assert r.getheader("Content-Type", "").startswith("application/json"), raw[:200]
        return r.status, {k.lower(): v for k, v in r.getheaders()}, json.loads(raw)
    finally:
        c.close()


def test_compute_rhino3d_without_the_api_key_gets_a_json_401(compute):
    compute.apiKey = ""
    res = compute.ComputeFetch("equiclass/discretize", [rhino_mesh(V, F), FAST_OPTS])
    assert res["error"]["code"] == "missing_api_key"
    assert "RhinoComputeKey" in res["error"]["message"]
    t = gh.DataTree("Mesh")
    t.Append([0], [json.dumps(rhino_mesh(V, F).Encode())])
    res = gh.EvaluateDefinition(compute.url + "discretize", [t])
    assert res["values"] == [] and "API key" in res["errors"][0]
    compute.apiKey = KEY[:-1] + "X"
    res = compute.ComputeFetch("equiclass/discretize", [rhino_mesh(V, F), FAST_OPTS])
    assert res["error"]["code"] == "wrong_api_key"


def test_compute_rhino3d_with_the_api_key_solves(compute):
    compute.apiKey = KEY
    res = compute.ComputeFetch("equiclass/discretize", [rhino_mesh(V, F), FAST_OPTS])
    assert "error" not in res, res
    assert isinstance(compute.DecodeToCommonObject(res["mesh"]), rhino3dm.Mesh)
    assert len(res["labels"]) == len(F)


def test_hops_reads_the_description_without_the_key_and_solves_with_it(keyed):
    """Hops sends its GETs (the component URL twice, the function manager's ``GET /``) without
    ``RhinoComputeKey`` and only its solve POSTs with it: the descriptions are open, the solves
    are not."""
    inputs = {"Mesh": rhino_mesh(V, F), "Tolerance": 1.0, "MaxClasses": 4}
    h = HopsEmulator(http_transport(), keyed.url + "/discretize", api_key=KEY)
    assert [c["Uri"] for c in h.function_list()] == ["/discretize", "/discretize_polylines"]
    d = h.connect()                              # GET, GET: no key, and the inputs are built
    assert d.input_names[0] == "Mesh" and d.raw["Errors"] == []
    for method in ("GET", "HEAD", "OPTIONS"):
        for path in ("/", "/discretize", "/discretize_polylines", "/discretize/"):
            c = http.client.HTTPConnection("127.0.0.1", keyed.port, timeout=30)
            try:
                c.request(method, path)
                r = c.getresponse()
                r.read()
            finally:
                c.close()
            assert r.status == 200, (method, path, r.status)
    body = h.build_request(inputs)
    r = h.post(body)
    assert r.status == 200 and r.errors == [] and len(r.values("Labels")) == len(F)
    for key in (None, "wrong"):
        h.api_key = key
        r = h.post(body)
        assert r.status == 401 and r.body["values"] == [] and "API key" in r.errors[0]
        assert not r.cacheable
    # every other route keeps the key: the POSTs of compute_rhino3d and REST, /api/*, /version
    for method, path, payload in (("POST", "/grasshopper", {}), ("POST", "/equiclass/discretize", []),
                                  ("POST", "/api/v1/discretize", {}), ("POST", "/api/v1/jobs", {}),
                                  ("GET", "/api/v1/jobs", None), ("GET", "/api/v1/openapi.json", None),
                                  ("GET", "/version", None), ("POST", "/discretize", {})):
        st, hd, out = _raw(keyed, method, path, payload)
        assert st == 401 and "API key" in json.dumps(out), (method, path, st, out)
        assert hd.get("www-authenticate", "").startswith("RhinoComputeKey")
    # /health stays open (monitoring), and says nothing secret
    st, _, body = _raw(keyed, "GET", "/health")
    assert st == 200 and body["status"] == "ok" and KEY not in json.dumps(body)
    # and the OpenAPI document says which routes are open
    st, _, doc = _raw(keyed, "GET", "/api/v1/openapi.json", headers={"RhinoComputeKey": KEY})
    open_ops = {p for p, ops in doc["paths"].items() for op in ops.values()
                if op.get("security") == [] and "401" not in op["responses"]}
    assert st == 200 and open_ops == {"/", "/{name}", "/health"}
    assert doc["paths"]["/{name}"]["get"]["parameters"][0]["schema"]["enum"] == \
        ["discretize", "discretize_polylines"]


def test_a_foreign_origin_gets_a_json_403_even_with_the_key(keyed):
    for path, method, body in (("/solve", "POST", {}), ("/api/v1/discretize", "POST", {}),
                               ("/discretize", "GET", None), ("/health", "GET", None)):
        st, _, out = _raw(keyed, method, path, body,
                          {"Origin": "https://evil.example", "RhinoComputeKey": KEY})
        assert st == 403, (path, out)
        text = json.dumps(out)
        assert "Origin" in text and "refused" in text
    # an allowed origin passes through to the route
    st, _, out = _raw(keyed, "GET", "/discretize",
                      headers={"Origin": "http://localhost:3000", "RhinoComputeKey": KEY})
    assert st == 200 and out["Inputs"]


def test_a_rebinding_host_gets_a_json_403(keyed):
    port = keyed.port
    for host in (f"evil.example:{port}", "evil.example", f"127.0.0.1.evil.example:{port}"):
        st, _, out = _raw(keyed, "GET", "/discretize", headers={"Host": host, "RhinoComputeKey": KEY})
        assert st == 403 and out["error"]["code"] == "forbidden_host", (host, out)
    for host in (f"127.0.0.1:{port}", f"localhost:{port}", f"[::1]:{port}", "localhost"):
        st, _, out = _raw(keyed, "GET", "/discretize", headers={"Host": host, "RhinoComputeKey": KEY})
        assert st == 200, (host, out)


def test_without_a_key_the_loopback_server_is_open_but_still_checks_origin_and_host():
    a = create_app({"EQUICLASS_SCHEDULER": "inline"})
    c = a.test_client()
    assert c.get("/discretize").status_code == 200
    r = c.get("/discretize", headers={"Origin": "https://evil.example"})
    assert r.status_code == 403 and r.get_json()["error"]["code"] == "forbidden_origin"
    r = c.get("/discretize", headers={"Host": "evil.example"})
    assert r.status_code == 403 and r.get_json()["error"]["code"] == "forbidden_host"
    r = c.post("/solve", data=b"{}", headers={"Origin": "null"})  # a sandboxed page or file://
    assert r.status_code == 403 and r.get_json()["errors"]
    a.extensions["equiclass"].shutdown()


# --------------------------------------------------------------------------------------------
# equiclass serve


def _serve(*args, env=None, timeout=60):
    e = dict(os.environ)
    e.pop("EQUICLASS_API_KEY", None)
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "equiclass", "serve", *args],
                          capture_output=True, text=True, timeout=timeout, env=e)


def test_serve_refuses_a_non_loopback_address_without_a_key():
    r = _serve("--host", "0.0.0.0", "--port", "0")
    assert r.returncode == 2 and "API key" in r.stderr and "--insecure" in r.stderr


def test_serve_refuses_an_unreadable_or_empty_key_file(tmp_path):
    r = _serve("--api-key-file", str(tmp_path / "missing.txt"), "--port", "0")
    assert r.returncode == 2 and "cannot read the API key file" in r.stderr
    (tmp_path / "empty.txt").write_text("\n")
    r = _serve("--api-key-file", str(tmp_path / "empty.txt"), "--port", "0")
    assert r.returncode == 2 and "is empty" in r.stderr


@pytest.mark.parametrize("how", ["file", "env"])
def test_serve_with_a_key_requires_it(tmp_path, how):
    args, env = ["--port", "0", "--threads", "2", "--workers", "1"], {}
    if how == "file":
        (tmp_path / "key.txt").write_text(KEY + "\n")
        args += ["--api-key-file", str(tmp_path / "key.txt")]
    else:
        env["EQUICLASS_API_KEY"] = KEY
    e = dict(os.environ)
    e.update(env)
    proc = subprocess.Popen([sys.executable, "-m", "equiclass", "serve", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=e)
    try:
        lines = read_line_until(proc, lambda text: re.search(
            r"(http://127\.0\.0\.1:\d+)/discretize", text) and "API key is required" in text,
            timeout=60)
        url = re.search(r"(http://127\.0\.0\.1:\d+)/discretize", lines).group(1)
        send = http_transport()
        st, ctype, body = send("GET", url + "/discretize", None, {})   # as Hops: no key
        assert st == 200 and ctype.startswith("application/json") and json.loads(body)["Inputs"]
        solve = json.dumps({"pointer": "discretize", "values": []}).encode()
        st, ctype, body = send("POST", url + "/solve", solve, {})
        assert st == 401 and ctype.startswith("application/json")
        assert "API key" in json.loads(body)["errors"][0]
        st, _, body = send("POST", url + "/solve", solve, {"RhinoComputeKey": KEY})
        assert st == 400 and "no mesh" in json.loads(body)["errors"][0]   # past the key check
    finally:
        stop_process(proc)


def test_serve_on_localhost_prints_the_127_0_0_1_urls():
    """Pasted into Hops, http://localhost:PORT may try ::1 first on Windows; the banner gives the
    IPv4 loopback address the server listens on, and that URL answers."""
    e = dict(os.environ)
    e.pop("EQUICLASS_API_KEY", None)
    proc = subprocess.Popen([sys.executable, "-m", "equiclass", "serve", "--host", "localhost",
                             "--port", "0", "--threads", "2", "--scheduler", "inline"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=e)
    try:
        text = read_line_until(proc, lambda t: "compute_rhino3d" in t, timeout=60)
        urls = re.findall(r"http://[^\s\"]+", text)
        assert urls and all(u.startswith("http://127.0.0.1:") for u in urls), text
        assert "localhost" not in text
        url = re.search(r"Hops component URL.*?(http://\S+/discretize)", text).group(1)
        st, _, body = http_transport()("GET", url, None, {})
        assert st == 200 and json.loads(body)["Inputs"]
    finally:
        stop_process(proc)
