"""The sheet DXF written as text (fab.dxf.sheet_dxf_text) is the drawing ezdxf's document of the
same sheet (fab.dxf.sheet_dxf) holds: the same entities, layers, points, texts, heights and
alignment, read back with ezdxf; handles unique and below $HANDSEED; ezdxf's audit finds nothing."""
import io

import ezdxf
import pytest

from equiclass.fab import nest
from equiclass.fab.dxf import sheet_dxf, sheet_dxf_text
from fab_support import congruent_result

SIDES = [(3.0, 4.0, 5.0), (2.0, 2.5, 3.5), (1.0, 1.0, 1.2)]


def _r(x):
    return float(f"{x:.12g}")   # the label spots are computed for all parts at once: ulps apart


def entities(doc):
    out = []
    for e in doc.modelspace():
        d = {"type": e.dxftype(), "layer": e.dxf.layer}
        if e.dxftype() == "LWPOLYLINE":
            d.update(closed=e.closed, points=[tuple(p[:2]) for p in e.get_points()])
        else:
            d.update(text=e.dxf.text, height=_r(e.dxf.height),
                     insert=tuple(map(_r, tuple(e.dxf.insert)[:2])),
                     align=tuple(map(_r, tuple(e.dxf.align_point)[:2])), halign=e.dxf.halign,
                     valign=e.dxf.valign)
        out.append(d)
    return out


@pytest.mark.parametrize("units, sheet", [("mm", (7.0, 6.0)), ("m", (0.007, 0.006))])
def test_text_is_the_ezdxf_document(units, sheet):
    scale = 1.0 if units == "mm" else 1e-3
    res = congruent_result([tuple(scale * v for v in s) for s in SIDES], [9, 5, 7], seed=3)
    layout = nest(res, sheet=sheet, units=units)
    assert layout.n_sheets >= 2
    for k in range(layout.n_sheets):
        ours = ezdxf.read(io.StringIO(sheet_dxf_text(layout, k)))
        theirs = ezdxf.read(io.StringIO(_written(sheet_dxf(layout, k))))
        assert entities(ours) == entities(theirs)
        assert ours.header["$INSUNITS"] == theirs.header["$INSUNITS"]
        assert {lay.dxf.name: lay.dxf.color for lay in ours.layers} == \
            {lay.dxf.name: lay.dxf.color for lay in theirs.layers}
        handles = [int(e.dxf.handle, 16) for e in ours.modelspace()]
        assert len(set(handles)) == len(handles)
        assert max(handles) < int(ours.header["$HANDSEED"], 16)
        assert not ours.audit().has_errors


def _written(doc):
    buf = io.StringIO()
    doc.write(buf)
    return buf.getvalue()
