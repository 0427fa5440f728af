"""The controller samples of a closed-loop run, rebuilt for replay."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hpea_analysis.control.base import Observation

__all__ = ["SampleSet", "samples_from_run"]


@dataclass(frozen=True, eq=False)
class SampleSet:
    """The controller samples of one closed-loop run, as the controller saw them.

    ``observations[j]`` is what the loop gave the controller at its ``j``-th sample,
    ``u_prev[j]`` the command applied before it (absolute; the controller's ``u_init`` for
    ``j = 0`` is not known here and is NaN), ``commands[j]`` what the controller returned.
    """

    controller: str
    Ts: float
    observations: tuple
    u_prev: np.ndarray
    commands: np.ndarray
    source: str

    def __len__(self) -> int:
        return len(self.observations)


def samples_from_run(result, reference, horizon: int) -> SampleSet:
    """Rebuild the observations of a :class:`~hpea_analysis.sim.loop.ClosedLoopResult`.

    The loop samples the controller every ``Ts / dt_plant`` plant steps with the plant state
    at that step (velocity from the state), F_p by (3) from the same state, and the reference
    window of ``horizon + 1`` samples at the controller's period (``Reference.window``), so the
    observations are rebuilt exactly from the per-step records; :func:`time_controller`
    checks this by comparing the replayed commands with the recorded ones.

    Parameters
    ----------
    result : ClosedLoopResult
        A run with ``options["velocity"] == "state"``.
    reference : Reference
        The run's reference on the plant grid (``scenarios.as_reference(source, dt_plant)``).
    horizon : int
        The controller's preview beyond the current sample (``Controller.horizon``).
    """
    if result.options.get("velocity", "state") != "state":
        raise ValueError("samples_from_run needs a run whose controller saw the state velocity")
    n_ctrl = int(round(result.Ts / result.dt_plant))
    obs = []
    for j in range(len(result.t_ctrl)):
        k = j * n_ctrl
        xd, vd, ad = reference.window(k, n_ctrl, int(horizon) + 1)
        obs.append(Observation(t=k * result.dt_plant, x_p=float(result.x_p[k]), v=float(result.v[k]),
                               P_A=float(result.P_A[k]), P_B=float(result.P_B[k]),
                               F_p=float(result.F_p[k]), x_d=xd, v_d=vd, a_d=ad))
    ca = np.asarray(result.cmd_applied, float)
    u_prev = np.vstack([np.full((1, ca.shape[1]), np.nan), ca[:-1]]) if len(ca) else ca
    return SampleSet(result.controller, float(result.Ts), tuple(obs), u_prev,
                     np.asarray(result.cmd, float).copy(), str(result.source))
