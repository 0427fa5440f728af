"""Running a study on Dask: the missing runs only, each result committed as it arrives.

Default: an embedded ``distributed.LocalCluster`` with one single-threaded worker process per
core (``n_workers=cores, threads_per_worker=1, processes=True``), started and stopped here;
``scheduler=ADDRESS`` uses an existing cluster instead. Runs are sent as tasks of ``batch``
runs (:func:`hpea_analysis.study.run.run_batch`) and collected with ``as_completed``; each
result is committed to the store (:class:`~hpea_analysis.study.store.StudyStore`) at once.

Resuming: the plan is recomputed and only the runs whose key is not in the store are sent, so
a rerun of a finished study computes nothing and an interrupted one (Ctrl-C, a killed client)
computes only what was in flight. A run lost to a dead worker is resubmitted and counted
(``lost_retried``): the embedded cluster's scheduler is started with
``distributed.scheduler.allowed-failures = 0`` so that such a loss reaches the client as
``KilledWorker`` instead of a silent reschedule (an external scheduler may reschedule silently
under its own setting; such reschedules cannot be counted here, and are never stored twice).
"""

from __future__ import annotations

import sqlite3
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from hpea_analysis.files import write_json
from hpea_analysis.study.cluster import (WAIT_LINE_S, ClusterError, dask_client, n_workers_of,
                                         worker_wait_s)
from hpea_analysis.study.plan import code_version
from hpea_analysis.study.planning import check_limits, fast_plan
from hpea_analysis.study.spec import StudySpec
from hpea_analysis.study.store import STORE_NAME, StudyStore, store_error

__all__ = ["StudyOutcome", "run_study", "limits_summary", "achievable_summary", "plan_digest", "versioned_batch", "versioned_rows", "CodeVersionMismatch",
           "ClusterRuns", "RESUBMITTED", "FAILED", "DONE", "MAX_RESUBMITS", "SUMMARY_NAME", "ROWS_CSV",
           "ROWS_JSON"]

#: Resubmissions of one task lost to dead workers before the study gives up on it.
MAX_RESUBMITS = 3
SUMMARY_NAME = "summary.json"
ROWS_CSV = "rows.csv"
ROWS_JSON = "rows.json"


@dataclass(frozen=True)
class StudyOutcome:
    """What one ``run_study`` call did (counts of runs)."""

    planned: int
    already_stored: int
    computed: int
    duplicates: int
    lost_retried: int
    task_errors: int
    run_errors: int
    incomplete: int
    workers: int
    wall_s: float

    @property
    def runs_per_s(self) -> float:
        return self.computed / self.wall_s if self.wall_s > 0 and self.computed else float("nan")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["runs_per_s"] = self.runs_per_s
        return d


def _progress(total: int, name: str, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=f"study {name}", file=sys.stderr, disable=not enabled,
                unit="run", dynamic_ncols=True, mininterval=0.5)


def run_study(spec: StudySpec, out: str | Path, scheduler: str | None = None,
              workers: int | None = None, batch: int = 1, progress: bool = True,
              log=None) -> StudyOutcome:
    """Run the runs of ``spec`` missing from ``out``'s store; write the exports and summary.

    Parameters
    ----------
    spec : StudySpec
    out : path
        The study folder (created): ``study.sqlite``, ``rows.csv``, ``rows.json``, ``summary.json``.
    scheduler : str, optional
        Address of an existing Dask scheduler; default an embedded ``LocalCluster``.
    workers : int, optional
        Worker processes of the embedded cluster (default: the number of cores).
    batch : int
        Runs per Dask task.
    progress : bool
        A progress bar (done / total, ETA) on stderr.
    log : callable, optional
        Where one-line messages go (default: stderr).
    """
    log = log or _log_default
    if batch < 1:
        raise ValueError(f"batch = {batch!r}: must be >= 1")
    t0 = time.perf_counter()
    runs = fast_plan(spec, log)  # validates everything before any cluster starts
    for w in check_limits(spec, runs):  # sim/limits.py, as `hpea simulate` applies it
        log(f"study {spec.name}: warning: {w}")
    version = code_version()
    out = Path(out)
    try:
        return _run_planned(spec, runs, version, out, scheduler, workers, batch, progress, log, t0)
    except sqlite3.DatabaseError as exc:  # met after the store opened (a disk error, a lock)
        raise store_error(out / STORE_NAME, exc) from None


def _run_planned(spec, runs, version, out, scheduler, workers, batch, progress, log, t0):
    from hpea_analysis.study.summary import write_summary

    counts = dict(computed=0, lost_retried=0, task_errors=0)
    n_workers = 0
    with StudyStore(out) as store:
        store.set_meta("study", spec.to_dict())
        store.set_meta("code_version", version)
        store.add_plan(plan_digest(runs), version, len(runs), spec.to_dict())
        done = store.keys()
        missing = [r for r in runs if r.key not in done]
        already = len(runs) - len(missing)
        others = len(done) - already
        log(f"study {spec.name}: {len(runs)} runs planned, {already} already stored, "
            f"{len(missing)} to compute"
            + (f" ({others} stored runs of other plans kept, not exported)" if others else ""))
        if missing:
            n_workers = _compute(missing, store, version, scheduler, workers, batch, progress,
                                 spec.name, counts, log)
        joins = []  # each case's physical limit, joined to every exported row
        limits = ach = None
        if spec.lower_bound:
            limits, join = _limits(spec, runs, store, scheduler, workers, progress, log)
            joins.append(join)
        if spec.achievable:
            ach, join = _achievables(spec, runs, store, scheduler, workers, log)
            joins.append(join)
        reqs = None
        if spec.requirements is not None:
            reqs, join = _robustness(spec, runs, store, scheduler, workers, progress, log)
            joins.append(join)
        if joins:
            store.decorate = lambda row: {**row, "row": _joined(joins, row["key"], row["row"])}
        keys = [r.key for r in runs]
        store.export_csv(out / ROWS_CSV, keys)
        store.export_json(out / ROWS_JSON, keys)
        rows = store.rows(keys)
        duplicates = store.duplicates
    summary = write_summary(spec, rows, out / SUMMARY_NAME)
    if reqs is not None:
        from hpea_analysis.study.robustness import requirements_summary

        summary["requirements"] = requirements_summary(rows, *reqs, spec.requirements)
        write_json(out / SUMMARY_NAME, summary)
    if limits is not None or ach is not None:
        from hpea_analysis.study.claims import distance_to_limit

        if limits is not None:
            summary["limits"] = limits_summary(rows, limits)
        if ach is not None:
            summary["achievable"] = achievable_summary(rows, ach)
        summary["distance_to_limit"] = distance_to_limit(summary)
        write_json(out / SUMMARY_NAME, summary)
    run_errors = sum(1 for r in rows if r["row"].get("error"))
    incomplete = sum(1 for r in rows if not r["row"].get("completed", False))
    return StudyOutcome(planned=len(runs), already_stored=already, computed=counts["computed"],
                        duplicates=duplicates, lost_retried=counts["lost_retried"],
                        task_errors=counts["task_errors"], run_errors=run_errors,
                        incomplete=incomplete, workers=n_workers, wall_s=time.perf_counter() - t0)


def _joined(joins, key: str, row: dict) -> dict:
    for join in joins:
        row = join(key, row)
    return row


def _compute_keyed(table, version, todo: dict, fn, args: tuple, name: str, label: str, store,
                   scheduler, workers, progress, log, lost) -> None:
    """``fn(ri, *args)`` for each ``key -> ri`` of ``todo`` on the cluster, the results kept in
    the store's keyed ``table`` every 50 and at the end; a task that raises gives ``lost(exc)``:
    the record to keep in its place, or None (left missing)."""
    from distributed import as_completed

    done: dict = {}
    with dask_client(scheduler, workers, log) as (client, _):
        futs = {client.submit(fn, ri, *args, pure=False, key=f"hpea-{name}-{k[:24]}"): k
                for k, ri in todo.items()}
        bar = _progress(len(futs), label, progress)
        try:
            for f in as_completed(futs):
                try:
                    done[futs[f]] = f.result()
                except Exception as exc:
                    rec = lost(exc)
                    if rec is not None:
                        done[futs[f]] = rec
                bar.update(1)
                if done and len(done) % 50 == 0:
                    table.store(store.con, done, version)
        finally:
            bar.close()
    table.store(store.con, done, version)


def _limits(spec, runs, store, scheduler, workers, progress, log) -> tuple[dict, object]:
    """The lower bound of every case of ``runs`` (computed where missing, on the cluster);
    returns ``{"computed", "errors", "cases"}`` and ``join(run_key, row)``, the row with its
    case's bound."""
    from hpea_analysis.study.bounds import (DEFAULT_TIGHTENINGS, LIMITS, compute_limit, limit_key,
                                            limits_version, with_limits)

    tt = DEFAULT_TIGHTENINGS
    of_key = {r.key: limit_key(r, tt) for r in runs}
    todo = LIMITS.missing(((of_key[r.key], r) for r in runs), store.con)
    version = limits_version()
    if todo:
        log(f"study {spec.name}: lower bounds of {len(todo)} case(s) to compute")
        _compute_keyed(LIMITS, version, todo, compute_limit, (tt,), "limit", f"{spec.name} bounds",
                       store, scheduler, workers, progress, log,
                       # a lost worker or task: counted, stored as an error
                       lambda exc: {"error": f"{type(exc).__name__}: {exc}", "rmse_mm": float("nan")})
    have = LIMITS.stored(store.con)
    errors = sum(1 for k in set(of_key.values()) if have.get(k, {}).get("error"))
    return ({"computed": len(todo), "errors": errors, "cases": len(set(of_key.values()))},
            lambda key, row: with_limits(row, have.get(of_key.get(key))))


def _robustness(spec, runs, store, scheduler, workers, progress, log) -> tuple[tuple, object]:
    """The requirements' robustness on every run of ``runs`` (each run replayed and monitored on
    the cluster where not stored yet; stored every 50 and at the end); returns ``(records,
    key_of)`` for the summary and ``join(run_key, row)``. A task lost with its worker is left
    missing (counted in the summary; a rerun computes it); a replay that raises is stored with
    its error."""
    from hpea_analysis.study.robustness import (ROBUSTNESS, compute_robustness, robustness_key,
                                                robustness_version, with_robustness)

    reqs = spec.requirements
    key_of = {r.key: robustness_key(r, reqs) for r in runs}
    todo = ROBUSTNESS.missing(((key_of[r.key], r) for r in runs), store.con)
    version = robustness_version()
    if todo:
        log(f"study {spec.name}: robustness of {len(reqs.names)} requirement(s) on {len(todo)} "
            "run(s) to compute (each run replayed and monitored, seconds per run)")

        def lost(exc):  # a lost worker or task: left missing, counted in the summary
            log(f"study {spec.name}: a robustness task was lost ({type(exc).__name__}: {exc}); "
                "not stored, a rerun computes it")

        _compute_keyed(ROBUSTNESS, version, todo, compute_robustness, (reqs,), "robustness",
                       f"{spec.name} robustness", store, scheduler, workers, progress, log, lost)
    have = ROBUSTNESS.stored(store.con)
    records = {k: have[k] for k in set(key_of.values()) if k in have}
    return ((records, key_of),
            lambda key, row: with_robustness(row, records.get(key_of.get(key)), reqs.names))


def _achievables(spec, runs, store, scheduler, workers, log) -> tuple[dict, object]:
    """The achievable reference of every case of ``runs`` (computed where missing, on the
    cluster, each stored as it finishes, a line logged per case); returns the counts and
    ``join(run_key, row)``. A task lost with its worker is counted and left missing (a rerun
    computes it); a solve that raises is stored with its error."""
    from hpea_analysis.study.bounds import (ACHIEVABLE, achievable_key, achievable_version,
                                            compute_achievable, with_achievable)

    of_key = {r.key: achievable_key(r) for r in runs}
    todo = ACHIEVABLE.missing(((of_key[r.key], r) for r in runs), store.con)
    version = achievable_version()
    case_of = {}
    for ri in runs:
        case_of.setdefault(of_key[ri.key], ri.case)
    lost = 0
    if todo:
        log(f"study {spec.name}: achievable references of {len(todo)} case(s) to compute "
            "(trajectory optimisation, minutes per case)")
        from distributed import as_completed

        with dask_client(scheduler, workers, log) as (client, _):
            futs = {client.submit(compute_achievable, ri, pure=False, key=f"hpea-achievable-{k[:24]}"): k
                    for k, ri in todo.items()}
            for i, f in enumerate(as_completed(futs), 1):
                k = futs[f]
                try:
                    rec = f.result()
                except Exception as exc:  # a lost worker or task: not a result, computed on a rerun
                    lost += 1
                    log(f"study {spec.name}: achievable {i} of {len(futs)}: case {case_of[k]} lost "
                        f"({type(exc).__name__}: {exc}); not stored, a rerun computes it")
                    continue
                ACHIEVABLE.store(store.con, {k: rec}, version)
                log(f"study {spec.name}: achievable {i} of {len(futs)}: case {case_of[k]} "
                    + (f"failed: {rec['error']}" if rec.get("error") else
                       f"{rec['rmse_mm']:.2f} mm ({rec['source']}; {rec['status']}; {rec['solve_s']:.0f} s)"))
    have = ACHIEVABLE.stored(store.con)
    keys = set(of_key.values())
    counts = {"computed": len(todo) - lost, "lost": lost, "cases": len(keys),
              "missing": sum(1 for k in keys if k not in have),
              "errors": sum(1 for k in keys if have.get(k, {}).get("error")),
              # a window stopped at IPOPT's iteration limit still gives a valid (replayed) figure
              "not_converged": sum(1 for k in keys if k in have and not have[k].get("error")
                                   and have[k].get("status") != "Solve_Succeeded"),
              "records": {k: have[k] for k in keys if k in have}, "case_of": case_of}
    return counts, lambda key, row: with_achievable(row, have.get(of_key.get(key)))


def _ratios_per_controller(rows: list[dict], field: str, counted: str, below: str,
                           scoped: bool = False) -> dict:
    """Per controller: its runs, those with a finite ratio ``field`` (``counted``), how many of
    them are below 1 (``below``), the smallest and the median ratio. With ``scoped``, a run off
    the bound's scope (``bound_scope_ok`` false) is counted as ``out_of_scope`` instead."""
    import math
    import statistics

    per: dict = {}
    for r in rows:
        x = r["row"]
        d = per.setdefault(r["controller"], {"runs": 0, counted: 0, **({"out_of_scope": 0} if scoped else {}),
                                             below: 0, "ratios": []})
        d["runs"] += 1
        ratio = x.get(field, math.nan)
        if scoped and not x.get("bound_scope_ok", True):
            d["out_of_scope"] += 1
        elif isinstance(ratio, float) and math.isfinite(ratio):
            d[counted] += 1
            d["ratios"].append(ratio)
            d[below] += ratio < 1.0
    for d in per.values():
        rs = d.pop("ratios")
        d[f"min_{field}"] = min(rs) if rs else math.nan
        d[f"median_{field}"] = statistics.median(rs) if rs else math.nan
    return per


def achievable_summary(rows: list[dict], ach: dict) -> dict:
    """Per case its achievable reference beside its lower bound; per controller the runs with a
    reference, the median and smallest RMSE / achievable and how many runs beat it (possible:
    the reference is an upper bound on the limit); and the references' own counts. A reference
    below its case's lower bound would be a bug of one of the two (counted)."""
    import math

    lb_of_case = {r["case"]: r["row"].get("lower_bound_mm", math.nan) for r in rows}
    cases = []
    for k, rec in sorted(ach["records"].items(), key=lambda kv: ach["case_of"][kv[0]]):
        c = ach["case_of"][k]
        lb = lb_of_case.get(c, math.nan)
        a = math.nan if rec.get("error") else float(rec["rmse_mm"])
        cases.append({"case": c, "lower_bound_mm": lb, "achievable_mm": a,
                      "achievable_over_bound": a / lb if lb > 0 and math.isfinite(a) else math.nan,
                      "source": rec.get("source", "-"), "status": rec.get("status", "-"),
                      "seed_rmse_mm": rec.get("seed_rmse_mm", {}), "solve_s": rec.get("solve_s", math.nan),
                      **({"error": rec["error"]} if rec.get("error") else {})})
    per = _ratios_per_controller(rows, "rmse_over_achievable", "with_achievable", "below_achievable")
    below = sum(1 for c in cases if c["achievable_mm"] < c["lower_bound_mm"])
    return {**{k: v for k, v in ach.items() if k not in ("records", "case_of")},
            "achievable_below_bound": below, "per_case": cases, "per_controller": per}


def limits_summary(rows: list[dict], limits: dict) -> dict:
    """Per controller: runs within the bound's scope, how many fall below it (none may), the
    smallest and median RMSE / lower bound; and the bound's own counts."""
    per = _ratios_per_controller(rows, "rmse_over_bound", "in_scope", "below_bound", scoped=True)
    from hpea_analysis.study.bounds import DEFAULT_TIGHTENINGS

    return {**limits, "tightenings": list(DEFAULT_TIGHTENINGS), "per_controller": per,
            "below_bound": sum(d["below_bound"] for d in per.values())}


def plan_digest(runs) -> str:
    """SHA-256 of a plan's run keys in plan order (the plan's identity in the store)."""
    import hashlib

    return hashlib.sha256("\n".join(r.key for r in runs).encode()).hexdigest()


class CodeVersionMismatch(RuntimeError):
    """A worker computed with another version of the code than the client's."""


def versioned_batch(chunk) -> tuple[str, list]:
    """Run ``chunk`` on a worker and return (the worker's code version, the rows).

    A worker on another machine may hold another version of the package; its rows would be
    stored under the client's version. :func:`versioned_rows` refuses them."""
    from hpea_analysis.study.run import run_batch

    return code_version(), run_batch(chunk)


def versioned_rows(result: tuple[str, list], version: str) -> list:
    """The rows of a :func:`versioned_batch` result, or :class:`CodeVersionMismatch` when the
    worker's code version is not ``version`` (the caller counts those runs as task errors)."""
    worker_version, rows = result
    if worker_version != version:
        raise CodeVersionMismatch(f"a worker runs code version {worker_version}, this client {version}: "
                                  f"install the same version of hpea_analysis on every worker")
    return rows


#: What :meth:`ClusterRuns.finished` says of a batch: lost with a dead worker and resubmitted,
#: failed for good (a task error or another code version; nothing to store), or done.
RESUBMITTED, FAILED, DONE = "resubmitted", "failed", "done"


class ClusterRuns:
    """Batches of runs on a Dask cluster, collected as they finish (``hpea study``, ``hpea tune``).

    :meth:`submit` sends a batch (a list of :class:`~hpea_analysis.study.plan.RunInput`) with a
    payload of the caller's; :meth:`finished` yields ``(batch, payload, status, rows_or_reason)``
    as each completes: a batch lost with a dead worker (``KilledWorker``) is resubmitted, at most
    :data:`MAX_RESUBMITS` times, and reported :data:`RESUBMITTED`; a task error or a worker of
    another code version (:func:`versioned_rows`) is :data:`FAILED` with its reason; otherwise
    :data:`DONE` with the rows. Batches may be submitted while iterating. The caller counts and
    logs (per run or per trial); :meth:`cancel` drops what is still pending.
    """

    def __init__(self, client, version: str, tag: str, log=None):
        from distributed import as_completed

        self.client, self.version, self.tag = client, version, tag
        self.log = log or _log_default
        self._ac = as_completed()
        self._pending: dict = {}
        self._n = 0

    def submit(self, batch: list, payload=None, attempt: int = 0) -> None:
        # a task key of its own for every submission (two trials may ask for the same inputs)
        self._n += 1
        f = self.client.submit(versioned_batch, batch, pure=False,
                               key=f"{self.tag}-{batch[0].key[:24]}-{attempt}-{self._n}")
        self._pending[f] = (batch, payload, attempt)
        self._ac.add(f)

    def finished(self):
        from concurrent.futures import CancelledError

        from distributed.scheduler import KilledWorker

        watch = _Watch(self.client, self.log)
        while True:
            done = self._ac.next_batch(block=False)
            if not done:
                if self._ac.is_empty():
                    return
                watch.check()
                time.sleep(POLL_S)
                continue
            for f in done:
                batch, payload, attempt = self._pending.pop(f)
                if f.status in ("cancelled", "lost"):  # never cancelled here: the scheduler is gone
                    raise ClusterError(watch.lost())
                if f.status == "error":
                    exc = f.exception()
                    if isinstance(exc, KilledWorker) and attempt < MAX_RESUBMITS:
                        self.submit(batch, payload, attempt + 1)
                        yield batch, payload, RESUBMITTED, None
                    else:
                        yield batch, payload, FAILED, f"task failed ({type(exc).__name__}: {exc})"
                    continue
                try:
                    rows = versioned_rows(f.result(), self.version)
                except CodeVersionMismatch as exc:
                    yield batch, payload, FAILED, str(exc)
                    continue
                except (CancelledError, OSError):
                    raise ClusterError(watch.lost()) from None
                yield batch, payload, DONE, rows

    def cancel(self) -> None:
        from hpea_analysis.study.cluster import quiet_distributed

        if self._pending and self.client.status == "running":
            with quiet_distributed():
                try:
                    self.client.cancel(list(self._pending))
                except Exception:  # the scheduler is gone: nothing to cancel there
                    pass
        self._pending.clear()


#: Seconds between two looks at the finished tasks while none is ready.
POLL_S = 0.05
#: Seconds between two looks at the cluster's health (connected, workers) while waiting.
HEALTH_S = 5.0
#: Seconds a client may stay disconnected from its scheduler before the cluster is lost.
RECONNECT_S = 10.0


class _Watch:
    """The health of a client's cluster while its tasks run: a scheduler disconnected for
    :data:`RECONNECT_S` is lost; a scheduler without workers is waited for, with a line every
    :data:`~hpea_analysis.study.cluster.WAIT_LINE_S`, for at most
    :func:`~hpea_analysis.study.cluster.worker_wait_s` (:class:`ClusterError` after)."""

    def __init__(self, client, log):
        self.client, self.log = client, log
        self.address = getattr(client, "hpea_address", None) or "(embedded)"
        self.next = time.monotonic() + HEALTH_S
        self.disconnected = None
        self.no_worker = None
        self.next_line = 0.0

    def lost(self) -> str:
        return f"lost the Dask scheduler at {self.address} during the run"

    def check(self) -> None:
        now = time.monotonic()
        if now < self.next:
            return
        self.next = now + HEALTH_S
        if self.client.status != "running":
            self.disconnected = self.disconnected or now
            if now - self.disconnected >= RECONNECT_S:
                raise ClusterError(self.lost())
            return
        self.disconnected = None
        try:
            n = n_workers_of(self.client)
        except Exception:  # the scheduler went away between two looks
            return
        if n:
            self.no_worker = None
            return
        self.no_worker = self.no_worker or now
        wait = worker_wait_s()
        if now - self.no_worker >= wait:
            raise ClusterError(f"every Dask worker left the scheduler at {self.address} and none "
                               f"joined within {wait:g} s (HPEA_WORKER_WAIT_S)")
        if now >= self.next_line:
            self.log(f"dask: no worker at {self.address}; waiting up to {wait:g} s for one")
            self.next_line = now + WAIT_LINE_S


def _log_default(m: str) -> None:
    print(m, file=sys.stderr, flush=True)


def _compute(missing, store, version, scheduler, workers, batch, progress, name, counts, log) -> int:
    with dask_client(scheduler, workers, log) as (client, n_workers):
        runs = ClusterRuns(client, version, "hpea-run", log)
        try:
            for i in range(0, len(missing), batch):
                runs.submit(missing[i:i + batch])
            bar = _progress(len(missing), name, progress)
            try:
                for chunk, _, status, out in runs.finished():
                    if status == RESUBMITTED:
                        counts["lost_retried"] += len(chunk)
                        log(f"study {name}: {len(chunk)} run(s) lost to a dead worker, resubmitted")
                    elif status == FAILED:
                        counts["task_errors"] += len(chunk)
                        log(f"study {name}: {out}; {len(chunk)} run(s) not stored")
                        bar.update(len(chunk))
                    else:
                        for res in out:
                            if store.put(res, version):
                                counts["computed"] += 1
                            bar.update(1)
            except ClusterError as exc:
                raise ClusterError(
                    f"study {name}: {exc}: {counts['computed']} runs finished and stored in "
                    f"{store.path}, {len(missing) - counts['computed']} not computed; rerun the "
                    "same command to compute only those") from None
            finally:
                bar.close()
            return n_workers
        finally:
            runs.cancel()
