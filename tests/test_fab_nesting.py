"""Strip nesting on sheets: containment, no overlap, kerf, spacing, quantities, yields, errors."""
import math

import numpy as np
import pytest

from equiclass.fab import NestingError, nest, nesting_labels, nesting_polylines, parse_sheet
from equiclass.fab.nesting import StripPattern, best_strip, strip_yield
from fab_checks import check_layout, is_guillotine
from fab_support import congruent_result, normal_form

SCALENE = (1000.0, 1100.0, 1200.0)
EQUI = (800.0, 800.0, 800.0)
RIGHT = (600.0, 800.0, 1000.0)


@pytest.fixture(scope="module")
def mixed():
    return congruent_result([SCALENE, EQUI, RIGHT], [120, 60, 41], [50, 0, 20], seed=1)


@pytest.mark.parametrize("method", ["best", "shelves", "rectpack"])
@pytest.mark.parametrize("kerf,margin,spacing", [(0, 0, 0), (3, 20, 5), (12, 50, 0)])
def test_layout_is_valid(mixed, kerf, margin, spacing, method):
    lay = nest(mixed, sheet=(3210, 6000), kerf=kerf, margin=margin, spacing=spacing, method=method)
    check_layout(lay, mixed)
    if method != "best":
        assert lay.algorithm.startswith("shelves" if method == "shelves" else "Guillotine")
    else:
        others = [nest(mixed, sheet=(3210, 6000), kerf=kerf, margin=margin, spacing=spacing, method=m)
                  for m in ("shelves", "rectpack")]
        assert lay.n_sheets == min(o.n_sheets for o in others)
    assert lay.n_sheets >= math.ceil(lay.part_area / (3210 * 6000))
    for s in lay.sheets:
        rects = [layout_rect(lay.strips[k]) for k in s.strips]
        assert is_guillotine(rects), f"{s.name} cannot be cut edge to edge into its strips"


def layout_rect(st):
    return (st.x, st.y, st.x + st.width, st.y + st.height)


def test_quantities_equal_class_counts(mixed):
    lay = nest(mixed, sheet=(3210, 6000), kerf=3)
    for c, row in zip(mixed.classes, lay.classes):
        assert row["id"] == c.id
        assert row["quantity"] == c.count
        assert row["mirrored"] == c.mirrored
        assert sum(1 for p in lay.parts if p.class_id == c.id) == c.count
        assert sum(1 for p in lay.parts if p.class_id == c.id and p.mirrored) == c.mirrored
    # one-sided: mirrored and unmirrored copies never share a strip
    for st in lay.strips:
        assert {lay.parts[i].mirrored for i in st.parts} == {st.mirrored}


def test_two_sided_cuts_one_outline(mixed):
    lay = nest(mixed, sheet=(3210, 6000), kerf=3, one_sided=False)
    check_layout(lay, mixed, one_sided=False)
    assert not any(st.mirrored for st in lay.strips)
    one = nest(mixed, sheet=(3210, 6000), kerf=3)
    assert lay.n_sheets <= one.n_sheets
    assert len(lay.strips) < len(one.strips)


def test_yields_are_consistent(mixed):
    lay = nest(mixed, sheet=(3210, 6000), kerf=3, margin=20, spacing=5)
    total = sum(abs(c.area) * c.count for c in mixed.classes)
    assert lay.part_area == pytest.approx(total)
    assert lay.yield_ == pytest.approx(total / (lay.n_sheets * 3210 * 6000))
    assert sum(s.part_area for s in lay.sheets) == pytest.approx(total)
    for row in lay.classes:
        assert 0.5 < row["yield"] <= 1.0
        assert 0 < row["sheet_yield"] < row["yield"]
    # the sheets' area is shared out among the classes completely
    assert sum(r["sheet_area"] for r in lay.classes) == pytest.approx(lay.n_sheets * 3210 * 6000)
    assert 0 < lay.yield_ < lay.strip_yield <= 1.0


def test_equilateral_strip_yield_is_n_over_n_plus_1():
    tri = normal_form(*EQUI)
    for n in range(1, 12):
        side, start, _ = best_strip(tri, n)
        assert strip_yield(tri, n, side, start) == pytest.approx(n / (n + 1))


def test_right_triangle_strip_is_full_for_even_n():
    tri = normal_form(*RIGHT)
    for n in (2, 4, 10):
        side, start, length = best_strip(tri, n)
        assert strip_yield(tri, n, side, start) == pytest.approx(1.0)
        assert side in (0, 1)                  # stands on a leg, not the hypotenuse
    # a whole sheet of exact rectangles: one strip of 2k right triangles, no kerf, no margin
    res = congruent_result([RIGHT], [20], seed=3)
    lay = nest(res, sheet=(600 * 10, 800), kerf=0)
    assert lay.n_sheets == 1 and len(lay.strips) == 1
    assert lay.yield_ == pytest.approx(1.0)


def test_kerf_moves_shared_cuts_apart():
    tri = normal_form(*SCALENE)
    p0 = StripPattern.make(tri, 0, 0.0)
    pk = StripPattern.make(tri, 0, 5.0)
    assert pk.length(9) > p0.length(9)
    # every shared cut is one kerf wide: 8 cuts of 5 across a strip whose sides lean
    assert pk.length(9) - p0.length(9) >= 8 * 5.0 - 1e-9


def test_long_classes_split_into_strips_no_longer_than_the_sheet():
    res = congruent_result([EQUI], [100], seed=4)
    lay = nest(res, sheet=(3000, 2000), kerf=2, margin=10, spacing=4)
    check_layout(lay, res)
    assert len(lay.strips) > 1
    for st in lay.strips:
        assert max(st.width, st.height) <= 3000 - 20 + 1e-6


def test_panel_larger_than_sheet_is_a_clear_error():
    res = congruent_result([SCALENE], [3])
    with pytest.raises(NestingError, match=r"C00 .*does not fit on a 800 x 6000 sheet"):
        nest(res, sheet=(800, 6000))
    with pytest.raises(NestingError, match="does not fit"):
        nest(res, sheet=(3210, 6000), margin=1200)      # usable 810 x 3600: every height > 810
    nest(res, sheet=(900, 6000))                        # the smallest height 858.7 fits a 900 sheet


@pytest.mark.parametrize("bad", ["", "3210", "3210x", "x6000", "-3x5", "0x100", "axb", "3210x6000x3"])
def test_bad_sheet_strings(bad):
    with pytest.raises(NestingError, match="sheet size"):
        parse_sheet(bad)


def test_sheet_parsing():
    assert parse_sheet("3210x6000") == (3210.0, 6000.0)
    assert parse_sheet(" 2.5X1e3 ") == (2.5, 1000.0)
    assert parse_sheet((100, 200)) == (100.0, 200.0)
    with pytest.raises(NestingError):
        parse_sheet((100, -1))
    with pytest.raises(NestingError):
        parse_sheet((100, float("nan")))


def test_bad_method():
    with pytest.raises(NestingError, match="method"):
        nest(congruent_result([EQUI], [2]), method="magic")


@pytest.mark.parametrize("kw", [{"kerf": -1}, {"margin": float("inf")}, {"spacing": "wide"},
                                {"margin": 1605}])
def test_bad_lengths(kw):
    res = congruent_result([EQUI], [2])
    with pytest.raises(NestingError):
        nest(res, sheet=(3210, 6000), **kw)


def test_empty_result_needs_no_sheets():
    res = congruent_result([EQUI], [0])
    lay = nest(res, sheet=(3210, 6000))
    assert lay.n_sheets == 0 and lay.parts == [] and lay.yield_ == 0.0


def test_polylines_for_the_model():
    res = congruent_result([SCALENE, EQUI], [30, 20], [10, 0], seed=5)
    lay = nest(res, sheet=(3210, 6000), kerf=3, margin=20)
    polys = nesting_polylines(lay)
    assert len(polys) == lay.n_sheets + len(res.faces)
    for p in polys:
        assert p.shape[1] == 3 and np.allclose(p[0], p[-1]) and np.allclose(p[:, 2], 0)
    borders = [p for p in polys if len(p) == 5]
    assert len(borders) == lay.n_sheets
    assert all(np.array_equal(a, b) for a, b in zip(nesting_polylines(lay, parts=False), borders))
    # each part polyline is its outline, moved by its sheet's offset
    offsets = {s.index: b[0, 0] for s, b in zip(lay.sheets, borders)}
    parts = [p for p in polys if len(p) == 4]
    for poly, part in zip(parts, (lay.parts[i] for s in lay.sheets for i in s.parts)):
        assert np.allclose(poly[:3, :2], part.outline + [offsets[part.sheet], 0])
    # sheets side by side, never overlapping
    xs = sorted((b[:, 0].min(), b[:, 0].max()) for b in borders)
    assert all(a[1] < b[0] for a, b in zip(xs, xs[1:]))
    labels = nesting_labels(lay)
    assert len(labels) == lay.n_sheets + len(res.faces)
    assert {t for t, _ in labels} >= {p.label for p in lay.parts}


def test_layout_json_round_numbers(mixed):
    import json
    lay = nest(mixed, sheet=(3210, 6000), kerf=3)
    d = json.loads(json.dumps(lay.to_json()))
    assert d["sheets"] == lay.n_sheets
    assert sum(len(s["parts"]) for s in d["layout"]) == len(mixed.faces)
    assert {p["label"] for s in d["layout"] for p in s["parts"]} == {p.label for p in lay.parts}
