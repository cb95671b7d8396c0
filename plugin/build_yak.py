"""Build the Rhino package (.yak) of the EquiclassDiscretize command from a clean folder.

    python plugin/build_yak.py                      # -> dist/rhino/equiclass-<version>-rh8-any.yak
    python plugin/build_yak.py --yak "C:\\Program Files\\Rhino 8\\System\\Yak.exe"

What the package is (manifest.yml says the same): the command's two Python 3 files, a launcher, an
icon and a read-me; no compiled plug-in (.rhp).  Installing it (``yak install
equiclass-<version>-rh8-any.yak``, or Rhino's Package Manager) copies the files into Rhino's package
folder; it does not register a command by itself, so the read-me tells how to add the
``EquiclassDiscretize`` alias once.  The alias runs the launcher from a folder of the user's own,
and the launcher runs the newest installed version, so that an update (which replaces the
versioned package folder) leaves the alias working.  (A .rhp that registers the command is built in
Rhino 8's Script Editor, which this script cannot run: see docs/grasshopper.md.)

Steps: a fresh folder holding only the files listed in PACKAGE_FILES, the icon and the read-me (no
``__pycache__``, nothing else from the source folder); the manifest's and the scripts' versions
checked against pyproject.toml; then ``yak build --platform any`` in that folder when the Yak tool
is found (``--yak``, PATH, or Rhino 8's usual install places), else the same folder zipped by this
script -- a .yak is a zip archive with manifest.yml at its top.

The distribution tag: ``yak build`` inspects only .rhp and .gha files for the Rhino version, and
names a package holding neither ``...-any-any.yak`` (Yak CLI reference, "Build").  That would offer
the scripts to Rhino 7, whose IronPython 2 cannot run them.  So both paths write
``equiclass-<version>-rh8-any.yak``: the file Yak built is renamed, since the tag is the file name's
last part.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import struct
import subprocess
import sys
import tempfile
import zipfile
import zlib
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
#: the files of the package, from this folder
PACKAGE_FILES = ("manifest.yml", "equiclass_discretize.py", "equiclass_transport.py",
                 "equiclass_launcher.py")
#: the scripts that state the package version (``VERSION = "..."``): checked against pyproject.toml
VERSIONED_SCRIPTS = ("equiclass_discretize.py", "equiclass_transport.py")
ICON = "icon.png"
DISTRIBUTION = "rh8-any"  # Rhino 8 (its CPython 3 runs the scripts), Windows and Mac
YAK_PLACES = (r"C:\Program Files\Rhino 8\System\Yak.exe",
              "/Applications/Rhino 8.app/Contents/Resources/bin/yak")

README = """equiclass for Rhino 8: the EquiclassDiscretize command
=====================================================

This package (equiclass-{version}-rh8-any.yak, for Rhino 8 on Windows and Mac) holds the command's
Python 3 script (equiclass_discretize.py), its helper module (equiclass_transport.py) and a
launcher (equiclass_launcher.py).  It holds no compiled plug-in, so Rhino does not list a new
command by itself: add it once as an alias.

0. Install the package file with Rhino's Yak tool in a terminal (Rhino loads it when it next starts):
       "C:\\Program Files\\Rhino 8\\System\\Yak.exe" install equiclass-{version}-rh8-any.yak
       "/Applications/Rhino 8.app/Contents/Resources/bin/yak" install equiclass-{version}-rh8-any.yak
   (Windows, Mac); a package from a package server installs through _PackageManager.
1. Copy equiclass_launcher.py from the installed package, in
   %APPDATA%\\McNeel\\Rhinoceros\\packages\\8.0\\equiclass\\{version}  (Windows) or
   ~/Library/Application Support/McNeel/Rhinoceros/packages/8.0/equiclass/{version}  (Mac),
   to a folder of your own (for example Documents/Rhino scripts).  The launcher runs the newest
   installed version of the command, so the alias keeps working after an update (which replaces
   the folder above by one named after the new version).
2. Tools > Options > Aliases (Mac: Rhino > Settings > Aliases): add the alias EquiclassDiscretize
   with the macro
       _-RunPythonScript "<your folder>/equiclass_launcher.py"
3. Install the equiclass server, which does the work (a Python package: see the project's
   docs/grasshopper.md, step 1), and start it in a terminal:
       equiclass serve

Then type EquiclassDiscretize.  The command's Server option sets the server's address when it is
not http://127.0.0.1:8750.
"""


def project_version() -> str:
    text = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    m = re.search(r'^version\s*=\s*"([^"]+)"', text, re.M)
    if not m:
        raise SystemExit("pyproject.toml has no version")
    return m.group(1)


def manifest_fields(text: str) -> dict:
    """The top-level ``key: value`` lines of a manifest (enough for the checks here)."""
    out = {}
    for line in text.splitlines():
        m = re.match(r"^([a-z_]+):\s*(.*)$", line)
        if m:
            out[m.group(1)] = m.group(2).strip()
    return out


def icon_png(size: int = 64) -> bytes:
    """The package icon: the two triangles of the Hops component's icon, as a PNG."""
    blue, orange, clear = (59, 125, 216, 255), (232, 163, 61, 255), (0, 0, 0, 0)
    s = size / 24.0  # the component icon is drawn on a 24 x 24 grid
    triangles = [(((2, 20), (8, 6), (14, 20)), blue), (((8, 6), (20, 6), (14, 20)), orange),
                 (((14, 20), (20, 6), (22, 20)), blue)]

    def inside(px, py, tri):
        (ax, ay), (bx, by), (cx, cy) = [(x * s, y * s) for x, y in tri]
        d1 = (px - bx) * (ay - by) - (ax - bx) * (py - by)
        d2 = (px - cx) * (by - cy) - (bx - cx) * (py - cy)
        d3 = (px - ax) * (cy - ay) - (cx - ax) * (py - ay)
        return not ((d1 < 0 or d2 < 0 or d3 < 0) and (d1 > 0 or d2 > 0 or d3 > 0))

    rows = []
    for y in range(size):
        row = bytearray([0])  # filter type 0
        for x in range(size):
            colour = clear
            for tri, c in triangles:
                if inside(x + 0.5, y + 0.5, tri):
                    colour = c
            row.extend(colour)
        rows.append(bytes(row))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", size, size, 8, 6, 0, 0, 0)  # 8-bit RGBA
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) +
            chunk(b"IDAT", zlib.compress(b"".join(rows), 9)) + chunk(b"IEND", b""))


def assemble(folder: Path) -> Path:
    """Fill the empty ``folder`` with the package's files; returns it."""
    if any(folder.iterdir()):
        raise SystemExit(f"{folder} is not empty; the package is built from a clean folder")
    version = project_version()
    manifest = (HERE / "manifest.yml").read_text(encoding="utf-8")
    fields = manifest_fields(manifest)
    if fields.get("version") != version:
        raise SystemExit(f"plugin/manifest.yml says version {fields.get('version')}, pyproject.toml "
                         f"{version}: make them agree")
    if fields.get("icon") != ICON:
        raise SystemExit(f"plugin/manifest.yml must name the icon {ICON}")
    for name in VERSIONED_SCRIPTS:
        found = script_version((HERE / name).read_text(encoding="utf-8"))
        if found != version:
            raise SystemExit(f"plugin/{name} says VERSION = {found!r}, pyproject.toml {version}: "
                             f"make them agree")
    for name in PACKAGE_FILES:
        shutil.copyfile(HERE / name, folder / name)  # the file alone: no __pycache__, no stat
    (folder / ICON).write_bytes(icon_png())
    (folder / "misc").mkdir()
    (folder / "misc" / "README.txt").write_text(README.format(version=version), encoding="utf-8")
    return folder


def script_version(text: str):
    """The ``VERSION = "..."`` of a plugin script, or None."""
    m = re.search(r'^VERSION\s*=\s*"([^"]+)"', text, re.M)
    return m.group(1) if m else None


def find_yak(explicit: str = None):
    if explicit:
        if not Path(explicit).is_file():
            raise SystemExit(f"no Yak tool at {explicit}")
        return explicit
    for candidate in (shutil.which("yak"), *YAK_PLACES):
        if candidate and Path(candidate).is_file():
            return candidate
    return None


def zip_package(folder: Path, target: Path) -> Path:
    """The folder as a .yak (a zip with manifest.yml at its top), entries sorted, fixed times."""
    tmp = target.with_name(target.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for path in sorted(p for p in folder.rglob("*") if p.is_file()):
            info = zipfile.ZipInfo(path.relative_to(folder).as_posix(), date_time=(2026, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            z.writestr(info, path.read_bytes())
    os.replace(tmp, target)
    return target


def build(out: Path, yak: str = None, use_yak: bool = True) -> Path:
    """Build the package into ``out``; returns the .yak path."""
    out.mkdir(parents=True, exist_ok=True)
    version = project_version()
    with tempfile.TemporaryDirectory(dir=out, prefix="package-") as tmp:
        folder = assemble(Path(tmp))
        tool = find_yak(yak) if use_yak else None
        target = out / package_name(version)
        if tool:
            subprocess.run([tool, "build", "--platform", "any"], cwd=folder, check=True)
            built = sorted(folder.glob("*.yak"))
            if len(built) != 1:
                raise SystemExit(f"yak build made {len(built)} packages in {folder}")
            if not built[0].name.startswith(f"equiclass-{version}-"):
                raise SystemExit(f"yak build made {built[0].name}, not a package of equiclass {version}")
            # a package of scripts only is tagged any-any by yak (it inspects .rhp/.gha files only):
            # the file gets the Rhino 8 tag it is for
            os.replace(built[0], target)
        else:
            zip_package(folder, target)
    return target


def package_name(version: str) -> str:
    """``equiclass-<version>-rh8-any.yak``: the name (and distribution tag) of every build."""
    return f"equiclass-{version}-{DISTRIBUTION}.yak"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "dist" / "rhino", help="folder for the .yak")
    ap.add_argument("--yak", default=None, help="path of Rhino's Yak tool (default: PATH, or Rhino "
                    "8's usual install places)")
    ap.add_argument("--no-yak", action="store_true", help="zip the package here even if Yak is found")
    args = ap.parse_args(argv)
    target = build(args.out, args.yak, use_yak=not args.no_yak)
    print(f"wrote {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
