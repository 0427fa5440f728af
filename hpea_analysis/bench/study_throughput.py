"""Study throughput: runs per second of a small fixed study on 1 and 2 Dask workers, in
bench.json (goal: 2 workers >= 1.8x one).

The study engine itself (:func:`hpea_analysis.study.engine.run_study`) runs a fixed study
(:data:`THROUGHPUT_STUDY`: the linear controller and MPC3 on the paper-like scenario at half
its durations, a drawn load mass, sensor noise) into a fresh temporary study folder, on a real
``distributed.LocalCluster`` on loopback with single-threaded worker processes, started the way
the engine starts its embedded cluster (:func:`hpea_analysis.study.cluster.dask_client`), with
1 worker and with 2, in interleaved rounds (1, 2, 1, 2, ...: on a shared machine one round's
figure moves with the load, measured 1.24x and 3.01x in two single-round bench runs ten
minutes apart), each on a fresh cluster and a fresh study folder; the figure of a worker count
is the median over its rounds. Before the timed study every worker runs two untimed runs
(``Client.run``: numba compilation and imports happen once per worker process, at any study
size, and are not the steady-state throughput the goal is about). The figure is the engine's
own ``StudyOutcome.runs_per_s`` (runs computed / the engine call's wall time: plan, store,
tasks, exports). The workers the cluster had and the workers that actually ran a task (from
the scheduler's task stream) are recorded, and so are lost, failed and erroneous runs.

Scheduling: the stage runs under the normal policy (the way a user runs a study). When
``hpea bench`` holds ``SCHED_FIFO`` (``--sched auto``/``fifo``), the process drops to
``SCHED_OTHER`` for this stage, so the worker processes it starts do not inherit the real-time
policy (they do otherwise: measured, a worker started from a ``SCHED_FIFO`` parent reports
policy 1), and takes ``SCHED_FIFO`` back afterwards; the record says which policy it ran under.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable

__all__ = ["THROUGHPUT_STUDY", "WORKER_COUNTS", "ROUNDS", "throughput_study", "study_throughput"]

#: The fixed study: 8 cases x (linear, MPC3) = 16 runs of 6 s simulated each.
THROUGHPUT_STUDY: dict[str, Any] = {
    "name": "bench_throughput", "seed": 15, "runs": 8, "controllers": ["linear", "mpc3"],
    "description": "hpea bench: study throughput on 1 and 2 workers",
    "scenario": {"base": "paper", "time_scale": 0.5},
    "factors": {"plant": {"m_L": {"dist": "normal", "mean": 10.0, "sigma": 1.0, "lower": 8.0,
                                  "upper": 12.0}}},
    "noise": {"position_sigma_m": 1e-5, "pressure_sigma_Pa": 500.0},
    "lower_bound": False,  # the goal measures runs per second; a case's bound is other work
}
#: Worker counts measured; the goal compares the second with the first.
WORKER_COUNTS = (1, 2)
#: Interleaved rounds of ``hpea bench`` (each round measures every worker count once).
ROUNDS = 3
#: Counts summed over the rounds of a worker count (the others are the median round's or, for
#: the worker counts, the smallest over the rounds).
_SUMMED = ("tasks", "planned", "computed", "lost_retried", "task_errors", "run_errors", "incomplete",
           "duplicates", "warmup_errors")
_LEAST = ("cluster_workers", "engine_workers", "workers_used", "warmup_workers")


def throughput_study(runs: int | None = None, time_scale: float | None = None):
    """:data:`THROUGHPUT_STUDY` as a validated study (``runs`` cases and ``time_scale`` overridden
    when given: the tests use a tinier one)."""
    from hpea_analysis.study.spec import study_from_mapping

    d = dict(THROUGHPUT_STUDY)
    if runs is not None:
        d["runs"] = int(runs)
    if time_scale is not None:
        d["scenario"] = dict(d["scenario"], time_scale=float(time_scale))
    return study_from_mapping(d, origin="hpea_analysis.bench.study_throughput")


def _one(spec, n: int, folder: Path, batch: int, log) -> dict[str, Any]:
    from distributed import get_task_stream

    from hpea_analysis.study.cluster import dask_client
    from hpea_analysis.study.engine import run_study
    from hpea_analysis.study.plan import plan
    from hpea_analysis.study.run import run_batch

    runs = plan(spec)
    warm = [next(r for r in runs if r.controller == c) for c in spec.controllers]
    t0 = time.perf_counter()
    with dask_client(None, n, log) as (client, cluster_workers):
        started = time.perf_counter() - t0
        t1 = time.perf_counter()
        warmed = client.run(run_batch, warm)  # every worker, untimed
        warm_s = time.perf_counter() - t1
        warm_errors = sum(1 for rows in warmed.values() for r in rows if r["row"].get("error"))
        with get_task_stream(client) as ts:
            o = run_study(spec, folder, scheduler=client.scheduler.address, batch=batch,
                          progress=False, log=lambda m: None)
        used = sorted({t.get("worker") for t in ts.data if t.get("worker")})
    return {"workers_requested": n, "cluster_workers": int(cluster_workers),
            "engine_workers": int(o.workers), "workers_used": len(used), "tasks": len(ts.data),
            "planned": o.planned, "computed": o.computed, "wall_s": o.wall_s, "runs_per_s": o.runs_per_s,
            "lost_retried": o.lost_retried, "task_errors": o.task_errors, "run_errors": o.run_errors,
            "incomplete": o.incomplete, "duplicates": o.duplicates, "cluster_start_s": started,
            "warmup_s": warm_s, "warmup_workers": len(warmed), "warmup_errors": warm_errors}


@contextmanager
def _normal_policy():
    """Run the block under ``SCHED_OTHER``; yields the policy text; restores a real-time policy."""
    try:
        pol = os.sched_getscheduler(0)
        rt = pol in (os.SCHED_FIFO, os.SCHED_RR)
        param = os.sched_getparam(0)
    except (AttributeError, OSError):
        yield "unknown"
        return
    if not rt:
        yield "SCHED_OTHER"
        return
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    try:
        yield "SCHED_OTHER (dropped from the real-time policy for this stage)"
    finally:
        try:
            os.sched_setscheduler(0, pol, param)
        except OSError:
            pass


def _combine(rounds: list[dict]) -> dict[str, Any]:
    """A worker count's rounds as one record: runs/s and wall time of the median round, counts
    summed, worker counts the smallest of any round (a round where fewer workers ran shows)."""
    order = sorted(range(len(rounds)), key=lambda i: rounds[i]["runs_per_s"]
                   if math.isfinite(rounds[i]["runs_per_s"]) else -math.inf)
    med = dict(rounds[order[len(order) // 2]])
    for k in _SUMMED:
        med[k] = sum(r[k] for r in rounds)
    for k in _LEAST:
        med[k] = min(r[k] for r in rounds)
    med["runs_per_s_rounds"] = [r["runs_per_s"] for r in rounds]
    med["wall_s_rounds"] = [r["wall_s"] for r in rounds]
    med["rounds"] = len(rounds)
    return med


def study_throughput(spec=None, worker_counts=WORKER_COUNTS, batch: int = 1, rounds: int = ROUNDS,
                     progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Runs per second of ``spec`` (default :func:`throughput_study`) on each worker count,
    ``rounds`` interleaved rounds.

    Returns
    -------
    dict
        The study (name, cases, controllers, scenario and its length), ``batch``, ``rounds``, the
        machine's cores and load, one record per worker count (``by_workers``, keyed by the count
        as text: the median round's runs/s and wall time with every round's beside them
        (``runs_per_s_rounds``), the workers the cluster had, the engine saw and that ran tasks
        (the smallest over the rounds), lost / failed / erroneous runs and the planned and
        computed runs (summed over the rounds), cluster start and warm-up times) and
        ``ratio_2_over_1`` (median runs/s on 2 workers over that on 1; NaN unless both were
        measured and every planned run was computed); ``ratio_rounds``: each round's own ratio.
    """
    if rounds < 1:
        raise ValueError(f"rounds = {rounds!r}: must be >= 1")
    spec = throughput_study() if spec is None else spec
    log = progress or (lambda m: None)
    rec: dict[str, Any] = {"study": spec.name, "cases": spec.runs, "controllers": list(spec.controllers),
                           "planned_runs": None, "scenario": spec.scenario.name,
                           "scenario_duration_s": float(sum(g.duration for g in spec.scenario.segments)),
                           "batch": int(batch), "rounds": int(rounds), "cores": os.cpu_count(),
                           "by_workers": {}}
    try:
        rec["loadavg_before"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        rec["loadavg_before"] = None
    with _normal_policy() as policy, tempfile.TemporaryDirectory(prefix="hpea-bench-study-") as tmp:
        rec["sched_policy"] = policy
        per: dict[str, list] = {str(n): [] for n in worker_counts}
        for i in range(rounds):
            for n in worker_counts:
                log(f"[bench] study throughput: {spec.name} on {n} worker(s), round {i + 1} of {rounds} ...")
                r = _one(spec, int(n), Path(tmp) / f"round_{i}_workers_{n}", batch, log)
                rec["planned_runs"] = r["planned"]
                per[str(n)].append(r)
        rec["by_workers"] = {k: _combine(v) for k, v in per.items()}
        if "1" in per and "2" in per:
            rec["ratio_rounds"] = [b["runs_per_s"] / a["runs_per_s"] if a["runs_per_s"] > 0 else math.nan
                                   for a, b in zip(per["1"], per["2"])]
    b = rec["by_workers"]
    ok = all(b.get(k, {}).get("computed") == b.get(k, {}).get("planned") and b.get(k, {}).get("planned")
             for k in ("1", "2"))
    rec["ratio_2_over_1"] = (b["2"]["runs_per_s"] / b["1"]["runs_per_s"]) if ok else math.nan
    try:
        rec["loadavg_after"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        rec["loadavg_after"] = None
    return rec
