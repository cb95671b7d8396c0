"""Results kept in memory, keyed by a hash of the validated mesh and the options.

The time limit is not part of the key: a converged result answers any later request, and a result
that stopped at its time limit answers requests with the same or a shorter limit.  Each entry also
keeps the encodings built from it (rhino3dm archives are the slow part of a Hops answer), so an
identical solve is answered without solving or encoding again.
"""
from __future__ import annotations

import hashlib
import json
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import numpy as np

from ..core.options import Options


def mesh_key(vertices: np.ndarray, faces: np.ndarray) -> str:
    """sha256 of the mesh arrays (float64, int64, C order)."""
    h = hashlib.sha256()
    V = np.ascontiguousarray(vertices, dtype=np.float64)
    F = np.ascontiguousarray(faces, dtype=np.int64)
    h.update(b"V%d:" % V.shape[0])
    h.update(V.tobytes())
    h.update(b"F%d:" % F.shape[0])
    h.update(F.tobytes())
    return h.hexdigest()


def result_key(vertices: np.ndarray, faces: np.ndarray, options: Options,
               mesh: Optional[str] = None) -> str:
    """sha256 of the mesh (its :func:`mesh_key`, given or computed) and the options except
    ``time_limit``."""
    h = hashlib.sha256()
    h.update((mesh or mesh_key(vertices, faces)).encode())
    opts = options.to_dict()
    opts.pop("time_limit", None)
    h.update(json.dumps(opts, sort_keys=True, default=str).encode())
    return h.hexdigest()


@dataclass
class Entry:
    result: Any
    time_limit: float
    mesh: Optional[str] = None
    extras: dict = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def answers(self, time_limit: float) -> bool:
        return bool(self.result.converged) or self.time_limit >= time_limit

    def extra(self, name: str, build: Callable[[], Any]) -> Any:
        """A value derived from the result, built once (e.g. an encoded mesh)."""
        with self.lock:
            if name not in self.extras:
                self.extras[name] = build()
            return self.extras[name]


class ResultCache:
    """A thread-safe LRU of :class:`Entry` (``size`` 0 disables caching)."""

    def __init__(self, size: int = 32, max_faces: int = 1_000_000):
        self.size = int(size)
        self.max_faces = int(max_faces)  # total faces kept: big meshes make big entries
        self._faces = 0
        self._d: OrderedDict = OrderedDict()
        self._by_mesh: dict = {}  # mesh key -> result key of its newest entry (warm starts)
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key: str, time_limit: float) -> Optional[Entry]:
        with self._lock:
            e = self._d.get(key)
            if e is not None and e.answers(time_limit):
                self._d.move_to_end(key)
                self.hits += 1
                return e
            self.misses += 1
            return None

    def peek(self, key: str) -> Optional[Entry]:
        """The entry of ``key`` whatever its time limit, without counting a hit or a miss."""
        with self._lock:
            return self._d.get(key)

    def latest_for_mesh(self, mesh: str) -> Optional[Entry]:
        """The newest entry of this mesh (any options), or None."""
        with self._lock:
            key = self._by_mesh.get(mesh)
            return self._d.get(key) if key is not None else None

    def put(self, key: str, result: Any, time_limit: float, mesh: Optional[str] = None) -> Entry:
        e = Entry(result=result, time_limit=float(time_limit), mesh=mesh)
        if self.size <= 0:
            return e
        with self._lock:
            if mesh is not None:
                self._by_mesh[mesh] = key
            old = self._d.get(key)
            # never replace a better answer by a worse one
            if old is not None and (old.result.converged or old.time_limit >= e.time_limit) \
                    and not e.result.converged:
                self._d.move_to_end(key)
                return old
            if old is not None:
                self._faces -= _faces(old)
            self._d[key] = e
            self._d.move_to_end(key)
            self._faces += _faces(e)
            while len(self._d) > 1 and (len(self._d) > self.size or self._faces > self.max_faces):
                gone_key, gone = self._d.popitem(last=False)
                self._faces -= _faces(gone)
                if gone.mesh is not None and self._by_mesh.get(gone.mesh) == gone_key:
                    del self._by_mesh[gone.mesh]
        return e

    def stats(self) -> dict:
        with self._lock:
            return {"entries": len(self._d), "size": self.size, "faces": self._faces,
                    "max_faces": self.max_faces, "hits": self.hits, "misses": self.misses}

    def clear(self) -> None:
        with self._lock:
            self._d.clear()
            self._by_mesh.clear()
            self._faces = 0


def _faces(e: Entry) -> int:
    try:
        return int(len(e.result.faces))
    except TypeError:
        return 0
