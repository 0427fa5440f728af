"""A certified lower bound on the position-tracking RMSE any controller can reach.

:func:`lower_bound` solves a convex relaxation of the plant, eqs. (1)-(3), (20): every
trajectory the real plant can follow (under any controller that knows the whole future) is
feasible for it, so its optimum is at most the RMSE of any run. Each relaxation is one line
of :data:`RELAXATIONS` and can only make tracking easier. The QP is written in standard form
(positions in mm, velocities in units of ``2 mm`` per plant step, forces in units of 10 N) and
solved by PIQP's sparse interface; the bound is then computed *from the duals* by weak
duality (:func:`dual_bound`): for any equality duals ``y`` and any inequality duals
``z >= 0`` the dual function, a closed-form minimum over the variable box (the objective is
diagonal and every variable is box-bounded), is a lower bound on the primal optimum, so an
inexact solve still gives a valid bound.

The grid and averaging are those of :func:`hpea_analysis.analysis.metrics.rmse_mm`: every
plant step ``t_k = k dt_plant``, ``k = 0..N-1`` with ``N = n_samples - 1`` (the closed loop
records the state at the start of each step), the initial rest included. The story of the
choices and the measurements are in ``docs/design.md`` ("Limits: a lower bound on the RMSE").
"""

from __future__ import annotations

import json
import math
import time
from functools import lru_cache
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sps

from hpea_analysis.params import TABLE1, Params

__all__ = ["lower_bound", "LowerBound", "RELAXATIONS", "TIGHTENINGS", "DEFAULT_TIGHTENINGS", "DROPS", "dual_bound",
           "fp_rate_bound", "BoundQP", "build_qp", "cli_limit"]

#: The relaxation, one line per statement; each can only make tracking easier.
RELAXATIONS = (
    "rigid load m_L with viscous friction C_v, eq. (1); Coulomb/static friction (2) replaced by "
    "any force within +/-F_sf (friction may help)",
    "F_p free within what (3) allows with pressures in [P_atm, P_s]: [F_p_min, F_p_max]; no "
    "pressure, valve or PI dynamics (20)-(22)",
    "|F_e| <= F_e_max with no dynamics",
    "the whole future of x_d known (non-causal)",
    "exact step integral: m dv + C_v dx = h * (step-mean force), the mean within the force box",
    "x_{k+1} - x_k = h (v_k + v_{k+1})/2 + s_k, |s_k| <= a_max h^2/4 (trapezoid error of a "
    "velocity with |v'| <= a_max)",
    "|v| <= V_t = F_tot_max / C_v (invariant: at |v| = V_t the net force cannot push |v| further)",
    "the plant starts at rest at the reference's rest position with F_p = 0 (as the simulator)",
)

#: Scope of the base relaxation (not a relaxation: where it holds).
SCOPE = (
    "without 'stroke': valid for runs that never touch the end stops +/-L_S/2 (the free body "
    "has no wall reaction)",
    "chamber pressures within [P_atm, P_s] (compression past P_s with closed valves is outside)",
    "the plant's RK4 step and its stick events (velocity set to 0) taken as the continuous law",
)

#: Optional tightenings by name and their one-line statement.
TIGHTENINGS = {
    "fp_rate": "|dF_p/dt| <= R from (3)-(6) at the valves' largest flow over the envelope; "
               "step means: |Fp_{k+1} - Fp_k| <= R h, |Fp_0| <= R h/2",
    "stroke_no_contact": "|x| <= L_S/2 without a wall reaction (valid only within the "
                         "no-contact scope of the base relaxation, which it then tightens)",
    "stroke": "|x| <= L_S/2 with inelastic-wall impulses inside the convex hull of "
              "{contact within reach of the wall} u {no impulse} (valid with contact, loose)",
}

#: The tightenings :func:`lower_bound` applies unless told: valid within :data:`SCOPE` (runs
#: off the end stops), where ``"stroke"`` would be valid with contact but loose.
DEFAULT_TIGHTENINGS = ("fp_rate", "stroke_no_contact")

#: Relaxations a test may remove on purpose (the result is then NOT a valid bound).
DROPS = {
    "friction_helps": "friction force fixed to 0 instead of any force within +/-F_sf "
                      "(NOT a relaxation: friction can help braking)",
}

_F_UNIT = 10.0  # [N] force unit of the scaled QP
_MM = 1e3  # [mm/m]


@dataclass(frozen=True)
class LowerBound:
    """A lower bound on the position-tracking RMSE of any controller (see the module doc)."""

    rmse_mm: float  # certified bound from the duals [mm]
    primal_rmse_mm: float  # the relaxed problem's primal optimum [mm] (>= rmse_mm)
    gap_rel: float  # (primal MSE - dual MSE) / primal MSE
    solver: str
    status: str
    solve_s: float  # wall time of the solve [s]
    build_s: float  # wall time of the problem construction [s]
    n_samples: int  # samples in the average (N)
    dt: float  # grid step [s]
    tightenings: tuple
    drop: tuple
    assumptions: tuple
    n_variables: int
    n_equalities: int
    n_inequalities: int
    fp_rate_N_s: float  # R used by 'fp_rate' [N/s] (NaN if not used)
    scenario: str = ""
    x_opt_m: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False, compare=False)

    @property
    def valid(self) -> bool:
        """False when a relaxation was dropped on purpose (the figure is not a bound)."""
        return not self.drop

    def to_dict(self) -> dict:
        """JSON-ready figures (no arrays)."""
        return {"scenario": self.scenario, "rmse_mm": self.rmse_mm,
                "primal_rmse_mm": self.primal_rmse_mm, "gap_rel": self.gap_rel,
                "solver": self.solver, "status": self.status, "solve_s": self.solve_s,
                "build_s": self.build_s, "n_samples": self.n_samples, "dt": self.dt,
                "tightenings": list(self.tightenings), "drop": list(self.drop),
                "valid": self.valid, "assumptions": list(self.assumptions),
                "n_variables": self.n_variables, "n_equalities": self.n_equalities,
                "n_inequalities": self.n_inequalities, "fp_rate_N_s": self.fp_rate_N_s}


@dataclass(frozen=True)
class BoundQP:
    """``min 1/2 x'Px + c'x + const`` s.t. ``A x = b``, ``h_l <= G x <= h_u``, ``x_l <= x <= x_u``
    with ``P`` diagonal (stored as its diagonal ``p``); the objective is the MSE [mm^2]."""

    p: np.ndarray
    c: np.ndarray
    const: float
    A: sps.csc_matrix
    b: np.ndarray
    G: sps.csc_matrix | None
    h_l: np.ndarray
    h_u: np.ndarray
    x_l: np.ndarray
    x_u: np.ndarray
    n_pos: int  # the first n_pos variables are X_1..X_{N-1} [mm]
    x0_mm: float


def _limits(p: Params, drop: tuple) -> dict:
    """Force, velocity and acceleration bounds of the relaxation (SI)."""
    if p.C_v <= 0.0:
        raise ValueError("lower_bound needs C_v > 0 (the velocity box V_t = F_tot_max / C_v)")
    f_fric = 0.0 if "friction_helps" in drop else p.F_sf
    f_other = p.F_e_max + f_fric  # F_e and friction merged: a sum of intervals
    f_tot = max(p.F_p_max, -p.F_p_min) + f_other
    V_t = f_tot / p.C_v
    # |m v'| <= |F| + C_v |v| <= f_tot + C_v V_t = 2 f_tot
    a_max = 2.0 * f_tot / p.m_L
    return {"f_other": f_other, "f_tot": f_tot, "V_t": V_t, "a_max": a_max}


@lru_cache(maxsize=1)
def _pressure_rate_functions():
    """(parameter symbols, dP_A/dt, dP_B/dt) of (4)-(5) lambdified once, the parameters as
    trailing arguments (a bound per drawn plant costs an evaluation, not a lambdify)."""
    import sympy as sp

    from hpea_analysis.model import symbolic as S

    md, pr, xp, vel = sp.symbols("mdot P x_p v", real=True)
    eA, eB = S.pressure_rate_A(md, pr, xp, vel), S.pressure_rate_B(md, pr, xp, vel)
    syms = tuple(sorted((eA.free_symbols | eB.free_symbols) - {md, pr, xp, vel}, key=str))
    return (syms, sp.lambdify((md, pr, xp, vel, *syms), eA),
            sp.lambdify((md, pr, xp, vel, *syms), eB))


def fp_rate_bound(params: Params = TABLE1) -> float:
    """A bound R [N/s] on |dF_p/dt| over the operating envelope, from (3)-(6).

    dF_p/dt = A_A dP_A/dt - A_B dP_B/dt by (3). Each chamber's (4)/(5) is
    ``RT/(A L) mdot -/+ P v / L``; its magnitude is at most ``RT/(A L) mdot_max + P_s V_t / L``
    (pressures in [P_atm, P_s], |v| <= V_t). ``mdot_max`` is the largest valve flow (6)-(7):
    the choked flow from P_s (the flow grows with the upstream pressure and is flat below the
    critical ratio), maximised over the spool opening z in [0, 1] with the generated kernel.
    The sum over the chambers is convex in x_p, so its maximum is at an end of the stroke.
    """
    import sympy as sp

    from hpea_analysis.model import _generated as G
    from hpea_analysis.model import symbolic as S
    from hpea_analysis.model.plant import param_vector

    pv = param_vector(params)
    zs = np.linspace(0.0, 1.0, 2001)
    flows = np.array([G.valve_flows(np.array([0.0, 0.0, params.P_atm, params.P_atm, z, z, z, z]),
                                    pv)[0] for z in zs])
    i = int(np.argmax(flows))
    # refine between the neighbouring grid points, then a margin for what the grid missed
    from scipy.optimize import minimize_scalar

    lo, hi = zs[max(i - 1, 0)], zs[min(i + 1, len(zs) - 1)]
    res = minimize_scalar(lambda z: -G.valve_flows(
        np.array([0.0, 0.0, params.P_atm, params.P_atm, z, z, z, z]), pv)[0],
        bounds=(lo, hi), method="bounded", options={"xatol": 1e-12})
    mdot_max = max(float(flows[i]), float(-res.fun)) * (1.0 + 1e-6)
    V_t = _limits(params, ())["V_t"]
    syms, fA, fB = _pressure_rate_functions()
    subs = S.param_subs(params)
    pvals = [subs[s] for s in syms]

    def dPA(m, pr, x, v):
        return fA(m, pr, x, v, *pvals)

    def dPB(m, pr, x, v):
        return fB(m, pr, x, v, *pvals)

    best = 0.0
    for x in (-0.5 * params.L_S, 0.5 * params.L_S):
        # signs aligned so both terms of each chamber add: inflow with v < 0 fills A fastest
        rA = abs(float(dPA(mdot_max, params.P_s, x, -V_t)))
        rB = abs(float(dPB(mdot_max, params.P_s, x, V_t)))
        best = max(best, params.A_A * rA + params.A_B * rB)
    return best


def build_qp(x_d_m: np.ndarray, x0_m: float, params: Params, dt: float,
             tightenings: tuple = (), drop: tuple = (), R: float | None = None) -> BoundQP:
    """The relaxed tracking problem on samples ``x_d_m[0..N-1]`` as a :class:`BoundQP`.

    Variables (scaled): X_1..X_{N-1} [mm], V_1..V_{N-1} [2 mm per step, v = V 2e-3/dt m/s],
    Fp_0..Fp_{N-2}, Fo_0..Fo_{N-2} (F_e plus friction) [10 N], S_0..S_{N-2} [mm] and, with
    'stroke', wall impulses Ju, Jl [10 N * dt].
    """
    p = params
    lim = _limits(p, drop)
    N = len(x_d_m)
    n1 = N - 1
    if n1 < 1:
        raise ValueError("lower_bound needs at least two samples")
    h = dt
    vs = 2e-3 / h  # [m/s] per velocity unit
    walls = "stroke" in tightenings
    nb = 7 if walls else 5
    nv = nb * n1
    iX, iV, iP, iO, iS = (np.arange(n1) + j * n1 for j in range(5))
    X0 = x0_m * _MM
    xd = x_d_m * _MM
    k = np.arange(n1)
    first = k == 0
    nf = ~first
    # dynamics row k: m (v_{k+1} - v_k) + C_v (x_{k+1} - x_k) = h (Fp_k + Fo_k) + J_k, divided
    # by h F_u: a_v dV + a_x dX - Fp - Fo - Ju - Jl = 0
    a_v = p.m_L * vs / (h * _F_UNIT)
    a_x = p.C_v / _MM / (h * _F_UNIT)
    rows, cols, vals = [], [], []

    def put(r, c, v):
        rows.append(r); cols.append(c); vals.append(np.broadcast_to(v, r.shape).astype(float))

    put(k, iV, a_v); put(k, iX, a_x)
    put(k[nf], iV[:-1], -a_v); put(k[nf], iX[:-1], -a_x)
    put(k, iP, -1.0); put(k, iO, -1.0)
    if walls:
        put(k, 5 * n1 + k, -1.0); put(k, 6 * n1 + k, -1.0)
    # kinematics row n1 + k: X_{k+1} - X_k - (V_k + V_{k+1}) - S_k = 0 (x in mm, v h/2 = V mm)
    r = n1 + k
    put(r, iX, 1.0); put(r[nf], iX[:-1], -1.0)
    put(r, iV, -1.0); put(r[nf], iV[:-1], -1.0)
    put(r, iS, -1.0)
    A = sps.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(2 * n1, nv))
    b = np.zeros(2 * n1)
    b[0] = a_x * X0  # v_0 = 0
    b[n1] = X0
    # boxes
    x_l = np.empty(nv); x_u = np.empty(nv)
    span = lim["V_t"] * h * (k + 1) * _MM  # |x_k - x_0| <= V_t t_k: implied, finite
    x_l[iX], x_u[iX] = X0 - span, X0 + span
    if walls or "stroke_no_contact" in tightenings:
        x_l[iX] = np.maximum(x_l[iX], -0.5 * p.L_S * _MM)
        x_u[iX] = np.minimum(x_u[iX], 0.5 * p.L_S * _MM)
    Vmax = lim["V_t"] / vs
    x_l[iV], x_u[iV] = -Vmax, Vmax
    x_l[iP], x_u[iP] = p.F_p_min / _F_UNIT, p.F_p_max / _F_UNIT
    x_l[iO], x_u[iO] = -lim["f_other"] / _F_UNIT, lim["f_other"] / _F_UNIT
    s_max = lim["a_max"] * h * h / 4.0 * _MM
    x_l[iS], x_u[iS] = -s_max, s_max
    G_rows = []
    h_l, h_u = [], []
    if "fp_rate" in tightenings:
        Rh = (fp_rate_bound(p) if R is None else R) * h / _F_UNIT
        x_l[iP[0]] = max(x_l[iP[0]], -0.5 * Rh)
        x_u[iP[0]] = min(x_u[iP[0]], 0.5 * Rh)
        if n1 > 1:
            kk = np.arange(n1 - 1)
            G_rows.append(sps.csc_matrix(
                (np.r_[np.ones(n1 - 1), -np.ones(n1 - 1)],
                 (np.r_[kk, kk], np.r_[iP[1:], iP[:-1]])), shape=(n1 - 1, nv)))
            h_l.append(np.full(n1 - 1, -Rh)); h_u.append(np.full(n1 - 1, Rh))
    if walls:
        # an impulse in step k needs the load within V_t h of that wall at t_{k+1}; at most the
        # momentum it can carry plus a step of the largest force: J_max. The hull of
        # {x_{k+1} >= L/2 - d, -J in [0, J_max]} u {J = 0} over the stroke is
        # -J <= J_max (x + L/2) / (L - d) (upper wall; mirrored for the lower one).
        L = p.L_S * _MM
        d = lim["V_t"] * h * _MM
        Jmax = (2.0 * p.m_L * lim["V_t"] + h * lim["f_tot"] + p.C_v * 2.0 * lim["V_t"] * h) \
            / (h * _F_UNIT)
        iU, iL = 5 * n1 + k, 6 * n1 + k
        x_l[iU], x_u[iU] = -Jmax, 0.0
        x_l[iL], x_u[iL] = 0.0, Jmax
        sl = Jmax / (L - d)
        G_rows.append(sps.csc_matrix((np.r_[-np.ones(n1), np.full(n1, -sl)],
                                      (np.r_[k, k], np.r_[iU, iX])), shape=(n1, nv)))
        h_l.append(np.full(n1, -np.inf)); h_u.append(np.full(n1, sl * L / 2))
        G_rows.append(sps.csc_matrix((np.r_[np.ones(n1), np.full(n1, sl)],
                                      (np.r_[k, k], np.r_[iL, iX])), shape=(n1, nv)))
        h_l.append(np.full(n1, -np.inf)); h_u.append(np.full(n1, sl * L / 2))
    G = sps.vstack(G_rows, format="csc") if G_rows else None
    # objective: (1/N) sum_{k=0}^{N-1} (X_k - Xd_k)^2, X_0 fixed
    pd = np.zeros(nv); c = np.zeros(nv)
    pd[iX] = 2.0 / N
    c[iX] = -2.0 * xd[1:] / N
    const = float(np.sum(xd[1:] ** 2) + (X0 - xd[0]) ** 2) / N
    return BoundQP(pd, c, const, A, b, G,
                   np.concatenate(h_l) if h_l else np.zeros(0),
                   np.concatenate(h_u) if h_u else np.zeros(0), x_l, x_u, n1, X0)


def dual_bound(qp: BoundQP, y: np.ndarray, z_l: np.ndarray | None = None,
               z_u: np.ndarray | None = None) -> float:
    """The Lagrangian dual function at ``(y, z_l, z_u)`` [mm^2]: a lower bound on the QP's
    optimum for ANY ``y`` (negative ``z`` are clipped to 0).

    ``L = 1/2 x'Px + c'x + const + y'(Ax - b) + z_u'(Gx - h_u) + z_l'(h_l - Gx)``, minimised
    over the box ``x_l <= x <= x_u`` in closed form per variable (P diagonal).
    """
    q = qp.c + qp.A.T @ y
    g = qp.const - float(qp.b @ y)
    if qp.G is not None and qp.G.shape[0]:
        zl = np.maximum(np.asarray(z_l, dtype=float), 0.0)
        zu = np.maximum(np.asarray(z_u, dtype=float), 0.0)
        fl, fu = np.isfinite(qp.h_l), np.isfinite(qp.h_u)
        zl = np.where(fl, zl, 0.0)  # an infinite side has no multiplier
        zu = np.where(fu, zu, 0.0)
        q = q + qp.G.T @ (zu - zl)
        g += float(zl @ np.where(fl, qp.h_l, 0.0) - zu @ np.where(fu, qp.h_u, 0.0))
    pd = qp.p
    pos = pd > 0
    x = np.empty_like(q)
    x[pos] = np.clip(-q[pos] / pd[pos], qp.x_l[pos], qp.x_u[pos])
    lin = ~pos
    x[lin] = np.where(q[lin] >= 0, qp.x_l[lin], qp.x_u[lin])
    return g + float(np.sum(0.5 * pd * x * x + q * x))


def _primal(qp: BoundQP, x: np.ndarray) -> float:
    return qp.const + float(np.sum(0.5 * qp.p * x * x + qp.c * x))


def _solve_piqp(qp: BoundQP):
    import piqp

    s = piqp.SparseSolver()
    s.settings.verbose = False
    s.settings.eps_abs = 1e-9
    s.settings.eps_rel = 1e-10
    s.settings.max_iter = 500
    P = sps.diags(qp.p, format="csc")
    if qp.G is not None:
        s.setup(P, qp.c, qp.A, qp.b, qp.G, qp.h_l, qp.h_u, qp.x_l, qp.x_u)
    else:
        s.setup(P, qp.c, qp.A, qp.b, None, None, None, qp.x_l, qp.x_u)
    st = s.solve()
    r = s.result
    m = 0 if qp.G is None else qp.G.shape[0]
    return (st.name, r.x.copy(), r.y.copy(), r.z_l.copy()[:m] if m else np.zeros(0),
            r.z_u.copy()[:m] if m else np.zeros(0))


def lower_bound(scenario, params: Params = TABLE1, *, dt: float | None = None,
                tightenings=DEFAULT_TIGHTENINGS, drop=()) -> LowerBound:
    """Certified lower bound on the RMSE [mm] any controller reaches on ``scenario``.

    Parameters
    ----------
    scenario : Scenario (or anything with ``reference(dt)``)
    params : Params
    dt : float, optional
        Grid step [s]; default ``params.dt_plant`` (the grid of ``metrics.rmse_mm``).
    tightenings : iterable of str
        Names in :data:`TIGHTENINGS`.
    drop : iterable of str
        Names in :data:`DROPS` (tests only: the result is then not a valid bound).

    Notes
    -----
    The default, :data:`DEFAULT_TIGHTENINGS`, bounds the runs that stay off the end stops (the
    scope of :data:`SCOPE`; a run's ``end_stop_steps`` says whether it did). ``"stroke"``
    instead is valid for every run but loose: its wall impulses lower the bound from 34.5 to
    2.3 mm on paper_identified.toml (docs/design.md).
    """
    tightenings = tuple(tightenings)
    drop = tuple(drop)
    for t in tightenings:
        if t not in TIGHTENINGS:
            raise ValueError(f"unknown tightening {t!r} (known: {sorted(TIGHTENINGS)})")
    for d in drop:
        if d not in DROPS:
            raise ValueError(f"unknown drop {d!r} (known: {sorted(DROPS)})")
    dt = float(params.dt_plant if dt is None else dt)
    t0 = time.perf_counter()
    ref = scenario.reference(dt)
    N = ref.n_samples - 1  # samples the closed loop records (k = 0..N-1)
    x_d = np.asarray(ref.x_d[:N], dtype=float)
    R = fp_rate_bound(params) if "fp_rate" in tightenings else math.nan
    qp = build_qp(x_d, float(ref.rest_position), params, dt, tightenings, drop,
                  None if math.isnan(R) else R)
    t1 = time.perf_counter()
    status, x, y, zl, zu = _solve_piqp(qp)
    t2 = time.perf_counter()
    mse_dual = dual_bound(qp, y, zl, zu)
    mse_primal = _primal(qp, x)
    rm = math.sqrt(max(mse_dual, 0.0))
    pr = math.sqrt(max(mse_primal, 0.0))
    gap = (mse_primal - mse_dual) / mse_primal if mse_primal > 0 else 0.0
    xs = np.r_[qp.x0_mm, x[:qp.n_pos]] / _MM
    assumptions = RELAXATIONS + tuple(TIGHTENINGS[t] for t in tightenings) \
        + tuple(s for s in SCOPE if not (s.startswith("without 'stroke'") and "stroke" in tightenings)) \
        + tuple(DROPS[d] for d in drop)
    m = 0 if qp.G is None else qp.G.shape[0]
    return LowerBound(rm, pr, gap, "piqp (sparse)", status, t2 - t1, t1 - t0, N, dt,
                      tightenings, drop, assumptions, len(qp.c), qp.A.shape[0], m, R,
                      getattr(scenario, "name", ""), xs)


def cli_limit(args) -> int:
    """``hpea limit``: the bound with no, each and all tightenings (or ``args.tightenings``).

    ``args.scenario`` (Path or None: scenarios/paper_identified.toml), ``args.params`` (Path or
    None), ``args.tightenings`` (list of names or None: the table of none/each/both),
    ``args.out`` (optional JSON path).
    """
    from hpea_analysis.params import load_params
    from hpea_analysis.sim.scenarios import load_scenario

    sc_path = getattr(args, "scenario", None)
    if sc_path is None:
        sc_path = Path(__file__).resolve().parents[2] / "scenarios" / "paper_identified.toml"
    sc = load_scenario(sc_path)
    pp = getattr(args, "params", None)
    params = load_params(pp) if pp is not None else TABLE1
    tt = getattr(args, "tightenings", None)
    if tt is None:
        sets = [(), ("fp_rate",), ("stroke_no_contact",), ("stroke",),
                ("fp_rate", "stroke_no_contact"), ("fp_rate", "stroke")]
    else:
        sets = [tuple(tt)]
    results = [lower_bound(sc, params, tightenings=s) for s in sets]
    print(f"lower bound on the position RMSE, scenario {sc.name!r} ({results[0].n_samples} "
          f"samples, dt = {results[0].dt * 1e3:g} ms)")
    print(f"{'tightenings':<26} {'bound mm':>9} {'primal mm':>10} {'gap':>9} {'solve s':>8}  status")
    for r in results:
        name = "+".join(r.tightenings) or "none"
        print(f"{name:<26} {r.rmse_mm:9.3f} {r.primal_rmse_mm:10.3f} {r.gap_rel:9.2e} "
              f"{r.solve_s:8.2f}  {r.status}")
    out = getattr(args, "out", None)
    if out is not None:
        from hpea_analysis.files import write_json

        write_json(Path(out), [r.to_dict() for r in results])
    return 0
