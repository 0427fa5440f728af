"""A study folder or a tuning folder reused with changed inputs (issue 24 part 1).

The reproductions of the issue, on real SQLite files and a real two-worker ``LocalCluster`` on
loopback: a study rerun with one factor's bound changed must compute and export the new runs
(before the fix SQLite's ``INSERT OR IGNORE`` dropped them: "0 computed", exit 0, an empty
``rows.csv``); a store of the old schema (unique by case, controller and code version) is
migrated on open with every row kept; a tuning resumed with another training set or a narrower
search space is refused with one line and exit 2 instead of mixing in the old trials.
"""

from __future__ import annotations

import csv
import json
import sqlite3

from hpea_analysis.cli import main
from hpea_analysis.study.engine import run_study
from hpea_analysis.study.spec import study_from_mapping
from hpea_analysis.study.store import STORE_NAME, StudyStore
from hpea_analysis.study.tune import run_tuning
from hpea_analysis.study.tune_spec import TuneError, tune_from_mapping

#: 0.3 s of the paper-like scenario's 11 s: a few plant steps of work per run.
TIME_SCALE = 0.3 / 11.0


def _study(upper: float) -> dict:
    return {"name": "reuse", "seed": 3, "runs": 2, "controllers": ["linear", "mpc2"],
            "scenario": {"base": "paper", "time_scale": TIME_SCALE},
            "factors": {"plant": {"m_L": {"dist": "uniform", "lower": 9.0, "upper": upper}}}}


def _csv_rows(path):
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_changed_factor_bound_computes_and_exports_the_new_runs(tmp_path, cluster):
    out = tmp_path / "A"
    quiet = dict(scheduler=cluster.scheduler_address, progress=False, log=lambda m: None)
    first = run_study(study_from_mapping(_study(11.0), origin="a"), out, **quiet)
    assert (first.planned, first.computed) == (4, 4)
    old_masses = {r["plant.m_L"] for r in _csv_rows(out / "rows.csv")}
    lines = []
    second = run_study(study_from_mapping(_study(12.0), origin="a"), out,
                       scheduler=cluster.scheduler_address, progress=False, log=lines.append)
    # 2 cases x 2 controllers, all new (the drawn m_L differ): computed and stored, not dropped
    assert (second.planned, second.already_stored, second.computed, second.duplicates) == (4, 0, 4, 0)
    assert "4 stored runs of other plans kept, not exported" in lines[0]
    rows = _csv_rows(out / "rows.csv")
    assert len(rows) == 4 and not ({r["plant.m_L"] for r in rows} & old_masses)
    assert len(json.loads((out / "rows.json").read_text(encoding="utf-8"))) == 4
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["cases_planned"] == 2
    with StudyStore(out) as st:
        assert st.count() == 8  # both plans' rows kept
        assert [p["n_runs"] for p in st.plans()] == [4, 4]
    # back to the first plan: nothing to compute, its own 4 rows exported
    third = run_study(study_from_mapping(_study(11.0), origin="a"), out, **quiet)
    assert (third.already_stored, third.computed) == (4, 0)
    assert {r["plant.m_L"] for r in _csv_rows(out / "rows.csv")} == old_masses


def test_old_schema_store_is_migrated_with_every_row(tmp_path):
    folder = tmp_path / "old"
    folder.mkdir()
    con = sqlite3.connect(folder / STORE_NAME)
    con.executescript(
        "CREATE TABLE runs (key TEXT PRIMARY KEY, case_index INTEGER NOT NULL, controller TEXT NOT NULL,"
        " code_version TEXT NOT NULL, factors_json TEXT NOT NULL, row_json TEXT NOT NULL,"
        " timing_json TEXT NOT NULL, UNIQUE (case_index, controller, code_version));"
        "CREATE TABLE meta (name TEXT PRIMARY KEY, value TEXT NOT NULL);")
    con.execute("INSERT INTO runs VALUES ('k1', 0, 'linear', 'v', '{}', '{\"rmse_mm\": 1.0}', '{}')")
    con.commit()
    con.close()
    with StudyStore(folder) as st:
        assert [r["row"] for r in st.rows()] == [{"rmse_mm": 1.0}]
        # the same case, controller and code version under another key (other inputs): kept
        assert st.put({"key": "k2", "case": 0, "controller": "linear", "factors": {},
                       "row": {"rmse_mm": 2.0}, "timing": {}}, "v")
        assert st.count() == 2 and st.duplicates == 0
        assert not st.put({"key": "k2", "case": 0, "controller": "linear", "factors": {},
                           "row": {"rmse_mm": 2.0}, "timing": {}}, "v")
        assert st.duplicates == 1


def _tuning(**changes) -> dict:
    doc = {"name": "tune_reuse", "seed": 5, "budget": 3, "repeats": 1, "parallel": 3,
           "timing": "count", "controllers": ["mpc3"],
           "training": {"scenarios": ["paper"], "time_scale": TIME_SCALE},
           "heldout": {"scenarios": ["member:3"], "time_scale": TIME_SCALE},
           "space": {"mpc3": {"N_p": [5, 20]}}}
    doc.update(changes)
    return doc


def test_changed_tuning_is_refused_not_mixed(tmp_path, cluster, capsys):
    import pytest
    import tomli_w

    out = tmp_path / "T"
    quiet = dict(scheduler=cluster.scheduler_address, progress=False, log=lambda m: None)
    run_tuning(tune_from_mapping(_tuning(), origin="t"), out, **quiet)
    narrowed = _tuning(space={"mpc3": {"N_p": [5, 10]}})
    with pytest.raises(TuneError, match=r"mpc3-r0 in tune.sqlite was tuned with other space"):
        run_tuning(tune_from_mapping(narrowed, origin="t"), out, **quiet)
    other_training = _tuning(training={"scenarios": ["member:5"], "time_scale": TIME_SCALE})
    with pytest.raises(TuneError, match=r"tuned with other training"):
        run_tuning(tune_from_mapping(other_training, origin="t"), out, **quiet)
    # the command line: one line, exit 2
    f = tmp_path / "narrowed.toml"
    f.write_text(tomli_w.dumps(narrowed), encoding="utf-8")
    assert main(["tune", str(f), "--out", str(out), "--scheduler", cluster.scheduler_address]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("hpea: error:") and "tuned with other space" in err[-1]
    # a raised budget is not a change of definition: it resumes
    o = run_tuning(tune_from_mapping(_tuning(budget=4), origin="t"), out, **quiet)
    assert (o.already_told, o.computed_trials) == (3, 1)
