"""What a plant is to the closed loop: named states, inputs and parameters, and a step.

:class:`PlantModel` is the protocol :func:`hpea_analysis.sim.loop.simulate` accepts besides the
HPEA :class:`~hpea_analysis.model.plant.Plant` (which implements it too). A plant written in
plain Python gives :meth:`PlantModel.step`; one that also gives a numba-compiled step
(:attr:`compiled_step`, see :func:`check_plant`) has the loop run it in compiled code between
controller samples. :func:`check_plant` says in one line what a plant lacks.
"""

from __future__ import annotations

from typing import Mapping, Protocol, runtime_checkable

import numpy as np

__all__ = ["PlantModel", "PlantProtocolError", "check_plant", "STEP_OK"]

#: What a compiled step returns when the next state is valid (anything else stops the run).
STEP_OK = 0


class PlantProtocolError(TypeError):
    """An object given as a plant does not follow :class:`PlantModel`."""


@runtime_checkable
class PlantModel(Protocol):
    """A plant: named states, inputs and parameters, and one fixed step.

    Attributes
    ----------
    state_names, input_names : tuple of str
        The state vector's and the input vector's components, in order.
    step_size : float
        The fixed step [s] of :meth:`step` (the loop's clock: controller periods are whole
        multiples of it).

    Optional attributes, used when present:

    ``compiled_step`` and ``compiled_parameters``
        A numba-compiled ``step(x, u, p, dt, out) -> int`` writing the next state into ``out``
        and returning :data:`STEP_OK` (anything else: the state left the plant's domain), with
        ``p`` = ``compiled_parameters`` (a float64 array); must agree with :meth:`step`.
    ``inner_loop(period)``
        For controllers commanding a force (kind ``"force"``): an object with ``period``,
        ``reset()`` and ``input(command, x) -> u`` (Python) that turns the held command into
        the plant's input every ``period``; optionally ``compiled`` and ``compiled_args`` for
        the compiled loop (:class:`hpea_analysis.sim.plant_loop.PressureLoop`).
    """

    state_names: tuple[str, ...]
    input_names: tuple[str, ...]

    @property
    def step_size(self) -> float: ...

    def parameters(self) -> Mapping[str, float]:
        """The plant's parameters by name (SI)."""

    def input_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bound of every input; the loop counts and clips any input beyond."""

    def rest_state(self, position: float) -> np.ndarray:
        """The state at rest at ``position`` (where a reference starts)."""

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The state one :attr:`step_size` after ``x`` with ``u`` held (non-finite: left its domain)."""

    def measure(self, x: np.ndarray) -> Mapping[str, float]:
        """The signals a controller sees at state ``x``, by name (e.g. ``x_p``, ``v``)."""


_METHODS = ("parameters", "input_bounds", "rest_state", "step", "measure")


def check_plant(plant) -> None:
    """Raise :class:`PlantProtocolError` naming what ``plant`` lacks of :class:`PlantModel`."""
    missing = [n for n in ("state_names", "input_names", "step_size") if not hasattr(plant, n)]
    missing += [n for n in _METHODS if not callable(getattr(plant, n, None))]
    if missing:
        raise PlantProtocolError(f"{type(plant).__name__} is not a plant: it lacks {', '.join(missing)} "
                                 "(hpea_analysis.model.protocol.PlantModel)")
    for what in ("state_names", "input_names"):
        names = tuple(getattr(plant, what))
        if not names or not all(isinstance(n, str) and n for n in names) or len(set(names)) != len(names):
            raise PlantProtocolError(f"{type(plant).__name__}.{what} = {names!r}: need distinct non-empty names")
    dt = plant.step_size
    if not (isinstance(dt, (int, float)) and np.isfinite(dt) and dt > 0):
        raise PlantProtocolError(f"{type(plant).__name__}.step_size = {dt!r}: must be a positive number of seconds")
    lo, hi = (np.asarray(b, dtype=float) for b in plant.input_bounds())
    n_u = len(plant.input_names)
    if lo.shape != (n_u,) or hi.shape != (n_u,) or np.isnan(lo).any() or np.isnan(hi).any() or np.any(lo > hi):
        raise PlantProtocolError(f"{type(plant).__name__}.input_bounds(): need two vectors of {n_u} "
                                 f"numbers with lower <= upper, got {lo.tolist()!r}, {hi.tolist()!r}")
    if (getattr(plant, "compiled_step", None) is None) != (getattr(plant, "compiled_parameters", None) is None):
        raise PlantProtocolError(f"{type(plant).__name__}: compiled_step and compiled_parameters "
                                 "go together")
