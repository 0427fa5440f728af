"""Report section "Do the paper's conclusions hold?": the studies' answers (issue 15).

First the consolidated table of :func:`hpea_analysis.study.conclusions.conclusions`: a row per
conclusion of the paper (its ranking, MPC3 best, the abstract's claims, reduced energy
consumption), a column per setting: the paper scenario (the report's Table 2 runs, taken from
the report context's cache, never rerun), the trajectory family and its saturation region (the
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
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from hpea_analysis.report.blocks import Bullets, Figure, Section, Table, Text
from hpea_analysis.report.labels import COLOR, LABEL
from hpea_analysis.study.conclusions import cell_text, conclusions, paper_case, tuning_cases
from hpea_analysis.study.engine import SUMMARY_NAME
from hpea_analysis.study.plan import code_version
from hpea_analysis.study.spec import REPO_ROOT
from hpea_analysis.study.store import STORE_NAME, StudyStore
from hpea_analysis.study.summary import HEADER_KEYS, summarize_rows

__all__ = ["study_section", "study_folders", "result_folders", "FAMILY_STUDY", "UNCERTAINTY_STUDIES",
           "TUNING_PREFERENCE"]

#: The study of the "trajectory family" column.
FAMILY_STUDY = "trajectory_family"
#: The study of the "under uncertainty" column: the first of these found.
UNCERTAINTY_STUDIES = ("monte_carlo", "small")
#: The tuning of the "after equal tuning" column: the first of these found, else any.
TUNING_PREFERENCE = ("tune_full", "tune_small")
PAPER_CONTROLLERS = ("mpc1", "mpc2", "mpc3", "linear")


def result_folders(files: tuple[str, ...], roots=None) -> list[Path]:
    """Folders holding every one of ``files`` under ``studies/`` of the working directory and of
    the repository (each once), sorted by name."""
    roots = [Path.cwd() / "studies", REPO_ROOT / "studies"] if roots is None else roots
    seen, out = set(), []
    for root in roots:
        if not Path(root).is_dir():
            continue
        for d in sorted(Path(root).iterdir()):
            if all((d / f).is_file() for f in files) and d.resolve() not in seen:
                seen.add(d.resolve())
                out.append(d)
    return out


def study_folders(roots=None) -> list[Path]:
    """Study folders (``summary.json`` and ``study.sqlite`` present), sorted by name."""
    return result_folders((SUMMARY_NAME, STORE_NAME), roots)


def _range(d) -> str:
    return f"{d['median']:.3g} [{d['p5']:.3g}, {d['p95']:.3g}]" if d["n"] else "-"


def _pct(f) -> str:
    return "-" if not isinstance(f, float) or f != f else f"{100 * f:.0f} %"


def _g(v) -> str:
    return f"{v:.3g}" if isinstance(v, (int, float)) and math.isfinite(v) else "-"


def _ok_rmse(rows, c):
    return [r["row"]["rmse_mm"] for r in rows if r["controller"] == c and r["row"].get("completed")
            and not r["row"].get("error")]


def _rmse_figure(rows, s: dict):
    import matplotlib.pyplot as plt

    data = [_ok_rmse(rows, c) for c in s["controllers"]]
    fig, ax = plt.subplots(figsize=(6.0, 3.2))
    ax.boxplot(data, whis=(5, 95), showfliers=True)
    ax.set_xticks(range(1, len(s["controllers"]) + 1), s["controllers"])
    ax.set_ylabel("position RMSE [mm]")
    ax.set_title(f"study {s['study']}: RMSE per run (whiskers 5-95 %)")
    fig.tight_layout()
    return fig


def _beats_figure(table: dict):
    """P(MPC3's RMSE < X's) per column that has cases, with the Wilson 95 % intervals."""
    import matplotlib.pyplot as plt

    cols = [c for c in table["columns"] if c["key"] in table["judged"]
            and table["judged"][c["key"]]["mpc3_beats"]]
    others = [o for o in PAPER_CONTROLLERS if o != "mpc3"]
    fig, ax = plt.subplots(figsize=(7.5, 3.4))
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
    import matplotlib.pyplot as plt

    outs = [o for o in s["sensitivity"]["outputs"] if o["indices"]]
    outs = sorted(outs, key=lambda o: o["kind"] != "margin")
    ncol = min(3, len(outs))
    nrow = math.ceil(len(outs) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.0 * ncol, 0.35 * len(s["sensitivity"]["factors"]) * nrow + 1.6),
                             squeeze=False, sharex=True)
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


def _load(folder: Path) -> tuple[dict, list[dict]]:
    """The summary remade from the store's rows of ONE code version (and those rows).

    A store keeps the rows of every code version it was run with (a rerun after a code change
    adds rows under new keys), so taking them all would count a case twice. The rows of the
    current code are used when there are any, else those of the last run (the store's meta); the
    summary says which (``code_version``) and whether it is the current code (``current_code``)."""
    old = json.loads((folder / SUMMARY_NAME).read_text(encoding="utf-8"))
    with StudyStore(folder) as st:
        rows = st.rows()
        last = st.meta().get("code_version")
    current = code_version()
    stored = {r["code_version"] for r in rows}
    if current in stored:
        use = current
    elif last in stored:
        use = last
    else:  # no meta (a store written by hand): its most frequent version
        use = max(sorted(stored, key=str), key=lambda v: sum(r["code_version"] == v for r in rows), default=None)
    rows = [r for r in rows if r["code_version"] == use]
    s = summarize_rows({k: old[k] for k in HEADER_KEYS}, rows)
    s["code_version"] = use
    s["current_code"] = use == current
    return s, rows


def _stale(s: dict) -> str:
    """'' for a study of the current code, else a note that says so and how to refresh it."""
    if s.get("current_code", True):
        return ""
    return (f" (computed by an older code version, {s.get('code_version')}, not the current "
            f"{code_version()}: `make study` recomputes it)")


def _inputs(ctx, studies: dict, tunings: dict) -> dict:
    inputs: dict = {}
    summ = ctx.cache.get("closed_loop_summaries")
    if summ:
        case = paper_case(summ, ctx.cache.get("closed_loop_runs"))
        from hpea_analysis.report.runs import report_scenario

        inputs["paper"] = {"cases": [case], "source": f"the report's Table 2 runs on scenario "
                                                      f"`{report_scenario(ctx).name}` (section Table 2)"}
    else:
        inputs["paper"] = {"missing": "the Table 2 runs are not part of this report"}
    fam = studies.get(FAMILY_STUDY)
    if fam:
        inputs["family"] = {"judged": fam["judged"],
                            "source": f"study {FAMILY_STUDY}: {fam['complete_cases']} complete cases{_stale(fam)}"}
        reg = fam["saturation_region"]
        if reg["cases"]:
            inputs["region"] = {"judged": reg["judged"],
                                "source": f"study {FAMILY_STUDY}: {reg['cases']} of {reg['cases_total']} "
                                          f"cases where every controller has >= {reg['min_events']} valve "
                                          f"and F_e saturation events{_stale(fam)}"}
        else:
            inputs["region"] = {"verdict": "no case",
                                "missing": f"no case of {reg['cases_total']} where every controller has "
                                           f">= {reg['min_events']} valve and F_e saturation events"}
    else:
        inputs["family"] = inputs["region"] = {"missing": f"no study {FAMILY_STUDY} found (make study)"}
    unc = next((studies[n] for n in UNCERTAINTY_STUDIES if n in studies), None)
    if unc:
        inputs["uncertainty"] = {"judged": unc["judged"],
                                 "source": f"study {unc['study']}: {unc['complete_cases']} complete cases{_stale(unc)}"}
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
                                          "tuning (no forces or air in a tuning summary)"}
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
                                     "setting, with Wilson 95 % intervals (one case: 0 or 100 %)"))
    for name, s in sorted(studies.items()):
        if s["sensitivity"]["enough"] and any(o["indices"] for o in s["sensitivity"]["outputs"]):
            blocks.append(Figure(f"study_{name}_sensitivity", _sensitivity_figure(s),
                                 caption=f"Study {name}: first-order sensitivity of each RMSE and of "
                                         "RMSE(MPC3) - RMSE(other) to each factor"))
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


def study_section(ctx, folders=None, tuning_roots=None):
    """Report section: the consolidated verdicts, then the answers of every study found (or how to
    produce one)."""
    from hpea_analysis.report.sections.tuning import tuning_folders
    from hpea_analysis.study.tune import TUNING_JSON

    folders = study_folders() if folders is None else folders
    tunings = {}
    for folder in tuning_folders(tuning_roots):
        t = json.loads((folder / TUNING_JSON).read_text(encoding="utf-8"))
        tunings[t["name"]] = t
    loaded = {}
    for folder in folders:
        s, rows = _load(folder)
        loaded[s["study"]] = (s, rows)
    studies = {n: s for n, (s, _) in loaded.items()}
    blocks = [Text("The paper's conclusions were drawn at one trajectory, one tuning and one exact "
                   "parameter set. A study (`hpea study STUDY.toml --out studies/NAME`, `make study`) "
                   "reruns the four controllers over other trajectories, plant uncertainty (the "
                   "controllers keep their nominal models), sensor noise and delay, and judges every "
                   "case as the paper would.")]
    concl_blocks, table = _conclusion_blocks(ctx, studies, tunings)
    blocks += concl_blocks
    if not folders:
        blocks.append(Text("No study results found (no `studies/<name>/summary.json`): run "
                           "`make study` to produce them."))
    for name, (s, rows_) in loaded.items():
        per = s["per_controller"]
        rows = []
        for c in s["controllers"]:
            f = per[c]["figures"]
            rows.append([c, per[c]["completed"], per[c]["runs"], _range(f["rmse_mm"]),
                         _range(f["mean_abs_fp_N"]), _range(f["mean_abs_fe_N"]), _range(f["air_std_L"]),
                         _pct(s["rank_first_fraction"][c]), per[c]["solver_failures"],
                         per[c]["fallbacks"], per[c]["errors"] + per[c]["incomplete"]])
        blocks.append(Text(f"**Study `{s['study']}`**: {s['description']} "
                           f"({s['complete_cases']} complete cases, {s['rows']} runs){_stale(s)}."))
        blocks.append(Table(["controller", "completed", "runs", "RMSE [mm]", "mean |F_p| [N]",
                             "mean |F_e| [N]", "air [std L]", "ranks first", "solver failures",
                             "fallbacks", "errors + incomplete"], rows,
                            caption="median [5 %, 95 %] over the completed runs"))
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
                             caption=f"RMSE distribution per controller, study {s['study']}"))
    conc = {"columns": table["columns"], "rows": table["rows"]}
    return Section("study", "Do the paper's conclusions hold?", blocks=blocks,
                   json_files={"conclusions.json": conc}, results={"studies": studies, "conclusions": conc})
