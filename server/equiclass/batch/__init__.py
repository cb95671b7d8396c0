"""Batch orchestration above ``io``: many files converted unattended.

  jobs     what a file of the batch is and how one runs (planning, :func:`run_one`)
  local    the files in local worker processes
  cluster  the files on a Dask cluster (``pip install "equiclass[dask]"``); the server's
           Dask backend connects through it too
  report   ``report.html`` and the picture of a result's panels (:func:`panels_svg`)
  run      :func:`run_batch`: plan, run (locally or on a cluster), summaries and report
"""
from .jobs import (
    INPUT_SUFFIXES,
    STATUS_FAILED,
    STATUS_NOT_CONVERGED,
    STATUS_OK,
    STATUS_SKIPPED,
    SUMMARY_FIELDS,
    BatchError,
    Job,
    collect_inputs,
    plan_jobs,
    run_one,
)
from .run import format_table, run_batch

__all__ = ["run_batch", "plan_jobs", "collect_inputs", "run_one", "format_table", "BatchError",
           "Job", "INPUT_SUFFIXES", "SUMMARY_FIELDS", "STATUS_OK", "STATUS_NOT_CONVERGED",
           "STATUS_SKIPPED", "STATUS_FAILED"]
