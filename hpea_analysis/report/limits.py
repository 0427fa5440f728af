"""The physical limit of the report's scenario, shared by the Table 2 and physical-limit sections.

The certified lower bound of the report's scenario is computed once per report (seconds); the
achievable reference (minutes of trajectory optimisation) is read from the shipped records of
:mod:`hpea_analysis.analysis.physical_limit` when one was computed for exactly this scenario
and plant, else reported missing with the command that makes it.
"""

from __future__ import annotations

import math

from hpea_analysis.analysis.limits import lower_bound
from hpea_analysis.analysis.physical_limit import distance, load_records, scenario_digest
from hpea_analysis.report.runs import report_scenario

__all__ = ["report_limit", "WALL_CLOCK_FIELDS", "figures_only"]

#: Wall-clock fields of the bound and achievable records (kept out of the deterministic results).
WALL_CLOCK_FIELDS = ("solve_s", "build_s")


def figures_only(rec: dict) -> dict:
    """``rec`` without its wall-clock fields (results.json is byte-stable, V24)."""
    return {k: (figures_only(v) if isinstance(v, dict) else v) for k, v in rec.items()
            if k not in WALL_CLOCK_FIELDS}


def report_limit(ctx, summaries: dict) -> dict:
    """The report scenario's bracket and each controller's distance to it (``summaries``: the
    Table 2 summary of each run, with ``rmse_mm`` and ``end_stop_steps``)."""
    def compute():
        sc = report_scenario(ctx)
        lb = lower_bound(sc, ctx.params)
        shipped = load_records().get(scenario_digest(sc, ctx.params))
        rec = {"scenario": sc.name, "lower_bound": lb.to_dict()}
        if shipped is not None:
            for k in ("achievable", "lower_bound_contact"):
                if k in shipped:
                    rec[k] = shipped[k]
            rec["record_file"] = shipped["file"]
        return rec

    rec = ctx.get("report_limit", compute)
    dist = {}
    for n, s in summaries.items():
        d = distance(float(s["rmse_mm"]), rec)
        d["in_scope"] = int(s.get("end_stop_steps", 0)) == 0
        d["below_bound"] = bool(d["in_scope"] and math.isfinite(d["over_lower_bound"])
                                and d["over_lower_bound"] < 1.0)
        dist[n] = d
    return {"record": rec, "distance": dist}
