"""The sheet DXF written as text (fab.dxf.sheet_dxf_text) is the drawing of the same sheet built
with ezdxf's entities (sheet_dxf below): the same entities, layers, points, texts, heights and
alignment, read back with ezdxf; handles unique and below $HANDSEED; ezdxf's audit finds nothing."""
import io
import re
import subprocess
import sys
from pathlib import Path

import ezdxf
import pytest
from ezdxf.enums import TextEntityAlignment

from equiclass.fab import dxf, nest
from equiclass.fab.dxf import sheet_dxf_text
from equiclass.fab.labels import text_layout
from fab_support import congruent_result

SIDES = [(3.0, 4.0, 5.0), (2.0, 2.5, 3.5), (1.0, 1.0, 1.2)]


def sheet_dxf(layout, index: int):
    """The ezdxf document of sheet ``index``, built with ezdxf's entities (the reference)."""
    doc = ezdxf.new("R2010", setup=False)
    doc.header["$INSUNITS"] = dxf.units_code(layout.units)
    doc.header["$MEASUREMENT"] = 1 if layout.units in dxf.METRIC else 0
    doc.header["$LUNITS"] = 2
    for name, colour in dxf.LAYERS.items():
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


VOLATILE = re.compile(r"(\$(?:TDCREATE|TDUPDATE|FINGERPRINTGUID|VERSIONGUID)\n *\d+\n)[^\n]*"
                      r"|(\d+\.\d+\.\d+ @ )[0-9T:.+-]+")


def _stable(text):
    """The text without its dates and GUIDs, and its CLASS records sorted (ezdxf writes them in
    the order its entity types were first used in the process)."""
    text = VOLATILE.sub(lambda m: (m.group(1) or m.group(2)) + "*", text)
    head, rest = text.split("  2\nCLASSES\n", 1)
    classes, tail = rest.split("  0\nENDSEC\n", 1)
    records = sorted("  0\nCLASS\n" + c for c in classes.split("  0\nCLASS\n") if c)
    return head + "  2\nCLASSES\n" + "".join(records) + "  0\nENDSEC\n" + tail


@pytest.mark.parametrize("units", sorted(dxf.INSUNITS))
def test_the_kept_template_is_what_ezdxf_writes(units):
    """The package's empty sheet document, in every units, is the one the installed ezdxf writes
    but for its dates and GUIDs (fresh in each run); when ezdxf changes what it writes, write the
    template again: ``dxf.TEMPLATE.write_bytes(gzip.compress(dxf.ezdxf_template("mm").encode(), 9, mtime=0))``."""
    ours = dxf._document_text(units)
    assert _stable(ours) == _stable(dxf.ezdxf_template(units)), "write the template again"
    assert ours != dxf._document_text(units)   # new GUIDs per document
    doc = ezdxf.read(io.StringIO(ours))
    assert doc.header["$INSUNITS"] == dxf.units_code(units)
    theirs = ezdxf.read(io.StringIO(dxf.ezdxf_template(units)))
    assert abs(doc.header["$TDCREATE"] - theirs.header["$TDCREATE"]) < 1.0 / 24   # dated now


def test_a_cut_list_sheet_is_written_without_ezdxf(tmp_path):
    """sheet_dxf_text does not import ezdxf (the CLI's cut list then never loads it)."""
    code = ("import sys\n"
            "sys.path.insert(0, %r)\n"
            "from fab_support import congruent_result\n"
            "from equiclass.fab import nest\n"
            "from equiclass.fab.dxf import sheet_dxf_text\n"
            "lay = nest(congruent_result([(3.0, 4.0, 5.0)], [4], seed=1), sheet=(20.0, 20.0), units='mm')\n"
            "text = sheet_dxf_text(lay, 0)\n"
            "assert 'LWPOLYLINE' in text\n"
            "print('ezdxf' in sys.modules)\n") % str(Path(__file__).parent)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
