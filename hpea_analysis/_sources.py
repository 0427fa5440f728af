"""Hashes of the package's files, in one byte layout (:func:`hash_files`): the study's code
version (:func:`hpea_analysis.study.plan.code_version`), the numba cache's stamp
(:mod:`hpea_analysis._numba_cache`), the report's code hash and its warm-report key; and the record of source hashes certified to
behave as an older version (:func:`behaves_as`), so that a refactor does not orphan the studies."""

from __future__ import annotations

import hashlib
import tomllib
from pathlib import Path

__all__ = ["PACKAGE", "EQUIVALENCE", "hash_files", "source_hash", "behaves_as", "equivalence_entries"]

#: The package's folder.
PACKAGE = Path(__file__).resolve().parent
#: Source hashes of the result code certified (``hpea recertify``) to give the rows of an
#: older code version: a list of ``[[equivalent]]`` tables (``source``, ``behaves_as``, ...).
EQUIVALENCE = PACKAGE / "data" / "code_equivalence.toml"


def hash_files(h, files, base: Path) -> None:
    """Feed the hash ``h`` each of ``files`` in the order given: its path relative to ``base``,
    then its bytes (read in 1 MiB chunks). The one layout of every hash here: the study code
    versions certified in :data:`EQUIVALENCE` depend on it, so it does not change."""
    for f in files:
        h.update(str(Path(f).relative_to(base)).encode())
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)


def source_hash(sources, package: Path = PACKAGE) -> str:
    """SHA-256 (first 16 hex digits) over the ``*.py`` files of ``sources`` (folders, searched
    recursively, and modules, relative to ``package``; a missing one is skipped), each file's
    relative path and bytes in sorted order within each source."""
    h = hashlib.sha256()
    for rel in sources:
        p = package / rel
        hash_files(h, sorted(p.rglob("*.py")) if p.is_dir() else ([p] if p.exists() else []), package)
    return h.hexdigest()[:16]


def equivalence_entries(path: Path = EQUIVALENCE) -> list[dict]:
    """The ``[[equivalent]]`` tables of ``path`` (none when the file does not exist)."""
    if not Path(path).exists():
        return []
    with open(path, "rb") as f:
        return list(tomllib.load(f).get("equivalent", []))


def behaves_as(source: str, path: Path = EQUIVALENCE) -> str:
    """The code version a source hash stands for: the older version it was certified to behave
    as (followed down a chain of certifications), else the source hash itself."""
    alias = {e["source"]: e["behaves_as"] for e in equivalence_entries(path)}
    seen = {source}
    while source in alias:
        source = alias[source]
        if source in seen:  # a loop can only come from a hand edit: refuse it loudly
            raise ValueError(f"{path}: the certifications loop through {source}")
        seen.add(source)
    return source
