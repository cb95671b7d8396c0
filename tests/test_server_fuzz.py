"""A property-based fuzz of the live server: hypothesis mutates valid Hops, compute_rhino3d and REST
bodies (values replaced by nulls, strings, huge or non-finite numbers, deep nestings; keys removed
or added; strings cut; bytes damaged) and every answer must be JSON with a status below 500, and
the server must stay up.  2,500 cases per run; ``bench/bench_fuzz.py`` runs 100,000+.
"""
from __future__ import annotations

import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from equiclass.app import create_app
from fuzz_bodies import KINDS, SPECIAL, apply, check_answer, random_plan, raw_mutation, serialize, targets
from hops_emulator import LiveServer, http_transport

TARGETS = targets()
CASES = {"rest": 500, "jobs": 200, "hops": 650, "grasshopper": 350, "fetch": 500}
RAW_CASES = 300


@pytest.fixture(scope="module")
def server():
    # short solves: a mutated body that is still valid must not run for minutes
    s = LiveServer(create_app({"EQUICLASS_MAX_TIME_LIMIT": 1.0, "EQUICLASS_HOPS_TIME_BUDGET": 2.0,
                               "MAX_CONTENT_LENGTH": 8 << 20, "EQUICLASS_WORKERS": 2}))
    s.send = http_transport(timeout=60)
    s.seen = {}
    yield s
    st_, ctype, body = s.send("GET", s.url + "/health", None, {})
    s.close()


json_scalars = (st.none() | st.booleans() | st.integers() | st.integers(min_value=-2**70, max_value=2**70)
                | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=12))
json_values = st.recursive(json_scalars, lambda c: st.lists(c, max_size=4)
                           | st.dictionaries(st.text(max_size=8), c, max_size=3), max_leaves=8)
payloads = st.sampled_from(SPECIAL) | json_values
mutation = st.tuples(st.integers(min_value=0, max_value=10**6),
                     st.integers(min_value=0, max_value=len(KINDS) - 1), payloads)
plans = st.lists(mutation, min_size=1, max_size=3)


def _ask(server, name: str, data: bytes) -> None:
    method, path, _ = TARGETS[name]
    status, ctype, body = server.send(method, server.url + path, data,
                                      {"Content-Type": "application/json"})
    server.seen[status] = server.seen.get(status, 0) + 1
    problem = check_answer(status, ctype, body)
    assert problem is None, f"{name} {path}: {problem}\nrequest: {data[:400]!r}"


def _fuzz(name: str):
    @settings(max_examples=CASES[name], deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(plan=plans)
    def run(server, plan):
        _ask(server, name, serialize(apply(TARGETS[name][2], plan)))
    return run


test_fuzz_rest_discretize = _fuzz("rest")
test_fuzz_rest_jobs = _fuzz("jobs")
test_fuzz_hops_solve = _fuzz("hops")
test_fuzz_compute_rhino3d_evaluate_definition = _fuzz("grasshopper")
test_fuzz_compute_rhino3d_compute_fetch = _fuzz("fetch")


@settings(max_examples=RAW_CASES, deadline=None, database=None, derandomize=True,
          suppress_health_check=list(HealthCheck))
@given(name=st.sampled_from(sorted(TARGETS)), plan=plans, seed=st.integers(0, 2**32 - 1))
def test_fuzz_damaged_bytes(server, name, plan, seed):
    _ask(server, name, raw_mutation(serialize(apply(TARGETS[name][2], plan)), random.Random(seed)))


def test_the_server_is_alive_and_answered_every_kind_of_status(server):
    """After the fuzz: still serving, and valid solves still succeed."""
    status, ctype, body = server.send("GET", server.url + "/health", None, {})
    assert status == 200 and check_answer(status, ctype, body) is None
    for name, (method, path, tree) in TARGETS.items():
        status, ctype, body = server.send(method, server.url + path, serialize(tree),
                                          {"Content-Type": "application/json"})
        assert status in (200, 202), (name, body[:300])


def test_the_fuzz_reaches_the_refusals_and_the_solver(server):
    """The mutations are not all refused at the door nor all harmless: a fixed, seeded sample of
    them (the same generator as bench/bench_fuzz.py) gets solves, 400s and 422s alike, whichever
    other tests ran."""
    rng = random.Random(20101)
    seen = {}
    for name in sorted(TARGETS):
        method, path, tree = TARGETS[name]
        for _ in range(40):
            data = serialize(apply(tree, random_plan(rng)))
            status, ctype, body = server.send(method, server.url + path, data,
                                              {"Content-Type": "application/json"})
            assert check_answer(status, ctype, body) is None, (name, status, body[:300])
            seen[status] = seen.get(status, 0) + 1
    assert seen.get(200, 0) + seen.get(202, 0) >= 10, seen
    assert seen.get(400, 0) >= 10 and seen.get(422, 0) >= 10, seen
