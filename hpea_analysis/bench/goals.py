"""The goals of issue 7 and V18 as verdicts computed from a bench document (data, not text for
a report)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from hpea_analysis.bench.names import CONTROLLERS, LABEL, MPCS

__all__ = ["V18_MIN_SAMPLES", "Goal", "GOALS", "evaluate_goals", "v18_checks"]

#: V18: samples needed per controller (VERIFICATION.md).
V18_MIN_SAMPLES = 10_000

@dataclass(frozen=True)
class Goal:
    """One goal of issue 7: ``metric`` of ``controller`` compared with ``limit`` (``sense``
    ``"<="`` or ``">="``) in ``unit``."""

    key: str
    text: str
    controller: str
    metric: str
    limit: float
    sense: str
    unit: str


GOALS: tuple[Goal, ...] = (
    Goal("mpc2_median", "MPC2 median per-sample time", "mpc2", "median_us", 40.0, "<=", "us"),
    Goal("mpc2_p99", "MPC2 p99 per-sample time", "mpc2", "p99_us", 150.0, "<=", "us"),
    Goal("mpc3_median", "MPC3 median per-sample time", "mpc3", "median_us", 40.0, "<=", "us"),
    Goal("mpc3_p99", "MPC3 p99 per-sample time", "mpc3", "p99_us", 150.0, "<=", "us"),
    Goal("mpc1_median", "MPC1 median per-sample time", "mpc1", "median_us", 250.0, "<=", "us"),
    *(Goal(f"{n}_vs_cvxpy", f"{LABEL[n]} speed-up over cvxpy with Parameters (medians)", n,
           "speedup_vs_cvxpy", 40.0, ">=", "x") for n in MPCS),
    *(Goal(f"{n}_vs_paper", f"{LABEL[n]} speed-up over the paper's Table 2 average (our median)",
           n, "speedup_vs_paper_avg", 100.0, ">=", "x") for n in MPCS),
    Goal("mpc3_overhead", "MPC3 Python overhead / PIQP's own time (medians)", "mpc3",
         "overhead_ratio", 0.25, "<=", "ratio"),
    *(Goal(f"{n}_realtime", f"{LABEL[n]} closed loop faster than real time", n, "realtime_factor",
           20.0, ">=", "x") for n in CONTROLLERS),
)


def _metric(doc, g: Goal):
    rec = doc.get("controllers", {}).get(g.controller)
    if rec is None:
        return math.nan
    v = rec.get(g.metric, math.nan)
    return float(v) if v is not None else math.nan


def evaluate_goals(doc: dict, unmeasured: str = "NOT MEASURED") -> list[dict[str, Any]]:
    """Each goal of :data:`GOALS` with the measured figure and a verdict saying by how much
    it is met or missed (``factor``: measured / limit for ``<=``, limit / measured for ``>=``;
    > 1 means missed by that factor). A goal without a figure gets ``unmeasured``."""
    out = []
    for g in GOALS:
        v = _metric(doc, g)
        if not math.isfinite(v):
            out.append({"key": g.key, "goal": g.text, "limit": g.limit, "sense": g.sense,
                        "unit": g.unit, "measured": v, "met": False, "factor": math.nan,
                        "verdict": unmeasured})
            continue
        met = v <= g.limit if g.sense == "<=" else v >= g.limit
        factor = v / g.limit if g.sense == "<=" else (g.limit / v if v > 0 else math.inf)
        if met:
            verdict = "MET"
        else:
            verdict = f"NOT MET: {factor:.2f}x {'over' if g.sense == '<=' else 'short of'} the goal"
        out.append({"key": g.key, "goal": g.text, "limit": g.limit, "sense": g.sense, "unit": g.unit,
                    "measured": v, "met": bool(met), "factor": factor, "verdict": verdict})
    return out


def v18_checks(doc: dict, source: str) -> list:
    """V18 records, two per controller (p99 and max, in ms): pass when p99 <= 0.5 T_s,
    max <= T_s and at least :data:`V18_MIN_SAMPLES` samples were timed."""
    from hpea_analysis.checks import CheckResult

    out = []
    for name in CONTROLLERS:
        rec = doc.get("controllers", {}).get(name)
        if rec is None:
            continue
        n = int(rec["n_samples"])
        enough = n >= V18_MIN_SAMPLES
        Ts_ms = float(rec["Ts_ms"])
        det = {"controller": name, "n_samples": n, "Ts_ms": Ts_ms, "source": source,
               "p99_ms": rec["p99_us"] / 1e3, "max_ms": rec["max_us"] / 1e3,
               "median_ms": rec["median_us"] / 1e3,
               "sched_policy": doc.get("machine", {}).get("sched_policy", "unknown")}
        if not enough:
            det["reason"] = (f"only {n} samples timed (< {V18_MIN_SAMPLES}); `make bench` times "
                             f">= {V18_MIN_SAMPLES}")
        for what, key, lim in (("p99", "p99_us", 0.5 * Ts_ms), ("max", "max_us", Ts_ms)):
            fig = rec[key] / 1e3
            out.append(CheckResult("V18", f"{LABEL[name]} per-sample time {what} [ms]", fig,
                                   f"<= {lim:g} ms over >= {V18_MIN_SAMPLES} samples",
                                   bool(enough and fig <= lim),
                                   "hpea bench / make bench (wall clock: not a unit test)",
                                   own_threshold=False, details=det))
    return out
