"""Report sections on the model: parameters, modelling choices, derivation, plant checks,
environment/manifest, and the summary that opens the report."""

from __future__ import annotations

import hashlib
import platform
import sys
from pathlib import Path

import numpy as np

from hpea_analysis.analysis import plant_checks as PC
from hpea_analysis.constants import CONTROLLER_NAMES
from hpea_analysis.bench.throughput import plant_throughput
from hpea_analysis.control.settings import settings_table
from hpea_analysis.model import symbolic as S
from hpea_analysis.params import param_table, params_hash
from hpea_analysis.report.blocks import Bullets, Figure, Math, Section, Table, Text
from hpea_analysis.report.context import ReportContext
from hpea_analysis.report.labels import LABEL
from hpea_analysis.report.provenance import git_describe, package_versions
from hpea_analysis.report.runs import closed_loop_summaries
from hpea_analysis.report.sections.reproducibility import report_inputs

__all__ = ["parameters_section", "modelling_section", "derivation_section",
           "plant_checks_section", "environment_section", "summary_section", "MODELLING_CHOICES"]


def _report_settings(ctx: ReportContext) -> tuple[dict[str, list[dict]], list[str]]:
    """Each controller's settings table as the report's Table 2 runs use them
    (:meth:`ReportContext.settings_for`: the parameter file's table, else Table 1's), and the
    controllers whose settings differ from Table 1's."""
    used = {n: ctx.settings_for(n) for n in CONTROLLER_NAMES}
    return {n: settings_table(s) for n, s in used.items()}, [n for n in CONTROLLER_NAMES if n in ctx.settings]


def parameters_section(ctx: ReportContext) -> Section:
    rows = param_table(ctx.params)
    sec = Section("parameters", "Parameters (Table 1, SI)")
    src = f" with overrides from `{ctx.params_path}`" if ctx.params_path else ""
    sec.blocks.append(Text(f"The parameter set used throughout{src}: value in SI, unit, source "
                           "(Table 1 of the paper, Section 4/Table 2 text, derived, or our choice), "
                           "and meaning. Parameter-set hash (SHA-256): "
                           f"`{params_hash(ctx.params)[:16]}`."))
    sec.blocks.append(Table(["name", "value", "unit", "source", "description"],
                            [[r["name"], repr(r["value"]), r["unit"], r["source"], r["description"]] for r in rows]))
    dims = PC.dimensional_checks(ctx.params)
    sec.blocks.append(Text("**Dimensional audit of Table 1.** Each value checked against the equation "
                           "that uses it; constants recomputed from K and R."))
    sec.blocks.append(Table(["item", "equation", "expected", "Table 1", "consistent", "note"],
                            [[d.item, d.equation, d.expected, d.table1,
                              "yes" if d.consistent else "NO", d.note] for d in dims]))
    settings, changed = _report_settings(ctx)
    sec.blocks.append(Text("**Controller settings.** Each controller's settings (the TOML table named after it, "
                           "`hpea_analysis.control.settings`), as the report's Table 2 runs and their figures use "
                           "them: value in SI, unit, source and meaning." + (
                               " The parameter file's tables " + ", ".join(f"`[{n}]`" for n in changed)
                               + " change these from the paper's (Table 1); the verification rows, the loop "
                               "analysis and the Appendix A audit check the paper's settings."
                               if changed else "")))
    for name, srows in settings.items():
        sec.blocks.append(Table(["name", "value", "unit", "source", "description"],
                                [[r["name"], repr(r["value"]), r["unit"], r["source"], r["description"]]
                                 for r in srows], caption=f"[{name}]: {LABEL[name]}"))
    sec.json_files["parameters.json"] = {"params": rows, "hash": params_hash(ctx.params),
                                         "settings": settings, "settings_changed_from_table1": changed,
                                         "dimensional_checks": [d.__dict__ for d in dims]}
    ev = PC.modelling_evidence(ctx.params)
    jump = next(c for c in PC.flow_continuity(ctx.params) if c.id == "V16-T1").figure
    findings = [
        f"Table 1's rounded C_1, C_2 and P_cr make the two branches of (6) differ by {jump:.2e} (relative) at "
        "P_d/P_u = P_cr; with the constants recomputed from K and R the jump is below 1e-15.",
        f"Gamma is given in Pa s, the unit of the error integral, yet (21) applies it to the dimensionless phi_j, "
        f"where 5000 would never bind; we bound the integral (term <= {ev['PI_integral_term_max']:g}).",
        f"The orifice fit (7) has no stated unit; read in mm^2 it gives a force lag kappa ~ "
        f"{ev['kappa_equiv_mm2_1_s']:.0f} 1/s at (16), consistent with kappa = 70, while lambda_8 = 5e-5 m^2 "
        f"is {ctx.params.lambda_8 / (ev['orifice_fit_at_z1_fit_units'] * ctx.params.orifice_fit_unit):.1f}x the "
        "fit's secant over [0, 1].",
    ]
    sec.results = {"n_parameters": len(rows),
                   "table1_inconsistencies": [d.item for d in dims if not d.consistent],
                   "findings": findings}
    return sec


#: Choices made where the paper is silent or ambiguous: (name, parameter, choice, why).
MODELLING_CHOICES = [
    ("Units of the orifice fit (7)", "orifice_fit_unit = 1e-6",
     "(7) gives the area in mm^2",
     "A_v(z=1) = {orifice_fit_at_z1_fit_units:.3g} fit units. With mm^2 the chamber-A charging rate at (16), "
     "valve fully open, is {dPA_dt_at_op_full_open_mm2_Pa_s:.3g} Pa/s, i.e. kappa = Psi K_p,p = "
     "{kappa_equiv_mm2_1_s:.0f} 1/s, the same order as the paper's kappa = 70 (Psi = {Psi_implied_by_kappa_Pa_s:.3g} "
     "Pa/s). Taking lambda_8 = 5e-5 m^2 literally would give {kappa_equiv_lambda8_m2_1_s:.0f} 1/s, 17x the paper's "
     "kappa, and a 4.95 mm^2 orifice matches a 1/8-inch proportional valve. lambda_8 (MPC1's linear orifice) is kept "
     "as printed and its mismatch with (7) is reported in the Appendix A audit."),
    ("Bound Gamma of the PI integral (21)", "gamma_mode = 'error_integral'",
     "Gamma bounds the trapezoidal error integral (Pa s); the term is at most K_I,p Gamma",
     "Table 1 gives Gamma in Pa s, the unit of the error integral, not of phi_j (dimensionless). "
     "As printed the bound 5000 on a valve command never binds (|u| <= 1). The integral term is then at most "
     "K_I,p Gamma = {PI_integral_term_max:g}. 'as_printed' is available."),
    ("Bounds on F_p,d", "F_p_min, F_p_max (derived)",
     "[{F_pd_bounds_N[0]:.1f}, {F_pd_bounds_N[1]:.1f}] N",
     "What (20) can deliver with P_atm <= P_A,d, P_B,d <= P_s: the limit is reached when one chamber is at P_s "
     "or P_atm (both limits coincide with (P_s - P_atm) A_A and -(P_s - P_atm) A_B)."),
    ("Stick-slip at a fixed step", "v_stick = 1e-4 m/s",
     "Karnopp: stuck when v = 0 and |F_p + F_e| <= F_sf; velocity zero-crossings within a step and |v| < v_stick "
     "with |F| <= F_sf set v = 0",
     "A break-away (|F| > F_sf) gains at least (F_sf - F_kf)/m_L dt = {breakaway_dv_per_step_m_s:.2e} m/s in one "
     "step, above the band, so the band never re-sticks a genuine break-away; friction (2) is evaluated at every "
     "RK4 stage."),
    ("End stops", "L_S/2",
     "perfectly inelastic stops at +/- L_S/2; the stop reacts any force pushing into it",
     "At a stop the chamber length is L_DV = 0.03 m > 0, so (4)-(5) stay finite."),
    ("Integration scheme", "integrator = 'rk4', dt_plant = 0.5 ms",
     "classical RK4 at Table 1's 0.5 ms",
     "dt/tau_v = {spool_dt_over_tau:.2f} (RK4's real-axis stability limit is 2.79); pneumatic natural frequency "
     "{pneumatic_natural_freq_rad_s:.1f} rad/s. Step-halving error is in the plant checks (V14)."),
    ("Flow direction", "-",
     "(6) with the roles of P_u and P_d swapped when the chamber pressure exceeds the supply or falls below "
     "atmosphere",
     "Closed valves and piston motion can take a chamber below P_atm (expansion); (6) as printed is undefined "
     "there."),
    ("Friction at |F| = F_sf exactly", "-", "stick", "(2) leaves the equality open."),
    ("Inner PI rate with MPC2/MPC3", "Ts_pi = 1 ms",
     "1 ms, the linear controller's period (Table 2)",
     "Evidence in the closed-loop section (runs at several rates)."),
]


def modelling_section(ctx: ReportContext) -> Section:
    ev = PC.modelling_evidence(ctx.params)
    sec = Section("modelling", "Modelling choices")
    sec.blocks.append(Text("Where the paper is silent or ambiguous we chose, and made the choice a parameter. "
                           "The evidence is computed from the paper's own parameters."))
    rows = [[name, param, choice.format(**ev), why.format(**ev)] for name, param, choice, why in MODELLING_CHOICES]
    sec.blocks.append(Table(["question", "parameter", "choice", "evidence"], rows))
    sec.json_files["modelling_choices.json"] = {"choices": [dict(zip(("question", "parameter", "choice", "evidence"), r))
                                                            for r in rows], "evidence": ev}
    sec.results = {"evidence": ev}
    return sec


def derivation_section(ctx: ReportContext) -> Section:
    sec = Section("derivation", "The sympy derivation")
    sec.blocks.append(Text("Every equation is typed once in `hpea_analysis/model/symbolic.py`. The numeric plant "
                           "(`hpea_analysis/model/_generated.py`, compiled with numba) and all Jacobians are "
                           "generated from these expressions. The equations below (MathML in the HTML page, "
                           "LaTeX in the Markdown) are printed by sympy from the same objects."))
    for d in S.key_equations():
        sec.blocks.append(Math(d.latex, d.name, d.mathml))
    dFp, kap = S.derive_force_lag()
    sec.blocks.append(Text(f"Substituting (23) into the time derivative of (3) with (20) gives "
                           f"dF_p/dt = {dFp}, i.e. kappa = {kap} (derived, not assumed)."))
    return sec


def _plot_convergence(res):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    d = res.details
    h = np.array(d["steps_s"]) * 1e3
    ax.loglog(h, d["smooth_errors"], "o-", label="smooth case")
    ax.loglog(h, d["stick_slip_errors"], "s-", label="stick-slip case")
    ax.set_xlabel("plant step [ms]")
    ax.set_ylabel("max relative error vs 7.8 us run")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax.set_title("V14: step-halving convergence")
    return fig


def _plot_flow(p):
    import matplotlib.pyplot as plt
    import sympy as sp

    r = np.linspace(0.0, 0.9995, 400)  # r = 1 exactly: sympy folds constants, sqrt(-eps)
    subs = S.param_subs(p)
    Pu = p.P_s
    f = sp.lambdify(S.P_B, S.mass_flow(1.0, Pu, S.P_B).subs(subs), "math")
    flow = np.array([f(x * Pu) for x in r]) * 1e-6 * 1e3  # g/s per mm^2
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    ax.plot(r, flow)
    ax.axvline(p.P_cr, color="k", ls="--", lw=0.8, label=f"P_cr = {p.P_cr}")
    ax.set_xlabel("P_d / P_u")
    ax.set_ylabel("mass flow [g/s per mm^2], P_u = P_s")
    ax.set_title("Orifice flow (6): choked and unchoked")
    ax.legend()
    ax.grid(alpha=0.3)
    return fig


def plant_checks_section(ctx: ReportContext) -> Section:
    checks = ctx.get("plant_checks", lambda: PC.all_plant_checks(ctx.params))
    sec = Section("plant_checks", "Plant checks")
    sec.blocks.append(Text("Measured properties of the generated nonlinear plant (VERIFICATION.md rows V14-V17, "
                           "V22). The same properties are asserted by the tests named in the last column."))
    sec.blocks.append(Table(["id", "check", "figure", "threshold", "pass", "test"],
                            [[c.id, c.what, c.figure, c.threshold, "PASS" if c.passed else "FAIL", c.test]
                             for c in checks]))
    conv = next(c for c in checks if c.id == "V14")
    sec.blocks.append(Figure("plant_convergence", _plot_convergence(conv),
                             "Step-halving convergence of the plant integrator (RK4): look at the slope of "
                             "each line (about 4 decades of error per decade of step for a fourth-order "
                             "method, less in the stick-slip case, where friction switches inside a step) "
                             "and at the error of the 0.5 ms step the report runs at."))
    sec.blocks.append(Figure("orifice_flow", _plot_flow(ctx.params),
                             "Orifice flow (6) per unit area: look at the flat part left of the dashed line "
                             "(choked: the flow does not depend on the downstream pressure below P_cr) and "
                             "the fall to zero as P_d reaches P_u."))
    thr = ctx.get("plant_throughput", lambda: plant_throughput(ctx.params))
    sec.blocks.append(Text(f"Plant throughput on this machine: {thr['steps_per_s']:,.0f} steps/s "
                           f"(median of {thr['repeats']} runs of {thr['steps']} steps, one core), i.e. the "
                           f"paper's 0.5 ms step runs {thr['realtime_factor']:,.0f}x faster than real time."))
    sec.checks = list(checks)
    sec.results = {c.id: {"figure": c.figure, "passed": c.passed} for c in checks}
    sec.timings = {"plant_steps_per_s": thr["steps_per_s"]}
    return sec




def _file_hash(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def environment_section(ctx: ReportContext) -> Section:
    sec = Section("environment", "Environment and reproducibility")
    manifest = {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "machine": platform.machine(),
        "git_describe": git_describe(),
        "packages": package_versions(),
        "params_hash": params_hash(ctx.params),
        "params_file": str(ctx.params_path) if ctx.params_path else None,
        "scenarios": dict(sorted(ctx.cache.get("scenario_hashes", {}).items())),
        "seeds": dict(sorted(ctx.cache.get("seeds", {}).items())),
        "inputs": report_inputs(ctx),  # what V24 compares first
    }
    if ctx.params_path:
        manifest["params_file_sha256"] = _file_hash(ctx.params_path)
    if ctx.scenario_path:
        manifest["scenario_file_sha256"] = _file_hash(ctx.scenario_path)
    sec.json_files["manifest.json"] = manifest
    sec.blocks.append(Table(["item", "value"], [["Python", manifest["python"]],
                                                ["platform", manifest["platform"]],
                                                ["git describe", manifest["git_describe"]],
                                                ["parameter hash", manifest["params_hash"][:16]]]
                            + [[k, v] for k, v in manifest["packages"].items()]))
    sec.blocks.append(Text("`manifest.json` records the above plus scenario hashes and seeds. Two runs on the "
                           "same machine give byte-identical JSON except `timings.json` and fields ending in "
                           "`_ms`/`_us`/`_s` that hold wall-clock measurements."))
    return sec


def _headline(res: dict) -> dict[str, list[str]]:
    """What was reproduced, what was not, what is wrong in the paper, from the sections' results."""
    from hpea_analysis.analysis.metrics import PAPER_TABLE2

    from hpea_analysis.report.sections.identified import headline

    rep, notrep, wrong = [], [], []
    t2 = res.get("table2", {})
    ctrls = [c for c in CONTROLLER_NAMES if isinstance(t2.get(c), dict)]
    if ctrls:
        ours = ", ".join(f"{c.upper()} {t2[c]['rmse_mm']:.1f} mm" for c in ctrls)
        paper = ", ".join(f"{c.upper()} {PAPER_TABLE2[c]['rmse_mm']:.1f} mm" for c in ctrls)
        on = f" on `{t2['scenario']}`" if t2.get("scenario") else ""
        notrep.append(f"Table 2 RMSE{on}: ours {ours}; paper {paper}. Only the reference trajectory was fitted "
                      "(to the linear column, section 'Table 2 on the identified trajectory'); no parameter of the "
                      "plant or the controllers was fitted to the paper's numbers.")
        rk = t2.get("ranking", [])
        if rk:
            line = (f"Ranking by RMSE{on}: ours {' < '.join(r.upper() for r in rk)}; "
                    "paper MPC3 < MPC2 < MPC1 < LINEAR.")
            (rep if rk == ["mpc3", "mpc2", "mpc1", "linear"] else notrep).append(line)
        if "claims_ordering_holds" in t2:
            rep.append(f"{t2['claims_ordering_holds']} of the paper's 5 relative claims hold in direction{on} "
                       "(their percentages: see Table 2).")
        fails = sum(int(t2[c].get("solver_failures", 0)) + int(t2[c].get("bound_violations", 0)) for c in ctrls)
        rep.append(f"All four controllers run on the nonlinear plant with {fails} solver failures or bound "
                   "violations in Table 2's runs; calculation times are in Table 2 and Performance.")
    sp = res.get("sensitivity_paper", {})
    if sp.get("ranking"):
        rk = sp["ranking"]
        (rep if rk == ["mpc3", "mpc2", "mpc1", "linear"] else notrep).append(
            f"Sensitivity case, the mild `{sp['scenario']}` trajectory (amplitudes our choice; its own section): "
            f"ranking ours {' < '.join(r.upper() for r in rk)}; {sp['claims_ordering_holds']} of the 5 relative "
            "claims hold in direction there.")
    sens = res.get("sensitivity", {})
    if sens.get("best_counts"):
        bc = sens["best_counts"]
        notrep.append("Across the amplitude family the best controller is "
                      + ", ".join(f"{k.upper()} at {v}" for k, v in bc.items() if v) + f" of {sum(bc.values())} amplitudes.")
    au = res.get("audit", {})
    if au:
        n, d = au.get("n_elements", 0), au.get("discrepancies", [])
        rep.append(f"Appendix A: {n - len(d)} of {n} printed elements equal the sympy derivation at (16) and elsewhere.")
        if d:
            wrong.append(f"Appendix A discrepancies: {', '.join(d)} (sizes and consequences in the audit).")
        if "lambda_8_over_secant" in au:
            wrong.append(f"lambda_8 = 5e-5 m^2 is {au['lambda_8_over_secant']:.1f}x the secant of the orifice fit (7) "
                         "read in mm^2; MPC1's model over-predicts the valve gain accordingly.")
    lo = res.get("loops", {})
    if lo and not lo.get("all_stable", True):
        wrong.append("Not every loop is stable around (16): MPC1's unconstrained law closed around the "
                     "linearized full plant (orifice secant gain) has poles outside the unit circle (loop analysis).")
    acc = res.get("accuracy", {})
    if acc.get("kappa_identified_free_1_s"):
        lo_k, hi_k = acc["kappa_identified_free_1_s"]
        notrep.append(f"kappa identified on the plant with the PI loop ranges {lo_k:.0f}-{hi_k:.0f} 1/s with the "
                      "step amplitude (Table 1: 70); (24) holds only for mid-size steps.")
    return {"headline": headline(res.get("identified", {})), "reproduced": rep, "not_reproduced": notrep,
            "paper_issues": wrong}


#: At most this many findings about the paper on the first screen (the rest: below).
FIRST_SCREEN_FINDINGS = 5


def _first_screen(res: dict) -> tuple[list, dict]:
    """The claims table, the physical-limit bracket and the findings about the paper."""
    from hpea_analysis.study.claims import paper_claims

    ms = (res.get("study", {}).get("studies") or {}).get("matching_set")
    judged = ms.get("judged") if ms else None
    realtime = res.get("_table2_timing")
    source = f"[study matching_set](#study), {ms['complete_cases']} admissible trajectories" if ms else ""
    claims = paper_claims(judged, realtime, source)
    blocks = [Text("**What this report concludes about the paper.** Each claim of the abstract and "
                   "Section 4 on the trajectories that reproduce the paper's linear figures AND on which "
                   "the paper's MPC figures are physically possible (the admissible set; section 'Table 2 on "
                   "the identified trajectory'). Verdicts: holds / holds in direction only / does not hold / "
                   "cannot be decided."),
              Table(["Claim", "paper", "ours (admissible set)", "verdict", "reason", "evidence"],
                    [[c["claim"], c["paper"], c["ours"], f"**{c['verdict']}**", c["reason"], c["evidence"]]
                     for c in claims], caption="The paper's claims, one verdict each", anchor="claims")]
    lim = res.get("physical_limit", {})
    rows = lim.get("scenarios", [])
    if rows:
        def line(r):
            ach = r["achievable_mm"]
            return (f"`{r['file']}`: no controller can go below **{r['lower_bound_mm']:.1f} mm** "
                    + (f"(achievable {ach:.1f} mm)" if isinstance(ach, float) and ach == ach else "")
                    + ("; the paper's MPC3 23.9 mm is possible there" if r["admissible"] else
                       "; **the paper's MPC3 23.9 mm is physically impossible there**"))
        blocks.append(Text("**The physical limit** (certified lower bound on the RMSE of any controller "
                           "that stays off the end stops, and the best tracking found on the plant; section "
                           "'The physical limit'):"))
        blocks.append(Bullets([line(r) for r in rows]))
    dist = (ms or {}).get("limits", {}).get("per_controller") if ms else None
    if dist:
        from hpea_analysis.report.labels import LABEL

        blocks.append(Text(
            "**Distance to the limit over the admissible set** (RMSE / certified lower bound of each "
            "trajectory, median and smallest, over the runs that stay off the end stops): "
            + "; ".join(f"{LABEL[c]} {d['median_rmse_over_bound']:.2f} (smallest "
                        f"{d['min_rmse_over_bound']:.2f}; {d['in_scope']} of {d['runs']} runs in scope)"
                        for c, d in sorted(dist.items(), key=lambda kv: kv[1]["median_rmse_over_bound"])
                        if d["in_scope"])
            + f". Runs below their bound: {ms['limits']['below_bound']} (none may be)."))
    # the real-time row is wall clock: under a timing key (results.json stays byte-stable, V24)
    rt = [c for c in claims if c["claim"].startswith("real-time")]
    return blocks, {"claims": [c for c in claims if c not in rt], "realtime_claim_ms": rt,
                    "distance_over_admissible_set": dist}


def summary_section(ctx: ReportContext, sections: list[Section]) -> Section:
    sec = Section("summary", "Summary")
    checks = [c for s in sections for c in s.checks]
    n_pass = sum(c.passed for c in checks)
    findings = [f for s in sections for f in s.results.get("findings", [])]
    res = {s.key: s.results for s in sections}
    t2s = closed_loop_summaries(ctx) if ctx.builds("table2") else {}
    from hpea_analysis.constants import MPC_NAMES

    if all(n in t2s for n in MPC_NAMES):
        res["_table2_timing"] = {n: {k: t2s[n][k] for k in ("Ts_ms", "calc_avg_ms", "calc_p99_ms")}
                                 for n in MPC_NAMES}
    head = _headline(res)
    first, first_res = _first_screen(res)
    sec.blocks += first
    wrong = head["paper_issues"] + findings
    if wrong:
        sec.blocks.append(Text("**Findings about the paper**"))
        sec.blocks.append(Bullets(wrong[:FIRST_SCREEN_FINDINGS]))
    ver = res.get("verification", {})
    if ver:
        v = ver.get("verdicts", {})
        nm = len(ver.get("not_measured", []))
        n_fail = v.get("fail", 0) - nm
        sec.blocks.append(Text(
            f"Verification ({ver.get('rows', 0)} rows of VERIFICATION.md, section 'Verification table'): "
            f"{v.get('pass', 0)} pass, {v.get('finding', 0)} finding, {n_fail} fail, {nm} not measured "
            "(pass / finding / fail / not measured, as `hpea verify`)."))
    for title, key in (("What we reproduced", "reproduced"), ("What we did not reproduce", "not_reproduced")):
        if head[key]:
            sec.blocks.append(Text(f"**{title}**"))
            sec.blocks.append(Bullets(head[key]))
    if len(wrong) > FIRST_SCREEN_FINDINGS:
        sec.blocks.append(Text("**Further findings about the paper**"))
        sec.blocks.append(Bullets(wrong[FIRST_SCREEN_FINDINGS:]))
    sec.results = {"checks_passed": n_pass, "checks_total": len(checks), "findings": findings, **head,
                   **first_res}
    return sec
