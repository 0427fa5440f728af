"""The compiled closed loop (issue 14 item 1): same bits as the per-sample Python path.

Expected values come from the other path of the same code: the lambdified sympy laws for the
compiled laws, and the per-sample Python path (a controller without ``compiled_law``) for the
whole-run compiled call of the linear controller. Both are bit-identical by construction (the
same double operations in the same order), so the comparisons are exact.
"""

from __future__ import annotations

import numpy as np
import pytest

from hpea_analysis.control.linear_pd import LinearPD
from hpea_analysis.control.pressure import PressureLaws
from hpea_analysis.model import symbolic as S
from hpea_analysis.model.codegen import numeric_kernel
from hpea_analysis.model.plant import Plant
from hpea_analysis.params import TABLE1
from hpea_analysis.sim.golden import golden_scenario
from hpea_analysis.sim.loop import SimOptions, simulate

_TIMING = ("budget_overruns", "pi_budget_overruns")  # wall-clock counters: not deterministic


class _PythonPath:
    """A linear controller seen through the protocol only (no ``compiled_law``): the loop
    takes its per-sample Python path."""

    def __init__(self, inner):
        self._c = inner

    def __getattr__(self, name):
        if name == "compiled_law":
            raise AttributeError(name)
        return getattr(self._c, name)


def test_numeric_kernel_is_bit_identical_to_lambdify():
    rng = np.random.default_rng(14)
    subs = S.param_subs(TABLE1)
    PAd, PBd = S.pressure_distributor()
    cases = [([S.F_pd], (PAd.subs(subs), PBd.subs(subs)), 1e3),
             ([S.e_sym, S.I_sym], (S.pi_law().subs(subs),), 1e5),
             ([S.eps_sym], tuple(S.valve_distributor()), 2.0)]
    for args, exprs, scale in cases:
        kernel, c, fn = numeric_kernel(args, exprs)
        for z in rng.normal(scale=scale, size=(2000, len(args))):
            got = kernel(*z, c)
            want = fn(*z)
            assert [float(g) for g in got] == [float(w) for w in want]


def test_pressure_laws_share_one_compilation_per_structure():
    # a different supply pressure changes the constants of (20), not its structure
    a, b = PressureLaws(TABLE1), PressureLaws(TABLE1.replace(P_s=TABLE1.P_s * 1.1))
    assert a.step_kernel is b.step_kernel
    assert not np.array_equal(a.constants[0], b.constants[0])


@pytest.mark.parametrize("saturate", [True, False])
@pytest.mark.parametrize("velocity", ["state", "backward_difference"])
def test_compiled_linear_run_equals_python_path(saturate, velocity):
    ctrl = LinearPD(TABLE1, saturate=saturate)
    assert ctrl.compiled_law is not None
    opts = SimOptions(velocity=velocity)
    fast = simulate(Plant(TABLE1), ctrl, golden_scenario(), opts)
    slow = simulate(Plant(TABLE1), _PythonPath(LinearPD(TABLE1, saturate=saturate)), golden_scenario(), opts)
    for k, v in slow.arrays().items():
        np.testing.assert_array_equal(getattr(fast, k), v, err_msg=k)
    for k in ("cmd", "cmd_applied", "saturated", "iterations", "solve_time_us", "qp_bound_violation",
              "t_ctrl", "air_mass_kg"):
        np.testing.assert_array_equal(getattr(fast, k), getattr(slow, k), err_msg=k)
    for k in ("status", "fallback", "qp_status", "loop_action"):
        assert getattr(fast, k) == getattr(slow, k), k
    assert {k: v for k, v in fast.counters.items() if k not in _TIMING} == \
        {k: v for k, v in slow.counters.items() if k not in _TIMING}
    assert len(fast.pi_calc_ns) == len(slow.pi_calc_ns) == fast.counters["n_pi_samples"]
    # every call timed, and timed by a monotonic clock (a positive duration)
    assert np.all(fast.calc_ns > 0) and np.all(fast.pi_calc_ns > 0)
    if not saturate:  # the raw law leaves its bounds in this scenario: the loop counts it
        assert fast.counters["bound_violations"] == int(np.sum(np.array(fast.loop_action) == "clipped"))


def test_unusable_command_is_held_and_counted_on_the_python_path():
    class Bad(_PythonPath):
        def step(self, obs):
            cmd = self._c.step(obs)
            return type(cmd)(u=np.array([np.nan, 0.0]), kind=cmd.kind, status=cmd.status, info=cmd.info)

    r = simulate(Plant(TABLE1), Bad(LinearPD(TABLE1)), golden_scenario(), SimOptions(duration=0.01))
    assert r.counters["nonfinite_commands"] == r.counters["loop_holds"] == r.counters["n_ctrl_samples"]
    assert set(r.loop_action) == {"held"} and set(r.fallback) == {"loop_hold"}
    np.testing.assert_array_equal(r.cmd_applied, 0.0)  # the zero command held before the first sample
