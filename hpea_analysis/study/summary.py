"""The summary of a study: distributions per controller, rankings and the paper's claims, as data.

Per controller, every figure of :data:`hpea_analysis.study.run.ROW_FIGURES` as median, 5 % and
95 % quantiles, mean and count over its completed runs. Over the *complete cases* (every
controller of the study finished the case without error) each case is judged as the paper
would: who ranks first by RMSE, whether the paper's ranking holds (MPC3 < MPC2 < MPC1 < linear
by RMSE, restricted to the study's controllers), whether each abstract claim
(:data:`hpea_analysis.analysis.metrics.PAPER_CLAIMS`, :func:`~hpea_analysis.analysis.metrics.claims_table`)
holds, and the probability that MPC3 beats each other controller with a Wilson 95 % interval.
Failures are counted, never dropped silently: runs with an error, incomplete runs, solver
failures and fallbacks.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from hpea_analysis.analysis.metrics import PAPER_CLAIMS, claims_table, ranking
from hpea_analysis.constants import CONTROLLER_NAMES
from hpea_analysis.files import write_json
from hpea_analysis.study.run import ENERGY_NOTE, ROW_FIGURES

__all__ = ["summarize", "write_summary", "wilson_interval", "PAPER_RANKING", "WILSON_Z", "N_WORST"]

#: The paper's ranking by RMSE, best first (Table 2).
PAPER_RANKING = ("mpc3", "mpc2", "mpc1", "linear")
#: Normal quantile of a two-sided 95 % interval.
WILSON_Z = 1.959963984540054
#: Worst cases listed per controller.
N_WORST = 3


def wilson_interval(k: int, n: int, z: float = WILSON_Z) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n (NaN, NaN when n = 0)."""
    if n == 0:
        return float("nan"), float("nan")
    p = k / n
    d = 1.0 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (0.0 if k == 0 else max(0.0, c - h)), (1.0 if k == n else min(1.0, c + h))


def _dist(values) -> dict[str, float]:
    a = np.asarray([v for v in values if isinstance(v, (int, float)) and math.isfinite(v)], dtype=float)
    if a.size == 0:
        return {"n": 0, "median": float("nan"), "p5": float("nan"), "p95": float("nan"), "mean": float("nan")}
    return {"n": int(a.size), "median": float(np.median(a)), "p5": float(np.percentile(a, 5)),
            "p95": float(np.percentile(a, 95)), "mean": float(np.mean(a))}


def _ok(r) -> bool:
    return bool(r["row"].get("completed")) and not r["row"].get("error")


def summarize(spec, rows: list[dict]) -> dict[str, Any]:
    """The summary of a study's stored ``rows`` (:meth:`StudyStore.rows`) as JSON-able data."""
    ctrls = list(spec.controllers)
    per: dict[str, Any] = {}
    for c in ctrls:
        mine = [r for r in rows if r["controller"] == c]
        good = [r for r in mine if _ok(r)]
        per[c] = {
            "runs": len(mine), "completed": len(good),
            "errors": sum(1 for r in mine if r["row"].get("error")),
            "incomplete": sum(1 for r in mine if not r["row"].get("completed")),
            "solver_failures": int(sum(r["row"].get("solver_failures", 0) for r in mine)),
            "fallbacks": int(sum(r["row"].get("fallbacks", 0) for r in mine)),
            "figures": {k: _dist(r["row"].get(k) for r in good) for k in ROW_FIGURES},
            "segment_rmse_mm": {lab: _dist(r["row"]["segment_rmse_mm"].get(lab) for r in good)
                                for lab in (good[0]["row"]["segment_rmse_mm"] if good else {})},
            "worst_rmse": [{"case": r["case"], "rmse_mm": r["row"]["rmse_mm"], "factors": r["factors"]}
                           for r in sorted(good, key=lambda r: -r["row"]["rmse_mm"])[:N_WORST]],
        }
    by_case: dict[int, dict[str, dict]] = {}
    for r in rows:
        by_case.setdefault(r["case"], {})[r["controller"]] = r
    complete = {i: cs for i, cs in sorted(by_case.items())
                if all(c in cs and _ok(cs[c]) for c in ctrls)}
    n = len(complete)
    first = {c: 0 for c in ctrls}
    order = [c for c in PAPER_RANKING if c in ctrls]
    paper_order = 0
    claim_hits = {cl.text: {"ordering": 0, "within_10": 0, "ours": []} for cl in PAPER_CLAIMS
                  if cl.subject in ctrls and cl.other in ctrls}
    beats = {o: 0 for o in ctrls if o != "mpc3"} if "mpc3" in ctrls else {}
    for cs in complete.values():
        summ = {c: cs[c]["row"] for c in ctrls}
        rk = ranking(summ, "rmse_mm")
        first[rk[0]] += 1
        if [c for c in rk if c in order] == order and len(order) >= 2:
            paper_order += 1
        for ct in claims_table(summ):
            if ct["claim"] in claim_hits:
                h = claim_hits[ct["claim"]]
                h["ordering"] += int(ct["ordering_holds"])
                h["within_10"] += int(ct["within_10_points"])
                h["ours"].append(ct["ours_pct"])
        for o in beats:
            beats[o] += int(summ["mpc3"]["rmse_mm"] < summ[o]["rmse_mm"])
    claims = []
    for cl in PAPER_CLAIMS:
        if cl.text not in claim_hits:
            continue
        h = claim_hits[cl.text]
        lo, hi = wilson_interval(h["ordering"], n)
        claims.append({"claim": cl.text, "metric": cl.metric, "subject": cl.subject, "other": cl.other,
                       "paper_pct": cl.pct, "cases": n,
                       "ordering_holds_fraction": h["ordering"] / n if n else float("nan"),
                       "ordering_holds_ci95": [lo, hi],
                       "within_10_points_fraction": h["within_10"] / n if n else float("nan"),
                       "ours_pct": _dist(h["ours"])})
    lo, hi = wilson_interval(paper_order, n)
    return {
        "study": spec.name, "description": spec.description, "seed": spec.seed,
        "controllers": ctrls, "factors": [f.to_dict() for f in spec.factors],
        "noise": spec.noise.to_dict(), "scenario": spec.scenario.name,
        "cases_planned": len(by_case) if by_case else 0, "complete_cases": n,
        "rows": len(rows), "energy_note": ENERGY_NOTE,
        "per_controller": per,
        "rank_first_fraction": {c: (first[c] / n if n else float("nan")) for c in ctrls},
        "paper_ranking": {"order": order, "holds_fraction": paper_order / n if n else float("nan"),
                          "ci95": [lo, hi]},
        "mpc3_beats": {o: {"fraction": k / n if n else float("nan"),
                           "ci95": list(wilson_interval(k, n))} for o, k in beats.items()},
        "claims": claims,
        "paper_controllers": list(CONTROLLER_NAMES),
    }


def write_summary(spec, rows: list[dict], path: str | Path) -> dict[str, Any]:
    """:func:`summarize` written as JSON to ``path``; returns the summary."""
    s = summarize(spec, rows)
    write_json(Path(path), s)
    return s
