"""Linear models from the sympy derivation: Jacobians (12), Euler (13), operating point (16).

Every matrix here is produced by differentiating the expressions of
:mod:`hpea_analysis.model.symbolic`; nothing is re-typed. Each model is returned as a
:class:`LinearModel` holding a python-control discrete-time ``StateSpace`` (``dt = T_s``),
the continuous matrices, the operating point and the affine term ``T_s f(x_op, u_op)`` of (17).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import control
import numpy as np
import sympy as sp

from hpea_analysis.model import symbolic as S
from hpea_analysis.params import TABLE1, Params

__all__ = ["OperatingPoint", "LinearModel", "operating_point", "symbolic_jacobians", "model_from_sympy",
           "euler", "mpc1_model", "mpc2_model", "mpc3_model",
           "CHOKED", "UNCHOKED", "VALVE_MODES_AT_OP", "mpc1_version_model", "valve_modes",
           "mode_region", "plant_rhs_with_area", "PlantJacobian", "plant_jacobian",
           "PlantLinearization", "linearize_plant", "orifice_gains", "lift"]


@dataclass(frozen=True)
class OperatingPoint:
    """Operating point (14): named state and input values (SI)."""

    P_A: float
    P_B: float
    x_p: float = 0.0
    v: float = 0.0
    u_v: tuple = (0.0, 0.0, 0.0, 0.0)
    F_e: float = 0.0

    @property
    def x_mpc1(self) -> np.ndarray:
        """State in MPC1 order (14a): [P_A, P_B, x_p, v]."""
        return np.array([self.P_A, self.P_B, self.x_p, self.v])

    @property
    def u_mpc1(self) -> np.ndarray:
        """Input in MPC1 order (14b): [u_v1..u_v4, F_e]."""
        return np.array([*self.u_v, self.F_e])


def operating_point(p: Params = TABLE1) -> OperatingPoint:
    """The paper's fixed operating point: (16) for the pressures, u_op = 0, x_p,op = v_op = 0."""
    PA, PB = (float(e.subs(S.param_subs(p))) for e in S.operating_pressures())
    return OperatingPoint(P_A=PA, P_B=PB)


def symbolic_jacobians(f: sp.Matrix, g: sp.Matrix, xs: sp.Matrix, us: sp.Matrix):
    """Continuous Jacobians (12a)-(12d): A_c, B_c, C_c, D_c as sympy matrices."""
    return f.jacobian(xs), f.jacobian(us), g.jacobian(xs), g.jacobian(us)


def euler(Ac, Bc, Ts: float):
    """Euler discretization (13a)-(13b): A_d = I + T_s A_c, B_d = T_s B_c."""
    Ac = np.asarray(Ac, dtype=float)
    return np.eye(Ac.shape[0]) + Ts * Ac, Ts * np.asarray(Bc, dtype=float)


def _num(M: sp.Matrix, subs: dict) -> np.ndarray:
    out = np.array(M.subs(subs).evalf(), dtype=float)
    if not np.all(np.isfinite(out)):
        raise ValueError("linearization produced a non-finite matrix entry")
    return out


@dataclass(frozen=True)
class LinearModel:
    """A discrete-time linear prediction model x+ = A_d x + B_d u + w, y = C_d x + D_d u.

    ``x`` and ``u`` are deviations from ``x_op`` and ``u_op`` (15) for MPC1, and absolute
    for MPC2/MPC3 (their models are linear already). ``w`` is the affine term
    ``T_s f(x_op, u_op)`` of (17).
    """

    name: str
    sys: control.StateSpace
    Ac: np.ndarray
    Bc: np.ndarray
    Cc: np.ndarray
    Dc: np.ndarray
    Ts: float
    x_op: np.ndarray
    u_op: np.ndarray
    affine: np.ndarray
    state_names: tuple
    input_names: tuple
    output_names: tuple
    notes: dict = field(default_factory=dict)

    @classmethod
    def from_matrices(cls, A, B, C, Ts: float, state_names, input_names, output_names, *,
                      affine=None, name: str = "model") -> "LinearModel":
        """A discrete model ``x+ = A x + B u + affine``, ``y = C x`` from plain matrices, in
        absolute coordinates (``x_op = u_op = 0``); the continuous matrices are recorded as the
        Euler inverse ``(A - I)/T_s``, ``B/T_s`` (13)."""
        A, B, C = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, C))
        D = np.zeros((C.shape[0], B.shape[1]))
        w = np.zeros(A.shape[0]) if affine is None else np.asarray(affine, dtype=float)
        sys = control.ss(A, B, C, D, Ts, states=list(state_names), inputs=list(input_names),
                         outputs=list(output_names), name=name)
        return cls(name, sys, (A - np.eye(A.shape[0])) / Ts, B / Ts, C, D, float(Ts),
                   np.zeros(A.shape[0]), np.zeros(B.shape[1]), w, tuple(state_names),
                   tuple(input_names), tuple(output_names), {})

    @property
    def A(self) -> np.ndarray:
        return np.asarray(self.sys.A)

    @property
    def B(self) -> np.ndarray:
        return np.asarray(self.sys.B)

    @property
    def C(self) -> np.ndarray:
        return np.asarray(self.sys.C)

    @property
    def D(self) -> np.ndarray:
        return np.asarray(self.sys.D)


def _build(name, xs, us, f, g, subs_params, point, Ts, state_names, input_names, output_names,
           x_op, u_op, notes=None) -> LinearModel:
    Ac_s, Bc_s, Cc_s, Dc_s = symbolic_jacobians(f, g, xs, us)
    subs = {**subs_params, **point}
    Ac, Bc, Cc, Dc = (_num(M, subs) for M in (Ac_s, Bc_s, Cc_s, Dc_s))
    f_op = _num(f, subs).ravel()
    return _assemble(name, Ac, Bc, Cc, Dc, f_op, Ts, state_names, input_names, output_names,
                     x_op, u_op, notes)


def model_from_sympy(name: str, xs, us, f, g, subs: dict, Ts: float, point: dict | None = None,
                     output_names=None) -> LinearModel:
    """The linear model of ``dx/dt = f(x, u)``, ``y = g(x, u)`` (sympy matrices) at ``point``,
    by the route of MPC1-3's models: Jacobians (12), Euler (13) at period ``Ts`` [s], and the
    affine term ``T_s f(point)`` (17) where ``f`` does not vanish there.

    ``subs`` gives every parameter symbol a value (:func:`hpea_analysis.model.symbolic.param_subs`);
    ``point`` (default: every state and input zero) is where the model is taken, and its
    states and inputs are absolute (``x_op = u_op = 0``; the model is linear in them).
    States and inputs are named after their symbols; outputs ``y0, y1, ...`` unless named.
    """
    xs, us, f, g = (sp.Matrix(M) for M in (xs, us, f, g))
    point = {s: 0.0 for s in list(xs) + list(us)} if point is None else point
    missing = (f.free_symbols | g.free_symbols) - set(xs) - set(us) - set(subs) - set(point)
    if missing:
        raise ValueError(f"{name}: no value for {sorted(map(str, missing))}")
    names = output_names or tuple(f"y{i}" for i in range(g.shape[0]))
    if len(names) != g.shape[0]:
        raise ValueError(f"{name}: {len(names)} output names for {g.shape[0]} outputs")
    return _build(name, xs, us, f, g, subs, point, Ts, tuple(map(str, xs)), tuple(map(str, us)),
                  tuple(names), np.zeros(len(xs)), np.zeros(len(us)))


def _assemble(name, Ac, Bc, Cc, Dc, f_op, Ts, state_names, input_names, output_names,
              x_op, u_op, notes=None) -> LinearModel:
    """Euler (13) and the python-control system from continuous matrices (12)."""
    Ad, Bd = euler(Ac, Bc, Ts)
    sys = control.ss(Ad, Bd, Cc, Dc, Ts, states=list(state_names), inputs=list(input_names),
                     outputs=list(output_names), name=name)
    return LinearModel(name, sys, Ac, Bc, Cc, Dc, Ts, np.asarray(x_op, float),
                       np.asarray(u_op, float), Ts * f_op, tuple(state_names),
                       tuple(input_names), tuple(output_names), notes or {})


@lru_cache(maxsize=1)
def _mpc1_sym():
    return S.mpc1_model()


def mpc1_model(p: Params = TABLE1, op: OperatingPoint | None = None, *, Ts: float, m_L_hat: float,
               C_v_hat: float) -> LinearModel:
    """MPC1's linear model (A1)-(A3) from the derivation, about ``op`` (default (16)).

    States (15a) ``[dP_A, dP_B, dx_p, dv]``, inputs (15b) ``[du_v1..du_v4, dF_e]``,
    outputs (15c) ``[dx_p, (dP_A + dP_B)/2]``. ``Ts`` [s] is the controller's period,
    ``m_L_hat`` [kg] and ``C_v_hat`` [N s/m] its model mass and friction (MPC1's settings,
    :meth:`hpea_analysis.control.settings.MPC1Settings.model_args`).
    """
    op = operating_point(p) if op is None else op
    Ac, Bc, Cc, Dc, f_op = mpc1_matrices(p, op.x_mpc1, op.u_mpc1,
                                         values={"m_L_hat": m_L_hat, "C_v_hat": C_v_hat})
    return _assemble("mpc1", Ac, Bc, Cc, Dc, f_op, Ts,
                     ("dP_A", "dP_B", "dx_p", "dv"), ("du_v1", "du_v2", "du_v3", "du_v4", "dF_e"),
                     ("dx_p", "dP_avg"), op.x_mpc1, op.u_mpc1,
                     {"modes": valve_modes(op.P_A, op.P_B, p)})


def mpc2_model(p: Params = TABLE1, *, Ts: float, m_L_hat: float, C_v_hat: float) -> LinearModel:
    """MPC2's model (A4)-(A6): states [x_p, v], inputs [F_p,d, F_e], output x_p (period ``Ts``
    [s], model mass ``m_L_hat`` [kg] and friction ``C_v_hat`` [N s/m] of MPC2's settings)."""
    xs, us, f, g = S.mpc2_model()
    point = {s: 0.0 for s in list(xs) + list(us)}
    subs = S.param_subs(p, {"m_L_hat": m_L_hat, "C_v_hat": C_v_hat})
    return _build("mpc2", xs, us, f, g, subs, point, Ts, ("x_p", "v"),
                  ("F_pd", "F_e"), ("x_p",), np.zeros(2), np.zeros(2))


def mpc3_model(p: Params = TABLE1, *, Ts: float, m_L_hat: float, C_v_hat: float,
               kappa: float) -> LinearModel:
    """MPC3's model (A7)-(A9): states [x_p, v, F_p] (25), inputs [F_p,d, F_e], output x_p
    (period ``Ts`` [s], model mass and friction, force lag ``kappa`` [1/s] of (24))."""
    xs, us, f, g = S.mpc3_model()
    point = {s: 0.0 for s in list(xs) + list(us)}
    subs = S.param_subs(p, {"m_L_hat": m_L_hat, "C_v_hat": C_v_hat, "kappa": kappa})
    return _build("mpc3", xs, us, f, g, subs, point, Ts, ("x_p", "v", "F_p"),
                  ("F_pd", "F_e"), ("x_p",), np.zeros(3), np.zeros(2))


# ============================================================================ extensions
#
# Lambdified linearizations (fast, any operating point), the 16 valve-mode versions of
# MPC1's model (Section 3.1), the full 8-state plant Jacobian (12) at any point, and an
# LTI linearization of the full plant for loop analysis.

CHOKED = "choked"
UNCHOKED = "unchoked"
#: Valve modes at the operating point (16): valves 1 and 3 unchoked, 2 and 4 choked.
VALVE_MODES_AT_OP = (UNCHOKED, CHOKED, UNCHOKED, CHOKED)


def _param_symbols() -> list:
    """Parameter symbols in the order of :func:`_param_values` (Table 1 fields, the controller
    setting symbols, then hats)."""
    return [S.P[n] for n in S.PARAM_NAMES + S.SETTING_NAMES] + [S.m_hat, S.Cv_hat]


def _param_values(p: Params, values: dict | None = None) -> list[float]:
    """Values for :func:`_param_symbols`; controller settings (``kappa``, ``m_L_hat``, ...)
    from ``values``, NaN when not given (an expression that needs one then gives NaN)."""
    v = values or {}
    return ([float(getattr(p, n)) for n in S.PARAM_NAMES] + [v.get(n, math.nan) for n in S.SETTING_NAMES]
            + [v.get("m_L_hat", math.nan), v.get("C_v_hat", math.nan)])


def _drop_dirac(M):
    """Remove DiracDelta terms (derivatives of sign() at its kink): valid away from kinks."""
    return M.replace(sp.DiracDelta, lambda *a: sp.Integer(0))


def _lambdify_linearization(xs, us, f, g):
    """One numpy function (x, u, params) -> (A_c, B_c, C_c, D_c, f) of (11)-(12).

    With common-subexpression elimination numpy evaluates every branch of a Piecewise (an
    untaken branch may be NaN, e.g. sqrt of a negative number); callers silence that
    warning and check that the returned matrices are finite.
    """
    Ac, Bc, Cc, Dc = (_drop_dirac(M) for M in symbolic_jacobians(f, g, xs, us))
    args = [list(xs), list(us), _param_symbols()]
    return sp.lambdify(args, [Ac, Bc, Cc, Dc, f], modules="numpy", cse=True)


@lru_cache(maxsize=None)
def _mpc1_numeric(modes: tuple | None):
    if modes is None:
        xs, us, f, g = _mpc1_sym()
        return _lambdify_linearization(xs, us, f, g)
    fn = _mpc1_mixed_numeric()
    w = [1.0 if m == CHOKED else 0.0 for m in modes]
    return lambda x, u, pv: fn(x, u, pv + w)


#: Branch weights of the mixed model: flow_i = mu_i choked_i + (1 - mu_i) unchoked_i.
_MU = sp.symbols("mu_1:5", real=True)


@lru_cache(maxsize=1)
def _mpc1_mixed_numeric():
    """One lambdified linearization for all 16 versions: with mu_i in {0, 1} the mixed flow
    (and its derivatives, linear in mu_i) is exactly valve i's choked or unchoked branch."""
    xs, us, f_pw, g = _mpc1_sym()
    Av = S.orifice_area_linear
    Ps, Pa = S.P["P_s"], S.P["P_atm"]
    ports = ((Av(S.u_v[0]), Ps, S.P_A), (Av(S.u_v[1]), S.P_A, Pa),
             (Av(S.u_v[2]), Ps, S.P_B), (Av(S.u_v[3]), S.P_B, Pa))
    m = [mu * S.mass_flow_choked(a, pu) + (1 - mu) * S.mass_flow_unchoked(a, pu, pd)
         for mu, (a, pu, pd) in zip(_MU, ports)]
    f = sp.Matrix([S.pressure_rate_A(m[0] - m[1]), S.pressure_rate_B(m[2] - m[3]), f_pw[2], f_pw[3]])
    Ac, Bc, Cc, Dc = (_drop_dirac(M) for M in symbolic_jacobians(f, g, xs, us))
    args = [list(xs), list(us), _param_symbols() + list(_MU)]
    return sp.lambdify(args, [Ac, Bc, Cc, Dc, f], modules="numpy", cse=True)


def mpc1_matrices(p: Params, x_op, u_op, modes: tuple | None = None, values: dict | None = None):
    """Continuous MPC1 matrices (12) and f(x_op, u_op) at any operating point (lambdified).

    Parameters
    ----------
    p : Params
    x_op : array (4,)
        ``[P_A, P_B, x_p, v]`` (14a).
    u_op : array (5,)
        ``[u_v1..u_v4, F_e]`` (14b).
    modes : tuple of 4 str, optional
        Force each valve's branch of (6) (one of the 16 versions of Section 3.1); default:
        the Piecewise model, whose branch follows the pressures.
    values : dict
        The model mass and friction ``{"m_L_hat": .., "C_v_hat": ..}`` (MPC1's settings).

    Returns
    -------
    Ac, Bc, Cc, Dc, f_op : ndarray
    """
    if modes is not None and (len(modes) != 4 or any(m not in (CHOKED, UNCHOKED) for m in modes)):
        raise ValueError(f"modes must be 4 of {CHOKED!r}/{UNCHOKED!r}, got {modes!r}")
    with np.errstate(invalid="ignore", divide="ignore"):  # untaken Piecewise branches (cse)
        out = _mpc1_numeric(None if modes is None else tuple(modes))(
            np.asarray(x_op, float), np.asarray(u_op, float), _param_values(p, values))
    Ac, Bc, Cc, Dc, f = (np.array(M, dtype=float) for M in out)
    for M in (Ac, Bc, f):
        if not np.all(np.isfinite(M)):
            raise ValueError("linearization produced a non-finite matrix entry")
    return Ac, Bc, Cc, Dc, f.ravel()


def valve_modes(P_A: float, P_B: float, p: Params = TABLE1) -> tuple[str, str, str, str]:
    """Branch of (6) taken by each valve at chamber pressures ``P_A``, ``P_B`` [Pa].

    Flow directions of (9): valve 1 supply -> A, 2 A -> atmosphere, 3 supply -> B,
    4 B -> atmosphere. A valve is choked when ``P_d / P_u <= P_cr``.
    """
    ratios = (P_A / p.P_s, p.P_atm / P_A, P_B / p.P_s, p.P_atm / P_B)
    return tuple(CHOKED if r <= p.P_cr else UNCHOKED for r in ratios)


def mode_region(modes, p: Params = TABLE1):
    """Chamber-pressure intervals in [P_atm, P_s] where the valve ``modes`` hold.

    Returns
    -------
    ((lo_A, hi_A), (lo_B, hi_B)) in Pa, with ``None`` for a chamber whose two valve modes
    cannot hold together at any pressure (then the version of f is not realizable).
    """
    lo_sup, hi_sup = p.P_atm, p.P_s
    out = []
    for m_in, m_out in (modes[:2], modes[2:]):
        lo, hi = lo_sup, hi_sup
        # charging valve (supply -> chamber): choked iff P <= P_cr P_s
        if m_in == CHOKED:
            hi = min(hi, p.P_cr * p.P_s)
        else:
            lo = max(lo, p.P_cr * p.P_s)
        # venting valve (chamber -> atm): choked iff P >= P_atm / P_cr
        if m_out == CHOKED:
            lo = max(lo, p.P_atm / p.P_cr)
        else:
            hi = min(hi, p.P_atm / p.P_cr)
        out.append((lo, hi) if lo < hi else None)
    return tuple(out)


def _branch_flow(mode: str, A_v, P_u, P_d):
    if mode == CHOKED:
        return S.mass_flow_choked(A_v, P_u)
    if mode == UNCHOKED:
        return S.mass_flow_unchoked(A_v, P_u, P_d)
    raise ValueError(f"valve mode must be {CHOKED!r} or {UNCHOKED!r}, got {mode!r}")


def mpc1_version_model(modes):
    """One of the 16 versions of MPC1's f and g (Section 3.1): each valve's branch of (6) fixed.

    Same as :func:`hpea_analysis.model.symbolic.mpc1_model` (whose pressure rows are Piecewise)
    with valve i's flow taken from the ``modes[i]`` branch, flow directions as in (9).

    Returns
    -------
    (x, u, f, g) sympy matrices, orders (14a), (14b), (15c).
    """
    modes = tuple(modes)
    if len(modes) != 4:
        raise ValueError("modes must give the branch of each of the 4 valves")
    xs, us, f_pw, g = _mpc1_sym()
    Av = S.orifice_area_linear
    Ps, Pa = S.P["P_s"], S.P["P_atm"]
    m1 = _branch_flow(modes[0], Av(S.u_v[0]), Ps, S.P_A)
    m2 = _branch_flow(modes[1], Av(S.u_v[1]), S.P_A, Pa)
    m3 = _branch_flow(modes[2], Av(S.u_v[2]), Ps, S.P_B)
    m4 = _branch_flow(modes[3], Av(S.u_v[3]), S.P_B, Pa)
    f = sp.Matrix([S.pressure_rate_A(m1 - m2), S.pressure_rate_B(m3 - m4), f_pw[2], f_pw[3]])
    return xs, us, f, g


# ---------------------------------------------------------------------------- full plant

#: Direction of sliding (sign of v), held constant in the slip branch of (2).
sigma_v = sp.Symbol("sigma_v", real=True)


def plant_rhs_with_area(area=S.orifice_area, F_friction=S.F_f) -> sp.Matrix:
    """Full plant f(x, u) of (1), (3)-(9) with an exchangeable orifice-area law.

    With ``area = symbolic.orifice_area`` (7) this is :func:`hpea_analysis.model.symbolic.plant_rhs`
    (tests check the identity); ``area = lambda z: a * z`` gives a linear orifice, used to
    linearize the plant at closed valves where (7) has its kink.
    """
    mA, mB = S.chamber_flows(area)
    return sp.Matrix([
        S.v,
        (S.pneumatic_force() + S.F_e + F_friction) / S.P["m_L"],
        S.pressure_rate_A(mA),
        S.pressure_rate_B(mB),
        *[S.spool_rate(S.z[i], S.u_v[i]) for i in range(4)],
    ])


def _sliding_friction():
    """Slip branch of (2), -F_kf sign(v) - C_v v, with sign(v) replaced by ``sigma_v``."""
    slip = S.friction().args[-1].expr
    return slip.subs(sp.sign(S.v), sigma_v)


a_lin = sp.Symbol("a_orifice", positive=True)  # slope of a linear orifice law [m^2]


@lru_cache(maxsize=None)
def _plant_numeric(friction: str, orifice: str):
    if friction == "given":
        Ff = S.F_f
    elif friction == "sliding":
        Ff = _sliding_friction()
    else:
        raise ValueError(f"friction must be 'given' or 'sliding', got {friction!r}")
    area = S.orifice_area if orifice == "plant" else (lambda zz: a_lin * zz)
    f = plant_rhs_with_area(area, Ff)
    xs, us = S.STATES, S.INPUTS
    A = _drop_dirac(f.jacobian(xs))
    B = _drop_dirac(f.jacobian(us))
    args = [list(xs), list(us), S.F_f, sigma_v, a_lin, _param_symbols()]
    return sp.lambdify(args, [A, B, f], modules="numpy", cse=True)


@dataclass(frozen=True)
class PlantJacobian:
    """Jacobians (12a)-(12b) of the full 8-state plant at one point.

    ``A`` (8x8) and ``B`` (8x5) in the state order ``[x_p, v, P_A, P_B, z_1..z_4]`` and input
    order ``[u_v1..u_v4, F_e]``; ``f`` is the right-hand side there.
    """

    A: np.ndarray
    B: np.ndarray
    f: np.ndarray


def plant_jacobian(p: Params, x, u, friction: str = "given", F_f: float = 0.0,
                   orifice: str | float = "plant") -> PlantJacobian:
    """Jacobian of the full plant (1), (3)-(9) at any state ``x`` and input ``u``.

    Parameters
    ----------
    friction : {'given', 'sliding'}
        ``'given'``: friction is the constant ``F_f`` [N] (the Jacobian of the plant
        right-hand side with friction as an input, what the numeric plant evaluates);
        ``'sliding'``: the slip branch of (2) with the sliding direction sign(v) held, so
        dF_f/dv = -C_v.
    orifice : 'plant' or float
        ``'plant'`` uses (7) (kink at z = 0: there the Jacobian takes sign(0) = 0); a number
        [m^2] replaces (7) by the linear law A_v = a z.

    Notes
    -----
    Away from the kinks of (6)-(7) (z = 0, P_d/P_u = P_cr, P_d = P_u) the result equals
    central finite differences of the numeric plant (V11, tests/test_linear.py).
    """
    x = np.asarray(x, float)
    u = np.asarray(u, float)
    if x.shape != (8,) or u.shape != (5,):
        raise ValueError("x must have shape (8,) and u shape (5,)")
    name = "plant" if isinstance(orifice, str) else "linear"
    if isinstance(orifice, str) and orifice != "plant":
        raise ValueError(f"orifice must be 'plant' or a slope in m^2, got {orifice!r}")
    a = 1.0 if name == "plant" else float(orifice)
    sig = float(np.sign(x[1]))
    with np.errstate(invalid="ignore", divide="ignore"):  # untaken Piecewise branches (cse)
        A, B, f = _plant_numeric(friction, name)(x, u, float(F_f), sig, a, _param_values(p))
    out = PlantJacobian(np.array(A, float), np.array(B, float), np.array(f, float).ravel())
    for M in (out.A, out.B, out.f):
        if not np.all(np.isfinite(M)):
            raise ValueError("plant Jacobian has a non-finite entry at this point")
    return out


@lru_cache(maxsize=None)
def _orifice_fns():
    zz = sp.Symbol("z", positive=True)
    A = S.orifice_area(zz)
    dA = _drop_dirac(sp.diff(A, zz))
    args = [zz, _param_symbols()]
    return sp.lambdify(args, A, "numpy"), sp.lambdify(args, dA, "numpy")


def orifice_gains(p: Params = TABLE1, n_grid: int = 20001) -> dict:
    """Linear summaries of the orifice-area fit (7) on 0 < z <= 1, in m^2 per unit opening.

    Returns
    -------
    dict with ``A_v_at_1_m2``, ``A_v_at_0plus_m2`` (the jump at z = 0), ``secant_m2``
    (A_v(1)/1: the line through the origin and z = 1), ``lsq_m2`` (least-squares line
    through the origin over [0, 1]), ``tangent_max_m2`` and ``z_tangent_max`` (steepest
    tangent), ``tangent_at`` (tangent at z = 0.25, 0.5, 0.75, 1), ``lambda_8_m2``.
    """
    fA, fdA = _orifice_fns()
    pv = _param_values(p)
    zg = np.linspace(1.0 / n_grid, 1.0, n_grid)
    Ag = np.asarray(fA(zg, pv), float)
    dAg = np.asarray(fdA(zg, pv), float)
    from scipy.integrate import quad

    num, _ = quad(lambda t: t * float(fA(t, pv)), 0.0, 1.0, limit=200)
    i = int(np.argmax(dAg))
    return {
        "A_v_at_1_m2": float(fA(1.0, pv)),
        "A_v_at_0plus_m2": float(fA(1e-12, pv)),
        "secant_m2": float(fA(1.0, pv)),
        "lsq_m2": 3.0 * num,
        "tangent_max_m2": float(dAg[i]),
        "z_tangent_max": float(zg[i]),
        "tangent_at": {str(zz): float(fdA(zz, pv)) for zz in (0.25, 0.5, 0.75, 1.0)},
        "lambda_8_m2": p.lambda_8,
        "z_grid": zg, "A_v_grid_m2": Ag, "dA_v_grid_m2": dAg,
    }


PLANT_OUTPUT_NAMES = ("x_p", "v", "P_A", "P_B", "F_p")


@dataclass(frozen=True)
class PlantLinearization:
    """LTI model of the full plant about one point: dx = A_c dx + B_c du + f_op.

    States ``[x_p, v, P_A, P_B, z_1..z_4]`` (deviations), inputs ``[u_v1..u_v4, F_e]``,
    outputs ``[x_p, v, P_A, P_B, F_p]`` (deviations; F_p by (3)).
    """

    Ac: np.ndarray
    Bc: np.ndarray
    Cc: np.ndarray
    Dc: np.ndarray
    f_op: np.ndarray
    x_op: np.ndarray
    u_op: np.ndarray
    orifice_slope_m2: float | None
    notes: dict = field(default_factory=dict)

    def continuous(self) -> control.StateSpace:
        return control.ss(self.Ac, self.Bc, self.Cc, self.Dc, states=list(S.STATE_NAMES),
                          inputs=list(S.INPUT_NAMES), outputs=list(PLANT_OUTPUT_NAMES),
                          name="plant_lin")

    def sampled(self, Ts: float) -> control.StateSpace:
        """Zero-order-hold discretization at period ``Ts`` (exact for the LTI model)."""
        return control.sample_system(self.continuous(), Ts, method="zoh", name="plant_lin_d")


def linearize_plant(p: Params = TABLE1, x_op=None, u_op=None, orifice: str | float = "secant",
                    friction: str = "sliding") -> PlantLinearization:
    """Linearize the full 8-state plant, for loop analysis.

    Parameters
    ----------
    x_op, u_op : array, optional
        Default: the rest state at (16), valves closed, F_e = 0.
    orifice : {'secant', 'tangent_max', 'plant'} or float
        (7) has a kink at z = 0 (sign, |z| and a dead band: A_v(0+) ~ 0.03 % of A_v(1)), so
        at closed valves its tangent is meaningless. ``'secant'`` replaces (7) by the line
        A_v = A_v(1) z (the effective gain over the full opening, the plant's counterpart of
        MPC1's lambda_8); ``'tangent_max'`` by its steepest tangent (worst-case gain);
        ``'plant'`` uses (7) itself (the valves must be open at ``x_op``); a float is a slope
        [m^2].
    friction : {'sliding', 'given'}
        'sliding': viscous C_v enters the Jacobian (Coulomb force held as a constant).
    """
    from hpea_analysis.model.plant import equilibrium_state

    x_op = equilibrium_state(p) if x_op is None else np.asarray(x_op, float)
    u_op = np.zeros(5) if u_op is None else np.asarray(u_op, float)
    if orifice == "secant":
        slope = orifice_gains(p)["secant_m2"]
    elif orifice == "tangent_max":
        slope = orifice_gains(p)["tangent_max_m2"]
    elif orifice == "plant":
        slope = None
    else:
        slope = float(orifice)
    J = plant_jacobian(p, x_op, u_op, friction=friction, orifice="plant" if slope is None else slope)
    Fp_row = np.zeros(8)
    Fp_row[2], Fp_row[3] = p.A_A, -p.A_B  # dF_p/d(P_A, P_B), eq. (3)
    Cc = np.vstack([np.eye(4, 8), Fp_row])
    Dc = np.zeros((5, 5))
    return PlantLinearization(J.A, J.B, Cc, Dc, J.f, x_op, u_op, slope,
                              {"orifice": orifice, "friction": friction})


def lift(sys: control.StateSpace, n: int, name: str | None = None) -> control.StateSpace:
    """Discrete system seen at n times its period with the input held over the n samples.

    ``x[k+n] = A^n x[k] + sum_{i<n} A^i B u[k]``, outputs sampled every n samples: exact for a
    fast loop (inner PI at T_s,pi) driven by a slow controller (MPC at n T_s,pi).
    """
    if not sys.isdtime(strict=True):
        raise ValueError("lift needs a discrete-time system")
    A, B, C, D = (np.asarray(M) for M in (sys.A, sys.B, sys.C, sys.D))
    An = np.eye(A.shape[0])
    Bn = np.zeros_like(B)
    for _ in range(n):
        Bn = A @ Bn + B
        An = A @ An
    return control.ss(An, Bn, C, D, sys.dt * n, inputs=sys.input_labels,
                      outputs=sys.output_labels, name=name or f"{sys.name}_x{n}")
