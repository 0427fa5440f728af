"""The physical limit of every case of a study: the certified lower bound and the achievable
reference.

Both depend on the case (its scenario and drawn plant), not on the controller, so each is
computed once per distinct (scenario, plant) of a plan, on the same Dask cluster as the runs,
and kept in the study's store: table ``limits`` (keyed by the SHA-256 of the scenario, the
plant, the tightenings and the source of :mod:`hpea_analysis.analysis.limits`) and, with
``achievable = true`` in the study file, table ``achievable`` (the scenario, the plant and the
source of :mod:`hpea_analysis.analysis.achievable`). The exports join them to every run:
``lower_bound_mm``, ``rmse_over_bound``, ``bound_scope_ok`` (the run stayed off the end stops,
the scope of the bound), and ``achievable_mm``, ``rmse_over_achievable``. A computation that
fails is counted and stored with its error, never dropped.
"""

from __future__ import annotations

import math
from pathlib import Path

from hpea_analysis._sources import source_hash
from hpea_analysis.analysis.limits import DEFAULT_TIGHTENINGS  # runs off the end stops (bound_scope_ok)
from hpea_analysis.study.store import KeyedTable, input_digest

__all__ = ["DEFAULT_TIGHTENINGS", "LIMITS", "ACHIEVABLE", "limit_key", "limits_version", "compute_limit",
           "with_limits", "LIMIT_FIELDS", "ACHIEVABLE_FIELDS", "achievable_version", "achievable_key",
           "compute_achievable", "with_achievable"]

_PACKAGE = Path(__file__).resolve().parents[1]
#: The store's table of lower bounds (one per case).
LIMITS = KeyedTable("limits", "bound_json")
#: The store's table of achievable references (one per case).
ACHIEVABLE = KeyedTable("achievable", "result_json")
#: The fields :func:`with_limits` adds to a run's row.
LIMIT_FIELDS = ("lower_bound_mm", "rmse_over_bound", "bound_scope_ok")
#: The fields :func:`with_achievable` adds to a run's row.
ACHIEVABLE_FIELDS = ("achievable_mm", "rmse_over_achievable")


def _ratio(row: dict, reference: float) -> float:
    rmse = row.get("rmse_mm")
    return (float(rmse) / reference if isinstance(rmse, (int, float)) and math.isfinite(reference)
            and reference > 0 else math.nan)


def _figure(rec: dict | None) -> float:
    return math.nan if rec is None or rec.get("error") else float(rec["rmse_mm"])


def _failed(exc: Exception) -> dict:
    return {"error": f"{type(exc).__name__}: {exc}", "rmse_mm": math.nan}


def limits_version() -> str:
    """SHA-256 (16 hex digits) of the bound's source: a changed bound is recomputed."""
    return source_hash(("analysis/limits.py",), _PACKAGE)


def limit_key(ri, tightenings: tuple) -> str:
    """The key of the bound of run input ``ri``'s case."""
    return input_digest({"scenario": ri.scenario.to_mapping(), "plant": ri.plant.to_dict(),
                         "tightenings": list(tightenings), "version": limits_version()})


def compute_limit(ri, tightenings: tuple) -> dict:
    """The bound of ``ri``'s case as a dict (runs on a worker); an exception is recorded."""
    from hpea_analysis.analysis.limits import lower_bound

    try:
        return lower_bound(ri.scenario, ri.plant, tightenings=tightenings).to_dict()
    except Exception as exc:  # counted and stored, never hidden
        return _failed(exc)


def with_limits(row: dict, bound: dict | None) -> dict:
    """``row`` (a run's figures) with :data:`LIMIT_FIELDS` added from its case's ``bound``."""
    lb = _figure(bound)
    return {**row, "lower_bound_mm": lb, "rmse_over_bound": _ratio(row, lb),
            # a row without the count (an older code version, a failed run) is not known in scope
            "bound_scope_ok": row.get("end_stop_steps") == 0}


# ---------------------------------------------------------------------------- achievable reference

def achievable_version() -> str:
    """SHA-256 (16 hex digits) of the achievable reference's source (its settings' defaults
    live there too): a changed optimiser is recomputed."""
    return source_hash(("analysis/achievable.py",), _PACKAGE)


def achievable_key(ri) -> str:
    """The key of the achievable reference of run input ``ri``'s case."""
    return input_digest({"scenario": ri.scenario.to_mapping(), "plant": ri.plant.to_dict(),
                         "version": achievable_version()})


def compute_achievable(ri) -> dict:
    """The achievable reference of ``ri``'s case as a dict (runs on a worker; the defaults of
    :func:`~hpea_analysis.analysis.achievable.achievable`, as ``make limits`` uses; seeded by
    its own closed-loop runs on the drawn plant, since a study row keeps no inputs); an
    exception is recorded."""
    from hpea_analysis.analysis.achievable import achievable

    try:
        return achievable(ri.scenario, ri.plant).to_dict()
    except Exception as exc:  # counted and stored, never hidden
        return _failed(exc)


def with_achievable(row: dict, rec: dict | None) -> dict:
    """``row`` with :data:`ACHIEVABLE_FIELDS` added from its case's achievable reference ``rec``."""
    ach = _figure(rec)
    return {**row, "achievable_mm": ach, "rmse_over_achievable": _ratio(row, ach)}
