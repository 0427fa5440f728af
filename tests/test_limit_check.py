"""No controller's run falls below its case's certified lower bound (issue 18), on the shipped
study ``limit_check``: 1,000 random paper-shaped scenarios on perturbed plants with noise and a
one-sample delay, all five controllers (studies/limit_check.toml, ``make study``).

The rows are the shipped ones (recomputing 5,000 runs is the study's job, not a test's); three
cases' bounds are recomputed here from their scenario and plant and must equal the stored ones.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from hpea_analysis.analysis.limits import lower_bound
from hpea_analysis.study.planning import fast_plan
from hpea_analysis.study.spec import load_study

ROOT = Path(__file__).resolve().parents[1]
FOLDER = ROOT / "studies" / "limit_check"

pytestmark = pytest.mark.skipif(not (FOLDER / "summary.json").is_file(),
                                reason="study limit_check not run (make study)")


def _rows():
    with open(FOLDER / "rows.csv", newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_every_run_in_scope_is_at_or_above_its_bound():
    rows = _rows()
    ctrls = {r["controller"] for r in rows}
    assert ctrls == {"mpc1", "mpc2", "mpc3", "linear", "ofmpc"}
    assert len({r["case"] for r in rows}) >= 1000 and len(rows) == 5 * 1000
    assert all(r["completed"] == "True" for r in rows)
    in_scope = [r for r in rows if r["bound_scope_ok"] == "True"]
    below = [(r["case"], r["controller"], r["rmse_mm"], r["lower_bound_mm"]) for r in in_scope
             if float(r["rmse_mm"]) < float(r["lower_bound_mm"])]
    assert below == []
    assert len(in_scope) >= 0.9 * len(rows)  # the scope is the common case, not the exception
    lim = json.loads((FOLDER / "summary.json").read_text(encoding="utf-8"))["limits"]
    assert lim["below_bound"] == 0 and lim["errors"] == 0 and lim["cases"] == 1000


def test_stored_bounds_are_the_bounds_of_their_cases():
    spec = load_study(ROOT / "studies" / "limit_check.toml")
    runs = {ri.case: ri for ri in fast_plan(spec, lambda m: None)}
    stored = {int(r["case"]): float(r["lower_bound_mm"]) for r in _rows()}
    for case in (0, 499, 999):
        ri = runs[case]
        b = lower_bound(ri.scenario, ri.plant)
        assert math.isclose(b.rmse_mm, stored[case], rel_tol=1e-6), case
