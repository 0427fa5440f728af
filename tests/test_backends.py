"""Both QP backends (PIQP, DAQP) behind one guard: known answers, the project's MPC QPs,
differential properties (V25), the sharp edges of the raw sessions, the per-controller setting.

The certified tolerance (used by every agreement check here; computed by
:func:`hpea_analysis.verification.backends.certified_error`). For a strongly convex QP
(``lambda_min(P) > 0``) and a feasible ``x`` with multipliers ``z >= 0`` whose stationarity
residual is ``r`` and whose duality gap is ``g``, weak duality gives
``f(x) - f(x*) <= g + |r|_2^2 / (2 lambda_min)``, and strong convexity on the feasible set gives
``lambda_min / 2 |x - x*|^2 <= f(x) - f(x*)``. With our certificate's ``gap_abs`` and
``dual_abs`` (an infinity norm, so ``|r|_2^2 <= n dual_abs^2``):

    e(answer) = sqrt(2 (gap_abs + n dual_abs^2 / (2 lambda_min)) / lambda_min)

bounds the answer's distance to the optimum, and two certified answers' first inputs agree
within ``e(a) + e(b)`` (the guard's bound tolerance, 1e-6 of a range, is left out of the
feasibility assumption; measured: the bound held on every replayed paper-scenario sample,
largest ratio 0.18 for MPC1, 3e-6 for MPC3). It follows from the guard's KKT tolerance and the
Hessian's conditioning: MPC2/MPC3 (lambda_min 900, condition 24) certify to ~1e-5 (scaled
inputs) and agree to 1e-10; MPC1 (lambda_min 1.8, condition 5.3e9) certifies only to ~2e-2.

MPC1 and DAQP: as first measured (when this module was written, before later changes to
MPC1's QP such as its slack penalty), DAQP 0.11 with our settings refused 319 of the paper
scenario's 1,100 replayed samples ("optimal, inexact" 249, cycling 70). Remeasured on
2026-12-15 on main (the full 11 s, this module's `_replayed_thetas("mpc1", 11.0)` and
`_compare`): 0 refused, 6 first inputs differing from PIQP's by more than 1e-4 (scaled), all
within the certified tolerance above. The MPC1 tests still allow a refusal (counted, never
applied): DAQP may refuse states away from the paper scenario, and an accepted answer must agree.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from hypothesis import given

from hpea_analysis.control.mpc import build_mpc
from hpea_analysis.control.qp import (
    BACKENDS, FAILURE_STATUSES, DAQPSession, DAQPSettings, GuardedQP, PIQPSession, QPDataError,
    QPProblem, kkt_residuals, session_factory_for,
)
from hpea_analysis.params import TABLE1
from hpea_analysis.verification.backends import backend_pair, compare_backends
from hpea_analysis.bench.peers import replayed_thetas
from mpc_draws import sample, states

MPC_NAMES = ("mpc1", "mpc2", "mpc3")


# ---------------------------------------------------------------------------- hand-made QPs

def _box_rows_problem(**kw):
    """min (z1 - 1)^2 + (z2 - 2.5)^2 s.t. z1 <= 0.5, z1 + z2 >= 3.5, z1 - z2 <= 0.

    By hand (KKT): z1 is held at its bound 0.5; then z2 >= 3 is the binding row, so
    z* = (0.5, 3.0). Stationarity P z + c + G^T (z_u - z_l) + (z_bu - z_bl) = 0 with
    P = 2 I, c = (-2, -5): row 1 (lower side) z_l1 = 2 (3 - 2.5) = 1, box z_bu1 = 1 - 2 (0.5 - 1)
    = 2, every other multiplier 0.
    """
    d = dict(P=2.0 * np.eye(2), c=np.array([-2.0, -5.0]), G=np.array([[1.0, 1.0], [1.0, -1.0]]),
             h_l=np.array([3.5, -np.inf]), h_u=np.array([np.inf, 0.0]),
             x_l=np.array([-10.0, -10.0]), x_u=np.array([0.5, 10.0]))
    d.update(kw)
    return QPProblem(**d)


@pytest.mark.parametrize("backend", BACKENDS)
def test_hand_qp_box_and_rows(backend):
    sol = GuardedQP(_box_rows_problem(), backend=backend).solve()
    assert sol.ok, sol.message
    np.testing.assert_allclose(sol.x, [0.5, 3.0], atol=1e-7)
    np.testing.assert_allclose(sol.z_l, [1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(sol.z_u, [0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(sol.z_bu, [2.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(sol.z_bl, [0.0, 0.0], atol=1e-6)
    assert sol.kkt_max_rel <= 1e-6 and sol.iterations >= 1


@pytest.mark.parametrize("backend", BACKENDS)
def test_hand_qp_equality(backend):
    """min (z1 - 1)^2 + (z2 - 2.5)^2 s.t. z1 + z2 = 1. By hand: z* = (1, 2.5) - t (1, 1) with
    3.5 - 2 t = 1, so z* = (-0.25, 1.25); stationarity 2 (z* - (1, 2.5)) + y (1, 1) = 0 gives
    y = 2.5 (DAQP's equality rows are sense 5)."""
    prob = QPProblem(P=2.0 * np.eye(2), c=np.array([-2.0, -5.0]), A=np.array([[1.0, 1.0]]),
                     b=np.array([1.0]))
    sol = GuardedQP(prob, backend=backend).solve()
    assert sol.ok, sol.message
    np.testing.assert_allclose(sol.x, [-0.25, 1.25], atol=1e-7)
    np.testing.assert_allclose(sol.y, [2.5], atol=1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_hand_qp_unconstrained_and_updates(backend):
    """Without constraints z* = -P^-1 c = (1, 2.5) (by hand). With c = (-1, -1) and the
    constraints of :func:`_box_rows_problem` the unconstrained optimum (0.5, 0.5) violates
    z1 + z2 >= 3.5; on that row the optimum (1.75, 1.75) violates z1 <= 0.5, so both bind:
    z* = (0.5, 3.0) (by hand; scipy SLSQP as a second opinion). The same answer after an
    ``update()`` of c on a session that solved the first problem."""
    from scipy.optimize import minimize

    prob = _box_rows_problem(h_l=np.array([-np.inf, -np.inf]), h_u=np.array([np.inf, np.inf]),
                             x_u=np.array([10.0, 10.0]))
    g = GuardedQP(prob, backend=backend)
    sol = g.solve()
    assert sol.ok
    np.testing.assert_allclose(sol.x, [1.0, 2.5], atol=1e-7)
    g2 = GuardedQP(_box_rows_problem(c=np.array([-1.0, -1.0])), backend=backend)
    sol2 = g2.solve()
    ref = minimize(lambda z: (z[0] - 0.5) ** 2 + (z[1] - 0.5) ** 2, [0.0, 4.0], method="SLSQP",
                   bounds=[(-10, 0.5), (-10, 10)],
                   constraints=[{"type": "ineq", "fun": lambda z: z[0] + z[1] - 3.5},
                                {"type": "ineq", "fun": lambda z: z[1] - z[0]}], tol=1e-12)
    assert sol2.ok and ref.success
    np.testing.assert_allclose(sol2.x, ref.x, atol=1e-6)
    np.testing.assert_allclose(sol2.x, [0.5, 3.0], atol=1e-7)
    g3 = GuardedQP(_box_rows_problem(), backend=backend)
    assert g3.solve().ok
    sol3 = g3.solve_with(c=np.array([-1.0, -1.0]))
    assert sol3.ok and g3.counts["setups"] == 1  # an update, not a new setup
    np.testing.assert_allclose(sol3.x, [0.5, 3.0], atol=1e-7)


@pytest.mark.parametrize("backend", BACKENDS)
def test_hand_qp_infeasible_refused(backend):
    """z1 <= 0.5 and z1 - z2 <= 0 with z1 + z2 >= 3.5 and z2 <= 0: empty set."""
    g = GuardedQP(_box_rows_problem(x_u=np.array([0.5, 0.0])), backend=backend)
    sol = g.solve()
    assert not sol.ok and sol.status in FAILURE_STATUSES
    assert g.counts["solved"] == 0 and g.counts["solves"] == 1


def test_daqp_sign_convention_matches_certificate():
    """DAQP's lam: P z + c + [I; G]^T lam = 0, lam > 0 at upper, < 0 at lower bounds; mapped
    into (z_l, z_u, z_bl, z_bu) >= 0 our certificate accepts (KKT residual at round-off)."""
    prob = _box_rows_problem()
    s = DAQPSession()
    s.setup(prob)
    raw = s.solve()
    assert raw.status == "DAQP_OPTIMAL" and raw.trusted
    k = kkt_residuals(prob, raw.x, raw.y, raw.z_l, raw.z_u, raw.z_bl, raw.z_bu)
    assert k.max_rel <= 1e-12 and k.dual_sign == 0.0


def test_daqp_iteration_limit_counted_not_retried():
    rng = np.random.default_rng(0)
    M = rng.standard_normal((6, 6))
    prob = QPProblem(P=M @ M.T + np.eye(6), c=rng.standard_normal(6),
                     G=rng.standard_normal((4, 6)), h_l=np.full(4, -0.2), h_u=np.full(4, 0.2),
                     x_l=np.full(6, -0.3), x_u=np.full(6, 0.3))
    assert GuardedQP(prob, backend="daqp").solve().ok
    g = GuardedQP(prob, DAQPSettings(iter_limit=1), backend="daqp")
    sol = g.solve()
    assert sol.status == "max_iter_reached" and not sol.ok
    assert g.counts["retries_not_applicable"] == 1 and g.counts["retries"] == 0


def test_unknown_backend():
    with pytest.raises(ValueError, match="unknown QP backend 'osqp'"):
        session_factory_for("osqp")
    with pytest.raises(ValueError, match="unknown QP backend"):
        GuardedQP(_box_rows_problem(), backend="osqp")
    with pytest.raises(ValueError, match="unknown DAQP setting"):
        DAQPSession(DAQPSettings(extra=(("no_such_setting", 1),)))


# ---------------------------------------------------------------------------- sharp edges

@pytest.mark.parametrize("session_cls", [PIQPSession, DAQPSession])
def test_raw_session_update_before_setup_refused(session_cls):
    s = session_cls()
    with pytest.raises(RuntimeError, match="before a successful setup"):
        s.update(c=np.zeros(2))
    with pytest.raises(RuntimeError, match="before a successful setup"):
        s.solve()


def test_daqp_session_refuses_wrong_size_and_nan():
    """DAQP re-reads a long bound vector as simple bounds and drops a NaN bound silently; the
    session refuses both itself (and the guard never sends them, below)."""
    s = DAQPSession()
    s.setup(_box_rows_problem())
    with pytest.raises(ValueError, match=r"h_u has shape \(3,\), expected \(2,\)"):
        s.update(h_u=np.zeros(3))
    with pytest.raises(ValueError, match="x_u has a NaN"):
        s.update(x_u=np.array([np.nan, 1.0]))
    with pytest.raises(ValueError, match="not an updatable"):
        s.update(P=np.eye(2))
    assert s.solve().status == "DAQP_OPTIMAL"  # the refused updates changed nothing


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("vectors, match", [
    (dict(h_u=np.zeros(3)), r"expected shape \(2,\)"),
    (dict(x_u=np.array([np.nan, 1.0])), "NaN"),
    (dict(c=np.array([np.inf, 0.0])), "must be finite"),
])
def test_guard_refuses_bad_data_for_both(backend, vectors, match):
    g = GuardedQP(_box_rows_problem(), backend=backend)
    assert g.solve().ok
    sol = g.solve_with(**vectors)
    assert sol.status == "rejected_data" and not sol.ok and sol.x is None
    assert re.search(match, sol.message), sol.message
    assert g.counts["rejected_updates"] == 1 and g.counts["setups"] == 1  # session untouched
    with pytest.raises(QPDataError):
        g.update(**vectors)
    assert g.solve().status == "rejected_data"  # a stale problem is never solved


# ---------------------------------------------------------------------------- MPC QPs

_MPCS: dict = {}


def _pair(name):
    """(PIQP MPC, DAQP MPC) built once per name, Table 1 settings except ``backend``."""
    if name not in _MPCS:
        pair = backend_pair(name, TABLE1)
        _MPCS[name] = (pair["piqp"], pair["daqp"])
    return _MPCS[name]


def _compare(name, x, r, u_prev):
    mp, md = _pair(name)
    comp, sols = compare_backends({"piqp": mp, "daqp": md}, x, r, u_prev)
    if comp.both_solved:
        assert comp.agree, (name, comp.first_input_diff, comp.certified_tol)
    a, b = sols["piqp"], sols["daqp"]
    for s in (a, b):
        if not s.ok:
            assert s.status in FAILURE_STATUSES and s.qp.message
    return a, b


def _replayed_thetas(name, duration):
    return replayed_thetas(name, TABLE1, duration)


@pytest.mark.parametrize("name", MPC_NAMES)
def test_replayed_samples_backends_agree(name):
    """The paper scenario's closed-loop QPs (first 3 s, 300 samples), replayed through both backends:
    MPC2/MPC3 both certified on every sample with first inputs equal within the certified
    tolerance (measured 3e-12 / 2e-10 on the whole run); MPC1 PIQP certified on every sample,
    DAQP's refusals counted (never applied) and its accepted answers within tolerance."""
    mp, md = _pair(name)
    q = mp.qp
    nx, nr = q.nx, q.N * q.ny
    thetas = _replayed_thetas(name, 3.0)
    refused = 0
    for th in thetas:
        a, b = _compare(name, th[:nx], th[nx:nx + nr], th[nx + nr:])
        assert a.ok, a.qp.message
        if name != "mpc1":
            assert b.ok, b.qp.message
        refused += not b.ok
    assert md.session.counts["solves"] >= len(thetas)
    assert md.session.counts["solves"] - md.session.counts["solved"] >= refused
    if name != "mpc1":
        assert refused == 0


def _sample(name, s):
    return sample(_pair(name)[0], s)


@pytest.mark.parametrize("name", ["mpc2", "mpc3"])
@given(s=states)
def test_property_backends_same_verdict_and_agree(name, s):
    """V25 on hypothesis states (MPC2/MPC3): both certified-solved or both refuse, and the
    first inputs agree within the certified tolerance."""
    a, b = _compare(name, *_sample(name, s))
    assert a.ok == b.ok, (a.status, b.status)


@given(s=states)
def test_property_backends_mpc1_accepted_answers_agree(s):
    """V25 for MPC1 (condition 5.3e9): DAQP may refuse some of these states (0 of the paper
    scenario's 1,100 on 2026-12-15: module docstring), never silently: every refusal has a
    failure status and a message;
    every DAQP answer the certificate accepts agrees with PIQP's within the certified tolerance."""
    _compare("mpc1", *_sample("mpc1", s))


# ---------------------------------------------------------------------------- the setting

SHORT_SCENARIO = """name = "backend"
[[segment]]
type = "hold"
duration_s = 0.05
[[segment]]
type = "step"
to_m = 0.01
duration_s = 0.15
"""


@pytest.mark.parametrize("name", MPC_NAMES)
def test_backend_setting_from_toml_reaches_the_guard(name):
    """``[mpcN] backend = "daqp"`` reaches both guarded QPs with DAQP's settings; the default
    (no key) is PIQP with the controller's PIQP settings, as before (golden runs)."""
    from hpea_analysis.control.qp import SolverSettings
    from hpea_analysis.control.registry import build
    from hpea_analysis.control.config import config_from_mapping

    cfg = config_from_mapping({name: {"backend": "daqp"}})
    assert cfg.settings_for(name).backend == "daqp"
    for other in set(MPC_NAMES) - {name}:
        assert cfg.settings_for(other).backend == "piqp"
    m = build(name, cfg.params, cfg.settings_for(name))
    assert m.settings.backend == "daqp" and isinstance(m.settings.solver, DAQPSettings)
    assert m.session.backend == "daqp" and isinstance(m.session._session, DAQPSession)
    assert m.hard_qp()[1].backend == "daqp"
    d = build(name, TABLE1, None)
    assert d.session.backend == "piqp" and isinstance(d.settings.solver, SolverSettings)
    assert isinstance(d.session._session, PIQPSession)


def test_backend_setting_refused_on_one_line():
    from hpea_analysis.control.mpc import MPCSettingsError
    from hpea_analysis.control.config import config_from_mapping
    from hpea_analysis.control.settings import MPC3Settings
    from hpea_analysis.params import ParameterError

    with pytest.raises(ParameterError, match=r"^\[mpc2\] backend = 'osqp': must be one of \['piqp', 'daqp'\]$"):
        config_from_mapping({"mpc2": {"backend": "osqp"}})
    with pytest.raises(MPCSettingsError, match=r"DAQPSettings \(backend 'daqp'\) has no setting\(s\) \['eps_abs'\]"):
        build_mpc("mpc3", TABLE1, settings=MPC3Settings(backend="daqp"),
                  edit=lambda s: s.with_solver(eps_abs=1e-9))


def test_cli_solver_flag(tmp_path, capsys):
    """``hpea simulate --solver daqp`` runs MPC3 on DAQP (same RMSE as PIQP to round-off, the
    differential tests above); an unknown backend or --solver on the linear controller is one
    line on stderr, exit 2, nothing written."""
    from hpea_analysis.cli import main

    scen = tmp_path / "s.toml"
    scen.write_text(SHORT_SCENARIO, encoding="utf-8")
    res = {}
    for b in BACKENDS:
        out = tmp_path / f"{b}.json"
        assert main(["simulate", "--controller", "mpc3", "--solver", b, "--scenario", str(scen),
                     "--out", str(out)]) == 0
        res[b] = json.loads(out.read_text())
        assert res[b]["solver_failures"] == 0 and res[b]["fallbacks"] == 0
    # 20 samples, answers certified within ~1e-5 of a scale each (module docstring): the RMSE
    # of the two runs agrees far below a micrometre
    assert abs(res["piqp"]["rmse_mm"] - res["daqp"]["rmse_mm"]) <= 1e-6
    capsys.readouterr()
    for args, needle in ((["--controller", "mpc3", "--solver", "osqp"], "--solver 'osqp': must be one of"),
                         (["--controller", "linear", "--solver", "daqp"], "'linear' solves no QP")):
        out = tmp_path / "bad.json"
        assert main(["simulate", *args, "--scenario", str(scen), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert needle in err and err.count("\n") == 1 and not out.exists()


def test_table2_backend_comparison_agrees(tmp_path):
    """The report's Table 2 on DAQP beside PIQP (analysis.closed_loop.backend_comparison) on a
    short scenario: no failures on either backend, and every figure equal to 1e-6 mm / N: each
    of the 20 samples' first inputs agrees within the certified tolerance (<= 1e-5 of a scale,
    module docstring; measured 1e-8), far below what moves an RMSE in mm by 1e-6."""
    from hpea_analysis.analysis.closed_loop import backend_comparison
    from hpea_analysis.analysis.metrics import summary
    from hpea_analysis.sim.loop import run
    from hpea_analysis.sim.scenarios import load_scenario

    scen = tmp_path / "s.toml"
    scen.write_text(SHORT_SCENARIO, encoding="utf-8")
    sc = load_scenario(scen)
    base = {"mpc3": summary(run("mpc3", sc, TABLE1))}
    bk = backend_comparison(TABLE1, sc, base, names=("mpc3",))
    assert bk["backend"] == "daqp" and bk["mpc3"]["summary"]["controller"] == "mpc3"
    assert bk["mpc3"]["abs_diff"]["solver_failures"] == bk["mpc3"]["abs_diff"]["fallbacks"] == 0
    assert bk["mpc3"]["summary"]["solver_failures"] == 0
    assert bk["largest_abs_diff"] <= 1e-6
