"""The verification registry, table and ``hpea verify`` (VERIFICATION.md, V1, V11).

* the registry has one entry per VERIFICATION.md row, with the table's text, and every
  backing test it names exists;
* rows are assembled from records as specified: never skipped, "not measured" fails, several
  records must all pass, sub-records are shown but do not decide, timing figures are kept out
  of the deterministic fields;
* ``hpea verify``: exit 0 when no quick row's verdict is fail, 1 when one fails, 2 on bad input,
  with no partial output; the real run's exit status matches its own JSON (the verdicts and
  the expected findings themselves: tests/test_findings.py);
* V1 (Hessians) and V11 (Jacobians) measured here, and shown able to fail;
* V32 (our offset-free MPC against MPC3 on the paper scenario): its record judged on hand-made
  figures with known verdicts, and measured for real.
"""

from __future__ import annotations

import ast
import json
import re
from pathlib import Path

import numpy as np
import pytest

import hpea_analysis.verification.command as verify_command
from hpea_analysis import verification as V
from hpea_analysis.checks import CheckResult
from hpea_analysis.control.mpc import build_mpc
from hpea_analysis.params import TABLE1
from hpea_analysis.report import Progress, ReportContext, Section
from hpea_analysis.report.sections.verification import verification_section
from hpea_analysis.verification.measurers import measure_offset_free, offset_free_record

ROOT = Path(__file__).resolve().parents[1]
#: The verification matrix, kept in the repository.
MD_PATH = ROOT / "docs" / "VERIFICATION.md"


def _md_text():
    return MD_PATH.read_text(encoding="utf-8")


# ---------------------------------------------------------------------------- registry

#: The rows of docs/VERIFICATION.md built so far (V25-V30 join as their capabilities are built).
ROW_IDS = [f"V{i}" for i in range(1, 25)] + ["V25", "V26", "V27", "V28", "V29", "V30", "V31", "V32", "V33"]


def test_registry_ids_are_v1_to_v32_in_order():
    assert [s.id for s in V.REGISTRY] == ROW_IDS
    for s in V.REGISTRY:
        assert s.check and s.how and s.threshold
        assert s.own_threshold == ("(*)" in s.threshold)  # (*) marks our engineering thresholds


def test_registry_covers_every_verification_md_row():
    rows = V.parse_verification_md(_md_text())
    assert [r["id"] for r in rows] == [s.id for s in V.REGISTRY]
    for r in rows:
        s = V.REGISTRY_BY_ID[r["id"]]
        assert (s.check, s.how, s.threshold) == (r["check"], r["how"], r["pass"]), r["id"]


def test_parse_verification_md_reads_a_table():
    text = "| # | Check | How | Pass |\n|---|---|---|---|\n| V1 | a | b `x` | c (*) |\n| V2 | d | e | f |\n"
    assert V.parse_verification_md(text) == [{"id": "V1", "check": "a", "how": "b `x`", "pass": "c (*)"},
                                             {"id": "V2", "check": "d", "how": "e", "pass": "f"}]
    with pytest.raises(ValueError, match="V3"):
        V.parse_verification_md("| V3 | a | b |\n")


def _defined_tests(path: Path) -> set[str]:
    return set(re.findall(r"^def (test_\w+)\(", path.read_text(encoding="utf-8"), flags=re.M))


def test_every_backing_test_exists():
    """Each row names the tests that assert it, and each named test is defined. Only the
    wall-clock row V18 has none (speed goals are never asserted in timed unit tests)."""
    for s in V.REGISTRY:
        if s.timing:
            assert s.tests == (), s.id
            continue
        assert s.tests, f"{s.id} has no backing test"
        for node in s.tests:
            file, func = node.split("::")
            assert func in _defined_tests(ROOT / file), node


def test_every_measurer_is_known():
    for s in V.REGISTRY:
        if s.measure:
            assert s.measure in V.MEASURERS, s.id
    owned = {s.id for s in V.REGISTRY if s.always}
    assert owned == {"V6", "V7", "V8", "V9", "V10", "V19", "V20", "V21"}
    assert [s.id for s in V.REGISTRY if s.derived] == ["V31"]


# ---------------------------------------------------------------------------- rows

def rec(id_, fig, ok, what="w"):
    return CheckResult(id_, what, fig, "thr", ok, "t")


def test_unmeasured_rows_fail_and_are_never_skipped():
    rows = V.assemble_rows([("s", rec("V15", 1e-8, True))])
    assert len(rows) == len(ROW_IDS)
    by = {r.spec.id: r for r in rows}
    assert by["V15"].passed and by["V15"].measured and by["V15"].figure == 1e-8
    assert by["V15"].verdict is V.Verdict.PASS
    assert not by["V1"].passed and not by["V1"].measured and by["V1"].figure == V.NOT_MEASURED
    assert by["V1"].verdict is V.Verdict.FAIL
    nm = V.not_measured(V.REGISTRY_BY_ID["V3"], "why")
    r3 = V.assemble_rows([("s", nm)])[2]
    assert not r3.passed and not r3.measured and r3.figure_text().startswith("not measured: why")
    assert r3.verdict is V.Verdict.FAIL and "finding V3 not re-measured" in r3.reason


def test_several_records_must_all_pass_and_sub_records_do_not_decide():
    rows = {r.spec.id: r for r in V.assemble_rows([
        ("a", rec("V12", 2.0, True, "printed")), ("b", rec("V12", 0.0, False, "mpc2")),
        ("a", rec("V16", 1e-17, True)), ("a", rec("V16-T1", 1e-5, False)),
        ("c", rec("V4-inner", 10.0, True)), ("c", rec("V4-outer", 3.0, True))])}
    assert not rows["V12"].passed and rows["V12"].figure == [2.0, 0.0] and rows["V12"].source == "a, b"
    assert rows["V16"].passed and [c.id for c in rows["V16"].supplementary] == ["V16-T1"]
    # with no exact record, the sub-records decide
    assert rows["V4"].passed and len(rows["V4"].primary) == 2
    recs = {r["id"]: r for r in V.records(list(rows.values()))}
    assert recs["V16"]["passed"] is True and recs["V16"]["parts"][1]["decides_row"] is False
    assert recs["V12"]["figure"] == [2.0, 0.0]


def test_unknown_record_id_is_an_error():
    with pytest.raises(ValueError, match="V99"):
        V.assemble_rows([("s", rec("V99", 0.0, True))])


def test_timing_row_figure_is_kept_out_of_deterministic_fields():
    rows = V.assemble_rows([("t", rec("V18", 3.2, True)), ("s", rec("V1", 5.0, True))])
    recs = {r["id"]: r for r in V.records(rows)}
    assert recs["V18"]["figure_ms"] == 3.2 and isinstance(recs["V18"]["figure"], str)
    assert recs["V1"]["figure"] == 5.0 and "figure_ms" not in recs["V1"]
    assert json.dumps(V.records(rows), allow_nan=False)


def test_run_measurers_turns_an_exception_into_a_failing_row(monkeypatch):
    def broken(p, quick=True):
        raise RuntimeError("boom")
    monkeypatch.setitem(V.MEASURERS, "hessians", broken)
    got, wall = V.run_measurers(TABLE1, [V.REGISTRY_BY_ID["V1"]])
    assert len(got) == 1 and not got[0].passed and "RuntimeError: boom" in got[0].figure
    assert "hessians_wall_s" in wall


# ---------------------------------------------------------------------------- report section

def test_verification_section_uses_the_other_sections_and_measures_the_rest(monkeypatch):
    calls = []

    def fake(ids):
        def run(p, quick=True):
            calls.append(ids)
            return [rec(i, 0.0, True, "fake") for i in ids]
        return run

    for key, ids in {"qp_properties": ["V6", "V7", "V8", "V9", "V10"], "faults": ["V19"],
                     "nonfinite": ["V20"], "invalid_inputs": ["V21"], "hessians": ["V1"],
                     "unconstrained_law": ["V2"], "jacobians": ["V11"], "golden": ["V23"],
                     "plant": ["V14", "V15", "V16", "V17", "V22"], "real_time": ["V18"],
                     "offset_free": ["V32"]}.items():
        monkeypatch.setitem(V.MEASURERS, key, fake(ids))
    other = Section("plant_checks", "x", checks=[rec("V15", 1e-8, True), rec("V16-T1", 1e-5, False),
                                                rec("V12", 2.0, True), rec("V7", 0.0, False)])
    loops = Section("loops", "y", checks=[rec("V3", 1.01, False), rec("V4", 9.0, True), rec("V5", 4.0, True)])
    acc = Section("accuracy", "z", checks=[rec("V13", 0.0, True)])
    ctx = ReportContext(progress=Progress(False), quick=True)
    ctx.cache["sections"] = [other, loops, acc]
    sec = verification_section(ctx)
    doc = sec.json_files["verification.json"]
    by = {r["id"]: r for r in doc["records"]}
    assert len(by) == len(ROW_IDS)
    # owned rows are measured even when provided (V7: both records decide -> fails)
    assert by["V7"]["passed"] is False and by["V7"]["source"] == "plant_checks, verification"
    # fallback measurers ran only for rows nobody provided
    assert ["V14", "V15", "V16", "V17", "V22"] in calls  # the plant measurer ran for V14 ...
    assert by["V14"]["source"] == "verification"
    assert by["V15"]["source"] == "plant_checks"  # ... but V15 is the section's record only
    assert by["V12"]["source"] == "plant_checks"
    assert by["V3"]["passed"] is False
    # verdicts with the shipped findings: V3 (1.01) is in its band; V4 passing means its finding
    # vanished (a fail); V31 fails with it
    assert by["V3"]["verdict"] == "finding" and by["V4"]["verdict"] == "fail"
    assert "vanished" in by["V4"]["reason"] and by["V31"]["verdict"] == "fail"
    assert by["V15"]["verdict"] == "pass"
    # V16 here has only the sub-record V16-T1 (it decides), at 1e-5: below its band
    assert by["V16"]["verdict"] == "fail" and "finding V16-T1 moved" in by["V16"]["reason"]
    assert sec.results["finding_rows"] == ["V3"] and "V4" in sec.results["failed"]
    table = next(b for b in sec.blocks if "verdict" in getattr(b, "columns", ()))
    assert table.columns[:2] == ["id", "check"] and all(r[1] for r in table.rows)
    assert {r[4] for r in table.rows} == {"pass", "finding", "fail"}
    assert by["V24"]["passed"] is False and by["V24"]["figure"].startswith("not measured")
    assert sec.results["not_measured"] == ["V24", "V26", "V27", "V30"]  # measured by their tests
    # the summary counts this section's own and not-measured records
    assert {c.id for c in sec.checks} >= {"V6", "V19", "V20", "V21", "V24"}
    assert json.dumps(doc, allow_nan=False, sort_keys=True)


# ---------------------------------------------------------------------------- hpea verify

def _fake_rows(ok: bool):
    """Every quick row passes (V1 as ``ok`` says), judged with no expected finding."""
    recs = [rec(s.id, 0.0, ok if s.id == "V1" else True) for s in V.REGISTRY if s.quick]
    quick = {s.id for s in V.REGISTRY if s.quick}
    rows = V.assemble_rows([("verify", c) for c in recs], findings=())
    return [r for r in rows if r.spec.id in quick], {"x_wall_s": 0.0}


@pytest.mark.parametrize("ok, code", [(True, 0), (False, 1)])
def test_verify_exit_status_follows_the_checks(monkeypatch, tmp_path, ok, code):
    monkeypatch.setattr(verify_command, "quick_checks", lambda p, progress=None, findings=None: _fake_rows(ok))
    out = tmp_path / "v.json"
    rc, stdout, err = V.run_cli(["verify", "--out", str(out)])
    assert rc == code and err == ""
    doc = json.loads(out.read_text())
    assert [r["id"] for r in doc["records"]] == ROW_IDS
    v1 = doc["records"][0]
    assert v1["passed"] is ok and {"id", "passed", "verdict", "figure", "threshold", "what", "test"} <= set(v1)
    assert v1["verdict"] == ("pass" if ok else "fail") and doc["summary"]["failed"] == ([] if ok else ["V1"])
    not_run = [r["id"] for r in doc["records"] if not r["run_by_verify"]]
    assert not_run == [s.id for s in V.REGISTRY if not s.quick]
    assert all(r["passed"] is None for r in doc["records"] if not r["run_by_verify"])
    assert bool(re.search(r"^V1\s+QP well-posed\s+fail\s", stdout, flags=re.M)) is (not ok)


def test_verify_out_folder_gets_verification_json(monkeypatch, tmp_path):
    monkeypatch.setattr(verify_command, "quick_checks", lambda p, progress=None, findings=None: _fake_rows(True))
    rc, _, _ = V.run_cli(["verify", "--out", str(tmp_path / "newdir")])
    assert rc == 0 and (tmp_path / "newdir" / "verification.json").is_file()


@pytest.mark.parametrize("out", ["missing/v.json", "missing/dir"])
def test_verify_bad_out_exits_2_before_any_check(monkeypatch, tmp_path, out):
    monkeypatch.setattr(verify_command, "quick_checks", lambda *a, **k: pytest.fail("checks ran"))
    rc, stdout, err = V.run_cli(["verify", "--out", str(tmp_path / out)])
    assert rc == 2 and err.startswith("hpea: error:") and stdout == ""
    assert list(tmp_path.iterdir()) == []


def test_verify_writes_nothing_when_a_check_crashes(monkeypatch, tmp_path):
    def crash(p, progress=None, findings=None):
        raise RuntimeError("measurer bug")
    monkeypatch.setattr(verify_command, "quick_checks", crash)
    with pytest.raises(RuntimeError):
        V.run_cli(["verify", "--out", str(tmp_path / "v.json")])
    assert list(tmp_path.iterdir()) == []


def test_real_verify_run_is_consistent(tmp_path):
    """The real ``hpea verify`` (quick checks, ~40 s): exit status 1 exactly when its JSON
    lists a quick row with verdict fail; every quick row is measured or reported not measured;
    V3 and V4, when measured, are the paper's expected findings."""
    out = tmp_path / "v.json"
    rc, stdout, _ = V.run_cli(["verify", "--out", str(out)])
    doc = json.loads(out.read_text())
    run = [r for r in doc["records"] if r["run_by_verify"]]
    assert len(run) == sum(s.quick for s in V.REGISTRY)
    failing = [r["id"] for r in run if r["verdict"] == "fail"]
    assert rc == (1 if failing else 0)
    assert doc["summary"]["failed"] == failing
    for r in run:
        name = re.escape(V.REGISTRY_BY_ID[r["id"]].check[:36])
        assert re.search(rf"^{r['id']}\s+{name}.*\s{r['verdict']}\s", stdout, flags=re.M), r["id"]
    # the rows this module measures pass on Table 1 except the known findings
    by = {r["id"]: r for r in run}
    for i in ("V6", "V7", "V8", "V19", "V20", "V21"):
        assert by[i]["passed"], i
    assert by["V9"]["passed"] is True  # the exact stage of the soft state bounds (V9_COUNTEREXAMPLES included)
    assert by["V10"]["passed"] is True  # build_mpc rejects input bounds beyond the actuator (fixed)
    assert by["V9"]["verdict"] == "pass"  # ours to meet: never a finding
    for i in ("V3", "V4"):  # findings when the analysis functions measure them, else not measured
        assert by[i]["verdict"] == ("finding" if by[i]["measured"] else "fail"), i


# ---------------------------------------------------------------------------- V1, V11

def test_hessians_positive_definite_and_conditioned():
    """V1: each MPC's condensed Hessian is positive definite with condition < 1e10; the
    figures agree with numpy's own eigenvalues of ``qp.H`` (Table 1 weights)."""
    r = V.measure_hessians(TABLE1)[0]
    assert r.passed and r.figure < 1e10
    for name in V.MPC_NAMES:
        H = build_mpc(name, TABLE1).qp.H
        ev = np.linalg.eigvalsh(H)
        d = r.details[name]
        assert ev[0] > 0 and d["min_eigenvalue"] == pytest.approx(ev[0], rel=1e-9)
        assert d["condition"] == pytest.approx(np.linalg.cond(H), rel=1e-6)


def test_hessian_measurement_can_fail():
    # R1 = R2 = 0 leaves MPC2's Hessian singular: the build refuses it (V1 cannot be faked)
    from hpea_analysis.control.mpc import MPCSettingsError
    with pytest.raises(MPCSettingsError, match="positive definite"):
        build_mpc("mpc2", TABLE1, R1=(0.0, 0.0), R2=(0.0, 0.0))


def test_jacobian_measurement_detects_an_error():
    """V11: the measured figure is small on Table 1 and the same check flags a Jacobian built
    with a 0.1 % different piston area (the check can fail)."""
    rng = np.random.default_rng(4)
    x, u, F = V.draw_jacobian_point(rng, TABLE1)
    ea, eb = V.jacobian_errors(TABLE1, x, u, F)
    assert max(ea, eb) <= V.JAC_RTOL
    ea2, _ = V.jacobian_errors(TABLE1, x, u, F, p_model=TABLE1.replace(A_A=TABLE1.A_A * 1.001))
    assert ea2 > 100 * V.JAC_RTOL
    r = V.measure_jacobians(TABLE1)[0]
    assert r.passed and r.figure <= V.JAC_RTOL and r.details["points"] == 40


# ---------------------------------------------------------------------------- V32

def _t2(rmse, **kw):
    """A Table 2 record with the fields V32 reads (a clean, fast run unless ``kw`` says otherwise)."""
    return {"rmse_mm": rmse, "completed": True, "solver_failures": 0, "fallbacks": 0, "bound_violations": 0,
            "calc_median_ms": 0.1, **kw}


@pytest.mark.parametrize("ours, mpc3, passed", [
    (_t2(5.40), _t2(8.69), True),                          # the measured paper scenario: 0.621
    (_t2(7.0), _t2(10.0), True),                           # exactly 30 % below: 0.7 passes
    (_t2(7.01), _t2(10.0), False),                         # 29.9 % below
    (_t2(5.0, fallbacks=1), _t2(10.0), False),             # a fallback fails the row
    (_t2(5.0, solver_failures=2), _t2(10.0), False),
    (_t2(5.0, bound_violations=1), _t2(10.0), False),
    (_t2(5.0, calc_median_ms=1.5), _t2(10.0), False),      # median above 1 ms
    (_t2(5.0, completed=False), _t2(10.0), False),         # an aborted run
    (_t2(5.0), _t2(0.0), False),                           # no ratio defined: not finite
])
def test_v32_offset_free_record_on_hand_made_figures(ours, mpc3, passed):
    """V32's verdict from hand-made Table 2 records: the figure is RMSE(ours) / RMSE(MPC3)
    (e.g. 5.40 / 8.69 = 0.6214, the figures measured in hpea_analysis.control.offset_free's
    docstring), passing at <= 0.7 (issue 16: at least 30 % below MPC3) with a median <= 1 ms and
    no failure, fallback or bound violation."""
    c = offset_free_record(ours, mpc3)
    assert c.id == "V32" and c.passed is passed
    if mpc3["rmse_mm"] > 0:
        assert c.figure == pytest.approx(ours["rmse_mm"] / mpc3["rmse_mm"], rel=1e-12)
    else:
        assert np.isnan(c.figure)
    assert c.details["ratio_limit"] == pytest.approx(0.7)
    row = next(r for r in V.assemble_rows([("v", c)], findings=()) if r.spec.id == "V32")
    assert row.verdict is (V.Verdict.PASS if passed else V.Verdict.FAIL)


def test_v32_measured_on_the_paper_scenario():
    """The real measurer (``hpea verify`` runs it): MPC3 and ofmpc on the paper scenario, Table 1.
    Its figure equals the ratio of two independent runs' RMSEs (the loop is deterministic), and
    it passes: measured 5.40 / 8.69 mm = 0.62 (offset_free's docstring), goal <= 0.7."""
    from hpea_analysis.analysis.metrics import summary
    from hpea_analysis.sim.loop import run
    from hpea_analysis.sim.scenarios import paper_scenario

    c = measure_offset_free(TABLE1)[0]
    rm = {n: summary(run(n, paper_scenario(), TABLE1))["rmse_mm"] for n in ("mpc3", "ofmpc")}
    assert c.figure == pytest.approx(rm["ofmpc"] / rm["mpc3"], rel=1e-9)
    assert c.passed and c.figure <= 0.7
    assert c.details["fallbacks"] == 0 and c.details["solver_failures"] == 0
    assert V.REGISTRY_BY_ID["V32"].quick and V.REGISTRY_BY_ID["V32"].measure == "offset_free"


# ---------------------------------------------------------------------------- layering

def test_verification_imports_no_report():
    """``hpea verify`` builds no report section: no module of the verification package imports
    ``hpea_analysis.report`` (issue 9: imports only downward)."""
    pkg = ROOT / "hpea_analysis" / "verification"
    for path in sorted(pkg.glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                mods = [node.module or ""] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            else:
                continue
            assert not any(m == "hpea_analysis.report" or m.startswith("hpea_analysis.report.")
                           for m in mods), f"{path.name}:{node.lineno} imports the report"


def test_analysis_measurers_call_the_analysis_functions(monkeypatch):
    """V3-V5, V12, V13 are measured by the analysis functions (no report section is built):
    each measurer returns the records of its function."""
    import sys
    import types

    for mod, fn, key, ids in (("hpea_analysis.analysis.loops", "loop_checks", "loops", ["V3", "V4", "V5"]),
                              ("hpea_analysis.analysis.appendix_a", "audit_checks", "audit", ["V12"]),
                              ("hpea_analysis.analysis.accuracy", "accuracy_checks", "accuracy", ["V13"])):
        fake = types.ModuleType(mod)
        setattr(fake, fn, lambda p, quick=True, ids=ids: [rec(i, 0.0, True) for i in ids])
        monkeypatch.setitem(sys.modules, mod, fake)
        got = V.MEASURERS[key](TABLE1, True)
        assert [c.id for c in got] == ids
        assert {s.measure for s in V.REGISTRY if s.id in ids} == {key}
