"""Controller speed and closed-loop throughput against the paper's Table 2 and peer solvers.

What is measured (issue 7; ``make bench`` runs :func:`run_benchmark` in full through
``hpea bench`` (:mod:`hpea_analysis.bench.command`), the report's :func:`performance_section` a short version of it):

* **Per-sample controller time**, measurement to command: the wall time of one
  ``Controller.step(Observation)`` call (``time.perf_counter_ns``), over the recorded
  closed-loop samples of the paper-like scenario replayed in order
  (:func:`samples_from_run`, :func:`time_controller`), whole passes until at least
  ``n_samples`` samples. Beside it PIQP's own time for the same call (``compute_timings``:
  ``run_time`` = update + solve), so the Python overhead (step time minus PIQP's time) is
  visible.
* **Peers on the same QPs** (:func:`build_peers`): PIQP's sparse interface and OSQP on the
  identical condensed QP (same ``H``, ``G``, bounds; vectors from the same ``theta``), and a
  cvxpy problem built once with a ``Parameter`` for ``theta`` (the modelling-layer path that
  the paper's YALMIP stands for; PIQP dense behind it, with our settings, so the ratio is the
  modelling layer's cost). Each peer's first input is compared with ours
  (:data:`PEER_TOLERANCES`); every disagreement and every peer failure is counted.
* **Closed-loop throughput** (:func:`closed_loop_throughput`): wall time of the whole paper
  scenario per controller, the real-time factor (simulated seconds per wall second) and
  plant steps per second; the plant alone by
  :func:`hpea_analysis.report.sections.model.plant_throughput`.
* **Goals** (:data:`GOALS`) with their verdicts, and V18 (:func:`v18_checks`): p99 <= 0.5 T_s
  and max <= T_s per controller over >= 10,000 samples.

Measurement conditions (recorded with every result): the garbage collector is paused inside
the timed loops (a real-time Python controller would do the same; the closed-loop runs keep
it on); the replay runs after an untimed warm-up pass (numba compilation, first PIQP setup).
``hpea bench`` may run under ``SCHED_FIFO`` (it records the policy); the report's
in-process measurement runs under the normal policy on whatever else the machine is doing.

Every wall-clock figure sits in a field ending ``_us``/``_ms``/``_s``/``_per_s`` or
``realtime_factor``, or in ``Section.timings`` (V24); verdicts derived from them too.
"""

from __future__ import annotations

import contextlib
import gc
import json
import math
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from hpea_analysis.control.base import Observation
from hpea_analysis.params import TABLE1, Params, params_hash

__all__ = [
    "PAPER_TABLE2_MS", "GOALS", "Goal", "PEER_TOLERANCES", "PEER_NAMES", "V18_MIN_SAMPLES",
    "SampleSet", "samples_from_run", "TimingRun", "time_controller", "timing_stats",
    "qp_thetas", "PeerAnswer", "PIQPSparsePeer", "OSQPPeer", "CvxpyPeer", "build_peers",
    "PeerRun", "run_peer", "closed_loop_throughput", "evaluate_goals", "v18_checks",
    "run_benchmark", "load_bench", "default_bench_path", "performance_section",
    "ascii_chart", "distribution_figure", "CONTROLLERS",
]

CONTROLLERS = ("mpc1", "mpc2", "mpc3", "linear")
MPCS = ("mpc1", "mpc2", "mpc3")
LABEL = {"mpc1": "MPC1", "mpc2": "MPC2", "mpc3": "MPC3", "linear": "Linear"}

#: Table 2 of the paper: (average, maximum) calculation time per sample [ms], MATLAB + YALMIP
#: on a Windows 10 PC with an Intel Core i5.
PAPER_TABLE2_MS = {"mpc1": (4.5, 8.5), "mpc2": (3.9, 6.4), "mpc3": (4.3, 7.2), "linear": (0.003, 0.02)}

#: V18: samples needed per controller (VERIFICATION.md).
V18_MIN_SAMPLES = 10_000

PEER_NAMES = ("piqp_dense", "piqp_sparse", "osqp", "cvxpy")
#: How the plots name and colour the peers.
PEER_COLOR = {"piqp_dense": "tab:gray", "piqp_sparse": "tab:purple", "osqp": "tab:orange",
              "cvxpy": "tab:brown"}
PEER_LABEL = {"piqp_dense": "PIQP dense, no guard", "piqp_sparse": "PIQP sparse", "osqp": "OSQP",
              "cvxpy": "cvxpy + Parameters"}

#: Largest accepted difference between a peer's first input and ours, in the QP's scaled
#: units (input / input_scale: valve commands as they are, forces as fractions of F_e_max or
#: of max|F_p,d|). Reasons:
#:
#: * PIQP sparse and cvxpy (PIQP dense behind it) run the same interior-point method at our
#:   tolerances; on MPC2/MPC3 (Hessian condition 24) the answers agree to ~1e-9, 1e-6 is the
#:   V2/V6 accuracy of the QP. MPC1's Hessian condition (5.3e9) leaves directions resolved
#:   only to ~1e-5..1e-3 by any interior-point answer at eps 1e-10/1e-12 (measured against
#:   the polished answer, see ``mpc.MPC1_SOLVER``), so its tolerance is 1e-2.
#: * PIQP dense without our guard is our own computation (same solver, settings and setup/update
#:   protocol), except that it forms the vectors with numpy's matrix product (our compiled kernel
#:   sums in another order): MPC2/MPC3 must agree to 1e-9; MPC1's Hessian condition (5.3e9)
#:   turns that last-digit difference in ``c`` into up to 2.2e-8 in the first input (measured on
#:   the paper scenario's QPs), hence 1e-6 (its V2 accuracy).
#: * OSQP is first-order (ADMM) with solution polishing; a polished answer is exact on its
#:   active set (~1e-9), an unpolished one only to ``eps`` scaled by the problem: 1e-4 on
#:   MPC2/MPC3; on MPC1 ADMM does not reach the interior-point accuracy at all in a
#:   comparable budget, hence 5e-2 (its disagreements are counted, not hidden).
PEER_TOLERANCES = {
    "piqp_dense": {"mpc1": 1e-6, "mpc2": 1e-9, "mpc3": 1e-9},
    "piqp_sparse": {"mpc1": 1e-2, "mpc2": 1e-6, "mpc3": 1e-6},
    "osqp": {"mpc1": 5e-2, "mpc2": 1e-4, "mpc3": 1e-4},
    "cvxpy": {"mpc1": 1e-2, "mpc2": 1e-6, "mpc3": 1e-6},
}

#: OSQP settings of the peer (OSQP 1.x names): tight tolerances, polishing, warm start.
#: ``max_iter`` is OSQP's default: on MPC1 more does not help (measured on the golden states:
#: 200,000 iterations at eps 1e-9 still fail on half of them, at 1.9 s per solve).
OSQP_SETTINGS = {"eps_abs": 1e-7, "eps_rel": 1e-7, "polishing": True, "polish_refine_iter": 10,
                 "warm_starting": True, "max_iter": 4_000, "verbose": False}

#: Peer timing budget [s]: after the first whole pass (every QP once), further passes run only
#: while the peer's total time stays below this (OSQP on MPC1 takes ~20 ms per QP).
PEER_BUDGET_S = 30.0


@dataclass(frozen=True)
class Goal:
    """One goal of issue 7: ``metric`` of ``controller`` compared with ``limit`` (``sense``
    ``"<="`` or ``">="``) in ``unit``."""

    key: str
    text: str
    controller: str
    metric: str
    limit: float
    sense: str
    unit: str


GOALS: tuple[Goal, ...] = (
    Goal("mpc2_median", "MPC2 median per-sample time", "mpc2", "median_us", 40.0, "<=", "us"),
    Goal("mpc2_p99", "MPC2 p99 per-sample time", "mpc2", "p99_us", 150.0, "<=", "us"),
    Goal("mpc3_median", "MPC3 median per-sample time", "mpc3", "median_us", 40.0, "<=", "us"),
    Goal("mpc3_p99", "MPC3 p99 per-sample time", "mpc3", "p99_us", 150.0, "<=", "us"),
    Goal("mpc1_median", "MPC1 median per-sample time", "mpc1", "median_us", 250.0, "<=", "us"),
    *(Goal(f"{n}_vs_cvxpy", f"{LABEL[n]} speed-up over cvxpy with Parameters (medians)", n,
           "speedup_vs_cvxpy", 40.0, ">=", "x") for n in MPCS),
    *(Goal(f"{n}_vs_paper", f"{LABEL[n]} speed-up over the paper's Table 2 average (our median)",
           n, "speedup_vs_paper_avg", 100.0, ">=", "x") for n in MPCS),
    Goal("mpc3_overhead", "MPC3 Python overhead / PIQP's own time (medians)", "mpc3",
         "overhead_ratio", 0.25, "<=", "ratio"),
    *(Goal(f"{n}_realtime", f"{LABEL[n]} closed loop faster than real time", n, "realtime_factor",
           20.0, ">=", "x") for n in CONTROLLERS),
)


# ============================================================================ samples

@dataclass(frozen=True, eq=False)
class SampleSet:
    """The controller samples of one closed-loop run, as the controller saw them.

    ``observations[j]`` is what the loop gave the controller at its ``j``-th sample,
    ``u_prev[j]`` the command applied before it (absolute; the controller's ``u_init`` for
    ``j = 0`` is not known here and is NaN), ``commands[j]`` what the controller returned.
    """

    controller: str
    Ts: float
    observations: tuple
    u_prev: np.ndarray
    commands: np.ndarray
    source: str

    def __len__(self) -> int:
        return len(self.observations)


def samples_from_run(result, reference, horizon: int) -> SampleSet:
    """Rebuild the observations of a :class:`~hpea_analysis.sim.loop.ClosedLoopResult`.

    The loop samples the controller every ``Ts / dt_plant`` plant steps with the plant state
    at that step (velocity from the state), F_p by (3) from the same state, and the reference
    window of ``horizon + 1`` samples at the controller's period (``Reference.window``), so the
    observations are rebuilt exactly from the per-step records; :func:`time_controller`
    checks this by comparing the replayed commands with the recorded ones.

    Parameters
    ----------
    result : ClosedLoopResult
        A run with ``options["velocity"] == "state"``.
    reference : Reference
        The run's reference on the plant grid (``scenarios.as_reference(source, dt_plant)``).
    horizon : int
        The controller's preview beyond the current sample (``Controller.horizon``).
    """
    if result.options.get("velocity", "state") != "state":
        raise ValueError("samples_from_run needs a run whose controller saw the state velocity")
    n_ctrl = int(round(result.Ts / result.dt_plant))
    obs = []
    for j in range(len(result.t_ctrl)):
        k = j * n_ctrl
        xd, vd, ad = reference.window(k, n_ctrl, int(horizon) + 1)
        obs.append(Observation(t=k * result.dt_plant, x_p=float(result.x_p[k]), v=float(result.v[k]),
                               P_A=float(result.P_A[k]), P_B=float(result.P_B[k]),
                               F_p=float(result.F_p[k]), x_d=xd, v_d=vd, a_d=ad))
    ca = np.asarray(result.cmd_applied, float)
    u_prev = np.vstack([np.full((1, ca.shape[1]), np.nan), ca[:-1]]) if len(ca) else ca
    return SampleSet(result.controller, float(result.Ts), tuple(obs), u_prev,
                     np.asarray(result.cmd, float).copy(), str(result.source))


# ============================================================================ timing ours

#: Outside the timed region, the timing loops rest ``REST_S`` after every ``REST_EVERY_S`` of
#: work. Under ``SCHED_FIFO`` the kernel throttles a real-time task that runs for more than
#: 0.95 s of every second (``sched_rt_runtime_us``) by stopping it for 50 ms, which would
#: show as a 50 ms "sample"; a controller idles between its samples anyway.
REST_EVERY_S = 0.01
REST_S = 0.002


def _realtime_policy() -> bool:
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


class _Rest:
    def __init__(self):
        if _realtime_policy():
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
                    pause_gc: bool = True, progress=None, warmup_controller=None) -> TimingRun:
    """Replay ``samples`` through ``controller.step`` in order, whole passes until at least
    ``n_samples`` calls, timing each call with ``time.perf_counter_ns``.

    The controller is reset before every pass (outside the timed region), so each pass is the
    closed loop's own sequence of QPs. An untimed warm-up of ``warmup`` samples comes first,
    on ``warmup_controller`` when given (a second instance built the same way: numba and PIQP
    are then warm while ``controller``'s PIQP session has the closed loop's own history, so
    the first pass reproduces the run exactly; PIQP's answers depend on its session history
    at the 1e-6 level on MPC1's ill-conditioned QP).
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
    rest = _Rest()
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
    bar = progress.stage(f"timing {LABEL.get(samples.controller, samples.controller)}", total=passes) \
        if progress is not None else None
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
            if bar is not None:
                bar.update(1)
    finally:
        if pause_gc and gc_was:
            gc.enable()
        if bar is not None:
            bar.close()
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


def _distribution(us: np.ndarray) -> dict[str, Any]:
    a = np.asarray(us, float)
    a = a[np.isfinite(a)]
    counts, _ = np.histogram(np.clip(a, HIST_EDGES_US[0], HIST_EDGES_US[-1]), bins=HIST_EDGES_US)
    return {"hist_edges_us": HIST_EDGES_US.tolist(), "hist_counts": counts.tolist(),
            "quantile_p": list(QUANTILES),
            "quantiles_us": np.quantile(a, QUANTILES).tolist() if a.size else []}


# ============================================================================ peers

def qp_thetas(mpc, samples: SampleSet) -> np.ndarray:
    """``theta = [x, r_stack, u_prev]`` of every sample, as the MPC forms it (model
    coordinates; ``u_prev`` of sample 0 is the MPC's ``u_init``)."""
    q = mpc.qp
    u_op = np.asarray(mpc.model.u_op, float)
    u_init = np.asarray(mpc.settings.u_init, float)
    out = np.empty((len(samples), q.n_theta))
    for j, o in enumerate(samples.observations):
        x = mpc.observation_to_state(o)
        r, _ = mpc.reference_stack(o)
        up = samples.u_prev[j] if j > 0 else u_init
        out[j] = q.theta(x, r, np.asarray(up, float) - u_op)
    return out


def scaled_first_inputs(mpc, commands: np.ndarray) -> np.ndarray:
    """Absolute commands -> the QP's scaled first-input variables ``(u - u_op) / scale``."""
    return (np.asarray(commands, float) - np.asarray(mpc.model.u_op, float)) / mpc.qp.scale


@dataclass(frozen=True, eq=False)
class OurAnswers:
    """Our QP answers for a set of ``thetas`` (untimed; a fresh controller's
    :meth:`~hpea_analysis.control.mpc.MPC.solve_qp`): whole answer ``z`` (NaN rows where
    not solved), ``ok`` per sample."""

    z: np.ndarray
    ok: np.ndarray
    #: our certificate's duality gap of each answer (primal minus dual objective, J units;
    #: NaN where not solved): by weak duality it bounds how far the answer's cost can lie
    #: above the optimum
    gap_abs: np.ndarray | None = None


def our_answers(mpc, thetas: np.ndarray) -> OurAnswers:
    """Solve every ``theta`` with ``mpc``'s guarded session (answers verified by it)."""
    q = mpc.qp
    nx, nr = q.nx, q.N * q.ny
    Z = np.full((thetas.shape[0], q.n), np.nan)
    ok = np.zeros(thetas.shape[0], dtype=bool)
    gap = np.full(thetas.shape[0], np.nan)
    for j, th in enumerate(thetas):
        sol = mpc.solve_qp(th[:nx], th[nx:nx + nr], th[nx + nr:])
        if sol.ok and sol.z is not None:
            Z[j] = sol.z
            ok[j] = True
            if sol.kkt is not None:
                gap[j] = sol.kkt.gap_abs
    return OurAnswers(Z, ok, gap)


def qp_cost_and_violation(q, theta: np.ndarray, z: np.ndarray) -> tuple[float, float]:
    """``J = 1/2 z^T H z + c^T z`` of the condensed QP at ``theta`` for ``z`` projected onto
    its variable bounds, and the largest row-bound excess of the projected ``z`` together with
    the projection's size (QP units).

    The projection matters for MPC1: its slacks carry a linear penalty of 1e9, so an answer
    with a slack of -1e-7 (inside a solver's feasibility tolerance) would look 100 units
    cheaper than the optimum without being a better answer.
    """
    c, hl, hu = q.vectors(theta)
    zc = np.minimum(np.maximum(z, q.x_l), q.x_u)
    viol = float(np.max(np.abs(zc - z))) if z.size else 0.0
    z = zc
    J = float(0.5 * z @ q.H @ z + c @ z)
    if q.m:
        g = q.G @ z
        viol = max(viol, float(np.max(np.where(np.isfinite(hl), hl - g, -np.inf))),
                   float(np.max(np.where(np.isfinite(hu), g - hu, -np.inf))))
    return J, viol


#: A peer answer "beats" ours when it is feasible (bound excess <= PEER_FEAS_TOL) and its cost
#: is lower by more than PEER_COST_TOL relative (max(1, |J|)): that would mean our verified
#: answer is not optimal, a real problem. PIQP's eps_rel (1e-9 to 1e-12) bounds our own gap.
PEER_FEAS_TOL = 1e-6
PEER_COST_TOL = 1e-7


@dataclass
class PeerAnswer:
    """A peer's answer: scaled first input ``u0`` and whole answer ``z`` (None when it
    failed), status text, ``ok`` (solved), and the solver's own time [us] (NaN when not
    reported)."""

    u0: np.ndarray | None
    status: str
    ok: bool
    solver_us: float = math.nan
    z: np.ndarray | None = None


class _CondensedPeer:
    """Common part of the peers that take the condensed QP data as matrices."""

    name = "peer"

    def __init__(self, mpc):
        q = mpc.qp
        self.q = q
        self.nu = q.nu
        self.n = q.n
        self.m = q.m
        self.M = np.ascontiguousarray(q.M)
        self.m0 = np.ascontiguousarray(q.m0)

    def _vectors(self, theta):
        out = self.M @ theta + self.m0
        n, m = self.n, self.m
        return out[:n], out[n:n + m], out[n + m:]


class PIQPSparsePeer(_CondensedPeer):
    """PIQP's ``SparseSolver`` on the same condensed QP, with the MPC's PIQP settings.

    Set up once; per sample ``update(c, h_l, h_u)`` + ``solve()``; vectors checked finite and
    sized before every update (PIQP 0.7 corrupts silently otherwise); status checked."""

    name = "piqp_sparse"
    #: set up afresh every sample when the MPC does (MPC1); the sparse peer always updates
    follows_setup_each_sample = False

    def __init__(self, mpc):
        import piqp

        super().__init__(mpc)
        self._piqp = piqp
        self._settings = dict(mpc.settings.solver.items())
        self._settings["compute_timings"] = True
        self._fresh = self.follows_setup_each_sample and bool(mpc.settings.setup_each_sample)
        self._PG = self._matrices()
        self._setup(*self._vectors(np.zeros(self.q.n_theta)))
        self._solved = piqp.PIQP_SOLVED

    def _matrices(self):
        import scipy.sparse as sp

        q = self.q
        return sp.triu(sp.csc_matrix(q.H)).tocsc(), (sp.csc_matrix(q.G) if q.m else None)

    def _new_solver(self):
        return self._piqp.SparseSolver()

    def _setup(self, c, hl, hu):
        q = self.q
        s = self._new_solver()
        for k, v in self._settings.items():
            setattr(s.settings, k, v)
        P, G = self._PG
        s.setup(P, c, None, None, G, hl if q.m else None, hu if q.m else None, q.x_l, q.x_u)
        self.s = s

    def solve(self, theta) -> PeerAnswer:
        c, hl, hu = self._vectors(theta)
        if not (c.shape == (self.n,) and np.isfinite(c).all()):
            return PeerAnswer(None, "rejected_data", False)
        if self.m and (not (hl.shape == (self.m,) and hu.shape == (self.m,))
                       or np.isnan(hl).any() or np.isnan(hu).any()):
            return PeerAnswer(None, "rejected_data", False)
        if self._fresh:
            self._setup(c, hl, hu)
        elif self.m:
            self.s.update(c=c, h_l=hl, h_u=hu)
        else:
            self.s.update(c=c)
        st = self.s.solve()
        r = self.s.result
        ok = st == self._solved
        x = r.x
        fin = ok and np.isfinite(x).all()
        u0 = np.array(x[:self.nu]) if fin else None
        return PeerAnswer(u0, str(getattr(st, "name", st)), bool(fin),
                          1e6 * float(r.info.run_time), np.array(x) if fin else None)


class PIQPDensePeer(PIQPSparsePeer):
    """Our own solver without our guard: PIQP's ``DenseSolver`` with the MPC's settings and
    per-sample protocol (update, or a fresh setup for MPC1), the vectors checked as little as
    the PIQP sharp edges require, nothing verified after the solve and no retry. Its time is
    the floor of any PIQP controller driven from Python; ours minus it is the cost of the
    guard, the certificate and the controller's bookkeeping (and of the observation-to-command
    path: the peers start from theta)."""

    name = "piqp_dense"
    follows_setup_each_sample = True

    def _matrices(self):
        q = self.q
        return np.ascontiguousarray(q.H), (np.ascontiguousarray(q.G) if q.m else None)

    def _new_solver(self):
        return self._piqp.DenseSolver()


class OSQPPeer(_CondensedPeer):
    """OSQP on the same condensed QP: ``A = [G; I]``, ``l = [h_l; x_l]``, ``u = [h_u; x_u]``,
    :data:`OSQP_SETTINGS`; set up once, ``update(q, l, u)`` + ``solve()`` per sample."""

    name = "osqp"

    def __init__(self, mpc, settings: dict | None = None):
        import osqp
        import scipy.sparse as sp

        super().__init__(mpc)
        q = self.q
        self.settings = dict(OSQP_SETTINGS if settings is None else settings)
        A = sp.vstack([sp.csc_matrix(q.G), sp.identity(q.n, format="csc")]).tocsc() if q.m \
            else sp.identity(q.n, format="csc")
        c, hl, hu = self._vectors(np.zeros(q.n_theta))
        self.s = osqp.OSQP()
        self.s.setup(sp.triu(sp.csc_matrix(q.H)).tocsc(), c, A, self._lo(hl), self._hi(hu),
                     **self.settings)
        self._solved = osqp.SolverStatus.OSQP_SOLVED

    def _lo(self, hl):
        return np.concatenate([hl, self.q.x_l]) if self.m else self.q.x_l.copy()

    def _hi(self, hu):
        return np.concatenate([hu, self.q.x_u]) if self.m else self.q.x_u.copy()

    def solve(self, theta) -> PeerAnswer:
        c, hl, hu = self._vectors(theta)
        if not np.isfinite(c).all() or (self.m and (np.isnan(hl).any() or np.isnan(hu).any())):
            return PeerAnswer(None, "rejected_data", False)
        if self.m:
            self.s.update(q=c, l=self._lo(hl), u=self._hi(hu))
        else:
            self.s.update(q=c)
        r = self.s.solve(raise_error=False)  # statuses are checked here, not raised
        ok = r.info.status_val == self._solved
        x = r.x
        fin = bool(ok and x is not None and np.isfinite(x).all())
        status = str(r.info.status) + ("" if r.info.status_polish == 1 else " (unpolished)")
        return PeerAnswer(np.array(x[:self.nu]) if fin else None, status, fin,
                          1e6 * float(r.info.run_time), np.array(x) if fin else None)


class CvxpyPeer:
    """The MPC QP written once in cvxpy with a ``Parameter`` for ``theta`` (DPP):

    ``minimize 1/2 z^T H z + (F theta + f0)^T z`` subject to ``x_l <= z <= x_u`` (variable
    bounds) and, for every finite side of every row, ``G z >= Hl theta + hl0`` /
    ``G z <= Hu theta + hu0``. Solved by PIQP's dense backend with the MPC's PIQP settings
    and ``warm_start=True`` (cvxpy keeps the PIQP session and updates the changed vectors), so
    the time beyond PIQP's is the modelling layer's."""

    name = "cvxpy"

    def __init__(self, mpc):
        import cvxpy as cp

        q = mpc.qp
        self.cp = cp
        self.q = q  # for the cost comparison only; the cvxpy problem is built from its parts
        self.nu = q.nu
        self.theta = cp.Parameter(q.n_theta)
        self.z = cp.Variable(q.n, bounds=[q.x_l, q.x_u])
        c = q.F @ self.theta + q.f0
        cons = []
        if q.m:
            rl = np.flatnonzero(np.isfinite(q.hl0))
            ru = np.flatnonzero(np.isfinite(q.hu0))
            if rl.size:
                cons.append(q.G[rl] @ self.z >= q.Hl[rl] @ self.theta + q.hl0[rl])
            if ru.size:
                cons.append(q.G[ru] @ self.z <= q.Hu[ru] @ self.theta + q.hu0[ru])
        obj = cp.Minimize(0.5 * cp.quad_form(self.z, cp.psd_wrap(q.H)) + c @ self.z)
        self.prob = cp.Problem(obj, cons)
        if not self.prob.is_dcp(dpp=True):
            raise ValueError("cvxpy peer: problem is not DPP")
        opts = dict(mpc.settings.solver.items())
        opts.pop("verbose", None)
        opts.pop("num_threads", None)  # not a per-solve option of cvxpy's PIQP interface
        opts["compute_timings"] = True
        self.opts = opts

    def solve(self, theta) -> PeerAnswer:
        cp = self.cp
        if not np.isfinite(theta).all():
            return PeerAnswer(None, "rejected_data", False)
        self.theta.value = theta
        try:
            self.prob.solve(solver=cp.PIQP, backend="dense", warm_start=True, **self.opts)
        except cp.error.SolverError as exc:
            return PeerAnswer(None, f"solver_error: {exc}", False)
        st = self.prob.status
        z = self.z.value
        ok = bool(st == cp.OPTIMAL and z is not None and np.isfinite(z).all())
        t = self.prob.solver_stats.solve_time
        return PeerAnswer(np.array(z[:self.nu]) if ok else None, str(st), ok,
                          1e6 * float(t) if t is not None else math.nan,
                          np.array(z) if ok else None)


_PEER_CLASSES = {"piqp_dense": PIQPDensePeer, "piqp_sparse": PIQPSparsePeer, "osqp": OSQPPeer,
                 "cvxpy": CvxpyPeer}


def build_peers(mpc, names=PEER_NAMES) -> dict[str, Any]:
    """The peers of ``mpc`` by name; a peer whose package is missing is left out and named in
    the returned ``"_missing"`` entry (never silently)."""
    out: dict[str, Any] = {}
    missing = []
    for n in names:
        try:
            out[n] = _PEER_CLASSES[n](mpc)
        except ImportError as exc:
            missing.append(f"{n}: {exc}")
    if missing:
        out["_missing"] = missing
    return out


@dataclass(frozen=True, eq=False)
class PeerRun:
    """A peer over the sample sequence: per-call wall time [us] (theta in hand to first input
    out), the solver's own time, and, on the first pass, its answers against ours.

    ``compared``: samples where both solved; ``disagreements``: first input beyond
    ``tolerance``; of those, ``peer_worse`` had a higher cost than ours or violated a bound
    (the peer's inaccuracy). ``peer_better`` counts feasible peer answers cheaper than ours by
    more than ``PEER_COST_TOL`` *and* below our certified lower bound of the optimum (our
    answer's own cost minus its certified duality gap: our certificate would then be wrong, a
    real problem); ``peer_cheaper_within_gap`` those cheaper by more than ``PEER_COST_TOL`` but
    not below that bound (our answer is as accurate as its certificate says, no more:
    reported, and ``max_cheaper_within_gap_rel`` is the largest). ``max_cost_gap_rel`` is the largest ``(J_ours - J_peer) /
    max(1, |J_ours|)`` (> 0: the peer was cheaper), ``max_peer_violation`` the peer's largest
    bound excess. ``failures``: peer statuses other than solved, by status.
    """

    peer: str
    controller: str
    call_us: np.ndarray
    solver_us: np.ndarray
    failures: dict
    compared: int
    max_first_input_diff: float
    tolerance: float
    disagreements: int
    skipped_ours_not_solved: int
    peer_worse: int = 0
    peer_better: int = 0
    max_cost_gap_rel: float = -math.inf
    max_peer_violation: float = 0.0
    peer_cheaper_within_gap: int = 0
    max_cheaper_within_gap_rel: float = 0.0

    @property
    def agrees(self) -> bool:
        """Every first input within tolerance, no peer failure."""
        return self.disagreements == 0 and not self.failures and self.compared > 0

    @property
    def ours_optimal(self) -> bool:
        """No feasible peer answer was cheaper than ours."""
        return self.peer_better == 0


class _quiet_stdout:
    """Send file descriptor 1 to /dev/null (OSQP's C library prints "Polishing not needed"
    even with ``verbose=False``); restored on exit. Does nothing when fd 1 cannot be dup'ed."""

    def __enter__(self):
        self.saved = None
        try:
            import sys

            sys.stdout.flush()
            self.saved = os.dup(1)
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.close(devnull)
        except OSError:
            self.saved = None
        return self

    def __exit__(self, *exc):
        if self.saved is not None:
            os.dup2(self.saved, 1)
            os.close(self.saved)
            self.saved = None
        return False


def run_peer(peer, controller: str, thetas: np.ndarray, ours: OurAnswers, n_samples: int,
             q=None, pause_gc: bool = True, budget_s: float = PEER_BUDGET_S) -> PeerRun:
    """Time ``peer.solve`` over ``thetas`` in order (whole passes until ``n_samples``, or
    fewer passes when they would exceed ``budget_s``; the first pass always runs) and compare
    its answers with ``ours`` on the first pass (first input; cost and feasibility with the
    condensed QP ``q``, default ``peer.q``)."""
    M = thetas.shape[0]
    passes = max(1, math.ceil(int(n_samples) / M))
    n = passes * M
    call = np.empty(n)
    solver = np.full(n, np.nan)
    failures: dict[str, int] = {}
    tol = PEER_TOLERANCES[peer.name][controller]
    q = getattr(peer, "q", None) if q is None else q
    nu = peer.nu
    answers: list = [None] * M
    perf = time.perf_counter_ns
    rest = _Rest()
    gc_was = gc.isenabled()
    if pause_gc:
        gc.collect()
        gc.disable()
    t_start = time.perf_counter()
    quiet = _quiet_stdout() if peer.name == "osqp" else contextlib.nullcontext()
    quiet.__enter__()
    try:
        k = 0
        for p in range(passes):
            if p and time.perf_counter() - t_start > budget_s * (p / (p + 1)):
                break
            for j in range(M):
                th = thetas[j]
                t0 = perf()
                ans = peer.solve(th)
                t1 = perf()
                call[k] = (t1 - t0) / 1e3
                solver[k] = ans.solver_us
                k += 1
                rest()
                if not ans.ok:
                    if p == 0:
                        failures[ans.status] = failures.get(ans.status, 0) + 1
                elif p == 0:
                    answers[j] = ans
    finally:
        quiet.__exit__(None, None, None)
        if pause_gc and gc_was:
            gc.enable()
    call, solver = call[:k], solver[:k]
    worst, bad, compared, skipped, worse, better = 0.0, 0, 0, 0, 0, 0
    gap_max, viol_max = -math.inf, 0.0
    within, within_max = 0, 0.0
    for j, ans in enumerate(answers):
        if ans is None:
            continue
        if not ours.ok[j]:
            skipped += 1
            continue
        compared += 1
        d = float(np.max(np.abs(ans.u0 - ours.z[j, :nu])))
        worst = max(worst, d)
        gap = math.nan
        if q is not None and ans.z is not None:
            J_o, _ = qp_cost_and_violation(q, thetas[j], ours.z[j])
            J_p, v_p = qp_cost_and_violation(q, thetas[j], ans.z)
            gap = (J_o - J_p) / max(1.0, abs(J_o))
            gap_max = max(gap_max, gap)
            viol_max = max(viol_max, v_p)
            if v_p <= PEER_FEAS_TOL and gap > PEER_COST_TOL:
                cert = ours.gap_abs[j] if ours.gap_abs is not None else math.nan
                # weak duality: our dual objective J_raw - gap (J_raw: our answer's cost as
                # returned, before the projection onto the bounds) is a lower bound of the
                # optimum; a feasible peer can only be cheaper than that if our certificate
                # is wrong (1 % and 1e-9 for round-off). Above it, the peer is cheaper than
                # our *projected* answer: our primal tolerance (~1e-12) times MPC1's 1e9 slack
                # penalty, as certified
                c_o = q.vectors(thetas[j])[0]
                z_o = ours.z[j]
                J_raw = float(0.5 * z_o @ q.H @ z_o + c_o @ z_o)
                if math.isfinite(cert) and J_p >= J_raw - (1.01 * cert + 1e-9):
                    within += 1
                    within_max = max(within_max, gap)
                else:
                    better += 1
        if not d <= tol:
            bad += 1
            if not (math.isfinite(gap) and gap > PEER_COST_TOL and v_p <= PEER_FEAS_TOL):
                worse += 1
    return PeerRun(peer.name, controller, call, solver, failures, compared, worst, tol, bad, skipped,
                   worse, better, gap_max, viol_max, within, within_max)


# ============================================================================ closed loop

def closed_loop_throughput(params: Params, source, name: str, warm: bool = True):
    """Run the whole scenario once for ``name`` and time it.

    Returns ``(result, figures)`` with ``wall_s``, ``simulated_s``, ``realtime_factor``,
    ``plant_steps_per_s`` and the in-loop per-sample controller times (``calc_*_us``: the
    loop's own ``perf_counter_ns`` around each ``step``, the plant running in between) and
    PIQP's median solve time there. ``warm`` first runs 0.2 s untimed (numba compilation).
    """
    from hpea_analysis.sim.loop import SimOptions, run

    if warm:
        run(name, source, params, SimOptions(duration=0.2))
    t0 = time.perf_counter()
    r = run(name, source, params, SimOptions())
    wall = time.perf_counter() - t0
    calc = timing_stats(np.asarray(r.calc_ns, float) / 1e3)
    st = np.asarray(r.solve_time_us, float)
    fig = {"wall_s": wall, "simulated_s": r.duration, "realtime_factor": r.duration / wall,
           "plant_steps": r.n_steps, "plant_steps_per_s": r.n_steps / wall,
           "controller_samples": int(len(r.calc_ns)),
           "calc_median_us": calc["median_us"], "calc_p99_us": calc["p99_us"],
           "calc_max_us": calc["max_us"], "calc_mean_us": calc["mean_us"],
           "piqp_solve_median_us": float(np.nanmedian(st)) if np.isfinite(st).any() else math.nan,
           "solver_failures": int(r.counters.get("solver_failures", 0)),
           "fallbacks": int(r.counters.get("fallbacks", 0)), "completed": bool(r.completed)}
    return r, fig


# ============================================================================ the benchmark

def _controller_record(tr: TimingRun, Ts: float) -> dict[str, Any]:
    s = timing_stats(tr.step_us)
    run = timing_stats(tr.piqp_run_us)
    solve = timing_stats(tr.piqp_solve_us)
    over = tr.step_us - tr.piqp_run_us
    over_med = float(np.nanmedian(over)) if np.isfinite(over).any() else math.nan
    it = tr.iterations[tr.iterations >= 0]
    paper_avg, paper_max = PAPER_TABLE2_MS.get(tr.controller, (math.nan, math.nan))
    rec = {
        "n_samples": tr.n, "passes": tr.passes, "samples_per_pass": tr.pass_len,
        "Ts_ms": Ts * 1e3,
        "median_us": s["median_us"], "p99_us": s["p99_us"], "p999_us": s["p999_us"],
        "max_us": s["max_us"], "mean_us": s["mean_us"],
        "piqp_median_us": run["median_us"], "piqp_p99_us": run["p99_us"],
        "piqp_solve_median_us": solve["median_us"],
        "overhead_median_us": over_med,
        "overhead_ratio": over_med / run["median_us"] if run["n"] else math.nan,
        "iterations_median": float(np.median(it)) if it.size else math.nan,
        "iterations_max": int(it.max()) if it.size else -1,
        "statuses": dict(sorted(tr.statuses.items())), "fallbacks": int(tr.fallbacks),
        "replay_max_abs_diff": tr.replay_max_abs_diff,
        "paper_avg_ms": paper_avg, "paper_max_ms": paper_max,
        "speedup_vs_paper_avg": paper_avg * 1e3 / s["median_us"],
        "speedup_mean_vs_paper_avg": paper_avg * 1e3 / s["mean_us"],
        "v18_p99_limit_ms": 0.5 * Ts * 1e3, "v18_max_limit_ms": Ts * 1e3,
    }
    rec.update(_distribution(tr.step_us))
    return rec


def _peer_record(pr: PeerRun, ours_median_us: float) -> dict[str, Any]:
    s = timing_stats(pr.call_us)
    sv = timing_stats(pr.solver_us)
    return {"median_us": s["median_us"], "p99_us": s["p99_us"], "max_us": s["max_us"],
            "n_samples": int(pr.call_us.size), "solver_median_us": sv["median_us"],
            "failures": dict(sorted(pr.failures.items())), "compared": pr.compared,
            "max_first_input_diff": pr.max_first_input_diff, "tolerance": pr.tolerance,
            "disagreements": pr.disagreements, "skipped_ours_not_solved": pr.skipped_ours_not_solved,
            "agrees": pr.agrees, "peer_worse": pr.peer_worse, "peer_better": pr.peer_better,
            "ours_optimal": pr.ours_optimal, "max_cost_gap_rel": pr.max_cost_gap_rel,
            "max_peer_violation": pr.max_peer_violation,
            "peer_cheaper_within_gap": pr.peer_cheaper_within_gap,
            "max_cheaper_within_gap_rel": pr.max_cheaper_within_gap_rel,
            "ratio_ours_over_peer": ours_median_us / s["median_us"],
            "speedup": s["median_us"] / ours_median_us}


def run_benchmark(params: Params = TABLE1, source=None, n_samples: int = V18_MIN_SAMPLES,
                  peers: tuple = PEER_NAMES, peer_samples: int | None = None,
                  controllers: tuple = CONTROLLERS, plant: bool = True, progress=None,
                  pause_gc: bool = True, runs: dict | None = None) -> dict[str, Any]:
    """The whole benchmark as one JSON-able document (see ``hpea bench``, :mod:`hpea_analysis.bench.command`).

    Parameters
    ----------
    params : Params
    source : Scenario, optional
        Reference; default the paper-like scenario.
    n_samples : int
        Per-sample timing: at least this many calls per controller (whole passes).
    peers : tuple of str
        Peers to measure on the MPCs' QPs (:data:`PEER_NAMES`); ``()`` for none.
    peer_samples : int, optional
        Calls per peer (whole passes); default ``n_samples``.
    controllers : tuple of str
    plant : bool
        Also measure the plant alone (``model_report.plant_throughput``).
    progress : report.Progress, optional
    pause_gc : bool
        Pause the garbage collector inside the timed loops.
    runs : dict, optional
        Closed-loop results to reuse (``{name: ClosedLoopResult}`` of ``source``); then the
        closed loop is not run (and not timed) here.
    """
    from hpea_analysis.sim.scenarios import as_reference, paper_scenario

    source = paper_scenario() if source is None else source
    ref = as_reference(source, params.dt_plant)
    peer_samples = n_samples if peer_samples is None else int(peer_samples)
    doc: dict[str, Any] = {"schema": 1, "params_hash": params_hash(params), "scenario": ref.source,
                           "n_samples_requested": int(n_samples), "peer_samples_requested": peer_samples,
                           "gc_paused_in_timed_loops": bool(pause_gc), "controllers": {},
                           "machine": machine_info()}
    for name in controllers:
        if runs is not None and name in runs:
            result, cl = runs[name], None
        else:
            result, cl = closed_loop_throughput(params, source, name)
        ctrl = make_bench_controller(name, params)
        samples = samples_from_run(result, ref, ctrl.horizon)
        tr = time_controller(ctrl, samples, n_samples, pause_gc=pause_gc, progress=progress,
                             warmup_controller=make_bench_controller(name, params))
        rec = _controller_record(tr, ctrl.Ts)
        if cl is not None:
            rec["closed_loop"] = cl
            rec["realtime_factor"] = cl["realtime_factor"]
        rec["peers"] = {}
        if name in MPCS and peers:
            thetas = qp_thetas(ctrl, samples)
            ours = our_answers(make_bench_controller(name, params), thetas)
            built = build_peers(ctrl, peers)
            if "_missing" in built:
                rec["peers_missing"] = built.pop("_missing")
            for pname, peer in built.items():
                if progress is not None:
                    progress.log(f"[bench] {LABEL[name]}: peer {pname} ...")
                pr = run_peer(peer, name, thetas, ours, peer_samples, pause_gc=pause_gc)
                rec["peers"][pname] = _peer_record(pr, rec["median_us"])
            for pname, pr in rec["peers"].items():
                rec[f"speedup_vs_{pname}"] = pr["speedup"]
        doc["controllers"][name] = rec
    if plant:
        from hpea_analysis.report.sections.model import plant_throughput

        doc["plant"] = plant_throughput(params)
    doc["goals"] = evaluate_goals(doc)
    doc["v18"] = [c.to_json() for c in v18_checks(doc, "bench")]
    doc["machine"]["loadavg_after"] = _loadavg()
    return doc


def _loadavg():
    try:
        return list(os.getloadavg())
    except OSError:
        return None


def machine_info() -> dict[str, Any]:
    """What the figures depend on: CPU, cores, load, scheduling policy, versions."""
    from importlib import metadata

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        pol = os.sched_getscheduler(0)
        policy = {getattr(os, "SCHED_OTHER", 0): "SCHED_OTHER", getattr(os, "SCHED_FIFO", 1): "SCHED_FIFO",
                  getattr(os, "SCHED_RR", 2): "SCHED_RR"}.get(pol, str(pol))
    except (AttributeError, OSError):
        policy = "unknown"
    vers = {}
    for pkg in ("numpy", "scipy", "piqp", "osqp", "cvxpy", "numba"):
        try:
            vers[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            vers[pkg] = "not installed"
    try:
        import piqp.instruction_set as iset

        simd = "avx512" if iset.avx512f else ("avx2" if iset.avx2 else "generic")
    except ImportError:
        simd = "unknown"
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "sched_policy": policy, "loadavg_before": _loadavg(), "versions": vers,
            "piqp_module": simd, "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE")}


# ============================================================================ goals and V18

def _metric(doc, g: Goal):
    rec = doc.get("controllers", {}).get(g.controller)
    if rec is None:
        return math.nan
    v = rec.get(g.metric, math.nan)
    return float(v) if v is not None else math.nan


def evaluate_goals(doc: dict, unmeasured: str = "NOT MEASURED") -> list[dict[str, Any]]:
    """Each goal of :data:`GOALS` with the measured figure and a verdict saying by how much
    it is met or missed (``factor``: measured / limit for ``<=``, limit / measured for ``>=``;
    > 1 means missed by that factor). A goal without a figure gets ``unmeasured``."""
    out = []
    for g in GOALS:
        v = _metric(doc, g)
        if not math.isfinite(v):
            out.append({"key": g.key, "goal": g.text, "limit": g.limit, "sense": g.sense,
                        "unit": g.unit, "measured": v, "met": False, "factor": math.nan,
                        "verdict": unmeasured})
            continue
        met = v <= g.limit if g.sense == "<=" else v >= g.limit
        factor = v / g.limit if g.sense == "<=" else (g.limit / v if v > 0 else math.inf)
        if met:
            verdict = "MET"
        else:
            verdict = f"NOT MET: {factor:.2f}x {'over' if g.sense == '<=' else 'short of'} the goal"
        out.append({"key": g.key, "goal": g.text, "limit": g.limit, "sense": g.sense, "unit": g.unit,
                    "measured": v, "met": bool(met), "factor": factor, "verdict": verdict})
    return out


def v18_checks(doc: dict, source: str) -> list:
    """V18 records, two per controller (p99 and max, in ms): pass when p99 <= 0.5 T_s,
    max <= T_s and at least :data:`V18_MIN_SAMPLES` samples were timed."""
    from hpea_analysis.checks import CheckResult

    out = []
    for name in CONTROLLERS:
        rec = doc.get("controllers", {}).get(name)
        if rec is None:
            continue
        n = int(rec["n_samples"])
        enough = n >= V18_MIN_SAMPLES
        Ts_ms = float(rec["Ts_ms"])
        det = {"controller": name, "n_samples": n, "Ts_ms": Ts_ms, "source": source,
               "p99_ms": rec["p99_us"] / 1e3, "max_ms": rec["max_us"] / 1e3,
               "median_ms": rec["median_us"] / 1e3,
               "sched_policy": doc.get("machine", {}).get("sched_policy", "unknown")}
        if not enough:
            det["reason"] = (f"only {n} samples timed (< {V18_MIN_SAMPLES}); `make bench` times "
                             f">= {V18_MIN_SAMPLES}")
        for what, key, lim in (("p99", "p99_us", 0.5 * Ts_ms), ("max", "max_us", Ts_ms)):
            fig = rec[key] / 1e3
            out.append(CheckResult("V18", f"{LABEL[name]} per-sample time {what} [ms]", fig,
                                   f"<= {lim:g} ms over >= {V18_MIN_SAMPLES} samples",
                                   bool(enough and fig <= lim),
                                   "hpea bench / make bench (wall clock: not a unit test)",
                                   own_threshold=False, details=det))
    return out


# ============================================================================ bench.json

def default_bench_path(folder: Path | str | None = None) -> Path:
    """``$HPEA_BENCH_JSON`` when set, else ``bench.json`` in ``folder`` (a report's output
    folder; ``hpea bench`` and ``hpea report`` both default to ``reports/``), else
    ``reports/bench.json`` of this checkout."""
    env = os.environ.get("HPEA_BENCH_JSON")
    if env:
        return Path(env)
    if folder is not None:
        return Path(folder) / "bench.json"
    return Path(__file__).resolve().parents[2] / "reports" / "bench.json"


def load_bench(path: Path | None, params: Params) -> tuple[dict | None, str]:
    """Read a bench document; returns ``(doc or None, note)``. A document made with other
    parameters or of another schema is not used (the note says why)."""
    path = default_bench_path() if path is None else Path(path)
    if not path.is_file():
        return None, f"no benchmark file at {path.name} (run `make bench`)"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        return None, f"{path.name} unreadable: {exc}"
    if not isinstance(doc, dict) or doc.get("schema") != 1 or "controllers" not in doc:
        return None, f"{path.name}: not a schema-1 benchmark document"
    if doc.get("params_hash") != params_hash(params):
        return None, f"{path.name} was measured with other parameters (hash differs); not used"
    return doc, f"{path.name} ({doc.get('created_utc', 'time unknown')}, {doc.get('git', 'git unknown')})"


# ============================================================================ rendering

def ascii_chart(doc: dict, width: int = 60) -> str:
    """A text chart of each controller's per-sample times on a log axis from 1 us to 100 ms:
    ``|`` spans p1..p99 (from the quantiles), ``M`` the median, ``X`` the maximum, ``:`` the
    V18 limits 0.5 T_s and T_s."""
    lo, hi = 0.0, 5.0  # log10 us

    def col(us):
        if not (us and us > 0 and math.isfinite(us)):
            return None
        return int(round((min(max(math.log10(us), lo), hi) - lo) / (hi - lo) * (width - 1)))

    lines = [" " * 8 + "".join(f"{lab:<{width // 5}}" for lab in ("1us", "10us", "100us", "1ms", "10ms"))
             + "100ms"]
    for name in CONTROLLERS:
        rec = doc.get("controllers", {}).get(name)
        if not rec:
            continue
        row = [" "] * width
        for d in range(6):
            c = col(10.0 ** d)
            if c is not None:
                row[c] = "."
        Ts_us = rec["Ts_ms"] * 1e3
        for lim in (0.5 * Ts_us, Ts_us):
            row[col(lim)] = ":"
        qp_, qs = rec.get("quantile_p", []), rec.get("quantiles_us", [])
        q = dict(zip(qp_, qs))
        a, b = col(q.get(0.01, rec["median_us"])), col(rec["p99_us"])
        a = col(rec["median_us"]) if a is None else a
        b = a if b is None else b
        for c in range(a, b + 1):
            if row[c] in " .":
                row[c] = "-"
        row[col(rec["median_us"])] = "M"
        row[col(rec["max_us"])] = "X"
        lines.append(f"{LABEL[name]:<8}" + "".join(row))
    lines.append("M median, - p1..p99, X max, : 0.5 Ts and Ts (V18 limits)")
    return "\n".join(lines)


def distribution_figure(doc: dict, title: str):
    """Per-sample time distributions (histograms on a log axis) of every controller against
    its sample period, the V18 limits, the goals and the paper's Table 2 figures."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in CONTROLLERS if n in doc.get("controllers", {})]
    fig, axes = plt.subplots(len(names), 1, figsize=(8.5, 1.9 * len(names) + 0.6), sharex=True,
                             squeeze=False)
    goal_us = {g.controller: g.limit for g in GOALS if g.metric == "median_us"}
    for ax, name in zip(axes[:, 0], names):
        rec = doc["controllers"][name]
        e = np.asarray(rec["hist_edges_us"], float)
        cnt = np.asarray(rec["hist_counts"], float)
        frac = cnt / max(1.0, cnt.sum())
        ax.stairs(frac, e, fill=True, color="tab:blue", alpha=0.6, label="per-sample time")
        Ts_us = rec["Ts_ms"] * 1e3
        ax.axvline(Ts_us, color="k", lw=1.5, label="T_s (the controller's sample period)")
        ax.axvline(0.5 * Ts_us, color="k", lw=1, ls="--", label="0.5 T_s (V18 p99)")
        pa, pm = PAPER_TABLE2_MS[name]
        ax.axvline(pa * 1e3, color="tab:red", lw=1.2, label="paper avg (Table 2)")
        ax.axvline(pm * 1e3, color="tab:red", lw=1.2, ls=":", label="paper max (Table 2)")
        if name in goal_us:
            ax.axvline(goal_us[name], color="tab:green", lw=1.2, ls="-.", label="goal (median)")
        for pname, pr in rec.get("peers", {}).items():
            ax.plot([pr["median_us"]], [0.0], marker="v", ms=7, ls="none",
                    color=PEER_COLOR.get(pname, "0.4"), label=f"{PEER_LABEL.get(pname, pname)} median")
        ax.set_xscale("log")
        ax.set_xlim(1.0, 1e5)
        ax.set_ylabel(LABEL[name])
        ax.text(0.99, 0.9, f"T_s = {rec['Ts_ms']:g} ms; median {rec['median_us']:.0f} us, p99 "
                f"{rec['p99_us']:.0f} us, max {rec['max_us']:.0f} us, n = {rec['n_samples']}",
                transform=ax.transAxes,
                ha="right", va="top", fontsize=8,
                bbox={"boxstyle": "round,pad=0.25", "facecolor": "white", "edgecolor": "0.8"})
    # one legend for all panels, below them (per-panel legends hid the histograms)
    seen: dict[str, Any] = {}
    for ax in axes[:, 0]:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(lab, h)
    axes[-1, 0].set_xlabel("per-sample controller time, measurement to command [us]")
    fig.suptitle(title, fontsize=10)
    fig.legend(list(seen.values()), list(seen), loc="lower center", ncol=4, fontsize=7,
               frameon=False)
    fig.tight_layout(rect=(0, 0.075 + 0.01 * max(0, 4 - len(names)), 1, 1))
    return fig


def _fmt(v, nd=3):
    if v is None:
        return "n/a"
    if isinstance(v, str):
        return v
    v = float(v)
    if not math.isfinite(v):
        return "n/a"
    return f"{v:.{nd}g}"


def goals_table_rows(doc: dict) -> list[list]:
    return [[g["goal"], f"{g['sense']} {g['limit']:g} {g['unit']}", _fmt(g["measured"]), g["verdict"]]
            for g in doc.get("goals", evaluate_goals(doc))]


def controller_table_rows(doc: dict) -> list[list]:
    rows = []
    for name in CONTROLLERS:
        r = doc.get("controllers", {}).get(name)
        if r is None:
            continue
        peers = r.get("peers", {})

        def pm(p):
            return _fmt(peers[p]["median_us"]) if p in peers else "-"

        def rt(p):
            return _fmt(peers[p]["ratio_ours_over_peer"]) if p in peers else "-"

        rows.append([LABEL[name], r["n_samples"], _fmt(r["median_us"]), _fmt(r["p99_us"]),
                     _fmt(r["max_us"]), _fmt(r["mean_us"]), _fmt(r["piqp_median_us"]),
                     _fmt(r["overhead_median_us"]), pm("piqp_dense"), pm("piqp_sparse"), pm("osqp"),
                     pm("cvxpy"), rt("piqp_dense"), rt("piqp_sparse"), rt("osqp"), rt("cvxpy"),
                     _fmt(r["paper_avg_ms"] * 1e3), _fmt(r.get("realtime_factor"))])
    return rows


AGREEMENT_COLUMNS = ["controller", "peer", "compared", "max |u0 diff| (scaled)", "tolerance",
                     "disagreements", "of which peer costlier or infeasible",
                     "max (J_ours - J_peer) rel", "peer cheaper, within our certified gap",
                     "peer cheaper beyond it", "peer failures", "agrees"]

CONTROLLER_COLUMNS = ["controller", "samples", "median [us]", "p99 [us]", "max [us]", "mean [us]",
                      "PIQP own median [us]", "overhead median [us]", "PIQP dense, no guard [us]",
                      "PIQP sparse [us]", "OSQP [us]", "cvxpy [us]", "ours/PIQP dense no guard",
                      "ours/PIQP sparse", "ours/OSQP", "ours/cvxpy",
                      "paper avg [us]", "closed loop x real time"]


def peer_agreement_rows(doc: dict) -> list[list]:
    rows = []
    for name in MPCS:
        r = doc.get("controllers", {}).get(name)
        if r is None:
            continue
        for p, pr in r.get("peers", {}).items():
            rows.append([LABEL[name], p, pr["compared"], f"{pr['max_first_input_diff']:.2e}",
                         f"{pr['tolerance']:g}", pr["disagreements"], pr["peer_worse"],
                         f"{pr['max_cost_gap_rel']:.1e}", pr.get("peer_cheaper_within_gap", 0),
                         pr["peer_better"],
                         ", ".join(f"{k}: {v}" for k, v in pr["failures"].items()) or "none",
                         "yes" if pr["agrees"] else "NO"])
    return rows


# ============================================================================ report section

#: The causes found by profiling when the goals are missed (issue 7: "profile and fix the
#: cause"); shown in the report and the README.
WHERE_THE_TIME_GOES = [
    "MPC2/MPC3: a sample is PIQP's own time plus about 23-38 us of Python around it (33-57 us "
    "before this session's changes), spread over the layers with none dominant. The sample's QP "
    "data come from one compiled kernel (`mpc._sample_qp`); the guard checks them in one compiled "
    "call (`GuardedQP.solve_stacked`) and checks the answer's sizes inside the compiled "
    "certificate; the first input is scaled and clipped in one kernel, and the plan is formed "
    "only when a fallback needs it. What remains are about 15 calls across the Python/C++ "
    "boundary (PIQP's update and solve, the result vectors copied out, its info, four numba "
    "kernels) and the objects a sample returns (answer, info, Command), 0.3-2 us each. The peer "
    "'PIQP dense, no guard' (same solver, settings and update protocol, no checks, theta in "
    "hand) is the floor of any PIQP controller driven from Python: it spends 10-14 us beyond "
    "PIQP's own time, and on MPC3 takes 37-54 us in all. The 40 us median would leave the whole "
    "guarded step (observation to theta, data checks, certificate, fallback bookkeeping, Command) "
    "0-3 us beyond that floor, and the 25 % overhead goal (about 7 us on MPC3) is below the "
    "floor's own overhead: both need the guarded step compiled around PIQP's C++ API.",
    "MPC2/MPC3: PIQP runs without its Ruiz preconditioner (`mpc.MPC23_SOLVER`): on these "
    "already-scaled QPs (Hessian condition 24) the 10 default passes cost iterations (7 -> 4 "
    "for MPC3, 7 -> 5 for MPC2 on the paper scenario) at the same accuracy. An iteration "
    "limit is retried once with PIQP's defaults (counted).",
    "MPC1: PIQP's own time dominates: 78 variables and 90 state rows, 17-25 interior-point "
    "iterations at the tolerances its Hessian condition (5.3e9) needs (eps 1e-10/1e-12, "
    "`mpc.MPC1_SOLVER`), about 70 us each, plus a fresh setup per sample (history-free "
    "answers, `mpc.MPC1_SETUP_EACH_SAMPLE`). Measured alternatives: the uncondensed (sparse) "
    "form with states scaled by their ranges solves in 21 iterations, 630 us median with "
    "PIQP's sparse LDL^T and 1,140 us with its multistage KKT solver (unscaled states: "
    "iteration limit on 21 % and 99.5 % of the QPs); neither approaches 250 us, and the dense "
    "condensed form is kept.",
    "Closed loop: the plant is fast alone (the plant row), but `simulate` advances it one 0.5 ms "
    "step at a time from Python with per-step records, and the inner PI loop runs in Python at "
    "1 kHz. Compiled command vetting and rate checks, strided reference windows and a linear law "
    "lambdified once per parameter set (the sympy work used to be rebuilt per run) raised the "
    "linear controller's closed loop from about 19x to over 40x real time.",
    "OSQP (warm-started, polished) is faster than our guarded PIQP step on MPC2/MPC3 but does not "
    "converge on MPC1 (iteration limit or inaccurate on about 40 % of the QPs, first inputs off by "
    "up to ~1.2, always at a higher cost than ours).",
]

#: In-report sample counts per controller: (full report, quick report).
INREPORT_SAMPLES = {"mpc1": (V18_MIN_SAMPLES, 200), "mpc2": (V18_MIN_SAMPLES, 1_000),
                    "mpc3": (V18_MIN_SAMPLES, 1_000), "linear": (V18_MIN_SAMPLES, 1_000)}
#: In-report peer calls per MPC (full report; the quick report measures no peers).
INREPORT_PEER_SAMPLES = {"mpc1": 40, "mpc2": 150, "mpc3": 150}


def inreport_benchmark(ctx) -> dict[str, Any]:
    """The short in-report measurement on the report's closed-loop runs (cached in ctx)."""
    from hpea_analysis.report.runs import closed_loop_runs, report_scenario
    from hpea_analysis.sim.scenarios import as_reference

    def compute():
        runs = closed_loop_runs(ctx)
        source = report_scenario(ctx)
        ref = as_reference(source, ctx.params.dt_plant)
        doc: dict[str, Any] = {"schema": 1, "params_hash": params_hash(ctx.params),
                               "scenario": ref.source, "controllers": {}, "machine": machine_info(),
                               "gc_paused_in_timed_loops": True}
        for name in CONTROLLERS:
            if name not in runs:
                continue
            result = runs[name]
            ctrl = make_bench_controller(name, ctx.params)
            samples = samples_from_run(result, ref, ctrl.horizon)
            n = INREPORT_SAMPLES[name][1 if ctx.quick else 0]
            tr = time_controller(ctrl, samples, n, progress=ctx.progress,
                                 warmup_controller=make_bench_controller(name, ctx.params))
            rec = _controller_record(tr, ctrl.Ts)
            rec["peers"] = {}
            if name in MPCS and not ctx.quick:
                k = INREPORT_PEER_SAMPLES[name]
                idx = np.linspace(0, len(samples) - 1, min(k, len(samples))).round().astype(int)
                thetas = qp_thetas(ctrl, samples)[idx]
                ours = our_answers(make_bench_controller(name, ctx.params), thetas)
                built = build_peers(ctrl)
                if "_missing" in built:
                    rec["peers_missing"] = built.pop("_missing")
                for pname, peer in built.items():
                    pr = run_peer(peer, name, thetas, ours, len(idx))
                    rec["peers"][pname] = _peer_record(pr, rec["median_us"])
                for pname, pr in rec["peers"].items():
                    rec[f"speedup_vs_{pname}"] = pr["speedup"]
            doc["controllers"][name] = rec
        doc["goals"] = evaluate_goals(doc, "not measured in-report (bench run only)")
        return doc

    return ctx.get("performance_inreport", compute)


def performance_section(ctx):
    """The report's performance section: per-sample controller times (the bench run's and a
    short in-report measurement), peers, closed-loop throughput, the goals, and V18."""
    from hpea_analysis.report.render import Bullets, Code, Figure, Section, Table, Text

    bench, note = load_bench(default_bench_path(ctx.previous_dir), ctx.params)
    own = inreport_benchmark(ctx)
    sec = Section("performance", "Performance: controller speed and closed-loop throughput")
    sec.blocks.append(Text(
        "Per-sample controller time is the wall time of one `step(observation)` call, measurement "
        "to command, over the recorded closed-loop samples of the scenario replayed in order (the "
        "replay reproduces the closed loop's commands: see the results). PIQP's own time "
        "(`compute_timings`, update + solve) is shown beside it; the rest is Python overhead. Peers "
        "solve the same QPs (PIQP dense with our settings but without our guard, the floor of any "
        "PIQP controller driven from Python; PIQP sparse; OSQP) or the same problem written once in "
        "cvxpy with a Parameter (PIQP dense behind it: the modelling-layer path the paper's YALMIP "
        "stands for). Peer times run from the QP's parameter vector to the first input. "
        "The paper's Table 2 times are MATLAB + YALMIP on an Intel Core i5 PC; ours are this "
        "machine's."))
    sec.blocks.append(Text(f"Benchmark run (`make bench`, `reports/bench.json`): {note}."))
    src_doc = bench if bench is not None else own
    src_name = "bench run" if bench is not None else "in-report measurement"
    if bench is not None:
        m = bench.get("machine", {})
        sec.blocks.append(Bullets([
            f"machine: {m.get('cpu')}, {m.get('cores')} cores, scheduling {m.get('sched_policy')}, "
            f"load average before {m.get('loadavg_before')}, after {m.get('loadavg_after')}",
            f"PIQP module {m.get('piqp_module')}, versions {m.get('versions')}, "
            f"OPENBLAS_CORETYPE={m.get('OPENBLAS_CORETYPE')}",
            f"garbage collector paused in the timed loops: {bench.get('gc_paused_in_timed_loops')}",
        ]))
        sec.blocks.append(Table(["goal", "limit", "measured", "verdict"], goals_table_rows(bench),
                                caption="Goals of issue 7, bench run (medians unless stated)"))
        sec.blocks.append(Table(CONTROLLER_COLUMNS, controller_table_rows(bench),
                                caption="Bench run: per-sample times, PIQP's own time, peers and ratios "
                                        "(ours/peer < 1: ours faster), closed-loop real-time factor"))
        sec.blocks.append(Table(AGREEMENT_COLUMNS,
                                peer_agreement_rows(bench),
                                caption="Bench run: each peer's first input against ours"))
        if "plant" in bench:
            pl = bench["plant"]
            sec.blocks.append(Text(
                f"Bench run, plant alone: {pl['steps_per_s']:,.0f} steps/s (median of {pl['repeats']} "
                f"runs of {pl['steps']:,} steps), {pl['realtime_factor']:,.0f}x faster than real time; "
                "in closed loop (columns above) the per-step Python loop of `simulate` sets the pace."))
        sec.blocks.append(Figure("performance_distributions",
                                 distribution_figure(bench, "Per-sample controller time, bench run, "
                                                            "against the sample period"),
                                 "Distributions of the per-sample controller time (bench run) against "
                                 "T_s, the V18 limits, the goals and the paper's Table 2 figures."))
    sec.blocks.append(Table(["goal", "limit", "measured", "verdict"], goals_table_rows(own),
                            caption="Goals, in-report measurement (normal scheduling, shorter)"))
    sec.blocks.append(Table(CONTROLLER_COLUMNS[:8] + CONTROLLER_COLUMNS[8:14] + ["paper avg [us]"],
                            [r[:15] for r in controller_table_rows(own)],
                            caption="In-report measurement: per-sample times, PIQP, peers on a subset "
                                    "of the samples" + (" (none in a quick report)" if ctx.quick else "")))
    if any(own["controllers"][n].get("peers") for n in own["controllers"]):
        sec.blocks.append(Table(AGREEMENT_COLUMNS,
                                peer_agreement_rows(own),
                                caption="In-report: each peer's first input against ours"))
    sec.blocks.append(Code(ascii_chart(own)))
    sec.blocks.append(Text("**Where the time goes** (profiles of the replay with cProfile and "
                           "line_profiler, and of the closed loop; the figures are the tables' columns):"))
    sec.blocks.append(Bullets(WHERE_THE_TIME_GOES))
    sec.blocks.append(Bullets([
        "Timing conditions: garbage collector paused in the timed loops; untimed warm-up pass; "
        "the controller reset before each pass of the recorded samples (outside the timed region).",
        "Peer first inputs are compared in the QP's scaled units (valves as they are, forces as "
        "fractions of their scale); tolerances and reasons: `performance.PEER_TOLERANCES`.",
        "Goal verdicts and every wall-clock figure are timing fields (V24): they live in "
        "timings.json; results.json holds only the deterministic figures (sample counts, replay "
        "check, peer agreement).",
    ]))
    # deterministic results only
    res: dict[str, Any] = {"bench_used": bench is not None, "v18_source": src_name, "controllers": {}}
    for name, r in own["controllers"].items():
        res["controllers"][name] = {
            "n_samples_inreport": r["n_samples"], "samples_per_pass": r["samples_per_pass"],
            "replay_max_abs_diff": r["replay_max_abs_diff"], "statuses": r["statuses"],
            "fallbacks": r["fallbacks"],
            "peers": {p: {"compared": pr["compared"], "max_first_input_diff": pr["max_first_input_diff"],
                          "tolerance": pr["tolerance"], "disagreements": pr["disagreements"],
                          "peer_worse": pr["peer_worse"], "peer_better": pr["peer_better"],
                          "peer_cheaper_within_gap": pr.get("peer_cheaper_within_gap", 0),
                          "failures": pr["failures"], "agrees": pr["agrees"]}
                      for p, pr in r.get("peers", {}).items()}}
    sec.results = res
    tim: dict[str, Any] = {"inreport": _timing_view(own)}
    if bench is not None:
        tim["bench"] = _timing_view(bench)
    sec.timings = tim
    sec.checks = v18_checks(src_doc, src_name)
    return sec


def _timing_view(doc: dict) -> dict[str, Any]:
    """Wall-clock figures of a bench document (for timings.json)."""
    out: dict[str, Any] = {"goals": {g["key"]: {"measured": g["measured"], "met": g["met"],
                                                "verdict": g["verdict"]}
                                     for g in doc.get("goals", [])}}
    keys = ("median_us", "p99_us", "max_us", "mean_us", "piqp_median_us", "piqp_solve_median_us",
            "overhead_median_us", "overhead_ratio", "speedup_vs_paper_avg", "realtime_factor")
    for name, r in doc.get("controllers", {}).items():
        d = {k: r.get(k) for k in keys if k in r}
        d["peers"] = {p: {"median_us": pr["median_us"], "ratio_ours_over_peer": pr["ratio_ours_over_peer"]}
                      for p, pr in r.get("peers", {}).items()}
        if "closed_loop" in r:
            d["closed_loop"] = r["closed_loop"]
        out[name] = d
    if "plant" in doc:
        out["plant"] = doc["plant"]
    return out
