"""The shipped physical-limit records (studies/physical_limit/, `make limits`) against the code:
each applies to its shipped scenario file (digest of scenario and Table 1 plant), its lower
bound is the one lower_bound gives now, and its bracket is ordered. The paper's MPC3 figure
(Table 2: 23.9 mm) lies below the first identification's bound: that is what makes it
inadmissible."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hpea_analysis.analysis.limits import lower_bound
from hpea_analysis.analysis.physical_limit import SHIPPED_SCENARIOS, distance, load_records, scenario_digest
from hpea_analysis.constants import PAPER_TABLE2
from hpea_analysis.sim.scenarios import load_scenario

ROOT = Path(__file__).resolve().parents[1]
RECORDS = load_records()


@pytest.mark.parametrize("rel", SHIPPED_SCENARIOS)
def test_record_applies_to_its_scenario_and_brackets(rel):
    sc = load_scenario(ROOT / rel)
    rec = RECORDS[scenario_digest(sc)]  # a KeyError: the record is stale (make limits)
    lb, ach = rec["lower_bound"]["rmse_mm"], rec["achievable"]["rmse_mm"]
    assert rec["lower_bound_contact"]["rmse_mm"] <= lb <= ach
    assert rec["lower_bound"]["gap_rel"] < 1e-4


def test_shipped_bound_is_todays_bound_and_v1_is_inadmissible():
    sc = load_scenario(ROOT / "scenarios" / "paper_identified_v1.toml")
    rec = RECORDS[scenario_digest(sc)]
    now = lower_bound(sc).rmse_mm
    assert math.isclose(now, rec["lower_bound"]["rmse_mm"], rel_tol=1e-6)
    assert now > PAPER_TABLE2["mpc3"]["rmse_mm"] and now > PAPER_TABLE2["mpc2"]["rmse_mm"]
    new = RECORDS[scenario_digest(load_scenario(ROOT / "scenarios" / "paper_identified.toml"))]
    assert new["lower_bound"]["rmse_mm"] <= PAPER_TABLE2["mpc3"]["rmse_mm"]
    d = distance(30.0, new)
    assert math.isclose(d["over_lower_bound"], 30.0 / new["lower_bound"]["rmse_mm"])
    assert math.isclose(d["over_achievable"], 30.0 / new["achievable"]["rmse_mm"])
    assert math.isnan(distance(30.0, None)["over_achievable"])
