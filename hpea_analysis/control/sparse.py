"""The sparse (uncondensed, stage-wise) formulation of the MPC QPs, solved by PIQP's sparse
interface behind the same guard.

The condensed QP of :func:`hpea_analysis.control.mpc.condense` has ``N_p nu`` dense decision
variables; an interior-point method factorizes its dense Hessian every iteration, so a sample
costs about ``N_p^3``. Keeping the predicted states as variables makes every matrix banded, and
PIQP's sparse LDL^T factorization costs about ``N_p``.

The lift: the same QP, not a new one
------------------------------------
With the inputs scaled (``u = S u_tilde``), write the predictions as
``x(k+i) = Phi_i x(k) + W_i + xi_i`` where ``xi = Gam S u_tilde`` is the part the inputs cause:
``xi_{i+1} = A xi_i + B S u_tilde_i`` from ``xi_0 = 0``. Every term of the condensed QP that
depends on the sample's data (``x(k)``, the reference, ``u(k-1)``) is already in its vectors
``c, h_l, h_u``; what is left is a fixed quadratic in ``(u_tilde, xi)``::

    1/2 z^T H z + c^T z = sum_i xi_i^T C^T Q C xi_i + |u_tilde|^2_{S (R1 + D^T R2 D) S}
                          + slack terms + c^T [u_tilde, s]     (on xi = Gam S u_tilde)

so the sparse QP over ``w = [u_tilde_0, xi_1, u_tilde_1, xi_2, ..., xi_N, s]`` (stage-wise
order) has

* the Hessian blocks ``2 C^T Q C`` (states), ``2 S (R1 + D^T R2 D) S`` (inputs, block
  tridiagonal through the rate weight) and the condensed slack block;
* the linear term ``[c_u, 0, c_s]`` -- the condensed ``c`` itself, zeros on the states;
* the equalities ``xi_{i+1} - A xi_i - B S u_tilde_i = 0`` (``b = 0``);
* the condensed rows with the input part ``w_r (Gam S)[r]`` replaced by ``w_r`` on the state
  entry ``xi[r]`` (:attr:`~hpea_analysis.control.mpc.CondensedQP.row_xi`, ``row_weight``):
  the same bounds ``h_l, h_u``, the same slack columns, the rate rows unchanged;
* the condensed variable bounds on ``u_tilde`` and ``s``, none on ``xi``.

Eliminating ``xi`` gives back the condensed QP exactly, with the same inequality multipliers.
So :class:`PIQPSparseSession` is a :class:`~hpea_analysis.control.qp.SolverSession` *of the
condensed problem*: it takes the condensed vectors, solves the sparse QP, and returns the
condensed answer ``[u_tilde, s]`` with the row and bound multipliers. The guard checks that
answer against the condensed problem with the same certificate as every other backend (bounds,
KKT residuals, duality gap): nothing about the sparse path is trusted that the dense path is
not. At setup the session checks that its matrices condense to the guard's Hessian and rows (a
wrong lift is refused at build time, never solved).

Costs that stay quadratic in ``N_p``: the condensed vectors (``M theta``) and the certificate
(dense ``H`` and ``G`` products); measured in ``hpea bench`` (``horizon``), small beside the
factorizations they replace.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp

from hpea_analysis.constants import FORMULATIONS
from hpea_analysis.control.qp import QPProblem, RawResult, SolverSettings

__all__ = ["FORMULATIONS", "KKT_SOLVERS", "SparseLift", "sparse_lift", "PIQPSparseSession",
           "sparse_session_factory", "LiftMismatchError"]

#: PIQP's sparse KKT solvers accepted by :class:`PIQPSparseSession`.
KKT_SOLVERS = ("sparse_ldlt", "sparse_multistage")
#: Relative agreement required between the lift's condensed Hessian and rows and the guard's
#: (round-off of the two constructions; a wrong lift differs at O(1)).
LIFT_RTOL = 1e-9

_EMPTY = np.zeros(0)


class LiftMismatchError(ValueError):
    """The sparse lift does not condense to the condensed problem it is meant to solve."""


@dataclass(frozen=True, eq=False)
class SparseLift:
    """The fixed sparse matrices of one MPC QP and the maps between the two variable sets.

    Attributes
    ----------
    P, A, G : scipy.sparse.csc_matrix
        Sparse Hessian (upper triangle), equalities, rows over ``w`` (module docstring).
    n_w, n_cond, m : int
        Sparse and condensed variable counts, rows.
    cond_idx : (n_cond,) ndarray of int
        Position in ``w`` of each condensed variable (``u_tilde`` then slacks).
    xl_w, xu_w : (n_w,) ndarray
        Template bounds over ``w`` (``-inf``/``inf`` on the states); the condensed bounds go
        into ``cond_idx``.
    AB : tuple of ndarray
        ``(A, B S)`` in the scaled states, for :meth:`condensed_products`.
    state_scale : (nx,) ndarray
        ``d``: the states in ``w`` are ``eta = xi / d`` (module docstring, "Scaling").
    N, nx, nu, n_s : int
    """

    P: sp.csc_matrix
    A: sp.csc_matrix
    G: sp.csc_matrix
    n_w: int
    n_cond: int
    m: int
    cond_idx: np.ndarray
    xl_w: np.ndarray
    xu_w: np.ndarray
    AB: tuple
    state_scale: np.ndarray
    N: int
    nx: int
    nu: int
    n_s: int

    def widen(self, v_cond: np.ndarray, fill: float) -> np.ndarray:
        """A condensed-variable vector placed into ``w`` (``fill`` on the states)."""
        out = np.full(self.n_w, fill)
        out[self.cond_idx] = v_cond
        return out

    def condensed_products(self, z: np.ndarray) -> tuple[float, np.ndarray]:
        """For a condensed vector ``z = [u_tilde, s]``: ``z^T H z`` and ``G z`` computed through
        the sparse matrices (``xi`` by simulating the input response), for the setup check."""
        A, BS = self.AB
        w = np.zeros(self.n_w)
        w[self.cond_idx] = z
        xi = np.zeros(self.nx)
        step = self.nu + self.nx
        for i in range(self.N):
            xi = A @ xi + BS @ z[i * self.nu:(i + 1) * self.nu]
            w[i * step + self.nu:(i + 1) * step] = xi
        Pw = self.P @ w + self.P.T @ w - self.P.diagonal() * w  # full P from its upper triangle
        return float(w @ Pw), self.G @ w


def sparse_lift(model, settings, q) -> SparseLift:
    """The sparse lift of the condensed QP ``q`` (:class:`~hpea_analysis.control.mpc.CondensedQP`
    built from ``model`` and MPC settings ``settings``; soft or hard, with or without rate rows).
    """
    A = np.asarray(model.A, float)
    B = np.asarray(model.B, float)
    C = np.asarray(model.C, float)
    N, nx, nu, n_s = int(q.N), A.shape[0], B.shape[1], int(q.n_s)
    sc = np.asarray(q.scale, float)
    BS = B * sc[None, :]
    # state scaling xi = d * eta (exact change of variables): d_j the largest response of state
    # j to a unit scaled input over the horizon, so every eta is O(1) like u_tilde
    resp = np.abs(q.Gam * np.tile(sc, N)[None, :]).reshape(N, nx, -1).max(axis=(0, 2))
    d = np.where(resp > 0.0, resp, 1.0)
    A = A * d[None, :] / d[:, None]
    BS = BS / d[:, None]
    C = C * d[None, :]
    step = nu + nx
    n_w = N * step + n_s
    u_pos = (np.arange(N)[:, None] * step + np.arange(nu)[None, :]).ravel()
    x_pos = (np.arange(N)[:, None] * step + nu + np.arange(nx)[None, :]).ravel()
    s_pos = N * step + np.arange(n_s)
    cond_idx = np.concatenate([u_pos, s_pos]).astype(np.int64)

    # Hessian: inputs (R1, R2 through the first difference D), states (C^T Q C), slacks
    S = np.tile(sc, N)
    R1b = sp.kron(sp.eye(N), sp.diags(np.asarray(settings.R1, float)))
    R2b = sp.kron(sp.eye(N), sp.diags(np.asarray(settings.R2, float)))
    D = sp.eye(N * nu) - sp.eye(N * nu, k=-nu)
    Huu = 2.0 * (sp.diags(S) @ (R1b + D.T @ R2b @ D) @ sp.diags(S))
    Hxx = 2.0 * sp.kron(sp.eye(N), sp.csr_matrix(C.T @ np.diag(np.asarray(settings.Q, float)) @ C))
    P = sp.lil_matrix((n_w, n_w))
    Huu, Hxx = Huu.tocoo(), Hxx.tocoo()
    P[u_pos[Huu.row], u_pos[Huu.col]] = Huu.data
    P[x_pos[Hxx.row], x_pos[Hxx.col]] = Hxx.data
    if n_s:
        Hs = q.H[q.n_u:, q.n_u:]
        P[np.ix_(s_pos, s_pos)] = Hs
    P = sp.triu(P.tocsc(), format="csc")

    # equalities xi_{i+1} - A xi_i - B S u_i = 0
    Aeq = sp.lil_matrix((N * nx, n_w))
    for i in range(N):
        r = slice(i * nx, (i + 1) * nx)
        Aeq[r, x_pos[i * nx:(i + 1) * nx]] = np.eye(nx)
        Aeq[r, u_pos[i * nu:(i + 1) * nu]] = -BS
        if i:
            Aeq[r, x_pos[(i - 1) * nx:i * nx]] = -A

    # rows: rate rows on the inputs as they are, state rows on xi, slack columns as they are
    m, r0 = q.m, q.n_rate_rows
    Gw = sp.lil_matrix((m, n_w))
    if r0:
        Gr = sp.coo_matrix(q.G[:r0, :q.n_u])
        Gw[Gr.row, u_pos[Gr.col]] = Gr.data
    if m > r0:
        rows = np.arange(r0, m)
        Gw[rows, x_pos[q.row_xi]] = q.row_weight * d[q.row_xi % nx]
        if n_s:
            Gs = sp.coo_matrix(q.G[r0:, q.n_u:])
            Gw[Gs.row + r0, s_pos[Gs.col]] = Gs.data
    xl_w = np.full(n_w, -np.inf)
    xu_w = np.full(n_w, np.inf)
    return SparseLift(P=P, A=Aeq.tocsc(), G=Gw.tocsc(), n_w=n_w, n_cond=q.n, m=m,
                      cond_idx=cond_idx, xl_w=xl_w, xu_w=xu_w, AB=(A, BS), state_scale=d, N=N, nx=nx, nu=nu,
                      n_s=n_s)


def check_lift(lift: SparseLift, problem: QPProblem, n_probe: int = 3, seed: int = 0) -> None:
    """Refuse a lift that does not condense to ``problem``: ``z^T H z`` and ``G z`` through the
    lift against the problem's dense ``P`` and ``G`` on a few fixed probe vectors.

    Raises
    ------
    LiftMismatchError
        Sizes differ, or a probe differs by more than :data:`LIFT_RTOL` (relative).
    """
    if problem.n != lift.n_cond or problem.m != lift.m or problem.p != 0:
        raise LiftMismatchError(
            f"sparse lift sizes (n {lift.n_cond}, m {lift.m}, p 0) differ from the problem's "
            f"(n {problem.n}, m {problem.m}, p {problem.p})")
    rng = np.random.default_rng(seed)
    for _ in range(n_probe):
        z = rng.standard_normal(lift.n_cond)
        quad, Gz = lift.condensed_products(z)
        ref_quad = float(z @ problem.P @ z)
        if not abs(quad - ref_quad) <= LIFT_RTOL * max(1.0, abs(ref_quad)):
            raise LiftMismatchError(f"sparse lift Hessian differs: z'Hz {quad!r} vs {ref_quad!r}")
        if lift.m:
            ref = problem.G @ z
            scale = max(1.0, float(np.abs(ref).max()))
            if not float(np.abs(Gz - ref).max()) <= LIFT_RTOL * scale:
                raise LiftMismatchError("sparse lift rows differ from the problem's G")


class PIQPSparseSession:
    """:class:`~hpea_analysis.control.qp.SolverSession` of a condensed MPC problem solved as its
    sparse lift by ``piqp.SparseSolver`` (module docstring).

    Parameters
    ----------
    lift : SparseLift
    settings : SolverSettings, optional
        PIQP settings (the controller's); PIQP's defaults when None.
    kkt_solver : {"sparse_ldlt", "sparse_multistage"}
        PIQP's sparse KKT solver (:data:`KKT_SOLVERS`).

    ``setup()`` checks the lift against the problem (:func:`check_lift`, once per session), then
    sets up PIQP; ``update()`` before a successful ``setup()`` raises (never reaches PIQP).
    Answers are returned in the condensed variables; ``y`` (no condensed equalities) is empty.
    """

    def __init__(self, lift: SparseLift, settings: SolverSettings | None = None,
                 kkt_solver: str = "sparse_ldlt"):
        import piqp

        if kkt_solver not in KKT_SOLVERS:
            raise ValueError(f"kkt_solver = {kkt_solver!r}: choose one of {KKT_SOLVERS}")
        self._piqp = piqp
        self.lift = lift
        self.settings = settings if isinstance(settings, SolverSettings) else SolverSettings()
        self.kkt_solver = kkt_solver
        self._solver = None
        self._checked = False
        self._b = np.zeros(lift.A.shape[0])

    def _new_solver(self):
        s = self._piqp.SparseSolver()
        for k, v in self.settings.items():
            if not hasattr(s.settings, k):
                raise ValueError(f"unknown PIQP setting {k!r}")
            setattr(s.settings, k, v)
        s.settings.kkt_solver = getattr(self._piqp.KKTSolver, self.kkt_solver)
        return s

    def setup(self, problem: QPProblem) -> None:
        L = self.lift
        if not self._checked:
            check_lift(L, problem)
            self._checked = True
        s = self._new_solver()
        self._solver = None
        has_G = L.m > 0
        s.setup(L.P, L.widen(problem.c, 0.0), L.A, self._b,
                L.G if has_G else None, problem.h_l if has_G else None,
                problem.h_u if has_G else None, L.widen(problem.x_l, -np.inf),
                L.widen(problem.x_u, np.inf))
        self._solver = s

    def update(self, **vectors: np.ndarray) -> None:
        if self._solver is None:
            raise RuntimeError("PIQPSparseSession.update() before a successful setup()")
        L = self.lift
        g = vectors.get
        c = g("c")
        xl, xu = g("x_l"), g("x_u")
        hl, hu = (g("h_l"), g("h_u")) if L.m else (None, None)
        if c is None and hl is None and hu is None and xl is None and xu is None:
            return
        self._solver.update(c=None if c is None else L.widen(c, 0.0), h_l=hl, h_u=hu,
                            x_l=None if xl is None else L.widen(xl, -np.inf),
                            x_u=None if xu is None else L.widen(xu, np.inf))

    def solve_with_settings(self, problem: QPProblem, overrides) -> RawResult:
        """Solve ``problem`` once on a separate solver with some settings changed (the guard's
        retry); this session's solver is left as it was."""
        tmp = PIQPSparseSession(self.lift, replace(self.settings, extra=self.settings.extra
                                                   + tuple(overrides), retry=None), self.kkt_solver)
        tmp._checked = True
        tmp.setup(problem)
        return tmp.solve()

    def solve(self) -> RawResult:
        if self._solver is None:
            raise RuntimeError("PIQPSparseSession.solve() before a successful setup()")
        st = self._solver.solve()
        r = self._solver.result
        idx = self.lift.cond_idx
        info = r.info
        timed = self.settings.compute_timings
        has_G = self.lift.m > 0
        return RawResult(
            status=st.name,
            x=np.ascontiguousarray(r.x[idx]),
            y=_EMPTY,
            z_l=r.z_l.copy() if has_G else _EMPTY,
            z_u=r.z_u.copy() if has_G else _EMPTY,
            z_bl=np.ascontiguousarray(r.z_bl[idx]), z_bu=np.ascontiguousarray(r.z_bu[idx]),
            iterations=info.iter,
            solve_time_s=info.solve_time if timed else math.nan,
            update_time_s=info.update_time if timed else math.nan,
            run_time_s=info.run_time if timed else math.nan,
            trusted=True,
        )


def sparse_session_factory(lift: SparseLift, kkt_solver: str = "sparse_ldlt"):
    """A ``session_factory`` (settings -> session) of the sparse formulation for ``GuardedQP``."""
    if kkt_solver not in KKT_SOLVERS:
        raise ValueError(f"kkt_solver = {kkt_solver!r}: choose one of {KKT_SOLVERS}")

    def factory(settings):
        return PIQPSparseSession(lift, settings, kkt_solver)
    return factory
