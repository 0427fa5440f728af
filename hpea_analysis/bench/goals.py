"""The benchmark's goals and V18 as verdicts computed from a bench document (data, not text for a
report).

A :class:`Goal` names its figure: a field of a controller's record (``metric``, a dotted path
under ``controllers.<controller>``), a field of the document (``controller = ""``, a dotted path
from its root), or a figure derived from several fields (``metric`` starting with ``@``, one of
:data:`DERIVED`: the fastest certified backend, the ratio to the no-guard floor, counts summed
over the backends). Verdicts (:func:`evaluate_goals`): ``MET``; ``NOT MET: 2.00x over the goal``
/ ``short of the goal`` (measured / limit for ``<=``, limit / measured for ``>=``), or for a
count whose goal is zero ``NOT MET: 3 > 0``; ``NOT MEASURED: <reason>`` when the document has
no figure (the reason says which stage or option would measure it). A goal is never loosened:
a missed one is printed with its figure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

from hpea_analysis.bench.names import CONTROLLERS, LABEL, MPCS
from hpea_analysis.constants import BACKENDS

__all__ = ["V18_MIN_SAMPLES", "Goal", "GOALS", "ISSUE7_GOALS", "ISSUE14_GOALS", "ISSUE15_GOALS",
           "COMPILED_SAMPLE_GOALS",
           "DERIVED", "figure_of", "evaluate_goals", "v18_checks"]

#: V18: samples needed per controller (VERIFICATION.md).
V18_MIN_SAMPLES = 10_000


@dataclass(frozen=True)
class Goal:
    """One goal: the figure ``metric`` (of ``controller``'s record, of the document when
    ``controller`` is ``""``, or derived: ``@name`` of :data:`DERIVED`) compared with ``limit``
    (``sense`` ``"<="`` or ``">="``) in ``unit``; ``issue`` is the issue that set it and
    ``needs`` what measures the figure (the reason given when it is missing)."""

    key: str
    text: str
    controller: str
    metric: str
    limit: float
    sense: str
    unit: str
    issue: int = 7
    needs: str = ""


_CL = "the closed loop timed by `hpea bench` (not in-report)"

ISSUE7_GOALS: tuple[Goal, ...] = (
    Goal("mpc2_median", "MPC2 median per-sample time", "mpc2", "median_us", 40.0, "<=", "us"),
    Goal("mpc2_p99", "MPC2 p99 per-sample time", "mpc2", "p99_us", 150.0, "<=", "us"),
    Goal("mpc3_median", "MPC3 median per-sample time", "mpc3", "median_us", 40.0, "<=", "us"),
    Goal("mpc3_p99", "MPC3 p99 per-sample time", "mpc3", "p99_us", 150.0, "<=", "us"),
    Goal("mpc1_median", "MPC1 median per-sample time", "mpc1", "median_us", 250.0, "<=", "us"),
    *(Goal(f"{n}_vs_cvxpy", f"{LABEL[n]} speed-up over cvxpy with Parameters (medians)", n,
           "speedup_vs_cvxpy", 40.0, ">=", "x", needs="the cvxpy peer (--peers)") for n in MPCS),
    *(Goal(f"{n}_vs_paper", f"{LABEL[n]} speed-up over the paper's Table 2 average (our median)",
           n, "speedup_vs_paper_avg", 100.0, ">=", "x") for n in MPCS),
    Goal("mpc3_overhead", "MPC3 Python overhead / PIQP's own time (medians)", "mpc3",
         "overhead_ratio", 0.25, "<=", "ratio"),
    *(Goal(f"{n}_realtime", f"{LABEL[n]} closed loop faster than real time", n, "realtime_factor",
           20.0, ">=", "x", needs=_CL) for n in CONTROLLERS),
)

ISSUE14_GOALS: tuple[Goal, ...] = (
    Goal("plant_steps_per_s", "Plant RK4 steps per second on one core", "", "plant.steps_per_s",
         1e6, ">=", "steps/s", 14, "the plant-alone stage (not with --no-plant)"),
    Goal("linear_realtime_i14", "Linear closed loop faster than real time", "linear", "realtime_factor",
         200.0, ">=", "x", 14, _CL),
    *(Goal(f"{n}_realtime_{b}", f"{LABEL[n]} closed loop faster than real time, {b.upper()} backend", n,
           f"backends.{b}.realtime_factor", lim, ">=", "x", 14, _CL)
      for n in ("mpc2", "mpc3") for b, lim in (("piqp", 100.0), ("daqp", 150.0))),
    Goal("mpc1_realtime_i14", "MPC1 closed loop faster than real time", "mpc1", "realtime_factor",
         30.0, ">=", "x", 14, _CL),
    *(g for n in ("mpc2", "mpc3") for g in (
        Goal(f"{n}_fastest_median", f"{LABEL[n]} median per-sample time, fastest certified backend", n,
             "@fastest_median_us", 40.0, "<=", "us", 14),
        Goal(f"{n}_fastest_p99", f"{LABEL[n]} p99 per-sample time, fastest certified backend", n,
             "@fastest_p99_us", 150.0, "<=", "us", 14))),
    Goal("mpc1_fastest_median", "MPC1 median per-sample time, fastest certified backend", "mpc1",
         "@fastest_median_us", 250.0, "<=", "us", 14),
    *(Goal(f"{n}_piqp_floor", f"{LABEL[n]} PIQP path / no-guard PIQP floor (medians)", n,
           "@piqp_over_floor", 1.25, "<=", "ratio", 14, "the piqp_dense peer (--peers)") for n in MPCS),
    *(Goal(f"{n}_np_growth", f"{LABEL[n]} per-sample time at N_p = 120 / at N_p = 15 (medians)", n,
           "@np_growth_ratio", 10.0, "<=", "x", 14, "the N_p growth stage with horizons 15 and 120 "
           "(--horizons)") for n in MPCS),
    *(g for n in MPCS for g in (
        Goal(f"{n}_certificate_failures", f"{LABEL[n]} certificate failures, every backend "
             "(timed replays, closed loops, agreement pass)", n, "@certificate_failures", 0.0, "<=",
             "count", 14, "the backend rows and the backend agreement pass of `hpea bench`"),
        Goal(f"{n}_bound_violations", f"{LABEL[n]} bound violations, every backend (replayed "
             "answers beyond 1e-6, closed-loop commands)", n, "@bound_violations", 0.0, "<=", "count",
             14, "the backend agreement pass and the timed closed loops of `hpea bench`"),
        Goal(f"{n}_backend_agreement", f"{LABEL[n]} replayed samples whose backends' first inputs are "
             "not certified to agree", n, "agreement.disagreements", 0.0, "<=", "count", 14,
             "the backend agreement pass of `hpea bench`"))),
)

ISSUE15_GOALS: tuple[Goal, ...] = (
    Goal("study_2_workers", "Study throughput: runs/s on 2 workers / on 1 worker", "",
         "study_throughput.ratio_2_over_1", 1.8, ">=", "x", 15,
         "the study-throughput stage (--study-cases > 0)"),
)

#: The MPC sample compiled around DAQP: its cost against DAQP's own, its loop against the linear one.
COMPILED_SAMPLE_GOALS: tuple[Goal, ...] = (
    *(Goal(f"{n}_daqp_overhead", f"{LABEL[n]} DAQP path per sample / DAQP's own time (medians)", n,
           "@daqp_overhead", 2.0, "<=", "ratio", 25) for n in ("mpc2", "mpc3")),
    *(Goal(f"{n}_vs_linear", f"{LABEL[n]} closed loop's speed / the linear loop's (real-time factors)",
           n, "@vs_linear", lim, ">=", "ratio", 25, _CL)
      for n, lim in (("mpc2", 0.5), ("mpc3", 0.5), ("mpc1", 0.2))),
)

GOALS: tuple[Goal, ...] = ISSUE7_GOALS + ISSUE14_GOALS + ISSUE15_GOALS + COMPILED_SAMPLE_GOALS


def _path(d, path: str):
    for k in path.split("."):
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def _num(v) -> float:
    if v is None or isinstance(v, bool) or not isinstance(v, (int, float)):
        return math.nan
    return float(v)


def _bad_statuses(st: dict | None) -> int:
    return sum(int(v) for k, v in (st or {}).items() if k not in ("solved", "n/a"))


def _certified(row: dict) -> bool:
    """A backend row whose every timed sample was certified-solved, without a fallback."""
    return bool(row.get("statuses")) and _bad_statuses(row["statuses"]) == 0 and not row.get("fallbacks")


def _fastest(rec: dict, key: str):
    rows = rec.get("backends") or {}
    if not rows:
        return math.nan, "", "no per-backend rows (an MPC timed by `hpea bench`)"
    ok = {b: r for b, r in rows.items() if _certified(r) and math.isfinite(_num(r.get("median_us")))}
    if not ok:
        return math.nan, "", (f"no backend certified every timed sample ({', '.join(rows)}: see "
                              "the certificate-failure goal)")
    b = min(ok, key=lambda k: ok[k]["median_us"])
    return _num(ok[b].get(key)), f"{b}", ""


def _floor(rec: dict):
    floor = _num(_path(rec, "peers.piqp_dense.median_us"))
    ours = _num(_path(rec, f"backends.{BACKENDS[0]}.median_us"))
    if not math.isfinite(ours):
        ours = _num(rec.get("median_us"))
    if not (math.isfinite(floor) and floor > 0 and math.isfinite(ours)):
        return math.nan, "", "the piqp_dense peer was not measured (--peers)"
    return ours / floor, f"{ours:.3g} / {floor:.3g} us", ""


def _np_growth(rec: dict, doc: dict, name: str):
    g = _path(doc, f"np_growth.controllers.{name}")
    if g is None:
        return math.nan, "", "the N_p growth stage did not run for it (--horizons)"
    v = _num(g.get("ratio_120_over_15"))
    if not math.isfinite(v):
        return math.nan, "", f"horizons 15 and 120 not both measured (had {doc['np_growth'].get('horizons')})"
    return v, "", ""


def _closed_loops(rec: dict):
    """``(solver_failures, bound violations)`` of every backend's timed closed loop, or None."""
    cl = rec.get("closed_loop")
    if cl is None:
        return None
    fails = int(cl.get("solver_failures", 0))
    bounds = int(cl.get("bound_violations", 0)) + int(cl.get("applied_out_of_bounds", 0))
    for b, row in (rec.get("backends") or {}).items():
        if b == BACKENDS[0]:
            continue
        fails += int(row.get("closed_loop_solver_failures", 0))
        bounds += int(row.get("closed_loop_bound_violations", 0))
    return fails, bounds


def _cert_failures(rec: dict):
    rows = rec.get("backends") or {}
    agr = rec.get("agreement")
    if not rows or agr is None:
        return math.nan, "", "the backend rows and the backend agreement pass of `hpea bench`"
    timed = sum(_bad_statuses(r.get("statuses")) for r in rows.values())
    cl = _closed_loops(rec)
    n = timed + int(agr.get("refused_total", 0)) + (cl[0] if cl else 0)
    note = f"timed {timed}, agreement pass {agr.get('refused_total', 0)}" + \
        (f", closed loops {cl[0]}" if cl else ", closed loops not timed")
    return float(n), note, ""


def _bounds(rec: dict):
    agr = rec.get("agreement")
    if agr is None:
        return math.nan, "", "the backend agreement pass of `hpea bench`"
    cl = _closed_loops(rec)
    n = int(agr.get("bound_violations_total", 0)) + (cl[1] if cl else 0)
    note = f"replayed answers {agr.get('bound_violations_total', 0)}" + \
        (f", closed loops {cl[1]}" if cl else ", closed loops not timed")
    return float(n), note, ""


def _daqp_overhead(rec: dict):
    row = (rec.get("backends") or {}).get("daqp")
    if row is None:
        return math.nan, "", "no DAQP row (the backend rows of `hpea bench`)"
    ours, own = _num(row.get("median_us")), _num(row.get("solver_median_us"))
    if not (math.isfinite(ours) and math.isfinite(own) and own > 0):
        return math.nan, "", "DAQP's own time was not reported"
    return ours / own, f"{ours:.3g} / {own:.3g} us", ""


def _vs_linear(rec: dict, doc: dict):
    lin = _num(_path(doc, "controllers.linear.realtime_factor"))
    ours = _num(rec.get("realtime_factor"))
    if not (math.isfinite(lin) and lin > 0 and math.isfinite(ours)):
        return math.nan, "", "the linear and this controller's closed loops, both timed"
    return ours / lin, f"{ours:.3g}x / {lin:.3g}x", ""


#: Derived figures: ``name -> f(controller record, document, controller) -> (value, note,
#: reason)`` (note: what the figure is of, e.g. the backend; reason: why it is missing).
DERIVED: dict[str, Callable[[dict, dict, str], tuple[float, str, str]]] = {
    "fastest_median_us": lambda rec, doc, n: _fastest(rec, "median_us"),
    "fastest_p99_us": lambda rec, doc, n: _fastest(rec, "p99_us"),
    "piqp_over_floor": lambda rec, doc, n: _floor(rec),
    "np_growth_ratio": _np_growth,
    "certificate_failures": lambda rec, doc, n: _cert_failures(rec),
    "bound_violations": lambda rec, doc, n: _bounds(rec),
    "daqp_overhead": lambda rec, doc, n: _daqp_overhead(rec),
    "vs_linear": lambda rec, doc, n: _vs_linear(rec, doc),
}


def figure_of(doc: dict, g: Goal) -> tuple[float, str, str]:
    """``(figure, note, reason)`` of goal ``g`` in ``doc``: NaN and a reason when missing."""
    if g.controller:
        rec = doc.get("controllers", {}).get(g.controller)
        if rec is None:
            return math.nan, "", f"{LABEL.get(g.controller, g.controller)} not measured (--controllers)"
    else:
        rec = doc
    if g.metric.startswith("@"):
        v, note, why = DERIVED[g.metric[1:]](rec, doc, g.controller)
    else:
        v, note, why = _num(_path(rec, g.metric)), "", ""
    if not math.isfinite(v) and not why:
        why = g.needs or f"no figure {g.metric!r} in the document"
    return v, note, why


def evaluate_goals(doc: dict, unmeasured: str = "NOT MEASURED") -> list[dict[str, Any]]:
    """Each goal of :data:`GOALS` with the measured figure and a verdict saying by how much
    it is met or missed (``factor``: measured / limit for ``<=``, limit / measured for ``>=``;
    > 1 means missed by that factor; a count goal of 0 missed has factor inf). A goal without a
    figure gets ``"<unmeasured>: <reason>"``."""
    out = []
    for g in GOALS:
        v, note, why = figure_of(doc, g)
        base = {"key": g.key, "issue": g.issue, "goal": g.text, "limit": g.limit, "sense": g.sense,
                "unit": g.unit, "measured": v, "note": note}
        if not math.isfinite(v):
            out.append({**base, "met": False, "factor": math.nan, "verdict": f"{unmeasured}: {why}"})
            continue
        met = v <= g.limit if g.sense == "<=" else v >= g.limit
        if g.sense == "<=":
            factor = v / g.limit if g.limit > 0 else (0.0 if v <= g.limit else math.inf)
        else:
            factor = g.limit / v if v > 0 else math.inf
        if met:
            verdict = "MET"
        elif g.limit == 0:
            verdict = f"NOT MET: {v:g} > 0"
        else:
            verdict = f"NOT MET: {factor:.2f}x {'over' if g.sense == '<=' else 'short of'} the goal"
        out.append({**base, "met": bool(met), "factor": factor, "verdict": verdict})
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
