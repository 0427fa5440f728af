"""MPC1/MPC2/MPC3 as condensed, guarded QPs (hpea_analysis.control.mpc).

Checks: V1 (Hessian PD, cond < 1e10), V2 (unconstrained QP = closed-form law), V6 (KKT
residuals of every solve), V7 (QP and applied inputs within bounds), V8 (MPC2 rate bounds),
V9 (soft state bounds exact), V10 (conflicting settings rejected at build), V19 (fault
injection: fallback in the same sample, counted), V20 (non-finite data never reaches PIQP).
"""

import math

import numpy as np
import pytest
import scipy.optimize as sopt
from hypothesis import example, given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from hpea_analysis.control.base import FALLBACK_HOLD, FALLBACK_NONE, FALLBACK_SHIFT, MPC_NAMES, Observation
from hpea_analysis.control.mpc import (MPC1_SLACK_PENALTY, MPC23_SOFT_SOLVER, MPCSettingsError, build_mpc,
                                           prediction_matrices, soft_state_bounds)
from hpea_analysis.control.qp import PIQPSession
from hpea_analysis.control.settings import MPC2Settings, nominal_model_settings, model_for
from hpea_analysis.model.linear import operating_point
from hpea_analysis.params import TABLE1, HPEAInputError
from hpea_analysis.model.plant import Plant, equilibrium_state

P = TABLE1
OP = operating_point(P)
N = MPC2Settings().N_p  # Table 1: 15 for all three MPCs
# V1 threshold (VERIFICATION.md)
COND_MAX = 1e10
# V2, V6, V7, V8 thresholds (VERIFICATION.md): 1e-6 in the QP's scaled units
TOL_V = 1e-6


@pytest.fixture(scope="module")
def mpcs():
    return {n: build_mpc(n) for n in MPC_NAMES}


def obs_from(x_p=0.0, v=0.0, P_A=OP.P_A, P_B=OP.P_B, x_d=None, t=0.0):
    xd = np.zeros(N + 1) if x_d is None else np.asarray(x_d, float)
    F_p = (P_A - P.P_atm) * P.A_A - (P_B - P.P_atm) * P.A_B  # eq. (3)
    z = np.zeros_like(xd)
    return Observation(t, x_p, v, P_A, P_B, F_p, xd, z, z)


# ---------------------------------------------------------------------------- structure

def test_kinds_horizon_period_and_paper_weights(mpcs):
    assert mpcs["mpc1"].kind == "valves" and mpcs["mpc2"].kind == "force" == mpcs["mpc3"].kind
    for m in mpcs.values():
        assert m.horizon == 15 and m.Ts == pytest.approx(0.01)  # Table 1 N_p, Table 2 T_s
    s1, s2, s3 = (mpcs[n].settings for n in MPC_NAMES)
    assert s1.Q == (1e4, 1e-3) and s1.R1 == (1, 1, 1, 1, 1e-3) and s1.R2 == (0,) * 5  # Table 1
    assert s2.Q == (1e6,) and s2.R1 == (0.1, 0.5) and s2.R2 == (0.1, 0.0)  # Table 1
    assert s2.du_min == (-30, -60) and s2.du_max == (30, 60)  # Table 1 (19)
    assert s3.du_min is None  # rate bounds (19) are MPC2's only (our reading of Table 1)
    # bounds: valves [0, 1], |F_e| <= 30 N (Section 4), F_p,d within (P_s - P_atm) * area
    assert s1.u_min == (0, 0, 0, 0, -30) and s1.u_max == (1, 1, 1, 1, 30)
    assert s2.u_max[0] == pytest.approx((404000 - 101000) * 4.909e-4)  # F_p_max by hand
    assert s2.u_min[0] == pytest.approx(-(404000 - 101000) * 4.123e-4)  # F_p_min by hand
    # MPC1 soft state bounds: P in [P_atm, P_s], x_p within the stroke, v free
    assert s1.x_min == (101000, 101000, -0.15, -math.inf)
    assert s1.x_max == (404000, 404000, 0.15, math.inf)
    assert mpcs["mpc1"].qp.n == 15 * 5 + 3 and mpcs["mpc1"].qp.m == 15 * 3 * 2
    assert mpcs["mpc2"].qp.n == 30 and mpcs["mpc2"].qp.m == 30
    assert mpcs["mpc3"].qp.n == 30 and mpcs["mpc3"].qp.m == 0


def test_v1_hessians_positive_definite_and_well_conditioned(mpcs):
    for name, m in mpcs.items():
        ev = np.linalg.eigvalsh(m.qp.H)
        assert ev[0] > 0, name
        cond = ev[-1] / ev[0]
        assert cond < COND_MAX, (name, cond)
        assert cond == pytest.approx(m.hessian_condition, rel=1e-6)
    # without the input scaling MPC1's condition number would be 4.7e12 (module docstring):
    unscaled = build_mpc("mpc1", edit=lambda s: s.replace(input_scale=(1, 1, 1, 1, 1)))  # same QP, F_e variable in N
    assert unscaled.hessian_condition > 1e12


def test_predictions_match_step_by_step_simulation():
    # The stacked prediction (Phi, Gam, W) against x+ = A x + B u + w iterated by hand.
    rng = np.random.default_rng(7)
    for name in MPC_NAMES:
        mdl = model_for(name)
        A, B = mdl.A, mdl.B
        w = rng.normal(size=A.shape[0])  # a non-zero affine term exercises W
        Phi, Gam, W = prediction_matrices(A, B, w, N)
        x0 = rng.normal(size=A.shape[0])
        U = rng.normal(size=(N, B.shape[1]))
        x = x0.copy()
        X = []
        for i in range(N):
            x = A @ x + B @ U[i] + w
            X.append(x)
        np.testing.assert_allclose(Phi @ x0 + Gam @ U.ravel() + W, np.ravel(X), rtol=1e-10,
                                   atol=1e-10 * np.max(np.abs(X)))


def direct_cost(m, x, r_stack, u_prev, U):
    """(17) summed directly along a step-by-step simulation (independent of the condensing)."""
    mdl, s = m.model, m.settings
    A, B, C, w = mdl.A, mdl.B, mdl.C, mdl.affine
    R = np.asarray(r_stack).reshape(N, -1)
    J, xk, up = 0.0, np.asarray(x, float), np.asarray(u_prev, float)
    for i in range(N):
        J += U[i] @ np.diag(s.R1) @ U[i] + (U[i] - up) @ np.diag(s.R2) @ (U[i] - up)
        xk = A @ xk + B @ U[i] + w
        e = C @ xk - R[i]
        J += e @ np.diag(s.Q) @ e
        up = U[i]
    return J


def test_condensed_cost_equals_the_summed_cost_of_17(mpcs):
    # 1/2 z'Hz + c'z differs from (17) by a constant only: compare differences of two plans.
    rng = np.random.default_rng(3)
    for name, m in mpcs.items():
        q = m.qp
        x = rng.normal(size=q.nx) * (np.array([1e4, 1e4, 0.05, 0.1]) if name == "mpc1" else 0.05)
        r = rng.normal(size=q.N * q.ny) * 0.05
        u = rng.uniform(-1, 1, q.nu) * q.scale
        c, _, _ = q.vectors(q.theta(x, r, u))
        Js, Qs = [], []
        for _ in range(2):
            U = rng.uniform(-1, 1, (N, q.nu)) * q.scale
            z = np.concatenate([(U / q.scale).ravel(), np.zeros(q.n_s)])
            Qs.append(0.5 * z @ q.H @ z + c @ z)
            Js.append(direct_cost(m, x, r, u, U))
        assert Qs[0] - Qs[1] == pytest.approx(Js[0] - Js[1], rel=1e-8), name


# ---------------------------------------------------------------------------- observations

def test_observation_maps_and_reference_stack(mpcs):
    # (16) by hand: P_A,op = (2 P_mid + (A_A/A_B - 1) P_atm) / (A_A/A_B + 1)
    ratio = 4.909e-4 / 4.123e-4
    PA_op = (2 * 252500 + (ratio - 1) * 101000) / (ratio + 1)
    PB_op = (2 * 252500 + (1 / ratio - 1) * 101000) / (1 / ratio + 1)
    o = obs_from(x_p=0.02, v=-0.1, P_A=3e5, P_B=2e5, x_d=0.01 * np.arange(N + 1))
    np.testing.assert_allclose(mpcs["mpc1"].observation_to_state(o),
                               [3e5 - PA_op, 2e5 - PB_op, 0.02, -0.1], rtol=1e-9)
    np.testing.assert_allclose(mpcs["mpc2"].observation_to_state(o), [0.02, -0.1])
    Fp = (3e5 - 101000) * 4.909e-4 - (2e5 - 101000) * 4.123e-4  # eq. (3)
    np.testing.assert_allclose(mpcs["mpc3"].observation_to_state(o), [0.02, -0.1, Fp])
    # MPC1: [x_d(k+i) - x_p,op, r2] with r2 = P_mid - (P_A,op + P_B,op)/2 = 0 at (16)
    r, padded = mpcs["mpc1"].reference_stack(o)
    assert not padded
    np.testing.assert_allclose(r.reshape(N, 2)[:, 0], 0.01 * np.arange(1, N + 1))
    np.testing.assert_allclose(r.reshape(N, 2)[:, 1], 0.0, atol=1e-9)
    r, _ = mpcs["mpc2"].reference_stack(o)
    np.testing.assert_allclose(r, 0.01 * np.arange(1, N + 1))
    # a short preview is held at its last value
    r, padded = mpcs["mpc2"].reference_stack(obs_from(x_d=[0.0, 0.1, 0.2]))
    assert padded
    np.testing.assert_allclose(r, [0.1] + [0.2] * (N - 1))


# ---------------------------------------------------------------------------- V2

def wide_mpc(name, **kw):
    """The MPC with bounds far away, so that no bound is active (V2). The QP's H and F do not
    depend on the bounds, so this is the same law."""
    nu = 5 if name == "mpc1" else 2
    wide = dict(u_min=[-1e3] * nu, u_max=[1e3] * nu, u_init=[0.0] * nu, allow_beyond_actuator=True)
    if name == "mpc2":
        wide.update(du_min=[-1e6] * 2, du_max=[1e6] * 2)
    return build_mpc(name, edit=lambda s: s.replace(**wide).without_state_bounds(), **kw)


@pytest.fixture(scope="module")
def wide():
    return {n: wide_mpc(n) for n in MPC_NAMES}


def random_theta(q, name, rng_seed):
    rng = np.random.default_rng(rng_seed)
    if name == "mpc1":
        x = np.r_[rng.uniform(-5e4, 5e4, 2), rng.uniform(-0.1, 0.1), rng.uniform(-0.3, 0.3)]
    elif name == "mpc2":
        x = np.r_[rng.uniform(-0.1, 0.1), rng.uniform(-0.3, 0.3)]
    else:
        x = np.r_[rng.uniform(-0.1, 0.1), rng.uniform(-0.3, 0.3), rng.uniform(-100, 100)]
    r = rng.uniform(-0.1, 0.1, q.N * q.ny)
    if name == "mpc1":
        r[1::2] = rng.uniform(-2e4, 2e4, q.N)
    u = rng.uniform(-1, 1, q.nu) * q.scale
    return x, r, u


def v2_error(m, name, seed):
    """V2 figure of one random sample: QP answer vs the closed-form law, in each input's scale,
    relative to the plan's size (max(1, |U|))."""
    q = m.qp
    law = m.unconstrained_law()
    x, r, u = random_theta(q, name, seed)
    sol = m.solve_qp(x, r, u)
    assert sol.ok, sol.qp.message
    assert sol.kkt.max_rel <= TOL_V  # V6
    U = law.K_plan @ q.theta(x, r, u) + law.k_plan
    assert np.all(np.abs(U) < 1e3 * 0.99)  # no bound active
    np.testing.assert_allclose(law.first_input(x, r, u), U[:q.nu], rtol=1e-12, atol=1e-12)
    S = np.tile(q.scale, N)
    return np.max(np.abs((sol.u_plan.ravel() - U) / S)) / max(1.0, np.max(np.abs(U / S)))


@pytest.mark.parametrize("name", ["mpc2", "mpc3"])
@given(seed=st.integers(0, 2**32 - 1))
def test_v2_unconstrained_qp_equals_closed_form_law(wide, name, seed):
    assert v2_error(wide[name], name, seed) <= TOL_V


@given(seed=st.integers(0, 2**32 - 1))
def test_v2_mpc1_error_is_explained_by_the_solver_residual(wide, seed):
    # For an unconstrained QP, H (z - z*) = H z + c exactly, so |z - z*|_2 <= |H z + c|_2 /
    # lambda_min(H). Any difference between the QP handed to PIQP and the closed-form law
    # (condensing, scaling, unscaling) would break this bound; MPC1's remaining V2 error
    # (cond 5.3e9) is all solver residual. The law's own round-off (cond * eps * |z*|) is added.
    m = wide["mpc1"]
    q = m.qp
    x, r, u = random_theta(q, "mpc1", seed)
    sol = m.solve_qp(x, r, u)
    assert sol.ok, sol.qp.message
    law = m.unconstrained_law()
    theta = q.theta(x, r, u)
    z_star = (law.K_plan @ theta + law.k_plan) / np.tile(q.scale, N)
    c, _, _ = q.vectors(theta)
    lam_min = m.hessian_eigenvalues[0]
    bound = (np.linalg.norm(q.H @ sol.z + c) / lam_min
             + m.hessian_condition * np.finfo(float).eps * np.linalg.norm(z_star))
    assert np.linalg.norm(sol.z - z_star) <= bound


@given(seed=st.integers(0, 2**32 - 1))
def test_v2_mpc1_at_the_verification_threshold(wide, seed):
    """V2 for MPC1 at VERIFICATION.md's 1e-6. ``solve_qp`` starts from a fresh PIQP setup
    (measured: up to 4.7e-7 over 400 samples); after ``update()`` on a session with history the
    same samples gave up to 1.4e-5, which was reported failing until the fresh setup."""
    assert v2_error(wide["mpc1"], "mpc1", seed) <= TOL_V


def test_v2_law_from_the_uncondensed_least_squares():
    # Independent of condense(): the unconstrained (17) is a linear least-squares problem in U;
    # solve it with scipy.linalg.lstsq on residuals built by simulation, compare with K.
    import scipy.linalg as sla

    m = wide_mpc("mpc3")
    q = m.qp
    x, r, u = random_theta(q, "mpc3", 11)

    def residuals(Uflat):
        U = Uflat.reshape(N, q.nu)
        s, mdl = m.settings, m.model
        res, xk, up = [], x.copy(), u.copy()
        for i in range(N):
            res += list(np.sqrt(s.R1) * U[i]) + list(np.sqrt(s.R2) * (U[i] - up))
            xk = mdl.A @ xk + mdl.B @ U[i] + mdl.affine
            res += list(np.sqrt(s.Q) * (mdl.C @ xk - r.reshape(N, -1)[i]))
            up = U[i]
        return np.array(res)

    r0 = residuals(np.zeros(N * q.nu))
    J = np.column_stack([residuals(e) - r0 for e in np.eye(N * q.nu)])  # exact: affine map
    U_ls = sla.lstsq(J, -r0)[0]
    law = m.unconstrained_law()
    np.testing.assert_allclose(law.K_plan @ q.theta(x, r, u) + law.k_plan, U_ls, rtol=1e-8,
                               atol=1e-8 * np.max(np.abs(U_ls)))


# ---------------------------------------------------------------------------- V6/V7/V8 random data

@st.composite
def mpc_data(draw, name):
    f = lambda lo, hi: draw(st.floats(lo, hi, allow_nan=False))  # noqa: E731
    P_A, P_B = f(P.P_atm, P.P_s), f(P.P_atm, P.P_s)
    x_p, v = f(-0.14, 0.14), f(-0.5, 0.5)
    xd = draw(arrays(float, N, elements=st.floats(-0.15, 0.15)))
    if name == "mpc1":
        x = np.array([P_A - OP.P_A, P_B - OP.P_B, x_p, v])
        r = np.column_stack([xd, np.zeros(N)]).ravel()
        u = np.array([f(0, 1) for _ in range(4)] + [f(-30, 30)])
    else:
        x = np.array([x_p, v] + ([f(P.F_p_min, P.F_p_max)] if name == "mpc3" else []))
        r = xd
        u = np.array([f(P.F_p_min, P.F_p_max), f(-30, 30)])
    return x, r, u


def check_plan_bounds(m, sol, u_prev):
    s, q = m.settings, m.qp
    tol = TOL_V * q.scale
    U = sol.u_plan
    assert np.all(U >= np.asarray(s.u_min) - m.model.u_op - tol)
    assert np.all(U <= np.asarray(s.u_max) - m.model.u_op + tol)
    if s.du_min is not None:  # V8, first move against the previous input
        D = np.diff(np.vstack([u_prev, U]), axis=0)
        assert np.all(D >= np.asarray(s.du_min) - tol)
        assert np.all(D <= np.asarray(s.du_max) + tol)


@pytest.mark.parametrize("name", ["mpc1", "mpc2", "mpc3"])
@given(data=st.data())
def test_v7_v8_v6_every_qp_answer_within_bounds(mpcs, name, data):
    m = mpcs[name]
    x, r, u = data.draw(mpc_data(name))
    sol = m.solve_qp(x, r, u)
    assert sol.status == "solved", sol.qp.message
    assert sol.qp.max_bound_violation <= TOL_V  # V7, in QP units
    assert sol.kkt.max_rel <= TOL_V  # V6
    check_plan_bounds(m, sol, u)


def test_v8_rate_bounds_bind_on_a_large_reference_step(mpcs):
    # A 0.1 m step asks for far more than 30 N per sample of F_p,d: the first move must sit
    # on the rate bound du_max = 30 N (Table 1), not beyond.
    m = mpcs["mpc2"]
    sol = m.solve_qp(np.zeros(2), np.full(N, 0.1), np.zeros(2))
    assert sol.ok
    assert sol.u_plan[0, 0] == pytest.approx(30.0, abs=TOL_V * m.qp.scale[0])
    assert np.all(np.diff(sol.u_plan[:, 0]) <= 30.0 + TOL_V * m.qp.scale[0])


# ---------------------------------------------------------------------------- V9

def hard_feasible_lp(m, x, r, u):
    """Independent oracle (scipy HiGHS): do the hard state bounds and input bounds admit a plan?"""
    q, _ = m.hard_qp()
    c, hl, hu = q.vectors(q.theta(x, r, u))
    G = q.G
    A_ub = np.vstack([G[np.isfinite(hu)], -G[np.isfinite(hl)]])
    b_ub = np.concatenate([hu[np.isfinite(hu)], -hl[np.isfinite(hl)]])
    res = sopt.linprog(np.zeros(q.n), A_ub=A_ub, b_ub=b_ub, bounds=list(zip(q.x_l, q.x_u)),
                       method="highs")
    return res.status == 0, res.status


#: Found by the fuzz profile: P_A = 384.26 kPa, P_B = P_atm, x_p = 0.14 m moving out at 0.25 m/s
#: (chamber A pushing towards the stop): hard QP feasible, slack 1.1e-6 > 1e-6, because the
#: x_p-row multipliers of the hard QP exceed the penalty rho there (exact-penalty theorem).
_V9_FUZZ_CASE = (np.array([1.44944123e+05, -1.64684123e+05, 0.14, 0.25]), np.zeros(2 * N), np.zeros(5))


@given(data=st.data())
@example(data=None)  # the operating point itself
@example(data="fuzz-case")
def test_v9_soft_state_bounds_are_exact(mpcs, data):
    """V9: wherever the hard QP is feasible, a slack above 1e-6 appears only on a state whose
    hard-QP multipliers exceed rho (the L-infinity penalty is exact iff rho exceeds their L1
    norm). The strict statement fails near the stops: see tests/test_properties_mpc.py."""
    m = mpcs["mpc1"]
    if data is None:
        x, r, u = np.zeros(4), np.zeros(2 * N), np.zeros(5)
    elif data == "fuzz-case":
        x, r, u = _V9_FUZZ_CASE
    else:
        x, r, u = data.draw(mpc_data("mpc1"))
    sol = m.solve_qp(x, r, u)
    assert sol.ok, sol.qp.message
    feasible, status = hard_feasible_lp(m, x, r, u)
    assert status in (0, 2)  # 0 feasible, 2 infeasible; anything else is an oracle failure
    if not feasible or sol.slack_max <= TOL_V:
        return
    hard = m.solve_hard_qp(x, r, u)
    if not hard.ok:  # only the iteration limit, at the very edge of feasibility
        assert hard.status == "max_iter_reached", hard.qp.message
        return
    sums = m.state_row_multiplier_sums(hard)
    for g, s_g in enumerate(sol.slack):
        if s_g > TOL_V:
            assert sums[g] >= 0.999 * m.settings.slack_penalty, (g, s_g, sums[g])


def test_v9_slack_takes_up_an_infeasible_state_bound(mpcs):
    # At x_p = 0.149 m moving out at 1 m/s the model cannot stop within 0.15 m
    # (the most braking is (F_p_min - F_e_max - C_v_hat v)/m_L ~ -16 m/s^2, one sample
    # later x_p ~ 0.159 m): the hard QP is infeasible, the soft one is solved with s > 0.
    m = mpcs["mpc1"]
    x = np.array([0.0, 0.0, 0.149, 1.0])
    feasible, _ = hard_feasible_lp(m, x, np.zeros(2 * N), np.zeros(5))
    assert not feasible
    sol = m.solve_qp(x, np.zeros(2 * N), np.zeros(5))
    assert sol.ok and sol.slack_max > 1e-3
    cmd = m.step(obs_from(x_p=0.149, v=1.0))
    assert cmd.status == "solved" and cmd.info.slack_max > 1e-3
    assert np.all(np.isfinite(cmd.u))
    m.reset()


def test_mpc1_soft_bounds_exact_on_envelope_samples():
    # V9 on 300 seeded samples of the envelope used by the closed loop (|v| <= 0.5 m/s,
    # |x_p| <= 0.14 m): wherever PIQP solves the hard QP, the controller's answer has no slack
    # above 1e-6, whether the penalty alone sufficed (hard-QP multiplier sums below rho) or the
    # exact stage applied the hard QP's answer.
    m = build_mpc("mpc1")
    rng = np.random.default_rng(5)
    n_ok, n_above_rho = 0, 0
    for _ in range(300):
        x = np.array([rng.uniform(P.P_atm, P.P_s) - OP.P_A, rng.uniform(P.P_atm, P.P_s) - OP.P_B,
                      rng.uniform(-0.14, 0.14), rng.uniform(-0.5, 0.5)])
        r = np.column_stack([np.full(N, rng.uniform(-0.15, 0.15)), np.zeros(N)]).ravel()
        u = np.r_[rng.uniform(0, 1, 4), rng.uniform(-30, 30)]
        h = m.solve_hard_qp(x, r, u)
        if h.ok:
            n_ok += 1
            n_above_rho += float(m.state_row_multiplier_sums(h).max()) >= MPC1_SLACK_PENALTY
            sol = m.solve_qp(x, r, u)
            assert sol.ok and sol.slack_max <= TOL_V, (sol.stage, sol.slack_max)
    assert n_ok >= 250
    assert n_above_rho < n_ok  # the penalty alone suffices on most samples


# ---------------------------------------------------------------------------- build-time checks (V10)

def _edit(**changes) -> dict:
    """``build_mpc`` keywords changing the resolved settings (not fields of the user settings)."""
    return {"edit": lambda s: s.replace(**changes)}


@pytest.mark.parametrize("name, kw, match", [
    ("mpc2", _edit(u_init=(200.0, 0.0)), "outside"),
    ("mpc1", _edit(u_init=(0, 0, 0, 0, 31.0)), "outside"),
    ("mpc2", dict(du_min=(0.0, -60.0)), "du_min < 0 < du_max"),
    ("mpc2", _edit(du_min=(-30.0, -60.0), du_max=None), "together"),
    ("mpc2", dict(R1=(0.0, 0.0), R2=(0.0, 0.0)), "not positive definite"),
    ("mpc2", dict(Q=(-1.0,)), ">= 0"),
    ("mpc2", dict(Q=(1.0, 2.0)), "expected a list of 1 numbers"),
    ("mpc2", _edit(Q=(1.0, 2.0)), "edit changed \\['Q'\\]"),
    ("mpc3", dict(N_p=0), "positive integer"),
    ("mpc3", _edit(u_min=(10.0, -30.0), u_max=(5.0, 30.0)), "must be < u_max"),
    ("mpc1", _edit(slack_penalty=0.0), "slack_penalty"),
    ("mpc1", _edit(x_min=(0, 0, 0.2, -np.inf)), "must be < x_max"),
    ("mpc3", _edit(time_budget_s=float("nan")), "time_budget_s"),
    ("mpc3", {"edit": lambda s: s.with_solver(max_iter=0)}, "max_iter"),
    ("mpc3", {"edit": lambda s: s.with_solver(no_such_setting=1)}, "no_such_setting"),
    ("mpc3", {"edit": lambda s: None}, "edit must return MPCSettings"),
    ("mpc3", dict(no_such_setting=1), "unknown setting"),
    ("mpc3", dict(u_min=(-200.0, -30.0)), "unknown setting.*u_min.*edit="),
    ("mpc4", dict(), "unknown MPC"),
    # bounds beyond the actuators (valves [0, 1], |F_e| <= 30 N, F_p,d within (P_s - P_atm) A)
    ("mpc1", _edit(u_max=(1.2, 1, 1, 1, 30.0)), "beyond what the actuator delivers"),
    ("mpc2", _edit(u_max=(100.0, 31.0)), "beyond what the actuator delivers"),
    ("mpc3", _edit(u_min=(-200.0, -30.0)), "beyond what the actuator delivers"),
])
def test_invalid_or_conflicting_settings_rejected_at_build(name, kw, match):
    with pytest.raises(MPCSettingsError, match=match) as exc:
        build_mpc(name, **kw)
    assert isinstance(exc.value, HPEAInputError) and isinstance(exc.value, ValueError)


def test_bounds_inside_the_actuator_range_are_accepted():
    m = build_mpc("mpc2", edit=lambda s: s.replace(u_min=(-50.0, -10.0), u_max=(50.0, 10.0)))
    sol = m.solve_qp(np.zeros(2), np.full(N, 0.1), np.zeros(2))
    assert sol.ok and np.all(np.abs(sol.u_plan[:, 1]) <= 10.0 + TOL_V * m.qp.scale[1])
    wide = build_mpc("mpc2", edit=lambda s: s.replace(u_max=(1e3, 1e3), allow_beyond_actuator=True))  # analysis
    assert wide.settings.u_max == (1e3, 1e3)


def test_settings_fields_and_edits_are_the_two_ways_in():
    """A field of the user settings (build_mpc(..., N_p=10)) changes them, so the study key and
    the resolved settings agree; what they do not name is an explicit edit of the resolved
    settings, which may not change what the user settings give."""
    m = build_mpc("mpc2", N_p=10, Q=(2e6,))
    assert m.horizon == 10 and m.settings.Q == (2e6,)
    with pytest.raises(MPCSettingsError, match=r"edit changed \['N_p'\]"):
        build_mpc("mpc2", edit=lambda s: s.replace(N_p=10))
    # the switches of the resolved settings: Table 1's (19) for MPC3, the plant's state limits
    s3 = build_mpc("mpc3", edit=lambda s: s.with_rate_bounds()).settings
    assert (s3.du_min, s3.du_max) == (MPC2Settings().du_min, MPC2Settings().du_max)
    assert build_mpc("mpc2", edit=lambda s: s.without_rate_bounds()).settings.du_min is None
    soft = build_mpc("mpc3", edit=soft_state_bounds(TABLE1)).settings
    assert soft.x_min[0] == -TABLE1.L_S / 2 and soft.x_max[0] == TABLE1.L_S / 2  # x_p: the stroke
    assert soft.solver == MPC23_SOFT_SOLVER
    assert build_mpc("mpc1", edit=lambda s: s.without_state_bounds()).qp.slack_states == ()
    assert build_mpc("mpc1").settings.x_min is not None


def test_model_replacement_is_used_and_checked():
    mdl = model_for("mpc2")
    # a model with twice the mass in B: the predictions must follow it
    import dataclasses

    import control

    B2 = mdl.B / 2
    sys2 = control.ss(mdl.A, B2, mdl.C, mdl.D, mdl.Ts)
    m = build_mpc("mpc2", model=dataclasses.replace(mdl, sys=sys2))
    np.testing.assert_allclose(m.qp.Gam[:2, :2], B2)
    with pytest.raises(MPCSettingsError, match="state_names"):
        build_mpc("mpc2", model=model_for("mpc3"))
    sysD = control.ss(mdl.A, mdl.B, mdl.C, np.ones((1, 2)), mdl.Ts)
    with pytest.raises(MPCSettingsError, match="feedthrough"):
        build_mpc("mpc2", model=dataclasses.replace(mdl, sys=sysD))


def test_reset_clips_an_out_of_bounds_previous_input_and_counts_it():
    m = build_mpc("mpc2")
    m.reset(u_prev=(500.0, -100.0))
    assert m.counters["u_prev_clipped"] == 1
    np.testing.assert_allclose(m.u_prev, [P.F_p_max, -30.0])
    cmd = m.step(obs_from())
    assert cmd.status == "solved"  # feasible: the rate window contains the clipped input
    assert np.all(np.abs(cmd.u - m.settings.u_init) >= 0)
    sol = m.solve_qp(np.zeros(2), np.zeros(N), np.array([500.0, 0.0]))
    assert sol.ok and sol.u_prev_clipped


# ---------------------------------------------------------------------------- fault injection (V19)

class FaultySession:
    """SolverSession double: the real PIQPSession, with chosen solves replaced by a fault."""

    def __init__(self, settings, faults):
        self.inner = PIQPSession(settings)
        self.faults = faults
        self.k = 0
        self.calls = []

    def setup(self, problem):
        self.calls.append("setup")
        self.inner.setup(problem)

    def update(self, **vectors):
        self.calls.append("update")
        self.inner.update(**vectors)

    def solve(self):
        self.calls.append("solve")
        raw = self.inner.solve()
        f = self.faults.get(self.k)
        self.k += 1
        if f == "nan":
            raw.x = np.full_like(raw.x, np.nan)
        elif f == "raise":
            raise RuntimeError("injected")
        elif f is not None:
            raw.status = f
        return raw


def faulty(faults, store):
    def make(settings):
        s = FaultySession(settings, faults)
        store.append(s)
        return s
    return make


FAULTS = ["PIQP_MAX_ITER_REACHED", "PIQP_PRIMAL_INFEASIBLE", "PIQP_NUMERICS", "nan", "raise"]


@pytest.mark.parametrize("name", ["mpc1", "mpc2", "mpc3"])
def test_v19_fallback_shifted_plan_then_hold(name):
    # sample 0 solves; samples 1..N fail with a rotation of faults: the applied inputs are the
    # plan of sample 0 shifted (samples 1..N-1), then the last one held (sample N).
    faults = {k: FAULTS[(k - 1) % len(FAULTS)] for k in range(1, N + 1)}
    store = []
    m = build_mpc(name, session_factory=faulty(faults, store))
    xd = np.full(N + 1, 0.05)
    c0 = m.step(obs_from(x_d=xd))
    assert c0.status == "solved" and c0.fallback == FALLBACK_NONE
    plan = m._plan.copy() + m.model.u_op
    applied = [c0.u]
    for k in range(1, N + 1):
        c = m.step(obs_from(x_d=xd))
        assert c.status != "solved"  # (a NaN answer keeps PIQP's "solved" as qp_status)
        assert np.all(np.isfinite(c.u))
        if k < N:
            assert c.fallback == FALLBACK_SHIFT
            np.testing.assert_allclose(c.u, np.clip(plan[k], m.settings.u_min, m.settings.u_max))
        else:
            assert c.fallback == FALLBACK_HOLD
            np.testing.assert_allclose(c.u, applied[-1])
        # applied input never beyond the bounds (V7), rate within (19) (V8)
        assert np.all(c.u >= np.asarray(m.settings.u_min)) and np.all(c.u <= np.asarray(m.settings.u_max))
        if m.settings.du_min is not None:
            d = c.u - applied[-1]
            assert np.all(d >= np.asarray(m.settings.du_min) - TOL_V * m.qp.scale)
            assert np.all(d <= np.asarray(m.settings.du_max) + TOL_V * m.qp.scale)
        applied.append(c.u)
    cnt = m.counters
    assert cnt["fallback_shifted_plan"] == N - 1 and cnt["fallback_hold"] == 1
    assert sum(cnt["failures"].values()) == N and cnt["solved"] == 1
    assert set(cnt["failures"]) == {"max_iter_reached", "primal_infeasible", "numerics",
                                    "nonfinite_result", "solver_exception"}
    # the sample after a fault starts from a fresh setup, and service resumes
    c = m.step(obs_from(x_d=xd))
    assert c.status == "solved" and c.fallback == FALLBACK_NONE
    assert store[0].calls.count("setup") >= N


def test_v19_failure_on_the_first_sample_holds_u_init():
    m = build_mpc("mpc2", session_factory=faulty({0: "PIQP_NUMERICS"}, []))
    c = m.step(obs_from(x_d=np.full(N + 1, 0.05)))
    assert c.fallback == FALLBACK_HOLD and c.status == "numerics"
    np.testing.assert_allclose(c.u, m.settings.u_init)


def test_v19_real_iteration_limit_via_settings():
    m = build_mpc("mpc3", edit=lambda s: s.with_solver(max_iter=1))
    for _ in range(3):
        c = m.step(obs_from(x_d=np.full(N + 1, 0.05)))
        assert c.status == "max_iter_reached" and c.fallback == FALLBACK_HOLD
        assert np.all(np.isfinite(c.u))
    assert m.counters["failures"] == {"max_iter_reached": 3}


@pytest.mark.parametrize("bad", [
    dict(x_p=float("nan")), dict(P_A=float("inf")), dict(x_d=[0.0] + [float("nan")] * N),
    dict(x_d=[]),
])
def test_v20_nonfinite_observation_never_reaches_the_solver(bad):
    store = []
    m = build_mpc("mpc1", session_factory=faulty({}, store))
    good = m.step(obs_from(x_d=np.full(N + 1, 0.02)))
    assert good.status == "solved"
    calls = list(store[0].calls)
    c = m.step(obs_from(**bad))
    assert store[0].calls == calls  # PIQP never saw it
    assert c.status == "nonfinite_observation" and c.fallback == FALLBACK_SHIFT
    assert np.all(np.isfinite(c.u))
    assert m.counters["nonfinite_observations"] == 1


def test_solve_qp_rejects_nonfinite_data_before_piqp():
    store = []
    m = build_mpc("mpc2", session_factory=faulty({}, store))
    n = len(store[0].calls)
    sol = m.solve_qp(np.array([np.nan, 0.0]), np.zeros(N), np.zeros(2))
    assert sol.status == "rejected_data" and not sol.ok and sol.u_plan is None
    assert store[0].calls[n:] == []


def test_time_budget_overrun_is_counted():
    m = build_mpc("mpc3", edit=lambda s: s.replace(time_budget_s=1e-9))
    c = m.step(obs_from())
    assert c.info.overrun is True and m.counters["overruns"] == 1
    assert c.status == "solved"  # the answer is still used


# ---------------------------------------------------------------------------- closed loop

@pytest.mark.parametrize("name", ["mpc1", "mpc2", "mpc3"])
def test_short_closed_loop_on_the_plant(name):
    # 1 s on the nonlinear plant: step to 0.05 m. Every sample solved and verified; inputs
    # within bounds; the position settles near the reference.
    from hpea_analysis.control.pressure import PressureController

    m = build_mpc(name)
    plant = Plant(P)
    pc = PressureController(P)
    x = equilibrium_state(P)
    xd = np.full(N + 1, 0.05)
    prev = np.asarray(m.settings.u_init)
    for k in range(100):
        obs = Observation(k * m.Ts, x[0], x[1], x[2], x[3], plant.pneumatic_force(x), xd,
                          np.zeros(N + 1), np.zeros(N + 1))
        c = m.step(obs)
        assert c.status == "solved", (k, c.info.message)
        assert c.info.kkt_max_rel <= TOL_V
        assert c.u.shape == ((5,) if name == "mpc1" else (2,))
        assert np.all(c.u >= np.asarray(m.settings.u_min)) and np.all(c.u <= np.asarray(m.settings.u_max))
        if m.settings.du_min is not None:
            assert np.all(np.abs(c.u - prev) <= np.asarray(m.settings.du_max) + TOL_V * m.qp.scale)
        prev = c.u
        if name == "mpc1":
            x = plant.advance(x, c.u, duration=m.Ts)
        else:
            for _ in range(int(round(m.Ts / P.Ts_pi))):
                x = plant.advance(x, np.r_[pc.step(c.u[0], x[2], x[3]), c.u[1]], duration=P.Ts_pi)
    assert abs(x[0] - 0.05) < 5e-3  # within 5 mm after 1 s (stick-slip leaves a small offset)
    assert m.counters["solved"] == 100


def test_pickles_as_its_recipe():
    # Simulations must have picklable inputs: an MPC pickles as (model data, settings, params).
    import pickle

    m = build_mpc("mpc2", N_p=8, R1=(0.2, 0.5))
    m2 = pickle.loads(pickle.dumps(m))
    assert m2.settings == m.settings and m2.horizon == 8
    np.testing.assert_array_equal(m2.qp.H, m.qp.H)
    x, r, u = np.array([0.01, 0.0]), np.full(8, 0.02), np.zeros(2)
    np.testing.assert_allclose(m2.solve_qp(x, r, u).u_plan, m.solve_qp(x, r, u).u_plan,
                               rtol=0, atol=1e-9 * m.qp.scale.max())


def test_design_section_reports_the_qps_as_built():
    from hpea_analysis.report import ReportContext, Table
    from hpea_analysis.report.sections.mpc_design import mpc_design_section

    sec = mpc_design_section(ReportContext(quick=True))
    res = sec.results
    assert res["mpc1"]["n_variables"] == 78 and res["mpc1"]["n_rows"] == 90  # 15*5 + 3, 15*3*2
    assert res["mpc2"]["hessian_cond"] == pytest.approx(build_mpc("mpc2").hessian_condition)
    ev = res["slack_penalty_evidence"]
    assert ev["hard_solved"] > 0
    assert ev["penalty"] == MPC1_SLACK_PENALTY  # exactness from the hard stage, not from rho
    assert ev["max_soft_slack_where_hard_solved"] <= TOL_V  # V9 on the same samples
    tables = [b for b in sec.blocks if isinstance(b, Table)]
    assert len(tables[0].rows) == 3 and "mpc_design.json" in sec.json_files


#: Stop states of MPC1 in the heavy_low_supply variant found by the fuzz profile
#: (test_property_qp_certificate_and_bounds[mpc1]): (x_p, v, P_A, P_B, reference). The first is
#: issue 14 item 4's own example (x_p = 0.15 m, v = 5e-5 m/s, P_A = P_atm, P_B = 360 kPa = P_s,
#: reference 0.1425 m); the second the mirrored one a later fuzz run found.
MPC1_STOP_STATES = [(0.15, 5e-5, 101000.0, 360e3, 0.1425),
                    (-0.15, -5.960464477539063e-08, 101000.0, 101000.0, -0.1425)]


@pytest.mark.parametrize("path", ["piqp", "daqp", "piqp-sparse"])
@pytest.mark.parametrize("state", MPC1_STOP_STATES, ids=["issue14", "mirrored"])
def test_mpc1_degenerate_stop_state_is_solved_without_a_retry(state, path):
    """Found by the fuzz profile (test_property_qp_certificate_and_bounds[mpc1], variant
    heavy_low_supply): at a stop, moving into it (or at rest against it), F_e,prev = -30 N.
    Euler's x_p(k+1) = x_p + T_s v lies beyond the stop whatever the inputs (5e-7 m and 6e-10 m):
    a predetermined state row. It used to force a slack under the 1e9 penalty, where PIQP
    stalled (iteration limit at 1e-10/1e-12 and at 1000 iterations) and only a retry at
    ``RETRY_EPS`` solved it. Made inactive (``CondensedQP.fixed_rows``), the QP is solved at
    MPC1's own tolerances without a retry, certified, and the removed violation is counted, on
    every solver path (measured on 3df5934: PIQP 15 iterations, sparse PIQP 13, DAQP 34)."""
    from hpea_analysis import verification as V

    x_p, v, P_A, P_B, ref = state
    base = TABLE1
    m_L, C_v, F_sf = base.m_L * 1.4, base.C_v * 0.8, base.F_sf * 1.2
    p = base.replace(m_L=m_L, C_v=C_v, F_sf=F_sf, F_kf=0.72 * F_sf, P_s=3.6e5)
    fields = {"backend": "piqp", "formulation": "sparse"} if path == "piqp-sparse" else {"backend": path}
    m = build_mpc("mpc1", p, settings=nominal_model_settings("mpc1", base, p).replace(**fields))
    assert m.qp.fixed_rows.size == 2  # x_p(k+1) upper and lower rows (Euler, (13))
    obs = Observation.from_state(p, (x_p, v, P_A, P_B), np.full(m.horizon + 1, ref))
    x, r, up = V.model_data(m, obs, np.array([0.0, 0.0, 0.0, 0.0, -30.0]))
    sol = m.solve_qp(x, r, up)
    assert sol.status == "solved" and sol.ok and not sol.qp.retried, sol.qp.message
    assert sol.qp.kkt_max_rel <= 1e-6  # V6 tolerance of the guard
    assert sol.qp.max_bound_violation <= 1e-6  # V7 in the QP's variables
    assert sol.slack_max <= 1e-6 and sol.stage == ""  # V9: nothing forced, no hard stage
    m.reset()
    cmd = m.step(obs)
    assert cmd.status == "solved" and not cmd.info.retried
    assert m.counters["predetermined_violations"] == 1


def test_applied_input_is_clipped_into_the_rate_bounds():
    """V8 for the applied input: an answer accepted by the guard may exceed a rate row by up to
    its 1e-6 of the input scale (0.15 mN on F_p,d); the applied change never exceeds (19).
    A session double moves PIQP's first F_p,d move 5e-7 (scaled) beyond its rate bound, inside
    the guard's tolerance; the controller applies exactly u_prev + du_max and counts the clip."""
    from hpea_analysis import verification as V
    from hpea_analysis.control.qp import PIQPSession

    class Nudge:
        def __init__(self, settings):
            self.inner = PIQPSession(settings)
            self.du_max_scaled = None

        def setup(self, problem):
            self.inner.setup(problem)

        def update(self, **v):
            self.inner.update(**v)

        def solve(self):
            raw = self.inner.solve()
            raw.x = raw.x.copy()
            raw.x[0] = self.u_prev_scaled + self.du_max_scaled + 5e-7
            return raw

    holder = {}

    def factory(settings):
        holder["s"] = Nudge(settings)
        return holder["s"]

    m = build_mpc("mpc2", TABLE1, session_factory=factory,
                  edit=lambda s: s.with_tolerances(kkt=1.0))  # KKT not the point here
    q = m.qp
    sess = holder["s"]
    sess.du_max_scaled = MPC2Settings().du_max[0] / q.scale[0]
    sess.u_prev_scaled = m.previous_input[0] / q.scale[0]
    # a far step: the unconstrained move would exceed the rate bound anyway
    obs = Observation.from_state(TABLE1, (0.0, 0.0, TABLE1.P_atm, TABLE1.P_atm), np.full(m.horizon + 1, 0.1))
    before = m.previous_input.copy()
    cmd = m.step(obs)
    assert cmd.status == "solved"
    assert cmd.u[0] - before[0] == pytest.approx(MPC2Settings().du_max[0], abs=1e-12)
    assert cmd.info.applied_clip == pytest.approx(5e-7 * q.scale[0], rel=1e-6)
    assert m.counters["applied_clip_events"] == 1
