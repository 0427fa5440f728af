"""The peer comparison of the benchmark (issue 7) is itself verified: not timing tests.

On the real closed-loop states of a short demanding run (rest, an 80 mm step, a 4 Hz sine of
20 mm as in the paper-like scenario; 60 samples per MPC, with input and rate bounds active:
checked below), each peer formulation returns the same
first input as our guarded PIQP session to the tolerance stated in
``bench.peers.PEER_TOLERANCES`` (reasons there), and no feasible peer answer is cheaper than
ours. OSQP on MPC1 is the documented exception (ADMM does not converge on a QP of Hessian
condition 5.3e9): there the test asserts what the benchmark reports, that every disagreement
is a peer answer costing more than ours or failing. A negative control shows the comparison
detects a wrong answer. No wall-clock figure is asserted anywhere.
"""

import json
import math

import numpy as np
import pytest

from hpea_analysis.bench import goals as BG
from hpea_analysis.bench import names as BN
from hpea_analysis.bench import peers as BP
from hpea_analysis.bench import run as BR
from hpea_analysis.bench import samples as BS
from hpea_analysis.bench import tables as BTab
from hpea_analysis.bench import timing as BT
from hpea_analysis.params import TABLE1
from hpea_analysis.sim.scenarios import Scenario, Segment, as_reference
from hpea_analysis.sim.loop import SimOptions, run

pytest.importorskip("osqp")
pytest.importorskip("cvxpy")


@pytest.fixture(scope="module")
def states():
    """Per MPC: (controller, recorded samples, thetas, our verified answers)."""
    sc = Scenario((Segment("hold", 0.05, label="rest"), Segment("step", 0.3, to=0.08, label="step"),
                   Segment("sine", 0.25, amplitude=0.02, frequency=4.0, label="sine 4 Hz")),
                  0.0, "peer-test", "short run with saturations for the peer comparison")
    ref = as_reference(sc, TABLE1.dt_plant)
    out = {}
    for name in BN.MPCS:
        r = run(name, sc, TABLE1, SimOptions())
        ctrl = BT.make_bench_controller(name, TABLE1)
        S = BS.samples_from_run(r, ref, ctrl.horizon)
        th = BP.qp_thetas(ctrl, S)
        ours = BP.our_answers(BT.make_bench_controller(name, TABLE1), th)
        out[name] = (ctrl, S, th, ours)
    return out


#: A constraint counts as active within this distance of its bound (QP units; V7 accuracy).
ACTIVE_TOL = 1e-6


def test_states_exercise_the_bounds(states):
    # the golden run saturates: in some samples an input bound (x_l/x_u of the QP) or a rate
    # row (MPC2, (19)) of the plan is active, so the comparison covers active constraints, not
    # only the unconstrained law
    for name, (ctrl, _, th, ours) in states.items():
        assert ours.ok.all(), name  # every QP of the run is solved and verified by the guard
        q = ctrl.qp
        active = 0
        for j in range(len(th)):
            z = ours.z[j]
            _, hl, hu = q.vectors(th[j])
            act = (z - q.x_l <= ACTIVE_TOL) | (q.x_u - z <= ACTIVE_TOL)
            if q.m:
                g = q.G @ z
                act_rows = (g - hl <= ACTIVE_TOL) | (hu - g <= ACTIVE_TOL)
                act = np.concatenate([act[:q.n_u], act_rows])
            else:
                act = act[:q.n_u]
            active += int(act.any())
        assert active > 0, name


def test_qp_thetas_reproduce_the_controllers_qp(states):
    # our answer from the rebuilt theta is the command the controller applied in closed loop
    # (both are ours; tolerance: the polished/unpolished answers of the same QP, 1e-6 scaled)
    for name, (ctrl, S, th, ours) in states.items():
        u0 = BP.scaled_first_inputs(ctrl, S.commands)
        np.testing.assert_allclose(ours.z[:, :ctrl.qp.nu], u0, rtol=0, atol=1e-5, err_msg=name)


@pytest.mark.parametrize("peer_name", BP.PEER_NAMES)
@pytest.mark.parametrize("name", BN.MPCS)
def test_peer_returns_our_first_input(states, name, peer_name):
    ctrl, _, th, ours = states[name]
    peer = BP.build_peers(ctrl, (peer_name,))[peer_name]
    pr = BP.run_peer(peer, name, th, ours, n_samples=len(th))
    # no feasible peer answer is cheaper than ours (our answer is optimal to 1e-7 relative)
    assert pr.peer_better == 0 and pr.max_cost_gap_rel <= BP.PEER_COST_TOL
    if (name, peer_name) == ("mpc1", "osqp"):
        # documented exception: every disagreement is explained by a costlier or infeasible
        # peer answer, and the failures are OSQP's own (max iterations / inaccurate)
        assert pr.disagreements == pr.peer_worse
        assert all("maximum iterations" in k or "inaccurate" in k for k in pr.failures)
        return
    if (name, peer_name) == ("mpc1", "daqp"):
        # documented exception (issue 14 item 4, condition 5.3e9): DAQP refuses part of MPC1's
        # QPs, exit flags 4 (inexact) and -2 (cycling), counted; its accepted answers agree
        assert set(pr.failures) <= {"DAQP_EXITFLAG_4", "DAQP_EXITFLAG_-2"}
        assert pr.disagreements == 0 and pr.compared == len(th) - sum(pr.failures.values())
        return
    assert pr.failures == {}
    assert pr.compared == len(th)
    assert pr.max_first_input_diff <= BP.PEER_TOLERANCES[peer_name][name]
    assert pr.agrees


def test_comparison_detects_a_wrong_answer(states):
    # negative controls on MPC3: (a) first inputs shifted by 10x the tolerance -> every sample
    # disagrees; (b) shifted by 0.05 (scaled), far enough for the cost (second order in the
    # shift, Hessian eigenvalues >= 1.8) to exceed PEER_COST_TOL -> the peer is found cheaper
    # and feasible in every sample, i.e. "ours not optimal" is detected
    name = "mpc3"
    ctrl, _, th, ours = states[name]
    q = ctrl.qp
    mid = 0.5 * (q.x_l[:q.nu] + q.x_u[:q.nu])  # shift towards the interior: stays feasible
    peer = BP.build_peers(ctrl, ("piqp_sparse",))["piqp_sparse"]
    for shift, expect_better in ((10 * BP.PEER_TOLERANCES["piqp_sparse"][name], False), (0.05, True)):
        bad = ours.z.copy()
        bad[:, :q.nu] += shift * np.sign(mid - bad[:, :q.nu])
        pr = BP.run_peer(peer, name, th, BP.OurAnswers(bad, ours.ok), len(th))
        assert pr.disagreements == len(th)
        if expect_better:
            assert pr.peer_better == len(th) and not pr.ours_optimal
            # the same answers with a certified duality gap that covers the excess cost (weak
            # duality: J_ours - J* <= gap) are "cheaper within our certificate", not a defect
            pr = BP.run_peer(peer, name, th, BP.OurAnswers(bad, ours.ok, np.full(len(th), 1e12)), len(th))
            assert pr.peer_better == 0 and pr.peer_cheaper_within_gap == len(th)
            assert pr.max_cheaper_within_gap_rel > BP.PEER_COST_TOL
            # ... and a certified gap below the excess is still a defect
            pr = BP.run_peer(peer, name, th, BP.OurAnswers(bad, ours.ok, np.full(len(th), 1e-12)), len(th))
            assert pr.peer_better == len(th)


def test_cost_ignores_slack_below_its_bound(states):
    # MPC1's slacks carry a linear penalty (mpc.MPC1_SLACK_PENALTY, 1e5): a slack of -1e-7
    # must not look like a cheaper answer; the cost is evaluated on the projection
    ctrl, _, th, ours = states["mpc1"]
    q = ctrl.qp
    z = ours.z[0].copy()
    z[q.n_u:] = 0.0  # the interior-point slacks are ~1e-10 > 0, worth ~1e-5 of cost at 1e5
    J0, v0 = BP.qp_cost_and_violation(q, th[0], z)
    z[q.n_u:] = -1e-7
    J1, v1 = BP.qp_cost_and_violation(q, th[0], z)
    assert J1 == pytest.approx(J0, rel=1e-12, abs=1e-9)
    # v0: the rows at zero slack, evaluated in double precision (round-off, measured 3e-16)
    assert v1 == pytest.approx(1e-7, rel=1e-6) and v0 <= 1e-12


def test_replay_reproduces_the_closed_loop(states):
    # a fresh controller replaying the rebuilt observations returns the closed loop's commands
    # exactly (deterministic PIQP with the same session history): the timed samples are the
    # closed loop's own QPs
    for name, (_, S, _, _) in states.items():
        ctrl = BT.make_bench_controller(name, TABLE1)
        tr = BT.time_controller(ctrl, S, len(S), warmup_controller=BT.make_bench_controller(name, TABLE1))
        assert tr.replay_max_abs_diff == 0.0, name
        assert tr.statuses == {"solved": len(S)}
        assert np.isfinite(tr.piqp_run_us).all()  # PIQP's own time is reported on every call


def test_goal_verdicts():
    # hand-made document: 80 us against a 40 us goal is missed by 2.00x; a speed-up of 50x
    # meets >= 40x; a missing figure is "NOT MEASURED" with the reason (MPC3 has no record)
    doc = {"controllers": {"mpc2": {"median_us": 80.0, "p99_us": 100.0, "speedup_vs_cvxpy": 50.0}}}
    g = {x["key"]: x for x in BG.evaluate_goals(doc)}
    assert g["mpc2_median"]["verdict"] == "NOT MET: 2.00x over the goal"
    assert g["mpc2_p99"]["met"] and g["mpc2_p99"]["verdict"] == "MET"
    assert g["mpc2_vs_cvxpy"]["met"]
    assert g["mpc3_median"]["verdict"] == "NOT MEASURED: MPC3 not measured (--controllers)"
    assert not g["mpc3_median"]["met"]


def test_v18_needs_ten_thousand_samples():
    # 9,999 samples under the limits still fail V18 (VERIFICATION.md: >= 10,000 samples)
    rec = {"n_samples": 9_999, "Ts_ms": 10.0, "p99_us": 100.0, "max_us": 200.0, "median_us": 50.0}
    checks = BG.v18_checks({"controllers": {"mpc3": rec}}, "test")
    assert [c.passed for c in checks] == [False, False]
    rec["n_samples"] = 10_000
    assert [c.passed for c in BG.v18_checks({"controllers": {"mpc3": rec}}, "test")] == [True, True]
    rec["max_us"] = 10_001.0  # max > Ts = 10 ms
    assert [c.passed for c in BG.v18_checks({"controllers": {"mpc3": rec}}, "test")] == [True, False]


def test_load_bench_rejects_other_parameters(tmp_path):
    p = tmp_path / "bench.json"
    p.write_text(json.dumps({"schema": 1, "controllers": {}, "params_hash": "not-this-one"}))
    doc, note = BR.load_bench(p, TABLE1)
    assert doc is None and "other parameters" in note
    doc, note = BR.load_bench(tmp_path / "missing.json", TABLE1)
    assert doc is None and "make bench" in note
    assert math.isfinite(BP.PEER_COST_TOL)


def test_agreement_rows_match_their_columns():
    # one row per (MPC, peer) with a cell for every column of the report's and the bench's table
    pr = BP.PeerRun("osqp", "mpc2", np.array([10.0, 12.0]), np.array([5.0, 6.0]), {}, 2, 1e-9, 1e-4,
                    0, 0, peer_cheaper_within_gap=1, max_cheaper_within_gap_rel=2e-7)
    doc = {"controllers": {"mpc2": {"peers": {"osqp": BP.peer_record(pr, 11.0)}}}}
    rows = BTab.peer_agreement_rows(doc)
    assert len(rows) == 1 and len(rows[0]) == len(BTab.AGREEMENT_COLUMNS)
    assert rows[0][BTab.AGREEMENT_COLUMNS.index("peer cheaper, within our certified gap")] == 1
    rec = doc["controllers"]["mpc2"]["peers"]["osqp"]
    assert rec["peer_cheaper_within_gap"] == 1 and rec["max_cheaper_within_gap_rel"] == 2e-7
