"""The multi-rate closed loop: nonlinear plant, controller, inner pressure loop -> ClosedLoopResult.

:func:`simulate` is a pure function of (plant, controller, reference, options): it resets the
controller, runs the loop and returns a picklable
:class:`~hpea_analysis.sim.result.ClosedLoopResult`. The loop knows no controller by name: it
asks the controller for its command space (kind, bounds, rate bounds), its previous input and
its stats (:class:`~hpea_analysis.control.base.Controller`). :func:`run` is the convenience of
the common case (a registered controller by name on the Table 1 plant). Rates and holds:

* the plant (:class:`~hpea_analysis.model.plant.Plant`, RK4 with stick-slip) advances one step of
  ``plant.params.dt_plant`` (0.5 ms, Table 1) at a time; the applied input is held in between;
* the controller runs every ``controller.Ts`` (10 ms for the MPCs, 1 ms for the linear one,
  Table 2) and its command is held (zero-order hold) until its next sample;
* for controllers whose command space has ``kind == "force"`` (MPC2, MPC3, linear), the inner
  PI pressure loop (20)-(22) runs every ``params.Ts_pi`` (1 ms, our choice, see the sensitivity section) on the
  held F_p,d; its valve commands are held until its next sample. MPC1 (``kind == "valves"``)
  commands the valves directly.

Every sample is taken at the grid time ``k dt_plant`` with no computation delay (the paper's
simulation applies the command in the sample it is computed; the measured calculation time is
reported, not simulated). The controller sees the plant state as measured without noise: the
position, the velocity *from the plant state* (as the paper's simulation does; the option
``velocity="backward_difference"`` gives ``(x_p(k) - x_p(k-1)) / T_s`` instead), both chamber
pressures and the pneumatic force from them by (3).

What the loop checks and counts, every sample (never silently):

* the wall-clock time of every controller call and, separately, of every PI call
  (``time.perf_counter_ns``, monotonic) and the calls that exceed their period (budget overruns);
* solver status other than ``"solved"``/``"n/a"`` (``solver_failures``), fallbacks
  (``fallbacks``: the controller's own, plus the loop's hold of the previous command when a
  command is unusable);
* every command component outside its bound of the controller's command space
  (``bound_violations``: valves in [0, 1], |F_e| <= F_e_max, F_p,d in [F_p_min, F_p_max]); the loop then projects it onto the bound so
  the *applied* input is always in bounds, and the excess is recorded;
* non-finite or wrongly shaped commands (``nonfinite_commands``; the previous command is held);
* when the command space has rate bounds (MPC2: (19)'s Delta-u bounds), the change of the
  applied command between samples against them (``rate_violations``, V8);
* the applied plant input (finite and within bounds) before every plant step
  (``applied_out_of_bounds``, which must be 0).

Recorded per plant step (t_k = k dt_plant, k = 0..N-1): reference, plant state at t_k,
pneumatic force (3), and the input applied over [t_k, t_k + dt_plant).
"""

from __future__ import annotations

import ctypes
import math
import time

import llvmlite.binding as llvm
import numba
import numpy as np
from numba import types

from hpea_analysis.control.base import KIND_FORCE, KIND_VALVES, Controller, Observation
from hpea_analysis.control.linear_pd import linear_step
from hpea_analysis.control.pressure import PressureController, pi_step
from hpea_analysis.params import TABLE1, ParameterError, Params
from hpea_analysis.model.plant import (OK, WORK_ROWS, Plant, advance_ws, copy_into, domain_error,
                                       equilibrium_state, inputs_in_bounds, pneumatic_force_kernel)
from hpea_analysis.sim.result import ClosedLoopResult
from hpea_analysis.sim.options import SimOptions
from hpea_analysis.sim.plant_loop import simulate_plant
from hpea_analysis.sim.scenarios import ScenarioError, as_reference, check_bandwidth
from hpea_analysis.sim.vetting import (ACT_HELD, ACTIONS, C_AOOB, C_BUDGET, C_FB, C_HOLDS,
                                      C_PIBUDGET, COUNTER_NAMES, FLOAT_COUNTERS, LOOP_HOLD,
                                      NO_INFO, RATE_TOL, steps_of, vet_command, vet_numeric)

__all__ = ["SimOptions", "simulate", "run", "check_in_stroke", "LOOP_HOLD", "RATE_TOL"]



def check_in_stroke(ref, params: Params) -> None:
    """Raise :class:`ScenarioError` when the sampled reference leaves the stroke |x_d| <= L_S/2."""
    dt = params.dt_plant
    half = 0.5 * params.L_S
    rest = float(ref.rest_position)
    if abs(rest) > half:  # the plant starts there: name it, not a sample of x_d
        raise ScenarioError(f"reference {ref.source!r}: rest position x_d = {rest:g} m (the start) "
                            f"is outside the stroke +/-{half:g} m")
    xmax = ref.max_abs_position()
    if xmax > half:
        i = int(np.argmax(np.abs(ref.x_d)))
        raise ScenarioError(f"reference {ref.source!r}: x_d = {ref.x_d[i]:g} m at t = {i * dt:g} s "
                            f"is outside the stroke +/-{half:g} m")


# ---------------------------------------------------------------------------- compiled parts

# segment status codes
_SEG_OK, _SEG_PLANT, _SEG_PI_INPUT, _SEG_LAW = 0, 1, 2, 3

# CLOCK_MONOTONIC through libc, the clock time.perf_counter_ns reads on Linux: the compiled
# loop times each PI call and each compiled controller call with it. The compiled code calls
# the symbol by name (resolved when the code is loaded, so it can be cached on disk).
llvm.add_symbol("clock_gettime", ctypes.cast(ctypes.CDLL(None).clock_gettime, ctypes.c_void_p).value)
_clock_gettime = types.ExternalFunction("clock_gettime", types.int32(types.int32, types.voidptr))
_CLOCK_MONOTONIC = 1


@numba.njit(cache=True, nogil=True)
def _now_ns(ts):  # pragma: no cover
    """Monotonic time [ns]; ``ts`` is an int64 work array of 2 (struct timespec)."""
    _clock_gettime(_CLOCK_MONOTONIC, ts.ctypes.data)
    return ts[0] * 1_000_000_000 + ts[1]


@numba.njit(cache=True, nogil=True)
def _loop(k0, k1, law_on, n_ctrl, j, Ts, backward, xd, vd, ad, table, lower, upper, saturate,
          has_rate, rate_lower, rate_upper, prev, budget_ns, calc_ns, cmd_raw, cmd_app, actions,
          saturated, force, x, held, u_plant, n_pi, q, h_pi, pi_st, cd, cp, as_printed, co, pvec,
          dt, rk4, F_e_max, flows, X, U, Fp, Fpd, pi_ns, pi_budget_ns, cnt, ts):  # pragma: no cover
    """Plant steps ``k0..k1-1`` of the closed loop in one compiled call.

    Every plant step: the PI loop (20)-(22) every ``n_pi`` steps on the held F_p,d (``force``),
    the applied-input check (at controller and PI samples), the per-step records, RK4. With
    ``law_on``, the controller is the affine law ``table`` (:func:`linear_step`, with its
    saturation ``saturate``) and runs here at every controller sample (every ``n_ctrl`` steps:
    measurement, timed law, vetting of its command by :func:`vet_numeric`); without, ``k0`` is
    a controller sample whose command the Python loop has vetted into ``held``/``u_plant``.
    One kernel for both, so the plant code is compiled into one library (cold start).

    Returns ``(status, k_done, j, q)``: ``_SEG_OK``, ``_SEG_PLANT`` (``x`` holds the state that
    left the domain), ``_SEG_PI_INPUT`` (non-finite PI input) or ``_SEG_LAW`` (the law
    returned a non-finite command at sample ``j``); ``j``, ``q`` count the controller and PI
    samples taken.
    """
    out = np.empty(4)
    u = np.empty(2)
    applied = np.empty(held.shape[0])
    uv = np.empty(4)
    uc = np.empty(5)
    ws = np.empty((WORK_ROWS, x.shape[0]))
    x_prev = x[0]
    for k in range(k0, k1):
        if law_on and k % n_ctrl == 0:
            if backward and j > 0:
                v_meas = (x[0] - x_prev) / Ts
            else:
                v_meas = x[1]
            x_prev = x[0]
            t0 = _now_ns(ts)
            outside = linear_step(x[0], v_meas, xd[k], vd[k], ad[k], table, lower, upper, saturate,
                                  out)
            t1 = _now_ns(ts)
            calc_ns[j] = t1 - t0
            if t1 - t0 > budget_ns:
                cnt[C_BUDGET] += 1
            if not (math.isfinite(out[2]) and math.isfinite(out[3])):
                return _SEG_LAW, k, j, q
            u[0] = out[0]
            u[1] = out[1]
            cmd_raw[j, 0] = out[0]
            cmd_raw[j, 1] = out[1]
            act = vet_numeric(u, lower, upper, held, has_rate, rate_lower, rate_upper, prev,
                               applied, cnt)
            actions[j] = act
            if act == ACT_HELD:
                cnt[C_HOLDS] += 1
                cnt[C_FB] += 1
            saturated[j] = outside
            copy_into(held, applied)
            copy_into(prev, applied)
            copy_into(cmd_app[j], applied)
            j += 1
        if force and k % n_pi == 0:
            if not (math.isfinite(held[0]) and math.isfinite(x[2]) and math.isfinite(x[3])):
                return _SEG_PI_INPUT, k, j, q
            t0 = _now_ns(ts)
            pi_step(held[0], x[2], x[3], h_pi, pi_st, cd, cp, as_printed, co, uv)
            t1 = _now_ns(ts)
            pi_ns[q] = t1 - t0
            if t1 - t0 > pi_budget_ns:
                cnt[C_PIBUDGET] += 1
            q += 1
            u_plant[0] = uv[0]
            u_plant[1] = uv[1]
            u_plant[2] = uv[2]
            u_plant[3] = uv[3]
            u_plant[4] = held[1]
        if k % n_ctrl == 0 or (force and k % n_pi == 0):
            if not inputs_in_bounds(u_plant, F_e_max):
                cnt[C_AOOB] += 1
                for i in range(4):
                    ui = 0.0 if math.isnan(u_plant[i]) else u_plant[i]
                    u_plant[i] = min(max(ui, 0.0), 1.0)
                u4 = 0.0 if math.isnan(u_plant[4]) else u_plant[4]  # +/-inf: clipped below
                u_plant[4] = min(F_e_max, max(-F_e_max, u4))
        copy_into(X[k], x)
        copy_into(U[k], u_plant)
        if force:
            Fpd[k] = held[0]
        Fp[k] = pneumatic_force_kernel(x, pvec)
        if advance_ws(x, u_plant, pvec, dt, 1, rk4, x, flows, True, uc, ws) != OK:
            return _SEG_PLANT, k + 1, j, q
    return _SEG_OK, k1, j, q


def _readonly(a: np.ndarray) -> np.ndarray:
    """A read-only float64 view (one compiled signature of :func:`_loop` for every table)."""
    v = np.ascontiguousarray(a, dtype=np.float64).view()
    v.flags.writeable = False
    return v


_NO_TABLE = _readonly(np.zeros((2, 1, 4)))  # the table argument when the Python loop drives


# ---------------------------------------------------------------------------- the loop

def simulate(plant: Plant, controller: Controller, reference, options: SimOptions | None = None
             ) -> ClosedLoopResult:
    """Run one closed loop on the nonlinear plant.

    Everything between two controller samples (plant RK4 steps, the PI loop (20)-(22) at its
    own rate, the applied-input check, the per-step records) runs in one compiled call; Python
    is touched once per controller sample (the controller's ``step``, timed alone, and the
    checks of its command). A controller that declares an affine law (an attribute
    ``compiled_law`` with ``table``, ``lower``, ``upper``, ``saturate``, as
    :class:`hpea_analysis.control.linear_pd.AffineLaw`; force command space) runs the whole
    loop in one compiled call, its law timed alone inside it. Every compiled kernel is a
    module-level function whose machine code numba caches on disk.

    Parameters
    ----------
    plant : Plant
        The nonlinear plant; its ``params`` give the plant step, the stroke and the inner PI
        loop.
    controller : Controller
        Any object following :class:`~hpea_analysis.control.base.Controller` (its
        ``reset()`` is called first); build one by name with
        :func:`hpea_analysis.control.registry.build`.
    reference : Scenario, TabulatedReference or Reference
        The reference; sampled on ``plant.params.dt_plant``.
    options : SimOptions, optional

    Returns
    -------
    ClosedLoopResult

    Raises
    ------
    ScenarioError
        If the reference leaves the stroke ``|x_d| <= L_S/2``, or has content at or above the
        controller's Nyquist frequency ``1/(2 T_s)`` (V29,
        :func:`~hpea_analysis.sim.scenarios.check_bandwidth`).
    ParameterError
        If a period is not a whole multiple of the plant step or an option is invalid.
    """
    if not isinstance(plant, Plant):
        return simulate_plant(plant, controller, reference, options)
    options = options or SimOptions()
    if options.velocity not in ("state", "backward_difference"):
        raise ParameterError(f"velocity = {options.velocity!r}: must be 'state' or 'backward_difference'")
    p = plant.params
    dt = p.dt_plant
    ref = as_reference(reference, dt)
    check_in_stroke(ref, p)
    ctrl = controller
    # a scenario's sine or a CSV's content at or above the controller's Nyquist frequency is
    # refused here, for every caller (it was checked by `hpea simulate` only)
    check_bandwidth(reference, float(ctrl.Ts), f"{ctrl.name} controller")
    ctrl.reset()
    retries0 = ctrl.stats().qp_retries
    space = ctrl.command_space
    kind = space.kind
    if kind not in (KIND_VALVES, KIND_FORCE):
        raise ValueError(f"unknown controller kind {kind!r}")
    force = kind == KIND_FORCE
    lower = np.ascontiguousarray(space.lower, dtype=np.float64)
    upper = np.ascontiguousarray(space.upper, dtype=np.float64)
    n_ctrl = steps_of(ctrl.Ts, dt, f"{ctrl.name} sampling period Ts")
    Ts_pi = (p.Ts_pi if options.Ts_pi is None else options.Ts_pi) if force else float("nan")
    n_pi = steps_of(Ts_pi, dt, "Ts_pi") if force else 1
    pi = PressureController(p, Ts_pi if force else None)
    n_prev = int(ctrl.horizon) + 1
    has_rate = bool(space.has_rate_bounds)
    m = len(lower)
    rate_lower = np.ascontiguousarray(space.rate_lower if has_rate else np.zeros(m), dtype=np.float64)
    rate_upper = np.ascontiguousarray(space.rate_upper if has_rate else np.zeros(m), dtype=np.float64)

    N = ref.n_samples - 1
    if options.duration is not None:
        N = min(N, int(round(options.duration / dt)))
    if N < 1:
        raise ScenarioError(f"reference {ref.source!r}: nothing to simulate ({N} plant steps)")
    M = (N + n_ctrl - 1) // n_ctrl
    n_pi_samples = (N + n_pi - 1) // n_pi if force else 0

    if options.x0 is None:
        x = equilibrium_state(p, float(ref.rest_position))
    else:
        x = np.array(options.x0, dtype=float)  # copied: the loop updates x in place
        if x.shape != (8,) or not np.all(np.isfinite(x)):
            raise ParameterError(f"x0 = {options.x0!r}: expected 8 finite numbers")
    flows = np.zeros(4)

    # per-step records
    X = np.empty((N, 8))
    Fp = np.empty(N)
    U = np.empty((N, 5))
    Fpd_rec = np.full(N, np.nan)
    # per-controller-sample records
    t_ctrl = np.arange(M) * n_ctrl * dt
    calc_ns = np.zeros(M, dtype=np.int64)
    status: list[str] = []
    fallback: list[str] = []
    qp_status: list[str] = []
    iterations = np.full(M, -1, dtype=np.int64)
    solve_us = np.full(M, np.nan)
    cmd_raw = np.full((M, m), np.nan)
    cmd_app = np.full((M, m), np.nan)
    actions = np.zeros(M, dtype=np.int64)
    saturated = np.zeros(M, dtype=bool)
    qp_bv = np.full(M, np.nan)
    pi_ns = np.zeros(max(n_pi_samples, 1), dtype=np.int64)

    cnt = np.zeros(len(COUNTER_NAMES))
    budget_ns = ctrl.Ts * 1e9
    pi_budget_ns = Ts_pi * 1e9 if force else math.inf

    held = np.zeros(m)  # command held between controller samples (start: valves closed, no force)
    # the rate bounds (19) of the first move are measured from the controller's own previous
    # input (its u_init), not from the zero command held before the first sample
    prev_applied = np.array(ctrl.previous_input, dtype=float)
    u_plant = np.zeros(5)
    pvec, _, rk4 = plant.kernel_args
    cd, cp, as_printed, co = pi.laws.kernel_args
    h_pi = 0.5 * pi.Ts
    ts = np.zeros(2, dtype=np.int64)
    pi_st = pi.state
    F_e_max = float(p.F_e_max)
    completed, reason = True, ""
    law = getattr(ctrl, "compiled_law", None)
    if law is not None and force and m == 2:
        seg_status, k_done, j, q = _loop(
            0, N, True, n_ctrl, 0, float(ctrl.Ts), options.velocity == "backward_difference",
            ref.x_d, ref.v_d, ref.a_d, _readonly(law.table), law.lower, law.upper, law.saturate,
            has_rate, rate_lower, rate_upper, prev_applied, budget_ns, calc_ns, cmd_raw, cmd_app,
            actions, saturated, True, x, held, u_plant, n_pi, 0, h_pi, pi_st, cd, cp, as_printed,
            co, pvec, dt, rk4, F_e_max, flows, X, U, Fp, Fpd_rec, pi_ns, pi_budget_ns, cnt, ts)
        if seg_status == _SEG_LAW:
            raise ValueError(f"{ctrl.name}: non-finite command from the compiled law at "
                             f"t = {k_done * dt:g} s, state {x.tolist()}")
        status = ["n/a"] * j
        qp_status = [str(NO_INFO.qp_status)] * j
        fallback = [LOOP_HOLD if a == ACT_HELD else "" for a in actions[:j]]
    else:
        seg_status, k_done, j, q = _SEG_OK, 0, 0, 0
        applied = np.empty(m)
        x_prev_sample = float(x[0])
        perf = time.perf_counter_ns
        for k in range(0, N, n_ctrl):
            if options.velocity == "state" or j == 0:
                v_meas = float(x[1])
            else:
                v_meas = (float(x[0]) - x_prev_sample) / ctrl.Ts
            x_prev_sample = float(x[0])
            xd, vd, ad = ref.window(k, n_ctrl, n_prev)
            obs = Observation(t=k * dt, x_p=float(x[0]), v=v_meas, P_A=float(x[2]), P_B=float(x[3]),
                              F_p=plant.pneumatic_force(x), x_d=xd, v_d=vd, a_d=ad)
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
            info = getattr(cmd, "info", None) or NO_INFO
            qp_status.append(str(info.qp_status))
            if info.iterations is not None:
                iterations[j] = int(info.iterations)
            if info.solve_time_us is not None:
                solve_us[j] = float(info.solve_time_us)
            if info.max_bound_violation is not None:
                qp_bv[j] = float(info.max_bound_violation)
            saturated[j] = bool(info.saturated)
            prev_applied = applied.copy()
            held = applied.copy()
            cmd_app[j] = applied
            j += 1
            if not force:
                u_plant[:] = applied
            seg_status, k_done, _, q = _loop(
                k, min(k + n_ctrl, N), False, n_ctrl, j, float(ctrl.Ts), False, ref.x_d, ref.v_d,
                ref.a_d, _NO_TABLE, lower, upper, False, has_rate, rate_lower, rate_upper,
                prev_applied, budget_ns, calc_ns, cmd_raw, cmd_app, actions, saturated, force, x,
                held, u_plant, n_pi, q, h_pi, pi_st, cd, cp, as_printed, co, pvec, dt, rk4, F_e_max,
                flows, X, U, Fp, Fpd_rec, pi_ns, pi_budget_ns, cnt, ts)
            if seg_status != _SEG_OK:
                break
    if seg_status == _SEG_PLANT:
        completed, reason = False, f"t = {k_done * dt:g} s: {domain_error(x)}"
    elif seg_status == _SEG_PI_INPUT:
        raise ValueError(f"non-finite input to the pressure loop: F_pd={held[0]}, P_A={x[2]}, P_B={x[3]}")
    c = {n: (float(v) if n in FLOAT_COUNTERS else int(v)) for n, v in zip(COUNTER_NAMES, cnt)}
    c["n_ctrl_samples"] = j
    c["qp_retries"] = ctrl.stats().qp_retries - retries0
    c["n_pi_samples"] = q
    n = k_done
    return ClosedLoopResult(
        controller=ctrl.name, kind=kind, Ts=float(ctrl.Ts), Ts_pi=float(Ts_pi), dt_plant=dt,
        params=p, source=ref.source, labels=tuple(ref.labels), options=options.describe(),
        t=np.arange(n) * dt, x_d=ref.x_d[:n].copy(), v_d=ref.v_d[:n].copy(), a_d=ref.a_d[:n].copy(),
        segment=np.asarray(ref.segment[:n]).copy(), x_p=X[:n, 0].copy(), v=X[:n, 1].copy(),
        P_A=X[:n, 2].copy(), P_B=X[:n, 3].copy(), F_p=Fp[:n].copy(), F_e=U[:n, 4].copy(),
        u_v=U[:n, :4].copy(), F_pd=Fpd_rec[:n].copy(),
        t_ctrl=t_ctrl[:j], calc_ns=calc_ns[:j], status=tuple(status), fallback=tuple(fallback),
        qp_status=tuple(qp_status), iterations=iterations[:j], solve_time_us=solve_us[:j],
        cmd=cmd_raw[:j], cmd_applied=cmd_app[:j], loop_action=tuple(ACTIONS[a] for a in actions[:j]),
        saturated=saturated[:j], qp_bound_violation=qp_bv[:j], pi_calc_ns=pi_ns[:q], counters=c,
        air_mass_kg=flows.copy(), completed=completed, abort_reason=reason)


# ---------------------------------------------------------------------------- the common case

def run(controller, reference, params: Params = TABLE1, options: SimOptions | None = None,
        settings=None, **build_options) -> ClosedLoopResult:
    """The common case: ``simulate(Plant(params), build(controller, params, settings,
    **build_options), reference, options)``.

    ``controller`` is a registered name (:mod:`hpea_analysis.control.registry`; ``settings``
    an instance of its settings class, default Table 1) or a controller object (then no
    settings). The reference is checked against the stroke before any controller is built.
    """
    from hpea_analysis.control.registry import build

    plant = Plant(params)
    if isinstance(controller, str):
        check_in_stroke(as_reference(reference, params.dt_plant), params)
        controller = build(controller, params, settings, **build_options)
    elif settings is not None or build_options:
        raise ParameterError("settings given with a controller object")
    return simulate(plant, controller, reference, options)
