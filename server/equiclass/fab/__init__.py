"""Fabrication output: cut list, panel labels, nesting on sheets, DXF and SVG sheets, for triangle
panels (strip nesting) and planar polygon panels (box nesting) alike.

    >>> from equiclass.fab import write_fabrication
    >>> report = write_fabrication(result, "out", sheet=(3210, 6000), kerf=3, margin=20, spacing=5)
    >>> report["sheets"], report["yield"]

The modules form a tree, each importing only those below it: ``layout`` (what a nesting gives, the
options, the face-model test), ``labels``, ``shelves`` (the compiled packer), ``polygons`` (polygon
labels, cut list rows and box nesting), ``nesting`` (strip nesting and the one ``nest``), ``cutlist``,
``dxf``, ``svg`` and ``output`` (the files of either face model).
"""
from .cutlist import cut_list, cutlist_csv, cutlist_json, labels_of
from .labels import PanelLabel, panel_labels
from .layout import DEFAULT_SHEET, Layout, NestingError, parse_sheet
from .nesting import StripPattern, best_strip, nest, nesting_labels, nesting_polyline_runs, nesting_polylines
from .output import fabrication_files, write_fabrication

__all__ = ["write_fabrication", "fabrication_files", "nest", "Layout", "NestingError", "parse_sheet",
           "nesting_polylines", "nesting_polyline_runs", "nesting_labels", "panel_labels", "labels_of",
           "PanelLabel", "cut_list", "cutlist_csv", "cutlist_json", "StripPattern", "best_strip", "DEFAULT_SHEET"]
