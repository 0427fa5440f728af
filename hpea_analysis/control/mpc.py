"""One MPC over any discrete linear model, as a condensed QP solved by a guarded QP session.

:class:`MPC` makes everything once from a :class:`~hpea_analysis.model.linear.LinearModel`
(prediction matrices, Hessian, the maps from a sample's data to the QP vectors, the solver
session) and :class:`MPCSignals` (where the model's states are measured, what its outputs track,
what it commands); a sample is one matrix-vector product and one certified solve
(:class:`~hpea_analysis.control.qp.GuardedQP`, PIQP or DAQP, condensed or sparse). MPC1, MPC2
and MPC3 (Sections 3.1-3.3) are three models and settings of it (:func:`build_mpc`); a user's
model is built by :func:`linear_mpc`. A controller has one settings layer, its user settings
(``MPC2Settings``, read from TOML); :class:`MPCSettings` is what they resolve to, changed by an
explicit ``edit`` where an analysis needs what the user settings do not name. The QP's form and the choices where the paper is silent
(preview, bounds, soft state bounds and their exact hard stage, scaling, tolerances,
fallbacks, clipping) are in docs/design.md, "MPC1-3 as condensed QPs".
"""

from __future__ import annotations

import math
import operator
import time
from dataclasses import dataclass, field, fields, replace
from typing import Callable

import numba
import numpy as np
import scipy.linalg as sla

from hpea_analysis.model.linear import LinearModel
from hpea_analysis.params import TABLE1, ParameterError, Params
from hpea_analysis.control.base import (MPC_NAMES, FALLBACK_HOLD, FALLBACK_NONE, FALLBACK_SHIFT, KIND_INPUT, Command,
                                        CommandInfo, CommandSpace, ControllerStats, Observation)
from hpea_analysis.control.settings import SETTINGS_CLASSES, MPC2Settings, default_settings_for, model_for
from hpea_analysis.control.qp import (BACKENDS, STATUS_SOLVED, DAQPSettings, GuardedQP, QPDataError, QPProblem, QPSolution,
                 SolverSession, SolverSettings, VerifyTolerances)
from hpea_analysis.control.sparse import KKT_SOLVERS, FORMULATIONS, sparse_lift, sparse_session_factory
from hpea_analysis.tolerances import SLACK_TOL

__all__ = ["MPC_NAMES", "MPCSettingsError", "MPCSettings", "MPCSignals", "REFERENCE_PREVIEW",
           "CondensedQP", "UnconstrainedLaw", "MPCSolution", "MPC", "build_mpc", "linear_mpc",
           "paper_signals", "default_settings", "user_settings", "soft_state_bounds",
           "MPC1_SLACK_PENALTY", "MPC_SLACK_WEIGHT",
           "AUTO_SPARSE_FROM_N_P", "resolve_formulation"]


#: Linear penalty weight of the state-bound slacks (MPC1; MPC2/MPC3 with soft bounds) [J per
#: unit of normalized violation]; exactness (V9) rests on the hard stage, not on it.
MPC1_SLACK_PENALTY = 1e5
#: Quadratic slack weight [J per unit^2], inside MPC1's Hessian eigenvalue range.
MPC_SLACK_WEIGHT = 10.0

# The solver settings below and the measurements behind each: docs/design.md, "The solver
# settings of MPC1-3".
#: MPC1's one verified retry after PIQP's iteration limit.
RETRY_EPS = (("eps_abs", 1e-7), ("eps_rel", 1e-8))
#: PIQP's settings for MPC1 (Hessian condition number 5.3e9).
MPC1_SOLVER = SolverSettings(eps_abs=1e-10, eps_rel=1e-12, retry=RETRY_EPS)
#: MPC1 gets a fresh PIQP setup every sample (its answers after ``update()`` depend on history).
MPC1_SETUP_EACH_SAMPLE = True
#: PIQP's settings for MPC2/MPC3 (Hessian condition number 24), with one verified retry.
MPC23_SOLVER = SolverSettings(eps_abs=1e-10, eps_rel=1e-11, preconditioner_iter=0,
                              retry=(("preconditioner_iter", 10), ("eps_abs", 1e-8),
                                     ("eps_rel", 1e-9)))
#: MPC2/MPC3 with soft state bounds: preconditioned, cost scaling as the retry.
MPC23_SOFT_SOLVER = SolverSettings(retry=(("preconditioner_scale_cost", True),))
#: MPC2/MPC3 in the sparse formulation: :data:`MPC23_SOLVER` with PIQP's preconditioner on.
MPC23_SPARSE_SOLVER = replace(MPC23_SOLVER, preconditioner_iter=10)
#: Horizon from which ``formulation = "auto"`` takes the sparse form, per controller (the
#: condensed form's cost grows about as N_p^3, the sparse one's as N_p).
AUTO_SPARSE_FROM_N_P = {"mpc1": 16, "mpc2": 40, "mpc3": 80, "ofmpc": 80}

# MPC1-3's signals (paper_signals): the Observation attribute of each model state name, and
# what each output name tracks ("x_d" the preview, "P_mid" the constant params.P_mid)
_STATE_SOURCE = {"dP_A": "P_A", "dP_B": "P_B", "dx_p": "x_p", "dv": "v", "P_A": "P_A",
                 "P_B": "P_B", "x_p": "x_p", "v": "v", "F_p": "F_p"}
_OUTPUT_KIND = {"dx_p": "x_d", "x_p": "x_d", "dP_avg": "P_mid"}


class MPCSettingsError(ParameterError):
    """Invalid or conflicting MPC settings, detected when the controller is built."""


# ---------------------------------------------------------------------------- signals

#: The reference of an output that tracks the preview ``obs.x_d[1..N_p]`` (:class:`MPCSignals`).
REFERENCE_PREVIEW = "x_d"


@dataclass(frozen=True, eq=False)
class MPCSignals:
    """How a linear model meets the closed loop: what its states are measured from, what its
    outputs track and what it commands.

    Parameters
    ----------
    state_sources : tuple of str
        Per model state, in the model's order, the attribute of the observation it is measured
        from (any name: the loop may hand a plain object with the plant's own measured signals).
    references : tuple of (str or float)
        Per model output, in the model's order: :data:`REFERENCE_PREVIEW` (``"x_d"``) to track
        the reference preview, or a number, a constant absolute reference [output units].
    command_space : CommandSpace
        The command's kind and the bounds the plant accepts (and its rate bounds, if any). The
        settings' input (and rate) bounds must lie within them; :attr:`MPC.command_space`
        reports it.
    """

    state_sources: tuple
    references: tuple
    command_space: CommandSpace

    def __post_init__(self):
        src = tuple(self.state_sources)
        for a in src:
            if not (isinstance(a, str) and a):
                raise MPCSettingsError(f"state source {a!r}: must be an observation attribute name")
        refs = []
        for r in self.references:
            if isinstance(r, str):
                if r != REFERENCE_PREVIEW:
                    raise MPCSettingsError(f"reference {r!r}: expected {REFERENCE_PREVIEW!r} (the "
                                           "preview) or a constant number")
                refs.append(r)
            elif isinstance(r, (int, float, np.integer, np.floating)) and not isinstance(r, bool) \
                    and math.isfinite(r):
                refs.append(float(r))
            else:
                raise MPCSettingsError(f"reference {r!r}: expected {REFERENCE_PREVIEW!r} (the "
                                       "preview) or a finite number")
        if not isinstance(self.command_space, CommandSpace):
            raise MPCSettingsError(f"command_space must be a CommandSpace, got "
                                   f"{type(self.command_space).__name__}")
        object.__setattr__(self, "state_sources", src)
        object.__setattr__(self, "references", tuple(refs))

    @classmethod
    def for_model(cls, model: LinearModel, command_space: CommandSpace, references,
                  state_sources=None, who: str = "") -> "MPCSignals":
        """The signals of ``model`` from name mappings, put in the model's order.

        Parameters
        ----------
        model : LinearModel
        command_space : CommandSpace
        references : mapping of str to (str or float)
            Output name -> :data:`REFERENCE_PREVIEW` or a constant absolute reference; every
            output needs one.
        state_sources : mapping of str to str, optional
            State name -> observation attribute; default: each state is measured from the
            attribute of its own name.
        who : str
            The controller's name, for messages.

        Raises
        ------
        MPCSettingsError
            A state without a source, an output without a reference, or a name that is not
            one of the model's.
        """
        states, outputs = tuple(model.state_names), tuple(model.output_names)
        src = {s: s for s in states} if state_sources is None else dict(state_sources)
        refs = {} if references is None else dict(references)
        for what, given, names in (("state_sources", src, states), ("references", refs, outputs)):
            extra = [k for k in given if k not in names]
            if extra:
                raise MPCSettingsError(f"{who}: {what} names {extra}, not in the model's {names}")
        for n in states:
            if n not in src:
                raise MPCSettingsError(f"{who}: model state {n!r} has no measured source")
        for n in outputs:
            if n not in refs:
                raise MPCSettingsError(f"{who}: model output {n!r} has no reference")
        return cls(tuple(src[n] for n in states), tuple(refs[n] for n in outputs), command_space)


def paper_signals(name: str, params: Params, model: LinearModel, du_min=None,
                  du_max=None) -> MPCSignals:
    """The signals of MPC1/2/3 (and of the MPCs built on MPC3's model) for plant ``params``.

    States are read from :class:`~hpea_analysis.control.base.Observation` (MPC1's deviations
    (15a) from the absolute measurements, MPC3's ``F_p`` from eq. (3)); position outputs track
    the preview ``x_d``, MPC1's pressure output the constant ``P_mid`` (r2, Section 3.1). MPC1
    commands the valves and F_e, any other name the forces F_p,d and F_e with the rate bounds
    ``du_min``, ``du_max`` (19) when given.
    """
    if name == "mpc1":
        space = CommandSpace.valves(params)
    else:
        space = CommandSpace.force(params, du_min, du_max)
    sources = {s: _STATE_SOURCE[s] for s in model.state_names if s in _STATE_SOURCE}
    refs = {o: REFERENCE_PREVIEW if _OUTPUT_KIND[o] == "x_d" else params.P_mid
            for o in model.output_names if o in _OUTPUT_KIND}
    return MPCSignals.for_model(model, space, refs, sources, who=name)


# ---------------------------------------------------------------------------- settings

@dataclass(frozen=True)
class MPCSettings:
    """Everything that defines one MPC besides its linear model (absolute SI units).

    Parameters
    ----------
    name : str
        The controller's name: "mpc1", "mpc2", "mpc3" or a user's (:func:`linear_mpc`).
    N_p : int
        Prediction horizon [samples] (Table 1: 15).
    Q, R1, R2 : tuple of float
        Diagonals of the output, input and input-rate weights (Table 1, SI).
    u_min, u_max : tuple of float
        Hard input bounds, absolute (valves [0, 1]; F_e +/-F_e_max [N]; F_p,d [F_p_min, F_p_max] [N];
        within the command space of the MPC's :class:`MPCSignals`).
    du_min, du_max : tuple of float or None
        Hard rate bounds (19) per sample [input units]; None: no rate bounds.
    x_min, x_max : tuple of float or None
        Soft state bounds, absolute, in the model's state order (+/-inf: unbounded); None: none.
    slack_penalty, slack_weight : float
        Linear and quadratic weights of each slack (docs/design.md, "MPC1-3 as condensed QPs").
    input_scale : tuple of float
        QP variable = input / input_scale (docs/design.md, "MPC1-3 as condensed QPs": "Units and scaling").
    u_init : tuple of float
        Absolute input assumed applied before the first sample (must lie within the bounds).
    time_budget_s : float
        Per-sample wall-time budget [s].
    solver : SolverSettings or DAQPSettings
        Settings of the QP backend: PIQP's (:class:`SolverSettings`) or DAQP's
        (:class:`DAQPSettings`), matching ``backend``.
    tol : VerifyTolerances
        Acceptance tolerances of every QP answer.
    verify_kkt, resetup_after_failure : bool
        Passed to :class:`~hpea_analysis.control.qp.GuardedQP`.
    setup_each_sample : bool
        Give PIQP a fresh ``setup()`` every sample instead of ``update()``: each sample's
        answer is then a function of that sample's data alone. On for MPC1 (see
        :data:`MPC1_SETUP_EACH_SAMPLE`), off for MPC2/MPC3.
    backend : {"piqp", "daqp"}
        The QP solver behind the guard (:data:`hpea_analysis.constants.BACKENDS`; the user
        setting ``backend`` of ``MPC1Settings``/``MPC2Settings``/``MPC3Settings``).
    formulation : {"condensed", "sparse", "auto"}
        The QP's form (:mod:`hpea_analysis.control.sparse`): condensed (dense, the default at
        the paper's horizon), sparse (stage-wise, PIQP's sparse interface; backend "piqp"
        only) or auto (:func:`resolve_formulation`). Either form's answers pass the same guard
        on the same condensed problem.
    kkt_solver : {"sparse_ldlt", "sparse_multistage"}
        PIQP's KKT solver in the sparse form.
    allow_beyond_actuator : bool
        Accept input (and rate) bounds beyond the command space, i.e. what the actuators
        deliver (MPC1-3: valves [0, 1], |F_e| <= F_e_max, F_p,d in [F_p_min, F_p_max]). Off:
        such bounds conflict with the plant (it would clip the commands the QP planned with)
        and are rejected. For analysis only, e.g. V2 with every bound moved out of reach.
    """

    name: str
    N_p: int
    Q: tuple
    R1: tuple
    R2: tuple
    u_min: tuple
    u_max: tuple
    du_min: tuple | None
    du_max: tuple | None
    x_min: tuple | None
    x_max: tuple | None
    slack_penalty: float
    slack_weight: float
    input_scale: tuple
    u_init: tuple
    time_budget_s: float
    solver: SolverSettings = field(default_factory=SolverSettings)
    tol: VerifyTolerances = field(default_factory=VerifyTolerances)
    verify_kkt: bool = True
    resetup_after_failure: bool = True
    allow_beyond_actuator: bool = False
    setup_each_sample: bool = False
    backend: str = "piqp"
    formulation: str = "condensed"
    kkt_solver: str = "sparse_ldlt"

    def to_json(self) -> dict:
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, (SolverSettings, DAQPSettings)):
                v = dict(v.items())
            elif isinstance(v, VerifyTolerances):
                v = {"bound": v.bound, "kkt": v.kkt}
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    def replace(self, **changes) -> "MPCSettings":
        """Copy with fields changed; sequences become tuples of floats. Validated when the MPC
        is built (:func:`build_mpc`'s ``edit``, :class:`MPC`), not here."""
        return replace(self, **{k: _floats(v) for k, v in changes.items()})

    def with_solver(self, **changes) -> "MPCSettings":
        """Copy with fields of the backend's solver settings changed (PIQP's
        :class:`SolverSettings` or DAQP's :class:`DAQPSettings`, by their names)."""
        cls = type(self.solver)
        unknown = sorted(set(changes) - {f.name for f in fields(cls)})
        if unknown:
            raise MPCSettingsError(f"{self.name}: {cls.__name__} (backend {self.backend!r}) has no "
                                   f"setting(s) {unknown}")
        try:
            return replace(self, solver=replace(self.solver, **changes))
        except ValueError as exc:
            raise MPCSettingsError(f"{self.name}: {exc}") from None

    def with_tolerances(self, bound: float | None = None, kkt: float | None = None) -> "MPCSettings":
        """Copy with the guard's acceptance tolerances changed (:class:`VerifyTolerances`)."""
        try:
            tol = VerifyTolerances(bound=self.tol.bound if bound is None else bound,
                                   kkt=self.tol.kkt if kkt is None else kkt)
        except ValueError as exc:
            raise MPCSettingsError(f"{self.name}: {exc}") from None
        return replace(self, tol=tol)

    def with_state_bounds(self, params: Params, state_names) -> "MPCSettings":
        """Copy with soft state bounds at the plant's absolute limits (pressures in [P_atm, P_s],
        the stroke, the pneumatic force range) where none are set. On PIQP, MPC2/MPC3 with soft
        bounds take :data:`MPC23_SOFT_SOLVER`."""
        s = self
        if s.x_min is None or s.x_max is None:
            lo, hi = _state_bounds_abs(params, state_names)
            s = replace(s, x_min=s.x_min or lo, x_max=s.x_max or hi)
        if s.name != "mpc1" and s.backend == "piqp":
            s = replace(s, solver=MPC23_SOFT_SOLVER)
        return s

    def without_state_bounds(self) -> "MPCSettings":
        """Copy with no state bounds."""
        return replace(self, x_min=None, x_max=None)

    def with_rate_bounds(self, du_min=None, du_max=None) -> "MPCSettings":
        """Copy with hard rate bounds (19): the given ones; with none given, those set or else
        Table 1's (:class:`MPC2Settings`)."""
        if du_min is None and du_max is None:
            if self.du_min is not None and self.du_max is not None:
                return self
            du_min, du_max = MPC2Settings().du_min, MPC2Settings().du_max
        return replace(self, du_min=_floats(du_min), du_max=_floats(du_max))

    def without_rate_bounds(self) -> "MPCSettings":
        """Copy with no rate bounds."""
        return replace(self, du_min=None, du_max=None)


def _state_bounds_abs(p: Params, state_names) -> tuple[tuple, tuple]:
    lo, hi = [], []
    for s in state_names:
        src = _STATE_SOURCE.get(s)
        if src in ("P_A", "P_B"):
            lo.append(p.P_atm), hi.append(p.P_s)
        elif src == "x_p":
            lo.append(-p.L_S / 2), hi.append(p.L_S / 2)
        elif src == "F_p":
            lo.append(p.F_p_min), hi.append(p.F_p_max)
        else:
            lo.append(-math.inf), hi.append(math.inf)
    return tuple(lo), tuple(hi)


def default_settings(name: str, params: Params = TABLE1, model: LinearModel | None = None,
                     settings=None) -> MPCSettings:
    """The full settings of ``name`` from its user settings (``MPC1Settings``/``MPC2Settings``/
    ``MPC3Settings``, Table 1 by default) and our documented choices."""
    if name not in MPC_NAMES:
        raise MPCSettingsError(f"unknown MPC {name!r}; expected one of {list(MPC_NAMES)}")
    p = params
    cs = default_settings_for(name) if settings is None else settings
    model = model_for(name, p, cs) if model is None else model
    Fe = p.F_e_max
    if name == "mpc1":
        u_min, u_max = (0.0, 0.0, 0.0, 0.0, -Fe), (1.0, 1.0, 1.0, 1.0, Fe)
        scale = (1.0, 1.0, 1.0, 1.0, Fe)
        Q, R1, R2 = cs.Q, cs.R1, cs.R2
        du = (None, None)
        xb = _state_bounds_abs(p, model.state_names)
        penalty = MPC1_SLACK_PENALTY
    else:
        u_min, u_max = (p.F_p_min, -Fe), (p.F_p_max, Fe)
        scale = (max(abs(p.F_p_min), abs(p.F_p_max)), Fe)
        if name == "mpc2":
            Q, R1, R2 = cs.Q, cs.R1, cs.R2
            du = (cs.du_min, cs.du_max)
        else:
            Q, R1, R2 = cs.Q, cs.R1, cs.R2
            du = (None, None)
        xb = (None, None)
        penalty = MPC1_SLACK_PENALTY
    u_init = tuple(float(np.clip(0.0, a, b)) for a, b in zip(u_min, u_max))
    solver = MPC1_SOLVER if name == "mpc1" else MPC23_SOLVER
    if cs.backend == "daqp":
        solver = DAQPSettings()
    return MPCSettings(name=name, N_p=cs.N_p, Q=tuple(Q), R1=tuple(R1), R2=tuple(R2),
                       u_min=tuple(u_min), u_max=tuple(u_max), du_min=du[0], du_max=du[1],
                       x_min=xb[0], x_max=xb[1], slack_penalty=penalty,
                       slack_weight=MPC_SLACK_WEIGHT, input_scale=tuple(scale), u_init=u_init,
                       time_budget_s=0.5 * model.Ts, solver=solver,
                       setup_each_sample=MPC1_SETUP_EACH_SAMPLE if name == "mpc1" else False,
                       backend=cs.backend, formulation=cs.formulation)


def _arr(name, v, n, allow_inf=False) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise MPCSettingsError(f"{name} = {v!r}: expected {n} numbers") from None
    if a.shape != (n,):
        raise MPCSettingsError(f"{name} = {np.atleast_1d(a).tolist()!r}: expected {n} numbers")
    if np.isnan(a).any() or (not allow_inf and not np.all(np.isfinite(a))):
        raise MPCSettingsError(f"{name} = {a.tolist()!r}: must be finite")
    return a


def _validate(s: MPCSettings, model: LinearModel) -> None:
    nx, nu, ny = model.A.shape[0], model.B.shape[1], model.C.shape[0]
    want = {"piqp": SolverSettings, "daqp": DAQPSettings}.get(s.backend)
    if want is None:
        raise MPCSettingsError(f"backend = {s.backend!r}: must be one of {list(BACKENDS)}")
    if not isinstance(s.solver, want):
        raise MPCSettingsError(f"backend {s.backend!r} needs solver settings {want.__name__}, "
                               f"got {type(s.solver).__name__}")
    if not isinstance(s.N_p, (int, np.integer)) or isinstance(s.N_p, bool) or s.N_p < 1:
        raise MPCSettingsError(f"N_p = {s.N_p!r}: must be a positive integer")
    if s.formulation not in FORMULATIONS:
        raise MPCSettingsError(f"formulation = {s.formulation!r}: must be one of {list(FORMULATIONS)}")
    if s.kkt_solver not in KKT_SOLVERS:
        raise MPCSettingsError(f"kkt_solver = {s.kkt_solver!r}: must be one of {list(KKT_SOLVERS)}")
    if s.formulation == "sparse" and s.backend != "piqp":
        raise MPCSettingsError(f"formulation = 'sparse' needs backend 'piqp' (DAQP is a dense "
                               f"solver), got backend {s.backend!r}")
    for name, v, n in (("Q", s.Q, ny), ("R1", s.R1, nu), ("R2", s.R2, nu)):
        a = _arr(name, v, n)
        if (a < 0).any():
            raise MPCSettingsError(f"{name} = {a.tolist()!r}: weights must be >= 0")
    lo, hi = _arr("u_min", s.u_min, nu), _arr("u_max", s.u_max, nu)
    if not np.all(lo < hi):
        raise MPCSettingsError(f"u_min = {lo.tolist()!r} must be < u_max = {hi.tolist()!r}")
    sc = _arr("input_scale", s.input_scale, nu)
    if not np.all(sc > 0):
        raise MPCSettingsError(f"input_scale = {sc.tolist()!r}: must be > 0")
    ui = _arr("u_init", s.u_init, nu)
    if np.any(ui < lo) or np.any(ui > hi):
        raise MPCSettingsError(
            f"u_init = {ui.tolist()!r} lies outside [u_min, u_max] = [{lo.tolist()!r}, {hi.tolist()!r}]"
            "; with hard rate bounds the first QP would be infeasible, and a hold fallback "
            "would leave the bounds")
    if (s.du_min is None) != (s.du_max is None):
        raise MPCSettingsError("du_min and du_max must be given together")
    if s.du_min is not None:
        dl, dh = _arr("du_min", s.du_min, nu), _arr("du_max", s.du_max, nu)
        if not np.all((dl < 0) & (dh > 0)):
            raise MPCSettingsError(
                f"du_min = {dl.tolist()!r}, du_max = {dh.tolist()!r}: need du_min < 0 < du_max "
                "(holding the input must be feasible, or the QP can be infeasible)")
    if (s.x_min is None) != (s.x_max is None):
        raise MPCSettingsError("x_min and x_max must be given together")
    if s.x_min is not None:
        xl, xh = _arr("x_min", s.x_min, nx, True), _arr("x_max", s.x_max, nx, True)
        if not np.all(xl < xh):
            raise MPCSettingsError(f"x_min = {xl.tolist()!r} must be < x_max = {xh.tolist()!r}")
        if np.isposinf(xl).any() or np.isneginf(xh).any():
            raise MPCSettingsError("x_min cannot be +inf, x_max cannot be -inf")
    for name in ("slack_penalty", "slack_weight", "time_budget_s"):
        v = getattr(s, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise MPCSettingsError(f"{name} = {v!r}: must be finite and > 0")


def _beyond(lo, hi, alo, ahi) -> int:
    """Index of the first component of ``[lo, hi]`` beyond ``[alo, ahi]`` (round-off allowed),
    or -1."""
    lo, hi, alo, ahi = (np.asarray(a, float) for a in (lo, hi, alo, ahi))
    slack = 1e-12 * np.maximum(1.0, np.abs(ahi - alo))
    bad = (lo < alo - slack) | (hi > ahi + slack)
    return int(np.flatnonzero(bad)[0]) if bad.any() else -1


def _check_signals(s: MPCSettings, signals: MPCSignals, model: LinearModel) -> None:
    """``signals`` fit ``model``, and the settings' input and rate bounds lie within the
    command space (beyond it the plant would clip the commands the QP planned with)."""
    if not isinstance(signals, MPCSignals):
        raise MPCSettingsError(f"{s.name}: signals must be MPCSignals, got {type(signals).__name__}")
    cs = signals.command_space
    for what, n, names in (("state sources", len(signals.state_sources), model.state_names),
                           ("references", len(signals.references), model.output_names),
                           ("command components", cs.size, model.input_names)):
        if n != len(names):
            raise MPCSettingsError(f"{s.name}: {n} {what} for the model's {len(names)} {list(names)}")
    if s.allow_beyond_actuator:
        return
    # tolist(): plain floats in the messages, "[-5.0, 5.0]"
    lo, hi, alo, ahi = (np.asarray(a, float).tolist() for a in (s.u_min, s.u_max, cs.lower, cs.upper))
    i = _beyond(lo, hi, alo, ahi)
    if i >= 0:
        raise MPCSettingsError(
            f"input bound of {model.input_names[i]} [{lo[i]!r}, {hi[i]!r}] goes beyond what the "
            f"actuator delivers [{alo[i]!r}, {ahi[i]!r}]: the plant would clip the planned "
            "commands (allow_beyond_actuator=True for analysis only)")
    if not cs.has_rate_bounds:
        return
    if s.du_min is None:
        raise MPCSettingsError(f"{s.name}: the command space has rate bounds {cs.rate_lower.tolist()}"
                               f" .. {cs.rate_upper.tolist()}; give du_min, du_max within them")
    lo, hi, alo, ahi = (np.asarray(a, float).tolist() for a in (s.du_min, s.du_max, cs.rate_lower,
                                                                cs.rate_upper))
    i = _beyond(lo, hi, alo, ahi)
    if i >= 0:
        raise MPCSettingsError(
            f"rate bound of {model.input_names[i]} [{lo[i]!r}, {hi[i]!r}] goes beyond the command "
            f"space's [{alo[i]!r}, {ahi[i]!r}]: the MPC would plan moves the plant does not allow "
            "(allow_beyond_actuator=True for analysis only)")


# ---------------------------------------------------------------------------- condensing

def prediction_matrices(A, B, w, N: int):
    """Stacked predictions ``X = Phi x0 + Gamma U + W`` for ``x(k+1..k+N)``.

    ``U = [u(k), ..., u(k+N-1)]``; ``W`` is the response to the constant affine term ``w``.
    """
    nx, nu = B.shape
    Phi = np.zeros((N * nx, nx))
    Gam = np.zeros((N * nx, N * nu))
    W = np.zeros(N * nx)
    Ak = np.eye(nx)
    AkB = [B]  # A^j B
    for j in range(1, N):
        AkB.append(A @ AkB[-1])
    wsum = np.zeros(nx)
    for i in range(N):
        Ak = A @ Ak
        Phi[i * nx:(i + 1) * nx] = Ak
        wsum = A @ wsum + w if i else w.copy()
        W[i * nx:(i + 1) * nx] = wsum
        for j in range(i + 1):
            Gam[i * nx:(i + 1) * nx, j * nu:(j + 1) * nu] = AkB[i - j]
    return Phi, Gam, W


@dataclass(frozen=True, eq=False)
class CondensedQP:
    """The condensed QP of one MPC, built once (docs/design.md, "MPC1-3 as condensed QPs", for the formulas).

    Attributes
    ----------
    H : (n, n) ndarray
        Hessian over ``z = [u_tilde, s]``; ``H_uu = H[:n_u, :n_u]`` is the input block.
    F, f0 : (n, n_theta), (n,) ndarray
        Linear term ``c = F theta + f0``.
    G : (m, n) ndarray
        Constraint rows: rate rows (19) first, then soft state rows (upper, lower per state
        and step).
    Hl, hl0, Hu, hu0 : ndarray
        Row bounds ``h_l = Hl theta + hl0``, ``h_u = Hu theta + hu0`` (infinite entries of
        ``hl0``/``hu0`` mark one-sided rows; their ``Hl``/``Hu`` rows are zero).
    x_l, x_u : (n,) ndarray
        Variable bounds (inputs scaled; slacks in [0, inf)).
    scale : (nu,) ndarray
        Input scale: model input ``u = scale * u_tilde``.
    Phi, Gam, W : ndarray
        Predictions (:func:`prediction_matrices`) in model coordinates, unscaled inputs.
    N, nx, nu, ny, n_u, n_s : int
        Horizon, model sizes, number of input variables ``N nu``, number of slacks.
    slack_states : tuple of int
        Model state index of each slack.
    n_rate_rows : int
        Number of rate rows at the top of ``G``.
    fixed_rows : (k,) ndarray of int
        State rows no input of the horizon influences (their input part of ``G`` is exactly
        zero: ``x_p(k+1) = x_p(k) + T_s v(k)`` under Euler (13)). Their value is data, not a
        decision: a violated one is made inactive (:func:`_clamp_fixed`), counted, and never
        forces a slack (docs/design.md, "Predetermined state rows").
    row_state : (m - n_rate_rows,) ndarray of int
        Bounded-state index (position in ``slack_states`` order) of each state row.
    row_xi, row_weight : (m - n_rate_rows,) ndarray
        Each state row's entry of the stacked prediction ``x(k+1..k+N)`` (``i nx + j``) and its
        normalizing weight: the row's input part is ``row_weight * (Gam S)[row_xi]``. The sparse
        formulation (:mod:`hpea_analysis.control.sparse`) puts the same rows on the predicted
        states.
    """

    H: np.ndarray
    F: np.ndarray
    f0: np.ndarray
    G: np.ndarray
    Hl: np.ndarray
    hl0: np.ndarray
    Hu: np.ndarray
    hu0: np.ndarray
    x_l: np.ndarray
    x_u: np.ndarray
    scale: np.ndarray
    Phi: np.ndarray
    Gam: np.ndarray
    W: np.ndarray
    N: int
    nx: int
    nu: int
    ny: int
    slack_states: tuple
    n_rate_rows: int
    M: np.ndarray = field(repr=False, default=None)  # [F; Hl; Hu] stacked
    m0: np.ndarray = field(repr=False, default=None)
    fixed_rows: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, np.int64))
    row_state: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, np.int64))
    row_xi: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, np.int64))
    row_weight: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))

    @property
    def n(self) -> int:
        return self.H.shape[0]

    @property
    def m(self) -> int:
        return self.G.shape[0]

    @property
    def n_u(self) -> int:
        return self.N * self.nu

    @property
    def n_s(self) -> int:
        return len(self.slack_states)

    @property
    def n_theta(self) -> int:
        return self.nx + self.N * self.ny + self.nu

    @property
    def H_uu(self) -> np.ndarray:
        return self.H[:self.n_u, :self.n_u]

    def theta(self, x, r_stack, u_prev) -> np.ndarray:
        """``theta = [x, r_stack, u_prev]`` (model coordinates); sizes checked."""
        x, r, u = (np.asarray(a, dtype=np.float64).ravel() for a in (x, r_stack, u_prev))
        if x.size != self.nx or r.size != self.N * self.ny or u.size != self.nu:
            raise ValueError(f"theta parts have sizes {x.size}, {r.size}, {u.size}; expected "
                             f"x {self.nx}, r_stack {self.N * self.ny}, u_prev {self.nu}")
        th = np.empty(self.n_theta)
        th[:self.nx] = x
        th[self.nx:self.nx + r.size] = r
        th[self.nx + r.size:] = u
        return th

    def stacked_vectors(self, theta: np.ndarray) -> np.ndarray:
        """``[c, h_l, h_u]`` for one sample as one new array (all NaN when ``theta`` is not
        finite: such data must not, and then cannot, pass the guard)."""
        out = np.empty(self.M.shape[0])
        if not _qp_vectors(self.M, self.m0, np.ascontiguousarray(theta, dtype=np.float64), out):
            out[:] = np.nan
        else:
            _clamp_fixed(out, self.n, self.m, self.fixed_rows)
        return out

    def vectors(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(c, h_l, h_u)`` for one sample (views of :meth:`stacked_vectors`)."""
        out = self.stacked_vectors(theta)
        n, m = self.n, self.m
        return out[:n], out[n:n + m], out[n + m:]

    def inputs(self, z) -> np.ndarray:
        """Model-coordinate input plan ``(N, nu)`` from a QP answer ``z``."""
        return (np.asarray(z)[:self.n_u].reshape(self.N, self.nu)) * self.scale

    def slacks(self, z) -> np.ndarray:
        return np.asarray(z)[self.n_u:]

    def state_row_excess(self, z, h_l, h_u, n_states: int) -> np.ndarray:
        """Per bounded state, the largest excess of the inputs ``z[:n_u]`` beyond its state
        rows (fractions of the state's range, slack columns ignored): the slack the plan
        needs. 0 where every row holds."""
        r0 = self.n_rate_rows
        g = self.G[r0:, :self.n_u] @ np.asarray(z, float)[:self.n_u]
        ex = np.maximum(np.maximum(g - h_u[r0:], h_l[r0:] - g), 0.0)
        out = np.zeros(n_states)
        np.maximum.at(out, self.row_state, ex)
        return out

    def predict(self, x, U) -> np.ndarray:
        """Predicted model states ``x(k+1..k+N)`` as ``(N, nx)`` for inputs ``U`` ``(N, nu)``."""
        X = self.Phi @ np.asarray(x, float) + self.Gam @ np.asarray(U, float).ravel() + self.W
        return X.reshape(self.N, self.nx)


def condense(model: LinearModel, s: MPCSettings, soft: bool = True) -> CondensedQP:
    """Build the condensed QP of (17)/(19) for ``model`` and settings ``s``.

    ``soft=False`` keeps the state rows hard (no slack variables): the reference problem of
    the exact-penalty check (V9).
    """
    A, B, C = model.A, model.B, model.C
    nx, nu, ny, N = A.shape[0], B.shape[1], C.shape[0], int(s.N_p)
    Phi, Gam, W = prediction_matrices(A, B, np.asarray(model.affine, float), N)
    sc = np.asarray(s.input_scale, float)
    S = np.tile(sc, N)  # diagonal of kron(I_N, diag(scale))
    Cb = np.kron(np.eye(N), C)
    Qb = np.kron(np.eye(N), np.diag(s.Q))
    R1b = np.kron(np.eye(N), np.diag(s.R1))
    R2b = np.kron(np.eye(N), np.diag(s.R2))
    Dm = np.eye(N * nu) - np.eye(N * nu, k=-nu)
    E = np.zeros((N * nu, nu))
    E[:nu] = np.eye(nu)
    CG = Cb @ Gam  # (N ny, N nu)
    GtQ = CG.T @ Qb
    Huu = 2.0 * (GtQ @ CG + R1b + Dm.T @ R2b @ Dm)
    Huu = S[:, None] * Huu * S[None, :]
    Huu = 0.5 * (Huu + Huu.T)
    n_theta = nx + N * ny + nu
    Fu = np.zeros((N * nu, n_theta))
    Fu[:, :nx] = 2.0 * GtQ @ Cb @ Phi
    Fu[:, nx:nx + N * ny] = -2.0 * GtQ
    Fu[:, nx + N * ny:] = -2.0 * Dm.T @ R2b @ E
    Fu = S[:, None] * Fu
    f0u = S * (2.0 * GtQ @ (Cb @ W))

    x_op, u_op = np.asarray(model.x_op, float), np.asarray(model.u_op, float)
    ul = (np.asarray(s.u_min, float) - u_op) / sc
    uh = (np.asarray(s.u_max, float) - u_op) / sc

    # rows: rate (19) in scaled variables: D u_tilde in [du/scale + E u_prev/scale]
    G_rows, Hl_rows, hl_rows, Hu_rows, hu_rows = [], [], [], [], []
    n_rate = 0
    if s.du_min is not None:
        n_rate = N * nu
        Gr = Dm.copy()
        Ht = np.zeros((n_rate, n_theta))
        Ht[:nu, nx + N * ny:] = np.diag(1.0 / sc)
        G_rows.append(Gr)
        Hl_rows.append(Ht)
        Hu_rows.append(Ht.copy())
        hl_rows.append(np.tile(np.asarray(s.du_min, float) / sc, N))
        hu_rows.append(np.tile(np.asarray(s.du_max, float) / sc, N))
    # soft (or hard) state rows
    slack_states = []
    state_G, state_Hl, state_hl, state_Hu, state_hu, state_slack_cols = [], [], [], [], [], []
    state_xi, state_w = [], []
    if s.x_min is not None:
        xl_m = np.asarray(s.x_min, float) - x_op
        xh_m = np.asarray(s.x_max, float) - x_op
        bounded = [j for j in range(nx) if np.isfinite(xl_m[j]) or np.isfinite(xh_m[j])]
        slack_states = bounded
        GamS = Gam * S[None, :]
        for i in range(N):
            for g, j in enumerate(bounded):
                row = i * nx + j
                rng = xh_m[j] - xl_m[j]
                wgt = 1.0 / rng if np.isfinite(rng) else 1.0 / max(1.0, abs(xl_m[j]) if np.isfinite(xl_m[j]) else abs(xh_m[j]))
                base = np.zeros(n_theta)
                base[:nx] = -wgt * Phi[row]
                if np.isfinite(xh_m[j]):  # w x <= w x_max (+ s)
                    state_G.append(wgt * GamS[row]); state_slack_cols.append((g, -1.0))
                    state_xi.append(row); state_w.append(wgt)
                    state_Hl.append(np.zeros(n_theta)); state_hl.append(-np.inf)
                    state_Hu.append(base.copy()); state_hu.append(wgt * (xh_m[j] - W[row]))
                if np.isfinite(xl_m[j]):  # w x >= w x_min (- s)
                    state_G.append(wgt * GamS[row]); state_slack_cols.append((g, +1.0))
                    state_xi.append(row); state_w.append(wgt)
                    state_Hl.append(base.copy()); state_hl.append(wgt * (xl_m[j] - W[row]))
                    state_Hu.append(np.zeros(n_theta)); state_hu.append(np.inf)
    n_s = len(slack_states) if soft else 0
    n = N * nu + n_s
    H = np.zeros((n, n))
    H[:N * nu, :N * nu] = Huu
    if n_s:
        H[N * nu:, N * nu:] = s.slack_weight * np.eye(n_s)
    F = np.zeros((n, n_theta))
    F[:N * nu] = Fu
    f0 = np.zeros(n)
    f0[:N * nu] = f0u
    f0[N * nu:] = s.slack_penalty
    x_l = np.concatenate([np.tile(ul, N), np.zeros(n_s)])
    x_u = np.concatenate([np.tile(uh, N), np.full(n_s, np.inf)])

    def pad(Mrows):
        return np.hstack([Mrows, np.zeros((Mrows.shape[0], n_s))]) if n_s else Mrows

    Gs = [pad(g) for g in G_rows]
    if state_G:
        Gst = np.array(state_G)
        if n_s:
            Gsl = np.zeros((len(state_G), n_s))
            for r, (g, sign) in enumerate(state_slack_cols):
                Gsl[r, g] = sign
            Gst = np.hstack([Gst, Gsl])
        Gs.append(Gst)
        Hl_rows.append(np.array(state_Hl)); Hu_rows.append(np.array(state_Hu))
        hl_rows.append(np.array(state_hl)); hu_rows.append(np.array(state_hu))
    G = np.vstack(Gs) if Gs else np.zeros((0, n))
    Hl = np.vstack(Hl_rows) if Hl_rows else np.zeros((0, n_theta))
    Hu = np.vstack(Hu_rows) if Hu_rows else np.zeros((0, n_theta))
    hl0 = np.concatenate(hl_rows) if hl_rows else np.zeros(0)
    hu0 = np.concatenate(hu_rows) if hu_rows else np.zeros(0)
    M = np.ascontiguousarray(np.vstack([F, Hl, Hu]))
    m0 = np.concatenate([f0, hl0, hu0])
    # state rows no input influences (exact zeros: the model's structure, e.g. Euler's x_p(k+1))
    fixed = np.flatnonzero(np.all(G[n_rate:, :N * nu] == 0.0, axis=1)) + n_rate
    return CondensedQP(H=H, F=F, f0=f0, G=G, Hl=Hl, hl0=hl0, Hu=Hu, hu0=hu0, x_l=x_l, x_u=x_u,
                       scale=sc, Phi=Phi, Gam=Gam, W=W, N=N, nx=nx, nu=nu, ny=ny,
                       slack_states=tuple(slack_states) if soft else (), n_rate_rows=n_rate,
                       M=M, m0=m0, fixed_rows=fixed.astype(np.int64),
                       row_state=np.array([g for g, _ in state_slack_cols], dtype=np.int64),
                       row_xi=np.array(state_xi, dtype=np.int64), row_weight=np.array(state_w, float))


_jit = numba.njit(cache=True, nogil=True)


@_jit
def _sample_theta(xv, x_op, xd, out_pos, r_const, u_prev, N, theta):  # pragma: no cover
    """``theta = [xv - x_op, r_stack, u_prev]`` in one compiled pass. ``r_stack`` holds, per
    step ``i = 1..N``, ``xd[i]`` on position outputs (0 elsewhere) plus ``r_const``; a preview
    shorter than ``N + 1`` is padded with its last value. Returns 1 when padded, else 0, plus
    2 when ``theta`` has a non-finite entry."""
    nx = xv.shape[0]
    ny = out_pos.shape[0]
    L = xd.shape[0]
    for i in range(nx):
        theta[i] = xv[i] - x_op[i]
    for i in range(N):
        d = xd[i + 1] if i + 1 < L else xd[L - 1]
        for o in range(ny):
            theta[nx + i * ny + o] = (d if out_pos[o] else 0.0) + r_const[o]
    base = nx + N * ny
    for i in range(u_prev.shape[0]):
        theta[base + i] = u_prev[i]
    code = 1 if L - 1 < N else 0
    for k in range(theta.shape[0]):
        if not math.isfinite(theta[k]):
            return code + 2
    return code


@_jit
def _applied_input(u, scale, lo, hi, u_prev, dl, dh, rate, u_op, u_app, u_cmd):  # pragma: no cover
    """Clip ``u * scale`` (elementwise; the QP answer's first input is ``z[:nu] * scale``) into
    ``[lo, hi]`` and, when ``rate``, into ``u_prev + [dl, dh]``; write the clipped model input
    to ``u_app`` and the absolute command ``u_app + u_op`` to ``u_cmd``. Returns the size of
    the clip (largest absolute change)."""
    clip = 0.0
    for i in range(u_app.shape[0]):
        a = lo[i]
        b = hi[i]
        if rate:
            a = max(a, u_prev[i] + dl[i])
            b = min(b, u_prev[i] + dh[i])
        w = u[i] * scale[i]
        v = min(max(w, a), b)
        clip = max(clip, abs(v - w))
        u_app[i] = v
        u_cmd[i] = v + u_op[i]
    return clip


@_jit
def _qp_vectors(M, m0, theta, vec):  # pragma: no cover
    """``vec = M theta + m0`` (``[c, h_l, h_u]``) when ``theta`` is finite; returns False and
    leaves ``vec`` unset otherwise (such data must not reach the solver)."""
    nt = theta.shape[0]
    for k in range(nt):
        if not math.isfinite(theta[k]):
            return False
    for r in range(M.shape[0]):
        acc = m0[r]
        for k in range(nt):
            acc += M[r, k] * theta[k]
        vec[r] = acc
    return True


@_jit
def _clamp_fixed(vec, n, m, rows):  # pragma: no cover
    """Make the predetermined state rows ``rows`` of ``vec = [c, h_l, h_u]`` inactive where
    the data violate them: ``h_l <= 0 <= h_u`` (their input part is zero, so the row reads
    ``h_l <= +/- s <= h_u`` with ``s >= 0`` the slack, or ``h_l <= 0 <= h_u`` in the hard
    QP). Returns the largest violation removed (0.0 when none)."""
    worst = 0.0
    for k in range(rows.shape[0]):
        r = rows[k]
        lo = vec[n + r]
        hi = vec[n + m + r]
        if lo > 0.0:
            worst = max(worst, lo)
            vec[n + r] = 0.0
        if hi < 0.0:
            worst = max(worst, -hi)
            vec[n + m + r] = 0.0
    return worst


@_jit
def _sample_qp(xv, x_op, xd, out_pos, r_const, u_prev, N, M, m0, theta, vec, n, m,
               fixed_rows, fixed):  # pragma: no cover
    """One sample's QP data in one compiled call: :func:`_sample_theta` into ``theta``, then
    :func:`_qp_vectors` into ``vec`` (left unset when ``theta`` is not finite), then
    :func:`_clamp_fixed` (the violation it removed in ``fixed[0]``). Returns
    :func:`_sample_theta`'s code (1: reference padded; + 2: non-finite data)."""
    code = _sample_theta(xv, x_op, xd, out_pos, r_const, u_prev, N, theta)
    fixed[0] = 0.0
    if code < 2:
        _qp_vectors(M, m0, theta, vec)
        fixed[0] = _clamp_fixed(vec, n, m, fixed_rows)
    return code


# ---------------------------------------------------------------------------- results

@dataclass(frozen=True)
class UnconstrainedLaw:
    """The MPC's linear law with no bound active: ``u0 = K_x x + K_r r_stack + K_u u_prev + k_0``.

    Model coordinates (``x``, ``r_stack``, ``u_prev`` as in the QP). ``K_plan`` etc. give the
    whole plan ``U`` ``(N nu)`` the same way. From the condensed matrices,
    ``U = -H_uu^{-1} (F theta + f0)`` (Cholesky, scipy.linalg), rescaled to input units.
    """

    K_x: np.ndarray
    K_r: np.ndarray
    K_u: np.ndarray
    k_0: np.ndarray
    K_plan: np.ndarray
    k_plan: np.ndarray

    def first_input(self, x, r_stack, u_prev) -> np.ndarray:
        return self.K_x @ x + self.K_r @ r_stack + self.K_u @ u_prev + self.k_0


@dataclass
class MPCSolution:
    """A solve of the MPC QP for given ``(x, r_stack, u_prev)`` (:meth:`MPC.solve_qp`).

    ``u_plan`` ``(N, nu)`` is in model coordinates (None when no answer); ``z`` is the raw QP
    answer; ``slack`` the slack values (fractions of each state's range); ``qp`` the guarded
    solve with its KKT residuals; ``u_prev_clipped`` tells whether ``u_prev`` had to be clipped
    into the input bounds.
    """

    status: str
    qp_status: str
    ok: bool
    u_plan: np.ndarray | None
    z: np.ndarray | None
    slack: np.ndarray
    qp: QPSolution
    theta: np.ndarray
    u_prev_clipped: bool = False
    stage: str = ""

    @property
    def kkt(self):
        return self.qp.kkt

    @property
    def slack_max(self) -> float:
        return float(np.max(self.slack)) if self.slack.size else 0.0


# ---------------------------------------------------------------------------- controller

def _new_counters() -> dict:
    return {"samples": 0, "solved": 0, "failures": {}, "fallback_shifted_plan": 0,
            "fallback_hold": 0, "overruns": 0, "nonfinite_observations": 0,
            "reference_padded": 0, "u_prev_clipped": 0, "slack_active": 0,
            "fallback_rejected": 0, "applied_clip_events": 0, "hard_stage_used": 0,
            "hard_stage_unsolved": {}, "hard_stage_second_backend": 0, "hard_stage_soft_kept": 0,
            "predetermined_violations": 0}


#: The backend that gets the hard stage's second chance (V9), by the controller's backend: the
#: hard QPs are barely feasible, where an active set succeeds and an interior point can stall
#: (docs/design.md, "The solver settings of MPC1-3").
HARD_STAGE_SECOND_BACKEND = {"piqp": "daqp", "daqp": "piqp"}


def hard_stage_sessions(problem: QPProblem, s: MPCSettings, session_factory=None) -> tuple[GuardedQP, GuardedQP]:
    """The hard QP's guarded sessions (V9): on the controller's backend at that backend's
    default settings, and the second chance on :data:`HARD_STAGE_SECOND_BACKEND`. (PIQP's
    defaults, not MPC1's tight tolerances: at those the hard QP reaches the iteration limit even
    at the operating point, measured 1000 iterations at eps 1e-10..1e-12, 17 at the defaults.)
    ``session_factory`` (a test double of the controller's backend) serves the first only; the
    second chance is always the other backend's own session."""
    def make(backend, factory):
        return GuardedQP(problem, None, factory, s.tol, s.verify_kkt,
                         s.resetup_after_failure, backend=backend)
    return make(s.backend, session_factory), make(HARD_STAGE_SECOND_BACKEND[s.backend], None)


def resolve_formulation(formulation: str, name: str, N_p: int, backend: str = "piqp") -> str:
    """``"condensed"`` or ``"sparse"``: the form a ``formulation`` setting gives controller
    ``name`` at horizon ``N_p``. "auto" takes the sparse form from :data:`AUTO_SPARSE_FROM_N_P`
    on (with backend "piqp"; DAQP is dense; MPC3's threshold for a controller not listed)."""
    if formulation != "auto":
        return formulation
    if backend != "piqp":
        return "condensed"
    return "sparse" if N_p >= AUTO_SPARSE_FROM_N_P.get(name, AUTO_SPARSE_FROM_N_P["mpc3"]) else "condensed"


class MPC:
    """The MPC of a linear model, implementing :class:`~hpea_analysis.control.base.Controller`.

    Built by :func:`build_mpc` (MPC1/2/3) or :func:`linear_mpc` (any model). ``kind`` is the
    command space's: ``"valves"`` for MPC1 (``Command.u = [u_v1..u_v4, F_e]``), ``"force"``
    for MPC2/MPC3 (``[F_p,d, F_e]``), ``"input"`` for a plant's own inputs; ``horizon = N_p``.

    Parameters
    ----------
    model : LinearModel
        The prediction model (its ``D`` is taken as zero; the builders check it).
    settings : MPCSettings
    params : Params or None
        The plant of MPC1/2/3's signals (:func:`paper_signals`) when ``signals`` is None;
        otherwise kept for the record only (may be None).
    session_factory : callable(SolverSettings) -> SolverSession, optional
        Raw solver factory (default: the backend's own); tests inject fault doubles here.
    signals : MPCSignals, optional
        How the model meets the loop; default :func:`paper_signals` of ``settings.name``.

    Attributes
    ----------
    qp : CondensedQP
        The condensed data (Hessian ``qp.H``; ``qp.vectors(qp.theta(x, r_stack, u_prev))``
        gives ``(c, h_l, h_u)``).
    counters : dict
        Since the last :meth:`reset`: samples, solved, failures by status, fallbacks taken,
        overruns, non-finite observations, padded references, clipped previous inputs, samples
        with an active slack, rejected fallback candidates, and applied-input clip events (an
        accepted answer's excess beyond an input bound, at most the 1e-6 tolerance, removed
        before the input is applied; ``info["applied_clip"]`` has its size).
    """

    def __init__(self, model: LinearModel, settings: MPCSettings, params: Params | None = TABLE1,
                 session_factory: Callable[[SolverSettings], SolverSession] | None = None,
                 signals: MPCSignals | None = None):
        _validate(settings, model)
        if signals is None:
            if params is None:
                raise MPCSettingsError(f"{settings.name}: give signals (MPCSignals) or params")
            signals = paper_signals(settings.name, params, model, settings.du_min, settings.du_max)
        _check_signals(settings, signals, model)
        self.name = settings.name
        self.signals = signals
        self.kind = signals.command_space.kind
        self.model = model
        self.params = params
        self.settings = settings
        self.Ts = float(model.Ts)
        self.horizon = int(settings.N_p)
        self._session_factory = session_factory
        #: "condensed" or "sparse" (:func:`resolve_formulation`)
        self.formulation = resolve_formulation(settings.formulation, settings.name, settings.N_p,
                                               settings.backend)
        if self.formulation == "sparse" and settings.solver == MPC23_SOLVER:
            settings = replace(settings, solver=MPC23_SPARSE_SOLVER)
            self.settings = settings
        self.qp = condense(model, settings, soft=True)
        q = self.qp
        ev = np.linalg.eigvalsh(q.H)
        if not ev[0] > 0:
            raise MPCSettingsError(
                f"{self.name}: condensed Hessian is not positive definite (smallest eigenvalue "
                f"{ev[0]:.3e}); give R1 > 0 on inputs the outputs do not separate")
        self.hessian_eigenvalues = ev
        self.hessian_condition = float(ev[-1] / ev[0])
        self._chol = sla.cho_factor(q.H_uu, lower=False)
        c, hl, hu = q.vectors(q.theta(np.zeros(q.nx), np.zeros(q.N * q.ny), self._u_init_model))
        problem = QPProblem(P=q.H, c=c, G=q.G if q.m else None, h_l=hl if q.m else None,
                            h_u=hu if q.m else None, x_l=q.x_l, x_u=q.x_u)
        self.session = GuardedQP(problem, settings.solver, self._factory_for(q), settings.tol,
                                 settings.verify_kkt, settings.resetup_after_failure,
                                 backend=settings.backend)
        self._hard = None
        # observation maps
        self._state_src = list(signals.state_sources)
        self._get_state = operator.attrgetter(*self._state_src)
        if len(self._state_src) == 1:  # attrgetter of one name gives a value, not a tuple
            self._get_state = lambda obs, g=self._get_state: (g(obs),)
        self._x_op = np.asarray(model.x_op, float)
        self._u_op = np.asarray(model.u_op, float)
        y_op = model.C @ self._x_op + model.D @ self._u_op
        self._out_pos = np.array([r == REFERENCE_PREVIEW for r in signals.references], dtype=bool)
        r_abs = np.array([0.0 if p else r for p, r in zip(self._out_pos, signals.references)])
        self._r_const = r_abs - y_op
        self._ul = np.asarray(settings.u_min, float) - self._u_op
        self._uh = np.asarray(settings.u_max, float) - self._u_op
        self._dl = None if settings.du_min is None else np.asarray(settings.du_min, float)
        self._dh = None if settings.du_max is None else np.asarray(settings.du_max, float)
        self._dl_arr = self._dl if self._dl is not None else np.zeros(len(settings.u_min))
        self._dh_arr = self._dh if self._dh is not None else np.zeros(len(settings.u_min))
        self._scale_tol = settings.tol.bound * np.asarray(settings.input_scale, float)
        self._ones = np.ones(self.qp.nu)
        self._fixed_buf = np.zeros(1)
        if q.slack_states:
            self.hard_qp()  # built now, so its setup never falls inside a timed sample
        self.reset()

    def __reduce__(self):
        """Pickle as the recipe (model data, settings, params, factory, signals): a fresh
        controller.

        python-control's StateSpace does not pickle, so the model travels as its arrays.
        """
        return (_rebuild_mpc, (_model_to_data(self.model), self.settings, self.params,
                               self._session_factory, self.signals))

    # ---------------------------------------------------------------- properties
    @property
    def _u_init_model(self) -> np.ndarray:
        return np.asarray(self.settings.u_init, float) - np.asarray(self.model.u_op, float)

    @property
    def u_prev(self) -> np.ndarray:
        """The previously applied input, absolute."""
        return self._u_prev + self._u_op

    def reset(self, u_prev=None) -> None:
        """Forget the plan and the counters; ``u_prev`` (absolute) defaults to ``u_init``.

        A ``u_prev`` outside the input bounds is clipped into them and counted
        (``counters["u_prev_clipped"]``): with hard rate bounds it would make the QP infeasible.
        """
        self.counters = _new_counters()
        self._plan_z = None
        self._plan_idx = 0
        self._on_plan = False
        if u_prev is None:
            self._u_prev = self._u_init_model.copy()
        else:
            u = np.asarray(u_prev, float) - self._u_op
            if u.shape != (self.qp.nu,) or not np.all(np.isfinite(u)):
                raise ValueError(f"reset: u_prev must be {self.qp.nu} finite numbers, got {u_prev!r}")
            clipped = np.clip(u, self._ul, self._uh)
            if np.any(clipped != u):
                self.counters["u_prev_clipped"] += 1
            self._u_prev = clipped

    @property
    def _plan(self) -> np.ndarray | None:
        """The last accepted plan ``(N, nu)`` in model coordinates (None when there is none);
        formed from the stored QP answer when asked for (the sample needs only its first
        input, or on a fallback one row)."""
        z = self._plan_z
        return None if z is None else self.qp.inputs(z)

    @property
    def previous_input(self) -> np.ndarray:
        """The input (absolute) the next sample's rate bounds (19) are measured from."""
        return self._u_prev + self._u_op

    @property
    def command_space(self) -> CommandSpace:
        """The command space of :attr:`signals` (MPC1: the valves; MPC2/MPC3: the forces with
        this controller's rate bounds (19) when it has them)."""
        return self.signals.command_space

    def stats(self) -> ControllerStats:
        """QP tolerance retries of the guarded session since the build."""
        return ControllerStats(qp_retries=int(self.session.counts.get("retries", 0)))

    # ---------------------------------------------------------------- observation maps
    def observation_to_state(self, obs: Observation) -> np.ndarray:
        """Model state from an observation (the attributes of ``signals.state_sources``, less
        ``x_op``): MPC1 deviations (15a), MPC2 ``[x_p, v]``, MPC3 ``[x_p, v, F_p]`` (F_p from the
        measured pressures, eq. (3))."""
        return np.array([float(getattr(obs, a)) for a in self._state_src]) - self._x_op

    def reference_stack(self, obs: Observation) -> tuple[np.ndarray, bool]:
        """``(r_stack, padded)``: references ``r(k+1..k+N_p)`` in model output coordinates.

        Outputs on the preview take ``x_d[1..N_p]`` (padded with its last value when shorter,
        ``padded = True``), the others their constant (MPC1's pressure output: ``P_mid``, r2,
        Section 3.1).
        """
        xd = self._preview(obs)
        q = self.qp
        theta = np.empty(q.n_theta)
        z = np.zeros(q.nx)
        code = _sample_theta(z, z, xd, self._out_pos, self._r_const, np.zeros(q.nu), q.N, theta)
        return theta[q.nx:q.nx + q.N * q.ny], bool(code & 1)

    @staticmethod
    def _preview(obs: Observation) -> np.ndarray:
        xd = np.ascontiguousarray(obs.x_d, dtype=np.float64).ravel()
        if xd.size < 1:
            raise ValueError("observation has an empty reference preview x_d")
        return xd

    def to_command_input(self, u_model) -> np.ndarray:
        """Absolute command from a model-coordinate input."""
        return np.asarray(u_model, float) + self._u_op

    # ---------------------------------------------------------------- laws
    def unconstrained_law(self) -> UnconstrainedLaw:
        """Closed-form law with no bound active, ``U = -H_uu^{-1}(F theta + f0)`` (V2)."""
        q = self.qp
        nu, nx, Nny = q.nu, q.nx, q.N * q.ny
        Kp = -sla.cho_solve(self._chol, q.F[:q.n_u])
        kp = -sla.cho_solve(self._chol, q.f0[:q.n_u])
        S = np.tile(q.scale, q.N)
        Kp = S[:, None] * Kp
        kp = S * kp
        return UnconstrainedLaw(K_x=Kp[:nu, :nx], K_r=Kp[:nu, nx:nx + Nny], K_u=Kp[:nu, nx + Nny:],
                                k_0=kp[:nu], K_plan=Kp, k_plan=kp)

    def _clip_u_prev(self, u_prev) -> tuple[np.ndarray, bool]:
        u = np.asarray(u_prev, dtype=np.float64).ravel()
        if u.shape != (self.qp.nu,):
            raise ValueError(f"u_prev must have {self.qp.nu} entries, got {u.shape}")
        c = np.minimum(np.maximum(u, self._ul), self._uh)  # NaN stays NaN (rejected later)
        return c, bool((c < u).any() or (c > u).any())

    def _solve_on(self, session: GuardedQP, q: CondensedQP, x, r_stack, u_prev,
                  fresh: bool = True, exact: bool = False) -> MPCSolution:
        u_prev, clipped = self._clip_u_prev(u_prev)
        theta = q.theta(x, r_stack, u_prev)
        vec = q.stacked_vectors(theta)
        sol = session.solve_stacked(vec, fresh)  # NaN when theta is not finite: rejected
        z, stage = sol.x, ""
        if exact and sol.ok and q.n_s and float(sol.x[q.n_u:].max()) > SLACK_TOL:
            sol, z, _, stage = self._hard_stage(sol, vec, None)
        if z is not None:
            U = q.inputs(z)
            sl = q.slacks(z)
        else:
            U, sl = None, np.zeros(q.n_s)
        return MPCSolution(sol.status, sol.qp_status, sol.ok, U, z,
                           np.asarray(sl, float), sol, theta, clipped, stage)

    def solve_qp(self, x, r_stack, u_prev) -> MPCSolution:
        """Solve the MPC QP for model-coordinate ``x``, ``r_stack``, ``u_prev``.

        Uses the controller's own guarded session from a fresh setup, so the answer is a
        function of the arguments alone (not of what was solved before), and leaves the
        controller's fallback state (plan, previous input, counters) untouched. ``u_prev``
        outside the input bounds is clipped (``u_prev_clipped`` in the answer). Non-finite
        data is rejected before PIQP (status ``"rejected_data"``). With soft state bounds the
        exact stage applies as in :meth:`step` (``stage`` of the answer: "" none, "hard" the
        hard QP's answer, "soft" the hard QP unsolved and the soft answer kept).
        """
        return self._solve_on(self.session, self.qp, x, r_stack, u_prev, exact=True)

    def hard_qp(self) -> tuple[CondensedQP, GuardedQP]:
        """The same QP with the state rows hard (no slacks), built on first use (V9).

        Solved at the backend's default settings (:func:`hard_stage_sessions`), on the
        controller's backend; :attr:`hard_second_chance` is the session on the other one. It
        serves as the reference for the slack penalty (its row multipliers) and for V9.
        """
        if self._hard is None:
            q = condense(self.model, self.settings, soft=False)
            c, hl, hu = q.vectors(q.theta(np.zeros(q.nx), np.zeros(q.N * q.ny), self._u_init_model))
            self._set_hard(q, c, hl, hu)
        return self._hard

    def _factory_for(self, q: CondensedQP):
        """The session factory of the guard over ``q``: the one given to the controller (test
        doubles), else in the sparse formulation the sparse lift of ``q``, else None (the
        backend's own)."""
        if self._session_factory is not None or self.formulation != "sparse":
            return self._session_factory
        return sparse_session_factory(sparse_lift(self.model, self._condense_settings(), q),
                                      self.settings.kkt_solver)

    def _condense_settings(self) -> MPCSettings:
        """The settings :func:`condense` builds this controller's QPs from."""
        return self.settings

    def _set_hard(self, q: CondensedQP, c, hl, hu) -> None:
        problem = QPProblem(P=q.H, c=c, G=q.G if q.m else None, h_l=hl if q.m else None,
                            h_u=hu if q.m else None, x_l=q.x_l, x_u=q.x_u)
        first, second = hard_stage_sessions(problem, self.settings, self._factory_for(q))
        self._hard = (q, first)
        self.hard_second_chance = second

    def solve_hard_qp(self, x, r_stack, u_prev) -> MPCSolution:
        """:meth:`solve_qp` with hard state bounds (may be infeasible); for V9 and the penalty."""
        q, session = self.hard_qp()
        return self._solve_on(session, q, x, r_stack, u_prev)

    def state_row_multiplier_sums(self, sol: MPCSolution) -> np.ndarray:
        """Per bounded state, the sum of |multipliers| of its state rows in a solve.

        The exact-penalty threshold (V9): the slack of a state stays zero when its linear
        penalty exceeds this sum for the hard QP (the dual norm of an L-infinity slack is the
        L1 norm). The soft and the hard QP share the row layout, so either answer can be given.
        """
        nb = len(self._bounded_states())
        if nb == 0 or sol.qp.z_u is None:
            return np.zeros(nb)
        z = np.abs(sol.qp.z_u) + np.abs(sol.qp.z_l)
        z = z[self.qp.n_rate_rows:]
        w = self._rows_per_bounded_state()
        out = np.zeros(nb)
        k = 0
        for _ in range(self.qp.N):
            for g in range(nb):
                out[g] += float(np.sum(z[k:k + w[g]]))
                k += w[g]
        return out

    def _bounded_states(self):
        s = self.settings
        if s.x_min is None:
            return []
        lo = np.asarray(s.x_min, float)
        hi = np.asarray(s.x_max, float)
        return [j for j in range(self.qp.nx) if np.isfinite(lo[j]) or np.isfinite(hi[j])]

    def _rows_per_bounded_state(self):
        lo = np.asarray(self.settings.x_min, float)
        hi = np.asarray(self.settings.x_max, float)
        return [int(np.isfinite(lo[j])) + int(np.isfinite(hi[j])) for j in self._bounded_states()]

    # ---------------------------------------------------------------- the sample
    def _fallback_ok(self, u) -> bool:
        if not np.all(np.isfinite(u)):
            return False
        if np.any(u < self._ul - self._scale_tol) or np.any(u > self._uh + self._scale_tol):
            return False
        if self._dl is not None:
            d = u - self._u_prev
            if np.any(d < self._dl - self._scale_tol) or np.any(d > self._dh + self._scale_tol):
                return False
        return True

    def _hard_stage(self, soft: QPSolution, vec: np.ndarray, cnt: dict | None):
        """The exact stage of the soft state bounds (docs/design.md, "Soft state bounds
        exact"): the soft answer ``soft`` has a slack above :data:`SLACK_TOL`, so the hard QP
        of the same sample (``vec = [c, h_l, h_u]`` of the soft QP; the hard QP's are its input
        part and the same rows) is solved from a fresh setup, on the controller's backend and,
        when that does not solve it, on the other (:data:`HARD_STAGE_SECOND_BACKEND`). A
        certified answer replaces the soft one (slack: its own state-row excess, at most the
        guard's 1e-6); when neither solves it (infeasible: the bounds cannot be met) the soft
        answer stands. Counted in ``cnt`` (the controller's counters; None: not counted).

        Returns ``(solution, z, slack_max, stage)`` with ``z`` over the soft QP's variables
        (slacks set to the hard answer's row excess) and ``stage`` "hard" or "soft".
        """
        q = self.qp
        cnt = _new_counters() if cnt is None else cnt
        cnt["slack_active"] += 1
        hq, hs = self.hard_qp()
        hvec = np.concatenate((vec[:q.n_u], vec[q.n:]))
        hard = hs.solve_stacked(hvec, True)
        if not hard.ok:
            cnt["hard_stage_unsolved"][hard.status] = cnt["hard_stage_unsolved"].get(hard.status, 0) + 1
            hard = self.hard_second_chance.solve_stacked(hvec, True)
            if not hard.ok:
                cnt["hard_stage_soft_kept"] += 1
                return soft, soft.x, float(soft.x[q.n_u:].max()), "soft"
            cnt["hard_stage_second_backend"] += 1
        cnt["hard_stage_used"] += 1
        m = q.m
        ex = hq.state_row_excess(hard.x, hvec[q.n_u:q.n_u + m], hvec[q.n_u + m:], q.n_s)
        return hard, np.concatenate((hard.x, ex)), float(ex.max()), "hard"

    def step(self, obs: Observation) -> Command:
        """One controller sample: solve, verify, fall back if needed; never a non-finite input.

        The sample's data are formed by one compiled kernel (:func:`_sample_qp`) and go
        through the guard like any other solve (:meth:`GuardedQP.solve_stacked`). The session is
        updated from sample to sample (``update()``), or set up afresh every sample when
        ``settings.setup_each_sample`` (MPC1).
        """
        t0 = time.perf_counter()
        cnt = self.counters
        cnt["samples"] += 1
        q = self.qp
        sol = None
        status = "solved"
        message = ""
        padded = False
        vec = np.empty(q.M.shape[0])
        fixed = self._fixed_buf
        try:
            xv = np.array(self._get_state(obs), dtype=np.float64)
            code = _sample_qp(xv, self._x_op, self._preview(obs), self._out_pos, self._r_const,
                              self._u_prev, q.N, q.M, q.m0, np.empty(q.n_theta), vec, q.n, q.m,
                              q.fixed_rows, fixed)
            padded, ok_data = bool(code & 1), code < 2
            if fixed[0] > 0.0:
                cnt["predetermined_violations"] += 1
        except (TypeError, ValueError) as exc:
            ok_data, message = False, f"invalid observation: {exc}"
        cnt["reference_padded"] += padded
        if not ok_data:
            status = "nonfinite_observation"
            cnt["nonfinite_observations"] += 1
            message = message or "non-finite measurement or reference; QP not solved"
        else:
            sol = self.session.solve_stacked(vec, self.settings.setup_each_sample)
            status = sol.status
        fallback = FALLBACK_NONE
        slack_max = 0.0
        nu = q.nu
        stage = ""
        iters, times = 0, (0.0, 0.0, 0.0)
        if sol is not None and sol.ok:
            cnt["solved"] += 1
            u = sol.x  # first input: u[:nu] * scale (applied below)
            scale = q.scale
            self._plan_idx = 0
            self._on_plan = True
            if q.slack_states:
                slack_max = float(u[q.N * nu:].max())
                if slack_max > SLACK_TOL:
                    iters, times = sol.iterations, (sol.solve_time_us, sol.update_time_us, sol.run_time_us)
                    sol, u, slack_max, stage = self._hard_stage(sol, vec, cnt)
            self._plan_z = u
        else:
            cnt["failures"][status] = cnt["failures"].get(status, 0) + 1
            u = None
            scale = self._ones
            if self._plan_z is not None and self._on_plan and self._plan_idx + 1 < q.N:
                k = (self._plan_idx + 1) * nu
                cand = self._plan_z[k:k + nu] * q.scale
                if self._fallback_ok(cand):
                    self._plan_idx += 1
                    u, fallback = cand, FALLBACK_SHIFT
                    cnt["fallback_shifted_plan"] += 1
                else:
                    cnt["fallback_rejected"] += 1
            if u is None:
                u, fallback = self._u_prev, FALLBACK_HOLD
                self._plan_z, self._on_plan = None, False
                cnt["fallback_hold"] += 1
        # into the input bounds and, with rate bounds, the rate bounds (19) from the applied
        # previous input (docs/design.md, "Applied input")
        u_app = np.empty(nu)
        u_cmd = np.empty(nu)
        clip = _applied_input(u, scale, self._ul, self._uh, self._u_prev, self._dl_arr,
                              self._dh_arr, self._dl is not None, self._u_op, u_app, u_cmd)
        if clip > 0.0:
            cnt["applied_clip_events"] += 1
        self._u_prev = u_app
        dt = time.perf_counter() - t0
        over = dt > self.settings.time_budget_s
        cnt["overruns"] += over
        plan_index = self._plan_idx if self._on_plan else -1
        if sol is not None:
            info = CommandInfo(
                iterations=sol.iterations + iters, solve_time_us=sol.solve_time_us + times[0],
                update_time_us=sol.update_time_us + times[1], run_time_us=sol.run_time_us + times[2],
                max_bound_violation=sol.max_bound_violation, slack_max=slack_max,
                qp_status=sol.qp_status, kkt_max_rel=sol.kkt_max_rel, message=sol.message,
                retried=sol.retried, reference_padded=padded, plan_index=plan_index,
                applied_clip=clip, step_time_us=1e6 * dt, overrun=over, state_bound_stage=stage)
        else:
            info = CommandInfo(
                iterations=0, solve_time_us=math.nan, update_time_us=math.nan, run_time_us=math.nan,
                max_bound_violation=math.nan, slack_max=0.0, qp_status="not_called",
                kkt_max_rel=math.nan, message=message, retried=False, reference_padded=padded,
                plan_index=plan_index, applied_clip=clip, step_time_us=1e6 * dt, overrun=over)
        return Command(u=u_cmd, kind=self.kind, status=status, fallback=fallback, info=info)

    # ---------------------------------------------------------------- reporting
    def design_choices(self) -> list[dict]:
        """The choices the paper leaves open, with their values (for the report)."""
        s, q = self.settings, self.qp
        rows = [
            {"choice": "horizon convention", "value": f"u(k..k+{q.N - 1}), y(k+1..k+{q.N}), first input applied",
             "why": "one consistent receding horizon; (17) indexes u(k+1..k+N_p)"},
            {"choice": "reference preview", "value": f"x_d(k+1..k+{q.N}) known (pre-planned trajectory)",
             "why": "the trajectory is planned ahead; shorter preview padded with its last value"},
            {"choice": "input bounds", "value": f"{list(s.u_min)} .. {list(s.u_max)}",
             "why": "valves [0, 1], |F_e| <= F_e_max, F_p,d within what P_s, P_atm, areas allow"},
            {"choice": "rate bounds (19)", "value": "off" if s.du_min is None else f"{list(s.du_min)} .. {list(s.du_max)}",
             "why": "Table 1 gives them for MPC2; first move bounded against the applied input"},
            {"choice": "soft state bounds", "value": "off" if s.x_min is None else f"{list(s.x_min)} .. {list(s.x_max)}",
             "why": "exact L-inf penalty per state, rows normalized by the state's range"},
            {"choice": "slack penalty", "value": f"rho = {s.slack_penalty:g}, quadratic {s.slack_weight:g}",
             "why": "above the per-state hard-QP multiplier sums of normal operation; a slack > 1e-6 "
                    "sends the sample to the hard QP (exact, V9)"},
            {"choice": "input scaling", "value": f"{list(s.input_scale)}",
             "why": f"Hessian condition {self.hessian_condition:.3g}"},
            {"choice": "PIQP settings", "value": f"eps_abs {s.solver.eps_abs:g}, eps_rel {s.solver.eps_rel:g}, "
                                                f"preconditioner_iter {s.solver.preconditioner_iter}, "
                                                f"retry {dict(s.solver.retry) if s.solver.retry else 'none'}",
             "why": "MPC1: accuracy vs. robustness measured (MPC1_SOLVER); MPC2/MPC3: PIQP's defaults "
                    "without Ruiz preconditioning (fewer iterations, same accuracy; MPC23_SOLVER)"}
            if s.backend == "piqp" else
            {"choice": "DAQP settings", "value": ", ".join(f"{k} {v:g}" for k, v in s.solver.items()),
             "why": "DAQP's defaults, primal_tol 1e-9 below the guard's 1e-6 (DAQPSettings)"},
            {"choice": "affine term", "value": "T_s f(x_op, u_op) kept in the predictions",
             "why": "(17); ~1e-17 at (16), used by models about other points"},
            {"choice": "bounds beyond the actuator", "value": "rejected at build",
             "why": "the plant would clip what the QP planned; allow_beyond_actuator for analysis"},
            {"choice": "u_init / u_prev outside bounds", "value": "reject at build / clip and count at reset",
             "why": "with hard rate bounds an out-of-bounds previous input makes the QP infeasible"},
            {"choice": "fallback", "value": "shifted previous plan, then hold",
             "why": "same sample; every fallback input checked against input and rate bounds"},
            {"choice": "time budget", "value": f"{1e3 * s.time_budget_s:g} ms", "why": "V18 p99 limit 0.5 T_s"},
        ]
        return rows


def _model_to_data(m: LinearModel) -> dict:
    return {"name": m.name, "A": m.A, "B": m.B, "C": m.C, "D": m.D, "Ac": m.Ac, "Bc": m.Bc,
            "Cc": m.Cc, "Dc": m.Dc, "Ts": m.Ts, "x_op": m.x_op, "u_op": m.u_op,
            "affine": m.affine, "state_names": m.state_names, "input_names": m.input_names,
            "output_names": m.output_names, "notes": dict(m.notes)}


def _rebuild_mpc(data: dict, settings: MPCSettings, params: Params | None, factory,
                 signals: MPCSignals | None = None) -> "MPC":
    import control

    d = dict(data)
    sys = control.ss(d.pop("A"), d.pop("B"), d.pop("C"), d.pop("D"), d["Ts"],
                     states=list(d["state_names"]), inputs=list(d["input_names"]),
                     outputs=list(d["output_names"]), name=d["name"])
    return MPC(LinearModel(sys=sys, **d), settings, params, factory, signals=signals)


def _check_model(model, who: str) -> None:
    """``model`` is a LinearModel an MPC can predict with: consistent sizes, finite entries,
    ``Ts > 0`` and no direct feedthrough."""
    if not isinstance(model, LinearModel):
        raise MPCSettingsError(f"model must be a LinearModel, got {type(model).__name__}")
    nx, nu = np.shape(model.B)
    ny = np.shape(model.C)[0]
    for what, v, n in (("x_op", model.x_op, nx), ("affine", model.affine, nx), ("u_op", model.u_op, nu)):
        if np.shape(v) != (n,):
            raise MPCSettingsError(f"{who}: model {what} has shape {np.shape(v)}, expected ({n},)")
    for what, v, n in (("state_names", model.state_names, nx), ("input_names", model.input_names, nu),
                       ("output_names", model.output_names, ny)):
        if len(v) != n:
            raise MPCSettingsError(f"{who}: model {what} {list(v)} has {len(v)} names, expected {n}")
    for M in (model.A, model.B, model.C, model.D, model.affine, model.x_op, model.u_op):
        if not np.all(np.isfinite(np.asarray(M, float))):
            raise MPCSettingsError("model has a non-finite matrix entry")
    if not model.Ts > 0:
        raise MPCSettingsError(f"model Ts = {model.Ts!r}: must be > 0")
    if np.any(np.asarray(model.D) != 0):
        raise MPCSettingsError(f"{who}: model has direct feedthrough D != 0; the horizon "
                               "convention assumes y(k+i) = C x(k+i)")


#: The :class:`MPCSettings` fields that the user settings give (:func:`default_settings`); an
#: ``edit`` of :func:`build_mpc` may not change them (change the settings instead).
_USER_GIVEN = ("name", "N_p", "Q", "R1", "R2", "backend", "formulation")


def user_settings(name: str, settings=None, **changes):
    """The user settings of MPC ``name`` (``settings``, Table 1 by default) with the fields in
    ``changes`` changed.

    Raises
    ------
    MPCSettingsError
        ``settings`` of another class, a field the class does not have, or an invalid value.
    """
    if name not in MPC_NAMES:
        raise MPCSettingsError(f"unknown MPC {name!r}; expected one of {list(MPC_NAMES)}")
    cls = SETTINGS_CLASSES[name]
    if settings is None:
        settings = default_settings_for(name)
    elif not isinstance(settings, cls):
        raise MPCSettingsError(f"{name}: settings must be {cls.__name__}, got {type(settings).__name__}")
    if not changes:
        return settings
    unknown = sorted(set(changes) - {f.name for f in fields(cls)})
    if unknown:
        raise MPCSettingsError(f"{name}: unknown setting(s) {unknown} of {cls.__name__}; the "
                               "resolved MPC settings are changed through edit=")
    try:
        return settings.replace(**changes)
    except ParameterError as exc:
        raise MPCSettingsError(str(exc)) from None


def build_mpc(name: str, params: Params = TABLE1, model: LinearModel | None = None, *,
              settings=None, session_factory: Callable[[SolverSettings], SolverSession] | None = None,
              edit: Callable[[MPCSettings], MPCSettings] | None = None, **changes) -> MPC:
    """Build MPC1, MPC2 or MPC3 once (condensed QP, Hessian, PIQP session).

    Parameters
    ----------
    name : {"mpc1", "mpc2", "mpc3"}
    params : Params
        The plant (Table 1 by default): actuator bounds, the model's physics.
    model : LinearModel, optional
        Replaces ``model_for(name, params, settings)`` (e.g. the printed Appendix A matrices); must have
        the same state, input and output names and no direct feedthrough.
    settings : MPC1Settings, MPC2Settings or MPC3Settings, optional
        The controller's settings (weights, N_p, T_s, model factors; Table 1 by default).
    session_factory : callable(SolverSettings) -> SolverSession, optional
        Raw solver factory (default PIQP); tests inject fault doubles here (V19).
    edit : callable(MPCSettings) -> MPCSettings, optional
        A change of the resolved settings (:func:`default_settings`) that the user settings do
        not name: input, rate and state bounds, the solver's and the guard's settings, e.g.
        ``edit=lambda s: s.with_state_bounds(params, model.state_names)``. It may not change
        what the user settings give (``N_p``, the weights, ``backend``, ``formulation``).
    **changes
        Fields of the user settings to change (``settings.replace(**changes)``), e.g. ``N_p=10``.

    Raises
    ------
    MPCSettingsError
        (a ParameterError, hence ValueError) for unknown, invalid or conflicting settings,
        or a Hessian that is not positive definite.
    """
    settings = user_settings(name, settings, **changes)
    ref = model_for(name, params, settings)
    if model is None:
        model = ref
    elif isinstance(model, LinearModel):
        for what in ("state_names", "input_names", "output_names"):
            if tuple(getattr(model, what)) != tuple(getattr(ref, what)):
                raise MPCSettingsError(f"model {what} {getattr(model, what)} differ from "
                                       f"{name}'s {getattr(ref, what)}")
    _check_model(model, name)
    s = edited(default_settings(name, params, model, settings), edit)
    _validate(s, model)  # before the command space is made from the rate bounds
    return MPC(model, s, params, session_factory,
               signals=paper_signals(name, params, model, s.du_min, s.du_max))


def soft_state_bounds(params: Params = TABLE1) -> Callable[[MPCSettings], MPCSettings]:
    """An ``edit`` of :func:`build_mpc`: soft state bounds at the plant's limits
    (:meth:`MPCSettings.with_state_bounds`) in the state order of the paper's model."""
    def edit(s: MPCSettings) -> MPCSettings:
        return s.with_state_bounds(params, model_for(s.name, params).state_names)
    return edit


def edited(s: MPCSettings, edit: Callable[[MPCSettings], MPCSettings] | None) -> MPCSettings:
    """``edit(s)``, checked: an MPCSettings that keeps what the user settings gave
    (:data:`_USER_GIVEN`); a ValueError inside ``edit`` becomes an MPCSettingsError."""
    if edit is None:
        return s
    try:
        out = edit(s)
    except MPCSettingsError:
        raise
    except ValueError as exc:
        raise MPCSettingsError(f"{s.name}: {exc}") from None
    if not isinstance(out, MPCSettings):
        raise MPCSettingsError(f"{s.name}: edit must return MPCSettings, got {type(out).__name__}")
    changed = [f for f in _USER_GIVEN if getattr(out, f) != getattr(s, f)]
    if changed:
        raise MPCSettingsError(f"{s.name}: edit changed {changed}, which the user settings give; "
                               "change the settings instead (build_mpc(..., N_p=10))")
    return out


#: The :class:`MPCSettings` fields :func:`linear_mpc` takes as keywords beyond its own arguments.
_LINEAR_MPC_KEYS = ("input_scale", "u_init", "slack_penalty", "slack_weight", "time_budget_s",
                    "solver", "tol", "verify_kkt", "resetup_after_failure", "allow_beyond_actuator",
                    "setup_each_sample", "kkt_solver")


def _floats(v):
    """A sequence as a tuple of floats (as the settings hold it); anything else as it is, for
    :func:`_validate` to name."""
    if isinstance(v, (list, tuple, np.ndarray)):
        try:
            return tuple(float(x) for x in v)
        except (TypeError, ValueError):
            return v
    return v


def linear_mpc(model: LinearModel, *, N_p: int, Q, R1, R2, u_min, u_max, du_min=None, du_max=None,
               x_min=None, x_max=None, signals: MPCSignals | None = None, state_sources=None,
               references=None, kind: str | None = None, backend: str = "piqp",
               formulation: str = "condensed", name: str = "user_mpc",
               session_factory: Callable[[SolverSettings], SolverSession] | None = None,
               **settings) -> MPC:
    """The MPC of any discrete linear model, with the choices MPC2/MPC3 make by default.

    Parameters
    ----------
    model : LinearModel
        Discrete model ``x+ = A x + B u + w``, ``y = C x`` (``D`` must be zero), finite, ``Ts > 0``.
    N_p : int
        Prediction horizon [samples].
    Q, R1, R2 : sequence of float
        Diagonals of the output, input and input-rate weights.
    u_min, u_max : sequence of float
        Hard input bounds, absolute [input units].
    du_min, du_max : sequence of float, optional
        Hard rate bounds per sample [input units].
    x_min, x_max : sequence of float, optional
        Soft state bounds, absolute, in the model's state order (+/-inf: unbounded), with
        their exact hard stage.
    signals : MPCSignals, optional
        How the model meets the loop. Default: made from ``state_sources``, ``references`` and
        the command space ``CommandSpace(kind, u_min, u_max, du_min, du_max)``.
    state_sources : mapping of str to str, optional
        Model state name -> observation attribute (default: the state's own name).
    references : mapping of str to (str or float)
        Model output name -> ``"x_d"`` (track the preview) or a constant absolute reference;
        needed for every output unless ``signals`` is given.
    kind : {"input", "force", "valves"}, optional
        The command kind of the default command space (default ``"input"``: the plant's own
        inputs, applied directly).
    backend : {"piqp", "daqp"}
    formulation : {"condensed", "sparse", "auto"}
    name : str
        The controller's name (results and messages).
    session_factory : callable(SolverSettings) -> SolverSession, optional
        Raw solver factory (fault doubles in tests).
    **settings
        Further :class:`MPCSettings` fields (``input_scale, u_init, slack_penalty,
        slack_weight, time_budget_s, solver, tol, verify_kkt, resetup_after_failure,
        allow_beyond_actuator, setup_each_sample, kkt_solver``). Their defaults, as
        :func:`default_settings` makes them for MPC2/MPC3: ``input_scale`` the largest
        ``|bound|`` per input, ``u_init`` 0 clipped into the bounds, the slack weights
        :data:`MPC1_SLACK_PENALTY` and :data:`MPC_SLACK_WEIGHT`, ``time_budget_s = 0.5 Ts``,
        ``solver`` :data:`MPC23_SOLVER` (PIQP; :data:`MPC23_SOFT_SOLVER` with soft state bounds)
        or ``DAQPSettings()`` (DAQP).

    Raises
    ------
    MPCSettingsError
        An invalid model, settings or signals (wrong lengths, a state without a source, an
        output without a reference, bounds beyond the command space), or a Hessian that is
        not positive definite.
    """
    _check_model(model, name)
    unknown = sorted(set(settings) - set(_LINEAR_MPC_KEYS))
    if unknown:
        raise MPCSettingsError(f"{name}: unknown MPC setting(s) {unknown}; expected any of "
                               f"{list(_LINEAR_MPC_KEYS)}")
    if signals is not None and not (state_sources is None and references is None and kind is None):
        raise MPCSettingsError(f"{name}: give signals or its pieces (state_sources, references, "
                               "kind), not both")
    nu = np.shape(model.B)[1]
    lo, hi = _arr("u_min", u_min, nu), _arr("u_max", u_max, nu)
    if backend == "daqp":
        solver = DAQPSettings()
    else:
        solver = MPC23_SOFT_SOLVER if x_min is not None or x_max is not None else MPC23_SOLVER
    defaults = {"input_scale": tuple(np.maximum(np.abs(lo), np.abs(hi)).tolist()),
                "u_init": tuple(float(np.clip(0.0, a, b)) for a, b in zip(lo, hi)),
                "slack_penalty": MPC1_SLACK_PENALTY, "slack_weight": MPC_SLACK_WEIGHT,
                "time_budget_s": 0.5 * float(model.Ts), "solver": solver}
    given = {k: _floats(v) for k, v in settings.items()}
    s = MPCSettings(name=name, N_p=N_p, Q=_floats(Q), R1=_floats(R1), R2=_floats(R2),
                    u_min=_floats(u_min), u_max=_floats(u_max), du_min=_floats(du_min),
                    du_max=_floats(du_max), x_min=_floats(x_min), x_max=_floats(x_max),
                    backend=backend, formulation=formulation, **{**defaults, **given})
    _validate(s, model)  # before the command space is made from the bounds
    if signals is None:
        try:
            space = CommandSpace(KIND_INPUT if kind is None else kind, lo, hi, s.du_min, s.du_max)
        except ValueError as exc:
            raise MPCSettingsError(f"{name}: {exc}") from None
        signals = MPCSignals.for_model(model, space, references, state_sources, who=name)
    return MPC(model, s, None, session_factory, signals=signals)


# ---------------------------------------------------------------------------- report

def slack_penalty_evidence(params: Params = TABLE1, n_samples: int = 300, seed: int = 5,
                           v_max: float = 0.5) -> dict:
    """Per-state sums of the hard QP's state-row multipliers over seeded random samples of
    MPC1's envelope (pressures in [P_atm, P_s], |x_p| <= 0.14 m, |v| <= ``v_max``, constant
    previews, random previous inputs): the exact-penalty threshold behind
    :data:`MPC1_SLACK_PENALTY`. Also the largest slack of the soft QP where the hard QP solved
    (V9 evidence)."""
    m = build_mpc("mpc1", params)
    op_x = np.asarray(m.model.x_op, float)
    rng = np.random.default_rng(seed)
    sums, slacks, n_hard = [], [], 0
    N = m.qp.N
    for _ in range(n_samples):
        x = np.array([rng.uniform(params.P_atm, params.P_s), rng.uniform(params.P_atm, params.P_s),
                      rng.uniform(-0.14, 0.14), rng.uniform(-v_max, v_max)]) - op_x
        r = np.column_stack([np.full(N, rng.uniform(-0.15, 0.15)), np.zeros(N)]).ravel()
        u = np.r_[rng.uniform(0, 1, 4), rng.uniform(-params.F_e_max, params.F_e_max)]
        h = m.solve_hard_qp(x, r, u)
        if h.ok:
            n_hard += 1
            sums.append(m.state_row_multiplier_sums(h))
            s = m.solve_qp(x, r, u)
            slacks.append(s.slack_max if s.ok else math.inf)
    S = np.array(sums) if sums else np.zeros((0, len(m.qp.slack_states)))
    names = [m.model.state_names[j] for j in m.qp.slack_states]
    return {"samples": n_samples, "hard_solved": n_hard, "states": names,
            "max_sum": dict(zip(names, S.max(axis=0).tolist())) if len(S) else {},
            "p99_sum": dict(zip(names, np.percentile(S, 99, axis=0).tolist())) if len(S) else {},
            "penalty": m.settings.slack_penalty,
            "max_soft_slack_where_hard_solved": max(slacks) if slacks else math.nan}
