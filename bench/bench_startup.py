"""Start-up benchmark: prints a table (not a timed test).

    python bench/bench_startup.py                          # this checkout
    python bench/bench_startup.py --compare OTHER_PYTHON   # an older checkout beside it
    python bench/bench_startup.py --first-run              # also the first run on a fresh machine

Every row is a whole process started from scratch, as a user starts it: ``import equiclass``,
``equiclass --help``, and ``equiclass discretize`` of the bundled membrane (1152 faces, --json)
with the compiled kernels in the disk cache.  ``--first-run`` adds the kernels compiled into an
empty cache (``NUMBA_CACHE_DIR`` pointed at a new folder, so the checkout's own cache is left
alone): ``kernels.warm_up()`` alone, and ``equiclass demo`` end to end, the README's first
command.

``--compare`` runs each row with another interpreter too, e.g. the venv of a ``git worktree`` of
an older commit with that commit installed; the two run in turn (A B A B ...), and the ratio is
taken pair by pair, so it holds when the machine's speed drifts.  Columns: median wall and CPU
seconds (user + sys of the process and its children) over the runs, min and max wall, and the
median of the pairwise wall ratios this/other.
"""
from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _script(python: str) -> list:
    """The ``equiclass`` console script beside ``python``, as pip installs it (else -m)."""
    p = Path(python)
    for name in ("equiclass", "equiclass.exe"):
        if (p.parent / name).is_file():
            return [str(p.parent / name)]
    return [python, "-m", "equiclass"]


def _example(python: str) -> str:
    code = "from equiclass.cli.demo_cmd import example_path; print(example_path())"
    return subprocess.run([python, "-c", code], capture_output=True, text=True,
                          check=True).stdout.strip()


def rows(python: str, work: Path, first_run: bool) -> list:
    """(name, argv, env extra, fresh cache) of the rows, for one interpreter."""
    out = [("import equiclass", [python, "-c", "import equiclass"], False),
           ("equiclass --help", _script(python) + ["--help"], False),
           ("discretize membrane --json (kernels cached)",
            _script(python) + ["discretize", _example(python), "--json",
                               str(work / "membrane.json")], False)]
    if first_run:
        out += [("kernels.warm_up(), empty cache",
                 [python, "-c", "from equiclass.core import kernels; kernels.warm_up()"], True),
                ("equiclass demo, empty cache",
                 _script(python) + ["demo", "--out", str(work / "demo")], True)]
    return out


def run_once(argv: list, fresh_cache: bool, work: Path) -> tuple:
    """(wall s, cpu s) of one process."""
    env = dict(os.environ)
    cache = None
    if fresh_cache:
        cache = Path(tempfile.mkdtemp(prefix="numba-cache-", dir=work))
        env["NUMBA_CACHE_DIR"] = str(cache)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                       text=True, timeout=1800, cwd=work)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if cache is not None:
        shutil.rmtree(cache, ignore_errors=True)
    if p.returncode not in (0, 3):
        raise SystemExit(f"{' '.join(argv)} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--compare", metavar="PYTHON", help="another checkout's interpreter")
    ap.add_argument("--runs", type=int, default=5, help="runs of each row (default 5; 1 for "
                                                        "the first-run rows)")
    ap.add_argument("--first-run", action="store_true",
                    help="also compile the kernels into an empty cache (tens of seconds a run)")
    args = ap.parse_args()
    pythons = [sys.executable] + ([args.compare] if args.compare else [])
    with tempfile.TemporaryDirectory(prefix="bench-startup-") as tmp:
        work = Path(tmp)
        table = [rows(py, work, args.first_run) for py in pythons]
        print(f"{'case':<46} {'wall s':>8} {'cpu s':>7} {'min':>7} {'max':>7}"
              + (f" {'other wall':>10} {'other cpu':>9} {'ratio':>7}" if args.compare else ""))
        for i, (name, _, fresh) in enumerate(table[0]):
            n = 1 if fresh else args.runs
            runs = [[] for _ in pythons]
            if not fresh:   # one run of each not counted: the file cache, the kernels' cache
                for t in table:
                    run_once(t[i][1], fresh, work)
            for _ in range(n):
                for k, t in enumerate(table):
                    runs[k].append(run_once(t[i][1], fresh, work))
            wall = [w for w, _ in runs[0]]
            line = (f"{name:<46} {statistics.median(wall):8.3f} "
                    f"{statistics.median(c for _, c in runs[0]):7.3f} {min(wall):7.3f} "
                    f"{max(wall):7.3f}")
            if args.compare:
                ratio = statistics.median(a[0] / b[0] for a, b in zip(runs[0], runs[1]))
                line += (f" {statistics.median(w for w, _ in runs[1]):10.3f} "
                         f"{statistics.median(c for _, c in runs[1]):9.3f} {ratio:7.3f}")
            print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
