"""The achievable reference in a study (``achievable = true``): computed once per case on the
study's cluster, kept in the store, joined to every row, summarised per controller beside the
lower bound.

Real runs on a real two-worker ``LocalCluster``: the linear controller and MPC2 on the
paper-like scenario at 0.06 of its durations (0.66 s, two receding windows, so IPOPT finishes
in seconds) over two drawn plants.
"""

from __future__ import annotations

import csv
import json
import math

import pytest

from hpea_analysis.study.bounds import ACHIEVABLE, ACHIEVABLE_FIELDS, achievable_key
from hpea_analysis.study.claims import distance_to_limit
from hpea_analysis.study.engine import run_study
from hpea_analysis.study.plan import plan
from hpea_analysis.study.spec import StudyError, study_from_mapping
from hpea_analysis.study.store import StudyStore

STUDY = {"name": "achievable_test", "seed": 7, "runs": 2, "controllers": ["linear", "mpc2"],
         "scenario": {"base": "paper", "time_scale": 0.06},
         "factors": {"plant": {"m_L": {"dist": "uniform", "lower": 8.0, "upper": 12.0}}}}


def _rows(folder):
    with open(folder / "rows.csv", newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_every_row_carries_its_cases_achievable_reference(tmp_path, cluster):
    spec = study_from_mapping({**STUDY, "achievable": True}, origin="achievable_test")
    out = tmp_path / "A"
    lines = []
    o = run_study(spec, out, scheduler=cluster.scheduler_address, progress=False, log=lines.append)
    assert o.computed == 4 and o.task_errors == 0
    assert any("achievable references of 2 case(s) to compute" in m for m in lines)
    # one line per finished case
    assert sum("achievable 1 of 2: case" in m or "achievable 2 of 2: case" in m for m in lines) == 2
    rows = _rows(out)
    assert len(rows) == 4
    # the reference joined to each row is the one stored for its case (the store's own table)
    with StudyStore(out) as st:
        have = ACHIEVABLE.stored(st.con)
    of_case = {ri.case: have[achievable_key(ri)] for ri in plan(spec)}
    assert len({achievable_key(ri) for ri in plan(spec)}) == 2
    for r in rows:
        rec = of_case[int(r["case"])]
        assert "error" not in rec
        ach, lb, rmse = float(r["achievable_mm"]), float(r["lower_bound_mm"]), float(r["rmse_mm"])
        assert ach == pytest.approx(rec["rmse_mm"], rel=1e-12)
        # the bracket [lower bound, achievable]: the achievable is a replayed tracking of the plant
        assert 0.0 < lb <= ach
        # the achievable is never worse than its best seed (achievable.py's guarantee by
        # construction), and a seed is the replay of that controller's run on the drawn plant
        assert ach <= min(rec["seed_rmse_mm"].values()) + 1e-9
        assert math.isclose(float(r["rmse_over_achievable"]), rmse / ach, rel_tol=1e-12)
    summ = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    a = summ["achievable"]
    assert (a["cases"], a["computed"], a["errors"], a["lost"], a["missing"]) == (2, 2, 0, 0, 0)
    assert a["achievable_below_bound"] == 0 and len(a["per_case"]) == 2
    for c in a["per_case"]:
        assert c["achievable_over_bound"] >= 1.0
    for ctrl in ("linear", "mpc2"):
        per = a["per_controller"][ctrl]
        assert per["with_achievable"] == 2
        mine = [float(r["rmse_over_achievable"]) for r in rows if r["controller"] == ctrl]
        assert per["median_rmse_over_achievable"] == pytest.approx(sum(mine) / 2, rel=1e-12)  # median of 2
        d = summ["distance_to_limit"][ctrl]
        assert d["median_rmse_over_achievable"] == per["median_rmse_over_achievable"]
        assert d["median_rmse_over_bound"] == summ["limits"]["per_controller"][ctrl]["median_rmse_over_bound"]
        # the bound is below the achievable, so every run is at least as far from the bound
        assert d["median_rmse_over_bound"] >= d["median_rmse_over_achievable"]
    # a rerun computes neither runs nor references, and joins the same figures
    lines.clear()
    o2 = run_study(spec, out, scheduler=cluster.scheduler_address, progress=False, log=lines.append)
    assert o2.computed == 0
    assert not any("achievable references" in m for m in lines)
    a2 = json.loads((out / "summary.json").read_text(encoding="utf-8"))["achievable"]
    assert (a2["computed"], a2["cases"]) == (0, 2)
    assert [r["achievable_mm"] for r in _rows(out)] == [r["achievable_mm"] for r in rows]


def test_achievable_off_by_default_adds_no_field(tmp_path, cluster):
    spec = study_from_mapping({**STUDY, "controllers": ["linear"]}, origin="achievable_test")
    assert spec.achievable is False
    out = tmp_path / "B"
    run_study(spec, out, scheduler=cluster.scheduler_address, progress=False, log=lambda m: None)
    rows = _rows(out)
    assert rows and not any(f in rows[0] for f in ACHIEVABLE_FIELDS)
    summ = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert "achievable" not in summ
    # NaN is written as null (strict JSON): no achievable reference, no distance to it
    assert summ["distance_to_limit"]["linear"]["median_rmse_over_achievable"] is None
    with StudyStore(out) as st:
        assert st.con.execute("SELECT name FROM sqlite_master WHERE name = 'achievable'").fetchone() is None


@pytest.mark.parametrize("bad", ["yes", 1, 0.0, ["true"]])
def test_a_bad_achievable_value_is_refused(bad):
    with pytest.raises(StudyError, match=r"achievable = .*expected true or false"):
        study_from_mapping({**STUDY, "achievable": bad}, origin="achievable_test")


def test_distance_to_limit_reads_both_blocks():
    # hand-made summary blocks: the function copies the per-controller figures, NaN where absent
    summ = {"limits": {"per_controller": {"mpc3": {"runs": 3, "in_scope": 3, "median_rmse_over_bound": 1.4,
                                                   "min_rmse_over_bound": 1.3}}},
            "achievable": {"per_controller": {"mpc3": {"runs": 3, "with_achievable": 2,
                                                       "median_rmse_over_achievable": 1.1,
                                                       "min_rmse_over_achievable": 1.05}}}}
    d = distance_to_limit(summ)["mpc3"]
    assert (d["runs"], d["in_scope"], d["with_achievable"]) == (3, 3, 2)
    assert (d["median_rmse_over_bound"], d["median_rmse_over_achievable"]) == (1.4, 1.1)
    only = distance_to_limit({"limits": summ["limits"]})["mpc3"]
    assert only["with_achievable"] == 0 and math.isnan(only["median_rmse_over_achievable"])
    assert distance_to_limit(None) == {}


def test_the_report_keeps_the_engine_joins_of_a_shipped_study():
    # load_summary remakes a study's summary from its rows; the bound and achievable blocks come
    # from the engine's joins and must survive it (the shipped studies/matching_achievable)
    import json
    from pathlib import Path

    from hpea_analysis.report.folders import load_summary
    folder = Path(__file__).resolve().parents[1] / "studies" / "matching_achievable"
    shipped = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    s, rows = load_summary(folder)
    for k in ("limits", "achievable", "distance_to_limit"):
        assert s[k] == shipped[k]
    assert s["achievable"]["achievable_below_bound"] == 0 and len(rows) == 24  # 6 members x 4
