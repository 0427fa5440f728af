"""Report section "Table 2 on the identified trajectory": the report's headline reproduction.

Renders the shipped identification (:func:`hpea_analysis.analysis.identified_files.load_shipped`:
``scenarios/paper_identified.toml``, ``studies/paper_matching_set.toml`` and its summary
JSON): the best match's family parameters and its reference x_d(t); which parameters the
paper's linear figures pin down (the matching set's span over each family interval, and the
misfit along each parameter); Table 2 of the four controllers on the best match and its
min-max over the members; how often the paper's ranking holds; the abstract's claims; and, when
the study ``matching_set`` has run (``studies/matching_set.toml``, ``make study``), Table 2, the
ranking and the claims over every member of the matching set (remade from its store).

Nothing is rerun here, in the full report as in ``--quick``: the identification (hundreds of
linear runs, ``[meta] n_evaluations``) and its Table 2 (four controllers on the best match and each member used) are
deterministic and already stored with the command that made them; reading them keeps the
report's time unchanged. ``tests/test_identify.py`` reruns the best match and compares it
with the stored figures.
"""

from __future__ import annotations

import numpy as np

from hpea_analysis.analysis import identify as ID
from hpea_analysis.analysis import identified_files as IF
from hpea_analysis.analysis import metrics as M
from hpea_analysis.constants import CONTROLLER_NAMES
from hpea_analysis.report.blocks import Bullets, Figure, Section, Table, Text
from hpea_analysis.report.labels import LABEL
from hpea_analysis.sim.family import FAMILY_PARAMETERS, family_scenario

__all__ = ["identified_section", "identified_results", "headline", "matching_set_results"]

#: Rows of the section's Table 2: (figure key, title, unit).
_ROWS = tuple((k, t, u) for k, t, u in M.TABLE2_ROWS if k in ID.FIGURE_KEYS)


def _fmt(v, nd=2) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{nd}f}"


def _rank_text(rk) -> str:
    return " < ".join(LABEL[c] for c in rk)


def identified_results(shipped: dict) -> dict:
    """The section's figures, read from the shipped data (also the section's ``results``)."""
    idn, t2 = shipped["summary"]["identify"], shipped["summary"]["table2"]
    ident = idn["identifiability"]
    free = [n for n in FAMILY_PARAMETERS if ident[n]["free"]]
    out = {"best_theta": dict(idn["best"]["theta"]), "best_misfit": idn["best"]["misfit"],
           "best_is_match": idn["best"]["is_match"], "tol_rel": idn["tol_rel"],
           "n_evaluations": idn["n_evaluations"], "n_starts": idn.get("n_starts"),
           "n_members": len(idn["members"]), "member_origins": idn.get("member_origins", {}),
           "pinned": [n for n in free if ident[n]["pinned"]],
           "free_in_set": [n for n in free if ident[n]["pinned"] is False],
           "command": shipped["summary"]["command"]}
    if t2 is not None:
        out.update({"best": {c: {k: t2["best"][c][k] for k in ID.FIGURE_KEYS} for c in CONTROLLER_NAMES},
                    "best_ranking": list(t2["best_ranking"]),
                    "paper_ranking_holds_on_best": list(t2["best_ranking"]) == list(t2["paper_ranking"]),
                    "n_table2_members": len(t2["members"]),
                    "paper_ranking_fraction": t2["paper_ranking_fraction"],
                    "claims_best": [{"claim": c["claim"], "paper_pct": c["paper_pct"], "ours_pct": c["ours_pct"],
                                     "ordering_holds": c["ordering_holds"]} for c in t2["best_claims"]],
                    "claims_spread": t2["claims_spread"],
                    "spread": {c: {k: dict(v) for k, v in t2["spread"][c].items()} for c in CONTROLLER_NAMES}})
    return out


def _reference_figure(theta, dt):
    import matplotlib.pyplot as plt

    ref = family_scenario(theta).reference(dt)
    t = ref.t
    fig, ax = plt.subplots(1, 1, figsize=(10, 3.6), constrained_layout=True)
    for i, (lab, a, b) in enumerate(ref.segment_bounds()):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color="0.92" if i % 2 else "0.97", lw=0)
        ax.text(0.5 * (t[a] + t[min(b, len(t) - 1)]), 0.97, lab, transform=ax.get_xaxis_transform(),
                ha="center", va="top", fontsize=7, rotation=90)
    ax.plot(t, 1e3 * ref.x_d, color="k", lw=1.2)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("x_d [mm]")
    ax.set_xlim(t[0], t[-1])
    return fig


def _misfit_figure(ident, free, tol):
    import matplotlib.pyplot as plt

    n = len(free)
    cols = 4
    rows = max(1, int(np.ceil(n / cols)))
    fig, axes = plt.subplots(rows, cols, figsize=(12, 2.8 * rows), constrained_layout=True, squeeze=False)
    for ax, name in zip(axes.flat, free):
        rec = ident[name]
        env = [e for e in rec.get("envelope", []) if e["min_misfit"] is not None]
        if env:
            x = [0.5 * (e["lower"] + e["upper"]) for e in env]
            ax.plot(x, [e["min_misfit"] for e in env], "o-", color="tab:blue", ms=3,
                    label="best of all runs in the bin")
        prof = rec.get("profile", [])
        if prof:
            ax.plot([p["value"] for p in prof], [p["misfit"] for p in prof], "s--", color="tab:orange", ms=3,
                    label="slice through the best match")
        if rec.get("min") is not None:
            ax.axvspan(rec["min"], rec["max"], color="tab:green", alpha=0.15, lw=0, label="matching set")
        ax.axvline(rec["best"], color="k", lw=0.8)
        ax.axhline(1.0, color="tab:red", lw=0.8, label=f"tolerance ({100 * tol:g} %)")
        ax.set_yscale("log")
        ax.set_xlim(rec["lower"], rec["upper"])
        ax.set_title(f"{name} [{rec['unit']}]", fontsize=9)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    axes.flat[0].set_ylabel("misfit (max |figure/paper - 1| / tol)")
    axes.flat[0].legend(fontsize=6)
    return fig


def identified_section(ctx) -> Section:
    """Table 2, the ranking and the claims on the identified trajectory (shipped data)."""
    sec = Section("identified", "Table 2 on the identified trajectory (headline reproduction)")
    try:
        shipped = ctx.get("identified_shipped", IF.load_shipped)
    except FileNotFoundError as exc:
        sec.blocks.append(Text(f"**Not available**: {exc}"))
        sec.results = {"missing": str(exc)}
        return sec
    res = identified_results(shipped)
    idn, t2 = shipped["summary"]["identify"], shipped["summary"]["table2"]
    ms = shipped["matching_set"]
    ident = idn["identifiability"]
    bounds = {b["name"]: b for b in idn["family_bounds"]}
    free = [n for n in FAMILY_PARAMETERS if ident[n]["free"]]
    tol = idn["tol_rel"]
    target = idn["target"]

    origins = res["member_origins"]
    n_desc = sum(1 for o in origins if o.startswith("start"))
    sec.blocks.append(Text(
        "The paper does not publish its reference trajectory, only its shape (steps, a 1 Hz sine, a faster "
        "4 Hz sine) and that it saturates the valves at 1 and F_e at 30 N. The linear controller (26)-(27) "
        "has no free settings (Table 1), so its three Table 2 figures measure the trajectory. We searched "
        "the families of `hpea_analysis.sim.family` (the wide one: Section 4's words, steps, sines, levels and rests) for the members whose linear run matches "
        f"them within {100 * tol:g} % each and shows at least {ms['meta']['min_saturation_events']} valve and "
        f"F_e saturation events: {res['n_evaluations']} linear runs (a Sobol screening, then "
        f"{res['n_starts'] if res['n_starts'] is not None else 'the'} least-squares descents from distant screened points) found "
        f"**{res['n_members']} matching trajectories**, reached by {n_desc} of the descents"
        + (f" and {origins['sobol']} screening point{'s' if origins['sobol'] != 1 else ''}"
           if origins.get("sobol") else "")
        + f". Nothing about the plant or the controllers was fitted. The best match (misfit "
        f"{res['best_misfit']:.3f}; <= 1 is within tolerance) is shipped as `scenarios/paper_identified.toml`, "
        "the matching set as `studies/paper_matching_set.toml`. Regenerate: `"
        + res["command"] + "`. This section reads the shipped files (nothing is rerun, also in --quick)."))

    best_f = idn["best"]["figures"]
    sec.blocks.append(Table(
        ["Parameter", "best match", "unit", "family interval", "meaning"],
        [[n, round(res["best_theta"][n], 4), bounds[n]["unit"], f"[{bounds[n]['lower']:g}, {bounds[n]['upper']:g}]",
          FAMILY_PARAMETERS[n][2]] for n in FAMILY_PARAMETERS],
        caption="The best match's family parameters"))
    sec.blocks.append(Table(
        ["Linear figure", "paper", "best match", "difference"],
        [[k, target[k], round(best_f[k], 2), f"{100 * (best_f[k] / target[k] - 1):+.2f} %"] for k in ID.FIGURE_KEYS]
        + [["valve saturation events", "multiple", best_f["valve_saturation_events"], ""],
           ["F_e saturation events", "multiple", best_f["F_e_saturation_events"], ""]],
        caption="What was matched: the linear controller on the best match against Table 2"))
    sec.blocks.append(Figure("identified_reference", _reference_figure(res["best_theta"], ctx.params.dt_plant),
                             caption="The identified reference x_d(t) (best match) with its segments: look at the "
                             "step sizes (about 0.1 m) and the 4 Hz sine near the end: this is the trajectory "
                             "Table 2 and Figures 4-8 run on"))

    # identifiability
    id_rows = []
    for n in free:
        r = ident[n]
        prof_ok = [p["value"] for p in r.get("profile", []) if p["is_match"]]
        id_rows.append([n, r["unit"], f"[{r['lower']:g}, {r['upper']:g}]", round(r["best"], 4),
                        None if r["min"] is None else round(r["min"], 4),
                        None if r["max"] is None else round(r["max"], 4),
                        None if r["rel_span"] is None else f"{100 * r['rel_span']:.0f} %",
                        {True: "pinned", False: "free", None: "n/a"}[r["pinned"]],
                        f"{len(prof_ok)} of {len(r.get('profile', []))}"])
    sec.blocks.append(Table(
        ["Parameter", "unit", "interval", "best", "set min", "set max", "span / interval", "verdict",
         "slice points matching"], id_rows,
        caption=f"Identifiability: a parameter is pinned when the matching set spans at most "
        f"{100 * ms['meta']['pinned_rel_span']:.0f} % of its family interval"))
    pinned, loose = res["pinned"], res["free_in_set"]
    sec.blocks.append(Text(
        f"The paper's three linear figures pin down {len(pinned)} of the {len(free)} parameters"
        + (f" ({', '.join(pinned)})" if pinned else "")
        + (f"; {', '.join(loose)} stay free: matching trajectories exist across much of their intervals"
           if loose else "")
        + ". Three figures cannot fix eight parameters; the matching set is a manifold, and the spread of "
        "Table 2 over it (below) is the honest error bar of the reproduction."))
    sec.blocks.append(Figure("identified_misfit", _misfit_figure(ident, free, tol),
                             caption="Misfit along each parameter: the smallest misfit of all search runs in each "
                             "tenth of the interval (blue), the slice through the best match with the others "
                             "held (orange), the matching set's range (green); below the red line is a match: look at "
                             "the width of each green band (narrow: the paper's figures pin that parameter down)"))

    if t2 is None:
        sec.blocks.append(Text("**Table 2 on the identified trajectory was not computed** "
                               "(identify ran with --table2-members 0, or no member matched)."))
        sec.results = res
        return sec
    spread, best = t2["spread"], t2["best"]
    rows = []
    for k, title, unit in _ROWS:
        row = [title, unit]
        for c in CONTROLLER_NAMES:
            s = spread[c][k]
            row += [M.PAPER_TABLE2[c][k], round(best[c][k], 2), f"{_fmt(s['min'])}-{_fmt(s['max'])}"]
        rows.append(row)
    cols = ["Row", "Unit"]
    for c in CONTROLLER_NAMES:
        cols += [f"{LABEL[c]} paper", f"{LABEL[c]} ours (best)", f"{LABEL[c]} ours (members)"]
    sec.blocks.append(Table(cols, rows, caption=f"Table 2 on the identified trajectory: the paper, ours on the best "
                            f"match, and our min-max over {res['n_table2_members']} members of the matching set "
                            "(spread evenly over it by misfit)"))
    n_hold = int(round(res["paper_ranking_fraction"] * res["n_table2_members"]))
    sec.blocks.append(Bullets([
        f"Ranking by RMSE on the best match: {_rank_text(res['best_ranking'])} (paper: "
        f"{_rank_text(t2['paper_ranking'])}) - {'the same' if res['paper_ranking_holds_on_best'] else 'different'}.",
        f"The paper's ranking holds on {n_hold} of {res['n_table2_members']} members "
        f"({100 * res['paper_ranking_fraction']:.0f} %).",
    ]))
    cl_rows = []
    for cb, cs in zip(t2["best_claims"], t2["claims_spread"]):
        cl_rows.append([cb["claim"], cb["paper_pct"], _fmt(cb["ours_pct"], 1),
                        f"{_fmt(cs['min_pct'], 1)} to {_fmt(cs['max_pct'], 1)}",
                        "yes" if cb["ordering_holds"] else "NO",
                        f"{100 * cs['ordering_holds_fraction']:.0f} %"])
    sec.blocks.append(Table(["Claim (abstract)", "paper [%]", "ours, best [%]", "ours, members [%]",
                             "direction holds (best)", "direction holds (members)"], cl_rows,
                            caption="The abstract's claims on the identified trajectory"))
    ms = matching_set_results()
    if ms is not None:
        sec.blocks += _matching_set_blocks(ms)
        res = {**res, "matching_set_study": ms}
    else:
        sec.blocks.append(Text("The whole matching set has not been run (no study `matching_set`: "
                               "`hpea study studies/matching_set.toml --out studies/matching_set`)."))
    sec.blocks.append(Text(
        "The Table 2 section below runs the report's own scenario (`--scenario`; by default the paper-like "
        "scenario of `hpea_analysis.sim.scenarios.paper_scenario`: steps of 50 mm, a 1 Hz sine of 50 mm, a "
        "4 Hz sine of 20 mm), a named sensitivity case: it does not show the saturations the paper "
        "describes and its RMSEs are 3-5x smaller than the paper's. The first identification "
        "(`scenarios/paper_identified_v1.toml`) matched the linear column but is physically inadmissible: "
        "its certified lower bound (about 34.5 mm) exceeds the paper's MPC3 and MPC2 figures."))
    sec.json_files["identified.json"] = res
    sec.results = res
    return sec


def matching_set_results() -> dict | None:
    """Table 2 over every member of the matching set, from the study ``matching_set``
    (:data:`~hpea_analysis.report.sections.study.MATCHING_SET_STUDY`; summary remade from its
    store by :func:`~hpea_analysis.report.sections.study.load_summary`), or None when not run."""
    from hpea_analysis.report.sections.study import MATCHING_SET_STUDY, load_summary, study_folders

    folder = next((f for f in study_folders() if f.name == MATCHING_SET_STUDY), None)
    if folder is None:
        return None
    s, _rows = load_summary(folder)
    pc = s["per_controller"]
    return {
        "study": MATCHING_SET_STUDY, "complete_cases": s["complete_cases"], "cases_planned": s["cases_planned"],
        "current_code": s.get("current_code", True), "code_version": s.get("code_version"),
        "figures": {c: {k: pc[c]["figures"][k] for k in ID.FIGURE_KEYS} for c in CONTROLLER_NAMES if c in pc},
        "failures": {c: {k: pc[c].get(k, 0) for k in ("errors", "fallbacks")} for c in CONTROLLER_NAMES if c in pc},
        "paper_ranking": s["paper_ranking"], "rank_first_fraction": s["rank_first_fraction"],
        "claims": [{k: c[k] for k in ("claim", "paper_pct", "ours_pct", "ordering_holds_fraction",
                                      "ordering_holds_ci95", "holds_fraction", "holds_ci95")}
                   for c in s["claims"] if c["paper_pct"] is not None],
    }


def _matching_set_blocks(ms: dict) -> list:
    n = ms["complete_cases"]
    rows = []
    for k, title, unit in _ROWS:
        row = [title, unit]
        for c in CONTROLLER_NAMES:
            d = ms["figures"].get(c, {}).get(k)
            row += [M.PAPER_TABLE2[c][k], "-" if not d or not d["n"] else
                    f"{d['median']:.2f} [{d['p5']:.2f}, {d['p95']:.2f}]"]
        rows.append(row)
    cols = ["Row", "Unit"]
    for c in CONTROLLER_NAMES:
        cols += [f"{LABEL[c]} paper", f"{LABEL[c]} ours: median [p5, p95]"]
    stale = "" if ms["current_code"] else f" (computed by an older code version, {ms['code_version']})"
    pr = ms["paper_ranking"]
    ranks = sorted(pr["rankings"].items(), key=lambda kv: -kv[1])
    blocks = [Table(cols, rows, caption=f"Table 2 over the whole matching set: the paper, and ours over its "
                                        f"{n} trajectories (study `{ms['study']}`, one case each of "
                                        f"{ms['cases_planned']} planned){stale}"),
              Bullets([f"The paper's ranking ({_rank_text(ID.PAPER_RANKING)}) holds on "
                       f"{100 * pr['holds_fraction']:.1f} % of the {n} matching trajectories (Wilson 95 % "
                       f"[{100 * pr['ci95'][0]:.1f}, {100 * pr['ci95'][1]:.1f}] %); rankings seen: "
                       + "; ".join(f"{_rank_text(r.split(' < '))} ({k})" for r, k in ranks[:4]) + "."]
                      + [f"{c['claim']}: the direction holds on {100 * c['ordering_holds_fraction']:.1f} % "
                         f"[{100 * c['ordering_holds_ci95'][0]:.1f}, {100 * c['ordering_holds_ci95'][1]:.1f}] %; "
                         f"our reduction median {c['ours_pct']['median']:.1f} % [p5 {c['ours_pct']['p5']:.1f}, "
                         f"p95 {c['ours_pct']['p95']:.1f}] against the paper's {c['paper_pct']:g} %; within "
                         f"10 points of it on {100 * c['holds_fraction']:.1f} %."
                         for c in ms["claims"]])]
    return blocks


def headline(res: dict) -> list[str]:
    """The summary's headline bullets from this section's ``results`` (empty if missing)."""
    if "best" not in res:
        return []
    ours = ", ".join(f"{LABEL[c]} {res['best'][c]['rmse_mm']:.1f} mm" for c in CONTROLLER_NAMES)
    paper = ", ".join(f"{LABEL[c]} {M.PAPER_TABLE2[c]['rmse_mm']:.1f} mm" for c in CONTROLLER_NAMES)
    n_hold = int(round(res["paper_ranking_fraction"] * res["n_table2_members"]))
    lo = {c: res["spread"][c]["rmse_mm"]["min"] for c in CONTROLLER_NAMES}
    hi = {c: res["spread"][c]["rmse_mm"]["max"] for c in CONTROLLER_NAMES}
    span = ", ".join(f"{LABEL[c]} {_fmt(lo[c], 1)}-{_fmt(hi[c], 1)}" for c in CONTROLLER_NAMES)
    return [f"Table 2 on the admissible identified trajectory (the paper's linear figures matched and its "
            f"MPC figures above the certified lower bound; {res['n_members']} admissible trajectories; "
            f"parameters pinned: {', '.join(res['pinned']) or 'none'}): "
            f"RMSE ours {ours}; paper {paper}; over {res['n_table2_members']} members {span} mm. Ranking "
            f"{_rank_text(res['best_ranking'])} on the best match; the paper's ranking holds on {n_hold} of "
            f"{res['n_table2_members']} members. The abstract's margins over the members: "
            + "; ".join(f"{c['claim']}: ours {_fmt(c['min_pct'], 1)} to {_fmt(c['max_pct'], 1)} %"
                        for c in res["claims_spread"]) + "."
            + _matching_set_headline(res.get("matching_set_study"))]


def _matching_set_headline(ms) -> str:
    if not ms:
        return ""
    med = ", ".join(f"{LABEL[c]} {ms['figures'][c]['rmse_mm']['median']:.1f}" for c in CONTROLLER_NAMES
                    if c in ms["figures"])
    return (f" Over all {ms['complete_cases']} matching trajectories (study {ms['study']}): median RMSE {med} mm; "
            f"the paper's ranking holds on {100 * ms['paper_ranking']['holds_fraction']:.1f} %.")
