"""Certify that changed result code still gives the stored studies' rows (``hpea recertify``).

A stored row carries the code version that computed it: the hash of the result code's source
(:func:`~hpea_analysis.study.plan.source_version`). A refactor changes the hash and no row, yet
every study would then read as computed by older code, and recomputing them all takes hours.
``hpea recertify`` reruns a deterministic sample of each study's stored runs on the current
code, on the study engine's Dask cluster, and compares every deterministic field of the new row
with the stored one (timings aside; an error message up to its traceback). When every compared
run is equal, it records in :data:`~hpea_analysis._sources.EQUIVALENCE` that the current source
behaves as that version; :func:`~hpea_analysis.study.plan.code_version` then returns the older
version, so the stored rows, their keys and the report's studies stay current. One difference
and nothing is recorded: the change is a change of behaviour, and ``make study`` recomputes.

Assumption (the certificate's weakest): runs equal on the sample mean runs equal on every
input; ``--all`` removes it by rerunning every stored run of the plans.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import math
import sqlite3
import sys
from dataclasses import dataclass, field
from pathlib import Path

from hpea_analysis._sources import EQUIVALENCE, behaves_as, equivalence_entries
from hpea_analysis.files import json_clean, write_text
from hpea_analysis.params import ParameterError
from hpea_analysis.study.store import STORE_NAME, check_sqlite_file

__all__ = ["recertify", "Recertification", "Comparison", "compare_rows", "sample_keys",
           "shipped_studies", "DEFAULT_SAMPLE", "cli_recertify"]

#: Stored runs rerun per controller and study by default.
DEFAULT_SAMPLE = 2

_HEADER = """\
# Source hashes of the result code certified to give the rows of an older code version.
# Written by `hpea recertify` (hpea_analysis/study/recertify.py), never by hand: each entry
# lists the stored runs that were rerun on the new source and found equal in every field that
# is not a timing. hpea_analysis.study.plan.code_version() maps `source` to `behaves_as`.
"""


@dataclass
class Comparison:
    """The sampled runs of one controller in one study and how they compared."""

    study: str
    controller: str
    stored: int
    compared: int = 0
    equal: int = 0
    differences: list = field(default_factory=list)  # (key, field, stored, now)


@dataclass
class Recertification:
    """What ``recertify`` did: the source, the version it was compared with, the comparisons,
    the folders skipped (with the reason) and whether an entry was written."""

    source: str
    behaves_as: str
    comparisons: list
    skipped: list
    written: bool = False
    already: bool = False

    @property
    def compared(self) -> int:
        return sum(c.compared for c in self.comparisons)

    @property
    def different(self) -> int:
        return sum(c.compared - c.equal for c in self.comparisons)

    @property
    def certified(self) -> bool:
        return self.already or (self.compared > 0 and self.different == 0)


def _canonical(row: dict) -> dict:
    """A row as the store keeps it (strict JSON), its error message cut before the traceback
    (line numbers move with any edit)."""
    out = json.loads(json.dumps(json_clean(row), sort_keys=True, allow_nan=False))
    if isinstance(out.get("error"), str):
        out["error"] = out["error"].split(" | ", 1)[0]
    return out


def compare_rows(stored: dict, now: dict) -> list[tuple[str, object, object]]:
    """The fields (``a.b`` for a nested one) where two rows differ: ``(field, stored, now)``.
    Equal means equal as stored (floats bit for bit after the store's JSON round trip)."""
    a, b = _canonical(stored), _canonical(now)
    out = []
    for k in sorted(set(a) | set(b)):
        x, y = a.get(k, "<missing>"), b.get(k, "<missing>")
        if isinstance(x, dict) and isinstance(y, dict):
            out += [(f"{k}.{f}", s, n) for f, s, n in compare_rows(x, y)]
        elif x != y:
            out.append((k, x, y))
    return out


def sample_keys(keys, k: int | None, seed: int = 0) -> list[str]:
    """``k`` of ``keys`` (all when ``k`` is None), the same ones for the same keys and seed:
    the smallest SHA-256 of ``seed:key``."""
    ordered = sorted(keys, key=lambda key: hashlib.sha256(f"{seed}:{key}".encode()).hexdigest())
    return ordered if k is None else ordered[:k]


def shipped_studies(root: Path = Path("studies")) -> list[tuple[Path, Path]]:
    """``(STUDY.toml, folder)`` for every ``root/<name>.toml`` whose folder ``root/<name>`` holds
    a study store (the shipped convention, as ``make study`` writes them)."""
    out = []
    for spec in sorted(Path(root).glob("*.toml")):
        folder = spec.with_suffix("")
        if (folder / STORE_NAME).is_file() and _store_meta(folder).get("study") is not None:
            out.append((spec, folder))
    return out


def _read_only(folder: Path) -> sqlite3.Connection:
    path = Path(folder) / STORE_NAME
    check_sqlite_file(path, "runs", "study store")
    if not path.is_file():
        raise ParameterError(f"{folder}: no study store ({STORE_NAME}) in this folder")
    return sqlite3.connect(f"file:{path.resolve()}?mode=ro", uri=True, timeout=30.0)


def _store_meta(folder: Path) -> dict:
    con = _read_only(folder)
    try:
        return {n: json.loads(v) for n, v in con.execute("SELECT name, value FROM meta")}
    except sqlite3.DatabaseError:
        return {}
    finally:
        con.close()


def _stored_rows(folder: Path, version: str) -> dict[str, dict]:
    con = _read_only(folder)
    try:
        return {k: {"controller": c, "factors": json.loads(f), "row": json.loads(r)}
                for k, c, f, r in con.execute(
                    "SELECT key, controller, factors_json, row_json FROM runs WHERE code_version = ?",
                    (version,))}
    finally:
        con.close()


def _target_version(folders, as_version, log) -> str:
    if as_version:
        return as_version
    versions = {}
    for f in folders:
        v = _store_meta(f).get("code_version")
        if v:
            versions.setdefault(v, []).append(str(f))
    if not versions:
        raise ParameterError("no study store names a code version: nothing to compare with")
    best = max(versions, key=lambda v: (len(versions[v]), v))
    if len(versions) > 1:
        log("recertify: the stores were last computed at " + "; ".join(
            f"{v} ({', '.join(fs)})" for v, fs in sorted(versions.items()))
            + f"; comparing with {best} (the most common; --as names another)")
    return best


def recertify(studies, sample: int | None = DEFAULT_SAMPLE, as_version: str | None = None,
              scheduler: str | None = None, workers: int | None = None, seed: int = 0,
              write: bool = True, registry: Path = EQUIVALENCE, progress: bool = False,
              log=None) -> Recertification:
    """Rerun ``sample`` stored runs per controller of each study (all with None) on the current
    code and compare them with the stored rows of ``as_version`` (default: the version most
    stores were last computed at); write the certification to ``registry`` when all are equal.

    Parameters
    ----------
    studies : list of (STUDY.toml, folder)
    sample : int or None
        Runs per controller and study; None reruns every stored run of the plan.
    as_version : str, optional
        The code version whose rows the current source must give.
    write : bool
        False: compare only (``--dry-run``).
    """
    from hpea_analysis.study import plan as plan_module
    from hpea_analysis.study.planning import fast_plan
    from hpea_analysis.study.spec import load_study

    log = log or _log_default
    if sample is not None and sample < 1:
        raise ParameterError(f"--sample {sample}: must be >= 1")
    source = plan_module.source_version()
    current = behaves_as(source, registry)
    if current != source:
        log(f"recertify: source {source} is already certified to behave as {current}: nothing to do")
        return Recertification(source, current, [], [], already=True)
    if not studies:
        raise ParameterError("no study to compare with (no STUDY.toml given and none shipped in studies/)")
    folders = [Path(f) for _, f in studies]
    target = _target_version(folders, as_version, log)
    if target == source:
        raise ParameterError(f"the stores were computed by this source ({source}): nothing to certify")
    todo, comparisons, skipped = [], [], []
    for spec_path, folder in studies:
        spec = load_study(spec_path)
        stored = _stored_rows(Path(folder), target)
        runs = [r for r in fast_plan(spec, version=target) if r.key in stored]
        if not runs:
            skipped.append((str(folder), f"no stored run of this plan at code version {target}"))
            continue
        by_controller: dict[str, list] = {}
        for r in runs:
            by_controller.setdefault(r.controller, []).append(r)
        for ctrl, rs in sorted(by_controller.items()):
            chosen = set(sample_keys([r.key for r in rs], sample, seed))
            c = Comparison(spec.name, ctrl, len(rs))
            comparisons.append(c)
            todo += [(r, c, stored[r.key]) for r in rs if r.key in chosen]
    log(f"recertify: source {source} against code version {target}: {len(todo)} stored runs of "
        f"{len({c.study for c in comparisons})} studies to rerun")
    # the workers must run this very code: the client's own code version is what they report
    _rerun(todo, plan_module.code_version(), scheduler, workers, progress, log)
    out = Recertification(source, target, comparisons, skipped)
    if out.certified and write:
        _write_entry(registry, out, sample)
        out.written = True
        plan_module.code_version.cache_clear()
    return out


def _rerun(todo, version, scheduler, workers, progress, log) -> None:
    from tqdm.auto import tqdm

    from hpea_analysis.study.cluster import dask_client
    from hpea_analysis.study.engine import DONE, FAILED, RESUBMITTED, ClusterRuns

    if not todo:
        return
    by_key = {r.key: (c, stored) for r, c, stored in todo}
    with dask_client(scheduler, workers, log) as (client, _):
        runs = ClusterRuns(client, version, "hpea-recertify", log)
        try:
            for r, _, _ in todo:
                runs.submit([r])
            bar = tqdm(total=len(todo), desc="recertify", file=sys.stderr, disable=not progress,
                       unit="run", dynamic_ncols=True, mininterval=0.5)
            try:
                for batch, _, status, rows in runs.finished():
                    if status == RESUBMITTED:
                        continue
                    c, stored = by_key[batch[0].key]
                    c.compared += 1
                    bar.update(1)
                    if status == FAILED:  # a run that did not come back is not equal
                        c.differences.append((batch[0].key, "task", "a row", rows))
                        continue
                    diffs = compare_rows({"factors": stored["factors"], **stored["row"]},
                                         {"factors": rows[0]["factors"], **rows[0]["row"]})
                    if diffs:
                        c.differences += [(batch[0].key, *d) for d in diffs]
                    else:
                        c.equal += 1
            finally:
                bar.close()
        finally:
            runs.cancel()


def _write_entry(registry: Path, out: Recertification, sample: int | None) -> None:
    import tomli_w

    entries = [e for e in equivalence_entries(registry) if e.get("source") != out.source]
    entries.append({
        "source": out.source, "behaves_as": out.behaves_as,
        "date": datetime.datetime.now(datetime.timezone.utc).date().isoformat(),
        "runs_compared": out.compared,
        "sample": "all" if sample is None else f"{sample} per controller and study",
        "studies": sorted({c.study for c in out.comparisons}),
    })
    write_text(Path(registry), _HEADER + "\n" + tomli_w.dumps({"equivalent": entries}))


def _fmt(v) -> str:
    if isinstance(v, float) and math.isfinite(v):
        return f"{v:.17g}"
    return str(v)[:80]


def report_lines(res: Recertification, max_differences: int = 10) -> list[str]:
    """The table of comparisons (tabulate) and the first differences, as printed."""
    from tabulate import tabulate

    lines = []
    if res.comparisons:
        table = [(c.study, c.controller, c.stored, c.compared, c.equal, c.compared - c.equal)
                 for c in res.comparisons]
        lines += tabulate(table, headers=("study", "controller", "stored runs", "rerun", "equal",
                                          "different"), tablefmt="simple").splitlines()
    for folder, why in res.skipped:
        lines.append(f"skipped {folder}: {why}")
    diffs = [(c.study, c.controller, *d) for c in res.comparisons for d in c.differences]
    for study, ctrl, key, fld, stored, now in diffs[:max_differences]:
        lines.append(f"different: {study} {ctrl} run {key[:12]}: {fld} stored {_fmt(stored)}, now {_fmt(now)}")
    if len(diffs) > max_differences:
        lines.append(f"... and {len(diffs) - max_differences} more differences")
    return lines


def _parse_study_arg(text: str) -> tuple[Path, Path]:
    spec, sep, folder = text.partition(":")
    spec_path = Path(spec)
    return spec_path, (Path(folder) if sep else spec_path.with_suffix(""))


def cli_recertify(args) -> int:
    """``hpea recertify [STUDY.toml[:FOLDER] ...]``: exit 0 when certified (or already), 1 when
    a rerun run differs (nothing written), 2 on bad input, :data:`EXIT_CLUSTER` when the Dask
    cluster is unreachable or lost."""
    from hpea_analysis.study.cluster import EXIT_CLUSTER, ClusterError, parse_scheduler_address

    if args.scheduler is not None:
        parse_scheduler_address(args.scheduler)
    if args.workers is not None and args.workers < 1:
        raise ParameterError(f"--workers {args.workers}: must be >= 1")
    studies = [_parse_study_arg(s) for s in args.studies] or shipped_studies()
    for spec, folder in studies:
        if not spec.is_file():
            raise ParameterError(f"{spec}: no such study file")
    progress = sys.stderr.isatty() if args.progress is None else args.progress
    try:
        res = recertify(studies, sample=None if args.all else args.sample, as_version=args.as_version,
                        scheduler=args.scheduler, workers=args.workers, seed=args.seed,
                        write=not args.dry_run, progress=progress)
    except ClusterError as exc:
        print(f"hpea: error: {exc}", file=sys.stderr)
        return EXIT_CLUSTER
    for line in report_lines(res):
        print(line)
    if res.already:
        return 0
    if res.certified:
        where = f"recorded in {EQUIVALENCE}" if res.written else "not recorded (--dry-run)"
        print(f"recertify: source {res.source} gives the rows of {res.behaves_as} on all "
              f"{res.compared} rerun runs: {where}")
        return 0
    if res.compared == 0:
        print(f"recertify: no stored run of code version {res.behaves_as} in these studies: nothing "
              "compared, nothing recorded")
        return 1
    print(f"recertify: source {res.source} does not give the rows of {res.behaves_as}: "
          f"{res.different} of {res.compared} rerun runs differ; nothing recorded (a change of "
          "behaviour: `make study` recomputes the studies)")
    return 1


def _log_default(m: str) -> None:
    print(m, file=sys.stderr, flush=True)
