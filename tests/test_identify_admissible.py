"""The wide trajectory family and admissibility ("The physical limit", part 2): the shipped
identified trajectory is a linear match on which a controller may reach the paper's MPC
figures (certified lower bound <= 23.9 mm); the v1 trajectory is not."""

from __future__ import annotations

import importlib.util
import tomllib
from pathlib import Path

import numpy as np
import pytest

from hpea_analysis.analysis import identify as I
from hpea_analysis.analysis import identified_files as IF
from hpea_analysis.params import TABLE1
from hpea_analysis.sim.family import (FAMILY_PARAMETERS, STROKE_MARGIN_M, V1_PARAMETERS, FamilyError,
                                      TrajectoryFamily, default_family, family_kind, family_scenario,
                                      member_theta, sine_level_m)
from hpea_analysis.sim.limits import MAX_DURATION_S
from hpea_analysis.sim.scenarios import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SHIPPED_SCENARIO = ROOT / IF.SCENARIO_FILE
SHIPPED_SET = ROOT / IF.MATCHING_SET_FILE
V1_SCENARIO = ROOT / "scenarios" / "paper_identified_v1.toml"
PACKAGED = ROOT / "hpea_analysis" / "data" / "scenarios"

HAVE_LIMITS = importlib.util.find_spec("hpea_analysis.analysis.limits") is not None
needs_limits = pytest.mark.skipif(not HAVE_LIMITS, reason="hpea_analysis.analysis.limits is missing")

#: |x_d| the family promises: the stroke less twice the margin (room for overshoot) [m].
POS_LIMIT_M = 0.5 * TABLE1.L_S - 2 * STROKE_MARGIN_M


def _grid_units(d: int) -> list:
    """Corners of the unit cube along each axis pair, plus a scrambled Sobol sample."""
    from scipy.stats import qmc

    pts = [np.zeros(d), np.ones(d), np.full(d, 0.5)]
    for i in range(d):
        for v in (0.0, 1.0):
            u = np.full(d, 0.5)
            u[i] = v
            pts.append(u)
    pts += list(qmc.Sobol(d, scramble=True, seed=1).random(64))
    return pts


def test_wide_family_members_stay_inside_the_stroke_over_their_bounds():
    fam = default_family()
    assert fam.kind == "wide" and fam.free_names == tuple(FAMILY_PARAMETERS)
    d = len(fam.free_names)
    for u in _grid_units(d):
        th = fam.theta_from_unit(u)
        sc = family_scenario(th)
        ref = sc.reference(TABLE1.dt_plant)
        assert ref.max_abs_position() <= POS_LIMIT_M + 1e-12, th
        assert sc.duration <= MAX_DURATION_S
        kinds = [s.kind for s in sc.segments]
        assert kinds.count("sine") == 2 and [s.frequency for s in sc.segments if s.kind == "sine"] == [1.0, 4.0]
        assert 1 <= kinds.count("step") - 3 <= 4  # n_steps steps, the two level steps and the end


@pytest.mark.parametrize("amp", [0.002, 0.05, POS_LIMIT_M])
@pytest.mark.parametrize("rel", [-1.0, 1.0])
def test_sine_level_leaves_room_for_the_amplitude(amp, rel):
    lv = sine_level_m(rel, amp)
    assert abs(lv) + amp == pytest.approx(POS_LIMIT_M) or amp == POS_LIMIT_M and lv == 0.0


@pytest.mark.parametrize("v, n", [(0.5, 1), (1.49, 1), (1.5, 2), (3.2, 3), (4.5, 4)])
def test_n_steps_rounds_to_one_to_four_steps(v, n):
    th = default_family().theta_from_unit(np.full(len(FAMILY_PARAMETERS), 0.5))
    th["n_steps"] = v
    labels = [s.label for s in family_scenario(th).segments]
    assert [x for x in labels if x.startswith("step ")] == [f"step {k}" for k in range(1, n + 1)]


def test_family_kind_tells_the_families_apart():
    assert family_kind(FAMILY_PARAMETERS) == "wide" and family_kind(V1_PARAMETERS) == "v1"
    row = {**{k: 0.5 for k in V1_PARAMETERS}, "rmse_mm": 53.0}
    assert set(member_theta(row)) == set(V1_PARAMETERS)
    with pytest.raises(FamilyError, match="missing"):
        family_scenario({k: 0.5 for k in list(FAMILY_PARAMETERS)[1:]})
    with pytest.raises(FamilyError, match="must lie in"):
        TrajectoryFamily.from_bounds({"sine4_level_rel": (-2.0, 1.0)})


def test_packaged_scenarios_are_the_repository_ones():
    for name in ("paper_identified.toml", "paper_identified_v1.toml"):
        if (ROOT / "scenarios" / name).exists():
            assert (PACKAGED / name).read_text(encoding="utf-8") == \
                (ROOT / "scenarios" / name).read_text(encoding="utf-8"), name


@pytest.mark.skipif(not SHIPPED_SET.exists(), reason="no shipped matching set")
def test_shipped_identified_trajectory_is_a_linear_match():
    """A real closed-loop run of the linear controller (26)-(27) on the shipped file."""
    sc = load_scenario(SHIPPED_SCENARIO)
    data = tomllib.loads(SHIPPED_SET.read_text(encoding="utf-8"))
    assert data["meta"]["family"] == "wide" and data["meta"]["admissible"] is True
    assert sc.segments == family_scenario(member_theta(data["best"])).segments
    fresh = I._run_linear(TABLE1, sc)
    target = I.paper_target()
    for k in I.FIGURE_KEYS:
        assert abs(fresh[k] / target[k] - 1.0) <= I.TOL_REL, (k, fresh[k], target[k])
    assert I.is_match(fresh, target)


@needs_limits
@pytest.mark.skipif(not SHIPPED_SET.exists(), reason="no shipped matching set")
def test_shipped_identified_trajectory_is_admissible():
    """Its certified bound is at most every published MPC RMSE (23.9 mm), as the file says."""
    sc = load_scenario(SHIPPED_SCENARIO)
    data = tomllib.loads(SHIPPED_SET.read_text(encoding="utf-8"))
    b = I.certified_bound(sc)
    assert b["rmse_mm"] <= I.ADMISSIBLE_RMSE_MM == 23.9
    np.testing.assert_allclose(b["rmse_mm"], data["best"]["bound_mm"], rtol=1e-3)
    assert all(m["bound_mm"] <= I.ADMISSIBLE_RMSE_MM for m in data["member"])
    assert data["meta"]["n_members"] == len(data["member"])


@needs_limits
def test_v1_trajectory_is_inadmissible():
    """The first identification: no controller gets below about 34.5 mm (the reviewer: 34.6)."""
    b = I.certified_bound(load_scenario(V1_SCENARIO))
    assert b["rmse_mm"] > I.ADMISSIBLE_RMSE_MM
    assert b["rmse_mm"] == pytest.approx(34.5, rel=0.03)
