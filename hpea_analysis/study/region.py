"""The saturation region of a study: the cases in which every controller saturates both actuators.

The paper says its trajectory "led to multiple saturations of the valve commands and electric
actuator force (at 1 and 30 N)". A case belongs to the region when *every* controller of the
study shows at least :data:`~hpea_analysis.analysis.identify.MIN_SATURATION_EVENTS` valve
saturation events (a valve command reaching 1) and as many F_e saturation events (F_e reaching
+-F_e,max) in its row (``valve_saturation_events``, ``fe_saturation_events``,
:mod:`hpea_analysis.study.run`). Over the region: how many cases, each varying factor's range,
each controller's median RMSE, the ranking by those medians, and the paper's ranking and claims
judged case by case (:func:`hpea_analysis.study.judge.judge`), beside the paper's Table 2.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from hpea_analysis.analysis.identify import MIN_SATURATION_EVENTS
from hpea_analysis.constants import PAPER_TABLE2
from hpea_analysis.study.cases import case_factors, varying_factors
from hpea_analysis.study.judge import judge

__all__ = ["saturation_region", "in_region"]


def in_region(case: Mapping[str, dict], controllers: Sequence[str], min_events: int = MIN_SATURATION_EVENTS) -> bool:
    """Every controller of ``case`` has at least ``min_events`` valve and F_e saturation events."""
    return all(case[c]["row"].get("valve_saturation_events", 0) >= min_events
               and case[c]["row"].get("fe_saturation_events", 0) >= min_events for c in controllers)


def saturation_region(cases: Mapping[int, Mapping[str, dict]], controllers: Sequence[str],
                      min_events: int = MIN_SATURATION_EVENTS) -> dict[str, Any]:
    """The region of ``cases`` (complete cases, ``{case: {controller: stored row}}``) where every
    controller saturates the valves and F_e at least ``min_events`` times each.

    Returns
    -------
    dict
        ``min_events``, ``cases_total``, ``cases`` (in the region), ``cases_per_controller``
        (the cases where that controller alone saturates both as required), ``case_ids``,
        ``factor_ranges`` (per factor varying over all cases: ``[min, max]`` over the region),
        ``rmse_median_mm`` and ``rmse_mm`` (distribution) per controller, ``ranking_by_median``
        (best first), ``paper_rmse_mm`` (Table 2), ``judged`` (:func:`~hpea_analysis.study.judge.judge`
        over the region's cases).
    """
    ctrls = list(controllers)
    hit = {i: cs for i, cs in cases.items() if in_region(cs, ctrls, min_events)}
    varying, _ = varying_factors(cases)
    ranges = {}
    for f in varying:
        v = [case_factors(cs)[f] for cs in hit.values()]
        ranges[f] = [float(min(v)), float(max(v))] if v else None
    med = {c: (float(np.median([cs[c]["row"]["rmse_mm"] for cs in hit.values()])) if hit else float("nan"))
           for c in ctrls}
    rank = sorted(ctrls, key=lambda c: med[c]) if hit else []
    judged = judge([{c: cs[c]["row"] for c in ctrls} for cs in hit.values()], ctrls)
    alone = {c: sum(1 for cs in cases.values() if in_region(cs, [c], min_events)) for c in ctrls}
    return {"min_events": int(min_events), "cases_total": len(cases), "cases": len(hit),
            "cases_per_controller": alone,
            "case_ids": sorted(hit), "factor_ranges": ranges, "rmse_median_mm": med,
            "ranking_by_median": rank,
            "paper_rmse_mm": {c: PAPER_TABLE2[c]["rmse_mm"] for c in ctrls if c in PAPER_TABLE2},
            "judged": judged}
