"""The tuned controllers under a study's Monte Carlo.

A tuning file's ``[monte_carlo]`` table names a study file and a number of cases
(:class:`~hpea_analysis.study.tune_spec.MonteCarloSpec`). After the tuning, every *variant* of
the tuning (``table1``: the Table 1 / params-file settings; ``r<k>``: each repeat's best
feasible trial) is run through that study's plan (:func:`hpea_analysis.study.plan.plan`): the
study's scenario, random factors, sensor noise and seed, with the tuning's controllers carrying
the variant's settings. Each controller of a variant is planned from its own
:class:`~hpea_analysis.study.spec.StudySpec` (its settings, and the plant carrying its PI gains
of (21) when they were tuned), all with the study's seed and factors, so case ``i`` is the same
drawn plant, scenario and noise for every controller and variant (a paired comparison).

The rows go to one :class:`~hpea_analysis.study.store.StudyStore` per variant,
``<tuning folder>/monte_carlo/<variant>/study.sqlite`` (a rerun computes only the missing
runs). :func:`summarize_monte_carlo` gives, per variant and controller, the RMSE median, 5 % and
95 % quantiles over the completed runs (every run with an error, incomplete or missing is
counted), and over the cases every controller of the variant completed, P(MPC3 beats X) with a
Wilson 95 % interval; ``mpc3_beats_tuned`` pools the repeats' cases (each case counted once per
repeat).
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from hpea_analysis.study.cases import complete_cases, row_ok
from hpea_analysis.study.judge import distribution, judge, wilson_interval
from hpea_analysis.study.plan import code_version, plan
from hpea_analysis.study.store import StudyStore

__all__ = ["MC_FOLDER", "variant_studies", "run_monte_carlo", "summarize_monte_carlo"]

#: The folder of the variants' stores inside a tuning folder.
MC_FOLDER = "monte_carlo"


def variant_studies(spec, variants) -> dict[str, list]:
    """``{variant: [StudySpec per controller]}`` from the tuning's ``variants`` (``(controller,
    variant, settings, params)``, :func:`hpea_analysis.study.tune._variants`)."""
    study = spec.monte_carlo.study
    out: dict[str, list] = {}
    for c, variant, settings, params in variants:
        out.setdefault(variant, []).append(
            replace(study, name=f"{study.name}-{variant}", controllers=(c,), settings={c: settings},
                    nominal=params, source=f"{spec.source}: monte_carlo ({variant}, {c})"))
    return out


def run_monte_carlo(spec, variants, out, client, counts, log=None) -> dict[str, Any]:
    """Run the missing Monte Carlo runs of every variant (``client()`` gives the Dask client,
    started only when something is missing) and return :func:`summarize_monte_carlo`'s data.

    A run lost to a dead worker is resubmitted (``counts["lost_retried"]``); a task that fails
    otherwise is counted in ``counts["task_errors"]`` and its run stays missing (counted in the
    summary)."""
    from hpea_analysis.study.engine import FAILED, RESUBMITTED, ClusterRuns

    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    groups = variant_studies(spec, variants)
    plans = {v: [ri for sub in subs for ri in plan(sub)] for v, subs in groups.items()}
    version = code_version()
    root = Path(out) / MC_FOLDER
    stores = {v: StudyStore(root / v) for v in plans}
    try:
        for v, st in stores.items():
            st.set_meta("study", {"monte_carlo": spec.monte_carlo.to_dict(), "variant": v,
                                  "tuning": spec.name})
            st.set_meta("code_version", version)
        missing = [(v, ri) for v, ris in plans.items() for ri in ris
                   if ri.key not in stores[v].keys()]
        if missing:
            log(f"tune {spec.name}: {len(missing)} Monte Carlo runs of "
                f"{spec.monte_carlo.study_file} ({spec.monte_carlo.cases} cases x "
                f"{len(plans)} variants)")
            runs = ClusterRuns(client(), version, "hpea-tune-mc")
            try:
                for v, ri in missing:
                    runs.submit([ri], v)
                for _, v, status, out in runs.finished():
                    if status == RESUBMITTED:
                        counts["lost_retried"] += 1
                    elif status == FAILED:
                        counts["task_errors"] += 1
                        log(f"tune {spec.name}: Monte Carlo {out}; the run is not stored")
                    elif stores[v].put(out[0], version):
                        counts["mc_runs"] += 1
            finally:
                runs.cancel()
        rows = {v: stores[v].rows([ri.key for ri in ris]) for v, ris in plans.items()}
    finally:
        for st in stores.values():
            st.close()
    planned = {v: {sub.controllers[0]: spec.monte_carlo.cases * _grid_points(sub) for sub in subs}
               for v, subs in groups.items()}
    return summarize_monte_carlo(spec, rows, planned)


def _grid_points(study) -> int:
    n = 1
    for f in study.grid_factors:
        n *= len(f.values)
    return n


def _variant_summary(rows: list[dict], planned: dict[str, int]) -> dict[str, Any]:
    ctrls = list(planned)
    per = {}
    for c in ctrls:
        mine = [r for r in rows if r["controller"] == c]
        good = [r for r in mine if row_ok(r)]
        per[c] = {"planned": planned[c], "stored": len(mine), "missing": planned[c] - len(mine),
                  "completed": len(good),
                  "errors": sum(1 for r in mine if r["row"].get("error")),
                  "incomplete": sum(1 for r in mine if not r["row"].get("completed")),
                  "solver_failures": int(sum(r["row"].get("solver_failures", 0) for r in mine)),
                  "fallbacks": int(sum(r["row"].get("fallbacks", 0) for r in mine)),
                  "bound_violations": int(sum(r["row"].get("bound_violations", 0) for r in mine)),
                  "rmse_mm": distribution(r["row"].get("rmse_mm") for r in good)}
    complete = complete_cases(rows, ctrls)
    j = judge([{c: cs[c]["row"] for c in ctrls} for cs in complete.values()], ctrls)
    return {"controllers": ctrls, "complete_cases": len(complete), "per_controller": per,
            "mpc3_beats": j["mpc3_beats"]}


def summarize_monte_carlo(spec, rows: dict[str, list[dict]], planned: dict[str, dict[str, int]]) -> dict[str, Any]:
    """The ``monte_carlo`` entry of ``tuning.json`` from each variant's stored ``rows`` and the
    runs ``planned`` per variant and controller (see the module docstring)."""
    mc = spec.monte_carlo
    variants = {v: _variant_summary(rows.get(v, []), planned[v]) for v in planned}
    rmse = {c: {v: variants[v]["per_controller"][c]["rmse_mm"] for v in variants
                if c in variants[v]["per_controller"]} for c in spec.controllers}
    pooled: dict[str, Any] = {}
    tuned = [v for v in variants if v != "table1"]
    for o in spec.controllers:
        if o == "mpc3" or "mpc3" not in spec.controllers:
            continue
        k = sum(variants[v]["mpc3_beats"][o]["count"] for v in tuned if o in variants[v]["mpc3_beats"])
        n = sum(variants[v]["mpc3_beats"][o]["cases"] for v in tuned if o in variants[v]["mpc3_beats"])
        pooled[o] = {"cases": n, "count": k, "fraction": k / n if n else float("nan"),
                     "ci95": list(wilson_interval(k, n)), "repeats": len(tuned)}
    n_planned = sum(sum(p.values()) for p in planned.values())
    n_missing = sum(c["missing"] for v in variants.values() for c in v["per_controller"].values())
    return {"study": mc.study_file, "study_name": mc.study.name, "cases": mc.cases,
            "seed": mc.study.seed, "scenario": mc.study.scenario.name,
            "factors": [f.to_dict() for f in mc.study.factors], "noise": mc.study.noise.to_dict(),
            "folder": MC_FOLDER, "runs_planned": n_planned, "runs_missing": n_missing,
            "variants": variants, "rmse_mm": rmse, "mpc3_beats_tuned": pooled,
            "note": ("Each variant's controllers run the study's cases (same drawn plant, scenario "
                     "and noise per case); table1: the Table 1 settings, r<k>: repeat k's tuned "
                     "settings; the study file's own controllers, params and settings are replaced "
                     "by the tuning's; mpc3_beats_tuned pools the repeats' cases")}
