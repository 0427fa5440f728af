"""The goals of issues 14, 15 and 25 (hpea_analysis.bench.goals) evaluated on hand-made bench
documents: each expected verdict is computed by hand in the comment beside it. No wall-clock
figure is measured here."""

import math

import pytest

from hpea_analysis.bench import goals as BG
from hpea_analysis.bench import tables as BTab


def _backend(median, p99, statuses=None, fallbacks=0, rt=math.nan):
    return {"median_us": median, "p99_us": p99, "max_us": 2 * p99, "statuses": statuses or {"solved": 100},
            "fallbacks": fallbacks, "realtime_factor": rt}


def _doc():
    """MPC2 with both backends, MPC3 with a DAQP that refused samples, no MPC1, a plant, a
    growth record and a study throughput record."""
    mpc2 = {"median_us": 60.0, "p99_us": 120.0, "realtime_factor": 80.0,
            "closed_loop": {"solver_failures": 0, "bound_violations": 0, "applied_out_of_bounds": 0},
            "backends": {"piqp": _backend(60.0, 120.0, rt=80.0),
                         "daqp": {**_backend(30.0, 90.0, rt=160.0), "closed_loop_solver_failures": 0,
                                  "closed_loop_bound_violations": 0}},
            "peers": {"piqp_dense": {"median_us": 50.0}},
            "agreement": {"refused_total": 0, "bound_violations_total": 0, "disagreements": 0}}
    mpc3 = {"median_us": 50.0, "p99_us": 100.0,
            "backends": {"piqp": _backend(50.0, 100.0),
                         "daqp": _backend(10.0, 20.0, statuses={"solved": 97, "max_iter_reached": 3},
                                          fallbacks=3)},
            "agreement": {"refused_total": 2, "bound_violations_total": 1, "disagreements": 2}}
    return {"controllers": {"mpc2": mpc2, "mpc3": mpc3},
            "plant": {"steps_per_s": 5e5},
            "np_growth": {"horizons": [15, 120], "controllers": {"mpc2": {"ratio_120_over_15": 8.0}}},
            "study_throughput": {"ratio_2_over_1": 1.5}}


@pytest.fixture(scope="module")
def g():
    return {x["key"]: x for x in BG.evaluate_goals(_doc())}


def test_every_goal_is_evaluated_once(g):
    assert len(g) == len(BG.GOALS) == len({x.key for x in BG.GOALS})
    assert {x.issue for x in BG.GOALS} == {7, 14, 15, 25}


def test_met_goals(g):
    # MPC2: DAQP certified every sample (statuses all solved, no fallback) and is the faster:
    # median 30 <= 40 us, p99 90 <= 150 us, both MET, of the DAQP row
    assert g["mpc2_fastest_median"]["verdict"] == "MET" and g["mpc2_fastest_median"]["measured"] == 30.0
    assert g["mpc2_fastest_median"]["note"] == "daqp"
    assert g["mpc2_fastest_p99"]["verdict"] == "MET" and g["mpc2_fastest_p99"]["measured"] == 90.0
    # DAQP closed loop 160x >= 150x; N_p growth 8 <= 10; zero counts meet "<= 0"
    assert g["mpc2_realtime_daqp"]["verdict"] == "MET"
    assert g["mpc2_np_growth"]["verdict"] == "MET" and g["mpc2_np_growth"]["measured"] == 8.0
    for k in ("mpc2_certificate_failures", "mpc2_bound_violations", "mpc2_backend_agreement"):
        assert g[k]["verdict"] == "MET" and g[k]["measured"] == 0.0 and g[k]["met"], k


def test_missed_goals_by_factor(g):
    # plant 5e5 steps/s against >= 1e6: short by 1e6 / 5e5 = 2.00x
    assert g["plant_steps_per_s"]["verdict"] == "NOT MET: 2.00x short of the goal"
    # MPC2 PIQP closed loop 80x against >= 100x: 100 / 80 = 1.25x short
    assert g["mpc2_realtime_piqp"]["verdict"] == "NOT MET: 1.25x short of the goal"
    # MPC2 PIQP path 60 us over the no-guard floor 50 us = 1.2 <= 1.25: met
    assert g["mpc2_piqp_floor"]["measured"] == pytest.approx(1.2) and g["mpc2_piqp_floor"]["met"]
    # MPC3: DAQP (10 us) refused 3 timed samples, so it is not certified; the fastest certified
    # backend is PIQP at 50 us against <= 40 us: 50 / 40 = 1.25x over
    assert g["mpc3_fastest_median"]["verdict"] == "NOT MET: 1.25x over the goal"
    assert g["mpc3_fastest_median"]["note"] == "piqp"
    # MPC3 certificate failures: 3 timed (DAQP) + 2 in the agreement pass, closed loops not
    # timed = 5 against a goal of 0
    assert g["mpc3_certificate_failures"]["verdict"] == "NOT MET: 5 > 0"
    assert g["mpc3_certificate_failures"]["factor"] == math.inf
    assert g["mpc3_bound_violations"]["verdict"] == "NOT MET: 1 > 0"
    assert g["mpc3_backend_agreement"]["verdict"] == "NOT MET: 2 > 0"
    # study: 1.5 against >= 1.8: 1.8 / 1.5 = 1.20x short
    assert g["study_2_workers"]["verdict"] == "NOT MET: 1.20x short of the goal"


def test_unmeasured_goals_say_why(g):
    # MPC1 has no record at all
    assert g["mpc1_fastest_median"]["verdict"] == "NOT MEASURED: MPC1 not measured (--controllers)"
    assert not g["mpc1_fastest_median"]["met"] and math.isnan(g["mpc1_fastest_median"]["measured"])
    # MPC3 has no piqp_dense peer, no growth record, and no timed closed loop
    assert g["mpc3_piqp_floor"]["verdict"] == "NOT MEASURED: the piqp_dense peer was not measured (--peers)"
    assert g["mpc3_np_growth"]["verdict"] == ("NOT MEASURED: the N_p growth stage did not run for it "
                                              "(--horizons)")
    assert g["mpc3_realtime_piqp"]["verdict"].startswith("NOT MEASURED: the closed loop timed by")
    # a custom label for the in-report measurement keeps the reason
    doc = {"controllers": {}}
    r = {x["key"]: x for x in BG.evaluate_goals(doc, "not measured in-report")}
    assert r["plant_steps_per_s"]["verdict"] == ("not measured in-report: the plant-alone stage "
                                                 "(not with --no-plant)")


def test_growth_without_both_goal_horizons_is_unmeasured():
    # horizons 15 and 60 only: the ratio 120/15 is NaN and the verdict names the horizons
    doc = {"controllers": {"mpc3": {}},
           "np_growth": {"horizons": [15, 60], "controllers": {"mpc3": {"ratio_120_over_15": math.nan}}}}
    r = {x["key"]: x for x in BG.evaluate_goals(doc)}
    assert r["mpc3_np_growth"]["verdict"] == "NOT MEASURED: horizons 15 and 120 not both measured (had [15, 60])"


def test_goal_rows_carry_the_note_and_the_issue(g):
    rows = {r[0]: r for r in BTab.goals_table_rows({"goals": list(g.values())})}
    row = rows["MPC2 median per-sample time, fastest certified backend"]
    assert len(row) == len(BTab.GOAL_COLUMNS)
    assert row[2] == "30 (daqp)" and row[3] == "MET" and row[4] == 14


def test_issue25_goals():
    """DAQP path against DAQP's own time, and the MPC loops against the linear one."""
    doc = _doc()
    doc["controllers"]["mpc2"]["backends"]["daqp"]["solver_median_us"] = 12.0
    doc["controllers"]["mpc3"]["backends"]["daqp"]["solver_median_us"] = 4.0
    doc["controllers"]["linear"] = {"realtime_factor": 200.0}
    doc["controllers"]["mpc3"]["realtime_factor"] = 120.0
    g = {x["key"]: x for x in BG.evaluate_goals(doc)}
    # MPC2: 30 / 12 = 2.5 > 2: missed by 2.5 / 2 = 1.25x; MPC3: 10 / 4 = 2.5 likewise
    assert g["mpc2_daqp_overhead"]["measured"] == 2.5 and g["mpc2_daqp_overhead"]["verdict"].startswith("NOT MET")
    assert g["mpc2_daqp_overhead"]["factor"] == pytest.approx(1.25)
    # MPC2 loop 80x / linear 200x = 0.4 < 0.5: missed; MPC3 120 / 200 = 0.6 >= 0.5: met
    assert g["mpc2_vs_linear"]["measured"] == pytest.approx(0.4) and not g["mpc2_vs_linear"]["met"]
    assert g["mpc3_vs_linear"]["measured"] == pytest.approx(0.6) and g["mpc3_vs_linear"]["verdict"] == "MET"
    # MPC1 not in the document; without the linear loop the ratio is not measured, with a reason
    assert g["mpc1_vs_linear"]["verdict"].startswith("NOT MEASURED")
    assert BG.evaluate_goals(_doc())[-2]["verdict"].startswith("NOT MEASURED: the linear")
