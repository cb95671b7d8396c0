"""The .3dm's bulk objects written as archive records (equiclass.io.records): the same bytes as
rhino3dm's own records, spliced into a file rhino3dm reads back with every object, layer, name and
user string; and rhino3dm adding them when the archive is not as expected."""
import base64
import struct
import uuid

import numpy as np
import pytest
import rhino3dm
from hypothesis import given, settings
from hypothesis import strategies as st

from equiclass.io import model3dm as M
from equiclass.io import records as RC
from test_io_3dm import FAST, SAMPLES

text = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\0"),
               min_size=0, max_size=12)
#: object names as the layers hold them (C07-012, sheet_001, C07-012 label); others: rhino3dm
names = st.from_regex(r"\A(?:[A-Za-z0-9_](?:[A-Za-z0-9_ .\-]{0,10}[A-Za-z0-9_.\-])?)?\Z")
VERSIONS = (5, 6, 7, 8)


def encode(f, version):
    o = rhino3dm.File3dmWriteOptions()
    o.Version = version
    o.SaveUserData = True
    return base64.b64decode(f.Encode(o))


def model_with_layers():
    f = rhino3dm.File3dm()
    ids = []
    for name in ("first", "second", "third"):
        lay = rhino3dm.Layer()
        lay.Name = name
        i = f.Layers.Add(lay)
        ids.append((i, str(f.Layers[i].Id)))
    a = rhino3dm.ObjectAttributes()
    a.LayerIndex = ids[0][0]
    f.Objects.AddTextDot("made by rhino3dm", rhino3dm.Point3d(0, 0, 0), a)
    return f, ids


def records_by_id(data):
    """Each object record of an archive, by the object id in its attributes."""
    out = {}
    for rec in RC._object_records(data):
        (_, _, lo, hi), = RC._chunks(rec, 0, len(rec))
        attrs = RC._chunks(rec, lo, hi - 4)[2]
        out[str(uuid.UUID(bytes_le=rec[attrs[2] + 1:attrs[2] + 17]))] = rec
    return out


def some_bulk(layers, texts, names, values, rng):
    bulk = RC.Bulk()
    n = len(texts)
    pts = rng.normal(size=(n, 3)) * 1e3
    ids = bulk.dots(layers[1][1], layers[1][0], texts, names, pts.tolist(),
                    (("label", names), ("value", values)))
    ids += bulk.dots(layers[2][1], layers[2][0], texts, names, pts.tolist())
    runs = []
    for j in range(n):
        k = 3 + j % 4
        P = rng.normal(size=(k, 3))
        runs.append(np.vstack([P, P[:1]]))
    ids += bulk.polylines(layers[0][1], layers[0][0], runs, names, (("face", values),))
    return bulk, ids, pts, runs


def content(path):
    """Every object of a file: (layer path, name, user strings, geometry), sorted."""
    g = rhino3dm.File3dm.Read(str(path))
    paths = {i: lay.FullPath for i, lay in enumerate(g.Layers)}
    rows = []
    for o in g.Objects:
        geo = o.Geometry
        if isinstance(geo, rhino3dm.TextDot):
            shape = (geo.Text, geo.Point.X, geo.Point.Y, geo.Point.Z)
        elif isinstance(geo, rhino3dm.PolylineCurve):
            shape = tuple((geo.Point(i).X, geo.Point(i).Y, geo.Point(i).Z) for i in range(geo.PointCount))
        else:
            shape = type(geo).__name__
        rows.append((paths[o.Attributes.LayerIndex], o.Attributes.Name,
                     tuple(sorted(map(tuple, o.Attributes.GetUserStrings()))), shape))
    return sorted(rows)


@pytest.mark.parametrize("version", VERSIONS)
def test_templates_are_checked_for_every_archive_version(version):
    assert RC.available(version)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(text, names, text), min_size=1, max_size=6), st.sampled_from(VERSIONS),
       st.integers(0, 2**31 - 1))
def test_spliced_records_are_rhino3dms_own_bytes(rows, version, seed):
    """The same objects (same ids) added by rhino3dm and encoded give, record for record, the
    bytes the splice writes; both files read back alike."""
    texts, names, values = (list(c) for c in zip(*rows))
    rng = np.random.default_rng(seed)
    f1, lay1 = model_with_layers()
    bulk, ids, _, _ = some_bulk(lay1, texts, names, values, rng)
    spliced = RC.splice(encode(f1, version), bulk, version)
    f2, lay2 = model_with_layers()
    bulk2 = RC.Bulk(groups=[RC._Objects(**{**g.__dict__, "layer_id": lay2[[x[1] for x in lay1].index(g.layer_id)][1]})
                            for g in bulk.groups])
    RC.add_to_model(f2, bulk2)
    theirs = records_by_id(encode(f2, version))
    mine = records_by_id(spliced)
    assert set(ids) <= set(mine) and set(ids) <= set(theirs)
    for i in ids:
        assert mine[i] == theirs[i]
    assert struct.unpack_from("<q", spliced, len(spliced) - 8)[0] == len(spliced)


def test_the_spliced_file_reads_back_with_every_object(tmp_path):
    f, layers = model_with_layers()
    rng = np.random.default_rng(3)
    texts = ["C07-012", "Ω-Ünïcode 🙂", "", "x" * 40]
    names = ["a", "b", "c", "d"]
    values = ["1", "", "three", "4"]
    bulk, ids, pts, runs = some_bulk(layers, texts, names, values, rng)
    p = M._write_model(f, tmp_path / "out.3dm", 8, bulk=bulk)
    g = rhino3dm.File3dm.Read(str(p))
    assert len(g.Objects) == 1 + 3 * len(texts)
    paths = {i: lay.FullPath for i, lay in enumerate(g.Layers)}
    got = {str(o.Attributes.Id): o for o in g.Objects}
    for j in range(len(texts)):
        dot, bare, line = got[ids[j]], got[ids[len(texts) + j]], got[ids[2 * len(texts) + j]]
        assert paths[dot.Attributes.LayerIndex] == "second"
        assert paths[bare.Attributes.LayerIndex] == "third"
        assert paths[line.Attributes.LayerIndex] == "first"
        assert dot.Geometry.Text == texts[j] and dot.Attributes.Name == names[j]
        assert np.allclose([dot.Geometry.Point.X, dot.Geometry.Point.Y, dot.Geometry.Point.Z], pts[j])
        user = dict(dot.Attributes.GetUserStrings())
        assert user.get("label") == names[j] and user.get("value", "") == values[j]
        assert dict(bare.Attributes.GetUserStrings()) == {}
        c = line.Geometry
        assert isinstance(c, rhino3dm.PolylineCurve) and c.IsClosed
        P = np.array([[c.Point(i).X, c.Point(i).Y, c.Point(i).Z] for i in range(c.PointCount)])
        assert np.array_equal(P, runs[j])


def test_layers_are_found_by_id_in_a_model_read_from_a_file(tmp_path):
    """A model read back indexes its layers as the file does; the records take the archive's
    index of their layer, found by its id."""
    f, layers = model_with_layers()
    src = M._write_model(f, tmp_path / "src.3dm", 8)
    g = rhino3dm.File3dm.Read(str(src))
    lay = [(i, str(L.Id)) for i, L in enumerate(g.Layers)]
    bulk = RC.Bulk()
    ids = bulk.dots(lay[2][1], lay[2][0], ["t"], ["n"], [(1.0, 2.0, 3.0)])
    out = rhino3dm.File3dm.Read(str(M._write_model(g, tmp_path / "out.3dm", 8, bulk=bulk)))
    (o,) = [o for o in out.Objects if str(o.Attributes.Id) == ids[0]]
    assert out.Layers[o.Attributes.LayerIndex].Name == "third"


def test_rhino3dm_adds_the_objects_when_the_archive_is_not_as_expected(tmp_path, monkeypatch):
    f, layers = model_with_layers()
    bulk, ids, _, _ = some_bulk(layers, ["a", "b"], ["n1", "n2"], ["v1", "v2"], np.random.default_rng(0))

    def refuse(*a, **k):
        raise ValueError("unexpected archive layout")
    monkeypatch.setattr(RC, "splice", refuse)
    g = rhino3dm.File3dm.Read(str(M._write_model(f, tmp_path / "out.3dm", 8, bulk=bulk)))
    got = {str(o.Attributes.Id): o for o in g.Objects}
    assert set(ids) <= set(got) and len(g.Objects) == 1 + len(ids)
    assert dict(got[ids[0]].Attributes.GetUserStrings()) == {"label": "n1", "value": "v1"}


@pytest.mark.parametrize("faces", ["triangles", "polygons"])
@pytest.mark.parametrize("version", (6, 8))
def test_a_result_file_has_the_same_objects_either_way(faces, version, tmp_path, monkeypatch):
    """write_result_3dm with records and with rhino3dm adding every object: the same objects on
    the same layers with the same names, user strings and geometry (triangle parts, and the
    triangle and quad parts of a mixed polygon mesh; two archive versions)."""
    from equiclass import discretize
    if faces == "triangles":
        from equiclass.core.examples import paraboloid_dome
        V, F = paraboloid_dome(5)
        r = discretize(V, F, options=FAST)
    else:
        from equiclass.core.polygon_examples import mixed_grid
        V, F = mixed_grid(4, 4)
        r = discretize(V, F, polygons=True, tolerance=5.0, max_classes=6, time_limit=10)

    fast = content(M.write_result_3dm(tmp_path / "fast.3dm", r, "roof", version=version))
    monkeypatch.setattr(RC, "_templates", lambda version: None)
    slow = content(M.write_result_3dm(tmp_path / "slow.3dm", r, "roof", version=version))
    assert fast == slow
    assert sum(1 for row in fast if row[0] == "roof::labels") == len(F)
    assert sum(1 for row in fast if row[0] == "roof::nesting") >= 2 * len(F)


def test_objects_with_names_openNURBS_would_change_are_added_by_rhino3dm(tmp_path):
    f, layers = model_with_layers()
    bulk = RC.Bulk()
    plain = bulk.dots(layers[1][1], layers[1][0], ["a"], ["C07-012"], [(0.0, 0.0, 0.0)])
    odd = bulk.dots(layers[1][1], layers[1][0], ["b", "c"], [" padded ", "{x}"], [(1.0, 0, 0)] * 2)
    assert [g.plain for g in bulk.groups] == [True, False]
    g = rhino3dm.File3dm.Read(str(M._write_model(f, tmp_path / "out.3dm", 8, bulk=bulk)))
    got = {str(o.Attributes.Id): o for o in g.Objects}
    assert set(plain + odd) <= set(got) and len(g.Objects) == 4
    assert got[plain[0]].Attributes.Name == "C07-012"
    ref = rhino3dm.File3dm()
    for n in (" padded ", "{x}"):
        a = rhino3dm.ObjectAttributes()
        a.Name = n
        ref.Objects.AddTextDot(n, rhino3dm.Point3d(0, 0, 0), a)
    back = rhino3dm.File3dm.Read(str(M._write_model(ref, tmp_path / "ref.3dm", 8)))
    assert [got[i].Attributes.Name for i in odd] == [o.Attributes.Name for o in back.Objects]
    assert [got[i].Attributes.Name for i in odd] != [" padded ", "{x}"]   # openNURBS changed them



@pytest.mark.parametrize("sample", ["mesh.3dm", "MeshSphere_r5.3dm"])
def test_a_file_rhino_wrote_gives_the_same_objects_either_way(sample, tmp_path, monkeypatch):
    """Files Rhino wrote (archive versions 8 and 5, their own layer tables): processed with the
    records and with rhino3dm adding every object, the outputs hold the same objects."""
    src = SAMPLES / sample
    if not src.is_file():
        pytest.skip("../shared reference files not present")
    M.process_3dm(src, tmp_path / "fast.3dm", FAST)
    monkeypatch.setattr(RC, "_templates", lambda version: None)
    M.process_3dm(src, tmp_path / "slow.3dm", FAST)
    fast, slow = (content(tmp_path / n) for n in ("fast.3dm", "slow.3dm"))
    assert len(fast) == len(slow) and fast == slow
    assert any(row[0].endswith("::labels") for row in fast)
