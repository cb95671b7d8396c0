"""Sheet layouts of a result laid flat beside the model: the ``.3dm`` writer's ``<name>::nesting`` layer
and the Hops component's Sheets output.

The nesting itself is :func:`equiclass.fab.nest`; this module picks sensible defaults for a model in
any units (the default sheet, 3210 x 6000 mm, converted to the model's units), turns a panel that does
not fit into a warning instead of an error, and moves the sheets to where they go in the model.

    >>> layout, warnings = nest_for_model(result, None, "Meters")      # default sheet: 3.21 x 6 m
    >>> polylines, dots = placed_sheets(layout, x0=12.5, y0=0.0)        # closed (k, 3) arrays, (text, point)
"""
from __future__ import annotations

import math
from typing import Any, List, Mapping, Optional, Tuple

import numpy as np

from ..fab import DEFAULT_SHEET, NestingError, nest, nesting_labels, nesting_polyline_runs, parse_sheet
from ..fab.nesting import _check_length
from ..fab.polygons import nest_polygons

__all__ = ["MM_PER_UNIT", "mm_per_unit", "dxf_units", "default_sheet", "nest_options",
           "nest_for_model", "placed_sheets", "placed_sheet_runs", "sheet_gap", "NESTING_KEYS", "DEFAULT_MAX_PANELS"]

#: millimetres per model unit, keyed by Rhino's unit names and the usual abbreviations (lower case)
MM_PER_UNIT = {
    "none": 1.0, "": 1.0, "unitless": 1.0,
    "angstroms": 1e-7, "nanometers": 1e-6, "nm": 1e-6, "microns": 1e-3, "um": 1e-3,
    "millimeters": 1.0, "mm": 1.0, "centimeters": 10.0, "cm": 10.0, "decimeters": 100.0, "dm": 100.0,
    "meters": 1000.0, "m": 1000.0, "dekameters": 1e4, "hectometers": 1e5, "kilometers": 1e6, "km": 1e6,
    "microinches": 25.4e-6, "uin": 25.4e-6, "mils": 0.0254, "mil": 0.0254, "inches": 25.4, "in": 25.4,
    "feet": 304.8, "ft": 304.8, "yards": 914.4, "yd": 914.4, "miles": 1609344.0, "mi": 1609344.0,
    "printerpoints": 25.4 / 72, "printerpicas": 25.4 / 6,
}

#: Rhino unit name -> the units name the DXF sheets and the cut list use
_DXF_UNITS = {"millimeters": "mm", "mm": "mm", "centimeters": "cm", "cm": "cm", "meters": "m", "m": "m",
              "kilometers": "km", "km": "km", "microns": "um", "um": "um", "decimeters": "dm", "dm": "dm",
              "inches": "in", "in": "in", "feet": "ft", "ft": "ft", "yards": "yd", "yd": "yd",
              "miles": "mi", "mi": "mi"}

#: the keys a ``nesting`` mapping may have: the options of :func:`equiclass.fab.nest`, and
#: ``max_panels`` (nest only results with at most this many panels; None: no limit)
NESTING_KEYS = ("sheet", "kerf", "margin", "spacing", "one_sided", "method", "units", "max_panels")

#: results with more panels than this get no nesting layer in a .3dm file unless ``max_panels`` says
#: otherwise.  Not for the nesting's time (50k panels nest in about 0.2 s) but for the file's size:
#: every part is a curve and a text dot in the model, and at 50k panels the layer adds 58 MB to a
#: file of 49 MB (and 2-3 s of writing, with the parts written as records: ``io.records``);
#: ``equiclass nest`` writes those sheets as DXF and SVG.  The Hops Sheets output nests every result
#: (its own ``max_panels``).
DEFAULT_MAX_PANELS = 20000


def _key(units: Any) -> str:
    if units is None:
        return "none"
    name = getattr(units, "name", None)          # a rhino3dm.UnitSystem
    s = str(name if isinstance(name, str) else units).strip().lower()
    return s.rsplit(".", 1)[-1]


def mm_per_unit(units: Any) -> Optional[float]:
    """Millimetres in one model unit (``"Meters"``, ``"m"``, a ``rhino3dm.UnitSystem``, ...); unitless
    models count as millimetres; None for units that are not known."""
    return MM_PER_UNIT.get(_key(units))


def dxf_units(units: Any) -> str:
    """The units name for the cut list and DXF header (``"mm"``, ``"m"``, ... or ``"unitless"``)."""
    return _DXF_UNITS.get(_key(units), "unitless")


def default_sheet(units: Any) -> Tuple[float, float]:
    """The default sheet (3210 x 6000 mm, a jumbo glass sheet) in model units."""
    s = mm_per_unit(units) or 1.0
    return (float(f"{DEFAULT_SHEET[0] / s:.12g}"), float(f"{DEFAULT_SHEET[1] / s:.12g}"))


def nest_options(nesting: Optional[Mapping[str, Any]], units: Any = None) -> dict:
    """The keyword arguments of :func:`equiclass.fab.nest` for ``nesting`` (None: all defaults), checked.

    Missing ``sheet``: the default sheet in the model's units; missing ``units``: the model's.  Raises
    ``equiclass.fab.NestingError`` (a ValueError) for unknown keys or bad values, before any work."""
    given = dict(nesting or {})
    unknown = sorted(set(given) - set(NESTING_KEYS))
    if unknown:
        raise NestingError(f"unknown nesting option(s) {', '.join(map(repr, unknown))}; use "
                           f"{', '.join(NESTING_KEYS)}")
    opts = {"sheet": parse_sheet(given["sheet"]) if given.get("sheet") is not None else default_sheet(units),
            "units": str(given["units"]) if given.get("units") is not None else dxf_units(units)}
    for k in ("kerf", "margin", "spacing"):
        opts[k] = _check_length(k, given.get(k, 0.0) if given.get(k) is not None else 0.0)
    opts["one_sided"] = bool(given.get("one_sided", True))
    method = given.get("method", "best") or "best"
    if method not in ("best", "shelves", "rectpack"):
        raise NestingError(f"unknown nesting method {method!r}: use best, shelves or rectpack")
    opts["method"] = method
    if given.get("max_panels") is not None:
        mp = given["max_panels"]
        if isinstance(mp, bool) or not isinstance(mp, (int, float)) or mp != int(mp) or mp < 0:
            raise NestingError(f"max_panels must be a whole number >= 0 or None, got {mp!r}")
    w, h = opts["sheet"]
    if w - 2 * opts["margin"] <= 0 or h - 2 * opts["margin"] <= 0:
        raise NestingError(f"margin {opts['margin']:g} leaves no usable area on a {w:g} x {h:g} sheet")
    return opts


def nest_for_model(result, nesting: Optional[Mapping[str, Any]] = None, units: Any = None,
                   max_panels: Optional[int] = DEFAULT_MAX_PANELS) -> Tuple[Optional[Any], List[str]]:
    """(Layout or None, warnings): the result nested with :func:`nest_options`.

    A panel larger than the sheet (or any other reason the panels cannot be nested) gives None and a
    warning saying why, never an error; so do more than ``max_panels`` panels (``nesting``'s own
    ``max_panels``, when it has one, wins; None: no limit).  Bad options raise."""
    opts = nest_options(nesting, units)
    if nesting and "max_panels" in nesting:
        max_panels = nesting["max_panels"]
    m = len(result.faces) if result.is_polygonal \
        else len(np.asarray(result.faces).reshape(-1, 3))
    if m == 0 or not len(result.classes):
        return None, []
    if max_panels is not None and m > max_panels:
        return None, [f"no sheet layout: {m} panels are more than the {int(max_panels)} nested here; "
                      "use 'equiclass nest' on the saved result"]
    try:
        if result.is_polygonal:   # planar polygon panels
            layout = nest_polygons(result, **opts)
        else:
            layout = nest(result, **opts)
    except NestingError as e:
        w, h = opts["sheet"]
        return None, [f"no sheet layout on {w:g} x {h:g} {opts['units']} sheets: {e}"]
    return layout, []


def sheet_gap(layout) -> float:
    """The gap between sheets laid side by side (a tenth of the sheet width)."""
    return 0.1 * float(layout.sheet[0])


def placed_sheet_runs(layout, x0: float, y0: float = 0.0, gap: Optional[float] = None,
                      parts: bool = True) -> List[np.ndarray]:
    """The polylines of :func:`placed_sheets` as runs of one size ((n_i, k_i, 3) arrays in order:
    :func:`equiclass.fab.nesting_polyline_runs`), moved as :func:`placed_sheets` moves them."""
    g = sheet_gap(layout) if gap is None else float(gap)
    if not (math.isfinite(x0) and math.isfinite(y0)):
        raise ValueError("the sheets' position must be finite")
    shift = np.array([float(x0), float(y0), 0.0])
    return [run + shift for run in nesting_polyline_runs(layout, gap=g, parts=parts)]


def placed_sheets(layout, x0: float, y0: float = 0.0, gap: Optional[float] = None,
                  parts: bool = True, labels: bool = True
                  ) -> Tuple[List[np.ndarray], List[Tuple[str, np.ndarray]]]:
    """The sheet borders and parts of ``layout`` (closed (k, 3) arrays, as
    :func:`equiclass.fab.nesting_polylines`) and their labels ((text, (3,) point) pairs, as
    :func:`equiclass.fab.nesting_labels`; none without ``labels``), moved so that the first
    sheet's lower-left corner is at (x0, y0, 0).  Sheet names sit just below their sheets."""
    g = sheet_gap(layout) if gap is None else float(gap)
    polys = [p for run in placed_sheet_runs(layout, x0, y0, g, parts) for p in run]
    if not labels:
        return polys, []
    shift = np.array([float(x0), float(y0), 0.0])
    labels = [(t, np.asarray(p, float) + shift) for t, p in nesting_labels(layout, gap=g)]
    if not parts:
        names = {s.name for s in layout.sheets}
        labels = [(t, p) for t, p in labels if t in names]
    return polys, labels
