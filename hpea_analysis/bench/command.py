"""`hpea bench` / `make bench`: controller speed and closed-loop throughput against the paper and
peers.

Run: hpea bench [--out reports/bench.json] [--samples N] [--peer-samples N]
     [--peers piqp_dense,piqp_sparse,daqp,osqp,cvxpy|none] [--controllers mpc1,...] [--no-plant]
     [--horizons 15,30,60,120|none] [--horizon-duration S] [--horizon-rounds N] [--study-cases N] [--study-rounds N]
     [--sched auto|fifo|normal] [--fail-on-goals]
One focused probe instead: ``hpea bench PROBE`` (:mod:`hpea_analysis.bench.probes`).

For each controller (MPC1, MPC2, MPC3, linear) on the paper-like scenario:

1. the closed loop once, timed: wall time, real-time factor, plant steps per second;
2. its recorded samples replayed through ``step()`` until >= N calls (default 10,000):
   per-sample time (median, p99, max) and PIQP's own time beside it;
3. for the MPCs, every QP backend behind our guard timed on the same samples (and its own
   closed loop), the backends compared on every replayed sample (certificate, bounds, first
   inputs within the certified tolerance: ``bench.agreement``), and the peers on the same QPs
   (PIQP dense without our guard, PIQP sparse, DAQP without our guard, OSQP, cvxpy with
   Parameters), each first input checked against ours;

then the plant alone, the per-sample time against N_p (``bench.horizon``), the study engine's
runs per second on 1 and 2 Dask workers (``bench.study_throughput``), every goal with its
verdict (``bench.goals``), and V18. Prints the tables, writes the JSON document
(``hpea_analysis.bench.run.run_benchmark``) that the report's performance section reads.

Scheduling: ``--sched auto`` (default) asks for ``SCHED_FIFO`` priority 10 (as a real-time
controller would run; needs root or CAP_SYS_NICE, else it stays on the normal policy) so
other processes on this 2-core machine do not preempt the timed loops; the policy used is
recorded. ``--sched normal`` measures under the normal policy.

Exit status: 0 when every controller and peer ran and agreed; 1 when a peer disagreed with
our first input beyond its tolerance, a peer or controller failed, the replay did not
reproduce the closed loop, or the study-throughput stage lost, failed or did not spread its
runs over every worker; unmet goals are printed with their verdicts and give 0 unless
``--fail-on-goals``.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import subprocess
import sys
import time
from pathlib import Path

from hpea_analysis.bench.goals import V18_MIN_SAMPLES, v18_checks
from hpea_analysis.bench.horizon import GROWTH_DURATION_S, GROWTH_ROUNDS, HORIZONS
from hpea_analysis.bench.names import CONTROLLERS, LABEL
from hpea_analysis.bench.peers import PEER_NAMES
from hpea_analysis.bench.run import default_bench_path, run_benchmark
from hpea_analysis.bench.study_throughput import ROUNDS
from hpea_analysis.bench.tables import (BACKEND_AGREEMENT_COLUMNS, GOAL_COLUMNS, NP_GROWTH_COLUMNS,
                                        STUDY_THROUGHPUT_COLUMNS, backend_agreement_rows,
                                        fmt_figure, goals_table_rows, np_growth_rows, peer_agreement_rows,
                                        study_throughput_rows)
from hpea_analysis.control.config import load_config
from hpea_analysis.files import check_output_file, write_json
from hpea_analysis.params import HPEAInputError

ROOT = Path(__file__).resolve().parents[2]


def _git() -> str:
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"], capture_output=True, text=True,
                             cwd=ROOT, timeout=10)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _set_sched(mode: str) -> str:
    if mode == "normal":
        return "SCHED_OTHER (requested)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        return "SCHED_FIFO priority 10"
    except (AttributeError, PermissionError, OSError) as exc:
        if mode == "fifo":
            raise HPEAInputError(f"--sched fifo: SCHED_FIFO refused: {exc}") from None
        return f"SCHED_OTHER (SCHED_FIFO refused: {exc})"


def _log(msg: str) -> None:
    """Progress lines of the benchmark, on stderr."""
    print(msg, file=sys.stderr, flush=True)


def _table(columns, rows) -> str:
    """A plain-text table (tabulate's "simple"): the first column left-aligned, the rest right."""
    from tabulate import tabulate

    return tabulate([[str(c) for c in r] for r in rows], headers=[str(c) for c in columns],
                    tablefmt="simple", colalign=("left",) + ("right",) * (len(columns) - 1),
                    disable_numparse=True)


def print_report(doc: dict) -> None:
    m = doc["machine"]
    print(f"\nhpea bench  {doc['created_utc']}  git {doc['git']}  params {doc['params_hash'][:12]}")
    print(f"machine: {m['cpu']}, {m['cores']} cores, {m['sched_policy']}, PIQP module {m['piqp_module']}, "
          f"load {m['loadavg_before']} -> {m['loadavg_after']}")
    print(f"scenario: {doc['scenario']}; GC paused in timed loops: {doc['gc_paused_in_timed_loops']}\n")
    cols = ["controller", "samples", "median us", "p99 us", "max us", "mean us", "PIQP us", "overhead us",
            "PIQP-dense-bare us", "PIQP-sparse us", "OSQP us", "cvxpy us", "ours/cvxpy", "paper avg us", "x paper", "x real time",
            "plant steps/s"]
    rows = []
    for name, r in doc["controllers"].items():
        p = r.get("peers", {})
        cl = r.get("closed_loop", {})
        rows.append([LABEL[name], r["n_samples"], fmt_figure(r["median_us"]), fmt_figure(r["p99_us"]),
                     fmt_figure(r["max_us"]), fmt_figure(r["mean_us"]), fmt_figure(r["piqp_median_us"]),
                     fmt_figure(r["overhead_median_us"]),
                     fmt_figure(p.get("piqp_dense", {}).get("median_us")),
                     fmt_figure(p.get("piqp_sparse", {}).get("median_us")), fmt_figure(p.get("osqp", {}).get("median_us")),
                     fmt_figure(p.get("cvxpy", {}).get("median_us")),
                     fmt_figure(p.get("cvxpy", {}).get("ratio_ours_over_peer")), fmt_figure(r["paper_avg_ms"] * 1e3),
                     fmt_figure(r["speedup_vs_paper_avg"]), fmt_figure(r.get("realtime_factor")),
                     fmt_figure(cl.get("plant_steps_per_s"))])
    print(_table(cols, rows))
    print("\nin the closed loop itself (plant running between samples): "
          + "; ".join(f"{LABEL[n]} median {fmt_figure(r['closed_loop']['calc_median_us'])} us, "
                      f"p99 {fmt_figure(r['closed_loop']['calc_p99_us'])} us"
                      for n, r in doc["controllers"].items() if "closed_loop" in r))
    if "plant" in doc:
        pl = doc["plant"]
        print(f"plant alone: {pl['steps_per_s']:,.0f} steps/s (real-time factor {pl['realtime_factor']:,.0f}x)")
    print("\npeer agreement (first input, scaled units):")
    print(_table(["controller", "peer", "compared", "max diff", "tolerance", "disagree", "peer worse",
                  "max gap", "cheaper in gap", "peer better", "failures", "agrees"], peer_agreement_rows(doc)))
    if any("agreement" in r for r in doc["controllers"].values()):
        print("\nQP backends behind our guard on every replayed sample (certified tolerance: "
              "bench.agreement):")
        print(_table(BACKEND_AGREEMENT_COLUMNS, backend_agreement_rows(doc)))
    if "np_growth" in doc:
        print(f"\nper-sample time against N_p ({doc['np_growth']['scenario']}; loop's own time per step; "
              f"median of {doc['np_growth'].get('rounds', 1)} interleaved rounds):")
        print(_table(NP_GROWTH_COLUMNS, np_growth_rows(doc)))
    if "study_throughput" in doc:
        st = doc["study_throughput"]
        print(f"\nstudy throughput ({st['study']}: {st['planned_runs']} runs of {st['scenario']}, "
              f"controllers {', '.join(st['controllers'])}, batch {st['batch']}; warm workers; "
              f"{st.get('sched_policy', 'policy unknown')}; "
              f"load {st['loadavg_before']} -> {st['loadavg_after']}):")
        print(_table(STUDY_THROUGHPUT_COLUMNS, study_throughput_rows(doc)))
        print(f"2 workers / 1 worker: {fmt_figure(st['ratio_2_over_1'])}x (medians of {st.get('rounds', 1)} "
              "interleaved rounds; each round's: "
              + ", ".join(f"{fmt_figure(x)}x" for x in st.get("ratio_rounds", [])) + ")")
    print("\ngoals:")
    print(_table(GOAL_COLUMNS, goals_table_rows(doc)))
    print("\nV18 (p99 <= 0.5 Ts, max <= Ts, >= 10,000 samples):")
    print(_table(["check", "figure [ms]", "threshold", "passed"],
                 [[c["what"], fmt_figure(c["figure"]), c["threshold"], "PASS" if c["passed"] else "FAIL"]
                  for c in doc["v18"]]))


def problems(doc: dict) -> list[str]:
    """Correctness problems of ours (not speed): a replay that does not reproduce the closed
    loop, controller failures or fallbacks, a feasible peer answer cheaper than ours, or a
    disagreement the peer's cost does not explain."""
    out = []
    for name, r in doc["controllers"].items():
        if not r["replay_max_abs_diff"] <= 1e-9:
            out.append(f"{name}: replay differs from the closed loop by {r['replay_max_abs_diff']}")
        bad = {k: v for k, v in r["statuses"].items() if k not in ("solved", "n/a")}
        if bad or r["fallbacks"]:
            out.append(f"{name}: controller statuses {bad}, fallbacks {r['fallbacks']}")
        for p, pr in r.get("peers", {}).items():
            if pr["peer_better"]:
                out.append(f"{name}/{p}: {pr['peer_better']} feasible peer answers cheaper than ours "
                           f"beyond our certified duality gap (max gap {pr['max_cost_gap_rel']:.2e})")
            unexplained = pr["disagreements"] - pr["peer_worse"]
            if unexplained > 0:
                out.append(f"{name}/{p}: {unexplained} first-input disagreements beyond {pr['tolerance']:g} "
                           "that the peer's cost does not explain")
        for miss in r.get("peers_missing", []):
            out.append(f"{name}: peer not available: {miss}")
    st = doc.get("study_throughput")
    if st is not None:
        for n, w in st["by_workers"].items():
            bad = {k: w[k] for k in ("lost_retried", "task_errors", "run_errors", "incomplete", "duplicates")
                   if w[k]}
            if bad or w["computed"] != w["planned"]:
                out.append(f"study throughput, {n} worker(s): {w['computed']} of {w['planned']} runs "
                           f"computed, {bad}")
            if w["workers_used"] != int(n) or w["cluster_workers"] != int(n):
                out.append(f"study throughput, {n} worker(s) requested: the cluster had "
                           f"{w['cluster_workers']}, {w['workers_used']} ran tasks")
    return out


def findings(doc: dict) -> list[str]:
    """Peer limitations (not our problems): failures and disagreements explained by the peer's
    higher cost or infeasibility."""
    out = []
    for name, r in doc["controllers"].items():
        for p, pr in r.get("peers", {}).items():
            if pr["failures"]:
                out.append(f"{name}/{p}: peer failures {pr['failures']}")
            if pr.get("peer_cheaper_within_gap"):
                out.append(f"{name}/{p}: {pr['peer_cheaper_within_gap']} feasible peer answers cheaper "
                           f"than ours by up to {pr['max_cheaper_within_gap_rel']:.2e} (relative), each "
                           "within our certificate's duality gap (ours as accurate as certified, no more)")
            if pr["peer_worse"]:
                out.append(f"{name}/{p}: {pr['peer_worse']} first inputs off by up to "
                           f"{pr['max_first_input_diff']:.2e} (> {pr['tolerance']:g}) where the peer's answer "
                           "costs more than ours or violates a bound (peer inaccuracy)")
    for name, g in doc.get("np_growth", {}).get("controllers", {}).items():
        for row in g["rows"]:
            if row["solver_failures"] or row["fallbacks"] or not row["completed"]:
                out.append(f"{name} at N_p = {row['N_p']} (growth scenario): solver failures "
                           f"{row['solver_failures']}, fallbacks {row['fallbacks']}, completed {row['completed']}")
    return out


def add_arguments(ap) -> None:
    """The options of ``hpea bench``."""
    ap.add_argument("--out", type=Path, default=None,
                    help="bench document to write (default $HPEA_BENCH_JSON, else reports/bench.json, "
                         "where `hpea report` with its default --out reads it)")
    ap.add_argument("--params", type=Path, default=None, metavar="FILE.toml",
                    help="TOML file of parameter overrides on top of Table 1")
    ap.add_argument("--samples", type=int, default=V18_MIN_SAMPLES,
                    help="timed calls per controller (whole passes of the recorded samples; "
                         f"default {V18_MIN_SAMPLES}, V18's minimum)")
    ap.add_argument("--peer-samples", type=int, default=None, help="timed calls per peer (default --samples)")
    ap.add_argument("--peers", default=",".join(PEER_NAMES),
                    help=f"comma-separated peers ({', '.join(PEER_NAMES)}) or 'none'")
    ap.add_argument("--controllers", default=",".join(CONTROLLERS),
                    help=f"comma-separated controllers ({', '.join(CONTROLLERS)})")
    ap.add_argument("--no-plant", action="store_true", help="skip the plant-alone throughput")
    ap.add_argument("--horizons", default=",".join(map(str, HORIZONS)),
                    help="N_p values of the per-sample time growth stage (its goal needs "
                         "15 and 120) or 'none'")
    ap.add_argument("--horizon-duration", type=float, default=GROWTH_DURATION_S, metavar="S",
                    help=f"length of the N_p growth scenario [s] (default {GROWTH_DURATION_S:g})")
    ap.add_argument("--horizon-rounds", type=int, default=GROWTH_ROUNDS, metavar="N",
                    help="interleaved rounds of the N_p growth stage (horizons ascending, then "
                         f"descending, ...; a row's median is the median round's; default {GROWTH_ROUNDS})")
    ap.add_argument("--study-cases", type=int, default=8, metavar="N",
                    help="cases of the fixed study (x 2 controllers) timed on 1 and 2 Dask workers "
                         "(default 8, 0 skips)")
    ap.add_argument("--study-rounds", type=int, default=ROUNDS, metavar="N",
                    help=f"interleaved rounds of the study throughput (1, 2, 1, 2, ...; the median "
                         f"round counts; default {ROUNDS})")
    ap.add_argument("--sched", choices=("auto", "fifo", "normal"), default="auto",
                    help="scheduling policy of the timed loops (see the module docstring)")
    ap.add_argument("--fail-on-goals", action="store_true", help="exit 1 when a goal is not met")


def _names(text: str, allowed, what: str) -> tuple[str, ...]:
    names = tuple(p.strip() for p in text.split(",") if p.strip())
    for n in names:
        if n not in allowed:
            raise HPEAInputError(f"unknown {what} {n!r}; expected some of {', '.join(allowed)}")
    return names


def _horizons(text: str) -> tuple[int, ...]:
    if text.strip() in ("", "none"):
        return ()
    out = []
    for p in text.split(","):
        p = p.strip()
        if not p:
            continue
        try:
            h = int(p)
        except ValueError:
            raise HPEAInputError(f"--horizons: {p!r} is not an integer") from None
        if h < 1:
            raise HPEAInputError(f"--horizons: N_p = {h} must be >= 1")
        out.append(h)
    return tuple(out)


def cli_bench(args) -> int:
    """Run the benchmark, print its tables, write the document; the exit status as documented.
    With a probe (``hpea bench PROBE``), that probe alone (:mod:`hpea_analysis.bench.probes`)."""
    if getattr(args, "probe", None):
        from hpea_analysis.bench.probes import cli_probe

        return cli_probe(args)
    peers = () if args.peers.strip() in ("", "none") else _names(args.peers, PEER_NAMES, "peer")
    ctrls = _names(args.controllers, CONTROLLERS, "controller")
    if not ctrls:
        raise HPEAInputError("--controllers: name at least one controller")
    if args.samples < 1:
        raise HPEAInputError(f"--samples must be >= 1, got {args.samples}")
    if args.peer_samples is not None and args.peer_samples < 1:
        raise HPEAInputError(f"--peer-samples must be >= 1, got {args.peer_samples}")
    horizons = _horizons(args.horizons)
    if not (math.isfinite(args.horizon_duration) and args.horizon_duration >= 0.02):
        raise HPEAInputError(f"--horizon-duration must be >= 0.02 s (two MPC samples), got {args.horizon_duration}")
    if args.horizon_rounds < 1:
        raise HPEAInputError(f"--horizon-rounds must be >= 1, got {args.horizon_rounds}")
    if args.study_cases < 0:
        raise HPEAInputError(f"--study-cases must be >= 0, got {args.study_cases}")
    if args.study_rounds < 1:
        raise HPEAInputError(f"--study-rounds must be >= 1, got {args.study_rounds}")
    out = default_bench_path("reports") if args.out is None else Path(args.out)
    check_output_file(out, "--out")
    params = load_config(args.params).params
    t0 = time.perf_counter()
    sched = _set_sched(args.sched)
    doc = run_benchmark(params, n_samples=args.samples, peers=peers, peer_samples=args.peer_samples,
                        controllers=ctrls, plant=not args.no_plant, progress=_log, horizons=horizons,
                        horizon_duration=args.horizon_duration, horizon_rounds=args.horizon_rounds,
                        study_cases=args.study_cases,
                        study_rounds=args.study_rounds)
    doc["machine"]["sched_policy"] = sched
    doc["created_utc"] = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    doc["git"] = _git()
    doc["bench_wall_s"] = time.perf_counter() - t0
    doc["v18"] = [c.to_json() for c in v18_checks(doc, "bench")]
    doc["problems"] = problems(doc)
    doc["peer_findings"] = findings(doc)
    write_json(out, doc)
    print_report(doc)
    print(f"\nwritten: {out} ({doc['bench_wall_s']:.0f} s)")
    if doc["peer_findings"]:
        print("peer findings:\n  " + "\n  ".join(doc["peer_findings"]))
    if doc["problems"]:
        print("PROBLEMS:\n  " + "\n  ".join(doc["problems"]))
    unmet = [g for g in doc["goals"] if not g["met"]]
    print(f"goals met: {len(doc['goals']) - len(unmet)} of {len(doc['goals'])}")
    if doc["problems"]:
        return 1
    if unmet and args.fail_on_goals:
        return 1
    return 0
