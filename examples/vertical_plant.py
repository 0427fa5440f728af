"""A plant of one's own: the HPEA mounted vertically, on another cylinder.

The payload now hangs on the rod (gravity ``m_L g`` against chamber A) and the cylinder is a
32 mm bore, 12 mm rod one with 20 mm dead-volume lengths instead of Table 1's. Everything is
written here, outside the package, through its public pieces only:

* the nonlinear plant from the package's sympy equations (1)-(9) with gravity added to (1),
  as a plain-Python step and as a numba-compiled one (:class:`VerticalPlant`, which follows
  ``hpea_analysis.model.protocol.PlantModel``);
* MPC3's linear model by the same sympy route (``model_from_sympy``), gravity giving its
  affine term;
* MPC3 and the linear controller of the paper built for this cylinder, run by
  ``hpea_analysis.simulate``.

Run ``python examples/vertical_plant.py`` (``--python`` for the plain-Python plant,
``--duration`` to shorten the paper's trajectory).
"""

from __future__ import annotations

import argparse
import functools
import math
import time

import numba
import numpy as np
import sympy as sp

import hpea_analysis as hpea
from hpea_analysis.control.mpc import build_mpc
from hpea_analysis.control.settings import MPC3Settings
from hpea_analysis.model import symbolic as S
from hpea_analysis.model.linear import model_from_sympy
from hpea_analysis.sim.options import SimOptions
from hpea_analysis.sim.plant_loop import PressureLoop

#: Standard gravity [m/s^2].
G = 9.81
#: The other cylinder: 32 mm bore, 12 mm rod, 20 mm dead-volume length per chamber.
BORE, ROD, DEAD_LENGTH = 0.032, 0.012, 0.020
CYLINDER = hpea.TABLE1.replace(A_A=math.pi / 4 * BORE ** 2,
                               A_B=math.pi / 4 * (BORE ** 2 - ROD ** 2), L_DV=DEAD_LENGTH)

_F_applied = sp.Symbol("F_applied", real=True)


def vertical_rhs() -> sp.Matrix:
    """(1)-(9) with gravity on the payload: ``dv/dt = (F_p + F_e + F_f)/m_L - g``."""
    f = S.plant_rhs()
    f[1] = f[1] - sp.Symbol("g", positive=True)
    return f


@functools.lru_cache(maxsize=None)  # one compile per cylinder and gravity, not per plant
def _functions(params, g: float, jit: bool):
    """The right-hand side, the pneumatic force (3) and the friction (2) of the vertical plant
    as plain functions of floats (numba-compiled with ``jit``)."""
    subs = {**S.param_subs(params), sp.Symbol("g", positive=True): g}
    args = [*S.STATES, *S.INPUTS, S.F_f]
    rhs = sp.lambdify(args, tuple(vertical_rhs().subs(subs)), modules="math", cse=True)
    force = sp.lambdify([S.P_A, S.P_B], S.pneumatic_force().subs(subs), modules="math")
    fric = sp.lambdify([S.v, _F_applied], S.friction(S.v, _F_applied).subs(subs), modules="math")
    if jit:
        rhs, force, fric = (numba.njit(fn) for fn in (rhs, force, fric))
    return rhs, force, fric


@functools.lru_cache(maxsize=None)
def _make_step(params, g: float, jit: bool):
    """One RK4 step ``step(x, u, p, dt, out) -> 0 | 1`` with the package plant's event logic:
    a load at rest sticks while the applied force (gravity included) is within the static
    friction, a velocity reversal within a step stops it, the end stops are inelastic."""
    rhs, force, fric = _functions(params, g, jit)
    mg = params.m_L * g
    F_sf, half, F_e_max, v_stick = params.F_sf, params.L_S / 2, params.F_e_max, params.v_stick

    def step(x, u, p, dt, out):
        uc = np.empty(5)
        for i in range(4):
            uc[i] = min(max(u[i], 0.0), 1.0)
        uc[4] = min(max(u[4], -F_e_max), F_e_max)
        Fa = force(x[2], x[3]) + uc[4] - mg
        stuck = x[1] == 0.0 and (abs(Fa) <= F_sf or (x[0] >= half and Fa > 0.0)
                                 or (x[0] <= -half and Fa < 0.0))
        k = np.empty((4, 8))
        xs = x.copy()
        for s in range(4):
            Fs = force(xs[2], xs[3]) + uc[4] - mg
            F_f = -Fs if stuck else fric(xs[1], Fs)
            d = rhs(xs[0], xs[1], xs[2], xs[3], xs[4], xs[5], xs[6], xs[7],
                    uc[0], uc[1], uc[2], uc[3], uc[4], F_f)
            for i in range(8):
                k[s, i] = d[i]
            if stuck:
                k[s, 0] = 0.0
                k[s, 1] = 0.0
            if s < 3:
                h = 0.5 * dt if s < 2 else dt
                for i in range(8):
                    xs[i] = x[i] + h * k[s, i]
        for i in range(8):
            out[i] = x[i] + dt / 6.0 * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i] + k[3, i])
        if not stuck:
            if x[1] != 0.0 and out[1] * x[1] < 0.0:
                out[1] = 0.0  # a reversal within the step: friction stops the load first
            elif abs(out[1]) < v_stick and abs(force(out[2], out[3]) + uc[4] - mg) <= F_sf:
                out[1] = 0.0  # Karnopp's band: slow enough, and friction holds it
        if out[0] > half:
            out[0], out[1] = half, min(out[1], 0.0)
        elif out[0] < -half:
            out[0], out[1] = -half, max(out[1], 0.0)
        for i in range(8):
            if not math.isfinite(out[i]):
                return 1
        return 0 if (out[2] > 0.0 and out[3] > 0.0) else 1

    return numba.njit(step) if jit else step


class VerticalPlant:
    """The vertical HPEA on :data:`CYLINDER` (a :class:`hpea_analysis.model.protocol.PlantModel`).

    Parameters
    ----------
    params : Params
        The actuator (default :data:`CYLINDER`).
    g : float
        Gravity on the payload [m/s^2].
    compiled : bool
        Give the loop a numba-compiled step (else only the plain-Python :meth:`step`).
    """

    state_names = ("x_p", "v", "P_A", "P_B", "z_1", "z_2", "z_3", "z_4")
    input_names = ("u_v1", "u_v2", "u_v3", "u_v4", "F_e")

    def __init__(self, params=CYLINDER, g: float = G, compiled: bool = True):
        self.params, self.g = params, float(g)
        self._python_step = _make_step(params, self.g, jit=False)
        self._force = _functions(params, self.g, jit=False)[1]
        self.compiled_step = _make_step(params, self.g, jit=True) if compiled else None
        self.compiled_parameters = np.zeros(1) if compiled else None

    @property
    def step_size(self) -> float:
        return self.params.dt_plant

    def parameters(self) -> dict[str, float]:
        return {**{n: float(getattr(self.params, n)) for n in S.PARAM_NAMES}, "g": self.g}

    def input_bounds(self):
        Fe = self.params.F_e_max
        return np.array([0.0, 0.0, 0.0, 0.0, -Fe]), np.array([1.0, 1.0, 1.0, 1.0, Fe])

    def rest_state(self, position: float) -> np.ndarray:
        """At ``position`` with the pressures of the distributor (20) holding the payload."""
        subs = S.param_subs(self.params)
        PA, PB = (float(e.subs(subs).subs(S.F_pd, self.params.m_L * self.g))
                  for e in S.pressure_distributor())
        return np.array([position, 0.0, PA, PB, 0.0, 0.0, 0.0, 0.0])

    def step(self, x, u) -> np.ndarray:
        out = np.empty(8)
        self._python_step(np.asarray(x, float), np.asarray(u, float), None, self.step_size, out)
        return out

    def measure(self, x) -> dict[str, float]:
        return {"x_p": float(x[0]), "v": float(x[1]), "P_A": float(x[2]), "P_B": float(x[3]),
                "F_p": float(self._force(x[2], x[3]))}

    def inner_loop(self, period):
        return PressureLoop(self.params, period)


def vertical_mpc3_model(params=CYLINDER, g: float = G, settings: MPC3Settings | None = None):
    """MPC3's model (24)-(25) with gravity, by the package's sympy route: affine term ``-g T_s``."""
    cs = settings or MPC3Settings()
    xs, us, f, out = S.mpc3_model()
    f = sp.Matrix(f)
    f[1] = f[1] - g
    return model_from_sympy("mpc3_vertical", xs, us, f, out,
                            S.param_subs(params, cs.symbol_values(params)), cs.Ts,
                            output_names=("x_p",))


def controllers(params=CYLINDER, g: float = G) -> dict:
    """MPC3 on the vertical model, and the paper's linear controller, for this cylinder."""
    return {"mpc3": build_mpc("mpc3", params, vertical_mpc3_model(params, g)),
            "linear": hpea.build("linear", params)}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--python", action="store_true", help="the plain-Python plant step")
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds (default all)")
    a = ap.parse_args(argv)
    plant = VerticalPlant(compiled=not a.python)
    out = {}
    for name, ctrl in controllers().items():
        t0 = time.perf_counter()
        r = hpea.simulate(plant, ctrl, hpea.paper_scenario(), SimOptions(duration=a.duration))
        out[name] = r
        print(f"{name:7s} RMSE {1e3 * r.rmse():7.2f} mm  completed {r.completed}  "
              f"out-of-bounds inputs {r.counters['applied_out_of_bounds']}  "
              f"fallbacks {r.counters['fallbacks']}  ({time.perf_counter() - t0:.1f} s)")
    return out


if __name__ == "__main__":
    main()
