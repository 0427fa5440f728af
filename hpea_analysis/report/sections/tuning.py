"""Report section "After equal tuning": the answers of the tuning runs.

Renders, for every tuning folder found (``studies/<name>/`` holding ``tuning.json`` and
``tune.sqlite``, written by ``hpea tune``), the data of
:func:`hpea_analysis.study.tune.summarize_tuning`: the tuned settings beside Table 1's, the RMSE
before and after on the training and held-out scenarios, the ranking with 95 % intervals over
the repeats, the trial counts (infeasible trials by cause, the Table 1 start trial, where each
trial's values came from), the Monte Carlo of the tuned controllers when the tuning file has a
``[monte_carlo]`` table (RMSE median and 5-95 % range per controller and variant, P(MPC3 beats
X) with Wilson intervals; a table and a figure) and the answer to "does MPC3 win when every
controller gets the same tuning effort?". It decides nothing: the answer is the summary's.
"""

from __future__ import annotations

import json
import math

from hpea_analysis.report.blocks import Bullets, Figure, Section, Table, Text
from hpea_analysis.report.folders import tuning_folders, tuning_stale
from hpea_analysis.report.labels import COLOR
from hpea_analysis.study.tune import TUNING_JSON

__all__ = ["tuning_section"]


def _num(v) -> float:
    """A JSON number (NaN and infinities are written as strings by the JSON cleaner)."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _g(v) -> str:
    if isinstance(v, bool) or v is None:
        return "-" if v is None else str(v)
    if isinstance(v, (int, float)) and math.isfinite(v):
        return f"{v:.4g}"
    return "-"


def _ci(d) -> str:
    lo, hi = (_num(x) for x in d["ci95"])
    if not d["n"]:
        return "-"
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return f"{_num(d['mean']):.2f} (n = {d['n']})"
    return f"{d['mean']:.2f} [{lo:.2f}, {hi:.2f}]"


def _mean(fig) -> str:
    m = _num(fig["mean_rmse_mm"])
    txt = f"{m:.2f}" if math.isfinite(m) else "-"
    return txt if fig["feasible"] else f"{txt} (infeasible: {_causes(fig['constraints'])})"


def _causes(c) -> str:
    return ", ".join(f"{k} {v}" for k, v in c.items() if v) or "incomplete"


def _range(d) -> str:
    """``median [p5, p95] (n)`` of a distribution record."""
    if not d or not d.get("n"):
        return "-"
    return f"{_num(d['median']):.2f} [{_num(d['p5']):.2f}, {_num(d['p95']):.2f}] (n = {d['n']})"


def _frac(b) -> str:
    if not b or not b.get("cases"):
        return "-"
    lo, hi = (_num(x) for x in b["ci95"])
    return f"{100 * _num(b['fraction']):.0f} % [{100 * lo:.0f}, {100 * hi:.0f}] ({b['count']}/{b['cases']})"


def _failures(v) -> str:
    """Runs of one controller and variant that did not count (missing, errors, incomplete)."""
    parts = [f"{k} {v[k]}" for k in ("missing", "errors", "incomplete", "solver_failures",
                                      "fallbacks", "bound_violations") if v.get(k)]
    return ", ".join(parts)


def _variant_order(v: str) -> tuple:
    """Table 1 first, then the repeats by number (JSON keys come back sorted as text)."""
    return (0, 0) if v == "table1" else (1, int(v[1:]) if v[1:].isdigit() else 0)


def _mc_blocks(name: str, mc: dict, controllers) -> list:
    """The Monte Carlo of the tuned controllers (``tuning.json``'s ``monte_carlo``), the
    controllers in the tuning file's order."""
    variants = sorted(mc["variants"], key=_variant_order)
    ctrls = [c for c in controllers if c in mc["rmse_mm"]]
    out = [Text(f"**Monte Carlo of `{name}`'s controllers**: study `{mc['study']}` "
                f"({mc['study_name']}, seed {mc['seed']}, scenario {mc['scenario']}), "
                f"{mc['cases']} cases per variant; {mc['runs_planned']} runs planned, "
                f"{mc['runs_missing']} missing. {mc['note']}.")]
    rows, notes = [], []
    for c in ctrls:
        rows.append([c] + [_range(mc["rmse_mm"][c].get(v)) for v in variants])
        for v in variants:
            pc = mc["variants"][v]["per_controller"].get(c)
            if pc and _failures(pc):
                notes.append(f"{c}, {v}: {_failures(pc)}")
    out.append(Table(["controller"] + [("Table 1" if v == "table1" else f"tuned, repeat {v[1:]}")
                                       for v in variants], rows,
                     caption="Monte Carlo position RMSE [mm]: median [5 %, 95 %] over the completed "
                             "runs" + (f"; not counted: {'; '.join(notes)}" if notes else "")))
    if mc["mpc3_beats_tuned"]:
        brows = []
        for o, pooled in mc["mpc3_beats_tuned"].items():
            brows.append([f"MPC3 beats {o}", _frac(mc["variants"].get("table1", {}).get("mpc3_beats", {}).get(o)),
                          _frac(pooled)]
                         + [_frac(mc["variants"][v]["mpc3_beats"].get(o)) for v in variants if v != "table1"])
        out.append(Table(["comparison", "Table 1 settings", "tuned (repeats pooled)"]
                         + [f"tuned, repeat {v[1:]}" for v in variants if v != "table1"], brows,
                         caption="Share of the Monte Carlo cases where MPC3's RMSE is below the "
                                 "other controller's, each with its settings of that column "
                                 "[Wilson 95 % interval] (count/cases)"))
    out.append(Figure(f"tuning_{name}_monte_carlo", _mc_figure(name, mc, ctrls, variants),
                      caption=f"Tuning {name}: Monte Carlo RMSE per controller, Table 1 and tuned "
                              "settings (median, bars 5-95 %): look at how far each tuned marker sits "
                              "below its Table 1 marker, and whether the ranking changes with tuning"))
    return out


def _mc_figure(name, mc, ctrls, variants):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 3.4))
    width = 0.8 / max(len(variants), 1)
    for k, v in enumerate(variants):
        xs, ys, lo, hi = [], [], [], []
        for i, c in enumerate(ctrls):
            d = mc["rmse_mm"][c].get(v)
            if not d or not d.get("n"):
                continue
            m, a, z = _num(d["median"]), _num(d["p5"]), _num(d["p95"])
            xs.append(i - 0.4 + width * (k + 0.5))
            ys.append(m)
            lo.append(m - a)
            hi.append(z - m)
        ax.errorbar(xs, ys, yerr=[lo, hi], fmt="o" if v == "table1" else "s", capsize=3,
                    color="0.3" if v == "table1" else None,
                    label="Table 1" if v == "table1" else f"tuned, repeat {v[1:]}")
    ax.set_xticks(range(len(ctrls)), ctrls)
    for t, c in zip(ax.get_xticklabels(), ctrls):
        t.set_color(COLOR.get(c, "black"))
    ax.set_ylabel("position RMSE [mm]")
    ax.set_title(f"tuning {name}: Monte Carlo ({mc['cases']} cases)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def tuning_section(ctx, folders=None):
    """Report section: the answers of every tuning run found (or how to produce one)."""
    folders = tuning_folders() if folders is None else folders
    blocks = [Text("The paper tuned every controller by hand and names global optimisation of "
                   "the controller parameters as future work. `hpea tune TUNE.toml --out "
                   "studies/NAME` (`make tune`) gives every controller the same budget of "
                   "closed-loop evaluations (optuna's TPE or CMA-ES sampler, seeded, on Dask; "
                   "trial 0 of every study is the Table 1 tuning), on training "
                   "scenarios, repeated with different seeds, and compares the tuned controllers on "
                   "held-out scenarios they were not tuned on. A trial with a solver failure, a "
                   "bound violation or a sample slower than T_s is infeasible (an optuna "
                   "constraint), never the best.")]
    results = {}
    if not folders:
        blocks.append(Text("No tuning results found (no `studies/<name>/tuning.json`): run "
                           "`make tune` to produce them."))
    for folder in folders:
        s = json.loads((folder / TUNING_JSON).read_text(encoding="utf-8"))
        results[s["name"]] = s
        per = s["per_controller"]
        blocks.append(Text(
            f"**Tuning `{s['name']}`**: {s['description']}. Budget {s['budget']} trials per "
            f"controller and repeat (equal for every controller: {s['equal_budget']}), "
            f"{s['repeats']} repeats, {s['sampler']}; objective: {s['objective']}; training "
            f"{', '.join(s['training'])} (durations x{s['training_time_scale']:g}), held out "
            f"{', '.join(s['heldout'])} (x{s['heldout_time_scale']:g}); timing rule "
            f"`{s['timing_rule']}`{tuning_stale(s)}."))
        rows = []
        for c in s["controllers"]:
            p = per[c]
            b, a = p["before"], p["after"]
            rows.append([c, _mean(b["training"]), _ci(a["training"]), _mean(b["heldout"]),
                         _ci(a["heldout"])])
        blocks.append(Table(["controller", "training, Table 1", "training, tuned",
                             "held out, Table 1", "held out, tuned"], rows,
                            caption="Mean position RMSE [mm] over the scenarios; tuned: mean "
                                    "[95 % t-interval] over the repeats"))
        rank = [[i + 1, c, _ci(per[c]["after"]["heldout"]),
                 s["ranking_before_heldout"].index(c) + 1] for i, c in enumerate(s["ranking_after_heldout"])]
        blocks.append(Table(["rank", "controller", "held-out RMSE after tuning [mm]",
                             "rank with Table 1 settings"], rank,
                            caption="Ranking by the mean held-out RMSE after equal tuning"))
        timing_head = ("infeasible: timing" if s["timing_rule"] != "count"
                       else "slower than T_s (counted, not a constraint)")
        count_rows = []
        for c in s["controllers"]:
            for r in per[c]["repeats"]:
                k = r["counts"]
                by = r.get("sampled_by") or {}
                count_rows.append([c, r["repeat"], k["trials"], r["closed_loop_evaluations"],
                                   k["feasible"], k["infeasible_solver"], k["infeasible_bounds"],
                                   k["infeasible_timing"], k["failed"], _g(r["best_trial"]),
                                   _g(r["best_objective_mm"]), _g(r.get("table1_objective_mm")),
                                   ", ".join(f"{n} {m}" for n, m in by.items()) or "-"])
        blocks.append(Table(["controller", "repeat", "trials", "closed-loop runs", "feasible",
                             "infeasible: solver", "infeasible: bounds", timing_head,
                             "failed", "best trial", "best training RMSE [mm]",
                             "Table 1 (trial 0) training RMSE [mm]", "values from"], count_rows,
                            caption="Trials per study: every infeasible or failed trial counted; "
                                    "values from: the Table 1 start and the sampler's trials"))
        skipped = sorted({f"{c}: {r['table1_start']}" for c in s["controllers"]
                          for r in per[c]["repeats"]
                          if r.get("table1_start", "").startswith("not enqueued")})
        if skipped:
            blocks.append(Bullets([f"Table 1 start {x}" for x in skipped]))
        for c in s["controllers"]:
            p = per[c]
            reps = p["repeats"]
            srows = [[d["name"], d["unit"], f"{d['lower']:.3g} - {d['upper']:.3g} ({d['scale']})",
                      _g(p["table1"][d["name"]])]
                     + [_g(r["values"][d["name"]]) if r["values"] else "-" for r in reps]
                     for d in p["space"]]
            blocks.append(Table(["setting", "unit", "search range", "Table 1"]
                                + [f"tuned, repeat {r['repeat']}" for r in reps], srows,
                                caption=f"{c}: tuned settings beside Table 1's"))
        if s.get("monte_carlo"):
            blocks += _mc_blocks(s["name"], s["monte_carlo"], s["controllers"])
        blocks.append(Bullets([f"Does MPC3 win when every controller gets the same tuning effort? "
                               f"{s['answer']['text']}"]))
    return Section("tuning", "After equal tuning", blocks=blocks, json_files={},
                   results={"tunings": results})
