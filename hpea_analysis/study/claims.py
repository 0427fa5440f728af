"""The paper's claims, one verdict each, on the admissible identified trajectories.

Each claim of the abstract and Section 4 (the ranking, the five relative claims of
:data:`~hpea_analysis.analysis.metrics.PAPER_CLAIMS`, real-time operation, the energy remark)
gets one verdict from a fixed vocabulary, :data:`VERDICTS`, and one line of reason. Over the
admissible set (the study ``matching_set``, judged by :func:`hpea_analysis.study.judge.judge`):

* **holds**: it holds, with its size where it has one (within 10 points), on at least
  :data:`DECIDED` of the trajectories;
* **holds in direction only**: the ordering holds on at least :data:`DECIDED` of them, the size
  does not;
* **does not hold**: the ordering holds on at most ``1 - DECIDED`` of them;
* **cannot be decided**: the admissible set splits between the two, or nothing was measured.

Real-time operation is judged on the report's own runs (the 99th percentile of the calculation
time per sample against T_s, on this machine). Each controller's distance to the physical limit
over a study's cases (:func:`distance_to_limit`: RMSE / lower bound and, where the achievable
reference was computed, RMSE / achievable) is the study summary's ``distance_to_limit``.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

from hpea_analysis.analysis.metrics import PAPER_CLAIMS
from hpea_analysis.constants import MPC_NAMES, PAPER_TABLE2
from hpea_analysis.study.judge import ENERGY_CLAIMS

__all__ = ["VERDICTS", "DECIDED", "paper_claims", "distance_to_limit"]

VERDICTS = ("holds", "holds in direction only", "does not hold", "cannot be decided")
#: Share of the admissible trajectories on which a verdict must hold to be one.
DECIDED = 0.95


def _share(f: Mapping[str, Any] | None) -> float:
    return float(f["fraction"]) if f and f.get("cases") else math.nan


def _pct(x) -> str:
    return f"{x:.0f} %" if isinstance(x, (int, float)) and math.isfinite(x) else "-"


def _split(share: float, what: str, n: int) -> tuple[str, str]:
    if not math.isfinite(share):
        return "cannot be decided", f"{what}: not measured on the admissible set"
    if share >= DECIDED:
        return "holds", f"{what} on {_pct(100 * share)} of {n} admissible trajectories"
    if share <= 1 - DECIDED:
        return "does not hold", f"{what} on only {_pct(100 * share)} of {n} admissible trajectories"
    return "cannot be decided", (f"{what} on {_pct(100 * share)} of {n} admissible trajectories: the "
                                 "paper's evidence does not pin the trajectory enough to decide")


def paper_claims(judged: Mapping[str, Any] | None, realtime: Mapping[str, Mapping[str, float]] | None,
                 source: str = "") -> list[dict]:
    """One row per claim: ``claim``, ``paper``, ``ours``, ``verdict`` (of :data:`VERDICTS`),
    ``reason``, ``evidence``.

    Parameters
    ----------
    judged : mapping or None
        :func:`~hpea_analysis.study.judge.judge` over the admissible trajectories (None: not run).
    realtime : mapping or None
        Per MPC its ``Ts_ms``, ``calc_avg_ms``, ``calc_p99_ms`` on the report's runs.
    source : str
        Where ``judged`` comes from (the evidence link of the set's rows).
    """
    rows = []
    n = int(judged["cases"]) if judged else 0
    ev = source or "study matching_set"
    if judged:
        rk = judged["ranking"]
        v, why = _split(_share(rk["holds"]), "the ranking MPC3 < MPC2 < MPC1 < Linear holds", n)
        top = next(iter(rk["rankings"]), "-")
        rows.append({"claim": "ranking by RMSE: MPC3 < MPC2 < MPC1 < Linear",
                     "paper": "MPC3 < MPC2 < MPC1 < Linear",
                     "ours": f"holds on {_pct(100 * _share(rk['holds']))}; most frequent {top}",
                     "verdict": v, "reason": why, "evidence": ev})
        by_text = {c["claim"]: c for c in judged["claims"]}
    else:
        rows.append({"claim": "ranking by RMSE: MPC3 < MPC2 < MPC1 < Linear",
                     "paper": "MPC3 < MPC2 < MPC1 < Linear", "ours": "-",
                     "verdict": "cannot be decided", "reason": "the admissible set was not run", "evidence": ev})
        by_text = {}
    for cl in PAPER_CLAIMS:
        rec = by_text.get(cl.text)
        if rec is None or not rec["cases"]:
            rows.append({"claim": cl.text, "paper": f"{cl.pct:g} %", "ours": "-",
                         "verdict": "cannot be decided", "reason": "not measured on the admissible set",
                         "evidence": ev})
            continue
        d = rec["ours_pct"]
        ours = f"{d['median']:.0f} % (5-95 %: {d['p5']:.0f} to {d['p95']:.0f} %)"
        hold, order = _share(rec["holds"]), _share(rec["ordering"])
        if hold >= DECIDED:
            v, why = "holds", f"ordering and size (within 10 points) on {_pct(100 * hold)} of {n}"
        elif order >= DECIDED:
            v, why = "holds in direction only", (f"the ordering holds on {_pct(100 * order)} of {n}; the "
                                                 f"size is within 10 points of {cl.pct:g} % on "
                                                 f"{_pct(100 * _share(rec['within_10_points']))}")
        else:
            v, why = _split(order, "the ordering holds", n)
        rows.append({"claim": cl.text, "paper": f"{cl.pct:g} %", "ours": ours, "verdict": v,
                     "reason": why, "evidence": ev})
    if realtime:
        worst = max(realtime.values(), key=lambda s: s["calc_p99_ms"] / s["Ts_ms"])
        ok = all(s["calc_p99_ms"] < s["Ts_ms"] for s in realtime.values())
        paper_avg = [PAPER_TABLE2[c]["calc_avg_ms"] for c in MPC_NAMES]
        rows.append({"claim": "real-time operation of MPC1-3 at T_s = 10 ms",
                     "paper": f"mean {min(paper_avg):g}-{max(paper_avg):g} ms per sample",
                     "ours": ", ".join(f"{c.upper()} mean {s['calc_avg_ms']:.2f} ms, p99 "
                                       f"{s['calc_p99_ms']:.2f} ms" for c, s in realtime.items()),
                     "verdict": "holds" if ok else "does not hold",
                     "reason": (f"the 99th percentile per sample is below T_s for every MPC (worst "
                                f"{worst['calc_p99_ms']:.2f} of {worst['Ts_ms']:g} ms) on this machine"
                                if ok else "a 99th percentile per sample reaches T_s on this machine"),
                     "evidence": "Table 2 runs of this report (section Table 2, Performance)"})
    else:
        rows.append({"claim": "real-time operation of MPC1-3 at T_s = 10 ms", "paper": "yes", "ours": "-",
                     "verdict": "cannot be decided", "reason": "no timed runs in this report",
                     "evidence": "-"})
    for cl in ENERGY_CLAIMS:
        rec = by_text.get(cl.text)
        if rec is None or not rec["cases"]:
            rows.append({"claim": cl.text, "paper": "reduced (no figure)", "ours": "-",
                         "verdict": "cannot be decided", "reason": "not measured on the admissible set",
                         "evidence": ev})
            continue
        d = rec["ours_pct"]
        v, why = _split(_share(rec["ordering"]), "MPC3 uses less", n)
        rows.append({"claim": cl.text, "paper": "reduced (no figure)",
                     "ours": f"{d['median']:.0f} % less (5-95 %: {d['p5']:.0f} to {d['p95']:.0f} %)",
                     "verdict": v, "reason": why, "evidence": ev})
    return rows


def distance_to_limit(summary: Mapping[str, Any] | None) -> dict[str, dict]:
    """Per controller its distance to the physical limit over a study's cases, from the study
    summary's ``limits`` and ``achievable`` blocks (:mod:`hpea_analysis.study.engine`).

    Each entry: ``runs``; ``in_scope`` (runs off the end stops, where the bound holds),
    ``median_rmse_over_bound``, ``min_rmse_over_bound``; ``with_achievable`` (runs whose case
    has an achievable reference), ``median_rmse_over_achievable``,
    ``min_rmse_over_achievable``. A figure not computed is NaN (0 runs counted).
    """
    lim = ((summary or {}).get("limits") or {}).get("per_controller") or {}
    ach = ((summary or {}).get("achievable") or {}).get("per_controller") or {}
    out = {}
    for c in [*lim, *(c for c in ach if c not in lim)]:
        lb, ac = lim.get(c, {}), ach.get(c, {})
        out[c] = {"runs": int(lb.get("runs", ac.get("runs", 0))),
                  "in_scope": int(lb.get("in_scope", 0)),
                  "median_rmse_over_bound": float(lb.get("median_rmse_over_bound", math.nan)),
                  "min_rmse_over_bound": float(lb.get("min_rmse_over_bound", math.nan)),
                  "with_achievable": int(ac.get("with_achievable", 0)),
                  "median_rmse_over_achievable": float(ac.get("median_rmse_over_achievable", math.nan)),
                  "min_rmse_over_achievable": float(ac.get("min_rmse_over_achievable", math.nan))}
    return out
