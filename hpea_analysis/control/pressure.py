"""Inner pressure loop: pressure distributor (20), PI law (21), valve distributor (22).

All three laws are lambdified from :mod:`hpea_analysis.model.symbolic` with the parameter values
substituted; this module only keeps the PI integral state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import sympy as sp

from hpea_analysis.model import symbolic as S
from hpea_analysis.params import TABLE1, Params

__all__ = ["PressureLaws", "PressureController"]


@lru_cache(maxsize=64)
def _lambdified_laws(params: Params):
    """(20), (21), (22) lambdified once per parameter set (sympy work takes ~0.1 s)."""
    subs = S.param_subs(params)
    PAd, PBd = S.pressure_distributor()
    dist = sp.lambdify([S.F_pd], [PAd.subs(subs), PBd.subs(subs)], "math")
    pi = sp.lambdify([S.e_sym, S.I_sym], S.pi_law(mode=params.gamma_mode).subs(subs), "math")
    omega = sp.lambdify([S.eps_sym], [e.subs(subs) for e in S.valve_distributor()], "math")
    return dist, pi, omega


@dataclass(frozen=True)
class PressureLaws:
    """Numeric (20), (21), (22) for one parameter set."""

    params: Params = TABLE1

    def __post_init__(self):
        dist, pi, omega = _lambdified_laws(self.params)
        object.__setattr__(self, "_dist", dist)
        object.__setattr__(self, "_pi", pi)
        object.__setattr__(self, "_omega", omega)

    def __reduce__(self):  # lambdified functions are rebuilt on unpickling
        return (PressureLaws, (self.params,))

    def distribute(self, F_pd: float) -> tuple[float, float]:
        """Desired chamber pressures (P_A,d, P_B,d) [Pa] for a desired force [N], eq. (20)."""
        a, b = self._dist(float(F_pd))
        return float(a), float(b)

    def pi(self, error: float, integral: float) -> float:
        """PI law (21): signed valve command from pressure error [Pa] and error integral [Pa s]."""
        return float(self._pi(float(error), float(integral)))

    def omega(self, eps: float) -> tuple[float, float]:
        """Valve distributor (22): (charge, vent) commands in [0, 1]."""
        a, b = self._omega(float(eps))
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
        self._iA = self._iB = 0.0  # trapezoidal error integrals [Pa s], chambers A, B
        self._eA = self._eB = None  # previous errors [Pa]

    @property
    def integral(self) -> np.ndarray:
        """Error integrals I_A, I_B of (21) [Pa s]."""
        return np.array([self._iA, self._iB])

    def step(self, F_pd: float, P_A: float, P_B: float) -> np.ndarray:
        if not (math.isfinite(F_pd) and math.isfinite(P_A) and math.isfinite(P_B)):
            raise ValueError(f"non-finite input to the pressure loop: F_pd={F_pd}, P_A={P_A}, P_B={P_B}")
        laws = self.laws
        PAd, PBd = laws._dist(F_pd)
        eA, eB = PAd - P_A, PBd - P_B
        if self._eA is not None:
            h = 0.5 * self.Ts
            self._iA += h * (eA + self._eA)
            self._iB += h * (eB + self._eB)
        self._eA, self._eB = eA, eB
        v1, v2 = laws._omega(laws._pi(eA, self._iA))
        v3, v4 = laws._omega(laws._pi(eB, self._iB))
        return np.array([v1, v2, v3, v4], dtype=np.float64)
