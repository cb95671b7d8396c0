"""What a batch file is and how one runs: planning the jobs (inputs, outputs, what is refused) and
converting one file into its outputs (:func:`run_one`), the part shared by the local worker
processes (:mod:`equiclass.batch.local`) and the cluster workers (:mod:`equiclass.batch.cluster`).
"""
from __future__ import annotations

import glob
import json
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from ..core.options import OptionsError
from ..core.result import result_to_json
from ..files import same_file, write_text
from ..io.meshfile import MESH_SUFFIXES, read_mesh, write_mesh
from .report import panels_svg

__all__ = ["collect_inputs", "plan_jobs", "run_one", "BatchError", "Job", "SUMMARY_FIELDS",
           "INPUT_SUFFIXES", "grace_seconds", "failure_reason"]

INPUT_SUFFIXES = (".3dm",) + MESH_SUFFIXES
SUMMARY_FIELDS = ("file", "meshes", "faces", "classes", "custom", "max_gap", "deviation",
                  "normal_change", "seconds", "status", "reason", "output")
STATUS_OK, STATUS_NOT_CONVERGED, STATUS_SKIPPED, STATUS_FAILED = (
    "ok", "not converged", "skipped", "failed")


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


def grace_seconds(job: dict) -> float:
    """Seconds a file may overrun its time limit before its worker stops it (``job["grace"]``, by
    default max(15 s, a quarter of the limit))."""
    limit = float(job["options"]["time_limit"])
    return float(job["grace"]) if job.get("grace") is not None else max(15.0, 0.25 * limit)


def run_one(job: dict, cancel: Any) -> dict:
    """Convert the file ``job["source"]`` into ``job["output"]`` (and ``job["extra_outputs"]``)
    and return its summary row, with ``picture`` (the SVG of its panels, see
    :func:`equiclass.batch.report.panels_svg`) when it succeeded.  Never raises: errors come back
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
            row["picture"] = panels_svg(results)
        except Exception:  # noqa: BLE001 - a picture is a nicety, never a failed file
            row["picture"] = ""
    except Exception as e:  # noqa: BLE001 - a worker reports, never dies of an error
        row["reason"] = failure_reason(e)
        prefix = Path(job["source"]).name + ": "
        if row["reason"].startswith(prefix):  # the summary names the file already
            row["reason"] = row["reason"][len(prefix):]
    row["seconds"] = round(time.monotonic() - t0, 3)
    return row


def failure_reason(e: BaseException) -> str:
    """The sentence a failed file's row gives for the error ``e``."""
    from ..core.mesh import MeshError  # scipy: loaded with the engine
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
    from ..io.model3dm import process_3dm, write_result_3dm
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
