"""The report's performance section: renders what :mod:`hpea_analysis.bench` measured, the bench
run's document (``bench.json``, :func:`~hpea_analysis.bench.run.load_bench`) and the short
in-report measurement (:func:`~hpea_analysis.bench.run.inreport_benchmark`): tables, the
distribution figure, a text chart, and the profiling notes; from the bench run also the QP
backends' agreement on every replayed sample, the per-sample time against N_p and the study
engine's runs per second on 1 and 2 Dask workers. It decides nothing: goal verdicts and V18
come from :mod:`hpea_analysis.bench.goals`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hpea_analysis.analysis.metrics import PAPER_TABLE2
from hpea_analysis.bench.goals import GOALS, v18_checks
from hpea_analysis.bench.names import CONTROLLERS, LABEL
from hpea_analysis.bench.run import default_bench_path, inreport_benchmark, load_bench
from hpea_analysis.bench.tables import (AGREEMENT_COLUMNS, BACKEND_AGREEMENT_COLUMNS, GOAL_COLUMNS,
                                        NP_GROWTH_COLUMNS, STUDY_THROUGHPUT_COLUMNS,
                                        backend_agreement_rows, fmt_figure, goals_table_rows,
                                        np_growth_rows, peer_agreement_rows, study_throughput_rows)
from hpea_analysis.report.blocks import Bullets, Code, Figure, Section, Table, Text

__all__ = ["PEER_COLOR", "PEER_LABEL", "ascii_chart", "distribution_figure", "CONTROLLER_COLUMNS",
           "controller_table_rows", "WHERE_THE_TIME_GOES", "performance_section"]

#: How the plots name and colour the peers.
PEER_COLOR = {"piqp_dense": "tab:gray", "piqp_sparse": "tab:purple", "daqp": "tab:olive",
              "osqp": "tab:orange", "cvxpy": "tab:brown"}
PEER_LABEL = {"piqp_dense": "PIQP dense, no guard", "piqp_sparse": "PIQP sparse", "daqp": "DAQP, no guard",
              "osqp": "OSQP", "cvxpy": "cvxpy + Parameters"}


def ascii_chart(doc: dict, width: int = 60) -> str:
    """A text chart of each controller's per-sample times on a log axis from 1 us to 100 ms:
    ``|`` spans p1..p99 (from the quantiles), ``M`` the median, ``X`` the maximum, ``:`` the
    V18 limits 0.5 T_s and T_s."""
    lo, hi = 0.0, 5.0  # log10 us

    def col(us):
        if not (us and us > 0 and math.isfinite(us)):
            return None
        return int(round((min(max(math.log10(us), lo), hi) - lo) / (hi - lo) * (width - 1)))

    lines = [" " * 8 + "".join(f"{lab:<{width // 5}}" for lab in ("1us", "10us", "100us", "1ms", "10ms"))
             + "100ms"]
    for name in CONTROLLERS:
        rec = doc.get("controllers", {}).get(name)
        if not rec:
            continue
        row = [" "] * width
        for d in range(6):
            c = col(10.0 ** d)
            if c is not None:
                row[c] = "."
        Ts_us = rec["Ts_ms"] * 1e3
        for lim in (0.5 * Ts_us, Ts_us):
            row[col(lim)] = ":"
        qp_, qs = rec.get("quantile_p", []), rec.get("quantiles_us", [])
        q = dict(zip(qp_, qs))
        a, b = col(q.get(0.01, rec["median_us"])), col(rec["p99_us"])
        a = col(rec["median_us"]) if a is None else a
        b = a if b is None else b
        for c in range(a, b + 1):
            if row[c] in " .":
                row[c] = "-"
        row[col(rec["median_us"])] = "M"
        row[col(rec["max_us"])] = "X"
        lines.append(f"{LABEL[name]:<8}" + "".join(row))
    lines.append("M median, - p1..p99, X max, : 0.5 Ts and Ts (V18 limits)")
    return "\n".join(lines)


def distribution_figure(doc: dict, title: str):
    """Per-sample time distributions (histograms on a log axis) of every controller against
    its sample period, the V18 limits, the goals and the paper's Table 2 figures."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in CONTROLLERS if n in doc.get("controllers", {})]
    fig, axes = plt.subplots(len(names), 1, figsize=(8.5, 1.9 * len(names) + 0.6), sharex=True,
                             squeeze=False)
    goal_us = {g.controller: g.limit for g in GOALS if g.metric == "median_us" and g.issue == 7}
    for ax, name in zip(axes[:, 0], names):
        rec = doc["controllers"][name]
        e = np.asarray(rec["hist_edges_us"], float)
        cnt = np.asarray(rec["hist_counts"], float)
        frac = cnt / max(1.0, cnt.sum())
        ax.stairs(frac, e, fill=True, color="tab:blue", alpha=0.6, label="per-sample time")
        Ts_us = rec["Ts_ms"] * 1e3
        ax.axvline(Ts_us, color="k", lw=1.5, label="T_s (the controller's sample period)")
        ax.axvline(0.5 * Ts_us, color="k", lw=1, ls="--", label="0.5 T_s (V18 p99)")
        pa, pm = PAPER_TABLE2[name]["calc_avg_ms"], PAPER_TABLE2[name]["calc_max_ms"]
        ax.axvline(pa * 1e3, color="tab:red", lw=1.2, label="paper avg (Table 2)")
        ax.axvline(pm * 1e3, color="tab:red", lw=1.2, ls=":", label="paper max (Table 2)")
        if name in goal_us:
            ax.axvline(goal_us[name], color="tab:green", lw=1.2, ls="-.", label="goal (median)")
        for pname, pr in rec.get("peers", {}).items():
            ax.plot([pr["median_us"]], [0.0], marker="v", ms=7, ls="none",
                    color=PEER_COLOR.get(pname, "0.4"), label=f"{PEER_LABEL.get(pname, pname)} median")
        ax.set_xscale("log")
        ax.set_xlim(1.0, 1e5)
        ax.set_ylabel(LABEL[name])
        ax.text(0.99, 0.9, f"T_s = {rec['Ts_ms']:g} ms; median {rec['median_us']:.0f} us, p99 "
                f"{rec['p99_us']:.0f} us, max {rec['max_us']:.0f} us, n = {rec['n_samples']}",
                transform=ax.transAxes,
                ha="right", va="top", fontsize=8,
                bbox={"boxstyle": "round,pad=0.25", "facecolor": "white", "edgecolor": "0.8"})
    # one legend for all panels, below them (per-panel legends hid the histograms)
    seen: dict[str, Any] = {}
    for ax in axes[:, 0]:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(lab, h)
    axes[-1, 0].set_xlabel("per-sample controller time, measurement to command [us]")
    fig.suptitle(title, fontsize=10)
    fig.legend(list(seen.values()), list(seen), loc="lower center", ncol=4, fontsize=7,
               frameon=False)
    fig.tight_layout(rect=(0, 0.075 + 0.01 * max(0, 4 - len(names)), 1, 1))
    return fig


def controller_table_rows(doc: dict) -> list[list]:
    """One row per controller of a bench document under :data:`CONTROLLER_COLUMNS`."""
    rows = []
    for name in CONTROLLERS:
        r = doc.get("controllers", {}).get(name)
        if r is None:
            continue
        peers = r.get("peers", {})

        def pm(p):
            return fmt_figure(peers[p]["median_us"]) if p in peers else "-"

        def rt(p):
            return fmt_figure(peers[p]["ratio_ours_over_peer"]) if p in peers else "-"

        rows.append([LABEL[name], r["n_samples"], fmt_figure(r["median_us"]), fmt_figure(r["p99_us"]),
                     fmt_figure(r["max_us"]), fmt_figure(r["mean_us"]), fmt_figure(r["piqp_median_us"]),
                     fmt_figure(r["overhead_median_us"]), pm("piqp_dense"), pm("piqp_sparse"), pm("osqp"),
                     pm("cvxpy"), rt("piqp_dense"), rt("piqp_sparse"), rt("osqp"), rt("cvxpy"),
                     fmt_figure(r["paper_avg_ms"] * 1e3), fmt_figure(r.get("realtime_factor"))])
    return rows



CONTROLLER_COLUMNS = ["controller", "samples", "median [us]", "p99 [us]", "max [us]", "mean [us]",
                      "PIQP own median [us]", "overhead median [us]", "PIQP dense, no guard [us]",
                      "PIQP sparse [us]", "OSQP [us]", "cvxpy [us]", "ours/PIQP dense no guard",
                      "ours/PIQP sparse", "ours/OSQP", "ours/cvxpy",
                      "paper avg [us]", "closed loop x real time"]


#: The causes found by profiling when the goals are missed (a missed goal is profiled and its
#: cause fixed or named, never loosened); shown in the report and the README.
WHERE_THE_TIME_GOES = [
    "MPC2/MPC3: a sample is PIQP's own time plus about 23-38 us of Python around it (33-57 us "
    "before this session's changes), spread over the layers with none dominant. The sample's QP "
    "data come from one compiled kernel (`mpc._sample_qp`); the guard checks them in one compiled "
    "call (`GuardedQP.solve_stacked`) and checks the answer's sizes inside the compiled "
    "certificate; the first input is scaled and clipped in one kernel, and the plan is formed "
    "only when a fallback needs it. What remains are about 15 calls across the Python/C++ "
    "boundary (PIQP's update and solve, the result vectors copied out, its info, four numba "
    "kernels) and the objects a sample returns (answer, info, Command), 0.3-2 us each. The peer "
    "'PIQP dense, no guard' (same solver, settings and update protocol, no checks, theta in "
    "hand) is the floor of any PIQP controller driven from Python: it spends 10-14 us beyond "
    "PIQP's own time, and on MPC3 takes 37-54 us in all. The 40 us median would leave the whole "
    "guarded step (observation to theta, data checks, certificate, fallback bookkeeping, Command) "
    "0-3 us beyond that floor, and the 25 % overhead goal (about 7 us on MPC3) is below the "
    "floor's own overhead: both need the guarded step compiled around PIQP's C++ API.",
    "MPC2/MPC3: PIQP runs without its Ruiz preconditioner (`mpc.MPC23_SOLVER`): on these "
    "already-scaled QPs (Hessian condition 24) the 10 default passes cost iterations (7 -> 4 "
    "for MPC3, 7 -> 5 for MPC2 on the paper scenario) at the same accuracy. An iteration "
    "limit is retried once with PIQP's defaults (counted).",
    "MPC1: PIQP's own time dominates: 78 variables and 90 state rows, 17-25 interior-point "
    "iterations at the tolerances its Hessian condition (5.3e9) needs (eps 1e-10/1e-12, "
    "`mpc.MPC1_SOLVER`), about 70 us each, plus a fresh setup per sample (history-free "
    "answers, `mpc.MPC1_SETUP_EACH_SAMPLE`). Measured alternatives: the uncondensed (sparse) "
    "form with states scaled by their ranges solves in 21 iterations, 630 us median with "
    "PIQP's sparse LDL^T and 1,140 us with its multistage KKT solver (unscaled states: "
    "iteration limit on 21 % and 99.5 % of the QPs); neither approaches 250 us, and the dense "
    "condensed form is kept.",
    "Closed loop: the plant is fast alone (the plant row), but `simulate` advances it one 0.5 ms "
    "step at a time from Python with per-step records, and the inner PI loop runs in Python at "
    "1 kHz. Compiled command vetting and rate checks, strided reference windows and a linear law "
    "lambdified once per parameter set (the sympy work used to be rebuilt per run) raised the "
    "linear controller's closed loop from about 19x to over 40x real time.",
    "OSQP (warm-started, polished) is faster than our guarded PIQP step on MPC2/MPC3 but does not "
    "converge on MPC1 (iteration limit or inaccurate on about 40 % of the QPs, first inputs off by "
    "up to ~1.2, always at a higher cost than ours).",
]


def _inreport(ctx) -> dict[str, Any]:
    """The in-report measurement on the report's own closed-loop runs and scenario."""
    from hpea_analysis.report.runs import closed_loop_runs, report_scenario

    runs = closed_loop_runs(ctx)
    source = report_scenario(ctx)
    progress = ctx.progress.log if ctx.progress.enabled else None
    return inreport_benchmark(ctx.params, source, ctx.quick, runs=runs, progress=progress)


def performance_section(ctx):
    """The report's performance section: per-sample controller times (the bench run's and a
    short in-report measurement), peers, closed-loop throughput, the goals, and V18."""
    bench, note = load_bench(default_bench_path(ctx.previous_dir), ctx.params)
    own = ctx.get("performance_inreport", lambda: _inreport(ctx))
    sec = Section("performance", "Performance: controller speed and closed-loop throughput")
    sec.blocks.append(Text(
        "Per-sample controller time is the wall time of one `step(observation)` call, measurement "
        "to command, over the recorded closed-loop samples of the scenario replayed in order (the "
        "replay reproduces the closed loop's commands: see the results). PIQP's own time "
        "(`compute_timings`, update + solve) is shown beside it; the rest is Python overhead. Peers "
        "solve the same QPs (PIQP dense with our settings but without our guard, the floor of any "
        "PIQP controller driven from Python; PIQP sparse; OSQP) or the same problem written once in "
        "cvxpy with a Parameter (PIQP dense behind it: the modelling-layer path the paper's YALMIP "
        "stands for). Peer times run from the QP's parameter vector to the first input. "
        "The paper's Table 2 times are MATLAB + YALMIP on an Intel Core i5 PC; ours are this "
        "machine's."))
    sec.blocks.append(Text(f"Benchmark run (`make bench`, `reports/bench.json`): {note}."))
    src_doc = bench if bench is not None else own
    src_name = "bench run" if bench is not None else "in-report measurement"
    if bench is not None:
        m = bench.get("machine", {})
        sec.blocks.append(Bullets([
            f"machine: {m.get('cpu')}, {m.get('cores')} cores, scheduling {m.get('sched_policy')}, "
            f"load average before {m.get('loadavg_before')}, after {m.get('loadavg_after')}",
            f"PIQP module {m.get('piqp_module')}, versions {m.get('versions')}, "
            f"OPENBLAS_CORETYPE={m.get('OPENBLAS_CORETYPE')}",
            f"garbage collector paused in the timed loops: {bench.get('gc_paused_in_timed_loops')}",
        ]))
        sec.blocks.append(Table(GOAL_COLUMNS, goals_table_rows(bench),
                                caption="Goals, bench run (medians unless stated; "
                                        "a missed goal is shown with its figure, never loosened)"))
        sec.blocks.append(Table(CONTROLLER_COLUMNS, controller_table_rows(bench),
                                caption="Bench run: per-sample times, PIQP's own time, peers and ratios "
                                        "(ours/peer < 1: ours faster), closed-loop real-time factor"))
        sec.blocks.append(Table(AGREEMENT_COLUMNS,
                                peer_agreement_rows(bench),
                                caption="Bench run: each peer's first input against ours"))
        if backend_agreement_rows(bench):
            sec.blocks.append(Table(BACKEND_AGREEMENT_COLUMNS, backend_agreement_rows(bench),
                                    caption="Bench run: the QP backends behind our guard on every replayed "
                                            "sample (untimed): refusals, answers beyond a bound by more than "
                                            "1e-6 (scaled), first inputs against the certified tolerance "
                                            "(`verification.backends.certified_error`)"))
        if "np_growth" in bench:
            ng = bench["np_growth"]
            sec.blocks.append(Table(NP_GROWTH_COLUMNS, np_growth_rows(bench),
                                    caption=f"Bench run: per-sample time against the horizon N_p ({ng['scenario']}; "
                                            "the loop's own time per step, Table 1 settings except N_p); "
                                            "growth exponents "
                                            + ", ".join(f"{LABEL.get(n, n)} {fmt_figure(g['growth_exponent'])}"
                                                        for n, g in ng["controllers"].items())))
        if "study_throughput" in bench:
            st = bench["study_throughput"]
            sec.blocks.append(Table(STUDY_THROUGHPUT_COLUMNS, study_throughput_rows(bench),
                                    caption=f"Bench run: study engine throughput ({st['planned_runs']} runs of "
                                            f"{st['scenario']}, {', '.join(st['controllers'])}; warm workers, median of "
                                            f"{st.get('rounds', 1)} interleaved rounds, "
                                            f"batch {st['batch']}, {st['cores']} cores, load "
                                            f"{st['loadavg_before']}); 2 workers / 1: "
                                            f"{fmt_figure(st['ratio_2_over_1'])}x"))
        if "plant" in bench:
            pl = bench["plant"]
            sec.blocks.append(Text(
                f"Bench run, plant alone: {pl['steps_per_s']:,.0f} steps/s (median of {pl['repeats']} "
                f"runs of {pl['steps']:,} steps), {pl['realtime_factor']:,.0f}x faster than real time; "
                "in closed loop (columns above) the per-step Python loop of `simulate` sets the pace."))
        sec.blocks.append(Figure("performance_distributions",
                                 distribution_figure(bench, "Per-sample controller time, bench run, "
                                                            "against the sample period"),
                                 "Distributions of the per-sample controller time (bench run) against "
                                 "T_s, the V18 limits, the goals and the paper's Table 2 figures: look at "
                                 "how far right of each distribution's tail the sample period T_s lies "
                                 "(the real-time margin)."))
    sec.blocks.append(Table(GOAL_COLUMNS, goals_table_rows(own),
                            caption="Goals, in-report measurement (normal scheduling, shorter; the "
                                    "goals not measured here need the bench run)"))
    sec.blocks.append(Table(CONTROLLER_COLUMNS[:8] + CONTROLLER_COLUMNS[8:14] + ["paper avg [us]"],
                            [r[:15] for r in controller_table_rows(own)],
                            caption="In-report measurement: per-sample times, PIQP, peers on a subset "
                                    "of the samples" + (" (none in a quick report)" if ctx.quick else "")))
    if any(own["controllers"][n].get("peers") for n in own["controllers"]):
        sec.blocks.append(Table(AGREEMENT_COLUMNS,
                                peer_agreement_rows(own),
                                caption="In-report: each peer's first input against ours"))
    sec.blocks.append(Code(ascii_chart(own)))
    sec.blocks.append(Text("**Where the time goes** (profiles of the replay with cProfile and "
                           "line_profiler, and of the closed loop; the figures are the tables' columns):"))
    sec.blocks.append(Bullets(WHERE_THE_TIME_GOES))
    sec.blocks.append(Bullets([
        "Timing conditions: garbage collector paused in the timed loops; untimed warm-up pass; "
        "the controller reset before each pass of the recorded samples (outside the timed region).",
        "Peer first inputs are compared in the QP's scaled units (valves as they are, forces as "
        "fractions of their scale); tolerances and reasons: `bench.peers.PEER_TOLERANCES`.",
        "Goal verdicts and every wall-clock figure are timing fields (V24): they live in "
        "timings.json; results.json holds only the deterministic figures (sample counts, replay "
        "check, peer agreement).",
    ]))
    # deterministic results only
    res: dict[str, Any] = {"bench_used": bench is not None, "v18_source": src_name, "controllers": {}}
    for name, r in own["controllers"].items():
        res["controllers"][name] = {
            "n_samples_inreport": r["n_samples"], "samples_per_pass": r["samples_per_pass"],
            "replay_max_abs_diff": r["replay_max_abs_diff"], "statuses": r["statuses"],
            "fallbacks": r["fallbacks"],
            "peers": {p: {"compared": pr["compared"], "max_first_input_diff": pr["max_first_input_diff"],
                          "tolerance": pr["tolerance"], "disagreements": pr["disagreements"],
                          "peer_worse": pr["peer_worse"], "peer_better": pr["peer_better"],
                          "peer_cheaper_within_gap": pr.get("peer_cheaper_within_gap", 0),
                          "failures": pr["failures"], "agrees": pr["agrees"]}
                      for p, pr in r.get("peers", {}).items()}}
    sec.results = res
    tim: dict[str, Any] = {"inreport": _timing_view(own)}
    if bench is not None:
        tim["bench"] = _timing_view(bench)
    sec.timings = tim
    sec.checks = v18_checks(src_doc, src_name)
    return sec


def _timing_view(doc: dict) -> dict[str, Any]:
    """Wall-clock figures of a bench document (for timings.json)."""
    out: dict[str, Any] = {"goals": {g["key"]: {"measured": g["measured"], "met": g["met"],
                                                "verdict": g["verdict"]}
                                     for g in doc.get("goals", [])}}
    keys = ("median_us", "p99_us", "max_us", "mean_us", "piqp_median_us", "piqp_solve_median_us",
            "overhead_median_us", "overhead_ratio", "speedup_vs_paper_avg", "realtime_factor")
    for name, r in doc.get("controllers", {}).items():
        d = {k: r.get(k) for k in keys if k in r}
        d["peers"] = {p: {"median_us": pr["median_us"], "ratio_ours_over_peer": pr["ratio_ours_over_peer"]}
                      for p, pr in r.get("peers", {}).items()}
        if "closed_loop" in r:
            d["closed_loop"] = r["closed_loop"]
        out[name] = d
    if "plant" in doc:
        out["plant"] = doc["plant"]
    for k in ("np_growth", "study_throughput"):
        if k in doc:
            out[k] = doc[k]
    return out
