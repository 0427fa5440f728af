"""The report's verification table: one row per docs/VERIFICATION.md check.

It renders verdicts that :mod:`hpea_analysis.verification` computes (rows, their
:class:`~hpea_analysis.checks.Verdict` and records from
:func:`~hpea_analysis.verification.verdicts.assemble_rows` and
:func:`~hpea_analysis.verification.verdicts.records`, the expected findings of
``hpea_analysis/data/findings.toml``); it decides nothing itself.
"""

from __future__ import annotations

from hpea_analysis.checks import Verdict
from hpea_analysis.params import params_hash
from hpea_analysis.report.blocks import Bullets, Section, Table, Text
from hpea_analysis.verification.measurers import MEASURERS, report_measurements, report_table
from hpea_analysis.verification.verdicts import format_figure, is_not_measured, records

__all__ = ["verification_section"]


def verification_section(ctx) -> Section:
    """The report's verification table: one row per VERIFICATION.md check.

    Records come from the sections built before this one (``ctx.cache["sections"]``) and from
    the verification measurers: always for the rows it owns (V6-V10, V19-V21), otherwise only for
    rows no section measured. A row nobody measured is failing with figure "not measured".
    Writes ``verification.json``.
    """
    built = [s for s in ctx.cache.get("sections", []) if s.key != "verification"]
    pairs = [(s.key, c) for s in built for c in s.checks]
    todo = report_measurements(pairs)
    bar = ctx.progress.stage("verification measurements", total=len({s.measure for s in todo}))
    with bar:
        table = report_table(ctx.params, pairs, todo, quick=ctx.quick, after_each=lambda: bar.update(1))
    rows, own, missing, wall = table.rows, table.own, table.missing, table.wall
    sec = Section("verification", "Verification table (VERIFICATION.md)")
    n_pass = sum(r.passed for r in rows)
    failing = [r.spec.id for r in rows if not r.passed]
    unmeasured = [r.spec.id for r in rows if not r.measured]
    by_verdict = {v.value: [r.spec.id for r in rows if r.verdict is v] for v in Verdict}
    sec.blocks.append(Text(
        f"One row per check of VERIFICATION.md: **{len(by_verdict['pass'])} pass, "
        f"{len(by_verdict['finding'])} expected finding(s), {len(by_verdict['fail'])} fail** of {len(rows)}. "
        "A *finding* is a check that fails because of the paper's own design or printed constants, "
        "documented with its accepted band in `hpea_analysis/data/findings.toml`; a finding that no longer "
        "reproduces or leaves its band is a *fail* (V31). A row that could not be "
        "measured is failing with figure \"not measured\"; none is skipped or loosened. Thresholds marked "
        "(*) are our own engineering choices. The figure is the worst case over everything checked (a "
        "count of problem cases where the check is a set of cases); rows measured by several sections "
        "show each figure and pass only if all pass. `hpea verify` runs the quick rows and exits non-zero "
        "exactly when a row fails."))
    table_rows = []
    for r in rows:
        fig = r.figure_text()
        if r.spec.timing and r.measured:
            fig += " (wall clock)"
        table_rows.append([r.spec.id, r.spec.check, fig, r.spec.threshold, r.verdict.value,
                           ", ".join(r.tests) or "none", r.source or "none"])
    sec.blocks.append(Table(["id", "check", "measured figure", "threshold", "verdict", "backing test",
                             "measured by"], table_rows))
    sup = [[r.spec.id, r.spec.check, c.id, c.what, format_figure(c.figure), c.threshold,
            r.judgement_of(c).verdict.value] for r in rows for c in r.supplementary]
    if sup:
        sec.blocks.append(Table(["row", "check", "record", "what", "figure", "threshold", "verdict"], sup,
                                caption="Further records (findings shown with a row, not deciding it)"))
    found = [(r, f) for r in rows for f in r.findings]
    if found:
        sec.blocks.append(Table(
            ["finding", "check", "paper", "figure", "band", "verdict", "why"],
            [[f.id, r.spec.check, f.equation, f.figure, f.band_text(),
              next(r.judgement_of(c).verdict.value for c in r.primary + r.supplementary if c.id == f.id), f.why]
             for r, f in found],
            caption="Expected findings about the paper (hpea_analysis/data/findings.toml, V31)"))
    notes = []
    for r in rows:
        for c in r.primary:
            if c in own and not is_not_measured(c):
                fn = MEASURERS.get(r.spec.measure)
                if fn is not None and fn.__doc__:
                    notes.append(f"{r.spec.id}: {fn.__doc__.strip().splitlines()[0]}")
    if notes:
        sec.blocks.append(Text("**Measured here** (hpea_analysis.verification):"))
        sec.blocks.append(Bullets(list(dict.fromkeys(notes))))
    if by_verdict["fail"]:
        sec.blocks.append(Text("**Failing rows:** " + "; ".join(
            f"{r.spec.id} ({r.spec.check}): {r.reason}" for r in rows if r.verdict is Verdict.FAIL)
                               + (f"; not measured: {', '.join(unmeasured)}" if unmeasured else "") + "."))
    recs = records(rows)
    summary = {"rows": len(rows), "passed": n_pass, "failing": failing, "not_measured": unmeasured,
               "verdicts": {k: len(v) for k, v in by_verdict.items()}, "finding_rows": by_verdict["finding"],
               "failed": by_verdict["fail"]}
    sec.json_files["verification.json"] = {
        "records": recs, "params_hash": params_hash(ctx.params), "quick": bool(ctx.quick), "summary": summary}
    sec.results = dict(summary)
    sec.checks = [c for c in own + missing]
    sec.timings = dict(sorted(wall.items()))
    return sec
