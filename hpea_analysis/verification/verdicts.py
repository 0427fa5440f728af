"""Verdicts as data: the rows of the verification table and their JSON records.

:func:`assemble_rows` turns ``(source, record)`` pairs into one :class:`Row` per registry
entry; a row nobody measured is a failing row with figure ``"not measured"``, never skipped.
Each record gets a :class:`Judgement` (:func:`judge`): its
:class:`~hpea_analysis.checks.Verdict` (pass, finding, fail) and the reason, from the record
and the expected findings (:mod:`~hpea_analysis.verification.findings`); row V31 is the
findings re-measured (:func:`findings_record`). :func:`records` gives the rows as
``verification.json`` records. Timing figures (V18) are kept out of the deterministic fields:
a timing row's figure is written as ``figure_ms`` (V24). Nothing here measures or renders.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np

from hpea_analysis.checks import CheckResult, Verdict
from hpea_analysis.formatting import fmt_figure as _fmt
from hpea_analysis.verification.findings import FINDINGS_ROW, Finding, default_findings
from hpea_analysis.verification.registry import REGISTRY, CheckSpec

__all__ = ["NOT_MEASURED", "Row", "Judgement", "judge", "findings_record", "assemble_rows", "records",
           "not_measured", "is_not_measured", "format_figure", "row_of"]

NOT_MEASURED = "not measured"


@dataclass(frozen=True)
class Judgement:
    """The verdict of one record: :class:`~hpea_analysis.checks.Verdict`, the reason in words,
    and the expected finding it was judged against (None when there is none)."""

    verdict: Verdict
    reason: str
    finding: Finding | None = None


def _real(v) -> float | None:
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
        return None
    f = float(v)
    return f if math.isfinite(f) else None


def judge(c: CheckResult, finding: Finding | None = None) -> Judgement:
    """The verdict of record ``c``, given the expected finding with its id (if any).

    Without a finding: pass when the check passed, else fail. With one (strict, like a strict
    xfail): a finding when the check fails and its figure lies in the band; fail when the check
    passes (the finding vanished), when the figure is not a finite number or leaves the band
    (it moved), or when the record was not measured.
    """
    if is_not_measured(c):
        why = f"{c.figure}" + (f"; finding {finding.id} not re-measured" if finding else "")
        return Judgement(Verdict.FAIL, why, finding)
    if finding is None:
        return Judgement(Verdict.PASS, "", None) if c.passed else Judgement(
            Verdict.FAIL, f"threshold not met ({c.threshold})", None)
    fig = format_figure(c.figure)
    if c.passed:
        return Judgement(Verdict.FAIL, f"finding {finding.id} vanished: the check now passes (figure {fig}); "
                         "remove it from findings.toml", finding)
    x = _real(c.figure)
    if x is None:
        return Judgement(Verdict.FAIL, f"finding {finding.id}: figure {fig} is not a finite number", finding)
    if not finding.contains(x):
        return Judgement(Verdict.FAIL, f"finding {finding.id} moved: figure {fig} outside its band "
                         f"{finding.band_text()}", finding)
    return Judgement(Verdict.FINDING, f"finding {finding.id} ({finding.equation}): figure {fig} in its band "
                     f"{finding.band_text()}", finding)


@dataclass
class Row:
    """One row of the verification table: the registry entry and the records that measure it.

    ``primary`` are the records whose id equals the row id (or, when there are none, whose id
    starts with ``"<id>-"``); they decide ``passed`` and ``verdict``. ``supplementary`` are
    further records with a sub-id (e.g. ``"V16-T1"``, a finding about the paper's rounded
    constants) shown with the row but not deciding it (V31 judges their findings).
    ``judgements`` are the verdicts of ``primary + supplementary``, in that order.
    """

    spec: CheckSpec
    primary: list = field(default_factory=list)
    supplementary: list = field(default_factory=list)
    source: str = ""
    judgements: list = field(default_factory=list)

    @property
    def measured(self) -> bool:
        return bool(self.primary) and not any(is_not_measured(c) for c in self.primary)

    @property
    def passed(self) -> bool:
        """The check's own threshold is met by every primary record (before findings)."""
        return self.measured and all(bool(c.passed) for c in self.primary)

    def judgement_of(self, c: CheckResult) -> Judgement:
        """The judgement of one of the row's records (judged now when the row has none)."""
        for k, other in enumerate(self.primary + self.supplementary):
            if other is c and k < len(self.judgements):
                return self.judgements[k]
        return judge(c)

    @property
    def verdict(self) -> Verdict:
        """Fail when the row is not measured or a primary record fails; finding when a primary
        record is an expected finding; pass otherwise."""
        if not self.measured:
            return Verdict.FAIL
        vs = [self.judgement_of(c).verdict for c in self.primary]
        if Verdict.FAIL in vs:
            return Verdict.FAIL
        return Verdict.FINDING if Verdict.FINDING in vs else Verdict.PASS

    @property
    def reason(self) -> str:
        """Why the row is not a plain pass (the primary records' reasons), else ``""``."""
        if not self.primary:
            return NOT_MEASURED
        return "; ".join(j.reason for j in (self.judgement_of(c) for c in self.primary)
                         if j.verdict is not Verdict.PASS and j.reason)

    @property
    def findings(self) -> list[Finding]:
        """The expected findings judged on this row's records (primary and supplementary)."""
        return [j.finding for j in (self.judgement_of(c) for c in self.primary + self.supplementary)
                if j.finding is not None]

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


def findings_record(spec: CheckSpec, checks: list[CheckResult], findings: Iterable[Finding]) -> CheckResult:
    """Row V31: every expected finding re-measured on ``checks``.

    Figure: the number of findings that do not reproduce (no record, the check passes, or the
    figure is outside the band); passes when it is 0. ``details`` gives each finding's verdict
    and reason.
    """
    by_id: dict[str, list[CheckResult]] = {}
    for c in checks:
        by_id.setdefault(c.id, []).append(c)
    det: dict[str, Any] = {}
    bad = 0
    for f in findings:
        got = by_id.get(f.id, [])
        js = [judge(c, f) for c in got] or [Judgement(Verdict.FAIL, f"finding {f.id}: no record {f.id} measured", f)]
        worst = next((j for j in js if j.verdict is Verdict.FAIL), js[0])
        bad += worst.verdict is Verdict.FAIL
        det[f.id] = {"verdict": worst.verdict.value, "reason": worst.reason, "band": [f.lo, f.hi], "unit": f.unit,
                     "figure": [_json_fig(c.figure) for c in got]}
    return CheckResult(spec.id, "expected findings that do not reproduce within their band", bad,
                       spec.threshold, bad == 0, ", ".join(spec.tests), own_threshold=spec.own_threshold,
                       details=det)


def assemble_rows(checks_by_source: Iterable[tuple[str, CheckResult]],
                  registry: tuple[CheckSpec, ...] = REGISTRY,
                  findings: Iterable[Finding] | None = None) -> list[Row]:
    """One :class:`Row` per registry entry from ``(source section, record)`` pairs, each
    record judged against the expected ``findings`` (default: the shipped
    ``hpea_analysis/data/findings.toml``); the derived row V31 is computed from them.

    A record whose id matches no registry row raises ``ValueError`` (a typo in a section must
    not vanish from the table).
    """
    findings = default_findings() if findings is None else tuple(findings)
    by_finding = {f.id: f for f in findings}
    rows = {s.id: Row(s) for s in registry}
    exact: dict[str, list] = {k: [] for k in rows}
    sub: dict[str, list] = {k: [] for k in rows}
    src: dict[str, list] = {k: [] for k in rows}
    measured: list[CheckResult] = []
    for source, c in checks_by_source:
        rid = row_of(c.id)
        if rid not in rows:
            raise ValueError(f"check record id {c.id!r} (from {source!r}) matches no VERIFICATION.md row")
        if rows[rid].spec.derived:
            continue  # judged from the other rows below, never provided
        (exact if c.id == rid else sub)[rid].append(c)
        measured.append(c)
        if source not in src[rid]:
            src[rid].append(source)
    for rid, row in rows.items():
        if row.spec.derived and rid == FINDINGS_ROW:
            row.primary = [findings_record(row.spec, measured, findings)]
            row.source = "findings"
        elif exact[rid]:
            row.primary, row.supplementary = exact[rid], sub[rid]
        else:
            row.primary, row.supplementary = sub[rid], []
        if not row.spec.derived:
            row.source = ", ".join(src[rid])
        row.judgements = [judge(c, by_finding.get(c.id)) for c in row.primary + row.supplementary]
        if row.spec.derived and row.judgements and row.judgements[0].verdict is Verdict.FAIL:
            bad = [d["reason"] for d in row.primary[0].details.values() if d["verdict"] == Verdict.FAIL.value]
            row.judgements[0] = Judgement(Verdict.FAIL, f"{len(bad)} finding(s) do not reproduce: " + "; ".join(bad))
    return [rows[s.id] for s in registry]


def records(rows: list[Row]) -> list[dict[str, Any]]:
    """``verification.json`` records: id, what, verdict (``"pass"``, ``"finding"``, ``"fail"``),
    passed (the threshold is met, before findings), figure (``figure_ms`` for timing rows),
    threshold, own_threshold, test, source; ``reason`` when the verdict is not a pass,
    ``findings`` when an expected finding was judged on the row, ``parts`` (one per record)
    when there are several."""
    out = []
    for r in rows:
        rec: dict[str, Any] = {"id": r.spec.id, "what": r.spec.check, "passed": bool(r.passed),
                               "measured": bool(r.measured), "threshold": r.spec.threshold,
                               "own_threshold": bool(r.spec.own_threshold), "test": r.tests,
                               "source": r.source or "none", "verdict": r.verdict.value}
        if r.verdict is not Verdict.PASS:
            rec["reason"] = r.reason
        if r.findings:
            rec["findings"] = [f.to_json() for f in r.findings]
        key = "figure_ms" if r.spec.timing and r.measured else "figure"
        rec[key] = _json_fig(r.figure)
        if r.spec.timing and r.measured:
            rec["figure"] = "wall-clock (see figure_ms and timings.json)"
        if len(r.primary) > 1 or r.supplementary:
            parts = []
            for c in r.primary + r.supplementary:
                pk = "figure_ms" if r.spec.timing else "figure"
                j = r.judgement_of(c)
                parts.append({"id": c.id, "what": c.what, pk: _json_fig(c.figure),
                              "passed": bool(c.passed), "threshold": c.threshold,
                              "decides_row": c in r.primary, "verdict": j.verdict.value,
                              "reason": j.reason})
            rec["parts"] = parts
        if r.spec.derived and r.primary:
            rec["details"] = r.primary[0].details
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

