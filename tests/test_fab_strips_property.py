"""Property tests of the strip packer on random triangles."""
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon, box

from equiclass.fab.nesting import StripPattern, best_strip, nest, signed_area
from fab_checks import check_layout, interiors_disjoint, is_guillotine, sides
from fab_support import congruent_result

coord = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)


@st.composite
def triangles(draw):
    p = np.array([[draw(coord), draw(coord)] for _ in range(3)])
    e = sides(p)
    assume(e.min() > 0.5)
    # not a sliver: smallest height at least 5% of the longest side
    assume(2 * abs(signed_area(p)) / e.max() > 0.05 * e.max())
    return p


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(tri=triangles(), n=st.integers(1, 25), side=st.integers(0, 2), start=st.integers(0, 1),
       kerf_frac=st.sampled_from([0.0, 0.0, 0.01, 0.05, 0.2]))
def test_strip_parts(tri, n, side, start, kerf_frac):
    pat = StripPattern.make(tri, side)
    kerf = kerf_frac * pat.height
    pat = StripPattern.make(tri, side, kerf)
    parts = pat.parts(n, start)
    L, h = pat.length(n, start), pat.height
    assert parts.shape == (n, 3, 2)
    e0, a0 = sides(tri), signed_area(tri)
    tol = 1e-9 * max(L, h, 1.0)
    for k, p in enumerate(parts):
        # a rigid copy: same sides in corner order, same handedness (never mirrored)
        assert np.allclose(sides(p), e0, atol=1e-9)
        assert signed_area(p) == pytest.approx(a0, rel=1e-9, abs=1e-12)
        # inside the strip, two corners on one edge of the strip and one on the other, so both
        # cuts to its neighbours run straight across the strip
        assert p[:, 0].min() >= -tol and p[:, 0].max() <= L + tol
        assert p[:, 1].min() >= -tol and p[:, 1].max() <= h + tol
        on_bottom = np.isclose(p[:, 1], 0.0, atol=tol).sum()
        on_top = np.isclose(p[:, 1], h, atol=tol).sum()
        assert {on_bottom, on_top} == {1, 2}
        # alternately rotated: neighbours stand on opposite edges
        if k:
            prev_bottom = np.isclose(parts[k - 1][:, 1], 0.0, atol=tol).sum()
            assert prev_bottom != on_bottom
    # the strip's bounding box is exactly [0, L] x [0, h]
    assert parts[:, :, 0].min() == pytest.approx(0.0, abs=tol)
    assert parts[:, :, 0].max() == pytest.approx(L, abs=tol)
    polys = [Polygon(p) for p in parts]
    for i in range(n):
        for j in range(i + 1, n):
            assert polys[i].distance(polys[j]) >= kerf - 1e-7 * max(L, 1.0)
    assert interiors_disjoint(polys)
    assert n * abs(a0) <= L * h * (1 + 1e-9)


@settings(max_examples=100, deadline=None)
@given(tri=triangles(), n=st.integers(1, 40))
def test_best_strip_is_shortest_and_not_worse_than_a_rectangle_per_pair(tri, n):
    side, start, length = best_strip(tri, n)
    area = abs(signed_area(tri))
    waste = length * StripPattern.make(tri, side).height - n * area
    for s in range(3):
        pat = StripPattern.make(tri, s)
        for st_ in (0, 1):
            assert waste <= pat.length(n, st_) * pat.height - n * area + 1e-9 * length * pat.height
    # standing on the longest side, the apex lies over the base: strip <= ceil(n/2)+1 periods, so
    # the yield is at least n / (n + 2)
    assert n * area / (length * StripPattern.make(tri, side).height) >= n / (n + 2) - 1e-9


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(tris=st.lists(triangles(), min_size=1, max_size=4), data=st.data(),
       kerf=st.sampled_from([0.0, 0.05, 0.3]), margin=st.sampled_from([0.0, 0.5]),
       spacing=st.sampled_from([0.0, 0.2]), method=st.sampled_from(["best", "shelves", "rectpack"]))
def test_nest_random_classes(tris, data, kerf, margin, spacing, method):
    side_lengths = [tuple(sides(t)) for t in tris]
    counts = [data.draw(st.integers(1, 40)) for _ in tris]
    mirrored = [data.draw(st.integers(0, c)) for c in counts]
    res = congruent_result(side_lengths, counts, mirrored, seed=0)
    longest = max(max(s) for s in side_lengths)
    W = data.draw(st.floats(1.2, 4.0)) * longest + 2 * margin
    H = data.draw(st.floats(1.2, 4.0)) * longest + 2 * margin
    lay = nest(res, sheet=(W, H), kerf=kerf, margin=margin, spacing=spacing, method=method)
    check_layout(lay, res)
    for s in lay.sheets:
        assert is_guillotine([lay.strips[k].rect for k in s.strips])
    for c, row in zip(res.classes, lay.classes):
        assert row["quantity"] == c.count and row["mirrored"] == c.mirrored
    usable = box(margin, margin, W - margin, H - margin)
    for s in lay.sheets:
        assert s.part_area <= usable.area * (1 + 1e-9)


@settings(max_examples=150, deadline=None)
@given(tri=triangles(), digits=st.integers(2, 4))
def test_label_and_mark_fit_inside_the_part(tri, digits):
    """The label (characters 0.62 of the text height wide) and the "A" mark lie inside the part and
    do not touch, whatever the triangle."""
    from equiclass.fab.labels import text_layout
    text = "C" + "0" * digits + "-" + "0" * (digits + 1)
    t = text_layout(tri, text)
    part = Polygon(tri)
    cx, cy = t["center"]
    hw, hh = 0.31 * t["height"] * len(text), 0.5 * t["height"]
    label = box(cx - hw, cy - hh, cx + hw, cy + hh)
    mx, my = t["mark"]
    mw, mh = 0.31 * t["mark_height"], 0.5 * t["mark_height"]
    mark = box(mx - mw, my - mh, mx + mw, my + mh)
    assert part.contains(label) and part.contains(mark)
    assert not label.intersects(mark)
    # the mark is nearer corner A than B and C
    d = np.linalg.norm(np.asarray(tri) - t["mark"], axis=1)
    assert d[0] < d[1] and d[0] < d[2]
