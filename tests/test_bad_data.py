"""Bad data (VERIFICATION.md V20, V21): non-finite values and invalid input files.

* V20: NaN/inf in measurements never reach the solver (a spy session records every call);
  the MPCs take their documented safe action, the linear law, PI loop and plant raise a clear
  error; non-finite references and parameters are rejected when they are read.
* V21: every single-field mutation of a complete parameter file, of the paper-like scenario
  file and of a reference CSV (generated from the valid files by
  :mod:`hpea_analysis.verification`, so every field is covered) gives an error naming the
  field and the value (or the line and column), exit status 2 from the CLI, one line on
  stderr, no traceback, no output file, and no simulation. Extends tests/test_params.py,
  tests/test_scenarios.py and tests/test_cli_simulate.py (hand-written cases) to every field.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import subprocess
import sys
from dataclasses import fields

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

import hpea_analysis.sim.loop as simulate_mod
from hpea_analysis import verification as V
from hpea_analysis.control.base import Observation
from hpea_analysis.control.linear_pd import LinearPD
from hpea_analysis.control.mpc import build_mpc
from hpea_analysis.model.linear import operating_point
from hpea_analysis.control.settings import LinearPDSettings
from hpea_analysis.params import TABLE1, HPEAInputError, ParameterError, params_from_mapping
from hpea_analysis.sim.scenarios import ScenarioError, TabulatedReference

P = TABLE1
PARAM_MUTATIONS = V.parameter_mutations(P)
SCENARIO_MUTATIONS = V.scenario_mutations()
CSV_MUTATIONS = V.reference_csv_mutations()


# ---------------------------------------------------------------------------- V21: files

def test_mutations_cover_every_field():
    # every Params field has mutations; every scenario segment type and CSV column too
    named = {m.needles[0] for m in PARAM_MUTATIONS}
    assert {f.name for f in fields(P)} <= named
    # every field of every controller settings table ([mpc1] .. [linear]) too, by table
    from hpea_analysis.control.settings import SETTINGS_CLASSES
    in_tables = {m.needles[:2] for m in PARAM_MUTATIONS if m.needles[0].startswith("[")}
    assert {(f"[{t}]", f.name) for t, cls in SETTINGS_CLASSES.items() for f in fields(cls)} <= in_tables
    assert {"to_m", "duration_s", "amplitude_m", "frequency_hz", "segment type", "missing 'type'", "start_m"} <= {
        n for m in SCENARIO_MUTATIONS for n in m.needles}
    assert {"column 't'", "column 'x_d'", "column 'v_d'", "column 'a_d'"} <= {
        n for m in CSV_MUTATIONS for n in m.needles}
    # the base files themselves are valid
    assert V.params_to_toml(P).count("\n") == len(fields(P)) + 1


def test_base_files_are_valid(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text(V.params_to_toml(P), encoding="utf-8")
    from hpea_analysis.params import load_params
    assert load_params(f) == P
    c = tmp_path / "r.csv"
    c.write_text(V.BASE_CSV, encoding="utf-8")
    assert V.run_cli(["simulate", "--controller", "linear", "--reference", str(c), "--out",
                      str(tmp_path / "r.json")])[0] == 0


@pytest.mark.parametrize("m", PARAM_MUTATIONS, ids=[m.name for m in PARAM_MUTATIONS])
def test_parameter_file_mutation_names_the_field(tmp_path, m):
    path = V.write_mutation(m, tmp_path)
    with pytest.raises(ParameterError) as exc:
        V.load_mutation(m, path, P)
    for needle in m.needles:  # the field, and the value as given
        assert needle in str(exc.value)


@pytest.fixture
def no_simulation(monkeypatch):
    """Fail the test if the closed loop is entered (errors must come before any simulation)."""
    def boom(*a, **k):
        raise AssertionError("simulate() called for an invalid input")
    monkeypatch.setattr(simulate_mod, "simulate", boom)


@pytest.mark.parametrize("m", PARAM_MUTATIONS, ids=[m.name for m in PARAM_MUTATIONS])
def test_parameter_file_mutation_cli_exit_2_writes_nothing(tmp_path, m, no_simulation):
    ok, err = V.cli_rejects(m, tmp_path)
    assert ok, err


@pytest.mark.parametrize("m", SCENARIO_MUTATIONS, ids=[m.name for m in SCENARIO_MUTATIONS])
def test_scenario_file_mutation_cli_exit_2_writes_nothing(tmp_path, m, no_simulation):
    ok, err = V.cli_rejects(m, tmp_path)
    assert ok, err


@pytest.mark.parametrize("m", CSV_MUTATIONS, ids=[m.name for m in CSV_MUTATIONS])
def test_reference_csv_mutation_cli_exit_2_writes_nothing(tmp_path, m, no_simulation):
    ok, err = V.cli_rejects(m, tmp_path)
    assert ok, err


@pytest.mark.parametrize("cmd", ["report", "verify", "audit"])
def test_other_commands_reject_bad_parameters_without_output(tmp_path, cmd):
    bad = next(m for m in PARAM_MUTATIONS if m.name == "m_L = nan")
    path = V.write_mutation(bad, tmp_path)
    out = tmp_path / ("v.json" if cmd == "verify" else "out")
    rc, stdout, err = V.run_cli([cmd, "--params", str(path), "--out", str(out)])
    assert rc == 2 and err.count("\n") == 1 and err.startswith("hpea: error: m_L = nan")
    assert not out.exists() and stdout == ""


def test_report_rejects_a_bad_scenario_without_output(tmp_path):
    bad = next(m for m in SCENARIO_MUTATIONS if m.name.endswith("to_m = nan"))
    path = V.write_mutation(bad, tmp_path)
    out = tmp_path / "out"
    rc, _, err = V.run_cli(["report", "--scenario", str(path), "--out", str(out)])
    assert rc == 2 and "to_m = nan" in err and not out.exists()


@pytest.mark.parametrize("pick", [("params", "not UTF-8"), ("scenario", "segment 1 duration_s = nan"),
                                  ("csv", "line 3 x_d = 'inf'")])
def test_real_entry_point_no_traceback(tmp_path, pick):
    target, name = pick
    m = next(x for x in PARAM_MUTATIONS + SCENARIO_MUTATIONS + CSV_MUTATIONS
             if x.target == target and x.name == name)
    path = V.write_mutation(m, tmp_path)
    flag = {"params": "--params", "scenario": "--scenario", "csv": "--reference"}[target]
    out = tmp_path / "res.json"
    r = subprocess.run([sys.executable, "-m", "hpea_analysis.cli", "simulate", "--controller", "mpc2",
                        flag, str(path), "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().startswith("hpea: error:") and len(r.stderr.strip().splitlines()) == 1
    assert all(n in r.stderr for n in m.needles) and not out.exists()


def test_cli_rejects_detects_a_wrong_needle(tmp_path):
    # the checker can fail: a mutation whose message lacks the expected text is flagged
    m = dataclasses.replace(PARAM_MUTATIONS[0], needles=("no such text",))
    assert V.cli_rejects(m, tmp_path)[0] is False


def test_measured_v21_record():
    rec = V.measure_invalid_inputs(P)[0]
    assert rec.passed and rec.figure == 0 and rec.details["failed"] == []
    assert rec.details["mutations"] == {"params": len(PARAM_MUTATIONS), "scenario": len(SCENARIO_MUTATIONS),
                                        "csv": len(CSV_MUTATIONS)}


# ---------------------------------------------------------------------------- V20: parameters

NUMERIC_FIELDS = [f.name for f in fields(P) if f.metadata["kind"] not in ("choice", "positive-int")]
nonfinite = st.sampled_from([math.nan, math.inf, -math.inf])


@given(name=st.sampled_from(NUMERIC_FIELDS), bad=nonfinite, where=st.integers(0, 4))
@example(name="P_s", bad=math.nan, where=0)
def test_property_nonfinite_parameter_rejected(name, bad, where):
    v = getattr(P, name)
    if isinstance(v, tuple):
        val = list(v)
        val[where % len(v)] = bad
    else:
        val = bad
    with pytest.raises(ParameterError) as exc:
        params_from_mapping({name: val}, P)
    assert name in str(exc.value) and ("nan" in str(exc.value) or "inf" in str(exc.value))
    with pytest.raises(ParameterError):
        P.replace(**{name: tuple(val) if isinstance(val, list) else val})


# ---------------------------------------------------------------------------- V20: references

class _NeverCalled:
    name, Ts, kind, horizon = "never", LinearPDSettings().Ts, "force", 0

    def reset(self):
        pass

    def step(self, obs):
        raise AssertionError("controller called with a non-finite reference")


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("col", ["x_d", "v_d", "a_d"])
def test_nonfinite_reference_rejected_before_the_run(bad, col):
    arrs = {"x_d": np.zeros(3), "v_d": np.zeros(3), "a_d": np.zeros(3)}
    arrs[col][1] = bad
    tab = TabulatedReference(np.array([0.0, 0.1, 0.2]), arrs["x_d"], arrs["v_d"], arrs["a_d"], "mem")
    with pytest.raises(ScenarioError, match=f"{col} is not finite at sample"):
        simulate_mod.run(_NeverCalled(), tab, P)


def test_measured_v20_record():
    rec = V.measure_nonfinite(P)[0]
    assert rec.passed and rec.figure == 0, rec.details["problems"]
    ign = rec.details["ignored_fields"]
    # what each controller does not use (documented safe action: ignored)
    assert "F_p" in ign["mpc1"] and "F_p" in ign["mpc2"] and "F_p" not in ign["mpc3"]
    assert "P_A" in ign["mpc2"] and "P_A" not in ign["mpc1"]
    assert "x_d[1]" not in ign["mpc1"] and "x_d[1]" in ign["linear"]


# ---------------------------------------------------------------------------- V20: measurements

@functools.lru_cache(maxsize=None)
def spied(name):
    store = []
    m = build_mpc(name, P, session_factory=V.spy_factory(store))
    return m, store[0]


OP = operating_point(P)


@pytest.mark.parametrize("name", V.MPC_NAMES)
@given(fld=st.sampled_from(["x_p", "v", "P_A", "P_B", "F_p", "x_d"]), bad=nonfinite,
       index=st.integers(1, 15), x_p=st.floats(-0.12, 0.12), v=st.floats(-0.3, 0.3),
       PA=st.floats(P.P_atm, P.P_s), PB=st.floats(P.P_atm, P.P_s), xd=st.floats(-0.12, 0.12))
@example(fld="x_d", bad=math.nan, index=15, x_p=0.0, v=0.0, PA=OP.P_A, PB=OP.P_B, xd=0.0)
def test_property_nonfinite_measurement_never_reaches_the_solver(name, fld, bad, index, x_p, v, PA, PB, xd):
    m, spy = spied(name)
    m.reset()
    base = Observation.from_state(P, (x_p, v, PA, PB), np.full(m.horizon + 1, xd))
    first = m.step(base)
    assert first.status == "solved"
    n_solve, n_bad = spy.calls["solve"], len(spy.nonfinite_calls)
    obs = V.bad_observation(base, fld, bad, index if fld == "x_d" else None)
    cmd = m.step(obs)
    assert len(spy.nonfinite_calls) == n_bad  # never reaches the solver
    u = np.asarray(cmd.u, float)
    lo, hi = np.asarray(m.settings.u_min, float), np.asarray(m.settings.u_max, float)
    assert np.all(np.isfinite(u)) and np.all(u >= lo) and np.all(u <= hi)
    used = {"mpc1": {"x_p", "v", "P_A", "P_B", "x_d"}, "mpc2": {"x_p", "v", "x_d"},
            "mpc3": {"x_p", "v", "F_p", "x_d"}}[name]
    if fld in used:  # documented safe action: no solve, the previous plan shifted by one
        assert cmd.status == "nonfinite_observation" and cmd.fallback == "shifted_plan"
        assert spy.calls["solve"] == n_solve
        np.testing.assert_allclose(u, m.to_command_input(m._plan[1]), rtol=0,
                                   atol=V.BOUND_TOL * np.max(m.qp.scale))  # up to the V7 clip
    else:  # a value the controller does not use is ignored
        assert cmd.status == "solved" and spy.calls["solve"] == n_solve + 1
    assert m.step(base).status == "solved"  # the next finite sample is solved again


@given(fld=st.sampled_from(["x_p", "v", "x_d", "v_d", "a_d"]), bad=nonfinite)
def test_property_linear_law_raises_on_nonfinite_measurement(fld, bad):
    lin = LinearPD(P)
    base = Observation.from_state(P, (0.01, 0.0, OP.P_A, OP.P_B), np.zeros(2))
    with pytest.raises(ValueError, match="non-finite command"):
        lin.step(V.bad_observation(base, fld, bad, 0 if fld in ("x_d", "v_d", "a_d") else None))


def test_pi_loop_and_plant_raise_on_nonfinite_input():
    from hpea_analysis.control.pressure import PressureController
    from hpea_analysis.model.plant import Plant, equilibrium_state

    with pytest.raises(ValueError, match="non-finite"):
        PressureController(P).step(0.0, math.nan, OP.P_B)
    with pytest.raises(ValueError, match="finite"):
        Plant(P).advance(equilibrium_state(P), np.array([0, 0, 0, 0, math.inf]))


def test_input_errors_are_hpea_input_errors():
    # what the CLI maps to exit 2
    assert issubclass(ScenarioError, HPEAInputError) and issubclass(ParameterError, HPEAInputError)
