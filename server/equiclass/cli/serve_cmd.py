"""``equiclass serve``: the local compute server for Grasshopper (Hops) and scripts."""
from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
from typing import Optional

import equiclass

from .. import __version__
from ..app import DEFAULT_HOST, DEFAULT_PORT, DEFAULT_THREADS
from ..app.config import DEFAULTS, MiB
from . import EXIT_BAD_INPUT, EXIT_OK


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "serve", help="run the local compute server that Grasshopper's Hops component calls",
        description="Run the local compute server. Paste the printed component URL into a Hops "
                    "component (or open the printed Grasshopper definition); scripts can use "
                    "compute_rhino3d or the REST API (/api/v1/openapi.json).")
    p.add_argument("--host", default=DEFAULT_HOST,
                   help=f"address to bind (default {DEFAULT_HOST}: this computer only)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT,
                   help=f"port (default {DEFAULT_PORT}; 0 picks a free one)")
    p.add_argument("--threads", type=int, default=DEFAULT_THREADS,
                   help=f"worker threads (default {DEFAULT_THREADS}; Hops sends up to 4 solves at once)")
    p.add_argument("--hops-budget", type=float, default=DEFAULTS["EQUICLASS_HOPS_TIME_BUDGET"],
                   metavar="SECONDS",
                   help="a Hops solve returns its best result after this long (default "
                        f"{DEFAULTS['EQUICLASS_HOPS_TIME_BUDGET']:g}; Hops gives up at 100 s)")
    p.add_argument("--max-faces", type=int, default=DEFAULTS["EQUICLASS_MAX_FACES"],
                   help=f"largest mesh accepted, in triangles (default {DEFAULTS['EQUICLASS_MAX_FACES']})")
    p.add_argument("--max-request-mb", type=float, default=DEFAULTS["MAX_CONTENT_LENGTH"] / MiB,
                   help=f"largest request accepted, in MiB (default {DEFAULTS['MAX_CONTENT_LENGTH'] // MiB})")
    p.add_argument("--quads", choices=("refuse", "split"), default=DEFAULTS["EQUICLASS_QUADS"],
                   help="meshes with quads: refuse them (default) or split them into triangles")
    p.add_argument("--job-workers", type=int, default=DEFAULTS["EQUICLASS_JOB_WORKERS"],
                   help=f"background jobs run at once (default {DEFAULTS['EQUICLASS_JOB_WORKERS']})")
    p.add_argument("--workers", type=int, default=0, metavar="N",
                   help="solver processes, solves that run at the same time (default 0: one per "
                        f"core, here {os.cpu_count()})")
    p.add_argument("--queue", type=int, default=None, metavar="N",
                   help="solves that may wait for a free solver (default: 4 per solver); past it "
                        "requests get a 503 with Retry-After")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the solves elsewhere: 'inline' (in the request threads), 'local:N' "
                        "or tcp://HOST:PORT (a Dask cluster; pip install \"equiclass[dask]\")")
    p.add_argument("--api-key-file", default=None, metavar="FILE",
                   help="require this key (the file's first line) in the RhinoComputeKey header "
                        "of every request but /health; also EQUICLASS_API_KEY")
    p.add_argument("--insecure", action="store_true",
                   help="allow listening on a non-loopback address without an API key")
    p.add_argument("--allow-origin", action="append", default=[], metavar="ORIGIN",
                   help="let web pages from ORIGIN (e.g. http://localhost:3000) call the server "
                        "(repeatable; by default any request with an Origin header is refused)")
    p.add_argument("--allow-host", action="append", default=[], metavar="NAME",
                   help="accept requests addressed to this host name too (repeatable; on "
                        "loopback only 127.0.0.1, localhost and ::1 are accepted, against DNS "
                        "rebinding; '*' accepts any)")
    p.set_defaults(func=run)


LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")


def is_loopback(host: str) -> bool:
    """Whether binding ``host`` keeps the server on this computer."""
    import ipaddress
    h = host.strip().strip("[]").lower()
    if h == "localhost":
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def limit_malloc_arenas(n: int = 2) -> bool:
    """On glibc, keep at most ``n`` malloc arenas (unless MALLOC_ARENA_MAX is set): glibc gives
    each busy thread its own arena, and a server with 16 request threads otherwise keeps ~100 MB
    more resident after a burst of large requests.  False where it does not apply."""
    import ctypes
    import ctypes.util
    if not sys.platform.startswith("linux") or os.environ.get("MALLOC_ARENA_MAX"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return bool(libc.mallopt(-8, int(n)))  # M_ARENA_MAX
    except (OSError, AttributeError):
        return False


def read_api_key(path: Optional[str]) -> Optional[str]:
    """The key from --api-key-file (its first line) or EQUICLASS_API_KEY, or None.
    ValueError with a sentence when the file cannot be read or the key is empty."""
    if path:
        try:
            with open(path, encoding="utf-8") as f:
                key = f.readline().strip()
        except OSError as e:
            raise ValueError(f"cannot read the API key file {path}: {e.strerror or e}") from None
        if not key:
            raise ValueError(f"the API key file {path} is empty (the key is its first line)")
        return key
    key = os.environ.get("EQUICLASS_API_KEY", "").strip()
    return key or None


def definition_path() -> str:
    """The Grasshopper definition that calls this server, as installed or in a source checkout."""
    pkg = os.path.dirname(os.path.abspath(equiclass.__file__))
    candidates = [os.path.join(pkg, "data", "equiclass_discretize.ghx"),
                  os.path.join(os.path.dirname(os.path.dirname(pkg)), "gh_definitions",
                               "equiclass_discretize.ghx")]
    for c in candidates:
        if os.path.isfile(c):
            return c
    return candidates[-1]


def banner(host: str, port: int, threads: int, budget: float, solvers: str = "",
           api_key: bool = False) -> str:
    # the address to paste: 127.0.0.1, not "localhost", which Windows may resolve to ::1 first
    # (the server listens on IPv4 loopback) and Hops resolves again on every solve
    shown = "127.0.0.1" if host.strip().lower() in ("0.0.0.0", "", "localhost") else host
    if ":" in shown and not shown.startswith("["):
        shown = f"[{shown}]"
    base = f"http://{shown}:{port}"
    ghx = definition_path()
    lines = [
        f"equiclass {__version__} compute server on {base}/ ({threads} threads"
        + (f", {solvers}" if solvers else "") + ")",
        "",
        f"  Hops component URL (paste into a Hops component):  {base}/discretize",
        f"  planar panels as closed polylines:                 {base}/discretize_polylines",
        f"  Grasshopper definition:  {ghx}" + ("" if os.path.isfile(ghx) else "  (not found)"),
        "    (beside it: _list for many meshes, _polylines for planar panels)",
        f"  REST API:                {base}/api/v1/openapi.json",
        f"  compute_rhino3d:         compute_rhino3d.Util.url = \"{base}/\"",
        "",
        f"A Hops solve returns its best result after {budget:g} s (Hops gives up at 100 s);",
        "use the jobs API for longer runs. Press Ctrl+C to stop.",
    ]
    if api_key:
        lines.append("An API key is required (RhinoComputeKey header: Hops' API key setting, "
                     "compute_rhino3d.Util.apiKey).")
    if host not in ("127.0.0.1", "localhost", "::1"):
        lines.append(f"warning: listening on {host}: other computers can reach this server"
                     + ("" if api_key else " and no API key is required (--insecure)"))
    return "\n".join(lines)


#: what the background compile runs: every polygon kernel compiled into numba's disk cache, at the
#: lowest priority (it takes the cores only while no solve does)
_COMPILE_POLYGONS = ("import os\n"
                     "if hasattr(os, 'nice'):\n"
                     "    os.nice(19)\n"
                     "from equiclass.core import polykernels\n"
                     "polykernels.warm_up()\n")


def compile_polygon_kernels():
    """When numba's disk cache lacks the polygon kernels (a machine's first server after
    install), compile them in a process of their own at the lowest priority and return it
    (else None).  The solver processes load the triangle kernels before they are ready, but the
    polygon kernels take 20-40 s to compile, which the first polygon solve would otherwise
    spend; with the cache filled it loads them in a third of a second.  EQUICLASS_COMPILE_AHEAD=0
    turns it off."""
    import subprocess

    from ..core import backend
    if not backend.COMPILED or os.environ.get("EQUICLASS_COMPILE_AHEAD", "1").strip() == "0":
        return None
    from ..core import polykernels
    if polykernels.on_disk():
        return None
    flags = getattr(subprocess, "IDLE_PRIORITY_CLASS", 0)      # Windows; POSIX: os.nice
    try:
        return subprocess.Popen([sys.executable, "-c", _COMPILE_POLYGONS], stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                creationflags=flags)
    except OSError:   # the first polygon solve compiles them, as without this
        return None


def run(args: argparse.Namespace) -> int:
    if not (0 <= args.port < 65536):
        print(f"error: --port must be 0..65535 (0: any free port), got {args.port}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.threads < 1:
        print(f"error: --threads must be >= 1, got {args.threads}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.workers < 0:
        print(f"error: --workers must be >= 0 (0: one per core), got {args.workers}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        api_key = read_api_key(args.api_key_file)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    loopback = is_loopback(args.host)
    if not loopback and api_key is None and not args.insecure:
        print(f"error: listening on {args.host} lets other computers run solves: give an API key "
              "(--api-key-file FILE or EQUICLASS_API_KEY), or say --insecure", file=sys.stderr)
        return EXIT_BAD_INPUT
    hosts = list(args.allow_host)
    if loopback:
        hosts = list(LOOPBACK_NAMES) + [args.host.strip("[]")] + hosts
    elif not hosts:
        hosts = ["*"]  # reached by many names; the API key guards it
    try:
        import waitress

        from ..app.factory import create_app
        max_bytes = int(args.max_request_mb * MiB)
        app = create_app({"EQUICLASS_HOPS_TIME_BUDGET": args.hops_budget,
                          "EQUICLASS_MAX_FACES": args.max_faces,
                          "MAX_CONTENT_LENGTH": max_bytes,
                          "EQUICLASS_QUADS": args.quads,
                          "EQUICLASS_JOB_WORKERS": args.job_workers,
                          "EQUICLASS_WORKERS": args.workers,
                          "EQUICLASS_QUEUE_SIZE": args.queue,
                          "EQUICLASS_SCHEDULER": args.scheduler,
                          "EQUICLASS_API_KEY": api_key,
                          "EQUICLASS_ALLOWED_ORIGINS": tuple(args.allow_origin),
                          "EQUICLASS_ALLOWED_HOSTS": tuple(hosts)})
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    limit_malloc_arenas()
    state = app.extensions["equiclass"]
    try:
        # waitress buffers bodies up to its own limit before Flask sees them; keep it above
        # Flask's, so that an oversized request gets Flask's JSON 413 rather than a text page
        server = waitress.create_server(app, host=args.host, port=args.port, threads=args.threads,
                                        max_request_body_size=2 * max_bytes + MiB,
                                        ident="equiclass")
    except OSError as e:
        state.shutdown(wait=False)
        print(f"error: cannot listen on {args.host}:{args.port}: {e.strerror or e}"
              f"{' (try --port ' + str(args.port + 1) + ')' if 'in use' in str(e) else ''}",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    port = getattr(server, "effective_port", args.port)
    ex = state.executor
    ex.start()  # the solver processes start now, not at the first solve
    solvers = f"{ex.workers} solver {'process' if ex.workers == 1 else 'processes'}" \
        if ex.name == "process" else f"solves: {ex.name}"
    print(banner(args.host, port, args.threads, args.hops_budget, solvers, api_key is not None),
          flush=True)
    compiling = compile_polygon_kernels() if ex.name == "process" else None
    if compiling is not None:
        threading.Thread(target=compiling.wait, name="equiclass-compile-wait", daemon=True).start()
        print("Compiling the polygon kernels in the background (once after install, about half "
              "a minute at low priority); polygon solves before it ends compile them too.",
              flush=True)
    import signal

    def _terminate(signum, frame):  # a service manager's stop: the same clean exit as Ctrl+C
        raise KeyboardInterrupt
    try:
        signal.signal(signal.SIGTERM, _terminate)
    except (ValueError, OSError, AttributeError):  # not the main thread, or no SIGTERM here
        pass
    try:
        server.run()
    except KeyboardInterrupt:
        print("stopped", file=sys.stderr)
    finally:
        state.shutdown(wait=False)
        server.close()
        if compiling is not None and compiling.poll() is None:
            compiling.kill()
            compiling.wait()
    return EXIT_OK
