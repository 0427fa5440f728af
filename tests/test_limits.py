"""Sizes bounded before work starts, inconsistent settings refused, no traceback on a diverging
plant (issue 12 item 3; :mod:`hpea_analysis.sim.limits`).

Every CLI case: one line ``hpea: error: ...`` naming the field, the stated exit status, and no
output file when the input is refused before the run.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from hpea_analysis.constants import CONTROLLER_NAMES
from hpea_analysis.control.settings import MPC1Settings, MPC2Settings
from hpea_analysis.params import TABLE1, ParameterError
from hpea_analysis.sim import limits as L
from hpea_analysis.sim.scenarios import ScenarioError, load_reference_csv
from hpea_analysis.verification.mutations import run_cli

#: V-less bound of issue 12: a CSV is read in at most 5x its file size of memory.
CSV_MEMORY_FACTOR = 5.0
SHORT_SCENARIO = '[[segment]]\ntype = "step"\nto_m = 0.01\nduration_s = 0.05\n'


def _simulate(tmp_path, *extra, controller="linear"):
    out = tmp_path / "r.json"
    rc, stdout, err = run_cli(["simulate", "--controller", controller, "--out", str(out), *extra])
    return rc, stdout, err, out


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hpea: error: "), err
    return lines[0]


# ---------------------------------------------------------------------------- sizes

def test_scenario_duration_beyond_the_limit_is_refused(tmp_path):
    p = tmp_path / "long.toml"
    p.write_text('[[segment]]\ntype = "hold"\nduration_s = 1e7\n', encoding="utf-8")
    rc, _, err, out = _simulate(tmp_path, "--scenario", str(p))
    line = _one_error_line(err)
    assert rc == 2 and "segment 1" in line and "duration_s = 1e+07" in line and not out.exists()
    assert f"{L.MAX_DURATION_S:g} s" in line


def test_csv_row_beyond_the_limit_is_refused(tmp_path):
    p = tmp_path / "long.csv"
    p.write_text("t,x_d\n0,0\n10000000,0\n", encoding="utf-8")
    rc, _, err, out = _simulate(tmp_path, "--reference", str(p))
    line = _one_error_line(err)
    assert rc == 2 and "line 3" in line and "'t' = '10000000'" in line and not out.exists()


def test_horizon_beyond_the_limit_is_refused(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text("[mpc2]\nN_p = 5000\n", encoding="utf-8")
    rc, _, err, out = _simulate(tmp_path, "--params", str(p), controller="mpc2")
    line = _one_error_line(err)
    assert rc == 2 and "[mpc2] N_p = 5000" in line and str(L.MAX_N_P) in line and not out.exists()


def test_memory_beyond_the_limit_is_refused_naming_the_plant_step(tmp_path):
    # 100 s at dt_plant = 1e-5 s: 1e7 plant steps of BYTES_PER_PLANT_STEP, beyond MAX_RUN_BYTES
    p, sc = tmp_path / "p.toml", tmp_path / "s.toml"
    p.write_text("dt_plant = 1e-5\n", encoding="utf-8")
    sc.write_text('[[segment]]\ntype = "hold"\nduration_s = 100.0\n', encoding="utf-8")
    est = L.estimate_run(100.0, 1e-5, 1e-3)
    assert est.memory_bytes > L.MAX_RUN_BYTES
    rc, _, err, out = _simulate(tmp_path, "--params", str(p), "--scenario", str(sc))
    line = _one_error_line(err)
    assert rc == 2 and "dt_plant" in line and "GiB" in line and not out.exists()


def test_wall_time_beyond_the_limit_names_the_horizon():
    """The condensed form at N_p = 200: 1.6 ms x (200/15)^3 = 3.8 s per sample, 60,000 samples in
    600 s: far beyond the hour. The sparse form (the default "auto" there) estimates 0.8 ms x
    200/15 = 10.7 ms per sample, 640 s in all: within it."""
    with pytest.raises(ParameterError, match=r"\[mpc1\] N_p = 200: .*wall-clock"):
        L.check_run(L.MAX_DURATION_S, TABLE1.dt_plant, MPC1Settings(N_p=200, formulation="condensed"), "mpc1")
    est, _ = L.check_run(L.MAX_DURATION_S, TABLE1.dt_plant, MPC1Settings(N_p=200), "mpc1")
    assert est.step_time_s == pytest.approx(L.QP_SECONDS_SPARSE_AT_N_P_15["mpc1"] * 200 / 15, rel=1e-12)


def test_estimate_counts():
    # 1 s at 0.5 ms, T_s 10 ms: 2,000 plant steps, 100 samples; the figures from the constants
    est = L.estimate_run(1.0, 5e-4, 0.01, 15, "mpc2", timeseries=True)
    assert (est.n_plant_steps, est.n_ctrl_samples) == (2000, 100)
    assert est.timeseries_bytes == 2000 * L.TIMESERIES_BYTES_PER_STEP
    assert est.step_time_s == L.QP_SECONDS_AT_N_P_15["mpc2"]


def test_offset_free_mpc_has_a_qp_time_and_warns_at_a_long_horizon():
    """The offset-free MPC (ours) is estimated like the paper's MPCs: 1.1e-4 s at N_p = 15 (its
    measured 0.096-0.103 ms median), so in the condensed form N_p = 60 expects 1.1e-4 x 4^3 =
    7.0 ms (no warning under T_s = 10 ms) and N_p = 80 expects 1.1e-4 x (80/15)^3 = 16.7 ms (a
    warning); "auto" takes the sparse form from N_p = 80: 5.2e-4 x 80/15 = 2.8 ms, no warning."""
    from hpea_analysis.control.settings import OWN_SETTINGS_CLASSES

    cls = OWN_SETTINGS_CLASSES["ofmpc"]
    est = L.estimate_run(1.0, 5e-4, 0.01, 60, "ofmpc")
    assert est.step_time_s == pytest.approx(1.1e-4 * 64, rel=1e-12)
    assert L.check_run(1.0, TABLE1.dt_plant, cls(N_p=60), "ofmpc")[1] == []
    _, warnings = L.check_run(1.0, TABLE1.dt_plant, cls(N_p=80, formulation="condensed"), "ofmpc")
    assert len(warnings) == 1 and "[ofmpc] N_p = 80" in warnings[0]
    est, warnings = L.check_run(1.0, TABLE1.dt_plant, cls(N_p=80), "ofmpc")
    assert warnings == [] and est.step_time_s == pytest.approx(5.2e-4 * 80 / 15, rel=1e-12)


def test_default_runs_are_within_the_limits_and_warn_nothing():
    for name, cls in ((n, c) for n, c in __import__("hpea_analysis.control.settings", fromlist=["x"])
                      .SETTINGS_CLASSES.items()):
        _, warnings = L.check_run(11.5, TABLE1.dt_plant, cls(), name, timeseries=True)
        assert warnings == [], name


def test_horizon_too_long_for_real_time_warns(tmp_path):
    # MPC1 condensed at N_p = 40: 1.6 ms x (40/15)^3 = 30 ms per sample expected, above T_s = 10 ms
    _, warnings = L.check_run(1.0, TABLE1.dt_plant, MPC1Settings(N_p=40, formulation="condensed"), "mpc1")
    assert len(warnings) == 1 and "[mpc1] N_p = 40" in warnings[0] and "budget_overruns" in warnings[0]
    # the CLI prints it on stderr and still runs (MPC2 condensed at N_p = 120: 1.3e-4 x 512 = 67
    # ms); the result counts the samples above T_s
    p, sc = tmp_path / "p.toml", tmp_path / "s.toml"
    p.write_text("[mpc2]\nN_p = 120\nformulation = \"condensed\"\n", encoding="utf-8")
    sc.write_text(SHORT_SCENARIO, encoding="utf-8")
    rc, _, err, out = _simulate(tmp_path, "--params", str(p), "--scenario", str(sc), controller="mpc2")
    assert rc == 0, err
    assert err.startswith("hpea: warning: [mpc2] N_p = 120") and err.count("\n") == 1
    import json
    assert isinstance(json.loads(out.read_text())["budget_overruns"], int)


@pytest.mark.slow
def test_50_mb_csv_is_read_in_bounded_memory(tmp_path):
    # about 50 MB: t, x_d, v_d, a_d at full float precision, t up to 400 s
    n = 1_000_000
    t = np.arange(n) * 4e-4
    x = 0.01 * np.sin(2 * np.pi * 0.5 * t)
    p = tmp_path / "big.csv"
    with p.open("w", encoding="utf-8") as fh:
        fh.write("t,x_d,v_d,a_d\n")
        for i in range(0, n, 100_000):
            sl = slice(i, i + 100_000)
            rows = np.column_stack([t[sl], x[sl], 0.01 * np.pi * np.cos(np.pi * t[sl]), -x[sl] * np.pi ** 2])
            fh.write("\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n")
    size = p.stat().st_size
    assert size > 45e6
    tracemalloc.start()
    try:
        tab = load_reference_csv(p)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(tab.t) == n
    assert peak <= CSV_MEMORY_FACTOR * size, (peak, size)


# ---------------------------------------------------------------------------- consistency

def test_mpc_period_below_the_pi_period_is_refused(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text("[mpc3]\nTs = 0.0005\n", encoding="utf-8")
    rc, _, err, out = _simulate(tmp_path, "--params", str(p), controller="mpc3")
    line = _one_error_line(err)
    assert rc == 2 and "[mpc3] Ts = 0.0005" in line and "Ts_pi = 0.001" in line and not out.exists()
    # MPC1 commands the valves itself: no PI loop, no such bound
    MPC1Settings(Ts=0.0005).check_against(TABLE1)
    with pytest.raises(ParameterError, match=r"\[mpc2\] Ts = 0.0005"):
        MPC2Settings(Ts=0.0005).check_against(TABLE1)


def test_unstable_valve_lag_is_refused_for_every_controller(tmp_path):
    # tau_v = 1e-5 s with dt_plant = 0.5 ms: dt/tau_v = 50, beyond RK4's 2.785 (params.STABILITY_LIMIT)
    p = tmp_path / "p.toml"
    p.write_text("tau_v = 1e-5\n", encoding="utf-8")
    for c in CONTROLLER_NAMES:
        rc, _, err, out = _simulate(tmp_path, "--params", str(p), controller=c)
        line = _one_error_line(err)
        assert rc == 2 and "tau_v = 1e-05" in line and "unstable" in line and not out.exists()


def test_diverging_plant_ends_with_the_abort_reason_for_every_controller(tmp_path):
    # valve areas 1e6 times too large (orifice_fit_unit = 1 m^2 per fit unit): the chamber
    # pressures leave the physical domain within a few plant steps, whatever the controller
    p, sc = tmp_path / "p.toml", tmp_path / "s.toml"
    p.write_text("orifice_fit_unit = 1.0\n", encoding="utf-8")
    sc.write_text(SHORT_SCENARIO, encoding="utf-8")
    for c in CONTROLLER_NAMES:
        rc, stdout, err, out = _simulate(tmp_path, "--params", str(p), "--scenario", str(sc), controller=c)
        line = _one_error_line(err)
        assert rc == 1 and f"{c}: run aborted at t = " in line and "physical domain" in line, line
        assert "np.float64" not in line and stdout == "" and "Traceback" not in err
        import json
        rec = json.loads(out.read_text())
        assert rec["completed"] is False and rec["abort_reason"]


# ---------------------------------------------------------------------------- minor

def test_utf8_bom_is_accepted(tmp_path):
    p, c = tmp_path / "p.toml", tmp_path / "r.csv"
    p.write_bytes(b"\xef\xbb\xbfm_L = 3.0\n")
    c.write_bytes(b"\xef\xbb\xbft,x_d\n0,0\n0.05,0.001\n")
    rc, _, err, out = _simulate(tmp_path, "--params", str(p), "--reference", str(c))
    assert rc == 0 and out.exists(), err


def test_underscore_number_is_not_a_number_in_a_csv(tmp_path):
    c = tmp_path / "r.csv"
    c.write_text("t,x_d\n0,0\n1_0,0\n", encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"line 3: column 't' = '1_0' is not a number"):
        load_reference_csv(c)


def test_out_equal_to_timeseries_is_refused(tmp_path):
    out = tmp_path / "r.json"
    rc, _, err, _ = _simulate(tmp_path, "--timeseries", str(tmp_path / "." / "r.json"))
    line = _one_error_line(err)
    assert rc == 2 and "--out and --timeseries name the same file" in line and not out.exists()
