"""How the report names, colours and draws each controller (the report's one copy).

The paper's four keep the paper's spelling (:data:`~hpea_analysis.constants.CONTROLLER_LABELS`);
our own controller (``ofmpc``, :mod:`hpea_analysis.control.offset_free`) is labelled
"Offset-free MPC (ours)" and drawn in a style none of the paper's four uses (black, dashed), so
a figure never mixes it up with them.
"""

from __future__ import annotations

from hpea_analysis.constants import CONTROLLER_LABELS
from hpea_analysis.control.offset_free import LABEL as OFMPC_LABEL
from hpea_analysis.control.offset_free import NAME as OFMPC

__all__ = ["LABEL", "COLOR", "LINESTYLE", "OFMPC", "OFMPC_LABEL"]

#: Display name of each controller: the paper's four, then ours.
LABEL = {**CONTROLLER_LABELS, OFMPC: OFMPC_LABEL}
#: Line colour of each controller in the figures (matplotlib names).
COLOR = {"mpc1": "tab:blue", "mpc2": "tab:orange", "mpc3": "tab:green", "linear": "tab:red", OFMPC: "black"}
#: Line style of each controller (ours dashed: apart from the paper's solid lines).
LINESTYLE = {"mpc1": "-", "mpc2": "-", "mpc3": "-", "linear": "-", OFMPC: "--"}
