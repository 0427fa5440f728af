"""The study-throughput record of the benchmark (hpea_analysis.bench.study_throughput) from a
real tiny run: the fixed study at 2 cases (x linear, MPC3 = 4 runs) and 1/20 of the paper
scenario's durations, in 2 interleaved rounds on real Dask LocalClusters with 1 and then 2
single-threaded worker processes on loopback (never a mock). Its structure, the run counts and the workers are
asserted; runs/s only as > 0 (a wall-clock figure: its goal lives in `hpea bench`)."""

import math

import pytest

from hpea_analysis.bench import command as B
from hpea_analysis.bench import goals as BG
from hpea_analysis.bench import study_throughput as BST
from hpea_analysis.bench import tables as BTab


@pytest.fixture(scope="module")
def rec():
    return BST.study_throughput(BST.throughput_study(runs=2, time_scale=0.05), rounds=2)


def test_throughput_record_structure(rec):
    assert rec["study"] == "bench_throughput" and rec["controllers"] == ["linear", "mpc3"]
    # 2 cases x 2 controllers
    assert rec["cases"] == 2 and rec["planned_runs"] == 4 and rec["batch"] == 1 and rec["rounds"] == 2
    assert set(rec["by_workers"]) == {"1", "2"}
    for n, w in rec["by_workers"].items():
        # the cluster really had n workers, the engine saw n, and n distinct workers ran tasks
        # (the scheduler's task stream) in every round (the smallest over the rounds is kept);
        # one task per run at batch 1, counts summed over the 2 rounds: 2 x 4
        assert (w["cluster_workers"], w["engine_workers"], w["workers_used"]) == (int(n),) * 3, w
        assert w["rounds"] == 2 and w["tasks"] == 8 and w["planned"] == w["computed"] == 8
        assert (w["lost_retried"], w["task_errors"], w["run_errors"], w["incomplete"], w["duplicates"]) \
            == (0, 0, 0, 0, 0)
        # every worker ran the untimed warm-up (one run per controller) without an error
        assert w["warmup_workers"] == int(n) and w["warmup_errors"] == 0
        assert w["runs_per_s"] > 0 and w["wall_s"] > 0 and len(w["runs_per_s_rounds"]) == 2
        # the figure is the median round's (of 2: the faster) and is its runs over its wall time
        assert w["runs_per_s"] == max(w["runs_per_s_rounds"])
        assert w["runs_per_s"] == pytest.approx(rec["planned_runs"] / w["wall_s"])
    r = rec["by_workers"]
    assert rec["ratio_2_over_1"] == r["2"]["runs_per_s"] / r["1"]["runs_per_s"]
    assert math.isfinite(rec["ratio_2_over_1"]) and rec["ratio_2_over_1"] > 0
    assert rec["ratio_rounds"] == [b / a for a, b in zip(r["1"]["runs_per_s_rounds"], r["2"]["runs_per_s_rounds"])]


def test_throughput_feeds_its_goal_table_and_problems(rec):
    doc = {"controllers": {}, "study_throughput": rec}
    g = {x["key"]: x for x in BG.evaluate_goals(doc)}["study_2_workers"]
    assert g["measured"] == rec["ratio_2_over_1"] and g["verdict"] != "" and "MEASURED" not in g["verdict"]
    rows = BTab.study_throughput_rows(doc)
    assert [r[0] for r in rows] == ["1", "2"] and all(len(r) == len(BTab.STUDY_THROUGHPUT_COLUMNS) for r in rows)
    assert B.problems(doc) == []
    # a lost run and a worker that ran nothing are problems of the benchmark, never hidden
    bad = {**rec, "by_workers": {**rec["by_workers"],
                                 "2": {**rec["by_workers"]["2"], "computed": 3, "task_errors": 1,
                                       "workers_used": 1}}}
    out = B.problems({"controllers": {}, "study_throughput": bad})
    assert len(out) == 2 and "3 of 8 runs computed" in out[0] and "1 ran tasks" in out[1]


def test_stage_drops_a_realtime_policy_and_takes_it_back():
    # `hpea bench --sched auto` may hold SCHED_FIFO; the study's worker processes must not
    # inherit it (a study runs under the normal policy), and the timed stages after it need it back
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    except (AttributeError, PermissionError, OSError) as exc:
        pytest.skip(f"SCHED_FIFO refused here: {exc}")
    try:
        with BST._normal_policy() as policy:
            assert os.sched_getscheduler(0) == os.SCHED_OTHER and policy.startswith("SCHED_OTHER (dropped")
        assert os.sched_getscheduler(0) == os.SCHED_FIFO and os.sched_getparam(0).sched_priority == 10
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    with BST._normal_policy() as policy:
        assert policy == "SCHED_OTHER"
