"""The report section "Table 2 on the identified trajectory" (issue 17): it renders the shipped
identification, its numbers are the shipped files', and it reruns nothing."""

from __future__ import annotations

import pytest

from hpea_analysis.analysis import identify as ID
from hpea_analysis.analysis import identified_files as IF
from hpea_analysis.analysis import metrics as M
from hpea_analysis.constants import CONTROLLER_NAMES
from hpea_analysis.report.blocks import Figure, Table
from hpea_analysis.report.context import ReportContext
from hpea_analysis.report.render import SECTION_BUILDERS, render_markdown
from hpea_analysis.report.sections import identified as S
from hpea_analysis.sim.family import FAMILY_PARAMETERS

pytestmark = pytest.mark.skipif(not (IF.shipped_root() / IF.SUMMARY_FILE).exists(),
                                reason="no shipped identification")


@pytest.fixture(scope="module")
def shipped():
    return IF.load_shipped()


@pytest.fixture(scope="module")
def section():
    import matplotlib

    matplotlib.use("Agg")
    return S.identified_section(ReportContext())


def _table(sec, caption_start):
    (t,) = [b for b in sec.blocks if isinstance(b, Table) and b.caption.startswith(caption_start)]
    return t


def test_section_is_placed_before_table2():
    keys = [k for k, _ in SECTION_BUILDERS]
    assert keys.index("identified") == keys.index("table2") - 1


def test_section_reruns_nothing(monkeypatch):
    """The section only reads the shipped files: any closed-loop run fails the build."""
    import matplotlib

    import hpea_analysis.sim.loop as loop

    matplotlib.use("Agg")

    def no_run(*a, **k):
        raise AssertionError("the identified section ran a simulation")

    monkeypatch.setattr(loop, "run", no_run)
    monkeypatch.setattr(loop, "simulate", no_run)
    sec = S.identified_section(ReportContext(quick=True))
    assert "best" in sec.results


def test_section_numbers_are_the_shipped_files(section, shipped):
    summ, ms = shipped["summary"], shipped["matching_set"]
    res = section.results
    # [best] of the TOML and the summary JSON: the same member
    assert res["best_theta"] == {k: ms["best"][k] for k in FAMILY_PARAMETERS}
    assert res["n_members"] == ms["meta"]["n_members"] == len(ms.get("member", []))
    assert res["n_evaluations"] == ms["meta"]["n_evaluations"]
    assert res["best_ranking"] == ms["meta"]["table2_best_ranking"]
    assert res["paper_ranking_fraction"] == ms["meta"]["table2_paper_ranking_fraction"]
    ident = ms["meta"]["identifiability"]
    assert res["pinned"] == [n for n in FAMILY_PARAMETERS if ident[n].get("pinned") is True]
    # the Table 2 cells: paper from constants, ours from the summary JSON (rounded to 2 decimals)
    t2 = summ["table2"]
    tab = _table(section, "Table 2 on the identified trajectory")
    for row, (key, _, _) in zip(tab.rows, S._ROWS):
        for j, c in enumerate(CONTROLLER_NAMES):
            paper, best, span = row[2 + 3 * j: 5 + 3 * j]
            assert paper == M.PAPER_TABLE2[c][key]
            assert best == round(t2["best"][c][key], 2)
            assert span == f"{t2['spread'][c][key]['min']:.2f}-{t2['spread'][c][key]['max']:.2f}"
    # the matched linear figures
    lin = _table(section, "What was matched")
    for row, key in zip(lin.rows, ID.FIGURE_KEYS):
        assert row[1] == summ["identify"]["target"][key] == M.PAPER_TABLE2["linear"][key]
        assert row[2] == round(ms["best"][key], 2)
    # the claims: ours on the best match from the summary JSON
    cl = _table(section, "The abstract's claims")
    assert [r[0] for r in cl.rows] == [c.text for c in M.PAPER_CLAIMS]
    assert [r[2] for r in cl.rows] == [f"{c['ours_pct']:.1f}" for c in t2["best_claims"]]


def test_section_renders_and_headlines(section):
    md = render_markdown([section])
    assert "Table 2 on the identified trajectory" in md
    assert {b.name for b in section.blocks if isinstance(b, Figure)} == {"identified_reference",
                                                                        "identified_misfit"}
    (line,) = S.headline(section.results)
    for c in CONTROLLER_NAMES:
        assert f"{section.results['best'][c]['rmse_mm']:.1f} mm" in line


def test_missing_shipped_files_are_said_not_hidden(tmp_path, monkeypatch):
    monkeypatch.setattr(IF, "shipped_root", lambda: tmp_path)
    sec = S.identified_section(ReportContext())
    assert "missing" in sec.results and IF.SUMMARY_FILE.split("/")[-1] in sec.results["missing"]
    assert S.headline(sec.results) == []


_MS = S.matching_set_results()


@pytest.mark.skipif(_MS is None, reason="the study matching_set has not run (make study)")
def test_whole_matching_set_table_from_the_study(section):
    """The study over every member (studies/matching_set.toml): one case per member of the
    shipped matching set, all four controllers complete on each; the section's figures are the
    store's (the median RMSE of each controller, and how often the paper's ranking holds, both
    recomputed here from the study's rows.json of the same code version)."""
    import json

    import numpy as np

    from hpea_analysis.report.folders import study_folders
    from hpea_analysis.report.sections.study import MATCHING_SET_STUDY

    folder = next(f for f in study_folders() if f.name == MATCHING_SET_STUDY)
    ms = section.results["matching_set_study"]
    n_members = IF.load_shipped()["matching_set"]["meta"]["n_members"]
    if ms["cases_planned"] != n_members:  # a study of an earlier matching set (v1: 340 members)
        pytest.skip(f"the study matching_set planned {ms['cases_planned']} cases, the shipped matching set "
                    f"has {n_members} members: rerun it (make study)")
    assert ms["complete_cases"] == n_members
    rows = [r for r in json.loads((folder / "rows.json").read_text()) if r["code_version"] == ms["code_version"]]
    by_case = {}
    for r in rows:
        by_case.setdefault(r["case"], {})[r["controller"]] = r["row"]["rmse_mm"]
    assert len(by_case) == n_members
    for c in CONTROLLER_NAMES:
        assert ms["figures"][c]["rmse_mm"]["median"] == pytest.approx(
            float(np.median([v[c] for v in by_case.values()])), rel=1e-12)
    holds = sum(v["mpc3"] < v["mpc2"] < v["mpc1"] < v["linear"] for v in by_case.values())
    assert ms["paper_ranking"]["holds_fraction"] == pytest.approx(holds / n_members, rel=1e-12)
    t = _table(section, "Table 2 over the whole matching set")
    assert f"{ms['figures']['mpc3']['rmse_mm']['median']:.2f}" in t.rows[0][2 + 2 * 2 + 1]
