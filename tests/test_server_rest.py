"""The REST API, the jobs and the OpenAPI document, through Flask's test client."""
from __future__ import annotations

import json
import time

import pytest

import equiclass
from answer_checks import check_answer, diagonal
from conftest import MOVING_MAX_CLASSES, MOVING_TOLERANCE
from equiclass.app import create_app
from hops_emulator import grid_mesh

FAST = {"tolerance": 1.0, "max_classes": 4}
MOVING = {"tolerance": MOVING_TOLERANCE, "max_classes": MOVING_MAX_CLASSES}


@pytest.fixture(scope="module")
def app():
    a = create_app({"EQUICLASS_JOB_WORKERS": 2})
    yield a
    a.extensions["equiclass"].shutdown()


@pytest.fixture(scope="module")
def client(app):
    return app.test_client()


def _strict(r) -> dict:
    """The body as strict JSON (no NaN/Infinity), and it must be JSON, never HTML."""
    assert r.mimetype == "application/json", r.get_data()[:200]

    def no_constant(c):
        raise AssertionError(f"non-standard JSON constant {c}")
    return json.loads(r.get_data(as_text=True), parse_constant=no_constant)


def _post(client, path, body):
    data = body if isinstance(body, (bytes, str)) else json.dumps(body)
    return client.post(path, data=data)  # no Content-Type, as compute_rhino3d posts


def check_result_json(V, F, d, reference):
    """The result JSON against discretize's answer and a fit of its own (answer_checks)."""
    tol = MOVING_TOLERANCE / 100 * diagonal(V)
    assert d["stats"]["tolerance"] == pytest.approx(tol, rel=1e-9)
    check_answer(V, F, d["vertices"], d["labels"], [c["outline"] for c in d["classes"]],
                 tolerance=tol, reference=reference.vertices, panels=d["panels"], gaps=d["gaps"],
                 max_gap=d["stats"]["max_gap"], counts=[c["count"] for c in d["classes"]])
    assert d["labels"] == reference.labels.tolist()


def test_discretize_returns_the_result_json(client, moving_mesh, moving_reference):
    V, F = moving_mesh
    r = _post(client, "/api/v1/discretize",
              {"vertices": V.tolist(), "faces": F.tolist(), "options": MOVING})
    assert r.status_code == 200
    d = _strict(r)
    for key in ("vertices", "faces", "labels", "classes", "panels", "stats", "warnings"):
        assert key in d
    assert len(d["labels"]) == len(F) and len(d["vertices"]) == len(V)
    assert d["faces"] == F.tolist()
    assert sum(c["count"] for c in d["classes"]) == len(F)
    assert [c["id"] for c in d["classes"]] == list(range(len(d["classes"])))
    for key in ("tolerance", "max_gap", "max_deviation", "iterations", "converged", "seconds"):
        assert key in d["stats"]
    check_result_json(V, F, d, moving_reference)
    r2 = _post(client, "/api/v1/discretize",
               {"vertices": V.tolist(), "faces": F.tolist(), "options": MOVING})
    assert r2.headers["X-Equiclass-Cache"] == "hit" and _strict(r2)["labels"] == d["labels"]


V0, F0 = grid_mesh(2)
GOOD = {"vertices": V0.tolist(), "faces": F0.tolist()}


@pytest.mark.parametrize("body,status,words", [
    (b"{not json", 400, "not valid JSON"),
    (b"", 400, "empty"),
    ([1, 2], 400, "JSON object"),
    ({"faces": F0.tolist()}, 400, "'vertices'"),
    ({"vertices": "0 0 0", "faces": F0.tolist()}, 400, "must be a list"),
    ({**GOOD, "colour": "red"}, 400, "'colour'"),
    ({**GOOD, "options": {"tolerence": 1}}, 422, "unknown option 'tolerence'"),
    ({**GOOD, "options": {"tolerance": "abc"}}, 422, "tolerance must be a number"),
    ({**GOOD, "options": [1]}, 422, "options must be an object"),
    ({"vertices": [["a", 0, 0]] * 3, "faces": [[0, 1, 2]]}, 422, "vertices"),
    ({"vertices": V0.tolist(), "faces": [[0, 1, 99]]}, 422, "outside"),
    ({"vertices": [[0, 0, 0], [1, 0, 0], [2, 0, 0]], "faces": [[0, 1, 2]]}, 422, "zero area"),
    ({"vertices": [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], "faces": [[0, 1, 2, 3]]}, 422,
     "not triangles"),
    (b'{"vertices": [[0, 0, 0], [1, 0, 0], [NaN, 1, 0]], "faces": [[0, 1, 2]]}', 422, "NaN"),
], ids=["malformed", "empty", "list", "no vertices", "vertices text", "unknown field",
        "unknown option", "option type", "options list", "vertex text", "index range",
        "degenerate", "quad", "nan"])
def test_bad_input_gets_a_json_4xx(client, body, status, words):
    r = _post(client, "/api/v1/discretize", body)
    assert r.status_code == status, r.get_data()[:300]
    err = _strict(r)["error"]
    assert words in err["message"], err
    assert client.get("/health").status_code == 200


def test_mesh_errors_name_the_offending_faces(client):
    V = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [3, 0, 0]]
    r = _post(client, "/api/v1/discretize", {"vertices": V, "faces": [[0, 1, 2], [1, 3, 4]]})
    err = _strict(r)["error"]
    assert r.status_code == 422 and err["code"] == "bad_mesh"
    assert err["mesh"]["problem"] == "zero_area" and err["mesh"]["indices"] == [1]


def test_too_many_faces_is_413():
    a = create_app({"EQUICLASS_MAX_FACES": 10})
    try:
        r = _post(a.test_client(), "/api/v1/discretize", GOOD | {"faces": grid_mesh(3)[1].tolist(),
                                                                  "vertices": grid_mesh(3)[0].tolist()})
        assert r.status_code == 413 and _strict(r)["error"]["code"] == "mesh_too_large"
    finally:
        a.extensions["equiclass"].shutdown()


def test_unknown_routes_and_methods_are_json(client):
    r = client.get("/api/v1/nothing/here")
    assert r.status_code == 404 and _strict(r)["error"]["code"] == "not_found"
    r = client.get("/api/v1/discretize")
    assert r.status_code == 405 and "POST" in r.headers["Allow"] and _strict(r)["error"]
    r = client.put("/solve")
    assert r.status_code == 405 and _strict(r)["errors"]


def test_health_and_version(client):
    h = _strict(client.get("/health"))
    assert h["status"] == "ok" and "cache" in h
    v = _strict(client.get("/version"))
    import equiclass
    assert v["version"] == equiclass.__version__ and \
        v["components"] == ["discretize", "discretize_polylines"]


# --------------------------------------------------------------------------------------------
# OpenAPI


def test_openapi_document_is_valid_and_describes_every_route(app, client):
    from openapi_spec_validator import validate
    doc = _strict(client.get("/api/v1/openapi.json"))
    validate(doc)
    documented = {(p, m.upper()) for p, ops in doc["paths"].items() for m in ops}
    for rule in app.url_map.iter_rules():
        if rule.endpoint == "static":
            continue
        path = rule.rule.replace("<", "{").replace(">", "}")
        for method in rule.methods - {"HEAD", "OPTIONS"}:
            assert (path, method) in documented, f"{method} {path} is not in the OpenAPI document"
    routes = {(r.rule.replace("<", "{").replace(">", "}"), m) for r in app.url_map.iter_rules()
              for m in r.methods}
    for p, m in documented:
        assert (p, m) in routes, f"the OpenAPI document lists {m} {p}, which the app does not serve"


def test_openapi_request_schema_accepts_what_the_server_accepts(client):
    import jsonschema
    doc = _strict(client.get("/api/v1/openapi.json"))
    schemas = doc["components"]["schemas"]
    resolver_doc = {"components": {"schemas": schemas}}
    req = dict(schemas["DiscretizeRequest"], components=resolver_doc["components"])
    jsonschema.validate({**GOOD, "options": FAST}, req)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**GOOD, "options": {"tolerence": 1}}, req)


# --------------------------------------------------------------------------------------------
# jobs


def _poll(client, job_id, until, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        j = _strict(client.get(f"/api/v1/jobs/{job_id}"))
        if until(j):
            return j
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} did not get there in {timeout} s: {j}")


def test_job_runs_in_the_background_and_returns_the_result(client):
    V, F = grid_mesh(8, seed=5)                      # not solved by this app before: no warm start
    r = _post(client, "/api/v1/jobs", {"vertices": V.tolist(), "faces": F.tolist(),
                                       "options": MOVING})
    assert r.status_code == 202
    job = _strict(r)
    assert r.headers["Location"] == f"/api/v1/jobs/{job['id']}"
    assert job["state"] in ("queued", "running", "done")
    j = _poll(client, job["id"], lambda j: j["state"] in ("done", "failed", "cancelled"))
    assert j["state"] == "done", j
    assert len(j["result"]["labels"]) == len(F)
    assert j["progress"]["classes"] == len(j["result"]["classes"])
    ref = equiclass.discretize(V, F, **MOVING)
    assert ref.stats["iterations"] > 0
    check_result_json(V, F, j["result"], ref)
    assert _strict(client.get(f"/api/v1/jobs/{job['id']}?result=false")).get("result") is None
    assert job["id"] in [x["id"] for x in _strict(client.get("/api/v1/jobs"))["jobs"]]
    # a finished job is forgotten on DELETE
    r = client.delete(f"/api/v1/jobs/{job['id']}")
    assert r.status_code == 200 and _strict(r)["deleted"] is True
    assert client.get(f"/api/v1/jobs/{job['id']}").status_code == 404


def test_job_cancelled_mid_run(client):
    V, F = grid_mesh(16, seed=2)
    body = {"vertices": V.tolist(), "faces": F.tolist(),
            "options": {"tolerance": 0.0001, "max_classes": 400, "time_limit": 60}}
    job = _strict(_post(client, "/api/v1/jobs", body))
    running = _poll(client, job["id"],
                    lambda j: j["state"] == "running" and j["progress"].get("iteration") is not None
                    or j["state"] in ("done", "failed"), timeout=30)
    assert running["state"] == "running", running
    assert {"iteration", "classes", "max_gap"} <= set(running["progress"])
    t0 = time.monotonic()
    r = client.delete(f"/api/v1/jobs/{job['id']}")
    assert r.status_code == 202
    j = _poll(client, job["id"], lambda j: j["state"] != "running", timeout=20)
    assert j["state"] == "cancelled" and "result" not in j
    assert time.monotonic() - t0 < 20
    # a cancelled run is not cached: the same mesh and options solve again (a cached answer
    # would be done at once, without running)
    entries = _strict(client.get("/health"))["cache"]["entries"]
    again = _strict(_post(client, "/api/v1/jobs", body))
    running = _poll(client, again["id"],
                    lambda j: j["state"] == "running" and j["progress"].get("iteration") is not None
                    or j["state"] in ("done", "failed"), timeout=30)
    assert running["state"] == "running", running
    assert client.delete(f"/api/v1/jobs/{again['id']}").status_code == 202
    assert _poll(client, again["id"], lambda j: j["state"] != "running", timeout=20)["state"] == \
        "cancelled"
    assert _strict(client.get("/health"))["cache"]["entries"] == entries


def test_unknown_job_is_404(client):
    assert _strict(client.get("/api/v1/jobs/nope"))["error"]["code"] == "unknown_job"
    assert client.delete("/api/v1/jobs/nope").status_code == 404


def test_job_queue_is_bounded():
    a = create_app({"EQUICLASS_JOB_WORKERS": 1, "EQUICLASS_MAX_ACTIVE_JOBS": 1})
    c = a.test_client()
    try:
        V, F = grid_mesh(16, seed=4)
        body = {"vertices": V.tolist(), "faces": F.tolist(),
                "options": {"tolerance": 0.0001, "max_classes": 400, "time_limit": 30}}
        first = _strict(_post(c, "/api/v1/jobs", body))
        r = _post(c, "/api/v1/jobs", body)
        assert r.status_code == 429 and _strict(r)["error"]["code"] == "busy"
        c.delete(f"/api/v1/jobs/{first['id']}")
        _poll(c, first["id"], lambda j: j["state"] in ("cancelled", "done", "failed"))
    finally:
        a.extensions["equiclass"].shutdown()
