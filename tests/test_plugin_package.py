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

import pytest

from plugin_support import PLUGIN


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
    assert {"name", "version", "authors", "description", "icon", "keywords"} <= set(fields)
    assert fields["name"].replace("-", "").isalnum() and fields["name"] == fields["name"].lower()
    assert fields["version"] == b.project_version()
    assert fields["icon"] == "icon.png"
    # no url: the project has no public page yet (it pointed at a PyPI page that does not exist)
    assert "url" not in fields
    # the scripts state the same version (the command checks the transport module's)
    for name in b.VERSIONED_SCRIPTS:
        assert b.script_version((PLUGIN / name).read_text(encoding="utf-8")) == b.project_version()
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
                                "equiclass_launcher.py", "icon.png", "misc/README.txt"])
        assert not any("__pycache__" in n or n.endswith(".pyc") for n in names)
        for n in ("manifest.yml", "equiclass_discretize.py", "equiclass_transport.py",
                  "equiclass_launcher.py"):
            assert z.read(n) == (PLUGIN / n).read_bytes()
        size, colours = png_size_and_colours(z.read("icon.png"))
        readme = z.read("misc/README.txt").decode("utf-8")
    assert size == (64, 64) and {(59, 125, 216, 255), (232, 163, 61, 255), (0, 0, 0, 0)} <= colours
    assert "_-RunPythonScript" in readme and "EquiclassDiscretize" in readme
    assert b.project_version() in readme and "equiclass serve" in readme
    # installed with yak install of the file itself, no package source; the alias runs the launcher
    # from the user's own folder, never a file inside the versioned package folder
    assert f"install {target.name}" in readme and "PackageManager.Sources" not in readme
    macro = next(line for line in readme.splitlines() if "_-RunPythonScript" in line)
    assert "equiclass_launcher.py" in macro and "packages" not in macro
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


def fake_yak(tmp_path):
    """A stand-in for Rhino's Yak tool that does what the Yak CLI reference says ``yak build`` does
    with a folder holding no .rhp or .gha: a zip of the folder named <name>-<version>-any-any.yak."""
    tool = tmp_path / "bin" / "yak"
    tool.parent.mkdir()
    tool.write_text(
        f"#!{sys.executable}\n"
        "import re, sys, zipfile, pathlib\n"
        "assert sys.argv[1:] == ['build', '--platform', 'any'], sys.argv\n"
        "text = pathlib.Path('manifest.yml').read_text()\n"
        "name = re.search(r'^name: (.+)$', text, re.M).group(1).strip()\n"
        "version = re.search(r'^version: (.+)$', text, re.M).group(1).strip()\n"
        "files = sorted(p for p in pathlib.Path('.').rglob('*') if p.is_file())\n"
        "with zipfile.ZipFile(f'{name}-{version}-any-any.yak', 'w') as z:\n"
        "    for p in files:\n"
        "        z.write(p, p.as_posix())\n", encoding="utf-8")
    tool.chmod(0o755)
    return tool


@pytest.mark.skipif(sys.platform.startswith("win"), reason="the stand-in Yak is a script with a #! line")
def test_a_yak_build_is_tagged_for_rhino_8(tmp_path):
    """``yak build`` names a package of scripts only any-any (only .rhp and .gha files are
    inspected): offered to Rhino 7, whose IronPython cannot run the scripts.  The build writes the
    rh8 tag in that path too, the same name as the zip path."""
    b = load_builder()
    target = b.build(tmp_path / "out", yak=str(fake_yak(tmp_path)))
    assert target.name == f"equiclass-{b.project_version()}-rh8-any.yak"
    assert [p.name for p in (tmp_path / "out").iterdir()] == [target.name]
    with zipfile.ZipFile(target) as z:
        assert "manifest.yml" in z.namelist() and "equiclass_launcher.py" in z.namelist()
    zipped = b.build(tmp_path / "zip", use_yak=False)
    assert zipped.name == target.name


def load_launcher():
    spec = importlib.util.spec_from_file_location("equiclass_launcher", PLUGIN / "equiclass_launcher.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_launcher_runs_the_newest_installed_version(tmp_path, monkeypatch):
    """The alias runs the launcher, which survives updates: it runs the newest version folder's
    command (0.10.0 after 0.9.2, a release after its beta), skips folders without the script, says
    where it looked when nothing is installed, and EQUICLASS_PLUGIN_DIR wins."""
    la = load_launcher()
    appdata = tmp_path / "Roaming"
    root = appdata / "McNeel" / "Rhinoceros" / "packages" / "8.0" / "equiclass"
    env = {"APPDATA": str(appdata)}
    with pytest.raises(LookupError, match="no installed equiclass package"):
        la.find_script(env, platform="win32")
    for version in ("0.9.2", "0.10.0-beta", "0.10.0", "junk"):
        (root / version).mkdir(parents=True)
        (root / version / "equiclass_discretize.py").write_text(
            "import pathlib\npathlib.Path(__file__).with_name('ran').write_text(__name__)\n")
    (root / "0.11.0").mkdir()  # an update half removed: no script
    assert la.find_script(env, platform="win32") == str(root / "0.10.0" / "equiclass_discretize.py")
    mac = tmp_path / "home"
    mac_root = mac / "Library" / "Application Support" / "McNeel" / "Rhinoceros" / "packages" / "8.0"
    (mac_root / "equiclass" / "0.1.0").mkdir(parents=True)
    (mac_root / "equiclass" / "0.1.0" / "equiclass_discretize.py").write_text("")
    assert la.find_script({}, home=str(mac), platform="darwin").endswith(
        "0.1.0/equiclass_discretize.py")
    # runs it as a script (run_name __main__), so the command's RunCommand() runs
    monkeypatch.setattr(la, "find_script", lambda: str(root / "0.10.0" / "equiclass_discretize.py"))
    la.main()
    assert (root / "0.10.0" / "ran").read_text() == "__main__"
    own = tmp_path / "checkout"
    own.mkdir()
    with pytest.raises(LookupError, match="holds no"):
        load_launcher().find_script({"EQUICLASS_PLUGIN_DIR": str(own)})
    (own / "equiclass_discretize.py").write_text("")
    assert load_launcher().find_script({"EQUICLASS_PLUGIN_DIR": str(own)}) == str(own / "equiclass_discretize.py")


def test_the_launcher_runs_under_python39(tmp_path):
    from plugin_support import python39
    found = python39()
    if found is None:
        pytest.skip("no CPython 3.9 on this machine (set PYTHON39 to one)")
    import subprocess
    cmd, env = found
    root = tmp_path / "McNeel" / "Rhinoceros" / "packages" / "8.0" / "equiclass"
    for version in ("0.2.0", "0.10.1"):
        (root / version).mkdir(parents=True)
        (root / version / "equiclass_discretize.py").write_text(f"print('ran {version}', __name__)\n")
    env = dict(env, APPDATA=str(tmp_path))
    env.pop("EQUICLASS_PLUGIN_DIR", None)
    script = ("import sys, runpy\nsys.platform = 'win32'\nprint(sys.version_info[:2])\n"
              "runpy.run_path(sys.argv[1], run_name='__main__')\n")
    p = subprocess.run(cmd + ["-c", script, str(PLUGIN / "equiclass_launcher.py")], capture_output=True,
                       text=True, timeout=60, env=env)
    assert p.returncode == 0, p.stderr
    assert p.stdout.splitlines() == ["(3, 9)", "ran 0.10.1 __main__"]
