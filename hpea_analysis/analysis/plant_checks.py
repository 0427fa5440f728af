"""Measured checks of the nonlinear plant: V14-V17, V22, and Table 1's dimensional audit.

Each function runs the generated plant (or evaluates the sympy model) and returns a
:class:`~hpea_analysis.checks.CheckResult` with the measured figure; the tests in
``tests/test_plant.py`` assert the same properties independently and are named in ``test``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import sympy as sp

from hpea_analysis.model import symbolic as S
from hpea_analysis.checks import CheckResult
from hpea_analysis.control.settings import MPC2Settings, MPC3Settings
from hpea_analysis.params import TABLE1, Params
from hpea_analysis.model.plant import Plant, equilibrium_state

__all__ = ["mass_balance", "flow_continuity", "convergence", "stick_slip", "end_stops",
           "dimensional_checks", "modelling_evidence", "all_plant_checks", "valve_pattern"]

RTOL_MASS = 1e-6  # V15 threshold (VERIFICATION.md)
RTOL_JUMP = 1e-9  # V16 threshold
RTOL_CONV = 1e-3  # V14 threshold at 0.5 ms on smooth cases (ours, *)


def valve_pattern(n: int, period: int = 400, seed: int = 0, fe: float = 0.0) -> np.ndarray:
    """A deterministic valve-command sequence that charges and vents both chambers.

    Row k holds [u_v1..u_v4, F_e]; each chamber alternates charge/vent with openings drawn
    (seeded) from [0.3, 1], so flows pass through choked and unchoked regimes.
    """
    rng = np.random.default_rng(seed)
    U = np.zeros((n, 5))
    for start in range(0, n, period):
        a, b = rng.uniform(0.3, 1.0, 2)
        phase = (start // period) % 2
        sl = slice(start, min(n, start + period))
        U[sl, 0 if phase == 0 else 1] = a
        U[sl, 3 if phase == 0 else 2] = b
    U[:, 4] = fe
    return U


def mass_balance(p: Params = TABLE1, seconds: float = 2.0) -> CheckResult:
    """V15: chamber air mass P V / (R T) against the integrated valve flows."""
    pl = Plant(p)
    n = int(round(seconds / p.dt_plant))
    # without friction the load moves freely; keep it away from the end stops by
    # alternating the chambers quickly (period 20 ms)
    X, M = pl.run(equilibrium_state(p), valve_pattern(n, period=40, seed=1), with_mass=True)
    if np.max(np.abs(X[:, 0])) >= 0.5 * p.L_S:
        raise RuntimeError("mass-balance case hit an end stop; choose another pattern")
    mA = np.array([pl.chamber_masses(x)[0] for x in X])
    mB = np.array([pl.chamber_masses(x)[1] for x in X])
    errA = np.abs(mA - (mA[0] + M[:, 0] - M[:, 1])) / mA[0]
    errB = np.abs(mB - (mB[0] + M[:, 2] - M[:, 3])) / mB[0]
    fig = float(max(errA.max(), errB.max()))
    return CheckResult("V15", "chamber mass PV/RT vs integrated valve flow", fig,
                       f"<= {RTOL_MASS:g} relative", fig <= RTOL_MASS,
                       "tests/test_plant.py::test_mass_balance",
                       details={"seconds": seconds, "max_rel_error_A": float(errA.max()),
                                "max_rel_error_B": float(errB.max()),
                                "mass_moved_kg": float(np.abs(M[-1]).sum()),
                                "x_p_range_m": [float(X[:, 0].min()), float(X[:, 0].max())]})


def _flow_branches(p: Params, constants: str):
    """Choked and unchoked mass flow per unit area and upstream pressure at r = P_cr."""
    subs = S.param_subs(p)
    if constants == "derived":
        K = sp.Float(p.K, 30)
        Rg = sp.Float(p.R, 30)
        subs[S.P["C_1"]] = sp.sqrt(K / Rg * (2 / (K + 1)) ** ((K + 1) / (K - 1)))
        subs[S.P["C_2"]] = sp.sqrt(2 * K / (Rg * (K - 1)))
        subs[S.P["P_cr"]] = (2 / (K + 1)) ** (K / (K - 1))
    Pu = sp.Float(p.P_s, 30)
    Pd = subs[S.P["P_cr"]] * Pu
    ch = S.mass_flow_choked(1, Pu).subs(subs)
    un = S.mass_flow_unchoked(1, Pu, Pd).subs(subs)
    return sp.N(ch, 30), sp.N(un, 30)


def flow_continuity(p: Params = TABLE1) -> list[CheckResult]:
    """V16: jump of (6) at P_d/P_u = P_cr, with Table 1's rounded constants and derived ones."""
    out = []
    for constants in ("derived", "table1"):
        ch, un = _flow_branches(p, constants)
        jump = float(abs(un - ch) / ch)
        if constants == "derived":
            out.append(CheckResult(
                "V16", "orifice flow (6) continuous at P_cr (C_1, C_2, P_cr from K and R)", jump,
                f"jump <= {RTOL_JUMP:g} relative", jump <= RTOL_JUMP,
                "tests/test_plant.py::test_flow_continuity_derived_constants_30_digits"))
        else:
            out.append(CheckResult(
                "V16-T1", "orifice flow (6) at P_cr with Table 1's rounded C_1, C_2, P_cr "
                "(a finding about the paper's constants, not a model defect)", jump,
                f"jump <= {RTOL_JUMP:g} relative", jump <= RTOL_JUMP,
                "tests/test_plant.py::test_flow_jump_table1_constants",
                details={"note": "C_1 = 0.040418 is rounded from 0.0404184; P_cr = 0.528 from 0.52828"}))
    return out


def _smooth(p: Params) -> Params:
    return p.replace(F_kf=0.0, F_sf=0.0)


def convergence(p: Params = TABLE1, seconds: float = 0.4) -> CheckResult:
    """V14: plant at 0.5, 0.25, 0.125 ms against a fine (1/64 of 0.5 ms) reference run.

    Smooth case: no Coulomb/static friction, valves held open in the proportional range
    (no deadband crossing). Stick-slip case: Table 1 friction, valve steps. The error is the
    max over time of |x_p error| / stroke and |P error| / P_s, at the shared sample times.
    """
    base = p.dt_plant
    steps = [base, base / 2, base / 4]
    fine = base / 64
    hold = base * 10  # the input changes every 5 ms
    n = int(round(seconds / hold))
    cases = {}
    # both valves of each chamber partly open: pressures settle mid-range, load drifts slowly
    U_smooth = np.tile([0.6, 0.5, 0.55, 0.6, 0.0], (n, 1))
    U_stick = valve_pattern(n, period=8, seed=3)
    for case, params, U in (("smooth", _smooth(p), U_smooth), ("stick_slip", p, U_stick)):
        x0 = equilibrium_state(params)
        x0[4:] = U[0, :4]  # spools already at their first command (no start-up transient)
        ref = Plant(params, dt=fine).run(x0, U, hold=hold)
        if np.max(np.abs(ref[:, 0])) >= 0.5 * p.L_S:
            raise RuntimeError(f"convergence case {case!r} reached an end stop")
        errs = []
        for h in steps:
            X = Plant(params, dt=h).run(x0, U, hold=hold)
            e = max(np.max(np.abs(X[:, 0] - ref[:, 0])) / p.L_S,
                    np.max(np.abs(X[:, 2:4] - ref[:, 2:4])) / p.P_s)
            errs.append(float(e))
        cases[case] = errs
    sm = cases["smooth"]
    falls = all(b <= a for a, b in zip(sm, sm[1:]))
    passed = falls and sm[0] <= RTOL_CONV
    return CheckResult("V14", "integrator convergence (0.5/0.25/0.125 ms vs 7.8 us reference)",
                       sm[0], f"error falls with the step; <= {RTOL_CONV:g} relative at 0.5 ms (smooth)",
                       passed, "tests/test_plant.py::test_step_halving_convergence", own_threshold=True,
                       details={"steps_s": steps, "smooth_errors": sm,
                                "stick_slip_errors": cases["stick_slip"],
                                "smooth_order": [math.log2(a / b) if b > 0 else None
                                                 for a, b in zip(sm, sm[1:])]})


def _state_with_force(p: Params, F: float) -> np.ndarray:
    """Rest state at x_p = 0 whose pneumatic force is ``F`` (pressures from (20))."""
    x = equilibrium_state(p)
    PAd, PBd = S.pressure_distributor(sp.Float(F))
    subs = S.param_subs(p)
    x[2], x[3] = float(PAd.subs(subs)), float(PBd.subs(subs))
    return x


def stick_slip(p: Params = TABLE1) -> CheckResult:
    """V17: exact stick below F_sf, break-away above it, friction power never positive."""
    pl = Plant(p)
    n = 200
    closed = np.zeros((n, 5))
    below = pl.run(_state_with_force(p, 0.9 * p.F_sf), closed)
    drift = float(np.max(np.abs(below[:, 0])) + np.max(np.abs(below[:, 1])))
    above = pl.run(_state_with_force(p, 1.1 * p.F_sf), closed)
    moved = float(above[-1, 0])
    # friction power along a stick-slip-rich run
    U = valve_pattern(4000, period=60, seed=7)
    X = pl.run(equilibrium_state(p), U)
    Fa = np.array([pl.pneumatic_force(x) for x in X[1:]]) + U[:, 4]
    Ff = np.array([pl.friction(x[1], fa) for x, fa in zip(X[1:], Fa)])
    power = float(np.max(Ff * X[1:, 1]))
    reversals = int(np.sum(X[1:, 1] * X[:-1, 1] < 0))
    stuck_samples = int(np.sum(X[:, 1] == 0.0))
    ok = drift == 0.0 and moved > 0 and power <= 0.0 and reversals == 0
    return CheckResult("V17", "stick below F_sf, break-away above, F_f v <= 0", drift,
                       "exact stick (0 m drift); break-away; max F_f v <= 0; no reversal without a stop",
                       ok, "tests/test_plant.py::test_stick_slip",
                       details={"drift_below_Fsf_m": drift, "travel_above_Fsf_m": moved,
                                "max_friction_power_W": power, "velocity_reversals_without_stop": reversals,
                                "stuck_samples": stuck_samples})


def end_stops(p: Params = TABLE1) -> CheckResult:
    """V22: drive into each end stop with full valves and full motor force."""
    pl = Plant(p)
    n = 3000
    worst = 0.0
    finite = True
    for sign in (+1, -1):
        u = [1, 0, 0, 1, p.F_e_max] if sign > 0 else [0, 1, 1, 0, -p.F_e_max]
        X = pl.run(equilibrium_state(p), np.tile(u, (n, 1)))
        finite &= bool(np.all(np.isfinite(X)))
        worst = max(worst, float(np.max(np.abs(X[:, 0]))))
        reached = abs(X[-1, 0]) == 0.5 * p.L_S
        finite &= bool(reached)
    ok = finite and worst <= 0.5 * p.L_S
    return CheckResult("V22", "end stops: position within the stroke, no NaN", worst,
                       f"|x_p| <= L_S/2 = {0.5 * p.L_S:g} m; finite", ok,
                       "tests/test_plant.py::test_end_stops",
                       details={"max_abs_x_p_m": worst})


# ---------------------------------------------------------------------------- Table 1 audit

@dataclass(frozen=True)
class DimCheck:
    item: str
    equation: str
    expected: str
    table1: str
    consistent: bool
    note: str


def dimensional_checks(p: Params = TABLE1) -> list[DimCheck]:
    """Check every Table 1 value against the equation that uses it (units and recomputation)."""
    K, R = p.K, p.R
    C1 = math.sqrt(K / R * (2 / (K + 1)) ** ((K + 1) / (K - 1)))
    C2 = math.sqrt(2 * K / (R * (K - 1)))
    Pcr = (2 / (K + 1)) ** (K / (K - 1))
    area_fit_1 = float(S.orifice_area(sp.Integer(1)).subs(S.param_subs(p)) / p.orifice_fit_unit)
    rows = [
        DimCheck("C_1", "(6)", f"sqrt(K/R (2/(K+1))^((K+1)/(K-1))) = {C1:.7f} sqrt(K) s/m",
                 f"{p.C_1}", abs(C1 - p.C_1) / C1 < 1e-4,
                 f"rounded: relative difference {abs(C1 - p.C_1) / C1:.2e}; mdot = C_1 A_v C_f P_u/sqrt(T) is kg/s"),
        DimCheck("C_2", "(6)", f"sqrt(2K/(R(K-1))) = {C2:.7f} sqrt(K) s/m", f"{p.C_2}",
                 abs(C2 - p.C_2) / C2 < 1e-4, f"relative difference {abs(C2 - p.C_2) / C2:.2e}"),
        DimCheck("P_cr", "(6)", f"(2/(K+1))^(K/(K-1)) = {Pcr:.6f}", f"{p.P_cr}",
                 abs(Pcr - p.P_cr) / Pcr < 1e-3,
                 f"rounded; the two branches of (6) then differ by "
                 f"{float(abs(_flow_branches(p, 'table1')[1] / _flow_branches(p, 'table1')[0] - 1)):.2e} at P_cr"),
        DimCheck("R, T, K", "(4)-(6)", "287 J/(kg K), 293 K, 1.4", "same", True, "air at room temperature"),
        DimCheck("lambda_1..lambda_7", "(7)", "area unit not stated", f"A_v(z=1) = {area_fit_1:.3f} fit units",
                 False, "unit must be chosen: see Modelling choices (mm^2 taken)"),
        DimCheck("lambda_8, lambda_9", "A_v = lambda_8 z + lambda_9 (MPC1)", "m^2 (from (A2): b_11 in Pa/s)",
                 f"{p.lambda_8:g}, {p.lambda_9:g}", True,
                 f"but lambda_8 = {p.lambda_8 * 1e6:g} mm^2 is {p.lambda_8 / (area_fit_1 * p.orifice_fit_unit):.1f}x "
                 "the secant of (7) over [0, 1] in mm^2"),
        DimCheck("K_p,p", "(21)", "1/Pa (u_j dimensionless)", f"{p.K_pp:g} 1/Pa", True,
                 "error of 20 kPa saturates the valve command"),
        DimCheck("K_I,p", "(21)", "1/(Pa s)", f"{p.K_Ip:g} 1/(Pa s)", True, ""),
        DimCheck("Gamma", "(21)", "dimensionless if it bounds phi_j as printed",
                 f"{p.Gamma:g} Pa s", False,
                 f"Pa s is the unit of the error integral; as printed the bound 5000 never binds "
                 f"(|u| <= 1); taken as a bound on the integral: K_I,p Gamma = {p.K_Ip * p.Gamma:g}"),
        DimCheck("kappa", "(24)", "1/s (kappa = Psi K_p,p)", f"{MPC3Settings().kappa:g} (no unit)", True,
                 f"implies Psi = kappa/K_p,p = {MPC3Settings().kappa / p.K_pp:.3g} Pa/s per unit command"),
        DimCheck("Q, R_1, R_2", "(17)", "1/(unit of y)^2, 1/(unit of u)^2", "no units given", False,
                 "taken in SI (m, Pa, N): Q(MPC1) = diag(1e4 1/m^2, 1e-3 1/Pa^2)"),
        DimCheck("Delta u (MPC2)", "(19)", "N per sample", "[-30, -60], [30, 60]", True,
                 f"F_p,d may change by 30 N per 10 ms = {30 / MPC2Settings().Ts:g} N/s"),
        DimCheck("Gamma unit row, 'R' row", "Table 1", "-", "R listed twice (gas constant and R_1/R_2)",
                 True, "gas constant R = 287 J/(kg K) is distinct from the weights R_1, R_2"),
        DimCheck("K_P,c .. K_D,m", "(26)-(27)", "N/m and N s/m", "as given", True, ""),
    ]
    return rows


def modelling_evidence(p: Params = TABLE1) -> dict:
    """Numbers computed from the paper's parameters that support each modelling choice."""
    subs = S.param_subs(p)
    PAop, PBop = (float(e.subs(subs)) for e in S.operating_pressures())
    L_A = p.L_S / 2 + p.L_DV
    V_A = p.A_A * L_A
    area1 = float(S.orifice_area(sp.Integer(1)).subs(subs))  # m^2 with the chosen unit
    secant_fit = area1 / p.orifice_fit_unit  # fit units per unit z
    # charging rate of chamber A at (16), valve 1 fully open, per unit of area
    mdot_unit = float(S.orifice_flow(1, S.P["P_s"], PAop).subs(subs))  # kg/s per m^2
    rate = p.R * p.T / V_A  # Pa/s per kg/s
    evidence = {
        "P_A_op_Pa": PAop, "P_B_op_Pa": PBop, "P_mid_Pa": p.P_mid,
        "orifice_fit_at_z1_fit_units": secant_fit,
        "Psi_implied_by_kappa_Pa_s": MPC3Settings().kappa / p.K_pp,
    }
    for label, unit in (("mm2", 1e-6), ("m2_times_1e-5", 1e-5), ("lambda8_m2", None)):
        A = p.lambda_8 if unit is None else secant_fit * unit
        dPdt = rate * mdot_unit * A
        evidence[f"dPA_dt_at_op_full_open_{label}_Pa_s"] = dPdt
        evidence[f"kappa_equiv_{label}_1_s"] = dPdt * p.K_pp
    # valve deadband of (7): z where the tanh factor reaches half of its range
    evidence["orifice_deadband_z"] = -p.lambda_7 / p.lambda_6
    # time-step evidence
    evidence["spool_dt_over_tau"] = p.dt_plant / p.tau_v
    evidence["breakaway_dv_per_step_m_s"] = (p.F_sf - p.F_kf) / p.m_L * p.dt_plant
    stiff = p.A_A**2 * PAop / V_A + p.A_B**2 * PBop / (p.A_B * L_A)
    evidence["pneumatic_stiffness_N_m"] = stiff
    evidence["pneumatic_natural_freq_rad_s"] = math.sqrt(stiff / p.m_L)
    evidence["F_pd_bounds_N"] = [p.F_p_min, p.F_p_max]
    evidence["PI_integral_term_max"] = p.K_Ip * p.Gamma
    return evidence


def all_plant_checks(p: Params = TABLE1) -> list[CheckResult]:
    return [convergence(p), mass_balance(p), *flow_continuity(p), stick_slip(p), end_stops(p)]
