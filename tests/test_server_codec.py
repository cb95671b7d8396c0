"""The Hops codec on its own: path keys, item decoding, output encoding (no solves)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from equiclass.app import create_app, hops
from equiclass.app.hops import HopsError
from hops_emulator import goo_from_resthopper


@pytest.mark.parametrize("key,path", [("0", (0,)), ("{0}", (0,)), ("{0;3}", (0, 3)),
                                      ("0;1", (0, 1)), (" { 2 ; 5 } ", (2, 5)), ("{}", ())])
def test_every_path_key_form_parses(key, path):
    assert hops.parse_path(key) == path


@pytest.mark.parametrize("key", ["{a}", "{0;}", "-1", "{0.5}"])
def test_a_bad_path_key_is_a_400(key):
    with pytest.raises(HopsError) as e:
        hops.parse_path(key)
    assert e.value.status == 400 and repr(key) in str(e.value)


@pytest.mark.parametrize("data,value", [("0.5", 0.5), ("1.0", 1.0), ("3", 3.0), (2, 2.0),
                                        (0.25, 0.25), ('"0.5"', 0.5), ("1e-3", 0.001)])
def test_numbers_as_hops_and_compute_rhino3d_send_them(data, value):
    assert hops.decode_number(data, "x") == value


@pytest.mark.parametrize("data", ["abc", "true", True, None, [1], "NaN", "Infinity"])
def test_what_is_not_a_number_is_refused(data):
    with pytest.raises(HopsError):
        hops.decode_number(data, "Tolerance input")


def test_integers_booleans_points():
    assert hops.decode_integer("5", "x") == 5 and hops.decode_integer(5.0, "x") == 5
    with pytest.raises(HopsError, match="whole number"):
        hops.decode_integer("2.5", "Classes input")
    assert hops.decode_boolean("true", "x") is True and hops.decode_boolean(False, "x") is False
    assert hops.decode_boolean("True", "x") is True and hops.decode_boolean(1, "x") is True
    with pytest.raises(HopsError):
        hops.decode_boolean("maybe", "x")
    assert hops.decode_point('{"X":1.0,"Y":2.0,"Z":3.0}', "x") == (1.0, 2.0, 3.0)
    assert hops.decode_point({"x": 1, "y": 2, "z": 3}, "x") == (1.0, 2.0, 3.0)
    assert hops.decode_point([1, 2, 3], "x") == (1.0, 2.0, 3.0)
    assert hops.decode_point(7, "x") == 7   # a vertex index, from scripts
    with pytest.raises(HopsError):
        hops.decode_point('{"X":1.0}', "x")


def test_output_items_read_back_as_grasshopper_reads_them():
    assert goo_from_resthopper(hops.encode_item("Integer", np.int64(3)), "Integer") == 3
    assert hops.encode_item("Integer", np.int64(3))["data"] == "3"
    x = 0.1 + 0.2
    assert goo_from_resthopper(hops.encode_item("Number", np.float64(x)), "Number") == x
    with pytest.raises(ValueError):
        hops.encode_item("Number", float("nan"))
    assert goo_from_resthopper(hops.encode_item("Boolean", np.bool_(True)), "Boolean") is True
    text = 'gap 0.2 mm "ok"\nsecond line \u2264 0.5 \u00b0'
    back = goo_from_resthopper(hops.encode_item("Text", text), "Text")
    assert back.isascii() and "\n" in back and "<=" in back and "second line" in back
    assert not back.startswith('"')
    # text that Hops would regex-unescape is shifted so that it arrives as written
    odd = hops.encode_item("Text", "{a\\b}")["data"]
    assert goo_from_resthopper({"type": "System.String", "data": odd}, "Text").strip() == "{a\\b}"


def test_output_tree_and_envelope_shape():
    t = hops.output_tree("Labels", {(0,): [hops.encode_item("Integer", 1)], (0, 2): []})
    assert t == {"ParamName": "Labels", "InnerTree": {"{0}": [{"type": "System.Int32", "data": "1"}],
                                                      "{0;2}": []}}
    e = hops.error_envelope("bad \u00e9 thing")
    assert e["values"] == [] and e["errors"] == ["bad ? thing"] and e["warnings"] == []


def test_parse_solve_request_is_liberal_in_what_it_accepts():
    req = hops.parse_solve_request({
        "pointer": "discretize", "modelunits": "Meters", "absolutetolerance": 0.01,
        "values": [{"ParamName": "RH_IN:Tolerance", "InnerTree": {"0;1": [{"data": 2}],
                                                                  "{0;0}": [{"data": "1.5"}]}},
                   {"ParamName": "Classes", "InnerTree": None},
                   {"ParamName": "Colour", "InnerTree": {}}]})
    # branches in path order, items without "type", prefixes stripped, unknown inputs reported
    assert [(it.path, it.data) for it in req.trees["Tolerance"]] == [((0, 0), "1.5"), ((0, 1), 2)]
    assert req.trees["Classes"] == [] and req.trees["Mesh"] == []
    assert req.unknown_inputs == ["Colour"] and req.model_units == "Meters"
    assert req.absolute_tolerance == 0.01
    with pytest.raises(HopsError):
        hops.parse_solve_request({"pointer": "discretize", "values": [{"InnerTree": {}}]})
    with pytest.raises(HopsError):
        hops.parse_solve_request({"pointer": "discretize", "values": {"a": 1}})
    with pytest.raises(HopsError):
        hops.parse_solve_request({"pointer": "discretize",
                                  "values": [{"ParamName": "Mesh", "InnerTree": {"{0}": [5]}}]})


def test_component_description_is_plain_json():
    d = hops.component_description("discretize")
    assert json.loads(json.dumps(d)) == d
    assert hops.component_description("/discretize") == d
    with pytest.raises(hops.UnknownComponent):
        hops.component_description("panelize")


def test_an_internal_error_is_a_json_500_and_the_server_keeps_serving(monkeypatch):
    from equiclass.app import runner
    from hops_emulator import HopsEmulator, flask_transport, grid_mesh, rhino_mesh

    app = create_app()
    try:
        c = app.test_client()

        def broken(*a, **k):
            raise RuntimeError("boom")
        monkeypatch.setattr(runner, "run_discretize", broken)
        h = HopsEmulator(flask_transport(c), "http://127.0.0.1:8750/discretize")
        V, F = grid_mesh(2)
        r = h.solve({"Mesh": rhino_mesh(V, F)})
        assert r.status == 500 and "boom" in r.errors[0] and r.body["values"] == []
        monkeypatch.undo()
        assert c.get("/health").status_code == 200
    finally:
        app.extensions["equiclass"].shutdown()


def test_result_cache_is_bounded_by_entries_and_faces():
    from types import SimpleNamespace

    from equiclass.app.cache import ResultCache

    def res(m, converged=True):
        return SimpleNamespace(faces=np.zeros((m, 3)), converged=converged)
    c = ResultCache(size=3, max_faces=100)
    for i in range(4):
        c.put(f"k{i}", res(10), 5.0)
    assert c.get("k0", 5.0) is None and c.get("k3", 5.0) is not None
    c.put("big", res(95), 5.0)           # pushes the others out by face count
    assert c.stats()["faces"] <= 100 and c.get("big", 5.0) is not None
    assert c.get("k3", 5.0) is None
    # an unconverged result answers only requests with no longer time limit ...
    c.put("slow", res(1, converged=False), 5.0)
    assert c.get("slow", 5.0) is not None and c.get("slow", 60.0) is None
    # ... and never replaces a better one
    c.put("slow", res(1, converged=False), 1.0)
    assert c.get("slow", 5.0) is not None
