"""Metrics of closed-loop runs: pure functions of :class:`~hpea_analysis.sim.loop.ClosedLoopResult`.

Table 2's rows (position RMSE, mean |F_p|, mean |F_e|, average and maximum calculation time per
sample), per-segment errors, saturation and smoothness figures, the paper's Table 2 numbers and
its relative claims (Section 4), and the rankings of the sensitivity study.

Conventions (the paper does not define them):

* averages run over every plant step of the run (t_k = k dt_plant, 0.5 ms), the whole
  trajectory including the initial rest;
* ``F_p`` is the pneumatic force from the chamber pressures by (3), ``F_e`` the applied
  electric force;
* "calculation time per sample" is the wall-clock time of one call of the outer controller
  (the MPC or the linear law), measured by the closed loop; the inner PI calls are reported
  separately (``pi_calc_*``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from hpea_analysis.constants import CONTROLLER_NAMES, PAPER_SOURCE, PAPER_TABLE2
from hpea_analysis.params import Params

__all__ = [
    "rmse_mm", "max_abs_error_mm", "end_stop_steps", "mean_abs_fp_N", "mean_abs_fe_N", "calc_avg_ms", "calc_max_ms",
    "calc_first_ms", "calc_max_warm_ms", "calc_median_ms", "calc_p99_ms", "calc_p999_ms", "pi_calc_avg_us", "pi_calc_max_us", "segment_rmse_mm", "segment_share_of_mse",
    "timing_counts", "force_tracking_rms_N", "force_lag_fit", "step_overshoot_mm",
    "segment_peak_error_mm", "saturation_fractions",
    "total_variation_per_s", "summary", "SUMMARY_KEYS", "PAPER_TABLE2", "PAPER_SOURCE",
    "PAPER_CLAIMS", "Claim", "claims_table", "table2_rows", "TABLE2_ROWS", "ranking",
    "reference_demand", "relative_reduction_pct",
]

#: (key, row title, unit) of Table 2 in its printed order.
TABLE2_ROWS = (
    ("Ts_ms", "Sampling period (T_s)", "ms"),
    ("rmse_mm", "Position tracking RMSE", "mm"),
    ("mean_abs_fp_N", "Mean absolute F_p", "N"),
    ("mean_abs_fe_N", "Mean absolute F_e", "N"),
    ("calc_avg_ms", "Average calculation time per sample", "ms"),
    ("calc_max_ms", "Maximum calculation time per sample", "ms"),
)

#: Keys every result summary (result.json, table2.json) holds.
SUMMARY_KEYS = ("controller", "Ts_ms", "rmse_mm", "mean_abs_fp_N", "mean_abs_fe_N", "calc_avg_ms",
                "calc_max_ms", "solver_failures", "fallbacks", "bound_violations")


# ---------------------------------------------------------------------------- basic metrics

def rmse_mm(r) -> float:
    """Position tracking RMSE over every plant step [mm]."""
    e = r.x_d - r.x_p
    return float(np.sqrt(np.mean(e * e)) * 1e3)


def end_stop_steps(r) -> int:
    """Plant steps spent at an end stop, |x_p| = L_S/2 (outside the scope of the lower bound
    of :mod:`hpea_analysis.analysis.limits`, which assumes a run off the stops)."""
    return int(np.count_nonzero(np.abs(r.x_p) >= 0.5 * r.params.L_S))


def max_abs_error_mm(r) -> float:
    return float(np.max(np.abs(r.x_d - r.x_p)) * 1e3)


def mean_abs_fp_N(r) -> float:
    """Mean |F_p| over every plant step [N], F_p from the pressures by (3)."""
    return float(np.mean(np.abs(r.F_p)))


def mean_abs_fe_N(r) -> float:
    """Mean |F_e| (applied) over every plant step [N]."""
    return float(np.mean(np.abs(r.F_e)))


def calc_avg_ms(r) -> float:
    """Average wall-clock time of one controller call [ms]."""
    return float(np.mean(r.calc_ns) * 1e-6) if len(r.calc_ns) else float("nan")


def calc_max_ms(r) -> float:
    """Maximum wall-clock time of one controller call [ms]."""
    return float(np.max(r.calc_ns) * 1e-6) if len(r.calc_ns) else float("nan")


def calc_first_ms(r) -> float:
    """Wall-clock time of the run's first controller call [ms]: in a fresh process a cold start
    (first PIQP solve, numba dispatch for the controller's array shapes), included in
    :func:`calc_max_ms` and left out of :func:`calc_max_warm_ms`."""
    return float(r.calc_ns[0] * 1e-6) if len(r.calc_ns) else float("nan")


def calc_max_warm_ms(r) -> float:
    """Maximum wall-clock time of one controller call after the first [ms]."""
    return float(np.max(r.calc_ns[1:]) * 1e-6) if len(r.calc_ns) > 1 else float("nan")


def calc_median_ms(r) -> float:
    """Median wall-clock time of one controller call [ms]: unlike the mean, not moved by a few
    slow calls (a cold start, an operating-system stall)."""
    return float(np.median(r.calc_ns) * 1e-6) if len(r.calc_ns) else float("nan")


def calc_p99_ms(r) -> float:
    """99th percentile of the controller call times [ms] (numpy's linear interpolation)."""
    return float(np.percentile(r.calc_ns, 99) * 1e-6) if len(r.calc_ns) else float("nan")


def calc_p999_ms(r) -> float:
    """99.9th percentile of the controller call times [ms] (numpy's linear interpolation; with
    fewer than 1,000 calls it lies between the two slowest)."""
    return float(np.percentile(r.calc_ns, 99.9) * 1e-6) if len(r.calc_ns) else float("nan")


def pi_calc_avg_us(r) -> float:
    """Average wall-clock time of one inner PI call [us] (NaN for MPC1)."""
    return float(np.mean(r.pi_calc_ns) * 1e-3) if len(r.pi_calc_ns) else float("nan")


def pi_calc_max_us(r) -> float:
    return float(np.max(r.pi_calc_ns) * 1e-3) if len(r.pi_calc_ns) else float("nan")


def segment_rmse_mm(r) -> dict[str, float]:
    """RMSE [mm] per reference segment (steps, 1 Hz sine, 4 Hz sine, ...)."""
    out = {}
    e = r.x_d - r.x_p
    for i, lab in enumerate(r.labels):
        msk = r.segment == i
        if np.any(msk):
            out[lab] = float(np.sqrt(np.mean(e[msk] ** 2)) * 1e3)
    return out


def segment_share_of_mse(r) -> dict[str, float]:
    """Each segment's share of the run's squared error (sums to 1): where the RMSE comes from."""
    e2 = (r.x_d - r.x_p) ** 2
    tot = float(np.sum(e2))
    return {lab: (float(np.sum(e2[r.segment == i])) / tot if tot > 0 else 0.0)
            for i, lab in enumerate(r.labels) if np.any(r.segment == i)}


# Tolerance for "at a limit": valve commands and F_e are exactly at their bound when saturated
# (np.clip / min/max return the bound itself); 1e-9 only absorbs a solver's last digits.
_SAT_TOL = 1e-9


def saturation_fractions(r) -> dict[str, float]:
    """Fraction of plant steps with a valve command at 1 (any valve) and with |F_e| at F_e_max."""
    p: Params = r.params
    valve = np.any(r.u_v >= 1.0 - _SAT_TOL, axis=1)
    fe = np.abs(r.F_e) >= p.F_e_max - _SAT_TOL * p.F_e_max
    return {"valve_at_1": float(np.mean(valve)), "F_e_at_limit": float(np.mean(fe)),
            "valve_saturation_events": int(np.sum(np.diff(valve.astype(int)) == 1) + int(valve[0])),
            "F_e_saturation_events": int(np.sum(np.diff(fe.astype(int)) == 1) + int(fe[0]))}


def total_variation_per_s(r) -> dict[str, float]:
    """Smoothness: total variation per second of F_e [N/s] and of the valve commands [1/s]
    (the paper: the MPCs "chatter", the linear controller is "the smoothest")."""
    T = r.duration
    return {"F_e_tv_N_per_sec": float(np.sum(np.abs(np.diff(r.F_e))) / T),
            "valves_tv_per_sec": float(np.sum(np.abs(np.diff(r.u_v, axis=0))) / T)}


def timing_counts(r) -> dict:
    """Counts that depend on the wall clock (kept out of :func:`summary` so that two report
    runs give identical JSON apart from ``*_ms`` fields, V24): calls longer than their period.

    ``budget_overruns`` is the number of controller samples whose call took longer than the
    controller's T_s (counted by the closed loop); ``pi_budget_overruns`` the same for the
    inner PI loop against its period."""
    c = r.counters
    return {"budget_overruns": int(c["budget_overruns"]),
            "pi_budget_overruns": int(c["pi_budget_overruns"])}


def force_tracking_rms_N(r) -> float:
    """RMS of F_p,d - F_p over the run [N]: how well the inner pressure loop delivers the force
    (NaN for MPC1, which has no F_p,d)."""
    if not np.all(np.isfinite(r.F_pd)):
        return float("nan")
    d = r.F_pd - r.F_p
    return float(np.sqrt(np.mean(d * d)))


def force_lag_fit(r) -> dict[str, float]:
    """Least-squares first-order fit dF_p/dt = kappa_eff (F_p,d - F_p) over the run: the lag the
    inner pressure loop actually shows, against MPC3's model (24) with Table 1's kappa. dF_p/dt
    by second-order differences of the recorded F_p. NaN for MPC1 (no F_p,d)."""
    if not np.all(np.isfinite(r.F_pd)) or len(r.F_p) < 2:  # MPC1, or no derivative to fit
        return {"kappa_eff_per_s": float("nan"), "r2": float("nan")}
    dF = np.gradient(r.F_p, r.dt_plant)
    e = r.F_pd - r.F_p
    den = float(np.sum(e * e))
    if den == 0.0:
        return {"kappa_eff_per_s": float("nan"), "r2": float("nan")}
    k = float(np.sum(dF * e) / den)
    res = dF - k * e
    tot = float(np.sum((dF - dF.mean()) ** 2))
    return {"kappa_eff_per_s": k, "r2": float(1.0 - np.sum(res * res) / tot) if tot > 0 else float("nan")}


def step_overshoot_mm(r) -> dict[str, float]:
    """Overshoot [mm] after each step of the reference: the largest excursion of x_p beyond the
    new target in the direction of the step, within the step's segment (0 if none)."""
    out = {}
    seg = np.asarray(r.segment)
    for i, lab in enumerate(r.labels):
        idx = np.flatnonzero(seg == i)
        if idx.size == 0 or idx[0] == 0:
            continue
        i0, i1 = idx[0], idx[-1] + 1
        target, before = r.x_d[i0], r.x_d[i0 - 1]
        if not np.all(r.x_d[i0:i1] == target) or target == before:
            continue
        d = np.sign(target - before)
        out[lab] = float(max(0.0, np.max((r.x_p[i0:i1] - target) * d)) * 1e3)
    return out


def segment_peak_error_mm(r) -> dict[str, float]:
    """Largest |x_d - x_p| [mm] per reference segment."""
    e = np.abs(r.x_d - r.x_p)
    return {lab: float(np.max(e[r.segment == i]) * 1e3) for i, lab in enumerate(r.labels)
            if np.any(r.segment == i)}


def summary(r) -> dict:
    """The result.json / table2.json record of a run (SUMMARY_KEYS and further figures).

    Deterministic except the ``*_ms`` calculation-time fields (see :func:`timing_counts`)."""
    c = r.counters
    out = {
        "controller": r.controller,
        "Ts_ms": r.Ts * 1e3,
        "Ts_pi_ms": r.Ts_pi * 1e3 if np.isfinite(r.Ts_pi) else None,
        "rmse_mm": rmse_mm(r),
        "max_abs_error_mm": max_abs_error_mm(r),
        "end_stop_steps": end_stop_steps(r),
        "mean_abs_fp_N": mean_abs_fp_N(r),
        "mean_abs_fe_N": mean_abs_fe_N(r),
        "calc_avg_ms": calc_avg_ms(r),
        "calc_max_ms": calc_max_ms(r),
        "calc_first_ms": calc_first_ms(r),
        "calc_max_warm_ms": calc_max_warm_ms(r),
        "calc_median_ms": calc_median_ms(r),
        "calc_p99_ms": calc_p99_ms(r),
        "calc_p999_ms": calc_p999_ms(r),
        "pi_calc_avg_ms": pi_calc_avg_us(r) * 1e-3,
        "pi_calc_max_ms": pi_calc_max_us(r) * 1e-3,
        "solver_failures": int(c["solver_failures"]),
        "fallbacks": int(c["fallbacks"]),
        "qp_retries": int(c.get("qp_retries", 0)),
        "bound_violations": int(c["bound_violations"]),
        "max_bound_excess": float(c["max_bound_excess"]),
        "nonfinite_commands": int(c["nonfinite_commands"]),
        "rate_violations": int(c["rate_violations"]),
        "max_rate_excess": float(c["max_rate_excess"]),
        "applied_out_of_bounds": int(c["applied_out_of_bounds"]),
        "n_ctrl_samples": int(c["n_ctrl_samples"]),
        "n_pi_samples": int(c["n_pi_samples"]),
        "n_plant_steps": int(r.n_steps),
        "duration_s": float(r.duration),
        "completed": bool(r.completed),
        "abort_reason": r.abort_reason,
        "segment_rmse_mm": segment_rmse_mm(r),
        "saturation": saturation_fractions(r),
        "smoothness": total_variation_per_s(r),
        "air_mass_g": float(np.sum(r.air_mass_kg[[0, 2]]) * 1e3),
        "force_tracking_rms_N": force_tracking_rms_N(r),
        "force_lag_fit": force_lag_fit(r),
        "step_overshoot_mm": step_overshoot_mm(r),
        "segment_peak_error_mm": segment_peak_error_mm(r),
    }
    st = {}
    for s in r.status:
        st[s] = st.get(s, 0) + 1
    out["status_counts"] = st
    return out


# ---------------------------------------------------------------------------- Table 2

def table2_rows(summaries: Mapping[str, dict], controllers=CONTROLLER_NAMES):
    """Rows ``[title, unit, paper_1, ours_1, ..., paper_4, ours_4]`` of Table 2 side by side."""
    rows = []
    for key, title, unit in TABLE2_ROWS:
        row = [title, unit]
        for name in controllers:
            row += [PAPER_TABLE2[name][key], summaries[name][key] if name in summaries else None]
        rows.append(row)
    return rows


def relative_reduction_pct(value: float, reference: float) -> float:
    """How much smaller ``value`` is than ``reference``, in percent: 100 (1 - value/reference).

    NaN when ``reference`` is zero (no reduction is defined)."""
    if reference == 0:
        return float("nan")
    return float(100.0 * (1.0 - value / reference))


@dataclass(frozen=True)
class Claim:
    """A relative claim of Section 4 / the abstract: ``subject``'s ``metric`` is ``pct`` % below
    ``other``'s."""

    metric: str
    subject: str
    other: str
    pct: float
    text: str


PAPER_CLAIMS = (
    Claim("rmse_mm", "mpc3", "mpc1", 46.0, "MPC3 RMSE 46 % below MPC1"),
    Claim("rmse_mm", "mpc3", "mpc2", 20.0, "MPC3 RMSE 20 % below MPC2"),
    Claim("rmse_mm", "mpc3", "linear", 55.0, "MPC3 RMSE 55 % below Linear"),
    Claim("mean_abs_fe_N", "mpc3", "linear", 9.0, "MPC3 mean |F_e| 9 % below Linear"),
    Claim("mean_abs_fp_N", "mpc3", "linear", 14.0, "MPC3 mean |F_p| 14 % below Linear"),
)


def claims_table(summaries: Mapping[str, dict]) -> list[dict]:
    """Each claim: the paper's percentage, the percentage its own Table 2 implies, ours, and
    whether ours has the same sign (the claimed ordering holds) and agrees within 10 points."""
    out = []
    for cl in PAPER_CLAIMS:
        t2 = relative_reduction_pct(PAPER_TABLE2[cl.subject][cl.metric], PAPER_TABLE2[cl.other][cl.metric])
        if cl.subject in summaries and cl.other in summaries:
            ours = relative_reduction_pct(summaries[cl.subject][cl.metric], summaries[cl.other][cl.metric])
        else:
            ours = float("nan")
        out.append({"claim": cl.text, "metric": cl.metric, "subject": cl.subject, "other": cl.other,
                    "paper_pct": cl.pct, "paper_table2_pct": t2, "ours_pct": ours,
                    "ordering_holds": bool(np.isfinite(ours) and ours > 0),
                    "within_10_points": bool(np.isfinite(ours) and abs(ours - cl.pct) <= 10.0)})
    return out


def ranking(summaries: Mapping[str, dict], key: str = "rmse_mm") -> list[str]:
    """Controllers ordered best (smallest ``key``) first."""
    return sorted(summaries, key=lambda n: summaries[n][key])


# ---------------------------------------------------------------------------- reference demand

def reference_demand(ref, params: Params) -> list[dict]:
    """What each reference segment asks of the actuators (steps excluded: their demand is an
    impulse). Per segment: peak |a_d|, peak |v_d|, peak inertial force m_L |a_d|, and the peak
    of m_L a_d + C_v v_d + F_kf sign(v_d) against the force range the two actuators can give,
    [F_p_min - F_e_max, F_p_max + F_e_max]."""
    p = params
    out = []
    for lab, i0, i1 in ref.segment_bounds():
        a = ref.a_d[i0:i1]
        v = ref.v_d[i0:i1]
        need = p.m_L * a + p.C_v * v + p.F_kf * np.sign(v)
        out.append({"segment": lab, "t_start_s": i0 * ref.dt, "t_end_s": i1 * ref.dt,
                    "peak_v_mps": float(np.max(np.abs(v))), "peak_a_mps2": float(np.max(np.abs(a))),
                    "peak_inertial_N": float(p.m_L * np.max(np.abs(a))),
                    "peak_need_pos_N": float(max(np.max(need), 0.0)),
                    "peak_need_neg_N": float(min(np.min(need), 0.0)),
                    "available_pos_N": float(p.F_p_max + p.F_e_max),
                    "available_neg_N": float(p.F_p_min - p.F_e_max)})
    return out
