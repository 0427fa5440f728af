"""The summary of a study: distributions per controller, rankings and the paper's claims, as data.

Per controller, every figure of :data:`hpea_analysis.study.run.ROW_FIGURES` as median, 5 % and
95 % quantiles, mean and count over its completed runs. Over the *complete cases* (every
controller of the study finished the case without error, :mod:`hpea_analysis.study.cases`)
each case is judged as the paper would (:func:`hpea_analysis.study.judge.judge`): who ranks
first by RMSE, whether the paper's ranking holds (MPC3 < MPC2 < MPC1 < linear by RMSE,
restricted to the study's controllers), whether each abstract claim
(:data:`hpea_analysis.analysis.metrics.PAPER_CLAIMS`) and the energy claim
(:data:`hpea_analysis.study.judge.ENERGY_CLAIMS`) holds, and the probability that MPC3 beats
each other controller, each with a Wilson 95 % interval. Further:

* ``saturation_region``: the cases where every controller saturates the valves and F_e at least
  twice each (:func:`hpea_analysis.study.region.saturation_region`), their factor ranges, RMSE
  and ranking there beside Table 2;
* ``sensitivity``: which factors move each RMSE and MPC3's margins
  (:func:`hpea_analysis.study.sensitivity.sensitivity`; "not enough cases" below its minimum).

Failures are counted, never dropped silently: runs with an error, incomplete runs, solver
failures and fallbacks. :func:`summarize_rows` makes the same summary from the study's header
(name, seed, controllers, ...) and its stored rows, so the report can remake it from a store.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

from hpea_analysis.constants import CONTROLLER_NAMES
from hpea_analysis.files import write_json
from hpea_analysis.study.cases import complete_cases, row_ok, rows_digest
from hpea_analysis.study.judge import PAPER_RANKING, WILSON_Z, distribution, judge, wilson_interval
from hpea_analysis.study.region import saturation_region
from hpea_analysis.study.run import ENERGY_NOTE, ROW_FIGURES
from hpea_analysis.study.sensitivity import sensitivity

__all__ = ["summarize", "summarize_rows", "study_header", "write_summary", "wilson_interval",
           "PAPER_RANKING", "WILSON_Z", "N_WORST", "HEADER_KEYS"]

#: Worst cases listed per controller.
N_WORST = 3
#: What a summary needs to know of its study besides the rows.
HEADER_KEYS = ("study", "description", "seed", "controllers", "factors", "noise", "scenario")


def study_header(spec) -> dict[str, Any]:
    """The :data:`HEADER_KEYS` of a :class:`~hpea_analysis.study.spec.StudySpec`."""
    return {"study": spec.name, "description": spec.description, "seed": spec.seed,
            "controllers": list(spec.controllers), "factors": [f.to_dict() for f in spec.factors],
            "noise": spec.noise.to_dict(), "scenario": spec.scenario.name}


def summarize(spec, rows: list[dict]) -> dict[str, Any]:
    """The summary of a study's stored ``rows`` (:meth:`StudyStore.rows`) as JSON-able data."""
    return summarize_rows(study_header(spec), rows)


def _per_controller(c: str, rows: list[dict]) -> dict[str, Any]:
    mine = [r for r in rows if r["controller"] == c]
    good = [r for r in mine if row_ok(r)]
    return {
        "runs": len(mine), "completed": len(good),
        "errors": sum(1 for r in mine if r["row"].get("error")),
        "incomplete": sum(1 for r in mine if not r["row"].get("completed")),
        "solver_failures": int(sum(r["row"].get("solver_failures", 0) for r in mine)),
        "fallbacks": int(sum(r["row"].get("fallbacks", 0) for r in mine)),
        "figures": {k: distribution(r["row"].get(k) for r in good) for k in ROW_FIGURES},
        "segment_rmse_mm": {lab: distribution(r["row"]["segment_rmse_mm"].get(lab) for r in good)
                            for lab in (good[0]["row"]["segment_rmse_mm"] if good else {})},
        "worst_rmse": [{"case": r["case"], "rmse_mm": r["row"]["rmse_mm"], "factors": r["factors"]}
                       for r in sorted(good, key=lambda r: -r["row"]["rmse_mm"])[:N_WORST]],
    }


def _claim_record(cl: Mapping[str, Any]) -> dict[str, Any]:
    w = cl["within_10_points"]
    return {"claim": cl["claim"], "metric": cl["metric"], "subject": cl["subject"], "other": cl["other"],
            "paper_pct": cl["paper_pct"], "measured": cl["measured"], "cases": cl["cases"],
            "holds_fraction": cl["holds"]["fraction"], "holds_ci95": cl["holds"]["ci95"],
            "ordering_holds_fraction": cl["ordering"]["fraction"],
            "ordering_holds_ci95": cl["ordering"]["ci95"],
            "within_10_points_fraction": None if w is None else w["fraction"],
            "ours_pct": cl["ours_pct"]}


def summarize_rows(header: Mapping[str, Any], rows: list[dict]) -> dict[str, Any]:
    """The summary of ``rows`` for the study described by ``header`` (:data:`HEADER_KEYS`)."""
    ctrls = list(header["controllers"])
    per = {c: _per_controller(c, rows) for c in ctrls}
    planned = len({r["case"] for r in rows})
    complete = complete_cases(rows, ctrls)
    n = len(complete)
    j = judge([{c: cs[c]["row"] for c in ctrls} for cs in complete.values()], ctrls)
    rk = j["ranking"]
    return {
        **{k: header[k] for k in HEADER_KEYS},
        "cases_planned": planned, "complete_cases": n, "rows": len(rows),
        "rows_digest": rows_digest(rows), "energy_note": ENERGY_NOTE,
        "per_controller": per,
        "rank_first_fraction": rk["rank_first"],
        "paper_ranking": {"order": rk["order"], "holds_fraction": rk["holds"]["fraction"],
                          "ci95": rk["holds"]["ci95"], "rankings": rk["rankings"]},
        "mpc3_beats": {o: {"fraction": b["fraction"], "ci95": b["ci95"], "cases": b["cases"]}
                       for o, b in j["mpc3_beats"].items()},
        "claims": [_claim_record(cl) for cl in j["claims"]],
        "judged": j,
        "saturation_region": saturation_region(complete, ctrls),
        "sensitivity": sensitivity(complete, ctrls, int(header["seed"])),
        "paper_controllers": list(CONTROLLER_NAMES),
    }


def write_summary(spec, rows: list[dict], path: str | Path) -> dict[str, Any]:
    """:func:`summarize` written as JSON to ``path``; returns the summary."""
    s = summarize(spec, rows)
    write_json(Path(path), s)
    return s
