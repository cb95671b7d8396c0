"""OUT/report.html of a batch: one row per file, a picture of its panels coloured by class,
opened offline in a real headless Chromium."""
import base64
import colorsys
import html
import re

import numpy as np
import pytest

from browser_support import Browser, find_chromium
from equiclass import discretize
from equiclass.batch import run_batch
from equiclass.batch.report import panels_svg, previous_pictures
from equiclass.io.meshfile import write_mesh
from equiclass.io.rhino import class_colors
from test_batch import FAST_OPTS, sheet, write_3dm

IMG_RE = re.compile(r'<img data-output="([^"]*)"[^>]* src="data:image/svg\+xml;base64,([^"]*)"')


def _hue(rgb):
    return colorsys.rgb_to_hsv(*[c / 255 for c in rgb])[0]


def test_picture_colours_every_face_by_its_class():
    V, T, _ = sheet(6, amp=2.0)
    r = discretize(V, T, tolerance=0.05, max_classes=6, time_limit=5)
    svg = panels_svg([("roof", r)])
    fills = re.findall(r'<path d="M[^"]*Z" fill="#([0-9a-f]{6})"/>', svg)
    assert len(fills) == len(T)  # one panel per face
    got = sorted(_hue(tuple(int(f[i:i + 2], 16) for i in (0, 2, 4))) for f in fills)
    # shading changes a colour's brightness, never its hue: the hues are the classes' hues
    want = [_hue(c[:3]) for c in class_colors(r.n_classes)]
    used = np.bincount(r.labels, minlength=r.n_classes)
    expect = sorted(h for h, n in zip(want, used) for _ in range(n))
    assert np.allclose(got, expect, atol=0.02)
    assert panels_svg([]) == ""


def test_large_meshes_are_drawn_as_an_embedded_png_of_the_class_colours():
    import struct
    import zlib
    V, T, _ = sheet(6, amp=2.0)
    r = discretize(V, T, tolerance=0.05, max_classes=6, time_limit=5)
    svg = panels_svg([("roof", r)], max_vector_faces=10)
    m = re.search(r'<image width="(\d+)" height="(\d+)" href="data:image/png;base64,([^"]+)"', svg)
    assert m and "<path" not in svg
    png = base64.b64decode(m.group(3))
    assert png.startswith(b"\x89PNG\r\n\x1a\n")
    w, h = struct.unpack(">II", png[16:24])
    assert (w, h) == (int(m.group(1)), int(m.group(2)))
    idat = png[png.index(b"IDAT") + 4:png.index(b"IEND") - 8]
    rows = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + 3 * w)[:, 1:]
    px = rows.reshape(-1, 3)
    painted = px[(px != 255).any(axis=1)]
    assert len(painted) > 0.3 * w * h  # the surface fills much of the picture
    hues = np.array([_hue(c[:3]) for c in class_colors(r.n_classes)])
    # shading changes brightness only: nearly every pixel has the hue of a class (a few mix
    # two neighbouring panels or the background along edges)
    got = np.array([_hue(c) for c in painted])
    near = np.abs(got[:, None] - hues[None, :]).min(axis=1) < 0.02
    assert near.mean() > 0.9, near.mean()


def test_polygon_panels_are_drawn_with_all_their_corners():
    from types import SimpleNamespace
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0]], float)
    F = np.array([[0, 1, 2, 3], [1, 4, 5, -1]])  # a quad and a triangle, padded with -1
    r = SimpleNamespace(vertices=V, faces=F, labels=np.array([0, 1]),
                        classes=[SimpleNamespace(custom=False), SimpleNamespace(custom=True)])
    paths = re.findall(r'<path d="M([^"]*)Z" fill="#([0-9a-f]{6})"/>', panels_svg([("p", r)]))
    assert sorted(p.count("L") + 1 for p, _ in paths) == [3, 4]
    grey = [f for p, f in paths if p.count("L") == 2][0]
    assert len({grey[0:2], grey[2:4], grey[4:6]}) == 1  # the one-off panel is grey


def _batch(tmp_path):
    d = tmp_path / "in"
    (d / "sub").mkdir(parents=True)
    V, T, _ = sheet(4, amp=1.5)
    write_3dm(d / "roof & wall.3dm", {"roof": (V, T), "wall": sheet(2, shift=1.0)[:2]})
    write_mesh(d / "sub" / "plain.obj", *sheet(3, shift=0.4)[:2])
    (d / "corrupt.3dm").write_bytes((d / "roof & wall.3dm").read_bytes()[:1500])
    return d


def test_report_lists_every_file_with_its_numbers_and_links(tmp_path):
    d = _batch(tmp_path)
    out = tmp_path / "out"
    rows = run_batch([str(d)], out, FAST_OPTS, workers=2, progress=False, write_json=True)
    text = (out / "report.html").read_text(encoding="utf-8")
    pics = {html.unescape(o): p for o, p in IMG_RE.findall(text)}
    ok = [r for r in rows if r["status"] != "failed"]
    assert len(ok) == 2 and sorted(pics) == sorted(r["output"] for r in ok)
    for r in ok:
        svg = base64.b64decode(pics[r["output"]]).decode()
        assert svg.startswith("<svg") and svg.count("<path") == r["faces"]
        for o in r["outputs"]:                 # links relative to the report, to real files
            assert (out / o).is_file()
        assert f'{r["classes"]}</td>' in text
        assert f'{r["max_gap"]:.4g}' in text and f'{r["normal_change"]:.2f}°' in text
    assert 'href="roof%20%26%20wall.3dm"' in text and "roof &amp; wall.3dm" in text
    bad = next(r for r in rows if r["status"] == "failed")
    assert "cannot read" in bad["reason"] and "cannot read" in text
    assert "http://" not in text.replace('xmlns="http://www.w3.org/2000/svg"', "")
    # a resumed batch that skips every file keeps their pictures
    again = run_batch([str(d)], out, FAST_OPTS, workers=2, progress=False, write_json=True)
    assert {r["status"] for r in again} == {"skipped", "failed"}
    assert previous_pictures(out) == {o: base64.b64decode(p).decode() for o, p in pics.items()}


@pytest.mark.skipif(find_chromium() is None, reason="needs Chromium (Debian package chromium)")
def test_report_renders_offline_in_chromium_with_every_picture(tmp_path):
    d = _batch(tmp_path)
    out = tmp_path / "out"
    rows = run_batch([str(d)], out, FAST_OPTS, workers=2, progress=False)
    with Browser() as b:
        b.open((out / "report.html").resolve().as_uri())
        imgs = b.evaluate("Array.from(document.images).map(i => [i.complete, i.naturalWidth, "
                          "i.naturalHeight, i.getBoundingClientRect().width, "
                          "i.dataset.output])")
        cells = b.evaluate("Array.from(document.querySelectorAll('tbody tr')).map("
                           "r => r.cells[1].textContent)")
        b.screenshot(str(tmp_path / "report.png"))
        asked = [u for u in b.requests() if not u.startswith(("file:", "data:"))]
    ok = [r for r in rows if r["status"] != "failed"]
    assert len(imgs) == len(ok) == 2
    for complete, w, h, shown, output in imgs:  # every picture decoded and laid out
        assert complete and w > 50 and h > 10 and shown > 50, (output, w, h, shown)
    assert sorted(i[4] for i in imgs) == sorted(r["output"] for r in ok)
    assert sorted(cells) == sorted(r["file"] for r in rows)
    assert asked == []  # nothing fetched: the report works offline
    assert (tmp_path / "report.png").stat().st_size > 10_000
