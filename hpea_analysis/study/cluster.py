"""The Dask client of a study or a tuning run: an embedded cluster or an existing scheduler.

Default: an embedded ``distributed.LocalCluster`` on loopback with one single-threaded worker
process per core (``n_workers=cores, threads_per_worker=1, processes=True``), started and
stopped here, its scheduler started with ``distributed.scheduler.allowed-failures = 0`` so that
a task lost to a dead worker reaches the client as ``KilledWorker`` (counted and resubmitted by
the caller) instead of a silent reschedule. ``scheduler=ADDRESS`` connects to an existing
cluster instead (which reschedules under its own setting).
"""

from __future__ import annotations

import os
from contextlib import contextmanager

__all__ = ["dask_client", "dashboard_link"]


@contextmanager
def dask_client(scheduler: str | None, workers: int | None, log):
    """``with dask_client(scheduler, workers, log) as (client, n_workers):`` (closed on exit)."""
    import dask
    from distributed import Client, LocalCluster

    cluster = None
    client = None
    try:
        if scheduler is None:
            n = int(workers or os.cpu_count() or 1)
            with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
                cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                       host="127.0.0.1", dashboard_address=":0")
                client = Client(cluster)
        else:
            client = Client(scheduler)
        n_workers = len(client.scheduler_info().get("workers", {}))
        link = dashboard_link(client)
        if link:
            log(f"dask dashboard: {link}")
        log(f"dask: {n_workers} workers at {client.scheduler.address}")
        yield client, n_workers
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


def dashboard_link(client) -> str:
    """The dashboard address when the scheduler serves one ("" otherwise)."""
    import importlib.util

    services = client.scheduler_info().get("services", {})
    if "dashboard" not in services or importlib.util.find_spec("bokeh") is None:
        return ""
    return client.dashboard_link
