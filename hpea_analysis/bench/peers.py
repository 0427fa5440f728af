"""Peer solvers on the same QPs as our MPCs, their timing and their agreement with our answers.

PIQP's sparse interface and OSQP solve the identical condensed QP (same ``H``, ``G``, bounds;
vectors from the same ``theta``); PIQP dense without our guard is the floor of any PIQP
controller driven from Python; a cvxpy problem built once with a ``Parameter`` for ``theta`` is
the modelling-layer path that the paper's YALMIP stands for. Each peer's first input is compared
with ours (:data:`PEER_TOLERANCES`); every disagreement and every peer failure is counted.
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from hpea_analysis.bench.samples import SampleSet
from hpea_analysis.bench.timing import Rest, timing_stats

__all__ = ["replayed_thetas", "PEER_NAMES", "PEER_TOLERANCES", "OSQP_SETTINGS", "PEER_BUDGET_S", "PEER_FEAS_TOL",
           "PEER_COST_TOL", "qp_thetas", "scaled_first_inputs", "OurAnswers", "our_answers",
           "qp_cost_and_violation", "PeerAnswer", "PIQPSparsePeer", "PIQPDensePeer", "DAQPPeer", "OSQPPeer",
           "CvxpyPeer", "build_peers", "PeerRun", "run_peer", "peer_record"]

PEER_NAMES = ("piqp_dense", "piqp_sparse", "daqp", "osqp", "cvxpy")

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
#: * DAQP (dual active set, exact on its final working set) without our guard, with the
#:   settings our DAQP backend uses (``DAQPSettings``): on MPC2/MPC3 it returns the optimum to
#:   round-off (measured 1e-8 against our PIQP answers on envelope samples, V25), 1e-6 is the
#:   V2/V6 accuracy of our PIQP answer it is compared with; on MPC1 our PIQP answer is itself
#:   resolved only to ~1e-5..1e-3 along its weak directions, hence 1e-2 as for PIQP sparse.
#: * OSQP is first-order (ADMM) with solution polishing; a polished answer is exact on its
#:   active set (~1e-9), an unpolished one only to ``eps`` scaled by the problem: 1e-4 on
#:   MPC2/MPC3; on MPC1 ADMM does not reach the interior-point accuracy at all in a
#:   comparable budget, hence 5e-2 (its disagreements are counted, not hidden).
PEER_TOLERANCES = {
    "piqp_dense": {"mpc1": 1e-6, "mpc2": 1e-9, "mpc3": 1e-9},
    "piqp_sparse": {"mpc1": 1e-2, "mpc2": 1e-6, "mpc3": 1e-6},
    "daqp": {"mpc1": 1e-2, "mpc2": 1e-6, "mpc3": 1e-6},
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


def replayed_thetas(name: str, params=None, duration: float | None = None, scenario=None) -> np.ndarray:
    """The QP data ``theta`` of every sample of MPC ``name``'s closed loop on ``scenario`` (the
    paper scenario by default; its first ``duration`` seconds), replayed as the bench controller
    forms them (:func:`qp_thetas`): the project's own QPs, for agreement checks and timings."""
    from hpea_analysis.bench.samples import samples_from_run
    from hpea_analysis.bench.timing import make_bench_controller
    from hpea_analysis.params import TABLE1
    from hpea_analysis.sim.loop import SimOptions, run
    from hpea_analysis.sim.scenarios import as_reference, paper_scenario

    p = TABLE1 if params is None else params
    src = paper_scenario() if scenario is None else scenario
    result = run(name, src, p, SimOptions(duration=duration))
    ctrl = make_bench_controller(name, p)
    return qp_thetas(ctrl, samples_from_run(result, as_reference(src, p.dt_plant), ctrl.horizon))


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


class DAQPPeer(_CondensedPeer):
    """DAQP (``daqp.solve``) on the same condensed QP without our guard: DAQP's
    ``blower <= [I; G] z <= bupper`` built once, the bound vectors refilled per sample (DAQP
    re-reads a long vector and drops a NaN silently: sizes and NaN are checked first), the
    settings of our DAQP backend (:class:`~hpea_analysis.control.qp.DAQPSettings`), only the
    exit flag checked (1: optimal). Cold: DAQP keeps no state between calls from Python."""

    name = "daqp"

    def __init__(self, mpc):
        import daqp

        from hpea_analysis.control.qp import DAQPSettings

        super().__init__(mpc)
        q = self.q
        self._solve = daqp.solve
        self._kw = dict(DAQPSettings().items())
        self._H = np.ascontiguousarray(q.H, dtype=np.float64)
        self._A = np.ascontiguousarray(q.G if q.m else np.zeros((0, self.n)), dtype=np.float64)
        self._bu = np.concatenate([q.x_u, np.zeros(self.m)])
        self._bl = np.concatenate([q.x_l, np.zeros(self.m)])
        self._sense = np.zeros(self.n + self.m, dtype=np.intc)

    def solve(self, theta) -> PeerAnswer:
        c, hl, hu = self._vectors(theta)
        if not (c.shape == (self.n,) and np.isfinite(c).all()):
            return PeerAnswer(None, "rejected_data", False)
        if self.m:
            if not (hl.shape == (self.m,) and hu.shape == (self.m,)) or np.isnan(hl).any() \
                    or np.isnan(hu).any():
                return PeerAnswer(None, "rejected_data", False)
            self._bl[self.n:] = hl
            self._bu[self.n:] = hu
        x, _f, flag, info = self._solve(self._H, c, self._A, self._bu, self._bl, self._sense,
                                        **self._kw)
        ok = int(flag) == 1 and np.isfinite(x).all()
        return PeerAnswer(np.array(x[:self.nu]) if ok else None, f"DAQP_EXITFLAG_{int(flag)}", bool(ok),
                          1e6 * (float(info["setup_time"]) + float(info["solve_time"])),
                          np.array(x) if ok else None)


_PEER_CLASSES = {"piqp_dense": PIQPDensePeer, "piqp_sparse": PIQPSparsePeer, "daqp": DAQPPeer,
                 "osqp": OSQPPeer, "cvxpy": CvxpyPeer}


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
    rest = Rest()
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


def peer_record(pr: PeerRun, ours_median_us: float) -> dict[str, Any]:
    """A :class:`PeerRun` as a bench-document record: timing statistics [us], the agreement
    counts, and the ratio of our median to the peer's (``ratio_ours_over_peer``)."""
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
