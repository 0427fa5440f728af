"""The measurers: each ``measure_*`` function measures rows of the verification matrix and
returns :class:`~hpea_analysis.checks.CheckResult` records.

Measured here: the QP and closed-loop constraint properties (V6-V10), fault injection (V19),
non-finite data (V20), invalid input files (V21), and quick versions of rows other modules
own (V1, V2, V11, V14-V17, V22, V23) for ``hpea verify``. V3-V5, V12 and V13 are measured by
the analysis functions (:func:`hpea_analysis.analysis.loops.loop_checks`,
:func:`hpea_analysis.analysis.appendix_a.audit_checks`,
:func:`hpea_analysis.analysis.accuracy.accuracy_checks`), which build no report section.
:func:`run_measurers` runs the measurers of a set of rows; :func:`quick_checks` is what
``hpea verify`` measures.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tempfile
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from hpea_analysis.checks import CheckResult
from hpea_analysis.control.base import Observation
from hpea_analysis.control.mpc import build_mpc, soft_state_bounds
from hpea_analysis.control.settings import LinearPDSettings, default_settings_for
from hpea_analysis.params import TABLE1, ParameterError, Params
from hpea_analysis.tolerances import (BOUND_TOL, HESSIAN_COND_MAX, JAC_RTOL, KKT_TOL, LAW_TOL, RATE_TOL,
                                      SLACK_TOL)
from hpea_analysis.verification.backends import measure_backends, measure_formulations
from hpea_analysis.verification.doubles import FAULT_KINDS, spy_factory
from hpea_analysis.verification.draws import (MPC_NAMES, OBS_ARRAYS, OBS_FIELDS, bad_observation,
                                              draw_jacobian_point, draw_sample, hard_qp_feasible,
                                              model_data, plan_excess)
from hpea_analysis.verification.findings import Finding, default_findings
from hpea_analysis.verification.mutations import (cli_rejects, load_mutation, parameter_mutations,
                                                  reference_csv_mutations, scenario_mutations,
                                                  write_mutation)
from hpea_analysis.verification.registry import REGISTRY, REGISTRY_BY_ID, CheckSpec
from hpea_analysis.verification.runs import check_fault_run, closed_loop_figures, fault_run, random_run
from hpea_analysis.verification.verdicts import Row, assemble_rows, not_measured, row_of

__all__ = ["measure_hessians", "measure_unconstrained_law", "measure_qp_properties",
           "V9_COUNTEREXAMPLES", "conflicting_settings", "measure_faults", "measure_nonfinite",
           "measure_invalid_inputs", "jacobian_errors", "measure_jacobians", "measure_golden",
           "measure_plant", "measure_real_time", "measure_loops", "measure_audit",
           "measure_accuracy", "measure_atomic_outputs", "OFMPC_GOAL_REDUCTION_PCT", "OFMPC_MEDIAN_MS_MAX",
           "offset_free_record", "measure_offset_free", "MEASURERS", "run_measurers", "quick_checks", "ReportTable",
           "report_measurements", "report_table"]


def measure_hessians(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V1: smallest eigenvalue and condition number of each MPC's condensed Hessian."""
    det, worst, ok = {}, 0.0, True
    for name in MPC_NAMES:
        m = build_mpc(name, p)
        ev = np.asarray(m.hessian_eigenvalues, float)
        cond = float(ev[-1] / ev[0]) if ev[0] > 0 else math.inf
        det[name] = {"min_eigenvalue": float(ev[0]), "max_eigenvalue": float(ev[-1]), "condition": cond,
                     "size": int(ev.size)}
        worst = max(worst, cond)
        ok &= bool(ev[0] > 0 and cond < HESSIAN_COND_MAX)
    return [CheckResult("V1", "QP well-posed: condensed Hessians PD, cond < 1e10 (worst condition)",
                        worst, "positive definite, cond < 1e10", ok,
                        REGISTRY_BY_ID["V1"].tests[0], details=det)]


def measure_unconstrained_law(p: Params = TABLE1, quick: bool = True, seed: int = 2) -> list[CheckResult]:
    """V2: QP answer vs the closed-form law ``-H^-1 (F theta + f0)`` where no bound is active.

    Two families per MPC: the controller with its bounds (samples where the law's plan keeps
    every input, rate and state row strictly inside, margin 1e-3 of the scale), and the same
    controller with every input and rate bound widened 1000x (no bound can be active). The
    figure is the largest plan difference in fractions of each input's scale.
    """
    rng = np.random.default_rng(seed)
    n = 30 if quick else 150
    det, worst, fails = {}, 0.0, 0
    for name in MPC_NAMES:
        base = build_mpc(name, p)
        s = base.settings
        lo, hi = np.asarray(s.u_min, float), np.asarray(s.u_max, float)
        wide = {"allow_beyond_actuator": True,
                "u_min": tuple(lo - 1e3 * (hi - lo)), "u_max": tuple(hi + 1e3 * (hi - lo))}
        if s.du_min is not None:
            wide.update(du_min=tuple(1e3 * np.asarray(s.du_min)), du_max=tuple(1e3 * np.asarray(s.du_max)))
        widened = build_mpc(name, p, edit=lambda s0: s0.replace(**wide).without_state_bounds())
        variants = {"bounds": base, "widened": widened}
        for label, m in variants.items():
            # MPC1's valve commands sit on their lower bound 0 (one valve of each pair is
            # closed) wherever a chamber is charged or vented: with its own bounds the law is
            # checked only where a sample with every bound inactive exists
            need = label == "widened" or name != "mpc1"
            law = m.unconstrained_law()
            q = m.qp
            sc = np.tile(q.scale, q.N)
            used, diffs = 0, []
            for _ in range(n * (20 if label == "bounds" else 1)):
                if used >= n:
                    break
                obs, u_prev = draw_sample(rng, base, p)
                if label == "bounds":
                    # small moves around the current position, previous input mid-range
                    u_prev = 0.5 * (lo + hi) + 0.1 * (u_prev - 0.5 * (lo + hi))
                    obs = dataclasses.replace(obs, v=0.1 * obs.v, x_d=obs.x_p + 0.02 * (obs.x_d - obs.x_p))
                x, r, up = model_data(m, obs, u_prev)
                theta = q.theta(x, r, up)
                U = law.K_plan @ theta + law.k_plan
                Ua = U.reshape(q.N, q.nu) + np.asarray(m.model.u_op, float)
                ms = m.settings
                inside = np.all(Ua > np.asarray(ms.u_min) + 1e-3 * q.scale) and np.all(Ua < np.asarray(ms.u_max) - 1e-3 * q.scale)
                if ms.du_min is not None:
                    d = np.diff(np.vstack([u_prev[None, :], Ua]), axis=0)
                    inside &= bool(np.all(d > np.asarray(ms.du_min) + 1e-3 * q.scale)
                                   and np.all(d < np.asarray(ms.du_max) - 1e-3 * q.scale))
                if ms.x_min is not None:
                    X = q.predict(x, U.reshape(q.N, q.nu)) + np.asarray(m.model.x_op, float)
                    xl, xh = np.asarray(ms.x_min, float), np.asarray(ms.x_max, float)
                    rng_ = np.where(np.isfinite(xh - xl), xh - xl, 1.0)
                    inside &= bool(np.all(X > xl + 1e-3 * rng_) and np.all(X < xh - 1e-3 * rng_))
                if not inside:
                    continue
                sol = m.solve_qp(x, r, up)
                used += 1
                if not sol.ok:
                    fails += 1
                    continue
                diffs.append(float(np.max(np.abs(sol.u_plan.ravel() - U) / sc)))
            d = max(diffs) if diffs else math.nan
            det[f"{name}_{label}"] = {"samples": used, "max_scaled_diff": d}
            if diffs:
                worst = max(worst, d)
            if used == 0 and need:
                fails += 1
    ok = fails == 0 and worst <= LAW_TOL
    det["qp_failures_or_missing_samples"] = fails
    return [CheckResult("V2", "unconstrained QP answer = closed-form law (max scaled plan difference)",
                        worst, "max abs diff <= 1e-6 (scaled)", ok,
                        REGISTRY_BY_ID["V2"].tests[0], details=det)]


def measure_qp_properties(p: Params = TABLE1, quick: bool = True, seed: int = 6) -> list[CheckResult]:
    """V6-V10 over seeded draws: QP certificates and bounds at random samples of the envelope,
    exactness of the soft state bounds, and random closed-loop runs (with a short burst of
    injected solver failures in one run per MPC, so fallbacks are included in V7/V8).

    * V6: largest scaled KKT residual (our own certificate) over every solve;
    * V7: largest QP excess beyond an input bound (fractions of the scale) over every solve;
      applied inputs beyond a bound (count, must be 0);
    * V8: largest excess of an MPC2 input change beyond (19) [N], QP plans and applied inputs;
    * V9: largest slack where the hard QP is feasible (decided by an LP), MPC1 and MPC3 with
      soft bounds on its position and force;
    * V10: samples without a usable input; conflicting settings accepted at build.
    """
    from hpea_analysis.control.mpc import MPCSettingsError

    rng = np.random.default_rng(seed)
    n_qp = 40 if quick else 300
    n_runs = 2 if quick else 12
    n_samples = 30 if quick else 300
    det: dict[str, Any] = {"qp_samples_per_mpc": n_qp, "runs_per_mpc": n_runs + 1,
                           "samples_per_run": n_samples}
    kkt_w, bound_w, rate_w, slack_w = 0.0, 0.0, 0.0, 0.0
    qp_failures, applied_bad, unusable, runs_bad = 0, 0, 0, 0
    v9 = {"feasible": 0, "infeasible": 0, "no_verdict": 0, "hard_not_solved": 0, "soft_not_solved": 0}
    cl_failures, cl_fallbacks = 0, 0
    for name in MPC_NAMES:
        m = build_mpc(name, p)
        for i in range(n_qp):
            obs, u_prev = draw_sample(rng, m, p, near_bounds=(i % 4 == 3))
            x, r, up = model_data(m, obs, u_prev)
            sol = m.solve_qp(x, r, up)
            if not sol.ok:
                qp_failures += 1
                continue
            kkt_w = max(kkt_w, sol.qp.kkt_max_rel)
            ex_u, ex_d = plan_excess(m, sol, u_prev)
            bound_w = max(bound_w, ex_u, sol.qp.max_bound_violation)
            rate_w = max(rate_w, ex_d)
        # closed loop: random runs, plus one with injected failures (fallbacks)
        for j in range(n_runs + 1):
            faults = {5: "numerics", 6: "numerics", 12: "exception"} if j == n_runs else None
            r, rec, ctrl, pp = random_run(rng, name, p, n_samples, faults=faults)
            f = closed_loop_figures(r, rec, ctrl, pp)
            kkt_w = max(kkt_w, f["max_kkt_rel"])
            bound_w = max(bound_w, f["max_qp_bound_violation"], f["max_command_excess_scaled"])
            rate_w = max(rate_w, f["max_rate_excess_N"])
            applied_bad += f["applied_out_of_bounds"]
            unusable += f["unusable_samples"]
            runs_bad += int(not f["completed"])
            if faults is None:
                cl_failures += f["solver_failures"]
            cl_fallbacks += f["fallbacks"]
    # V9: soft bounds exact where the hard problem is feasible
    v9_ctrls = {"mpc1": build_mpc("mpc1", p), "mpc3_soft": build_mpc("mpc3", p, edit=soft_state_bounds(p))}
    plan_diff = 0.0
    for label, m in v9_ctrls.items():
        known = [(Observation.from_state(p, (c["x_p"], c["v"], c["P_A"], c["P_B"]), np.full(m.horizon + 1, c["x_p"])),
                  np.asarray(m.settings.u_init, float)) for c in V9_COUNTEREXAMPLES if c["mpc"] == label]
        for i in range(n_qp + len(known)):
            obs, u_prev = known[i] if i < len(known) else draw_sample(rng, m, p, near_bounds=(i % 2 == 1))
            x, r, up = model_data(m, obs, u_prev)
            feas = hard_qp_feasible(m, x, r, up)
            if feas is None:
                v9["no_verdict"] += 1
                continue
            if not feas:
                v9["infeasible"] += 1
                continue
            v9["feasible"] += 1
            soft = m.solve_qp(x, r, up)
            hard = m.solve_hard_qp(x, r, up)
            if not soft.ok:
                v9["soft_not_solved"] += 1
                continue
            slack_w = max(slack_w, soft.slack_max)
            if not hard.ok:
                v9["hard_not_solved"] += 1
                continue
            plan_diff = max(plan_diff, float(np.max(np.abs(soft.u_plan - hard.u_plan) / m.qp.scale)))
    # V10: conflicting settings must be rejected when the controller is built
    accepted = [label for label, name, kw in conflicting_settings(p)
                if not _rejected(lambda: build_mpc(name, p, **kw), MPCSettingsError)]
    det.update({"qp_failures": qp_failures, "closed_loop_solver_failures": cl_failures,
                "closed_loop_fallbacks_incl_injected": cl_fallbacks, "runs_not_completed": runs_bad,
                "applied_out_of_bounds": applied_bad, "unusable_samples": unusable, "v9": v9,
                "v9_soft_vs_hard_plan_diff_scaled": plan_diff,
                "conflicting_settings_tried": len(conflicting_settings(p)),
                "conflicting_settings_accepted": accepted})
    t = REGISTRY_BY_ID
    return [
        CheckResult("V6", "QP certificate: largest scaled KKT residual (own code), every solve",
                    kkt_w, "<= 1e-6 (scaled) on every solve", kkt_w <= KKT_TOL and qp_failures == 0,
                    t["V6"].tests[0], details=det),
        CheckResult("V7", "input bounds: largest QP excess (fraction of scale); applied beyond: "
                    f"{applied_bad}", bound_w, "QP: <= 1e-6 beyond; applied: never beyond",
                    bound_w <= BOUND_TOL and applied_bad == 0, t["V7"].tests[0],
                    details={"applied_out_of_bounds": applied_bad}),
        CheckResult("V8", "MPC2 rate bounds (19): largest excess of a planned or applied change [N]",
                    rate_w, "within Delta-u bounds + 1e-6", rate_w <= RATE_TOL, t["V8"].tests[0]),
        CheckResult("V9", "soft state bounds exact: largest slack where the hard QP is feasible",
                    slack_w, "slack <= 1e-6",
                    slack_w <= SLACK_TOL and v9["feasible"] > 0 and v9["soft_not_solved"] == 0
                    and v9["hard_not_solved"] == 0, t["V9"].tests[0], details=v9),
        CheckResult("V10", "closed loop: samples without a usable input + conflicting settings accepted",
                    unusable + len(accepted) + runs_bad,
                    "every sample returns a usable input; conflicting settings rejected when the "
                    "controller is built", unusable == 0 and not accepted and runs_bad == 0,
                    t["V10"].tests[0], details=det),
    ]


#: Samples found by the V9 measurement and the property tests where the hard QP is feasible
#: (scipy HiGHS) yet the soft QP's slack is not zero: near an end stop, moving towards it,
#: the hard QP's x_p-row multipliers (3.25e9) exceed MPC1's slack penalty. The exact stage
#: (mpc.MPC._hard_stage) applies the hard QP's answer there; kept as a V9 sample. Reference
#: x_d = x_p over the horizon, previous input u_init.
V9_COUNTEREXAMPLES = (
    {"mpc": "mpc1", "x_p": 0.146, "v": 0.16, "P_A": 404000.0, "P_B": 404000.0},
)


def _rejected(fn, exc_type) -> bool:
    try:
        fn()
    except exc_type:
        return True
    return False


def conflicting_settings(p: Params = TABLE1) -> list[tuple[str, str, dict]]:
    """MPC settings that conflict (each must raise MPCSettingsError at build): (label, MPC,
    ``build_mpc`` keywords: fields of the user settings, or an ``edit`` of the resolved ones)."""
    Fe = p.F_e_max

    def edit(**changes):
        return {"edit": lambda s: s.replace(**changes)}

    return [
        ("mpc2 du_min >= 0", "mpc2", {"du_min": (0.0, -60.0)}),
        ("mpc2 du_max <= 0", "mpc2", {"du_max": (30.0, -1.0)}),
        ("mpc2 du_min without du_max", "mpc2", edit(du_max=None)),
        ("mpc3 rate bounds of the wrong length", "mpc3", edit(du_min=(-30.0,), du_max=(30.0,))),
        ("mpc1 u_min >= u_max", "mpc1", edit(u_min=(1.0, 0.0, 0.0, 0.0, -Fe))),
        ("mpc2 u_init outside the bounds", "mpc2", edit(u_init=(0.0, 2 * Fe))),
        ("mpc1 u_init outside the bounds", "mpc1", edit(u_init=(-0.5, 0.0, 0.0, 0.0, 0.0))),
        ("mpc1 x_min > x_max", "mpc1", edit(x_min=(p.P_s, p.P_atm, -0.15, -math.inf),
                                            x_max=(p.P_atm, p.P_s, 0.15, math.inf))),
        ("mpc2 N_p = 0", "mpc2", {"N_p": 0}),
        ("mpc3 N_p = 2.5", "mpc3", {"N_p": 2.5}),
        ("mpc2 negative R1", "mpc2", {"R1": (-0.1, 0.5)}),
        ("mpc3 NaN in Q", "mpc3", {"Q": (math.nan,)}),
        ("mpc1 Hessian singular (R1 = R2 = 0)", "mpc1", {"R1": (0.0,) * 5, "R2": (0.0,) * 5}),
        ("mpc2 zero time budget", "mpc2", edit(time_budget_s=0.0)),
        ("mpc1 zero slack penalty", "mpc1", edit(slack_penalty=0.0)),
        ("mpc2 unknown setting", "mpc2", {"horizon_length": 15}),
        ("mpc3 max_iter = 0", "mpc3", {"edit": lambda s: s.with_solver(max_iter=0)}),
        ("mpc2 negative input scale", "mpc2", edit(input_scale=(-1.0, Fe))),
        ("mpc1 zero KKT tolerance", "mpc1", {"edit": lambda s: s.with_tolerances(kkt=0.0)}),
        # beyond the actuator: the closed loop would clip every command at the bound
        ("mpc2 F_e bound beyond F_e_max", "mpc2", edit(u_max=(p.F_p_max, Fe + 1.0), u_init=(0.0, 1.0))),
        ("mpc1 valve bound beyond 1", "mpc1", edit(u_max=(1.2, 1.0, 1.0, 1.0, Fe))),
    ]


def measure_faults(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V19: injected solver faults in closed-loop runs of each MPC.

    Per MPC and fault kind (:data:`FAULT_KINDS`): a burst of three faulty samples (the
    fallback shifts the previous plan), a persistent fault longer than the horizon (shift,
    then hold), both followed by recovery; the real PIQP with ``max_iter = 1`` (every sample
    fails, every sample holds); and a solve slowed past the sample period (the budget overrun
    is detected and counted). ``quick``: the fault kinds on MPC2 only. The figure is the
    number of cases with a problem.
    """
    det: dict[str, Any] = {}
    problems: dict[str, list] = {}
    n_cases = 0
    for name in MPC_NAMES:
        # quick: every fault kind on MPC2 (the rate-bounded one), the other cases on all three
        kinds = FAULT_KINDS if (name == "mpc2" or not quick) else {}
        for kind, status in kinds.items():
            burst = [8, 9, 10]
            r, rec, ctrl, store = fault_run(name, p, {j: kind for j in burst})
            n_cases += 1
            bad = check_fault_run(r, rec, ctrl, p, burst, status, recover_after=11)
            fbs = [rec.log[j][1] for j in burst]
            if fbs != ["shifted_plan"] * 3:
                bad.append(f"burst fallbacks {fbs}, expected the shifted plan")
            if bad:
                problems[f"{name}/{kind}"] = bad
        # persistent: longer than the plan
        N = build_mpc(name, p).horizon
        fs = list(range(5, 5 + N + 3))
        r, rec, ctrl, store = fault_run(name, p, {j: "numerics" for j in fs}, n_samples=5 + N + 10)
        n_cases += 1
        bad = check_fault_run(r, rec, ctrl, p, fs, "numerics", recover_after=fs[-1] + 1)
        fbs = [rec.log[j][1] for j in fs]
        want = ["shifted_plan"] * (N - 1) + ["hold"] * (len(fs) - N + 1)
        if fbs != want:
            bad.append(f"persistent fallbacks {fbs}, expected {N - 1} shifts then holds")
        if bad:
            problems[f"{name}/persistent"] = bad
        # real PIQP iteration limit through the settings
        r, rec, ctrl, store = fault_run(name, p, {}, n_samples=12, edit=lambda s: s.with_solver(max_iter=1))
        n_cases += 1
        bad = check_fault_run(r, rec, ctrl, p, range(len(rec.log)), "max_iter_reached")
        held = np.asarray(r.cmd_applied, float)
        if not np.allclose(held, np.asarray(ctrl.settings.u_init, float)[None, :], rtol=0, atol=0):
            bad.append("max_iter=1: the held input is not the initial input")
        if bad:
            problems[f"{name}/max_iter=1"] = bad
        # time budget: one solve slowed past the sample period
        Ts = build_mpc(name, p).Ts
        r, rec, ctrl, store = fault_run(name, p, {4: "slow"}, n_samples=10, delay_s=1.5 * Ts)
        n_cases += 1
        over = np.asarray(r.calc_ns) > ctrl.Ts * 1e9
        bad = []
        if not over[4]:
            bad.append("slow sample 4 not over the period")
        if r.counters["budget_overruns"] != int(np.sum(over)):
            bad.append(f"budget_overruns {r.counters['budget_overruns']} != {int(np.sum(over))} samples over Ts")
        if not rec.log[4][2].get("overrun"):
            bad.append("the controller did not flag its overrun")
        if ctrl.counters["overruns"] < 1:
            bad.append("the controller did not count its overrun")
        if rec.log[4][0] != "solved":
            bad.append("the slow answer was not used")
        if bad:
            problems[f"{name}/slow"] = bad
        det[f"{name}_overrun_detected"] = bool(over[4])
    det["cases"] = n_cases
    det["problems"] = problems
    det["fault_kinds"] = dict(FAULT_KINDS)
    fig = len(problems)
    return [CheckResult("V19", f"injected solver faults ({n_cases} cases): cases with a problem", fig,
                        "fallback in the same sample; applied input finite and in bounds; counted "
                        "and reported", fig == 0, ", ".join(REGISTRY_BY_ID["V19"].tests), details=det)]


def measure_nonfinite(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V20: NaN, +inf and -inf in measurements, references and parameters.

    * **Measurements** (every :class:`~hpea_analysis.control.base.Observation` field; the
      previews at their first and second sample): each MPC runs on a :class:`SpySession`. A
      non-finite value the controller uses must give status ``"nonfinite_observation"``, a
      fallback with a finite input within bounds, no solver call in that sample, and a solved
      next sample; a field the controller does not use is ignored (listed). The linear
      controller raises ``ValueError`` naming the non-finite command (a clear error), or
      ignores an unused field. The PI loop and the plant raise ``ValueError``; a guarded QP
      rejects NaN data (``QPDataError``) without calling the solver.
    * **References**: segments, scenarios, sampled references, tabulated references and CSV
      cells raise :class:`~hpea_analysis.sim.scenarios.ScenarioError` naming the field or line,
      and the closed loop never calls the controller.
    * **Parameters**: every numeric field raises :class:`ParameterError` naming the field.

    The figure is the number of cases with a problem.
    """
    from hpea_analysis.control.linear_pd import LinearPD
    from hpea_analysis.control.pressure import PressureController
    from hpea_analysis.control.qp import GuardedQP, QPDataError, QPProblem
    from hpea_analysis.model.linear import operating_point
    from hpea_analysis.model.plant import Plant, equilibrium_state
    from hpea_analysis.sim.scenarios import Reference, Scenario, ScenarioError, Segment, TabulatedReference
    from hpea_analysis.sim.loop import run

    bad_vals = (math.nan, math.inf, -math.inf)
    problems: list[str] = []
    ignored: dict[str, list] = {}
    counts = {"measurement": 0, "reference": 0, "parameter": 0, "loop_and_solver": 0}
    op = operating_point(p)
    # ---- measurements, MPCs
    for name in MPC_NAMES:
        store: list = []
        m = build_mpc(name, p, session_factory=spy_factory(store))
        spy = store[0]
        base = Observation.from_state(p, (0.01, 0.05, op.P_A, op.P_B), np.full(m.horizon + 1, 0.02))
        ign = set()
        for fld in OBS_FIELDS:
            for idx in ((0, 1) if fld in OBS_ARRAYS else (None,)):
                for bv in bad_vals:
                    counts["measurement"] += 1
                    m.reset()
                    m.step(base)
                    n0, nf0 = spy.calls["solve"], len(spy.nonfinite_calls)
                    cmd = m.step(bad_observation(base, fld, bv, idx))
                    reached = spy.calls["solve"] - n0
                    where = f"{name} {fld}{'' if idx is None else f'[{idx}]'} = {bv}"
                    u = np.asarray(cmd.u, float) - np.asarray(m.model.u_op, float)
                    in_bounds = bool(np.all(np.isfinite(u)) and np.all(u >= m._ul) and np.all(u <= m._uh))
                    if len(spy.nonfinite_calls) != nf0:
                        problems.append(f"{where}: non-finite data reached the solver")
                    elif cmd.status == "nonfinite_observation":
                        if reached or not cmd.fallback or not in_bounds:
                            problems.append(f"{where}: solver calls {reached}, fallback {cmd.fallback!r}, "
                                            f"input in bounds {in_bounds}")
                    elif cmd.status == "solved" and in_bounds:
                        ign.add(f"{fld}{'' if idx is None else f'[{idx}]'}")
                    else:
                        problems.append(f"{where}: status {cmd.status!r}, input in bounds {in_bounds}")
                    if m.step(base).status != "solved":
                        problems.append(f"{where}: the next finite sample was not solved")
        ignored[name] = sorted(ign)
    # ---- measurements, linear controller
    lin = LinearPD(p)
    base = Observation.from_state(p, (0.01, 0.05, op.P_A, op.P_B), np.full(2, 0.02))
    ign = set()
    for fld in OBS_FIELDS:
        for idx in ((0, 1) if fld in OBS_ARRAYS else (None,)):
            for bv in bad_vals:
                counts["measurement"] += 1
                label = f"{fld}{'' if idx is None else f'[{idx}]'}"
                try:
                    cmd = lin.step(bad_observation(base, fld, bv, idx))
                except ValueError as exc:
                    if "non-finite" not in str(exc):
                        problems.append(f"linear {label} = {bv}: unclear error {exc}")
                    continue
                if np.all(np.isfinite(cmd.u)):
                    ign.add(label)
                else:
                    problems.append(f"linear {label} = {bv}: non-finite command {cmd.u}")
    ignored["linear"] = sorted(ign)
    # ---- PI loop, plant, guarded QP
    pc = PressureController(p)
    for i in range(3):
        for bv in bad_vals:
            counts["loop_and_solver"] += 1
            args = [0.0, op.P_A, op.P_B]
            args[i] = bv
            try:
                pc.step(*args)
                problems.append(f"PI loop accepted {args}")
            except ValueError as exc:
                if "non-finite" not in str(exc):
                    problems.append(f"PI loop: unclear error {exc}")
    plant = Plant(p)
    x0 = equilibrium_state(p)
    for which in ("state", "input"):
        for bv in bad_vals:
            counts["loop_and_solver"] += 1
            x, u = x0.copy(), np.zeros(5)
            (x if which == "state" else u)[2 if which == "state" else 4] = bv
            try:
                plant.advance(x, u)
                problems.append(f"plant accepted a non-finite {which}")
            except ValueError:
                pass
    store = []
    prob = QPProblem(P=np.eye(2), c=np.zeros(2), x_l=np.zeros(2), x_u=np.ones(2))
    g = GuardedQP(prob, session_factory=spy_factory(store))
    for vec in ("c", "x_l", "x_u"):
        for bv in bad_vals:
            if vec == "x_l" and bv == -math.inf or vec == "x_u" and bv == math.inf:
                continue  # a missing bound, not bad data
            counts["loop_and_solver"] += 1
            n0 = store[0].calls["solve"]
            try:
                g.update(**{vec: np.array([bv, 0.5])})
                problems.append(f"guarded QP accepted {vec} = {bv}")
            except QPDataError:
                pass
            sol = g.solve()
            if sol.status != "rejected_data" or store[0].calls["solve"] != n0:
                problems.append(f"guarded QP solved after rejecting {vec} = {bv}")
            g.update(c=np.zeros(2), x_l=np.zeros(2), x_u=np.ones(2))
    if store[0].nonfinite_calls:
        problems.append(f"guarded QP passed non-finite data: {store[0].nonfinite_calls}")
    # ---- references

    class _NeverCalled:
        name, Ts, kind, horizon = "never", LinearPDSettings().Ts, "force", 0

        def reset(self):
            pass

        def step(self, obs):  # pragma: no cover - reaching it is the failure
            raise AssertionError("controller called with a non-finite reference")

    def expect(fn, needle, what):
        counts["reference"] += 1
        try:
            fn()
            problems.append(f"{what}: accepted")
        except ScenarioError as exc:
            if needle not in str(exc):
                problems.append(f"{what}: message {exc!s} lacks {needle!r}")
        except AssertionError as exc:
            problems.append(f"{what}: {exc}")

    for bv in bad_vals:
        for fld in ("duration", "to", "amplitude", "frequency"):
            kind = "sine" if fld in ("amplitude", "frequency") else "step"
            kw = {"duration": 1.0, "frequency": 1.0} if kind == "sine" else {"duration": 1.0}
            kw[fld] = bv
            expect(lambda kind=kind, kw=kw: Segment(kind, **kw), fld, f"Segment {fld} = {bv}")
        expect(lambda: Scenario((Segment("hold", 1.0),), start=bv), "start", f"Scenario start = {bv}")
        for fld in ("x_d", "v_d", "a_d"):
            arrs = {k: np.zeros(3) for k in ("x_d", "v_d", "a_d")}
            arrs[fld][1] = bv
            expect(lambda arrs=arrs: Reference(p.dt_plant, segment=np.zeros(3, np.int64), labels=("a",),
                                               **arrs), fld, f"Reference {fld}[1] = {bv}")
        xd = np.array([0.0, bv, 0.0])
        tab = TabulatedReference(np.array([0.0, 0.1, 0.2]), xd)
        expect(lambda tab=tab: tab.reference(p.dt_plant), "x_d", f"TabulatedReference x_d = {bv}")
        expect(lambda tab=tab: run(_NeverCalled(), tab, p), "x_d", f"simulate with x_d = {bv}")
    with tempfile.TemporaryDirectory() as d:
        for mu in reference_csv_mutations():
            if mu.name.split(" = ")[-1].strip("'") not in ("nan", "inf", "-inf"):
                continue
            counts["reference"] += 1
            path = write_mutation(mu, Path(d))
            try:
                load_mutation(mu, path, p)
                problems.append(f"CSV {mu.name}: accepted")
            except ScenarioError as exc:
                if not all(n in str(exc) for n in mu.needles):
                    problems.append(f"CSV {mu.name}: message {exc!s} lacks {mu.needles}")
    # ---- parameters
    from hpea_analysis.params import params_from_mapping

    for f in fields(p):
        v = getattr(p, f.name)
        if isinstance(v, str) or isinstance(v, int) and not isinstance(v, bool) and f.metadata["kind"] == "positive-int":
            continue
        for bv in bad_vals:
            counts["parameter"] += 1
            val = tuple(bv for _ in v) if isinstance(v, tuple) else bv
            for fn in (lambda: p.replace(**{f.name: val}), lambda: params_from_mapping({f.name: list(val) if isinstance(val, tuple) else val}, p)):
                try:
                    fn()
                    problems.append(f"parameter {f.name} = {bv}: accepted")
                except ParameterError as exc:
                    if f.name not in str(exc):
                        problems.append(f"parameter {f.name} = {bv}: message {exc!s} lacks the field")
    fig = len(problems)
    det = {"cases": counts, "problems": problems[:50], "n_problems": fig,
           "ignored_fields": ignored,
           "safe_action": "MPC: status 'nonfinite_observation', the previous plan shifted (else the "
                          "previous input held), no solver call; linear law, PI loop, plant: ValueError; "
                          "references and parameters: rejected when read (ScenarioError/ParameterError)"}
    return [CheckResult("V20", f"non-finite data ({sum(counts.values())} cases): cases with a problem", fig,
                        "never reaches the solver; clear error or documented safe action", fig == 0,
                        ", ".join(REGISTRY_BY_ID["V20"].tests), details=det)]


def measure_invalid_inputs(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V21: every mutation of a parameter file, a scenario file and a reference CSV
    (:func:`parameter_mutations`, :func:`scenario_mutations`, :func:`reference_csv_mutations`)
    through ``hpea simulate``: exit 2, one ``hpea: error:`` line naming the field and the value
    (or the line), no traceback, no output file. The figure is the number of mutations that
    fail any of these."""
    muts = parameter_mutations(p) + scenario_mutations() + reference_csv_mutations()
    failed: list[str] = []
    with tempfile.TemporaryDirectory() as d:
        for m in muts:
            ok, err = cli_rejects(m, Path(d))
            if not ok:
                failed.append(f"{m.target}: {m.name}: {err[:200]}")
    by = {t: sum(m.target == t for m in muts) for t in ("params", "scenario", "csv")}
    fig = len(failed)
    return [CheckResult("V21", f"invalid input files ({len(muts)} mutations via hpea simulate): not "
                        "rejected as required", fig,
                        "error naming the field and value, CLI exit 2, no traceback, before any simulation",
                        fig == 0, ", ".join(REGISTRY_BY_ID["V21"].tests),
                        details={"mutations": by, "failed": failed[:50]})]



def jacobian_errors(p: Params, x, u, F_f: float, p_model: Params | None = None) -> tuple[float, float]:
    """Largest relative error of the symbolic Jacobians A = df/dx, B = df/du of the plant
    (:func:`hpea_analysis.model.linear.plant_jacobian`, friction given) against central finite
    differences of the numeric plant :meth:`~hpea_analysis.model.plant.Plant.rhs` (V11).

    Steps ``h_j = 1e-6 max(|x_j|, s_j)`` with the scale ``s_j`` of each variable (stroke,
    1 m/s, P_s, 1 for the spools and valves, F_e_max). An element's error is divided by
    ``max(|J_ij|, 1e-8 max_j |J_ij|)`` (its row's scale: an element that is zero by the
    structure of the model must be zero to that precision). ``p_model`` (default ``p``) gives
    the Jacobian's parameters (a different set shows the check can fail).
    """
    from hpea_analysis.model.linear import plant_jacobian
    from hpea_analysis.model.plant import Plant

    plant = Plant(p)
    J = plant_jacobian(p if p_model is None else p_model, x, u, friction="given", F_f=F_f)
    xs = np.array([p.L_S, 1.0, p.P_s, p.P_s, 1, 1, 1, 1], dtype=float)
    us = np.array([1, 1, 1, 1, p.F_e_max], dtype=float)
    out = []
    for M, v0, sc, is_x in ((J.A, np.asarray(x, float), xs, True), (J.B, np.asarray(u, float), us, False)):
        FD = np.zeros_like(M)
        for j in range(v0.size):
            h = 1e-6 * max(abs(v0[j]), sc[j])
            vp, vm = v0.copy(), v0.copy()
            vp[j] += h
            vm[j] -= h
            fp = plant.rhs(vp, u, F_f) if is_x else plant.rhs(x, vp, F_f)
            fm = plant.rhs(vm, u, F_f) if is_x else plant.rhs(x, vm, F_f)
            FD[:, j] = (fp - fm) / (2 * h)
        Jall = np.hstack([J.A, J.B])
        row = np.max(np.abs(Jall), axis=1, keepdims=True)
        den = np.maximum(np.abs(M), 1e-8 * np.maximum(row, 1e-300))
        out.append(float(np.max(np.abs(M - FD) / den)))
    return out[0], out[1]


def measure_jacobians(p: Params = TABLE1, quick: bool = True, seed: int = 11) -> list[CheckResult]:
    """V11: symbolic Jacobians vs central differences at seeded points away from the kinks."""
    rng = np.random.default_rng(seed)
    n = 40 if quick else 400
    wa = wb = 0.0
    for _ in range(n):
        x, u, F = draw_jacobian_point(rng, p)
        ea, eb = jacobian_errors(p, x, u, F)
        wa, wb = max(wa, ea), max(wb, eb)
    fig = max(wa, wb)
    return [CheckResult("V11", f"plant Jacobians vs central differences ({n} points): largest relative error",
                        fig, "rel. error <= 1e-5", fig <= JAC_RTOL, ", ".join(REGISTRY_BY_ID["V11"].tests),
                        details={"points": n, "max_rel_error_A": wa, "max_rel_error_B": wb})]


def measure_golden(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V23: the four controllers on the golden scenario against ``hpea_analysis/data/golden/*.npz``
    (:func:`hpea_analysis.sim.loop.golden_compare`); integer counters must match exactly."""
    from hpea_analysis.params import params_hash
    from hpea_analysis.control.registry import CONTROLLER_NAMES
    from hpea_analysis.sim.golden import GOLDEN_DIR, golden_compare, golden_scenario
    from hpea_analysis.sim.loop import run

    spec = REGISTRY_BY_ID["V23"]
    if p != TABLE1:
        return [not_measured(spec, "the golden runs are stored for Table 1 parameters only")]
    det, worst, ok = {}, 0.0, True
    for name in CONTROLLER_NAMES:
        path = GOLDEN_DIR / f"{name}.npz"
        if not path.exists():
            return [not_measured(spec, f"{path.name} missing (make golden)")]
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        meta = json.loads(str(data["meta"]))
        r = run(name, golden_scenario(), p)
        cmp = golden_compare(r, data)
        same_inputs = meta.get("params_hash") == params_hash(p)
        counters_equal = all(r.counters[k] == meta["counters"][k] for k in meta.get("counters", {})
                             if k in r.counters and isinstance(meta["counters"][k], int)
                             and k not in ("budget_overruns", "pi_budget_overruns"))
        passed = bool(cmp["passed"] and same_inputs and counters_equal)
        det[name] = {"worst_ratio": cmp["worst_ratio"], "passed": passed, "counters_equal": counters_equal}
        worst = max(worst, float(cmp["worst_ratio"]))
        ok &= passed
    return [CheckResult("V23", "golden runs: worst deviation / stored tolerance", worst,
                        "rtol from solver accuracy (ratio <= 1)", ok, spec.tests[0], details=det)]


def measure_plant(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V14-V17, V22 by :func:`hpea_analysis.analysis.plant_checks.all_plant_checks`."""
    from hpea_analysis.analysis import plant_checks as PC

    return list(PC.all_plant_checks(p))


def measure_real_time(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V18 (used when no report section measures it): per-sample wall-clock time of each
    controller in closed loop on the paper-like scenario, repeated until every controller has
    made at least 10,000 samples (``quick``: 200 samples, which cannot pass). Timing
    figure: it goes to ``figure_ms`` and ``timings.json``."""
    from hpea_analysis.sim.scenarios import Scenario, paper_scenario
    from hpea_analysis.control.registry import CONTROLLER_NAMES
    from hpea_analysis.sim.loop import SimOptions, run

    need = 200 if quick else 10_000  # quick cannot pass (fewer than 10,000 samples)
    sc = paper_scenario()
    det, worst_ratio, worst_ms, ok = {}, -1.0, math.nan, True
    for name in CONTROLLER_NAMES:
        Ts = default_settings_for(name).Ts
        reps = max(1, math.ceil(need * Ts / sc.duration))
        long = Scenario(sc.segments * reps, sc.start, f"{sc.name} x{reps}")
        r = run(name, long, p, SimOptions(duration=need * Ts))
        ms = np.asarray(r.calc_ns, dtype=float) / 1e6
        p99, mx = float(np.percentile(ms, 99)), float(np.max(ms))
        ratio = p99 / (0.5 * Ts * 1e3)
        good = bool(len(ms) >= 10_000 and p99 <= 0.5 * Ts * 1e3 and mx <= Ts * 1e3)
        det[name] = {"samples": int(len(ms)), "p99_ms": p99, "max_ms": mx, "mean_ms": float(ms.mean()),
                     "Ts_ms": Ts * 1e3, "passed": good}
        ok &= good
        if ratio > worst_ratio:
            worst_ratio, worst_ms = ratio, p99
    return [CheckResult("V18", "worst per-sample controller time, p99 [ms] (p99 / 0.5 Ts largest)",
                        worst_ms, "p99 <= 0.5 Ts, max <= Ts, per controller (>= 10,000 samples)", ok,
                        "none (wall clock: measured in the report only)", details=det)]


def measure_loops(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V3-V5 by :func:`hpea_analysis.analysis.loops.loop_checks` (stability, margins, bandwidth)."""
    from hpea_analysis.analysis.loops import loop_checks

    return list(loop_checks(p, quick))


def measure_audit(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V12 by :func:`hpea_analysis.analysis.appendix_a.audit_checks` (Appendix A as printed)."""
    from hpea_analysis.analysis.appendix_a import audit_checks

    return list(audit_checks(p, quick))


def measure_accuracy(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V13 by :func:`hpea_analysis.analysis.accuracy.accuracy_checks` (linearization validity)."""
    from hpea_analysis.analysis.accuracy import accuracy_checks

    return list(accuracy_checks(p, quick))


#: Measurer key -> function ``(params, quick) -> list[CheckResult]``.
def measure_atomic_outputs(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V28, in-process: writes that fail for real half-way through a group of files
    (:class:`hpea_analysis.files.AtomicGroup`) or are interrupted (KeyboardInterrupt) leave the
    previous files byte-identical and no temporary file. The subprocess cases (file-size
    limit, read-only folder, SIGINT, the one-line message and exit status) are the row's tests."""
    from hpea_analysis.files import AtomicGroup, temp_files

    class Interrupt(BaseException):
        """Stands for Ctrl-C (the group treats every BaseException alike)."""

    spec = REGISTRY_BY_ID["V28"]
    cases: dict[str, bool] = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        old = {folder / "result.json": b'{"old": 1}\n', folder / "ts.csv": b"old\n"}
        (folder / "a_file").write_bytes(b"")

        def failing_group(second: Path, interrupt: bool) -> None:
            with AtomicGroup() as g:
                g.write_json(folder / "result.json", {"new": 1})
                if interrupt:
                    raise Interrupt
                g.write_text(second, "new\n")  # fails: its folder is a file (ENOTDIR)

        for name, second, interrupt in (("folder is a file", folder / "a_file" / "ts.csv", False),
                                        ("interrupted", folder / "ts.csv", True)):
            for path, data in old.items():
                path.write_bytes(data)
            try:
                failing_group(second, interrupt)
                failed = False
            except (OSError, Interrupt):
                failed = True
            cases[name] = failed and all(path.read_bytes() == data for path, data in old.items()) \
                and not temp_files(folder)
    lost = float(sum(not ok for ok in cases.values()))
    return [CheckResult("V28", "failed or interrupted group writes that changed a previous file or left a "
                        "temporary file", lost, spec.threshold, lost == 0, ", ".join(spec.tests),
                        details={"cases": cases})]


def measure_references(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V29: the paper scenario (durations x 0.1 quick, x 0.25 otherwise: every segment type
    still appears) run from its three tabulated exports
    (:func:`hpea_analysis.sim.scenarios.reference_exports`) by every controller against the
    scenario run; the figure is the largest relative RMSE difference. Plus the refusals: a
    sine at the plant grid's and at an MPC's Nyquist frequency."""
    from hpea_analysis.analysis.metrics import summary
    from hpea_analysis.control.registry import CONTROLLER_NAMES
    from hpea_analysis.sim.loop import run
    from hpea_analysis.sim.scenarios import (Scenario, ScenarioError, Segment, check_bandwidth,
                                             paper_scenario, reference_exports)

    sc = paper_scenario().time_scaled(0.1 if quick else 0.25)
    worst, det = 0.0, {}
    for name in CONTROLLER_NAMES:
        base = summary(run(name, sc, p))["rmse_mm"]
        for how, tab in reference_exports(sc, p.dt_plant).items():
            rel = abs(summary(run(name, tab, p))["rmse_mm"] / base - 1.0)
            det[f"{name} {how}"] = rel
            worst = max(worst, rel)
    refused = {}
    for label, f, Ts in (("plant grid", 0.5 / p.dt_plant, p.dt_plant), ("mpc2", 60.0, 0.01)):
        sine = Scenario((Segment("sine", 0.2, amplitude=1e-3, frequency=f),))
        try:
            check_bandwidth(sine, Ts)
            refused[label] = False
        except ScenarioError:
            refused[label] = True
    det["refused above Nyquist"] = refused
    ok = worst <= 0.02 and all(refused.values())
    return [CheckResult("V29", "tabulated references: largest relative RMSE difference to the "
                        "scenario run", worst, "<= 0.02; content above Nyquist refused", ok,
                        ", ".join(REGISTRY_BY_ID["V29"].tests), details=det)]


#: The goal for our controller: its RMSE at least this many percent below MPC3's
#: on the paper scenario with the paper's (Table 1) tuning ...
OFMPC_GOAL_REDUCTION_PCT = 30.0
#: ... and its median calculation time per sample at most this [ms] (the real-time check).
OFMPC_MEDIAN_MS_MAX = 1.0


def offset_free_record(ours: dict, mpc3: dict, details: dict | None = None) -> CheckResult:
    """V32's record from the Table 2 records (:func:`hpea_analysis.analysis.metrics.summary`) of
    the offset-free MPC (``ours``) and MPC3 (``mpc3``) on the paper scenario: the figure is the
    RMSE ratio ours / MPC3; it passes when the ratio is at most 1 - goal/100 (0.7), our run
    completed with a median time per sample <= :data:`OFMPC_MEDIAN_MS_MAX` ms and no solver
    failure, fallback or bound violation, and MPC3's run completed."""
    spec = REGISTRY_BY_ID["V32"]
    ratio = ours["rmse_mm"] / mpc3["rmse_mm"] if mpc3["rmse_mm"] > 0 else math.nan
    counts = {k: int(ours[k]) for k in ("solver_failures", "fallbacks", "bound_violations")}
    limit = 1.0 - OFMPC_GOAL_REDUCTION_PCT / 100.0
    ok = bool(math.isfinite(ratio) and ratio <= limit and ours["completed"] and mpc3["completed"]
              and all(v == 0 for v in counts.values()) and ours["calc_median_ms"] <= OFMPC_MEDIAN_MS_MAX)
    det = {"rmse_mm": ours["rmse_mm"], "mpc3_rmse_mm": mpc3["rmse_mm"], "ratio_limit": limit,
           "completed": bool(ours["completed"]), "mpc3_completed": bool(mpc3["completed"]), **counts,
           "calc_median_ms": ours["calc_median_ms"], "mpc3_calc_median_ms": mpc3["calc_median_ms"],
           "median_limit_ms": OFMPC_MEDIAN_MS_MAX, **(details or {})}
    return CheckResult("V32", "offset-free MPC (ours) on the paper scenario: RMSE ratio to MPC3's", ratio,
                       f"<= {limit:g}, median <= {OFMPC_MEDIAN_MS_MAX:g} ms per sample, 0 solver failures, "
                       "0 fallbacks, 0 bound violations", ok, ", ".join(spec.tests), details=det)


def measure_offset_free(p: Params = TABLE1, quick: bool = True) -> list[CheckResult]:
    """V32, the measured part: MPC3 and the offset-free MPC with their default (Table 1) settings
    on the paper scenario at full length (11 s simulated; about a second of wall time once
    compiled) on plant ``p``, judged by :func:`offset_free_record`. The rest of the row (the QP
    properties under hypothesis, the Kalman gain, zero offset under a constant force) is its
    tests'."""
    from hpea_analysis.analysis.metrics import summary
    from hpea_analysis.control.offset_free import NAME
    from hpea_analysis.sim.loop import run
    from hpea_analysis.sim.scenarios import paper_scenario

    sc = paper_scenario()
    s = {name: summary(run(name, sc, p)) for name in ("mpc3", NAME)}
    return [offset_free_record(s[NAME], s["mpc3"], {"scenario": sc.name, "duration_s": sc.duration})]


MEASURERS: dict[str, Callable[..., list[CheckResult]]] = {
    "hessians": measure_hessians,
    "unconstrained_law": measure_unconstrained_law,
    "qp_properties": measure_qp_properties,
    "faults": measure_faults,
    "nonfinite": measure_nonfinite,
    "invalid_inputs": measure_invalid_inputs,
    "jacobians": measure_jacobians,
    "golden": measure_golden,
    "plant": measure_plant,
    "real_time": measure_real_time,
    "loops": measure_loops,
    "audit": measure_audit,
    "accuracy": measure_accuracy,
    "backends": measure_backends,
    "formulations": measure_formulations,
    "atomic_outputs": measure_atomic_outputs,
    "references": measure_references,
    "offset_free": measure_offset_free,
}



def run_measurers(p: Params, specs: Iterable[CheckSpec], quick: bool = True, progress=None
                  ) -> tuple[list[CheckResult], dict[str, float]]:
    """Run the measurers of ``specs`` (each once) and keep the records of those rows.

    A measurer that cannot run (a module not available, an exception) gives a failing
    ``"not measured: ..."`` record naming the error for each of its rows: the failure is shown,
    never dropped. Returns the records and the wall time of each measurer [s].
    """
    specs = [s for s in specs if s.measure]
    by_key: dict[str, list[CheckSpec]] = {}
    for s in specs:
        by_key.setdefault(s.measure, []).append(s)
    out: list[CheckResult] = []
    wall: dict[str, float] = {}
    for key, rows in by_key.items():
        ids = {s.id for s in rows}
        if progress is not None:
            progress.log(f"[verify] {key} ({', '.join(sorted(ids, key=lambda i: int(i[1:])))}) ...")
        t0 = time.perf_counter()
        try:
            got = MEASURERS[key](p, quick)
        except Exception as exc:  # noqa: BLE001 -- shown as a failing row with the reason
            got = [not_measured(s, f"{key} failed: {type(exc).__name__}: {exc}") for s in rows]
        wall[f"{key}_wall_s"] = round(time.perf_counter() - t0, 3)
        kept = [c for c in got if row_of(c.id) in ids]
        for s in rows:
            if not any(row_of(c.id) == s.id for c in kept):
                kept.append(not_measured(s, f"{key} returned no record for {s.id}"))
        out += kept
    return out, wall


def quick_checks(p: Params = TABLE1, progress=None, findings: Iterable[Finding] | None = None
                 ) -> tuple[list[Row], dict[str, float]]:
    """What ``hpea verify`` measures: every row whose measurer is quick, with ``params``,
    judged against the expected ``findings`` (default: the shipped file) on those rows."""
    specs = [s for s in REGISTRY if s.quick]
    got, wall = run_measurers(p, specs, quick=True, progress=progress)
    quick_ids = {s.id for s in specs}
    findings = default_findings() if findings is None else tuple(findings)
    rows = [r for r in assemble_rows([("verify", c) for c in got],
                                     findings=[f for f in findings if f.row in quick_ids])
            if r.spec.id in quick_ids]
    return rows, wall


@dataclass(frozen=True)
class ReportTable:
    """The verdicts of the report's verification table (the report's verification section
    renders them; nothing here builds it).

    ``rows``: one :class:`~hpea_analysis.verification.verdicts.Row` per registry entry;
    ``own``: the records measured here; ``missing``: the "not measured" records of rows nobody
    measured; ``wall``: wall time of each measurer [s].
    """

    rows: list
    own: list
    missing: list
    wall: dict


def report_measurements(pairs: Iterable[tuple[str, CheckResult]]) -> list[CheckSpec]:
    """The rows whose measurer the report runs, given the other sections' ``(section, record)``
    pairs: always for the rows verification owns (V6-V10, V19-V21), otherwise only for rows no
    section measured."""
    provided = {row_of(c.id) for _, c in pairs}
    return [s for s in REGISTRY if s.measure and (s.always or s.id not in provided)]


def report_table(p: Params, pairs: list[tuple[str, CheckResult]], todo: list[CheckSpec], quick: bool = True,
                 after_each: Callable[[], None] | None = None,
                 findings: Iterable[Finding] | None = None) -> ReportTable:
    """Measure the rows ``todo`` (:func:`report_measurements`), one measurer at a time
    (``after_each`` is called after each), and assemble every row from the sections' records
    and these, judged against the expected ``findings`` (default: the shipped file); a row
    nobody measured gets a failing "not measured" record with its reason."""
    own, wall = [], {}
    for key in dict.fromkeys(s.measure for s in todo):
        got, w = run_measurers(p, [s for s in todo if s.measure == key], quick=quick)
        own += got
        wall.update(w)
        if after_each is not None:
            after_each()
    rows = assemble_rows(pairs + [("verification", c) for c in own], findings=findings)
    missing = [not_measured(r.spec, r.spec.unmeasured_reason or "no section or measurer produced this row")
               for r in rows if not r.primary]
    if missing:
        rows = assemble_rows(pairs + [("verification", c) for c in own + missing], findings=findings)
    return ReportTable(rows, own, missing, wall)
