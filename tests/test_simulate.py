"""The multi-rate closed loop: rates, holds, what the controller sees, the counters (V7, V10)."""

from __future__ import annotations

import pickle
import time
from dataclasses import dataclass, field

import numpy as np
import pytest

from hpea_analysis.control.base import Command, CommandSpace, ControllerStats
from hpea_analysis.control.settings import MPC2Settings, MPC3Settings
from hpea_analysis.params import ParameterError, TABLE1
from hpea_analysis.model.plant import Plant, equilibrium_state
from hpea_analysis.sim.scenarios import Scenario, ScenarioError, Segment, paper_scenario
from hpea_analysis.sim.loop import LOOP_HOLD, SimOptions, run, simulate
from hpea_analysis.analysis import metrics as M

DT = TABLE1.dt_plant
SHORT = Scenario((Segment("hold", 0.02), Segment("step", 0.1, to=0.01),
                  Segment("sine", 0.1, amplitude=0.01, frequency=5.0)), name="short")


@dataclass
class Scripted:
    """A test controller: returns ``script(j, obs)`` at sample j and records what it saw."""

    script: object
    kind: str = "valves"
    Ts: float = 0.005
    horizon: int = 0
    name: str = "scripted"
    status: str = "n/a"
    fallback: str = ""
    seen: list = field(default_factory=list)

    rate_lower: tuple | None = None
    rate_upper: tuple | None = None

    @property
    def command_space(self):
        space = getattr(CommandSpace, self.kind)(TABLE1)
        return CommandSpace(space.kind, space.lower, space.upper, self.rate_lower, self.rate_upper)

    @property
    def previous_input(self):
        return np.zeros(self.command_space.size)

    def stats(self):
        return ControllerStats()

    def reset(self):
        self.seen = []

    def step(self, obs):
        self.seen.append(obs)
        return Command(u=np.asarray(self.script(len(self.seen) - 1, obs), float), kind=self.kind,
                       status=self.status, fallback=self.fallback)


def test_constant_valve_command_equals_open_loop_plant_run():
    # The loop's plumbing (ZOH, per-step advance, recording) must reproduce Plant.run exactly
    # for a constant input: same kernel, same steps -> bitwise equal states.
    u = np.array([0.3, 0.0, 0.0, 0.2, 5.0])
    ctrl = Scripted(lambda j, o: u)
    r = run(ctrl, SHORT, TABLE1)
    X = Plant(TABLE1).run(equilibrium_state(TABLE1), np.tile(u, (r.n_steps, 1)))
    np.testing.assert_array_equal(r.x_p, X[:-1, 0])
    np.testing.assert_array_equal(r.P_A, X[:-1, 2])
    np.testing.assert_array_equal(r.u_v, np.tile(u[:4], (r.n_steps, 1)))


def test_rates_and_zero_order_hold():
    ctrl = Scripted(lambda j, o: [0.1 * (j % 2), 0, 0, 0, 0.5 * j], Ts=0.005)
    r = run(ctrl, SHORT, TABLE1)
    n = int(round(0.005 / DT))  # 10 plant steps per controller sample
    assert r.n_steps == int(round(0.22 / DT))
    assert len(r.calc_ns) == -(-r.n_steps // n)
    np.testing.assert_allclose(r.t_ctrl, np.arange(len(r.calc_ns)) * 0.005, rtol=1e-12)
    # F_e is held for exactly n plant steps: sample j's value on steps j*n .. j*n + n - 1
    np.testing.assert_array_equal(r.F_e, np.repeat(0.5 * np.arange(len(r.calc_ns)), n)[:r.n_steps])
    assert r.counters["bound_violations"] == 0  # 0.5 j <= 22 N < F_e_max
    assert [o.t for o in ctrl.seen] == pytest.approx(list(r.t_ctrl), abs=1e-12)


def test_force_controller_runs_the_inner_loop_at_ts_pi():
    r = run("linear", SHORT, TABLE1, SimOptions(Ts_pi=0.002))
    assert r.Ts == 0.001 and r.Ts_pi == 0.002  # Table 2 and the option
    assert len(r.pi_calc_ns) == r.n_steps // 4
    assert len(r.calc_ns) == r.n_steps // 2
    # valve commands change only on PI samples (every 4 plant steps)
    changes = np.flatnonzero(np.any(np.diff(r.u_v, axis=0) != 0, axis=1)) + 1
    assert np.all(changes % 4 == 0)
    # F_pd is held for the linear controller's period (2 plant steps)
    np.testing.assert_array_equal(r.F_pd[0::2], r.F_pd[1::2])


def test_observation_preview_and_state():
    ctrl = Scripted(lambda j, o: [0, 0, 0, 0, 0], Ts=0.01, horizon=3)
    r = run(ctrl, SHORT, TABLE1)
    ref = SHORT.reference(DT)
    n = 20
    for j, o in enumerate(ctrl.seen):
        k = j * n
        idx = np.minimum(k + n * np.arange(4), ref.n_samples - 1)
        np.testing.assert_array_equal(o.x_d, ref.x_d[idx])
        assert o.x_p == r.x_p[k] and o.v == r.v[k] and o.P_A == r.P_A[k]
        # F_p from the measured pressures by (3)
        assert o.F_p == pytest.approx(r.F_p[k], rel=1e-15)


def test_backward_difference_velocity():
    ctrl = Scripted(lambda j, o: [0.5, 0, 0, 0.5, 0], Ts=0.005)
    r = run(ctrl, SHORT, TABLE1, SimOptions(velocity="backward_difference"))
    n = 10
    for j, o in enumerate(ctrl.seen[1:], start=1):
        k = j * n
        assert o.v == pytest.approx((r.x_p[k] - r.x_p[k - n]) / 0.005, rel=1e-12, abs=1e-15)


def test_out_of_bounds_command_is_counted_and_projected():
    ctrl = Scripted(lambda j, o: [1.5, -0.2, 0.0, 0.0, 45.0])
    r = run(ctrl, SHORT, TABLE1)
    c = r.counters
    assert c["bound_violations"] == len(r.calc_ns)  # every sample
    assert c["max_bound_excess"] == pytest.approx(15.0)  # 45 N against F_e_max = 30 N
    assert np.all(r.u_v[:, 0] == 1.0) and np.all(r.u_v[:, 1] == 0.0) and np.all(r.F_e == 30.0)
    assert set(r.loop_action) == {"clipped"}
    assert c["applied_out_of_bounds"] == 0


def test_nonfinite_command_is_held_and_counted():
    def script(j, o):
        return [0.2, 0, 0, 0, 3.0] if j % 3 == 0 else [np.nan, 0, 0, 0, 0]
    r = run(Scripted(script), SHORT, TABLE1)
    n_bad = sum(1 for j in range(len(r.calc_ns)) if j % 3)
    assert r.counters["nonfinite_commands"] == n_bad
    assert r.counters["loop_holds"] == n_bad and r.counters["fallbacks"] == n_bad
    assert r.fallback.count(LOOP_HOLD) == n_bad
    assert np.all(r.F_e == 3.0) and np.all(r.u_v[:, 0] == 0.2)  # the good command is held
    # wrong length is unusable too
    r2 = run(Scripted(lambda j, o: [0.1, 0.1]), SHORT, TABLE1)
    assert r2.counters["nonfinite_commands"] == len(r2.calc_ns)
    assert np.all(r2.u_v == 0.0)  # the initial command (valves closed) is held


def test_solver_status_and_fallbacks_are_counted():
    r = simulate(Plant(TABLE1), Scripted(lambda j, o: [0, 0, 0, 0, 0], status="max_iter_reached",
                                         fallback="shifted_plan"), SHORT)
    assert r.counters["solver_failures"] == len(r.calc_ns)
    assert r.counters["controller_fallbacks"] == len(r.calc_ns)
    assert M.summary(r)["status_counts"] == {"max_iter_reached": len(r.calc_ns)}


def test_budget_overrun_is_counted():
    def slow(j, o):
        if j == 2:
            time.sleep(0.002)  # sleep guarantees at least 2 ms > Ts = 0.5 ms
        return [0, 0, 0, 0, 0]
    r = run(Scripted(slow, Ts=0.0005), SHORT, TABLE1, SimOptions(duration=0.01))
    assert r.counters["budget_overruns"] >= 1
    assert r.calc_ns[2] >= 2_000_000


def _assert_applied_inputs_usable_and_in_bounds(r, p):
    """V7: every applied valve command in [0, 1], |F_e| <= F_e_max, nothing counted out of
    bounds; V10: every sample returned a usable input (no non-finite command, hold or failure)."""
    assert r.completed
    assert np.all(r.u_v >= 0.0) and np.all(r.u_v <= 1.0)
    assert np.all(np.abs(r.F_e) <= p.F_e_max)
    c = r.counters
    assert c["bound_violations"] == 0 and c["applied_out_of_bounds"] == 0
    assert c["nonfinite_commands"] == 0 and c["loop_holds"] == 0 and c["solver_failures"] == 0


def test_applied_inputs_within_bounds_on_the_paper_scenario():
    """V7 (applied inputs never beyond their bounds) for the linear controller, whole run."""
    r = run("linear", paper_scenario(), TABLE1)
    _assert_applied_inputs_usable_and_in_bounds(r, TABLE1)
    # Section 4: the trajectory drives the valves and the motor into saturation
    sat = M.saturation_fractions(r)
    assert sat["valve_saturation_events"] > 1 and sat["F_e_saturation_events"] >= 1


def test_pure_function_and_picklable():
    a = run("linear", SHORT, TABLE1)
    b = pickle.loads(pickle.dumps(run("linear", SHORT, TABLE1)))
    for k, v in a.arrays().items():
        np.testing.assert_array_equal(v, b.arrays()[k], err_msg=k)
    assert a.counters["n_ctrl_samples"] == b.counters["n_ctrl_samples"]


def test_reference_outside_stroke_is_rejected():
    with pytest.raises(ScenarioError, match="outside the stroke"):
        run("linear", Scenario((Segment("step", 0.1, to=0.2),)), TABLE1)


def test_bad_periods_and_options_are_rejected():
    with pytest.raises(ParameterError, match="Ts_pi"):
        run("linear", SHORT, TABLE1, SimOptions(Ts_pi=0.0007))
    with pytest.raises(ParameterError, match="velocity"):
        run("linear", SHORT, TABLE1, SimOptions(velocity="psychic"))
    with pytest.raises(ParameterError, match="controller"):
        run("pid", SHORT, TABLE1)


def test_metrics_hand_values():
    r = run(Scripted(lambda j, o: [0, 0, 0, 0, 10.0 * (-1) ** j], Ts=0.01), SHORT, TABLE1)
    # F_e alternates +/-10 N: mean |F_e| = 10 N exactly
    assert M.mean_abs_fe_N(r) == 10.0
    e = r.x_d - r.x_p
    assert M.rmse_mm(r) == pytest.approx(1e3 * np.sqrt(np.mean(e ** 2)), rel=1e-12)
    assert M.calc_max_ms(r) == pytest.approx(np.max(r.calc_ns) * 1e-6)
    # relative reduction of the paper's own Table 2: 1 - 23.9/44.7 = 46.5 % (Section 4 says 46 %)
    assert M.relative_reduction_pct(23.9, 44.7) == pytest.approx(46.53, abs=0.01)


@pytest.mark.parametrize("name", ["mpc1", "mpc2", "mpc3", "linear"])
def test_every_controller_applied_inputs_in_bounds(name):
    """V7 (applied inputs never beyond their bounds), V8 (MPC2's applied command changes within
    the Delta-u bounds of (19), Table 1, + 1e-6) and V10 (every sample usable) on the golden
    scenario, for all four controllers."""
    from hpea_analysis.sim.golden import golden_scenario
    from hpea_analysis.sim.loop import RATE_TOL

    r = run(name, golden_scenario(), TABLE1)
    p = TABLE1
    _assert_applied_inputs_usable_and_in_bounds(r, p)
    assert np.all(np.isfinite(r.cmd_applied))
    if r.kind == "force":
        assert np.all(r.cmd_applied[:, 0] >= p.F_p_min) and np.all(r.cmd_applied[:, 0] <= p.F_p_max)
    if name == "mpc2":
        du = np.diff(np.vstack([np.zeros((1, 2)), r.cmd_applied]), axis=0)
        assert np.all(du <= np.asarray(MPC2Settings().du_max) + RATE_TOL)
        assert np.all(du >= np.asarray(MPC2Settings().du_min) - RATE_TOL)
        assert r.counters["rate_violations"] == 0 and r.counters["max_rate_excess"] <= RATE_TOL


# ---------------------------------------------------------------------------- V10 (hypothesis)

_CONTROLLERS: dict = {}


def _controller(name):
    """Build each controller once (an MPC build forms its QP); simulate() resets it every run."""
    from hpea_analysis.control.registry import build

    if name not in _CONTROLLERS:
        _CONTROLLERS[name] = build(name, TABLE1)
    return _CONTROLLERS[name]


from hypothesis import given, strategies as st  # noqa: E402


@given(name=st.sampled_from(["mpc1", "mpc2", "mpc3", "linear"]),
       x0=st.floats(-0.12, 0.12), v0=st.floats(-0.5, 0.5),
       pa=st.floats(1.05 * TABLE1.P_atm, 0.98 * TABLE1.P_s),
       pb=st.floats(1.05 * TABLE1.P_atm, 0.98 * TABLE1.P_s),
       target=st.floats(-0.14, 0.14), amp=st.floats(-0.05, 0.05), freq=st.floats(0.5, 6.0))
def test_property_random_initial_states_every_sample_usable(name, x0, v0, pa, pb, target, amp, freq):
    """V10: from random initial states (position, velocity, chamber pressures) towards random
    references, every controller sample returns a usable input within its bounds (0.1 s runs,
    5 MPC samples of 10 ms or 100 linear samples)."""
    amp = min(abs(amp), 0.149 - abs(target)) * (1 if amp >= 0 else -1)  # keep x_d in the stroke
    sc = Scenario((Segment("step", 0.05, to=target), Segment("sine", 0.05, amplitude=amp, frequency=freq)))
    x_init = (x0, v0, pa, pb, 0.0, 0.0, 0.0, 0.0)
    r = run(_controller(name), sc, TABLE1, SimOptions(x0=x_init))
    c = r.counters
    assert r.completed, r.abort_reason
    assert c["nonfinite_commands"] == 0 and c["loop_holds"] == 0
    assert c["bound_violations"] == 0 and c["applied_out_of_bounds"] == 0
    assert np.all(np.isfinite(r.cmd_applied))
    assert np.all(r.u_v >= 0.0) and np.all(r.u_v <= 1.0) and np.all(np.abs(r.F_e) <= TABLE1.F_e_max)


def test_custom_mpc_model_is_used():
    """run(..., model=...) reaches build_mpc(model=...): the derived MPC3 model given explicitly
    reproduces the default run bitwise; MPC2's model offered to MPC3 is rejected at build time."""
    from hpea_analysis.model.linear import mpc2_model, mpc3_model
    from hpea_analysis.sim.golden import golden_scenario

    sc = golden_scenario()
    a = run("mpc3", sc, TABLE1)
    b = run("mpc3", sc, TABLE1, model=mpc3_model(TABLE1, **MPC3Settings().model_args(TABLE1)))
    np.testing.assert_array_equal(a.x_p, b.x_p)
    np.testing.assert_array_equal(a.cmd_applied, b.cmd_applied)
    with pytest.raises(ParameterError, match="state_names"):
        run("mpc3", sc, TABLE1, model=mpc2_model(TABLE1, **MPC2Settings().model_args(TABLE1)))


def test_plant_starts_at_rest_at_the_scenario_start():
    sc = Scenario((Segment("step", 0.05, to=0.02),), start=-0.01)
    r = run("linear", sc, TABLE1)
    assert r.x_p[0] == -0.01 and r.v[0] == 0.0 and r.x_d[0] == 0.02
    np.testing.assert_array_equal(r.P_A[0], equilibrium_state(TABLE1)[2])  # pressures of (16)


def test_first_move_rate_measured_from_controller_u_init():
    """V8 regression: with MPC2 started from u_init = (-98.8, 18) N the first move is within (19).

    Before the fix the loop compared the first move with a zero command and reported a 38.8 N
    excess (found by the verification helper)."""
    from hpea_analysis.params import TABLE1
    from hpea_analysis.sim.scenarios import paper_scenario
    from hpea_analysis.sim.loop import SimOptions, simulate

    r = run("mpc2", paper_scenario().time_scaled(0.05), TABLE1,
            edit=lambda s: s.replace(u_init=(-98.8, 18.0)))
    assert r.counters["rate_violations"] == 0
    assert r.counters["max_rate_excess"] <= 1e-6  # RATE_TOL of simulate.py


def test_rate_bounds_come_from_the_command_space():
    """A user controller that declares rate bounds gets the V8 rate checks (no name involved)."""
    flip = lambda j, o: [0.5, 0.0, 0.0, 0.0, 10.0 * (-1) ** j]  # F_e moves by 20 N per sample
    free = run(Scripted(flip, Ts=0.01), SHORT, TABLE1)
    assert free.counters["rate_violations"] == 0
    limited = run(Scripted(flip, Ts=0.01, rate_lower=(-1, -1, -1, -1, -15.0),
                           rate_upper=(1, 1, 1, 1, 15.0)), SHORT, TABLE1)
    # the first move (0 -> +10 N, valve 0 -> 0.5) is within; every later one exceeds by 5 N
    assert limited.counters["rate_violations"] == len(limited.calc_ns) - 1
    np.testing.assert_allclose(limited.counters["max_rate_excess"], 5.0, rtol=1e-12)


def test_a_plant_with_other_parameters_is_used():
    """simulate() reads the plant step and the stroke from plant.params."""
    p = TABLE1.replace(m_L=20.0)
    from hpea_analysis.control.registry import build

    a = simulate(Plant(p), build("linear", p), SHORT)
    b = run("linear", SHORT, TABLE1)
    assert a.params is p and not np.array_equal(a.x_p, b.x_p)
