"""Verdicts as data: the rows of the verification table and their JSON records.

:func:`assemble_rows` turns ``(source, record)`` pairs into one :class:`Row` per registry
entry; a row nobody measured is a failing row with figure ``"not measured"``, never skipped.
:func:`records` gives the rows as ``verification.json`` records. Timing figures (V18) are
kept out of the deterministic fields: a timing row's figure is written as ``figure_ms`` (V24).
Nothing here measures or renders.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np

from hpea_analysis.checks import CheckResult
from hpea_analysis.formatting import fmt_figure as _fmt
from hpea_analysis.verification.registry import REGISTRY, CheckSpec

__all__ = ["NOT_MEASURED", "Row", "assemble_rows", "records", "not_measured", "is_not_measured",
           "format_figure", "row_of"]

NOT_MEASURED = "not measured"


@dataclass
class Row:
    """One row of the verification table: the registry entry and the records that measure it.

    ``primary`` are the records whose id equals the row id (or, when there are none, whose id
    starts with ``"<id>-"``); they decide ``passed``. ``supplementary`` are further records
    with a sub-id (e.g. ``"V16-T1"``, a finding about the paper's rounded constants) shown
    with the row but not deciding it.
    """

    spec: CheckSpec
    primary: list = field(default_factory=list)
    supplementary: list = field(default_factory=list)
    source: str = ""

    @property
    def measured(self) -> bool:
        return bool(self.primary) and not any(is_not_measured(c) for c in self.primary)

    @property
    def passed(self) -> bool:
        return self.measured and all(bool(c.passed) for c in self.primary)

    @property
    def figure(self):
        if not self.primary:
            return NOT_MEASURED
        if len(self.primary) == 1:
            return self.primary[0].figure
        return [c.figure for c in self.primary]

    def figure_text(self) -> str:
        if not self.primary:
            return NOT_MEASURED
        parts = [format_figure(c.figure) for c in self.primary]
        if len(parts) == 1:
            return parts[0]
        return "; ".join(f"{c.what}: {p}" for c, p in zip(self.primary, parts))

    @property
    def tests(self) -> list[str]:
        t = list(self.spec.tests)
        for c in self.primary:
            for n in str(c.test).split(","):
                n = n.strip()
                if n and n not in t:
                    t.append(n)
        return t


def is_not_measured(c: CheckResult) -> bool:
    return isinstance(c.figure, str) and c.figure.startswith(NOT_MEASURED)


def format_figure(v) -> str:
    """A figure as the report tables print it."""
    return _fmt(bool(v) if isinstance(v, np.bool_) else v)


def not_measured(spec: CheckSpec, reason: str) -> CheckResult:
    """A failing record for a row that could not be measured (VERIFICATION.md: never skipped)."""
    return CheckResult(spec.id, spec.check, f"{NOT_MEASURED}: {reason}" if reason else NOT_MEASURED,
                       spec.threshold, False, ", ".join(spec.tests) or "none yet",
                       own_threshold=spec.own_threshold, details={"reason": reason})


def row_of(check_id: str) -> str:
    m = re.match(r"^(V\d+)", str(check_id))
    return m.group(1) if m else str(check_id)


def assemble_rows(checks_by_source: Iterable[tuple[str, CheckResult]],
                  registry: tuple[CheckSpec, ...] = REGISTRY) -> list[Row]:
    """One :class:`Row` per registry entry from ``(source section, record)`` pairs.

    A record whose id matches no registry row raises ``ValueError`` (a typo in a section must
    not vanish from the table).
    """
    rows = {s.id: Row(s) for s in registry}
    exact: dict[str, list] = {k: [] for k in rows}
    sub: dict[str, list] = {k: [] for k in rows}
    src: dict[str, list] = {k: [] for k in rows}
    for source, c in checks_by_source:
        rid = row_of(c.id)
        if rid not in rows:
            raise ValueError(f"check record id {c.id!r} (from {source!r}) matches no VERIFICATION.md row")
        (exact if c.id == rid else sub)[rid].append(c)
        if source not in src[rid]:
            src[rid].append(source)
    for rid, row in rows.items():
        if exact[rid]:
            row.primary, row.supplementary = exact[rid], sub[rid]
        else:
            row.primary, row.supplementary = sub[rid], []
        row.source = ", ".join(src[rid])
    return [rows[s.id] for s in registry]


def records(rows: list[Row]) -> list[dict[str, Any]]:
    """``verification.json`` records: id, what, passed, figure (``figure_ms`` for timing rows),
    threshold, own_threshold, test, source, parts (one per primary record)."""
    out = []
    for r in rows:
        rec: dict[str, Any] = {"id": r.spec.id, "what": r.spec.check, "passed": bool(r.passed),
                               "measured": bool(r.measured), "threshold": r.spec.threshold,
                               "own_threshold": bool(r.spec.own_threshold), "test": r.tests,
                               "source": r.source or "none"}
        key = "figure_ms" if r.spec.timing and r.measured else "figure"
        rec[key] = _json_fig(r.figure)
        if r.spec.timing and r.measured:
            rec["figure"] = "wall-clock (see figure_ms and timings.json)"
        if len(r.primary) > 1 or r.supplementary:
            parts = []
            for c in r.primary + r.supplementary:
                pk = "figure_ms" if r.spec.timing else "figure"
                parts.append({"id": c.id, "what": c.what, pk: _json_fig(c.figure),
                              "passed": bool(c.passed), "threshold": c.threshold,
                              "decides_row": c in r.primary})
            rec["parts"] = parts
        out.append(rec)
    return out


def _json_fig(v):
    if isinstance(v, (list, tuple)):
        return [_json_fig(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return f if math.isfinite(f) else str(f)
    return str(v)

