"""Report section "The physical limit": what no controller can beat, and what the plant reaches.

For each shipped scenario the bracket [certified lower bound, achievable reference] beside the
paper's MPC figures, so a reader sees at once whether a published RMSE is physically possible
on that trajectory; for the report's own scenario each controller's distance to the limit.
The figures are computed below the report (:mod:`hpea_analysis.analysis.limits`,
:mod:`hpea_analysis.analysis.physical_limit`); this module renders them.
"""

from __future__ import annotations

import math

from hpea_analysis.analysis import metrics as M
from hpea_analysis.analysis.limits import RELAXATIONS, SCOPE, TIGHTENINGS
from hpea_analysis.analysis.physical_limit import load_records
from hpea_analysis.constants import CONTROLLER_NAMES, PAPER_TABLE2
from hpea_analysis.report.blocks import Bullets, Figure, Section, Table, Text
from hpea_analysis.report.labels import COLOR, LABEL, OFMPC
from hpea_analysis.report.limits import figures_only, report_limit
from hpea_analysis.report.runs import closed_loop_runs, own_runs

__all__ = ["physical_limit_section", "bracket_rows", "PAPER_MPC_RMSE_MM"]

#: The paper's MPC RMSEs (Table 2) [mm]: a trajectory on which the lower bound exceeds one of
#: them cannot be the paper's.
PAPER_MPC_RMSE_MM = {c: PAPER_TABLE2[c]["rmse_mm"] for c in ("mpc1", "mpc2", "mpc3")}


def _r(v, nd=2):
    return "n/a" if v is None or not isinstance(v, (int, float)) or not math.isfinite(v) else round(v, nd)


def bracket_rows(records: dict) -> list[dict]:
    """One row per shipped record: the bracket and whether the paper's MPC figures fit in it."""
    out = []
    for rec in sorted(records.values(), key=lambda r: r.get("scenario_file", r["file"])):
        lb = rec["lower_bound"]["rmse_mm"]
        lbc = rec.get("lower_bound_contact", {}).get("rmse_mm", math.nan)
        ach = rec.get("achievable", {}).get("rmse_mm", math.nan)
        out.append({"file": rec.get("scenario_file", rec["file"]), "scenario": rec["scenario"],
                    "lower_bound_mm": lb, "lower_bound_contact_mm": lbc, "achievable_mm": ach,
                    "paper_possible": {c: bool(lb <= v) for c, v in PAPER_MPC_RMSE_MM.items()},
                    "admissible": bool(lb <= min(PAPER_MPC_RMSE_MM.values()))})
    return out


def _bracket_figure(rows, report_row):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 1.6 + 0.7 * (len(rows) + 1)), layout="constrained")
    names = [r["file"] for r in rows]
    for i, r in enumerate(rows):
        lo, hi = r["lower_bound_mm"], r["achievable_mm"]
        ax.plot([lo, hi if math.isfinite(hi) else lo], [i, i], lw=8, color="#9ecae1", solid_capstyle="butt")
        ax.plot([lo], [i], "|", ms=18, color="#08519c")
        if math.isfinite(hi):
            ax.plot([hi], [i], "|", ms=18, color="#31a354")
    for v in PAPER_MPC_RMSE_MM.values():
        ax.axvline(v, ls="--", lw=1, color="0.4")
    top = ax.secondary_xaxis("top")
    top.set_xticks(list(PAPER_MPC_RMSE_MM.values()), [f"paper {LABEL[c]}" for c in PAPER_MPC_RMSE_MM],
                   fontsize=7)
    if report_row is not None:
        i = len(rows)
        names.append("this report's scenario: runs")
        for n, v in report_row.items():
            ax.plot([v], [i], "o", ms=5, label=LABEL.get(n, n), color=COLOR.get(n))
        fig.legend(fontsize=7, loc="outside lower center", ncol=5)
    ax.set_yticks(range(len(names)), names, fontsize=8)
    ax.set_xlabel("position RMSE [mm]")
    ax.set_title("certified lower bound (blue tick) to achievable (green tick); dashed: the paper's MPCs",
                 fontsize=9)
    ax.set_xlim(left=0)
    return fig


def physical_limit_section(ctx) -> Section:
    """The bracket per shipped scenario, and each controller's distance to it on the report's."""
    sec = Section("physical_limit", "The physical limit: what no controller can beat")
    records = load_records()
    rows = bracket_rows(records)
    summ = {n: M.summary(r) for n, r in closed_loop_runs(ctx).items()}
    summ.update({n: M.summary(r) for n, r in own_runs(ctx).items()})
    lim = report_limit(ctx, summ)
    rec = lim["record"]
    sec.blocks.append(Text(
        "A convex relaxation of the plant in which every step can only make tracking easier gives, "
        "from the dual of its QP (weak duality: valid even for an inexact solve), a **lower bound** on "
        "the position RMSE that no controller can beat on a trajectory. Trajectory optimisation of the "
        "full nonlinear plant with the whole future known (CasADi and IPOPT, replayed on our plant) gives "
        "an **achievable** RMSE. The physical limit lies between the two. Relaxations, one line each:"))
    sec.blocks.append(Bullets(list(RELAXATIONS) + [f"tightening `{k}`: {v}" for k, v in TIGHTENINGS.items()
                                                  if k != "stroke"]))
    sec.blocks.append(Text("Scope (where the bound holds; each run's end-stop contact is counted):"))
    sec.blocks.append(Bullets(list(SCOPE) + [
        f"with contact allowed (tightening `stroke`: {TIGHTENINGS['stroke']}) the bound is valid for every "
        "run but loose; its figure is the column 'contact-valid' below"]))
    if rows:
        sec.blocks.append(Table(
            ["Scenario", "lower bound [mm]", "contact-valid bound [mm]", "achievable [mm]",
             "paper MPC1 44.7 possible", "paper MPC2 29.9 possible", "paper MPC3 23.9 possible"],
            [[r["file"], _r(r["lower_bound_mm"]), _r(r["lower_bound_contact_mm"]), _r(r["achievable_mm"])]
             + ["yes" if r["paper_possible"][c] else "**NO**" for c in ("mpc1", "mpc2", "mpc3")]
             for r in rows],
            caption="The bracket on each shipped scenario (Table 1 plant): a published RMSE below the "
            "lower bound is physically impossible on that trajectory (off the end stops)"))
    else:
        sec.blocks.append(Text("**No shipped physical-limit records** (`make limits` writes "
                               "studies/physical_limit/)."))
    d = lim["distance"]
    order = [n for n in (*CONTROLLER_NAMES, OFMPC) if n in d]
    lb = rec["lower_bound"]["rmse_mm"]
    ach = rec.get("achievable", {}).get("rmse_mm", math.nan)
    sec.blocks.append(Table(
        ["Controller", "RMSE [mm]", "RMSE / lower bound", "RMSE / achievable", "end-stop steps"],
        [[LABEL[n], _r(summ[n]["rmse_mm"]), _r(d[n]["over_lower_bound"], 3),
          _r(d[n]["over_achievable"], 3), summ[n]["end_stop_steps"]] for n in order],
        caption=f"Distance to the limit on this report's scenario `{rec['scenario']}`: lower bound "
        f"{lb:.2f} mm" + (f", achievable {ach:.2f} mm" if math.isfinite(ach) else
                         ", achievable not computed for this scenario (`python -m "
                         "hpea_analysis.analysis.physical_limit FILE.toml`)")))
    below = [n for n in order if d[n]["below_bound"]]
    sec.blocks.append(Figure("physical_limit", _bracket_figure(rows, {n: summ[n]["rmse_mm"] for n in order}),
                             caption="Look at where the dashed lines (the paper's MPC figures) fall: left of "
                             "a scenario's blue tick, the published figure is impossible on it"))
    sec.results = {"scenarios": rows, "report_scenario": figures_only(rec),
                   "distance": d, "runs_below_bound": below}
    sec.timings["lower_bound_solve_s"] = rec["lower_bound"].get("solve_s")
    return sec
