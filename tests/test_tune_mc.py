"""``hpea tune`` end to end with CMA-ES, the Table 1 start and the Monte Carlo of the tuned
controllers, on a real ``LocalCluster`` (tests/conftest.py's ``cluster``) and real closed loops:
MPC3 and the linear controller, scenarios of 0.3 s (the paper-like one at 0.027 of its 11 s), a
Monte Carlo study of 2 cases at 0.03 of the paper-like scenario; and the one-line errors of bad
``sampler`` and ``[monte_carlo]`` fields.
"""

from __future__ import annotations

import json
from pathlib import Path

import optuna
import pytest

from hpea_analysis.cli import main
from hpea_analysis.study.judge import wilson_interval
from hpea_analysis.study.plan import plan
from hpea_analysis.study.run import run_one
from hpea_analysis.study.store import StudyStore
from hpea_analysis.study.tune import TUNING_JSON, _Job, _variants, run_tuning, storage_for
from hpea_analysis.study.tune_mc import MC_FOLDER, variant_studies
from hpea_analysis.study.tune_spec import TuneError, tune_from_mapping

TIME_SCALE = 0.3 / 11.0

MC_STUDY = """name = "mc_tiny"
seed = 7
runs = 50
controllers = ["mpc1"]
[scenario]
base = "paper"
time_scale = 0.03
[factors.plant.m_L]
dist = "uniform"
lower = 9.0
upper = 11.0
[factors.plant.F_kf]
dist = "uniform"
lower = 10.0
upper = 16.0
[noise]
position_sigma_m = 1e-5
delay_samples = 1
"""


def _doc(folder: Path, **changes):
    (folder / "mc_tiny.toml").write_text(MC_STUDY, encoding="utf-8")
    doc = {"name": "tune_mc", "seed": 3, "budget": 5, "repeats": 2, "parallel": 3,
           "timing": "count", "sampler": "cmaes", "controllers": ["mpc3", "linear"],
           "training": {"scenarios": ["paper"], "time_scale": TIME_SCALE},
           "heldout": {"scenarios": ["member:3"], "time_scale": TIME_SCALE},
           "monte_carlo": {"study": "mc_tiny.toml", "cases": 2}}
    doc.update(changes)
    return doc


def test_cmaes_tuning_starts_at_table1_never_ends_worse_and_runs_the_monte_carlo(tmp_path, cluster):
    spec = tune_from_mapping(_doc(tmp_path), origin="tune_mc", folder=tmp_path)
    assert spec.monte_carlo.study.runs == 2  # cases replaces the study's runs (50)
    out = tmp_path / "tune"
    o = run_tuning(spec, out, scheduler=cluster.scheduler_address, progress=False, log=lambda m: None)
    # 2 controllers x 2 repeats x budget 5; Monte Carlo: 3 variants x 2 controllers x 2 cases
    assert (o.computed_trials, o.closed_loop_runs, o.monte_carlo_runs) == (20, 20, 12)
    assert o.task_errors == 0
    s = json.loads((out / TUNING_JSON).read_text(encoding="utf-8"))
    assert s["sampler_kind"] == "cmaes" and "CmaEsSampler" in s["sampler"]
    for c in spec.controllers:
        before = s["per_controller"][c]["before"]["training"]["mean_rmse_mm"]
        for r in s["per_controller"][c]["repeats"]:
            study = optuna.load_study(study_name=r["study"], storage=storage_for(out))
            t0 = study.trials[0]
            # trial 0 is Table 1's tuning, and its objective is the Table 1 training RMSE the
            # evaluation recomputes (same inputs, deterministic closed loop)
            assert t0.params == _Job(spec, storage_for(out), c, r["repeat"]).start_values
            assert r["table1_trial"] == 0 and r["table1_objective_mm"] == pytest.approx(before, rel=1e-12)
            assert r["sampled_by"] == {"table1": 1, "cmaes": 2, "independent": 2}  # batch 0: 1 + 2
            # the tuned result is never worse than Table 1 on the training set
            assert r["best_objective_mm"] <= r["table1_objective_mm"]
            assert r["after"]["training"]["mean_rmse_mm"] <= before * (1 + 1e-12)
            assert r["never_worse_than_table1"] is True
    mc = s["monte_carlo"]
    assert set(mc["variants"]) == {"table1", "r0", "r1"}
    assert (mc["runs_planned"], mc["runs_missing"]) == (12, 0)
    for v in mc["variants"]:
        with StudyStore(out / MC_FOLDER / v) as st:
            rows = st.rows()
        assert sorted((r["case"], r["controller"]) for r in rows) == [
            (0, "linear"), (0, "mpc3"), (1, "linear"), (1, "mpc3")]
        for c in spec.controllers:
            d = mc["rmse_mm"][c][v]
            assert d["n"] == 2 and d["p5"] <= d["median"] <= d["p95"]
        b = mc["variants"][v]["mpc3_beats"]["linear"]
        assert b["cases"] == 2 and b["ci95"] == pytest.approx(list(wilson_interval(b["count"], 2)))
    pooled = mc["mpc3_beats_tuned"]["linear"]  # repeats pooled: 2 repeats x 2 cases
    k = mc["variants"]["r0"]["mpc3_beats"]["linear"]["count"] + mc["variants"]["r1"]["mpc3_beats"]["linear"]["count"]
    assert (pooled["cases"], pooled["count"]) == (4, k)
    assert pooled["ci95"] == pytest.approx(list(wilson_interval(k, 4)))
    # a stored Monte Carlo row is the closed loop of its inputs: rerun case 0 of Table 1's linear
    jobs = [_Job(spec, storage_for(out), c, r) for r in range(2) for c in spec.controllers]
    sub = next(x for x in variant_studies(spec, _variants(spec, jobs))["table1"]
               if x.controllers == ("linear",))
    ri = plan(sub)[0]
    with StudyStore(out / MC_FOLDER / "table1") as st:
        stored = st.rows([ri.key])[0]["row"]["rmse_mm"]
    assert run_one(ri)["row"]["rmse_mm"] == stored
    # resumed: nothing computed, no second Table 1 trial, no cluster started
    o2 = run_tuning(spec, out, scheduler=cluster.scheduler_address, progress=False, log=lambda m: None)
    assert (o2.computed_trials, o2.evaluation_runs, o2.monte_carlo_runs, o2.workers) == (0, 0, 0, 0)
    for j in jobs:
        assert sum(1 for t in j.study.get_trials() if t.user_attrs.get("start") == "table1") == 1
    # the report section shows the Monte Carlo table and figure
    from hpea_analysis.report.sections.tuning import tuning_section

    sec = tuning_section(None, folders=[out])
    names = [getattr(b, "name", "") for b in sec.blocks]
    assert "tuning_tune_mc_monte_carlo" in names
    table = next(b for b in sec.blocks if getattr(b, "caption", "").startswith("Monte Carlo position RMSE"))
    assert table.columns == ["controller", "Table 1", "tuned, repeat 0", "tuned, repeat 1"]
    assert [r[0] for r in table.rows] == ["mpc3", "linear"]


def _write(tmp_path, body: str) -> Path:
    (tmp_path / "mc_tiny.toml").write_text(MC_STUDY, encoding="utf-8")
    p = tmp_path / "t.toml"
    p.write_text(body, encoding="utf-8")
    return p


_BASE = ('name = "t"\nseed = 1\nrepeats = 1\nbudget = 3\ncontrollers = ["linear"]\n'
         '[training]\nscenarios = ["paper"]\ntime_scale = 0.03\n'
         '[heldout]\nscenarios = ["member:3"]\ntime_scale = 0.03\n')


@pytest.mark.parametrize("top, tables, needle", [
    ("sampler = 'cma'\n", "", "sampler = 'cma': expected one of ['tpe', 'cmaes']"),
    ("sampler = 3\n", "", "sampler = 3: expected one of"),
    ("", '[monte_carlo]\nstudy = "mc_tiny.toml"\n', "monte_carlo.cases = None"),
    ("", '[monte_carlo]\nstudy = "mc_tiny.toml"\ncases = 0\n', "monte_carlo.cases = 0"),
    ("", '[monte_carlo]\nstudy = "mc_tiny.toml"\ncases = "10"\n', "monte_carlo.cases = '10'"),
    ("", '[monte_carlo]\ncases = 2\n', "monte_carlo.study = None"),
    ("", '[monte_carlo]\nstudy = "nowhere.toml"\ncases = 2\n', "monte_carlo.study = 'nowhere.toml': no such file"),
    ("", '[monte_carlo]\nstudy = "mc_tiny.toml"\ncases = 2\nruns = 3\n', "monte_carlo.runs: unknown key"),
    ("monte_carlo = 3\n", "", "monte_carlo = 3: expected a table"),
])
def test_bad_sampler_and_monte_carlo_fields_exit_2_with_one_line(tmp_path, capsys, top, tables, needle):
    path = _write(tmp_path, top + _BASE + tables)
    assert main(["tune", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hpea: error: ") and err.count("\n") == 1 and needle in err, err
    assert not (tmp_path / "out").exists()


def test_bad_monte_carlo_study_is_named(tmp_path):
    bad = MC_STUDY.replace('dist = "uniform"\nlower = 9.0', 'dist = "uniformish"\nlower = 9.0')
    (tmp_path / "bad.toml").write_text(bad, encoding="utf-8")
    with pytest.raises(TuneError, match=r"monte_carlo\.study: .*factors\.plant\.m_L\.dist = 'uniformish'"):
        tune_from_mapping(_doc(tmp_path, monte_carlo={"study": "bad.toml", "cases": 2}),
                          origin="t", folder=tmp_path)
    (tmp_path / "heavy.toml").write_text("m_L = 12.0\n", encoding="utf-8")
    (tmp_path / "other.toml").write_text('params = "heavy.toml"\n' + MC_STUDY, encoding="utf-8")
    with pytest.raises(TuneError, match="nominal plant differs from the tuning's in m_L"):
        tune_from_mapping(_doc(tmp_path, monte_carlo={"study": "other.toml", "cases": 2}),
                          origin="t", folder=tmp_path)
