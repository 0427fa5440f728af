"""The N_p growth record of the benchmark (hpea_analysis.bench.horizon) from a real tiny
measurement: MPC3 at N_p = 15 and 120 on a 30 ms growth scenario (3 controller samples of its
10 ms period), in 3 interleaved rounds. Its structure and its arithmetic are asserted, never a
wall-clock figure."""

import math

import numpy as np

import pytest

from hpea_analysis.bench import goals as BG
from hpea_analysis.bench import horizon as BH
from hpea_analysis.bench import tables as BTab
from hpea_analysis.params import TABLE1


@pytest.fixture(scope="module")
def growth():
    return BH.horizon_growth(TABLE1, ("mpc3",), horizons=(120, 15), duration=0.03, rounds=3)


def test_growth_record_structure(growth):
    assert growth["horizons"] == [15, 120]  # sorted
    assert growth["duration_s"] == 0.03 and "50 mm step" in growth["scenario"]
    assert growth["rounds"] == 3
    rec = growth["controllers"]["mpc3"]
    assert [r["N_p"] for r in rec["rows"]] == [15, 120]
    for r in rec["rows"]:
        # 0.03 s at T_s = 10 ms: 3 samples (the loop samples at t = 0, 10, 20 ms)
        assert r["n_samples"] == 3
        # the row's median is the median of its rounds' medians (one per round)
        assert len(r["median_us_rounds"]) == 3 and r["median_us"] == float(np.median(r["median_us_rounds"]))
        # p99 and max pool the 9 samples of the 3 rounds, so neither is below any round's median
        assert r["max_us"] >= r["p99_us"] >= max(r["median_us_rounds"]) >= r["median_us"] > 0
        assert r["wall_s"] > 0
        # MPC3's QP at either horizon is solved on every sample of the step, in every round
        assert (r["solver_failures"], r["fallbacks"], r["completed"]) == (0, 0, True)


def test_growth_ratio_and_exponent_follow_from_the_rows(growth):
    rec = growth["controllers"]["mpc3"]
    m15, m120 = (r["median_us"] for r in rec["rows"])
    assert rec["ratio_120_over_15"] == m120 / m15
    # a least-squares line through two points in log-log passes through both:
    # k = log(m120 / m15) / log(120 / 15)
    assert rec["growth_exponent"] == pytest.approx(math.log(m120 / m15) / math.log(8.0), rel=1e-9)


def test_growth_feeds_its_goal_and_table(growth):
    doc = {"controllers": {"mpc3": {}}, "np_growth": growth}
    g = {x["key"]: x for x in BG.evaluate_goals(doc)}["mpc3_np_growth"]
    assert g["measured"] == growth["controllers"]["mpc3"]["ratio_120_over_15"]
    if g["measured"] <= 10:
        assert g["verdict"] == "MET"
    else:  # e.g. 114 / 10 = 11.40x over (measured on this machine)
        assert g["verdict"] == f"NOT MET: {g['measured'] / 10:.2f}x over the goal"
    rows = BTab.np_growth_rows(doc)
    assert len(rows) == 2 and all(len(r) == len(BTab.NP_GROWTH_COLUMNS) for r in rows)
    assert rows[0][6] == "1"  # the N_p = 15 row relative to itself


def test_bad_horizon_is_refused():
    with pytest.raises(ValueError, match="each must be >= 1"):
        BH.horizon_growth(TABLE1, ("mpc3",), horizons=(0, 15), duration=0.03)


@pytest.mark.parametrize("rounds", [0, 1.5])
def test_bad_rounds_are_refused(rounds):
    with pytest.raises(ValueError, match="must be an integer >= 1"):
        BH.horizon_growth(TABLE1, ("mpc3",), horizons=(15,), duration=0.03, rounds=rounds)


def test_rounds_alternate_the_order_of_the_horizons():
    # the progress lines say the order the runs were made in: ascending, descending, ascending
    lines = []
    BH.horizon_growth(TABLE1, ("mpc3",), horizons=(15, 30), duration=0.02, rounds=3, progress=lines.append)
    order = [int(x.split("N_p = ")[1].split()[0]) for x in lines]
    assert order == [15, 30, 30, 15, 15, 30]
    assert "(round 2 of 3)" in lines[2]
