"""The sparse (stage-wise) formulation of the MPC QPs (issue 14 item 5;
:mod:`hpea_analysis.control.sparse`): the lift is the condensed QP exactly, its answers pass
the same guard on the condensed problem, first inputs agree with the condensed form's within
the certified tolerance (:func:`hpea_analysis.verification.backends.certified_error`), the
closed loop gives the condensed form's figures, and the setting is judged on one line.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given

from hpea_analysis.control.mpc import (AUTO_SPARSE_FROM_N_P, MPCSettingsError, build_mpc,
                                       condense, resolve_formulation, soft_state_bounds)
from hpea_analysis.control.offset_free import build_ofmpc
from hpea_analysis.control.qp import FAILURE_STATUSES, GuardedQP, QPDataError
from hpea_analysis.control.sparse import (LiftMismatchError, PIQPSparseSession, check_lift,
                                          sparse_lift, sparse_session_factory)
from hpea_analysis.control.config import config_from_mapping
from hpea_analysis.control.settings import MPC3Settings
from hpea_analysis.params import TABLE1, ParameterError
from hpea_analysis.verification.backends import compare_backends
from hpea_analysis.bench.peers import replayed_thetas
from mpc_draws import sample, states

MPC_NAMES = ("mpc1", "mpc2", "mpc3")
#: (controller, overrides) cases of the lift check: hard and soft state rows, rate rows.
LIFT_CASES = [("mpc1", {}), ("mpc2", {}), ("mpc3", {}), ("mpc2", {"soft_state_bounds": True}),
              ("mpc3", {"soft_state_bounds": True, "rate_bounds": True}), ("mpc1", {"N_p": 40})]

_PAIRS: dict = {}
soft_bounds = soft_state_bounds(TABLE1)


def _build(name, formulation, soft_state_bounds=False, rate_bounds=False, **fields):
    """MPC ``name`` in ``formulation`` with the user settings ``fields`` changed and, as asked,
    soft state bounds at the plant's limits and Table 1's rate bounds (19)."""
    def edit(s):
        if soft_state_bounds:
            s = soft_bounds(s)
        return s.with_rate_bounds() if rate_bounds else s
    return build_mpc(name, TABLE1, formulation=formulation, edit=edit, **fields)


def _pair(name, **kw):
    """``{"condensed": MPC, "sparse": MPC}`` with the same settings otherwise (built once)."""
    key = (name, tuple(sorted(kw.items())))
    if key not in _PAIRS:
        _PAIRS[key] = {f: _build(name, f, **kw) for f in ("condensed", "sparse")}
    return _PAIRS[key]


# ---------------------------------------------------------------------------- the lift

@pytest.mark.parametrize("name, kw", LIFT_CASES)
@pytest.mark.parametrize("soft", [True, False])
def test_lift_condenses_to_the_condensed_qp(name, kw, soft):
    """The sparse matrices give back the condensed Hessian and rows (``check_lift``: z'Hz and Gz
    on probe vectors, relative 1e-9); the same check raises for a lift of other weights."""
    m = _build(name, "condensed", **kw)
    q = condense(m.model, m.settings, soft=soft)
    problem = m.session.problem if soft else m.hard_qp()[1].problem
    lift = sparse_lift(m.model, m.settings, q)
    check_lift(lift, problem)
    assert lift.n_cond == q.n and lift.m == q.m
    assert lift.n_w == q.N * (q.nu + q.nx) + q.n_s
    assert lift.A.shape == (q.N * q.nx, lift.n_w)
    wrong = sparse_lift(m.model, replace(m.settings, R1=tuple(2.0 * np.asarray(m.settings.R1) + 1.0)), q)
    with pytest.raises(LiftMismatchError, match="Hessian differs"):
        check_lift(wrong, problem)


def test_wrong_lift_refused_at_build_time():
    """A lift of another QP never reaches PIQP: the guard's first setup (at construction)
    raises, so a controller cannot be built on it."""
    m2 = build_mpc("mpc2", TABLE1, formulation="condensed")
    m3 = build_mpc("mpc3", TABLE1, formulation="condensed")
    lift3 = sparse_lift(m3.model, m3.settings, m3.qp)
    with pytest.raises(LiftMismatchError):
        GuardedQP(m2.session.problem, m2.settings.solver, sparse_session_factory(lift3))


def test_raw_sparse_session_sharp_edges():
    """``update()``/``solve()`` before ``setup()`` raise (PIQP would crash); the guard refuses
    a wrongly sized or NaN vector before the session sees it."""
    m = build_mpc("mpc3", TABLE1, formulation="sparse")
    lift = sparse_lift(m.model, m.settings, m.qp)
    raw = PIQPSparseSession(lift)
    with pytest.raises(RuntimeError, match="before a successful setup"):
        raw.update(c=np.zeros(m.qp.n))
    with pytest.raises(RuntimeError, match="before a successful setup"):
        raw.solve()
    with pytest.raises(ValueError, match="kkt_solver"):
        PIQPSparseSession(lift, kkt_solver="dense_cholesky")
    g = m.session
    with pytest.raises(QPDataError):
        g.update(c=np.zeros(m.qp.n + 1))
    assert g.solve().status == "rejected_data"
    bad = np.zeros(m.qp.n)
    bad[0] = math.nan
    with pytest.raises(QPDataError):
        g.update(c=bad)
    assert g.solve().status == "rejected_data"


# ---------------------------------------------------------------------------- agreement

@pytest.mark.parametrize("name", MPC_NAMES)
def test_replayed_samples_formulations_agree(name):
    """The paper scenario's closed-loop QPs (first 2 s, 200 samples) in both forms: both
    certified on every sample, first inputs within the certified tolerance."""
    pair = _pair(name)
    q = pair["condensed"].qp
    nx, nr = q.nx, q.N * q.ny
    thetas = replayed_thetas(name, TABLE1, 2.0)
    assert len(thetas) >= 200
    worst = 0.0
    for th in thetas:
        comp, sols = compare_backends(pair, th[:nx], th[nx:nx + nr], th[nx + nr:])
        assert sols["condensed"].ok and sols["sparse"].ok, (sols["sparse"].status, sols["sparse"].qp.message)
        assert comp.agree, (comp.first_input_diff, comp.certified_tol)
        worst = max(worst, comp.ratio)
    assert worst <= 1.0


@pytest.mark.parametrize("name, kw", [("mpc1", ()), ("mpc2", ()), ("mpc3", ()),
                                      ("mpc3", (("soft_state_bounds", True),)),
                                      ("mpc2", (("N_p", 60),))])
@given(s=states)
def test_property_formulations_agree(name, kw, s):
    """On hypothesis states (the envelope, stops included): a sparse answer the guard accepts
    agrees with the condensed one within the certified tolerance, and every refusal has a
    failure status and a message (never applied: a fallback in the loop). MPC2/MPC3 without
    state rows: both forms certified on every state."""
    pair = _pair(name, **dict(kw))
    comp, sols = compare_backends(pair, *sample(pair["condensed"], s))
    for sol in sols.values():
        if not sol.ok:
            assert sol.status in FAILURE_STATUSES and sol.qp.message
    if comp.both_solved:
        assert comp.agree, (comp.first_input_diff, comp.certified_tol)
    if name != "mpc1" and not kw:
        assert comp.both_solved, (comp.piqp_status, comp.daqp_status)


# ---------------------------------------------------------------------------- closed loop

#: Paper scenario, measured 2026-12-22 (condensed -> sparse): MPC1 RMSE 9.372550 -> 9.372687 mm
#: (the ill-conditioned QP, certified to ~1e-2 scaled, feeds back through 1,100 samples), MPC2
#: 7.8558583010 -> 7.8558583010, MPC3 8.6853709 -> 8.6853618, ofmpc 5.3962948 -> 5.3962960.
CLOSED_LOOP_RTOL = {"mpc1": 1e-4, "mpc2": 1e-8, "mpc3": 1e-5, "ofmpc": 1e-5}


@pytest.mark.parametrize("name", ["mpc1", "mpc2", "mpc3", "ofmpc"])
def test_closed_loop_same_figures(name, tmp_path):
    """The paper scenario in both forms: every sample certified-solved, no fallback, RMSE and
    mean forces equal within :data:`CLOSED_LOOP_RTOL` (from the measurement in its comment)."""
    from hpea_analysis.analysis.metrics import summary
    from hpea_analysis.control.registry import build
    from hpea_analysis.sim.loop import run
    from hpea_analysis.sim.scenarios import paper_scenario

    out = {}
    for f in ("condensed", "sparse"):
        ctrl = build(name, TABLE1, formulation=f)
        assert ctrl.formulation == f
        m = summary(run(ctrl, paper_scenario(), TABLE1))
        assert m["fallbacks"] == 0 and m["solver_failures"] == 0
        assert m["status_counts"] == {"solved": m["n_ctrl_samples"]}
        out[f] = m
    for k in ("rmse_mm", "mean_abs_fp_N", "mean_abs_fe_N"):
        assert out["sparse"][k] == pytest.approx(out["condensed"][k], rel=CLOSED_LOOP_RTOL[name]), k


# ---------------------------------------------------------------------------- the setting

def test_auto_keeps_the_paper_horizon_condensed():
    """"auto" (the default) is condensed at Table 1's N_p = 15 for every MPC (the golden runs are
    the record) and sparse from :data:`AUTO_SPARSE_FROM_N_P`; with DAQP always condensed."""
    for name in MPC_NAMES:
        m = build_mpc(name, TABLE1)
        assert m.settings.formulation == "auto" and m.formulation == "condensed"
        n = AUTO_SPARSE_FROM_N_P[name]
        assert resolve_formulation("auto", name, n) == "sparse"
        assert resolve_formulation("auto", name, n - 1) == "condensed"
        assert resolve_formulation("auto", name, n, "daqp") == "condensed"
        assert resolve_formulation("condensed", name, 200) == "condensed"
        assert build_mpc(name, TABLE1, N_p=n).formulation == "sparse"
    assert build_ofmpc(TABLE1).formulation == "condensed"
    assert isinstance(build_mpc("mpc2", TABLE1, N_p=AUTO_SPARSE_FROM_N_P["mpc2"]).session._session,
                      PIQPSparseSession)
    from hpea_analysis.control.settings import MPC1Settings
    from hpea_analysis.sim.limits import QP_SECONDS_SPARSE_AT_N_P_15, check_run

    est, warn = check_run(1.0, TABLE1.dt_plant, MPC1Settings(N_p=120), "mpc1")  # auto: sparse
    assert est.step_time_s == pytest.approx(QP_SECONDS_SPARSE_AT_N_P_15["mpc1"] * 8) and not warn
    est, warn = check_run(1.0, TABLE1.dt_plant, MPC1Settings(N_p=120, formulation="condensed"), "mpc1")
    assert est.step_time_s > 0.5 and warn  # (120/15)^3 x 1.6 ms: not real-time, said


def test_formulation_setting_judged_on_one_line():
    with pytest.raises(ParameterError, match=r"^\[mpc3\] formulation = 'banded': must be one of "
                                             r"\['auto', 'condensed', 'sparse'\]$"):
        config_from_mapping({"mpc3": {"formulation": "banded"}})
    with pytest.raises(MPCSettingsError, match="formulation = 'sparse' needs backend 'piqp'"):
        build_mpc("mpc3", TABLE1, settings=MPC3Settings(backend="daqp", formulation="sparse"))
    cfg = config_from_mapping({"mpc1": {"formulation": "sparse"}})
    assert cfg.settings_for("mpc1").formulation == "sparse"
    assert build_mpc("mpc1", TABLE1, settings=cfg.settings_for("mpc1")).formulation == "sparse"


def test_hard_stage_uses_the_sparse_form():
    """With soft state bounds the hard QP (V9) is solved in the controller's form too; its
    second chance stays the other backend's (dense) session."""
    m = build_mpc("mpc1", TABLE1, formulation="sparse")
    q, first = m.hard_qp()
    assert isinstance(first._session, PIQPSparseSession)
    assert m.hard_second_chance.backend == "daqp"
