"""The report: self-contained valid HTML, every section and figure present, results.json keys
match the sections, and two runs give identical JSON except timing fields (V24)."""

import json
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from hpea_analysis.report import Progress, ReportContext, build_report, write_report
from hpea_analysis.report.render import SECTION_BUILDERS, strip_timing

VOID = {"meta", "img", "br", "hr", "link", "input", "source", "col", "area", "base", "wbr"}


def _run(out: Path, previous: Path | None = None):
    ctx = ReportContext(progress=Progress(False), quick=True, previous_dir=previous)
    sections = build_report(ctx)
    write_report(sections, out)
    return sections


@pytest.fixture(scope="module")
def two_reports(tmp_path_factory, shared_quick_report):
    """Three quick reports, each over a copy of the one before, as repeated `make report` runs.

    The first is the session's shared ``hpea report --quick`` (tests/conftest.py; an empty folder
    before it, so it cannot measure V24); the second and third are built here by the library over
    a copy of their predecessor and measure V24 against it, so the second also checks that the
    command and the library write the same report, and the second and third must agree in every
    non-timing field.
    """
    a = tmp_path_factory.mktemp("report_a") / "out"
    shutil.copytree(shared_quick_report, a)
    sections = _run(a, previous=a)
    b = tmp_path_factory.mktemp("report_b") / "out"
    shutil.copytree(a, b)
    _run(b, previous=b)
    return sections, a, b, shared_quick_report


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


def test_every_figure_has_a_caption_saying_what_to_look_at(two_reports):
    """Every <figure> of the built page carries a non-empty <figcaption> (the text its section
    supplies, not a generic line: no two figures share one) and the Markdown repeats it."""
    _, a, _, _ = two_reports
    text = (a / "index.html").read_text(encoding="utf-8")
    figures = re.findall(r"<figure\b.*?</figure>", text, flags=re.S)
    assert len(figures) == text.count('src="data:image/png;base64,') >= 10
    caps = [re.search(r"<figcaption>(.*?)</figcaption>", f, flags=re.S) for f in figures]
    assert all(c is not None for c in caps), "a figure without a <figcaption>"
    texts = [re.sub(r"<[^>]+>", "", c.group(1)).strip() for c in caps]
    assert all(t for t in texts), "an empty figure caption"
    assert len(set(texts)) == len(texts), "two figures share one caption"
    assert all("look" in t.lower() for t in texts), [t for t in texts if "look" not in t.lower()]


def test_page_has_contents_and_collapsed_sections(two_reports):
    """The page's navigation (the browser test clicks it, tests/test_browser.py): a contents list
    linking every section, the summary an open <section> holding the claims table, every other
    section a closed <details>; report.md lists the same contents as links."""
    sections, a, _, _ = two_reports
    text = (a / "index.html").read_text(encoding="utf-8")
    nav = re.search(r'<nav class="toc".*?</nav>', text, flags=re.S).group(0)
    assert re.findall(r'href="#([^"]+)"', nav) == [s.key for s in sections]
    assert re.search(r'<section id="summary" class="first">.*?<table id="claims">.*?</section>', text, flags=re.S)
    closed = re.findall(r'<details id="([^"]+)" class="sec">', text)
    assert closed == [s.key for s in sections[1:]] and " open" not in "".join(re.findall(r"<details[^>]*>", text))
    md = (a / "report.md").read_text(encoding="utf-8")
    for s in sections:
        assert f"- [{s.title}](#{s.key})" in md


def test_table2_and_figures_run_the_identified_trajectory(two_reports):
    """One story: Table 2 and Figures 4-9 run on the identified (admissible) trajectory
    (scenarios/paper_identified.toml, durations halved in this quick report); the mild paper.toml
    is the named sensitivity case, in a section of its own with its own Table 2."""
    from hpea_analysis.constants import CONTROLLER_NAMES
    from hpea_analysis.report.blocks import Table

    sections, a, _, _ = two_reports
    by = {s.key: s for s in sections}
    t2 = by["table2"]
    assert t2.json_files["table2_comparison.json"]["scenario"]["name"] == "paper_identified (durations x0.5)"
    assert t2.results["scenario"] == "paper_identified (durations x0.5)"
    sp = by["sensitivity_paper"]
    assert sp.title == "Sensitivity: the mild paper.toml trajectory"
    assert sp.results["scenario"] == "paper (durations x0.5)"
    assert sorted(sp.results["ranking"]) == sorted(CONTROLLER_NAMES)
    assert isinstance(sp.blocks[1], Table) and sp.blocks[1].columns[-1] == "Offset-free MPC (ours)"
    # the two stories differ: the identified trajectory asks far more of the actuators
    assert t2.results["mpc3"]["rmse_mm"] > 2 * sp.results["mpc3"]["rmse_mm"]
    assert (a / "sensitivity_paper_errors.png").stat().st_size > 1000


def test_report_runs_share_equal_runs(tmp_path, monkeypatch):
    """A run two parts of the report need on the same scenario and settings is made once: on the
    default scenario our controller's 'identified' limit runs are Table 2's runs, and with
    ``--scenario`` equal to paper.toml the sensitivity case takes Table 2's runs. Short scenarios
    (0.3 s) stand in for the identified and paper trajectories to keep it quick."""
    import hpea_analysis.report.runs as R
    from hpea_analysis.sim.scenarios import Scenario, Segment

    short = Scenario((Segment("hold", 0.05), Segment("step", 0.25, to=0.02)), name="short")
    monkeypatch.setattr(R, "identified_scenario", lambda: short)
    monkeypatch.setattr(R, "paper_scenario", lambda: short)
    monkeypatch.setattr(R, "limit_step_scenario",
                        lambda: Scenario((Segment("hold", 0.05), Segment("step", 0.2, to=0.01)), name="step"))
    ctx = ReportContext(progress=Progress(False))
    table2, ours = R.closed_loop_runs(ctx), R.own_runs(ctx)
    lim = R.own_limit_runs(ctx)
    assert lim["identified"]["mpc3"] is table2["mpc3"] and lim["identified"]["ofmpc"] is ours["ofmpc"]
    # the step scenario is another one (0.25 s, not 0.3 s): its own runs
    assert lim["step"]["mpc3"] is not table2["mpc3"] and len(lim["step"]["mpc3"].x_d) < len(table2["mpc3"].x_d)
    sens = R.sensitivity_runs(ctx)
    assert all(sens[n] is r for n, r in {**table2, **ours}.items())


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
    v1 = next(r for r in json.loads((first / "verification.json").read_text())["records"] if r["id"] == "V24")
    assert v1["passed"] is False and str(v1["figure"]).startswith("not measured")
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


def _v24(ctx):
    from hpea_analysis.report.sections.reproducibility import reproducibility_section

    sec = reproducibility_section(ctx)
    return sec, next(c for c in sec.checks if c.id == "V24")


def _previous(tmp_path, ctx, **changed):
    """A previous report folder whose manifest records this report's inputs, with ``changed``."""
    from hpea_analysis.report.sections.reproducibility import report_inputs

    prev = tmp_path / "prev"
    prev.mkdir()
    inputs = {**report_inputs(ctx), **changed}
    (prev / "manifest.json").write_text(json.dumps({"inputs": inputs}), encoding="utf-8")
    return prev


def test_v24_other_inputs_are_not_comparable_not_failed(tmp_path):
    """`make bench` between two reports changes an input (the bench hash): V24 says "not
    comparable", names the input, compares nothing, and its verdict is not a failure."""
    from hpea_analysis.checks import Verdict
    from hpea_analysis.verification.verdicts import judge

    ctx = ReportContext(progress=Progress(False), quick=True)
    ctx.previous_dir = _previous(tmp_path, ctx, bench_hash="0" * 64)
    sec, c = _v24(ctx)
    assert c.passed and c.figure == "not comparable: inputs differ (bench_hash)"
    assert c.details == {"comparable": False, "inputs_differ": ["bench_hash"]}
    assert judge(c).verdict is Verdict.PASS
    assert sec.results["comparable"] is False


def test_v24_same_inputs_compares_and_excludes_timing_derived(tmp_path):
    """Same inputs: a differing deterministic item fails V24; the performance section (every
    item timing-derived) is excluded, whatever it holds."""
    from hpea_analysis.report.blocks import Section

    ctx = ReportContext(progress=Progress(False), quick=True)
    ctx.previous_dir = prev = _previous(tmp_path, ctx)
    (prev / "results.json").write_text(json.dumps({"table2": {"rmse_mm": 1.0, "ranking": ["mpc3"]},
                                                   "performance": {"bench_used": False}}), encoding="utf-8")
    ctx.cache["sections"] = [Section("table2", "t", results={"rmse_mm": 2.0, "ranking": ["mpc3"]}),
                             Section("performance", "p", results={"bench_used": True})]
    _, c = _v24(ctx)
    assert not c.passed and c.figure == 1.0
    assert c.details["differ"] == ["results.json[table2]"]
    assert c.details["excluded"] == ["results.json[performance]"]
    ctx.cache["sections"][0] = Section("table2", "t", results={"rmse_mm": 1.0, "ranking": ["mpc3"]})
    _, c = _v24(ctx)
    assert c.passed and c.figure == 0.0 and c.details["compared"] == 1


def test_parameters_section_shows_every_controllers_settings(tmp_path):
    """parameters.json and the section hold each controller's settings table beside the plant
    table, as the Table 2 runs use them; a parameter file's table that changes them is named and
    shown (it was validated but not applied before; a user's [mpc2] table now reaches the run)."""
    from hpea_analysis.control.config import load_config
    from hpea_analysis.control.settings import default_settings_for, settings_table
    from hpea_analysis.report.context import changed_settings
    from hpea_analysis.report.sections.model import parameters_section

    f = tmp_path / "p.toml"
    f.write_text("[mpc2]\nN_p = 10\n", encoding="utf-8")
    cfg = load_config(f)
    ctx = ReportContext(progress=Progress(False), params_path=f, settings=changed_settings(cfg))
    sec = parameters_section(ctx)
    pj = sec.json_files["parameters.json"]
    assert set(pj["settings"]) == {"mpc1", "mpc2", "mpc3", "linear"}
    for name, rows in pj["settings"].items():
        expected = cfg.settings["mpc2"] if name == "mpc2" else default_settings_for(name)
        assert rows == settings_table(expected)
        assert {"name", "value", "unit", "source", "description"} <= set(rows[0])
    assert next(r["value"] for r in pj["settings"]["mpc2"] if r["name"] == "N_p") == 10
    assert pj["settings_changed_from_table1"] == ["mpc2"]
    captions = [b.caption for b in sec.blocks if getattr(b, "caption", None)]
    assert sum(c.startswith("[") for c in captions) == 4


def test_table2_runs_use_the_parameter_files_controller_tables(tmp_path):
    """The report's Table 2 runs (report.runs.closed_loop_runs) with a parameter file's [mpc3] and
    [linear] tables equal plain runs with those settings, and differ from Table 1's runs; the
    other controllers keep Table 1's. A 0.3 s scenario keeps it short."""
    from hpea_analysis.control.config import load_config
    from hpea_analysis.report.context import changed_settings
    from hpea_analysis.report.runs import closed_loop_runs
    from hpea_analysis.sim.loop import SimOptions, run
    from hpea_analysis.sim.scenarios import load_scenario

    f = tmp_path / "p.toml"
    f.write_text("[mpc3]\nN_p = 8\n[linear]\nK_Pm = 1000.0\n", encoding="utf-8")
    sc = tmp_path / "s.toml"
    sc.write_text('name = "short"\n[[segment]]\ntype = "hold"\nduration_s = 0.05\n'
                  '[[segment]]\ntype = "step"\nto_m = 0.02\nduration_s = 0.25\n', encoding="utf-8")
    cfg = load_config(f)
    ctx = ReportContext(progress=Progress(False), params_path=f, scenario_path=sc,
                        settings=changed_settings(cfg))
    assert sorted(ctx.settings) == ["linear", "mpc3"]
    runs = closed_loop_runs(ctx)
    source = load_scenario(sc)
    for name in ("mpc3", "linear", "mpc2"):
        own = run(name, source, cfg.params, SimOptions(), cfg.settings[name])
        np.testing.assert_array_equal(runs[name].x_p, own.x_p, err_msg=name)
        if name != "mpc2":
            paper = run(name, source, cfg.params, SimOptions())
            assert np.max(np.abs(runs[name].x_p - paper.x_p)) > 1e-6, name


def test_table2_reports_tail_timings_and_stalls(two_reports):
    """Table 2's timing table and table2.json: p99.9, max and the samples above T_s, and the
    text's note on operating-system stalls (issue 12 item 5)."""
    from hpea_analysis.report.blocks import Bullets, Table

    sections = two_reports[0]
    t2 = next(s for s in sections if s.key == "table2")
    tab = next(b for b in t2.blocks if isinstance(b, Table) and "p99.9 [ms]" in b.columns)
    # the paper's four, then ours (a row of its own, labelled)
    assert {"max [ms]", "samples above T_s"} <= set(tab.columns) and len(tab.rows) == 5
    assert tab.rows[-1][0] == "Offset-free MPC (ours)"
    for rec in t2.json_files["table2.json"].values():
        assert {"calc_p999_ms", "calc_max_ms", "budget_overruns"} <= set(rec)
    text = " ".join(i for b in t2.blocks if isinstance(b, Bullets) for i in b.items)
    assert "operating system's stalls" in text and "Warm-up calls" in text


# ---------------------------------------------------------------------------- ours (ofmpc)

def test_table2_shows_ours_apart_from_the_papers_four(two_reports):
    """Table 2's last column is the offset-free MPC's own run (its record in table2.json under
    "ofmpc", marked not the paper's); the ranking and the claims stay the paper's four; Figure 9
    shows it against MPC3. The quick report's scenario is not the paper scenario at full length,
    so the goal is not judged there (V32 judges it)."""
    from hpea_analysis.analysis.metrics import TABLE2_ROWS
    from hpea_analysis.constants import CONTROLLER_NAMES
    from hpea_analysis.report.blocks import Table, Text

    sections, a, _, _ = two_reports
    t2 = next(s for s in sections if s.key == "table2")
    rec = t2.json_files["table2.json"]["ofmpc"]
    assert rec["controller"] == "ofmpc" and rec["paper_controller"] is False
    assert rec["label"] == "Offset-free MPC (ours)"
    tab = t2.blocks[1]
    assert isinstance(tab, Table) and tab.columns[-1] == "Offset-free MPC (ours)"
    # the column is the run's record, row by row (Table 2's printed order)
    assert [row[-1] for row in tab.rows] == [rec[k] for k, _, _ in TABLE2_ROWS]
    assert sorted(t2.results["ranking"]) == sorted(CONTROLLER_NAMES)
    assert {c["subject"] for c in t2.json_files["table2_comparison.json"]["claims"]} <= set(CONTROLLER_NAMES)
    ours = t2.json_files["table2_comparison.json"]["ours"]
    mpc3 = t2.json_files["table2.json"]["mpc3"]
    assert ours["reduction_vs_mpc3_pct"] == pytest.approx(100 * (1 - rec["rmse_mm"] / mpc3["rmse_mm"]))
    assert ours["goal_judged"] is False and ours["goal_met"] is None
    text = " ".join(b.text for b in t2.blocks if isinstance(b, Text))
    assert "it is not judged here; V32" in text
    # the limits are measured in the report: MPC3 settles short after the held step (a constant
    # error), ours hunts around zero (the module docstring measured -0.73..+0.73 mm and 5.4 mm)
    step = ours["limits"]["step"]["error"]
    assert step["mpc3"]["min_mm"] == pytest.approx(step["mpc3"]["max_mm"], abs=1e-6) and step["mpc3"]["mean_mm"] > 4
    assert step["ofmpc"]["min_mm"] < 0 < step["ofmpc"]["max_mm"] and step["ofmpc"]["mean_abs_mm"] < 1
    assert ours["limits"]["identified"]["worst_segment"] == "sine 4 Hz"
    figs = next(s for s in sections if s.key == "figures").results["figures"]
    assert figs[-1] == "fig9_ofmpc_vs_mpc3" and (a / "fig9_ofmpc_vs_mpc3.png").stat().st_size > 1000


@pytest.mark.parametrize("ours, mpc3, judged, met", [
    (5.40, 8.69, True, True),    # the paper scenario as measured (offset_free's docstring): -37.9 %
    (7.01, 9.89, True, False),   # the quick report's figures: -29.1 %, short of 30 %
    (5.40, 8.69, False, None),   # another scenario: not judged
])
def test_ours_vs_mpc3_judges_the_goal_only_on_its_scenario(ours, mpc3, judged, met):
    """Issue 16's goal (RMSE >= 30 % below MPC3, median <= 1 ms, no failure or fallback) from two
    hand-made Table 2 records; the reduction is 100 (1 - ours / MPC3) by hand."""
    from hpea_analysis.report.sections.closed_loop import ours_vs_mpc3

    rec = {"solver_failures": 0, "fallbacks": 0, "bound_violations": 0, "calc_median_ms": 0.1, "completed": True}
    c = ours_vs_mpc3(dict(rec, rmse_mm=ours), dict(rec, rmse_mm=mpc3), judged)
    assert c["reduction_vs_mpc3_pct"] == pytest.approx(100 * (1 - ours / mpc3))
    assert c["goal_judged"] is judged and c["goal_met"] is met
    bad = ours_vs_mpc3(dict(rec, rmse_mm=5.0, fallbacks=1), dict(rec, rmse_mm=10.0), True)
    assert bad["goal_met"] is False  # 50 % below, but a fallback


def test_a_parameter_files_ofmpc_table_reaches_our_controllers_run(tmp_path):
    """changed_settings keeps a parameter file's [ofmpc] table (it kept the paper's four only), so
    the report's run of our controller uses it (report.runs.own_settings)."""
    from hpea_analysis.control.config import load_config
    from hpea_analysis.control.settings import OWN_SETTINGS_CLASSES
    from hpea_analysis.report.context import changed_settings
    from hpea_analysis.report.runs import own_settings

    f = tmp_path / "p.toml"
    f.write_text("[ofmpc]\nN_p = 12\n", encoding="utf-8")
    ctx = ReportContext(progress=Progress(False), params_path=f, settings=changed_settings(load_config(f)))
    assert sorted(ctx.settings) == ["ofmpc"]
    assert own_settings(ctx).N_p == 12 and OWN_SETTINGS_CLASSES["ofmpc"]().N_p == 15


def test_figure_blocks_leave_pyplots_registry_and_still_render():
    """A report holds more figures than pyplot keeps open without a RuntimeWarning (20; the
    suite turns warnings into errors): each Figure block takes its figure out of pyplot's
    registry at once, and the PNG written is the same as from a figure left open."""
    import io

    import matplotlib.pyplot as plt

    from hpea_analysis.report.blocks import Figure

    def draw():
        fig, ax = plt.subplots(figsize=(2, 1.5))
        ax.plot([0, 1, 2], [0, 1, 4])
        return fig

    before = len(plt.get_fignums())
    blocks = [Figure(f"f{i}", draw(), f"figure {i}: look at the parabola") for i in range(25)]
    assert len(plt.get_fignums()) == before
    ref = draw()
    pngs = []
    for f in (blocks[0].fig, ref):
        buf = io.BytesIO()
        f.savefig(buf, format="png", dpi=50, metadata={"Software": None})
        pngs.append(buf.getvalue())
    plt.close(ref)
    assert pngs[0][:8] == b"\x89PNG\r\n\x1a\n" and pngs[0] == pngs[1]


def test_a_figure_needs_a_caption():
    """A figure block without a caption is refused where it is made (the caption tells the reader
    what to look at; render.py relies on it)."""
    import matplotlib.pyplot as plt

    from hpea_analysis.report.blocks import Figure

    for caption in ("", "   "):
        with pytest.raises(ValueError, match="caption"):
            Figure("f", plt.figure(), caption)
