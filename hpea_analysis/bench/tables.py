"""Rows of text of a bench document, shared by ``hpea bench``'s printout and the report's
performance section: the goals with their verdicts and each peer's agreement with ours."""

from __future__ import annotations

import math

from hpea_analysis.bench.goals import evaluate_goals
from hpea_analysis.bench.names import LABEL, MPCS

__all__ = ["fmt_figure", "goals_table_rows", "AGREEMENT_COLUMNS", "peer_agreement_rows"]


def fmt_figure(v, nd=3):
    if v is None:
        return "n/a"
    if isinstance(v, str):
        return v
    v = float(v)
    if not math.isfinite(v):
        return "n/a"
    return f"{v:.{nd}g}"


def goals_table_rows(doc: dict) -> list[list]:
    return [[g["goal"], f"{g['sense']} {g['limit']:g} {g['unit']}", fmt_figure(g["measured"]), g["verdict"]]
            for g in doc.get("goals", evaluate_goals(doc))]



AGREEMENT_COLUMNS = ["controller", "peer", "compared", "max |u0 diff| (scaled)", "tolerance",
                     "disagreements", "of which peer costlier or infeasible",
                     "max (J_ours - J_peer) rel", "peer cheaper, within our certified gap",
                     "peer cheaper beyond it", "peer failures", "agrees"]


def peer_agreement_rows(doc: dict) -> list[list]:
    rows = []
    for name in MPCS:
        r = doc.get("controllers", {}).get(name)
        if r is None:
            continue
        for p, pr in r.get("peers", {}).items():
            rows.append([LABEL[name], p, pr["compared"], f"{pr['max_first_input_diff']:.2e}",
                         f"{pr['tolerance']:g}", pr["disagreements"], pr["peer_worse"],
                         f"{pr['max_cost_gap_rel']:.1e}", pr.get("peer_cheaper_within_gap", 0),
                         pr["peer_better"],
                         ", ".join(f"{k}: {v}" for k, v in pr["failures"].items()) or "none",
                         "yes" if pr["agrees"] else "NO"])
    return rows
