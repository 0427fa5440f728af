"""The cases of a study's stored rows: which cases every controller finished, their factors.

A *complete case* is a case (one factor point, :mod:`hpea_analysis.study.plan`) that every
controller of the study finished without an error (``completed`` and no ``error`` in its row).
Every judgement over cases (rankings, claims, the saturation region, the sensitivity) is made
on complete cases only, so that controllers are always compared on the same cases; the cases
left out are counted by :func:`hpea_analysis.study.summary.summarize`.
"""

from __future__ import annotations

import hashlib
import math

__all__ = ["row_ok", "complete_cases", "case_factors", "varying_factors", "rows_digest"]


def row_ok(r: dict) -> bool:
    """A stored run that finished without an error."""
    return bool(r["row"].get("completed")) and not r["row"].get("error")


def complete_cases(rows: list[dict], controllers) -> dict[int, dict[str, dict]]:
    """``{case: {controller: stored row}}`` of the cases every one of ``controllers`` finished
    without an error, by case index."""
    by_case: dict[int, dict[str, dict]] = {}
    for r in rows:
        by_case.setdefault(r["case"], {})[r["controller"]] = r
    return {i: cs for i, cs in sorted(by_case.items())
            if all(c in cs and row_ok(cs[c]) for c in controllers)}


def case_factors(case: dict[str, dict]) -> dict[str, float]:
    """The factor values of a case (``"group.name": value``; equal for its controllers by the
    plan's construction: every controller runs the same case)."""
    return dict(next(iter(case.values()))["factors"])


def varying_factors(cases: dict[int, dict[str, dict]]) -> tuple[list[str], list[str]]:
    """``(varying, constant)``: the factor names whose finite values differ over ``cases``, and
    those that take one value (excluded from a sensitivity: nothing to attribute to them)."""
    names: list[str] = []
    values: dict[str, set] = {}
    for cs in cases.values():
        for k, v in case_factors(cs).items():
            if k not in values:
                names.append(k)
                values[k] = set()
            if isinstance(v, (int, float)) and math.isfinite(v):
                values[k].add(float(v))
    varying = [k for k in sorted(names) if len(values[k]) > 1]
    constant = [k for k in sorted(names) if len(values[k]) <= 1]
    return varying, constant


def rows_digest(rows: list[dict]) -> str:
    """SHA-256 (16 hex digits) of the sorted run keys: which stored runs a summary was made of
    (a run's key covers its inputs and the code version)."""
    h = hashlib.sha256()
    for k in sorted(r["key"] for r in rows):
        h.update(k.encode())
    return h.hexdigest()[:16]
