"""Linearization accuracy (V13) and identification of the pneumatic force lag kappa of (24).

Prediction error maps
---------------------
Each linear prediction model is compared with the nonlinear plant over the operating
envelope. An *experiment* starts the plant at a state of the envelope, holds an input
for ``n`` controller samples (``n = 1``: one-step, ``n = N_p``: horizon) and compares the
plant's pneumatic force F_p (3) and position x_p at the sample instants with the model's
prediction from the same start:

* MPC1 (``mpc1``, Table 1 lambda_8; and ``mpc1_secant``, the same model with lambda_8 set
  to the secant of the plant's orifice fit (7), our variant that separates the lambda_8
  scale from the linearization proper) predicts from the valve commands directly. The
  spool starts at the commanded opening (assumption 2 of Section 3.1: z = u_v).
* MPC2 and MPC3 predict from F_p,d; the plant runs with the real inner PI pressure loop
  (20)-(22) at ``Ts_pi``, started at rest with the integral at zero.

Error of a quantity q over an experiment: ``max_k |q_model(k) - q_plant(k)|`` divided by
``max(max_k |q_plant(k) - q_plant(0)|, floor)``: the error relative to how far the plant
actually moved. Floors (named below) keep a motionless plant from dividing by ~0.

kappa identification
--------------------
Step responses F_p,d: 0 -> F of the real plant + PI loop (blocked load and free load), each
fitted with the first-order response of (24) by least squares, compared with kappa = 70
(Table 1) and with Psi K_p,p of (23).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hpea_analysis.model import linear as L
from hpea_analysis.checks import CheckResult
from hpea_analysis.control.pressure import PressureController
from hpea_analysis.control.settings import MPC2Settings, MPC3Settings, model_for
from hpea_analysis.params import TABLE1, Params
from hpea_analysis.model.plant import Plant, PlantError, equilibrium_state, param_vector

__all__ = ["F_FLOOR_N", "X_FLOOR_M", "VALID_REL", "ErrorMap", "mpc1_maps", "force_model_maps",
           "StepFit", "identify_kappa", "psi_at_op", "AccuracyAnalysis", "accuracy_analysis", "accuracy_checks", "describe_region",
           "pi_loop_response", "mpc1_secant_model", "predict_linear"]

#: Force floor of the error normalization [N]: a force excursion below 1 N (~5 % of the
#: 18 N static friction) is immaterial to the motion, so errors are measured against 1 N.
F_FLOOR_N = 1.0
#: Position floor [m]: 1 mm (~4 % of the paper's best RMSE, 23.9 mm).
X_FLOOR_M = 1e-3
#: V13 validity threshold (our engineering choice (*)): relative error below 10 %.
VALID_REL = 0.10


def mpc1_secant_model(p: Params = TABLE1) -> L.LinearModel:
    """MPC1's model with lambda_8 := the secant A_v(1) of the plant's orifice fit (7)."""
    sec = L.orifice_gains(p)["secant_m2"]
    m = model_for("mpc1", p.replace(lambda_8=sec, lambda_9=0.0))
    return m


def _force(p: Params, PA, PB):
    return (PA - p.P_atm) * p.A_A - (PB - p.P_atm) * p.A_B


def predict_linear(m: L.LinearModel, x0, U) -> np.ndarray:
    """Free prediction of a LinearModel: x(k+1) = A_d x(k) + B_d u(k) + affine; rows k = 0..N."""
    X = [np.asarray(x0, float)]
    for u in np.atleast_2d(U):
        X.append(m.A @ X[-1] + m.B @ u + m.affine)
    return np.array(X)


def _rel_err(q_model, q_plant, floor):
    scale = max(float(np.max(np.abs(q_plant - q_plant[0]))), floor)
    return float(np.max(np.abs(q_model - q_plant))) / scale


@dataclass
class ErrorMap:
    """One error map: a 2-D grid of experiments and their relative errors."""

    model: str
    name: str
    x_name: str
    y_name: str
    x_unit: str
    y_unit: str
    x: np.ndarray
    y: np.ndarray
    n_samples: int
    err_F: np.ndarray  # shape (len(y), len(x))
    err_x: np.ndarray
    failed: int = 0
    op_xy: tuple | None = None
    description: str = ""

    def to_json(self) -> dict:
        return {"model": self.model, "map": self.name, "n_samples": self.n_samples,
                "x_name": self.x_name, "x_unit": self.x_unit, "x": self.x,
                "y_name": self.y_name, "y_unit": self.y_unit, "y": self.y,
                "err_F_rel": self.err_F, "err_x_rel": self.err_x, "failed_runs": self.failed,
                "frac_F_below_10pct": float(np.mean(self.err_F < VALID_REL)),
                "frac_x_below_10pct": float(np.mean(self.err_x < VALID_REL)),
                "max_err_F_rel": float(np.nanmax(self.err_F)),
                "median_err_F_rel": float(np.nanmedian(self.err_F)),
                "region": describe_region(self), "description": self.description}


def describe_region(m: ErrorMap, thr: float = VALID_REL) -> str:
    """Name the region of a map where the force error is below ``thr``.

    The fraction of the grid, the bounding box of the valid points and, through the
    operating point, the range of each axis variable over which the error stays below.
    """
    ok = m.err_F < thr
    n, tot = int(ok.sum()), ok.size
    if n == 0:
        return f"nowhere on the grid (min error {np.nanmin(m.err_F):.2g})"
    iy, ix = np.nonzero(ok)
    fx, fy = _unit_scale(m.x_unit), _unit_scale(m.y_unit)
    box = (f"{m.x_name} {m.x[ix.min()] / fx:.3g}..{m.x[ix.max()] / fx:.3g} {m.x_unit}, "
           f"{m.y_name} {m.y[iy.min()] / fy:.3g}..{m.y[iy.max()] / fy:.3g} {m.y_unit}")
    return f"{n}/{tot} grid points ({100 * n / tot:.0f} %); valid points span {box}"


def _unit_scale(unit: str) -> float:
    return {"kPa": 1e3, "mm": 1e-3, "mm/s": 1e-3, "N": 1.0, "1": 1.0, "m/s": 1.0}.get(unit, 1.0)


# ---------------------------------------------------------------------------- MPC1 maps

def _mpc1_experiment(plant: Plant, models, p: Params, x0_plant, u, n):
    """Plant run and each model's prediction for one MPC1 experiment (input held n samples)."""
    U = np.tile(u, (n, 1))
    X = plant.run(x0_plant, U, hold=MPC2Settings().Ts)
    F_pl = _force(p, X[:, 2], X[:, 3])
    out = []
    for m in models:
        xm0 = np.array([X[0, 2], X[0, 3], X[0, 0], X[0, 1]]) - m.x_op
        Xm = predict_linear(m, xm0, U - m.u_op)
        PA, PB = Xm[:, 0] + m.x_op[0], Xm[:, 1] + m.x_op[1]
        F_m = _force(p, PA, PB)
        out.append((_rel_err(F_m, F_pl, F_FLOOR_N), _rel_err(Xm[:, 2] + m.x_op[2], X[:, 0], X_FLOOR_M)))
    return out


def mpc1_maps(p: Params = TABLE1, n_grid: int = 12, horizons=None) -> list[ErrorMap]:
    """Error maps of MPC1's model (Table 1 lambda_8 and the secant variant).

    Maps: 'pressures' (P_A x P_B, x_p = v = 0, valves 1 and 4 at 0.5: extending);
    'openings' (x_p x opening a of valves 1 and 4, pressures (16), v = 0); 'velocity'
    (x_p x v, valves closed, pressures (16): compression terms a14, a24).
    """
    horizons = (1, MPC2Settings().N_p) if horizons is None else horizons
    plant = Plant(p)
    models = {"mpc1": model_for("mpc1", p), "mpc1_secant": mpc1_secant_model(p)}
    op = L.operating_point(p)
    dP = p.P_s - p.P_atm
    pres = np.linspace(p.P_atm + 0.05 * dP, p.P_s - 0.05 * dP, n_grid)
    xs = np.linspace(-0.9, 0.9, n_grid) * p.L_S / 2
    opens = np.linspace(0.05, 1.0, n_grid)
    vs = np.linspace(-0.5, 0.5, n_grid)

    def state(PA, PB, xp, v, u):
        return np.array([xp, v, PA, PB, *u[:4]])

    specs = [
        ("pressures", "P_A", "P_B", "kPa", "kPa", pres, pres,
         lambda a, b: (state(a, b, 0.0, 0.0, _ext(0.5)), _ext(0.5)), (op.P_A, op.P_B),
         "valves 1 and 4 at 0.5 (extending), x_p = v = 0"),
        ("openings", "x_p", "opening", "mm", "1", xs, opens,
         lambda a, b: (state(op.P_A, op.P_B, a, 0.0, _ext(b)), _ext(b)), (0.0, None),
         "valves 1 and 4 at the opening, pressures (16), v = 0"),
        ("velocity", "x_p", "v", "mm", "m/s", xs, vs,
         lambda a, b: (state(op.P_A, op.P_B, a, b, np.zeros(5)), np.zeros(5)), (0.0, 0.0),
         "valves closed, pressures (16): compression by the piston motion"),
    ]
    maps = []
    mlist = list(models.values())
    for n in horizons:
        for name, xn, yn, xu, yu, xg, yg, make, opxy, desc in specs:
            eF = np.full((len(mlist), len(yg), len(xg)), np.nan)
            eX = np.full_like(eF, np.nan)
            failed = 0
            for iy, b in enumerate(yg):
                for ix, a in enumerate(xg):
                    x0, u = make(a, b)
                    try:
                        res = _mpc1_experiment(plant, mlist, p, x0, u, n)
                    except PlantError:
                        failed += 1
                        continue
                    for k, (ef, ex) in enumerate(res):
                        eF[k, iy, ix], eX[k, iy, ix] = ef, ex
            for k, key in enumerate(models):
                maps.append(ErrorMap(key, name, xn, yn, xu, yu, xg, yg, n, eF[k], eX[k], failed,
                                     opxy, desc))
    return maps


def _ext(a: float) -> np.ndarray:
    """Extending command: valve 1 (supply -> A) and valve 4 (B -> atmosphere) at ``a``."""
    return np.array([a, 0.0, 0.0, a, 0.0])


# ---------------------------------------------------------------------------- MPC2 / MPC3 maps

def pi_loop_response(p: Params, x0, F_pd: float, duration: float, F_e: float = 0.0,
                     sample: float | None = None, plant: Plant | None = None,
                     controller: PressureController | None = None):
    """Run the plant with the inner PI loop (20)-(22) at ``Ts_pi`` holding F_p,d and F_e.

    Returns
    -------
    t, X : sample times [s] (every ``sample`` s, default Ts_pi) and plant states there.
    """
    plant = Plant(p) if plant is None else plant
    pv = param_vector(p)
    pc = PressureController(p) if controller is None else controller
    pc.reset()
    n_pi = int(round(p.Ts_pi / p.dt_plant))
    n_tot = int(round(duration / p.Ts_pi))
    every = 1 if sample is None else int(round(sample / p.Ts_pi))
    x = np.asarray(x0, float).copy()
    X = [x.copy()]
    for k in range(1, n_tot + 1):
        uv = pc.step(F_pd, x[2], x[3])
        x = plant.advance(x, np.r_[uv, F_e], n_steps=n_pi, pvec=pv)
        if k % every == 0:
            X.append(x.copy())
    X = np.array(X)
    t = np.arange(len(X)) * p.Ts_pi * every
    return t, X


def _rest_state_for_force(p: Params, F0: float, xp: float = 0.0, v: float = 0.0, laws=None):
    """Plant state with the distributor's (20) pressures for force ``F0``, valves closed."""
    from hpea_analysis.control.pressure import PressureLaws

    laws = PressureLaws(p) if laws is None else laws
    PA, PB = laws.distribute(F0)
    return np.array([xp, v, PA, PB, 0.0, 0.0, 0.0, 0.0])


def force_model_maps(p: Params = TABLE1, n_grid: int = 11, horizons=None) -> list[ErrorMap]:
    """Error maps of MPC2's and MPC3's models against plant + inner PI loop.

    Maps: 'force step' (initial force F_p0 x commanded F_p,d, x_p = v = 0) and
    'stroke-velocity' (x_p x v, F_p0 = 0, F_p,d = 20 N). One plant run per grid point
    serves both horizons and both models.
    """
    horizons = (1, MPC2Settings().N_p) if horizons is None else horizons
    nmax = max(horizons)
    plant = Plant(p)
    models = {"mpc2": model_for("mpc2", p), "mpc3": model_for("mpc3", p)}
    Fg = np.linspace(0.8 * p.F_p_min, 0.8 * p.F_p_max, n_grid)
    xs = np.linspace(-0.8, 0.8, max(n_grid - 2, 3)) * p.L_S / 2
    vs = np.linspace(-0.4, 0.4, max(n_grid - 2, 3))
    pc = PressureController(p)
    laws = pc.laws
    specs = [
        ("force step", "F_p0", "F_pd", "N", "N", Fg, Fg,
         lambda a, b: (_rest_state_for_force(p, a, laws=laws), b), (0.0, 0.0), "x_p = v = 0, F_e = 0"),
        ("stroke-velocity", "x_p", "v", "mm", "m/s", xs, vs,
         lambda a, b: (_rest_state_for_force(p, 0.0, a, b, laws=laws), 20.0), (0.0, 0.0),
         "F_p0 = 0, F_p,d = 20 N, F_e = 0"),
    ]
    maps = []
    for name, xn, yn, xu, yu, xg, yg, make, opxy, desc in specs:
        eF = {(k, n): np.full((len(yg), len(xg)), np.nan) for k in models for n in horizons}
        eX = {key: np.full_like(v, np.nan) for key, v in eF.items()}
        failed = 0
        for iy, b in enumerate(yg):
            for ix, a in enumerate(xg):
                x0, Fpd = make(a, b)
                try:
                    _, X = pi_loop_response(p, x0, Fpd, nmax * MPC2Settings().Ts, sample=MPC2Settings().Ts, plant=plant,
                                           controller=pc)
                except PlantError:
                    failed += 1
                    continue
                F_pl = _force(p, X[:, 2], X[:, 3])
                for key, m in models.items():
                    xm0 = np.array([X[0, 0], X[0, 1]] + ([F_pl[0]] if key == "mpc3" else []))
                    Xm = predict_linear(m, xm0, np.tile([Fpd, 0.0], (nmax, 1)))
                    F_m = np.r_[F_pl[0], np.full(nmax, Fpd)] if key == "mpc2" else Xm[:, 2]
                    for n in horizons:
                        eF[(key, n)][iy, ix] = _rel_err(F_m[:n + 1], F_pl[:n + 1], F_FLOOR_N)
                        eX[(key, n)][iy, ix] = _rel_err(Xm[:n + 1, 0], X[:n + 1, 0], X_FLOOR_M)
        for n in horizons:
            for key in models:
                maps.append(ErrorMap(key, name, xn, yn, xu, yu, xg, yg, n, eF[(key, n)],
                                     eX[(key, n)], failed, opxy, desc))
    return maps


# ---------------------------------------------------------------------------- kappa

@dataclass(frozen=True)
class StepFit:
    """First-order fit F_p(t) = F_p0 + (F_inf - F_p0)(1 - exp(-kappa (t - t_d))) of one step."""

    amplitude_N: float
    load: str
    kappa_fit_1_s: float
    kappa_t63_1_s: float
    delay_s: float
    final_fraction: float
    fit_rms_rel: float
    window_s: float
    t: np.ndarray = field(repr=False, default=None)
    F: np.ndarray = field(repr=False, default=None)

    def to_json(self):
        return {k: getattr(self, k) for k in ("amplitude_N", "load", "kappa_fit_1_s", "kappa_t63_1_s",
                                              "delay_s", "final_fraction", "fit_rms_rel", "window_s")}


def _fit_first_order(t, F, F0, A):
    """Least-squares fit of (24)'s step response with free gain, rate and dead time."""
    from scipy.optimize import least_squares

    y = (F - F0) / A

    def resid(th):
        g, k, td = th
        return g * (1.0 - np.exp(-k * np.clip(t - td, 0.0, None))) - y

    sol = least_squares(resid, x0=[1.0, 70.0, 0.0], bounds=([0.0, 1e-3, 0.0], [2.0, 1e4, 0.05]),
                        x_scale=[1.0, 50.0, 0.01])
    if not sol.success:
        raise RuntimeError(f"first-order fit failed: {sol.message}")
    g, k, td = sol.x
    return g, k, td, float(np.sqrt(np.mean(sol.fun ** 2)))


def identify_kappa(p: Params = TABLE1, amplitudes=None, window: float = 0.15,
                   loads=("blocked", "free")) -> list[StepFit]:
    """Step responses F_p,d: 0 -> F of the plant with the PI loop, fitted with (24).

    ``blocked``: the load held (static friction raised to 1e6 N, so the Karnopp logic keeps
    v = 0 exactly: the pressure dynamics alone); ``free``: Table 1 friction. ``kappa_t63``
    is 1 / (time to 63 % of the final value), the fit's ``kappa`` uses gain, rate and dead
    time as free parameters over ``window``.
    """
    if amplitudes is None:
        amplitudes = (-80.0, -40.0, -20.0, -10.0, -5.0, -2.0, 2.0, 5.0, 10.0, 20.0, 40.0, 80.0)
    out = []
    for load in loads:
        q = p.replace(F_sf=1e6, F_kf=0.0) if load == "blocked" else p
        plant = Plant(q)
        pc = PressureController(q)
        x0 = equilibrium_state(q)
        for A in amplitudes:
            t, X = pi_loop_response(q, x0, A, window, plant=plant, controller=pc)
            F = _force(q, X[:, 2], X[:, 3])
            g, k, td, rms = _fit_first_order(t, F, F[0], A)
            y = (F - F[0]) / A
            final = float(np.mean(y[-max(3, len(y) // 20):]))
            i63 = np.argmax(y >= 0.632 * final) if final > 0 and np.any(y >= 0.632 * final) else None
            k63 = 1.0 / t[i63] if i63 else float("nan")
            out.append(StepFit(A, load, float(k), float(k63), float(td), final, rms, window, t, F))
    return out


def psi_at_op(p: Params = TABLE1) -> dict:
    """Psi of (23), dP_j/dt per unit valve command at (16), from the plant's orifice (7).

    Charging (valve 1 or 3 fully open) and venting (valve 2 or 4), load at rest; and the
    kappa = Psi K_p,p it implies. With the secant gain A_v(1) z, Psi is the same per unit
    command at any opening.
    """
    plant = Plant(p)
    x0 = equilibrium_state(p)
    out = {}
    for i, (name, j) in enumerate((("charge_A", 2), ("vent_A", 2), ("charge_B", 3), ("vent_B", 3))):
        x = x0.copy()
        x[4 + i] = 1.0
        u = np.zeros(5)
        u[i] = 1.0
        d = plant.rhs(x, u, 0.0)
        psi = abs(float(d[j]))
        out[name] = {"Psi_Pa_s": psi, "kappa_1_s": psi * p.K_pp}
    return out


# ---------------------------------------------------------------------------- verdict (V13)

#: Grid sizes of the MPC1 and the force-model maps (full, quick).
N_GRID_MPC1 = 12
N_GRID_MPC1_QUICK = 6
N_GRID_FORCE = 11
N_GRID_FORCE_QUICK = 5
#: F_p,d step amplitudes [N] of the quick kappa identification (full: :func:`identify_kappa`'s own).
KAPPA_AMPLITUDES_QUICK_N = (-40.0, -10.0, -2.0, 2.0, 10.0, 40.0)


@dataclass(frozen=True)
class AccuracyAnalysis:
    """The linearization-accuracy maps, the kappa identification and the verdict V13.

    Attributes
    ----------
    maps_mpc1 : list[ErrorMap]
        :func:`mpc1_maps`.
    maps_force : list[ErrorMap]
        :func:`force_model_maps` (MPC2/MPC3).
    kappa_fits : list[StepFit]
        :func:`identify_kappa`.
    psi : dict
        :func:`psi_at_op`.
    frac_F_below_10pct : dict[str, float]
        Per map (``model|name|n_samples``): fraction of the grid with F_p error below :data:`VALID_REL` [-].
    maps_wall_s, kappa_wall_s : float
        Wall-clock time of the maps and of the kappa identification [s] (timing, not a result).
    checks : list[CheckResult]
        V13.
    """

    maps_mpc1: list
    maps_force: list
    kappa_fits: list
    psi: dict
    frac_F_below_10pct: dict
    maps_wall_s: float
    kappa_wall_s: float
    checks: list = field(default_factory=list)

    @property
    def maps(self) -> list:
        """Every map, MPC1's first."""
        return self.maps_mpc1 + self.maps_force

    @property
    def kappa_blocked_1_s(self) -> list[float]:
        """kappa fitted with the load held [1/s]."""
        return [f.kappa_fit_1_s for f in self.kappa_fits if f.load == "blocked"]

    @property
    def kappa_free_1_s(self) -> list[float]:
        """kappa fitted with the load free [1/s]."""
        return [f.kappa_fit_1_s for f in self.kappa_fits if f.load == "free"]


def _accuracy_verdict(maps) -> tuple[dict, CheckResult]:
    # V13 check: the model of (16) named region exists, figure = fraction valid of mpc3 1-step F map
    frac = {f"{m.model}|{m.name}|{m.n_samples}": float(np.mean(m.err_F < VALID_REL)) for m in maps}
    check = CheckResult(
        "V13", "linearization validity maps (one-step and N_p-step, each model)",
        float(min(frac.values())), "map reported; region where error < 10 % named (*)",
        all(np.all(np.isfinite(m.err_F)) or m.failed > 0 for m in maps) and len(maps) > 0,
        "tests/test_accuracy.py::test_maps_cover_every_model_and_name_a_region", own_threshold=True,
        details={"frac_F_below_10pct": frac,
                 "regions": {f"{m.model}|{m.name}|{m.n_samples}": describe_region(m) for m in maps}})
    return frac, check


def accuracy_analysis(p: Params = TABLE1, quick: bool = True) -> AccuracyAnalysis:
    """The V13 maps of every linear model, kappa identified on the plant + PI loop, and V13.

    Parameters
    ----------
    p : Params
        Parameter set.
    quick : bool
        Coarser grids and fewer kappa steps, as the quick report.
    """
    import time

    t0 = time.perf_counter()
    n1 = N_GRID_MPC1_QUICK if quick else N_GRID_MPC1
    n2 = N_GRID_FORCE_QUICK if quick else N_GRID_FORCE
    maps1 = mpc1_maps(p, n_grid=n1)
    maps2 = force_model_maps(p, n_grid=n2)
    t_maps = time.perf_counter() - t0
    amps = KAPPA_AMPLITUDES_QUICK_N if quick else None
    fits = identify_kappa(p, amplitudes=amps)
    psi = psi_at_op(p)
    t_kappa = time.perf_counter() - t0 - t_maps
    frac, check = _accuracy_verdict(maps1 + maps2)
    return AccuracyAnalysis(maps_mpc1=maps1, maps_force=maps2, kappa_fits=fits, psi=psi,
                            frac_F_below_10pct=frac, maps_wall_s=t_maps, kappa_wall_s=t_kappa,
                            checks=[check])


def accuracy_checks(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V13 as the report's accuracy section records it (:func:`accuracy_analysis`)."""
    return accuracy_analysis(p, quick).checks
