"""Files written atomically: a temporary file beside the target, then ``os.replace``, so a reader
never sees half a file, a failed write leaves the old file (or none), and an input is never
written over.  Below every other module of the package (mesh files, .3dm, cut lists, reports)."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterable

__all__ = ["atomic_write", "write_text", "same_file"]


def same_file(a: Any, b: Any) -> bool:
    """True when paths ``a`` and ``b`` name the same file (resolving links and case)."""
    pa, pb = Path(a), Path(b)
    try:
        if pa.exists() and pb.exists():
            return os.path.samefile(pa, pb)
    except OSError:
        pass
    return os.path.normcase(str(pa.resolve())) == os.path.normcase(str(pb.resolve()))


def _file_mode(path: Path) -> int:
    """Permissions for a new file: those of the file it replaces, else 0o666 minus the umask
    (a temporary file is created private)."""
    try:
        return path.stat().st_mode & 0o7777
    except OSError:
        pass
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write(path: Any, write: Callable[[str], None], *, inputs: Iterable = ()) -> Path:
    """Call ``write(tmp_path)`` to write a temporary file beside ``path``, then rename it to
    ``path`` (``os.replace``: atomic on one file system).  On any error the temporary file is
    removed and ``path`` is untouched.  Refuses (ValueError) when ``path`` is one of ``inputs``.
    """
    path = Path(path)
    for src in inputs:
        if src is not None and same_file(path, src):
            raise ValueError(f"refusing to write over the input file {Path(src).name}; choose "
                             "another output path")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise FileNotFoundError(f"the output folder {folder} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=folder)
    os.close(fd)
    try:
        write(tmp)
        if not os.path.exists(tmp) or os.path.getsize(tmp) == 0:
            raise OSError(f"nothing was written to {path.name}")
        os.chmod(tmp, _file_mode(path))
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def write_text(path: Any, text: str, *, inputs: Iterable = ()) -> Path:
    """Write ``text`` (UTF-8, no newline translation) atomically with :func:`atomic_write`."""
    def write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
    return atomic_write(path, write, inputs=inputs)
