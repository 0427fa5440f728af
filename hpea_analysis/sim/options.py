"""The closed loop's settings, shared by the HPEA loop and the loop of any protocol plant."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["SimOptions"]


@dataclass(frozen=True)
class SimOptions:
    """Closed-loop settings (all picklable); nothing here is specific to one controller.

    Parameters
    ----------
    velocity : {"state", "backward_difference"}
        Velocity the controller sees: the plant state (default, as the paper's simulation) or
        the backward difference of the measured position over one controller period.
    Ts_pi : float, optional
        Inner PI period [s] for force controllers; default ``params.Ts_pi``.
    x0 : sequence of 8 floats, optional
        Initial plant state; default: at rest at the reference's rest position (a scenario's
        ``start``, a CSV's first x_d) with the pressures of (16).
    duration : float, optional
        Simulated time [s]; default the reference's length.
    """

    velocity: str = "state"
    Ts_pi: float | None = None
    x0: tuple | None = None
    duration: float | None = None

    def describe(self) -> dict[str, Any]:
        """JSON-able summary."""
        return {"velocity": self.velocity, "Ts_pi": self.Ts_pi,
                "x0": None if self.x0 is None else list(self.x0), "duration": self.duration}
