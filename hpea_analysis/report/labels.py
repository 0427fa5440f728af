"""How the report names and colours each controller (the report's one copy)."""

from __future__ import annotations

__all__ = ["LABEL", "COLOR"]

#: Display name of each controller.
LABEL = {"mpc1": "MPC1", "mpc2": "MPC2", "mpc3": "MPC3", "linear": "Linear"}
#: Line colour of each controller in the figures (matplotlib names).
COLOR = {"mpc1": "tab:blue", "mpc2": "tab:orange", "mpc3": "tab:green", "linear": "tab:red"}
