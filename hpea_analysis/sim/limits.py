"""Sizes bounded before work starts: the memory and time one closed-loop run needs.

:func:`estimate_run` estimates, from the run's length, the plant step, the controller period,
its prediction horizon ``N_p`` and the output options, the records' memory, the timeseries
file's size and the wall-clock time; :func:`check_run` refuses a request beyond a documented
limit with a message naming the field, and returns the warnings (a horizon whose QP is not
expected to be solved within ``T_s``: the run goes ahead and counts its real-time violations in
``budget_overruns``). The figures are estimates from this module's per-item constants, each
with its source; they bound orders of magnitude, they are not measurements.

The limits:

* :data:`MAX_DURATION_S`: the longest run, 600 s of simulated time (1.2 million plant steps at
  Table 1's 0.5 ms; a scenario's ``duration_s`` in all, or a CSV's last ``t``);
* :data:`MAX_N_P`: the longest prediction horizon, 200 samples (MPC1's dense QP then has
  5 N_p = 1,000 variables; its condensed matrices some tens of MB, the build seconds);
* :data:`MAX_RUN_BYTES`: 2 GiB of records and output buffers in memory;
* :data:`MAX_WALL_S`: one hour of estimated wall-clock time.

Imports nothing of :mod:`hpea_analysis.sim` (the scenario reader uses :data:`MAX_DURATION_S`).
"""

from __future__ import annotations

from dataclasses import dataclass

from hpea_analysis.params import ParameterError

__all__ = ["QP_SECONDS_SPARSE_AT_N_P_15", "MAX_DURATION_S", "MAX_N_P", "MAX_RUN_BYTES", "MAX_WALL_S", "BYTES_PER_PLANT_STEP",
           "TIMESERIES_BYTES_PER_STEP", "TIMESERIES_MEMORY_PER_STEP", "PLANT_STEPS_PER_S",
           "QP_SECONDS_AT_N_P_15", "RunEstimate", "estimate_run", "check_run"]

#: Longest run [s] of simulated time.
MAX_DURATION_S = 600.0
#: Longest prediction horizon [samples].
MAX_N_P = 200
#: Largest estimated memory of one run [bytes] (records plus output buffers).
MAX_RUN_BYTES = 2 * 1024**3
#: Largest estimated wall-clock time of one run [s].
MAX_WALL_S = 3600.0

#: Memory per plant step [bytes]: the loop's records (state 8, input 5, F_p, F_p,d: 15
#: floats), the sampled reference (x_d, v_d, a_d, segment: 4) and the result's copies (16),
#: 35 values of 8 bytes, plus 40 bytes of the sampling's temporaries (counted in
#: hpea_analysis.sim.loop.simulate and Scenario.reference).
BYTES_PER_PLANT_STEP = 35 * 8 + 40
#: Memory per controller sample [bytes]: three short strings (status, fallback, QP status) and
#: about ten numbers (calculation time, iterations, commands) in the loop's records.
BYTES_PER_CTRL_SAMPLE = 3 * 60 + 10 * 8 + 5 * 3 * 8
#: Size of one timeseries CSV row [bytes]: 13 columns of ``repr(float)``, at most 22 characters.
TIMESERIES_BYTES_PER_STEP = 13 * 22
#: Memory per step while the timeseries is written: the text twice (buffer and its value) and
#: the stacked (N, 13) array (hpea_analysis.sim.result.write_timeseries_csv).
TIMESERIES_MEMORY_PER_STEP = 2 * TIMESERIES_BYTES_PER_STEP + 13 * 8
#: Plant steps per second of wall clock, a lower figure than the README's 340,000-490,000
#: (the plant alone), for the loop's own work around it.
PLANT_STEPS_PER_S = 100_000.0
#: Median controller time per sample [s] at N_p = 15 on this machine (README, ``make bench``
#: of 2026-12-13, the upper ends of the ranges); the estimate scales it by (N_p / 15)^3 (a
#: dense QP's factorisation). The offset-free MPC (ours) solves MPC3's QP plus its filter and
#: targets: 0.096-0.103 ms median on the paper and golden scenarios (hpea simulate, 2026-12-15).
QP_SECONDS_AT_N_P_15 = {"mpc1": 1.6e-3, "mpc2": 1.3e-4, "mpc3": 7.0e-5, "ofmpc": 1.1e-4}
#: The same in the sparse formulation (``formulation = "sparse"``, :mod:`hpea_analysis.control.sparse`),
#: scaled by N_p / 15 (banded factorisations): mean per sample on the paper scenario with
#: ``hpea simulate`` (2026-12-22, this machine): MPC1 0.77 ms, MPC2 0.20, MPC3 0.18, ofmpc 0.52;
#: measured growth to N_p = 120: 7.7x for MPC1 (random samples, fresh setups).
QP_SECONDS_SPARSE_AT_N_P_15 = {"mpc1": 8.0e-4, "mpc2": 2.0e-4, "mpc3": 1.8e-4, "ofmpc": 5.2e-4}


@dataclass(frozen=True)
class RunEstimate:
    """What one run is expected to need.

    Parameters
    ----------
    n_plant_steps, n_ctrl_samples : int
        Plant steps and controller samples.
    memory_bytes : int
        Records and output buffers in memory [bytes].
    timeseries_bytes : int
        Size of the timeseries CSV [bytes] (0 without one).
    step_time_s : float
        Expected controller time per sample [s] (0 when no figure is known).
    wall_s : float
        Expected wall-clock time [s].
    """

    n_plant_steps: int
    n_ctrl_samples: int
    memory_bytes: int
    timeseries_bytes: int
    step_time_s: float
    wall_s: float


def estimate_run(duration_s: float, dt_plant: float, Ts: float, N_p: int | None = None,
                 controller: str = "", timeseries: bool = False,
                 formulation: str = "condensed") -> RunEstimate:
    """Estimate one run's memory and time (module docstring for the figures).

    Parameters
    ----------
    duration_s : float
        Simulated time [s].
    dt_plant, Ts : float
        Plant step and controller period [s].
    N_p : int, optional
        Prediction horizon [samples] (MPCs).
    controller : str
        Controller name (selects :data:`QP_SECONDS_AT_N_P_15`).
    timeseries : bool
        A timeseries CSV is written.
    formulation : {"condensed", "sparse"}
        The MPC QP's form: cost ~N_p^3 (:data:`QP_SECONDS_AT_N_P_15`) or ~N_p
        (:data:`QP_SECONDS_SPARSE_AT_N_P_15`).
    """
    n = int(round(duration_s / dt_plant))
    m = int(round(duration_s / Ts))
    mem = n * BYTES_PER_PLANT_STEP + m * BYTES_PER_CTRL_SAMPLE
    ts = n * TIMESERIES_BYTES_PER_STEP if timeseries else 0
    if timeseries:
        mem += n * TIMESERIES_MEMORY_PER_STEP
    step = 0.0
    if N_p is not None and formulation == "sparse" and controller in QP_SECONDS_SPARSE_AT_N_P_15:
        step = QP_SECONDS_SPARSE_AT_N_P_15[controller] * (N_p / 15.0)
    elif N_p is not None and controller in QP_SECONDS_AT_N_P_15:
        step = QP_SECONDS_AT_N_P_15[controller] * (N_p / 15.0) ** 3
    return RunEstimate(n, m, int(mem), int(ts), step, n / PLANT_STEPS_PER_S + m * step)


def _formulation(settings, controller: str, N_p) -> str:
    """The QP form a controller (its resolved ``formulation``) or its settings run."""
    f = getattr(settings, "formulation", "condensed")
    if f != "auto" or N_p is None:
        return f
    from hpea_analysis.control.mpc import resolve_formulation

    return resolve_formulation(f, controller, N_p, getattr(settings, "backend", "piqp"))


def check_run(duration_s: float, dt_plant: float, settings, controller: str = "",
              timeseries: bool = False, where: str = "") -> tuple[RunEstimate, list[str]]:
    """Refuse a run beyond the limits; return its estimate and the warnings.

    Parameters
    ----------
    duration_s, dt_plant : float
        Simulated time and plant step [s].
    settings : object
        The controller's settings (its ``Ts`` and, for an MPC, ``N_p``), or the controller.
    controller : str
        Its name (the table of the message).
    timeseries : bool
        A timeseries CSV is written.
    where : str
        The reference (for the messages).

    Raises
    ------
    ParameterError
        ``N_p`` beyond :data:`MAX_N_P`, or the estimated memory or wall-clock time beyond
        :data:`MAX_RUN_BYTES` or :data:`MAX_WALL_S` (naming the field that decides it).
    """
    Ts = float(settings.Ts)
    N_p = getattr(settings, "N_p", None)
    table = f"[{controller}] " if controller else ""
    if N_p is not None and N_p > MAX_N_P:
        raise ParameterError(f"{table}N_p = {N_p!r}: beyond the longest prediction horizon allowed, "
                             f"{MAX_N_P} samples (hpea_analysis.sim.limits.MAX_N_P)")
    est = estimate_run(duration_s, dt_plant, Ts, N_p, controller, timeseries,
                       _formulation(settings, controller, N_p))
    length = f"{where}: {duration_s:g} s at dt_plant = {dt_plant:g} s ({est.n_plant_steps:,} plant steps)"
    if est.memory_bytes > MAX_RUN_BYTES:
        raise ParameterError(f"{length} needs about {est.memory_bytes / 1024**3:.3g} GiB of records, "
                             f"beyond the limit {MAX_RUN_BYTES / 1024**3:g} GiB "
                             "(hpea_analysis.sim.limits.MAX_RUN_BYTES): shorten the reference or "
                             "raise dt_plant")
    if est.wall_s > MAX_WALL_S:
        qp = est.n_ctrl_samples * est.step_time_s
        field = (f"{table}N_p = {N_p!r}" if qp > 0.5 * est.wall_s
                 else f"dt_plant = {dt_plant!r} s")
        raise ParameterError(f"{field}: {length} is estimated at {est.wall_s:,.0f} s of wall-clock "
                             f"time, beyond the limit {MAX_WALL_S:g} s "
                             "(hpea_analysis.sim.limits.MAX_WALL_S)")
    warnings = []
    if est.step_time_s > Ts:
        warnings.append(f"{table}N_p = {N_p!r}: one QP is expected to take about "
                        f"{est.step_time_s * 1e3:.3g} ms, longer than T_s = {Ts * 1e3:g} ms on this "
                        "machine: the run is not real-time (samples above T_s are counted in "
                        "budget_overruns)")
    return est, warnings
