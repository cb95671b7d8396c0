"""``equiclass batch --scheduler``: the files run on a real Dask cluster (``dask scheduler`` and
``dask worker`` subprocesses on 127.0.0.1), read and written by the client."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rhino3dm

pytest.importorskip("distributed")

from cluster_support import dask_cluster, unused_address  # noqa: E402
from equiclass.batch import (  # noqa: E402
    BatchError,
    cluster,  # noqa: E402
    run_batch,
)
from equiclass.cli import EXIT_BAD_INPUT, EXIT_FAILED, main  # noqa: E402
from equiclass.io import rhino as R  # noqa: E402
from equiclass.io.meshfile import write_mesh  # noqa: E402
from test_batch import FAST, FAST_OPTS, checksums, read_csv, sheet, write_3dm  # noqa: E402

pytestmark = pytest.mark.skipif(os.name != "posix", reason="starts and kills dask processes")

# every file takes about SLOW_S seconds (a tolerance the engine works at until its time limit);
# written as .obj (quick to write whatever the number of classes)
SLOW_S = 1.5
SLOW_OPTS = {"tolerance": 0.001, "max_classes": 200, "time_limit": SLOW_S}


@pytest.fixture(scope="module")
def dask2(tmp_path_factory):
    with dask_cluster(tmp_path_factory.mktemp("dask2")) as c:
        yield c


def _sorted_edges(P):
    """(m, 3) sorted side lengths of the (m, 3, 3) triangles P."""
    return np.sort(np.linalg.norm(P[:, [1, 2, 0]] - P, axis=2), axis=1)


def _certify(out_3dm: Path, result_json: Path, name: str):
    """Read an output back and check it from the files alone: the panels mesh of the .3dm is
    the result's mesh, and every face matches its class's sides to within twice the reported
    max gap (a matched edge differs by at most 2 x the vertex gap)."""
    f = rhino3dm.File3dm.Read(str(out_3dm))
    idx = [i for i, lay in enumerate(f.Layers) if lay.FullPath == f"{name}::panels"]
    objs = [o for o in f.Objects if o.Attributes.LayerIndex in idx]
    assert len(objs) == 1
    V, F = R.mesh_to_arrays(objs[0].Geometry)[:2]
    res = next(o["result"] for o in json.loads(result_json.read_text())["objects"]
               if o["name"] == name)
    assert np.allclose(V, res["vertices"]) and np.array_equal(F, res["faces"])
    sides = np.array([c["edge_lengths"] for c in res["classes"]])[res["labels"]]
    gap = res["stats"]["max_gap"]
    assert np.abs(_sorted_edges(V[F]) - np.sort(sides, axis=1)).max() <= 2 * gap + 1e-9
    return res


def test_batch_on_a_scheduler_and_two_workers(dask2, tmp_path, capsys):
    d = tmp_path / "in"
    (d / "sub").mkdir(parents=True)
    V, T, _ = sheet(4, amp=1.0)
    write_3dm(d / "roof.3dm", {"roof": (V, T), "wall": sheet(2, shift=1.0)[:2]})
    write_3dm(d / "sub" / "canopy.3dm", {"canopy": sheet(3, shift=0.7)[:2]})
    write_mesh(d / "plain.obj", V * 1000 + 1e5, T)
    write_mesh(d / "sub" / "dome.obj", *sheet(3, amp=2.0)[:2])
    (d / "corrupt.3dm").write_bytes((d / "roof.3dm").read_bytes()[:1500])
    before = checksums(d)
    out = tmp_path / "out"
    rc = main(["batch", str(d), "-o", str(out), "--scheduler", dask2.address, "--json"] + FAST)
    text = capsys.readouterr().out
    assert rc == EXIT_FAILED, text
    assert checksums(d) == before  # inputs byte-identical, nothing written next to them
    rows = {Path(k).name: v for k, v in read_csv(out / "summary.csv").items()}
    assert set(rows) == {"roof.3dm", "canopy.3dm", "plain.obj", "dome.obj", "corrupt.3dm"}
    assert rows["corrupt.3dm"]["status"] == "failed"
    assert "cannot read" in rows["corrupt.3dm"]["reason"]
    for src, out_3dm, names in (("roof.3dm", "roof.3dm", ["roof", "wall"]),
                                ("canopy.3dm", "sub/canopy.3dm", ["canopy"]),
                                ("plain.obj", "plain.3dm", ["plain"]),
                                ("dome.obj", "sub/dome.3dm", ["dome"])):
        assert rows[src]["status"] == "ok", rows[src]
        for n in names:
            res = _certify(out / out_3dm, out / out_3dm.replace(".3dm", ".result.json"), n)
            assert res["stats"]["max_gap"] <= res["stats"]["tolerance"]
    data = json.loads((out / "summary.json").read_text())
    assert data["complete"] and data["counts"] == {"ok": 4, "not converged": 0, "skipped": 0,
                                                   "failed": 1}
    ran_on = {w for r in data["files"] for w in r.get("workers", [])}
    assert ran_on == {dask2.worker_address(0), dask2.worker_address(1)}  # both workers worked
    assert not [p for p in out.rglob(".*") if p.is_file()]  # no temporary files
    report = (out / "report.html").read_text()
    assert report.count("<img ") == 4 and "corrupt.3dm" in report


def test_workers_with_another_equiclass_version_are_refused(dask2):
    from distributed import Client
    with Client(dask2.address, timeout=10) as c:
        assert set(cluster.check_versions(c).values()) == {cluster.client_version()}
        with pytest.raises(cluster.ClusterError) as e:
            cluster.check_versions(c, expected="0.0.1")
    msg = str(e.value)
    assert "same equiclass version" in msg and "pip install equiclass==0.0.1" in msg
    assert dask2.worker_address(0) in msg and dask2.worker_address(1) in msg


def test_unusable_scheduler_addresses_are_bad_input(tmp_path, capsys):
    write_mesh(tmp_path / "a.obj", *sheet(2)[:2])
    for bad in ("local:0", "8786", "http://127.0.0.1:8786"):
        assert main(["batch", str(tmp_path / "a.obj"), "-o", str(tmp_path / "o"),
                     "--scheduler", bad]) == EXIT_BAD_INPUT
        assert "tcp://HOST:PORT" in capsys.readouterr().err or bad == "local:0"
    t0 = time.monotonic()
    with pytest.raises(BatchError, match="cannot reach the Dask scheduler"):
        run_batch([str(tmp_path / "a.obj")], tmp_path / "o", FAST_OPTS,
                  scheduler=f"tcp://{unused_address()}", cluster_options={"timeout": 2})
    assert time.monotonic() - t0 < 30
    assert not (tmp_path / "o").exists()  # nothing was started


def _slow_files(d: Path, n: int):
    d.mkdir(parents=True)
    for i in range(n):
        write_mesh(d / f"s{i}.obj", *sheet(8, amp=2.0, shift=0.3 * i)[:2])


def test_killing_a_worker_mid_file_loses_nothing(tmp_path):
    d = tmp_path / "in"
    _slow_files(d, 3)
    write_mesh(d / "a_quick.obj", *sheet(2, amp=0.0)[:2])  # congruent already: done at once
    out = tmp_path / "out"
    from distributed import Client
    with dask_cluster(tmp_path, 2) as c, Client(c.address, timeout=30) as watcher:
        killed = []

        def executing(worker) -> int:
            return watcher.run(lambda dask_worker: len(dask_worker.state.executing),
                               workers=[worker])[worker]

        def kill_the_other_worker(row):
            # the quick file is done at once; the other worker is killed once it runs a slow file
            if not killed and row.get("workers"):
                victim = next(w for _, w in c.workers if w != row["workers"][-1])
                deadline = time.monotonic() + 60
                while not executing(victim):
                    assert time.monotonic() < deadline, "the other worker never started a file"
                    time.sleep(0.02)
                c.kill_worker(victim)
                killed.append(victim)
        rows = run_batch([str(d)], out, SLOW_OPTS, scheduler=c.address, progress=False,
                         on_file=kill_the_other_worker, fmt="obj")
    assert len(killed) == 1
    assert all(r["status"] in ("ok", "not converged") for r in rows), \
        [(r["file"], r["status"], r["reason"], r.get("workers")) for r in rows]
    assert sorted(p.name for p in out.glob("*.obj")) == ["a_quick.obj", "s0.obj", "s1.obj",
                                                         "s2.obj"]
    # the file that was running on the killed worker ran again on the other one
    redone = [r for r in rows if killed[0] in r.get("workers", [])[:-1]]
    assert len(redone) == 1 and redone[0]["workers"][-1] != killed[0], rows


def test_a_file_that_kills_every_worker_is_failed_and_the_others_complete(tmp_path):
    d = tmp_path / "in"
    d.mkdir()
    write_mesh(d / "killer.obj", *sheet(2)[:2])            # 8 faces: the preload crashes on it
    for i in range(3):
        write_mesh(d / f"good{i}.obj", *sheet(3, shift=0.2 * i)[:2])
    preload = tmp_path / "crash_on_8_faces.py"
    preload.write_text("import os\n"
                       "import equiclass.core.pipeline as p\n"
                       "real = getattr(p.discretize, 'real', p.discretize)  # once per process\n"
                       "def crashing(vertices, faces, **kw):\n"
                       "    if len(faces) == 8:\n"
                       "        os._exit(1)\n"
                       "    return real(vertices, faces, **kw)\n"
                       "crashing.real = real\n"
                       "p.discretize = crashing\n")
    out = tmp_path / "out"
    with dask_cluster(tmp_path, 2, nanny=True, preload=preload,
                      scheduler_env={"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "1"}) as c:
        # (a grace no run reaches: on a loaded machine the two deaths and the restarts took
        # longer than the 4 s limit and the default 15 s grace, and the file failed by time)
        rows = run_batch([str(d)], out, FAST_OPTS, scheduler=c.address, progress=False, grace=120)
    st = {Path(r["file"]).name: r for r in rows}
    assert st["killer.obj"]["status"] == "failed"
    assert "worker process died on this file 2 times" in st["killer.obj"]["reason"]
    for i in range(3):
        assert st[f"good{i}.obj"]["status"] in ("ok", "not converged"), st[f"good{i}.obj"]
    assert not (out / "killer.3dm").exists()


def test_an_interrupted_cluster_batch_resumes(dask2, tmp_path):
    """The client (``equiclass batch --scheduler``) is sent SIGTERM after its first file; the next
    run computes only the missing files."""
    d = tmp_path / "in"
    _slow_files(d, 6)
    out = tmp_path / "out"
    args = ["batch", str(d), "-o", str(out), "--scheduler", dask2.address, "-q",
            "--tolerance", "0.001", "--time-limit", str(SLOW_S), "--format", "obj"]
    proc = subprocess.Popen([sys.executable, "-m", "equiclass"] + args, cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        t0 = time.monotonic()
        while not (out / "summary.json").exists() and time.monotonic() - t0 < 60 \
                and proc.poll() is None:
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert proc.returncode == 130, err
    done = sorted(p.name for p in out.glob("s*.obj"))
    assert 1 <= len(done) < 6
    stamps = {n: (out / n).stat().st_mtime_ns for n in done}
    assert not json.loads((out / "summary.json").read_text())["complete"]
    assert not [p for p in out.rglob(".*") if p.is_file()]
    rows = run_batch([str(d)], out, SLOW_OPTS, scheduler=dask2.address, progress=False,
                     fmt="obj")
    status = {r["output"]: r["status"] for r in rows}
    assert all(status[n] == "skipped" for n in done)
    assert all(s in ("ok", "not converged") for n, s in status.items() if n not in done)
    assert {n: (out / n).stat().st_mtime_ns for n in done} == stamps
    assert len(list(out.glob("s*.obj"))) == 6
    assert (out / "report.html").read_text().count("<img ") == 6  # skipped ones keep pictures
