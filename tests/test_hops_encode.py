"""How the Hops answer is read and written fast: the request's nesting depth measured without
decoding, and answers whose large outputs are JSON text made once (``hops.Raw``), written into the
envelope as they are."""
from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from equiclass.app import hops

# strings with what confuses a bracket counter: brackets, quotes, backslashes, escapes
_text = st.text(alphabet=st.sampled_from(list('ab[]{}"\\/\n\u00e9')), max_size=12)
_json = st.recursive(st.none() | st.booleans() | st.integers() | _text,
                     lambda kids: st.lists(kids, max_size=4)
                     | st.dictionaries(_text, kids, max_size=4), max_leaves=30)


def _depth(x) -> int:
    if isinstance(x, list):
        return 1 + max((_depth(v) for v in x), default=0)
    if isinstance(x, dict):
        return 1 + max((_depth(v) for v in x.values()), default=0)
    return 0


@settings(max_examples=300, deadline=None)
@given(_json, st.booleans())
def test_json_depth_is_the_nesting_of_the_document_whatever_its_strings_hold(doc, ascii_only):
    raw = json.dumps(doc, ensure_ascii=ascii_only).encode("utf-8")
    assert hops.json_depth(raw) == _depth(doc)


def test_json_depth_reads_a_long_string_in_one_piece():
    # a megabyte of base64 with escaped quotes inside, as a mesh item arrives
    data = json.dumps({"data": "QUJD" * 250_000 + '\\"[[[' + "x" * 1000})
    raw = json.dumps({"values": [{"InnerTree": {"{0}": [{"data": data}]}}]}).encode()
    assert hops.json_depth(raw) == 6
    assert hops.json_depth(b'[[["unterminated [[[') == 3


_items = st.lists(st.fixed_dictionaries({"type": _text, "data": _text}), max_size=5)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(_text, _items, st.booleans()), max_size=4), _json)
def test_an_answer_with_raw_items_is_the_answer_with_the_items(outputs, extra):
    # the same envelope, once with plain item lists and once with some of them made once as text
    plain = {"values": [{"ParamName": n, "InnerTree": {"{0}": items}} for n, items, _ in outputs],
             "extra": extra, "warnings": ['"raw-0:0"', "raw-"]}
    raw = {"values": [{"ParamName": n, "InnerTree": {"{0}": hops.raw_items(items) if r else items}}
                      for n, items, r in outputs],
           "extra": extra, "warnings": ['"raw-0:0"', "raw-"]}
    text = hops.dumps(raw)
    assert json.loads(text) == json.loads(json.dumps(plain))
    assert text == json.dumps(plain, separators=(",", ":"))


def test_raw_items_count_and_read_back():
    items = [hops.encode_item("Integer", 3), hops.encode_item("Number", 0.5)]
    r = hops.raw_items(items)
    assert len(r) == 2 and r.items() == items
    assert hops.int_items([0, -7, 2**31 - 1]).items() == [hops.encode_item("Integer", v)
                                                          for v in (0, -7, 2**31 - 1)]
    tree = hops.output_tree("Labels", {(0, 1): r})
    assert tree["InnerTree"]["{0;1}"] is r
    assert json.loads(hops.dumps([r, r, {"a": r}])) == [items, items, {"a": items}]
    with pytest.raises(TypeError):
        hops.dumps({"x": object()})
    assert hops.dumps({"x": object()}, default=lambda o: "obj") == '{"x":"obj"}'


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(4, 8), st.integers(0, 5)), min_size=1, max_size=5),
       st.integers(0, 2**31))
def test_curve_items_made_from_arrays_are_the_items_of_each_curve(sizes, seed):
    # what the Sheets output sends: the items json.dumps writes for each curve's Encode() text,
    # and Grasshopper reads each back as the polyline it was made from
    import numpy as np
    import rhino3dm

    from equiclass.io import archive
    from test_io_archive import closed_runs
    runs = closed_runs(sizes, seed, 50.0)
    raw = hops.archive_items("Curve", archive.polyline_runs_b64(runs), *archive.json_parts())
    polys = [p for R in runs for p in R]
    want = [hops.encode_item("Curve", archive.polyline_json(p)) for p in polys]
    assert len(raw) == len(polys)
    assert raw.text == json.dumps(want, separators=(",", ":"))
    for item, p in zip(raw.items(), polys):
        c = rhino3dm.CommonObject.Decode(json.loads(item["data"]))
        assert item["type"] == "Rhino.Geometry.PolylineCurve" and c.IsClosed
        got = np.array([[c.Point(i).X, c.Point(i).Y, c.Point(i).Z] for i in range(c.PointCount)])
        assert np.array_equal(got, p)
