"""``equiclass nest RESULT.json -o DIR``: cut list, panel labels, strip nesting and DXF/SVG sheets from a
saved result (the JSON written by ``equiclass discretize --json``)."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import EXIT_BAD_INPUT, EXIT_OK, warm_nesting


def _sheet(value: str):
    from equiclass.fab.nesting import NestingError, parse_sheet
    try:
        return parse_sheet(value)
    except NestingError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_fabrication_arguments(p: argparse.ArgumentParser) -> None:
    """The sheet options, shared with ``discretize --cutlist``."""
    p.add_argument("--sheet", type=_sheet, default=(3210.0, 6000.0), metavar="WxH",
                   help="sheet size in model units (default 3210x6000)")
    p.add_argument("--kerf", type=float, default=0.0, metavar="K",
                   help="width of a cut: parts sharing a cut are at least K apart (default 0)")
    p.add_argument("--margin", type=float, default=0.0, metavar="M",
                   help="clear border along the sheet edges (default 0)")
    p.add_argument("--spacing", type=float, default=0.0, metavar="S",
                   help="clear gap between strips, at least the kerf (default 0)")
    p.add_argument("--units", default="mm",
                   help="units of the model, written into the DXF header and cut list (default mm)")
    p.add_argument("--method", choices=("best", "shelves", "rectpack"), default="best",
                   help="how strips are stacked on sheets (default: best of both)")
    p.add_argument("--two-sided", action="store_true",
                   help="cut mirrored panels from the same outline (turned over when installed) "
                        "instead of as mirror-image parts")


def fabrication_options(args) -> dict:
    """Keyword arguments for ``equiclass.fab.write_fabrication`` from :func:`add_fabrication_arguments`."""
    return {"sheet": args.sheet, "kerf": args.kerf, "margin": args.margin, "spacing": args.spacing,
            "units": args.units, "one_sided": not args.two_sided, "method": args.method}


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "nest", help="cut list and sheet nesting (DXF, SVG) from a saved result JSON",
        description="Write cutlist.csv, cutlist.json, sheets/sheet_NNN.dxf and .svg and nesting.json "
                    "for a result JSON written by `equiclass discretize --json`. Lengths in model units.")
    p.add_argument("result", metavar="RESULT.json", help="result JSON (`-` reads standard input)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="folder to write into")
    add_fabrication_arguments(p)
    p.add_argument("--object", metavar="NAME",
                   help="for a batch JSON with several mesh objects: nest only this one (default: each "
                        "into its own sub-folder of DIR)")
    p.add_argument("--quiet", "-q", action="store_true", help="print nothing on success")
    p.set_defaults(func=run)
    return p


def summary_lines(report: dict):
    u = report["units"]
    yield f"{report['parts']} panels in {report['strips']} strips on {report['sheets']} sheet(s) of " \
          f"{report['sheet'][0]:g} x {report['sheet'][1]:g} {u}: yield {100 * report['yield']:.1f}% " \
          f"(strips {100 * report['strip_yield']:.1f}%)"
    for c in report["classes"]:
        yield f"  C{c['id']:02d}: {c['quantity']} panels ({c['mirrored']} mirrored), {c['strips']} strips, " \
              f"yield {100 * c['sheet_yield']:.1f}% (strips {100 * c['yield']:.1f}%)"
    for w in report.get("warnings", []):
        yield f"warning: {w}"


def run(args) -> int:
    from equiclass.fab import write_fabrication
    from equiclass.fab.dxf import INSUNITS

    if args.units not in INSUNITS:
        print(f"equiclass nest: unknown units {args.units!r}; use one of {', '.join(sorted(INSUNITS))}",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        if args.result == "-":
            data = json.load(sys.stdin)
        else:
            with open(args.result, encoding="utf-8") as f:
                data = json.load(f)
        results = results_from_json(data, args.object)
    except OSError as e:
        print(f"equiclass nest: cannot read {args.result}: {e.strerror or e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ValueError as e:          # json.JSONDecodeError is a ValueError
        print(f"equiclass nest: {args.result}: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    opts = fabrication_options(args)
    reports = []
    warm_nesting(args.quiet)
    try:
        # compute every layout before writing anything, so a panel too big for the sheet in one object
        # leaves all folders untouched
        from equiclass.fab import nest
        for name, result in results:
            layout = nest(result, sheet=opts["sheet"], kerf=opts["kerf"], margin=opts["margin"],
                          spacing=opts["spacing"], units=opts["units"], one_sided=opts["one_sided"],
                          method=opts["method"])
            reports.append((name, result, layout))
        used = set()
        for k, (name, result, layout) in enumerate(reports):
            out = Path(args.output)
            if name is not None:
                sub = _safe_name(name, k)
                while sub.lower() in used:
                    sub += "_"
                used.add(sub.lower())
                out = out / sub
            reports[k] = (name, write_fabrication(result, out, layout=layout, **opts), out)
    except ValueError as e:          # NestingError: bad sheet, kerf, margin, a panel too big
        prefix = ""
        if len(results) > 1 and len(reports) < len(results):
            prefix = f"object {results[len(reports)][0]!r}: "
        print(f"equiclass nest: {prefix}{e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as e:
        print(f"equiclass nest: cannot write {args.output}: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not args.quiet:
        for name, report, out in reports:
            if name is not None:
                print(f"{name}:")
            for line in summary_lines(report):
                print(line)
            print(f"wrote {len(report['files'])} files to {out}")
    return EXIT_OK


def _safe_name(name: str, k: int) -> str:
    s = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in str(name)).strip("._")
    return s or f"object{k + 1:02d}"


def results_from_json(data, object_name=None):
    """[(name or None, Result)] from a result JSON, a job JSON (``{"result": ...}``) or a batch JSON
    (``{"objects": [{"name": ..., "result": ...}, ...]}``, one result per mesh object)."""
    from equiclass.core.result import result_from_json
    if not isinstance(data, dict):
        raise ValueError("not an equiclass result JSON: expected an object")
    if "classes" in data:
        return [(None, result_from_json(data))]
    if isinstance(data.get("result"), dict):
        return [(None, result_from_json(data["result"]))]
    objs = data.get("objects")
    if isinstance(objs, list) and objs:
        pairs = []
        for k, o in enumerate(objs):
            if not isinstance(o, dict) or not isinstance(o.get("result"), dict):
                raise ValueError(f"not an equiclass batch JSON: objects[{k}] has no result")
            pairs.append((str(o.get("name") or f"object{k + 1:02d}"), o["result"]))
        if object_name is not None:
            pairs = [p for p in pairs if p[0] == object_name]
            if not pairs:
                raise ValueError(f"no object named {object_name!r} (objects: "
                                 f"{', '.join(str(o.get('name')) for o in objs)})")
        if len(pairs) == 1:
            return [(None, result_from_json(pairs[0][1]))]
        return [(n, result_from_json(r)) for n, r in pairs]
    raise ValueError("not an equiclass result JSON: no classes, result or objects")
