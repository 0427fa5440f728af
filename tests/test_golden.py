"""Golden closed-loop runs (V23): each controller's short seeded run against hpea_analysis/data/golden/*.npz.

The stored tolerances come from the measured effect of the QP solver's accuracy on the closed
loop (tests/make_golden.py: default vs tight PIQP tolerances, x10), with a 1e-9 relative
floating-point floor; regenerate with ``make golden`` only when a change is intended.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hpea_analysis.params import TABLE1, params_hash
from hpea_analysis.sim.scenarios import scenario_to_toml
from hpea_analysis.control.registry import CONTROLLER_NAMES
from hpea_analysis.control.settings import default_settings_for
from hpea_analysis.sim.golden import GOLDEN_DIR, golden_compare, golden_scenario
from hpea_analysis.sim.loop import run


def _load(name):
    path = GOLDEN_DIR / f"{name}.npz"
    assert path.exists(), f"{path} missing: run `make golden`"
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_golden_run(name):
    data = _load(name)
    meta = json.loads(str(data["meta"]))
    # the stored run was made with these inputs; a change of Table 1, of the controller's
    # settings or of the scenario needs `make golden` (and a reason)
    assert meta["params_hash"] == params_hash(TABLE1), "Table 1 changed since the golden run"
    assert meta["settings"] == default_settings_for(name).to_dict(), "settings changed since the golden run"
    assert meta["scenario_toml"] == scenario_to_toml(golden_scenario())
    r = run(name, golden_scenario(), TABLE1)
    assert r.completed and r.n_steps == meta["n_steps"]
    cmp = golden_compare(r, data)
    bad = {k: v for k, v in cmp["signals"].items() if not v["ratio"] <= 1.0}
    assert cmp["passed"], f"{name}: signals beyond their golden tolerance: {bad}"
    # the counters are integers and must match exactly
    for k in ("solver_failures", "fallbacks", "bound_violations", "nonfinite_commands",
              "rate_violations", "n_ctrl_samples", "n_pi_samples"):
        assert r.counters[k] == meta["counters"][k], k


def test_golden_compare_detects_a_change():
    data = _load("linear")
    r = run("linear", golden_scenario(), TABLE1)
    # shift the stored position by 10x its tolerance: the comparison must fail on x_p only
    data = dict(data)
    data["x_p"] = data["x_p"] + 10 * float(data["tol_x_p"])
    cmp = golden_compare(r, data)
    assert not cmp["passed"]
    assert cmp["signals"]["x_p"]["ratio"] == pytest.approx(10.0, rel=1e-6)
    assert cmp["signals"]["v"]["ratio"] <= 1.0
