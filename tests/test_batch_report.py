"""OUT/report.html of a batch: one row per file, a picture of its panels coloured by class,
opened offline in a real headless Chromium."""
import base64
import colorsys
import html
import re
from pathlib import Path

import numpy as np
import pytest

from browser_support import Browser, find_chromium
from test_batch import FAST_OPTS, sheet, write_3dm

from equiclass import discretize
from equiclass.io.meshfile import write_mesh
from equiclass.io.batch import run_batch
from equiclass.io.report import panels_svg, previous_pictures
from equiclass.io.rhino import class_colors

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
