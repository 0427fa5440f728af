"""Per-sample controller timing: replay the recorded samples through ``step()``, time each call,
and reduce the times to statistics and distributions.

Measurement conditions: the garbage collector is paused inside the timed loops; the replay runs
after an untimed warm-up pass; under a real-time scheduling policy the loops rest outside the
timed region (:class:`Rest`).
"""

from __future__ import annotations

import gc
import math
import os
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from hpea_analysis.bench.names import LABEL
from hpea_analysis.bench.samples import SampleSet
from hpea_analysis.params import Params

__all__ = ["REST_EVERY_S", "REST_S", "RT_PERIOD_SLEEP_S", "realtime_policy", "Rest", "TimingRun",
           "make_bench_controller", "time_controller", "timing_stats", "HIST_EDGES_US",
           "QUANTILES", "distribution"]

#: Outside the timed region, the timing loops rest ``REST_S`` after every ``REST_EVERY_S`` of
#: work. Under ``SCHED_FIFO`` the kernel throttles a real-time task that runs for more than
#: 0.95 s of every second (``sched_rt_runtime_us``) by stopping it for 50 ms, which would
#: show as a 50 ms "sample"; a controller idles between its samples anyway.
REST_EVERY_S = 0.01
REST_S = 0.002


def realtime_policy() -> bool:
    """Whether this process runs under ``SCHED_FIFO`` or ``SCHED_RR``."""
    try:
        return os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR)
    except (AttributeError, OSError):
        return False


#: Under a real-time policy, sleep this long before each timed loop [s]: the kernel's RT budget
#: is accounted per 1 s period, and the untimed work before the loop (the closed loop, the
#: warm-up) may have spent it, which would throttle the first timed samples (measured: a 46 ms
#: "sample" 15 calls into MPC1's replay right after its 2.5 s closed-loop run). Sleeping past a
#: period boundary starts the loop with a full budget.
RT_PERIOD_SLEEP_S = 1.05


class Rest:
    """Call after every timed call: outside the timed region, sleeps ``REST_S`` after every
    ``REST_EVERY_S`` of work; under a real-time policy first sleeps ``RT_PERIOD_SLEEP_S``."""

    def __init__(self):
        if realtime_policy():
            time.sleep(RT_PERIOD_SLEEP_S)
        self.last = time.perf_counter()

    def __call__(self):
        now = time.perf_counter()
        if now - self.last > REST_EVERY_S:
            time.sleep(REST_S)
            self.last = time.perf_counter()

@dataclass(frozen=True, eq=False)
class TimingRun:
    """Per-sample figures of a replay (length ``n``); times in microseconds.

    ``piqp_run_us`` / ``piqp_solve_us``: PIQP's own ``run_time`` (update + solve) and
    ``solve_time`` (NaN for the linear controller). ``first_inputs``: the commands of the
    first pass, scaled like the QP variables for an MPC (for the peer comparison).
    ``replay_max_abs_diff``: largest difference between the first pass's commands and the
    closed loop's (0 when the replay reproduces the run).
    """

    controller: str
    step_us: np.ndarray
    piqp_run_us: np.ndarray
    piqp_solve_us: np.ndarray
    iterations: np.ndarray
    statuses: dict
    fallbacks: int
    passes: int
    pass_len: int
    first_pass_commands: np.ndarray
    first_pass_ok: np.ndarray
    replay_max_abs_diff: float
    gc_paused: bool

    @property
    def n(self) -> int:
        return int(self.step_us.size)


def make_bench_controller(name: str, params: Params):
    """The controller exactly as the closed loop builds it (default settings)."""
    from hpea_analysis.control.registry import build

    return build(name, params)


def time_controller(controller, samples: SampleSet, n_samples: int, warmup: int = 50,
                    pause_gc: bool = True, progress: Callable[[str], None] | None = None,
                    warmup_controller=None) -> TimingRun:
    """Replay ``samples`` through ``controller.step`` in order, whole passes until at least
    ``n_samples`` calls, timing each call with ``time.perf_counter_ns``.

    The controller is reset before every pass (outside the timed region), so each pass is the
    closed loop's own sequence of QPs. An untimed warm-up of ``warmup`` samples comes first,
    on ``warmup_controller`` when given (a second instance built the same way: numba and PIQP
    are then warm while ``controller``'s PIQP session has the closed loop's own history, so
    the first pass reproduces the run exactly; PIQP's answers depend on its session history
    at the 1e-6 level on MPC1's ill-conditioned QP).

    ``progress``, when given, is called with one line of text before the timed passes.
    """
    M = len(samples)
    if M == 0:
        raise ValueError("no samples to replay")
    passes = max(1, math.ceil(int(n_samples) / M))
    n = passes * M
    obs = samples.observations
    wc = controller if warmup_controller is None else warmup_controller
    wc.reset()
    for o in obs[:min(M, warmup)]:
        wc.step(o)
    if progress is not None:
        progress(f"[bench] timing {LABEL.get(samples.controller, samples.controller)}: "
                 f"{passes} passes of {M} samples")
    rest = Rest()
    step_ns = np.empty(n, dtype=np.int64)
    run_us = np.full(n, np.nan)
    solve_us = np.full(n, np.nan)
    iters = np.full(n, -1, dtype=np.int64)
    statuses: dict[str, int] = {}
    fallbacks = 0
    first = np.full(samples.commands.shape, np.nan)
    first_ok = np.zeros(M, dtype=bool)
    perf = time.perf_counter_ns
    gc_was = gc.isenabled()
    if pause_gc:
        gc.collect()
        gc.disable()
    try:
        k = 0
        for p in range(passes):
            controller.reset()
            for j in range(M):
                o = obs[j]
                t0 = perf()
                cmd = controller.step(o)
                t1 = perf()
                step_ns[k] = t1 - t0
                info = cmd.info.to_dict()
                if info:
                    v = info.get("run_time_us")
                    if v is not None:
                        run_us[k] = v
                    v = info.get("solve_time_us")
                    if v is not None:
                        solve_us[k] = v
                    v = info.get("iterations")
                    if v is not None:
                        iters[k] = v
                st = cmd.status
                statuses[st] = statuses.get(st, 0) + 1
                if cmd.fallback:
                    fallbacks += 1
                if p == 0:
                    first[j] = cmd.u
                    first_ok[j] = st in ("solved", "n/a") and not cmd.fallback
                k += 1
                rest()
    finally:
        if pause_gc and gc_was:
            gc.enable()
    rec = samples.commands
    both = np.isfinite(rec) & np.isfinite(first)
    diff = float(np.max(np.abs(rec[both] - first[both]))) if both.any() else math.inf
    if not np.array_equal(np.isfinite(rec), np.isfinite(first)):
        diff = math.inf
    return TimingRun(samples.controller, step_ns / 1e3, run_us, solve_us, iters, statuses, fallbacks,
                     passes, M, first, first_ok, diff, bool(pause_gc))


def timing_stats(us: np.ndarray) -> dict[str, float]:
    """Median, p99, p99.9, max and mean of per-sample times [us] (NaN entries dropped)."""
    a = np.asarray(us, float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"median_us": math.nan, "p99_us": math.nan, "p999_us": math.nan,
                "max_us": math.nan, "mean_us": math.nan, "n": 0}
    return {"median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99)),
            "p999_us": float(np.percentile(a, 99.9)), "max_us": float(a.max()),
            "mean_us": float(a.mean()), "n": int(a.size)}


#: Log-spaced histogram edges of the per-sample time distributions [us]: 1 us .. 100 ms.
HIST_EDGES_US = np.logspace(0.0, 5.0, 101)
QUANTILES = (0.0, 0.001, 0.01, 0.05, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95, 0.99, 0.999, 1.0)


def distribution(us: np.ndarray) -> dict[str, Any]:
    """Histogram on :data:`HIST_EDGES_US` and :data:`QUANTILES` of per-sample times [us]."""
    a = np.asarray(us, float)
    a = a[np.isfinite(a)]
    counts, _ = np.histogram(np.clip(a, HIST_EDGES_US[0], HIST_EDGES_US[-1]), bins=HIST_EDGES_US)
    return {"hist_edges_us": HIST_EDGES_US.tolist(), "hist_counts": counts.tolist(),
            "quantile_p": list(QUANTILES),
            "quantiles_us": np.quantile(a, QUANTILES).tolist() if a.size else []}
