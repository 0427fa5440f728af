"""The physical limit in every study row (issue 18): each case's certified lower bound, computed
once per case on the study's cluster, kept in the store and joined to every run.

Real runs on a real two-worker ``LocalCluster``: a tiny study of the linear controller and MPC2
on the paper-like scenario at 0.03 of its durations over two drawn plants.
"""

from __future__ import annotations

import csv
import json
import math

from hpea_analysis.analysis.limits import lower_bound
from hpea_analysis.study.engine import run_study
from hpea_analysis.study.plan import plan
from hpea_analysis.study.spec import study_from_mapping

STUDY = {"name": "limits_test", "seed": 7, "runs": 2, "controllers": ["linear", "mpc2"],
         "scenario": {"base": "paper", "time_scale": 0.03},
         "factors": {"plant": {"m_L": {"dist": "uniform", "lower": 8.0, "upper": 12.0}}}}


def test_every_row_carries_its_cases_bound_and_no_run_is_below_it(tmp_path, cluster):
    spec = study_from_mapping(STUDY, origin="limits_test")
    out = tmp_path / "L"
    lines = []
    o = run_study(spec, out, scheduler=cluster.scheduler_address, progress=False, log=lines.append)
    assert o.computed == 4 and o.task_errors == 0
    assert any("lower bounds of 2 case(s) to compute" in m for m in lines)
    with open(out / "rows.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4
    # the bound of each case is the one lower_bound gives on its scenario and drawn plant
    direct = {ri.case: lower_bound(ri.scenario, ri.plant).rmse_mm for ri in plan(spec)}
    for r in rows:
        lb, rmse = float(r["lower_bound_mm"]), float(r["rmse_mm"])
        assert math.isclose(lb, direct[int(r["case"])], rel_tol=1e-9)
        assert 0.0 < lb <= rmse  # the bound's contract, on real runs
        assert math.isclose(float(r["rmse_over_bound"]), rmse / lb, rel_tol=1e-12)
        assert r["bound_scope_ok"] == "True"
    lim = json.loads((out / "summary.json").read_text(encoding="utf-8"))["limits"]
    assert (lim["cases"], lim["computed"], lim["errors"], lim["below_bound"]) == (2, 2, 0, 0)
    assert lim["per_controller"]["mpc2"]["in_scope"] == 2
    # a rerun computes neither runs nor bounds, and exports the same rows
    o2 = run_study(spec, out, scheduler=cluster.scheduler_address, progress=False, log=lines.append)
    assert o2.computed == 0
    lim2 = json.loads((out / "summary.json").read_text(encoding="utf-8"))["limits"]
    assert lim2["computed"] == 0 and lim2["cases"] == 2


def test_lower_bound_false_skips_it():
    spec = study_from_mapping({**STUDY, "lower_bound": False}, origin="limits_test")
    assert spec.lower_bound is False
    assert study_from_mapping(STUDY, origin="limits_test").lower_bound is True
