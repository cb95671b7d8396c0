"""Mesh files: .obj, .ply (ASCII, binary little and big endian), .off, .stl (ASCII and binary).

``read_mesh`` returns plain arrays; it does not repair or judge the mesh (that is
:func:`equiclass.core.mesh.validate_mesh`'s job, which every entry point calls):

vertices : (n, 3) float64
faces    : (m, k) int64, k >= 3; polygons with fewer than k corners are padded with -1 at the end
           (the form ``validate_mesh`` accepts); all-triangle files give (m, 3)
info     : dict with "format", "binary", "n_vertices", "n_faces", "n_triangles", "n_polygons"
           (faces with more than 3 corners), "merged_vertices" (STL), "warnings" (list of str)

``write_mesh`` writes atomically (a temporary file in the same folder, then ``os.replace``), so a
reader never sees half a file and an interrupted write leaves the old file (or none) in place; it
refuses to write over any of the paths given as ``inputs``.
"""
from __future__ import annotations

import os
import re
import struct
from pathlib import Path
from typing import Any, Iterable, Optional, Sequence

import numpy as np

from ..files import atomic_write, same_file, write_text

__all__ = ["read_mesh", "write_mesh", "MeshFileError", "atomic_write", "MESH_SUFFIXES",
           "same_file", "write_text"]

MESH_SUFFIXES = (".obj", ".ply", ".off", ".stl")


class MeshFileError(ValueError):
    """A mesh file cannot be read or written: unknown format, malformed content, I/O problem."""

    def __init__(self, path: Any, message: str):
        self.path = str(path)
        super().__init__(f"{Path(self.path).name}: {message}")


# ---------------------------------------------------------------------------------------------
# helpers

def _pad_polygons(polys: list) -> np.ndarray:
    if not polys:
        return np.zeros((0, 3), np.int64)
    k = max(len(p) for p in polys)
    if all(len(p) == k for p in polys):
        return np.asarray(polys, dtype=np.int64).reshape(len(polys), k)
    out = np.full((len(polys), k), -1, np.int64)
    for i, p in enumerate(polys):
        out[i, :len(p)] = p
    return out


def _info(fmt: str, V: np.ndarray, F: np.ndarray, binary: bool = False, **extra) -> dict:
    corners = (F >= 0).sum(axis=1) if F.size else np.zeros(0, int)
    d = {"format": fmt, "binary": binary, "n_vertices": int(len(V)), "n_faces": int(len(F)),
         "n_triangles": int(np.sum(corners == 3)), "n_polygons": int(np.sum(corners > 3)),
         "merged_vertices": 0, "warnings": []}
    d.update(extra)
    return d


def _floats(tokens: Sequence[str], path, what: str) -> list:
    try:
        return [float(t) for t in tokens]
    except ValueError:
        raise MeshFileError(path, f"{what}: expected numbers, got {' '.join(tokens)!r}") from None


# ---------------------------------------------------------------------------------------------
# OBJ

def _read_obj(path: Path, data: bytes) -> tuple:
    text = data.decode("utf-8", "replace")
    text = re.sub(r"\\\r?\n", " ", text)  # line continuations
    verts: list = []
    polys: list = []
    n_lines = 0
    groups = set()
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        tok = line.split()
        key = tok[0]
        if key == "v":
            if len(tok) < 4:
                raise MeshFileError(path, f"line {lineno}: a vertex needs 3 coordinates: {raw.strip()!r}")
            verts.append(_floats(tok[1:4], path, f"line {lineno}"))
        elif key == "f":
            if len(tok) < 4:
                raise MeshFileError(path, f"line {lineno}: a face needs at least 3 vertices: "
                                          f"{raw.strip()!r}")
            nv = len(verts)
            p = []
            for t in tok[1:]:
                s = t.split("/", 1)[0]
                try:
                    i = int(s)
                except ValueError:
                    raise MeshFileError(path, f"line {lineno}: bad face vertex {t!r}") from None
                if i > 0:
                    p.append(i - 1)
                elif i < 0:  # relative to the vertices read so far
                    p.append(nv + i)
                else:
                    raise MeshFileError(path, f"line {lineno}: face index 0 (OBJ indices start at 1)")
                if p[-1] < 0:
                    raise MeshFileError(path, f"line {lineno}: face index {i} refers to no vertex")
            polys.append(p)
        elif key in ("l", "p"):
            n_lines += 1
        elif key in ("g", "o"):
            groups.add(" ".join(tok[1:]))
    V = np.asarray(verts, np.float64).reshape(-1, 3)
    F = _pad_polygons(polys)
    info = _info("obj", V, F)
    if n_lines:
        info["warnings"].append(f"ignored {n_lines} line/point elements")
    return V, F, info


def _write_obj(fh, V, F, labels, header):
    for h in header:
        fh.write(f"# {h}\n".encode())
    fh.write("".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in V.tolist()).encode())

    def face_lines(idx):
        return "".join("f " + " ".join(str(i + 1) for i in row if i >= 0) + "\n"
                       for row in F[idx].tolist())

    if labels is None:
        fh.write(face_lines(np.arange(len(F))).encode())
    else:
        # one group statement per run of equal labels: the face order of the file is kept
        starts = np.r_[0, np.nonzero(np.diff(labels))[0] + 1, len(F)]
        for a, b in zip(starts[:-1].tolist(), starts[1:].tolist()):
            fh.write(f"g C{int(labels[a]):02d}\n".encode())
            fh.write(face_lines(np.arange(a, b)).encode())


# ---------------------------------------------------------------------------------------------
# PLY

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def _ply_header(path: Path, data: bytes) -> tuple:
    if not data.startswith(b"ply"):
        raise MeshFileError(path, "not a PLY file (no 'ply' magic)")
    m = re.search(rb"end_header[ \t]*\r?\n", data)
    if not m:
        raise MeshFileError(path, "PLY header has no end_header")
    header = data[:m.start()].decode("ascii", "replace").splitlines()
    fmt = None
    elements: list = []
    for line in header[1:]:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            if len(tok) < 2 or tok[1] not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise MeshFileError(path, f"unknown PLY format {line.strip()!r}")
            fmt = tok[1]
        elif tok[0] == "element":
            try:
                elements.append({"name": tok[1], "count": int(tok[2]), "props": []})
            except (IndexError, ValueError):
                raise MeshFileError(path, f"bad PLY element line {line.strip()!r}") from None
        elif tok[0] == "property":
            if not elements:
                raise MeshFileError(path, "PLY property before any element")
            try:
                if tok[1] == "list":
                    prop = ("list", tok[4], _PLY_TYPES[tok[2]], _PLY_TYPES[tok[3]])
                else:
                    prop = ("scalar", tok[2], _PLY_TYPES[tok[1]], None)
            except (IndexError, KeyError):
                raise MeshFileError(path, f"bad PLY property line {line.strip()!r}") from None
            elements[-1]["props"].append(prop)
        else:
            raise MeshFileError(path, f"unexpected PLY header line {line.strip()!r}")
    if fmt is None:
        raise MeshFileError(path, "PLY header has no format line")
    for e in elements:
        if e["count"] < 0:
            raise MeshFileError(path, f"PLY element {e['name']} has a negative count")
    return fmt, elements, m.end()


def _ply_binary_element(path, buf: memoryview, pos: int, el: dict, endian: str, keep: bool):
    """Parse one binary element.  Returns (records, new_pos); records is a dict name -> array for
    scalar properties plus name -> list of lists for list properties (only when ``keep``)."""
    props, count = el["props"], el["count"]
    if all(p[0] == "scalar" for p in props):
        dt = np.dtype([(f"p{i}", endian + p[2]) for i, p in enumerate(props)])
        size = dt.itemsize * count
        if pos + size > len(buf):
            raise MeshFileError(path, f"PLY file ends inside element {el['name']}")
        rec = np.frombuffer(buf, dtype=dt, count=count, offset=pos) if count else np.zeros(0, dt)
        out = {p[1]: rec[f"p{i}"] for i, p in enumerate(props)} if keep else {}
        return out, pos + size
    # fast path: a single list property of constant length preceded/followed by scalars
    lists = [i for i, p in enumerate(props) if p[0] == "list"]
    if len(lists) == 1 and count:
        li = lists[0]
        pre = props[:li]
        cdt = np.dtype(endian + props[li][2])
        off = sum(np.dtype(p[2]).itemsize for p in pre)
        if pos + off + cdt.itemsize <= len(buf):
            k = int(np.frombuffer(buf, cdt, 1, pos + off)[0])
            fields = [(f"p{i}", endian + p[2]) for i, p in enumerate(pre)]
            fields += [("n", endian + props[li][2]), ("items", endian + props[li][3], (k,))]
            fields += [(f"p{i}", endian + p[2]) for i, p in enumerate(props) if i > li]
            dt = np.dtype(fields)
            if k >= 0 and pos + dt.itemsize * count <= len(buf):
                rec = np.frombuffer(buf, dtype=dt, count=count, offset=pos)
                if np.all(rec["n"] == k):
                    out = {}
                    if keep:
                        out = {p[1]: rec[f"p{i}"] for i, p in enumerate(props) if p[0] == "scalar"}
                        out[props[li][1]] = np.asarray(rec["items"]).reshape(count, k)
                    return out, pos + dt.itemsize * count
    # general path: record by record
    out = {p[1]: [] for p in props} if keep else {}
    fmts = [(p, struct.Struct(endian + np.dtype(p[2]).char),
             struct.Struct(endian + np.dtype(p[3]).char) if p[3] else None) for p in props]
    n = len(buf)
    try:
        for _ in range(count):
            for p, s, item in fmts:
                if p[0] == "scalar":
                    v = s.unpack_from(buf, pos)[0]
                    pos += s.size
                else:
                    k = int(s.unpack_from(buf, pos)[0])
                    pos += s.size
                    if k < 0 or pos + k * item.size > n:
                        raise MeshFileError(path, f"PLY list in element {el['name']} runs past "
                                                  "the end of the file")
                    v = struct.unpack_from(f"{endian}{k}{item.format[-1]}", buf, pos)
                    pos += k * item.size
                if keep:
                    out[p[1]].append(v)
    except struct.error:
        raise MeshFileError(path, f"PLY file ends inside element {el['name']}") from None
    return out, pos


def _ply_ascii(path, body: bytes, elements: list) -> dict:
    tokens = body.split()
    pos = 0
    found = {}
    nt = len(tokens)
    for el in elements:
        props, count = el["props"], el["count"]
        keep = el["name"] in ("vertex", "face")
        if all(p[0] == "scalar" for p in props):
            w = len(props)
            if pos + w * count > nt:
                raise MeshFileError(path, f"PLY file ends inside element {el['name']}")
            if keep:
                try:
                    block = np.asarray(tokens[pos:pos + w * count], dtype=np.float64).reshape(count, w)
                except ValueError:
                    raise MeshFileError(path, f"non-numeric value in PLY element {el['name']}") from None
                found[el["name"]] = {p[1]: block[:, i] for i, p in enumerate(props)}
            pos += w * count
            continue
        rec = {p[1]: [] for p in props}
        try:
            for _ in range(count):
                for p in props:
                    if p[0] == "scalar":
                        v = float(tokens[pos])
                        pos += 1
                    else:
                        k = int(tokens[pos])
                        if k < 0:
                            raise ValueError
                        v = [int(t) for t in tokens[pos + 1:pos + 1 + k]] if keep else None
                        if keep and len(v) != k:
                            raise IndexError
                        pos += 1 + k
                    if keep:
                        rec[p[1]].append(v)
        except IndexError:
            raise MeshFileError(path, f"PLY file ends inside element {el['name']}") from None
        except ValueError:
            raise MeshFileError(path, f"bad value in PLY element {el['name']}") from None
        if keep:
            found[el["name"]] = rec
    return found


def _read_ply(path: Path, data: bytes) -> tuple:
    fmt, elements, start = _ply_header(path, data)
    if fmt == "ascii":
        found = _ply_ascii(path, data[start:], elements)
    else:
        endian = "<" if fmt == "binary_little_endian" else ">"
        buf = memoryview(data)
        pos = start
        found = {}
        for el in elements:
            keep = el["name"] in ("vertex", "face")
            rec, pos = _ply_binary_element(path, buf, pos, el, endian, keep)
            if keep:
                found[el["name"]] = rec
    if "vertex" not in found:
        raise MeshFileError(path, "PLY file has no vertex element")
    vx = found["vertex"]
    if not all(c in vx for c in "xyz"):
        raise MeshFileError(path, "PLY vertex element lacks x, y or z")
    V = np.column_stack([np.asarray(vx[c], np.float64) for c in "xyz"]).reshape(-1, 3)
    F = np.zeros((0, 3), np.int64)
    if "face" in found:
        fr = found["face"]
        key = next((k for k in ("vertex_indices", "vertex_index") if k in fr), None)
        if key is None:
            raise MeshFileError(path, "PLY face element has no vertex_indices list")
        lst = fr[key]
        if isinstance(lst, np.ndarray):
            F = lst.astype(np.int64)
            neg = bool(F.size and F.min() < 0)
        else:
            polys = [list(map(int, p)) for p in lst]
            neg = any(i < 0 for p in polys for i in p)
            F = _pad_polygons(polys)
        if neg:
            raise MeshFileError(path, "PLY faces contain negative vertex indices")
    skipped = [e["name"] for e in elements if e["name"] not in ("vertex", "face")]
    info = _info("ply", V, F, binary=fmt != "ascii", encoding=fmt)
    if skipped:
        info["warnings"].append(f"ignored PLY elements: {', '.join(skipped)}")
    return V, F, info


def _write_ply(fh, V, F, labels, header, binary=True):
    corners = (F >= 0).sum(axis=1)
    lines = ["ply", "format " + ("binary_little_endian" if binary else "ascii") + " 1.0"]
    lines += [f"comment {h}" for h in header]
    lines += [f"element vertex {len(V)}", "property double x", "property double y",
              "property double z", f"element face {len(F)}", "property list uchar int vertex_indices"]
    if labels is not None:
        lines.append("property int class")
    lines.append("end_header")
    fh.write(("\n".join(lines) + "\n").encode("ascii"))
    if binary:
        fh.write(np.ascontiguousarray(V, "<f8").tobytes())
        if np.all(corners == F.shape[1]):
            k = F.shape[1]
            fields = [("n", "u1"), ("i", "<i4", (k,))]
            if labels is not None:
                fields.append(("c", "<i4"))
            rec = np.zeros(len(F), np.dtype(fields))
            rec["n"] = k
            rec["i"] = F
            if labels is not None:
                rec["c"] = labels
            fh.write(rec.tobytes())
        else:
            for i, row in enumerate(F.tolist()):
                p = [x for x in row if x >= 0]
                fh.write(struct.pack(f"<B{len(p)}i", len(p), *p))
                if labels is not None:
                    fh.write(struct.pack("<i", int(labels[i])))
    else:
        fh.write("".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in V.tolist()).encode())
        out = []
        for i, row in enumerate(F.tolist()):
            p = [x for x in row if x >= 0]
            s = f"{len(p)} " + " ".join(map(str, p))
            if labels is not None:
                s += f" {int(labels[i])}"
            out.append(s + "\n")
        fh.write("".join(out).encode())


# ---------------------------------------------------------------------------------------------
# OFF

def _read_off(path: Path, data: bytes) -> tuple:
    text = data.decode("utf-8", "replace")
    lines = [ln.split("#", 1)[0].strip() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln]
    if not lines:
        raise MeshFileError(path, "empty OFF file")
    first = lines[0].split()
    head = first[0]
    if not head.endswith("OFF"):
        raise MeshFileError(path, "not an OFF file (no OFF header)")
    if head.startswith("4") or head.startswith("n") or "BINARY" in lines[0].upper():
        raise MeshFileError(path, f"unsupported OFF variant {lines[0]!r} (only 3D ASCII OFF)")
    rest = first[1:]
    li = 1
    if not rest:
        if len(lines) < 2:
            raise MeshFileError(path, "OFF file has no counts line")
        rest = lines[1].split()
        li = 2
    try:
        nv, nf = int(rest[0]), int(rest[1])
    except (IndexError, ValueError):
        raise MeshFileError(path, f"bad OFF counts line {' '.join(rest)!r}") from None
    if nv < 0 or nf < 0:
        raise MeshFileError(path, "negative counts in OFF header")
    if len(lines) < li + nv + nf:
        raise MeshFileError(path, f"OFF file ends early: expected {nv} vertices and {nf} faces")
    verts = []
    for k in range(nv):
        tok = lines[li + k].split()
        if len(tok) < 3:
            raise MeshFileError(path, f"vertex {k} needs 3 coordinates: {lines[li + k]!r}")
        verts.append(_floats(tok[:3], path, f"vertex {k}"))
    polys = []
    for k in range(nf):
        tok = lines[li + nv + k].split()
        try:
            c = int(tok[0])
            p = [int(t) for t in tok[1:1 + c]]
        except (IndexError, ValueError):
            raise MeshFileError(path, f"bad face {k}: {lines[li + nv + k]!r}") from None
        if c < 3 or len(p) != c:
            raise MeshFileError(path, f"bad face {k}: {lines[li + nv + k]!r}")
        polys.append(p)
    V = np.asarray(verts, np.float64).reshape(-1, 3)
    F = _pad_polygons(polys)
    return V, F, _info("off", V, F)


def _write_off(fh, V, F, labels, header):
    out = ["OFF"] + [f"# {h}" for h in header] + [f"{len(V)} {len(F)} 0"]
    out += [f"{x!r} {y!r} {z!r}" for x, y, z in V.tolist()]
    for row in F.tolist():
        p = [x for x in row if x >= 0]
        out.append(f"{len(p)} " + " ".join(map(str, p)))
    fh.write(("\n".join(out) + "\n").encode())


# ---------------------------------------------------------------------------------------------
# STL

def _merge_soup(tris: np.ndarray) -> tuple:
    """(m, 3, 3) triangle soup -> (vertices, faces, number of merged duplicates)."""
    pts = tris.reshape(-1, 3)
    if len(pts) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), 0
    pts = pts + 0.0  # -0.0 -> 0.0 so that they merge
    uniq, inv = np.unique(pts, axis=0, return_inverse=True)
    # keep first-appearance order so vertex numbering follows the file
    first = np.full(len(uniq), len(pts), np.int64)
    np.minimum.at(first, inv.reshape(-1), np.arange(len(pts)))
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    V = uniq[order].astype(np.float64)
    F = rank[inv.reshape(-1)].reshape(-1, 3).astype(np.int64)
    return V, F, int(len(pts) - len(uniq))


def _read_stl(path: Path, data: bytes) -> tuple:
    binary = False
    if len(data) >= 84:
        n = struct.unpack_from("<I", data, 80)[0]
        if len(data) == 84 + 50 * n:
            binary = True
    if binary:
        dt = np.dtype([("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
        rec = np.frombuffer(data, dtype=dt, count=n, offset=84)
        tris = rec["v"].astype(np.float64)
    else:
        head = data[:1000].lstrip().lower()
        if not head.startswith(b"solid"):
            raise MeshFileError(path, "not an STL file (neither binary with a matching size nor "
                                      "ASCII starting with 'solid')")
        text = data.decode("ascii", "replace")
        nums = re.findall(r"^\s*vertex\s+(\S+)\s+(\S+)\s+(\S+)", text, flags=re.M | re.I)
        n_facets = len(re.findall(r"^\s*facet\b", text, flags=re.M | re.I))
        if len(nums) != 3 * n_facets:
            raise MeshFileError(path, f"ASCII STL has {n_facets} facets but {len(nums)} vertices "
                                      "(every facet must have exactly 3)")
        try:
            tris = np.asarray(nums, dtype=np.float64).reshape(-1, 3, 3)
        except ValueError:
            raise MeshFileError(path, "non-numeric vertex coordinate in ASCII STL") from None
    V, F, merged = _merge_soup(tris)
    info = _info("stl", V, F, binary=binary, merged_vertices=merged)
    return V, F, info


def _write_stl(fh, V, F, labels, header):
    if F.shape[1] != 3 or np.any(F < 0):
        raise ValueError("STL holds triangles only; triangulate the faces first")
    t = V[F]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, ln, out=np.zeros_like(n), where=ln > 0)
    title = (header[0] if header else "equiclass").encode("ascii", "replace")[:79]
    if title.lower().startswith(b"solid"):
        title = b"mesh " + title
    fh.write(title.ljust(80, b" "))
    fh.write(struct.pack("<I", len(F)))
    rec = np.zeros(len(F), np.dtype([("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")]))
    rec["n"] = n
    rec["v"] = t
    if labels is not None:
        rec["a"] = np.clip(labels, 0, 65535)
    fh.write(rec.tobytes())


# ---------------------------------------------------------------------------------------------
# public

_READERS = {".obj": _read_obj, ".ply": _read_ply, ".off": _read_off, ".stl": _read_stl}


def _format_of(path: Path, fmt: Optional[str]) -> str:
    s = ("." + fmt.lstrip(".").lower()) if fmt else path.suffix.lower()
    if s not in _READERS:
        raise MeshFileError(path, f"unknown mesh format {s or '(no extension)'!r}; supported: "
                                  f"{', '.join(MESH_SUFFIXES)}")
    return s


def read_mesh(path: Any, *, format: Optional[str] = None) -> tuple:
    """Read a mesh file -> (vertices (n, 3) float64, faces (m, k) int64, info dict).

    The format comes from the extension (or ``format``: "obj", "ply", "off", "stl").  OBJ: texture
    coordinates and normals are ignored (``f v/vt/vn`` takes ``v``), so vertices are never split
    at UV seams; negative (relative) indices and polygons are handled.  PLY: ASCII and binary (both
    byte orders); extra vertex/face properties and extra elements are skipped.  STL: coincident
    corners are merged into shared vertices.  Raises MeshFileError for unreadable or malformed
    files and for faces that index missing vertices.
    """
    path = Path(path)
    suffix = _format_of(path, format)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise MeshFileError(path, f"cannot read: {e.strerror or e}") from None
    if not data.strip():
        raise MeshFileError(path, "the file is empty")
    V, F, info = _READERS[suffix](path, data)
    if len(V) == 0:
        raise MeshFileError(path, "the file has no vertices")
    if len(F) == 0:
        raise MeshFileError(path, "the file has no faces")
    if not np.all(np.isfinite(V)):
        bad = int(np.sum(~np.all(np.isfinite(V), axis=1)))
        raise MeshFileError(path, f"{bad} vertices have NaN or infinite coordinates")
    bad = np.nonzero(np.any(F >= len(V), axis=1) | np.any(F[:, :3] < 0, axis=1))[0]
    if len(bad):
        raise MeshFileError(path, f"{len(bad)} faces index vertices outside 0..{len(V) - 1} "
                                  f"(first: face {int(bad[0])})")
    info["path"] = str(path)
    return V, F, info


def write_mesh(path: Any, vertices: Any, faces: Any, *, labels: Any = None,
               format: Optional[str] = None, inputs: Iterable = (), header: Sequence[str] = (),
               binary: bool = True) -> Path:
    """Write a mesh atomically; the format comes from the extension (or ``format``).

    vertices : (n, 3) float; written in full double precision (OBJ/OFF/ASCII PLY use repr, binary
               PLY doubles; STL is float32 by definition)
    faces    : (m, k) int (k >= 3, -1 padding allowed)
    labels   : optional (m,) int class per face: OBJ groups ``g C00``, a PLY face property
               ``class``, the STL attribute word; ignored for OFF
    inputs   : paths that must not be overwritten (ValueError when ``path`` is one of them)
    header   : comment lines (OBJ/PLY/OFF comments, STL title)
    binary   : PLY only: binary little endian (default) or ASCII
    Returns the path written.
    """
    path = Path(path)
    suffix = _format_of(path, format)
    V = np.asarray(vertices, np.float64)
    if V.ndim != 2 or V.shape[1] != 3:
        raise ValueError(f"vertices must have shape (n, 3), got {V.shape}")
    F = np.asarray(faces)
    if F.ndim != 2 or F.shape[1] < 3 or (F.size and F.dtype.kind not in "iu"):
        raise ValueError(f"faces must be an (m, k>=3) integer array, got shape {F.shape}")
    F = F.astype(np.int64)
    if F.size and F.max() >= len(V):
        raise ValueError(f"face indices must be < {len(V)}")
    L = None
    if labels is not None:
        L = np.asarray(labels).astype(np.int64).reshape(-1)
        if len(L) != len(F):
            raise ValueError(f"labels must have one entry per face ({len(F)}), got {len(L)}")
    header = [str(h).replace("\n", " ") for h in header]

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            if suffix == ".obj":
                _write_obj(fh, V, F, L, header)
            elif suffix == ".ply":
                _write_ply(fh, V, F, L, header, binary=binary)
            elif suffix == ".off":
                _write_off(fh, V, F, L, header)
            else:
                _write_stl(fh, V, F, L, header)
            fh.flush()
            os.fsync(fh.fileno())

    return atomic_write(path, write, inputs=inputs)
