"""rhino3dm ``Encode()`` dicts written straight from numpy arrays: meshes and polyline curves.

A Hops answer carries every mesh and curve as the JSON form of an openNURBS archive
(``{"version", "archive3dm", "opennurbs", "data"}``, ``data`` the archive in base64).  Building a
rhino3dm object costs one Python call per vertex, face, colour and point, and rhino3dm's
``Encode`` compresses at zlib's best (slowest) level: at 50k faces that was seconds per answer.
This module writes the same archive (openNURBS 3dm version 6 chunks, ``ON_Mesh`` version 3.8,
``ON_PolylineCurve`` version 1.0) from arrays, with the arrays compressed at a fast zlib level.
rhino3dm and Rhino read it as they read their own (``tests/test_io_archive.py`` decodes every
form back and compares it with what rhino3dm writes for the same object).

Chunks (``opennurbs_archive.cpp``): a 4-byte type code and an 8-byte length; a type code with the
CRC bit (0x8000) ends its chunk with the CRC-32 of the chunk's own bytes (nested chunks excluded);
a compressed buffer is its size, the CRC-32 of the uncompressed bytes, a method byte (0: raw,
1: zlib in an anonymous chunk) and the bytes.

vertices : (n, 3) float64, kept exactly (the mesh's double-precision vertices)
faces    : (m, 3) or (m, 4) int (triangles are written as (a, b, c, c))
normals  : (n, 3) float, or None
colors   : (n, 3) or (n, 4) uint8-valued RGB(A) per vertex, or None (alpha is not stored)
"""
from __future__ import annotations

import base64
import struct
import zlib
from functools import lru_cache
from typing import Optional, Sequence

import numpy as np

__all__ = ["mesh_json", "mesh_dict", "polyline_json", "polylines_json", "polyline_archives_b64",
           "polyline_runs_b64", "json_parts", "vertex_normals"]

_CLASS = 0x00027FFA
_CLASS_UUID = 0x0002FFFB
_CLASS_DATA = 0x0002FFFC
_CLASS_END = 0x80027FFF
_ANONYMOUS = 0x40008000
_CRC = 0x8000

#: class ids of ON_Mesh and ON_PolylineCurve as the archive spells them
_MESH_UUID = bytes.fromhex("e4d4d74e47e9d311bfe50010830122f0")
_POLYLINE_UUID = bytes.fromhex("e6d4d74e47e9d311bfe50010830122f0")

_UNSET = -1.23432101234321e+308          # ON_UNSET_VALUE
_EMPTY_FBOX = struct.pack("<6f", 1, 1, 1, -1, -1, -1)
_EMPTY_TBOX = struct.pack("<4f", 1, 1, -1, -1)

#: the zlib level of the compressed arrays.  rhino3dm compresses every array at level 9; vertex
#: coordinates shrink by only 8-12% (at 50k faces 0.7 s of zlib), so they are stored as they are
#: unless ``level`` is given; normals and colours (3x and more) at level 1.
LEVEL = 1


def _chunk(tcode: int, *parts) -> bytes:
    """A chunk of ``parts``: bytes of its own, or nested chunks given as 1-tuples (their bytes are
    left out of this chunk's CRC)."""
    own = 0
    body = []
    for p in parts:
        if isinstance(p, tuple):
            body.append(p[0])
        else:
            body.append(p)
            if tcode & _CRC:
                own = zlib.crc32(p, own)
    if tcode & _CRC:
        body.append(struct.pack("<I", own))
    content = b"".join(body)
    return struct.pack("<Iq", tcode, len(content)) + content


def _compressed(buf: bytes, level: Optional[int]) -> tuple:
    """``WriteCompressedBuffer``: parts of the enclosing chunk (``level`` None: stored as it is,
    which the reader takes as well)."""
    if not buf:
        return (struct.pack("<I", 0),)
    head = struct.pack("<II", len(buf), zlib.crc32(buf))
    if len(buf) <= 128 or level is None:
        return (head + b"\x00" + buf,)
    return (head + b"\x01", (_chunk(_ANONYMOUS, zlib.compress(buf, level)),))


def _object(uuid: bytes, data_parts: Sequence) -> bytes:
    return _chunk(_CLASS, (_chunk(_CLASS_UUID, uuid),), (_chunk(_CLASS_DATA, *data_parts),),
                  (struct.pack("<Iq", _CLASS_END, 0),))


@lru_cache(maxsize=1)
def _header() -> dict:
    """``version``, ``archive3dm`` and ``opennurbs`` as this rhino3dm writes them."""
    try:
        import rhino3dm
        d = rhino3dm.Point(rhino3dm.Point3d(0, 0, 0)).Encode()
        return {"version": d["version"], "archive3dm": d["archive3dm"], "opennurbs": d["opennurbs"]}
    except Exception:  # pragma: no cover - rhino3dm missing: the values rhino3dm 8 writes
        return {"version": 10000, "archive3dm": 60, "opennurbs": -1869833980}


def _as_dict(archive: bytes) -> dict:
    d = dict(_header())
    d["data"] = base64.b64encode(archive).decode("ascii")
    return d


def _as_json(archive: bytes) -> str:
    h = _header()
    return (f'{{"version": {h["version"]}, "archive3dm": {h["archive3dm"]}, "opennurbs": '
            f'{h["opennurbs"]}, "data": "{base64.b64encode(archive).decode("ascii")}"}}')


# the texture mapping tag of a mesh that has none (ON_MappingTag::Write of ON_MappingTag::Unset)
_XFORM_IDENTITY = struct.pack("<16d", *np.eye(4).ravel())
_MAPPING_TAG = _chunk(_ANONYMOUS, struct.pack("<ii", 1, 1) + bytes(16) + struct.pack("<I", 0)
                      + _XFORM_IDENTITY + struct.pack("<i", 0))


def _mesh_archive(V: np.ndarray, F: np.ndarray, N: Optional[np.ndarray], C: Optional[np.ndarray],
                  level: Optional[int]) -> bytes:
    n, m = len(V), len(F)
    vlevel = level
    level = LEVEL if level is None else level
    if F.shape[1] == 3:
        F = np.concatenate([F, F[:, 2:3]], axis=1)
    itype = np.uint8 if n < 256 else (np.uint16 if n < 65536 else np.uint32)
    isize = np.dtype(itype).itemsize
    head = (b"\x38" + struct.pack("<ii", n, m) + struct.pack("<8d", *([_UNSET] * 8))
            + struct.pack("<2d", 0.0, 0.0) + _EMPTY_FBOX + _EMPTY_FBOX + _EMPTY_TBOX
            + struct.pack("<i", -1) + b"\x00" + b"\x00" * 4 + struct.pack("<i", isize)
            + np.ascontiguousarray(F, dtype="<" + np.dtype(itype).str[1:]).tobytes())
    parts = [head]
    if n:
        parts += _compressed(np.ascontiguousarray(V, "<f4").tobytes(), vlevel)
        parts += _compressed(b"" if N is None else np.ascontiguousarray(N, "<f4").tobytes(), level)
        parts += _compressed(b"", level)            # texture coordinates
        parts += _compressed(b"", level)            # curvatures
        if C is None:
            parts += _compressed(b"", level)
        else:
            rgba = np.zeros((n, 4), np.uint8)
            rgba[:, :3] = C[:, :3]                  # ON_Color: R, G, B, 0 (opaque)
            parts += _compressed(rgba.tobytes(), level)
    parts.append(struct.pack("<i", 0) + bytes(16))   # packed texture rotation, mapping id
    if n:
        parts += _compressed(b"", level)            # surface parameters
    parts.append((_MAPPING_TAG,))
    parts.append(b"\x00\x00\x00" + b"\x00")           # manifold, oriented, solid: unknown; no n-gons
    if n:
        parts.append(b"\x01")
        dv = _chunk(_ANONYMOUS, struct.pack("<iiI", 1, 0, n),
                    *_compressed(np.ascontiguousarray(V, "<f8").tobytes(), vlevel))
        parts.append((dv,))
    else:
        parts.append(b"\x00")
    parts.append(struct.pack("<6d", *([_UNSET] * 6)))  # vertex bounding box: not computed
    return _object(_MESH_UUID, parts)


def checked_arrays(vertices, faces) -> tuple:
    """(V float64 (n, 3) finite, F int64 (m, 3) or (m, 4) indexing V), or ValueError saying why."""
    V = np.asarray(vertices, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] != 3:
        raise ValueError(f"vertices must have shape (n, 3), got {V.shape}")
    if not np.all(np.isfinite(V)):
        raise ValueError("vertices must be finite (no NaN or infinity)")
    F = np.asarray(faces)
    if F.size == 0:
        F = F.reshape(0, 3)
    if F.ndim != 2 or F.shape[1] not in (3, 4):
        raise ValueError(f"faces must have shape (m, 3) or (m, 4), got {F.shape}")
    if F.dtype.kind not in "iu" and not (F.dtype.kind == "f" and np.all(F == np.round(F))):
        raise ValueError("face indices must be integers")
    F = F.astype(np.int64)
    if F.size and (F.min() < 0 or F.max() >= len(V)):
        raise ValueError(f"face indices must be in 0..{len(V) - 1}")
    return V, F


def _check_mesh(vertices, faces, normals, colors) -> tuple:
    V, F = checked_arrays(vertices, faces)
    N = None if normals is None else np.asarray(normals, dtype=np.float64)
    if N is not None and N.shape != V.shape:
        raise ValueError(f"normals must have shape {V.shape}, got {N.shape}")
    C = None if colors is None else np.asarray(colors)
    if C is not None:
        if C.ndim != 2 or C.shape[0] != len(V) or C.shape[1] not in (3, 4):
            raise ValueError(f"colors must have shape ({len(V)}, 3) or ({len(V)}, 4), got {C.shape}")
        if C.size and (C.min() < 0 or C.max() > 255):
            raise ValueError("colour components must be 0..255")
        C = C.astype(np.uint8)
    return V, F, N, C


def mesh_dict(vertices, faces, normals=None, colors=None, level: Optional[int] = None) -> dict:
    """The ``Encode()`` dict of the rhino3dm.Mesh with these double-precision vertices, faces
    (in order), vertex normals and vertex colours.  ``level``: the zlib level of every array
    (9 writes what rhino3dm writes, byte for byte); None: coordinates stored, the rest at
    :data:`LEVEL`."""
    return _as_dict(_mesh_archive(*_check_mesh(vertices, faces, normals, colors), level))


def mesh_json(vertices, faces, normals=None, colors=None, level: Optional[int] = None) -> str:
    """:func:`mesh_dict` as JSON text (what ``json.dumps(mesh.Encode())`` gives)."""
    return _as_json(_mesh_archive(*_check_mesh(vertices, faces, normals, colors), level))


def vertex_normals(vertices, faces) -> np.ndarray:
    """(n, 3) float64 unit vertex normals: the sum of the adjacent faces' area-weighted normals
    (a vertex of no face, or of faces with no area, gets (0, 0, 1))."""
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    N = np.zeros_like(V)
    if len(F):
        if F.shape[1] == 4:        # quads by their diagonals; triangles (a, b, c, c) too
            fn = np.cross(V[F[:, 2]] - V[F[:, 0]], V[F[:, 3]] - V[F[:, 1]])
            tri = F[:, 2] == F[:, 3]
            fn[tri] = np.cross(V[F[tri, 1]] - V[F[tri, 0]], V[F[tri, 2]] - V[F[tri, 0]])
        else:
            fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        if F.shape[1] == 3 and F.size == len(V) and np.array_equal(F.reshape(-1),
                                                                   np.arange(len(V))):
            N = np.repeat(fn, 3, axis=0)   # every vertex in one face, in order (the Panels mesh)
        else:
            # corner by corner over every face (the order np.add.at summed in), the repeated
            # corner of a triangle (a, b, c, c) counted once
            idx, w = F.T.reshape(-1), np.tile(fn, (F.shape[1], 1))
            if F.shape[1] == 4:
                keep = np.ones(F.shape[::-1], bool)
                keep[3] = F[:, 2] != F[:, 3]
                idx, w = idx[keep.reshape(-1)], w[keep.reshape(-1)]
            if np.bincount(idx, minlength=len(V)).max(initial=0) <= 1:
                N[idx] = w                     # no vertex in two faces: nothing to sum
            else:
                for c in range(3):
                    N[:, c] = np.bincount(idx, weights=w[:, c], minlength=len(V))
    length = np.linalg.norm(N, axis=1)
    ok = length > 0
    N[ok] /= length[ok, None]
    N[~ok] = (0.0, 0.0, 1.0)
    return N


def _polyline_archive(P: np.ndarray) -> bytes:
    k = len(P)
    data = (b"\x10" + struct.pack("<i", k) + np.ascontiguousarray(P, "<f8").tobytes()
            + struct.pack("<i", k) + np.arange(k, dtype="<f8").tobytes() + struct.pack("<i", 3))
    return _object(_POLYLINE_UUID, [data])


def checked_polyline(points, closed: bool) -> np.ndarray:
    """(k, 3) or (k, 2) finite points as (k, 3) doubles, closed (the first point appended) when
    ``closed`` unless it is already last; a clear ValueError otherwise."""
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] not in (2, 3):
        raise ValueError(f"points must have shape (k, 3) or (k, 2), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError("points must be finite")
    if P.shape[1] == 2:
        P = np.column_stack([P, np.zeros(len(P))])
    if closed and len(P) and not np.array_equal(P[0], P[-1]):
        P = np.vstack([P, P[:1]])
    need = 4 if closed else 2
    if len(P) < need:
        raise ValueError(f"a {'closed' if closed else 'open'} polyline needs at least "
                         f"{need - 1 if closed else need} distinct points")
    return P


def polyline_json(points, closed: bool = True) -> str:
    """JSON text of the ``Encode()`` dict of ``rhino3dm.PolylineCurve(points)`` ((k, 3) or (k, 2)
    points; with ``closed`` the first point is appended unless it is already last)."""
    return _as_json(_polyline_archive(checked_polyline(points, closed)))


def json_parts() -> tuple:
    """(lead, end): the JSON text of an ``Encode()`` dict is ``lead + base64 + end``."""
    h = _header()
    return (f'{{"version": {h["version"]}, "archive3dm": {h["archive3dm"]}, "opennurbs": '
            f'{h["opennurbs"]}, "data": "', '"}')


@lru_cache(maxsize=16)
def _polyline_layout(k: int) -> tuple:
    """The archive of a polyline of ``k`` points, laid out once: (template bytes with zero points,
    where the data chunk starts, its size, its base64 with every group that holds a point or the
    CRC to be written per polyline)."""
    head = b"\x10" + struct.pack("<i", k)
    tail = struct.pack("<i", k) + np.arange(k, dtype="<f8").tobytes() + struct.pack("<i", 3)
    first = _object(_POLYLINE_UUID, [head + bytes(24 * k) + tail])
    size = len(head) + 24 * k + len(tail)
    at = len(first) - size - 4 - 12                    # where the data chunk's bytes start
    return first, at, len(head), size, np.frombuffer(base64.b64encode(first), np.uint8)


def _b64_block(template: bytes, lo: int, hi: int, n: int, fill) -> tuple:
    """Base64 of bytes lo..hi of n copies of ``template`` changed by ``fill(block, lo)``, widened
    to whole 3-byte groups: (first character, (n, chars) uint8)."""
    g0, g1 = lo // 3 * 3, -(-hi // 3) * 3
    block = np.empty((n, g1 - g0), np.uint8)
    block[:] = np.frombuffer(template[g0:g1], np.uint8)
    fill(block, g0)
    chars = np.frombuffer(base64.b64encode(block.tobytes()), np.uint8).reshape(n, -1)
    return g0 // 3 * 4, chars


def polyline_archives_b64(P) -> np.ndarray:
    """The base64 text of the ``PolylineCurve`` archive of each of ``P``'s (n, k, 3) polylines
    (as given: not closed, not checked), as an (n, W) uint8 array of ASCII characters: row i is
    ``Encode()["data"]`` of polyline i.  Every archive has one layout: the base64 of its constant
    bytes is written once, and only the characters that hold the points and the data chunk's CRC
    (computed row by row) are encoded per polyline."""
    P = np.ascontiguousarray(P, "<f8")
    if P.ndim != 3 or P.shape[2] != 3:
        raise ValueError(f"polylines must have shape (n, k, 3), got {P.shape}")
    n, k = P.shape[0], P.shape[1]
    first, at, nhead, size, chars = _polyline_layout(k)
    out = np.empty((n, len(chars)), np.uint8)
    if n == 0:
        return out
    p0, p1 = at + nhead, at + nhead + 24 * k           # the points' bytes
    pts = P.reshape(n, -1).view(np.uint8)
    data = np.empty((n, size), np.uint8)               # the data chunk, for its CRC
    data[:] = np.frombuffer(first[at:at + size], np.uint8)
    data[:, nhead:nhead + 24 * k] = pts
    crc = np.fromiter(map(zlib.crc32, data), np.uint32, n).astype("<u4").view(np.uint8)
    crc = crc.reshape(n, 4)

    def put_points(block, g0):
        block[:, p0 - g0:p1 - g0] = pts

    def put_crc(block, g0):
        block[:, at + size - g0:at + size + 4 - g0] = crc
    out[:] = chars
    for c0, part in (_b64_block(first, p0, p1, n, put_points),
                     _b64_block(first, at + size, at + size + 4, n, put_crc)):
        out[:, c0:c0 + part.shape[1]] = part
    return out


def polyline_runs_b64(runs: Sequence) -> list:
    """:func:`polyline_archives_b64` of runs of polylines: ``runs`` is a list of (n_i, k_i, 3)
    arrays in order; the result is the list of their (n_i, W_i) base64 rows.  Runs of one size are
    encoded together (a sheet's border, then its parts, for every sheet: two encodings)."""
    by_k: dict = {}
    for j, R in enumerate(runs):
        by_k.setdefault(np.shape(R)[1:], []).append(j)
    out: list = [None] * len(runs)
    for idx in by_k.values():
        B = polyline_archives_b64(np.concatenate([np.asarray(runs[j], np.float64) for j in idx]))
        at = 0
        for j in idx:
            out[j] = B[at:at + len(runs[j])]
            at += len(runs[j])
    return out


def polylines_json(polylines: Sequence, closed: bool = True) -> list:
    """:func:`polyline_json` of each polyline; closed (k, 3) polylines of one size (their last
    point equal to their first) are checked and packed together (:func:`polyline_archives_b64`)."""
    out: list = [None] * len(polylines)
    if isinstance(polylines, np.ndarray) and polylines.ndim == 3:
        by_size = {polylines.shape[1:]: list(range(len(polylines)))}
    else:
        by_size = {}
        for i, p in enumerate(polylines):
            by_size.setdefault(np.shape(p), []).append(i)
    lead, end = json_parts()
    for shape, idx in by_size.items():
        P = None
        if len(shape) == 2 and shape[1] == 3 and shape[0] >= 4 and len(idx) > 1:
            P = (np.asarray(polylines, np.float64) if len(idx) == len(polylines)
                 and isinstance(polylines, np.ndarray)
                 else np.asarray([polylines[i] for i in idx], np.float64))
            if not (np.all(np.isfinite(P)) and np.array_equal(P[:, 0], P[:, -1])):
                P = None        # the one-by-one path says what is wrong, or closes them
        if P is None:
            for i in idx:
                out[i] = polyline_json(polylines[i], closed)
            continue
        B = polyline_archives_b64(P)
        text = B.tobytes().decode("ascii")
        w = B.shape[1]
        for j, i in enumerate(idx):
            out[i] = lead + text[j * w:(j + 1) * w] + end
    return out
