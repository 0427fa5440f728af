"""The compiled closed loop (issue 14 item 1): same bits as the per-sample Python path.

Expected values come from the other path of the same code: the lambdified sympy laws for the
generated laws (:mod:`hpea_analysis.model._laws`) and the affine term table of (26)-(27), and the per-sample Python path (a controller without ``compiled_law``) for the
whole-run compiled call of the linear controller. Both are bit-identical by construction (the
same double operations in the same order), so the comparisons are exact.
"""

from __future__ import annotations

import numpy as np
import pytest

from hpea_analysis.control import pressure as pressure_mod
from hpea_analysis.control.linear_pd import LinearPD
from hpea_analysis.control.settings import LinearPDSettings
from hpea_analysis.model import symbolic as S
from hpea_analysis.model.codegen import affine_table, affine_value, law_constants, law_expressions, lift_literals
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


# parameter sets the laws are checked on: Table 1, and others that change every constant
_PARAMS = [TABLE1, TABLE1.replace(P_s=TABLE1.P_s * 1.1, A_B=TABLE1.A_B * 0.7, K_pp=1.0, K_Ip=3.3e-4,
                                  Gamma=1234.5678901234567, gamma_mode="as_printed"),
           TABLE1.replace(P_atm=97_000.0, A_A=TABLE1.A_A * 1.3, Gamma=1e-3)]


@pytest.mark.parametrize("params", _PARAMS, ids=["table1", "changed", "changed2"])
def test_generated_laws_are_bit_identical_to_lambdify(params):
    # the expected values: sympy.lambdify of the same substituted expressions (the form the
    # controllers evaluated before the laws were compiled)
    rng = np.random.default_rng(14)
    kernels = {"pressure_distributor": (pressure_mod._distribute, 1e3),
               "pi_law_error_integral": (pressure_mod._pi_error_integral, 1e5),
               "pi_law_as_printed": (pressure_mod._pi_as_printed, 1e5),
               "valve_distributor": (pressure_mod._omega, 2.0)}
    for name, (args, exprs) in law_expressions(params).items():
        kernel, scale = kernels[name]
        c = law_constants(name, args, exprs)
        fn = lift_literals(name, args, exprs)[2]
        for z in rng.normal(scale=scale, size=(2000, len(args))):
            assert [float(g) for g in kernel(*z, c)] == [float(w) for w in fn(*z)], name


def test_law_of_another_structure_is_refused():
    # the generated kernel must not be used for expressions that print differently
    args, exprs = law_expressions()["pi_law_error_integral"]
    with pytest.raises(ValueError, match="structure other than the generated one"):
        law_constants("pi_law_error_integral", args, (exprs[0] + S.I_sym ** 2,))


_LINEAR_SETTINGS = [LinearPDSettings(), LinearPDSettings(K_Dc=0.0, K_Pm=0.0),
                    LinearPDSettings(K_Pc=0.0, K_Dc=0.0, K_Pm=0.0, K_Dm=0.0),  # F_e = 0
                    LinearPDSettings(K_Dc=TABLE1.C_v * 0.8)]  # the velocity terms of (26) cancel


@pytest.mark.parametrize("settings", _LINEAR_SETTINGS, ids=["table1", "no_D_no_Pm", "all_zero", "cancel"])
def test_affine_law_is_bit_identical_to_lambdify(settings):
    # expected: sympy.lambdify of (26)-(27) substituted; zero gains drop printed terms
    rng = np.random.default_rng(26)
    args = [S.x_p, S.v, S.x_pd, S.v_pd, S.a_pd]
    subs = S.param_subs(TABLE1, settings.symbol_values(TABLE1))
    exprs = tuple(e.subs(subs) for e in S.linear_laws())
    table = affine_table(args, exprs)
    fn = lift_literals("linear", args, exprs)[2]
    for z in rng.normal(scale=[0.1, 0.5, 0.1, 0.5, 5.0], size=(2000, 5)):
        want = [float(w) for w in fn(*z)]
        assert [affine_value(table, 0, z), affine_value(table, 1, z)] == want


def test_affine_table_refuses_a_non_affine_law():
    with pytest.raises(ValueError, match="not a term of an affine law"):
        affine_table([S.x_p], (S.x_p ** 2 + 1.5 * S.x_p,))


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


def test_every_compiled_kernel_is_cached_on_disk():
    # a kernel made by a factory (a closure) or without cache=True is compiled again in every
    # new process (CLI call, xdist worker, notebook, Dask worker): tens of seconds each
    from numba.core.caching import FunctionCache
    from numba.core.registry import CPUDispatcher

    from hpea_analysis.control import linear_pd
    from hpea_analysis.model import codegen, plant
    from hpea_analysis.sim import loop, plant_loop, vetting

    kernels = {f"{m.__name__}.{n}": d for m in (loop, vetting, plant_loop, pressure_mod, linear_pd,
                                                  codegen, plant)
               for n, d in vars(m).items() if isinstance(d, CPUDispatcher)}
    assert {"hpea_analysis.sim.loop._loop", "hpea_analysis.control.pressure.pi_step",
            "hpea_analysis.control.linear_pd.linear_step", "hpea_analysis.model.plant.advance_ws",
            "hpea_analysis.sim.vetting.vet_numeric"} <= set(kernels)
    # the one exception: the protocol loop's segment takes the plant's compiled step as an
    # argument, and numba types such a kernel by the function's identity (a new one per process)
    assert [n for n, d in kernels.items() if not isinstance(d._cache, FunctionCache)] == [
        "hpea_analysis.sim.plant_loop._segment"]
