"""Hops round trip through a real server: decode / solve / encode, for about 3k and 50k faces;
and the throughput of concurrent Hops clients (``--throughput``).

    python bench/bench_hops.py [--faces 3000 50000] [--budget 30] [--tolerance 0.05]
    python bench/bench_hops.py --throughput [--clients 1 8] [--seconds 40] [--workers 0]
                               [--compare OTHER_PYTHON]

``--throughput`` starts ``equiclass serve`` in its own process (so that the clients do not share
its interpreter), sends Hops solves of a 676-face roof (26 x 13 cells) from 1 and from 8 client
threads for --seconds each, every request with its own tolerance (no cache hits), and prints
solves/s, latency, errors and CPU seconds per solve per client count, and the ratio to one
client.  ``--compare`` runs the same against the server of another interpreter (e.g. an older
equiclass installed in another venv), printed beside, with the ratio new/old.  The phases
alternate in --rounds rounds so that a changing background load falls on every row alike.

Starts the server on waitress at a free 127.0.0.1 port, sends each mesh as Hops does (one
``POST /solve``), and prints one row per mesh:

  request MB  - size of the Hops request (the mesh as a rhino3dm archive, base64 in JSON)
  decode s    - server: JSON parse, rhino3dm Decode, mesh -> arrays, validation
  solve s     - server: the engine (stops at --budget like a Hops solve)
  encode s    - server: output meshes, outlines and panels -> rhino3dm archives -> JSON
  response MB - size of the answer
  round trip  - what Hops waits for, end to end over HTTP
  cached      - the same request again (answered from the result cache)
  client s    - decoding the answer as Hops does (FromJSON of every geometry item)

The split comes from the server's ``Server-Timing`` header.  By default the meshes are two real
ones from ``../shared/reference/meshes`` beside the repository (BubbleShell, 2861 faces; mountain,
50562 faces) when that folder exists, else generated jittered grids of --faces triangles;
``--mesh FILE`` (repeatable) benchmarks your own OBJ/PLY/OFF/STL files.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import urllib.error
import urllib.request
from typing import Optional

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "tests"))

from equiclass.app import create_app  # noqa: E402
from hops_emulator import HopsEmulator, LiveServer, rhino_mesh  # noqa: E402


def grid(faces: int, seed: int = 0):
    """A curved, jittered n x n grid with about ``faces`` triangles (2 n^2)."""
    n = max(2, int(round(math.sqrt(faces / 2))))
    s = np.linspace(0.0, 10_000.0, n + 1)
    X, Y = np.meshgrid(s, s, indexing="ij")
    Z = 1500.0 * np.sin(np.pi * X / 10_000.0) * np.sin(np.pi * Y / 10_000.0)
    V = np.stack([X, Y, Z], -1).reshape(-1, 3)
    rng = np.random.default_rng(seed)
    inner = np.ones((n + 1, n + 1), bool)
    inner[0, :] = inner[-1, :] = inner[:, 0] = inner[:, -1] = False
    V[inner.ravel(), :2] += rng.normal(scale=0.05 * 10_000.0 / n, size=(int(inner.sum()), 2))
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int64)
    return V, F


REFERENCE = os.path.join(os.path.dirname(HERE), "..", "shared", "reference", "meshes")
REFERENCE_MESHES = ("BubbleShell.ply", "mountain.obj")


def meshes(files, faces_list) -> list:
    """[(name, V, F)] from files, the reference meshes, or generated grids."""
    if not files and all(os.path.isfile(os.path.join(REFERENCE, f)) for f in REFERENCE_MESHES):
        files = [os.path.join(REFERENCE, f) for f in REFERENCE_MESHES]
    if files:
        from equiclass.io.meshfile import read_mesh
        out = []
        for f in files:
            V, F, _ = read_mesh(f)
            out.append((os.path.basename(f), V, F))
        return out
    return [(f"grid {n}", *grid(n)) for n in faces_list]


def server_timing(header: str) -> dict:
    """The Server-Timing header as {name: seconds}."""
    out = {}
    for part in (header or "").split(","):
        name, _, dur = part.strip().partition(";dur=")
        if dur:
            out[name] = float(dur) / 1000.0
    return out


def timing_transport(captured: dict, timeout: float):
    """An HTTP transport for HopsEmulator like ``http_transport`` that also keeps each answer's
    Server-Timing header in ``captured["timing"]``."""
    def send(method, u, body, headers):
        req = urllib.request.Request(u, data=body, headers=headers, method=method)
        try:
            with urllib.request.urlopen(req, timeout=timeout) as r:
                captured["timing"] = r.headers.get("Server-Timing", "")
                return r.status, r.headers.get("Content-Type", ""), r.read()
        except urllib.error.HTTPError as e:
            captured["timing"] = e.headers.get("Server-Timing", "")
            return e.code, e.headers.get("Content-Type", ""), e.read()
    return send


def run(mesh_list, budget: float, tolerance: float, max_classes: int) -> list:
    app = create_app({"EQUICLASS_HOPS_TIME_BUDGET": budget, "MAX_CONTENT_LENGTH": 256 << 20,
                      "EQUICLASS_MAX_FACES": 1_000_000})
    srv = LiveServer(app)
    rows = []
    try:
        url = srv.url + "/discretize"
        captured = {}
        send = timing_transport(captured, budget + 120)
        h = HopsEmulator(send, url)
        h.connect()
        for name, V, F in mesh_list:
            mesh = rhino_mesh(V, F)
            body = h.build_request({"Mesh": mesh, "Tolerance": tolerance, "MaxClasses": max_classes})
            data = json.dumps(body, separators=(",", ":")).encode()
            t0 = time.perf_counter()
            status, _, raw = send("POST", h.solve_url(), data,
                                  {"Content-Type": "application/json; charset=utf-8"})
            rt = time.perf_counter() - t0
            tm = server_timing(captured.get("timing", ""))
            t0 = time.perf_counter()
            resp = h.decode_response(status, raw)
            client = time.perf_counter() - t0
            t0 = time.perf_counter()
            send("POST", h.solve_url(), data, {"Content-Type": "application/json; charset=utf-8"})
            cached = time.perf_counter() - t0
            n_classes = len(resp.values("Counts")) if status == 200 else 0
            rows.append({"mesh": name, "faces": len(F), "status": status, "classes": n_classes,
                         "request_mb": len(data) / 1e6, "decode": tm.get("decode", float("nan")),
                         "solve": tm.get("solve", float("nan")),
                         "encode": tm.get("encode", float("nan")),
                         "response_mb": len(raw) / 1e6, "round_trip": rt, "cached": cached,
                         "client": client,
                         "budget_hit": any("time budget" in w for w in resp.warnings)})
    finally:
        srv.close()
    return rows


def print_table(rows: list) -> None:
    cols = [("mesh", "{:<16s}"), ("faces", "{:>7d}"), ("status", "{:>6d}"), ("classes", "{:>7d}"),
            ("request_mb", "{:>10.2f}"), ("decode", "{:>8.2f}"), ("solve", "{:>8.2f}"),
            ("encode", "{:>8.2f}"), ("response_mb", "{:>11.2f}"), ("round_trip", "{:>10.2f}"),
            ("cached", "{:>7.2f}"), ("client", "{:>7.2f}")]
    heads = ["mesh", "faces", "status", "classes", "request MB", "decode s", "solve s", "encode s",
             "response MB", "round trip", "cached", "client s"]
    widths = [len(f.format("" if "s}" in f else 0 if "d}" in f else 0.0)) for _, f in cols]
    print("  ".join(h.ljust(max(w, len(h))) if h == "mesh" else h.rjust(max(w, len(h)))
                    for h, w in zip(heads, widths)))
    for r in rows:
        cells = []
        for (k, f), h, w in zip(cols, heads, widths):
            cell = f.format(r[k])
            cells.append(cell.ljust(max(w, len(h))) if k == "mesh" else cell.rjust(max(w, len(h))))
        line = "  ".join(cells)
        if r["budget_hit"]:
            line += "  (stopped at the time budget)"
        print(line)


# --------------------------------------------------------------------------------------------
# throughput of concurrent clients


def roof(nx: int = 26, ny: int = 13, span: float = 12_000.0, rise: float = 1_800.0):
    """A barrel-vault roof of nx x ny cells, 2 nx ny triangles (676 for 26 x 13), in mm."""
    xs = np.linspace(0.0, span, nx + 1)
    ys = np.linspace(0.0, span / 2, ny + 1)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    Z = rise * np.sin(np.pi * Y / ys[-1]) * (1.0 + 0.15 * np.cos(2 * np.pi * X / span))
    V = np.stack([X, Y, Z], -1).reshape(-1, 3)
    idx = np.arange((nx + 1) * (ny + 1)).reshape(nx + 1, ny + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int64)
    return V, F


def start_server(python: str, workers: int, threads: int = 16) -> tuple:
    """``python -m equiclass serve --port 0`` in its own process -> (process, base url)."""
    import re
    import subprocess
    cmd = [python, "-m", "equiclass", "serve", "--port", "0", "--threads", str(threads),
           "--hops-budget", "60"]
    if workers is not None:
        cmd += ["--workers", str(workers)]
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env=env)
    deadline = time.monotonic() + 60
    url = None
    while time.monotonic() < deadline and url is None:
        line = proc.stdout.readline()
        if not line:
            break
        m = re.search(r"compute server on (http://[^/ ]+)/", line)
        if m:
            url = m.group(1)
    if url is None:
        proc.kill()
        raise RuntimeError(f"{python}: the server did not start")
    # wait until it answers (and, for a pool, until its solver processes are up)
    for _ in range(600):
        try:
            with urllib.request.urlopen(url + "/health", timeout=2) as r:
                h = json.loads(r.read())
            sv = h.get("solvers")
            if sv is None or sv.get("alive", sv.get("workers")) >= sv.get("workers", 1):
                break
        except OSError:
            pass
        time.sleep(0.1)
    return proc, url


def _cpu_seconds(pid: int) -> float:
    """utime + stime of a process and its live children (Linux /proc; nan elsewhere)."""
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    pids = [pid]
    try:
        for t in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{t}/children") as f:
                pids += [int(x) for x in f.read().split()]
    except OSError:
        return float("nan")
    total = 0.0
    for p in pids:
        try:
            with open(f"/proc/{p}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / tick
        except (OSError, IndexError, ValueError):
            pass
    return total


def throughput(pythons: list, clients_list, seconds: float, workers, rounds: int = 3) -> list:
    """For each interpreter, [{clients, solves, errors, seconds, rate, p50, p90, solve, server,
    cpu}] -- the servers run side by side and the phases (1 client, 8 clients; this server, the
    other) alternate in ``rounds`` rounds, so that every row sees the same background load."""
    V, F = roof()
    servers = []
    try:
        for i, py in enumerate(pythons):
            servers.append(start_server(py, workers if i == 0 else None))
        return _throughput(servers, V, F, clients_list, seconds, rounds)
    finally:
        for proc, _ in servers:
            proc.terminate()
            try:
                proc.wait(10)
            except Exception:
                proc.kill()


def _throughput(servers, V, F, clients_list, seconds, rounds) -> list:
    import threading
    timing = threading.local()

    def send(method, u, body, headers):
        req = urllib.request.Request(u, data=body, headers=headers, method=method)
        try:
            with urllib.request.urlopen(req, timeout=300) as r:
                timing.t = r.headers.get("Server-Timing", "")
                return r.status, r.headers.get("Content-Type", ""), r.read()
        except urllib.error.HTTPError as e:
            timing.t = ""
            return e.code, e.headers.get("Content-Type", ""), e.read()

    lock = threading.Lock()
    counter = iter(range(10**9))
    setups = []
    for proc, base in servers:
        h = HopsEmulator(send, base + "/discretize")
        h.connect()
        template = json.dumps(h.build_request({"Mesh": rhino_mesh(V, F), "Tolerance": 0.123456,
                                               "MaxClasses": 60}), separators=(",", ":"))
        assert "0.123456" in template
        setups.append((proc, h, template))

    def body(template) -> bytes:
        with lock:
            i = next(counter)
        # a distinct tolerance per request: no cache hits
        return template.replace("0.123456", f"{0.25 + 1e-4 * i:.6f}").encode()

    for proc, h, template in setups:  # warm up
        send("POST", h.solve_url(), body(template), {"Content-Type": "application/json"})
    acc = [{n: {"lat": [], "errors": 0, "wall": 0.0, "solve": [], "server": [], "cpu": 0.0}
            for n in clients_list} for _ in setups]
    phase = seconds / rounds
    for _ in range(rounds):
        for n in clients_list:
            for k, (proc, h, template) in enumerate(setups):
                a = acc[k][n]
                stop = time.perf_counter() + phase

                def client():
                    while time.perf_counter() < stop:
                        t0 = time.perf_counter()
                        status, _, raw = send("POST", h.solve_url(), body(template),
                                              {"Content-Type": "application/json"})
                        dt = time.perf_counter() - t0
                        tm = server_timing(getattr(timing, "t", ""))
                        with lock:
                            if status == 200 and not json.loads(raw).get("errors"):
                                a["lat"].append(dt)
                                if "solve" in tm:
                                    a["solve"].append(tm["solve"])
                                    a["server"].append(tm.get("decode", 0.0) + tm.get("encode", 0.0))
                            else:
                                a["errors"] += 1
                cpu0 = _cpu_seconds(proc.pid)
                t0 = time.perf_counter()
                ts = [threading.Thread(target=client) for _ in range(n)]
                for t in ts:
                    t.start()
                for t in ts:
                    t.join()
                a["wall"] += time.perf_counter() - t0
                a["cpu"] += _cpu_seconds(proc.pid) - cpu0
    out = []
    for k in range(len(setups)):
        rows = []
        for n in clients_list:
            a = acc[k][n]
            lat = sorted(a["lat"])
            rows.append({"clients": n, "solves": len(lat), "errors": a["errors"],
                         "seconds": a["wall"], "rate": len(lat) / a["wall"],
                         "p50": lat[len(lat) // 2] if lat else float("nan"),
                         "p90": lat[int(0.9 * (len(lat) - 1))] if lat else float("nan"),
                         "solve": float(np.mean(a["solve"])) if a["solve"] else float("nan"),
                         "server": float(np.mean(a["server"])) if a["server"] else float("nan"),
                         "cpu": a["cpu"] / len(lat) if lat else float("nan")})
        out.append(rows)
    return out


def print_throughput(rows: list, old: Optional[list] = None) -> None:
    one = rows[0]["rate"] if rows and rows[0]["rate"] else float("nan")
    print("solve s / dec+enc s: mean of the server's Server-Timing (solve includes waiting for a "
          "solver); CPU s/solve: the server's and its solver processes' CPU time per answer")
    head = f"{'clients':>7}  {'solves':>6}  {'errors':>6}  {'solves/s':>8}  {'vs 1':>5}  " \
           f"{'p50 s':>6}  {'p90 s':>6}  {'solve s':>7}  {'dec+enc s':>9}  {'CPU s/solve':>11}"
    if old:
        head += f"  {'old solves/s':>12}  {'old vs 1':>8}  {'new/old':>7}"
    print(head)
    old_one = old[0]["rate"] if old and old[0]["rate"] else float("nan")
    for i, r in enumerate(rows):
        line = (f"{r['clients']:>7d}  {r['solves']:>6d}  {r['errors']:>6d}  {r['rate']:>8.2f}  "
                f"{r['rate'] / one:>5.2f}  {r['p50']:>6.2f}  {r['p90']:>6.2f}  "
                f"{r['solve']:>7.2f}  {r['server']:>9.2f}  {r['cpu']:>11.2f}")
        if old:
            o = old[i]
            line += (f"  {o['rate']:>12.2f}  {o['rate'] / old_one:>8.2f}  "
                     f"{r['rate'] / o['rate'] if o['rate'] else float('nan'):>7.2f}")
        print(line)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--faces", type=int, nargs="+", default=[3000, 50000],
                   help="sizes of the generated grids (when no reference or --mesh files)")
    p.add_argument("--mesh", action="append", default=[], metavar="FILE",
                   help="benchmark this mesh file (repeatable)")
    p.add_argument("--generated", action="store_true", help="use generated grids only")
    p.add_argument("--budget", type=float, default=30.0,
                   help="Hops time budget of the server, seconds (default 30)")
    p.add_argument("--tolerance", type=float, default=0.05, help="Tolerance input, %% of diagonal")
    p.add_argument("--max-classes", type=int, default=200)
    p.add_argument("--throughput", action="store_true",
                   help="measure solves/s of concurrent Hops clients instead")
    p.add_argument("--clients", type=int, nargs="+", default=[1, 8])
    p.add_argument("--seconds", type=float, default=40.0, help="per client count (--throughput)")
    p.add_argument("--workers", type=int, default=None,
                   help="the server's --workers (default: its own default)")
    p.add_argument("--rounds", type=int, default=3,
                   help="the phases alternate this many times (--throughput)")
    p.add_argument("--compare", metavar="PYTHON", default=None,
                   help="also measure the server of this interpreter (e.g. an older version)")
    a = p.parse_args(argv)
    if a.throughput:
        print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}, "
              f"{os.cpu_count()} cores; roof of {len(roof()[1])} faces, {a.seconds:g} s per row")
        res = throughput([sys.executable] + ([a.compare] if a.compare else []), a.clients,
                         a.seconds, a.workers, a.rounds)
        print_throughput(res[0], res[1] if a.compare else None)
        print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        return 0
    mesh_list = ([(f"grid {n}", *grid(n)) for n in a.faces] if a.generated
                 else meshes(a.mesh, a.faces))
    rows = run(mesh_list, a.budget, a.tolerance, a.max_classes)
    print_table(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
