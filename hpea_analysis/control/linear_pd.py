"""The linear two-loop benchmark controller, eqs. (26)-(27) (Section 3.4).

Outer loop at ``settings.Ts`` (:class:`~hpea_analysis.control.settings.LinearPDSettings`,
1 ms, Table 2): feedforward + PD for the desired pneumatic
force (26) and PD for the electric force (27); the closed loop runs the inner PI pressure loop
(20)-(22) on F_p,d (``kind = "force"``, like MPC2/MPC3).

(26)-(27) are typed once, in :func:`hpea_analysis.model.symbolic.linear_laws`, and lambdified here
with the parameter values substituted.

Choices where the paper is silent:

* **Model mass.** (26) prints ``m_L``; the text calls it the *modelled* inertial force, so the
  feedforward uses the model mass ``m_L_hat`` (= m_L in the paper, ``m_L_hat_factor = 1`` of
  the settings).
  The friction feedforward uses ``C_v_hat`` times the *measured* velocity, as printed.
* **Saturation.** The commands are saturated at the actuator limits: |F_e| <= F_e_max (30 N,
  Section 4, "saturations of ... electric actuator force (at ... 30 N)") and F_p,d to the force
  range the pressures can produce, [F_p_min, F_p_max] (a larger F_p,d only winds up the PI
  integral). The unsaturated values are kept in ``Command.info``. With ``saturate=False`` the
  raw law is returned and the closed loop counts every excess as a bound violation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import sympy as sp

from hpea_analysis.model import symbolic as S
from hpea_analysis.params import TABLE1, Params
from hpea_analysis.control.settings import LinearPDSettings
from hpea_analysis.control.base import (KIND_FORCE, Command, CommandInfo, CommandSpace, ControllerStats,
                                        Observation)

__all__ = ["LinearPD", "linear_laws", "x_pd", "v_pd", "a_pd"]

# (26)-(27) live in the sympy model with the rest of the equations; re-exported here.
x_pd, v_pd, a_pd, linear_laws = S.x_pd, S.v_pd, S.a_pd, S.linear_laws


@lru_cache(maxsize=64)
def _lambdified_law(params: Params, settings: LinearPDSettings):
    """(26)-(27) lambdified once per parameter set and settings (the sympy work takes ~0.05 s,
    more than the controller's whole share of an 11 s closed-loop run)."""
    subs = S.param_subs(params, settings.symbol_values(params))
    F_pd, F_e = (e.subs(subs) for e in linear_laws())
    return sp.lambdify([S.x_p, S.v, x_pd, v_pd, a_pd], [F_pd, F_e], "math")


@dataclass
class LinearPD:
    """(26)-(27) at period ``Ts`` implementing :class:`~hpea_analysis.control.base.Controller`.

    Parameters
    ----------
    params : Params
        The plant: force limits, mass and friction the model factors scale.
    settings : LinearPDSettings, optional
        Gains K_P,c, K_D,c, K_P,m, K_D,m (Table 1), model factors, period ``Ts`` (1 ms, Table 2).
    Ts : float, optional
        Sampling period [s]; default ``settings.Ts``.
    saturate : bool
        Saturate the commands at the actuator limits (see the module docstring).
    """

    params: Params = TABLE1
    settings: LinearPDSettings | None = None
    Ts: float | None = None
    saturate: bool = True

    name = "linear"
    kind = KIND_FORCE
    horizon = 0

    def __post_init__(self):
        if self.settings is None:
            self.settings = LinearPDSettings()
        if not isinstance(self.settings, LinearPDSettings):
            raise ValueError(f"settings must be LinearPDSettings, got {type(self.settings).__name__}")
        if self.Ts is None:
            self.Ts = self.settings.Ts
        if not (isinstance(self.Ts, (int, float)) and math.isfinite(self.Ts) and self.Ts > 0):
            raise ValueError(f"Ts = {self.Ts!r} s must be a positive number")
        self._law = _lambdified_law(self.params, self.settings)
        space = CommandSpace.force(self.params)
        self.lower, self.upper = space.lower, space.upper
        self._space = space
        self._bounds = (tuple(float(v) for v in self.lower), tuple(float(v) for v in self.upper))

    def __getstate__(self):  # the lambdified law is rebuilt on unpickling
        return {"params": self.params, "settings": self.settings, "Ts": self.Ts,
                "saturate": self.saturate}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.__post_init__()

    @property
    def command_space(self) -> CommandSpace:
        """F_p,d in [F_p_min, F_p_max], |F_e| <= F_e_max; no rate bounds."""
        return self._space

    @property
    def previous_input(self) -> np.ndarray:
        """No rate bounds: the zero command held before the first sample."""
        return np.zeros(self._space.size)

    def stats(self) -> ControllerStats:
        """No solver: nothing to count."""
        return ControllerStats()

    def reset(self) -> None:
        """The law is static: nothing to forget."""

    def law(self, x_p: float, v: float, x_d: float, v_d: float, a_d: float) -> tuple[float, float]:
        """Unsaturated ``(F_p,d, F_e)`` [N] of (26)-(27)."""
        a, b = self._law(float(x_p), float(v), float(x_d), float(v_d), float(a_d))
        return float(a), float(b)

    def step(self, obs: Observation) -> Command:
        """One sample: (26)-(27) at the current reference sample, saturated if configured."""
        F_pd, F_e = self.law(obs.x_p, obs.v, obs.x_d[0], obs.v_d[0], obs.a_d[0])
        if not (math.isfinite(F_pd) and math.isfinite(F_e)):
            raise ValueError(f"linear controller: non-finite command {[F_pd, F_e]} from observation {obs}")
        (lo0, lo1), (hi0, hi1) = self._bounds
        outside = F_pd < lo0 or F_pd > hi0 or F_e < lo1 or F_e > hi1
        if self.saturate and outside:
            u = np.array([min(max(F_pd, lo0), hi0), min(max(F_e, lo1), hi1)])
        else:
            u = np.array([F_pd, F_e])
        return Command(u=u, kind=KIND_FORCE, status="n/a",
                       info=CommandInfo(F_pd_unsat=F_pd, F_e_unsat=F_e, saturated=outside))
