"""The .3dm's bulk objects written as archive records from arrays, spliced into rhino3dm's archive.

A result's ``labels`` and ``nesting`` layers hold three objects per panel: a text dot with the
panel label, the part's polyline on its sheet and the part's text dot (BubbleShell: 8,600 of the
file's 8,700 objects).  rhino3dm spends about 30 us adding each object and 10-35 us encoding it,
the same for a dot with no user strings as for one with six: 0.6 s of a 0.9 s file.  Here the
object records are written straight into the archive: the model without them is encoded by
rhino3dm, and the records go at the end of its object table (the table's length and the file
length of the end mark change; nothing else in the archive counts objects).

The records are made as rhino3dm makes them.  The few parts that are not values of ours (the
attributes' and the text dot's version bytes and defaults, the user-string list's header) are
taken, per archive version, from a record rhino3dm encodes once with marked values, and each
template is checked on the spot: the record written here for the marked values must be that
record, byte for byte.  When rhino3dm writes something else (another rhino3dm, another archive
version) :func:`available` is False and the objects are added through rhino3dm, as before.

Chunks are those of :mod:`equiclass.io.archive`: a 4-byte type code, an 8-byte length (or value,
for a short chunk), and the CRC-32 of a chunk's own bytes after them when its code has the CRC
bit.  Layer indices are those of the archive: found from the layer's id in the archive's layer
table, since a model read from a file may index its layers otherwise.
"""
from __future__ import annotations

import base64
import os
import re
import struct
import uuid as uuidlib
import zlib
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Optional, Sequence

import numpy as np

from .archive import _polyline_layout

__all__ = ["Bulk", "available", "splice", "add_to_model", "encode"]

_OBJECT_TABLE = 0x10000013
_LAYER_TABLE = 0x10000011
_END_OF_FILE = 0x00007FFF
_END_OF_TABLE = 0xFFFFFFFF
_RECORD = 0x20008070
_RECORD_TYPE = 0x82000071
_ATTRIBUTES = 0x02008072
_ATTRIBUTES_USERDATA = 0x02000073
_CLASS_END = 0x80027FFF
_RECORD_END = 0x8200007F
_ANONYMOUS = 0x40008000
_SHORT = 0x80000000

TEXT_DOT, CURVE = 0x2000, 0x4          # ON::object_type of a text dot and of a curve

_MARK_NAME, _MARK_TEXT = "equiclass-name", "equiclass-text"
_MARK_POINT = (1.25, -2.5, 3.75)
_MARK_USER = (("equiclass-key", "equiclass-value"), ("k2", "v2"))
_MARK_POLYLINE = np.array([[0.0, 0.0, 0.0], [1.5, 0.0, 0.0], [0.0, 2.5, 0.5], [0.0, 0.0, 0.0]])


def _short(tcode: int, value: int = 0) -> bytes:
    return struct.pack("<Iq", tcode, value)


def _wstr(s: str) -> bytes:
    """``ON_BinaryArchive::WriteString``: the UTF-16 length with its terminating zero, the units."""
    if not s:
        return b"\0\0\0\0"
    u = s.encode("utf-16-le") + b"\0\0"
    return struct.pack("<i", len(u) // 2) + u


def _chunks(buf: bytes, pos: int, end: int) -> list:
    """The chunks of ``buf[pos:end]``: (type code, header offset, content offset, content end)."""
    out = []
    while pos < end:
        tcode, n = struct.unpack_from("<Iq", buf, pos)
        if tcode & _SHORT:
            out.append((tcode, pos, pos + 12, pos + 12))
            pos += 12
            continue
        if n < 0 or pos + 12 + n > end:
            raise ValueError("not an archive chunk")
        out.append((tcode, pos, pos + 12, pos + 12 + n))
        pos += 12 + n
    return out


@dataclass
class _Templates:
    """What a record holds beside our values, for one archive version."""
    attributes: tuple          # (head, tail): head + uuid + layer + b"\\x01" + name + tail
    dot: tuple                 # (head, middle, tail): head + point + middle + text + tail
    dot_class: bytes           # the class chunk's uuid chunk of ON_TextDot
    userdata: tuple            # the user data chunk's first byte, its header chunk's content
    headers: dict = field(default_factory=dict)   # number of strings -> that chunk up to its list

    def header(self, n: int) -> bytes:
        """Up to the list: the header's copy count is 1 + the strings set (as on attributes that
        had each set once)."""
        h = self.headers.get(n)
        if h is None:
            first, data = self.userdata
            h = self.headers[n] = first + _leaf(0x0002FFF9, data[:32] + struct.pack("<i", n + 1)
                                                + data[36:])
        return h


_Q = struct.Struct("<Iq")
_I = struct.Struct("<I")
_NO_CRC = b"\0\0\0\0"            # the CRC-32 of no bytes: a chunk with only nested chunks
_END = _short(_CLASS_END)
_RECORD_TAIL = _short(_RECORD_END) + _NO_CRC


def _leaf(tcode: int, data: bytes) -> bytes:
    """A chunk of ``data`` alone with its CRC (a code with the CRC bit)."""
    return _Q.pack(tcode, len(data) + 4) + data + _I.pack(zlib.crc32(data))


@lru_cache(maxsize=64)
def _list_head(n: int) -> tuple:
    own = struct.pack("<iii", 1, 0, n)
    return own, _I.pack(zlib.crc32(own))


_VERSION_1_0 = b"\1\0\0\0\0\0\0\0"


def _entries(key: str, values: Sequence[str]) -> list:
    """``ON_UserString::Write`` of (key, value) for each value: a chunk of version 1.0 holding the
    key and the value; b"" where rhino3dm keeps none (an empty key or value)."""
    if not key:
        return [b""] * len(values)
    head = _VERSION_1_0 + _wstr(key)
    start = zlib.crc32(head)
    made: dict = {}
    out = []
    for v in values:
        e = made.get(v)
        if e is None:
            w = _wstr(v)
            e = made[v] = (_Q.pack(_ANONYMOUS, len(head) + len(w) + 4) + head + w
                           + _I.pack(zlib.crc32(w, start))) if v else b""
        out.append(e)
    return out


def _polyline_geometries(runs: Sequence) -> list:
    """The ``ON_PolylineCurve`` class chunk of each polyline ((k, 3) points), filled into the
    layout :mod:`equiclass.io.archive` writes (``_polyline_layout``), the points of a run of one
    size at once."""
    out: list = []
    j = 0
    while j < len(runs):
        k = len(runs[j])
        e = j
        while e < len(runs) and len(runs[e]) == k:
            e += 1
        first, at, head, size, _ = _polyline_layout(k)
        lead, tail = first[:at], first[at + size + 4:]
        data_head, data_tail = first[at:at + head], first[at + head + 24 * k:at + size]
        b = np.ascontiguousarray(np.asarray(runs[j:e], float), "<f8").tobytes()
        w = 24 * k
        for i in range(0, len(b), w):
            data = data_head + b[i:i + w] + data_tail
            out.append(lead + data + _I.pack(zlib.crc32(data)) + tail)
        j = e
    return out


def encode(f, version: int) -> bytes:
    """Model ``f`` as rhino3dm encodes it (archive ``version``, with user data), as bytes."""
    import rhino3dm
    opts = rhino3dm.File3dmWriteOptions()
    opts.Version = int(version)
    opts.SaveUserData = True
    return base64.b64decode(f.Encode(opts) or "")


def _object_records(data: bytes) -> list:
    for tcode, _, lo, hi in _chunks(data, 32, len(data)):
        if tcode == _OBJECT_TABLE:
            return [data[h:e] for c, h, _, e in _chunks(data, lo, hi) if c == _RECORD]
    raise ValueError("no object table")


@lru_cache(maxsize=8)
def _templates(version: int) -> Optional[_Templates]:
    """The templates of ``version``, checked against rhino3dm's own records; None when rhino3dm
    writes something these records do not reproduce."""
    try:
        import rhino3dm
        f = rhino3dm.File3dm()
        a = rhino3dm.ObjectAttributes()
        a.Name = _MARK_NAME
        for k, v in _MARK_USER:
            a.SetUserString(k, v)
        f.Objects.AddTextDot(_MARK_TEXT, rhino3dm.Point3d(*_MARK_POINT), a)
        b = rhino3dm.ObjectAttributes()
        b.Name = _MARK_NAME
        pts = rhino3dm.Point3dList(len(_MARK_POLYLINE))
        for p in _MARK_POLYLINE.tolist():
            pts.Add(*p)
        f.Objects.AddPolyline(pts, b)
        dot, line = _object_records(encode(f, version))
        return _checked(_read_templates(dot), dot, line)
    except Exception:                      # any surprise: rhino3dm adds the objects itself
        return None


def _read_templates(dot: bytes) -> _Templates:
    (_, _, lo, hi), = _chunks(dot, 0, len(dot))
    kids = _chunks(dot, lo, hi - 4)
    geometry, attrs, userdata = kids[1], kids[2], kids[3]
    (_, h0, l0, e0), (_, _, l1, e1), _ = _chunks(dot, geometry[2], geometry[3])
    dot_class = dot[h0:e0]
    body = dot[l1:e1 - 4]
    p, text = struct.pack("<3d", *_MARK_POINT), _wstr(_MARK_TEXT)
    at = body.index(text)
    if body[1:25] != p:
        raise ValueError("text dot layout")
    a = dot[attrs[2]:attrs[3] - 4]
    name = b"\x01" + _wstr(_MARK_NAME)
    if a[21:21 + len(name)] != name:
        raise ValueError("attributes layout")
    (_, _, ul, ue), _ = _chunks(dot, userdata[2], userdata[3])
    (_, _, hl, he), _ = _chunks(dot, ul + 1, ue)
    if dot[hl + 32:hl + 36] != struct.pack("<i", len(_MARK_USER) + 1):
        raise ValueError("user data header layout")
    return _Templates(attributes=(a[:1], a[21 + len(name):]), dot=(body[:1], body[25:at],
                      body[at + len(text):]), dot_class=dot_class,
                      userdata=(dot[ul:ul + 1], dot[hl:he - 4]))


def _checked(t: _Templates, dot: bytes, line: bytes) -> _Templates:
    """``t``, once the records written here for the marked objects are rhino3dm's, byte for byte."""
    def oid(rec):
        (_, _, lo, hi), = _chunks(rec, 0, len(rec))
        a = _chunks(rec, lo, hi - 4)[2]
        return rec[a[2] + 1:a[2] + 17]
    marked = dict(layer_id="", layer_index=0, names=[_MARK_NAME])
    mine = _Objects(kind=TEXT_DOT, ids=[oid(dot)], texts=[_MARK_TEXT], points=[_MARK_POINT],
                    runs=None, columns=tuple((k, [v]) for k, v in _MARK_USER), **marked)
    theirs = _Objects(kind=CURVE, ids=[oid(line)], texts=None, points=None,
                      runs=[_MARK_POLYLINE], **marked)
    if _records(t, mine, 0) != [dot] or _records(t, theirs, 0) != [line]:
        raise ValueError("records differ from rhino3dm's")
    return t


def available(version: int) -> bool:
    """Whether records of archive ``version`` are written here (else rhino3dm adds the objects)."""
    return _templates(int(version)) is not None


_BIG_ENDIAN = [3, 2, 1, 0, 5, 4, 7, 6, 8, 9, 10, 11, 12, 13, 14, 15]


def _new_ids(n: int) -> tuple:
    """``n`` random (version 4) object ids: as the archive stores them, and as text."""
    raw = np.frombuffer(os.urandom(16 * n), np.uint8).reshape(n, 16).copy()
    raw[:, 7] = (raw[:, 7] & 0x0F) | 0x40
    raw[:, 8] = (raw[:, 8] & 0x3F) | 0x80
    b, h = raw.tobytes(), raw[:, _BIG_ENDIAN].tobytes().hex()
    text = [f"{h[i:i + 8]}-{h[i + 8:i + 12]}-{h[i + 12:i + 16]}-{h[i + 16:i + 20]}-{h[i + 20:i + 32]}"
            for i in range(0, 32 * n, 32)]
    return [b[i:i + 16] for i in range(0, 16 * n, 16)], text


#: names written here as they are; openNURBS trims, cleans or drops others (leading and
#: trailing white space, control characters, a leading brace, ...), so objects with any other
#: name are added by rhino3dm
_PLAIN_NAME = re.compile(r"(?:[A-Za-z0-9_](?:[A-Za-z0-9_ .\-]*[A-Za-z0-9_.\-])?)?")


@dataclass
class _Objects:
    kind: int
    layer_id: str
    layer_index: int                         # the model's index (used when rhino3dm adds them)
    ids: list
    names: Sequence[str]
    texts: Optional[Sequence[str]]           # text dots: the dot texts and points
    points: Optional[Sequence]
    runs: Optional[list]                     # polylines: (k, 3) point lists
    columns: Sequence = ()                   # user strings: (key, [value per object])
    plain: bool = True                       # every name is plain: written as records


@dataclass
class Bulk:
    """Objects to be written into the archive as records (:func:`splice`), or added to the model
    by rhino3dm (:func:`add_to_model`)."""
    groups: list = field(default_factory=list)

    def _add(self, **kw) -> list:
        ids, text = _new_ids(len(kw["names"]))
        self.groups.append(_Objects(ids=ids, plain=all(map(_PLAIN_NAME.fullmatch, kw["names"])),
                                    **kw))
        return text

    def dots(self, layer_id: str, layer_index: int, texts, names, points, columns=()) -> list:
        """Text dots; their ids."""
        return self._add(kind=TEXT_DOT, layer_id=layer_id, layer_index=layer_index, names=names,
                         texts=texts, points=points, runs=None, columns=columns)

    def polylines(self, layer_id: str, layer_index: int, runs, names, columns=()) -> list:
        """Polyline curves (each a (k, 3) array of points); their ids."""
        return self._add(kind=CURVE, layer_id=layer_id, layer_index=layer_index, names=names,
                         texts=None, points=None, runs=list(runs), columns=columns)

    def __len__(self) -> int:
        return sum(len(g.ids) for g in self.groups)

    def for_rhino3dm(self) -> "Bulk":
        """The groups that rhino3dm must add (a name that is not plain)."""
        return Bulk([g for g in self.groups if not g.plain])


def _layer_indices(data: bytes, lo: int, hi: int, wanted: set) -> dict:
    """The archive index of each wanted layer id (the position of its record in the layer table)."""
    records = [data[h:e] for c, h, _, e in _chunks(data, lo, hi) if c != _END_OF_TABLE]
    out = {}
    for lid in wanted:
        key = uuidlib.UUID(lid).bytes_le
        hits = [i for i, r in enumerate(records) if key in r]
        if len(hits) != 1:
            raise ValueError(f"layer {lid} is not in the archive's layer table once")
        out[lid] = hits[0]
    return out


def _records(t: _Templates, g: _Objects, layer: int) -> list:
    """The archive record of each object of ``g``, on the archive's layer ``layer``: its type,
    its geometry (an ``ON_TextDot`` or ``ON_PolylineCurve`` class chunk), its attributes (id,
    layer, name) and the user data of its user strings (``ON_UserStringList``)."""
    pack, crc, wstr, I4 = _Q.pack, zlib.crc32, _wstr, _I.pack
    kind, head, tail = _short(_RECORD_TYPE, g.kind), t.attributes[0], t.attributes[1]
    lay = struct.pack("<i", layer)
    columns = [_entries(k, v) for k, v in g.columns]
    if g.kind == TEXT_DOT:
        shapes = None
        pts = np.ascontiguousarray(np.asarray(g.points, float).reshape(-1, 3), "<f8").tobytes()
        d0, d1, d2 = t.dot
    else:
        shapes = _polyline_geometries(g.runs)
    out = []
    for j, (oid, name) in enumerate(zip(g.ids, g.names)):
        if shapes is None:
            data = d0 + pts[24 * j:24 * j + 24] + d1 + wstr(g.texts[j]) + d2
            body = t.dot_class + pack(0x0002FFFC, len(data) + 4) + data + I4(crc(data)) + _END
            geometry = pack(0x00027FFA, len(body)) + body
        else:
            geometry = shapes[j]
        a = head + oid + lay + (b"\x01" + wstr(name) if name else b"") + tail
        rec = kind + geometry + pack(_ATTRIBUTES, len(a) + 4) + a + I4(crc(a))
        es = [e for e in (c[j] for c in columns) if e]
        if es:
            own, own_crc = _list_head(len(es))
            strings = b"".join(es)
            lst = pack(_ANONYMOUS, len(own) + len(strings) + 4) + own + strings + own_crc
            h = t.header(len(es))
            n = len(h) + len(lst) + 16          # the user data chunk: its header, its list
            rec += (pack(_ATTRIBUTES_USERDATA, n + 24) + pack(0x00027FFD, n) + h
                    + pack(_ANONYMOUS, len(lst) + 4) + lst + _NO_CRC + _END)
        rec += _RECORD_TAIL
        out.append(pack(_RECORD, len(rec)) + rec)
    return out


def splice(data: bytes, bulk: Bulk, version: int) -> bytes:
    """Archive ``data`` (rhino3dm's encoding of the model) with the records of ``bulk`` at the end
    of its object table (the groups with plain names: :meth:`Bulk.for_rhino3dm` are added to the
    model before it is encoded).  ValueError when the archive is not laid out as expected."""
    t = _templates(int(version))
    if t is None:
        raise ValueError("no record templates for this archive version")
    top = _chunks(data, 32, len(data))
    table = [c for c in top if c[0] == _OBJECT_TABLE]
    layers = [c for c in top if c[0] == _LAYER_TABLE]
    if len(table) != 1 or len(layers) != 1 or top[-1][0] != _END_OF_FILE:
        raise ValueError("unexpected archive layout")
    (_, th, tlo, thi), (_, _, llo, lhi) = table[0], layers[0]
    end_of_table = _chunks(data, tlo, thi)[-1]
    if end_of_table[0] != _END_OF_TABLE:
        raise ValueError("the object table does not end as expected")
    groups = [g for g in bulk.groups if g.plain]
    index = _layer_indices(data, llo, lhi, {g.layer_id for g in groups})
    added = b"".join(b"".join(_records(t, g, index[g.layer_id])) for g in groups)
    at = end_of_table[1]
    head = data[:th] + struct.pack("<Iq", _OBJECT_TABLE, thi - tlo + len(added)) + data[tlo:at]
    body = head + added + data[at:top[-1][1]]
    return body + struct.pack("<Iqq", _END_OF_FILE, 8, len(body) + 20)


def add_to_model(f, bulk: Bulk) -> None:
    """The objects of ``bulk`` added to model ``f`` by rhino3dm, with the same ids."""
    import rhino3dm
    for g in bulk.groups:
        for j, (oid, name) in enumerate(zip(g.ids, g.names)):
            a = rhino3dm.ObjectAttributes()
            a.LayerIndex = g.layer_index
            a.Name = name
            a.Id = uuidlib.UUID(bytes_le=oid)
            for k, v in g.columns:
                a.SetUserString(k, v[j])
            if g.kind == TEXT_DOT:
                f.Objects.AddTextDot(g.texts[j], rhino3dm.Point3d(*map(float, g.points[j])), a)
            else:
                pts = rhino3dm.Point3dList(len(g.runs[j]))
                for p in np.asarray(g.runs[j], float).tolist():
                    pts.Add(*p)
                f.Objects.AddPolyline(pts, a)
