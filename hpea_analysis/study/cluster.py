"""The Dask client of a study or a tuning run: an embedded cluster or an existing scheduler.

Default: an embedded ``distributed.LocalCluster`` on loopback with one single-threaded worker
process per core (``n_workers=cores, threads_per_worker=1, processes=True``), started and
stopped here, its scheduler started with ``distributed.scheduler.allowed-failures = 0`` so that
a task lost to a dead worker reaches the client as ``KilledWorker`` (counted and resubmitted by
the caller) instead of a silent reschedule. ``scheduler=ADDRESS`` connects to an existing
cluster instead (which reschedules under its own setting).

An existing scheduler is met with one line for every fault, never a traceback
or a silent wait:

* the address is parsed before anything starts (:func:`parse_scheduler_address`: ``HOST:PORT``
  or ``tcp://HOST:PORT``; anything else is a :class:`~hpea_analysis.params.ParameterError`,
  exit 2);
* the connection is tried for :data:`CONNECT_TIMEOUT_S` (a line names the address first): a
  host that does not resolve, a closed port, or a port that does not answer Dask's handshake as
  a scheduler raise :class:`ClusterError` naming the address;
* a scheduler without workers is waited for, with a line every :data:`WAIT_LINE_S`, for at most
  :data:`WORKER_WAIT_S` (environment variable ``HPEA_WORKER_WAIT_S`` overrides it), then
  :class:`ClusterError` (the choice: stop with a stated timeout rather than wait forever, so a
  forgotten ``dask worker`` is an answer, not a hang). The same wait applies when every worker
  leaves during a run;
* a scheduler lost during a run ends it with :class:`ClusterError` (the caller has committed
  every finished run; a rerun computes only the rest).

``hpea study`` and ``hpea tune`` print a :class:`ClusterError` as one line and exit with
:data:`EXIT_CLUSTER` (sysexits ``EX_UNAVAILABLE``).
"""

from __future__ import annotations

import logging
import os
import re
import socket
import time
from contextlib import contextmanager

from hpea_analysis.params import ParameterError

__all__ = ["dask_client", "dashboard_link", "parse_scheduler_address", "ClusterError",
           "CONNECT_TIMEOUT_S", "WORKER_WAIT_S", "WAIT_LINE_S", "EXIT_CLUSTER", "worker_wait_s",
           "quiet_distributed"]

#: Seconds to reach an existing scheduler (TCP connect plus Dask's handshake).
CONNECT_TIMEOUT_S = 10.0
#: Seconds to wait for a first worker (at the start, or after every worker left) before stopping.
WORKER_WAIT_S = 120.0
#: Seconds between two "still waiting" lines.
WAIT_LINE_S = 10.0
#: Exit status of ``hpea study`` / ``hpea tune`` when the cluster is unreachable, has no worker
#: or is lost (sysexits ``EX_UNAVAILABLE``).
EXIT_CLUSTER = 69

_SCHEMES = ("tcp", "tls")
_HOST = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9]([A-Za-z0-9.\-_]*[A-Za-z0-9])?)$")


class ClusterError(RuntimeError):
    """The Dask cluster is unreachable, has no worker, or was lost (one line, naming it)."""


def worker_wait_s() -> float:
    """:data:`WORKER_WAIT_S`, or the environment's ``HPEA_WORKER_WAIT_S`` (seconds)."""
    v = os.environ.get("HPEA_WORKER_WAIT_S")
    if v is None:
        return WORKER_WAIT_S
    try:
        s = float(v)
    except ValueError:
        raise ParameterError(f"HPEA_WORKER_WAIT_S = {v!r}: expected a number of seconds") from None
    if not s >= 0:
        raise ParameterError(f"HPEA_WORKER_WAIT_S = {v!r}: must be >= 0 seconds")
    return s


def parse_scheduler_address(address: str) -> str:
    """``tcp://HOST:PORT`` from ``HOST:PORT`` or ``SCHEME://HOST:PORT`` (scheme tcp or tls).

    Raises
    ------
    ParameterError
        Anything else (a missing or non-numeric port, a port outside 1-65535, another scheme,
        an empty host), naming the option.
    """
    a = str(address).strip()
    what = f"--scheduler {address!r}"
    scheme, sep, rest = a.partition("://")
    if not sep:
        scheme, rest = "tcp", a
    if scheme not in _SCHEMES:
        raise ParameterError(f"{what}: not a Dask scheduler address (expected HOST:PORT or "
                             f"tcp://HOST:PORT; scheme {scheme!r} is not one of {list(_SCHEMES)})")
    host, colon, port = rest.rpartition(":")
    if not colon or not host or not _HOST.match(host):
        raise ParameterError(f"{what}: not a Dask scheduler address (expected HOST:PORT or "
                             "tcp://HOST:PORT, e.g. tcp://127.0.0.1:8786)")
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ParameterError(f"{what}: port {port!r} is not a number in 1-65535")
    return f"{scheme}://{host}:{int(port)}"


def _probe(address: str, timeout: float) -> dict:
    """Reach the scheduler at ``address`` within ``timeout`` seconds: its identity, or
    :class:`ClusterError` saying why not."""
    import asyncio

    _, rest = address.split("://", 1)
    host, _, port = rest.rpartition(":")
    host = host.strip("[]")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except socket.gaierror as exc:
        raise ClusterError(f"Dask scheduler {address}: unknown host {host!r} ({exc.strerror})") from None
    except (TimeoutError, socket.timeout):
        raise ClusterError(f"Dask scheduler {address}: no answer within {timeout:g} s") from None
    except OSError as exc:
        raise ClusterError(f"Dask scheduler {address}: cannot connect ({exc.strerror or exc}); "
                           "is `dask scheduler` running there?") from None

    async def identity():
        from distributed.core import rpc

        r = rpc(address, timeout=timeout)
        try:
            return await r.identity()
        finally:
            await r.close_rpc()

    async def bounded():
        return await asyncio.wait_for(identity(), timeout)

    try:
        with quiet_distributed():
            ident = asyncio.run(bounded())
    except Exception:  # a timeout, a closed stream, garbage decoded as a message
        ident = None
    if not isinstance(ident, dict) or ident.get("type") != "Scheduler":
        raise ClusterError(f"{address} does not answer as a Dask scheduler within {timeout:g} s "
                           "(another service on that port?)")
    return ident


@contextmanager
def quiet_distributed():
    """Silence distributed's loggers (their reconnect tracebacks after a lost scheduler)."""
    log = logging.getLogger("distributed")
    level = log.level
    log.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        log.setLevel(level)


def n_workers_of(client) -> int:
    """Workers now connected to the client's scheduler (an RPC)."""
    return len(client.nthreads())


def wait_for_workers(client, address: str, log, wait_s: float | None = None) -> int:
    """Wait until at least one worker is connected (a line every :data:`WAIT_LINE_S`); the
    number of workers, or :class:`ClusterError` after ``wait_s`` (default :func:`worker_wait_s`)."""
    wait_s = worker_wait_s() if wait_s is None else wait_s
    n = n_workers_of(client)
    if n:
        return n
    t0 = time.monotonic()
    log(f"dask: no worker has joined the scheduler at {address}; waiting up to {wait_s:g} s "
        f"(start one with `dask worker {address}`)")
    next_line = t0 + WAIT_LINE_S
    while True:
        n = n_workers_of(client)
        if n:
            log(f"dask: {n} worker{'s' if n != 1 else ''} joined after {time.monotonic() - t0:.0f} s")
            return n
        now = time.monotonic()
        if now - t0 >= wait_s:
            raise ClusterError(f"no Dask worker joined the scheduler at {address} within "
                               f"{wait_s:g} s (HPEA_WORKER_WAIT_S): start workers with "
                               f"`dask worker {address}` and rerun")
        if now >= next_line:
            log(f"dask: still no worker at {address} after {now - t0:.0f} s")
            next_line = now + WAIT_LINE_S
        time.sleep(min(0.5, max(0.0, wait_s - (now - t0))))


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
            n_workers = len(client.scheduler_info().get("workers", {}))
        else:
            address = parse_scheduler_address(scheduler)
            log(f"dask: connecting to the scheduler at {address} (timeout {CONNECT_TIMEOUT_S:g} s)")
            _probe(address, CONNECT_TIMEOUT_S)
            try:
                with quiet_distributed():
                    client = Client(address, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError) as exc:
                raise ClusterError(f"Dask scheduler {address}: cannot connect ({exc})") from None
            n_workers = wait_for_workers(client, address, log)
        client.hpea_address = client.scheduler.address
        link = dashboard_link(client)
        if link:
            log(f"dask dashboard: {link}")
        log(f"dask: {n_workers} workers at {client.scheduler.address}")
        yield client, n_workers
    finally:
        if client is not None:
            lost = client.status != "running"
            with quiet_distributed():
                try:
                    client.close(timeout=2 if lost else None)
                except Exception:  # a lost scheduler: nothing left to close cleanly
                    pass
        if cluster is not None:
            cluster.close()


def dashboard_link(client) -> str:
    """The dashboard address when the scheduler serves one ("" otherwise)."""
    import importlib.util

    services = client.scheduler_info().get("services", {})
    if "dashboard" not in services or importlib.util.find_spec("bokeh") is None:
        return ""
    return client.dashboard_link
