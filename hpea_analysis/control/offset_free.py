"""Offset-free MPC ("ofmpc"): MPC3 with integrating disturbances, a Kalman filter and targets.

Our own controller, not one of the paper's: registered beside the four
(:mod:`hpea_analysis.control.registry`) but not in :data:`~hpea_analysis.constants.CONTROLLER_NAMES`,
so the paper's Table 2 and the report's comparisons stay the paper's. It removes MPC3's offset
after a step (static friction) and its weak 4 Hz tracking (R1 on the absolute inputs) without
retuning: the augmented model, the observer, the targets and the measurements are in
docs/design.md, "The offset-free MPC".
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, fields, replace

import control
import numpy as np
import scipy.linalg as sla

from hpea_analysis.control import mpc as _mpc
from hpea_analysis.control.mpc import MPC, CondensedQP, MPCSettingsError, condense
from hpea_analysis.control.qp import GuardedQP, QPProblem
from hpea_analysis.control.settings import OFMPCSettings
from hpea_analysis.model.linear import LinearModel
from hpea_analysis.params import TABLE1, ParameterError, Params

__all__ = ["NAME", "LABEL", "STATE_NAMES", "MEASURED", "OffsetFreeMPC", "TargetQP", "augmented_model",
           "kalman_gain", "build_ofmpc"]

#: Registry name and the label tables and figures use (ours, apart from the paper's).
NAME = "ofmpc"
LABEL = "Offset-free MPC (ours)"
#: The augmented model's states and the measured outputs the filter uses.
STATE_NAMES = ("x_p", "v", "F_p", "d_v", "d_p")
MEASURED = ("x_p", "F_p")
_N_EST = len(STATE_NAMES)


def augmented_model(base: LinearModel) -> LinearModel:
    """MPC3's model ``base`` (states ``[x_p, v, F_p]``) with the disturbances ``d_v`` (added to
    the forces of the velocity row, as F_e enters it) and ``d_p`` (added to F_p,d in the lag
    row), both integrating (docs/design.md, "The offset-free MPC")."""
    if tuple(base.state_names) != ("x_p", "v", "F_p") or tuple(base.input_names) != ("F_pd", "F_e"):
        raise MPCSettingsError(f"offset-free MPC needs MPC3's model, got states {base.state_names}, "
                               f"inputs {base.input_names}")
    n = _N_EST
    A = np.zeros((n, n))
    A[:3, :3] = base.A
    A[:3, 3] = base.B[:, 1]  # d_v enters like F_e (the velocity row)
    A[:3, 4] = base.B[:, 0]  # d_p enters like F_p,d (the lag row)
    A[3, 3] = A[4, 4] = 1.0
    B = np.zeros((n, 2))
    B[:3] = base.B
    C = np.zeros((1, n))
    C[0, :3] = base.C[0]
    Ac = np.zeros((n, n))
    Ac[:3, :3] = base.Ac
    Ac[:3, 3] = base.Bc[:, 1]
    Ac[:3, 4] = base.Bc[:, 0]
    Bc = np.zeros((n, 2))
    Bc[:3] = base.Bc
    sys = control.ss(A, B, C, np.zeros((1, 2)), base.Ts, states=list(STATE_NAMES),
                     inputs=list(base.input_names), outputs=list(base.output_names), name=NAME)
    return LinearModel(NAME, sys, Ac, Bc, C.copy(), np.zeros((1, 2)), base.Ts, np.zeros(n),
                       np.asarray(base.u_op, float), np.zeros(n), STATE_NAMES,
                       tuple(base.input_names), tuple(base.output_names),
                       {"base": base.name, "disturbances": "d_v on the load force, d_p on F_p,d"})


def kalman_gain(A, C, W, V) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state Kalman filter gain of ``x+ = A x + w``, ``y = C x + v`` (cov ``W``, ``V``).

    Returns ``(M, P)``: ``P`` the a-priori error covariance, the stabilizing solution of the
    discrete algebraic Riccati equation
    ``P = A P A^T - A P C^T (C P C^T + V)^-1 C P A^T + W`` (``scipy.linalg.solve_discrete_are``
    on the dual pair), and ``M = P C^T (C P C^T + V)^-1`` the gain of the filtered estimate
    ``x(k|k) = x(k|k-1) + M (y(k) - C x(k|k-1))``.

    Raises
    ------
    MPCSettingsError
        No stabilizing solution (the disturbances not detectable, or a noise figure making
        the equation singular), or an estimator that is not stable.
    """
    A, C, W, V = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (A, C, W, V))
    try:
        P = sla.solve_discrete_are(A.T, C.T, W, V)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise MPCSettingsError(f"Kalman filter: no stabilizing Riccati solution ({exc})") from None
    P = 0.5 * (P + P.T)
    S = C @ P @ C.T + V
    M = sla.solve(S, C @ P, assume_a="pos").T
    rho = float(np.max(np.abs(np.linalg.eigvals((np.eye(A.shape[0]) - M @ C) @ A))))
    if not (np.all(np.isfinite(M)) and rho < 1.0):
        raise MPCSettingsError(f"Kalman filter: estimator not stable (spectral radius {rho:.6g})")
    return M, P


@dataclass(frozen=True, eq=False)
class TargetQP(CondensedQP):
    """MPC3's condensed QP on the augmented model with the input targets in ``theta``.

    ``theta = [x_est (n_est), U_s (N nu), r_stack (N ny), u_prev (nu)]``; ``nx`` is the length
    of the state part ``[x_est, U_s]`` (what :meth:`MPC.step` forms from the observation), ``Phi``,
    ``Gam``, ``W`` are the augmented model's predictions (``n_est`` states).
    """

    n_est: int = field(default=_N_EST)

    def predict(self, x, U) -> np.ndarray:
        """Predicted augmented states ``(N, n_est)`` from ``x`` (the estimate, or the whole
        state part of ``theta``) for inputs ``U`` ``(N, nu)``."""
        x = np.asarray(x, float)[:self.n_est]
        X = self.Phi @ x + self.Gam @ np.asarray(U, float).ravel() + self.W
        return X.reshape(self.N, self.n_est)


def _with_targets(q: CondensedQP, R1) -> TargetQP:
    """Insert the target columns ``-2 S R1_blk`` (the cross term of ``|U - U_s|_R1^2`` in
    scaled variables) after the state columns of ``F``, and zero columns in the row maps."""
    N, nu, ne = q.N, q.nu, q.nx
    S = np.tile(q.scale, N)
    Fus = np.zeros((q.n, N * nu))
    Fus[:q.n_u] = -2.0 * S[:, None] * np.kron(np.eye(N), np.diag(np.asarray(R1, float)))

    def ins(Mx, cols):
        return np.hstack([Mx[:, :ne], cols, Mx[:, ne:]])

    F = ins(q.F, Fus)
    Hl = ins(q.Hl, np.zeros((q.Hl.shape[0], N * nu)))
    Hu = ins(q.Hu, np.zeros((q.Hu.shape[0], N * nu)))
    M = np.ascontiguousarray(np.vstack([F, Hl, Hu]))
    return TargetQP(H=q.H, F=F, f0=q.f0, G=q.G, Hl=Hl, hl0=q.hl0, Hu=Hu, hu0=q.hu0, x_l=q.x_l,
                    x_u=q.x_u, scale=q.scale, Phi=q.Phi, Gam=q.Gam, W=q.W, N=N, nx=ne + N * nu,
                    nu=nu, ny=q.ny, slack_states=q.slack_states, n_rate_rows=q.n_rate_rows, M=M,
                    m0=q.m0, fixed_rows=q.fixed_rows, row_state=q.row_state, row_xi=q.row_xi,
                    row_weight=q.row_weight, n_est=ne)


def _pad(a, n: int) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64).ravel()
    if a.size >= n:
        return a[:n]
    if a.size == 0:
        raise ValueError("observation has an empty reference preview")
    return np.concatenate((a, np.full(n - a.size, a[-1])))


class OffsetFreeMPC(MPC):
    """The offset-free MPC (docs/design.md, "The offset-free MPC"); built by :func:`build_ofmpc`.

    An :class:`~hpea_analysis.control.mpc.MPC` whose model is MPC3's (``self.base_model``;
    ``self.model`` is the augmented one) and whose "state" read from an observation is the
    filter's estimate and the input targets (``qp.nx = 5 + 2 N_p`` entries of ``theta``).

    Attributes
    ----------
    user_settings : OFMPCSettings
    gain : (5, 2) ndarray
        The filter gain ``M`` (:func:`kalman_gain`); ``covariance`` its ``P``.
    observer_counters : dict
        Since the last reset: ``fused`` (measurements fused), ``not_fused`` (non-finite
        measurement: prediction only).
    """

    def __init__(self, params: Params = TABLE1, settings: OFMPCSettings | None = None,
                 session_factory=None, edit=None):
        us = OFMPCSettings() if settings is None else settings
        if not isinstance(us, OFMPCSettings):
            raise MPCSettingsError(f"{NAME}: settings must be OFMPCSettings, got {type(us).__name__}")
        self.user_settings = us
        self._xhat = None
        self._ready = False  # MPC.__init__ builds MPC3's parts first; replaced below
        self.observer_counters = {"fused": 0, "not_fused": 0}
        m3 = us.mpc3_settings()
        base = _mpc.model_for("mpc3", params, m3)
        s = _mpc.edited(_mpc.default_settings("mpc3", params, base, m3), edit)
        self._mpc3_settings = s
        s = replace(s, name=NAME)
        super().__init__(base, s, params, session_factory)  # MPC3's checks, maps and session
        self.base_model = base
        self.model = augmented_model(base)
        self._aug_settings = self._augmented_settings(s)
        q3 = self.qp
        self.qp = q = _with_targets(condense(self.model, self._aug_settings, soft=True), s.R1)
        if not (np.array_equal(q.H, q3.H) and np.array_equal(q.G, q3.G)):  # pragma: no cover
            raise MPCSettingsError(f"{NAME}: the augmented QP differs from MPC3's in H or G")
        c, hl, hu = q.vectors(np.zeros(q.n_theta))
        problem = QPProblem(P=q.H, c=c, G=q.G if q.m else None, h_l=hl if q.m else None,
                            h_u=hu if q.m else None, x_l=q.x_l, x_u=q.x_u)
        self.session = GuardedQP(problem, self.settings.solver, self._factory_for(q), s.tol, s.verify_kkt,
                                 s.resetup_after_failure, backend=s.backend)
        self._hard = None
        self._ready = True
        if q.slack_states:
            self.hard_qp()  # built now, so its setup never falls inside a timed sample
        self._x_op = np.zeros(q.nx)
        self._get_state = self._estimate
        # the filter
        A = self.model.A
        Cm = np.zeros((len(MEASURED), _N_EST))
        Cm[0, 0] = Cm[1, 2] = 1.0
        Wd = np.array([0.0, us.sigma_v, us.sigma_Fp, us.sigma_dv, us.sigma_dp]) ** 2
        Vd = np.array([us.sigma_x, us.sigma_F]) ** 2
        self.gain, self.covariance = kalman_gain(A, Cm, np.diag(Wd), np.diag(Vd))
        self._A, self._B, self._Cm = A, self.model.B, Cm
        # targets
        R1 = np.asarray(s.R1, float)
        self.split = float(R1[1] / (R1[0] + R1[1])) if R1.sum() > 0 else 0.5
        self._m_hat = m3.m_L_hat(params)
        self._c_hat = m3.C_v_hat(params)
        self._lam = 1.0 - us.kappa * us.Ts
        self._kts = us.kappa * us.Ts
        self._trajectory = us.target == "trajectory"
        self._ulo = np.asarray(s.u_min, float)
        self._uhi = np.asarray(s.u_max, float)
        self.reset()

    @staticmethod
    def _augmented_settings(s):
        """The MPC settings with the soft state bounds extended to the disturbance states
        (unbounded)."""
        if s.x_min is None:
            return s
        return replace(s, x_min=tuple(s.x_min) + (-math.inf,) * 2, x_max=tuple(s.x_max) + (math.inf,) * 2)

    def _condense_settings(self):
        # while MPC.__init__ builds MPC3's parts (not ready yet), MPC3's own settings
        return self._aug_settings if self._ready else self.settings

    def __reduce__(self):
        """Pickle as the recipe (plant, settings, MPC3's resolved settings, solver factory)."""
        return (_rebuild, (self.params, self.user_settings, self._mpc3_settings, self._session_factory))

    def reset(self, u_prev=None) -> None:
        """:meth:`MPC.reset` and the filter: the next sample starts the estimate afresh."""
        super().reset(u_prev)
        self._xhat = None
        self.observer_counters = {"fused": 0, "not_fused": 0}

    # ---------------------------------------------------------------- the estimate
    @property
    def estimate(self) -> np.ndarray | None:
        """The filter's last estimate ``[x_p, v, F_p, d_v, d_p]`` (None before the first sample)."""
        return None if self._xhat is None else self._xhat.copy()

    def _correct(self, obs, xhat, u_prev) -> tuple[np.ndarray, bool]:
        """The filtered estimate from the previous one (None: start at the measurement)."""
        y = np.array([float(obs.x_p), float(obs.F_p)])
        if xhat is None:
            pred = np.array([y[0], 0.0, y[1], 0.0, 0.0])
        else:
            pred = self._A @ xhat + self._B @ u_prev
        if not np.all(np.isfinite(y)):
            return pred, False
        return pred + self.gain @ (y - self._Cm @ pred), True

    def targets(self, obs, x_est) -> np.ndarray:
        """The input targets ``U_s`` ``(N nu)`` (model coordinates) for the reference preview of
        ``obs`` and the estimate ``x_est`` (docs/design.md, "Target calculation and cost")."""
        N = self.horizon
        dv, dp = float(x_est[3]), float(x_est[4])
        if self._trajectory:
            F = self._m_hat * _pad(obs.a_d, N + 1) + self._c_hat * _pad(obs.v_d, N + 1) - dv
        else:
            F = np.full(N + 1, -dv)
        if not np.all(np.isfinite(F)):  # a non-finite preview (or estimate) is not clipped into
            return np.full(N * 2, np.nan)  # a bound: the sample is a non-finite observation
        lo, hi = self._ulo, self._uhi
        Fe = np.clip((1.0 - self.split) * F, lo[1], hi[1])
        Fp = np.clip(F - Fe, lo[0], hi[0])
        Fe = np.clip(F - Fp, lo[1], hi[1])
        Fpd = np.clip((Fp[1:] - self._lam * Fp[:-1]) / self._kts - dp, lo[0], hi[0])
        return np.column_stack((Fpd, Fe[:-1])).ravel()

    def theta_state(self, obs, x_est) -> np.ndarray:
        """The state part of ``theta``: ``[x_est, U_s]`` (for :meth:`MPC.solve_qp`)."""
        x_est = np.asarray(x_est, dtype=float).ravel()
        if x_est.size != _N_EST:
            raise ValueError(f"x_est must have {_N_EST} entries, got {x_est.size}")
        return np.concatenate((x_est, self.targets(obs, x_est)))

    def _estimate(self, obs) -> np.ndarray:
        """The sample's state part of ``theta`` (called by :meth:`MPC.step`): the filter's
        update is committed here, before the QP; a non-finite measurement keeps the prediction
        and returns NaN (the sample is then MPC3's non-finite observation)."""
        xhat, fused = self._correct(obs, self._xhat, self._u_prev)
        if np.all(np.isfinite(xhat)):
            self._xhat = xhat
        if not fused:
            self.observer_counters["not_fused"] += 1
            return np.full(self.qp.nx, np.nan)
        self.observer_counters["fused"] += 1
        return self.theta_state(obs, xhat)

    def observation_to_state(self, obs) -> np.ndarray:
        """The state part of ``theta`` the filter would give for ``obs`` now (the estimate is
        not committed): ``[x_est, U_s]``."""
        xhat, _ = self._correct(obs, self._xhat, self._u_prev)
        return self.theta_state(obs, xhat)

    # ---------------------------------------------------------------- MPC3 parts on the new QP
    def hard_qp(self):
        """The QP with hard state rows (V9), on the augmented model with the targets."""
        if not self._ready:
            return super().hard_qp()
        if self._hard is None:
            s = self.settings
            q = _with_targets(condense(self.model, self._aug_settings, soft=False), s.R1)
            self._set_hard(q, *q.vectors(np.zeros(q.n_theta)))
        return self._hard

    def _bounded_states(self):
        s = self.settings
        if s.x_min is None:
            return []
        lo, hi = np.asarray(s.x_min, float), np.asarray(s.x_max, float)
        return [j for j in range(lo.size) if np.isfinite(lo[j]) or np.isfinite(hi[j])]

    def design_choices(self) -> list[dict]:
        """MPC3's choices and this controller's own (for the report)."""
        us = self.user_settings
        rows = super().design_choices()
        rows += [
            {"choice": "disturbance model", "value": "d_v on the load force, d_p on F_p,d, integrating",
             "why": "two integrating disturbances for the two measured outputs: zero offset at a steady state"},
            {"choice": "observer", "value": f"steady-state Kalman filter on x_p, F_p; sigma_x {us.sigma_x:g} m, "
                                            f"sigma_F {us.sigma_F:g} N, sigma_v {us.sigma_v:g} m/s, "
                                            f"sigma_Fp {us.sigma_Fp:g} N, sigma_dv {us.sigma_dv:g} N, "
                                            f"sigma_dp {us.sigma_dp:g} N",
             "why": "gain from the discrete Riccati equation (scipy); estimator spectral radius "
                    f"{float(np.max(np.abs(np.linalg.eigvals((np.eye(_N_EST) - self.gain @ self._Cm) @ self._A)))):.4f}"},
            {"choice": "target", "value": f"{us.target}; pneumatic share {self.split:.3g}",
             "why": "least |u_s|_R1 split; R1 weights the deviation from the target, so the paper's R1 "
                    "no longer trades tracking for force"},
        ]
        return rows


def _keep(resolved, _defaults):
    """An ``edit`` that gives back settings resolved before (a pickled controller's)."""
    return resolved


def _rebuild(params, settings, mpc3_settings, factory) -> OffsetFreeMPC:
    return OffsetFreeMPC(params, settings, factory, edit=functools.partial(_keep, mpc3_settings))


def build_ofmpc(params: Params = TABLE1, settings: OFMPCSettings | None = None, model=None,
                session_factory=None, edit=None, **changes) -> OffsetFreeMPC:
    """The offset-free MPC for plant ``params`` (registry factory of ``"ofmpc"``).

    Parameters
    ----------
    params : Params
    settings : OFMPCSettings, optional
        Default: MPC3's Table 1 tuning and the filter's default noise figures.
    model : None
        Not supported (the model is MPC3's, augmented); given, it is an error.
    session_factory : callable, optional
        Raw solver factory (fault doubles in tests), as for ``build_mpc``.
    edit : callable(MPCSettings) -> MPCSettings, optional
        A change of MPC3's resolved settings, as for ``build_mpc("mpc3", ..., edit=...)``
        (state and rate bounds, the solver's settings, ...).
    **changes
        Fields of the settings to change (``settings.replace(**changes)``), e.g. ``N_p=10``.
    """
    if model is not None:
        raise MPCSettingsError(f"{NAME}: a custom model cannot be given (it is MPC3's, augmented)")
    if changes:
        us = OFMPCSettings() if settings is None else settings
        unknown = sorted(set(changes) - {f.name for f in fields(OFMPCSettings)})
        if unknown or not isinstance(us, OFMPCSettings):
            raise MPCSettingsError(f"{NAME}: unknown setting(s) {unknown} of OFMPCSettings; the "
                                   "resolved MPC settings are changed through edit=" if unknown else
                                   f"{NAME}: settings must be OFMPCSettings, got {type(us).__name__}")
        try:
            settings = us.replace(**changes)
        except ParameterError as exc:
            raise MPCSettingsError(str(exc)) from None
    return OffsetFreeMPC(params, settings, session_factory, edit)


build_ofmpc.settings_class = OFMPCSettings
