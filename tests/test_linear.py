"""Linear models (12)-(16): Jacobians vs finite differences (V11), Euler (13), operating point
(16), the 16 valve-mode versions, the full-plant linearization and lift."""

import itertools

import control
import numpy as np
import pytest
import sympy as sp
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose, assert_array_equal

from hpea_analysis.model import linear as L
from hpea_analysis.model import symbolic as S
from hpea_analysis.control.settings import MPC1Settings, model_for
from hpea_analysis.params import TABLE1 as P
from hpea_analysis.model.plant import Plant, equilibrium_state

#: V11 threshold: scaled relative error of the Jacobian vs central differences.
RTOL_JACOBIAN = 1e-5
#: Relative step of the central differences: truncation ~ h^2 (1e-12), roundoff ~ eps/h (1e-10).
FD_STEP = 1e-6
#: Typical magnitude of each state and input (the scaling of the V11 error).
X_SCALE = np.array([0.15, 1.0, 1e5, 1e5, 1.0, 1.0, 1.0, 1.0])
U_SCALE = np.array([1.0, 1.0, 1.0, 1.0, 30.0])
#: Two evaluations of the same expression in different algebraic forms (lambdify vs subs).
RTOL_ROUNDING = 1e-12
#: Distance of a pressure ratio from a kink of (6) (P_cr, or 1) kept by the V11 property.
KINK_MARGIN = 0.02

PLANT = Plant(P)


def _scaled_err(J, Jfd, col_scale):
    """max_ij |J - J_fd|_ij * s_j / max_j |J_ij s_j| (row-normalized, dimensionless)."""
    E = np.abs(J - Jfd) * col_scale
    row = np.max(np.abs(J) * col_scale, axis=1, keepdims=True)
    row[row == 0] = 1.0
    return float(np.max(E / row))


def _central_fd(x, u, F_f):
    """Central differences of the numeric (numba) plant right-hand side."""
    Jx = np.zeros((8, 8))
    Ju = np.zeros((8, 5))
    for j in range(8):
        h = FD_STEP * max(abs(x[j]), X_SCALE[j])
        d = np.zeros(8)
        d[j] = h
        Jx[:, j] = (PLANT.rhs(x + d, u, F_f) - PLANT.rhs(x - d, u, F_f)) / (2 * h)
    for j in range(5):
        h = FD_STEP * max(abs(u[j]), U_SCALE[j])
        d = np.zeros(5)
        d[j] = h
        Ju[:, j] = (PLANT.rhs(x, u + d, F_f) - PLANT.rhs(x, u - d, F_f)) / (2 * h)
    return Jx, Ju


def _away_from_kinks(PA, PB):
    ratios = (PA / P.P_s, P.P_atm / PA, PB / P.P_s, P.P_atm / PB)
    return all(abs(r - P.P_cr) > KINK_MARGIN and abs(r - 1.0) > KINK_MARGIN for r in ratios)


pressure = st.floats(1.05 * P.P_atm, 0.95 * P.P_s)
opening = st.floats(0.05, 1.0)  # |z| > 0: away from the kink of (7) at z = 0


@given(x_p=st.floats(-0.12, 0.12), v=st.floats(-0.5, 0.5), PA=pressure, PB=pressure,
       z=st.tuples(opening, opening, opening, opening), uv=st.tuples(*[st.floats(0.0, 1.0)] * 4),
       F_e=st.floats(-30.0, 30.0), F_f=st.floats(-20.0, 20.0))
def test_plant_jacobian_matches_central_differences_hypothesis(x_p, v, PA, PB, z, uv, F_e, F_f):
    """V11: symbolic Jacobians (12) of the full plant vs central differences of the numeric plant."""
    if not _away_from_kinks(PA, PB):
        PA, PB = L.operating_point(P).P_A, L.operating_point(P).P_B  # (16) is away from every kink
    x = np.array([x_p, v, PA, PB, *z])
    u = np.array([*uv, F_e])
    J = L.plant_jacobian(P, x, u, friction="given", F_f=F_f)
    Jx, Ju = _central_fd(x, u, F_f)
    assert _scaled_err(J.A, Jx, X_SCALE) <= RTOL_JACOBIAN
    assert _scaled_err(J.B, Ju, U_SCALE) <= RTOL_JACOBIAN
    # the lambdified right-hand side is the numeric plant's
    assert_allclose(J.f, PLANT.rhs(x, u, F_f), rtol=RTOL_ROUNDING, atol=1e-6)


def test_sliding_friction_enters_as_viscous_coefficient():
    """Slip branch of (2): d(dv/dt)/dv = -C_v/m_L = -44.4/10 = -4.44 1/s (Table 1)."""
    x = equilibrium_state(P)
    x[1] = 0.1
    J = L.plant_jacobian(P, x, np.zeros(5), friction="sliding")
    assert_allclose(J.A[1, 1], -4.44, rtol=RTOL_ROUNDING)
    # and the kinetic friction force -F_kf sign(v) - C_v v is in f: (-13 - 4.44) N / 10 kg
    assert_allclose(J.f[1], (-13.0 - 44.4 * 0.1) / 10.0, rtol=RTOL_ROUNDING)


def test_operating_point_16_by_hand():
    """(16): (P_A - P_atm) A_A = (P_B - P_atm) A_B and (P_A + P_B)/2 = P_mid; by hand
    a + b = 2 (252500 - 101000) = 303000, a = 303000 A_B / (A_A + A_B)."""
    op = L.operating_point(P)
    a = 303000.0 * P.A_B / (P.A_A + P.A_B)
    assert_allclose(op.P_A, 101000.0 + a, rtol=RTOL_ROUNDING)
    assert_allclose(op.P_A, 239315.88, atol=0.01)  # lead's figure, 2 decimals
    assert_allclose(op.P_B, 265684.12, atol=0.01)
    assert op.x_p == 0.0 and op.v == 0.0 and op.u_v == (0.0, 0.0, 0.0, 0.0) and op.F_e == 0.0


@pytest.mark.parametrize("name", ["mpc1", "mpc2", "mpc3"])
def test_euler_matrices_are_exactly_I_plus_Ts_Ac(name):
    """(13a)-(13d): A_d = I + T_s A_c, B_d = T_s B_c, C_d = C_c, D_d = D_c (same float ops)."""
    m = model_for(name, P)
    assert m.Ts == MPC1Settings().Ts
    assert_array_equal(m.A, np.eye(m.Ac.shape[0]) + MPC1Settings().Ts * m.Ac)
    assert_array_equal(m.B, MPC1Settings().Ts * m.Bc)
    assert_array_equal(m.C, m.Cc)
    assert_array_equal(m.D, m.Dc)
    assert m.sys.dt == MPC1Settings().Ts


def test_mpc1_lambdified_equals_sympy_substitution():
    """The fast (lambdified) MPC1 matrices equal sympy's subs/evalf of the same Jacobians."""
    op = L.operating_point(P)
    xs, us, f, g = S.mpc1_model()
    point = dict(zip(list(xs), op.x_mpc1)) | dict(zip(list(us), op.u_mpc1))
    ref = L._build("ref", xs, us, f, g, S.param_subs(P, MPC1Settings().symbol_values(P)), point, MPC1Settings().Ts, ("a",) * 4, ("b",) * 5,
                   ("c",) * 2, op.x_mpc1, op.u_mpc1)
    m = model_for("mpc1", P)
    assert_allclose(m.Ac, ref.Ac, rtol=RTOL_ROUNDING, atol=0)
    assert_allclose(m.Bc, ref.Bc, rtol=RTOL_ROUNDING, atol=0)
    assert_allclose(m.affine, ref.affine, rtol=0, atol=1e-12)


def test_mpc1_choked_valve_gain_by_hand():
    """b12 of (A2) at (16), choked valve 2: -C_1 C_f R lambda_8 P_A sqrt(T) / (A_A (L_S/2 + L_DV))."""
    op = L.operating_point(P)
    b12 = -P.C_1 * P.C_f * P.R * P.lambda_8 * op.P_A * np.sqrt(P.T) / (P.A_A * (P.L_S / 2 + P.L_DV))
    assert_allclose(model_for("mpc1", P).Bc[0, 1], b12, rtol=RTOL_ROUNDING)
    # the affine term T_s f(x_op, u_op) vanishes at (16) (valves closed, forces balanced)
    assert_allclose(model_for("mpc1", P).affine, 0.0, atol=1e-12)


def test_valve_modes_and_regions():
    """(16): P_A/P_s = 0.592, P_B/P_s = 0.658 > P_cr: valves 1, 3 unchoked; 2, 4 choked.
    Per chamber 3 of 4 mode pairs exist (both unchoked needs P > P_cr P_s and P < P_atm/P_cr,
    impossible since P_cr P_s = 213.3 kPa > P_atm/P_cr = 191.3 kPa): 3 x 3 = 9 of 16."""
    op = L.operating_point(P)
    assert L.valve_modes(op.P_A, op.P_B, P) == L.VALVE_MODES_AT_OP
    reg = L.mode_region(L.VALVE_MODES_AT_OP, P)
    assert reg[0][0] <= op.P_A <= reg[0][1] and reg[1][0] <= op.P_B <= reg[1][1]
    n = sum(all(r is not None for r in L.mode_region(m, P))
            for m in itertools.product((L.CHOKED, L.UNCHOKED), repeat=4))
    assert n == 9


@pytest.mark.parametrize("PA,PB", [(150e3, 300e3), (200e3, 120e3), (350e3, 205e3), (239e3, 266e3)])
def test_version_model_equals_piecewise_model_in_its_region(PA, PB):
    """The version of f chosen by the pressures equals the Piecewise MPC1 model there."""
    modes = L.valve_modes(PA, PB, P)
    u = np.array([0.3, 0.2, 0.4, 0.1, 5.0])
    x = np.array([PA, PB, 0.02, 0.1])
    a = L.mpc1_matrices(P, x, u, values=MPC1Settings().symbol_values(P))
    b = L.mpc1_matrices(P, x, u, modes=modes, values=MPC1Settings().symbol_values(P))
    for Ma, Mb in zip(a, b):
        assert_allclose(Ma, Mb, rtol=RTOL_ROUNDING, atol=0)


def test_plant_rhs_with_area_is_the_plant():
    """With the fit (7) the exchangeable-orifice right-hand side is symbolic.plant_rhs itself."""
    assert L.plant_rhs_with_area(S.orifice_area) == S.plant_rhs()


def test_orifice_gains_by_hand():
    """(7) at z = 1: (0.585 - 7.51 + 38.1 - 46.9 + 18.2)(1 - tanh(-21.3 + 3.42)) = 2.475 x 2
    = 4.95 fit units = 4.95e-6 m^2 (fit unit 1e-6 m^2)."""
    g = L.orifice_gains(P)
    assert_allclose(g["A_v_at_1_m2"], 4.95e-6, rtol=1e-12)
    assert 0.0 < g["z_tangent_max"] < 1.0 and g["tangent_max_m2"] > g["secant_m2"]


def test_linearized_plant_valve_gain_equals_plant_rate_at_full_opening():
    """With the secant orifice A_v(1) z, the B-path z_1 -> dP_A/dt at (16) equals the plant's
    own dP_A/dt with valve 1 fully open (flow (6) is linear in A_v at fixed pressures)."""
    lin = L.linearize_plant(P, orifice="secant")
    x = equilibrium_state(P)
    x[4] = 1.0
    u = np.zeros(5)
    u[0] = 1.0
    assert_allclose(lin.Ac[2, 4], PLANT.rhs(x, u, 0.0)[2], rtol=RTOL_ROUNDING)
    # spool lag (8): dz/dt = (u - z)/tau_v
    assert_allclose(lin.Ac[4, 4], -1.0 / P.tau_v, rtol=RTOL_ROUNDING)
    assert_allclose(lin.Bc[4, 0], 1.0 / P.tau_v, rtol=RTOL_ROUNDING)


def test_lift_equals_held_input_simulation():
    """lift(sys, n): one slow step equals n fast steps of the original with the input held."""
    sys = control.ss([[0.9, 0.1], [-0.2, 0.95]], [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]], 0.001)
    n = 10
    sl = L.lift(sys, n)
    u = np.ones(n * 5)
    r = control.forced_response(sys, T=np.arange(n * 5) * 0.001, U=u, X0=[0.3, -0.1])
    rl = control.forced_response(sl, T=np.arange(5) * 0.01, U=np.ones(5), X0=[0.3, -0.1])
    assert_allclose(rl.states, r.states[:, ::n], rtol=1e-12, atol=1e-14)
    assert sl.dt == pytest.approx(0.01)


def test_jacobian_rejects_bad_shapes_and_reports_nonfinite():
    with pytest.raises(ValueError, match="shape"):
        L.plant_jacobian(P, np.zeros(7), np.zeros(5))
    with pytest.raises(ValueError, match="non-finite"):
        x = equilibrium_state(P)
        x[2] = np.nan  # a NaN state must not come back as a finite-looking Jacobian
        x[4] = 0.5
        L.plant_jacobian(P, x, np.zeros(5))


def test_symbolic_jacobian_of_mpc2_is_A4_A5():
    """sympy Jacobians of MPC2's model: [[0, 1], [0, -C_v_hat/m]] and [[0, 0], [1/m, 1/m]]."""
    xs, us, f, g = S.mpc2_model()
    Ac, Bc, Cc, Dc = L.symbolic_jacobians(f, g, xs, us)
    assert sp.simplify(Ac - sp.Matrix([[0, 1], [0, -S.Cv_hat / S.m_hat]])) == sp.zeros(2, 2)
    assert sp.simplify(Bc - sp.Matrix([[0, 0], [1 / S.m_hat, 1 / S.m_hat]])) == sp.zeros(2, 2)
    assert Cc == sp.Matrix([[1, 0]]) and Dc == sp.zeros(1, 2)
