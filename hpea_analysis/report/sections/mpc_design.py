"""Report section of the MPC design: the three QPs as built (sizes, Hessians, tolerances) and the
choices the paper leaves open, with the measurement behind MPC1's slack penalty and its exact
second stage (V9). The data is
:func:`hpea_analysis.analysis.mpc_design.mpc_design`."""

from __future__ import annotations

from hpea_analysis.analysis.mpc_design import mpc_design
from hpea_analysis.report.blocks import Bullets, Section, Table, Text

__all__ = ["mpc_design_section"]


def mpc_design_section(ctx):
    """Report section: the three QPs as built and the choices the paper leaves open."""
    d = ctx.get("mpc_design", lambda: mpc_design(ctx.params, quick=ctx.quick))
    rows = []
    for n, m in d.mpcs.items():
        s, q, r = m.settings, m.qp, d.qps[n]
        rows.append([n, m.kind, q.N, q.n, q.n_s, q.m, q.n_rate_rows, r["hessian_eig_min"], r["hessian_eig_max"],
                     r["hessian_cond"], r["eps_abs"], r["eps_rel"],
                     "on" if s.du_min is not None else "off", "on" if s.x_min is not None else "off"])
    ev_pen = d.slack_penalty_evidence
    results = dict(d.qps)
    results["slack_penalty_evidence"] = ev_pen
    choice_rows = [[n, c["choice"], c["value"], c["why"]] for n, c in d.design_choices]
    blocks = [
        Text("Each MPC is a condensed QP over the scaled inputs u(k..k+N_p-1) (and MPC1's three "
             "state-bound slacks), built once; per sample one matrix-vector product gives the "
             "linear term and the row bounds, and one guarded PIQP `update()` + `solve()` "
             "answers it. Every answer is checked against its bounds and by our own KKT "
             "certificate before it is applied; a failure takes the shifted previous plan, then "
             "a hold, in the same sample (hpea_analysis/control/mpc.py, qp.py)."),
        Table(["MPC", "kind", "N_p", "variables", "slacks", "rows", "rate rows", "eig min H",
               "eig max H", "cond H", "eps_abs", "eps_rel", "rate bounds (19)", "soft x bounds"],
              rows, caption="The QPs as built (QP variables: inputs / input_scale)"),
        Bullets([
            f"MPC1's soft state bounds (17) are exact by a second stage, not by the penalty (V9): "
            f"where the soft answer has a slack above 1e-6, the hard-bounded QP of the same sample is "
            f"solved and its certified answer applied. The penalty rho = {ev_pen['penalty']:g} decides "
            f"only how often that stage runs (the slack is zero where rho exceeds the hard QP's "
            f"per-state multiplier sum): over {ev_pen['hard_solved']} solved random samples "
            f"(|v| <= 0.5 m/s) the largest sums are " + ", ".join(f"{k} {v:.3g}" for k, v in ev_pen["max_sum"].items())
            + " (p99 " + ", ".join(f"{k} {v:.3g}" for k, v in ev_pen["p99_sum"].items())
            + f"); the largest slack of the soft QP alone where the hard QP solved: "
            f"{ev_pen['max_soft_slack_where_hard_solved']:.3g} (above 1e-6 the second stage would "
            "replace it). A "
            "larger rho (1e9 was tried) makes PIQP's tolerances, which scale with |c|, stall at "
            "end-stop states (module comment MPC1_SLACK_PENALTY).",
            "MPC1's condition number (5.3e9) comes from Table 1's weights: the pressure-mean "
            "output weighted 1e-3 Pa^-2 against R1 = 1 on the valves. It limits how closely "
            "any interior-point answer matches the closed-form law: V2 is 4.7e-7 scaled from a fresh "
            "PIQP setup, against up to 1.4e-5 after updates on a session with history, so MPC1 sets "
            "PIQP up afresh every sample (MPC1_SETUP_EACH_SAMPLE). The PIQP tolerances 1e-10/1e-12 "
            "are the tightest that never failed in 2000 samples (module comment MPC1_SOLVER).",
        ]),
        Table(["MPC", "choice", "value", "why"], choice_rows,
              caption="Choices where the paper is silent"),
    ]
    return Section("mpc_design", "MPC design: the QPs as built", blocks=blocks,
                   json_files={"mpc_design.json": results}, results=results)
