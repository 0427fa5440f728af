"""Where the report finds study and tuning results, and whether they are of the current code.

A study folder (``studies/<name>/`` with ``summary.json`` and ``study.sqlite``, written by
``hpea study``) and a tuning folder (``tuning.json`` and ``tune.sqlite``, written by ``hpea
tune``) are looked for under ``studies/`` of the working directory and of the repository. A
study's summary is remade from the rows of one code version of its store; the staleness notes
say when that version, or a tuning's, is not the current code's. The report's sections share
these helpers and import them from here, never from one another.
"""

from __future__ import annotations

import json
from pathlib import Path

from hpea_analysis.study.engine import SUMMARY_NAME
from hpea_analysis.study.plan import code_version
from hpea_analysis.study.spec import REPO_ROOT
from hpea_analysis.study.store import STORE_NAME, StudyStore
from hpea_analysis.study.summary import HEADER_KEYS, summarize_rows
from hpea_analysis.study.tune import TUNE_DB, TUNING_JSON

__all__ = ["result_folders", "study_folders", "tuning_folders", "load_summary", "study_stale",
           "tuning_stale"]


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


def tuning_folders(roots=None) -> list[Path]:
    """Tuning folders (``tuning.json`` and ``tune.sqlite`` present), sorted by name."""
    return result_folders((TUNING_JSON, TUNE_DB), roots)


def load_summary(folder: Path) -> tuple[dict, list[dict]]:
    """The summary remade from the store's rows of ONE code version (and those rows).

    A store keeps the rows of every code version it was run with (a rerun after a code change
    adds rows under new keys), so taking them all would count a case twice. The rows of the
    current code are used when there are any, else those of the last run (the store's meta); the
    summary says which (``code_version``) and whether it is the current code (``current_code``)."""
    old = json.loads((folder / SUMMARY_NAME).read_text(encoding="utf-8"))
    with StudyStore(folder) as st:
        rows = st.rows()
        last = st.meta().get("code_version")
    exported = _exported_keys(folder)
    if exported:  # the last run's plan: a store also keeps other plans' rows (other inputs)
        rows = [r for r in rows if r["key"] in exported]
    current = code_version()
    stored = {r["code_version"] for r in rows}
    if current in stored:
        use = current
    elif last in stored:
        use = last
    else:  # no meta (a store written by hand): its most frequent version
        use = max(sorted(stored, key=str), key=lambda v: sum(r["code_version"] == v for r in rows), default=None)
    rows = [r for r in rows if r["code_version"] == use]
    s = summarize_rows({k: old[k] for k in HEADER_KEYS}, rows)
    s["code_version"] = use
    s["current_code"] = use == current
    # the engine's joins (study.bounds, study.robustness)
    for k in ("limits", "achievable", "distance_to_limit", "requirements"):
        if k in old and exported:
            s[k] = old[k]
    return s, rows


def _exported_keys(folder: Path) -> set[str]:
    """The run keys of the folder's ``rows.csv`` (the last run's plan), empty if absent."""
    import csv

    path = Path(folder) / "rows.csv"
    try:
        with open(path, newline="", encoding="utf-8") as f:
            return {r["key"] for r in csv.DictReader(f) if r.get("key")}
    except (OSError, KeyError, csv.Error):
        return set()


def tuning_stale(t: dict) -> str:
    """'' for a tuning summary (``tuning.json``) evaluated by the current code whose trials ran
    on it too, else a note saying which code did what and how to refresh it."""
    cv = t.get("code_version") or {}
    ev, cur = cv.get("evaluations"), code_version()
    if ev != cur:
        by = f"an older code version, {ev}," if ev else "a code version it did not record"
        return (f" (evaluated by {by} not the current {cur}: `make tune` re-evaluates it on "
                f"the current code and keeps its trials)")
    older = {v: n for v, n in (cv.get("trials") or {}).items() if v != cur}
    if older:
        return (" (trials of the search ran on code version "
                + ", ".join(f"{v} ({n} trials)" for v, n in older.items())
                + "; the evaluation and the Monte Carlo on the current code)")
    return ""


def study_stale(s: dict) -> str:
    """'' for a study summary of the current code, else a note that says so and how to refresh it."""
    if s.get("current_code", True):
        return ""
    return (f" (computed by an older code version, {s.get('code_version')}, not the current "
            f"{code_version()}: `make study` recomputes it)")
