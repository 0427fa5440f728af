"""The interface between the closed loop (:mod:`hpea_analysis.sim.loop`) and the controllers.

A controller runs at its own period ``Ts``. At each of its samples the closed loop gives it an
:class:`Observation` and receives a :class:`Command`:

* MPC1 commands the four valves and F_e directly (``kind = "valves"``);
* MPC2, MPC3 and the linear controller command the desired pneumatic force F_p,d and F_e
  (``kind = "force"``); the closed loop runs the inner PI pressure loop (20)-(22)
  (:class:`~hpea_analysis.control.pressure.PressureController`) at ``params.Ts_pi``.

Every command reports what happened on the way: solver status, whether a fallback was taken,
and the wall-clock time of the call (measured by the closed loop, not by the controller).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

__all__ = ["Observation", "Command", "Controller", "FALLBACK_NONE", "FALLBACK_SHIFT", "FALLBACK_HOLD"]

FALLBACK_NONE = ""
FALLBACK_SHIFT = "shifted_plan"  # previous solution shifted by one sample
FALLBACK_HOLD = "hold"  # previous applied input held


@dataclass(frozen=True)
class Observation:
    """What a controller sees at sample time ``t`` [s].

    Parameters
    ----------
    t : float
        Time [s].
    x_p, v : float
        Measured position [m] and velocity [m/s].
    P_A, P_B : float
        Measured absolute chamber pressures [Pa].
    F_p : float
        Pneumatic force from the measured pressures, eq. (3) [N].
    x_d, v_d, a_d : ndarray
        Reference position [m], velocity [m/s], acceleration [m/s^2] at this sample and the
        next samples of the controller's own period (preview, length >= 1; MPCs get N_p + 1).
    """

    t: float
    x_p: float
    v: float
    P_A: float
    P_B: float
    F_p: float
    x_d: np.ndarray
    v_d: np.ndarray
    a_d: np.ndarray


@dataclass(frozen=True)
class Command:
    """A controller's output for one sample.

    ``u`` is ``[u_v1, u_v2, u_v3, u_v4, F_e]`` for ``kind == "valves"`` and ``[F_pd, F_e]`` for
    ``kind == "force"``. ``status`` is the solver's status text ("solved" for a QP solved and
    verified, "n/a" for a controller without a solver). ``fallback`` names the fallback taken
    (empty when none). ``info`` holds further per-sample figures (iterations, solver time, slack).
    """

    u: np.ndarray
    kind: str
    status: str = "n/a"
    fallback: str = FALLBACK_NONE
    info: dict = field(default_factory=dict)


class Controller(Protocol):
    """What the closed loop needs of a controller."""

    name: str
    Ts: float
    kind: str  # "valves" or "force"
    horizon: int  # samples of reference preview needed beyond the current one (0 for linear)

    def reset(self) -> None:
        """Forget all internal state (called once before a run)."""

    def step(self, obs: Observation) -> Command:
        """Compute the command for one sample; never return a non-finite command."""
