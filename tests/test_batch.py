"""Batch conversion (equiclass.batch and ``equiclass batch``)."""
import csv
import hashlib
import json
import multiprocessing
import os
from pathlib import Path

import numpy as np
import pytest
import rhino3dm

import equiclass
from answer_checks import check_answer, diagonal, written_panels_answer
from conftest import MOVING_MAX_CLASSES, MOVING_TOLERANCE
from equiclass.batch import BatchError, plan_jobs, run_batch
from equiclass.cli import EXIT_BAD_INPUT, EXIT_FAILED, main
from equiclass.io import rhino as R
from equiclass.io.meshfile import read_mesh, write_mesh

FAST = ["--tolerance", "2", "--max-classes", "4", "--time-limit", "4"]
FAST_OPTS = {"tolerance": 2.0, "max_classes": 4, "time_limit": 4.0}
FORK = multiprocessing.get_start_method(allow_none=False) == "fork"


def sheet(n=3, size=8.0, amp=0.5, shift=0.0):
    x, y = np.meshgrid(np.linspace(0, size, n + 1), np.linspace(0, size, n + 1), indexing="ij")
    z = amp * np.sin(x / size * 2.0 + shift) * np.cos(y / size * 1.5)
    V = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    T, Q = [], []
    for i in range(n):
        for j in range(n):
            a, b, c, d = idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]
            T += [[a, b, c], [a, c, d]]
            Q.append([a, b, c, d])
    return V, np.asarray(T), np.asarray(Q)


def write_3dm(path, meshes):
    f = rhino3dm.File3dm()
    f.Settings.ModelUnitSystem = rhino3dm.UnitSystem.Millimeters
    for name, (V, F) in meshes.items():
        a = rhino3dm.ObjectAttributes()
        a.Name = name
        f.Objects.AddMesh(R.arrays_to_mesh(V, F), a)
    f.Objects.AddPoint(rhino3dm.Point3d(0, 0, 0))
    assert f.Write(str(path), 8)


def checksums(folder):
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(Path(folder).rglob("*")) if p.is_file()}


@pytest.fixture
def folder(tmp_path):
    d = tmp_path / "in"
    (d / "sub").mkdir(parents=True)
    V, T, Q = sheet(3)
    write_3dm(d / "good.3dm", {"roof": (V, T), "wall": sheet(2, shift=1.0)[:2]})
    write_3dm(d / "quads.3dm", {"grid": (V, Q)})
    write_mesh(d / "sub" / "plain.obj", V * 1000 + 1e5, T)
    write_mesh(d / "sub" / "quad.obj", V, Q)
    (d / "corrupt.3dm").write_bytes((d / "good.3dm").read_bytes()[:1500])
    (d / "broken.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 9\n"
                                   b"property float x\nend_header\n\x00\x01")
    (d / "notes.txt").write_text("not a mesh")
    (d / ".hidden.obj").write_text("v 0 0 0\n")
    return d


def read_csv(path):
    with open(path, newline="") as fh:
        return {r["file"]: r for r in csv.DictReader(fh)}


def test_batch_over_a_folder(folder, tmp_path, capsys):
    out = tmp_path / "out"
    before = checksums(folder)
    rc = main(["batch", str(folder), "-o", str(out), "--workers", "2", "--json"] + FAST)
    assert rc == EXIT_FAILED
    assert checksums(folder) == before  # inputs untouched, nothing written into the input folder
    text = capsys.readouterr().out
    for col in ("file", "meshes", "faces", "classes", "max gap", "deviation", "seconds", "status"):
        assert col in text
    assert "failed:" in text and "corrupt.3dm" in text and "broken.ply" in text
    rows = {Path(k).name: v for k, v in read_csv(out / "summary.csv").items()}
    assert set(rows) == {"good.3dm", "quads.3dm", "plain.obj", "quad.obj", "corrupt.3dm", "broken.ply"}
    for name in ("good.3dm", "quads.3dm", "plain.obj", "quad.obj"):
        assert rows[name]["status"] in ("ok", "not converged"), rows[name]
        assert float(rows[name]["seconds"]) >= 0 and int(rows[name]["classes"]) >= 1
    assert rows["good.3dm"]["meshes"] == "2" and rows["good.3dm"]["faces"] == str(18 + 8)
    assert rows["quads.3dm"]["faces"] == "18"
    for name in ("corrupt.3dm", "broken.ply"):
        assert rows[name]["status"] == "failed" and rows[name]["reason"]
    assert "cannot read" in rows["corrupt.3dm"]["reason"]
    assert "ends inside" in rows["broken.ply"]["reason"]
    # outputs: folder structure kept, mesh inputs become .3dm, no temporary files left
    made = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert made == sorted(["good.3dm", "good.result.json", "quads.3dm", "quads.result.json",
                           "sub/plain.3dm", "sub/plain.result.json", "sub/quad.3dm",
                           "sub/quad.result.json", "summary.csv", "summary.json", "report.html"])
    g = rhino3dm.File3dm.Read(str(out / "good.3dm"))
    assert {"roof::panels", "wall::panels"} <= {lay.FullPath for lay in g.Layers}
    data = json.loads((out / "summary.json").read_text())
    assert data["complete"] and data["counts"]["failed"] == 2
    res = json.loads((out / "sub" / "plain.result.json").read_text())
    assert len(res["objects"][0]["result"]["faces"]) == 18
    # quad meshes are split with a warning that reaches the summary
    q = next(r for r in data["files"] if r["file"].endswith("quad.obj"))
    assert any("quad" in w for w in q["warnings"])


def test_interrupted_batch_resumes(folder, tmp_path):
    out = tmp_path / "out"
    good = [str(folder / "good.3dm"), str(folder / "quads.3dm"), str(folder / "sub")]
    done = []

    def stop_after_first(row):
        done.append(row)
        raise KeyboardInterrupt  # what Ctrl-C does to the parent

    with pytest.raises(KeyboardInterrupt):
        run_batch(good, out, FAST_OPTS, workers=1, on_file=stop_after_first, progress=False)
    assert len(done) == 1
    first = out / done[0]["output"]
    assert first.exists()
    stamp = first.stat().st_mtime_ns
    partial = json.loads((out / "summary.json").read_text())
    assert not partial["complete"] and len(partial["files"]) == 1
    # the worker may finish the next file while the interrupt reaches it: an output that exists
    # is complete (writes are atomic), and it is skipped too
    finished = {p.relative_to(out).as_posix() for p in out.rglob("*.3dm")}
    rows = run_batch(good, out, FAST_OPTS, workers=1, progress=False)
    status = {r["output"]: r["status"] for r in rows}
    assert status[done[0]["output"]] == "skipped"
    assert {k for k, s in status.items() if s == "skipped"} == finished
    assert len(finished) < len(status)
    assert all(s in ("ok", "not converged") for k, s in status.items() if k != done[0]["output"])
    assert first.stat().st_mtime_ns == stamp  # not redone
    # the skipped row keeps the numbers of the run that made it
    skipped = next(r for r in rows if r["status"] == "skipped")
    assert skipped["faces"] == done[0]["faces"]
    assert not [p for p in out.rglob(".*") if p.is_file()]  # no temporary files
    # --force redoes everything
    rows = run_batch(good, out, FAST_OPTS, workers=2, force=True, progress=False)
    assert not [r for r in rows if r["status"] == "skipped"]
    assert first.stat().st_mtime_ns != stamp


def test_interrupted_write_leaves_no_output(folder, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    # the temporary file of a write that was killed: removed, and the file is done again
    (out / ".good.abcd1234.tmp.3dm").write_bytes(b"half")
    rows = run_batch([str(folder / "good.3dm")], out, FAST_OPTS, workers=1, progress=False)
    assert rows[0]["status"] in ("ok", "not converged")
    assert sorted(p.name for p in out.iterdir()) == ["good.3dm", "report.html", "summary.csv",
                                                     "summary.json"]


def test_files_and_globs_and_name_clashes(folder, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    other = tmp_path / "b"
    other.mkdir()
    V, T, _ = sheet(2)
    write_mesh(other / "plain.obj", V, T)
    jobs = plan_jobs(["in/sub/*.obj", str(other / "plain.obj")], tmp_path / "out")
    outs = sorted(j.output.name for j in jobs)
    assert outs == ["plain.3dm", "plain_2.3dm", "quad.3dm"]
    assert plan_jobs(["in/sub/*.obj", str(other / "plain.obj")], tmp_path / "out")[0].output == jobs[0].output
    jobs = plan_jobs(["in/nothing*.obj", "missing.3dm"], tmp_path / "out")
    assert [j.error for j in jobs] == ["the pattern matches no input files", "no such file or folder"]
    rc = main(["batch", "missing.3dm", "-o", "out", "-q"] + FAST)
    assert rc == EXIT_FAILED
    rows = read_csv(tmp_path / "out" / "summary.csv")
    assert rows["missing.3dm"]["status"] == "failed"


def test_output_folder_rules(folder, tmp_path):
    before = checksums(folder)
    with pytest.raises(BatchError, match="input folder"):
        run_batch([str(folder)], folder, FAST_OPTS)
    with pytest.raises(BatchError, match="input folder"):
        run_batch([str(folder / "sub")], folder, FAST_OPTS)
    assert main(["batch", str(folder), "-o", str(folder), "-q"]) == EXIT_BAD_INPUT
    assert main(["batch", str(folder), "-o", str(tmp_path / "o"), "-q", "--tolerance", "-3"]) == EXIT_BAD_INPUT
    assert main(["batch", str(folder), "-o", str(tmp_path / "o"), "-q", "--workers", "0"]) == EXIT_BAD_INPUT
    assert checksums(folder) == before
    assert not (tmp_path / "o").exists()
    # an output folder inside an input folder is allowed and never read as input
    inner = folder / "sub" / "results"
    rows = run_batch([str(folder / "sub")], inner, FAST_OPTS, workers=2, progress=False)
    assert len(rows) == 2
    rows = run_batch([str(folder / "sub")], inner, FAST_OPTS, workers=2, progress=False)
    assert len(rows) == 2 and all(r["status"] == "skipped" for r in rows)
    # an output that would land on an input file is refused
    V, T, _ = sheet(2)
    write_mesh(tmp_path / "x.obj", V, T)
    jobs = plan_jobs([str(tmp_path / "x.obj")], tmp_path, fmt="same")
    assert "overwrite an input" in jobs[0].error


def _slow_engine(vertices, faces, **kw):  # ignores time_limit and cancel: a hung engine
    import time
    time.sleep(120)


def _crashing_engine(vertices, faces, **kw):
    if len(faces) == 8:  # the small file brings its worker down
        os._exit(1)
    return _real_discretize(vertices, faces, **kw)


_real_discretize = None


@pytest.mark.skipif(not FORK, reason="needs fork to pass a patched engine to the workers")
def test_hung_engine_is_stopped_by_the_worker_guard(tmp_path, monkeypatch):
    import time

    from equiclass.core import pipeline
    V, T, _ = sheet(2)
    write_mesh(tmp_path / "a.obj", V, T)
    monkeypatch.setattr(pipeline, "discretize", _slow_engine)
    t0 = time.monotonic()
    rows = run_batch([str(tmp_path / "a.obj")], tmp_path / "out", dict(FAST_OPTS, time_limit=0.5),
                     workers=1, progress=False, grace=1.0)
    assert time.monotonic() - t0 < 30
    assert rows[0]["status"] == "failed" and "time limit" in rows[0]["reason"]
    assert not (tmp_path / "out" / "a.3dm").exists()


@pytest.mark.skipif(not FORK, reason="needs fork to pass a patched engine to the workers")
def test_a_crashing_file_does_not_stop_the_others(tmp_path, monkeypatch):
    global _real_discretize
    from equiclass.core import pipeline
    _real_discretize = pipeline.discretize
    write_mesh(tmp_path / "small.obj", *sheet(2)[:2])
    write_mesh(tmp_path / "big.obj", *sheet(3)[:2])
    write_mesh(tmp_path / "big2.obj", *sheet(3, shift=0.5)[:2])
    monkeypatch.setattr(pipeline, "discretize", _crashing_engine)
    rows = run_batch([str(tmp_path)], tmp_path / "out", FAST_OPTS, workers=2, progress=False)
    st = {Path(r["file"]).name: r for r in rows}
    assert st["small.obj"]["status"] == "failed" and "crashed" in st["small.obj"]["reason"]
    assert st["big.obj"]["status"] in ("ok", "not converged")
    assert st["big2.obj"]["status"] in ("ok", "not converged")


@pytest.mark.skipif(os.name != "posix" or not FORK, reason="sends SIGTERM; slowed engine needs fork")
def test_killed_batch_resumes(tmp_path):
    """A real interruption: the batch process is sent SIGTERM after its first output appears."""
    import signal
    import subprocess
    import sys
    import time
    d = tmp_path / "in"
    d.mkdir()
    for i in range(4):
        write_mesh(d / f"s{i}.obj", *sheet(3, shift=0.3 * i)[:2])
    out = tmp_path / "out"
    # every file takes at least a second: the engine is slowed down in the batch process (and so
    # in its forked workers)
    args = ["batch", str(d), "-o", str(out), "--workers", "1", "-q"] + FAST
    code = ("import sys, time\n"
            "import equiclass.core.pipeline as p\n"
            "real = p.discretize\n"
            "def slow(*a, **k):\n"
            "    time.sleep(1.0)\n"
            "    return real(*a, **k)\n"
            "p.discretize = slow\n"
            "from equiclass.cli import main\n"
            f"sys.exit(main({args!r}))\n")
    cmd = [sys.executable, "-c", code]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    t0 = time.monotonic()
    # the summary is written after each finished file: then the next file is running
    while not (out / "summary.json").exists() and time.monotonic() - t0 < 60 and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    done = sorted(p.name for p in out.glob("s*.3dm"))
    assert 1 <= len(done) < 4
    stamps = {n: (out / n).stat().st_mtime_ns for n in done}
    assert not [p for p in out.rglob(".*") if p.is_file()]  # no temporary files, no markers
    assert not json.loads((out / "summary.json").read_text())["complete"]
    rows = run_batch([str(d)], out, FAST_OPTS, workers=2, progress=False)
    status = {r["output"]: r["status"] for r in rows}
    assert all(status[n] == "skipped" for n in done)
    assert all(s != "skipped" and s != "failed" for n, s in status.items() if n not in done)
    assert {n: (out / n).stat().st_mtime_ns for n in done} == stamps
    assert len(list(out.glob("s*.3dm"))) == 4


@pytest.mark.parametrize("polygons", [False, True])
def test_the_polygon_kernels_are_compiled_once_before_the_workers_when_a_file_needs_them(
        polygons, monkeypatch):
    from equiclass.batch import local
    from equiclass.core import backend, kernels, polykernels
    calls = []
    monkeypatch.setattr(backend, "COMPILED", True)
    monkeypatch.setattr(kernels, "ensure_compiled", lambda *a, **k: calls.append("triangles"))
    monkeypatch.setattr(polykernels, "on_disk", lambda: False)
    monkeypatch.setattr(polykernels, "warm_up", lambda: calls.append("polygons"))
    payload = {"a": {"options": {"polygons": False}}, "b": {"options": {"polygons": polygons}}}
    local.compile_ahead(payload)
    assert calls == (["triangles", "polygons"] if polygons else ["triangles"])
    monkeypatch.setattr(polykernels, "on_disk", lambda: True)     # in the cache: only loaded
    calls.clear()
    local.compile_ahead(payload)
    assert calls == ["triangles"]


def test_batch_outputs_are_the_engines_answer_and_hold_the_tolerance(tmp_path, moving_mesh):
    """Checked against a computation of its own: each written .3dm's panels mesh (from a .3dm and
    from an .obj, solved in the batch's worker processes) is what discretize returns for the mesh
    the file holds at the same options, it moved, and every face fits its class's outline within
    the tolerance."""
    V, F = moving_mesh
    d = tmp_path / "in"
    d.mkdir()
    write_3dm(d / "roof.3dm", {"roof": (V, F)})
    write_mesh(d / "shell.obj", V, F)
    out = tmp_path / "out"
    rc = main(["batch", str(d), "-o", str(out), "--workers", "2", "--tolerance", str(MOVING_TOLERANCE),
               "--max-classes", str(MOVING_MAX_CLASSES)])
    assert rc == 0
    for path, name, (Vf, Ff) in ((out / "roof.3dm", "roof", (V, F)),
                                 (out / "shell.3dm", "shell", read_mesh(d / "shell.obj")[:2])):
        X, Fo, labels, outlines, counts, max_gap = written_panels_answer(path, name)
        assert np.array_equal(Fo, Ff)
        ref = equiclass.discretize(Vf, Ff, tolerance=MOVING_TOLERANCE, max_classes=MOVING_MAX_CLASSES)
        check_answer(Vf, Ff, X, labels, outlines, tolerance=MOVING_TOLERANCE / 100 * diagonal(Vf),
                     reference=ref.vertices, counts=counts, max_gap=max_gap)
