"""The controller names the benchmark measures (the project's :mod:`hpea_analysis.constants`) and
how its text tables label them."""

from __future__ import annotations

from hpea_analysis.constants import CONTROLLER_LABELS, CONTROLLER_NAMES, MPC_NAMES

__all__ = ["CONTROLLERS", "MPCS", "LABEL"]

CONTROLLERS = CONTROLLER_NAMES
MPCS = MPC_NAMES
LABEL = CONTROLLER_LABELS
