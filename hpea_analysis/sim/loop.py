"""The multi-rate closed loop: nonlinear plant, controller, inner pressure loop -> ClosedLoopResult.

:func:`simulate` is a pure function of (parameters, reference, controller name or object,
options): it builds and resets the controller, runs the loop and returns a picklable
:class:`ClosedLoopResult`. Rates and holds:

* the plant (:class:`~hpea_analysis.model.plant.Plant`, RK4 with stick-slip) advances one step of
  ``params.dt_plant`` (0.5 ms, Table 1) at a time; the applied input is held in between;
* the controller runs every ``controller.Ts`` (10 ms for the MPCs, 1 ms for the linear one,
  Table 2) and its command is held (zero-order hold) until its next sample;
* for ``kind == "force"`` controllers (MPC2, MPC3, linear), the inner PI pressure loop
  (20)-(22) runs every ``params.Ts_pi`` (1 ms, our choice, see the sensitivity section) on the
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
* every command component outside its bound (``bound_violations``: valves in [0, 1],
  |F_e| <= F_e_max, F_p,d in [F_p_min, F_p_max]); the loop then projects it onto the bound so
  the *applied* input is always in bounds, and the excess is recorded;
* non-finite or wrongly shaped commands (``nonfinite_commands``; the previous command is held);
* for MPC2 the change of the applied command between samples against (19)'s Delta-u bounds
  (``rate_violations``, V8);
* the applied plant input (finite and within bounds) before every plant step
  (``applied_out_of_bounds``, which must be 0).

Recorded per plant step (t_k = k dt_plant, k = 0..N-1): reference, plant state at t_k,
pneumatic force (3), and the input applied over [t_k, t_k + dt_plant).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numba
import numpy as np

from hpea_analysis.control.base import FALLBACK_NONE, Observation
from hpea_analysis.control.pressure import PressureController
from hpea_analysis.params import HPEAInputError, ParameterError, Params, load_params, params_hash
from hpea_analysis.model.plant import Plant, PlantError, equilibrium_state, inputs_in_bounds
from hpea_analysis.sim.scenarios import (Scenario, ScenarioError, as_reference, load_reference_csv, load_scenario,
                        paper_scenario)

__all__ = ["SimOptions", "ClosedLoopResult", "simulate", "make_controller",
                      "CONTROLLER_NAMES", "cli_simulate", "timeseries_columns", "write_timeseries_csv",
           "LOOP_HOLD", "RATE_TOL", "GOLDEN_SIGNALS", "GOLDEN_DIR", "golden_scenario",
           "golden_compare"]

CONTROLLER_NAMES = ("mpc1", "mpc2", "mpc3", "linear")

#: Fallback name used when the loop itself holds the previous command (unusable command).
LOOP_HOLD = "loop_hold"
#: V8 tolerance on the rate bounds of (19) [N]: the QP's own accuracy (VERIFICATION.md V8).
RATE_TOL = 1e-6
_OK_STATUS = ("solved", "n/a")


@dataclass(frozen=True)
class SimOptions:
    """Closed-loop settings (all picklable).

    Parameters
    ----------
    velocity : {"state", "backward_difference"}
        Velocity the controller sees: the plant state (default, as the paper's simulation) or
        the backward difference of the measured position over one controller period.
    Ts_pi : float, optional
        Inner PI period [s] for force controllers; default ``params.Ts_pi``.
    Ts : float, optional
        Controller period [s] for the linear controller; default ``params.Ts_linear``.
        (An MPC's period is set through ``controller_settings``.)
    controller_settings : mapping
        Keyword settings passed to ``build_mpc(name, params, model=..., **settings)`` or to
        :class:`~hpea_analysis.control.linear_pd.LinearPD`.
    mpc_model : LinearModel, optional
        A custom prediction model for an MPC (e.g. Appendix A's printed matrices).
    x0 : sequence of 8 floats, optional
        Initial plant state; default: at rest at the reference's rest position (a scenario's
        ``start``, a CSV's first x_d) with the pressures of (16).
    duration : float, optional
        Simulated time [s]; default the reference's length.
    """

    velocity: str = "state"
    Ts_pi: float | None = None
    Ts: float | None = None
    controller_settings: Mapping[str, Any] = field(default_factory=dict)
    mpc_model: Any = None
    x0: tuple | None = None
    duration: float | None = None

    def describe(self) -> dict[str, Any]:
        """JSON-able summary."""
        return {"velocity": self.velocity, "Ts_pi": self.Ts_pi, "Ts": self.Ts,
                "controller_settings": {k: _jsonable_setting(v) for k, v in
                                        dict(self.controller_settings).items()},
                "mpc_model": None if self.mpc_model is None else getattr(self.mpc_model, "name", "custom"),
                "x0": None if self.x0 is None else list(self.x0), "duration": self.duration}


def _jsonable_setting(v):
    if isinstance(v, (bool, int, float, str)) or v is None:
        return v
    if isinstance(v, (list, tuple)):
        return [_jsonable_setting(x) for x in v]
    return repr(v)


@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """One closed-loop run (arrays in SI; see the module docstring for what is recorded).

    Per plant step (length N): ``t``, ``x_d``, ``v_d``, ``a_d``, ``segment``, ``x_p``, ``v``,
    ``P_A``, ``P_B``, ``F_p``, ``F_e`` (applied), ``u_v`` (N, 4) (applied), ``F_pd`` (held
    desired pneumatic force; NaN for MPC1).

    Per controller sample (length M): ``t_ctrl``, ``calc_ns`` (wall-clock time of the call),
    ``status``, ``fallback``, ``qp_status``, ``iterations`` (-1 when not reported),
    ``solve_time_us`` (solver-reported, NaN when not reported), ``cmd`` (as returned, NaN rows
    when unusable), ``cmd_applied`` (after the loop's checks), ``loop_action`` ("", "clipped",
    "held"), ``saturated`` (controller-reported saturation of its law), ``qp_bound_violation``.

    Per PI sample: ``pi_calc_ns``.

    ``counters``: solver_failures, fallbacks, controller_fallbacks, loop_holds,
    bound_violations, max_bound_excess, nonfinite_commands, budget_overruns, pi_budget_overruns,
    rate_violations, max_rate_excess, applied_out_of_bounds, n_ctrl_samples, n_pi_samples.
    """

    controller: str
    kind: str
    Ts: float
    Ts_pi: float
    dt_plant: float
    params: Params
    source: str
    labels: tuple
    options: dict
    t: np.ndarray
    x_d: np.ndarray
    v_d: np.ndarray
    a_d: np.ndarray
    segment: np.ndarray
    x_p: np.ndarray
    v: np.ndarray
    P_A: np.ndarray
    P_B: np.ndarray
    F_p: np.ndarray
    F_e: np.ndarray
    u_v: np.ndarray
    F_pd: np.ndarray
    t_ctrl: np.ndarray
    calc_ns: np.ndarray
    status: tuple
    fallback: tuple
    qp_status: tuple
    iterations: np.ndarray
    solve_time_us: np.ndarray
    cmd: np.ndarray
    cmd_applied: np.ndarray
    loop_action: tuple
    saturated: np.ndarray
    qp_bound_violation: np.ndarray
    pi_calc_ns: np.ndarray
    counters: dict
    air_mass_kg: np.ndarray
    completed: bool = True
    abort_reason: str = ""

    @property
    def n_steps(self) -> int:
        return len(self.t)

    @property
    def duration(self) -> float:
        return self.n_steps * self.dt_plant

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-step arrays by name (for golden files and CSV)."""
        return {k: getattr(self, k) for k in ("t", "x_d", "v_d", "a_d", "x_p", "v", "P_A", "P_B",
                                              "F_p", "F_e", "u_v", "F_pd")}


# ---------------------------------------------------------------------------- controllers

def make_controller(name: str, params: Params, options: SimOptions | None = None):
    """Build a controller by name: ``"linear"`` (26)-(27) or ``"mpc1"``/``"mpc2"``/``"mpc3"``
    (``hpea_analysis.control.mpc.build_mpc``), with ``options.controller_settings``."""
    options = options or SimOptions()
    settings = dict(options.controller_settings)
    if name == "linear":
        from hpea_analysis.control.linear_pd import LinearPD

        if options.mpc_model is not None:
            raise ParameterError("a custom MPC model was given for the linear controller")
        return LinearPD(params, Ts=options.Ts, **settings)
    if name in ("mpc1", "mpc2", "mpc3"):
        from hpea_analysis.control.mpc import build_mpc

        return build_mpc(name, params, model=options.mpc_model, **settings)
    raise ParameterError(f"controller = {name!r}: must be one of {list(CONTROLLER_NAMES)}")


def _bounds(kind: str, p: Params):
    """Hard bounds of a command: valves [0, 1] and |F_e| <= F_e_max; F_p,d in [F_p_min, F_p_max]."""
    if kind == "valves":
        return (np.array([0.0, 0.0, 0.0, 0.0, -p.F_e_max]),
                np.array([1.0, 1.0, 1.0, 1.0, p.F_e_max]))
    if kind == "force":
        return np.array([p.F_p_min, -p.F_e_max]), np.array([p.F_p_max, p.F_e_max])
    raise ValueError(f"unknown controller kind {kind!r}")


def _steps_of(period: float, dt: float, what: str) -> int:
    r = period / dt
    n = int(round(r))
    if n < 1 or abs(r - n) > 1e-9:
        raise ParameterError(f"{what} = {period!r} s must be a whole multiple of dt_plant = {dt!r} s")
    return n


# ---------------------------------------------------------------------------- the loop

def simulate(params: Params, scenario_or_reference, controller, options: SimOptions | None = None
             ) -> ClosedLoopResult:
    """Run one closed loop on the nonlinear plant.

    Parameters
    ----------
    params : Params
        Plant and controller parameters (Table 1 by default elsewhere).
    scenario_or_reference : Scenario, TabulatedReference or Reference
        The reference; sampled on ``params.dt_plant``.
    controller : str or Controller
        ``"mpc1"``, ``"mpc2"``, ``"mpc3"``, ``"linear"``, or a controller object (its
        ``reset()`` is called first).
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
    p = params
    dt = p.dt_plant
    ref = as_reference(scenario_or_reference, dt)
    half = 0.5 * p.L_S
    xmax = ref.max_abs_position()
    if xmax > half:
        i = int(np.argmax(np.abs(ref.x_d)))
        raise ScenarioError(f"reference {ref.source!r}: x_d = {ref.x_d[i]:g} m at t = {i * dt:g} s "
                            f"is outside the stroke +/-{half:g} m")
    ctrl = make_controller(controller, p, options) if isinstance(controller, str) else controller
    ctrl.reset()
    _session = getattr(ctrl, "session", None)  # an MPC's guarded QP (counts its retries)
    retries0 = _session.counts.get("retries", 0) if _session is not None else 0
    kind = ctrl.kind
    lower, upper = _bounds(kind, p)
    n_ctrl = _steps_of(ctrl.Ts, dt, f"{ctrl.name} sampling period Ts")
    Ts_pi = (p.Ts_pi if options.Ts_pi is None else options.Ts_pi) if kind == "force" else float("nan")
    n_pi = _steps_of(Ts_pi, dt, "Ts_pi") if kind == "force" else 0
    pi = PressureController(p, Ts_pi) if kind == "force" else None
    n_prev = int(ctrl.horizon) + 1
    rate_bounds = None
    if ctrl.name == "mpc2":
        rate_bounds = (np.asarray(p.du_min_mpc2, float), np.asarray(p.du_max_mpc2, float))

    N = ref.n_samples - 1
    if options.duration is not None:
        N = min(N, int(round(options.duration / dt)))
    if N < 1:
        raise ScenarioError(f"reference {ref.source!r}: nothing to simulate ({N} plant steps)")
    M = (N + n_ctrl - 1) // n_ctrl
    n_pi_samples = (N + n_pi - 1) // n_pi if kind == "force" else 0
    m = len(lower)

    if options.x0 is None:
        x = equilibrium_state(p, float(ref.rest_position))
    else:
        x = np.array(options.x0, dtype=float)  # copied: the loop updates x in place
        if x.shape != (8,) or not np.all(np.isfinite(x)):
            raise ParameterError(f"x0 = {options.x0!r}: expected 8 finite numbers")
    plant = Plant(p)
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
    pi_budget_ns = Ts_pi * 1e9 if kind == "force" else math.inf

    held = np.zeros(m)  # command held between controller samples (start: valves closed, no force)
    # the rate bounds (19) of the first move are measured from the controller's own previous
    # input (its u_init), not from the zero command held before the first sample
    prev_applied = np.array(getattr(ctrl, "previous_input", held), dtype=float)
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
            info = getattr(cmd, "info", None) or {}
            qp_status.append(str(info.get("qp_status", "")))
            if "iterations" in info and info["iterations"] is not None:
                iterations[j] = int(info["iterations"])
            if "solve_time_us" in info and info["solve_time_us"] is not None:
                solve_us[j] = float(info["solve_time_us"])
            if "max_bound_violation" in info and info["max_bound_violation"] is not None:
                qp_bv[j] = float(info["max_bound_violation"])
            saturated[j] = bool(info.get("saturated", False))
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
            if kind == "valves":
                u_plant = applied.copy()
        if kind == "force" and k % n_pi == 0:
            t0 = perf()
            uv = pi.step(float(held[0]), float(x[2]), float(x[3]))
            t1 = perf()
            pi_ns[q] = t1 - t0
            if t1 - t0 > pi_budget_ns:
                c["pi_budget_overruns"] += 1
            q += 1
            u_plant = np.array([uv[0], uv[1], uv[2], uv[3], held[1]])
        if k % n_ctrl == 0 or (kind == "force" and k % n_pi == 0):
            if not inputs_in_bounds(u_plant, p.F_e_max):
                c["applied_out_of_bounds"] += 1
                u_plant = np.nan_to_num(u_plant, nan=0.0)
                u_plant[:4] = np.clip(u_plant[:4], 0.0, 1.0)
                u_plant[4] = min(p.F_e_max, max(-p.F_e_max, u_plant[4]))
        X[k] = x
        U[k] = u_plant
        if kind == "force":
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
    c["qp_retries"] = (_session.counts.get("retries", 0) - retries0
                                 if _session is not None else 0)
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


# ---------------------------------------------------------------------------- golden runs

#: Signals stored in a golden file (per plant step) and compared by :func:`golden_compare`.
GOLDEN_SIGNALS = ("x_p", "v", "P_A", "P_B", "F_p", "F_e", "u_v", "F_pd")
GOLDEN_DIR = Path(__file__).resolve().parents[1] / "data" / "golden"


def golden_scenario() -> Scenario:
    """The short reference of the golden runs (V23): rest, a 20 mm step, a 2 Hz sine; 0.6 s."""
    from hpea_analysis.sim.scenarios import Segment

    return Scenario((Segment("hold", 0.05, label="rest"), Segment("step", 0.3, to=0.02, label="step"),
                     Segment("sine", 0.25, amplitude=0.015, frequency=2.0, label="sine 2 Hz")),
                    0.0, "golden", "short closed-loop regression run (V23)")


def golden_compare(result: ClosedLoopResult, data: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Compare a run with a stored golden file.

    ``data`` holds each signal of :data:`GOLDEN_SIGNALS` and its absolute tolerance
    ``tol_<signal>`` (written by ``tests/make_golden.py`` from the measured solver-accuracy
    spread). Returns per signal the largest deviation, the tolerance and their ratio, and
    ``passed`` (every ratio <= 1 and the lengths equal)."""
    out: dict[str, Any] = {"signals": {}, "passed": True}
    for name in GOLDEN_SIGNALS:
        ref = np.asarray(data[name], dtype=float)
        got = np.asarray(getattr(result, name), dtype=float)
        tol = float(np.asarray(data[f"tol_{name}"]))
        if ref.shape != got.shape:
            out["signals"][name] = {"max_abs_diff": float("inf"), "tol": tol, "ratio": float("inf"),
                                    "shape": [list(ref.shape), list(got.shape)]}
            out["passed"] = False
            continue
        both_nan = np.isnan(ref) & np.isnan(got)
        diff = np.where(both_nan, 0.0, np.abs(ref - got))
        dmax = float(np.max(diff)) if diff.size else 0.0
        if not np.isfinite(dmax):
            dmax = float("inf")
        ratio = dmax / tol if tol > 0 else (0.0 if dmax == 0 else float("inf"))
        out["signals"][name] = {"max_abs_diff": dmax, "tol": tol, "ratio": ratio}
        if not ratio <= 1.0:
            out["passed"] = False
    out["worst_ratio"] = max(v["ratio"] for v in out["signals"].values())
    return out


# ---------------------------------------------------------------------------- output files

def timeseries_columns(r: ClosedLoopResult) -> tuple[list[str], np.ndarray]:
    """Per-step columns with their units (for CSV): names and an (N, 13) array."""
    names = ["t_s", "x_d_m", "x_p_m", "v_mps", "P_A_Pa", "P_B_Pa", "F_p_N", "F_e_N",
             "u_v1", "u_v2", "u_v3", "u_v4", "F_pd_N"]
    data = np.column_stack([r.t, r.x_d, r.x_p, r.v, r.P_A, r.P_B, r.F_p, r.F_e, r.u_v, r.F_pd])
    return names, data


def write_timeseries_csv(r: ClosedLoopResult, path: Path) -> None:
    names, data = timeseries_columns(r)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for row in data:
        w.writerow([repr(float(v)) for v in row])
    Path(path).write_text(buf.getvalue(), encoding="utf-8")


# ---------------------------------------------------------------------------- CLI

class OutputPathError(HPEAInputError):
    """An output path cannot be written (missing folder, is a folder)."""


def _check_out(path: Path, what: str):
    path = Path(path)
    if path.exists() and path.is_dir():
        raise OutputPathError(f"{what} {str(path)!r} is a folder, expected a file path")
    if not path.parent.exists() or not path.parent.is_dir():
        raise OutputPathError(f"{what} {str(path)!r}: folder {str(path.parent)!r} does not exist")


def cli_simulate(args: argparse.Namespace) -> int:
    """``hpea simulate``: validate every input, run one closed loop, write result.json (+ CSV).

    All inputs (parameters, scenario or reference, output paths) are validated before the run;
    an invalid one raises an :class:`HPEAInputError` (exit 2) and nothing is written.
    """
    from hpea_analysis.analysis.metrics import summary, timing_counts

    params = load_params(getattr(args, "params", None))
    if getattr(args, "reference", None) is not None:
        source = load_reference_csv(args.reference)
    elif getattr(args, "scenario", None) is not None:
        source = load_scenario(args.scenario)
    else:
        source = paper_scenario()
    _check_out(args.out, "--out")
    if getattr(args, "timeseries", None) is not None:
        _check_out(args.timeseries, "--timeseries")
    ref = as_reference(source, params.dt_plant)
    half = 0.5 * params.L_S
    if ref.max_abs_position() > half:
        i = int(np.argmax(np.abs(ref.x_d)))
        raise ScenarioError(f"reference {ref.source!r}: x_d = {ref.x_d[i]:g} m at "
                            f"t = {i * params.dt_plant:g} s is outside the stroke +/-{half:g} m")
    result = simulate(params, ref, args.controller, SimOptions())
    out = summary(result)
    out.update(timing_counts(result))
    out["params_hash"] = params_hash(params)
    out["reference"] = ref.source
    text = json.dumps(_json_clean(out), indent=2, sort_keys=True, allow_nan=False) + "\n"
    if getattr(args, "timeseries", None) is not None:
        write_timeseries_csv(result, args.timeseries)
    Path(args.out).write_text(text, encoding="utf-8")
    print(f"{result.controller}: RMSE {out['rmse_mm']:.2f} mm, mean|F_p| {out['mean_abs_fp_N']:.2f} N, "
          f"mean|F_e| {out['mean_abs_fe_N']:.2f} N, calc avg {out['calc_avg_ms']:.4f} ms, "
          f"max {out['calc_max_ms']:.4f} ms (first call {out['calc_first_ms']:.4f} ms, max of the "
          f"rest {out['calc_max_warm_ms']:.4f} ms) -> {args.out}")
    return 0 if result.completed else 1


def _json_clean(o):
    if isinstance(o, dict):
        return {str(k): _json_clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_json_clean(v) for v in o]
    if isinstance(o, (np.floating, float)):
        f = float(o)
        return f if math.isfinite(f) else str(f)
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return o
