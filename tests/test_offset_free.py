"""The offset-free MPC ("ofmpc", hpea_analysis/control/offset_free.py): the Kalman gain, the
registry entry, zero offset under a constant unmodelled force, and its RMSE against MPC3.

Its constraint-handling properties (V6-V10 as for MPC3) are in tests/test_offset_free_properties.py.
"""

from __future__ import annotations

import dataclasses
import math
import pickle

import numpy as np
import pytest

from hpea_analysis.analysis.metrics import summary
from hpea_analysis.constants import CONTROLLER_NAMES, MPC_NAMES
from hpea_analysis.control import registry as REG
from hpea_analysis.control.base import Observation
from hpea_analysis.control.mpc import MPCSettingsError, build_mpc, soft_state_bounds
from hpea_analysis.control.offset_free import (LABEL, NAME, OffsetFreeMPC, augmented_model, build_ofmpc,
                                               kalman_gain)
from hpea_analysis.control.config import config_from_mapping
from hpea_analysis.control.settings import OFMPCSettings, SETTINGS_CLASSES, model_for
from hpea_analysis.params import TABLE1, ParameterError
from hpea_analysis.sim.loop import run
from hpea_analysis.sim.scenarios import Scenario, Segment, paper_scenario

P = TABLE1
GOLDEN_RATIO = (1.0 + math.sqrt(5.0)) / 2.0


# ---------------------------------------------------------------------------- the gain

@pytest.mark.parametrize("q, r, P_expected", [
    (1.0, 1.0, GOLDEN_RATIO),          # P^2 - P - 1 = 0
    (2.0, 1.0, 1.0 + math.sqrt(3.0)),  # P^2 - 2P - 2 = 0
])
def test_kalman_gain_of_a_scalar_random_walk(q, r, P_expected):
    """x+ = x + w, y = x + v: the Riccati equation reads P = P - P^2/(P + r) + q, i.e.
    P^2 - q P - q r = 0, so P = (q + sqrt(q^2 + 4 q r)) / 2 and M = P / (P + r), by hand:
    q = r = 1 gives P = golden ratio, M = 1/golden ratio = 0.618...; q = 2, r = 1 gives
    P = 1 + sqrt(3), M = sqrt(3) - 1."""
    M, Pm = kalman_gain([[1.0]], [[1.0]], [[q]], [[r]])
    assert Pm[0, 0] == pytest.approx(P_expected, rel=1e-12)
    assert M[0, 0] == pytest.approx(P_expected / (P_expected + r), rel=1e-12)
    if q == r == 1.0:
        assert M[0, 0] == pytest.approx(1.0 / GOLDEN_RATIO, rel=1e-12)


def test_kalman_gain_refuses_an_undetectable_disturbance():
    """A noise-driven integrator the measurement never sees has no stabilizing filter."""
    with pytest.raises(MPCSettingsError, match="Kalman filter"):
        kalman_gain(np.eye(2), [[1.0, 0.0]], np.eye(2), [[1.0]])


def test_controller_gain_solves_the_riccati_equation_and_is_stable():
    """The controller's M, P satisfy the DARE they come from (residual relative to |P|) and
    the estimator error dynamics (I - M C) A are stable."""
    m = build_ofmpc(P)
    A, C = m._A, m._Cm
    us = m.user_settings
    W = np.diag(np.array([0.0, us.sigma_v, us.sigma_Fp, us.sigma_dv, us.sigma_dp]) ** 2)
    V = np.diag(np.array([us.sigma_x, us.sigma_F]) ** 2)
    Pm = m.covariance
    S = C @ Pm @ C.T + V
    res = A @ Pm @ A.T - A @ Pm @ C.T @ np.linalg.solve(S, C @ Pm @ A.T) + W - Pm
    assert np.max(np.abs(res)) <= 1e-9 * np.max(np.abs(Pm))
    np.testing.assert_allclose(m.gain, Pm @ C.T @ np.linalg.inv(S), rtol=1e-9, atol=1e-15)
    assert np.max(np.abs(np.linalg.eigvals((np.eye(5) - m.gain @ C) @ A))) < 1.0


def test_filter_recovers_a_constant_force_on_its_own_model():
    """The filter on data of its own model with a constant force d_v = 7 N on the load and a
    pneumatic offset d_p = -3 N (inputs held): the estimate converges to the injected values
    (the expected values), and to the true velocity."""
    m = build_ofmpc(P)
    A, B = m.model.A, m.model.B
    x = np.array([0.01, 0.0, 5.0, 7.0, -3.0])
    u = np.array([-4.0, 2.0])
    m.reset(u_prev=u)
    for k in range(3000):
        obs = Observation.from_state(P, (x[0], x[1], P.P_atm, P.P_atm), np.full(m.horizon + 1, 0.0),
                                     F_p=x[2])
        m._estimate(obs)
        x = A @ x + B @ u
    est = m.estimate
    assert est[3] == pytest.approx(7.0, abs=1e-6) and est[4] == pytest.approx(-3.0, abs=1e-6)
    assert est[1] == pytest.approx(x[1], abs=1e-9)
    assert m.observer_counters == {"fused": 3000, "not_fused": 0}


def test_augmented_model_is_mpc3s_with_integrators():
    """The first three states are MPC3's (A7)-(A9) under Euler; d_v enters as F_e does, d_p
    as F_p,d does; both disturbances are integrators."""
    base = model_for("mpc3", P)
    aug = augmented_model(base)
    np.testing.assert_array_equal(aug.A[:3, :3], base.A)
    np.testing.assert_array_equal(aug.A[:3, 3], base.B[:, 1])
    np.testing.assert_array_equal(aug.A[:3, 4], base.B[:, 0])
    np.testing.assert_array_equal(aug.A[3:, :], [[0, 0, 0, 1, 0], [0, 0, 0, 0, 1]])
    np.testing.assert_array_equal(aug.B[:3], base.B)
    np.testing.assert_array_equal(aug.B[3:], 0.0)
    assert aug.state_names == ("x_p", "v", "F_p", "d_v", "d_p")


# ---------------------------------------------------------------------------- targets and QP

def test_targets_at_rest_hold_the_disturbance_with_the_least_r1_split():
    """Constant reference (v_d = a_d = 0), estimate d_v = -12 N, d_p = 2 N: the model's steady
    input gives F_p,d + d_p + F_e = 12 N with F_e / F_p = R1_p / R1_e = 0.1/0.5 (least
    |u_s|_R1^2), so F_p = 10 N, F_e = 2 N, F_p,d = 8 N at every step."""
    m = build_ofmpc(P)
    obs = Observation.from_state(P, (0.0, 0.0, P.P_atm, P.P_atm), np.full(m.horizon + 1, 0.01))
    U = m.targets(obs, [0.0, 0.0, 0.0, -12.0, 2.0]).reshape(m.horizon, 2)
    np.testing.assert_allclose(U, np.tile([8.0, 2.0], (m.horizon, 1)), rtol=1e-12)


def test_qp_is_mpc3s_except_for_its_linear_term():
    """The offset-free QP has MPC3's Hessian, bounds and rows; with zero disturbances, zero
    targets and the same state its answer equals MPC3's with R1 on the absolute input."""
    m, m3 = build_ofmpc(P), build_mpc("mpc3", P)
    np.testing.assert_array_equal(m.qp.H, m3.qp.H)
    np.testing.assert_array_equal(m.qp.x_l, m3.qp.x_l)
    np.testing.assert_array_equal(m.qp.x_u, m3.qp.x_u)
    x3 = np.array([0.01, 0.05, 3.0])
    r = np.full(m.horizon, 0.02)
    up = np.array([1.0, -0.5])
    theta_state = np.concatenate((x3, [0.0, 0.0], np.zeros(2 * m.horizon)))
    a, b = m.solve_qp(theta_state, r, up), m3.solve_qp(x3, r, up)
    assert a.ok and b.ok
    np.testing.assert_allclose(a.u_plan, b.u_plan, atol=1e-6 * 150)


def test_zero_cost_at_the_target_is_the_answer():
    """At x_p = r, v = 0, F_p = F_p,s with the previous input the target, the target plan makes
    every term of J zero: the QP returns it (the steady state of the offset-free argument)."""
    m = build_ofmpc(P)
    r = 0.03
    obs = Observation.from_state(P, (r, 0.0, P.P_atm, P.P_atm), np.full(m.horizon + 1, r))
    x_est = np.array([r, 0.0, 10.0, -12.0, 2.0])
    th = m.theta_state(obs, x_est)
    U_s = th[5:].reshape(m.horizon, 2)
    sol = m.solve_qp(th, m.reference_stack(obs)[0], U_s[0])
    assert sol.ok
    np.testing.assert_allclose(sol.u_plan, U_s, atol=1e-6 * np.max(m.qp.scale))


# ---------------------------------------------------------------------------- registry

def test_registered_apart_from_the_papers_controllers():
    """Registered and built by name, but not one of the paper's four (Table 2, the report)."""
    assert NAME == "ofmpc" and LABEL == "Offset-free MPC (ours)"
    assert NAME not in CONTROLLER_NAMES and NAME not in MPC_NAMES and NAME not in SETTINGS_CLASSES
    assert NAME in REG.registered_names() and NAME in REG.OWN_CONTROLLERS
    assert REG.registered_names()[:4] == CONTROLLER_NAMES
    c = REG.build(NAME, P)
    assert isinstance(c, OffsetFreeMPC) and c.name == NAME and c.kind == "force"
    assert not c.command_space.has_rate_bounds and c.horizon == 15 and c.Ts == 0.01
    assert REG.settings_classes()[NAME] is OFMPCSettings
    with pytest.raises(ParameterError, match="built in"):
        REG.unregister(NAME)
    with pytest.raises(ParameterError, match="settings must be OFMPCSettings"):
        REG.build(NAME, P, SETTINGS_CLASSES["mpc3"]())


def test_settings_table_and_defaults_are_mpc3s():
    """[ofmpc] is read from a parameter file; the defaults share MPC3's Table 1 tuning."""
    cfg = config_from_mapping({"ofmpc": {"sigma_dv": 2.0, "N_p": 10}}, classes=REG.settings_classes())
    s = cfg.settings_for(NAME)
    assert s.sigma_dv == 2.0 and s.N_p == 10
    assert OFMPCSettings().mpc3_settings() == SETTINGS_CLASSES["mpc3"]()
    with pytest.raises(ParameterError, match=r"\[ofmpc\] target"):
        OFMPCSettings(target="dynamic")
    with pytest.raises(ParameterError, match=r"\[ofmpc\] sigma_x"):
        OFMPCSettings(sigma_x=0.0)


def test_pickles_as_its_recipe():
    m = build_ofmpc(P, OFMPCSettings(sigma_dv=2.0), edit=soft_state_bounds(P))
    m2 = pickle.loads(pickle.dumps(m))
    assert isinstance(m2, OffsetFreeMPC) and m2.user_settings.sigma_dv == 2.0
    assert m2.settings.x_min == m.settings.x_min and m2.qp.slack_states == m.qp.slack_states


def test_a_nonfinite_measurement_is_not_fused_and_falls_back():
    """A NaN position: the filter keeps its prediction (counted), the sample is MPC3's
    non-finite observation (QP not solved, fallback, counted); the next finite sample solves."""
    m = build_ofmpc(P)
    m.reset()
    xd = np.full(m.horizon + 1, 0.01)
    ok = m.step(Observation.from_state(P, (0.0, 0.0, P.P_atm, P.P_atm), xd))
    bad = m.step(dataclasses.replace(Observation.from_state(P, (0.0, 0.0, P.P_atm, P.P_atm), xd), x_p=math.nan))
    assert ok.status == "solved"
    assert bad.status == "nonfinite_observation" and bad.fallback in ("shifted_plan", "hold")
    assert np.all(np.isfinite(bad.u)) and np.all(np.isfinite(m.estimate))
    assert m.observer_counters == {"fused": 1, "not_fused": 1}
    assert m.counters["nonfinite_observations"] == 1
    assert m.step(Observation.from_state(P, (0.0, 0.0, P.P_atm, P.P_atm), xd)).status == "solved"


# ---------------------------------------------------------------------------- closed loop

class ForceBias:
    """A constant force the controller does not know: the actuator delivers F_e + ``bias``
    (on the load, the same as a constant external force of ``bias`` N)."""

    def __init__(self, ctrl, bias: float):
        self.ctrl, self.bias = ctrl, bias
        self.name, self.Ts, self.horizon = ctrl.name, ctrl.Ts, ctrl.horizon
        self.command_space = ctrl.command_space

    @property
    def previous_input(self):
        return self.ctrl.previous_input

    def reset(self):
        self.ctrl.reset()

    def stats(self):
        return self.ctrl.stats()

    def step(self, obs):
        cmd = self.ctrl.step(obs)
        u = np.array(cmd.u, float)
        u[1] += self.bias
        return dataclasses.replace(cmd, u=u)


def test_zero_steady_state_offset_under_a_constant_unmodelled_force():
    """A 20 mm step held 4 s on the Table 1 plant without Coulomb/static friction (so a
    steady state exists; with them the load sticks, see the next test) and an unmodelled
    constant force of 8 N: the offset-free MPC's mean error over the last second is the
    reference's, zero, within 30 um (the measured residual is a ~20 um wobble of the pressure
    loop around it; 0.15 % of the step); MPC3 under the same force settles 3.5 mm short (the
    force is there, and matters)."""
    p = P.replace(F_sf=0.0, F_kf=0.0)
    sc = Scenario((Segment("hold", 0.1), Segment("step", 4.0, to=0.02)), name="step 20 mm")
    last = int(round(1.0 / p.dt_plant))
    res = {}
    for name in ("ofmpc", "mpc3"):
        r = run(ForceBias(REG.build(name, p), 8.0), sc, p)
        assert r.completed and r.counters["solver_failures"] == 0 and r.counters["fallbacks"] == 0
        assert r.counters["bound_violations"] == 0
        res[name] = float(np.mean((r.x_d - r.x_p)[-last:]))
    assert abs(res["ofmpc"]) <= 30e-6
    assert abs(res["mpc3"]) >= 1e-3


def test_static_friction_offset_is_reduced():
    """On the Table 1 plant (static friction 18 N) the load sticks after a 20 mm step: MPC3
    stays 5.4 mm short (measured); the offset-free MPC's integrating estimate pushes the load
    through, it slips and sticks again (stick-slip, the remaining limit, module docstring). Mean
    |error| over the last 2 s (longer than a measured hunting period, ~1.5 s): at most a fifth
    of MPC3's (measured 0.68 mm against 5.37 mm)."""
    sc = Scenario((Segment("hold", 0.1), Segment("step", 4.0, to=0.02)), name="step 20 mm")
    last = int(round(2.0 / P.dt_plant))
    e = {}
    for n in ("ofmpc", "mpc3"):
        r = run(n, sc, P)
        assert r.completed and r.counters["solver_failures"] == 0 and r.counters["fallbacks"] == 0
        e[n] = float(np.mean(np.abs(r.x_d - r.x_p)[-last:]))
    assert e["mpc3"] >= 4e-3
    assert e["ofmpc"] <= 0.2 * e["mpc3"]


def test_rmse_on_the_paper_scenario_is_30_percent_below_mpc3():
    """Issue 16 section 3's goal, measured in the same test: on the paper scenario with the
    paper's (Table 1) tuning the offset-free MPC's RMSE is at most 0.7 x MPC3's, with no solver
    failure, fallback or bound violation in either run."""
    out = {}
    for name in ("mpc3", "ofmpc"):
        r = run(name, paper_scenario(), P)
        assert r.completed
        s = summary(r)
        for k in ("solver_failures", "fallbacks", "bound_violations"):
            assert s[k] == 0, (name, k, s[k])
        out[name] = s["rmse_mm"]
    assert out["ofmpc"] <= 0.7 * out["mpc3"], out


def test_tuning_search_space_is_mpc3s_and_the_filter_speed():
    """``hpea tune`` reads the declared space: MPC3's dimensions (the same names and ranges,
    from MPC3Settings.tunable) and sigma_dv."""
    from hpea_analysis.study.tune_spec import search_space

    ours = {d.name: (d.lower, d.upper, d.scale) for d in search_space(NAME, OFMPCSettings)}
    mpc3 = {d.name: (d.lower, d.upper, d.scale) for d in search_space("mpc3", SETTINGS_CLASSES["mpc3"])}
    assert {k: v for k, v in ours.items() if k != "sigma_dv"} == mpc3
    assert ours["sigma_dv"] == (0.05, 20.0, "log")


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("fld, index", [("x_p", None), ("F_p", None), ("x_d", 3), ("v_d", 0), ("a_d", 15),
                                        ("v", None), ("P_A", None), ("P_B", None)])
def test_bad_observation_fields(fld, index, value):
    """Each observation field the controller reads (x_p, F_p, the x_d / v_d / a_d previews)
    made non-finite: the QP is not solved, the sample is a counted non-finite observation with
    a fallback, the command finite and within bounds, the filter's estimate finite. The fields
    it does not read (v is estimated; the pressures enter through F_p): the sample solves."""
    from hpea_analysis.verification.draws import bad_observation

    m = build_ofmpc(P)
    m.reset()
    xd = np.linspace(0.0, 0.01, m.horizon + 1)
    good = Observation.from_state(P, (0.0, 0.0, P.P_atm, P.P_atm), xd, v_d=np.full(m.horizon + 1, 0.1))
    assert m.step(good).status == "solved"
    cmd = m.step(bad_observation(good, fld, value, index))
    lo, hi = m.command_space.lower, m.command_space.upper
    assert np.all(np.isfinite(cmd.u)) and np.all(cmd.u >= lo) and np.all(cmd.u <= hi)
    assert np.all(np.isfinite(m.estimate))
    if fld in ("v", "P_A", "P_B"):
        assert cmd.status == "solved" and m.counters["nonfinite_observations"] == 0
    else:
        assert cmd.status == "nonfinite_observation" and cmd.fallback in ("shifted_plan", "hold")
        assert m.counters["nonfinite_observations"] == 1 and m.counters["solved"] == 1
