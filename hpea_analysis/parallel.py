"""The one local process pool: ``[fn(*job) for job in jobs]`` on a few worker processes, in order.

The analyses that fan out short, independent runs inside one command (the identification's
search, the report's sensitivity runs) use :func:`process_map`; studies and tunings, long and
resumable, run on the Dask engine of :mod:`hpea_analysis.study` instead. Workers are forked where
the platform can (they inherit the compiled kernels, so none compiles again); a worker's
exception reaches the caller unchanged. A bottom module: it imports nothing of the package.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Callable, Sequence

__all__ = ["default_workers", "process_map", "WORKERS_ENV"]

#: Environment variable that sets the default number of worker processes.
WORKERS_ENV = "HPEA_WORKERS"


def default_workers() -> int:
    """``$HPEA_WORKERS`` when it is an integer (at least 1), else ``min(2, cpu_count)``."""
    try:
        return max(1, int(os.environ[WORKERS_ENV]))
    except (KeyError, ValueError):
        return max(1, min(2, os.cpu_count() or 1))


def process_map(fn: Callable[..., Any], jobs: Sequence[tuple], workers: int | None = None,
                on_done: Callable[[int], None] | None = None) -> list:
    """``[fn(*job) for job in jobs]``, on ``workers`` processes (default :func:`default_workers`;
    1 runs here, in this process). ``on_done(i)`` is called as job ``i`` finishes (in the order
    they finish: a progress bar's hook); the list is in the order of ``jobs``."""
    workers = default_workers() if workers is None else int(workers)
    out: list = [None] * len(jobs)
    if workers <= 1 or len(jobs) <= 1:
        for i, job in enumerate(jobs):
            out[i] = fn(*job)
            if on_done is not None:
                on_done(i)
        return out
    ctx = multiprocessing.get_context("fork") if "fork" in multiprocessing.get_all_start_methods() else None
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx) as pool:
        futs = {pool.submit(fn, *job): i for i, job in enumerate(jobs)}
        for f in as_completed(futs):
            out[futs[f]] = f.result()
            if on_done is not None:
                on_done(futs[f])
    return out
