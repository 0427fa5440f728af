"""Numeric nonlinear HPEA plant, eqs. (1)-(9), with Karnopp stick-slip at a fixed step.

The right-hand side, the friction law (2), the pneumatic force (3) and the valve flows are
generated from :mod:`hpea_analysis.model.symbolic` (see :mod:`hpea_analysis.model.codegen`) and compiled
with numba; this module only adds the fixed-step integration and the event logic:

* **Stick-slip** (modelling choice, see the report): the load is *stuck* when its velocity is
  exactly zero and the applied force ``|F_p + F_e| <= F_sf``; it then holds position and
  velocity exactly, while the pneumatic states integrate with ``v = 0``. A sliding step
  evaluates (2) at every Runge-Kutta stage; a velocity that changes sign within a step, or
  ends inside the Karnopp band ``|v| < v_stick`` with ``|F| <= F_sf``, is set to zero
  (a stick event), so friction never reverses the motion and never adds energy.
* **End stops** at ``+/- L_S/2``: perfectly inelastic; position is clamped, outward velocity
  zeroed, and a force pushing into the stop is reacted by it.
* **Integration**: classical RK4 (default) or explicit Euler, step ``dt_plant``.

States ``[x_p, v, P_A, P_B, z_1..z_4]``, inputs ``[u_v1..u_v4, F_e]``; valve commands are
clipped to [0, 1] and ``F_e`` to ``+/- F_e_max`` at the plant's input (actuator saturation).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numba
import numpy as np

from hpea_analysis.model import _generated as G
from hpea_analysis.params import TABLE1, Params

__all__ = ["Plant", "PlantError", "domain_error", "advance_ws", "copy_into", "WORK_ROWS", "OK", "pneumatic_force_kernel", "equilibrium_state", "param_vector", "inputs_in_bounds",
           "N_STATES", "N_INPUTS", "STATE_NAMES", "INPUT_NAMES"]

STATE_NAMES = G.STATE_NAMES
INPUT_NAMES = G.INPUT_NAMES
N_STATES = len(STATE_NAMES)
N_INPUTS = len(INPUT_NAMES)

_jit = numba.njit(cache=True, nogil=True)
_rhs = _jit(G.rhs)
_friction = _jit(G.friction)
_pneumatic_force = _jit(G.pneumatic_force)
_chamber_masses = _jit(G.chamber_masses)
_valve_flows = _jit(G.valve_flows)
_rhs_flows_rows = _jit(G.rhs_flows_rows)
_pneumatic_force_row = _jit(G.pneumatic_force_row)

#: F_p of (3) as a compiled kernel ``f(x, pvec)`` (for compiled callers such as the closed loop).
pneumatic_force_kernel = _pneumatic_force

_IX = {n: i for i, n in enumerate(G.PARAM_NAMES)}
_I_FSF, _I_LS, _I_VSTICK, _I_FEMAX = _IX["F_sf"], _IX["L_S"], _IX["v_stick"], _IX["F_e_max"]

# status codes returned by the kernel
OK, NONFINITE = 0, 1


class PlantError(RuntimeError):
    """The plant left the physical domain (non-finite state or non-positive pressure)."""


def domain_error(out) -> PlantError:
    """The :class:`PlantError` for the offending state ``out`` (the kernels returned NONFINITE)."""
    return PlantError(f"plant state left the physical domain: {dict(zip(STATE_NAMES, out))}")


def param_vector(p: Params) -> np.ndarray:
    """Parameters in the order the generated kernels expect (``PARAM_NAMES``)."""
    return np.array([float(getattr(p, n)) for n in G.PARAM_NAMES], dtype=np.float64)


#: Rows of the work array ``w`` of :func:`_step`: current state, next state, RK4 stage
#: derivatives k1..k4, stage state, stage valve flows (the hot loop indexes ``w`` by row and
#: makes no array views: a view's reference counting costs more than a step's arithmetic).
_CUR, _NXT, _K1, _K2, _K3, _K4, _XS, _MF = range(8)


@_jit
def _step(w, u, p, dt, rk4, flows, track):
    """One fixed step from row ``_CUR`` of ``w`` into row ``_NXT``; if ``track``, adds the step's
    valve mass throughput [kg] to ``flows`` using the same quadrature weights as the state
    update (so mass balance closes).

    Stage ``s`` (four for RK4, one for Euler) evaluates friction (2) at the stage velocity, or
    holds a stuck load, and the generated right-hand side with the valve flows (6)-(7) at the
    stage state (row ``_CUR`` for the first stage, else ``_XS``) into row ``_K1 + s`` (flows
    into ``_MF``). The stages are a loop in this one function on purpose: a helper taking the
    arrays costs reference counts (atomic) per call, measured to be more than its arithmetic.
    """
    n = w.shape[1]
    half = 0.5 * p[_I_LS]
    Fa = _pneumatic_force_row(w, _CUR, p) + u[4]
    v0 = w[_CUR, 1]
    hold = False
    if v0 == 0.0:
        if abs(Fa) <= p[_I_FSF]:
            hold = True
        elif (w[_CUR, 0] >= half and Fa > 0.0) or (w[_CUR, 0] <= -half and Fa < 0.0):
            hold = True  # pushed into an end stop: the stop reacts
    n_stages = 4 if rk4 else 1
    for s in range(n_stages):
        ix = _CUR if s == 0 else _XS
        io = _K1 + s
        Fa_s = _pneumatic_force_row(w, ix, p) + u[4]
        F_f = -Fa_s if hold else _friction(w[ix, 1], Fa_s, p)
        _rhs_flows_rows(w, ix, u, F_f, p, io, _MF)
        if hold:
            w[io, 0] = 0.0
            w[io, 1] = 0.0
        if track:
            # quadrature weights of the state update: RK4 dt/6, dt/3, dt/3, dt/6; Euler dt
            c = dt if not rk4 else (dt / 6.0 if (s == 0 or s == 3) else dt / 3.0)
            for j in range(4):
                flows[j] += c * w[_MF, j]
        if rk4 and s < 3:
            h = 0.5 * dt if s < 2 else dt
            for i in range(n):
                w[_XS, i] = w[_CUR, i] + h * w[io, i]
    if rk4:
        for i in range(n):
            w[_NXT, i] = w[_CUR, i] + dt / 6.0 * (w[_K1, i] + 2.0 * w[_K2, i] + 2.0 * w[_K3, i]
                                                  + w[_K4, i])
    else:
        for i in range(n):
            w[_NXT, i] = w[_CUR, i] + dt * w[_K1, i]
    if not hold:
        v1 = w[_NXT, 1]
        # stick events: velocity reversal within the step, or a break-away against the force
        if v0 != 0.0 and v1 * v0 < 0.0:
            w[_NXT, 1] = 0.0
        elif v0 == 0.0 and v1 * Fa < 0.0:
            w[_NXT, 1] = 0.0
        elif abs(v1) < p[_I_VSTICK]:
            Fa1 = _pneumatic_force_row(w, _NXT, p) + u[4]
            if abs(Fa1) <= p[_I_FSF]:
                w[_NXT, 1] = 0.0
    # end stops (inelastic)
    if w[_NXT, 0] > half:
        w[_NXT, 0] = half
        if w[_NXT, 1] > 0.0:
            w[_NXT, 1] = 0.0
    elif w[_NXT, 0] < -half:
        w[_NXT, 0] = -half
        if w[_NXT, 1] < 0.0:
            w[_NXT, 1] = 0.0
    for i in range(n):
        if not np.isfinite(w[_NXT, i]):
            return NONFINITE
    if w[_NXT, 2] <= 0.0 or w[_NXT, 3] <= 0.0:
        return NONFINITE
    return OK


@_jit
def inputs_in_bounds(u, F_e_max):
    """True when ``u = [u_v1..u_v4, F_e]`` is finite, valves in [0, 1] and |F_e| <= F_e_max."""
    for i in range(4):
        if not (0.0 <= u[i] <= 1.0):  # also False for NaN
            return False
    return abs(u[4]) <= F_e_max  # False for NaN and inf


@_jit
def _clip_inputs(u, p, uc):
    for i in range(4):
        uc[i] = min(1.0, max(0.0, u[i]))
    fm = p[_I_FEMAX]
    uc[4] = min(fm, max(-fm, u[4]))


#: Rows of the work array of :func:`advance_ws`: current, next, k1..k4, stage state, flows.
WORK_ROWS = _MF + 1


@_jit
def copy_into(dst, src):  # pragma: no cover
    """``dst[i] = src[i]`` for every i of ``src`` (an element loop: slice assignment would
    compile numba's broadcasting and its error formatting, seconds of cold start)."""
    for i in range(src.shape[0]):
        dst[i] = src[i]


@_jit
def _advance_rows(uc, p, dt, n_steps, rk4, flows, track, ws):
    """``n_steps`` steps of :func:`_step` from row ``_CUR`` of ``ws``, the result in row
    ``_CUR``; returns ``OK``, or ``NONFINITE`` with the offending state in row ``_NXT``."""
    n = ws.shape[1]
    for _ in range(n_steps):
        st = _step(ws, uc, p, dt, rk4, flows, track)
        if st != OK:
            return st
        for i in range(n):
            ws[_CUR, i] = ws[_NXT, i]
    return OK


@_jit
def advance_ws(x, u, p, dt, n_steps, rk4, out, flows, track, uc, ws):
    """Integrate ``n_steps`` fixed steps with the input held; result into ``out`` (may be ``x``).

    With ``track``, the mass [kg] through valves 1-4 is added to ``flows``. ``uc`` (5) and
    ``ws`` (``WORK_ROWS`` x 8) are work arrays (the compiled closed loop allocates them once).
    Returns ``OK`` or ``NONFINITE`` (then ``out`` holds the offending state)."""
    _clip_inputs(u, p, uc)
    n = x.shape[0]
    for i in range(n):
        ws[_CUR, i] = x[i]
    st = _advance_rows(uc, p, dt, n_steps, rk4, flows, track, ws)
    row = _CUR if st == OK else _NXT
    for i in range(n):
        out[i] = ws[row, i]
    return st


@_jit
def _advance(x, u, p, dt, n_steps, rk4, out, flows, track):
    """:func:`advance_ws` with fresh work arrays."""
    return advance_ws(x, u, p, dt, n_steps, rk4, out, flows, track, np.empty(5),
                      np.empty((WORK_ROWS, x.shape[0])))


@_jit
def _protocol_step_rk4(x, u, p, dt, out):  # pragma: no cover
    """One RK4 step in the form of :attr:`PlantModel.compiled_step <hpea_analysis.model.protocol.PlantModel>`."""
    return _advance(x, u, p, dt, 1, True, out, np.zeros(4), False)


@_jit
def _protocol_step_euler(x, u, p, dt, out):  # pragma: no cover
    """One Euler step in the form of :attr:`PlantModel.compiled_step <hpea_analysis.model.protocol.PlantModel>`."""
    return _advance(x, u, p, dt, 1, False, out, np.zeros(4), False)


@_jit
def _run(x0, U, p, dt, substeps, rk4, X, M):
    """Open-loop run: input row k held for ``substeps`` steps; X[k] is the state after row k-1,
    M[k] the cumulative mass [kg] through valves 1-4 up to then. Returns the input row at which
    the state left the domain (X[k + 1] then holds the offending state), else -1."""
    n = x0.shape[0]
    ws = np.empty((WORK_ROWS, n))
    uc = np.empty(U.shape[1])
    flows = np.zeros(4)
    for i in range(n):
        X[0, i] = x0[i]
        ws[_CUR, i] = x0[i]
    for i in range(4):
        M[0, i] = 0.0
    for k in range(U.shape[0]):
        for i in range(U.shape[1]):
            uc[i] = U[k, i]
        _clip_inputs(uc, p, uc)
        st = _advance_rows(uc, p, dt, substeps, rk4, flows, True, ws)
        row = _CUR if st == OK else _NXT
        for i in range(n):
            X[k + 1, i] = ws[row, i]
        for i in range(4):
            M[k + 1, i] = flows[i]
        if st != OK:
            return k
    return -1


def equilibrium_state(p: Params = TABLE1, x_p: float = 0.0) -> np.ndarray:
    """Rest state at position ``x_p``: pressures of (16) (zero pneumatic force), valves closed."""
    from hpea_analysis.model.symbolic import operating_pressures, param_subs

    PA, PB = (float(e.subs(param_subs(p))) for e in operating_pressures())
    return np.array([x_p, 0.0, PA, PB, 0.0, 0.0, 0.0, 0.0])


@dataclass(frozen=True)
class Plant:
    """The nonlinear plant for one parameter set (picklable; kernels are module-level).

    Parameters
    ----------
    params : Params
        Parameter set (SI).
    dt : float, optional
        Integration step [s]; default ``params.dt_plant`` (0.5 ms, Table 1).
    """

    params: Params = TABLE1
    dt: float | None = None

    # the plant protocol (hpea_analysis.model.protocol.PlantModel)
    state_names = STATE_NAMES
    input_names = INPUT_NAMES

    @property
    def step_size(self) -> float:
        return self.params.dt_plant if self.dt is None else self.dt

    def parameters(self) -> dict[str, float]:
        """The numeric parameters by name (SI), in the kernels' order."""
        return dict(zip(G.PARAM_NAMES, self._p.tolist()))

    def input_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Valves in [0, 1], ``|F_e| <= F_e_max``."""
        Fe = float(self.params.F_e_max)
        return np.array([0.0, 0.0, 0.0, 0.0, -Fe]), np.array([1.0, 1.0, 1.0, 1.0, Fe])

    def rest_state(self, position: float) -> np.ndarray:
        """At rest at ``position`` with the pressures of (16) (:func:`equilibrium_state`)."""
        return equilibrium_state(self.params, float(position))

    def step(self, x, u) -> np.ndarray:
        """One step of :attr:`step_size` (:meth:`advance`)."""
        return self.advance(x, u, n_steps=1)

    def measure(self, x) -> dict[str, float]:
        """Position, velocity, chamber pressures and the pneumatic force (3) they give."""
        return {"x_p": float(x[0]), "v": float(x[1]), "P_A": float(x[2]), "P_B": float(x[3]),
                "F_p": self.pneumatic_force(x)}

    @property
    def compiled_step(self):
        """The step as a compiled kernel ``(x, u, p, dt, out) -> status``."""
        return _protocol_step_rk4 if self._rk4 else _protocol_step_euler

    @property
    def compiled_parameters(self) -> np.ndarray:
        """``p`` of :attr:`compiled_step`."""
        return self._p

    @cached_property
    def _p(self) -> np.ndarray:
        """Parameter vector of the kernels (built once per Plant)."""
        return param_vector(self.params)

    def advance(self, x, u, duration: float | None = None, n_steps: int | None = None,
                pvec: np.ndarray | None = None, flows: np.ndarray | None = None) -> np.ndarray:
        """State after holding input ``u`` for ``duration`` seconds (or ``n_steps`` steps).

        If ``flows`` (a float array of 4) is given, the air mass [kg] passed by valves 1-4
        during the interval is added to it.

        Raises
        ------
        PlantError
            If the state becomes non-finite or a pressure non-positive.
        """
        if n_steps is None:
            n_steps = int(round((duration if duration is not None else self.step_size) / self.step_size))
        x = np.ascontiguousarray(x, dtype=np.float64)
        u = np.ascontiguousarray(u, dtype=np.float64)
        if x.shape != (N_STATES,) or u.shape != (N_INPUTS,):
            raise ValueError(f"state must have shape ({N_STATES},), input ({N_INPUTS},)")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
            raise ValueError("state and input must be finite")
        out = np.empty(N_STATES)
        track = flows is not None
        acc = flows if track else np.zeros(4)
        st = _advance(x, u, self._p if pvec is None else pvec, self.step_size, n_steps,
                      self._rk4, out, acc, track)
        if st != OK:
            raise domain_error(out)
        return out

    @property
    def kernel_args(self) -> tuple[np.ndarray, float, bool]:
        """``(pvec, dt, rk4)`` for :func:`advance_ws` (compiled callers)."""
        return self._p, self.step_size, self._rk4

    @cached_property
    def _rk4(self) -> bool:
        return self.params.integrator == "rk4"

    def advance_into(self, x: np.ndarray, u: np.ndarray, out: np.ndarray, flows: np.ndarray,
                     n_steps: int = 1) -> np.ndarray:
        """Fast path of :meth:`advance` for the closed loop: ``n_steps`` steps into ``out``
        (which may be ``x`` itself), valve mass added to ``flows``.

        No shape or finiteness checks: the caller passes float64 arrays of shapes (8,), (5,),
        (8,), (4,) and has vetted ``u`` (the closed loop checks every applied input).

        Raises
        ------
        PlantError
            If the state becomes non-finite or a pressure non-positive.
        """
        if _advance(x, u, self._p, self.step_size, n_steps, self._rk4, out, flows, True) != OK:
            raise domain_error(out)
        return out

    def run(self, x0, U, hold: float | None = None, with_mass: bool = False):
        """Open-loop response to input rows ``U`` (shape (N, 5)), each held for ``hold`` s.

        Returns the state trajectory, shape (N + 1, 8), and with ``with_mass`` also the
        cumulative air mass through valves 1-4, shape (N + 1, 4) [kg].
        """
        hold = self.step_size if hold is None else hold
        substeps = int(round(hold / self.step_size))
        U = np.ascontiguousarray(U, dtype=np.float64)
        if U.ndim != 2 or U.shape[1] != N_INPUTS or not np.all(np.isfinite(U)):
            raise ValueError("U must be a finite array of shape (N, 5)")
        X = np.empty((U.shape[0] + 1, N_STATES))
        M = np.empty((U.shape[0] + 1, 4))
        k = _run(np.asarray(x0, dtype=np.float64), U, self._p, self.step_size, substeps,
                 self.params.integrator == "rk4", X, M)
        if k >= 0:
            raise PlantError(f"plant state left the physical domain at input row {k}")
        return (X, M) if with_mass else X

    def pneumatic_force(self, x) -> float:
        """F_p of eq. (3) [N]."""
        return float(_pneumatic_force(np.asarray(x, dtype=np.float64), self._p))

    def chamber_masses(self, x) -> tuple[float, float]:
        """Air mass in chambers A and B [kg]."""
        return tuple(float(m) for m in _chamber_masses(np.asarray(x, dtype=np.float64), self._p))

    def valve_flows(self, x) -> np.ndarray:
        """Mass flows of valves 1-4 [kg/s] at state ``x``."""
        return np.array(_valve_flows(np.asarray(x, dtype=np.float64), self._p))

    def friction(self, v: float, F_applied: float) -> float:
        """Friction (2) [N]."""
        return float(_friction(float(v), float(F_applied), self._p))

    def rhs(self, x, u, F_f: float) -> np.ndarray:
        """dx/dt with friction ``F_f`` given (no input clipping)."""
        out = np.empty(N_STATES)
        _rhs(np.asarray(x, dtype=np.float64), np.asarray(u, dtype=np.float64), float(F_f), self._p,
             out)
        return out
