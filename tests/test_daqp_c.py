"""DAQP's C solver through our structs (hpea_analysis.control.daqp_c).

The expected answers come from ``daqp.solve``, DAQP's own Python interface to the same C
function: the compiled call must agree with it bit for bit (primal, multipliers, exit flag,
iterations) on random QPs and on the QPs MPC1-3 meet in closed loop, and leave its inputs as
they were. A layout that does not fit the library is refused, not used.
"""

from __future__ import annotations

import daqp
import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from hpea_analysis.control import daqp_c
from hpea_analysis.control.daqp_c import (RESULT_DTYPE, SETTINGS_DTYPE, CompiledQP, DAQPLayoutError,
                                          check_layout, settings_struct)
from hpea_analysis.control.mpc import build_mpc
from hpea_analysis.control.qp import DAQPSession, DAQPSettings, QPProblem
from hpea_analysis.control.settings import MPC1Settings, MPC2Settings, MPC3Settings
from hpea_analysis.params import TABLE1


def _reference(q: CompiledQP, items):
    """``daqp.solve`` on copies of ``q``'s data with the same settings."""
    x, _, flag, info = daqp.solve(q.H.copy(), q.f.copy(), q.A.copy(), q.bupper.copy(), q.blower.copy(),
                                  q.sense.copy(), **dict(items))
    return x, info["lam"], flag, info["iterations"]


def test_layout_fits_the_installed_daqp():
    from importlib.metadata import version

    assert check_layout() == version("daqp")  # it fits (0.11.0's headers were read for the layouts)
    # offsets of DAQP 0.11's structs (gcc, offsetof, on its types.h/api.h)
    assert (SETTINGS_DTYPE.itemsize, SETTINGS_DTYPE.fields["eq_reduction"][1]) == (136, 128)
    assert (RESULT_DTYPE.itemsize, RESULT_DTYPE.fields["solve_time"][1]) == (64, 48)
    assert daqp_c.PROBLEM_DTYPE.itemsize == 80 and daqp_c.PROBLEM_DTYPE.fields["nh"][1] == 72


def test_a_layout_that_does_not_fit_is_refused(monkeypatch):
    """Settings read through a layout with two fields swapped: the check names them and the
    struct is never used."""
    names = list(SETTINGS_DTYPE.names)
    names[0], names[1] = names[1], names[0]
    swapped = np.dtype({"names": names, "formats": [SETTINGS_DTYPE.fields[n][0] for n in SETTINGS_DTYPE.names],
                        "offsets": [SETTINGS_DTYPE.fields[n][1] for n in SETTINGS_DTYPE.names],
                        "itemsize": SETTINGS_DTYPE.itemsize})
    monkeypatch.setattr(daqp_c, "SETTINGS_DTYPE", swapped)
    check_layout.cache_clear()
    try:
        with pytest.raises(DAQPLayoutError, match=r"fields \['primal_tol', 'dual_tol'\] differ"):
            check_layout()
    finally:
        monkeypatch.undo()
        check_layout.cache_clear()
    check_layout()  # the real layout passes again


def test_settings_by_name_over_daqps_defaults():
    s = settings_struct((("primal_tol", 1e-9), ("iter_limit", 7)))[0]
    assert s["primal_tol"] == 1e-9 and s["iter_limit"] == 7 and s["dual_tol"] == 1e-12
    with pytest.raises(ValueError, match="unknown DAQP setting 'tolerance'"):
        settings_struct((("tolerance", 1.0),))


qp_sizes = st.tuples(st.integers(1, 8), st.integers(0, 10), st.integers(0, 2**31 - 1))


@given(sizes=qp_sizes, tight=st.booleans())
@settings(max_examples=60)
def test_property_random_qps_agree_with_daqp_solve(sizes, tight):
    """Random convex QPs with box and row bounds (feasible or not): the compiled call answers as
    ``daqp.solve`` does, bit for bit, and its inputs are unchanged."""
    n, mA, seed = sizes
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n))
    H = M @ M.T + 1e-2 * np.eye(n)
    A = rng.standard_normal((mA, n))
    half = 0.05 if tight else 1.0
    bu = np.concatenate([np.full(n, half), rng.uniform(-0.5, 1.0, mA)])
    bl = np.concatenate([np.full(n, -half), np.where(rng.random(mA) < 0.5, -1e30, bu[n:] - 2.0)])
    items = DAQPSettings().items()
    q = CompiledQP(H, rng.standard_normal(n), A, bu, bl, np.zeros(n + mA, np.intc), settings_struct(items))
    before = [a.copy() for a in (q.H, q.f, q.A, q.bupper, q.blower, q.sense)]
    flag, iterations, _, _ = q.solve()
    x, lam, flag_ref, it_ref = _reference(q, items)
    assert (flag, iterations) == (flag_ref, it_ref)
    if flag == 1:
        assert np.array_equal(q.x, x) and np.array_equal(q.lam, lam)
    for a, b in zip((q.H, q.f, q.A, q.bupper, q.blower, q.sense), before):
        assert np.array_equal(a, b)


class _DaqpSolveSession(DAQPSession):
    """The former session: ``daqp.solve`` on the stored data (the reference of the next test)."""

    def solve(self):
        raw = super().solve()
        q = self._qp
        x, lam, flag, _ = _reference(q, self.settings.items())
        assert flag == 1 or raw.status != "DAQP_OPTIMAL"
        if flag == 1:
            n, p = self._n, self._p
            box, rows = lam[:n], lam[n + p:]
            assert np.array_equal(raw.x, x)
            assert np.array_equal(raw.z_u, np.maximum(rows, 0.0)) and np.array_equal(raw.z_bl, np.maximum(-box, 0.0))
        self.compared += 1
        return raw


@pytest.mark.parametrize("name, cls", [("mpc1", MPC1Settings), ("mpc2", MPC2Settings), ("mpc3", MPC3Settings)])
def test_closed_loop_qps_agree_with_daqp_solve(name, cls):
    """Every QP of 0.3 s of MPC1-3's closed loop on the paper scenario (DAQP backend) is
    answered as ``daqp.solve`` answers it (the session compares each one itself)."""
    from hpea_analysis.sim.loop import SimOptions, run
    from hpea_analysis.sim.scenarios import paper_scenario

    made = []

    def factory(s):
        made.append(_DaqpSolveSession(s if isinstance(s, DAQPSettings) else DAQPSettings()))
        made[-1].compared = 0
        return made[-1]

    m = build_mpc(name, TABLE1, settings=cls(backend="daqp"), session_factory=factory)
    r = run(m, paper_scenario(), TABLE1, SimOptions(duration=0.3))
    assert np.all(np.isfinite(r.x_p))
    assert sum(s.compared for s in made) >= 30  # 0.3 s at T_s = 10 ms, hard stages besides


def test_session_on_a_problem_with_equalities_and_no_rows():
    """Equality rows go as sense 5 with both bounds b; a box-only problem has no A."""
    P = np.diag([2.0, 1.0, 4.0])
    prob = QPProblem(P=P, c=np.array([-1.0, 1.0, 0.5]), A=np.array([[1.0, 1.0, 1.0]]), b=np.array([0.2]),
                     x_l=np.full(3, -1.0), x_u=np.full(3, 1.0))
    s = DAQPSession()
    s.setup(prob)
    raw = s.solve()
    assert raw.status == "DAQP_OPTIMAL" and abs(raw.x.sum() - 0.2) < 1e-12
    box = QPProblem(P=P, c=np.array([-10.0, 1.0, 0.5]), x_l=np.full(3, -1.0), x_u=np.full(3, 1.0))
    s.setup(box)
    raw = s.solve()
    assert raw.status == "DAQP_OPTIMAL" and abs(raw.x[0] - 1.0) < 1e-12 and raw.z_bu[0] > 0


class _PythonPathSession(DAQPSession):
    """DAQP's session under another type: the guard then takes its Python path (session
    solve, then :meth:`GuardedQP._check`), the reference of the compiled path."""


_TIMING = ("calc_ns", "pi_calc_ns", "solve_time_us")


@pytest.mark.parametrize("name", ["mpc1", "mpc2", "mpc3", "ofmpc"])
def test_compiled_guarded_solve_gives_the_python_paths_closed_loop(name):
    """The guard's compiled DAQP solve-and-certify (:meth:`GuardedQP._solve_daqp`) against its
    Python path, on 1 s of the paper scenario: every recorded field (timings aside), every
    counter and the guard's counts equal; MPC1's refusals (DAQP refuses some of its QPs) included."""
    import dataclasses

    from hpea_analysis.control import registry
    from hpea_analysis.sim.loop import SimOptions, run
    from hpea_analysis.sim.scenarios import paper_scenario

    out = {}
    for label, factory in (("compiled", None), ("python", lambda s: _PythonPathSession(
            s if isinstance(s, DAQPSettings) else DAQPSettings()))):
        cls = registry.entry(name).settings_class
        m = registry.build(name, TABLE1, cls(backend="daqp"), session_factory=factory)
        assert m.session._compiled_daqp == (factory is None)
        r = run(m, paper_scenario(), TABLE1, SimOptions(duration=1.0))
        out[label] = (r, dict(m.session.counts), dict(m.counters))
    (a, ca, ma), (b, cb, mb) = out["compiled"], out["python"]
    for f in dataclasses.fields(a):
        if f.name in _TIMING or f.name == "counters":
            continue
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, np.ndarray):
            assert np.array_equal(va, vb, equal_nan=True), f.name
        else:
            assert va == vb or (va != va and vb != vb), f.name  # NaN: MPC1 has no Ts_pi
    timing_counters = {"budget_overruns", "pi_budget_overruns"}
    assert {k: v for k, v in a.counters.items() if k not in timing_counters} == \
        {k: v for k, v in b.counters.items() if k not in timing_counters}
    assert ca == cb and {k: v for k, v in ma.items() if k != "overruns"} == \
        {k: v for k, v in mb.items() if k != "overruns"}


@given(sizes=qp_sizes, tight=st.booleans(), iter_limit=st.sampled_from([1, 3, 10_000]),
       bound_tol=st.sampled_from([1e-15, 1e-6]), kkt_tol=st.sampled_from([1e-16, 1e-6]))
@settings(max_examples=80)
def test_property_compiled_guard_decides_like_the_python_guard(sizes, tight, iter_limit, bound_tol, kkt_tol):
    """Random QPs, feasible or not, with iteration limits and tolerances tight enough to refuse
    answers: the compiled solve-and-certify gives the Python path's QPSolution field by field
    (status, message, answer, multipliers, certificate) and the same counts, solve after solve."""
    from hpea_analysis.control.qp import GuardedQP, VerifyTolerances

    n, mA, seed = sizes
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n))
    half = 0.05 if tight else 1.0
    prob = QPProblem(P=M @ M.T + 1e-2 * np.eye(n), c=rng.standard_normal(n),
                     G=rng.standard_normal((mA, n)) if mA else None,
                     h_l=np.full(mA, -np.inf) if mA else None, h_u=rng.uniform(-0.5, 1.0, mA) if mA else None,
                     x_l=np.full(n, -half), x_u=np.full(n, half))
    s, tol = DAQPSettings(iter_limit=iter_limit), VerifyTolerances(bound=bound_tol, kkt=kkt_tol)
    fast = GuardedQP(prob, s, tol=tol, backend="daqp")
    slow = GuardedQP(prob, s, session_factory=lambda st_: _PythonPathSession(st_), tol=tol, backend="daqp")
    assert fast._compiled_daqp and not slow._compiled_daqp
    for k in range(3):
        c = rng.standard_normal(n)
        a, b = fast.solve_with(c=c), slow.solve_with(c=c)
        for f in ("status", "qp_status", "ok", "iterations", "message", "retried", "max_bound_violation"):
            va, vb = getattr(a, f), getattr(b, f)
            assert va == vb or (va != va and vb != vb), (f, va, vb)
        for f in ("x", "y", "z_l", "z_u", "z_bl", "z_bu", "cert"):
            va, vb = getattr(a, f), getattr(b, f)
            assert (va is None and vb is None) or np.array_equal(va, vb, equal_nan=True), f
        assert fast.counts == slow.counts
        event(a.status)
