"""``write_fabrication``: cut list, nesting report and sheet drawings of a result, written to a folder.

Everything is computed in memory first (so a bad sheet size or a panel that does not fit leaves the
folder untouched), then each file is written to a temporary name and renamed into place; sheet drawings
left over from an earlier run with more sheets are removed.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Dict, Optional

from ..files import write_text
from .cutlist import cutlist_csv, cutlist_json, labels_of
from .dxf import sheet_dxf_text, units_code
from .layout import DEFAULT_SHEET, Layout
from .nesting import nest
from .svg import sheet_svg


def json_text(obj, depth: int = 3) -> str:
    """JSON text indented one space a level, as ``json.dumps(obj, indent=1)``, down to ``depth``
    levels; what lies deeper is written on one line (``{"label": "C00-001", "face": 12, ...}``) by
    json's C encoder, which an indented dump does not use: nesting.json of 2861 parts took 0.6 s
    indented all the way down."""
    compact = json.JSONEncoder(separators=(", ", ": ")).encode

    def write(o, level: int, out: list) -> None:
        if level >= depth or not isinstance(o, (dict, list)) or not o:
            out.append(compact(o))
            return
        pad = "\n" + " " * (level + 1)
        last = level + 1 >= depth               # the children are written on one line each
        if isinstance(o, dict):
            out.append("{")
            if last:
                out.append(",".join(pad + compact(str(k)) + ": " + compact(v) for k, v in o.items()))
            else:
                for i, (k, v) in enumerate(o.items()):
                    out.append(("," if i else "") + pad + compact(str(k)) + ": ")
                    write(v, level + 1, out)
            out.append("\n" + " " * level + "}")
        else:
            out.append("[")
            if last:
                out.append(",".join(pad + compact(v) for v in o))
            else:
                for i, v in enumerate(o):
                    out.append(("," if i else "") + pad)
                    write(v, level + 1, out)
            out.append("\n" + " " * level + "]")
    out: list = []
    write(obj, 0, out)
    return "".join(out) + "\n"


def _atomic_write(path: Path, text: str) -> None:
    """Into a folder made on demand, by the io layer's one atomic text writer."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, text)


def fabrication_files(result, sheet=DEFAULT_SHEET, kerf: float = 0.0, margin: float = 0.0,
                      spacing: float = 0.0, units: str = "mm", one_sided: bool = True,
                      layout: Optional[Layout] = None, method: str = "best"):
    """(files: {relative path: text}, layout, report) without touching the disk, for either face model
    (strip nesting for triangles, box nesting for polygon panels: :func:`~equiclass.fab.nesting.nest`)."""
    units_code(units)   # unknown units -> ValueError before any work
    labels = labels_of(result)
    cl = cutlist_json(result, units, labels)
    if layout is None:
        layout = nest(result, sheet=sheet, kerf=kerf, margin=margin, spacing=spacing, units=units,
                      one_sided=one_sided, labels=labels, method=method)
    files: Dict[str, str] = {
        "cutlist.csv": cutlist_csv(cl["classes"], units, result.is_polygonal),
        "cutlist.json": json_text(cl, depth=2),
    }
    for s in layout.sheets:
        files[f"sheets/{s.name}.dxf"] = sheet_dxf_text(layout, s.index)
        files[f"sheets/{s.name}.svg"] = sheet_svg(layout, s.index)
    nesting = layout.to_json()
    files["nesting.json"] = json_text(nesting, depth=4)
    report = {k: v for k, v in nesting.items() if k != "layout"}
    report["files"] = sorted(files)
    report["warnings"] = list(cl["warnings"])
    return files, layout, report


def write_fabrication(result, outdir, sheet=DEFAULT_SHEET, kerf: float = 0.0, margin: float = 0.0,
                      spacing: float = 0.0, units: str = "mm", one_sided: bool = True,
                      layout: Optional[Layout] = None, method: str = "best") -> dict:
    """Write ``cutlist.csv``, ``cutlist.json``, ``sheets/sheet_NNN.dxf`` and ``.svg`` and ``nesting.json``
    into ``outdir`` and return the report (sheets used, yield overall / per class / per sheet, files).

    ``sheet`` is ``(width, height)`` or ``"WIDTHxHEIGHT"``; ``kerf``, ``margin`` and ``spacing`` are in
    model units; ``units`` names them in the DXF header and the cut list.  Raises
    :class:`~equiclass.fab.nesting.NestingError` (a ValueError) for a bad sheet or a panel that does
    not fit.  Pass ``layout`` (from :func:`~equiclass.fab.nesting.nest` with the same settings) to
    reuse a nesting already computed, e.g. for :func:`~equiclass.fab.nesting.nesting_polylines`.
    """
    files, layout, report = fabrication_files(result, sheet=sheet, kerf=kerf, margin=margin,
                                              spacing=spacing, units=units, one_sided=one_sided,
                                              layout=layout, method=method)
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    for rel, text in files.items():
        if rel != "nesting.json":
            _atomic_write(out / rel, text)
    sheets_dir = out / "sheets"
    if sheets_dir.is_dir():
        keep = {Path(rel).name for rel in files if rel.startswith("sheets/")}
        for f in sheets_dir.iterdir():
            if f.suffix in (".dxf", ".svg") and f.name.startswith("sheet_") and f.name not in keep:
                f.unlink()
    _atomic_write(out / "nesting.json", files["nesting.json"])   # last: the run is complete
    report["outdir"] = str(out)
    return report
