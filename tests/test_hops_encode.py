"""How the Hops answer is read and written fast: the request's nesting depth measured without
decoding, and answers whose large outputs are JSON text made once (``hops.Raw``), written into the
envelope as they are."""
from __future__ import annotations

import json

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
