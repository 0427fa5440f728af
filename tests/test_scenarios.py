"""Scenarios (TOML) and references (CSV): semantics, sampling, validation errors."""

from __future__ import annotations

import math
import pickle
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, strategies as st

from hpea_analysis.params import HPEAInputError
from hpea_analysis.sim.scenarios import (PAPER_AMPLITUDE_M, Reference, Scenario, ScenarioError, Segment,
                                     as_reference, load_reference_csv, load_scenario, paper_scenario,
                                     scenario_from_mapping, scenario_to_toml)

ROOT = Path(__file__).resolve().parents[1]
DT = 5e-4  # plant step, Table 1

# Exact sampling: step targets and holds are copied values, so they compare with ==.
# Sine samples are numpy sin/cos of the same argument: compare to math.sin at 1e-15 relative.
RTOL_SINE = 1e-14


def test_paper_toml_is_paper_scenario():
    # scenarios/paper.toml is the data form of paper_scenario(); they must be the same object value
    assert load_scenario(ROOT / "scenarios" / "paper.toml") == paper_scenario()


def test_paper_scenario_layout():
    sc = paper_scenario()
    # durations chosen in paper_scenario: 0.5 + 3 x 1.5 + 3 + 0.5 + 2 + 0.5 = 11 s
    assert sc.duration == pytest.approx(11.0, abs=1e-12)
    kinds = [s.kind for s in sc.segments]
    assert kinds == ["hold", "step", "step", "step", "sine", "hold", "sine", "hold"]
    sines = [s for s in sc.segments if s.kind == "sine"]
    # Section 4: a 1 Hz sine, then a 4 Hz sine; 4 Hz amplitude = 0.4 x 50 mm = 20 mm
    assert [s.frequency for s in sines] == [1.0, 4.0]
    assert sines[0].amplitude == PAPER_AMPLITUDE_M
    assert sines[1].amplitude == 0.02


def test_step_applies_at_its_start_time():
    ref = paper_scenario().reference(DT)
    k = int(round(0.5 / DT))  # first step at t = 0.5 s (after the 0.5 s rest)
    assert ref.x_d[k - 1] == 0.0
    assert ref.x_d[k] == PAPER_AMPLITUDE_M
    # a step has zero velocity and acceleration (no impulse), see the module docstring
    assert ref.v_d[k] == 0.0 and ref.a_d[k] == 0.0
    assert ref.labels[ref.segment[k - 1]] == "rest"
    assert ref.labels[ref.segment[k]] == "step +A"


def test_sine_values_and_exact_derivatives():
    seg = Segment("sine", 1.0, amplitude=0.03, frequency=2.0)
    sc = Scenario((Segment("step", 0.2, to=0.01), seg))
    ref = sc.reference(DT)
    w = 2 * math.pi * 2.0
    for t in (0.2, 0.3137, 0.75, 1.1995):
        k = int(round(t / DT))
        tau = k * DT - 0.2
        # hand evaluation: level 0.01 m (the step), x = level + A sin(w tau)
        np.testing.assert_allclose(ref.x_d[k], 0.01 + 0.03 * math.sin(w * tau), rtol=RTOL_SINE)
        np.testing.assert_allclose(ref.v_d[k], 0.03 * w * math.cos(w * tau), rtol=RTOL_SINE, atol=1e-15)
        np.testing.assert_allclose(ref.a_d[k], -0.03 * w * w * math.sin(w * tau), rtol=RTOL_SINE, atol=1e-13)


def test_sine_derivatives_match_finite_differences():
    ref = Scenario((Segment("sine", 1.0, amplitude=0.02, frequency=4.0),)).reference(DT)
    w = 2 * math.pi * 4.0
    fd = (ref.x_d[2:] - ref.x_d[:-2]) / (2 * DT)
    # central-difference truncation error <= A w^3 dt^2 / 6
    tol = 0.02 * w ** 3 * DT ** 2 / 6
    np.testing.assert_allclose(fd[:-1], ref.v_d[1:-2], atol=tol)


def test_hold_keeps_the_end_of_a_partial_sine():
    # a quarter cycle of a 1 Hz sine ends at level + A; the hold must keep that value
    sc = Scenario((Segment("sine", 0.25, amplitude=0.04, frequency=1.0), Segment("hold", 0.5)))
    ref = sc.reference(DT)
    k = int(round(0.5 / DT))
    np.testing.assert_allclose(ref.x_d[k], 0.04, rtol=1e-12)
    assert ref.v_d[k] == 0.0


def test_scaled_paper_scenario_equals_paper_scenario_at_that_amplitude():
    a = paper_scenario(0.025).reference(DT)
    b = paper_scenario().scaled(0.5).reference(DT)
    # scaling multiplies every position by 0.5: same numbers within a few ulps
    np.testing.assert_allclose(a.x_d, b.x_d, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(a.v_d, b.v_d, rtol=1e-12, atol=1e-15)


def test_toml_round_trip():
    sc = paper_scenario(0.037)
    back = scenario_from_mapping(tomllib.loads(scenario_to_toml(sc)))
    assert back == sc


def test_window_holds_the_end():
    ref = Scenario((Segment("sine", 0.01, amplitude=0.01, frequency=10.0),)).reference(DT)
    n = ref.n_samples
    x, v, a = ref.window(n - 2, 3, 4)
    # index n-2 inside; n+1, n+4, n+7 beyond the end: last position, zero velocity/acceleration
    assert x[0] == ref.x_d[n - 2] and v[0] == ref.v_d[n - 2]
    assert np.all(x[1:] == ref.x_d[-1]) and np.all(v[1:] == 0.0) and np.all(a[1:] == 0.0)


def test_reference_pickles():
    ref = paper_scenario().reference(DT)
    back = pickle.loads(pickle.dumps(ref))
    np.testing.assert_array_equal(back.x_d, ref.x_d)


# ---------------------------------------------------------------------------- property

_seg = st.one_of(
    st.builds(lambda d, to: Segment("step", d, to=to), st.floats(0.001, 0.3), st.floats(-0.1, 0.1)),
    st.builds(lambda d: Segment("hold", d), st.floats(0.001, 0.3)),
    st.builds(lambda d, a, f: Segment("sine", d, amplitude=a, frequency=f),
              st.floats(0.001, 0.3), st.floats(-0.05, 0.05), st.floats(0.1, 8.0)),
)


@given(st.lists(_seg, min_size=1, max_size=6), st.floats(-0.05, 0.05))
def test_property_reference_is_continuous_except_at_steps(segs, start):
    sc = Scenario(tuple(segs), start)
    ref = sc.reference(DT)
    jumps = np.abs(np.diff(ref.x_d))
    # between samples a continuous reference moves at most max|v_d| dt (+ the curvature term
    # max|a_d| dt^2 / 2); the only larger jumps are at the first sample of a step segment
    bound = np.max(np.abs(ref.v_d)) * DT + np.max(np.abs(ref.a_d)) * DT ** 2 + 1e-12
    big = np.flatnonzero(jumps > bound) + 1
    for k in big:
        seg = sc.segments[ref.segment[k]]
        assert seg.kind == "step" and ref.segment[k] != ref.segment[k - 1]
    assert np.all(np.isfinite(ref.x_d))
    assert ref.n_samples == int(round(sc.duration / DT)) + 1


# ---------------------------------------------------------------------------- bad scenarios

def _write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


_GOOD_SEG = '[[segment]]\ntype = "step"\nto_m = 0.01\nduration_s = 1.0\n'


@pytest.mark.parametrize("text, needle", [
    ('[[segment]]\ntype = "ramp"\nduration_s = 1.0\n', "unknown segment type 'ramp'"),
    ('[[segment]]\ntype = "hold"\nduration_s = -1.0\n', "duration_s = -1.0"),
    ('[[segment]]\ntype = "hold"\nduration_s = 0.0\n', "duration_s = 0.0"),
    ('[[segment]]\ntype = "step"\nto_m = nan\nduration_s = 1.0\n', "to_m = nan"),
    ('[[segment]]\ntype = "step"\nto_m = inf\nduration_s = 1.0\n', "to_m = inf"),
    ('[[segment]]\ntype = "sine"\namplitude_m = 0.01\nfrequency_hz = 0.0\nduration_s = 1.0\n',
     "frequency_hz = 0.0"),
    ('[[segment]]\ntype = "sine"\namplitude_m = 0.01\nduration_s = 1.0\n', "missing 'frequency_hz'"),
    ('[[segment]]\ntype = "step"\nto_m = "far"\nduration_s = 1.0\n', "to_m = 'far'"),
    ('[[segment]]\ntype = "step"\nto_m = true\nduration_s = 1.0\n', "to_m = True"),
    ('[[segment]]\nto_m = 0.01\nduration_s = 1.0\n', "missing 'type'"),
    ('[[segment]]\ntype = "step"\nto_m = 0.01\nduration_s = 1.0\nspeed = 3\n', "unknown key 'speed'"),
    ('name = "x"\n', "no [[segment]]"),
    ('segment = []\n', "non-empty"),
    ('start_m = nan\n' + _GOOD_SEG, "start_m = nan"),
    ('colour = "red"\n' + _GOOD_SEG, "unknown key 'colour'"),
    ('[[segment]\ntype = "hold"\n', "not valid TOML"),
])
def test_bad_scenario_file_names_the_problem(tmp_path, text, needle):
    p = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    assert needle in str(ei.value)
    assert isinstance(ei.value, HPEAInputError)  # the CLI maps it to exit 2


def test_bad_scenario_names_the_segment(tmp_path):
    p = _write(tmp_path, _GOOD_SEG + '[[segment]]\ntype = "hold"\nduration_s = -2\n')
    with pytest.raises(ScenarioError, match=r"segment 2 \(hold\): duration_s = -2"):
        load_scenario(p)


def test_missing_scenario_file(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read scenario file"):
        load_scenario(tmp_path / "nope.toml")


def test_in_memory_segment_validation():
    with pytest.raises(ScenarioError, match="duration = -1"):
        Segment("hold", -1.0)
    with pytest.raises(ScenarioError, match="unknown segment type"):
        Segment("ramp", 1.0)
    with pytest.raises(ScenarioError, match="no segments"):
        Scenario(())


# ---------------------------------------------------------------------------- CSV

def test_csv_ramp_derivatives_are_exact(tmp_path):
    t = np.linspace(0, 1, 11)
    lines = ["t,x_d"] + [f"{float(a)!r},{0.02 * float(a)!r}" for a in t]
    p = _write(tmp_path, "\n".join(lines) + "\n", "r.csv")
    tab = load_reference_csv(p)
    ref = tab.reference(DT)
    # a ramp of 0.02 m/s: second-order differences are exact for a linear function
    np.testing.assert_allclose(ref.v_d, 0.02, rtol=1e-9)
    np.testing.assert_allclose(ref.a_d, 0.0, atol=1e-9)
    # linear interpolation of a ramp is the ramp
    np.testing.assert_allclose(ref.x_d, 0.02 * ref.t, rtol=1e-12, atol=1e-15)
    assert ref.n_samples == 2001


def test_csv_given_velocity_is_used(tmp_path):
    p = _write(tmp_path, "# comment line\nt,x_d,v_d\n0,0,5\n0.5,0,5\n1,0,5\n", "r.csv")
    ref = load_reference_csv(p).reference(DT)
    assert np.all(ref.v_d == 5.0)  # given column, not the derivative of x_d (which is 0)


@pytest.mark.parametrize("text, needle", [
    ("", "empty file"),
    ("t,x_d\n", "no data rows"),
    ("t,x_d\n0,0\n", "at least two data rows"),
    ("t,x_d\n0,0\n0.2,0.01\n0.1,0.02\n", "line 4: time not strictly increasing (t = 0.1 s after t = 0.2 s)"),
    ("t,x_d\n0,0\n0,0.01\n", "line 3: time not strictly increasing"),
    ("t,x_d\n0,0\n0.1,nan\n", "line 3: column 'x_d' = 'nan' is not finite"),
    ("t,x_d\n0,0\n0.1,inf\n", "is not finite"),
    ("t,x_d\n0,0\n0.1,abc\n", "line 3: column 'x_d' = 'abc' is not a number"),
    ("t,x\n0,0\n0.1,0\n", "unknown column 'x'"),
    ("t\n0\n0.1\n", "missing column 'x_d'"),
    ("t,x_d\n0.5,0\n1,0\n", "must start at t = 0"),
    ("t,x_d\n0,0\n0.1\n", "line 3: 1 values for 2 columns"),
    ("t,x_d,x_d\n0,0,0\n0.1,0,0\n", "duplicate column"),
])
def test_bad_csv_names_the_problem(tmp_path, text, needle):
    p = _write(tmp_path, text, "r.csv")
    with pytest.raises(ScenarioError) as ei:
        load_reference_csv(p)
    assert needle in str(ei.value)


def test_reference_rejects_nan_arrays():
    with pytest.raises(ScenarioError, match="x_d is not finite at sample 1"):
        Reference(DT, np.array([0.0, np.nan]), np.zeros(2), np.zeros(2), np.zeros(2, int), ("a",))


def test_as_reference_type_error():
    with pytest.raises(ScenarioError, match="expected a Scenario"):
        as_reference("paper", DT)


def test_rest_position_is_the_start_before_a_first_step():
    # a scenario that opens with a step: the plant rests at `start` (-10 mm), x_d(0) is the target
    ref = Scenario((Segment("step", 0.1, to=0.02),), start=-0.01).reference(DT)
    assert ref.rest_position == -0.01 and ref.x_d[0] == 0.02
    assert ref.max_abs_position() == 0.02
    # a CSV rests at its first x_d
    tab = Reference(DT, np.array([0.03, 0.03]), np.zeros(2), np.zeros(2), np.zeros(2, int), ("r",))
    assert tab.rest_position == 0.03
