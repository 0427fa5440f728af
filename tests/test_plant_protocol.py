"""The plant protocol: any plant in simulate(), and the vertical-plant example outside the package.

* The HPEA plant through the protocol's loop gives the HPEA loop's trajectory bit for bit (the
  same kernels, the same order of PI samples, checks and steps), so the protocol loop is
  checked against the loop every golden run records.
* examples/vertical_plant.py (gravity, another cylinder) runs as a script from outside the
  package; its plain-Python and compiled steps agree; its MPC3 model carries gravity as the
  affine term of the sympy route, and dropping it costs tracking; MPC3 and the linear
  controller keep every input within its bounds over drawn starts and targets (hypothesis).
* A plant that lacks part of the protocol, or cannot serve the controller, is refused in one
  line naming what is missing.
"""

from __future__ import annotations

import importlib.util
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import hpea_analysis as hpea
from hpea_analysis.control.base import KIND_INPUT, Command, CommandSpace, ControllerStats
from hpea_analysis.control.mpc import build_mpc, linear_mpc
from hpea_analysis.control.settings import MPC3Settings
from hpea_analysis.model.linear import LinearModel, mpc3_model
from hpea_analysis.model.plant import Plant
from hpea_analysis.model.protocol import PlantModel, PlantProtocolError, check_plant
from hpea_analysis.params import TABLE1, ParameterError
from hpea_analysis.sim.options import SimOptions
from hpea_analysis.sim.plant_loop import simulate_plant
from hpea_analysis.sim.scenarios import Scenario, Segment, paper_scenario

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "vertical_plant.py"


def _example():
    spec = importlib.util.spec_from_file_location("vertical_plant_example", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


VP = _example()


def _hold(target: float, start: float, duration: float = 0.3) -> Scenario:
    """A step from ``start`` to ``target`` at t = 0, then held for ``duration``."""
    return Scenario(name="hold", start=start, segments=(Segment(kind="step", duration=duration,
                                                                to=target),))


# ---------------------------------------------------------------------------- the HPEA plant

@pytest.mark.parametrize("name", ["mpc3", "linear", "mpc1"])
def test_protocol_loop_gives_the_hpea_loop_bit_for_bit(name):
    plant = Plant(TABLE1)
    assert isinstance(plant, PlantModel)
    ref, opts = paper_scenario(), SimOptions(duration=1.0)
    a = hpea.simulate(plant, hpea.build(name, TABLE1), ref, opts)
    b = simulate_plant(plant, hpea.build(name, TABLE1), ref, opts)
    np.testing.assert_array_equal(b.X, np.column_stack([a.x_p, a.v, a.P_A, a.P_B,
                                                        b.X[:, 4:]]))  # spools: not recorded by a
    np.testing.assert_array_equal(b.U, np.column_stack([a.u_v, a.F_e]))
    np.testing.assert_array_equal(b.cmd_applied, a.cmd_applied)
    same = {k: v for k, v in a.counters.items() if k not in ("pi_budget_overruns", "budget_overruns")}
    assert same == {k: v for k, v in b.counters.items() if k != "budget_overruns"}
    assert b.rmse() == pytest.approx(float(np.sqrt(np.mean((a.x_d - a.x_p) ** 2))), rel=1e-15)


# ---------------------------------------------------------------------------- the example

def test_vertical_example_runs_as_a_script_from_outside_the_package(tmp_path):
    proc = subprocess.run([sys.executable, str(EXAMPLE), "--duration", "1.5"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = dict(re.findall(r"^(\w+)\s+RMSE\s+([\d.]+) mm  completed True  out-of-bounds inputs 0 ",
                           proc.stdout, re.M))
    assert set(rows) == {"mpc3", "linear"}, proc.stdout
    # MPC3 models gravity (its affine term) and the linear PD (26)-(27) has no integral action,
    # so on a hanging load MPC3 tracks better (measured 8.3 and 41.9 mm over these 1.5 s)
    assert float(rows["mpc3"]) < float(rows["linear"])


def test_python_and_compiled_vertical_plants_agree():
    ctrl = VP.controllers()["mpc3"]
    ref, opts = paper_scenario(), SimOptions(duration=0.5)
    fast = hpea.simulate(VP.VerticalPlant(compiled=True), ctrl, ref, opts)
    slow = hpea.simulate(VP.VerticalPlant(compiled=False), ctrl, ref, opts)
    assert fast.completed and slow.completed and fast.n_steps == slow.n_steps == 1000
    # the same source under numba and CPython: libm calls either way, so equal to round-off
    np.testing.assert_allclose(slow.X, fast.X, rtol=1e-9, atol=1e-12)


def test_vertical_model_carries_gravity_as_its_affine_term():
    cs = MPC3Settings()
    m = VP.vertical_mpc3_model()
    ref = mpc3_model(VP.CYLINDER, **cs.model_args(VP.CYLINDER))
    np.testing.assert_array_equal(m.A, ref.A)  # gravity is a constant: the Jacobians are MPC3's
    np.testing.assert_array_equal(m.B, ref.B)
    # (17): w = T_s f(point), f = (0, -g, 0) at rest with no force
    np.testing.assert_array_equal(m.affine, [0.0, -VP.G * cs.Ts, 0.0])


def test_dropping_gravity_from_the_model_costs_tracking():
    # the assumption that the model knows the payload's weight: without it MPC3 sags
    plant = VP.VerticalPlant()
    ref = _hold(target=0.05, start=0.0, duration=1.0)
    with_g = hpea.simulate(plant, build_mpc("mpc3", VP.CYLINDER, VP.vertical_mpc3_model()), ref)
    without = hpea.simulate(plant, build_mpc("mpc3", VP.CYLINDER), ref)
    end_with = abs(with_g.x_d[-1] - with_g.state("x_p")[-1])
    end_without = abs(without.x_d[-1] - without.state("x_p")[-1])
    # measured: 4.8 mm short (static friction holds the load once MPC3, which has no integral
    # action, asks for less than F_sf more) against 49.9 mm: without gravity the model's force
    # never lifts the load off its rest
    assert end_with < 0.01 and end_without > 0.04


def test_rest_state_holds_the_payload():
    plant = VP.VerticalPlant()
    x = plant.rest_state(0.02)
    F = plant.measure(x)["F_p"]
    assert F == pytest.approx(VP.CYLINDER.m_L * VP.G, rel=1e-12)
    x1 = x
    for _ in range(200):  # 0.1 s with every valve shut: friction and pressure hold it
        x1 = plant.step(x1, np.zeros(5))
    assert x1[0] == x[0] and x1[1] == 0.0


N_SAMPLES = 20  # MPC3 samples per drawn run (0.2 s)


@pytest.mark.parametrize("name", ["mpc3", "linear"])
@given(start=st.floats(-0.12, 0.12), target=st.floats(-0.14, 0.14), v0=st.floats(-0.3, 0.3),
       pA=st.floats(0.0, 1.0), pB=st.floats(0.0, 1.0))
def test_property_vertical_plant_inputs_within_bounds(name, start, target, v0, pA, pB):
    """Constraint handling on the user's plant: from drawn states, every command is finite and
    within the command space, every applied input within the plant's bounds, no loop hold."""
    ctrl = _VERTICAL_CONTROLLERS[name]
    P = VP.CYLINDER
    x0 = (start, v0, P.P_atm + pA * (P.P_s - P.P_atm), P.P_atm + pB * (P.P_s - P.P_atm),
          0.0, 0.0, 0.0, 0.0)
    r = hpea.simulate(_VERTICAL, ctrl, _hold(target, start, N_SAMPLES * 0.01),
                      SimOptions(x0=x0))
    c = r.counters
    assert r.completed and c["n_ctrl_samples"] == N_SAMPLES * round(0.01 / ctrl.Ts)
    assert c["applied_out_of_bounds"] == 0 and c["nonfinite_commands"] == 0 and c["loop_holds"] == 0
    lo, hi = ctrl.command_space.lower, ctrl.command_space.upper
    assert np.all(r.cmd_applied >= lo) and np.all(r.cmd_applied <= hi)
    ulo, uhi = _VERTICAL.input_bounds()
    assert np.all(r.U >= ulo) and np.all(r.U <= uhi) and np.all(np.isfinite(r.X))
    if name == "mpc3":
        assert c["solver_failures"] == 0 and c["fallbacks"] == 0


_VERTICAL = VP.VerticalPlant()
_VERTICAL_CONTROLLERS = VP.controllers()


# ---------------------------------------------------------------------------- refusals

class _Spring:
    """A plain-Python mass on a spring, force input: a plant with nothing of the HPEA."""

    state_names = ("pos", "vel")
    input_names = ("force",)
    step_size = 1e-3

    def parameters(self):
        return {"m": 1.0, "k": 100.0}

    def input_bounds(self):
        return np.array([-10.0]), np.array([10.0])

    def rest_state(self, position):
        return np.array([position, 0.0])

    def step(self, x, u):
        return np.array([x[0] + 1e-3 * x[1], x[1] + 1e-3 * (u[0] - 100.0 * x[0])])

    def measure(self, x):
        return {"pos": float(x[0]), "vel": float(x[1])}


class _PD:
    """A PD law on ``pos`` commanding the plant's input directly (kind "input"); asks for
    more force than the plant takes, so the loop must clip and count."""

    name, Ts, horizon = "pd", 0.01, 0
    command_space = CommandSpace(KIND_INPUT, np.array([-50.0]), np.array([50.0]))
    previous_input = np.zeros(1)

    def reset(self):
        pass

    def stats(self):
        return ControllerStats()

    def step(self, obs):
        return Command(u=np.array([400.0 * (obs.x_d[0] - obs.pos) - 20.0 * obs.vel]), kind=KIND_INPUT)


def test_a_plain_python_plant_runs_under_a_user_controller():
    r = hpea.simulate(_Spring(), _PD(), _hold(0.05, 0.0, 2.0))
    assert r.completed and r.n_steps == 2000 and r.state_names == ("pos", "vel")
    # the static balance of 400 e = 100 x (x_d = 0.05): x = 0.04
    assert r.state("pos")[-1] == pytest.approx(0.04, abs=2e-4)
    assert np.all(np.abs(r.input("force")) <= 10.0)
    # the first command, 400 * 0.05 = 20 N, is beyond the plant's 10 N: counted once per sample
    # where the loop clipped it at the plant's input
    assert r.counters["applied_out_of_bounds"] >= 1
    df = r.to_pandas()
    assert list(df.columns) == ["x_d", "v_d", "a_d", "pos", "vel", "force"] and len(df) == 2000


def test_a_plant_lacking_part_of_the_protocol_is_refused():
    class Half(_Spring):
        step = None
        measure = None

    with pytest.raises(PlantProtocolError, match=r"lacks step, measure"):
        check_plant(Half())
    with pytest.raises(PlantProtocolError, match=r"lacks step, measure"):
        hpea.simulate(Half(), _PD(), _hold(0.05, 0.0))


def test_a_force_controller_needs_an_inner_loop():
    with pytest.raises(ParameterError, match=r"commands a force; plant _Spring has no inner_loop"):
        hpea.simulate(_Spring(), hpea.build("mpc3", TABLE1), _hold(0.05, 0.0))


class _WrongSize(_Spring):
    input_names = ("a", "b", "c", "d", "e")

    def input_bounds(self):
        return np.zeros(5), np.ones(5)


def test_a_command_of_the_wrong_size_is_refused():
    with pytest.raises(ParameterError, match=r"pd commands 1 inputs; plant _WrongSize has 5"):
        hpea.simulate(_WrongSize(), _PD(), _hold(0.05, 0.0))


def test_a_plant_state_leaving_its_domain_stops_the_run_and_says_where():
    class Blows(_Spring):
        def step(self, x, u):
            return np.array([math.inf, 0.0]) if x[1] > 0.1 else super().step(x, u)

    r = hpea.simulate(Blows(), _PD(), _hold(0.05, 0.0, 1.0))
    assert not r.completed and "left its domain" in r.abort_reason and r.n_steps < 1000


def test_a_user_mpc_on_its_own_model_runs_the_plain_python_plant_under_the_guard():
    # the spring's own discrete model (Euler at the controller's 10 ms), an MPC of it
    Ts, k, m = 0.01, 100.0, 1.0
    model = LinearModel.from_matrices([[1.0, Ts], [-k / m * Ts, 1.0]], [[0.0], [Ts / m]],
                                      [[1.0, 0.0]], Ts, ("pos", "vel"), ("force",), ("pos",),
                                      name="spring")
    ctrl = linear_mpc(model, N_p=20, Q=(1e4,), R1=(1e-3,), R2=(0.0,), u_min=(-10.0,),
                      u_max=(10.0,), references={"pos": "x_d"}, name="spring_mpc")
    r = hpea.simulate(_Spring(), ctrl, _hold(0.05, 0.0, 2.0))
    c = r.counters
    assert r.completed and r.kind == "input" and c["n_ctrl_samples"] == 200
    # every sample solved and certified, none clipped or held by the loop
    assert set(r.status) == {"solved"} and c["fallbacks"] == 0 and c["bound_violations"] == 0
    assert c["applied_out_of_bounds"] == 0
    # the step needs 100 N m^-1 x 0.05 m = 5 N at rest, within the 10 N: it gets there
    assert r.state("pos")[-1] == pytest.approx(0.05, abs=1e-3)
    assert np.max(np.abs(r.input("force"))) <= 10.0
