"""Report section of the Appendix A audit (V12): the element table, the discrepancies and their
consequences, the orifice finding, the 16 versions of f and g. The data and the verdicts are
:func:`hpea_analysis.analysis.appendix_a.audit_analysis`."""

from __future__ import annotations

from hpea_analysis.analysis.appendix_a import audit_analysis
from hpea_analysis.model import linear as L
from hpea_analysis.params import Params
from hpea_analysis.report.blocks import Bullets, Figure, Section, Table, Text
from hpea_analysis.report.runs import report_scenario
from hpea_analysis.sim.golden import golden_scenario

__all__ = ["audit_section"]


def _audit_source(ctx):
    """The reference of the audit's closed-loop comparison (quick: the short golden scenario)."""
    if ctx.quick:
        return golden_scenario()
    return report_scenario(ctx)


def audit_section(ctx):
    """Report section: the Appendix A audit (V12), the orifice finding, the 16 versions."""
    p = ctx.params
    aa = ctx.get("appendix_a", lambda: audit_analysis(p, _audit_source(ctx)))
    data = aa.data
    els = data["elements"]
    disc = data["discrepancies"]
    rows = [[r["matrix"], f"{r['name']} [{r['row']},{r['col']}]", r["printed_at_op"], r["derived_at_op"],
             r["rel_diff_at_op"], r["max_rel_diff_spread"], r["verdict"]] for r in els
            if not (r["name"] == "0" and r["verdict"] == "match")]
    n_zero = sum(1 for r in els if r["name"] == "0" and r["verdict"] == "match")
    o = data["orifice_linear_model"]
    blocks = [
        Text("Every element of (A1)-(A9) transcribed as printed (in `hpea_analysis/appendix_a.py`) and "
             "compared with the Jacobians (12) of the sympy model: symbolically, at (16), and at "
             f"{data['n_points_spread'] - 1} other operating points (positions +/-6 cm, velocities +/-0.2 m/s, "
             "pressures inside the valve-mode region of (16)), each also with lambda_9 = "
             f"{data['lambda_9_probe_m2']:g} m^2 so that the lambda_9 terms are exercised. The compared "
             "quantity is the bracket multiplied by T_s in (A1), (A2), (A4), (A5), (A7), (A8), i.e. the "
             "continuous matrix of (12); A_d = I + T_s A_c holds exactly (tests). Relative difference: "
             "|printed - derived| / max(|printed|, |derived|)."),
        Table(["matrix", "element", "printed at (16)", "derived at (16)", "rel. diff (16)",
               "max rel. diff (spread)", "verdict"], rows,
              caption=f"Appendix A elements ({n_zero} structural zeros that match are omitted here; all "
                      "are in appendix_a.json)"),
        Text("**Discrepancies** (each with its size and consequence):"),
        Bullets([f"({r['matrix']}) {r['name']}: {r['verdict']}. {r['note']}" for r in disc]),
    ]
    pc = data["prediction_consequence"]
    blocks.append(Text(
        f"Consequence of b23: the printed valve-3 gain is {pc['b23_printed_over_derived']:.4g}x the derived one "
        f"at (16). One sample with u_v3 = {pc['u_v3']:g}: the printed model predicts dP_B = "
        f"{pc['dP_B_printed_Pa']:.4g} Pa (dF_p = {pc['dF_p_printed_N']:.4g} N), the derived one "
        f"{pc['dP_B_derived_Pa']:.4g} Pa ({pc['dF_p_derived_N']:.4g} N). The a11 sign is invisible at (16) "
        "(v_op = 0): no consequence for the paper's fixed operating point."))
    mc = data["mpc_consequence"]
    if mc.get("available"):
        blocks.append(Text(
            "Unconstrained MPC1 law designed on the printed matrices vs on the derived ones: relative "
            f"difference of the state gain {mc['rel_diff_K_x']:.3g}; closed-loop spectral radius on the "
            f"derived model {mc['spectral_radius_on_derived_model_printed_law']:.6f} (printed law) vs "
            f"{mc['spectral_radius_on_derived_model_derived_law']:.6f} (derived law)."))
    else:
        blocks.append(Text("Unconstrained MPC1 law on the printed matrices: **pending** "
                           f"({mc['reason']}); `printed_model('mpc1')` is ready for it."))
    cl = data["closed_loop_comparison"]
    if cl.get("available"):
        d, q = cl["derived"], cl["printed"]
        blocks.append(Table(
            ["MPC1 model", "RMSE [mm]", "max |error| [mm]", "mean |F_p| [N]", "mean |F_e| [N]",
             "solver failures", "fallbacks", "completed"],
            [["derived (A1)-(A3)", d["rmse_mm"], d["max_abs_error_mm"], d["mean_abs_fp_N"], d["mean_abs_fe_N"],
              d["solver_failures"], d["fallbacks"], d["completed"]],
             ["as printed", q["rmse_mm"], q["max_abs_error_mm"], q["mean_abs_fp_N"], q["mean_abs_fe_N"],
              q["solver_failures"], q["fallbacks"], q["completed"]]],
            caption=f"MPC1 on the nonlinear plant with the derived and the printed matrices ({cl['scenario']})"))
    else:
        blocks.append(Text(f"Closed-loop comparison of MPC1 on the printed matrices: **pending** ({cl['reason']})."))
    blocks += [
        Text("**Linear orifice model vs (7)** (our finding): with the plant's fit unit "
             f"({o['orifice_fit_unit_m2']:g} m^2, A_v(1) = {o['A_v_at_1_m2']:.4g} m^2), lambda_8 = "
             f"{o['lambda_8_m2']:g} m^2 is {o['lambda_8_over_secant']:.3f}x the secant, "
             f"{o['lambda_8_over_lsq']:.3f}x the least-squares slope through the origin and "
             f"{o['lambda_8_over_tangent_max']:.3f}x the steepest tangent ({o['tangent_max_m2']:.4g} m^2 at "
             f"z = {o['z_tangent_max']:.3f}). lambda_8 equals the secant if (7) is read in units of "
             f"{o['fit_unit_making_lambda_8_the_secant_m2']:.4g} m^2. (7) has a dead band: A_v < 1 % of A_v(1) "
             f"for z < {o['dead_band_z_below_1pct_of_A_v1']:.3f}."),
    ]
    blocks.append(_orifice_figure(p))
    vm = data["valve_mode_versions"]
    vrows = []
    for v in vm:
        tag = "".join("C" if m == L.CHOKED else "U" for m in v["modes"])
        reg = ("-" if not v["realizable"] else
               f"P_A {v['region_P_A_Pa'][0] / 1e3:.0f}-{v['region_P_A_Pa'][1] / 1e3:.0f}, "
               f"P_B {v['region_P_B_Pa'][0] / 1e3:.0f}-{v['region_P_B_Pa'][1] / 1e3:.0f} kPa")
        rr = ("-" if not v["realizable"] else
              ", ".join(f"{a:.2f}-{b:.2f}" for a, b in zip(v["gain_ratio_min_in_region"],
                                                       v["gain_ratio_max_in_region"])))
        vrows.append([tag + (" (16)" if v["is_fixed_model_version"] else ""), v["realizable"], reg,
                      v["rel_diff_B_at_op"], v["max_rel_diff_B_in_region"] if v["realizable"] else "-", rr])
    n_real = sum(v["realizable"] for v in vm)
    blocks += [
        Text(f"**The 16 versions of f and g** (Section 3.1; valve 1-4 modes, C = choked, U = unchoked). Only "
             f"{n_real} are realizable: a chamber's charging and venting valves cannot both be unchoked "
             "(that would need P > P_cr P_s and P < P_atm / P_cr, and P_cr P_s > P_atm / P_cr here). The "
             "distance of each version's valve gains (B_c columns 1-4) from the fixed model of (16):"),
        Table(["modes (v1..v4)", "realizable", "region", "rel. diff of B at (16)",
               "max rel. diff of B in region", "gain ratio min-max in region (v1, v2, v3, v4)"], vrows),
    ]
    for f in data["other_findings"]:
        blocks.append(Text(f"**{f['where']}**: printed `{f['printed']}`; derived {f['derived']}. "
                           f"{f['verdict']}; consequence: {f['consequence']}."))
    n_disc = len(disc)
    return Section("audit", "Appendix A audit (V12)", blocks, json_files={"appendix_a.json": data},
                   results={"n_elements": len(els), "n_discrepancies": n_disc,
                            "discrepancies": [f"{r['matrix']}:{r['name']}" for r in disc],
                            "lambda_8_over_secant": o["lambda_8_over_secant"],
                            "n_realizable_versions": n_real},
                   checks=list(aa.checks))


def _orifice_figure(p: Params):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = L.orifice_gains(p, n_grid=2001)
    z = g["z_grid"]
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.plot(z, g["A_v_grid_m2"] * 1e6, label="fit (7), plant")
    ax.plot(z, g["secant_m2"] * z * 1e6, "--", label="secant A_v(1) z")
    ax.plot(z, g["lsq_m2"] * z * 1e6, ":", label="least-squares line")
    ax.plot(z, (p.lambda_8 * z + p.lambda_9) * 1e6, "-.", label="MPC1: lambda_8 z + lambda_9")
    ax.set_xlabel("normalized spool displacement z")
    ax.set_ylabel("orifice area [mm^2]")
    ax.set_ylim(0, 1.15 * max(g["A_v_at_1_m2"], 0.2 * p.lambda_8) * 1e6)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return Figure("orifice_linear_model", fig,
                  "Orifice area (7) with the plant's fit unit against the linear models: look at MPC1's dash-dot "
                  "line, which leaves the axes (lambda_8 z reaches 50 mm^2 at z = 1) far above the fit, the "
                  "secant and the least-squares line: MPC1's model over-predicts the valve gain.")
