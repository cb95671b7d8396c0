"""One DXF per sheet (ezdxf): layer CUT (one closed outline per part), TEXT (the part's label and its
orientation mark "A" at corner A), SHEET (the sheet border).  The drawing units are stated in the header
(``$INSUNITS``), coordinates are model units with the sheet's corner at the origin.

:func:`sheet_dxf_text` writes the file ezdxf writes for the sheet's document, without ezdxf's
object per entity: the sections around the entities come from the empty document ezdxf writes (kept in the
package, :data:`TEMPLATE`), the LWPOLYLINE and TEXT entities are written as text with the group codes ezdxf writes
(handles after the document's, ``$HANDSEED`` moved past them).  BubbleShell's 2861 parts took
16 s through ezdxf's entities (most of ``--cutlist``), 0.9 s as text (a loaded machine)."""
from __future__ import annotations

import gzip
import io
import re
import uuid
from datetime import datetime, timezone
from functools import lru_cache
from pathlib import Path

from .labels import text_spots
from .layout import Layout

# $INSUNITS codes (AutoCAD)
INSUNITS = {"unitless": 0, "in": 1, "ft": 2, "mi": 3, "mm": 4, "cm": 5, "m": 6, "km": 7, "um": 13,
            "dm": 14, "yd": 10}
METRIC = {"mm", "cm", "m", "km", "um", "dm"}

LAYERS = {"CUT": 1, "TEXT": 5, "SHEET": 8}   # name -> ACI colour


def units_code(units: str) -> int:
    try:
        return INSUNITS[units]
    except KeyError:
        raise ValueError(f"unknown units {units!r}; use one of {', '.join(sorted(INSUNITS))}") from None


#: the empty sheet document as ezdxf writes it (``ezdxf_template("mm")``, gzipped), kept in the package so
#: that a cut list needs no ezdxf import (half a second of CPU, taken from the solve when it was
#: loaded in the background); ``tests/test_fab_dxf_text.py`` checks it is what the installed ezdxf
#: writes, and says how to write it again
TEMPLATE = Path(__file__).resolve().parent.parent / "data" / "sheet_template.dxf.gz"

# the header values of one document (its units, dates and GUIDs): group code, then value
_HEADER = re.compile(r"(  9\n\$(INSUNITS|MEASUREMENT|TDCREATE|TDUPDATE|FINGERPRINTGUID|VERSIONGUID)"
                     r"\n *\d+\n)([^\n]*)")
_WRITTEN_AT = re.compile(r"( 1\n\d+\.\d+\.\d+ @ )([0-9T:.+-]+)")


def ezdxf_template(units: str) -> str:
    """The empty sheet document in ``units`` (layers CUT, TEXT, SHEET) written by ezdxf."""
    import ezdxf
    doc = ezdxf.new("R2010", setup=False)
    doc.header["$INSUNITS"] = units_code(units)
    doc.header["$MEASUREMENT"] = 1 if units in METRIC else 0
    doc.header["$LUNITS"] = 2
    for name, colour in LAYERS.items():
        doc.layers.add(name, color=colour)
    buf = io.StringIO()
    doc.write(buf)
    return buf.getvalue()


def _document_text(units: str) -> str:
    """The empty sheet document in ``units`` from :data:`TEMPLATE`, dated now with fresh GUIDs
    (what :func:`ezdxf_template` writes, without ezdxf)."""
    code = units_code(units)
    now = datetime.now(timezone.utc).astimezone()   # local time, as DXF dates are
    julian = now.toordinal() + 1721425 + (now.hour * 3600 + now.minute * 60 + now.second
                                          + now.microsecond * 1e-6) / 86400.0
    values = {"INSUNITS": str(code), "MEASUREMENT": "1" if units in METRIC else "0",
              "TDCREATE": repr(julian), "TDUPDATE": repr(julian)}
    text = gzip.decompress(TEMPLATE.read_bytes()).decode("ascii")
    text = _HEADER.sub(lambda m: m.group(1) + values.get(
        m.group(2), "{" + str(uuid.uuid4()).upper() + "}"), text)
    return _WRITTEN_AT.sub(lambda m: m.group(1) + now.astimezone(timezone.utc).isoformat(), text)


@lru_cache(maxsize=8)
def _empty_document(units: str) -> tuple:
    """(text before the entities, text after them, first free handle, model space owner handle,
    span of the $HANDSEED value) of the empty sheet document in ``units``."""
    text = _document_text(units)
    mark = "  0\nSECTION\n  2\nENTITIES\n"
    i = text.index(mark) + len(mark)
    seed = re.search(r"  9\n\$HANDSEED\n  5\n([0-9A-Fa-f]+)\n", text)
    owner = re.search(r"  0\nBLOCK_RECORD\n  5\n([0-9A-Fa-f]+)\n(?:.*\n){0,12}?  2\n\*Model_Space\n",
                      text).group(1)
    return text[:i], text[i:], int(seed.group(1), 16), owner, seed.span(1)


def _lwpolyline(handle: int, owner: str, layer: str, pts) -> str:
    return (f"  0\nLWPOLYLINE\n  5\n{handle:X}\n330\n{owner}\n100\nAcDbEntity\n  8\n{layer}\n"
            f"100\nAcDbPolyline\n 90\n{len(pts)}\n 70\n1\n"
            + "".join(f" 10\n{x!r}\n 20\n{y!r}\n" for x, y in pts))


def _text(handle: int, owner: str, text: str, height: float, x: float, y: float) -> str:
    """A TEXT entity aligned middle centre at (x, y) (what ``set_placement(MIDDLE_CENTER)`` writes)."""
    return (f"  0\nTEXT\n  5\n{handle:X}\n330\n{owner}\n100\nAcDbEntity\n  8\nTEXT\n"
            f"100\nAcDbText\n 10\n{x!r}\n 20\n{y!r}\n 30\n0.0\n 40\n{height!r}\n  1\n{text}\n"
            f" 72\n1\n 11\n{x!r}\n 21\n{y!r}\n 31\n0.0\n100\nAcDbText\n 73\n2\n")


def sheet_dxf_text(layout: Layout, index: int) -> str:
    """The DXF text of sheet ``index``."""
    head, tail, handle, owner, (a, b) = _empty_document(layout.units)
    s = layout.sheets[index]
    w, h = float(s.width), float(s.height)
    out = [_lwpolyline(handle, owner, "SHEET", [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)])]
    handle += 1
    parts = [layout.parts[i] for i in s.parts]
    spots = text_spots(parts)
    for p, (height, cx, cy, mark_height, mx, my) in zip(parts, spots):
        out.append(_lwpolyline(handle, owner, "CUT", [tuple(map(float, v)) for v in p.outline]))
        handle += 1
        if height > 0:
            out.append(_text(handle, owner, p.label, height, cx, cy))
            out.append(_text(handle + 1, owner, "A", mark_height, mx, my))
            handle += 2
    head = head[:a] + f"{handle:X}" + head[b:]
    return head + "".join(out) + tail
