"""Edge flips end to end: every output takes its faces from the Result.  A flipped result written
to .3dm and OBJ (and through the CLI) reads back with the new faces and certifies against the
input surface; through Hops and the real compute_rhino3d client the mesh comes back with its new
faces and the report says how many edges were flipped."""
from __future__ import annotations

import json

import compute_rhino3d.Util as cu
import numpy as np
import pytest
import rhino3dm

import equiclass
from answer_checks import check_answer, curve_points, diagonal, panel_polygons
from equiclass.app import create_app
from equiclass.cli import EXIT_OK, main
from equiclass.core import flips as FL
from equiclass.core.congruence import outline_coords
from equiclass.core.pipeline import certify
from equiclass.io import rhino as R
from equiclass.io.meshfile import read_mesh, write_mesh
from equiclass.io.model3dm import write_result_3dm
from hops_emulator import HopsEmulator, LiveServer, flask_transport, rhino_mesh
from test_core_flips import designer_lattice
from test_core_pipeline import distance_to_mesh

TOL = 0.5


@pytest.fixture(scope="module")
def flipped():
    V, F, _ = designer_lattice()
    r = equiclass.discretize(V, F, tolerance=TOL, flips=True)
    assert r.stats["flips"] > 0 and not np.array_equal(r.faces, F)
    return V, F, r


def certified(V_in, F_in, X, F, classes, stats):
    """Gaps of the faces read back (X, F) against the result's classes, and the deviation of X
    from the input surface (V_in, F_in): both within the result's limits."""
    rep = [c for c in classes if not c.custom]
    b = outline_coords(np.asarray([c.outline for c in rep], float))
    gaps = certify(np.asarray(X, float), np.asarray(F, np.int64), b, np.zeros(len(F), bool),
                   stats["oriented"])[2]
    dev = distance_to_mesh(np.asarray(X, float), V_in, F_in)
    return gaps.max() <= stats["tolerance"] * (1 + 1e-9) and \
        dev.max() <= stats["max_deviation"] + 1e-9


def faces_as_sets(F):
    return sorted(tuple(sorted(f)) for f in np.asarray(F).tolist())


def test_obj_reads_back_with_the_new_faces_and_certifies(flipped, tmp_path):
    V, F, r = flipped
    p = write_mesh(tmp_path / "out.obj", r.vertices, r.faces, labels=r.labels)
    X, F2, _ = read_mesh(p)
    assert faces_as_sets(F2) == faces_as_sets(r.faces) != faces_as_sets(F)
    assert certified(V, F, X, F2, r.classes, r.stats)


def test_3dm_layers_hold_the_new_faces_and_certify(flipped, tmp_path):
    V, F, r = flipped
    p = write_result_3dm(tmp_path / "out.3dm", r, name="roof")
    f = rhino3dm.File3dm.Read(str(p))
    layers = {lay.Index: lay.FullPath for lay in f.Layers}
    panels = [o.Geometry for o in f.Objects if layers[o.Attributes.LayerIndex] == "roof::panels"]
    assert len(panels) == 1
    X, F2, _ = R.mesh_to_arrays(panels[0])
    assert np.array_equal(F2, r.faces)
    assert certified(V, F, X, F2, r.classes, r.stats)
    # the per-class layers hold the faces of the flipped mesh
    seen = 0
    for o in f.Objects:
        if "::classes::" in layers[o.Attributes.LayerIndex]:
            sel = json.loads(o.Geometry.GetUserString("equiclass.faces"))
            _, Fc, _ = R.mesh_to_arrays(o.Geometry)
            assert faces_as_sets(_global(Fc, R.mesh_vertices(o.Geometry), X)) == \
                faces_as_sets(np.asarray(r.faces)[sel])
            seen += len(sel)
    assert seen == len(r.faces)


def _global(Fc, Vc, X):
    """Faces of a per-class mesh (its own vertex list) in the vertex numbering of X."""
    idx = [int(np.argmin(np.linalg.norm(X - v, axis=1))) for v in Vc]
    return np.asarray(idx)[np.asarray(Fc)]


def test_the_cli_writes_the_new_faces_and_its_table_counts_the_flips(flipped, tmp_path, capsys):
    V, F, r = flipped
    src = write_mesh(tmp_path / "in.obj", V, F)
    out, js = tmp_path / "out.obj", tmp_path / "r.json"
    assert main(["discretize", str(src), "-o", str(out), "--json", str(js), "--tolerance",
                 str(TOL), "--flips"]) == EXIT_OK
    table = capsys.readouterr().out
    head, _, row = table.strip().splitlines()[-3:]
    cols = dict(zip(head.split(), row.split()))
    data = json.loads(js.read_text())
    assert int(cols["flips"]) == data["stats"]["flips"] == len(data["flipped"]) > 0
    X, F2, _ = read_mesh(out)
    assert faces_as_sets(F2) == faces_as_sets(data["faces"])
    assert np.array_equal(FL.replay_flips(F, data["flipped"]), np.asarray(data["faces"]))
    back = equiclass.result_from_json(data)
    assert certified(V, F, X, F2, back.classes, data["stats"])


@pytest.fixture(scope="module")
def app():
    a = create_app({"EQUICLASS_HOPS_TIME_BUDGET": 30.0})
    yield a
    a.extensions["equiclass"].shutdown()


def test_hops_mesh_comes_back_with_its_new_faces(app, flipped):
    V, F, r = flipped
    h = HopsEmulator(flask_transport(app.test_client()), "http://localhost:8750/discretize")
    h.connect()
    res = h.solve({"Mesh": rhino_mesh(V, F), "Tolerance": TOL, "Flips": True})
    assert res.status == 200, res.errors
    X, F2, _ = R.mesh_to_arrays(res.single("Mesh"))
    assert np.array_equal(F2, r.faces)
    assert len(res.values("Labels")) == len(F2)
    assert f"edge flips: {r.stats['flips']} edges flipped" in res.single("Report")
    # the answer, checked on its own flipped faces against a computation of its own: discretize's
    # vertices, moved, every panel its class's outline placed within the tolerance
    check_answer(V, F2, X, res.values("Labels"), [curve_points(c) for c in res.values("Outlines")],
                 tolerance=TOL / 100 * diagonal(V), reference=r.vertices,
                 panels=panel_polygons(res.single("Panels"), F2.tolist()),
                 max_gap=res.single("MaxGap"), counts=res.values("Counts"))
    off = h.solve({"Mesh": rhino_mesh(V, F), "Tolerance": TOL})
    assert np.array_equal(R.mesh_to_arrays(off.single("Mesh"))[1], F)
    assert "edge flips" not in off.single("Report")


def test_compute_rhino3d_mesh_comes_back_with_its_new_faces(flipped):
    V, F, r = flipped
    s = LiveServer(create_app({"EQUICLASS_HOPS_TIME_BUDGET": 30.0}))
    old = cu.url
    try:
        cu.url = s.url + "/"
        res = cu.ComputeFetch("equiclass/discretize",
                              [rhino_mesh(V, F), {"tolerance": TOL, "flips": True}])
        mesh = cu.DecodeToCommonObject(res["mesh"])
        X, F2, _ = R.mesh_to_arrays(mesh)
        assert np.array_equal(F2, r.faces)
        assert res["stats"]["flips"] == len(res["flipped"]) == r.stats["flips"]
        assert certified(V, F, X, F2, r.classes, r.stats)
    finally:
        cu.url = old
        s.close()
