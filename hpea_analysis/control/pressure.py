"""Inner pressure loop: pressure distributor (20), PI law (21), valve distributor (22).

All three laws come from :mod:`hpea_analysis.model.symbolic` with the parameter values
substituted, compiled by :func:`hpea_analysis.model.codegen.numeric_kernel` (bit-identical to
their lambdified form); one compiled PI step (:attr:`PressureLaws.step_kernel`) serves both
:meth:`PressureController.step` and the compiled closed loop of :mod:`hpea_analysis.sim.loop`.
This module only keeps the PI integral state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numba
import numpy as np

from hpea_analysis.model import symbolic as S
from hpea_analysis.model.codegen import numeric_kernel
from hpea_analysis.params import TABLE1, Params

__all__ = ["PressureLaws", "PressureController", "PI_STATE_SIZE"]

#: PI state vector: [I_A, I_B, e_A(prev), e_B(prev), has_prev (0/1)] ([Pa s], [Pa], flag).
PI_STATE_SIZE = 5


@lru_cache(maxsize=16)
def _step_kernel(dist, pi, omega):
    """The compiled PI step for one structure of (20)-(22) (see :meth:`PressureLaws.step_kernel`)."""

    @numba.njit(nogil=True)
    def pi_step(F_pd, P_A, P_B, h, st, c_dist, c_pi, c_omega, out):  # pragma: no cover
        PAd, PBd = dist(F_pd, c_dist)
        eA = PAd - P_A
        eB = PBd - P_B
        if st[4] != 0.0:
            st[0] += h * (eA + st[2])
            st[1] += h * (eB + st[3])
        st[2] = eA
        st[3] = eB
        st[4] = 1.0
        (ua,) = pi(eA, st[0], c_pi)
        (ub,) = pi(eB, st[1], c_pi)
        v1, v2 = omega(ua, c_omega)
        v3, v4 = omega(ub, c_omega)
        out[0] = v1
        out[1] = v2
        out[2] = v3
        out[3] = v4

    return pi_step


@lru_cache(maxsize=64)
def _compiled_laws(params: Params):
    """(20), (21), (22) compiled once per parameter set (the sympy work takes ~0.1 s)."""
    subs = S.param_subs(params)
    PAd, PBd = S.pressure_distributor()
    dist = numeric_kernel([S.F_pd], (PAd.subs(subs), PBd.subs(subs)))
    pi = numeric_kernel([S.e_sym, S.I_sym], (S.pi_law(mode=params.gamma_mode).subs(subs),))
    omega = numeric_kernel([S.eps_sym], tuple(e.subs(subs) for e in S.valve_distributor()))
    # compile now, not in a timed sample
    _step_kernel(dist[0], pi[0], omega[0])(0.0, 1e5, 1e5, 1e-3, np.zeros(PI_STATE_SIZE), dist[1],
                                           pi[1], omega[1], np.empty(4))
    return dist, pi, omega


@dataclass(frozen=True)
class PressureLaws:
    """Numeric (20), (21), (22) for one parameter set."""

    params: Params = TABLE1

    def __post_init__(self):
        dist, pi, omega = _compiled_laws(self.params)
        object.__setattr__(self, "_dist", dist)
        object.__setattr__(self, "_pi", pi)
        object.__setattr__(self, "_omega", omega)

    def __reduce__(self):  # compiled kernels are rebuilt on unpickling
        return (PressureLaws, (self.params,))

    @property
    def step_kernel(self):
        """The compiled PI step ``f(F_pd, P_A, P_B, h, st, c_dist, c_pi, c_omega, out)``.

        ``st`` is the PI state (``PI_STATE_SIZE`` floats, see there; updated in place),
        ``h = Ts/2`` the trapezoidal weight of (21), ``out`` receives the four valve commands.
        """
        return _step_kernel(self._dist[0], self._pi[0], self._omega[0])

    @property
    def constants(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The constant vectors of (20), (21), (22) for :attr:`step_kernel`."""
        return self._dist[1], self._pi[1], self._omega[1]

    def distribute(self, F_pd: float) -> tuple[float, float]:
        """Desired chamber pressures (P_A,d, P_B,d) [Pa] for a desired force [N], eq. (20)."""
        a, b = self._dist[0](float(F_pd), self._dist[1])
        return float(a), float(b)

    def pi(self, error: float, integral: float) -> float:
        """PI law (21): signed valve command from pressure error [Pa] and error integral [Pa s]."""
        (u,) = self._pi[0](float(error), float(integral), self._pi[1])
        return float(u)

    def omega(self, eps: float) -> tuple[float, float]:
        """Valve distributor (22): (charge, vent) commands in [0, 1]."""
        a, b = self._omega[0](float(eps), self._omega[1])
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
        self._kernel = self.laws.step_kernel
        self._consts = self.laws.constants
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
        cd, cp, co = self._consts
        self._kernel(float(F_pd), float(P_A), float(P_B), 0.5 * self.Ts, self.state, cd, cp, co, out)
        return out
