"""``equiclass batch INPUTS... -o OUTDIR``: convert many .3dm / mesh files unattended."""
from __future__ import annotations

import argparse
import sys
import threading

from ..core.options import OptionsError
from . import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_NOT_CONVERGED, EXIT_OK, KernelNote, warm_nesting

HELP = "discretize many .3dm / .obj / .ply / .off / .stl files in parallel"


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "batch", help=HELP, description=HELP + ". Inputs are files, glob patterns (quote them) or "
        "folders (searched recursively). Inputs are never modified; outputs that already exist are "
        "skipped unless --force, so re-running an interrupted batch resumes it. A summary table is "
        "printed and written to OUTDIR/summary.csv and OUTDIR/summary.json; OUTDIR/report.html "
        "shows each file's panels coloured by class. With --scheduler the files run on a Dask "
        "cluster. Exit status: 0 all "
        "files done, 3 some did not reach the tolerance (results written), 4 some failed, 2 bad "
        "arguments.")
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="file, glob pattern or folder")
    p.add_argument("-o", "--output", "--outdir", dest="outdir", required=True, metavar="OUTDIR",
                   help="folder for the results (created; must not be an input folder)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes (default: number of cores)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the files on a Dask cluster: tcp://HOST:PORT (a running scheduler) "
                        "or local:N (N local worker processes); needs pip install "
                        "\"equiclass[dask]\" (see docs/cluster.md)")
    p.add_argument("--force", action="store_true", help="redo files whose output exists")
    p.add_argument("--time-limit", type=float, default=None, metavar="S",
                   help="seconds per file (default 600); the best result so far is written")
    p.add_argument("--tolerance", type=float, default=None, metavar="PCT",
                   help="max panel gap in %% of the bounding-box diagonal (default 0.05)")
    p.add_argument("--tolerance-abs", type=float, default=None, metavar="L",
                   help="max panel gap in model units (replaces --tolerance)")
    p.add_argument("--classes", type=int, default=None, metavar="N",
                   help="initial number of classes")
    p.add_argument("--max-classes", type=int, default=None, metavar="N",
                   help="never use more classes than this")
    p.add_argument("--oriented", action="store_true",
                   help="one-sided panels: never match a triangle to its mirror image")
    p.add_argument("--max-deviation", type=float, default=None, metavar="PCT",
                   help="max distance from the original surface, %% of the diagonal")
    p.add_argument("--max-deviation-abs", type=float, default=None, metavar="L",
                   help="max distance from the original surface, model units")
    p.add_argument("--layer", default=None, help=".3dm inputs: only meshes on this layer")
    p.add_argument("--name", default=None, help=".3dm inputs: only meshes with this name")
    p.add_argument("--refuse-quads", action="store_true",
                   help="fail on quad faces instead of splitting them along the shorter diagonal")
    p.add_argument("--format", dest="fmt", default="3dm",
                   choices=["3dm", "obj", "ply", "off", "stl", "same"],
                   help="output format for mesh (non-.3dm) inputs (default 3dm; .3dm inputs "
                        "always give .3dm)")
    p.add_argument("--json", action="store_true",
                   help="also write <name>.result.json (the result JSON) per file")
    p.add_argument("--quiet", "-q", action="store_true",
                   help="no progress bar and no table (summary files are still written)")
    p.set_defaults(func=run)
    return p


def _options(args) -> dict:
    opts = {}
    for key in ("tolerance", "tolerance_abs", "classes", "max_classes", "time_limit",
                "max_deviation", "max_deviation_abs"):
        v = getattr(args, key, None)
        if v is not None:
            opts[key] = v
    if args.oriented:
        opts["oriented"] = True
    return opts


def _stop_on_sigterm():
    """Treat SIGTERM like Ctrl-C: stop the workers and keep the finished outputs and summary
    (an interrupted batch resumes on the next run)."""
    import signal
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "SIGTERM"):
        return None

    def handler(signum, frame):
        raise KeyboardInterrupt
    try:
        return signal.signal(signal.SIGTERM, handler)
    except (ValueError, OSError):
        return None


def _restore(previous) -> None:
    if previous is not None:
        import signal
        signal.signal(signal.SIGTERM, previous)


def run(args) -> int:
    from ..batch import STATUS_FAILED, STATUS_NOT_CONVERGED, BatchError, format_table, run_batch
    if args.workers is not None and args.workers < 1:
        print("equiclass batch: --workers must be >= 1", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.workers is not None and args.scheduler is not None:
        print("equiclass batch: --workers and --scheduler exclude each other (with local:N the "
              "cluster has N workers)", file=sys.stderr)
        return EXIT_BAD_INPUT
    previous = _stop_on_sigterm()
    try:
        if args.scheduler is None:   # local workers: compiled once here, loaded once by each
            from ..core import kernels
            kernels.ensure_compiled(None if args.quiet else KernelNote())
            warm_nesting(args.quiet)     # the .3dm files' sheets: the packer compiled here too
        rows = run_batch(args.inputs, args.outdir, _options(args), workers=args.workers,
                         force=args.force, fmt=args.fmt, write_json=args.json, layer=args.layer,
                         name=args.name, quads="refuse" if args.refuse_quads else "split",
                         progress=False if args.quiet else None, scheduler=args.scheduler)
    except (BatchError, OptionsError) as e:
        print(f"equiclass batch: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as e:
        print(f"equiclass batch: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:
        _restore(previous)
    if not args.quiet:
        print(format_table(rows))
        print(f"\nsummary written to {args.outdir}/summary.csv and summary.json; pictures in "
              f"{args.outdir}/report.html")
    failed = [r for r in rows if r.get("status") == STATUS_FAILED]
    if failed:
        if args.quiet:
            for r in failed:
                print(f"failed: {r['file']}: {r.get('reason', '')}", file=sys.stderr)
        return EXIT_FAILED
    if any(r.get("status") == STATUS_NOT_CONVERGED for r in rows):
        return EXIT_NOT_CONVERGED
    return EXIT_OK
