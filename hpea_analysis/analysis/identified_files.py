"""The identified trajectory's files: the shipped ones read back (:func:`load_shipped`), the
scenario and matching-set TOML written from an :class:`~hpea_analysis.analysis.identify.IdentifyResult`
with a header saying how they were made, and the command ``hpea identify`` that writes them. The
search itself is :mod:`hpea_analysis.analysis.identify`.
"""

from __future__ import annotations

from typing import Mapping

from hpea_analysis.analysis.identify import (ADMISSIBLE_RMSE_MM, FIGURE_KEYS, MIN_SATURATION_EVENTS,
                                             PINNED_REL_SPAN, SCREEN_DT_S, SCREEN_TARGET_MM, Evaluation,
                                             IdentifyResult, Table2Result, identify, is_admissible, is_match,
                                             table2_on_identified)
from hpea_analysis.files import toml_value
from hpea_analysis.sim.family import family_scenario

__all__ = ["SCENARIO_FILE", "MATCHING_SET_FILE", "SUMMARY_FILE", "shipped_root", "load_shipped",
           "matching_set_toml", "identified_scenario_toml", "cli_identify"]

#: Where ``hpea identify --out DIR`` writes, relative to DIR (the repository's own layout).
SCENARIO_FILE = "scenarios/paper_identified.toml"
MATCHING_SET_FILE = "studies/paper_matching_set.toml"
SUMMARY_FILE = "studies/paper_matching_set_summary.json"


def shipped_root() -> "Path":
    """The repository folder holding the shipped files (:data:`SCENARIO_FILE` etc.)."""
    from pathlib import Path

    return Path(__file__).resolve().parents[2]


def load_shipped(root=None) -> dict:
    """The shipped identification: ``summary`` (the JSON of :data:`SUMMARY_FILE`),
    ``matching_set`` (the TOML of :data:`MATCHING_SET_FILE`) and ``scenario_path``.

    Raises
    ------
    FileNotFoundError
        A shipped file is missing (one line naming it and how to regenerate).
    """
    import json
    import tomllib
    from pathlib import Path

    root = Path(root) if root is not None else shipped_root()
    paths = {k: root / rel for k, rel in (("summary", SUMMARY_FILE), ("matching_set", MATCHING_SET_FILE),
                                          ("scenario_path", SCENARIO_FILE))}
    for k, pth in paths.items():
        if not pth.is_file():
            raise FileNotFoundError(f"{pth}: the shipped identification is missing; regenerate it with "
                                    "hpea identify --out . (see the README)")
    return {"summary": json.loads(paths["summary"].read_text(encoding="utf-8")),
            "matching_set": tomllib.loads(paths["matching_set"].read_text(encoding="utf-8")),
            "scenario_path": paths["scenario_path"]}




def _table(lines: list, header: str, d: Mapping) -> None:
    lines += ["", header] + [f"{k} = {toml_value(v)}" for k, v in d.items() if v is not None]


def _member_row(ev: Evaluation) -> dict:
    f = ev.figures
    return {**ev.theta_dict, **{k: f[k] for k in FIGURE_KEYS},
            "valve_saturation_events": int(f["valve_saturation_events"]),
            "F_e_saturation_events": int(f["F_e_saturation_events"]),
            "valve_at_1": float(f["valve_at_1"]), "F_e_at_limit": float(f["F_e_at_limit"]),
            "origin": ev.origin,
            **{k: f[k] for k in ("bound_screen_mm", "bound_mm", "bound_default_mm") if f.get(k) is not None}}


def _figures_comment(f: Mapping, target: Mapping) -> list:
    return [f"#   {k:<14} = {f[k]!r:<22} (paper {target[k]:g}, {100 * (f[k] / target[k] - 1):+.2f} %)"
            for k in FIGURE_KEYS]


def _bound_comment(res: IdentifyResult) -> list:
    if not res.admissible:
        return []
    return ["# Admissible (\"The physical limit\"): also the certified lower bound on the RMSE any",
            "# controller can reach (hpea_analysis.analysis.limits.lower_bound, plant grid) is at most",
            f"# every published MPC RMSE, i.e. <= meta.admissible_rmse_mm = {ADMISSIBLE_RMSE_MM:g} mm; bound_mm",
            "# per member (bound_screen_mm: the search's screening bound on a meta.screen_dt_s grid).",
            f"# Search: {res.n_evaluations} runs, {res.linear_members} linear matches, {res.n_candidates} "
            f"candidates (screen <= {ADMISSIBLE_RMSE_MM:g} mm), {res.n_confirmed} certified, "
            f"{len(res.members)} admissible. Every run: identify.evaluations of meta.summary_json."]


def matching_set_toml(res: IdentifyResult, command: str, table2: Table2Result | None = None) -> str:
    """The matching set as TOML: ``[meta]`` (tolerance, seed, bounds, command), ``[best]`` and
    one ``[[member]]`` table per member (family parameters and linear figures; with an
    admissible search also ``bound_screen_mm`` and the certified ``bound_mm``)."""
    lines = ["# The trajectories of the family (hpea_analysis.sim.family) whose linear-controller run",
             "# matches the paper's Table 2 linear column within meta.tolerance_rel on each figure and",
             "# shows at least meta.min_saturation_events valve and F_e saturation events.",
             "# Format: [meta]; [meta.target] the matched figures; [meta.bounds.NAME] the family",
             "# interval of each parameter; [meta.identifiability.NAME] the set's spread; [best] the",
             "# best match; [[member]] one table per member: the family parameters (m, s) and the",
             "# linear figures (rmse_mm [mm], mean_abs_fp_N, mean_abs_fe_N [N], saturation counts)",
             "# and origin (the part of the search that made the run: sobol, or start K for the",
             "# K-th least-squares descent).",
             f"# Family: meta.family = {res.family.kind!r} (hpea_analysis.sim.family; member_theta reads both)."]
    lines += _bound_comment(res)
    lines += [f"# Regenerate: {command}"]
    meta = {"tolerance_rel": res.tol, "seed": res.seed, "budget": res.budget,
            "n_evaluations": res.n_evaluations, "n_starts": res.n_starts,
            "n_members": len(res.members), "n_member_origins": len(res.member_origins),
            "min_saturation_events": MIN_SATURATION_EVENTS, "pinned_rel_span": PINNED_REL_SPAN,
            "free": list(res.family.free_names), "command": command,
            "summary_json": SUMMARY_FILE.split("/")[-1], "family": res.family.kind,
            "admissible": res.admissible}
    if res.admissible:
        meta.update({"admissible_rmse_mm": ADMISSIBLE_RMSE_MM, "screen_dt_s": SCREEN_DT_S,
                     "screen_target_mm": SCREEN_TARGET_MM, "n_linear_matches": res.linear_members,
                     "n_candidates": res.n_candidates, "n_confirmed": res.n_confirmed})
    if table2 is not None:
        meta["table2_paper_ranking_fraction"] = table2.paper_ranking_fraction
        meta["table2_best_ranking"] = list(table2.best_ranking)
    _table(lines, "[meta]", meta)
    _table(lines, "[meta.target]", dict(res.target))
    for b in res.family.describe():
        _table(lines, f"[meta.bounds.{b['name']}]", {k: b[k] for k in ("lower", "upper", "unit", "free", "reason")})
    for name, rec in res.identifiability.items():
        _table(lines, f"[meta.identifiability.{name}]",
               {k: v for k, v in rec.items() if k not in ("profile", "envelope")})
    _table(lines, "[best]", _member_row(res.best))
    for m in res.members:
        _table(lines, "[[member]]", _member_row(m))
    return "\n".join(lines) + "\n"


def identified_scenario_toml(res: IdentifyResult, command: str) -> str:
    """The best match as a scenario file, with a header saying how it was produced."""
    from hpea_analysis.sim.scenarios import scenario_to_toml

    sc = family_scenario(res.best.theta_dict)
    fam = "wide family" if res.family.kind == "wide" else "family"
    head = ["# The paper's reference trajectory identified from its published figures:",
            f"# the member of the {fam} of hpea_analysis.sim.family whose linear-controller (26)-(27)",
            "# run best matches the paper's Table 2 linear column (nothing about the plant or the",
            "# controllers was fitted; see hpea_analysis.analysis.identify)"
            + (", among the members on which" if res.admissible else ".")]
    if res.admissible:
        head += ["# some controller may reach the paper's MPC figures (physically admissible)."]
    if res.admissible:
        bm = res.best.figures.get("bound_mm")
        head += [f"# Admissible: {'yes' if is_admissible(res.best.figures, res.target, res.tol) else 'NO'}; "
                 f"certified lower bound on any controller's RMSE: "
                 + (f"{bm:.2f} mm" if bm is not None else "not computed"),
                 f"#   (<= {ADMISSIBLE_RMSE_MM:g} mm, the paper's MPC3; MPC2 29.9, MPC1 44.7 mm)",
                 f"#   ({len(res.members)} admissible members of {res.n_evaluations} runs; "
                 "hpea_analysis.analysis.limits.lower_bound on the plant grid, no tightenings)"]
        bd = res.best.figures.get("bound_default_mm")
        if bd is not None:
            head += [f"#   with lower_bound's default tightenings "
                     f"({', '.join(res.best.figures.get('bound_default_tightenings', []))}): {bd:.2f} mm"]
    head += [
            f"# Produced by: {command}",
            f"# Match within {100 * res.tol:g} % on each figure: "
            f"{'yes' if is_match(res.best.figures, res.target, res.tol) else 'NO'}; linear figures:"]
    head += _figures_comment(res.best.figures, res.target)
    head += [f"#   saturation events: valves at 1: {res.best.figures['valve_saturation_events']}, "
             f"F_e at F_e_max: {res.best.figures['F_e_saturation_events']}",
             "# Family parameters: " + ", ".join(f"{k} = {v!r}" for k, v in res.best.theta),
             "# The same figures, machine-readable: [best] of studies/paper_matching_set.toml."]
    return "\n".join(head) + "\n" + scenario_to_toml(sc)


def _parse_bound(text: str) -> tuple:
    from hpea_analysis.sim.family import FamilyError

    name, sep, iv = text.partition("=")
    lo, sep2, hi = iv.partition(":")
    if not sep or not sep2:
        raise FamilyError(f"--bound {text!r}: expected NAME=LOWER:UPPER (e.g. sine4_amp_m=0.05:0.1)")
    try:
        return name.strip(), (float(lo), float(hi))
    except ValueError:
        raise FamilyError(f"--bound {text!r}: LOWER and UPPER must be numbers") from None


def cli_identify(args) -> int:
    """``hpea identify``: regenerate the identified scenario, the matching set and its summary.

    ``args.family`` (``"wide"`` or ``"v1"``, default ``"wide"``) and ``args.admissible`` (default
    True) are read with ``getattr`` so a parser without them runs the wide admissible search."""
    import shlex
    from pathlib import Path

    from hpea_analysis.control.config import load_config
    from hpea_analysis.files import AtomicGroup, check_output_dir
    from hpea_analysis.params import HPEAInputError
    from hpea_analysis.sim.family import FAMILIES, TrajectoryFamily

    class IdentifyInputError(HPEAInputError):
        pass

    kind = getattr(args, "family", None) or "wide"
    admissible = getattr(args, "admissible", None)
    admissible = True if admissible is None else bool(admissible)
    # every check before any run: bad input writes nothing
    if kind not in FAMILIES:
        raise IdentifyInputError(f"--family {kind!r}: expected one of {', '.join(FAMILIES)}")
    family = TrajectoryFamily.from_bounds(dict(_parse_bound(b) for b in (args.bound or [])),
                                          0.5 * load_config(args.params).params.L_S, kind)
    params = load_config(args.params).params
    if args.budget < 16:
        raise IdentifyInputError(f"--budget {args.budget}: at least 16 linear runs")
    if args.seed < 0:
        raise IdentifyInputError(f"--seed {args.seed}: must be >= 0")
    if args.table2_members < 0:
        raise IdentifyInputError(f"--table2-members {args.table2_members}: must be >= 0")
    if admissible:
        from importlib.util import find_spec

        if find_spec("hpea_analysis.analysis.limits") is None:
            raise IdentifyInputError("--admissible needs hpea_analysis.analysis.limits (the lower bound)")
    out = check_output_dir(Path(args.out), "--out")
    cmd = "hpea identify " + " ".join(shlex.quote(a) for a in
                                      ["--out", "DIR", "--family", kind]
                                      + (["--admissible"] if admissible else ["--no-admissible"])
                                      + ["--seed", str(args.seed), "--budget", str(args.budget),
                                         "--table2-members", str(args.table2_members)]
                                      + [x for b in (args.bound or []) for x in ("--bound", b)])
    res = identify(family, params, seed=args.seed, budget=args.budget, workers=args.workers,
                   progress=args.progress, admissible=admissible)
    if admissible and res.members:  # the best rechecked with the bound's default tightenings
        import dataclasses
        from hpea_analysis.analysis.limits import lower_bound

        lb = lower_bound(family_scenario(res.best.theta_dict), params)
        best = dataclasses.replace(res.best, figures={**res.best.figures, "bound_default_mm": lb.rmse_mm,
                                                      "bound_default_tightenings": list(lb.tightenings)})
        res = dataclasses.replace(res, best=best)
    t2 = None
    if args.table2_members > 0 and res.members:
        t2 = table2_on_identified(res.best.theta_dict, [m.theta_dict for m in res.members], params,
                                  args.table2_members, args.workers, args.progress)
    for rel in (SCENARIO_FILE, MATCHING_SET_FILE):
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
    summary = {"identify": res.to_dict(), "table2": None if t2 is None else t2.to_dict(), "command": cmd}
    with AtomicGroup() as group:  # the scenario, its matching set and their summary belong together
        group.write_text(out / SCENARIO_FILE, identified_scenario_toml(res, cmd))
        group.write_text(out / MATCHING_SET_FILE, matching_set_toml(res, cmd, t2))
        group.write_json(out / SUMMARY_FILE, summary)
    what = "admissible" if admissible else "matching"
    print(f"{len(res.members)} {what} trajectories of {res.n_evaluations} runs "
          f"({res.linear_members} linear matches, {res.n_candidates} candidates, {res.n_confirmed} "
          f"certified); best misfit {res.best.misfit(res.target, res.tol):.3f} (<= 1 within "
          f"{100 * res.tol:g} %); written under {out.resolve()}")
    return 0
