"""An achievable reference for position tracking: optimised open-loop inputs, replayed.

With the whole reference known in advance, a trajectory optimisation (CasADi + IPOPT,
multiple shooting on RK4 of the plant (1)-(9)) chooses the valve commands ``u_v1..u_v4`` in
[0, 1] and ``F_e`` in ``[-F_e_max, F_e_max]``, piecewise constant on a control grid. The
sequence is then *replayed* on the suite's numeric plant (:class:`~hpea_analysis.model.plant.Plant`:
RK4 at ``dt_plant``, Karnopp stick-slip, inelastic end stops) and the replayed RMSE is the
figure reported: an input sequence applied to the plant is a tracking the plant can do, so the
figure is an upper bound on the best any controller can reach (the certified lower bound is
:mod:`hpea_analysis.analysis.limits`).

The optimiser runs over receding windows (``window_s`` long, ``commit_s`` of it kept), each
started from the plant's replayed state, so the optimiser's smoothed model never drifts from
the plant by more than one window's open-loop run. The search is seeded by controllers'
closed-loop runs (``warm_start``, default MPC3, MPC2 and linear): the best run's applied
inputs give the initial guesses, are kept in a window when they replay better over it, and
are the result when the optimised sequence replays worse, so the figure is never worse than
any seed's (``Achievable.source`` says which). The CasADi right-hand side is converted
from the expressions of :mod:`hpea_analysis.model.symbolic` (the same ones the numba kernels are
generated from); see docs/design.md, "Achievable reference", for the choices and figures.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import casadi as ca
import numpy as np
import sympy as sp

from hpea_analysis.model import symbolic as S
from hpea_analysis.model.codegen import FLOW_SYMBOLS, plant_rhs_of_flows
from hpea_analysis.model.plant import N_INPUTS, N_STATES, Plant, equilibrium_state
from hpea_analysis.params import TABLE1, Params, check_period
from hpea_analysis.sim.loop import check_in_stroke
from hpea_analysis.sim.scenarios import Reference, Scenario

__all__ = ["achievable", "Achievable", "casadi_rhs", "to_casadi", "cli_achievable", "seed_inputs",
           "DEFAULT_CONTROL_DT", "DEFAULT_WARM_START", "HESSIANS", "FRICTION_V_EPS", "FLOW_SQRT_EPS", "RATE_WEIGHT"]

#: Control grid [s]: the MPC sampling period T_s of Table 2 (hpea_analysis.control.settings).
DEFAULT_CONTROL_DT = 0.01
#: Velocity scale [m/s] of the smoothed Coulomb friction, sign(v) -> tanh(v / FRICTION_V_EPS).
FRICTION_V_EPS = 5e-3
#: sqrt(s) -> sqrt(s + eps^2) - eps in the unchoked flow (6) (bounded slope at P_d = P_u).
FLOW_SQRT_EPS = 1e-3
#: Step [s] of the optimiser's RK4 inside a control interval (the plant's is dt_plant): 2.5 ms
#: keeps the spool lag (8), tau_v = 1.5 ms, inside RK4's stability region (h / tau_v < 2.78).
OPT_STEP = 2.5e-3
#: Weight of the input-rate regulariser, per control interval, against the mean squared
#: position error [mm^2] (valve commands in [0, 1], F_e in units of FORCE_UNIT).
RATE_WEIGHT = 1e-3
#: Scale of F_e in the NLP [N].
FORCE_UNIT = 10.0
#: Scales of the NLP states [x_p m, v m/s, P_A Pa, P_B Pa, z_1..z_4]: mm, 0.1 m/s, bar, 1.
STATE_SCALE = np.array([1e-3, 0.1, 1e5, 1e5, 1.0, 1.0, 1.0, 1.0])
INPUT_SCALE = np.array([1.0, 1.0, 1.0, 1.0, FORCE_UNIT])
#: Controllers whose closed-loop runs seed the search: the paper's MPCs with a force command
#: and the linear controller (26)-(27) (MPC1, valve commands, is 5-10x slower to run and was
#: never the best on the suite's scenarios).
DEFAULT_WARM_START = ("mpc3", "mpc2", "linear")
#: IPOPT's Hessian of the Lagrangian (see _WindowNLP).
HESSIANS = ("limited-memory", "gauss-newton", "exact")


# ---------------------------------------------------------------------------- sympy -> casadi

_UNARY = {sp.Abs: ca.fabs, sp.sign: ca.sign, sp.tanh: ca.tanh, sp.exp: ca.exp, sp.log: ca.log,
          sp.sin: ca.sin, sp.cos: ca.cos}
_RELATIONS = {sp.Eq: lambda a, b: a == b, sp.Ne: lambda a, b: a != b,
              sp.StrictLessThan: lambda a, b: a < b, sp.LessThan: lambda a, b: a <= b,
              sp.StrictGreaterThan: lambda a, b: a > b, sp.GreaterThan: lambda a, b: a >= b}


def to_casadi(expr, names: dict):
    """A sympy expression as a CasADi expression, symbols mapped by ``names``.

    Walks the tree (shared subtrees converted once): arithmetic, powers, the functions of
    (2)-(7) (Abs, sign, tanh, Max, Min), relations and Piecewise (nested ``if_else``).

    Raises
    ------
    TypeError
        For a node with no CasADi counterpart (the model grew a function: add it here).
    """
    memo: dict = {}

    def conv(e):
        if e in memo:
            return memo[e]
        if e.is_Symbol:
            out = names[e]
        elif e is sp.true:
            out = 1.0
        elif e is sp.false:
            out = 0.0
        elif e.is_Number:
            out = float(e)
        elif e.is_Add:
            out = conv(e.args[0])
            for a in e.args[1:]:
                out = out + conv(a)
        elif e.is_Mul:
            out = conv(e.args[0])
            for a in e.args[1:]:
                out = out * conv(a)
        elif e.is_Pow:
            b, x = e.args
            if x == sp.Rational(1, 2):
                out = ca.sqrt(conv(b))
            elif x == -1:
                out = 1.0 / conv(b)
            elif x.is_Integer:
                out = ca.constpow(conv(b), int(x))
            else:
                out = conv(b) ** conv(x)
        elif type(e) in _UNARY:
            out = _UNARY[type(e)](conv(e.args[0]))
        elif isinstance(e, (sp.Max, sp.Min)):
            f = ca.fmax if isinstance(e, sp.Max) else ca.fmin
            out = conv(e.args[0])
            for a in e.args[1:]:
                out = f(out, conv(a))
        elif type(e) in _RELATIONS:
            out = _RELATIONS[type(e)](conv(e.args[0]), conv(e.args[1]))
        elif isinstance(e, sp.And):
            out = conv(e.args[0])
            for a in e.args[1:]:
                out = ca.logic_and(out, conv(a))
        elif isinstance(e, sp.Or):
            out = conv(e.args[0])
            for a in e.args[1:]:
                out = ca.logic_or(out, conv(a))
        elif isinstance(e, sp.Not):
            out = ca.logic_not(conv(e.args[0]))
        elif isinstance(e, sp.Piecewise):
            out = None
            for value, cond in reversed(e.args):
                v = conv(value)
                out = v if (out is None and cond is sp.true) else ca.if_else(conv(cond), v, 0.0 if out is None else out)
        else:
            raise TypeError(f"no CasADi counterpart for {type(e).__name__}: {e}")
        memo[e] = out
        return out

    return conv(sp.sympify(expr))


def _smooth_flow_sqrt(expr, eps: float):
    """``sqrt(Max(0, s))`` of the unchoked flow (6) -> ``sqrt(Max(0, s) + eps^2) - eps``."""
    def is_target(e):
        return e.is_Pow and e.exp == sp.Rational(1, 2) and isinstance(e.base, sp.Max)

    return expr.replace(is_target, lambda e: sp.sqrt(e.base + eps ** 2) - eps)


def smoothed_friction(v_eps: float = FRICTION_V_EPS):
    """The slip branch of friction (2) with ``sign(v) -> tanh(v / v_eps)`` (no stick)."""
    slip = S.friction().args[-1][0]  # (-F_kf sign(v) - C_v v, True)
    return slip.replace(sp.sign, lambda a: sp.tanh(a / v_eps))


def _forward_flows():
    """The valve flows (6)-(7) in their nominal directions only (supply -> A, A -> atmosphere,
    supply -> B, B -> atmosphere): :func:`symbolic.mass_flow`, which is zero when the
    downstream pressure is the higher (unchoked branch, Max(0, .))."""
    Ps, Pa, area = S.P["P_s"], S.P["P_atm"], S.orifice_area
    return (S.mass_flow(area(S.z[0]), Ps, S.P_A), S.mass_flow(area(S.z[1]), S.P_A, Pa),
            S.mass_flow(area(S.z[2]), Ps, S.P_B), S.mass_flow(area(S.z[3]), S.P_B, Pa))


def casadi_rhs(params: Params = TABLE1, *, friction: str = "given", flows: str = "exact",
               v_eps: float = FRICTION_V_EPS, flow_eps: float | None = None) -> ca.Function:
    """dx/dt of the plant (1), (3)-(9) as a CasADi ``Function``, from :func:`symbolic.plant_rhs`.

    Parameters
    ----------
    friction : {"given", "smooth"}
        ``"given"``: ``f(x, u, F_f)`` with the friction force an input, as the generated
        numba ``rhs``; ``"smooth"``: ``f(x, u)`` with :func:`smoothed_friction`.
    flows : {"exact", "forward"}
        ``"exact"``: the plant's signed flows (:func:`symbolic.orifice_flow`); ``"forward"``:
        :func:`_forward_flows` (no reverse flow; fewer branches for the optimiser).
    flow_eps : float, optional
        If given, the unchoked flow's square root is smoothed (:func:`_smooth_flow_sqrt`).
    """
    if friction == "given":
        F_f_expr = S.F_f
    elif friction == "smooth":
        F_f_expr = smoothed_friction(v_eps)
    else:
        raise ValueError(f"friction = {friction!r}: expected 'given' or 'smooth'")
    if flows == "exact":
        expr = S.plant_rhs(F_f_expr)
    elif flows == "forward":
        of_flows = plant_rhs_of_flows()  # checks that the rhs is (4)-(5) of the valve flows
        expr = of_flows.xreplace(dict(zip(FLOW_SYMBOLS, _forward_flows()))).xreplace({S.F_f: F_f_expr})
    else:
        raise ValueError(f"flows = {flows!r}: expected 'exact' or 'forward'")
    if flow_eps is not None:
        expr = _smooth_flow_sqrt(expr, flow_eps)
    expr = expr.xreplace(S.param_subs(params))
    x = ca.SX.sym("x", N_STATES)
    u = ca.SX.sym("u", N_INPUTS)
    F_f = ca.SX.sym("F_f")
    names = {s: x[i] for i, s in enumerate(S.STATES)}
    names.update({s: u[i] for i, s in enumerate(S.INPUTS)})
    names[S.F_f] = F_f
    out = ca.vertcat(*[to_casadi(e, names) for e in expr])
    if friction == "given":
        return ca.Function("rhs", [x, u, F_f], [out], ["x", "u", "F_f"], ["dxdt"])
    return ca.Function("rhs", [x, u], [out], ["x", "u"], ["dxdt"])


def _interval_function(params: Params, n_sub: int, rhs: ca.Function, h: float | None = None) -> ca.Function:
    """One control interval: ``n_sub`` plant steps (RK4 or Euler as ``params.integrator``) from
    scaled state ``xs`` with scaled input ``us`` held; returns the scaled end state, the
    weighted sum of squared position errors [mm^2] at the ``n_sub`` samples before each step,
    those positions [mm] and the weighted errors ``sqrt(w) (x_p - x_d)`` [mm] (the residuals of
    the Gauss-Newton Hessian)."""
    dt = params.dt_plant if h is None else h
    xs = ca.SX.sym("xs", N_STATES)
    us = ca.SX.sym("us", N_INPUTS)
    xd = ca.SX.sym("xd_mm", n_sub)
    w = ca.SX.sym("w", n_sub)
    x = xs * STATE_SCALE
    u = us * INPUT_SCALE
    pos, res = [], []
    for i in range(n_sub):
        p_mm = x[0] * 1e3
        pos.append(p_mm)
        res.append(ca.sqrt(w[i]) * (p_mm - xd[i]))
        k1 = rhs(x, u)
        if params.integrator == "rk4":
            k2 = rhs(x + 0.5 * dt * k1, u)
            k3 = rhs(x + 0.5 * dt * k2, u)
            k4 = rhs(x + dt * k3, u)
            x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        else:
            x = x + dt * k1
    res = ca.vertcat(*res)
    return ca.Function("interval", [xs, us, xd, w],
                       [x / STATE_SCALE, ca.sumsqr(res), ca.vertcat(*pos), res],
                       ["xs", "us", "xd", "w"], ["xs_next", "sse", "pos_mm", "res"])


# ---------------------------------------------------------------------------- result

@dataclass(frozen=True, eq=False)
class Achievable:
    """An input sequence and its tracking, replayed on the plant.

    Attributes
    ----------
    rmse_mm : float
        Position RMSE of the replay of ``u`` on :class:`Plant` [mm], over the plant samples
        ``t = k dt_plant``, k = 0..N-1, as :func:`hpea_analysis.analysis.metrics.rmse_mm`.
    source : str
        Where ``u`` came from: ``"optimised"`` (the receding-window optimisation, possibly
        keeping the seed's inputs in some windows, ``n_seed_windows``) or ``"seed:<name>"``
        (the applied inputs of controller ``name``'s closed-loop run, when no optimised
        sequence replayed better: the figure is then never worse than the best seed).
    seed_rmse_mm : dict
        Controller name -> RMSE [mm] of the replay of its run's applied inputs (the seeds).
    optimised_rmse_mm : float
        The same RMSE of the optimiser's own (smoothed) model over the committed part of each
        window, each window started from the replayed plant state [mm].
    status : str
        ``"Solve_Succeeded"`` when every window converged, else a count of the others.
    iterations : int
        IPOPT iterations over all windows.
    solve_s : float
        Wall-clock time of the whole computation (seed runs, build, solves, replays) [s].
    control_dt : float
        Control grid of the optimisation [s].
    input_dt : float
        Hold of each row of ``u`` [s]: ``control_dt``, or ``dt_plant`` when ``u`` holds a
        seed's inputs (per plant step) in some or all windows.
    n_intervals, n_windows : int
        Control intervals and receding windows of the optimisation.
    n_seed_windows : int
        Windows where continuing with the seed's inputs replayed better over the window than
        the optimised ones and were kept.
    hessian : str
        IPOPT's Hessian: ``"limited-memory"``, ``"gauss-newton"`` or ``"exact"``.
    notes : tuple of str
        Every difference between the optimiser's model and the plant, one line each.
    u : ndarray, shape (M, 5)
        The input sequence ``[u_v1..u_v4, F_e]`` (within bounds), each row held ``input_dt``.
    t, x_p, x_d : ndarray, shape (N,)
        Plant sample times [s], replayed positions [m] and reference [m].
    """

    rmse_mm: float
    optimised_rmse_mm: float
    status: str
    iterations: int
    solve_s: float
    control_dt: float
    n_intervals: int
    n_windows: int
    window_s: float
    commit_s: float
    notes: tuple
    u: np.ndarray
    t: np.ndarray
    x_p: np.ndarray
    x_d: np.ndarray
    scenario: str
    params: Params = field(repr=False)
    x0: np.ndarray = field(repr=False)
    source: str = "optimised"
    seed_rmse_mm: dict = field(default_factory=dict)
    input_dt: float = 0.0
    n_seed_windows: int = 0
    hessian: str = "limited-memory"

    def replay(self, params: Params | None = None) -> float:
        """RMSE [mm] of the stored inputs replayed on :class:`Plant` (``params`` or the
        optimisation's), from the same initial state."""
        x_p = _replay(self.u, self.x0, self.params if params is None else params,
                      self.input_dt or self.control_dt, len(self.x_d))
        return _rmse_mm(self.x_d, x_p)

    def to_dict(self) -> dict:
        """The figures, JSON-ready (no arrays)."""
        return {"scenario": self.scenario, "rmse_mm": self.rmse_mm, "source": self.source,
                "seed_rmse_mm": {k: float(v) for k, v in self.seed_rmse_mm.items()},
                "optimised_rmse_mm": self.optimised_rmse_mm, "status": self.status,
                "iterations": self.iterations, "solve_s": self.solve_s,
                "control_dt": self.control_dt, "input_dt": self.input_dt,
                "n_intervals": self.n_intervals, "n_windows": self.n_windows,
                "n_seed_windows": self.n_seed_windows, "window_s": self.window_s,
                "commit_s": self.commit_s, "hessian": self.hessian, "notes": list(self.notes)}

def _rmse_mm(x_d, x_p) -> float:
    e = np.asarray(x_d) - np.asarray(x_p)
    return float(np.sqrt(np.mean(e * e)) * 1e3)


def _replay(u, x0, params: Params, control_dt: float, n_samples: int) -> np.ndarray:
    """Positions [m] at the plant samples 0..n_samples-1 of ``u`` replayed from ``x0``."""
    n_sub = int(round(control_dt / params.dt_plant))
    U = np.repeat(np.asarray(u, dtype=np.float64), n_sub, axis=0)[:n_samples]
    X = Plant(params).run(x0, U)
    return X[:n_samples, 0]


def _notes(params: Params, v_eps: float, flow_eps: float | None, rate_weight: float,
           window_s: float, commit_s: float, h: float) -> tuple:
    notes = [
        f"friction (2): Karnopp stick-slip replaced by -F_kf tanh(v / {v_eps:g} m/s) - C_v v "
        f"(no stiction: breakaway at 0 N instead of F_sf = {params.F_sf:g} N, no stick events)",
        f"end stops: not modelled; the optimiser bounds |x_p| <= L_S/2 = {0.5 * params.L_S:g} m "
        "at the control-grid nodes instead",
        "pressures bounded to [0.2 P_atm, 2 P_s] at the nodes (the plant only requires > 0)",
        f"receding windows of {window_s:g} s, {commit_s:g} s committed, each started from the "
        "replayed plant state (the optimised RMSE is the model's over the committed parts)",
    ]
    if flow_eps is not None:
        notes.append(f"valve flow (6): sqrt(s) of the unchoked branch smoothed to "
                     f"sqrt(s + {flow_eps:g}^2) - {flow_eps:g} (s = 1 - (P_d/P_u)^((K-1)/K))")
    else:
        notes.append("valve flow (6): exact sqrt of the unchoked branch")
    notes.append("valve flow (6)-(7): nominal directions only (supply -> chamber -> atmosphere); "
                 "no reverse flow when a chamber is above supply or below atmosphere")
    if rate_weight > 0:
        notes.append(f"cost: mean squared position error [mm^2] + {rate_weight:g} x sum of "
                     f"squared input steps (valves in [0, 1], F_e in {FORCE_UNIT:g} N units)")
    notes.append(f"integration: {params.integrator} at h = {h * 1e3:g} ms (the plant: at dt_plant = "
                 f"{params.dt_plant * 1e3:g} ms); the cost samples the position every {h * 1e3:g} ms")
    return tuple(notes)


# ---------------------------------------------------------------------------- the optimisation

class _WindowNLP:
    """The NLP of one window of ``W`` intervals (built once, solved with new parameters).

    The cost is a sum of squares ``|R(w)|^2`` (weighted position errors and input steps), so
    ``hessian="gauss-newton"`` gives IPOPT ``2 lam_f J^T J``, ``J = dR/dw``, for the Hessian
    of the Lagrangian: first derivatives only, positive semi-definite, no constraint
    curvature (the dynamics' second derivatives, most of the exact Hessian's cost)."""

    def __init__(self, params: Params, n_sub: int, h: float, W: int, max_iter: int,
                 v_eps: float, flow_eps: float | None, rate_weight: float,
                 hessian: str = "limited-memory"):
        if hessian not in HESSIANS:
            raise ValueError(f"hessian = {hessian!r}: expected one of {', '.join(HESSIANS)}")
        rhs = casadi_rhs(params, friction="smooth", flows="forward", v_eps=v_eps,
                         flow_eps=flow_eps)
        self.F = _interval_function(params, n_sub, rhs, h)
        self.W, self.n_sub = W, n_sub
        nx, nu = N_STATES, N_INPUTS
        X = ca.MX.sym("X", nx, W)        # states at the ends of intervals 1..W
        U = ca.MX.sym("U", nu, W)
        x0 = ca.MX.sym("x0", nx)
        u_prev = ca.MX.sym("u_prev", nu)
        XD = ca.MX.sym("XD", n_sub, W)
        WT = ca.MX.sym("WT", n_sub, W)
        starts = ca.horzcat(x0, X[:, :-1])
        Fm = self.F.map(W)
        Xn, _, _, res = Fm(starts, U, XD, WT)
        n_w = ca.fmax(ca.sum2(ca.sum1(WT)), 1)
        dU = ca.horzcat(U[:, :1] - u_prev, ca.diff(U, 1, 1))
        R = ca.vertcat(ca.vec(res) / ca.sqrt(n_w), math.sqrt(rate_weight) * ca.vec(dU))
        f = ca.sumsqr(R)
        g = ca.vec(Xn - X)
        self.n_X = nx * W
        w = ca.vertcat(ca.vec(X), ca.vec(U))
        p = ca.vertcat(x0, u_prev, ca.vec(XD), ca.vec(WT))
        opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False,
                "ipopt.max_iter": int(max_iter), "ipopt.tol": 1e-6,
                "ipopt.acceptable_tol": 1e-4, "ipopt.mu_strategy": "adaptive",
                "calc_lam_p": False}  # d/dp of sqrt(w) at w = 0 is NaN, and unused
        if hessian == "gauss-newton":
            lam_f = ca.MX.sym("lam_f")
            lam_g = ca.MX.sym("lam_g", g.numel())
            J = ca.jacobian(R, w)
            H = ca.triu(2 * lam_f * ca.mtimes(J.T, J))
            opts["hess_lag"] = ca.Function("nlp_hess_l", [w, p, lam_f, lam_g], [H],
                                           ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
        elif hessian == "limited-memory":
            opts["ipopt.hessian_approximation"] = "limited-memory"
        self.solver = ca.nlpsol("window", "ipopt", {"x": w, "p": p, "f": f, "g": g}, opts)
        half = 0.5 * params.L_S
        lo_x = np.array([-half, -np.inf, 0.2 * params.P_atm, 0.2 * params.P_atm, -0.5, -0.5, -0.5, -0.5])
        hi_x = np.array([half, np.inf, 2 * params.P_s, 2 * params.P_s, 1.5, 1.5, 1.5, 1.5])
        lo_u = np.array([0, 0, 0, 0, -params.F_e_max])
        hi_u = np.array([1, 1, 1, 1, params.F_e_max])
        self.lbw = np.concatenate([np.tile(lo_x / STATE_SCALE, W), np.tile(lo_u / INPUT_SCALE, W)])
        self.ubw = np.concatenate([np.tile(hi_x / STATE_SCALE, W), np.tile(hi_u / INPUT_SCALE, W)])
        self.lo_u, self.hi_u = lo_u, hi_u

    def solve(self, x0, u_prev, xd_mm, wt, X_guess, U_guess):
        """Scaled guesses (nx, W), (nu, W); returns (X, U) scaled, the model's positions
        [mm] (n_sub, W), the status and the iteration count."""
        W, n = self.W, self.n_sub
        p = np.concatenate([x0 / STATE_SCALE, u_prev / INPUT_SCALE,
                            xd_mm.reshape(W, n).T.ravel(order="F"),
                            wt.reshape(W, n).T.ravel(order="F")])
        w0 = np.concatenate([X_guess.ravel(order="F"), U_guess.ravel(order="F")])
        w0 = np.clip(w0, self.lbw, self.ubw)
        sol = self.solver(x0=w0, p=p, lbx=self.lbw, ubx=self.ubw, lbg=0, ubg=0)
        st = self.solver.stats()
        wv = np.array(sol["x"]).ravel()
        X = wv[:self.n_X].reshape(N_STATES, W, order="F")
        U = wv[self.n_X:].reshape(N_INPUTS, W, order="F")
        lo, hi = self.lo_u / INPUT_SCALE, self.hi_u / INPUT_SCALE
        U = np.clip(U, lo[:, None], hi[:, None])
        starts = np.column_stack([x0 / STATE_SCALE, X[:, :-1]])
        _, _, pos, _ = self.F.map(W)(starts, U, xd_mm.reshape(W, n).T, wt.reshape(W, n).T)
        return X, U, np.array(pos), str(st["return_status"]), int(st.get("iter_count", 0))


def _report(progress, k: int, n: int, msg: str) -> None:
    if progress is None or progress is False:
        return
    if callable(progress):
        progress(k, n, msg)
    else:
        print(f"achievable: window {k} of {n}: {msg}", flush=True)


def seed_inputs(scenario: Scenario | Reference, params: Params = TABLE1,
                names=DEFAULT_WARM_START) -> dict:
    """The applied inputs of registry controllers' closed-loop runs, per plant step.

    Each controller ``name`` is built on ``params`` and run on ``Plant(params)`` with the
    default :class:`~hpea_analysis.sim.loop.SimOptions` (as the suite's figures are); its
    recorded applied inputs ``[u_v, F_e]`` (N, 5) (``ClosedLoopResult``: the input held over
    ``[t_k, t_k + dt_plant)``) are returned by name. Replayed on the plant from the loop's
    initial state they give the run's positions exactly (the same kernel, the same inputs).
    """
    from hpea_analysis.control.registry import build
    from hpea_analysis.sim.loop import SimOptions, simulate

    out = {}
    for name in names:
        r = simulate(Plant(params), build(name, params), scenario, SimOptions())
        out[name] = np.column_stack([r.u_v, r.F_e]).astype(np.float64)
    return out


def _window_sse(plant: Plant, x, U_steps, xd_mm, wt) -> tuple:
    """Weighted squared position error [mm^2] of ``U_steps`` (per plant step) replayed from
    ``x`` over the samples before each step, and the states (len(U_steps) + 1, 8)."""
    X = plant.run(x, U_steps)
    e = X[:-1, 0] * 1e3 - xd_mm
    return float(np.sum(wt * e * e)), X


def achievable(scenario: Scenario | Reference, params: Params = TABLE1, *,
               control_dt: float | None = None, max_iter: int = 30,
               progress: bool | Callable[[int, int, str], None] | None = None,
               window_s: float = 0.5, commit_s: float = 0.25,
               v_eps: float = FRICTION_V_EPS, flow_eps: float | None = FLOW_SQRT_EPS,
               rate_weight: float = RATE_WEIGHT, warm_start=DEFAULT_WARM_START,
               hessian: str = "limited-memory") -> Achievable:
    """The achievable tracking of ``scenario`` by the plant with the future known.

    Parameters
    ----------
    scenario : Scenario or Reference
        The reference; sampled on ``params.dt_plant``; the plant starts at rest at the
        scenario's rest position with the pressures (16) (as the closed loop does).
    params : Params
    control_dt : float, optional
        Hold of each input [s], a multiple of ``dt_plant``; default :data:`DEFAULT_CONTROL_DT`.
    max_iter : int
        IPOPT iterations per window.
    progress : bool or callable, optional
        True prints ``window k of n``; a callable is called as ``progress(k, n, message)``.
    window_s, commit_s : float
        Receding windows: optimise ``window_s``, keep the first ``commit_s``, replay it on
        the plant and start the next window from the replayed state.
    v_eps, flow_eps, rate_weight : float
        Smoothing of friction and flow, and the input-rate weight (see the module constants).
    warm_start : sequence of str
        Registry controllers whose closed-loop runs seed the search (:func:`seed_inputs`;
        ``()`` for none). The best run (lowest replayed RMSE) gives each window's initial
        guess (its inputs averaged onto the control grid, when that replays better over the
        window than the previous window's shifted solution); in each window its own
        per-step inputs are kept instead of the optimised ones when they replay better over
        the window from the same state; and the result is the better of the optimised
        sequence and the best seed's, so it is never worse than any seed.
    hessian : {"limited-memory", "gauss-newton", "exact"}
        IPOPT's Hessian of the Lagrangian (see :class:`_WindowNLP`): L-BFGS (default) and
        Gauss-Newton cost a third of the exact one per iteration and reach lower RMSEs in
        the same iterations (docs/design.md).

    Returns
    -------
    Achievable
    """
    t0 = time.perf_counter()
    dt = params.dt_plant
    control_dt = DEFAULT_CONTROL_DT if control_dt is None else float(control_dt)
    check_period("control_dt", control_dt, dt)
    n_sub = int(round(control_dt / dt))
    n_opt = max(1, int(round(control_dt / OPT_STEP)))
    if n_sub % n_opt:
        n_opt = n_sub
    stride = n_sub // n_opt
    ref = scenario.reference(dt) if not isinstance(scenario, Reference) else scenario
    check_in_stroke(ref, params)
    N = ref.n_samples - 1 if hasattr(ref, "n_samples") else len(ref.x_d) - 1
    n_int = -(-N // n_sub)
    W = max(1, int(round(window_s / control_dt)))
    C = max(1, min(W, int(round(commit_s / control_dt))))
    # reference [mm] and weights on the padded grid (samples >= N are not counted)
    n_pad = (n_int + W) * n_sub
    xd_mm = np.full(n_pad, ref.x_d[N - 1] * 1e3)
    xd_mm[:N] = ref.x_d[:N] * 1e3
    wt = np.zeros(n_pad)
    wt[:N] = 1.0
    # the optimiser's grid: every stride-th plant sample, weighted by stride
    xo, wo = xd_mm[::stride], wt[::stride] * stride
    x0 = equilibrium_state(params, float(ref.rest_position))
    plant = Plant(params)

    # the seeds: closed-loop runs' applied inputs, replayed
    seeds = seed_inputs(scenario, params, tuple(warm_start))
    seed_rmse = {}
    for name, Us in seeds.items():
        if Us.shape != (N, N_INPUTS):
            raise ValueError(f"seed {name!r}: {Us.shape[0]} plant steps, expected {N}")
        seed_rmse[name] = _rmse_mm(ref.x_d[:N], plant.run(x0, Us)[:N, 0])
    best = min(seed_rmse, key=seed_rmse.get) if seeds else None
    if best is not None:
        U_seed = np.concatenate([seeds[best], np.repeat(seeds[best][-1:], n_pad - N, axis=0)])
        U_seed_grid = U_seed.reshape(-1, n_sub, N_INPUTS).mean(axis=1)  # (n_int + W, 5)

    nlp = _WindowNLP(params, n_opt, control_dt / n_opt, W, max_iter, v_eps, flow_eps,
                     rate_weight, hessian)
    x = x0.copy()
    u_grid = np.zeros((n_int, N_INPUTS))             # the optimised inputs, control grid
    u_steps = np.zeros((n_int * n_sub, N_INPUTS))    # the committed inputs, per plant step
    pos_model = np.zeros(n_int * n_opt)
    U_g = np.zeros((N_INPUTS, W))
    u_prev = np.zeros(N_INPUTS)
    starts = list(range(0, n_int, C))
    # the last window commits everything left when it reaches the end
    starts = [s for i, s in enumerate(starts) if i == 0 or starts[i - 1] + W < n_int]
    n_win = len(starts)
    iters, failed, n_seed_win = 0, {}, 0
    for k, j0 in enumerate(starts, 1):
        a, b = j0 * n_opt, (j0 + W) * n_opt
        sa, sb = j0 * n_sub, (j0 + W) * n_sub
        # the initial guess: the better (replayed over the window) of the previous window's
        # shifted solution and the seed's inputs averaged onto the grid; states from the replay
        guesses = [U_g * INPUT_SCALE[:, None]]
        if best is not None:
            guesses.append(U_seed_grid[j0:j0 + W].T)
        scored = [(_window_sse(plant, x, np.repeat(Ug.T, n_sub, axis=0), xd_mm[sa:sb], wt[sa:sb]), Ug)
                  for Ug in guesses]
        (_, Xr), Ug = min(scored, key=lambda s: s[0][0])
        X_g = (Xr[n_sub::n_sub] / STATE_SCALE).T
        X, U, pos, status, it = nlp.solve(x, u_prev, xo[a:b], wo[a:b], X_g, Ug / INPUT_SCALE[:, None])
        iters += it
        if status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
            failed[status] = failed.get(status, 0) + 1
        c = min(W, n_int - j0) if k == n_win else C
        u_opt = (U * INPUT_SCALE[:, None]).T
        u_grid[j0:j0 + c] = u_opt[:c]
        pos_model[a:a + c * n_opt] = pos[:, :c].T.ravel()
        U_c = np.repeat(u_opt[:c], n_sub, axis=0)
        kept = "optimised"
        if best is not None:
            # keep the incumbent (the seed's per-step inputs) when it replays better over the
            # window from the same state
            sse_opt, _ = _window_sse(plant, x, np.repeat(u_opt, n_sub, axis=0), xd_mm[sa:sb], wt[sa:sb])
            sse_seed, _ = _window_sse(plant, x, U_seed[sa:sb], xd_mm[sa:sb], wt[sa:sb])
            if sse_seed < sse_opt:
                U_c = U_seed[sa:sa + c * n_sub]
                n_seed_win += 1
                kept = f"seed {best}"
        u_steps[sa:sa + c * n_sub] = U_c
        x = plant.run(x, U_c)[-1].copy()
        u_prev = U_c[-1].copy()
        U_g = np.column_stack([U[:, c:], np.tile(U[:, -1:], (1, c))])
        _report(progress, k, n_win, f"t = {j0 * control_dt:.2f} s, {status}, {it} iterations, "
                                    f"kept {kept}, {time.perf_counter() - t0:.1f} s")
    if n_seed_win:
        u, input_dt = u_steps[:N], dt
    else:
        u, input_dt = u_grid, control_dt
    x_p = _replay(u, x0, params, input_dt, N)
    rmse = _rmse_mm(ref.x_d[:N], x_p)
    source = "optimised"
    if best is not None and seed_rmse[best] <= rmse:
        source, u, input_dt = f"seed:{best}", seeds[best], dt
        x_p = _replay(u, x0, params, input_dt, N)
        rmse = _rmse_mm(ref.x_d[:N], x_p)
    if failed:
        status = f"{sum(failed.values())} of {n_win} windows not converged: " + ", ".join(
            f"{n} {s}" for s, n in sorted(failed.items()))
    else:
        status = "Solve_Succeeded"
    return Achievable(
        rmse_mm=rmse,
        optimised_rmse_mm=float(np.sqrt(np.sum(wo[:n_int * n_opt] * (pos_model - xo[:n_int * n_opt]) ** 2) / N)),
        status=status, iterations=iters, solve_s=time.perf_counter() - t0,
        control_dt=control_dt, n_intervals=n_int, n_windows=n_win, window_s=W * control_dt,
        commit_s=C * control_dt, notes=_notes(params, v_eps, flow_eps, rate_weight,
                                              W * control_dt, C * control_dt, control_dt / n_opt),
        u=np.array(u), t=np.arange(N) * dt, x_p=x_p, x_d=ref.x_d[:N].copy(),
        scenario=str(getattr(ref, "source", "")), params=params, x0=x0, source=source,
        seed_rmse_mm=seed_rmse, input_dt=input_dt, n_seed_windows=n_seed_win, hessian=hessian)


# ---------------------------------------------------------------------------- command line

def _default_scenario() -> Path:
    p = Path("scenarios/paper_identified.toml")
    if p.exists():
        return p
    from importlib import resources
    return Path(str(resources.files("hpea_analysis") / "data" / "scenarios" / "paper_identified.toml"))


def cli_achievable(args) -> int:
    """``hpea achievable``: ``args.scenario`` (Path or None: scenarios/paper_identified.toml),
    ``args.params`` (Path or None), ``args.out`` (optional JSON path). Prints the figures."""
    from hpea_analysis.files import write_json
    from hpea_analysis.params import load_params
    from hpea_analysis.sim.scenarios import load_scenario

    path = getattr(args, "scenario", None) or _default_scenario()
    sc = load_scenario(path)
    p = load_params(getattr(args, "params", None))
    a = achievable(sc, p, control_dt=getattr(args, "control_dt", None), progress=True)
    print(f"scenario {sc.name} ({path}): achievable RMSE {a.rmse_mm:.3f} mm (replayed on the "
          f"plant), optimiser's model {a.optimised_rmse_mm:.3f} mm")
    print(f"  source: {a.source}; seeds (replayed closed-loop runs): " + (", ".join(
        f"{k} {v:.3f} mm" for k, v in a.seed_rmse_mm.items()) or "none"))
    print(f"  {a.status}; {a.n_windows} windows ({a.n_seed_windows} kept the seed's inputs), "
          f"{a.n_intervals} intervals of {a.control_dt * 1e3:g} ms, {a.iterations} IPOPT "
          f"iterations ({a.hessian} Hessian), {a.solve_s:.1f} s")
    for n in a.notes:
        print(f"  note: {n}")
    out = getattr(args, "out", None)
    if out is not None:
        write_json(Path(out), a.to_dict())
        print(f"wrote {out}")
    return 0
