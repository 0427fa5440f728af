"""One run of a study: a pure function of its :class:`~hpea_analysis.study.plan.RunInput` -> one row.

The controller is built on the nominal plant (``ri.nominal``: its model) and runs on the drawn
plant (``ri.plant``): model-plant mismatch. Its measurements pass through
:mod:`hpea_analysis.study.noise`. The row holds the Table 2 figures and what a study compares
(:data:`ROW_FIGURES`); the wall-clock figures are kept apart in :data:`TIMING_FIELDS` (they are
the only fields that differ between two runs of the same input).

Energy. The electric energy would need the linear motor's force constant and winding
resistance (copper loss ``R (F_e / K_f)^2``). The paper names the motor (Aerotech BLMC-92,
Section 4) but gives neither, and no datasheet value could be found offline; instead each
actuator's mechanical work is reported: positive work ``int max(F v, 0) dt`` and net work
``int F v dt`` [J] for F_p and F_e (:data:`ENERGY_NOTE`).

Air. ``ClosedLoopResult.air_mass_kg`` holds the mass through valves 1-4 integrated by the
plant (V1: supply -> A, V2: A -> atmosphere, V3: supply -> B, V4: B -> atmosphere,
:mod:`hpea_analysis.model.symbolic`); the air consumed is what valves 1 and 3 take from the
supply, in grams and in standard litres (ISO 8778 standard reference atmosphere: 100 kPa,
20 degC, dry air with Table 1's R).
"""

from __future__ import annotations

import time
import traceback

import numpy as np

from hpea_analysis.analysis.metrics import saturation_fractions, summary, timing_counts
from hpea_analysis.control.registry import build
from hpea_analysis.model.plant import Plant
from hpea_analysis.sim.loop import SimOptions, simulate
from hpea_analysis.study.noise import with_noise
from hpea_analysis.study.plan import RunInput

__all__ = ["run_one", "run_batch", "mechanical_work_J", "ROW_FIGURES", "TIMING_FIELDS",
           "ENERGY_NOTE", "STANDARD_PRESSURE_PA", "STANDARD_TEMPERATURE_K"]

#: ISO 8778 standard reference atmosphere (the "ANR" of pneumatic flow ratings).
STANDARD_PRESSURE_PA = 100_000.0
STANDARD_TEMPERATURE_K = 293.15

ENERGY_NOTE = ("electric energy not computed: the paper's motor (Aerotech BLMC-92) force constant "
               "and winding resistance are not in the paper and no datasheet value was found; "
               "each actuator's mechanical work is reported instead")

#: Scalar figures of a row that a summary takes distributions of.
ROW_FIGURES = ("rmse_mm", "max_abs_error_mm", "mean_abs_fp_N", "mean_abs_fe_N", "air_g",
               "air_std_L", "work_pos_fp_J", "work_pos_fe_J", "work_net_fp_J", "work_net_fe_J",
               "valve_at_1_steps", "fe_at_limit_steps", "valve_saturation_events",
               "fe_saturation_events", "solver_failures", "fallbacks", "bound_violations")

#: Wall-clock fields (kept out of the deterministic row).
TIMING_FIELDS = ("calc_avg_ms", "calc_p99_ms", "calc_max_ms", "calc_max_warm_ms",
                 "budget_overruns", "pi_budget_overruns", "wall_s")


def mechanical_work_J(force: np.ndarray, v: np.ndarray, dt: float) -> tuple[float, float]:
    """Positive work ``sum max(F v, 0) dt`` and net work ``sum F v dt`` [J] (rectangle rule on
    the plant grid, as the metrics average)."""
    p = force * v
    return float(np.sum(np.maximum(p, 0.0)) * dt), float(np.sum(p) * dt)


def _row(ri: RunInput, r) -> tuple[dict, dict]:
    s = summary(r)
    sat = saturation_fractions(r)
    air_kg = float(r.air_mass_kg[0] + r.air_mass_kg[2])
    rho_std = STANDARD_PRESSURE_PA / (ri.plant.R * STANDARD_TEMPERATURE_K)  # [kg/m^3]
    wp, wpn = mechanical_work_J(r.F_p, r.v, r.dt_plant)
    we, wen = mechanical_work_J(r.F_e, r.v, r.dt_plant)
    row = {
        "rmse_mm": s["rmse_mm"], "segment_rmse_mm": s["segment_rmse_mm"],
        "max_abs_error_mm": s["max_abs_error_mm"], "end_stop_steps": s["end_stop_steps"],
        "mean_abs_fp_N": s["mean_abs_fp_N"],
        "mean_abs_fe_N": s["mean_abs_fe_N"], "air_g": air_kg * 1e3,
        "air_std_L": air_kg / rho_std * 1e3, "work_pos_fp_J": wp, "work_pos_fe_J": we,
        "work_net_fp_J": wpn, "work_net_fe_J": wen,
        "valve_at_1_steps": int(round(sat["valve_at_1"] * r.n_steps)),
        "fe_at_limit_steps": int(round(sat["F_e_at_limit"] * r.n_steps)),
        "valve_saturation_events": sat["valve_saturation_events"],
        "fe_saturation_events": sat["F_e_saturation_events"],
    }
    for k in ("solver_failures", "fallbacks", "qp_retries", "bound_violations", "rate_violations",
              "nonfinite_commands", "applied_out_of_bounds", "n_plant_steps", "n_ctrl_samples",
              "completed", "abort_reason"):
        row[k] = s[k]
    timing = {k: s[k] for k in ("calc_avg_ms", "calc_p99_ms", "calc_max_ms", "calc_max_warm_ms")}
    timing.update(timing_counts(r))
    return row, timing


def run_one(ri: RunInput) -> dict:
    """Run ``ri`` and return ``{"key", "case", "controller", "factors", "row", "timing"}``.

    An exception inside the run is not raised: the row records it (``error``, ``completed``
    False) so that the study counts it and goes on; the store keeps it like any row."""
    t0 = time.perf_counter()
    try:
        ctrl = build(ri.controller, ri.nominal, ri.settings)
        ctrl = with_noise(ctrl, ri.noise, ri.noise_seed, ri.nominal)
        result = simulate(Plant(ri.plant), ctrl, ri.scenario, SimOptions())
        row, timing = _row(ri, result)
        row["error"] = ""
    except Exception as exc:  # counted and stored, never hidden
        row = {"completed": False, "abort_reason": "exception",
               "error": f"{type(exc).__name__}: {exc} | {traceback.format_exc(limit=3)!s}"}
        timing = {}
    timing["wall_s"] = time.perf_counter() - t0
    return {"key": ri.key, "case": ri.case, "controller": ri.controller,
            "factors": dict(ri.factors), "row": row, "timing": timing}


def run_batch(batch: list) -> list[dict]:
    """:func:`run_one` over a batch (one Dask task)."""
    return [run_one(ri) for ri in batch]
