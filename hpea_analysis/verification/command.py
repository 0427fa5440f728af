"""``hpea verify``: run the quick checks, print the table, write ``verification.json``.

A CI gate: every row has a verdict (pass, finding, fail; :class:`~hpea_analysis.checks.Verdict`)
and the exit status is 0 exactly when no row fails. Expected findings about the paper come
from ``hpea_analysis/data/findings.toml`` or ``--findings FILE`` (V31).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from hpea_analysis.checks import Verdict
from hpea_analysis.control.config import load_config
from hpea_analysis.files import OutputPathError, canonical_json, check_output_dir, check_output_file, write_text
from hpea_analysis.params import Params
from hpea_analysis.verification.findings import Finding, load_findings
from hpea_analysis.verification.measurers import quick_checks
from hpea_analysis.verification.registry import REGISTRY
from hpea_analysis.verification.verdicts import Row, records

__all__ = ["verify_document", "print_table", "cli_verify"]


def _verify_out(path) -> Path | None:
    """Where ``hpea verify --out`` writes: a ``.json`` file path (its folder must exist), or a
    folder (existing, or to be created in an existing parent) that receives ``verification.json``."""
    if path is None:
        return None
    path = Path(path)
    if path.is_dir():
        return check_output_file(path / "verification.json", "--out")
    if path.suffix == ".json":
        return check_output_file(path, "--out")
    if path.exists():
        raise OutputPathError(f"--out {str(path)!r} is a file without the .json suffix")
    if not path.parent.is_dir():
        raise OutputPathError(f"--out {str(path)!r}: folder {str(path.parent)!r} does not exist")
    check_output_dir(path, "--out")
    return path / "verification.json"


def verify_document(rows: list[Row], p: Params, findings: tuple[Finding, ...] = ()) -> dict[str, Any]:
    """The JSON of ``hpea verify`` (``--out`` and ``--json``): the quick rows' records with
    their verdicts, every other row listed as not run by ``hpea verify`` (``passed`` and
    ``verdict`` null), the expected findings used, and a summary whose ``failed`` (the rows
    with verdict fail) decides the exit status."""
    from hpea_analysis.params import params_hash

    recs = {r["id"]: r for r in records(rows)}
    for r in recs.values():
        r["run_by_verify"] = True
    for s in REGISTRY:
        if s.id not in recs:
            recs[s.id] = {"id": s.id, "what": s.check, "passed": None, "measured": False, "verdict": None,
                          "figure": "not run by hpea verify (a report check)", "threshold": s.threshold,
                          "own_threshold": s.own_threshold, "test": list(s.tests), "source": "report",
                          "run_by_verify": False}
    ordered = [recs[s.id] for s in REGISTRY]
    run = [r for r in ordered if r["run_by_verify"]]
    by_verdict = {v.value: [r["id"] for r in run if r["verdict"] == v.value] for v in Verdict}
    return {"records": ordered, "params_hash": params_hash(p),
            "findings": [f.to_json() for f in findings],
            "summary": {"run": len(run), "passed": sum(bool(r["passed"]) for r in run),
                        "verdicts": {k: len(v) for k, v in by_verdict.items()},
                        "findings": by_verdict[Verdict.FINDING.value],
                        "failed": by_verdict[Verdict.FAIL.value],
                        "not_run": [r["id"] for r in ordered if not r["run_by_verify"]]}}


def _clip(text: str, width: int) -> str:
    return text if len(text) <= width else text[:width - 3] + "..."


def print_table(rows: list[Row], doc: dict[str, Any], wall: dict[str, float], file=None) -> None:
    """The human table of ``hpea verify``: one line per row (id, name, verdict, figure,
    threshold), the reason under each row that is not a plain pass, and a summary line that
    says which rows make the exit status non-zero."""
    file = sys.stdout if file is None else file
    fw = min(max(len(r.figure_text()) for r in rows), 40)
    nw = min(max(len(r.spec.check) for r in rows), 36)
    print(f"{'id':<4} {'name':<{nw}} {'verdict':<7} {'figure':<{fw}} threshold", file=file)
    for r in rows:
        print(f"{r.spec.id:<4} {_clip(r.spec.check, nw):<{nw}} {r.verdict.value:<7} "
              f"{_clip(r.figure_text(), fw):<{fw}} {r.spec.threshold}", file=file)
        if r.verdict is not Verdict.PASS and r.reason:
            print(f"{'':<4}   {r.verdict.value}: {r.reason}", file=file)
        for c in r.supplementary:
            j = r.judgement_of(c)
            if j.verdict is not Verdict.PASS:
                print(f"{'':<4}   {c.id} (shown with the row, judged by V31) {j.verdict.value}: {j.reason}", file=file)
    sm = doc["summary"]
    n = sm["verdicts"]
    line = (f"hpea verify: {n['pass']} pass, {n['finding']} finding(s), {n['fail']} fail of {sm['run']} quick "
            "checks")
    if sm["findings"]:
        line += f"; expected findings about the paper: {', '.join(sm['findings'])}"
    line += (f"; exit 1 because of: {', '.join(sm['failed'])}" if sm["failed"]
             else "; exit 0 (findings are not failures)")
    line += f"; report-only rows: {', '.join(sm['not_run'])} ({sum(wall.values()):.1f} s)"
    print(line, file=file)


def cli_verify(args) -> int:
    """``hpea verify [--params FILE] [--findings FILE] [--out PATH] [--json]``: run the quick
    checks, print the table (``--json``: the machine-readable document instead, on stdout),
    write ``verification.json``; exit 0 exactly when no row's verdict is fail (an expected
    finding within its band is not a failure), 1 otherwise.

    Bad parameters, a bad findings file or an unusable ``--out`` raise :class:`HPEAInputError`
    (exit 2) before any check runs; the JSON is written atomically after all checks, so no
    partial file remains.
    """
    p = load_config(getattr(args, "params", None)).params
    findings = load_findings(getattr(args, "findings", None))
    out = _verify_out(getattr(args, "out", None))
    as_json = bool(getattr(args, "json", False))
    rows, wall = quick_checks(p, findings=findings)
    doc = verify_document(rows, p, findings)
    text = canonical_json(doc)
    if as_json:
        sys.stdout.write(text)
    else:
        print_table(rows, doc, wall)
    if out is not None:
        out.parent.mkdir(parents=False, exist_ok=True)
        write_text(out, text)
        print(f"written: {out}", file=sys.stderr if as_json else sys.stdout)
    return 0 if not doc["summary"]["failed"] else 1
