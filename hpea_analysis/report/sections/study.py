"""Report section "Do the paper's conclusions hold?": the studies' answers (issue 15).

Renders, for every study folder found (``studies/<name>/`` holding ``summary.json`` and
``study.sqlite``, written by ``hpea study``), the data of
:func:`hpea_analysis.study.summary.summarize`: per controller the RMSE and force
distributions, how often each ranks first, how often the paper's ranking and each abstract
claim hold (with Wilson 95 % intervals), and the RMSE distributions as a figure. It decides
nothing: the verdicts are the summary's.
"""

from __future__ import annotations

import json
from pathlib import Path

from hpea_analysis.report.blocks import Bullets, Figure, Section, Table, Text
from hpea_analysis.study.engine import SUMMARY_NAME
from hpea_analysis.study.spec import REPO_ROOT
from hpea_analysis.study.store import STORE_NAME, StudyStore

__all__ = ["study_section", "study_folders"]


def result_folders(files: tuple[str, ...], roots=None) -> list[Path]:
    """Folders holding every one of ``files`` under ``studies/`` of the working directory and of
    the repository (each once), sorted by name."""
    roots = [Path.cwd() / "studies", REPO_ROOT / "studies"] if roots is None else roots
    seen, out = set(), []
    for root in roots:
        if not Path(root).is_dir():
            continue
        for d in sorted(Path(root).iterdir()):
            if all((d / f).is_file() for f in files) and d.resolve() not in seen:
                seen.add(d.resolve())
                out.append(d)
    return out


def study_folders(roots=None) -> list[Path]:
    """Study folders (``summary.json`` and ``study.sqlite`` present), sorted by name."""
    return result_folders((SUMMARY_NAME, STORE_NAME), roots)


def _range(d) -> str:
    return f"{d['median']:.3g} [{d['p5']:.3g}, {d['p95']:.3g}]" if d["n"] else "-"


def _pct(f) -> str:
    return "-" if not isinstance(f, float) or f != f else f"{100 * f:.0f} %"


def _rmse_figure(folder: Path, s: dict):
    import matplotlib.pyplot as plt

    with StudyStore(folder) as st:
        rows = st.rows()
    data = [[r["row"]["rmse_mm"] for r in rows if r["controller"] == c and r["row"].get("completed")
             and not r["row"].get("error")] for c in s["controllers"]]
    fig, ax = plt.subplots(figsize=(6.0, 3.2))
    ax.boxplot(data, whis=(5, 95), showfliers=True)
    ax.set_xticks(range(1, len(s["controllers"]) + 1), s["controllers"])
    ax.set_ylabel("position RMSE [mm]")
    ax.set_title(f"study {s['study']}: RMSE per run (whiskers 5-95 %)")
    fig.tight_layout()
    return fig


def study_section(ctx, folders=None):
    """Report section: the answers of every study found (or how to produce one)."""
    folders = study_folders() if folders is None else folders
    blocks = [Text("The paper's conclusions were drawn at one trajectory, one tuning and one exact "
                   "parameter set. A study (`hpea study STUDY.toml --out studies/NAME`, `make study`) "
                   "reruns the four controllers over other trajectories, plant uncertainty (the "
                   "controllers keep their nominal models), sensor noise and delay, and judges every "
                   "case as the paper would.")]
    results = {}
    if not folders:
        blocks.append(Text("No study results found (no `studies/<name>/summary.json`): run "
                           "`make study` to produce them."))
    for folder in folders:
        s = json.loads((folder / SUMMARY_NAME).read_text(encoding="utf-8"))
        results[s["study"]] = s
        per = s["per_controller"]
        rows = []
        for c in s["controllers"]:
            f = per[c]["figures"]
            rows.append([c, per[c]["completed"], per[c]["runs"], _range(f["rmse_mm"]),
                         _range(f["mean_abs_fp_N"]), _range(f["mean_abs_fe_N"]), _range(f["air_std_L"]),
                         _pct(s["rank_first_fraction"][c]), per[c]["solver_failures"],
                         per[c]["fallbacks"], per[c]["errors"] + per[c]["incomplete"]])
        blocks.append(Text(f"**Study `{s['study']}`**: {s['description']} "
                           f"({s['complete_cases']} complete cases, {s['rows']} runs)."))
        blocks.append(Table(["controller", "completed", "runs", "RMSE [mm]", "mean |F_p| [N]",
                             "mean |F_e| [N]", "air [std L]", "ranks first", "solver failures",
                             "fallbacks", "errors + incomplete"], rows,
                            caption="median [5 %, 95 %] over the completed runs"))
        pr = s["paper_ranking"]
        claim_rows = [[cl["claim"], _pct(cl["ordering_holds_fraction"]),
                       f"{_pct(cl['ordering_holds_ci95'][0])} - {_pct(cl['ordering_holds_ci95'][1])}",
                       _pct(cl["within_10_points_fraction"]), _range(cl["ours_pct"])]
                      for cl in s["claims"]]
        claim_rows.insert(0, ["ranking " + " < ".join(pr["order"]) + " by RMSE", _pct(pr["holds_fraction"]),
                              f"{_pct(pr['ci95'][0])} - {_pct(pr['ci95'][1])}", "-", "-"])
        blocks.append(Table(["claim", "holds (ordering)", "95 % interval", "within 10 points",
                             "our reduction [%]"], claim_rows,
                            caption="How often each conclusion of the paper holds over the study's cases"))
        if s["mpc3_beats"]:
            blocks.append(Bullets([f"P(MPC3 RMSE < {o} RMSE) = {_pct(b['fraction'])} "
                                   f"(95 %: {_pct(b['ci95'][0])} - {_pct(b['ci95'][1])})"
                                   for o, b in s["mpc3_beats"].items()] + [s["energy_note"]]))
        blocks.append(Figure(f"study_{s['study']}_rmse", _rmse_figure(folder, s),
                             caption=f"RMSE distribution per controller, study {s['study']}"))
    return Section("study", "Do the paper's conclusions hold?", blocks=blocks,
                   json_files={}, results={"studies": results})
