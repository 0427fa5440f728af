"""Report sections of the closed loop: Table 2, Figures 4-8, and the sensitivity studies.

* ``table2``: Table 2 side by side with the paper, its relative claims, where the error comes
  from, the robustness counters, the reference's demand on the actuators; writes
  ``reports/table2.json`` (the same record per controller as ``hpea simulate`` writes) and
  ``reports/table2_comparison.json``; records V7, V8, V10, V23. Our own controller (the
  offset-free MPC, :mod:`hpea_analysis.control.offset_free`) is an extra last column of Table 2,
  a row of the robustness and timing tables, its own record ``"ofmpc"`` in ``table2.json`` and a
  paragraph with its result against MPC3 and the goal, and its limits, measured in the report;
  the paper's ranking, claims and Section 4 statements stay the paper's four
  (:data:`~hpea_analysis.constants.CONTROLLER_NAMES`).
* ``figures``: Figures 4-7 (per controller: position, forces, chamber A valves, chamber B
  valves), Figure 8 (the four tracking errors on one axis) and Figure 9 (ours against MPC3, on
  its own: Figures 4-8 stay the paper's).
* ``sensitivity``: the amplitude family (how the ranking depends on the amplitude), the inner
  PI period ``Ts_pi`` (the evidence for our 1 ms choice) and the velocity estimate.

The four paper-scenario runs are :func:`hpea_analysis.report.runs.closed_loop_runs`, ours
:func:`~hpea_analysis.report.runs.own_runs` and :func:`~hpea_analysis.report.runs.own_limit_runs`;
the study runs, the verdicts and the figures of merit are :mod:`hpea_analysis.analysis.closed_loop`.
These sections render them.
"""

from __future__ import annotations

import math

import numpy as np

from hpea_analysis.analysis import closed_loop as CL
from hpea_analysis.analysis import metrics as M
from hpea_analysis.control.settings import LinearPDSettings, MPC2Settings, MPC3Settings
from hpea_analysis.report.blocks import Bullets, Figure, Section, Table, Text
from hpea_analysis.report.labels import COLOR, LABEL, LINESTYLE, OFMPC, OFMPC_LABEL
from hpea_analysis.report.limits import report_limit
from hpea_analysis.report.runs import (LIMIT_TAIL_S, closed_loop_runs, closed_loop_summaries, identified_scenario,
                                       limit_step_scenario, own_limit_runs, own_runs, report_scenario,
                                       sensitivity_runs, sensitivity_scenario)
from hpea_analysis.control.registry import CONTROLLER_NAMES
from hpea_analysis.sim.scenarios import paper_scenario
from hpea_analysis.verification.measurers import OFMPC_GOAL_REDUCTION_PCT, OFMPC_MEDIAN_MS_MAX

__all__ = ["table2_section", "figures_section", "sensitivity_section", "paper_sensitivity_section",
           "ours_vs_mpc3"]


# ---------------------------------------------------------------------------- shared data

def _runs(ctx):
    return closed_loop_runs(ctx)


def _summaries(ctx) -> dict[str, dict]:
    return closed_loop_summaries(ctx)


def _studies(ctx) -> CL.StudyRuns:
    """Amplitude family, Ts_pi study and velocity-estimate runs, cached."""
    return ctx.get("closed_loop_studies",
                   lambda: CL.study_runs(ctx.params, report_scenario(ctx), quick=ctx.quick, progress=ctx.progress))


def _golden(ctx) -> dict:
    return ctx.get("closed_loop_golden", lambda: CL.golden_comparison(ctx.params))


def _own_summaries(ctx) -> dict[str, dict]:
    """Table 2 records of our controller's run (apart from :func:`_summaries`: the paper's four)."""
    return ctx.get("own_summaries", lambda: {n: M.summary(r) for n, r in own_runs(ctx).items()})


def _hold_error_mm(r, tail_s: float) -> dict[str, float]:
    """Tracking error x_d - x_p over the last ``tail_s`` seconds of run ``r`` [mm]: min, max,
    mean and mean absolute value."""
    n = max(1, int(round(tail_s / r.dt_plant)))
    e = (np.asarray(r.x_d) - np.asarray(r.x_p))[-n:] * 1e3
    return {"min_mm": float(e.min()), "max_mm": float(e.max()), "mean_mm": float(e.mean()),
            "mean_abs_mm": float(np.mean(np.abs(e)))}


def ours_vs_mpc3(ours: dict, mpc3: dict, judged: bool) -> dict:
    """Our controller's Table 2 record ``ours`` against MPC3's ``mpc3`` (:func:`M.summary`
    records of runs on one scenario): the RMSE reduction 1 - ours/MPC3 [%] and the goal for it
    (a reduction of at least :data:`OFMPC_GOAL_REDUCTION_PCT` %, a median time per sample of at
    most :data:`OFMPC_MEDIAN_MS_MAX` ms, no solver failure, fallback or bound violation).

    ``judged``: the scenario is the one the goal is stated for (the paper scenario at full
    length); otherwise ``goal_met`` is None (not judged here; V32 judges it)."""
    red = M.relative_reduction_pct(ours["rmse_mm"], mpc3["rmse_mm"])
    clean = all(int(ours[k]) == 0 for k in ("solver_failures", "fallbacks", "bound_violations"))
    met = bool(np.isfinite(red) and red >= OFMPC_GOAL_REDUCTION_PCT and clean and ours.get("completed", True)
               and ours["calc_median_ms"] <= OFMPC_MEDIAN_MS_MAX)
    return {"controller": OFMPC, "label": OFMPC_LABEL, "rmse_mm": ours["rmse_mm"], "mpc3_rmse_mm": mpc3["rmse_mm"],
            "rmse_ratio_to_mpc3": ours["rmse_mm"] / mpc3["rmse_mm"] if mpc3["rmse_mm"] else float("nan"),
            "reduction_vs_mpc3_pct": red, "goal_reduction_pct": OFMPC_GOAL_REDUCTION_PCT,
            "goal_median_ms": OFMPC_MEDIAN_MS_MAX, "solver_failures_fallbacks_bound_violations_zero": clean,
            "goal_judged": bool(judged), "goal_met": met if judged else None}


def _own_limits(ctx) -> dict:
    """The limits of our controller measured in this report (:func:`own_limit_runs`): the held
    step under static friction and the identified paper trajectory, against MPC3."""
    lim = own_limit_runs(ctx)
    step = {n: _hold_error_mm(r, LIMIT_TAIL_S) for n, r in lim["step"].items()}
    ident = {n: {"rmse_mm": M.rmse_mm(r), "segment_rmse_mm": M.segment_rmse_mm(r),
                 "solver_failures": int(r.counters["solver_failures"]), "fallbacks": int(r.counters["fallbacks"])}
             for n, r in lim["identified"].items()}
    worst = max(ident[OFMPC]["segment_rmse_mm"].items(), key=lambda kv: kv[1])[0]
    better = [lab for lab, v in ident[OFMPC]["segment_rmse_mm"].items()
              if v < ident["mpc3"]["segment_rmse_mm"].get(lab, float("nan"))]
    demand = next((d for d in M.reference_demand(identified_scenario().reference(ctx.params.dt_plant), ctx.params)
                   if d["segment"] == worst), None)
    return {"step": {"scenario": limit_step_scenario().name, "tail_s": LIMIT_TAIL_S, "error": step},
            "identified": {"per_controller": ident, "worst_segment": worst, "segments_better": better,
                           "segments": list(lim["identified"][OFMPC].labels), "worst_segment_demand": demand}}


def _own_blocks(ctx, runs, summ, own_summ, sc) -> tuple[list, dict]:
    """The paragraph, the per-segment table and the record of our controller against MPC3."""
    so, s3 = own_summ[OFMPC], summ["mpc3"]
    judged = (not ctx.quick) and sc == paper_scenario()
    cmp_ = ours_vs_mpc3(so, s3, judged)
    limits = _own_limits(ctx)
    cmp_["limits"] = limits
    red = cmp_["reduction_vs_mpc3_pct"]
    if judged:
        goal = (f"the goal (at least {OFMPC_GOAL_REDUCTION_PCT:g} % below MPC3 on the paper scenario, "
                f"median <= {OFMPC_MEDIAN_MS_MAX:g} ms per sample, no solver failure or fallback) is "
                + ("**met**" if cmp_["goal_met"] else "**not met**"))
    else:
        goal = (f"the goal (at least {OFMPC_GOAL_REDUCTION_PCT:g} % below MPC3) is stated for the paper "
                f"scenario (`paper.toml`) at full length, which this report's scenario is not: it is not judged "
                "here; V32 (verification section) and the section 'Sensitivity: the mild paper.toml trajectory' "
                "measure it on the paper scenario")
    w = ctx.cache.get("own_warm_ups", {}).get(OFMPC)
    warm = (f" Warm-up: {w.samples} throw-away calls ({', '.join(f'{k} {v}' for k, v in sorted(w.statuses.items()))})."
            if w is not None else "")
    st = limits["step"]["error"]
    idn = limits["identified"]
    i_o, i_3 = idn["per_controller"][OFMPC], idn["per_controller"]["mpc3"]
    ws = idn["worst_segment"]
    n_seg = len(idn["segments"])
    dem = idn["worst_segment_demand"]
    need = (f": it asks up to {max(abs(dem['peak_need_neg_N']), abs(dem['peak_need_pos_N'])):.0f} N of the actuators, "
            f"which give [{dem['available_neg_N']:.0f}, {dem['available_pos_N']:.0f}] N" if dem else "")
    mpc3_changed = "mpc3" in getattr(ctx, "settings", {})
    text = [
        f"**{OFMPC_LABEL}** (`--controller {OFMPC}`, `hpea_analysis.control.offset_free`) is our own controller, "
        "not one of the paper's: MPC3's model, weights and horizon (Table 1's tuning) "
        "augmented with two integrating disturbances, a force on the load and an offset of the delivered "
        "pneumatic force, estimated by a steady-state Kalman filter from the measured position and pneumatic "
        "force, and input targets computed from the estimates and the reference preview (R1 weighs the "
        "input's distance from its target instead of the input). It solves MPC3's QP (same Hessian, bounds, "
        "guard and certificate; the disturbances and targets enter only its linear term; V32). It is the last "
        "column of Table 2 and a row of the robustness and timing tables; the ranking, the claims and the "
        "Section 4 statements above are the paper's four controllers only.",
        f"On this report's scenario (`{sc.name}`): RMSE {so['rmse_mm']:.2f} mm against MPC3's {s3['rmse_mm']:.2f} mm, "
        f"a reduction 1 - ours/MPC3 of {_fmt_pct(red)}; {goal}. Median time per sample {so['calc_median_ms']:.3f} ms "
        f"(MPC3 {s3['calc_median_ms']:.3f} ms); {so['solver_failures']} solver failures, {so['fallbacks']} fallbacks, "
        f"{so['bound_violations']} bound violations. Mean |F_e| {so['mean_abs_fe_N']:.2f} N (MPC3 "
        f"{s3['mean_abs_fe_N']:.2f} N), F_e variation {so['smoothness']['F_e_tv_N_per_sec']:.0f} N/s (MPC3 "
        f"{s3['smoothness']['F_e_tv_N_per_sec']:.0f} N/s)." + warm
        + (" MPC3 runs with the parameter file's [mpc3] table and ours with "
           + ("the file's [ofmpc] table" if OFMPC in getattr(ctx, "settings", {}) else
              "its own defaults (MPC3's Table 1 tuning)")
           + ": compare the two tables before comparing the runs." if mpc3_changed else
           (" Ours runs with the parameter file's [ofmpc] table." if OFMPC in getattr(ctx, "settings", {})
            else "")),
        f"Limit 1, static friction (measured here: `{limits['step']['scenario']}` on the report's plant, "
        f"static friction F_sf = {ctx.params.F_sf:g} N): over the last {LIMIT_TAIL_S:g} s of a held "
        f"step MPC3's error stays at {st['mpc3']['mean_mm']:+.2f} mm (it settles short: nothing integrates "
        f"the friction away); ours hunts between {st[OFMPC]['min_mm']:+.2f} and {st[OFMPC]['max_mm']:+.2f} mm "
        f"(mean |error| {st[OFMPC]['mean_abs_mm']:.2f} mm): the integrating estimate pushes the stuck load "
        "through, it slips past the target and sticks again (stick-slip; a friction model in the target "
        "would be the next step: `hpea_analysis.control.offset_free`'s docstring).",
        f"Limit 2, the identified paper trajectory (`scenarios/paper_identified.toml`, measured here): RMSE "
        f"{i_o['rmse_mm']:.1f} mm against MPC3's {i_3['rmse_mm']:.1f} mm "
        f"(reduction 1 - ours/MPC3 {_fmt_pct(M.relative_reduction_pct(i_o['rmse_mm'], i_3['rmse_mm']))}). Our "
        f"largest segment RMSE is in '{ws}' ({i_o['segment_rmse_mm'][ws]:.1f} mm against MPC3's "
        f"{i_3['segment_rmse_mm'].get(ws, float('nan')):.1f} mm there{need}); ours is "
        f"lower in {len(idn['segments_better'])} of {n_seg} segments ({', '.join(idn['segments_better']) or 'none'}); "
        f"{i_o['solver_failures']} solver failures, {i_o['fallbacks']} fallbacks.",
    ]
    seg_rows = []
    share_o, share_3 = M.segment_share_of_mse(own_runs(ctx)[OFMPC]), M.segment_share_of_mse(runs["mpc3"])
    for lab in runs["mpc3"].labels:
        a, b = s3["segment_rmse_mm"].get(lab, float("nan")), so["segment_rmse_mm"].get(lab, float("nan"))
        seg_rows.append([lab, round(a, 2), round(b, 2), _fmt_pct(M.relative_reduction_pct(b, a)),
                         f"{100 * share_3.get(lab, 0.0):.0f} %", f"{100 * share_o.get(lab, 0.0):.0f} %"])
    tab = Table(["Segment", "RMSE MPC3 [mm]", f"RMSE {OFMPC_LABEL} [mm]", "reduction", "share of MSE MPC3",
                 f"share of MSE {OFMPC_LABEL}"], seg_rows,
                caption=f"{OFMPC_LABEL} against MPC3 per reference segment (reduction = 1 - ours / MPC3)")
    return [Text(t) for t in text] + [tab], cmp_


# ---------------------------------------------------------------------------- table 2

def _ratio(x):
    return round(x, 3) if isinstance(x, float) and math.isfinite(x) else "n/a"


def _fmt_pct(x):
    return "n/a" if not np.isfinite(x) else f"{x:+.1f} %"


def _ranking_text(summaries) -> tuple[str, str]:
    ours = " < ".join(LABEL[n] for n in M.ranking(summaries))
    paper = " < ".join(LABEL[n] for n in M.ranking(M.PAPER_TABLE2))
    return ours, paper


def table2_section(ctx) -> Section:
    """Table 2 reproduced, the paper's claims against ours, and the closed-loop checks."""
    runs = _runs(ctx)
    summ = _summaries(ctx)
    studies = _studies(ctx)
    golden = _golden(ctx)
    sc = report_scenario(ctx)
    ref = sc.reference(ctx.params.dt_plant)

    own_summ = _own_summaries(ctx)
    so = own_summ[OFMPC]
    cols = ["Row", "Unit"]
    for n in CONTROLLER_NAMES:
        cols += [f"{LABEL[n]} paper", f"{LABEL[n]} ours"]
    cols.append(OFMPC_LABEL)
    t2_rows = [row + [so[key]] for row, (key, _, _) in zip(M.table2_rows(summ), M.TABLE2_ROWS)]
    every_summ = {**summ, **own_summ}
    changed = [LABEL[n] for n in CONTROLLER_NAMES if n in getattr(ctx, "settings", {})]
    t2 = Table(cols, t2_rows, caption="Table 2: the paper's numbers and ours side by "
               "side (ours: Python + PIQP on this machine; paper: MATLAB + YALMIP, Intel Core i5)"
               + (f"; ours with the parameter file's settings for {', '.join(changed)}, not the paper's"
                  if changed else "")
               + f"; last column: {OFMPC_LABEL}, our own controller on the same run conditions, not one of "
               "the paper's (no paper figure)")
    lim = report_limit(ctx, {**summ, **own_summ})
    lb_mm = lim["record"]["lower_bound"]["rmse_mm"]
    ach_mm = lim["record"].get("achievable", {}).get("rmse_mm", float("nan"))
    dist_names = [n for n in (*CONTROLLER_NAMES, OFMPC) if n in lim["distance"]]
    dist_tab = Table(["Row"] + [LABEL[n] for n in dist_names],
                     [["RMSE / lower bound"] + [_ratio(lim["distance"][n]["over_lower_bound"]) for n in dist_names],
                      ["RMSE / achievable"] + [_ratio(lim["distance"][n]["over_achievable"]) for n in dist_names],
                      ["end-stop steps (outside the bound's scope if > 0)"]
                      + [every_summ[n]["end_stop_steps"] for n in dist_names]],
                     caption=f"Distance to the physical limit on this run: certified lower bound {lb_mm:.2f} mm"
                     + (f", achievable {ach_mm:.2f} mm" if ach_mm == ach_mm else ", achievable not computed")
                     + " (section 'The physical limit')")
    claims = M.claims_table(summ)
    claim_rows = [[c["claim"], c["paper_pct"], round(c["paper_table2_pct"], 1), _fmt_pct(c["ours_pct"]),
                   "yes" if c["ordering_holds"] else "NO", "yes" if c["within_10_points"] else "no"]
                  for c in claims]
    n_order = sum(c["ordering_holds"] for c in claims)
    ours_rank, paper_rank = _ranking_text(summ)

    bk = ctx.get("closed_loop_backends", lambda: CL.backend_comparison(ctx.params, sc, summ,
                                                                       settings=ctx.settings))
    bk_names = [n for n in bk if n in CONTROLLER_NAMES]
    bk_rows = [[key, unit] + [v for n in bk_names for v in (
                   summ[n][key], bk[n]["summary"][key],
                   f"{bk[n]['abs_diff'][key]:.2g}" if key in bk[n]["abs_diff"] else "by design")]
               for key, unit in (("rmse_mm", "mm"), ("mean_abs_fp_N", "N"), ("mean_abs_fe_N", "N"),
                                 ("calc_avg_ms", "ms"), ("solver_failures", "1"), ("fallbacks", "1"))]
    bk_tab = Table(["Row", "Unit"] + [f"{LABEL[n]} {h}" for n in bk_names for h in ("PIQP", "DAQP", "|diff|")],
                   bk_rows, caption="Table 2 on both QP backends (MPC2, MPC3; same guard and certificate, "
                   f"V25): the largest difference of a figure is {bk['largest_abs_diff']:.2g} (mm or N); "
                   "calculation times differ by design")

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
    every = {**summ, **own_summ}
    for n in (*CONTROLLER_NAMES, OFMPC):
        s = every[n]
        rob_rows.append([LABEL[n], s["n_ctrl_samples"], s["solver_failures"], s["fallbacks"],
                         s["bound_violations"], s["rate_violations"], s["nonfinite_commands"],
                         s["applied_out_of_bounds"], s["status_counts"],
                         round(100 * s["saturation"]["valve_at_1"], 1), s["saturation"]["F_e_saturation_events"],
                         round(s["smoothness"]["F_e_tv_N_per_sec"], 1)])
    rob = Table(["Controller", "samples", "solver failures", "fallbacks", "bound violations",
                 "rate violations (V8)", "unusable commands", "applied out of bounds",
                 "statuses", "time with a valve at 1 [%]",
                 "F_e saturation events", "F_e variation [N/s]"], rob_rows,
                caption="Robustness and saturation: every count of the closed loop (never hidden), "
                f"the paper's four and {OFMPC_LABEL}")

    tim_rows = []
    every_run = {**runs, **own_runs(ctx)}
    for n in (*CONTROLLER_NAMES, OFMPC):
        s, tc = every[n], M.timing_counts(every_run[n])
        tim_rows.append([LABEL[n], s["Ts_ms"], s["n_ctrl_samples"], round(s["calc_avg_ms"], 4),
                         round(s["calc_median_ms"], 4), round(s["calc_p99_ms"], 4), round(s["calc_p999_ms"], 4),
                         round(s["calc_max_ms"], 4), round(s["calc_first_ms"], 4), tc["budget_overruns"]])
    timing_tab = Table(["Controller", "T_s [ms]", "samples", "mean [ms]", "median [ms]", "p99 [ms]",
                        "p99.9 [ms]", "max [ms]", "first call [ms]", "samples above T_s"], tim_rows,
                       caption="Calculation time per sample (wall clock, after the warm-up): the maxima "
                       "include the operating system's stalls on this shared machine; last row: "
                       f"{OFMPC_LABEL}, run after the paper's four")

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
    amp_keys = [k for k in studies.results if k[0] == "amp"]
    big_f = max((k[1] for k in amp_keys), default=None)
    if big_f is not None and big_f > 1.0:
        big = [studies.results[("amp", big_f, n)][0]["rmse_mm"] for n in CONTROLLER_NAMES]
        big_txt = (f"; at {big_f:g} times our amplitude our RMSEs span {min(big):.1f}-{max(big):.1f} mm "
                   "(sensitivity section), so a larger or faster trajectory is the likeliest reason")
    else:
        big_txt = ""
    first_lab = seg_labels[0]
    rest_err = ", ".join(f"{LABEL[n]} {summ[n]['segment_rmse_mm'].get(first_lab, float('nan')):.1f} mm"
                         for n in CONTROLLER_NAMES)
    if sc == identified_scenario():
        origin = ("The trajectory is the paper's as identified from its linear Table 2 column (section 'Table 2 "
                  "on the identified trajectory'; only the reference was fitted, to the linear controller's three "
                  "figures, among the trajectories on which the paper's MPC figures are physically possible)")
    else:
        origin = ("The trajectory is this report's own choice (`--scenario`, or a quick report's halved "
                  "durations); the paper gives no amplitudes or durations")
    why = [
        f"{origin}. With it ({sc.description}) our RMSEs are {rmse_list}; the paper's are 23.9-53.0 mm{big_txt}. "
        "The amplitude family in the sensitivity section shows how the ranking moves with the amplitude, and "
        "the mild `paper.toml` trajectory is a sensitivity case of its own; the plant and the gains are "
        "Table 1's, not tuned towards the paper's numbers.",
        "Largest share of each controller's squared error: " + "; ".join(
            f"{LABEL[n]}: {lab} ({100 * share:.0f} %)" for n, (lab, share) in worst_seg.items()) + ".",
        f"Ranking by RMSE, ours: {ours_rank}; the paper's: {paper_rank}.",
        "Calculation times are wall-clock times of Python + PIQP (dense interior point) on this "
        "machine, against MATLAB + YALMIP in the paper: only their order of magnitude and their "
        "ranking are comparable. Every kernel is compiled and warmed on throw-away objects before "
        "the timed runs (hpea_analysis.control.warmup), so no compilation lands in a run's first "
        "call (first call / largest of the rest, ms): "
        + "; ".join(f"{LABEL[n]} {summ[n]['calc_first_ms']:.2g} / {summ[n]['calc_max_warm_ms']:.2g}"
                    for n in CONTROLLER_NAMES) + ". The timing table below gives p99.9, the maximum "
        "and the count of samples above T_s; wall-clock maxima on a shared machine include the "
        "operating system's stalls (another process, an interrupt, a page fault), so a single "
        "sample above T_s says more about the machine than about the controller; `make bench` "
        "times 11,000 warm samples per controller under a real-time policy. Warm-up calls "
        "(throw-away, statuses counted): " + "; ".join(
            f"{LABEL[n]} {w.samples} ({', '.join(f'{k} {v}' for k, v in sorted(w.statuses.items()))})"
            for n, w in ctx.cache.get("warm_ups", {}).items()) + ".",
        "The MPCs use the previewed reference x_d(k+1..k+N_p) (the trajectory is pre-planned; the "
        "paper does not say whether its MPCs did), so they move before a step: RMSE in the "
        f"'{first_lab}' segment before the first step: {rest_err}.",
    ]

    # Section 4's qualitative statements, each decided on our runs (analysis.closed_loop)
    def _vals(d, unit, digits=1):
        return ", ".join(f"{LABEL[n]} {d[n]:.{digits}f}{unit}" for n in CONTROLLER_NAMES)

    qual = [[st4["statement"],
             _vals(st4["values"], st4["unit"], st4["digits"]) if st4["values"] is not None else "no 4 Hz segment",
             "n/a" if st4["holds"] is None else ("yes" if st4["holds"] else "NO")]
            for st4 in CL.section4_statements(summ, seg_labels)]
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

    own_blocks, own_cmp = _own_blocks(ctx, runs, summ, own_summ, sc)
    blocks = [
        Text(f"Closed-loop simulation of the four controllers on the nonlinear plant (RK4, stick-slip, "
             f"end stops), Table 1 parameters, reference `{sc.name}`: {sc.description}; "
             f"{ref.duration:g} s. Figures 4-8 are in the next section; Table 2's last column and Figure 9 "
             f"are {OFMPC_LABEL}, our own controller (below the paper's comparisons)."),
        t2,
        dist_tab,
        Text(f"Ranking by RMSE, ours: **{ours_rank}**; the paper's: {paper_rank}."),
        Table(["Claim (Section 4, abstract)", "paper [%]", "paper's Table 2 implies [%]", "ours",
               "ordering holds", "within 10 points"], claim_rows,
              caption="The paper's relative claims against our runs (reduction = 1 - subject/other)"),
        Text(verdict),
        qual_tab,
        seg_tab,
        bk_tab,
        Bullets(why),
        *own_blocks,
        rob,
        timing_tab,
        dem_tab,
        Text("Choices where the paper is silent:"),
        Bullets(choices),
    ]
    table2_json = {}
    for n in CONTROLLER_NAMES:
        # the wall-clock counts too (timing fields, excluded from the V24 comparison)
        table2_json[n] = {**summ[n], **M.timing_counts(runs[n])}
    # ours under its own key, marked as not the paper's
    table2_json[OFMPC] = {**so, **M.timing_counts(own_runs(ctx)[OFMPC]), "label": OFMPC_LABEL,
                          "paper_controller": False}
    comparison = {"backends": {k: ({"abs_diff": v["abs_diff"], "daqp_summary": {m: v["summary"][m] for m in
                                   (*CL.BACKEND_METRICS, "calc_avg_ms")}} if isinstance(v, dict) else v)
                               for k, v in bk.items()},
                  "paper": M.PAPER_TABLE2, "paper_source": M.PAPER_SOURCE, "claims": claims,
                  "ranking_ours": M.ranking(summ), "ranking_paper": M.ranking(M.PAPER_TABLE2),
                  "scenario": {"name": sc.name, "description": sc.description, "duration_s": ref.duration},
                  "reference_demand": dem, "ours": own_cmp}
    results = {n: {k: summ[n][k] for k in ("rmse_mm", "mean_abs_fp_N", "mean_abs_fe_N", "calc_avg_ms",
                                            "calc_max_ms", "solver_failures", "fallbacks",
                                            "bound_violations")} for n in CONTROLLER_NAMES}
    results[OFMPC] = {**{k: so[k] for k in ("rmse_mm", "mean_abs_fp_N", "mean_abs_fe_N", "calc_avg_ms",
                                             "calc_max_ms", "solver_failures", "fallbacks", "bound_violations")},
                      **{k: own_cmp[k] for k in ("reduction_vs_mpc3_pct", "goal_judged", "goal_met")}}
    results["claims_ordering_holds"] = n_order
    results["ranking"] = M.ranking(summ)
    results["scenario"] = sc.name
    results["distance_to_limit"] = {"lower_bound_mm": lb_mm, "achievable_mm": ach_mm,
                                    **{n: lim["distance"][n] for n in dist_names}}
    timings = {n: {"calc_avg_ms": summ[n]["calc_avg_ms"], "calc_max_ms": summ[n]["calc_max_ms"],
                   "calc_first_ms": summ[n]["calc_first_ms"],
                   "calc_max_warm_ms": summ[n]["calc_max_warm_ms"], "calc_median_ms": summ[n]["calc_median_ms"],
                   "calc_p99_ms": summ[n]["calc_p99_ms"], "calc_p999_ms": summ[n]["calc_p999_ms"],
                   "pi_calc_avg_ms": summ[n]["pi_calc_avg_ms"],
                   "warm_up": ctx.cache["warm_ups"][n].to_json() if n in ctx.cache.get("warm_ups", {}) else None,
                   **M.timing_counts(runs[n])} for n in CONTROLLER_NAMES}
    timings[OFMPC] = {k: so[k] for k in ("calc_avg_ms", "calc_max_ms", "calc_first_ms", "calc_max_warm_ms",
                                         "calc_median_ms", "calc_p99_ms", "calc_p999_ms", "pi_calc_avg_ms")}
    w = ctx.cache.get("own_warm_ups", {}).get(OFMPC)
    timings[OFMPC].update(warm_up=w.to_json() if w is not None else None, **M.timing_counts(own_runs(ctx)[OFMPC]))
    checks = CL.closed_loop_checks(runs, studies, golden)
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


def _errors_figure(runs, title: str = "Figure 8: position tracking errors of the four controllers"):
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
    ax.set_title(title, fontsize=11)
    return fig


def _ours_figure(mpc3, ours, number: int):
    """Our controller against MPC3 on one run: (a) position, (b) tracking error, (c) electric
    force; MPC3 in its colour of Figures 4-8, ours black dashed (:mod:`hpea_analysis.report.labels`).

    A :class:`matplotlib.figure.Figure` made without pyplot: pyplot does not keep it open (a report
    already holds 20 pyplot figures until it is written, matplotlib's warning limit)."""
    from matplotlib.figure import Figure as MplFigure

    fig = MplFigure(figsize=(10, 8), layout="constrained")
    ax = fig.subplots(3, 1, sharex=True)
    ax[0].plot(mpc3.t, mpc3.x_d * 1e3, color="0.55", lw=1.0, label="reference $x_{p,d}$")
    for r in (mpc3, ours):
        n = r.controller
        style = dict(color=COLOR[n], ls=LINESTYLE[n], lw=1.1)
        ax[0].plot(r.t, r.x_p * 1e3, label=f"{LABEL[n]} $x_p$", **style)
        ax[1].plot(r.t, (r.x_d - r.x_p) * 1e3, label=f"{LABEL[n]} (RMSE {M.rmse_mm(r):.2f} mm)", **style)
        ax[2].plot(r.t, r.F_e, label=f"{LABEL[n]} (mean |F_e| {M.mean_abs_fe_N(r):.2f} N)", **style)
    for s_ in (1, -1):
        ax[2].axhline(s_ * mpc3.params.F_e_max, color="0.6", ls=":", lw=0.8)
    ymax = ax[1].get_ylim()[1]
    for lab, i0, _ in _segments(mpc3):
        for a in ax:
            a.axvline(i0 * mpc3.dt_plant, color="0.85", lw=0.7, zorder=0)
        ax[1].text(i0 * mpc3.dt_plant + 0.03, ymax * 0.92, lab, fontsize=7, color="0.4", va="top")
    ax[0].set_ylabel("position [mm]")
    ax[0].set_title("(a) position tracking", loc="left", fontsize=10)
    ax[1].set_ylabel("$x_{p,d} - x_p$ [mm]")
    ax[1].set_title("(b) tracking error", loc="left", fontsize=10)
    ax[2].set_ylabel("$F_e$ [N]")
    ax[2].set_title(f"(c) electric force (dotted: $\\pm F_{{e,max}}$ = {mpc3.params.F_e_max:g} N)", loc="left",
                    fontsize=10)
    ax[2].set_xlabel("time [s]")
    for a, loc in zip(ax, ("upper right", "lower right", "upper right")):
        a.grid(True, alpha=0.3)
        a.legend(loc=loc, fontsize=8, ncol=3)
    fig.suptitle(f"Figure {number} (not in the paper): {LABEL[ours.controller]} against MPC3", fontsize=12)
    return fig


def _ours_look(mpc3, ours) -> str:
    """Figure 9's pointer: the segments where ours is furthest below and above MPC3 (RMSE)."""
    a, b = M.segment_rmse_mm(mpc3), M.segment_rmse_mm(ours)
    diff = {lab: b[lab] - a[lab] for lab in a if lab in b}
    lo, hi = min(diff, key=diff.get), max(diff, key=diff.get)
    out = (f"Look at (b) in '{lo}', where ours (black dashed) is furthest below MPC3 ({b[lo]:.1f} against "
           f"{a[lo]:.1f} mm RMSE)")
    if diff[hi] > 0:
        out += f", and in '{hi}', where it is furthest above ({b[hi]:.1f} against {a[hi]:.1f} mm)"
    return out + "; (c) shows what each spends in electric force."


def _worst_segment(r) -> tuple[str, float]:
    """The reference segment with the largest share of run ``r``'s squared error, and the share."""
    return max(M.segment_share_of_mse(r).items(), key=lambda kv: kv[1])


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
        worst, share = _worst_segment(runs[n])
        blocks.append(Figure(names[n], _controller_figure(runs[n], i),
                             f"Figure {i}. Position tracking and force allocation using {LABEL[n]}: "
                             "(a) position tracking, (b) actuator forces, (c) command to the valves "
                             "controlling chamber A, (d) command to the valves controlling chamber B. Look at "
                             f"'{worst}' ({100 * share:.0f} % of this run's squared error) in (a), and in (b) at "
                             "how F_e (cyan) meets its dotted limits while F_p (purple) lags its demand."))
    worst = {n: _worst_segment(runs[n])[0] for n in CONTROLLER_NAMES}
    common = max(set(worst.values()), key=lambda lab: sum(v == lab for v in worst.values()))
    blocks.append(Figure("fig8_errors", _errors_figure(runs),
                         "Figure 8. Comparison of the position tracking errors with the four control laws: look "
                         f"at '{common}', the segment with the largest share of the squared error for "
                         f"{sum(v == common for v in worst.values())} of the 4 controllers, and at the order of the "
                         "four curves there."))
    # ours on a figure of its own: Figures 4-8 stay the paper's; MPC3 is the controller it extends
    ours = own_runs(ctx)[OFMPC]
    blocks.append(Text(f"Figure 9 is not one of the paper's: {OFMPC_LABEL}, our own controller (Table 2's last "
                       "column), against MPC3, whose model, weights and horizon it keeps, on the same run; "
                       "ours black dashed."))
    blocks.append(Figure("fig9_ofmpc_vs_mpc3", _ours_figure(runs["mpc3"], ours, 9),
                         f"Figure 9 (ours, not in the paper). {OFMPC_LABEL} against MPC3: (a) position tracking, "
                         "(b) tracking error, (c) electric force F_e. " + _ours_look(runs["mpc3"], ours)))
    return Section("figures", "Figures 4-8: closed-loop responses (and Figure 9: ours against MPC3)", blocks,
                   results={"figures": [*names.values(), "fig8_errors", "fig9_ofmpc_vs_mpc3"]})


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
    fam = CL.amplitude_family(summ, st)
    base_A = st.base_amplitude_m
    table, rankings, claims_by_amp = fam.summaries, fam.rankings, fam.claims
    amps_mm = fam.amplitudes_mm
    rows, fam_json = [], {}
    for a in amps_mm:
        s = table[a]
        rank = list(rankings[a])
        cl = claims_by_amp[a]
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
    distinct = sorted(set(rankings.values()), key=lambda r: min(a for a in amps_mm if rankings[a] == r))
    rank_text = "; ".join(
        f"{' < '.join(LABEL[n] for n in rk)} at A = {', '.join(f'{a:g}' for a in amps_mm if rankings[a] == rk)} mm"
        for rk in distinct)
    best_counts = fam.best_counts
    # ---- Ts_pi
    tsp = CL.ts_pi_study(summ, st, ctx.params)
    ts_json = tsp.records
    ts_rows = [[LABEL[n], ts * 1e3, round(s["rmse_mm"], 2), round(s["mean_abs_fp_N"], 2),
                round(s["force_tracking_rms_N"], 2), round(s["smoothness"]["valves_tv_per_sec"], 2),
                round(100 * s["saturation"]["valve_at_1"], 1), s["solver_failures"] + s["fallbacks"]]
               for n in st.pi_ctrls for ts, s in tsp.summaries[n]]
    ts_tab = Table(["Controller", "Ts_pi [ms]", "RMSE [mm]", "mean |F_p| [N]", "RMS(F_p,d - F_p) [N]",
                    "valve command variation [1/s]", "time with a valve at 1 [%]",
                    "solver failures + fallbacks"], ts_rows,
                   caption="Inner PI period: the paper does not state it for MPC2/MPC3 (the linear "
                   "controller's outer loop runs at 1 ms)")
    ts_text = []
    for n in st.pi_ctrls:
        d = ts_json[n]
        base = d[tsp.base_key]
        parts = []
        for k, v in sorted(d.items(), key=lambda kv: float(kv[0])):
            if float(k) == ctx.params.Ts_pi * 1e3:
                continue
            parts.append(f"{k} ms: RMSE {_fmt_pct(CL.rel_change_pct(v['rmse_mm'], base['rmse_mm']))}, "
                         f"force-tracking RMS "
                         f"{_fmt_pct(CL.rel_change_pct(v['force_tracking_rms_N'], base['force_tracking_rms_N']))}")
        ts_text.append(f"{LABEL[n]} against {ctx.params.Ts_pi * 1e3:g} ms: " + "; ".join(parts) + ".")
    ts_conclusion = (
        f"Over Ts_pi = {min(st.ts_pi) * 1e3:g}-{max(st.ts_pi) * 1e3:g} ms the RMSE of every controller "
        f"changes by at most {tsp.rmse_change_max_pct:.1f} % from its value at {ctx.params.Ts_pi * 1e3:g} ms, so "
        "the choice does not drive the comparison. We keep 1 ms: it is the linear controller's outer "
        "rate (Table 2), so all three two-loop controllers share one inner loop, and it is shorter "
        "than the spool time constant tau_v, so the PI hold adds less delay than the valve itself.")
    # ---- velocity estimate
    v_rows = []
    for n, (s0, s1) in CL.velocity_study(summ, st).items():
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
             + (f"; factors {st.skipped} skipped because the reference would leave the stroke" if st.skipped else "")
             + f". Rankings by RMSE: {rank_text}. Best controller: "
             + ", ".join(f"{LABEL[n]} at {c} of {len(amps_mm)} amplitudes" for n, c in best_counts.items() if c) + "."),
        fam_tab,
        Figure("sensitivity_amplitude", _amp_figure(amps_mm, table, claims_by_amp),
               "RMSE of the four controllers against the amplitude (left), and MPC3's RMSE reduction against "
               "the others with the paper's claimed reductions dotted (right): look at whether the lines on "
               "the left cross (the ranking changes with the amplitude) and how far each solid line on the "
               "right stays below its dotted claim."),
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
                                                    "skipped_factors": st.skipped,
                                                    "velocity": {r[0]: r[1:] for r in v_rows}}},
                   results=results)


# ---------------------------------------------------------------------------- the paper.toml case

def paper_sensitivity_section(ctx) -> Section:
    """Table 2, the ranking and the relative claims on the mild ``paper.toml`` trajectory
    (:func:`~hpea_analysis.report.runs.sensitivity_runs`), a named sensitivity case apart from
    the report's story (Table 2 on the identified trajectory); our controller's goal, stated for
    this scenario, is judged here at full length."""
    sc = sensitivity_scenario(ctx)
    runs = sensitivity_runs(ctx)
    summ = {n: M.summary(runs[n]) for n in CONTROLLER_NAMES}
    so = M.summary(runs[OFMPC])
    cols = ["Row", "Unit"] + [f"{LABEL[n]} {h}" for n in CONTROLLER_NAMES for h in ("paper", "ours")] + [OFMPC_LABEL]
    t2_rows = [row + [so[key]] for row, (key, _, _) in zip(M.table2_rows(summ), M.TABLE2_ROWS)]
    claims = M.claims_table(summ)
    n_order = sum(c["ordering_holds"] for c in claims)
    ours_rank, paper_rank = _ranking_text(summ)
    judged = (not ctx.quick) and sc == paper_scenario()
    cmp_ = ours_vs_mpc3(so, summ["mpc3"], judged)
    main = report_scenario(ctx)
    goal = ("**met**" if cmp_["goal_met"] else "**not met**") if judged else (
        "not judged in a quick report (durations halved; V32 judges it at full length)")
    blocks = [
        Text(f"The mild trajectory `{sc.name}` (`scenarios/paper.toml`: {sc.description}) was this report's "
             "scenario before the paper's trajectory was identified: its amplitudes are our choice, not the "
             "paper's, and on it no controller comes near the paper's RMSEs. It is kept as a sensitivity "
             f"case: how the comparison reads on a gentler trajectory than `{main.name}` (Table 2). "
             "Nothing on the first screen is judged on it."),
        Table(cols, t2_rows, caption=f"Table 2 on `{sc.name}`: the paper's numbers and ours side by side; "
              f"last column {OFMPC_LABEL}, our own controller (no paper figure)"),
        Text(f"Ranking by RMSE on `{sc.name}`, ours: **{ours_rank}**; the paper's: {paper_rank}. The paper's "
             f"orderings hold for {n_order} of its {len(claims)} relative claims here."),
        Table(["Claim (Section 4, abstract)", "paper [%]", "ours", "ordering holds"],
              [[c["claim"], c["paper_pct"], _fmt_pct(c["ours_pct"]), "yes" if c["ordering_holds"] else "NO"]
               for c in claims],
              caption=f"The paper's relative claims on `{sc.name}` (reduction = 1 - subject/other)"),
        Text(f"{OFMPC_LABEL} on `{sc.name}`, the scenario its goal (at least {OFMPC_GOAL_REDUCTION_PCT:g} % below "
             f"MPC3, median <= {OFMPC_MEDIAN_MS_MAX:g} ms per sample, no solver failure or fallback) is stated "
             f"for: RMSE {so['rmse_mm']:.2f} mm against MPC3's {summ['mpc3']['rmse_mm']:.2f} mm, a reduction of "
             f"{_fmt_pct(cmp_['reduction_vs_mpc3_pct'])}; the goal is {goal}."),
        Figure("sensitivity_paper_errors",
               _errors_figure(runs, f"Tracking errors of the four controllers on {sc.name} (sensitivity case)"),
               f"Tracking errors on the mild `{sc.name}` trajectory: look at the scale of the errors beside "
               f"Figure 8's, and at '{_worst_segment(runs['mpc3'])[0]}', where MPC3's error is largest."),
    ]
    results = {n: {k: summ[n][k] for k in ("rmse_mm", "mean_abs_fp_N", "mean_abs_fe_N", "solver_failures",
                                            "fallbacks", "bound_violations")} for n in CONTROLLER_NAMES}
    results[OFMPC] = {**{k: so[k] for k in ("rmse_mm", "solver_failures", "fallbacks", "bound_violations")},
                      **{k: cmp_[k] for k in ("reduction_vs_mpc3_pct", "goal_judged", "goal_met")}}
    results.update({"scenario": sc.name, "ranking": M.ranking(summ), "claims_ordering_holds": n_order,
                    "claims": [{k: c[k] for k in ("claim", "paper_pct", "ours_pct", "ordering_holds")}
                               for c in claims]})
    timings = {n: {k: s_[k] for k in ("calc_avg_ms", "calc_max_ms", "calc_median_ms")}
               for n, s_ in {**summ, OFMPC: so}.items()}
    return Section("sensitivity_paper", "Sensitivity: the mild paper.toml trajectory", blocks,
                   results=results, timings=timings)
