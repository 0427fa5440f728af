"""Report section "Requirements (STL) and falsification": what a control engineer signs off.

The shipped requirements (``requirements/hpea.toml``) monitored with rtamt on Table 2's runs,
and the smallest robustness the falsification search (``hpea falsify``) found per controller and
requirement, with each counterexample replayed and plotted. The figures are computed below the
report (:mod:`hpea_analysis.analysis.requirements`, :mod:`hpea_analysis.study.falsify`).
"""

from __future__ import annotations

import math
from pathlib import Path

from hpea_analysis.report.blocks import Figure, Section, Table, Text
from hpea_analysis.report.folders import study_folders
from hpea_analysis.report.labels import LABEL
from hpea_analysis.report.runs import closed_loop_runs, own_runs

__all__ = ["requirements_section", "FALSIFY_FOLDER", "display_value"]

#: The shipped falsification (``hpea falsify studies/falsify.toml --out studies/falsify``).
FALSIFY_FOLDER = Path(__file__).resolve().parents[3] / "studies" / "falsify"

#: Units shown instead of the requirement's SI unit, and the factor to them.
_SHOWN = {"Pa": ("kPa", 1e-3), "m": ("mm", 1e3)}


def display_value(v: float, unit: str) -> tuple[str, str]:
    """``(text, shown unit)`` of a robustness in ``unit``: kPa for Pa, mm for m; "satisfied
    (never applied)" for +inf (the requirement's condition never held on the runs)."""
    shown, k = _SHOWN.get(unit, (unit, 1.0))
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a", shown
    if math.isinf(v):
        return ("never applied" if v > 0 else "-inf"), shown
    return f"{v * k:.3g}", shown


def _label(n: str) -> str:
    return LABEL.get(n, n)


def _counterexample_figure(cases):
    """One panel per counterexample: reference and position, and the tracking error."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(cases), 1, figsize=(8.0, 1.9 * len(cases)), squeeze=False,
                             layout="constrained")
    for ax, (c, req, result, rob, unit) in zip(axes[:, 0], cases):
        t = result.t
        ax.plot(t, 1e3 * result.x_d, lw=1.0, color="0.5", label="x_d")
        ax.plot(t, 1e3 * result.x_p, lw=1.0, color="#08519c", label="x_p")
        text, shown = display_value(rob, unit)
        ax.set_title(f"{_label(c)}, {req}: robustness {text} {shown}", fontsize=8)
        ax.set_ylabel("mm", fontsize=7)
        ax.tick_params(labelsize=7)
    axes[-1, 0].set_xlabel("t [s]", fontsize=8)
    axes[0, 0].legend(fontsize=7, loc="upper right")
    return fig


def _study_blocks(sec: Section, folders) -> dict:
    """One table per study that monitored requirements on its runs (``requirements = ...`` in
    the study file): per requirement and controller the smallest robustness and how many runs
    violate it. Returns the studies' blocks ``{study: summary["requirements"]}``."""
    import json

    from hpea_analysis.study.engine import SUMMARY_NAME

    out = {}
    for folder in folders:
        try:
            summ = json.loads((Path(folder) / SUMMARY_NAME).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        q = summ.get("requirements")
        if not isinstance(q, dict) or "per_controller" not in q:
            continue
        name = summ.get("study", Path(folder).name)
        out[name] = q
        ctrls = list(q["per_controller"])
        rows = []
        for r in q["requirements"]:
            cells = []
            for c in ctrls:
                e = q["per_controller"][c].get(r["name"], {})
                lo = e.get("min")
                text = display_value(math.nan if lo is None else lo, r["unit"])[0]
                if e.get("runs") and e.get("vacuous") == e.get("runs"):
                    text = "never applied"
                v = e.get("violated", 0)
                cells.append(f"**{text}** ({v} of {e.get('runs', 0)} violated)" if v else
                             f"{text} (0 of {e.get('runs', 0)})")
            rows.append([f"{r['name']} [{display_value(0.0, r['unit'])[1]}]"] + cells)
        sec.blocks.append(Table(
            ["Requirement"] + [_label(c) for c in ctrls], rows,
            caption=f"Study `{name}`: smallest robustness over its runs and the runs violating each "
                    f"requirement ({q['runs']} runs; not monitored {q['missing']}, monitor failures "
                    f"{q['errors']}, replays differing from the stored row {q['replay_differs']})"))
    return out


def requirements_section(ctx, folders=None) -> Section:
    """Robustness of Table 2's runs and of every study that monitored them, and the falsification
    table with its counterexamples (``folders``: the study folders, default every one found)."""
    from hpea_analysis.analysis.requirements import default_requirements, robustness
    from hpea_analysis.study.falsify import falsification_table, replay_counterexample

    sec = Section("requirements", "Requirements (STL) and falsification")
    reqs = default_requirements()
    sec.blocks.append(Text(
        "Closed-loop requirements written as signal temporal logic (`requirements/hpea.toml`) and "
        "monitored with rtamt on each run's own samples. A requirement's **robustness** is its margin "
        "in its own unit: positive, satisfied by that much; negative, violated by that much; "
        "'never applied' when its condition (a step, a 1 Hz sine, an end stop) never occurred."))
    sec.blocks.append(Table(
        ["Requirement", "kind", "source", "STL formula"],
        [[r.name, r.kind, r.source, f"`{r.formula}`"] for r in reqs.requirements],
        caption="The shipped requirements, one STL formula each"))

    runs = dict(closed_loop_runs(ctx))
    runs.update(own_runs(ctx))
    bar = ctx.progress.stage("requirements: robustness of Table 2's runs", total=len(runs))
    rob = {}
    for n, r in runs.items():
        rob[n] = robustness(r, reqs)
        bar.update()
    bar.close()
    order = list(runs)
    units = {r.name: r.unit for r in reqs.requirements}
    head = [f"{r.name} [{display_value(0.0, r.unit)[1]}]" for r in reqs.requirements]
    sec.blocks.append(Table(
        ["Controller"] + head,
        [[_label(n)] + [("**" + t + "**") if rob[n][q] < 0 else t
                        for q in units for t in [display_value(rob[n][q], units[q])[0]]]
         for n in order],
        caption="Robustness of each requirement on Table 2's runs (bold: violated)"))

    studies = _study_blocks(sec, study_folders() if folders is None else folders)
    table = falsification_table(FALSIFY_FOLDER)
    results = {"table2_robustness": rob, "studies": studies, "falsification": None}
    if table is None:
        sec.blocks.append(Text("**No shipped falsification** (`hpea falsify studies/falsify.toml "
                               "--out studies/falsify` writes it)."))
        sec.results = results
        return sec
    b = table["budget"]
    ctrls = table["controllers"]
    sec.blocks.append(Text(
        f"**Falsification** (`studies/falsify.toml`): a seeded search ({b.get('sampler')}) over the "
        "reference family, plant uncertainty and sensor noise for the run of lowest robustness, per "
        f"controller and requirement: {b.get('searches')} searches of {b.get('runs_per_search')} "
        f"closed-loop runs ({b.get('runs_done')} runs, {b.get('run_errors', 0)} with an error, "
        f"{b.get('incomplete_runs', 0)} incomplete); every run is judged on every requirement. "
        "These are the worst runs found within that budget, not the worst that exist; a larger "
        "budget in the same folder resumes the search. Never falsified: "
        + (", ".join(f"`{n}`" for n in table["never_falsified"]) or "none") + "."))
    rows = []
    for row in table["rows"]:
        cells = []
        for c in ctrls:
            cell = row["cells"][c]
            text, shown = display_value(cell["min_robustness"], row["unit"])
            cells.append(f"**{text}** (falsified)" if cell["falsified"] else text)
        rows.append([f"{row['requirement']} [{display_value(0.0, row['unit'])[1]}]"] + cells)
    sec.blocks.append(Table(
        ["Requirement"] + [_label(c) for c in ctrls], rows,
        caption="Smallest robustness found per requirement and controller (bold: a counterexample, "
        "saved under studies/falsify/counterexamples/ and replayed below)"))
    cases, replays = [], {}
    falsified = [(c, row["requirement"], row["unit"]) for row in table["rows"] for c in ctrls
                 if row["cells"][c]["falsified"]]
    if falsified and not ctx.quick:
        bar = ctx.progress.stage("requirements: counterexample replays", total=len(falsified))
        for c, req, unit in falsified:
            result, r = replay_counterexample(FALSIFY_FOLDER, c, req)
            stored = table["rows"][[x["requirement"] for x in table["rows"]].index(req)]["cells"][c]
            replays[f"{c}/{req}"] = {"replayed": r[req], "stored": stored["min_robustness"],
                                     "replay": stored["replay"]}
            cases.append((c, req, result, r[req], unit))
            bar.update()
        bar.close()
        sec.blocks.append(Table(
            ["Counterexample", "stored robustness", "replayed", "replay command"],
            [[k, display_value(v["stored"], u)[0], display_value(v["replayed"], u)[0], f"`{v['replay']}`"]
             for (k, v), (_, _, u) in zip(replays.items(), falsified)],
            caption="Each counterexample replayed from its three files (scenario, plant, noise): the "
            "replayed robustness equals the stored one"))
        sec.blocks.append(Figure(
            "counterexamples", _counterexample_figure(cases),
            caption="Look at where each run leaves its requirement: the position against the "
            "reference of every counterexample found, titled with the violated requirement"))
    elif falsified:
        sec.blocks.append(Text("Counterexample replays: skipped in a quick report."))
    results["falsification"] = {"rows": table["rows"], "budget": b,
                                "never_falsified": table["never_falsified"], "replays": replays}
    sec.results = results
    return sec
