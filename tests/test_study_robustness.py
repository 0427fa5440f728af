"""The requirements' robustness on every run of a study (``requirements = ...``): each run
replayed and monitored on the study's cluster, kept in the store beside the rows, joined to
every exported row as ``rob_<name>``, summarised per controller and requirement.

Real runs on a real two-worker ``LocalCluster``: the linear controller and MPC2 on the
paper-like scenario at 0.1 of its durations (1.1 s) over two drawn plants, with sensor noise
(so the replay must reproduce the noise too).
"""

from __future__ import annotations

import csv
import json
import math
import sqlite3

import pytest

from hpea_analysis.analysis.requirements import default_requirements, robustness
from hpea_analysis.control.registry import build
from hpea_analysis.model.plant import Plant
from hpea_analysis.sim.loop import SimOptions, simulate
from hpea_analysis.study.engine import run_study
from hpea_analysis.study.noise import with_noise
from hpea_analysis.study.plan import plan
from hpea_analysis.study.spec import StudyError, study_from_mapping

STUDY = {"name": "robustness_test", "seed": 11, "runs": 2, "controllers": ["linear", "mpc2"],
         "scenario": {"base": "paper", "time_scale": 0.1},
         "factors": {"plant": {"m_L": {"dist": "uniform", "lower": 8.0, "upper": 12.0}}},
         "noise": {"position_sigma_m": 1e-5, "pressure_sigma_Pa": 500.0},
         "lower_bound": False}

TIGHT = """name = "tight"
[[requirement]]
name = "tiny_error"
kind = "performance"
source = "ours (tight on purpose: no loop tracks the paper-like steps within 0.1 mm)"
unit = "m"
formula = "always(abs(e) <= 0.0001)"
"""


def _rows(folder):
    with open(folder / "rows.csv", newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _direct(ri, reqs):
    """The robustness of ``ri``'s run computed here, outside the engine: the run rebuilt from its
    input as study/run.py builds it, monitored by analysis.requirements."""
    ctrl = with_noise(build(ri.controller, ri.nominal, ri.settings), ri.noise, ri.noise_seed, ri.nominal)
    return robustness(simulate(Plant(ri.plant), ctrl, ri.scenario, SimOptions()), reqs)


def test_every_row_carries_the_robustness_of_its_own_run(tmp_path, cluster):
    spec = study_from_mapping({**STUDY, "requirements": True}, origin="robustness_test")
    reqs = default_requirements()
    out = tmp_path / "R"
    lines = []
    o = run_study(spec, out, scheduler=cluster.scheduler_address, progress=False, log=lines.append)
    assert o.computed == 4 and o.task_errors == 0
    assert any(f"robustness of {len(reqs.names)} requirement(s) on 4 run(s) to compute" in m
               for m in lines)
    rows = _rows(out)
    assert len(rows) == 4
    by_key = {ri.key: ri for ri in plan(spec)}
    for r in rows:
        # the expected values: the same run computed directly, bit for bit (the run is a pure
        # function of its input; a CSV float is its repr, exact)
        want = _direct(by_key[r["key"]], reqs)
        for name in reqs.names:
            got = float(r[f"rob_{name}"])
            assert got == want[name] or (math.isinf(got) and math.isinf(want[name])), (r["key"], name)
    summ = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    q = summ["requirements"]
    assert (q["runs"], q["missing"], q["errors"], q["replay_differs"]) == (4, 0, 0, 0)
    assert [x["name"] for x in q["requirements"]] == list(reqs.names)
    for ctrl in ("linear", "mpc2"):
        mine = [float(r["rob_fe_bound"]) for r in rows if r["controller"] == ctrl]
        e = q["per_controller"][ctrl]["fe_bound"]
        # the F_e bound holds by construction: never violated, its robustness >= 0
        assert e["runs"] == 2 and e["violated"] == 0 and e["min"] == min(mine) >= 0.0
    # a rerun replays nothing and joins the same figures
    before = (out / "rows.csv").read_text(encoding="utf-8")
    lines.clear()
    o2 = run_study(spec, out, scheduler=cluster.scheduler_address, progress=False, log=lines.append)
    assert o2.computed == 0 and not any("robustness of" in m for m in lines)
    assert (out / "rows.csv").read_text(encoding="utf-8") == before


def test_a_tight_requirement_is_violated_and_a_changed_row_is_counted(tmp_path, cluster):
    (tmp_path / "tight.toml").write_text(TIGHT, encoding="utf-8")
    spec = study_from_mapping({**STUDY, "requirements": "tight.toml"}, origin="robustness_test",
                              folder=tmp_path)
    out = tmp_path / "T"
    run_study(spec, out, scheduler=cluster.scheduler_address, progress=False, log=lambda m: None)
    rows = _rows(out)
    assert {k for k in rows[0] if k.startswith("rob_")} == {"rob_tiny_error"}
    # each run's largest |e| exceeds 0.1 mm: the robustness is 0.1 mm minus that, negative
    for r in rows:
        assert float(r["rob_tiny_error"]) == pytest.approx(1e-4 - float(r["max_abs_error_mm"]) / 1e3,
                                                           abs=1e-12)
        assert float(r["rob_tiny_error"]) < 0
    q = json.loads((out / "summary.json").read_text(encoding="utf-8"))["requirements"]
    assert all(q["per_controller"][c]["tiny_error"]["violated"] == 2 for c in ("linear", "mpc2"))
    # a stored row whose figures no longer match its run's replay is counted, never hidden
    con = sqlite3.connect(out / "study.sqlite")
    key, row_json = con.execute("SELECT key, row_json FROM runs LIMIT 1").fetchone()
    row = json.loads(row_json)
    row["rmse_mm"] += 1.0
    con.execute("UPDATE runs SET row_json = ? WHERE key = ?", (json.dumps(row), key))
    con.commit()
    con.close()
    run_study(spec, out, scheduler=cluster.scheduler_address, progress=False, log=lambda m: None)
    q = json.loads((out / "summary.json").read_text(encoding="utf-8"))["requirements"]
    assert q["replay_differs"] == 1


@pytest.mark.parametrize("value, needle", [(3, "requirements = 3: expected true"),
                                           ("nope.toml", "requirements:"),
                                           ("", "requirements = '': expected true")])
def test_bad_requirements_key_is_one_line(value, needle, tmp_path):
    with pytest.raises(StudyError) as ei:
        study_from_mapping({**STUDY, "requirements": value}, origin="s.toml", folder=tmp_path)
    assert needle in str(ei.value) and "\n" not in str(ei.value)
