"""The benchmark as one JSON-able document: closed-loop throughput, per-sample timing, peers,
the plant alone, goals and V18 (``hpea bench``, :mod:`hpea_analysis.bench.command`); the short
in-report version (:func:`inreport_benchmark`); reading and locating ``bench.json``."""

from __future__ import annotations

import json
import math
import os
import platform
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from hpea_analysis.analysis.metrics import PAPER_TABLE2
from hpea_analysis.bench.agreement import backend_agreement
from hpea_analysis.bench.goals import V18_MIN_SAMPLES, evaluate_goals, v18_checks
from hpea_analysis.bench.horizon import GROWTH_DURATION_S, GROWTH_ROUNDS, HORIZONS, horizon_growth
from hpea_analysis.bench.names import CONTROLLERS, LABEL, MPCS
from hpea_analysis.constants import BACKENDS
from hpea_analysis.bench.peers import (PEER_NAMES, build_peers, our_answers, peer_record, qp_thetas,
                                       run_peer)
from hpea_analysis.bench.samples import samples_from_run
from hpea_analysis.bench.study_throughput import ROUNDS, study_throughput, throughput_study
from hpea_analysis.bench.throughput import plant_throughput
from hpea_analysis.bench.timing import TimingRun, distribution, make_bench_controller, \
    time_controller, timing_stats
from hpea_analysis.params import TABLE1, Params, params_hash

__all__ = ["closed_loop_throughput", "controller_record", "backend_record", "run_benchmark", "machine_info",
           "default_bench_path", "load_bench", "INREPORT_SAMPLES", "INREPORT_PEER_SAMPLES",
           "inreport_benchmark"]


def closed_loop_throughput(params: Params, source, name: str, warm: bool = True, settings=None):
    """Run the whole scenario once for ``name`` and time it.

    Returns ``(result, figures)`` with ``wall_s``, ``simulated_s``, ``realtime_factor``,
    ``plant_steps_per_s`` and the in-loop per-sample controller times (``calc_*_us``: the
    loop's own ``perf_counter_ns`` around each ``step``, the plant running in between) and
    PIQP's median solve time there. ``warm`` first runs 0.2 s untimed (numba compilation).
    ``settings``: the controller's settings (default Table 1's; e.g. another QP backend).
    """
    from hpea_analysis.sim.loop import SimOptions, run

    if warm:
        run(name, source, params, SimOptions(duration=0.2), settings)
    t0 = time.perf_counter()
    r = run(name, source, params, SimOptions(), settings)
    wall = time.perf_counter() - t0
    calc = timing_stats(np.asarray(r.calc_ns, float) / 1e3)
    st = np.asarray(r.solve_time_us, float)
    fig = {"wall_s": wall, "simulated_s": r.duration, "realtime_factor": r.duration / wall,
           "plant_steps": r.n_steps, "plant_steps_per_s": r.n_steps / wall,
           "controller_samples": int(len(r.calc_ns)),
           "calc_median_us": calc["median_us"], "calc_p99_us": calc["p99_us"],
           "calc_max_us": calc["max_us"], "calc_mean_us": calc["mean_us"],
           "piqp_solve_median_us": float(np.nanmedian(st)) if np.isfinite(st).any() else math.nan,
           "solver_failures": int(r.counters.get("solver_failures", 0)),
           "fallbacks": int(r.counters.get("fallbacks", 0)),
           "bound_violations": int(r.counters.get("bound_violations", 0)),
           "applied_out_of_bounds": int(r.counters.get("applied_out_of_bounds", 0)),
           "completed": bool(r.completed)}
    return r, fig


def controller_record(tr: TimingRun, Ts: float) -> dict[str, Any]:
    """A :class:`TimingRun` as a bench-document record: statistics [us], PIQP's own time and
    the overhead beside it, the paper's Table 2 times (``analysis.metrics.PAPER_TABLE2``) and the
    speed-up over them, the V18 limits, and the distribution (:func:`distribution`)."""
    s = timing_stats(tr.step_us)
    run = timing_stats(tr.piqp_run_us)
    solve = timing_stats(tr.piqp_solve_us)
    over = tr.step_us - tr.piqp_run_us
    over_med = float(np.nanmedian(over)) if np.isfinite(over).any() else math.nan
    it = tr.iterations[tr.iterations >= 0]
    paper = PAPER_TABLE2.get(tr.controller)
    paper_avg, paper_max = (paper["calc_avg_ms"], paper["calc_max_ms"]) if paper else (math.nan, math.nan)
    rec = {
        "n_samples": tr.n, "passes": tr.passes, "samples_per_pass": tr.pass_len,
        "Ts_ms": Ts * 1e3,
        "median_us": s["median_us"], "p99_us": s["p99_us"], "p999_us": s["p999_us"],
        "max_us": s["max_us"], "mean_us": s["mean_us"],
        "piqp_median_us": run["median_us"], "piqp_p99_us": run["p99_us"],
        "piqp_solve_median_us": solve["median_us"],
        "overhead_median_us": over_med,
        "overhead_ratio": over_med / run["median_us"] if run["n"] else math.nan,
        "iterations_median": float(np.median(it)) if it.size else math.nan,
        "iterations_max": int(it.max()) if it.size else -1,
        "statuses": dict(sorted(tr.statuses.items())), "fallbacks": int(tr.fallbacks),
        "replay_max_abs_diff": tr.replay_max_abs_diff,
        "paper_avg_ms": paper_avg, "paper_max_ms": paper_max,
        "speedup_vs_paper_avg": paper_avg * 1e3 / s["median_us"],
        "speedup_mean_vs_paper_avg": paper_avg * 1e3 / s["mean_us"],
        "v18_p99_limit_ms": 0.5 * Ts * 1e3, "v18_max_limit_ms": Ts * 1e3,
    }
    rec.update(distribution(tr.step_us))
    return rec


def backend_record(name: str, params: Params, source, samples, n_samples: int, backend: str,
                   pause_gc: bool = True, progress: Callable[[str], None] | None = None,
                   closed_loop: bool = True) -> dict[str, Any]:
    """One row of ``bench.json``'s ``backends`` table: MPC ``name`` (Table 1 settings, QP
    backend ``backend``) timed on the replayed ``samples`` like the default controller, and
    (``closed_loop``) its own closed loop on ``source`` timed.

    Keys: ``median_us``, ``p99_us``, ``max_us`` (measurement to command), ``solver_median_us``
    (the backend's own time, update + solve), ``realtime_factor`` (NaN without the closed
    loop), the statuses and fallbacks of the timed samples (refusals counted, never hidden),
    and the closed loop's ``solver_failures``, ``fallbacks`` and bound violations (commands
    beyond their bounds plus applied inputs out of bounds).
    """
    from hpea_analysis.control.registry import build
    from hpea_analysis.control.settings import default_settings_for

    settings = default_settings_for(name).replace(backend=backend)
    if progress is not None:
        progress(f"[bench] {LABEL[name]}: backend {backend} ...")
    make = lambda: build(name, params, settings)  # noqa: E731
    ctrl = make()
    tr = time_controller(ctrl, samples, n_samples, pause_gc=pause_gc, warmup_controller=make())
    st, run_us = timing_stats(tr.step_us), timing_stats(tr.piqp_run_us)
    row = {"backend": backend, "n_samples": tr.n, "median_us": st["median_us"], "p99_us": st["p99_us"],
           "max_us": st["max_us"], "solver_median_us": run_us["median_us"],
           "statuses": dict(sorted(tr.statuses.items())), "fallbacks": int(tr.fallbacks),
           "realtime_factor": math.nan}
    if closed_loop:
        _, cl = closed_loop_throughput(params, source, name, settings=settings)
        row.update(realtime_factor=cl["realtime_factor"], closed_loop_solver_failures=cl["solver_failures"],
                   closed_loop_fallbacks=cl["fallbacks"],
                   closed_loop_bound_violations=cl["bound_violations"] + cl["applied_out_of_bounds"])
    return row


def run_benchmark(params: Params = TABLE1, source=None, n_samples: int = V18_MIN_SAMPLES,
                  peers: tuple = PEER_NAMES, peer_samples: int | None = None,
                  controllers: tuple = CONTROLLERS, plant: bool = True,
                  progress: Callable[[str], None] | None = None,
                  pause_gc: bool = True, runs: dict | None = None, agreement: bool = True,
                  horizons: tuple = HORIZONS, horizon_duration: float = GROWTH_DURATION_S,
                  horizon_rounds: int = GROWTH_ROUNDS, study_cases: int = 0, study_rounds: int = ROUNDS) -> dict[str, Any]:
    """The whole benchmark as one JSON-able document (see ``hpea bench``, :mod:`hpea_analysis.bench.command`).

    Parameters
    ----------
    params : Params
    source : Scenario, optional
        Reference; default the paper-like scenario.
    n_samples : int
        Per-sample timing: at least this many calls per controller (whole passes).
    peers : tuple of str
        Peers to measure on the MPCs' QPs (:data:`PEER_NAMES`); ``()`` for none.
    peer_samples : int, optional
        Calls per peer (whole passes); default ``n_samples``.
    controllers : tuple of str
    plant : bool
        Also measure the plant alone (:func:`hpea_analysis.bench.throughput.plant_throughput`).
    progress : callable, optional
        Called with one line of text as each stage starts.
    pause_gc : bool
        Pause the garbage collector inside the timed loops.
    runs : dict, optional
        Closed-loop results to reuse (``{name: ClosedLoopResult}`` of ``source``); then the
        closed loop is not run (and not timed) here.
    agreement : bool
        Compare the QP backends on every replayed sample of each MPC (untimed,
        :func:`hpea_analysis.bench.agreement.backend_agreement`; the record's ``agreement``).
    horizons : tuple of int
        The N_p growth stage (:func:`hpea_analysis.bench.horizon.horizon_growth`, the document's
        ``np_growth``) at these horizons for every MPC measured; ``()`` skips it.
    horizon_duration : float
        Length of the growth scenario [s].
    horizon_rounds : int
        Interleaved rounds of the growth stage (a row's median is the median round's).
    study_cases : int
        The study-throughput stage (:func:`hpea_analysis.bench.study_throughput.study_throughput`,
        the document's ``study_throughput``) with this many cases of its fixed study (two
        controllers each) on 1 and 2 Dask workers; 0 skips it.
    study_rounds : int
        Interleaved rounds of the study-throughput stage (the median round counts).
    """
    from hpea_analysis.sim.scenarios import as_reference, paper_scenario

    source = paper_scenario() if source is None else source
    ref = as_reference(source, params.dt_plant)
    peer_samples = n_samples if peer_samples is None else int(peer_samples)
    doc: dict[str, Any] = {"schema": 1, "params_hash": params_hash(params), "scenario": ref.source,
                           "n_samples_requested": int(n_samples), "peer_samples_requested": peer_samples,
                           "gc_paused_in_timed_loops": bool(pause_gc), "controllers": {},
                           "machine": machine_info()}
    for name in controllers:
        if runs is not None and name in runs:
            result, cl = runs[name], None
        else:
            result, cl = closed_loop_throughput(params, source, name)
        ctrl = make_bench_controller(name, params)
        samples = samples_from_run(result, ref, ctrl.horizon)
        tr = time_controller(ctrl, samples, n_samples, pause_gc=pause_gc, progress=progress,
                             warmup_controller=make_bench_controller(name, params))
        rec = controller_record(tr, ctrl.Ts)
        if cl is not None:
            rec["closed_loop"] = cl
            rec["realtime_factor"] = cl["realtime_factor"]
        rec["peers"] = {}
        thetas = qp_thetas(ctrl, samples) if name in MPCS and (peers or agreement) else None
        if name in MPCS:
            # the same replayed samples on every QP backend behind our guard;
            # the default (PIQP) row is the controller timed above
            rec["backends"] = {BACKENDS[0]: {
                "backend": BACKENDS[0], "n_samples": rec["n_samples"], "median_us": rec["median_us"],
                "p99_us": rec["p99_us"], "max_us": rec["max_us"],
                "solver_median_us": rec["piqp_median_us"], "statuses": rec["statuses"],
                "fallbacks": rec["fallbacks"], "realtime_factor": rec.get("realtime_factor", math.nan)}}
            for b in BACKENDS[1:]:
                rec["backends"][b] = backend_record(name, params, source, samples, n_samples, b,
                                                    pause_gc, progress, closed_loop=cl is not None)
            if agreement:
                if progress is not None:
                    progress(f"[bench] {LABEL[name]}: backends compared on {len(thetas)} replayed samples ...")
                rec["agreement"] = backend_agreement(name, params, thetas)
        if name in MPCS and peers:
            ours = our_answers(make_bench_controller(name, params), thetas)
            built = build_peers(ctrl, peers)
            if "_missing" in built:
                rec["peers_missing"] = built.pop("_missing")
            for pname, peer in built.items():
                if progress is not None:
                    progress(f"[bench] {LABEL[name]}: peer {pname} ...")
                pr = run_peer(peer, name, thetas, ours, peer_samples, pause_gc=pause_gc)
                rec["peers"][pname] = peer_record(pr, rec["median_us"])
            for pname, pr in rec["peers"].items():
                rec[f"speedup_vs_{pname}"] = pr["speedup"]
        doc["controllers"][name] = rec
    if plant:
        doc["plant"] = plant_throughput(params)
    mpcs = tuple(n for n in controllers if n in MPCS)
    if horizons and mpcs:
        doc["np_growth"] = horizon_growth(params, mpcs, horizons, horizon_duration, progress, horizon_rounds)
    if study_cases > 0:
        doc["study_throughput"] = study_throughput(throughput_study(runs=study_cases), rounds=study_rounds,
                                                   progress=progress)
    doc["goals"] = evaluate_goals(doc)
    doc["v18"] = [c.to_json() for c in v18_checks(doc, "bench")]
    doc["machine"]["loadavg_after"] = _loadavg()
    return doc


def _loadavg():
    try:
        return list(os.getloadavg())
    except OSError:
        return None


def machine_info() -> dict[str, Any]:
    """What the figures depend on: CPU, cores, load, scheduling policy, versions."""
    from importlib import metadata

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        pol = os.sched_getscheduler(0)
        policy = {getattr(os, "SCHED_OTHER", 0): "SCHED_OTHER", getattr(os, "SCHED_FIFO", 1): "SCHED_FIFO",
                  getattr(os, "SCHED_RR", 2): "SCHED_RR"}.get(pol, str(pol))
    except (AttributeError, OSError):
        policy = "unknown"
    vers = {}
    for pkg in ("numpy", "scipy", "piqp", "osqp", "cvxpy", "numba"):
        try:
            vers[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            vers[pkg] = "not installed"
    try:
        import piqp.instruction_set as iset

        simd = "avx512" if iset.avx512f else ("avx2" if iset.avx2 else "generic")
    except ImportError:
        simd = "unknown"
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "sched_policy": policy, "loadavg_before": _loadavg(), "versions": vers,
            "piqp_module": simd, "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE")}


def default_bench_path(folder: Path | str | None = None) -> Path:
    """``$HPEA_BENCH_JSON`` when set, else ``bench.json`` in ``folder`` (a report's output
    folder; ``hpea bench`` and ``hpea report`` both default to ``reports/``), else
    ``reports/bench.json`` of this checkout."""
    env = os.environ.get("HPEA_BENCH_JSON")
    if env:
        return Path(env)
    if folder is not None:
        return Path(folder) / "bench.json"
    return Path(__file__).resolve().parents[2] / "reports" / "bench.json"


def load_bench(path: Path | None, params: Params) -> tuple[dict | None, str]:
    """Read a bench document; returns ``(doc or None, note)``. A document made with other
    parameters or of another schema is not used (the note says why)."""
    path = default_bench_path() if path is None else Path(path)
    if not path.is_file():
        return None, f"no benchmark file at {path.name} (run `make bench`)"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        return None, f"{path.name} unreadable: {exc}"
    if not isinstance(doc, dict) or doc.get("schema") != 1 or "controllers" not in doc:
        return None, f"{path.name}: not a schema-1 benchmark document"
    if doc.get("params_hash") != params_hash(params):
        return None, f"{path.name} was measured with other parameters (hash differs); not used"
    return doc, f"{path.name} ({doc.get('created_utc', 'time unknown')}, {doc.get('git', 'git unknown')})"


#: In-report sample counts per controller: (full report, quick report).
INREPORT_SAMPLES = {"mpc1": (V18_MIN_SAMPLES, 200), "mpc2": (V18_MIN_SAMPLES, 1_000),
                    "mpc3": (V18_MIN_SAMPLES, 1_000), "linear": (V18_MIN_SAMPLES, 1_000)}
#: In-report peer calls per MPC (full report; the quick report measures no peers).
INREPORT_PEER_SAMPLES = {"mpc1": 40, "mpc2": 150, "mpc3": 150}


def inreport_benchmark(params: Params, scenario, quick: bool, runs: dict | None = None,
                       progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """The short in-report measurement: per-sample timing of every controller on the
    closed-loop samples of ``scenario`` (:data:`INREPORT_SAMPLES`) and, unless ``quick``, the
    peers on a subset of them (:data:`INREPORT_PEER_SAMPLES`); the goals evaluated on it.

    Parameters
    ----------
    params : Params
    scenario : Scenario
        The reference the closed-loop runs followed (the report's scenario).
    quick : bool
        Fewer samples and no peers (a quick report).
    runs : dict, optional
        The closed-loop results of ``scenario`` (``{name: ClosedLoopResult}``, e.g. the report's
        runs); controllers not in it are not measured. Default: run every controller here.
    progress : callable, optional
        Called with one line of text as each stage starts.
    """
    from hpea_analysis.sim.scenarios import as_reference

    if runs is None:
        from hpea_analysis.sim.loop import SimOptions, run

        runs = {name: run(name, scenario, params, SimOptions()) for name in CONTROLLERS}
    ref = as_reference(scenario, params.dt_plant)
    doc: dict[str, Any] = {"schema": 1, "params_hash": params_hash(params),
                           "scenario": ref.source, "controllers": {}, "machine": machine_info(),
                           "gc_paused_in_timed_loops": True}
    for name in CONTROLLERS:
        if name not in runs:
            continue
        result = runs[name]
        ctrl = make_bench_controller(name, params)
        samples = samples_from_run(result, ref, ctrl.horizon)
        n = INREPORT_SAMPLES[name][1 if quick else 0]
        tr = time_controller(ctrl, samples, n, progress=progress,
                             warmup_controller=make_bench_controller(name, params))
        rec = controller_record(tr, ctrl.Ts)
        rec["peers"] = {}
        if name in MPCS and not quick:
            k = INREPORT_PEER_SAMPLES[name]
            idx = np.linspace(0, len(samples) - 1, min(k, len(samples))).round().astype(int)
            thetas = qp_thetas(ctrl, samples)[idx]
            ours = our_answers(make_bench_controller(name, params), thetas)
            built = build_peers(ctrl)
            if "_missing" in built:
                rec["peers_missing"] = built.pop("_missing")
            for pname, peer in built.items():
                pr = run_peer(peer, name, thetas, ours, len(idx))
                rec["peers"][pname] = peer_record(pr, rec["median_us"])
            for pname, pr in rec["peers"].items():
                rec[f"speedup_vs_{pname}"] = pr["speedup"]
        doc["controllers"][name] = rec
    doc["goals"] = evaluate_goals(doc, "not measured in-report (bench run only)")
    return doc
