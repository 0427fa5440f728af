"""The certified lower bound on the tracking RMSE (hpea_analysis.analysis.limits).

Reference values: the bound must lie below every real closed-loop run (the suite's five
controllers through ``simulate``, figures from the same run in this file), near 0 where the
plant can follow, and stay a lower bound when its duals are perturbed (weak duality).
"""

from __future__ import annotations

import numpy as np
import pytest

from hpea_analysis.analysis import metrics as M
from hpea_analysis.analysis.limits import (DEFAULT_TIGHTENINGS, DROPS, RELAXATIONS, TIGHTENINGS, LowerBound, _limits,
                                           _solve_piqp, build_qp, dual_bound, fp_rate_bound,
                                           lower_bound)
from hpea_analysis.control.registry import build
from hpea_analysis.model import _generated as G
from hpea_analysis.model.plant import Plant, equilibrium_state, param_vector
from hpea_analysis.params import TABLE1
from hpea_analysis.sim.loop import SimOptions, simulate
from hpea_analysis.sim.scenarios import Reference, Scenario, Segment

CONTROLLERS = ("mpc1", "mpc2", "mpc3", "linear", "ofmpc")

#: Two short demanding scenarios: an 80 mm step (every controller is force-limited on it) and
#: a 4 Hz sine of 40 mm (126 N of inertia at 20 mm: both actuators saturate).
STEP = Scenario((Segment("hold", 0.1), Segment("step", 0.6, to=0.08)), name="step80")
SINE4 = Scenario((Segment("hold", 0.05), Segment("sine", 1.0, amplitude=0.04, frequency=4.0)),
                 name="sine4")

#: Relative duality gap of a solved bound: PIQP at eps_abs 1e-9 closes it to ~1e-9 (measured
#: 5e-9 on paper.toml); 1e-5 leaves room for another BLAS.
GAP_SOLVED = 1e-5
#: A relaxed problem's optimum below which the reference counts as followable [mm].
NEAR_ZERO_MM = 0.1


@pytest.fixture(scope="module")
def runs():
    """RMSE [mm] and the run of each controller on each scenario (Table 1 plant)."""
    out = {}
    for sc in (STEP, SINE4):
        for name in CONTROLLERS:
            r = simulate(Plant(TABLE1), build(name, TABLE1, None), sc, SimOptions())
            out[sc.name, name] = r
    return out


def test_api_figures():
    b = lower_bound(STEP, tightenings=())
    assert isinstance(b, LowerBound)
    d = b.to_dict()
    assert d["rmse_mm"] == b.rmse_mm and d["valid"] is True
    # the metric's grid: samples k = 0..N-1, N = n_samples - 1 (the closed loop records N)
    assert b.n_samples == STEP.reference(TABLE1.dt_plant).n_samples - 1
    assert b.x_opt_m.shape == (b.n_samples,)
    assert b.x_opt_m[0] == 0.0  # starts at rest at the scenario's start
    assert set(RELAXATIONS) <= set(b.assumptions)
    assert b.rmse_mm <= b.primal_rmse_mm
    with pytest.raises(ValueError):
        lower_bound(STEP, tightenings=("nonsense",))


def test_slow_small_sine_near_zero():
    """0.5 Hz, 5 mm: peak force m_L A w^2 + C_v A w = 0.5 + 0.7 N, far inside the force box."""
    sc = Scenario((Segment("hold", 0.1), Segment("sine", 2.0, amplitude=0.005, frequency=0.5)),
                  name="slow")
    b = lower_bound(sc, tightenings=("fp_rate",))
    assert b.rmse_mm < NEAR_ZERO_MM
    assert b.rmse_mm >= 0.0


@pytest.mark.parametrize("scenario", [STEP, SINE4], ids=lambda s: s.name)
def test_bound_below_every_controller(runs, scenario):
    b = lower_bound(scenario, tightenings=())
    assert b.gap_rel < GAP_SOLVED
    half = 0.5 * TABLE1.L_S
    for name in CONTROLLERS:
        r = runs[scenario.name, name]
        # the base relaxation's scope: no end-stop contact, F_p inside its box
        assert np.max(np.abs(r.x_p)) < half
        assert TABLE1.F_p_min <= np.min(r.F_p) and np.max(r.F_p) <= TABLE1.F_p_max
        assert M.rmse_mm(r) >= b.rmse_mm, name
    # measured on this commit: step80 bound 7.57 mm, best run (mpc2) 12.2 mm; sine4 2.50 mm,
    # best run (ofmpc) 18.1 mm
    assert b.rmse_mm > 1.0


def test_dual_certificate_perturbed_duals():
    """Weak duality: the dual function at ANY y (and z >= 0) is below the primal optimum."""
    ref = SINE4.reference(TABLE1.dt_plant)
    N = ref.n_samples - 1
    qp = build_qp(ref.x_d[:N], ref.rest_position, TABLE1, TABLE1.dt_plant, ("fp_rate",))
    status, x, y, zl, zu = _solve_piqp(qp)
    assert status == "PIQP_SOLVED"
    primal = qp.const + float(np.sum(0.5 * qp.p * x * x + qp.c * x))
    g0 = dual_bound(qp, y, zl, zu)
    assert g0 <= primal + 1e-9 * abs(primal)
    assert (primal - g0) / primal < GAP_SOLVED
    rng = np.random.default_rng(0)
    for scale in (1e-6, 1e-3, 1e-1, 1.0):
        for _ in range(3):
            yp = y + scale * np.abs(y).max() * rng.standard_normal(y.shape)
            zlp = zl + scale * rng.standard_normal(zl.shape)  # negative ones are clipped
            zup = zu + scale * rng.standard_normal(zu.shape)
            assert dual_bound(qp, yp, zlp, zup) <= g0 + 1e-9 * abs(g0)
    assert dual_bound(qp, np.zeros_like(y), np.zeros_like(zl), np.zeros_like(zu)) <= g0


def test_fp_rate_bound_covers_envelope():
    """R from (3)-(6) against the generated right-hand side at random envelope points."""
    R = fp_rate_bound(TABLE1)
    V_t = _limits(TABLE1, ())["V_t"]
    pv = param_vector(TABLE1)
    rng = np.random.default_rng(1)
    out = np.empty(8)
    worst = 0.0
    for _ in range(5000):
        xp = rng.uniform(-0.5, 0.5) * TABLE1.L_S
        x = np.array([xp, rng.uniform(-V_t, V_t), *rng.uniform(TABLE1.P_atm, TABLE1.P_s, 2),
                      *rng.uniform(0.0, 1.0, 4)])
        if rng.random() < 0.5:  # corners: ends of the stroke, extreme speed and pressures
            x[0] = np.sign(xp) * 0.5 * TABLE1.L_S
            x[1] = np.sign(x[1]) * V_t
            x[2:4] = rng.choice([TABLE1.P_atm, TABLE1.P_s], 2)
            x[4:] = rng.choice([0.0, 1.0, 0.33], 4)
        G.rhs(x, np.zeros(5), 0.0, pv, out)
        worst = max(worst, abs(TABLE1.A_A * out[2] - TABLE1.A_B * out[3]))
    assert worst <= R
    assert worst > 0.5 * R  # and R is not absurdly loose at its own corners


def _replay_reference(params, U):
    """A reference that IS the plant's own open-loop response to ``U``: the replay of ``U``
    (a controller that knows the future) tracks it with RMSE exactly 0."""
    X = Plant(params).run(equilibrium_state(params, 0.0), U)
    n = len(X)
    z = np.zeros(n)
    return Reference(params.dt_plant, X[:, 0].copy(), z, z, np.zeros(n, dtype=np.int64),
                     ("replay",), "replay", 0.0), X


def test_dropped_friction_relaxation_is_invalid():
    """Friction helps braking: a plant with negligible piston areas (|F_p| < 0.05 N) pushed by
    F_e = +30 N for 0.3 s, then braked by F_e = -30 N plus Coulomb friction for 0.15 s. Its own trajectory
    is tracked with RMSE 0 (open-loop replay); the bound with friction fixed to 0 exceeds it."""
    p = TABLE1.replace(A_A=1e-7, A_B=1e-7)
    n1, n2, n3 = 600, 300, 300
    U = np.zeros((n1 + n2 + n3, 5))
    U[:n1, 4] = 30.0
    U[n1:n1 + n2, 4] = -30.0
    ref, X = _replay_reference(p, U)
    assert np.all((X[:, 2:4] >= p.P_atm) & (X[:, 2:4] <= p.P_s))  # scope: pressures in range
    assert np.max(np.abs(X[:, 0])) < 0.5 * p.L_S
    replay_rmse = 0.0
    ok = lower_bound(ref, p, tightenings=())
    bad = lower_bound(ref, p, tightenings=(), drop=("friction_helps",))
    assert bad.valid is False and DROPS["friction_helps"] in bad.assumptions
    # the valid bound is at the RK4 / stick-event noise of the plant, below 1 um
    assert ok.rmse_mm <= replay_rmse + 1e-3
    # the invalid one claims more than the replay's 0 mm: measured 0.130 mm on this commit,
    # where the valid bound is 0.0 (it cannot brake at 30 N + 13 N of Coulomb friction)
    assert bad.rmse_mm > replay_rmse + 0.05


def test_tightenings_monotone_and_below_runs(runs):
    base = lower_bound(STEP, tightenings=())
    fp = lower_bound(STEP, tightenings=("fp_rate",))
    sn = lower_bound(STEP, tightenings=("stroke_no_contact",))
    both = lower_bound(STEP, tightenings=("fp_rate", "stroke_no_contact"))
    walls = lower_bound(STEP, tightenings=("fp_rate", "stroke"))  # wall impulses: valid with contact
    assert lower_bound(STEP).tightenings == DEFAULT_TIGHTENINGS == ("fp_rate", "stroke_no_contact")
    tol = 1e-6  # [mm] solve noise of equal optima
    assert fp.rmse_mm >= base.rmse_mm - tol
    assert sn.rmse_mm >= base.rmse_mm - tol
    assert both.rmse_mm >= max(fp.rmse_mm, sn.rmse_mm) - tol
    best = min(M.rmse_mm(runs[STEP.name, n]) for n in CONTROLLERS)
    for b in (base, fp, sn, both, walls):
        assert b.rmse_mm <= best
        assert b.gap_rel < GAP_SOLVED
    assert set(walls.tightenings) == {"fp_rate", "stroke"}
    assert all(t in TIGHTENINGS for t in walls.tightenings)
