"""Test doubles (a public testing module): solver sessions that record or inject faults,
and a controller wrapper that keeps every command.

* :class:`SpySession` records every call to a real PIQP session and whether it carried
  non-finite data (V20); :func:`spy_factory` makes them for ``build_mpc(session_factory=...)``.
* :class:`FaultSession` injects the faults of :data:`FAULT_KINDS` below the guarded QP (V19);
  :func:`fault_factory` makes them.
* :class:`Recorder` wraps a controller for the closed loop and logs each command's status,
  fallback and info.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

__all__ = ["SpySession", "FaultSession", "FAULT_KINDS", "spy_factory", "fault_factory", "Recorder"]


class SpySession:
    """A :class:`~hpea_analysis.control.qp.SolverSession` that forwards to a real one and
    records every call, and whether any vector it received held a NaN (or a non-finite ``c``
    or ``b``): the V20 witness that non-finite data never reaches the solver.

    ``calls`` counts ``setup``/``update``/``solve``; ``nonfinite_calls`` lists the calls that
    carried non-finite data.
    """

    def __init__(self, inner):
        self.inner = inner
        self.calls = {"setup": 0, "update": 0, "solve": 0}
        self.nonfinite_calls: list[str] = []

    @staticmethod
    def _bad(name, v) -> bool:
        a = np.asarray(v, dtype=float)
        if name in ("c", "b", "P", "A", "G"):
            return not bool(np.all(np.isfinite(a)))
        return bool(np.isnan(a).any())

    def setup(self, problem) -> None:
        self.calls["setup"] += 1
        for name in ("P", "c", "A", "b", "G", "h_l", "h_u", "x_l", "x_u"):
            if self._bad(name, getattr(problem, name)):
                self.nonfinite_calls.append(f"setup:{name}")
        self.inner.setup(problem)

    def update(self, **vectors) -> None:
        self.calls["update"] += 1
        for name, v in vectors.items():
            if v is not None and self._bad(name, v):
                self.nonfinite_calls.append(f"update:{name}")
        self.inner.update(**vectors)

    def solve(self):
        self.calls["solve"] += 1
        return self.inner.solve()


#: Injected faults: kind -> the status the guarded QP must report.
FAULT_KINDS = {
    "max_iter": "max_iter_reached",      # PIQP's answer relabelled PIQP_MAX_ITER_REACHED
    "infeasible": "primal_infeasible",   # data made infeasible below the guard (real PIQP)
    "numerics": "numerics",              # PIQP_NUMERICS
    "nan_result": "nonfinite_result",    # "solved" with a NaN in the answer
    "exception": "solver_exception",     # the session raises
    "bad_shape": "bad_result_shape",     # "solved" with a truncated answer
    "wrong_answer": "bound_violation",   # "solved" with an answer beyond a bound
}


class FaultSession:
    """A solver session that forwards to a real PIQP session and injects ``faults``.

    ``faults`` maps the 0-based index of a ``solve()`` call to a kind of :data:`FAULT_KINDS`,
    or ``"slow"`` (sleep ``delay_s`` before solving, for the time-budget check). The infeasible
    fault changes the data *below* the guard (a variable's lower bound above its upper bound)
    and lets the real PIQP find it primal infeasible; the guard then re-runs ``setup()`` with
    clean data on the next sample.
    """

    def __init__(self, inner, faults: dict[int, str], delay_s: float = 0.0):
        unknown = set(faults.values()) - set(FAULT_KINDS) - {"slow"}
        if unknown:
            raise ValueError(f"unknown fault kinds {sorted(unknown)}")
        self.inner = inner
        self.faults = dict(faults)
        self.delay_s = float(delay_s)
        self.n_solve = 0
        self.injected: list[tuple[int, str]] = []
        self._x_l = self._x_u = None

    def setup(self, problem) -> None:
        self._x_l = np.array(problem.x_l, dtype=float)
        self._x_u = np.array(problem.x_u, dtype=float)
        self.inner.setup(problem)

    def update(self, **vectors) -> None:
        for k in ("x_l", "x_u"):
            if vectors.get(k) is not None:
                setattr(self, "_" + k, np.array(vectors[k], dtype=float))
        self.inner.update(**vectors)

    def solve(self):
        from hpea_analysis.control.qp import RawResult

        k = self.n_solve
        self.n_solve += 1
        kind = self.faults.get(k)
        if kind is None:
            return self.inner.solve()
        self.injected.append((k, kind))
        if kind == "slow":
            time.sleep(self.delay_s)
            return self.inner.solve()
        if kind == "exception":
            raise RuntimeError("injected solver crash")
        if kind == "infeasible":
            i = int(np.flatnonzero(np.isfinite(self._x_u))[0])
            xl = self._x_l.copy()
            xl[i] = self._x_u[i] + 1.0  # lower bound above the upper bound
            self.inner.update(x_l=xl)
            return self.inner.solve()
        raw = self.inner.solve()
        if kind == "max_iter":
            return dataclasses.replace(raw, status="PIQP_MAX_ITER_REACHED")
        if kind == "numerics":
            return dataclasses.replace(raw, status="PIQP_NUMERICS")
        x = np.array(raw.x, dtype=float)
        if kind == "nan_result":
            x[0] = np.nan
            return dataclasses.replace(raw, status="PIQP_SOLVED", x=x)
        if kind == "bad_shape":
            return dataclasses.replace(raw, status="PIQP_SOLVED", x=x[:-1])
        if kind == "wrong_answer":
            fin = np.isfinite(self._x_u)
            x[fin] = self._x_u[fin] + 0.5
            return dataclasses.replace(raw, status="PIQP_SOLVED", x=x)
        raise AssertionError(kind)  # pragma: no cover


def spy_factory(store: list):
    """A session factory for ``build_mpc(session_factory=...)`` that wraps PIQP in a
    :class:`SpySession` and appends every session it makes to ``store``."""
    from hpea_analysis.control.qp import PIQPSession

    def make(settings):
        s = SpySession(PIQPSession(settings))
        store.append(s)
        return s
    return make


def fault_factory(faults: dict[int, str], store: list, delay_s: float = 0.0):
    """A session factory injecting ``faults`` (see :class:`FaultSession`)."""
    from hpea_analysis.control.qp import PIQPSession

    def make(settings):
        s = FaultSession(PIQPSession(settings), faults, delay_s)
        store.append(s)
        return s
    return make


class Recorder:
    """Wraps a controller for :func:`~hpea_analysis.sim.loop.simulate` and keeps every
    command's status and info (the closed loop keeps only some of them)."""

    def __init__(self, ctrl, u_prev=None):
        self.ctrl = ctrl
        self.u_prev = None if u_prev is None else np.asarray(u_prev, float)
        self.name, self.Ts, self.kind, self.horizon = ctrl.name, ctrl.Ts, ctrl.kind, ctrl.horizon
        from hpea_analysis.control.base import ControllerStats  # no retries counted, as before
        self.command_space, self.stats = ctrl.command_space, ControllerStats
        self.previous_input = np.zeros(ctrl.command_space.size)  # rates measured from zero, as before
        self.log: list[tuple[str, str, dict]] = []

    def reset(self):
        if self.u_prev is None:
            self.ctrl.reset()
        else:
            self.ctrl.reset(u_prev=self.u_prev)
        self.log = []

    def step(self, obs):
        cmd = self.ctrl.step(obs)
        self.log.append((cmd.status, cmd.fallback, cmd.info.to_dict()))
        return cmd

