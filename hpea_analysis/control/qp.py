"""A guarded QP session (PIQP or DAQP) for the MPC quadratic programs, and our own KKT
certificate.

The QP solved every controller sample is

.. math::

    \\min_z \\tfrac12 z^T P z + c^T z \\quad \\text{s.t.}\\quad A z = b,\\;
    h_l \\le G z \\le h_u,\\; x_l \\le z \\le x_u .

Layers (STYLE.md habit 10, "solver discipline"):

* :class:`QPProblem` -- the data; validated once (shapes, symmetry, finiteness, no NaN bounds,
  ``lower <= upper``). ``P``, ``A`` and ``G`` are fixed for the life of a session; only the
  vectors change per sample.
* :class:`SolverSession` -- the raw solver protocol (``setup``, ``update``, ``solve``).
  :class:`PIQPSession` implements it with ``piqp.DenseSolver``; tests substitute doubles
  through the ``session_factory`` argument (fault injection, V19). :class:`DAQPSession`
  implements it with DAQP's C ``daqp_quadprog`` (a dual active-set solver, called through
  :mod:`hpea_analysis.control.daqp_c`); ``GuardedQP(...,
  backend="daqp")`` or ``session_factory_for("daqp")`` selects it (:data:`BACKENDS`).
* :class:`GuardedQP` -- the only object that talks to a session. Every vector is checked for
  shape, dtype and finiteness *before* the session sees it (a wrongly sized ``update()``
  silently corrupts a PIQP 0.7 solver; a NaN bound is silently dropped); ``update()`` is never
  called before a successful ``setup()`` (PIQP crashes); after every ``solve()`` the status is
  checked, the answer is checked against every bound, and the KKT residuals are computed by
  :func:`kkt_residuals` (V6). A failed solve makes the next solve start from a fresh
  ``setup()`` (``resetup_after_failure``), so no solver state survives a failure.

Statuses (``QPSolution.status``): ``"solved"`` (PIQP solved *and* every check passed), the
PIQP failures ``"max_iter_reached"``, ``"primal_infeasible"``, ``"dual_infeasible"``,
``"numerics"``, ``"unsolved"``, ``"invalid_settings"``, and the guard's own
``"nonfinite_result"``, ``"bad_result_shape"``, ``"bound_violation"``, ``"kkt_residual"``,
``"rejected_data"`` (the data failed validation; the session was not called) and
``"solver_exception"`` (the session raised). DAQP's failures map to ``"primal_infeasible"``,
``"dual_infeasible"``, ``"max_iter_reached"`` and its own ``"cycling"``, ``"nonconvex"``,
``"soft_optimal"``, ``"inexact"``, ``"overdetermined_initial"``, ``"time_limit"``,
``"unsupported"`` (:data:`DAQP_STATUS_TEXT`); only DAQP's exit flag 1 can become ``"solved"``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Callable, Protocol

import numba
import numpy as np

from hpea_analysis.constants import BACKENDS
from hpea_analysis.control.daqp_c import quadprog
from hpea_analysis.tolerances import BOUND_TOL, KKT_TOL

__all__ = [
    "QPDataError", "QPProblem", "SolverSettings", "VerifyTolerances", "RawResult",
    "SolverSession", "PIQPSession", "KKTResiduals", "kkt_residuals", "QPSolution", "GuardedQP",
    "STATUS_SOLVED", "PIQP_STATUS_TEXT", "FAILURE_STATUSES",
    "DAQPSettings", "DAQPSession", "DAQP_STATUS_TEXT", "BACKENDS", "session_factory_for",
]

STATUS_SOLVED = "solved"

#: PIQP 0.7 ``Status`` member name -> our status text.
PIQP_STATUS_TEXT = {
    "PIQP_SOLVED": STATUS_SOLVED,
    "PIQP_MAX_ITER_REACHED": "max_iter_reached",
    "PIQP_PRIMAL_INFEASIBLE": "primal_infeasible",
    "PIQP_DUAL_INFEASIBLE": "dual_infeasible",
    "PIQP_NUMERICS": "numerics",
    "PIQP_UNSOLVED": "unsolved",
    "PIQP_INVALID_SETTINGS": "invalid_settings",
}
_MAX_ITER_RAW = "PIQP_MAX_ITER_REACHED"

#: DAQP exit flag -> raw status name (DAQP's ``DAQP_EXIT_*`` constants, daqp >= 0.6; 4
#: "optimal, inexact" from daqp 0.9 on). Only flag 1 is an optimum we accept: 2 (optimal with
#: a soft slack) cannot occur without soft rows (sense 8, never sent) and is refused if it does;
#: 4 says a hard row is violated by more than DAQP's ``primal_tol``.
DAQP_EXITFLAG_NAME = {
    1: "DAQP_OPTIMAL", 2: "DAQP_SOFT_OPTIMAL", 4: "DAQP_OPTIMAL_INEXACT",
    -1: "DAQP_INFEASIBLE", -2: "DAQP_CYCLE", -3: "DAQP_UNBOUNDED", -4: "DAQP_ITERLIMIT",
    -5: "DAQP_NONCONVEX", -6: "DAQP_OVERDETERMINED_INITIAL", -7: "DAQP_TIMELIMIT",
    -8: "DAQP_UNSUPPORTED",
}
#: DAQP raw status name -> our status text (the PIQP names where the meaning is the same).
DAQP_STATUS_TEXT = {
    "DAQP_OPTIMAL": STATUS_SOLVED,
    "DAQP_SOFT_OPTIMAL": "soft_optimal",
    "DAQP_OPTIMAL_INEXACT": "inexact",
    "DAQP_INFEASIBLE": "primal_infeasible",
    "DAQP_CYCLE": "cycling",
    "DAQP_UNBOUNDED": "dual_infeasible",
    "DAQP_ITERLIMIT": "max_iter_reached",
    "DAQP_NONCONVEX": "nonconvex",
    "DAQP_OVERDETERMINED_INITIAL": "overdetermined_initial",
    "DAQP_TIMELIMIT": "time_limit",
    "DAQP_UNSUPPORTED": "unsupported",
}
#: DAQP outcomes where PIQP would get its retry (``SolverSettings.retry``). DAQP gets none: a
#: dual active-set method ends at the exact optimum of its final working set or not at all, so
#: looser tolerances do not rescue a cycle or an iteration limit (the iteration limit, 10,000
#: by default, is far above the ~N_p * nu changes of working set an MPC QP needs). Counted
#: (``GuardedQP.counts["retries_not_applicable"]``) and refused like any failure.
_DAQP_NO_RETRY = frozenset({"DAQP_ITERLIMIT", "DAQP_CYCLE"})
#: Raw status name of either backend -> our status text.
_STATUS_TEXT = {**PIQP_STATUS_TEXT, **DAQP_STATUS_TEXT}
#: Every status other than "solved" that a :class:`QPSolution` can carry.
FAILURE_STATUSES = tuple(s for s in PIQP_STATUS_TEXT.values() if s != STATUS_SOLVED) + (
    "unknown_status", "nonfinite_result", "bad_result_shape", "bound_violation", "kkt_residual",
    "rejected_data", "solver_exception") + tuple(
    s for s in DAQP_STATUS_TEXT.values() if s not in PIQP_STATUS_TEXT.values())


#: PIQP treats bounds of magnitude >= 1e30 as absent; we require finite bounds below this.
PIQP_INF = 1e30

_VECTORS = ("c", "b", "h_l", "h_u", "x_l", "x_u")


class QPDataError(ValueError):
    """QP data failed validation (shape, dtype, finiteness, bound order); nothing was sent."""


# ---------------------------------------------------------------------------- problem data

def _vec(name: str, v, size: int) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.ndim != 1 or a.shape[0] != size:
        raise QPDataError(f"{name}: expected shape ({size},), got {a.shape}")
    return np.ascontiguousarray(a)


def _mat(name: str, M, rows: int | None, cols: int) -> np.ndarray:
    a = np.asarray(M, dtype=float)
    if a.ndim != 2 or a.shape[1] != cols or (rows is not None and a.shape[0] != rows):
        want = f"({rows if rows is not None else 'm'}, {cols})"
        raise QPDataError(f"{name}: expected shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise QPDataError(f"{name}: non-finite entry")
    return np.asfortranarray(a)


def _check_bounds(lo_name, lo, hi_name, hi):
    for name, a in ((lo_name, lo), (hi_name, hi)):
        if np.isnan(a).any():
            raise QPDataError(f"{name}: NaN entry at index {int(np.flatnonzero(np.isnan(a))[0])}")
        fin = np.isfinite(a)
        if np.any(np.abs(a[fin]) >= PIQP_INF):
            raise QPDataError(f"{name}: finite entry of magnitude >= {PIQP_INF:g} (PIQP would drop it)")
    if np.isposinf(lo).any():
        raise QPDataError(f"{lo_name}: +inf lower bound")
    if np.isneginf(hi).any():
        raise QPDataError(f"{hi_name}: -inf upper bound")
    bad = lo > hi
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise QPDataError(f"{lo_name}[{i}] = {lo[i]!r} exceeds {hi_name}[{i}] = {hi[i]!r}")


@dataclass(frozen=True, eq=False)
class QPProblem:
    """Data of one convex QP (see module docstring), validated on construction.

    Parameters
    ----------
    P : (n, n) ndarray
        Symmetric positive semidefinite Hessian.
    c : (n,) ndarray
        Linear term.
    A, b : (p, n), (p,) ndarray, optional
        Equality constraints (empty by default; the MPC QPs are condensed).
    G, h_l, h_u : (m, n), (m,), (m,) ndarray, optional
        Two-sided inequality rows; ``-inf``/``+inf`` mark a missing side.
    x_l, x_u : (n,) ndarray, optional
        Variable bounds; default ``-inf``/``+inf``.
    """

    P: np.ndarray
    c: np.ndarray
    A: np.ndarray | None = None
    b: np.ndarray | None = None
    G: np.ndarray | None = None
    h_l: np.ndarray | None = None
    h_u: np.ndarray | None = None
    x_l: np.ndarray | None = None
    x_u: np.ndarray | None = None

    def __post_init__(self):
        P = np.asarray(self.P, dtype=float)
        if P.ndim != 2 or P.shape[0] != P.shape[1] or P.shape[0] < 1:
            raise QPDataError(f"P: expected a square (n, n) matrix, got {P.shape}")
        n = P.shape[0]
        P = _mat("P", P, n, n)
        if not np.allclose(P, P.T, rtol=1e-12, atol=1e-12 * max(1.0, float(np.abs(P).max()))):
            raise QPDataError("P: not symmetric")
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("P", P)
        set_("c", _vec("c", self.c, n))
        A = np.zeros((0, n)) if self.A is None else self.A
        set_("A", _mat("A", A, None, n))
        p = self.A.shape[0]
        set_("b", _vec("b", np.zeros(0) if self.b is None else self.b, p))
        G = np.zeros((0, n)) if self.G is None else self.G
        set_("G", _mat("G", G, None, n))
        m = self.G.shape[0]
        set_("h_l", _vec("h_l", np.full(m, -np.inf) if self.h_l is None else self.h_l, m))
        set_("h_u", _vec("h_u", np.full(m, np.inf) if self.h_u is None else self.h_u, m))
        set_("x_l", _vec("x_l", np.full(n, -np.inf) if self.x_l is None else self.x_l, n))
        set_("x_u", _vec("x_u", np.full(n, np.inf) if self.x_u is None else self.x_u, n))
        for name in ("c", "b"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise QPDataError(f"{name}: non-finite entry")
        _check_bounds("h_l", self.h_l, "h_u", self.h_u)
        _check_bounds("x_l", self.x_l, "x_u", self.x_u)

    @property
    def n(self) -> int:
        """Number of variables."""
        return self.P.shape[0]

    @property
    def m(self) -> int:
        """Number of inequality rows."""
        return self.G.shape[0]

    @property
    def p(self) -> int:
        """Number of equality rows."""
        return self.A.shape[0]

    def _trusted_copy(self, vectors: dict) -> "QPProblem":
        """A copy with already-validated vectors replaced, skipping re-validation (per sample)."""
        new = object.__new__(QPProblem)
        for f in fields(QPProblem):
            object.__setattr__(new, f.name, vectors.get(f.name, getattr(self, f.name)))
        return new

    def with_vectors(self, **vectors) -> "QPProblem":
        """A copy with some of ``c, b, h_l, h_u, x_l, x_u`` replaced (validated)."""
        unknown = set(vectors) - set(_VECTORS)
        if unknown:
            raise QPDataError(f"only the vectors {_VECTORS} can change, not {sorted(unknown)}")
        return replace(self, **vectors)


# ---------------------------------------------------------------------------- settings

@dataclass(frozen=True)
class SolverSettings:
    """PIQP settings used by :class:`PIQPSession` (names as in ``piqp.Settings``).

    Defaults are PIQP 0.7's own except ``compute_timings`` (on: PIQP's own solve time is
    reported per sample) and ``num_threads`` (1: the controller runs alone on one core;
    measured no faster with more on this 2-core machine). ``extra`` holds further
    ``(name, value)`` pairs for any other ``piqp.Settings`` attribute.
    """

    max_iter: int = 250
    eps_abs: float = 1e-8
    eps_rel: float = 1e-9
    check_duality_gap: bool = True
    compute_timings: bool = True
    num_threads: int = 1
    preconditioner_iter: int = 10
    preconditioner_scale_cost: bool = False
    preconditioner_reuse_on_update: bool = False
    verbose: bool = False
    extra: tuple = ()
    #: Settings of one retry after PIQP's iteration limit, as ``(name, value)`` pairs (e.g.
    #: looser tolerances, or cost scaling); None: no retry. The retried answer passes the same
    #: verification; retries are counted (``GuardedQP.counts["retries"]``).
    retry: tuple | None = None

    def __post_init__(self):
        for name in ("max_iter", "num_threads", "preconditioner_iter"):
            v = getattr(self, name)
            low = 0 if name == "preconditioner_iter" else 1
            if not isinstance(v, int) or isinstance(v, bool) or v < low:
                raise ValueError(f"{name} = {v!r}: must be an integer >= {low}")
        for name in ("eps_abs", "eps_rel"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r}: must be finite and > 0")
        object.__setattr__(self, "extra", tuple((str(k), v) for k, v in dict(self.extra).items()))
        if self.retry is not None:
            try:
                r = tuple((str(k), v) for k, v in dict(self.retry).items())
            except (TypeError, ValueError):
                raise ValueError(f"retry = {self.retry!r}: must be (name, value) pairs") from None
            if not r:
                raise ValueError("retry: give at least one (name, value) pair, or None")
            for k, v in r:  # names are checked against piqp.Settings when a solver is made
                if k in ("eps_abs", "eps_rel") and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                    raise ValueError(f"retry {k} = {v!r}: must be finite and > 0")
            object.__setattr__(self, "retry", r)

    def items(self):
        """All (name, value) pairs to set on ``piqp.Settings``."""
        out = [(f.name, getattr(self, f.name)) for f in fields(self) if f.name not in ("extra", "retry")]
        return out + list(self.extra)


@dataclass(frozen=True)
class VerifyTolerances:
    """Acceptance tolerances of the guard, in the QP's own units.

    ``bound``: largest accepted excess beyond any bound or row bound, absolute (the MPC QPs
    normalize every variable and row by its range, so 1e-6 is 1e-6 of a range; V7).
    ``kkt``: largest accepted scaled KKT residual (primal, dual, gap, dual sign; V6).
    """

    bound: float = BOUND_TOL
    kkt: float = KKT_TOL

    def __post_init__(self):
        for name in ("bound", "kkt"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"tolerance {name} = {v!r}: must be finite and > 0")


# ---------------------------------------------------------------------------- raw session

@dataclass
class RawResult:
    """What a solver session returns: status name, primal/dual vectors, PIQP info figures.

    Times are PIQP's own (``info.update_time``, ``info.solve_time``, ``info.run_time``) in
    seconds; NaN when not reported. ``trusted``: the vectors are 1-D float64 C-contiguous
    arrays owned by this result (:class:`PIQPSession` copies them out of the solver), so the
    guard checks only their sizes; otherwise it first converts them (test doubles may return
    anything).
    """

    status: str
    x: np.ndarray
    y: np.ndarray
    z_l: np.ndarray
    z_u: np.ndarray
    z_bl: np.ndarray
    z_bu: np.ndarray
    iterations: int = 0
    solve_time_s: float = math.nan
    update_time_s: float = math.nan
    run_time_s: float = math.nan
    trusted: bool = False


class SolverSession(Protocol):
    """The raw solver a :class:`GuardedQP` drives. Only the guard calls these methods."""

    def setup(self, problem: QPProblem) -> None:
        """Full setup from validated data."""

    def update(self, **vectors: np.ndarray) -> None:
        """Replace some of ``c, b, h_l, h_u, x_l, x_u`` (validated, same shapes as setup)."""

    def solve(self) -> RawResult:
        """Solve with the current data."""


class PIQPSession:
    """:class:`SolverSession` over ``piqp.DenseSolver`` (PIQP 0.7 Python interface).

    Calls ``setup(P, c, A, b, G, h_l, h_u, x_l, x_u)`` (two-sided rows), ``update(**vectors)``
    and ``solve()``; copies every result vector out of the solver.
    """

    def __init__(self, settings: SolverSettings | None = None):
        import piqp

        self._piqp = piqp
        self.settings = settings or SolverSettings()
        self._solver = None
        self._has_A = self._has_G = False

    def _new_solver(self):
        s = self._piqp.DenseSolver()
        for k, v in self.settings.items():
            if not hasattr(s.settings, k):
                raise ValueError(f"unknown PIQP setting {k!r}")
            setattr(s.settings, k, v)
        return s

    def setup(self, problem: QPProblem) -> None:
        s = self._new_solver()
        self._has_A, self._has_G = problem.p > 0, problem.m > 0
        A = problem.A if self._has_A else None
        b = problem.b if self._has_A else None
        G = problem.G if self._has_G else None
        hl = problem.h_l if self._has_G else None
        hu = problem.h_u if self._has_G else None
        self._solver = None
        s.setup(problem.P, problem.c, A, b, G, hl, hu, problem.x_l, problem.x_u)
        self._solver = s

    def update(self, **vectors: np.ndarray) -> None:
        if self._solver is None:
            raise RuntimeError("PIQPSession.update() before a successful setup()")
        g = vectors.get
        b = g("b") if self._has_A else None
        hl, hu = (g("h_l"), g("h_u")) if self._has_G else (None, None)
        c, xl, xu = g("c"), g("x_l"), g("x_u")
        if c is not None or b is not None or hl is not None or hu is not None \
                or xl is not None or xu is not None:
            # positional, in the order of PIQP 0.7's signature (P, c, A, b, G, h_l, h_u, x_l,
            # x_u): None leaves a part as it is; cheaper than keywords
            self._solver.update(None, c, None, b, None, hl, hu, xl, xu)

    def solve_with_settings(self, problem: QPProblem, overrides) -> RawResult:
        """Solve ``problem`` once on a separate solver with some settings changed
        (``(name, value)`` pairs); this session's own solver is left as it was."""
        tmp = PIQPSession(replace(self.settings, extra=self.settings.extra + tuple(overrides),
                                  retry=None))
        tmp.setup(problem)
        return tmp.solve()

    def solve(self) -> RawResult:
        if self._solver is None:
            raise RuntimeError("PIQPSession.solve() before a successful setup()")
        st = self._solver.solve()
        r = self._solver.result  # vectors are views into the solver: copied out
        info = r.info
        timed = self.settings.compute_timings
        return RawResult(
            status=st.name,
            x=r.x.copy(),
            y=r.y.copy() if self._has_A else _EMPTY,
            z_l=r.z_l.copy() if self._has_G else _EMPTY,
            z_u=r.z_u.copy() if self._has_G else _EMPTY,
            z_bl=r.z_bl.copy(), z_bu=r.z_bu.copy(),
            iterations=info.iter,
            solve_time_s=info.solve_time if timed else math.nan,
            update_time_s=info.update_time if timed else math.nan,
            run_time_s=info.run_time if timed else math.nan,
            trusted=True,
        )


#: The answer's multipliers of absent constraint kinds (zero-size, so nothing to change; left
#: writeable so the compiled certificate sees one array type).
_EMPTY = np.zeros(0)


# ---------------------------------------------------------------------------- DAQP backend

@dataclass(frozen=True)
class DAQPSettings:
    """DAQP settings used by :class:`DAQPSession` (names as in DAQP's ``DAQPSettings``).

    Defaults are DAQP's own except ``primal_tol``: DAQP's 1e-6 equals the guard's bound
    tolerance (``VerifyTolerances.bound``), so an answer at DAQP's own limit would be refused;
    1e-9 leaves the guard three orders of margin (QP units: fractions of a bound range).
    ``extra`` holds further ``(name, value)`` pairs for any other DAQP setting (checked
    against the installed DAQP when a session is made).

    DAQP has no retry (see ``_DAQP_NO_RETRY``); ``retry`` is always None so that the guard
    reads both settings types alike.
    """

    primal_tol: float = 1e-9
    dual_tol: float = 1e-12
    iter_limit: int = 10_000
    extra: tuple = ()
    retry: None = None

    def __post_init__(self):
        if not isinstance(self.iter_limit, int) or isinstance(self.iter_limit, bool) \
                or self.iter_limit < 1:
            raise ValueError(f"iter_limit = {self.iter_limit!r}: must be an integer >= 1")
        for name in ("primal_tol", "dual_tol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r}: must be finite and > 0")
        if self.retry is not None:
            raise ValueError("DAQPSettings.retry: DAQP has no retry (see _DAQP_NO_RETRY)")
        object.__setattr__(self, "extra", tuple((str(k), v) for k, v in dict(self.extra).items()))

    def items(self):
        """All (name, value) pairs written into DAQP's settings (over DAQP's defaults)."""
        return [("primal_tol", self.primal_tol), ("dual_tol", self.dual_tol),
                ("iter_limit", self.iter_limit)] + list(self.extra)


#: DAQP constraint senses (``daqp.solve``'s ``sense``): 0 inequality, 5 equality.
_DAQP_SENSE_INEQ = 0
_DAQP_SENSE_EQ = 5


class DAQPSession:
    """:class:`SolverSession` over DAQP's C ``daqp_quadprog`` (DAQP 0.11's structs,
    :mod:`hpea_analysis.control.daqp_c`; the cold solve ``daqp.solve`` makes, bit for bit).

    The QP is sent as DAQP's ``blower <= [I; A; G] z <= bupper``: the first ``n`` entries of
    the bounds are the variable bounds ``x_l, x_u`` (DAQP's simple bounds), then the ``p``
    equality rows ``A z = b`` (sense 5, both bounds ``b``), then the ``m`` rows
    ``h_l <= G z <= h_u`` (sense 0); infinite entries mark an absent side. Every ``solve()``
    is a cold solve of the stored data, so an answer never depends on what was solved
    before and no solver state survives a failure.

    DAQP's sharp edges, refused here as well as by the guard: a bound vector of the wrong
    length is silently re-read (DAQP takes the surplus entries as simple bounds), and a NaN
    bound is silently dropped (the QP is solved without it). ``update()`` checks the size and
    finiteness of every vector against the setup; ``update()`` or ``solve()`` before a
    successful ``setup()`` raises.

    Multipliers: DAQP's ``lam`` satisfies ``P z + c + [I; A; G]^T lam = 0`` with ``lam > 0`` at
    an active upper bound and ``lam < 0`` at an active lower bound (checked in
    tests/test_backends.py). The certificate's convention (:func:`kkt_residuals`) is
    ``z_u, z_l, z_bu, z_bl >= 0`` with ``G^T (z_u - z_l) + (z_bu - z_bl)``, so
    ``z_u = max(lam, 0)``, ``z_l = max(-lam, 0)`` per row and bound, and ``y = lam`` on the
    equality rows. After a non-optimal exit DAQP leaves ``lam`` unset (uninitialised memory,
    observed with daqp 0.11): the multipliers are then NaN, the primal ``x`` as DAQP gave it.

    Times: DAQP's ``setup_time`` (reported as the update time), ``solve_time`` and their sum
    (run time), in seconds; iterations: DAQP's ``iterations`` (changes of working set).
    """

    def __init__(self, settings: DAQPSettings | None = None):
        from hpea_analysis.control.daqp_c import settings_struct

        self.settings = settings or DAQPSettings()
        self._struct = settings_struct(self.settings.items())  # unknown names: ValueError
        self._ready = False
        self._n = self._p = self._m = 0

    def setup(self, problem: QPProblem) -> None:
        from hpea_analysis.control.daqp_c import CompiledQP

        self._ready = False
        n, p, m = problem.n, problem.p, problem.m
        sense = np.full(n + p + m, _DAQP_SENSE_INEQ, dtype=np.intc)
        sense[n:n + p] = _DAQP_SENSE_EQ
        self._qp = CompiledQP(problem.P, problem.c, np.vstack([problem.A, problem.G]),
                              np.concatenate([problem.x_u, problem.b, problem.h_u]),
                              np.concatenate([problem.x_l, problem.b, problem.h_l]), sense,
                              self._struct)
        self._n, self._p, self._m = n, p, m
        self._slices = {"c": (None, slice(0, n)), "x_l": ("l", slice(0, n)),
                        "x_u": ("u", slice(0, n)), "b": ("lu", slice(n, n + p)),
                        "h_l": ("l", slice(n + p, n + p + m)),
                        "h_u": ("u", slice(n + p, n + p + m))}
        for k, v in (("c", problem.c), ("x_l", problem.x_l), ("x_u", problem.x_u),
                     ("b", problem.b), ("h_l", problem.h_l), ("h_u", problem.h_u)):
            self._check_vector(k, v)
        self._ready = True

    def _check_vector(self, name: str, v) -> np.ndarray:
        if name not in self._slices:
            raise ValueError(f"DAQPSession: {name!r} is not an updatable QP vector {_VECTORS}")
        sl = self._slices[name][1]
        want = sl.stop - sl.start
        a = np.asarray(v, dtype=np.float64)
        if a.shape != (want,):
            raise ValueError(f"DAQPSession: {name} has shape {a.shape}, expected ({want},)")
        if np.isnan(a).any() or (name in ("c", "b") and not np.all(np.isfinite(a))):
            raise ValueError(f"DAQPSession: {name} has a NaN or non-finite entry")
        return a

    def update(self, **vectors: np.ndarray) -> None:
        if not self._ready:
            raise RuntimeError("DAQPSession.update() before a successful setup()")
        checked = {k: self._check_vector(k, v) for k, v in vectors.items() if v is not None}
        q = self._qp
        for k, a in checked.items():  # in place: the C structs point into these arrays
            side, sl = self._slices[k]
            if side is None:
                q.f[sl] = a
            if side in ("l", "lu"):
                q.blower[sl] = a
            if side in ("u", "lu"):
                q.bupper[sl] = a

    def solve(self) -> RawResult:
        if not self._ready:
            raise RuntimeError("DAQPSession.solve() before a successful setup()")
        n, p, q = self._n, self._p, self._qp
        flag, iterations, solve_s, setup_s = q.solve()
        status = DAQP_EXITFLAG_NAME.get(int(flag), f"DAQP_EXITFLAG_{int(flag)}")
        x = q.x.copy()
        lam = q.lam.copy() if status == "DAQP_OPTIMAL" else np.full(q.bupper.shape, np.nan)
        box, rows = lam[:n], lam[n + p:]
        return RawResult(
            status=status, x=x, y=lam[n:n + p].copy(),
            z_l=np.maximum(-rows, 0.0), z_u=np.maximum(rows, 0.0),
            z_bl=np.maximum(-box, 0.0), z_bu=np.maximum(box, 0.0),
            iterations=int(iterations),
            solve_time_s=float(solve_s), update_time_s=float(setup_s),
            run_time_s=float(setup_s) + float(solve_s), trusted=True,
        )


def _piqp_factory(settings) -> SolverSession:
    return PIQPSession(settings if isinstance(settings, SolverSettings) else SolverSettings())


def _daqp_factory(settings) -> SolverSession:
    return DAQPSession(settings if isinstance(settings, DAQPSettings) else DAQPSettings())


_FACTORIES = {"piqp": _piqp_factory, "daqp": _daqp_factory}


def session_factory_for(backend: str) -> Callable[[object], SolverSession]:
    """The session factory of a QP backend (one of :data:`BACKENDS`), for ``GuardedQP`` /
    ``build_mpc(session_factory=...)``.

    The factory takes the guard's settings: a :class:`SolverSettings` reaches PIQP, a
    :class:`DAQPSettings` reaches DAQP; settings of the other backend's type give that
    backend its defaults (PIQP's tolerances mean nothing to DAQP, and the reverse).

    Raises
    ------
    ValueError
        ``backend`` is not one of :data:`BACKENDS`.
    """
    try:
        return _FACTORIES[backend]
    except (KeyError, TypeError):
        raise ValueError(f"unknown QP backend {backend!r}: choose one of {BACKENDS}") from None


# ---------------------------------------------------------------------------- KKT certificate

@dataclass(frozen=True)
class KKTResiduals:
    """KKT residuals of a primal-dual pair, computed by :func:`kkt_residuals` (V6).

    ``*_abs`` are infinity norms in the QP's units; ``*_rel`` divide by the scale of the terms
    they combine (``max(1, ...)``, see :func:`kkt_residuals`). ``dual_sign`` is the most negative
    inequality multiplier (0 when all are >= 0), ``complementarity`` the largest
    ``|multiplier * constraint slack|``.
    """

    primal_abs: float
    dual_abs: float
    gap_abs: float
    complementarity: float
    dual_sign: float
    primal_rel: float
    dual_rel: float
    gap_rel: float
    dual_sign_rel: float

    @property
    def max_rel(self) -> float:
        """Largest of the scaled residuals (the V6 figure); NaN when any is NaN (as the
        certificate's own ``max_rel``)."""
        v = (self.primal_rel, self.dual_rel, self.gap_rel, self.dual_sign_rel)
        return math.nan if any(x != x for x in v) else max(v)

    def to_json(self) -> dict:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


_jit = numba.njit(cache=True, nogil=True)

#: Layout of the array filled by :func:`_certificate`.
_CERT_FIELDS = ("finite", "bound_violation", "primal_abs", "dual_abs", "gap_abs",
                "complementarity", "dual_sign", "primal_rel", "dual_rel", "gap_rel",
                "dual_sign_rel", "max_rel")
_N_CERT = len(_CERT_FIELDS)


@_jit
def _certificate(P, c, A, b, G, hl, hu, xl, xu, x, y, zl, zu, zbl, zbu, out):  # pragma: no cover
    """Fill ``out`` (see ``_CERT_FIELDS``) for the primal-dual pair; one pass, no allocation
    beyond three work vectors. Formulas in :func:`kkt_residuals`.

    Sizes first: when a vector's length does not match the problem's (``x``, ``y``, ``z_l``,
    ``z_u``, ``z_bl``, ``z_bu`` against ``n, p, m, m, n, n``), ``out[0] = -(1 + i)`` for the
    first such vector ``i``, the rest NaN, and nothing is read."""
    if out.shape[0] != _N_CERT:  # the layout of _CERT_FIELDS; never write past ``out``
        raise ValueError("_certificate: out must have one entry per _CERT_FIELDS name")
    n = c.shape[0]
    p = b.shape[0]
    m = hl.shape[0]
    sizes = (x.shape[0] == n, y.shape[0] == p, zl.shape[0] == m, zu.shape[0] == m,
             zbl.shape[0] == n, zbu.shape[0] == n)
    for i in range(6):
        if not sizes[i]:
            out[0] = -(1.0 + i)
            for k in range(1, out.shape[0]):
                out[k] = math.nan
            return
    finite = True
    for v in (x, zl, zu, zbl, zbu):
        for i in range(v.shape[0]):
            if not math.isfinite(v[i]):
                finite = False
    for i in range(p):
        if not math.isfinite(y[i]):
            finite = False
    out[0] = 1.0 if finite else 0.0
    if not finite:
        for k in range(1, out.shape[0]):
            out[k] = math.nan
        return
    Px = np.zeros(n)
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += P[i, j] * x[j]
        Px[i] = acc
    r = np.zeros(n)  # stationarity residual
    for i in range(n):
        r[i] = Px[i] + c[i] + zbu[i] - zbl[i]
    bound = 0.0
    primal = 0.0
    p_scale = 1.0
    d_scale = 1.0
    comp = 0.0
    # equality rows
    ATy = np.zeros(n)
    for k in range(p):
        ax = 0.0
        for j in range(n):
            ax += A[k, j] * x[j]
            ATy[j] += A[k, j] * y[k]
        e = abs(ax - b[k])
        primal = max(primal, e)
        bound = max(bound, e)
        p_scale = max(p_scale, abs(ax), abs(b[k]))
    # inequality rows
    GTz = np.zeros(n)
    gap_terms = np.zeros(7)
    for k in range(m):
        gx = 0.0
        dz = zu[k] - zl[k]
        for j in range(n):
            gx += G[k, j] * x[j]
            GTz[j] += G[k, j] * dz
        p_scale = max(p_scale, abs(gx))
        if math.isfinite(hu[k]):
            e = max(gx - hu[k], 0.0)
            primal = max(primal, e)
            bound = max(bound, e)
            p_scale = max(p_scale, abs(hu[k]))
            gap_terms[3] += hu[k] * zu[k]
            comp = max(comp, abs(zu[k] * (hu[k] - gx)))
        if math.isfinite(hl[k]):
            e = max(hl[k] - gx, 0.0)
            primal = max(primal, e)
            bound = max(bound, e)
            p_scale = max(p_scale, abs(hl[k]))
            gap_terms[4] -= hl[k] * zl[k]
            comp = max(comp, abs(zl[k] * (gx - hl[k])))
    # variable bounds
    for i in range(n):
        p_scale = max(p_scale, abs(x[i]))
        if math.isfinite(xu[i]):
            e = max(x[i] - xu[i], 0.0)
            primal = max(primal, e)
            bound = max(bound, e)
            p_scale = max(p_scale, abs(xu[i]))
            gap_terms[5] += xu[i] * zbu[i]
            comp = max(comp, abs(zbu[i] * (xu[i] - x[i])))
        if math.isfinite(xl[i]):
            e = max(xl[i] - x[i], 0.0)
            primal = max(primal, e)
            bound = max(bound, e)
            p_scale = max(p_scale, abs(xl[i]))
            gap_terms[6] -= xl[i] * zbl[i]
            comp = max(comp, abs(zbl[i] * (x[i] - xl[i])))
    dual = 0.0
    xPx = 0.0
    cx = 0.0
    for i in range(n):
        ri = r[i] + ATy[i] + GTz[i]
        dual = max(dual, abs(ri))
        d_scale = max(d_scale, abs(Px[i]), abs(c[i]), abs(ATy[i]), abs(GTz[i]),
                      abs(zbu[i] - zbl[i]))
        xPx += x[i] * Px[i]
        cx += c[i] * x[i]
    gap_terms[0] = xPx
    gap_terms[1] = cx
    by = 0.0
    for k in range(p):
        by += b[k] * y[k]
    gap_terms[2] = by
    gap = 0.0
    g_scale = 1.0
    for t in range(7):
        gap += gap_terms[t]
        g_scale = max(g_scale, abs(gap_terms[t]))
    gap = abs(gap)
    zmin = 0.0
    zmax = 0.0
    for v in (zl, zu, zbl, zbu):
        for i in range(v.shape[0]):
            zmin = min(zmin, v[i])
            zmax = max(zmax, abs(v[i]))
    dual_sign = -zmin
    out[1] = bound
    out[2] = primal
    out[3] = dual
    out[4] = gap
    out[5] = comp
    out[6] = dual_sign
    out[7] = primal / p_scale
    out[8] = dual / d_scale
    out[9] = gap / g_scale
    out[10] = dual_sign / max(1.0, zmax)
    worst = out[7]  # the largest of the four scaled residuals; NaN when any is NaN
    for k in range(8, 11):
        if not out[k] <= worst:
            worst = out[k]
    out[11] = worst


@_jit
def _scan_finite(a):  # pragma: no cover
    """Index of the first non-finite entry, or -1."""
    for i in range(a.shape[0]):
        if not math.isfinite(a[i]):
            return i
    return -1


@_jit
def _scan_pair(lo, hi, inf_lo, inf_hi, big):  # pragma: no cover
    """First problem in a lower/upper bound pair: (code, index); (0, -1) when valid.

    Codes: 1/2 NaN in lo/hi; 3/4 the infinite-entry pattern of lo/hi changed; 5/6 a finite
    entry of magnitude >= ``big``; 7 ``lo > hi``.
    """
    for i in range(lo.shape[0]):
        a = lo[i]
        b = hi[i]
        if a != a:
            return 1, i
        if b != b:
            return 2, i
        fa = math.isfinite(a)
        fb = math.isfinite(b)
        if fa == inf_lo[i]:
            return 3, i
        if fb == inf_hi[i]:
            return 4, i
        if fa and abs(a) >= big:
            return 5, i
        if fb and abs(b) >= big:
            return 6, i
        if a > b:
            return 7, i
    return 0, -1


@_jit
def _stacked_ok(vec, n, m, inf_lo, inf_hi, big):  # pragma: no cover
    """True when ``vec = [c, h_l, h_u]`` (sizes ``n, m, m``) passes every check of
    :meth:`GuardedQP.validate` (finite ``c``; the row bounds as in :func:`_scan_pair`)."""
    for i in range(n):
        if not math.isfinite(vec[i]):
            return False
    code, _ = _scan_pair(vec[n:n + m], vec[n + m:], inf_lo, inf_hi, big)
    return code == 0


@_jit
def _nonneg(v):  # pragma: no cover
    """``np.maximum(v, 0.0)`` of one float (NaN stays NaN)."""
    return v if (v > 0.0 or v != v) else 0.0


@_jit
def _daqp_certified(prob, sett, res, r_i4, r_f8, f, bu, bl, qx, qlam, P, c, A, b, G, hl, hu,
                    xl, xu, x, y, zl, zu, zbl, zbu, cert):  # pragma: no cover
    """One DAQP solve of the guard's current data and its certificate, in one compiled call.

    Writes the data into DAQP's arrays (``f = c``; bounds ``[x; b; h]``, the layout of
    :class:`DAQPSession`), solves (:func:`~hpea_analysis.control.daqp_c.quadprog`), maps DAQP's
    multipliers to the certificate's as :meth:`DAQPSession.solve` does (NaN after a
    non-optimal exit) and, after an optimal exit, fills ``cert`` (:func:`_certificate`).
    Returns DAQP's (exit flag, iterations, solve time, setup time)."""
    n, p, m = c.shape[0], b.shape[0], hl.shape[0]
    for i in range(n):
        f[i] = c[i]
        bl[i] = xl[i]
        bu[i] = xu[i]
    for i in range(p):
        bl[n + i] = b[i]
        bu[n + i] = b[i]
    for i in range(m):
        bl[n + p + i] = hl[i]
        bu[n + p + i] = hu[i]
    flag, iters, solve_s, setup_s = quadprog(prob, sett, res, r_i4, r_f8)
    ok = flag == 1
    for i in range(n):
        x[i] = qx[i]
        v = qlam[i] if ok else np.nan
        zbl[i] = _nonneg(-v)
        zbu[i] = _nonneg(v)
    for i in range(p):
        y[i] = qlam[n + i] if ok else np.nan
    for i in range(m):
        v = qlam[n + p + i] if ok else np.nan
        zl[i] = _nonneg(-v)
        zu[i] = _nonneg(v)
    if ok:
        _certificate(P, c, A, b, G, hl, hu, xl, xu, x, y, zl, zu, zbl, zbu, cert)
    return flag, iters, solve_s, setup_s


def _f64(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


_RESULT_NAMES = ("x", "y", "z_l", "z_u", "z_bl", "z_bu")


def _certify(problem: QPProblem, x, y, z_l, z_u, z_bl, z_bu) -> np.ndarray:
    vecs = [_f64(v) for v in (x, y, z_l, z_u, z_bl, z_bu)]
    for name, v in zip(_RESULT_NAMES, vecs):
        if v.ndim != 1:
            raise ValueError(f"{name}: expected a vector, got shape {v.shape}")
    out = np.empty(_N_CERT)
    _certificate(problem.P, problem.c, problem.A, problem.b, problem.G, problem.h_l,
                 problem.h_u, problem.x_l, problem.x_u, *vecs, out)
    if out[0] < 0:
        i = int(-out[0]) - 1
        want = (problem.n, problem.p, problem.m, problem.m, problem.n, problem.n)[i]
        raise ValueError(f"{_RESULT_NAMES[i]}: expected {want} entries, got {vecs[i].shape[0]}")
    return out


def _kkt_from_cert(cert: np.ndarray) -> KKTResiduals:
    return KKTResiduals(*(float(v) for v in cert[2:11]))


def kkt_residuals(problem: QPProblem, x, y, z_l, z_u, z_bl, z_bu) -> KKTResiduals:
    """KKT residuals of ``(x, y, z)`` for ``problem``, our own computation (V6).

    With PIQP's sign convention (checked against PIQP 0.7 in tests/test_qp.py), multipliers
    ``z >= 0`` and

    * stationarity: ``P x + c + A^T y + G^T (z_u - z_l) + (z_bu - z_bl) = 0``;
    * primal feasibility: ``A x = b``, ``h_l <= G x <= h_u``, ``x_l <= x <= x_u``;
    * duality gap: ``x^T P x + c^T x + b^T y + h_u^T z_u - h_l^T z_l + x_u^T z_bu - x_l^T z_bl``
      (primal minus dual objective; sums over finite bounds only, the multipliers of absent
      bounds must then be zero, which stationarity checks);
    * complementarity: largest ``|z * (bound - value)|``; dual sign: most negative multiplier.

    Scales (``max(1, ...)`` of the infinity norms of the terms combined, as OSQP/PIQP do):
    primal by ``|A x|, |b|, |G x|, |h|, |x|, |x_bounds|`` (finite bounds); dual by
    ``|P x|, |c|, |A^T y|, |G^T (z_u - z_l)|, |z_bu - z_bl|``; gap by the largest absolute
    term of the gap sum; dual sign by the largest multiplier. A non-finite input gives NaN
    residuals. Computed in one compiled pass (numba).
    """
    return _kkt_from_cert(_certify(problem, x, y, z_l, z_u, z_bl, z_bu))


def bound_violation(problem: QPProblem, x) -> float:
    """Largest excess of ``x`` beyond any variable bound, row bound or equality [QP units]."""
    n, p, m = problem.n, problem.p, problem.m
    return float(_certify(problem, x, np.zeros(p), np.zeros(m), np.zeros(m), np.zeros(n),
                          np.zeros(n))[1])


# ---------------------------------------------------------------------------- guarded QP

@dataclass(slots=True)
class QPSolution:
    """One guarded solve.

    ``ok`` is True only for ``status == "solved"``: PIQP reported solved, the result has the
    right shapes and is finite, every bound holds within ``VerifyTolerances.bound`` and the
    scaled KKT residuals are within ``VerifyTolerances.kkt``. ``x`` is the primal answer
    (``None`` when the session was not called or gave none). Times in microseconds are PIQP's
    own; ``message`` explains a failure.
    """

    status: str
    qp_status: str
    ok: bool
    x: np.ndarray | None
    y: np.ndarray | None = None
    z_l: np.ndarray | None = None
    z_u: np.ndarray | None = None
    z_bl: np.ndarray | None = None
    z_bu: np.ndarray | None = None
    iterations: int = 0
    solve_time_us: float = math.nan
    update_time_us: float = math.nan
    run_time_us: float = math.nan
    max_bound_violation: float = math.nan
    #: our certificate (``_CERT_FIELDS``) when the KKT residuals were checked, else None
    cert: np.ndarray | None = None
    message: str = ""
    #: the answer came from the retry settings (``SolverSettings.retry``)
    retried: bool = False

    @property
    def kkt(self) -> KKTResiduals | None:
        """Our KKT residuals of the answer (V6); None when not checked."""
        return _kkt_from_cert(self.cert) if self.cert is not None else None

    @property
    def kkt_max_rel(self) -> float:
        """Largest scaled KKT residual (primal, dual, gap, dual sign); NaN when not checked."""
        c = self.cert
        return float(c[11]) if c is not None else math.nan


class GuardedQP:
    """A QP solved repeatedly with changing vectors, every call guarded (module docstring).

    Parameters
    ----------
    problem : QPProblem
        Initial data (validated). ``P``, ``A``, ``G`` stay fixed.
    settings : SolverSettings or DAQPSettings, optional
        Settings of the backend (default: the backend's own defaults). Settings of the other
        backend's type give the backend its defaults (:func:`session_factory_for`).
    session_factory : callable(settings) -> SolverSession, optional
        Default ``session_factory_for(backend)``. Tests pass doubles here (V19); a factory
        given here is used whatever ``backend`` says (``backend`` is then only its label).
    tol : VerifyTolerances, optional
    verify_kkt : bool
        Compute the KKT certificate on every solve and fail the solve when it exceeds
        ``tol.kkt`` (default True).
    resetup_after_failure : bool
        After a failed solve, start the next one from a fresh ``setup()`` (default True).
    backend : {"piqp", "daqp"}
        The QP solver (:data:`BACKENDS`; keyword only). Every answer of either passes the
        same checks (shapes, finiteness, bounds, our KKT certificate).

    Notes
    -----
    ``update()`` validates and stores; the session sees the data only inside ``solve()``,
    as ``setup()`` (first call, or after a failure) or ``update()`` with the changed vectors.
    After a rejected ``update()`` the next ``solve()`` returns ``"rejected_data"`` without
    calling the session, until an ``update()`` succeeds: a stale problem is never solved.
    The pattern of infinite bounds is fixed at construction (a change is rejected), so the
    set of constraints PIQP sees never changes.
    """

    def __init__(self, problem: QPProblem, settings: SolverSettings | None = None,
                 session_factory: Callable[[SolverSettings], SolverSession] | None = None,
                 tol: VerifyTolerances | None = None, verify_kkt: bool = True,
                 resetup_after_failure: bool = True, *, backend: str = "piqp"):
        if not isinstance(problem, QPProblem):
            raise TypeError("problem must be a QPProblem")
        default_factory = session_factory_for(backend)  # ValueError for an unknown backend
        self.backend = backend
        self.settings = settings or (DAQPSettings() if backend == "daqp" else SolverSettings())
        self.tol = tol or VerifyTolerances()
        self.verify_kkt = bool(verify_kkt)
        self.resetup_after_failure = bool(resetup_after_failure)
        self._factory = session_factory or default_factory
        self._problem = problem  # fixed matrices + the vectors of the last setup
        self._cur = {k: getattr(problem, k) for k in _VECTORS}  # current (validated) vectors
        self._sizes = {"c": problem.n, "b": problem.p, "h_l": problem.m, "h_u": problem.m,
                       "x_l": problem.n, "x_u": problem.n}
        self._result_sizes = (problem.n, problem.p, problem.m, problem.m, problem.n, problem.n)
        self._inf_pattern = {k: ~np.isfinite(getattr(problem, k)) for k in ("h_l", "h_u", "x_l", "x_u")}
        self._session = self._factory(self.settings)
        #: DAQP's own session (not a double): its solve and our check run compiled together
        self._compiled_daqp = type(self._session) is DAQPSession
        self._needs_setup = True
        self._pending: dict[str, np.ndarray] = {}
        self._data_ok = True
        self._reject_msg = ""
        self.counts = {"solves": 0, "solved": 0, "rejected_updates": 0, "setups": 0,
                       "session_exceptions": 0, "retries": 0, "retries_not_applicable": 0}
        # first setup now, so build-time problems surface at build time
        self._setup()

    @property
    def problem(self) -> QPProblem:
        """The current (validated) data."""
        if any(self._cur[k] is not getattr(self._problem, k) for k in _VECTORS):
            self._problem = self._problem._trusted_copy(self._cur)
        return self._problem

    @property
    def n(self) -> int:
        return self._problem.n

    def _setup(self):
        self.counts["setups"] += 1
        self._session.setup(self.problem)
        self._needs_setup = False
        self._pending.clear()

    def validate(self, _copy: bool = True, **vectors) -> dict[str, np.ndarray]:
        """Check vectors for the current problem; returns float64 contiguous copies.

        Raises
        ------
        QPDataError
            Unknown name, wrong shape, NaN, non-finite ``c``/``b``, a finite bound of
            magnitude >= 1e30, ``lower > upper``, or a change of the infinite-bound pattern.
        """
        sizes = self._sizes
        cur = self._cur
        out = {}
        for k, v in vectors.items():
            if k not in sizes:
                raise QPDataError(f"{k!r} is not an updatable QP vector {_VECTORS}")
            if v is None:
                continue
            if not _copy and type(v) is np.ndarray and v.dtype == np.float64 and v.ndim == 1 \
                    and v.flags.c_contiguous:
                a = v  # handed over by the caller (update(..., copy=False))
            else:
                try:
                    a = np.array(v, dtype=np.float64)  # copy: the caller may reuse its buffer
                except (TypeError, ValueError):
                    raise QPDataError(f"{k}: not a numeric vector") from None
            if a.shape != (sizes[k],):
                raise QPDataError(f"{k}: expected shape ({sizes[k]},), got {a.shape}")
            out[k] = a
        for k in ("c", "b"):
            if k in out:
                i = _scan_finite(out[k])
                if i >= 0:
                    raise QPDataError(f"{k}[{i}] = {float(out[k][i])!r}: must be finite")
        for lo, hi in (("h_l", "h_u"), ("x_l", "x_u")):
            if lo in out or hi in out:
                L = out.get(lo, cur[lo])
                U = out.get(hi, cur[hi])
                code, i = _scan_pair(L, U, self._inf_pattern[lo], self._inf_pattern[hi], PIQP_INF)
                if code:
                    name, val = (lo, float(L[i])) if code in (1, 3, 5) else (hi, float(U[i]))
                    why = {1: "NaN", 2: "NaN",
                           3: "the pattern of infinite bounds is fixed when the QP is built",
                           4: "the pattern of infinite bounds is fixed when the QP is built",
                           5: f"finite bound of magnitude >= {PIQP_INF:g} (PIQP would drop it)",
                           6: f"finite bound of magnitude >= {PIQP_INF:g} (PIQP would drop it)",
                           7: f"exceeds {hi}[{i}] = {float(U[i])!r}"}[code]
                    raise QPDataError(f"{name}[{i}] = {val!r}: {why}")
        return out

    def update(self, copy: bool = True, **vectors) -> None:
        """Validate and store new vectors (``c, b, h_l, h_u, x_l, x_u``).

        ``copy=False`` hands float64 contiguous 1-D arrays over without copying them (the
        caller must not change them afterwards; the controllers pass freshly computed arrays).
        On :class:`QPDataError` nothing is stored and the next :meth:`solve` is refused
        (status ``"rejected_data"``) until an update succeeds.
        """
        try:
            good = self.validate(copy, **vectors)
        except QPDataError as exc:
            self._data_ok = False
            self._reject_msg = str(exc)
            self.counts["rejected_updates"] += 1
            raise
        self._cur.update(good)
        self._pending.update(good)
        self._data_ok = True
        self._reject_msg = ""

    def solve(self, fresh: bool = False) -> QPSolution:
        """Solve the current data; never raises for solver trouble (see statuses).

        ``fresh=True`` starts from a new ``setup()`` of the current data, so the answer does
        not depend on what the session solved before (PIQP's answers after ``update()``
        differ from a fresh setup's in the last digits, more on ill-conditioned QPs).
        """
        self.counts["solves"] += 1
        if not self._data_ok:
            return QPSolution("rejected_data", "not_called", False, None, message=self._reject_msg)
        retried = False
        try:
            if self._needs_setup or fresh:
                self._setup()
            elif self._pending and not self._compiled_daqp:
                self._session.update(**self._pending)
                self._pending.clear()
            if self._compiled_daqp:
                self._pending.clear()
                return self._solve_daqp()
            raw = self._session.solve()
            retry = self.settings.retry
            if retry is not None and raw.status == _MAX_ITER_RAW \
                    and hasattr(self._session, "solve_with_settings"):
                # one retry with the retry settings on a separate solver, verified like any
                # answer; counted, and the next solve starts from a fresh setup
                self.counts["retries"] += 1
                self._needs_setup = retried = True
                raw = self._session.solve_with_settings(self.problem, retry)
            elif raw.status in _DAQP_NO_RETRY:  # DAQP: no retry makes sense (_DAQP_NO_RETRY)
                self.counts["retries_not_applicable"] += 1
        except Exception as exc:  # noqa: BLE001 -- any session failure becomes a status
            self.counts["session_exceptions"] += 1
            self._needs_setup = True
            return QPSolution("solver_exception", "exception", False, None,
                              message=f"{type(exc).__name__}: {exc}")
        return self._counted(self._check(raw), retried)

    def _counted(self, sol: QPSolution, retried: bool) -> QPSolution:
        sol.retried = retried
        if sol.ok:
            self.counts["solved"] += 1
        elif self.resetup_after_failure:
            self._needs_setup = True
        return sol

    def _solve_daqp(self) -> QPSolution:
        """:meth:`solve`'s session call and :meth:`_check` for :class:`DAQPSession` in one
        compiled call (:func:`_daqp_certified`): the same data, answer, statuses, figures and
        messages as the two would give, without a Python call between them."""
        p, cur, q = self._problem, self._cur, self._session._qp
        n, np_, m = p.n, p.p, p.m
        x, y, zl, zu, zbl, zbu = (np.empty(n), np.empty(np_), np.empty(m), np.empty(m),
                                  np.empty(n), np.empty(n))
        cert = np.empty(_N_CERT)
        prob, sett, res, r_i4, r_f8 = q.args
        flag, iters, solve_s, setup_s = _daqp_certified(
            prob, sett, res, r_i4, r_f8, q.f, q.bupper, q.blower, q.x, q.lam, p.P, cur["c"], p.A,
            cur["b"], p.G, cur["h_l"], cur["h_u"], cur["x_l"], cur["x_u"], x, y, zl, zu, zbl, zbu,
            cert)
        qp_status = DAQP_EXITFLAG_NAME.get(int(flag), f"DAQP_EXITFLAG_{int(flag)}")
        if qp_status in _DAQP_NO_RETRY:
            self.counts["retries_not_applicable"] += 1
        sol = QPSolution(_STATUS_TEXT.get(qp_status, "unknown_status"), qp_status, False, x, y, zl,
                         zu, zbl, zbu, int(iters), 1e6 * solve_s, 1e6 * setup_s,
                         1e6 * (setup_s + solve_s))
        if sol.status != STATUS_SOLVED:
            sol.message = f"solver status {qp_status}"
        elif cert[0] != 1.0:
            sol.status, sol.message = "nonfinite_result", "non-finite entry in the solver's answer"
        else:
            sol.max_bound_violation = bv = cert[1]
            if self.verify_kkt:
                sol.cert = cert
            if not bv <= self.tol.bound:
                sol.status = "bound_violation"
                sol.message = f"answer exceeds a bound by {bv:.3e} > {self.tol.bound:g}"
            elif self.verify_kkt and not float(cert[11]) <= self.tol.kkt:
                sol.status = "kkt_residual"
                sol.message = f"scaled KKT residual {float(cert[11]):.3e} > {self.tol.kkt:g}"
            else:
                sol.ok = True
        return self._counted(sol, False)

    def solve_with(self, fresh: bool = False, copy: bool = True, **vectors) -> QPSolution:
        """:meth:`update` then :meth:`solve`; a rejected update gives a ``"rejected_data"`` answer."""
        try:
            self.update(copy, **vectors)
        except QPDataError:
            self.counts["solves"] += 1
            return QPSolution("rejected_data", "not_called", False, None, message=self._reject_msg)
        return self.solve(fresh)

    def solve_stacked(self, vec: np.ndarray, fresh: bool = False) -> QPSolution:
        """:meth:`solve_with` of ``c, h_l, h_u`` given stacked as one new vector
        ``[c, h_l, h_u]`` (the MPC's per-sample data), handed over without a copy.

        One compiled check replaces :meth:`validate`'s; data it refuses (or a vector of the
        wrong kind) goes through :meth:`solve_with`, which rejects it with its message and
        counts, so the outcome is the same either way.
        """
        n, m = self._result_sizes[0], self._result_sizes[2]
        c, hl, hu = vec[:n], vec[n:n + m], vec[n + m:]
        if not (type(vec) is np.ndarray and vec.dtype == np.float64 and vec.ndim == 1
                and vec.shape[0] == n + 2 * m and vec.flags.c_contiguous
                and _stacked_ok(vec, n, m, self._inf_pattern["h_l"], self._inf_pattern["h_u"],
                                PIQP_INF)):
            if m:
                return self.solve_with(fresh, True, c=c, h_l=hl, h_u=hu)
            return self.solve_with(fresh, True, c=c)
        cur = self._cur
        pend = self._pending
        cur["c"] = pend["c"] = c
        if m:
            cur["h_l"] = pend["h_l"] = hl
            cur["h_u"] = pend["h_u"] = hu
        self._data_ok = True
        self._reject_msg = ""
        return self.solve(fresh)

    def _check(self, raw: RawResult) -> QPSolution:
        p = self._problem  # fixed matrices and sizes
        cur = self._cur
        qp_status = raw.status if type(raw.status) is str else str(raw.status)
        st = raw.solve_time_s, raw.update_time_s, raw.run_time_s
        sol = QPSolution(_STATUS_TEXT.get(qp_status, "unknown_status"), qp_status, False, None,
                         None, None, None, None, None, int(raw.iterations),
                         1e6 * st[0] if st[0] is not None else math.nan,
                         1e6 * st[1] if st[1] is not None else math.nan,
                         1e6 * st[2] if st[2] is not None else math.nan)
        vecs = [raw.x, raw.y, raw.z_l, raw.z_u, raw.z_bl, raw.z_bu]
        if not raw.trusted or sol.status != STATUS_SOLVED:
            # convert and size-check here (a trusted answer's sizes are checked by the
            # certificate below)
            sizes = self._result_sizes
            for i in range(6):
                a = vecs[i]
                if not (type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous):
                    try:
                        a = vecs[i] = np.ascontiguousarray(a, dtype=np.float64)
                    except (TypeError, ValueError):
                        a = vecs[i] = np.zeros((0, 0))  # not numeric: reported as a bad shape
                if a.shape != (sizes[i],):
                    return self._bad_shape(sol, i, a.shape)
        sol.x, sol.y, sol.z_l, sol.z_u, sol.z_bl, sol.z_bu = vecs
        if sol.status != STATUS_SOLVED:
            sol.message = f"solver status {qp_status}"
            return sol
        cert = np.empty(_N_CERT)
        _certificate(p.P, cur["c"], p.A, cur["b"], p.G, cur["h_l"], cur["h_u"], cur["x_l"],
                     cur["x_u"], vecs[0], vecs[1], vecs[2], vecs[3], vecs[4], vecs[5], cert)
        if cert[0] != 1.0:
            if cert[0] < 0:  # a trusted answer of the wrong size
                sol.x = sol.y = sol.z_l = sol.z_u = sol.z_bl = sol.z_bu = None
                i = int(-cert[0]) - 1
                return self._bad_shape(sol, i, vecs[i].shape)
            sol.status, sol.message = "nonfinite_result", "non-finite entry in the solver's answer"
            return sol
        sol.max_bound_violation = bv = cert[1]
        if self.verify_kkt:
            sol.cert = cert
            kr = float(cert[11])
        if not bv <= self.tol.bound:
            sol.status = "bound_violation"
            sol.message = f"answer exceeds a bound by {bv:.3e} > {self.tol.bound:g}"
            return sol
        if sol.cert is not None:
            if not kr <= self.tol.kkt:
                sol.status = "kkt_residual"
                sol.message = f"scaled KKT residual {kr:.3e} > {self.tol.kkt:g}"
                return sol
        sol.ok = True
        return sol

    def _bad_shape(self, sol: QPSolution, i: int, shape) -> QPSolution:
        if sol.status == STATUS_SOLVED:
            sol.status = "bad_result_shape"
        sol.message = f"result {_RESULT_NAMES[i]} has shape {shape}, expected ({self._result_sizes[i]},)"
        return sol
