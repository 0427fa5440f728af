"""Study parts without Dask: the study file, the plan's seeds, the noise wrapper, one row, the
summary (issue 15)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hpea_analysis.analysis.metrics import summary
from hpea_analysis.cli import main
from hpea_analysis.control.base import Observation
from hpea_analysis.control.registry import build
from hpea_analysis.params import TABLE1
from hpea_analysis.sim.loop import run
from hpea_analysis.study.noise import NoisyController
from hpea_analysis.study.plan import plan
from hpea_analysis.study.run import mechanical_work_J, run_one
from hpea_analysis.study.spec import NoiseSpec, StudyError, load_study, study_from_mapping
from hpea_analysis.study.summary import wilson_interval

ROOT = Path(__file__).resolve().parents[1]
BASE = {"name": "t", "seed": 3, "runs": 3, "controllers": ["linear"],
        "scenario": {"base": "paper", "time_scale": 0.04},
        "factors": {"plant": {"m_L": {"dist": "uniform", "lower": 9.0, "upper": 11.0}}}}


def _with(**changes):
    d = {**BASE, **changes}
    return d


@pytest.mark.parametrize("doc, message", [
    (_with(seed=-1), "seed"),
    (_with(runs=0), "runs"),
    (_with(controllers=["nope"]), "unknown controller"),
    (_with(controllers=[]), "controllers"),
    (_with(bogus=1), "unknown key"),
    (_with(factors={"plant": {"m_X": {"value": 1.0}}}), "m_X"),
    (_with(factors={"plant": {"m_L": {"dist": "gamma"}}}), "dist"),
    (_with(factors={"plant": {"m_L": {"dist": "uniform", "lower": 2.0, "upper": 1.0}}}), "lower"),
    (_with(factors={"plant": {"m_L": {"dist": "loguniform", "lower": 0.0, "upper": 1.0}}}), "lower > 0"),
    (_with(factors={"scenario": {"shear": {"value": 1.0}}}), "shear"),
    (_with(noise={"delay_samples": 1.5}), "delay_samples"),
    (_with(noise={"position_sigma_m": -1.0}), "position_sigma_m"),
    (_with(settings={"linear": {"nope": 1}}), "nope"),
    (_with(scenario={"base": "missing.toml"}), "scenario.base"),
])
def test_bad_field_is_one_line_error_naming_it(doc, message):
    with pytest.raises(StudyError) as e:
        study_from_mapping(doc, origin="s.toml")
    assert message in str(e.value) and "\n" not in str(e.value)


def test_cli_bad_study_exits_2_and_runs_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('seed = 1\ncontrollers = ["linear"]\nruns = "many"\n', encoding="utf-8")
    out = tmp_path / "out"
    assert main(["study", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hpea: error:") and "runs" in err[0]
    assert not out.exists()


def test_drawn_plant_outside_stroke_is_refused_before_running():
    doc = _with(factors={"scenario": {"scale": {"value": 10.0}}})  # 500 mm steps: beyond L_S/2
    with pytest.raises(StudyError, match="stroke"):
        plan(study_from_mapping(doc))


def test_shipped_studies_are_valid():
    for p in sorted((ROOT / "studies").glob("*.toml")):
        if p.name.startswith("paper_matching_set"):
            continue  # the identification's matching sets (issue 17; v1 too), not study files
        if p.name.startswith("tune_"):
            continue  # a tuning file of `hpea tune` (issue 16; tests/test_tune.py checks them)
        if p.name.startswith("falsify"):  # a falsification file of `hpea falsify`
            from hpea_analysis.study.falsify import load_falsify
            assert load_falsify(p).controllers
            continue
        spec = load_study(p)
        assert spec.controllers


def test_case_draws_depend_only_on_seed_and_index():
    a = plan(study_from_mapping(BASE))
    b = plan(study_from_mapping(_with(runs=5)))  # more cases: the first three are unchanged
    assert [r.key for r in a] == [r.key for r in b[:3]]
    assert len({r.plant.m_L for r in a}) == 3
    c = plan(study_from_mapping(_with(seed=4)))
    assert a[0].plant.m_L != c[0].plant.m_L


def _obs(x_p=0.01234567):
    return Observation.from_state(TABLE1, [x_p, 0.0, 2.5e5, 2.5e5], np.zeros(2))


def test_noise_quantizes_delays_and_reseeds_on_reset():
    inner = build("linear", TABLE1)
    q = NoisyController(inner, NoiseSpec(encoder_resolution_m=1e-3, delay_samples=2), (1, 2), TABLE1)
    q.reset()
    seen = [q.measure(_obs(x)).x_p for x in (0.0104, 0.0206, 0.0302, 0.0401)]
    # quantized to 1 mm (10.4 mm -> 10 mm, ...) and delayed by two samples (first one repeated)
    assert seen == pytest.approx([0.010, 0.010, 0.010, 0.021], abs=1e-15)
    n = NoisyController(inner, NoiseSpec(pressure_sigma_Pa=1000.0), (5,), TABLE1)
    n.reset()
    a = [n.measure(_obs()).P_A for _ in range(3)]
    n.reset()
    assert [n.measure(_obs()).P_A for _ in range(3)] == a
    o = n.measure(_obs())
    # F_p recomputed from the noisy pressures by eq. (3): compare with Observation.from_state
    ref = Observation.from_state(TABLE1, [o.x_p, o.v, o.P_A, o.P_B], np.zeros(2)).F_p
    assert o.F_p == pytest.approx(ref, rel=1e-12)


def test_row_agrees_with_a_plain_run():
    spec = study_from_mapping(_with(factors={}, runs=1))
    ri = plan(spec)[0]
    row = run_one(ri)["row"]
    s = summary(run("linear", ri.scenario, ri.plant))  # what `hpea simulate` computes
    for k in ("rmse_mm", "mean_abs_fp_N", "mean_abs_fe_N", "solver_failures", "fallbacks"):
        assert row[k] == s[k], k
    assert row["air_g"] == pytest.approx(s["air_mass_g"], rel=1e-12)
    assert row["completed"] and row["error"] == ""


def test_mechanical_work_by_hand():
    # F = 2 N at v = +1, -1, +1 m/s for dt = 0.5 s: positive work 2 J, net 1 J
    assert mechanical_work_J(np.array([2.0, 2.0, 2.0]), np.array([1.0, -1.0, 1.0]), 0.5) == (2.0, 1.0)


def test_wilson_interval_values():
    # Wilson (1927) score interval, z = 1.96: 0/10 -> [0, 0.2775], 5/10 -> [0.2366, 0.7634]
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))


def test_report_section_renders_a_study_folder_and_says_when_there_is_none(tmp_path):
    from hpea_analysis.report import ReportContext
    from hpea_analysis.report.render import render_markdown
    from hpea_analysis.report.sections.study import study_section
    from hpea_analysis.study.store import StudyStore
    from hpea_analysis.study.summary import write_summary

    none = study_section(ReportContext(), folders=[])
    assert "No study results found" in render_markdown([none])
    spec = study_from_mapping(_with(controllers=["linear", "mpc3"], runs=2, name="sec"))
    folder = tmp_path / "sec"
    with StudyStore(folder) as st:
        for ri in plan(spec):
            st.put(run_one(ri), "test")
        rows = st.rows()
    write_summary(spec, rows, folder / "summary.json")
    sec = study_section(ReportContext(), folders=[folder])
    md = render_markdown([sec])
    assert "Study `sec`" in md and "MPC3 RMSE 55 % below Linear" in md
    assert sec.results["studies"]["sec"]["complete_cases"] == 2


def test_outcome_line_states_a_rate_only_when_runs_were_computed():
    """A rerun that computes nothing printed "nan runs/s on 0 workers" (seen with
    `hpea study --scheduler` on a complete store); now it states no rate, and the worker count
    is in the right number."""
    from types import SimpleNamespace

    from hpea_analysis.study.command import _rate

    assert _rate(SimpleNamespace(computed=0, runs_per_s=float("nan"), workers=0)) == ""
    assert _rate(SimpleNamespace(computed=4, runs_per_s=0.64, workers=1)) == " (0.64 runs/s on 1 worker)"
    assert _rate(SimpleNamespace(computed=4, runs_per_s=1.2, workers=2)) == " (1.20 runs/s on 2 workers)"


def test_t_interval_values():
    # mean 30.1333, s = 0.35119 (ddof 1), t(0.975, 2) = 4.302653 (Student's table):
    # half-width 4.302653 * 0.35119 / sqrt(3) = 0.87240
    from hpea_analysis.study.tune import t_interval
    r = t_interval([30.1, 30.5, 29.8])
    assert r["n"] == 3 and r["mean"] == pytest.approx(30.13333, abs=1e-5)
    assert r["ci95"] == pytest.approx([29.26093, 31.00573], abs=1e-4)
    one = t_interval([30.1, math.nan])
    assert one["n"] == 1 and all(math.isnan(v) for v in one["ci95"])
