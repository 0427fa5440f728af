"""The report's requirements section: robustness of the report's runs and the shipped
falsification rendered with units a reader reads, counterexamples replayed to their stored value."""

from __future__ import annotations

import math

import pytest

from hpea_analysis.control.registry import build
from hpea_analysis.model.plant import Plant
from hpea_analysis.params import TABLE1
from hpea_analysis.report.context import ReportContext
from hpea_analysis.report.sections.requirements import FALSIFY_FOLDER, display_value, requirements_section
from hpea_analysis.sim.loop import SimOptions, simulate
from hpea_analysis.sim.scenarios import paper_scenario
from hpea_analysis.study.falsify import falsification_table


def test_display_value_units():
    assert display_value(-87215.9, "Pa") == ("-87.2", "kPa")  # the MPC1 pressure counterexample
    assert display_value(-0.000515, "m") == ("-0.515", "mm")
    assert display_value(math.inf, "m/s") == ("never applied", "m/s")
    assert display_value(math.nan, "N")[0] == "n/a"


@pytest.fixture(scope="module")
def short_ctx():
    # a short linear run stands in for Table 2's (the section reads them from the context cache)
    sc = paper_scenario().time_scaled(0.1)
    run = simulate(Plant(TABLE1), build("linear", TABLE1), sc, SimOptions())
    ctx = ReportContext(quick=True)
    ctx.cache["closed_loop_runs"] = {"linear": run}
    ctx.cache["own_runs"] = {}
    return ctx, run


def test_section_robustness_matches_the_monitor_and_the_shipped_table(short_ctx):
    from hpea_analysis.analysis.requirements import default_requirements, robustness
    ctx, run = short_ctx
    sec = requirements_section(ctx)
    assert sec.results["table2_robustness"]["linear"] == robustness(run, default_requirements())
    assert sec.results["table2_robustness"]["linear"]["fe_bound"] >= 0.0  # holds by construction
    shipped = falsification_table(FALSIFY_FOLDER)
    assert sec.results["falsification"]["rows"] == shipped["rows"]
    assert "fe_bound" in sec.results["falsification"]["never_falsified"]
    assert sec.results["falsification"]["replays"] == {}  # quick: no replays
    assert any("replays: skipped" in getattr(b, "text", "") for b in sec.blocks)


def test_full_section_replays_a_counterexample_to_its_stored_robustness(short_ctx, monkeypatch):
    # one counterexample (the linear controller at an end stop) keeps the test short; the
    # replay of every one is hpea falsify's own test (tests/test_falsify.py)
    import copy

    from hpea_analysis.study import falsify as F
    shipped = falsification_table(FALSIFY_FOLDER)
    one = copy.deepcopy(shipped)
    for row in one["rows"]:
        for c, cell in row["cells"].items():
            cell["falsified"] = (c, row["requirement"]) == ("linear", "end_stop_speed")
    monkeypatch.setattr(F, "falsification_table", lambda folder: one)
    ctx, _ = short_ctx
    sec = requirements_section(ReportContext(quick=False, cache=dict(ctx.cache)))
    reps = sec.results["falsification"]["replays"]
    assert list(reps) == ["linear/end_stop_speed"]
    # bit-identical replay of the stored -0.958 m/s (studies/falsify/falsification.json)
    assert reps["linear/end_stop_speed"]["replayed"] == reps["linear/end_stop_speed"]["stored"]
    assert reps["linear/end_stop_speed"]["stored"] == pytest.approx(-0.9578, abs=1e-4)
    assert [b.name for b in sec.blocks if type(b).__name__ == "Figure"] == ["counterexamples"]


def test_a_study_that_monitored_requirements_gets_its_table(short_ctx, tmp_path):
    # a summary.json as the engine writes it (study.robustness.requirements_summary's form): the
    # section renders it, it computes nothing; values chosen here so each cell's text is known
    import json

    folder = tmp_path / "s"
    folder.mkdir()
    block = {"set": "hpea", "runs": 4, "missing": 0, "errors": 0, "replay_differs": 0,
             "requirements": [{"name": "pressure_range", "unit": "Pa"}, {"name": "step_settle", "unit": "m"}],
             "per_controller": {
                 "linear": {"pressure_range": {"runs": 2, "violated": 1, "vacuous": 0, "min": -2500.0,
                                               "median": 100.0},
                            "step_settle": {"runs": 2, "violated": 0, "vacuous": 2, "min": None, "median": None}},
                 "mpc2": {"pressure_range": {"runs": 2, "violated": 0, "vacuous": 0, "min": 4000.0,
                                             "median": 5000.0},
                          "step_settle": {"runs": 2, "violated": 0, "vacuous": 0, "min": 0.002,
                                          "median": 0.003}}}}
    (folder / "summary.json").write_text(json.dumps({"study": "s", "requirements": block}), encoding="utf-8")
    ctx, _ = short_ctx
    sec = requirements_section(ctx, folders=[folder])
    assert sec.results["studies"] == {"s": block}
    t = next(b for b in sec.blocks if getattr(b, "caption", "").startswith("Study `s`"))
    assert t.rows[0] == ["pressure_range [kPa]", "**-2.5** (1 of 2 violated)", "4 (0 of 2)"]
    assert t.rows[1] == ["step_settle [mm]", "never applied (0 of 2)", "2 (0 of 2)"]
    # a folder without the block (a study that did not ask) adds nothing
    (folder / "summary.json").write_text(json.dumps({"study": "s"}), encoding="utf-8")
    assert requirements_section(ctx, folders=[folder]).results["studies"] == {}
