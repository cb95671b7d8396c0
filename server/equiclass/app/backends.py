"""The solver backend of ``equiclass serve --workers N [--scheduler ADDRESS]``, chosen by name: worker
processes, the calling thread, or a Dask cluster (see :mod:`equiclass.app.executor` and
:mod:`equiclass.app.dask_executor`)."""
from __future__ import annotations

from typing import Any, Callable, Optional

from .dask_executor import DaskExecutor
from .executor import InlineExecutor, ProcessExecutor, SolveExecutor

__all__ = ["make_executor"]


def make_executor(workers: int = 0, scheduler: Optional[str] = None, *,
                  queue_size: Optional[int] = None,
                  warm: Optional[Callable[[], Any]] = None) -> SolveExecutor:
    """The backend for ``equiclass serve --workers N [--scheduler ADDRESS]``.

    scheduler None or "process": :class:`ProcessExecutor` with ``workers`` processes (0: one per
    core) and at most ``queue_size`` waiting solves, each process running ``warm()`` first; "inline": :class:`InlineExecutor`;
    "local:N" or "tcp://host:port": ``equiclass.app.dask_executor.DaskExecutor(scheduler)``,
    with ``warm()`` run in a background thread of this process (where a Dask server builds the
    outputs of its answers).
    """
    workers = int(workers or 0)
    if workers < 0:
        raise ValueError(f"workers must be >= 0 (0: one per core), got {workers}")
    if scheduler in (None, "", "process"):
        return ProcessExecutor(workers or None, queue_size=queue_size, warm=warm)
    if scheduler == "inline":
        return InlineExecutor(workers or 1)
    s = str(scheduler)
    if s.startswith("local:") or "://" in s:
        return DaskExecutor(s, queue_size=queue_size, warm=warm)   # no Dask: ClusterError
    raise ValueError(f"unknown scheduler {s!r}: use 'process' (worker processes, the default), "
                     "'inline', 'local:N' or 'tcp://host:port' (Dask)")
