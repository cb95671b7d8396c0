"""A long fuzz of a live server on loopback: 100,000 mutated Hops, compute_rhino3d and REST bodies.

    python bench/bench_fuzz.py [--cases 100000] [--seed 0] [--workers 2]

Starts the server (the app on waitress at a free 127.0.0.1 port, solves capped at 1 s) in its own
process, sends the cases one after another (the mutations of ``tests/fuzz_bodies.py``: values
replaced by nulls, strings, huge or non-finite numbers, deep nestings, keys removed or added,
strings cut, 10% with damaged bytes), and prints

* the answers by target and status, and every answer that was not JSON or had a status >= 500
  (with the request that caused it, the first of each kind);
* a memory table: resident MB of the server process and of its solver processes at the start
  and after each checkpoint, with the result cache's entries.

Loopback only: the server binds 127.0.0.1.
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import random
import subprocess
import sys
import time
import urllib.request

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "tests"))

from fuzz_bodies import apply, check_answer, random_plan, raw_mutation, rss_mb, serialize, targets  # noqa: E402
from hops_emulator import http_transport  # noqa: E402

CONFIG = {"EQUICLASS_MAX_TIME_LIMIT": 1.0, "EQUICLASS_HOPS_TIME_BUDGET": 2.0,
          "MAX_CONTENT_LENGTH": 8 << 20}


def serve(config: dict) -> None:
    """The server process: print the port, serve until killed."""
    import logging

    import waitress

    from equiclass.app import create_app
    from equiclass.cli.serve_cmd import limit_malloc_arenas
    logging.basicConfig(level=logging.ERROR, format="%(name)s %(message)s")
    limit_malloc_arenas()  # as equiclass serve does
    app = create_app(config)
    srv = waitress.create_server(app, host="127.0.0.1", port=0, threads=8,
                                 max_request_body_size=4 * config["MAX_CONTENT_LENGTH"])
    print(srv.effective_port, flush=True)
    srv.run()


def children(pid: int) -> list:
    """Child processes of ``pid`` (Linux: each thread lists the children it started)."""
    out = []
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for t in tasks:
        try:
            with open(f"/proc/{pid}/task/{t}/children") as f:
                out += [int(x) for x in f.read().split()]
        except OSError:
            pass
    return sorted(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", type=int, default=100_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--malloc-arenas", type=int, default=0, metavar="N",
                   help="start the server with MALLOC_ARENA_MAX=N (glibc; 0: what equiclass "
                        "serve sets, 2)")
    p.add_argument("--serve", default=None, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.serve is not None:
        serve(json.loads(a.serve))
        return 0
    config = dict(CONFIG, EQUICLASS_WORKERS=a.workers)
    import tempfile
    env = dict(os.environ)
    if a.malloc_arenas:
        env["MALLOC_ARENA_MAX"] = str(a.malloc_arenas)
    log = tempfile.TemporaryFile("w+")  # the server's error log (a pipe could fill and block it)
    proc = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--serve", json.dumps(config)],
                            stdout=subprocess.PIPE, stderr=log, text=True, env=env)
    try:
        return _run(a, proc)
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(10)
        log.seek(0)
        where = collections.Counter()
        last = ""
        for line in log:  # the innermost frame and the exception of each logged traceback
            if line.startswith('  File "'):
                last = line.strip()
            elif last and line[:1] not in (" ", "") and ("Error" in line or "Exception" in line):
                where[(last, line.strip()[:120])] += 1
                last = ""
        if where:
            print("\nserver-side tracebacks (innermost frame, exception):")
            for (frame, exc), c in where.most_common(10):
                print(f"  {c} x {exc}\n      at {frame}")


def _run(a, proc) -> int:
    port = int(proc.stdout.readline())
    base = f"http://127.0.0.1:{port}"
    send = http_transport(timeout=120)
    tg = targets()
    names = sorted(tg)
    rng = random.Random(a.seed)
    for name in names:  # one valid request each, so that the workers are up and warm
        m, path, tree = tg[name]
        send(m, base + path, serialize(tree), {"Content-Type": "application/json"})

    def memory(done: int) -> dict:
        with urllib.request.urlopen(base + "/health", timeout=30) as r:
            h = json.loads(r.read())
        kids = children(proc.pid)
        return {"cases": done, "server": rss_mb(proc.pid),
                "workers": [rss_mb(k) for k in kids], "cache": h["cache"]["entries"],
                "jobs": sum(h["jobs"].values()), "elapsed": time.perf_counter() - t0}

    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}, "
          f"{os.cpu_count()} cores; {a.cases} cases, seed {a.seed}, {a.workers} solver processes",
          flush=True)
    t0 = time.perf_counter()
    mem = [memory(0)]
    checkpoints = sorted({int(a.cases * f) for f in (0.1, 0.25, 0.5, 0.75, 1.0)})
    counts: collections.Counter = collections.Counter()
    bad: collections.Counter = collections.Counter()
    first: dict = {}
    down = None
    for i in range(1, a.cases + 1):
        name = rng.choice(names)
        m, path, tree = tg[name]
        data = serialize(apply(tree, random_plan(rng)))
        if rng.random() < 0.1:
            data = raw_mutation(data, rng)
        try:
            status, ctype, body = send(m, base + path, data, {"Content-Type": "application/json"})
        except OSError as e:
            down = f"case {i}: {e}"
            break
        counts[(name, status)] += 1
        problem = check_answer(status, ctype, body)
        if problem:
            key = (name, problem[:100])
            bad[key] += 1
            first.setdefault(key, data[:300])
        if i in checkpoints:
            mem.append(memory(i))
            print(f"  {i} cases, {mem[-1]['elapsed']:.0f} s", flush=True)
    alive = proc.poll() is None
    try:
        with urllib.request.urlopen(base + "/health", timeout=30) as r:
            alive = alive and r.status == 200
    except OSError:
        alive = False
    proc.terminate()
    proc.wait(10)
    total = sum(counts.values())
    print(f"\n{total} cases in {time.perf_counter() - t0:.0f} s; server alive at the end: {alive}"
          + (f"; server unreachable at {down}" if down else ""))
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}\n")
    statuses = sorted({s for _, s in counts})
    print(f"{'target':<12}" + "".join(f"{s:>7d}" for s in statuses) + f"{'total':>8}")
    for name in names:
        row = [counts.get((name, s), 0) for s in statuses]
        print(f"{name:<12}" + "".join(f"{c:>7d}" for c in row) + f"{sum(row):>8d}")
    n500 = sum(c for (_, s), c in counts.items() if s >= 500)
    print(f"\nanswers >= 500: {n500}; answers not JSON or >= 500: {sum(bad.values())}")
    for (name, problem), c in bad.most_common(20):
        print(f"  {c} x {name}: {problem}\n      first request: {first[(name, problem)][:200]!r}")
    print(f"\n{'cases':>7}  {'server MB':>9}  {'workers MB':>16}  {'cache entries':>13}  "
          f"{'jobs kept':>9}  {'seconds':>7}")
    for r in mem:
        w = " + ".join(f"{x:.0f}" for x in r["workers"]) or "-"
        print(f"{r['cases']:>7d}  {r['server']:>9.1f}  {w:>16}  {r['cache']:>13d}  {r['jobs']:>9d}  "
              f"{r['elapsed']:>7.0f}")
    growth = mem[-1]["server"] - mem[0]["server"]
    print(f"\nserver memory growth: {growth:+.1f} MB from the start")
    full = next((r for r in mem if r["cache"] >= 32 and r["jobs"] >= 64), None)
    if full is not None and full is not mem[-1]:
        print(f"  of which {mem[-1]['server'] - full['server']:+.1f} MB after the result cache and "
              f"the job history were full ({full['cases']} cases)")
    return 0 if (alive and not bad and not down) else 1


if __name__ == "__main__":
    sys.exit(main())
