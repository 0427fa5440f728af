"""Report section "After equal tuning": the answers of the tuning runs (issue 16).

Renders, for every tuning folder found (``studies/<name>/`` holding ``tuning.json`` and
``tune.sqlite``, written by ``hpea tune``), the data of
:func:`hpea_analysis.study.tune.summarize_tuning`: the tuned settings beside Table 1's, the RMSE
before and after on the training and held-out scenarios, the ranking with 95 % intervals over
the repeats, the trial counts (infeasible trials by cause) and the answer to "does MPC3 win when
every controller gets the same tuning effort?". It decides nothing: the answer is the summary's.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from hpea_analysis.report.blocks import Bullets, Section, Table, Text
from hpea_analysis.report.sections.study import result_folders
from hpea_analysis.study.tune import TUNE_DB, TUNING_JSON

__all__ = ["tuning_section", "tuning_folders"]


def tuning_folders(roots=None) -> list[Path]:
    """Tuning folders (``tuning.json`` and ``tune.sqlite`` present), sorted by name."""
    return result_folders((TUNING_JSON, TUNE_DB), roots)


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


def tuning_section(ctx, folders=None):
    """Report section: the answers of every tuning run found (or how to produce one)."""
    folders = tuning_folders() if folders is None else folders
    blocks = [Text("The paper tuned every controller by hand and names global optimisation of "
                   "the controller parameters as future work. `hpea tune TUNE.toml --out "
                   "studies/NAME` (`make tune`) gives every controller the same budget of "
                   "closed-loop evaluations (optuna's TPE sampler, seeded, on Dask), on training "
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
            f"`{s['timing_rule']}`."))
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
                count_rows.append([c, r["repeat"], k["trials"], r["closed_loop_evaluations"],
                                   k["feasible"], k["infeasible_solver"], k["infeasible_bounds"],
                                   k["infeasible_timing"], k["failed"], _g(r["best_trial"]),
                                   _g(r["best_objective_mm"])])
        blocks.append(Table(["controller", "repeat", "trials", "closed-loop runs", "feasible",
                             "infeasible: solver", "infeasible: bounds", timing_head,
                             "failed", "best trial", "best training RMSE [mm]"], count_rows,
                            caption="Trials per study: every infeasible or failed trial counted"))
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
        blocks.append(Bullets([f"Does MPC3 win when every controller gets the same tuning effort? "
                               f"{s['answer']['text']}"]))
    return Section("tuning", "After equal tuning", blocks=blocks, json_files={},
                   results={"tunings": results})
