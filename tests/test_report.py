"""The report: self-contained valid HTML, every section and figure present, results.json keys
match the sections, and two runs give identical JSON except timing fields (V24)."""

import json
import re
from html.parser import HTMLParser
from pathlib import Path

import pytest

import shutil

from hpea_analysis.report import Progress, ReportContext, build_report, write_report
from hpea_analysis.report.render import SECTION_BUILDERS, strip_timing

VOID = {"meta", "img", "br", "hr", "link", "input", "source", "col", "area", "base", "wbr"}


def _run(out: Path, previous: Path | None = None):
    ctx = ReportContext(progress=Progress(False), quick=True, previous_dir=previous)
    sections = build_report(ctx)
    write_report(sections, out)
    return sections


@pytest.fixture(scope="module")
def two_reports(tmp_path_factory):
    """Three quick reports, each over a copy of the one before, as repeated `make report` runs.

    The first (empty folder) cannot measure V24; the second and third measure it against their
    predecessor, so the second and third must agree in every non-timing field.
    """
    first_dir = tmp_path_factory.mktemp("report_0")
    first = _run(first_dir, previous=first_dir)
    a = tmp_path_factory.mktemp("report_a") / "out"
    shutil.copytree(first_dir, a)
    sections = _run(a, previous=a)
    b = tmp_path_factory.mktemp("report_b") / "out"
    shutil.copytree(a, b)
    _run(b, previous=b)
    return sections, a, b, first


class _Checker(HTMLParser):
    def __init__(self):
        super().__init__()
        self.stack, self.errors, self.urls, self.ids = [], [], [], set()

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        for k in ("src", "href"):
            if k in a and not (a[k].startswith("data:") or a[k].startswith("#")):
                self.urls.append(a[k])
        if "id" in a:
            if a["id"] in self.ids:
                self.errors.append(f"duplicate id {a['id']}")
            self.ids.add(a["id"])
        if tag not in VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if tag in VOID:
            return
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"unbalanced </{tag}> (open: {self.stack[-3:]})")
        else:
            self.stack.pop()


def test_html_valid_and_self_contained(two_reports):
    sections, a, _, _ = two_reports
    text = (a / "index.html").read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>")
    chk = _Checker()
    chk.feed(text)
    chk.close()
    assert chk.errors == [] and chk.stack == []
    assert chk.urls == []  # no external resources: images are data: URIs, links are anchors
    assert "http://" not in text and "https://" not in text
    for s in sections:
        assert s.key in chk.ids


def test_every_section_present(two_reports):
    sections, a, _, _ = two_reports
    keys = [s.key for s in sections]
    assert keys[0] == "summary"
    assert keys[1:] == [k for k, _ in SECTION_BUILDERS]
    md = (a / "report.md").read_text(encoding="utf-8")
    for s in sections:
        assert f"## {s.title}" in md


def test_every_figure_exists(two_reports):
    _, a, _, _ = two_reports
    md = (a / "report.md").read_text(encoding="utf-8")
    figs = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", md)
    assert figs, "the report has figures"
    for f in figs:
        assert (a / f).is_file() and (a / f).stat().st_size > 1000
    html_imgs = (a / "index.html").read_text(encoding="utf-8").count('src="data:image/png;base64,')
    assert html_imgs == len(figs)


def test_results_json_keys_match_sections(two_reports):
    sections, a, _, _ = two_reports
    res = json.loads((a / "results.json").read_text())
    assert set(res) == {s.key for s in sections if s.results}
    for s in sections:
        for name in s.json_files:
            assert (a / name).is_file()


def test_two_runs_identical_except_timing(two_reports):
    """V24: same inputs, same machine -> identical JSON (timing fields excluded) and PNGs."""
    _, a, b, _ = two_reports
    names = sorted(p.name for p in a.glob("*.json") if p.name != "timings.json")
    assert names == sorted(p.name for p in b.glob("*.json") if p.name != "timings.json")
    for n in names:
        ja, jb = json.loads((a / n).read_text()), json.loads((b / n).read_text())
        assert strip_timing(ja) == strip_timing(jb), n
    for p in a.glob("*.png"):
        assert p.read_bytes() == (b / p.name).read_bytes(), p.name


def test_report_measures_v24_against_previous(two_reports):
    """V24 in the report itself: the first run has no previous report (not measured, failing);
    the second, over the first's folder, compares every JSON item and finds none differing."""
    second, _, _, first = two_reports
    v1 = next(c for s in first for c in s.checks if c.id == "V24")
    assert v1.passed is False and str(v1.figure).startswith("not measured")
    v2 = next(c for s in second if s.key == "reproducibility" for c in s.checks)
    assert v2.passed and v2.figure == 0.0 and v2.details["compared"] >= 10
    ver = next(s for s in second if s.key == "verification").json_files["verification.json"]
    row = next(r for r in ver["records"] if r["id"] == "V24")
    assert row["passed"] is True


def test_nothing_below_the_report_imports_it():
    """Imports go only downward (issue 9): no module below the report imports it."""
    root = Path(__file__).resolve().parent.parent / "hpea_analysis"
    below = [p for sub in ("analysis", "model", "control", "sim") for p in sorted((root / sub).rglob("*.py"))]
    offenders = []
    for path in below + [root / "files.py", root / "params.py", root / "checks.py"]:
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if re.match(r"\s*(from|import)\s+hpea_analysis\.report\b", line):
                offenders.append(f"{path.relative_to(root)}:{i}")
    assert offenders == []


def test_compare_reports_tool_finds_only_non_timing_differences(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "compare_reports", Path(__file__).resolve().parent.parent / "tools" / "compare_reports.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (a / "x.json").write_text(json.dumps({"k": [1, 2], "calc_avg_ms": 1.0, "n": {"v": 1}}))
    (b / "x.json").write_text(json.dumps({"k": [1, 2], "calc_avg_ms": 9.0, "n": {"v": 2}}))
    (a / "only_a.json").write_text("{}")
    assert mod.compare(a, b) == [("only_a.json", f"(missing in {b})"), ("x.json", "/n/v")]
    assert mod.compare(a, a) == []
