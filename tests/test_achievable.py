"""The achievable reference (hpea_analysis.analysis.achievable): replay, bounds, one source of
equations."""

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from hpea_analysis.analysis.achievable import Achievable, achievable, casadi_rhs
from hpea_analysis.analysis.metrics import rmse_mm
from hpea_analysis.model.plant import Plant, equilibrium_state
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
    n_sub = int(round(a.control_dt / TABLE1.dt_plant))
    x = equilibrium_state(TABLE1, SLOW_SINE.start)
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
    assert slow.u.shape == (slow.n_intervals, 5)
    assert np.all(np.isfinite(slow.u))
    assert np.all((slow.u[:, :4] >= 0.0) & (slow.u[:, :4] <= 1.0))
    assert np.all(np.abs(slow.u[:, 4]) <= TABLE1.F_e_max)


def test_to_dict_is_json(slow):
    d = slow.to_dict()
    assert json.loads(json.dumps(d))["rmse_mm"] == slow.rmse_mm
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
