"""``hpea tune`` (issue 16): equal budgets, resumable optuna storage, infeasible trials, exit 2.

The runs are real: optuna's TPE sampler with its SQLite storage, and a real
``distributed.LocalCluster`` on loopback (dashboard on a free port, closed at the end). The
scenarios are the paper-like one at 0.027 of its 11 s (0.3 s) and a family member likewise.
"""

from __future__ import annotations

import math
import sqlite3
from pathlib import Path

import optuna
import pytest

from hpea_analysis.cli import main
from hpea_analysis.control.settings import SETTINGS_CLASSES, LinearPDSettings, MPC3Settings
from hpea_analysis.params import TABLE1
from hpea_analysis.study.run import run_one
from hpea_analysis.study.tune import (TUNE_DB, TUNING_JSON, _Job, best_trial, judge, run_tuning,
                                      storage_for, trial_inputs)
from hpea_analysis.study.tune_spec import TuneError, apply_values, search_space, tune_from_mapping

#: 0.3 s of the paper-like scenario's 11 s (paper_scenario().duration).
TIME_SCALE = 0.3 / 11.0


def _doc(**changes):
    doc = {"name": "tune_test", "seed": 5, "budget": 6, "repeats": 1, "parallel": 4,
           "timing": "p99", "controllers": ["linear", "mpc2"],
           "training": {"scenarios": ["paper"], "time_scale": TIME_SCALE},
           "heldout": {"scenarios": ["member:3"], "time_scale": TIME_SCALE}}
    doc.update(changes)
    return doc


def _states(folder: Path) -> dict:
    with sqlite3.connect(folder / TUNE_DB) as con:
        return dict(con.execute("SELECT state, COUNT(*) FROM trials GROUP BY state").fetchall())


def test_tiny_budget_stores_trials_equal_budgets_and_resumes_only_the_rest(tmp_path, cluster):
    out = tmp_path / "tune"
    spec = tune_from_mapping(_doc(), origin="tune_test")
    o = run_tuning(spec, out, scheduler=cluster.scheduler_address, progress=False, log=lambda m: None)
    # 2 controllers x 1 repeat x budget 6, one training scenario per trial
    assert (o.studies, o.already_told, o.computed_trials, o.closed_loop_runs) == (2, 0, 12, 12)
    assert o.task_errors == 0 and o.lost_retried == 0
    assert _states(out) == {"COMPLETE": 12}
    # trial 0 of each study is Table 1's tuning (LinearPDSettings / MPC2Settings defaults and
    # TABLE1's PI gains, the values printed in the paper's Table 1)
    for c in ("linear", "mpc2"):
        t0 = optuna.load_study(study_name=f"{c}-r0", storage=storage_for(out)).trials[0]
        assert t0.user_attrs["start"] == "table1"
        assert t0.params == {d.name: _table1_value(c, d) for d in spec.spaces[c]}
    s = (out / TUNING_JSON).read_text(encoding="utf-8")
    assert '"equal_budget": true' in s
    # interrupted: a batch asked (2 of a larger budget of 8) and never told, then resumed
    spec8 = tune_from_mapping(_doc(budget=8), origin="tune_test")
    stale = _Job(spec8, storage_for(out), "linear", 0).ask_batch()
    assert len(stale) == 2 and _states(out) == {"COMPLETE": 12, "RUNNING": 2}
    o2 = run_tuning(spec8, out, scheduler=cluster.scheduler_address, progress=False, log=lambda m: None)
    assert (o2.already_told, o2.resumed_running) == (12, 2)
    assert o2.computed_trials == 4  # the 2 interrupted linear trials + 2 new mpc2 ones: the rest
    assert _states(out) == {"COMPLETE": 16}
    for c in ("linear", "mpc2"):  # resumed twice: the Table 1 start is still there once
        trials = optuna.load_study(study_name=f"{c}-r0", storage=storage_for(out)).trials
        assert [t.number for t in trials if t.user_attrs.get("start") == "table1"] == [0]
    o3 = run_tuning(spec8, out, scheduler=cluster.scheduler_address, progress=False, log=lambda m: None)
    assert (o3.computed_trials, o3.evaluation_runs, o3.workers) == (0, 0, 0)  # nothing, no cluster
    # the report section renders the folder; its answer is the summary's
    import json

    from hpea_analysis.report.sections.tuning import tuning_section

    summary = json.loads((out / TUNING_JSON).read_text(encoding="utf-8"))
    assert summary["trials_per_study"] == {"linear": [8], "mpc2": [8]}
    assert summary["answer"] == {"asked": False,
                                 "text": "MPC3 and another controller are not both tuned here."}
    # which code did what: the 16 trials counted above and the evaluations, all this code
    from hpea_analysis.report.folders import tuning_stale
    from hpea_analysis.study.plan import code_version

    assert summary["code_version"] == {"evaluations": code_version(), "trials": {code_version(): 16}}
    assert tuning_stale(summary) == ""
    old = {**summary, "code_version": {"evaluations": "0123456789abcdef", "trials": {"0123456789abcdef": 16}}}
    assert "older code version, 0123456789abcdef," in tuning_stale(old) and "make tune" in tuning_stale(old)
    assert "did not record" in tuning_stale({k: v for k, v in summary.items() if k != "code_version"})
    kept = {**summary, "code_version": {"evaluations": code_version(), "trials": {"0123456789abcdef": 16}}}
    assert tuning_stale(kept).startswith(" (trials of the search ran on code version 0123456789abcdef (16 trials)")
    sec = tuning_section(None, folders=[out])
    assert sec.key == "tuning" and sec.results["tunings"]["tune_test"]["budget"] == 8
    assert "no tuning results" in str(tuning_section(None, folders=[]).blocks[1].text).lower()


def _table1_value(controller, d):
    obj = TABLE1 if d.target == "params" else SETTINGS_CLASSES[controller]()
    v = getattr(obj, d.field)
    return v[d.index] if d.index >= 0 else v


def _linear_result(**row_changes):
    spec = tune_from_mapping(_doc(), origin="tune_test")
    ri = trial_inputs(spec, "linear", LinearPDSettings(), TABLE1, spec.training)[0]
    res = run_one(ri)
    res["row"].update(row_changes)
    return res


def test_infeasible_trial_is_recorded_and_never_best(tmp_path):
    ok = _linear_result()
    bad = _linear_result(bound_violations=1, rmse_mm=0.001)  # best RMSE, but infeasible
    v_ok, v_bad = judge([ok], 1e9, "p99"), judge([bad], 1e9, "p99")  # Ts = 1e9 s: no timing issue
    assert v_ok["feasible"] and not v_bad["feasible"] and v_bad["constraints"]["bounds"] == 1
    crashed = judge([_linear_result(completed=False, error="RuntimeError: x")], 1e9)
    assert not crashed["completed"] and math.isnan(crashed["objective"])
    spec = tune_from_mapping(_doc(controllers=["linear"], parallel=3), origin="tune_test")
    job = _Job(spec, storage_for(tmp_path), "linear", 0)
    trials = job.ask_batch()
    job.verdicts = {trials[0].number: ("complete", v_bad), trials[1].number: ("complete", v_ok),
                    trials[2].number: ("fail", crashed)}
    assert job.tell_batch(lambda m: None) == 3
    stored = optuna.load_study(study_name=job.name, storage=storage_for(tmp_path)).trials
    assert stored[0].constraints["bounds"] == 1.0 and stored[0].user_attrs["feasible"] is False
    assert stored[1].constraints == {"solver": 0.0, "bounds": 0.0, "timing": 0.0}
    assert stored[2].state == optuna.trial.TrialState.FAIL
    assert best_trial(job).number == trials[1].number


def test_timing_rule_compares_the_chosen_figure_with_Ts():
    res = _linear_result()
    res["timing"].update(calc_max_warm_ms=5.0, calc_p99_ms=0.5)  # [ms] against Ts = 1 ms
    assert judge([res], 1e-3, "max")["constraints"]["timing"] == 1
    assert judge([res], 1e-3, "p99")["constraints"]["timing"] == 0


def test_every_declared_space_holds_table1_and_applies():
    for name, cls in SETTINGS_CLASSES.items():
        space = search_space(name, cls)
        s, p = apply_values(cls(), TABLE1, space, {d.name: d.lower for d in space})
        for d in space:
            got = getattr(p if d.target == "params" else s, d.field)
            got = got[d.index] if d.index >= 0 else got
            assert got == d.lower
            t1 = getattr(TABLE1 if d.target == "params" else cls(), d.field)
            t1 = t1[d.index] if d.index >= 0 else t1
            assert d.lower <= t1 <= d.upper, (name, d.name)  # Table 1's value is searchable


def _write(tmp_path, body: str) -> Path:
    p = tmp_path / "t.toml"
    p.write_text(body, encoding="utf-8")
    return p


_BASE = ('name = "t"\nseed = 1\nrepeats = 1\ncontrollers = ["linear"]\n'
         '[training]\nscenarios = ["paper"]\ntime_scale = 0.03\n'
         '[heldout]\nscenarios = ["member:3"]\ntime_scale = 0.03\n')


@pytest.mark.parametrize("top, tables, needle", [
    ("budget = 0\n", "", "budget = 0"),
    ("budget = -5\n", "", "budget = -5"),
    ("", "", "budget: required"),
    ("budget = 3\n", '[space.linear]\nK_Xc = [1.0, 2.0]\n', "K_Xc: not a tunable setting"),
    ("budget = 3\n", '[space.linear]\nK_Pc = [10.0, 2000.0]\n', "outside the declared range"),
    ("budget = 3\n", '[space.linear]\nK_Pc = [3000.0, 2000.0]\n', "lower must be < upper"),
    ("budget = 3\n", '[space.linear]\nK_Pc = [300.0, 2000.0, "cubic"]\n', "scale 'cubic'"),
    ("budget = 3\n", '[space.linear]\nfixed = ["K_Pc", "K_Dc", "K_Pm", "K_Dm", "K_pp", "K_Ip"]\n',
     "nothing to tune"),
    ("budget = 3\n", '[space.mpc3]\nN_p = [5, 10]\n', "not one of the controllers"),
    ("budget = 3\nsampler = 'grid'\n", "", "sampler = 'grid': expected one of ['tpe', 'cmaes']"),
    ("budget = 3\ntiming = 'mean'\n", "", "timing = 'mean'"),
])
def test_bad_tuning_files_exit_2_with_one_line(tmp_path, capsys, top, tables, needle):
    path = _write(tmp_path, top + _BASE + tables)
    assert main(["tune", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hpea: error: ") and err.count("\n") == 1 and needle in err, err
    assert not (tmp_path / "out").exists()  # nothing run, nothing written


def test_heldout_overlapping_training_and_unknown_member_refused():
    with pytest.raises(TuneError, match="also a training scenario"):
        tune_from_mapping(_doc(heldout={"scenarios": ["paper"], "time_scale": TIME_SCALE}))
    with pytest.raises(TuneError, match="members"):
        tune_from_mapping(_doc(heldout={"scenarios": ["member:100000"]}))


def test_bad_declarations_refused():
    class NoLog(MPC3Settings):
        tunable = {"Q": ((0.0, 1e6, "log"),)}

    class Unknown(MPC3Settings):
        tunable = {"Z": (0.0, 1.0, "linear")}

    class WrongLength(MPC3Settings):
        tunable = {"R1": ((1e-3, 1.0, "log"),)}

    with pytest.raises(TuneError, match="log scale needs lower > 0"):
        search_space("x", NoLog)
    with pytest.raises(TuneError, match="'Z' is not a setting"):
        search_space("x", Unknown)
    with pytest.raises(TuneError, match="1 ranges for a field of 2"):
        search_space("x", WrongLength)


def test_shipped_tuning_files_are_valid_with_equal_budgets():
    root = Path(__file__).resolve().parents[1] / "studies"
    from hpea_analysis.study.tune_spec import load_tune

    files = sorted(root.glob("tune_*.toml"))
    assert [p.name for p in files] == ["tune_equal.toml", "tune_equal_ofmpc.toml", "tune_full.toml",
                                       "tune_small.toml"]
    for p in files:
        spec = load_tune(p)
        expected = ("mpc3", "ofmpc") if p.name == "tune_equal_ofmpc.toml" else ("mpc1", "mpc2", "mpc3", "linear")
        assert spec.controllers == expected and spec.repeats == 3
        assert spec.sampler == "tpe"  # the default, written out
    # the Monte Carlo of the tuned controllers: the small study and the full one (issue 16 s. 1)
    small, full = load_tune(root / "tune_small.toml"), load_tune(root / "tune_full.toml")
    assert (small.monte_carlo.study.name, small.monte_carlo.cases) == ("small", 12)
    assert (full.monte_carlo.study.name, full.monte_carlo.cases) == ("monte_carlo", 200)
    # this session's equal-budget runs: issue 16's example budget, the same for both files
    equal, ours = load_tune(root / "tune_equal.toml"), load_tune(root / "tune_equal_ofmpc.toml")
    assert equal.budget == ours.budget == 300 and equal.seed == ours.seed
    assert equal.timing_rule == ours.timing_rule == "p99"
    assert load_tune(root / "tune_full.toml").budget == 300  # issue 16's example budget


def test_timing_rule_count_reports_but_does_not_constrain():
    res = _linear_result()
    res["timing"].update(calc_max_warm_ms=5.0)  # [ms] against Ts = 1 ms
    v = judge([res], 1e-3, "count")
    assert v["constraints"]["timing"] == 1 and v["feasible"]
