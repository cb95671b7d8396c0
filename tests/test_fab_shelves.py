"""The shelf packer gives the same layout compiled (numba) and as plain Python (no numba, or
EQUICLASS_NO_COMPILE=1), and the strip tables it packs agree with the patterns they come from."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from equiclass.fab import shelves
from equiclass.fab.nesting import StripPattern, _patterns, _strip_lengths

HERE = Path(__file__).resolve().parent

CASE = """
import json, sys
sys.path.insert(0, {here!r})
from fab_support import congruent_result
from equiclass.fab import nest, nesting, shelves
nesting._SIDE_TRIES_PLAIN = (nesting._SIDE_TRIES, nesting._SIDE_WORK)   # the same side search both ways
res = congruent_result([(1000, 1100, 1200), (800, 800, 800), (600, 800, 1000), (700, 1300, 900)],
                       [120, 60, 41, 77], [50, 0, 20, 11], seed=1)
lay = nest(res, sheet=(3210, 6000), kerf=3, margin=20, spacing=5, method="shelves")
print(json.dumps({{"compiled": shelves.AVAILABLE, "algorithm": lay.algorithm,
                  "parts": [[p.face, p.sheet, p.outline.tolist()] for p in lay.parts]}}))
"""


def _run(flag: str) -> dict:
    env = dict(os.environ, EQUICLASS_NO_COMPILE=flag)
    out = subprocess.run([sys.executable, "-c", CASE.format(here=str(HERE))], env=env, capture_output=True,
                         text=True, timeout=600, check=True)
    return json.loads(out.stdout)


def test_compiled_and_plain_python_give_the_same_layout():
    plain = _run("1")
    assert plain["compiled"] is False
    compiled = _run("0")
    if not compiled["compiled"]:
        pytest.skip("numba is not available here")
    assert plain["algorithm"] == compiled["algorithm"]
    assert len(plain["parts"]) == 298
    for (fa, sa, oa), (fb, sb, ob) in zip(plain["parts"], compiled["parts"]):
        assert (fa, sa) == (fb, sb)
        assert np.array_equal(oa, ob)


coord = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(pts=st.lists(st.tuples(coord, coord), min_size=6, max_size=6), kerf=st.sampled_from([0.0, 0.05, 0.5]),
       n=st.integers(1, 30))
def test_the_tables_are_the_patterns(pts, kerf, n):
    """The packer's strip lengths (all triangles and sides at once) are those of StripPattern, one at
    a time."""
    tris = np.array(pts, float).reshape(2, 3, 2)
    u, v = tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    area2 = np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])
    sides = np.linalg.norm(tris[:, [1, 2, 0]] - tris, axis=2)
    assume((sides.min(axis=1) >= 0.5).all() and (area2 / sides.max(axis=1) >= 0.05 * sides.max(axis=1)).all())
    P = _patterns(tris, kerf)
    L = _strip_lengths(P, n)
    for g in range(2):
        for side in range(3):
            pat = StripPattern.make(tris[g], side, kerf)
            assert pat.height == P["height"][g, side]
            for start in (0, 1):
                assert np.array_equal(L[g, side, start], pat.lengths(n, start))
                assert L[g, side, start, n - 1] == pat.length(n, start)


def test_a_sheet_too_small_for_every_strip_packs_nothing():
    T = shelves.Tables(np.array([5, 9, 5, 9, 5, 9, 5, 9, 5, 9, 5, 9]), np.arange(0, 12, 2), np.full(6, 2),
                       np.array([4, 4, 4]), np.array([1.0]), np.array([3]))
    assert shelves.shelf_pack(T, [0], 10, 3) is None                 # every strip is 4 deep
    rows = shelves.shelf_pack(T, [0], 10, 4)
    assert rows is not None and rows[:, 3].sum() == 3                 # every part placed once
    assert (rows[:, 5] + rows[:, 7] <= 10).all() and (rows[:, 6] + rows[:, 8] <= 4).all()
