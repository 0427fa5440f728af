"""Judging cases as the paper would: its ranking, each abstract claim, "reduced energy consumption".

A *case* here is a mapping ``{controller: figures}`` (the figures of one row of a study, of the
report's paper-scenario run, or of one tuning repeat). :func:`judge` counts over a list of
cases how often

* the paper's ranking holds (MPC3 < MPC2 < MPC1 < linear by RMSE, :data:`PAPER_RANKING`,
  restricted to the controllers present) and who ranks first;
* MPC3's RMSE is below each other controller's;
* each claim holds: the abstract's relative claims
  (:data:`hpea_analysis.analysis.metrics.PAPER_CLAIMS`: a reduction of ``pct`` %, judged as the
  claimed ordering *and* our reduction within 10 points of the paper's, as
  :func:`~hpea_analysis.analysis.metrics.claims_table` does), and the energy claim of Section 4
  (:data:`ENERGY_CLAIMS`, no percentage: judged by its ordering alone).

Each fraction comes with its Wilson 95 % interval. A claim whose figures a case lacks (a tuning
repeat has only RMSEs) is not counted for that case; with no case at all it is "not measured".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from hpea_analysis.analysis.metrics import PAPER_CLAIMS, relative_reduction_pct

__all__ = ["judge", "wilson_interval", "distribution", "EnergyClaim", "ENERGY_CLAIMS", "PAPER_RANKING",
           "WILSON_Z", "WITHIN_POINTS", "METRIC_LABELS", "ranking_text"]

#: The paper's ranking by RMSE, best first (Table 2).
PAPER_RANKING = ("mpc3", "mpc2", "mpc1", "linear")
#: Normal quantile of a two-sided 95 % interval.
WILSON_Z = 1.959963984540054
#: A reduction "agrees in size" with the paper's when within this many percentage points
#: (the tolerance of :func:`hpea_analysis.analysis.metrics.claims_table`).
WITHIN_POINTS = 10.0


@dataclass(frozen=True)
class EnergyClaim:
    """Section 4: "These force reductions have the benefits of reducing the energy consumption"
    (MPC3 against the linear benchmark). The paper gives no figure, so the claim is judged by its
    ordering only, on what the study rows measure (``measured``)."""

    metric: str
    subject: str
    other: str
    text: str
    measured: str


#: The energy claim, on the two figures a row has (the motor's electric input energy is not
#: computable: :data:`hpea_analysis.study.run.ENERGY_NOTE`).
ENERGY_CLAIMS = (
    EnergyClaim("air_g", "mpc3", "linear",
                "reduced energy consumption (air): MPC3 consumes less air than Linear",
                "air taken from the supply through valves 1 and 3 [g]"),
    EnergyClaim("work_pos_fe_J", "mpc3", "linear",
                "reduced energy consumption (electric): MPC3's F_e does less work than Linear's",
                "positive mechanical work of F_e, sum max(F_e v, 0) dt [J]; the motor's electric "
                "input (copper loss) needs constants the paper does not give"),
)


#: What a claim's metric measures (the abstract's claims).
METRIC_LABELS = {"rmse_mm": "position RMSE [mm]", "mean_abs_fe_N": "mean |F_e| [N]",
                 "mean_abs_fp_N": "mean |F_p| [N]"}


def wilson_interval(k: int, n: int, z: float = WILSON_Z) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n (NaN, NaN when n = 0), at the
    two-sided confidence level of the normal quantile ``z`` (scipy's ``binomtest``)."""
    if n == 0:
        return float("nan"), float("nan")
    from scipy.stats import binomtest, norm

    ci = binomtest(int(k), int(n)).proportion_ci(float(2.0 * norm.cdf(z) - 1.0), method="wilson")
    return float(ci.low), float(ci.high)


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def distribution(values) -> dict[str, float]:
    """Median, 5 % and 95 % quantiles, mean and count of the finite ``values``."""
    a = np.asarray([v for v in values if _finite(v)], dtype=float)
    if a.size == 0:
        return {"n": 0, "median": float("nan"), "p5": float("nan"), "p95": float("nan"), "mean": float("nan")}
    return {"n": int(a.size), "median": float(np.median(a)), "p5": float(np.percentile(a, 5)),
            "p95": float(np.percentile(a, 95)), "mean": float(np.mean(a))}


def _fraction(k: int, n: int) -> dict[str, Any]:
    return {"cases": n, "count": k, "fraction": k / n if n else float("nan"),
            "ci95": list(wilson_interval(k, n))}


def ranking_text(order: Sequence[str]) -> str:
    """``"mpc3 < mpc2 < ..."``."""
    return " < ".join(order)


def judge(cases: Sequence[Mapping[str, Mapping[str, float]]], controllers: Sequence[str]) -> dict[str, Any]:
    """Count over ``cases`` how often the paper's ranking, MPC3's wins and each claim hold.

    Parameters
    ----------
    cases : sequence of mappings
        One ``{controller: figures}`` per case; the figures hold ``rmse_mm`` and whichever
        claim metrics were measured.
    controllers : sequence of str
        The controllers compared (every case must have each of them).

    Returns
    -------
    dict
        ``ranking`` (``order``, the paper's restricted to ``controllers``; ``holds`` a
        fraction record ``{cases, count, fraction, ci95}``; ``rank_first`` per controller (``first``: as fraction records);
        ``rankings`` the count of each observed ranking), ``mpc3_beats`` (per other controller a
        fraction record) and ``claims`` (one record per claim of
        :data:`~hpea_analysis.analysis.metrics.PAPER_CLAIMS` and :data:`ENERGY_CLAIMS` whose two
        controllers are present: ``holds`` (ordering and, for a claim with a percentage, within
        :data:`WITHIN_POINTS` of it), ``ordering``, ``within_10_points`` (None without a
        percentage), ``ours_pct`` the distribution of our reductions).
    """
    ctrls = list(controllers)
    order = [c for c in PAPER_RANKING if c in ctrls]
    n_rank = 0
    rank_hits = 0
    first = {c: 0 for c in ctrls}
    seen: dict[str, int] = {}
    beats = {o: [0, 0] for o in ctrls if o != "mpc3"} if "mpc3" in ctrls else {}
    for cs in cases:
        vals = {c: cs[c].get("rmse_mm") for c in ctrls}
        if not all(_finite(v) for v in vals.values()):
            continue
        n_rank += 1
        rk = sorted(ctrls, key=lambda c: vals[c])
        first[rk[0]] += 1
        seen[ranking_text(rk)] = seen.get(ranking_text(rk), 0) + 1
        rank_hits += int([c for c in rk if c in order] == order)
        for o in beats:
            beats[o][0] += int(vals["mpc3"] < vals[o])
            beats[o][1] += 1
    ranking = {"order": order, "holds": _fraction(rank_hits, n_rank) if len(order) >= 2 else _fraction(0, 0),
               "rank_first": {c: (first[c] / n_rank if n_rank else float("nan")) for c in ctrls},
               "first": {c: _fraction(first[c], n_rank) for c in ctrls},
               "rankings": dict(sorted(seen.items(), key=lambda kv: -kv[1]))}
    claims = []
    for cl in (*PAPER_CLAIMS, *ENERGY_CLAIMS):
        if cl.subject not in ctrls or cl.other not in ctrls:
            continue
        pct = getattr(cl, "pct", None)
        ours = []
        for cs in cases:
            a, b = cs[cl.subject].get(cl.metric), cs[cl.other].get(cl.metric)
            if _finite(a) and _finite(b) and b != 0:
                ours.append(relative_reduction_pct(a, b))
        n = len(ours)
        order_k = sum(1 for x in ours if x > 0)
        if pct is None:
            hold_k, within = order_k, None
        else:
            within_k = sum(1 for x in ours if abs(x - pct) <= WITHIN_POINTS)
            hold_k = sum(1 for x in ours if x > 0 and abs(x - pct) <= WITHIN_POINTS)
            within = _fraction(within_k, n)
        claims.append({"claim": cl.text, "metric": cl.metric, "subject": cl.subject, "other": cl.other,
                       "paper_pct": pct, "cases": n,
                       "measured": getattr(cl, "measured", None) or METRIC_LABELS.get(cl.metric, cl.metric),
                       "holds": _fraction(hold_k, n), "ordering": _fraction(order_k, n),
                       "within_10_points": within, "ours_pct": distribution(ours)})
    return {"cases": len(cases), "ranking": ranking,
            "mpc3_beats": {o: _fraction(k, m) for o, (k, m) in beats.items()}, "claims": claims}
