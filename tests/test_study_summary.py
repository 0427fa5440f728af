"""The study summary's judgements on hand-made rows whose answers are known (issue 15 section 3):
the sensitivity, the saturation region, the claims and the consolidated "Do the paper's
conclusions hold?" table; and the report section rendered on the shipped ``studies/small``."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from hpea_analysis.study.cases import complete_cases, varying_factors
from hpea_analysis.study.conclusions import cell_text, conclusions, paper_case, tuning_cases
from hpea_analysis.study.judge import judge, wilson_interval
from hpea_analysis.study.region import saturation_region
from hpea_analysis.study.sensitivity import MIN_CASES, sensitivity
from hpea_analysis.study.summary import HEADER_KEYS, summarize_rows

ROOT = Path(__file__).resolve().parents[1]
CTRLS = ["mpc1", "mpc2", "mpc3", "linear"]


def _row(case, ctrl, factors, **figures):
    row = {"completed": True, "error": "", "rmse_mm": 10.0, "valve_saturation_events": 0,
           "fe_saturation_events": 0, "segment_rmse_mm": {}}
    row.update(figures)
    return {"key": f"{case}-{ctrl}", "case": case, "controller": ctrl, "factors": dict(factors),
            "row": row, "timing": {}}


def _linear_rows(n, seed=1):
    """``n`` cases: RMSE = a_c + b_c m_L exactly (m_L alone decides every RMSE), C_v drawn but
    without effect, scenario.scale constant."""
    rng = np.random.default_rng(seed)
    a = {"mpc1": 5.0, "mpc2": 3.0, "mpc3": 2.0, "linear": 8.0}
    b = {"mpc1": 1.0, "mpc2": 0.5, "mpc3": 1.0, "linear": 2.0}  # mpc3 - mpc1 is a constant -3 mm
    rows = []
    for i in range(n):
        f = {"plant.m_L": float(rng.uniform(8, 12)), "plant.C_v": float(rng.uniform(33, 55)),
             "scenario.scale": 1.0}
        rows += [_row(i, c, f, rmse_mm=a[c] + b[c] * f["plant.m_L"]) for c in CTRLS]
    return rows


# ---------------------------------------------------------------------------- sensitivity

def test_a_factor_that_alone_determines_rmse_ranks_first_and_a_constant_one_is_excluded():
    cases = complete_cases(_linear_rows(300), CTRLS)
    s = sensitivity(cases, CTRLS, seed=7)
    assert s["enough"] and s["cases"] == 300 and s["note"] == ""
    assert s["factors"] == ["plant.C_v", "plant.m_L"]
    assert s["constant_factors"] == ["scenario.scale"]
    outs = {o["output"]: o for o in s["outputs"]}
    # four RMSEs and the three margins of MPC3
    assert set(outs) == {"rmse_mm.mpc1", "rmse_mm.mpc2", "rmse_mm.mpc3", "rmse_mm.linear",
                         "margin_mm.mpc3-mpc1", "margin_mm.mpc3-mpc2", "margin_mm.mpc3-linear"}
    for name in ("rmse_mm.mpc1", "rmse_mm.linear", "margin_mm.mpc3-mpc2", "margin_mm.mpc3-linear"):
        idx = outs[name]["indices"]
        # Y = f(m_L) alone: S1(m_L) = Var(E[Y|m_L]) / Var(Y) = 1 by definition, S1(C_v) = 0
        assert [d["factor"] for d in idx] == ["plant.m_L", "plant.C_v"], name
        assert idx[0]["S1"] > 0.9 and idx[0]["S1_excludes_zero"], (name, idx[0])
        assert abs(idx[1]["S1"]) < 0.1, (name, idx[1])
        assert idx[0]["S1_ci95"][0] < idx[0]["S1"] < idx[0]["S1_ci95"][1]
        assert idx[0]["pawn_median"] > idx[1]["pawn_median"]
        assert "scenario.scale" not in {d["factor"] for d in idx}
    # equal slopes: RMSE(mpc3) - RMSE(mpc1) = -3 mm in every case, nothing to attribute
    const = outs["margin_mm.mpc3-mpc1"]
    assert const["indices"] == [] and "constant" in const["note"]


def test_sensitivity_is_deterministic():
    cases = complete_cases(_linear_rows(250, seed=3), CTRLS)
    assert sensitivity(cases, CTRLS, seed=11) == sensitivity(cases, CTRLS, seed=11)


def test_too_few_cases_give_no_number():
    cases = complete_cases(_linear_rows(12), CTRLS)
    s = sensitivity(cases, CTRLS, seed=7)
    assert not s["enough"] and s["outputs"] == []
    assert s["note"] == f"not enough cases: n = 12 < {MIN_CASES} (complete cases needed for a sensitivity)"


# ---------------------------------------------------------------------------- saturation region

def test_saturation_region_by_hand_from_six_rows():
    # three cases x two controllers; events (valve, F_e): case 0 both (3, 2) and (2, 4): in;
    # case 1 mpc3 has one F_e event: out; case 2 both (5, 5), (2, 2): in.
    f = [{"scenario.step_scale": 0.5, "scenario.sine4hz_amp_m": 0.02},
         {"scenario.step_scale": 1.0, "scenario.sine4hz_amp_m": 0.04},
         {"scenario.step_scale": 2.0, "scenario.sine4hz_amp_m": 0.08}]
    rows = [_row(0, "mpc3", f[0], rmse_mm=20.0, valve_saturation_events=3, fe_saturation_events=2),
            _row(0, "linear", f[0], rmse_mm=30.0, valve_saturation_events=2, fe_saturation_events=4),
            _row(1, "mpc3", f[1], rmse_mm=5.0, valve_saturation_events=9, fe_saturation_events=1),
            _row(1, "linear", f[1], rmse_mm=6.0, valve_saturation_events=9, fe_saturation_events=9),
            _row(2, "mpc3", f[2], rmse_mm=40.0, valve_saturation_events=5, fe_saturation_events=5),
            _row(2, "linear", f[2], rmse_mm=35.0, valve_saturation_events=2, fe_saturation_events=2)]
    reg = saturation_region(complete_cases(rows, ["mpc3", "linear"]), ["mpc3", "linear"])
    assert reg["cases"] == 2 and reg["cases_total"] == 3 and reg["case_ids"] == [0, 2]
    assert reg["factor_ranges"] == {"scenario.sine4hz_amp_m": [0.02, 0.08], "scenario.step_scale": [0.5, 2.0]}
    # medians by hand: mpc3 (20 + 40) / 2 = 30, linear (30 + 35) / 2 = 32.5
    assert reg["rmse_median_mm"] == {"mpc3": 30.0, "linear": 32.5}
    assert reg["ranking_by_median"] == ["mpc3", "linear"]
    assert reg["cases_per_controller"] == {"mpc3": 2, "linear": 3}  # linear saturates both in case 1 too
    assert reg["paper_rmse_mm"] == {"mpc3": 23.9, "linear": 53.0}  # Table 2
    # per case: MPC3 first in case 0 (20 < 30), not in case 2 (40 > 35)
    assert reg["judged"]["ranking"]["holds"]["count"] == 1 and reg["judged"]["ranking"]["holds"]["cases"] == 2


def test_incomplete_case_is_left_out_and_constant_factor_found():
    rows = [_row(0, "mpc3", {"plant.m_L": 10.0}), _row(0, "linear", {"plant.m_L": 10.0}),
            _row(1, "mpc3", {"plant.m_L": 10.0}), _row(1, "linear", {"plant.m_L": 10.0}, completed=False)]
    cases = complete_cases(rows, ["mpc3", "linear"])
    assert list(cases) == [0]
    assert varying_factors(cases) == ([], ["plant.m_L"])


# ---------------------------------------------------------------------------- claims, verdicts

def _case(rmse, fe=None, fp=None, air=None, work=None):
    out = {}
    for c, v in rmse.items():
        d = {"rmse_mm": v}
        for key, src in (("mean_abs_fe_N", fe), ("mean_abs_fp_N", fp), ("air_g", air), ("work_pos_fe_J", work)):
            if src is not None:
                d[key] = src[c]
        out[c] = d
    return out


# the paper's Table 2 itself: RMSE 44.7, 29.9, 23.9, 53.0 mm; |F_e| 11.74, 7.78, 11.12, 12.24 N;
# |F_p| 29.73, 28.11, 28.81, 33.58 N. Its own reductions: 46.5, 20.1, 54.9 % (RMSE), 9.2 % (F_e),
# 14.2 % (F_p): every claim holds on it.
PAPER = _case({"mpc1": 44.7, "mpc2": 29.9, "mpc3": 23.9, "linear": 53.0},
              fe={"mpc1": 11.74, "mpc2": 7.78, "mpc3": 11.12, "linear": 12.24},
              fp={"mpc1": 29.73, "mpc2": 28.11, "mpc3": 28.81, "linear": 33.58},
              air={"mpc1": 2.0, "mpc2": 1.5, "mpc3": 1.0, "linear": 2.0},
              work={"mpc1": 5.0, "mpc2": 4.0, "mpc3": 3.0, "linear": 4.0})
# MPC2 best (as on our paper scenario): MPC3 20 % above MPC2, 10 % below MPC1, air above linear
OURS = _case({"mpc1": 10.0, "mpc2": 7.5, "mpc3": 9.0, "linear": 20.0},
             fe={"mpc1": 3.0, "mpc2": 2.0, "mpc3": 2.0, "linear": 4.0},
             fp={"mpc1": 20.0, "mpc2": 20.0, "mpc3": 20.0, "linear": 25.0},
             air={"mpc1": 2.0, "mpc2": 1.5, "mpc3": 2.5, "linear": 2.0},
             work={"mpc1": 5.0, "mpc2": 4.0, "mpc3": 3.0, "linear": 4.0})


def _claim(j, text):
    return next(c for c in j["claims"] if c["claim"].startswith(text))


def test_judge_on_the_papers_table2_and_on_a_case_where_mpc2_wins():
    j = judge([PAPER], CTRLS)
    assert j["ranking"]["holds"]["count"] == 1
    assert all(c["holds"]["count"] == 1 for c in j["claims"])  # every claim holds on Table 2
    assert _claim(j, "MPC3 RMSE 46 %")["ours_pct"]["median"] == pytest.approx(100 * (1 - 23.9 / 44.7))
    j = judge([OURS], CTRLS)
    assert j["ranking"]["holds"]["count"] == 0 and j["ranking"]["rankings"] == {"mpc2 < mpc3 < mpc1 < linear": 1}
    c = _claim(j, "MPC3 RMSE 46 %")  # 10 % below MPC1: the ordering holds, 36 points off
    assert c["ordering"]["count"] == 1 and c["holds"]["count"] == 0
    assert _claim(j, "MPC3 RMSE 20 %")["ordering"]["count"] == 0  # 1 - 9 / 7.5 = -20 %
    assert _claim(j, "reduced energy consumption (air)")["holds"]["count"] == 0  # 2.5 g > 2.0 g
    assert _claim(j, "reduced energy consumption (electric)")["holds"]["count"] == 1  # 3 J < 4 J


def test_consolidated_verdicts_from_hand_made_cases():
    inputs = {"paper": {"cases": [OURS], "source": "hand-made"},
              "family": {"cases": [PAPER, OURS], "source": "hand-made"},
              "tuning": {"cases": [{c: {"rmse_mm": v["rmse_mm"]} for c, v in PAPER.items()}], "source": "t"},
              "region": {"missing": "no case of 2", "verdict": "no case"}}
    t = conclusions(inputs, CTRLS)
    rows = {r["claim"]: r["cells"] for r in t["rows"]}
    rank = rows["ranking MPC3 < MPC2 < MPC1 < Linear by RMSE"]
    assert rank["paper"]["verdict"] == "does not hold" and "mpc2 < mpc3 < mpc1 < linear" in rank["paper"]["figure"]
    # 1 of 2 cases: Wilson 95 % interval [0.0945, 0.9055] (p = 0.5, n = 2, z = 1.96)
    lo, hi = wilson_interval(1, 2)
    assert (lo, hi) == pytest.approx((0.0945, 0.9055), abs=1e-4)
    assert rank["family"]["verdict"] == "holds in 50 % [9 % - 91 %]"
    assert rank["tuning"]["verdict"] == "holds"
    assert rank["region"]["verdict"] == "no case" and rank["uncertainty"]["verdict"] == "not run"
    c46 = rows["MPC3 RMSE 46 % below MPC1"]
    assert c46["paper"]["verdict"] == "does not hold"
    assert "reduction +10 % (paper +46 %); the ordering holds, the size does not" == c46["paper"]["figure"]
    # the tuning has RMSEs only: the force and energy claims are not measured there
    assert rows["MPC3 mean |F_e| 9 % below Linear"]["tuning"]["verdict"] == "not measured"
    air = rows["reduced energy consumption (air): MPC3 consumes less air than Linear"]
    assert air["paper"]["verdict"] == "does not hold" and air["family"]["verdict"] == "holds in 50 % [9 % - 91 %]"
    assert cell_text(air["uncertainty"]) == "not run: not run"
    assert len(t["rows"]) == 2 + 5 + 2  # ranking, MPC3 best, five abstract claims, two energy rows


def test_paper_case_takes_the_cached_runs_without_rerunning():
    summ = {"mpc3": {"rmse_mm": 8.7, "mean_abs_fp_N": 20.0, "mean_abs_fe_N": 3.0, "air_mass_g": 1.25}}
    run = SimpleNamespace(F_e=np.array([2.0, 2.0, 2.0]), v=np.array([1.0, -1.0, 1.0]), dt_plant=0.5)
    case = paper_case(summ, {"mpc3": run})
    # positive work of F_e by hand: 2 N x 1 m/s x 0.5 s twice = 2 J; air = the summary's air_mass_g
    assert case == {"mpc3": {"rmse_mm": 8.7, "mean_abs_fp_N": 20.0, "mean_abs_fe_N": 3.0, "air_g": 1.25,
                             "work_pos_fe_J": 2.0}}


def test_tuning_cases_pair_repeats_and_skip_an_unfinished_one():
    def per(vals):
        return {"repeats": [{"after": None if v is None else {"heldout": {"mean_rmse_mm": v}}} for v in vals]}

    t = {"controllers": ["mpc2", "mpc3"], "repeats": 3,
         "per_controller": {"mpc2": per([10.0, 11.0, 9.0]), "mpc3": per([9.0, None, 9.5])}}
    assert tuning_cases(t) == [{"mpc2": {"rmse_mm": 10.0}, "mpc3": {"rmse_mm": 9.0}},
                               {"mpc2": {"rmse_mm": 9.0}, "mpc3": {"rmse_mm": 9.5}}]


def test_summarize_rows_counts_and_keeps_the_old_keys():
    rows = _linear_rows(4) + [_row(4, "mpc1", {"plant.m_L": 9.0}, completed=False, error="boom")]
    header = {"study": "t", "description": "", "seed": 1, "controllers": CTRLS, "factors": [],
              "noise": {}, "scenario": "paper"}
    s = summarize_rows(header, rows)
    assert set(HEADER_KEYS) <= set(s)
    assert s["complete_cases"] == 4 and s["cases_planned"] == 5 and s["per_controller"]["mpc1"]["errors"] == 1
    # a = (5, 3, 2, 8), b = (1, .5, 1, 2), m_L in [8, 12]: mpc2 < mpc3 < mpc1 < linear in every case
    assert s["paper_ranking"]["holds_fraction"] == 0.0 and s["rank_first_fraction"]["mpc2"] == 1.0
    assert s["mpc3_beats"]["mpc1"]["fraction"] == 1.0 and s["mpc3_beats"]["mpc2"]["fraction"] == 0.0
    assert s["sensitivity"]["note"].startswith("not enough cases: n = 4 <")
    assert len(s["claims"]) == 7 and s["claims"][-1]["within_10_points_fraction"] is None


# ---------------------------------------------------------------------------- report section

def test_section_renders_on_the_shipped_small_study(tmp_path):
    from hpea_analysis.report import ReportContext
    from hpea_analysis.report.render import render_markdown
    from hpea_analysis.report.sections.study import study_section

    small = ROOT / "studies" / "small"
    # a report that builds Table 2: its paper-scenario column is Table 2's records (here the
    # paper's own Table 2, standing in for the runs; no run is made)
    ctx = ReportContext(sections=("table2", "study"))
    ctx.cache["closed_loop_summaries"] = {c: dict(v, air_mass_g=v["air_g"]) for c, v in PAPER.items()}
    ctx.cache["closed_loop_runs"] = {}
    sec = study_section(ctx, folders=[small], tuning_roots=[tmp_path])
    md = render_markdown([sec])
    assert md.index("Do the paper's conclusions hold? (reduction") < md.index("**Study `small`**")
    conc = sec.results["conclusions"]
    assert [c["key"] for c in conc["columns"]] == ["paper", "identified", "family", "region", "uncertainty",
                                                   "tuning"]
    rank = conc["rows"][0]["cells"]
    assert rank["paper"]["verdict"] == "holds"  # Table 2's own figures
    assert rank["uncertainty"]["cases"] == sec.results["studies"]["small"]["complete_cases"] == 12
    assert rank["tuning"]["verdict"] == "not run" and rank["family"]["verdict"] == "not run"
    assert "not enough cases: n = 12 < 200" in md
    assert "Saturation region of `small`" in md
    assert math.isfinite(sec.results["studies"]["small"]["mpc3_beats"]["linear"]["fraction"])


def test_section_without_table2_reads_no_runs(tmp_path):
    """A report without Table 2 has no paper-scenario column, whatever another builder left in
    the context: the study section reads Table 2's records only when Table 2 is built."""
    from hpea_analysis.report import ReportContext
    from hpea_analysis.report.sections.study import study_section

    ctx = ReportContext(sections=("study",))
    ctx.cache["closed_loop_summaries"] = {c: dict(v, air_mass_g=v["air_g"]) for c, v in PAPER.items()}
    sec = study_section(ctx, folders=[ROOT / "studies" / "small"], tuning_roots=[tmp_path])
    paper = next(c for c in sec.results["conclusions"]["columns"] if c["key"] == "paper")
    assert paper["missing"] == "the Table 2 runs are not part of this report"
    assert sec.results["conclusions"]["rows"][0]["cells"]["paper"]["verdict"] == "not run"
    assert "closed_loop_runs" not in ctx.cache


def test_section_with_a_study_large_enough_for_a_sensitivity(tmp_path):
    """A hand-made store of 250 cases named monte_carlo: the uncertainty column uses it and the
    sensitivity figure is drawn (m_L decides every RMSE, as in the first test)."""
    import io
    import json

    from hpea_analysis.report import ReportContext
    from hpea_analysis.report.blocks import Figure
    from hpea_analysis.report.sections.study import study_section
    from hpea_analysis.study.store import StudyStore

    folder = tmp_path / "monte_carlo"
    with StudyStore(folder) as st:
        for r in _linear_rows(250):
            st.put(r, "test")
    header = {"study": "monte_carlo", "description": "hand-made", "seed": 3, "controllers": CTRLS,
              "factors": [], "noise": {}, "scenario": "paper"}
    (folder / "summary.json").write_text(json.dumps(header), encoding="utf-8")
    sec = study_section(ReportContext(), folders=[folder], tuning_roots=[tmp_path / "none"])
    figs = {b.name: b for b in sec.blocks if isinstance(b, Figure)}
    assert "study_monte_carlo_sensitivity" in figs and "study_conclusions_mpc3_beats" in figs
    for f in figs.values():
        f.fig.savefig(io.BytesIO(), format="png")
    s = sec.results["studies"]["monte_carlo"]
    assert s["sensitivity"]["enough"]
    first = {o["output"]: o["indices"][0]["factor"] for o in s["sensitivity"]["outputs"] if o["indices"]}
    assert set(first.values()) == {"plant.m_L"}
    unc = sec.results["conclusions"]["rows"][0]["cells"]["uncertainty"]
    # mpc2 is first in every case; Wilson upper bound of 0 of 250: z^2 / (n + z^2) = 1.5 %
    assert unc["cases"] == 250 and unc["verdict"] == "holds in 0 % [0 % - 2 %]"


def test_section_uses_the_rows_of_one_code_version_and_says_when_they_are_old(tmp_path):
    """A store keeps the rows of every code version it ran with (a rerun after a code change adds
    rows under new keys): the report takes those of the current code when present (250 cases,
    not 500), else the last run's, and then says the study is from an older code version."""
    import json

    from hpea_analysis.report import ReportContext
    from hpea_analysis.report.render import render_markdown
    from hpea_analysis.report.sections.study import study_section
    from hpea_analysis.study.plan import code_version
    from hpea_analysis.study.store import StudyStore

    header = {"study": "monte_carlo", "description": "hand-made", "seed": 3, "controllers": CTRLS,
              "factors": [], "noise": {}, "scenario": "paper"}
    old = tmp_path / "old" / "monte_carlo"
    with StudyStore(old) as st:
        for r in _linear_rows(250, seed=1):
            st.put(dict(r, key="old-" + r["key"]), "0123456789abcdef")
        st.set_meta("code_version", "0123456789abcdef")
    (old / "summary.json").write_text(json.dumps(header), encoding="utf-8")
    sec = study_section(ReportContext(), folders=[old], tuning_roots=[tmp_path / "none"])
    s = sec.results["studies"]["monte_carlo"]
    assert s["complete_cases"] == 250 and s["current_code"] is False
    assert "computed by an older code version, 0123456789abcdef" in render_markdown([sec])

    both = tmp_path / "both" / "monte_carlo"
    both.mkdir(parents=True)
    (both / "summary.json").write_text(json.dumps(header), encoding="utf-8")
    with StudyStore(both) as st:
        for r in _linear_rows(250, seed=1):
            st.put(dict(r, key="old-" + r["key"]), "0123456789abcdef")
        for r in _linear_rows(250, seed=2):
            st.put(dict(r, key="new-" + r["key"]), code_version())
        st.set_meta("code_version", code_version())
    sec = study_section(ReportContext(), folders=[both], tuning_roots=[tmp_path / "none"])
    s = sec.results["studies"]["monte_carlo"]
    assert s["complete_cases"] == 250 and s["current_code"] is True
    assert "older code version" not in render_markdown([sec])


# ---------------------------------------------------------------------------- ours vs MPC3

def _own_rows(factor_bad=1.2, n_good=8, n_bad=2):
    """Hand-made rows of a study of MPC3 and our offset-free MPC: case i has RMSE(MPC3) = 10 + i
    mm; ours is 0.6 x that in the first ``n_good`` cases and ``factor_bad`` x in the next
    ``n_bad``; one more case where our run failed (an error: left out of every comparison)."""
    rows = []
    n = n_good + n_bad
    for i in range(n):
        f = {"plant.m_L": 8.0 + 0.4 * i}
        base = 10.0 + i
        rows += [_row(i, "mpc3", f, rmse_mm=base),
                 _row(i, "ofmpc", f, rmse_mm=(0.6 if i < n_good else factor_bad) * base)]
    rows += [_row(n, "mpc3", {"plant.m_L": 9.0}, rmse_mm=12.0),
             _row(n, "ofmpc", {"plant.m_L": 9.0}, completed=False, error="boom")]
    return rows


def _store(folder, rows, name, ctrls):
    import json

    from hpea_analysis.study.store import StudyStore

    with StudyStore(folder) as st:
        for r in rows:
            st.put(r, "test")
    header = {"study": name, "description": "hand-made", "seed": 3, "controllers": ctrls,
              "factors": [], "noise": {}, "scenario": "paper"}
    (folder / "summary.json").write_text(json.dumps(header), encoding="utf-8")
    return folder


def test_ours_vs_mpc3_on_hand_made_rows():
    """Known answers by hand: 10 complete cases (the failed one left out); ours below MPC3 in 8:
    P = 0.8 with the Wilson 95 % interval (0.8 + 1.96^2/20) / (1 + 1.96^2/10) -/+ 1.96
    sqrt(0.8 * 0.2 / 10 + 1.96^2 / 400) / (1 + 1.96^2/10) = [0.490, 0.943]; per-case ratios
    0.6 (x8) and 1.2 (x2): median 0.6; median RMSE MPC3 (10..19) 14.5 mm, ours (6.0, 6.6, ..., 10.2,
    21.6, 22.8) (8.4 + 9.0) / 2 = 8.7 mm: 1 - 8.7 / 14.5 = 40 % below, the 30 % goal met."""
    from hpea_analysis.report.sections.study import ours_vs_mpc3

    r = ours_vs_mpc3(_own_rows())
    assert r["cases"] == 10 and r["left_out"] == 1
    assert (r["beats"]["count"], r["beats"]["cases"]) == (8, 10) and r["beats"]["fraction"] == 0.8
    assert r["beats"]["ci95"] == pytest.approx([0.490, 0.943], abs=1e-3)
    assert r["ratio"]["median"] == pytest.approx(0.6)
    assert r["rmse_mm"]["mpc3"]["median"] == pytest.approx(14.5)
    assert r["rmse_mm"]["ofmpc"]["median"] == pytest.approx(8.7)
    assert r["median_reduction_pct"] == pytest.approx(40.0) and r["goal_met"] is True
    # ours at 0.8 x MPC3 everywhere: wins every case, but only 20 % below: goal not met
    r = ours_vs_mpc3(_own_rows(factor_bad=0.8, n_good=0, n_bad=10))
    assert r["beats"]["fraction"] == 1.0 and r["ratio"]["median"] == pytest.approx(0.8)
    assert r["median_reduction_pct"] == pytest.approx(20.0) and r["goal_met"] is False
    assert ours_vs_mpc3([])["goal_met"] is None


def test_section_shows_ours_apart_from_the_papers_conclusions(tmp_path):
    """With monte_carlo (the paper's four, 250 cases) and monte_carlo_ofmpc (MPC3 and ours) both
    present: the consolidated table's uncertainty column is monte_carlo's alone (250 cases, no
    ofmpc anywhere in it), the ofmpc study gets its own block with the answers above, and MPC3's
    runs it shares with monte_carlo (equal keys: cases 0-10 of both) are counted."""
    import json

    from hpea_analysis.report import ReportContext
    from hpea_analysis.report.render import render_markdown
    from hpea_analysis.report.sections.study import study_section

    mc = _store(tmp_path / "monte_carlo", _linear_rows(250), "monte_carlo", CTRLS)
    own = _store(tmp_path / "monte_carlo_ofmpc", _own_rows(), "monte_carlo_ofmpc", ["mpc3", "ofmpc"])
    sec = study_section(ReportContext(), folders=[mc, own], tuning_roots=[tmp_path / "none"])
    conc = sec.results["conclusions"]
    assert conc["rows"][0]["cells"]["uncertainty"]["cases"] == 250
    assert "ofmpc" not in json.dumps(conc)
    res = sec.results["ours_vs_mpc3"]["monte_carlo_ofmpc"]
    assert res["cases"] == 10 and res["beats"]["count"] == 8 and res["goal_met"] is True
    assert res["mpc3_runs_shared_with_monte_carlo"] == 11  # keys "0-mpc3" .. "10-mpc3" in both stores
    md = render_markdown([sec])
    assert "**Ours vs MPC3 under uncertainty: study `monte_carlo_ofmpc`**" in md
    assert "P(ours' RMSE < MPC3's) = 80 % (8 of 10 cases; Wilson 95 %: 49 % - 94 %)" in md
    assert "our goal (the Monte Carlo median at least 30 % below MPC3's) is **met**" in md
    # the paper's per-study claims are not drawn for it
    assert "**Study `monte_carlo_ofmpc`**" not in md and "**Study `monte_carlo`**" in md


def test_a_tuning_of_ours_is_not_the_papers_equal_tuning_column(tmp_path):
    """A tuning folder whose controllers include ofmpc (e.g. tune_equal_ofmpc: ours against MPC3)
    is not read into the paper's "after equal tuning" column: with only that one present, the
    column says no tuning was found, as with none (hand-made tuning.json; tune.sqlite only has to
    exist for the folder to count)."""
    import json

    from hpea_analysis.report import ReportContext
    from hpea_analysis.report.sections.study import study_section

    t = tmp_path / "tunings" / "tune_equal_ofmpc"
    t.mkdir(parents=True)
    (t / "tune.sqlite").write_bytes(b"")
    per = {c: {"repeats": [{"after": {"heldout": {"mean_rmse_mm": v}}}]} for c, v in (("mpc3", 9.0), ("ofmpc", 6.0))}
    (t / "tuning.json").write_text(json.dumps({"name": "tune_equal_ofmpc", "controllers": ["mpc3", "ofmpc"],
                                               "repeats": 1, "per_controller": per}), encoding="utf-8")
    sec = study_section(ReportContext(), folders=[], tuning_roots=[tmp_path / "tunings"])
    cell = sec.results["conclusions"]["rows"][0]["cells"]["tuning"]
    assert cell["verdict"] == "not run" and "no tuning found" in json.dumps(cell)
