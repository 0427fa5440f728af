"""Linear models from the sympy derivation: Jacobians (12), Euler (13), operating point (16).

Every matrix here is produced by differentiating the expressions of
:mod:`hpea_analysis.symbolic`; nothing is re-typed. Each model is returned as a
:class:`LinearModel` holding a python-control discrete-time ``StateSpace`` (``dt = T_s``),
the continuous matrices, the operating point and the affine term ``T_s f(x_op, u_op)`` of (17).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import control
import numpy as np
import sympy as sp

from . import symbolic as S
from .params import TABLE1, Params

__all__ = ["OperatingPoint", "LinearModel", "operating_point", "symbolic_jacobians",
           "euler", "mpc1_model", "mpc2_model", "mpc3_model", "model_for"]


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
    Ad, Bd = euler(Ac, Bc, Ts)
    sys = control.ss(Ad, Bd, Cc, Dc, Ts, states=list(state_names), inputs=list(input_names),
                     outputs=list(output_names), name=name)
    return LinearModel(name, sys, Ac, Bc, Cc, Dc, Ts, np.asarray(x_op, float),
                       np.asarray(u_op, float), Ts * f_op, tuple(state_names),
                       tuple(input_names), tuple(output_names), notes or {})


@lru_cache(maxsize=1)
def _mpc1_sym():
    return S.mpc1_model()


def mpc1_model(p: Params = TABLE1, op: OperatingPoint | None = None, Ts: float | None = None) -> LinearModel:
    """MPC1's linear model (A1)-(A3) from the derivation, about ``op`` (default (16)).

    States (15a) ``[dP_A, dP_B, dx_p, dv]``, inputs (15b) ``[du_v1..du_v4, dF_e]``,
    outputs (15c) ``[dx_p, (dP_A + dP_B)/2]``.
    """
    op = operating_point(p) if op is None else op
    Ts = p.Ts_mpc if Ts is None else Ts
    xs, us, f, g = _mpc1_sym()
    point = dict(zip(list(xs), op.x_mpc1)) | dict(zip(list(us), op.u_mpc1))
    return _build("mpc1", xs, us, f, g, S.param_subs(p), point, Ts,
                  ("dP_A", "dP_B", "dx_p", "dv"), ("du_v1", "du_v2", "du_v3", "du_v4", "dF_e"),
                  ("dx_p", "dP_avg"), op.x_mpc1, op.u_mpc1)


def mpc2_model(p: Params = TABLE1, Ts: float | None = None) -> LinearModel:
    """MPC2's model (A4)-(A6): states [x_p, v], inputs [F_p,d, F_e], output x_p."""
    Ts = p.Ts_mpc if Ts is None else Ts
    xs, us, f, g = S.mpc2_model()
    point = {s: 0.0 for s in list(xs) + list(us)}
    return _build("mpc2", xs, us, f, g, S.param_subs(p), point, Ts, ("x_p", "v"),
                  ("F_pd", "F_e"), ("x_p",), np.zeros(2), np.zeros(2))


def mpc3_model(p: Params = TABLE1, Ts: float | None = None) -> LinearModel:
    """MPC3's model (A7)-(A9): states [x_p, v, F_p] (25), inputs [F_p,d, F_e], output x_p."""
    Ts = p.Ts_mpc if Ts is None else Ts
    xs, us, f, g = S.mpc3_model()
    point = {s: 0.0 for s in list(xs) + list(us)}
    return _build("mpc3", xs, us, f, g, S.param_subs(p), point, Ts, ("x_p", "v", "F_p"),
                  ("F_pd", "F_e"), ("x_p",), np.zeros(3), np.zeros(2))


def model_for(name: str, p: Params = TABLE1) -> LinearModel:
    """The prediction model of controller ``name`` in {'mpc1', 'mpc2', 'mpc3'}."""
    try:
        return {"mpc1": mpc1_model, "mpc2": mpc2_model, "mpc3": mpc3_model}[name](p)
    except KeyError:
        raise ValueError(f"no linear model for controller {name!r}") from None
