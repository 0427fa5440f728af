"""The trajectory families and the inverse problem of issue 17 (hpea_analysis.sim.family,
hpea_analysis.analysis.identify), and the shipped identified trajectories (the current one and
v1). The wide family and admissibility: tests/test_identify_admissible.py."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from hpea_analysis.analysis import identify as I
from hpea_analysis.analysis import identified_files as IF
from hpea_analysis.cli import main
from hpea_analysis.sim.family import (V1_PARAMETERS, FamilyError, TrajectoryFamily, family_scenario,
                                      member_theta, v1_family)
from hpea_analysis.sim.scenarios import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SHIPPED_SCENARIO = ROOT / IF.SCENARIO_FILE
SHIPPED_SET = ROOT / IF.MATCHING_SET_FILE
#: The first identification (v1 family; physically inadmissible, kept for the record).
V1_SCENARIO = ROOT / "scenarios" / "paper_identified_v1.toml"
V1_SET = ROOT / "studies" / "paper_matching_set_v1.toml"

#: A deterministic rerun of the same scenario: only the last digits may differ (none expected).
RTOL_RERUN = 1e-9
#: The known-answer search must land within this fraction of each free interval of the truth.
PARAM_REL_TOL = 0.10

# A short member (about 4.5 s) with two free parameters: the 4 Hz sine's amplitude and length.
_FIXED = {"step1_m": 0.08, "step2_m": -0.06, "step_hold_s": 0.5, "sine1_amp_m": 0.05,
          "sine1_s": 1.0, "rest_s": 0.25}
_FREE = {"sine4_amp_m": (0.03, 0.10), "sine4_s": (0.5, 1.5)}
_TRUTH = {**_FIXED, "sine4_amp_m": 0.07, "sine4_s": 1.0}


def _reduced_family() -> TrajectoryFamily:
    return TrajectoryFamily.from_bounds({**{k: (v, v) for k, v in _FIXED.items()}, **_FREE}, kind="v1")


def test_family_scenario_shape_and_stroke():
    fam = v1_family()
    assert fam.free_names == tuple(V1_PARAMETERS)
    for corner in ([0.0] * len(fam.free_names), [1.0] * len(fam.free_names)):
        sc = family_scenario(fam.theta_from_unit(corner))
        ref = sc.reference(5e-4)
        assert ref.max_abs_position() <= fam.half_stroke_m
        assert [s.kind for s in sc.segments] == ["hold", "step", "step", "step", "sine", "step",
                                                 "sine", "step"]
        assert [s.frequency for s in sc.segments if s.kind == "sine"] == [1.0, 4.0]


@pytest.mark.parametrize("bounds, words", [
    ({"step1_m": (0.1, 0.05)}, "lower 0.1 m > upper 0.05 m"),
    ({"sine4_amp_m": (0.0, 0.2)}, "leaves the stroke"),
    ({"rest_s": (float("nan"), 1.0)}, "finite"),
    ({"foo": (0.0, 1.0)}, "unknown family parameter 'foo'"),
    ({"sine1_amp_m": (-0.01, 0.05)}, ">= 0"),
])
def test_bad_family_bounds_raise(bounds, words):
    with pytest.raises(FamilyError, match=None) as exc:
        TrajectoryFamily.from_bounds(bounds)
    assert words in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.parametrize("bound", ["step1_m=0.1:0.05", "step2_m=-0.5:0.1", "rest_s=nan:1",
                                   "nonsense_s=0:1", "sine4_s=1"])
def test_bad_family_bounds_cli_exit_2_and_write_nothing(bound, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["identify", "--out", str(out), "--budget", "16", "--bound", bound])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("hpea: error: ") and err.count("\n") == 1
    assert not out.exists()


def test_inverse_problem_recovers_a_known_trajectory():
    """Known answer: the figures of _TRUTH, solved from the family's Sobol start."""
    fam = _reduced_family()
    assert fam.free_names == ("sine4_amp_m", "sine4_s")
    target = {k: I.linear_figures(_TRUTH)[k] for k in I.FIGURE_KEYS}
    res = I.identify(fam, target=target, seed=3, budget=24, workers=1, n_starts=1,
                     profile_points=0, progress=False)
    assert res.n_evaluations <= 24 + 2 * (len(fam.free_names) + 1)
    assert res.best.misfit(target, I.TOL_REL) <= 1.0
    for k in I.FIGURE_KEYS:
        assert abs(res.best.figures[k] / target[k] - 1.0) <= I.TOL_REL
    for name, (lo, hi) in _FREE.items():
        assert abs(res.best.theta_dict[name] - _TRUTH[name]) <= PARAM_REL_TOL * (hi - lo), name
    assert res.members and all(I.is_match(m.figures, target) for m in res.members)


@pytest.mark.parametrize("scenario_path, set_path", [(SHIPPED_SCENARIO, SHIPPED_SET), (V1_SCENARIO, V1_SET)],
                         ids=["current", "v1"])
def test_shipped_identified_trajectory_reproduces_its_figures(scenario_path, set_path):
    if not set_path.exists():
        pytest.skip(f"no shipped matching set {set_path.name}")
    sc = load_scenario(scenario_path)
    data = tomllib.loads(set_path.read_text(encoding="utf-8"))
    best = data["best"]
    theta = member_theta(best)
    assert sc.segments == family_scenario(theta).segments
    fresh = I._run_linear(I.TABLE1, sc)
    for k in I.FIGURE_KEYS:
        np.testing.assert_allclose(fresh[k], best[k], rtol=RTOL_RERUN)
    assert I.is_match(fresh, data["meta"]["target"], data["meta"]["tolerance_rel"])
    assert data["meta"]["n_members"] == len(data.get("member", []))


def test_envelope_is_the_smallest_misfit_per_bin():
    """Hand-made runs: bins of [0, 1] in tenths; misfit = max |figure / target - 1| / tol."""
    fam = TrajectoryFamily.from_bounds({**{k: (v, v) for k, v in _TRUTH.items() if k != "sine4_s"},
                                        "sine4_s": (0.5, 1.5)}, kind="v1")
    (b,) = [x for x in fam.bounds if x.free]
    target = {k: 10.0 for k in I.FIGURE_KEYS}

    def ev(s, rel):  # a run at sine4_s = s whose figures are off by rel (misfit rel / TOL_REL)
        th = tuple((k, s if k == "sine4_s" else _TRUTH[k]) for k in V1_PARAMETERS)
        return I.Evaluation(th, {k: 10.0 * (1 + rel) for k in I.FIGURE_KEYS}, "sobol")

    env = I._envelope(b, [ev(0.52, 0.10), ev(0.55, 0.02), ev(1.5, 0.05)], target, I.TOL_REL)
    assert len(env) == I.ENVELOPE_BINS
    assert env[0]["n_runs"] == 2 and env[0]["min_misfit"] == pytest.approx(0.02 / I.TOL_REL)
    assert env[-1]["n_runs"] == 1 and env[-1]["min_misfit"] == pytest.approx(1.0)  # upper edge: last bin
    assert all(e["min_misfit"] is None and e["n_runs"] == 0 for e in env[1:-1])


@pytest.mark.skipif(not SHIPPED_SET.exists(), reason="no shipped matching set")
def test_shipped_matching_set_agrees_with_its_summary():
    """The TOML and the JSON are one run's output: same members, origins and spans."""
    shipped = IF.load_shipped()
    data, summ = shipped["matching_set"], shipped["summary"]["identify"]
    members = data.get("member", [])
    assert [member_theta(m) for m in members] == [m["theta"] for m in summ["members"]]
    assert [m["origin"] for m in members] == [m["origin"] for m in summ["members"]]
    assert data["meta"]["n_member_origins"] == len({m["origin"] for m in members})
    assert data["meta"]["n_starts"] == summ["n_starts"]
    for name, rec in data["meta"]["identifiability"].items():
        if not rec["free"]:
            continue
        vals = [m[name] for m in members]
        assert (rec["min"], rec["max"]) == (min(vals), max(vals))
        assert rec["pinned"] == (rec["rel_span"] <= data["meta"]["pinned_rel_span"])
