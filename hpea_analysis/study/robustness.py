"""The robustness of a study's requirements on every run (``requirements = true`` or a file).

A study row is computed by :mod:`hpea_analysis.study.run`, whose source is part of the study
code version; the robustness is kept apart, in the store's table ``robustness`` keyed by the
run's key, the requirement set and the monitor's source, so a study gains it (or another
requirement set) without recomputing or invalidating its rows. A run is a pure function of its
input, so each is replayed on a worker and monitored with rtamt
(:mod:`hpea_analysis.analysis.requirements`); the replay's RMSE is compared with the stored
row's and any difference counted (it would mean the run is not reproducible). The exports add
``rob_<name>`` to every row; the summary gains a block ``requirements``.
"""

from __future__ import annotations

import math
import statistics
import traceback
from pathlib import Path

from hpea_analysis._sources import source_hash
from hpea_analysis.study.store import KeyedTable, input_digest

__all__ = ["ROBUSTNESS", "robustness_version", "robustness_key", "compute_robustness",
           "with_robustness", "requirements_summary"]

_PACKAGE = Path(__file__).resolve().parents[1]
#: The store's table of requirement robustness (one per run and requirement set).
ROBUSTNESS = KeyedTable("robustness", "result_json")


def robustness_version() -> str:
    """SHA-256 (16 hex digits) of the monitor's and this module's source."""
    return source_hash(("analysis/requirements.py", "study/robustness.py"), _PACKAGE)


def robustness_key(ri, requirements) -> str:
    """The key of the robustness of run input ``ri`` against ``requirements``."""
    return input_digest({"run": ri.key, "requirements": requirements.to_dict(),
                         "version": robustness_version()})


def compute_robustness(ri, requirements) -> dict:
    """Replay run input ``ri`` (as :func:`~hpea_analysis.study.run.run_one` runs it) and monitor
    ``requirements`` on it: ``{"robustness": {name: value}, "vacuous": [name], "rmse_mm"}``
    (the finite values, then the names at +inf); an exception is recorded as ``error`` (runs on
    a worker)."""
    from hpea_analysis.analysis.metrics import rmse_mm
    from hpea_analysis.analysis.requirements import robustness
    from hpea_analysis.control.registry import build
    from hpea_analysis.model.plant import Plant
    from hpea_analysis.sim.loop import SimOptions, simulate
    from hpea_analysis.study.noise import with_noise

    try:
        ctrl = with_noise(build(ri.controller, ri.nominal, ri.settings), ri.noise, ri.noise_seed,
                          ri.nominal)
        result = simulate(Plant(ri.plant), ctrl, ri.scenario, SimOptions())
        rob = robustness(result, requirements)
        # JSON keeps no infinity: a vacuous requirement (+inf) is listed by name instead
        return {"robustness": {k: v for k, v in rob.items() if math.isfinite(v)},
                "vacuous": sorted(k for k, v in rob.items() if v == math.inf),
                "rmse_mm": rmse_mm(result) if result.n_steps else math.nan}
    except Exception as exc:  # counted and stored, never hidden
        return {"robustness": {}, "rmse_mm": math.nan,
                "error": f"{type(exc).__name__}: {exc} | {traceback.format_exc(limit=3)!s}"}


def with_robustness(row: dict, rec: dict | None, names) -> dict:
    """``row`` with ``rob_<name>`` for each requirement (NaN where not computed or failed)."""
    from hpea_analysis.analysis.requirements import ROW_PREFIX

    return {**row, **{ROW_PREFIX + n: _value(rec, n) for n in names}}


def _value(rec: dict | None, name: str) -> float:
    """A requirement's robustness from a stored record: +inf when vacuous, NaN when absent."""
    if rec is None:
        return math.nan
    if name in rec.get("vacuous", ()):
        return math.inf
    v = rec.get("robustness", {}).get(name)
    return math.nan if v is None else float(v)


def _replay_differs(row: dict, rec: dict) -> bool:
    a, b = row.get("rmse_mm"), rec.get("rmse_mm")
    if not isinstance(a, (int, float)):  # a failed run: nothing to compare
        return False
    return not (a == b or (math.isnan(a) and isinstance(b, float) and math.isnan(b)))


def requirements_summary(rows: list[dict], records: dict, key_of: dict, requirements) -> dict:
    """Per controller and requirement: the runs monitored, how many violate it (robustness < 0),
    how many are vacuous (+inf: its guard never held), the smallest and the median finite
    robustness; and the counts of the monitoring itself (missing, failed, replays whose RMSE
    differs from the stored row's)."""
    per: dict = {}
    missing = errors = differs = 0
    for r in rows:
        rec = records.get(key_of.get(r["key"]))
        if rec is None:
            missing += 1
            continue
        if rec.get("error"):
            errors += 1
            continue
        differs += _replay_differs(r["row"], rec)
        d = per.setdefault(r["controller"], {})
        for n in requirements.names:
            e = d.setdefault(n, {"runs": 0, "violated": 0, "vacuous": 0, "values": []})
            v = _value(rec, n)
            if math.isnan(v):
                continue
            e["runs"] += 1
            e["violated"] += v < 0
            if math.isinf(v) and v > 0:
                e["vacuous"] += 1
            else:
                e["values"].append(v)
    for d in per.values():
        for e in d.values():
            vs = e.pop("values")
            e["min"] = min(vs) if vs else math.nan
            e["median"] = statistics.median(vs) if vs else math.nan
    return {"set": requirements.name, "requirements": [q.to_dict() for q in requirements.requirements],
            "runs": len(rows), "missing": missing, "errors": errors, "replay_differs": differs,
            "per_controller": per}
