"""How the report names and colours each controller (the report's one copy)."""

from __future__ import annotations

from hpea_analysis.constants import CONTROLLER_LABELS

__all__ = ["LABEL", "COLOR"]

#: Display name of each controller.
LABEL = CONTROLLER_LABELS
#: Line colour of each controller in the figures (matplotlib names).
COLOR = {"mpc1": "tab:blue", "mpc2": "tab:orange", "mpc3": "tab:green", "linear": "tab:red"}
