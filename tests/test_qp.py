"""The guarded PIQP session (hpea_analysis.control.qp): validation before PIQP, status
handling, answer verification and our own KKT certificate (V6, V7, V19, V20)."""

import math
import re
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import event, given
from hypothesis import strategies as st

from hpea_analysis.control.qp import (
    FAILURE_STATUSES, GuardedQP, KKTResiduals, PIQPSession, QPDataError, QPProblem, RawResult,
    SolverSettings, VerifyTolerances, bound_violation, kkt_residuals,
)

# A QP solved by hand (KKT conditions worked out on paper):
#   min 3 x1^2 + 2 x2^2 + x3^2/2 - x1 - 4 x2
#   s.t. x1 - 2 x2 = 1;  x1 - x2 <= 0.2;  2 x1 <= -1;  -1 <= x1 <= 1;  x3 >= 0.5.
# x3 sits at its bound (its cost rises for x3 > 0). On x1 = 1 + 2 x2 the unconstrained
# minimizer x2 = -3/14 violates x1 - x2 <= 0.2, so that row is active: x2 = -0.8, x1 = -0.6.
# Stationarity grad + A^T y + G^T (z_u - z_l) + z_bu - z_bl = 0 with grad = (-4.6, -7.2, 0.5)
# gives z_u[0] = 16.4, y = -11.8, z_bl[2] = 0.5; all other multipliers are zero.
HAND = dict(
    P=np.diag([6.0, 4.0, 1.0]), c=np.array([-1.0, -4.0, 0.0]),
    A=np.array([[1.0, -2.0, 0.0]]), b=np.array([1.0]),
    G=np.array([[1.0, -1.0, 0.0], [2.0, 0.0, 0.0]]),
    h_l=np.array([-np.inf, -np.inf]), h_u=np.array([0.2, -1.0]),
    x_l=np.array([-1.0, -np.inf, 0.5]), x_u=np.array([1.0, np.inf, np.inf]),
)
X_HAND = np.array([-0.6, -0.8, 0.5])
Y_HAND = np.array([-11.8])
ZU_HAND = np.array([16.4, 0.0])
ZBL_HAND = np.array([0.0, 0.0, 0.5])
# PIQP stops at eps_abs = 1e-8 on its (preconditioned) residuals; 1e-7 leaves room for the
# unscaling back to our units.
ATOL_PIQP = 1e-7
# Our certificate is evaluated in double precision on O(10) numbers: round-off only.
ATOL_ROUNDOFF = 1e-12


def hand_problem(**changes) -> QPProblem:
    return QPProblem(**{**HAND, **changes})


class Recorder:
    """A SolverSession double around the real PIQPSession that records every call and can
    replace the answer of chosen solves (fault injection, V19)."""

    def __init__(self, settings, faults=None):
        self.inner = PIQPSession(settings)
        self.calls = []
        self.faults = dict(faults or {})
        self.n_solve = 0

    def setup(self, problem):
        self.calls.append("setup")
        self.inner.setup(problem)

    def update(self, **vectors):
        self.calls.append(("update", tuple(sorted(vectors))))
        self.inner.update(**vectors)

    def solve(self):
        self.calls.append("solve")
        k = self.n_solve
        self.n_solve += 1
        raw = self.inner.solve()
        fault = self.faults.get(k)
        if fault is None:
            return raw
        if fault == "raise":
            raise RuntimeError("injected session failure")
        if fault == "nan":
            raw.x = np.full_like(raw.x, np.nan)
        elif fault == "outside":
            raw.x = raw.x + 10.0
        elif fault == "shape":
            raw.x = raw.x[:-1]
        else:
            raw.status = fault
        return raw


def recorder_factory(store, faults=None):
    def make(settings):
        s = Recorder(settings, faults)
        store.append(s)
        return s
    return make


# ---------------------------------------------------------------------------- correctness

def test_hand_qp_solution_and_piqp_sign_convention():
    q = GuardedQP(hand_problem())
    sol = q.solve()
    assert sol.status == "solved" and sol.ok
    np.testing.assert_allclose(sol.x, X_HAND, atol=ATOL_PIQP)
    np.testing.assert_allclose(sol.y, Y_HAND, atol=ATOL_PIQP * 100)  # multipliers: O(10) values
    np.testing.assert_allclose(sol.z_u - sol.z_l, ZU_HAND, atol=ATOL_PIQP * 100)
    np.testing.assert_allclose(sol.z_bu - sol.z_bl, -ZBL_HAND, atol=ATOL_PIQP * 100)
    assert sol.kkt.max_rel <= 1e-6  # V6
    assert sol.max_bound_violation <= 1e-6  # V7
    assert sol.iterations > 0 and sol.solve_time_us > 0  # PIQP's own figures (compute_timings)


def test_kkt_residuals_of_the_exact_hand_solution_and_of_perturbations():
    p = hand_problem()
    zeros2, zeros3 = np.zeros(2), np.zeros(3)
    r = kkt_residuals(p, X_HAND, Y_HAND, zeros2, ZU_HAND, ZBL_HAND, zeros3)
    assert max(r.primal_abs, r.dual_abs, r.gap_abs, r.complementarity) <= ATOL_ROUNDOFF
    # y off by 1: stationarity residual A^T * 1 = (1, -2, 0) -> infinity norm exactly 2.
    r = kkt_residuals(p, X_HAND, Y_HAND + 1.0, zeros2, ZU_HAND, ZBL_HAND, zeros3)
    assert r.dual_abs == pytest.approx(2.0, abs=ATOL_ROUNDOFF)
    # x1 moved to 1.5: beyond x_u = 1 by 0.5, A x - b = 2.1 off; row 2: 2*1.5 + 1 = 4 beyond.
    x = X_HAND.copy()
    x[0] = 1.5
    r = kkt_residuals(p, x, Y_HAND, zeros2, ZU_HAND, ZBL_HAND, zeros3)
    assert r.primal_abs == pytest.approx(4.0, abs=ATOL_ROUNDOFF)
    assert bound_violation(p, x) == pytest.approx(4.0, abs=ATOL_ROUNDOFF)
    # a negative multiplier is reported as the dual-sign residual
    r = kkt_residuals(p, X_HAND, Y_HAND, np.array([0.0, 0.3]), ZU_HAND, ZBL_HAND, zeros3)
    assert r.dual_sign == 0.0
    r = kkt_residuals(p, X_HAND, Y_HAND, zeros2, np.array([16.4, -0.3]), ZBL_HAND, zeros3)
    assert r.dual_sign == pytest.approx(0.3, abs=ATOL_ROUNDOFF)
    # non-finite input -> NaN residuals, never a pass
    r = kkt_residuals(p, np.array([np.nan, 0, 0]), Y_HAND, zeros2, ZU_HAND, ZBL_HAND, zeros3)
    assert math.isnan(r.max_rel)


def test_duality_gap_matches_objective_difference():
    # With exact duals the gap is 0; scaling every multiplier by 2 breaks stationarity and
    # changes the dual objective by (h_u^T z_u ...): gap = |x'Px + c'x + b'y + h_u'z_u - x_l'z_bl|
    p = hand_problem()
    r = kkt_residuals(p, X_HAND, 2 * Y_HAND, np.zeros(2), 2 * ZU_HAND, 2 * ZBL_HAND, np.zeros(3))
    xPx = X_HAND @ HAND["P"] @ X_HAND
    cx = HAND["c"] @ X_HAND
    expected = abs(xPx + cx + 2 * (HAND["b"] @ Y_HAND) + 2 * (0.2 * 16.4) - 2 * (0.5 * 0.5))
    assert r.gap_abs == pytest.approx(expected, rel=1e-12)


# ---------------------------------------------------------------------------- validation (V20)

def test_problem_validation_rejects_bad_matrices():
    with pytest.raises(QPDataError, match="not symmetric"):
        hand_problem(P=np.array([[6.0, 1.0, 0], [0, 4.0, 0], [0, 0, 1.0]]))
    with pytest.raises(QPDataError, match="non-finite"):
        hand_problem(P=np.diag([6.0, np.nan, 1.0]))
    with pytest.raises(QPDataError, match="shape"):
        hand_problem(c=np.zeros(4))
    with pytest.raises(QPDataError, match="NaN"):
        hand_problem(h_u=np.array([0.2, np.nan]))
    with pytest.raises(QPDataError, match="exceeds"):
        hand_problem(x_l=np.array([2.0, -np.inf, 0.5]))
    with pytest.raises(QPDataError, match="1e\\+30"):
        hand_problem(x_u=np.array([1e31, np.inf, np.inf]))
    with pytest.raises(QPDataError, match="\\+inf lower"):
        hand_problem(x_l=np.array([np.inf, -np.inf, 0.5]))


@pytest.mark.parametrize("vectors, match", [
    ({"c": np.zeros(4)}, "shape"),
    ({"c": np.zeros((3, 1))}, "shape"),
    ({"c": np.array([0.0, np.nan, 0.0])}, "finite"),
    ({"c": np.array([0.0, np.inf, 0.0])}, "finite"),
    ({"b": np.array([np.nan])}, "finite"),
    ({"h_u": np.array([np.nan, -1.0])}, "NaN"),
    ({"h_l": np.array([np.nan, -np.inf])}, "NaN"),
    ({"x_l": np.array([-1.0, np.nan, 0.5])}, "NaN"),
    ({"h_u": np.array([np.inf, -1.0])}, "pattern"),
    ({"x_u": np.array([1.0, 3.0, np.inf])}, "pattern"),
    ({"x_l": np.array([1.5, -np.inf, 0.5])}, "exceeds"),
    ({"h_u": np.array([1e30, -1.0])}, "PIQP would drop"),
    ({"P": np.eye(3)}, "not an updatable"),
    ({"c": ["a", "b", "c"]}, "numeric"),
])
def test_bad_update_never_reaches_the_session(vectors, match):
    store = []
    q = GuardedQP(hand_problem(), session_factory=recorder_factory(store))
    assert q.solve().ok
    before = list(store[0].calls)
    with pytest.raises(QPDataError, match=match):
        q.update(**vectors)
    assert store[0].calls == before  # the session saw nothing
    sol = q.solve()  # a stale problem is never solved
    assert sol.status == "rejected_data" and not sol.ok and sol.x is None
    assert store[0].calls == before
    assert q.counts["rejected_updates"] == 1
    # a good update restores service, through update() (no new setup after a rejection)
    sol = q.solve_with(c=HAND["c"])
    assert sol.ok
    assert store[0].calls[len(before):] == [("update", ("c",)), "solve"]
    np.testing.assert_allclose(sol.x, X_HAND, atol=ATOL_PIQP)


def test_update_is_applied_and_first_data_goes_through_setup():
    store = []
    q = GuardedQP(hand_problem(), session_factory=recorder_factory(store))
    assert store[0].calls == ["setup"]  # setup at construction, before any update
    # moving the row bound x1 - x2 <= 0.2 to <= 0.5: x2 = -0.8 -> x1 - x2 = 1 + x2 <= 0.5,
    # x2 = -0.5 violates 2 x1 <= -1 (x1 = 0), so row 2 becomes active: x1 = -0.5, x2 = -0.75.
    sol = q.solve_with(h_u=np.array([0.5, -1.0]))
    assert sol.ok
    np.testing.assert_allclose(sol.x, [-0.5, -0.75, 0.5], atol=ATOL_PIQP)
    assert store[0].calls[1:] == [("update", ("h_u",)), "solve"]


def test_piqp_session_refuses_update_or_solve_before_setup():
    # PIQP 0.7 crashes the process on update() before setup(); our session raises instead.
    s = PIQPSession()
    with pytest.raises(RuntimeError, match="before a successful setup"):
        s.update(c=np.zeros(3))
    with pytest.raises(RuntimeError, match="before a successful setup"):
        s.solve()


def test_settings_validation():
    with pytest.raises(ValueError, match="max_iter"):
        SolverSettings(max_iter=0)
    with pytest.raises(ValueError, match="eps_abs"):
        SolverSettings(eps_abs=float("nan"))
    with pytest.raises(ValueError, match="tolerance"):
        VerifyTolerances(bound=-1.0)
    with pytest.raises(ValueError, match="unknown PIQP setting"):
        GuardedQP(hand_problem(), SolverSettings(extra={"no_such_setting": 1}))


# ---------------------------------------------------------------------------- statuses (V19)

@pytest.mark.parametrize("fault, status", [
    ("PIQP_MAX_ITER_REACHED", "max_iter_reached"),
    ("PIQP_PRIMAL_INFEASIBLE", "primal_infeasible"),
    ("PIQP_DUAL_INFEASIBLE", "dual_infeasible"),
    ("PIQP_NUMERICS", "numerics"),
    ("PIQP_UNSOLVED", "unsolved"),
    ("PIQP_SOMETHING_NEW", "unknown_status"),
    ("nan", "nonfinite_result"),
    ("outside", "bound_violation"),
    ("shape", "bad_result_shape"),
    ("raise", "solver_exception"),
])
def test_injected_faults_are_reported_and_force_a_fresh_setup(fault, status):
    store = []
    q = GuardedQP(hand_problem(), session_factory=recorder_factory(store, {0: fault}))
    sol = q.solve()
    assert sol.status == status and not sol.ok
    assert status in FAILURE_STATUSES
    # the next solve starts from a fresh setup (no solver state survives a failure)
    n = len(store[0].calls)
    sol = q.solve_with(c=HAND["c"])
    assert sol.ok
    assert store[0].calls[n:] == ["setup", "solve"]
    np.testing.assert_allclose(sol.x, X_HAND, atol=ATOL_PIQP)


def test_real_piqp_iteration_limit_and_infeasibility():
    q = GuardedQP(hand_problem(), SolverSettings(max_iter=1))
    sol = q.solve()
    assert sol.status == "max_iter_reached" and sol.qp_status == "PIQP_MAX_ITER_REACHED"
    # 2 x1 <= -1 with x1 >= -1 is feasible, but 2 x1 <= -3 is not (x1 >= -1 gives 2 x1 >= -2)
    q = GuardedQP(hand_problem(h_u=np.array([0.2, -3.0])))
    sol = q.solve()
    assert sol.status == "primal_infeasible" and not sol.ok


def test_retry_after_the_iteration_limit_is_verified_counted_and_resets_the_session():
    # max_iter=1 makes real PIQP stop at its limit on the hand QP (test above); the retry
    # settings lift the limit on a separate solver: the answer is the hand solution, verified
    q = GuardedQP(hand_problem(), SolverSettings(max_iter=1, retry=(("max_iter", 250),)))
    setups = q.counts["setups"]
    sol = q.solve()
    assert sol.ok and sol.retried and q.counts["retries"] == 1
    np.testing.assert_allclose(sol.x, X_HAND, atol=ATOL_PIQP)
    assert sol.kkt_max_rel <= 1e-6
    # the main solver hit its limit: the next solve starts from a fresh setup, and fails again
    # at max_iter=1 before its own retry succeeds
    sol = q.solve_with(c=HAND["c"])
    assert q.counts["setups"] == setups + 1 and sol.ok and q.counts["retries"] == 2
    # a retry that fails too is reported with its own status, never as solved
    q = GuardedQP(hand_problem(), SolverSettings(max_iter=1, retry=(("eps_abs", 1e-9),)))
    sol = q.solve()
    assert sol.status == "max_iter_reached" and sol.retried and not sol.ok
    # the retry's settings are really applied: an unknown name is a solver exception
    q = GuardedQP(hand_problem(), SolverSettings(max_iter=1, retry=(("no_such_setting", 1),)))
    sol = q.solve()
    assert sol.status == "solver_exception" and "no_such_setting" in sol.message
    with pytest.raises(ValueError, match="retry eps_abs"):
        SolverSettings(retry=(("eps_abs", -1.0),))
    with pytest.raises(ValueError, match="at least one"):
        SolverSettings(retry=())


def test_fresh_solve_is_independent_of_the_session_history():
    # fresh=True sets the solver up from the current data: the answer equals a new session's
    # bit for bit, whatever was solved before
    q = GuardedQP(hand_problem())
    for c in ([1.0, 2.0, 0.0], [-3.0, 0.5, 1.0]):
        q.solve_with(c=np.array(c))
    a = q.solve_with(fresh=True, c=HAND["c"])
    b = GuardedQP(hand_problem()).solve()
    assert a.ok and b.ok and np.array_equal(a.x, b.x)


def test_kkt_check_can_fail_a_solved_answer():
    # With a tolerance below what PIQP reaches, a "solved" answer must be refused.
    q = GuardedQP(hand_problem(), SolverSettings(eps_abs=1e-3, eps_rel=1e-3),
                  tol=VerifyTolerances(kkt=1e-14))
    sol = q.solve()
    assert sol.qp_status == "PIQP_SOLVED"
    assert sol.status == "kkt_residual" and not sol.ok
    assert sol.kkt.max_rel > 1e-14


class NeverSolved:
    """A session double answering a fixed RawResult (for shape and type handling)."""

    def __init__(self, raw):
        self.raw = raw

    def setup(self, problem):
        pass

    def update(self, **vectors):
        pass

    def solve(self):
        return self.raw


def test_non_numeric_result_is_a_bad_shape_not_a_crash():
    raw = RawResult("PIQP_SOLVED", x="junk", y=np.zeros(1), z_l=np.zeros(2), z_u=np.zeros(2),
                    z_bl=np.zeros(3), z_bu=np.zeros(3))
    q = GuardedQP(hand_problem(), session_factory=lambda s: NeverSolved(raw))
    sol = q.solve()
    assert sol.status == "bad_result_shape" and not sol.ok


# ---------------------------------------------------------------------------- properties

@st.composite
def random_qps(draw):
    n = draw(st.integers(2, 8))
    m = draw(st.integers(0, 6))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(n, n))
    P = L @ L.T + 0.1 * np.eye(n)
    c = rng.normal(size=n) * 10
    G = rng.normal(size=(m, n))
    x0 = rng.uniform(-1, 1, size=n)  # a feasible point by construction
    g0 = G @ x0
    h_l = np.where(rng.random(m) < 0.5, g0 - rng.uniform(0, 1, m), -np.inf)
    h_u = np.where(rng.random(m) < 0.5, g0 + rng.uniform(0, 1, m), np.inf)
    x_l = x0 - rng.uniform(0, 2, n)
    x_u = x0 + rng.uniform(0, 2, n)
    return QPProblem(P=P, c=c, G=G if m else None, h_l=h_l if m else None,
                     h_u=h_u if m else None, x_l=x_l, x_u=x_u)


@given(random_qps())
def test_random_feasible_qps_solve_and_certify(problem):
    # V6/V7 on random strictly convex feasible QPs: solved, within bounds, KKT <= 1e-6.
    sol = GuardedQP(problem).solve()
    assert sol.status == "solved", sol.message
    assert sol.max_bound_violation <= 1e-6
    assert sol.kkt.max_rel <= 1e-6
    assert isinstance(sol.kkt, KKTResiduals)


def test_trusted_answer_of_the_wrong_size_is_a_bad_shape_not_read():
    # A "trusted" answer (PIQPSession's own copies) skips the Python conversion; its sizes
    # are then checked by the compiled certificate before anything is read. x is one entry
    # short: the hand problem has n = 3.
    raw = RawResult("PIQP_SOLVED", x=np.zeros(2), y=np.zeros(1), z_l=np.zeros(2),
                    z_u=np.zeros(2), z_bl=np.zeros(3), z_bu=np.zeros(3), trusted=True)
    q = GuardedQP(hand_problem(), session_factory=lambda s: NeverSolved(raw))
    sol = q.solve()
    assert sol.status == "bad_result_shape" and not sol.ok and sol.x is None
    assert "result x has shape (2,), expected (3,)" in sol.message
    # the same for the last vector (z_bu, index 5)
    raw2 = RawResult("PIQP_SOLVED", x=np.zeros(3), y=np.zeros(1), z_l=np.zeros(2),
                     z_u=np.zeros(2), z_bl=np.zeros(3), z_bu=np.zeros(4), trusted=True)
    sol = GuardedQP(hand_problem(), session_factory=lambda s: NeverSolved(raw2)).solve()
    assert sol.status == "bad_result_shape" and "z_bu" in sol.message


def test_kkt_residuals_refuse_vectors_of_the_wrong_size():
    p = hand_problem()
    with pytest.raises(ValueError, match="x: expected 3 entries, got 2"):
        kkt_residuals(p, np.zeros(2), Y_HAND, np.zeros(2), ZU_HAND, ZBL_HAND, np.zeros(3))
    with pytest.raises(ValueError, match="z_u: expected a vector"):
        kkt_residuals(p, X_HAND, Y_HAND, np.zeros(2), np.zeros((2, 1)), ZBL_HAND, np.zeros(3))


def test_max_rel_of_the_guard_is_the_largest_scaled_residual():
    sol = GuardedQP(hand_problem()).solve()
    k = sol.kkt
    assert sol.kkt_max_rel == max(k.primal_rel, k.dual_rel, k.gap_rel, k.dual_sign_rel)
    assert sol.kkt_max_rel == k.max_rel
    # a NaN residual is never hidden by the maximum (Python's max would drop it by position)
    assert math.isnan(replace(k, gap_rel=math.nan).max_rel)


def _stacked(c, hl, hu):
    return np.concatenate([c, hl, hu]).astype(np.float64)


def test_solve_stacked_gives_the_answer_of_solve_with():
    # moved row bound as in test_update_is_applied...: x = (-0.5, -0.75, 0.5) by hand
    hu = np.array([0.5, -1.0])
    store = []
    q = GuardedQP(hand_problem(), session_factory=recorder_factory(store))
    sol = q.solve_stacked(_stacked(HAND["c"], HAND["h_l"], hu))
    assert sol.ok
    np.testing.assert_allclose(sol.x, [-0.5, -0.75, 0.5], atol=ATOL_PIQP)
    assert store[0].calls[1:] == [("update", ("c", "h_l", "h_u")), "solve"]
    ref = GuardedQP(hand_problem()).solve_with(c=HAND["c"], h_l=HAND["h_l"], h_u=hu)
    assert np.array_equal(sol.x, ref.x)
    assert q.problem.h_u.tolist() == [0.5, -1.0]  # the current data is the stacked one


@pytest.mark.parametrize("change, match", [
    ({"c": np.array([np.nan, -4.0, 0.0])}, "c\\[0\\] = nan: must be finite"),
    ({"c": np.array([np.inf, -4.0, 0.0])}, "must be finite"),
    ({"h_u": np.array([np.nan, -1.0])}, "NaN"),
    ({"h_u": np.array([np.inf, -1.0])}, "pattern"),
    ({"h_l": np.array([0.0, -np.inf])}, "pattern"),
    ({"h_u": np.array([1e30, -1.0])}, "PIQP would drop"),
    ({"h_l": np.array([-np.inf, -np.inf]), "h_u": np.array([0.2, -1.0]), "short": True}, "shape"),
])
def test_solve_stacked_rejects_what_update_rejects(change, match):
    store = []
    q = GuardedQP(hand_problem(), session_factory=recorder_factory(store))
    assert q.solve().ok
    before = list(store[0].calls)
    v = {"c": HAND["c"], "h_l": HAND["h_l"], "h_u": HAND["h_u"], **change}
    vec = _stacked(v["c"], v["h_l"], v["h_u"])
    if change.get("short"):
        vec = vec[:-1]
    sol = q.solve_stacked(vec)
    assert sol.status == "rejected_data" and not sol.ok and sol.x is None
    assert re.search(match, sol.message)
    assert store[0].calls == before  # the session saw nothing
    assert q.counts["rejected_updates"] == 1
    assert q.solve().status == "rejected_data"  # stale data is never solved
    assert q.solve_stacked(_stacked(HAND["c"], HAND["h_l"], HAND["h_u"])).ok  # service resumes


# entries a sample's vector may carry, the troublesome ones over-represented
_BAD = st.sampled_from([np.nan, np.inf, -np.inf, 1e30, -1e30, 1e29, 5.0, -5.0])


@given(st.lists(st.floats(-10, 10), min_size=3, max_size=3),
       st.lists(st.floats(-10, 10), min_size=2, max_size=2),
       st.dictionaries(st.integers(0, 6), _BAD, max_size=3), st.booleans())
def test_property_solve_stacked_decides_like_update(c, hu, changes, short):
    # The compiled check of solve_stacked must accept exactly the data update() accepts, and
    # a refusal must carry update()'s message and counts (V20). The hand problem has n = 3 and
    # m = 2: vec = [c (3), h_l (2), h_u (2)] with h_l = -inf (its pattern) and a finite h_u,
    # then up to three entries replaced (NaN, infinities, PIQP's 1e30, a finite h_l);
    # `short` drops the last entry (wrong size).
    vec = np.array(c + [-np.inf, -np.inf] + hu, dtype=np.float64)
    for i, v in changes.items():
        vec[i] = v
    if short:
        vec = vec[:-1]
    a = GuardedQP(hand_problem())
    b = GuardedQP(hand_problem())
    sa = a.solve_stacked(vec.copy())
    try:
        b.update(c=vec[:3], h_l=vec[3:5], h_u=vec[5:])
        accepted = True
    except QPDataError as exc:
        accepted, msg = False, str(exc)
    event(f"accepted: {accepted}")
    if accepted:
        assert sa.status != "rejected_data"
        sb = b.solve()
        assert sa.status == sb.status
        if sa.ok:
            assert np.array_equal(sa.x, sb.x)
    else:
        assert sa.status == "rejected_data" and sa.message == msg
        assert a.counts["rejected_updates"] == 1 and a.counts["setups"] == 1  # PIQP untouched
