"""Report section of the loop analysis (V3-V5): the loop table, the MPC1 finding, Bode plots
and step responses. The loops and the verdicts are :func:`hpea_analysis.analysis.loops.loop_analysis`."""

from __future__ import annotations

import control
import numpy as np

from hpea_analysis.analysis.loops import _omega_grid, loop_analysis, loop_at_a_time, loops_json
from hpea_analysis.report.blocks import Bullets, Figure, Section, Table, Text

__all__ = ["loops_section"]


def loops_section(ctx):
    """Report section: loop table (V3-V5), Bode plots and step responses."""
    p = ctx.params
    la = ctx.get("analysis_loops", lambda: loop_analysis(p, quick=ctx.quick))
    loops, info, records = la.loops, la.info, la.records
    rows = []
    for r in records:
        rows.append([r.loop, r.plant, r.channel, r.stable, r.spectral_radius, r.gm_db, r.pm_deg,
                     r.disk_margin, r.disk_gm_db, r.disk_pm_deg, r.bandwidth_rad_s,
                     "PASS" if r.passes_margins else "FAIL"])
    bw_in, ratios = la.inner_bw_rad_s, la.bw_ratios
    og = la.orifice
    blocks = [
        Text("Linearized full plant for the loops: (16), valves closed, free load with viscous friction C_v "
             "(Coulomb friction is a constant disturbance away from v = 0 and has no derivative), spool lag "
             "(8) kept. The orifice (7) has a kink and a dead band at z = 0 (A_v(0+) = "
             f"{og['A_v_at_0plus_m2']:.3g} m^2), so its tangent there is meaningless; it is replaced by the "
             f"secant A_v(1) z = {og['secant_m2']:.4g} z m^2 (nominal, the effective gain over the spool "
             f"travel) and by its steepest tangent {og['tangent_max_m2']:.4g} m^2 (worst case). The valve "
             "distributor (22) gives two linear plants: extend (A charging, B venting) and retract."),
        Text("Margins loop at a time at each plant input (python-control `stability_margins`, "
             "`disk_margins` with skew 0); the MIMO disk margin needs slycot, not installed. Bandwidth: "
             "closed-loop -3 dB (python-control `bandwidth` through an exact bilinear map, see "
             "`analysis.bandwidth`). Thresholds (*): GM >= 6 dB, PM >= 30 deg, stable (V3)."),
        Table(["loop", "plant", "channel", "stable", "max |pole|", "GM [dB]", "PM [deg]", "disk margin",
               "disk GM [dB]", "disk PM [deg]", "BW [rad/s]", "V4"], rows, caption="Loops around (16)"),
        Bullets([f"V5: nominal inner-loop force bandwidth {bw_in:.4g} rad/s; ratio to each outer loop on "
                 "the full plant: " + ", ".join(f"{k} {v:.3g}x" for k, v in ratios.items())]
                + ([] if info.get("available") else [f"MPC loops **pending**: {info.get('reason')}"])),
    ]
    if info.get("available"):
        sweep = la.mpc1_sweep
        blocks.append(Text(
            "**MPC1 on the plant (finding).** MPC1's model assumes the valve gain lambda_8 = "
            f"{p.lambda_8:g} m^2, {p.lambda_8 / og['secant_m2']:.3g}x the plant's secant. Its unconstrained "
            "law, stable on its own model, is unstable on the linearized plant with the secant gain; the "
            "spectral radius against the plant's valve gain: " + ", ".join(
                f"{d['slope_over_secant']:.3g}x secant: {d['spectral_radius']:.4f}" for d in sweep)
            + ". The unstable mode oscillates at ~" + f"{sweep[-2]['dominant_pole_freq_rad_s']:.3g} rad/s. "
            "On the nonlinear plant the valve bounds (u >= 0, active at u_op = 0) and the dead band of (7) "
            "change this; the closed-loop runs are in the Table 2 section."))
    else:
        sweep = []
    blocks += _figures(loops, records)
    data = loops_json(records, info, p)
    data["mpc1_valve_gain_sweep"] = sweep
    data["linearization"] = {"orifice_secant_m2": og["secant_m2"], "orifice_tangent_max_m2": og["tangent_max_m2"],
                             "x_op": la.x_op}
    return Section("loops", "Loop analysis (V3-V5)", blocks, json_files={"loops.json": data},
                   results={"inner_bw_rad_s": bw_in, "bw_ratios": ratios,
                            "n_loops": len(records), "n_pass_v4": sum(r.passes_margins for r in records),
                            "all_stable": la.all_stable},
                   checks=list(la.checks))


def _figures(loops, records):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs = []
    groups = [("inner", lambda lp: lp.family == "inner" and lp.name.endswith("secant")),
              ("linear", lambda lp: lp.family == "linear"),
              ("mpc", lambda lp: lp.family.startswith("mpc") and ("own" in lp.name or "extend" in lp.name
                                                                 or "secant" in lp.name))]
    for tag, sel in groups:
        chosen = [lp for lp in loops if sel(lp)]
        if not chosen:
            continue
        fig, (ax_m, ax_p) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for lp in chosen:
            omega = _omega_grid(lp.P.dt, 250)
            for ch, Li in zip(lp.channels, loop_at_a_time(lp.P, lp.K)):
                resp = Li.frequency_response(omega)
                mag = np.abs(np.squeeze(resp.complex))
                if np.max(mag) < 1e-6:
                    continue
                ph = np.unwrap(np.angle(np.squeeze(resp.complex))) * 180 / np.pi
                ax_m.loglog(omega, mag, label=f"{lp.name} [{ch}]", lw=1)
                ax_p.semilogx(omega, ph, lw=1)
        ax_m.axhline(1.0, color="k", lw=0.5)
        ax_p.axhline(-180.0, color="k", lw=0.5)
        ax_m.set_ylabel("|L|")
        ax_p.set_ylabel("phase L [deg]")
        ax_p.set_xlabel("omega [rad/s]")
        ax_m.legend(fontsize=6, ncol=2)
        ax_m.grid(alpha=0.3, which="both")
        ax_p.grid(alpha=0.3, which="both")
        fig.tight_layout()
        figs.append(Figure(f"bode_{tag}", fig, f"Bode plots of the loop transfers L_i (loop at a time), {tag} "
                           "loops (python-control frequency_response): look at where each |L| crosses 1 "
                           "(thin line) and at its phase there against -180 deg: the distance is the phase "
                           "margin of the loop table above."))
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for lp in loops:
        if lp.T is None:
            continue
        ax = axes[0] if lp.family == "inner" else axes[1]
        if lp.family == "inner" and not lp.name.endswith("secant"):
            continue
        tf = 0.1 if lp.family == "inner" else 1.0
        tt = np.arange(0, tf + lp.T.dt / 2, lp.T.dt)
        Tsiso = control.ss(lp.T.A, lp.T.B[:, [lp.bw_input]], lp.T.C[[lp.bw_output], :],
                           lp.T.D[[lp.bw_output]][:, [lp.bw_input]], lp.T.dt)
        r = control.step_response(Tsiso, T=tt)
        ax.plot(r.time * 1e3 if lp.family == "inner" else r.time, np.squeeze(r.outputs), lw=1, label=lp.name)
    axes[0].set_title("inner loop: F_p,d -> F_p (unit step)")
    axes[0].set_xlabel("t [ms]")
    axes[1].set_title("outer loops: x_d -> x_p (unit step)")
    axes[1].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    fig.tight_layout()
    figs.append(Figure("loop_steps", fig, "Closed-loop step responses of the linearized loops: look at the "
                       "rise time and overshoot of each curve (inner force loop in ms on the left, outer "
                       "position loops in s on the right) and at any curve that does not settle (an "
                       "unstable loop)."))
    return figs
