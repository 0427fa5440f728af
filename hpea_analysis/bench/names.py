"""The controller names the benchmark measures and how its tables label them.

One copy for the bench (the lead unifies the project's controller names at merge)."""

from __future__ import annotations

__all__ = ["CONTROLLERS", "MPCS", "LABEL"]

CONTROLLERS = ("mpc1", "mpc2", "mpc3", "linear")
MPCS = ("mpc1", "mpc2", "mpc3")
LABEL = {"mpc1": "MPC1", "mpc2": "MPC2", "mpc3": "MPC3", "linear": "Linear"}
