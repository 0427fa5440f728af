"""Compile and warm every kernel a closed loop calls before any timed loop.

In a fresh process the first call of a numba kernel compiles it (or loads it from the on-disk
cache), and the first QP solve of a process pays the solver's own first-use costs. Inside a
timed loop that lands in the first controller sample: on a fresh clone Table 2 showed MPC3's
maximum calculation time as about 1,160 ms. :func:`warm_up` pays these costs beforehand on
*throw-away* objects: a controller built afresh from the same name, plant and settings, a
pressure loop (20)-(22) and a plant, fed throw-away observations. Nothing of them is
returned or kept, and the objects a run uses are built separately, so a warm-up cannot
change a run's results (the kernels are pure functions; the golden runs, V23, check it).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from hpea_analysis.control.base import KIND_FORCE, Observation
from hpea_analysis.control.pressure import PressureController
from hpea_analysis.control.registry import build
from hpea_analysis.model.plant import Plant, equilibrium_state
from hpea_analysis.params import TABLE1, Params

__all__ = ["WARMUP_SAMPLES", "WARMUP_OFFSETS_M", "WarmUp", "warm_up"]

#: Throw-away controller samples per warm-up (the first compiles, the rest take the solver
#: through a few active sets).
WARMUP_SAMPLES = 8
#: Reference offsets [m] of the throw-away previews, cycled over the samples: at rest, a
#: step up, a step down (the QP's bounds become active on the larger ones).
WARMUP_OFFSETS_M = (0.0, 0.02, -0.02, 0.05)


@dataclass(frozen=True)
class WarmUp:
    """What one :func:`warm_up` did.

    Parameters
    ----------
    controller : str
        The registered name warmed.
    samples : int
        Throw-away controller calls made.
    statuses : dict
        Their statuses, counted (a warm-up's solver failure is shown, never hidden; it does
        not affect the run).
    wall_s : float
        Wall-clock time of the whole warm-up [s].
    first_call_ms : float
        Wall-clock time of the first throw-away controller call [ms] (where a cold start
        shows: compilation, cache loading).
    """

    controller: str
    samples: int
    statuses: dict
    wall_s: float
    first_call_ms: float

    def to_json(self) -> dict:
        return {"controller": self.controller, "samples": self.samples, "statuses": dict(self.statuses),
                "wall_s": self.wall_s, "first_call_ms": self.first_call_ms}


def warm_up(name: str, params: Params = TABLE1, settings=None, samples: int = WARMUP_SAMPLES) -> WarmUp:
    """Compile and warm the kernels of controller ``name`` on throw-away objects.

    Builds a second controller ``build(name, params, settings)`` (never the one a run uses),
    calls its ``step`` ``samples`` times on observations of the rest state (eq. (16)'s
    equilibrium at ``x_p = 0``) with reference previews offset by :data:`WARMUP_OFFSETS_M`,
    steps a throw-away pressure loop (20)-(22) for force-commanding controllers, and advances
    a throw-away plant one step. Everything built here is dropped on return.

    Parameters
    ----------
    name : str
        A registered controller name (:func:`hpea_analysis.control.registry.build`).
    params : Params
        The plant.
    settings : optional
        The controller's settings (default: its Table 1 values).
    samples : int
        Throw-away controller calls (>= 1).

    Returns
    -------
    WarmUp
    """
    if samples < 1:
        raise ValueError(f"samples = {samples}: at least one warm-up call is needed")
    t_all = time.perf_counter()
    ctrl = build(name, params, settings)
    ctrl.reset()
    plant = Plant(params)
    x = equilibrium_state(params, 0.0)
    n_prev = int(getattr(ctrl, "horizon", 0)) + 1
    statuses: dict[str, int] = {}
    first_ms = float("nan")
    for k in range(samples):
        xd = np.full(n_prev, WARMUP_OFFSETS_M[k % len(WARMUP_OFFSETS_M)])
        obs = Observation.from_state(params, x, xd, t=k * ctrl.Ts)
        t0 = time.perf_counter_ns()
        cmd = ctrl.step(obs)
        if k == 0:
            first_ms = (time.perf_counter_ns() - t0) * 1e-6
        statuses[cmd.status] = statuses.get(cmd.status, 0) + 1
    u = np.zeros(5)
    if ctrl.command_space.kind == KIND_FORCE:
        pi = PressureController(params)
        u[:4] = pi.step(0.0, float(x[2]), float(x[3]))
    plant.advance(x, u, n_steps=1)
    plant.pneumatic_force(x)
    return WarmUp(name, samples, statuses, time.perf_counter() - t_all, first_ms)
