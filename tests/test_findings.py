"""Expected findings about the paper are strict (V31, issue 12 item 4): ``hpea verify`` as a CI gate.

* every row has one of three verdicts (pass, finding, fail), a typed field
  (:class:`hpea_analysis.checks.Verdict`) carried through rows, records, the JSON and the table;
* a finding inside its band is a finding and does not change the exit status; a finding whose
  figure leaves its band, or whose check passes (it vanished), is a fail and exit 1; a broken
  check is a fail and exit 1;
* ``--json`` is strict JSON on stdout; a bad findings file is one ``hpea: error:`` line, exit 2,
  before any check runs;
* the shipped findings hold the figures measured on Table 1 before the redesign.

The fast tests replace every measurer by a stub (:func:`_stub_measurers`) so that the real
``hpea verify`` path (measurers -> rows -> findings -> verdicts -> exit status) runs in
milliseconds.
"""

from __future__ import annotations

import json
import math
import re

import pytest

import hpea_analysis.verification.command as verify_command
from hpea_analysis import verification as V
from hpea_analysis.checks import CheckResult, Verdict

#: Figures measured on Table 1 before the redesign (commit bee6445): the quick ``hpea verify``
#: and the full ``make report`` (verification.json); V4 differs by the frequency grid.
BASELINE = {"V3": (1.0086650504103147, 1.0086650504103147), "V4": (5.200823471446144, 5.203238047598719),
            "V16-T1": (1.1739268054081092e-05, 1.1739268054081092e-05)}


def _reject(name):
    raise ValueError(f"non-standard JSON constant {name}")


def rec(id_, fig, ok):
    return CheckResult(id_, f"record {id_}", fig, "thr", ok, "t")


def _stub_measurers(monkeypatch, overrides: dict[str, object] | None = None):
    """Every measurer replaced by a stub: every row passes, except the paper's findings (V3,
    V4, V16-T1 at their baseline figures) and V9 (failing today); ``overrides`` maps a record id
    to a replacement record, or to an exception the measurer raises."""
    overrides = overrides or {}
    per_key: dict[str, list[str]] = {}
    for s in V.REGISTRY:
        if s.measure:
            per_key.setdefault(s.measure, []).append(s.id)
    per_key["plant"] = per_key["plant"] + ["V16-T1"]
    base = {"V3": rec("V3", BASELINE["V3"][0], False), "V4": rec("V4", BASELINE["V4"][0], False),
            "V16-T1": rec("V16-T1", BASELINE["V16-T1"][0], False), "V9": rec("V9", 8.5e-4, False)}

    def stub(ids):
        def run(p, quick=True):
            out = []
            for i in ids:
                got = overrides.get(i, base.get(i, rec(i, 0.0, True)))
                if isinstance(got, BaseException):
                    raise got
                out.append(got)
            return out
        return run

    for key, ids in per_key.items():
        monkeypatch.setitem(V.MEASURERS, key, stub(ids))


def _verify(argv=()):
    rc, out, err = V.run_cli(["verify", *argv])
    return rc, out, err


def _json_verify(argv=()):
    rc, out, err = _verify(["--json", *argv])
    return rc, json.loads(out, parse_constant=_reject), err


def _by(doc):
    return {r["id"]: r for r in doc["records"]}


# ---------------------------------------------------------------------------- the file

def test_shipped_findings_reproduce_the_baseline_figures():
    """V31 on the data: the shipped file validates, each entry names its row, equation, figure,
    unit and why, and each band holds the quick and the full baseline figure."""
    found = V.load_findings()
    assert [f.id for f in found] == ["V3", "V4", "V16-T1"]
    for f in found:
        assert f.row in V.REGISTRY_BY_ID and f.row != V.FINDINGS_ROW
        assert f.equation and f.figure and f.unit and len(f.why) > 40
        assert f.lo < f.hi
        for x in BASELINE[f.id]:
            assert f.contains(x), (f.id, x)
            # the band is narrow: at most 10 % of the figure wide
            assert f.hi - f.lo <= 0.1 * abs(x), f.id
    assert V.default_findings() == found


def test_v9_is_not_a_finding():
    """V9 (soft state bounds exact) is ours to meet, never an expected finding."""
    assert all(f.row != "V9" for f in V.load_findings())


# ---------------------------------------------------------------------------- verdicts

def test_judge_three_verdicts():
    f = V.Finding("V3", "eq. (7)", "max |pole|", 1.0, 1.1, "1", "because")
    assert V.judge(rec("V1", 0.0, True)).verdict is Verdict.PASS
    assert V.judge(rec("V1", 2.0, False)).verdict is Verdict.FAIL
    j = V.judge(rec("V3", 1.05, False), f)
    assert j.verdict is Verdict.FINDING and j.finding is f and "in its band" in j.reason
    j = V.judge(rec("V3", 1.2, False), f)
    assert j.verdict is Verdict.FAIL and "moved" in j.reason and "[1, 1.1] 1" in j.reason
    j = V.judge(rec("V3", 0.9, True), f)
    assert j.verdict is Verdict.FAIL and "vanished" in j.reason
    for bad in (math.nan, math.inf, "x", [1.05, 1.05]):
        assert V.judge(rec("V3", bad, False), f).verdict is Verdict.FAIL
    nm = V.not_measured(V.REGISTRY_BY_ID["V3"], "why")
    assert V.judge(nm, f).verdict is Verdict.FAIL


def test_rows_records_and_v31_carry_the_verdict():
    f3 = V.Finding("V3", "eq. (7)", "max |pole|", 1.0, 1.1, "1", "because")
    ft = V.Finding("V16-T1", "Table 1", "jump", 1e-6, 1e-4, "1", "rounded")
    rows = {r.spec.id: r for r in V.assemble_rows(
        [("s", rec("V3", 1.05, False)), ("s", rec("V16", 0.0, True)), ("s", rec("V16-T1", 1e-5, False)),
         ("s", rec("V9", 1e-3, False))], findings=[f3, ft])}
    assert rows["V3"].verdict is Verdict.FINDING and not rows["V3"].passed
    assert rows["V16"].verdict is Verdict.PASS and rows["V16"].findings == [ft]
    assert rows["V9"].verdict is Verdict.FAIL
    assert rows["V1"].verdict is Verdict.FAIL  # not measured
    assert rows["V31"].verdict is Verdict.PASS and rows["V31"].figure == 0
    recs = {r["id"]: r for r in V.records(list(rows.values()))}
    assert recs["V3"]["verdict"] == "finding" and recs["V3"]["passed"] is False
    assert recs["V3"]["findings"][0]["band"] == [1.0, 1.1]
    assert [p["verdict"] for p in recs["V16"]["parts"]] == ["pass", "finding"]
    assert recs["V31"]["details"]["V16-T1"]["verdict"] == "finding"
    # the finding moves out of its band: its own row and V31 fail
    rows = {r.spec.id: r for r in V.assemble_rows([("s", rec("V3", 1.5, False))], findings=[f3, ft])}
    assert rows["V3"].verdict is Verdict.FAIL and rows["V31"].verdict is Verdict.FAIL
    assert "V3 moved" in rows["V31"].reason and "no record V16-T1" in rows["V31"].reason
    json.dumps(V.records(list(rows.values())), allow_nan=False)


def test_v31_is_never_provided_by_a_section():
    rows = {r.spec.id: r for r in V.assemble_rows([("s", rec("V31", 99.0, False))], findings=())}
    assert rows["V31"].figure == 0 and rows["V31"].verdict is Verdict.PASS


# ---------------------------------------------------------------------------- hpea verify

def test_finding_inside_its_band_is_a_finding(monkeypatch):
    """V3, V4 (and V16-T1, a sub-record) at their baseline figures are findings; only V9 fails,
    and the output says so."""
    _stub_measurers(monkeypatch)
    rc, doc, _ = _json_verify()
    by = _by(doc)
    assert by["V3"]["verdict"] == "finding" and by["V4"]["verdict"] == "finding"
    assert by["V31"]["verdict"] == "pass" and by["V16"]["verdict"] == "pass"
    assert doc["summary"]["failed"] == ["V9"] and rc == 1
    assert doc["summary"]["findings"] == ["V3", "V4"]
    rc, out, err = _verify()
    assert rc == 1 and err == ""
    assert re.search(r"^V3\s+Nominal stability\s+finding\s+1\.009\s", out, flags=re.M)
    assert re.search(r"^V9\s+Soft state bounds exact\s+fail\s", out, flags=re.M)
    assert "exit 1 because of: V9;" in out and "expected findings about the paper: V3, V4" in out
    # with V9 fixed, the findings alone do not fail the gate
    _stub_measurers(monkeypatch, {"V9": rec("V9", 0.0, True)})
    rc, doc, _ = _json_verify()
    assert rc == 0 and doc["summary"]["failed"] == [] and doc["summary"]["verdicts"]["finding"] == 2
    rc, out, _ = _verify()
    assert rc == 0 and "exit 0 (findings are not failures)" in out


def test_finding_outside_its_band_fails_verify(monkeypatch):
    """The figure moves (a measurer returns a shifted figure): the row and V31 fail, exit 1."""
    _stub_measurers(monkeypatch, {"V9": rec("V9", 0.0, True), "V4": rec("V4", 4.0, False)})
    rc, doc, _ = _json_verify()
    by = _by(doc)
    assert rc == 1 and doc["summary"]["failed"] == ["V4", "V31"]
    assert "finding V4 moved: figure 4 outside its band [5.1, 5.3] dB" in by["V4"]["reason"]
    assert "V4 moved" in by["V31"]["reason"]
    # a supplementary record (V16-T1) that moves fails V31, not its row
    _stub_measurers(monkeypatch, {"V9": rec("V9", 0.0, True), "V16-T1": rec("V16-T1", 3e-5, False)})
    rc, doc, _ = _json_verify()
    assert rc == 1 and doc["summary"]["failed"] == ["V31"] and _by(doc)["V16"]["verdict"] == "pass"


def test_findings_file_with_a_narrow_band_fails_verify(monkeypatch, tmp_path):
    _stub_measurers(monkeypatch, {"V9": rec("V9", 0.0, True)})
    path = tmp_path / "narrow.toml"
    path.write_text('[[finding]]\nid = "V3"\nequation = "(7)"\nfigure = "max |pole|"\nband = [1.0, 1.001]\n'
                    'unit = "1"\nwhy = "narrow on purpose"\n', encoding="utf-8")
    rc, doc, _ = _json_verify(["--findings", str(path)])
    by = _by(doc)
    assert rc == 1 and by["V3"]["verdict"] == "fail" and "outside its band [1, 1.001] 1" in by["V3"]["reason"]
    assert by["V4"]["verdict"] == "fail"  # no finding for V4 in this file: a plain failing check
    assert [f["id"] for f in doc["findings"]] == ["V3"]


def test_finding_that_vanishes_fails_verify(monkeypatch):
    """The check passes now: the finding no longer reproduces, a fail (strict xfail)."""
    _stub_measurers(monkeypatch, {"V9": rec("V9", 0.0, True), "V3": rec("V3", 0.95, True)})
    rc, doc, _ = _json_verify()
    by = _by(doc)
    assert rc == 1 and doc["summary"]["failed"] == ["V3", "V31"]
    assert "finding V3 vanished: the check now passes" in by["V3"]["reason"]


def test_broken_check_fails_verify(monkeypatch, tmp_path):
    """A measurer that raises: its rows fail ("not measured: ..."), exit 1, the JSON is written."""
    _stub_measurers(monkeypatch, {"V9": rec("V9", 0.0, True), "V1": RuntimeError("broken on purpose")})
    out = tmp_path / "v.json"
    rc, stdout, _ = _verify(["--out", str(out)])
    doc = json.loads(out.read_text(), parse_constant=_reject)
    v1 = _by(doc)["V1"]
    assert rc == 1 and v1["verdict"] == "fail" and "RuntimeError: broken on purpose" in v1["reason"]
    assert doc["summary"]["failed"] == ["V1"]
    assert re.search(r"^V1\s+QP well-posed\s+fail\s", stdout, flags=re.M)
    # a finding whose measurer breaks cannot be confirmed: its row and V31 fail
    _stub_measurers(monkeypatch, {"V9": rec("V9", 0.0, True), "V3": RuntimeError("loops broken")})
    rc, doc, _ = _json_verify()
    assert rc == 1 and {"V3", "V4", "V5", "V31"} <= set(doc["summary"]["failed"])


def test_json_is_strict_and_alone_on_stdout(monkeypatch, tmp_path):
    _stub_measurers(monkeypatch, {"V9": rec("V9", math.nan, False), "V2": rec("V2", math.inf, False)})
    out = tmp_path / "v.json"
    rc, stdout, err = _verify(["--json", "--out", str(out)])
    doc = json.loads(stdout, parse_constant=_reject)
    assert rc == 1 and json.loads(out.read_text(), parse_constant=_reject) == doc
    assert "written:" in err
    assert [r["id"] for r in doc["records"]] == [s.id for s in V.REGISTRY]
    for r in doc["records"]:
        assert r["verdict"] in ("pass", "finding", "fail", None) and r["what"], r["id"]
        assert (r["verdict"] is None) is (not r["run_by_verify"])
    assert _by(doc)["V9"]["figure"] == "nan"


@pytest.mark.parametrize("text, needle", [
    ("[[finding]\nid = 'V3'\n", "not valid TOML"),
    ('[[finding]]\nid = "V3"\n', "missing field(s) equation, figure, band, unit, why"),
    ('[[finding]]\nid = "V99"\nequation = "e"\nfigure = "f"\nband = [0, 1]\nunit = "u"\nwhy = "w"\n',
     "id 'V99' matches no VERIFICATION.md row"),
    ('[[finding]]\nid = "V31"\nequation = "e"\nfigure = "f"\nband = [0, 1]\nunit = "u"\nwhy = "w"\n',
     "V31 judges the findings"),
    ('[[finding]]\nid = "V3"\nequation = "e"\nfigure = "f"\nband = [2, 1]\nunit = "u"\nwhy = "w"\n', "lo > hi"),
    ('[[finding]]\nid = "V3"\nequation = "e"\nfigure = "f"\nband = [nan, 1]\nunit = "u"\nwhy = "w"\n',
     "must be finite"),
    ('[[finding]]\nid = "V3"\nequation = "e"\nfigure = "f"\nband = [1]\nunit = "u"\nwhy = "w"\n',
     "must be [lo, hi]"),
    ('[[finding]]\nid = "V3"\nequation = "e"\nfigure = "f"\nband = [0, 1]\nunit = "u"\nwhy = ""\n',
     "'why' must be a non-empty string"),
    ('[[finding]]\nid = "V3"\nequation = "e"\nfigure = "f"\nband = [0, 1]\nunit = "u"\nwhy = "w"\nx = 1\n',
     "unknown field(s) x"),
    ('[[finding]]\nid = "V3"\nequation = "e"\nfigure = "f"\nband = [0, 1]\nunit = "u"\nwhy = "w"\n' * 2,
     "duplicate id 'V3'"),
    ('finding = 3\n', "array of tables"),
    ('other = 3\n', "unknown top-level key(s) ['other']"),
    (None, "not found"),
])
def test_bad_findings_file_is_one_line_exit_2(monkeypatch, tmp_path, text, needle):
    monkeypatch.setattr(verify_command, "quick_checks", lambda *a, **k: pytest.fail("checks ran"))
    path = tmp_path / "f.toml"
    if text is not None:
        path.write_text(text, encoding="utf-8")
    out = tmp_path / "v.json"
    rc, stdout, err = _verify(["--findings", str(path), "--out", str(out)])
    assert rc == 2 and stdout == "" and not out.exists()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hpea: error: findings file") and needle in lines[0], err
