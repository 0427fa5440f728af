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

import math
import time
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from hpea_analysis.control.base import FALLBACK_NONE, KIND_FORCE, KIND_VALVES, CommandInfo, Controller, Observation
from hpea_analysis.control.pressure import PressureController
from hpea_analysis.params import TABLE1, ParameterError, Params
from hpea_analysis.model.plant import Plant, PlantError, equilibrium_state, inputs_in_bounds
from hpea_analysis.sim.result import ClosedLoopResult
from hpea_analysis.tolerances import RATE_TOL  # V8, re-used by the loop's rate check
from hpea_analysis.sim.scenarios import ScenarioError, as_reference

__all__ = ["SimOptions", "simulate", "run", "check_in_stroke", "LOOP_HOLD", "RATE_TOL"]

#: Fallback name used when the loop itself holds the previous command (unusable command).
LOOP_HOLD = "loop_hold"
_OK_STATUS = ("solved", "n/a")
_NO_INFO = CommandInfo()  # a command without figures


@dataclass(frozen=True)
class SimOptions:
    """Closed-loop settings (all picklable); nothing here is specific to one controller.

    Parameters
    ----------
    velocity : {"state", "backward_difference"}
        Velocity the controller sees: the plant state (default, as the paper's simulation) or
        the backward difference of the measured position over one controller period.
    Ts_pi : float, optional
        Inner PI period [s] for force controllers; default ``params.Ts_pi``.
    x0 : sequence of 8 floats, optional
        Initial plant state; default: at rest at the reference's rest position (a scenario's
        ``start``, a CSV's first x_d) with the pressures of (16).
    duration : float, optional
        Simulated time [s]; default the reference's length.
    """

    velocity: str = "state"
    Ts_pi: float | None = None
    x0: tuple | None = None
    duration: float | None = None

    def describe(self) -> dict[str, Any]:
        """JSON-able summary."""
        return {"velocity": self.velocity, "Ts_pi": self.Ts_pi,
                "x0": None if self.x0 is None else list(self.x0), "duration": self.duration}


def _steps_of(period: float, dt: float, what: str) -> int:
    r = period / dt
    n = int(round(r))
    if n < 1 or abs(r - n) > 1e-9:
        raise ParameterError(f"{what} = {period!r} s must be a whole multiple of dt_plant = {dt!r} s")
    return n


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


# ---------------------------------------------------------------------------- the loop

def simulate(plant: Plant, controller: Controller, reference, options: SimOptions | None = None
             ) -> ClosedLoopResult:
    """Run one closed loop on the nonlinear plant.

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
        If the reference leaves the stroke ``|x_d| <= L_S/2``.
    ParameterError
        If a period is not a whole multiple of the plant step or an option is invalid.
    """
    options = options or SimOptions()
    if options.velocity not in ("state", "backward_difference"):
        raise ParameterError(f"velocity = {options.velocity!r}: must be 'state' or 'backward_difference'")
    p = plant.params
    dt = p.dt_plant
    ref = as_reference(reference, dt)
    check_in_stroke(ref, p)
    ctrl = controller
    ctrl.reset()
    retries0 = ctrl.stats().qp_retries
    space = ctrl.command_space
    kind = space.kind
    if kind not in (KIND_VALVES, KIND_FORCE):
        raise ValueError(f"unknown controller kind {kind!r}")
    force = kind == KIND_FORCE
    lower, upper = space.lower, space.upper
    n_ctrl = _steps_of(ctrl.Ts, dt, f"{ctrl.name} sampling period Ts")
    Ts_pi = (p.Ts_pi if options.Ts_pi is None else options.Ts_pi) if force else float("nan")
    n_pi = _steps_of(Ts_pi, dt, "Ts_pi") if force else 0
    pi = PressureController(p, Ts_pi) if force else None
    n_prev = int(ctrl.horizon) + 1
    rate_bounds = (space.rate_lower, space.rate_upper) if space.has_rate_bounds else None

    N = ref.n_samples - 1
    if options.duration is not None:
        N = min(N, int(round(options.duration / dt)))
    if N < 1:
        raise ScenarioError(f"reference {ref.source!r}: nothing to simulate ({N} plant steps)")
    M = (N + n_ctrl - 1) // n_ctrl
    n_pi_samples = (N + n_pi - 1) // n_pi if force else 0
    m = len(lower)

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
    loop_action: list[str] = []
    saturated = np.zeros(M, dtype=bool)
    qp_bv = np.full(M, np.nan)
    pi_ns = np.zeros(n_pi_samples, dtype=np.int64)

    c = dict(solver_failures=0, fallbacks=0, controller_fallbacks=0, loop_holds=0,
             bound_violations=0, max_bound_excess=0.0, nonfinite_commands=0, budget_overruns=0,
             pi_budget_overruns=0, rate_violations=0, max_rate_excess=0.0,
             applied_out_of_bounds=0, n_ctrl_samples=0, n_pi_samples=0)
    budget_ns = ctrl.Ts * 1e9
    pi_budget_ns = Ts_pi * 1e9 if force else math.inf

    held = np.zeros(m)  # command held between controller samples (start: valves closed, no force)
    # the rate bounds (19) of the first move are measured from the controller's own previous
    # input (its u_init), not from the zero command held before the first sample
    prev_applied = np.array(ctrl.previous_input, dtype=float)
    u_plant = np.zeros(5)
    x_prev_sample = float(x[0])
    j = 0  # controller sample index
    q = 0  # PI sample index
    completed, reason = True, ""
    k_done = 0
    perf = time.perf_counter_ns
    for k in range(N):
        if k % n_ctrl == 0:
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
                c["budget_overruns"] += 1
            applied, action = _vet(cmd, kind, m, lower, upper, held, c, cmd_raw, j)
            status.append(str(getattr(cmd, "status", "missing")))
            fb = str(getattr(cmd, "fallback", FALLBACK_NONE) or "")
            if action == "held":
                fb = fb or LOOP_HOLD
                c["loop_holds"] += 1
            fallback.append(fb)
            if status[-1] not in _OK_STATUS:
                c["solver_failures"] += 1
            if getattr(cmd, "fallback", FALLBACK_NONE):
                c["controller_fallbacks"] += 1
            if fb:
                c["fallbacks"] += 1
            info = getattr(cmd, "info", None) or _NO_INFO
            qp_status.append(str(info.qp_status))
            if info.iterations is not None:
                iterations[j] = int(info.iterations)
            if info.solve_time_us is not None:
                solve_us[j] = float(info.solve_time_us)
            if info.max_bound_violation is not None:
                qp_bv[j] = float(info.max_bound_violation)
            saturated[j] = bool(info.saturated)
            loop_action.append(action)
            if rate_bounds is not None:
                ex = _excess(applied - prev_applied, rate_bounds[0], rate_bounds[1])
                c["max_rate_excess"] = max(c["max_rate_excess"], ex)
                if ex > RATE_TOL:
                    c["rate_violations"] += 1
            prev_applied = applied
            held = applied
            cmd_app[j] = applied
            j += 1
            if not force:
                u_plant = applied.copy()
        if force and k % n_pi == 0:
            t0 = perf()
            uv = pi.step(float(held[0]), float(x[2]), float(x[3]))
            t1 = perf()
            pi_ns[q] = t1 - t0
            if t1 - t0 > pi_budget_ns:
                c["pi_budget_overruns"] += 1
            q += 1
            u_plant = np.array([uv[0], uv[1], uv[2], uv[3], held[1]])
        if k % n_ctrl == 0 or (force and k % n_pi == 0):
            if not inputs_in_bounds(u_plant, p.F_e_max):
                c["applied_out_of_bounds"] += 1
                u_plant = np.nan_to_num(u_plant, nan=0.0)
                u_plant[:4] = np.clip(u_plant[:4], 0.0, 1.0)
                u_plant[4] = min(p.F_e_max, max(-p.F_e_max, u_plant[4]))
        X[k] = x
        U[k] = u_plant
        if force:
            Fpd_rec[k] = held[0]
        Fp[k] = plant.pneumatic_force(x)
        try:
            x = plant.advance_into(x, u_plant, x, flows)  # u_plant vetted above
        except PlantError as exc:
            completed, reason = False, f"t = {(k + 1) * dt:g} s: {exc}"
            k_done = k + 1
            break
        k_done = k + 1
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
        cmd=cmd_raw[:j], cmd_applied=cmd_app[:j], loop_action=tuple(loop_action),
        saturated=saturated[:j], qp_bound_violation=qp_bv[:j], pi_calc_ns=pi_ns[:q], counters=c,
        air_mass_kg=flows.copy(), completed=completed, abort_reason=reason)


@numba.njit(cache=True, nogil=True)
def _excess(u, lower, upper):  # pragma: no cover
    """Largest excess of ``u`` beyond ``[lower, upper]`` (0 when within; NaN entries give 0,
    so check finiteness first)."""
    e = 0.0
    for i in range(u.shape[0]):
        e = max(e, u[i] - upper[i], lower[i] - u[i])
    return e


@numba.njit(cache=True, nogil=True)
def _all_finite(u):  # pragma: no cover
    for i in range(u.shape[0]):
        if not math.isfinite(u[i]):
            return False
    return True


def _vet(cmd, kind, m, lower, upper, held, c, cmd_raw, j):
    """Check a command: usable (finite, right kind and shape) and within bounds.

    Returns the command to apply and the loop's action: "" (as returned), "clipped" (a bound
    was exceeded: counted, projected onto the bound) or "held" (unusable: previous command)."""
    u = getattr(cmd, "u", None)
    try:
        u = np.asarray(u, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        u = None
    if (u is None or u.shape != (m,) or getattr(cmd, "kind", kind) != kind
            or not _all_finite(u)):
        c["nonfinite_commands"] += 1
        if u is not None and u.shape == (m,):
            cmd_raw[j] = u
        return held.copy(), "held"
    cmd_raw[j] = u
    excess = _excess(u, lower, upper)
    if excess > 0.0:
        c["bound_violations"] += 1
        c["max_bound_excess"] = max(c["max_bound_excess"], excess)
        return np.clip(u, lower, upper), "clipped"
    return u.copy(), ""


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
