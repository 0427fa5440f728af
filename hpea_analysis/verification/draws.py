"""Seeded draws over the operating envelope: observations, QP samples, plant parameters,
closed-loop cases and Jacobian points, and the helpers that read a QP plan (V2, V6-V11, V20).

Every draw takes a numpy generator; every figure built from them is a pure function of the
parameters and the seed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from hpea_analysis.constants import MPC_NAMES
from hpea_analysis.control.base import Observation
from hpea_analysis.params import TABLE1, Params

__all__ = ["MPC_NAMES", "draw_sample", "model_data", "plan_excess",
           "hard_qp_feasible", "perturbed_params", "RunCase", "OBS_ARRAYS", "OBS_FIELDS",
           "bad_observation", "draw_jacobian_point", "PLANT_VARIANTS", "variant_params"]


def draw_sample(rng: np.random.Generator, mpc, p: Params, near_bounds: bool = False):
    """A random QP sample for ``mpc`` over the operating envelope: ``(obs, u_prev)``.

    Position within the stroke, velocity within +/-0.5 m/s, chamber pressures in
    [P_atm, P_s] (``near_bounds``: within 3 % of the range of a bound, on either side, and the
    position near a stop moving towards it), a reference preview of N_p + 1 samples (constant,
    ramp or sine, within the stroke) and a previous input within the input bounds (absolute).
    """
    half = 0.5 * p.L_S
    span = p.P_s - p.P_atm
    if near_bounds:
        side = rng.choice([-1.0, 1.0])
        x_p = side * half * rng.uniform(0.9, 1.0)
        v = side * rng.uniform(0.0, 0.6)
        P = []
        for _ in range(2):
            edge = p.P_atm if rng.random() < 0.5 else p.P_s
            P.append(edge + rng.uniform(-0.03, 0.03) * span)
        P_A, P_B = max(P[0], 0.5 * p.P_atm), max(P[1], 0.5 * p.P_atm)
    else:
        x_p = rng.uniform(-0.93, 0.93) * half
        v = rng.uniform(-0.5, 0.5)
        P_A, P_B = rng.uniform(p.P_atm, p.P_s, 2)
    N = mpc.horizon
    k = np.arange(N + 1) * mpc.Ts
    shape = rng.integers(3)
    x0 = float(np.clip(x_p + rng.uniform(-0.05, 0.05), -0.95 * half, 0.95 * half))
    if shape == 0:
        x_d = np.full(N + 1, x0)
    elif shape == 1:
        x_d = x0 + rng.uniform(-0.4, 0.4) * k
    else:
        x_d = x0 + rng.uniform(0.0, 0.05) * np.sin(2 * np.pi * rng.uniform(0.5, 5.0) * k + rng.uniform(0, 6.3))
    x_d = np.clip(x_d, -half, half)
    lo, hi = np.asarray(mpc.settings.u_min, float), np.asarray(mpc.settings.u_max, float)
    u_prev = lo + rng.random(lo.size) * (hi - lo)
    return Observation.from_state(p, (x_p, v, P_A, P_B), x_d), u_prev


def model_data(mpc, obs, u_prev_abs):
    x = mpc.observation_to_state(obs)
    r, _ = mpc.reference_stack(obs)
    return x, r, np.asarray(u_prev_abs, float) - np.asarray(mpc.model.u_op, float)


def plan_excess(mpc, sol, u_prev_abs) -> tuple[float, float]:
    """Largest excess of a QP plan beyond the input bounds, in fractions of each input's scale
    (V7), and beyond the rate bounds (19) in input units [N] (V8; 0 without rate bounds)."""
    s = mpc.settings
    U = np.asarray(sol.u_plan, float) + np.asarray(mpc.model.u_op, float)
    sc = np.asarray(s.input_scale, float)
    lo, hi = np.asarray(s.u_min, float), np.asarray(s.u_max, float)
    ex_u = float(max(np.max((U - hi) / sc), np.max((lo - U) / sc), 0.0))
    ex_d = 0.0
    if s.du_min is not None:
        dU = np.diff(np.vstack([np.asarray(u_prev_abs, float)[None, :], U]), axis=0)
        ex_d = float(max(np.max(dU - np.asarray(s.du_max, float)),
                         np.max(np.asarray(s.du_min, float) - dU), 0.0))
    return ex_u, ex_d


def hard_qp_feasible(mpc, x, r, u_prev_model) -> bool | None:
    """Exact feasibility of the hard-constrained QP of ``mpc`` at one sample (V9), by a linear
    program (scipy HiGHS) on its constraint rows; None when the LP solver gives no verdict."""
    from scipy.optimize import linprog

    q, _ = mpc.hard_qp()
    u_prev_c = np.clip(u_prev_model, mpc._ul, mpc._uh)
    _, hl, hu = q.vectors(q.theta(x, r, u_prev_c))
    A, b = [], []
    for i in range(q.m):
        if np.isfinite(hu[i]):
            A.append(q.G[i]); b.append(hu[i])
        if np.isfinite(hl[i]):
            A.append(-q.G[i]); b.append(-hl[i])
    bounds = [(lo if np.isfinite(lo) else None, hi if np.isfinite(hi) else None)
              for lo, hi in zip(q.x_l, q.x_u)]
    res = linprog(np.zeros(q.n), A_ub=np.array(A) if A else None, b_ub=np.array(b) if b else None,
                  bounds=bounds, method="highs")
    if res.status == 0:
        return True
    if res.status == 2:
        return False
    return None


def perturbed_params(rng: np.random.Generator, p: Params = TABLE1) -> Params:
    """Plant parameters perturbed within physical ranges (the controller's model is kept at
    the nominal mass and friction by :func:`nominal_model_settings`): load mass 0.7-1.5x,
    viscous friction 0.7-1.4x, static friction 0.6-1.4x with the kinetic/static ratio
    0.6-0.9, supply pressure 3.5-4.8 bar absolute (the controller knows P_s)."""
    m_L = p.m_L * rng.uniform(0.7, 1.5)
    C_v = p.C_v * rng.uniform(0.7, 1.4)
    F_sf = p.F_sf * rng.uniform(0.6, 1.4)
    F_kf = F_sf * rng.uniform(0.6, 0.9)
    P_s = rng.uniform(3.5e5, 4.8e5)
    return p.replace(m_L=m_L, C_v=C_v, F_sf=F_sf, F_kf=F_kf, P_s=P_s)


#: Named plant variants of the property tests (tests/test_properties_mpc.py,
#: tests/test_offset_free_properties.py): factors on Table 1's load mass, viscous friction and
#: static friction, and the supply pressure [Pa]; the controllers keep the nominal model mass
#: and friction (m_L_hat, C_v_hat).
PLANT_VARIANTS = {
    "nominal": (1.0, 1.0, 1.0, TABLE1.P_s),
    "heavy_sticky": (1.5, 1.4, 1.4, 4.8e5),
    "light_slippery": (0.7, 0.7, 0.6, 3.5e5),
    "heavy_low_supply": (1.4, 0.8, 1.2, 3.6e5),
    "light_high_supply": (0.75, 1.3, 0.8, 4.8e5),
}


def variant_params(key: str, p: Params = TABLE1) -> Params:
    """The plant of variant ``key`` of :data:`PLANT_VARIANTS` (kinetic friction 0.72 x static)."""
    fm, fc, fs, Ps = PLANT_VARIANTS[key]
    F_sf = p.F_sf * fs
    return p.replace(m_L=p.m_L * fm, C_v=p.C_v * fc, F_sf=F_sf, F_kf=0.72 * F_sf, P_s=Ps)


@dataclass(frozen=True)
class RunCase:
    """The random inputs of one closed-loop run (V10), as fractions of their ranges.

    Reference: starts at ``start`` x L_S/2, steps at t = 0 to ``target`` x L_S/2 for
    ``t1`` of the run, then a sine of ``freq`` Hz whose amplitude is ``amp`` of what the
    stroke leaves. Plant: position ``dx0`` [m] off the start, velocity ``v0`` [m/s], chamber
    pressures at fractions ``pA``, ``pB`` of [P_atm + 5 kPa, P_s - 5 kPa], spools closed.
    Controller: previous input at fractions ``u0`` of each input's range.
    """

    start: float = 0.0
    target: float = 0.3
    amp: float = 0.5
    freq: float = 1.0
    t1: float = 0.4
    dx0: float = 0.0
    v0: float = 0.0
    pA: float = 0.5
    pB: float = 0.5
    u0: tuple = (0.5, 0.5, 0.5, 0.5, 0.5)

    @staticmethod
    def draw(rng: np.random.Generator) -> "RunCase":
        return RunCase(start=rng.uniform(-0.6, 0.6), target=rng.uniform(-0.8, 0.8), amp=rng.uniform(0, 1),
                       freq=rng.uniform(0.5, 4.0), t1=rng.uniform(0.2, 0.6), dx0=rng.uniform(-0.02, 0.02),
                       v0=rng.uniform(-0.3, 0.3), pA=rng.uniform(0, 1), pB=rng.uniform(0, 1),
                       u0=tuple(rng.uniform(0, 1, 5)))

    def scenario(self, p: Params, n_samples: int, Ts: float):
        from hpea_analysis.sim.scenarios import Scenario, Segment

        half = 0.5 * p.L_S
        target = self.target * half
        amp = self.amp * max(0.0, 0.93 * half - abs(target))
        T = n_samples * Ts
        t1 = self.t1 * T
        return Scenario((Segment("step", t1, to=target),
                         Segment("sine", T - t1 + Ts, amplitude=amp, frequency=self.freq)),
                        self.start * half, "random", "V10 random reference")

    def x0(self, p: Params) -> tuple:
        half = 0.5 * p.L_S
        lo, hi = p.P_atm + 5e3, p.P_s - 5e3
        return (float(np.clip(self.start * half + self.dx0, -half, half)), float(self.v0),
                lo + self.pA * (hi - lo), lo + self.pB * (hi - lo), 0.0, 0.0, 0.0, 0.0)

    def u_prev(self, settings) -> np.ndarray:
        lo, hi = np.asarray(settings.u_min, float), np.asarray(settings.u_max, float)
        return lo + np.asarray(self.u0[:lo.size], float) * (hi - lo)


OBS_ARRAYS = ("x_d", "v_d", "a_d")
OBS_FIELDS = ("x_p", "v", "P_A", "P_B", "F_p") + OBS_ARRAYS


def bad_observation(obs, fld: str, value: float, index: int | None):
    if index is None:
        return dataclasses.replace(obs, **{fld: value})
    a = np.array(getattr(obs, fld), dtype=float)
    a[index] = value
    return dataclasses.replace(obs, **{fld: a})


def draw_jacobian_point(rng: np.random.Generator, p: Params):
    """A plant state and input away from the kinks of (2), (6), (7): moving load (|v| >= 0.05
    m/s), spools in [0.1, 0.9], chamber pressures in [1.15 P_atm, 0.9 P_s] with each pressure
    ratio of (6) at least 3 % away from P_cr and from 1, and a friction force."""
    Pcr = p.P_cr
    while True:
        PA, PB = rng.uniform(1.15 * p.P_atm, 0.9 * p.P_s, 2)
        ratios = [PA / p.P_s, p.P_atm / PA, PB / p.P_s, p.P_atm / PB]
        if all(abs(r - Pcr) > 0.03 and abs(r - 1) > 0.03 for r in ratios):
            break
    v = rng.choice([-1, 1]) * rng.uniform(0.05, 0.8)
    x = np.array([rng.uniform(-0.12, 0.12), v, PA, PB, *rng.uniform(0.1, 0.9, 4)])
    u = np.array([*rng.uniform(0.0, 1.0, 4), rng.uniform(-p.F_e_max, p.F_e_max)])
    return x, u, float(-np.sign(v) * p.F_kf - p.C_v * v)
