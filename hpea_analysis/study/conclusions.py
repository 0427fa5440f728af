""""Do the paper's conclusions hold?": one verdict per claim and per setting, as data.

Rows: the paper's ranking (MPC3 < MPC2 < MPC1 < linear by RMSE), "MPC3 has the best position
tracking", each abstract claim (:data:`hpea_analysis.analysis.metrics.PAPER_CLAIMS`) and the
energy claim (:data:`hpea_analysis.study.judge.ENERGY_CLAIMS`: air consumed, F_e's positive
mechanical work). Columns (:data:`COLUMNS`): the paper scenario (the report's four Table 2
runs), the identified trajectory's matching set (every case of the study ``matching_set``: the
trajectories whose linear run matches the paper's Table 2 figures), the trajectory family (every
case of the study ``trajectory_family``), its saturation region
(:mod:`hpea_analysis.study.region`), uncertainty (the study ``monte_carlo``, else
``small``) and equal tuning (a tuning summary of :func:`hpea_analysis.study.tune.summarize_tuning`:
the mean held-out RMSE of each repeat; it has no forces or air, so those claims are "not
measured" there).

Each cell is a verdict with its figure. One case (the paper scenario): "holds" or "does not
hold", with our reduction against the paper's (a claim with a percentage holds when the
ordering holds and our reduction is within 10 points of the paper's, as
:func:`~hpea_analysis.analysis.metrics.claims_table` judges). Several cases: "holds in x %
[lo - hi %]" with the Wilson 95 % interval, the median reduction and how often the ordering
alone holds. A column without its input says "not run" and why; a claim the input cannot judge
says "not measured".
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

from hpea_analysis.analysis.metrics import PAPER_CLAIMS
from hpea_analysis.study.judge import ENERGY_CLAIMS, judge, ranking_text

__all__ = ["COLUMNS", "conclusions", "tuning_cases", "paper_case", "cell_text"]

#: (key, title) of the columns, in order.
COLUMNS = (
    ("paper", "at the paper scenario"),
    ("identified", "on the identified trajectories (matching set)"),
    ("family", "across the trajectory family"),
    ("region", "family: saturation region"),
    ("uncertainty", "under uncertainty"),
    ("tuning", "after equal tuning"),
)
RANKING_ROW = "ranking MPC3 < MPC2 < MPC1 < Linear by RMSE"
BEST_ROW = "MPC3 has the best position tracking (lowest RMSE)"


def paper_case(summaries: Mapping[str, Mapping[str, Any]], runs: Mapping[str, Any] | None = None) -> dict:
    """One case from the report's paper-scenario runs: per controller the Table 2 figures of
    :func:`hpea_analysis.analysis.metrics.summary` (``summaries``), ``air_g`` (its
    ``air_mass_g``: valves 1 and 3, as a study row's) and, from ``runs`` (the
    :class:`~hpea_analysis.sim.loop.ClosedLoopResult` of each), ``work_pos_fe_J`` as a study row
    computes it (:func:`hpea_analysis.study.run.mechanical_work_J`). Nothing is rerun."""
    from hpea_analysis.study.run import mechanical_work_J

    out = {}
    for c, s in summaries.items():
        d = {k: s[k] for k in ("rmse_mm", "mean_abs_fp_N", "mean_abs_fe_N") if k in s}
        if "air_mass_g" in s:
            d["air_g"] = s["air_mass_g"]
        if runs is not None and c in runs:
            r = runs[c]
            d["work_pos_fe_J"] = mechanical_work_J(r.F_e, r.v, r.dt_plant)[0]
        out[c] = d
    return out


def tuning_cases(tuning: Mapping[str, Any]) -> list[dict]:
    """One case per repeat of a tuning summary: per controller ``rmse_mm`` = the repeat's mean
    held-out RMSE after tuning (a repeat some controller lacks, or whose figure is not finite,
    is left out)."""
    ctrls = list(tuning["controllers"])
    per = tuning["per_controller"]
    out = []
    for r in range(int(tuning["repeats"])):
        case = {}
        for c in ctrls:
            reps = per[c]["repeats"]
            after = reps[r]["after"] if r < len(reps) else None
            v = after["heldout"]["mean_rmse_mm"] if after else None
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                break
            case[c] = {"rmse_mm": float(v)}
        else:
            out.append(case)
    return out


def _pct(x) -> str:
    return f"{100 * x:.0f} %" if isinstance(x, (int, float)) and math.isfinite(x) else "-"


def _ci(ci) -> str:
    return f"[{_pct(ci[0])} - {_pct(ci[1])}]"


def _red(x) -> str:
    """A signed reduction 1 - MPC3/other in percent ('+21 %'; negative: MPC3's figure is higher)."""
    return f"{x:+.0f} %" if math.isfinite(x) else "-"


def _claim_cell(cl: Mapping[str, Any]) -> dict[str, Any]:
    n = cl["cases"]
    paper = "" if cl["paper_pct"] is None else f"paper {cl['paper_pct']:+g} %"
    if n == 0:
        return {"verdict": "not measured", "figure": "not among this input's figures", "cases": 0,
                "fraction": None, "ci95": None}
    h = cl["holds"]
    d = cl["ours_pct"]
    if n == 1:
        ok = h["count"] == 1
        fig = f"reduction {_red(d['median'])}" + (f" ({paper})" if paper else "")
        if not ok and cl["paper_pct"] is not None and cl["ordering"]["count"] == 1:
            fig += "; the ordering holds, the size does not"
        return {"verdict": "holds" if ok else "does not hold", "figure": fig, "cases": 1,
                "fraction": h["fraction"], "ci95": None}
    fig = (f"median reduction {_red(d['median'])} (5-95 %: {_red(d['p5'])} to {_red(d['p95'])}"
           + (f"; {paper})" if paper else ")"))
    if cl["paper_pct"] is not None:
        fig += f"; ordering in {_pct(cl['ordering']['fraction'])} {_ci(cl['ordering']['ci95'])}"
    return {"verdict": f"holds in {_pct(h['fraction'])} {_ci(h['ci95'])}", "figure": fig + f"; n = {n}",
            "cases": n, "fraction": h["fraction"], "ci95": h["ci95"]}


def _ranking_cell(j: Mapping[str, Any]) -> dict[str, Any]:
    h = j["ranking"]["holds"]
    n = h["cases"]
    if n == 0:
        return {"verdict": "not measured", "figure": "no case", "cases": 0, "fraction": None, "ci95": None}
    ranks = j["ranking"]["rankings"]
    top, k = next(iter(ranks.items()))
    if n == 1:
        return {"verdict": "holds" if h["count"] else "does not hold", "figure": f"ours {top}",
                "cases": 1, "fraction": h["fraction"], "ci95": None}
    return {"verdict": f"holds in {_pct(h['fraction'])} {_ci(h['ci95'])}",
            "figure": f"most frequent {top} ({k} of {n}); n = {n}", "cases": n,
            "fraction": h["fraction"], "ci95": h["ci95"]}


def _best_cell(j: Mapping[str, Any]) -> dict[str, Any]:
    f = j["ranking"]["first"].get("mpc3")
    if f is None or f["cases"] == 0:
        return {"verdict": "not measured", "figure": "no MPC3 or no case", "cases": 0, "fraction": None,
                "ci95": None}
    n = f["cases"]
    firsts = {c: r["count"] for c, r in j["ranking"]["first"].items() if r["count"]}
    who = ", ".join(f"{c} {k}" for c, k in sorted(firsts.items(), key=lambda kv: -kv[1]))
    if n == 1:
        return {"verdict": "holds" if f["count"] else "does not hold", "figure": f"first: {who}",
                "cases": 1, "fraction": f["fraction"], "ci95": None}
    return {"verdict": f"holds in {_pct(f['fraction'])} {_ci(f['ci95'])}",
            "figure": f"first (cases): {who}; n = {n}", "cases": n, "fraction": f["fraction"],
            "ci95": f["ci95"]}


def cell_text(cell: Mapping[str, Any]) -> str:
    """``"verdict: figure"`` (or the verdict alone)."""
    return f"{cell['verdict']}: {cell['figure']}" if cell.get("figure") else cell["verdict"]


def conclusions(inputs: Mapping[str, Any], controllers: Sequence[str]) -> dict[str, Any]:
    """The consolidated table.

    Parameters
    ----------
    inputs : mapping
        Per column key of :data:`COLUMNS`, either ``{"cases": [case, ...], "source": str}``
        (each case ``{controller: figures}``, judged here by
        :func:`~hpea_analysis.study.judge.judge`), or ``{"judged": judge output, "source": str}``,
        or ``{"missing": reason, "verdict": word}`` (default word "not run"). A column not
        given is "not run".
    controllers : sequence of str
        The controllers compared (the paper's four).

    Returns
    -------
    dict
        ``columns`` (key, title, source or reason), ``rows``: per claim ``claim``,
        ``measured`` and ``cells`` (per column key: ``verdict``, ``figure``, ``cases``,
        ``fraction``, ``ci95``), and ``judged`` (per column the judge output, for figures).
    """
    ctrls = list(controllers)
    judged: dict[str, Any] = {}
    cols = []
    for key, title in COLUMNS:
        inp = inputs.get(key) or {"missing": "not run"}
        if "missing" in inp:
            cols.append({"key": key, "title": title, "source": inp.get("source", ""),
                         "missing": inp["missing"], "verdict": inp.get("verdict", "not run")})
            continue
        if "judged" in inp:
            j = inp["judged"]
        else:
            j = judge(inp["cases"], [c for c in ctrls if all(c in cs for cs in inp["cases"])])
        judged[key] = j
        cols.append({"key": key, "title": title, "source": inp.get("source", ""), "missing": ""})

    def missing_cell(col):
        return {"verdict": col["verdict"], "figure": col["missing"], "cases": 0, "fraction": None, "ci95": None}

    rows = []
    rows.append({"claim": RANKING_ROW, "measured": "position RMSE [mm]",
                 "cells": {c["key"]: (missing_cell(c) if c["missing"] else _ranking_cell(judged[c["key"]]))
                           for c in cols}})
    rows.append({"claim": BEST_ROW, "measured": "position RMSE [mm]",
                 "cells": {c["key"]: (missing_cell(c) if c["missing"] else _best_cell(judged[c["key"]]))
                           for c in cols}})
    texts = [cl["claim"] for j in judged.values() for cl in j["claims"]]
    for text in [cl.text for cl in PAPER_CLAIMS] + [cl.text for cl in ENERGY_CLAIMS]:
        if texts and text not in texts:
            continue
        cells, measured = {}, ""
        for c in cols:
            if c["missing"]:
                cells[c["key"]] = missing_cell(c)
                continue
            rec = next((cl for cl in judged[c["key"]]["claims"] if cl["claim"] == text), None)
            if rec is None:
                cells[c["key"]] = {"verdict": "not measured", "figure": "a controller is missing",
                                   "cases": 0, "fraction": None, "ci95": None}
                continue
            measured = rec["measured"]
            cells[c["key"]] = _claim_cell(rec)
        rows.append({"claim": text, "measured": measured, "cells": cells})
    return {"columns": cols, "rows": rows, "judged": judged,
            "ranking_text": {k: ranking_text(j["ranking"]["order"]) for k, j in judged.items()}}
