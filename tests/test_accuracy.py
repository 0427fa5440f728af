"""Linearization accuracy maps (V13) and the kappa identification."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from hpea_analysis.analysis import accuracy as A
from hpea_analysis.model import linear as L
from hpea_analysis.control.settings import MPC1Settings, MPC2Settings, default_settings_for, model_for
from hpea_analysis.params import TABLE1 as P
from hpea_analysis.model.plant import Plant, equilibrium_state

#: One 10 ms sample: the chamber pressure moves by a few kPa, which changes the flow (6) by a
#: few % against the model's constant gain; 10 % bounds that effect.
RTOL_ONE_STEP = 0.10
RTOL_ROUNDING = 1e-12


@pytest.fixture(scope="module")
def maps():
    return A.mpc1_maps(P, n_grid=4) + A.force_model_maps(P, n_grid=4)


def test_maps_cover_every_model_and_name_a_region(maps):
    keys = {(m.model, m.n_samples) for m in maps}
    for model in ("mpc1", "mpc1_secant", "mpc2", "mpc3"):
        assert (model, 1) in keys and (model, MPC2Settings().N_p) in keys
    for m in maps:
        assert m.failed == 0
        assert np.all(np.isfinite(m.err_F)) and np.all(m.err_F >= 0)
        j = m.to_json()
        assert 0.0 <= j["frac_F_below_10pct"] <= 1.0
        assert isinstance(j["region"], str) and j["region"]
    # lambda_8 = 10x the plant's secant: the Table 1 model is worse than the secant variant
    e1 = {(m.model, m.name, m.n_samples): np.median(m.err_F) for m in maps}
    assert e1[("mpc1", "pressures", 1)] > 5 * e1[("mpc1_secant", "pressures", 1)]


def test_one_step_error_at_op_is_the_orifice_gain_ratio():
    """From (16) with valves 1 and 4 at 0.5 for one sample, the F_p increment predicted by a
    linear orifice a z over the plant's is ~ a 0.5 / A_v(0.5) (the chamber rates are linear in
    A_v at fixed pressures): Table 1 lambda_8: 6.67 - 1; secant: 0.76 - 1."""
    op = L.operating_point(P)
    x0 = np.array([0.0, 0.0, op.P_A, op.P_B, 0.5, 0.0, 0.0, 0.5])
    u = A._ext(0.5)
    (eF1, _), (eF2, _) = A._mpc1_experiment(Plant(P), [model_for("mpc1", P), A.mpc1_secant_model(P)],
                                             P, x0, u, 1)
    fA, _ = L._orifice_fns()
    Av05 = float(fA(0.5, L._param_values(P, MPC1Settings().symbol_values(P))))
    assert eF1 == pytest.approx(abs(P.lambda_8 * 0.5 / Av05 - 1), rel=RTOL_ONE_STEP)
    sec = L.orifice_gains(P)["secant_m2"]
    assert eF2 == pytest.approx(abs(sec * 0.5 / Av05 - 1), rel=RTOL_ONE_STEP)


def test_predict_linear_equals_python_control_simulation():
    m = model_for("mpc3", P)
    U = np.tile([20.0, 3.0], (15, 1))
    X = A.predict_linear(m, [0.01, 0.0, 0.0], U)
    import control

    r = control.forced_response(m.sys, T=np.arange(16) * m.Ts, U=np.vstack([U, U[-1:]]).T,
                                X0=[0.01, 0.0, 0.0], return_states=True)
    assert_allclose(X.T, r.states, rtol=RTOL_ROUNDING, atol=1e-15)


def test_psi_at_op_by_hand():
    """Psi (23) for charging A at (16), valve 1 open (z = 1, A_v(1) = 4.95e-6 m^2, unchoked):
    RT/(A_A L_A) C_2 C_f A_v P_s/sqrt(T) r^(1/K) sqrt(1 - r^((K-1)/K)), r = P_A/P_s."""
    op = L.operating_point(P)
    r = op.P_A / P.P_s
    LA = P.L_S / 2 + P.L_DV
    mdot = P.C_2 * P.C_f * 4.95e-6 * P.P_s / np.sqrt(P.T) * r ** (1 / P.K) * np.sqrt(1 - r ** ((P.K - 1) / P.K))
    psi = P.R * P.T / (P.A_A * LA) * mdot
    got = A.psi_at_op(P)
    assert got["charge_A"]["Psi_Pa_s"] == pytest.approx(psi, rel=1e-9)  # A_v(1) = 4.95e-6 to 1e-15
    assert got["charge_A"]["kappa_1_s"] == pytest.approx(psi * P.K_pp, rel=1e-9)


def test_first_order_fit_recovers_known_kappa():
    """The fit of (24) on a synthetic response with kappa = 70 1/s and 2 ms dead time."""
    t = np.arange(0, 0.15, 0.001)
    F = 10.0 * (1 - np.exp(-70.0 * np.clip(t - 0.002, 0, None)))
    g, k, td, rms = A._fit_first_order(t, F, 0.0, 10.0)
    assert k == pytest.approx(70.0, rel=1e-6)
    assert td == pytest.approx(0.002, rel=1e-4)
    assert g == pytest.approx(1.0, rel=1e-8)


#: Drift bound at rest [N]. The PI errors at (16) are rounding-level (~1e-10 Pa), but (7) jumps
#: to A_v(0+) = 1.25e-9 m^2 (2.5e-4 of A_v(1)) for any z > 0, so a rounding-level command leaks
#: at most ~2.5e-4 Psi ~ 600 Pa/s per chamber: over 50 ms ~30 Pa, i.e. ~0.03 N of force.
F_REST_DRIFT_N = 0.05


def test_pi_loop_at_rest_stays_at_rest():
    """From (16) with F_p,d = 0 the loop stays at rest (up to the leak through (7)'s jump)."""
    t, X = A.pi_loop_response(P, equilibrium_state(P), 0.0, 0.05)
    F = (X[:, 2] - P.P_atm) * P.A_A - (X[:, 3] - P.P_atm) * P.A_B
    assert np.max(np.abs(F)) < F_REST_DRIFT_N
    # the PI answers the leak with openings deep inside (7)'s dead band (A_v < 1 % of A_v(1)
    # for z < 0.12): they stay below 1e-2
    assert np.max(X[:, 4:]) < 1e-2
    assert np.all(X[:, 1] == 0.0)  # the load stays stuck (|F| << F_sf)


def test_identified_kappa_tracks_the_step():
    """PI integral action: a 10 N step settles (final fraction within 5 % of 1 over 150 ms,
    blocked load), and the identified rate is positive and finite."""
    fits = A.identify_kappa(P, amplitudes=(10.0,), loads=("blocked",))
    f = fits[0]
    assert abs(f.final_fraction - 1.0) < 0.05
    assert 0.0 < f.kappa_fit_1_s < 1e4 and np.isfinite(f.kappa_t63_1_s)


def test_accuracy_checks_are_data_and_match_the_report_section():
    """V13 computed in analysis; the report's accuracy section renders the same record."""
    from hpea_analysis.report import ReportContext
    from hpea_analysis.report.sections.accuracy import accuracy_section

    acc = A.accuracy_analysis(P, quick=True)
    assert [c.id for c in acc.checks] == ["V13"]
    assert set(acc.frac_F_below_10pct) == {f"{m.model}|{m.name}|{m.n_samples}" for m in acc.maps}
    assert acc.kappa_blocked_1_s and acc.kappa_free_1_s
    ctx = ReportContext(quick=True)
    ctx.cache["accuracy_analysis"] = acc
    sec = accuracy_section(ctx)
    assert sec.checks == acc.checks
    assert sec.results["frac_F_below_10pct"] == acc.frac_F_below_10pct
