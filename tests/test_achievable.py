"""The achievable reference (hpea_analysis.analysis.achievable): replay, bounds, one source of
equations."""

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from hpea_analysis.analysis.achievable import Achievable, achievable, casadi_rhs, seed_inputs
from hpea_analysis.analysis.metrics import rmse_mm
from hpea_analysis.model.plant import Plant
from hpea_analysis.params import TABLE1
from hpea_analysis.sim.scenarios import Scenario, Segment

#: The replay is the same plant kernel on the same inputs: only summation order can differ.
RTOL_REPLAY = 1e-9
#: CasADi and numba evaluate the same sympy expressions; they differ by round-off only.
RTOL_RHS = 1e-9
#: A slow small sine the plant follows easily: replayed 0.30 mm (optimiser model 0.09 mm)
#: measured 2026-12-23 (docs/design.md, "Achievable reference").
SLOW_SINE_LIMIT_MM = 2.0

SLOW_SINE = Scenario((Segment("hold", 0.1), Segment("sine", 0.9, amplitude=0.01, frequency=1.0)),
                     name="slow small sine")


@pytest.fixture(scope="module")
def slow() -> Achievable:
    return achievable(SLOW_SINE, TABLE1, window_s=0.5, commit_s=0.5, max_iter=60)


def _independent_replay(a: Achievable):
    """Positions before each plant step, stepping :class:`Plant` one step at a time."""
    plant = Plant(TABLE1)
    n_sub = int(round(a.input_dt / TABLE1.dt_plant))
    x = a.x0.copy()
    pos = np.empty(len(a.x_d))
    for k in range(len(a.x_d)):
        pos[k] = x[0]
        x = plant.advance(x, a.u[k // n_sub], n_steps=1)
    return pos


def test_replay_gives_the_stated_rmse(slow):
    assert_allclose(slow.replay(), slow.rmse_mm, rtol=RTOL_REPLAY)
    pos = _independent_replay(slow)
    assert_allclose(pos, slow.x_p, rtol=RTOL_REPLAY, atol=0)

    class _R:  # the closed-loop metric on the same samples
        x_d, x_p = slow.x_d, pos
    assert_allclose(rmse_mm(_R), slow.rmse_mm, rtol=RTOL_REPLAY)
    # the metric's samples: t = k dt_plant, k = 0..N-1 (the closed loop's records)
    assert len(slow.x_d) == int(round(SLOW_SINE.duration / TABLE1.dt_plant))


def test_slow_small_sine_is_tracked(slow):
    assert slow.rmse_mm < SLOW_SINE_LIMIT_MM
    assert slow.optimised_rmse_mm < SLOW_SINE_LIMIT_MM


def test_inputs_within_bounds(slow):
    assert slow.input_dt in (slow.control_dt, TABLE1.dt_plant)
    assert slow.u.shape[1] == 5
    assert len(slow.u) * slow.input_dt >= len(slow.x_d) * TABLE1.dt_plant - 1e-12
    assert np.all(np.isfinite(slow.u))
    assert np.all((slow.u[:, :4] >= 0.0) & (slow.u[:, :4] <= 1.0))
    assert np.all(np.abs(slow.u[:, 4]) <= TABLE1.F_e_max)


def test_to_dict_is_json(slow):
    d = slow.to_dict()
    back = json.loads(json.dumps(d))
    assert back["rmse_mm"] == slow.rmse_mm
    assert back["source"] == slow.source
    assert set(back["seed_rmse_mm"]) == {"mpc3", "mpc2", "linear"}
    assert d["notes"] and all(isinstance(n, str) and "\n" not in n for n in d["notes"])


def _random_states(rng, n):
    p = TABLE1
    for i in range(n):
        x = np.array([rng.uniform(-0.15, 0.15), rng.uniform(-1, 1),
                      rng.uniform(0.5 * p.P_atm, 1.2 * p.P_s), rng.uniform(0.5 * p.P_atm, 1.2 * p.P_s),
                      *rng.uniform(0, 1, 4)])
        if i % 5 == 0:
            x[2] = p.P_s  # the exact-zero branch of the signed flow
        if i % 7 == 0:
            x[4:] = 0.0  # closed valves: sign(0) of (7)
        u = np.array([*rng.uniform(0, 1, 4), rng.uniform(-p.F_e_max, p.F_e_max)])
        yield x, u, rng.uniform(-20, 20)


def test_casadi_rhs_equals_generated_rhs():
    """The CasADi right-hand side and the numba kernel come from one sympy model."""
    f = casadi_rhs(TABLE1)
    plant = Plant(TABLE1)
    for x, u, F_f in _random_states(np.random.default_rng(0), 200):
        assert_allclose(np.array(f(x, u, F_f)).ravel(), plant.rhs(x, u, F_f), rtol=RTOL_RHS, atol=0)


def test_forward_flows_equal_the_plant_in_the_nominal_range():
    """The optimiser's forward-only flows are the plant's for P_atm < P_A, P_B < P_s."""
    f = casadi_rhs(TABLE1, flows="forward")
    plant = Plant(TABLE1)
    rng = np.random.default_rng(1)
    for x, u, F_f in _random_states(rng, 100):
        x[2:4] = rng.uniform(1.01 * TABLE1.P_atm, 0.99 * TABLE1.P_s, 2)
        assert_allclose(np.array(f(x, u, F_f)).ravel(), plant.rhs(x, u, F_f), rtol=RTOL_RHS, atol=0)


# ---------------------------------------------------------------------------- warm start

#: Two periods of a 4 Hz sine of 40 mm: beyond the actuators (peak inertial force
#: m_L A (2 pi f)^2 about 630 N against their 180 N), so every controller saturates.
#: Measured 2026-12-23 (docs/design.md, "Achievable reference"): seeds (closed-loop runs
#: replayed) MPC3 19.71, MPC2 18.31, linear 24.90 mm; achievable 10.76 mm (optimised, 2
#: windows); with one IPOPT iteration per window 18.31 mm (source "seed:mpc2"); the certified
#: lower bound is 2.34 mm.
DEMANDING = Scenario((Segment("hold", 0.1), Segment("sine", 0.5, amplitude=0.04, frequency=4.0)),
                     name="short 4 Hz sine")
SEEDS = ("mpc3", "mpc2", "linear")


@pytest.fixture(scope="module")
def demanding_runs() -> dict:
    """RMSE [mm] of each seed controller's own closed-loop run (the figure it reports)."""
    from hpea_analysis.control.registry import build
    from hpea_analysis.sim.loop import SimOptions, simulate

    return {n: rmse_mm(simulate(Plant(TABLE1), build(n, TABLE1), DEMANDING, SimOptions()))
            for n in SEEDS}


@pytest.fixture(scope="module")
def demanding() -> Achievable:
    return achievable(DEMANDING, TABLE1, warm_start=SEEDS)


def test_warm_started_is_no_worse_than_any_seed(demanding, demanding_runs):
    for name, r in demanding_runs.items():
        assert demanding.rmse_mm <= r, name
        # the seed's inputs replayed on the plant are its closed-loop run, exactly
        assert_allclose(demanding.seed_rmse_mm[name], r, rtol=RTOL_REPLAY)


def test_warm_started_replays_to_its_rmse(demanding):
    assert_allclose(demanding.replay(), demanding.rmse_mm, rtol=RTOL_REPLAY)
    assert demanding.source == "optimised" or demanding.source.startswith("seed:")


def test_a_poor_optimisation_falls_back_on_the_best_seed(demanding_runs):
    """One IPOPT iteration per window: whatever the optimiser returns, the figure is never
    worse than the best seed (per window the seed's inputs are kept when they replay better,
    and the whole seed sequence is the fallback)."""
    a = achievable(DEMANDING, TABLE1, warm_start=SEEDS, max_iter=1)
    assert a.rmse_mm <= min(demanding_runs.values())
    assert_allclose(a.replay(), a.rmse_mm, rtol=RTOL_REPLAY)
    if a.source.startswith("seed:"):
        name = a.source.split(":", 1)[1]
        assert a.input_dt == TABLE1.dt_plant
        assert_allclose(a.u, seed_inputs(DEMANDING, TABLE1, (name,))[name], rtol=0, atol=0)
        assert a.rmse_mm == a.seed_rmse_mm[name]


def test_no_warm_start_is_optimised_only():
    a = achievable(SLOW_SINE, TABLE1, warm_start=(), window_s=0.5, commit_s=0.5, max_iter=5)
    assert a.source == "optimised" and a.seed_rmse_mm == {} and a.n_seed_windows == 0
    assert a.input_dt == a.control_dt and a.u.shape == (a.n_intervals, 5)
    assert_allclose(a.replay(), a.rmse_mm, rtol=RTOL_REPLAY)
