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

import hashlib
import json
import math
from pathlib import Path
from typing import Iterable

from hpea_analysis._sources import source_hash
from hpea_analysis.analysis.limits import DEFAULT_TIGHTENINGS  # runs off the end stops (bound_scope_ok)
from hpea_analysis.files import json_clean

__all__ = ["DEFAULT_TIGHTENINGS", "limit_key", "limits_version", "missing_limits", "compute_limit", "store_limits",
           "stored_limits", "with_limits", "LIMIT_FIELDS", "ACHIEVABLE_FIELDS", "achievable_version",
           "achievable_key", "missing_achievable", "compute_achievable", "store_achievable",
           "stored_achievable", "with_achievable"]

_PACKAGE = Path(__file__).resolve().parents[1]
_SCHEMA = ("CREATE TABLE IF NOT EXISTS limits (key TEXT PRIMARY KEY, version TEXT NOT NULL, "
           "bound_json TEXT NOT NULL)")
#: The fields :func:`with_limits` adds to a run's row.
LIMIT_FIELDS = ("lower_bound_mm", "rmse_over_bound", "bound_scope_ok")
_ACH_SCHEMA = ("CREATE TABLE IF NOT EXISTS achievable (key TEXT PRIMARY KEY, version TEXT NOT NULL, "
               "result_json TEXT NOT NULL)")
#: The fields :func:`with_achievable` adds to a run's row.
ACHIEVABLE_FIELDS = ("achievable_mm", "rmse_over_achievable")


def limits_version() -> str:
    """SHA-256 (16 hex digits) of the bound's source: a changed bound is recomputed."""
    return source_hash(("analysis/limits.py",), _PACKAGE)


def limit_key(ri, tightenings: tuple) -> str:
    """The key of the bound of run input ``ri``'s case."""
    doc = {"scenario": ri.scenario.to_mapping(), "plant": ri.plant.to_dict(),
           "tightenings": list(tightenings), "version": limits_version()}
    blob = json.dumps(json_clean(doc), sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def _ensure(con) -> None:
    con.execute(_SCHEMA)
    con.commit()


def stored_limits(con) -> dict[str, dict]:
    """Every stored bound: key -> :meth:`LowerBound.to_dict` (or ``{"error": ...}``)."""
    _ensure(con)
    return {k: json.loads(b) for k, b in con.execute("SELECT key, bound_json FROM limits")}


def missing_limits(runs: Iterable, con, tightenings: tuple) -> dict[str, object]:
    """key -> one run input of each case whose bound is not stored yet."""
    have = set(stored_limits(con))
    out: dict[str, object] = {}
    for ri in runs:
        k = limit_key(ri, tightenings)
        if k not in have and k not in out:
            out[k] = ri
    return out


def compute_limit(ri, tightenings: tuple) -> dict:
    """The bound of ``ri``'s case as a dict (runs on a worker); an exception is recorded."""
    from hpea_analysis.analysis.limits import lower_bound

    try:
        return lower_bound(ri.scenario, ri.plant, tightenings=tightenings).to_dict()
    except Exception as exc:  # counted and stored, never hidden
        return {"error": f"{type(exc).__name__}: {exc}", "rmse_mm": math.nan}


def store_limits(con, results: dict[str, dict]) -> None:
    _ensure(con)
    v = limits_version()
    con.executemany("INSERT OR REPLACE INTO limits (key, version, bound_json) VALUES (?, ?, ?)",
                    [(k, v, json.dumps(json_clean(b), sort_keys=True)) for k, b in results.items()])
    con.commit()


def with_limits(row: dict, bound: dict | None) -> dict:
    """``row`` (a run's figures) with :data:`LIMIT_FIELDS` added from its case's ``bound``."""
    lb = math.nan if bound is None or bound.get("error") else float(bound["rmse_mm"])
    rmse = row.get("rmse_mm")
    ratio = (float(rmse) / lb if isinstance(rmse, (int, float)) and math.isfinite(lb) and lb > 0
             else math.nan)
    return {**row, "lower_bound_mm": lb, "rmse_over_bound": ratio,
            # a row without the count (an older code version, a failed run) is not known in scope
            "bound_scope_ok": row.get("end_stop_steps") == 0}


# ---------------------------------------------------------------------------- achievable reference

def achievable_version() -> str:
    """SHA-256 (16 hex digits) of the achievable reference's source (its settings' defaults
    live there too): a changed optimiser is recomputed."""
    return source_hash(("analysis/achievable.py",), _PACKAGE)


def achievable_key(ri) -> str:
    """The key of the achievable reference of run input ``ri``'s case."""
    doc = {"scenario": ri.scenario.to_mapping(), "plant": ri.plant.to_dict(),
           "version": achievable_version()}
    blob = json.dumps(json_clean(doc), sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def _ensure_achievable(con) -> None:
    con.execute(_ACH_SCHEMA)
    con.commit()


def stored_achievable(con) -> dict[str, dict]:
    """Every stored achievable reference: key -> :meth:`Achievable.to_dict` (or ``{"error": ...}``)."""
    _ensure_achievable(con)
    return {k: json.loads(b) for k, b in con.execute("SELECT key, result_json FROM achievable")}


def missing_achievable(runs: Iterable, con) -> dict[str, object]:
    """key -> one run input of each case whose achievable reference is not stored yet."""
    have = set(stored_achievable(con))
    out: dict[str, object] = {}
    for ri in runs:
        k = achievable_key(ri)
        if k not in have and k not in out:
            out[k] = ri
    return out


def compute_achievable(ri) -> dict:
    """The achievable reference of ``ri``'s case as a dict (runs on a worker; the defaults of
    :func:`~hpea_analysis.analysis.achievable.achievable`, as ``make limits`` uses; seeded by
    its own closed-loop runs on the drawn plant, since a study row keeps no inputs); an
    exception is recorded."""
    from hpea_analysis.analysis.achievable import achievable

    try:
        return achievable(ri.scenario, ri.plant).to_dict()
    except Exception as exc:  # counted and stored, never hidden
        return {"error": f"{type(exc).__name__}: {exc}", "rmse_mm": math.nan}


def store_achievable(con, results: dict[str, dict]) -> None:
    _ensure_achievable(con)
    v = achievable_version()
    con.executemany("INSERT OR REPLACE INTO achievable (key, version, result_json) VALUES (?, ?, ?)",
                    [(k, v, json.dumps(json_clean(a), sort_keys=True)) for k, a in results.items()])
    con.commit()


def with_achievable(row: dict, rec: dict | None) -> dict:
    """``row`` with :data:`ACHIEVABLE_FIELDS` added from its case's achievable reference ``rec``."""
    ach = math.nan if rec is None or rec.get("error") else float(rec["rmse_mm"])
    rmse = row.get("rmse_mm")
    ratio = (float(rmse) / ach if isinstance(rmse, (int, float)) and math.isfinite(ach) and ach > 0
             else math.nan)
    return {**row, "achievable_mm": ach, "rmse_over_achievable": ratio}
