"""The nonlinear plant (1)-(9): hand calculations, invariants, and the generated code vs sympy.

VERIFICATION.md rows V14-V17, V22 (and V11 prep: the generated kernels equal the sympy model).
"""

import math

import mpmath
import numpy as np
import pytest
import sympy as sp
from hypothesis import example, given
from hypothesis import strategies as st

from hpea_analysis.analysis import plant_checks as PC
from hpea_analysis.model import symbolic as S
from hpea_analysis.params import TABLE1
from hpea_analysis.model.plant import Plant, PlantError, equilibrium_state

p = TABLE1
PL = Plant(p)
ATOL_TABLE1_ROUNDING = 5e-7  # Table 1 prints C_1, C_2 to 6 decimals: half a unit in the last digit
RTOL_HIGH_PRECISION = 1e-9  # float64 kernel vs 30-digit mpmath evaluation of the same expression


def test_C1_C2_recomputed_from_K_and_R():
    # C_1 = sqrt(K/R (2/(K+1))^((K+1)/(K-1))), C_2 = sqrt(2K/(R(K-1))), K = 1.4, R = 287 (ref. [21])
    K, R = 1.4, 287.0
    C1 = math.sqrt(K / R * (2 / (K + 1)) ** ((K + 1) / (K - 1)))
    C2 = math.sqrt(2 * K / (R * (K - 1)))
    assert C1 == pytest.approx(p.C_1, rel=0, abs=ATOL_TABLE1_ROUNDING)
    assert C2 == pytest.approx(p.C_2, rel=0, abs=ATOL_TABLE1_ROUNDING)
    assert (2 / (K + 1)) ** (K / (K - 1)) == pytest.approx(p.P_cr, rel=1e-3)


def test_operating_point_by_hand():
    # (16a): (2 P_mid + (A_A/A_B - 1) P_atm) / (A_A/A_B + 1), by hand with P_mid = 252500 Pa:
    r = 4.909e-4 / 4.123e-4
    PA = (2 * 252500 + (r - 1) * 101000) / (r + 1)
    PB = (2 * 252500 + (1 / r - 1) * 101000) / (1 / r + 1)
    x0 = equilibrium_state(p)
    assert x0[2] == pytest.approx(PA, rel=1e-13) and x0[3] == pytest.approx(PB, rel=1e-13)
    assert PA == pytest.approx(239315.877, rel=1e-8)  # 524254.65 / 2.190638 by hand
    assert (PA + PB) / 2 == pytest.approx(252500.0, rel=1e-13)
    # F_p = 0 at (16), eq. (3)
    assert abs(PL.pneumatic_force(x0)) < 1e-9
    # and the plant rests there with valves closed
    x = PL.advance(x0, np.zeros(5), duration=0.1)
    np.testing.assert_array_equal(x, x0)


_A, _P1, _P2 = sp.symbols("A P_1 P_2", positive=True)


def _flow_fn(params):
    """(6) lambdified from the sympy model (both directions) for a parameter set."""
    return sp.lambdify([_A, _P1, _P2], S.orifice_flow(_A, _P1, _P2).subs(S.param_subs(params)), "math")


_FLOW = _flow_fn(p)
_K = p.K
_PC = (2 / (_K + 1)) ** (_K / (_K - 1))
_FLOW_DERIVED = _flow_fn(p.replace(C_1=math.sqrt(_K / p.R * (2 / (_K + 1)) ** ((_K + 1) / (_K - 1))),
                                   C_2=math.sqrt(2 * _K / (p.R * (_K - 1))), P_cr=_PC))


def _flow(A, Pu, Pd, fn=_FLOW):
    return float(fn(A, Pu, Pd))


def test_flow_continuity_derived_constants_30_digits():
    """V16: with C_1, C_2, P_cr from K and R the branches of (6) meet at P_cr (30-digit sympy)."""
    ch, un = PC._flow_branches(p, "derived")
    assert abs(float(un - ch) / float(ch)) <= PC.RTOL_JUMP


@given(st.floats(1.2e5, 1.0e6))
def test_flow_continuity_derived_constants(Pu):
    """V16: the float64 flow is continuous across P_cr with the derived constants."""
    # and the generated plant's flow is continuous across P_cr to float precision
    below = _flow(1e-6, Pu, Pu * _PC * (1 - 1e-12), _FLOW_DERIVED)
    above = _flow(1e-6, Pu, Pu * _PC * (1 + 1e-12), _FLOW_DERIVED)
    assert abs(above - below) / below <= PC.RTOL_JUMP


def test_flow_jump_table1_constants():
    """Table 1's rounded constants: jump at P_cr computed by hand = 1.1739e-5 relative.

    Hand value: C_2 r^(1/K) sqrt(1 - r^((K-1)/K)) at r = 0.528 equals 0.04041847448, vs C_1 = 0.040418.
    """
    jump = next(c for c in PC.flow_continuity(p) if c.id == "V16-T1").figure
    assert jump == pytest.approx((0.04041847447773621 - 0.040418) / 0.040418, rel=1e-6)


@given(st.floats(1.05e5, 6e5), st.floats(0.0, 1.0))
@example(1.05e5, 5e-324)
@example(108544.0, 1.0)  # ratio P_d/P_u rounded to 1 + 1 ulp once produced a nonzero flow
def test_zero_flow_at_equal_pressure_and_sign(P, z):
    A = 1e-6 * z
    assert _flow(A, P, P) == 0.0
    if A > 1e-300:  # a denormal area underflows to zero flow
        assert _flow(A, P, 0.9 * P) > 0 and _flow(A, 0.9 * P, P) < 0
        assert _flow(A, P, 0.9 * P) == pytest.approx(-_flow(A, 0.9 * P, P), rel=1e-12)


@given(st.floats(1.5e5, 6e5), st.floats(0.0, 0.5), st.floats(0.0, 0.5))
def test_choked_flow_independent_of_downstream(Pu, r1, r2):
    a = _flow(2e-6, Pu, r1 * Pu)
    b = _flow(2e-6, Pu, r2 * Pu)
    assert a == b  # the choked branch of (6) has no P_d in it


def test_mass_balance():
    """V15: PV/RT against the RK4-integrated valve flows, <= 1e-6 relative."""
    res = PC.mass_balance(p)
    assert res.passed, res
    assert res.details["mass_moved_kg"] > 1e-3  # the check moved real air (6 g in 2 s)


def test_stick_slip():
    """V17: exact stick at 0.9 F_sf, break-away at 1.1 F_sf, F_f v <= 0, no friction-driven reversal."""
    res = PC.stick_slip(p)
    assert res.details["drift_below_Fsf_m"] == 0.0
    assert res.details["travel_above_Fsf_m"] > 0.0
    assert res.details["max_friction_power_W"] <= 0.0
    assert res.details["velocity_reversals_without_stop"] == 0
    assert res.details["stuck_samples"] > 0
    assert res.passed


def test_breakaway_threshold_sharp():
    # just below F_sf: stays exactly; just above: moves in the force direction
    for F, moves in ((p.F_sf - 0.01, False), (p.F_sf + 0.01, True), (-(p.F_sf + 0.01), True)):
        x0 = PC._state_with_force(p, F)
        x = PL.advance(x0, np.zeros(5), duration=0.01)
        assert (x[0] != 0.0) == moves
        if moves:
            assert np.sign(x[0]) == np.sign(F)


def test_step_halving_convergence():
    """V14: error falls with the step and is <= 1e-3 relative at 0.5 ms on the smooth case."""
    res = PC.convergence(p)
    sm = res.details["smooth_errors"]
    assert sm[0] > sm[1] > sm[2]
    assert sm[0] <= PC.RTOL_CONV
    ss = res.details["stick_slip_errors"]
    assert ss[0] > ss[2]
    assert res.passed


def test_end_stops():
    """V22: driven into each stop, the load stays within +/- L_S/2 with finite states."""
    res = PC.end_stops(p)
    assert res.figure == pytest.approx(0.5 * p.L_S, rel=0, abs=0)
    assert res.passed


def test_inputs_clipped_at_plant():
    x0 = equilibrium_state(p)
    a = PL.advance(x0, [2.0, -1.0, 0.0, 5.0, 100.0], duration=0.005)
    b = PL.advance(x0, [1.0, 0.0, 0.0, 1.0, p.F_e_max], duration=0.005)
    np.testing.assert_array_equal(a, b)


def test_nonfinite_input_rejected():
    with pytest.raises(ValueError):
        PL.advance(equilibrium_state(p), [np.nan, 0, 0, 0, 0])


def test_plant_error_on_nonphysical_state():
    x = equilibrium_state(p)
    x[2] = -1.0
    with pytest.raises(PlantError):
        PL.advance(x, np.zeros(5))


# -------------------------------------------------------- generated code vs sympy, high precision

_MP_DPS = 30
_rhs_sym = S.plant_rhs().subs(S.param_subs(p))
_args = [*S.STATES, *S.INPUTS, S.F_f]
_rhs_mp = sp.lambdify(_args, list(_rhs_sym), "mpmath")


def _mp_eval(x, u, Ff):
    with mpmath.workdps(_MP_DPS):
        vals = [mpmath.mpf(float(a)) for a in (*x, *u, Ff)]
        return np.array([float(v) for v in _rhs_mp(*vals)])


states = st.tuples(
    st.floats(-0.149, 0.149), st.floats(-2.0, 2.0), st.floats(0.6e5, 4.3e5), st.floats(0.6e5, 4.3e5),
    *[st.floats(0.0, 1.0)] * 4)
inputs = st.tuples(*[st.floats(0.0, 1.0)] * 4, st.floats(-30.0, 30.0))


@given(states, inputs, st.floats(-60.0, 60.0))
@example((0.0, 0.0, 239315.87688219664, 265684.12311780336, 0, 0, 0, 0), (0, 0, 0, 0, 0), 0.0)
@example((0.1, 0.5, 404000.0, 101000.0, 1, 1, 1, 1), (1, 1, 1, 1, 30), -13.0)
def test_generated_rhs_equals_sympy_high_precision(x, u, Ff):
    got = PL.rhs(np.array(x), np.array(u), Ff)
    ref = _mp_eval(x, u, Ff)
    # cancellation between terms limits float64 to ~1e-9 of each rate's typical magnitude
    scale = np.array([2.0, 10.0, 1e7, 1e7, 1e3, 1e3, 1e3, 1e3])
    tol = RTOL_HIGH_PRECISION * (np.abs(ref) + scale)
    assert np.all(np.abs(got - ref) <= tol), (got, ref)


@given(st.floats(-1.0, 1.0), st.floats(-60.0, 60.0))
@example(0.0, 17.999)
@example(0.0, 18.0)
@example(0.0, -25.0)
def test_generated_friction_equals_piecewise(v, F):
    expr = S.friction(S.v, S.F_e).subs(S.param_subs(p))  # F_e stands for the applied force here
    ref = float(expr.subs({S.v: v, S.F_e: F}))
    assert PL.friction(v, F) == pytest.approx(ref, rel=1e-12, abs=1e-12)


# ------------------------------------------------ the generated kernels' one body (issue 14 item 2)

def test_unchoked_factor_one_power_within_round_off():
    """(6)'s r**(1/K) sqrt(1 - r**((K-1)/K)) with one power (r**((K-1)/K) = r / r**(1/K)).

    Reference: 40-digit mpmath of the same expression with the kernels' float exponents. Both
    the one-power form and the two-power form it replaced lose accuracy only through the
    cancellation in 1 - r**((K-1)/K); measured on these 25,000 seeded ratios the relative error
    times (1 - r**((K-1)/K)) / eps is at most 0.46 (one power) and 0.27 (two powers). The bound
    asserted is 2 eps / (1 - r**((K-1)/K)) + 4 eps: round-off, not a different law.
    """
    from hpea_analysis.model._generated import unchoked_factor

    rng = np.random.default_rng(20261215)
    ratios = np.concatenate([rng.uniform(p.P_cr, 1.0, 20_000), 1 - 10 ** rng.uniform(-15, -1, 5_000)])
    a = 1 / p.K
    b = a * (p.K - 1)
    eps = np.finfo(float).eps
    with mpmath.workdps(40):
        for r in ratios:
            R = mpmath.mpf(float(r))
            c = 1 - R ** b
            exact = R ** a * mpmath.sqrt(max(0, c))
            got = unchoked_factor(float(r), a)
            assert abs(got - exact) <= (2 * eps / float(c) + 4 * eps) * exact, r


@given(states, inputs, st.floats(-60.0, 60.0))
@example((0.0, 0.0, 239315.87688219664, 265684.12311780336, 0, 0, 0, 0), (0, 0, 0, 0, 0), 0.0)
@example((0.1, 0.5, 404000.0, 101000.0, 1, 1, 1, 1), (1, 1, 1, 1, 30), -13.0)
def test_step_kernel_equals_rhs_and_valve_flows_bit_for_bit(x, u, Ff):
    """The kernel of the RK4 stages (state and result in rows of a work array) is the same
    generated body as ``rhs`` and ``valve_flows`` (codegen._plant_function): equal bits."""
    from hpea_analysis.model import plant as plant_mod

    x = np.array(x)
    u = np.array(u)
    w = np.full((plant_mod.WORK_ROWS, 8), np.nan)
    w[6] = x
    plant_mod._rhs_flows_rows(w, 6, u, Ff, PL._p, 2, 7)
    np.testing.assert_array_equal(w[2], PL.rhs(x, u, Ff))
    np.testing.assert_array_equal(w[7, :4], PL.valve_flows(x))
    np.testing.assert_array_equal(w[6], x)  # the state row is only read
