"""`hpea bench` (hpea_analysis.bench.command): option checks, the problem/finding classification of a
bench document, and one short end-to-end run (issue 7). Speed is measured by `make bench`,
never asserted here."""

import json

import pytest

from hpea_analysis.bench import command as B
from hpea_analysis.bench import goals as BG
from hpea_analysis.bench import peers as BP
from hpea_analysis.bench import run as BR
from hpea_analysis.cli import main
from hpea_analysis.report.sections import performance as RP


def _peer(**over):
    rec = {"peer_better": 0, "disagreements": 0, "peer_worse": 0, "failures": {},
           "peer_cheaper_within_gap": 0, "max_cheaper_within_gap_rel": 0.0,
           "max_first_input_diff": 0.0, "tolerance": 1e-6, "max_cost_gap_rel": 0.0}
    rec.update(over)
    return rec


def _doc(peer=None, **ctrl):
    rec = {"replay_max_abs_diff": 0.0, "statuses": {"solved": 10}, "fallbacks": 0,
           "peers": {"osqp": peer if peer is not None else _peer()}}
    rec.update(ctrl)
    return {"controllers": {"mpc3": rec}}


def test_a_clean_document_has_no_problems_and_no_findings():
    assert B.problems(_doc()) == [] and B.findings(_doc()) == []


@pytest.mark.parametrize("doc, needle", [
    (_doc(replay_max_abs_diff=1e-6), "replay differs"),
    (_doc(statuses={"solved": 9, "max_iter_reached": 1}), "controller statuses"),
    (_doc(fallbacks=2), "fallbacks 2"),
    (_doc(_peer(peer_better=1, max_cost_gap_rel=1e-3)), "cheaper than ours beyond"),
    # a disagreement the peer's cost does not explain (3 disagree, 1 explained)
    (_doc(_peer(disagreements=3, peer_worse=1)), "2 first-input disagreements"),
    (_doc(peers_missing=["cvxpy: No module named cvxpy"]), "peer not available"),
])
def test_each_kind_of_problem_is_reported(doc, needle):
    out = B.problems(doc)
    assert len(out) == 1 and needle in out[0]


def test_peer_limitations_are_findings_not_problems():
    doc = _doc(_peer(failures={"maximum iterations reached": 4}, disagreements=4, peer_worse=4,
                     max_first_input_diff=0.5, peer_cheaper_within_gap=1,
                     max_cheaper_within_gap_rel=5e-6))
    assert B.problems(doc) == []
    f = B.findings(doc)
    assert len(f) == 3
    assert "peer failures" in f[0] and "within our certificate's duality gap" in f[1]
    assert "costs more than ours" in f[2]


@pytest.mark.parametrize("argv, msg", [
    (["--peers", "gurobi"], "unknown peer 'gurobi'"),
    (["--controllers", "mpc4"], "unknown controller 'mpc4'"),
    (["--controllers", ","], "name at least one controller"),
    (["--samples", "0"], "--samples must be >= 1"),
    (["--peer-samples", "-3"], "--peer-samples must be >= 1"),
    (["--out", "/nonexistent-dir/x/bench.json"], "does not exist"),
    (["--horizons", "15,abc"], "--horizons: 'abc' is not an integer"),
    (["--horizons", "0,15"], "--horizons: N_p = 0 must be >= 1"),
    (["--horizon-duration", "0.01"], "--horizon-duration must be >= 0.02 s"),
    (["--horizon-rounds", "0"], "--horizon-rounds must be >= 1"),
    (["--study-cases", "-1"], "--study-cases must be >= 0"),
    (["--study-rounds", "0"], "--study-rounds must be >= 1"),
])
def test_bad_options_are_one_line_errors_and_write_nothing(argv, msg, capsys, tmp_path):
    rc = main(["bench", *argv] + ([] if "--out" in argv else ["--out", str(tmp_path / "b.json")]))
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("hpea: error: ") and msg in err
    assert not (tmp_path / "b.json").exists()


def test_short_bench_run_writes_every_required_figure(tmp_path, capsys):
    # MPC3 and the linear controller, 60 timed samples each, one peer on 20 QPs, no plant, no
    # N_p growth and no study throughput (their own tests: test_bench_horizon.py,
    # test_bench_study_throughput.py)
    out = tmp_path / "bench.json"
    rc = main(["bench", "--controllers", "mpc3,linear", "--samples", "60", "--peer-samples", "20",
               "--peers", "piqp_dense", "--no-plant", "--horizons", "none", "--study-cases", "0",
               "--sched", "normal", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    doc = json.loads(out.read_text())
    assert set(doc["controllers"]) == {"mpc3", "linear"} and "plant" not in doc
    for name in ("mpc3", "linear"):
        r = doc["controllers"][name]
        # issue 7, item 5: the keys every controller record carries
        for k in ("median_us", "p99_us", "max_us", "piqp_median_us", "realtime_factor"):
            assert k in r, (name, k)
        assert r["n_samples"] >= 60 and r["replay_max_abs_diff"] == 0.0
        assert r["median_us"] > 0 and r["realtime_factor"] > 0
    p = doc["controllers"]["mpc3"]["peers"]["piqp_dense"]
    # the same solver without the guard returns our first inputs (PEER_TOLERANCES: 1e-9)
    assert p["agrees"] and p["max_first_input_diff"] <= BP.PEER_TOLERANCES["piqp_dense"]["mpc3"]
    assert doc["problems"] == []
    # the backends behind our guard on every replayed MPC3 sample (1,100 of the paper scenario):
    # both certified everywhere and agreeing within the certified tolerance (V25, measured 2e-10)
    a = doc["controllers"]["mpc3"]["agreement"]
    assert a["samples"] == doc["controllers"]["mpc3"]["samples_per_pass"] and a["disagreements"] == 0
    assert a["both_certified"] == a["samples"] and a["bound_violations_total"] == 0
    assert "np_growth" not in doc and "study_throughput" not in doc
    g = {x["key"]: x for x in doc["goals"]}
    assert g["mpc3_backend_agreement"]["verdict"] == "MET"
    assert g["study_2_workers"]["verdict"] == ("NOT MEASURED: the study-throughput stage "
                                               "(--study-cases > 0)")
    # every goal is printed with its figure and verdict; those of absent controllers are
    # "NOT MEASURED", and none is silently dropped
    assert len(doc["goals"]) == len(BG.GOALS)
    for g in doc["goals"]:
        assert g["goal"] in text
    assert f"goals met: {sum(g['met'] for g in doc['goals'])} of {len(BG.GOALS)}" in text


def test_bench_document_location(tmp_path, monkeypatch):
    # the report reads bench.json from its own output folder, where `hpea bench` writes it by
    # default (both default to reports/); $HPEA_BENCH_JSON overrides both
    monkeypatch.delenv("HPEA_BENCH_JSON", raising=False)
    assert BR.default_bench_path(tmp_path) == tmp_path / "bench.json"
    assert BR.default_bench_path("reports").as_posix() == "reports/bench.json"
    monkeypatch.setenv("HPEA_BENCH_JSON", str(tmp_path / "elsewhere.json"))
    assert BR.default_bench_path(tmp_path) == tmp_path / "elsewhere.json"


def test_distribution_figure_has_one_legend_naming_every_peer(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "--controllers", "mpc3", "--samples", "30", "--peer-samples", "10",
                 "--peers", "piqp_dense,osqp", "--no-plant", "--horizons", "none", "--study-cases", "0",
                 "--sched", "normal", "--out", str(out)]) == 0
    fig = RP.distribution_figure(json.loads(out.read_text()), "t")
    assert len(fig.axes) == 1 and fig.axes[0].get_legend() is None  # no legend over the data
    (leg,) = fig.legends
    labels = [t.get_text() for t in leg.get_texts()]
    assert "PIQP dense, no guard median" in labels and "OSQP median" in labels
    assert "goal (median)" in labels and "per-sample time" in labels


def test_report_performance_section_shows_every_goal_and_the_new_tables(tmp_path, capsys):
    # a short bench run with the N_p growth stage (MPC3 at N_p = 15 and 30 on a 30 ms scenario)
    # read back by the report's performance section from the report folder
    from hpea_analysis.bench.tables import GOAL_COLUMNS, NP_GROWTH_COLUMNS
    from hpea_analysis.report.blocks import Table
    from hpea_analysis.report.context import ReportContext

    out = tmp_path / "bench.json"
    assert main(["bench", "--controllers", "mpc3", "--samples", "30", "--peers", "piqp_dense",
                 "--no-plant", "--horizons", "15,30", "--horizon-duration", "0.03", "--horizon-rounds", "1",
                 "--study-cases", "0",
                 "--sched", "normal", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "per-sample time against N_p" in text and "QP backends behind our guard" in text
    doc = json.loads(out.read_text())
    assert doc["np_growth"]["rounds"] == 1  # --horizon-rounds reached the stage
    ctx = ReportContext(quick=True, previous_dir=tmp_path, cache={"performance_inreport": doc})
    sec = RP.performance_section(ctx)
    tables = [b for b in sec.blocks if isinstance(b, Table)]
    goal_tables = [t for t in tables if t.columns == GOAL_COLUMNS]
    # the bench run's goals and the in-report ones: every goal of issues 7, 14, 15 and 25 in each
    assert len(goal_tables) == 2 and all(len(t.rows) == len(BG.GOALS) for t in goal_tables)
    assert {r[4] for r in goal_tables[0].rows} == {7, 14, 15, 25}
    (growth,) = [t for t in tables if t.columns == NP_GROWTH_COLUMNS]
    assert [r[1] for r in growth.rows] == [15, 30]
    # N_p = 120 was not measured: the goal says so, it is not dropped
    g = {r[0]: r for r in goal_tables[0].rows}
    assert g["MPC3 per-sample time at N_p = 120 / at N_p = 15 (medians)"][3] == \
        "NOT MEASURED: horizons 15 and 120 not both measured (had [15, 30])"
    assert "np_growth" in sec.timings["bench"]
