"""A hash of some of the package's source files: what the study's code version
(:func:`hpea_analysis.study.plan.code_version`) and the numba cache's stamp
(:mod:`hpea_analysis._numba_cache`) are made of; and the record of source hashes certified to
behave as an older version (:func:`behaves_as`), so that a refactor does not orphan the studies."""

from __future__ import annotations

import hashlib
import tomllib
from pathlib import Path

__all__ = ["PACKAGE", "EQUIVALENCE", "source_hash", "behaves_as", "equivalence_entries"]

#: The package's folder.
PACKAGE = Path(__file__).resolve().parent
#: Source hashes of the result code certified (``hpea recertify``) to give the rows of an
#: older code version: a list of ``[[equivalent]]`` tables (``source``, ``behaves_as``, ...).
EQUIVALENCE = PACKAGE / "data" / "code_equivalence.toml"


def source_hash(sources, package: Path = PACKAGE) -> str:
    """SHA-256 (first 16 hex digits) over the ``*.py`` files of ``sources`` (folders, searched
    recursively, and modules, relative to ``package``; a missing one is skipped), each file's
    relative path and bytes in sorted order within each source."""
    h = hashlib.sha256()
    for rel in sources:
        p = package / rel
        files = sorted(p.rglob("*.py")) if p.is_dir() else ([p] if p.exists() else [])
        for f in files:
            h.update(str(f.relative_to(package)).encode())
            h.update(f.read_bytes())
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
