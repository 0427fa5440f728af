"""Report section "Do the paper's conclusions hold?": the studies' answers.

First the consolidated table of :func:`hpea_analysis.study.conclusions.conclusions`: a row per
conclusion of the paper (its ranking, MPC3 best, the abstract's claims, reduced energy
consumption), a column per setting: the paper scenario (the report's Table 2 runs, when Table 2
is part of the report: the same runs, made once), the trajectory family and its saturation region (the
study ``trajectory_family``), uncertainty (``monte_carlo``, else ``small``) and equal tuning (a
tuning folder's ``tuning.json``); then P(MPC3 beats X) with its intervals and the sensitivity
bars as figures.

Then, for every study folder found (``studies/<name>/`` holding ``summary.json`` and
``study.sqlite``, written by ``hpea study``), its summary remade from the store by
:func:`hpea_analysis.study.summary.summarize_rows` (the function that wrote ``summary.json``,
so an older summary file does not lag the code): per controller the RMSE and force
distributions, how often each ranks first, how often the paper's ranking and each claim hold
(Wilson 95 % intervals), the saturation region beside Table 2, the factors that move each RMSE
and MPC3's margins, and the RMSE distributions as a figure. It decides nothing: the verdicts are
the study layer's.

A study that runs our own controller (:data:`~hpea_analysis.control.registry.OWN_CONTROLLERS`:
the offset-free MPC, e.g. ``monte_carlo_ofmpc``: MPC3 and ``ofmpc`` on the cases of
``monte_carlo``) is kept out of the paper's consolidated table and of its per-study claims; it
gets its own block "ours vs MPC3 under uncertainty" (:func:`ours_vs_mpc3`): the RMSE of each
over the complete cases, the per-case ratio, P(ours beats MPC3) with its Wilson interval and
our goal for it (the median RMSE at least 30 % below MPC3's).
"""

from __future__ import annotations

import json
import math

from hpea_analysis.control.registry import OWN_CONTROLLERS
from hpea_analysis.report.blocks import Bullets, Figure, Section, Table, Text
from hpea_analysis.report.folders import load_summary, study_folders, study_stale, tuning_folders, tuning_stale
from hpea_analysis.report.labels import COLOR, LABEL, OFMPC, OFMPC_LABEL
from hpea_analysis.report.runs import closed_loop_runs, closed_loop_summaries, report_scenario
from hpea_analysis.study.cases import complete_cases
from hpea_analysis.study.conclusions import cell_text, conclusions, paper_case, tuning_cases
from hpea_analysis.study.judge import distribution, wilson_interval
from hpea_analysis.verification.measurers import OFMPC_GOAL_REDUCTION_PCT

__all__ = ["study_section", "ours_vs_mpc3", "is_own_study",
           "FAMILY_STUDY", "MATCHING_SET_STUDY", "UNCERTAINTY_STUDIES", "TUNING_PREFERENCE", "OWN_UNCERTAINTY_STUDY"]

#: The study of the "trajectory family" column.
FAMILY_STUDY = "trajectory_family"
#: The study of the identified trajectory's matching set (``studies/matching_set.toml``).
MATCHING_SET_STUDY = "matching_set"
#: The study of the "under uncertainty" column: the first of these found.
UNCERTAINTY_STUDIES = ("monte_carlo", "small")
#: The tuning of the "after equal tuning" column: the first of these found, else any.
TUNING_PREFERENCE = ("tune_full", "tune_equal", "tune_small")
PAPER_CONTROLLERS = ("mpc1", "mpc2", "mpc3", "linear")
#: The study of our controller against MPC3 on the Monte Carlo's cases (studies/monte_carlo_ofmpc.toml).
OWN_UNCERTAINTY_STUDY = "monte_carlo_ofmpc"


def is_own_study(s: dict) -> bool:
    """A study (or a tuning summary) that runs one of our own controllers (kept apart from the
    paper's conclusions)."""
    return any(c in OWN_CONTROLLERS for c in s["controllers"])


def ours_vs_mpc3(rows: list[dict], ours: str = OFMPC, base: str = "mpc3") -> dict:
    """Our controller ``ours`` against ``base`` over a study's stored ``rows``, on the complete
    cases (both finished without an error; the others are counted, not used).

    Returns
    -------
    dict
        ``cases`` (complete), ``left_out`` (cases planned but not complete), ``rmse_mm`` (per
        controller: :func:`~hpea_analysis.study.judge.distribution` over the complete cases),
        ``ratio`` (distribution of the per-case RMSE ratio ours / base), ``beats`` (ours' RMSE
        below base's: ``count``, ``cases``, ``fraction``, ``ci95`` the Wilson 95 % interval),
        ``median_reduction_pct`` (100 (1 - median ours / median base)), ``goal_pct`` and
        ``goal_met`` (the reduction at least :data:`OFMPC_GOAL_REDUCTION_PCT` %; None without a
        complete case).
    """
    complete = complete_cases(rows, [ours, base])
    pairs = [(cs[ours]["row"]["rmse_mm"], cs[base]["row"]["rmse_mm"]) for cs in complete.values()]
    pairs = [(a, b) for a, b in pairs if isinstance(a, (int, float)) and isinstance(b, (int, float))
             and math.isfinite(a) and math.isfinite(b) and b > 0]
    n = len(pairs)
    k = sum(1 for a, b in pairs if a < b)
    rm = {ours: distribution(a for a, _ in pairs), base: distribution(b for _, b in pairs)}
    red = (100.0 * (1.0 - rm[ours]["median"] / rm[base]["median"])) if n else float("nan")
    return {"controller": ours, "base": base, "cases": n,
            "left_out": len({r["case"] for r in rows}) - n,
            "rmse_mm": rm, "ratio": distribution(a / b for a, b in pairs),
            "beats": {"count": k, "cases": n, "fraction": k / n if n else float("nan"),
                      "ci95": list(wilson_interval(k, n))},
            "median_reduction_pct": red, "goal_pct": OFMPC_GOAL_REDUCTION_PCT,
            "goal_met": None if not n else bool(red >= OFMPC_GOAL_REDUCTION_PCT)}


def _range(d) -> str:
    return f"{d['median']:.3g} [{d['p5']:.3g}, {d['p95']:.3g}]" if d["n"] else "-"


def _pct(f) -> str:
    return "-" if not isinstance(f, float) or f != f else f"{100 * f:.0f} %"


def _g(v) -> str:
    return f"{v:.3g}" if isinstance(v, (int, float)) and math.isfinite(v) else "-"


def _ok_rmse(rows, c):
    return [r["row"]["rmse_mm"] for r in rows if r["controller"] == c and r["row"].get("completed")
            and not r["row"].get("error")]


def _figure(**kw):
    """A :class:`matplotlib.figure.Figure` made without pyplot, which therefore does not keep it
    open: a report holds every figure until it is written, and matplotlib warns beyond 20 open
    pyplot figures (the writer closes it as any other)."""
    from matplotlib.figure import Figure as MplFigure

    return MplFigure(**kw)


def _rmse_figure(rows, s: dict):
    data = [_ok_rmse(rows, c) for c in s["controllers"]]
    fig = _figure(figsize=(6.0, 3.2))
    ax = fig.subplots()
    ax.boxplot(data, whis=(5, 95), showfliers=True)
    ax.set_xticks(range(1, len(s["controllers"]) + 1), s["controllers"])
    ax.set_ylabel("position RMSE [mm]")
    ax.set_title(f"study {s['study']}: RMSE per run (whiskers 5-95 %)")
    fig.tight_layout()
    return fig


def _beats_figure(table: dict):
    """P(MPC3's RMSE < X's) per column that has cases, with the Wilson 95 % intervals."""
    cols = [c for c in table["columns"] if c["key"] in table["judged"]
            and table["judged"][c["key"]]["mpc3_beats"]]
    others = [o for o in PAPER_CONTROLLERS if o != "mpc3"]
    fig = _figure(figsize=(7.5, 3.4))
    ax = fig.subplots()
    width = 0.8 / max(len(cols), 1)
    for k, col in enumerate(cols):
        b = table["judged"][col["key"]]["mpc3_beats"]
        xs, ys, lo, hi = [], [], [], []
        for i, o in enumerate(others):
            if o not in b or not b[o]["cases"]:
                continue
            f, (a, z) = b[o]["fraction"], b[o]["ci95"]
            xs.append(i - 0.4 + width * (k + 0.5))
            ys.append(100 * f)
            lo.append(100 * (f - a))
            hi.append(100 * (z - f))
        ax.errorbar(xs, ys, yerr=[lo, hi], fmt="o", capsize=3,
                    label=f"{col['title']} (n = {table['judged'][col['key']]['cases']})")
    ax.axhline(50, color="0.6", lw=0.8, ls=":")
    ax.set_xticks(range(len(others)), [f"MPC3 beats {LABEL[o]}" for o in others])
    ax.set_ylim(-5, 105)
    ax.set_ylabel("cases with lower RMSE [%]")
    ax.set_title("P(MPC3's RMSE < the other's), Wilson 95 % intervals", fontsize=10)
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return fig


def _sensitivity_figure(s: dict):
    """S1 with SALib's 95 % interval per factor, one panel per output (margins first)."""
    outs = [o for o in s["sensitivity"]["outputs"] if o["indices"]]
    outs = sorted(outs, key=lambda o: o["kind"] != "margin")
    ncol = min(3, len(outs))
    nrow = math.ceil(len(outs) / ncol)
    fig = _figure(figsize=(4.0 * ncol, 0.35 * len(s["sensitivity"]["factors"]) * nrow + 1.6))
    axes = fig.subplots(nrow, ncol, squeeze=False, sharex=True)
    for ax, o in zip(axes.flat, outs):
        idx = o["indices"][::-1]
        y = range(len(idx))
        val = [d["S1"] for d in idx]
        ax.barh(list(y), val, xerr=[d["S1_conf"] for d in idx], capsize=2,
                color=COLOR.get(o["other"] if o["kind"] == "margin" else o["controller"], "0.5"), alpha=0.8)
        ax.set_yticks(list(y), [d["factor"] for d in idx], fontsize=7)
        ax.axvline(0, color="k", lw=0.6)
        ax.set_title(o["label"], fontsize=8)
        ax.grid(True, axis="x", alpha=0.3)
    for ax in list(axes.flat)[len(outs):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("first-order index S1 (RBD-FAST)")
    fig.suptitle(f"study {s['study']}: what moves each RMSE and MPC3's margins (bars: S1, "
                 "whiskers: SALib 95 % interval)", fontsize=9)
    fig.tight_layout()
    return fig


def _inputs(ctx, studies: dict, tunings: dict) -> dict:
    inputs: dict = {}
    if ctx.builds("table2"):
        case = paper_case(closed_loop_summaries(ctx), closed_loop_runs(ctx))
        inputs["paper"] = {"cases": [case], "source": f"the report's Table 2 runs on scenario "
                                                      f"`{report_scenario(ctx).name}` (section Table 2)"}
    else:
        inputs["paper"] = {"missing": "the Table 2 runs are not part of this report"}
    ms = studies.get(MATCHING_SET_STUDY)
    if ms:
        inputs["identified"] = {"judged": ms["judged"],
                                "source": f"study {MATCHING_SET_STUDY}: {ms['complete_cases']} complete cases, "
                                          f"one per matching trajectory{study_stale(ms)}"}
    else:
        inputs["identified"] = {"missing": f"no study {MATCHING_SET_STUDY} found (make study)"}
    fam = studies.get(FAMILY_STUDY)
    if fam:
        inputs["family"] = {"judged": fam["judged"],
                            "source": f"study {FAMILY_STUDY}: {fam['complete_cases']} complete cases{study_stale(fam)}"}
        reg = fam["saturation_region"]
        if reg["cases"]:
            inputs["region"] = {"judged": reg["judged"],
                                "source": f"study {FAMILY_STUDY}: {reg['cases']} of {reg['cases_total']} "
                                          f"cases where every controller has >= {reg['min_events']} valve "
                                          f"and F_e saturation events{study_stale(fam)}"}
        else:
            inputs["region"] = {"verdict": "no case",
                                "missing": f"no case of {reg['cases_total']} where every controller has "
                                           f">= {reg['min_events']} valve and F_e saturation events"}
    else:
        inputs["family"] = inputs["region"] = {"missing": f"no study {FAMILY_STUDY} found (make study)"}
    unc = next((studies[n] for n in UNCERTAINTY_STUDIES if n in studies), None)
    if unc:
        inputs["uncertainty"] = {"judged": unc["judged"],
                                 "source": f"study {unc['study']}: {unc['complete_cases']} complete cases{study_stale(unc)}"}
    else:
        inputs["uncertainty"] = {"missing": "no study monte_carlo or small found (make study)"}
    name = next((n for n in TUNING_PREFERENCE if n in tunings), next(iter(sorted(tunings)), None))
    if name is None:
        inputs["tuning"] = {"missing": "no tuning found (make tune)"}
    else:
        cases = tuning_cases(tunings[name])
        if cases:
            inputs["tuning"] = {"cases": cases,
                                "source": f"tuning {name}: {len(cases)} repeats, mean held-out RMSE after "
                                          f"tuning (no forces or air in a tuning summary){tuning_stale(tunings[name])}"}
        else:
            inputs["tuning"] = {"missing": f"tuning {name}: no repeat with every controller tuned"}
    return inputs


def _conclusion_blocks(ctx, studies: dict, tunings: dict) -> tuple[list, dict]:
    table = conclusions(_inputs(ctx, studies, tunings), PAPER_CONTROLLERS)
    cols = table["columns"]
    rows = [[r["claim"], r["measured"]] + [cell_text(r["cells"][c["key"]]) for c in cols]
            for r in table["rows"]]
    blocks = [
        Text("**Do the paper's conclusions hold?** Each conclusion of the paper (its ranking, the "
             "abstract's claims, Section 4's reduced energy consumption) in each setting. One case: "
             "holds or does not hold, with our figure beside the paper's; a claim with a percentage "
             "holds when the ordering holds and our reduction is within 10 points of the paper's. "
             "Several cases: the share of cases where it holds, with its Wilson 95 % interval."),
        Table(["conclusion", "measured"] + [c["title"] for c in cols], rows,
              caption="Do the paper's conclusions hold? (reduction = 1 - MPC3 / other)"),
        Bullets([f"{c['title']}: {c['source'] or c['missing']}" for c in cols]),
    ]
    if any(table["judged"].get(c["key"], {}).get("mpc3_beats") for c in cols):
        blocks.append(Figure("study_conclusions_mpc3_beats", _beats_figure(table),
                             caption="How often MPC3's RMSE is below each other controller's, per "
                                     "setting, with Wilson 95 % intervals (one case: 0 or 100 %): look "
                                     "for intervals that cross 50 %: there the ranking is not settled"))
    for name, s in sorted(studies.items()):
        if s["sensitivity"]["enough"] and any(o["indices"] for o in s["sensitivity"]["outputs"]):
            blocks.append(Figure(f"study_{name}_sensitivity", _sensitivity_figure(s),
                                 caption=f"Study {name}: first-order sensitivity of each RMSE and of "
                                         "RMSE(MPC3) - RMSE(other) to each factor: look at the longest "
                                         "bars, the factors that move the result most"))
    return blocks, table


def _region_blocks(s: dict) -> list:
    reg = s["saturation_region"]
    head = (f"Saturation region of `{s['study']}`: {reg['cases']} of {reg['cases_total']} complete "
            f"cases where every controller has at least {reg['min_events']} valve saturation events "
            f"(a command at 1) and {reg['min_events']} F_e saturation events (F_e at +-F_e,max); "
            "cases where each controller alone does: "
            + ", ".join(f"{c} {k}" for c, k in reg["cases_per_controller"].items()) + ".")
    if not reg["cases"]:
        return [Text(head)]
    ranges = "; ".join(f"{f} {v[0]:.4g} - {v[1]:.4g}" for f, v in reg["factor_ranges"].items() if v)
    rank = reg["ranking_by_median"]
    rows = [[c, _g(reg["paper_rmse_mm"].get(c)), _g(reg["rmse_median_mm"][c]), rank.index(c) + 1]
            for c in s["controllers"]]
    pr = reg["judged"]["ranking"]["holds"]
    return [Text(head + (f" Factor ranges there: {ranges}." if ranges else "")),
            Table(["controller", "Table 2 RMSE (paper) [mm]", "median RMSE in the region [mm]",
                   "rank by the median"], rows,
                  caption=f"RMSE in the saturation region beside the paper's Table 2; the paper's "
                          f"ranking holds in {pr['count']} of {pr['cases']} region cases "
                          f"({_pct(pr['fraction'])}, 95 %: {_pct(pr['ci95'][0])} - {_pct(pr['ci95'][1])})")]


def _sensitivity_blocks(s: dict) -> list:
    sens = s["sensitivity"]
    if not sens["enough"]:
        return [Text(f"Sensitivity of `{s['study']}`: {sens['note']}.")]
    rows = []
    for o in sens["outputs"]:
        parts = "; ".join(f"{d['factor']} {d['S1']:.2f} [{d['S1_ci95'][0]:.2f}, {d['S1_ci95'][1]:.2f}]"
                          f" (PAWN {d['pawn_median']:.2f})" for d in o["indices"])
        rows.append([o["label"], o["cases"], parts or "-", o["note"] or "-"])
    const = ", ".join(sens["constant_factors"]) or "none"
    return [Table(["output", "cases", "factors by S1 [95 % interval] (PAWN median)", "note"], rows,
                  caption=f"Which factors move the results of `{s['study']}`: {sens['method']}; "
                          f"constant factors (excluded): {const}")]


def _controller_table(s: dict) -> Table:
    per = s["per_controller"]
    rows = []
    for c in s["controllers"]:
        f = per[c]["figures"]
        rows.append([LABEL.get(c, c) if c in OWN_CONTROLLERS else c, per[c]["completed"], per[c]["runs"],
                     _range(f["rmse_mm"]), _range(f["mean_abs_fp_N"]), _range(f["mean_abs_fe_N"]),
                     _range(f["air_std_L"]), _pct(s["rank_first_fraction"][c]), per[c]["solver_failures"],
                     per[c]["fallbacks"], per[c]["errors"] + per[c]["incomplete"]])
    return Table(["controller", "completed", "runs", "RMSE [mm]", "mean |F_p| [N]", "mean |F_e| [N]",
                  "air [std L]", "ranks first", "solver failures", "fallbacks", "errors + incomplete"], rows,
                 caption="median [5 %, 95 %] over the completed runs")


def _own_study_blocks(s: dict, rows: list[dict], loaded: dict) -> tuple[list, dict]:
    """'Ours vs MPC3 under uncertainty' for a study of our controller (never the paper's claims)."""
    res = ours_vs_mpc3(rows)
    n, b, rm = res["cases"], res["beats"], res["rmse_mm"]
    # the same cases as monte_carlo: MPC3's runs share their keys (inputs and code) with its runs there
    twin = loaded.get("monte_carlo")
    if twin is not None:
        keys = {r["key"] for r in rows if r["controller"] == "mpc3"}
        shared = len(keys & {r["key"] for r in twin[1] if r["controller"] == "mpc3"})
        res["mpc3_runs_shared_with_monte_carlo"] = shared
        twin_txt = (f" MPC3's runs here are the same runs as in `monte_carlo` for {shared} of {len(keys)} "
                    "(equal run keys: same inputs and code).")
    else:
        twin_txt = ""
    head = (f"**Ours vs MPC3 under uncertainty: study `{s['study']}`** ({OFMPC_LABEL}, our own controller, not "
            f"one of the paper's; kept out of the paper's conclusions above): {s['description']} "
            f"({n} complete cases, {res['left_out']} left out, {s['rows']} runs){study_stale(s)}.{twin_txt}")
    if not n:
        return [Text(head), _controller_table(s), Text("No complete case: nothing to compare.")], res
    goal = "**met**" if res["goal_met"] else "**not met**"
    rows_t = [[LABEL[c], _range(rm[c])] for c in ("mpc3", OFMPC)]
    blocks = [
        Text(head),
        _controller_table(s),
        Table(["controller", "RMSE over the complete cases [mm]"], rows_t,
              caption="median [5 %, 95 %] over the cases both controllers completed"),
        Bullets([
            f"Per-case RMSE ratio ours / MPC3: median {res['ratio']['median']:.3f} "
            f"[5 %: {res['ratio']['p5']:.3f}, 95 %: {res['ratio']['p95']:.3f}].",
            f"P(ours' RMSE < MPC3's) = {_pct(b['fraction'])} ({b['count']} of {n} cases; Wilson 95 %: "
            f"{_pct(b['ci95'][0])} - {_pct(b['ci95'][1])}).",
            f"Median RMSE {rm[OFMPC]['median']:.3g} mm against MPC3's {rm['mpc3']['median']:.3g} mm: "
            f"{res['median_reduction_pct']:+.1f} % (reduction 1 - ours / MPC3); our goal (the Monte Carlo "
            f"median at least {res['goal_pct']:g} % below MPC3's) is {goal}.",
        ]),
    ]
    blocks += _sensitivity_blocks(s)
    if s["sensitivity"]["enough"] and any(o["indices"] for o in s["sensitivity"]["outputs"]):
        blocks.append(Figure(f"study_{s['study']}_sensitivity", _sensitivity_figure(s),
                             caption=f"Study {s['study']}: first-order sensitivity of each RMSE and of "
                                     f"RMSE(MPC3) - RMSE({OFMPC_LABEL}) to each factor: look at the "
                                     "longest bars, the factors that move the result most"))
    blocks.append(Figure(f"study_{s['study']}_rmse", _rmse_figure(rows, s),
                         caption=f"RMSE distribution per controller, study {s['study']}: look at "
                                 "whether the controllers' boxes overlap (overlap: the ranking "
                                 "depends on the case)"))
    return blocks, res


def study_section(ctx, folders=None, tuning_roots=None):
    """Report section: the consolidated verdicts, then the answers of every study found (or how to
    produce one)."""
    from hpea_analysis.study.tune import TUNING_JSON

    folders = study_folders() if folders is None else folders
    tunings = {}
    for folder in tuning_folders(tuning_roots):
        t = json.loads((folder / TUNING_JSON).read_text(encoding="utf-8"))
        if is_own_study(t):  # a tuning of ours against MPC3 is not the paper's equal tuning
            continue
        tunings[t["name"]] = t
    loaded = {}
    for folder in folders:
        s, rows = load_summary(folder)
        loaded[s["study"]] = (s, rows)
    studies = {n: s for n, (s, _) in loaded.items()}
    # the paper's consolidated conclusions use the paper's controllers' studies only
    paper_studies = {n: s for n, s in studies.items() if not is_own_study(s)}
    blocks = [Text("The paper's conclusions were drawn at one trajectory, one tuning and one exact "
                   "parameter set. A study (`hpea study STUDY.toml --out studies/NAME`, `make study`) "
                   "reruns the four controllers over other trajectories, plant uncertainty (the "
                   "controllers keep their nominal models), sensor noise and delay, and judges every "
                   "case as the paper would.")]
    concl_blocks, table = _conclusion_blocks(ctx, paper_studies, tunings)
    blocks += concl_blocks
    if not folders:
        blocks.append(Text("No study results found (no `studies/<name>/summary.json`): run "
                           "`make study` to produce them."))
    own = {}
    for name, (s, rows_) in loaded.items():
        if is_own_study(s):
            own_blocks, own[name] = _own_study_blocks(s, rows_, loaded)
            blocks += own_blocks
            continue
        blocks.append(Text(f"**Study `{s['study']}`**: {s['description']} "
                           f"({s['complete_cases']} complete cases, {s['rows']} runs){study_stale(s)}."))
        blocks.append(_controller_table(s))
        pr = s["paper_ranking"]
        claim_rows = [[cl["claim"], _pct(cl["ordering_holds_fraction"]),
                       f"{_pct(cl['ordering_holds_ci95'][0])} - {_pct(cl['ordering_holds_ci95'][1])}",
                       _pct(cl["within_10_points_fraction"]), _range(cl["ours_pct"])]
                      for cl in s["claims"]]
        claim_rows.insert(0, ["ranking " + " < ".join(pr["order"]) + " by RMSE", _pct(pr["holds_fraction"]),
                              f"{_pct(pr['ci95'][0])} - {_pct(pr['ci95'][1])}", "-", "-"])
        blocks.append(Table(["claim", "holds (ordering)", "95 % interval", "within 10 points",
                             "our reduction [%]"], claim_rows,
                            caption="How often each conclusion of the paper holds over the study's cases"))
        if s["mpc3_beats"]:
            blocks.append(Bullets([f"P(MPC3 RMSE < {o} RMSE) = {_pct(b['fraction'])} "
                                   f"(95 %: {_pct(b['ci95'][0])} - {_pct(b['ci95'][1])})"
                                   for o, b in s["mpc3_beats"].items()] + [s["energy_note"]]))
        blocks += _region_blocks(s)
        blocks += _sensitivity_blocks(s)
        blocks.append(Figure(f"study_{s['study']}_rmse", _rmse_figure(rows_, s),
                             caption=f"RMSE distribution per controller, study {s['study']}: look "
                                     "at whether the controllers' boxes overlap (overlap: the "
                                     "ranking depends on the case)"))
    conc = {"columns": table["columns"], "rows": table["rows"]}
    return Section("study", "Do the paper's conclusions hold?", blocks=blocks,
                   json_files={"conclusions.json": conc},
                   results={"studies": studies, "conclusions": conc, "ours_vs_mpc3": own})
