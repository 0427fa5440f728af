"""Constraint-handling properties of MPC1/2/3 (VERIFICATION.md V2, V6-V10), hypothesis-driven.

Over drawn initial states (the operating envelope and its edges), reference previews, previous
inputs and plant-parameter perturbations (load mass, friction, supply pressure):

* every QP answer carries our own KKT certificate <= 1e-6 (V6), stays within its input bounds
  (V7) and, for MPC2, its rate bounds (19) (V8);
* the soft state bounds are exact where the hard problem is feasible (V9; feasibility decided
  independently by a linear program);
* every closed-loop sample yields a finite input within its bounds, over runs from random
  states, references and previous inputs on perturbed plants (V7 applied, V8 applied, V10);
  settings that conflict are rejected when the controller is built (V10).

Every property of V6-V10 runs once per QP backend (PIQP, DAQP; V25), and
:func:`test_property_backends_agree` compares the two backends' verdicts and first inputs on the
same draws. MPC1 on DAQP (Hessian condition 5.3e9, issue 14 item 4): DAQP refuses a share of
MPC1's QPs ("inexact", "cycling"); there the properties assert what is true: every refusal has
a failure status and a message and is counted, a refused answer is never applied (the sample
takes a fallback, within the bounds), and every answer the certificate accepts meets V6-V8.

Complementary to tests/test_mpc.py (nominal parameters, the QP in model coordinates): here the
data go through the controllers' own observation maps, the plant is perturbed and the draws
include the edges of the envelope. Every failure hypothesis found is kept as an @example.

Run lengths are chosen for the CI budget (ci profile, 500 examples per property and backend);
the fuzz profile (`make fuzz`) runs 20,000 each.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest
from hypothesis import event, example, given
from hypothesis import strategies as st

from hpea_analysis import verification as V
from hpea_analysis.control.base import Observation
from hpea_analysis.constants import BACKENDS
from hpea_analysis.control.qp import FAILURE_STATUSES
from hpea_analysis.control.settings import MPC1Settings, MPC2Settings, MPC3Settings, nominal_model_settings
from hpea_analysis.control.mpc import MPCSettingsError, build_mpc, soft_state_bounds
from hpea_analysis.verification.backends import compare_backends
from hpea_analysis.verification.draws import PLANT_VARIANTS, variant_params
from hpea_analysis.params import TABLE1

P = TABLE1
#: VERIFICATION.md thresholds (V6 scaled KKT residual, V7 bound excess in fractions of the input
#: scale, V8 rate excess in N, V9 slack in fractions of the state's range).
TOL_KKT, TOL_BOUND, TOL_RATE, TOL_SLACK = V.KKT_TOL, V.BOUND_TOL, V.RATE_TOL, V.SLACK_TOL
#: Closed-loop run length in MPC samples (CI budget: 500 examples x 3 controllers).
N_SAMPLES = 20

#: The plant variants (hpea_analysis.verification.draws.PLANT_VARIANTS; the model keeps the
#: nominal mass and friction).
VARIANTS = PLANT_VARIANTS
#: The solver paths of the constraint-handling properties: each QP backend in the condensed form
#: (V25) and PIQP in the sparse formulation (issue 14 item 5, :mod:`hpea_analysis.control.sparse`;
#: at Table 1's N_p = 15, where "auto" would keep the condensed form, so it is asked for).
PATHS = BACKENDS + ("piqp-sparse",)


def _path_settings(path: str) -> dict:
    """Settings fields of a solver path (:data:`PATHS`)."""
    return {"backend": "piqp", "formulation": "sparse"} if path == "piqp-sparse" else {"backend": path}


#: the shared PressureLaws cache of tests/conftest.py (hundreds of short closed loops)
pytestmark = pytest.mark.usefixtures("cached_pressure_laws")


@functools.lru_cache(maxsize=None)
def controller(name: str, variant: str, backend: str = "piqp", **kw):
    pp = variant_params(variant)  # the model keeps the nominal mass and friction
    return build_mpc(name, pp, settings=nominal_model_settings(name, P, pp).replace(**_path_settings(backend)), **kw)


@functools.lru_cache(maxsize=None)
def soft_controller(label: str, backend: str = "piqp"):
    if label == "mpc1":
        return build_mpc("mpc1", P, settings=MPC1Settings(**_path_settings(backend)))
    return build_mpc("mpc3", P, settings=MPC3Settings(**_path_settings(backend)), edit=soft_state_bounds(P))


def daqp_may_refuse(name: str, backend: str) -> bool:
    """MPC1 on DAQP: refusals are expected (module docstring), counted, never applied."""
    return name == "mpc1" and backend == "daqp"


def assert_counted_refusal(m, sol) -> None:
    """A refused QP: a failure status, a message, counted by the guard (never a silent answer)."""
    assert sol.status in FAILURE_STATUSES and not sol.ok and sol.qp.message, sol.status
    assert m.session.counts["solves"] > m.session.counts["solved"]
    event(f"{m.name} on {m.settings.backend}: refused ({sol.status}), counted")


unit = st.floats(0.0, 1.0)


@st.composite
def qp_sample(draw, m, p):
    """An observation and a previous input (absolute) for controller ``m`` on parameters ``p``."""
    half = 0.5 * p.L_S
    edge = draw(st.booleans())
    span = p.P_s - p.P_atm
    if edge:  # near a stop, moving towards it; pressures within 3 % of a bound, either side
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
    if shape == "constant":
        x_d = np.full(N + 1, x0)
    elif shape == "ramp":
        x_d = x0 + draw(st.floats(-0.4, 0.4)) * k
    else:
        x_d = x0 + draw(st.floats(0.0, 0.05)) * np.sin(2 * np.pi * draw(st.floats(0.5, 5.0)) * k
                                                        + draw(st.floats(0.0, 6.3)))
    x_d = np.clip(x_d, -half, half)
    lo, hi = np.asarray(m.settings.u_min, float), np.asarray(m.settings.u_max, float)
    u_prev = lo + np.array([draw(unit) for _ in lo]) * (hi - lo)
    return Observation.from_state(p, (x_p, v, max(PA, 0.5 * p.P_atm), max(PB, 0.5 * p.P_atm)), x_d), u_prev


# ---------------------------------------------------------------------------- V6, V7, V8

@pytest.mark.parametrize("backend", PATHS)
@pytest.mark.parametrize("name", V.MPC_NAMES)
@given(data=st.data(), variant=st.sampled_from(sorted(VARIANTS)))
def test_property_qp_certificate_and_bounds(name, backend, data, variant):
    """V6, V7, V8 (each backend, V25, and the sparse formulation): every QP answer solved,
    certified, within its input and rate bounds (MPC1 on DAQP: every answer accepted is, every
    refusal is counted)."""
    p = variant_params(variant)
    m = controller(name, variant, backend)
    obs, u_prev = data.draw(qp_sample(m, p))
    x, r, up = V.model_data(m, obs, u_prev)
    sol = m.solve_qp(x, r, up)
    if daqp_may_refuse(name, backend) and not sol.ok:
        assert_counted_refusal(m, sol)
        return
    assert sol.status == "solved", sol.qp.message  # every sample's soft QP is feasible
    assert sol.qp.kkt_max_rel <= TOL_KKT  # V6, our own certificate (qp.kkt_residuals)
    assert sol.qp.max_bound_violation <= TOL_BOUND  # V7 in the QP's variables
    ex_u, ex_d = V.plan_excess(m, sol, u_prev)
    assert ex_u <= TOL_BOUND  # V7: the plan in input units, fractions of each input's scale
    assert ex_d <= TOL_RATE  # V8: (19) against the previous input, in N (0 without rate bounds)


@pytest.mark.parametrize("name", V.MPC_NAMES)
@given(data=st.data(), variant=st.sampled_from(sorted(VARIANTS)))
def test_property_backends_agree(name, data, variant):
    """V25, differential: the same QP (the V6 draws, perturbed plants) on PIQP and on DAQP.
    Both certified with first inputs within the certified tolerance
    (:func:`hpea_analysis.verification.backends.certified_error`, derived there); MPC2/MPC3:
    the same verdict on every draw. MPC1: PIQP certifies every draw, DAQP's refusals are
    counted (measured 31 of 40 envelope samples, ``measure_backends``), its accepted answers
    agree."""
    p = variant_params(variant)
    pair = {b: controller(name, variant, b) for b in BACKENDS}
    obs, u_prev = data.draw(qp_sample(pair["piqp"], p))
    comp, sols = compare_backends(pair, *V.model_data(pair["piqp"], obs, u_prev))
    assert sols["piqp"].ok, sols["piqp"].qp.message
    if comp.both_solved:
        assert comp.agree, (comp.first_input_diff, comp.certified_tol)
        event("V25: both certified, first inputs agree")
        return
    assert daqp_may_refuse(name, "daqp"), (comp.piqp_status, comp.daqp_status)  # same verdicts
    assert_counted_refusal(pair["daqp"], sols["daqp"])


def test_kkt_certificate_agrees_with_an_independent_solver():
    """V6 cross-check: PIQP's certified answers equal an independent solver's (Clarabel via
    cvxpy) at seeded samples of each MPC, in objective (the QP's own units, J) and plan."""
    cp = pytest.importorskip("cvxpy")
    rng = np.random.default_rng(3)
    for name in V.MPC_NAMES:
        m = controller(name, "nominal")
        q = m.qp
        for _ in range(4):
            obs, u_prev = V.draw_sample(rng, m, P)
            x, r, up = V.model_data(m, obs, u_prev)
            sol = m.solve_qp(x, r, up)
            assert sol.ok and sol.qp.kkt_max_rel <= TOL_KKT
            c, hl, hu = q.vectors(q.theta(x, r, up))
            z = cp.Variable(q.n)
            cons = []
            fl, fu = np.isfinite(q.x_l), np.isfinite(q.x_u)
            cons += [z[fl] >= q.x_l[fl]] if fl.any() else []
            cons += [z[fu] <= q.x_u[fu]] if fu.any() else []
            if q.m:
                gl, gu = np.isfinite(hl), np.isfinite(hu)
                cons += [q.G[gl] @ z >= hl[gl]] if gl.any() else []
                cons += [q.G[gu] @ z <= hu[gu]] if gu.any() else []
            L = np.linalg.cholesky(q.H)
            prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(L.T @ z) + c @ z), cons)
            prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
            assert prob.status == "optimal"
            J = lambda zz: 0.5 * zz @ q.H @ zz + c @ zz  # noqa: E731
            # the two optima agree to 1e-6 of the size of the cost terms (V6's scaled tolerance)
            scale = max(1.0, abs(c) @ np.abs(sol.z), abs(J(sol.z)))
            dJ = abs(J(sol.z) - J(z.value))
            assert dJ <= 1e-6 * scale
            # strong convexity (lambda_min of H): J(z) - J* >= lambda_min/2 |z - z*|^2, so the
            # plans may differ only along directions the cost barely sees (MPC1, cond 5e9)
            dist = np.linalg.norm(sol.z - z.value)
            assert 0.5 * m.hessian_eigenvalues[0] * dist**2 <= dJ + 1e-6 * scale


# ---------------------------------------------------------------------------- V2

@pytest.mark.parametrize("name", ["mpc2", "mpc3"])
@given(data=st.data())
def test_property_unconstrained_qp_equals_linear_law(name, data):
    """V2 through the observation path: with its own bounds, wherever the closed-form law's
    plan keeps every input and rate strictly inside (margin 1e-3 of the scale), the QP answer
    equals the law within 1e-6 of each input's scale. (MPC1's law never has every valve
    strictly inside [0, 1], and with widened bounds its 1e-6 is below its conditioning floor:
    tests/test_mpc.py::test_v2_mpc1_at_the_verification_threshold, strict xfail.)"""
    m = controller(name, "nominal")
    q, law, s = m.qp, m.unconstrained_law(), m.settings
    obs, u_prev = data.draw(qp_sample(m, P))
    mid = 0.5 * (np.asarray(s.u_min) + np.asarray(s.u_max))
    u_prev = mid + 0.1 * (u_prev - mid)  # a previous input mid-range, and small moves:
    obs = dataclasses.replace(obs, v=0.1 * obs.v, x_d=obs.x_p + 0.02 * (obs.x_d - obs.x_p))
    x, r, up = V.model_data(m, obs, u_prev)
    U = (law.K_plan @ q.theta(x, r, up) + law.k_plan).reshape(q.N, q.nu)
    margin = 1e-3 * q.scale
    inside = np.all(U > np.asarray(s.u_min) + margin) and np.all(U < np.asarray(s.u_max) - margin)
    if s.du_min is not None:
        d = np.diff(np.vstack([u_prev, U]), axis=0)
        inside &= bool(np.all(d > np.asarray(s.du_min) + margin) and np.all(d < np.asarray(s.du_max) - margin))
    if not inside:
        event("V2: a bound is active (covered by V7/V8)")
        return  # a bound is active: the law is not the answer (V7/V8 cover these samples)
    event("V2: compared with the law")
    sol = m.solve_qp(x, r, up)
    assert sol.ok, sol.qp.message
    assert np.max(np.abs(sol.u_plan - U) / q.scale) <= 1e-6  # VERIFICATION.md V2


def test_unconstrained_law_samples_are_found():
    """The V2 property above must not pass vacuously: most small-move samples have no active
    bound (seeded count, MPC2 and MPC3)."""
    rep = V.measure_unconstrained_law(P, quick=True)[0]
    for name in ("mpc2", "mpc3"):
        assert rep.details[f"{name}_bounds"]["samples"] == 30
        assert rep.details[f"{name}_bounds"]["max_scaled_diff"] <= 1e-6


# ---------------------------------------------------------------------------- V9

#: Stop states found by the fuzz profile (seed 20261212; issue 14 item 4): (label, x_p, v, P_A,
#: P_B, reference shape, u_prev). At 0.1499985 m at P_s the hard QP is feasible and PIQP hit its
#: iteration limit on it; the other three made the soft QP reach PIQP's iteration limit (a
#: violated predetermined x_p(k+1) row forcing a slack, or the former 1e9 penalty).
V9_STOP_EXAMPLES = [
    ("mpc1", 0.1499985, 6.914572833332546e-05, P.P_s, P.P_s, "constant", "F_e_min"),
    ("mpc1", 0.1499985, 1e-4, P.P_atm, 400.7e3, "constant", "F_e_min"),
    ("mpc1", 0.15, 1e-6, P.P_atm, 404000.0, "ramp_out", "F_e_min"),
    ("mpc3_soft", -0.1499985, -6.1e-5, P.P_s, P.P_s, "constant", (-56.5, -30.0)),
    # make fuzz on aa1a13b (2026-12-15): the hard QP feasible, PIQP at its iteration limit on
    # it, so the soft answer (slack 1.06e-3) stood until the hard stage's second chance on
    # the other backend (mpc.HARD_STAGE_SECOND_BACKEND)
    ("mpc3_soft", 0.1499985, 6.103515625e-05, P.P_s, P.P_s, "constant", (148.7427, -30.0)),
]


def _stop_sample(m, label, x_p, v, P_A, P_B, shape, u_prev, p=P):
    """Observation and previous input (absolute) of one stop example: reference 0.1425 m on
    the side of the stop (constant, or moving out at 0.4 m/s, clipped to the stroke)."""
    N = m.horizon
    side = math.copysign(1.0, x_p)
    x_d = side * 0.1425 + (side * 0.4 * np.arange(N + 1) * m.Ts if shape == "ramp_out" else 0.0)
    obs = Observation.from_state(p, (x_p, v, P_A, P_B), np.clip(x_d, -0.5 * p.L_S, 0.5 * p.L_S))
    lo = np.asarray(m.settings.u_min, float)
    up = np.where(np.arange(lo.size) == lo.size - 1, lo, 0.0) if u_prev == "F_e_min" else np.array(u_prev)
    return obs, up


@pytest.mark.parametrize("backend", PATHS)
@pytest.mark.parametrize("label", ["mpc1", "mpc3_soft"])
@given(data=st.data())
@example(data=0)
@example(data=1)
@example(data=2)
@example(data=3)
@example(data=4)
def test_property_soft_constraints_exact(label, backend, data):
    """V9 (VERIFICATION.md, strict): wherever the hard-constrained QP is feasible (decided by
    scipy's HiGHS LP on its rows), the controller's answer has no slack above 1e-6 (the exact
    stage: a slacked soft answer is replaced by the hard QP's). Where the hard QP is
    infeasible, the soft answer takes up the violation. @examples: the fuzz-found stop states
    (V9_STOP_EXAMPLES; 4 is the counterexample of the former exact penalty,
    V9_COUNTEREXAMPLES[0]). For each backend (V25): DAQP may refuse MPC1's QPs; a refusal is
    counted, never applied."""
    m = soft_controller(label, backend)
    if isinstance(data, int):
        if data == 4:
            c = V.V9_COUNTEREXAMPLES[0]
            if label != c["mpc"]:
                return
            obs = Observation.from_state(P, (c["x_p"], c["v"], c["P_A"], c["P_B"]), np.full(m.horizon + 1, c["x_p"]))
            u_prev = np.asarray(m.settings.u_init, float)
        else:
            ex = [e for e in V9_STOP_EXAMPLES if e[0] == label]
            if data >= len(ex):
                return
            obs, u_prev = _stop_sample(m, *ex[data])
    else:
        obs, u_prev = data.draw(qp_sample(m, P))
    x, r, up = V.model_data(m, obs, u_prev)
    feasible = V.hard_qp_feasible(m, x, r, up)
    assert feasible is not None  # the LP oracle gives a verdict
    sol = m.solve_qp(x, r, up)
    if daqp_may_refuse(m.name, backend) and not sol.ok:
        assert_counted_refusal(m, sol)
        return
    assert sol.ok, sol.qp.message  # the controller's QP is always solved
    assert sol.qp.kkt_max_rel <= TOL_KKT and sol.qp.max_bound_violation <= TOL_BOUND
    event(f"V9: hard QP {'feasible' if feasible else 'infeasible'}, stage {sol.stage or 'soft only'}, {backend}")
    if feasible:
        assert sol.slack_max <= TOL_SLACK, (sol.stage, sol.slack_max)  # VERIFICATION.md V9
        assert sol.stage in ("", "hard")


#: The fuzz profile's counterexample of 2026-12-15 (make fuzz, seed 20261212, commit aa1a13b):
#: MPC3 with soft state bounds at the far stop moving out, both chambers at P_s, previous input
#: (F_pd, F_e) = (148.7427, -30) N, reference 0.1425 m. HiGHS finds the hard QP feasible; PIQP
#: (the controller's backend) reaches its iteration limit on it (measured: 250 iterations,
#: PIQP_MAX_ITER_REACHED; DAQP solves it in 3). Also V9_STOP_EXAMPLES' last entry.
V9_HARD_SECOND_CHANCE = V9_STOP_EXAMPLES[-1]


def _second_chance_case():
    m = build_mpc("mpc3", P, settings=MPC3Settings(), edit=soft_state_bounds(P))
    obs, u_prev = _stop_sample(m, *V9_HARD_SECOND_CHANCE)
    return m, obs, u_prev


def test_v9_hard_stage_second_chance_at_the_fuzz_counterexample():
    """V9 at :data:`V9_HARD_SECOND_CHANCE`: the hard QP is feasible (HiGHS), the controller's
    answer has no slack, through the hard stage; in :meth:`MPC.step` the counters say which
    backend answered (every unsolved first attempt is a second-backend answer here)."""
    m, obs, u_prev = _second_chance_case()
    x, r, up = V.model_data(m, obs, np.array(u_prev))
    assert V.hard_qp_feasible(m, x, r, up) is True
    sol = m.solve_qp(x, r, up)
    assert sol.ok and sol.stage == "hard" and sol.slack_max <= TOL_SLACK, (sol.stage, sol.slack_max)
    m.reset(u_prev=np.array(u_prev))
    cmd = m.step(obs)
    c = m.counters
    assert cmd.info.state_bound_stage == "hard" and cmd.info.slack_max <= TOL_SLACK
    assert c["slack_active"] == 1 and c["hard_stage_used"] == 1 and c["hard_stage_soft_kept"] == 0
    assert c["hard_stage_second_backend"] == sum(c["hard_stage_unsolved"].values())


def test_v9_hard_stage_second_chance_is_taken_and_counted():
    """The second chance's plumbing, independent of where PIQP happens to stall: the first
    hard session's solve is made to report the iteration limit (a fault double below the
    guard, V19), so the other backend answers; with the second made to fail as well, the soft
    answer stands (its slack reported), and both events are counted."""
    from hpea_analysis.control.mpc import hard_stage_sessions
    from hpea_analysis.verification.doubles import fault_factory

    m, obs, u_prev = _second_chance_case()
    q, first = m.hard_qp()
    store: list = []
    faulty, _ = hard_stage_sessions(first.problem, m.settings, fault_factory({0: "max_iter", 1: "max_iter"}, store))
    m._hard = (q, faulty)
    assert m.hard_second_chance.backend == "daqp"
    m.reset(u_prev=np.array(u_prev))
    cmd = m.step(obs)
    c = m.counters
    assert cmd.info.state_bound_stage == "hard" and cmd.info.slack_max <= TOL_SLACK
    assert c["hard_stage_unsolved"] == {"max_iter_reached": 1} and c["hard_stage_second_backend"] == 1
    # both backends fail: the soft answer with its slack, counted
    m.hard_second_chance, _ = hard_stage_sessions(first.problem, m.settings,
                                                  fault_factory({0: "max_iter"}, store))
    # (a PIQP double in the second backend's place)
    m.reset(u_prev=np.array(u_prev))
    cmd = m.step(obs)
    c = m.counters
    assert cmd.status == "solved" and cmd.info.state_bound_stage == "soft"
    assert cmd.info.slack_max > TOL_SLACK  # the soft answer's slack (1.06e-3 measured), reported
    assert c["hard_stage_soft_kept"] == 1 and c["hard_stage_second_backend"] == 0
    assert c["hard_stage_unsolved"] == {"max_iter_reached": 1}


def test_v9_strict_at_the_found_counterexample():
    """The former exact penalty's counterexample (x_p = 0.146 m moving out at 0.16 m/s, both
    chambers at P_s: hard QP feasible, its x_p-row multipliers 3.25e9 above the penalty, soft
    slack 8.5e-4 of the stroke): the exact stage applies the hard QP's answer, slack 0."""
    c = V.V9_COUNTEREXAMPLES[0]
    m = soft_controller(c["mpc"])
    obs = Observation.from_state(P, (c["x_p"], c["v"], c["P_A"], c["P_B"]), np.full(m.horizon + 1, c["x_p"]))
    x, r, up = V.model_data(m, obs, np.asarray(m.settings.u_init, float))
    assert V.hard_qp_feasible(m, x, r, up) is True
    soft_only = m._solve_on(m.session, m.qp, x, r, up)  # the soft QP alone: the slack is there
    assert soft_only.ok and soft_only.slack_max > TOL_SLACK
    sol = m.solve_qp(x, r, up)
    assert sol.ok and sol.stage == "hard" and sol.slack_max <= TOL_SLACK  # VERIFICATION.md V9
    hard = m.solve_hard_qp(x, r, up)
    np.testing.assert_array_equal(sol.u_plan, hard.u_plan)  # the hard QP's own answer
    m.reset()
    cmd = m.step(obs)
    assert cmd.info.state_bound_stage == "hard" and cmd.info.slack_max <= TOL_SLACK
    assert m.counters["slack_active"] == 1 and m.counters["hard_stage_used"] == 1


# ---------------------------------------------------------------------------- V7/V8/V10 closed loop

run_cases = st.builds(
    V.RunCase, start=st.floats(-0.6, 0.6), target=st.floats(-0.8, 0.8), amp=unit,
    freq=st.floats(0.5, 4.0), t1=st.floats(0.2, 0.6), dx0=st.floats(-0.02, 0.02),
    v0=st.floats(-0.3, 0.3), pA=unit, pB=unit, u0=st.tuples(unit, unit, unit, unit, unit))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("name", V.MPC_NAMES)
@given(case=run_cases, variant=st.sampled_from(sorted(VARIANTS)))
@example(case=V.RunCase(start=0.6, target=-0.8, amp=1.0, freq=4.0, t1=0.2, v0=-0.3, pA=0.0, pB=1.0,
                        u0=(1.0, 0.0, 1.0, 0.0, 0.0)), variant="light_slippery")
def test_property_closed_loop_inputs_usable_and_in_bounds(name, backend, case, variant):
    """V7 (applied), V8 (applied), V10 (each backend, V25): random initial state, reference and
    previous input on a perturbed plant; every sample's input is usable (finite, within bounds,
    no loop hold), the plant never sees an input beyond its bounds, MPC2's changes respect (19),
    every QP solved and certified (MPC1 on DAQP: every refusal is a counted failure answered by
    a fallback in the same sample, never applied)."""
    p = variant_params(variant)
    r, rec, ctrl = V.run_case(name, p, case, N_SAMPLES, ctrl=controller(name, variant, backend))
    f = V.closed_loop_figures(r, rec, ctrl, p)
    assert f["completed"] and f["samples"] == N_SAMPLES
    assert f["unusable_samples"] == 0
    assert f["applied_out_of_bounds"] == 0
    assert f["max_command_excess_scaled"] == 0.0  # the applied command is clipped, never beyond
    assert f["rate_violations"] == 0 and f["max_rate_excess_N"] <= TOL_RATE
    if daqp_may_refuse(name, backend):
        refused = sum(status != "solved" for status, _, _ in rec.log)
        assert f["solver_failures"] == f["fallbacks"] == refused
        event(f"mpc1 on daqp: {refused} of {N_SAMPLES} samples refused, each a fallback")
    else:
        assert f["solver_failures"] == 0 and f["fallbacks"] == 0
    assert f["max_kkt_rel"] <= TOL_KKT and f["max_qp_bound_violation"] <= TOL_BOUND


# ---------------------------------------------------------------------------- V10 settings

#: Conflicts build_mpc accepts today (reported failing in V10; strict xfail so a fix shows).
#: Empty since build_mpc rejects input bounds beyond the actuator limits.
ACCEPTED_CONFLICTS: set = set()


@pytest.mark.parametrize("label, name, kw", [
    pytest.param(*c, marks=pytest.mark.xfail(strict=True, reason="input bounds beyond the actuator "
                                             "limits are not rejected by build_mpc (V10 finding)"))
    if c[0] in ACCEPTED_CONFLICTS else c for c in V.conflicting_settings(P)],
    ids=[c[0] for c in V.conflicting_settings(P)])
def test_conflicting_settings_rejected_at_build(label, name, kw):
    with pytest.raises(MPCSettingsError):
        build_mpc(name, P, **kw)


@pytest.mark.parametrize("backend", BACKENDS)
@given(lo=st.floats(-30.0, 10.0), hi=st.floats(-10.0, 30.0), dlo=st.floats(-40.0, 5.0),
       dhi=st.floats(-5.0, 40.0), u0=st.floats(-35.0, 35.0), target=st.floats(-0.1, 0.1))
@example(lo=-1.0, hi=-2.0, dlo=-30.0, dhi=30.0, u0=0.0, target=0.05)  # empty F_e range
@example(lo=-30.0, hi=30.0, dlo=0.0, dhi=30.0, u0=0.0, target=0.05)  # holding the input infeasible
@example(lo=0.0, hi=30.0, dlo=-6.0, dhi=10.0, u0=1.0, target=0.0)
def test_property_settings_rejected_at_build_or_feasible(backend, lo, hi, dlo, dhi, u0, target):
    """V10: MPC2 with drawn F_e bounds (within the actuator's +/-F_e_max), F_e rate bounds and
    initial F_e. Either the settings conflict and are rejected when the controller is built
    (MPCSettingsError), or every sample of a run towards a step is solved, and its inputs are
    within the drawn bounds: a controller that builds never meets an infeasible QP."""
    kw = dict(u_min=(P.F_p_min, lo), u_max=(P.F_p_max, hi), du_min=(MPC2Settings().du_min[0], dlo),
              du_max=(MPC2Settings().du_max[0], dhi), u_init=(0.0, u0))
    conflicting = not (lo < hi and dlo < 0 < dhi and lo <= u0 <= hi)
    try:
        m = build_mpc("mpc2", P, settings=MPC2Settings(backend=backend), edit=lambda s: s.replace(**kw))
    except MPCSettingsError:
        assert conflicting
        return
    assert not conflicting
    m.reset()
    x_p, v = 0.0, 0.0
    for k in range(6):  # samples of a step (no plant: the model's own response, for speed)
        cmd = m.step(Observation.from_state(P, (x_p, v, P.P_atm, P.P_atm), np.full(m.horizon + 1, target)))
        assert cmd.status == "solved", cmd.info.message
        assert lo <= cmd.u[1] <= hi
        x = m.model.A @ np.array([x_p, v]) + m.model.B @ cmd.u
        x_p, v = float(x[0]), float(x[1])


# ---------------------------------------------------------------------------- the measurement

def test_measured_v6_to_v10_records():
    """The report's V6-V10 figures (seeded draws, quick): each record is the row's figure; V9
    passes, the former counterexample included."""
    recs = {c.id: c for c in V.measure_qp_properties(P, quick=True)}
    assert set(recs) == {"V6", "V7", "V8", "V9", "V10"}
    assert recs["V6"].passed and recs["V6"].figure <= TOL_KKT
    assert recs["V7"].passed and recs["V7"].details["applied_out_of_bounds"] == 0
    assert recs["V8"].passed and recs["V8"].figure <= TOL_RATE
    # V10 fails on the conflicts build_mpc accepts (bounds beyond the actuator), nothing else
    assert recs["V10"].figure == len(ACCEPTED_CONFLICTS) == 0 and recs["V10"].passed
    assert set(recs["V10"].details["conflicting_settings_accepted"]) == ACCEPTED_CONFLICTS
    assert recs["V10"].details["unusable_samples"] == 0
    # the injected failures of one run per MPC went through fallbacks (fallbacks included)
    assert recs["V10"].details["closed_loop_fallbacks_incl_injected"] >= 3 * 3
    assert recs["V9"].passed and recs["V9"].figure <= TOL_SLACK  # the exact stage (V9 strict)
    assert recs["V9"].details["feasible"] > 0 and recs["V9"].details["infeasible"] > 0
    assert math.isfinite(recs["V9"].figure)


#: Found by the fuzz profile: MPC3 with soft state bounds (a non-default option) at the stops,
#: where PIQP reached its iteration limit at every tolerance tried (1e-8 .. 1e-5, up to 2000
#: iterations) without cost scaling, at the former slack penalty 1e9. (x_p, v, P_A, P_B, x_d,
#: u_prev)
MPC3_SOFT_PIQP_FAILURES = [
    (-0.1499985, -0.0, 94410.55855307722, 101000.0, -0.1425, (-124.9269, -30.0)),
    (0.15, 0.15897638610149364, 101000.0, 103958.984375, 0.1425, (148.7427, -30.0)),
]


@pytest.mark.parametrize("case", MPC3_SOFT_PIQP_FAILURES)
def test_mpc3_soft_degenerate_stop_state_is_solved(case):
    """The two fuzz-found states are solved at MPC23_SOFT_SOLVER's first attempt since the
    penalty is 1e5 (they needed its cost-scaling retry at 1e9), verified by our certificate;
    no retry is counted."""
    from hpea_analysis.control.mpc import MPC23_SOFT_SOLVER

    x_p, v, P_A, P_B, x_d, u_prev = case
    m = build_mpc("mpc3", P, edit=soft_state_bounds(P))
    assert m.settings.solver == MPC23_SOFT_SOLVER
    obs = Observation.from_state(P, (x_p, v, P_A, P_B), np.full(m.horizon + 1, x_d))
    x, r, up = V.model_data(m, obs, np.array(u_prev))
    sol = m.solve_qp(x, r, up)
    assert sol.ok and not sol.qp.retried, sol.qp.message
    assert sol.qp.kkt_max_rel <= TOL_KKT and sol.qp.max_bound_violation <= TOL_BOUND
    assert m.stats().qp_retries == 0
