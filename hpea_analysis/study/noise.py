"""Sensor noise, encoder quantization and measurement delay, as a controller wrapper.

:class:`NoisyController` wraps any :class:`~hpea_analysis.control.base.Controller` and changes
the :class:`~hpea_analysis.control.base.Observation` before the wrapped controller sees it; the
closed loop (:func:`hpea_analysis.sim.loop.simulate`) is unchanged and still measures the
plant without noise. Per controller sample, in this order:

1. position: ``x_p + n_x``, ``n_x ~ N(0, position_sigma_m^2)``, then quantized to the encoder
   step ``q``: ``q * round(x / q)`` (``q = 0``: no quantization);
2. pressures: ``P_A + n_A``, ``P_B + n_B``, each ``~ N(0, pressure_sigma_Pa^2)``; ``F_p`` is
   recomputed from the noisy pressures by eq. (3) (the controller's own computation);
3. delay: the controller receives the measurement (position, velocity, pressures, F_p) taken
   ``delay_samples`` of its periods earlier (the first measurement is repeated at the start);
   time and reference preview are current.

The velocity is passed as the loop measured it (the plant state, or the loop's backward
difference of the true position): the paper's controllers take the velocity as measured.
The generator is re-seeded by :meth:`NoisyController.reset` (the loop calls it first), so a
run is a pure function of its seed.
"""

from __future__ import annotations

from collections import deque
from dataclasses import replace

import numpy as np

from hpea_analysis.control.base import Observation
from hpea_analysis.model.plant import Plant
from hpea_analysis.params import Params
from hpea_analysis.study.spec import NoiseSpec

__all__ = ["NoisyController", "with_noise"]


class NoisyController:
    """A controller that sees noisy, quantized, delayed measurements (module docstring).

    Parameters
    ----------
    inner : Controller
        The wrapped controller.
    noise : NoiseSpec
    seed : sequence of int
        Entropy of the noise generator (``numpy.random.SeedSequence``).
    params : Params
        The nominal plant (areas for eq. (3)).
    """

    def __init__(self, inner, noise: NoiseSpec, seed, params: Params):
        self.inner = inner
        self.noise = noise
        self.seed = tuple(int(s) for s in seed)
        self._plant = Plant(params)
        self._x = np.zeros(8)
        self._buf: deque = deque()
        self._rng = np.random.default_rng(np.random.SeedSequence(self.seed))

    # the Controller protocol, delegated
    @property
    def name(self) -> str:
        return self.inner.name

    @property
    def Ts(self) -> float:
        return self.inner.Ts

    @property
    def horizon(self) -> int:
        return self.inner.horizon

    @property
    def command_space(self):
        return self.inner.command_space

    @property
    def previous_input(self):
        return self.inner.previous_input

    def stats(self):
        return self.inner.stats()

    def reset(self) -> None:
        self._rng = np.random.default_rng(np.random.SeedSequence(self.seed))
        self._buf.clear()
        self.inner.reset()

    def measure(self, obs: Observation) -> Observation:
        """The observation after noise, quantization and delay (advances the generator)."""
        n = self.noise
        x_p, P_A, P_B = obs.x_p, obs.P_A, obs.P_B
        if n.position_sigma_m > 0:
            x_p = x_p + float(self._rng.normal(0.0, n.position_sigma_m))
        if n.encoder_resolution_m > 0:
            x_p = n.encoder_resolution_m * round(x_p / n.encoder_resolution_m)
        F_p = obs.F_p
        if n.pressure_sigma_Pa > 0:
            P_A = P_A + float(self._rng.normal(0.0, n.pressure_sigma_Pa))
            P_B = P_B + float(self._rng.normal(0.0, n.pressure_sigma_Pa))
            self._x[0], self._x[1], self._x[2], self._x[3] = x_p, obs.v, P_A, P_B
            F_p = self._plant.pneumatic_force(self._x)
        meas = (x_p, obs.v, P_A, P_B, F_p)
        if n.delay_samples > 0:
            if not self._buf:
                self._buf.extend([meas] * n.delay_samples)
            self._buf.append(meas)
            meas = self._buf.popleft()
        return replace(obs, x_p=meas[0], v=meas[1], P_A=meas[2], P_B=meas[3], F_p=meas[4])

    def step(self, obs: Observation):
        return self.inner.step(self.measure(obs))


def with_noise(controller, noise: NoiseSpec, seed, params: Params):
    """``controller`` itself when ``noise`` is inactive, else wrapped in :class:`NoisyController`."""
    return NoisyController(controller, noise, seed, params) if noise.active else controller
