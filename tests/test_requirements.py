"""Requirements as STL (hpea_analysis.analysis.requirements): the loader, and robustness by rtamt
against direct numpy computations on a hand-made run and on real closed loops."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from hpea_analysis.analysis.requirements import (DEFAULT_REQUIREMENTS, GATE, RequirementError,
                                                 default_requirements, load_requirements,
                                                 requirements_from_mapping, robustness,
                                                 robustness_row, signals_of)
from hpea_analysis.params import TABLE1
from hpea_analysis.sim.scenarios import Scenario, Segment, paper_scenario

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "requirements" / "hpea.toml"
#: rtamt computes in Python floats on the same samples: only the last bit may differ.
RTOL_MONITOR = 1e-12


def _req(**fields):
    base = {"name": "r", "kind": "safety", "source": "ours", "unit": "N",
            "formula": "always(abs(F_e) <= F_e_max)"}
    base.update(fields)
    return {"requirement": [base]}


def test_shipped_set_loads_and_the_package_copy_is_the_same_file():
    reqs = load_requirements(SHIPPED)
    assert {"fe_bound", "pressure_range", "end_stop_speed", "step_settle", "sine_1hz_tracking",
            "valve_tv"} <= set(reqs.names)
    assert {r.kind for r in reqs.requirements} == {"safety", "performance", "smoothness"}
    assert SHIPPED.read_bytes() == DEFAULT_REQUIREMENTS.read_bytes()
    assert default_requirements().names == reqs.names


@pytest.mark.parametrize("fields, words", [
    ({"formula": "always(abs(F_x) <= 30)"}, "unknown signal 'F_x'"),
    ({"formula": "always(abs(F_e) <= )"}, "not a valid STL formula"),
    ({"kind": "liveness"}, "kind = 'liveness'"),
    ({"colour": "red"}, "unknown field 'colour'"),
])
def test_bad_requirement_is_one_line_naming_file_and_requirement(fields, words):
    with pytest.raises(RequirementError) as exc:
        requirements_from_mapping(_req(**fields), "my.toml")
    msg = str(exc.value)
    assert msg.startswith("my.toml: requirement 'r': ") and words in msg and "\n" not in msg


def test_missing_field_is_named(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('[[requirement]]\nname = "x"\nkind = "safety"\nsource = "ours"\nunit = "N"\n')
    with pytest.raises(RequirementError, match=r"bad.toml: requirement 'x': missing field 'formula'"):
        load_requirements(f)


def _synthetic_run():
    """A hand-made run: a 40 mm step at 0.1 s with x_p = x_d (1 - exp(-(t - 0.1)/tau)), F_e a
    20 N sine, valve 1 toggling 0 <-> 1 every 10 ms, then a 1 Hz sine of 30 mm for 1.5 s."""
    dt = 0.0005
    n1, n2 = 1200, 3000  # 0.6 s of step, 1.5 s of sine
    n = n1 + n2
    t = np.arange(n) * dt
    x_d = np.where(t >= 0.1, 0.04, 0.0)
    v_d = np.zeros(n)
    a_d = np.zeros(n)
    ts = t[n1:] - t[n1]
    w = 2 * np.pi * 1.0
    x_d[n1:] = 0.04 + 0.03 * np.sin(w * ts)
    v_d[n1:] = 0.03 * w * np.cos(w * ts)
    a_d[n1:] = -0.03 * w * w * np.sin(w * ts)
    x_p = np.where(t >= 0.1, 0.04 * (1 - np.exp(-(t - 0.1) / 0.05)), 0.0)
    x_p[n1:] = x_d[n1:] - 0.004 * np.sin(w * ts + 0.3)  # a 4 mm lagging error on the sine
    u = np.zeros((n, 4))
    u[:, 0] = (np.arange(n) // 20) % 2
    seg = np.r_[np.zeros(200, int), np.ones(n1 - 200, int), np.full(n2, 2)]
    r = SimpleNamespace(dt_plant=dt, t=t, x_d=x_d, v_d=v_d, a_d=a_d, x_p=x_p,
                        v=np.gradient(x_p, dt), P_A=np.full(n, 2.0e5), P_B=np.full(n, 3.0e5),
                        F_p=np.zeros(n), F_e=20.0 * np.sin(2 * np.pi * 5 * t), u_v=u,
                        segment=seg, params=TABLE1, n_steps=n)
    return r


def test_robustness_of_a_hand_made_run_equals_a_direct_computation():
    r = _synthetic_run()
    reqs = requirements_from_mapping({"requirement": [
        {"name": "fe", "kind": "safety", "source": "ours", "unit": "N",
         "formula": "always(abs(F_e) <= F_e_max)"},
        {"name": "settle", "kind": "performance", "source": "ours", "unit": "m",
         "formula": "always(((GATE * (step_hold_s - 0.2) >= 0) and (GATE * (0.05 - last_step_m) >= 0)) "
                    "-> (abs(e) <= 0.001))"},
        {"name": "sine", "kind": "performance", "source": "ours", "unit": "m",
         "formula": "always(((GATE * (sine_s - 1.0) >= 0) and (GATE * (0.01 - abs(sine_hz - 1.0)) >= 0)) "
                    "-> (abs(e) <= 0.005))"},
        {"name": "tv", "kind": "smoothness", "source": "ours", "unit": "1/s",
         "formula": "always(tv_uv <= 60.0)"},
        {"name": "press", "kind": "safety", "source": "ours", "unit": "Pa",
         "formula": "always(P_A >= P_atm and P_B <= P_s)"},
        {"name": "stop", "kind": "safety", "source": "ours", "unit": "m/s",
         "formula": "always((GATE * (0.002 - stop_gap) >= 0) -> (abs(v) <= 0.05))"},
    ]}, "synthetic")
    rob = robustness(r, reqs)
    t, e = r.t, r.x_d - r.x_p
    # by hand: |F_e| peaks at 20 N (5 Hz sine sampled at 0.5 ms hits its crest at t = 0.05 s)
    np.testing.assert_allclose(rob["fe"], TABLE1.F_e_max - np.max(np.abs(r.F_e)), rtol=RTOL_MONITOR)
    assert rob["fe"] == pytest.approx(10.0, abs=1e-9)
    # settle: the step is held from 0.1 s to 0.6 s; active from 0.3 s: the largest error is at 0.3 s
    act = (t >= 0.1 + 0.2 - 1e-12) & (t < 0.6)
    np.testing.assert_allclose(rob["settle"], np.min(0.001 - np.abs(e[act])), rtol=RTOL_MONITOR)
    assert rob["settle"] == pytest.approx(0.001 - 0.04 * math.exp(-0.2 / 0.05), rel=1e-9)
    # sine: active 1 s after it starts (at 0.6 s); error 4 mm sin(...): margin 1 mm at the crest
    act = t >= 0.6 + 1.0 - 1e-12
    np.testing.assert_allclose(rob["sine"], np.min(0.005 - np.abs(e[act])), rtol=RTOL_MONITOR)
    assert rob["sine"] == pytest.approx(0.001, abs=2e-7)
    # valve 1 toggles every 20 samples (10 ms): 100 unit changes per second; 60 - 100 = -40
    assert rob["tv"] == pytest.approx(60.0 - 100.0, abs=1e-9)
    np.testing.assert_allclose(rob["press"], min(2.0e5 - TABLE1.P_atm, TABLE1.P_s - 3.0e5), rtol=RTOL_MONITOR)
    assert rob["stop"] == math.inf  # never within 2 mm of a stop: vacuous


def test_signals_of_a_synthetic_run_by_hand():
    s = signals_of(_synthetic_run())
    assert s["step_hold_s"][199] == -1.0 and s["step_hold_s"][200] == 0.0
    assert s["step_hold_s"][1199] == pytest.approx(999 * 0.0005)
    assert s["step_hold_s"][1200] == -1.0 and s["last_step_m"][1200] == pytest.approx(0.04)
    assert s["to_change_s"][199] == pytest.approx(0.0005) and s["to_change_s"][1000] == pytest.approx(0.1)
    # the only step is at sample 200; no step follows the sine
    assert s["to_jump_s"][0] == pytest.approx(0.1) and s["to_jump_s"][200] == math.inf
    np.testing.assert_allclose(s["sine_hz"][1200:], 1.0, rtol=1e-5)  # max|a| sampled off the crest
    np.testing.assert_allclose(s["sine_amp_m"][1200:], 0.03, rtol=1e-5)
    assert GATE * 0.0005 > 1e8


def test_real_paper_scenario_run_gives_finite_robustness():
    from hpea_analysis.sim.loop import run

    r = run("mpc3", paper_scenario())
    rob = robustness(r)
    assert set(rob) == set(default_requirements().names)
    finite = {k for k, v in rob.items() if math.isfinite(v)}
    # the paper scenario stays 100 mm away from the stops: end_stop_speed is vacuous (+inf)
    assert finite == set(rob) - {"end_stop_speed"} and rob["end_stop_speed"] == math.inf
    assert rob["fe_bound"] >= 0 and rob["pressure_range"] > 0
    assert robustness_row(r)["rob_fe_bound"] == rob["fe_bound"]


_SATURATING = Scenario((Segment("hold", 0.1), Segment("step", 0.4, to=0.05),
                        Segment("sine", 0.5, amplitude=0.03, frequency=4.0)), name="saturating")


@pytest.mark.parametrize("controller", ["mpc1", "mpc2", "mpc3", "linear", "ofmpc"])
def test_fe_bound_holds_for_every_controller(controller):
    """The loop applies commands clipped to |F_e| <= F_e_max: robustness >= 0 by construction, and
    0 exactly when F_e saturates (the 4 Hz sine of 30 mm asks more than the actuators give)."""
    from hpea_analysis.sim.loop import run

    r = run(controller, _SATURATING)
    rob = robustness(r, default_requirements().subset(["fe_bound"]))["fe_bound"]
    assert rob >= 0.0
    assert rob == pytest.approx(TABLE1.F_e_max - np.max(np.abs(r.F_e)), abs=1e-12)
