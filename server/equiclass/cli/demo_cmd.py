"""``equiclass demo [--out DIR]``: discretize the bundled example membrane, write every output
next to a copy of it, print the summary.  Needs neither Rhino nor any other file."""
from __future__ import annotations

import shutil
import sys
from importlib import resources
from pathlib import Path

from ..files import write_text
from . import EXIT_NOT_CONVERGED, EXIT_OK, warm_kernels
from .discretize_cmd import Progress, summary_table, write_json_atomic

EXAMPLE = "membrane.obj"


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="discretize the bundled example membrane (no Rhino needed)",
                       description="Discretize the bundled four-point tensile membrane (1152 "
                                   "triangles, all different) at 0.05%% of its diagonal and write "
                                   "the results into DIR.")
    p.add_argument("--out", default="equiclass-demo", metavar="DIR",
                   help="folder for the example and its results (default ./equiclass-demo)")
    p.add_argument("--tolerance", type=float, default=0.05, help="percent of the diagonal")
    p.set_defaults(func=run)


def example_path() -> Path:
    return Path(str(resources.files("equiclass") / "data" / EXAMPLE))


def run(args) -> int:
    from .. import discretize
    from ..core.result import result_to_json
    from ..io.meshfile import read_mesh, write_mesh
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    src = out / EXAMPLE
    shutil.copyfile(example_path(), src)
    V, F, _ = read_mesh(src)
    print(f"equiclass demo: {src} ({len(F)} triangles, all different), tolerance "
          f"{args.tolerance}% of the diagonal")
    warm_kernels(nesting=True)     # it writes a .3dm file and a cut list
    prog = Progress(True)
    r = discretize(V, F, tolerance=args.tolerance, progress=prog)
    prog.done()
    written = []
    written.append(write_mesh(out / "membrane_panels.obj", r.vertices, r.faces, labels=r.labels,
                              inputs=[src]))
    p = out / "result.json"
    write_json_atomic(p, result_to_json(r), inputs=[src])
    written.append(p)
    try:
        from ..io.model3dm import write_result_3dm
        written.append(write_result_3dm(out / "membrane.3dm", r, name="membrane", units="m",
                                        inputs=[src]))
    except Exception as e:  # the .3dm is a bonus here; say why it is missing
        print(f"warning: membrane.3dm not written: {e}", file=sys.stderr)
    try:
        from ..fab import write_fabrication
        write_fabrication(r, out / "cutlist", sheet=(3.21, 6.0), kerf=0.003, margin=0.02,
                          spacing=0.005, units="m")
        written.append(out / "cutlist")
    except Exception as e:
        print(f"warning: cut list not written: {e}", file=sys.stderr)
    picture = None
    try:   # the batch report's picture: no extra needed
        from ..batch.report import panels_svg
        picture = write_text(out / "membrane.svg", panels_svg([("membrane", r)], size=720),
                             inputs=[src])
        written.append(picture)
    except Exception as e:  # noqa: BLE001 - the picture is a bonus here; say why it is missing
        print(f"warning: membrane.svg not written: {e}", file=sys.stderr)
    try:
        from .preview import draw_preview
        written.append(draw_preview(r, out / "preview.png", title="membrane"))
    except ImportError:
        print("note: preview.png (with the convergence plot) needs matplotlib: "
              "pip install 'equiclass[plot]'", file=sys.stderr)
    print(summary_table([("membrane", r)]))
    print("\nclasses (edge lengths in model units, quantity, mirrored):")
    for c in r.classes:
        a, b, cc = c.edge_lengths
        print(f"  C{c.id:02d}  {a:.4f} {b:.4f} {cc:.4f}   x{c.count:<5d} mirrored {c.mirrored}")
    print("\nwritten:")
    for w in written:
        print(f"  {w}")
    if picture is not None:
        print(f"\nopen {picture} in a browser to see the panels coloured by class")
    return EXIT_OK if r.converged else EXIT_NOT_CONVERGED
