"""Per-sample controller time against the prediction horizon N_p (and its goal:
the time at N_p = 120 within 10x the time at N_p = 15, for every MPC).

Each MPC runs the closed loop of a short step scenario (:func:`growth_scenario`) once per
horizon and round (``rounds`` interleaved rounds, the horizons in ascending order in even rounds
and descending in odd ones, so a drift of the machine's speed during the stage falls on both ends
of the ratio alike), built with its Table 1 settings except ``N_p`` (the settings dataclasses of
:mod:`hpea_analysis.control.settings`), so the QP's form is the default ``formulation =
"auto"``'s: condensed at N_p = 15, sparse from the horizons of
:data:`hpea_analysis.control.mpc.AUTO_SPARSE_FROM_N_P` (each row records the form it ran). The per-sample time is the loop's own wall time of each
``step`` call (measurement to command, ``ClosedLoopResult.calc_ns``, the plant running in
between), as the closed-loop figures of the main benchmark; the goal's ratio compares medians
measured the same way on the same scenario, so both horizons are measured here (the main
benchmark's replay of the paper scenario at N_p = 15 is another scenario and method). A row's
median is the median over the rounds of each run's median (``median_us_rounds`` keeps each one);
its p99, mean and max pool every sample of every round.
Solver failures and fallbacks of every run are recorded, never hidden.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable

import numpy as np

from hpea_analysis.bench.names import LABEL
from hpea_analysis.bench.timing import timing_stats
from hpea_analysis.params import Params

__all__ = ["HORIZONS", "GROWTH_DURATION_S", "GROWTH_ROUNDS", "GOAL_HORIZONS", "growth_scenario",
           "horizon_growth"]

#: Horizons measured by ``hpea bench``.
HORIZONS = (15, 30, 60, 120)
#: The goal compares these two (the per-sample time at N_p = 120 within 10x that at N_p = 15).
GOAL_HORIZONS = (15, 120)
#: Length of the growth scenario [s]: 10 samples of the MPCs' 10 ms period. MPC1 at N_p = 120 in
#: the condensed form took about 0.25 s per sample (the dense QP of 600 variables; the sparse
#: form, the default there, about 6 ms), so the scenario is short.
GROWTH_DURATION_S = 0.1
#: Interleaved rounds of the growth stage. One run of 10 samples per horizon gave MPC3 10.1x in a
#: `hpea bench` run beside `make fuzz` (session 7) where three interleaved rounds of
#: ``hpea bench forms`` gave 6.6x: a single short run is at the mercy of the load.
GROWTH_ROUNDS = 3


def growth_scenario(duration: float = GROWTH_DURATION_S):
    """A short step from rest: 20 % of ``duration`` at rest, then a step to 50 mm (a step
    makes the input bounds active, as the paper scenario does)."""
    from hpea_analysis.sim.scenarios import Scenario, Segment

    rest = 0.2 * duration
    return Scenario((Segment("hold", rest, label="rest"), Segment("step", duration - rest, to=0.05, label="step")),
                    0.0, "np-growth", f"{duration:g} s: rest, then a 50 mm step (N_p growth, hpea bench)")


def horizon_growth(params: Params, controllers, horizons=HORIZONS, duration: float = GROWTH_DURATION_S,
                   progress: Callable[[str], None] | None = None,
                   rounds: int = GROWTH_ROUNDS) -> dict[str, Any]:
    """Per-sample time of each MPC in ``controllers`` at each horizon of ``horizons``, in
    ``rounds`` interleaved rounds.

    Returns
    -------
    dict
        ``scenario``, ``duration_s``, ``horizons``, ``rounds`` and per MPC a record: per horizon
        (``rows``) the sample count of one run, the median over the rounds of each run's median
        per-sample time [us] (each in ``median_us_rounds``), p99 / mean / max over all samples,
        the wall time of all its runs, solver failures and fallbacks summed over the rounds and
        whether every run completed; ``ratio_<hi>_over_<lo>`` of the medians at
        :data:`GOAL_HORIZONS` (NaN when either horizon was not measured) and the fitted growth
        exponent ``k`` of ``median ~ N_p^k`` (least squares on the logs; NaN with < 2 horizons).
    """
    from hpea_analysis.control.mpc import resolve_formulation
    from hpea_analysis.control.settings import default_settings_for
    from hpea_analysis.sim.loop import SimOptions, run

    hs = tuple(sorted({int(h) for h in horizons}))
    if any(h < 1 for h in hs):
        raise ValueError(f"horizons {horizons!r}: each must be >= 1")
    if int(rounds) != rounds or rounds < 1:
        raise ValueError(f"rounds = {rounds!r}: must be an integer >= 1")
    rounds = int(rounds)
    sc = growth_scenario(duration)
    out: dict[str, Any] = {"scenario": sc.description, "duration_s": float(duration),
                           "horizons": list(hs), "rounds": rounds, "controllers": {}}
    lo, hi = GOAL_HORIZONS
    for name in controllers:
        settings = {h: default_settings_for(name).replace(N_p=h) for h in hs}
        runs: dict[int, list] = {h: [] for h in hs}  # (result, wall time [s]) per round
        for k in range(rounds):
            for h in (hs if k % 2 == 0 else hs[::-1]):
                if progress is not None:
                    progress(f"[bench] {LABEL[name]}: N_p = {h} on the growth scenario"
                             + (f" (round {k + 1} of {rounds})" if rounds > 1 else "") + " ...")
                t0 = time.perf_counter()
                r = run(name, sc, params, SimOptions(), settings[h])
                runs[h].append((r, time.perf_counter() - t0))
        rows = []
        for h in hs:
            us = [np.asarray(r.calc_ns, float) / 1e3 for r, _ in runs[h]]
            st = timing_stats(np.concatenate(us))
            meds = [timing_stats(u)["median_us"] for u in us]
            s = settings[h]
            rows.append({"N_p": h, "formulation": resolve_formulation(s.formulation, name, h, s.backend),
                         "n_samples": int(us[0].size), "median_us": float(np.median(meds)),
                         "median_us_rounds": meds,
                         "p99_us": st["p99_us"], "mean_us": st["mean_us"], "max_us": st["max_us"],
                         "wall_s": float(sum(w for _, w in runs[h])),
                         "solver_failures": sum(int(r.counters.get("solver_failures", 0)) for r, _ in runs[h]),
                         "fallbacks": sum(int(r.counters.get("fallbacks", 0)) for r, _ in runs[h]),
                         "completed": all(bool(r.completed) for r, _ in runs[h])})
        med = {row["N_p"]: row["median_us"] for row in rows}
        ratio = med[hi] / med[lo] if lo in med and hi in med and med[lo] > 0 else math.nan
        good = [(h, m) for h, m in med.items() if m > 0 and math.isfinite(m)]
        k = float(np.polyfit(np.log([h for h, _ in good]), np.log([m for _, m in good]), 1)[0]) \
            if len(good) >= 2 else math.nan
        out["controllers"][name] = {"rows": rows, f"ratio_{hi}_over_{lo}": ratio, "growth_exponent": k}
    return out
