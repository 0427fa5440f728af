"""The interface between the closed loop (:mod:`hpea_analysis.sim.loop`) and the controllers.

A controller runs at its own period ``Ts``. At each of its samples the closed loop gives it an
:class:`Observation` and receives a :class:`Command`. The loop never asks a controller for its
name: it asks what the controller *is*, through the :class:`Controller` protocol:

* its :class:`CommandSpace`: ``kind == "valves"`` (MPC1: the four valves and F_e directly),
  ``kind == "force"`` (MPC2, MPC3, linear: the desired pneumatic force F_p,d and F_e; the
  closed loop then runs the inner PI pressure loop (20)-(22),
  :class:`~hpea_analysis.control.pressure.PressureController`) or ``kind == "input"`` (a
  user's plant: its own input vector, applied directly), the hard bounds of a command and,
  when the controller has them, the rate bounds of (19);
* its ``previous_input``: what the rate bounds of its first move are measured from;
* its :meth:`Controller.stats`: counts the loop reports (QP tolerance retries).

Every command reports what happened on the way in a typed :class:`CommandInfo`: solver status,
iterations, solver time, whether a fallback was taken; the wall-clock time of the call is
measured by the closed loop, not by the controller.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from hpea_analysis.constants import CONTROLLER_NAMES, MPC_NAMES

if TYPE_CHECKING:  # pragma: no cover
    from hpea_analysis.params import Params

__all__ = ["CONTROLLER_NAMES", "MPC_NAMES", "Observation", "Command", "CommandInfo", "CommandSpace", "ControllerStats", "Controller",
           "KIND_VALVES", "KIND_FORCE", "KIND_INPUT", "KIND_COMMANDS", "FALLBACK_NONE", "FALLBACK_SHIFT",
           "FALLBACK_HOLD"]

#: Command kinds: the four valves and F_e, the desired pneumatic force F_p,d and F_e, or the
#: plant's own input vector (a user's plant, applied as it is).
KIND_VALVES = "valves"
KIND_FORCE = "force"
KIND_INPUT = "input"
KIND_COMMANDS = (KIND_VALVES, KIND_FORCE, KIND_INPUT)

FALLBACK_NONE = ""
FALLBACK_SHIFT = "shifted_plan"  # previous solution shifted by one sample
FALLBACK_HOLD = "hold"  # previous applied input held


@dataclass(frozen=True)
class Observation:
    """What a controller sees at sample time ``t`` [s].

    Parameters
    ----------
    t : float
        Time [s].
    x_p, v : float
        Measured position [m] and velocity [m/s].
    P_A, P_B : float
        Measured absolute chamber pressures [Pa].
    F_p : float
        Pneumatic force from the measured pressures, eq. (3) [N].
    x_d, v_d, a_d : ndarray
        Reference position [m], velocity [m/s], acceleration [m/s^2] at this sample and the
        next samples of the controller's own period (preview, length >= 1; MPCs get N_p + 1).
    """

    t: float
    x_p: float
    v: float
    P_A: float
    P_B: float
    F_p: float
    x_d: np.ndarray
    v_d: np.ndarray
    a_d: np.ndarray

    @classmethod
    def from_state(cls, params: "Params", x, x_d, v_d=None, a_d=None, t: float = 0.0,
                   F_p: float | None = None) -> "Observation":
        """An observation of plant state ``x`` with reference preview ``x_d``.

        Parameters
        ----------
        params : Params
            Plant parameters (areas for the pneumatic force, eq. (3)).
        x : sequence of float
            ``[x_p, v, P_A, P_B, ...]``: position [m], velocity [m/s] and absolute chamber
            pressures [Pa] (a full 8-state plant vector is accepted; the spool states are
            not observed).
        x_d : array_like
            Reference position preview [m] (length >= 1).
        v_d, a_d : array_like, optional
            Reference velocity [m/s] and acceleration [m/s^2] previews; default zeros.
        t : float
            Sample time [s].
        F_p : float, optional
            Pneumatic force [N]; default from the pressures by eq. (3).
        """
        from hpea_analysis.model.plant import Plant

        x_p, v, P_A, P_B = (float(c) for c in list(x)[:4])
        x_d = np.asarray(x_d, dtype=float)
        if F_p is None:
            F_p = Plant(params).pneumatic_force(np.array([x_p, v, P_A, P_B, 0, 0, 0, 0], dtype=float))
        z = np.zeros_like(x_d)
        v_d = z if v_d is None else np.asarray(v_d, dtype=float)
        a_d = z if a_d is None else np.asarray(a_d, dtype=float)
        return cls(t=float(t), x_p=x_p, v=v, P_A=P_A, P_B=P_B, F_p=float(F_p), x_d=x_d,
                   v_d=v_d, a_d=a_d)


@dataclass(frozen=True, eq=False)
class CommandSpace:
    """What a controller commands and within which bounds.

    Parameters
    ----------
    kind : {"valves", "force", "input"}
        ``"valves"``: ``u = [u_v1, u_v2, u_v3, u_v4, F_e]`` applied to the plant directly;
        ``"force"``: ``u = [F_p,d, F_e]``, the closed loop runs the inner PI pressure loop
        (20)-(22) on F_p,d; ``"input"``: ``u`` is the plant's own input vector, applied
        directly (a user's plant).
    lower, upper : ndarray
        Hard bounds of each command component (valves [0, 1] [1], F_e [N], F_p,d [N]; the
        plant's input units for ``"input"``).
    rate_lower, rate_upper : ndarray or None
        Bounds of the change of the applied command between two samples, (19) [input units];
        None when the controller has none. When given, the closed loop checks every move
        against them (V8, ``RATE_TOL``).
    """

    kind: str
    lower: np.ndarray
    upper: np.ndarray
    rate_lower: np.ndarray | None = None
    rate_upper: np.ndarray | None = None

    def __post_init__(self):
        if self.kind not in KIND_COMMANDS:
            raise ValueError(f"unknown command kind {self.kind!r}; expected one of {list(KIND_COMMANDS)}")
        for name in ("lower", "upper", "rate_lower", "rate_upper"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, np.asarray(v, dtype=float))
        if (self.rate_lower is None) != (self.rate_upper is None):
            raise ValueError("rate_lower and rate_upper must be given together")

    @property
    def size(self) -> int:
        """Number of command components."""
        return len(self.lower)

    @property
    def has_rate_bounds(self) -> bool:
        return self.rate_lower is not None

    @classmethod
    def valves(cls, params: "Params") -> "CommandSpace":
        """Valves in [0, 1] and |F_e| <= F_e_max (MPC1)."""
        p = params
        return cls(KIND_VALVES, np.array([0.0, 0.0, 0.0, 0.0, -p.F_e_max]),
                   np.array([1.0, 1.0, 1.0, 1.0, p.F_e_max]))

    @classmethod
    def force(cls, params: "Params", rate_lower=None, rate_upper=None) -> "CommandSpace":
        """F_p,d in [F_p_min, F_p_max] (what the pressures allow) and |F_e| <= F_e_max."""
        p = params
        return cls(KIND_FORCE, np.array([p.F_p_min, -p.F_e_max]), np.array([p.F_p_max, p.F_e_max]),
                   rate_lower, rate_upper)


@dataclass(frozen=True)
class CommandInfo:
    """Per-sample figures a controller reports with its command (None / NaN: not reported).

    Parameters
    ----------
    qp_status : str
        The QP solver's own status text ("" without a solver, "not_called" when the QP was
        not solved).
    iterations : int or None
        Solver iterations.
    solve_time_us, update_time_us, run_time_us : float or None
        Solver-reported times [us].
    max_bound_violation : float or None
        Largest bound excess of the accepted QP answer [scaled input units].
    kkt_max_rel : float or None
        Largest relative KKT residual of the answer.
    slack_max : float or None
        Largest soft-state-bound slack.
    message : str
        Solver or controller message.
    retried : bool
        The QP was solved again with tighter tolerances.
    reference_padded : bool
        The reference preview was shorter than the horizon and padded with its last value.
    plan_index : int or None
        Index of the applied input in the current plan (-1: none).
    applied_clip : float or None
        Excess of the accepted answer beyond an input bound, removed before applying.
    step_time_us : float or None
        The controller's own wall-clock time of the step [us].
    overrun : bool
        ``step_time_us`` exceeded the controller's time budget.
    saturated : bool
        The control law's output was saturated at the actuator limits.
    F_pd_unsat, F_e_unsat : float or None
        Unsaturated law outputs [N] (linear controller).
    state_bound_stage : str
        Soft state bounds (MPC): "" the soft QP's slack was zero; "hard" it was not and the
        hard-bounded QP's answer was applied; "soft" the hard QP was not solved (infeasible)
        and the soft answer was applied.
    """

    qp_status: str = ""
    iterations: int | None = None
    solve_time_us: float | None = None
    update_time_us: float | None = None
    run_time_us: float | None = None
    max_bound_violation: float | None = None
    kkt_max_rel: float | None = None
    slack_max: float | None = None
    message: str = ""
    retried: bool = False
    reference_padded: bool = False
    plan_index: int | None = None
    applied_clip: float | None = None
    step_time_us: float | None = None
    overrun: bool = False
    saturated: bool = False
    F_pd_unsat: float | None = None
    F_e_unsat: float | None = None
    state_bound_stage: str = ""

    def to_dict(self) -> dict[str, Any]:
        """The fields by name (for logs and JSON)."""
        return asdict(self)


@dataclass(frozen=True)
class ControllerStats:
    """Counts a controller keeps across its samples, read by the closed loop.

    Parameters
    ----------
    qp_retries : int
        QP solves repeated with tighter tolerances since the controller was built (the loop
        reports the increase over a run).
    """

    qp_retries: int = 0


@dataclass(frozen=True)
class Command:
    """A controller's output for one sample.

    ``u`` is ``[u_v1, u_v2, u_v3, u_v4, F_e]`` for ``kind == "valves"``, ``[F_pd, F_e]`` for
    ``kind == "force"`` and the plant's input vector for ``kind == "input"``. ``status`` is the
    solver's status text ("solved" for a QP solved and verified, "n/a" for a controller without
    a solver). ``fallback`` names the fallback taken (empty when none). ``info`` holds further
    per-sample figures (:class:`CommandInfo`).
    """

    u: np.ndarray
    kind: str
    status: str = "n/a"
    fallback: str = FALLBACK_NONE
    info: CommandInfo = field(default_factory=CommandInfo)


class Controller(Protocol):
    """What the closed loop needs of a controller (it never asks for the name)."""

    name: str  # for results and messages only
    Ts: float  # sampling period [s]
    horizon: int  # samples of reference preview needed beyond the current one (0 for linear)

    @property
    def command_space(self) -> CommandSpace:
        """Kind, hard bounds and (optional) rate bounds of the commands."""

    @property
    def previous_input(self) -> np.ndarray:
        """The input the rate bounds of the next move are measured from (after ``reset``:
        the input assumed applied before the first sample)."""

    def reset(self) -> None:
        """Forget all internal state (called once before a run)."""

    def step(self, obs: Observation) -> Command:
        """Compute the command for one sample; never return a non-finite command."""

    def stats(self) -> ControllerStats:
        """Counts kept across samples (QP retries)."""
