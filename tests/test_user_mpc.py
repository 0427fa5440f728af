"""One MPC over any discrete linear model (hpea_analysis.control.mpc.linear_mpc, MPCSignals).

A user's model of its own, a discrete double integrator (mass 2 kg, T_s 0.01 s, states ``pos``,
``vel``, input ``force`` with |force| <= 5 N, output ``pos`` on the preview), runs through the
same MPC as MPC1-3: both backends under the guard, the sparse form, soft state bounds with
their hard stage, rate bounds, the certificate and its fallback, the build-time checks, pickling.
MPC1-3 keep their signals and their numbers (the golden runs, tests/test_golden.py, are the
record; here their command kinds and MPC3's step against the signals-free path).
"""

from __future__ import annotations

import pickle
import types

import control
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hpea_analysis.control.base import (FALLBACK_HOLD, FALLBACK_NONE, FALLBACK_SHIFT, KIND_INPUT, CommandSpace,
                                        Observation)
from hpea_analysis.control.mpc import (MPC, MPC1_SLACK_PENALTY, MPC23_SOFT_SOLVER, MPC23_SOLVER, MPC_SLACK_WEIGHT,
                                       MPCSettingsError, MPCSignals, build_mpc, default_settings, linear_mpc,
                                       paper_signals)
from hpea_analysis.control.qp import FAILURE_STATUSES, DAQPSettings, session_factory_for
from hpea_analysis.model.linear import LinearModel, operating_point
from hpea_analysis.params import TABLE1
from hpea_analysis.tolerances import BOUND_TOL, LAW_TOL, RATE_TOL
from hpea_analysis.verification.backends import compare_backends

MASS = 2.0  # [kg]
TS = 0.01  # [s]
F_MAX = 5.0  # [N]
N_P = 20
# The double integrator pos'' = force / MASS with the force held over a sample, discretized
# exactly by hand: pos+ = pos + Ts vel + Ts^2 / (2 m) F, vel+ = vel + Ts / m F.
A_D = np.array([[1.0, TS], [0.0, 1.0]])
B_D = np.array([[TS ** 2 / (2 * MASS)], [TS / MASS]])
C_D = np.array([[1.0, 0.0]])
WEIGHTS = dict(Q=(1e4,), R1=(1e-3,), R2=(1e-2,))
#: Backends agree to 1e-6 relative: the guard certifies each answer to its KKT tolerance
#: (tolerances.KKT_TOL) on a Hessian of condition 192 (measured over 300 seeded random states:
#: first inputs within 6e-10 of the input scale).
RTOL_BACKENDS = 1e-6
#: A velocity bound the input-bounded answer to a 5 cm step breaks (it reaches 0.125 m/s).
V_MAX = 0.1  # [m/s]


def linear_model(A, B, C, Ts, states, inputs, outputs, *, Ac, Bc, D=None, name="user") -> LinearModel:
    """A LinearModel from plain discrete matrices (about the origin, no affine term), as
    ``_rebuild_mpc`` makes one with python-control's ``control.ss``; ``Ac``, ``Bc`` are the
    continuous matrices the model records beside the discrete ones."""
    A, B, C = (np.asarray(M, float) for M in (A, B, C))
    D = np.zeros((C.shape[0], B.shape[1])) if D is None else np.asarray(D, float)
    sys = control.ss(A, B, C, D, Ts, states=list(states), inputs=list(inputs), outputs=list(outputs),
                     name=name)
    return LinearModel(name, sys, np.asarray(Ac, float), np.asarray(Bc, float), C, D, Ts,
                       np.zeros(A.shape[0]), np.zeros(B.shape[1]), np.zeros(A.shape[0]),
                       tuple(states), tuple(inputs), tuple(outputs))


def double_integrator(D=None) -> LinearModel:
    return linear_model(A_D, B_D, C_D, TS, ("pos", "vel"), ("force",), ("pos",),
                        Ac=[[0.0, 1.0], [0.0, 0.0]], Bc=[[0.0], [1.0 / MASS]], D=D, name="double_integrator")


def user_mpc(**kw) -> MPC:
    args = dict(N_p=N_P, **WEIGHTS, u_min=(-F_MAX,), u_max=(F_MAX,))
    if "signals" not in kw:
        args["references"] = {"pos": "x_d"}
    args.update(kw)
    return linear_mpc(double_integrator(), **args)


def obs(pos=0.0, vel=0.0, ref=0.0):
    """The plant's own measured signals (no Observation): what MPC.step and _preview read."""
    xd = np.full(N_P + 1, float(ref))
    return types.SimpleNamespace(t=0.0, pos=pos, vel=vel, x_d=xd, v_d=np.zeros_like(xd), a_d=np.zeros_like(xd))


def lq_plan(x0, ref, u_prev):
    """The unconstrained MPC plan by our own least squares on the stepped model:
    min sum Q (pos(k+i) - ref)^2 + R1 F(k+i-1)^2 + R2 (F(k+i-1) - F(k+i-2))^2, i = 1..N_p."""
    Q, R1, R2 = (WEIGHTS[k][0] for k in ("Q", "R1", "R2"))
    free = np.zeros(N_P)
    G = np.zeros((N_P, N_P))
    x = np.asarray(x0, float)
    for i in range(N_P):
        x = A_D @ x
        free[i] = (C_D @ x)[0]
    for j in range(N_P):  # response of pos(k+1..k+N_p) to a unit force at step j
        x = B_D[:, 0].copy()
        for i in range(j, N_P):
            G[i, j] = (C_D @ x)[0]
            x = A_D @ x
    Dm = np.eye(N_P) - np.eye(N_P, k=-1)
    e = np.zeros(N_P)
    e[0] = u_prev
    M = np.vstack([np.sqrt(Q) * G, np.sqrt(R1) * np.eye(N_P), np.sqrt(R2) * Dm])
    rhs = np.concatenate([np.sqrt(Q) * (ref - free), np.zeros(N_P), np.sqrt(R2) * e])
    return np.linalg.lstsq(M, rhs, rcond=None)[0]


def simulate_plan(x0, U):
    """States x(k+1..k+N) of the plan ``U`` on the model (our own stepping)."""
    x, out = np.asarray(x0, float), []
    for u in np.asarray(U, float).ravel():
        x = A_D @ x + B_D[:, 0] * u
        out.append(x)
    return np.array(out)


# ---------------------------------------------------------------------------- both backends

@pytest.fixture(scope="module")
def by_backend():
    return {b: user_mpc(backend=b) for b in ("piqp", "daqp")}


def test_the_user_mpc_is_an_mpc_of_its_own_signals(by_backend):
    m = by_backend["piqp"]
    assert m.kind == KIND_INPUT == m.command_space.kind and m.name == "user_mpc" and m.params is None
    assert m.signals.state_sources == ("pos", "vel") and m.signals.references == ("x_d",)
    np.testing.assert_array_equal(m.command_space.lower, [-F_MAX])
    np.testing.assert_array_equal(m.command_space.upper, [F_MAX])
    assert not m.command_space.has_rate_bounds
    # the documented defaults, as default_settings makes them for MPC2/MPC3
    s = m.settings
    assert s.input_scale == (F_MAX,) and s.u_init == (0.0,) and s.time_budget_s == pytest.approx(0.5 * TS)
    assert s.slack_penalty == MPC1_SLACK_PENALTY and s.slack_weight == MPC_SLACK_WEIGHT
    assert s.solver == MPC23_SOLVER and by_backend["daqp"].settings.solver == DAQPSettings()


def test_no_bound_active_both_backends_give_the_unconstrained_law(by_backend):
    """A 1 mm step: the unconstrained plan stays far inside |F| <= 5 N, so the certified QP
    answer is the closed-form law, and that law is our own least squares on the model."""
    x0, ref = np.array([0.0, 0.0]), 1e-3
    U = lq_plan(x0, ref, 0.0)
    assert np.abs(U).max() < 0.5 * F_MAX  # no bound active
    first = {}
    for b, m in by_backend.items():
        m.reset()
        c = m.step(obs(ref=ref))
        assert c.status == "solved" and c.fallback == FALLBACK_NONE and c.kind == KIND_INPUT
        law = m.unconstrained_law()
        r_stack, padded = m.reference_stack(obs(ref=ref))
        u_law = law.first_input(m.observation_to_state(obs(ref=ref)), r_stack, np.zeros(1))
        # the law from the condensed matrices equals the least squares (a Cholesky solve of the
        # same normal equations: round-off on a Hessian of condition ~190)
        np.testing.assert_allclose(u_law, U[:1], rtol=1e-9)
        np.testing.assert_allclose(c.u, u_law, rtol=0, atol=LAW_TOL * F_MAX)  # V2, scaled
        first[b] = c.u[0]
    assert first["daqp"] == pytest.approx(first["piqp"], rel=RTOL_BACKENDS)
    comp, _ = compare_backends(by_backend, x0, np.full(N_P, ref), np.zeros(1))
    assert comp.agree, (comp.first_input_diff, comp.certified_tol)


def test_active_bound_both_backends_put_the_input_on_it(by_backend):
    """A 10 cm step: the unconstrained first input (our least squares: ~66 N) is beyond 5 N,
    so the certified answer sits on the bound."""
    assert lq_plan([0.0, 0.0], 0.1, 0.0)[0] > 10 * F_MAX
    for b, m in by_backend.items():
        m.reset()
        c = m.step(obs(ref=0.1))
        assert c.status == "solved", b
        assert c.u[0] == pytest.approx(F_MAX, rel=0, abs=BOUND_TOL * F_MAX)
        assert c.u[0] <= F_MAX  # the applied input is clipped into the bounds, never beyond
    comp, _ = compare_backends(by_backend, np.zeros(2), np.full(N_P, 0.1), np.zeros(1))
    assert comp.agree and comp.first_input_diff <= RTOL_BACKENDS


@given(pos=st.floats(-0.2, 0.2), vel=st.floats(-1.0, 1.0), ref=st.floats(-0.2, 0.2),
       u_prev=st.floats(-F_MAX, F_MAX))
def test_property_backends_agree_within_the_certified_tolerance(by_backend, pos, vel, ref, u_prev):
    comp, sols = compare_backends(by_backend, np.array([pos, vel]), np.full(N_P, ref), np.array([u_prev]))
    assert comp.both_solved, (comp.piqp_status, comp.daqp_status)
    assert comp.agree, (comp.first_input_diff, comp.certified_tol)


# ---------------------------------------------------------------------------- sparse form

@pytest.mark.parametrize("kw", [{}, dict(du_min=(-0.5,), du_max=(0.5,)),
                                dict(x_min=(-np.inf, -V_MAX), x_max=(np.inf, V_MAX))],
                         ids=["inputs", "rates", "soft_states"])
def test_sparse_form_equals_the_condensed_form(kw):
    """Both forms' answers pass the same guard on the same condensed QP; their first inputs
    agree within the sum of the two answers' certified errors
    (verification.backends.certified_error) and within LAW_TOL of the input scale (measured
    over 300 seeded random states: 4e-11)."""
    pair = {f: user_mpc(formulation=f, **kw) for f in ("condensed", "sparse")}
    assert pair["sparse"].formulation == "sparse"
    for x0, ref, u_prev in [((0.0, 0.0), 1e-3, 0.0), ((0.0, 0.0), 0.05, 0.0), ((0.02, -0.05), -0.03, 0.3)]:
        comp, sols = compare_backends(pair, np.array(x0), np.full(N_P, ref), np.array([u_prev]))
        assert comp.agree, (x0, ref, comp.first_input_diff, comp.certified_tol)
        assert comp.first_input_diff <= LAW_TOL


# ---------------------------------------------------------------------------- soft state bounds

@pytest.mark.parametrize("backend", ["piqp", "daqp"])
@pytest.mark.parametrize("penalty, stage", [(1e5, ""), (1.0, "hard")])
def test_soft_velocity_bound_is_kept_by_the_plan(backend, penalty, stage):
    """|vel| <= 0.1 m/s on a 5 cm step: the input-bounded answer breaks it (our own stepping of
    its plan: 0.125 m/s). With the default penalty the soft QP keeps it with a zero slack (exact
    penalty); with a penalty of 1 the soft answer takes a slack and the hard stage's answer
    replaces it. Either way the plan's predicted velocity is within the bound."""
    x0, ref = np.zeros(2), 0.05
    free = user_mpc(backend=backend).solve_qp(x0, np.full(N_P, ref), np.zeros(1))
    assert free.ok and simulate_plan(x0, free.u_plan)[:, 1].max() > 1.2 * V_MAX
    m = user_mpc(backend=backend, x_min=(-np.inf, -V_MAX), x_max=(np.inf, V_MAX), slack_penalty=penalty)
    assert m.settings.solver == (MPC23_SOFT_SOLVER if backend == "piqp" else DAQPSettings())
    c = m.step(obs(ref=ref))
    assert c.status == "solved" and c.info.state_bound_stage == stage
    assert m.counters["hard_stage_used"] == (stage == "hard")
    sol = m.solve_qp(x0, np.full(N_P, ref), np.zeros(1))
    assert sol.ok and sol.stage == stage and sol.slack_max <= BOUND_TOL
    np.testing.assert_allclose(sol.u_plan[0], c.u, rtol=0, atol=BOUND_TOL * F_MAX)
    vel = simulate_plan(x0, sol.u_plan)[:, 1]
    # state rows are normalized by the bound's range (2 V_MAX); the guard accepts 1e-6 of it
    assert vel.max() <= V_MAX + BOUND_TOL * 2 * V_MAX
    assert vel.max() == pytest.approx(V_MAX, abs=1e-6)  # the bound is active: the plan rides it


# ---------------------------------------------------------------------------- rate bounds

def test_rate_bounds_hold_over_a_closed_loop():
    """|dF| <= 0.5 N per sample on a 10 cm step, 30 samples on our own stepping of the model:
    every applied move within the bound (RATE_TOL), the first one on it, the command space
    carries the rate bounds for the loop to check."""
    m = user_mpc(du_min=(-0.5,), du_max=(0.5,))
    cs = m.command_space
    np.testing.assert_array_equal(cs.rate_lower, [-0.5])
    np.testing.assert_array_equal(cs.rate_upper, [0.5])
    x, u_prev, moves = np.zeros(2), 0.0, []
    for k in range(30):
        c = m.step(obs(pos=x[0], vel=x[1], ref=0.1))
        assert c.status == "solved", k
        moves.append(c.u[0] - u_prev)
        u_prev = c.u[0]
        x = A_D @ x + B_D[:, 0] * u_prev
    moves = np.array(moves)
    assert np.all(np.abs(moves) <= 0.5 + RATE_TOL)
    assert moves[0] == pytest.approx(0.5, abs=RATE_TOL)
    assert m.previous_input[0] == u_prev


# ---------------------------------------------------------------------------- the certificate

class WrongAnswer:
    """A session double: the backend's own session, with chosen solves' answers moved by 0.2
    (scaled input units, inside the bounds) while keeping the solver's "solved" status."""

    def __init__(self, backend, settings, wrong):
        self.inner = session_factory_for(backend)(settings)
        self.wrong = wrong
        self.k = 0

    def setup(self, problem):
        self.inner.setup(problem)

    def update(self, **vectors):
        self.inner.update(**vectors)

    def solve(self):
        raw = self.inner.solve()
        if self.k in self.wrong:
            raw.x = np.clip(raw.x - 0.2, -1.0, 1.0)
        self.k += 1
        return raw


@pytest.mark.parametrize("backend", ["piqp", "daqp"])
def test_the_certificate_rejects_a_wrong_answer_and_the_step_falls_back(backend):
    """Sample 0 solves (1 mm step); the answers of samples 1 and 2 are wrong but claim
    "solved": the guard's KKT certificate refuses them, sample 1 applies the plan of sample 0
    shifted by one, sample 2 the next one, and the counters say so."""
    m = user_mpc(backend=backend, session_factory=lambda s: WrongAnswer(backend, s, {1, 2}))
    o = obs(ref=1e-3)
    c0 = m.step(o)
    assert c0.status == "solved"
    plan = m._plan.copy()
    for k in (1, 2):
        c = m.step(o)
        assert c.status in FAILURE_STATUSES and c.status in ("kkt_residual", "bound_violation"), c.status
        assert c.info.qp_status != "not_called" and c.fallback == FALLBACK_SHIFT
        np.testing.assert_array_equal(c.u, plan[k])
    assert sum(m.counters["failures"].values()) == 2 and m.counters["fallback_shifted_plan"] == 2
    assert m.step(o).status == "solved"  # service resumes


def test_a_wrong_first_answer_holds_u_init():
    m = user_mpc(session_factory=lambda s: WrongAnswer("piqp", s, {0}))
    c = m.step(obs(ref=1e-3))
    assert c.status == "kkt_residual" and c.fallback == FALLBACK_HOLD
    np.testing.assert_array_equal(c.u, m.settings.u_init)
    assert m.counters["failures"] == {"kkt_residual": 1} and m.counters["fallback_hold"] == 1


# ---------------------------------------------------------------------------- build-time checks

@pytest.mark.parametrize("kw, match", [
    (dict(state_sources={"pos": "pos", "speed": "vel"}), r"state_sources names \['speed'\]"),
    (dict(state_sources={"pos": "pos"}), r"model state 'vel' has no measured source"),
    (dict(references={}), r"model output 'pos' has no reference"),
    (dict(references={"pos": "v_d"}), r"reference 'v_d': expected 'x_d'"),
    (dict(Q=(1.0, 2.0)), r"^Q = .*expected 1 numbers"),
    (dict(R1=(1.0, 2.0)), r"^R1 = .*expected 1 numbers"),
    (dict(u_max=(5.0, 5.0)), r"^u_max = .*expected 1 numbers"),
    (dict(du_min=(-1.0,)), "du_min and du_max must be given together"),
    (dict(x_min=(0.0,), x_max=(1.0,)), r"^x_min = .*expected 2 numbers"),
    (dict(kind="torque"), "unknown command kind 'torque'"),
    (dict(horizon=3), r"unknown MPC setting\(s\) \['horizon'\]"),
    (dict(signals=MPCSignals(("pos", "vel"), ("x_d",), CommandSpace(KIND_INPUT, [-4.0], [4.0]))),
     r"input bound of force \[-5.0, 5.0\] goes beyond what the actuator delivers \[-4.0, 4.0\]"),
    (dict(du_min=(-1.0,), du_max=(1.0,),
          signals=MPCSignals(("pos", "vel"), ("x_d",), CommandSpace(KIND_INPUT, [-5.0], [5.0], [-0.5], [0.5]))),
     r"rate bound of force \[-1.0, 1.0\] goes beyond the command space's \[-0.5, 0.5\]"),
    (dict(signals=MPCSignals(("pos", "vel"), ("x_d",), CommandSpace(KIND_INPUT, [-5.0], [5.0], [-0.5], [0.5]))),
     "the command space has rate bounds"),
    (dict(signals=MPCSignals(("pos",), ("x_d",), CommandSpace(KIND_INPUT, [-5.0], [5.0]))),
     r"1 state sources for the model's 2 \['pos', 'vel'\]"),
    (dict(signals=MPCSignals(("pos", "vel"), ("x_d",), CommandSpace(KIND_INPUT, [-5.0], [5.0])),
          references={"pos": "x_d"}), r"give signals or its pieces \(state_sources, references, kind\), not both"),
    (dict(signals=MPCSignals(("pos", "vel"), ("x_d",), CommandSpace(KIND_INPUT, [-5.0], [5.0])), kind="force"),
     "not both"),
])
def test_bad_inputs_name_the_bad_thing(kw, match):
    with pytest.raises(MPCSettingsError, match=match):
        user_mpc(**kw)


def test_a_model_with_feedthrough_or_bad_data_is_refused():
    with pytest.raises(MPCSettingsError, match="user_mpc: model has direct feedthrough D != 0"):
        linear_mpc(double_integrator(D=[[0.1]]), N_p=N_P, **WEIGHTS, u_min=(-F_MAX,), u_max=(F_MAX,),
                   references={"pos": "x_d"})
    with pytest.raises(MPCSettingsError, match="model must be a LinearModel, got dict"):
        linear_mpc({}, N_p=N_P, **WEIGHTS, u_min=(-F_MAX,), u_max=(F_MAX,), references={"pos": "x_d"})
    bad = linear_model(A_D * np.nan, B_D, C_D, TS, ("pos", "vel"), ("force",), ("pos",), Ac=A_D, Bc=B_D)
    with pytest.raises(MPCSettingsError, match="non-finite matrix entry"):
        linear_mpc(bad, N_p=N_P, **WEIGHTS, u_min=(-F_MAX,), u_max=(F_MAX,), references={"pos": "x_d"})


def test_beyond_the_command_space_is_allowed_for_analysis_only():
    cs = CommandSpace(KIND_INPUT, [-4.0], [4.0])
    m = user_mpc(signals=MPCSignals(("pos", "vel"), ("x_d",), cs), allow_beyond_actuator=True)
    assert m.command_space is cs and m.settings.u_max == (F_MAX,)


def test_a_constant_reference_and_renamed_sources():
    """The signals say where each state is measured and what each output tracks: the state
    read from attributes ``y``, ``ydot``, and a constant position reference of 2 cm, give the
    same step as the preview at 2 cm with the states under their own names."""
    a = user_mpc(state_sources={"pos": "y", "vel": "ydot"}, references={"pos": 0.02})
    b = user_mpc()
    assert a.signals.references == (0.02,)
    o = types.SimpleNamespace(t=0.0, y=0.01, ydot=-0.02, x_d=np.zeros(1))
    np.testing.assert_array_equal(a.step(o).u, b.step(obs(pos=0.01, vel=-0.02, ref=0.02)).u)


# ---------------------------------------------------------------------------- pickling

def test_pickle_round_trip_gives_the_same_step():
    """The recipe (model arrays, settings, signals) rebuilds the same QP; from a fresh setup
    the deterministic solver gives the same answer, bit for bit."""
    m = user_mpc(du_min=(-2.0,), du_max=(2.0,), x_min=(-np.inf, -V_MAX), x_max=(np.inf, V_MAX),
                 state_sources={"pos": "y", "vel": "ydot"})
    m2 = pickle.loads(pickle.dumps(m))
    assert m2.kind == KIND_INPUT and m2.signals.state_sources == ("y", "ydot") and m2.params is None
    np.testing.assert_array_equal(m2.command_space.rate_upper, [2.0])
    for ref in (1e-3, 0.05, 0.1):
        o = types.SimpleNamespace(t=0.0, y=0.0, ydot=0.05, x_d=np.full(N_P + 1, ref))
        np.testing.assert_array_equal(m2.step(o).u, m.step(o).u)


# ---------------------------------------------------------------------------- MPC1-3

def test_the_paper_mpcs_keep_their_kinds_and_signals():
    m1, m3 = build_mpc("mpc1"), build_mpc("mpc3")
    assert m1.command_space.kind == "valves" == m1.kind and m3.command_space.kind == "force" == m3.kind
    assert m1.signals.state_sources == ("P_A", "P_B", "x_p", "v")
    assert m1.signals.references == ("x_d", TABLE1.P_mid)  # r2 = P_mid (Section 3.1)
    assert m3.signals.state_sources == ("x_p", "v", "F_p") and m3.signals.references == ("x_d",)
    assert build_mpc("mpc2").command_space.rate_upper.tolist() == [30.0, 60.0]  # Table 1 (19)


def test_mpc3_through_signals_equals_the_signals_free_path():
    """``build_mpc("mpc3")`` (signals from paper_signals) and ``MPC(model, settings, params)``
    (no signals: the same tables by default) give the same step, bit for bit."""
    a = build_mpc("mpc3")
    b = MPC(a.model, default_settings("mpc3"), TABLE1)
    sig = paper_signals("mpc3", TABLE1, a.model)
    assert b.signals.state_sources == sig.state_sources and b.signals.references == sig.references
    op = operating_point(TABLE1)
    for x_p, v, xd in [(0.0, 0.0, 0.01), (0.02, -0.1, -0.05), (-0.1, 0.3, 0.1)]:
        F_p = (op.P_A - TABLE1.P_atm) * TABLE1.A_A - (op.P_B - TABLE1.P_atm) * TABLE1.A_B  # eq. (3)
        z = np.zeros(a.horizon + 1)
        o = Observation(0.0, x_p, v, op.P_A, op.P_B, F_p, np.full(a.horizon + 1, xd), z, z)
        ca, cb = a.step(o), b.step(o)
        np.testing.assert_array_equal(ca.u, cb.u)
        assert ca.kind == cb.kind == "force" and ca.status == cb.status == "solved"
