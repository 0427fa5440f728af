"""The linear two-loop controller (26)-(27)."""

from __future__ import annotations

import pickle

import numpy as np
import sympy as sp
from hypothesis import given, strategies as st

from hpea_analysis.model import symbolic as S
from hpea_analysis.control.base import Observation
from hpea_analysis.control.linear_pd import LinearPD, a_pd, linear_laws, v_pd, x_pd
from hpea_analysis.params import TABLE1
from hpea_analysis.sim.scenarios import Scenario, Segment
from hpea_analysis.control.settings import LinearPDSettings
from hpea_analysis.sim.loop import run

# The law is a few multiplications and additions in double precision: 1e-12 relative.
RTOL_LAW = 1e-12


def _obs(x_p, v, x_d, v_d, a_d):
    return Observation(t=0.0, x_p=x_p, v=v, P_A=3e5, P_B=3e5, F_p=0.0, x_d=np.array([x_d]),
                       v_d=np.array([v_d]), a_d=np.array([a_d]))


def test_law_matches_hand_calculation():
    # Hand calculation of (26)-(27) with Table 1 gains, m_L = 10 kg, C_v_hat = 0.8 * 44.4 = 35.52:
    # e = 0.03 - 0.01 = 0.02 m, de = 0.1 - 0.2 = -0.1 m/s
    # F_pd = 10*2 + 35.52*0.2 + 2000*0.02 + 30*(-0.1) = 20 + 7.104 + 40 - 3 = 64.104 N
    # F_e  = 500*0.02 + 50*(-0.1) = 10 - 5 = 5 N
    c = LinearPD(TABLE1)
    F_pd, F_e = c.law(0.01, 0.2, 0.03, 0.1, 2.0)
    np.testing.assert_allclose(F_pd, 64.104, rtol=RTOL_LAW)
    np.testing.assert_allclose(F_e, 5.0, rtol=RTOL_LAW)
    cmd = c.step(_obs(0.01, 0.2, 0.03, 0.1, 2.0))
    assert cmd.kind == "force" and cmd.status == "n/a" and cmd.fallback == ""
    np.testing.assert_allclose(cmd.u, [64.104, 5.0], rtol=RTOL_LAW)
    assert cmd.info.saturated is False


def test_symbolic_law_structure():
    # (26) is linear in the errors with gains K_Pc, K_Dc and feedforward m_L_hat a_d + C_v_hat v
    F_pd, F_e = linear_laws()
    assert sp.simplify(sp.diff(F_pd, x_pd) - S.P["K_Pc"]) == 0
    assert sp.simplify(sp.diff(F_pd, a_pd) - S.m_hat) == 0
    assert sp.simplify(sp.diff(F_pd, S.v) - (S.Cv_hat - S.P["K_Dc"])) == 0
    assert sp.simplify(sp.diff(F_e, v_pd) - S.P["K_Dm"]) == 0
    assert sp.simplify(sp.diff(F_e, a_pd)) == 0  # (27) has no feedforward


def test_saturation_at_actuator_limits():
    c = LinearPD(TABLE1)
    cmd = c.step(_obs(-0.1, 0.0, 0.1, 0.0, 0.0))  # 0.2 m error: 400 N and 100 N demanded
    # F_p_max = (P_s - P_atm) A_A = 303000 * 4.909e-4 = 148.7427 N; F_e_max = 30 N (Section 4)
    np.testing.assert_allclose(cmd.u, [303000 * 4.909e-4, 30.0], rtol=RTOL_LAW)
    assert cmd.info.saturated is True
    np.testing.assert_allclose(cmd.info.F_pd_unsat, 400.0, rtol=RTOL_LAW)
    cmd = c.step(_obs(0.1, 0.0, -0.1, 0.0, 0.0))
    # F_p_min = -(P_s - P_atm) A_B = -303000 * 4.123e-4 = -124.9269 N
    np.testing.assert_allclose(cmd.u, [-303000 * 4.123e-4, -30.0], rtol=RTOL_LAW)


def test_unsaturated_option_returns_the_raw_law():
    c = LinearPD(TABLE1, saturate=False)
    cmd = c.step(_obs(-0.1, 0.0, 0.1, 0.0, 0.0))
    np.testing.assert_allclose(cmd.u, [400.0, 100.0], rtol=RTOL_LAW)
    assert cmd.info.saturated is True


@given(st.floats(-0.15, 0.15), st.floats(-2, 2), st.floats(-0.15, 0.15), st.floats(-2, 2),
       st.floats(-50, 50))
def test_property_command_is_the_clipped_law(x_p, v, x_d, v_d, a_d):
    c = _CTRL
    cmd = c.step(_obs(x_p, v, x_d, v_d, a_d))
    raw = np.array(c.law(x_p, v, x_d, v_d, a_d))
    np.testing.assert_array_equal(cmd.u, np.clip(raw, c.lower, c.upper))
    assert np.all(cmd.u >= c.lower) and np.all(cmd.u <= c.upper)


_CTRL = LinearPD(TABLE1)


def test_pickle_round_trip():
    c = pickle.loads(pickle.dumps(LinearPD(TABLE1, Ts=0.002)))
    assert c.Ts == 0.002
    np.testing.assert_allclose(c.law(0.01, 0.2, 0.03, 0.1, 2.0), (64.104, 5.0), rtol=RTOL_LAW)


def test_mass_feedforward_uses_the_model_mass():
    # m_L_hat_factor = 1.1: feedforward 11 kg * 2 m/s^2 = 22 N, no error terms
    c = LinearPD(TABLE1, LinearPDSettings(m_L_hat_factor=1.1))
    F_pd, _ = c.law(0.0, 0.0, 0.0, 0.0, 2.0)
    np.testing.assert_allclose(F_pd, 22.0, rtol=RTOL_LAW)


def test_closed_loop_stiction_band():
    """After a step the load sticks where the total force is inside the static friction band:
    with v = 0 the laws give F_pd = K_Pc e and F_e = K_Pm e, so |K_Pm e + F_p| <= F_sf, i.e.
    |e| <= (F_sf + |F_p - F_pd|) / (K_Pc + K_Pm) with F_p the measured pneumatic force."""
    sc = Scenario((Segment("hold", 0.1), Segment("step", 1.4, to=0.03)))
    r = run("linear", sc, TABLE1)
    k = len(r.t) - 1
    p = TABLE1
    assert r.v[k] == 0.0  # stuck (exact zero: the plant's stick state)
    e = r.x_d[k] - r.x_p[k]
    s = LinearPDSettings()
    bound = (p.F_sf + abs(r.F_p[k] - r.F_pd[k])) / (s.K_Pc + s.K_Pm)
    assert abs(e) <= bound
    # the stuck force balance itself, the plant's stick condition |F_p + F_e| <= F_sf
    assert abs(r.F_p[k] + r.F_e[k]) <= p.F_sf
