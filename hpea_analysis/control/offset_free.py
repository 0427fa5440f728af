"""Offset-free MPC ("ofmpc"): MPC3 with integrating disturbances, a Kalman filter and targets.

Our own controller (issue 16 section 3), not one of the paper's: it is registered beside the
four (:mod:`hpea_analysis.control.registry`) but is not in
:data:`~hpea_analysis.constants.CONTROLLER_NAMES`, so the paper's Table 2 and the report's
comparisons stay the paper's.

What limits MPC3 (measured on the paper scenario, Table 1 tuning): after each step it settles
about 5 mm short (static friction F_sf = 18 N holds the load while MPC3's law, seeing a small
error, asks for less; nothing integrates the error), and in the 4 Hz segment it moves about
+/-3 mm for +/-20 mm, because R1 weights the *absolute* inputs: the 126 N of inertial force
that segment needs cost more than the tracking error. Both are fixed here without retuning:

Model (MPC3's (A7)-(A9) under Euler (13), augmented)
----------------------------------------------------
State ``[x_p, v, F_p, d_v, d_p]``, inputs ``[F_p,d, F_e]``, output ``x_p``::

    x_p+ = x_p + T_s v
    v+   = (1 - T_s C_v_hat/m_hat) v + (T_s/m_hat) (F_p + F_e + d_v)
    F_p+ = (1 - kappa T_s) F_p + kappa T_s (F_p,d + d_p)
    d_v+ = d_v,  d_p+ = d_p                       (integrating disturbances)

``d_v`` is every unmodelled force on the load (Coulomb and static friction, the friction and
mass mismatch of the model), ``d_p`` the offset of the delivered pneumatic force from F_p,d
(the inner PI loop (20)-(22) and the lag model (24)). Two disturbances for the two measured
outputs (position and F_p): with as many integrating disturbances as measured outputs and a
stable estimator, a closed-loop steady state has zero innovation, so the estimated and the
measured outputs agree (Pannocchia & Rawlings 2003, AIChE J. 49(2); Muske & Badgwell 2002).

Observer
--------
A steady-state Kalman filter in filtered form on the measurements ``y = [x_p, F_p]`` (F_p from
the measured pressures, eq. (3); the velocity is estimated, not read)::

    x_pred = A x_est(k-1) + B u(k-1)          (u(k-1): the input applied at the previous sample)
    x_est  = x_pred + M (y(k) - C_m x_pred)

``M = P C_m^T (C_m P C_m^T + V)^-1`` with ``P`` the a-priori covariance of the discrete
algebraic Riccati equation (:func:`kalman_gain`, scipy's ``solve_discrete_are``); ``W``, ``V``
from the settings' noise figures (:class:`~hpea_analysis.control.settings.OFMPCSettings`).
At the first sample after a reset the estimate starts at the measurement (``v = d = 0``). A
non-finite measurement is not fused: the estimate is the prediction, and the sample is the
same non-finite observation MPC3 reports (QP not solved, fallback, counted).

Target calculation and cost
---------------------------
MPC3's cost with R1 on the input's deviation from its target ``u_s`` instead of on the input::

    J = sum_i |y(k+i) - r(k+i)|_Q^2 + |u(k+i) - u_s(k+i)|_R1^2 + |u(k+i) - u(k+i-1)|_R2^2

The target is the model's steady input for the reference with the estimated disturbances
("trajectory", default: the total force ``F(j) = m_hat a_d(k+j) + C_v_hat v_d(k+j) - d_v`` of the
reference preview, whose v_d, a_d are exact for a planned trajectory and zero for a step)::

    F_p,s(j) = sigma F(j),  F_e,s(j) = F(j) - F_p,s(j)      sigma = R1_e / (R1_p + R1_e)
    F_p,d,s(j) = (F_p,s(j+1) - (1 - kappa T_s) F_p,s(j)) / (kappa T_s) - d_p   (lag (24) inverted)

``sigma`` is the split of least ``|u_s|_R1^2`` among the inputs giving the force (the target
problem of offset-free MPC in closed form); each component is clipped into the input bounds
(F_e,s first into +/-F_e_max with the remainder moved to the pneumatic side). "static" uses
``F(j) = -d_v`` (zero offset at rest only). At a constant reference with the disturbances
estimated, the input ``u_s`` at ``x_p = r`` makes every term of J zero, so that state is the
QP's answer and a closed-loop steady state has no offset (tests/test_offset_free.py runs it).

Measured (``hpea simulate --controller NAME --no-progress``, Table 1 plant and tuning)
-------------------------------------------------------------------------------------
* paper scenario: RMSE 5.40 mm against MPC3's 8.69 mm (-38 %); golden scenario 5.42 against
  7.52 mm (-28 %); median time per sample 0.096 / 0.103 ms (MPC3 0.058 / 0.060 ms); no solver
  failure, fallback or bound violation. Eight perturbed plants (``perturbed_params``, seed
  2026, the model at the nominal mass and friction): RMSE ratio to MPC3 0.55-0.76, median 0.66.
* a 20 mm step held 4 s: MPC3 stays 5.4 mm short (static friction). Here, with F_sf = 18 N,
  the integrating estimate pushes the stuck load through, it slips past the target and sticks
  again: stick-slip hunting between about -0.73 and +0.73 mm, a slip every ~0.75 s (mean |error|
  over the last 2 s 0.68 mm) -- the remaining limit (a friction model in the target would be
  the next step).
  Without Coulomb/static friction and with a constant unknown force of 8 N the mean error over
  the last second is 4 um (MPC3: 3.5 mm).
* the identified paper trajectory (``scenarios/paper_identified.toml``): 44.7 mm against
  MPC3's 43.4 mm. Its 4 Hz segment (123 mm at 4 Hz, several times the force the actuators
  have) saturates both and dominates the RMSE (78 against 76 mm there); every other segment
  is better here (1 Hz sine 2.4 against 8.2 mm).
* noise figures: ``sigma_dp`` 0.02 N (0.5 N left a 4 Hz limit cycle of the d_p estimate on the
  friction-free plant, +/-170 um); ``sigma_dv`` 3 N (paper scenario 0.3 N: 6.16 mm, 1 N: 5.64 mm,
  10 N: 5.30 mm).
* sensor noise (``hpea_analysis.study.noise``, seed 7; MPC3 reads the exact velocity, this
  controller estimates it from the noisy position): position 10 um + 5 um encoder + 500 Pa:
  RMSE 5.38 mm (MPC3 8.69), F_e total variation 133 N/s (noise-free 98; MPC3 37); 50 um +
  10 um + 2000 Pa: 5.34 mm, 362 N/s (MPC3 40). With ``sigma_x = 5e-5`` m the filter trusts the
  position less: noise-free 5.70 mm, under the two noises 5.70 / 5.66 mm at 95 / 144 N/s.
  The default (1e-5 m) is for the paper's exact measurements; noisy sensors want the larger.

QP, guard and counting
----------------------
The QP's variables, Hessian, bounds and rows are MPC3's (the targets and disturbances enter
only its linear term ``c = F theta + f0`` with ``theta = [x_est, U_s, r_stack, u_prev]``):
the same :class:`~hpea_analysis.control.qp.GuardedQP`, KKT certificate, fallbacks (shifted
plan, hold), counters and :class:`~hpea_analysis.control.base.Controller` protocol, since
:class:`OffsetFreeMPC` is an :class:`~hpea_analysis.control.mpc.MPC` whose sample runs
:meth:`MPC.step` unchanged. MPC3's options (``rate_bounds``, ``soft_state_bounds``, solver
settings) are accepted as overrides as for ``build_mpc("mpc3", ...)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import control
import numpy as np
import scipy.linalg as sla

from hpea_analysis.control import mpc as _mpc
from hpea_analysis.control.mpc import MPC, CondensedQP, MPCSettingsError, condense
from hpea_analysis.control.qp import GuardedQP, QPProblem
from hpea_analysis.control.settings import OFMPCSettings
from hpea_analysis.model.linear import LinearModel
from hpea_analysis.params import TABLE1, Params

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
    row), both integrating (module docstring)."""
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
    """The offset-free MPC (module docstring); built by :func:`build_ofmpc`.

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
                 session_factory=None, **overrides):
        us = OFMPCSettings() if settings is None else settings
        if not isinstance(us, OFMPCSettings):
            raise MPCSettingsError(f"{NAME}: settings must be OFMPCSettings, got {type(us).__name__}")
        self.user_settings = us
        self._overrides = dict(overrides)
        self._xhat = None
        self._ready = False  # MPC.__init__ builds MPC3's parts first; replaced below
        self.observer_counters = {"fused": 0, "not_fused": 0}
        m3 = us.mpc3_settings()
        base = _mpc.model_for("mpc3", params, m3)
        s = _mpc._apply_overrides(_mpc.default_settings("mpc3", params, base, m3), params, base,
                                  overrides, m3)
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
        """Pickle as the recipe (plant, settings, overrides, solver factory)."""
        return (_rebuild, (self.params, self.user_settings, self._overrides, self._session_factory))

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
        ``obs`` and the estimate ``x_est`` (module docstring, "Target calculation")."""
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


def _rebuild(params, settings, overrides, factory) -> OffsetFreeMPC:
    return OffsetFreeMPC(params, settings, factory, **overrides)


def build_ofmpc(params: Params = TABLE1, settings: OFMPCSettings | None = None, model=None,
                session_factory=None, **overrides) -> OffsetFreeMPC:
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
    **overrides
        ``build_mpc("mpc3", ...)``'s overrides (``soft_state_bounds``, ``rate_bounds``, solver
        settings, ...).
    """
    if model is not None:
        raise MPCSettingsError(f"{NAME}: a custom model cannot be given (it is MPC3's, augmented)")
    return OffsetFreeMPC(params, settings, session_factory, **overrides)


build_ofmpc.settings_class = OFMPCSettings
