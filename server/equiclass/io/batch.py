"""Batch conversion: many .3dm / mesh files, in parallel worker processes, unattended.

Guarantees:
- inputs are never written: outputs go to the output folder only, which may not be an input
  folder, and an output path that is an input file is refused;
- every output is written atomically (temporary file, then rename), so an output that exists is
  complete; existing outputs are skipped unless ``force``, which makes an interrupted batch resume
  where it stopped;
- a failing, malformed or crashing file never stops the others (each file runs in a worker
  process; a worker that dies is detected and its file retried alone, then reported);
- each file has a time limit: passed to the engine (best result so far when it runs out), and
  guarded in the worker, which is stopped hard if the engine does not return in time;
- ``summary.csv`` and ``summary.json`` in the output folder list every file (updated after each
  file, so they are useful after an interruption too).
"""
from __future__ import annotations

import csv
import glob
import io
import json
import os
import re
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

from ..core.options import Options, parse_options
from .meshfile import MESH_SUFFIXES, same_file, write_text

__all__ = ["collect_inputs", "plan_jobs", "run_batch", "BatchError", "Job", "SUMMARY_FIELDS",
           "INPUT_SUFFIXES", "format_table"]

INPUT_SUFFIXES = (".3dm",) + MESH_SUFFIXES
SUMMARY_FIELDS = ("file", "meshes", "faces", "classes", "custom", "max_gap", "deviation",
                  "normal_change", "seconds", "status", "reason", "output")
STATUS_OK, STATUS_NOT_CONVERGED, STATUS_SKIPPED, STATUS_FAILED = (
    "ok", "not converged", "skipped", "failed")
_TMP_RE = re.compile(r"^\..+\.[A-Za-z0-9_]{8}\.tmp(\.[A-Za-z0-9]+)?$")
_MARK_DIR = ".equiclass-batch"


class BatchError(ValueError):
    """The batch cannot start (no inputs, output folder is an input folder, bad options)."""


@dataclass
class Job:
    source: Path          # input file
    display: str          # how the file is named in the summary
    output: Path          # primary output
    extra_outputs: list = field(default_factory=list)  # e.g. the result JSON
    error: str = ""       # set when the job cannot run at all (reported as failed)
    key: str = ""         # stable id (marker files)


# ---------------------------------------------------------------------------------------------
# planning

def _is_hidden(p: Path, root: Path) -> bool:
    try:
        rel = p.relative_to(root)
    except ValueError:
        return False
    return any(part.startswith(".") for part in rel.parts)


def _inside(p: Path, folder: Path) -> bool:
    try:
        p.resolve().relative_to(folder.resolve())
        return True
    except ValueError:
        return False


def collect_inputs(inputs: Sequence[str], outdir: Optional[Path] = None) -> tuple:
    """Expand files, globs and folders (recursively) into input files.

    Returns (found, problems): found is a sorted list of (path, root) with root the folder the
    file was found under (None for files named directly or by a glob); problems lists
    (input, reason) for inputs that matched nothing.  Hidden files and folders, the output
    folder and files with other extensions inside folders are left out.
    """
    found: dict = {}
    problems = []
    for item in inputs:
        s = str(item)
        p = Path(s)
        if p.is_dir():
            n = 0
            for q in sorted(p.rglob("*")):
                if not q.is_file() or q.suffix.lower() not in INPUT_SUFFIXES:
                    continue
                if _is_hidden(q, p) or (outdir is not None and _inside(q, outdir)):
                    continue
                found.setdefault(str(q.resolve()), (q, p))
                n += 1
            if n == 0:
                problems.append((s, f"the folder has no {', '.join(INPUT_SUFFIXES)} files"))
        elif p.is_file():
            found.setdefault(str(p.resolve()), (p, None))
        elif any(ch in s for ch in "*?["):
            matches = [Path(m) for m in sorted(glob.glob(s, recursive=True))]
            matches = [m for m in matches if m.is_file() and m.suffix.lower() in INPUT_SUFFIXES
                       and not (outdir is not None and _inside(m, outdir))]
            if not matches:
                problems.append((s, "the pattern matches no input files"))
            for m in matches:
                found.setdefault(str(m.resolve()), (m, None))
        else:
            problems.append((s, "no such file or folder"))
    ordered = [found[k] for k in sorted(found)]
    return ordered, problems


def _display(p: Path) -> str:
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def plan_jobs(inputs: Sequence[str], outdir: Any, *, fmt: str = "3dm",
              write_json: bool = False) -> list:
    """Inputs -> list of Job, with output paths in ``outdir``.

    Files found in a folder keep their path relative to that folder; others go to the top of
    ``outdir``.  .3dm inputs give ``<stem>.3dm``; mesh inputs give ``<stem>.<fmt>`` (``fmt`` "3dm",
    "obj", "ply", "off", "stl" or "same").  Clashing output names get ``_2``, ``_3``... in sorted
    input order, so the plan is the same on every run (needed to resume).
    """
    out = Path(outdir)
    if fmt not in ("3dm", "obj", "ply", "off", "stl", "same"):
        raise BatchError(f"unknown output format {fmt!r}")
    for item in inputs:
        p = Path(str(item))
        if p.is_dir() and (same_file(p, out) or _inside(p, out)):
            raise BatchError(f"the output folder must not be an input folder or inside one that "
                             f"is searched: {item}")
    files, problems = collect_inputs(inputs, out)
    if not files and not problems:
        raise BatchError("no input files")
    jobs, taken = [], set()
    for src, root in files:
        suffix = src.suffix.lower()
        if suffix == ".3dm":
            ext = ".3dm"
        else:
            ext = suffix if fmt == "same" else "." + fmt
        rel = src.relative_to(root).parent if root is not None else Path()
        base = rel / src.stem
        cand, k = out / (str(base) + ext), 2
        while str(cand).lower() in taken:
            cand = out / f"{base}_{k}{ext}"
            k += 1
        taken.add(str(cand).lower())
        job = Job(source=src, display=_display(src), output=cand)
        job.key = f"{len(jobs):05d}-" + re.sub(r"[^A-Za-z0-9_.-]", "_", cand.name)
        if write_json:
            job.extra_outputs.append(cand.with_name(cand.stem + ".result.json"))
        for o in [job.output] + job.extra_outputs:
            if same_file(o, src) or any(same_file(o, f) for f, _ in files):
                job.error = f"the output {o} would overwrite an input file"
        jobs.append(job)
    for item, reason in problems:
        jobs.append(Job(source=Path(item), display=item, output=Path(), error=reason, key=""))
    return jobs


# ---------------------------------------------------------------------------------------------
# the worker (runs in a child process)

def _summarize(results: list) -> dict:
    import numpy as np
    faces = sum(int(len(r.faces)) for _, r in results)
    classes = sum(int(r.n_classes) for _, r in results)
    gaps = [float(r.stats.get("max_gap", np.nan)) for _, r in results]
    devs = [float(r.stats.get("max_deviation", np.nan)) for _, r in results]
    gap_pct = [float(r.stats.get("max_gap_percent", np.nan)) for _, r in results]
    dev_pct = [float(r.stats.get("max_deviation_percent", np.nan)) for _, r in results]
    normal = [float(r.stats.get("max_normal_change_deg", np.nan)) for _, r in results]
    custom = sum(int(r.stats.get("custom_panels", 0) or 0) for _, r in results)
    conv = all(r.converged for _, r in results)
    warnings = [f"{n}: {w}" if len(results) > 1 else w for n, r in results for w in r.warnings]

    def top(xs):
        xs = [x for x in xs if x == x]
        return max(xs) if xs else None
    return {"meshes": len(results), "faces": faces, "classes": classes, "custom": custom,
            "max_gap": top(gaps), "deviation": top(devs), "max_gap_percent": top(gap_pct),
            "deviation_percent": top(dev_pct), "normal_change": top(normal),
            "converged": conv, "warnings": warnings,
            "objects": [{"name": n, "faces": int(len(r.faces)), "classes": int(r.n_classes),
                         "max_gap": r.stats.get("max_gap"),
                         "max_deviation": r.stats.get("max_deviation"),
                         "converged": r.converged} for n, r in results]}


def _hard_stop(marker: Optional[str], message: str) -> None:
    if marker:
        try:
            with open(marker, "w", encoding="utf-8") as fh:
                fh.write(message)
        except OSError:
            pass
    os._exit(3)


def _default_signals() -> None:
    """Workers die on SIGTERM (the parent stops them that way when interrupted), whatever
    handler they inherited from the parent process."""
    import signal
    try:
        if hasattr(signal, "SIGTERM"):
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
    except (ValueError, OSError):
        pass


def _work(job: dict) -> dict:
    """Process one file in a local worker process; never raises (errors come back as a failed
    row).  The engine stops itself at the time limit; an engine that has not returned ``grace``
    seconds later is cancelled, then its process is stopped hard (the marker file tells the
    parent why)."""
    _default_signals()
    limit = float(job["options"]["time_limit"])
    cancel = threading.Event()
    grace = _grace(job)
    # the engine stops itself at the limit and returns its best result; the cancel event (which
    # gives no result) is only for an engine that overran by half the grace period
    soft = threading.Timer(limit + 0.5 * grace, cancel.set)
    hard = threading.Timer(limit + grace, _hard_stop,
                           args=(job.get("marker"), f"time limit exceeded: stopped after "
                                                    f"{limit + grace:.0f} s"))
    soft.daemon = hard.daemon = True
    soft.start()
    hard.start()
    try:
        if job.get("marker"):
            Path(job["marker"]).unlink(missing_ok=True)
            Path(job["started"]).touch()
        return run_one(job, cancel)
    finally:
        soft.cancel()
        hard.cancel()


def _grace(job: dict) -> float:
    limit = float(job["options"]["time_limit"])
    return float(job["grace"]) if job.get("grace") is not None else max(15.0, 0.25 * limit)


def run_one(job: dict, cancel: Any) -> dict:
    """Convert the file ``job["source"]`` into ``job["output"]`` (and ``job["extra_outputs"]``)
    and return its summary row, with ``picture`` (the SVG of its panels, see
    :func:`equiclass.io.report.panels_svg`) when it succeeded.  Never raises: errors come back
    as a failed row with a reason.  Shared by the local worker processes and the cluster."""
    t0 = time.monotonic()
    row = {"file": job["display"], "output": job["output_rel"], "status": STATUS_FAILED,
           "reason": ""}
    try:
        results = _process(job, cancel)
        s = _summarize(results)
        row.update({k: s[k] for k in ("meshes", "faces", "classes", "custom", "max_gap",
                                      "deviation", "max_gap_percent", "deviation_percent",
                                      "normal_change")})
        row["status"] = STATUS_OK if s["converged"] else STATUS_NOT_CONVERGED
        row["reason"] = "" if s["converged"] else "tolerance not reached within the limits; " \
                                                  "best result written"
        row["warnings"] = s["warnings"]
        row["objects"] = s["objects"]
        try:
            from .report import panels_svg
            row["picture"] = panels_svg(results)
        except Exception:  # noqa: BLE001 - a picture is a nicety, never a failed file
            row["picture"] = ""
    except Exception as e:  # noqa: BLE001 - a worker reports, never dies of an error
        row["reason"] = _reason(e)
        prefix = Path(job["source"]).name + ": "
        if row["reason"].startswith(prefix):  # the summary names the file already
            row["reason"] = row["reason"][len(prefix):]
    row["seconds"] = round(time.monotonic() - t0, 3)
    return row


def _reason(e: BaseException) -> str:
    from ..core.mesh import MeshError
    from ..core.options import OptionsError
    name = type(e).__name__
    msg = str(e) or name
    if isinstance(e, (MeshError, OptionsError, ValueError, OSError)):
        return msg
    if name == "Cancelled":
        return "time limit exceeded: the engine was stopped"
    if isinstance(e, MemoryError):
        return "out of memory"
    return f"{name}: {msg}"


def _process(job: dict, cancel: threading.Event) -> list:
    from ..core import pipeline
    from ..core.result import result_to_json
    from .meshfile import read_mesh, write_mesh
    from .model3dm import process_3dm, write_result_3dm
    src, out = Path(job["source"]), Path(job["output"])
    opts = dict(job["options"])
    out.parent.mkdir(parents=True, exist_ok=True)
    extra = [Path(p) for p in job["extra_outputs"]]
    if src.suffix.lower() == ".3dm":
        results = process_3dm(src, out, opts, layer=job.get("layer"), name=job.get("name"),
                              quads=job.get("quads", "split"), cancel=cancel,
                              time_budget=opts["time_limit"])
    else:
        V, F, info = read_mesh(src)
        res = pipeline.discretize(V, F, cancel=cancel, **opts)
        res.warnings = list(info.get("warnings", [])) + list(res.warnings)
        results = [(src.stem, res)]
    # the primary output is written last: when it exists, every output of the file does
    for p in extra:
        if p.suffix == ".json":
            data = {"source": src.name, "objects": [{"name": n, "result": result_to_json(r)}
                                                    for n, r in results]}
            write_text(p, json.dumps(data), inputs=[src])
    if src.suffix.lower() != ".3dm":
        name, res = results[0]
        if out.suffix.lower() == ".3dm":
            write_result_3dm(out, res, name=name, inputs=[src])
        else:
            write_mesh(out, res.vertices, res.faces, labels=res.labels, inputs=[src],
                       header=[f"equiclass result for {src.name}: {res.n_classes} classes, "
                               f"max gap {res.stats.get('max_gap')}"])
    return results


# ---------------------------------------------------------------------------------------------
# the parent

def _clean_temp(outdir: Path) -> None:
    """Remove temporary files of writes that were interrupted (hidden, recognizable names)."""
    if not outdir.is_dir():
        return
    for p in outdir.rglob(".*"):
        if p.is_file() and _TMP_RE.match(p.name):
            try:
                p.unlink()
            except OSError:
                pass


def _fmt_num(x: Any, digits: int = 4) -> str:
    if x is None or x == "":
        return ""
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def format_table(rows: Sequence[dict]) -> str:
    """The summary as a text table (file, meshes, faces, classes, max gap, deviation, seconds,
    status), with the reasons of failed files listed below it."""
    head = ["file", "meshes", "faces", "classes", "max gap", "deviation", "seconds", "status"]
    keys = ["file", "meshes", "faces", "classes", "max_gap", "deviation", "seconds", "status"]
    body = [[_fmt_num(r.get(k), 3 if k == "seconds" else 4) for k in keys] for r in rows]
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(head)]
    right = {1, 2, 3, 4, 5, 6}

    def line(cells):
        return "  ".join(c.rjust(w) if i in right else c.ljust(w)
                         for i, (c, w) in enumerate(zip(cells, widths))).rstrip()
    out = [line(head), line(["-" * w for w in widths])] + [line(b) for b in body]
    bad = [r for r in rows if r.get("status") == STATUS_FAILED]
    if bad:
        out.append("")
        out.append("failed:")
        out += [f"  {r['file']}: {r.get('reason', '')}" for r in bad]
    return "\n".join(out)


def _write_summary(outdir: Path, rows: list, options: dict, final: bool) -> None:
    rows = sorted(rows, key=lambda r: r["file"])
    buf = io.StringIO()
    wr = csv.DictWriter(buf, fieldnames=list(SUMMARY_FIELDS), extrasaction="ignore",
                        lineterminator="\n")
    wr.writeheader()
    for r in rows:
        wr.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in SUMMARY_FIELDS})
    counts = {s: sum(1 for r in rows if r.get("status") == s)
              for s in (STATUS_OK, STATUS_NOT_CONVERGED, STATUS_SKIPPED, STATUS_FAILED)}
    data = {"complete": final, "counts": counts, "options": options, "files": rows}
    text_csv, text_json = buf.getvalue(), json.dumps(data, indent=1, default=str)
    write_text(outdir / "summary.csv", text_csv)
    write_text(outdir / "summary.json", text_json)


def _rel(p: Path, root: Path) -> str:
    try:
        return Path(p).relative_to(root).as_posix()
    except ValueError:
        return str(p)


def _previous_rows(outdir: Path) -> dict:
    try:
        data = json.loads((outdir / "summary.json").read_text(encoding="utf-8"))
        return {r["output"]: r for r in data.get("files", []) if r.get("output")}
    except (OSError, ValueError, TypeError, AttributeError, KeyError):
        return {}


class _Bar:
    """A one-line progress bar over files on a terminal; silent otherwise."""

    def __init__(self, total: int, stream=None, enabled: Optional[bool] = None):
        self.stream = stream or sys.stderr
        self.total = max(total, 1)
        self.done = 0
        self.enabled = (hasattr(self.stream, "isatty") and self.stream.isatty()) \
            if enabled is None else enabled

    def step(self, text: str = "") -> None:
        self.done += 1
        if not self.enabled:
            return
        width = 28
        fill = int(width * self.done / self.total)
        msg = f"\r[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} {text}"[:120]
        self.stream.write(msg.ljust(120))
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


def run_batch(inputs: Sequence[str], outdir: Any, options: Any = None, *,
              workers: Optional[int] = None, force: bool = False, fmt: str = "3dm",
              write_json: bool = False, layer: Optional[str] = None, name: Optional[str] = None,
              quads: str = "split", progress: Optional[bool] = None,
              on_file: Optional[Callable[[dict], None]] = None,
              grace: Optional[float] = None, scheduler: Optional[str] = None,
              cluster_options: Optional[dict] = None) -> list:
    """Run a batch and return the summary rows (one dict per input, keys ``SUMMARY_FIELDS``
    plus ``warnings``, ``objects`` and ``outputs``), in file order.  ``summary.csv``,
    ``summary.json`` and ``report.html`` are written to ``outdir``.  ``options["time_limit"]``
    is the per-file limit.

    A worker whose engine has not returned ``grace`` seconds after the time limit (default
    max(15 s, a quarter of the limit)) is stopped and its file reported as failed.
    ``on_file(row)`` is called in this process as each file finishes.

    ``scheduler``: run the files on a Dask cluster instead of local worker processes:
    ``"tcp://host:8786"`` (a running scheduler) or ``"local:N"`` (a LocalCluster of N worker
    processes started for this batch); see :mod:`equiclass.cluster` (``cluster_options`` are
    passed to it).  The files are read here and sent as bytes, their outputs come back and are
    written here: the workers need no access to these folders.

    Raises BatchError / OptionsError before anything runs when the batch cannot start (also
    when the cluster cannot be reached or runs another equiclass version).
    """
    opts: Options = parse_options(options)
    out = Path(outdir)
    if out.exists() and not out.is_dir():
        raise BatchError(f"the output {out} exists and is not a folder")
    jobs = plan_jobs(inputs, out, fmt=fmt, write_json=write_json)
    prev = _previous_rows(out)
    rows: list = []
    todo: list = []
    for j in jobs:
        if j.error:
            rows.append({"file": j.display, "output": _rel(j.output, out) if j.key else "",
                         "status": STATUS_FAILED, "reason": j.error})
        elif not force and j.output.exists() and all(p.exists() for p in j.extra_outputs):
            r = dict(prev.get(_rel(j.output, out), {}))
            r.update({"file": j.display, "output": _rel(j.output, out), "status": STATUS_SKIPPED,
                      "reason": "output exists (use --force to redo)",
                      "outputs": _outputs_rel(j, out)})
            r.setdefault("seconds", 0.0)
            rows.append(r)
        else:
            todo.append(j)
    session = None
    if scheduler is not None and todo:
        from .. import cluster  # needs the optional dask extra: imported only when asked for
        try:
            session = cluster.connect(scheduler, **(cluster_options or {}))
        except cluster.ClusterError as e:
            raise BatchError(str(e)) from None
    try:
        out.mkdir(parents=True, exist_ok=True)
        _clean_temp(out)
        return _run(jobs, todo, rows, out, opts, session=session, workers=workers,
                    layer=layer, name=name, quads=quads, progress=progress, on_file=on_file,
                    grace=grace)
    finally:
        if session is not None:
            session.close()


def _outputs_rel(j: Job, out: Path) -> list:
    return [_rel(j.output, out)] + [_rel(p, out) for p in j.extra_outputs]


def _write_returned(row: dict, job: dict) -> None:
    """Write the output bytes a cluster worker sent back (``row["files"]``, in the order of
    ``job["extra_outputs"] + [job["output"]]``: the primary output last, so that when it exists
    every output of the file does).  A failed write turns the row into a failed one."""
    files = row.pop("files", None) or []
    if row.get("status") == STATUS_FAILED:
        return
    targets = [Path(p) for p in job["extra_outputs"]] + [Path(job["output"])]
    try:
        if len(files) != len(targets) or any(not d for d in files):
            raise OSError("the worker sent back no output")
        for path, data in zip(targets, files):
            path.parent.mkdir(parents=True, exist_ok=True)
            write_bytes(path, data, inputs=[job["source"]])
    except (OSError, ValueError) as e:
        row.update({"status": STATUS_FAILED, "reason": f"cannot write the output: {e}"})
        row.pop("picture", None)


def write_bytes(path: Any, data: bytes, *, inputs: Sequence = ()) -> Path:
    """Write ``data`` to ``path`` atomically (the io layer's one atomic writer)."""
    from .meshfile import atomic_write

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    return atomic_write(path, write, inputs=inputs)


class _Report:
    """The pictures of the batch (this run's and those of the previous report for the files
    skipped now) and ``report.html``, rewritten at most every few seconds during the run (so a
    killed batch leaves a useful one) and at the end."""

    def __init__(self, out: Path, options: dict, skipped: Sequence[dict]):
        from .report import previous_pictures
        self.out, self.options, self.last = out, options, time.monotonic()
        old = previous_pictures(out) if skipped else {}
        self.pictures = {r["output"]: old[r["output"]] for r in skipped
                         if r.get("output") in old}

    def keep(self, row: dict) -> None:
        svg = row.pop("picture", None)
        if svg and row.get("status") != STATUS_FAILED and row.get("output"):
            self.pictures[row["output"]] = svg

    def write(self, rows: list, final: bool, *, every: float = 0.0) -> None:
        from .report import write_report
        if every and time.monotonic() - self.last < every:
            return
        self.last = time.monotonic()
        try:
            write_report(self.out, rows, self.pictures, options=self.options, complete=final)
        except OSError:
            pass


def _run(jobs, todo, rows, out, opts, *, session, workers, layer, name, quads, progress,
         on_file, grace) -> list:
    marks = out / _MARK_DIR
    bar = _Bar(len(jobs), enabled=progress)
    for r in rows:
        bar.step(f"{r['file']} {r['status']}")
    payload = {}
    for j in todo:
        payload[j.key] = {"source": str(j.source), "display": j.display, "output": str(j.output),
                          "extra_outputs": [str(p) for p in j.extra_outputs],
                          "options": opts.to_dict(), "layer": layer, "name": name,
                          "quads": quads, "marker": str(marks / (j.key + ".stopped")),
                          "started": str(marks / (j.key + ".started")),
                          "output_rel": _rel(j.output, out), "grace": grace,
                          "outputs": _outputs_rel(j, out)}
    if todo and session is None:
        marks.mkdir(exist_ok=True)
    n_workers = max(1, min(int(workers or os.cpu_count() or 1), len(todo) or 1))
    by_display = {p["display"]: p for p in payload.values()}
    report = _Report(out, opts.to_dict(), [r for r in rows if r.get("status") == STATUS_SKIPPED])

    def finish(row: dict) -> None:
        job = by_display.get(row.get("file"))
        if job is not None:
            if "files" in row:
                _write_returned(row, job)
            if row.get("status") != STATUS_FAILED:
                row["outputs"] = list(job["outputs"])
        report.keep(row)
        rows.append(row)
        bar.step(f"{row['file']} {row['status']}")
        try:
            _write_summary(out, rows, opts.to_dict(), final=False)
        except OSError:
            pass
        report.write(rows, False, every=5.0)
        if on_file is not None:
            on_file(row)

    def fail(k: str, reason: str) -> None:
        finish({"file": payload[k]["display"], "output": payload[k]["output_rel"],
                "status": STATUS_FAILED, "reason": reason})

    final = False
    try:
        if session is not None:
            session.run_batch(payload, finish)
        else:
            _run_local(payload, n_workers, finish, fail)
        final = True
    finally:
        bar.close()
        _clean_temp(out)
        try:
            for p in list(marks.glob("*.stopped")) + list(marks.glob("*.started")):
                p.unlink()
            marks.rmdir()
        except OSError:
            pass
        order = {j.display: i for i, j in enumerate(jobs)}
        rows.sort(key=lambda r: order.get(r["file"], len(order)))
        if not final:
            report.write(rows, False)
    _write_summary(out, rows, opts.to_dict(), final=True)
    report.write(rows, True)
    return rows


def _run_local(payload: dict, n_workers: int, finish: Callable, fail: Callable) -> None:
    """Run the files in local worker processes; a file whose worker died is redone alone, and
    failed when it kills that worker too."""

    def run_pool(keys: list, n: int) -> list:
        """Run ``keys`` in a pool of ``n`` workers; return the keys lost to a broken pool."""
        lost = []
        ex = ProcessPoolExecutor(max_workers=n)
        try:
            futs = {ex.submit(_work, payload[k]): k for k in keys}
            for fut in as_completed(futs):
                k = futs[fut]
                try:
                    finish(fut.result())
                except BrokenProcessPool:
                    lost.append(k)
                except Exception as e:  # noqa: BLE001 - e.g. a result that cannot be pickled
                    finish({"file": payload[k]["display"], "output": payload[k]["output_rel"],
                            "status": STATUS_FAILED, "reason": _reason(e)})
        except BaseException:  # interrupted: stop the workers now; outputs are atomic
            procs = list((getattr(ex, "_processes", None) or {}).values())
            ex.shutdown(wait=False, cancel_futures=True)
            for proc in procs:
                try:
                    proc.terminate()
                except Exception:  # noqa: BLE001 - already gone
                    pass
            for proc in procs:
                try:
                    proc.join(5)
                except Exception:  # noqa: BLE001
                    pass
            raise
        ex.shutdown(wait=True)
        return lost

    parallel, isolated = list(payload), []
    while parallel or isolated:
        alone = not parallel
        keys = [isolated.pop(0)] if alone else parallel
        if not alone:
            parallel = []
        lost = run_pool(keys, 1 if alone else n_workers)
        started_any = False
        for k in sorted(lost):
            stopped, started = Path(payload[k]["marker"]), Path(payload[k]["started"])
            if stopped.exists():
                fail(k, stopped.read_text(encoding="utf-8", errors="replace").strip())
            elif alone:
                fail(k, "the worker process crashed on this file (damaged file?)")
            elif started.exists():
                started_any = True
                isolated.append(k)  # was running when a worker died: redo it alone
            else:
                parallel.append(k)  # never started: back to the pool
        if lost and not alone and not started_any and not any(
                Path(payload[k]["marker"]).exists() for k in lost):
            for k in parallel:
                fail(k, "worker processes could not be started")
            parallel = []
