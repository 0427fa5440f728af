"""Shared constants, written once: the controller names and the paper's Table 2.

A bottom module (it imports nothing from the package). The controller registry
(:mod:`hpea_analysis.control.registry`) registers the four built-in controllers under
:data:`CONTROLLER_NAMES`; installed packages may add others, so code that iterates over "every
controller" uses the registry, and code about the paper's four uses these names.
"""

from __future__ import annotations

__all__ = ["CONTROLLER_NAMES", "MPC_NAMES", "BACKENDS", "FORMULATIONS", "CONTROLLER_LABELS", "PAPER_SOURCE", "PAPER_TABLE2"]

#: The paper's four controllers, in Table 2's order: MPC1-3 (Section 3) and the linear
#: two-loop benchmark (26)-(27).
CONTROLLER_NAMES: tuple[str, ...] = ("mpc1", "mpc2", "mpc3", "linear")
#: The three model predictive controllers.
MPC_NAMES: tuple[str, ...] = CONTROLLER_NAMES[:3]

#: The QP backends behind the guard (:class:`hpea_analysis.control.qp.GuardedQP`'s ``backend=``,
#: each MPC's ``backend`` setting); PIQP, the first, is the default.
BACKENDS: tuple[str, ...] = ("piqp", "daqp")
#: The MPC QP's formulations (``formulation`` setting; the first is the default).
FORMULATIONS: tuple[str, ...] = ("auto", "condensed", "sparse")

#: How tables and figures name them (the paper's own spelling).
CONTROLLER_LABELS: dict[str, str] = {"mpc1": "MPC1", "mpc2": "MPC2", "mpc3": "MPC3", "linear": "Linear"}

PAPER_SOURCE = "Rouzbeh & Bone (2020), Actuators 9(1), Table 2"

#: Table 2 of the paper, in the units printed there.
PAPER_TABLE2: dict[str, dict[str, float]] = {
    "mpc1": {"Ts_ms": 10.0, "rmse_mm": 44.7, "mean_abs_fp_N": 29.73, "mean_abs_fe_N": 11.74,
             "calc_avg_ms": 4.5, "calc_max_ms": 8.5},
    "mpc2": {"Ts_ms": 10.0, "rmse_mm": 29.9, "mean_abs_fp_N": 28.11, "mean_abs_fe_N": 7.78,
             "calc_avg_ms": 3.9, "calc_max_ms": 6.4},
    "mpc3": {"Ts_ms": 10.0, "rmse_mm": 23.9, "mean_abs_fp_N": 28.81, "mean_abs_fe_N": 11.12,
             "calc_avg_ms": 4.3, "calc_max_ms": 7.2},
    "linear": {"Ts_ms": 1.0, "rmse_mm": 53.0, "mean_abs_fp_N": 33.58, "mean_abs_fe_N": 12.24,
               "calc_avg_ms": 0.003, "calc_max_ms": 0.02},
}
