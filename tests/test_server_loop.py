"""The designer's loop through Hops: a slider step (a warm start from the cached answer) answers
with every output, certified like a cold answer; each output's cost is named in Server-Timing;
the same request again is answered from the cached items."""
from __future__ import annotations

import json

import numpy as np
import pytest
import rhino3dm

from answer_checks import check_rhino_answer, diagonal
from conftest import MOVING_MAX_CLASSES, MOVING_TOLERANCE
from equiclass.app import create_app
from hops_emulator import HopsEmulator, flask_transport, rhino_mesh

URL = "http://127.0.0.1:8750/discretize"
OUTPUTS = ["Mesh", "Labels", "Outlines", "Counts", "Panels", "MaxGap", "Report", "Sheets"]


@pytest.fixture(scope="module")
def loop(moving_mesh):
    # a budget no solve here reaches, even on a loaded machine (the gaps are checked)
    app = create_app({"EQUICLASS_HOPS_TIME_BUDGET": 300.0})
    client = app.test_client()
    hops = HopsEmulator(flask_transport(client), URL)
    hops.connect()
    V, F = moving_mesh
    mesh = rhino_mesh(V, F)

    def post(tolerance):
        body = json.dumps(hops.build_request({"Mesh": mesh, "Tolerance": tolerance,
                                              "MaxClasses": MOVING_MAX_CLASSES})).encode()
        r = client.post("/solve", data=body, content_type="application/json")
        timing = dict(p.strip().split(";dur=") for p in r.headers["Server-Timing"].split(","))
        return hops.decode_response(r.status_code, r.get_data()), timing, r.headers["X-Equiclass-Cache"]

    cold = post(MOVING_TOLERANCE)
    step = post(0.9 * MOVING_TOLERANCE)
    again = post(0.9 * MOVING_TOLERANCE)
    solver = app.extensions["equiclass"].solver
    yield {"V": V, "F": F, "cold": cold, "step": step, "again": again,
           "warm_starts": solver.warm_starts, "decoded_hits": solver.decoded_hits}
    app.extensions["equiclass"].shutdown()


def _every_output(resp, V, F, tolerance):
    assert resp.status == 200, resp.errors
    for name in OUTPUTS:
        assert resp.values(name), f"{name} is empty"
    mesh, panels = resp.single("Mesh"), resp.single("Panels")
    assert isinstance(mesh, rhino3dm.Mesh) and isinstance(panels, rhino3dm.Mesh)
    assert len(mesh.Normals) == len(mesh.Vertices)            # shaded in the viewport
    assert len(panels.VertexColors) == len(panels.Vertices) == 3 * len(F)
    labels, counts = resp.values("Labels"), resp.values("Counts")
    assert len(labels) == len(F) and len(resp.values("Outlines")) == len(counts)
    assert np.array_equal(np.bincount(labels, minlength=len(counts)), counts)
    gap = resp.single("MaxGap")
    abs_tol = tolerance / 100.0 * diagonal(V)
    assert gap <= abs_tol * (1 + 1e-9)
    check_rhino_answer(V, F, mesh, labels, resp.values("Outlines"), panels, tolerance=abs_tol,
                       max_gap=gap, counts=counts)
    sheets = resp.values("Sheets")
    assert all(isinstance(c, rhino3dm.PolylineCurve) and c.IsClosed for c in sheets)
    assert len(sheets) >= len(F) + 1                          # a border, then every panel
    assert "sheets (Sheets output)" in resp.single("Report")


def test_a_slider_step_answers_with_every_output(loop):
    V, F = loop["V"], loop["F"]
    resp, timing, cache = loop["step"]
    assert loop["warm_starts"] == 1 and cache == "miss"       # re-solved from the cold answer
    assert loop["decoded_hits"] == 2        # the step and the repeat: the same mesh, decoded once
    _every_output(resp, V, F, 0.9 * MOVING_TOLERANCE)
    _every_output(loop["cold"][0], V, F, MOVING_TOLERANCE)
    assert resp.values("Labels") != loop["cold"][0].values("Labels") or \
        resp.single("MaxGap") != loop["cold"][0].single("MaxGap")


def test_each_output_is_timed_and_a_repeat_builds_none(loop):
    _, timing, _ = loop["step"]
    for name in OUTPUTS:
        assert f"out.{name}" in timing, name
    assert {"decode", "solve", "encode"} <= set(timing)
    resp, again, cache = loop["again"]
    assert cache == "hit"
    # the same request again: only the Report is written anew (it says the answer is cached)
    assert {k for k in again if k.startswith("out.")} == {"out.Report"}
    assert "cache" in resp.single("Report")
    step = loop["step"][0]
    for name in ("Mesh", "Labels", "Outlines", "Counts", "Panels", "MaxGap", "Sheets"):
        assert resp.raw_items[name] == step.raw_items[name], name
