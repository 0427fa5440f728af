"""The study store: one SQLite database in the study folder (stdlib ``sqlite3``, WAL mode).

One row per finished run, keyed by the run's key alone (SHA-256 of all its inputs and the code
version, :func:`hpea_analysis.study.plan.run_key`): a run's identity is its inputs, so a folder
reused with changed inputs keeps the rows of every plan it has seen (listed in ``plans``) and
the exports select the current plan's keys. Rows are committed as each result arrives, so an
interrupted study loses at most the runs in flight. A row is inserted once: a second result for
the same key (a run computed twice after a lost worker) is ignored and counted, never stored
twice. ``row_json`` holds the deterministic figures, ``timing_json`` the wall-clock ones (V26
compares stores without the latter).

A damaged store (truncated, half-written, garbage, or a SQLite file of another kind) is refused
on open with one line naming the file (:class:`StoreError`, exit 2): it is never overwritten,
migrated or deleted (:func:`check_sqlite_file`, also used for the tuning's ``tune.sqlite``).
"""

from __future__ import annotations

import csv
import io
import json
import sqlite3
from pathlib import Path
from typing import Any, Iterable

from hpea_analysis.files import json_clean, write_json, write_text
from hpea_analysis.params import HPEAInputError

__all__ = ["StudyStore", "STORE_NAME", "StoreError", "check_sqlite_file", "store_error", "KeyedTable",
           "input_digest"]


class StoreError(HPEAInputError):
    """A store file cannot be read as what it should be (damaged, or another file)."""


_SQLITE_MAGIC = b"SQLite format 3\x00"


def _left_alone(what: str) -> str:
    return (f"it is left untouched: move it away (or restore it from a copy) to start {what} "
            "afresh, or give another --out")


def store_error(path: Path, exc: Exception, what: str = "study store") -> StoreError:
    """One line for a SQLite error met while using the store at ``path``."""
    return StoreError(f"{path}: the {what} cannot be used ({type(exc).__name__}: {exc}); "
                      + _left_alone("the folder"))


def check_sqlite_file(path: Path, table: str, what: str) -> None:
    """Refuse (:class:`StoreError`) a file at ``path`` that is not a sound SQLite database
    holding ``table`` (or no table at all); a missing or empty file is a new store. Opened
    read-only: the file is never changed."""
    path = Path(path)
    if not path.exists() or path.stat().st_size == 0:
        return
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(_SQLITE_MAGIC))
    except OSError as exc:
        raise StoreError(f"{path}: the {what} cannot be read ({exc.strerror or exc})") from None
    if head != _SQLITE_MAGIC:
        raise StoreError(f"{path}: not a SQLite database (damaged, or another file) where the "
                         f"{what} should be; " + _left_alone("the folder"))
    try:
        con = sqlite3.connect(f"file:{path.resolve()}?mode=ro", uri=True, timeout=30.0)
        try:
            check = [r[0] for r in con.execute("PRAGMA quick_check")]
            tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        finally:
            con.close()
    except sqlite3.DatabaseError as exc:
        raise StoreError(f"{path}: the {what} is damaged ({exc}); " + _left_alone("the folder")) from None
    if check != ["ok"]:
        raise StoreError(f"{path}: the {what} is damaged (integrity check: {check[0][:120]}); "
                         + _left_alone("the folder"))
    if tables and table not in tables:
        raise StoreError(f"{path}: a SQLite database without a {table!r} table, not a {what}; "
                         + _left_alone("the folder"))

STORE_NAME = "study.sqlite"

_RUNS_COLUMNS = """(
    key TEXT PRIMARY KEY,
    case_index INTEGER NOT NULL,
    controller TEXT NOT NULL,
    code_version TEXT NOT NULL,
    factors_json TEXT NOT NULL,
    row_json TEXT NOT NULL,
    timing_json TEXT NOT NULL
)"""
_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS runs {_RUNS_COLUMNS};
CREATE INDEX IF NOT EXISTS runs_case ON runs (case_index, controller);
CREATE TABLE IF NOT EXISTS meta (name TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS plans (
    digest TEXT PRIMARY KEY,
    code_version TEXT NOT NULL,
    n_runs INTEGER NOT NULL,
    spec_json TEXT NOT NULL
);
"""

# Stores written before a run's identity was its key alone carry this constraint, which made
# SQLite drop (INSERT OR IGNORE) every run of a changed plan: rebuilt without it on open.
_OLD_UNIQUE = "UNIQUE (case_index, controller, code_version)"
_MIGRATE = f"""
ALTER TABLE runs RENAME TO runs_unique_by_case;
CREATE TABLE runs {_RUNS_COLUMNS};
INSERT INTO runs SELECT key, case_index, controller, code_version, factors_json, row_json,
    timing_json FROM runs_unique_by_case;
DROP TABLE runs_unique_by_case;
"""


def _dumps(o) -> str:
    return json.dumps(json_clean(o), sort_keys=True, separators=(",", ":"), allow_nan=False)


class StudyStore:
    """The SQLite store of one study folder (``<folder>/study.sqlite``)."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / STORE_NAME
        check_sqlite_file(self.path, "runs", "study store")
        try:
            self.con = sqlite3.connect(self.path, timeout=30.0)
            self.con.execute("PRAGMA journal_mode=WAL")
            self.con.execute("PRAGMA synchronous=NORMAL")
            old = self.con.execute("SELECT sql FROM sqlite_master WHERE type = 'table' AND name = 'runs'"
                                   ).fetchone()
            if old is not None and _OLD_UNIQUE in old[0]:
                self.con.executescript("BEGIN IMMEDIATE;" + _MIGRATE + "COMMIT;")
            self.con.executescript(_SCHEMA)
            self.con.commit()
        except sqlite3.DatabaseError as exc:
            raise store_error(self.path, exc) from None
        self.duplicates = 0  # results received for a key already stored
        #: Applied to every row :meth:`rows` returns (the exports too): the engine joins each
        #: case's physical limit (:func:`hpea_analysis.study.bounds.with_limits`) this way.
        self.decorate = None

    def close(self) -> None:
        self.con.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def set_meta(self, name: str, value: Any) -> None:
        self.con.execute("INSERT OR REPLACE INTO meta (name, value) VALUES (?, ?)", (name, _dumps(value)))
        self.con.commit()

    def meta(self) -> dict[str, Any]:
        return {n: json.loads(v) for n, v in self.con.execute("SELECT name, value FROM meta")}

    def add_plan(self, digest: str, code_version: str, n_runs: int, spec: Any) -> None:
        """Record a plan this store has seen (its digest: the SHA-256 of its run keys)."""
        self.con.execute("INSERT OR REPLACE INTO plans (digest, code_version, n_runs, spec_json) "
                         "VALUES (?, ?, ?, ?)", (digest, code_version, int(n_runs), _dumps(spec)))
        self.con.commit()

    def plans(self) -> list[dict]:
        """Every plan recorded by :meth:`add_plan`: ``{"digest", "code_version", "n_runs", "spec"}``."""
        return [{"digest": d, "code_version": v, "n_runs": n, "spec": json.loads(sp)}
                for d, v, n, sp in self.con.execute(
                    "SELECT digest, code_version, n_runs, spec_json FROM plans ORDER BY rowid")]

    def keys(self) -> set[str]:
        return {k for (k,) in self.con.execute("SELECT key FROM runs")}

    def put(self, result: dict, code_version: str) -> bool:
        """Store one result of :func:`hpea_analysis.study.run.run_one` and commit; False (and
        counted in ``duplicates``) when its key is already stored."""
        cur = self.con.execute(
            "INSERT OR IGNORE INTO runs (key, case_index, controller, code_version, factors_json, "
            "row_json, timing_json) VALUES (?, ?, ?, ?, ?, ?, ?)",
            (result["key"], int(result["case"]), result["controller"], code_version,
             _dumps(result["factors"]), _dumps(result["row"]), _dumps(result["timing"])))
        self.con.commit()
        if cur.rowcount == 0:
            self.duplicates += 1
            return False
        return True

    def rows(self, keys: Iterable[str] | None = None) -> list[dict]:
        """Every stored row (or those of ``keys``), ordered by case then controller:
        ``{"key", "case", "controller", "code_version", "factors", "row", "timing"}``."""
        want = None if keys is None else set(keys)
        out = []
        for k, c, n, v, f, r, t in self.con.execute(
                "SELECT key, case_index, controller, code_version, factors_json, row_json, "
                "timing_json FROM runs ORDER BY case_index, controller"):
            if want is None or k in want:
                out.append({"key": k, "case": c, "controller": n, "code_version": v,
                            "factors": json.loads(f), "row": json.loads(r), "timing": json.loads(t)})
        return out if self.decorate is None else [self.decorate(r) for r in out]

    def count(self) -> int:
        return int(self.con.execute("SELECT COUNT(*) FROM runs").fetchone()[0])

    def deterministic_dump(self) -> list[tuple]:
        """The store without its timing fields (V26: equal for equal studies)."""
        return [tuple(r) for r in self.con.execute(
            "SELECT key, case_index, controller, code_version, factors_json, row_json FROM runs "
            "ORDER BY key")]

    # ------------------------------------------------------------------ exports

    def flat_rows(self, keys: Iterable[str] | None = None) -> list[dict]:
        """One flat dict per row (nested figures as ``a.b`` columns) for CSV."""
        out = []
        for r in self.rows(keys):
            d = {"key": r["key"], "case": r["case"], "controller": r["controller"],
                 "code_version": r["code_version"]}
            for part in ("factors", "row", "timing"):
                for k, v in r[part].items():
                    if isinstance(v, dict):
                        for kk, vv in v.items():
                            d[f"{k}.{kk}"] = vv
                    else:
                        d[k] = v
            out.append(d)
        return out

    def export_csv(self, path: str | Path, keys: Iterable[str] | None = None) -> None:
        rows = self.flat_rows(keys)
        cols: list[str] = []
        for r in rows:
            cols += [c for c in r if c not in cols]
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow(r)
        write_text(Path(path), buf.getvalue())  # atomic: no temporary file left on a failure

    def export_json(self, path: str | Path, keys: Iterable[str] | None = None) -> None:
        write_json(Path(path), self.rows(keys))


def input_digest(doc: Any) -> str:
    """SHA-256 (hex) of ``doc`` as canonical JSON: the key of a result computed from inputs."""
    import hashlib

    blob = json.dumps(json_clean(doc), sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


class KeyedTable:
    """A table of the store holding results keyed by the digest of their inputs
    (:func:`input_digest`), each computed once: a study's bounds, achievable references and
    requirement robustness. ``version`` is the hash of the code that computes them (kept in
    each row; it is part of the key, so a changed computation is recomputed).

    Parameters
    ----------
    name : str
        The table.
    column : str
        The JSON column of the results.
    """

    def __init__(self, name: str, column: str):
        self.name, self.column = name, column

    def ensure(self, con) -> None:
        con.execute(f"CREATE TABLE IF NOT EXISTS {self.name} (key TEXT PRIMARY KEY, "
                    f"version TEXT NOT NULL, {self.column} TEXT NOT NULL)")
        con.commit()

    def stored(self, con) -> dict[str, dict]:
        """Every stored result: key -> dict."""
        self.ensure(con)
        return {k: json.loads(b) for k, b in con.execute(f"SELECT key, {self.column} FROM {self.name}")}

    def missing(self, keyed: Iterable[tuple[str, Any]], con) -> dict[str, Any]:
        """key -> the first item of each ``(key, item)`` pair whose result is not stored yet."""
        have = set(self.stored(con))
        out: dict[str, Any] = {}
        for k, item in keyed:
            if k not in have and k not in out:
                out[k] = item
        return out

    def store(self, con, results: dict[str, dict], version: str) -> None:
        """Insert (or replace) ``results`` (key -> dict), committed at once."""
        self.ensure(con)
        con.executemany(f"INSERT OR REPLACE INTO {self.name} (key, version, {self.column}) "
                        "VALUES (?, ?, ?)",
                        [(k, version, json.dumps(json_clean(r), sort_keys=True)) for k, r in results.items()])
        con.commit()
