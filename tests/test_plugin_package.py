"""The Rhino package of the command: its manifest, and a .yak built from a clean folder and read back.

Rhino's Yak tool is not needed: ``plugin/build_yak.py --no-yak`` zips the clean folder itself (a .yak
is a zip with manifest.yml at its top), which is what is read back here.
"""
from __future__ import annotations

import importlib.util
import struct
import sys
import zipfile
import zlib
from pathlib import Path

import pytest

from plugin_support import PLUGIN, ROOT


def load_builder():
    spec = importlib.util.spec_from_file_location("build_yak", PLUGIN / "build_yak.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["build_yak"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_the_manifest_says_what_the_package_is():
    b = load_builder()
    text = (PLUGIN / "manifest.yml").read_text(encoding="utf-8")
    fields = b.manifest_fields(text)
    assert {"name", "version", "authors", "description", "url", "icon", "keywords"} <= set(fields)
    assert fields["name"].replace("-", "").isalnum() and fields["name"] == fields["name"].lower()
    assert fields["version"] == b.project_version()
    assert fields["url"].startswith("https://") and fields["icon"] == "icon.png"
    description = " ".join(text.split("description: >", 1)[1].split("\nurl:", 1)[0].split())
    # exactly what it is: scripts, no compiled plug-in, no command of its own, and the server it needs
    for words in ("Python 3 script files", "holds no compiled plug-in (.rhp)",
                  "does not register a command by itself", "alias EquiclassDiscretize",
                  "equiclass serve"):
        assert words in description, words


def png_size_and_colours(data: bytes):
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, chunks = 8, {}
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos:pos + 4])
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        (crc,) = struct.unpack(">I", data[pos + 8 + n:pos + 12 + n])
        assert crc == zlib.crc32(kind + body)
        chunks[kind] = chunks.get(kind, b"") + body
        pos += 12 + n
    w, h, depth, colour_type = struct.unpack(">IIBB", chunks[b"IHDR"][:10])
    assert depth == 8 and colour_type == 6
    raw = zlib.decompress(chunks[b"IDAT"])
    stride = 1 + 4 * w
    pixels = {tuple(raw[r * stride + 1 + 4 * x: r * stride + 5 + 4 * x]) for r in range(h) for x in range(w)}
    return (w, h), pixels


def test_a_package_built_from_a_clean_folder(tmp_path):
    b = load_builder()
    # the source folder may hold caches and other files: none of them go into the package
    (PLUGIN / "__pycache__").mkdir(exist_ok=True)
    target = b.build(tmp_path, use_yak=False)
    assert target.name == f"equiclass-{b.project_version()}-rh8-any.yak"
    assert [p.name for p in tmp_path.iterdir()] == [target.name]  # the build folder is gone
    with zipfile.ZipFile(target) as z:
        names = sorted(z.namelist())
        assert names == sorted(["manifest.yml", "equiclass_discretize.py", "equiclass_transport.py",
                                "icon.png", "misc/README.txt"])
        assert not any("__pycache__" in n or n.endswith(".pyc") for n in names)
        for n in ("manifest.yml", "equiclass_discretize.py", "equiclass_transport.py"):
            assert z.read(n) == (PLUGIN / n).read_bytes()
        size, colours = png_size_and_colours(z.read("icon.png"))
        readme = z.read("misc/README.txt").decode("utf-8")
    assert size == (64, 64) and {(59, 125, 216, 255), (232, 163, 61, 255), (0, 0, 0, 0)} <= colours
    assert "_-RunPythonScript" in readme and "EquiclassDiscretize" in readme
    assert b.project_version() in readme and "equiclass serve" in readme
    # a rebuild gives the same bytes
    again = b.build(tmp_path / "again", use_yak=False)
    assert again.read_bytes() == target.read_bytes()


def test_a_build_refuses_a_folder_that_is_not_clean_and_a_manifest_that_drifted(tmp_path, monkeypatch):
    b = load_builder()
    (tmp_path / "old.py").write_text("x = 1\n")
    with pytest.raises(SystemExit, match="clean folder"):
        b.assemble(tmp_path)
    monkeypatch.setattr(b, "project_version", lambda: "9.9.9")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SystemExit, match="9.9.9"):
        b.assemble(empty)
    with pytest.raises(SystemExit, match="no Yak tool"):
        b.find_yak(str(tmp_path / "yak.exe"))
