"""The linear two-loop benchmark controller, eqs. (26)-(27) (Section 3.4).

Outer loop at ``settings.Ts`` (:class:`~hpea_analysis.control.settings.LinearPDSettings`,
1 ms, Table 2): feedforward + PD for the desired pneumatic
force (26) and PD for the electric force (27); the closed loop runs the inner PI pressure loop
(20)-(22) on F_p,d (``kind = "force"``, like MPC2/MPC3).

(26)-(27) are typed once, in :func:`hpea_analysis.model.symbolic.linear_laws`, and evaluated here
with the parameter values substituted, as a term table
(:func:`hpea_analysis.model.codegen.affine_table`, bit-identical to their lambdified form) read
by one module-level compiled kernel, :func:`linear_step` (its compiled code cached on disk).
The step with its saturation (:attr:`LinearPD.compiled_law`) serves both :meth:`LinearPD.step`
and the compiled closed loop, which runs a whole linear-controller run in one call.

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

import numba
import numpy as np

from hpea_analysis.model import symbolic as S
from hpea_analysis.model.codegen import affine_table, affine_value
from hpea_analysis.params import TABLE1, Params
from hpea_analysis.control.settings import LinearPDSettings
from hpea_analysis.control.base import (KIND_FORCE, Command, CommandInfo, CommandSpace, ControllerStats,
                                        Observation)

__all__ = ["LinearPD", "AffineLaw", "linear_step", "linear_laws", "x_pd", "v_pd", "a_pd"]

# (26)-(27) live in the sympy model with the rest of the equations; re-exported here.
x_pd, v_pd, a_pd, linear_laws = S.x_pd, S.v_pd, S.a_pd, S.linear_laws


@lru_cache(maxsize=64)
def _law_table(params: Params, settings: LinearPDSettings) -> np.ndarray:
    """The term table of (26)-(27), once per parameter set and settings (the sympy work takes
    ~0.05 s, more than the controller's whole share of an 11 s closed-loop run)."""
    subs = S.param_subs(params, settings.symbol_values(params))
    table = affine_table([S.x_p, S.v, x_pd, v_pd, a_pd], tuple(e.subs(subs) for e in linear_laws()),
                         "(26)-(27)")
    table.setflags(write=False)
    z = np.zeros(2)
    linear_step(0.0, 0.0, 0.0, 0.0, 0.0, table, z, z, True, np.empty(4))  # compile (or load) now,
    return table                                                          # not in a timed sample


@numba.njit(cache=True, nogil=True)
def linear_step(x_p, v, x_d, v_d, a_d, table, lower, upper, saturate, out):  # pragma: no cover
    """One sample of (26)-(27) with its saturation, compiled (:class:`AffineLaw`).

    Writes ``out = [F_p,d, F_e, F_p,d unsaturated, F_e unsaturated]`` [N] from the measured
    position [m] and velocity [m/s] and the reference sample (x_d [m], v_d [m/s],
    a_d [m/s^2]); returns whether the law left ``[lower, upper]``.
    """
    args = np.empty(5)
    args[0] = x_p
    args[1] = v
    args[2] = x_d
    args[3] = v_d
    args[4] = a_d
    F_pd = affine_value(table, 0, args)
    F_e = affine_value(table, 1, args)
    out[2] = F_pd
    out[3] = F_e
    outside = F_pd < lower[0] or F_pd > upper[0] or F_e < lower[1] or F_e > upper[1]
    if saturate and outside:
        out[0] = min(max(F_pd, lower[0]), upper[0])
        out[1] = min(max(F_e, lower[1]), upper[1])
    else:
        out[0] = F_pd
        out[1] = F_e
    return outside


@dataclass(frozen=True)
class AffineLaw:
    """A controller's law, affine in the measurement and the reference sample, as data the
    closed loop evaluates without Python (:func:`linear_step`).

    The loop recognises a controller with a ``compiled_law`` attribute of this type (by
    protocol: the attributes below) and then runs the whole closed loop in one compiled call;
    the controller's :meth:`step` calls the same kernel, so both paths give the same bits.

    ``table`` is the term table (:func:`hpea_analysis.model.codegen.affine_table`) of
    ``(F_p,d, F_e)`` [N] in the arguments ``(x_p, v, x_d, v_d, a_d)`` (m, m/s, m, m/s, m/s^2);
    ``lower``/``upper`` are the command bounds [N], ``saturate`` whether the law saturates at
    them.
    """

    table: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    saturate: bool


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
        table = _law_table(self.params, self.settings)
        space = CommandSpace.force(self.params)
        self.lower, self.upper = space.lower, space.upper
        self._space = space
        self.compiled_law = AffineLaw(table, np.ascontiguousarray(self.lower, dtype=np.float64),
                                      np.ascontiguousarray(self.upper, dtype=np.float64),
                                      bool(self.saturate))

    def __getstate__(self):  # the compiled law is rebuilt on unpickling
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
        out = self._evaluate(x_p, v, x_d, v_d, a_d)[1]
        return float(out[2]), float(out[3])

    def _evaluate(self, x_p, v, x_d, v_d, a_d):
        cl = self.compiled_law
        out = np.empty(4)
        outside = linear_step(float(x_p), float(v), float(x_d), float(v_d), float(a_d), cl.table,
                              cl.lower, cl.upper, cl.saturate, out)
        return bool(outside), out

    def step(self, obs: Observation) -> Command:
        """One sample: (26)-(27) at the current reference sample, saturated if configured."""
        outside, out = self._evaluate(obs.x_p, obs.v, obs.x_d[0], obs.v_d[0], obs.a_d[0])
        F_pd, F_e = float(out[2]), float(out[3])
        if not (math.isfinite(F_pd) and math.isfinite(F_e)):
            raise ValueError(f"linear controller: non-finite command {[F_pd, F_e]} from observation {obs}")
        u = out[:2].copy()
        return Command(u=u, kind=KIND_FORCE, status="n/a",
                       info=CommandInfo(F_pd_unsat=F_pd, F_e_unsat=F_e, saturated=outside))
