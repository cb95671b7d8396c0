"""Batch conversion (``equiclass batch``): many .3dm / mesh files, unattended, in local worker
processes or on a Dask cluster.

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
import io
import json
import os
import re
import sys
import time
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

from ..core.options import Options, parse_options
from ..files import atomic_write, write_text
from . import cluster
from .jobs import (
    STATUS_FAILED,
    STATUS_NOT_CONVERGED,
    STATUS_OK,
    STATUS_SKIPPED,
    SUMMARY_FIELDS,
    BatchError,
    Job,
    plan_jobs,
)
from .local import run_local
from .report import fmt_num, previous_pictures, write_report

__all__ = ["run_batch", "format_table", "write_bytes"]

_TMP_RE = re.compile(r"^\..+\.[A-Za-z0-9_]{8}\.tmp(\.[A-Za-z0-9]+)?$")
_MARK_DIR = ".equiclass-batch"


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



def format_table(rows: Sequence[dict]) -> str:
    """The summary as a text table (file, meshes, faces, classes, max gap, deviation, seconds,
    status), with the reasons of failed files listed below it."""
    head = ["file", "meshes", "faces", "classes", "max gap", "deviation", "seconds", "status"]
    keys = ["file", "meshes", "faces", "classes", "max_gap", "deviation", "seconds", "status"]
    body = [[fmt_num(r.get(k), 3 if k == "seconds" else 4) for k in keys] for r in rows]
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
    processes started for this batch); see :mod:`equiclass.batch.cluster` (``cluster_options`` are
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
        self.out, self.options, self.last = out, options, time.monotonic()
        old = previous_pictures(out) if skipped else {}
        self.pictures = {r["output"]: old[r["output"]] for r in skipped
                         if r.get("output") in old}

    def keep(self, row: dict) -> None:
        svg = row.pop("picture", None)
        if svg and row.get("status") != STATUS_FAILED and row.get("output"):
            self.pictures[row["output"]] = svg

    def write(self, rows: list, final: bool, *, every: float = 0.0) -> None:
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
            run_local(payload, n_workers, finish, fail)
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
