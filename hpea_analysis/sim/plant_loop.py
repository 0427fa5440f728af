"""The closed loop of any plant that follows :class:`~hpea_analysis.model.protocol.PlantModel`.

:func:`simulate_plant` is what :func:`hpea_analysis.sim.loop.simulate` runs for a plant other
than the HPEA :class:`~hpea_analysis.model.plant.Plant`: the same rates and holds, the same
vetting and counters (:mod:`hpea_analysis.sim.vetting`), on the plant's own named states and
inputs. A plant with a compiled step runs every stretch between two controller samples in one
compiled call (its inner loop too, when that is compiled); a plain Python plant runs step by
step in Python. :class:`PressureLoop` is the inner PI pressure loop (20)-(22) for plants of the
HPEA family (states ``x_p, v, P_A, P_B, ...``, inputs ``u_v1..u_v4, F_e``), for controllers
that command a force.
"""

from __future__ import annotations

import math
import time
import types

import numba
import numpy as np

from hpea_analysis.control.base import KIND_FORCE, KIND_INPUT, KIND_VALVES, Controller
from hpea_analysis.control.pressure import PressureController, pi_step
from hpea_analysis.model.plant import INPUT_NAMES, STATE_NAMES, PlantError, copy_into
from hpea_analysis.model.protocol import STEP_OK, check_plant
from hpea_analysis.params import ParameterError, Params
from hpea_analysis.sim.options import SimOptions
from hpea_analysis.sim.result import PlantLoopResult
from hpea_analysis.sim.scenarios import ScenarioError, as_reference, check_bandwidth
from hpea_analysis.sim.vetting import (ACTIONS, C_AOOB, C_BUDGET, COUNTER_NAMES, FLOAT_COUNTERS,
                                      steps_of, vet_command)

__all__ = ["simulate_plant", "PressureLoop"]


class PressureLoop:
    """The inner PI pressure loop (20)-(22) of the HPEA family at period ``period``.

    ``input(command, x)`` turns a held ``[F_p,d, F_e]`` and the plant state into the plant's
    input ``[u_v1..u_v4, F_e]`` (the loop's own :class:`PressureController`); ``compiled`` and
    ``compiled_args`` do the same inside the compiled loop.
    """

    def __init__(self, params: Params, period: float | None = None):
        self._pc = PressureController(params, period)
        self.period = float(self._pc.Ts)

    @staticmethod
    def check_plant(plant) -> None:
        """Refuse a plant whose states or inputs are not the HPEA family's."""
        if (tuple(plant.state_names[:4]) != STATE_NAMES[:4]
                or tuple(plant.input_names) != INPUT_NAMES):
            raise ParameterError(
                f"the pressure loop needs states starting {list(STATE_NAMES[:4])} and inputs "
                f"{list(INPUT_NAMES)}; plant {type(plant).__name__} has {list(plant.state_names)} "
                f"and {list(plant.input_names)}")

    def reset(self) -> None:
        self._pc.reset()

    def input(self, command, x) -> np.ndarray:
        uv = self._pc.step(float(command[0]), float(x[2]), float(x[3]))
        return np.array([uv[0], uv[1], uv[2], uv[3], float(command[1])])

    compiled = None  # set below, after the kernel

    @property
    def compiled_args(self) -> tuple:
        return (0.5 * self.period, self._pc.state, *self._pc.laws.kernel_args, np.empty(4))


@numba.njit(cache=True, nogil=True)
def _pressure_inner(cmd, x, args, u):  # pragma: no cover
    h, st, cd, cp, as_printed, co, uv = args
    pi_step(cmd[0], x[2], x[3], h, st, cd, cp, as_printed, co, uv)
    u[0] = uv[0]
    u[1] = uv[1]
    u[2] = uv[2]
    u[3] = uv[3]
    u[4] = cmd[1]


PressureLoop.compiled = staticmethod(_pressure_inner)


@numba.njit(cache=True, nogil=True)
def _no_inner(cmd, x, args, u):  # pragma: no cover
    """The inner loop of a command applied as it is (never called: ``has_inner`` is False)."""
    copy_into(u, cmd)


@numba.njit(cache=True, nogil=True)
def _in_bounds(u, lo, hi):  # pragma: no cover
    for i in range(u.shape[0]):
        if not (lo[i] <= u[i] <= hi[i]):  # also False for NaN
            return False
    return True


@numba.njit(cache=True, nogil=True)
def _clip_applied(u, lo, hi):  # pragma: no cover
    for i in range(u.shape[0]):
        ui = lo[i] if math.isnan(u[i]) else u[i]
        u[i] = min(max(ui, lo[i]), hi[i])


# not cached on disk: a kernel taking compiled functions as arguments is typed by their
# identity, so numba compiles it once per process and plant (docs/design.md, "The plant protocol")
@numba.njit(nogil=True)
def _segment(step, p, dt, inner, iargs, has_inner, n_inner, k0, k1, x, held, u, lo, hi, X, U,
             cnt, xn):  # pragma: no cover
    """Plant steps ``k0..k1-1`` with the command ``held``: the inner loop every ``n_inner``
    steps, the applied-input check (at ``k0`` and every inner sample), the records, the step.
    Returns ``(ok, k_done)``; when not ok, ``x`` holds the state that left the domain."""
    for k in range(k0, k1):
        inner_now = has_inner and k % n_inner == 0
        if inner_now:
            inner(held, x, iargs, u)
        if (k == k0 or inner_now) and not _in_bounds(u, lo, hi):
            cnt[C_AOOB] += 1
            _clip_applied(u, lo, hi)
        copy_into(X[k], x)
        copy_into(U[k], u)
        if step(x, u, p, dt, xn) != STEP_OK:
            copy_into(x, xn)
            return False, k + 1
        for i in range(x.shape[0]):
            if not math.isfinite(xn[i]):
                copy_into(x, xn)
                return False, k + 1
        copy_into(x, xn)
    return True, k1


def _python_segment(plant, inner, has_inner, n_inner, k0, k1, x, held, u, lo, hi, X, U, cnt):
    """:func:`_segment` for a plant without a compiled step (and any inner loop)."""
    for k in range(k0, k1):
        inner_now = has_inner and k % n_inner == 0
        if inner_now:
            u[:] = inner.input(held, x)
        if (k == k0 or inner_now) and not _in_bounds(u, lo, hi):
            cnt[C_AOOB] += 1
            _clip_applied(u, lo, hi)
        X[k] = x
        U[k] = u
        try:
            xn = np.asarray(plant.step(x.copy(), u.copy()), dtype=float)
        except PlantError:
            return False, k + 1
        if xn.shape != x.shape:
            raise ValueError(f"{type(plant).__name__}.step returned shape {xn.shape}, expected {x.shape}")
        x[:] = xn
        if not np.all(np.isfinite(xn)):
            return False, k + 1
    return True, k1


def simulate_plant(plant, controller: Controller, reference, options=None) -> PlantLoopResult:
    """Run one closed loop on a :class:`~hpea_analysis.model.protocol.PlantModel`.

    Every controller sample (every ``controller.Ts``) the controller sees the plant's measured
    signals (:meth:`~hpea_analysis.model.protocol.PlantModel.measure`) with the reference
    preview, as attributes of one object; its command is vetted and held as in
    :func:`~hpea_analysis.sim.loop.simulate`. Commands of kind ``"input"`` (and ``"valves"``)
    are the plant's input; commands of kind ``"force"`` go through the plant's
    ``inner_loop(period)`` (default for the HPEA family: :class:`PressureLoop` at
    ``options.Ts_pi`` or the plant's ``params.Ts_pi``).

    Parameters
    ----------
    plant : PlantModel
    controller : Controller
    reference : Scenario, TabulatedReference or Reference
        Sampled on ``plant.step_size``; the plant starts at rest at its first position
        (:meth:`~hpea_analysis.model.protocol.PlantModel.rest_state`) unless ``options.x0``.
    options : SimOptions, optional
        ``velocity`` must be ``"state"`` (the plant's own measured velocity).

    Returns
    -------
    PlantLoopResult

    Raises
    ------
    PlantProtocolError
        If ``plant`` does not follow the protocol.
    ScenarioError, ParameterError
        As :func:`~hpea_analysis.sim.loop.simulate`.
    """
    check_plant(plant)
    options = options or SimOptions()
    if options.velocity != "state":
        raise ParameterError(f"velocity = {options.velocity!r}: a protocol plant's controller sees "
                             "the plant's own measured signals; only 'state' applies")
    dt = float(plant.step_size)
    ref = as_reference(reference, dt)
    ctrl = controller
    check_bandwidth(reference, float(ctrl.Ts), f"{ctrl.name} controller")
    ctrl.reset()
    retries0 = ctrl.stats().qp_retries
    space = ctrl.command_space
    kind = space.kind
    n_x, n_u = len(plant.state_names), len(plant.input_names)
    lo, hi = (np.ascontiguousarray(b, dtype=np.float64) for b in plant.input_bounds())
    lower = np.ascontiguousarray(space.lower, dtype=np.float64)
    upper = np.ascontiguousarray(space.upper, dtype=np.float64)
    m = len(lower)
    force = kind == KIND_FORCE
    if kind in (KIND_INPUT, KIND_VALVES) and m != n_u:
        raise ParameterError(f"{ctrl.name} commands {m} inputs; plant {type(plant).__name__} has "
                             f"{n_u} ({list(plant.input_names)})")
    inner = None
    if force:
        Ts_pi = options.Ts_pi if options.Ts_pi is not None else getattr(getattr(plant, "params", None), "Ts_pi", None)
        make = getattr(plant, "inner_loop", None)
        if make is not None:
            inner = make(Ts_pi)
        elif isinstance(getattr(plant, "params", None), Params):
            PressureLoop.check_plant(plant)
            inner = PressureLoop(plant.params, Ts_pi)
        else:
            raise ParameterError(f"{ctrl.name} commands a force; plant {type(plant).__name__} has "
                                 "no inner_loop(period) to turn it into the plant's input")
        inner.reset()
        n_inner = steps_of(inner.period, dt, "inner loop period")
    elif kind not in (KIND_INPUT, KIND_VALVES):
        raise ValueError(f"unknown controller kind {kind!r}")
    else:
        n_inner = 1
    n_ctrl = steps_of(ctrl.Ts, dt, f"{ctrl.name} sampling period Ts")
    n_prev = int(ctrl.horizon) + 1
    has_rate = bool(space.has_rate_bounds)
    rate_lower = np.ascontiguousarray(space.rate_lower if has_rate else np.zeros(m), dtype=np.float64)
    rate_upper = np.ascontiguousarray(space.rate_upper if has_rate else np.zeros(m), dtype=np.float64)

    N = ref.n_samples - 1
    if options.duration is not None:
        N = min(N, int(round(options.duration / dt)))
    if N < 1:
        raise ScenarioError(f"reference {ref.source!r}: nothing to simulate ({N} plant steps)")
    M = (N + n_ctrl - 1) // n_ctrl
    if options.x0 is None:
        x = np.array(plant.rest_state(float(ref.rest_position)), dtype=np.float64)
    else:
        x = np.array(options.x0, dtype=np.float64)
    if x.shape != (n_x,) or not np.all(np.isfinite(x)):
        raise ParameterError(f"initial state {x.tolist()!r}: expected {n_x} finite numbers "
                             f"({list(plant.state_names)})")

    X = np.empty((N, n_x))
    U = np.empty((N, n_u))
    calc_ns = np.zeros(M, dtype=np.int64)
    cmd_raw = np.full((M, m), np.nan)
    cmd_app = np.full((M, m), np.nan)
    actions = np.zeros(M, dtype=np.int64)
    status: list[str] = []
    fallback: list[str] = []
    cnt = np.zeros(len(COUNTER_NAMES))
    budget_ns = ctrl.Ts * 1e9
    held = np.zeros(m)
    prev_applied = np.array(ctrl.previous_input, dtype=float)
    u_plant = np.zeros(n_u)
    applied = np.empty(m)
    xn = np.empty(n_x)
    compiled = getattr(plant, "compiled_step", None)
    if compiled is not None:
        p_c = np.ascontiguousarray(plant.compiled_parameters, dtype=np.float64)
        inner_c = getattr(inner, "compiled", None) if inner is not None else _no_inner
        if inner is not None and inner_c is None:
            compiled = None  # a Python inner loop: the whole loop runs in Python
        iargs = inner.compiled_args if inner_c is not None and inner is not None else (0.0,)
    ok, k_done, j, n_inner_samples = True, 0, 0, 0
    perf = time.perf_counter_ns
    for k in range(0, N, n_ctrl):
        xd, vd, ad = ref.window(k, n_ctrl, n_prev)
        obs = types.SimpleNamespace(t=k * dt, x_d=xd, v_d=vd, a_d=ad, **plant.measure(x.copy()))
        t0 = perf()
        cmd = ctrl.step(obs)
        t1 = perf()
        calc_ns[j] = t1 - t0
        if t1 - t0 > budget_ns:
            cnt[C_BUDGET] += 1
        raw, action, st, fb = vet_command(cmd, kind, lower, upper, held, has_rate, rate_lower,
                                          rate_upper, prev_applied, applied, cnt)
        if raw is not None:
            cmd_raw[j] = raw
        actions[j] = action
        status.append(st)
        fallback.append(fb)
        prev_applied = applied.copy()
        held = applied.copy()
        cmd_app[j] = applied
        j += 1
        if not force:
            u_plant[:] = applied
        k1 = min(k + n_ctrl, N)
        if force:
            n_inner_samples += sum(1 for i in range(k, k1) if i % n_inner == 0)
        if compiled is not None:
            ok, k_done = _segment(compiled, p_c, dt, inner_c, iargs, force, n_inner, k, k1, x,
                                  held, u_plant, lo, hi, X, U, cnt, xn)
        else:
            ok, k_done = _python_segment(plant, inner, force, n_inner, k, k1, x, held, u_plant,
                                         lo, hi, X, U, cnt)
        if not ok:
            break
    reason = "" if ok else (f"t = {k_done * dt:g} s: plant state left its domain: "
                            f"{dict(zip(plant.state_names, x.tolist()))}")
    c = {n: (float(v) if n in FLOAT_COUNTERS else int(v)) for n, v in zip(COUNTER_NAMES, cnt)}
    del c["pi_budget_overruns"]  # the inner loop is not timed here
    c["n_ctrl_samples"] = j
    c["n_pi_samples"] = n_inner_samples
    c["qp_retries"] = ctrl.stats().qp_retries - retries0
    n = k_done if not ok else N
    return PlantLoopResult(
        controller=ctrl.name, kind=kind, Ts=float(ctrl.Ts), dt=dt, source=ref.source,
        plant=type(plant).__name__, state_names=tuple(plant.state_names),
        input_names=tuple(plant.input_names), options=options.describe(),
        t=np.arange(n) * dt, x_d=ref.x_d[:n].copy(), v_d=ref.v_d[:n].copy(), a_d=ref.a_d[:n].copy(),
        X=X[:n].copy(), U=U[:n].copy(), t_ctrl=np.arange(j) * n_ctrl * dt, calc_ns=calc_ns[:j],
        status=tuple(status), fallback=tuple(fallback), cmd=cmd_raw[:j], cmd_applied=cmd_app[:j],
        loop_action=tuple(ACTIONS[a] for a in actions[:j]), counters=c, completed=ok,
        abort_reason=reason)
