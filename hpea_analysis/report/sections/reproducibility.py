"""Report section V24: this report's JSON against the previous report in the same output folder."""

from __future__ import annotations

import json
from pathlib import Path

from hpea_analysis.checks import CheckResult
from hpea_analysis.params import params_hash
from hpea_analysis.report.blocks import Section, Table, Text
from hpea_analysis.report.context import ReportContext
from hpea_analysis.report.provenance import git_describe, package_versions
from hpea_analysis.report.render import _as_written, strip_timing

__all__ = ["reproducibility_section"]


def reproducibility_section(ctx: ReportContext) -> Section:
    """V24: this report's JSON against the previous report in the same output folder.

    Compared: every JSON file and ``results.json`` entry of the sections built before this one,
    timing fields excluded, when the previous report was made from the same parameters and the
    same code (``manifest.json``: parameter hash, git describe, package versions). Without such
    a previous report the row is reported "not measured" (run ``make report`` twice).
    """
    sec = Section("reproducibility", "Reproducibility (V24)")
    what, thr = "two `make report` runs give identical JSON except timing fields", \
        "results identical except timing fields"
    test = "tests/test_report.py::test_two_runs_identical_except_timing"
    prev = Path(ctx.previous_dir) if ctx.previous_dir else None
    reason = ""
    if prev is None or not (prev / "manifest.json").is_file():
        reason = "no previous report in the output folder (run `make report` twice)"
    else:
        try:
            old_manifest = json.loads((prev / "manifest.json").read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            old_manifest, reason = {}, f"previous manifest unreadable ({exc})"
        now = {"params_hash": params_hash(ctx.params), "git_describe": git_describe(),
               "packages": package_versions()}
        changed = [k for k, v in now.items() if old_manifest.get(k) != v]
        if not reason and changed:
            reason = f"previous report made from other inputs ({', '.join(changed)} differ)"
    if reason:
        sec.blocks.append(Text(f"V24 not measured: {reason}."))
        sec.checks.append(CheckResult("V24", what, f"not measured: {reason}", thr, False, test))
        return sec
    try:
        old_results = json.loads((prev / "results.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        old_results = {}
    rows, differ = [], []
    for s in ctx.cache.get("sections", []):
        items = [(name, obj, prev / name) for name, obj in s.json_files.items()]
        for name, obj, path in items:
            try:
                old = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                old = None
            same = old is not None and strip_timing(old) == strip_timing(_as_written(obj))
            rows.append([name, "identical" if same else "DIFFERS"])
            if not same:
                differ.append(name)
        if s.results:
            same = strip_timing(old_results.get(s.key)) == strip_timing(_as_written(s.results))
            rows.append([f"results.json[{s.key}]", "identical" if same else "DIFFERS"])
            if not same:
                differ.append(f"results.json[{s.key}]")
    passed = bool(rows) and not differ
    sec.blocks.append(Text(f"This report against the previous one in the output folder (same parameters, "
                           f"code and packages): {len(rows) - len(differ)} of {len(rows)} JSON items identical "
                           "with timing fields excluded."))
    sec.blocks.append(Table(["item", "against the previous report"], rows))
    sec.checks.append(CheckResult("V24", what, float(len(differ)), thr, passed, test,
                                  details={"compared": len(rows), "differ": differ}))
    sec.results = {"compared": len(rows), "differ": differ}
    return sec
