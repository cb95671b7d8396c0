"""Malformed request bodies around valid ones, for the fuzz of the live server.

Shared by ``tests/test_server_fuzz.py`` (hypothesis draws the mutation plans) and
``bench/bench_fuzz.py`` (a seeded random loop of 100,000+ cases).

A *target* is a valid request (method, path, JSON tree).  Geometry that Hops sends as a JSON
string inside a JSON value (an item's ``data``) is kept parsed under the marker key ``JSON`` so
that mutations reach inside it; :func:`serialize` writes it back as a string.  A *plan* is a list
of mutations ``(selector, kind, payload)``: ``selector`` picks a node of the tree (modulo the node
count), ``kind`` one of :data:`KINDS`, ``payload`` the JSON value to put there (or a depth, a cut
length).  :func:`check_answer` states what every answer must be.
"""
from __future__ import annotations

import copy
import json
import math
import random
import re
from typing import Any, Optional

import numpy as np

from hops_emulator import grid_mesh, resthopper_object, rhino_mesh

JSON = "\x00json"         # {JSON: tree}: a JSON value sent as a JSON string
DEEP = "\x00deep:"        # "\x00deep:N": N nested lists, written without recursion

KINDS = ("replace", "delete", "insert", "wrap_deep", "cut_string", "deep", "swap_type")

#: values that have broken JSON servers before
SPECIAL = [None, True, False, 0, -1, 1, 0.5, -0.0, 2**31, -2**31 - 1, 2**63, 10**30, 1e308, -1e308,
           5e-324, float("nan"), float("inf"), float("-inf"), "", "x", "NaN", "1e999", "0x10",
           "\u0000", "\ud7ff" * 3, "a" * 5000, [], {}, [[]], [None], [1, 2], [1, 2, 3, 4],
           [[0, 0, 0]], {"": None}, {"data": None}, {"type": None, "data": None}]


def _mesh_json(V, F) -> dict:
    """rhino3dm's Encode() as it is: a version 6 archive, labelled so ("archive3dm": 60)."""
    return rhino_mesh(V, F).Encode()


def targets() -> dict:
    """name -> (method, path, tree) of the valid requests the fuzz starts from."""
    V, F = grid_mesh(2)
    opts = {"tolerance": 1.0, "max_classes": 4, "time_limit": 1.0}
    rest = {"vertices": V.tolist(), "faces": F.tolist(), "options": opts}

    def item(value):
        it = resthopper_object(value)
        if it["type"].startswith("Rhino.Geometry."):
            it["data"] = {JSON: json.loads(it["data"])}
        return it

    values = [{"ParamName": "Mesh", "InnerTree": {"{0}": [{"type": "Rhino.Geometry.Mesh",
                                                           "data": {JSON: _mesh_json(V, F)}}]}},
              {"ParamName": "Tolerance", "InnerTree": {"{0}": [item(1.0)]}},
              {"ParamName": "MaxClasses", "InnerTree": {"{0}": [item(4)]}},
              {"ParamName": "Oriented", "InnerTree": {"{0}": [item(False)]}},
              {"ParamName": "Fixed", "InnerTree": {"{0}": [item(rhino_point(V[0]))]}},
              {"ParamName": "MaxDeviation", "InnerTree": {}}]
    hops = {"absolutetolerance": 0.001, "angletolerance": 1.0, "modelunits": "Millimeters",
            "dataversion": 7, "algo": None, "pointer": "discretize", "cachesolve": True,
            "values": values, "warnings": [], "errors": []}
    gh = {"algo": None, "pointer": "http://127.0.0.1:8750/discretize",
          "values": copy.deepcopy(values)}
    fetch = [_mesh_json(V, F), {"tolerance": 1.0, "max_classes": 4}]
    return {"rest": ("POST", "/api/v1/discretize", rest),
            "jobs": ("POST", "/api/v1/jobs", copy.deepcopy(rest)),
            "hops": ("POST", "/solve", hops),
            "grasshopper": ("POST", "/grasshopper", gh),
            "fetch": ("POST", "/equiclass/discretize", fetch)}


def rhino_point(p):
    import rhino3dm
    return rhino3dm.Point3d(*map(float, p))


# --------------------------------------------------------------------------------------------
# mutations


def nodes(tree: Any) -> list:
    """(container, key) of every value in the tree, the root as (None, None); iterative."""
    out = [(None, None)]
    stack = [tree]
    while stack:
        t = stack.pop()
        if isinstance(t, dict):
            for k, v in t.items():
                out.append((t, k))
                stack.append(v)
        elif isinstance(t, list):
            for i, v in enumerate(t):
                out.append((t, i))
                stack.append(v)
    return out


def _deep(depth: int) -> str:
    return f"{DEEP}{int(depth)}"


def _other_type(v: Any) -> Any:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, (int, float)):
        return [v] if isinstance(v, int) else str(v)
    if isinstance(v, str):
        return {"value": v} if len(v) > 20 else None
    if isinstance(v, list):
        return {str(i): x for i, x in enumerate(v[:4])}
    if isinstance(v, dict):
        return list(v.values())[:4]
    return 0


def apply(tree: Any, plan: list) -> Any:
    """The tree after the mutations of ``plan`` (the input is not changed)."""
    root = {"root": copy.deepcopy(tree)}
    for selector, kind, payload in plan:
        ns = nodes(root["root"])
        parent, key = ns[int(selector) % len(ns)]
        if parent is None:
            parent, key = root, "root"
        cur = parent[key]
        kind = KINDS[int(kind) % len(KINDS)]
        if kind == "replace":
            parent[key] = copy.deepcopy(payload)
        elif kind == "delete":
            if parent is root:
                root["root"] = None
            else:
                del parent[key]
        elif kind == "insert":
            if isinstance(cur, dict):
                cur[str(payload)[:12] if not isinstance(payload, str) else payload[:12]] = payload
            elif isinstance(cur, list):
                cur.insert(abs(hash(str(payload))) % (len(cur) + 1), copy.deepcopy(payload))
            else:
                parent[key] = [cur, copy.deepcopy(payload)]
        elif kind == "wrap_deep":
            d = _depth_of(payload)
            parent[key] = {"wrapped": _deep(d), "value": cur} if d > 64 else _wrap(cur, d)
        elif kind == "cut_string":
            if isinstance(cur, str):
                parent[key] = cur[:_depth_of(payload) % (len(cur) + 1)]
            elif isinstance(cur, dict) and JSON in cur:
                parent[key] = serialize_value(cur)[:_depth_of(payload)]
            else:
                parent[key] = copy.deepcopy(payload)
        elif kind == "deep":
            parent[key] = _deep(_depth_of(payload))
        elif kind == "swap_type":
            parent[key] = _other_type(cur)
    return root["root"]


def _depth_of(payload: Any) -> int:
    """A size from any payload: small depths often, up to 100,000 sometimes."""
    if isinstance(payload, bool) or payload is None:
        return 2 if payload else 1
    if isinstance(payload, int):
        return abs(payload) % 100_000
    if isinstance(payload, float) and math.isfinite(payload):
        return int(abs(payload)) % 100_000
    return len(json.dumps(payload, default=str)) * 37 % 100_000


def _wrap(v: Any, depth: int) -> Any:
    for _ in range(depth):
        v = [v]
    return v


def serialize_value(t: Any) -> Any:
    """Marker dicts -> JSON strings (the Hops way of nesting geometry), iteratively enough."""
    if isinstance(t, dict):
        if len(t) == 1 and JSON in t:
            return _dumps(serialize_value(t[JSON]))
        return {k: serialize_value(v) for k, v in t.items()}
    if isinstance(t, list):
        return [serialize_value(v) for v in t]
    return t


def _dumps(t: Any) -> str:
    text = json.dumps(t, separators=(",", ":"), allow_nan=True)
    # deep nestings, written out here (json.dumps would recurse); a cut marker stays a string
    return _DEEP_RE.sub(lambda m: "[" * int(m.group(1)) + "0" + "]" * int(m.group(1)), text)


_DEEP_RE = re.compile(re.escape(json.dumps(DEEP)[:-1]) + r'(\d+)"')


def serialize(tree: Any) -> bytes:
    return _dumps(serialize_value(tree)).encode("utf-8", "surrogatepass")


def raw_mutation(data: bytes, rng: random.Random) -> bytes:
    """Byte-level damage: a cut, a flipped byte, a junk insert, a BOM or a duplicated half."""
    k = rng.randrange(5)
    if not data:
        return b"{"
    i = rng.randrange(len(data))
    if k == 0:
        return data[:i]
    if k == 1:
        return data[:i] + bytes([rng.randrange(256)]) + data[i + 1:]
    if k == 2:
        return data[:i] + rng.choice([b"\xff\xfe", b"\x00", b"]]]]", b"{{", b'"', b"\\"]) + data[i:]
    if k == 3:
        return b"\xef\xbb\xbf" + data
    return data + data[: len(data) // 2]


def random_payload(rng: random.Random, depth: int = 0) -> Any:
    r = rng.random()
    if r < 0.45:
        return copy.deepcopy(rng.choice(SPECIAL))
    if r < 0.6:
        return rng.choice([rng.randint(-10**6, 10**6), rng.uniform(-1e6, 1e6), 10 ** rng.randint(0, 400)])
    if r < 0.75:
        return "".join(rng.choice("abc{}[]\",:\\0123 \u00e9\u4e2d") for _ in range(rng.randrange(12)))
    if r < 0.9 and depth < 3:
        return [random_payload(rng, depth + 1) for _ in range(rng.randrange(5))]
    if depth < 3:
        return {rng.choice(["type", "data", "x", "", "vertices"]): random_payload(rng, depth + 1)
                for _ in range(rng.randrange(3))}
    return None


def random_plan(rng: random.Random) -> list:
    n = 1 + (rng.random() < 0.3) + (rng.random() < 0.1)
    return [(rng.randrange(10**6), rng.randrange(len(KINDS)), random_payload(rng)) for _ in range(n)]


# --------------------------------------------------------------------------------------------
# what every answer must be


def check_answer(status: int, content_type: str, body: bytes) -> Optional[str]:
    """None when the answer is fine: a status below 500 and a JSON body; else what is wrong."""
    if status >= 500:
        return f"status {status}: {body[:300]!r}"
    if not content_type.startswith("application/json"):
        return f"content type {content_type!r}: {body[:200]!r}"
    try:
        json.loads(body)
    except ValueError as e:
        return f"not JSON ({e}): {body[:200]!r}"
    return None


def rss_mb(pid: int) -> float:
    """Resident memory of a process (Linux), MB; nan elsewhere."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


__all__ = ["KINDS", "SPECIAL", "targets", "apply", "serialize", "raw_mutation", "random_plan",
           "random_payload", "check_answer", "rss_mb", "np"]
