"""write_fabrication and `equiclass nest`: files, DXF read back with ezdxf, SVG, atomic rewrite, errors."""
import csv
import json
import xml.etree.ElementTree as ET

import ezdxf
import numpy as np
import pytest

from equiclass.cli import EXIT_BAD_INPUT, EXIT_OK, main
from equiclass.core.result import dumps
from equiclass.fab import NestingError, nest, write_fabrication
from fab_checks import marks_by_corner_a
from fab_support import congruent_result

SIDES = [(1000.0, 1100.0, 1200.0), (800.0, 800.0, 800.0), (600.0, 800.0, 1000.0)]


@pytest.fixture(scope="module")
def res():
    return congruent_result(SIDES, [70, 25, 31], [30, 0, 11], seed=11)


@pytest.fixture(scope="module")
def written(res, tmp_path_factory):
    out = tmp_path_factory.mktemp("fab")
    rep = write_fabrication(res, out, sheet=(3210, 6000), kerf=3, margin=20, spacing=5, units="mm")
    return out, rep


def test_files_written(written, res):
    out, rep = written
    names = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    assert names == set(rep["files"])
    n = rep["sheets"]
    assert n >= 2
    for k in range(1, n + 1):
        assert f"sheets/sheet_{k:03d}.dxf" in names and f"sheets/sheet_{k:03d}.svg" in names
    assert {"cutlist.csv", "cutlist.json", "nesting.json"} <= names
    assert not any(name.endswith(".tmp") for name in names)
    assert rep["parts"] == len(res.faces)
    assert 0 < rep["yield"] < rep["strip_yield"] <= 1
    assert [c["quantity"] for c in rep["classes"]] == [c.count for c in res.classes]
    assert [c["mirrored"] for c in rep["classes"]] == [c.mirrored for c in res.classes]
    json.dumps(rep)


def test_the_cut_list_file_gives_each_class_its_own_sides_area_and_faces(written, res):
    """cutlist.csv as a fabricator reads it, against the result's outlines: the edges AB, BC, CA
    are the outline's sides (to the file's 6 decimals), the area its area, the faces its faces."""
    out, _ = written
    rows = list(csv.DictReader((out / "cutlist.csv").open(newline="")))
    assert [int(r["id"]) for r in rows] == [c.id for c in res.classes]
    labels = np.asarray(res.labels)
    for row, c in zip(rows, res.classes):
        o = np.asarray(c.outline, float)
        sides = np.linalg.norm(np.roll(o, -1, axis=0) - o, axis=1)
        got = [float(row[k]) for k in ("edge_ab_mm", "edge_bc_mm", "edge_ca_mm")]
        assert np.allclose(got, sides, atol=1e-6), (row["tag"], got, sides)
        area = 0.5 * abs((o[1, 0] - o[0, 0]) * (o[2, 1] - o[0, 1]) - (o[2, 0] - o[0, 0]) * (o[1, 1] - o[0, 1]))
        assert float(row["area_mm2"]) == pytest.approx(area, abs=1e-6)
        assert sorted(map(int, row["face_ids"].split())) == np.flatnonzero(labels == c.id).tolist()


def test_dxf_read_back(written, res):
    out, rep = written
    nesting = json.loads((out / "nesting.json").read_text())
    total_cut = 0
    labels = set()
    for sheet in nesting["layout"]:
        doc = ezdxf.readfile(out / "sheets" / f"{sheet['sheet']}.dxf")
        assert doc.header["$INSUNITS"] == 4                    # millimetres
        assert {"CUT", "TEXT", "SHEET"} <= {layer.dxf.name for layer in doc.layers}
        msp = doc.modelspace()
        cut = msp.query("LWPOLYLINE[layer=='CUT']")
        text = msp.query("TEXT[layer=='TEXT']")
        border = msp.query("*[layer=='SHEET']")
        assert len(cut) == len(sheet["parts"])
        assert len(text) == 2 * len(sheet["parts"])            # label + orientation mark per part
        assert len(border) == 1 and border[0].closed
        bx = np.array([p[:2] for p in border[0].get_points()])
        assert np.allclose(bx.min(0), [0, 0]) and np.allclose(bx.max(0), [3210, 6000])
        assert len(msp) == len(cut) + len(text) + len(border)
        for pl, part in zip(cut, sheet["parts"]):
            assert pl.closed
            pts = np.array([p[:2] for p in pl.get_points()])
            assert pts.shape == (3, 2)
            assert np.allclose(pts, part["outline"])
        texts = [t.dxf.text for t in text]
        assert texts.count("A") == len(sheet["parts"])
        # each part's "A" mark by its corner A (the DXF polylines run A, B, C)
        marks_by_corner_a([np.array([p[:2] for p in pl.get_points()]) for pl in cut],
                          [(t.dxf.insert.x, t.dxf.insert.y) for t in text if t.dxf.text == "A"])
        labels |= {t for t in texts if t != "A"}
        total_cut += len(cut)
    assert total_cut == len(res.faces)
    assert len(labels) == len(res.faces)


def test_dxf_units_follow_the_model(tmp_path):
    res = congruent_result([tuple(v / 1000 for v in s) for s in SIDES], [20, 5, 7], seed=2)
    rep = write_fabrication(res, tmp_path, sheet=(3.21, 6.0), kerf=0.003, units="m")
    doc = ezdxf.readfile(tmp_path / "sheets" / "sheet_001.dxf")
    assert doc.header["$INSUNITS"] == 6
    assert rep["units"] == "m"
    assert next(csv.reader((tmp_path / "cutlist.csv").open()))[2] == "edge_ab_m"


def test_unknown_units(res, tmp_path):
    with pytest.raises(ValueError, match="units"):
        write_fabrication(res, tmp_path / "x", units="furlong")
    assert not (tmp_path / "x").exists()


def test_svg_preview(written):
    out, rep = written
    nesting = json.loads((out / "nesting.json").read_text())
    for sheet in nesting["layout"]:
        root = ET.parse(out / "sheets" / f"{sheet['sheet']}.svg").getroot()
        ns = {"s": "http://www.w3.org/2000/svg"}
        assert len(root.findall("s:polygon", ns)) == len(sheet["parts"])
        assert len(root.findall("s:text", ns)) == 2 * len(sheet["parts"])
        assert root.get("viewBox") == "0 0 3210 6000"


def test_rewrite_removes_stale_sheets(res, tmp_path):
    big = write_fabrication(res, tmp_path, sheet=(2000, 3000))
    assert big["sheets"] >= 4
    small = write_fabrication(res, tmp_path, sheet=(3210, 6000))
    assert small["sheets"] < big["sheets"]
    left = sorted(p.name for p in (tmp_path / "sheets").iterdir())
    assert left == sorted(f.split("/")[1] for f in small["files"] if f.startswith("sheets/"))


def test_too_big_leaves_folder_untouched(res, tmp_path):
    out = tmp_path / "out"
    with pytest.raises(NestingError, match="does not fit"):
        write_fabrication(res, out, sheet=(500, 500))
    assert not out.exists()


def test_layout_can_be_reused(res, tmp_path):
    lay = nest(res, sheet=(3210, 6000), kerf=3)
    rep = write_fabrication(res, tmp_path, sheet=(3210, 6000), kerf=3, layout=lay)
    assert rep["sheets"] == lay.n_sheets


# ---------------------------------------------------------------------------------------------- CLI

@pytest.fixture()
def result_json(res, tmp_path):
    p = tmp_path / "result.json"
    p.write_text(dumps(res))
    return p


def test_cli_nest(result_json, tmp_path, capsys):
    out = tmp_path / "cut"
    rc = main(["nest", str(result_json), "-o", str(out), "--sheet", "3210x6000", "--kerf", "3",
               "--margin", "20", "--spacing", "5", "--units", "mm"])
    assert rc == EXIT_OK
    text = capsys.readouterr().out
    assert "yield" in text and "C00" in text
    rep = json.loads((out / "nesting.json").read_text())
    assert rep["kerf"] == 3 and rep["margin"] == 20 and rep["spacing"] == 5
    assert sum(c["quantity"] for c in rep["classes"]) == 126


def test_cli_two_sided(result_json, tmp_path):
    out = tmp_path / "cut"
    assert main(["nest", str(result_json), "-o", str(out), "--two-sided", "-q",
                 "--method", "rectpack"]) == EXIT_OK
    rep = json.loads((out / "nesting.json").read_text())
    assert rep["one_sided"] is False
    assert rep["algorithm"].startswith("Guillotine")


@pytest.mark.parametrize("extra", [["--sheet", "500x500"], ["--kerf", "-2"], ["--units", "parsec"],
                                   ["--margin", "3000"]])
def test_cli_bad_options_exit_2(result_json, tmp_path, capsys, extra):
    rc = main(["nest", str(result_json), "-o", str(tmp_path / "o")] + extra)
    assert rc == EXIT_BAD_INPUT
    assert "equiclass nest:" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_cli_bad_sheet_string_exit_2(result_json, tmp_path):
    with pytest.raises(SystemExit) as e:
        main(["nest", str(result_json), "-o", str(tmp_path / "o"), "--sheet", "big"])
    assert e.value.code == 2


@pytest.mark.parametrize("content", ["not json", "[1, 2]", '{"faces": []}'])
def test_cli_bad_json_exit_2(tmp_path, capsys, content):
    p = tmp_path / "r.json"
    p.write_text(content)
    assert main(["nest", str(p), "-o", str(tmp_path / "o")]) == EXIT_BAD_INPUT
    assert capsys.readouterr().err.startswith("equiclass nest:")


def test_cli_missing_file(tmp_path, capsys):
    assert main(["nest", str(tmp_path / "none.json"), "-o", str(tmp_path / "o")]) == EXIT_BAD_INPUT
    assert "cannot read" in capsys.readouterr().err


def test_cli_job_and_batch_json(res, tmp_path, capsys):
    small = congruent_result(SIDES[1:], [6, 4], [2, 0], seed=3)
    job = tmp_path / "job.json"
    job.write_text(json.dumps({"id": "x", "state": "done", "result": json.loads(dumps(small))}))
    assert main(["nest", str(job), "-o", str(tmp_path / "job"), "-q"]) == EXIT_OK
    assert json.loads((tmp_path / "job" / "nesting.json").read_text())["parts"] == 10

    batch = tmp_path / "batch.json"
    batch.write_text(json.dumps({"source": "m.3dm", "objects": [
        {"name": "roof/east", "result": json.loads(dumps(small))},
        {"name": "canopy", "result": json.loads(dumps(res))}]}))
    out = tmp_path / "b"
    assert main(["nest", str(batch), "-o", str(out)]) == EXIT_OK
    text = capsys.readouterr().out
    assert "roof/east:" in text and "canopy:" in text
    assert json.loads((out / "roof_east" / "nesting.json").read_text())["parts"] == 10
    assert json.loads((out / "canopy" / "nesting.json").read_text())["parts"] == len(res.faces)

    one = tmp_path / "one"
    assert main(["nest", str(batch), "-o", str(one), "--object", "canopy", "-q"]) == EXIT_OK
    assert json.loads((one / "nesting.json").read_text())["parts"] == len(res.faces)
    assert main(["nest", str(batch), "-o", str(one), "--object", "nope"]) == EXIT_BAD_INPUT
    assert "no object named 'nope'" in capsys.readouterr().err

    # one object too big for the sheet: nothing is written for any object
    none = tmp_path / "none"
    assert main(["nest", str(batch), "-o", str(none), "--sheet", "800x6000"]) == EXIT_BAD_INPUT
    assert "object 'canopy'" in capsys.readouterr().err
    assert not none.exists()


def test_connected_grid_mesh(tmp_path):
    """A real connected mesh (shared vertices): a flat grid of 1.2 x 0.9 cells whose diagonals
    alternate, so half the triangles are mirror images of the other half."""
    import itertools

    from equiclass.core.examples import grid_faces
    from equiclass.core.result import CanonicalClass, Result
    from equiclass.fab import panel_labels
    n = 8
    xs, ys = np.meshgrid(np.arange(n + 1) * 1.2, np.arange(n + 1) * 0.9, indexing="ij")
    V = np.c_[xs.ravel(), ys.ravel(), np.zeros(xs.size)]
    F = grid_faces(n, n, alternate=True)
    # wind every face counter-clockwise seen from +z
    P = V[F]
    cw = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])[:, 2] < 0
    F[cw] = F[cw][:, [0, 2, 1]]
    outline = np.array([[0.0, 0.0], [1.2, 0.0], [1.2, 0.9]])      # AB 1.2, BC 0.9, CA 1.5
    edges = [1.2, 0.9, 1.5]
    mirrored = []
    for f in F:
        p = V[f]
        for perm in itertools.permutations(range(3)):
            q = p[list(perm)]
            if np.allclose(np.linalg.norm(q[[1, 2, 0]] - q, axis=1), edges):
                mirrored.append((perm[1] - perm[0]) % 3 != 1)
                break
    mirrored = np.array(mirrored)
    assert 0 < mirrored.sum() < len(F)
    res = Result(vertices=V, faces=F, labels=np.zeros(len(F), np.int64),
                 classes=[CanonicalClass(0, outline, count=len(F), mirrored=int(mirrored.sum()))],
                 panels=V[F], mirrored=mirrored, gaps=np.zeros(len(F)), deviation=np.zeros(len(V)),
                 stats={}, warnings=[])
    for lab in panel_labels(res):
        abc = V[F[lab.face]][list(lab.corners)]
        assert np.allclose(np.linalg.norm(abc[[1, 2, 0]] - abc, axis=1), edges)
    rep = write_fabrication(res, tmp_path, sheet=(6.0, 3.21), kerf=0.004, margin=0.02, spacing=0.01,
                            units="m")
    lay = nest(res, sheet=(6.0, 3.21), kerf=0.004, margin=0.02, spacing=0.01, units="m")
    from fab_checks import check_layout
    check_layout(lay, res)
    assert rep["classes"][0]["quantity"] == 128 and rep["classes"][0]["mirrored"] == int(mirrored.sum())
    assert rep["yield"] == pytest.approx(128 * 0.54 / (rep["sheets"] * 6.0 * 3.21))
    # sheets of exactly 4 x 4 cells: the panels tile them, 64 unmirrored on 2, 64 mirrored on 2
    exact = nest(res, sheet=(4.8, 3.6), units="m")
    check_layout(exact, res)
    assert exact.n_sheets == 4 and exact.yield_ == pytest.approx(1.0)
    assert all(len({exact.parts[i].mirrored for i in s.parts}) == 1 for s in exact.sheets)


def test_json_files_hold_the_same_document_indented_down_to_a_depth():
    """cutlist.json and nesting.json are indented to their parts and one line each below: the same
    JSON document as json.dumps writes, and json.dumps(indent=1) itself when nothing is deep."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from equiclass.fab.output import json_text
    leaf = st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=5)
    doc = st.recursive(leaf, lambda k: st.lists(k, max_size=4) | st.dictionaries(st.text(max_size=3), k,
                                                                                   max_size=4), max_leaves=25)

    @settings(max_examples=200, deadline=None)
    @given(doc, st.integers(0, 6))
    def check(d, depth):
        text = json_text(d, depth)
        assert text.endswith("\n") and json.loads(text) == json.loads(json.dumps(d))
        assert json_text(d, 50) == json.dumps(d, indent=1) + "\n"
        # below the depth every value is on its own line
        assert max((len(ln) - len(ln.lstrip(" ")) for ln in text.splitlines()), default=0) <= depth
    check()
