"""Tabulated references mean what they say (VERIFICATION.md V29, issue 12 item 1).

How a CSV is read onto the plant grid is :class:`hpea_analysis.sim.scenarios.TabulatedReference`
(jumps, makima pieces, given columns). The expected values here follow from those rules and
from the scenario semantics of :mod:`hpea_analysis.sim.scenarios` (a step has v_d = a_d = 0,
a sine its exact derivatives).
"""

from __future__ import annotations

import numpy as np
import pytest

from hpea_analysis.analysis.metrics import summary
from hpea_analysis.constants import CONTROLLER_NAMES
from hpea_analysis.control.settings import SETTINGS_CLASSES
from hpea_analysis.params import TABLE1
from hpea_analysis.sim.loop import run
from hpea_analysis.sim.scenarios import (ALIAS_TOL_M, JUMP_SPEED_M_S, Scenario, ScenarioError, Segment,
                                         TabulatedReference, check_bandwidth, load_reference_csv,
                                         paper_scenario, reference_csv_text, reference_exports)
from hpea_analysis.verification.mutations import run_cli

DT = TABLE1.dt_plant
#: V29's band: the CSV run's RMSE within 2 % of the scenario run's.
RMSE_RTOL_V29 = 0.02
#: The paper scenario with every duration x 0.25 (2.875 s): every segment type (hold, three
#: steps, the 1 Hz and the 4 Hz sine) still appears, each for at least 0.125 s (the 4 Hz sine
#: two full cycles), and the 16 runs of the V29 test stay within about a minute.
SHORT_PAPER = paper_scenario().time_scaled(0.25)


def _csv(tmp_path, name, tab: TabulatedReference):
    p = tmp_path / name
    p.write_text(reference_csv_text(tab.t, tab.x_d), encoding="utf-8")
    return load_reference_csv(p)


def _exports(tmp_path):
    """The scenario's V29 exports (plant step, 1 kHz, sparse breakpoints: 16 rows a sine cycle,
    each step as two rows 1 us apart), each written to a CSV file and read back."""
    return {how: _csv(tmp_path, f"{i}.csv", tab)
            for i, (how, tab) in enumerate(reference_exports(SHORT_PAPER, DT).items())}


# ---------------------------------------------------------------------------- the rules

def test_csv_step_is_a_step(tmp_path):
    # issue 12's file: a 50 mm step written as two rows 0.1 ms apart (500 m/s > JUMP_SPEED_M_S)
    p = tmp_path / "s.csv"
    p.write_text("t,x_d\n0,0\n0.1,0\n0.1001,0.05\n1.0,0.05\n", encoding="utf-8")
    ref = load_reference_csv(p).reference(DT)
    # v_d = a_d = 0 as for a scenario step (not 500 m/s differentiated between the rows)
    assert np.all(ref.v_d == 0.0) and np.all(ref.a_d == 0.0)
    # x_d: 0 up to the sample before t = 0.1001, 0.05 from the first sample after it (0.1005 s)
    k = int(np.searchsorted(ref.t, 0.1001))
    assert np.all(ref.x_d[:k] == 0.0) and np.all(ref.x_d[k:] == 0.05) and ref.t[k] == pytest.approx(0.1005)
    # the same as the scenario hold 0.1005 s + step to 50 mm, sample for sample
    sc = Scenario((Segment("hold", 0.1005), Segment("step", 1.0 - 0.1005, to=0.05))).reference(DT)
    np.testing.assert_array_equal(ref.x_d, sc.x_d)


def test_issue_example_runs_like_its_explicit_zero_derivative_twin(tmp_path):
    # issue 12: 90.6 mm without v_d/a_d columns against 15.9 mm with explicit zeros; the rows
    # now say the same thing either way, so the two runs are identical
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    a.write_text("t,x_d\n0,0\n0.1,0\n0.1001,0.05\n1.0,0.05\n", encoding="utf-8")
    b.write_text("t,x_d,v_d,a_d\n0,0,0,0\n0.1,0,0,0\n0.1001,0.05,0,0\n1.0,0.05,0,0\n", encoding="utf-8")
    ra = summary(run("linear", load_reference_csv(a), TABLE1))["rmse_mm"]
    rb = summary(run("linear", load_reference_csv(b), TABLE1))["rmse_mm"]
    assert ra == rb


def test_jump_threshold():
    # a change just below JUMP_SPEED_M_S is a motion (a ramp, v_d its slope), just above a step
    slow = TabulatedReference(np.array([0.0, 0.01, 0.02]), np.array([0.0, 0.0, 0.99 * JUMP_SPEED_M_S * 0.01]))
    fast = TabulatedReference(np.array([0.0, 0.01, 0.02]), np.array([0.0, 0.0, 1.01 * JUMP_SPEED_M_S * 0.01]))
    assert slow.jumps().size == 0 and list(fast.jumps()) == [1]
    assert np.max(slow.reference(DT).v_d) > 0.0 and np.all(fast.reference(DT).v_d == 0.0)


def test_trapezoid_does_not_overshoot():
    # rest, 20 mm ramp over 0.2 s, hold: PCHIP keeps the holds flat and never leaves [0, 20 mm]
    tab = TabulatedReference(np.array([0.0, 0.2, 0.4, 1.0]), np.array([0.0, 0.0, 0.02, 0.02]))
    ref = tab.reference(DT)
    assert ref.x_d.min() >= 0.0 and ref.x_d.max() <= 0.02
    np.testing.assert_array_equal(ref.x_d[ref.t >= 0.4], 0.02)
    np.testing.assert_array_equal(ref.x_d[ref.t <= 0.2], 0.0)
    np.testing.assert_array_equal(ref.v_d[ref.t > 0.4], 0.0)
    assert np.all(ref.v_d >= 0.0)


def test_sine_rows_give_the_sine_derivatives():
    # a 1 Hz, 50 mm sine from 1 kHz rows against the scenario's exact derivatives. Bounds:
    # x_d: PCHIP's interpolation error, well below 1e-7 m at h = 1 ms; v_d: first order near the
    # extrema, where PCHIP flattens the slope, <= A w (w h); a_d: 2.5 % of A w^2 away from the
    # extrema (|x_d| < 0.9 A), and at most 1.3 A w^2 next to them (TabulatedReference, rule 2:
    # measured 1.25)
    A, f, h = 0.05, 1.0, 1e-3
    w = 2 * np.pi * f
    sc = Scenario((Segment("sine", 1.0, amplitude=A, frequency=f),))
    rows = sc.reference(h)
    ref = TabulatedReference(rows.t, rows.x_d).reference(DT)
    exact = sc.reference(DT)
    np.testing.assert_allclose(ref.x_d, exact.x_d, rtol=0, atol=1e-7)
    np.testing.assert_allclose(ref.v_d[1:-1], exact.v_d[1:-1], rtol=0, atol=A * w * (w * h))
    err = np.abs(ref.a_d - exact.a_d)[1:-1]
    away = (np.abs(exact.x_d) < 0.9 * A)[1:-1]
    assert err[away].max() <= 0.025 * A * w * w and err.max() <= 1.3 * A * w * w


def test_given_velocity_gives_the_acceleration():
    # v_d given, a_d not: a_d is the derivative of v_d (a velocity ramp of 0.1 m/s^2)
    t = np.linspace(0.0, 1.0, 11)
    ref = TabulatedReference(t, 0.05 * t * t, 0.1 * t).reference(DT)
    np.testing.assert_allclose(ref.v_d, 0.1 * ref.t, atol=1e-12)
    np.testing.assert_allclose(ref.a_d, 0.1, rtol=1e-9)


# ---------------------------------------------------------------------------- V29

@pytest.fixture(scope="module")
def scenario_rmse():
    return {c: summary(run(c, SHORT_PAPER, TABLE1))["rmse_mm"] for c in CONTROLLER_NAMES}


@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_v29_exports_give_the_scenario_rmse(tmp_path, controller, scenario_rmse):
    base = scenario_rmse[controller]
    for how, tab in _exports(tmp_path).items():
        rmse = summary(run(controller, tab, TABLE1))["rmse_mm"]
        assert rmse == pytest.approx(base, rel=RMSE_RTOL_V29), (how, rmse, base)


def test_v29_exports_are_within_every_controllers_bandwidth(tmp_path):
    # no false refusal: the paper scenario's exports pass every Nyquist check
    for tab in _exports(tmp_path).values():
        for cls in SETTINGS_CLASSES.values():
            check_bandwidth(tab, cls().Ts)
    check_bandwidth(paper_scenario(), min(cls().Ts for cls in SETTINGS_CLASSES.values()))
    # rows denser than the grid (10 kHz) that the grid can hold are no alias either
    fine = SHORT_PAPER.reference(1e-4)
    TabulatedReference(fine.t, fine.x_d).reference(DT)


def test_v29_sine_above_the_plant_nyquist_is_refused():
    sc = Scenario((Segment("hold", 0.1), Segment("sine", 0.1, amplitude=1e-3, frequency=0.5 / DT,
                                                 label="buzz")), name="fast")
    with pytest.raises(ScenarioError, match=r"segment 2 \('buzz'\): frequency_hz = 1000.0 .*plant grid"):
        sc.reference(DT)


def test_v29_sine_above_the_controller_nyquist_is_refused(tmp_path):
    # 60 Hz: above the MPCs' 50 Hz (T_s = 10 ms), below the linear controller's 500 Hz
    sc = Scenario((Segment("sine", 0.2, amplitude=1e-3, frequency=60.0),), name="sixty")
    with pytest.raises(ScenarioError, match=r"segment 1 \('sine 60 Hz'\).*Nyquist frequency 50 Hz"):
        check_bandwidth(sc, 0.01, "mpc2 controller")
    check_bandwidth(sc, 1e-3)
    p = tmp_path / "sixty.toml"
    p.write_text('[[segment]]\ntype = "sine"\namplitude_m = 0.001\nfrequency_hz = 60.0\n'
                 'duration_s = 0.2\n', encoding="utf-8")
    rc, out, err = run_cli(["simulate", "--controller", "mpc2", "--scenario", str(p), "--out",
                            str(tmp_path / "r.json")])
    assert rc == 2 and err.count("\n") == 1 and "segment 1" in err and "Nyquist" in err
    assert not (tmp_path / "r.json").exists()


def test_v29_library_run_refuses_a_sine_above_the_controller_nyquist():
    """sim.run / simulate check the controller's Nyquist too (it was `hpea simulate` only): the
    same 60 Hz segment as above, refused for MPC2 (T_s = 10 ms -> 50 Hz) before any step, and
    run by the linear controller (500 Hz) to completion."""
    from hpea_analysis.params import TABLE1
    from hpea_analysis.sim.loop import run

    sc = Scenario((Segment("sine", 0.2, amplitude=1e-3, frequency=60.0),), name="sixty")
    with pytest.raises(ScenarioError, match=r"segment 1 \('sine 60 Hz'\).*mpc2 controller's Nyquist frequency 50 Hz"):
        run("mpc2", sc, TABLE1)
    assert run("linear", sc, TABLE1).completed


def test_v29_csv_rows_that_alias_on_the_plant_grid_are_refused(tmp_path):
    # a 1 mm, 1.5 kHz sine at 20 kHz rows: the 2 kHz plant grid cannot hold it; the message
    # names a line of the file
    t = np.arange(0, 2001) * 5e-5
    p = tmp_path / "alias.csv"
    p.write_text(reference_csv_text(t, 1e-3 * np.sin(2 * np.pi * 1500.0 * t)), encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"alias.csv: line \d+: x_d = .*plant grid") as ei:
        load_reference_csv(p).reference(DT)
    assert f"limit {ALIAS_TOL_M:g} m" in str(ei.value)


def test_v29_csv_above_the_controller_nyquist_is_refused(tmp_path):
    # a 1 mm, 60 Hz sine at 1 kHz rows: fine for the linear controller, aliased for an MPC
    t = np.arange(0, 501) * 1e-3
    p = tmp_path / "sixty.csv"
    p.write_text(reference_csv_text(t, 1e-3 * np.sin(2 * np.pi * 60.0 * t)), encoding="utf-8")
    tab = load_reference_csv(p)
    check_bandwidth(tab, 1e-3)
    with pytest.raises(ScenarioError, match=r"line 2 to line 502: content of .* at (59|60)\.?\d* Hz.*Nyquist frequency 50 Hz"):
        check_bandwidth(tab, 0.01)
    rc, _, err = run_cli(["simulate", "--controller", "mpc3", "--reference", str(p), "--out",
                          str(tmp_path / "r.json")])
    assert rc == 2 and "line 2 to line 502" in err and not (tmp_path / "r.json").exists()
