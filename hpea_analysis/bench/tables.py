"""Rows of text of a bench document, shared by ``hpea bench``'s printout and the report's
performance section: the goals with their verdicts, each peer's agreement with ours, the QP
backends' agreement with each other, the per-sample time against N_p, the study throughput."""

from __future__ import annotations

import math

from hpea_analysis.bench.goals import evaluate_goals
from hpea_analysis.bench.names import LABEL, MPCS
from hpea_analysis.formatting import fmt_figure as _fmt

__all__ = ["fmt_figure", "GOAL_COLUMNS", "goals_table_rows", "AGREEMENT_COLUMNS", "peer_agreement_rows",
           "BACKEND_AGREEMENT_COLUMNS", "backend_agreement_rows", "NP_GROWTH_COLUMNS", "np_growth_rows",
           "STUDY_THROUGHPUT_COLUMNS", "study_throughput_rows"]


def fmt_figure(v) -> str:
    """A figure of a bench table: :func:`hpea_analysis.formatting.fmt_figure`, with ``"n/a"``
    for a figure not measured (None or not finite); text as it is."""
    return v if isinstance(v, str) else _fmt(v, missing="n/a")


GOAL_COLUMNS = ["goal", "limit", "measured", "verdict", "issue"]


def goals_table_rows(doc: dict) -> list[list]:
    """One row per goal under :data:`GOAL_COLUMNS` (the measured figure with its note, e.g. the
    backend it is of); the document's own verdicts when it has them."""
    rows = []
    for g in doc.get("goals", evaluate_goals(doc)):
        m = fmt_figure(g["measured"])
        if g.get("note") and m != "n/a":
            m = f"{m} ({g['note']})"
        rows.append([g["goal"], f"{g['sense']} {g['limit']:g} {g['unit']}", m, g["verdict"], g.get("issue", 7)])
    return rows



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


BACKEND_AGREEMENT_COLUMNS = ["controller", "replayed samples", "both certified", "refused (by backend)",
                             "answers beyond bounds (by backend)", "max |u0 diff| (scaled)",
                             "max diff / certified tol", "not certified to agree"]


def backend_agreement_rows(doc: dict) -> list[list]:
    """One row per MPC with a backend agreement record (``bench.agreement``)."""
    rows = []
    for name in MPCS:
        a = doc.get("controllers", {}).get(name, {}).get("agreement")
        if a is None:
            continue
        ref = "; ".join(f"{b}: " + (", ".join(f"{k} {v}" for k, v in r.items()) or "0")
                        for b, r in a["refused"].items())
        bnd = ", ".join(f"{b}: {v}" for b, v in a["bound_violations"].items())
        rows.append([LABEL[name], a["samples"], a["both_certified"], ref, bnd,
                     f"{a['max_first_input_diff']:.2e}", f"{a['max_ratio_to_certified_tol']:.2g}",
                     a["disagreements"]])
    return rows


NP_GROWTH_COLUMNS = ["controller", "N_p", "samples", "median [us]", "p99 [us]", "mean [us]",
                     "x median at N_p = 15", "solver failures", "fallbacks"]


def np_growth_rows(doc: dict) -> list[list]:
    """One row per (MPC, horizon) of the document's ``np_growth`` (``bench.horizon``)."""
    rows = []
    for name, g in doc.get("np_growth", {}).get("controllers", {}).items():
        base = {r["N_p"]: r["median_us"] for r in g["rows"]}.get(15)
        for r in g["rows"]:
            rel = r["median_us"] / base if base else math.nan
            rows.append([LABEL.get(name, name), r["N_p"], r["n_samples"], fmt_figure(r["median_us"]),
                         fmt_figure(r["p99_us"]), fmt_figure(r["mean_us"]), fmt_figure(rel),
                         r["solver_failures"], r["fallbacks"]])
    return rows


STUDY_THROUGHPUT_COLUMNS = ["workers", "cluster workers", "workers that ran tasks",
                            "runs (all rounds)", "wall [s] (median round)", "runs/s (median round)",
                            "runs/s (each round)", "lost and retried", "errors"]


def study_throughput_rows(doc: dict) -> list[list]:
    """One row per worker count of the document's ``study_throughput``."""
    st = doc.get("study_throughput")
    if not st:
        return []
    return [[n, w["cluster_workers"], w["workers_used"], f"{w['computed']} of {w['planned']}",
             fmt_figure(w["wall_s"]), fmt_figure(w["runs_per_s"]),
             ", ".join(fmt_figure(x) for x in w.get("runs_per_s_rounds", [w["runs_per_s"]])), w["lost_retried"],
             w["task_errors"] + w["run_errors"]] for n, w in st["by_workers"].items()]
