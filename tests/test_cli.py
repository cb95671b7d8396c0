"""``equiclass discretize`` and ``equiclass demo`` on the command line: exit codes, the result JSON
of DESIGN.md, output meshes read back, the input left alone."""
from __future__ import annotations

import colorsys
import hashlib
import io
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

# imported at collection, not first inside a test's captured output: Progress binds the
# sys.stderr of its import as a default argument (see test_progress_bar_writes_to_current_stderr)
from equiclass.cli import EXIT_BAD_INPUT, EXIT_NOT_CONVERGED, EXIT_OK, demo_cmd, discretize_cmd, main  # noqa: F401
from equiclass.core import examples
from equiclass.io.meshfile import read_mesh, write_mesh

DESIGN_TOP = {"vertices", "faces", "labels", "classes", "panels", "stats"}
# documented in equiclass.core.result.result_to_json, beyond DESIGN.md's example
DOCUMENTED_EXTRA_TOP = {"mirrored", "gaps", "warnings"}
DESIGN_CLASS = {"id", "edge_lengths", "outline", "count", "mirrored"}
DESIGN_STATS = {"tolerance", "max_gap", "mean_gap", "max_deviation", "mean_deviation",
                "bbox_diagonal", "iterations", "converged", "seconds", "history"}


def sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def strict_json(path: Path):
    """Load JSON refusing NaN / Infinity (not JSON)."""
    def bad(c):
        raise ValueError(f"non-JSON constant {c}")
    return json.loads(Path(path).read_text(encoding="utf-8"), parse_constant=bad)


@pytest.fixture
def mesh(tmp_path):
    """A small tensile membrane (128 faces, all different) as an .obj file."""
    V, F = examples.tensile_grid(8)
    p = tmp_path / "mesh.obj"
    write_mesh(p, V, F)
    return p


def check_result_json(data, V_in, F_in):
    assert set(data) == DESIGN_TOP | DOCUMENTED_EXTRA_TOP, set(data) ^ (DESIGN_TOP | DOCUMENTED_EXTRA_TOP)
    V = np.asarray(data["vertices"], float)
    F = np.asarray(data["faces"])
    m = len(F_in)
    assert V.shape == V_in.shape and np.array_equal(F, F_in)
    labels = data["labels"]
    assert len(labels) == m and all(isinstance(l, int) for l in labels)
    classes = data["classes"]
    assert [c["id"] for c in classes] == list(range(len(classes)))
    for c in classes:
        assert set(c) == DESIGN_CLASS or set(c) == DESIGN_CLASS | {"custom"}
        o = np.asarray(c["outline"], float)
        assert o.shape == (3, 2) and o[0].tolist() == [0, 0] and o[1, 1] == 0 and o[2, 1] > 0
        assert np.allclose(c["edge_lengths"], np.linalg.norm(o[[1, 2, 0]] - o, axis=1))
        assert isinstance(c["count"], int) and isinstance(c["mirrored"], int)
        assert 0 <= c["mirrored"] <= c["count"]
    assert np.bincount(labels, minlength=len(classes)).tolist() == [c["count"] for c in classes]
    panels = np.asarray(data["panels"], float)
    assert panels.shape == (m, 3, 3)
    s = data["stats"]
    assert DESIGN_STATS <= set(s), DESIGN_STATS - set(s)
    for k in ("tolerance", "max_gap", "mean_gap", "max_deviation", "mean_deviation",
              "bbox_diagonal", "seconds"):
        assert isinstance(s[k], float) and math.isfinite(s[k]), k
    assert isinstance(s["iterations"], int) and isinstance(s["converged"], bool)
    assert all(len(h) == 3 for h in s["history"])
    diag = float(np.linalg.norm(V_in.max(0) - V_in.min(0)))
    assert s["bbox_diagonal"] == pytest.approx(diag)
    # the panel gaps are visible: max vertex distance between each face and its panel
    gaps = np.linalg.norm(panels - V[F], axis=2).max(1)
    assert s["max_gap"] == pytest.approx(gaps.max(), rel=1e-6, abs=1e-12)
    assert s["converged"] == (s["max_gap"] <= s["tolerance"] * (1 + 1e-9))
    return s


# ---------------------------------------------------------------------------------------------
# the documented line

def test_documented_line_works(mesh, tmp_path, capsys):
    before = sha(mesh)
    out = tmp_path / "result.json"
    code = main(["discretize", str(mesh), "--tolerance", "0.05", "--json", str(out)])
    assert code == EXIT_OK
    V, F, _ = read_mesh(mesh)
    s = check_result_json(strict_json(out), V, F)
    assert s["converged"] is True
    assert s["tolerance"] == pytest.approx(0.05 / 100 * s["bbox_diagonal"])
    assert sha(mesh) == before                      # the input is never touched
    printed = capsys.readouterr().out
    assert "converged" in printed and "yes" in printed   # the summary table


def test_output_meshes_written_and_read_back(mesh, tmp_path):
    before = sha(mesh)
    js = tmp_path / "r.json"
    for suffix in (".obj", ".ply"):
        out = tmp_path / f"out{suffix}"
        code = main(["discretize", str(mesh), "-o", str(out), "--json", str(js),
                     "--tolerance", "0.1", "-q"])
        assert code == EXIT_OK
        data = strict_json(js)
        V, F, info = read_mesh(out)
        assert np.array_equal(F, np.asarray(data["faces"]))
        assert np.array_equal(V, np.asarray(data["vertices"], float))   # full precision
        Vin, Fin, _ = read_mesh(mesh)
        assert np.array_equal(F, Fin)
        assert not np.array_equal(V, Vin)          # the vertices did move
    assert sha(mesh) == before


def test_output_only_without_json(mesh, tmp_path):
    out = tmp_path / "only.obj"
    assert main(["discretize", str(mesh), "-o", str(out), "--tolerance", "0.1", "-q"]) == EXIT_OK
    V, F, _ = read_mesh(out)
    assert F.shape == (128, 3)
    # the class of each face is kept in the file (OBJ groups)
    assert "g C00" in out.read_text()


def test_quiet_prints_nothing(mesh, tmp_path, capsys):
    assert main(["discretize", str(mesh), "--json", str(tmp_path / "q.json"), "-q",
                 "--tolerance", "0.1"]) == EXIT_OK
    cap = capsys.readouterr()
    assert cap.out == "" and cap.err == ""


def test_not_converged_exit_code_and_results_still_written(mesh, tmp_path):
    js, out = tmp_path / "nc.json", tmp_path / "nc.obj"
    code = main(["discretize", str(mesh), "-o", str(out), "--json", str(js), "-q",
                 "--tolerance", "0.00001", "--max-classes", "2", "--time-limit", "3"])
    assert code == EXIT_NOT_CONVERGED == 3
    V, F, _ = read_mesh(mesh)
    s = check_result_json(strict_json(js), V, F)
    assert s["converged"] is False and s["max_gap"] > s["tolerance"]
    assert read_mesh(out)[1].shape == F.shape
    assert any("tolerance not reached" in w for w in strict_json(js)["warnings"])


def test_option_flags_reach_the_engine(mesh, tmp_path):
    js = tmp_path / "o.json"
    V, F, _ = read_mesh(mesh)
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    code = main(["discretize", str(mesh), "--json", str(js), "-q", "--tolerance-abs",
                 repr(0.001 * diag), "--oriented", "--fixed", "20", "30", "--max-classes", "50",
                 "--time-limit", "30"])
    assert code == EXIT_OK
    data = strict_json(js)
    assert data["stats"]["tolerance"] == pytest.approx(0.001 * diag)
    assert all(c["mirrored"] == 0 for c in data["classes"])
    assert data["stats"]["oriented"] is True
    Vout = np.asarray(data["vertices"])
    assert np.array_equal(Vout[[20, 30]], V[[20, 30]])


def test_fixed_points_flag(mesh, tmp_path):
    js = tmp_path / "p.json"
    V, F, _ = read_mesh(mesh)
    pt = ",".join(repr(float(c)) for c in V[40])
    assert main(["discretize", str(mesh), "--json", str(js), "-q", "--tolerance", "0.1",
                 "--fixed", pt]) == EXIT_OK
    assert np.array_equal(np.asarray(strict_json(js)["vertices"])[40], V[40])


def test_quads_split_with_a_warning_or_refused(tmp_path, capsys):
    s = np.linspace(0, 1, 5)
    x, y = np.meshgrid(s, s, indexing="ij")
    V = np.stack([x, y, 0.2 * x * x], -1).reshape(-1, 3)
    idx = np.arange(25).reshape(5, 5)
    Q = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
    p = tmp_path / "quads.obj"
    write_mesh(p, V, Q)
    js = tmp_path / "quads.json"
    code = main(["discretize", str(p), "--json", str(js), "--tolerance", "0.5"])
    assert code == EXIT_OK
    assert len(strict_json(js)["faces"]) == 32
    assert "quad" in capsys.readouterr().err
    code = main(["discretize", str(p), "--json", str(js), "--refuse-quads"])
    assert code == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "not triangles" in err


# ---------------------------------------------------------------------------------------------
# bad input: exit 2 and a message

def bad(argv, capsys, *phrases):
    code = main(argv)
    err = capsys.readouterr().err
    assert code == EXIT_BAD_INPUT == 2, (code, err)
    for p in phrases:
        assert p in err, (p, err)
    return err


def test_missing_input_file(tmp_path, capsys):
    bad(["discretize", str(tmp_path / "nope.obj"), "--json", str(tmp_path / "r.json")], capsys,
        "does not exist")
    assert not (tmp_path / "r.json").exists()


def test_neither_output_nor_json(mesh, capsys):
    bad(["discretize", str(mesh)], capsys, "-o", "--json")


def test_output_equal_to_input_refused(mesh, capsys):
    before = sha(mesh)
    bad(["discretize", str(mesh), "-o", str(mesh)], capsys, "refusing to write over the input")
    assert sha(mesh) == before
    # also through another name of the same file
    other = mesh.parent / "link.obj"
    other.symlink_to(mesh)
    bad(["discretize", str(mesh), "--json", str(other)], capsys, "refusing to write over the input")
    assert sha(mesh) == before


@pytest.mark.parametrize("flags,phrase", [
    (["--tolerance", "-1"], "tolerance must be > 0"),
    (["--tolerance", "abc"], "tolerance must be a number"),
    (["--classes", "5", "--max-classes", "2"], "classes (5) must be <= max_classes (2)"),
    (["--time-limit", "0"], "time_limit must be > 0"),
    (["--fixed", "99999"], "fixed vertex indices must be < 81"),
])
def test_bad_options(mesh, tmp_path, capsys, flags, phrase):
    js = tmp_path / "bad.json"
    bad(["discretize", str(mesh), "--json", str(js)] + flags, capsys, phrase)
    assert not js.exists()


def test_unknown_flag_is_a_usage_error(mesh, tmp_path):
    with pytest.raises(SystemExit) as ei:
        main(["discretize", str(mesh), "--json", str(tmp_path / "x.json"), "--colour", "red"])
    assert ei.value.code == 2


@pytest.mark.parametrize("kind", ["nan", "index", "zero_area", "non_manifold", "moebius", "empty"])
def test_bad_meshes(tmp_path, capsys, kind):
    p = tmp_path / f"{kind}.obj"
    if kind == "nan":
        text = "v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n"
    elif kind == "index":
        text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n"
    elif kind == "zero_area":
        text = "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 0 1 0\nf 1 2 4\nf 1 3 2\n"
    elif kind == "non_manifold":
        text = "".join(f"v {a} {b} {c}\n" for a, b, c in
                       [[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1]])
        text += "f 1 2 3\nf 2 1 4\nf 1 2 5\n"
    elif kind == "moebius":
        from test_core_validation import moebius
        Vm, Fm = moebius()
        text = "".join(f"v {float(a)!r} {float(b)!r} {float(c)!r}\n" for a, b, c in Vm)
        text += "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in Fm)
    else:
        text = "# nothing here\n"
    p.write_text(text)
    before = sha(p)
    js = tmp_path / "r.json"
    err = bad(["discretize", str(p), "--json", str(js)], capsys, "error")
    assert p.name in err
    assert not js.exists()
    assert sha(p) == before
    words = {"nan": "NaN", "index": "outside", "zero_area": "zero area",
             "non_manifold": "more than two faces", "moebius": "orientable", "empty": ""}
    assert words[kind] in err


@pytest.mark.parametrize("which", ["-o", "--json"])
def test_output_folder_missing_is_bad_input(mesh, tmp_path, capsys, which):
    target = tmp_path / "no_such_dir" / ("out.obj" if which == "-o" else "r.json")
    code = main(["discretize", str(mesh), which, str(target), "--tolerance", "0.1", "-q"])
    err = capsys.readouterr().err
    assert code == EXIT_BAD_INPUT, (code, err)
    assert "no_such_dir" in err and "does not exist" in err
    assert not target.parent.exists()


@pytest.mark.parametrize("which", ["missing_folder", "unknown_suffix", "json_missing_folder"])
def test_bad_output_refused_before_the_run(mesh, tmp_path, capsys, monkeypatch, which):
    """A bad output path is bad input: said at once, not after a long run."""
    import equiclass

    def no_run(*a, **k):
        raise AssertionError("discretize ran although the output cannot be written")
    monkeypatch.setattr(equiclass, "discretize", no_run)
    argv = {"missing_folder": ["-o", str(tmp_path / "no_such_dir" / "out.obj")],
            "unknown_suffix": ["-o", str(tmp_path / "out.xyz")],
            "json_missing_folder": ["--json", str(tmp_path / "no_such_dir" / "r.json")]}[which]
    code = main(["discretize", str(mesh), "-q"] + argv)
    capsys.readouterr()
    assert code == EXIT_BAD_INPUT


def test_preview_png(mesh, tmp_path):
    pytest.importorskip("matplotlib")
    png = tmp_path / "p.png"
    assert main(["discretize", str(mesh), "--json", str(tmp_path / "r.json"), "--preview", str(png),
                 "--tolerance", "0.1", "-q"]) == EXIT_OK
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_unknown_input_format(tmp_path, capsys):
    p = tmp_path / "mesh.xyz"
    p.write_text("1 2 3\n")
    bad(["discretize", str(p), "--json", str(tmp_path / "r.json")], capsys, "unknown input format")


def test_no_command_prints_help(capsys):
    assert main([]) == EXIT_BAD_INPUT
    assert "discretize" in capsys.readouterr().out


def test_progress_bar_writes_to_current_stderr(monkeypatch):
    """On a terminal the progress bar goes to the sys.stderr of the moment, like every other
    message (not to whatever sys.stderr was when the module was imported)."""
    class Terminal(io.StringIO):
        def isatty(self):
            return True
    term = Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    bar = discretize_cmd.Progress(True)
    bar({"iteration": 3, "classes": 2, "max_gap": 0.5, "tolerance": 0.1})
    bar.done()
    text = term.getvalue()
    assert "iter" in text and "classes" in text and "max gap" in text
    quiet = discretize_cmd.Progress(False)
    quiet({"iteration": 4, "classes": 2, "max_gap": 0.5, "tolerance": 0.1})
    assert term.getvalue() == text


# ---------------------------------------------------------------------------------------------
# a real process

def test_python_m_equiclass_subprocess(mesh, tmp_path):
    before = sha(mesh)
    js = tmp_path / "sub.json"
    proc = subprocess.run([sys.executable, "-m", "equiclass", "discretize", str(mesh),
                           "--tolerance", "0.05", "--json", str(js)],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    V, F, _ = read_mesh(mesh)
    s = check_result_json(strict_json(js), V, F)
    assert s["converged"] is True
    assert "converged" in proc.stdout
    assert sha(mesh) == before
    # another process, the same result to the last bit
    from equiclass import discretize
    r = discretize(V, F, tolerance=0.05)
    data = strict_json(js)
    assert np.array_equal(np.asarray(data["vertices"]), r.vertices)
    assert data["labels"] == r.labels.tolist()
    proc = subprocess.run([sys.executable, "-m", "equiclass", "discretize", str(mesh)],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2 and "error" in proc.stderr


# ---------------------------------------------------------------------------------------------
# the demo

def test_demo_writes_its_files(tmp_path, capsys):
    out = tmp_path / "demo"
    code = main(["demo", "--out", str(out)])
    assert code == EXIT_OK
    for name in ("membrane.obj", "membrane_panels.obj", "result.json"):
        assert (out / name).is_file(), name
    V, F, _ = read_mesh(out / "membrane.obj")
    data = strict_json(out / "result.json")
    s = check_result_json(data, V, F)
    assert s["converged"] is True
    Vp, Fp, _ = read_mesh(out / "membrane_panels.obj")
    assert np.array_equal(Fp, F) and np.array_equal(Vp, np.asarray(data["vertices"]))
    printed = capsys.readouterr().out
    assert "membrane" in printed and "C00" in printed


def test_demo_draws_its_panels_without_matplotlib(tmp_path):
    """Without the plot extra the demo still writes a picture (the batch report's SVG, one
    path per face, one fill per class), says which file to open, and that preview.png needs
    equiclass[plot]."""
    out = tmp_path / "demo"
    code = ("import sys\nsys.modules['matplotlib'] = None   # as if equiclass[plot] were missing\n"
            "from equiclass.cli import main\n"
            f"sys.exit(main(['demo', '--out', {str(out)!r}]))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600,
                       cwd=tmp_path)
    assert p.returncode == EXIT_OK, p.stderr
    svg = out / "membrane.svg"
    assert svg.is_file() and not (out / "preview.png").exists()
    assert "equiclass[plot]" in p.stderr and "preview.png" in p.stderr
    assert f"open {svg}" in p.stdout.replace(str(tmp_path / "demo"), str(out))
    text = svg.read_text(encoding="utf-8")
    assert text.startswith("<svg") and text.endswith("</svg>")
    data = strict_json(out / "result.json")
    fills = re.findall(r'<path d="M[^"]+Z" fill="(#[0-9a-f]{6})"/>', text)
    assert len(fills) == len(data["faces"])
    # shaded by the normal (every channel scaled alike): a class has one hue, classes differ
    hues = sorted(colorsys.rgb_to_hsv(*(int(f[i:i + 2], 16) / 255 for i in (1, 3, 5)))[0]
                  for f in fills)
    groups = 1 + sum(b - a > 0.02 for a, b in zip(hues, hues[1:]))
    assert groups == len(data["classes"]) >= 2
