"""Constraint-handling properties of the offset-free MPC (V2, V6-V10 as for MPC3), hypothesis-driven.

The same properties tests/test_properties_mpc.py asserts for MPC3, over the same kind of draws
(operating envelope and its edges, reference previews, previous inputs, perturbed plants), with
what the offset-free MPC adds to a sample drawn too: the filter's velocity, force and the two
disturbance estimates (|d_v|, |d_p| up to 40 N, beyond the 18 N static friction), and reference
velocity / acceleration previews consistent with the drawn shape (the targets' feedforward).

* every QP answer is solved, carries our KKT certificate <= 1e-6 (V6), stays within its input
  bounds (V7) and, with ``rate_bounds=True``, within (19) (V8); PIQP and DAQP agree (V25);
* with no bound active the QP answer is the closed-form law (V2);
* soft state bounds are exact where the hard problem is feasible (V9, the LP oracle);
* every closed-loop sample's input is usable and within bounds, no solver failure or fallback,
  on perturbed plants from random states (V7/V8 applied, V10); conflicting settings are
  rejected at build (V10).

ci profile: 500 examples per property and backend; the fuzz profile (`make fuzz`) 20,000.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest
from hypothesis import event, example, given
from hypothesis import strategies as st

from hpea_analysis import verification as V
from hpea_analysis.constants import BACKENDS
from hpea_analysis.control.base import Observation
from hpea_analysis.control.mpc import MPCSettings, MPCSettingsError, soft_state_bounds
from hpea_analysis.control.offset_free import build_ofmpc
from hpea_analysis.control.settings import OFMPCSettings, nominal_model_settings
from hpea_analysis.params import TABLE1, ParameterError
from hpea_analysis.verification.backends import compare_backends
from hpea_analysis.verification.draws import PLANT_VARIANTS, variant_params

P = TABLE1
TOL_KKT, TOL_BOUND, TOL_RATE, TOL_SLACK = V.KKT_TOL, V.BOUND_TOL, V.RATE_TOL, V.SLACK_TOL
#: Closed-loop run length in controller samples (as for MPC3 in tests/test_properties_mpc.py).
N_SAMPLES = 20
#: Largest disturbance estimate drawn [N] (beyond the static friction F_sf = 18 N and F_e_max).
D_MAX = 40.0

#: The plant variants (hpea_analysis.verification.draws.PLANT_VARIANTS; the model keeps the
#: nominal mass and friction).
VARIANTS = PLANT_VARIANTS


#: the shared PressureLaws cache of tests/conftest.py (hundreds of short closed loops)
pytestmark = pytest.mark.usefixtures("cached_pressure_laws")


@functools.lru_cache(maxsize=None)
def controller(variant: str, backend: str = "piqp", rate_bounds: bool = False):
    pp = variant_params(variant)
    s = nominal_model_settings("ofmpc", P, pp, OFMPCSettings(backend=backend))
    return build_ofmpc(pp, s, edit=(lambda s3: s3.with_rate_bounds()) if rate_bounds else None)


unit = st.floats(0.0, 1.0)


@st.composite
def qp_sample(draw, m, p):
    """``(obs, u_prev, x_est)`` for the offset-free MPC ``m`` on plant ``p``: the observation
    as tests/test_properties_mpc.py draws it (with v_d, a_d of the drawn reference shape), a
    previous input within the bounds and a filter estimate near the observation."""
    half = 0.5 * p.L_S
    span = p.P_s - p.P_atm
    if draw(st.booleans()):  # near a stop, moving towards it; pressures near a bound
        side = draw(st.sampled_from([-1.0, 1.0]))
        x_p = side * half * draw(st.floats(0.9, 1.0))
        v = side * draw(st.floats(0.0, 0.6))
        PA, PB = (draw(st.sampled_from([p.P_atm, p.P_s])) + draw(st.floats(-0.03, 0.03)) * span
                  for _ in range(2))
    else:
        x_p = draw(st.floats(-0.93, 0.93)) * half
        v = draw(st.floats(-0.5, 0.5))
        PA, PB = p.P_atm + draw(unit) * span, p.P_atm + draw(unit) * span
    N = m.horizon
    k = np.arange(N + 1) * m.Ts
    x0 = float(np.clip(x_p + draw(st.floats(-0.05, 0.05)), -0.95 * half, 0.95 * half))
    shape = draw(st.sampled_from(["constant", "ramp", "sine"]))
    v_d = a_d = np.zeros(N + 1)
    if shape == "constant":
        x_d = np.full(N + 1, x0)
    elif shape == "ramp":
        slope = draw(st.floats(-0.4, 0.4))
        x_d, v_d = x0 + slope * k, np.full(N + 1, slope)
    else:
        A, f, ph = draw(st.floats(0.0, 0.05)), draw(st.floats(0.5, 5.0)), draw(st.floats(0.0, 6.3))
        w = 2 * np.pi * f
        x_d = x0 + A * np.sin(w * k + ph)
        v_d, a_d = A * w * np.cos(w * k + ph), -A * w * w * np.sin(w * k + ph)
    x_d = np.clip(x_d, -half, half)
    lo, hi = np.asarray(m.settings.u_min, float), np.asarray(m.settings.u_max, float)
    u_prev = lo + np.array([draw(unit) for _ in lo]) * (hi - lo)
    obs = Observation.from_state(p, (x_p, v, max(PA, 0.5 * p.P_atm), max(PB, 0.5 * p.P_atm)), x_d,
                                 v_d=v_d, a_d=a_d)
    x_est = np.array([x_p + draw(st.floats(-1e-3, 1e-3)), v + draw(st.floats(-0.1, 0.1)),
                      obs.F_p + draw(st.floats(-5.0, 5.0)), draw(st.floats(-D_MAX, D_MAX)),
                      draw(st.floats(-D_MAX, D_MAX))])
    return obs, u_prev, x_est


def model_data(m, obs, u_prev, x_est):
    """``(theta state part, r_stack, u_prev)`` of one sample (model coordinates)."""
    return m.theta_state(obs, x_est), m.reference_stack(obs)[0], np.asarray(u_prev, float)


# ---------------------------------------------------------------------------- V6, V7, V8, V25

@pytest.mark.parametrize("rate_bounds", [False, True], ids=["default", "rate_bounds"])
@pytest.mark.parametrize("backend", BACKENDS)
@given(data=st.data(), variant=st.sampled_from(sorted(VARIANTS)))
def test_property_qp_certificate_and_bounds(backend, rate_bounds, data, variant):
    """V6, V7, V8 (each backend): every QP answer solved, certified, within its input bounds
    and, with rate bounds (19), within them against the previous input."""
    p = variant_params(variant)
    m = controller(variant, backend, rate_bounds=rate_bounds)
    obs, u_prev, x_est = data.draw(qp_sample(m, p))
    x, r, up = model_data(m, obs, u_prev, x_est)
    sol = m.solve_qp(x, r, up)
    assert sol.status == "solved", sol.qp.message
    assert sol.qp.kkt_max_rel <= TOL_KKT  # V6, our own certificate
    assert sol.qp.max_bound_violation <= TOL_BOUND  # V7 in the QP's variables
    ex_u, ex_d = V.plan_excess(m, sol, u_prev)
    assert ex_u <= TOL_BOUND  # V7 in input units (fractions of each input's scale)
    assert ex_d <= TOL_RATE  # V8 (0 without rate bounds)


@given(data=st.data(), variant=st.sampled_from(sorted(VARIANTS)))
def test_property_backends_agree(data, variant):
    """V25: the same QP on PIQP and DAQP, both certified, first inputs within the certified
    tolerance (:func:`hpea_analysis.verification.backends.certified_error`)."""
    p = variant_params(variant)
    pair = {b: controller(variant, b) for b in BACKENDS}
    obs, u_prev, x_est = data.draw(qp_sample(pair["piqp"], p))
    comp, sols = compare_backends(pair, *model_data(pair["piqp"], obs, u_prev, x_est))
    assert comp.both_solved, (comp.piqp_status, comp.daqp_status)
    assert comp.agree, (comp.first_input_diff, comp.certified_tol)


# ---------------------------------------------------------------------------- V2

@given(data=st.data())
def test_property_unconstrained_qp_equals_linear_law(data):
    """V2: wherever the closed-form law's plan keeps every input strictly inside its bounds
    (margin 1e-3 of the scale), the QP answer equals the law within 1e-6 of each input's scale."""
    m = controller("nominal")
    q, law, s = m.qp, m.unconstrained_law(), m.settings
    obs, u_prev, x_est = data.draw(qp_sample(m, P))
    mid = 0.5 * (np.asarray(s.u_min) + np.asarray(s.u_max))
    u_prev = mid + 0.1 * (u_prev - mid)
    x_est = np.array([obs.x_p, 0.1 * obs.v, 0.1 * obs.F_p, 0.1 * x_est[3], 0.1 * x_est[4]])
    obs = Observation.from_state(P, (obs.x_p, 0.1 * obs.v, obs.P_A, obs.P_B),
                                 obs.x_p + 0.02 * (obs.x_d - obs.x_p), v_d=0.02 * obs.v_d, a_d=0.02 * obs.a_d)
    x, r, up = model_data(m, obs, u_prev, x_est)
    U = (law.K_plan @ q.theta(x, r, up) + law.k_plan).reshape(q.N, q.nu)
    margin = 1e-3 * q.scale
    if not (np.all(U > np.asarray(s.u_min) + margin) and np.all(U < np.asarray(s.u_max) - margin)):
        event("V2: a bound is active (covered by V7)")
        return
    event("V2: compared with the law")
    sol = m.solve_qp(x, r, up)
    assert sol.ok, sol.qp.message
    assert np.max(np.abs(sol.u_plan - U) / q.scale) <= 1e-6  # VERIFICATION.md V2


def test_unconstrained_law_samples_are_found():
    """The V2 property must not pass vacuously: seeded draws of its kind mostly keep every
    input inside (counted over 200 draws)."""
    m = controller("nominal")
    law, s, q = m.unconstrained_law(), m.settings, m.qp
    rng = np.random.default_rng(16)
    inside = 0
    for _ in range(200):
        obs, u_prev = V.draw_sample(rng, m, P)
        mid = 0.5 * (np.asarray(s.u_min) + np.asarray(s.u_max))
        up = mid + 0.1 * (u_prev - mid)
        obs = Observation.from_state(P, (obs.x_p, 0.1 * obs.v, obs.P_A, obs.P_B),
                                     obs.x_p + 0.02 * (obs.x_d - obs.x_p))
        x_est = np.array([obs.x_p, obs.v, 0.1 * obs.F_p, rng.uniform(-4, 4), rng.uniform(-4, 4)])
        x, r, up = model_data(m, obs, up, x_est)
        U = (law.K_plan @ q.theta(x, r, up) + law.k_plan).reshape(q.N, q.nu)
        inside += bool(np.all(U > np.asarray(s.u_min) + 1e-3 * q.scale) and np.all(U < np.asarray(s.u_max) - 1e-3 * q.scale))
    assert inside >= 100


# ---------------------------------------------------------------------------- V9

@functools.lru_cache(maxsize=None)
def soft_controller(backend: str = "piqp"):
    return build_ofmpc(P, OFMPCSettings(backend=backend), edit=soft_state_bounds(P))


#: MPC3's soft-bound stop state of tests/test_properties_mpc.py (V9_STOP_EXAMPLES "mpc3_soft",
#: fuzz-found) with a zero disturbance estimate: (x_p, v, P_A, P_B, u_prev).
STOP = (-0.1499985, -6.1e-5, P.P_s, P.P_s, (-56.5, -30.0))


@pytest.mark.parametrize("backend", BACKENDS)
@given(data=st.data())
@example(data=0)
def test_property_soft_constraints_exact(backend, data):
    """V9 (strict): wherever the hard-constrained QP is feasible (scipy's HiGHS LP on its rows),
    the answer has no slack above 1e-6 (the exact stage); where it is infeasible the soft
    answer takes up the violation. @example: MPC3's fuzz-found stop state."""
    m = soft_controller(backend)
    assert m.qp.slack_states  # x_p and F_p bounded
    if isinstance(data, int):
        x_p, v, PA, PB, up = STOP
        obs = Observation.from_state(P, (x_p, v, PA, PB), np.full(m.horizon + 1, -0.1425))
        u_prev, x_est = np.array(up), np.array([x_p, v, obs.F_p, 0.0, 0.0])
    else:
        obs, u_prev, x_est = data.draw(qp_sample(m, P))
    x, r, up = model_data(m, obs, u_prev, x_est)
    feasible = V.hard_qp_feasible(m, x, r, up)
    assert feasible is not None
    sol = m.solve_qp(x, r, up)
    assert sol.ok, sol.qp.message
    assert sol.qp.kkt_max_rel <= TOL_KKT and sol.qp.max_bound_violation <= TOL_BOUND
    event(f"V9: hard QP {'feasible' if feasible else 'infeasible'}, stage {sol.stage or 'soft only'}, {backend}")
    if feasible:
        assert sol.slack_max <= TOL_SLACK, (sol.stage, sol.slack_max)
        assert sol.stage in ("", "hard")


# ---------------------------------------------------------------------------- V7/V8/V10 closed loop

run_cases = st.builds(
    V.RunCase, start=st.floats(-0.6, 0.6), target=st.floats(-0.8, 0.8), amp=unit,
    freq=st.floats(0.5, 4.0), t1=st.floats(0.2, 0.6), dx0=st.floats(-0.02, 0.02),
    v0=st.floats(-0.3, 0.3), pA=unit, pB=unit, u0=st.tuples(unit, unit, unit, unit, unit))


@pytest.mark.parametrize("backend", BACKENDS)
@given(case=run_cases, variant=st.sampled_from(sorted(VARIANTS)))
@example(case=V.RunCase(start=0.6, target=-0.8, amp=1.0, freq=4.0, t1=0.2, v0=-0.3, pA=0.0, pB=1.0,
                        u0=(1.0, 0.0, 1.0, 0.0, 0.0)), variant="light_slippery")
def test_property_closed_loop_inputs_usable_and_in_bounds(backend, case, variant):
    """V7 (applied), V8, V10 (each backend): random initial state (the filter starts at the
    first measurement), reference and previous input on a perturbed plant; every sample's
    input is usable and within bounds, no solver failure or fallback, every QP certified.
    @example: MPC3's (a 4 Hz sine from the stroke's edge)."""
    p = variant_params(variant)
    r, rec, ctrl = V.run_case("ofmpc", p, case, N_SAMPLES, ctrl=controller(variant, backend))
    f = V.closed_loop_figures(r, rec, ctrl, p)
    assert f["completed"] and f["samples"] == N_SAMPLES
    assert f["unusable_samples"] == 0
    assert f["applied_out_of_bounds"] == 0
    assert f["max_command_excess_scaled"] == 0.0
    assert f["rate_violations"] == 0 and f["max_rate_excess_N"] <= TOL_RATE
    assert f["solver_failures"] == 0 and f["fallbacks"] == 0
    assert f["max_kkt_rel"] <= TOL_KKT and f["max_qp_bound_violation"] <= TOL_BOUND
    assert ctrl.observer_counters["fused"] == N_SAMPLES and ctrl.observer_counters["not_fused"] == 0


# ---------------------------------------------------------------------------- V10 settings

#: The MPC2/MPC3 conflicts of VERIFICATION.md V10 (``conflicting_settings``), as overrides of
#: the offset-free MPC (same inputs and QP); "du_min without du_max" is MPC2's own (it has
#: rate bounds by default, this controller has none, so removing du_max is no conflict here).
CONFLICTS = [c for c in V.conflicting_settings(P) if c[1] in ("mpc2", "mpc3")
             and c[0] != "mpc2 du_min without du_max"]


def _ofmpc_keywords(kw: dict) -> dict:
    """``build_mpc`` keywords as ``build_ofmpc``'s: a field its settings lack but the resolved
    settings have (MPC2's rate bounds) becomes an ``edit`` of the resolved settings."""
    resolved = {f.name for f in dataclasses.fields(MPCSettings)} - {f.name for f in dataclasses.fields(OFMPCSettings)}
    rest = {k: v for k, v in kw.items() if k in resolved}
    fields = {k: v for k, v in kw.items() if k not in rest}
    if not rest:
        return kw
    return {**fields, "edit": lambda s: s.replace(**rest)}


@pytest.mark.parametrize("label, name, kw", CONFLICTS, ids=[c[0] for c in CONFLICTS])
def test_conflicting_settings_rejected_at_build(label, name, kw):
    with pytest.raises(MPCSettingsError):
        build_ofmpc(P, **_ofmpc_keywords(kw))


@pytest.mark.parametrize("field", ["sigma_x", "sigma_F", "sigma_v", "sigma_Fp", "sigma_dv", "sigma_dp"])
def test_filter_noise_figures_must_be_positive(field):
    """A zero noise figure would leave the Riccati equation singular or a disturbance without
    process noise (no stabilizing filter): the settings refuse it, naming table and field."""
    with pytest.raises(ParameterError, match=rf"\[ofmpc\] {field}"):
        OFMPCSettings(**{field: 0.0})
