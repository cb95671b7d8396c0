"""``equiclass discretize INPUT [-o OUTPUT] [--tolerance PCT] ... [--json RESULT.json]``

The option flags are generated from the one options schema (core/options.py), so the command line
speaks the same names, defaults and ranges as Python, REST and Hops.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Optional

from ..core.options import OPTION_SPECS
from ..files import same_file, write_text
from . import EXIT_BAD_INPUT, EXIT_NOT_CONVERGED, EXIT_OK, compile_line, prefetch, quiet_compiles, warm_kernels
from .nest_cmd import add_fabrication_arguments, fabrication_options

MESH_INPUTS = (".obj", ".ply", ".off", ".stl")


def add_option_flags(p: argparse.ArgumentParser) -> None:
    """One flag per option of the schema (``--max-classes`` for ``max_classes``...)."""
    g = p.add_argument_group("discretization options (defaults as in the Python API)")
    for s in OPTION_SPECS:
        flag = "--" + s.name.replace("_", "-")
        text = s.help.replace("%", "%%")   # argparse formats help with %: "60%" is text
        helptext = text + ("" if s.default in (None, ()) else f" (default {s.default})")
        if s.type == "bool":
            if s.default:
                g.add_argument("--no-" + s.name.replace("_", "-"), dest=s.name, action="store_false",
                               default=None, help="do not " + text)
            else:
                g.add_argument(flag, dest=s.name, action="store_true", default=None, help=text)
        elif s.type == "fixed":
            g.add_argument(flag, dest=s.name, nargs="+", default=None, metavar="V",
                           help=text + ": vertex indices (0 5 17) or points x,y,z")
        else:
            g.add_argument(flag, dest=s.name, type=str, default=None,
                           metavar="N" if s.type == "int" else "X",
                           help=helptext if s.name != "tolerance" else
                           "max panel gap in percent of the bounding-box diagonal (default 0.05)")


def options_from_args(args) -> dict:
    """The options the user gave (None = not given); values are checked by parse_options."""
    out = {}
    for s in OPTION_SPECS:
        v = getattr(args, s.name, None)
        if v is None:
            continue
        if s.type == "fixed":
            items = []
            for tok in v:
                if "," in tok:
                    try:
                        items.append([float(c) for c in tok.split(",")])
                    except ValueError:
                        items.append(tok)
                else:
                    try:
                        items.append(int(tok))
                    except ValueError:
                        items.append(tok)
            v = items
        out[s.name] = v
    return out


def add_parser(sub) -> None:
    p = sub.add_parser(
        "discretize", help="discretize a mesh file (.obj, .ply, .off, .stl, .3dm)",
        description="Move the vertices of a triangle mesh so every triangle is congruent to one of "
                    "a few canonical triangles.  Exit code 0: converged; 3: tolerance not reached "
                    "(results still written); 2: bad input.")
    p.add_argument("input", help="input mesh: .obj, .ply, .off, .stl or .3dm")
    p.add_argument("-o", "--output", help="output mesh (.obj, .ply, .off, .stl or .3dm); may be "
                                          "omitted when --json is given")
    p.add_argument("--json", dest="json_out", metavar="RESULT.json",
                   help="write the result JSON (vertices, faces, labels, classes, panels, stats)")
    p.add_argument("--preview", metavar="PNG", help="draw the faces coloured by class and the "
                                                    "convergence plot (needs matplotlib)")
    p.add_argument("--cutlist", metavar="DIR", help="write the cut list, labels and nested sheets "
                                                    "(DXF, SVG) into DIR")
    p.add_argument("--layer", help=".3dm input: only meshes on this layer")
    p.add_argument("--name", help=".3dm input: only meshes with this object name")
    p.add_argument("--refuse-quads", action="store_true",
                   help="refuse quad faces instead of splitting them along the shorter diagonal")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no summary")
    add_option_flags(p)
    add_fabrication_arguments(p.add_argument_group("cut list and nesting (with --cutlist)"))
    p.set_defaults(func=run)


class Progress:
    """A one-line progress bar on a terminal; silent otherwise."""

    def __init__(self, enabled: bool, stream=None):
        stream = sys.stderr if stream is None else stream  # the current stderr, not import time's
        self.enabled = enabled and hasattr(stream, "isatty") and stream.isatty()
        self.stream = stream
        self.last = 0.0
        self.prefix = ""

    def __call__(self, info: dict) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self.last < 0.1:
            return
        self.last = now
        tol = info.get("tolerance") or 0.0
        gap = info.get("max_gap", 0.0)
        frac = min(1.0, tol / gap) if gap > 0 else 1.0
        bar = "#" * int(frac * 20)
        self.stream.write(f"\r{self.prefix}[{bar:<20}] iter {info.get('iteration', 0):4d}  "
                          f"classes {info.get('classes', 0):3d}  max gap {gap:.4g} "
                          f"(tol {tol:.4g})   ")
        self.stream.flush()

    def done(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


def summary_table(rows: list) -> str:
    """rows: list of (name, Result) -> a text table."""
    head = ["mesh", "faces", "classes", "custom", "max gap %", "mean gap %", "max dev %",
            "normal chg", "iters", "seconds", "converged"]
    lines = []
    for name, r in rows:
        s = r.stats
        lines.append([name, str(s["faces"]), str(s["classes"]), str(s["custom_panels"]),
                      f"{s['max_gap_percent']:.4f}", f"{s['mean_gap_percent']:.4f}",
                      f"{s['max_deviation_percent']:.4f}", f"{s['max_normal_change_deg']:.2f}",
                      str(s["iterations"]), f"{s['seconds']:.1f}", "yes" if s["converged"] else "NO"])
    if any(r.stats.get("flips") is not None for _, r in rows):   # option flips
        head.insert(3, "flips")
        for line, (_, r) in zip(lines, rows):
            line.insert(3, str(r.stats.get("flips", "-")))
    w = [max(len(h), *(len(l[i]) for l in lines)) for i, h in enumerate(head)]
    fmt = "  ".join("{:>%d}" % x for x in w)
    out = [fmt.format(*head), fmt.format(*("-" * x for x in w))]
    out += [fmt.format(*l) for l in lines]
    return "\n".join(out)


def write_json_atomic(path: Path, data, inputs=()) -> None:
    write_text(path, json.dumps(data), inputs=inputs)


def run(args) -> int:
    from .. import MeshError, OptionsError, parse_options
    from ..core.result import result_to_json
    inp = Path(args.input)
    if not args.output and not args.json_out:
        print("error: give -o OUTPUT or --json RESULT.json (or both)", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        opts = parse_options(options_from_args(args))
    except OptionsError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not inp.is_file():
        print(f"error: {inp} does not exist or is not a file", file=sys.stderr)
        return EXIT_BAD_INPUT
    outputs = [Path(p) for p in (args.output, args.json_out, args.preview) if p]
    for o in outputs:
        if o.exists() and o.resolve() == inp.resolve():
            print(f"error: refusing to write over the input file {inp}", file=sys.stderr)
            return EXIT_BAD_INPUT
    problem = _check_outputs(args, inp)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return EXIT_BAD_INPUT
    quads = "refuse" if args.refuse_quads else "split"
    progress = Progress(not args.quiet)
    nests = bool(args.cutlist) or (args.output and Path(args.output).suffix.lower() == ".3dm") \
        or inp.suffix.lower() == ".3dm"
    quiet_compiles(args.quiet)
    _prefetch_writers(args, bool(nests))
    warm_kernels(args.quiet)
    suffix = inp.suffix.lower()
    try:
        if suffix == ".3dm":
            rows = _run_3dm(args, inp, opts, quads, progress)
        elif suffix in MESH_INPUTS:
            rows = _run_mesh(args, inp, opts, quads, progress)
        else:
            print(f"error: unknown input format {suffix or '(none)'}; use .obj, .ply, .off, .stl "
                  "or .3dm", file=sys.stderr)
            return EXIT_BAD_INPUT
    except (MeshError, OptionsError, ValueError, OSError) as e:
        progress.done()
        print(f"error: {inp.name}: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    progress.done()
    try:
        if args.json_out:
            data = result_to_json(rows[0][1]) if len(rows) == 1 else \
                {"objects": [{"name": n, "result": result_to_json(r)} for n, r in rows]}
            write_json_atomic(Path(args.json_out), data, inputs=[inp])
        if args.preview:
            try:
                from .preview import draw_preview
                draw_preview(rows[0][1], Path(args.preview), title=rows[0][0])
            except ImportError:
                print("warning: --preview needs matplotlib (pip install 'equiclass[plot]')",
                      file=sys.stderr)
        if args.cutlist:
            from ..fab import write_fabrication
            for n, r in rows:
                d = Path(args.cutlist) if len(rows) == 1 else Path(args.cutlist) / n
                write_fabrication(r, d, **fabrication_options(args))
    except (OSError, ValueError) as e:
        print(f"error: writing the results failed: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not args.quiet:
        for n, r in rows:
            for w in r.warnings:
                print(f"warning: {n}: {w}", file=sys.stderr)
        print(summary_table(rows))
    return EXIT_OK if all(r.converged for _, r in rows) else EXIT_NOT_CONVERGED


def _prefetch_writers(args, nests: bool) -> None:
    """What the writers will load, loaded meanwhile (:func:`equiclass.cli.prefetch`): the
    nesting's packer (compiled there on a machine's first run, said in a line), rhino3dm (the DXF
    sheets need no library: fab.dxf writes them from its kept template)."""
    work = []
    if nests:
        def packer():
            from ..fab import shelves
            shelves.warm_up(None if args.quiet else compile_line)
        work.append(packer)
    if args.output and Path(args.output).suffix.lower() == ".3dm":
        work.append("rhino3dm")
    if work:
        prefetch(*work)


def _check_outputs(args, inp: Path) -> Optional[str]:
    """Refuse bad output paths before any work is done."""
    for flag, p, allowed in (("-o", args.output, MESH_INPUTS + (".3dm",)),
                             ("--json", args.json_out, (".json",)),
                             ("--preview", args.preview, (".png",))):
        if not p:
            continue
        p = Path(p)
        if same_file(p, inp):
            return f"refusing to write over the input file {inp}"
        if p.suffix.lower() not in allowed and flag != "--json":
            return f"{flag} {p.name}: unknown output format; use one of {', '.join(allowed)}"
        parent = p.parent if str(p.parent) else Path(".")
        if not parent.is_dir():
            return f"{flag} {p}: the folder {parent} does not exist"
        if p.is_dir():
            return f"{flag} {p}: is a folder"
    if args.output and inp.suffix.lower() == ".3dm" and Path(args.output).suffix.lower() != ".3dm":
        return f".3dm input needs a .3dm output, got {Path(args.output).name}"
    return None


def _nesting(args):
    """The .3dm's nesting layer: the sheets of the cut list with --cutlist, else the default sheet in
    the model's units."""
    if not getattr(args, "cutlist", None):
        return None
    return fabrication_options(args)


def _run_mesh(args, inp: Path, opts, quads: str, progress) -> list:
    from .. import discretize
    from ..io.meshfile import read_mesh, write_mesh
    V, F, info = read_mesh(inp)
    progress.prefix = inp.stem + " "
    result = discretize(V, F, options=opts, progress=progress, quads=quads)
    if args.output:
        out = Path(args.output)
        if out.suffix.lower() == ".3dm":
            from ..io.model3dm import write_result_3dm
            write_result_3dm(out, result, name=inp.stem, inputs=[inp], nesting=_nesting(args))
        else:
            write_mesh(out, result.vertices, result.faces, labels=result.labels, inputs=[inp],
                       header=[f"equiclass: {result.stats['classes']} classes, max gap "
                               f"{result.stats['max_gap']:.6g}"])
    return [(inp.stem, result)]


def _run_3dm(args, inp: Path, opts, quads: str, progress) -> list:
    from ..io.model3dm import process_3dm
    out = Path(args.output) if args.output else None
    if out is None:
        # --json only: the model is processed and the .3dm is not kept
        with tempfile.TemporaryDirectory() as td:
            return process_3dm(inp, Path(td) / "out.3dm", opts, layer=args.layer, name=args.name,
                               progress=progress, quads=quads, nesting=False, labels=False)
    if out.suffix.lower() != ".3dm":
        raise ValueError(f".3dm input needs a .3dm output, got {out.name}")
    return process_3dm(inp, out, opts, layer=args.layer, name=args.name, progress=progress,
                       quads=quads, nesting=_nesting(args))
