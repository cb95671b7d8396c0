"""The ``equiclass`` command line: ``discretize | batch | serve | nest | demo``.

Each subcommand lives in its own module with ``add_parser(subparsers)`` and ``run(args) -> int``;
they are imported only when used, so ``equiclass --help`` stays fast.  ``--help`` loads every
subcommand module, so what only a run needs (the engine, rhino3dm, subprocess, ctypes, signal)
is imported in the function that runs it.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import threading
import time

from equiclass import __version__

# exit codes shared by every subcommand
EXIT_OK = 0
EXIT_NOT_CONVERGED = 3   # tolerance not reached; results still written
EXIT_BAD_INPUT = 2       # bad mesh, bad option, unreadable file
EXIT_FAILED = 4          # some files of a batch failed
EXIT_INTERNAL = 1

SUBCOMMANDS = {
    "discretize": "equiclass.cli.discretize_cmd",
    "demo": "equiclass.cli.demo_cmd",
    "batch": "equiclass.cli.batch_cmd",
    "serve": "equiclass.cli.serve_cmd",
    "nest": "equiclass.cli.nest_cmd",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="equiclass",
        description="Make every triangle of a mesh congruent to one of a few panel types.")
    parser.add_argument("--version", action="version", version=f"equiclass {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, modname in SUBCOMMANDS.items():
        try:
            mod = importlib.import_module(modname)
        except ImportError as e:  # a subcommand whose module is missing must not break the others
            if getattr(e, "name", "") != modname:
                raise
            continue
        mod.add_parser(sub)
    return parser


class KernelNote:
    """What the CLI says while the engine's kernels compile (the first run on a machine): a line
    before, the seconds ticking on a terminal, and how long it took.  ``notify`` of
    :func:`equiclass.core.kernels.warm_up`."""

    def __init__(self, stream=None):
        self.stream = sys.stderr if stream is None else stream
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._stop = None

    def __call__(self, message: str) -> None:
        if self._stop is None:           # the first message: compiling starts
            self._stop = threading.Event()
            self.stream.write(f"equiclass: {message}\n")
            self.stream.flush()
            if self.tty:
                t0 = time.monotonic()

                def tick():
                    while not self._stop.wait(1.0):
                        self.stream.write(f"\r  compiling... {time.monotonic() - t0:.0f} s")
                        self.stream.flush()
                threading.Thread(target=tick, daemon=True).start()
            return
        self._stop.set()
        self.stream.write(("\r" if self.tty else "") + f"equiclass: {message}        \n")
        self.stream.flush()


def warm_kernels(quiet: bool = False, nesting: bool = False) -> None:
    """Load the engine's compiled kernels (and with ``nesting`` the nesting's packer), or compile
    them saying so (the first run on a machine takes tens of seconds: the user sees why).  Any
    other compile of the run (one this warm-up does not cover) is said in one line, or nothing
    is said with ``quiet``."""
    from ..core import kernels  # numba: imported when a command solves, not for --help
    quiet_compiles(quiet)
    kernels.warm_up(None if quiet else KernelNote())
    if nesting:
        warm_nesting(quiet)


def quiet_compiles(quiet: bool) -> None:
    """What is said of a compile no warm-up announces: the CLI's one line, or nothing."""
    from ..core import kernels
    kernels.compile_notice = (lambda message: None) if quiet else compile_line


def warm_nesting(quiet: bool = False) -> None:
    """Load the nesting's compiled packer, or compile it saying so (``equiclass nest``, a batch's
    parent before its workers start, and :func:`warm_kernels` for a run that nests)."""
    from ..fab import shelves
    quiet_compiles(quiet)
    shelves.warm_up(None if quiet else KernelNote())


def compile_line(message: str) -> None:
    """The CLI's line for a compile (``kernels.compile_notice``, the nesting's packer loading
    in the background)."""
    sys.stderr.write(f"equiclass: {message}\n")
    sys.stderr.flush()


def prefetch(*work) -> None:
    """Run ``work`` (callables, or module names to import) in a background thread while the mesh is
    read and solved: what the writers need (rhino3dm for a .3dm file, the nesting's packer) loads
    on the second core, as the engine's kernels do not hold the interpreter.  Failures are left for the writer to meet and report."""

    def run():
        for w in work:
            try:
                importlib.import_module(w) if isinstance(w, str) else w()
            except Exception:  # noqa: BLE001 - the writer itself says what is wrong
                pass
    threading.Thread(target=run, name="equiclass-prefetch", daemon=True).start()


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
