"""The physical limit of every case of a study: the certified lower bound on the RMSE.

A bound depends on the case (its scenario and drawn plant), not on the controller, so it is
computed once per distinct (scenario, plant) of a plan, on the same Dask cluster as the runs,
and kept in the study's store (table ``limits``, keyed by the SHA-256 of the scenario, the
plant, the tightenings and the source of :mod:`hpea_analysis.analysis.limits`). The exports
join it to every run: ``lower_bound_mm``, ``rmse_over_bound`` and ``bound_scope_ok`` (the run
stayed off the end stops, the scope of the bound). A bound that fails is counted and stored
with its error, never dropped.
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
           "stored_limits", "with_limits", "LIMIT_FIELDS"]

_PACKAGE = Path(__file__).resolve().parents[1]
_SCHEMA = ("CREATE TABLE IF NOT EXISTS limits (key TEXT PRIMARY KEY, version TEXT NOT NULL, "
           "bound_json TEXT NOT NULL)")
#: The fields :func:`with_limits` adds to a run's row.
LIMIT_FIELDS = ("lower_bound_mm", "rmse_over_bound", "bound_scope_ok")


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
