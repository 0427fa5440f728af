"""The first screen's verdicts (hpea_analysis.study.claims): each rule on cases built to sit on
either side of it, judged by the same study.judge the report uses."""

from __future__ import annotations

from hpea_analysis.study.claims import DECIDED, VERDICTS, paper_claims
from hpea_analysis.study.judge import judge

CTRLS = ["mpc1", "mpc2", "mpc3", "linear"]


def _case(mpc3, mpc2=30.0, mpc1=44.0, linear=53.0, fe3=11.0, fe_lin=12.0):
    """One trajectory's figures; mean |F_p| fixed so that MPC3's is 14 % below Linear's."""
    base = {"mean_abs_fp_N": 30.0, "mean_abs_fe_N": 12.0}
    return {"mpc1": {**base, "rmse_mm": mpc1}, "mpc2": {**base, "rmse_mm": mpc2},
            "mpc3": {"rmse_mm": mpc3, "mean_abs_fp_N": 30.0 * 0.86, "mean_abs_fe_N": fe3},
            "linear": {"rmse_mm": linear, "mean_abs_fp_N": 30.0, "mean_abs_fe_N": fe_lin}}


def _by(rows):
    return {r["claim"]: r for r in rows}


def test_verdicts_on_both_sides_of_each_rule():
    # 20 trajectories: MPC3 = 24 mm everywhere (the paper's 23.9 against MPC2 30, MPC1 44, linear 53)
    rows = _by(paper_claims(judge([_case(24.0) for _ in range(20)], CTRLS), None))
    assert rows["ranking by RMSE: MPC3 < MPC2 < MPC1 < Linear"]["verdict"] == "holds"
    # 1 - 24/44 = 45.5 % (paper 46): within 10 points; 1 - 24/30 = 20 % (paper 20)
    assert rows["MPC3 RMSE 46 % below MPC1"]["verdict"] == "holds"
    assert rows["MPC3 RMSE 20 % below MPC2"]["verdict"] == "holds"
    # MPC3 29 mm: ordering against MPC2 (30) holds, 3.3 % is 16.7 points from 20 %: direction only
    rows = _by(paper_claims(judge([_case(29.0) for _ in range(20)], CTRLS), None))
    assert rows["MPC3 RMSE 20 % below MPC2"]["verdict"] == "holds in direction only"
    # MPC3 31 mm: worse than MPC2 on every trajectory
    rows = _by(paper_claims(judge([_case(31.0) for _ in range(20)], CTRLS), None))
    assert rows["MPC3 RMSE 20 % below MPC2"]["verdict"] == "does not hold"
    assert rows["ranking by RMSE: MPC3 < MPC2 < MPC1 < Linear"]["verdict"] == "does not hold"
    # half and half: the set cannot decide
    mixed = [_case(29.0) for _ in range(10)] + [_case(31.0) for _ in range(10)]
    rows = _by(paper_claims(judge(mixed, CTRLS), None))
    assert rows["MPC3 RMSE 20 % below MPC2"]["verdict"] == "cannot be decided"
    assert "50 %" in rows["MPC3 RMSE 20 % below MPC2"]["reason"]
    assert all(r["verdict"] in VERDICTS for r in rows.values())
    assert DECIDED == 0.95


def test_real_time_and_missing_inputs():
    ok = {"mpc1": {"Ts_ms": 10.0, "calc_avg_ms": 0.9, "calc_p99_ms": 1.5},
          "mpc2": {"Ts_ms": 10.0, "calc_avg_ms": 0.2, "calc_p99_ms": 0.4}}
    rows = _by(paper_claims(None, ok))
    rt = rows["real-time operation of MPC1-3 at T_s = 10 ms"]
    assert rt["verdict"] == "holds" and "worst 1.50 of 10 ms" in rt["reason"]
    slow = {**ok, "mpc1": {"Ts_ms": 10.0, "calc_avg_ms": 6.0, "calc_p99_ms": 10.5}}
    assert _by(paper_claims(None, slow))["real-time operation of MPC1-3 at T_s = 10 ms"]["verdict"] == "does not hold"
    # nothing run on the admissible set: every set claim says so, none is guessed
    rows = paper_claims(None, None)
    assert {r["verdict"] for r in rows} == {"cannot be decided"}
    assert len(rows) == 1 + 5 + 1 + 2  # ranking, five relative claims, real time, two energy claims
