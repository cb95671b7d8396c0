"""Panel labels (unique, corner A found on the model) and the cut list (CSV and JSON)."""
import csv
import io
import re

import numpy as np
import pytest

from equiclass.fab import cut_list, cutlist_csv, cutlist_json, panel_labels
from equiclass.fab.cutlist import corner_angles
from fab_support import congruent_result

SIDES = [(1000.0, 1100.0, 1200.0), (800.0, 800.0, 800.0), (600.0, 800.0, 1000.0), (500.0, 700.0, 900.0)]


@pytest.fixture(scope="module")
def res():
    return congruent_result(SIDES, [37, 12, 9, 120], [17, 0, 4, 60], seed=7)


def test_labels_unique_and_numbered(res):
    labs = panel_labels(res)
    assert [lab.face for lab in labs] == list(range(len(res.faces)))
    texts = [lab.text for lab in labs]
    assert len(set(texts)) == len(texts)
    assert all(re.fullmatch(r"C\d{2}-\d{3}", t) for t in texts)
    for c in res.classes:
        inst = sorted(lab.instance for lab in labs if lab.class_id == c.id)
        assert inst == list(range(1, c.count + 1))
        mine = [lab for lab in labs if lab.class_id == c.id]
        assert all(lab.text.startswith(f"C{c.id:02d}-") for lab in mine)
        assert [lab.face for lab in sorted(mine, key=lambda lab: lab.instance)] == \
            sorted(lab.face for lab in mine)


def test_label_widths_grow():
    big = congruent_result([(3.0, 4.0, 5.0)] * 12, [1] * 11 + [1200], seed=2)
    texts = [lab.text for lab in panel_labels(big)]
    assert all(re.fullmatch(r"C\d{2}-\d{4}", t) for t in texts)
    assert len(set(texts)) == len(texts)


def test_corner_a_is_found_on_the_model(res):
    """The face vertices named A, B, C are the class corners: |AB|, |BC|, |CA| are its sides and the
    handedness flips for mirrored faces (fab_support rolls which face vertex is A at random)."""
    labs = panel_labels(res)
    for lab in labs:
        c = res.classes[lab.class_id]
        fv = res.vertices[res.faces[lab.face]]
        abc = fv[list(lab.corners)]
        e = np.linalg.norm(abc[[1, 2, 0]] - abc, axis=1)
        if len(set(np.round(c.edge_lengths, 6))) == 3:
            assert np.allclose(e, c.edge_lengths), lab.text
            # same cyclic order as the face (unmirrored) or reversed (mirrored)
            k = lab.corners
            cyclic = (k[1] - k[0]) % 3 == 1
            assert cyclic != lab.mirrored, lab.text
        # the mark is inside the panel, nearer A than B and C
        d = np.linalg.norm(abc - lab.mark, axis=1)
        assert d[0] < d[1] and d[0] < d[2]
    assert set(lab.mirrored for lab in labs) == {True, False}


def test_symmetric_panels_keep_their_handedness():
    """An equilateral panel fits any of its 6 correspondences: the one chosen keeps the face's winding
    for an unmirrored panel and reverses it for a mirrored one."""
    eq = congruent_result([(2.0, 2.0, 2.0)], [12], [5], seed=4)
    for lab in panel_labels(eq):
        k = lab.corners
        assert ((k[1] - k[0]) % 3 == 1) != lab.mirrored


def test_labels_without_panels_use_faces(res):
    import copy
    r2 = copy.copy(res)
    r2.panels = np.full_like(res.panels, np.nan)
    assert [lab.corners for lab in panel_labels(r2)] == [lab.corners for lab in panel_labels(res)]


def test_bad_labels_are_rejected(res):
    import copy
    r2 = copy.copy(res)
    r2.labels = res.labels.copy()
    r2.labels[3] = 99
    with pytest.raises(ValueError, match="classes"):
        panel_labels(r2)


def test_cut_list_quantities(res):
    rows = cut_list(res)
    assert [r["id"] for r in rows] == [c.id for c in res.classes]
    all_faces = []
    for c, r in zip(res.classes, rows):
        assert r["quantity"] == c.count
        assert r["mirrored"] == c.mirrored
        assert r["unmirrored"] == c.count - c.mirrored
        assert r["edge_lengths"] == pytest.approx(list(c.edge_lengths))
        assert sum(r["angles"]) == pytest.approx(180.0)
        assert r["area"] == pytest.approx(c.area)
        assert len(r["face_ids"]) == c.count
        assert all(res.labels[f] == c.id for f in r["face_ids"])
        assert sorted(r["mirrored_face_ids"]) == sorted(f for f in r["face_ids"] if res.mirrored[f])
        all_faces += r["face_ids"]
    assert sorted(all_faces) == list(range(len(res.faces)))
    assert rows[2]["angles"] == pytest.approx([53.13010235, 90.0, 36.86989765])


def test_corner_angles():
    assert corner_angles([1, 1, 1]) == pytest.approx([60, 60, 60])
    a = corner_angles([3, 4, 5])      # AB=3, BC=4, CA=5: right angle at B
    assert a[1] == pytest.approx(90)


def test_cut_list_csv_reads_back(res):
    rows = cut_list(res)
    text = cutlist_csv(rows, "mm")
    back = list(csv.DictReader(io.StringIO(text)))
    assert len(back) == len(res.classes)
    for r, b in zip(rows, back):
        assert int(b["quantity"]) == r["quantity"]
        assert int(b["mirrored"]) == r["mirrored"]
        assert float(b["edge_ab_mm"]) == pytest.approx(r["edge_lengths"][0], abs=1e-6)
        assert float(b["angle_b_deg"]) == pytest.approx(r["angles"][1], abs=1e-4)
        assert [int(f) for f in b["face_ids"].split()] == r["face_ids"]


def test_cut_list_json_totals_and_count_warning(res):
    import copy
    d = cutlist_json(res, "m")
    assert d["units"] == "m"
    assert d["totals"]["quantity"] == len(res.faces)
    assert d["totals"]["mirrored"] == int(res.mirrored.sum())
    assert len(d["panels"]) == len(res.faces)
    assert d["warnings"] == []
    r2 = copy.copy(res)
    r2.classes = [copy.copy(c) for c in res.classes]
    r2.classes[1].count = 13
    w = cutlist_json(r2)["warnings"]
    assert len(w) == 1 and "C01" in w[0]
