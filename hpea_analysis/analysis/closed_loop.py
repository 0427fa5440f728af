"""Verdicts and figures of merit of the closed-loop runs: the input-bound, rate-bound,
feasibility and golden-run checks (V7, V8, V10, V23), the study runs (amplitude family, inner
PI period ``Ts_pi``, velocity estimate) and what the sensitivity section reads from them.

The four paper-scenario runs are given (the report computes them once, one after another, so
each calculation-time figure has the machine to itself). The study runs are independent pure
functions and run in a small process pool (``HPEA_WORKERS``, default ``min(2, cpu_count)``);
their wall-clock figures are not used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hpea_analysis.analysis import metrics as M
from hpea_analysis.parallel import process_map
from hpea_analysis.checks import CheckResult
from hpea_analysis.params import TABLE1, Params
from hpea_analysis.constants import CONTROLLER_NAMES, MPC_NAMES
from hpea_analysis.sim.golden import GOLDEN_DIR, golden_compare, golden_scenario
from hpea_analysis.sim.loop import SimOptions, run
from hpea_analysis.tolerances import BOUND_TOL, RATE_TOL

__all__ = ["AMPLITUDE_FACTORS", "AMPLITUDE_FACTORS_QUICK", "TS_PI_VALUES_S", "TS_PI_VALUES_QUICK_S",
           "QP_BOUND_TOL", "TS_MATCH_TOL_S", "StudyRuns", "study_runs", "golden_comparison",
           "input_bounds_check", "rate_bounds_check", "feasibility_check", "golden_check",
           "closed_loop_checks", "rel_change_pct", "AmplitudeFamily", "amplitude_family",
           "TsPiStudy", "ts_pi_study", "velocity_study", "TS_PI_FIELDS", "section4_statements",
           "MUCH_FASTER_FACTOR", "BACKEND_METRICS", "backend_comparison"]

#: Amplitude family: factors on the scenario's positions (paper default: A = 10 ... 100 mm).
AMPLITUDE_FACTORS = (0.2, 0.5, 1.0, 1.5, 2.0)
AMPLITUDE_FACTORS_QUICK = (0.5, 1.0)
#: Inner PI periods tried [s] (issue item 3: "runs at 0.5/1/2/5 ms").
TS_PI_VALUES_S = (0.0005, 0.001, 0.002, 0.005)
TS_PI_VALUES_QUICK_S = (0.001, 0.005)
#: V7 tolerance on a command as the controller returns it (VERIFICATION.md: QP <= 1e-6 beyond).
QP_BOUND_TOL = BOUND_TOL
#: Two inner PI periods closer than this are the same period [s].
TS_MATCH_TOL_S = 1e-12


# ---------------------------------------------------------------------------- QP backends

#: Table 2 figures compared between the QP backends (the calculation times differ by design).
BACKEND_METRICS = ("rmse_mm", "mean_abs_fp_N", "mean_abs_fe_N", "solver_failures", "fallbacks",
                   "bound_violations")


def backend_comparison(p: Params, source, summaries: dict, names=("mpc2", "mpc3"),
                       backend: str = "daqp", settings=None) -> dict:
    """Table 2's closed loops of ``names`` re-run with QP backend ``backend``.

    ``summaries`` are the default (PIQP) runs' :func:`~hpea_analysis.analysis.metrics.summary`
    records of the same ``source``, run with ``settings`` (``{name: settings}``; a name
    missing from it runs with Table 1's). Returns ``{name: {"summary": ..., "abs_diff": {metric:
    |backend - default|}}}`` over :data:`BACKEND_METRICS` and ``"largest_abs_diff"`` (the
    largest over the non-count metrics, in their units: mm or N). Both backends' answers are
    certified by the same guard, so the runs agree to the certified tolerance (V25).
    """
    from hpea_analysis.control.settings import default_settings_for

    out: dict = {}
    largest = 0.0
    for n in names:
        base = (settings or {}).get(n) or default_settings_for(n)
        r = run(n, source, p, SimOptions(), base.replace(backend=backend))
        s = M.summary(r)
        d = {k: abs(float(s[k]) - float(summaries[n][k])) for k in BACKEND_METRICS}
        largest = max([largest] + [d[k] for k in ("rmse_mm", "mean_abs_fp_N", "mean_abs_fe_N")])
        out[n] = {"summary": s, "abs_diff": d, "calc_avg_ms": s["calc_avg_ms"]}
    out["largest_abs_diff"] = largest
    out["backend"] = backend
    return out


# ---------------------------------------------------------------------------- study runs

def _study_job(job):
    key, params, source, name, options = job
    r = run(name, source, params, options)
    return key, M.summary(r), M.timing_counts(r)


def _run_jobs(jobs, progress, stage: str) -> dict:
    """Run ``(key, params, source, controller, options)`` jobs on the process pool
    (:func:`hpea_analysis.parallel.process_map`, ``HPEA_WORKERS`` processes); returns key ->
    (summary, timing), sorted by key.

    ``progress``: anything with ``stage(name, total)`` returning a context manager with
    ``update(n)`` (the report's progress bar), or None.
    """
    if not jobs:
        return {}
    bar = progress.stage(stage, total=len(jobs)) if progress is not None else _NoBar()
    with bar:
        done = process_map(_study_job, [(j,) for j in jobs], on_done=lambda i: bar.update(1))
    return dict(sorted(((k, (s, t)) for k, s, t in done), key=lambda kv: str(kv[0])))


class _NoBar:
    """A progress bar that shows nothing."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update(self, n: int = 1):
        pass


@dataclass(frozen=True)
class StudyRuns:
    """The study runs around a base scenario.

    Attributes
    ----------
    results : dict
        ``(study, value, controller) -> (summary, timing counts)``; studies ``"amp"`` (factor),
        ``"tspi"`` (Ts_pi [s]), ``"vel"`` (``"backward_difference"``).
    factors : list[float]
        Amplitude factors run (1.0: the main runs), without the skipped ones.
    skipped : list[float]
        Factors whose reference would leave the stroke.
    ts_pi : list[float]
        Inner PI periods of the study [s].
    pi_ctrls, vel_ctrls : tuple[str, ...]
        Controllers of the Ts_pi and of the velocity-estimate studies.
    base_amplitude_m : float
        Largest position of the base scenario [m].
    """

    results: dict
    factors: list
    skipped: list
    ts_pi: list
    pi_ctrls: tuple
    vel_ctrls: tuple
    base_amplitude_m: float


def study_runs(p: Params, base, quick: bool = False, progress=None) -> StudyRuns:
    """Amplitude family, Ts_pi study and velocity-estimate runs on scenario ``base``, in one pool."""
    half = 0.5 * p.L_S
    base_max = max(abs(base.start), max(max(abs(s.to), abs(s.amplitude)) for s in base.segments))
    factors = AMPLITUDE_FACTORS_QUICK if quick else AMPLITUDE_FACTORS
    ts_pi = TS_PI_VALUES_QUICK_S if quick else TS_PI_VALUES_S
    pi_ctrls = ("mpc3", "linear") if quick else ("mpc2", "mpc3", "linear")
    vel_ctrls = ("linear",) if quick else ("mpc3", "linear")
    jobs, skipped = [], []
    for f in factors:
        if f == 1.0:
            continue  # the main runs
        sc = base.scaled(f)
        if sc.reference(p.dt_plant).max_abs_position() > half:
            skipped.append(f)
            continue
        for n in CONTROLLER_NAMES:
            jobs.append((("amp", f, n), p, sc, n, SimOptions()))
    for ts in ts_pi:
        if abs(ts - p.Ts_pi) < TS_MATCH_TOL_S:
            continue
        for n in pi_ctrls:
            jobs.append((("tspi", ts, n), p, base, n, SimOptions(Ts_pi=ts)))
    for n in vel_ctrls:
        jobs.append((("vel", "backward_difference", n), p, base, n,
                     SimOptions(velocity="backward_difference")))
    res = _run_jobs(jobs, progress, "closed loop: sensitivity studies")
    return StudyRuns(results=res, factors=[f for f in factors if f not in skipped], skipped=skipped,
                     ts_pi=list(ts_pi), pi_ctrls=pi_ctrls, vel_ctrls=vel_ctrls, base_amplitude_m=base_max)


def golden_comparison(p: Params) -> dict:
    """Each controller's golden run (0.6 s) against ``hpea_analysis/data/golden/<name>.npz``
    (:func:`hpea_analysis.sim.loop.golden_compare`); Table 1 parameters only."""
    out = {}
    for n in CONTROLLER_NAMES:
        path = GOLDEN_DIR / f"{n}.npz"
        if not path.exists():
            out[n] = {"passed": False, "worst_ratio": float("inf"), "missing": str(path)}
            continue
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        r = run(n, golden_scenario(), p) if p == TABLE1 else None
        if r is None:
            out[n] = {"passed": False, "worst_ratio": float("inf"),
                      "missing": "golden runs are for Table 1 parameters only"}
            continue
        out[n] = golden_compare(r, data)
    return out


# ---------------------------------------------------------------------------- verdicts

def input_bounds_check(runs, studies: StudyRuns) -> CheckResult:
    """V7: hard input bounds over the paper-scenario runs and every study run."""
    worst_cmd, applied_bad, arr_bad = 0.0, 0, 0
    for n, r in runs.items():
        p = r.params
        worst_cmd = max(worst_cmd, r.counters["max_bound_excess"])
        applied_bad += r.counters["applied_out_of_bounds"]
        arr_bad += int(np.sum((r.u_v < 0) | (r.u_v > 1))) + int(np.sum(np.abs(r.F_e) > p.F_e_max))
    for key, (s, _) in studies.results.items():
        worst_cmd = max(worst_cmd, s["max_bound_excess"])
        applied_bad += s["applied_out_of_bounds"]
    passed = worst_cmd <= QP_BOUND_TOL and applied_bad == 0 and arr_bad == 0
    return CheckResult(
        "V7", "hard input bounds in the closed loop: every command as returned and every applied "
        "input (valves [0, 1], |F_e| <= 30 N, F_p,d in [F_p_min, F_p_max])", worst_cmd,
        "command <= 1e-6 beyond; applied never beyond", passed,
        "tests/test_simulate.py::test_every_controller_applied_inputs_in_bounds",
        details={"runs": len(runs) + len(studies.results), "max_command_excess": worst_cmd,
                 "applied_out_of_bounds_checks": applied_bad,
                 "recorded_samples_out_of_bounds": arr_bad})


def rate_bounds_check(runs, studies: StudyRuns) -> CheckResult:
    """V8: MPC2's rate bounds (19) over its paper-scenario run and its study runs."""
    worst, viol, n_runs = 0.0, 0, 0
    for n, r in runs.items():
        if n == "mpc2":
            worst = max(worst, r.counters["max_rate_excess"])
            viol += r.counters["rate_violations"]
            n_runs += 1
    for key, (s, _) in studies.results.items():
        if key[2] == "mpc2":
            worst = max(worst, s["max_rate_excess"])
            viol += s["rate_violations"]
            n_runs += 1
    return CheckResult(
        "V8", "MPC2 rate bounds (19): every applied change of [F_p,d, F_e] between samples",
        worst, "within Delta-u bounds + 1e-6", bool(worst <= RATE_TOL and n_runs > 0),
        "tests/test_simulate.py::test_every_controller_applied_inputs_in_bounds",
        details={"mpc2_runs": n_runs, "samples_beyond": viol})


def feasibility_check(runs, studies: StudyRuns) -> CheckResult:
    """V10: every controller sample of every closed-loop run returns a usable input."""
    unusable, fails, fbs, samples = 0, 0, 0, 0
    for r in runs.values():
        c = r.counters
        unusable += c["nonfinite_commands"] + c["loop_holds"]
        fails += c["solver_failures"]
        fbs += c["fallbacks"]
        samples += c["n_ctrl_samples"]
    for s, _ in studies.results.values():
        unusable += s["nonfinite_commands"]
        fails += s["solver_failures"]
        fbs += s["fallbacks"]
        samples += s["n_ctrl_samples"]
    return CheckResult(
        "V10", "closed-loop feasibility: every controller sample of every closed-loop run "
        "(paper scenario and all study runs; random initial states in the property test) returns "
        "a usable input", float(unusable), "0 unusable samples", unusable == 0,
        "tests/test_simulate.py::test_property_random_initial_states_every_sample_usable",
        details={"controller_samples": samples, "solver_failures": fails, "fallbacks": fbs})


def golden_check(golden: dict) -> CheckResult:
    """V23: the golden runs (:func:`golden_comparison`) within their tolerances."""
    worst = max((g.get("worst_ratio", float("inf")) for g in golden.values()), default=float("inf"))
    return CheckResult(
        "V23", "golden closed-loop runs (0.6 s, all four controllers) vs hpea_analysis/data/golden/*.npz",
        float(worst), "every signal within its solver-accuracy tolerance (ratio <= 1)",
        all(g.get("passed", False) for g in golden.values()), "tests/test_golden.py::test_golden_run",
        details={n: {"passed": g.get("passed", False), "worst_ratio": g.get("worst_ratio"),
                     **({"missing": g["missing"]} if "missing" in g else {})}
                 for n, g in golden.items()})


def closed_loop_checks(runs, studies: StudyRuns, golden: dict) -> list[CheckResult]:
    """V7, V8, V10, V23 as the report's Table 2 section records them."""
    return [input_bounds_check(runs, studies), rate_bounds_check(runs, studies), feasibility_check(runs, studies),
            golden_check(golden)]


# ---------------------------------------------------------------------------- figures of merit

def rel_change_pct(v, base):
    """100 (v / base - 1), NaN when base is zero."""
    return float("nan") if base == 0 else 100.0 * (v / base - 1.0)


@dataclass(frozen=True)
class AmplitudeFamily:
    """The four controllers over the amplitude family.

    Attributes
    ----------
    summaries : dict[float, dict[str, dict]]
        Amplitude [mm] -> controller -> :func:`hpea_analysis.analysis.metrics.summary`.
    rankings : dict[float, tuple[str, ...]]
        Amplitude [mm] -> controllers by RMSE, best first.
    claims : dict[float, list[dict]]
        Amplitude [mm] -> :func:`hpea_analysis.analysis.metrics.claims_table`.
    best_counts : dict[str, int]
        Controller -> number of amplitudes where it has the lowest RMSE.
    """

    summaries: dict
    rankings: dict
    claims: dict
    best_counts: dict

    @property
    def amplitudes_mm(self) -> list[float]:
        """The amplitudes [mm], ascending."""
        return sorted(self.summaries)


def amplitude_family(summaries: dict, studies: StudyRuns) -> AmplitudeFamily:
    """The amplitude family from the main runs' ``summaries`` (factor 1) and the study runs."""
    res = studies.results
    base_A = studies.base_amplitude_m
    amps = sorted(set(studies.factors) | {1.0})
    table = {}
    for f in amps:
        a_mm = round(f * base_A * 1e3, 6)
        table[a_mm] = {n: (summaries[n] if f == 1.0 else res[("amp", f, n)][0]) for n in CONTROLLER_NAMES}
    amps_mm = sorted(table)
    claims = {a: M.claims_table(table[a]) for a in amps_mm}
    rankings = {a: tuple(M.ranking(table[a])) for a in amps_mm}
    best_counts = {n: sum(1 for a in amps_mm if rankings[a][0] == n) for n in CONTROLLER_NAMES}
    return AmplitudeFamily(summaries=table, rankings=rankings, claims=claims, best_counts=best_counts)


#: Figures of a Ts_pi study run kept in ``sensitivity.json``.
TS_PI_FIELDS = ("rmse_mm", "mean_abs_fp_N", "mean_abs_fe_N", "force_tracking_rms_N")


@dataclass(frozen=True)
class TsPiStudy:
    """The inner PI period study.

    Attributes
    ----------
    summaries : dict[str, list[tuple[float, dict]]]
        Controller -> ``(Ts_pi [s], summary)`` for every period, ascending (the parameters'
        period from the main runs).
    records : dict[str, dict[str, dict]]
        Controller -> period [ms, ``%g``] -> :data:`TS_PI_FIELDS`.
    base_key : str
        The parameters' period [ms, ``%g``].
    rmse_change_max_pct : float
        Largest |RMSE change| against the parameters' period over every controller and period [%].
    """

    summaries: dict
    records: dict
    base_key: str
    rmse_change_max_pct: float


def ts_pi_study(summaries: dict, studies: StudyRuns, p: Params) -> TsPiStudy:
    """The Ts_pi study from the main runs' ``summaries`` and the study runs."""
    res = studies.results
    by_ctrl, ts_json = {}, {}
    for n in studies.pi_ctrls:
        for ts in sorted(set(studies.ts_pi) | {p.Ts_pi}):
            s = summaries[n] if abs(ts - p.Ts_pi) < TS_MATCH_TOL_S else res[("tspi", ts, n)][0]
            by_ctrl.setdefault(n, []).append((ts, s))
            ts_json.setdefault(n, {})[f"{ts * 1e3:g}"] = {k: s[k] for k in TS_PI_FIELDS}
    base_key = f"{p.Ts_pi * 1e3:g}"
    rmse_changes = [abs(rel_change_pct(v["rmse_mm"], ts_json[n][base_key]["rmse_mm"]))
                    for n in studies.pi_ctrls for v in ts_json[n].values()]
    rmse_changes = [x for x in rmse_changes if np.isfinite(x)] or [float("nan")]
    return TsPiStudy(summaries=by_ctrl, records=ts_json, base_key=base_key,
                     rmse_change_max_pct=max(rmse_changes))


def velocity_study(summaries: dict, studies: StudyRuns) -> dict[str, tuple[dict, dict]]:
    """Controller -> (summary with the velocity from the state, with the backward difference)."""
    return {n: (summaries[n], studies.results[("vel", "backward_difference", n)][0]) for n in studies.vel_ctrls}


# ---------------------------------------------------------------------------- Section 4's statements

#: "Much faster" calculation time: at least this factor [-].
MUCH_FASTER_FACTOR = 10
_MPCS = MPC_NAMES


def section4_statements(summaries: dict, segment_labels) -> list[dict]:
    """The paper's qualitative statements about Figures 4-8 and Table 2, each decided on our runs.

    Returns one record per statement: ``statement``, ``values`` (controller -> figure, or None
    when the run has no 4 Hz segment), ``unit``, ``digits`` (for display) and ``holds`` (bool, or
    None when not applicable).
    """
    summ = summaries
    seg4 = next((lab for lab in segment_labels if "4 Hz" in lab), None)
    peak4 = {n: summ[n]["segment_peak_error_mm"].get(seg4, float("nan")) for n in CONTROLLER_NAMES} if seg4 else {}
    over = {n: max(summ[n]["step_overshoot_mm"].values(), default=float("nan")) for n in CONTROLLER_NAMES}
    tv_fe = {n: summ[n]["smoothness"]["F_e_tv_N_per_sec"] for n in CONTROLLER_NAMES}
    tv_v = {n: summ[n]["smoothness"]["valves_tv_per_sec"] for n in CONTROLLER_NAMES}
    calc = {n: summ[n]["calc_avg_ms"] for n in CONTROLLER_NAMES}
    mpcs = _MPCS
    return [
        {"statement": "the linear controller has a bigger overshoot (after the steps)", "values": over,
         "unit": " mm", "digits": 1, "holds": all(over["linear"] > over[n] for n in mpcs)},
        {"statement": "the linear controller has larger error peaks at 4 Hz", "values": peak4 if seg4 else None,
         "unit": " mm", "digits": 1, "holds": all(peak4["linear"] > peak4[n] for n in mpcs) if seg4 else None},
        {"statement": "the linear controller produces the smoothest electric force", "values": tv_fe,
         "unit": " N/s", "digits": 1, "holds": all(tv_fe["linear"] < tv_fe[n] for n in mpcs)},
        {"statement": "the linear controller produces the smoothest valve commands", "values": tv_v,
         "unit": " 1/s", "digits": 1, "holds": all(tv_v["linear"] < tv_v[n] for n in mpcs)},
        {"statement": "MPC1 requires the highest calculation time (average, wall clock)", "values": calc,
         "unit": " ms", "digits": 3, "holds": all(calc["mpc1"] > calc[n] for n in CONTROLLER_NAMES if n != "mpc1")},
        {"statement": "the linear controller has a much faster calculation time", "values": calc,
         "unit": " ms", "digits": 3, "holds": all(calc["linear"] * MUCH_FASTER_FACTOR < calc[n] for n in mpcs)},
    ]
