"""Inner pressure loop: pressure distributor (20), PI law (21), valve distributor (22).

All three laws come from :mod:`hpea_analysis.model.symbolic` with the parameter values
substituted, evaluated by the kernels generated into :mod:`hpea_analysis.model._laws`
(bit-identical to their lambdified form, :func:`hpea_analysis.model.codegen.law_constants`;
module-level numba functions, so their compiled code is cached on disk). One compiled PI step,
:func:`pi_step`, serves both :meth:`PressureController.step` and the compiled closed loop of
:mod:`hpea_analysis.sim.loop`. This module only keeps the PI integral state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numba
import numpy as np

from hpea_analysis.model import _laws
from hpea_analysis.model.codegen import law_constants, law_expressions
from hpea_analysis.params import TABLE1, Params

__all__ = ["PressureLaws", "PressureController", "PI_STATE_SIZE", "pi_step"]

#: PI state vector: [I_A, I_B, e_A(prev), e_B(prev), has_prev (0/1)] ([Pa s], [Pa], flag).
PI_STATE_SIZE = 5

_jit = numba.njit(cache=True, nogil=True)
_distribute = _jit(_laws.pressure_distributor)
_pi_error_integral = _jit(_laws.pi_law_error_integral)
_pi_as_printed = _jit(_laws.pi_law_as_printed)
_omega = _jit(_laws.valve_distributor)


@_jit
def _pi(e, I_e, c, as_printed):  # pragma: no cover
    """(21) in the integral-bound mode of ``gamma_mode`` (``as_printed`` True/False)."""
    if as_printed:
        (u,) = _pi_as_printed(e, I_e, c)
    else:
        (u,) = _pi_error_integral(e, I_e, c)
    return u


@_jit
def pi_step(F_pd, P_A, P_B, h, st, c_dist, c_pi, as_printed, c_omega, out):  # pragma: no cover
    """One sample of the PI pressure loop, (20)-(22), for both chambers.

    Parameters
    ----------
    F_pd : float
        Desired pneumatic force [N].
    P_A, P_B : float
        Measured chamber pressures [Pa].
    h : float
        ``Ts/2`` [s], the trapezoidal weight of the error integral of (21).
    st : numpy.ndarray
        PI state (``PI_STATE_SIZE`` floats, see there), updated in place.
    c_dist, c_pi, as_printed, c_omega
        :attr:`PressureLaws.kernel_args`.
    out : numpy.ndarray
        Receives the four valve commands (charge/vent of A, charge/vent of B) in [0, 1].
    """
    PAd, PBd = _distribute(F_pd, c_dist)
    eA = PAd - P_A
    eB = PBd - P_B
    if st[4] != 0.0:
        st[0] += h * (eA + st[2])
        st[1] += h * (eB + st[3])
    st[2] = eA
    st[3] = eB
    st[4] = 1.0
    ua = _pi(eA, st[0], c_pi, as_printed)
    ub = _pi(eB, st[1], c_pi, as_printed)
    v1, v2 = _omega(ua, c_omega)
    v3, v4 = _omega(ub, c_omega)
    out[0] = v1
    out[1] = v2
    out[2] = v3
    out[3] = v4


@lru_cache(maxsize=64)
def _law_args(params: Params):
    """The constants of (20), (21), (22) for one parameter set (the sympy work takes ~0.1 s)."""
    pi_name = {"error_integral": "pi_law_error_integral", "as_printed": "pi_law_as_printed"}[params.gamma_mode]
    laws = law_expressions(params, ("pressure_distributor", pi_name, "valve_distributor"))
    c = {n: law_constants(n, *e) for n, e in laws.items()}
    return (c["pressure_distributor"], c[pi_name], params.gamma_mode == "as_printed",
            c["valve_distributor"])


@dataclass(frozen=True)
class PressureLaws:
    """Numeric (20), (21), (22) for one parameter set."""

    params: Params = TABLE1

    def __post_init__(self):
        object.__setattr__(self, "_args", _law_args(self.params))

    def __reduce__(self):  # the constants are rebuilt on unpickling
        return (PressureLaws, (self.params,))

    @property
    def kernel_args(self) -> tuple[np.ndarray, np.ndarray, bool, np.ndarray]:
        """``(c_dist, c_pi, as_printed, c_omega)`` of :func:`pi_step`: the constant vectors of
        (20), (21), (22) and the integral-bound mode of (21)."""
        return self._args

    def distribute(self, F_pd: float) -> tuple[float, float]:
        """Desired chamber pressures (P_A,d, P_B,d) [Pa] for a desired force [N], eq. (20)."""
        a, b = _distribute(float(F_pd), self._args[0])
        return float(a), float(b)

    def pi(self, error: float, integral: float) -> float:
        """PI law (21): signed valve command from pressure error [Pa] and error integral [Pa s]."""
        return float(_pi(float(error), float(integral), self._args[1], self._args[2]))

    def omega(self, eps: float) -> tuple[float, float]:
        """Valve distributor (22): (charge, vent) commands in [0, 1]."""
        a, b = _omega(float(eps), self._args[3])
        return float(a), float(b)


class PressureController:
    """The inner PI pressure loop at period ``Ts`` (default ``params.Ts_pi``).

    ``step(F_pd, P_A, P_B)`` returns the four valve commands. The trapezoidal integral of
    (21) starts at zero on the first sample (the sum in (21) runs from eta = 2).
    """

    def __init__(self, params: Params = TABLE1, Ts: float | None = None):
        self.params = params
        self.Ts = params.Ts_pi if Ts is None else Ts
        self.laws = PressureLaws(params)
        self.reset()

    def reset(self):
        """Zero integrals, no previous error (the state the compiled loop starts from too)."""
        self.state = np.zeros(PI_STATE_SIZE)

    @property
    def integral(self) -> np.ndarray:
        """Error integrals I_A, I_B of (21) [Pa s]."""
        return self.state[:2].copy()

    def step(self, F_pd: float, P_A: float, P_B: float) -> np.ndarray:
        if not (math.isfinite(F_pd) and math.isfinite(P_A) and math.isfinite(P_B)):
            raise ValueError(f"non-finite input to the pressure loop: F_pd={F_pd}, P_A={P_A}, P_B={P_B}")
        out = np.empty(4)
        pi_step(float(F_pd), float(P_A), float(P_B), 0.5 * self.Ts, self.state, *self.laws.kernel_args, out)
        return out
