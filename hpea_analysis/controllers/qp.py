"""A guarded PIQP session for the MPC quadratic programs, and our own KKT certificate.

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
  through the ``session_factory`` argument (fault injection, V19).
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
``"solver_exception"`` (the session raised).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Callable, Protocol

import numpy as np

__all__ = [
    "QPDataError", "QPProblem", "SolverSettings", "VerifyTolerances", "RawResult",
    "SolverSession", "PIQPSession", "KKTResiduals", "kkt_residuals", "QPSolution", "GuardedQP",
    "STATUS_SOLVED", "PIQP_STATUS_TEXT", "FAILURE_STATUSES",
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
#: Every status other than "solved" that a :class:`QPSolution` can carry.
FAILURE_STATUSES = tuple(s for s in PIQP_STATUS_TEXT.values() if s != STATUS_SOLVED) + (
    "unknown_status", "nonfinite_result", "bad_result_shape", "bound_violation", "kkt_residual",
    "rejected_data", "solver_exception")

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
    preconditioner_reuse_on_update: bool = False
    verbose: bool = False
    extra: tuple = ()

    def __post_init__(self):
        if not isinstance(self.max_iter, int) or isinstance(self.max_iter, bool) or self.max_iter < 1:
            raise ValueError(f"max_iter = {self.max_iter!r}: must be a positive integer")
        for name in ("eps_abs", "eps_rel"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r}: must be finite and > 0")
        if not isinstance(self.num_threads, int) or self.num_threads < 1:
            raise ValueError(f"num_threads = {self.num_threads!r}: must be a positive integer")
        object.__setattr__(self, "extra", tuple((str(k), v) for k, v in dict(self.extra).items()))

    def items(self):
        """All (name, value) pairs to set on ``piqp.Settings``."""
        out = [(f.name, getattr(self, f.name)) for f in fields(self) if f.name != "extra"]
        return out + list(self.extra)


@dataclass(frozen=True)
class VerifyTolerances:
    """Acceptance tolerances of the guard, in the QP's own units.

    ``bound``: largest accepted excess beyond any bound or row bound, absolute (the MPC QPs
    normalize every variable and row by its range, so 1e-6 is 1e-6 of a range; V7).
    ``kkt``: largest accepted scaled KKT residual (primal, dual, gap, dual sign; V6).
    """

    bound: float = 1e-6
    kkt: float = 1e-6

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
    seconds; NaN when not reported.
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
        if not self._has_A:
            vectors.pop("b", None)
        if not self._has_G:
            vectors.pop("h_l", None)
            vectors.pop("h_u", None)
        if vectors:
            self._solver.update(**vectors)

    def solve(self) -> RawResult:
        if self._solver is None:
            raise RuntimeError("PIQPSession.solve() before a successful setup()")
        st = self._solver.solve()
        r = self._solver.result
        info = r.info
        return RawResult(
            status=str(getattr(st, "name", st)),
            x=np.array(r.x, dtype=float), y=np.array(r.y, dtype=float),
            z_l=np.array(r.z_l, dtype=float), z_u=np.array(r.z_u, dtype=float),
            z_bl=np.array(r.z_bl, dtype=float), z_bu=np.array(r.z_bu, dtype=float),
            iterations=int(info.iter),
            solve_time_s=float(info.solve_time) if self.settings.compute_timings else math.nan,
            update_time_s=float(info.update_time) if self.settings.compute_timings else math.nan,
            run_time_s=float(info.run_time) if self.settings.compute_timings else math.nan,
        )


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
        """Largest of the scaled residuals (the V6 figure)."""
        return max(self.primal_rel, self.dual_rel, self.gap_rel, self.dual_sign_rel)

    def to_json(self) -> dict:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


def _ninf(a) -> float:
    return float(np.max(np.abs(a))) if np.size(a) else 0.0


def kkt_residuals(problem: QPProblem, x, y, z_l, z_u, z_bl, z_bu) -> KKTResiduals:
    """KKT residuals of ``(x, y, z)`` for ``problem``, our own computation (V6).

    With PIQP's sign convention (checked against PIQP 0.7 in tests/test_qp.py), multipliers
    ``z >= 0`` and

    * stationarity: ``P x + c + A^T y + G^T (z_u - z_l) + (z_bu - z_bl) = 0``;
    * primal feasibility: ``A x = b``, ``h_l <= G x <= h_u``, ``x_l <= x <= x_u``;
    * duality gap: ``x^T P x + c^T x + b^T y + h_u^T z_u - h_l^T z_l + x_u^T z_bu - x_l^T z_bl``
      (primal minus dual objective; sums over finite bounds only).

    Scales (``max(1, ...)`` of the infinity norms of the terms combined, as OSQP/PIQP do):
    primal by ``|A x|, |b|, |G x|, |h|, |x|, |x_bounds|``; dual by ``|P x|, |c|, |A^T y|,
    |G^T z|, |z_b|``; gap by the largest absolute term of the gap sum; dual sign by the
    largest multiplier.
    """
    x = np.asarray(x, float)
    Px = problem.P @ x
    Ax = problem.A @ x
    Gx = problem.G @ x
    hl, hu, xl, xu = problem.h_l, problem.h_u, problem.x_l, problem.x_u
    fl, fu, fbl, fbu = np.isfinite(hl), np.isfinite(hu), np.isfinite(xl), np.isfinite(xu)
    # primal
    r_eq = Ax - problem.b
    r_gu = np.where(fu, np.maximum(Gx - np.where(fu, hu, 0.0), 0.0), 0.0)
    r_gl = np.where(fl, np.maximum(np.where(fl, hl, 0.0) - Gx, 0.0), 0.0)
    r_xu = np.where(fbu, np.maximum(x - np.where(fbu, xu, 0.0), 0.0), 0.0)
    r_xl = np.where(fbl, np.maximum(np.where(fbl, xl, 0.0) - x, 0.0), 0.0)
    primal = max(_ninf(r_eq), _ninf(r_gu), _ninf(r_gl), _ninf(r_xu), _ninf(r_xl))
    p_scale = max(1.0, _ninf(Ax), _ninf(problem.b), _ninf(Gx), _ninf(hl[fl]), _ninf(hu[fu]),
                  _ninf(x), _ninf(xl[fbl]), _ninf(xu[fbu]))
    # dual
    ATy = problem.A.T @ y
    GTz = problem.G.T @ (z_u - z_l)
    zb = z_bu - z_bl
    r_dual = Px + problem.c + ATy + GTz + zb
    dual = _ninf(r_dual)
    d_scale = max(1.0, _ninf(Px), _ninf(problem.c), _ninf(ATy), _ninf(GTz), _ninf(zb))
    # gap (terms of infinite bounds are left out; their multipliers must be zero, which the
    # stationarity residual then checks)
    terms = np.array([
        float(x @ Px), float(problem.c @ x), float(problem.b @ y),
        float(np.where(fu, hu, 0.0) @ z_u), -float(np.where(fl, hl, 0.0) @ z_l),
        float(np.where(fbu, xu, 0.0) @ z_bu), -float(np.where(fbl, xl, 0.0) @ z_bl)])
    gap = abs(float(terms.sum()))
    g_scale = max(1.0, float(np.max(np.abs(terms))))
    # complementarity and dual sign
    zs = [z_l, z_u, z_bl, z_bu]
    zmin = min((float(np.min(z)) for z in zs if np.size(z)), default=0.0)
    zmax = max((_ninf(z) for z in zs), default=0.0)
    dual_sign = max(0.0, -zmin)
    comp = max(
        _ninf(np.where(fu, z_u * (np.where(fu, hu, 0.0) - Gx), 0.0)),
        _ninf(np.where(fl, z_l * (Gx - np.where(fl, hl, 0.0)), 0.0)),
        _ninf(np.where(fbu, z_bu * (np.where(fbu, xu, 0.0) - x), 0.0)),
        _ninf(np.where(fbl, z_bl * (x - np.where(fbl, xl, 0.0)), 0.0)))
    return KKTResiduals(primal, dual, gap, comp, dual_sign, primal / p_scale, dual / d_scale,
                        gap / g_scale, dual_sign / max(1.0, zmax))


def bound_violation(problem: QPProblem, x) -> float:
    """Largest excess of ``x`` beyond any variable bound, row bound or equality [QP units]."""
    Gx = problem.G @ x
    with np.errstate(invalid="ignore"):
        v = [np.max(x - problem.x_u, initial=0.0), np.max(problem.x_l - x, initial=0.0),
             np.max(Gx - problem.h_u, initial=0.0), np.max(problem.h_l - Gx, initial=0.0),
             _ninf(problem.A @ x - problem.b)]
    return float(max(v))


# ---------------------------------------------------------------------------- guarded QP

@dataclass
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
    kkt: KKTResiduals | None = None
    message: str = ""

    @property
    def kkt_max_rel(self) -> float:
        return self.kkt.max_rel if self.kkt is not None else math.nan


def _default_session_factory(settings: SolverSettings) -> SolverSession:
    return PIQPSession(settings)


class GuardedQP:
    """A QP solved repeatedly with changing vectors, every call guarded (module docstring).

    Parameters
    ----------
    problem : QPProblem
        Initial data (validated). ``P``, ``A``, ``G`` stay fixed.
    settings : SolverSettings, optional
    session_factory : callable(SolverSettings) -> SolverSession, optional
        Default :class:`PIQPSession`. Tests pass doubles here (V19).
    tol : VerifyTolerances, optional
    verify_kkt : bool
        Compute the KKT certificate on every solve and fail the solve when it exceeds
        ``tol.kkt`` (default True).
    resetup_after_failure : bool
        After a failed solve, start the next one from a fresh ``setup()`` (default True).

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
                 resetup_after_failure: bool = True):
        if not isinstance(problem, QPProblem):
            raise TypeError("problem must be a QPProblem")
        self.settings = settings or SolverSettings()
        self.tol = tol or VerifyTolerances()
        self.verify_kkt = bool(verify_kkt)
        self.resetup_after_failure = bool(resetup_after_failure)
        self._factory = session_factory or _default_session_factory
        self._problem = problem
        self._inf_pattern = {k: ~np.isfinite(getattr(problem, k)) for k in ("h_l", "h_u", "x_l", "x_u")}
        self._session = self._factory(self.settings)
        self._needs_setup = True
        self._pending: dict[str, np.ndarray] = {}
        self._data_ok = True
        self._reject_msg = ""
        self.counts = {"solves": 0, "solved": 0, "rejected_updates": 0, "setups": 0,
                       "session_exceptions": 0}
        # first setup now, so build-time problems surface at build time
        self._setup()

    @property
    def problem(self) -> QPProblem:
        """The current (validated) data."""
        return self._problem

    @property
    def n(self) -> int:
        return self._problem.n

    def _setup(self):
        self.counts["setups"] += 1
        self._session.setup(self._problem)
        self._needs_setup = False
        self._pending.clear()

    def validate(self, **vectors) -> dict[str, np.ndarray]:
        """Check vectors for the current problem; returns float64 contiguous copies.

        Raises
        ------
        QPDataError
            Unknown name, wrong shape, NaN, non-finite ``c``/``b``, a finite bound of
            magnitude >= 1e30, ``lower > upper``, or a change of the infinite-bound pattern.
        """
        p = self._problem
        sizes = {"c": p.n, "b": p.p, "h_l": p.m, "h_u": p.m, "x_l": p.n, "x_u": p.n}
        out = {}
        for k, v in vectors.items():
            if k not in sizes:
                raise QPDataError(f"{k!r} is not an updatable QP vector {_VECTORS}")
            if v is None:
                continue
            a = np.array(v, dtype=float)  # copy: the caller may reuse its buffer
            if a.ndim != 1 or a.shape[0] != sizes[k]:
                raise QPDataError(f"{k}: expected shape ({sizes[k]},), got {a.shape}")
            out[k] = a
        for k in ("c", "b"):
            if k in out and not np.all(np.isfinite(out[k])):
                i = int(np.flatnonzero(~np.isfinite(out[k]))[0])
                raise QPDataError(f"{k}[{i}] = {out[k][i]!r}: must be finite")
        for lo, hi in (("h_l", "h_u"), ("x_l", "x_u")):
            if lo in out or hi in out:
                L = out.get(lo, getattr(p, lo))
                U = out.get(hi, getattr(p, hi))
                _check_bounds(lo, L, hi, U)
                for k, a in ((lo, L), (hi, U)):
                    if not np.array_equal(~np.isfinite(a), self._inf_pattern[k]):
                        i = int(np.flatnonzero(~np.isfinite(a) != self._inf_pattern[k])[0])
                        raise QPDataError(f"{k}[{i}] = {a[i]!r}: the pattern of infinite bounds "
                                          "is fixed when the QP is built")
        return out

    def update(self, **vectors) -> None:
        """Validate and store new vectors (``c, b, h_l, h_u, x_l, x_u``).

        On :class:`QPDataError` nothing is stored and the next :meth:`solve` is refused
        (status ``"rejected_data"``) until an update succeeds.
        """
        try:
            good = self.validate(**vectors)
        except QPDataError as exc:
            self._data_ok = False
            self._reject_msg = str(exc)
            self.counts["rejected_updates"] += 1
            raise
        if good:
            self._problem = self._problem._trusted_copy(good)
        self._pending.update(good)
        self._data_ok = True
        self._reject_msg = ""

    def solve(self) -> QPSolution:
        """Solve the current data; never raises for solver trouble (see statuses)."""
        self.counts["solves"] += 1
        if not self._data_ok:
            return QPSolution("rejected_data", "not_called", False, None, message=self._reject_msg)
        try:
            if self._needs_setup:
                self._setup()
            elif self._pending:
                self._session.update(**self._pending)
                self._pending.clear()
            raw = self._session.solve()
        except Exception as exc:  # noqa: BLE001 -- any session failure becomes a status
            self.counts["session_exceptions"] += 1
            self._needs_setup = True
            return QPSolution("solver_exception", "exception", False, None,
                              message=f"{type(exc).__name__}: {exc}")
        sol = self._check(raw)
        if sol.ok:
            self.counts["solved"] += 1
        elif self.resetup_after_failure:
            self._needs_setup = True
        return sol

    def solve_with(self, **vectors) -> QPSolution:
        """:meth:`update` then :meth:`solve`; a rejected update gives a ``"rejected_data"`` answer."""
        try:
            self.update(**vectors)
        except QPDataError:
            self.counts["solves"] += 1
            return QPSolution("rejected_data", "not_called", False, None, message=self._reject_msg)
        return self.solve()

    def _check(self, raw: RawResult) -> QPSolution:
        p = self._problem
        qp_status = str(raw.status)
        us = lambda s: 1e6 * float(s) if s is not None else math.nan  # noqa: E731
        sol = QPSolution(PIQP_STATUS_TEXT.get(qp_status, "unknown_status"), qp_status, False, None,
                         iterations=int(raw.iterations), solve_time_us=us(raw.solve_time_s),
                         update_time_us=us(raw.update_time_s), run_time_us=us(raw.run_time_s))
        shapes = {"x": p.n, "y": p.p, "z_l": p.m, "z_u": p.m, "z_bl": p.n, "z_bu": p.n}
        vecs = {}
        for k, size in shapes.items():
            a = np.asarray(getattr(raw, k), dtype=float)
            if a.shape != (size,):
                sol.status = "bad_result_shape" if sol.status == STATUS_SOLVED else sol.status
                sol.message = f"result {k} has shape {a.shape}, expected ({size},)"
                return sol
            vecs[k] = a
        sol.x, sol.y, sol.z_l, sol.z_u, sol.z_bl, sol.z_bu = (vecs[k] for k in shapes)
        if sol.status != STATUS_SOLVED:
            sol.message = f"solver status {qp_status}"
            return sol
        if not all(np.all(np.isfinite(a)) for a in vecs.values()):
            sol.status, sol.message = "nonfinite_result", "non-finite entry in the solver's answer"
            return sol
        sol.max_bound_violation = bound_violation(p, sol.x)
        if self.verify_kkt:
            sol.kkt = kkt_residuals(p, sol.x, sol.y, sol.z_l, sol.z_u, sol.z_bl, sol.z_bu)
        if not sol.max_bound_violation <= self.tol.bound:
            sol.status = "bound_violation"
            sol.message = (f"answer exceeds a bound by {sol.max_bound_violation:.3e} "
                           f"> {self.tol.bound:g}")
            return sol
        if sol.kkt is not None and not sol.kkt.max_rel <= self.tol.kkt:
            sol.status = "kkt_residual"
            sol.message = f"scaled KKT residual {sol.kkt.max_rel:.3e} > {self.tol.kkt:g}"
            return sol
        sol.ok = True
        return sol
