"""One DXF per sheet (ezdxf): layer CUT (one closed outline per part), TEXT (the part's label and its
orientation mark "A" at corner A), SHEET (the sheet border).  The drawing units are stated in the header
(``$INSUNITS``), coordinates are model units with the sheet's corner at the origin."""
from __future__ import annotations

import io

from .labels import text_layout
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


def sheet_dxf(layout: Layout, index: int):
    """The ezdxf document of sheet ``index``."""
    import ezdxf                                  # heavy: loaded when a sheet is drawn, not with fab
    from ezdxf.enums import TextEntityAlignment

    doc = ezdxf.new("R2010", setup=False)
    doc.header["$INSUNITS"] = units_code(layout.units)
    doc.header["$MEASUREMENT"] = 1 if layout.units in METRIC else 0
    doc.header["$LUNITS"] = 2
    for name, colour in LAYERS.items():
        doc.layers.add(name, color=colour)
    msp = doc.modelspace()
    s = layout.sheets[index]
    msp.add_lwpolyline([(0, 0), (s.width, 0), (s.width, s.height), (0, s.height)], close=True,
                       dxfattribs={"layer": "SHEET"})
    for i in s.parts:
        p = layout.parts[i]
        msp.add_lwpolyline([tuple(map(float, v)) for v in p.outline], close=True,
                           dxfattribs={"layer": "CUT"})
        t = text_layout(p.outline, p.label)
        if t["height"] > 0:
            msp.add_text(p.label, height=t["height"], dxfattribs={"layer": "TEXT"}).set_placement(
                tuple(map(float, t["center"])), align=TextEntityAlignment.MIDDLE_CENTER)
            msp.add_text("A", height=t["mark_height"], dxfattribs={"layer": "TEXT"}).set_placement(
                tuple(map(float, t["mark"])), align=TextEntityAlignment.MIDDLE_CENTER)
    return doc


def sheet_dxf_text(layout: Layout, index: int) -> str:
    buf = io.StringIO()
    sheet_dxf(layout, index).write(buf)
    return buf.getvalue()
