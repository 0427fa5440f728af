"""Report section V24: this report's JSON against the previous report in the same output folder,
when both were made from the same inputs (:func:`report_inputs`)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from hpea_analysis._sources import source_hash
from hpea_analysis.checks import CheckResult
from hpea_analysis.params import params_hash
from hpea_analysis.report.blocks import Section, Table, Text
from hpea_analysis.report.context import ReportContext
from hpea_analysis.report.provenance import package_versions
from hpea_analysis.report.render import _as_written, strip_timing
from hpea_analysis.report.runs import report_scenario

__all__ = ["INPUT_KEYS", "TIMING_DERIVED_SECTIONS", "NOT_COMPARABLE", "code_hash", "bench_hash",
           "report_inputs", "reproducibility_section"]

#: The inputs a report's results are a function of, as ``manifest.json`` records them under
#: ``"inputs"``: parameters, the scenario as sampled, the code, the packages, the benchmark file.
INPUT_KEYS = ("params_hash", "scenario_hash", "code_hash", "packages", "bench_hash")
#: Sections whose every item is derived from wall-clock measurements (the benchmark document
#: and the in-report timing run, their goal verdicts and V18's source): never compared (V24).
TIMING_DERIVED_SECTIONS = ("performance",)
#: The figure of a V24 record whose previous report was made from other inputs.
NOT_COMPARABLE = "not comparable"


def code_hash() -> str:
    """The source hash (:func:`~hpea_analysis._sources.source_hash`, 16 hex digits) of every
    ``.py`` file of the installed package: unlike ``git describe``, it changes with uncommitted
    edits."""
    return source_hash(["."])


def bench_hash(ctx: ReportContext) -> str | None:
    """SHA-256 of the benchmark document the performance section reads (``bench.json`` in the
    output folder or ``$HPEA_BENCH_JSON``); None when there is none."""
    from hpea_analysis.bench.run import default_bench_path

    path = default_bench_path(ctx.previous_dir)
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None


def report_inputs(ctx: ReportContext) -> dict:
    """The inputs of this report (:data:`INPUT_KEYS`); the scenario hash is over the sampled
    reference ``(x_d, v_d, a_d)`` on the plant grid, so a file and the same scenario in code
    agree, and a quick report (durations halved) differs from a full one."""
    def compute():
        ref = report_scenario(ctx).reference(ctx.params.dt_plant)
        h = hashlib.sha256()
        for a in (ref.x_d, ref.v_d, ref.a_d):
            h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
        return {"params_hash": params_hash(ctx.params), "scenario_hash": h.hexdigest(),
                "code_hash": code_hash(), "packages": package_versions(), "bench_hash": bench_hash(ctx)}

    return ctx.get("report_inputs", compute)


def _check(figure, passed: bool, details: dict) -> CheckResult:
    return CheckResult("V24", "two `make report` runs give identical JSON except timing fields", figure,
                       "results identical except timing fields", passed,
                       "tests/test_report.py::test_two_runs_identical_except_timing", details=details)


def reproducibility_section(ctx: ReportContext) -> Section:
    """V24: this report's JSON against the previous report in the same output folder.

    The previous report's inputs (``manifest.json["inputs"]``, :func:`report_inputs`) are
    compared first. Same inputs: every JSON file and ``results.json`` entry of the sections
    built before this one is compared, timing fields (:data:`~hpea_analysis.report.render.TIMING_KEY`)
    and timing-derived sections (:data:`TIMING_DERIVED_SECTIONS`) excluded; the check passes
    when none differs and fails otherwise. Other inputs (e.g. `make bench` ran in between):
    the two reports are *not comparable*; nothing is compared and the record passes with the
    figure ``"not comparable: ..."`` naming the inputs that differ: V24 claims "same inputs,
    same results", which two reports of different inputs can neither confirm nor contradict.
    Of the three verdicts (:class:`~hpea_analysis.checks.Verdict`) a finding is a documented
    property of the paper with a band and fail is a broken check, so neither fits. Without a
    previous report the row is "not measured" (failing, VERIFICATION.md: never skipped).
    """
    sec = Section("reproducibility", "Reproducibility (V24)")
    prev = Path(ctx.previous_dir) if ctx.previous_dir else None
    now = report_inputs(ctx)
    if prev is None or not (prev / "manifest.json").is_file():
        reason = "no previous report in the output folder (run `make report` twice)"
        sec.blocks.append(Text(f"V24 not measured: {reason}."))
        sec.checks.append(_check(f"not measured: {reason}", False, {"inputs": now}))
        return sec
    try:  # a malformed previous manifest (any JSON shape) makes the reports not comparable
        manifest = json.loads((prev / "manifest.json").read_text(encoding="utf-8"))
        old_inputs = manifest.get("inputs") if isinstance(manifest, dict) else None
        if not isinstance(old_inputs, dict):
            old_inputs = {"unreadable": "manifest.json has no table of inputs"}
    except (OSError, ValueError, RecursionError) as exc:
        old_inputs = {"unreadable": str(exc)}
    input_rows = [[k, _short(old_inputs.get(k)), _short(now[k]),
                   "same" if old_inputs.get(k) == now[k] else "DIFFERS"] for k in INPUT_KEYS]
    changed = [r[0] for r in input_rows if r[3] != "same"]
    inputs_table = Table(["input", "previous report", "this report", ""], input_rows,
                         caption="The inputs of the two reports (SHA-256 prefixes)")
    if changed:
        why = f"{NOT_COMPARABLE}: inputs differ ({', '.join(changed)})"
        sec.blocks.append(Text(f"V24 {why}: the previous report in the output folder was made from other "
                               "inputs, so its results are not expected to equal these; nothing is compared "
                               "and the check is not failed (run `make report` again to compare)."))
        sec.blocks.append(inputs_table)
        sec.checks.append(_check(why, True, {"comparable": False, "inputs_differ": changed}))
        sec.results = {"comparable": False, "inputs_differ": changed}
        return sec
    try:
        old_results = json.loads((prev / "results.json").read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        old_results = {}
    if not isinstance(old_results, dict):
        old_results = {}
    rows, differ = [], []
    excluded = []
    for s in ctx.cache.get("sections", []):
        if s.key in TIMING_DERIVED_SECTIONS:
            excluded += list(s.json_files) + ([f"results.json[{s.key}]"] if s.results else [])
            continue
        for name, obj in s.json_files.items():
            try:
                old = json.loads((prev / name).read_text(encoding="utf-8"))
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
    sec.blocks.append(Text(f"This report against the previous one in the output folder (same inputs: "
                           f"{', '.join(INPUT_KEYS)}): {len(rows) - len(differ)} of {len(rows)} JSON items "
                           "identical with timing fields excluded. Not compared, as derived from wall-clock "
                           f"measurements: timings.json, {', '.join(excluded) or 'nothing else'}."))
    sec.blocks.append(inputs_table)
    sec.blocks.append(Table(["item", "against the previous report"], rows))
    sec.checks.append(_check(float(len(differ)), passed, {"comparable": True, "compared": len(rows),
                                                          "differ": differ, "excluded": excluded}))
    sec.results = {"comparable": True, "compared": len(rows), "differ": differ, "excluded": excluded}
    return sec


def _short(v) -> str:
    if v is None:
        return "none"
    if isinstance(v, str):
        return v[:16]
    return hashlib.sha256(json.dumps(v, sort_keys=True).encode()).hexdigest()[:16]
