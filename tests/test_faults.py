"""Solver fault injection in the closed loop (VERIFICATION.md V19).

Faults are injected below the guarded QP by :class:`hpea_analysis.verification.FaultSession`
(a double of the PIQP session, through ``build_mpc(session_factory=...)``): PIQP's
iteration limit, infeasibility made in the data (real PIQP finds it), a numerical failure, a
"solved" answer holding a NaN, with a wrong shape or beyond a bound, and a crash. Also the
real PIQP with ``max_iter = 1`` (through the settings) and a solve slowed past the sample
period. In every case, in the closed loop (:func:`hpea_analysis.sim.loop.simulate`):

* the fallback acts in the same sample (previous plan shifted, then the previous input held);
* every applied input is finite and within its bounds (MPC2: within its rate bounds);
* each failure is counted by the closed loop and by the controller, and the run recovers
  (every later sample solved, from a fresh ``setup()``);
* a per-sample time-budget overrun is detected and counted.

Complementary to tests/test_qp.py and tests/test_mpc.py (the guard and the controller alone).
"""

from __future__ import annotations

import numpy as np
import pytest

from hpea_analysis import verification as V
from hpea_analysis.control.mpc import build_mpc
from hpea_analysis.params import TABLE1

P = TABLE1
BURST = [8, 9, 10]  # faulty samples (solve indices) of the burst runs


@pytest.mark.parametrize("kind", sorted(V.FAULT_KINDS))
@pytest.mark.parametrize("name", V.MPC_NAMES)
def test_fault_fallback_in_the_same_sample(name, kind):
    r, rec, ctrl, store = V.fault_run(name, P, {j: kind for j in BURST})
    assert [k for _, k in store[0].injected] == [kind] * 3  # the double did inject, 3 times
    # the status of each faulty sample is the fault's, and the fallback is the shifted plan
    assert [rec.log[j][0] for j in BURST] == [V.FAULT_KINDS[kind]] * 3
    assert [r.fallback[j] for j in BURST] == ["shifted_plan"] * 3
    # the applied input of a faulty sample is the previous plan's next step, exactly
    plan = rec.log[BURST[0] - 1][2]  # info of the last solved sample
    assert plan["plan_index"] == 0
    for i, j in enumerate(BURST, start=1):
        assert rec.log[j][2]["plan_index"] == i
    # counted once per faulty sample, by the loop and by the controller
    assert r.counters["solver_failures"] == 3 and r.counters["fallbacks"] == 3
    assert ctrl.counters["failures"] == {V.FAULT_KINDS[kind]: 3}
    assert ctrl.counters["fallback_shifted_plan"] == 3
    # nothing the plant saw was out of bounds, nothing non-finite, no loop hold
    assert V.check_fault_run(r, rec, ctrl, P, BURST, V.FAULT_KINDS[kind], recover_after=BURST[-1] + 1) == []
    # recovery from a fresh setup() (the guard re-sets up after each failure)
    assert all(s == "solved" for s, _, _ in rec.log[BURST[-1] + 1:])


@pytest.mark.parametrize("name", V.MPC_NAMES)
def test_persistent_fault_shifts_then_holds_then_recovers(name):
    N = build_mpc(name, P).horizon
    faulty = list(range(5, 5 + N + 3))
    r, rec, ctrl, _ = V.fault_run(name, P, {j: "numerics" for j in faulty}, n_samples=5 + N + 10)
    fb = [r.fallback[j] for j in faulty]
    # the plan lasts N - 1 more samples; then the previous applied input is held
    assert fb == ["shifted_plan"] * (N - 1) + ["hold"] * (len(faulty) - N + 1)
    held = np.asarray(r.cmd_applied, float)[faulty[N - 1]:faulty[-1] + 1]
    np.testing.assert_array_equal(held, np.repeat(held[:1], len(held), axis=0))  # exactly held
    assert V.check_fault_run(r, rec, ctrl, P, faulty, "numerics", recover_after=faulty[-1] + 1) == []


@pytest.mark.parametrize("name", V.MPC_NAMES)
def test_real_piqp_max_iterations_setting(name):
    # max_iter = 1: the real PIQP stops at its iteration limit every sample; every sample
    # holds the initial input (no plan was ever made), counted every time
    r, rec, ctrl, _ = V.fault_run(name, P, {}, n_samples=12, edit=lambda s: s.with_solver(max_iter=1))
    assert [s for s, _, _ in rec.log] == ["max_iter_reached"] * 12
    assert set(r.fallback) == {"hold"}
    np.testing.assert_array_equal(np.asarray(r.cmd_applied, float),
                                  np.tile(np.asarray(ctrl.settings.u_init, float), (12, 1)))
    assert V.check_fault_run(r, rec, ctrl, P, range(12), "max_iter_reached") == []


@pytest.mark.parametrize("name", V.MPC_NAMES)
def test_infeasible_fault_is_found_by_the_real_solver(name):
    # the "infeasible" double only corrupts the data below the guard; the verdict is PIQP's
    r, rec, ctrl, store = V.fault_run(name, P, {6: "infeasible"}, n_samples=10)
    assert rec.log[6][0] == "primal_infeasible"
    assert rec.log[6][2]["qp_status"] == "PIQP_PRIMAL_INFEASIBLE"
    assert rec.log[7][0] == "solved"  # clean data again from a fresh setup()


@pytest.mark.parametrize("name", V.MPC_NAMES)
def test_budget_overrun_detected_and_counted(name):
    Ts = build_mpc(name, P).Ts
    r, rec, ctrl, _ = V.fault_run(name, P, {4: "slow"}, n_samples=10, delay_s=1.5 * Ts)
    calc = np.asarray(r.calc_ns)
    assert calc[4] > 1.5 * Ts * 1e9  # the slowed sample took longer than its period
    # the closed loop counts every sample over its period; the controller flags its own budget
    assert r.counters["budget_overruns"] == int(np.sum(calc > Ts * 1e9)) >= 1
    assert rec.log[4][2]["overrun"] is True and ctrl.counters["overruns"] >= 1
    assert rec.log[4][0] == "solved"  # the late answer is still a verified answer, used


def test_fault_session_rejects_unknown_kinds():
    with pytest.raises(ValueError, match="unknown fault kinds"):
        V.FaultSession(None, {0: "gremlins"})


def test_measured_v19_record():
    rec = V.measure_faults(P)[0]
    assert rec.id == "V19" and rec.passed and rec.figure == 0
    assert rec.details["cases"] == len(V.FAULT_KINDS) + 3 * 3  # quick: fault kinds on MPC2
    assert rec.details["problems"] == {}


def test_check_fault_run_detects_a_missing_fallback():
    # the checker must be able to fail: a clean run claimed to have faults at BURST
    r, rec, ctrl, _ = V.fault_run("mpc2", P, {})
    bad = V.check_fault_run(r, rec, ctrl, P, BURST, "numerics")
    assert any("no fallback" in b for b in bad) and any("solver_failures = 0" in b for b in bad)
