"""Loop analysis (V3-V5): margins and bandwidths cross-checked by an independent evaluation of
the frequency response; closed-loop poles of the MPC laws; the PI and PD gains."""

import math

import control
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.optimize import brentq

from hpea_analysis.analysis import loops as AN
from hpea_analysis.model import linear as L
from hpea_analysis.control.pressure import PressureLaws
from hpea_analysis.control.settings import model_for
from hpea_analysis.params import TABLE1 as P

#: Margins from python-control's FRD interpolation (2000 log points) vs root-finding on the
#: exact response: the spline's error at the crossover is well below 0.05 deg / 0.01 dB.
PM_TOL_DEG = 0.05
GM_TOL_DB = 0.01
#: Relative tolerance on a crossover/bandwidth frequency found by two different root searches.
RTOL_FREQ = 1e-3
RTOL_ROUNDING = 1e-12


def _H(sys, w):
    """Independent frequency response C (e^{jwT} I - A)^{-1} B + D of a discrete SISO system."""
    A, B, C, D = (np.asarray(M, float) for M in (sys.A, sys.B, sys.C, sys.D))
    z = np.exp(1j * w * sys.dt)
    return (C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, B) + D)[0, 0]


def _margins_by_hand(Li):
    """PM at |L| = 1 and GM at arg L = -180 deg, by bracketing on a grid and brentq."""
    w = np.logspace(-2, math.log10(0.999 * math.pi / Li.dt), 20000)
    H = np.array([_H(Li, x) for x in w])
    mag = np.abs(H)
    pm = gm = math.inf
    idx = np.nonzero(np.diff(np.sign(mag - 1.0)))[0]
    for i in idx:
        wc = brentq(lambda x: abs(_H(Li, x)) - 1.0, w[i], w[i + 1], xtol=1e-12)
        pm = min(pm, 180.0 + math.degrees(np.angle(_H(Li, wc))))
    im = np.imag(H)
    idx = np.nonzero((np.diff(np.sign(im)) != 0) & (np.real(H[:-1]) < 0))[0]
    for i in idx:
        wp = brentq(lambda x: np.imag(_H(Li, x)), w[i], w[i + 1], xtol=1e-12)
        gm = min(gm, -20 * math.log10(abs(_H(Li, wp))))
    return gm, pm


@pytest.fixture(scope="module")
def loops():
    lps, info = AN.build_loops(P)
    return {lp.name: lp for lp in lps}, info


@pytest.mark.parametrize("name,channel", [("inner/extend/secant", 0), ("linear/payload", 0),
                                          ("mpc2/full/extend", 0)])
def test_margins_match_independent_frequency_response(loops, name, channel):
    lp = loops[0][name]
    rec = AN.analyze(lp)[channel]
    Li = AN.loop_at_a_time(lp.P, lp.K)[channel]
    gm, pm = _margins_by_hand(Li)
    assert rec.pm_deg == pytest.approx(pm, abs=PM_TOL_DEG)
    if math.isfinite(gm):
        assert rec.gm_db == pytest.approx(gm, abs=GM_TOL_DB)
    else:
        assert math.isinf(rec.gm_db)
    # the disk margin (skew 0) never exceeds what the classical margins allow: a disk margin
    # alpha guarantees a gain margin of (2 + alpha)/(2 - alpha) (python-control's DGM)
    assert rec.disk_gm_db <= rec.gm_db + 1e-9


def test_bandwidth_of_first_order_discrete_system_by_hand():
    """H(z) = (1 - a)/(z - a): |H|^2 = (1-a)^2 / (1 - 2a cos wT + a^2) = 1/2 at the -3 dB point
    (dB drop exactly -3, i.e. 10^(-3/20)): cos wT = (1 + a^2 - (1-a)^2 / g^2) / (2a), g = 10^(-3/20)."""
    a, T = 0.9, 0.01
    sys = control.tf([1 - a], [1, -a], T)
    g = 10 ** (-3 / 20)
    w_exact = math.acos((1 + a * a - (1 - a) ** 2 / g ** 2) / (2 * a)) / T
    assert AN.bandwidth(sys) == pytest.approx(w_exact, rel=1e-9)
    # continuous systems go straight to python-control
    assert AN.bandwidth(control.tf([10.0], [1.0, 10.0])) == pytest.approx(
        10.0 * math.sqrt(1 / g ** 2 - 1), rel=1e-6)


def test_bandwidth_matches_independent_evaluation(loops):
    """Inner closed loop F_p,d -> F_p: analysis.bandwidth vs brentq on |T(e^{jwT})| / |T(1)|."""
    lp = loops[0]["inner/extend/secant"]
    T = control.ss(lp.T.A, lp.T.B[:, [0]], lp.T.C[[lp.bw_output], :], lp.T.D[[lp.bw_output]][:, [0]],
                   lp.T.dt)
    dc = abs(_H(T, 0.0))
    target = dc * 10 ** (-3 / 20)
    w = np.logspace(-1, math.log10(0.999 * math.pi / T.dt), 5000)
    mag = np.array([abs(_H(T, x)) for x in w])
    i = int(np.argmax(mag < target))
    wb = brentq(lambda x: abs(_H(T, x)) - target, w[i - 1], w[i], xtol=1e-12)
    assert AN.bandwidth(T) == pytest.approx(wb, rel=RTOL_FREQ)
    assert dc == pytest.approx(1.0, rel=1e-6)  # PI integral: no steady-state force error


@pytest.mark.parametrize("name", ["mpc1", "mpc2", "mpc3"])
def test_mpc_unconstrained_loops_stable_on_own_model(name):
    """V3: poles of [[A + B K_x, B K_u], [K_x, K_u]] (assembled here with numpy) equal those of
    analysis' closed loop, and lie inside the unit circle."""
    from hpea_analysis.control.mpc import build_mpc

    m = model_for(name, P)
    law = build_mpc(name, P).unconstrained_law()
    Acl = np.block([[m.A + m.B @ law.K_x, m.B @ law.K_u], [law.K_x, law.K_u]])
    ev = np.sort_complex(np.linalg.eigvals(Acl))
    cl = AN.mpc_closed_loop_on_model(law, m)
    assert_allclose(np.sort_complex(np.asarray(cl.poles())), ev, rtol=1e-9, atol=1e-12)
    assert np.max(np.abs(ev)) < 1.0


def test_mpc1_law_on_plant_depends_on_the_orifice_gain():
    """MPC1's model assumes the valve gain lambda_8 = 5e-5 m^2. On the linearized plant with that
    gain its unconstrained law is stable; with the plant's own secant (4.95e-6 m^2, 10x smaller)
    the loop is unstable (a finding reported by the loop section, V3)."""
    from hpea_analysis.control.mpc import build_mpc

    m = model_for("mpc1", P)
    K = AN.mpc_controller(build_mpc("mpc1", P).unconstrained_law(), m)

    def rho(slope):
        Pd = L.linearize_plant(P, orifice=slope).sampled(m.Ts)
        order = [list(Pd.output_labels).index(s) for s in ("P_A", "P_B", "x_p", "v")]
        Pm = control.ss(Pd.A, Pd.B, Pd.C[order, :], Pd.D[order, :], Pd.dt)
        return float(np.max(np.abs(control.feedback(Pm, K, sign=+1).poles())))

    assert rho(P.lambda_8) < 1.0
    assert rho(L.orifice_gains(P)["secant_m2"]) > 1.0


def test_pi_transfer_function_equals_the_pressure_law():
    """The discrete PI of the loop analysis, K_pp + K_Ip T/2 (z+1)/(z-1), reproduces (21) with the
    trapezoidal integral of PressureController on an error sequence inside the integral bound."""
    parts = AN.inner_loop_parts(P)
    laws = PressureLaws(P)
    e = 1e3 * np.sin(np.arange(50) * 0.3)  # [Pa]; integral stays far below Gamma = 5000 Pa s
    I, prev, u_law = 0.0, None, []
    for ek in e:
        if prev is not None:
            I += 0.5 * P.Ts_pi * (ek + prev)
        prev = ek
        u_law.append(laws.pi(ek, I))
    r = control.forced_response(parts["pi"], T=np.arange(50) * P.Ts_pi, U=e)
    # (21)'s sum starts at eta = 2: the TF's first sample adds K_Ip T/2 e(0), a constant offset
    offset = P.K_Ip * P.Ts_pi / 2 * e[0]
    assert_allclose(np.squeeze(r.outputs) - offset, u_law, rtol=1e-9, atol=1e-12)


def test_linear_controller_gains_from_26_27():
    """(26)-(27) with x_d = v_d = a_d = 0: F_p,d = -K_Pc x + (C_v_hat - K_Dc) v,
    F_e = -K_Pm x - K_Dm v (Table 1: 2000, 35.52 - 30, 500, 50)."""
    Ky, Kr = AN.linear_controller_gains(P)
    assert_allclose(Ky, [[-2000.0, 35.52 - 30.0], [-500.0, -50.0]], rtol=RTOL_ROUNDING)
    assert_allclose(Kr, [[2000.0], [500.0]], rtol=RTOL_ROUNDING)


def test_every_loop_reports_poles_margins_and_bandwidth(loops):
    lps, info = loops
    assert info["available"]
    families = {lp.family for lp in lps.values()}
    assert families == {"inner", "linear", "mpc1", "mpc2", "mpc3"}
    rec = AN.analyze(lps["mpc3/own"])
    j = rec[0].to_json()
    for key in ("poles", "stable", "gm_db", "pm_deg", "bandwidth_rad_s"):
        assert key in j
    assert j["stable"] and math.isfinite(j["bandwidth_rad_s"]) and j["bandwidth_rad_s"] > 0


def test_loop_checks_are_data_and_match_the_report_section():
    """V3-V5 computed in analysis (no report import); the report's loop section records the same."""
    from hpea_analysis.report import ReportContext
    from hpea_analysis.report.sections.loops import loops_section

    la = AN.loop_analysis(P, quick=True)
    assert [c.id for c in la.checks] == ["V3", "V4", "V5"]
    assert la.records and la.bw_ratios and la.inner_bw_rad_s > 0
    ctx = ReportContext(quick=True)
    ctx.cache["analysis_loops"] = la
    sec = loops_section(ctx)
    assert sec.checks == la.checks
    again = AN.loop_checks(P, quick=True)
    assert [(c.id, c.figure, c.passed) for c in again] == [(c.id, c.figure, c.passed) for c in la.checks]
