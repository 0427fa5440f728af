"""Report sections of the closed loop: Table 2, Figures 4-8, and the sensitivity studies.

* ``table2``: Table 2 side by side with the paper, its relative claims, where the error comes
  from, the robustness counters, the reference's demand on the actuators; writes
  ``reports/table2.json`` (the same record per controller as ``hpea simulate`` writes) and
  ``reports/table2_comparison.json``; checks V7, V8, V10, V23.
* ``figures``: Figures 4-7 (per controller: position, forces, chamber A valves, chamber B
  valves) and Figure 8 (the four tracking errors on one axis).
* ``sensitivity``: the amplitude family (how the ranking depends on the amplitude), the inner
  PI period ``Ts_pi`` (the evidence for our 1 ms choice) and the velocity estimate.

The four paper-scenario runs are computed once (:func:`hpea_analysis.sim.loop.closed_loop_runs`)
one after another in this process, so each calculation-time figure has the machine to itself.
The study runs are independent pure functions and run in a small process pool
(``HPEA_WORKERS``, default ``min(2, cpu_count)``); their wall-clock figures are not used.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np

from hpea_analysis.analysis import metrics as M
from hpea_analysis.checks import CheckResult
from hpea_analysis.report.render import Bullets, Figure, Section, Table, Text
from hpea_analysis.control.registry import CONTROLLER_NAMES
from hpea_analysis.control.settings import LinearPDSettings, MPC2Settings, MPC3Settings
from hpea_analysis.report.runs import closed_loop_runs, report_scenario
from hpea_analysis.sim.golden import GOLDEN_DIR, golden_compare, golden_scenario
from hpea_analysis.sim.loop import RATE_TOL, SimOptions, run

__all__ = ["table2_section", "figures_section", "sensitivity_section", "report_scenario",
           "AMPLITUDE_FACTORS", "TS_PI_VALUES_S", "QP_BOUND_TOL"]

LABEL = {"mpc1": "MPC1", "mpc2": "MPC2", "mpc3": "MPC3", "linear": "Linear"}
COLOR = {"mpc1": "tab:blue", "mpc2": "tab:orange", "mpc3": "tab:green", "linear": "tab:red"}
#: Amplitude family: factors on the scenario's positions (paper default: A = 10 ... 100 mm).
AMPLITUDE_FACTORS = (0.2, 0.5, 1.0, 1.5, 2.0)
AMPLITUDE_FACTORS_QUICK = (0.5, 1.0)
#: Inner PI periods tried [s] (issue item 3: "runs at 0.5/1/2/5 ms").
TS_PI_VALUES_S = (0.0005, 0.001, 0.002, 0.005)
TS_PI_VALUES_QUICK_S = (0.001, 0.005)
#: V7 tolerance on a command as the controller returns it (VERIFICATION.md: QP <= 1e-6 beyond).
QP_BOUND_TOL = 1e-6


# ---------------------------------------------------------------------------- shared data

def _runs(ctx):
    return closed_loop_runs(ctx)


def _summaries(ctx) -> dict[str, dict]:
    return ctx.get("closed_loop_summaries", lambda: {n: M.summary(r) for n, r in _runs(ctx).items()})


def _study_job(job):
    key, params, source, name, options = job
    r = run(name, source, params, options)
    return key, M.summary(r), M.timing_counts(r)


def _workers() -> int:
    env = os.environ.get("HPEA_WORKERS")
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            pass
    return max(1, min(2, os.cpu_count() or 1))


def _run_jobs(ctx, jobs, stage: str) -> dict:
    """Run ``(key, params, source, controller, options)`` jobs; returns key -> (summary, timing)."""
    out = {}
    if not jobs:
        return out
    bar = ctx.progress.stage(stage, total=len(jobs))
    with bar:
        n = _workers()
        if n > 1 and "fork" in multiprocessing.get_all_start_methods():
            with ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("fork")) as ex:
                futs = [ex.submit(_study_job, j) for j in jobs]
                for f in as_completed(futs):
                    k, s, t = f.result()
                    out[k] = (s, t)
                    bar.update(1)
        else:
            for j in jobs:
                k, s, t = _study_job(j)
                out[k] = (s, t)
                bar.update(1)
    return dict(sorted(out.items(), key=lambda kv: str(kv[0])))


def _studies(ctx):
    """Amplitude family, Ts_pi study and velocity-estimate runs, all in one pool, cached."""
    def compute():
        base = report_scenario(ctx)
        half = 0.5 * ctx.params.L_S
        base_max = max(abs(base.start), max(max(abs(s.to), abs(s.amplitude)) for s in base.segments))
        factors = AMPLITUDE_FACTORS_QUICK if ctx.quick else AMPLITUDE_FACTORS
        ts_pi = TS_PI_VALUES_QUICK_S if ctx.quick else TS_PI_VALUES_S
        pi_ctrls = ("mpc3", "linear") if ctx.quick else ("mpc2", "mpc3", "linear")
        vel_ctrls = ("linear",) if ctx.quick else ("mpc3", "linear")
        jobs, skipped = [], []
        p = ctx.params
        for f in factors:
            if f == 1.0:
                continue  # the main runs
            sc = base.scaled(f)
            if sc.reference(p.dt_plant).max_abs_position() > half:
                skipped.append(f)
                continue
            for n in CONTROLLER_NAMES:
                jobs.append((("amp", f, n), p, sc, n, SimOptions()))
        for ts in ts_pi:
            if abs(ts - p.Ts_pi) < 1e-12:
                continue
            for n in pi_ctrls:
                jobs.append((("tspi", ts, n), p, base, n, SimOptions(Ts_pi=ts)))
        for n in vel_ctrls:
            jobs.append((("vel", "backward_difference", n), p, base, n,
                         SimOptions(velocity="backward_difference")))
        res = _run_jobs(ctx, jobs, "closed loop: sensitivity studies")
        return {"results": res, "factors": [f for f in factors if f not in skipped],
                "skipped": skipped, "ts_pi": list(ts_pi), "pi_ctrls": pi_ctrls,
                "vel_ctrls": vel_ctrls, "base_amplitude_m": base_max}
    return ctx.get("closed_loop_studies", compute)


def _golden(ctx):
    def compute():
        out = {}
        for n in CONTROLLER_NAMES:
            path = GOLDEN_DIR / f"{n}.npz"
            if not path.exists():
                out[n] = {"passed": False, "worst_ratio": float("inf"), "missing": str(path)}
                continue
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
            r = run(n, golden_scenario(), ctx.params) if ctx.params == _table1() else None
            if r is None:
                out[n] = {"passed": False, "worst_ratio": float("inf"),
                          "missing": "golden runs are for Table 1 parameters only"}
                continue
            out[n] = golden_compare(r, data)
        return out
    return ctx.get("closed_loop_golden", compute)


def _table1():
    from hpea_analysis.params import TABLE1

    return TABLE1


# ---------------------------------------------------------------------------- table 2

def _rel_change_pct(v, base):
    """100 (v / base - 1), NaN when base is zero."""
    return float("nan") if base == 0 else 100.0 * (v / base - 1.0)


def _fmt_pct(x):
    return "n/a" if not np.isfinite(x) else f"{x:+.1f} %"


def _ranking_text(summaries) -> tuple[str, str]:
    ours = " < ".join(LABEL[n] for n in M.ranking(summaries))
    paper = " < ".join(LABEL[n] for n in M.ranking(M.PAPER_TABLE2))
    return ours, paper


def _v7(runs, studies) -> CheckResult:
    worst_cmd, applied_bad, arr_bad = 0.0, 0, 0
    for n, r in runs.items():
        p = r.params
        worst_cmd = max(worst_cmd, r.counters["max_bound_excess"])
        applied_bad += r.counters["applied_out_of_bounds"]
        arr_bad += int(np.sum((r.u_v < 0) | (r.u_v > 1))) + int(np.sum(np.abs(r.F_e) > p.F_e_max))
    for key, (s, _) in studies["results"].items():
        worst_cmd = max(worst_cmd, s["max_bound_excess"])
        applied_bad += s["applied_out_of_bounds"]
    passed = worst_cmd <= QP_BOUND_TOL and applied_bad == 0 and arr_bad == 0
    return CheckResult(
        "V7", "hard input bounds in the closed loop: every command as returned and every applied "
        "input (valves [0, 1], |F_e| <= 30 N, F_p,d in [F_p_min, F_p_max])", worst_cmd,
        "command <= 1e-6 beyond; applied never beyond", passed,
        "tests/test_simulate.py::test_every_controller_applied_inputs_in_bounds",
        details={"runs": len(runs) + len(studies["results"]), "max_command_excess": worst_cmd,
                 "applied_out_of_bounds_checks": applied_bad,
                 "recorded_samples_out_of_bounds": arr_bad})


def _v8(runs, studies) -> CheckResult:
    worst, viol, n_runs = 0.0, 0, 0
    for n, r in runs.items():
        if n == "mpc2":
            worst = max(worst, r.counters["max_rate_excess"])
            viol += r.counters["rate_violations"]
            n_runs += 1
    for key, (s, _) in studies["results"].items():
        if key[2] == "mpc2":
            worst = max(worst, s["max_rate_excess"])
            viol += s["rate_violations"]
            n_runs += 1
    return CheckResult(
        "V8", "MPC2 rate bounds (19): every applied change of [F_p,d, F_e] between samples",
        worst, "within Delta-u bounds + 1e-6", bool(worst <= RATE_TOL and n_runs > 0),
        "tests/test_simulate.py::test_every_controller_applied_inputs_in_bounds",
        details={"mpc2_runs": n_runs, "samples_beyond": viol})


def _v10(runs, studies) -> CheckResult:
    unusable, fails, fbs, samples = 0, 0, 0, 0
    for r in runs.values():
        c = r.counters
        unusable += c["nonfinite_commands"] + c["loop_holds"]
        fails += c["solver_failures"]
        fbs += c["fallbacks"]
        samples += c["n_ctrl_samples"]
    for s, _ in studies["results"].values():
        unusable += s["nonfinite_commands"]
        fails += s["solver_failures"]
        fbs += s["fallbacks"]
        samples += s["n_ctrl_samples"]
    return CheckResult(
        "V10", "closed-loop feasibility: every controller sample of every closed-loop run "
        "(paper scenario and all study runs; random initial states in the property test) returns "
        "a usable input", float(unusable), "0 unusable samples", unusable == 0,
        "tests/test_simulate.py::test_property_random_initial_states_every_sample_usable",
        details={"controller_samples": samples, "solver_failures": fails, "fallbacks": fbs})


def _v23(golden) -> CheckResult:
    worst = max((g.get("worst_ratio", float("inf")) for g in golden.values()), default=float("inf"))
    return CheckResult(
        "V23", "golden closed-loop runs (0.6 s, all four controllers) vs hpea_analysis/data/golden/*.npz",
        float(worst), "every signal within its solver-accuracy tolerance (ratio <= 1)",
        all(g.get("passed", False) for g in golden.values()), "tests/test_golden.py::test_golden_run",
        details={n: {"passed": g.get("passed", False), "worst_ratio": g.get("worst_ratio"),
                     **({"missing": g["missing"]} if "missing" in g else {})}
                 for n, g in golden.items()})


def table2_section(ctx) -> Section:
    """Table 2 reproduced, the paper's claims against ours, and the closed-loop checks."""
    runs = _runs(ctx)
    summ = _summaries(ctx)
    studies = _studies(ctx)
    golden = _golden(ctx)
    sc = report_scenario(ctx)
    ref = sc.reference(ctx.params.dt_plant)

    cols = ["Row", "Unit"]
    for n in CONTROLLER_NAMES:
        cols += [f"{LABEL[n]} paper", f"{LABEL[n]} ours"]
    t2 = Table(cols, M.table2_rows(summ), caption="Table 2: the paper's numbers and ours side by "
               "side (ours: Python + PIQP on this machine; paper: MATLAB + YALMIP, Intel Core i5)")
    claims = M.claims_table(summ)
    claim_rows = [[c["claim"], c["paper_pct"], round(c["paper_table2_pct"], 1), _fmt_pct(c["ours_pct"]),
                   "yes" if c["ordering_holds"] else "NO", "yes" if c["within_10_points"] else "no"]
                  for c in claims]
    n_order = sum(c["ordering_holds"] for c in claims)
    ours_rank, paper_rank = _ranking_text(summ)

    seg_labels = list(runs[CONTROLLER_NAMES[0]].labels)
    seg_rows = []
    for lab in seg_labels:
        row = [lab]
        for n in CONTROLLER_NAMES:
            row.append(round(summ[n]["segment_rmse_mm"].get(lab, float("nan")), 2))
        for n in CONTROLLER_NAMES:
            row.append(f"{100 * M.segment_share_of_mse(runs[n]).get(lab, 0.0):.0f} %")
        seg_rows.append(row)
    seg_tab = Table(["Segment"] + [f"RMSE {LABEL[n]} [mm]" for n in CONTROLLER_NAMES]
                    + [f"share of MSE {LABEL[n]}" for n in CONTROLLER_NAMES], seg_rows,
                    caption="Where the tracking error comes from: RMSE per reference segment and each "
                    "segment's share of the run's squared error")

    rob_rows = []
    for n in CONTROLLER_NAMES:
        s, c = summ[n], runs[n].counters
        rob_rows.append([LABEL[n], s["n_ctrl_samples"], s["solver_failures"], s["fallbacks"],
                         s["bound_violations"], s["rate_violations"], s["nonfinite_commands"],
                         s["applied_out_of_bounds"], c["budget_overruns"],
                         round(s["calc_p99_ms"], 4), s["status_counts"],
                         round(100 * s["saturation"]["valve_at_1"], 1), s["saturation"]["F_e_saturation_events"],
                         round(s["smoothness"]["F_e_tv_N_per_sec"], 1)])
    rob = Table(["Controller", "samples", "solver failures", "fallbacks", "bound violations",
                 "rate violations (V8)", "unusable commands", "applied out of bounds",
                 "calls > T_s (wall clock)", "p99 calc [ms]", "statuses", "time with a valve at 1 [%]",
                 "F_e saturation events", "F_e variation [N/s]"], rob_rows,
                caption="Robustness and saturation: every count of the closed loop (never hidden)")

    dem = M.reference_demand(ref, ctx.params)
    dem_rows = [[d["segment"], round(d["peak_v_mps"], 3), round(d["peak_a_mps2"], 2),
                 round(d["peak_inertial_N"], 1), round(d["peak_need_neg_N"], 1), round(d["peak_need_pos_N"], 1),
                 f"[{d['available_neg_N']:.0f}, {d['available_pos_N']:.0f}]"]
                for d in dem if d["peak_a_mps2"] > 0]
    dem_tab = Table(["Segment", "peak v_d [m/s]", "peak a_d [m/s^2]", "m_L |a_d| [N]",
                     "need min [N]", "need max [N]", "available F_p + F_e [N]"], dem_rows,
                    caption="What the sine segments ask of the actuators (m_L a_d + C_v v_d + F_kf sign v_d) "
                    "against what the actuators can give; steps are impulses and excluded")

    # why the numbers differ (all figures computed)
    rmse_list = ", ".join(f"{LABEL[n]} {summ[n]['rmse_mm']:.1f} mm" for n in CONTROLLER_NAMES)
    worst_seg = {n: max(M.segment_share_of_mse(runs[n]).items(), key=lambda kv: kv[1]) for n in CONTROLLER_NAMES}
    # largest amplitude of the family: the RMSE range it gives, for the magnitude comparison
    amp_keys = [k for k in studies["results"] if k[0] == "amp"]
    big_f = max((k[1] for k in amp_keys), default=None)
    if big_f is not None and big_f > 1.0:
        big = [studies["results"][("amp", big_f, n)][0]["rmse_mm"] for n in CONTROLLER_NAMES]
        big_txt = (f"; at {big_f:g} times our amplitude our RMSEs span {min(big):.1f}-{max(big):.1f} mm "
                   "(sensitivity section), so a larger or faster trajectory is the likeliest reason")
    else:
        big_txt = ""
    first_lab = seg_labels[0]
    rest_err = ", ".join(f"{LABEL[n]} {summ[n]['segment_rmse_mm'].get(first_lab, float('nan')):.1f} mm"
                         for n in CONTROLLER_NAMES)
    why = [
        f"The trajectory is ours: the paper gives no amplitudes or durations. With our scenario "
        f"({sc.description}) our RMSEs are {rmse_list}; the paper's are 23.9-53.0 mm{big_txt}. "
        "The amplitude family in the sensitivity section shows how the ranking moves with the "
        "amplitude; we did not tune the trajectory, the plant or the gains towards the paper's numbers.",
        "Largest share of each controller's squared error: " + "; ".join(
            f"{LABEL[n]}: {lab} ({100 * share:.0f} %)" for n, (lab, share) in worst_seg.items()) + ".",
        f"Ranking by RMSE, ours: {ours_rank}; the paper's: {paper_rank}.",
        "Calculation times are wall-clock times of Python + PIQP (dense interior point) on this "
        "machine, against MATLAB + YALMIP in the paper: only their order of magnitude and their "
        "ranking are comparable, and the maxima are sensitive to whatever else the machine runs. "
        "Each maximum includes the run's first call (first call / largest of the rest, ms): "
        + "; ".join(f"{LABEL[n]} {summ[n]['calc_first_ms']:.2g} / {summ[n]['calc_max_warm_ms']:.2g}"
                    for n in CONTROLLER_NAMES) + "; `make bench` times 11,000 warm samples per "
        "controller under a real-time policy.",
        "The MPCs use the previewed reference x_d(k+1..k+N_p) (the trajectory is pre-planned; the "
        "paper does not say whether its MPCs did), so they move before a step: RMSE in the "
        f"'{first_lab}' segment before the first step: {rest_err}.",
    ]

    # Section 4's qualitative statements, each evaluated on our runs
    seg4 = next((lab for lab in seg_labels if "4 Hz" in lab), None)
    peak4 = {n: summ[n]["segment_peak_error_mm"].get(seg4, float("nan")) for n in CONTROLLER_NAMES} if seg4 else {}
    over = {n: max(summ[n]["step_overshoot_mm"].values(), default=float("nan")) for n in CONTROLLER_NAMES}
    tv_fe = {n: summ[n]["smoothness"]["F_e_tv_N_per_sec"] for n in CONTROLLER_NAMES}
    tv_v = {n: summ[n]["smoothness"]["valves_tv_per_sec"] for n in CONTROLLER_NAMES}
    calc = {n: summ[n]["calc_avg_ms"] for n in CONTROLLER_NAMES}
    mpcs = ("mpc1", "mpc2", "mpc3")

    def _vals(d, unit, digits=1):
        return ", ".join(f"{LABEL[n]} {d[n]:.{digits}f}{unit}" for n in CONTROLLER_NAMES)

    qual = [
        ["the linear controller has a bigger overshoot (after the steps)",
         _vals(over, " mm"), "yes" if all(over["linear"] > over[n] for n in mpcs) else "NO"],
        ["the linear controller has larger error peaks at 4 Hz",
         _vals(peak4, " mm") if seg4 else "no 4 Hz segment",
         ("yes" if all(peak4["linear"] > peak4[n] for n in mpcs) else "NO") if seg4 else "n/a"],
        ["the linear controller produces the smoothest electric force",
         _vals(tv_fe, " N/s"), "yes" if all(tv_fe["linear"] < tv_fe[n] for n in mpcs) else "NO"],
        ["the linear controller produces the smoothest valve commands",
         _vals(tv_v, " 1/s"), "yes" if all(tv_v["linear"] < tv_v[n] for n in mpcs) else "NO"],
        ["MPC1 requires the highest calculation time (average, wall clock)",
         _vals(calc, " ms", 3), "yes" if all(calc["mpc1"] > calc[n] for n in CONTROLLER_NAMES if n != "mpc1") else "NO"],
        ["the linear controller has a much faster calculation time",
         _vals(calc, " ms", 3), "yes" if all(calc["linear"] * 10 < calc[n] for n in mpcs) else "NO"],
    ]
    qual_tab = Table(["Statement (Section 4)", "ours", "holds"], qual,
                     caption="The paper's qualitative statements about Figures 4-8 and Table 2 on our runs "
                     "(smoothness: total variation per second; 'much faster': at least 10x)")
    lag = {n: summ[n]["force_lag_fit"] for n in ("mpc2", "mpc3", "linear")}
    worse = [lab for lab in seg_labels
             if summ["mpc3"]["segment_rmse_mm"].get(lab, 0) > summ["mpc2"]["segment_rmse_mm"].get(lab, 0)]
    why.append(
        f"MPC3 against MPC2: MPC3's RMSE is higher in {len(worse)} of {len(seg_labels)} segments "
        f"({', '.join(worse) if worse else 'none'}). MPC3's force model (24) is not the obvious cause: "
        f"a least-squares fit of dF_p/dt = kappa_eff (F_p,d - F_p) to our MPC3 run gives kappa_eff = "
        f"{lag['mpc3']['kappa_eff_per_s']:.1f} 1/s (R^2 {lag['mpc3']['r2']:.2f}) against Table 1's "
        f"kappa = {MPC3Settings().kappa:g} 1/s (MPC2 run: {lag['mpc2']['kappa_eff_per_s']:.1f} 1/s, "
        f"linear: {lag['linear']['kappa_eff_per_s']:.1f} 1/s).")

    choices = [
        f"Rates: plant {ctx.params.dt_plant * 1e3:g} ms (Table 1), MPCs {MPC2Settings().Ts * 1e3:g} ms and "
        f"linear {LinearPDSettings().Ts * 1e3:g} ms (Table 2), inner PI {ctx.params.Ts_pi * 1e3:g} ms "
        "(our choice, evidence in the sensitivity section); zero-order holds; no computation delay.",
        "Measurements: the plant state without noise; velocity from the plant state (the paper's "
        "simulation; a backward-difference estimate is an option, see the sensitivity section); "
        "F_p from the measured pressures by (3).",
        "RMSE, mean |F_p|, mean |F_e|: over every 0.5 ms plant step of the whole run. Calculation time "
        "per sample: the wall-clock time of one call of the outer controller (time.perf_counter_ns); "
        "the inner PI calls are timed separately.",
        "Linear controller: (26) with the model mass and C_v_hat times the measured velocity; its "
        "commands saturated at the actuator limits (F_e at +/-30 N, F_p,d at the reachable "
        "[F_p_min, F_p_max]).",
        "Every command is checked in the loop: solver status, fallbacks, bound excess (counted, then "
        "projected so the applied input is never beyond), non-finite commands (counted, previous "
        "command held), MPC2's rate bounds.",
    ]

    verdict = (f"The paper's orderings hold for {n_order} of its {len(claims)} relative claims on our "
               f"scenario. " + " ".join(
                   f"Not reproduced: {c['claim']} (ours {_fmt_pct(c['ours_pct'])})." for c in claims
                   if not c["ordering_holds"]))

    blocks = [
        Text(f"Closed-loop simulation of the four controllers on the nonlinear plant (RK4, stick-slip, "
             f"end stops), Table 1 parameters, reference `{sc.name}`: {sc.description}; "
             f"{ref.duration:g} s. Figures 4-8 are in the next section."),
        t2,
        Text(f"Ranking by RMSE, ours: **{ours_rank}**; the paper's: {paper_rank}."),
        Table(["Claim (Section 4, abstract)", "paper [%]", "paper's Table 2 implies [%]", "ours",
               "ordering holds", "within 10 points"], claim_rows,
              caption="The paper's relative claims against our runs (reduction = 1 - subject/other)"),
        Text(verdict),
        qual_tab,
        seg_tab,
        Bullets(why),
        rob,
        dem_tab,
        Text("Choices where the paper is silent:"),
        Bullets(choices),
    ]
    table2_json = {}
    for n in CONTROLLER_NAMES:
        s = dict(summ[n])
        table2_json[n] = s
    comparison = {"paper": M.PAPER_TABLE2, "paper_source": M.PAPER_SOURCE, "claims": claims,
                  "ranking_ours": M.ranking(summ), "ranking_paper": M.ranking(M.PAPER_TABLE2),
                  "scenario": {"name": sc.name, "description": sc.description, "duration_s": ref.duration},
                  "reference_demand": dem}
    results = {n: {k: summ[n][k] for k in ("rmse_mm", "mean_abs_fp_N", "mean_abs_fe_N", "calc_avg_ms",
                                            "calc_max_ms", "solver_failures", "fallbacks",
                                            "bound_violations")} for n in CONTROLLER_NAMES}
    results["claims_ordering_holds"] = n_order
    results["ranking"] = M.ranking(summ)
    timings = {n: {"calc_avg_ms": summ[n]["calc_avg_ms"], "calc_max_ms": summ[n]["calc_max_ms"],
                   "calc_first_ms": summ[n]["calc_first_ms"],
                   "calc_max_warm_ms": summ[n]["calc_max_warm_ms"], "calc_p99_ms": summ[n]["calc_p99_ms"], "pi_calc_avg_ms": summ[n]["pi_calc_avg_ms"],
                   **M.timing_counts(runs[n])} for n in CONTROLLER_NAMES}
    checks = [_v7(runs, studies), _v8(runs, studies), _v10(runs, studies), _v23(golden)]
    return Section("table2", "Table 2: the four controllers compared", blocks,
                   json_files={"table2.json": table2_json, "table2_comparison.json": comparison},
                   results=results, timings=timings, checks=checks)


# ---------------------------------------------------------------------------- figures

def _controller_figure(r, number: int):
    import matplotlib.pyplot as plt

    p = r.params
    fig, ax = plt.subplots(4, 1, figsize=(10, 10), sharex=True, constrained_layout=True)
    t = r.t
    ax[0].plot(t, r.x_d * 1e3, "k--", lw=1.2, label="reference $x_{p,d}$")
    ax[0].plot(t, r.x_p * 1e3, color=COLOR[r.controller], lw=1.2, label="position $x_p$")
    ax[0].set_ylabel("position [mm]")
    ax[0].set_title(f"(a) position tracking, RMSE {M.rmse_mm(r):.1f} mm", loc="left", fontsize=10)
    if np.all(np.isfinite(r.F_pd)):
        ax[1].plot(t, r.F_pd, color="0.6", lw=0.8, label="desired $F_{p,d}$")
    ax[1].plot(t, r.F_p, color="tab:purple", lw=1.0, label="pneumatic $F_p$")
    ax[1].plot(t, r.F_e, color="tab:cyan", lw=1.0, label="electric $F_e$")
    for s in (1, -1):
        ax[1].axhline(s * p.F_e_max, color="tab:cyan", ls=":", lw=0.8)
    ax[1].set_ylabel("force [N]")
    ax[1].set_title(f"(b) actuator forces (dotted: $\\pm F_{{e,max}}$ = {p.F_e_max:g} N)", loc="left", fontsize=10)
    ax[2].plot(t, r.u_v[:, 0], color="tab:green", lw=0.9, label="$u_{v1}$ (charge A)")
    ax[2].plot(t, r.u_v[:, 1], color="tab:brown", lw=0.9, label="$u_{v2}$ (vent A)")
    ax[2].set_title("(c) commands to the valves of chamber A", loc="left", fontsize=10)
    ax[3].plot(t, r.u_v[:, 2], color="tab:green", lw=0.9, label="$u_{v3}$ (charge B)")
    ax[3].plot(t, r.u_v[:, 3], color="tab:brown", lw=0.9, label="$u_{v4}$ (vent B)")
    ax[3].set_title("(d) commands to the valves of chamber B", loc="left", fontsize=10)
    for a in ax[2:]:
        a.set_ylabel("valve command [-]")
        a.set_ylim(-0.05, 1.08)
    ax[3].set_xlabel("time [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(loc="upper right", fontsize=8, ncol=3)
    fig.suptitle(f"Figure {number}: {LABEL[r.controller]} (T_s = {r.Ts * 1e3:g} ms)", fontsize=12)
    return fig


def _errors_figure(runs):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 1, figsize=(10, 4.5), constrained_layout=True)
    for n in CONTROLLER_NAMES:
        r = runs[n]
        ax.plot(r.t, (r.x_d - r.x_p) * 1e3, color=COLOR[n], lw=0.9,
                label=f"{LABEL[n]} (RMSE {M.rmse_mm(r):.1f} mm)")
    r0 = runs[CONTROLLER_NAMES[0]]
    ymax = ax.get_ylim()[1]
    for lab, i0, _ in _segments(r0):
        ax.axvline(i0 * r0.dt_plant, color="0.8", lw=0.7, zorder=0)
        ax.text(i0 * r0.dt_plant + 0.03, ymax * 0.92, lab, fontsize=7, color="0.4", va="top")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("tracking error $x_{p,d} - x_p$ [mm]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize=8, ncol=2)
    ax.set_title("Figure 8: position tracking errors of the four controllers", fontsize=11)
    return fig


def _segments(r):
    seg = np.asarray(r.segment)
    out, start = [], 0
    for i in range(1, len(seg) + 1):
        if i == len(seg) or seg[i] != seg[start]:
            out.append((r.labels[int(seg[start])], start, i))
            start = i
    return out


def figures_section(ctx) -> Section:
    """Figures 4-8 of the paper, from our runs."""
    runs = _runs(ctx)
    blocks = [Text("As in the paper's Figures 4-7: (a) position tracking, (b) actuator forces, "
                   "(c) commands to the valves of chamber A, (d) of chamber B; Figure 8 the four "
                   "tracking errors on one axis. For MPC1 the valve commands come from the MPC; "
                   "for the others from the inner PI loop (20)-(22).")]
    names = {"mpc1": "fig4_mpc1", "mpc2": "fig5_mpc2", "mpc3": "fig6_mpc3", "linear": "fig7_linear"}
    for i, n in enumerate(CONTROLLER_NAMES, start=4):
        blocks.append(Figure(names[n], _controller_figure(runs[n], i),
                             f"Figure {i}. Position tracking and force allocation using {LABEL[n]}: "
                             "(a) position tracking, (b) actuator forces, (c) command to the valves "
                             "controlling chamber A, (d) command to the valves controlling chamber B."))
    blocks.append(Figure("fig8_errors", _errors_figure(runs),
                         "Figure 8. Comparison of the position tracking errors with the four control laws."))
    return Section("figures", "Figures 4-8: closed-loop responses", blocks,
                   results={"figures": [*names.values(), "fig8_errors"]})


# ---------------------------------------------------------------------------- sensitivity

def _amp_figure(amps_mm, table, claims_by_amp):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    for n in CONTROLLER_NAMES:
        ax[0].plot(amps_mm, [table[a][n]["rmse_mm"] for a in amps_mm], "o-", color=COLOR[n], label=LABEL[n])
    ax[0].set_xlabel("amplitude A [mm] (steps, 1 Hz sine; 4 Hz sine scaled alike)")
    ax[0].set_ylabel("position RMSE [mm]")
    ax[0].grid(True, alpha=0.3)
    ax[0].legend(fontsize=8)
    ax[0].set_title("RMSE against amplitude", fontsize=10)
    for other in ("mpc1", "mpc2", "linear"):
        ax[1].plot(amps_mm, [M.relative_reduction_pct(table[a]["mpc3"]["rmse_mm"], table[a][other]["rmse_mm"])
                             for a in amps_mm], "o-", color=COLOR[other], label=f"vs {LABEL[other]}")
    for pct, other in ((46, "mpc1"), (20, "mpc2"), (55, "linear")):
        ax[1].axhline(pct, color=COLOR[other], ls=":", lw=0.9)
    ax[1].axhline(0, color="k", lw=0.6)
    ax[1].set_xlabel("amplitude A [mm]")
    ax[1].set_ylabel("MPC3's RMSE reduction [%]")
    ax[1].set_title("MPC3's RMSE reduction (dotted: the paper's 46/20/55 %)", fontsize=10)
    ax[1].grid(True, alpha=0.3)
    ax[1].legend(fontsize=8)
    return fig


def sensitivity_section(ctx) -> Section:
    """Amplitude family and ranking; the inner PI period; the velocity estimate."""
    summ = _summaries(ctx)
    st = _studies(ctx)
    res = st["results"]
    base_A = st["base_amplitude_m"]
    # ---- amplitude family
    amps = sorted(set(st["factors"]) | {1.0})
    table = {}
    for f in amps:
        a_mm = round(f * base_A * 1e3, 6)
        table[a_mm] = {n: (summ[n] if f == 1.0 else res[("amp", f, n)][0]) for n in CONTROLLER_NAMES}
    amps_mm = sorted(table)
    rows, claims_by_amp, fam_json = [], {}, {}
    for a in amps_mm:
        s = table[a]
        rank = M.ranking(s)
        cl = M.claims_table(s)
        claims_by_amp[a] = cl
        rows.append([a] + [round(s[n]["rmse_mm"], 2) for n in CONTROLLER_NAMES]
                    + [" < ".join(LABEL[n] for n in rank), f"{sum(c['ordering_holds'] for c in cl)}/5",
                       sum(s[n]["solver_failures"] + s[n]["fallbacks"] for n in CONTROLLER_NAMES)])
        fam_json[f"{a:g}"] = {"rmse_mm": {n: s[n]["rmse_mm"] for n in CONTROLLER_NAMES},
                              "mean_abs_fp_N": {n: s[n]["mean_abs_fp_N"] for n in CONTROLLER_NAMES},
                              "mean_abs_fe_N": {n: s[n]["mean_abs_fe_N"] for n in CONTROLLER_NAMES},
                              "ranking": rank, "claims": cl}
    fam_tab = Table(["A [mm]"] + [f"RMSE {LABEL[n]} [mm]" for n in CONTROLLER_NAMES]
                    + ["ranking (best first)", "paper's orderings holding", "solver failures + fallbacks"],
                    rows, caption="Amplitude family: every position of the scenario scaled (the 4 Hz sine "
                    "stays at 0.4 A for the paper-like scenario)")
    rankings = {a: tuple(M.ranking(table[a])) for a in amps_mm}
    distinct = sorted(set(rankings.values()), key=lambda r: min(a for a in amps_mm if rankings[a] == r))
    rank_text = "; ".join(
        f"{' < '.join(LABEL[n] for n in rk)} at A = {', '.join(f'{a:g}' for a in amps_mm if rankings[a] == rk)} mm"
        for rk in distinct)
    best_counts = {n: sum(1 for a in amps_mm if rankings[a][0] == n) for n in CONTROLLER_NAMES}
    # ---- Ts_pi
    ts_rows, ts_json = [], {}
    for n in st["pi_ctrls"]:
        for ts in sorted(set(st["ts_pi"]) | {ctx.params.Ts_pi}):
            s = summ[n] if abs(ts - ctx.params.Ts_pi) < 1e-12 else res[("tspi", ts, n)][0]
            ts_rows.append([LABEL[n], ts * 1e3, round(s["rmse_mm"], 2), round(s["mean_abs_fp_N"], 2),
                            round(s["force_tracking_rms_N"], 2), round(s["smoothness"]["valves_tv_per_sec"], 2),
                            round(100 * s["saturation"]["valve_at_1"], 1), s["solver_failures"] + s["fallbacks"]])
            ts_json.setdefault(n, {})[f"{ts * 1e3:g}"] = {
                k: s[k] for k in ("rmse_mm", "mean_abs_fp_N", "mean_abs_fe_N", "force_tracking_rms_N")}
    ts_tab = Table(["Controller", "Ts_pi [ms]", "RMSE [mm]", "mean |F_p| [N]", "RMS(F_p,d - F_p) [N]",
                    "valve command variation [1/s]", "time with a valve at 1 [%]",
                    "solver failures + fallbacks"], ts_rows,
                   caption="Inner PI period: the paper does not state it for MPC2/MPC3 (the linear "
                   "controller's outer loop runs at 1 ms)")
    ts_text = []
    for n in st["pi_ctrls"]:
        d = ts_json[n]
        base = d[f"{ctx.params.Ts_pi * 1e3:g}"]
        parts = []
        for k, v in sorted(d.items(), key=lambda kv: float(kv[0])):
            if float(k) == ctx.params.Ts_pi * 1e3:
                continue
            parts.append(f"{k} ms: RMSE {_fmt_pct(_rel_change_pct(v['rmse_mm'], base['rmse_mm']))}, "
                         f"force-tracking RMS "
                         f"{_fmt_pct(_rel_change_pct(v['force_tracking_rms_N'], base['force_tracking_rms_N']))}")
        ts_text.append(f"{LABEL[n]} against {ctx.params.Ts_pi * 1e3:g} ms: " + "; ".join(parts) + ".")
    rmse_changes = [abs(_rel_change_pct(v["rmse_mm"], ts_json[n][f"{ctx.params.Ts_pi * 1e3:g}"]["rmse_mm"]))
                    for n in st["pi_ctrls"] for v in ts_json[n].values()]
    rmse_changes = [x for x in rmse_changes if np.isfinite(x)] or [float("nan")]
    ts_conclusion = (
        f"Over Ts_pi = {min(st['ts_pi']) * 1e3:g}-{max(st['ts_pi']) * 1e3:g} ms the RMSE of every controller "
        f"changes by at most {max(rmse_changes):.1f} % from its value at {ctx.params.Ts_pi * 1e3:g} ms, so "
        "the choice does not drive the comparison. We keep 1 ms: it is the linear controller's outer "
        "rate (Table 2), so all three two-loop controllers share one inner loop, and it is shorter "
        "than the spool time constant tau_v, so the PI hold adds less delay than the valve itself.")
    # ---- velocity estimate
    v_rows = []
    for n in st["vel_ctrls"]:
        s0, s1 = summ[n], res[("vel", "backward_difference", n)][0]
        v_rows.append([LABEL[n], round(s0["rmse_mm"], 2), round(s1["rmse_mm"], 2),
                       round(s0["mean_abs_fe_N"], 2), round(s1["mean_abs_fe_N"], 2),
                       s1["solver_failures"] + s1["fallbacks"]])
    v_tab = Table(["Controller", "RMSE, v from state [mm]", "RMSE, backward difference [mm]",
                   "mean |F_e|, state [N]", "mean |F_e|, backward difference [N]",
                   "solver failures + fallbacks (b.d.)"], v_rows,
                  caption="Velocity the controller sees: plant state (default, as the paper's "
                  "simulation) or (x_p(k) - x_p(k-1))/T_s")
    blocks = [
        Text(f"Amplitude family on the report's scenario (base amplitude {base_A * 1e3:g} mm)"
             + (f"; factors {st['skipped']} skipped because the reference would leave the stroke" if st["skipped"] else "")
             + f". Rankings by RMSE: {rank_text}. Best controller: "
             + ", ".join(f"{LABEL[n]} at {c} of {len(amps_mm)} amplitudes" for n, c in best_counts.items() if c) + "."),
        fam_tab,
        Figure("sensitivity_amplitude", _amp_figure(amps_mm, table, claims_by_amp),
               "RMSE of the four controllers against the amplitude, and MPC3's RMSE reduction against "
               "the others with the paper's claimed reductions dotted."),
        Text(f"Inner PI period Ts_pi (our choice {ctx.params.Ts_pi * 1e3:g} ms, a parameter): the valve "
             f"spool time constant is tau_v = {ctx.params.tau_v * 1e3:g} ms (Table 1) and the linear "
             "controller's outer loop runs at 1 ms (Table 2)."),
        ts_tab,
        Bullets(ts_text),
        Text(ts_conclusion),
        v_tab,
    ]
    results = {"amplitude_rankings": {f"{a:g}": list(rankings[a]) for a in amps_mm},
               "best_counts": best_counts}
    return Section("sensitivity", "Sensitivity: amplitude, inner PI period, velocity estimate", blocks,
                   json_files={"sensitivity.json": {"amplitude_family": fam_json, "ts_pi": ts_json,
                                                    "skipped_factors": st["skipped"],
                                                    "velocity": {r[0]: r[1:] for r in v_rows}}},
                   results=results)
